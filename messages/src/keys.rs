//! Key expressions: the one place where topics are built from ids and parsed back.
//!
//! ```text
//! geomag/<station>/variometer/<sensor>             VariometerBatch
//! geomag/<station>/absolute/<instrument>           AbsoluteSpot
//! geomag/<station>/calibration/<sensor>/matrix     CalibrationMatrix
//! geomag/<station>/calibration/<sensor>/baseline   BaselinePoint
//! geomag/<station>/calibration/<sensor>/diagnostic Diagnostic
//! geomag/<station>/calibration/<sensor>/alert      Alert (raised by the calibration)
//! geomag/<station>/corrected/<sensor>              CorrectedBatch
//! geomag/<station>/minute/<sensor>                 CorrectedBatch (one-minute values)
//! geomag/<station>/alert/<node>                    Alert (raised by another node)
//! geomag/<station>/event/<sensor>                  OperatorEvent (maintenance announced)
//! ```

use std::fmt;

/// First chunk of every key.
pub const ROOT: &str = "geomag";

/// Characters that may not appear in an id: they separate or match key chunks in zenoh, or
/// start its reserved chunks.
pub const FORBIDDEN_ID_CHARS: &[char] = &['/', '*', '$', '?', '#', '@'];

/// Why an id or a key was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum KeyError {
    /// The id is empty.
    #[error("{what} id is empty")]
    EmptyId {
        /// Which id (station, sensor, …).
        what: &'static str,
    },
    /// The id holds a forbidden character or whitespace.
    #[error("{what} id {id:?} contains {found:?} (ids may not contain / * $ ? # @ or whitespace)")]
    BadId {
        /// Which id.
        what: &'static str,
        /// The id as given.
        id: String,
        /// The first offending character.
        found: char,
    },
    /// The key does not have the shape of any geomag topic.
    #[error("key {0:?} is not a geomag topic")]
    NotATopic(String),
}

/// Checks an id (station, sensor, instrument or node name) for use as one key chunk.
///
/// # Errors
/// [`KeyError::EmptyId`] or [`KeyError::BadId`].
pub fn validate_id(what: &'static str, id: &str) -> Result<(), KeyError> {
    if id.is_empty() {
        return Err(KeyError::EmptyId { what });
    }
    if let Some(found) = id
        .chars()
        .find(|c| c.is_whitespace() || c.is_control() || FORBIDDEN_ID_CHARS.contains(c))
    {
        return Err(KeyError::BadId {
            what,
            id: id.to_string(),
            found,
        });
    }
    Ok(())
}

/// The output streams of the calibration of one sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CalibrationStream {
    /// `…/matrix`: `CalibrationMatrix`.
    Matrix,
    /// `…/baseline`: `BaselinePoint`.
    Baseline,
    /// `…/diagnostic`: `Diagnostic`.
    Diagnostic,
    /// `…/alert`: `Alert`.
    Alert,
}

impl CalibrationStream {
    fn chunk(self) -> &'static str {
        match self {
            CalibrationStream::Matrix => "matrix",
            CalibrationStream::Baseline => "baseline",
            CalibrationStream::Diagnostic => "diagnostic",
            CalibrationStream::Alert => "alert",
        }
    }
}

/// A geomag topic, with its ids. [`Topic::key`] builds the key; [`Topic::parse`] reads it back.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Topic {
    /// `geomag/<station>/variometer/<sensor>`
    Variometer {
        /// Station (IAGA code).
        station: String,
        /// Variometer id.
        sensor: String,
    },
    /// `geomag/<station>/absolute/<instrument>`
    Absolute {
        /// Station (IAGA code).
        station: String,
        /// Absolute instrument id.
        instrument: String,
    },
    /// `geomag/<station>/calibration/<sensor>/<stream>`
    Calibration {
        /// Station (IAGA code).
        station: String,
        /// Variometer id.
        sensor: String,
        /// Which output.
        stream: CalibrationStream,
    },
    /// `geomag/<station>/corrected/<sensor>`
    Corrected {
        /// Station (IAGA code).
        station: String,
        /// Variometer id.
        sensor: String,
    },
    /// `geomag/<station>/minute/<sensor>`: one-minute values of the corrected field.
    Minute {
        /// Station (IAGA code).
        station: String,
        /// Variometer id.
        sensor: String,
    },
    /// `geomag/<station>/event/<sensor>`: maintenance an operator announces.
    Event {
        /// Station (IAGA code).
        station: String,
        /// Variometer id.
        sensor: String,
    },
    /// `geomag/<station>/alert/<node>`: alerts raised by a node other than the calibration.
    NodeAlert {
        /// Station (IAGA code).
        station: String,
        /// Node name (`recorder`, `replay`, …).
        node: String,
    },
}

impl Topic {
    /// The station id of the topic.
    pub fn station(&self) -> &str {
        match self {
            Topic::Variometer { station, .. }
            | Topic::Absolute { station, .. }
            | Topic::Calibration { station, .. }
            | Topic::Corrected { station, .. }
            | Topic::Minute { station, .. }
            | Topic::Event { station, .. }
            | Topic::NodeAlert { station, .. } => station,
        }
    }

    /// Checks every id of the topic.
    ///
    /// # Errors
    /// The first [`KeyError`] found.
    pub fn validate(&self) -> Result<(), KeyError> {
        validate_id("station", self.station())?;
        match self {
            Topic::Variometer { sensor, .. }
            | Topic::Calibration { sensor, .. }
            | Topic::Corrected { sensor, .. }
            | Topic::Minute { sensor, .. }
            | Topic::Event { sensor, .. } => validate_id("sensor", sensor),
            Topic::Absolute { instrument, .. } => validate_id("instrument", instrument),
            Topic::NodeAlert { node, .. } => validate_id("node", node),
        }
    }

    /// The key expression of the topic (ids are not re-validated: see [`Topic::validate`]).
    pub fn key(&self) -> String {
        self.to_string()
    }

    /// Reads a key back into a topic, validating its ids.
    ///
    /// # Errors
    /// [`KeyError::NotATopic`] for a key of another shape, or an id error.
    pub fn parse(key: &str) -> Result<Topic, KeyError> {
        let not = || KeyError::NotATopic(key.to_string());
        let chunks: Vec<&str> = key.split('/').collect();
        let own = |s: &str| s.to_string();
        let topic = match chunks.as_slice() {
            [ROOT, station, "variometer", sensor] => Topic::Variometer {
                station: own(station),
                sensor: own(sensor),
            },
            [ROOT, station, "absolute", instrument] => Topic::Absolute {
                station: own(station),
                instrument: own(instrument),
            },
            [ROOT, station, "corrected", sensor] => Topic::Corrected {
                station: own(station),
                sensor: own(sensor),
            },
            [ROOT, station, "minute", sensor] => Topic::Minute {
                station: own(station),
                sensor: own(sensor),
            },
            [ROOT, station, "event", sensor] => Topic::Event {
                station: own(station),
                sensor: own(sensor),
            },
            [ROOT, station, "alert", node] => Topic::NodeAlert {
                station: own(station),
                node: own(node),
            },
            [ROOT, station, "calibration", sensor, stream] => {
                let stream = match *stream {
                    "matrix" => CalibrationStream::Matrix,
                    "baseline" => CalibrationStream::Baseline,
                    "diagnostic" => CalibrationStream::Diagnostic,
                    "alert" => CalibrationStream::Alert,
                    _ => return Err(not()),
                };
                Topic::Calibration {
                    station: own(station),
                    sensor: own(sensor),
                    stream,
                }
            }
            _ => return Err(not()),
        };
        topic.validate()?;
        Ok(topic)
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Topic::Variometer { station, sensor } => {
                write!(f, "{ROOT}/{station}/variometer/{sensor}")
            }
            Topic::Absolute {
                station,
                instrument,
            } => {
                write!(f, "{ROOT}/{station}/absolute/{instrument}")
            }
            Topic::Calibration {
                station,
                sensor,
                stream,
            } => write!(
                f,
                "{ROOT}/{station}/calibration/{sensor}/{}",
                stream.chunk()
            ),
            Topic::Corrected { station, sensor } => {
                write!(f, "{ROOT}/{station}/corrected/{sensor}")
            }
            Topic::Minute { station, sensor } => write!(f, "{ROOT}/{station}/minute/{sensor}"),
            Topic::Event { station, sensor } => write!(f, "{ROOT}/{station}/event/{sensor}"),
            Topic::NodeAlert { station, node } => write!(f, "{ROOT}/{station}/alert/{node}"),
        }
    }
}

/// Key expression matching every variometer stream of the stations matched by `stations`
/// (a zenoh chunk pattern such as `*` or `DOU`).
pub fn variometers_of(stations: &str) -> String {
    format!("{ROOT}/{stations}/variometer/*")
}

/// Key expression matching every operator event stream of the stations matched by `stations`.
pub fn events_of(stations: &str) -> String {
    format!("{ROOT}/{stations}/event/*")
}

/// Key expression matching every absolute stream of the stations matched by `stations`.
pub fn absolutes_of(stations: &str) -> String {
    format!("{ROOT}/{stations}/absolute/*")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_round_trips_through_its_key() {
        let s = |x: &str| x.to_string();
        let topics = [
            Topic::Variometer {
                station: s("DOU"),
                sensor: s("LEMI025"),
            },
            Topic::Absolute {
                station: s("DOU"),
                instrument: s("autodif"),
            },
            Topic::Corrected {
                station: s("BOU"),
                sensor: s("v1"),
            },
            Topic::Minute {
                station: s("BOU"),
                sensor: s("v1"),
            },
            Topic::NodeAlert {
                station: s("BOU"),
                node: s("recorder"),
            },
            Topic::Event {
                station: s("BOU"),
                sensor: s("v1"),
            },
            Topic::Calibration {
                station: s("WIC"),
                sensor: s("lemi-036"),
                stream: CalibrationStream::Matrix,
            },
            Topic::Calibration {
                station: s("WIC"),
                sensor: s("x"),
                stream: CalibrationStream::Baseline,
            },
            Topic::Calibration {
                station: s("WIC"),
                sensor: s("x"),
                stream: CalibrationStream::Diagnostic,
            },
            Topic::Calibration {
                station: s("WIC"),
                sensor: s("x"),
                stream: CalibrationStream::Alert,
            },
        ];
        for topic in topics {
            assert_eq!(Topic::parse(&topic.key()).unwrap(), topic);
        }
        assert_eq!(
            Topic::Calibration {
                station: s("DOU"),
                sensor: s("L"),
                stream: CalibrationStream::Matrix
            }
            .key(),
            "geomag/DOU/calibration/L/matrix"
        );
    }

    #[test]
    fn refuses_bad_ids_and_foreign_keys() {
        for bad in ["", "a/b", "a*", "$x", "a?", "#1", "@adv", "a b", "tab\t"] {
            assert!(validate_id("station", bad).is_err(), "{bad:?}");
        }
        assert!(validate_id("station", "DOU-2_x.1").is_ok());
        for key in [
            "geomag/DOU/variometer",
            "other/DOU/variometer/x",
            "geomag/DOU/calibration/x/nope",
            "geomag/D*U/variometer/x",
            "geomag//variometer/x",
        ] {
            assert!(Topic::parse(key).is_err(), "{key}");
        }
    }
}
