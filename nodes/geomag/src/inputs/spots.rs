//! Spots loaded from spot CSVs: one file, or several in time order; the pier corrections the
//! spots of DI readings were reduced with.

use super::files::{
    account_for_skipped, decoding_warnings, expand_inputs, in_file, read_decoded, Strictness,
};
use anyhow::{bail, Context, Result};
use geomag_formats::csv::read_spots;
use geomag_messages::keys::validate_id;
use geomag_messages::AbsoluteSpot;
use std::path::{Path, PathBuf};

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

/// File name endings a directory given as a spot input contributes.
pub const SPOT_EXTENSIONS: [&str; 1] = ["csv"];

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
