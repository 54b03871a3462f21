//! The files a run writes, each with its writer and its reader in one module, and the staging
//! directory that makes them appear together or not at all:
//!
//! - [`calibration_json`]: `calibration.json` (the final matrix, adopted baseline, detection);
//! - [`baselines_csv`]: `baselines.csv` (every spot's baselines and statuses);
//! - [`quality_csv`]: `quality.csv` (the INTERMAGNET checks of each UTC day);
//! - [`corrected`]: `corrected/` (daily IAGA-2002 files of the corrected field) and
//!   `corrected-minute/` (their one-minute values);
//! - [`minute`]: one-minute IAGA-2002 files filtered from a 1-s record;
//! - [`blv`]: `<CODE><YYYY>.blv`, the INTERMAGNET baseline file (IBFV2.00);
//! - [`imagcdf`]: ImagCDF files of an IAGA-2002 record (`imagcdf/`, `geomag convert`);
//! - [`level`]: the publication level and standard claim the files carry;
//! - [`readings`]: `readings.json` and `spots.csv` of DI-flux readings (`geomag di`);
//! - [`states_csv`]: `states.csv` (the state estimate at each spot, filtered and smoothed);
//! - [`uncertainty`]: `uncertainty/`, the per-sample 1σ of the corrected field, per minute.

pub mod baselines_csv;
pub mod blv;
pub mod calibration_json;
pub mod corrected;
pub mod imagcdf;
pub mod level;
pub mod minute;
pub mod quality_csv;
pub mod readings;
pub mod states_csv;
pub mod uncertainty;

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The flags of every command that writes IAGA-2002 or ImagCDF day files.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct PublishFlags {
    /// The publication date written in the files (YYYY-MM-DD; default: SOURCE_DATE_EPOCH
    /// when set, else the day the files are written). A file converted keeps its own.
    #[arg(long, value_name = "DATE")]
    pub publication_date: Option<String>,
    /// Write only the span each UTC day's samples cover (IAGA-2002 with the `Start Time` and
    /// `Duration-in-seconds` comments; ImagCDF named as a fragment), not the whole day with
    /// 99999.00 where missing.
    #[arg(long)]
    pub partial_days: bool,
}

impl PublishFlags {
    /// The options the writers take.
    ///
    /// # Errors
    /// A publication date that is not a date.
    pub fn options(&self) -> Result<imagcdf::CdfOptions> {
        Ok(imagcdf::CdfOptions {
            publication_date_ns: imagcdf::publication_date(self.publication_date.as_deref())?,
            partial_days: self.partial_days,
            level: None,
            claim: level::Claim::default(),
            span: None,
        })
    }
}

/// The publication level and the standard claimed (`run`, `correct`, `minute`, `convert`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LevelFlags {
    /// The INTERMAGNET publication level the files carry: 2 adjusted (IAGA-2002 `Data Type`
    /// provisional, file letter p), 3 quasi-definitive (q), 4 definitive (d); ImagCDF's
    /// `PublicationLevel` and file-name digit. A label the observatory assigns. Default: 2
    /// for `run` and `correct`, the input's own for `minute` and `convert`.
    #[arg(long, value_name = "2|3|4", value_parser = clap::value_parser!(u8).range(2..=4))]
    pub publication_level: Option<u8>,
    /// The producer's claim of conformity to the INTERMAGNET standard of the product, written
    /// as ImagCDF's `StandardLevel` and `StandardName` in the files a standard covers (1-s and
    /// 1-min definitive, 1-min quasi-definitive); the others say `None`.
    #[arg(long, value_enum, default_value_t, value_name = "none|partial|full")]
    pub standard_level: level::StandardLevel,
    /// With `--standard-level partial`: the sections of the standard met, as the manual
    /// names them (e.g. `IMOM-01,IMOM-16`), written as `PartialStandDesc`.
    #[arg(long, value_name = "TEXT")]
    pub partial_standard: Option<String>,
}

impl LevelFlags {
    /// The level these flags ask for, else `default` (`None`: each input's own).
    pub fn level(&self, default: Option<level::Level>) -> Option<level::Level> {
        self.publication_level
            .and_then(level::Level::of_number)
            .or(default)
    }

    /// `options` with the level (else `default`) and the claim.
    ///
    /// # Errors
    /// `--standard-level partial` without `--partial-standard`, or the text without it.
    pub fn apply(
        &self,
        options: imagcdf::CdfOptions,
        default: Option<level::Level>,
    ) -> Result<imagcdf::CdfOptions> {
        let partial = self.standard_level == level::StandardLevel::Partial;
        match (partial, &self.partial_standard) {
            (true, None) => anyhow::bail!(
                "--standard-level partial needs --partial-standard TEXT: the sections of the standard the data meet (e.g. IMOM-01,IMOM-16)"
            ),
            (false, Some(_)) => anyhow::bail!(
                "--partial-standard describes a partial claim: it needs --standard-level partial"
            ),
            _ => {}
        }
        Ok(imagcdf::CdfOptions {
            level: self.level(default),
            claim: level::Claim {
                level: self.standard_level,
                partial: self.partial_standard.clone(),
            },
            ..options
        })
    }
}

/// The calibration file of a run.
pub const CALIBRATION_JSON: &str = "calibration.json";
/// The baselines of every spot.
pub const BASELINES_CSV: &str = "baselines.csv";
/// The daily quality checks.
pub const QUALITY_CSV: &str = "quality.csv";
/// The state estimate at each spot (`--estimator state`).
pub const STATES_CSV: &str = "states.csv";
/// The directory of corrected daily files.
pub const CORRECTED_DIR: &str = "corrected";
/// The directory of one-minute values of the corrected field (from a 1-s record).
pub const CORRECTED_MINUTE_DIR: &str = "corrected-minute";
/// The directory of ImagCDF files of the corrected field (`--imagcdf`).
pub const IMAGCDF_DIR: &str = "imagcdf";
/// The directory of pictures.
pub const PLOTS_DIR: &str = "plots";

/// A staging directory inside the output directory: outputs appear in place only when the
/// whole job succeeded.
pub struct Staging {
    out: PathBuf,
    dir: PathBuf,
    committed: bool,
}

impl Staging {
    /// Creates `out` if needed and a fresh staging directory inside it.
    ///
    /// # Errors
    /// I/O errors, naming the directory.
    pub fn new(out: &Path) -> Result<Staging> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let dir = out.join(format!(".geomag-partial-{}", std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("cannot clear {}", dir.display()))?;
        }
        std::fs::create_dir(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(Staging {
            out: out.to_path_buf(),
            dir,
            committed: false,
        })
    }

    /// Where to write a staged output.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Writes a staged file.
    ///
    /// # Errors
    /// I/O errors, naming the file.
    pub fn write(&self, name: &str, contents: &str) -> Result<()> {
        let path = self.path(name);
        std::fs::write(&path, contents).with_context(|| format!("cannot write {}", path.display()))
    }

    /// Where a staged path will be once committed.
    pub fn final_path(&self, staged: &Path) -> PathBuf {
        self.out
            .join(staged.strip_prefix(&self.dir).unwrap_or(staged))
    }

    /// Moves every staged output into place (replacing older ones of the same name).
    ///
    /// # Errors
    /// I/O errors, naming the file.
    pub fn commit(mut self) -> Result<()> {
        for entry in std::fs::read_dir(&self.dir)? {
            let entry = entry?;
            let target = self.out.join(entry.file_name());
            if target.is_dir() {
                std::fs::remove_dir_all(&target)
                    .with_context(|| format!("cannot replace {}", target.display()))?;
            }
            std::fs::rename(entry.path(), &target)
                .with_context(|| format!("cannot move {} into place", target.display()))?;
        }
        std::fs::remove_dir(&self.dir)?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// The value of `all` whose file name is `name` (`as_str` gives each one's name).
fn named<T: Copy>(all: &[T], name: &str, as_str: impl Fn(T) -> &'static str) -> Option<T> {
    all.iter().copied().find(|v| as_str(*v) == name)
}

/// A number as a CSV field: its shortest exact text, empty when it is not finite (no value).
pub fn csv_number(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        String::new()
    }
}
