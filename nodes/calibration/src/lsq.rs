//! Weighted linear least squares of one component on the three variometer components
//! (paper Eq. 12): `y_k = a·u_k + b·v_k + c·w_k + y0`.
//!
//! The regressors are centred on their weighted means before solving, so the slopes are
//! decoupled from the (large) offset, and each centred column is scaled to unit norm; the scaled
//! system is solved by a Householder QR factorisation. The condition number reported is that of
//! the centred, scaled design (ratio of the extreme singular values of R). Standard errors use
//! the weighted residual variance `σ² = Σ w r² / (n − 4)`:
//! `cov(slopes) = σ² (GᵀWG)⁻¹` with G the centred design, and
//! `var(y0) = σ²/Σw + ūᵀ cov(slopes) ū`, ū the weighted means of the regressors (the centred
//! intercept is uncorrelated with the slopes).

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// Parameters of the regression.
pub const PARAMETERS: usize = 4;

/// Why a regression could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LsqError {
    /// Fewer points than parameters.
    #[error("{got} points cannot determine {PARAMETERS} parameters")]
    TooFewPoints {
        /// Points given.
        got: usize,
    },
    /// A regressor does not vary, or the regressors are collinear.
    #[error("the design is singular (a regressor does not vary or the regressors are collinear)")]
    Singular,
    /// A weight is negative or not finite, or all weights are zero.
    #[error("weights must be finite, non-negative and not all zero")]
    BadWeights,
}

/// The solution of one component's regression.
#[derive(Debug, Clone, PartialEq)]
pub struct ComponentFit {
    /// Slopes on U, V, W.
    pub slopes: [f64; 3],
    /// The uncentred intercept (offset), nT.
    pub intercept: f64,
    /// 1-σ standard errors of the slopes.
    pub std_error_slopes: [f64; 3],
    /// 1-σ standard error of the intercept, nT.
    pub std_error_intercept: f64,
    /// Residuals `y − ŷ` per point, nT.
    pub residuals: Vec<f64>,
    /// Weighted RMS of the residuals `sqrt(Σ w r² / Σ w)`, nT.
    pub residual_rms: f64,
    /// Weighted residual variance `Σ w r² / (n − 4)`, nT².
    pub residual_variance: f64,
    /// Condition number of the centred, scaled design.
    pub condition_number: f64,
    /// Weighted means of the regressors, nT.
    pub mean_regressors: [f64; 3],
    /// Covariance of the slopes.
    pub covariance_slopes: Matrix3<f64>,
    /// Sum of the weights.
    pub weight_sum: f64,
}

impl ComponentFit {
    /// Propagated 1-σ uncertainty of the fitted value at regressors `x` (nT).
    pub fn prediction_std_error(&self, x: [f64; 3]) -> f64 {
        let d = Vector3::from(x) - Vector3::from(self.mean_regressors);
        (self.residual_variance / self.weight_sum + (d.transpose() * self.covariance_slopes * d)[0])
            .sqrt()
    }

    /// The covariance of (slope 1, slope 2, slope 3, intercept) in the uncentred parameters:
    /// the centred intercept is uncorrelated with the slopes, so the uncentred one has
    /// `cov(slopes, intercept) = −C·ū` and `var(intercept) = σ²/Σw + ūᵀ·C·ū`.
    pub fn covariance(&self) -> [[f64; 4]; 4] {
        with_offset(
            &self.covariance_slopes,
            self.residual_variance / self.weight_sum,
            self.mean_regressors,
        )
    }
}

/// The 4×4 covariance of (m1, m2, m3, offset) for slopes of covariance `slopes` and an offset
/// determined as a mean at regressors `mean`, whose own variance there is `centred_variance`.
pub fn with_offset(slopes: &Matrix3<f64>, centred_variance: f64, mean: [f64; 3]) -> [[f64; 4]; 4] {
    let u = Vector3::from(mean);
    let cross = -(slopes * u);
    let mut c = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = slopes[(i, j)];
        }
        c[i][3] = cross[i];
        c[3][i] = cross[i];
    }
    c[3][3] = centred_variance + (u.transpose() * slopes * u)[0];
    c
}

/// The 3×3 covariance of the slopes in a 4×4 covariance of (m1, m2, m3, offset).
pub fn slope_block(covariance: &[[f64; 4]; 4]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| covariance[i][j])
}

/// 1-σ uncertainty `sqrt(gᵀ·C·g)` of a component predicted at regressors `x`, `g = (x, 1)`,
/// from the 4×4 covariance of (m1, m2, m3, offset).
pub fn prediction_std_error_at(covariance: &[[f64; 4]; 4], x: [f64; 3]) -> f64 {
    let g = [x[0], x[1], x[2], 1.0];
    let mut variance = 0.0;
    for i in 0..4 {
        for j in 0..4 {
            variance += g[i] * covariance[i][j] * g[j];
        }
    }
    variance.max(0.0).sqrt()
}

/// The excursion uncertainty (docs/guide.md, "Concepts": "Two uncertainties of
/// the corrected field"): the largest 1-σ
/// uncertainty of the predicted component for an excursion of ±`excursion_nt` from `mean`
/// along U, V or W.
pub fn excursion_std_error(covariance: &[[f64; 4]; 4], mean: [f64; 3], excursion_nt: f64) -> f64 {
    let mut worst = 0.0_f64;
    for k in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut x = mean;
            x[k] += sign * excursion_nt;
            let u = prediction_std_error_at(covariance, x);
            if u.is_nan() {
                return f64::NAN;
            }
            worst = worst.max(u);
        }
    }
    worst
}

/// The solved regression before its uncertainties: what the robust iterations need.
struct Solution {
    slopes: [f64; 3],
    intercept: f64,
    mean_x: [f64; 3],
    mean_y: f64,
    scale: [f64; 3],
    r_inv: Matrix3<f64>,
    condition_number: f64,
    weight_sum: f64,
    active: usize,
}

fn solve(x: &[[f64; 3]], y: &[f64], weights: &[f64]) -> Result<Solution, LsqError> {
    assert_eq!(x.len(), y.len(), "one regressor row per observation");
    assert_eq!(x.len(), weights.len(), "one weight per observation");
    if weights.iter().any(|w| !w.is_finite() || *w < 0.0) {
        return Err(LsqError::BadWeights);
    }
    let active = weights.iter().filter(|w| **w > 0.0).count();
    if active < PARAMETERS {
        return Err(LsqError::TooFewPoints { got: active });
    }
    let weight_sum: f64 = weights.iter().sum();
    let mut mean_x = [0.0; 3];
    let mut mean_y = 0.0;
    for ((xk, yk), wk) in x.iter().zip(y).zip(weights) {
        for j in 0..3 {
            mean_x[j] += wk * xk[j];
        }
        mean_y += wk * yk;
    }
    for m in &mut mean_x {
        *m /= weight_sum;
    }
    mean_y /= weight_sum;

    let n = x.len();
    // Filled in place (no zeroing first); √w is computed per element, the same value.
    let mut design =
        DMatrix::<f64>::from_fn(n, 3, |k, j| weights[k].sqrt() * (x[k][j] - mean_x[j]));
    let rhs = DVector::<f64>::from_fn(n, |k, _| weights[k].sqrt() * (y[k] - mean_y));
    let mut scale = [0.0; 3];
    for (j, s) in scale.iter_mut().enumerate() {
        *s = design.column(j).norm();
        if *s == 0.0 || !s.is_finite() {
            return Err(LsqError::Singular);
        }
    }
    for j in 0..3 {
        design.column_mut(j).unscale_mut(scale[j]);
    }

    let qr = design.qr();
    let r: Matrix3<f64> = qr.r().fixed_view::<3, 3>(0, 0).into_owned();
    let singular = r.singular_values();
    let condition_number = singular.max() / singular.min();
    if !condition_number.is_finite() || condition_number > 1e12 {
        return Err(LsqError::Singular);
    }
    let r_inv = r.try_inverse().ok_or(LsqError::Singular)?;
    // Qᵀb, summed over the rows in order (the same sums as `q.transpose() * rhs`, without
    // the transposed copy).
    let q = qr.q();
    let qtb = Vector3::from([0, 1, 2].map(|j| {
        let column = q.column(j);
        let mut sum = column[0] * rhs[0];
        for k in 1..n {
            sum += column[k] * rhs[k];
        }
        sum
    }));
    let scaled_slopes = r_inv * qtb;
    let slopes = [
        scaled_slopes[0] / scale[0],
        scaled_slopes[1] / scale[1],
        scaled_slopes[2] / scale[2],
    ];
    let intercept =
        mean_y - (slopes[0] * mean_x[0] + slopes[1] * mean_x[1] + slopes[2] * mean_x[2]);
    Ok(Solution {
        slopes,
        intercept,
        mean_x,
        mean_y,
        scale,
        r_inv,
        condition_number,
        weight_sum,
        active,
    })
}

/// Writes the residuals `y − ŷ` into `out` (cleared first) and returns `Σ w r²`.
fn residuals_into(
    x: &[[f64; 3]],
    y: &[f64],
    weights: &[f64],
    s: &Solution,
    out: &mut Vec<f64>,
) -> f64 {
    let (slopes, mean_x, mean_y) = (s.slopes, s.mean_x, s.mean_y);
    let mut weighted_sq = 0.0;
    out.clear();
    out.extend((0..x.len()).map(|k| {
        let centred = (y[k] - mean_y)
            - (slopes[0] * (x[k][0] - mean_x[0])
                + slopes[1] * (x[k][1] - mean_x[1])
                + slopes[2] * (x[k][2] - mean_x[2]));
        weighted_sq += weights[k] * centred * centred;
        centred
    }));
    weighted_sq
}

/// The residuals `y − ŷ` of the weighted least-squares fit, without its uncertainties: the
/// same numbers as [`fit_component`]'s `residuals`, for iterations that need nothing else.
///
/// # Errors
/// [`LsqError`] when the problem has no unique solution.
pub fn fit_residuals(
    x: &[[f64; 3]],
    y: &[f64],
    weights: &[f64],
    out: &mut Vec<f64>,
) -> Result<(), LsqError> {
    let solution = solve(x, y, weights)?;
    residuals_into(x, y, weights, &solution, out);
    Ok(())
}

/// Fits `y = slopes · x + intercept` by weighted least squares.
///
/// `weights` are relative (typically 1/σ²); a zero weight removes a point. Standard errors are
/// NaN when there are exactly four points (no degree of freedom left).
///
/// # Errors
/// [`LsqError`] when the problem has no unique solution.
pub fn fit_component(x: &[[f64; 3]], y: &[f64], weights: &[f64]) -> Result<ComponentFit, LsqError> {
    let solution = solve(x, y, weights)?;
    let mut residuals = Vec::with_capacity(x.len());
    let weighted_sq = residuals_into(x, y, weights, &solution, &mut residuals);
    let Solution {
        slopes,
        intercept,
        mean_x,
        scale,
        r_inv,
        condition_number,
        weight_sum,
        active,
        ..
    } = solution;
    let dof = active as f64 - PARAMETERS as f64;
    let residual_variance = if dof > 0.0 {
        weighted_sq / dof
    } else {
        f64::NAN
    };
    let unscale = Matrix3::from_diagonal(&Vector3::new(
        1.0 / scale[0],
        1.0 / scale[1],
        1.0 / scale[2],
    ));
    let covariance_slopes = unscale * (r_inv * r_inv.transpose()) * unscale * residual_variance;
    let mean = Vector3::from(mean_x);
    let var_intercept =
        residual_variance / weight_sum + (mean.transpose() * covariance_slopes * mean)[0];
    Ok(ComponentFit {
        slopes,
        intercept,
        std_error_slopes: [
            covariance_slopes[(0, 0)].sqrt(),
            covariance_slopes[(1, 1)].sqrt(),
            covariance_slopes[(2, 2)].sqrt(),
        ],
        std_error_intercept: var_intercept.sqrt(),
        residuals,
        residual_rms: (weighted_sq / weight_sum).sqrt(),
        residual_variance,
        condition_number,
        mean_regressors: mean_x,
        covariance_slopes,
        weight_sum,
    })
}

/// Weighted mean of `y` with its standard error and residuals: the offsets-only model.
#[derive(Debug, Clone, PartialEq)]
pub struct MeanFit {
    /// The weighted mean, nT.
    pub mean: f64,
    /// Its 1-σ standard error `sqrt(σ²/Σw)`, σ² = Σ w r² / (n − 1); NaN for one point.
    pub std_error: f64,
    /// Residuals `y − mean`, nT.
    pub residuals: Vec<f64>,
    /// Weighted RMS of the residuals, nT.
    pub residual_rms: f64,
}

/// A weighted straight line `y = intercept + slope·t`.
#[derive(Debug, Clone, PartialEq)]
pub struct LineFit {
    /// Value at t = 0.
    pub intercept: f64,
    /// Slope per unit of t.
    pub slope: f64,
    /// 1-σ standard error of the intercept, from the n − 2 residual variance.
    pub std_error_intercept: f64,
    /// 1-σ standard error of the slope.
    pub std_error_slope: f64,
    /// Residuals `y − ŷ` per point.
    pub residuals: Vec<f64>,
    /// Weighted RMS of the residuals.
    pub residual_rms: f64,
}

/// Fits a weighted straight line (centred on the weighted mean of `t`).
///
/// # Errors
/// [`LsqError::TooFewPoints`] below three points of positive weight, [`LsqError::Singular`]
/// when `t` does not vary, [`LsqError::BadWeights`].
pub fn fit_line(t: &[f64], y: &[f64], weights: &[f64]) -> Result<LineFit, LsqError> {
    assert_eq!(t.len(), y.len(), "one time per observation");
    assert_eq!(t.len(), weights.len(), "one weight per observation");
    if weights.iter().any(|w| !w.is_finite() || *w < 0.0) {
        return Err(LsqError::BadWeights);
    }
    let active = weights.iter().filter(|w| **w > 0.0).count();
    if active < 3 {
        return Err(LsqError::TooFewPoints { got: active });
    }
    let sw: f64 = weights.iter().sum();
    let tm = t.iter().zip(weights).map(|(t, w)| t * w).sum::<f64>() / sw;
    let ym = y.iter().zip(weights).map(|(y, w)| y * w).sum::<f64>() / sw;
    let stt: f64 = t
        .iter()
        .zip(weights)
        .map(|(t, w)| w * (t - tm).powi(2))
        .sum();
    if stt.is_nan() || stt <= 0.0 {
        return Err(LsqError::Singular);
    }
    let sty: f64 = (0..t.len())
        .map(|k| weights[k] * (t[k] - tm) * (y[k] - ym))
        .sum();
    let slope = sty / stt;
    let intercept = ym - slope * tm;
    let residuals: Vec<f64> = (0..t.len())
        .map(|k| y[k] - ym - slope * (t[k] - tm))
        .collect();
    let weighted_sq: f64 = residuals.iter().zip(weights).map(|(r, w)| w * r * r).sum();
    let variance = weighted_sq / (active as f64 - 2.0);
    Ok(LineFit {
        intercept,
        slope,
        std_error_intercept: (variance * (1.0 / sw + tm * tm / stt)).sqrt(),
        std_error_slope: (variance / stt).sqrt(),
        residuals,
        residual_rms: (weighted_sq / sw).sqrt(),
    })
}

/// Fits a weighted mean.
///
/// # Errors
/// [`LsqError::TooFewPoints`] without a point of positive weight; [`LsqError::BadWeights`].
pub fn fit_mean(y: &[f64], weights: &[f64]) -> Result<MeanFit, LsqError> {
    assert_eq!(y.len(), weights.len(), "one weight per observation");
    if weights.iter().any(|w| !w.is_finite() || *w < 0.0) {
        return Err(LsqError::BadWeights);
    }
    let active = weights.iter().filter(|w| **w > 0.0).count();
    if active == 0 {
        return Err(LsqError::TooFewPoints { got: 0 });
    }
    let weight_sum: f64 = weights.iter().sum();
    let mean = y.iter().zip(weights).map(|(y, w)| y * w).sum::<f64>() / weight_sum;
    let residuals: Vec<f64> = y.iter().map(|y| y - mean).collect();
    let weighted_sq: f64 = residuals.iter().zip(weights).map(|(r, w)| w * r * r).sum();
    let variance = if active > 1 {
        weighted_sq / (active as f64 - 1.0)
    } else {
        f64::NAN
    };
    Ok(MeanFit {
        mean,
        std_error: (variance / weight_sum).sqrt(),
        residuals,
        residual_rms: (weighted_sq / weight_sum).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_an_exact_plane() {
        let x: Vec<[f64; 3]> = (0..10)
            .map(|k| {
                let k = k as f64;
                [k, (k * 1.7).sin() * 5.0, (k * 0.3).cos() * 3.0 + k * 0.1]
            })
            .collect();
        let y: Vec<f64> = x
            .iter()
            .map(|p| 0.5 * p[0] - 2.0 * p[1] + 0.25 * p[2] + 1000.0)
            .collect();
        let fit = fit_component(&x, &y, &[1.0; 10]).unwrap();
        for (got, want) in fit.slopes.iter().zip([0.5, -2.0, 0.25]) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        assert!((fit.intercept - 1000.0).abs() < 1e-9);
        assert!(fit.residual_rms < 1e-9);
    }

    #[test]
    fn refuses_collinear_and_constant_regressors() {
        let x: Vec<[f64; 3]> = (0..10)
            .map(|k| [k as f64, 2.0 * k as f64, (k * k) as f64])
            .collect();
        assert_eq!(
            fit_component(&x, &[1.0; 10], &[1.0; 10]),
            Err(LsqError::Singular)
        );
        let x: Vec<[f64; 3]> = (0..10).map(|k| [k as f64, 3.0, (k * k) as f64]).collect();
        assert_eq!(
            fit_component(&x, &[1.0; 10], &[1.0; 10]),
            Err(LsqError::Singular)
        );
        assert_eq!(
            fit_component(&x[..3], &[1.0; 3], &[1.0; 3]),
            Err(LsqError::TooFewPoints { got: 3 })
        );
        assert_eq!(
            fit_component(&x, &[1.0; 10], &[-1.0; 10]),
            Err(LsqError::BadWeights)
        );
    }

    #[test]
    fn the_uncentred_covariance_predicts_as_the_centred_fit_does() {
        let x: Vec<[f64; 3]> = (0..30)
            .map(|k| {
                let k = k as f64;
                [
                    20_000.0 + 40.0 * (k * 0.7).sin(),
                    -300.0 + 25.0 * (k * 1.3).cos(),
                    44_000.0 + 10.0 * (k * 0.4).sin() + 0.5 * k,
                ]
            })
            .collect();
        let y: Vec<f64> = x
            .iter()
            .enumerate()
            .map(|(k, p)| {
                0.99 * p[0] + 0.02 * p[1] - 0.01 * p[2] + 5.0 + 0.3 * ((k * 7 % 11) as f64 - 5.0)
            })
            .collect();
        let fit = fit_component(&x, &y, &[1.0; 30]).unwrap();
        let c = fit.covariance();
        for probe in [
            fit.mean_regressors,
            [20_100.0, -250.0, 44_010.0],
            [19_900.0, -350.0, 43_990.0],
        ] {
            let a = fit.prediction_std_error(probe);
            let b = prediction_std_error_at(&c, probe);
            assert!((a - b).abs() <= 1e-6 * a, "{a} vs {b}");
        }
        assert!((c[3][3].sqrt() - fit.std_error_intercept).abs() <= 1e-9 * fit.std_error_intercept);
        // At ±E from the mean the excursion uncertainty is sqrt(σ²/Σw + E²·C_kk), largest k.
        let e = 100.0;
        let expected = (0..3)
            .map(|k| (fit.residual_variance / fit.weight_sum + e * e * c[k][k]).sqrt())
            .fold(0.0, f64::max);
        let got = excursion_std_error(&c, fit.mean_regressors, e);
        assert!(
            (got - expected).abs() <= 1e-6 * expected,
            "{got} vs {expected}"
        );
    }

    #[test]
    fn weighted_mean_has_the_textbook_standard_error() {
        let fit = fit_mean(&[1.0, 2.0, 3.0], &[1.0; 3]).unwrap();
        assert_eq!(fit.mean, 2.0);
        assert!((fit.std_error - (1.0f64 / 3.0).sqrt()).abs() < 1e-15);
    }
}
