//! `dmcm go1 adapt`: contexts from a robot's own log, as the paper adapts its robot
//! context on 20 s of the real Go1 walking. A recording of the robot bridge (the
//! `RobotState` a robot sent and the `JointTargets` that answered each) becomes the
//! dynamics model's samples: the state and the targets sent on it as input, the next
//! state as target, exactly a collector's rows. The contexts print with the line a
//! `go1_controller` takes; `--terrain-from` takes the terrain context from another log
//! (the paper's Table 3: the robot context from flat ground, the terrain context from
//! stair data).

use anyhow::{bail, Context, Result};
use dmcm_actors::go1::world::STATE_DIM;
use dmcm_actors::meta::online::split_contexts;
use dmcm_actors::ppo::eval_contexts::splice_contexts;
use dmcm_actors::ppo::{ContextAdapter, ContextData};
use dmcm_common::bus::read_messages;
use dmcm_common::codec::open_checked;
use dmcm_common::schema::factors::Factor;
use dmcm_common::schema::{ControlMode, FactorLabels, JointTargets, Message, ModelCheckpoint, RobotState};
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;

/// A log's samples: `INPUT_DIM` inputs and `STATE_DIM` targets per row.
#[derive(Debug, Default)]
pub struct LogRows {
    pub inputs: Vec<f32>,
    pub targets: Vec<f32>,
    pub rows: usize,
    /// The robot whose states these are (the first sender of `RobotState` in the log).
    pub robot: String,
    pub states: usize,
    /// Steps not made into rows: unanswered or damped, a gap in the robot's sequence, a
    /// state that is not finite, no velocity from the chosen source.
    pub skipped: usize,
    /// Where the rows' trunk velocity came from.
    pub velocity: Velocity,
}

/// Where a row's trunk velocity comes from: the model reads it, a real robot does not
/// measure it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Velocity {
    /// The simulator's truth where the log's states carry it, else the controller's
    /// estimates.
    #[default]
    Auto,
    /// The simulator's truth (`RobotState.truth`).
    Truth,
    /// The policy's concurrent estimates (`JointTargets.lin_vel_estimate`).
    Estimate,
}

/// A state's 33 values in the order of the model's rows (`State::write`: q, qd,
/// gravity, linear velocity, angular velocity), the velocity `lin_vel`.
fn state_row(s: &RobotState, lin_vel: &[f32; 3]) -> Vec<f32> {
    let mut row = Vec::with_capacity(STATE_DIM);
    row.extend(s.q.iter().chain(&s.qd).chain(&s.gravity).chain(lin_vel).chain(&s.gyro));
    row
}

/// The trunk velocity of `s` from `velocity` (resolved: truth or estimate), `answer`
/// the targets that answered it; none where that source has none for this state.
fn lin_vel(s: &RobotState, answer: Option<&JointTargets>, velocity: Velocity) -> Option<[f32; 3]> {
    match velocity {
        Velocity::Truth | Velocity::Auto => s.truth.as_ref().map(|t| t.lin_vel),
        Velocity::Estimate => answer.and_then(|t| t.lin_vel_estimate),
    }
}

/// The first `max_rows` rows of the log at `path`, the trunk's velocity from `velocity`.
pub fn log_rows(path: &Path, max_rows: usize, velocity: Velocity) -> Result<LogRows> {
    let mut states: Vec<(u64, RobotState)> = Vec::new();
    let mut answers: HashMap<u64, JointTargets> = HashMap::new();
    let mut robot: Option<String> = None;
    let mut failure = None;
    let truncated = read_messages(path, |_key, _t, payload| {
        let Ok(env) = open_checked(payload) else { return true };
        if env.schema == RobotState::SCHEMA {
            if robot.get_or_insert_with(|| env.sender.clone()) != &env.sender {
                return true; // another robot's states in the same log
            }
            match env.decode::<RobotState>() {
                Ok(s) => states.push((env.seq, s)),
                Err(e) => failure = Some(format!("state {} of {}: {e}", env.seq, env.sender)),
            }
        } else if env.schema == JointTargets::SCHEMA {
            if let Ok(t) = env.decode::<JointTargets>() {
                answers.insert(t.state_stamp_ns, t);
            }
        }
        // A state past the last row's: the last row's next state is answered (its
        // estimate read) before it arrives.
        failure.is_none() && states.len() <= max_rows + 1
    })
    .with_context(|| format!("--log {}", path.display()))?;
    if let Some(f) = failure {
        bail!("--log {}: {f}", path.display());
    }
    let Some(robot) = robot else {
        bail!(
            "--log {}: no RobotState in it (record the robot bridge's robot_state and joint_targets)",
            path.display()
        );
    };
    if let Some(cut) = truncated {
        tracing::warn!(%cut, "the log is cut short; reading what it holds");
    }
    let answer = |s: &RobotState| answers.get(&s.stamp_ns).filter(|t| t.mode == ControlMode::Policy);
    let has = |pick: fn(&RobotState, Option<&JointTargets>) -> bool| states.iter().any(|(_, s)| pick(s, answer(s)));
    let (any_truth, any_estimate) =
        (has(|s, _| s.truth.is_some()), has(|_, t| t.is_some_and(|t| t.lin_vel_estimate.is_some())));
    let missing = match velocity {
        Velocity::Auto if !any_truth && !any_estimate => {
            Some("neither `truth` in its states nor `lin_vel_estimate` in their answers")
        }
        Velocity::Truth if !any_truth => Some("no state with `truth` (a real robot's log: try --velocity estimate)"),
        Velocity::Estimate if !any_estimate => Some("no answer with `lin_vel_estimate`"),
        _ => None,
    };
    let velocity = match velocity {
        Velocity::Auto if any_truth => Velocity::Truth,
        Velocity::Auto => Velocity::Estimate,
        v => v,
    };
    if let Some(what) = missing {
        bail!(
            "--log {}: {what}. The dynamics model reads the trunk's linear velocity, which a real robot does not \
             measure: record the bridge with a policy whose concurrent estimator estimates it (its controller logs \
             the estimate with every answer)",
            path.display()
        );
    }
    let mut out = LogRows { robot, states: states.len(), velocity, ..LogRows::default() };
    for pair in states.windows(2) {
        let ((seq, s), (next_seq, next)) = (&pair[0], &pair[1]);
        let (a, b) = (answer(s), answer(next));
        match (a, lin_vel(s, a, velocity), lin_vel(next, b, velocity)) {
            (Some(t), Some(v), Some(v_next)) if *next_seq == seq + 1 && s.is_finite() && next.is_finite() => {
                out.inputs.extend(state_row(s, &v));
                out.inputs.extend(t.q);
                out.targets.extend(state_row(next, &v_next));
                out.rows += 1;
            }
            _ => out.skipped += 1,
        }
        if out.rows == max_rows {
            break;
        }
    }
    Ok(out)
}

/// What `dmcm go1 adapt` found.
#[derive(Debug, Serialize)]
pub struct Adapted {
    pub log: String,
    pub robot: String,
    pub rows: usize,
    pub seconds: f64,
    pub skipped: usize,
    /// Where the rows' trunk velocity came from.
    pub velocity: Velocity,
    pub points: usize,
    /// Each context: its name, where it was adapted, its values.
    pub contexts: Vec<AdaptedContext>,
    /// All of them in the model's order: a `go1_controller`'s `contexts`.
    pub flat: Vec<f32>,
    /// Against offline readings of the same robot, where asked (`--offline`).
    pub offline: Option<crate::go1_adapt_spread::OfflineCheck>,
}

#[derive(Debug, Serialize)]
pub struct AdaptedContext {
    pub name: String,
    pub from: String,
    pub values: Vec<f32>,
}

/// A log's factor labels: the model checks their names, not their values.
fn log_factors(log: &Path, robot: &str) -> FactorLabels {
    let f = |name: &str, value_id: String| Factor { name: name.into(), value_id, values: Vec::new() };
    FactorLabels { factors: vec![f("terrain", format!("log/{}", log.display())), f("robot", robot.into())] }
}

pub fn adapt(
    log: &Path,
    dynamics: &Path,
    seconds: f64,
    points: Option<usize>,
    terrain_from: Option<&Path>,
    seed: u64,
    velocity: Velocity,
) -> Result<Adapted> {
    if !(seconds.is_finite() && seconds > 0.0) {
        bail!("--seconds {seconds}: a positive duration");
    }
    let max_rows = (seconds / dmcm_actors::go1::world::CONTROL_DT).round() as usize;
    let ck = ModelCheckpoint::read(dynamics).with_context(|| format!("--dynamics {}", dynamics.display()))?;
    let rows = log_rows(log, max_rows, velocity)?;
    let points = points.unwrap_or((rows.rows / 2).min(700));
    if points == 0 || rows.rows < 2 * points {
        bail!(
            "--log {}: {} usable steps ({} skipped), fewer than 2 x {points} points",
            log.display(),
            rows.rows,
            rows.skipped
        );
    }
    let data = ContextData { steps: 2 * points as u64, points, ..ContextData::default() };
    let mut adapter = ContextAdapter::from_checkpoint(&ck, data)?;
    let own = adapter.contexts_on(&rows.inputs, &rows.targets, log_factors(log, &rows.robot), seed)?;
    // The contexts the terrain moves come from `terrain_from`, where given.
    let groups = adapter.moved_by(|f| terrain_from.is_some() && f == "terrain");
    let flat = match terrain_from {
        Some(other) => {
            let t = log_rows(other, max_rows, velocity)?;
            if t.rows < 2 * points {
                bail!("--terrain-from {}: {} usable steps, fewer than 2 x {points} points", other.display(), t.rows);
            }
            let theirs = adapter.contexts_on(&t.inputs, &t.targets, log_factors(other, &t.robot), seed)?;
            splice_contexts(&own, &theirs, &groups)
        }
        None => own,
    };
    let dims: Vec<usize> = groups.iter().map(|&(dim, _)| dim).collect();
    let contexts = adapter
        .layout()
        .into_iter()
        .zip(split_contexts(&flat, &dims))
        .zip(&groups)
        .map(|(((name, _), values), &(_, moved))| {
            let from = if moved { terrain_from.unwrap_or(log) } else { log };
            AdaptedContext { name, from: from.display().to_string(), values }
        })
        .collect();
    Ok(Adapted {
        log: log.display().to_string(),
        robot: rows.robot,
        rows: rows.rows,
        seconds: rows.rows as f64 * dmcm_actors::go1::world::CONTROL_DT,
        skipped: rows.skipped,
        velocity: rows.velocity,
        points,
        contexts,
        flat,
        offline: None,
    })
}

pub fn text(a: &Adapted) -> String {
    let mut out = format!(
        "{} rows of {} ({:.1} s, {} steps skipped, the trunk's velocity from its {}), adapted on {} points\n",
        a.rows,
        a.robot,
        a.seconds,
        a.skipped,
        if a.velocity == Velocity::Estimate { "policy's estimates" } else { "simulator's truth" },
        a.points
    );
    for c in &a.contexts {
        out += &format!("  {:<8} {:?}   (from {})\n", c.name, c.values, c.from);
    }
    out += &format!("a go1_controller reads them as:\ncontexts = {:?}\n", a.flat);
    if let Some(c) = &a.offline {
        out += &crate::go1_adapt_spread::text(c);
    }
    out
}
