//! The `geomag` command as a library: every node's thin async shell and the file commands, so
//! that tests run them as separate zenoh sessions in one process.
//!
//! # Layout
//! By floor, lowest first: a module refers only to modules of its own floor or a lower one
//! (ARCHITECTURE.md, "Floors of `geomag`"; checked by `tests/tests/architecture.rs`).
//! 1. [`flag`]: typed flag values (durations, sizes, instants, periods); [`progress`]: progress
//!    bars (on a terminal) and the nodes' status ticker; [`recording`]: the MCAP file (writer
//!    and reader); [`embedded`]: a node run as a task of this process.
//! 2. [`inputs`]: the nodes' sources (the simulator or a file), input files, variometer
//!    records, spot CSVs, and DI-flux reading files made into readings and evaluated.
//! 3. [`outputs`]: each output file's writer and reader, and staging.
//! 4. [`plot`]: the pictures (PNG and SVG) of a session or an output directory.
//! 5. [`node`]: one module per node (`variometer`, `absolute`, `event`, `calibrate`, `record`,
//!    `replay`, `router`, `mqtt`), each with its flags, its validated configuration and `run`;
//!    what they share in [`node::support`].
//! 6. [`jobs`]: `run`, `demo`, `correct` (every node in one process on the embedded bus);
//!    [`jobs::report`]: the printed summary.
//! 7. [`commands`]: one module per file command (`convert`, `di`, `minute`, `export`,
//!    `inspect`, `compare`, and `status`: `geomag status`).
//! 8. [`cli`]: the command enum (clap) and the dispatch; [`settings`]: `--settings FILE.toml`,
//!    derived from the commands' flags.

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
