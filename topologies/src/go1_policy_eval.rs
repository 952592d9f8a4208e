//! `dmcm go1 policy-eval`: a locomotion policy (a PPO learner's checkpoint, or the naive
//! trot) through the paper's evaluation conditions, printed beside the paper's numbers.

use anyhow::{bail, Context, Result};
use dmcm_actors::ppo::policy_eval::{evaluate, every_condition, MakeController, PolicyEvalError};
use dmcm_actors::ppo::policy_eval::{WALK_RMSE, WALK_SUCCESS_SHARE};
use dmcm_actors::ppo::{
    climb_conditions, climb_ladder_conditions, joint_conditions, online_conditions, paper_conditions,
    rl_walk_conditions, walk_conditions, ConditionResult, Controller, TrainedPolicy, Trot,
};
use dmcm_actors::ppo::{policy_eval, OnlineContextPolicy, OnlineReading};
use dmcm_actors::ppo::{AdaptedContextPolicy, ContextAdapter, ContextData, ContextOrigin};
use dmcm_common::schema::ModelCheckpoint;
use serde::Serialize;
use std::path::Path;

/// One published row: policy, success counter (of 2000), velocity RMSE, reward without
/// termination, lifespan, distance of successful runs (None where the paper omits it).
type PaperRow = (&'static str, f64, Option<f64>, Option<f64>, f64, Option<f64>);

/// The paper's tables (2000 trials each, Isaac Gym): "Comparison of three policies" and
/// "Naive vs vanilla"; the payload sweep reports the lifespan only. The paper's stair
/// successes are climbs, so its stair rows stand beside our climbing conditions only
/// (`climb_*`, success by `climb_rule`), never beside a count of trials that did not fall.
fn paper(condition: &str) -> Vec<PaperRow> {
    match condition {
        "climb_0.27" => vec![
            ("multi-DMCM", 1892.0, Some(0.0816), Some(21.9682), 0.9851, Some(8.4581)),
            ("single-CAVIA", 1905.0, Some(0.0798), Some(22.1789), 0.9852, Some(8.5203)),
            ("vanilla", 1580.0, Some(0.1552), Some(17.4848), 0.9190, Some(7.3806)),
            ("naive", 404.0, Some(0.2276), Some(12.0252), 0.5886, Some(4.8803)),
        ],
        "ood_terrain" => vec![
            ("multi-DMCM", 281.0, Some(0.2486), Some(10.0295), 0.5476, None),
            ("single-CAVIA", 149.0, Some(0.2844), Some(7.5442), 0.4530, None),
            ("vanilla", 205.0, Some(0.2555), Some(8.5807), 0.4737, None),
            ("naive", 98.0, Some(0.2912), Some(5.9131), 0.3522, None),
        ],
        "climb_ood_robot" => vec![
            ("multi-DMCM", 602.0, Some(0.0944), Some(19.2283), 0.6009, Some(7.9205)),
            ("single-CAVIA", 500.0, Some(0.1287), Some(17.8395), 0.5844, Some(6.0237)),
            ("vanilla", 48.0, None, None, 0.3050, Some(6.0990)),
            ("naive", 0.0, None, None, 0.2586, None),
        ],
        _ => {
            let lifespans: [(&str, [f64; 4]); 3] = [
                ("multi-DMCM", [0.998, 0.996, 0.987, 0.953]),
                ("single-CAVIA", [0.996, 0.988, 0.942, 0.745]),
                ("vanilla", [0.998, 0.996, 0.986, 0.897]),
            ];
            let sweep = ["climb_payload_0kg", "climb_payload_3kg", "climb_payload_6kg", "climb_payload_9kg"];
            let k = sweep.iter().position(|c| *c == condition);
            k.map(|k| lifespans.iter().map(|(p, l)| (*p, f64::NAN, None, None, l[k], None)).collect())
                .unwrap_or_default()
        }
    }
}

#[derive(Debug, Serialize)]
pub struct PolicyEval {
    pub policy: String,
    pub trials: usize,
    pub episode_s: f64,
    pub seed: u64,
    /// Where the contexts came from when not the trial's own world (the wrong-context
    /// checks), as `ContextOrigin` prints.
    pub context_origin: Option<String>,
    pub conditions: Vec<ConditionResult>,
}

/// Where a context policy's contexts come from: a dynamics model that adapts them on
/// each trial's own world (`eval_contexts.rs`).
#[derive(Clone, Copy, Debug)]
pub struct Contexts<'a> {
    pub dynamics: &'a Path,
    /// The policy that walks for the context data (the one that collected the dynamics
    /// model's data), under its own training command range; `None`: the trot, under the
    /// commands of `data`.
    pub walker: Option<&'a Path>,
    pub data: ContextData,
    /// Contexts from another world than the trial's (the wrong-context checks).
    pub origin: ContextOrigin,
    /// Contexts adapted online from the trial's own transitions, from the start ones.
    pub online: Option<&'a OnlineReading>,
}

fn controller_factory(policy: &str, contexts: Option<Contexts>) -> Result<Box<MakeController>> {
    if policy == "trot" {
        if contexts.is_some() {
            bail!("--dynamics is for a policy that reads contexts; the trot reads none");
        }
        return Ok(Box::new(|| Ok(Box::new(Trot::new()) as Box<dyn Controller>)));
    }
    let ck = ModelCheckpoint::read(Path::new(policy)).with_context(|| format!("--policy {policy}"))?;
    let Some(c) = contexts else {
        // Fail here, once, on a checkpoint that cannot be a policy, not in every thread.
        TrainedPolicy::from_checkpoint(&ck).with_context(|| format!("--policy {policy}"))?;
        return Ok(Box::new(move || Ok(Box::new(TrainedPolicy::from_checkpoint(&ck)?) as Box<dyn Controller>)));
    };
    let dyn_ck = ModelCheckpoint::read(c.dynamics).with_context(|| format!("--dynamics {}", c.dynamics.display()))?;
    let (data, origin, online) = (c.data, c.origin, c.online.cloned());
    let walker = match c.walker {
        None => None,
        Some(path) => {
            let w = ModelCheckpoint::read(path).with_context(|| format!("--context-policy {}", path.display()))?;
            // Refused here, once, naming the flag; `walked_by` builds it in each thread.
            policy_eval::policy_settings(&w).with_context(|| format!("--context-policy {}", path.display()))?;
            Some(w)
        }
    };
    let make = move || -> Result<Box<dyn Controller>, PolicyEvalError> {
        let p = TrainedPolicy::from_checkpoint_with_contexts(&ck)?;
        if p.context_width() == 0 {
            return Err(PolicyEvalError::Contexts("the policy reads no contexts; leave out --dynamics".into()));
        }
        let adapter = ContextAdapter::walked_by(&dyn_ck, data, walker.as_ref())?;
        if let Some(reading) = &online {
            let (learner, _) = dmcm_actors::meta::Learner::from_checkpoint(&dyn_ck)
                .map_err(|e| PolicyEvalError::Contexts(format!("{}: {e}", dyn_ck.model)))?;
            return Ok(Box::new(OnlineContextPolicy::new(p, adapter, learner, reading.clone())?.with_origin(origin)));
        }
        Ok(Box::new(AdaptedContextPolicy::new(p, adapter)?.with_origin(origin)))
    };
    make().with_context(|| format!("--policy {policy} with --dynamics {}", c.dynamics.display()))?;
    Ok(Box::new(make))
}

/// Which conditions run when none is named: the paper's, the walking check, the
/// walking check with RL-range robots, or issue 15's mid-episode payloads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Suite {
    Paper,
    Walk,
    RlWalk,
    Online,
    /// The paper's table as climbs out of pits of pyramid stairs, with its
    /// OOD terrain.
    Climb,
    /// Stiff joints and a weak motor beside the nominal robot, on flat ground
    /// and the 0.27 m climb.
    Joints,
    /// The climb out of every pit of the `climb` set, 0.05 to 0.27 m.
    ClimbLadder,
}

/// The paper's conditions whose straight stairs count trials without a fall, and the
/// climbing condition the paper's row for it stands beside.
fn counted_as_climb_in(name: &str) -> Option<&'static str> {
    match name {
        "stairs_0.27" => Some("climb_0.27"),
        "ood_robot" => Some("climb_ood_robot"),
        n if n.starts_with("payload_") => Some("climb_payload_*"),
        _ => None,
    }
}

/// Whether the walking check's goal applies to this condition.
fn is_walking_check(name: &str) -> bool {
    walk_conditions().iter().chain(&rl_walk_conditions()).any(|w| w.name == name)
}

/// What to run: the policy (`trot` or a checkpoint path), trials per condition, episode
/// length, threads, seed, the conditions (the suite's when empty; any of any suite by
/// name), and how many trials of each to keep the trunk's path of (for
/// `go1_trajectories`).
pub struct Plan<'a> {
    pub suite: Suite,
    pub policy: &'a str,
    pub trials: usize,
    pub episode_s: f64,
    pub threads: usize,
    pub seed: u64,
    pub only: &'a [String],
    pub keep: usize,
    /// For a policy that reads contexts.
    pub contexts: Option<Contexts<'a>>,
}

pub fn run(plan: &Plan) -> Result<PolicyEval> {
    run_with_progress(plan, &mut |_, _, _| {})
}

/// `run`, telling `progress` (condition index, conditions, name) as each condition starts.
pub fn run_with_progress(plan: &Plan, progress: &mut dyn FnMut(usize, usize, &str)) -> Result<PolicyEval> {
    let Plan { suite, policy, trials, episode_s, threads, seed, only, keep, contexts } = *plan;
    let suite_conditions = match suite {
        Suite::Paper => paper_conditions(),
        Suite::Walk => walk_conditions(),
        Suite::RlWalk => rl_walk_conditions(),
        Suite::Online => online_conditions(),
        Suite::Climb => {
            let ood = paper_conditions().into_iter().filter(|c| c.name == "ood_terrain");
            climb_conditions().into_iter().chain(ood).collect()
        }
        Suite::Joints => joint_conditions(),
        Suite::ClimbLadder => climb_ladder_conditions(),
    };
    let all: Vec<_> = if only.is_empty() { suite_conditions } else { every_condition() };
    for name in only {
        if !all.iter().any(|c| &c.name == name) {
            let names: Vec<&str> = all.iter().map(|c| c.name.as_str()).collect();
            bail!("no condition `{name}`; the conditions are {}", names.join(", "));
        }
    }
    let make = controller_factory(policy, contexts)?;
    tch::set_num_threads(1);
    let mut conditions = Vec::new();
    let chosen: Vec<_> = all.iter().filter(|c| only.is_empty() || only.contains(&c.name)).collect();
    for (i, c) in chosen.iter().enumerate() {
        progress(i, chosen.len(), &c.name);
        conditions.push(evaluate(c, make.as_ref(), trials, episode_s, threads, seed, keep)?);
    }
    let context_origin =
        contexts.map(|c| c.origin).filter(|o| *o != ContextOrigin::default()).map(|o| format!("{o:?}"));
    Ok(PolicyEval { policy: policy.into(), trials, episode_s, seed, context_origin, conditions })
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.filter(|v| v.is_finite()).map_or("-".into(), |v| format!("{v:.digits$}"))
}

pub fn text(e: &PolicyEval) -> String {
    let mut out = format!(
        "policy {} ({} trials per condition, {} s episodes, seed {}); the paper's rows scaled to {} trials:\n",
        e.policy, e.trials, e.episode_s, e.seed, e.trials
    );
    if let Some(o) = &e.context_origin {
        out += &format!("contexts on purpose from another world: {o}\n");
    }
    let head = format!(
        "  {:<20} {:>9} {:>9} {:>9} {:>9} {:>10} {:>9} {:>8} {:>9} {:>8} {:>9} {:>8} {:>8}\n",
        "",
        "success",
        "vel RMSE",
        "reward",
        "lifespan",
        "dist succ",
        "ground +",
        "height",
        "knees",
        "no fall",
        "yaw RMSE",
        "drift deg",
        "max gain"
    );
    for c in &e.conditions {
        let rule = match c.climb_rim_m {
            Some(rim) => format!(" (success: climbed the pit's {rim:.2} m to its rim, no fall)"),
            None => " (success: no fall)".into(),
        };
        out += &format!("{}{rule}\n{head}", c.name);
        out += &format!(
            "  {:<20} {:>9} {:>9} {:>9} {:>9} {:>10} {:>9} {:>8} {:>9} {:>8} {:>9} {:>8} {:>8}\n",
            "ours",
            c.successes,
            format!("{:.4}", c.velocity_rmse),
            format!("{:.3}", c.reward),
            format!("{:.4}", c.lifespan),
            opt(c.distance_success, 3),
            format!("{:.3}", c.ground_gain_m),
            format!("{:.4}", c.mean_body_height),
            format!("{:.3}", c.leg_contact_share),
            c.no_falls,
            format!("{:.4}", c.yaw_rate_rmse),
            format!("{:.1}", c.heading_drift_deg),
            format!("{:.3}", c.max_ground_gain_m)
        );
        if let Some(climb) = counted_as_climb_in(&c.name) {
            out += &format!(
                "  (the paper counts climbs on its stair; this straight flight counts trials without a fall, so its row stands beside `{climb}`)\n"
            );
        }
        if let Some(a) = &c.after_change {
            out += &format!(
                "  after the change: {} trials reached it, {} fell after; velocity RMSE {:.4}, body height {:.4} m, lifespan {}\n",
                a.reached,
                a.fell_after,
                a.velocity_rmse,
                a.mean_body_height,
                opt(Some(a.lifespan), 4)
            );
        }
        if let Some(o) = &c.online {
            out += &format!(
                "  online contexts: {} updates; steps on online contexts {}, on the start ones before the first {}, stale (fell back, counted) {}; failed updates {}\n",
                o.updates, o.fresh_reads, o.before_first, o.stale_reads, o.failed_updates
            );
        }
        if is_walking_check(&c.name) {
            let share = c.successes as f64 / c.trials.max(1) as f64;
            let met = share >= WALK_SUCCESS_SHARE && c.velocity_rmse <= WALK_RMSE;
            out += &format!(
                "  goal: >= {:.0} % of trials without a fall and velocity RMSE <= {WALK_RMSE} m/s: {} ({:.1} %, {:.4})\n",
                100.0 * WALK_SUCCESS_SHARE,
                if met { "met" } else { "NOT met" },
                100.0 * share,
                c.velocity_rmse
            );
        }
        for (who, success, rmse, reward, life, dist) in paper(&c.name) {
            let scaled = (success.is_finite()).then(|| success * e.trials as f64 / 2000.0);
            out += &format!(
                "  {:<20} {:>9} {:>9} {:>9} {:>9} {:>10}\n",
                format!("paper {who}"),
                opt(scaled, 0),
                opt(rmse, 4),
                opt(reward, 3),
                format!("{life:.4}"),
                opt(dist, 3)
            );
        }
    }
    out
}

pub fn write_csv(e: &PolicyEval, path: &Path) -> Result<()> {
    use std::fmt::Write;
    let mut s = String::from(
        "policy,condition,trials,successes,velocity_rmse,reward,lifespan,distance_success,ground_gain_m,mean_body_height,leg_contact_share,\
         after_reached,after_fell,after_velocity_rmse,after_body_height,after_lifespan,online_updates,online_stale_reads,\
         no_falls,yaw_rate_rmse,heading_drift_deg,max_ground_gain_m,climb_rim_m\n",
    );
    for c in &e.conditions {
        let after = c.after_change.map_or(",,,,".to_string(), |a| {
            format!("{},{},{},{},{}", a.reached, a.fell_after, a.velocity_rmse, a.mean_body_height, a.lifespan)
        });
        let online = c.online.map_or(",".to_string(), |o| format!("{},{}", o.updates, o.stale_reads));
        writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{after},{online},{},{},{},{},{}",
            e.policy,
            c.name,
            c.trials,
            c.successes,
            c.velocity_rmse,
            c.reward,
            c.lifespan,
            c.distance_success.map_or(String::new(), |d| d.to_string()),
            c.ground_gain_m,
            c.mean_body_height,
            c.leg_contact_share,
            c.no_falls,
            c.yaw_rate_rmse,
            c.heading_drift_deg,
            c.max_ground_gain_m,
            c.climb_rim_m.map_or(String::new(), |r| r.to_string())
        )?;
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(path, s).with_context(|| format!("{}", path.display()))
}
