//! The `geomag` command as a library: every node's thin async shell and the jobs, so that
//! tests run them as separate zenoh sessions in one process.
//!
//! # Layout
//! - [`cli`]: the command line (clap), one subcommand per node or job.
//! - [`sources`]: simulator, IAGA-2002 and CSV inputs.
//! - [`feeder`]: publishing inputs in data-time order, paced or as fast as the bus accepts.
//! - [`calibrate`]: the calibration node's shell around `geomag_calibration::Calibrator`.
//! - [`router`]: zenoh's router mode.

pub mod calibrate;
pub mod cli;
pub mod feeder;
pub mod router;
pub mod sources;
