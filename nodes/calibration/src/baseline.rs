//! Baselines (paper Eq. 2), the corrected field, and adopted baseline models.

use crate::lsq::LsqError;
use geomag_messages::time::NANOS_PER_DAY;
use nalgebra::{DMatrix, DVector};

/// Applies a calibration: `x = ((m11·u + m12·v) + m13·w) + x0`, likewise y and z, in f64 in
/// exactly this order and without fused multiply-add, so that anyone re-applying a published
/// matrix gets the same bits. A NaN input component gives NaN outputs.
#[inline]
pub fn apply(matrix: &[[f64; 3]; 3], offset: &[f64; 3], uvw: &[f64; 3]) -> [f64; 3] {
    let row = |i: usize| {
        ((matrix[i][0] * uvw[0] + matrix[i][1] * uvw[1]) + matrix[i][2] * uvw[2]) + offset[i]
    };
    [row(0), row(1), row(2)]
}

/// The temperature terms of a calibration: `κ_kj·(T_j − T_j,ref)` added to component k after
/// [`apply`], per temperature j (sensor, electronics).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct TemperatureTerms {
    /// κ per component X, Y, Z and temperature (nT/°C); 0 where a term is off.
    pub coefficient: [[f64; 2]; 3],
    /// `T_ref` per temperature (°C); `None`: the term is off.
    pub reference: [Option<f64>; 2],
}

impl TemperatureTerms {
    /// No temperature term.
    pub const NONE: TemperatureTerms = TemperatureTerms {
        coefficient: [[0.0; 2]; 3],
        reference: [None; 2],
    };

    /// Whether any term is on.
    pub fn is_on(&self) -> bool {
        self.reference.iter().any(Option::is_some)
    }

    /// What the terms add to X, Y, Z for the temperatures `temperature` (°C):
    /// `κ_k1·(T_1 − T_1,ref) + κ_k2·(T_2 − T_2,ref)`, in this order; a term that is off, or
    /// whose temperature is missing (NaN), adds nothing.
    #[inline]
    pub fn at(&self, temperature: &[f64; 2]) -> [f64; 3] {
        let delta = temperature_deltas(temperature, &self.reference);
        [0, 1, 2].map(|k| self.coefficient[k][0] * delta[0] + self.coefficient[k][1] * delta[1])
    }
}

/// `T − T_ref` per temperature: 0 for a term that is off or a temperature that is missing.
#[inline]
pub fn temperature_deltas(temperature: &[f64; 2], reference: &[Option<f64>; 2]) -> [f64; 2] {
    [0, 1].map(|j| match reference[j] {
        Some(t_ref) if temperature[j].is_finite() => temperature[j] - t_ref,
        _ => 0.0,
    })
}

/// [`apply`], then the temperature terms added: `x = (M·u + o) + Σ_j κ_j·(T_j − T_j,ref)`.
#[inline]
pub fn apply_with_temperature(
    matrix: &[[f64; 3]; 3],
    offset: &[f64; 3],
    terms: &TemperatureTerms,
    uvw: &[f64; 3],
    temperature: &[f64; 2],
) -> [f64; 3] {
    let x = apply(matrix, offset, uvw);
    if !terms.is_on() {
        return x;
    }
    let t = terms.at(temperature);
    [x[0] + t[0], x[1] + t[1], x[2] + t[2]]
}

/// Baseline before calibration: `spot − v`.
pub fn before(spot: &[f64; 3], uvw: &[f64; 3]) -> [f64; 3] {
    [spot[0] - uvw[0], spot[1] - uvw[1], spot[2] - uvw[2]]
}

/// Baseline after calibration: `spot − M·v`.
pub fn after(spot: &[f64; 3], matrix: &[[f64; 3]; 3], uvw: &[f64; 3]) -> [f64; 3] {
    let mv = apply(matrix, &[0.0; 3], uvw);
    [spot[0] - mv[0], spot[1] - mv[1], spot[2] - mv[2]]
}

/// The kind of adopted baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdoptionModel {
    /// One weighted mean per component.
    Constant,
    /// A polynomial of the given degree in time (days since the start of validity).
    Polynomial(usize),
}

impl AdoptionModel {
    /// The name used on the command line and in calibration.json: `constant` or `poly:N`.
    pub fn name(self) -> String {
        match self {
            AdoptionModel::Constant => "constant".to_string(),
            AdoptionModel::Polynomial(n) => format!("poly:{n}"),
        }
    }
}

impl std::str::FromStr for AdoptionModel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "constant" {
            return Ok(AdoptionModel::Constant);
        }
        s.strip_prefix("poly:")
            .and_then(|n| n.parse::<usize>().ok())
            .filter(|n| *n <= 5)
            .map(AdoptionModel::Polynomial)
            .ok_or_else(|| {
                format!("unknown baseline model {s:?} (expected constant or poly:N with N ≤ 5)")
            })
    }
}

/// An adopted baseline: per component, `b(t) = Σ c_i τ^i`, τ = (t − valid_start) in days,
/// valid on `[valid_start, valid_end]`; outside it the value at the nearer end is held.
#[derive(Debug, Clone, PartialEq)]
pub struct AdoptedBaseline {
    /// The model fitted.
    pub model: AdoptionModel,
    /// Coefficients per X, Y, Z, lowest power first (nT, nT/day, nT/day², …).
    pub coefficients: [Vec<f64>; 3],
    /// First spot time used.
    pub valid_start_ns: i64,
    /// Last spot time used.
    pub valid_end_ns: i64,
}

impl AdoptedBaseline {
    /// Fits the model to baseline points `(t, value)` with weights per component.
    ///
    /// # Errors
    /// [`LsqError`] when there are fewer points than coefficients or the times coincide.
    pub fn fit(
        model: AdoptionModel,
        times_ns: &[i64],
        values: &[[f64; 3]],
        weights: &[[f64; 3]],
    ) -> Result<AdoptedBaseline, LsqError> {
        let degree = match model {
            AdoptionModel::Constant => 0,
            AdoptionModel::Polynomial(n) => n,
        };
        let n = times_ns.len();
        if n < degree + 1 {
            return Err(LsqError::TooFewPoints { got: n });
        }
        let valid_start_ns = *times_ns.iter().min().expect("non-empty");
        let valid_end_ns = *times_ns.iter().max().expect("non-empty");
        let tau: Vec<f64> = times_ns
            .iter()
            .map(|t| (t - valid_start_ns) as f64 / NANOS_PER_DAY as f64)
            .collect();
        let coefficients = [0, 1, 2].map(|c| -> Result<Vec<f64>, LsqError> {
            let w: Vec<f64> = weights.iter().map(|w| w[c]).collect();
            if degree == 0 {
                return Ok(vec![
                    crate::lsq::fit_mean(&values.iter().map(|v| v[c]).collect::<Vec<_>>(), &w)?
                        .mean,
                ]);
            }
            let a = DMatrix::from_fn(n, degree + 1, |k, i| w[k].sqrt() * tau[k].powi(i as i32));
            let b = DVector::from_fn(n, |k, _| w[k].sqrt() * values[k][c]);
            let svd = a.svd(true, true);
            let s = &svd.singular_values;
            if s.min() <= s.max() * 1e-12 {
                return Err(LsqError::Singular);
            }
            let x = svd.solve(&b, 0.0).map_err(|_| LsqError::Singular)?;
            Ok(x.iter().copied().collect())
        });
        let [x, y, z] = coefficients;
        Ok(AdoptedBaseline {
            model,
            coefficients: [x?, y?, z?],
            valid_start_ns,
            valid_end_ns,
        })
    }

    /// The baseline at `t_ns` (held constant outside the validity interval).
    pub fn at(&self, t_ns: i64) -> [f64; 3] {
        let t = t_ns.clamp(self.valid_start_ns, self.valid_end_ns);
        let tau = (t - self.valid_start_ns) as f64 / NANOS_PER_DAY as f64;
        [0, 1, 2].map(|c| {
            self.coefficients[c]
                .iter()
                .rev()
                .fold(0.0, |acc, k| acc * tau + k)
        })
    }

    /// Whether the baseline is the same at every instant.
    pub fn is_constant(&self) -> bool {
        self.coefficients.iter().all(|c| c.len() == 1)
    }
}

/// Adopted baselines, one per interval between baseline jumps: piece k applies from its
/// `from_ns` (the first piece from the beginning of time) until the next piece's.
#[derive(Debug, Clone, PartialEq)]
pub struct PiecewiseBaseline {
    /// The pieces, in time order; never empty.
    pub pieces: Vec<BaselinePiece>,
}

/// One piece of a [`PiecewiseBaseline`].
#[derive(Debug, Clone, PartialEq)]
pub struct BaselinePiece {
    /// Start of the interval it applies to (`None` for the first piece).
    pub from_ns: Option<i64>,
    /// The baseline over that interval.
    pub baseline: AdoptedBaseline,
}

impl PiecewiseBaseline {
    /// A single baseline for all times.
    pub fn single(baseline: AdoptedBaseline) -> PiecewiseBaseline {
        PiecewiseBaseline {
            pieces: vec![BaselinePiece {
                from_ns: None,
                baseline,
            }],
        }
    }

    /// Fits `model` on each interval between `breaks_ns` (sorted), to the points in it.
    /// A piece with too few points for the model gets their weighted mean; a piece with no
    /// point (breaks a few spots apart, their spots rejected) is not made: the break that
    /// would end it goes, so that the interval joins the piece after it.
    ///
    /// # Errors
    /// [`LsqError`] when there is no point at all.
    pub fn fit(
        model: AdoptionModel,
        breaks_ns: &[i64],
        times_ns: &[i64],
        values: &[[f64; 3]],
        weights: &[[f64; 3]],
    ) -> Result<PiecewiseBaseline, LsqError> {
        let holds = |from: Option<i64>, to: Option<i64>| {
            times_ns
                .iter()
                .any(|t| from.is_none_or(|f| *t >= f) && to.is_none_or(|e| *t < e))
        };
        let mut kept: Vec<i64> = Vec::new();
        for b in breaks_ns {
            match kept.last() {
                // The piece from the last kept break has no point before this one: this
                // break goes, its points join that piece.
                Some(last) if !holds(Some(*last), Some(*b)) => {}
                // Likewise the first piece, before every break.
                None if !holds(None, Some(*b)) => {}
                _ => kept.push(*b),
            }
        }
        if kept.last().is_some_and(|last| !holds(Some(*last), None)) {
            kept.pop();
        }
        let breaks_ns = kept.as_slice();
        let starts = std::iter::once(None).chain(breaks_ns.iter().copied().map(Some));
        let ends = breaks_ns
            .iter()
            .copied()
            .map(Some)
            .chain(std::iter::once(None));
        let mut pieces = Vec::new();
        for (from, to) in starts.zip(ends) {
            let inside: Vec<usize> = (0..times_ns.len())
                .filter(|k| {
                    from.is_none_or(|f| times_ns[*k] >= f) && to.is_none_or(|t| times_ns[*k] < t)
                })
                .collect();
            let t: Vec<i64> = inside.iter().map(|k| times_ns[*k]).collect();
            let v: Vec<[f64; 3]> = inside.iter().map(|k| values[*k]).collect();
            let w: Vec<[f64; 3]> = inside.iter().map(|k| weights[*k]).collect();
            let baseline = match AdoptedBaseline::fit(model, &t, &v, &w) {
                Err(LsqError::TooFewPoints { .. } | LsqError::Singular) if !t.is_empty() => {
                    AdoptedBaseline::fit(AdoptionModel::Constant, &t, &v, &w)?
                }
                other => other?,
            };
            pieces.push(BaselinePiece {
                from_ns: from,
                baseline,
            });
        }
        Ok(PiecewiseBaseline { pieces })
    }

    /// The piece that applies at `t_ns`.
    pub fn piece_at(&self, t_ns: i64) -> &AdoptedBaseline {
        &self
            .pieces
            .iter()
            .rfind(|p| p.from_ns.is_none_or(|f| f <= t_ns))
            .unwrap_or(&self.pieces[0])
            .baseline
    }

    /// The baseline at `t_ns`.
    pub fn at(&self, t_ns: i64) -> [f64; 3] {
        self.piece_at(t_ns).at(t_ns)
    }

    /// The newest piece: the one that applies from now on.
    pub fn current(&self) -> &AdoptedBaseline {
        &self.pieces.last().expect("never empty").baseline
    }
}

/// The INTERMAGNET checks of one UTC day of baselines.
#[derive(Debug, Clone, PartialEq)]
pub struct DailyQuality {
    /// Start of the UTC day.
    pub day_ns: i64,
    /// Spots used that day.
    pub spots: usize,
    /// Standard deviation of the observed baselines about their daily mean, X, Y, Z (nT).
    pub scatter_nt: [f64; 3],
    /// Largest |observed − adopted| baseline, X, Y, Z (nT).
    pub max_deviation_nt: [f64; 3],
    /// Mean and standard deviation of ΔF over the day's samples (nT, [`delta_f`]); NaN when
    /// the record carries no F that day.
    pub delta_f_nt: [f64; 2],
}

/// ΔF of a sample: the magnitude of the corrected vector minus the (pier-corrected) scalar F,
/// nT; NaN when F is missing. A well calibrated variometer gives ΔF ≈ 0 within the noise of
/// both instruments; a scale error or a wrong baseline shows as an offset or a variation of ΔF
/// with the field.
pub fn delta_f(xyz: &[f64; 3], f: f64) -> f64 {
    (xyz[0] * xyz[0] + xyz[1] * xyz[1] + xyz[2] * xyz[2]).sqrt() - f
}

/// Mean and standard deviation (n − 1) of the finite ΔF of each UTC day: `day start → [mean,
/// sd]` (sd NaN for one value).
pub fn daily_delta_f(
    times_ns: &[i64],
    delta_f_nt: &[f64],
) -> std::collections::BTreeMap<i64, [f64; 2]> {
    let mut days: std::collections::BTreeMap<i64, Vec<f64>> = std::collections::BTreeMap::new();
    for (t, d) in times_ns.iter().zip(delta_f_nt) {
        if d.is_finite() {
            days.entry(t.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY)
                .or_default()
                .push(*d);
        }
    }
    days.into_iter()
        .map(|(day, values)| {
            let n = values.len() as f64;
            let mean = values.iter().sum::<f64>() / n;
            let sd = if values.len() > 1 {
                (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
            } else {
                f64::NAN
            };
            (day, [mean, sd])
        })
        .collect()
}

/// INTERMAGNET limit on 1-second data: observed minus adopted baselines within ±2.5 nT.
pub const ONE_SECOND_LIMIT_NT: f64 = 2.5;
/// INTERMAGNET limit on definitive 1-minute data: ±5 nT.
pub const ONE_MINUTE_LIMIT_NT: f64 = 5.0;

impl DailyQuality {
    /// Every component within `limit_nt`.
    pub fn within(&self, limit_nt: f64) -> bool {
        self.max_deviation_nt.iter().all(|d| *d <= limit_nt)
    }
}

/// The daily quality record: observed baselines (spot − M·v of the spots used) against the
/// adopted baseline, per UTC day that has spots. ΔF comes from the corrected record, which
/// this does not see: the caller fills it in from [`daily_delta_f`].
pub fn daily_quality(
    times_ns: &[i64],
    observed: &[[f64; 3]],
    adopted: &PiecewiseBaseline,
) -> Vec<DailyQuality> {
    let mut days: std::collections::BTreeMap<i64, Vec<usize>> = std::collections::BTreeMap::new();
    for (k, t) in times_ns.iter().enumerate() {
        days.entry(t.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY)
            .or_default()
            .push(k);
    }
    days.into_iter()
        .map(|(day_ns, ks)| {
            let n = ks.len() as f64;
            let scatter_nt = [0, 1, 2].map(|c| {
                let mean = ks.iter().map(|k| observed[*k][c]).sum::<f64>() / n;
                let var = ks
                    .iter()
                    .map(|k| (observed[*k][c] - mean).powi(2))
                    .sum::<f64>()
                    / (n - 1.0).max(1.0);
                var.sqrt()
            });
            let max_deviation_nt = [0, 1, 2].map(|c| {
                ks.iter()
                    .map(|k| (observed[*k][c] - adopted.at(times_ns[*k])[c]).abs())
                    .fold(0.0, f64::max)
            });
            DailyQuality {
                day_ns,
                spots: ks.len(),
                scatter_nt,
                max_deviation_nt,
                delta_f_nt: [f64::NAN; 2],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn apply_follows_the_published_formula() {
        let m = [[0.9, -0.3, 0.05], [0.3, 0.95, 0.01], [-0.05, 0.0, 1.01]];
        let o = [20100.0, 650.0, 44400.0];
        let v = [10.0, -20.0, 30.0];
        let x = ((0.9 * 10.0 + -0.3 * -20.0) + 0.05 * 30.0) + 20100.0;
        assert_eq!(apply(&m, &o, &v)[0].to_bits(), f64::to_bits(x));
        assert!(apply(&m, &o, &[f64::NAN, 0.0, 0.0])
            .iter()
            .all(|x| x.is_nan()));
    }

    #[test]
    fn a_polynomial_baseline_recovers_a_drift() {
        let times: Vec<i64> = (0..20).map(|k| k * NANOS_PER_DAY / 4).collect();
        let values: Vec<[f64; 3]> = times
            .iter()
            .map(|t| {
                let d = *t as f64 / NANOS_PER_DAY as f64;
                [100.0 + 2.0 * d, -5.0 - 0.5 * d * d, 7.0]
            })
            .collect();
        let b = AdoptedBaseline::fit(
            AdoptionModel::Polynomial(2),
            &times,
            &values,
            &vec![[1.0; 3]; 20],
        )
        .unwrap();
        let mid = b.at(NANOS_PER_DAY * 3);
        assert!(
            (mid[0] - 106.0).abs() < 1e-9
                && (mid[1] + 9.5).abs() < 1e-9
                && (mid[2] - 7.0).abs() < 1e-9
        );
        assert_eq!(b.at(-NANOS_PER_DAY), b.at(0), "held before the start");
        let c = AdoptedBaseline::fit(
            AdoptionModel::Constant,
            &times,
            &values,
            &vec![[1.0; 3]; 20],
        )
        .unwrap();
        assert!(c.is_constant() && (c.at(0)[2] - 7.0).abs() < 1e-12);
        assert_eq!(
            "poly:3".parse::<AdoptionModel>().unwrap(),
            AdoptionModel::Polynomial(3)
        );
        assert!("spline".parse::<AdoptionModel>().is_err());
    }

    #[test]
    fn a_piecewise_baseline_steps_at_its_breaks() {
        let times: Vec<i64> = (0..40).map(|k| k * NANOS_PER_DAY / 8).collect();
        let jump = 20 * NANOS_PER_DAY / 8;
        let values: Vec<[f64; 3]> = times
            .iter()
            .map(|t| {
                if *t < jump {
                    [1.0, 2.0, 3.0]
                } else {
                    [4.0, 2.0, 3.0]
                }
            })
            .collect();
        let b = PiecewiseBaseline::fit(
            AdoptionModel::Polynomial(1),
            &[jump],
            &times,
            &values,
            &vec![[1.0; 3]; 40],
        )
        .unwrap();
        assert_eq!(b.pieces.len(), 2);
        assert!((b.at(jump - 1)[0] - 1.0).abs() < 1e-9);
        assert!((b.at(jump)[0] - 4.0).abs() < 1e-9);
        assert!((b.current().at(0)[0] - 4.0).abs() < 1e-9);
        // A piece with one point gets that point, whatever the model.
        let one = PiecewiseBaseline::fit(
            AdoptionModel::Polynomial(2),
            &[times[39]],
            &times,
            &values,
            &vec![[1.0; 3]; 40],
        )
        .unwrap();
        assert!(one.pieces[1].baseline.is_constant());
        // A piece with no point is not made: a break before every point, or a second break
        // before the next point (its interval joins the piece after it).
        let early = PiecewiseBaseline::fit(
            AdoptionModel::Constant,
            &[-5],
            &times,
            &values,
            &vec![[1.0; 3]; 40],
        )
        .unwrap();
        assert_eq!(early.pieces.len(), 1);
        let close = PiecewiseBaseline::fit(
            AdoptionModel::Constant,
            &[jump - 1, jump, times[39] + 1],
            &times,
            &values,
            &vec![[1.0; 3]; 40],
        )
        .unwrap();
        assert_eq!(close.pieces.len(), 2);
        assert_eq!(close.pieces[1].from_ns, Some(jump - 1));
        assert!((close.at(jump)[0] - 4.0).abs() < 1e-9);
        assert!(PiecewiseBaseline::fit(AdoptionModel::Constant, &[], &[], &[], &[]).is_err());
    }
}
