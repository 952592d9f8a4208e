//! docs/configuration.md is generated from the config types: every actor kind's settings
//! (nested tables included) with their types and doc comments, read from the structs'
//! source, and their defaults, read by deserializing the smallest valid table of each kind
//! and serializing it back. The test fails when the file differs from what the types say
//! now; `DMCM_WRITE_DOCS=1 cargo test --test config_reference` writes it anew.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// One field of a config struct, as its source declares it.
struct Field {
    name: String,
    ty: String,
    doc: String,
}

/// A struct's fields, or an enum's variants (name, the type a variant holds).
enum Def {
    Struct(Vec<Field>),
    Enum(Vec<(String, Option<String>, String)>),
}

/// Every `pub struct` / `pub enum` of the workspace's sources, by name (a name may be
/// defined in several files).
struct Index {
    defs: HashMap<String, Vec<(PathBuf, Def)>>,
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn snake(name: &str) -> String {
    let mut out = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_uppercase() && i > 0 {
            out.push('_');
        }
        out.extend(c.to_lowercase());
    }
    out
}

impl Index {
    fn new(root: &Path) -> Index {
        let mut files = Vec::new();
        for d in ["actors", "common"] {
            rust_files(&root.join(d), &mut files);
        }
        let mut defs: HashMap<String, Vec<(PathBuf, Def)>> = HashMap::new();
        for f in files {
            let text = std::fs::read_to_string(&f).unwrap();
            let lines: Vec<&str> = text.lines().collect();
            for (i, line) in lines.iter().enumerate() {
                let (kind, rest) = if let Some(r) = line.strip_prefix("pub struct ") {
                    ("struct", r)
                } else if let Some(r) = line.strip_prefix("pub enum ") {
                    ("enum", r)
                } else {
                    continue;
                };
                let Some(name) = rest.strip_suffix(" {") else { continue };
                if name.contains('<') {
                    continue;
                }
                let body = &lines[i + 1..lines[i + 1..].iter().position(|l| *l == "}").map_or(i + 1, |e| i + 1 + e)];
                let def = if kind == "struct" { Def::Struct(fields(body)) } else { Def::Enum(variants(body)) };
                defs.entry(name.to_string()).or_default().push((f.clone(), def));
            }
        }
        Index { defs }
    }

    /// `name`'s definition, the one nearest `near` (its file, then its crate) where
    /// several share the name.
    fn get(&self, name: &str, near: &Path) -> Option<(&Path, &Def)> {
        let all = self.defs.get(name)?;
        let score = |p: &Path| {
            if p == near {
                0
            } else if p.parent() == near.parent() {
                1
            } else {
                2
            }
        };
        all.iter().min_by_key(|(p, _)| score(p)).map(|(p, d)| (p.as_path(), d))
    }
}

/// The doc comment lines above each `pub name: Type,` of a struct body.
fn fields(body: &[&str]) -> Vec<Field> {
    let mut out = Vec::new();
    let mut doc: Vec<String> = Vec::new();
    for line in body {
        let t = line.trim();
        if let Some(d) = t.strip_prefix("///") {
            doc.push(d.trim().to_string());
        } else if t.starts_with("#[") || t.is_empty() || t.starts_with("//") {
            if t.starts_with("#[serde(skip") {
                doc.push("\u{0}skip".into());
            }
        } else if let Some(decl) = t.strip_prefix("pub ") {
            if let Some((name, ty)) = decl.split_once(": ") {
                if !doc.iter().any(|d| d == "\u{0}skip") {
                    out.push(Field {
                        name: name.to_string(),
                        ty: ty.trim_end_matches(',').to_string(),
                        doc: doc.join(" "),
                    });
                }
            }
            doc.clear();
        } else {
            doc.clear();
        }
    }
    out
}

/// An enum's variants: name, the type a tuple variant holds, the doc comment.
fn variants(body: &[&str]) -> Vec<(String, Option<String>, String)> {
    let mut out = Vec::new();
    let mut doc: Vec<String> = Vec::new();
    for line in body {
        let t = line.trim();
        if let Some(d) = t.strip_prefix("///") {
            doc.push(d.trim().to_string());
        } else if t.starts_with("#[") || t.is_empty() {
        } else {
            let t = t.trim_end_matches(',');
            let (name, held) = match t.split_once('(') {
                Some((n, h)) => (n.to_string(), Some(h.trim_end_matches(')').to_string())),
                None => (t.split_whitespace().next().unwrap_or("").to_string(), None),
            };
            if name.chars().next().is_some_and(char::is_uppercase) {
                out.push((name, held, doc.join(" ")));
            }
            doc.clear();
        }
    }
    out
}

/// The type a field names once `Option`, `Vec` and `Box` are taken off.
fn inner(ty: &str) -> &str {
    let mut t = ty;
    for w in ["Option<", "Vec<", "Box<"] {
        if let Some(r) = t.strip_prefix(w) {
            t = r.strip_suffix('>').unwrap_or(r);
        }
    }
    t.rsplit("::").next().unwrap_or(t)
}

fn lookup<'a>(v: &'a toml::Value, path: &[String]) -> Option<&'a toml::Value> {
    path.iter().try_fold(v, |v, k| v.get(k))
}

fn show(v: &toml::Value) -> String {
    let s = v.to_string();
    if s.len() > 60 {
        format!("{}...", &s[..57])
    } else {
        s
    }
}

/// The rows of one struct's settings under `prefix`, nested structs and enum variants
/// that hold a struct expanded under their own prefix.
#[allow(clippy::too_many_arguments)]
fn rows(
    index: &Index,
    ty: &str,
    file: &Path,
    prefix: &[String],
    defaults: &toml::Value,
    given: &toml::Value,
    out: &mut Vec<String>,
    depth: usize,
) {
    let Some((file, Def::Struct(fields))) = index.get(ty, file) else {
        panic!("no struct {ty} near {}", file.display())
    };
    let file = file.to_path_buf();
    for f in fields {
        let mut path = prefix.to_vec();
        path.push(f.name.clone());
        let key = path.join(".");
        let optional = f.ty.starts_with("Option<");
        let default = if lookup(given, &path).is_some() {
            "required".to_string()
        } else {
            lookup(defaults, &path).map(show).unwrap_or_else(|| if optional { "none".into() } else { "-".into() })
        };
        let nested = inner(&f.ty);
        let (shown_ty, expand) = match index.get(nested, &file) {
            Some((_, Def::Struct(_))) if depth < 4 => (format!("table ({nested})"), Some(nested.to_string())),
            Some((_, Def::Enum(vs))) if vs.iter().all(|v| v.1.is_none()) => {
                (vs.iter().map(|v| format!("`{}`", snake(&v.0))).collect::<Vec<_>>().join(" \\| "), None)
            }
            Some((_, Def::Enum(vs))) => (
                format!("one of: {}", vs.iter().map(|v| format!("`{}`", snake(&v.0))).collect::<Vec<_>>().join(", ")),
                None,
            ),
            _ => (format!("`{}`", f.ty), None),
        };
        // A table's default is its settings', listed below it.
        let default =
            if expand.is_some() && default != "required" && default != "none" { "below".into() } else { default };
        out.push(format!("| `{key}` | {shown_ty} | {} | {} |", code(&default), f.doc.replace('|', "\\|")));
        if let Some(n) = expand {
            rows(index, &n, &file, &path, defaults, given, out, depth + 1);
        }
        // An enum whose variants hold structs: each variant's table under its name.
        if let Some((efile, Def::Enum(vs))) = index.get(nested, &file) {
            let efile = efile.to_path_buf();
            for (v, held, doc) in vs {
                let Some(held) = held else { continue };
                let mut vpath = path.clone();
                vpath.push(snake(v));
                out.push(format!("| `{}` | table ({held}) | | {} |", vpath.join("."), doc.replace('|', "\\|")));
                if matches!(index.get(inner(held), &efile), Some((_, Def::Struct(_)))) {
                    rows(index, inner(held), &efile, &vpath, defaults, given, out, depth + 1);
                }
            }
        }
    }
}

fn code(s: &str) -> String {
    match s {
        "required" | "none" | "-" | "below" => s.to_string(),
        s => format!("`{}`", s.replace('|', "\\|")),
    }
}

/// Each kind: its table name, its config type, the file that defines it, and the
/// smallest table that parses (its settings are the required ones).
type Parse = fn(&str) -> toml::Value;

fn parse<T: serde::de::DeserializeOwned + serde::Serialize>(text: &str) -> toml::Value {
    let cfg: T = toml::from_str(text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    toml::Value::try_from(&cfg).unwrap()
}

fn kinds() -> Vec<(&'static str, &'static str, &'static str, &'static str, Parse)> {
    use dmcm_actors as a;
    vec![
        ("sine_source", "SineSourceConfig", "actors/src/sine_source.rs", "tasks = 10", parse::<a::sine_source::SineSourceConfig>),
        ("load_source", "LoadSourceConfig", "actors/src/load_source.rs", "tasks = 10", parse::<a::load_source::LoadSourceConfig>),
        ("dataset_source", "DatasetSourceConfig", "actors/src/dataset_source.rs", "dataset = \"DATASET.mcap\"", parse::<a::dataset_source::DatasetSourceConfig>),
        ("task_stats", "TaskStatsConfig", "actors/src/task_stats.rs", "", parse::<a::task_stats::TaskStatsConfig>),
        (
            "meta_learner",
            "MetaLearnerConfig",
            "actors/src/meta_learner.rs",
            "steps = 100\n[meta]\nmethod = \"dmcm\"\ninner_lr = 0.1\n[source.sine]\nfamily = \"two_factor\"\nshots = 10",
            parse::<a::meta_learner::MetaLearnerConfig>,
        ),
        ("collector", "CollectorConfig", "actors/src/collector.rs", "", parse::<a::collector::CollectorConfig>),
        ("context_extractor", "ContextExtractorConfig", "actors/src/context_extractor.rs", "points = 100", parse::<a::context_extractor::ContextExtractorConfig>),
        ("ppo_learner", "PpoLearnerConfig", "actors/src/ppo_learner.rs", "iterations = 10\ncontexts = \"none\"\n[env]\nproperty_sets = 4\nenvs = 16", parse::<a::ppo_learner::PpoLearnerConfig>),
        ("ppo_rollout_worker", "RolloutWorkerConfig", "actors/src/ppo_rollout_worker.rs", "worker = 0\n[env]\nproperty_sets = 4\nenvs = 16", parse::<a::ppo_rollout_worker::RolloutWorkerConfig>),
        (
            "online_walker",
            "OnlineWalkerConfig",
            "actors/src/online_walker.rs",
            "policy = \"POLICY.ckpt\"\ncondition = \"change_6kg_flat\"",
            parse::<a::online_walker::OnlineWalkerConfig>,
        ),
        ("online_context", "OnlineContextConfig", "actors/src/online_context.rs", "checkpoint = \"MODEL.ckpt\"\nwindow = 300\nevery = 10\nadapt = [\"robot\"]", parse::<a::online_context::OnlineContextConfig>),
        ("go1_controller", "Go1ControllerConfig", "actors/src/go1_controller.rs", "policy = \"POLICY.ckpt\"", parse::<a::go1_controller::Go1ControllerConfig>),
        ("mujoco_robot", "MujocoRobotConfig", "actors/src/mujoco_robot.rs", "seconds = 20.0", parse::<a::mujoco_robot::MujocoRobotConfig>),
    ]
}

fn generate(root: &Path) -> String {
    let index = Index::new(root);
    let mut out = String::from(
        "# Configuration reference\n\n\
         Every setting of every actor kind in a topology file, with its type, its default and\n\
         what it does. An actor's entry names it and its kind's table:\n\n\
         ```toml\n[[actor]]\nname = \"learner\"        # its name in keys, wiring and `dmcm actor NAME`\n\
         host = \"any\"            # where it is meant to run (a record, not a placement)\n\
         inputs = [\"data.task\"]  # streams it reads: `actor.stream`\n\
         [actor.meta_learner]     # exactly one kind table\n```\n\n\
         Nested tables are written `[actor.KIND.TABLE]` (or inline). \"required\" settings have no\n\
         default; \"none\" is an optional setting left out. Unknown settings are refused, naming\n\
         the file, line and setting. This file is generated from the config types by\n\
         `DMCM_WRITE_DOCS=1 cargo test --test config_reference` (types and doc comments from\n\
         their source, defaults by parsing the smallest table of each kind); `make test` fails\n\
         when it no longer matches them.\n",
    );
    for (kind, ty, file, minimal, parse) in kinds() {
        let defaults = parse(minimal);
        let given: toml::Value = toml::from_str(minimal).unwrap();
        let about = dmcm::registry::ActorKind::ABOUT.iter().find(|(n, _)| *n == kind).map_or("", |(_, a)| *a);
        let about = about.chars().take(1).flat_map(char::to_uppercase).chain(about.chars().skip(1)).collect::<String>();
        out.push_str(&format!("\n## `{kind}`\n\n{about}: `{ty}` (`{file}`).\n\n| setting | type | default | what it does |\n|---|---|---|---|\n"));
        let mut lines = Vec::new();
        rows(&index, ty, &root.join(file), &[], &defaults, &given, &mut lines, 0);
        out.push_str(&lines.join("\n"));
        out.push('\n');
    }
    out
}

#[test]
fn the_configuration_reference_is_what_the_config_types_say() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let generated = generate(&root);
    let path = root.join("docs/configuration.md");
    if std::env::var_os("DMCM_WRITE_DOCS").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let kept = std::fs::read_to_string(&path).unwrap_or_default();
    if kept != generated {
        let fresh = std::env::temp_dir().join("dmcm-configuration.md");
        std::fs::write(&fresh, &generated).unwrap();
        panic!(
            "docs/configuration.md differs from the config types (the generated file is {}): \
             DMCM_WRITE_DOCS=1 cargo test --test config_reference writes it",
            fresh.display()
        );
    }
    // Every kind of the registry is documented.
    for name in dmcm::registry::ActorKind::NAMES {
        assert!(generated.contains(&format!("## `{name}`")), "{name} is not in the reference");
    }
}
