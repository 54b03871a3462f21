//! ImagCDF files from IAGA-2002 records and back: what `geomag convert` writes, and `imagcdf/`
//! beside `corrected/` for `run --imagcdf` and `correct --imagcdf`. The header keys map to
//! global attributes as README's table says; what ImagCDF has no place for (Digital Sampling,
//! Data Interval Type, Reported, Data Type, the column names, comments) is kept in extra global
//! attributes, so that a file converted there and back has the same data lines and header.

use anyhow::{bail, Result};
use geomag_formats::iaga2002::{self, IagaFile, IagaHeader, MISSING, NOT_RECORDED};
use geomag_formats::imagcdf::{self, Element, ImagCdf, Value};
use geomag_messages::time::{Civil, NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};

/// The ImagCDF publication level of an IAGA-2002 Data Type.
fn publication_level(data_type: &str) -> &'static str {
    match data_type.trim().to_ascii_lowercase().chars().next() {
        Some('p') | Some('a') => "2",
        Some('q') => "3",
        Some('d') => "4",
        _ => "1",
    }
}

/// The IAGA-2002 Data Type of a publication level.
fn data_type(level: &str) -> &'static str {
    match level {
        "2" => "provisional",
        "3" => "quasi-definitive",
        "4" => "definitive",
        _ => "variation",
    }
}

/// A header value as a number (99999.0 when it is not one).
fn number(text: Option<&str>) -> f64 {
    text.and_then(|t| t.trim().parse().ok()).unwrap_or(99999.0)
}

/// IAGA-2002 → ImagCDF: the elements with data (D from minutes to degrees of arc).
pub fn from_iaga2002(file: &IagaFile) -> ImagCdf {
    let header = |key: &str| file.header_value(key).map(str::to_string);
    let text = |t: String| vec![Value::Text(t)];
    let code = header("IAGA Code").unwrap_or_else(|| file.station.clone());
    let mut elements = Vec::new();
    for (c, name) in file.elements.iter().enumerate() {
        let values: Vec<f64> = file.values.iter().map(|row| row[c]).collect();
        if !values.iter().any(|v| v.is_finite()) {
            continue; // not recorded: no variable
        }
        let code = name.to_ascii_uppercase();
        let scale = if code == "D" || code == "I" {
            1.0 / 60.0
        } else {
            1.0
        };
        elements.push(Element {
            values: values.iter().map(|v| v * scale).collect(),
            code,
        });
    }
    let recorded: String = elements.iter().map(|e| e.code.as_str()).collect();
    let day_start = file.times_ns[0].div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY;
    let mut global = vec![
        (
            "FormatDescription".into(),
            text("INTERMAGNET CDF Format".into()),
        ),
        ("FormatVersion".into(), text("1.3".into())),
        ("Title".into(), text("Geomagnetic time series data".into())),
        ("IagaCode".into(), text(code.to_ascii_uppercase())),
        ("ElementsRecorded".into(), text(recorded)),
        (
            "PublicationLevel".into(),
            text(publication_level(&header("Data Type").unwrap_or_default()).into()),
        ),
        // The file's own date: a conversion of the same file gives the same bytes.
        ("PublicationDate".into(), vec![Value::Time(day_start)]),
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
    if let Some(orientation) = header("Sensor Orientation") {
        global.push(("VectorSensOrient".into(), text(orientation)));
    }
    global.extend([
        ("StandardLevel".into(), text("None".into())),
        ("Source".into(), text("institute".into())),
        (
            "LeapSecondLastUpdated".into(),
            vec![Value::Int(imagcdf::LEAP_SECONDS_UPDATED)],
        ),
    ]);
    // What ImagCDF has no attribute for, kept for the way back.
    for (key, attribute) in [
        ("Digital Sampling", "DigitalSampling"),
        ("Data Interval Type", "DataIntervalType"),
        ("Reported", "Reported"),
        ("Data Type", "DataType"),
    ] {
        if let Some(value) = header(key) {
            global.push((attribute.into(), text(value)));
        }
    }
    global.push(("StationElements".into(), text(file.elements.join(","))));
    if !file.comments.is_empty() {
        global.push((
            "Comments".into(),
            file.comments
                .iter()
                .map(|c| Value::Text(c.clone()))
                .collect(),
        ));
    }
    ImagCdf {
        global,
        times_ns: file.times_ns.clone(),
        elements,
    }
}

/// The manual's file name: `<iaga>_<date-time>_<pt1s|pt1m>_<level>.cdf`, lower case; the date
/// alone for a whole day, the full date and time of the first sample for a fragment.
pub fn file_name(cdf: &ImagCdf, file: &IagaFile) -> String {
    let interval = file.interval_ns().unwrap_or(NANOS_PER_SECOND);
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

/// ImagCDF → IAGA-2002, one file per UTC day: `(name, bytes)`.
///
/// # Errors
/// No IagaCode, no time or no element.
pub fn to_iaga2002(cdf: &ImagCdf) -> Result<Vec<(String, Vec<u8>)>> {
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
    let level = text("PublicationLevel").unwrap_or_else(|| "1".into());
    let data_type_text = text("DataType").unwrap_or_else(|| data_type(&level).into());
    // The four columns: the recorded elements as the IAGA-2002 file named them (or the CDF's
    // codes), a column the CDF has no variable for written as not recorded.
    let names: Vec<String> = match text("StationElements") {
        Some(list) => list.split(',').map(str::to_string).collect(),
        None => cdf.elements.iter().map(|e| e.code.clone()).collect(),
    };
    let mut columns: Vec<(String, Option<&Element>)> = names
        .iter()
        .map(|n| {
            let element = cdf.elements.iter().find(|e| e.code.eq_ignore_ascii_case(n));
            (n.clone(), element)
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
    let values: Vec<[f64; 4]> = (0..cdf.times_ns.len())
        .map(|k| {
            std::array::from_fn(|c| match columns[c].1 {
                Some(e) => {
                    let scale = if e.code == "D" || e.code == "I" {
                        60.0
                    } else {
                        1.0
                    };
                    e.values[k] * scale
                }
                None => f64::NAN,
            })
        })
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
            text("VectorSensOrient").unwrap_or_default(),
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
    let letter = data_type_text
        .trim()
        .chars()
        .next()
        .map_or('v', |c| c.to_ascii_lowercase());
    let mut out = Vec::new();
    for (day, range) in iaga2002::utc_days(&cdf.times_ns) {
        let name = iaga2002::daily_file_name(code, day, letter, interval);
        let text = iaga2002::write(&header, &cdf.times_ns[range.clone()], &values[range], fills);
        out.push((name, text.into_bytes()));
    }
    Ok(out)
}
