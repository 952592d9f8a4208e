//! The one encode/decode pair. Every message on every bus is an [`Envelope`]: a msgpack
//! map with the schema name and version, the sender, its per-sender sequence number and
//! a timestamp, around the message body (itself msgpack, carried as a byte string so
//! the envelope can be read without knowing the body's type), and the body's CRC-32, so
//! that a body damaged on the way (seen after a cut link) is told from a bad sender's and
//! recovered rather than handed on.

use crate::schema::Message;
use serde::{Deserialize, Serialize};

/// Version of the envelope layout itself (not of the message inside).
pub const WIRE_VERSION: u8 = 1;

/// Who sent a message and when: filled in by the publisher.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    pub wire: u8,
    pub schema: String,
    pub version: u16,
    pub sender: String,
    pub seq: u64,
    pub stamp_ns: u64,
}

#[derive(Serialize)]
struct EnvelopeOut<'a> {
    #[serde(flatten)]
    header: &'a Header,
    #[serde(with = "serde_bytes")]
    body: &'a [u8],
    crc: u32,
}

/// A decoded envelope whose body borrows from the received bytes.
#[derive(Debug, Deserialize)]
pub struct Envelope<'a> {
    pub wire: u8,
    pub schema: String,
    pub version: u16,
    pub sender: String,
    pub seq: u64,
    pub stamp_ns: u64,
    #[serde(borrow, with = "serde_bytes")]
    pub body: &'a [u8],
    /// CRC-32 of the body (absent in envelopes written before it existed).
    #[serde(default)]
    pub crc: Option<u32>,
}

#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("corrupt envelope ({len} bytes): {source}")]
    CorruptEnvelope { len: usize, source: rmp_serde::decode::Error },
    #[error("envelope wire version {found} is not {WIRE_VERSION} (peer built from another dmcm?)")]
    WireVersion { found: u8 },
    #[error("expected schema {expected}, got {found} from {sender}")]
    WrongSchema { expected: &'static str, found: String, sender: String },
    #[error("schema {schema} version {found} from {sender} is not the supported version {expected}")]
    WrongVersion { schema: String, expected: u16, found: u16, sender: String },
    #[error("{schema} body from {sender} seq {seq} damaged on the way: its CRC-32 is {found:08x}, the sender's {expected:08x}")]
    Damaged { schema: String, sender: String, seq: u64, expected: u32, found: u32 },
    #[error("corrupt {schema} body from {sender} seq {seq}: {source}")]
    CorruptBody { schema: String, sender: String, seq: u64, source: rmp_serde::decode::Error },
    #[error("invalid {schema} from {sender} seq {seq}: {reason}")]
    Invalid { schema: String, sender: String, seq: u64, reason: String },
    #[error("encoding {schema}: {source}")]
    Encode { schema: &'static str, source: rmp_serde::encode::Error },
}

/// Encodes `msg` inside an envelope with the given sender, sequence number and time.
///
/// One buffer, one pass: the header fields, then the body serialized straight into a
/// `bin 32` whose length is patched afterwards (no intermediate copy of a 600 kB task).
pub fn encode<M: Message>(msg: &M, sender: &str, seq: u64, stamp_ns: u64) -> Result<Vec<u8>, CodecError> {
    let fail = |source| CodecError::Encode { schema: M::SCHEMA, source };
    let io = |e: rmp::encode::ValueWriteError| fail(rmp_serde::encode::Error::InvalidValueWrite(e));
    let mut out = Vec::with_capacity(msg.size_hint() + sender.len() + 128);
    rmp::encode::write_map_len(&mut out, 8).map_err(io)?;
    for (key, value) in
        [("wire", WIRE_VERSION as u64), ("version", M::VERSION as u64), ("seq", seq), ("stamp_ns", stamp_ns)]
    {
        rmp::encode::write_str(&mut out, key).map_err(io)?;
        rmp::encode::write_uint(&mut out, value).map_err(io)?;
    }
    for (key, value) in [("schema", M::SCHEMA), ("sender", sender)] {
        rmp::encode::write_str(&mut out, key).map_err(io)?;
        rmp::encode::write_str(&mut out, value).map_err(io)?;
    }
    rmp::encode::write_str(&mut out, "body").map_err(io)?;
    out.push(0xc6); // bin 32
    let len_at = out.len();
    out.extend_from_slice(&[0; 4]);
    rmp_serde::encode::write_named(&mut out, msg).map_err(fail)?;
    let body_len = u32::try_from(out.len() - len_at - 4)
        .map_err(|_| fail(rmp_serde::encode::Error::Syntax("message body over 4 GiB".into())))?;
    out[len_at..len_at + 4].copy_from_slice(&body_len.to_be_bytes());
    let crc = crc32fast::hash(&out[len_at + 4..]);
    rmp::encode::write_str(&mut out, "crc").map_err(io)?;
    rmp::encode::write_uint(&mut out, crc as u64).map_err(io)?;
    Ok(out)
}

/// Wraps an already-encoded body (used by tests that forge bad messages, and by replay).
pub fn encode_raw(header: &Header, body: &[u8]) -> Result<Vec<u8>, rmp_serde::encode::Error> {
    let mut out = Vec::with_capacity(body.len() + 96);
    let env = EnvelopeOut { header, body, crc: crc32fast::hash(body) };
    env.serialize(&mut rmp_serde::Serializer::new(&mut out).with_struct_map())?;
    Ok(out)
}

/// Reads the envelope without decoding the body (nor checking it against its CRC: the
/// bytes came from memory or were checked where they arrived, `open_checked`).
pub fn open(bytes: &[u8]) -> Result<Envelope<'_>, CodecError> {
    let env: Envelope<'_> =
        rmp_serde::from_slice(bytes).map_err(|source| CodecError::CorruptEnvelope { len: bytes.len(), source })?;
    if env.wire != WIRE_VERSION {
        return Err(CodecError::WireVersion { found: env.wire });
    }
    Ok(env)
}

/// `open`, and the body checked against its CRC: for bytes that crossed a network or
/// were read from a file (once, where they arrive). An envelope without a CRC (written
/// before it existed) is taken as it is.
pub fn open_checked(bytes: &[u8]) -> Result<Envelope<'_>, CodecError> {
    let env = open(bytes)?;
    if let Some(expected) = env.crc {
        let found = crc32fast::hash(env.body);
        if found != expected {
            return Err(CodecError::Damaged { schema: env.schema, sender: env.sender, seq: env.seq, expected, found });
        }
    }
    Ok(env)
}

impl Envelope<'_> {
    pub fn header(&self) -> Header {
        Header {
            wire: self.wire,
            schema: self.schema.clone(),
            version: self.version,
            sender: self.sender.clone(),
            seq: self.seq,
            stamp_ns: self.stamp_ns,
        }
    }

    /// Whether the body is of type `M` (by schema name; the version is checked by `decode`).
    pub fn is<M: Message>(&self) -> bool {
        self.schema == M::SCHEMA
    }

    /// Decodes the body as `V`, a borrowing view of `M` (e.g. `TaskView` of `Task`),
    /// checking `M`'s schema name and version first.
    pub fn decode_view<'b, M: Message, V: Deserialize<'b>>(&'b self) -> Result<V, CodecError> {
        self.check::<M>()?;
        rmp_serde::from_slice(self.body).map_err(|source| CodecError::CorruptBody {
            schema: self.schema.clone(),
            sender: self.sender.clone(),
            seq: self.seq,
            source,
        })
    }

    fn check<M: Message>(&self) -> Result<(), CodecError> {
        if self.schema != M::SCHEMA {
            return Err(CodecError::WrongSchema {
                expected: M::SCHEMA,
                found: self.schema.clone(),
                sender: self.sender.clone(),
            });
        }
        if self.version != M::VERSION {
            return Err(CodecError::WrongVersion {
                schema: self.schema.clone(),
                expected: M::VERSION,
                found: self.version,
                sender: self.sender.clone(),
            });
        }
        Ok(())
    }

    /// Decodes the body as `M`, checking schema name and version first.
    pub fn decode<M: Message>(&self) -> Result<M, CodecError> {
        self.decode_view::<M, M>()
    }
}

/// Opens and decodes in one call.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<(Header, M), CodecError> {
    let env = open(bytes)?;
    let msg = env.decode::<M>()?;
    Ok((env.header(), msg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::{F32Array, FactorLabels, Task};

    fn task() -> Task {
        Task {
            task_id: "t1".into(),
            factors: FactorLabels::default(),
            inputs: F32Array::new(vec![2, 2], &[1.0, 2.0, 3.0, 4.0]).unwrap(),
            targets: F32Array::new(vec![2, 1], &[5.0, 6.0]).unwrap(),
            rollout: None,
            commands: vec![],
        }
    }

    #[test]
    fn round_trip_keeps_header_and_body() {
        let bytes = encode(&task(), "src/a", 7, 99).unwrap();
        let (h, t) = decode::<Task>(&bytes).unwrap();
        assert_eq!((h.sender.as_str(), h.seq, h.stamp_ns), ("src/a", 7, 99));
        assert_eq!(t, task());
    }

    #[test]
    fn arrays_travel_as_bytes() {
        let t = Task { inputs: F32Array::new(vec![1000], &vec![0.5; 1000]).unwrap(), ..task() };
        let bytes = encode(&t, "s", 0, 0).unwrap();
        // a msgpack float array would need 5 bytes per value
        assert!(bytes.len() < 4000 + 200, "{} bytes", bytes.len());
    }

    #[test]
    fn corrupt_and_mismatched_are_named() {
        assert!(matches!(open(b"\x93garbage"), Err(CodecError::CorruptEnvelope { .. })));
        let bytes = encode(&task(), "s", 0, 0).unwrap();
        let env = open(&bytes).unwrap();
        let err = env.decode::<crate::schema::Metrics>().unwrap_err();
        assert!(err.to_string().contains("expected schema dmcm.Metrics, got dmcm.Task"), "{err}");
        let mut h = env.header();
        h.version = 9;
        let forged = encode_raw(&h, env.body).unwrap();
        let err = open(&forged).unwrap().decode::<Task>().unwrap_err();
        assert!(err.to_string().contains("version 9"), "{err}");
    }

    #[test]
    fn a_body_damaged_on_the_way_is_told_from_a_bad_one_and_an_envelope_without_a_checksum_still_opens() {
        let mut bytes = encode(&task(), "s", 7, 0).unwrap();
        assert!(open(&bytes).unwrap().crc.is_some());
        // One byte of the body changed (the last bytes are the checksum's key and value).
        let at = bytes.len() - 20;
        bytes[at] ^= 0x40;
        assert!(open(&bytes).is_ok(), "open leaves the body unchecked");
        let err = open_checked(&bytes).unwrap_err();
        assert!(matches!(&err, CodecError::Damaged { sender, seq: 7, .. } if sender == "s"), "{err}");
        assert!(err.to_string().contains("damaged on the way"), "{err}");
        // An envelope written before the checksum existed: the seven fields alone.
        let env = open(&encode(&task(), "s", 7, 0).unwrap()).unwrap().header();
        let body = rmp_serde::to_vec_named(&task()).unwrap();
        let old = EnvelopeOld { header: &env, body: &body };
        let mut old_bytes = Vec::new();
        old.serialize(&mut rmp_serde::Serializer::new(&mut old_bytes).with_struct_map()).unwrap();
        let opened = open_checked(&old_bytes).unwrap();
        assert_eq!(opened.crc, None);
        assert_eq!(opened.decode::<Task>().unwrap(), task());
    }

    #[derive(Serialize)]
    struct EnvelopeOld<'a> {
        #[serde(flatten)]
        header: &'a Header,
        #[serde(with = "serde_bytes")]
        body: &'a [u8],
    }
}
