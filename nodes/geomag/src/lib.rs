//! The `geomag` command as a library: every node's thin async shell and the jobs, so that
//! tests run them as separate zenoh sessions in one process.
//!
//! # Layout
//! - [`cli`]: the command line (clap), one subcommand per node or job.
//! - [`sources`]: simulator, IAGA-2002 and CSV inputs.
//! - [`feeder`]: publishing inputs in data-time order, paced or as fast as the bus accepts.
//! - [`calibrate`]: the calibration node's shell around `geomag_calibration::Calibrator`;
//!   [`watch`]: silent variometer streams on the live clock.
//! - [`router`]: zenoh's router mode.
//! - [`gaps`]: losses the bus could not recover, as `gap` alerts with stream and span.
//! - [`settings`]: `--settings FILE.toml`, one table per command, overridden by flags.
//! - [`recording`]: the MCAP recorder and reader; [`replay`]: recorded sessions back on the
//!   bus; `inspect`; [`export`] to JSON MCAP, CSV and IAGA-2002.
//! - [`progress`]: progress bars (on a terminal) and the nodes' periodic status line.
//! - [`plot`]: the pictures (PNG and SVG) of a session or an output directory.
//! - [`jobs`]: `run`, `demo`, `correct`; [`calibration_file`], [`corrected`] and [`report`]
//!   write their outputs.

pub mod calibrate;
pub mod calibration_file;
pub mod cli;
pub mod corrected;
pub mod embedded;
pub mod export;
pub mod feeder;
pub mod gaps;
pub mod jobs;
pub mod plot;
pub mod progress;
pub mod recording;
pub mod replay;
pub mod report;
pub mod router;
pub mod settings;
pub mod sources;
pub mod watch;
