//! `dmcm bench fuzz`: mutation fuzzing of what a foreign process can hand us, the message
//! codec (every payload off the bus) and the topology parser (every file a user writes),
//! for a fixed budget. Inputs start from valid seeds (encoded messages of each schema, the
//! shipped topologies) and are mutated the way fuzzers do (bit flips, boundary bytes and
//! lengths, insertions, deletions, truncation, splices); each runs under `catch_unwind`, so
//! a panic is counted and its input kept instead of ending the run.

use dmcm_common::codec;
use dmcm_common::schema::{ContextVectors, Control, F32Array, Metrics, PpoRollout, Task, TaskContexts};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One fuzz target's tally.
#[derive(Clone, Debug, Default, Serialize)]
pub struct FuzzTally {
    pub target: String,
    pub inputs: u64,
    /// Inputs that were accepted (decoded, or parsed into a topology).
    pub accepted: u64,
    /// Inputs refused with an error, as they should be.
    pub refused: u64,
    pub panics: u64,
    pub inputs_per_s: f64,
    /// Where the first panicking inputs were written.
    pub kept: Vec<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum FuzzError {
    #[error("building the seed corpus: {0}")]
    Seed(String),
    #[error("writing {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

fn seed_err(e: impl std::fmt::Display) -> FuzzError {
    FuzzError::Seed(e.to_string())
}

/// Valid encoded messages of every schema a data-plane or control subscriber decodes.
pub fn codec_seeds() -> Result<Vec<Vec<u8>>, FuzzError> {
    let cfg = dmcm_actors::load_source::LoadSourceConfig {
        tasks: 2,
        samples: 4,
        input_dim: 45,
        target_dim: 33,
        seed: 3,
        rate_per_s: None,
    };
    let task: Task = dmcm_actors::load_source::synthetic_task(&cfg, 0).map_err(seed_err)?;
    let sets = F32Array::new(vec![3, 2], &[0.1, -0.2, 0.3, 0.0, 1.5, -1.0]).map_err(seed_err)?;
    let contexts = TaskContexts {
        task_id: task.task_id.clone(),
        factors: task.factors.clone(),
        model: "meta/DMCM".into(),
        model_step: 10,
        contexts: vec![ContextVectors { name: "terrain".into(), factors: vec!["terrain".into()], sets }],
        loss: vec![0.1, 0.2, 0.3],
    };
    let metrics = Metrics { step: 4, values: [("loss".to_string(), 0.25)].into_iter().collect() };
    Ok(vec![
        codec::encode(&task, "src", 7, 1).map_err(seed_err)?,
        codec::encode(&Control::Stop { reason: "fuzz".into() }, "cli", 0, 1).map_err(seed_err)?,
        codec::encode(&metrics, "m", 1, 1).map_err(seed_err)?,
        codec::encode(&contexts, "ctx", 2, 1).map_err(seed_err)?,
    ])
}

/// The shipped topology files, as text.
pub fn topology_seeds(dir: &Path) -> Result<Vec<Vec<u8>>, FuzzError> {
    let files = crate::file::topology_files(dir).map_err(|e| FuzzError::Seed(format!("{}: {e}", dir.display())))?;
    let seeds: Vec<Vec<u8>> = files.iter().filter_map(|p| std::fs::read(p).ok()).collect();
    if seeds.is_empty() {
        return Err(FuzzError::Seed(format!("no topology files in {}", dir.display())));
    }
    Ok(seeds)
}

/// Boundary values fuzzers try where lengths and counts live.
const INTERESTING: [u32; 8] = [0, 1, 0x7f, 0x80, 0xff, 0xffff, 0x7fff_ffff, 0xffff_ffff];

/// One mutation of `input` (splicing with `other`).
pub fn mutate(input: &[u8], other: &[u8], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut out = input.to_vec();
    let rounds = 1 + rng.random_range(0..4);
    for _ in 0..rounds {
        let len = out.len();
        let at = if len == 0 { 0 } else { rng.random_range(0..len) };
        match rng.random_range(0..8) {
            0 if len > 0 => out[at] ^= 1 << rng.random_range(0..8),
            1 if len > 0 => out[at] = INTERESTING[rng.random_range(0..INTERESTING.len())] as u8,
            2 if len >= 4 => {
                let v = INTERESTING[rng.random_range(0..INTERESTING.len())].to_be_bytes();
                let at = at.min(len - 4);
                out[at..at + 4].copy_from_slice(&v);
            }
            3 => {
                let n = rng.random_range(1..16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                out.splice(at..at, bytes);
            }
            4 if len > 0 => {
                let end = (at + rng.random_range(1..64)).min(len);
                out.drain(at..end);
            }
            5 => out.truncate(at),
            6 if !other.is_empty() => {
                let from = rng.random_range(0..other.len());
                out.truncate(at);
                out.extend_from_slice(&other[from..]);
            }
            _ if len > 0 => {
                // Repeat a slice: the shape of an oversized or duplicated field.
                let end = (at + rng.random_range(1..256)).min(len);
                let piece = out[at..end].to_vec();
                out.splice(at..at, piece.iter().copied().cycle().take(piece.len() * rng.random_range(1..8)));
            }
            _ => {}
        }
    }
    out
}

/// Runs every decoder a subscriber uses; `Ok(true)` if any accepted the bytes.
fn decode_all(bytes: &[u8]) -> bool {
    let opened = codec::open(bytes).is_ok();
    let any = codec::decode::<Task>(bytes).is_ok()
        | codec::decode::<Control>(bytes).is_ok()
        | codec::decode::<Metrics>(bytes).is_ok()
        | codec::decode::<TaskContexts>(bytes).is_ok()
        | codec::decode::<PpoRollout>(bytes).is_ok();
    opened && any
}

fn parse_topology(bytes: &[u8]) -> bool {
    let text = String::from_utf8_lossy(bytes);
    crate::Topology::parse(Path::new("fuzz.toml"), &text).is_ok()
}

/// Fuzzes one target for `seconds` (or at most `max_inputs`), keeping up to 5 panicking
/// inputs under `keep_dir`.
pub fn fuzz_target(
    target: &str,
    seeds: &[Vec<u8>],
    run: fn(&[u8]) -> bool,
    seconds: f64,
    max_inputs: u64,
    seed: u64,
    keep_dir: &Path,
) -> Result<FuzzTally, FuzzError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tally = FuzzTally { target: target.into(), ..FuzzTally::default() };
    // Inputs that were accepted join the pool: mutations of them reach deeper.
    let mut pool: Vec<Vec<u8>> = seeds.to_vec();
    let started = Instant::now();
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    while tally.inputs < max_inputs && started.elapsed().as_secs_f64() < seconds {
        let a = &pool[rng.random_range(0..pool.len())];
        let b = &pool[rng.random_range(0..pool.len())];
        let input = mutate(a, b, &mut rng);
        tally.inputs += 1;
        match std::panic::catch_unwind(|| run(&input)) {
            Ok(true) => {
                tally.accepted += 1;
                if pool.len() < 4096 {
                    pool.push(input);
                }
            }
            Ok(false) => tally.refused += 1,
            Err(_) => {
                tally.panics += 1;
                if tally.kept.len() < 5 {
                    std::fs::create_dir_all(keep_dir)
                        .map_err(|source| FuzzError::Io { path: keep_dir.into(), source })?;
                    let path = keep_dir.join(format!("{target}-{}.bin", tally.panics));
                    std::fs::write(&path, &input).map_err(|source| FuzzError::Io { path: path.clone(), source })?;
                    tally.kept.push(path);
                }
            }
        }
    }
    std::panic::set_hook(previous_hook);
    tally.inputs_per_s = tally.inputs as f64 / started.elapsed().as_secs_f64().max(1e-9);
    Ok(tally)
}

/// Both targets, each for `seconds`.
pub fn fuzz(
    seconds: f64,
    max_inputs: u64,
    seed: u64,
    topologies: &Path,
    keep_dir: &Path,
) -> Result<Vec<FuzzTally>, FuzzError> {
    Ok(vec![
        fuzz_target("codec", &codec_seeds()?, decode_all, seconds, max_inputs, seed, keep_dir)?,
        fuzz_target("topology", &topology_seeds(topologies)?, parse_topology, seconds, max_inputs, seed, keep_dir)?,
    ])
}
