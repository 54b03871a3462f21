//! Pairing a spot with the variometer: linear interpolation at the spot's instant, bridging a
//! missing value by the nearest complete samples within the tolerance, and a guard against a
//! variometer spike at the spot (a logger hit has high leverage in the fit).

use crate::robust::median;
use geomag_messages::time::NANOS_PER_SECOND;
use geomag_messages::VariometerSample;

/// Why a spot has no variometer value.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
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
    /// No complete samples within the tolerance on both sides: values are missing there.
    #[error("the variometer samples at the spot have missing components")]
    MissingValue,
    /// The variometer value at the spot departs from the local level by more than the spike
    /// threshold ([`spike_deviation`]).
    #[error("the variometer value departs by {deviation_nt:.1} nT from the local level (a spike)")]
    Spike {
        /// The largest departure over U, V, W (nT).
        deviation_nt: f64,
    },
}

fn complete(s: &VariometerSample) -> bool {
    s.uvw.iter().all(|x| x.is_finite())
}

/// Interpolates U, V, W linearly at `t_ns` between the nearest complete samples on each side.
///
/// `samples` must be in increasing time. The spot is covered when it coincides with a complete
/// sample, or when the nearest complete samples before and after it are at most
/// `max_interval_ns` apart: a missing value beside the spot is bridged as if its line were
/// absent.
///
/// # Errors
/// [`Uncovered`] saying why there is no value.
pub fn interpolate(
    samples: &[VariometerSample],
    t_ns: i64,
    max_interval_ns: i64,
) -> Result<[f64; 3], Uncovered> {
    let after = samples.partition_point(|s| s.t_ns < t_ns);
    let coincides = samples.get(after).filter(|s| s.t_ns == t_ns);
    if let Some(s) = coincides.filter(|s| complete(s)) {
        return Ok(s.uvw);
    }
    let next = after + usize::from(coincides.is_some());
    if after == 0 || next >= samples.len() {
        return Err(if coincides.is_some() {
            Uncovered::MissingValue
        } else {
            Uncovered::OutsideSpan
        });
    }
    let (left, right) = (&samples[after - 1], &samples[next]);
    if coincides.is_none() && right.t_ns - left.t_ns > max_interval_ns {
        return Err(Uncovered::Gap {
            gap_ns: right.t_ns - left.t_ns,
        });
    }
    // The nearest complete samples, looked for no further than the tolerance allows.
    let reach = |s: &VariometerSample| (s.t_ns - t_ns).abs() <= max_interval_ns;
    let a = samples[..after]
        .iter()
        .rev()
        .take_while(|s| reach(s))
        .find(|s| complete(s));
    let b = samples[next..]
        .iter()
        .take_while(|s| reach(s))
        .find(|s| complete(s));
    let (Some(a), Some(b)) = (a, b) else {
        return Err(Uncovered::MissingValue);
    };
    let span_ns = b.t_ns - a.t_ns;
    if span_ns > max_interval_ns {
        return Err(Uncovered::MissingValue);
    }
    let fraction = (t_ns - a.t_ns) as f64 / span_ns as f64;
    Ok([0, 1, 2].map(|j| a.uvw[j] + (b.uvw[j] - a.uvw[j]) * fraction))
}

/// The variometer's temperatures (sensor, electronics; °C) at `t_ns`, each from its own
/// values: interpolated linearly between the nearest before and after the instant when both
/// lie within `gap_ns` of it, the nearer one within `gap_ns` otherwise, NaN when neither
/// does. A temperature every minute beside variometer samples every second is normal: the
/// variometer's gap rule does not apply.
pub fn temperature_at<'a, I>(samples: I, t_ns: i64, gap_ns: i64) -> [f64; 2]
where
    I: DoubleEndedIterator<Item = &'a VariometerSample> + Clone,
{
    let value = |s: &VariometerSample, j: usize| {
        if j == 0 {
            s.temperature_c
        } else {
            s.temperature_electronics_c
        }
    };
    [0, 1].map(|j| {
        let within = |s: &&VariometerSample| (s.t_ns - t_ns).abs() <= gap_ns;
        let before = samples
            .clone()
            .rev()
            .skip_while(|s| s.t_ns > t_ns)
            .take_while(within)
            .find(|s| value(s, j).is_finite());
        let after = samples
            .clone()
            .skip_while(|s| s.t_ns < t_ns)
            .take_while(within)
            .find(|s| value(s, j).is_finite());
        match (before, after) {
            (Some(a), Some(b)) if b.t_ns > a.t_ns => {
                let f = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
                value(a, j) + f * (value(b, j) - value(a, j))
            }
            (Some(a), _) => value(a, j),
            (None, Some(b)) => value(b, j),
            (None, None) => f64::NAN,
        }
    })
}

/// The temperatures a sample is corrected with, along a record in time order: the sample's
/// own, else the newest earlier ones at most `gap_ns` old, else NaN (a temperature every
/// minute beside samples every second). The node and the file jobs both follow the record
/// with one, so that they correct the same sample alike.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TemperatureHold {
    /// The newest value of each temperature (sensor, electronics) and its instant.
    last: [Option<(i64, f64)>; 2],
}

impl TemperatureHold {
    /// The temperatures for `sample`, the next of the record.
    pub fn next(&mut self, sample: &VariometerSample, gap_ns: i64) -> [f64; 2] {
        let own = [sample.temperature_c, sample.temperature_electronics_c];
        [0, 1].map(|j| {
            if own[j].is_finite() {
                self.last[j] = Some((sample.t_ns, own[j]));
                return own[j];
            }
            match self.last[j] {
                Some((t, value)) if sample.t_ns - t <= gap_ns => value,
                _ => f64::NAN,
            }
        })
    }

    /// Whether the record has shown a temperature.
    pub fn seen(&self) -> bool {
        self.last.iter().any(Option::is_some)
    }

    /// The temperatures of each sample of `samples` (in time order).
    pub fn along(samples: &[VariometerSample], gap_ns: i64) -> Vec<[f64; 2]> {
        let mut hold = TemperatureHold::default();
        samples.iter().map(|s| hold.next(s, gap_ns)).collect()
    }
}

/// Half the window of the spike guard's local level.
pub const SPIKE_HALF_WINDOW_NS: i64 = 30 * NANOS_PER_SECOND;
/// A value departing from the local level by more than this many robust standard deviations
/// (1.4826 · MAD) of the window's samples is a spike...
pub const SPIKE_MAD_FACTOR: f64 = 6.0;
/// ...provided it departs by more than this too (nT): quiet records have a MAD of a few
/// tenths of a nT, and the field's own minute-scale wander must not count.
pub const SPIKE_FLOOR_NT: f64 = 20.0;
/// Fewest complete samples in the window for the guard to judge.
const SPIKE_MIN_SAMPLES: usize = 10;

/// The spike guard: how far `value` (the variometer at `t_ns`) departs from the local level,
/// the median of the complete samples within ±[`SPIKE_HALF_WINDOW_NS`], when it departs
/// beyond max([`SPIKE_MAD_FACTOR`] · 1.4826 · MAD, [`SPIKE_FLOOR_NT`]) in some component;
/// `None` when it does not, or when the window holds too few samples to judge.
pub fn spike_deviation(samples: &[VariometerSample], t_ns: i64, value: &[f64; 3]) -> Option<f64> {
    let from = samples.partition_point(|s| s.t_ns < t_ns - SPIKE_HALF_WINDOW_NS);
    let to = samples.partition_point(|s| s.t_ns <= t_ns + SPIKE_HALF_WINDOW_NS);
    let window: Vec<&VariometerSample> = samples[from..to].iter().filter(|s| complete(s)).collect();
    if window.len() < SPIKE_MIN_SAMPLES {
        return None;
    }
    let mut worst: Option<f64> = None;
    for k in 0..3 {
        let mut values: Vec<f64> = window.iter().map(|s| s.uvw[k]).collect();
        let level = median(&mut values);
        let mut spread: Vec<f64> = values.iter().map(|v| (v - level).abs()).collect();
        let mad = median(&mut spread);
        let deviation = (value[k] - level).abs();
        let threshold = (SPIKE_MAD_FACTOR * 1.4826 * mad).max(SPIKE_FLOOR_NT);
        if deviation > threshold {
            worst = Some(worst.map_or(deviation, |w: f64| w.max(deviation)));
        }
    }
    worst
}

/// The median spacing of a sample series (its nominal interval), or `None` for fewer than two
/// samples.
pub fn nominal_interval_ns(samples: &[VariometerSample]) -> Option<i64> {
    let mut steps: Vec<i64> = samples.windows(2).map(|w| w[1].t_ns - w[0].t_ns).collect();
    geomag_messages::time::median_step_ns(&mut steps)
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
            temperature_electronics_c: f64::NAN,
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
    fn a_missing_value_beside_the_spot_is_bridged_as_if_its_line_were_absent() {
        let mut s: Vec<VariometerSample> = (0..10).map(|t| sample(t, t as f64)).collect();
        s[5].uvw[1] = f64::NAN;
        let without: Vec<VariometerSample> = s
            .iter()
            .copied()
            .filter(|x| x.t_ns != 5_000_000_000)
            .collect();
        for t_ns in [4_500_000_000, 5_000_000_000, 5_250_000_000] {
            let bridged = interpolate(&s, t_ns, 2_000_000_000);
            assert_eq!(bridged, interpolate(&without, t_ns, 2_000_000_000));
            assert_eq!(bridged.unwrap()[0], t_ns as f64 / 1e9);
        }
        // Two missing in a row span 3 s: beyond the tolerance of 2 s.
        s[6].uvw[0] = f64::NAN;
        assert_eq!(
            interpolate(&s, 5_500_000_000, 2_000_000_000),
            Err(Uncovered::MissingValue)
        );
    }

    #[test]
    fn the_spike_guard_catches_a_50_nt_spike_and_passes_a_storm() {
        let quiet: Vec<VariometerSample> = (0..121)
            .map(|t| sample(t, 20_000.0 + 0.3 * ((t * 7919) % 13) as f64 / 13.0))
            .collect();
        let at = 60 * 1_000_000_000;
        let mut value = quiet[60].uvw;
        assert_eq!(spike_deviation(&quiet, at, &value), None);
        value[0] += 50.0;
        assert!(spike_deviation(&quiet, at, &value).is_some_and(|d| d > 49.0));
        // A storm: 5 nT/s and more, with curvature.
        let storm: Vec<VariometerSample> = (0..121)
            .map(|t| {
                let x = t as f64;
                sample(t, 20_000.0 + 5.0 * x + 300.0 * (x / 20.0).sin())
            })
            .collect();
        for t in [30, 45, 60, 75, 90] {
            assert_eq!(
                spike_deviation(&storm, t * 1_000_000_000, &storm[t as usize].uvw),
                None,
                "{t}"
            );
        }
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
