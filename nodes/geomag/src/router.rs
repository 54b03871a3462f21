//! `geomag router`: zenoh's own router, with our defaults.

use anyhow::Result;
use geomag_bus::{BusArgs, BusError};
use std::future::Future;

/// The default router endpoint when no `-l` is given.
pub const DEFAULT_LISTEN: &str = "tcp/[::]:7447";

/// The router's zenoh configuration: router mode, listening on `DEFAULT_LISTEN` unless told
/// otherwise.
///
/// # Errors
/// [`BusError::Config`] for a refused setting.
pub fn config(bus: &BusArgs) -> Result<zenoh::Config, BusError> {
    let mut bus = bus.clone();
    if bus.mode.is_none() {
        bus.mode = Some("router".to_string());
    }
    if bus.listen.is_empty() && bus.config.is_none() {
        bus.listen = vec![DEFAULT_LISTEN.to_string()];
    }
    bus.to_config()
}

/// Runs a router until `shutdown` completes.
///
/// # Errors
/// The session could not be opened.
pub async fn run(bus: &BusArgs, shutdown: impl Future<Output = ()>) -> Result<()> {
    let session = geomag_bus::open(config(bus)?).await?;
    tracing::info!(zid = %session.zid(), "router running");
    shutdown.await;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
    Ok(())
}
