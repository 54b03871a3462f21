//! `geomag minute`: one-minute values of 1-s IAGA-2002 files, filtered the INTERMAGNET way
//! (`geomag_calibration::minute`), one file per UTC day, each element at its own cadence (a
//! scalar every 5, 10, 30 or 60 s). Consecutive days given together are filtered across
//! midnight; a 1-minute (or other) input is refused, and so is an element at another cadence or
//! with a sample more than 0.5 s off its grid.

use crate::inputs::files;
use crate::outputs::{minute, LevelFlags, PublishFlags, Staging};
use anyhow::{anyhow, bail, Result};
use geomag_formats::iaga2002::{self, IagaFile, IagaHeader, MISSING, NOT_RECORDED};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Flags of `geomag minute`.
#[derive(Debug, Clone, clap::Args)]
pub struct MinuteFlags {
    /// 1-s IAGA-2002 files (one or more days, one or more stations).
    #[arg(value_name = "FILE", required = true)]
    pub files: Vec<PathBuf>,
    /// Output directory of the one-minute files.
    #[arg(long)]
    pub out: PathBuf,
    /// The elements written: `XYZF` as the input, or `XYZG` with G = ΔF = |X, Y, Z| − F of
    /// each second, filtered like the others (an XYZF input).
    #[arg(long, default_value = "XYZF", value_parser = ["XYZF", "XYZG"])]
    pub elements: String,
    /// Publication date and day coverage.
    #[command(flatten)]
    pub publish: PublishFlags,
    /// Publication level (default: the input's `Data Type`) and standard claim.
    #[command(flatten)]
    pub level: LevelFlags,
}

/// One station's 1-s record, from one or more files.
struct Record {
    header: IagaHeader,
    rows: BTreeMap<i64, [f64; 4]>,
    /// Columns with a value somewhere (else written as not recorded).
    recorded: [bool; 4],
}

/// Runs `geomag minute`: returns the files written.
///
/// # Errors
/// An unreadable or malformed file (naming it), an input that is not 1-s, two files of one
/// station disagreeing on the elements, or an output that cannot be written. Nothing is
/// written then.
pub fn minute(flags: &MinuteFlags) -> Result<Vec<PathBuf>> {
    let mut records: BTreeMap<String, Record> = BTreeMap::new();
    let with_g = flags.elements == "XYZG";
    for path in &flags.files {
        let mut file = read(path)?;
        if with_g {
            to_delta_f(path, &mut file)?;
        }
        let code = file
            .header_value("IAGA Code")
            .map(str::to_ascii_uppercase)
            .unwrap_or_else(|| file.header.station.clone());
        let record = records.entry(code).or_insert_with(|| Record {
            header: file.header.clone(),
            rows: BTreeMap::new(),
            recorded: [false; 4],
        });
        if record.header.elements != file.header.elements {
            bail!(
                "{}: elements {} where an earlier file of {} has {}",
                path.display(),
                file.header.elements.join(""),
                record.header.station,
                record.header.elements.join("")
            );
        }
        for (t, row) in file.times_ns.iter().zip(&file.values) {
            // A day given twice (or overlapping files): the first file's value stands.
            record.rows.entry(*t).or_insert(*row);
            for c in 0..4 {
                record.recorded[c] |= row[c].is_finite();
            }
        }
    }
    let options = flags.level.apply(flags.publish.options()?, None)?;
    let staging = Staging::new(&flags.out)?;
    let mut written = Vec::new();
    for record in records.values() {
        let (times, values): (Vec<i64>, Vec<[f64; 4]>) =
            record.rows.iter().map(|(t, v)| (*t, *v)).unzip();
        let fills = record
            .recorded
            .map(|recorded| if recorded { MISSING } else { NOT_RECORDED });
        written.extend(minute::write_daily(
            &staging.path(""),
            &record.header,
            &times,
            &values,
            fills,
            &options,
        )?);
    }
    let written = written.iter().map(|p| staging.final_path(p)).collect();
    staging.commit()?;
    Ok(written)
}

/// Replaces F by G = ΔF in an XYZF record (the `Reported` header follows).
fn to_delta_f(path: &Path, file: &mut IagaFile) -> Result<()> {
    let elements: Vec<String> = file
        .header
        .elements
        .iter()
        .map(|e| e.to_ascii_uppercase())
        .collect();
    if elements != ["X", "Y", "Z", "F"] {
        bail!(
            "{}: elements {}: --elements XYZG needs an XYZF record",
            path.display(),
            file.header.elements.join("")
        );
    }
    for row in &mut file.values {
        row[3] = geomag_calibration::delta_f(&[row[0], row[1], row[2]], row[3]);
    }
    file.header.elements[3] = "G".to_string();
    for (key, value) in &mut file.header.fields {
        if key.eq_ignore_ascii_case("Reported") {
            *value = "XYZG".to_string();
        }
    }
    Ok(())
}

/// Reads a 1-s IAGA-2002 file.
fn read(path: &Path) -> Result<IagaFile> {
    let text = files::read_text(path)?;
    if !iaga2002::looks_like(&text) {
        bail!("{}: not an IAGA-2002 file", path.display());
    }
    let file = IagaFile::parse(&text).map_err(|e| anyhow!(e.in_file(path)))?;
    let interval = file
        .interval_ns()
        .ok_or_else(|| anyhow!("{}: fewer than two samples", path.display()))?;
    if !minute::is_one_second(interval) {
        bail!(
            "{}: a {} record: `geomag minute` filters 1-second data into 1-minute values",
            path.display(),
            iaga2002::interval_text(interval)
        );
    }
    let header = IagaHeader {
        fields: Vec::new(),
        comments: Vec::new(),
        station: file.header.station.clone(),
        elements: file.header.elements.clone(),
    };
    minute::cadences(&header, &file.times_ns, &file.values)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(file)
}
