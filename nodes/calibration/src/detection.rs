//! Detection of scale and orientation errors from baselines (paper §2).
//!
//! Each baseline component is regressed on the three variometer components over the spot
//! times (the same centred, QR-solved regression as the calibration). A scale error on X makes
//! the X baseline follow U (Eq. 7); a rotation makes it follow another component (Eq. 10).
//!
//! Verdict per component, with `z = |slope| / SE`:
//! - a slope is *significant* when `z > SIGNIFICANCE_Z` and `|slope| ≥ MIN_EFFECT`;
//! - `orientation` if a slope on another component is significant, else `scale` if the slope on
//!   the component's own is;
//! - otherwise `undetermined` if an error of `MIN_RESOLVED` could hide in the noise
//!   (`SIGNIFICANCE_Z · SE > MIN_RESOLVED` for some slope), else `ok`.

use crate::lsq::fit_component;
use geomag_messages::{ComponentDetection, Verdict};

/// Slopes within this many standard errors of zero are not significant.
pub const SIGNIFICANCE_Z: f64 = 4.0;
/// Smallest slope reported as an error (0.1 %: 3 nT over a ±3000 nT range).
pub const MIN_EFFECT: f64 = 1e-3;
/// Largest slope that may stay hidden before the verdict is `undetermined` (2.5 %: an
/// undetected error of that size moves a 100 nT variation by 2.5 nT, the INTERMAGNET 1-s
/// tolerance).
pub const MIN_RESOLVED: f64 = 0.025;

fn weighted_correlation(a: &[f64], b: &[f64], w: &[f64]) -> f64 {
    let sw: f64 = w.iter().sum();
    let ma = a.iter().zip(w).map(|(a, w)| a * w).sum::<f64>() / sw;
    let mb = b.iter().zip(w).map(|(b, w)| b * w).sum::<f64>() / sw;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for k in 0..a.len() {
        let (da, db) = (a[k] - ma, b[k] - mb);
        sab += w[k] * da * db;
        saa += w[k] * da * da;
        sbb += w[k] * db * db;
    }
    sab / (saa * sbb).sqrt()
}

/// A slope beyond `SIGNIFICANCE_Z` standard errors and at least `MIN_EFFECT`.
pub fn significant(slope: f64, std_error: f64) -> bool {
    slope.abs() > SIGNIFICANCE_Z * std_error && slope.abs() >= MIN_EFFECT
}

/// The verdict on one component from its slopes and their standard errors.
pub fn verdict(component: usize, slopes: &[f64; 3], std_errors: &[f64; 3]) -> Verdict {
    if slopes.iter().chain(std_errors).any(|x| !x.is_finite()) {
        return Verdict::Undetermined;
    }
    let significant = |j: usize| significant(slopes[j], std_errors[j]);
    if (0..3).any(|j| j != component && significant(j)) {
        Verdict::Orientation
    } else if significant(component) {
        Verdict::Scale
    } else if std_errors
        .iter()
        .any(|se| SIGNIFICANCE_Z * se > MIN_RESOLVED)
    {
        Verdict::Undetermined
    } else {
        Verdict::Ok
    }
}

/// Regresses each baseline component on the variometer components.
///
/// `variometer[k]` is U, V, W at spot k, `baselines[k]` its baseline X, Y, Z, `weights[k]` its
/// weights per component.
pub fn detect(
    variometer: &[[f64; 3]],
    baselines: &[[f64; 3]],
    weights: &[[f64; 3]],
) -> [ComponentDetection; 3] {
    [0, 1, 2].map(|c| {
        let y: Vec<f64> = baselines.iter().map(|b| b[c]).collect();
        let w: Vec<f64> = weights.iter().map(|w| w[c]).collect();
        let correlations = [0, 1, 2].map(|j| {
            let x: Vec<f64> = variometer.iter().map(|v| v[j]).collect();
            weighted_correlation(&y, &x, &w)
        });
        match fit_component(variometer, &y, &w) {
            Ok(fit) => ComponentDetection {
                slopes: fit.slopes,
                std_errors: fit.std_error_slopes,
                correlations,
                verdict: verdict(c, &fit.slopes, &fit.std_error_slopes),
            },
            Err(_) => ComponentDetection {
                slopes: [f64::NAN; 3],
                std_errors: [f64::NAN; 3],
                correlations,
                verdict: Verdict::Undetermined,
            },
        }
    })
}

/// The detection on innovations (each spot against the matrix in use before it): a slope of
/// the innovations within the uncertainty of the matrices that predicted them is that
/// uncertainty, not an error appearing. The regression's standard errors are combined in
/// quadrature with `matrix_std_error` (per component and variometer axis, the largest of the
/// matrices concerned) and the verdicts taken on the combined ones, which are published.
pub fn detect_innovations(
    variometer: &[[f64; 3]],
    innovations: &[[f64; 3]],
    weights: &[[f64; 3]],
    matrix_std_error: &[[f64; 3]; 3],
) -> [ComponentDetection; 3] {
    let mut detections = detect(variometer, innovations, weights);
    for (c, d) in detections.iter_mut().enumerate() {
        d.std_errors = [0, 1, 2].map(|j| d.std_errors[j].hypot(matrix_std_error[c][j]));
        d.verdict = verdict(c, &d.slopes, &d.std_errors);
    }
    detections
}

/// Per element, the largest of some matrices' standard errors.
pub fn worst_std_error<'a>(errors: impl Iterator<Item = &'a [[f64; 3]; 3]>) -> [[f64; 3]; 3] {
    let mut worst = [[0.0_f64; 3]; 3];
    for e in errors {
        for c in 0..3 {
            for j in 0..3 {
                worst[c][j] = worst[c][j].max(e[c][j]);
            }
        }
    }
    worst
}
