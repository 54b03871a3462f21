//! ImagCDF files from IAGA-2002 records and back: what `geomag convert` writes, and `imagcdf/`
//! beside `corrected/` for `run --imagcdf` and `correct --imagcdf`. The header keys map to global
//! attributes as docs/guide.md's table ("ImagCDF") says; what ImagCDF has no place for (Digital
//! Sampling, Data Interval Type, Reported, Data Type, the column names, comments) is kept in extra
//! global attributes, so that a file converted there and back has the same data lines and header.

use super::level::{Claim, Level};
use anyhow::{bail, Result};
use geomag_formats::iaga2002::{self, IagaFile, IagaHeader, MISSING, NOT_RECORDED};
use geomag_formats::imagcdf::{self, Element, ImagCdf, Temperature, Value};
use geomag_messages::time::{Civil, NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};

/// A header value as a number (99999.0 when it is not one).
fn number(text: Option<&str>) -> f64 {
    text.and_then(|t| t.trim().parse().ok()).unwrap_or(99999.0)
}

/// How the IAGA-2002 and ImagCDF files of a record are written.
#[derive(Debug, Clone, PartialEq)]
pub struct CdfOptions {
    /// `PublicationDate` (Unix ns) when the source has none of its own.
    pub publication_date_ns: i64,
    /// Only the span each day's samples cover (`--partial-days`), not the whole UTC day.
    pub partial_days: bool,
    /// The publication level written (`--publication-level`); `None`: the source's own.
    pub level: Option<Level>,
    /// The standard claimed (`--standard-level`).
    pub claim: Claim,
    /// Only the instants in `[start, end)` are written (`run --start/--end`); `None`: all.
    /// Samples beyond it still feed the one-minute filter.
    pub span: Option<(i64, i64)>,
}

impl CdfOptions {
    /// `header` with the level these options write (unchanged when they keep the source's).
    pub fn label(&self, header: &IagaHeader) -> IagaHeader {
        match self.level {
            Some(level) => level.label(header),
            None => header.clone(),
        }
    }

    /// Whether an instant is written (within [`CdfOptions::span`]).
    pub fn keeps(&self, t_ns: i64) -> bool {
        self.span
            .is_none_or(|(start, end)| (start..end).contains(&t_ns))
    }
}

/// The date a file is published: `--publication-date`, else `SOURCE_DATE_EPOCH` (seconds),
/// else now; midnight UTC of that day.
///
/// # Errors
/// A flag that is not a date (`YYYY-MM-DD` or an ISO 8601 instant), or a `SOURCE_DATE_EPOCH`
/// that is not a number of seconds.
pub fn publication_date(flag: Option<&str>) -> Result<i64> {
    let t = match flag {
        Some(text) => {
            let iso = if text.len() == 10 {
                format!("{text}T00:00:00Z")
            } else {
                text.to_string()
            };
            geomag_messages::time::parse_iso(&iso)
                .map_err(|e| anyhow::anyhow!("--publication-date {text:?}: {e}"))?
        }
        None => match std::env::var("SOURCE_DATE_EPOCH") {
            Ok(v) => {
                v.trim().parse::<i64>().map_err(|_| {
                    anyhow::anyhow!("SOURCE_DATE_EPOCH {v:?}: not a number of seconds")
                })? * NANOS_PER_SECOND
            }
            Err(_) => std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as i64),
        },
    };
    Ok(t.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY)
}

/// The vector sensor's orientation code from an IAGA-2002 `Sensor Orientation` (`HDZ`,
/// `XYZ`, `DIF`; a scalar letter after it dropped): `None` when it is not one (`UVW`).
pub fn orientation_code(text: &str) -> Option<String> {
    let code = text.trim().to_ascii_uppercase();
    let code = code.trim_end_matches(['F', 'S', 'G']);
    let code = if code.len() == 2 && text.trim().eq_ignore_ascii_case("DIF") {
        "DIF"
    } else {
        code
    };
    (code.len() == 3 && code.chars().all(|c| "XYZHDEVIF".contains(c))).then(|| code.to_string())
}

/// Whether a fourth column is the field computed from the vector (`F` in ImagCDF) rather than
/// an independent scalar's (`S`): it equals |B| of X, Y, Z or of H, Z within 0.01 nT.
fn computed_from_vector(elements: &[String; 4], values: &[[f64; 4]]) -> bool {
    let e: String = elements[..3]
        .iter()
        .map(|e| e.to_ascii_uppercase())
        .collect();
    let norm = |r: &[f64; 4]| match e.as_str() {
        "XYZ" => Some((r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt()),
        "HDZ" | "HEZ" => Some((r[0] * r[0] + r[2] * r[2]).sqrt()),
        _ => None,
    };
    let mut any = false;
    for r in values {
        if r.iter().all(|v| v.is_finite()) {
            match norm(r) {
                Some(n) if (n - r[3]).abs() <= 0.01 => any = true,
                _ => return false,
            }
        }
    }
    any
}

/// A series at its own slower rate within a day's grid: the step (a multiple of the grid's,
/// dividing the day) on which every finite value lies, when there is one.
fn own_step(times: &[i64], values: &[f64], day_start: i64, interval_ns: i64) -> Option<i64> {
    let on: Vec<i64> = times
        .iter()
        .zip(values)
        .filter(|(_, v)| v.is_finite())
        .map(|(t, _)| *t)
        .collect();
    let mut steps: Vec<i64> = on.windows(2).map(|w| w[1] - w[0]).collect();
    let step = geomag_messages::time::median_step_ns(&mut steps)?;
    (step > interval_ns
        && step % interval_ns == 0
        && NANOS_PER_DAY % step == 0
        && on.iter().all(|t| (t - day_start) % step == 0))
    .then_some(step)
}

/// `values` on `times` resampled to the instants `grid` (NaN where there is none).
fn on_grid(times: &[i64], values: &[f64], grid: &[i64]) -> Vec<f64> {
    grid.iter()
        .map(|t| match times.binary_search(t) {
            Ok(k) => values[k],
            Err(_) => f64::NAN,
        })
        .collect()
}

/// IAGA-2002 → ImagCDF, one file per UTC day, each a regular time series over its day (or
/// the covered span with `partial_days`), 99999.0 where missing. The fourth column is `S` (an
/// independent scalar), `F` only when it is computed from the vector, `G` as it is; a scalar
/// or a temperature slower than the vector keeps its own times. `temperatures_in`: where each
/// was measured and its values, one per time of `file`, written as `Temperature1`, `2`, … when
/// measured. D and I in degrees of arc.
pub fn from_iaga2002(
    file: &IagaFile,
    temperatures_in: &[(&str, &[f64])],
    options: &CdfOptions,
) -> Vec<ImagCdf> {
    let interval = file.interval_ns().unwrap_or(NANOS_PER_SECOND);
    let scalar_code = match file.header.elements[3].to_ascii_uppercase().as_str() {
        "F" if computed_from_vector(&file.header.elements, &file.values) => Some("F"),
        "F" | "S" => Some("S"),
        "G" => Some("G"),
        _ => None,
    };
    iaga2002::utc_days(&file.times_ns)
        .into_iter()
        .map(|(day_start, range)| {
            let (grid, on) = iaga2002::day_grid(
                &file.times_ns,
                range,
                day_start,
                interval,
                options.partial_days,
            );
            let column = |c: usize| -> Vec<f64> {
                on.iter()
                    .map(|k| k.map_or(f64::NAN, |k| file.values[k][c]))
                    .collect()
            };
            let mut elements = Vec::new();
            for c in 0..4 {
                let values = column(c);
                if !values.iter().any(|v| v.is_finite()) {
                    continue; // not recorded: no variable
                }
                let code = if c == 3 {
                    match scalar_code {
                        Some(code) => code.to_string(),
                        None => continue,
                    }
                } else {
                    file.header.elements[c].to_ascii_uppercase()
                };
                let scale = if code == "D" || code == "I" {
                    1.0 / 60.0
                } else {
                    1.0
                };
                let values: Vec<f64> = values.iter().map(|v| v * scale).collect();
                // Only the scalar may have its own times among the elements.
                let (values, times_ns) = if c == 3 {
                    at_own_times(&grid, values, day_start, interval)
                } else {
                    (values, None)
                };
                elements.push(Element {
                    values,
                    code,
                    times_ns,
                });
            }
            // Temperature1, Temperature2, … in the order given, each only when measured.
            let mut temperatures = Vec::new();
            for (location, t) in temperatures_in {
                let values: Vec<f64> = on.iter().map(|k| k.map_or(f64::NAN, |k| t[k])).collect();
                if !values.iter().any(|v| v.is_finite()) {
                    continue;
                }
                let (values, times_ns) = at_own_times(&grid, values, day_start, interval);
                temperatures.push(Temperature {
                    location: location.to_string(),
                    values,
                    times_ns,
                });
            }
            ImagCdf {
                global: global_attributes(file, &elements, options),
                times_ns: grid,
                elements,
                temperatures,
            }
        })
        .collect()
}

/// A column of the day's grid, on its own times (every `step` of [`own_step`]) when it is
/// slower than the grid, else as it is.
fn at_own_times(
    grid: &[i64],
    values: Vec<f64>,
    day_start: i64,
    interval: i64,
) -> (Vec<f64>, Option<Vec<i64>>) {
    match own_step(grid, &values, day_start, interval) {
        Some(step) => {
            let own: Vec<i64> = grid
                .iter()
                .copied()
                .filter(|t| (t - day_start) % step == 0)
                .collect();
            (on_grid(grid, &values, &own), Some(own))
        }
        None => (values, None),
    }
}

/// The global attributes of an IAGA-2002 file's ImagCDF (docs/guide.md's table, "ImagCDF").
fn global_attributes(
    file: &IagaFile,
    elements: &[Element],
    options: &CdfOptions,
) -> Vec<(String, Vec<Value>)> {
    let header = |key: &str| file.header_value(key).map(str::to_string);
    let text = |t: String| vec![Value::Text(t)];
    let code = header("IAGA Code").unwrap_or_else(|| file.header.station.clone());
    let recorded: String = elements.iter().map(|e| e.code.as_str()).collect();
    // The file's own publication date when it has one: a file read and written back keeps it.
    let level = options
        .level
        .unwrap_or_else(|| Level::of_data_type(&header("Data Type").unwrap_or_default()));
    let published = header("Publication Date")
        .and_then(|d| publication_date(Some(d.trim())).ok())
        .unwrap_or(options.publication_date_ns);
    let mut global = vec![
        (
            "FormatDescription".into(),
            text("INTERMAGNET CDF Format".into()),
        ),
        ("FormatVersion".into(), text("1.3".into())),
        ("Title".into(), text("Geomagnetic time series data".into())),
        ("IagaCode".into(), text(code.to_ascii_uppercase())),
        ("ElementsRecorded".into(), text(recorded)),
        ("PublicationLevel".into(), text(level.digit().into())),
        ("PublicationDate".into(), vec![Value::Time(published)]),
        (
            "ObservatoryName".into(),
            text(header("Station Name").unwrap_or_else(|| code.clone())),
        ),
        (
            "Latitude".into(),
            vec![Value::Double(number(
                file.header_value("Geodetic Latitude"),
            ))],
        ),
        (
            "Longitude".into(),
            vec![Value::Double(number(
                file.header_value("Geodetic Longitude"),
            ))],
        ),
        (
            "Elevation".into(),
            vec![Value::Double(number(file.header_value("Elevation")))],
        ),
        (
            "Institution".into(),
            text(header("Source of Data").unwrap_or_else(|| "unknown".into())),
        ),
    ];
    if let Some(orientation) = header("Sensor Orientation").and_then(|o| orientation_code(&o)) {
        global.push(("VectorSensOrient".into(), text(orientation)));
    }
    let interval = file.interval_ns().unwrap_or(NANOS_PER_SECOND);
    global.extend(
        options
            .claim
            .attributes(level, interval)
            .into_iter()
            .map(|(name, value)| (name.to_string(), text(value))),
    );
    global.extend([
        ("Source".into(), text("institute".into())),
        (
            "LeapSecondLastUpdated".into(),
            vec![Value::Int(imagcdf::LEAP_SECONDS_UPDATED)],
        ),
    ]);
    // What ImagCDF has no attribute for, kept for the way back.
    for (key, attribute) in [
        ("Sensor Orientation", "SensorOrientation"),
        ("Digital Sampling", "DigitalSampling"),
        ("Data Interval Type", "DataIntervalType"),
        ("Reported", "Reported"),
        ("Data Type", "DataType"),
    ] {
        let value = match (key, options.level) {
            ("Data Type", Some(level)) => Some(level.data_type().to_string()),
            _ => header(key),
        };
        if let Some(value) = value {
            global.push((attribute.into(), text(value)));
        }
    }
    global.push((
        "StationElements".into(),
        text(file.header.elements.join(",")),
    ));
    if !file.header.comments.is_empty() {
        global.push((
            "Comments".into(),
            file.header
                .comments
                .iter()
                .map(|c| Value::Text(c.clone()))
                .collect(),
        ));
    }
    global
}

/// The manual's file name: `<iaga>_<date-time>_<pt1s|pt1m>_<level>.cdf`, lower case; the date
/// alone for a whole day, the full date and time of the first sample for a fragment.
pub fn file_name(cdf: &ImagCdf) -> String {
    let interval = match cdf.times_ns.as_slice() {
        [a, b, ..] => b - a,
        _ => NANOS_PER_SECOND,
    };
    let cadence = if interval >= NANOS_PER_MINUTE {
        "pt1m"
    } else {
        "pt1s"
    };
    let first = cdf.times_ns[0];
    let last = *cdf.times_ns.last().expect("not empty");
    let c = Civil::from_nanos(first);
    let whole_day =
        first.rem_euclid(NANOS_PER_DAY) == 0 && last - first == NANOS_PER_DAY - interval;
    let date = if whole_day {
        format!("{:04}{:02}{:02}", c.year, c.month, c.day)
    } else {
        format!(
            "{:04}{:02}{:02}_{:02}{:02}{:02}",
            c.year, c.month, c.day, c.hour, c.minute, c.second
        )
    };
    format!(
        "{}_{date}_{cadence}_{}.cdf",
        cdf.text("IagaCode").unwrap_or("xxx"),
        cdf.text("PublicationLevel").unwrap_or("1")
    )
    .to_ascii_lowercase()
}

/// ImagCDF → IAGA-2002, one file per UTC day, every sample of the day (99999.00 where
/// missing; with `partial_days` the covered span, with the manual's `Start Time` and
/// `Duration-in-seconds` comments): `(name, bytes)`. An `S` (or `G`) goes to the F (G) column;
/// a scalar at its own times appears on its own seconds. `level`: the level written, else the
/// file's own.
///
/// # Errors
/// No IagaCode, no time or no element.
pub fn to_iaga2002(
    cdf: &ImagCdf,
    partial_days: bool,
    level: Option<Level>,
) -> Result<Vec<(String, Vec<u8>)>> {
    let Some(code) = cdf.text("IagaCode") else {
        bail!("no IagaCode global attribute");
    };
    if cdf.times_ns.is_empty() || cdf.elements.is_empty() {
        bail!("no time or no GeomagneticField variable");
    }
    let interval = if cdf.times_ns.len() > 1 {
        cdf.times_ns[1] - cdf.times_ns[0]
    } else {
        NANOS_PER_SECOND
    };
    let double = |name: &str| match cdf.attribute(name) {
        Some(Value::Double(v)) if *v != 99999.0 => format!("{v}"),
        Some(Value::Text(t)) => t.clone(),
        _ => String::new(),
    };
    let text = |name: &str| cdf.text(name).map(str::to_string);
    // The level asked for, else the file's own (its IAGA-2002 Data Type kept when it has one).
    let data_type_text = match level {
        Some(level) => level.data_type().to_string(),
        None => text("DataType").unwrap_or_else(|| {
            Level::of_digit(&text("PublicationLevel").unwrap_or_default())
                .data_type()
                .to_string()
        }),
    };
    // The four columns: the recorded elements as the IAGA-2002 file named them (or the CDF's
    // codes), a column the CDF has no variable for written as not recorded.
    let names: Vec<String> = match text("StationElements") {
        Some(list) => list.split(',').map(str::to_string).collect(),
        None => cdf.elements.iter().map(|e| e.code.clone()).collect(),
    };
    let mut columns: Vec<(String, Option<&Element>)> = names
        .iter()
        .map(|n| {
            let element = cdf
                .elements
                .iter()
                .find(|e| e.code.eq_ignore_ascii_case(n))
                .or_else(|| {
                    n.eq_ignore_ascii_case("F")
                        .then(|| cdf.elements.iter().find(|e| e.code == "S"))
                        .flatten()
                });
            let name = match element {
                Some(e) if e.code == "S" => "F".to_string(),
                _ => n.clone(),
            };
            (name, element)
        })
        .collect();
    while columns.len() < 4 {
        columns.push(("F".into(), None));
    }
    columns.truncate(4);
    let elements: [String; 4] = std::array::from_fn(|c| columns[c].0.clone());
    let fills: [f64; 4] = std::array::from_fn(|c| {
        if columns[c].1.is_some() {
            MISSING
        } else {
            NOT_RECORDED
        }
    });
    // Each column on the vector's times (a scalar at its own times where they meet).
    let on_times: Vec<Option<Vec<f64>>> = columns
        .iter()
        .map(|(_, e)| {
            e.map(|e| {
                let scale = if e.code == "D" || e.code == "I" {
                    60.0
                } else {
                    1.0
                };
                let values: Vec<f64> = e.values.iter().map(|v| v * scale).collect();
                match &e.times_ns {
                    Some(own) => on_grid(own, &values, &cdf.times_ns),
                    None => values,
                }
            })
        })
        .collect();
    let values: Vec<[f64; 4]> = (0..cdf.times_ns.len())
        .map(|k| std::array::from_fn(|c| on_times[c].as_ref().map_or(f64::NAN, |v| v[k])))
        .collect();
    let recorded = text("ElementsRecorded").unwrap_or_default();
    let fields: Vec<(String, String)> = [
        ("Format", "IAGA-2002".to_string()),
        ("Source of Data", text("Institution").unwrap_or_default()),
        ("Station Name", text("ObservatoryName").unwrap_or_default()),
        ("IAGA Code", code.to_string()),
        ("Geodetic Latitude", double("Latitude")),
        ("Geodetic Longitude", double("Longitude")),
        ("Elevation", double("Elevation")),
        ("Reported", text("Reported").unwrap_or(recorded)),
        (
            "Sensor Orientation",
            text("SensorOrientation")
                .or_else(|| text("VectorSensOrient"))
                .unwrap_or_default(),
        ),
        (
            "Digital Sampling",
            text("DigitalSampling").unwrap_or_else(|| iaga2002::sampling_text(interval)),
        ),
        (
            "Data Interval Type",
            text("DataIntervalType").unwrap_or_else(|| iaga2002::interval_text(interval)),
        ),
        ("Data Type", data_type_text.clone()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .chain(
        match cdf.attribute("PublicationDate") {
            Some(Value::Time(t)) => Some(*t),
            // MagPy writes the TT2000 value as a CDF_INT8.
            Some(Value::Long(tt)) => imagcdf::checked_from_tt2000(*tt),
            _ => None,
        }
        .map(|t| {
            let c = Civil::from_nanos(t);
            (
                "Publication Date".to_string(),
                format!("{:04}-{:02}-{:02}", c.year, c.month, c.day),
            )
        }),
    )
    .collect();
    let comments = match cdf.global.iter().find(|(n, _)| n == "Comments") {
        Some((_, entries)) => entries
            .iter()
            .filter_map(|v| match v {
                Value::Text(t) => Some(t.clone()),
                _ => None,
            })
            .collect(),
        None => Vec::new(),
    };
    let header = IagaHeader {
        fields,
        comments,
        station: code.to_string(),
        elements,
    };
    let letter = Level::of_data_type(&data_type_text).letter();
    let mut out = Vec::new();
    for (day, range) in iaga2002::utc_days(&cdf.times_ns) {
        let (times, on) = iaga2002::day_grid(&cdf.times_ns, range, day, interval, partial_days);
        let rows: Vec<[f64; 4]> = on
            .iter()
            .map(|k| k.map_or([f64::NAN; 4], |k| values[k]))
            .collect();
        let whole = times.len() as i64 * interval == NANOS_PER_DAY;
        let mut header = header.clone();
        let name = if whole {
            iaga2002::daily_file_name(code, day, letter, interval)
        } else {
            header
                .comments
                .extend(iaga2002::partial_day_comments(&times, interval));
            iaga2002::fragment_file_name(code, times[0], letter, interval)
        };
        let text = iaga2002::write(&header, &times, &rows, fills);
        out.push((name, text.into_bytes()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orientation_codes_are_the_vectors_letters() {
        assert_eq!(orientation_code("HDZF").as_deref(), Some("HDZ"));
        assert_eq!(orientation_code("xyz").as_deref(), Some("XYZ"));
        assert_eq!(orientation_code("DIF").as_deref(), Some("DIF"));
        assert_eq!(orientation_code("UVW"), None);
        assert_eq!(orientation_code(""), None);
    }

    #[test]
    fn f_is_computed_only_when_it_is_the_vectors_norm() {
        let xyz = ["X", "Y", "Z", "F"].map(String::from);
        let computed = [[3.0, 4.0, 12.0, 13.0], [0.0, 0.0, 5.0, 5.0]];
        assert!(computed_from_vector(&xyz, &computed));
        let measured = [[3.0, 4.0, 12.0, 13.0], [0.0, 0.0, 5.0, 5.5]];
        assert!(!computed_from_vector(&xyz, &measured));
        let ehz = ["E", "H", "Z", "F"].map(String::from);
        assert!(!computed_from_vector(&ehz, &computed));
    }
}
