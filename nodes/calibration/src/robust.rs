//! Robust identification of outlying DI sets.
//!
//! Each rule looks at the residuals of the three components, standardised by the prior weights
//! (`z = r·√w`), and rejects a whole spot (one DI set: a blunder spoils the set) when any
//! component is an outlier. The final fit is then an ordinary weighted fit of the kept spots,
//! so its standard errors keep their textbook meaning.
//!
//! | rule | procedure | rejects when |
//! |---|---|---|
//! | `tukey` (default) | IRLS with the Tukey biweight, c = 4.685, scale = 1.4826·MAD | the biweight is zero: |z − fit| ≥ 4.685·scale |
//! | `huber` | IRLS with the Huber weight, k = 1.345, scale = 1.4826·MAD | |residual| ≥ 4.685·scale at convergence |
//! | `iqr` | repeated until stable: fit the kept spots | the residual lies outside [Q1 − 3·IQR, Q3 + 3·IQR] (the USGS factor) |
//! | `none` | — | never |
//!
//! The robust scale is floored at [`MIN_SCALE`] so that exact synthetic data (residuals near
//! 1e-8) are not torn apart by rounding noise.

use std::str::FromStr;

/// Tukey biweight tuning constant (95 % efficiency at the normal distribution).
pub const TUKEY_C: f64 = 4.685;
/// Huber tuning constant (95 % efficiency at the normal distribution).
pub const HUBER_K: f64 = 1.345;
/// IQR rejection factor.
pub const IQR_FACTOR: f64 = 3.0;
/// Floor of the robust scale (nT, or σ units when spots carry sigmas).
pub const MIN_SCALE: f64 = 0.01;
/// Consistency factor of the MAD for the normal distribution.
const MAD_TO_SIGMA: f64 = 1.4826;
const MAX_ITERATIONS: usize = 50;

/// Which robust rule the fit uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum RobustRule {
    /// Every spot is used.
    None,
    /// IRLS with the Huber weight.
    Huber,
    /// IRLS with the Tukey biweight.
    #[default]
    Tukey,
    /// Interquartile-range rejection.
    Iqr,
}

impl RobustRule {
    /// The name used on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            RobustRule::None => "none",
            RobustRule::Huber => "huber",
            RobustRule::Tukey => "tukey",
            RobustRule::Iqr => "iqr",
        }
    }
}

impl FromStr for RobustRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "none" => Ok(RobustRule::None),
            "huber" => Ok(RobustRule::Huber),
            "tukey" => Ok(RobustRule::Tukey),
            "iqr" => Ok(RobustRule::Iqr),
            _ => Err(format!(
                "unknown robust rule {s:?} (expected none, huber, tukey or iqr)"
            )),
        }
    }
}

/// The median, by selection: the same value a full sort would give (the middle element, or
/// the mean of the two middle ones), in linear time. Reorders `values`.
pub(crate) fn median(values: &mut [f64]) -> f64 {
    let n = values.len();
    let (lower, middle, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    let middle = *middle;
    if n % 2 == 1 {
        middle
    } else {
        let below = lower
            .iter()
            .copied()
            .max_by(f64::total_cmp)
            .expect("an even count of at least two");
        0.5 * (below + middle)
    }
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Robust scale of the standardised residuals of the points with positive weight; `values`
/// is scratch space.
fn robust_scale(z: &[f64], active: &[bool], values: &mut Vec<f64>) -> f64 {
    values.clear();
    values.extend(z.iter().zip(active).filter(|(_, a)| **a).map(|(z, _)| *z));
    if values.is_empty() {
        return MIN_SCALE;
    }
    let centre = median(values);
    for v in values.iter_mut() {
        *v = (*v - centre).abs();
    }
    (MAD_TO_SIGMA * median(values)).max(MIN_SCALE)
}

/// Finds the spots to reject.
///
/// `prior[k][c]` is the prior weight of spot k in component c. `residuals(weights)` fits the
/// model with the given weights and returns the residuals of *every* spot per component, or
/// `None` when the model cannot be fitted. `min_kept` spots are always kept: a rule never
/// rejects so much that the model becomes undetermined.
///
/// Returns `None` when the model cannot be fitted with the prior weights (nothing can be
/// judged), else which spots to reject (none when the iterations lose the model).
pub fn identify_outliers<F>(
    prior: &[[f64; 3]],
    rule: RobustRule,
    min_kept: usize,
    residuals: F,
) -> Option<Vec<bool>>
where
    F: Fn(&[[f64; 3]]) -> Option<[Vec<f64>; 3]>,
{
    let n = prior.len();
    let none = vec![false; n];
    let first = residuals(prior)?;
    if rule == RobustRule::None || n <= min_kept {
        return Some(none);
    }
    let sqrt_prior: Vec<[f64; 3]> = prior.iter().map(|p| p.map(f64::sqrt)).collect();
    let standardise = |r: &[Vec<f64>; 3]| -> [Vec<f64>; 3] {
        [0, 1, 2].map(|c| (0..n).map(|k| r[c][k] * sqrt_prior[k][c]).collect())
    };
    let rejected = match rule {
        RobustRule::None => none,
        RobustRule::Tukey | RobustRule::Huber => {
            let active: [Vec<bool>; 3] =
                [0, 1, 2].map(|c| (0..n).map(|k| prior[k][c] > 0.0).collect());
            let mut scratch = Vec::with_capacity(n);
            let standardise_in_place = |mut r: [Vec<f64>; 3]| -> [Vec<f64>; 3] {
                for (c, r) in r.iter_mut().enumerate() {
                    for (r, s) in r.iter_mut().zip(&sqrt_prior) {
                        *r *= s[c];
                    }
                }
                r
            };
            let mut weights = prior.to_vec();
            let mut next = prior.to_vec();
            let mut z = standardise_in_place(first);
            for _ in 0..MAX_ITERATIONS {
                next.copy_from_slice(prior);
                for c in 0..3 {
                    let scale = robust_scale(&z[c], &active[c], &mut scratch);
                    for k in 0..n {
                        let u = z[c][k] / scale;
                        let factor = match rule {
                            RobustRule::Tukey if u.abs() < TUKEY_C => {
                                (1.0 - (u / TUKEY_C).powi(2)).powi(2)
                            }
                            RobustRule::Tukey => 0.0,
                            _ => (HUBER_K / u.abs()).min(1.0),
                        };
                        next[k][c] *= factor;
                    }
                }
                let change = next
                    .iter()
                    .zip(&weights)
                    .flat_map(|(a, b)| {
                        (0..3).map(move |c| (a[c] - b[c]).abs() / b[c].max(f64::MIN_POSITIVE))
                    })
                    .fold(0.0, f64::max);
                std::mem::swap(&mut weights, &mut next);
                z = match residuals(&weights) {
                    Some(r) => standardise_in_place(r),
                    None => return Some(vec![false; n]),
                };
                if change < 1e-9 {
                    break;
                }
            }
            let mut rejected = vec![false; n];
            for c in 0..3 {
                let scale = robust_scale(&z[c], &active[c], &mut scratch);
                for k in 0..n {
                    rejected[k] |= (z[c][k] / scale).abs() >= TUKEY_C;
                }
            }
            rejected
        }
        RobustRule::Iqr => {
            let mut rejected = vec![false; n];
            let mut next = Some(first);
            for _ in 0..MAX_ITERATIONS {
                let Some(r) = next.take() else { break };
                let z = standardise(&r);
                let mut grew = false;
                for c in 0..3 {
                    let mut kept: Vec<f64> = (0..n)
                        .filter(|k| !rejected[*k] && prior[*k][c] > 0.0)
                        .map(|k| z[c][k])
                        .collect();
                    if kept.len() < 4 {
                        continue;
                    }
                    kept.sort_by(f64::total_cmp);
                    let (q1, q3) = (quantile(&kept, 0.25), quantile(&kept, 0.75));
                    let iqr = (q3 - q1).max(MIN_SCALE);
                    let (lo, hi) = (q1 - IQR_FACTOR * iqr, q3 + IQR_FACTOR * iqr);
                    for k in 0..n {
                        if !rejected[k] && prior[k][c] > 0.0 && !(lo..=hi).contains(&z[c][k]) {
                            rejected[k] = true;
                            grew = true;
                        }
                    }
                }
                if !grew {
                    break;
                }
                let weights: Vec<[f64; 3]> = (0..n)
                    .map(|k| if rejected[k] { [0.0; 3] } else { prior[k] })
                    .collect();
                next = residuals(&weights);
            }
            rejected
        }
    };
    if rejected.iter().filter(|r| !**r).count() < min_kept {
        return Some(vec![false; n]);
    }
    Some(rejected)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A constant model: residuals are deviations from the weighted mean.
    fn mean_residuals(y: &[f64]) -> impl Fn(&[[f64; 3]]) -> Option<[Vec<f64>; 3]> + '_ {
        move |w| {
            let sum: f64 = w.iter().map(|w| w[0]).sum();
            let mean = y.iter().zip(w).map(|(y, w)| y * w[0]).sum::<f64>() / sum;
            let r: Vec<f64> = y.iter().map(|y| y - mean).collect();
            Some([r.clone(), r.clone(), r])
        }
    }

    #[test]
    fn every_rule_rejects_a_blunder_and_nothing_else() {
        let mut y: Vec<f64> = (0..40)
            .map(|k| ((k * 37 % 17) as f64 - 8.0) * 0.05)
            .collect();
        y[13] += 11.4;
        let prior = vec![[1.0; 3]; y.len()];
        for rule in [RobustRule::Tukey, RobustRule::Huber, RobustRule::Iqr] {
            let rejected = identify_outliers(&prior, rule, 5, mean_residuals(&y)).unwrap();
            let which: Vec<usize> = (0..y.len()).filter(|k| rejected[*k]).collect();
            assert_eq!(which, vec![13], "{rule:?}");
        }
        assert!(
            identify_outliers(&prior, RobustRule::None, 5, mean_residuals(&y))
                .unwrap()
                .iter()
                .all(|r| !r)
        );
    }

    #[test]
    fn exact_data_lose_nothing() {
        let y = vec![5.0; 20];
        let prior = vec![[1.0; 3]; 20];
        assert!(
            identify_outliers(&prior, RobustRule::Tukey, 5, mean_residuals(&y))
                .unwrap()
                .iter()
                .all(|r| !r)
        );
    }

    #[test]
    fn parses_rule_names() {
        for rule in [
            RobustRule::None,
            RobustRule::Huber,
            RobustRule::Tukey,
            RobustRule::Iqr,
        ] {
            assert_eq!(rule.as_str().parse::<RobustRule>().unwrap(), rule);
        }
        assert!("median".parse::<RobustRule>().is_err());
    }
}
