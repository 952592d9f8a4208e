//! Every topology shipped in data/topologies parses: kinds, settings and wiring are
//! checked without running anything.

use dmcm::Topology;

#[test]
fn every_shipped_topology_parses() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/topologies");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            Topology::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 10, "only {n} topologies in {}", dir.display());
}
