//! The calibration fit: robust per-component least squares of paper Eq. 12, the refusal rule,
//! and the offsets-only fallback (method.md).

use crate::baseline;
use crate::decompose::decompose;
use crate::lsq::{fit_component, fit_mean, fit_residuals, ComponentFit, LsqError, PARAMETERS};
use crate::robust::{identify_outliers, RobustRule};
use geomag_messages::{CalibrationMatrix, Decomposition, Model, Refusal};

/// The 3×3 identity, the matrix assumed before any full fit.
pub const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// A spot paired with the variometer value at its instant.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpotPair {
    /// Time of the spot.
    pub t_ns: i64,
    /// Spot X, Y, Z (nT).
    pub spot: [f64; 3],
    /// Variometer U, V, W interpolated at the spot's instant (nT).
    pub variometer: [f64; 3],
    /// 1-σ uncertainty of the spot per component (nT), if known.
    pub sigma: Option<[f64; 3]>,
}

impl SpotPair {
    /// Least-squares weights 1/σ² per component (1 when σ is unknown).
    pub fn weights(&self) -> [f64; 3] {
        self.sigma.map_or([1.0; 3], |s| s.map(|s| 1.0 / (s * s)))
    }
}

/// Settings of the fit, with the defaults of method.md.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSettings {
    min_spots: usize,
    max_condition: f64,
    max_field_uncertainty_nt: f64,
    robust: RobustRule,
}

/// A setting out of its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{setting} = {value} is out of range: {expected}")]
pub struct SettingsError {
    /// The setting.
    pub setting: &'static str,
    /// The value given.
    pub value: String,
    /// What is accepted.
    pub expected: &'static str,
}

impl Default for FitSettings {
    fn default() -> Self {
        FitSettings {
            min_spots: 24,
            max_condition: 1000.0,
            max_field_uncertainty_nt: 0.5,
            robust: RobustRule::Tukey,
        }
    }
}

impl FitSettings {
    /// The defaults: 24 spots, condition number 1000, 0.5 nT, Tukey.
    pub fn new() -> Self {
        Self::default()
    }

    /// Smallest number of kept spots for a full matrix (at least 5: four parameters and one
    /// degree of freedom).
    ///
    /// # Errors
    /// [`SettingsError`] below 5.
    pub fn with_min_spots(mut self, n: usize) -> Result<Self, SettingsError> {
        if n < PARAMETERS + 1 {
            return Err(SettingsError {
                setting: "min-spots",
                value: n.to_string(),
                expected: "at least 5",
            });
        }
        self.min_spots = n;
        Ok(self)
    }

    /// Largest condition number of the centred, scaled design.
    ///
    /// # Errors
    /// [`SettingsError`] below 1 or not finite.
    pub fn with_max_condition(mut self, x: f64) -> Result<Self, SettingsError> {
        if !(x.is_finite() && x >= 1.0) {
            return Err(SettingsError {
                setting: "max-condition",
                value: x.to_string(),
                expected: "a finite number ≥ 1",
            });
        }
        self.max_condition = x;
        Ok(self)
    }

    /// Largest propagated 1-σ field uncertainty (nT).
    ///
    /// # Errors
    /// [`SettingsError`] unless positive and finite.
    pub fn with_max_field_uncertainty_nt(mut self, x: f64) -> Result<Self, SettingsError> {
        if !(x.is_finite() && x > 0.0) {
            return Err(SettingsError {
                setting: "max-field-uncertainty",
                value: x.to_string(),
                expected: "a positive number of nT",
            });
        }
        self.max_field_uncertainty_nt = x;
        Ok(self)
    }

    /// The robust rule.
    pub fn with_robust(mut self, rule: RobustRule) -> Self {
        self.robust = rule;
        self
    }

    /// Smallest number of kept spots for a full matrix.
    pub fn min_spots(&self) -> usize {
        self.min_spots
    }
    /// Largest condition number accepted.
    pub fn max_condition(&self) -> f64 {
        self.max_condition
    }
    /// Largest field uncertainty accepted (nT).
    pub fn max_field_uncertainty_nt(&self) -> f64 {
        self.max_field_uncertainty_nt
    }
    /// The robust rule.
    pub fn robust(&self) -> RobustRule {
        self.robust
    }
}

/// Why nothing at all could be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FitError {
    /// The window holds no usable spot.
    #[error("no usable spot in the window")]
    NoSpots,
    /// The offsets-only fit failed.
    #[error("offsets-only fit failed: {0}")]
    Offsets(#[from] LsqError),
}

/// A spot the robust rule rejected, with its residuals from the final model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejection {
    /// Time of the spot.
    pub t_ns: i64,
    /// spot − fitted value per X, Y, Z (nT).
    pub residual: [f64; 3],
}

/// The result of a fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FittedCalibration {
    /// Which model was fitted.
    pub model: Model,
    /// Rows map (u, v, w) to x, y, z.
    pub matrix: [[f64; 3]; 3],
    /// X0, Y0, Z0 (nT).
    pub offset: [f64; 3],
    /// Standard errors of the matrix (0 for an offsets-only fit, where it is not fitted).
    pub std_error_matrix: [[f64; 3]; 3],
    /// Standard errors of the offsets (nT).
    pub std_error_offset: [f64; 3],
    /// Weighted RMS residual per component (nT).
    pub residual_rms: [f64; 3],
    /// Propagated 1-σ field uncertainty per component, RMS over the kept spots (nT).
    pub field_uncertainty: [f64; 3],
    /// Condition number of the centred, scaled design per component (NaN if not computed).
    pub condition_number: [f64; 3],
    /// Times of the spots used.
    pub used_ns: Vec<i64>,
    /// Residuals of the spots used, in the order of `used_ns` (nT).
    pub residuals: Vec<[f64; 3]>,
    /// Spots rejected by the robust rule.
    pub rejected: Vec<Rejection>,
    /// `[min, max]` of U, V, W over the spots used (nT).
    pub variometer_range: [[f64; 2]; 3],
    /// Decomposition of `matrix`.
    pub decomposition: Decomposition,
    /// Why the full model was refused.
    pub refusal: Option<Refusal>,
}

impl FittedCalibration {
    /// The matrix message for this fit.
    pub fn to_message(
        &self,
        station: &str,
        sensor: &str,
        seq: u64,
        t_ns: i64,
        spots_uncovered_ns: Vec<i64>,
    ) -> CalibrationMatrix {
        let first = self.used_ns.iter().min().copied().unwrap_or(t_ns);
        let last = self.used_ns.iter().max().copied().unwrap_or(t_ns);
        CalibrationMatrix {
            station: station.to_string(),
            sensor: sensor.to_string(),
            seq,
            t_ns,
            model: self.model,
            window_ns: [first, last],
            matrix: self.matrix,
            offset: self.offset,
            std_error_matrix: self.std_error_matrix,
            std_error_offset: self.std_error_offset,
            residual_rms: self.residual_rms,
            field_uncertainty: self.field_uncertainty,
            condition_number: self.condition_number,
            spots_used: self.used_ns.len() as u32,
            spots_rejected_ns: self.rejected.iter().map(|r| r.t_ns).collect(),
            spots_uncovered_ns,
            variometer_range: self.variometer_range,
            decomposition: self.decomposition,
            refusal: self.refusal.clone(),
        }
    }
}

/// The regressors and the three observed components of some spot pairs, laid out once for
/// every fit of the same spots.
struct Columns {
    x: Vec<[f64; 3]>,
    y: [Vec<f64>; 3],
}

impl Columns {
    fn of<'a>(pairs: impl Iterator<Item = &'a SpotPair> + Clone) -> Columns {
        Columns {
            x: pairs.clone().map(|p| p.variometer).collect(),
            y: [0, 1, 2].map(|c| pairs.clone().map(|p| p.spot[c]).collect()),
        }
    }

    fn full_fit(&self, weights: &[[f64; 3]]) -> Result<[ComponentFit; 3], LsqError> {
        let fit = |c: usize| {
            let w: Vec<f64> = weights.iter().map(|w| w[c]).collect();
            fit_component(&self.x, &self.y[c], &w)
        };
        Ok([fit(0)?, fit(1)?, fit(2)?])
    }

    /// The residuals of [`Columns::full_fit`] alone.
    fn residuals(&self, weights: &[[f64; 3]]) -> Option<[Vec<f64>; 3]> {
        let mut w = Vec::with_capacity(weights.len());
        let mut residuals = [Vec::new(), Vec::new(), Vec::new()];
        for (c, r) in residuals.iter_mut().enumerate() {
            w.clear();
            w.extend(weights.iter().map(|w| w[c]));
            fit_residuals(&self.x, &self.y[c], &w, r).ok()?;
        }
        Some(residuals)
    }
}

fn range_of(pairs: &[&SpotPair]) -> [[f64; 2]; 3] {
    [0, 1, 2].map(|j| {
        pairs
            .iter()
            .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], p| {
                [lo.min(p.variometer[j]), hi.max(p.variometer[j])]
            })
    })
}

/// Fits the calibration to the spot pairs of a window.
///
/// The full model is fitted when the kept spots number at least `min_spots`, the design's
/// condition number stays within `max_condition` and the propagated field uncertainty within
/// `max_field_uncertainty_nt`; otherwise the refusal is recorded and the offsets alone are
/// fitted on `fallback` (the previous full matrix) or the identity.
///
/// # Errors
/// [`FitError::NoSpots`] for an empty window.
pub fn fit(
    pairs: &[SpotPair],
    fallback: Option<&[[f64; 3]; 3]>,
    settings: &FitSettings,
) -> Result<FittedCalibration, FitError> {
    if pairs.is_empty() {
        return Err(FitError::NoSpots);
    }
    let prior: Vec<[f64; 3]> = pairs.iter().map(SpotPair::weights).collect();
    let mut condition_number = [f64::NAN; 3];

    let refusal = if pairs.len() < settings.min_spots {
        Refusal::TooFewSpots {
            got: pairs.len() as u32,
            need: settings.min_spots as u32,
        }
    } else {
        let columns = Columns::of(pairs.iter());
        let rejected = identify_outliers(&prior, settings.robust, settings.min_spots, |w| {
            columns.residuals(w)
        });
        let kept: Vec<&SpotPair> = (0..pairs.len())
            .filter(|k| !rejected[*k])
            .map(|k| &pairs[k])
            .collect();
        let kept_weights: Vec<[f64; 3]> = kept.iter().map(|p| p.weights()).collect();
        let final_fit = if kept.len() == pairs.len() {
            columns.full_fit(&kept_weights)
        } else {
            Columns::of(kept.iter().copied()).full_fit(&kept_weights)
        };
        match final_fit {
            Err(_) => Refusal::IllConditioned {
                condition_number: f64::INFINITY,
                limit: settings.max_condition,
            },
            Ok(fits) => {
                condition_number = [0, 1, 2].map(|c| fits[c].condition_number);
                let field_uncertainty = [0, 1, 2].map(|c| {
                    let mean_var = kept
                        .iter()
                        .map(|p| fits[c].prediction_std_error(p.variometer).powi(2))
                        .sum::<f64>()
                        / kept.len() as f64;
                    mean_var.sqrt()
                });
                let worst_condition = condition_number.iter().copied().fold(0.0, f64::max);
                let worst_uncertainty = field_uncertainty.iter().copied().fold(0.0, f64::max);
                if worst_condition > settings.max_condition {
                    Refusal::IllConditioned {
                        condition_number: worst_condition,
                        limit: settings.max_condition,
                    }
                } else if worst_uncertainty > settings.max_field_uncertainty_nt
                    || worst_uncertainty.is_nan()
                {
                    Refusal::FieldUncertainty {
                        uncertainty_nt: worst_uncertainty,
                        limit_nt: settings.max_field_uncertainty_nt,
                    }
                } else {
                    let matrix = [0, 1, 2].map(|c| fits[c].slopes);
                    let offset = [0, 1, 2].map(|c| fits[c].intercept);
                    let residual_of = |p: &SpotPair| {
                        let fitted = baseline::apply(&matrix, &offset, &p.variometer);
                        [
                            p.spot[0] - fitted[0],
                            p.spot[1] - fitted[1],
                            p.spot[2] - fitted[2],
                        ]
                    };
                    return Ok(FittedCalibration {
                        model: Model::Full,
                        matrix,
                        offset,
                        std_error_matrix: [0, 1, 2].map(|c| fits[c].std_error_slopes),
                        std_error_offset: [0, 1, 2].map(|c| fits[c].std_error_intercept),
                        residual_rms: [0, 1, 2].map(|c| fits[c].residual_rms),
                        field_uncertainty,
                        condition_number,
                        used_ns: kept.iter().map(|p| p.t_ns).collect(),
                        residuals: kept.iter().map(|p| residual_of(p)).collect(),
                        rejected: (0..pairs.len())
                            .filter(|k| rejected[*k])
                            .map(|k| Rejection {
                                t_ns: pairs[k].t_ns,
                                residual: residual_of(&pairs[k]),
                            })
                            .collect(),
                        variometer_range: range_of(&kept),
                        decomposition: decompose(&matrix),
                        refusal: None,
                    });
                }
            }
        }
    };
    let mut fitted = fit_offsets(pairs, fallback.unwrap_or(&IDENTITY), settings.robust)?;
    fitted.refusal = Some(refusal);
    fitted.condition_number = condition_number;
    Ok(fitted)
}

/// Fits the offsets alone on a fixed matrix: per component the weighted mean of `spot − M·v`
/// (classic baselines), with the robust rule applied to those baselines.
///
/// # Errors
/// [`FitError::NoSpots`] for an empty window.
pub fn fit_offsets(
    pairs: &[SpotPair],
    matrix: &[[f64; 3]; 3],
    robust: RobustRule,
) -> Result<FittedCalibration, FitError> {
    if pairs.is_empty() {
        return Err(FitError::NoSpots);
    }
    let prior: Vec<[f64; 3]> = pairs.iter().map(SpotPair::weights).collect();
    let baselines: Vec<[f64; 3]> = pairs
        .iter()
        .map(|p| baseline::after(&p.spot, matrix, &p.variometer))
        .collect();
    let component = |c: usize| baselines.iter().map(|b| b[c]).collect::<Vec<f64>>();
    let rejected = identify_outliers(&prior, robust, 2, |w| {
        let fits =
            [0, 1, 2].map(|c| fit_mean(&component(c), &w.iter().map(|w| w[c]).collect::<Vec<_>>()));
        match fits {
            [Ok(x), Ok(y), Ok(z)] => Some([x.residuals, y.residuals, z.residuals]),
            _ => None,
        }
    });
    let kept: Vec<usize> = (0..pairs.len()).filter(|k| !rejected[*k]).collect();
    let fits = [0, 1, 2].map(|c| {
        let y: Vec<f64> = kept.iter().map(|k| baselines[*k][c]).collect();
        let w: Vec<f64> = kept.iter().map(|k| prior[*k][c]).collect();
        fit_mean(&y, &w)
    });
    let [x, y, z] = fits;
    let fits = [x?, y?, z?];
    let offset = [0, 1, 2].map(|c| fits[c].mean);
    let residual_of = |k: usize| [0, 1, 2].map(|c| baselines[k][c] - offset[c]);
    let kept_pairs: Vec<&SpotPair> = kept.iter().map(|k| &pairs[*k]).collect();
    Ok(FittedCalibration {
        model: Model::OffsetsOnly,
        matrix: *matrix,
        offset,
        std_error_matrix: [[0.0; 3]; 3],
        std_error_offset: [0, 1, 2].map(|c| fits[c].std_error),
        residual_rms: [0, 1, 2].map(|c| fits[c].residual_rms),
        field_uncertainty: [0, 1, 2].map(|c| fits[c].std_error),
        condition_number: [f64::NAN; 3],
        used_ns: kept_pairs.iter().map(|p| p.t_ns).collect(),
        residuals: kept.iter().map(|k| residual_of(*k)).collect(),
        rejected: (0..pairs.len())
            .filter(|k| rejected[*k])
            .map(|k| Rejection {
                t_ns: pairs[k].t_ns,
                residual: residual_of(k),
            })
            .collect(),
        variometer_range: range_of(&kept_pairs),
        decomposition: decompose(matrix),
        refusal: None,
    })
}
