//! The one wire format: a little-endian `u16` message version, then the message in bincode 2's
//! `standard()` configuration (varint integers), with a decode size limit.
//!
//! bincode is unmaintained (3.0.0 is a tombstone) and its wire format is frozen at 2.0.1; it is
//! used nowhere else, so replacing it touches only this module.

use crate::types::Message;

/// Largest payload a decoder accepts (16 MiB): a corrupt length prefix cannot make it allocate
/// more.
pub const MAX_PAYLOAD_BYTES: usize = 16 * 1024 * 1024;

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_PAYLOAD_BYTES>()
}

/// Why a payload could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CodecError {
    /// The payload is shorter than the version prefix.
    #[error("payload of {0} bytes is too short to hold a version")]
    Truncated(usize),
    /// The payload is larger than [`MAX_PAYLOAD_BYTES`].
    #[error("payload of {0} bytes exceeds the {MAX_PAYLOAD_BYTES}-byte limit")]
    TooLarge(usize),
    /// The version prefix names a version this build cannot read.
    #[error(
        "{schema_type} version {found} is not supported (this build reads versions 1 to {supported})"
    )]
    UnknownVersion {
        /// Message type expected.
        schema_type: &'static str,
        /// Version found in the payload.
        found: u16,
        /// The newest version this build reads (it reads the earlier ones too).
        supported: u16,
    },
    /// The body does not decode as the expected type.
    #[error("malformed {schema_type} payload: {source}")]
    Decode {
        /// Message type expected.
        schema_type: &'static str,
        /// bincode's reason.
        source: bincode::error::DecodeError,
    },
    /// Bytes after the end of the message.
    #[error("{schema_type} payload has {0} trailing bytes", .extra)]
    TrailingBytes {
        /// Message type expected.
        schema_type: &'static str,
        /// Number of bytes left over.
        extra: usize,
    },
    /// The schema is not one this build reads.
    #[error("unknown schema {0:?}")]
    UnknownSchema(String),
    /// The message could not be encoded.
    #[error("cannot encode {schema_type}: {source}")]
    Encode {
        /// Message type.
        schema_type: &'static str,
        /// bincode's reason.
        source: bincode::error::EncodeError,
    },
}

/// Encodes a message: version first, then the body.
///
/// # Errors
/// [`CodecError::Encode`] if the message exceeds the size limit.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, CodecError> {
    let mut out = Vec::with_capacity(64);
    encode_into(message, &mut out)?;
    Ok(out)
}

/// Encodes a message, appending to `out` (reuse a buffer on hot paths).
///
/// # Errors
/// [`CodecError::Encode`] if the message exceeds the size limit.
pub fn encode_into<M: Message>(message: &M, out: &mut Vec<u8>) -> Result<(), CodecError> {
    out.extend_from_slice(&M::VERSION.to_le_bytes());
    bincode::serde::encode_into_std_write(message, out, config())
        .map(|_| ())
        .map_err(|source| CodecError::Encode {
            schema_type: M::TYPE,
            source,
        })
}

/// Reads the version prefix of a payload without decoding the body.
///
/// # Errors
/// [`CodecError::Truncated`] for fewer than two bytes.
pub fn version(bytes: &[u8]) -> Result<u16, CodecError> {
    match bytes {
        [a, b, ..] => Ok(u16::from_le_bytes([*a, *b])),
        _ => Err(CodecError::Truncated(bytes.len())),
    }
}

/// Decodes a payload as `M`, checking its version and that nothing trails it. A payload of an
/// earlier version of `M` is decoded in its own layout and converted
/// ([`Message::decode_older`]).
///
/// # Errors
/// Any [`CodecError`]; never panics, whatever the bytes.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, CodecError> {
    if bytes.len() > MAX_PAYLOAD_BYTES + 2 {
        return Err(CodecError::TooLarge(bytes.len()));
    }
    let found = version(bytes)?;
    let body = &bytes[2..];
    if found == M::VERSION {
        return decode_body(M::TYPE, body);
    }
    M::decode_older(found, body).unwrap_or(Err(CodecError::UnknownVersion {
        schema_type: M::TYPE,
        found,
        supported: M::VERSION,
    }))
}

/// Decodes a payload's body (after the version) as `T`, checking that nothing trails it.
pub(crate) fn decode_body<T: serde::de::DeserializeOwned>(
    schema_type: &'static str,
    body: &[u8],
) -> Result<T, CodecError> {
    let (message, read) =
        bincode::serde::decode_from_slice(body, config()).map_err(|source| CodecError::Decode {
            schema_type,
            source,
        })?;
    if read != body.len() {
        return Err(CodecError::TrailingBytes {
            schema_type,
            extra: body.len() - read,
        });
    }
    Ok(message)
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
pub fn batch_log_time_ns(type_name: &str, bytes: &[u8]) -> Option<Result<i64, CodecError>> {
    use crate::types::{CorrectedBatch, VariometerBatch};
    let (schema_type, supported, fixed, flag) = match type_name {
        VariometerBatch::TYPE => (
            VariometerBatch::TYPE,
            VariometerBatch::VERSION,
            5 * 8,
            false,
        ),
        CorrectedBatch::TYPE => (CorrectedBatch::TYPE, CorrectedBatch::VERSION, 4 * 8, true),
        _ => return None,
    };
    Some((|| {
        if bytes.len() > MAX_PAYLOAD_BYTES + 2 {
            return Err(CodecError::TooLarge(bytes.len()));
        }
        let found = version(bytes)?;
        if found != supported {
            return Err(CodecError::UnknownVersion {
                schema_type,
                found,
                supported,
            });
        }
        let mut walk = Walk { bytes: &bytes[2..] };
        let first = (|| {
            walk.string()?;
            walk.string()?;
            if flag {
                walk.varint()?;
                walk.boolean()?;
            }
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
