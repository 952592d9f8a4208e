//! What `dmcm run` and `dmcm collect` show while a topology runs: one line that follows
//! the run's metrics plane, each training actor's step against its total, so that a long
//! stage is never minutes of silence.

use dmcm::registry::ActorKind;
use dmcm::Topology;
use dmcm_common::bus::{Qos, SharedBus};
use dmcm_common::codec;
use dmcm_common::schema::{Message, Metrics};
use dmcm_common::topics::{self, Pattern, Plane};
use std::collections::BTreeMap;

/// The steps an actor will take in all, where its kind says (meta-steps, PPO iterations).
fn total(kind: &ActorKind) -> Option<u64> {
    match kind {
        ActorKind::MetaLearner(c) => Some(c.steps),
        ActorKind::PpoLearner(c) => Some(c.iterations),
        _ => None,
    }
}

/// The line for the newest step of each actor that has reported one.
pub fn line(doing: &str, run: &str, steps: &BTreeMap<String, (u64, Option<u64>)>) -> String {
    let parts: Vec<String> = steps
        .iter()
        .map(|(name, (step, total))| match total {
            Some(t) => format!("{name} {step}/{t}"),
            None => format!("{name} step {step}"),
        })
        .collect();
    if parts.is_empty() {
        format!("{doing} {run}")
    } else {
        format!("{doing} {run}: {}", parts.join(", "))
    }
}

/// Follows the run's metrics and keeps `pb`'s message current, until the bus closes.
pub async fn follow(
    topology: &Topology,
    bus: SharedBus,
    pb: indicatif::ProgressBar,
    doing: String,
) -> anyhow::Result<()> {
    let totals: BTreeMap<String, Option<u64>> =
        topology.actors.iter().map(|a| (a.name.clone(), total(&a.kind))).collect();
    let key = Pattern::run(&topology.run).plane(Plane::Metrics).key_expr();
    let mut sub = bus.subscribe(&key, Qos::Reliable { depth: 256 }).await?;
    let run = topology.run.clone();
    tokio::spawn(async move {
        let mut steps: BTreeMap<String, (u64, Option<u64>)> = BTreeMap::new();
        while let Some(r) = sub.recv().await {
            let Some(topic) = topics::parse(&r.key) else { continue };
            let Ok(env) = codec::open(&r.payload) else { continue };
            if env.schema != Metrics::SCHEMA {
                continue;
            }
            if let Ok(m) = env.decode::<Metrics>() {
                let total = totals.get(&topic.id).copied().flatten();
                steps.insert(topic.id, (m.step, total));
                pb.set_message(line(&doing, &run, &steps));
            }
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_names_each_actor_with_its_step_and_total() {
        let mut steps = BTreeMap::new();
        assert_eq!(line("running", "go1-meta", &steps), "running go1-meta");
        steps.insert("learner".to_string(), (120, Some(600)));
        steps.insert("stats".to_string(), (7, None));
        assert_eq!(line("running", "go1-meta", &steps), "running go1-meta: learner 120/600, stats step 7");
    }
}
