//! Policy-evaluation trials written for viewers: an MCAP of JSON messages in Foxglove's
//! schemas, which Foxglove and other MCAP viewers draw in 3D without any dmcm code.
//! Per trial, `/<condition>/trial_<i>/trunk` carries `foxglove.FrameTransform`s of the
//! trunk in the world at every control step, and `/<condition>/trial_<i>/scene` one
//! `foxglove.SceneUpdate` with the trunk's box (locked to its frame) and the terrain's
//! steps. Time runs from 0 in each trial.

use anyhow::{Context, Result};
use dmcm_actors::go1::world::CONTROL_DT;
use dmcm_actors::ppo::policy_eval::Trajectory;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

/// The trunk box of `data/go1/go1.xml` (full sizes, m).
const TRUNK: [f64; 3] = [0.25, 0.08, 0.114];

const VEC3: &str =
    r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#;
const QUAT: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#;
const TIME: &str = r#"{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}}"#;

fn frame_transform_schema() -> String {
    format!(
        r#"{{"title":"foxglove.FrameTransform","type":"object","properties":{{"timestamp":{TIME},"parent_frame_id":{{"type":"string"}},"child_frame_id":{{"type":"string"}},"translation":{VEC3},"rotation":{QUAT}}}}}"#
    )
}

fn scene_update_schema() -> String {
    let pose = format!(r#"{{"type":"object","properties":{{"position":{VEC3},"orientation":{QUAT}}}}}"#);
    let color = r#"{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}}"#;
    let cube = format!(r#"{{"type":"object","properties":{{"pose":{pose},"size":{VEC3},"color":{color}}}}}"#);
    let entity = format!(
        r#"{{"type":"object","properties":{{"timestamp":{TIME},"frame_id":{{"type":"string"}},"id":{{"type":"string"}},"lifetime":{TIME},"frame_locked":{{"type":"boolean"}},"cubes":{{"type":"array","items":{cube}}}}}}}"#
    );
    format!(
        r#"{{"title":"foxglove.SceneUpdate","type":"object","properties":{{"deletions":{{"type":"array"}},"entities":{{"type":"array","items":{entity}}}}}}}"#
    )
}

fn time(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

fn cube(center: [f64; 3], size: [f64; 3], rgba: [f64; 4]) -> Value {
    json!({
        "pose": { "position": { "x": center[0], "y": center[1], "z": center[2] },
                  "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 } },
        "size": { "x": size[0], "y": size[1], "z": size[2] },
        "color": { "r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3] },
    })
}

fn scene(t: &Trajectory, trunk_frame: &str) -> Value {
    let trunk_color = if t.fell { [0.85, 0.2, 0.2, 1.0] } else { [0.2, 0.6, 0.9, 1.0] };
    let steps: Vec<Value> = t
        .blocks
        .iter()
        .map(|b| cube(b.center, [2.0 * b.half[0], 2.0 * b.half[1], 2.0 * b.half[2]], [0.6, 0.6, 0.55, 1.0]))
        .collect();
    let entity = |frame: &str, id: &str, cubes: Vec<Value>| {
        json!({ "timestamp": time(0), "frame_id": frame, "id": id, "lifetime": time(0),
                "frame_locked": true, "cubes": cubes })
    };
    json!({
        "deletions": [],
        "entities": [
            entity(trunk_frame, "trunk", vec![cube([0.0; 3], TRUNK, trunk_color)]),
            entity("world", "terrain", steps),
        ],
    })
}

/// Writes every condition's kept trials to `path`; returns the number of messages.
pub fn write(path: &Path, conditions: &[(String, Vec<Trajectory>)]) -> Result<u64> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let file = std::fs::File::create(path).with_context(|| format!("{}", path.display()))?;
    let mut w =
        mcap::WriteOptions::new().compression(Some(mcap::Compression::Lz4)).profile("").create(BufWriter::new(file))?;
    let tf = w.add_schema("foxglove.FrameTransform", "jsonschema", frame_transform_schema().as_bytes())?;
    let su = w.add_schema("foxglove.SceneUpdate", "jsonschema", scene_update_schema().as_bytes())?;
    let dt_ns = (CONTROL_DT * 1e9).round() as u64;
    let mut messages = 0u64;
    for (condition, trials) in conditions {
        for t in trials {
            let prefix = format!("/{condition}/trial_{}", t.trial);
            let frame = format!("{condition}/trial_{}/trunk", t.trial);
            let trunk = w.add_channel(tf, &format!("{prefix}/trunk"), "json", &BTreeMap::new())?;
            let scene_ch = w.add_channel(su, &format!("{prefix}/scene"), "json", &BTreeMap::new())?;
            let header = |channel_id, sequence, ns| mcap::records::MessageHeader {
                channel_id,
                sequence,
                log_time: ns,
                publish_time: ns,
            };
            w.write_to_known_channel(&header(scene_ch, 0, 0), serde_json::to_string(&scene(t, &frame))?.as_bytes())?;
            messages += 1;
            for (k, (p, q)) in t.poses.iter().enumerate() {
                let ns = k as u64 * dt_ns;
                let m = json!({
                    "timestamp": time(ns),
                    "parent_frame_id": "world",
                    "child_frame_id": frame,
                    "translation": { "x": p[0], "y": p[1], "z": p[2] },
                    "rotation": { "x": q[1], "y": q[2], "z": q[3], "w": q[0] },
                });
                w.write_to_known_channel(&header(trunk, k as u32, ns), serde_json::to_string(&m)?.as_bytes())?;
                messages += 1;
            }
        }
    }
    w.finish()?;
    Ok(messages)
}
