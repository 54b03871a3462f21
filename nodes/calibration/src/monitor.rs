//! Automatic control of a calibrated variometer: baseline jumps, drifts, residuals out of
//! tolerance, and scale or orientation errors appearing (paper §2 and §5).
//!
//! The monitor sees every due spot once a full matrix resting on `arm_after_spots` spots has
//! been determined. For each spot and
//! component it receives the *innovation* `r = B_spot − (M·v + o)`, the spot against the matrix
//! in use before the spot entered the fit (its offsets on their drift line, if any), and the *level* `ℓ = B_spot − M·(v − c)`: the
//! offset the spot implies at a fixed variometer value `c` (set when the monitor arms), which
//! refitted matrices leave in place even when `v` is a full field of tens of µT. `σ` is the innovation's predicted standard deviation:
//! the spots' scatter (the full fit's residual variance over n − 4), its field uncertainty and the slopes' standard errors times the
//! spot's distance from the middle of the window's variometer range, added in quadrature
//! (floored at [`MonitorSettings::min_sigma_nt`]); these come from the newest full matrix. Under a stable instrument `r/σ` is close to
//! N(0, 1) and successive innovations are independent.
//!
//! # The tests, per component
//! - **Jump** (a step in the baseline, paper Fig. 1): over the last `jump_spots` = L
//!   innovations, the weighted mean Δ and its z-score `Z = Δ·sqrt(Σ 1/σ²)`. A jump is declared
//!   when `|Z| > z_critical`, `|Δ| ≥ jump_threshold_nt`, every one of the L innovations is on
//!   Δ's side by at least 1 σ (a single blunder cannot make a jump), the L innovations are
//!   consistent with one level (χ² about Δ within its 0.999 quantile) and a ramp does not
//!   explain them better. Its start is the earliest spot of the run of innovations consistent
//!   with Δ; its size the weighted mean over that run. Detection takes L spots after the step.
//! - **Drift**: over the last `drift_spots` = D levels, a weighted straight line in time. A
//!   drift is declared when the slope's z-score exceeds `z_critical`, the rate is at least
//!   `drift_threshold_nt_per_day`, the line fits (χ² within its 0.999 quantile) and fits better
//!   than the best two-level step. It ends when the slope over the last 2·D levels falls
//!   below `z_clear` standard errors.
//! - **Residuals**: `|r| > residual_tolerance_nt` on `residual_spots` consecutive spots raises,
//!   the same number within tolerance clears.
//! - **Scale or orientation appearing**: the detection of paper §2 ([`crate::detection`]) run
//!   on the innovations of the last `detection_spots` spots against their variometer values;
//!   a slope counts when it exceeds 4 times its standard error combined with the matrix
//!   coefficient's own (a matrix fitted on quiet days mispredicts storms within those).
//!
//! # False alarms
//! Under the null hypothesis a jump or drift z-score exceeds `z_critical` = 4.5 with
//! probability 2Φ(−4.5) = 6.8·10⁻⁶ per spot and component; the other conditions only lower
//! that. This holds for an estimated σ because the node widens it by Student's t at the
//! critical z for the full fit's n − 4 degrees of freedom (12 % at 48 spots). At 48 spots a day and three components that bounds the rate at 0.36 false alarms per
//! station-year for each test. The nT thresholds lower it much further in components whose
//! scatter is small against them (X and Z at Dourbes: 2 nT is 7–13 σ). The detection of
//! scale and orientation tests nine slopes at 4 SE on one day of spots (P(|t₄₄| > 4) ≈
//! 2.4·10⁻⁴ each), about 0.4 false alarms per 200 station-days; fifty simulated fault-free
//! 4-day sessions (`tests/guards.rs`) raise none of jump or drift and at most two of these.

use crate::baseline::apply;
use crate::detection::{detect_innovations, is_error, worst_std_error};
use geomag_messages::{VariometerSample, Verdict};
use std::collections::VecDeque;

/// Thresholds of the monitor (see the module documentation).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MonitorSettings {
    /// Spots of the jump test; a jump is confirmed this many spots after it (default 3).
    pub jump_spots: usize,
    /// Smallest step reported as a jump (nT, default 2).
    pub jump_threshold_nt: f64,
    /// Spots of the drift test (default 4).
    pub drift_spots: usize,
    /// Smallest rate reported as a drift (nT/day, default 10).
    pub drift_threshold_nt_per_day: f64,
    /// z-score a jump or drift must exceed (default 4.5).
    pub z_critical: f64,
    /// A drift ends when the slope's z-score falls below this (default 2).
    pub z_clear: f64,
    /// While a drift lasts, the offsets follow a line in time fitted to this many recent
    /// spots, extrapolated to each sample's time (default 6; below 3, a mean of them).
    pub drift_refit_spots: usize,
    /// Innovation beyond which a spot is out of tolerance (nT, default 2.5: the INTERMAGNET
    /// 1-second limit).
    pub residual_tolerance_nt: f64,
    /// Consecutive spots out of (or back within) tolerance that raise (or clear) the alert
    /// (default 3).
    pub residual_spots: usize,
    /// Recent spots on which scale and orientation errors are looked for (default 48).
    pub detection_spots: usize,
    /// The monitor starts once a full matrix rests on this many spots (default 48, a day of
    /// AutoDIF sets): the first matrices of a session extrapolate too much to judge spots by.
    pub arm_after_spots: usize,
    /// Floor of an innovation's standard deviation (nT, default 0.05).
    pub min_sigma_nt: f64,
    /// The absolute stream is silent when the variometer's event time runs this far past the
    /// newest spot (default 3 h; plus the lateness before it is declared).
    pub silent_after_ns: i64,
}

impl Default for MonitorSettings {
    fn default() -> Self {
        MonitorSettings {
            jump_spots: 3,
            jump_threshold_nt: 2.0,
            drift_spots: 4,
            drift_threshold_nt_per_day: 10.0,
            z_critical: 4.5,
            z_clear: 2.0,
            drift_refit_spots: 6,
            residual_tolerance_nt: 2.5,
            residual_spots: 3,
            detection_spots: 48,
            arm_after_spots: 48,
            min_sigma_nt: 0.05,
            silent_after_ns: 3 * geomag_messages::time::NANOS_PER_HOUR,
        }
    }
}

/// One spot as the monitor sees it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Innovation {
    /// Spot time.
    pub t_ns: i64,
    /// Spot minus the predicted field, X, Y, Z (nT).
    pub residual: [f64; 3],
    /// Spot minus M·(v − c), X, Y, Z (nT), `c` the monitor's fixed reference value.
    pub level: [f64; 3],
    /// Predicted standard deviation of the residual (nT).
    pub sigma: [f64; 3],
    /// The variometer at the spot (U, V, W).
    pub variometer: [f64; 3],
    /// Standard errors of the matrix coefficients the prediction used: a slope of the
    /// innovations within them is the matrix's own uncertainty, not an error appearing.
    pub matrix_std_error: [[f64; 3]; 3],
}

/// What the monitor found on a spot.
#[derive(Debug, Clone, PartialEq)]
pub enum Finding {
    /// A step in the baseline.
    Jump {
        /// Component (0 = X, 1 = Y, 2 = Z).
        component: usize,
        /// Step (nT).
        size_nt: f64,
        /// Its z-score.
        z: f64,
        /// The newest spot before the step, if any.
        last_before_ns: Option<i64>,
        /// The first spot after the step.
        first_after_ns: i64,
    },
    /// A drift began.
    DriftStarted {
        /// Component.
        component: usize,
        /// Rate (nT/day).
        rate_nt_per_day: f64,
        /// Its z-score.
        z: f64,
        /// First spot of the drifting run.
        since_ns: i64,
    },
    /// The drift stopped.
    DriftEnded {
        /// Component.
        component: usize,
        /// Rate over the last spots (nT/day).
        rate_nt_per_day: f64,
        /// First spot of the stable run.
        stable_since_ns: i64,
    },
    /// Innovations out of tolerance.
    ResidualsOut {
        /// Component.
        component: usize,
        /// Largest |innovation| of the run (nT).
        worst_nt: f64,
        /// First spot of the run.
        since_ns: i64,
    },
    /// Innovations back within tolerance.
    ResidualsBack {
        /// Component.
        component: usize,
        /// First spot of the run within tolerance.
        since_ns: i64,
    },
    /// The innovations correlate with a variometer component.
    Appearing {
        /// `Scale` or `Orientation`.
        verdict: Verdict,
        /// Component of the baseline.
        component: usize,
        /// The largest slope resolved beyond its tolerance (dimensionless).
        slope: f64,
    },
    /// The correlation went away.
    Disappeared {
        /// What had appeared.
        verdict: Verdict,
        /// Component.
        component: usize,
    },
}

/// The monitor of one sensor.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Monitor {
    recent: VecDeque<Innovation>,
    /// The newest spot before `recent` (after a reset).
    before_recent_ns: Option<i64>,
    drifting: Option<usize>,
    residual_runs: [(usize, bool, i64, f64); 3],
    appearing: Option<(Verdict, usize)>,
}

/// The 0.999 quantile of χ² with `k` degrees of freedom: tabulated up to 10, beyond by the
/// Wilson–Hilferty approximation (within 1 % there).
fn chi2_999(k: usize) -> f64 {
    const TABLE: [f64; 10] = [
        10.828, 13.816, 16.266, 18.467, 20.515, 22.458, 24.322, 26.124, 27.877, 29.588,
    ];
    let k = k.max(1);
    if k <= TABLE.len() {
        return TABLE[k - 1];
    }
    let k = k as f64;
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + 3.090_232 * a.sqrt()).powi(3)
}

/// Weighted mean, its z-score and the χ² about it.
fn level_fit(r: &[f64], s: &[f64]) -> (f64, f64, f64) {
    let w: Vec<f64> = s.iter().map(|s| 1.0 / (s * s)).collect();
    let sw: f64 = w.iter().sum();
    let mean = r.iter().zip(&w).map(|(r, w)| r * w).sum::<f64>() / sw;
    let chi2 = r.iter().zip(s).map(|(r, s)| ((r - mean) / s).powi(2)).sum();
    (mean, mean * sw.sqrt(), chi2)
}

/// Weighted line `y = a + b·t`: the slope, its z-score and the χ² about the line.
fn line_fit(t: &[f64], y: &[f64], s: &[f64]) -> (f64, f64, f64) {
    let w: Vec<f64> = s.iter().map(|s| 1.0 / (s * s)).collect();
    let sw: f64 = w.iter().sum();
    let tm = t.iter().zip(&w).map(|(t, w)| t * w).sum::<f64>() / sw;
    let ym = y.iter().zip(&w).map(|(y, w)| y * w).sum::<f64>() / sw;
    let stt: f64 = t.iter().zip(&w).map(|(t, w)| w * (t - tm).powi(2)).sum();
    if stt <= 0.0 {
        return (0.0, 0.0, f64::INFINITY);
    }
    let b = t
        .iter()
        .zip(y)
        .zip(&w)
        .map(|((t, y), w)| w * (t - tm) * (y - ym))
        .sum::<f64>()
        / stt;
    let chi2 = t
        .iter()
        .zip(y)
        .zip(s)
        .map(|((t, y), s)| ((y - ym - b * (t - tm)) / s).powi(2))
        .sum();
    (b, b * stt.sqrt(), chi2)
}

/// χ² of the best split into two levels (each segment at least one point).
fn step_chi2(y: &[f64], s: &[f64]) -> f64 {
    (1..y.len())
        .map(|k| level_fit(&y[..k], &s[..k]).2 + level_fit(&y[k..], &s[k..]).2)
        .fold(f64::INFINITY, f64::min)
}

const NANOS_PER_DAY_F: f64 = geomag_messages::time::NANOS_PER_DAY as f64;

impl Monitor {
    /// Whether a drift is in progress (the node then refits the offsets on recent spots).
    pub fn drifting(&self) -> bool {
        self.drifting.is_some()
    }

    /// Forgets the innovations (after a jump: the old level no longer applies).
    pub fn reset(&mut self) {
        self.before_recent_ns = self.recent.back().map(|i| i.t_ns).or(self.before_recent_ns);
        self.recent.clear();
    }

    /// Takes one spot; returns what it shows.
    pub fn observe(&mut self, settings: &MonitorSettings, innovation: Innovation) -> Vec<Finding> {
        let keep = settings
            .jump_spots
            .max(settings.drift_spots)
            .max(settings.detection_spots)
            .max(settings.residual_spots)
            .max(1);
        self.recent.push_back(innovation);
        while self.recent.len() > keep {
            self.before_recent_ns = self.recent.pop_front().map(|i| i.t_ns);
        }
        let mut found = Vec::new();
        self.residuals(settings, &mut found);
        match self.drifting {
            Some(component) => {
                if let Some((rate, z, since)) = self.drift(settings, component) {
                    if z.abs() < settings.z_clear {
                        self.drifting = None;
                        found.push(Finding::DriftEnded {
                            component,
                            rate_nt_per_day: rate,
                            stable_since_ns: since,
                        });
                    }
                }
            }
            None => {
                if let Some(drift) = self.drift_started(settings) {
                    found.push(drift);
                } else if let Some(jump) = self.jump(settings) {
                    found.push(jump);
                }
            }
        }
        // A drift or a jump dominates the innovations: they say nothing of scale then.
        if self.drifting.is_none() && !found.iter().any(|f| matches!(f, Finding::Jump { .. })) {
            self.detection(settings, &mut found);
        }
        found
    }

    fn residuals(&mut self, settings: &MonitorSettings, found: &mut Vec<Finding>) {
        let newest = *self.recent.back().expect("just pushed");
        for c in 0..3 {
            let out = newest.residual[c].abs() > settings.residual_tolerance_nt;
            let (run, state, since, worst) = &mut self.residual_runs[c];
            // A run counts spots on the other side of the tolerance from the current state.
            if out != *state {
                if *run == 0 {
                    *since = newest.t_ns;
                    *worst = 0.0;
                }
                *run += 1;
                *worst = worst.max(newest.residual[c].abs());
                if *run >= settings.residual_spots.max(1) {
                    *state = out;
                    *run = 0;
                    found.push(if out {
                        Finding::ResidualsOut {
                            component: c,
                            worst_nt: *worst,
                            since_ns: *since,
                        }
                    } else {
                        Finding::ResidualsBack {
                            component: c,
                            since_ns: *since,
                        }
                    });
                }
            } else {
                *run = 0;
            }
        }
    }

    /// The last `d` spots with their times in days from the first of them.
    fn drift_window(&self, d: usize) -> Option<(Vec<&Innovation>, Vec<f64>)> {
        let d = d.max(3);
        if self.recent.len() < d {
            return None;
        }
        let last: Vec<&Innovation> = self.recent.iter().skip(self.recent.len() - d).collect();
        let t0 = last[0].t_ns;
        let t = last
            .iter()
            .map(|i| (i.t_ns - t0) as f64 / NANOS_PER_DAY_F)
            .collect();
        Some((last, t))
    }

    /// Slope of the levels over the last `2·drift_spots` spots: (nT/day, z, first spot time).
    /// Twice the spots that start a drift: a slow drift over `drift_spots` alone is a few σ,
    /// and one dip of noise below `z_clear` would end it while it goes on.
    fn drift(&self, settings: &MonitorSettings, component: usize) -> Option<(f64, f64, i64)> {
        let (last, t) = self.drift_window(2 * settings.drift_spots)?;
        let y: Vec<f64> = last.iter().map(|i| i.level[component]).collect();
        let s: Vec<f64> = last.iter().map(|i| i.sigma[component]).collect();
        let (rate, z, _) = line_fit(&t, &y, &s);
        Some((rate, z, last[0].t_ns))
    }

    fn drift_started(&mut self, settings: &MonitorSettings) -> Option<Finding> {
        let (last, t) = self.drift_window(settings.drift_spots)?;
        let (d, t0) = (last.len(), last[0].t_ns);
        let mut best: Option<(f64, usize, f64)> = None;
        for c in 0..3 {
            let y: Vec<f64> = last.iter().map(|i| i.level[c]).collect();
            let s: Vec<f64> = last.iter().map(|i| i.sigma[c]).collect();
            let (rate, z, chi2) = line_fit(&t, &y, &s);
            if z.abs() > settings.z_critical
                && rate.abs() >= settings.drift_threshold_nt_per_day
                && chi2 <= chi2_999(d - 2)
                && chi2 < step_chi2(&y, &s)
                && best.is_none_or(|(bz, _, _)| z.abs() > bz)
            {
                best = Some((z.abs(), c, rate));
            }
        }
        let (z, component, rate) = best?;
        self.drifting = Some(component);
        Some(Finding::DriftStarted {
            component,
            rate_nt_per_day: rate,
            z: z.copysign(rate),
            since_ns: t0,
        })
    }

    fn jump(&self, settings: &MonitorSettings) -> Option<Finding> {
        let l = settings.jump_spots.max(2);
        if self.recent.len() < l {
            return None;
        }
        let n = self.recent.len();
        let mut best: Option<Finding> = None;
        let mut best_z = 0.0;
        for c in 0..3 {
            let last: Vec<&Innovation> = self.recent.iter().skip(n - l).collect();
            let r: Vec<f64> = last.iter().map(|i| i.residual[c]).collect();
            let s: Vec<f64> = last.iter().map(|i| i.sigma[c]).collect();
            let (delta, z, chi2) = level_fit(&r, &s);
            let one_side = r
                .iter()
                .zip(&s)
                .all(|(r, s)| r.signum() == delta.signum() && r.abs() >= *s);
            if z.abs() <= settings.z_critical
                || delta.abs() < settings.jump_threshold_nt
                || !one_side
                || chi2 > chi2_999(l - 1)
            {
                continue;
            }
            // A ramp through the same spots is a drift in the making, not a step.
            let t: Vec<f64> = last
                .iter()
                .map(|i| (i.t_ns - last[0].t_ns) as f64 / NANOS_PER_DAY_F)
                .collect();
            if l >= 3 && line_fit(&t, &r, &s).2 + chi2_999(1) < chi2 {
                continue;
            }
            // The step happened before the earliest spot still consistent with the new level.
            let consistent = |i: &Innovation| {
                let (r, s) = (i.residual[c], i.sigma[c]);
                r.signum() == delta.signum() && r.abs() >= s && (r - delta).abs() <= 3.0 * s
            };
            let mut first = n - l;
            while first > 0 && consistent(&self.recent[first - 1]) {
                first -= 1;
            }
            let run: Vec<&Innovation> = self.recent.iter().skip(first).collect();
            let (size, z_run, _) = level_fit(
                &run.iter().map(|i| i.residual[c]).collect::<Vec<_>>(),
                &run.iter().map(|i| i.sigma[c]).collect::<Vec<_>>(),
            );
            if z_run.abs() > best_z {
                best_z = z_run.abs();
                best = Some(Finding::Jump {
                    component: c,
                    size_nt: size,
                    z: z_run,
                    last_before_ns: if first > 0 {
                        Some(self.recent[first - 1].t_ns)
                    } else {
                        self.before_recent_ns
                    },
                    first_after_ns: self.recent[first].t_ns,
                });
            }
        }
        best
    }

    fn detection(&mut self, settings: &MonitorSettings, found: &mut Vec<Finding>) {
        let n = settings.detection_spots;
        if n < 8 || self.recent.len() < n {
            return;
        }
        let last: Vec<&Innovation> = self.recent.iter().skip(self.recent.len() - n).collect();
        let v: Vec<[f64; 3]> = last.iter().map(|i| i.variometer).collect();
        let r: Vec<[f64; 3]> = last.iter().map(|i| i.residual).collect();
        let w: Vec<[f64; 3]> = last
            .iter()
            .map(|i| i.sigma.map(|s| 1.0 / (s * s)))
            .collect();
        let matrix_se = worst_std_error(last.iter().map(|i| &i.matrix_std_error));
        let detections = detect_innovations(&v, &r, &w, &matrix_se);
        let now = (0..3).find_map(|c| {
            let d = &detections[c];
            let verdict = match d.verdict {
                Verdict::Scale | Verdict::Orientation => d.verdict,
                _ => return None,
            };
            let slope = (0..3)
                .filter(|j| is_error(c, *j, d.slopes[*j], d.std_errors[*j]))
                .map(|j| d.slopes[j])
                .fold(0.0_f64, |a, s| if s.abs() > a.abs() { s } else { a });
            Some((verdict, c, slope))
        });
        match (self.appearing, now) {
            (None, Some((verdict, component, slope))) => {
                self.appearing = Some((verdict, component));
                found.push(Finding::Appearing {
                    verdict,
                    component,
                    slope,
                });
            }
            (Some((verdict, component)), None) => {
                self.appearing = None;
                found.push(Finding::Disappeared { verdict, component });
            }
            _ => {}
        }
    }
}

/// Where a baseline step happened between two spots, from the 1 Hz record itself: the
/// instant of the sample after the largest first difference of the calibrated components
/// `M·v` over `(from_ns, to_ns]`, when that difference stands out of the series' own
/// sample-to-sample changes (more than 10 times their median in one component); otherwise
/// `None` (the step is not visible in the record).
pub fn locate_step(
    samples: &[VariometerSample],
    matrix: &[[f64; 3]; 3],
    from_ns: i64,
    to_ns: i64,
) -> Option<i64> {
    let inside: Vec<(i64, [f64; 3])> = samples
        .iter()
        .filter(|s| s.t_ns > from_ns && s.t_ns <= to_ns && s.uvw.iter().all(|x| x.is_finite()))
        .map(|s| (s.t_ns, apply(matrix, &[0.0; 3], &s.uvw)))
        .collect();
    if inside.len() < 3 {
        return None;
    }
    let mut best: Option<(f64, i64)> = None;
    for c in 0..3 {
        let mut steps: Vec<(f64, i64)> = inside
            .windows(2)
            .map(|w| ((w[1].1[c] - w[0].1[c]).abs(), w[1].0))
            .collect();
        let (largest, at) = steps
            .iter()
            .copied()
            .fold((0.0, 0), |a, s| if s.0 > a.0 { s } else { a });
        steps.sort_by(|a, b| a.0.total_cmp(&b.0));
        let median = steps[steps.len() / 2].0.max(1e-3);
        let ratio = largest / median;
        if ratio > 10.0 && best.is_none_or(|(r, _)| ratio > r) {
            best = Some((ratio, at));
        }
    }
    best.map(|(_, at)| at)
}

/// Two-sided confidence `1 − 2Φ(−|z|)` of a z-score.
pub fn confidence(z: f64) -> f64 {
    1.0 - erfc(z.abs() / std::f64::consts::SQRT_2)
}

/// The complementary error function (Numerical Recipes' Chebyshev fit, |error| < 1.2·10⁻⁷).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn innovation(k: i64, r: [f64; 3]) -> Innovation {
        Innovation {
            t_ns: k * 1_800_000_000_000,
            residual: r,
            level: r,
            sigma: [0.3, 1.0, 0.15],
            variometer: [k as f64, -(k as f64), 0.5 * k as f64],
            matrix_std_error: [[1e-3; 3]; 3],
        }
    }

    #[test]
    fn a_step_is_a_jump_and_a_single_blunder_is_not() {
        let settings = MonitorSettings::default();
        let mut m = Monitor::default();
        let mut found = Vec::new();
        for k in 0..10 {
            let r = if k == 4 { [11.0, 0.0, 0.0] } else { [0.0; 3] };
            found.extend(m.observe(&settings, innovation(k, r)));
        }
        assert!(
            !found.iter().any(|f| matches!(f, Finding::Jump { .. })),
            "{found:?}"
        );
        for k in 10..13 {
            found = m.observe(&settings, innovation(k, [3.0, 0.0, 0.0]));
        }
        let jumps: Vec<&Finding> = found
            .iter()
            .filter(|f| matches!(f, Finding::Jump { .. }))
            .collect();
        match &jumps[..] {
            [Finding::Jump {
                component: 0,
                size_nt,
                last_before_ns: Some(before),
                first_after_ns,
                ..
            }] => {
                assert!((size_nt - 3.0).abs() < 1e-9);
                assert_eq!(*first_after_ns, innovation(10, [0.0; 3]).t_ns);
                assert_eq!(*before, innovation(9, [0.0; 3]).t_ns);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_ramp_is_a_drift_and_clears_when_it_stops() {
        let settings = MonitorSettings::default();
        let mut m = Monitor::default();
        let mut found = Vec::new();
        for k in 0..5 {
            found.extend(m.observe(&settings, innovation(k, [0.0; 3])));
        }
        for k in 5..9 {
            let r = 0.8 * (k - 4) as f64;
            found.extend(m.observe(&settings, innovation(k, [r, 0.0, 0.0])));
        }
        assert!(
            matches!(found[..], [Finding::DriftStarted { component: 0, rate_nt_per_day, .. }] if (rate_nt_per_day - 38.4).abs() < 1e-6),
            "{found:?}"
        );
        assert!(m.drifting());
        let mut ended = Vec::new();
        for k in 9..18 {
            ended.extend(m.observe(&settings, innovation(k, [3.2, 0.0, 0.0])));
        }
        assert!(ended
            .iter()
            .any(|f| matches!(f, Finding::DriftEnded { component: 0, .. })));
        assert!(!m.drifting());
    }

    #[test]
    fn the_helpers_match_known_values() {
        assert!((chi2_999(2) - 13.82).abs() < 0.1);
        assert!((chi2_999(4) - 18.47).abs() < 0.01);
        assert!((chi2_999(20) - 45.31).abs() < 0.3);
        assert!((confidence(1.96) - 0.95).abs() < 1e-4);
        assert!((1.0 - confidence(4.5) - 6.8e-6).abs() < 1e-7);
    }
}
