//! `geomag compare A B --out DIR`: two publications of the same field (IAGA-2002 or ImagCDF
//! files, or directories of them), A − B matched by time, per UTC day and month
//! ([`geomag_calibration::compare`]), and INTERMAGNET's quasi-definitive verdict per month.

use crate::inputs::files;
use crate::outputs::imagcdf::to_iaga2002;
use crate::outputs::Staging;
use anyhow::{anyhow, bail, Context, Result};
use geomag_calibration::compare::{
    differences, normalised_rms, period_stats, qd_verdicts, MonthVerdict, Period, PeriodStats,
    QD_MONTHLY_MEAN_TOLERANCE_NT,
};
use geomag_formats::iaga2002::{IagaFile, VectorFrame};
use geomag_formats::imagcdf;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Exit status of `compare` when a month fails the quasi-definitive criterion.
pub const QD_FAILED_STATUS: u8 = 3;

/// The per-day differences.
pub const DAILY_CSV: &str = "daily.csv";
/// The per-month differences.
pub const MONTHLY_CSV: &str = "monthly.csv";

/// Flags of `geomag compare`.
#[derive(Debug, Clone, clap::Args)]
pub struct CompareFlags {
    /// The first publication (e.g. quasi-definitive): an IAGA-2002 or ImagCDF file, or a
    /// directory of them.
    #[arg(value_name = "A")]
    pub a: PathBuf,
    /// The second (e.g. definitive), the same way; the differences are A − B.
    #[arg(value_name = "B")]
    pub b: PathBuf,
    /// Output directory (`daily.csv`, `monthly.csv`).
    #[arg(long)]
    pub out: PathBuf,
    /// A's `uncertainty/` (the per-minute 1σ `run` and `correct` write): print the RMS of the
    /// differences over A's predicted σ, per component.
    #[arg(long, value_name = "DIR")]
    pub uncertainty: Option<PathBuf>,
}

/// What `compare` found.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// The files written.
    pub written: Vec<PathBuf>,
    /// Per month, the monthly means and the verdict.
    pub months: Vec<MonthVerdict>,
    /// Instants compared.
    pub instants: usize,
    /// With `--uncertainty`: per component, the RMS of A − B over A's σ and the instants it
    /// covers.
    pub normalised: Option<([f64; 3], [usize; 3])>,
}

impl Comparison {
    /// The verdict lines printed, one per month.
    pub fn verdict_lines(&self) -> Vec<String> {
        self.months
            .iter()
            .map(|m| {
                format!(
                    "{}: monthly mean of A - B X {:+.3} Y {:+.3} Z {:+.3} nT: {} (INTERMAGNET quasi-definitive: within {QD_MONTHLY_MEAN_TOLERANCE_NT} nT in X, Y and Z)",
                    m.month,
                    m.means[0],
                    m.means[1],
                    m.means[2],
                    if m.passes { "passes" } else { "FAILS" }
                )
            })
            .collect()
    }

    /// The line of `--uncertainty`, if asked.
    pub fn normalised_line(&self) -> Option<String> {
        let (rms, n) = self.normalised?;
        Some(format!(
            "RMS of (A - B)/sigma(A) X {:.3} Y {:.3} Z {:.3} over {}, {}, {} instants (1 when A's uncertainty is honest and B is much better known; above 1: A's sigma is too small or B's errors count too)",
            rms[0], rms[1], rms[2], n[0], n[1], n[2]
        ))
    }

    /// Whether every month passes.
    pub fn passes(&self) -> bool {
        self.months.iter().all(|m| m.passes)
    }
}

/// A command outcome that is not an error but has an exit status of its own.
#[derive(Debug)]
pub struct ExitStatus {
    /// The process's exit status.
    pub code: u8,
    /// What it means, printed on stderr.
    pub message: String,
}

impl std::fmt::Display for ExitStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ExitStatus {}

/// Runs `geomag compare`.
///
/// # Errors
/// An unreadable or malformed input (naming it), inputs that are not X, Y, Z (or H, D, Z)
/// publications of one cadence, no instant in common, or an output that cannot be written;
/// nothing is written then.
pub fn compare(flags: &CompareFlags) -> Result<Comparison> {
    let (a, a_interval) = load_set(&flags.a)?;
    let (b, b_interval) = load_set(&flags.b)?;
    if a_interval != b_interval {
        bail!(
            "{} is sampled every {} s and {} every {} s: compare publications of one cadence",
            flags.a.display(),
            a_interval as f64 / 1e9,
            flags.b.display(),
            b_interval as f64 / 1e9
        );
    }
    let diffs = differences(&a, &b);
    if diffs.is_empty() {
        bail!(
            "{} and {} have no instant with values in common",
            flags.a.display(),
            flags.b.display()
        );
    }
    let normalised = match &flags.uncertainty {
        Some(dir) => {
            let sigma = read_uncertainty(dir)?;
            let minute = geomag_messages::time::NANOS_PER_MINUTE;
            Some(normalised_rms(&diffs, |t| {
                sigma.get(&(t.div_euclid(minute) * minute)).copied()
            }))
        }
        None => None,
    };
    let daily = period_stats(&diffs, Period::Day);
    let monthly = period_stats(&diffs, Period::Month);
    let staging = Staging::new(&flags.out)?;
    staging.write(DAILY_CSV, &stats_csv(&daily))?;
    staging.write(MONTHLY_CSV, &stats_csv(&monthly))?;
    let written = [DAILY_CSV, MONTHLY_CSV]
        .map(|name| staging.final_path(&staging.path(name)))
        .to_vec();
    staging.commit()?;
    Ok(Comparison {
        written,
        months: qd_verdicts(&monthly),
        instants: diffs.len(),
        normalised,
    })
}

/// The per-minute σ of an `uncertainty/` directory (its `.csv` files), by minute start.
fn read_uncertainty(dir: &Path) -> Result<std::collections::BTreeMap<i64, [f64; 3]>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!(
            "{}: no uncertainty CSV (time,sigma_x,sigma_y,sigma_z)",
            dir.display()
        );
    }
    let mut sigma = std::collections::BTreeMap::new();
    for path in paths {
        let text = files::read_text(&path)?;
        let table =
            geomag_formats::csv::read_table(&text).map_err(|e| anyhow!(e.in_file(&path)))?;
        let names = ["time", "sigma_x", "sigma_y", "sigma_z"];
        let Some(cols) = table.columns(&names) else {
            bail!(
                "{}:{}: expected the columns time,sigma_x,sigma_y,sigma_z",
                path.display(),
                table.header_line
            );
        };
        for (line, fields) in &table.rows {
            let t = geomag_messages::time::parse_iso(&fields[cols[0]])
                .map_err(|e| anyhow!("{}:{line}: field time: {e}", path.display()))?;
            let mut row = [f64::NAN; 3];
            for c in 0..3 {
                let text = fields[cols[c + 1]].trim();
                if !text.is_empty() {
                    row[c] = text.parse().map_err(|_| {
                        anyhow!(
                            "{}:{line}: field {}: not a number: {text:?}",
                            path.display(),
                            names[c + 1]
                        )
                    })?;
                }
            }
            sigma.insert(t, row);
        }
    }
    Ok(sigma)
}

/// `period,component,mean,sd,max_abs,n` (nT; an empty sd for a single value).
fn stats_csv(stats: &[PeriodStats]) -> String {
    let mut s = String::from("period,component,mean,sd,max_abs,n\n");
    for p in stats {
        let sd = if p.sd.is_nan() {
            String::new()
        } else {
            format!("{:.4}", p.sd)
        };
        let _ = writeln!(
            s,
            "{},{},{:.4},{sd},{:.4},{}",
            p.period,
            ["X", "Y", "Z"][p.component],
            p.mean,
            p.max_abs,
            p.n
        );
    }
    s
}

/// A publication's X, Y, Z (nT) at each instant, in time order.
type Series = Vec<(i64, [f64; 3])>;

/// The series of a file or of a directory's IAGA-2002 and ImagCDF files (other files in a
/// directory are passed over), with its sample interval (ns).
fn load_set(path: &Path) -> Result<(Series, i64)> {
    let files: Vec<PathBuf> = if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .with_context(|| format!("cannot read the directory {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && publication_kind(p).is_some())
            .collect();
        files.sort();
        if files.is_empty() {
            bail!("{} holds no IAGA-2002 or ImagCDF file", path.display());
        }
        files
    } else {
        vec![path.to_path_buf()]
    };
    let mut series = Vec::new();
    let mut interval = None;
    for file in &files {
        for iaga in read_publication(file)? {
            let frame = VectorFrame::from_elements(&iaga.header.elements);
            if !matches!(
                (frame, iaga.header.elements[0].as_str()),
                (VectorFrame::AsIs, "X") | (VectorFrame::HdzToCartesian, _)
            ) {
                bail!(
                    "{}: elements {}{}{} are not X, Y, Z or H, D, Z: compare takes publications of the field, not a variometer's own components",
                    file.display(),
                    iaga.header.elements[0],
                    iaga.header.elements[1],
                    iaga.header.elements[2]
                );
            }
            let step = iaga
                .interval_ns()
                .ok_or_else(|| anyhow!("{}: fewer than two samples", file.display()))?;
            if interval.is_some_and(|i| i != step) {
                bail!(
                    "{}: another cadence than the set's other files",
                    file.display()
                );
            }
            interval = Some(step);
            series.extend(
                iaga.times_ns
                    .iter()
                    .zip(&iaga.values)
                    .map(|(t, row)| (*t, frame.uvw(row))),
            );
        }
    }
    series.sort_by_key(|(t, _)| *t);
    series.dedup_by_key(|(t, _)| *t);
    Ok((series, interval.expect("at least one file read")))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Iaga2002,
    ImagCdf,
}

/// What a file is, from its first bytes (the CDF magic number, or IAGA-2002's `Format` line).
fn publication_kind(path: &Path) -> Option<Kind> {
    let bytes = std::fs::read(path).ok()?;
    if bytes.starts_with(&[0xCD, 0xF3, 0x00, 0x01]) {
        return Some(Kind::ImagCdf);
    }
    let text = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]);
    geomag_formats::iaga2002::looks_like(&text).then_some(Kind::Iaga2002)
}

/// The IAGA-2002 days of a file (an ImagCDF file converted as `geomag convert` does).
fn read_publication(path: &Path) -> Result<Vec<IagaFile>> {
    match publication_kind(path) {
        Some(Kind::ImagCdf) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
            let cdf = imagcdf::read(&bytes).map_err(|e| anyhow!(e.in_file(path)))?;
            to_iaga2002(&cdf, true, None)
                .with_context(|| path.display().to_string())?
                .into_iter()
                .map(|(name, text)| {
                    IagaFile::parse(&String::from_utf8_lossy(&text))
                        .map_err(|e| anyhow!("{} ({name}): {e}", path.display()))
                })
                .collect()
        }
        _ => {
            let text = files::read_text(path)?;
            Ok(vec![
                IagaFile::parse(&text).map_err(|e| anyhow!(e.in_file(path)))?
            ])
        }
    }
}
