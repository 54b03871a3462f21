//! End-to-end tests: nodes as separate zenoh sessions (and processes) on loopback.

mod util;

// Nodes on the bus: variometer → calibrate ← absolute.
mod nodes;

// The real binary in separate processes.
mod processes;

// Two sites linked by routers: every sample arrives, faults lose nothing the caches hold.
mod sites;

// Following a logger's growing files: `variometer --follow`.
mod follow;

// The jobs observatory staff run: run, correct, demo.
mod jobs;

// Real records: the messy-records corpus (daily files, logger glitches, spreadsheets).
mod records;

// One-minute values: `geomag minute` and `corrected-minute/`.
mod minute;

// DI-flux readings: `geomag di`, `run` on reading files, `demo --absolutes di`.
mod di;

// ImagCDF: `geomag convert`, checked with the reference Python reader.
mod imagcdf;

// Two publications compared: `geomag compare` and the quasi-definitive verdict.
mod compare;

// INTERMAGNET real-time delivery: `geomag mqtt` against Mosquitto with TLS and passwords.
mod mqtt;

// Record and replay: the determinism contract.
mod replay;

// Operator events: `run --events`, `geomag event` into a node, the recording replayed.
mod events;

// Pictures: `geomag plot`, and the plots `demo` and `run` write.
mod plots;

// `--settings FILE.toml`.
mod settings;

// docs/reference.md's flag lists against the command line.
mod reference;

// Scale-out: several calibration nodes sharing the stations.
mod scaleout;

// Security across sites: TLS-only routers, identities, access control (deploy/secure/).
mod security;

// The architecture's claims, from the source: no two modules of a crate import each other, no
// module of geomag refers up a floor.
mod architecture;
