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
}
