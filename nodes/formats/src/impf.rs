//! The INTERMAGNET MQTT payload format (IMPF): the topic and the JSON document of one message,
//! as `ImagMQTTUserDocumentation.rst` and `ImagMQTTSchema.json` of the INTERMAGNET repository
//! `wg-www-gins-data-formats` define them (the current format; that repository's README is an
//! older draft).
//!
//! A message holds consecutive samples from `startDate` at the topic's cadence: equal-length
//! arrays `geomagneticFieldX`, `…Y`, `…Z` (nT), `null` for a missing sample, and the
//! independent scalar as `geomagneticFieldS` when the record has one (F is not allowed beside
//! XYZ: it would be computed from them). The optional metadata goes with the first message of
//! each UTC day. No field the schema does not list is written.

use crate::iaga2002::{IagaFile, MISSING};
use geomag_messages::time::{Civil, NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};
use serde_json::{Map, Value};

/// The largest magnitude the schema allows for a field value (nT).
const LIMIT_NT: f64 = 99_999.0;

/// The cadence of a stream, the topic's `<cadence>` chunk.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub enum Cadence {
    /// One-minute values: `pt1m`, `startDate` to the minute.
    #[serde(rename = "pt1m")]
    Minute,
    /// One-second values: `pt1s`, `startDate` to the second.
    #[serde(rename = "pt1s")]
    Second,
}

impl Cadence {
    /// The sample period (ns).
    pub fn period_ns(self) -> i64 {
        match self {
            Cadence::Minute => NANOS_PER_MINUTE,
            Cadence::Second => NANOS_PER_SECOND,
        }
    }

    /// The values' resolution as steps per nT: 100 (0.01 nT) for minutes, 1000 (1 pT) for
    /// seconds.
    pub fn per_nt(self) -> f64 {
        match self {
            Cadence::Minute => 100.0,
            Cadence::Second => 1000.0,
        }
    }

    /// The topic chunk, `pt1m` or `pt1s`.
    pub fn name(self) -> &'static str {
        match self {
            Cadence::Minute => "pt1m",
            Cadence::Second => "pt1s",
        }
    }

    /// `startDate` of a sample at `t_ns`, truncated to the cadence's precision:
    /// `2023-01-01T00:00` for minutes, `2023-01-01T00:00:00` for seconds.
    pub fn start_date(self, t_ns: i64) -> String {
        let c = Civil::from_nanos(t_ns);
        let minute = format!(
            "{:04}-{:02}-{:02}T{:02}:{:02}",
            c.year, c.month, c.day, c.hour, c.minute
        );
        match self {
            Cadence::Minute => minute,
            Cadence::Second => format!("{minute}:{:02}", c.second),
        }
    }
}

/// The topic of a station's XYZ(S) data: `impf/<iaga>/<pt1m|pt1s>/<level>/xyzs`, lower case
/// (topics are case-sensitive and the service's are all lower case).
pub fn topic(iaga: &str, cadence: Cadence, publication_level: u8) -> String {
    format!(
        "impf/{}/{}/{publication_level}/xyzs",
        iaga.to_ascii_lowercase(),
        cadence.name()
    )
}

/// The optional metadata this program fills, from the station's keys: the portal uses it for
/// the IAGA-2002 and ImagCDF files it makes. Empty fields are not sent.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Metadata {
    /// `institute` (IAGA-2002 "Source of Data").
    pub institute: Option<String>,
    /// `name` (IAGA-2002 "Station Name").
    pub name: Option<String>,
    /// `latitude`, degrees north.
    pub latitude: Option<f64>,
    /// `longitude`, degrees east.
    pub longitude: Option<f64>,
    /// `elevation`, metres.
    pub elevation: Option<f64>,
    /// `sensorOrientation` of the vector sensor (e.g. `HEZ`).
    pub sensor_orientation: Option<String>,
    /// `digitalSampling` of the vector sensor (e.g. `0.1 second`).
    pub digital_sampling: Option<String>,
}

impl Metadata {
    /// The station keys of an IAGA-2002 header: Source of Data, Station Name, Geodetic
    /// Latitude and Longitude, Elevation, Sensor Orientation, Digital Sampling. A number key
    /// that does not parse, or holds the missing value, is left out.
    pub fn from_iaga_header(file: &IagaFile) -> Metadata {
        let text = |key: &str| {
            file.header_value(key)
                .map(str::trim)
                .filter(|v| !v.is_empty())
                .map(str::to_string)
        };
        let number = |key: &str| {
            text(key)
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite() && *v < MISSING)
        };
        Metadata {
            institute: text("Source of Data"),
            name: text("Station Name"),
            latitude: number("Geodetic Latitude"),
            longitude: number("Geodetic Longitude"),
            elevation: number("Elevation"),
            sensor_orientation: text("Sensor Orientation"),
            digital_sampling: text("Digital Sampling"),
        }
    }

    /// Whether no field is set (nothing to send).
    pub fn is_empty(&self) -> bool {
        *self == Metadata::default()
    }

    /// The fields set, as the schema names them; values outside the schema's ranges are left
    /// out.
    fn insert_into(&self, document: &mut Map<String, Value>, cadence: Cadence) {
        let mut text = |key: &str, value: &Option<String>| {
            if let Some(v) = value {
                document.insert(key.to_string(), Value::String(v.clone()));
            }
        };
        text("institute", &self.institute);
        text("name", &self.name);
        text("sensorOrientation", &self.sensor_orientation);
        text("digitalSampling", &self.digital_sampling);
        if !self.is_empty() {
            let interval = match cadence {
                Cadence::Minute => "Filtered 1-minute (00:15-01:45)",
                Cadence::Second => "1-second (instantaneous)",
            };
            document.insert("dataIntervalType".into(), Value::String(interval.into()));
        }
        let ranges = [
            ("latitude", self.latitude, -90.0, 90.0),
            ("longitude", self.longitude, -180.0, 360.0),
            ("elevation", self.elevation, -10_000.0, 10_000.0),
        ];
        for (key, value, low, high) in ranges {
            if let Some(v) = value.filter(|v| (low..=high).contains(v)) {
                document.insert(key.to_string(), number(v));
            }
        }
    }
}

/// A JSON number (a finite value).
fn number(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

/// A field value at the cadence's resolution, `null` when missing or outside the schema's
/// range: 0.01 nT for one-minute values (the exchange formats' resolution), 1 pT (0.001 nT)
/// for one-second values (the one-second standard's resolution, which the schema's numbers
/// carry).
fn field_value(v: f64, cadence: Cadence) -> Value {
    let per_nt = cadence.per_nt();
    if v.is_finite() && v.abs() <= LIMIT_NT {
        number((v * per_nt).round() / per_nt)
    } else {
        Value::Null
    }
}

/// A sample: its instant (ns) and X, Y, Z and the independent scalar S (nT; NaN where
/// missing).
pub type FieldSample = (i64, [f64; 4]);

/// The samples of one message: consecutive slots from `start_ns` at the cadence, X, Y, Z and
/// the independent scalar S (nT; NaN where missing).
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    /// Instant of the first sample.
    pub start_ns: i64,
    /// One entry per slot.
    pub values: Vec<[f64; 4]>,
}

impl Block {
    /// Instant of the last sample.
    pub fn end_ns(&self, cadence: Cadence) -> i64 {
        self.start_ns + (self.values.len() as i64 - 1) * cadence.period_ns()
    }

    /// The UTC day of the block (days since 1970-01-01).
    pub fn day(&self) -> i64 {
        self.start_ns.div_euclid(NANOS_PER_DAY)
    }

    /// The JSON document: `startDate`, the three vector arrays, `geomagneticFieldS` when one
    /// sample has a scalar value, and `metadata`'s fields when given.
    pub fn payload(&self, cadence: Cadence, metadata: Option<&Metadata>) -> String {
        let mut document = Map::new();
        document.insert(
            "startDate".into(),
            Value::String(cadence.start_date(self.start_ns)),
        );
        if let Some(metadata) = metadata {
            metadata.insert_into(&mut document, cadence);
        }
        let names = [
            "geomagneticFieldX",
            "geomagneticFieldY",
            "geomagneticFieldZ",
            "geomagneticFieldS",
        ];
        for (k, name) in names.iter().enumerate() {
            // An entirely missing scalar element is not sent.
            if k == 3 && !self.values.iter().any(|v| v[3].is_finite()) {
                continue;
            }
            let array = self
                .values
                .iter()
                .map(|v| field_value(v[k], cadence))
                .collect();
            document.insert(name.to_string(), Value::Array(array));
        }
        Value::Object(document).to_string()
    }
}

/// Why samples cannot be put into messages.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImpfError {
    /// A sample's instant is not on the cadence (`hh:mm:00` for minutes, a whole second).
    #[error("sample at {t_ns} ns is not on the {cadence} cadence")]
    OffCadence {
        /// The sample's instant.
        t_ns: i64,
        /// The cadence's name.
        cadence: &'static str,
    },
    /// Sample instants do not increase.
    #[error("sample at {t_ns} ns does not follow the one before")]
    NotIncreasing {
        /// The sample's instant.
        t_ns: i64,
    },
}

/// The longest hole (in samples) filled with `null`s inside a message; after a longer one a
/// new message starts, so that a message stays small whatever the record's holes.
pub const MAX_FILLED_HOLE: i64 = 60;

/// Splits samples (instant, X, Y, Z, S) in increasing time into messages: a hole of up to
/// [`MAX_FILLED_HOLE`] samples is filled with missing samples (`null`), and a new message
/// starts after a longer one and at each UTC midnight, so that a day's first message can carry
/// the day's metadata.
///
/// # Errors
/// [`ImpfError`] for a sample off the cadence or out of order; nothing is returned then.
pub fn blocks(
    cadence: Cadence,
    samples: impl IntoIterator<Item = FieldSample>,
) -> Result<Vec<Block>, ImpfError> {
    let period = cadence.period_ns();
    let mut out: Vec<Block> = Vec::new();
    for (t_ns, values) in samples {
        if t_ns.rem_euclid(period) != 0 {
            return Err(ImpfError::OffCadence {
                t_ns,
                cadence: cadence.name(),
            });
        }
        match out.last_mut() {
            Some(block) if block.end_ns(cadence) >= t_ns => {
                return Err(ImpfError::NotIncreasing { t_ns });
            }
            Some(block)
                if block.day() == t_ns.div_euclid(NANOS_PER_DAY)
                    && (t_ns - block.end_ns(cadence)) / period - 1 <= MAX_FILLED_HOLE =>
            {
                let missing = (t_ns - block.end_ns(cadence)) / period - 1;
                block
                    .values
                    .extend(std::iter::repeat_n([f64::NAN; 4], missing as usize));
                block.values.push(values);
            }
            _ => out.push(Block {
                start_ns: t_ns,
                values: vec![values],
            }),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_messages::time::parse_iso;

    fn at(text: &str) -> i64 {
        parse_iso(text).unwrap()
    }

    #[test]
    fn the_topic_is_lower_case_with_the_cadence_and_level() {
        assert_eq!(topic("ESK", Cadence::Minute, 1), "impf/esk/pt1m/1/xyzs");
        assert_eq!(topic("Ler", Cadence::Second, 3), "impf/ler/pt1s/3/xyzs");
    }

    #[test]
    fn the_start_date_has_the_cadence_precision() {
        let t = at("2023-01-01T00:07:09.5Z");
        assert_eq!(Cadence::Minute.start_date(t), "2023-01-01T00:07");
        assert_eq!(Cadence::Second.start_date(t), "2023-01-01T00:07:09");
    }

    #[test]
    fn the_minimal_example_of_the_documentation() {
        let t = at("2023-01-01T00:00:00Z");
        let nan = f64::NAN;
        let samples = [
            (t, [17595.02, -329.19, 46702.70, nan]),
            (t + NANOS_PER_MINUTE, [nan, -329.18, 46703.01, nan]),
            (t + 2 * NANOS_PER_MINUTE, [17594.99, -329.21, 46703.24, nan]),
        ];
        let blocks = blocks(Cadence::Minute, samples).unwrap();
        assert_eq!(blocks.len(), 1);
        let document: Value =
            serde_json::from_str(&blocks[0].payload(Cadence::Minute, None)).expect("valid JSON");
        let expected = serde_json::json!({
            "startDate": "2023-01-01T00:00",
            "geomagneticFieldX": [17595.02, null, 17594.99],
            "geomagneticFieldY": [-329.19, -329.18, -329.21],
            "geomagneticFieldZ": [46702.70, 46703.01, 46703.24]
        });
        assert_eq!(document, expected);
    }

    #[test]
    fn seconds_carry_picotesla_and_minutes_hundredths() {
        let t = at("2023-01-01T00:00:00Z");
        let value = [17_595.023_4, -329.187_6, 46_702.700_49, 48_123.456_5];
        let document = |cadence: Cadence| -> Value {
            let blocks = blocks(cadence, [(t, value)]).unwrap();
            serde_json::from_str(&blocks[0].payload(cadence, None)).unwrap()
        };
        let second = document(Cadence::Second);
        assert_eq!(second["geomagneticFieldX"], serde_json::json!([17595.023]));
        assert_eq!(second["geomagneticFieldY"], serde_json::json!([-329.188]));
        assert_eq!(second["geomagneticFieldZ"], serde_json::json!([46702.7]));
        assert_eq!(second["geomagneticFieldS"], serde_json::json!([48123.457]));
        let minute = document(Cadence::Minute);
        assert_eq!(minute["geomagneticFieldX"], serde_json::json!([17595.02]));
        assert_eq!(minute["geomagneticFieldY"], serde_json::json!([-329.19]));
        assert_eq!(minute["geomagneticFieldS"], serde_json::json!([48123.46]));
    }

    #[test]
    fn holes_are_nulls_and_midnight_starts_a_message() {
        let t = at("2023-01-01T23:59:57Z");
        let s = NANOS_PER_SECOND;
        let v = |x: f64| [x, 1.0, 2.0, 48000.0];
        let samples = [(t, v(1.0)), (t + 2 * s, v(3.0)), (t + 3 * s, v(4.0))];
        let blocks = blocks(Cadence::Second, samples).unwrap();
        assert_eq!(blocks.len(), 2, "{blocks:?}");
        assert_eq!(blocks[0].values.len(), 3);
        assert!(blocks[0].values[1][0].is_nan());
        assert_eq!(blocks[1].start_ns, at("2023-01-02T00:00:00Z"));
        let document: Value =
            serde_json::from_str(&blocks[0].payload(Cadence::Second, None)).unwrap();
        assert_eq!(
            document["geomagneticFieldX"],
            serde_json::json!([1.0, null, 3.0])
        );
        assert_eq!(
            document["geomagneticFieldS"],
            serde_json::json!([48000.0, null, 48000.0])
        );
    }

    #[test]
    fn samples_off_the_cadence_or_out_of_order_are_refused() {
        let t = at("2023-01-01T00:00:00Z");
        let v = [0.0; 4];
        assert!(matches!(
            blocks(Cadence::Minute, [(t + NANOS_PER_SECOND, v)]),
            Err(ImpfError::OffCadence { .. })
        ));
        let after_a_long_hole = blocks(
            Cadence::Second,
            [(t, v), (t + (MAX_FILLED_HOLE + 2) * NANOS_PER_SECOND, v)],
        );
        assert_eq!(after_a_long_hole.unwrap().len(), 2);
        assert!(matches!(
            blocks(Cadence::Second, [(t, v), (t, v)]),
            Err(ImpfError::NotIncreasing { .. })
        ));
    }

    #[test]
    fn metadata_fields_are_the_schemas_and_out_of_range_values_are_left_out() {
        let metadata = Metadata {
            institute: Some("RMI".into()),
            name: Some("Dourbes".into()),
            latitude: Some(50.098),
            longitude: Some(4.595),
            elevation: Some(99_999.0),
            sensor_orientation: Some("HEZ".into()),
            digital_sampling: None,
        };
        let block = Block {
            start_ns: at("2023-01-01T00:00:00Z"),
            values: vec![[1.0, 2.0, 3.0, f64::NAN]],
        };
        let document: Value =
            serde_json::from_str(&block.payload(Cadence::Minute, Some(&metadata))).unwrap();
        let keys: Vec<&str> = document
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let mut keys = keys;
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "dataIntervalType",
                "geomagneticFieldX",
                "geomagneticFieldY",
                "geomagneticFieldZ",
                "institute",
                "latitude",
                "longitude",
                "name",
                "sensorOrientation",
                "startDate"
            ]
        );
        assert_eq!(document["latitude"], serde_json::json!(50.098));
    }
}
