//! `<CODE><YYYY>.blv`: the INTERMAGNET baseline file, format IBFV2.00, one per year of a run —
//! the observed baselines of the spots the adopted baseline was fitted to, the adopted baseline
//! of every day of the year, and comments naming the method and the matrix. Written and read
//! back.
//!
//! The grammar: a header `COMP HHHHH FFFFF IDC YEAR`; observed lines `DDD` and four values
//! (F9.2: X, Y, Z and the scalar F baseline), 43 characters; `*`; adopted lines, one per day of
//! the year, `DDD`, four values, ΔF (F7.2) and the discontinuity marker `c`/`d`, 53
//! characters; `*`; comments of at most 53 characters. 99999.00 is missing, 88888.00 (888.00
//! for ΔF) not observed.

use anyhow::{bail, Context, Result};
use geomag_calibration::state_space::Track;
use geomag_calibration::PiecewiseBaseline;
use geomag_messages::time::{self, Civil, NANOS_PER_DAY, NANOS_PER_HOUR};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A missing value.
pub const MISSING: f64 = 99999.0;
/// A component that is not observed.
pub const NOT_OBSERVED: f64 = 88888.0;
/// ΔF missing.
pub const DELTA_F_MISSING: f64 = 999.0;
/// ΔF not observed.
pub const DELTA_F_NOT_OBSERVED: f64 = 888.0;
/// The comment defining the F baseline and ΔF columns.
const F_BASELINE_COMMENT: &str = "F baseline: absolute F - scalar F, no pier correction; adopted: the mean of the observed. Delta F: daily mean of |X, Y, Z| - F.";
/// Longest comment line.
pub const COMMENT_WIDTH: usize = 53;

/// One observed baseline: a spot's absolute value minus the calibrated variometer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observed {
    /// The spot's instant (ns).
    pub t_ns: i64,
    /// X, Y, Z baselines: spot − M·v (nT).
    pub xyz: [f64; 3],
    /// Absolute F − scalar F, no pier correction (nT); NaN when missing.
    pub f: f64,
}

/// The adopted baseline a file's daily lines take at noon.
#[derive(Debug, Clone, Copy)]
pub enum Adopted<'a> {
    /// The window's: a fit of the observed baselines, one piece between jumps.
    Pieces(&'a PiecewiseBaseline),
    /// The state estimate's: the smoothed b(t), the field at u_ref (continuous: no `d`).
    States(&'a Track),
}

impl Adopted<'_> {
    /// X, Y, Z at `t_ns` (nT).
    pub fn at(&self, t_ns: i64) -> [f64; 3] {
        match self {
            Adopted::Pieces(pieces) => pieces.at(t_ns),
            Adopted::States(track) => track.state_at(t_ns).map(|s| s[3]),
        }
    }

    /// Whether the day starting at `day_start_ns` is marked `d` ([`is_step_day`]).
    pub fn is_step_day(&self, day_start_ns: i64) -> bool {
        match self {
            Adopted::Pieces(pieces) => is_step_day(pieces, day_start_ns),
            Adopted::States(_) => false,
        }
    }
}

/// What the files of a run are made of.
pub struct Baselines<'a> {
    /// IAGA code.
    pub station: &'a str,
    /// The observed baselines, in time order.
    pub observed: &'a [Observed],
    /// The adopted baseline of X, Y, Z.
    pub adopted: Adopted<'a>,
    /// First and last instants of the record: days outside get 99999.00.
    pub span_ns: (i64, i64),
    /// Whether the record carries a scalar F (else F baselines and ΔF are not observed).
    pub has_scalar: bool,
    /// ΔF mean per UTC day (day start → nT).
    pub delta_f_by_day: &'a BTreeMap<i64, f64>,
    /// Annual means of H and F of the corrected field per year (nT).
    pub annual_means: &'a BTreeMap<i64, (f64, f64)>,
    /// The comment section's text (wrapped to 53 characters).
    pub comments: &'a [String],
}

/// The file name of a year: `<CODE><YYYY>.blv`.
pub fn file_name(station: &str, year: i64) -> String {
    format!("{}{year:04}.blv", station.to_ascii_uppercase())
}

/// Writes one file per year the record spans into `dir`; the paths written.
///
/// # Errors
/// An I/O error naming the file.
pub fn write(dir: &Path, baselines: &Baselines<'_>) -> Result<Vec<PathBuf>> {
    let first = Civil::from_nanos(baselines.span_ns.0).year;
    let last = Civil::from_nanos(baselines.span_ns.1).year;
    let mut written = Vec::new();
    for year in first..=last {
        let path = dir.join(file_name(baselines.station, year));
        std::fs::write(&path, to_text(baselines, year))
            .with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// A value as written: missing when not finite.
fn value(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        MISSING
    }
}

/// The text of one year's file (CR LF line ends).
pub fn to_text(b: &Baselines<'_>, year: i64) -> String {
    let mut out = String::new();
    let mut line = |text: String| {
        out.push_str(&text);
        out.push_str("\r\n");
    };
    let (h, f) = b
        .annual_means
        .get(&year)
        .copied()
        .unwrap_or((MISSING, MISSING));
    line(format!(
        "XYZF {:5.0} {:5.0} {} {year:04}",
        value(h),
        value(f),
        b.station.to_ascii_uppercase()
    ));
    let scalar = |f: f64| {
        if b.has_scalar {
            value(f)
        } else {
            NOT_OBSERVED
        }
    };
    for o in b
        .observed
        .iter()
        .filter(|o| Civil::from_nanos(o.t_ns).year == year)
    {
        let c = Civil::from_nanos(o.t_ns);
        line(format!(
            "{:03} {:9.2} {:9.2} {:9.2} {:9.2}",
            time::day_of_year(c.year, c.month, c.day),
            value(o.xyz[0]),
            value(o.xyz[1]),
            value(o.xyz[2]),
            scalar(o.f)
        ));
    }
    line("*".to_string());
    let adopted_f = adopted_scalar(b.observed, year);
    let first_day = time::days_from_civil(year, 1, 1);
    let days = if time::is_leap_year(year) { 366 } else { 365 };
    for d in 0..days {
        let start = (first_day + d) * NANOS_PER_DAY;
        let covered = start + NANOS_PER_DAY > b.span_ns.0 && start <= b.span_ns.1;
        let (xyz, f, delta_f) = if covered {
            let xyz = b.adopted.at(start + 12 * NANOS_PER_HOUR);
            let delta_f = if b.has_scalar {
                b.delta_f_by_day
                    .get(&start)
                    .copied()
                    .filter(|d| d.is_finite())
                    .unwrap_or(DELTA_F_MISSING)
            } else {
                DELTA_F_NOT_OBSERVED
            };
            (xyz.map(value), scalar(adopted_f), delta_f)
        } else {
            let f = if b.has_scalar { MISSING } else { NOT_OBSERVED };
            let delta_f = if b.has_scalar {
                DELTA_F_MISSING
            } else {
                DELTA_F_NOT_OBSERVED
            };
            ([MISSING; 3], f, delta_f)
        };
        let step = b.adopted.is_step_day(start);
        line(format!(
            "{:03} {:9.2} {:9.2} {:9.2} {:9.2} {:7.2} {}",
            d + 1,
            xyz[0],
            xyz[1],
            xyz[2],
            f,
            delta_f,
            if step { 'd' } else { 'c' }
        ));
    }
    line("*".to_string());
    line("Comments:".to_string());
    for comment in b.comments {
        for wrapped in wrap(comment, COMMENT_WIDTH) {
            line(wrapped);
        }
    }
    out
}

/// The adopted scalar baseline of `year` (nT): the mean of that year's observed F baselines,
/// NaN (99999.00 in the file) when the year has none.
pub fn adopted_scalar(observed: &[Observed], year: i64) -> f64 {
    let of_year: Vec<f64> = observed
        .iter()
        .filter(|o| Civil::from_nanos(o.t_ns).year == year)
        .map(|o| o.f)
        .filter(|f| f.is_finite())
        .collect();
    if of_year.is_empty() {
        return f64::NAN;
    }
    of_year.iter().sum::<f64>() / of_year.len() as f64
}

/// Whether the adopted line of the day starting at `day_start_ns` is the first whose value
/// (taken at noon) comes from a new piece of the adopted baseline: a step "between the
/// current day and the preceding one" (marker `d`). A piece starting after noon shows first
/// on the next day's line.
pub fn is_step_day(adopted: &PiecewiseBaseline, day_start_ns: i64) -> bool {
    let noon = day_start_ns + 12 * NANOS_PER_HOUR;
    adopted
        .pieces
        .iter()
        .filter_map(|p| p.from_ns)
        .any(|from| from > noon - NANOS_PER_DAY && from <= noon)
}

/// Words of `text` in lines of at most `width` characters.
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut current = String::new();
    for word in text.split_whitespace() {
        if !current.is_empty() && current.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::take(&mut current));
        }
        if !current.is_empty() {
            current.push(' ');
        }
        current.push_str(word);
    }
    if !current.is_empty() {
        lines.push(current);
    }
    lines
}

/// A parsed IBFV2.00 file.
#[derive(Debug, Clone, PartialEq)]
pub struct BlvFile {
    /// `XYZF`, `DIF`, `HDZF` or `UVZF`.
    pub components: String,
    /// Annual mean H and F (nT).
    pub annual_h: f64,
    /// Annual mean F (nT).
    pub annual_f: f64,
    /// IAGA code.
    pub station: String,
    /// Year.
    pub year: i64,
    /// Observed lines: day of year and four values.
    pub observed: Vec<(u32, [f64; 4])>,
    /// Adopted lines: day of year, four values, ΔF, discontinuity marker.
    pub adopted: Vec<(u32, [f64; 4], f64, char)>,
    /// Comment lines (after the second `*`).
    pub comments: Vec<String>,
}

/// Reads an IBFV2.00 file: the header, the observed section (43-character lines), the adopted
/// section (53-character lines, day numbers 1 to 365 or 366 in order, marker `c` or `d`) and
/// the comments.
///
/// # Errors
/// A line that does not follow the grammar, naming the line (1-based) and why.
pub fn parse(text: &str) -> Result<BlvFile> {
    let lines: Vec<&str> = text.lines().map(|l| l.trim_end_matches('\r')).collect();
    let at = |n: usize, why: &str| anyhow::anyhow!("line {}: {why}", n + 1);
    let header: Vec<&str> = lines
        .first()
        .ok_or_else(|| at(0, "empty file"))?
        .split_whitespace()
        .collect();
    let [components, h, f, station, year] = header.as_slice() else {
        bail!("line 1: expected `COMP HHHHH FFFFF IDC YEAR`");
    };
    if !["XYZF", "DIF", "HDZF", "UVZF"].contains(components) {
        bail!("line 1: components {components:?} is not XYZF, DIF, HDZF or UVZF");
    }
    let number = |n: usize, field: &str| -> Result<f64> {
        field
            .trim()
            .parse()
            .map_err(|_| at(n, &format!("not a number: {field:?}")))
    };
    let values = |n: usize, line: &str, count: usize| -> Result<Vec<f64>> {
        (0..count)
            .map(|k| number(n, &line[3 + 10 * k..13 + 10 * k]))
            .collect()
    };
    let mut file = BlvFile {
        components: components.to_string(),
        annual_h: number(0, h)?,
        annual_f: number(0, f)?,
        station: station.to_string(),
        year: year
            .parse()
            .map_err(|_| at(0, "the year is not a number"))?,
        observed: Vec::new(),
        adopted: Vec::new(),
        comments: Vec::new(),
    };
    let day = |n: usize, line: &str| -> Result<u32> {
        line.get(..3)
            .and_then(|d| d.trim().parse().ok())
            .filter(|d| (1..=366).contains(d))
            .ok_or_else(|| at(n, "the day of year is not 1 to 366"))
    };
    let mut n = 1;
    while n < lines.len() && lines[n].trim() != "*" {
        let line = lines[n];
        if line.len() != 43 {
            return Err(at(
                n,
                &format!("an observed line has 43 characters, not {}", line.len()),
            ));
        }
        let v = values(n, line, 4)?;
        file.observed
            .push((day(n, line)?, [v[0], v[1], v[2], v[3]]));
        n += 1;
    }
    if n == lines.len() {
        bail!("line {}: the first `*` is missing", n + 1);
    }
    n += 1;
    while n < lines.len() && lines[n].trim() != "*" {
        let line = lines[n];
        if line.len() != 53 {
            return Err(at(
                n,
                &format!("an adopted line has 53 characters, not {}", line.len()),
            ));
        }
        let v = values(n, line, 4)?;
        let delta_f = number(n, &line[43..51])?;
        let marker = line[51..].trim();
        let marker = match marker {
            "c" => 'c',
            "d" => 'd',
            _ => return Err(at(n, &format!("marker {marker:?} is not c or d"))),
        };
        let d = day(n, line)?;
        if d as usize != file.adopted.len() + 1 {
            return Err(at(
                n,
                &format!("day {d} where day {} is due", file.adopted.len() + 1),
            ));
        }
        file.adopted
            .push((d, [v[0], v[1], v[2], v[3]], delta_f, marker));
        n += 1;
    }
    if n == lines.len() {
        bail!("line {}: the second `*` is missing", n + 1);
    }
    let days = if time::is_leap_year(file.year) {
        366
    } else {
        365
    };
    if file.adopted.len() != days {
        bail!(
            "{} adopted days in {}, which has {days}",
            file.adopted.len(),
            file.year
        );
    }
    file.comments = lines[n + 1..].iter().map(|l| l.to_string()).collect();
    Ok(file)
}

/// [`parse`] of a file, naming it in the error.
///
/// # Errors
/// As [`parse`], or the file cannot be read.
pub fn read(path: &Path) -> Result<BlvFile> {
    let text = crate::inputs::files::read_text(path)?;
    parse(&text).with_context(|| path.display().to_string())
}

/// The comment section of a run: the method and the matrix.
pub fn comments(matrix_seq: u64, matrix: &[[f64; 3]; 3], adoption: &str) -> Vec<String> {
    let mut out = vec![
        "Written by geomag. Observed baselines are spot - M.v with the final matrix M below, so the data are M.v + baseline.".to_string(),
        format!(
            "Adopted baseline: a {adoption} least-squares fit of the observed baselines, one piece between jumps (d marks a new piece)."
        ),
        F_BASELINE_COMMENT.to_string(),
        format!("M (rows to X, Y, Z from U, V, W), seq {matrix_seq}:"),
    ];
    out.extend(matrix_lines(matrix.iter().copied()));
    out
}

/// A matrix's rows as comment lines, each coefficient `{:12.8}`.
fn matrix_lines(rows: impl IntoIterator<Item = [f64; 3]>) -> Vec<String> {
    rows.into_iter()
        .map(|row| {
            let mut text = String::new();
            for m in row {
                let _ = write!(text, " {m:12.8}");
            }
            text.trim_start().to_string()
        })
        .collect()
}

/// The comments of a file under the state estimate: its model, the columns' definitions, u_ref
/// and m at the record's end.
pub fn state_comments(track: &Track) -> Vec<String> {
    let [u, v, w] = track.reference;
    let end = track.points.last().map_or(0, |p| p.t_ns);
    let state = track.state_at(end);
    let mut out = vec![
        "Written by geomag under the state estimate: data = m(t).(u - u_ref) + baseline, m(t) and the baseline b(t) smoothed over the run's spots.".to_string(),
        "Observed baselines are spot - m(t).(u - u_ref) at the spot, the b(t) it implies; adopted: the smoothed b(t) at noon.".to_string(),
        F_BASELINE_COMMENT.to_string(),
        format!("u_ref (U, V, W): {u:.2} {v:.2} {w:.2} nT. m (rows to X, Y, Z from U, V, W) at the last spot:"),
    ];
    out.extend(matrix_lines(state.map(|row| [row[0], row[1], row[2]])));
    // The adopted baseline's uncertainty: b(t)'s 1σ at each noon of the run, the largest.
    let first_noon =
        track.points[0].t_ns.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY + 12 * NANOS_PER_HOUR;
    let largest = (0..)
        .map(|d| first_noon + d * NANOS_PER_DAY)
        .take_while(|noon| *noon <= end + NANOS_PER_DAY)
        .map(|noon| track.covariance_at(noon).map(|c| c[3][3].max(0.0).sqrt()))
        .fold([0.0f64; 3], |a, b| [0, 1, 2].map(|k| a[k].max(b[k])));
    out.push(format!(
        "Adopted baseline uncertainty (1 sigma of b(t) at noon, the largest of the run): X {:.3} Y {:.3} Z {:.3} nT.",
        largest[0], largest[1], largest[2]
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    use geomag_calibration::{AdoptedBaseline, AdoptionModel, BaselinePiece};

    fn constant(xyz: [f64; 3], from_ns: i64, to_ns: i64) -> AdoptedBaseline {
        AdoptedBaseline {
            model: AdoptionModel::Constant,
            coefficients: xyz.map(|v| vec![v]),
            valid_start_ns: from_ns,
            valid_end_ns: to_ns,
        }
    }

    /// Day `doy` (1-based) of `year` at `hour`:00 UTC (ns).
    fn at(year: i64, doy: i64, hour: i64) -> i64 {
        (time::days_from_civil(year, 1, 1) + doy - 1) * NANOS_PER_DAY + hour * NANOS_PER_HOUR
    }

    /// Two years of spots, the new piece from 18:00 on day 100 of 2020; scalar baselines of
    /// 1.0 nT in 2020 and 3.0 nT in 2021.
    fn two_years() -> String {
        let jump = at(2020, 100, 18);
        let adopted = PiecewiseBaseline {
            pieces: vec![
                BaselinePiece {
                    from_ns: None,
                    baseline: constant([10.0, 20.0, 30.0], at(2020, 1, 0), jump),
                },
                BaselinePiece {
                    from_ns: Some(jump),
                    baseline: constant([15.0, 20.0, 30.0], jump, at(2021, 365, 0)),
                },
            ],
        };
        let observed: Vec<Observed> = [(2020, 50, 1.5), (2020, 200, 0.5), (2021, 10, 3.0)]
            .into_iter()
            .map(|(year, doy, f)| Observed {
                t_ns: at(year, doy, 12),
                xyz: [10.0, 20.0, 30.0],
                f,
            })
            .collect();
        let means = BTreeMap::from([(2020, (20_000.0, 48_000.0))]);
        let delta_f = BTreeMap::new();
        let comments = vec!["test".to_string()];
        to_text(
            &Baselines {
                station: "TST",
                observed: &observed,
                adopted: Adopted::Pieces(&adopted),
                span_ns: (at(2020, 1, 0), at(2021, 365, 0)),
                has_scalar: true,
                delta_f_by_day: &delta_f,
                annual_means: &means,
                comments: &comments,
            },
            2020,
        )
    }

    #[test]
    fn a_piece_from_18h_is_marked_on_the_next_days_line() {
        let file = parse(&two_years()).unwrap();
        let marked: Vec<u32> = file
            .adopted
            .iter()
            .filter(|(_, _, _, m)| *m == 'd')
            .map(|(d, ..)| *d)
            .collect();
        assert_eq!(marked, vec![101]);
        // The values change on the marked line, not before.
        let x = |doy: u32| file.adopted[doy as usize - 1].1[0];
        assert_eq!((x(100), x(101)), (10.0, 15.0));
    }

    #[test]
    fn a_piece_from_noon_or_before_is_marked_on_its_own_day() {
        let day = at(2020, 100, 0);
        let piece = |from: i64| PiecewiseBaseline {
            pieces: vec![
                BaselinePiece {
                    from_ns: None,
                    baseline: constant([0.0; 3], day, day),
                },
                BaselinePiece {
                    from_ns: Some(from),
                    baseline: constant([1.0; 3], day, day),
                },
            ],
        };
        let noon = day + 12 * NANOS_PER_HOUR;
        assert!(is_step_day(&piece(noon), day));
        assert!(!is_step_day(&piece(noon), day + NANOS_PER_DAY));
        assert!(is_step_day(&piece(day), day));
        assert!(!is_step_day(&piece(noon + 1), day));
        assert!(is_step_day(&piece(noon + 1), day + NANOS_PER_DAY));
    }

    #[test]
    fn the_adopted_scalar_baseline_is_the_years_own() {
        let file = parse(&two_years()).unwrap();
        assert!(file.adopted.iter().all(|(_, v, _, _)| v[3] == 1.0));
    }

    #[test]
    fn comments_wrap_at_53_characters() {
        let long = "word ".repeat(40);
        let lines = wrap(&long, COMMENT_WIDTH);
        assert!(lines.len() > 2);
        assert!(lines.iter().all(|l| l.chars().count() <= COMMENT_WIDTH));
        assert_eq!(lines.join(" "), long.trim());
    }
}
