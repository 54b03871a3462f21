//! Wire messages of the geomag calibration pipeline.
//!
//! Everything that travels on the bus or is written to a recording is defined here, so that
//! every node, the recorder and foreign tools agree on one contract. The crate has no
//! dependency on zenoh or tokio.
//!
//! # Layout
//! - [`types`]: the message types (`VariometerBatch`, `AbsoluteSpot`, `CalibrationMatrix`,
//!   `BaselinePoint`, `Diagnostic`, `CorrectedBatch`, `Alert`, `OperatorEvent`); each implements the
//!   [`Message`] trait that names its schema and version (in a private module of its own,
//!   beside the earlier layouts it still decodes).
//! - the registry: the one list of message types, from which [`AnyMessage`] (decoding by
//!   schema name, log times, serialisation) and [`schemas`] derive.
//! - [`codec`]: the one wire format (version first, then bincode 2 `standard()`), with a decode
//!   size limit and typed errors; payloads of earlier versions decode into the current types
//!   (their layouts are kept in a private module).
//! - [`keys`]: key-expression builders and parsers; station and sensor id validation.
//! - [`time`]: nanoseconds since the Unix epoch (UTC) and ISO-8601 conversion.
//!
//! # Example
//! ```
//! use geomag_messages::{codec, AbsoluteSpot, Message};
//! let spot = AbsoluteSpot::new("DOU", "autodif", 1_596_240_673_000_000_000, [20169.1, 589.0, 44398.1]);
//! let bytes = codec::encode(&spot)?;
//! let back: AbsoluteSpot = codec::decode(&bytes)?;
//! assert_eq!(back.xyz, spot.xyz);
//! assert_eq!(back.topic().key(), "geomag/DOU/absolute/autodif");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

pub mod codec;
mod error;
pub mod keys;
mod message;
mod old;
mod registry;
pub mod time;
pub mod types;
mod versions;

pub use codec::{CodecError, MAX_PAYLOAD_BYTES};
pub use keys::{KeyError, Topic};
pub use message::Message;
pub use registry::{schemas, AnyMessage};
pub use types::*;
