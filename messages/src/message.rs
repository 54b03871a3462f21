//! The trait every wire message implements.

use crate::keys::Topic;
use serde::{de::DeserializeOwned, Serialize};

/// A type that travels on the bus: it names its schema and version and derives its topic.
pub trait Message: Serialize + DeserializeOwned {
    /// Type name, the middle part of the schema name.
    const TYPE: &'static str;
    /// Version of the payload layout, written first in every payload.
    const VERSION: u16;
    /// Schema name `geomag/<Type>/<version>`, used as zenoh encoding schema and MCAP schema.
    fn schema() -> String {
        format!("geomag/{}/{}", Self::TYPE, Self::VERSION)
    }
    /// A short text description of the fields (MCAP schema data).
    const FIELDS: &'static str;
    /// The topic this message is published on, derived from its ids.
    fn topic(&self) -> Topic;
    /// The instant the message describes (MCAP `log_time`).
    fn log_time_ns(&self) -> i64;
    /// Decodes the body of an earlier version's payload (the codec asks for every version
    /// but [`Message::VERSION`]); `None` when this build does not read that version.
    fn decode_older(version: u16, body: &[u8]) -> Option<Result<Self, crate::CodecError>> {
        let _ = (version, body);
        None
    }
}
