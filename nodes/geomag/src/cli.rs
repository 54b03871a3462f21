//! The command line: `geomag <node|job> [flags] [bus flags]`.

use crate::calibrate::{self, CalibrateConfig};
use crate::corrected::StationInfo;
use crate::feeder::{self, Pace};
use crate::jobs::{self, RunSettings};
use crate::sources::{self, AbsoluteSource, VariometerSource};
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use geomag_bus::{BusArgs, Overflow};
use geomag_calibration::feed::{batches, Record};
use geomag_calibration::AdoptionModel;
use geomag_calibration::{CalibratorSettings, FitSettings, MonitorSettings, RobustRule, Window};
use geomag_messages::time::{parse_duration, NANOS_PER_DAY, NANOS_PER_SECOND};
use geomag_messages::VariometerSample;
use std::path::PathBuf;
use std::time::Duration;

/// In-situ vector calibration of geomagnetic observatories, streamed over zenoh.
#[derive(Debug, Parser)]
#[command(name = "geomag", version, about, long_about = None, args_override_self = true)]
pub struct Cli {
    /// What to run.
    #[command(subcommand)]
    pub command: Command,
    /// Bus flags (zenoh); none = the embedded bus.
    #[command(flatten)]
    pub bus: BusArgs,
    /// Node settings: a TOML file with one table per command (`[calibrate]`, `[run]`,
    /// `[record]`, `[variometer]`, `[absolute]`, `[replay]`, `[demo]`) whose keys are the
    /// command's flags (`min_spots = 24`); flags on the command line override it.
    #[arg(long, global = true, value_name = "FILE.toml")]
    pub settings: Option<PathBuf>,
}

/// Why the command line was refused.
#[derive(Debug)]
pub enum ParseFailure {
    /// clap's own error (or `--help`/`--version`): print it with `exit()`.
    Clap(clap::Error),
    /// The settings file is unreadable or malformed, or one of its values is refused.
    Settings(anyhow::Error),
}

/// Parses the command line, then, with `--settings FILE`, again with the file's flags placed
/// before the command line's own (which therefore win).
///
/// # Errors
/// [`ParseFailure`].
pub fn parse(args: Vec<std::ffi::OsString>) -> Result<Cli, ParseFailure> {
    let cli = Cli::try_parse_from(&args).map_err(ParseFailure::Clap)?;
    let Some(path) = cli.settings.clone() else {
        return Ok(cli);
    };
    let command = cli.command.name();
    let expanded =
        crate::settings::expand(args, command, Some(&path)).map_err(ParseFailure::Settings)?;
    Cli::try_parse_from(expanded).map_err(|e| {
        let text = e.to_string();
        let text = text.trim().trim_start_matches("error: ");
        let text = text.split("\n\n").next().unwrap_or(text);
        ParseFailure::Settings(anyhow::anyhow!("{} [{command}]: {text}", path.display()))
    })
}

impl Command {
    /// The subcommand's name on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Variometer(_) => "variometer",
            Command::Absolute(_) => "absolute",
            Command::Calibrate(_) => "calibrate",
            Command::Demo(_) => "demo",
            Command::Run(_) => "run",
            Command::Correct(_) => "correct",
            Command::Record(_) => "record",
            Command::Replay(_) => "replay",
            Command::Inspect { .. } => "inspect",
            Command::Export { .. } => "export",
            Command::Plot(_) => "plot",
            Command::Router => "router",
        }
    }
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Publish variometer samples.
    #[command(
        after_help = "Examples:\n  geomag variometer --source sim --pace realtime -e tcp/127.0.0.1:7447\n  geomag variometer --source iaga2002:wic20180829vsec.sec --pace max -e tcp/127.0.0.1:7447"
    )]
    Variometer(VariometerArgs),
    /// Publish absolute spot values.
    #[command(
        after_help = "Examples:\n  geomag absolute --source csv:spots.csv --station DOU -e tcp/127.0.0.1:7447"
    )]
    Absolute(AbsoluteArgs),
    /// Pair, fit and publish matrices, baselines, diagnostics and the corrected field.
    #[command(
        after_help = "Examples:\n  geomag calibrate -l tcp/127.0.0.1:7447\n  geomag calibrate --stations DOU --window 4d --robust tukey -e tcp/router:7447\n  geomag calibrate --settings examples/settings.toml --window 2d   # the file's [calibrate], one flag overridden"
    )]
    Calibrate(CalibrateArgs),
    /// The paper's case study, simulated: 4 days of a misoriented variometer, calibrated.
    #[command(after_help = "Examples:\n  geomag demo\n  geomag demo --out /tmp/demo")]
    Demo(DemoArgs),
    /// The pipeline on files: calibration.json, baselines.csv and corrected/ IAGA-2002 files.
    #[command(
        after_help = "Examples:\n  geomag run --variometer dou20200801vsec.sec --absolutes spots.csv --out out/\n  geomag run --variometer vario.csv --absolutes spots.csv --reference ref.sec --adopt poly:1 --out out/\n  geomag run --settings examples/settings.toml --variometer vario.sec --absolutes spots.csv --out out/"
    )]
    Run(RunArgs),
    /// Apply a known calibration to a variometer file.
    #[command(
        after_help = "Examples:\n  geomag correct --variometer wic20180829vsec.sec --calibration out/calibration.json --out corrected-out/"
    )]
    Correct(CorrectArgs),
    /// Record topics to an MCAP file.
    #[command(
        after_help = "Examples:\n  geomag record --out session.mcap -e tcp/127.0.0.1:7447\n  geomag record --out dou.mcap --keys 'geomag/DOU/**' --split-duration 1d"
    )]
    Record(RecordArgs),
    /// Replay recorded sessions onto the bus.
    #[command(
        after_help = "Examples:\n  geomag replay session.mcap --rate max -e tcp/127.0.0.1:7447\n  geomag replay session.mcap --keys 'geomag/*/variometer/*' --keys 'geomag/*/absolute/*' --start 2025-06-02T00:00:00Z\n  geomag replay session.mcap --remap geomag/=replay/geomag/"
    )]
    Replay(ReplayArgs),
    /// Channels, counts, time span, schemas and a first message per channel of a recording.
    #[command(after_help = "Examples:\n  geomag inspect recordings/demo-1day.mcap")]
    Inspect {
        /// The recording.
        file: PathBuf,
    },
    /// A recording as JSON-encoded MCAP (Foxglove), or its field topics as CSV or IAGA-2002.
    #[command(
        after_help = "Examples:\n  geomag export session.mcap --format json-mcap --out session-json.mcap\n  geomag export session.mcap --format iaga2002 --out iaga/"
    )]
    Export {
        /// The recording.
        file: PathBuf,
        /// json-mcap, csv or iaga2002.
        #[arg(long)]
        format: crate::export::Format,
        /// Output file (json-mcap) or directory (csv, iaga2002).
        #[arg(long)]
        out: PathBuf,
    },
    /// Pictures of a calibration (PNG and SVG): baselines before/after, baselines against the
    /// variometer, coefficients over time, corrected minus reference.
    #[command(
        after_help = "Examples:\n  geomag plot recordings/demo-1day.mcap --out plots/\n  geomag plot demo-out --out demo-plots/\n  geomag plot run-out/session.mcap --reference ref.sec --out plots/"
    )]
    Plot(PlotArgs),
    /// Run a zenoh router (default listen tcp/[::]:7447).
    #[command(
        after_help = "Examples:\n  geomag router\n  geomag router -l tcp/0.0.0.0:7447 -e tcp/other-site:7447"
    )]
    Router,
}

/// Flags of `geomag variometer`.
#[derive(Debug, Args)]
pub struct VariometerArgs {
    /// sim, sim:SEED, iaga2002:FILE or csv:FILE.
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
    /// Period of the one-line status log (`30s`, `5m`; `off` for none).
    #[arg(long, default_value = crate::progress::STATUS_EVERY)]
    pub status_every: String,
}

/// Flags of `geomag absolute`.
#[derive(Debug, Args)]
pub struct AbsoluteArgs {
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
    #[arg(long, default_value = crate::progress::STATUS_EVERY)]
    pub status_every: String,
}

/// Flags of `geomag calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Stations served: a key chunk pattern (`*`, `DOU`).
    #[arg(long, default_value = "*")]
    pub stations: String,
    /// Fit window: a duration (4d, 36h) or `all`.
    #[arg(long, default_value = "4d")]
    pub window: String,
    /// How late a spot may arrive, in variometer time.
    #[arg(long, default_value = "15m")]
    pub lateness: String,
    /// Matrices older than this mark the corrected field stale.
    #[arg(long, default_value = "1d")]
    pub stale_after: String,
    /// The fit's rules.
    #[command(flatten)]
    pub fit: FitFlags,
    /// What a full input queue does: block (back-pressure) or drop (counted).
    #[arg(long, default_value = "drop")]
    pub overflow: Overflow,
    /// A variometer stream without data this long on the wall clock raises a `silent` alert
    /// (`off` disables the watch).
    #[arg(long, default_value = "2m", value_name = "DURATION|off")]
    pub variometer_silent_after: String,
    /// Period of the one-line status log (`30s`, `5m`; `off` for none).
    #[arg(long, default_value = crate::progress::STATUS_EVERY)]
    pub status_every: String,
    /// Persist the node's state in DIR and start from it: a restarted node continues its
    /// window, monitor and matrix `seq` (default: a fresh node, nothing persisted).
    #[arg(long, value_name = "DIR")]
    pub state: Option<PathBuf>,
}

/// Flags of `geomag demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Seed of the simulated session.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Length of the simulated session in days.
    #[arg(long, default_value_t = 4)]
    pub days: i64,
    /// The session recording (default DIR/session.mcap).
    #[arg(long)]
    pub record: Option<PathBuf>,
}

/// Flags of `geomag record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Output file.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// Key expressions to record (repeatable).
    #[arg(long, default_value = "geomag/**")]
    pub keys: Vec<String>,
    /// Start a new file past this size (e.g. 512MiB).
    #[arg(long, value_name = "SIZE")]
    pub split_size: Option<String>,
    /// Start a new file past this span of data time (e.g. 1d).
    #[arg(long, value_name = "DURATION")]
    pub split_duration: Option<String>,
    /// What a full queue does: block (back-pressure) or drop (counted).
    #[arg(long, default_value = "drop")]
    pub overflow: Overflow,
    /// Period of the one-line status log (`30s`, `5m`; `off` for none).
    #[arg(long, default_value = crate::progress::STATUS_EVERY)]
    pub status_every: String,
}

/// Flags of `geomag replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Recordings.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Speed factor (2 = twice as fast as recorded) or `max`.
    #[arg(long, default_value = "1")]
    pub rate: Pace,
    /// First data time replayed (inclusive), ISO-8601 UTC.
    #[arg(long)]
    pub start: Option<String>,
    /// End of the replay (exclusive), ISO-8601 UTC.
    #[arg(long)]
    pub end: Option<String>,
    /// Key expressions replayed (repeatable; default all).
    #[arg(long)]
    pub keys: Vec<String>,
    /// Start again at the end, until interrupted.
    #[arg(long = "loop")]
    pub looped: bool,
    /// Replace a key prefix, FROM=TO (repeatable).
    #[arg(long, value_parser = crate::replay::parse_remap)]
    pub remap: Vec<(String, String)>,
}

/// Flags of `geomag plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// A session recording (`.mcap`) or an output directory of `run`/`demo`.
    #[arg(value_name = "SESSION.mcap|DIR")]
    pub input: PathBuf,
    /// Output directory for the PNG and SVG files.
    #[arg(long)]
    pub out: PathBuf,
    /// Reference field (IAGA-2002 or variometer CSV with X, Y, Z): adds corrected minus
    /// reference.
    #[arg(long)]
    pub reference: Option<PathBuf>,
}

/// Runs `geomag plot`: returns the files written.
pub fn plot(args: PlotArgs) -> Result<Vec<PathBuf>> {
    let reference = match &args.reference {
        Some(path) => Some(
            sources::load_variometer_file(path, None, "reference", sources::Strictness::Tolerant)?
                .samples,
        ),
        None => None,
    };
    let data = if args.input.is_dir() {
        crate::plot::from_dir(&args.input, reference.as_deref())?
    } else if args.input.is_file() {
        crate::plot::from_session(&args.input, reference.as_deref())?
    } else {
        bail!("{}: no such file or directory", args.input.display());
    };
    let staging = jobs::Staging::new(&args.out)?;
    let written = crate::plot::write_all(&data, &staging.path(""))?;
    let written = written
        .iter()
        .map(|p| args.out.join(p.file_name().expect("a file name")))
        .collect();
    staging.commit()?;
    Ok(written)
}

/// Parses a size like `512MiB`, `2GB` or `1000`.
pub fn parse_size(text: &str) -> Result<u64> {
    let split = text
        .find(|c: char| !c.is_ascii_digit())
        .unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let n: u64 = number.parse().with_context(|| format!("size {text:?}"))?;
    let scale: u64 = match unit {
        "" | "B" => 1,
        "KB" => 1000,
        "KiB" => 1 << 10,
        "MB" => 1_000_000,
        "MiB" => 1 << 20,
        "GB" => 1_000_000_000,
        "GiB" => 1 << 30,
        _ => bail!("size {text:?}: unknown unit {unit:?}"),
    };
    Ok(n * scale)
}

/// Station metadata flags for the corrected files' headers.
#[derive(Debug, Args)]
pub struct StationFlags {
    /// Station name (default: from the input header).
    #[arg(long)]
    pub station_name: Option<String>,
    /// Geodetic latitude, degrees (default: from the input header).
    #[arg(long)]
    pub latitude: Option<String>,
    /// Geodetic longitude, degrees (default: from the input header).
    #[arg(long)]
    pub longitude: Option<String>,
    /// Elevation, m (default: from the input header).
    #[arg(long)]
    pub elevation: Option<String>,
}

impl StationFlags {
    fn info(&self) -> StationInfo {
        StationInfo {
            name: self.station_name.clone(),
            latitude: self.latitude.clone(),
            longitude: self.longitude.clone(),
            elevation: self.elevation.clone(),
        }
    }
}

/// Flags of `geomag run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Variometer record: IAGA-2002 or variometer CSV files, a directory of them (.sec, .min,
    /// .csv) or a quoted glob; repeatable. The files are joined by time into one record.
    #[arg(long, required = true, value_name = "FILE|DIR|GLOB")]
    pub variometer: Vec<PathBuf>,
    /// Spot-value CSV files, a directory of them or a quoted glob; repeatable.
    #[arg(long, required = true, value_name = "FILE|DIR|GLOB")]
    pub absolutes: Vec<PathBuf>,
    /// Reference: definitive X, Y, Z of a correctly installed variometer (IAGA-2002 or CSV).
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Fit window: a duration or `all`.
    #[arg(long, default_value = "all")]
    pub window: String,
    /// Adopted baseline: constant or poly:N.
    #[arg(long, default_value = "constant")]
    pub adopt: AdoptionModel,
    /// Station id (default: the IAGA Code of the file, else XXX).
    #[arg(long)]
    pub station: Option<String>,
    /// Sensor id.
    #[arg(long, default_value = "variometer")]
    pub sensor: String,
    /// The fit's rules.
    #[command(flatten)]
    pub fit: FitFlags,
    /// Record every topic of the run to this MCAP file.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Station metadata.
    #[command(flatten)]
    pub station_flags: StationFlags,
    /// Warnings are errors: a record's dropped rows, overlapping files, no full matrix, most
    /// spots uncovered end the run with exit status 1 and nothing written.
    #[arg(long)]
    pub strict: bool,
}

/// Flags of `geomag correct`.
#[derive(Debug, Args)]
pub struct CorrectArgs {
    /// Variometer record: IAGA-2002 or variometer CSV files, a directory of them (.sec, .min,
    /// .csv) or a quoted glob; repeatable.
    #[arg(long, required = true, value_name = "FILE|DIR|GLOB")]
    pub variometer: Vec<PathBuf>,
    /// calibration.json (needs at least `matrix` and `offset`).
    #[arg(long)]
    pub calibration: PathBuf,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Station id (default: the IAGA Code of the file, else XXX).
    #[arg(long)]
    pub station: Option<String>,
    /// Station metadata.
    #[command(flatten)]
    pub station_flags: StationFlags,
    /// Warnings are errors: exit status 1, nothing written.
    #[arg(long)]
    pub strict: bool,
}

/// The strictness a `--strict` flag asks for.
fn strictness(strict: bool) -> sources::Strictness {
    if strict {
        sources::Strictness::Strict
    } else {
        sources::Strictness::Tolerant
    }
}

/// Parses `--window`.
pub fn parse_window(text: &str) -> Result<Window> {
    if text == "all" {
        return Ok(Window::All);
    }
    Ok(Window::Span(parse_duration(text).context("--window")?))
}

/// The fit's rules, shared by `calibrate` and `run`.
#[derive(Debug, Args)]
pub struct FitFlags {
    /// Robust rule: none, huber, tukey or iqr.
    #[arg(long, default_value = "tukey")]
    pub robust: RobustRule,
    /// Fewest spots for a full matrix.
    #[arg(long, default_value_t = 24)]
    pub min_spots: usize,
    /// Largest 1-σ corrected-field uncertainty at the window's own variometer values for a
    /// full matrix (nT): the scatter guard.
    #[arg(long, default_value_t = 0.5)]
    pub max_field_uncertainty: f64,
    /// Field excursion from the window's mean at which a matrix's determinacy is judged (nT).
    #[arg(long, default_value_t = 100.0, value_name = "NT")]
    pub excursion: f64,
    /// A new full fit whose 1-σ uncertainty at the excursion exceeds this, and that of the
    /// full matrix in use, does not replace it (nT).
    #[arg(long, default_value_t = 1.0, value_name = "NT")]
    pub max_excursion_uncertainty: f64,
    /// Largest condition number of the centred, scaled design.
    #[arg(long, default_value_t = 1000.0)]
    pub max_condition: f64,
    /// Added to F in the corrected field (nT).
    #[arg(long, default_value_t = 0.0)]
    pub pier_correction: f64,
    /// Smallest baseline step alerted as a jump (nT).
    #[arg(long, default_value_t = 2.0, value_name = "NT")]
    pub jump_threshold: f64,
    /// Spots after a jump that confirm it.
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub jump_spots: usize,
    /// Smallest baseline drift alerted (nT/day).
    #[arg(long, default_value_t = 10.0, value_name = "NT_PER_DAY")]
    pub drift_threshold: f64,
    /// Spot residuals beyond this are out of tolerance (nT).
    #[arg(long, default_value_t = 2.5, value_name = "NT")]
    pub residual_tolerance: f64,
    /// The absolute stream is silent when the variometer runs this far past the newest spot.
    #[arg(long, default_value = "3h", value_name = "DURATION")]
    pub absolute_silent_after: String,
    /// A hole in the variometer record longer than this (missing samples, fill values or a
    /// forward clock jump) raises a `gap` alert.
    #[arg(long, default_value = "60s", value_name = "DURATION")]
    pub gap_alert: String,
}

impl Default for FitFlags {
    fn default() -> Self {
        FitFlags {
            robust: RobustRule::Tukey,
            min_spots: 24,
            max_field_uncertainty: 0.5,
            excursion: 100.0,
            max_excursion_uncertainty: 1.0,
            max_condition: 1000.0,
            pier_correction: 0.0,
            jump_threshold: 2.0,
            jump_spots: 3,
            drift_threshold: 10.0,
            residual_tolerance: 2.5,
            absolute_silent_after: "3h".to_string(),
            gap_alert: "60s".to_string(),
        }
    }
}

impl FitFlags {
    /// The validated calibrator settings with this fit and `window`.
    pub fn settings(&self, window: &str) -> Result<CalibratorSettings> {
        let fit = FitSettings::new()
            .with_min_spots(self.min_spots)?
            .with_max_field_uncertainty_nt(self.max_field_uncertainty)?
            .with_max_condition(self.max_condition)?
            .with_excursion_nt(self.excursion)?
            .with_max_excursion_uncertainty_nt(self.max_excursion_uncertainty)?
            .with_robust(self.robust);
        if !self.pier_correction.is_finite() {
            bail!("--pier-correction must be a finite number of nT");
        }
        let positive = |value: f64, flag: &str| {
            if value.is_finite() && value > 0.0 {
                Ok(value)
            } else {
                Err(anyhow::anyhow!(
                    "{flag} must be a positive number, got {value}"
                ))
            }
        };
        if self.jump_spots < 2 {
            bail!("--jump-spots must be at least 2 (one spot cannot tell a jump from a blunder)");
        }
        let monitor = MonitorSettings {
            jump_threshold_nt: positive(self.jump_threshold, "--jump-threshold")?,
            jump_spots: self.jump_spots,
            drift_threshold_nt_per_day: positive(self.drift_threshold, "--drift-threshold")?,
            residual_tolerance_nt: positive(self.residual_tolerance, "--residual-tolerance")?,
            silent_after_ns: parse_duration(&self.absolute_silent_after)
                .context("--absolute-silent-after")?,
            ..MonitorSettings::default()
        };
        let gap_alert_ns = parse_duration(&self.gap_alert).context("--gap-alert")?;
        if gap_alert_ns <= 0 {
            bail!("--gap-alert must be a positive duration");
        }
        Ok(CalibratorSettings {
            window: parse_window(window)?,
            fit,
            f_pier_correction_nt: self.pier_correction,
            monitor,
            gap_alert_ns,
            ..CalibratorSettings::default()
        })
    }
}

impl CalibrateArgs {
    /// The validated settings.
    pub fn settings(&self) -> Result<CalibratorSettings> {
        Ok(CalibratorSettings {
            lateness_ns: parse_duration(&self.lateness).context("--lateness")?,
            stale_after_ns: parse_duration(&self.stale_after).context("--stale-after")?,
            ..self.fit.settings(&self.window)?
        })
    }
}

/// How long a source waits for a subscriber before its first put at `--pace max`.
const WAIT_FOR_SUBSCRIBER: Duration = Duration::from_secs(10);

fn wall_clock_ns() -> i64 {
    let since = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    since.as_nanos() as i64
}

/// The simulated session for a live (`realtime`) source: today's, from now on.
fn live_scenario(
    seed: u64,
    station: &str,
    sensor: &str,
    instrument: &str,
) -> geomag_calibration::simulate::Scenario {
    let mut s = sources::scenario(seed, station, sensor, instrument);
    let now = wall_clock_ns();
    s.start_ns = now - now.rem_euclid(NANOS_PER_DAY);
    s.duration_ns = 30 * NANOS_PER_DAY;
    s
}

fn wait_for(pace: Pace) -> Option<Duration> {
    (pace == Pace::Max).then_some(WAIT_FOR_SUBSCRIBER)
}

/// The periodic status line of a publisher node: what it has published so far.
struct PublisherStatus {
    counts: std::sync::Arc<[std::sync::atomic::AtomicU64; 3]>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl PublisherStatus {
    fn start(node: &'static str, every: Option<Duration>) -> PublisherStatus {
        let counts: std::sync::Arc<[std::sync::atomic::AtomicU64; 3]> = Default::default();
        let task = every.map(|every| {
            let counts = counts.clone();
            tokio::spawn(async move {
                let mut ticker = crate::progress::status_ticker(Some(every));
                loop {
                    ticker.tick().await;
                    let [batches, samples, spots] =
                        [0, 1, 2].map(|i| counts[i].load(std::sync::atomic::Ordering::Relaxed));
                    tracing::info!(
                        node,
                        "status: batches out {batches}, samples out {samples}, spots out {spots}"
                    );
                }
            })
        });
        PublisherStatus { counts, task }
    }

    /// Counts the records as the feed takes them.
    fn count(&self, records: impl Iterator<Item = Record>) -> impl Iterator<Item = Record> {
        let counts = self.counts.clone();
        records.inspect(move |r| {
            use std::sync::atomic::Ordering::Relaxed;
            match r {
                Record::Variometer(b) => {
                    counts[0].fetch_add(1, Relaxed);
                    counts[1].fetch_add(b.samples.len() as u64, Relaxed);
                }
                Record::Spot(_) => {
                    counts[2].fetch_add(1, Relaxed);
                }
            }
        })
    }

    fn stop(self) {
        if let Some(task) = self.task {
            task.abort();
        }
    }
}

/// Runs `geomag variometer`.
pub async fn variometer(
    args: VariometerArgs,
    bus: &BusArgs,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<feeder::Published> {
    let session = geomag_bus::open(bus.to_config()?).await?;
    let status = PublisherStatus::start(
        "variometer",
        crate::progress::parse_status_every(&args.status_every)?,
    );
    let live = matches!(args.pace, Pace::Rate(r) if r == 1.0);
    // The simulation generates its samples as they are published; a file is read whole.
    let (samples, station, sensor): (Box<dyn Iterator<Item = VariometerSample> + Send>, _, _) =
        match &args.source {
            VariometerSource::Sim(seed) => {
                let station = args.station.clone().unwrap_or_else(|| "SIM".to_string());
                let scenario = if live {
                    live_scenario(*seed, &station, &args.sensor, "autodif")
                } else {
                    sources::scenario(*seed, &station, &args.sensor, "autodif")
                };
                let first = if live {
                    let now = wall_clock_ns();
                    ((now - scenario.start_ns) / scenario.sample_interval_ns).max(0) as u64
                } else {
                    0
                };
                let samples =
                    (first..scenario.sample_count()).map(move |k| scenario.variometer_sample(k));
                (Box::new(samples), station, args.sensor.clone())
            }
            VariometerSource::Iaga2002(path) | VariometerSource::Csv(path) => {
                let series = sources::load_variometer_file(
                    path,
                    args.station.as_deref(),
                    &args.sensor,
                    sources::Strictness::Tolerant,
                )?;
                tracing::info!(file = %path.display(), station = %series.station, samples = series.samples.len(), "{}", series.description);
                (
                    Box::new(series.samples.into_iter()),
                    series.station,
                    series.sensor,
                )
            }
        };
    let records = batches(samples, args.batch, &station, &sensor).map(Record::Variometer);
    let published = feeder::publish(
        &session,
        bus.retention(),
        status.count(records),
        args.pace,
        wait_for(args.pace),
        shutdown,
    )
    .await?;
    status.stop();
    tracing::info!(?published, "variometer source done");
    let _ = session.close().await;
    Ok(published)
}

/// Runs `geomag absolute`.
pub async fn absolute(
    args: AbsoluteArgs,
    bus: &BusArgs,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<feeder::Published> {
    let session = geomag_bus::open(bus.to_config()?).await?;
    let spots = match &args.source {
        AbsoluteSource::Sim(seed) => {
            let live = matches!(args.pace, Pace::Rate(r) if r == 1.0);
            let scenario = if live {
                live_scenario(*seed, &args.station, "variometer", &args.instrument)
            } else {
                sources::scenario(*seed, &args.station, "variometer", &args.instrument)
            };
            let now = wall_clock_ns();
            scenario
                .spots()
                .into_iter()
                .filter(|s| !live || s.t_ns >= now - 60 * NANOS_PER_SECOND)
                .collect()
        }
        AbsoluteSource::Csv(path) => {
            sources::load_spot_file(
                path,
                &args.station,
                &args.instrument,
                sources::Strictness::Tolerant,
            )?
            .spots
        }
    };
    let status = PublisherStatus::start(
        "absolute",
        crate::progress::parse_status_every(&args.status_every)?,
    );
    let published = feeder::publish(
        &session,
        bus.retention(),
        status.count(spots.into_iter().map(Record::Spot)),
        args.pace,
        wait_for(args.pace),
        shutdown,
    )
    .await?;
    status.stop();
    tracing::info!(?published, "absolute source done");
    let _ = session.close().await;
    Ok(published)
}

/// Runs `geomag calibrate`.
pub async fn calibrate(
    args: CalibrateArgs,
    bus: &BusArgs,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<calibrate::Report> {
    let config = CalibrateConfig {
        stations: args.stations.clone(),
        calibrator: args.settings()?,
        overflow: args.overflow,
        variometer_silent_after: match args.variometer_silent_after.as_str() {
            "off" => None,
            text => Some(Duration::from_nanos(
                u64::try_from(parse_duration(text).context("--variometer-silent-after")?)
                    .context("--variometer-silent-after must be positive")?,
            )),
        },
        status_every: crate::progress::parse_status_every(&args.status_every)?,
        retention: bus.retention(),
        state_dir: args.state.clone(),
        ..CalibrateConfig::default()
    };
    geomag_messages::keys::validate_id("station pattern", &args.stations.replace('*', "x"))
        .context("--stations")?;
    let session = geomag_bus::open(bus.to_config()?).await?;
    let report = calibrate::run(session.clone(), config, None, shutdown).await?;
    let _ = session.close().await;
    Ok(report)
}

/// Runs `geomag run`.
pub async fn run(args: RunArgs) -> Result<jobs::RunOutcome> {
    let calibrator = args.fit.settings(&args.window)?;
    let strictness = strictness(args.strict);
    let series = sources::load_variometer(
        &args.variometer,
        args.station.as_deref(),
        &args.sensor,
        strictness,
    )?;
    let spots = sources::load_spots(&args.absolutes, &series.station, "absolute", strictness)?;
    let reference = match &args.reference {
        Some(path) => Some(
            sources::load_variometer_file(path, Some(&series.station), "reference", strictness)?
                .samples,
        ),
        None => None,
    };
    let settings = RunSettings {
        calibrator,
        adopt: args.adopt,
        station_info: args.station_flags.info(),
        record: args.record.clone(),
        strictness,
    };
    jobs::run(&series, &spots, reference.as_deref(), &settings, &args.out).await
}

/// Runs `geomag correct`.
pub fn correct(args: CorrectArgs) -> Result<jobs::CorrectOutcome> {
    let calibration = jobs::read_calibration(&args.calibration)?;
    let strictness = strictness(args.strict);
    let series = sources::load_variometer(
        &args.variometer,
        args.station.as_deref(),
        "variometer",
        strictness,
    )?;
    jobs::correct(
        &series,
        &calibration,
        &args.station_flags.info(),
        &args.out,
        strictness,
    )
}

/// Runs `geomag demo`: returns the outcome and the report text.
pub async fn demo(args: DemoArgs) -> Result<(jobs::RunOutcome, String)> {
    if !(1..=366).contains(&args.days) {
        bail!("--days must be between 1 and 366");
    }
    let mut scenario = sources::scenario(args.seed, "SIM", "LEMI025", "autodif");
    scenario.duration_ns = args.days * NANOS_PER_DAY;
    let series = sources::VariometerSeries {
        station: scenario.station.clone(),
        sensor: scenario.sensor.clone(),
        samples: scenario.variometer_samples().collect(),
        iaga: None,
        description: "simulated LEMI-025-like variometer".to_string(),
        warnings: Vec::new(),
    };
    let reference: Vec<_> = (0..scenario.sample_count())
        .map(|k| scenario.reference_sample(k))
        .collect();
    let settings = RunSettings {
        calibrator: CalibratorSettings {
            window: Window::All,
            ..CalibratorSettings::default()
        },
        adopt: AdoptionModel::Constant,
        station_info: StationInfo {
            name: Some("Simulated observatory".to_string()),
            latitude: Some("50.098".to_string()),
            longitude: Some("4.595".to_string()),
            elevation: Some("225".to_string()),
        },
        record: Some(
            args.record
                .clone()
                .unwrap_or_else(|| args.out.join("session.mcap")),
        ),
        strictness: sources::Strictness::Tolerant,
    };
    let spots = sources::SpotSeries {
        spots: scenario.spots(),
        warnings: Vec::new(),
    };
    let outcome = jobs::run(&series, &spots, Some(&reference), &settings, &args.out).await?;
    let truth = geomag_calibration::decompose::decompose(&scenario.variometer.matrix);
    let mut text = format!(
        "geomag demo: {} days of {} Hz samples from a misoriented LEMI-025-like variometer at {}, AutoDIF spots every 30 min, a reference variometer beside it; all nodes on the embedded bus\n",
        scenario.duration_ns / NANOS_PER_DAY,
        NANOS_PER_SECOND / scenario.sample_interval_ns,
        scenario.station
    );
    text.push_str(&crate::report::render(&outcome, Some(&truth)));
    Ok((outcome, text))
}

/// Runs `geomag record`.
pub async fn record(
    args: RecordArgs,
    bus: &BusArgs,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<crate::recording::RecordReport> {
    let config = crate::recording::RecordConfig {
        out: args.out.clone(),
        keys: args.keys.clone(),
        overflow: args.overflow,
        split_size: args.split_size.as_deref().map(parse_size).transpose()?,
        split_duration_ns: args
            .split_duration
            .as_deref()
            .map(parse_duration)
            .transpose()
            .context("--split-duration")?,
        metadata: [(
            "mode".to_string(),
            if bus.is_embedded() {
                "embedded"
            } else {
                "networked"
            }
            .to_string(),
        )]
        .into_iter()
        .collect(),
        status_every: crate::progress::parse_status_every(&args.status_every)?,
        retention: bus.retention(),
    };
    let session = geomag_bus::open(bus.to_config()?).await?;
    let report = crate::recording::run(&session, config, None, shutdown).await?;
    let _ = session.close().await;
    Ok(report)
}

/// Runs `geomag replay`.
pub async fn replay(
    args: ReplayArgs,
    bus: &BusArgs,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<u64> {
    let time = |t: &Option<String>, flag: &str| -> Result<Option<i64>> {
        t.as_deref()
            .map(geomag_messages::time::parse_iso)
            .transpose()
            .with_context(|| flag.to_string())
    };
    let config = crate::replay::ReplayConfig {
        files: args.files.clone(),
        pace: args.rate,
        start_ns: time(&args.start, "--start")?,
        end_ns: time(&args.end, "--end")?,
        keys: args.keys.clone(),
        looped: args.looped,
        remap: args.remap.clone(),
        retention: bus.retention(),
    };
    let session = geomag_bus::open(bus.to_config()?).await?;
    let published = crate::replay::run(&session, &config, shutdown).await?;
    tracing::info!(published, "replay done");
    let _ = session.close().await;
    Ok(published)
}
