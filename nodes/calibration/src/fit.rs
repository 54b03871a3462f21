//! The calibration fit: robust per-component least squares of paper Eq. 12, the refusal rule,
//! and the offsets-only fallback (docs/guide.md, "Concepts": "Refusal and fallback").

use crate::baseline;
use crate::decompose::decompose;
use crate::lsq::{
    excursion_std_error, fit_component, fit_line, fit_mean, fit_residuals, slope_block,
    with_offset, ComponentFit, LsqError, PARAMETERS,
};
use crate::robust::{identify_outliers, RobustRule};
use geomag_messages::{CalibrationMatrix, Decomposition, Model, Refusal};
use nalgebra::Matrix3;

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

/// Settings of the fit, with the defaults docs/guide.md's "Concepts" states.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FitSettings {
    min_spots: usize,
    max_condition: f64,
    max_field_uncertainty_nt: f64,
    robust: RobustRule,
    excursion_nt: f64,
    max_excursion_uncertainty_nt: f64,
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
            excursion_nt: 100.0,
            max_excursion_uncertainty_nt: 1.0,
        }
    }
}

impl FitSettings {
    /// The defaults: 24 spots, condition number 1000, 0.5 nT, Tukey, 1 nT at a 100 nT
    /// excursion.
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
        self.max_field_uncertainty_nt = positive_nt("max-field-uncertainty", x)?;
        Ok(self)
    }

    /// The field excursion at which a matrix's determinacy is judged (nT).
    ///
    /// # Errors
    /// [`SettingsError`] unless positive and finite.
    pub fn with_excursion_nt(mut self, x: f64) -> Result<Self, SettingsError> {
        self.excursion_nt = positive_nt("excursion", x)?;
        Ok(self)
    }

    /// The excursion uncertainty above which a new full fit does not replace a better
    /// determined full matrix in use (nT).
    ///
    /// # Errors
    /// [`SettingsError`] unless positive and finite.
    pub fn with_max_excursion_uncertainty_nt(mut self, x: f64) -> Result<Self, SettingsError> {
        self.max_excursion_uncertainty_nt = positive_nt("max-excursion-uncertainty", x)?;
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
    /// The field excursion at which determinacy is judged (nT).
    pub fn excursion_nt(&self) -> f64 {
        self.excursion_nt
    }
    /// The excursion uncertainty limit (nT).
    pub fn max_excursion_uncertainty_nt(&self) -> f64 {
        self.max_excursion_uncertainty_nt
    }
}

/// The robust rule rejects nothing in a window of fewer spots (twice the parameters of the
/// full model): the robust scale of a handful of residuals is itself too uncertain to judge
/// them by.
pub const MIN_SPOTS_FOR_REJECTION: usize = 2 * PARAMETERS;

/// Plausible scale factors of a variometer (dimensionless, by absolute value).
pub const PLAUSIBLE_SCALE: std::ops::RangeInclusive<f64> = 0.8..=1.2;
/// Largest plausible non-orthogonality angle (degrees).
pub const PLAUSIBLE_NON_ORTHOGONALITY_DEG: f64 = 5.0;

/// A full matrix beyond the plausible range by more than this many standard errors of the
/// decomposed quantity is implausible; closer, it is only doubtful.
pub const IMPLAUSIBLE_Z: f64 = 3.0;

/// A decomposed quantity of a matrix outside its plausible range.
#[derive(Debug, Clone, PartialEq)]
pub struct Doubt {
    /// Which: `scale U`, or `non-orthogonality (U, V)`.
    pub quantity: String,
    /// Its value (dimensionless for a scale, degrees for a non-orthogonality).
    pub value: f64,
    /// Its standard error, from the matrix's covariance (same unit).
    pub std_error: f64,
    /// The bound it passes (same unit).
    pub bound: f64,
    /// `""` or `"°"`.
    pub unit: &'static str,
}

impl Doubt {
    /// How many standard errors beyond its bound (NaN when the SE is unknown).
    pub fn excess_z(&self) -> f64 {
        (self.value.abs() - self.bound).abs() / self.std_error
    }
}

impl std::fmt::Display for Doubt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {:.4}{u} ± {:.4}{u} beyond the bound {}{u}",
            self.quantity,
            self.value,
            self.std_error,
            self.bound,
            u = self.unit
        )
    }
}

/// How a full matrix compares with what a variometer can be (scale factors in
/// [`PLAUSIBLE_SCALE`], non-orthogonality at most [`PLAUSIBLE_NON_ORTHOGONALITY_DEG`]), its
/// uncertainty taken into account.
#[derive(Debug, Clone, PartialEq)]
pub enum Plausibility {
    /// Every quantity inside the range.
    Plausible,
    /// Some outside, each by at most [`IMPLAUSIBLE_Z`] SE (or with no SE to judge by): the
    /// matrix is poorly determined rather than impossible.
    Doubtful(Vec<Doubt>),
    /// Some quantity beyond the range by more than [`IMPLAUSIBLE_Z`] SE: wrong units or
    /// wrong inputs, not a variometer.
    Implausible(Vec<Doubt>),
}

/// The plausibility of `matrix` with its per-component covariance over (m1, m2, m3, offset).
pub fn plausibility(matrix: &[[f64; 3]; 3], covariance: &[[[f64; 4]; 4]; 3]) -> Plausibility {
    let d = crate::decompose::decompose(matrix);
    let se = crate::decompose::std_errors(matrix, covariance);
    let mut doubts = Vec::new();
    for (axis, (&k, &e)) in ["U", "V", "W"].iter().zip(d.scale.iter().zip(&se.scale)) {
        let (lo, hi) = (*PLAUSIBLE_SCALE.start(), *PLAUSIBLE_SCALE.end());
        if !PLAUSIBLE_SCALE.contains(&k.abs()) {
            doubts.push(Doubt {
                quantity: format!("scale {axis}"),
                value: k,
                std_error: e,
                bound: if k.abs() < lo { lo } else { hi },
                unit: "",
            });
        }
    }
    let pairs = ["(U, V)", "(U, W)", "(V, W)"];
    for (pair, (&n, &e)) in pairs.iter().zip(
        d.non_orthogonality_deg
            .iter()
            .zip(&se.non_orthogonality_deg),
    ) {
        if n.abs() > PLAUSIBLE_NON_ORTHOGONALITY_DEG {
            doubts.push(Doubt {
                quantity: format!("non-orthogonality {pair}"),
                value: n,
                std_error: e,
                bound: PLAUSIBLE_NON_ORTHOGONALITY_DEG,
                unit: "°",
            });
        }
    }
    if doubts.is_empty() {
        Plausibility::Plausible
    } else if doubts.iter().any(|d| d.excess_z() > IMPLAUSIBLE_Z) {
        Plausibility::Implausible(doubts)
    } else {
        Plausibility::Doubtful(doubts)
    }
}

/// The full matrix whose coefficients are in use, as the next fit sees it: the fallback of
/// an offsets-only fit and the measure a new full fit must beat.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InUse {
    /// Its coefficients.
    pub matrix: [[f64; 3]; 3],
    /// Its covariance per component over (m1, m2, m3, offset); only the slope block is used.
    pub covariance: [[[f64; 4]; 4]; 3],
    /// Its excursion uncertainty per X, Y, Z (nT).
    pub excursion_uncertainty: [f64; 3],
    /// A new fit worse determined than this one (and over the limit) does not replace it.
    /// Off once the matrix is known wrong or stale (a scale or orientation alert, a window
    /// restart).
    pub protected: bool,
}

impl InUse {
    /// A published full matrix, protected.
    pub fn of(matrix: &CalibrationMatrix) -> InUse {
        InUse {
            matrix: matrix.matrix,
            covariance: matrix.covariance,
            excursion_uncertainty: matrix.excursion_uncertainty,
            protected: true,
        }
    }

    /// A fit's matrix, protected.
    pub fn of_fit(fitted: &FittedCalibration) -> InUse {
        InUse {
            matrix: fitted.matrix,
            covariance: fitted.covariance,
            excursion_uncertainty: fitted.excursion_uncertainty,
            protected: true,
        }
    }

    fn worst_excursion_uncertainty(&self) -> f64 {
        worst(&self.excursion_uncertainty)
    }
}

/// The largest of three figures; NaN when any is.
fn worst(values: &[f64; 3]) -> f64 {
    if values.iter().any(|v| v.is_nan()) {
        return f64::NAN;
    }
    values.iter().copied().fold(0.0, f64::max)
}

/// `x` when it is a positive, finite number of nT.
fn positive_nt(setting: &'static str, x: f64) -> Result<f64, SettingsError> {
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(SettingsError {
            setting,
            value: x.to_string(),
            expected: "a positive number of nT",
        })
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
    /// Standard errors of the matrix (an offsets-only fit: the kept matrix's, from
    /// `covariance`; NaN on the identity, whose error is unknown).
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
    /// Covariance per component over (m1, m2, m3, offset), uncentred.
    pub covariance: [[[f64; 4]; 4]; 3],
    /// The excursion at which `excursion_uncertainty` is judged (nT).
    pub excursion_nt: f64,
    /// 1-σ uncertainty of each corrected component at ±`excursion_nt` from the window's mean
    /// variometer value along U, V or W, the largest of the three (nT).
    pub excursion_uncertainty: [f64; 3],
    /// Rate of the offsets on a drift line (nT/day from the fit's time; zero otherwise).
    pub offset_rate_nt_per_day: [f64; 3],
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
            covariance: self.covariance,
            excursion_nt: self.excursion_nt,
            excursion_uncertainty: self.excursion_uncertainty,
            offset_rate_nt_per_day: self.offset_rate_nt_per_day,
            estimator: geomag_messages::Estimator::Window,
            variometer_reference: None,
            state_covariance: Vec::new(),
            temperature_terms: Vec::new(),
        }
    }

    /// The full model's matrix implausible for a variometer (see [`plausibility`]).
    fn implausible(&self) -> Option<Refusal> {
        let d = &self.decomposition;
        matches!(
            plausibility(&self.matrix, &self.covariance),
            Plausibility::Implausible(_)
        )
        .then_some(Refusal::Implausible {
            scale: d.scale,
            non_orthogonality_deg: d.non_orthogonality_deg,
        })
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

/// Per component, the weighted mean of the regressors of the kept spots.
fn weighted_means(pairs: &[&SpotPair]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|c| {
        let mut sum = [0.0; 3];
        let mut weight = 0.0;
        for p in pairs {
            let w = p.weights()[c];
            weight += w;
            for j in 0..3 {
                sum[j] += w * p.variometer[j];
            }
        }
        sum.map(|s| s / weight)
    })
}

/// Fits the calibration to the spot pairs of a window (docs/guide.md, "Concepts": "Refusal and
/// fallback" and "Robust rule, before counting").
///
/// The robust rule runs first, on the full model wherever it can be fitted, and the kept
/// spots are counted. The full model is published when at least `min_spots` are kept, the
/// design's condition number stays within `max_condition`, the in-window field uncertainty
/// (the scatter guard) within `max_field_uncertainty_nt`, the matrix is plausible, and — when
/// a protected full matrix is in use — the new excursion uncertainty is within
/// `max_excursion_uncertainty_nt` or no worse than the one in use. Otherwise the refusal is
/// recorded and the offsets alone are fitted on the matrix in use (the identity when there is
/// none), on the spots the full robust fit kept.
///
/// # Errors
/// [`FitError::NoSpots`] for an empty window.
pub fn fit(
    pairs: &[SpotPair],
    in_use: Option<&InUse>,
    settings: &FitSettings,
) -> Result<FittedCalibration, FitError> {
    if pairs.is_empty() {
        return Err(FitError::NoSpots);
    }
    let prior: Vec<[f64; 3]> = pairs.iter().map(SpotPair::weights).collect();
    let columns = Columns::of(pairs.iter());
    // The full model rejects blunders once it has some redundancy; `None` when it cannot be
    // fitted at all.
    let rejected = if pairs.len() >= MIN_SPOTS_FOR_REJECTION {
        identify_outliers(&prior, settings.robust, PARAMETERS + 1, |w| {
            columns.residuals(w)
        })
    } else {
        None
    };
    let Some(rejected) = rejected else {
        // No full model to reject with: the rule runs on the baselines of the matrix in use.
        let mut fitted = fit_offsets(pairs, in_use, settings)?;
        let kept = fitted.used_ns.len();
        fitted.refusal = Some(if kept < settings.min_spots {
            Refusal::TooFewSpots {
                got: kept as u32,
                need: settings.min_spots as u32,
            }
        } else {
            Refusal::IllConditioned {
                condition_number: f64::INFINITY,
                limit: settings.max_condition,
            }
        });
        return Ok(fitted);
    };
    let kept: Vec<&SpotPair> = (0..pairs.len())
        .filter(|k| !rejected[*k])
        .map(|k| &pairs[k])
        .collect();
    let (refusal, condition_number) = match full_model(pairs, &rejected, &kept, &columns, settings)
    {
        Ok(full) => match judge(&full, in_use, settings) {
            None => return Ok(full),
            Some(refusal) => (refusal, full.condition_number),
        },
        Err(refusal) => (refusal, [f64::NAN; 3]),
    };
    let mut fitted = offsets_on(pairs, &rejected, in_use, settings)?;
    fitted.refusal = Some(refusal);
    fitted.condition_number = condition_number;
    Ok(fitted)
}

/// Whether a full fit may be published: `None`, or the refusal that keeps it back.
fn judge(
    full: &FittedCalibration,
    in_use: Option<&InUse>,
    settings: &FitSettings,
) -> Option<Refusal> {
    let worst_condition = full.condition_number.iter().copied().fold(0.0, f64::max);
    let worst_uncertainty = worst(&full.field_uncertainty);
    if worst_condition > settings.max_condition {
        return Some(Refusal::IllConditioned {
            condition_number: worst_condition,
            limit: settings.max_condition,
        });
    }
    if worst_uncertainty.is_nan() || worst_uncertainty > settings.max_field_uncertainty_nt {
        return Some(Refusal::FieldUncertainty {
            uncertainty_nt: worst_uncertainty,
            limit_nt: settings.max_field_uncertainty_nt,
        });
    }
    if let Some(implausible) = full.implausible() {
        return Some(implausible);
    }
    let new = worst(&full.excursion_uncertainty);
    if let Some(current) = in_use.filter(|m| m.protected) {
        let old = current.worst_excursion_uncertainty();
        // A NaN figure of the matrix in use cannot be beaten or trusted: the new one wins.
        if new > settings.max_excursion_uncertainty_nt && new > old {
            return Some(Refusal::Undetermined {
                new: full.excursion_uncertainty,
                current: current.excursion_uncertainty,
            });
        }
    }
    None
}

/// The full model fitted on the kept spots, or the refusal that stops it before judging.
fn full_model(
    pairs: &[SpotPair],
    rejected: &[bool],
    kept: &[&SpotPair],
    columns: &Columns,
    settings: &FitSettings,
) -> Result<FittedCalibration, Refusal> {
    if kept.len() < settings.min_spots {
        return Err(Refusal::TooFewSpots {
            got: kept.len() as u32,
            need: settings.min_spots as u32,
        });
    }
    let kept_weights: Vec<[f64; 3]> = kept.iter().map(|p| p.weights()).collect();
    let fits = if kept.len() == pairs.len() {
        columns.full_fit(&kept_weights)
    } else {
        Columns::of(kept.iter().copied()).full_fit(&kept_weights)
    }
    .map_err(|_| Refusal::IllConditioned {
        condition_number: f64::INFINITY,
        limit: settings.max_condition,
    })?;
    let field_uncertainty = [0, 1, 2].map(|c| {
        let mean_var = kept
            .iter()
            .map(|p| fits[c].prediction_std_error(p.variometer).powi(2))
            .sum::<f64>()
            / kept.len() as f64;
        mean_var.sqrt()
    });
    let matrix = [0, 1, 2].map(|c| fits[c].slopes);
    let offset = [0, 1, 2].map(|c| fits[c].intercept);
    let covariance = [0, 1, 2].map(|c| fits[c].covariance());
    let residual_of = |p: &SpotPair| {
        let fitted = baseline::apply(&matrix, &offset, &p.variometer);
        [0, 1, 2].map(|c| p.spot[c] - fitted[c])
    };
    Ok(FittedCalibration {
        model: Model::Full,
        matrix,
        offset,
        std_error_matrix: [0, 1, 2].map(|c| fits[c].std_error_slopes),
        std_error_offset: [0, 1, 2].map(|c| fits[c].std_error_intercept),
        residual_rms: [0, 1, 2].map(|c| fits[c].residual_rms),
        field_uncertainty,
        condition_number: [0, 1, 2].map(|c| fits[c].condition_number),
        used_ns: kept.iter().map(|p| p.t_ns).collect(),
        residuals: kept.iter().map(|p| residual_of(p)).collect(),
        rejected: (0..pairs.len())
            .filter(|k| rejected[*k])
            .map(|k| Rejection {
                t_ns: pairs[k].t_ns,
                residual: residual_of(&pairs[k]),
            })
            .collect(),
        variometer_range: range_of(kept),
        decomposition: decompose(&matrix),
        refusal: None,
        covariance,
        excursion_nt: settings.excursion_nt,
        excursion_uncertainty: [0, 1, 2].map(|c| {
            excursion_std_error(
                &covariance[c],
                fits[c].mean_regressors,
                settings.excursion_nt,
            )
        }),
        offset_rate_nt_per_day: [0.0; 3],
    })
}

/// Fits the offsets alone on the matrix in use (the identity when there is none): per
/// component the weighted mean of `spot − M·v` (classic baselines), with the robust rule
/// applied to those baselines.
///
/// # Errors
/// [`FitError::NoSpots`] for an empty window.
pub fn fit_offsets(
    pairs: &[SpotPair],
    in_use: Option<&InUse>,
    settings: &FitSettings,
) -> Result<FittedCalibration, FitError> {
    if pairs.is_empty() {
        return Err(FitError::NoSpots);
    }
    let matrix = in_use.map_or(&IDENTITY, |m| &m.matrix);
    let prior: Vec<[f64; 3]> = pairs.iter().map(SpotPair::weights).collect();
    let baselines: Vec<[f64; 3]> = pairs
        .iter()
        .map(|p| baseline::after(&p.spot, matrix, &p.variometer))
        .collect();
    let component = |c: usize| baselines.iter().map(|b| b[c]).collect::<Vec<f64>>();
    let rejected = identify_outliers(&prior, settings.robust, MIN_SPOTS_FOR_REJECTION - 1, |w| {
        let fits =
            [0, 1, 2].map(|c| fit_mean(&component(c), &w.iter().map(|w| w[c]).collect::<Vec<_>>()));
        match fits {
            [Ok(x), Ok(y), Ok(z)] => Some([x.residuals, y.residuals, z.residuals]),
            _ => None,
        }
    })
    .unwrap_or_else(|| vec![false; pairs.len()]);
    offsets_on(pairs, &rejected, in_use, settings)
}

/// The offsets-only fit on the spots not `rejected`. Its covariance carries the slope
/// covariance of the matrix it keeps (NaN for the identity, whose error is unknown) and the
/// refitted offsets' own variance; the offsets, being means at the window's mean variometer
/// value ū, also carry the slopes' error there (`ūᵀ·C·ū`, cross terms `−C·ū`), so that the
/// excursion uncertainty is judged from ū as for a full fit.
fn offsets_on(
    pairs: &[SpotPair],
    rejected: &[bool],
    in_use: Option<&InUse>,
    settings: &FitSettings,
) -> Result<FittedCalibration, FitError> {
    let matrix = in_use.map_or(IDENTITY, |m| m.matrix);
    let kept: Vec<usize> = (0..pairs.len()).filter(|k| !rejected[*k]).collect();
    if kept.is_empty() {
        return Err(FitError::NoSpots);
    }
    let prior: Vec<[f64; 3]> = pairs.iter().map(SpotPair::weights).collect();
    let baselines: Vec<[f64; 3]> = pairs
        .iter()
        .map(|p| baseline::after(&p.spot, &matrix, &p.variometer))
        .collect();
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
    let means = weighted_means(&kept_pairs);
    let covariance = [0, 1, 2].map(|c| {
        let slopes = in_use.map_or(Matrix3::from_element(f64::NAN), |m| {
            slope_block(&m.covariance[c])
        });
        with_offset(&slopes, fits[c].std_error.powi(2), means[c])
    });
    Ok(FittedCalibration {
        model: Model::OffsetsOnly,
        matrix,
        offset,
        // The kept matrix's, as its covariance carries them (NaN on the identity).
        std_error_matrix: [0, 1, 2].map(|c| [0, 1, 2].map(|j| covariance[c][j][j].sqrt())),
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
        decomposition: decompose(&matrix),
        refusal: None,
        covariance,
        excursion_nt: settings.excursion_nt,
        excursion_uncertainty: [0, 1, 2]
            .map(|c| excursion_std_error(&covariance[c], means[c], settings.excursion_nt)),
        offset_rate_nt_per_day: [0.0; 3],
    })
}

/// While a baseline drift lasts (docs/guide.md, "Automatic control"): an offsets-only fit's offsets
/// become, per component, a weighted line in time through the baselines `spot − M·v` of
/// `pairs` (the few most recent spots), evaluated at `epoch_ns` and carrying its rate, so that
/// the corrected field follows the drift between spots instead of lagging behind a mean. A
/// component whose line is not significant ([`DRIFT_LINE_Z`]) keeps the plain mean of those
/// baselines. The robust rule is not applied: about a mean it would reject the ends of the
/// ramp. Fewer than three spots leave the fit as it is.
pub fn follow_drift(fitted: &mut FittedCalibration, pairs: &[SpotPair], epoch_ns: i64) {
    let days: Vec<f64> = pairs
        .iter()
        .map(|p| (p.t_ns - epoch_ns) as f64 / geomag_messages::time::NANOS_PER_DAY as f64)
        .collect();
    let refs: Vec<&SpotPair> = pairs.iter().collect();
    let means = weighted_means(&refs);
    let mut lines = Vec::with_capacity(3);
    for c in 0..3 {
        let y: Vec<f64> = pairs
            .iter()
            .map(|p| baseline::after(&p.spot, &fitted.matrix, &p.variometer)[c])
            .collect();
        let w: Vec<f64> = pairs.iter().map(|p| p.weights()[c]).collect();
        let (Ok(line), Ok(mean)) = (fit_line(&days, &y, &w), fit_mean(&y, &w)) else {
            return;
        };
        lines.push((line, mean));
    }
    fitted.used_ns = pairs.iter().map(|p| p.t_ns).collect();
    fitted.rejected.clear();
    fitted.residuals = vec![[0.0; 3]; pairs.len()];
    for (c, (line, mean)) in lines.iter().enumerate() {
        let follows = line.slope.abs() >= DRIFT_LINE_Z * line.std_error_slope;
        let (offset, rate, se, rms, residuals) = if follows {
            (
                line.intercept,
                line.slope,
                line.std_error_intercept,
                line.residual_rms,
                &line.residuals,
            )
        } else {
            (
                mean.mean,
                0.0,
                mean.std_error,
                mean.residual_rms,
                &mean.residuals,
            )
        };
        fitted.offset[c] = offset;
        fitted.offset_rate_nt_per_day[c] = rate;
        fitted.std_error_offset[c] = se;
        fitted.field_uncertainty[c] = se;
        fitted.residual_rms[c] = rms;
        let slopes = slope_block(&fitted.covariance[c]);
        fitted.covariance[c] = with_offset(&slopes, se.powi(2), means[c]);
        fitted.excursion_uncertainty[c] =
            excursion_std_error(&fitted.covariance[c], means[c], fitted.excursion_nt);
        for (k, residual) in fitted.residuals.iter_mut().enumerate() {
            residual[c] = residuals[k];
        }
    }
}

/// A component's offsets follow its drift line when the line's slope exceeds this many of
/// its standard errors.
pub const DRIFT_LINE_Z: f64 = 3.0;
