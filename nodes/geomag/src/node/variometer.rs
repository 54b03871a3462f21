//! `geomag variometer`: publishes variometer samples from the simulator or a file.

use super::support::feeder::{self, Pace, Published};
use super::support::follow::{self, DailyPattern, Followed};
use super::{Ready, STATUS_EVERY};
use crate::flag::Period;
use crate::inputs::files::Strictness;
use crate::inputs::format::RecordFormat;
use crate::inputs::sources::{self, VariometerSource};
use crate::inputs::variometer::load_variometer_file;
use anyhow::{bail, Result};
use clap::Args;
use geomag_bus::{BusArgs, Retention};
use geomag_calibration::feed::{batches, Record};
use geomag_messages::VariometerSample;
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

/// Flags of `geomag variometer`.
#[derive(Debug, Clone, Args)]
pub struct VariometerFlags {
    /// sim, sim:SEED, iaga2002:FILE or csv:FILE (a directory of daily files with --follow).
    #[arg(long, default_value = "sim")]
    pub source: VariometerSource,
    /// Station id (default: the IAGA Code of the file, else SIM for the simulator, else XXX).
    #[arg(long)]
    pub station: Option<String>,
    /// Sensor id.
    #[arg(long, default_value = "variometer")]
    pub sensor: String,
    /// realtime, max, or a speed factor.
    #[arg(long, default_value = "max")]
    pub pace: Pace,
    /// Samples per message.
    #[arg(long, default_value_t = 60)]
    pub batch: usize,
    /// Follow a logger: publish what an `iaga2002:FILE` or `csv:FILE` (or a directory of daily
    /// files, `iaga2002:DIR`, `csv:DIR`) gains as it is written, until stopped; a batch per
    /// write notified (and a poll every 200 ms). A file not there yet is waited for; its
    /// directory must exist.
    #[arg(long)]
    pub follow: bool,
    /// With `--follow` on a directory: the daily file names, `%Y %m %d` and `{code}` fields,
    /// `*` for the rest (default: IAGA-2002 names, `{code}%Y%m%d*`, any case).
    #[arg(long, value_name = "PATTERN")]
    pub pattern: Option<DailyPattern>,
    /// With `--follow`: keep the last instant published in DIR/variometer.state and resume
    /// after it on a restart.
    #[arg(long, value_name = "DIR")]
    pub state: Option<PathBuf>,
    /// Period of the one-line status log (`30s`, `5m`; `off` for none).
    #[arg(long, default_value = STATUS_EVERY, value_name = "DURATION|off")]
    pub status_every: Period,
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The validated settings of a variometer source.
#[derive(Debug, Clone)]
pub struct VariometerConfig {
    /// Where the samples come from.
    pub source: VariometerSource,
    /// Station id (none: the file's, else SIM).
    pub station: Option<String>,
    /// Sensor id.
    pub sensor: String,
    /// How fast samples are published.
    pub pace: Pace,
    /// Samples per message (at least 1).
    pub batch: usize,
    /// Following a logger's file(s) (`--follow`): what, in which format, with its state
    /// directory.
    pub follow: Option<(Followed, &'static dyn RecordFormat, Option<PathBuf>)>,
    /// Period of the status line (none: no status line).
    pub status_every: Option<Duration>,
    /// What the publishers keep for subscribers that recover.
    pub retention: Retention,
}

impl TryFrom<&VariometerFlags> for VariometerConfig {
    type Error = anyhow::Error;
    fn try_from(flags: &VariometerFlags) -> Result<Self> {
        if flags.batch == 0 {
            bail!("--batch must be at least 1 sample");
        }
        let follow = match (&flags.source, flags.follow) {
            (_, false) => {
                if flags.pattern.is_some() || flags.state.is_some() {
                    bail!("--pattern and --state go with --follow");
                }
                None
            }
            (VariometerSource::File(format, path), true) => {
                let followed = if path.is_dir() {
                    Followed::Daily(path.clone(), flags.pattern.clone().unwrap_or_default())
                } else {
                    if flags.pattern.is_some() {
                        bail!("--pattern names the daily files of a directory: give a directory");
                    }
                    follow::check_parent(path)?;
                    Followed::File(path.clone())
                };
                Some((followed, *format, flags.state.clone()))
            }
            (other, true) => bail!(
                "--follow reads a logger's file or directory (iaga2002:FILE|DIR, csv:FILE|DIR), not {other:?}"
            ),
        };
        Ok(VariometerConfig {
            follow,
            source: flags.source.clone(),
            station: flags.station.clone(),
            sensor: flags.sensor.clone(),
            pace: flags.pace,
            batch: flags.batch,
            status_every: flags.status_every.0,
            retention: flags.bus.retention(),
        })
    }
}

/// Publishes the source's samples until they run out or `shutdown` completes.
///
/// # Errors
/// The file cannot be read, or a put fails.
pub async fn run(
    session: &zenoh::Session,
    config: VariometerConfig,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<Published> {
    if let Some((followed, format, state)) = &config.follow {
        let follower = super::Follower {
            session,
            state: state.as_deref(),
            retention: config.retention,
            status_every: config.status_every,
            ready,
        };
        return follow::run(
            follower,
            followed.clone(),
            *format,
            config.station.as_deref(),
            &config.sensor,
            shutdown,
        )
        .await;
    }
    // The simulation generates its samples as they are published; a file is read whole.
    let (samples, station, sensor): (Box<dyn Iterator<Item = VariometerSample> + Send>, _, _) =
        match &config.source {
            VariometerSource::Sim(seed) => {
                let station = config.station.clone().unwrap_or_else(|| "SIM".to_string());
                let live = config.pace.is_live();
                let scenario = if live {
                    super::live_scenario(*seed, &station, &config.sensor, "autodif")
                } else {
                    sources::scenario(*seed, &station, &config.sensor, "autodif")
                };
                let first = if live {
                    let now = super::wall_clock_ns();
                    ((now - scenario.start_ns) / scenario.sample_interval_ns).max(0) as u64
                } else {
                    0
                };
                let samples =
                    (first..scenario.sample_count()).map(move |k| scenario.variometer_sample(k));
                (Box::new(samples), station, config.sensor.clone())
            }
            VariometerSource::File(_, path) => {
                let series = load_variometer_file(
                    path,
                    config.station.as_deref(),
                    &config.sensor,
                    Strictness::Tolerant,
                )?;
                tracing::info!(file = %path.display(), station = %series.station, samples = series.samples.len(), "{}", series.description);
                (
                    Box::new(series.samples.into_iter()),
                    series.station,
                    series.sensor,
                )
            }
        };
    let records = batches(samples, config.batch, &station, &sensor).map(Record::Variometer);
    feeder::publish_source(
        session,
        "variometer",
        config.status_every,
        config.retention,
        config.pace,
        records,
        ready,
        shutdown,
    )
    .await
}
