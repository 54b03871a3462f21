//! `geomag di`: DI-flux readings (USGS reading JSON or MagPy DI text) evaluated into
//! `readings.json` and `spots.csv` (docs/guide.md, "DI-flux readings").

use crate::inputs::readings::{check, evaluate_files, Records, DI_INSTRUMENT};
use crate::outputs::readings::{readings_json, spots, spots_csv, READINGS_JSON, SPOTS_CSV};
use crate::outputs::Staging;
use anyhow::{bail, Result};
use geomag_messages::keys::validate_id;
use std::path::PathBuf;

/// Flags of `geomag di`.
#[derive(Debug, Clone, clap::Args)]
pub struct DiFlags {
    /// Reading files (USGS JSON, MagPy DI text), directories of them (.json, .txt) or quoted
    /// globs.
    #[arg(value_name = "FILE|DIR|GLOB", required = true)]
    pub files: Vec<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Variometer record the readings are reduced with where they carry no ordinates (MagPy
    /// files): IAGA-2002 or CSV files, directories or globs; repeatable.
    #[arg(long, value_name = "FILE|DIR|GLOB")]
    pub variometer: Vec<PathBuf>,
    /// Scalar magnetometer record (its F) for readings without F.
    #[arg(long, value_name = "FILE|DIR|GLOB")]
    pub scalar: Vec<PathBuf>,
    /// Pier correction (nT) replacing the files' (USGS `pier_correction`, MagPy
    /// `Abs-DeltaF`).
    #[arg(long, value_name = "NT", allow_hyphen_values = true)]
    pub pier_correction: Option<f64>,
    /// Station id (default: the file's, else the variometer's, else XXX).
    #[arg(long)]
    pub station: Option<String>,
    /// Instrument id of the spots.
    #[arg(long, default_value = DI_INSTRUMENT)]
    pub instrument: String,
}

/// Runs `geomag di`: returns the files written and the warnings (readings not evaluated).
///
/// # Errors
/// A file that cannot be read or parsed, no reading evaluated, an output that cannot be
/// written. Nothing is written then.
pub fn di(flags: &DiFlags) -> Result<(Vec<PathBuf>, Vec<String>)> {
    if let Some(station) = &flags.station {
        validate_id("--station", station)?;
    }
    validate_id("--instrument", &flags.instrument)?;
    if let Some(p) = flags.pier_correction.filter(|p| !p.is_finite()) {
        bail!("--pier-correction {p}: not a finite number");
    }
    let records = Records::load(&flags.variometer, &flags.scalar, flags.station.as_deref())?;
    let evaluated = evaluate_files(
        &flags.files,
        &records.reductions(flags.pier_correction, flags.station.as_deref()),
    )?;
    let warnings = check(&evaluated)?;
    let staging = Staging::new(&flags.out)?;
    staging.write(READINGS_JSON, &readings_json(&evaluated))?;
    staging.write(SPOTS_CSV, &spots_csv(&spots(&evaluated, &flags.instrument)))?;
    let written = [READINGS_JSON, SPOTS_CSV]
        .map(|name| staging.final_path(&staging.path(name)))
        .to_vec();
    staging.commit()?;
    Ok((written, warnings))
}
