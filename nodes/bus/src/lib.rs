//! The zenoh bus layer shared by every node.
//!
//! # Layout
//! - [`args`]: the bus flags zenoh users know (`-c`, `-m`, `-e`, `-l`,
//!   `--no-multicast-scouting`, `--cfg`) and the embedded default.
//! - [`error`]: why a bus operation failed.
//! - [`publish`]: typed publishers over the messages codec, the schema named in the encoding.
//! - [`inbox`]: bounded subscriber queues with an explicit overflow policy.
//! - [`shutdown`]: SIGINT/SIGTERM as a future.

pub mod args;
pub mod error;
pub mod inbox;
pub mod publish;
pub mod shutdown;

pub use args::{BusArgs, Period};
pub use error::BusError;
pub use inbox::{Inbox, Overflow, Received};
pub use publish::{wait_until, Publishers, RawPublishers, Retention, TypedPublisher};

/// Opens a zenoh session.
///
/// # Errors
/// [`BusError::Open`] with zenoh's reason.
pub async fn open(config: zenoh::Config) -> Result<zenoh::Session, BusError> {
    zenoh::open(config)
        .await
        .map_err(|e| BusError::Open(e.to_string()))
}
