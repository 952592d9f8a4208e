//! `dmcm bench store`: Go1-sized task messages (2000 x 45 + 2000 x 33 f32) taken into a
//! `TaskStore` the way the meta-learner takes them (open, read in place, append), side
//! by side with plain decoding of the same messages into owned `Task`s; the store's
//! bytes per sample against the 312 raw bytes of 78 f32; and the time to draw a
//! meta-batch of 35 tasks x 700 points (+ 700 for the meta-loss) from it.

use crate::bench::median;
use dmcm_actors::load_source::{synthetic_task, LoadSourceConfig};
use dmcm_actors::meta::{TaskPool, TaskSampler, TaskStore};
use dmcm_common::actor::ActorError;
use dmcm_common::codec::{self, CodecError};
use dmcm_common::schema::{Task, TaskView};
use rand::SeedableRng;
use serde::Serialize;
use std::sync::{Arc, RwLock};
use std::time::Instant;

#[derive(Clone, Debug, Serialize)]
pub struct StoreBench {
    pub tasks: usize,
    pub message_bytes: usize,
    /// Medians over the repetitions, per task.
    /// Plain decoding into owned tasks that are kept (as a consumer holding its tasks
    /// must), and into tasks dropped at once (their memory reused by the next).
    pub decode_us_per_task: f64,
    pub decode_dropped_us_per_task: f64,
    pub ingest_us_per_task: f64,
    /// Ingest rate over the plain-decode rate, tasks kept (goal >= 0.8).
    pub ingest_vs_decode_ratio: f64,
    /// The same against decoding into dropped tasks.
    pub ingest_vs_decode_dropped_ratio: f64,
    pub store_bytes: usize,
    pub samples: usize,
    /// Store bytes per sample over the 312 raw bytes of 78 f32 (goal <= 1.15).
    pub bytes_per_sample_ratio: f64,
    /// Median time to draw 35 tasks x (700 + 700) points, normalised.
    pub draw_ms_per_meta_batch: f64,
}

fn failed(e: impl std::fmt::Display) -> ActorError {
    ActorError::Failed(e.to_string())
}

/// `tasks` is rounded up to whole grids of 44 terrains (the load source's labels).
pub fn bench_store(tasks: usize, reps: usize) -> Result<StoreBench, ActorError> {
    let tasks = tasks.div_ceil(44).max(2) * 44;
    let cfg = LoadSourceConfig {
        tasks: tasks as u64,
        samples: 2000,
        input_dim: 45,
        target_dim: 33,
        seed: 3,
        rate_per_s: None,
    };
    let messages: Vec<Vec<u8>> = (0..tasks as u64)
        .map(|i| codec::encode(&synthetic_task(&cfg, i)?, "bench", i, 0).map_err(failed))
        .collect::<Result<_, _>>()?;
    let (mut decode, mut dropped, mut ingest) = (Vec::new(), Vec::new(), Vec::new());
    let mut store = TaskStore::new(700);
    for rep in 0..reps.max(1) {
        // Alternate the order so neither side always runs on a warmer cache.
        for side in if rep % 2 == 0 { [0, 1, 2] } else { [2, 1, 0] } {
            let start = Instant::now();
            if side == 0 {
                let mut kept = Vec::with_capacity(tasks);
                for m in &messages {
                    kept.push(codec::open(m)?.decode::<Task>()?);
                }
                decode.push(start.elapsed().as_secs_f64() * 1e6 / tasks as f64);
                drop(std::hint::black_box(kept));
            } else if side == 1 {
                for m in &messages {
                    let task: Task = codec::open(m)?.decode()?;
                    std::hint::black_box(&task);
                }
                dropped.push(start.elapsed().as_secs_f64() * 1e6 / tasks as f64);
            } else {
                store = TaskStore::new(700);
                for m in &messages {
                    let env = codec::open(m)?;
                    let view: TaskView = env.decode_view::<Task, TaskView>().map_err(|e: CodecError| failed(e))?;
                    store.add_view(&view).map_err(failed)?;
                }
                ingest.push(start.elapsed().as_secs_f64() * 1e6 / tasks as f64);
            }
        }
    }
    let (decode_us, dropped_us, ingest_us) = (median(decode), median(dropped), median(ingest));
    let (store_bytes, samples) = (store.bytes(), store.samples());
    let mut pool = TaskPool::over(Arc::new(RwLock::new(store)), 700, None).map_err(failed)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut draws = Vec::new();
    for _ in 0..20 {
        let start = Instant::now();
        let mut prev = pool.first(&mut rng);
        for i in 1..35 {
            prev = pool.next(&prev, &[i % 2], &mut rng);
            std::hint::black_box(&prev);
        }
        draws.push(start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(StoreBench {
        tasks,
        message_bytes: messages[0].len(),
        decode_us_per_task: decode_us,
        decode_dropped_us_per_task: dropped_us,
        ingest_us_per_task: ingest_us,
        ingest_vs_decode_ratio: decode_us / ingest_us,
        ingest_vs_decode_dropped_ratio: dropped_us / ingest_us,
        store_bytes,
        samples,
        bytes_per_sample_ratio: store_bytes as f64 / (samples as f64 * 312.0),
        draw_ms_per_meta_batch: median(draws),
    })
}
