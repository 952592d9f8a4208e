//! The meta-learner actor in a topology: it trains, publishes metrics and checkpoints on
//! the bus, keeps the last good checkpoint on disk, resumes from it, and stops cleanly
//! (keeping that checkpoint) when the loss turns non-finite.

use dmcm::{run_in_process, Topology};
use dmcm_actors::meta::Learner;
use dmcm_common::actor::FaultPlan;
use dmcm_common::bus::{InProcessBus, Qos, SharedBus};
use dmcm_common::codec;
use dmcm_common::schema::ModelCheckpoint;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

fn topology(dir: &Path, extra: &str) -> String {
    format!(
        r#"
run = "meta"
[[actor]]
name = "learner"
[actor.meta_learner]
steps = 20
metrics_every = 5
checkpoint_every = 10
checkpoint_path = "{ck}"
eval_tasks = 50
{extra}
[actor.meta_learner.source.sine]
family = "two_factor"
shots = 5
[actor.meta_learner.meta]
method = "dmcm"
inner_steps = 3
inner_lr = 0.1
tasks_per_step = 12
warmup = 4
recombination = true
eval_rounds = 2
seed = 4
contexts = [
  {{ name = "amplitude", dim = 3, factors = ["A"] }},
  {{ name = "phase", dim = 3, factors = ["P"] }},
]
"#,
        ck = dir.join("learner.ckpt").display()
    )
}

async fn run(text: &str, faults: FaultPlan) -> (dmcm::RunReport, Vec<ModelCheckpoint>) {
    let t = Topology::parse(Path::new("meta.toml"), text).unwrap().with_faults("learner", faults).unwrap();
    let bus: SharedBus = Arc::new(InProcessBus::new());
    let mut sub = bus.subscribe("dmcm/meta/model/**", Qos::Reliable { depth: 64 }).await.unwrap();
    let report = run_in_process(&t, bus).await.unwrap();
    let mut cks = vec![];
    while let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(200), sub.recv()).await {
        cks.push(codec::open(&m.payload).unwrap().decode::<ModelCheckpoint>().unwrap());
    }
    (report, cks)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trains_publishes_checkpoints_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let (report, cks) = run(&topology(dir.path(), ""), FaultPlan::default()).await;
    let s = &report.actors["learner"].summary;
    assert_eq!(s["steps"], 20, "{s}");
    assert!(s["eval_mse"].as_f64().unwrap().is_finite(), "{s}");
    assert_eq!(cks.iter().map(|c| c.step).collect::<Vec<_>>(), vec![10, 20], "checkpoints on the bus");
    let on_disk = ModelCheckpoint::read(&dir.path().join("learner.ckpt")).unwrap();
    assert_eq!(on_disk, cks[1], "the file holds the newest checkpoint");
    let (learner, factors) = Learner::from_checkpoint(&cks[0]).unwrap();
    assert_eq!((learner.step, factors), (10, vec!["A".to_string(), "P".to_string()]));

    // Resuming from step 20 and training to 30 continues the same run.
    let resume = format!("resume_from = \"{}\"", dir.path().join("learner.ckpt").display());
    let text = topology(dir.path(), &resume).replace("steps = 20", "steps = 30");
    let (report, cks) = run(&text, FaultPlan::default()).await;
    let s = &report.actors["learner"].summary;
    assert_eq!((s["resumed_at"].as_u64(), s["steps"].as_u64()), (Some(20), Some(30)), "{s}");
    assert_eq!(cks.last().map(|c| c.step), Some(30));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let nan = FaultPlan { nan_targets_at_step: Some(13), ..FaultPlan::default() };
    let (report, cks) = run(&topology(dir.path(), ""), nan).await;
    let s = &report.actors["learner"].summary;
    let why = s["stopped"].as_str().expect("a diagnostic");
    assert!(why.contains("meta-step 13") && why.contains("non-finite"), "{why}");
    assert_eq!(s["steps"], 13, "{s}");
    assert_eq!(cks.iter().map(|c| c.step).collect::<Vec<_>>(), vec![10]);
    let on_disk = ModelCheckpoint::read(&dir.path().join("learner.ckpt")).unwrap();
    assert_eq!(on_disk.step, 10, "the last good checkpoint stays on disk");
    let (learner, _) = Learner::from_checkpoint(&on_disk).unwrap();
    assert!(learner
        .weights
        .all()
        .iter()
        .all(|t| f64::try_from(t.isfinite().all().to_kind(tch::Kind::Double)).unwrap() == 1.0));
}

#[test]
fn an_unknown_setting_names_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let text = topology(dir.path(), "").replace("inner_lr = 0.1", "inner_lr = 0.1\ninner_rate = 3");
    let err = Topology::parse(Path::new("meta.toml"), &text).err().unwrap().to_string();
    assert!(err.contains("meta.toml") && err.contains("inner_rate"), "{err}");
}

#[tokio::test]
async fn a_device_that_is_not_there_fails_the_learner_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let t = Topology::parse(Path::new("meta.toml"), &topology(dir.path(), "device = \"cuda:4096\"")).unwrap();
    let e = run_in_process(&t, Arc::new(InProcessBus::new())).await.unwrap_err().to_string();
    assert!(e.contains("device \"cuda:4096\" was asked for, but"), "{e}");
    assert!(!dir.path().join("learner.ckpt").exists(), "nothing trained, nothing written");
    let bad = topology(dir.path(), "device = \"tpu\"");
    let e = Topology::parse(Path::new("meta.toml"), &bad).unwrap_err().to_string();
    assert!(e.contains("device \"tpu\" is not one of"), "{e}");
}

#[tokio::test]
async fn evaluation_along_training_gives_a_curve_that_ends_at_the_final_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("curve.csv");
    let extra = format!("eval_every = 10\ncurve_csv = \"{}\"", csv.display());
    let (report, _) = run(&topology(dir.path(), &extra), FaultPlan::default()).await;
    let s = &report.actors["learner"].summary;
    let curve = s["curve"].as_array().unwrap();
    assert_eq!(curve.iter().map(|p| p["step"].as_u64().unwrap()).collect::<Vec<_>>(), vec![10, 20]);
    assert_eq!(curve[1]["eval_mse"], s["eval_mse"], "the last point is the final evaluation of the same model");
    assert_ne!(curve[0]["eval_mse"], curve[1]["eval_mse"], "training moved the model between the points");
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3, "{text}");
    assert!(lines[0].starts_with("step,self_adapted,self_adapted_ci95,recombined"), "{text}");
    assert!(lines[2].starts_with(&format!("20,{}", s["eval_mse"].as_f64().unwrap())), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resume_goes_on_from_the_checkpoint_file_and_keeps_one_curve() {
    let (split, whole) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let extra =
        |dir: &Path| format!("resume = true\neval_every = 10\ncurve_csv = \"{}\"", dir.join("curve.csv").display());
    // No checkpoint yet: `resume` starts fresh.
    let (report, _) = run(&topology(split.path(), &extra(split.path())), FaultPlan::default()).await;
    assert_eq!(report.actors["learner"].summary["resumed_at"], 0);
    // An evaluation after the last checkpoint (a run stopped between the two) is not kept.
    let csv = split.path().join("curve.csv");
    let mut text = std::fs::read_to_string(&csv).unwrap();
    text.push_str("25,9,9,,,,,,\n");
    std::fs::write(&csv, text).unwrap();

    // Started again with more steps, the same topology goes on from step 20.
    let (report, _) =
        run(&topology(split.path(), &extra(split.path())).replace("steps = 20", "steps = 30"), FaultPlan::default())
            .await;
    let s = &report.actors["learner"].summary;
    assert_eq!((s["resumed_at"].as_u64(), s["steps"].as_u64()), (Some(20), Some(30)), "{s}");
    let steps = |s: &serde_json::Value| {
        s["curve"].as_array().unwrap().iter().map(|p| p["step"].as_u64().unwrap()).collect::<Vec<_>>()
    };
    assert_eq!(steps(s), vec![10, 20, 30], "one curve over both starts, without the stale row");

    // It repeats an uninterrupted run of 30 steps, curve file and all.
    let (report, _) =
        run(&topology(whole.path(), &extra(whole.path())).replace("steps = 20", "steps = 30"), FaultPlan::default())
            .await;
    assert_eq!(report.actors["learner"].summary["curve"], s["curve"]);
    let read = |d: &Path| std::fs::read_to_string(d.join("curve.csv")).unwrap();
    assert_eq!(read(split.path()), read(whole.path()));
}

#[test]
fn resume_needs_a_checkpoint_path_and_excludes_resume_from() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = |extra: &str, ck: bool| {
        let mut text = topology(dir.path(), extra);
        if !ck {
            text = text.lines().filter(|l| !l.starts_with("checkpoint_path")).collect::<Vec<_>>().join("\n");
        }
        let t = Topology::parse(Path::new("meta.toml"), &text).unwrap();
        let dmcm::registry::ActorKind::MetaLearner(c) = &t.actors[0].kind else { panic!("not a meta-learner") };
        c.resume_path().map_err(|e| e.to_string())
    };
    assert!(cfg("resume = true", false).unwrap_err().contains("needs a checkpoint_path"));
    assert!(cfg("resume = true\nresume_from = \"x.ckpt\"", true).unwrap_err().contains("both resume_from and resume"));
    assert_eq!(cfg("resume = true", true).unwrap(), None, "no file yet: fresh weights");
}
