//! `geomag convert`: IAGA-2002 ⇄ ImagCDF 1.3 (the mapping: [`crate::outputs::imagcdf`]).

use crate::inputs::files;
use crate::outputs::imagcdf::{file_name, from_iaga2002, to_iaga2002};
use crate::outputs::{LevelFlags, PublishFlags, Staging};
use anyhow::{anyhow, Context, Result};
use geomag_formats::iaga2002::IagaFile;
use geomag_formats::imagcdf;
use std::path::PathBuf;

/// Flags of `geomag convert`.
#[derive(Debug, Clone, clap::Args)]
pub struct ConvertFlags {
    /// IAGA-2002 files (to imagcdf) or ImagCDF files (to iaga2002).
    #[arg(value_name = "FILE", required = true)]
    pub files: Vec<PathBuf>,
    /// The format written.
    #[arg(long, value_parser = ["imagcdf", "iaga2002"])]
    pub to: String,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Publication date and day coverage.
    #[command(flatten)]
    pub publish: PublishFlags,
    /// Publication level (default: the input's own) and standard claim.
    #[command(flatten)]
    pub level: LevelFlags,
}

/// Runs `geomag convert`: returns the files written.
///
/// # Errors
/// An unreadable or malformed input (naming it) or an output that cannot be written; nothing
/// is written then.
pub fn convert(flags: &ConvertFlags) -> Result<Vec<PathBuf>> {
    let options = flags.level.apply(flags.publish.options()?, None)?;
    let mut outputs: Vec<(String, Vec<u8>)> = Vec::new();
    for path in &flags.files {
        if flags.to == "imagcdf" {
            let text = files::read_text(path)?;
            let file = IagaFile::parse(&text).map_err(|e| anyhow!(e.in_file(path)))?;
            for cdf in from_iaga2002(&file, &[], &options) {
                let bytes = imagcdf::write(&cdf).map_err(|e| anyhow!(e.in_file(path)))?;
                outputs.push((file_name(&cdf), bytes));
            }
        } else {
            let bytes =
                std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
            let cdf = imagcdf::read(&bytes).map_err(|e| anyhow!(e.in_file(path)))?;
            outputs.extend(
                to_iaga2002(&cdf, options.partial_days, options.level)
                    .with_context(|| path.display().to_string())?,
            );
        }
    }
    let staging = Staging::new(&flags.out)?;
    let mut written = Vec::new();
    for (name, bytes) in outputs {
        let path = staging.path(&name);
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {name}"))?;
        written.push(staging.final_path(&path));
    }
    staging.commit()?;
    Ok(written)
}
