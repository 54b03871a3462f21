//! `states.csv`: the state estimate of a run (`--estimator state`), one row per spot it used
//! (the first row is the start, at the last start-up spot): the time, `u_ref`, and per
//! component X, Y, Z the filtered (from the spots up to the row) and smoothed (from all the
//! spots) state — m1, m2, m3 (dimensionless) and b, the field at `u_ref` (nT) — with their 1-σ
//! standard errors; then the smoothed covariances off the diagonal (`x_cov_m1_b_smoothed`: of m1
//! and b) and the random walks' rates (`offset_drift_nt_per_sqrt_day`,
//! `matrix_drift_per_sqrt_day`), which give the per-sample uncertainty between rows. `geomag
//! correct --states` applies its smoothed columns as `run` does: linear in time between rows,
//! the end rows' values beyond them (a file without the covariance columns reads with the
//! diagonal only and no drift). With temperature terms, per temperature that is on
//! (`sensor`, `electronics`): `t_ref_<name>_c`, then per component the filtered and smoothed
//! κ with their standard errors (`x_kappa_sensor_smoothed`, `…_se`, nT/°C), its smoothed
//! covariances with the states before it (`x_cov_b_kappa_sensor_smoothed`), and once
//! `temperature_drift_nt_per_c_per_sqrt_day`. Numbers are written in Rust's shortest
//! round-trip form, so a file reads back to the same bits.

use anyhow::{anyhow, bail, Result};
use geomag_calibration::state_space::{
    Posterior, Scale, Track, TrackPoint, KAPPA, STATE_DIMENSION, TEMPERATURES, TEMPERATURE_NAMES,
};
use geomag_messages::time::{format_iso, parse_iso};
use std::fmt::Write as _;
use std::path::Path;

const COMPONENTS: [&str; 3] = ["x", "y", "z"];
const STATES: [&str; STATE_DIMENSION] =
    ["m1", "m2", "m3", "b", "kappa_sensor", "kappa_electronics"];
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

/// The columns of temperature `j`'s term (after the covariance columns).
fn temperature_header(j: usize) -> Vec<String> {
    let name = TEMPERATURE_NAMES[j];
    let mut names = vec![format!("t_ref_{name}_c")];
    for c in COMPONENTS {
        for kind in KINDS {
            names.push(format!("{c}_kappa_{name}_{kind}"));
            names.push(format!("{c}_kappa_{name}_{kind}_se"));
        }
        for before in &STATES[..KAPPA + j] {
            names.push(format!("{c}_cov_{before}_kappa_{name}_smoothed"));
        }
    }
    names
}

const TEMPERATURE_DRIFT: &str = "temperature_drift_nt_per_c_per_sqrt_day";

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
            for s in &STATES[..KAPPA] {
                names.push(format!("{c}_{s}_{kind}"));
            }
            for s in &STATES[..KAPPA] {
                names.push(format!("{c}_{s}_{kind}_se"));
            }
        }
    }
    names
}

/// The file's text.
pub fn to_csv(track: &Track) -> String {
    let on: Vec<usize> = (0..TEMPERATURES)
        .filter(|j| track.temperature_reference[*j].is_some())
        .collect();
    let mut out = header().join(",");
    out.push(',');
    out.push_str(&covariance_header().join(","));
    for j in &on {
        out.push(',');
        out.push_str(&temperature_header(*j).join(","));
    }
    if !on.is_empty() {
        let _ = write!(out, ",{TEMPERATURE_DRIFT}");
    }
    out.push('\n');
    let temperature_drift = track.drift_per_day[KAPPA].sqrt();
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
        for &j in &on {
            let i = KAPPA + j;
            let _ = write!(
                out,
                ",{}",
                track.temperature_reference[j].unwrap_or(f64::NAN)
            );
            for k in 0..3 {
                for posterior in [&point.filtered[k], &point.smoothed[k]] {
                    let se = posterior.covariance[i][i].max(0.0).sqrt();
                    let _ = write!(out, ",{},{se}", posterior.mean[i]);
                }
                for before in 0..i {
                    let _ = write!(out, ",{}", point.smoothed[k].covariance[before][i]);
                }
            }
        }
        if !on.is_empty() {
            let _ = write!(out, ",{temperature_drift}");
        }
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
    let text = crate::inputs::files::read_text(path)?;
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
    let temperature_cols: Vec<(usize, Vec<String>, Vec<usize>)> = (0..TEMPERATURES)
        .filter_map(|j| {
            let names = temperature_header(j);
            let cols = table.columns(&names)?;
            Some((j, names, cols))
        })
        .collect();
    let temperature_drift_col = table.columns(&[TEMPERATURE_DRIFT.to_string()]);
    let mut temperature_reference = [None; TEMPERATURES];
    let mut temperature_drift = 0.0;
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
            let mut mean = [0.0; STATE_DIMENSION];
            let mut se = [0.0; STATE_DIMENSION];
            for i in 0..KAPPA {
                mean[i] = number(first + i)?;
                se[i] = number(first + 4 + i)?;
            }
            let mut covariance = [[0.0; STATE_DIMENSION]; STATE_DIMENSION];
            for i in 0..KAPPA {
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
            let value = |i: usize| finite(path, *line, &extra[i], &fields[extra_cols[i]]);
            for k in 0..3 {
                for (n, (i, j)) in OFF_DIAGONAL.iter().enumerate() {
                    let c = value(6 * k + n)?;
                    smoothed[k].covariance[*i][*j] = c;
                    smoothed[k].covariance[*j][*i] = c;
                }
            }
            drift = Some([value(18)?, value(19)?]);
        }
        for (j, names, cols) in &temperature_cols {
            let value = |n: usize| finite(path, *line, &names[n], &fields[cols[n]]);
            let t_ref = value(0)?;
            if temperature_reference[*j].is_some_and(|r| r != t_ref) {
                bail!(
                    "{}:{line}: field {}: differs from the first row's",
                    path.display(),
                    names[0]
                );
            }
            temperature_reference[*j] = Some(t_ref);
            let i = KAPPA + j;
            let per_component = 4 + i;
            for k in 0..3 {
                let first = 1 + per_component * k;
                for (n, posterior) in [&mut filtered[k], &mut smoothed[k]].into_iter().enumerate() {
                    posterior.mean[i] = value(first + 2 * n)?;
                    posterior.covariance[i][i] = value(first + 2 * n + 1)?.powi(2);
                }
                for before in 0..i {
                    let c = value(first + 4 + before)?;
                    smoothed[k].covariance[before][i] = c;
                    smoothed[k].covariance[i][before] = c;
                }
            }
        }
        if let Some(cols) = &temperature_drift_col {
            temperature_drift = finite(path, *line, TEMPERATURE_DRIFT, &fields[cols[0]])?;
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
    let k = temperature_drift * temperature_drift;
    Ok(Track {
        reference,
        temperature_reference,
        points,
        drift_per_day: [m, m, m, offset * offset, k, k],
    })
}

/// The finite number a field holds, or an error naming the file, line and field.
fn finite(path: &Path, line: usize, name: &str, text: &str) -> Result<f64> {
    text.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite())
        .ok_or_else(|| {
            anyhow!(
                "{}:{line}: field {name}: not a finite number: {text:?}",
                path.display()
            )
        })
}
