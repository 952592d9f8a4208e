//! ONNX files for the policy's networks, written directly as the protobuf messages of
//! `onnx.proto` that an MLP needs (Gemm, Elu, Gather, Concat at opset 13): no ONNX or
//! protobuf library, and nothing the file holds that its reader does not need.

use tch::Tensor;

/// The opset the nodes are written for (Gemm-13, Elu-6, Gather-13, Concat-13).
const OPSET: i64 = 13;
/// IR version 8 (ONNX 1.10), which every runtime that reads opset 13 accepts.
const IR_VERSION: i64 = 8;
/// `TensorProto.DataType`.
const FLOAT: i64 = 1;
const INT64: i64 = 7;
/// `AttributeProto.AttributeType`.
const ATTR_FLOAT: i64 = 1;
const ATTR_INT: i64 = 2;

/// One protobuf message under construction (fields appended in any order).
#[derive(Default)]
struct Msg(Vec<u8>);

impl Msg {
    fn key(&mut self, field: u32, wire: u8) {
        self.raw_varint(((field as u64) << 3) | wire as u64);
    }
    fn raw_varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    /// int32 / int64 / enum (two's complement for negatives, as protobuf does).
    fn int(mut self, field: u32, v: i64) -> Msg {
        self.key(field, 0);
        self.raw_varint(v as u64);
        self
    }
    fn float(mut self, field: u32, v: f32) -> Msg {
        self.key(field, 5);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn bytes(mut self, field: u32, b: &[u8]) -> Msg {
        self.key(field, 2);
        self.raw_varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn str(self, field: u32, s: &str) -> Msg {
        self.bytes(field, s.as_bytes())
    }
    fn msg(self, field: u32, m: Msg) -> Msg {
        self.bytes(field, &m.0)
    }
}

/// A graph of one input `[batch, width]` and one output, built node by node.
pub(crate) struct Graph {
    nodes: Vec<Msg>,
    initializers: Vec<Msg>,
    values: usize,
}

/// What went wrong reading a weight out of tch.
#[derive(Debug, thiserror::Error)]
#[error("weight {name}: {source}")]
pub struct WeightError {
    name: String,
    source: tch::TchError,
}

impl Graph {
    pub(crate) fn new() -> Graph {
        Graph { nodes: Vec::new(), initializers: Vec::new(), values: 0 }
    }

    fn fresh(&mut self, what: &str) -> String {
        self.values += 1;
        format!("{what}_{}", self.values)
    }

    fn node(&mut self, op: &str, inputs: &[&str], attributes: Vec<Msg>) -> String {
        let out = self.fresh(&op.to_lowercase());
        let mut n = Msg::default();
        for i in inputs {
            n = n.str(1, i);
        }
        n = n.str(2, &out).str(3, &out).str(4, op);
        for a in attributes {
            n = n.msg(5, a);
        }
        self.nodes.push(n);
        out
    }

    /// A constant of f32 values with `dims`, by name.
    fn floats(&mut self, name: &str, dims: &[i64], values: &[f32]) -> String {
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.constant(name, dims, FLOAT, raw)
    }

    fn int64s(&mut self, name: &str, values: &[i64]) -> String {
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.constant(name, &[values.len() as i64], INT64, raw)
    }

    fn constant(&mut self, name: &str, dims: &[i64], kind: i64, raw: Vec<u8>) -> String {
        let mut t = Msg::default();
        for &d in dims {
            t = t.int(1, d);
        }
        self.initializers.push(t.int(2, kind).str(8, name).bytes(9, &raw));
        name.to_string()
    }

    /// `x W^T + b` then an ELU between each two layers, as `nets::Mlp` computes; the
    /// weights named `prefix.l0.weight`, …, as in a dmcm checkpoint.
    pub(crate) fn mlp(&mut self, input: &str, layers: &[tch::nn::Linear], prefix: &str) -> Result<String, WeightError> {
        let mut x = input.to_string();
        for (i, l) in layers.iter().enumerate() {
            let last = i + 1 == layers.len();
            let layer = if last { format!("{prefix}.out") } else { format!("{prefix}.l{i}") };
            let w = self.weight(&format!("{layer}.weight"), &l.ws)?;
            let out_dim = l.ws.size()[0];
            let b = match &l.bs {
                Some(b) => self.weight(&format!("{layer}.bias"), b)?,
                None => self.floats(&format!("{layer}.bias"), &[out_dim], &vec![0.0; out_dim as usize]),
            };
            let trans_b = Msg::default().str(1, "transB").int(20, ATTR_INT).int(3, 1);
            x = self.node("Gemm", &[&x, &w, &b], vec![trans_b]);
            if !last {
                let alpha = Msg::default().str(1, "alpha").int(20, ATTR_FLOAT).float(2, 1.0);
                x = self.node("Elu", &[&x], vec![alpha]);
            }
        }
        Ok(x)
    }

    fn weight(&mut self, name: &str, t: &Tensor) -> Result<String, WeightError> {
        let err = |source| WeightError { name: name.to_string(), source };
        let values = Vec::<f32>::try_from(t.to_kind(tch::Kind::Float).flatten(0, -1)).map_err(err)?;
        Ok(self.floats(name, &t.size(), &values))
    }

    /// Columns `indices` of `[batch, ·]` `input`, in that order.
    pub(crate) fn columns(&mut self, input: &str, indices: &[i64], name: &str) -> String {
        let idx = self.int64s(name, indices);
        let axis = Msg::default().str(1, "axis").int(20, ATTR_INT).int(3, 1);
        self.node("Gather", &[input, &idx], vec![axis])
    }

    /// `[batch, a + b]` from `[batch, a]` and `[batch, b]`.
    pub(crate) fn side_by_side(&mut self, a: &str, b: &str) -> String {
        let axis = Msg::default().str(1, "axis").int(20, ATTR_INT).int(3, 1);
        self.node("Concat", &[a, b], vec![axis])
    }

    /// The model file: `input` `[batch, input_width]` f32 in, the value `result` out as
    /// `output` `[batch, output_width]` (an Identity names it).
    pub(crate) fn model(mut self, input: (&str, i64), result: &str, output: (&str, i64), doc: &str) -> Vec<u8> {
        self.nodes.push(Msg::default().str(1, result).str(2, output.0).str(3, output.0).str(4, "Identity"));
        let value = |name: &str, width: i64| {
            let shape = Msg::default().msg(1, Msg::default().str(2, "batch")).msg(1, Msg::default().int(1, width));
            let tensor = Msg::default().int(1, FLOAT).msg(2, shape);
            Msg::default().str(1, name).msg(2, Msg::default().msg(1, tensor))
        };
        let mut g = Msg::default();
        for n in self.nodes {
            g = g.msg(1, n);
        }
        g = g.str(2, "dmcm_policy");
        for i in self.initializers {
            g = g.msg(5, i);
        }
        g = g.msg(11, value(input.0, input.1)).msg(12, value(output.0, output.1));
        let opset = Msg::default().str(1, "").int(2, OPSET);
        let model = Msg::default()
            .int(1, IR_VERSION)
            .str(2, "dmcm")
            .str(3, env!("CARGO_PKG_VERSION"))
            .str(6, doc)
            .msg(7, g)
            .msg(8, opset);
        model.0
    }
}
