//! Where a rollout puts the robot at each reset. The course start (the origin, facing
//! +x, before the flat run-up) suits a policy that walks the course. Data for the
//! dynamics model needs the robot on the terrain's features: under random commands a
//! trot wanders about a metre from where it starts, so from the course start it would
//! hardly leave the flat run-up, and every terrain would look alike. `OnTerrain` drops
//! it at a random pose over the featured part of the course instead, a new pose after
//! every fall, drawn from the task's seed. On stairs the heading is drawn near the
//! stairs' axis (up or down them): a robot dropped across two steps sideways rolls off
//! before it takes a step.

use super::terrain::{Layout, TerrainKind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Distance (m) kept between a drawn start and the edges of the featured course, so
/// that a robot wandering for a few seconds stays on the terrain.
pub const EDGE_MARGIN: f64 = 2.5;
/// How far (rad) a start on stairs may turn from their axis.
pub const STAIRS_YAW: f64 = 0.15;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Spawn {
    /// The origin, facing +x, at every reset.
    CourseStart,
    /// A uniform position over the featured course (past the run-up, `EDGE_MARGIN` from
    /// its edges) and a uniform heading, drawn anew at every reset.
    #[default]
    OnTerrain,
}

/// A start: trunk position on the ground plane (m) and heading (rad).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StartPose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// Draws the start of each episode of one rollout.
pub struct Spawner {
    kind: Spawn,
    x: [f64; 2],
    y: [f64; 2],
    along_x: bool,
    rng: ChaCha8Rng,
}

impl Spawner {
    pub fn new(kind: Spawn, layout: &Layout, terrain: TerrainKind, seed: u64) -> Spawner {
        let x = [layout.run_up + EDGE_MARGIN, layout.x_max - EDGE_MARGIN];
        let y = [-layout.half_width + EDGE_MARGIN, layout.half_width - EDGE_MARGIN];
        let along_x = matches!(terrain, TerrainKind::StairsUp | TerrainKind::StairsDown);
        // Pyramid stairs lie around the start: spawn on them, facing any way.
        let (x, y) = match terrain {
            TerrainKind::PyramidStairsUp | TerrainKind::PyramidStairsDown => {
                let r = layout.pyramid_platform + layout.pyramid_steps as f64 * layout.tread;
                ([-r, r], [-r, r])
            }
            _ => (x, y),
        };
        Spawner { kind, x, y, along_x, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    /// Always the course start.
    pub fn course_start() -> Spawner {
        Spawner { kind: Spawn::CourseStart, x: [0.0; 2], y: [0.0; 2], along_x: true, rng: ChaCha8Rng::seed_from_u64(0) }
    }

    pub fn draw(&mut self) -> StartPose {
        match self.kind {
            Spawn::CourseStart => StartPose::default(),
            Spawn::OnTerrain => {
                let pi = std::f64::consts::PI;
                let x = self.rng.random_range(self.x[0]..=self.x[1]);
                let y = self.rng.random_range(self.y[0]..=self.y[1]);
                let yaw = if self.along_x {
                    let up = self.rng.random_bool(0.5);
                    self.rng.random_range(-STAIRS_YAW..=STAIRS_YAW) + if up { 0.0 } else { pi }
                } else {
                    self.rng.random_range(-pi..pi)
                };
                StartPose { x, y, yaw }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::layout;

    #[test]
    fn starts_on_terrain_lie_inside_the_featured_course_and_vary() {
        let lay = layout().unwrap();
        let mut s = Spawner::new(Spawn::OnTerrain, lay, TerrainKind::Wavy, 7);
        let poses: Vec<StartPose> = (0..200).map(|_| s.draw()).collect();
        for p in &poses {
            assert!(p.x >= lay.run_up + EDGE_MARGIN && p.x <= lay.x_max - EDGE_MARGIN, "{p:?}");
            assert!(p.y.abs() <= lay.half_width - EDGE_MARGIN && p.yaw.abs() <= std::f64::consts::PI, "{p:?}");
        }
        let spread = |f: fn(&StartPose) -> f64| {
            let (lo, hi) = poses.iter().map(f).fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
            hi - lo
        };
        assert!(spread(|p| p.x) > 15.0 && spread(|p| p.y) > 3.0 && spread(|p| p.yaw) > 5.0);
        let mut again = Spawner::new(Spawn::OnTerrain, lay, TerrainKind::Wavy, 7);
        assert_eq!(again.draw(), poses[0], "the same seed, the same starts");
        let mut stairs = Spawner::new(Spawn::OnTerrain, lay, TerrainKind::StairsUp, 7);
        let yaws: Vec<f64> = (0..200).map(|_| stairs.draw().yaw).collect();
        let off_axis = |y: &f64| y.abs().min((y.abs() - std::f64::consts::PI).abs());
        assert!(yaws.iter().all(|y| off_axis(y) <= STAIRS_YAW + 1e-12), "stairs starts face up or down them");
        assert!(yaws.iter().any(|y| y.abs() > 2.0) && yaws.iter().any(|y| y.abs() < 1.0), "both up and down");
        assert_eq!(Spawner::course_start().draw(), StartPose::default());
    }
}
