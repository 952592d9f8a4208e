//! Deterministic per-item randomness: item `i` of a seeded source always draws the same
//! numbers, whatever happened before (restarts, other items).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub fn for_item(seed: u64, item: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(item);
    rng
}
