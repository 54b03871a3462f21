//! Observatory file formats, read from and written to memory (the callers do the I/O).
//!
//! # Layout
//! - [`iaga2002`]: the IAGA-2002 exchange format, reader tolerant of files in the wild and a
//!   writer other tools accept; the element mapping to variometer U, V, W.
//! - [`csv`]: variometer CSV and spot-value CSV.
//! - [`error`]: [`FormatError`], naming file, line and field.
#![deny(missing_docs)]

pub mod csv;
pub mod error;
pub mod iaga2002;

pub use error::FormatError;
