//! Running a topology: every actor in one process, or one actor of it in this process.

use crate::file::{ActorSpec, Topology};
use dmcm_common::actor::ActorError;
use dmcm_common::bus::{Bus, Qos, SharedBus};
use dmcm_common::codec;
use dmcm_common::schema::{ActorResult, Control, Message, SnapshotStats};
use dmcm_common::topics::{Plane, Topic};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;
use tracing::{info, warn};

/// An actor's result as the command line prints it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActorReport {
    pub kind: String,
    pub summary: serde_json::Value,
    pub received: u64,
    pub rejected: u64,
    pub gaps: u64,
    pub duplicates: u64,
    pub restarts: u32,
    pub snapshots: SnapshotStats,
}

impl From<ActorResult> for ActorReport {
    fn from(r: ActorResult) -> Self {
        Self {
            kind: r.kind,
            summary: r.summary,
            received: r.received,
            rejected: r.rejected,
            gaps: r.gaps,
            duplicates: r.duplicates,
            restarts: r.restarts,
            snapshots: r.snapshots,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub run: String,
    pub bus: String,
    pub seconds: f64,
    pub actors: BTreeMap<String, ActorReport>,
}

/// Runs every actor of the topology on `bus` in this process and waits for all.
pub async fn run_in_process(topology: &Topology, bus: SharedBus) -> Result<RunReport, ActorError> {
    let started = Instant::now();
    let mut handles = Vec::new();
    for spec in topology.actors.clone() {
        let bus = bus.clone();
        handles.push((
            spec.name.clone(),
            tokio::spawn(async move { spec.kind.run(spec.wiring.clone(), bus.as_ref()).await }),
        ));
    }
    let mut actors = BTreeMap::new();
    let mut failures = Vec::new();
    for (name, handle) in handles {
        match handle.await {
            Ok(Ok(result)) => {
                actors.insert(name, ActorReport::from(result));
            }
            Ok(Err(e)) => failures.push(e.to_string()),
            Err(e) => failures.push(format!("{name}: {e}")),
        }
    }
    if !failures.is_empty() {
        return Err(ActorError::Failed(failures.join("; ")));
    }
    Ok(RunReport {
        run: topology.run.clone(),
        bus: bus.name().into(),
        seconds: started.elapsed().as_secs_f64(),
        actors,
    })
}

/// Runs one actor of the topology on `bus` (a process of a cluster run).
pub async fn run_actor(topology: &Topology, spec: &ActorSpec, bus: &dyn Bus) -> Result<RunReport, ActorError> {
    let started = Instant::now();
    if let Some(host) = &spec.host {
        info!(actor = %spec.name, %host, "topology places this actor on {host}");
    }
    let result = spec.kind.run(spec.wiring.clone(), bus).await?;
    let mut actors = BTreeMap::new();
    actors.insert(spec.name.clone(), ActorReport::from(result));
    Ok(RunReport {
        run: topology.run.clone(),
        bus: bus.name().into(),
        seconds: started.elapsed().as_secs_f64(),
        actors,
    })
}

/// Publishes a stop for the whole run (Ctrl-C, or `dmcm stop`).
pub async fn publish_stop(bus: &dyn Bus, run: &str, who: &str, reason: &str) -> Result<(), ActorError> {
    // The operator's kind: the only one access-control roles let put a Stop.
    let key = Topic::new(run, Plane::Control, dmcm_common::bus::OPERATOR_KIND, who, "stop", Control::VERSION)
        .map_err(|e| ActorError::Config(e.to_string()))?
        .key();
    let publisher = bus.publisher(&key, Qos::CONTROL).await?;
    let msg = Control::Stop { reason: reason.into() };
    publisher.put(codec::encode(&msg, who, 0, dmcm_common::clock::now_ns())?).await?;
    Ok(())
}

/// On Ctrl-C, asks every actor of the run to finish cleanly.
pub fn stop_on_ctrl_c(bus: SharedBus, run: String) {
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            warn!("Ctrl-C: stopping the run");
            if let Err(e) = publish_stop(bus.as_ref(), &run, "ctrl-c", "Ctrl-C").await {
                warn!(error = %e, "could not publish the stop");
            }
        }
    });
}
