//! The grid a PPO environment's worlds are drawn from: every terrain x robot cell, and
//! how a world moves between cells at the end of an episode: uniformly, with a share of
//! stairs, or along legged_gym's terrain curriculum (a world keeps its terrain family and
//! climbs one difficulty level after walking far, drops one after walking less than half
//! its command asked).

use crate::contexts::ContextBank;
use crate::go1_env::EnvError;
use dmcm_go1::{compile, Model, PropertySet, RobotProperties, Terrain, TerrainKind, TerrainSet, World};
use dmcm_schema::FactorLabels;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::sync::OnceLock;

/// One cell: its terrain, robot and labels, and where it sits in the curriculum.
pub(crate) struct Cell {
    pub terrain: Terrain,
    pub props: RobotProperties,
    pub labels: FactorLabels,
    pub stairs: bool,
    pub high_stairs: bool,
    /// The terrain family (its kind) and the difficulty level within it (1 = easiest).
    pub family: TerrainKind,
    pub level: u32,
    /// Its MuJoCo model, compiled the first time a world lands on the cell.
    model: OnceLock<Model>,
}

pub(crate) struct Grid {
    pub cells: Vec<Cell>,
    /// Indices of the stairs cells and of the others (the stairs share draws from each).
    stairs: Vec<usize>,
    other: Vec<usize>,
}

/// What the grid needs of the environment's settings.
pub(crate) struct GridSpec<'a> {
    pub set: TerrainSet,
    pub terrains: &'a [u32],
    pub property_set: PropertySet,
    pub property_sets: u32,
    pub seed: u64,
    pub high_stairs_m: f64,
}

impl Grid {
    /// A fresh world on cell `i` (its model compiled once per cell).
    pub fn world(&self, i: usize) -> Result<World, EnvError> {
        let c = &self.cells[i];
        let model = match c.model.get() {
            Some(m) => m.clone(),
            None => {
                let m = compile(&c.terrain, &c.props).map_err(|e| {
                    EnvError::Build(format!("terrain {} ({}): {e}", c.terrain.spec.label(), c.terrain.spec.set.name()))
                })?;
                c.model.get_or_init(|| m).clone()
            }
        };
        World::from_model(model, c.terrain.clone(), c.props).map_err(|e| EnvError::Build(e.to_string()))
    }

    /// Every (terrain, robot) cell; a non-empty bank must have contexts for each cell.
    pub fn build(spec: &GridSpec, bank: &ContextBank) -> Result<Grid, EnvError> {
        let mut cells = Vec::new();
        for &t in spec.terrains {
            let terrain = Terrain::generate(spec.set, t, spec.seed).map_err(|e| EnvError::Build(e.to_string()))?;
            let kind = terrain.spec.kind;
            let stairs = kind.is_stairs();
            let high_stairs = stairs && terrain.spec.level >= spec.high_stairs_m;
            for p in 0..spec.property_sets {
                let (pid, props) = spec.property_set.sample(p, spec.seed);
                let labels = dmcm_go1::labels(&terrain, &pid, &props);
                if !bank.is_empty() {
                    bank.check(&labels)?;
                }
                let level = terrain.spec.difficulty;
                cells.push(Cell {
                    terrain: terrain.clone(),
                    props,
                    labels,
                    stairs,
                    high_stairs,
                    family: kind,
                    level,
                    model: OnceLock::new(),
                });
            }
        }
        let (stairs, other) = (0..cells.len()).partition(|&i: &usize| cells[i].stairs);
        Ok(Grid { cells, stairs, other })
    }

    /// A cell index: uniform over the grid, or with `share` of the draws on stairs cells.
    pub fn draw(&self, share: Option<f64>, rng: &mut ChaCha8Rng) -> usize {
        match share {
            Some(p) if !self.stairs.is_empty() && !self.other.is_empty() => {
                let from = if rng.random_bool(p.clamp(0.0, 1.0)) { &self.stairs } else { &self.other };
                from[rng.random_range(0..from.len())]
            }
            _ => rng.random_range(0..self.cells.len()),
        }
    }

    /// The highest level the grid has of a family.
    pub fn max_level(&self, family: TerrainKind) -> u32 {
        self.cells.iter().filter(|c| c.family == family).map(|c| c.level).max().unwrap_or(1)
    }

    /// A random cell of `family` at the grid's nearest level to `level` (any robot).
    pub fn draw_at(&self, family: TerrainKind, level: u32, rng: &mut ChaCha8Rng) -> usize {
        let of: Vec<usize> = (0..self.cells.len()).filter(|&i| self.cells[i].family == family).collect();
        let nearest = of.iter().map(|&i| self.cells[i].level.abs_diff(level)).min().unwrap_or(0);
        let at: Vec<usize> = of.into_iter().filter(|&i| self.cells[i].level.abs_diff(level) == nearest).collect();
        at[rng.random_range(0..at.len())]
    }
}

/// legged_gym's curriculum rule at the end of an episode: up a level after walking more
/// than `up_m`, down one after walking less than half of what the command asked for;
/// past the top level, a random level (so the hardest terrain does not take every world).
pub fn next_level(level: u32, max: u32, walked_m: f64, asked_m: f64, up_m: f64, rng: &mut ChaCha8Rng) -> u32 {
    if walked_m > up_m {
        if level >= max {
            rng.random_range(1..=max)
        } else {
            level + 1
        }
    } else if walked_m < 0.5 * asked_m {
        level.saturating_sub(1).max(1)
    } else {
        level
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn levels_rise_with_distance_fall_short_of_the_command_and_wrap_past_the_top() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert_eq!(next_level(3, 10, 5.0, 10.0, 4.0, &mut rng), 4);
        assert_eq!(next_level(3, 10, 3.0, 10.0, 4.0, &mut rng), 2, "3 m of the 10 asked");
        assert_eq!(next_level(3, 10, 3.0, 4.0, 4.0, &mut rng), 3, "3 m of 4 asked: stays");
        assert_eq!(next_level(1, 10, 0.0, 10.0, 4.0, &mut rng), 1);
        let wrapped: Vec<u32> = (0..200).map(|_| next_level(10, 10, 9.0, 10.0, 4.0, &mut rng)).collect();
        assert!(wrapped.iter().all(|&l| (1..=10).contains(&l)) && wrapped.iter().any(|&l| l < 5), "{wrapped:?}");
    }
}
