//! IAGA-2002: fixed 70-column lines. Header lines have a space in column 1, the label from
//! column 2, the value from column 25 and `|` in column 70; comment lines start ` #`; the
//! column header starts `DATE`; data lines are `YYYY-MM-DD hh:mm:ss.sss DDD` and four values.
//! 99999.00 marks a missing value and 88888.00 one not recorded; both read as NaN.
//!
//! The reader accepts LF and CRLF, `IAGA Code` spelt in any case, free-text `Digital Sampling`,
//! any `Data Type`, and a leap second `23:59:60` (read as the next minute's first instant).

use crate::error::FormatError;
use geomag_messages::time::{self, Civil, NANOS_PER_DAY, NANOS_PER_SECOND};
use geomag_messages::VariometerSample;
use std::fmt::Write as _;

/// Value written for a missing sample.
pub const MISSING: f64 = 99999.0;
/// Value written for a component that is not recorded (typically F).
pub const NOT_RECORDED: f64 = 88888.0;

/// The header keys every file must carry, in their usual order.
pub const MANDATORY_KEYS: [&str; 12] = [
    "Format",
    "Source of Data",
    "Station Name",
    "IAGA Code",
    "Geodetic Latitude",
    "Geodetic Longitude",
    "Elevation",
    "Reported",
    "Sensor Orientation",
    "Digital Sampling",
    "Data Interval Type",
    "Data Type",
];

/// A parsed IAGA-2002 file.
#[derive(Debug, Clone, PartialEq)]
pub struct IagaFile {
    /// Header `(label, value)` pairs, trimmed, in file order.
    pub header: Vec<(String, String)>,
    /// Comment lines (text after ` # `, trimmed at the right; further indentation kept).
    pub comments: Vec<String>,
    /// Station code from the column header.
    pub station: String,
    /// The four element names of the columns (`H`, `D`, `Z`, `F`, `NUL`, …).
    pub elements: [String; 4],
    /// Sample times (ns since the epoch).
    pub times_ns: Vec<i64>,
    /// The four columns per row; NaN for 99999 and 88888.
    pub values: Vec<[f64; 4]>,
}

fn is_fill(v: f64) -> bool {
    v >= MISSING - 0.005 || v == NOT_RECORDED
}

impl IagaFile {
    /// The value of a header key (case-insensitive), trimmed.
    pub fn header_value(&self, key: &str) -> Option<&str> {
        self.header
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
                } else if line.starts_with("DATE") {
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
            let (t_ns, row) = parse_data_line(line, number)?;
            if let Some(&last) = times_ns.last() {
                if t_ns <= last {
                    return Err(FormatError::at(
                        number,
                        Some("TIME"),
                        format!(
                            "time {} does not increase (previous {})",
                            time::Iso(t_ns),
                            time::Iso(last)
                        ),
                    ));
                }
            }
            times_ns.push(t_ns);
            values.push(row);
        }
        let Some((station, elements)) = columns else {
            return Err(FormatError::at(
                0,
                Some("DATE"),
                "no column header line (DATE TIME DOY …) found",
            ));
        };
        let file = IagaFile {
            header,
            comments,
            station,
            elements,
            times_ns,
            values,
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
        if steps.is_empty() {
            return None;
        }
        let middle = steps.len() / 2;
        Some(*steps.select_nth_unstable(middle).1)
    }

    /// Converts the rows to variometer samples (see [`VectorFrame`]).
    pub fn to_variometer_samples(&self) -> (Vec<VariometerSample>, VectorFrame) {
        let frame = VectorFrame::from_elements(&self.elements);
        let samples = self
            .times_ns
            .iter()
            .zip(&self.values)
            .map(|(t_ns, row)| VariometerSample {
                t_ns: *t_ns,
                uvw: frame.uvw(row),
                f: frame.f(row),
                temperature_c: f64::NAN,
            })
            .collect();
        (samples, frame)
    }
}

fn parse_column_header(line: &str, number: usize) -> Result<(String, [String; 4]), FormatError> {
    let labels: Vec<&str> = line
        .trim_end()
        .trim_end_matches('|')
        .split_whitespace()
        .collect();
    match labels.as_slice() {
        ["DATE", "TIME", "DOY", a, b, c, d] => {
            let station: String = a.chars().take(3).collect();
            let element = |label: &str| -> Result<String, FormatError> {
                label
                    .strip_prefix(station.as_str())
                    .filter(|e| !e.is_empty())
                    .map(str::to_string)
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

fn parse_data_line(line: &str, number: usize) -> Result<(i64, [f64; 4]), FormatError> {
    if line.len() < 27 || !line.is_char_boundary(23) {
        return Err(FormatError::at(
            number,
            None,
            format!("data line too short: {line:?}"),
        ));
    }
    let t_ns = time::parse_iso(&line[..23])
        .map_err(|e| FormatError::at(number, Some("DATE/TIME"), e.to_string()))?;
    let mut fields = line[23..].split_whitespace();
    let doy = fields
        .next()
        .ok_or_else(|| FormatError::at(number, Some("DOY"), "missing day of year"))?;
    let c = Civil::from_nanos(t_ns);
    let expected_doy = time::day_of_year(c.year, c.month, c.day);
    match doy.parse::<u32>() {
        Ok(d)
            if d == expected_doy
                || (line[11..19] == *"23:59:60" && d + 1 == expected_doy)
                || (d == 366 && expected_doy == 1) => {}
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
    Ok((t_ns, row))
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

    /// F of a row (NaN unless the fourth column is F).
    pub fn f(self, row: &[f64; 4]) -> f64 {
        row[3]
    }
}

/// What the writer needs besides the rows.
#[derive(Debug, Clone, PartialEq)]
pub struct IagaHeader {
    /// Header `(label, value)` pairs, written in this order (mandatory keys first).
    pub fields: Vec<(String, String)>,
    /// Comment lines.
    pub comments: Vec<String>,
    /// Station code (three letters or more).
    pub station: String,
    /// The four element names.
    pub elements: [String; 4],
}

/// Writes one header line: label from column 2, value from column 25, `|` in column 70.
fn header_line(out: &mut String, label: &str, value: &str) {
    let _ = write!(out, " {label:<22} {value:<45.45}|");
    out.push('\n');
}

/// Writes a whole file with LF line ends. `fills[c]` is written for NaN in column c
/// (99999.00 for missing, 88888.00 for not recorded).
pub fn write(
    header: &IagaHeader,
    times_ns: &[i64],
    values: &[[f64; 4]],
    fills: [f64; 4],
) -> String {
    let mut out = String::with_capacity(80 * (times_ns.len() + 30));
    for (label, value) in &header.fields {
        header_line(&mut out, label, value);
    }
    for comment in &header.comments {
        let _ = write!(out, " # {comment:<66.66}|");
        out.push('\n');
    }
    let mut columns = String::from("DATE       TIME         DOY     ");
    for (i, e) in header.elements.iter().enumerate() {
        let label = format!("{}{}", header.station, e);
        if i < 3 {
            let _ = write!(columns, "{label:<10}");
        } else {
            let _ = write!(columns, "{label:<7}|");
        }
    }
    out.push_str(&columns);
    out.push('\n');
    for (t_ns, row) in times_ns.iter().zip(values) {
        write_data_line(&mut out, *t_ns, row, &fills);
    }
    out
}

/// Appends one data line.
pub fn write_data_line(out: &mut String, t_ns: i64, row: &[f64; 4], fills: &[f64; 4]) {
    let c = Civil::from_nanos(t_ns);
    let millis = c.nanos / 1_000_000;
    let _ = write!(
        out,
        "{:04}-{:02}-{:02} {:02}:{:02}:{:02}.{:03} {:03}   ",
        c.year,
        c.month,
        c.day,
        c.hour,
        c.minute,
        c.second,
        millis,
        time::day_of_year(c.year, c.month, c.day)
    );
    for (v, fill) in row.iter().zip(fills) {
        let v = if v.is_finite() { *v } else { *fill };
        let _ = write!(out, "{v:10.2}");
    }
    out.push('\n');
}

/// Splits times (in increasing order) into UTC days: `(day start, index range)` per day.
pub fn utc_days(times_ns: &[i64]) -> Vec<(i64, std::ops::Range<usize>)> {
    let mut days = Vec::new();
    let mut start = 0;
    while start < times_ns.len() {
        let day = times_ns[start].div_euclid(NANOS_PER_DAY);
        let end = start
            + times_ns[start..]
                .iter()
                .position(|t| t.div_euclid(NANOS_PER_DAY) != day)
                .unwrap_or(times_ns.len() - start);
        days.push((day * NANOS_PER_DAY, start..end));
        start = end;
    }
    days
}

/// The file name of a daily file: `<code lower-case><yyyymmdd><type letter><sec|min>.<sec|min>`.
pub fn daily_file_name(
    station: &str,
    day_start_ns: i64,
    type_letter: char,
    interval_ns: i64,
) -> String {
    let c = Civil::from_nanos(day_start_ns);
    let kind = if interval_ns >= 60 * NANOS_PER_SECOND {
        "min"
    } else {
        "sec"
    };
    format!(
        "{}{:04}{:02}{:02}{type_letter}{kind}.{kind}",
        station.to_ascii_lowercase(),
        c.year,
        c.month,
        c.day
    )
}

/// The `Digital Sampling` text for a sampling interval, as the files in the wild write it
/// (`1 second`, `0.01 second`, `60 second`).
pub fn sampling_text(interval_ns: i64) -> String {
    format!("{} second", interval_ns as f64 / NANOS_PER_SECOND as f64)
}

/// The `Data Interval Type` text for an interval (`1-second`, `1-minute`, `10-second`).
pub fn interval_text(interval_ns: i64) -> String {
    let seconds = interval_ns as f64 / NANOS_PER_SECOND as f64;
    if interval_ns % (60 * NANOS_PER_SECOND) == 0 {
        format!("{}-minute", interval_ns / (60 * NANOS_PER_SECOND))
    } else {
        format!("{seconds}-second")
    }
}
