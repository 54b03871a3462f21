//! IAGA-2002: fixed 70-column lines. Header lines have a space in column 1, the label from
//! column 2, the value from column 25 and `|` in column 70; comment lines start ` #`; the
//! column header starts `DATE`; data lines are `YYYY-MM-DD hh:mm:ss.sss DDD` and four values.
//! 99999.00 marks a missing value and 88888.00 one not recorded; both read as NaN.
//!
//! The reader accepts LF and CRLF, keys and the column header in any case, free-text
//! `Digital Sampling`, any `Data Type`, trailing spaces, and records as loggers write them: a
//! duplicated time keeps its first row, a row back in time is dropped, and a leap second
//! (`23:59:60` on 30 June or 31 December, with that day's DOY) is dropped, and so is a last
//! line cut short, each listed in [`IagaFile::skipped`]. The fourth element is read by its letter ([`ScalarColumn`]).

use crate::error::FormatError;
use crate::rows::{SkipReason, SkippedRow, TimeOrder};
use geomag_messages::time::{self, Civil, Reading, NANOS_PER_DAY, NANOS_PER_SECOND};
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
enum DataLine {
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
            header,
            comments,
            station,
            elements,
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
        ScalarColumn::from_element(&self.elements[3])
    }

    /// Converts the rows to variometer samples (see [`VectorFrame`] and [`ScalarColumn`]).
    pub fn to_variometer_samples(&self) -> (Vec<VariometerSample>, VectorFrame) {
        let frame = VectorFrame::from_elements(&self.elements);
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

/// A growing IAGA-2002 file read as its logger writes it: each call takes the bytes appended
/// since the last one and returns the samples of the lines they complete. A partial last line
/// waits for its newline; a complete line that does not parse is returned as an error beside
/// the samples (the file goes on).
#[derive(Debug, Default)]
pub struct Tail {
    lines_so_far: crate::text::CompleteLines,
    /// Lines read so far.
    lines: usize,
    /// The header lines up to the column header.
    header: String,
    /// Known once the column header is read.
    columns: Option<TailColumns>,
}

#[derive(Debug)]
struct TailColumns {
    frame: VectorFrame,
    scalar: ScalarColumn,
    code: String,
}

impl Tail {
    /// A tail at the start of a file.
    pub fn new() -> Tail {
        Tail::default()
    }

    /// The station code (the `IAGA Code` header, else the columns'), once the header is read.
    pub fn station(&self) -> Option<&str> {
        self.columns.as_ref().map(|c| c.code.as_str())
    }

    /// Takes appended bytes; returns the samples of the lines completed and the errors of the
    /// complete lines that did not parse.
    ///
    /// # Errors
    /// The header (everything before the first data line) is not IAGA-2002.
    pub fn push(
        &mut self,
        appended: &[u8],
    ) -> Result<(Vec<VariometerSample>, Vec<FormatError>), FormatError> {
        let text = self.lines_so_far.push(appended);
        let mut samples = Vec::new();
        let mut errors = Vec::new();
        for raw in text.split_terminator('\n') {
            self.lines += 1;
            let line = raw.strip_suffix('\r').unwrap_or(raw);
            let Some(columns) = &self.columns else {
                self.header.push_str(line);
                self.header.push('\n');
                if line
                    .get(..4)
                    .is_some_and(|w| w.eq_ignore_ascii_case("DATE"))
                {
                    let file = IagaFile::parse(&self.header)?;
                    let code = file
                        .header_value("IAGA Code")
                        .map(str::to_ascii_uppercase)
                        .filter(|c| !c.is_empty())
                        .unwrap_or_else(|| file.station.clone());
                    self.columns = Some(TailColumns {
                        frame: VectorFrame::from_elements(&file.elements),
                        scalar: file.scalar(),
                        code,
                    });
                }
                continue;
            };
            if line.trim().is_empty() {
                continue;
            }
            match parse_data_line(line, self.lines) {
                Ok(DataLine::Sample(t_ns, row)) => samples.push(VariometerSample {
                    t_ns,
                    uvw: columns.frame.uvw(&row),
                    f: columns.scalar.f(&row),
                    temperature_c: f64::NAN,
                    temperature_electronics_c: f64::NAN,
                }),
                Ok(DataLine::LeapSecond(_)) => {}
                Err(e) => errors.push(e),
            }
        }
        Ok((samples, errors))
    }
}

fn parse_column_header(line: &str, number: usize) -> Result<(String, [String; 4]), FormatError> {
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

fn parse_data_line(line: &str, number: usize) -> Result<DataLine, FormatError> {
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

impl IagaHeader {
    /// The same header with `Publication Date YYYY-MM-DD` (the optional 13th header line of
    /// the manual, after `Data Type`), replacing one already there.
    pub fn with_publication_date(&self, t_ns: i64) -> IagaHeader {
        let c = Civil::from_nanos(t_ns);
        let date = format!("{:04}-{:02}-{:02}", c.year, c.month, c.day);
        let mut header = self.clone();
        header
            .fields
            .retain(|(k, _)| !k.eq_ignore_ascii_case("Publication Date"));
        let at = header
            .fields
            .iter()
            .position(|(k, _)| k.eq_ignore_ascii_case("Data Type"))
            .map_or(header.fields.len(), |k| k + 1);
        header
            .fields
            .insert(at, ("Publication Date".to_string(), date));
        header
    }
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

/// Room for one value written by the fast path: at most 17 bytes (sign, 13 integer digits as
/// |v|·100 may round up to 10¹⁴, point, 2 decimals).
const VALUE_FIELD: usize = 20;

/// Bytes of a data line when every field takes the fast path: 30 for the date, time and day
/// of year, one field per value, the line end.
const LINE_BUFFER: usize = 30 + 4 * VALUE_FIELD + 1;

/// Appends one data line.
///
/// The digits are written straight into a stack buffer, which is appended once: the `fmt`
/// machinery (`{:04}`, `{:10.2}`) took most of the time of writing a 1 Hz day. The output is
/// byte for byte what `write!` with those formats gives; a year outside 0–9999 and a value the
/// fast path cannot round with certainty (see [`value_10_2`]) go through `write!` itself.
pub fn write_data_line(out: &mut String, t_ns: i64, row: &[f64; 4], fills: &[f64; 4]) {
    let mut line = [b' '; LINE_BUFFER];
    let mut len = 0;
    let c = Civil::from_nanos(t_ns);
    // Always so for i64 nanoseconds (1677 to 2262); `{:04}` pads a shorter year and writes a
    // negative one as `-001`, which the fast path does not attempt.
    if (0..=9999).contains(&c.year) {
        date_time(&mut line, &c);
        len = 30;
    } else {
        let _ = write!(
            out,
            "{:04}-{:02}-{:02} {:02}:{:02}:{:02}.{:03} {:03}   ",
            c.year,
            c.month,
            c.day,
            c.hour,
            c.minute,
            c.second,
            c.nanos / 1_000_000,
            time::day_of_year(c.year, c.month, c.day)
        );
    }
    for (v, fill) in row.iter().zip(fills) {
        let v = if v.is_finite() { *v } else { *fill };
        let field: &mut [u8; VALUE_FIELD] = (&mut line[len..len + VALUE_FIELD])
            .try_into()
            .expect("a whole field");
        match value_10_2(field, v) {
            Some(n) => len += n,
            None => {
                out.push_str(ascii(&line[..len]));
                len = 0;
                let _ = write!(out, "{v:10.2}");
            }
        }
    }
    line[len] = b'\n';
    out.push_str(ascii(&line[..=len]));
}

/// The bytes written by the fast paths, which are ASCII.
fn ascii(bytes: &[u8]) -> &str {
    std::str::from_utf8(bytes).expect("data line bytes are ASCII")
}

/// Writes `YYYY-MM-DD hh:mm:ss.sss DDD   ` (30 bytes, a year in 0–9999) into `line[..30]`,
/// as `{:04}-{:02}-{:02} {:02}:{:02}:{:02}.{:03} {:03}   ` does.
fn date_time(line: &mut [u8; LINE_BUFFER], c: &Civil) {
    fn digits<const N: usize>(slot: &mut [u8], mut value: u32) {
        for byte in slot[..N].iter_mut().rev() {
            *byte = b'0' + (value % 10) as u8;
            value /= 10;
        }
    }
    let year = c.year as u32;
    digits::<4>(&mut line[0..], year);
    line[4] = b'-';
    digits::<2>(&mut line[5..], c.month);
    line[7] = b'-';
    digits::<2>(&mut line[8..], c.day);
    line[10] = b' ';
    digits::<2>(&mut line[11..], c.hour);
    line[13] = b':';
    digits::<2>(&mut line[14..], c.minute);
    line[16] = b':';
    digits::<2>(&mut line[17..], c.second);
    line[19] = b'.';
    digits::<3>(&mut line[20..], c.nanos / 1_000_000);
    line[23] = b' ';
    digits::<3>(&mut line[24..], day_of_year(c));
    line[27..30].fill(b' ');
}

/// Day of the year of a broken-down time, equal to [`time::day_of_year`] without its two
/// calls of `days_from_civil`.
fn day_of_year(c: &Civil) -> u32 {
    const BEFORE_MONTH: [u32; 12] = [0, 31, 59, 90, 120, 151, 181, 212, 243, 273, 304, 334];
    let leap_day = u32::from(c.month > 2 && time::is_leap_year(c.year));
    BEFORE_MONTH[(c.month - 1) as usize] + c.day + leap_day
}

/// Writes `v` as `{:10.2}` would into `field`, returning the number of bytes, when that can be
/// done without the exact decimal expansion of `v`; `None` otherwise (nothing to use).
///
/// `{:.2}` rounds the exact binary value of `v` to two decimals (ties to even, which only
/// odd multiples of 1/8 reach), prints a minus sign for every negative value, -0.0 and values
/// rounding to zero included, and `{:10}` pads with spaces on the left to 10 bytes, never
/// truncating. Here `s = |v| · 100` is rounded by the multiplication by at most half an ulp,
/// less than `s · 2⁻⁵³` (for a subnormal `s`, less than 2⁻¹⁰⁷⁴, far below a half). When the fraction of `s` is further than `s · 10⁻¹⁵` from ½, the
/// exact product lies on the same side of the same half-integer, so both round to the same
/// integer `n`, and `n` printed with a point before its last two digits is the exact answer.
/// Values with `|v| ≥ 10¹²`, non-finite values and near-ties take `None`.
fn value_10_2(field: &mut [u8; VALUE_FIELD], v: f64) -> Option<usize> {
    let a = v.abs();
    // Infinity is not below the bound either.
    if a.is_nan() || a >= 1e12 {
        return None;
    }
    let s = a * 100.0;
    // s < 10¹⁴ < 2⁶³: the conversion truncates, i.e. takes the floor; `s - whole` is exact.
    let whole = s as u64;
    let fraction = s - whole as f64;
    if (fraction - 0.5).abs() <= s * 1e-15 {
        return None;
    }
    let n = whole + u64::from(fraction > 0.5);
    // Bytes of the text: the integer part (at least one digit), the point, two decimals, the
    // sign; at most 13 + 3 + 1 = 17 as n ≤ 10¹⁴.
    let mut integer_digits = 1;
    let mut rest = n / 100;
    while rest >= 10 {
        integer_digits += 1;
        rest /= 10;
    }
    let negative = v.is_sign_negative();
    let width = (integer_digits + 3 + usize::from(negative)).max(10);
    // Spaces on the left, then the text right-aligned in `width`, written from the right.
    field.fill(b' ');
    let mut n = n;
    let mut at = width;
    for _ in 0..2 {
        at -= 1;
        field[at] = b'0' + (n % 10) as u8;
        n /= 10;
    }
    at -= 1;
    field[at] = b'.';
    for _ in 0..integer_digits {
        at -= 1;
        field[at] = b'0' + (n % 10) as u8;
        n /= 10;
    }
    if negative {
        field[at - 1] = b'-';
    }
    Some(width)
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

/// One UTC day of a record as a regular time series: the grid's times and, for each, the
/// index of the record's sample on it (`None`: missing, written 99999.00 or ImagCDF's fill).
///
/// The grid steps by `interval_ns` over the whole UTC day from 00:00:00, or with `partial`
/// over the span the day's samples cover only. A sample off the grid goes to the nearest grid
/// time within half a step; an interval that does not divide the day keeps the samples as
/// they are.
pub fn day_grid(
    times_ns: &[i64],
    range: std::ops::Range<usize>,
    day_start_ns: i64,
    interval_ns: i64,
    partial: bool,
) -> (Vec<i64>, Vec<Option<usize>>) {
    let day = &times_ns[range.clone()];
    if interval_ns <= 0 || NANOS_PER_DAY % interval_ns != 0 || day.is_empty() {
        return (day.to_vec(), range.map(Some).collect());
    }
    let slot = |t: i64| (t - day_start_ns + interval_ns / 2).div_euclid(interval_ns);
    let slots = NANOS_PER_DAY / interval_ns;
    let (first, last) = if partial {
        (
            slot(day[0]).clamp(0, slots - 1),
            slot(*day.last().expect("not empty")).clamp(0, slots - 1),
        )
    } else {
        (0, slots - 1)
    };
    let times: Vec<i64> = (first..=last)
        .map(|k| day_start_ns + k * interval_ns)
        .collect();
    let mut on = vec![None; times.len()];
    for (i, t) in day.iter().enumerate() {
        let k = slot(*t);
        if (first..=last).contains(&k) {
            let cell = &mut on[(k - first) as usize];
            if cell.is_none() {
                *cell = Some(range.start + i);
            }
        }
    }
    (times, on)
}

/// The header comments of a file that covers part of its day, as the manual writes them:
/// `Start Time hh:mm:ss` and `Duration-in-seconds sssss`.
pub fn partial_day_comments(times_ns: &[i64], interval_ns: i64) -> Vec<String> {
    let (Some(first), Some(last)) = (times_ns.first(), times_ns.last()) else {
        return Vec::new();
    };
    let c = Civil::from_nanos(*first);
    let seconds = (last - first + interval_ns) / NANOS_PER_SECOND;
    vec![
        format!("Start Time {:02}:{:02}:{:02}", c.hour, c.minute, c.second),
        format!("Duration-in-seconds {seconds}"),
    ]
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

/// The manual's name of a part-day file: `<code><yyyymmddhhMM[ss]><type><min|sec>.<min|sec>`
/// (seconds for second data only).
pub fn fragment_file_name(
    station: &str,
    start_ns: i64,
    type_letter: char,
    interval_ns: i64,
) -> String {
    let c = Civil::from_nanos(start_ns);
    let (kind, seconds) = if interval_ns >= 60 * NANOS_PER_SECOND {
        ("min", String::new())
    } else {
        ("sec", format!("{:02}", c.second))
    };
    format!(
        "{}{:04}{:02}{:02}{:02}{:02}{seconds}{type_letter}{kind}.{kind}",
        station.to_ascii_lowercase(),
        c.year,
        c.month,
        c.day,
        c.hour,
        c.minute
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tail_publishes_complete_lines_only() {
        let text = std::fs::read_to_string(format!(
            "{}/../../../shared/data/magpy/example5.sec",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap();
        let whole = IagaFile::parse(&text).unwrap();
        let (expected, _) = whole.to_variometer_samples();
        // Fed in odd-sized pieces, a line cut anywhere: the same samples, none half.
        let mut tail = Tail::new();
        let mut got = Vec::new();
        for piece in text.as_bytes()[..200_000].chunks(997) {
            let (samples, errors) = tail.push(piece).unwrap();
            assert!(errors.is_empty());
            got.extend(samples);
        }
        let n = got.len();
        assert!(n > 100);
        for (a, b) in got.iter().zip(&expected[..n]) {
            assert_eq!(a.t_ns, b.t_ns);
            assert_eq!(a.uvw.map(f64::to_bits), b.uvw.map(f64::to_bits));
        }
        assert_eq!(tail.station(), Some("WIC"));
        // The rest of a cut line completes it.
        let at = 200_000 + text[200_000..].find('\n').unwrap() + 1;
        let (samples, _) = tail.push(&text.as_bytes()[200_000..at]).unwrap();
        assert_eq!(samples.len(), 1);
        assert_eq!(samples[0].t_ns, expected[n].t_ns);
    }

    /// The data-line writer as it was before the fast paths: the reference the output must
    /// equal byte for byte.
    fn reference_write_data_line(out: &mut String, t_ns: i64, row: &[f64; 4], fills: &[f64; 4]) {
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

    /// Deterministic pseudo-random numbers (xorshift64*).
    struct XorShift(u64);

    impl XorShift {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }

        /// Uniform in [0, 1).
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// The fast path's text for `v`, if it takes `v`.
    fn fast(v: f64) -> Option<String> {
        let mut field = [0u8; VALUE_FIELD];
        value_10_2(&mut field, v).map(|n| ascii(&field[..n]).to_string())
    }

    /// Checks the fast path against `{:10.2}`; whether it took `v`.
    fn check_value(v: f64) -> bool {
        let fast = fast(v);
        if let Some(text) = &fast {
            assert_eq!(*text, format!("{v:10.2}"), "{v:e} ({:#018x})", v.to_bits());
        }
        fast.is_some()
    }

    /// Checks a whole line with `v` in it against the reference, and the fast path.
    fn check_line(v: f64) -> bool {
        let row = [v, -v, 1.0, v];
        let (mut ours, mut theirs) = (String::new(), String::new());
        write_data_line(&mut ours, 1_600_000_000_000_000_000, &row, &[MISSING; 4]);
        reference_write_data_line(&mut theirs, 1_600_000_000_000_000_000, &row, &[MISSING; 4]);
        assert_eq!(ours, theirs, "{v:e}");
        check_value(v)
    }

    /// [`check_line`] for one value in 16, [`check_value`] for the others.
    fn check(i: usize, v: f64) -> bool {
        if i.is_multiple_of(16) {
            check_line(v)
        } else {
            check_value(v)
        }
    }

    #[test]
    fn values_match_the_fmt_machinery() {
        let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
        let mut fast_taken = 0;
        let count = 400_000;
        for i in 0..count {
            // Magnitudes 1e-4 to 1e12, log-uniform, both signs.
            let v = 10f64.powf(-4.0 + 16.0 * rng.unit());
            let v = if i % 2 == 0 { v } else { -v };
            if check(i, v) {
                fast_taken += 1;
            }
        }
        // Near-ties are rare: nearly every value takes the fast path.
        assert!(fast_taken > count * 99 / 100, "{fast_taken} of {count}");

        // Values with two decimals as files carry them (and their neighbours in binary), which
        // are never ties but sit close to the half-cent boundaries when computed.
        for i in 0..200_000 {
            let cents = (rng.next() % 20_000_000) as i64 - 10_000_000;
            let v = cents as f64 / 100.0;
            assert!(check(i, v), "{v} should take the fast path");
            check(i + 1, f64::from_bits(v.to_bits() + 1));
            check(i + 2, f64::from_bits(v.to_bits().wrapping_sub(1)));
            // Half-cents: v ± 0.005, most of them not exact ties in binary.
            let half = (2 * cents + if i % 2 == 0 { 1 } else { -1 }) as f64 / 200.0;
            check(i + 3, half);
            check(i + 4, f64::from_bits(half.to_bits() + 1));
            check(i + 5, f64::from_bits(half.to_bits().wrapping_sub(1)));
        }

        // Random bit patterns: every exponent, subnormals, NaNs and infinities (a line writes
        // the fill for those; the fast path must refuse them).
        for i in 0..200_000 {
            check(i, f64::from_bits(rng.next()));
        }
    }

    #[test]
    fn edge_values_match_the_fmt_machinery() {
        let edges = [
            0.125,
            0.375,
            0.625,
            0.875,
            2.675,
            1.005,
            1.015,
            1.025,
            0.005,
            0.015,
            0.045,
            -0.005,
            -0.004,
            -0.001,
            -0.0,
            0.0,
            0.5,
            1.5,
            2.5,
            -2.5,
            99999.0,
            88888.0,
            99998.995,
            9999999.99,
            9999999.995,
            -999999.995,
            10000000.0,
            12345678.9,
            -1234567.891,
            999_999_999_999.99,
            999_999_999_999.995,
            1e12,
            -1e12,
            f64::from_bits(1e12f64.to_bits() - 1),
            -f64::from_bits(1e12f64.to_bits() - 1),
            f64::from_bits(1e11f64.to_bits() - 1),
            -f64::from_bits(1e11f64.to_bits() - 1),
            1e15 + 0.5,
            4503599627370495.5,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324,
            -5e-324,
            1e-310,
            f64::EPSILON,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for v in edges {
            check_line(v);
        }
        // What the fast path says on the cases the formatting is subtle about.
        assert_eq!(fast(-0.0).as_deref(), Some("     -0.00"));
        assert_eq!(fast(-0.004).as_deref(), Some("     -0.00"));
        assert_eq!(fast(-5e-324).as_deref(), Some("     -0.00"));
        // -0.005 is a little beyond -0.005 in binary and `{:.2}` gives -0.01, but |v|·100
        // rounds to exactly 0.5: `write!` has to decide.
        assert_eq!(format!("{:10.2}", -0.005), "     -0.01");
        assert_eq!(fast(-0.005), None);
        assert_eq!(fast(12345678.9).as_deref(), Some("12345678.90"));
        assert_eq!(fast(-1234567.891).as_deref(), Some("-1234567.89"));
        assert_eq!(fast(99999.0).as_deref(), Some("  99999.00"));
        // The widest: just below the bound, |v|·100 rounds up to 10¹⁴.
        let below = -f64::from_bits(1e12f64.to_bits() - 1);
        assert_eq!(fast(below).as_deref(), Some("-1000000000000.00"));
        // Exact ties (odd multiples of 1/8) and near-ties go to `write!`, which rounds ties to
        // even: 0.125 gives 0.12, 0.375 gives 0.38.
        for tie in [0.125, 0.375, -0.625, 2.675, 1.005, 9999999.995] {
            assert_eq!(fast(tie), None, "{tie}");
        }
        assert_eq!(format!("{:10.2}", 0.125), "      0.12");
        assert_eq!(format!("{:10.2}", 0.375), "      0.38");
        for big in [1e12, f64::MAX, f64::NAN, f64::INFINITY] {
            assert_eq!(fast(big), None, "{big}");
        }
    }

    #[test]
    fn fills_replace_non_finite_values_as_before() {
        let fills = [MISSING, NOT_RECORDED, f64::NAN, f64::INFINITY];
        for row in [
            [f64::NAN; 4],
            [f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 1.0],
            [21027.32, 16.56, 43859.29, f64::NAN],
        ] {
            let (mut ours, mut theirs) = (String::new(), String::new());
            write_data_line(&mut ours, 0, &row, &fills);
            reference_write_data_line(&mut theirs, 0, &row, &fills);
            assert_eq!(ours, theirs);
        }
    }

    #[test]
    fn date_and_time_match_the_fmt_machinery() {
        let row = [21027.32, 16.56, 43859.29, 88888.0];
        let check = |t_ns: i64| {
            let (mut ours, mut theirs) = (String::new(), String::new());
            write_data_line(&mut ours, t_ns, &row, &[MISSING; 4]);
            reference_write_data_line(&mut theirs, t_ns, &row, &[MISSING; 4]);
            assert_eq!(ours, theirs, "{t_ns}");
        };
        // Every whole day that i64 nanoseconds reach (1677-09-22 to 2262-04-10: leap years,
        // 1700, 1800, 1900, 2100, 2200 not leap, 2000 leap, day 366, before and after 1970),
        // at its first and last nanosecond and a pseudo-random time of day with millisecond
        // and sub-millisecond fractions.
        let mut rng = XorShift(12345);
        let first = i64::MIN.div_euclid(NANOS_PER_DAY) + 1;
        let last = i64::MAX.div_euclid(NANOS_PER_DAY) - 1;
        assert_eq!(Civil::from_nanos(first * NANOS_PER_DAY).year, 1677);
        assert_eq!(Civil::from_nanos(last * NANOS_PER_DAY).year, 2262);
        for day in first..=last {
            let start = day * NANOS_PER_DAY;
            check(start);
            check(start + NANOS_PER_DAY - 1);
            check(start + (rng.next() % NANOS_PER_DAY as u64) as i64);
        }
        let last_of_2020 = time::days_from_civil(2020, 12, 31) * NANOS_PER_DAY;
        let mut line = String::new();
        write_data_line(&mut line, last_of_2020 + 1_500_000, &row, &[MISSING; 4]);
        assert!(line.starts_with("2020-12-31 00:00:00.001 366   "), "{line}");
        // Instants over the whole range, and its ends.
        for _ in 0..200_000 {
            check(rng.next() as i64);
        }
        for t_ns in [i64::MIN, i64::MAX, -1, 0, 1, -NANOS_PER_DAY] {
            check(t_ns);
        }
        // Day of year against the calendar's own, over years i64 nanoseconds do not reach too.
        for year in -401..10_001 {
            let february = if time::is_leap_year(year) { 29 } else { 28 };
            let lengths = [31, february, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31];
            for (month, length) in (1..=12).zip(lengths) {
                for day in 1..=length {
                    let c = Civil {
                        year,
                        month,
                        day,
                        hour: 0,
                        minute: 0,
                        second: 0,
                        nanos: 0,
                    };
                    assert_eq!(
                        day_of_year(&c),
                        time::day_of_year(year, month, day),
                        "{c:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_shared_1hz_day_is_written_as_before() {
        let path = format!(
            "{}/../../../shared/data/magpy/example5.sec",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let file = IagaFile::parse(&text).unwrap();
        assert_eq!(file.times_ns.len(), 86_400);
        let header = IagaHeader {
            fields: file.header.clone(),
            comments: file.comments.clone(),
            station: file.station.clone(),
            elements: file.elements.clone(),
        };
        for fills in [[MISSING; 4], [MISSING, MISSING, MISSING, NOT_RECORDED]] {
            let written = write(&header, &file.times_ns, &file.values, fills);
            let mut expected = write(&header, &[], &[], fills);
            for (t_ns, row) in file.times_ns.iter().zip(&file.values) {
                reference_write_data_line(&mut expected, *t_ns, row, &fills);
            }
            assert!(
                written == expected,
                "the written day differs from the reference"
            );
        }
        // And the values a correction computes: the day's rows scaled and shifted.
        let mut ours = String::new();
        let mut theirs = String::new();
        for (t_ns, row) in file.times_ns.iter().zip(&file.values) {
            let computed = row.map(|v| v * 1.000_137 - 17.372_905_1);
            write_data_line(&mut ours, *t_ns, &computed, &[MISSING; 4]);
            reference_write_data_line(&mut theirs, *t_ns, &computed, &[MISSING; 4]);
        }
        assert!(ours == theirs, "computed values are written differently");
    }
}
