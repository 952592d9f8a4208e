//! The online loop as actors (issue 15): a Go1 walking a context policy streams its
//! transitions, the online context extractor adapts its robot context on a sliding
//! window and publishes it, and the policy acts on the newest at its next step; contexts
//! older than the bound are not used, and every such step is counted.

mod support;
use dmcm::Topology;
use std::path::Path;
use std::time::Duration;
use support::run_bounded;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// A 3 s walk of the shipped multi-DMCM policy (its start contexts adapted on a 10 s walk
/// of 200 points) and an extractor with a window of `window`, adapting every `every`.
fn topology(window: usize, every: usize, max_age_s: f64, contexts: &str) -> String {
    format!(
        r#"
run = "online-loop"
[[actor]]
name = "robot"
inputs = ["ctx.contexts"]
[actor.online_walker]
policy = "{ROOT}/data/results/go1/policy-variants/from-walk/dmcm-best.ckpt"
dynamics = "{ROOT}/data/results/go1/walker/dmcm-1500.ckpt"
context_policy = "{ROOT}/data/results/go1/walk/sweep/seed-1/walk-1500.ckpt"
context_s = 10.0
context_points = 200
condition = "walk_flat"
episode_s = 3.0
contexts = "{contexts}"
max_age_s = {max_age_s}

[[actor]]
name = "ctx"
inputs = ["robot.transitions", "robot.start_contexts"]
[actor.online_context]
checkpoint = "{ROOT}/data/results/go1/walker/dmcm-1500.ckpt"
window = {window}
every = {every}
adapt = ["robot"]
"#
    )
}

async fn run(text: &str) -> dmcm::RunReport {
    run_bounded(text, Duration::from_secs(240), "the online loop did not finish").await
}

fn count(s: &serde_json::Value, k: &str) -> u64 {
    s[k].as_u64().unwrap_or_else(|| panic!("no {k} in {s}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_policy_acts_on_contexts_adapted_on_its_own_live_transitions() {
    let report = run(&topology(50, 10, 0.5, "online")).await;
    let (robot, ctx) = (&report.actors["robot"].summary, &report.actors["ctx"].summary);
    assert_eq!(robot["survived"], true, "{robot}");
    let steps = count(robot, "transitions_sent");
    assert_eq!(steps, 150, "3 s at 50 Hz: {robot}");
    // Every transition the robot sent reached the extractor, which adapted once its
    // window was full and then every 10 transitions.
    assert_eq!(count(ctx, "transitions"), steps, "{ctx}");
    assert_eq!(count(ctx, "updates"), (steps - 50) / 10 + 1, "{ctx}");
    // Every step read its contexts one way, and none before the first window was full.
    let reads = ["fresh_reads", "stale_reads", "before_first_reads"].map(|k| count(robot, k));
    assert_eq!(reads.iter().sum::<u64>(), steps, "{robot}");
    assert!(reads[2] >= 50, "contexts were used before 50 transitions could fill the window: {robot}");
    assert!(reads[0] > 0 && count(robot, "contexts_used") > 0, "no online context was acted on: {robot}");
    assert!(count(robot, "contexts_received") <= count(ctx, "updates"), "{robot}");
    // A context is used after the transition it was adapted on, never before.
    assert!(robot["latency_steps_median"].as_f64().unwrap() >= 0.0, "{robot}");
    assert!(robot["latency_ms_median"].as_f64().unwrap() > 0.0, "{robot}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn contexts_older_than_the_bound_are_not_used_and_every_such_step_is_counted() {
    // Updates every 25 transitions (0.5 s), contexts stale after 0.1 s: most steps between
    // two updates must fall back to the start contexts.
    let report = run(&topology(50, 25, 0.1, "online")).await;
    let robot = &report.actors["robot"].summary;
    let steps = count(robot, "transitions_sent");
    let (fresh, stale, before) =
        (count(robot, "fresh_reads"), count(robot, "stale_reads"), count(robot, "before_first_reads"));
    assert_eq!(fresh + stale + before, steps, "{robot}");
    // Each update can be fresh for at most 0.1 s (5 steps, 6 counting both ends).
    let updates = count(robot, "contexts_received");
    assert!(updates >= 1, "{robot}");
    assert!(fresh <= 6 * updates, "{fresh} fresh reads from {updates} updates fresh for 0.1 s each: {robot}");
    assert!(stale > 0 && stale >= steps - before - 6 * updates, "{robot}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_policy_with_fixed_contexts_ignores_the_stream() {
    let report = run(&topology(50, 10, 0.5, "fixed")).await;
    let robot = &report.actors["robot"].summary;
    assert_eq!(count(robot, "transitions_sent"), 150, "{robot}");
    assert_eq!((count(robot, "fresh_reads"), count(robot, "contexts_used")), (0, 0), "{robot}");
}

#[tokio::test]
async fn an_extractor_told_to_adapt_a_context_the_model_lacks_is_refused_naming_it() {
    let text = topology(50, 10, 0.5, "online").replace(r#"adapt = ["robot"]"#, r#"adapt = ["payload"]"#);
    let t = Topology::parse(Path::new("online.toml"), &text).unwrap();
    let ctx = t.actor("ctx").unwrap();
    let cfg = match &ctx.kind {
        dmcm::registry::ActorKind::OnlineContext(c) => (**c).clone(),
        other => panic!("ctx is {}", other.name()),
    };
    let ctx = dmcm_common::actor::Ctx {
        run: "online-loop".into(),
        kind: "online_context",
        id: "ctx".into(),
        incarnation: 0,
        faults: Default::default(),
    };
    let err = <dmcm_actors::online_context::OnlineContext as dmcm_common::actor::Actor>::new(&cfg, &ctx)
        .err()
        .expect("an unknown context was accepted")
        .to_string();
    assert!(err.contains("\"payload\"") && err.contains("robot"), "{err}");
}
