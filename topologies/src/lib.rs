//! Topologies: a TOML file lists actors, their configs, inputs and placement; this crate
//! parses it strictly, resolves the graph, and runs it in one process on the in-process
//! bus or one actor at a time over zenoh. The `dmcm` binary is its command line.

pub mod bench;
pub mod bench_cluster;
pub mod bench_faults;
pub mod bench_meta;
pub mod bench_ppo;
pub mod bench_store;
pub mod bench_stream;
pub mod certs;
pub mod doctor;
pub mod file;
pub mod fuzz;
pub mod go1_adapt;
pub mod go1_adapt_spread;
pub mod go1_cli;
pub mod go1_compare;
pub mod go1_curves;
pub mod go1_eval;
pub mod go1_matrix;
pub mod go1_online;
pub mod go1_policy_eval;
pub mod go1_trajectories;
pub mod headline;
pub mod netns;
pub mod ppo_curves;
pub mod registry;
pub mod report;
pub mod runner;

pub use file::{Topology, TopologyError};
pub use runner::{run_actor, run_in_process, RunReport};

/// The sine experiments are a package of their own (`topologies/sine`).
pub use dmcm_sine as sine;
