//! `geomag absolute`: publishes absolute spot values from the simulator or a spot CSV.

use super::feeder::{self, Pace, Published};
use super::status::PublisherStatus;
use super::{signal, Ready, STATUS_EVERY};
use crate::flag::Period;
use crate::sources::{self, AbsoluteSource, Strictness};
use anyhow::Result;
use clap::Args;
use geomag_bus::{BusArgs, Retention};
use geomag_calibration::feed::Record;
use geomag_messages::keys::validate_id;
use geomag_messages::time::NANOS_PER_SECOND;
use std::future::Future;
use std::time::Duration;

/// Flags of `geomag absolute`.
#[derive(Debug, Clone, Args)]
pub struct AbsoluteFlags {
    /// sim, sim:SEED or csv:FILE.
    #[arg(long, default_value = "sim")]
    pub source: AbsoluteSource,
    /// Station id.
    #[arg(long, default_value = "SIM")]
    pub station: String,
    /// Instrument id (a CSV `instrument` column overrides it per spot).
    #[arg(long, default_value = "autodif")]
    pub instrument: String,
    /// realtime, max, or a speed factor.
    #[arg(long, default_value = "max")]
    pub pace: Pace,
    /// Period of the one-line status log (`30s`, `5m`; `off` for none).
    #[arg(long, default_value = STATUS_EVERY, value_name = "DURATION|off")]
    pub status_every: Period,
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The validated settings of an absolute source.
#[derive(Debug, Clone)]
pub struct AbsoluteConfig {
    /// Where the spots come from.
    pub source: AbsoluteSource,
    /// Station id.
    pub station: String,
    /// Instrument id.
    pub instrument: String,
    /// How fast spots are published.
    pub pace: Pace,
    /// Period of the status line (none: no status line).
    pub status_every: Option<Duration>,
    /// What the publishers keep for subscribers that recover.
    pub retention: Retention,
}

impl TryFrom<&AbsoluteFlags> for AbsoluteConfig {
    type Error = anyhow::Error;
    fn try_from(flags: &AbsoluteFlags) -> Result<Self> {
        validate_id("--station", &flags.station)?;
        validate_id("--instrument", &flags.instrument)?;
        Ok(AbsoluteConfig {
            source: flags.source.clone(),
            station: flags.station.clone(),
            instrument: flags.instrument.clone(),
            pace: flags.pace,
            status_every: flags.status_every.0,
            retention: flags.bus.retention(),
        })
    }
}

/// Publishes the source's spots until they run out or `shutdown` completes.
///
/// # Errors
/// The file cannot be read, or a put fails.
pub async fn run(
    session: &zenoh::Session,
    config: AbsoluteConfig,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<Published> {
    let spots = match &config.source {
        AbsoluteSource::Sim(seed) => {
            let live = config.pace.is_live();
            let scenario = if live {
                super::live_scenario(*seed, &config.station, "variometer", &config.instrument)
            } else {
                sources::scenario(*seed, &config.station, "variometer", &config.instrument)
            };
            let now = super::wall_clock_ns();
            scenario
                .spots()
                .into_iter()
                .filter(|s| !live || s.t_ns >= now - 60 * NANOS_PER_SECOND)
                .collect()
        }
        AbsoluteSource::Csv(path) => {
            sources::load_spot_file(
                path,
                &config.station,
                &config.instrument,
                Strictness::Tolerant,
            )?
            .spots
        }
    };
    let status = PublisherStatus::start("absolute", config.status_every);
    signal(ready);
    let published = feeder::publish(
        session,
        config.retention,
        status.count(spots.into_iter().map(Record::Spot)),
        config.pace,
        config.pace.subscriber_wait(),
        shutdown,
    )
    .await?;
    tracing::info!(?published, "absolute source done");
    Ok(published)
}
