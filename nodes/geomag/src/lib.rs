//! The `geomag` command as a library: every node's thin async shell and the file commands, so
//! that tests run them as separate zenoh sessions in one process.
//!
//! # Layout
//! - [`cli`]: the command enum (clap) and the dispatch; [`settings`]: `--settings FILE.toml`,
//!   derived from the commands' flags; [`flag`]: typed flag values (durations, sizes,
//!   instants, periods).
//! - [`node`]: one module per node (`variometer`, `absolute`, `calibrate`, `record`, `replay`,
//!   `router`, `mqtt`), each with its flags, its validated configuration and `run`;
//!   [`embedded`]: a node run as a task of this process.
//! - [`inputs`]: the simulator, IAGA-2002 and CSV inputs, and DI-flux reading files made into
//!   readings and evaluated.
//! - [`jobs`]: `run`, `demo`, `correct` (every node in one process on the embedded bus);
//!   [`outputs`]: each output file's writer and reader; [`jobs::report`]: the printed summary.
//! - [`recording`]: the MCAP file (writer and reader).
//! - [`commands`]: one module per file command (`convert`, `di`, `minute`, `export`,
//!   `inspect`, `compare`, and `status`: `geomag status`).
//! - [`plot`]: the pictures (PNG and SVG) of a session or an output directory.
//! - [`progress`]: progress bars (on a terminal) and the nodes' status ticker.

pub mod cli;
pub mod commands;
pub mod embedded;
pub mod flag;
pub mod inputs;
pub mod jobs;
pub mod node;
pub mod outputs;
pub mod plot;
pub mod progress;
pub mod recording;
pub mod settings;
