//! `states.csv`: the state estimate of a run (`--estimator state`), one row per spot it used
//! (the first row is the start, at the last start-up spot): the time, `u_ref`, and per
//! component X, Y, Z the filtered (from the spots up to the row) and smoothed (from all the
//! spots) state — m1, m2, m3 (dimensionless) and b, the field at `u_ref` (nT) — with their 1-σ
//! standard errors; then the smoothed covariances off the diagonal (`x_cov_m1_b_smoothed`: of m1
//! and b) and the random walks' rates (`offset_drift_nt_per_sqrt_day`,
//! `matrix_drift_per_sqrt_day`), which give the per-sample uncertainty between rows. `geomag
//! correct --states` applies its smoothed columns as `run` does: linear in time between rows,
//! the end rows' values beyond them (a file without the covariance columns reads with the
//! diagonal only and no drift). Numbers are written in Rust's shortest round-trip form, so a
//! file reads back to the same bits.

use anyhow::{anyhow, bail, Result};
use geomag_calibration::state_space::{Posterior, Scale, Track, TrackPoint};
use geomag_messages::time::{format_iso, parse_iso};
use std::fmt::Write as _;
use std::path::Path;

const COMPONENTS: [&str; 3] = ["x", "y", "z"];
const STATES: [&str; 4] = ["m1", "m2", "m3", "b"];
const KINDS: [&str; 2] = ["filtered", "smoothed"];

/// The pairs (i, j), i < j, of the off-diagonal covariance columns.
const OFF_DIAGONAL: [(usize, usize); 6] = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];

/// The columns after the states and standard errors: the smoothed off-diagonal covariances and
/// the two drift rates.
fn covariance_header() -> Vec<String> {
    let mut names = Vec::new();
    for c in COMPONENTS {
        for (i, j) in OFF_DIAGONAL {
            names.push(format!("{c}_cov_{}_{}_smoothed", STATES[i], STATES[j]));
        }
    }
    names.push("offset_drift_nt_per_sqrt_day".to_string());
    names.push("matrix_drift_per_sqrt_day".to_string());
    names
}

/// The column names, in order.
pub fn header() -> Vec<String> {
    let mut names = vec![
        "time".to_string(),
        "u_ref_u_nt".to_string(),
        "u_ref_v_nt".to_string(),
        "u_ref_w_nt".to_string(),
    ];
    for c in COMPONENTS {
        for kind in KINDS {
            for s in STATES {
                names.push(format!("{c}_{s}_{kind}"));
            }
            for s in STATES {
                names.push(format!("{c}_{s}_{kind}_se"));
            }
        }
    }
    names
}

/// The file's text.
pub fn to_csv(track: &Track) -> String {
    let mut out = header().join(",");
    out.push(',');
    out.push_str(&covariance_header().join(","));
    out.push('\n');
    let offset_drift = track.drift_per_day[3].sqrt();
    let matrix_drift = track.drift_per_day[0].sqrt();
    let [u, v, w] = track.reference;
    for point in &track.points {
        let _ = write!(out, "{},{u},{v},{w}", format_iso(point.t_ns));
        for k in 0..3 {
            for posterior in [&point.filtered[k], &point.smoothed[k]] {
                for i in 0..4 {
                    let _ = write!(out, ",{}", posterior.mean[i]);
                }
                for i in 0..4 {
                    let _ = write!(out, ",{}", posterior.covariance[i][i].max(0.0).sqrt());
                }
            }
        }
        for k in 0..3 {
            for (i, j) in OFF_DIAGONAL {
                let _ = write!(out, ",{}", point.smoothed[k].covariance[i][j]);
            }
        }
        let _ = write!(out, ",{offset_drift},{matrix_drift}");
        out.push('\n');
    }
    out
}

/// Reads a file written by [`to_csv`] into the track it describes (the standard errors as
/// the diagonal of each covariance).
///
/// # Errors
/// A missing column, a malformed field, rows out of time order or a `u_ref` that changes,
/// naming the file, line and field.
pub fn read(path: &Path) -> Result<Track> {
    let text = crate::sources::read_text(path)?;
    let table = geomag_formats::csv::read_table(&text).map_err(|e| anyhow!(e.in_file(path)))?;
    let names = header();
    let Some(cols) = table.columns(&names) else {
        bail!(
            "{}:{}: missing columns: expected {}",
            path.display(),
            table.header_line,
            names.join(",")
        );
    };
    // The covariance columns: all or none (a file of an earlier version).
    let extra = covariance_header();
    let extra_cols = table.columns(&extra);
    let mut drift: Option<[f64; 2]> = None;
    let mut reference: Option<[f64; 3]> = None;
    let mut points: Vec<TrackPoint> = Vec::with_capacity(table.rows.len());
    for (line, fields) in &table.rows {
        let field = |i: usize| fields[cols[i]].as_str();
        let at =
            |i: usize, why: String| anyhow!("{}:{line}: field {}: {why}", path.display(), names[i]);
        let number = |i: usize| -> Result<f64> {
            let x: f64 = field(i)
                .parse()
                .map_err(|_| at(i, format!("not a number: {:?}", field(i))))?;
            if x.is_finite() {
                Ok(x)
            } else {
                Err(at(i, format!("not a finite number: {:?}", field(i))))
            }
        };
        let t_ns = parse_iso(field(0)).map_err(|e| at(0, e.to_string()))?;
        if points.last().is_some_and(|p| p.t_ns >= t_ns) {
            return Err(at(0, "rows must be in increasing time order".to_string()));
        }
        let row_reference = [number(1)?, number(2)?, number(3)?];
        if reference.is_some_and(|r| r != row_reference) {
            return Err(at(1, "u_ref differs from the first row's".to_string()));
        }
        reference = Some(row_reference);
        let read = |first: usize| -> Result<Posterior> {
            let mut mean = [0.0; 4];
            let mut se = [0.0; 4];
            for i in 0..4 {
                mean[i] = number(first + i)?;
                se[i] = number(first + 4 + i)?;
            }
            let mut covariance = [[0.0; 4]; 4];
            for i in 0..4 {
                covariance[i][i] = se[i] * se[i];
            }
            Ok(Posterior {
                mean,
                covariance,
                scale: Scale {
                    dof: f64::NAN,
                    variance: f64::NAN,
                },
            })
        };
        let mut filtered = Vec::with_capacity(3);
        let mut smoothed = Vec::with_capacity(3);
        for k in 0..3 {
            let first = 4 + 16 * k;
            filtered.push(read(first)?);
            smoothed.push(read(first + 8)?);
        }
        if let Some(extra_cols) = &extra_cols {
            let value = |i: usize| -> Result<f64> {
                let text = fields[extra_cols[i]].as_str();
                text.parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        anyhow!(
                            "{}:{line}: field {}: not a finite number: {text:?}",
                            path.display(),
                            extra[i]
                        )
                    })
            };
            for k in 0..3 {
                for (n, (i, j)) in OFF_DIAGONAL.iter().enumerate() {
                    let c = value(6 * k + n)?;
                    smoothed[k].covariance[*i][*j] = c;
                    smoothed[k].covariance[*j][*i] = c;
                }
            }
            drift = Some([value(18)?, value(19)?]);
        }
        points.push(TrackPoint {
            t_ns,
            filtered: [filtered[0], filtered[1], filtered[2]],
            smoothed: [smoothed[0], smoothed[1], smoothed[2]],
        });
    }
    let Some(reference) = reference else {
        bail!("{}: no state row", path.display());
    };
    let [offset, matrix] = drift.unwrap_or([0.0; 2]);
    let m = matrix * matrix;
    Ok(Track {
        reference,
        points,
        drift_per_day: [m, m, m, offset * offset],
    })
}
