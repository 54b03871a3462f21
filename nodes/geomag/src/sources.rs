//! Input sources of the variometer and absolute nodes: the simulator, IAGA-2002 and CSV files.

use anyhow::{anyhow, bail, Context, Result};
use geomag_calibration::simulate::Scenario;
use geomag_formats::csv::{read_spots, read_variometer};
use geomag_formats::iaga2002::{self, IagaFile};
use geomag_formats::rows::{SkipCounts, SkippedRow};
use geomag_formats::text::{self, Decoded};
use geomag_formats::FormatError;
use geomag_messages::keys::validate_id;
use geomag_messages::time::Iso;
use geomag_messages::{AbsoluteSpot, VariometerSample};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The station id of a file that names none (docs/guide.md, "Input files").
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
    /// DI-flux reading files (`di:FILE` or `di:DIR`), evaluated.
    Di(PathBuf),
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
        if let Some(path) = s.strip_prefix("di:") {
            return Ok(AbsoluteSource::Di(path.into()));
        }
        Err(format!(
            "unknown source {s:?} (expected sim, sim:SEED, csv:FILE or di:FILE|DIR)"
        ))
    }
}

/// Reads a whole text file, naming it in the error. A byte-order mark is dropped and a file
/// that is not UTF-8 is read as Latin-1, with a warning in the log.
pub fn read_text(path: &Path) -> Result<String> {
    let decoded = read_decoded(path)?;
    if let Some(note) = &decoded.note {
        tracing::warn!(file = %path.display(), "{note}");
    }
    Ok(decoded.text)
}

/// [`read_text`] keeping the decoder's note for the caller.
fn read_decoded(path: &Path) -> Result<Decoded> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(text::decode(&bytes))
}

/// The decoder's note (a Latin-1 reading) as a warning naming the file.
fn decoding_warnings(path: &Path, decoded: &Decoded) -> Vec<String> {
    decoded
        .note
        .iter()
        .map(|n| format!("{}: {n}", path.display()))
        .collect()
}

fn in_file(path: &Path) -> impl FnOnce(FormatError) -> anyhow::Error + '_ {
    move |e| anyhow!(e.in_file(path))
}

/// How strictly the records are taken (`--strict`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Strictness {
    /// Rows a logger got wrong are dropped, counted and warned about.
    #[default]
    Tolerant,
    /// Such a row is an error naming its file and line.
    Strict,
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
    /// The IAGA-2002 file it came from (the first, for several), for its header.
    pub iaga: Option<IagaFile>,
    /// What was done to the columns, for the log.
    pub description: String,
    /// What loading noticed that the job must end with: rows dropped, files overlapping, a
    /// file read as Latin-1.
    pub warnings: Vec<String>,
}

/// Drops the rows a reader did not keep, or refuses them when strict; logs leap seconds and
/// returns the warning for the others.
fn account_for_skipped(
    path: &Path,
    skipped: &[SkippedRow],
    time_field: &str,
    strictness: Strictness,
    what: &str,
) -> Result<Option<String>> {
    if strictness == Strictness::Strict {
        if let Some(fault) = skipped.iter().find(|s| s.is_fault()) {
            return Err(anyhow!(fault.to_error(time_field).in_file(path)));
        }
    }
    for row in skipped {
        if row.is_fault() {
            tracing::warn!(file = %path.display(), line = row.line, "{}", row.describe());
        } else {
            tracing::info!(file = %path.display(), line = row.line, "{}", row.describe());
        }
    }
    let counts = SkipCounts::of(skipped);
    if counts.faults() == 0 {
        return Ok(None);
    }
    let mut parts = Vec::new();
    if counts.duplicates > 0 {
        parts.push(format!(
            "{} duplicated times (first kept)",
            counts.duplicates
        ));
    }
    if counts.out_of_order > 0 {
        parts.push(format!("{} back in time", counts.out_of_order));
    }
    if counts.spots_refused > 0 {
        parts.push(format!(
            "{} with a fill value or an impossible field",
            counts.spots_refused
        ));
    }
    if counts.truncated > 0 {
        parts.push("the last line cut short".to_string());
    }
    let first = skipped.iter().find(|s| s.is_fault()).expect("a fault");
    Ok(Some(format!(
        "{}: {} {what} dropped: {} (first at line {}: {})",
        path.display(),
        counts.faults(),
        parts.join(", "),
        first.line,
        first.describe()
    )))
}

/// Loads one variometer file (IAGA-2002 or CSV, told apart by content).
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
    if iaga2002::looks_like(&text) {
        let file = IagaFile::parse(&text).map_err(in_file(path))?;
        warnings.extend(account_for_skipped(
            path,
            &file.skipped,
            "DATE/TIME",
            strictness,
            "samples",
        )?);
        let (samples, frame) = file.to_variometer_samples();
        // IAGA codes are upper case; a file may spell them otherwise.
        let code = file
            .header_value("IAGA Code")
            .map(str::to_ascii_uppercase)
            .filter(|c| !c.is_empty())
            .unwrap_or_else(|| file.header.station.clone());
        let code = if code.is_empty() {
            UNKNOWN_STATION.to_string()
        } else {
            code
        };
        let station = station.map(str::to_string).unwrap_or(code);
        validate_id("station", &station)?;
        Ok(VariometerSeries {
            station,
            sensor: sensor.to_string(),
            samples,
            description: format!("{}; {}", frame.describe(), file.scalar().describe()),
            iaga: Some(file),
            warnings,
        })
    } else {
        let parsed = read_variometer(&text).map_err(in_file(path))?;
        for note in &parsed.notes {
            tracing::info!(file = %path.display(), "{note}");
        }
        warnings.extend(account_for_skipped(
            path,
            &parsed.skipped,
            "time",
            strictness,
            "samples",
        )?);
        let station = station.unwrap_or(UNKNOWN_STATION).to_string();
        validate_id("station", &station)?;
        Ok(VariometerSeries {
            station,
            sensor: sensor.to_string(),
            samples: parsed.records,
            iaga: None,
            description: "CSV columns u, v, w".to_string(),
            warnings,
        })
    }
}

/// File name endings a directory given as a variometer input contributes.
pub const VARIOMETER_EXTENSIONS: [&str; 3] = ["sec", "min", "csv"];
/// File name endings a directory given as a spot input contributes.
pub const SPOT_EXTENSIONS: [&str; 1] = ["csv"];

/// The files named by inputs: each a file, a directory (its files ending in one of
/// `extensions`, any case, not recursing) or a glob pattern the program expands (quoted, so
/// that the shell does not), in the order given; a directory's or pattern's files in name
/// order.
///
/// # Errors
/// An input names nothing: a missing file, a directory without such files, a pattern that
/// matches none.
pub fn expand_inputs(inputs: &[PathBuf], extensions: &[&str]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(input)
                .with_context(|| format!("cannot read {}", input.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.is_file()
                        && p.extension()
                            .and_then(|x| x.to_str())
                            .is_some_and(|x| extensions.iter().any(|e| x.eq_ignore_ascii_case(e)))
                })
                .collect();
            if found.is_empty() {
                bail!(
                    "{}: a directory without input files (.{})",
                    input.display(),
                    extensions.join(", .")
                );
            }
            found.sort();
            files.extend(found);
            continue;
        }
        let text = input.to_string_lossy();
        if !input.exists() && text.contains(['*', '?', '[']) {
            let pattern =
                glob::glob(&text).with_context(|| format!("{text}: not a valid glob pattern"))?;
            let mut found = Vec::new();
            for entry in pattern {
                let path = entry.with_context(|| format!("{text}: cannot read a match"))?;
                if path.is_file() {
                    found.push(path);
                }
            }
            if found.is_empty() {
                bail!("{text}: the pattern matches no file");
            }
            found.sort();
            files.extend(found);
            continue;
        }
        if !input.is_file() {
            bail!("cannot read {}: no such file", input.display());
        }
        files.push(input.clone());
    }
    Ok(files)
}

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

/// Spots loaded from their files, with what loading noticed.
#[derive(Debug, Clone, PartialEq)]
pub struct SpotSeries {
    /// The spots in time order.
    pub spots: Vec<AbsoluteSpot>,
    /// Rows dropped, spots repeated across files, a Latin-1 reading.
    pub warnings: Vec<String>,
    /// The pier correction (nT) each DI reading's spot was reduced with, by instrument and
    /// pier (spot CSVs carry none: their F is at their pier already).
    pub pier_corrections: Vec<PierCorrection>,
}

/// The pier correction a DI reading's F was reduced with.
#[derive(Debug, Clone, PartialEq)]
pub struct PierCorrection {
    /// The absolute instrument.
    pub instrument: String,
    /// The pier (may be empty).
    pub pier: String,
    /// Added to the scalar magnetometer's F to give F at the pier (nT).
    pub nt: f64,
}

impl SpotSeries {
    /// The F pier correction of the corrected field: `flag` when given, else the one value
    /// the DI readings were reduced with (`None` without readings). Readings of several values
    /// (several piers or instruments) give the most frequent one (the first of equals), and a
    /// warning naming them all.
    pub fn pier_correction(&self, flag: Option<f64>) -> (Option<f64>, Option<String>) {
        if flag.is_some() {
            return (flag, None);
        }
        let mut counts: Vec<(f64, usize, Vec<String>)> = Vec::new();
        for p in &self.pier_corrections {
            let name = format!("{} at pier {:?}", p.instrument, p.pier);
            match counts.iter_mut().find(|(v, _, _)| *v == p.nt) {
                Some((_, n, names)) => {
                    *n += 1;
                    if !names.contains(&name) {
                        names.push(name);
                    }
                }
                None => counts.push((p.nt, 1, vec![name])),
            }
        }
        let best = counts
            .iter()
            .enumerate()
            .max_by_key(|(k, (_, n, _))| (*n, std::cmp::Reverse(*k)))
            .map(|(_, (v, _, _))| *v);
        let warning = (counts.len() > 1).then(|| {
            let listed: Vec<String> = counts
                .iter()
                .map(|(v, n, names)| format!("{v} nT ({n} readings: {})", names.join(", ")))
                .collect();
            format!(
                "the DI readings have {} pier corrections, {}: the corrected F and ΔF take {} nT (the most readings'); give --pier-correction to choose",
                counts.len(),
                listed.join("; "),
                best.unwrap_or(0.0)
            )
        });
        (best, warning)
    }
}

/// Loads one spot CSV.
///
/// # Errors
/// A read or format error naming the file and line.
pub fn load_spot_file(
    path: &Path,
    station: &str,
    instrument: &str,
    strictness: Strictness,
) -> Result<SpotSeries> {
    validate_id("station", station)?;
    validate_id("instrument", instrument)?;
    let decoded = read_decoded(path)?;
    let mut warnings = decoding_warnings(path, &decoded);
    let parsed = read_spots(&decoded.text, station, instrument).map_err(in_file(path))?;
    for note in &parsed.notes {
        tracing::warn!(file = %path.display(), "{note}");
    }
    warnings.extend(account_for_skipped(
        path,
        &parsed.skipped,
        "time",
        strictness,
        "spots",
    )?);
    if parsed.records.is_empty() {
        let why = parsed.skipped.first().map_or(String::new(), |s| {
            format!(" (line {}: {})", s.line, s.describe())
        });
        bail!("{}: no spot values{why}", path.display());
    }
    for spot in &parsed.records {
        validate_id("instrument", &spot.instrument)
            .with_context(|| format!("{}", path.display()))?;
    }
    Ok(SpotSeries {
        spots: parsed.records,
        warnings,
        pier_corrections: Vec::new(),
    })
}

/// Loads spots from several inputs (see [`expand_inputs`]): in time order; a spot of one
/// instrument at an instant an earlier input already gave is dropped with a warning.
///
/// # Errors
/// A file cannot be read or holds no spot.
pub fn load_spots(
    inputs: &[PathBuf],
    station: &str,
    instrument: &str,
    strictness: Strictness,
) -> Result<SpotSeries> {
    load_spots_with(inputs, &SPOT_EXTENSIONS, |path| {
        load_spot_file(path, station, instrument, strictness)
    })
}

/// [`load_spots`] with each file read by `load` (a directory contributing the files ending in
/// one of `extensions`).
///
/// # Errors
/// An input names nothing, or `load` fails.
pub fn load_spots_with(
    inputs: &[PathBuf],
    extensions: &[&str],
    mut load: impl FnMut(&Path) -> Result<SpotSeries>,
) -> Result<SpotSeries> {
    let mut spots: Vec<AbsoluteSpot> = Vec::new();
    let mut warnings = Vec::new();
    let mut pier_corrections = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for path in expand_inputs(inputs, extensions)? {
        let loaded = load(&path)?;
        warnings.extend(loaded.warnings);
        pier_corrections.extend(loaded.pier_corrections);
        let before = loaded.spots.len();
        let fresh: Vec<AbsoluteSpot> = loaded
            .spots
            .into_iter()
            .filter(|s| seen.insert((s.t_ns, s.instrument.clone())))
            .collect();
        if fresh.len() < before {
            warnings.push(format!(
                "{}: {} spots repeat instants an earlier file gave: dropped (the earlier kept)",
                path.display(),
                before - fresh.len()
            ));
        }
        spots.extend(fresh);
    }
    // Stable: spots of one instant keep their files' order.
    spots.sort_by_key(|s| s.t_ns);
    Ok(SpotSeries {
        spots,
        warnings,
        pier_corrections,
    })
}

/// The simulated session of a seed, named after the node's ids.
pub fn scenario(seed: u64, station: &str, sensor: &str, instrument: &str) -> Scenario {
    let mut s = Scenario::paper_case(seed);
    s.station = station.to_string();
    s.sensor = sensor.to_string();
    s.instrument = instrument.to_string();
    s
}
