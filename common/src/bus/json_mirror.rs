//! JSON copies of the small control-plane and metrics messages in a recording, so the
//! robotics ecosystem's viewers (Foxglove, the official `mcap` readers) plot a run's
//! losses and rates without knowing msgpack. A copy goes on the topic `KEY/json` with
//! message encoding `json` and a `jsonschema` schema; the msgpack original stays the
//! data plane (replay and datasets read only msgpack channels).

use crate::codec::Envelope;
use crate::schema::{ActorResult, Control, Message, Metrics};
use serde_json::{json, Value};

/// The message encoding of the originals.
pub const MSGPACK: &str = "msgpack";
/// The topic suffix of the JSON copies.
pub const JSON_SUFFIX: &str = "/json";

/// One JSON copy: its schema's name and JSON Schema, and the message as JSON bytes.
pub struct JsonCopy {
    pub schema_name: &'static str,
    pub schema: &'static str,
    pub data: Vec<u8>,
}

const METRICS_SCHEMA: &str = r#"{"title":"dmcm.Metrics","type":"object","properties":{"sender":{"type":"string"},"seq":{"type":"integer"},"stamp_ns":{"type":"integer"},"step":{"type":"integer"},"values":{"type":"object","additionalProperties":{"type":["number","null"]}}}}"#;
const CONTROL_SCHEMA: &str = r#"{"title":"dmcm.Control","type":"object","properties":{"sender":{"type":"string"},"seq":{"type":"integer"},"stamp_ns":{"type":"integer"},"control":{"type":"object"}}}"#;
const RESULT_SCHEMA: &str = r#"{"title":"dmcm.ActorResult","type":"object","properties":{"sender":{"type":"string"},"seq":{"type":"integer"},"stamp_ns":{"type":"integer"},"result":{"type":"object"}}}"#;

fn with_header(env: &Envelope<'_>, mut body: Value) -> Value {
    if let Value::Object(map) = &mut body {
        map.insert("sender".into(), json!(env.sender));
        map.insert("seq".into(), json!(env.seq));
        map.insert("stamp_ns".into(), json!(env.stamp_ns));
    }
    body
}

/// The JSON copy of a metrics, control or result message; `None` for anything else
/// (tasks, weights: the data plane) or a message that does not decode.
pub fn json_copy(env: &Envelope<'_>) -> Option<JsonCopy> {
    let (schema_name, schema, body) = if env.schema == Metrics::SCHEMA {
        let m: Metrics = env.decode().ok()?;
        ("dmcm.Metrics", METRICS_SCHEMA, json!({ "step": m.step, "values": m.values }))
    } else if env.schema == Control::SCHEMA {
        let c: Control = env.decode().ok()?;
        ("dmcm.Control", CONTROL_SCHEMA, json!({ "control": c }))
    } else if env.schema == ActorResult::SCHEMA {
        let r: ActorResult = env.decode().ok()?;
        ("dmcm.ActorResult", RESULT_SCHEMA, json!({ "result": r }))
    } else {
        return None;
    };
    let data = serde_json::to_vec(&with_header(env, body)).ok()?;
    Some(JsonCopy { schema_name, schema, data })
}
