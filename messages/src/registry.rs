//! The registry of message types: the one list from which [`AnyMessage`], [`schemas`], the
//! decoding by schema name and the log times derive. Adding a message type is adding it to the
//! `registry!` list (and giving it its [`Message`] impl).

use crate::codec::{self, CodecError, MAX_PAYLOAD_BYTES};
use crate::keys::Topic;
use crate::message::Message;
use crate::types::{
    AbsoluteSpot, Alert, BaselinePoint, CalibrationMatrix, CorrectedBatch, Diagnostic,
    OperatorEvent, VariometerBatch,
};

macro_rules! registry {
    ($($name:ident),* $(,)?) => {
        /// Any message, decoded by its schema name.
        // A matrix (with its covariance) is the largest variant; values are decoded one at a
        // time and handed on, so the size costs nothing that a box per message would not cost
        // more.
        #[allow(clippy::large_enum_variant)]
        #[derive(Debug, Clone, PartialEq)]
        pub enum AnyMessage {
            $(
                #[doc = concat!("A `", stringify!($name), "`.")]
                $name($name),
            )*
        }

        /// Schema names this build reads, with their field descriptions, in registry order.
        pub fn schemas() -> Vec<(String, &'static str)> {
            vec![$(($name::schema(), $name::FIELDS)),*]
        }

        impl AnyMessage {
            /// Decodes a payload of the named schema (`geomag/<Type>/<version>`; every version
            /// this build reads).
            ///
            /// # Errors
            /// [`CodecError::UnknownSchema`] for a schema this build does not read, or the
            /// decoding error.
            pub fn decode(schema: &str, payload: &[u8]) -> Result<AnyMessage, CodecError> {
                let type_name = schema
                    .strip_prefix("geomag/")
                    .map(|rest| rest.rsplit_once('/').map_or(rest, |(name, _)| name));
                $(
                    if type_name == Some($name::TYPE) {
                        return Ok(AnyMessage::$name(codec::decode(payload)?));
                    }
                )*
                Err(CodecError::UnknownSchema(schema.to_string()))
            }

            /// The instant the message describes.
            pub fn log_time_ns(&self) -> i64 {
                match self {
                    $(AnyMessage::$name(m) => m.log_time_ns(),)*
                }
            }

            /// The topic the message is published on.
            pub fn topic(&self) -> Topic {
                match self {
                    $(AnyMessage::$name(m) => m.topic(),)*
                }
            }

            /// The payload of the message (its type's current version).
            ///
            /// # Errors
            /// As [`codec::encode`].
            pub fn encode(&self) -> Result<Vec<u8>, CodecError> {
                match self {
                    $(AnyMessage::$name(m) => codec::encode(m),)*
                }
            }

            /// The message's schema name (`geomag/<Type>/<version>`).
            pub fn schema(&self) -> String {
                match self {
                    $(AnyMessage::$name(_) => $name::schema(),)*
                }
            }
        }

        /// Serialises the message itself (no variant tag): the fields of its type.
        impl serde::Serialize for AnyMessage {
            fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                match self {
                    $(AnyMessage::$name(m) => m.serialize(serializer),)*
                }
            }
        }
    };
}

registry!(
    VariometerBatch,
    AbsoluteSpot,
    CalibrationMatrix,
    BaselinePoint,
    Diagnostic,
    CorrectedBatch,
    Alert,
    OperatorEvent,
);

impl AnyMessage {
    /// The instant a payload of the named schema describes, with the payload checked as
    /// [`AnyMessage::decode`] checks it; the batch types are read in place, without building
    /// the message (the recorder's hot path).
    ///
    /// # Errors
    /// As [`AnyMessage::decode`].
    pub fn log_time_of(schema: &str, payload: &[u8]) -> Result<i64, CodecError> {
        let type_name = schema
            .strip_prefix("geomag/")
            .and_then(|rest| rest.rsplit_once('/'))
            .map(|(name, _)| name);
        if let Some(result) = type_name.and_then(|t| batch_log_time_ns(t, payload)) {
            return result;
        }
        AnyMessage::decode(schema, payload).map(|m| m.log_time_ns())
    }
}

/// Reads the fields of a payload in place, as the decoder would, without building them.
struct Walk<'a> {
    bytes: &'a [u8],
}

impl<'a> Walk<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if n > self.bytes.len() {
            return None;
        }
        let (head, rest) = self.bytes.split_at(n);
        self.bytes = rest;
        Some(head)
    }

    fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        self.take(N).map(|b| b.try_into().expect("N bytes"))
    }

    /// bincode's varint: one byte below 251, else a marker and 2, 4 or 8 little-endian bytes.
    fn varint(&mut self) -> Option<u64> {
        match self.array::<1>()?[0] {
            b @ 0..=250 => Some(u64::from(b)),
            251 => Some(u64::from(u16::from_le_bytes(self.array()?))),
            252 => Some(u64::from(u32::from_le_bytes(self.array()?))),
            253 => Some(u64::from_le_bytes(self.array()?)),
            _ => None,
        }
    }

    /// A zigzag varint.
    fn signed(&mut self) -> Option<i64> {
        let n = self.varint()?;
        Some(if n % 2 == 0 {
            (n / 2) as i64
        } else {
            !(n / 2) as i64
        })
    }

    fn string(&mut self) -> Option<()> {
        let len = usize::try_from(self.varint()?).ok()?;
        std::str::from_utf8(self.take(len)?).ok().map(|_| ())
    }

    fn boolean(&mut self) -> Option<()> {
        (self.array::<1>()?[0] <= 1).then_some(())
    }

    /// A sequence of records, each a zigzag time then `fixed` bytes of f64s and, if `flag`, a
    /// bool; returns the first time.
    fn timed_records(&mut self, fixed: usize, flag: bool) -> Option<Option<i64>> {
        let count = self.varint()?;
        let mut first = None;
        for _ in 0..count {
            let t = self.signed()?;
            first.get_or_insert(t);
            self.take(fixed)?;
            if flag {
                self.boolean()?;
            }
        }
        Some(first)
    }
}

/// The log time of a `VariometerBatch` or `CorrectedBatch` payload (its first sample's time, 0
/// when empty), with every check of a full [`decode`] (version, layout, UTF-8 of the ids, no
/// trailing bytes) but without building the message: the recorder's hot path. `None` for the
/// other types; their payloads are small, decode them.
///
/// # Errors
/// The [`CodecError`] a full decode would give (the reason may be worded differently).
fn batch_log_time_ns(type_name: &str, bytes: &[u8]) -> Option<Result<i64, CodecError>> {
    let (schema_type, supported) = match type_name {
        VariometerBatch::TYPE => (VariometerBatch::TYPE, VariometerBatch::VERSION),
        CorrectedBatch::TYPE => (CorrectedBatch::TYPE, CorrectedBatch::VERSION),
        _ => return None,
    };
    // Per version, the fixed bytes of a sample after its time, whether the batch has a matrix
    // seq and a stale flag before its samples (and a flag after each sample), and the fixed
    // bytes after the flag (the uncertainty).
    let layout = |version: u16| match (schema_type, version) {
        (VariometerBatch::TYPE, 2) => Some((6 * 8, false, 0)),
        (VariometerBatch::TYPE, 1) => Some((5 * 8, false, 0)),
        (CorrectedBatch::TYPE, 2) => Some((4 * 8, true, 3 * 8)),
        (CorrectedBatch::TYPE, 1) => Some((4 * 8, true, 0)),
        _ => None,
    };
    Some((|| {
        if bytes.len() > MAX_PAYLOAD_BYTES + 2 {
            return Err(CodecError::TooLarge {
                size: bytes.len(),
                limit: MAX_PAYLOAD_BYTES,
            });
        }
        let found = codec::version(bytes)?;
        let Some((fixed, flag, header)) = layout(found) else {
            return Err(CodecError::UnknownVersion {
                schema_type,
                found,
                supported,
            });
        };
        let mut walk = Walk { bytes: &bytes[2..] };
        let first = (|| {
            walk.string()?;
            walk.string()?;
            if flag {
                walk.varint()?;
                walk.boolean()?;
            }
            walk.take(header)?;
            walk.timed_records(fixed, flag)
        })()
        .ok_or(CodecError::Decode {
            schema_type,
            source: bincode::error::DecodeError::Other("malformed payload"),
        })?;
        if !walk.bytes.is_empty() {
            return Err(CodecError::TrailingBytes {
                schema_type,
                extra: walk.bytes.len(),
            });
        }
        Ok(first.unwrap_or(0))
    })())
}
