//! Pairing a spot with the variometer: linear interpolation at the spot's instant.

use geomag_messages::VariometerSample;

/// Why a spot has no variometer value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Uncovered {
    /// The spot lies before the first or after the last sample.
    #[error("outside the variometer's time span")]
    OutsideSpan,
    /// The samples either side are further apart than the tolerance.
    #[error("in a variometer gap of {gap_ns} ns")]
    Gap {
        /// Distance between the bracketing samples.
        gap_ns: i64,
    },
    /// A bracketing sample has a missing component.
    #[error("a neighbouring variometer sample has a missing component")]
    MissingValue,
}

/// Interpolates U, V, W linearly at `t_ns` between the two samples that bracket it.
///
/// `samples` must be in increasing time. The spot is covered when it coincides with a complete
/// sample, or when the bracketing samples are complete and at most `max_interval_ns` apart.
///
/// # Errors
/// [`Uncovered`] saying why there is no value.
pub fn interpolate(
    samples: &[VariometerSample],
    t_ns: i64,
    max_interval_ns: i64,
) -> Result<[f64; 3], Uncovered> {
    let after = samples.partition_point(|s| s.t_ns < t_ns);
    let complete = |s: &VariometerSample| s.uvw.iter().all(|x| x.is_finite());
    if let Some(s) = samples.get(after).filter(|s| s.t_ns == t_ns) {
        return if complete(s) {
            Ok(s.uvw)
        } else {
            Err(Uncovered::MissingValue)
        };
    }
    if after == 0 || after == samples.len() {
        return Err(Uncovered::OutsideSpan);
    }
    let (a, b) = (&samples[after - 1], &samples[after]);
    let gap_ns = b.t_ns - a.t_ns;
    if gap_ns > max_interval_ns {
        return Err(Uncovered::Gap { gap_ns });
    }
    if !complete(a) || !complete(b) {
        return Err(Uncovered::MissingValue);
    }
    let fraction = (t_ns - a.t_ns) as f64 / gap_ns as f64;
    Ok([0, 1, 2].map(|j| a.uvw[j] + (b.uvw[j] - a.uvw[j]) * fraction))
}

/// The median spacing of a sample series (its nominal interval), or `None` for fewer than two
/// samples.
pub fn nominal_interval_ns(samples: &[VariometerSample]) -> Option<i64> {
    let mut steps: Vec<i64> = samples.windows(2).map(|w| w[1].t_ns - w[0].t_ns).collect();
    if steps.is_empty() {
        return None;
    }
    let middle = steps.len() / 2;
    Some(*steps.select_nth_unstable(middle).1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: i64, u: f64) -> VariometerSample {
        VariometerSample {
            t_ns: t_s * 1_000_000_000,
            uvw: [u, 2.0 * u, -u],
            f: f64::NAN,
            temperature_c: f64::NAN,
        }
    }

    #[test]
    fn interpolates_linearly_between_neighbours() {
        let s = [sample(0, 0.0), sample(1, 10.0), sample(2, 20.0)];
        assert_eq!(
            interpolate(&s, 1_250_000_000, 2_000_000_000).unwrap(),
            [12.5, 25.0, -12.5]
        );
        assert_eq!(
            interpolate(&s, 2_000_000_000, 1).unwrap(),
            [20.0, 40.0, -20.0]
        );
    }

    #[test]
    fn reports_spots_it_cannot_cover() {
        let mut s = vec![sample(0, 0.0), sample(1, 1.0), sample(10, 2.0)];
        assert_eq!(
            interpolate(&s, -1, 2_000_000_000),
            Err(Uncovered::OutsideSpan)
        );
        assert_eq!(
            interpolate(&s, 11_000_000_000, 2_000_000_000),
            Err(Uncovered::OutsideSpan)
        );
        assert_eq!(
            interpolate(&s, 5_000_000_000, 2_000_000_000),
            Err(Uncovered::Gap {
                gap_ns: 9_000_000_000
            })
        );
        s[1].uvw[2] = f64::NAN;
        assert_eq!(
            interpolate(&s, 500_000_000, 2_000_000_000),
            Err(Uncovered::MissingValue)
        );
        assert_eq!(
            interpolate(&s, 1_000_000_000, 2_000_000_000),
            Err(Uncovered::MissingValue)
        );
        assert_eq!(interpolate(&[], 0, 1), Err(Uncovered::OutsideSpan));
    }

    #[test]
    fn nominal_interval_is_the_median_step() {
        let s = [
            sample(0, 0.0),
            sample(1, 0.0),
            sample(2, 0.0),
            sample(60, 0.0),
        ];
        assert_eq!(nominal_interval_ns(&s), Some(1_000_000_000));
        assert_eq!(nominal_interval_ns(&s[..1]), None);
    }
}
