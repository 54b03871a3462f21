//! Variometer records loaded from IAGA-2002 and CSV files (told apart by content): one file, or
//! several as one series.

use super::files::{decoding_warnings, expand_inputs, read_decoded, Strictness, UNKNOWN_STATION};
use super::format;
use anyhow::{bail, Result};
use geomag_formats::iaga2002::IagaFile;
use geomag_messages::keys::validate_id;
use geomag_messages::time::Iso;
use geomag_messages::VariometerSample;
use std::path::{Path, PathBuf};

/// A loaded variometer series.
#[derive(Debug, Clone, PartialEq)]
pub struct VariometerSeries {
    /// Station id (from `--station`, else the IAGA Code, else `XXX`).
    pub station: String,
    /// Sensor id.
    pub sensor: String,
    /// Samples in time order.
    pub samples: Vec<VariometerSample>,
    /// The IAGA-2002 file it came from (the first, for several), for its header.
    pub iaga: Option<IagaFile>,
    /// What was done to the columns, for the log.
    pub description: String,
    /// What loading noticed that the job must end with: rows dropped, files overlapping, a
    /// file read as Latin-1.
    pub warnings: Vec<String>,
}

/// Loads one variometer file, in the format its content is ([`format::of_text`]).
///
/// # Errors
/// A read or format error naming the file and line.
pub fn load_variometer_file(
    path: &Path,
    station: Option<&str>,
    sensor: &str,
    strictness: Strictness,
) -> Result<VariometerSeries> {
    let decoded = read_decoded(path)?;
    let mut warnings = decoding_warnings(path, &decoded);
    let text = decoded.text;
    validate_id("sensor", sensor)?;
    let record = format::of_text(&text).read(path, &text, strictness)?;
    warnings.extend(record.warnings);
    let station = station
        .map(str::to_string)
        .or(record.station)
        .unwrap_or_else(|| UNKNOWN_STATION.to_string());
    validate_id("station", &station)?;
    Ok(VariometerSeries {
        station,
        sensor: sensor.to_string(),
        samples: record.samples,
        iaga: record.iaga,
        description: record.description,
        warnings,
    })
}

/// File name endings a directory given as a variometer input contributes.
pub const VARIOMETER_EXTENSIONS: [&str; 3] = ["sec", "min", "csv"];

/// Loads a variometer record from several inputs (see [`expand_inputs`]) as one series: the
/// files ordered by their first sample; where they overlap, the earlier file (in that order)
/// wins and the overlap is a warning. They must name one station and one element set.
///
/// # Errors
/// A file cannot be read, or the files are not one record.
pub fn load_variometer(
    inputs: &[PathBuf],
    station: Option<&str>,
    sensor: &str,
    strictness: Strictness,
) -> Result<VariometerSeries> {
    let paths = expand_inputs(inputs, &VARIOMETER_EXTENSIONS)?;
    if paths.is_empty() {
        bail!("no variometer input given");
    }
    let mut loaded = Vec::with_capacity(paths.len());
    for path in paths {
        let series = load_variometer_file(&path, station, sensor, strictness)?;
        tracing::info!(file = %path.display(), station = %series.station, samples = series.samples.len(), "{}", series.description);
        loaded.push((path, series));
    }
    let (first_path, first) = &loaded[0];
    for (path, series) in &loaded[1..] {
        if series.station != first.station {
            bail!(
                "{} is station {} and {} is station {}: one record holds one station (give --station to name them one)",
                first_path.display(),
                first.station,
                path.display(),
                series.station
            );
        }
        if series.description != first.description {
            bail!(
                "{} and {} have different columns ({} / {}): one record holds one element set",
                first_path.display(),
                path.display(),
                first.description,
                series.description
            );
        }
    }
    loaded.sort_by_key(|(_, s)| s.samples.first().map_or(i64::MAX, |x| x.t_ns));
    let mut merged: Option<(PathBuf, VariometerSeries)> = None;
    for (path, series) in loaded {
        let Some((merged_path, into)) = &mut merged else {
            merged = Some((path, series));
            continue;
        };
        let newest = into.samples.last().map_or(i64::MIN, |s| s.t_ns);
        let overlap = series.samples.partition_point(|s| s.t_ns <= newest);
        if overlap > 0 {
            into.warnings.push(format!(
                "{} overlaps {} from {} to {}: its {overlap} samples there were dropped (the earlier file kept)",
                path.display(),
                merged_path.display(),
                Iso(series.samples[0].t_ns),
                Iso(series.samples[overlap - 1].t_ns)
            ));
        }
        into.samples.extend_from_slice(&series.samples[overlap..]);
        into.warnings.extend(series.warnings);
        *merged_path = path;
    }
    Ok(merged.expect("at least one file").1)
}
