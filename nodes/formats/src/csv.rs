//! The two CSV inputs (architecture.md, "Input files"). Fields are separated by commas and not
//! quoted; `#` starts a comment line anywhere; the first other line is the header.
//!
//! - **Variometer CSV**: `time,u,v,w` with optional `f`, `temperature`; empty, `NaN` or 99999 =
//!   missing.
//! - **Spot CSV**: `time`, then `x,y,z` (nT) or `d,i,f` (degrees, nT); optional `f`,
//!   `sigma_x`, `sigma_y`, `sigma_z` (nT), `instrument`, `pier`. When both x,y,z and d,i,f are
//!   present, x,y,z are used and d,i,f checked against them.
//!
//! Times are ISO-8601 UTC and must increase strictly.

use crate::error::FormatError;
use geomag_messages::time;
use geomag_messages::{AbsoluteSpot, VariometerSample};

/// Spots whose x,y,z and d,i,f disagree by more than this (nT) are reported.
pub const DIF_TOLERANCE_NT: f64 = 0.1;

struct Table<'a> {
    header: Vec<&'a str>,
    header_line: usize,
    rows: Vec<(usize, Vec<&'a str>)>,
}

fn split(text: &str) -> Result<Table<'_>, FormatError> {
    let mut header = None;
    let mut rows = Vec::new();
    for (index, raw) in text.split('\n').enumerate() {
        let line = raw.strip_suffix('\r').unwrap_or(raw);
        if line.trim().is_empty() || line.trim_start().starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        match header {
            None => header = Some((index + 1, fields)),
            Some((_, ref h)) => {
                if fields.len() != h.len() {
                    return Err(FormatError::at(
                        index + 1,
                        None,
                        format!("{} fields where the header has {}", fields.len(), h.len()),
                    ));
                }
                rows.push((index + 1, fields));
            }
        }
    }
    let (header_line, header) =
        header.ok_or_else(|| FormatError::at(0, None, "empty file: no header line"))?;
    Ok(Table {
        header,
        header_line,
        rows,
    })
}

impl Table<'_> {
    fn column(&self, name: &str) -> Option<usize> {
        self.header
            .iter()
            .position(|h| h.eq_ignore_ascii_case(name))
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
            .map(|h| h.to_string())
            .collect()
    }
}

fn parse_time(line: usize, text: &str, previous: Option<i64>) -> Result<i64, FormatError> {
    let t =
        time::parse_iso(text).map_err(|e| FormatError::at(line, Some("time"), e.to_string()))?;
    if let Some(p) = previous {
        if t <= p {
            return Err(FormatError::at(
                line,
                Some("time"),
                format!("time {text} does not increase (previous {})", time::Iso(p)),
            ));
        }
    }
    Ok(t)
}

/// A value that may be missing: empty, NaN or 99999 (and above) read as NaN.
fn parse_optional(line: usize, name: &str, text: &str) -> Result<f64, FormatError> {
    if text.is_empty() || text.eq_ignore_ascii_case("nan") {
        return Ok(f64::NAN);
    }
    let v: f64 = text
        .parse()
        .map_err(|_| FormatError::at(line, Some(name), format!("not a number: {text:?}")))?;
    Ok(if v >= 99999.0 || !v.is_finite() {
        f64::NAN
    } else {
        v
    })
}

fn parse_required(line: usize, name: &str, text: &str) -> Result<f64, FormatError> {
    let v: f64 = text
        .parse()
        .map_err(|_| FormatError::at(line, Some(name), format!("not a number: {text:?}")))?;
    if !v.is_finite() {
        return Err(FormatError::at(
            line,
            Some(name),
            format!("not a finite number: {text:?}"),
        ));
    }
    Ok(v)
}

/// A parsed file and what the reader noticed along the way (for the log).
#[derive(Debug, Clone, PartialEq)]
pub struct Parsed<T> {
    /// The records.
    pub records: Vec<T>,
    /// Remarks: ignored columns, inconsistent d,i,f.
    pub notes: Vec<String>,
}

/// Reads a variometer CSV.
///
/// # Errors
/// [`FormatError`] for a missing column, an unparsable value or time, or a time that does not
/// increase.
pub fn read_variometer(text: &str) -> Result<Parsed<VariometerSample>, FormatError> {
    let table = split(text)?;
    let [t, u, v, w] = ["time", "u", "v", "w"].map(|c| table.require(c));
    let (t, u, v, w) = (t?, u?, v?, w?);
    let f = table.column("f");
    let temperature = table.column("temperature");
    let mut notes = Vec::new();
    let unknown = table.unknown(&["time", "u", "v", "w", "f", "temperature"]);
    if !unknown.is_empty() {
        notes.push(format!("ignored columns: {}", unknown.join(", ")));
    }
    let mut records = Vec::with_capacity(table.rows.len());
    let mut previous = None;
    for (line, fields) in &table.rows {
        let t_ns = parse_time(*line, fields[t], previous)?;
        previous = Some(t_ns);
        let uvw = [
            parse_optional(*line, "u", fields[u])?,
            parse_optional(*line, "v", fields[v])?,
            parse_optional(*line, "w", fields[w])?,
        ];
        let f = f
            .map(|c| parse_optional(*line, "f", fields[c]))
            .transpose()?
            .unwrap_or(f64::NAN);
        let temperature_c = temperature
            .map(|c| parse_optional(*line, "temperature", fields[c]))
            .transpose()?
            .unwrap_or(f64::NAN);
        records.push(VariometerSample {
            t_ns,
            uvw,
            f,
            temperature_c,
        });
    }
    Ok(Parsed { records, notes })
}

/// X, Y, Z from D, I (degrees) and F (nT).
pub fn xyz_from_dif(d_deg: f64, i_deg: f64, f: f64) -> [f64; 3] {
    let (d, i) = (d_deg.to_radians(), i_deg.to_radians());
    [f * i.cos() * d.cos(), f * i.cos() * d.sin(), f * i.sin()]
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
    let t = table.require("time")?;
    let xyz = match (table.column("x"), table.column("y"), table.column("z")) {
        (Some(x), Some(y), Some(z)) => Some([x, y, z]),
        _ => None,
    };
    let dif = match (table.column("d"), table.column("i"), table.column("f")) {
        (Some(d), Some(i), Some(f)) => Some([d, i, f]),
        _ => None,
    };
    if xyz.is_none() && dif.is_none() {
        return Err(FormatError::at(
            table.header_line,
            Some("x,y,z"),
            format!(
                "need columns x,y,z or d,i,f (header: {})",
                table.header.join(",")
            ),
        ));
    }
    let sigma = match (
        table.column("sigma_x"),
        table.column("sigma_y"),
        table.column("sigma_z"),
    ) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        (None, None, None) => None,
        _ => {
            return Err(FormatError::at(
                table.header_line,
                Some("sigma_x,sigma_y,sigma_z"),
                "give all three sigma columns or none",
            ))
        }
    };
    let f_column = table.column("f");
    let instrument_column = table.column("instrument");
    let pier_column = table.column("pier");
    let mut notes = Vec::new();
    let unknown = table.unknown(&[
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
    ]);
    if !unknown.is_empty() {
        notes.push(format!("ignored columns: {}", unknown.join(", ")));
    }
    let mut records = Vec::with_capacity(table.rows.len());
    let mut previous = None;
    for (line, fields) in &table.rows {
        let line = *line;
        let t_ns = parse_time(line, fields[t], previous)?;
        previous = Some(t_ns);
        let dif_values = dif.map(|[d, i, f]| -> Result<[f64; 3], FormatError> {
            Ok([
                parse_required(line, "d", fields[d])?,
                parse_required(line, "i", fields[i])?,
                parse_required(line, "f", fields[f])?,
            ])
        });
        let dif_values = dif_values.transpose()?;
        let xyz_values = match xyz {
            Some([x, y, z]) => {
                let values = [
                    parse_required(line, "x", fields[x])?,
                    parse_required(line, "y", fields[y])?,
                    parse_required(line, "z", fields[z])?,
                ];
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
                let [d, i, f] = dif_values.expect("d,i,f present when x,y,z are not");
                xyz_from_dif(d, i, f)
            }
        };
        let mut spot = AbsoluteSpot::new(
            station,
            instrument_column.map_or(instrument, |c| fields[c]),
            t_ns,
            xyz_values,
        );
        if let Some(c) = pier_column {
            spot.pier = fields[c].to_string();
        }
        if let Some(c) = f_column {
            spot.f = parse_optional(line, "f", fields[c])?;
        }
        if let Some([d, i, _]) = dif_values {
            spot.d_deg = d;
            spot.i_deg = i;
        }
        if let Some(columns) = sigma {
            let names = ["sigma_x", "sigma_y", "sigma_z"];
            let mut s = [0.0; 3];
            for k in 0..3 {
                s[k] = parse_required(line, names[k], fields[columns[k]])?;
                if s[k] <= 0.0 {
                    return Err(FormatError::at(
                        line,
                        Some(names[k]),
                        format!("sigma must be positive, got {}", s[k]),
                    ));
                }
            }
            spot.sigma = Some(s);
        }
        records.push(spot);
    }
    Ok(Parsed { records, notes })
}

/// Writes a variometer CSV (the inverse of [`read_variometer`]): `time,u,v,w,f`, missing as empty.
pub fn write_variometer(samples: &[VariometerSample]) -> String {
    use std::fmt::Write as _;
    let mut out = String::with_capacity(64 * samples.len() + 32);
    out.push_str("time,u,v,w,f\n");
    let value = |v: f64| {
        if v.is_finite() {
            format!("{v}")
        } else {
            String::new()
        }
    };
    for s in samples {
        let _ = writeln!(
            out,
            "{},{},{},{},{}",
            time::Iso(s.t_ns),
            value(s.uvw[0]),
            value(s.uvw[1]),
            value(s.uvw[2]),
            value(s.f)
        );
    }
    out
}

/// Writes a spot CSV (the inverse of [`read_spots`]): `time,x,y,z,f,pier` and sigmas if any.
pub fn write_spots(spots: &[AbsoluteSpot]) -> String {
    use std::fmt::Write as _;
    let with_sigma = spots.iter().any(|s| s.sigma.is_some());
    let mut out = String::from(if with_sigma {
        "time,x,y,z,f,pier,sigma_x,sigma_y,sigma_z\n"
    } else {
        "time,x,y,z,f,pier\n"
    });
    for s in spots {
        let f = if s.f.is_finite() {
            format!("{}", s.f)
        } else {
            String::new()
        };
        let _ = write!(
            out,
            "{},{},{},{},{},{}",
            time::Iso(s.t_ns),
            s.xyz[0],
            s.xyz[1],
            s.xyz[2],
            f,
            s.pier
        );
        if with_sigma {
            let sigma = s.sigma.unwrap_or([1.0; 3]);
            let _ = write!(out, ",{},{},{}", sigma[0], sigma[1], sigma[2]);
        }
        out.push('\n');
    }
    out
}
