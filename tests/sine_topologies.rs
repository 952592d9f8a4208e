//! Every shipped topology parses, and the sine experiment topologies train with exactly
//! the settings `dmcm sine` uses (the presets), so the two never drift apart.

use dmcm::registry::ActorKind;
use dmcm::Topology;
use dmcm_actors::meta::{presets, MetaConfig, Method};
use std::path::Path;

fn metas(file: &str) -> Vec<(String, MetaConfig)> {
    let t = Topology::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("data/topologies/sine").join(file)).unwrap();
    t.actors
        .iter()
        .map(|a| match &a.kind {
            ActorKind::MetaLearner(c) => (a.name.clone(), c.meta.clone()),
            other => panic!("{file}: {} is a {}", a.name, other.name()),
        })
        .collect()
}

fn method(name: &str) -> Method {
    match name.split('-').next().unwrap() {
        "maml" => Method::Maml,
        "anil" => Method::Anil,
        "cavia" => Method::Cavia,
        _ => Method::Dmcm,
    }
}

#[test]
fn every_shipped_topology_parses() {
    let all = dmcm::file::topology_files(&Path::new(env!("CARGO_MANIFEST_DIR")).join("data/topologies")).unwrap();
    assert!(all.len() >= 8, "{all:?}");
    for f in all {
        Topology::load(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
    }
}

#[test]
fn sine_topologies_use_the_experiment_settings() {
    for file in ["curves.toml", "ood.toml", "mislabeled.toml"] {
        for (name, m) in metas(file) {
            assert_eq!(m, presets::sine(method(&name)), "{file}: {name}");
        }
    }
    assert_eq!(metas("zero-shot.toml")[0].1, presets::zero_shot());
    let names = ["one", "two-no-phase", "two", "three", "four"];
    for ((name, m), preset) in metas("n-context.toml").into_iter().zip(presets::N_CONTEXT) {
        assert!(names.contains(&name.as_str()));
        assert_eq!(m, presets::n_context(preset, false).unwrap(), "n-context.toml: {name} vs {preset}");
    }
    let sizes = metas("context-size.toml");
    assert_eq!(sizes.len(), presets::CONTEXT_SIZES.len());
    for ((name, m), dim) in sizes.into_iter().zip(presets::CONTEXT_SIZES) {
        assert_eq!(m, presets::context_size(dim), "context-size.toml: {name}");
    }
    let timing = metas("timing.toml");
    assert_eq!(timing[0].1, presets::n_context_baseline(Method::Maml));
    let mut cavia = presets::n_context("1[A,P,Y]", false).unwrap();
    (cavia.method, cavia.warmup, cavia.eval_rounds) = (Method::Cavia, 0, 1);
    assert_eq!(timing[1].1, cavia);
    for ((_, m), preset) in timing[2..].iter().zip(["2[A,Y][P]", "3[A][Y][P]", "4[A1][A2][Y][P]"]) {
        assert_eq!(*m, presets::n_context(preset, false).unwrap());
    }
}

/// The context-size sweep trains what the paper's figure names: 1 to 6 parameters per
/// context, amplitude and phase entangled in one context and y-shift alone in the other,
/// and otherwise the N-context setting unchanged.
#[test]
fn context_size_sweep_trains_the_figures_models() {
    assert_eq!(presets::CONTEXT_SIZES, [1, 2, 3, 4, 5, 6]);
    let base = presets::n_context("2[A,Y][P]", false).unwrap();
    for dim in presets::CONTEXT_SIZES {
        let c = presets::context_size(dim);
        let groups: Vec<(Vec<&str>, usize)> =
            c.contexts.iter().map(|g| (g.factors.iter().map(String::as_str).collect(), g.dim)).collect();
        assert_eq!(groups, vec![(vec!["A", "P"], dim), (vec!["Y"], dim)], "size {dim}");
        let names: Vec<String> = ["A", "P", "Y"].iter().map(|s| s.to_string()).collect();
        assert_eq!(c.group_factors(&names), vec![vec![0, 1], vec![2]], "size {dim}: factor groups");
        assert_eq!(
            MetaConfig { contexts: base.contexts.clone(), ..c },
            base,
            "size {dim}: the rest is the N-context setting"
        );
    }
}
