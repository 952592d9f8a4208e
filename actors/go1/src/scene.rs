//! One task's MJCF: `data/go1/go1.xml` with the task's terrain put between its TERRAIN
//! markers, and the trunk's mass and centre of mass moved by the payload and COM shift.

use super::properties::RobotProperties;
use super::terrain::Terrain;

/// The robot model as written (compiled into the binary, so no working directory matters).
pub const GO1_XML: &str = include_str!("../../../data/go1/go1.xml");

const TRUNK_INERTIAL: &str =
    r#"<inertial pos="0.0223 0.002 -0.0005" quat="-0.00342088 0.705204 0.000106698 0.708996" mass="5.204""#;
const TRUNK_MASS: f64 = 5.204;
const TRUNK_COM: [f64; 3] = [0.0223, 0.002, -0.0005];
const HOME_KEY: &str = r#"<key name="home" qpos="0 0 0.27 "#;
/// The joints' default in `go1.xml`, which the robot's joint model replaces.
const JOINT_DEFAULT: &str = r#"<joint axis="0 1 0" damping="0.1" armature="0.01" frictionloss="0.1"/>"#;
/// Trunk height of the home keyframe over flat ground (m).
pub const HOME_HEIGHT: f64 = 0.27;

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("data/go1/go1.xml lacks the marker {0:?} the scene builder fills in")]
    Marker(&'static str),
    #[error("payload {0} kg leaves the trunk without mass (it weighs {TRUNK_MASS} kg)")]
    Payload(f64),
    #[error("robot joint model: {0}")]
    Joints(&'static str),
}

fn replace_between(xml: &str, begin: &'static str, end: &'static str, with: &str) -> Result<String, SceneError> {
    let a = xml.find(begin).ok_or(SceneError::Marker(begin))? + begin.len();
    let b = a + xml[a..].find(end).ok_or(SceneError::Marker(end))?;
    Ok(format!("{}{}{}", &xml[..a], with, &xml[b..]))
}

/// The scene of one task.
pub fn scene_xml(terrain: &Terrain, props: &RobotProperties) -> Result<String, SceneError> {
    scene_xml_parts(terrain, props, true)
}

/// The scene, with the heightfield's elevation in the XML or left to be set in the
/// compiled model (`Terrain::mjcf_parts`).
pub fn scene_xml_parts(
    terrain: &Terrain,
    props: &RobotProperties,
    elevation_in_xml: bool,
) -> Result<String, SceneError> {
    if TRUNK_MASS + props.payload_kg <= 0.1 {
        return Err(SceneError::Payload(props.payload_kg));
    }
    let (assets, geoms) = terrain.mjcf_parts(elevation_in_xml);
    let xml = replace_between(GO1_XML, "<!-- TERRAIN ASSETS BEGIN -->", "<!-- TERRAIN ASSETS END -->", &assets)?;
    let xml = replace_between(&xml, "<!-- TERRAIN BEGIN -->", "<!-- TERRAIN END -->", &geoms)?;
    if !xml.contains(TRUNK_INERTIAL) {
        return Err(SceneError::Marker("the trunk's <inertial>"));
    }
    let inertial = format!(
        r#"<inertial pos="{} {} {}" quat="-0.00342088 0.705204 0.000106698 0.708996" mass="{}""#,
        TRUNK_COM[0] + props.com_shift_m[0],
        TRUNK_COM[1] + props.com_shift_m[1],
        TRUNK_COM[2],
        TRUNK_MASS + props.payload_kg
    );
    let xml = xml.replacen(TRUNK_INERTIAL, &inertial, 1);
    if !xml.contains(JOINT_DEFAULT) {
        return Err(SceneError::Marker("the joints' <joint> default"));
    }
    let j = &props.joints;
    j.check().map_err(SceneError::Joints)?;
    let joints = format!(
        r#"<joint axis="0 1 0" damping="{}" armature="{}" frictionloss="{}"/>"#,
        j.damping, j.armature, j.friction_loss
    );
    let xml = xml.replacen(JOINT_DEFAULT, &joints, 1);
    if !xml.contains(HOME_KEY) {
        return Err(SceneError::Marker("the home keyframe"));
    }
    let start = HOME_HEIGHT + terrain.height_at(0.0, 0.0) + 0.02;
    Ok(xml.replacen(HOME_KEY, &format!(r#"<key name="home" qpos="0 0 {start} "#), 1))
}
