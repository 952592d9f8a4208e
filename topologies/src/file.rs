//! The topology file. Unknown fields anywhere are errors that name the file, the line
//! and the field; so are references to actors or streams that do not exist.

use crate::registry::{ActorEntry, ActorKind};
use dmcm_common::actor::{FaultPlan, InputSpec, Wiring};
use dmcm_common::topics;
use serde::Deserialize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TopologyFile {
    /// The run name: the second segment of every key.
    run: String,
    /// How long an actor waits for all its peers to come up.
    #[serde(default = "default_start_timeout_s")]
    start_timeout_s: f64,
    #[serde(rename = "actor", default)]
    actors: Vec<ActorEntry>,
}

fn default_start_timeout_s() -> f64 {
    60.0
}

#[derive(Debug, thiserror::Error)]
pub enum TopologyError {
    #[error("{path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}:{line}: actor `{actor}`: {message}")]
    Invalid { path: PathBuf, line: usize, actor: String, message: String },
    #[error("{path}: no actor named `{name}` (actors: {known})")]
    NoSuchActor { path: PathBuf, name: String, known: String },
}

/// One actor of a resolved topology.
#[derive(Clone, Debug)]
pub struct ActorSpec {
    pub name: String,
    pub kind: ActorKind,
    pub host: Option<String>,
    pub wiring: Wiring,
}

/// A parsed and resolved topology.
#[derive(Clone, Debug)]
pub struct Topology {
    pub path: PathBuf,
    pub run: String,
    pub actors: Vec<ActorSpec>,
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// The topology files (`.toml`) under `dir`, its folders included (the shipped ones are
/// grouped by purpose), sorted.
pub fn topology_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
        for entry in std::fs::read_dir(dir)? {
            let path = entry?.path();
            if path.is_dir() {
                walk(&path, out)?;
            } else if path.extension().is_some_and(|x| x == "toml") {
                out.push(path);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, &mut out)?;
    out.sort();
    Ok(out)
}

impl Topology {
    pub fn load(path: &Path) -> Result<Self, TopologyError> {
        let text = std::fs::read_to_string(path).map_err(|source| TopologyError::Read { path: path.into(), source })?;
        Self::parse(path, &text)
    }

    pub fn parse(path: &Path, text: &str) -> Result<Self, TopologyError> {
        let file: TopologyFile =
            toml::from_str(text).map_err(|e| TopologyError::Parse { path: path.into(), message: e.to_string() })?;
        topics::Topic::new(&file.run, topics::Plane::Data, "x", "x", "x", 1)
            .map_err(|e| TopologyError::Parse { path: path.into(), message: format!("run: {e}") })?;
        let invalid = |entry: &ActorEntry, message: String| TopologyError::Invalid {
            path: path.into(),
            line: line_of(text, entry.name.span().start),
            actor: entry.name.get_ref().clone(),
            message,
        };

        // Kinds first, so inputs can be checked against the outputs of their sources.
        let mut kinds = Vec::new();
        let mut names = BTreeSet::new();
        for entry in &file.actors {
            let mut present = entry.kinds();
            if present.len() != 1 {
                let all = ActorKind::NAMES.join(", ");
                return Err(invalid(
                    entry,
                    format!("needs exactly one kind table ([actor.KIND], KIND one of {all}), has {}", present.len()),
                ));
            }
            let name = entry.name.get_ref();
            topics::Topic::new(&file.run, topics::Plane::Data, "x", name, "x", 1)
                .map_err(|e| invalid(entry, e.to_string()))?;
            if !names.insert(name.clone()) {
                return Err(invalid(entry, "the name is used twice".into()));
            }
            kinds.push(present.remove(0));
        }

        let peers: Vec<String> = file
            .actors
            .iter()
            .zip(&kinds)
            .map(|(e, k)| topics::alive_key(&file.run, k.name(), e.name.get_ref()))
            .collect();
        let mut actors = Vec::new();
        for (entry, kind) in file.actors.iter().zip(&kinds) {
            let mut inputs = Vec::new();
            for input in &entry.inputs {
                let (from, stream) = input
                    .split_once('.')
                    .ok_or_else(|| invalid(entry, format!("input `{input}` is not of the form `actor.stream`")))?;
                let idx = file
                    .actors
                    .iter()
                    .position(|e| e.name.get_ref() == from)
                    .ok_or_else(|| invalid(entry, format!("input `{input}`: no actor named `{from}`")))?;
                let outputs = kinds[idx].outputs();
                let spec = outputs.iter().find(|o| o.stream == stream).ok_or_else(|| {
                    let have: Vec<&str> = outputs.iter().map(|o| o.stream.as_str()).collect();
                    invalid(entry, format!("input `{input}`: `{from}` has no stream `{stream}` (it has {have:?})"))
                })?;
                let ports = kind.inputs();
                let port = ports.iter().find(|p| p.schema == spec.schema).ok_or_else(|| {
                    let reads: Vec<String> = ports.iter().map(|p| p.schema.to_string()).collect();
                    let reads = if reads.is_empty() { "no inputs".to_string() } else { reads.join(" or ") };
                    invalid(
                        entry,
                        format!(
                            "input `{input}`: `{from}` ({}) publishes {} on `{stream}`, but `{}` ({}) reads {reads}",
                            kinds[idx].name(),
                            spec.schema,
                            entry.name.get_ref(),
                            kind.name()
                        ),
                    )
                })?;
                inputs.push(InputSpec {
                    from_kind: kinds[idx].name().into(),
                    from_id: from.into(),
                    stream: spec.clone(),
                    retained: port.retained,
                });
            }
            for sender in kind.named_senders() {
                if !inputs.iter().any(|i| i.from_id == sender) {
                    let wired: Vec<&str> = inputs.iter().map(|i| i.from_id.as_str()).collect();
                    return Err(invalid(
                        entry,
                        format!("its config names `{sender}` as a sender, but no input comes from it (inputs from {wired:?})"),
                    ));
                }
            }
            let me = entry.name.get_ref();
            let downstream = file
                .actors
                .iter()
                .filter(|e| e.inputs.iter().any(|i| i.split_once('.').map(|(a, _)| a) == Some(me.as_str())))
                .map(|e| e.name.get_ref().clone())
                .collect();
            let spec = ActorSpec {
                name: me.clone(),
                kind: kind.clone(),
                host: entry.host.clone(),
                wiring: Wiring {
                    run: file.run.clone(),
                    id: me.clone(),
                    inputs,
                    downstream,
                    peers: peers.clone(),
                    supervision: entry.restart.clone().unwrap_or_default(),
                    start_timeout: Duration::from_secs_f64(file.start_timeout_s.max(0.0)),
                    faults: FaultPlan::default(),
                },
            };
            // Refused here, before anything starts, rather than when the actor starts.
            if let Some(problem) = spec.wiring.state_dir_problem() {
                return Err(invalid(entry, problem));
            }
            actors.push(spec);
        }
        Ok(Self { path: path.into(), run: file.run, actors })
    }

    /// The same topology with failures planned for one actor's first incarnation (tests:
    /// a topology file has no way to ask for them).
    pub fn with_faults(mut self, name: &str, faults: FaultPlan) -> Result<Self, TopologyError> {
        let known = self.actors.iter().map(|a| a.name.clone()).collect::<Vec<_>>().join(", ");
        match self.actors.iter_mut().find(|a| a.name == name) {
            Some(a) => a.wiring.faults = faults,
            None => return Err(TopologyError::NoSuchActor { path: self.path.clone(), name: name.into(), known }),
        }
        Ok(self)
    }

    pub fn actor(&self, name: &str) -> Result<&ActorSpec, TopologyError> {
        self.actors.iter().find(|a| a.name == name).ok_or_else(|| TopologyError::NoSuchActor {
            path: self.path.clone(),
            name: name.into(),
            known: self.actors.iter().map(|a| a.name.as_str()).collect::<Vec<_>>().join(", "),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
run = "t1"
[[actor]]
name = "src"
[actor.sine_source]
tasks = 3
[[actor]]
name = "stats"
inputs = ["src.task"]
[actor.task_stats]
"#;

    #[test]
    fn resolves_inputs_and_downstream() {
        let t = Topology::parse(Path::new("t.toml"), GOOD).unwrap();
        assert_eq!(t.actor("src").unwrap().wiring.downstream, vec!["stats"]);
        let input = &t.actor("stats").unwrap().wiring.inputs[0];
        assert_eq!((input.from_kind.as_str(), input.stream.stream.as_str()), ("sine_source", "task"));
    }

    #[test]
    fn unknown_field_names_file_line_and_field() {
        let bad = GOOD.replace("tasks = 3", "tasks = 3\ntaks = 4");
        let e = Topology::parse(Path::new("bad.toml"), &bad).unwrap_err().to_string();
        assert!(e.starts_with("bad.toml: "), "{e}");
        assert!(e.contains("taks") && e.contains("line 7"), "{e}");
    }

    #[test]
    fn an_input_of_another_schema_fails_naming_both() {
        let bad = r#"
run = "t2"
[[actor]]
name = "learner"
[actor.meta_learner]
steps = 1
[actor.meta_learner.source.sine]
family = "two_factor"
shots = 5
[actor.meta_learner.meta]
method = "cavia"
inner_lr = 0.1
contexts = [{ name = "c", dim = 2, factors = ["A", "P"] }]
[[actor]]
name = "stats"
inputs = ["learner.checkpoint"]
[actor.task_stats]
"#;
        let e = Topology::parse(Path::new("wired.toml"), bad).unwrap_err().to_string();
        assert!(e.starts_with("wired.toml:15: actor `stats`: input `learner.checkpoint`"), "{e}");
        assert!(e.contains("`learner` (meta_learner) publishes dmcm.ModelCheckpoint v2"), "{e}");
        assert!(e.contains("`stats` (task_stats) reads dmcm.Task v1"), "{e}");
    }

    #[test]
    fn the_learners_task_input_is_retained_and_the_reducers_is_not() {
        let text = format!(
            "{GOOD}{}",
            r#"
[[actor]]
name = "learner"
inputs = ["src.task"]
[actor.meta_learner]
steps = 1
[actor.meta_learner.source.inputs]
points = 1
[actor.meta_learner.meta]
method = "cavia"
inner_lr = 0.1
contexts = [{ name = "c", dim = 2, factors = ["A", "P"] }]
"#
        );
        let t = Topology::parse(Path::new("t.toml"), &text).unwrap();
        assert!(t.actor("learner").unwrap().wiring.inputs[0].retained);
        assert!(!t.actor("stats").unwrap().wiring.inputs[0].retained);
    }

    #[test]
    fn an_evaluation_sender_that_is_not_wired_in_is_named() {
        let learner = r#"
[[actor]]
name = "learner"
inputs = ["src.task"]
[actor.meta_learner]
steps = 1
[actor.meta_learner.source.inputs]
points = 1
eval_from = "EVAL"
[actor.meta_learner.meta]
method = "cavia"
inner_lr = 0.1
contexts = [{ name = "c", dim = 2, factors = ["A", "P"] }]
"#;
        let wired = format!("{GOOD}{}", learner.replace("EVAL", "src"));
        assert!(Topology::parse(Path::new("t.toml"), &wired).is_ok());
        let bad = format!("{GOOD}{}", learner.replace("EVAL", "eval_data"));
        let e = Topology::parse(Path::new("t.toml"), &bad).unwrap_err().to_string();
        assert!(e.starts_with("t.toml:13: actor `learner`: its config names `eval_data` as a sender"), "{e}");
        assert!(e.contains(r#"inputs from ["src"]"#), "{e}");
    }

    #[test]
    fn dangling_input_is_named() {
        let bad = GOOD.replace("src.task", "src.weights");
        let e = Topology::parse(Path::new("t.toml"), &bad).unwrap_err().to_string();
        assert!(e.contains("t.toml:8: actor `stats`") && e.contains("no stream `weights`"), "{e}");
    }
}
