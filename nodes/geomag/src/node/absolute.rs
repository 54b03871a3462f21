//! `geomag absolute`: publishes absolute spot values from the simulator, a spot CSV or DI-flux
//! reading files. A reading without variometer ordinates takes them from `--variometer`, else
//! from the station's variometer stream on the bus: it is published once the stream covers it.

use super::support::feeder::{self, Pace, Published};
use super::support::follow_spots::{self, FollowedSpots};
use super::{Ready, STATUS_EVERY};
use crate::flag::Period;
use crate::inputs::files::Strictness;
use crate::inputs::readings::Records;
use crate::inputs::readings::{evaluate_files, Evaluated, Reductions};
use crate::inputs::sources::{self, AbsoluteSource};
use crate::inputs::spots;
use crate::inputs::variometer::VariometerSeries;
use anyhow::Result;
use clap::Args;
use geomag_bus::{BusArgs, Inbox, Overflow, Retention};
use geomag_calibration::feed::Record;
use geomag_messages::keys::{validate_id, variometers_of};
use geomag_messages::time::Iso;
use geomag_messages::time::NANOS_PER_SECOND;
use geomag_messages::{codec, AbsoluteSpot, VariometerBatch, VariometerSample};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Flags of `geomag absolute`.
#[derive(Debug, Clone, Args)]
pub struct AbsoluteFlags {
    /// sim, sim:SEED, csv:FILE or di:FILE|DIR (USGS reading JSON, MagPy DI text).
    #[arg(long, default_value = "sim")]
    pub source: AbsoluteSource,
    /// Station id.
    #[arg(long, default_value = "SIM")]
    pub station: String,
    /// Instrument id (default: autodif; di for a di: source; a CSV `instrument` column
    /// overrides it per spot).
    #[arg(long)]
    pub instrument: Option<String>,
    /// The variometer record DI readings without ordinates are reduced with (default: the
    /// station's variometer stream on the bus); repeatable.
    #[arg(long, value_name = "FILE|DIR|GLOB")]
    pub variometer: Vec<PathBuf>,
    /// Pier correction (nT) replacing the DI files' own.
    #[arg(long, value_name = "NT", allow_hyphen_values = true)]
    pub pier_correction: Option<f64>,
    /// Follow: publish the spots a `csv:FILE` gains, or the readings a `di:DIR` gains, as they
    /// are written, until stopped (woken by the writes notified, and a poll a second). A CSV
    /// not there yet, or a directory with no reading yet, is waited for.
    #[arg(long)]
    pub follow: bool,
    /// With `--follow`: keep the spots published in DIR/absolute.state, so that a restart
    /// publishes none twice.
    #[arg(long, value_name = "DIR")]
    pub state: Option<PathBuf>,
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
    /// The variometer record DI readings are reduced with (none: the bus stream).
    pub variometer: Vec<PathBuf>,
    /// Replaces the DI files' pier corrections (nT).
    pub pier_correction_nt: Option<f64>,
    /// Following the source as it grows (`--follow`), with its state directory.
    pub follow: Option<(FollowedSpots, Option<PathBuf>)>,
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
        let instrument = flags.instrument.clone().unwrap_or_else(|| {
            match flags.source {
                AbsoluteSource::Di(_) => crate::inputs::readings::DI_INSTRUMENT,
                _ => "autodif",
            }
            .to_string()
        });
        validate_id("--instrument", &instrument)?;
        if let Some(p) = flags.pier_correction.filter(|p| !p.is_finite()) {
            anyhow::bail!("--pier-correction {p}: not a finite number");
        }
        let follow = match (&flags.source, flags.follow) {
            (_, false) => {
                if flags.state.is_some() {
                    anyhow::bail!("--state goes with --follow");
                }
                None
            }
            (AbsoluteSource::Csv(path), true) => {
                super::support::follow::check_parent(path)?;
                Some((FollowedSpots::Csv(path.clone()), flags.state.clone()))
            }
            (AbsoluteSource::Di(dir), true) if !dir.is_dir() => anyhow::bail!(
                "{}: no such directory (--follow di:DIR follows a directory of DI readings)",
                dir.display()
            ),
            (AbsoluteSource::Di(dir), true) => Some((
                FollowedSpots::Di {
                    dir: dir.clone(),
                    variometer: flags.variometer.clone(),
                    pier_correction_nt: flags.pier_correction,
                },
                flags.state.clone(),
            )),
            (other, true) => anyhow::bail!(
                "--follow reads a spot CSV that grows (csv:FILE) or a directory of DI readings (di:DIR), not {other:?}"
            ),
        };
        Ok(AbsoluteConfig {
            follow,
            source: flags.source.clone(),
            station: flags.station.clone(),
            instrument,
            variometer: flags.variometer.clone(),
            pier_correction_nt: flags.pier_correction,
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
    if let Some((followed, state)) = &config.follow {
        let follower = super::Follower {
            session,
            state: state.as_deref(),
            retention: config.retention,
            status_every: config.status_every,
            ready,
        };
        return follow_spots::run(
            follower,
            followed.clone(),
            &config.station,
            &config.instrument,
            shutdown,
        )
        .await;
    }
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
            spots::load_spot_file(
                path,
                &config.station,
                &config.instrument,
                Strictness::Tolerant,
            )?
            .spots
        }
        AbsoluteSource::Di(path) => {
            tokio::pin!(shutdown);
            let spots = di_spots(session, &config, path, &mut shutdown).await?;
            return publish(session, &config, spots, ready, shutdown).await;
        }
    };
    publish(session, &config, spots, ready, shutdown).await
}

/// Publishes `spots` at the configured pace.
async fn publish(
    session: &zenoh::Session,
    config: &AbsoluteConfig,
    spots: Vec<AbsoluteSpot>,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<Published> {
    feeder::publish_source(
        session,
        "absolute",
        config.status_every,
        config.retention,
        config.pace,
        spots.into_iter().map(Record::Spot),
        ready,
        shutdown,
    )
    .await
}

/// The spots of DI reading files: reduced with `--variometer`, else with the station's
/// variometer stream, waiting for it to cover every reading that lacks ordinates.
async fn di_spots(
    session: &zenoh::Session,
    config: &AbsoluteConfig,
    path: &Path,
    shutdown: &mut (impl Future<Output = ()> + Unpin),
) -> Result<Vec<AbsoluteSpot>> {
    let records = Records::load(&config.variometer, &[], Some(&config.station))?;
    let inputs = [path.to_path_buf()];
    let evaluate = |stream: Option<&VariometerSeries>| {
        let reductions = Reductions {
            variometer: records.variometer.as_ref().or(stream),
            ..records.reductions(config.pier_correction_nt, Some(&config.station))
        };
        evaluate_files(&inputs, &reductions)
    };
    let mut evaluated = evaluate(None)?;
    if records.variometer.is_none() && evaluated.iter().any(lacks_ordinates) {
        let waiting: Vec<i64> = evaluated
            .iter()
            .filter(|e| lacks_ordinates(e))
            .filter_map(last_pointing)
            .collect();
        let until = waiting.iter().copied().max().unwrap_or(i64::MIN);
        tracing::info!(readings = waiting.len(), until = %Iso(until), "waiting for the station's variometer stream to cover the readings without ordinates");
        let stream = variometer_stream(session, config, until, shutdown).await?;
        evaluated = evaluate(Some(&stream))?;
    }
    for warning in crate::inputs::readings::check(&evaluated)? {
        tracing::warn!("{warning}");
    }
    Ok(evaluated
        .iter()
        .filter_map(|e| e.spot(&config.instrument))
        .collect())
}

/// Whether a reading failed for want of variometer ordinates.
fn lacks_ordinates(e: &Evaluated) -> bool {
    e.reading
        .as_ref()
        .is_some_and(|r| r.pointings.iter().any(|p| p.ordinates.is_none()))
}

/// The instant of a reading's last pointing.
fn last_pointing(e: &Evaluated) -> Option<i64> {
    let r = e.reading.as_ref()?;
    r.pointings
        .iter()
        .chain(r.scale.iter().flatten())
        .map(|p| p.t_ns)
        .max()
}

/// The station's variometer stream from the bus, until a sample past `until` (one sampling
/// interval beyond the last pointing) has arrived.
async fn variometer_stream(
    session: &zenoh::Session,
    config: &AbsoluteConfig,
    until: i64,
    shutdown: &mut (impl Future<Output = ()> + Unpin),
) -> Result<VariometerSeries> {
    let keys = [variometers_of(&config.station)];
    let mut inbox = Inbox::subscribe(session, &keys, 4096, Overflow::Block).await?;
    let mut samples: Vec<VariometerSample> = Vec::new();
    let mut sensor = String::new();
    let mut refused = 0u64;
    loop {
        let received = tokio::select! {
            received = inbox.recv() => received,
            _ = &mut *shutdown => None,
        };
        let Some(received) = received else {
            anyhow::bail!(
                "the variometer stream of {} did not reach {} before the node stopped: the readings without ordinates were not published",
                config.station,
                Iso(until)
            );
        };
        let batch: VariometerBatch = match codec::decode(&received.payload) {
            Ok(batch) => batch,
            Err(e) => {
                refused += 1;
                super::log_refused(refused, &received.key, &e.to_string());
                continue;
            }
        };
        if sensor.is_empty() {
            sensor = batch.sensor.clone();
        }
        if batch.sensor != sensor {
            continue;
        }
        let newest = samples.last().map_or(i64::MIN, |s| s.t_ns);
        samples.extend(batch.samples.into_iter().filter(|s| s.t_ns > newest));
        if samples.len() > 2 && samples.last().is_some_and(|s| s.t_ns > until) {
            break;
        }
    }
    inbox.close();
    Ok(VariometerSeries {
        station: config.station.clone(),
        sensor,
        samples,
        iaga: None,
        description: "the station's variometer stream".to_string(),
        warnings: Vec::new(),
    })
}
