//! Why a bus operation failed.

/// Why the bus could not be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    /// A zenoh configuration could not be read or a setting was refused.
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// The session could not be opened.
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
    /// A declaration or a put failed.
    #[error("zenoh {what} on {key}: {reason}")]
    Zenoh {
        /// What was attempted.
        what: &'static str,
        /// The key expression.
        key: String,
        /// zenoh's reason.
        reason: String,
    },
    /// None of the connect endpoints answered in time.
    #[error("no answer from {endpoints} within {waited:?}: check the address, the port and whether the other side speaks this transport (tls/ where only TLS is accepted)")]
    NoAnswer {
        /// The endpoints tried.
        endpoints: String,
        /// How long it waited.
        waited: std::time::Duration,
    },
    /// Subscribers a source waits for did not appear in time.
    #[error("no subscriber's liveliness token on {keys} within {waited:?}")]
    NotSubscribed {
        /// The key expressions still without one.
        keys: String,
        /// How long it waited.
        waited: std::time::Duration,
    },
    /// A message could not be encoded.
    #[error(transparent)]
    Codec(#[from] geomag_messages::CodecError),
}
