//! The terrain sets (`data/go1/terrains.toml`) and a deterministic generator: a terrain
//! is a function of (set, id, seed). Waves, slopes and noise are heightfields; stairs are
//! boxes, because a heightfield turns a sharp step into a ramp one cell wide. Stairs are
//! a straight flight along +x, or legged_gym's pyramid stairs around the start: a pit to
//! climb out of in any direction, or a pyramid to walk down from.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt::Write;
use std::sync::OnceLock;

const TABLE: &str = include_str!("../../../data/go1/terrains.toml");

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainKind {
    Flat,
    Wavy,
    SlopeUp,
    SlopeDown,
    StairsUp,
    StairsDown,
    Rough,
    /// legged_gym's pyramid stairs with a negative step: the robot starts on the floor of
    /// a square pit and climbs out, whichever way it walks.
    PyramidStairsUp,
    /// legged_gym's pyramid stairs: the robot starts on the top platform and walks down.
    PyramidStairsDown,
}

impl TerrainKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Flat => "flat",
            Self::Wavy => "wavy",
            Self::SlopeUp => "slope_up",
            Self::SlopeDown => "slope_down",
            Self::StairsUp => "stairs_up",
            Self::StairsDown => "stairs_down",
            Self::Rough => "rough",
            Self::PyramidStairsUp => "pyramid_stairs_up",
            Self::PyramidStairsDown => "pyramid_stairs_down",
        }
    }

    /// Straight or pyramid stairs, up or down.
    pub fn is_stairs(self) -> bool {
        matches!(self, Self::StairsUp | Self::StairsDown | Self::PyramidStairsUp | Self::PyramidStairsDown)
    }
}

/// Which table: the dynamics-model set (44) or the RL set (58).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainSet {
    Dynamics,
    Rl,
    /// Policy evaluation (the paper's appendix "Evaluation Settings").
    Eval,
    /// The RL set with pyramid stairs in place of the straight flights (the stair
    /// training: legged_gym's terrains, so that every heading climbs).
    Climb,
}

impl TerrainSet {
    pub fn name(self) -> &'static str {
        match self {
            Self::Dynamics => "dynamics",
            Self::Rl => "rl",
            Self::Eval => "eval",
            Self::Climb => "climb",
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Family {
    kind: TerrainKind,
    levels: Vec<f64>,
    #[serde(default)]
    wavelengths: Vec<f64>,
}

/// Course geometry shared by every terrain.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    pub x_min: f64,
    pub x_max: f64,
    pub half_width: f64,
    pub cell: f64,
    pub run_up: f64,
    pub tread: f64,
    pub friction: [f64; 2],
    /// Pyramid stairs: the half width of the platform at their centre (m) and their
    /// number of steps (legged_gym's 3 m platform; 8 treads of 0.31 m reach its tile's
    /// edge at 4 m).
    pub pyramid_platform: f64,
    pub pyramid_steps: usize,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Table {
    dynamics: Vec<Family>,
    rl: Vec<Family>,
    eval: Vec<Family>,
    climb: Vec<Family>,
    layout: Layout,
}

/// One row of a terrain set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TerrainSpec {
    pub set: TerrainSet,
    pub id: u32,
    pub kind: TerrainKind,
    pub level: f64,
    /// Waves only (m).
    pub wavelength: Option<f64>,
    /// Rank of the level in its family, 1 = easiest.
    pub difficulty: u32,
}

impl TerrainSpec {
    /// A stable name, e.g. `stairs_up-0.09` or `wavy-0.04x2`.
    pub fn label(&self) -> String {
        match self.wavelength {
            Some(w) => format!("{}-{}x{}", self.kind.name(), self.level, w),
            None if self.kind == TerrainKind::Flat => format!("flat-{}", self.difficulty),
            None => format!("{}-{}", self.kind.name(), self.level),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TerrainError {
    #[error("data/go1/terrains.toml: {0}")]
    Table(String),
    #[error("terrain {id} is not in the {set} set (it has {len} terrains, ids 0..{len})")]
    UnknownId { set: &'static str, id: u32, len: usize },
    #[error("{0}")]
    Features(String),
}

/// The dynamics, RL and evaluation sets and the course layout, parsed once.
struct Sets {
    dynamics: Vec<TerrainSpec>,
    rl: Vec<TerrainSpec>,
    eval: Vec<TerrainSpec>,
    climb: Vec<TerrainSpec>,
    layout: Layout,
}

fn table() -> Result<&'static Sets, TerrainError> {
    static T: OnceLock<Result<Sets, String>> = OnceLock::new();
    T.get_or_init(|| {
        let t: Table = toml::from_str(TABLE).map_err(|e| e.to_string())?;
        let expand = |set: TerrainSet, fams: &[Family]| {
            let mut out = Vec::new();
            for f in fams {
                let waves: Vec<Option<f64>> = if f.wavelengths.is_empty() {
                    vec![None]
                } else {
                    f.wavelengths.iter().map(|&w| Some(w)).collect()
                };
                for (rank, &level) in f.levels.iter().enumerate() {
                    for &wavelength in &waves {
                        let id = out.len() as u32;
                        out.push(TerrainSpec { set, id, kind: f.kind, level, wavelength, difficulty: rank as u32 + 1 });
                    }
                }
            }
            out
        };
        Ok(Sets {
            dynamics: expand(TerrainSet::Dynamics, &t.dynamics),
            rl: expand(TerrainSet::Rl, &t.rl),
            eval: expand(TerrainSet::Eval, &t.eval),
            climb: expand(TerrainSet::Climb, &t.climb),
            layout: t.layout,
        })
    })
    .as_ref()
    .map_err(|e| TerrainError::Table(e.clone()))
}

/// Every terrain of a set, in id order.
pub fn terrain_set(set: TerrainSet) -> Result<&'static [TerrainSpec], TerrainError> {
    let t = table()?;
    Ok(match set {
        TerrainSet::Dynamics => &t.dynamics,
        TerrainSet::Rl => &t.rl,
        TerrainSet::Eval => &t.eval,
        TerrainSet::Climb => &t.climb,
    })
}

pub fn layout() -> Result<&'static Layout, TerrainError> {
    Ok(&table()?.layout)
}

pub fn spec(set: TerrainSet, id: u32) -> Result<&'static TerrainSpec, TerrainError> {
    let all = terrain_set(set)?;
    all.get(id as usize).ok_or(TerrainError::UnknownId { set: set.name(), id, len: all.len() })
}

/// A heightfield over the course: `rows x cols` heights (m), row-major, y-major rows.
#[derive(Clone, Debug, PartialEq)]
pub struct Heightfield {
    pub rows: usize,
    pub cols: usize,
    pub x0: f64,
    pub y0: f64,
    pub cell: f64,
    pub heights: Vec<f64>,
}

impl Heightfield {
    fn at(&self, x: f64, y: f64) -> f64 {
        let fx = ((x - self.x0) / self.cell).clamp(0.0, (self.cols - 1) as f64);
        let fy = ((y - self.y0) / self.cell).clamp(0.0, (self.rows - 1) as f64);
        let (c, r) = ((fx.floor() as usize).min(self.cols - 2), (fy.floor() as usize).min(self.rows - 2));
        let (tx, ty) = (fx - c as f64, fy - r as f64);
        let h = |r: usize, c: usize| self.heights[r * self.cols + c];
        (1.0 - ty) * ((1.0 - tx) * h(r, c) + tx * h(r, c + 1)) + ty * ((1.0 - tx) * h(r + 1, c) + tx * h(r + 1, c + 1))
    }
}

/// An axis-aligned box: centre and half sizes (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Block {
    pub center: [f64; 3],
    pub half: [f64; 3],
}

/// A generated terrain.
#[derive(Clone, Debug, PartialEq)]
pub struct Terrain {
    pub spec: TerrainSpec,
    pub seed: u64,
    /// Sliding friction of every terrain surface.
    pub friction: f64,
    pub heightfield: Option<Heightfield>,
    pub blocks: Vec<Block>,
}

fn smoothstep(a: f64, b: f64, x: f64) -> f64 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl Terrain {
    pub fn generate(set: TerrainSet, id: u32, seed: u64) -> Result<Terrain, TerrainError> {
        let spec = spec(set, id)?.clone();
        let lay = layout()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ ((id as u64) << 32) ^ ((set as u64) << 60));
        let friction = rng.random_range(lay.friction[0]..=lay.friction[1]);
        let cols = ((lay.x_max - lay.x_min) / lay.cell).round() as usize + 1;
        let rows = (2.0 * lay.half_width / lay.cell).round() as usize + 1;
        let grid = |f: &mut dyn FnMut(f64, f64) -> f64| {
            let mut heights = Vec::with_capacity(rows * cols);
            for r in 0..rows {
                for c in 0..cols {
                    let (x, y) = (lay.x_min + c as f64 * lay.cell, -lay.half_width + r as f64 * lay.cell);
                    heights.push(f(x, y));
                }
            }
            Some(Heightfield { rows, cols, x0: lay.x_min, y0: -lay.half_width, cell: lay.cell, heights })
        };
        // Waves and noise fade in over the first metre so the robot starts level.
        let fade = |x: f64, y: f64| smoothstep(0.5, 1.0, (x * x + y * y).sqrt());
        let ramp = |x: f64| (x - lay.run_up).max(0.0);
        let level = spec.level;
        let (heightfield, blocks) = match spec.kind {
            TerrainKind::Flat => (None, vec![]),
            TerrainKind::Wavy => {
                let w = spec.wavelength.unwrap_or(1.0);
                let k = 2.0 * std::f64::consts::PI / w;
                (grid(&mut |x, y| fade(x, y) * 0.5 * level * ((k * x).sin() + (k * y).sin())), vec![])
            }
            TerrainKind::SlopeUp => (grid(&mut |x, _| level * ramp(x)), vec![]),
            TerrainKind::SlopeDown => (grid(&mut |x, _| -level * ramp(x)), vec![]),
            TerrainKind::Rough => {
                // Uniform noise on a grid twice as coarse, interpolated (as legged_gym's).
                let coarse = Heightfield {
                    rows: rows / 2 + 2,
                    cols: cols / 2 + 2,
                    x0: lay.x_min,
                    y0: -lay.half_width,
                    cell: 2.0 * lay.cell,
                    heights: (0..(rows / 2 + 2) * (cols / 2 + 2)).map(|_| rng.random_range(-level..=level)).collect(),
                };
                (grid(&mut |x, y| fade(x, y) * coarse.at(x, y)), vec![])
            }
            TerrainKind::StairsUp | TerrainKind::StairsDown => (None, stairs(&spec, lay)),
            TerrainKind::PyramidStairsUp | TerrainKind::PyramidStairsDown => (None, pyramid(&spec, lay)),
        };
        Ok(Terrain { spec, seed, friction, heightfield, blocks })
    }

    /// The same terrain with its stairs beginning `at_m` ahead of the start instead of
    /// after the run-up: flat ground to there, then the stairs (a change of ground at a
    /// given distance); treads that would lie past the course's end are left out. Only
    /// for rising stairs (the features that begin at the run-up).
    pub fn with_features_from(&self, at_m: f64) -> Result<Terrain, TerrainError> {
        let lay = layout()?;
        if self.spec.kind != TerrainKind::StairsUp {
            return Err(TerrainError::Features(format!(
                "a change of ground at a distance needs rising stairs, not {}",
                self.spec.label()
            )));
        }
        if !(at_m >= lay.run_up && at_m < lay.x_max) {
            return Err(TerrainError::Features(format!(
                "the stairs can begin from {} m (the run-up) to the course's end ({} m), not at {at_m} m",
                lay.run_up, lay.x_max
            )));
        }
        let shift = at_m - lay.run_up;
        let blocks = self
            .blocks
            .iter()
            .map(|b| Block { center: [b.center[0] + shift, b.center[1], b.center[2]], ..*b })
            .filter(|b| b.center[0] + b.half[0] <= lay.x_max)
            .collect();
        Ok(Terrain { blocks, ..self.clone() })
    }

    /// Ground height under (x, y): the highest surface there.
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let mut h = match &self.heightfield {
            Some(hf) => hf.at(x, y),
            None => 0.0,
        };
        for b in &self.blocks {
            if (x - b.center[0]).abs() <= b.half[0] && (y - b.center[1]).abs() <= b.half[1] {
                h = h.max(b.center[2] + b.half[2]);
            }
        }
        h
    }

    /// MJCF for the scene builder: (assets, world geoms). Every surface has class
    /// `terrain` and this terrain's friction; a plane under the course catches a robot
    /// that walks off it.
    pub fn mjcf(&self) -> (String, String) {
        self.mjcf_parts(true)
    }

    /// The heightfield's elevation as MuJoCo holds it once it has read the MJCF's: each
    /// height over the field's lowest, over its span (so in [0, 1]), printed to the 4
    /// decimals the MJCF carries and read back, its rows in MuJoCo's order (the reverse
    /// of the XML's: MuJoCo flips the rows it reads).
    pub fn hfield_elevation(&self) -> Option<Vec<f32>> {
        let hf = self.heightfield.as_ref()?;
        let lo = hf.heights.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = hf.heights.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let span = (hi - lo).max(1e-4);
        let read = |h: f64| format!("{:.4}", (h - lo) / span).parse::<f32>().unwrap_or(f32::NAN);
        Some(hf.heights.chunks(hf.cols).rev().flat_map(|row| row.iter().map(|&h| read(h))).collect())
    }

    /// `mjcf`, with the heightfield's `elevation` written out or left for the caller to
    /// set in the compiled model (`hfield_elevation`; what `world::compile` does).
    pub fn mjcf_parts(&self, elevation_in_xml: bool) -> (String, String) {
        let (mut assets, mut geoms) = (String::new(), String::new());
        let fr = format!("{:.4} 0.005 0.0001", self.friction);
        let mut floor = 0.0f64;
        if let Some(hf) = &self.heightfield {
            let lo = hf.heights.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = hf.heights.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let span = (hi - lo).max(1e-4);
            let _ = write!(
                assets,
                r#"<hfield name="terrain" nrow="{}" ncol="{}" size="{} {} {} 0.1""#,
                hf.rows,
                hf.cols,
                0.5 * (hf.cols - 1) as f64 * hf.cell,
                0.5 * (hf.rows - 1) as f64 * hf.cell,
                span
            );
            if elevation_in_xml {
                assets.push_str(r#" elevation=""#);
                for (i, h) in hf.heights.iter().enumerate() {
                    let _ = write!(assets, "{}{:.4}", if i == 0 { "" } else { " " }, (h - lo) / span);
                }
                assets.push('"');
            }
            assets.push_str("/>");
            let cx = hf.x0 + 0.5 * (hf.cols - 1) as f64 * hf.cell;
            let cy = hf.y0 + 0.5 * (hf.rows - 1) as f64 * hf.cell;
            let _ = write!(
                geoms,
                r#"<geom name="terrain" class="terrain" type="hfield" hfield="terrain" pos="{cx} {cy} {lo}" friction="{fr}"/>"#
            );
            floor = lo;
        }
        for (i, b) in self.blocks.iter().enumerate() {
            let _ = write!(
                geoms,
                r#"<geom name="step{i}" class="terrain" type="box" pos="{} {} {}" size="{} {} {}" friction="{fr}"/>"#,
                b.center[0], b.center[1], b.center[2], b.half[0], b.half[1], b.half[2]
            );
        }
        let _ = write!(
            geoms,
            r#"<geom name="floor" class="terrain" type="plane" size="60 60 0.1" pos="0 0 {floor}" friction="{fr}"/>"#
        );
        (assets, geoms)
    }
}

/// A flight of steps along +x from the run-up to the course end: up from the ground, or
/// down from a platform the robot starts on.
fn stairs(spec: &TerrainSpec, lay: &Layout) -> Vec<Block> {
    let n = ((lay.x_max - lay.run_up) / lay.tread).floor() as usize;
    let rise = spec.level;
    let up = spec.kind == TerrainKind::StairsUp;
    let hw = lay.half_width;
    let block = |x0: f64, x1: f64, top: f64| Block {
        center: [0.5 * (x0 + x1), 0.0, 0.5 * top],
        half: [0.5 * (x1 - x0), hw, 0.5 * top],
    };
    let mut out = Vec::with_capacity(n + 1);
    if !up {
        out.push(block(lay.x_min, lay.run_up, n as f64 * rise));
    }
    for k in 0..n {
        let top = if up { (k + 1) as f64 * rise } else { (n - k - 1) as f64 * rise };
        if top > 0.0 {
            let x0 = lay.run_up + k as f64 * lay.tread;
            out.push(block(x0, x0 + lay.tread, top));
        }
    }
    out
}

/// Pyramid stairs around the start (legged_gym's `pyramid_stairs_terrain`): a square
/// platform of half width `pyramid_platform`, then `pyramid_steps` square rings of one
/// tread each. Up: a pit whose floor is the ground, each ring a riser higher, then a
/// plateau at the rim's height far past where an episode can walk. Down: the platform on
/// top, each ring a riser lower, down to the ground.
fn pyramid(spec: &TerrainSpec, lay: &Layout) -> Vec<Block> {
    let (p, n, t, rise) = (lay.pyramid_platform, lay.pyramid_steps, lay.tread, spec.level);
    let mut out = Vec::new();
    if spec.kind == TerrainKind::PyramidStairsDown {
        // Nested solid squares: the highest surface over a point is its ring's.
        for k in 0..n {
            let (half, top) = (p + k as f64 * t, (n - k) as f64 * rise);
            out.push(Block { center: [0.0, 0.0, 0.5 * top], half: [half, half, 0.5 * top] });
        }
        return out;
    }
    // A square annulus between half widths a and b, as four boxes.
    let mut ring = |a: f64, b: f64, top: f64| {
        let (mid, w) = (0.5 * (a + b), 0.5 * (b - a));
        for (c, h) in [([mid, 0.0], [w, b]), ([-mid, 0.0], [w, b]), ([0.0, mid], [a, w]), ([0.0, -mid], [a, w])] {
            out.push(Block { center: [c[0], c[1], 0.5 * top], half: [h[0], h[1], 0.5 * top] });
        }
    };
    for k in 1..=n {
        ring(p + (k - 1) as f64 * t, p + k as f64 * t, k as f64 * rise);
    }
    // The plateau: 30 m past the rim, farther than 20 s of walking at 1 m/s.
    ring(p + n as f64 * t, p + n as f64 * t + 30.0, n as f64 * rise);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sets_have_the_papers_sizes() {
        assert_eq!(terrain_set(TerrainSet::Dynamics).unwrap().len(), 44);
        assert_eq!(terrain_set(TerrainSet::Rl).unwrap().len(), 58);
        let steepest = terrain_set(TerrainSet::Rl)
            .unwrap()
            .iter()
            .filter(|s| s.kind == TerrainKind::StairsUp)
            .map(|s| s.level)
            .fold(0.0, f64::max);
        assert_eq!(steepest, 0.27);
        // Policy evaluation: that stair with the 0.31 m treads, the sweep's 5 cm stairs, and
        // random heights beyond the RL set's (OOD terrain).
        let eval: Vec<String> = terrain_set(TerrainSet::Eval).unwrap().iter().map(|s| s.label()).collect();
        assert_eq!(eval[..3], ["stairs_up-0.27", "stairs_up-0.05", "rough-0.15"]);
        assert_eq!(layout().unwrap().tread, 0.31);
        assert!(matches!(spec(TerrainSet::Dynamics, 44), Err(TerrainError::UnknownId { .. })));
    }

    #[test]
    fn terrains_are_deterministic_and_seeded() {
        for id in 0..44 {
            let a = Terrain::generate(TerrainSet::Dynamics, id, 5).unwrap();
            assert_eq!(a, Terrain::generate(TerrainSet::Dynamics, id, 5).unwrap());
        }
        let rough = |s| Terrain::generate(TerrainSet::Dynamics, 43, s).unwrap();
        assert_ne!(rough(1).heightfield, rough(2).heightfield);
    }

    #[test]
    fn stairs_can_begin_at_a_given_distance_with_flat_ground_before() {
        let id = terrain_set(TerrainSet::Dynamics).unwrap().iter().find(|s| s.label() == "stairs_up-0.09").unwrap().id;
        let t = Terrain::generate(TerrainSet::Dynamics, id, 0).unwrap();
        let later = t.with_features_from(6.0).unwrap();
        assert_eq!((later.height_at(5.9, 0.0), t.height_at(1.1, 0.0)), (0.0, 0.09));
        assert!((later.height_at(6.1, 0.3) - 0.09).abs() < 1e-9);
        assert!((later.height_at(6.0 + 0.31 * 2.5, 0.3) - 0.27).abs() < 1e-9, "the same treads, 5 m later");
        assert!(later.blocks.len() < t.blocks.len(), "treads past the course's end are left out");
        let e = t.with_features_from(0.5).err().unwrap().to_string();
        // (pyramid stairs have no run-up to move)
        assert!(e.contains("0.5"), "{e}");
        let flat = Terrain::generate(TerrainSet::Dynamics, 0, 0).unwrap();
        assert!(flat.with_features_from(6.0).is_err());
    }

    #[test]
    fn pyramid_stairs_rise_ring_by_ring_every_way_out_of_the_pit_and_fall_from_the_top() {
        let climb = terrain_set(TerrainSet::Climb).unwrap();
        assert_eq!(climb.len(), 58, "the RL set's size, pyramids in place of the flights");
        let up = climb.iter().find(|s| s.label() == "pyramid_stairs_up-0.27").unwrap();
        let t = Terrain::generate(TerrainSet::Climb, up.id, 0).unwrap();
        let lay = layout().unwrap();
        let rim = lay.pyramid_platform + lay.pyramid_steps as f64 * lay.tread;
        // Along either axis or a diagonal (the rings are squares: a point's ring is its
        // larger coordinate's).
        for (dx, dy) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, -1.0)] {
            assert_eq!(t.height_at(0.5 * dx, 0.5 * dy), 0.0, "the pit's floor");
            let r = lay.pyramid_platform + 2.5 * lay.tread;
            assert!((t.height_at(r * dx, r * dy) - 3.0 * 0.27).abs() < 1e-9, "half a tread into the third ring");
            assert!((t.height_at((rim + 3.0) * dx, (rim + 3.0) * dy) - 8.0 * 0.27).abs() < 1e-9, "the plateau");
        }
        let down = climb.iter().find(|s| s.label() == "pyramid_stairs_down-0.05").unwrap();
        let d = Terrain::generate(TerrainSet::Climb, down.id, 0).unwrap();
        assert!((d.height_at(0.0, 0.0) - 0.4).abs() < 1e-9, "the top platform: 8 risers");
        assert!((d.height_at(-(lay.pyramid_platform + 0.5 * lay.tread), 0.0) - 0.35).abs() < 1e-9);
        assert_eq!(d.height_at(rim + 0.1, 0.0), 0.0);
        assert!(up.kind.is_stairs() && down.kind.is_stairs() && !TerrainKind::Rough.is_stairs());
        // The evaluation's pits: the climbing stair and the sweep's 5 cm one.
        let eval: Vec<String> = terrain_set(TerrainSet::Eval).unwrap().iter().map(|s| s.label()).collect();
        assert_eq!(eval[3..], ["pyramid_stairs_up-0.27", "pyramid_stairs_up-0.05"]);
    }

    #[test]
    fn stairs_rise_by_their_level_at_each_tread() {
        let id = terrain_set(TerrainSet::Dynamics).unwrap().iter().find(|s| s.label() == "stairs_up-0.09").unwrap().id;
        let t = Terrain::generate(TerrainSet::Dynamics, id, 0).unwrap();
        assert_eq!(t.height_at(0.0, 0.0), 0.0);
        assert!((t.height_at(1.0 + 0.31 * 2.5, 0.3) - 0.27).abs() < 1e-9);
        let down = Terrain::generate(TerrainSet::Dynamics, id + 6, 0).unwrap();
        assert_eq!(down.spec.kind, TerrainKind::StairsDown);
        assert!(down.height_at(0.0, 0.0) > down.height_at(5.0, 0.0));
    }
}
