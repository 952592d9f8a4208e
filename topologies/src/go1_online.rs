//! `dmcm go1 online`: one robot walks, a payload is attached mid-episode, and its robot
//! context is adapted online from its own transitions (`OnlineAdapter`, issue 15). The
//! robot is the walking policy that collected the dynamics model's data, under its own
//! command range. Printed: how far the online robot context is from the offline contexts
//! (own-sample extraction on 700 points of a 40 s task, as the paper's) of the robot
//! before and after the change, how soon after the change it comes within 10 % of the
//! new robot's, and the adaptation's time per update against its cadence (real time),
//! on one libtorch thread.

use crate::go1_adapt_spread::distance;
use anyhow::{bail, Context, Result};
use dmcm_actors::go1::terrain::{layout, TerrainSet};
use dmcm_actors::go1::world::CONTROL_DT;
use dmcm_actors::go1::{CommandSchedule, Policy, RobotProperties, Spawn, Spawner, Terrain, World};
use dmcm_actors::meta::online::{
    context_indices, quantile, split_contexts, ContextUpdate, OnlineAdapter, OnlineSettings,
};
use dmcm_actors::meta::Learner;
use dmcm_actors::ppo::policy_eval::{changed_world, Change};
use dmcm_actors::ppo::{ContextAdapter, ContextData, PolicySettings, TrainedPolicy};
use dmcm_common::schema::ModelCheckpoint;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What `dmcm go1 online` is asked.
#[derive(Clone, Debug)]
pub struct Scenario {
    pub dynamics: PathBuf,
    pub walker: PathBuf,
    pub terrain: u32,
    pub payload_kg: f64,
    pub change_at_s: f64,
    pub seconds: f64,
    pub settings: OnlineSettings,
    pub seed: u64,
}

/// One online adaptation, read against the offline contexts.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub t_s: f64,
    /// |c - c_after| / |c_before - c_after| over the adapted contexts: 1 at the robot
    /// before the change, 0 at the robot after it.
    pub to_after: f64,
    pub loss_before: f64,
    pub loss_after: f64,
    pub adapt_ms: f64,
}

#[derive(Debug, Serialize)]
pub struct Online {
    pub terrain: u32,
    pub payload_kg: f64,
    pub change_at_s: f64,
    pub settings: OnlineSettings,
    /// When the robot fell (the stream ends there), if it did.
    pub fell_at_s: Option<f64>,
    /// First time after the change from which the online context stays within 10 % of
    /// the new robot's offline context (`to_after` <= 0.1), seconds after the change.
    pub within_10pct_after_s: Option<f64>,
    /// First time after the change from which the online context stays as close to the
    /// new robot's offline context as a second offline reading of it is (`to_after` <=
    /// `offline_repeat`): as close as the model's own offline readings agree.
    pub within_offline_spread_after_s: Option<f64>,
    /// `to_after` at the last update before the change.
    pub before_change: Option<f64>,
    /// The new robot's offline context extracted again from another 40 s task (seed + 1),
    /// as `to_after`: how far apart two offline readings of one robot lie, the floor
    /// under any online reading.
    pub offline_repeat: f64,
    pub adapt_ms_median: f64,
    pub adapt_ms_p99: f64,
    /// The time between updates the cadence allows (every x 20 ms).
    pub cadence_ms: f64,
    pub rows: Vec<Row>,
}

/// The walker and the command range it was trained under (the context data's commands).
fn walker(path: &Path) -> Result<(ModelCheckpoint, CommandSchedule)> {
    let w = ModelCheckpoint::read(path).with_context(|| format!("--walker {}", path.display()))?;
    let s: PolicySettings = w.settings().with_context(|| format!("--walker {}: settings", path.display()))?;
    Ok((w, s.trained_commands(CommandSchedule::paper(4.0))))
}

pub fn run(s: &Scenario) -> Result<Online> {
    if !(s.change_at_s > 0.0 && s.seconds > s.change_at_s) {
        bail!("--change-at must lie inside the episode: 0 < {} < {} (--seconds)", s.change_at_s, s.seconds);
    }
    // One core: the online loop is meant to keep up beside the robot's other work.
    tch::set_num_threads(1);
    let dyn_ck = ModelCheckpoint::read(&s.dynamics).with_context(|| format!("--dynamics {}", s.dynamics.display()))?;
    let (learner, _) =
        Learner::from_checkpoint(&dyn_ck).with_context(|| format!("--dynamics {}", s.dynamics.display()))?;
    // Refused by name before any walking.
    let online_idx = context_indices(&learner, &s.settings.adapt).context("--adapt")?;
    let dims: Vec<usize> = learner.spec.contexts.iter().map(|c| c.dim).collect();
    let (walker_ck, commands) = walker(&s.walker)?;
    let terrain = Terrain::generate(TerrainSet::Dynamics, s.terrain, s.seed).context("--terrain")?;
    let before = RobotProperties::default();
    let after = RobotProperties { payload_kg: before.payload_kg + s.payload_kg, ..before };
    // The offline contexts of both robots, as the extractor gives them (700 points of a
    // 40 s task walked by the same walker).
    let mut adapter = ContextAdapter::walked_by(&dyn_ck, ContextData::default(), Some(&walker_ck))?;
    let split = |flat: Vec<f32>| split_contexts(&flat, &dims);
    let offline_before = split(adapter.contexts(&World::new(terrain.clone(), before)?, s.seed)?);
    let offline_after = split(adapter.contexts(&World::new(terrain.clone(), after)?, s.seed)?);
    let pick = |c: &[Vec<f32>]| -> Vec<f32> { online_idx.iter().flat_map(|&j| c[j].iter().copied()).collect() };
    let (ref_before, ref_after) = (pick(&offline_before), pick(&offline_after));
    let span = distance(&ref_before, &ref_after);
    if span == 0.0 {
        bail!("the two robots' offline contexts are equal: nothing to follow");
    }
    let repeat = pick(&split(adapter.contexts(&World::new(terrain.clone(), after)?, s.seed + 1)?));
    let offline_repeat = distance(&repeat, &ref_after) / span;
    let mut online = OnlineAdapter::new(learner, s.settings.clone(), offline_before.clone(), None)?;

    // The episode: the walker on the terrain, the payload attached at `change_at_s` (the
    // world rebuilt with it and the state carried over).
    let mut policy = TrainedPolicy::from_checkpoint(&walker_ck)?;
    let mut world = World::new(terrain.clone(), before)?;
    let mut spawner = Spawner::new(Spawn::OnTerrain, layout()?, terrain.spec.kind, s.seed);
    world.reset_to(spawner.draw())?;
    policy.reset();
    let steps = (s.seconds / CONTROL_DT).round() as u64;
    let change = (s.change_at_s / CONTROL_DT).round() as u64;
    let plan = commands.plan(steps, s.seed);
    let (mut rows, mut fell_at_s) = (Vec::new(), None);
    let mut state = world.state();
    let (mut input, mut target) = (Vec::with_capacity(45), Vec::with_capacity(33));
    for step in 0..steps {
        if step == change {
            world = changed_world(&world, &Change { at_s: s.change_at_s, add_payload_kg: s.payload_kg, add_kp: 0.0 })?;
        }
        let q = policy.act(&mut world, &plan.at(step));
        world.step(&q);
        if world.fallen() {
            fell_at_s = Some((step + 1) as f64 * CONTROL_DT);
            break;
        }
        let next = world.state();
        input.clear();
        target.clear();
        state.write(&mut input);
        input.extend(q.iter().map(|&v| v as f32));
        next.write(&mut target);
        state = next;
        if let Some(u) = online.push(&input, &target)? {
            rows.push(row(&u, (step + 1) as f64 * CONTROL_DT, &pick(&u.contexts), &ref_after, span));
        }
    }
    let t_change = s.change_at_s;
    let settled_within = |bound: f64| {
        rows.iter()
            .enumerate()
            .filter(|(_, r)| r.t_s > t_change)
            .find(|(i, _)| rows[*i..].iter().all(|r| r.to_after <= bound))
            .map(|(_, r)| r.t_s - t_change)
    };
    let within = settled_within(0.1);
    let within_spread = settled_within(offline_repeat);
    let ms: Vec<f64> = rows.iter().map(|r| r.adapt_ms).collect();
    Ok(Online {
        terrain: s.terrain,
        payload_kg: s.payload_kg,
        change_at_s: s.change_at_s,
        settings: s.settings.clone(),
        fell_at_s,
        within_10pct_after_s: within,
        within_offline_spread_after_s: within_spread,
        before_change: rows.iter().rev().find(|r| r.t_s <= t_change).map(|r| r.to_after),
        offline_repeat,
        adapt_ms_median: quantile(&ms, 0.5).unwrap_or(f64::NAN),
        adapt_ms_p99: quantile(&ms, 0.99).unwrap_or(f64::NAN),
        cadence_ms: s.settings.every as f64 * CONTROL_DT * 1e3,
        rows,
    })
}

fn row(u: &ContextUpdate, t_s: f64, adapted: &[f32], ref_after: &[f32], span: f64) -> Row {
    Row {
        t_s,
        to_after: distance(adapted, ref_after) / span,
        loss_before: u.loss_before,
        loss_after: u.loss_after,
        adapt_ms: u.seconds * 1e3,
    }
}

pub fn text(o: &Online) -> String {
    let s = &o.settings;
    let mut t = format!(
        "Online {:?} contexts: +{} kg at {} s on dynamics terrain {}; window {} transitions, every {} ({} ms), {} rounds\n",
        s.adapt, o.payload_kg, o.change_at_s, o.terrain, s.window, s.every, o.cadence_ms, s.rounds
    );
    t += "distance to the new robot's offline context, relative (1: the old robot's, 0: the new one's)\n";
    t += "t s     to new  loss before  loss after  adapt ms\n";
    let every = (o.rows.len() / 30).max(1);
    for r in o.rows.iter().step_by(every) {
        t += &format!(
            "{:6.2}  {:6.3}  {:11.5}  {:10.5}  {:8.2}\n",
            r.t_s, r.to_after, r.loss_before, r.loss_after, r.adapt_ms
        );
    }
    let opt = |v: Option<f64>| v.map_or("never".to_string(), |v| format!("{v:.2} s"));
    t += &format!("the new robot's offline context read again from another task: {:.3}\n", o.offline_repeat);
    t += &format!(
        "before the change: {}; within 10 % of the new robot's context from {} after the change; \
         as close as a second offline reading ({:.3}) from {}; fell: {}\n",
        o.before_change.map_or("-".into(), |v| format!("{v:.3}")),
        opt(o.within_10pct_after_s),
        o.offline_repeat,
        opt(o.within_offline_spread_after_s),
        opt(o.fell_at_s)
    );
    t += &format!(
        "adaptation: median {:.2} ms, p99 {:.2} ms per update, against {} ms between updates ({:.1} % of real time at the median)\n",
        o.adapt_ms_median,
        o.adapt_ms_p99,
        o.cadence_ms,
        100.0 * o.adapt_ms_median / o.cadence_ms
    );
    t
}

/// The rows as CSV.
pub fn csv(o: &Online) -> String {
    let mut t = "t_s,to_new_robot,loss_before,loss_after,adapt_ms\n".to_string();
    for r in &o.rows {
        t += &format!("{},{},{},{},{}\n", r.t_s, r.to_after, r.loss_before, r.loss_after, r.adapt_ms);
    }
    t
}

/// The online context's distance to the new robot's over time, with the old robot's (1),
/// a second offline reading of the new robot, and the change marked.
pub fn png(o: &Online, path: &Path) -> Result<()> {
    use crate::sine::plot::{line_plot, Plot, Series};
    let t: Vec<f64> = o.rows.iter().map(|r| r.t_s).collect();
    let (t0, t1) = (t.first().copied().unwrap_or(0.0), t.last().copied().unwrap_or(o.change_at_s));
    let top = o.rows.iter().map(|r| r.to_after).fold(1.0, f64::max);
    let flat = |label: &str, y: f64, color| Series {
        label: label.into(),
        x: vec![t0, t1],
        y: vec![y, y],
        band: None,
        points: false,
        color: Some(color),
    };
    let series = vec![
        Series {
            label: format!("online {:?} context", o.settings.adapt),
            x: t,
            y: o.rows.iter().map(|r| r.to_after).collect(),
            band: None,
            points: false,
            color: Some(0),
        },
        flat("the old robot's offline context", 1.0, 1),
        flat("the new robot's, read again from another task", o.offline_repeat, 2),
        Series {
            label: format!("+{} kg attached", o.payload_kg),
            x: vec![o.change_at_s, o.change_at_s],
            y: vec![0.0, top],
            band: None,
            points: false,
            color: Some(3),
        },
    ];
    let title =
        format!("Online contexts: window {}, every {} ({} ms)", o.settings.window, o.settings.every, o.cadence_ms);
    let plot = Plot {
        title: &title,
        x_label: "t (s)",
        y_label: "distance to the new robot's offline context (relative)",
        log_y: false,
    };
    line_plot(path, &plot, &series)
}
