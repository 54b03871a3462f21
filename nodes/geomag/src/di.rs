//! `geomag di`: DI-flux readings (USGS reading JSON or MagPy DI text) evaluated into
//! `readings.json` and `spots.csv` (README, "DI-flux readings").

use crate::outputs::readings::{readings_json, spots, spots_csv, READINGS_JSON, SPOTS_CSV};
use crate::outputs::Staging;
use crate::readings::{evaluate_files, Evaluated, Reductions};
use crate::sources::{self, Strictness, VariometerSeries};
use anyhow::{bail, Result};
use geomag_messages::keys::validate_id;
use std::path::PathBuf;

/// The instrument id DI spots carry unless told otherwise.
pub const DI_INSTRUMENT: &str = "di";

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

/// The records named by `--variometer` and `--scalar`, loaded.
pub struct Records {
    /// The variometer.
    pub variometer: Option<VariometerSeries>,
    /// The scalar magnetometer.
    pub scalar: Option<VariometerSeries>,
}

impl Records {
    /// Loads the records (none for an empty list).
    ///
    /// # Errors
    /// A record that cannot be read.
    pub fn load(
        variometer: &[PathBuf],
        scalar: &[PathBuf],
        station: Option<&str>,
    ) -> Result<Records> {
        let load = |inputs: &[PathBuf], sensor: &str| {
            (!inputs.is_empty())
                .then(|| sources::load_variometer(inputs, station, sensor, Strictness::Tolerant))
                .transpose()
        };
        Ok(Records {
            variometer: load(variometer, "variometer")?,
            scalar: load(scalar, "scalar")?,
        })
    }

    /// The reductions these records give.
    pub fn reductions<'a>(
        &'a self,
        pier_correction_nt: Option<f64>,
        station: Option<&'a str>,
    ) -> Reductions<'a> {
        Reductions {
            variometer: self.variometer.as_ref(),
            scalar: self.scalar.as_ref(),
            pier_correction_nt,
            station,
        }
    }
}

/// The readings that were not evaluated, as warnings naming file, reading and field; an
/// error when none was.
///
/// # Errors
/// No reading was evaluated.
pub fn check(evaluated: &[Evaluated]) -> Result<Vec<String>> {
    let warnings: Vec<String> = evaluated.iter().filter_map(Evaluated::error).collect();
    if evaluated.iter().all(|e| e.outcome.is_err()) {
        bail!(
            "no reading could be evaluated{}{}",
            if warnings.is_empty() { "" } else { ":\n  " },
            warnings.join("\n  ")
        );
    }
    Ok(warnings)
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
