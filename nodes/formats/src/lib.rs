//! Observatory file formats, read from and written to memory (the callers do the I/O).
//!
//! # Layout
//! - [`iaga2002`]: the IAGA-2002 exchange format, reader tolerant of files in the wild and a
//!   writer other tools accept; the element mapping to variometer U, V, W.
//! - [`imagcdf`]: ImagCDF 1.3 (CDF version 3, uncompressed), written and read without the C library.
//! - [`impf`]: the INTERMAGNET MQTT payload format (ImagMQTT): topics and JSON messages.
//! - [`di`]: DI-flux reading files: USGS reading JSON and MagPy DI text.
//! - [`csv`]: variometer CSV and spot-value CSV, as spreadsheets write them too.
//! - [`rows`]: rows whose times do not increase (duplicates, steps back, leap seconds).
//! - [`text`]: a file's bytes as text (byte-order mark, Latin-1).
//! - [`error`]: [`FormatError`], naming file, line and field.
#![deny(missing_docs)]

pub mod csv;
pub mod di;
pub mod error;
pub mod iaga2002;
pub mod imagcdf;
pub mod impf;
pub mod rows;
pub mod text;

pub use error::FormatError;
