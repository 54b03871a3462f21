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
        "{schema_type} version {found} is not supported (this build reads version {supported})"
    )]
    UnknownVersion {
        /// Message type expected.
        schema_type: &'static str,
        /// Version found in the payload.
        found: u16,
        /// Version this build reads.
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

/// Decodes a payload as `M`, checking its version and that nothing trails it.
///
/// # Errors
/// Any [`CodecError`]; never panics, whatever the bytes.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, CodecError> {
    if bytes.len() > MAX_PAYLOAD_BYTES + 2 {
        return Err(CodecError::TooLarge(bytes.len()));
    }
    let found = version(bytes)?;
    if found != M::VERSION {
        return Err(CodecError::UnknownVersion {
            schema_type: M::TYPE,
            found,
            supported: M::VERSION,
        });
    }
    let body = &bytes[2..];
    let (message, read) =
        bincode::serde::decode_from_slice(body, config()).map_err(|source| CodecError::Decode {
            schema_type: M::TYPE,
            source,
        })?;
    if read != body.len() {
        return Err(CodecError::TrailingBytes {
            schema_type: M::TYPE,
            extra: body.len() - read,
        });
    }
    Ok(message)
}
