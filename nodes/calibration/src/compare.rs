//! Two publications of the same field compared (`geomag compare`): A − B per component,
//! matched by time, summarised per UTC day and month, and INTERMAGNET's quasi-definitive
//! criterion on the monthly means.
//!
//! INTERMAGNET's quasi-definitive data must agree with the definitive data in their monthly
//! means within 5 nT in X, Y and Z ([`QD_MONTHLY_MEAN_TOLERANCE_NT`]): a month passes when the
//! three monthly means of A − B lie within it.

use geomag_messages::time::format_iso;

/// INTERMAGNET's bound on a quasi-definitive monthly mean minus the definitive one (nT).
pub const QD_MONTHLY_MEAN_TOLERANCE_NT: f64 = 5.0;

/// A − B at each instant both hold, per X, Y, Z (nT; NaN where either lacks the component).
/// Both series are in time order; an instant in only one of them is skipped.
pub fn differences(a: &[(i64, [f64; 3])], b: &[(i64, [f64; 3])]) -> Vec<(i64, [f64; 3])> {
    let mut out = Vec::with_capacity(a.len().min(b.len()));
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        match a[i].0.cmp(&b[j].0) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                let d = [0, 1, 2].map(|c| a[i].1[c] - b[j].1[c]);
                if d.iter().any(|x| !x.is_nan()) {
                    out.push((a[i].0, d));
                }
                i += 1;
                j += 1;
            }
        }
    }
    out
}

/// Per component, the RMS of A − B over A's predicted 1σ at each instant (`sigma_at`: NaN or
/// none where unknown; such instants are skipped), and the count: near 1 when A's uncertainty
/// is honest and B is known much better than A.
pub fn normalised_rms(
    diffs: &[(i64, [f64; 3])],
    sigma_at: impl Fn(i64) -> Option<[f64; 3]>,
) -> ([f64; 3], [usize; 3]) {
    let (mut sum, mut n) = ([0.0; 3], [0usize; 3]);
    for (t, d) in diffs {
        let Some(sigma) = sigma_at(*t) else {
            continue;
        };
        for c in 0..3 {
            let z = d[c] / sigma[c];
            if z.is_finite() {
                sum[c] += z * z;
                n[c] += 1;
            }
        }
    }
    ([0, 1, 2].map(|c| (sum[c] / n[c] as f64).sqrt()), n)
}

/// The differences of one component over one period.
#[derive(Debug, Clone, PartialEq)]
pub struct PeriodStats {
    /// `YYYY-MM-DD` or `YYYY-MM` (UTC).
    pub period: String,
    /// 0 = X, 1 = Y, 2 = Z.
    pub component: usize,
    /// Mean of A − B (nT).
    pub mean: f64,
    /// Standard deviation of A − B, over n − 1 (nT; NaN for a single value).
    pub sd: f64,
    /// Largest |A − B| (nT).
    pub max_abs: f64,
    /// Instants compared.
    pub n: usize,
}

/// How differences are grouped in time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Period {
    /// UTC day.
    Day,
    /// UTC month.
    Month,
}

impl Period {
    /// The period's name for an instant.
    pub fn of(self, t_ns: i64) -> String {
        let iso = format_iso(t_ns);
        match self {
            Period::Day => iso[..10].to_string(),
            Period::Month => iso[..7].to_string(),
        }
    }
}

/// Per period (in time order) and component, the statistics of `differences`.
pub fn period_stats(differences: &[(i64, [f64; 3])], period: Period) -> Vec<PeriodStats> {
    let mut out = Vec::new();
    let mut start = 0;
    while start < differences.len() {
        let name = period.of(differences[start].0);
        let end = start
            + differences[start..]
                .iter()
                .position(|(t, _)| period.of(*t) != name)
                .unwrap_or(differences.len() - start);
        for component in 0..3 {
            let values: Vec<f64> = differences[start..end]
                .iter()
                .map(|(_, d)| d[component])
                .filter(|d| !d.is_nan())
                .collect();
            if values.is_empty() {
                continue;
            }
            let n = values.len();
            let mean = values.iter().sum::<f64>() / n as f64;
            let sd = if n > 1 {
                (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
            } else {
                f64::NAN
            };
            let max_abs = values.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            out.push(PeriodStats {
                period: name.clone(),
                component,
                mean,
                sd,
                max_abs,
                n,
            });
        }
        start = end;
    }
    out
}

/// The quasi-definitive verdict of one month.
#[derive(Debug, Clone, PartialEq)]
pub struct MonthVerdict {
    /// `YYYY-MM`.
    pub month: String,
    /// Monthly mean of A − B per X, Y, Z (nT; NaN for a component not compared).
    pub means: [f64; 3],
    /// Every component compared and within [`QD_MONTHLY_MEAN_TOLERANCE_NT`].
    pub passes: bool,
}

/// The verdict of each month of `monthly` (from [`period_stats`] with [`Period::Month`]).
pub fn qd_verdicts(monthly: &[PeriodStats]) -> Vec<MonthVerdict> {
    let mut out: Vec<MonthVerdict> = Vec::new();
    for s in monthly {
        if out.last().is_none_or(|v| v.month != s.period) {
            out.push(MonthVerdict {
                month: s.period.clone(),
                means: [f64::NAN; 3],
                passes: false,
            });
        }
        let verdict = out.last_mut().expect("pushed above");
        verdict.means[s.component] = s.mean;
    }
    for v in &mut out {
        v.passes = v
            .means
            .iter()
            .all(|m| m.abs() <= QD_MONTHLY_MEAN_TOLERANCE_NT);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_MINUTE};

    /// 2025-06-30 and 2025-07-01, one value a minute.
    const JUNE_30: i64 = 1_751_241_600_000_000_000;

    #[test]
    fn differences_match_instants_and_skip_the_unmatched() {
        let a = [
            (1, [1.0, 2.0, 3.0]),
            (2, [1.0, 2.0, 3.0]),
            (4, [f64::NAN; 3]),
        ];
        let b = [(0, [0.0; 3]), (2, [0.5, f64::NAN, 1.0]), (4, [0.0; 3])];
        assert_eq!(differences(&a, &b).len(), 1);
        let d = differences(&a, &b)[0];
        assert_eq!(d.0, 2);
        assert_eq!(d.1[0], 0.5);
        assert!(d.1[1].is_nan());
        assert_eq!(d.1[2], 2.0);
    }

    #[test]
    fn days_and_months_summarise_and_judge_the_monthly_means() {
        // Two days across a month's end: June's X offset 2 nT, July's Y offset 6 nT, and a
        // ±1 nT alternation on Z.
        let diffs: Vec<(i64, [f64; 3])> = (0..2 * 1440)
            .map(|k| {
                let t = JUNE_30 + k as i64 * NANOS_PER_MINUTE;
                let july = t >= JUNE_30 + NANOS_PER_DAY;
                let z = if k % 2 == 0 { 1.0 } else { -1.0 };
                (
                    t,
                    [
                        if july { 0.0 } else { 2.0 },
                        if july { 6.0 } else { 0.0 },
                        z,
                    ],
                )
            })
            .collect();
        let daily = period_stats(&diffs, Period::Day);
        assert_eq!(daily.len(), 6);
        assert_eq!(daily[0].period, "2025-06-30");
        assert_eq!((daily[0].mean, daily[0].n), (2.0, 1440));
        assert_eq!(daily[2].max_abs, 1.0);
        assert!((daily[2].sd - (1440.0 / 1439.0_f64).sqrt()).abs() < 1e-12);
        let monthly = period_stats(&diffs, Period::Month);
        let verdicts = qd_verdicts(&monthly);
        assert_eq!(verdicts.len(), 2);
        assert_eq!(
            (verdicts[0].month.as_str(), verdicts[0].passes),
            ("2025-06", true)
        );
        assert_eq!(
            (verdicts[1].month.as_str(), verdicts[1].passes),
            ("2025-07", false)
        );
        assert_eq!(verdicts[1].means[1], 6.0);
    }

    #[test]
    fn differences_over_their_sigma_are_summarised_per_component() {
        let diffs = [
            (0, [1.0, -2.0, 0.5]),
            (1, [-1.0, 2.0, f64::NAN]),
            (2, [3.0; 3]),
        ];
        let (rms, n) = normalised_rms(&diffs, |t| (t < 2).then_some([0.5, 2.0, 0.25]));
        assert_eq!(rms, [2.0, 1.0, 2.0]);
        assert_eq!(n, [2, 2, 1]);
    }
}
