//! `geomag router`: zenoh's own router, with our defaults.

use super::{signal, Ready};
use anyhow::Result;
use clap::Args;
use geomag_bus::{BusArgs, BusError};
use std::future::Future;

/// The default router endpoint when no `-l` is given.
pub const DEFAULT_LISTEN: &str = "tcp/[::]:7447";

/// Flags of `geomag router`: the bus flags alone.
#[derive(Debug, Clone, Args)]
pub struct RouterFlags {
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The router's zenoh configuration: router mode, listening on `DEFAULT_LISTEN` unless told
/// otherwise.
#[derive(Debug)]
pub struct RouterConfig(pub zenoh::Config);

impl TryFrom<&RouterFlags> for RouterConfig {
    type Error = BusError;
    fn try_from(flags: &RouterFlags) -> Result<Self, BusError> {
        config(&flags.bus).map(RouterConfig)
    }
}

/// The router's zenoh configuration for these bus flags.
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

/// Runs the router — the session opened with its [`RouterConfig`] — until `shutdown`.
///
/// # Errors
/// None today; the signature is every node's.
pub async fn run(
    session: &zenoh::Session,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<()> {
    tracing::info!(zid = %session.zid(), "router running");
    signal(ready);
    shutdown.await;
    Ok(())
}
