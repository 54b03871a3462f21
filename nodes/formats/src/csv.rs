//! The two CSV inputs (docs/guide.md, "Input files"), read and written with the `csv` crate.
//!
//! - **Variometer CSV**: `time,u,v,w` with optional `f`, `temperature` (sensor, °C),
//!   `temperature_electronics` (°C); empty, `NaN`, 99999 or
//!   88888 = missing.
//! - **Spot CSV**: `time`, then `x,y,z` (nT) or `d,i,f` (degrees, nT); optional `f`,
//!   `sigma_x`, `sigma_y`, `sigma_z` (nT), `instrument`, `pier`. When both x,y,z and d,i,f are
//!   present, x,y,z are used and d,i,f checked against them.
//! - **Event CSV** (operator events, `run --events`): `time,kind` with optional `components`
//!   (`x`, `y`, `z` in any combination, or `all`; empty is all) and `note`; kind `jump`,
//!   `relevel` or `replace`. Every row must parse: an error names its line and field.
//!
//! As spreadsheets and observers write them: a line whose first non-blank character is `#` is
//! a comment; the first other line is the header, whose names are matched in any case; the
//! delimiter is `,`, or `;` or a tab when the header uses that; fields may be quoted and
//! padded with spaces; a number may have a decimal comma (`21027,5`, quoted in a
//! comma-separated file). Times are ISO-8601 UTC. Rows whose time repeats or goes back, and
//! leap seconds, are dropped and listed ([`crate::rows`]); so are spots with a fill value
//! (99999, 88888) in a column they need, and spots that cannot be a field measurement
//! ([`AbsoluteSpot::implausibility`]).

use crate::error::FormatError;
use crate::rows::{SkipReason, SkippedRow, TimeOrder};
use geomag_messages::time::{self, Reading};
use geomag_messages::{parse_components, AbsoluteSpot, EventKind, OperatorEvent, VariometerSample};

/// Spots whose x,y,z and d,i,f disagree by more than this (nT) are reported.
pub const DIF_TOLERANCE_NT: f64 = 0.1;

/// A CSV file's rows as text fields, with the line each starts on, read by the rules of this
/// module (delimiter, quotes, comments, padding); every row has the header's number of fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Table {
    /// The header's names.
    pub header: Vec<String>,
    /// The header's line (1-based).
    pub header_line: usize,
    /// `(line, fields)` per row.
    pub rows: Vec<(usize, Vec<String>)>,
    /// The line of a last row cut short (no line end, fields missing), which is not in `rows`.
    pub truncated: Option<usize>,
}

/// Reads a CSV file into a [`Table`] (for the program's own output files that other commands
/// read back, such as `baselines.csv`).
///
/// # Errors
/// [`FormatError`] for an empty file, malformed CSV or a row whose field count differs from
/// the header's.
pub fn read_table(text: &str) -> Result<Table, FormatError> {
    split(text)
}

/// The delimiter of a header line: `;` or a tab when the line uses it and no comma.
fn delimiter(header_line: &str) -> u8 {
    if header_line.contains(',') {
        b','
    } else if header_line.contains(';') {
        b';'
    } else if header_line.contains('\t') {
        b'\t'
    } else {
        b','
    }
}

fn split(text: &str) -> Result<Table, FormatError> {
    // Comment lines become empty lines, which the CSV reader skips: line numbers stay those of
    // the file.
    let is_comment = |line: &str| line.trim_start().starts_with('#');
    let uncommented: String = text
        .split_inclusive('\n')
        .map(|line| if is_comment(line) { "\n" } else { line })
        .collect();
    let header_text = uncommented
        .lines()
        .find(|line| !line.trim().is_empty())
        .ok_or_else(|| FormatError::at(0, None, "empty file: no header line"))?;
    let mut reader = ::csv::ReaderBuilder::new()
        .delimiter(delimiter(header_text))
        .has_headers(false)
        .flexible(true)
        .trim(::csv::Trim::All)
        .from_reader(uncommented.as_bytes());
    // The line a record starts on, counted here: the reader places a record after blank lines
    // at the first of them.
    let bytes = uncommented.as_bytes();
    let line_starts: Vec<usize> = std::iter::once(0)
        .chain(uncommented.match_indices('\n').map(|(i, _)| i + 1))
        .collect();
    let line_of = |position: Option<&::csv::Position>| {
        position.map_or(0, |p| {
            let mut at = p.byte() as usize;
            while bytes.get(at).is_some_and(|b| *b == b'\n' || *b == b'\r') {
                at += 1;
            }
            line_starts.partition_point(|start| *start <= at)
        })
    };
    let last_line = (!text.ends_with('\n')).then_some(line_starts.len());
    let mut header: Option<(usize, Vec<String>)> = None;
    let mut rows = Vec::new();
    let mut truncated = None;
    for record in reader.records() {
        let record = record
            .map_err(|e| FormatError::at(line_of(e.position()), None, format!("not CSV: {e}")))?;
        let line = line_of(record.position());
        let fields: Vec<String> = record.iter().map(str::to_string).collect();
        // A line of spaces only is a record of one empty field.
        if fields.iter().all(String::is_empty) {
            continue;
        }
        match &header {
            None => header = Some((line, fields)),
            Some((_, names)) => {
                if fields.len() < names.len() && Some(line) == last_line {
                    truncated = Some(line);
                    continue;
                }
                if fields.len() != names.len() {
                    return Err(FormatError::at(
                        line,
                        None,
                        format!(
                            "{} fields where the header has {}",
                            fields.len(),
                            names.len()
                        ),
                    ));
                }
                rows.push((line, fields));
            }
        }
    }
    let (header_line, header) =
        header.ok_or_else(|| FormatError::at(0, None, "empty file: no header line"))?;
    Ok(Table {
        header,
        header_line,
        rows,
        truncated,
    })
}

impl Table {
    /// The index of a column, its name matched in any case.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.header
            .iter()
            .position(|h| h.eq_ignore_ascii_case(name))
    }

    /// The indexes of `names`, in their order; `None` when one is missing.
    pub fn columns<S: AsRef<str>>(&self, names: &[S]) -> Option<Vec<usize>> {
        names.iter().map(|n| self.column(n.as_ref())).collect()
    }
    fn require(&self, name: &str) -> Result<usize, FormatError> {
        self.column(name).ok_or_else(|| {
            FormatError::at(
                self.header_line,
                Some(name),
                format!(
                    "required column {name:?} is missing (header: {})",
                    self.header.join(",")
                ),
            )
        })
    }
    fn unknown(&self, known: &[&str]) -> Vec<String> {
        self.header
            .iter()
            .filter(|h| !known.iter().any(|k| k.eq_ignore_ascii_case(h)))
            .cloned()
            .collect()
    }
}

fn parse_time(line: usize, text: &str) -> Result<Reading, FormatError> {
    time::parse_reading(text).map_err(|e| FormatError::at(line, Some("time"), e.to_string()))
}

/// A number as a spreadsheet may write it: a decimal comma is read as a point when the text
/// has one comma and no point.
fn parse_number(line: usize, name: &str, text: &str) -> Result<f64, FormatError> {
    let pointed;
    let text_read = if text.matches(',').count() == 1 && !text.contains('.') {
        pointed = text.replace(',', ".");
        pointed.as_str()
    } else {
        text
    };
    text_read
        .parse()
        .map_err(|_| FormatError::at(line, Some(name), format!("not a number: {text:?}")))
}

/// Whether a value is an IAGA fill: 99999 (missing) or 88888 (not recorded).
fn is_fill(v: f64) -> bool {
    v >= 99999.0 - 0.005 || v == 88888.0
}

/// A value that may be missing: empty, NaN or a fill read as NaN.
fn parse_optional(line: usize, name: &str, text: &str) -> Result<f64, FormatError> {
    if text.is_empty() || text.eq_ignore_ascii_case("nan") {
        return Ok(f64::NAN);
    }
    let v = parse_number(line, name, text)?;
    Ok(if is_fill(v) || !v.is_finite() {
        f64::NAN
    } else {
        v
    })
}

/// A value a spot needs; `Ok(None)` for a fill value (the spot was not measured).
fn parse_required(line: usize, name: &str, text: &str) -> Result<Option<f64>, FormatError> {
    let v = parse_number(line, name, text)?;
    if !v.is_finite() {
        return Err(FormatError::at(
            line,
            Some(name),
            format!("not a finite number: {text:?}"),
        ));
    }
    Ok((!is_fill(v)).then_some(v))
}

/// A parsed file and what the reader noticed along the way (for the log).
#[derive(Debug, Clone, PartialEq)]
pub struct Parsed<T> {
    /// The records.
    pub records: Vec<T>,
    /// Remarks: ignored columns, inconsistent d,i,f.
    pub notes: Vec<String>,
    /// Rows read and not kept, in file order.
    pub skipped: Vec<SkippedRow>,
}

/// A growing variometer CSV read as its logger writes it: each call takes the bytes appended
/// since the last one and returns the samples of the lines they complete (a partial last line
/// waits). A complete line that does not parse is returned as an error beside the samples.
#[derive(Debug, Default)]
pub struct VariometerTail {
    lines_so_far: crate::text::CompleteLines,
    /// The header line, once read.
    header: Option<String>,
}

impl VariometerTail {
    /// A tail at the start of a file.
    pub fn new() -> VariometerTail {
        VariometerTail::default()
    }

    /// Takes appended bytes; the samples of the lines completed, and the errors of those that
    /// did not parse.
    ///
    /// # Errors
    /// The header lacks a column the samples need.
    pub fn push(
        &mut self,
        appended: &[u8],
    ) -> Result<(Vec<VariometerSample>, Vec<FormatError>), FormatError> {
        let text = self.lines_so_far.push(appended);
        let mut samples = Vec::new();
        let mut errors = Vec::new();
        for line in text.lines() {
            let trimmed = line.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let Some(header) = &self.header else {
                // The header alone must name the columns.
                read_variometer(&format!("{line}\n"))?;
                self.header = Some(line.to_string());
                continue;
            };
            match read_variometer(&format!("{header}\n{line}\n")) {
                Ok(parsed) => samples.extend(parsed.records),
                Err(e) => errors.push(e),
            }
        }
        Ok((samples, errors))
    }
}

/// Reads a variometer CSV.
///
/// # Errors
/// [`FormatError`] for a missing column, an unparsable value or time.
pub fn read_variometer(text: &str) -> Result<Parsed<VariometerSample>, FormatError> {
    let table = split(text)?;
    let [t, u, v, w] = ["time", "u", "v", "w"].map(|c| table.require(c));
    let (t, u, v, w) = (t?, u?, v?, w?);
    let f = table.column("f");
    let temperature = table.column("temperature");
    let electronics = table.column("temperature_electronics");
    let mut notes = Vec::new();
    let unknown = table.unknown(&[
        "time",
        "u",
        "v",
        "w",
        "f",
        "temperature",
        "temperature_electronics",
    ]);
    if !unknown.is_empty() {
        notes.push(format!("ignored columns: {}", unknown.join(", ")));
    }
    let mut records = Vec::with_capacity(table.rows.len());
    let mut order = TimeOrder::default();
    for (line, fields) in &table.rows {
        let line = *line;
        let t_ns = match parse_time(line, &fields[t])? {
            Reading::Instant(t_ns) => t_ns,
            Reading::LeapSecond => {
                order.leap_second(line, leap_second_end(&fields[t]));
                continue;
            }
        };
        let uvw = [
            parse_optional(line, "u", &fields[u])?,
            parse_optional(line, "v", &fields[v])?,
            parse_optional(line, "w", &fields[w])?,
        ];
        let f = f
            .map(|c| parse_optional(line, "f", &fields[c]))
            .transpose()?
            .unwrap_or(f64::NAN);
        let temperature_c = temperature
            .map(|c| parse_optional(line, "temperature", &fields[c]))
            .transpose()?
            .unwrap_or(f64::NAN);
        let temperature_electronics_c = electronics
            .map(|c| parse_optional(line, "temperature_electronics", &fields[c]))
            .transpose()?
            .unwrap_or(f64::NAN);
        if order.admit(line, t_ns) {
            records.push(VariometerSample {
                t_ns,
                uvw,
                f,
                temperature_c,
                temperature_electronics_c,
            });
        }
    }
    order.truncated(table.truncated, &records, |r| r.t_ns);
    Ok(Parsed {
        records,
        notes,
        skipped: order.skipped,
    })
}

/// The instant after a leap second `YYYY-MM-DD?23:59:60…`: the next day's start.
fn leap_second_end(text: &str) -> i64 {
    let day = text
        .trim()
        .get(..10)
        .and_then(|d| time::parse_iso(&format!("{d} 00:00")).ok());
    day.map_or(0, |d| d + time::NANOS_PER_DAY)
}

/// X, Y, Z from D, I (degrees) and F (nT).
pub fn xyz_from_dif(d_deg: f64, i_deg: f64, f: f64) -> [f64; 3] {
    let (d, i) = (d_deg.to_radians(), i_deg.to_radians());
    [f * i.cos() * d.cos(), f * i.cos() * d.sin(), f * i.sin()]
}

/// The columns of a spot CSV.
struct SpotColumns {
    time: usize,
    xyz: Option<[usize; 3]>,
    dif: Option<[usize; 3]>,
    f: Option<usize>,
    sigma: Option<[usize; 3]>,
    instrument: Option<usize>,
    pier: Option<usize>,
}

const SPOT_COLUMNS: [&str; 12] = [
    "time",
    "x",
    "y",
    "z",
    "d",
    "i",
    "f",
    "sigma_x",
    "sigma_y",
    "sigma_z",
    "instrument",
    "pier",
];

impl SpotColumns {
    fn of(table: &Table) -> Result<SpotColumns, FormatError> {
        let three = |names: [&str; 3]| match names.map(|n| table.column(n)) {
            [Some(a), Some(b), Some(c)] => Some([a, b, c]),
            _ => None,
        };
        let columns = SpotColumns {
            time: table.require("time")?,
            xyz: three(["x", "y", "z"]),
            dif: three(["d", "i", "f"]),
            f: table.column("f"),
            sigma: three(["sigma_x", "sigma_y", "sigma_z"]),
            instrument: table.column("instrument"),
            pier: table.column("pier"),
        };
        if columns.xyz.is_none() && columns.dif.is_none() {
            return Err(FormatError::at(
                table.header_line,
                Some("x,y,z"),
                format!(
                    "need columns x,y,z or d,i,f (header: {})",
                    table.header.join(",")
                ),
            ));
        }
        let any_sigma = ["sigma_x", "sigma_y", "sigma_z"]
            .iter()
            .any(|n| table.column(n).is_some());
        if any_sigma && columns.sigma.is_none() {
            return Err(FormatError::at(
                table.header_line,
                Some("sigma_x,sigma_y,sigma_z"),
                "give all three sigma columns or none",
            ));
        }
        Ok(columns)
    }
}

/// Three required values, or the name of the first that holds a fill value.
fn required_three(
    line: usize,
    fields: &[String],
    columns: [usize; 3],
    names: [&'static str; 3],
) -> Result<Result<[f64; 3], &'static str>, FormatError> {
    let mut values = [0.0; 3];
    for k in 0..3 {
        match parse_required(line, names[k], &fields[columns[k]])? {
            Some(v) => values[k] = v,
            None => return Ok(Err(names[k])),
        }
    }
    Ok(Ok(values))
}

/// Reads a spot CSV; `station` and `instrument` name the spots unless an `instrument` column
/// does.
///
/// # Errors
/// [`FormatError`] as for [`read_variometer`], and for a sigma that is not positive.
pub fn read_spots(
    text: &str,
    station: &str,
    instrument: &str,
) -> Result<Parsed<AbsoluteSpot>, FormatError> {
    let table = split(text)?;
    let columns = SpotColumns::of(&table)?;
    let mut notes = Vec::new();
    let unknown = table.unknown(&SPOT_COLUMNS);
    if !unknown.is_empty() {
        notes.push(format!("ignored columns: {}", unknown.join(", ")));
    }
    let mut records = Vec::with_capacity(table.rows.len());
    let mut order = TimeOrder::default();
    let mut radian_like = 0;
    for (line, fields) in &table.rows {
        let line = *line;
        let t_ns = match parse_time(line, &fields[columns.time])? {
            Reading::Instant(t_ns) => t_ns,
            Reading::LeapSecond => {
                order.leap_second(line, leap_second_end(&fields[columns.time]));
                continue;
            }
        };
        let dif_values = columns
            .dif
            .map(|c| required_three(line, fields, c, ["d", "i", "f"]))
            .transpose()?;
        let xyz_values = columns
            .xyz
            .map(|c| required_three(line, fields, c, ["x", "y", "z"]))
            .transpose()?;
        let fill = [&xyz_values, &dif_values]
            .into_iter()
            .flatten()
            .find_map(|v| v.err());
        // A fill in d,i,f does not matter when x,y,z are there and complete.
        let fill = match (&xyz_values, fill) {
            (Some(Ok(_)), Some(name)) if !["x", "y", "z"].contains(&name) => None,
            (_, fill) => fill,
        };
        if let Some(column) = fill {
            order.skip(line, t_ns, SkipReason::Fill { column });
            continue;
        }
        let dif_values = dif_values.and_then(Result::ok);
        let xyz = match xyz_values.and_then(Result::ok) {
            Some(values) => {
                if let Some([d, i, f]) = dif_values {
                    let from_dif = xyz_from_dif(d, i, f);
                    let worst = (0..3)
                        .map(|c| (from_dif[c] - values[c]).abs())
                        .fold(0.0, f64::max);
                    if worst > DIF_TOLERANCE_NT {
                        notes.push(format!(
                            "line {line}: x,y,z and d,i,f differ by {worst:.3} nT (x,y,z used)"
                        ));
                    }
                }
                values
            }
            None => {
                let [d, i, f] = dif_values.expect("d,i,f present and complete");
                xyz_from_dif(d, i, f)
            }
        };
        let mut spot = AbsoluteSpot::new(
            station,
            columns.instrument.map_or(instrument, |c| &fields[c]),
            t_ns,
            xyz,
        );
        if let Some(c) = columns.pier {
            spot.pier = fields[c].clone();
        }
        if let Some(c) = columns.f {
            spot.f = parse_optional(line, "f", &fields[c])?;
        }
        if let Some([d, i, _]) = dif_values {
            spot.d_deg = d;
            spot.i_deg = i;
            if d.abs() <= std::f64::consts::PI && i.abs() <= std::f64::consts::FRAC_PI_2 {
                radian_like += 1;
            }
        }
        if let Some(sigma) = columns.sigma {
            let names = ["sigma_x", "sigma_y", "sigma_z"];
            let mut s = [0.0; 3];
            for k in 0..3 {
                s[k] = parse_optional(line, names[k], &fields[sigma[k]])?;
                if s[k].is_nan() || s[k] <= 0.0 {
                    return Err(FormatError::at(
                        line,
                        Some(names[k]),
                        format!(
                            "sigma must be a positive number, got {:?}",
                            fields[sigma[k]]
                        ),
                    ));
                }
            }
            spot.sigma = Some(s);
        }
        if let Some(why) = spot.implausibility() {
            order.skip(line, t_ns, SkipReason::Implausible(why));
            continue;
        }
        if order.admit(line, t_ns) {
            records.push(spot);
        }
    }
    order.truncated(table.truncated, &records, |r| r.t_ns);
    if radian_like > 0 && radian_like == records.len() {
        notes.push(
            "every d and i lies within ±π and ±π/2: if they are in radians, give them in degrees"
                .to_string(),
        );
    }
    Ok(Parsed {
        records,
        notes,
        skipped: order.skipped,
    })
}

/// A value as the writers put it: the shortest text that reads back the same, empty for NaN.
fn value_text(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

/// Writes rows with the `csv` crate (which quotes a field only when it needs it).
fn write_rows(header: &[&str], rows: impl Iterator<Item = Vec<String>>) -> String {
    let mut writer = ::csv::WriterBuilder::new().from_writer(Vec::new());
    let written: Result<(), ::csv::Error> = (|| {
        writer.write_record(header)?;
        for row in rows {
            writer.write_record(&row)?;
        }
        writer.flush()?;
        Ok(())
    })();
    written.expect("writing CSV into memory does not fail");
    let bytes = writer.into_inner().expect("flushed above");
    String::from_utf8(bytes).expect("CSV of UTF-8 fields is UTF-8")
}

/// Writes a variometer CSV (the inverse of [`read_variometer`]): `time,u,v,w,f`, missing as empty.
pub fn write_variometer(samples: &[VariometerSample]) -> String {
    // The temperature columns only when the record carries them.
    let sensor = samples.iter().any(|s| s.temperature_c.is_finite());
    let electronics = samples
        .iter()
        .any(|s| s.temperature_electronics_c.is_finite());
    let mut header = vec!["time", "u", "v", "w", "f"];
    header.extend(sensor.then_some("temperature"));
    header.extend(electronics.then_some("temperature_electronics"));
    write_rows(
        &header,
        samples.iter().map(|s| {
            let mut row = vec![
                time::format_iso(s.t_ns),
                value_text(s.uvw[0]),
                value_text(s.uvw[1]),
                value_text(s.uvw[2]),
                value_text(s.f),
            ];
            row.extend(sensor.then(|| value_text(s.temperature_c)));
            row.extend(electronics.then(|| value_text(s.temperature_electronics_c)));
            row
        }),
    )
}

/// Writes a spot CSV (the inverse of [`read_spots`]): `time,x,y,z,f,pier` and sigmas if any.
pub fn write_spots(spots: &[AbsoluteSpot]) -> String {
    write_spot_rows(spots, false)
}

/// Writes a spot CSV naming each spot's instrument: `time,x,y,z,f,instrument,pier` (and
/// sigmas if any).
pub fn write_spots_with_instrument(spots: &[AbsoluteSpot]) -> String {
    write_spot_rows(spots, true)
}

fn write_spot_rows(spots: &[AbsoluteSpot], with_instrument: bool) -> String {
    let with_sigma = spots.iter().any(|s| s.sigma.is_some());
    let mut header = vec!["time", "x", "y", "z", "f"];
    if with_instrument {
        header.push("instrument");
    }
    header.push("pier");
    if with_sigma {
        header.extend(["sigma_x", "sigma_y", "sigma_z"]);
    }
    write_rows(
        &header,
        spots.iter().map(|s| {
            let mut row = vec![
                time::format_iso(s.t_ns),
                format!("{}", s.xyz[0]),
                format!("{}", s.xyz[1]),
                format!("{}", s.xyz[2]),
                value_text(s.f),
            ];
            if with_instrument {
                row.push(s.instrument.clone());
            }
            row.push(s.pier.clone());
            if with_sigma {
                let sigma = s.sigma.unwrap_or([1.0; 3]);
                row.extend(sigma.map(|v| format!("{v}")));
            }
            row
        }),
    )
}

/// The columns of an event CSV.
pub const EVENT_COLUMNS: [&str; 4] = ["time", "kind", "components", "note"];

/// Reads an event CSV (operator events of `station`'s `sensor`), in time order.
///
/// # Errors
/// [`FormatError`] naming the line and the field of the first row that does not parse (an
/// unknown kind, bad components, a bad time or a leap second), or a missing column.
pub fn read_events(
    text: &str,
    station: &str,
    sensor: &str,
) -> Result<Vec<OperatorEvent>, FormatError> {
    let table = split(text)?;
    let time = table.require("time")?;
    let kind = table.require("kind")?;
    let components = table.column("components");
    let note = table.column("note");
    let unknown = table.unknown(&EVENT_COLUMNS);
    if let Some(column) = unknown.first() {
        return Err(FormatError::at(
            table.header_line,
            Some(column),
            format!(
                "unknown column {column:?} (an event file has {})",
                EVENT_COLUMNS.join(",")
            ),
        ));
    }
    let mut events = Vec::with_capacity(table.rows.len());
    for (line, fields) in &table.rows {
        let line = *line;
        let t_ns = match parse_time(line, &fields[time])? {
            Reading::Instant(t_ns) => t_ns,
            Reading::LeapSecond => {
                return Err(FormatError::at(
                    line,
                    Some("time"),
                    format!(
                        "{:?} is a leap second: give the instant after it",
                        fields[time]
                    ),
                ))
            }
        };
        let kind = fields[kind]
            .parse::<EventKind>()
            .map_err(|e| FormatError::at(line, Some("kind"), e))?;
        let components = parse_components(components.map_or("", |c| fields[c].as_str()))
            .map_err(|e| FormatError::at(line, Some("components"), e))?;
        events.push(OperatorEvent {
            station: station.to_string(),
            sensor: sensor.to_string(),
            t_ns,
            kind,
            components,
            note: note.map_or(String::new(), |n| fields[n].trim().to_string()),
        });
    }
    events.sort_by_key(|e| e.t_ns);
    Ok(events)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_event_file_reads_and_its_bad_rows_name_line_and_field() {
        let text = "# maintenance log\ntime,kind,components,note\n2025-06-02T07:00:00Z,relevel,,pier re-levelled\n2025-06-03T10:30:00Z,Jump,xz,\"board, reset\"\n";
        let events = read_events(text, "SIM", "LEMI025").unwrap();
        assert_eq!(events.len(), 2);
        assert_eq!(events[0].kind, EventKind::Relevel);
        assert_eq!(events[0].components, [true; 3]);
        assert_eq!(events[0].note, "pier re-levelled");
        assert_eq!(events[1].kind, EventKind::Jump);
        assert_eq!(events[1].components, [true, false, true]);
        assert_eq!(events[1].note, "board, reset");
        for (row, field) in [
            ("2025-06-02T07:00:00Z,moved,x,", "kind"),
            ("2025-06-02T07:00:00Z,jump,xw,", "components"),
            ("2025-06-02 7h,jump,x,", "time"),
        ] {
            let text = format!("time,kind,components,note\n{row}\n");
            let e = read_events(&text, "SIM", "LEMI025").unwrap_err();
            assert_eq!((e.line, e.field.as_deref()), (2, Some(field)), "{e}");
        }
    }

    #[test]
    fn a_variometer_tail_takes_complete_lines() {
        let mut tail = VariometerTail::new();
        let (s, e) = tail
            .push(b"# logger\ntime,u,v,w\n2026-07-01T00:00:00Z,1,2,3\n2026-07-01T00:00:01Z,4,")
            .unwrap();
        assert_eq!((s.len(), e.len()), (1, 0));
        assert_eq!(s[0].uvw, [1.0, 2.0, 3.0]);
        let (s, e) = tail.push(b"5,6\n2026-07-01T00:00:02Z,x,5,6\n").unwrap();
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].uvw, [4.0, 5.0, 6.0]);
        assert_eq!(e.len(), 1, "the bad line is an error, the file goes on");
        assert!(VariometerTail::new().push(b"when,a,b\n").is_err());
    }

    #[test]
    fn reads_what_spreadsheets_write() {
        let plain = "time,x,y,z\n2020-08-01T00:00:00Z,20000.5,100.25,44000\n";
        let semicolon = "# export\ntime;x;y;z\n2020-08-01T00:00:00Z;20000,5;100,25;44000\n";
        let quoted =
            "\"time\",\"X\",\"Y\",\"Z\"\n\"2020-08-01 00:00:00\",\"20000,5\",\"100.25\",44000   \n";
        for text in [plain, semicolon, quoted] {
            let spots = read_spots(text, "DOU", "a").unwrap().records;
            assert_eq!(spots.len(), 1, "{text}");
            assert_eq!(spots[0].xyz, [20000.5, 100.25, 44000.0], "{text}");
        }
    }

    #[test]
    fn comment_lines_keep_the_line_numbers() {
        let text = "# one\ntime,u,v,w\n  # two\n2020-08-01T00:00:00Z,1,2,x\n";
        let e = read_variometer(text).unwrap_err();
        assert_eq!((e.line, e.field.as_deref()), (4, Some("w")));
    }

    #[test]
    fn spots_with_fills_or_implausible_values_are_dropped_with_the_reason() {
        let text = "time,x,y,z,f\n\
            2020-08-01T00:00:00Z,20000,100,44000,\n\
            2020-08-01T00:30:00Z,99999,100,44000,\n\
            2020-08-01T01:00:00Z,20000,88888.00,44000,\n\
            2020-08-01T01:30:00Z,20.000,0.1,44.0,\n\
            2020-08-01T02:00:00Z,20000,100,44000,99999\n";
        let parsed = read_spots(text, "DOU", "a").unwrap();
        assert_eq!(parsed.records.len(), 2);
        assert!(parsed.records[1].f.is_nan());
        let reasons: Vec<_> = parsed
            .skipped
            .iter()
            .map(|s| (s.line, s.reason.clone()))
            .collect();
        assert_eq!(reasons[0], (3, SkipReason::Fill { column: "x" }));
        assert_eq!(reasons[1], (4, SkipReason::Fill { column: "y" }));
        assert!(matches!(&reasons[2], (5, SkipReason::Implausible(why)) if why.contains("|F|")));
    }

    #[test]
    fn writes_what_it_reads() {
        let mut spot = AbsoluteSpot::new(
            "DOU",
            "a",
            1_596_240_000_000_000_000,
            [20000.5, 1.0, 44000.0],
        );
        spot.pier = "A, north".to_string();
        let text = write_spots(std::slice::from_ref(&spot));
        assert!(text.contains("\"A, north\""), "{text}");
        let back = read_spots(&text, "DOU", "a").unwrap().records;
        assert_eq!(back[0].pier, "A, north");
        assert_eq!(back[0].xyz, spot.xyz);
    }
}
