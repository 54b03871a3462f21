//! Detection of scale and orientation errors from baselines (paper §2).
//!
//! Each baseline component is regressed on the three variometer components over the spot
//! times (the same centred, QR-solved regression as the calibration). A scale error on X makes
//! the X baseline follow U (Eq. 7); a rotation makes it follow another component (Eq. 10).
//!
//! Verdict per component, at INTERMAGNET's tolerances: 0.25 % on a scale slope (the slope on
//! the component's own variometer axis, IMOS-13) and 2 mrad on an orientation slope (on another
//! axis, IMOS-14). Per slope s with standard error e and tolerance τ:
//! - an *error* when `|s| > ERROR_Z·e` and `|s| > τ`: resolved and beyond the tolerance;
//! - *within tolerance* when `|s| + OK_Z·e ≤ τ`;
//! - `orientation` if a slope on another axis is an error, else `scale` if the own one is;
//!   `ok` if every slope is within tolerance; otherwise `undetermined` (a quiet window often is:
//!   [`settling_excursion`] says what variation would settle it).

use crate::lsq::fit_component;
use geomag_messages::{ComponentDetection, Verdict};

/// A slope is an error beyond this many standard errors from zero (and beyond its tolerance).
pub const ERROR_Z: f64 = 4.0;
/// A slope is within tolerance when this many standard errors beyond it still are.
pub const OK_Z: f64 = 2.0;
/// Tolerance on a scale slope (dimensionless): INTERMAGNET's 0.25 % (IMOS-13).
pub const SCALE_TOLERANCE: f64 = 0.0025;
/// Tolerance on an orientation slope (dimensionless, radians): INTERMAGNET's 2 mrad (IMOS-14).
pub const ORIENTATION_TOLERANCE: f64 = 0.002;

/// The tolerance on the slope of `component`'s baseline on variometer axis `axis`.
pub fn tolerance(component: usize, axis: usize) -> f64 {
    if component == axis {
        SCALE_TOLERANCE
    } else {
        ORIENTATION_TOLERANCE
    }
}

/// The slope of `component` on `axis` is resolved and beyond its tolerance.
pub fn is_error(component: usize, axis: usize, slope: f64, std_error: f64) -> bool {
    slope.abs() > ERROR_Z * std_error && slope.abs() > tolerance(component, axis)
}

/// The slope of `component` on `axis` is within its tolerance with `OK_Z` SE to spare.
pub fn within_tolerance(component: usize, axis: usize, slope: f64, std_error: f64) -> bool {
    slope.abs() + OK_Z * std_error <= tolerance(component, axis)
}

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

/// The verdict on one component from its slopes and their standard errors.
pub fn verdict(component: usize, slopes: &[f64; 3], std_errors: &[f64; 3]) -> Verdict {
    if slopes.iter().chain(std_errors).any(|x| !x.is_finite()) {
        return Verdict::Undetermined;
    }
    let error = |j: usize| is_error(component, j, slopes[j], std_errors[j]);
    if (0..3).any(|j| j != component && error(j)) {
        Verdict::Orientation
    } else if error(component) {
        Verdict::Scale
    } else if (0..3).all(|j| within_tolerance(component, j, slopes[j], std_errors[j])) {
        Verdict::Ok
    } else {
        Verdict::Undetermined
    }
}

/// Per variometer axis, the span of the field at the spots (nT, largest minus smallest
/// variometer value) that would settle the `undetermined` verdicts if the slopes stayed as
/// they are: a slope's standard error falls in proportion to the span, until the slope is
/// within tolerance by `OK_Z` SE or, beyond it, resolved by `ERROR_Z` SE. `None` for an axis
/// whose slopes are settled (or not finite). `range` is the spots' variometer range per axis.
pub fn settling_excursion(
    detections: &[ComponentDetection; 3],
    range: &[[f64; 2]; 3],
) -> [Option<f64>; 3] {
    [0, 1, 2].map(|j| {
        let span = range[j][1] - range[j][0];
        detections
            .iter()
            .enumerate()
            .filter(|(_, d)| d.verdict == Verdict::Undetermined)
            .filter_map(|(c, d)| {
                let (s, e, tol) = (d.slopes[j].abs(), d.std_errors[j], tolerance(c, j));
                // The same slope with a smaller SE: within tolerance, or resolved beyond it.
                let factor = if s < tol {
                    OK_Z * e / (tol - s)
                } else {
                    ERROR_Z * e / s
                };
                (factor > 1.0 && factor.is_finite() && span > 0.0).then_some(span * factor)
            })
            .fold(None, |worst: Option<f64>, x| {
                Some(worst.map_or(x, |w| w.max(x)))
            })
    })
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
