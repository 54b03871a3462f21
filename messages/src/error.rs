//! Why a payload could not be encoded or decoded.

/// Why a payload could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CodecError {
    /// The payload is shorter than the version prefix.
    #[error("payload of {0} bytes is too short to hold a version")]
    Truncated(usize),
    /// The payload is larger than the decoder accepts (`codec::MAX_PAYLOAD_BYTES`).
    #[error("payload of {size} bytes exceeds the {limit}-byte limit")]
    TooLarge {
        /// Bytes in the payload.
        size: usize,
        /// The largest payload accepted.
        limit: usize,
    },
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
