//! `geomag event`: publishes one operator event (maintenance announced: a re-levelled sensor,
//! a moved pier, a replaced board) on `geomag/<station>/event/<sensor>`, for the calibration
//! node to re-open what the event may have changed at its instant.

use super::support::feeder::{self, Published};
use super::{wall_clock_ns, Ready};
use crate::flag::Instant;
use anyhow::Result;
use clap::Args;
use geomag_bus::{BusArgs, Retention};
use geomag_calibration::feed::Record;
use geomag_messages::keys::validate_id;
use geomag_messages::{parse_components, EventKind, OperatorEvent};
use std::future::Future;
use std::time::Duration;

/// How long the event waits for a subscriber (a calibration node, a recorder) before it is
/// published anyway.
const SUBSCRIBER_WAIT: Duration = Duration::from_secs(10);

/// Flags of `geomag event`.
#[derive(Debug, Clone, Args)]
pub struct EventFlags {
    /// Station id.
    #[arg(long)]
    pub station: String,
    /// Variometer id the event concerns.
    #[arg(long)]
    pub sensor: String,
    /// What changed: `jump` (the offsets step), `relevel` (orientation and offsets may
    /// change) or `replace` (everything may change).
    #[arg(long, value_name = "jump|relevel|replace")]
    pub kind: EventKind,
    /// The components concerned: x, y, z in any combination (`xz`) or `all`.
    #[arg(long, default_value = "all", value_name = "xyz|all", value_parser = parse_components)]
    pub components: [bool; 3],
    /// Instant of the change, ISO-8601 UTC (default: now).
    #[arg(long, value_name = "ISO-8601")]
    pub time: Option<Instant>,
    /// The operator's words, kept with the event.
    #[arg(long, default_value = "", value_name = "TEXT")]
    pub note: String,
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The validated event to publish.
#[derive(Debug, Clone)]
pub struct EventConfig {
    /// The event.
    pub event: OperatorEvent,
    /// What the publisher keeps for subscribers that recover.
    pub retention: Retention,
}

impl TryFrom<&EventFlags> for EventConfig {
    type Error = anyhow::Error;
    fn try_from(flags: &EventFlags) -> Result<Self> {
        validate_id("--station", &flags.station)?;
        validate_id("--sensor", &flags.sensor)?;
        Ok(EventConfig {
            event: OperatorEvent {
                station: flags.station.clone(),
                sensor: flags.sensor.clone(),
                t_ns: flags.time.map_or_else(wall_clock_ns, |t| t.0),
                kind: flags.kind,
                components: flags.components,
                note: flags.note.clone(),
            },
            retention: flags.bus.retention(),
        })
    }
}

/// Publishes the event once a subscriber matches its key (or after [`SUBSCRIBER_WAIT`]).
///
/// # Errors
/// A failed declaration or put, or no subscriber ever matched.
pub async fn run(
    session: &zenoh::Session,
    config: EventConfig,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<Published> {
    super::signal(ready);
    let published = feeder::publish(
        session,
        config.retention,
        [Record::Event(config.event)],
        feeder::Pace::Max,
        Some(SUBSCRIBER_WAIT),
        shutdown,
    )
    .await?;
    tracing::info!(?published, "event published");
    Ok(published)
}
