//! DI-flux reading files: USGS reading JSON (geomag-algorithms' `residual` and its web
//! service) and MagPy's DI text. Both are read to what the file says, angles in degrees; the
//! evaluation (`geomag_calibration::di`) gives them meaning.
//!
//! A fault in one reading (an unknown position name, a missing angle) is that reading's
//! [`ReadingError`]: the file's other readings are still read. A file that is neither format,
//! or whose JSON does not parse, is a [`FormatError`].

use crate::FormatError;
use geomag_messages::time::parse_iso;
use serde_json::Value;
use std::fmt;

/// A fault in one reading of a file, naming the field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadingError {
    /// The field at fault (`measurements[3].angle`, `# Abs-TheoUnit`, `Positions`).
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl ReadingError {
    fn new(field: impl Into<String>, message: impl Into<String>) -> ReadingError {
        ReadingError {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl fmt::Display for ReadingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "field {}: {}", self.field, self.message)
    }
}

/// What a DI file holds.
#[derive(Debug, Clone, PartialEq)]
pub enum DiFile {
    /// A USGS reading list.
    Usgs(Vec<Result<UsgsReading, ReadingError>>),
    /// A MagPy DI text file: one reading.
    MagPy(Result<MagPyReading, ReadingError>),
}

impl DiFile {
    /// Reads a DI file, telling the formats apart by content.
    ///
    /// # Errors
    /// Neither format, or JSON that does not parse.
    pub fn parse(text: &str) -> Result<DiFile, FormatError> {
        let start = text.trim_start_matches('\u{feff}').trim_start();
        if looks_like_json(text) {
            return parse_usgs(start).map(DiFile::Usgs);
        }
        if looks_like_magpy(text) {
            return Ok(DiFile::MagPy(parse_magpy(text)));
        }
        Err(FormatError::at(
            1,
            None,
            "not a DI reading file (expected USGS reading JSON or MagPy DI text with Miren: and Positions:)",
        ))
    }
}

/// Whether the text is JSON (a USGS reading file, or not a DI file at all).
pub fn looks_like_json(text: &str) -> bool {
    let start = text.trim_start_matches('\u{feff}').trim_start();
    start.starts_with('[') || start.starts_with('{')
}

/// Whether the text is a DI reading file of either format.
pub fn looks_like_di(text: &str) -> bool {
    looks_like_json(text) || looks_like_magpy(text)
}

/// Whether the text is a MagPy DI file.
pub fn looks_like_magpy(text: &str) -> bool {
    text.lines().any(|l| l.trim() == "Miren:") && text.lines().any(|l| l.trim() == "Positions:")
}

// ---------------------------------------------------------------------------------------
// USGS

/// A measurement type of a USGS reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UsgsKind {
    /// A mark pointing (`FirstMarkUp`, …).
    Mark {
        /// First (else second) mark reading.
        first: bool,
        /// Sensor up.
        up: bool,
    },
    /// A declination or inclination position, by its USGS name (`WestDown`, …, `NorthDown`).
    Position(&'static str),
    /// The scale-value pointing.
    NorthDownScale,
}

/// The USGS position names, in the files' order.
pub const USGS_POSITIONS: [&str; 8] = [
    "WestDown",
    "EastDown",
    "WestUp",
    "EastUp",
    "SouthDown",
    "NorthUp",
    "SouthUp",
    "NorthDown",
];

impl UsgsKind {
    fn parse(name: &str) -> Option<UsgsKind> {
        let mark = |first, up| Some(UsgsKind::Mark { first, up });
        match name {
            "FirstMarkUp" => mark(true, true),
            "FirstMarkDown" => mark(true, false),
            "SecondMarkUp" => mark(false, true),
            "SecondMarkDown" => mark(false, false),
            "NorthDownScale" => Some(UsgsKind::NorthDownScale),
            _ => USGS_POSITIONS
                .iter()
                .find(|p| **p == name)
                .map(|p| UsgsKind::Position(p)),
        }
    }
}

/// One measurement of a USGS reading.
#[derive(Debug, Clone, PartialEq)]
pub struct UsgsMeasurement {
    /// What was pointed at.
    pub kind: UsgsKind,
    /// The circle reading (degrees).
    pub angle_deg: f64,
    /// The fluxgate residual (nT).
    pub residual_nt: f64,
    /// Its instant (marks have none).
    pub t_ns: Option<i64>,
    /// Variometer h, e, z (nT) at that instant, when the file has them.
    pub hez: Option<[f64; 3]>,
    /// Scalar F (nT) at that instant, when the file has it.
    pub f_nt: Option<f64>,
}

/// An absolute the file publishes (its own evaluation).
#[derive(Debug, Clone, PartialEq)]
pub struct UsgsAbsolute {
    /// `D`, `H` or `Z`.
    pub element: String,
    /// The absolute (degrees for D, nT).
    pub absolute: f64,
    /// The baseline.
    pub baseline: f64,
}

/// One USGS reading.
#[derive(Debug, Clone, PartialEq)]
pub struct UsgsReading {
    /// The measurements, in file order.
    pub measurements: Vec<UsgsMeasurement>,
    /// The mark's azimuth (degrees).
    pub azimuth_deg: f64,
    /// The pier correction (nT).
    pub pier_correction_nt: f64,
    /// `hemisphere`: +1 north, −1 south, when the file states it.
    pub hemisphere: Option<f64>,
    /// `metadata.station`.
    pub station: Option<String>,
    /// `metadata.pier_name`.
    pub pier: Option<String>,
    /// The absolutes the file carries.
    pub published: Vec<UsgsAbsolute>,
}

fn parse_usgs(text: &str) -> Result<Vec<Result<UsgsReading, ReadingError>>, FormatError> {
    let value: Value = serde_json::from_str(text)
        .map_err(|e| FormatError::at(e.line(), None, format!("not valid JSON: {e}")))?;
    let readings = match value {
        Value::Array(list) => list,
        reading @ Value::Object(_) => vec![reading],
        _ => {
            return Err(FormatError::at(
                1,
                None,
                "a USGS reading file holds a list of readings",
            ))
        }
    };
    Ok(readings.iter().map(usgs_reading).collect())
}

fn number(object: &Value, key: &str, field: &str) -> Result<Option<f64>, ReadingError> {
    match object.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => Ok(n.as_f64()),
        Some(other) => Err(ReadingError::new(
            field,
            format!("expected a number, found {other}"),
        )),
    }
}

fn required(object: &Value, key: &str, field: &str) -> Result<f64, ReadingError> {
    number(object, key, field)?.ok_or_else(|| ReadingError::new(field, "missing"))
}

fn text_of(object: &Value, key: &str) -> Option<String> {
    object
        .get(key)
        .and_then(Value::as_str)
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::to_string)
}

fn usgs_reading(reading: &Value) -> Result<UsgsReading, ReadingError> {
    if !reading.is_object() {
        return Err(ReadingError::new("reading", "expected an object"));
    }
    let metadata = reading.get("metadata").cloned().unwrap_or(Value::Null);
    let azimuth_deg = match number(reading, "azimuth", "azimuth")? {
        Some(a) => a,
        None => required(&metadata, "mark_azimuth", "metadata.mark_azimuth")?,
    };
    let pier_correction_nt = match number(reading, "pier_correction", "pier_correction")? {
        Some(p) => p,
        None => number(&metadata, "pier_correction", "metadata.pier_correction")?.unwrap_or(0.0),
    };
    let hemisphere = number(reading, "hemisphere", "hemisphere")?;
    if let Some(h) = hemisphere.filter(|h| *h != 1.0 && *h != -1.0) {
        return Err(ReadingError::new(
            "hemisphere",
            format!("{h}: expected 1 (north) or -1 (south)"),
        ));
    }
    let list = reading
        .get("measurements")
        .and_then(Value::as_array)
        .ok_or_else(|| ReadingError::new("measurements", "missing or not a list"))?;
    let mut measurements = Vec::with_capacity(list.len());
    for (k, m) in list.iter().enumerate() {
        let field = |name: &str| format!("measurements[{k}].{name}");
        let name = m
            .get("measurement_type")
            .and_then(Value::as_str)
            .ok_or_else(|| ReadingError::new(field("measurement_type"), "missing"))?;
        let kind = UsgsKind::parse(name).ok_or_else(|| {
            ReadingError::new(
                field("measurement_type"),
                format!("unknown measurement type {name:?}"),
            )
        })?;
        let t_ns = match m.get("time") {
            None | Some(Value::Null) => None,
            Some(Value::String(t)) => Some(
                parse_iso(t)
                    .map_err(|e| ReadingError::new(field("time"), format!("{t:?}: {e}")))?,
            ),
            Some(other) => {
                return Err(ReadingError::new(
                    field("time"),
                    format!("expected an ISO 8601 time, found {other}"),
                ))
            }
        };
        if t_ns.is_none() && !matches!(kind, UsgsKind::Mark { .. }) {
            return Err(ReadingError::new(
                field("time"),
                format!("missing for {name}"),
            ));
        }
        let h = number(m, "h", &field("h"))?;
        let e = number(m, "e", &field("e"))?;
        let z = number(m, "z", &field("z"))?;
        measurements.push(UsgsMeasurement {
            kind,
            angle_deg: required(m, "angle", &field("angle"))?,
            residual_nt: number(m, "residual", &field("residual"))?.unwrap_or(0.0),
            t_ns,
            hez: match (h, e, z) {
                (Some(h), Some(e), Some(z)) => Some([h, e, z]),
                _ => None,
            },
            f_nt: number(m, "f", &field("f"))?,
        });
    }
    let mut published = Vec::new();
    if let Some(list) = reading.get("absolutes").and_then(Value::as_array) {
        for (k, a) in list.iter().enumerate() {
            let (Some(element), Some(absolute), Some(baseline)) = (
                text_of(a, "element"),
                number(a, "absolute", &format!("absolutes[{k}].absolute"))?,
                number(a, "baseline", &format!("absolutes[{k}].baseline"))?,
            ) else {
                continue;
            };
            published.push(UsgsAbsolute {
                element,
                absolute,
                baseline,
            });
        }
    }
    Ok(UsgsReading {
        measurements,
        azimuth_deg,
        pier_correction_nt,
        hemisphere,
        station: text_of(&metadata, "station"),
        pier: text_of(&metadata, "pier_name"),
        published,
    })
}

impl UsgsKind {
    /// The file's name of the type.
    pub fn name(self) -> &'static str {
        match self {
            UsgsKind::Mark {
                first: true,
                up: true,
            } => "FirstMarkUp",
            UsgsKind::Mark {
                first: true,
                up: false,
            } => "FirstMarkDown",
            UsgsKind::Mark {
                first: false,
                up: true,
            } => "SecondMarkUp",
            UsgsKind::Mark {
                first: false,
                up: false,
            } => "SecondMarkDown",
            UsgsKind::Position(name) => name,
            UsgsKind::NorthDownScale => "NorthDownScale",
        }
    }
}

/// Writes USGS reading JSON (the inverse of the reader): what `geomag di` and `run` read back
/// to the same readings. The published `absolutes` are written as the readings hold them.
pub fn write_usgs(readings: &[UsgsReading]) -> String {
    let number = |x: f64| serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number);
    let list: Vec<Value> = readings
        .iter()
        .map(|r| {
            let measurements: Vec<Value> = r
                .measurements
                .iter()
                .map(|m| {
                    let [h, e, z] = m.hez.map_or([Value::Null, Value::Null, Value::Null], |v| v.map(number));
                    serde_json::json!({
                        "measurement_type": m.kind.name(),
                        "angle": number(m.angle_deg),
                        "residual": number(m.residual_nt),
                        "time": m.t_ns.map(geomag_messages::time::format_iso),
                        "h": h,
                        "e": e,
                        "z": z,
                        "f": m.f_nt.map_or(Value::Null, number),
                    })
                })
                .collect();
            let absolutes: Vec<Value> = r
                .published
                .iter()
                .map(|a| serde_json::json!({"element": a.element, "absolute": number(a.absolute), "baseline": number(a.baseline)}))
                .collect();
            let mut reading = serde_json::json!({
                "absolutes": absolutes,
                "azimuth": number(r.azimuth_deg),
                "measurements": measurements,
                "metadata": {"station": r.station, "pier_name": r.pier, "pier_correction": number(r.pier_correction_nt)},
                "pier_correction": number(r.pier_correction_nt),
            });
            if let Some(h) = r.hemisphere {
                reading["hemisphere"] = number(h);
            }
            reading
        })
        .collect();
    let mut text =
        serde_json::to_string_pretty(&Value::Array(list)).expect("JSON values serialise");
    text.push('\n');
    text
}

// ---------------------------------------------------------------------------------------
// MagPy

/// A position line of a MagPy DI file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagPyPosition {
    /// 1-based line number in the file.
    pub line: usize,
    /// Its instant.
    pub t_ns: i64,
    /// Horizontal circle (degrees).
    pub horizontal_deg: f64,
    /// Vertical circle (degrees).
    pub vertical_deg: f64,
    /// Fluxgate residual (nT).
    pub residual_nt: f64,
}

/// A MagPy DI file's reading.
#[derive(Debug, Clone, PartialEq)]
pub struct MagPyReading {
    /// `# Abs-AzimuthMark` (degrees).
    pub azimuth_deg: f64,
    /// `# Abs-Pillar`.
    pub pier: Option<String>,
    /// `# Abs-DeltaF` (nT; 0 when absent): added to the `PPM:` values.
    pub delta_f_nt: f64,
    /// The `Miren:` line (degrees): down, down, up, up, then the second pair likewise.
    pub marks: [f64; 8],
    /// The `Positions:` lines in file order: 4 × 2 declination (east up, west down, east
    /// down, west up), 4 × 2 inclination (north up, south down, north down, south up), then
    /// the optional scale pointing.
    pub positions: Vec<MagPyPosition>,
    /// The `PPM:` lines: instant and F (nT) as written, without `Abs-DeltaF`.
    pub ppm: Vec<(i64, f64)>,
}

/// MagPy writes `2015-02-04_19:02:00`.
fn magpy_time(text: &str) -> Option<i64> {
    parse_iso(&text.replacen('_', "T", 1)).ok()
}

fn magpy_number(text: &str) -> Option<f64> {
    text.replace(',', ".")
        .parse()
        .ok()
        .filter(|x: &f64| x.is_finite())
}

/// Reads a MagPy DI text file.
pub fn parse_magpy(text: &str) -> Result<MagPyReading, ReadingError> {
    #[derive(PartialEq)]
    enum Section {
        Header,
        Marks,
        Positions,
        Ppm,
        Result,
    }
    let mut section = Section::Header;
    let mut degrees_per_unit = None;
    let mut azimuth = None;
    let mut pier = None;
    let mut delta_f_nt = 0.0;
    let mut marks = None;
    let mut positions = Vec::new();
    let mut ppm = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let trimmed = raw.trim().trim_start_matches('\u{feff}');
        if trimmed.is_empty() {
            continue;
        }
        if let Some(header) = trimmed.strip_prefix('#') {
            let Some((key, value)) = header.split_once(':') else {
                continue;
            };
            let (key, value) = (key.trim(), value.trim());
            let field = format!("# {key}");
            match key {
                "Abs-TheoUnit" => {
                    degrees_per_unit = Some(match value {
                        "deg" | "degree" | "degrees" => 1.0,
                        "gon" | "grad" => 0.9,
                        "rad" => 180.0 / std::f64::consts::PI,
                        other => {
                            return Err(ReadingError::new(
                                field,
                                format!("unknown angle unit {other:?} (expected deg, gon or rad)"),
                            ))
                        }
                    })
                }
                "Abs-AzimuthMark" => {
                    azimuth = Some(magpy_number(value).ok_or_else(|| {
                        ReadingError::new(field, format!("line {line}: not a number: {value:?}"))
                    })?)
                }
                "Abs-Pillar" if !value.is_empty() => pier = Some(value.to_string()),
                "Abs-DeltaF" if !value.is_empty() && value != "None" => {
                    delta_f_nt = magpy_number(value).ok_or_else(|| {
                        ReadingError::new(field, format!("line {line}: not a number: {value:?}"))
                    })?
                }
                _ => {}
            }
            continue;
        }
        match trimmed {
            "Miren:" => section = Section::Marks,
            "Positions:" => section = Section::Positions,
            "PPM:" => section = Section::Ppm,
            "Result:" => section = Section::Result,
            _ => {
                let fields: Vec<&str> = trimmed.split_whitespace().collect();
                match section {
                    Section::Marks => {
                        let values: Option<Vec<f64>> =
                            fields.iter().map(|f| magpy_number(f)).collect();
                        match values.as_deref() {
                            Some(&[a, b, c, d, e, f, g, h]) => {
                                marks = Some([a, b, c, d, e, f, g, h])
                            }
                            _ => {
                                return Err(ReadingError::new(
                                    "Miren",
                                    format!(
                                        "line {line}: expected 8 mark readings, found {trimmed:?}"
                                    ),
                                ))
                            }
                        }
                    }
                    Section::Positions => {
                        let parsed = match fields.as_slice() {
                            [t, hc, vc, res] => magpy_time(t)
                                .zip(magpy_number(hc))
                                .zip(magpy_number(vc))
                                .zip(magpy_number(res)),
                            _ => None,
                        };
                        let Some((((t_ns, hc), vc), res)) = parsed else {
                            return Err(ReadingError::new(
                                "Positions",
                                format!("line {line}: expected time, horizontal, vertical, residual; found {trimmed:?}"),
                            ));
                        };
                        positions.push(MagPyPosition {
                            line,
                            t_ns,
                            horizontal_deg: hc,
                            vertical_deg: vc,
                            residual_nt: res,
                        });
                    }
                    Section::Ppm => {
                        let parsed = match fields.as_slice() {
                            [t, f] => magpy_time(t).zip(magpy_number(f)),
                            _ => None,
                        };
                        let Some(value) = parsed else {
                            return Err(ReadingError::new(
                                "PPM",
                                format!("line {line}: expected time and F; found {trimmed:?}"),
                            ));
                        };
                        ppm.push(value);
                    }
                    Section::Header | Section::Result => {}
                }
            }
        }
    }
    let unit = degrees_per_unit.ok_or_else(|| {
        ReadingError::new("# Abs-TheoUnit", "missing: the angle unit must be given")
    })?;
    let azimuth = azimuth.ok_or_else(|| ReadingError::new("# Abs-AzimuthMark", "missing"))?;
    let marks = marks.ok_or_else(|| ReadingError::new("Miren", "missing"))?;
    if !(16..=17).contains(&positions.len()) {
        return Err(ReadingError::new(
            "Positions",
            format!(
                "{} position lines: a reading has 16 (8 declination, 8 inclination), or 17 with the scale pointing",
                positions.len()
            ),
        ));
    }
    for p in &mut positions {
        p.horizontal_deg *= unit;
        p.vertical_deg *= unit;
    }
    Ok(MagPyReading {
        azimuth_deg: azimuth * unit,
        pier,
        delta_f_nt,
        marks: marks.map(|m| m * unit),
        positions,
        ppm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAGPY: &str = "# MagPy Absolutes\n# Abs-TheoUnit: gon\n# Abs-AzimuthMark: 100\n# Abs-Pillar: A2\n# Abs-DeltaF: -0.5\nMiren:\n1 1 201 201 1 1 201 201\nPositions:\n";

    fn magpy_with(lines: usize, unit: &str) -> String {
        let mut text = MAGPY.replace("gon", unit);
        for k in 0..lines {
            text.push_str(&format!("2015-02-04_19:{:02}:00  100  100  0.5\n", k));
        }
        text.push_str("PPM:\n2015-02-04_19:40:00  48000.5\nResult:\n");
        text
    }

    #[test]
    fn magpy_angles_are_converted_to_degrees() {
        let DiFile::MagPy(Ok(r)) = DiFile::parse(&magpy_with(16, "gon")).unwrap() else {
            panic!("a MagPy reading");
        };
        assert_eq!(r.azimuth_deg, 90.0);
        assert_eq!(r.marks[2], 201.0 * 0.9);
        assert_eq!(r.positions.len(), 16);
        assert_eq!(r.positions[0].horizontal_deg, 90.0);
        assert_eq!(r.positions[0].line, 9);
        assert_eq!(r.delta_f_nt, -0.5);
        assert_eq!(r.pier.as_deref(), Some("A2"));
        assert_eq!(
            r.ppm,
            vec![(parse_iso("2015-02-04T19:40:00").unwrap(), 48000.5)]
        );
    }

    #[test]
    fn a_magpy_file_with_15_positions_names_the_field() {
        let DiFile::MagPy(Err(e)) = DiFile::parse(&magpy_with(15, "gon")).unwrap() else {
            panic!("a reading error");
        };
        assert_eq!(e.field, "Positions");
        assert!(e.message.starts_with("15 position lines"), "{e}");
    }

    #[test]
    fn an_unknown_angle_unit_names_the_header() {
        let DiFile::MagPy(Err(e)) = DiFile::parse(&magpy_with(16, "mil")).unwrap() else {
            panic!("a reading error");
        };
        assert_eq!(e.field, "# Abs-TheoUnit");
        assert!(e.message.contains("\"mil\""), "{e}");
    }

    #[test]
    fn a_bad_usgs_measurement_spoils_only_its_reading() {
        let text = r#"[{"azimuth": 10, "measurements": [{"measurement_type": "Sideways", "angle": 1}]},
                       {"azimuth": 10, "pier_correction": -2, "metadata": {"station": "BOU", "pier_name": "Main"},
                        "measurements": [{"measurement_type": "WestDown", "angle": 1.5, "residual": 0.2,
                                          "time": "2020-01-01T00:00:00Z", "h": 1, "e": 2, "z": 3, "f": 4}]}]"#;
        let DiFile::Usgs(readings) = DiFile::parse(text).unwrap() else {
            panic!("a USGS file");
        };
        let e = readings[0].as_ref().unwrap_err();
        assert_eq!(e.field, "measurements[0].measurement_type");
        let r = readings[1].as_ref().unwrap();
        assert_eq!(r.pier_correction_nt, -2.0);
        assert_eq!(r.station.as_deref(), Some("BOU"));
        assert_eq!(r.measurements[0].kind, UsgsKind::Position("WestDown"));
        assert_eq!(r.measurements[0].hez, Some([1.0, 2.0, 3.0]));
        assert_eq!(r.measurements[0].f_nt, Some(4.0));
    }

    #[test]
    fn usgs_json_reads_back_as_written() {
        let text = std::fs::read_to_string(format!(
            "{}/../../../shared/data/usgs/residual/BOU20200422.json",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap();
        let DiFile::Usgs(readings) = DiFile::parse(&text).unwrap() else {
            panic!("a USGS file");
        };
        let readings: Vec<UsgsReading> = readings.into_iter().map(Result::unwrap).collect();
        let DiFile::Usgs(again) = DiFile::parse(&write_usgs(&readings)).unwrap() else {
            panic!("a USGS file");
        };
        let again: Vec<UsgsReading> = again.into_iter().map(Result::unwrap).collect();
        assert_eq!(again, readings);
    }

    #[test]
    fn other_text_is_not_a_di_file() {
        let e = DiFile::parse("time,x,y,z\n").unwrap_err();
        assert!(e.message.contains("not a DI reading file"), "{e}");
        let e = DiFile::parse("[1, 2").unwrap_err();
        assert!(e.message.contains("not valid JSON"), "{e}");
    }
}
