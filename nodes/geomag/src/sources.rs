//! Input sources of the variometer and absolute nodes: the simulator, IAGA-2002 and CSV files.

use anyhow::{anyhow, bail, Context, Result};
use geomag_calibration::simulate::Scenario;
use geomag_formats::csv::{read_spots, read_variometer};
use geomag_formats::iaga2002::IagaFile;
use geomag_formats::FormatError;
use geomag_messages::keys::validate_id;
use geomag_messages::{AbsoluteSpot, VariometerSample};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The station id of a file that names none (architecture.md: "else XXX").
pub const UNKNOWN_STATION: &str = "XXX";

/// Where variometer samples come from.
#[derive(Debug, Clone, PartialEq)]
pub enum VariometerSource {
    /// The simulator (`sim` or `sim:SEED`).
    Sim(u64),
    /// An IAGA-2002 file (`iaga2002:FILE`).
    Iaga2002(PathBuf),
    /// A variometer CSV (`csv:FILE`).
    Csv(PathBuf),
}

/// Where spots come from.
#[derive(Debug, Clone, PartialEq)]
pub enum AbsoluteSource {
    /// The simulator (`sim` or `sim:SEED`).
    Sim(u64),
    /// A spot CSV (`csv:FILE`).
    Csv(PathBuf),
}

fn parse_sim(s: &str) -> Option<Result<u64, String>> {
    match s {
        "sim" => Some(Ok(1)),
        _ => s.strip_prefix("sim:").map(|seed| {
            seed.parse()
                .map_err(|_| format!("sim:SEED needs an integer seed, got {seed:?}"))
        }),
    }
}

impl FromStr for VariometerSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(seed) = parse_sim(s) {
            return seed.map(VariometerSource::Sim);
        }
        if let Some(path) = s.strip_prefix("iaga2002:") {
            return Ok(VariometerSource::Iaga2002(path.into()));
        }
        if let Some(path) = s.strip_prefix("csv:") {
            return Ok(VariometerSource::Csv(path.into()));
        }
        Err(format!(
            "unknown source {s:?} (expected sim, sim:SEED, iaga2002:FILE or csv:FILE)"
        ))
    }
}

impl FromStr for AbsoluteSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(seed) = parse_sim(s) {
            return seed.map(AbsoluteSource::Sim);
        }
        if let Some(path) = s.strip_prefix("csv:") {
            return Ok(AbsoluteSource::Csv(path.into()));
        }
        Err(format!(
            "unknown source {s:?} (expected sim, sim:SEED or csv:FILE)"
        ))
    }
}

/// Reads a whole file, naming it in the error.
pub fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

fn in_file(path: &Path) -> impl FnOnce(FormatError) -> anyhow::Error + '_ {
    move |e| anyhow!(e.in_file(path))
}

/// A loaded variometer series.
#[derive(Debug, Clone, PartialEq)]
pub struct VariometerSeries {
    /// Station id (from `--station`, else the IAGA Code, else `XXX`).
    pub station: String,
    /// Sensor id.
    pub sensor: String,
    /// Samples in time order.
    pub samples: Vec<VariometerSample>,
    /// The IAGA-2002 file it came from, for its header.
    pub iaga: Option<IagaFile>,
    /// What was done to the columns, for the log.
    pub description: String,
}

/// Loads a variometer file (IAGA-2002 or CSV, told apart by content).
///
/// # Errors
/// A read or format error naming the file and line.
pub fn load_variometer_file(
    path: &Path,
    station: Option<&str>,
    sensor: &str,
) -> Result<VariometerSeries> {
    let text = read_text(path)?;
    let looks_iaga = text.trim_start().starts_with("Format") || text.starts_with(" Format");
    if looks_iaga {
        let file = IagaFile::parse(&text).map_err(in_file(path))?;
        let (samples, frame) = file.to_variometer_samples();
        let code = file
            .header_value("IAGA Code")
            .map(str::to_string)
            .unwrap_or_else(|| file.station.clone());
        let station = station.map(str::to_string).unwrap_or(code);
        validate_id("station", &station)?;
        validate_id("sensor", sensor)?;
        Ok(VariometerSeries {
            station,
            sensor: sensor.to_string(),
            samples,
            description: frame.describe().to_string(),
            iaga: Some(file),
        })
    } else {
        let parsed = read_variometer(&text).map_err(in_file(path))?;
        for note in &parsed.notes {
            tracing::info!(file = %path.display(), "{note}");
        }
        let station = station.unwrap_or(UNKNOWN_STATION).to_string();
        validate_id("station", &station)?;
        validate_id("sensor", sensor)?;
        Ok(VariometerSeries {
            station,
            sensor: sensor.to_string(),
            samples: parsed.records,
            iaga: None,
            description: "CSV columns u, v, w".to_string(),
        })
    }
}

/// Loads a spot CSV.
///
/// # Errors
/// A read or format error naming the file and line.
pub fn load_spot_file(path: &Path, station: &str, instrument: &str) -> Result<Vec<AbsoluteSpot>> {
    validate_id("station", station)?;
    validate_id("instrument", instrument)?;
    let parsed = read_spots(&read_text(path)?, station, instrument).map_err(in_file(path))?;
    for note in &parsed.notes {
        tracing::warn!(file = %path.display(), "{note}");
    }
    if parsed.records.is_empty() {
        bail!("{}: no spot values", path.display());
    }
    for spot in &parsed.records {
        validate_id("instrument", &spot.instrument)
            .with_context(|| format!("{}", path.display()))?;
    }
    Ok(parsed.records)
}

/// The simulated session of a seed, named after the node's ids.
pub fn scenario(seed: u64, station: &str, sensor: &str, instrument: &str) -> Scenario {
    let mut s = Scenario::paper_case(seed);
    s.station = station.to_string();
    s.sensor = sensor.to_string();
    s.instrument = instrument.to_string();
    s
}

/// The corrected field of a `corrected/` directory (daily IAGA-2002 files, XYZF): `(time, X, Y,
/// Z)` in time order.
///
/// # Errors
/// The directory cannot be read, holds no `.sec`/`.min` file, or a file is malformed.
pub fn load_corrected_dir(dir: &Path) -> Result<Vec<(i64, [f64; 3])>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "sec" || x == "min"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no IAGA-2002 file (.sec, .min)", dir.display());
    }
    let mut rows = Vec::new();
    for path in files {
        let series = load_variometer_file(&path, None, "corrected")?;
        rows.extend(series.samples.iter().map(|s| (s.t_ns, s.uvw)));
    }
    rows.sort_by_key(|r| r.0);
    Ok(rows)
}
