//! What a Go1 task is labelled with: the factor labels the meta-learner groups by and a
//! policy's contexts are looked up by, and the grids collectors and policies default to.

use crate::{PropertySet, RobotProperties, Terrain, TerrainSet};
use dmcm_schema::factors::Factor;
use dmcm_schema::FactorLabels;

pub fn default_terrain_set() -> TerrainSet {
    TerrainSet::Dynamics
}

pub fn default_property_set() -> PropertySet {
    PropertySet::Training
}

/// A task's factor labels: what the meta-learner groups by and the policy's contexts are looked up by.
pub fn labels(t: &Terrain, pid: &str, p: &RobotProperties) -> FactorLabels {
    let s = &t.spec;
    FactorLabels {
        factors: vec![
            Factor {
                name: "terrain".into(),
                value_id: format!("{}/{:02}/{}", s.set.name(), s.id, s.label()),
                values: vec![s.id as f64, s.level, s.wavelength.unwrap_or(0.0), s.difficulty as f64, t.friction],
            },
            Factor { name: "robot".into(), value_id: pid.into(), values: p.values() },
        ],
    }
}
