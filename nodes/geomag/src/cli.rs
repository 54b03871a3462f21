//! The command line: `geomag <command> [flags]`, one subcommand per node or file command, and
//! the dispatch. Each command's flags live with what it runs (`node::*`, `jobs`, `plot`,
//! `export`, `inspect`); the bus flags only on the commands that open a bus.

use crate::commands::compare::CompareFlags;
use crate::commands::convert::ConvertFlags;
use crate::commands::di::DiFlags;
use crate::commands::export::ExportFlags;
use crate::commands::inspect::InspectFlags;
use crate::commands::minute::MinuteFlags;
use crate::commands::status::StatusFlags;
use crate::jobs::{CorrectFlags, DemoFlags, RunFlags};
use crate::node;
use crate::node::absolute::{AbsoluteConfig, AbsoluteFlags};
use crate::node::calibrate::{CalibrateConfig, CalibrateFlags};
use crate::node::event::{EventConfig, EventFlags};
use crate::node::mqtt::{MqttConfig, MqttFlags};
use crate::node::record::{RecordConfig, RecordFlags};
use crate::node::replay::{ReplayConfig, ReplayFlags};
use crate::node::router::{RouterConfig, RouterFlags};
use crate::node::variometer::{VariometerConfig, VariometerFlags};
use crate::plot::PlotFlags;
pub use crate::settings::ParseFailure;
use anyhow::Result;
use clap::{CommandFactory, Parser, Subcommand};
use std::future::Future;
use std::path::PathBuf;

/// In-situ vector calibration of geomagnetic observatories, streamed over zenoh.
#[derive(Debug, Parser)]
#[command(name = "geomag", version, about, long_about = None, args_override_self = true)]
pub struct Cli {
    /// What to run.
    #[command(subcommand)]
    pub command: Command,
    /// Settings: a TOML file with one table per command (`[calibrate]`, `[run]`, …) whose keys
    /// are the command's long flags (`min_spots = 24`); flags on the command line override it.
    #[arg(long, global = true, value_name = "FILE.toml")]
    pub settings: Option<PathBuf>,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Publish variometer samples.
    #[command(
        after_help = "Examples:\n  geomag variometer --source sim --pace realtime -e tcp/127.0.0.1:7447\n  geomag variometer --source iaga2002:wic20180829vsec.sec --pace max -e tcp/127.0.0.1:7447"
    )]
    Variometer(VariometerFlags),
    /// Publish absolute spot values.
    #[command(
        after_help = "Examples:\n  geomag absolute --source csv:spots.csv --station DOU -e tcp/127.0.0.1:7447"
    )]
    Absolute(AbsoluteFlags),
    /// Pair, fit and publish matrices, baselines, diagnostics and the corrected field.
    #[command(
        after_help = "Examples:\n  geomag calibrate -l tcp/127.0.0.1:7447\n  geomag calibrate --stations DOU --window 4d --robust tukey -e tcp/router:7447\n  geomag calibrate --settings examples/settings.toml --window 2d   # the file's [calibrate], one flag overridden"
    )]
    Calibrate(CalibrateFlags),
    /// Announce maintenance of a variometer (a jump, a re-levelling, a replaced part): one
    /// operator event for the calibration node, which re-opens what it may have changed.
    #[command(
        after_help = "Examples:\n  geomag event --station DOU --sensor LEMI025 --kind relevel --note 'sensor re-levelled' -e tcp/127.0.0.1:7447\n  geomag event --station DOU --sensor LEMI025 --kind jump --components z --time 2025-06-02T07:00:00Z -e tcp/127.0.0.1:7447"
    )]
    Event(EventFlags),
    /// The paper's case study, simulated: 4 days of a misoriented variometer, calibrated.
    #[command(after_help = "Examples:\n  geomag demo\n  geomag demo --out /tmp/demo")]
    Demo(DemoFlags),
    /// The pipeline on files: calibration.json, baselines.csv and corrected/ IAGA-2002 files.
    #[command(
        after_help = "Examples:\n  geomag run --variometer dou20200801vsec.sec --absolutes spots.csv --out out/\n  geomag run --variometer vario.csv --absolutes spots.csv --reference ref.sec --adopt poly:1 --out out/\n  geomag run --settings examples/settings.toml --variometer vario.sec --absolutes spots.csv --out out/"
    )]
    Run(RunFlags),
    /// Apply a known calibration to a variometer file.
    #[command(
        after_help = "Examples:\n  geomag correct --variometer wic20180829vsec.sec --calibration out/calibration.json --out corrected-out/"
    )]
    Correct(CorrectFlags),
    /// Record topics to an MCAP file.
    #[command(
        after_help = "Examples:\n  geomag record --out session.mcap -e tcp/127.0.0.1:7447\n  geomag record --out dou.mcap --keys 'geomag/DOU/**' --split-duration 1d"
    )]
    Record(RecordFlags),
    /// Replay recorded sessions onto the bus.
    #[command(
        after_help = "Examples:\n  geomag replay session.mcap --rate max -e tcp/127.0.0.1:7447\n  geomag replay session.mcap --keys 'geomag/*/variometer/*' --keys 'geomag/*/absolute/*' --start 2025-06-02T00:00:00Z\n  geomag replay session.mcap --remap geomag/=replay/geomag/"
    )]
    Replay(ReplayFlags),
    /// One-minute values of 1-s IAGA-2002 files (the INTERMAGNET Gaussian filter), per UTC day.
    #[command(
        after_help = "Examples:\n  geomag minute bou20200101vsec.sec --out minute/\n  geomag minute dou2020080*vsec.sec --out minute/   # consecutive days, filtered across midnight"
    )]
    Minute(MinuteFlags),
    /// Evaluate DI-flux readings (USGS reading JSON, MagPy DI text) into readings.json and
    /// spots.csv.
    #[command(
        after_help = "Examples:\n  geomag di BOU20190702.json --out di-out/\n  geomag di 2015-02-04_19-02-00_2_NXY.txt --variometer NXY20150204vsec-18-21.sec --out di-out/\n  geomag di readings/ --variometer vario/ --scalar scalar.sec --pier-correction -1.2 --out di-out/"
    )]
    Di(DiFlags),
    /// IAGA-2002 files to ImagCDF 1.3, or ImagCDF files to IAGA-2002.
    #[command(
        after_help = "Examples:\n  geomag convert bou20200101vsec.sec --to imagcdf --out cdf/\n  geomag convert cdf/bou_20200101_pt1s_1.cdf --to iaga2002 --out iaga/"
    )]
    Convert(ConvertFlags),
    /// Two publications of the field compared (A − B per day and month, files or directories
    /// of IAGA-2002 or ImagCDF), with INTERMAGNET's quasi-definitive verdict per month; exit
    /// status 3 when a month fails.
    #[command(
        after_help = "Examples:\n  geomag compare qd/corrected-minute/ definitive/corrected-minute/ --out compare/\n  geomag compare qd/imagcdf/ definitive/imagcdf/ --out compare/"
    )]
    Compare(CompareFlags),
    /// Channels, counts, time span, schemas and a first message per channel of a recording.
    #[command(after_help = "Examples:\n  geomag inspect recordings/demo-1day.mcap")]
    Inspect(InspectFlags),
    /// A recording as JSON-encoded MCAP (Foxglove), or its field topics as CSV or IAGA-2002.
    #[command(
        after_help = "Examples:\n  geomag export session.mcap --format json-mcap --out session-json.mcap\n  geomag export session.mcap --format iaga2002 --out iaga/"
    )]
    Export(ExportFlags),
    /// Pictures of a calibration (PNG and SVG): baselines before/after, baselines against the
    /// variometer, coefficients over time, corrected minus reference.
    #[command(
        after_help = "Examples:\n  geomag plot recordings/demo-1day.mcap --out plots/\n  geomag plot demo-out --out demo-plots/\n  geomag plot run-out/session.mcap --reference ref.sec --out plots/"
    )]
    Plot(PlotFlags),
    /// Deliver a station's one-minute (and one-second) corrected field to INTERMAGNET over
    /// MQTT (ImagMQTT JSON, QoS 1).
    #[command(
        after_help = "Examples:\n  geomag mqtt --station DOU --broker mqtts://gin-mqtt.bgs.ac.uk:8883 --username dou-pub --password-file /etc/geomag/mqtt.password --state /var/lib/geomag/mqtt -e tcp/127.0.0.1:7447\n  geomag mqtt --station DOU --seconds --broker mqtts://broker:8883 --ca ca.pem --username dou --password-file pw --station-header dou20250601vsec.sec"
    )]
    Mqtt(MqttFlags),
    /// The live calibration nodes: the stations each serves, primary or standby, each
    /// station's last matrix seq and corrected time.
    #[command(after_help = "Examples:\n  geomag status -e tcp/127.0.0.1:7447")]
    Status(StatusFlags),
    /// Run a zenoh router (default listen tcp/[::]:7447).
    #[command(
        after_help = "Examples:\n  geomag router\n  geomag router -l tcp/0.0.0.0:7447 -e tcp/other-site:7447"
    )]
    Router(RouterFlags),
}

/// Parses the command line; with `--settings FILE`, the file's table for the command is
/// turned into flags placed before the command line's own (which therefore win).
///
/// # Errors
/// [`ParseFailure`].
pub fn parse(args: Vec<std::ffi::OsString>) -> Result<Cli, ParseFailure> {
    let args = crate::settings::expand(&Cli::command(), args)?;
    Cli::try_parse_from(args).map_err(ParseFailure::Clap)
}

/// Runs a command until it is done or `shutdown` completes; what it reports goes to stdout,
/// its warnings to stderr as `WARNING:` lines.
///
/// # Errors
/// The command's error.
pub async fn dispatch(command: Command, shutdown: impl Future<Output = ()>) -> Result<()> {
    match command {
        Command::Variometer(flags) => {
            let config = VariometerConfig::try_from(&flags)?;
            on_bus(
                flags.bus.to_config()?,
                connect_check(&flags.bus),
                async move |session| node::variometer::run(session, config, None, shutdown).await,
            )
            .await
            .map(drop)
        }
        Command::Absolute(flags) => {
            let config = AbsoluteConfig::try_from(&flags)?;
            on_bus(
                flags.bus.to_config()?,
                connect_check(&flags.bus),
                async move |session| node::absolute::run(session, config, None, shutdown).await,
            )
            .await
            .map(drop)
        }
        Command::Calibrate(flags) => {
            let config = CalibrateConfig::try_from(&flags)?;
            on_bus(
                flags.bus.to_config()?,
                connect_check(&flags.bus),
                async move |session| node::calibrate::run(session, config, None, shutdown).await,
            )
            .await
            .map(drop)
        }
        Command::Event(flags) => {
            let config = EventConfig::try_from(&flags)?;
            let event = config.event.clone();
            on_bus(
                flags.bus.to_config()?,
                connect_check(&flags.bus),
                async move |session| node::event::run(session, config, None, shutdown).await,
            )
            .await?;
            println!(
                "Published a {} event for {} at {} ({})",
                event.kind,
                geomag_messages::Topic::Event {
                    station: event.station,
                    sensor: event.sensor
                },
                geomag_messages::time::Iso(event.t_ns),
                geomag_messages::components_name(&event.components)
            );
            Ok(())
        }
        Command::Record(flags) => {
            let config = RecordConfig::try_from(&flags)?;
            let report = on_bus(
                flags.bus.to_config()?,
                connect_check(&flags.bus),
                async move |session| node::record::run(session, config, None, shutdown).await,
            )
            .await?;
            println!(
                "Recorded {} messages into {:?} ({} dropped, {} refused)",
                report.messages, report.files, report.dropped, report.refused
            );
            Ok(())
        }
        Command::Replay(flags) => {
            let config = ReplayConfig::try_from(&flags)?;
            let published = on_bus(
                flags.bus.to_config()?,
                connect_check(&flags.bus),
                async move |session| node::replay::run(session, config, None, shutdown).await,
            )
            .await?;
            tracing::info!(published, "replay done");
            println!("Replayed {published} messages");
            Ok(())
        }
        Command::Mqtt(flags) => {
            let config = MqttConfig::try_from(&flags)?;
            let broker = config.broker.clone();
            let report = on_bus(
                flags.bus.to_config()?,
                connect_check(&flags.bus),
                async move |session| node::mqtt::run(session, config, None, shutdown).await,
            )
            .await?;
            println!(
                "Delivered {} messages to {broker} ({} pending, {} dropped, {} payloads refused)",
                report.delivered, report.pending, report.dropped, report.refused
            );
            Ok(())
        }
        Command::Status(flags) => {
            let timeout = flags.timeout.duration();
            let rows = on_bus(
                flags.bus.to_config()?,
                connect_check(&flags.bus),
                async move |session| crate::commands::status::rows(session, timeout).await,
            )
            .await?;
            print!("{}", crate::commands::status::render(&rows));
            Ok(())
        }
        Command::Router(flags) => {
            let RouterConfig(config) = RouterConfig::try_from(&flags)?;
            on_bus(config, None, async move |session| {
                node::router::run(session, None, shutdown).await
            })
            .await
        }
        Command::Demo(flags) => {
            let (outcome, report) = crate::jobs::demo(flags).await?;
            print!("{report}");
            print_warnings(&outcome.warnings);
            Ok(())
        }
        Command::Run(flags) => {
            let outcome = crate::jobs::run_files(flags).await?;
            print!("{}", crate::jobs::report::render(&outcome, None));
            print_warnings(&outcome.warnings);
            Ok(())
        }
        Command::Correct(flags) => {
            let outcome = crate::jobs::correct_files(flags)?;
            print_written(&outcome.written);
            print_warnings(&outcome.warnings);
            Ok(())
        }
        Command::Export(flags) => {
            print_written(&crate::commands::export::export(
                &flags.file,
                flags.format,
                &flags.out,
                &flags.publish.options()?,
            )?);
            Ok(())
        }
        Command::Plot(flags) => {
            print_written(&crate::plot::plot(flags)?);
            Ok(())
        }
        Command::Minute(flags) => {
            print_written(&crate::commands::minute::minute(&flags)?);
            Ok(())
        }
        Command::Di(flags) => {
            let (written, warnings) = crate::commands::di::di(&flags)?;
            print_written(&written);
            print_warnings(&warnings);
            Ok(())
        }
        Command::Convert(flags) => {
            print_written(&crate::commands::convert::convert(&flags)?);
            Ok(())
        }
        Command::Compare(flags) => {
            let comparison = crate::commands::compare::compare(&flags)?;
            print_written(&comparison.written);
            println!("{} instants compared", comparison.instants);
            if let Some(line) = comparison.normalised_line() {
                println!("{line}");
            }
            for line in comparison.verdict_lines() {
                println!("{line}");
            }
            if comparison.passes() {
                Ok(())
            } else {
                let failed = comparison.months.iter().filter(|m| !m.passes).count();
                Err(crate::commands::compare::ExitStatus {
                    code: crate::commands::compare::QD_FAILED_STATUS,
                    message: format!(
                        "{failed} of {} months fail INTERMAGNET's quasi-definitive criterion",
                        comparison.months.len()
                    ),
                }
                .into())
            }
        }
        Command::Inspect(flags) => {
            print!("{}", crate::commands::inspect::inspect(&flags.file)?);
            Ok(())
        }
    }
}

/// The endpoints a node must reach, and how long it waits for them (`--connect-timeout`).
type ConnectCheck = Option<(Vec<String>, std::time::Duration)>;

fn connect_check(bus: &geomag_bus::BusArgs) -> ConnectCheck {
    bus.connect_wait().map(|wait| (bus.connect.clone(), wait))
}

/// Opens a session with `config`, says on stderr where it listens (`listening on
/// LOCATOR…`, when it does: with port 0, the port the OS gave it), waits for its connect
/// endpoints to answer (a node; a router keeps trying), runs a node on it, and closes the
/// session whatever the node's outcome.
async fn on_bus<T>(
    config: zenoh::Config,
    connect: ConnectCheck,
    body: impl AsyncFnOnce(&zenoh::Session) -> Result<T>,
) -> Result<T> {
    let session = geomag_bus::open(config).await?;
    let locators = geomag_bus::locators(&session).await;
    if !locators.is_empty() {
        eprintln!("listening on {}", locators.join(" "));
    }
    if let Some((endpoints, wait)) = connect {
        if let Err(e) = geomag_bus::wait_connected(&session, &endpoints, wait).await {
            node::close(session).await;
            return Err(e.into());
        }
    }
    let outcome = body(&session).await;
    node::close(session).await;
    outcome
}

fn print_written(paths: &[PathBuf]) {
    for path in paths {
        println!("Wrote {}", path.display());
    }
}

/// The warnings a job ends with, on stderr, where they cannot be missed.
fn print_warnings(warnings: &[String]) {
    for warning in warnings {
        eprintln!("WARNING: {warning}");
    }
}
