//! The robot bridge: a `go1_controller` answers a robot's `RobotState` with the policy's
//! `JointTargets`, and a `mujoco_robot` (our Go1 world) speaks the same two messages as a
//! real robot would. Over the bus in one process and across processes through a router:
//! every state answered, the robot walks; the watchdog damps on a stalled robot, on a
//! NaN, and on a killed robot process.

mod support;
use dmcm_actors::go1::world::home_pose;
use dmcm_actors::go1::{Command, Policy, Terrain, TerrainSet, World};
use dmcm_actors::go1_controller::measured;
use dmcm_actors::mujoco_robot::robot_state;
use dmcm_actors::ppo::observation::{Measured, ObservationKind};
use dmcm_actors::ppo::TrainedPolicy;
use dmcm_common::schema::{JointTargets, ModelCheckpoint, RobotState};
use std::path::Path;
use std::time::Duration;
use support::*;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const POLICY: &str = "data/results/go1/climb/trot-s0/climb-3900.ckpt";

fn topology(robot: &str, controller: &str) -> String {
    format!(
        r#"
run = "bridge"
[[actor]]
name = "robot"
inputs = ["controller.joint_targets"]
[actor.mujoco_robot]
{robot}

[[actor]]
name = "controller"
inputs = ["robot.robot_state"]
[actor.go1_controller]
policy = "{ROOT}/{POLICY}"
{controller}
"#
    )
}

async fn run(text: &str) -> dmcm::RunReport {
    run_bounded(text, Duration::from_secs(240), "the bridge did not finish").await
}

fn n(s: &serde_json::Value, k: &str) -> u64 {
    s[k].as_u64().unwrap_or_else(|| panic!("no {k} in {s}"))
}

#[test]
fn a_robots_state_reads_as_the_simulator_it_came_from_and_the_policy_acts_on_it_alike() {
    let ck = ModelCheckpoint::read(Path::new(POLICY)).unwrap();
    let (mut direct, mut bridged) =
        (TrainedPolicy::from_checkpoint(&ck).unwrap(), TrainedPolicy::from_checkpoint(&ck).unwrap());
    let mut world = World::new(Terrain::generate(TerrainSet::Rl, 0, 0).unwrap(), Default::default()).unwrap();
    world.reset().unwrap();
    let command = Command { vx: 0.5, vy: 0.0, yaw_rate: 0.1 };
    let mut worst = 0f64;
    for _ in 0..40 {
        let truth = Measured::of(&mut world, ObservationKind::Paper);
        let m = measured(&robot_state(&mut world, [0.5, 0.0, 0.1]));
        let gap = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        for (a, b) in [(&truth.q[..], &m.q[..]), (&truth.qd, &m.qd), (&truth.lin_vel, &m.lin_vel)] {
            worst = worst.max(gap(a, b));
        }
        assert_eq!((truth.contacts, truth.gravity.map(|g| g as f32)), (m.contacts, m.gravity.map(|g| g as f32)));
        // The same policy on the robot's message and on the world: only f32 rounding apart.
        let q_direct = direct.act(&mut world, &command);
        let q_bridged = bridged.act_measured(&m, &command);
        let dq = gap(&q_direct, &q_bridged);
        assert!(dq < 1e-3, "targets {dq} apart");
        world.step(&q_direct);
    }
    assert!(worst < 1e-4, "the message rounds the state by {worst}");
    // The refactor kept `act`: on what the world measures, act_measured is act to the bit.
    let (mut a, mut b) = (TrainedPolicy::from_checkpoint(&ck).unwrap(), TrainedPolicy::from_checkpoint(&ck).unwrap());
    let m = Measured::of(&mut world, ObservationKind::Paper);
    assert_eq!(a.act(&mut world, &command), b.act_measured(&m, &command));
}

#[test]
fn a_state_with_a_nan_is_not_finite_and_the_messages_match_their_json_schemas() {
    let mut world = World::new(Terrain::generate(TerrainSet::Rl, 0, 0).unwrap(), Default::default()).unwrap();
    world.reset().unwrap();
    let good = robot_state(&mut world, [0.5, 0.0, 0.0]);
    assert!(good.is_finite());
    let mut bad = good.clone();
    bad.truth.as_mut().unwrap().base_height = f32::NAN;
    assert!(!bad.is_finite(), "a NaN in the truth too");
    let targets = JointTargets {
        state_stamp_ns: 3,
        q: home_pose().map(|v| v as f32),
        kp: 20.0,
        kd: 0.5,
        mode: dmcm_common::schema::ControlMode::Damping,
        lin_vel_estimate: None,
    };
    let estimated = JointTargets { lin_vel_estimate: Some([0.5, 0.0, 0.01]), ..targets.clone() };
    let no_truth = RobotState { truth: None, ..good.clone() };
    for (value, schema) in [
        (serde_json::to_value(&good).unwrap(), RobotState::JSON_SCHEMA),
        (serde_json::to_value(&no_truth).unwrap(), RobotState::JSON_SCHEMA),
        (serde_json::to_value(&targets).unwrap(), JointTargets::JSON_SCHEMA),
        (serde_json::to_value(&estimated).unwrap(), JointTargets::JSON_SCHEMA),
    ] {
        let schema: serde_json::Value = serde_json::from_str(schema).unwrap();
        conforms(&value, &schema, "$");
    }
}

/// The JSON Schema keywords these schemas use: type, required, additionalProperties,
/// properties, items, minItems / maxItems, enum, minimum.
fn conforms(v: &serde_json::Value, s: &serde_json::Value, at: &str) {
    use serde_json::Value;
    if let Some(t) = s.get("type") {
        let types: Vec<&str> = match t {
            Value::Array(a) => a.iter().map(|x| x.as_str().unwrap()).collect(),
            x => vec![x.as_str().unwrap()],
        };
        let ok = types.iter().any(|t| match *t {
            "object" => v.is_object(),
            "array" => v.is_array(),
            "number" => v.is_number(),
            "integer" => v.is_u64() || v.is_i64(),
            "boolean" => v.is_boolean(),
            "null" => v.is_null(),
            _ => panic!("type {t}"),
        });
        assert!(ok, "{at}: {v} is not {types:?}");
    }
    if v.is_null() {
        return;
    }
    if let Some(e) = s.get("enum") {
        assert!(e.as_array().unwrap().contains(v), "{at}: {v} not in {e}");
    }
    if let (Some(m), Some(x)) = (s.get("minimum"), v.as_f64()) {
        assert!(x >= m.as_f64().unwrap(), "{at}: {x} below {m}");
    }
    if let Some(o) = v.as_object() {
        let props = s["properties"].as_object().unwrap();
        for r in s["required"].as_array().unwrap() {
            assert!(o.contains_key(r.as_str().unwrap()), "{at}: no {r}");
        }
        for (k, x) in o {
            let p = props.get(k).unwrap_or_else(|| panic!("{at}: {k} is not in the schema"));
            conforms(x, p, &format!("{at}.{k}"));
        }
    }
    if let Some(a) = v.as_array() {
        let len = a.len() as u64;
        assert!(s.get("minItems").is_none_or(|m| len >= m.as_u64().unwrap()), "{at}: {len} items");
        assert!(s.get("maxItems").is_none_or(|m| len <= m.as_u64().unwrap()), "{at}: {len} items");
        a.iter().enumerate().for_each(|(i, x)| conforms(x, &s["items"], &format!("{at}[{i}]")));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_the_bus_every_state_is_answered_and_the_robot_walks() {
    let report = run(&topology("seconds = 3.0\nrealtime = false", "give_up_s = 1.0")).await;
    let (robot, ctl) = (&report.actors["robot"].summary, &report.actors["controller"].summary);
    assert_eq!(n(robot, "steps"), 150, "{robot}");
    assert_eq!((n(robot, "states_sent"), n(robot, "answered"), n(robot, "held")), (150, 150, 0), "{robot}");
    // Damping comes only once the robot has stopped: its walk got none.
    assert_eq!(n(robot, "damping_targets"), 0, "{robot}");
    assert!(robot["fell_at_s"].is_null(), "{robot}");
    let d = robot["distance_m"].as_f64().unwrap();
    assert!(d > 0.5, "asked for 0.5 m/s over 3 s, it went {d} m: {robot}");
    assert_eq!((n(ctl, "states"), n(ctl, "answered")), (150, 150), "{ctl}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_state_with_a_nan_damps_the_robot_at_that_step_and_for_good() {
    let report = run(&topology("seconds = 2.0\nrealtime = false\nnan_at_s = 1.0", "give_up_s = 1.0")).await;
    let (robot, ctl) = (&report.actors["robot"].summary, &report.actors["controller"].summary);
    assert_eq!(ctl["damped"], "not_finite", "{ctl}");
    let first = robot["first_damping_s"].as_f64().unwrap();
    // Lockstep: the answer to the state of step 50 arrives before step 51.
    assert!((1.0..=1.04).contains(&first), "damped from {first} s: {robot}");
    // Every state from then on is answered by damping, none by the policy.
    assert_eq!(n(robot, "policy_targets"), 50, "{robot}");
    assert_eq!(n(robot, "damping_targets"), n(robot, "states_sent") - 50, "{robot}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_that_stops_sending_its_state_is_damped() {
    let report = run(&topology("seconds = 2.0\nstall_at_s = 1.0", "give_up_s = 1.0")).await;
    let (robot, ctl) = (&report.actors["robot"].summary, &report.actors["controller"].summary);
    assert_eq!(ctl["damped"], "stale", "{ctl}");
    let first = robot["first_damping_s"].as_f64().unwrap();
    assert!(first >= 1.0, "damped at {first} s, before the robot stalled: {robot}");
    assert!(n(robot, "damping_targets") >= 5, "damping goes on once a period: {robot}");
    assert_eq!(n(robot, "states_sent"), 50, "{robot}");
}

#[test]
fn across_processes_the_bridge_answers_within_a_period_and_a_killed_robot_is_damped() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    wait_for_port(port, Duration::from_secs(20));
    let walk = write(dir.path(), "walk.toml", &topology("seconds = 4.0", "give_up_s = 1.5"));
    let long = write(dir.path(), "long.toml", &topology("seconds = 60.0", "give_up_s = 1.5"));
    let actor_of = |file: &Path, name: &str| {
        Proc::spawn(dmcm().args(["actor", name, "--topology", file.to_str().unwrap(), "--json"]).args([
            "--mode",
            "client",
            "--connect",
            &endpoint,
        ]))
    };
    // A whole walk: latency measured at the robot, from its state to the targets back.
    let controller = actor_of(&walk, "controller");
    let robot = json(&actor_of(&walk, "robot").finish(Duration::from_secs(120)));
    let ctl = json(&controller.finish(Duration::from_secs(60)));
    let (r, c) = (&robot["actors"]["robot"]["summary"], &ctl["actors"]["controller"]["summary"]);
    assert_eq!(n(r, "steps"), 200, "{r}");
    assert!(n(r, "answered") >= 190, "states answered in time: {r}");
    assert!(r["fell_at_s"].is_null() && n(r, "damping_targets") == 0, "{r} {c}");
    eprintln!(
        "state to targets across processes: median {} ms, p99 {} ms, max {} ms; {} of {} answered, {} held",
        r["latency_ms_median"], r["latency_ms_p99"], r["latency_ms_max"], r["answered"], r["states_sent"], r["held"]
    );

    // The robot process SIGKILLed mid-walk: the controller damps it, then gives up.
    let controller = actor_of(&long, "controller");
    let mut robot = actor_of(&long, "robot");
    // Long enough for both to start and the walk to be under way.
    std::thread::sleep(Duration::from_secs(8));
    let child = robot.0.as_mut().unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    let ctl = json(&controller.finish(Duration::from_secs(60)));
    let c = &ctl["actors"]["controller"]["summary"];
    assert_eq!((c["damped"].as_str(), c["gave_up"].as_bool()), (Some("stale"), Some(true)), "{c}");
    assert!(n(c, "answered") > 0 && n(c, "damping_sent") >= 5, "{c}");
}

/// A lockstep walk of `seconds` recorded to `mcap`, on `rl` terrain `terrain`; with
/// `truth` its states carry the simulator's truth, without they are a real robot's.
fn recorded_walk(dir: &Path, name: &str, seconds: f64, terrain: u32, truth: bool) -> std::path::PathBuf {
    let robot = format!("seconds = {seconds}\nrealtime = false\nterrain = {terrain}\ntruth = {truth}");
    let file = write(dir, &format!("{name}.toml"), &topology(&robot, "give_up_s = 0.5"));
    let mcap = dir.join(format!("{name}.mcap"));
    let out = Proc::spawn(dmcm().args(["run", file.to_str().unwrap(), "--record", mcap.to_str().unwrap(), "--json"]))
        .finish(Duration::from_secs(120));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    mcap
}

const DYNAMICS: &str = "data/results/go1/grid-44x128-paper/dmcm-paper-1500.ckpt";

fn adapt_output(log: &Path, extra: &[&str]) -> std::process::Output {
    dmcm()
        .args(["go1", "adapt", "--log", log.to_str().unwrap(), "--dynamics", DYNAMICS, "--seconds", "10", "--json"])
        .args(extra)
        .output()
        .unwrap()
}

fn adapt(log: &Path, extra: &[&str]) -> serde_json::Value {
    let out = adapt_output(log, extra);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
}

#[test]
fn a_log_without_the_simulators_truth_adapts_on_the_policys_velocity_estimates() {
    let dir = tempfile::tempdir().unwrap();
    let with = recorded_walk(dir.path(), "sim", 11.0, 0, true);
    let without = recorded_walk(dir.path(), "real", 11.0, 0, false);
    let real = adapt(&without, &[]);
    assert_eq!((real["velocity"].as_str(), real["rows"].as_u64()), (Some("estimate"), Some(500)), "{real}");
    // The same lockstep walk: the truth reaches neither the policy's actions nor its
    // estimates (the estimator reads the measured columns only), so the rows agree.
    let estimated = adapt(&with, &["--velocity", "estimate"]);
    assert_eq!(real["flat"], estimated["flat"], "a real robot's log and the simulated one read through the estimates");
    let truth = adapt(&with, &[]);
    assert_eq!(truth["velocity"], "truth");
    assert_ne!(truth["flat"], real["flat"], "the estimates are not the truth");
    let out = adapt_output(&without, &["--velocity", "truth"]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("no state with `truth`"), "{e}");
}

#[test]
fn contexts_adapt_on_a_recorded_bridge_log_and_the_terrain_context_can_come_from_another() {
    let dir = tempfile::tempdir().unwrap();
    let (flat, waves) =
        (recorded_walk(dir.path(), "flat", 11.0, 0, true), recorded_walk(dir.path(), "waves", 11.0, 6, true));
    let (a, b) = (adapt(&flat, &[]), adapt(&waves, &[]));
    assert_eq!(a["velocity"], "truth", "{a}");
    // 10 s at 50 Hz: 500 rows, each a state, the targets that answered it, the next state.
    assert_eq!(
        (a["rows"].as_u64(), a["skipped"].as_u64(), a["points"].as_u64()),
        (Some(500), Some(0), Some(250)),
        "{a}"
    );
    let values = |v: &serde_json::Value, name: &str| {
        v["contexts"].as_array().unwrap().iter().find(|c| c["name"] == name).unwrap()["values"].clone()
    };
    assert_ne!(values(&a, "terrain"), values(&b, "terrain"), "two grounds, one terrain context");
    let mixed = adapt(&flat, &["--terrain-from", waves.to_str().unwrap()]);
    assert_eq!(values(&mixed, "terrain"), values(&b, "terrain"), "the terrain context from the other log");
    assert_eq!(values(&mixed, "robot"), values(&a, "robot"), "the robot context from its own");
    // A log too short for its points is refused, naming what it has.
    let out = dmcm()
        .args([
            "go1",
            "adapt",
            "--log",
            flat.to_str().unwrap(),
            "--dynamics",
            DYNAMICS,
            "--points",
            "400",
            "--seconds",
            "10",
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("500 usable steps") && e.contains("2 x 400 points"), "{e}");
}
