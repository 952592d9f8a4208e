//! The engines (message types, meta-learning, the Go1 world, PPO, the sine experiments)
//! are crates that build and test without zenoh: no package in their dependency closure
//! in Cargo.lock (which lists dev-dependencies too) is zenoh, while the runtime's is.

use std::collections::{BTreeMap, BTreeSet};

/// Package name -> names of its dependencies, from the workspace's Cargo.lock.
fn lock() -> BTreeMap<String, Vec<String>> {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.lock")).unwrap();
    let lock: toml::Value = toml::from_str(&text).unwrap();
    let mut deps: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for p in lock["package"].as_array().unwrap() {
        let names = p
            .get("dependencies")
            .and_then(|d| d.as_array())
            .map_or(vec![], |d| d.iter().map(|s| s.as_str().unwrap().split(' ').next().unwrap().to_string()).collect());
        deps.entry(p["name"].as_str().unwrap().to_string()).or_default().extend(names);
    }
    deps
}

fn closure(deps: &BTreeMap<String, Vec<String>>, root: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut todo = vec![root.to_string()];
    while let Some(p) = todo.pop() {
        if seen.insert(p.clone()) {
            todo.extend(deps.get(&p).cloned().unwrap_or_default());
        }
    }
    seen
}

#[test]
fn engine_crates_link_no_zenoh() {
    let deps = lock();
    let zenoh = |root: &str| closure(&deps, root).into_iter().filter(|p| p.starts_with("zenoh")).collect::<Vec<_>>();
    assert!(!zenoh("dmcm-common").is_empty(), "the check sees the runtime's zenoh");
    for engine in ["dmcm-schema", "dmcm-meta", "dmcm-go1", "dmcm-ppo", "dmcm-sine"] {
        assert!(deps.contains_key(engine), "{engine} is in the workspace");
        assert_eq!(zenoh(engine), Vec::<String>::new(), "{engine} depends on zenoh");
    }
}
