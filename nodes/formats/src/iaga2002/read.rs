//! The reader: [`IagaFile`], its data and column-header lines, and how the columns become
//! U, V, W and F.

use super::write::IagaHeader;
use super::{MISSING, NOT_RECORDED};
use crate::error::FormatError;
use crate::rows::{SkipReason, SkippedRow, TimeOrder};
use geomag_messages::time::{self, Civil, Reading, NANOS_PER_DAY};
use geomag_messages::VariometerSample;

/// A parsed IAGA-2002 file.
#[derive(Debug, Clone, PartialEq)]
pub struct IagaFile {
    /// The header: `(label, value)` pairs trimmed in file order, the comment lines (text after
    /// ` # `, trimmed at the right; further indentation kept), the station code and the four
    /// element names of the column header (`H`, `D`, `Z`, `F`, `NUL`, …).
    pub header: IagaHeader,
    /// Sample times (ns since the epoch).
    pub times_ns: Vec<i64>,
    /// The four columns per row; NaN for 99999 and 88888.
    pub values: Vec<[f64; 4]>,
    /// Rows read and not kept (duplicated times, steps back, leap seconds), in file order.
    pub skipped: Vec<SkippedRow>,
}

/// Whether a text is an IAGA-2002 file: its first non-blank line is the `Format` header (in
/// any case, a byte-order mark already dropped).
pub fn looks_like(text: &str) -> bool {
    text.lines()
        .map(str::trim)
        .find(|line| !line.is_empty())
        .and_then(|line| line.get(..6))
        .is_some_and(|word| word.eq_ignore_ascii_case("format"))
}

/// A data line: a sample, or a leap second the record carries.
pub(super) enum DataLine {
    Sample(i64, [f64; 4]),
    /// The instant after the leap second.
    LeapSecond(i64),
}

fn is_fill(v: f64) -> bool {
    v >= MISSING - 0.005 || v == NOT_RECORDED
}

impl IagaFile {
    /// The value of a header key (case-insensitive), trimmed.
    pub fn header_value(&self, key: &str) -> Option<&str> {
        self.header
            .fields
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(key))
            .map(|(_, v)| v.as_str())
    }

    /// Parses a whole file.
    ///
    /// # Errors
    /// [`FormatError`] naming the line and field at fault (the caller adds the path).
    pub fn parse(text: &str) -> Result<IagaFile, FormatError> {
        let mut header = Vec::new();
        let mut comments = Vec::new();
        let mut columns: Option<(String, [String; 4])> = None;
        let mut times_ns = Vec::with_capacity(text.len() / 71);
        let mut values = Vec::with_capacity(text.len() / 71);
        let mut order = TimeOrder::default();
        // A last line without a line end that does not parse was cut short by the writer.
        let unterminated_line = (!text.ends_with('\n')).then(|| text.split('\n').count());
        for (index, raw) in text.split('\n').enumerate() {
            let number = index + 1;
            let line = raw.strip_suffix('\r').unwrap_or(raw);
            if line.trim().is_empty() {
                continue;
            }
            if columns.is_none() {
                if let Some(rest) = line.strip_prefix(" #") {
                    // The text starts after ` # `: the writer puts that one space back, so a
                    // comment's own indentation survives a round trip.
                    let rest = rest.strip_prefix(' ').unwrap_or(rest);
                    comments.push(rest.trim_end_matches('|').trim_end().to_string());
                } else if line
                    .get(..4)
                    .is_some_and(|w| w.eq_ignore_ascii_case("DATE"))
                {
                    columns = Some(parse_column_header(line, number)?);
                } else if line.starts_with(' ') {
                    let body = line.trim_end().trim_end_matches('|');
                    if body.len() < 24 || !body.is_char_boundary(24) {
                        return Err(FormatError::at(
                            number,
                            Some("header"),
                            format!("header line too short for a value in column 25: {line:?}"),
                        ));
                    }
                    header.push((
                        body[1..24].trim().to_string(),
                        body[24..].trim().to_string(),
                    ));
                } else {
                    return Err(FormatError::at(number, Some("header"), format!("expected a header line (space in column 1), a comment or the DATE line, got {line:?}")));
                }
                continue;
            }
            let parsed = match parse_data_line(line, number) {
                Err(_) if unterminated_line == Some(number) => {
                    let newest = times_ns.last().copied().unwrap_or(0);
                    order.skip(number, newest, SkipReason::Truncated);
                    continue;
                }
                parsed => parsed?,
            };
            match parsed {
                DataLine::Sample(t_ns, row) => {
                    if order.admit(number, t_ns) {
                        times_ns.push(t_ns);
                        values.push(row);
                    }
                }
                DataLine::LeapSecond(next_ns) => order.leap_second(number, next_ns),
            }
        }
        let Some((station, elements)) = columns else {
            return Err(FormatError::at(
                0,
                Some("DATE"),
                "no column header line (DATE TIME DOY …) found",
            ));
        };
        let file = IagaFile {
            header: IagaHeader {
                fields: header,
                comments,
                station,
                elements,
            },
            times_ns,
            values,
            skipped: order.skipped,
        };
        if file
            .header_value("Format")
            .is_none_or(|f| !f.to_ascii_uppercase().starts_with("IAGA-2002"))
        {
            return Err(FormatError::at(
                1,
                Some("Format"),
                "not an IAGA-2002 file (no `Format IAGA-2002` header)",
            ));
        }
        Ok(file)
    }

    /// The sampling interval: the median step between rows, or `None` for one row.
    pub fn interval_ns(&self) -> Option<i64> {
        let mut steps: Vec<i64> = self.times_ns.windows(2).map(|w| w[1] - w[0]).collect();
        geomag_messages::time::median_step_ns(&mut steps)
    }

    /// What the fourth column holds.
    pub fn scalar(&self) -> ScalarColumn {
        ScalarColumn::from_element(&self.header.elements[3])
    }

    /// Converts the rows to variometer samples (see [`VectorFrame`] and [`ScalarColumn`]).
    pub fn to_variometer_samples(&self) -> (Vec<VariometerSample>, VectorFrame) {
        let frame = VectorFrame::from_elements(&self.header.elements);
        let scalar = self.scalar();
        let samples = self
            .times_ns
            .iter()
            .zip(&self.values)
            .map(|(t_ns, row)| VariometerSample {
                t_ns: *t_ns,
                uvw: frame.uvw(row),
                f: scalar.f(row),
                temperature_c: f64::NAN,
                temperature_electronics_c: f64::NAN,
            })
            .collect();
        (samples, frame)
    }
}

pub(super) fn parse_column_header(
    line: &str,
    number: usize,
) -> Result<(String, [String; 4]), FormatError> {
    let labels: Vec<&str> = line
        .trim_end()
        .trim_end_matches('|')
        .split_whitespace()
        .collect();
    let is = |label: &str, word: &str| label.eq_ignore_ascii_case(word);
    match labels.as_slice() {
        // MagPy writes files without a station code: the columns are the bare elements.
        [date, time, doy, a, b, c, d]
            if is(date, "DATE")
                && is(time, "TIME")
                && is(doy, "DOY")
                && [a, b, c, d].iter().all(|l| l.len() == 1) =>
        {
            Ok((String::new(), [a, b, c, d].map(|l| l.to_ascii_uppercase())))
        }
        [date, time, doy, a, b, c, d] if is(date, "DATE") && is(time, "TIME") && is(doy, "DOY") => {
            let station: String = a.chars().take(3).collect::<String>().to_ascii_uppercase();
            let element = |label: &str| -> Result<String, FormatError> {
                label
                    .get(station.len()..)
                    .filter(|e| {
                        !e.is_empty() && label[..station.len()].eq_ignore_ascii_case(&station)
                    })
                    .map(str::to_ascii_uppercase)
                    .ok_or_else(|| {
                        FormatError::at(
                            number,
                            Some(label),
                            format!(
                                "column {label:?} does not start with the station code {station:?}"
                            ),
                        )
                    })
            };
            Ok((
                station.clone(),
                [element(a)?, element(b)?, element(c)?, element(d)?],
            ))
        }
        _ => Err(FormatError::at(
            number,
            Some("DATE"),
            format!("expected `DATE TIME DOY` and four element columns, got {line:?}"),
        )),
    }
}

pub(super) fn parse_data_line(line: &str, number: usize) -> Result<DataLine, FormatError> {
    if line.len() < 27 || !line.is_char_boundary(23) {
        return Err(FormatError::at(
            number,
            None,
            format!("data line too short: {line:?}"),
        ));
    }
    let stamp = &line[..23];
    let at = |e: time::TimeParseError| FormatError::at(number, Some("DATE/TIME"), e.to_string());
    let reading = time::parse_reading(stamp).map_err(at)?;
    // The day the line names: for a leap second, the day it ends (its DOY is that day's).
    let day_ns = match reading {
        Reading::Instant(t_ns) => t_ns.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY,
        Reading::LeapSecond => time::parse_iso(&format!("{} 00:00", &stamp[..10])).map_err(at)?,
    };
    let mut fields = line[23..].split_whitespace();
    let doy = fields
        .next()
        .ok_or_else(|| FormatError::at(number, Some("DOY"), "missing day of year"))?;
    let c = Civil::from_nanos(day_ns);
    let expected_doy = time::day_of_year(c.year, c.month, c.day);
    match doy.parse::<u32>() {
        Ok(d) if d == expected_doy => {}
        _ => {
            return Err(FormatError::at(
                number,
                Some("DOY"),
                format!("day of year {doy:?} does not match the date (expected {expected_doy:03})"),
            ))
        }
    }
    let mut row = [0.0; 4];
    for (column, slot) in row.iter_mut().enumerate() {
        let text = fields.next().ok_or_else(|| {
            FormatError::at(
                number,
                Some(&format!("value {}", column + 1)),
                "missing value",
            )
        })?;
        let v: f64 = text.parse().map_err(|_| {
            FormatError::at(
                number,
                Some(&format!("value {}", column + 1)),
                format!("not a number: {text:?}"),
            )
        })?;
        *slot = if is_fill(v) || !v.is_finite() {
            f64::NAN
        } else {
            v
        };
    }
    if let Some(extra) = fields.next() {
        return Err(FormatError::at(
            number,
            None,
            format!("unexpected text after four values: {extra:?}"),
        ));
    }
    Ok(match reading {
        Reading::Instant(t_ns) => DataLine::Sample(t_ns, row),
        Reading::LeapSecond => DataLine::LeapSecond(day_ns + NANOS_PER_DAY),
    })
}

/// How the vector columns of a file become U, V, W (north, east, down order).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VectorFrame {
    /// XYZ or HEZ: the columns as they are.
    AsIs,
    /// EHZ: reordered to HEZ.
    SwapFirstTwo,
    /// HDZ: U = H·cos D, V = H·sin D (D in minutes of arc), W = Z; DECBAS not added.
    HdzToCartesian,
    /// Other letters: kept in their order (a left-handed set shows as a reflection).
    Unknown,
}

impl VectorFrame {
    /// The mapping for the first three element names of a file.
    pub fn from_elements(elements: &[String; 4]) -> VectorFrame {
        let first: Vec<&str> = elements[..3].iter().map(String::as_str).collect();
        match first.as_slice() {
            ["X", "Y", "Z"] | ["H", "E", "Z"] => VectorFrame::AsIs,
            ["E", "H", "Z"] => VectorFrame::SwapFirstTwo,
            ["H", "D", "Z"] => VectorFrame::HdzToCartesian,
            _ => VectorFrame::Unknown,
        }
    }

    /// A sentence for the log saying what was done.
    pub fn describe(self) -> &'static str {
        match self {
            VectorFrame::AsIs => "vector columns used as U, V, W in file order",
            VectorFrame::SwapFirstTwo => "EHZ reordered to HEZ for U, V, W",
            VectorFrame::HdzToCartesian => "HDZ converted: U = H·cos D, V = H·sin D (D in minutes of arc, DECBAS not added), W = Z",
            VectorFrame::Unknown => "unknown element letters: columns kept in file order as U, V, W",
        }
    }

    /// U, V, W of a row.
    pub fn uvw(self, row: &[f64; 4]) -> [f64; 3] {
        match self {
            VectorFrame::AsIs | VectorFrame::Unknown => [row[0], row[1], row[2]],
            VectorFrame::SwapFirstTwo => [row[1], row[0], row[2]],
            VectorFrame::HdzToCartesian => {
                let d = (row[1] / 60.0).to_radians();
                [row[0] * d.cos(), row[0] * d.sin(), row[2]]
            }
        }
    }
}

/// What the fourth column of a file holds, by its element letter.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ScalarColumn {
    /// `F`: the total field of a scalar magnetometer.
    F,
    /// `S`: an independent scalar measurement; used as F.
    S,
    /// `G`: ΔF (vector minus scalar total field), not a field value: no F then.
    G,
    /// Another letter (`NUL`, a temperature, …): ignored.
    Other(String),
}

impl ScalarColumn {
    /// The meaning of a fourth element name.
    pub fn from_element(element: &str) -> ScalarColumn {
        match element {
            "F" => ScalarColumn::F,
            "S" => ScalarColumn::S,
            "G" => ScalarColumn::G,
            other => ScalarColumn::Other(other.to_string()),
        }
    }

    /// Whether the column gives the total field F.
    pub fn is_total_field(&self) -> bool {
        matches!(self, ScalarColumn::F | ScalarColumn::S)
    }

    /// F of a row: the fourth value when it is F or S, else NaN.
    pub fn f(&self, row: &[f64; 4]) -> f64 {
        if self.is_total_field() {
            row[3]
        } else {
            f64::NAN
        }
    }

    /// A sentence for the log, naming what was done with the column.
    pub fn describe(&self) -> String {
        match self {
            ScalarColumn::F => "fourth column F: total field".to_string(),
            ScalarColumn::S => "fourth column S: an independent scalar, used as F".to_string(),
            ScalarColumn::G => {
                "fourth column G (ΔF, vector minus scalar): not a field value, no F".to_string()
            }
            ScalarColumn::Other(letter) => {
                format!("fourth column {letter:?} is not a field element: ignored, no F")
            }
        }
    }
}
