//! The one wire format: a little-endian `u16` message version, then the message in bincode 2's
//! `standard()` configuration (varint integers), with a decode size limit.
//!
//! bincode is unmaintained (3.0.0 is a tombstone) and its wire format is frozen at 2.0.1; it is
//! used nowhere else, so replacing it touches only this module.

pub use crate::error::CodecError;
use crate::message::Message;

/// Largest payload a decoder accepts (16 MiB): a corrupt length prefix cannot make it allocate
/// more.
pub const MAX_PAYLOAD_BYTES: usize = 16 * 1024 * 1024;

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_PAYLOAD_BYTES>()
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
        return Err(CodecError::TooLarge {
            size: bytes.len(),
            limit: MAX_PAYLOAD_BYTES,
        });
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
