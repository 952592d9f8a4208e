//! Every topology shipped in data/topologies (grouped in folders by purpose) parses:
//! kinds, settings and wiring are checked without running anything; and the top level
//! stays an index of folders.

use dmcm::file::topology_files;
use dmcm::Topology;
use std::path::Path;

#[test]
fn every_shipped_topology_parses() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/topologies");
    let files = topology_files(&dir).unwrap();
    for path in &files {
        Topology::load(path).unwrap_or_else(|e| panic!("{e}"));
    }
    assert!(files.len() >= 10, "only {} topologies in {}", files.len(), dir.display());
}

#[test]
fn the_top_level_holds_folders_and_their_index_only() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/topologies");
    let top: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(top.len() <= 12, "{} entries at the top of data/topologies: {top:?}", top.len());
    assert!(top.iter().all(|n| n == "README.md" || dir.join(n).is_dir()), "loose files: {top:?}");
    // Every folder has an index that names each of its files.
    for n in top.iter().filter(|n| dir.join(n).is_dir()) {
        let index = std::fs::read_to_string(dir.join(n).join("README.md"))
            .unwrap_or_else(|e| panic!("data/topologies/{n}/README.md: {e}"));
        for f in topology_files(&dir.join(n)).unwrap() {
            let name = f.file_name().unwrap().to_string_lossy().into_owned();
            assert!(index.contains(&format!("{n}/{name}")), "data/topologies/{n}/README.md does not name {n}/{name}");
        }
    }
}
