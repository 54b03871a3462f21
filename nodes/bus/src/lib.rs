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
pub use inbox::{subscribed, wait_subscribed, Inbox, Overflow, Received};
pub use publish::{
    wait_until, Cache, PeriodOf, Publishers, RawPublishers, Retention, TypedPublisher,
};

/// Opens a zenoh session.
///
/// # Errors
/// [`BusError::Open`] with zenoh's reason.
pub async fn open(config: zenoh::Config) -> Result<zenoh::Session, BusError> {
    zenoh::open(config)
        .await
        .map_err(|e| BusError::Open(e.to_string()))
}

/// The locators `session` listens on (`tcp/127.0.0.1:40123`): with a listener on port 0, the
/// port the OS gave it. An unspecified address (`tcp/[::]:7447`) gives one locator per
/// interface but loopback.
pub async fn locators(session: &zenoh::Session) -> Vec<String> {
    session
        .info()
        .locators()
        .await
        .iter()
        .map(ToString::to_string)
        .collect()
}

/// Waits until the session is connected to a peer or a router, at most `wait`.
///
/// # Errors
/// [`BusError::NoAnswer`] naming `endpoints`.
pub async fn wait_connected(
    session: &zenoh::Session,
    endpoints: &[String],
    wait: std::time::Duration,
) -> Result<(), BusError> {
    let deadline = tokio::time::Instant::now() + wait;
    loop {
        let info = session.info();
        if info.peers_zid().await.next().is_some() || info.routers_zid().await.next().is_some() {
            return Ok(());
        }
        if tokio::time::Instant::now() >= deadline {
            return Err(BusError::NoAnswer {
                endpoints: endpoints.join(", "),
                waited: wait,
            });
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}
