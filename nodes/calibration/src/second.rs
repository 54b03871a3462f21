//! One-second values from a record sampled faster than 1 Hz: an anti-alias low-pass filter,
//! centred on the second, before the one-minute filter ([`crate::minute`]) or where one-second
//! values are the product.
//!
//! The filter is a Kaiser-windowed sinc (ours: the manual's appendix heading for one-second
//! filter coefficients carries no table), designed against the one-second standard's
//! requirements (chapter *Instrumentation specifications*):
//!
//! - ideal low-pass at [`CUTOFF_HZ`] = 0.35 Hz, halfway between the pass band's edge (0.2 Hz,
//!   IMOS-06) and the stop band's (0.5 Hz, the 1-s Nyquist frequency, IMOS-31);
//! - Kaiser window of β = [`KAISER_BETA`] (60 dB side lobes) over ±[`HALF_WIDTH_S`] = ±8 s:
//!   16 s wide (IMOS-03: at most 25 s), a transition band of about 0.23 Hz (0.24–0.46 Hz);
//! - the impulse response `h(τ) = sinc(2·f_c·τ)·w(τ)` is taken at each sample's own offset
//!   from the second (any rate above 1 Hz, on any phase of the second) and the weights are
//!   normalised to sum 1: symmetric, so no group delay (IMOS-02: at most ±0.01 s) and a gain
//!   of exactly 1 at DC.
//!
//! A second of an element is computed when the samples present carry at least 90 % of the
//! filter's absolute weight on the record's grid (`Σ|h|`), else it is missing (NaN); each
//! element is filtered on its own. Measured on simulated 10 Hz records (`tests/anti_alias.rs`
//! of this crate, samples on the tenths and 50 ms or 30 ms off them): gain within 0.008 dB
//! from DC to 0.2 Hz, group delay at most 2.5e-4 s, at least 69 dB of attenuation from 0.5 Hz
//! to 4.9 Hz.

use geomag_messages::time::NANOS_PER_SECOND;

/// Half the filter's width (s): weights from −8 s to +8 s.
pub const HALF_WIDTH_S: f64 = 8.0;

/// Half the filter's width (ns).
pub const HALF_WIDTH_NS: i64 = 8 * NANOS_PER_SECOND;

/// The ideal low-pass's cut-off (Hz).
pub const CUTOFF_HZ: f64 = 0.35;

/// The Kaiser window's β: 0.1102·(60 − 8.7), for 60 dB side lobes.
pub const KAISER_BETA: f64 = 5.653;

/// The least fraction of the filter's absolute weight that must be present for a value.
pub const MIN_WEIGHT_FRACTION: f64 = 0.9;

/// The modified Bessel function of the first kind, order 0 (its power series).
fn bessel_i0(x: f64) -> f64 {
    let mut sum = 1.0;
    let mut term = 1.0;
    let q = x * x / 4.0;
    for k in 1..60 {
        term *= q / f64::from(k * k);
        sum += term;
        if term < sum * 1e-17 {
            break;
        }
    }
    sum
}

/// The impulse response at `tau_s` seconds from the centre (unnormalised; 0 beyond ±8 s).
pub fn kernel(tau_s: f64) -> f64 {
    let r = tau_s / HALF_WIDTH_S;
    if r.abs() > 1.0 {
        return 0.0;
    }
    let x = 2.0 * CUTOFF_HZ * tau_s;
    let sinc = if x == 0.0 {
        1.0
    } else {
        (std::f64::consts::PI * x).sin() / (std::f64::consts::PI * x)
    };
    let window = bessel_i0(KAISER_BETA * (1.0 - r * r).max(0.0).sqrt()) / bessel_i0(KAISER_BETA);
    sinc * window
}

/// The one-second value of each of the `N` elements at `centre_ns` (a whole second) from
/// `values` at `times_ns` (increasing), sampled every `interval_ns` (< 1 s): NaN for an
/// element whose present samples carry less than 90 % of the absolute weight the record's
/// grid would give.
pub fn filter_at<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    centre_ns: i64,
    interval_ns: i64,
) -> [f64; N] {
    let from = times_ns.partition_point(|t| *t < centre_ns - HALF_WIDTH_NS);
    let to = times_ns.partition_point(|t| *t <= centre_ns + HALF_WIDTH_NS);
    if from == to || interval_ns <= 0 {
        return [f64::NAN; N];
    }
    // The absolute weight of a whole grid on the phase of the samples present.
    let phase = (times_ns[from] - centre_ns).rem_euclid(interval_ns);
    let mut grid_abs = 0.0;
    let mut offset = phase - (HALF_WIDTH_NS + phase) / interval_ns * interval_ns;
    while offset <= HALF_WIDTH_NS {
        grid_abs += kernel(offset as f64 / NANOS_PER_SECOND as f64).abs();
        offset += interval_ns;
    }
    let mut sum = [0.0; N];
    let mut weight = [0.0; N];
    let mut present_abs = [0.0; N];
    for (t, row) in times_ns[from..to].iter().zip(&values[from..to]) {
        let w = kernel((t - centre_ns) as f64 / NANOS_PER_SECOND as f64);
        for c in 0..N {
            if row[c].is_finite() {
                sum[c] += w * row[c];
                weight[c] += w;
                present_abs[c] += w.abs();
            }
        }
    }
    std::array::from_fn(|c| {
        if present_abs[c] >= MIN_WEIGHT_FRACTION * grid_abs && weight[c] > 0.0 {
            sum[c] / weight[c]
        } else {
            f64::NAN
        }
    })
}

/// Every whole second from the one at or after `from_ns` to the last before `to_ns`, with
/// its values (see [`filter_at`]): `(second, values)`.
pub fn seconds<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    interval_ns: i64,
    from_ns: i64,
    to_ns: i64,
) -> Vec<(i64, [f64; N])> {
    let first =
        from_ns.div_euclid(NANOS_PER_SECOND) + i64::from(from_ns.rem_euclid(NANOS_PER_SECOND) != 0);
    let mut out = Vec::new();
    let mut second = first * NANOS_PER_SECOND;
    while second < to_ns {
        out.push((second, filter_at(times_ns, values, second, interval_ns)));
        second += NANOS_PER_SECOND;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kernel_is_symmetric_one_at_the_centre_and_zero_beyond_8_s() {
        assert_eq!(kernel(0.0), 1.0);
        for tau in [0.1, 1.3, 4.0, 7.9] {
            assert_eq!(kernel(tau), kernel(-tau));
        }
        assert_eq!(kernel(8.01), 0.0);
        assert!(kernel(8.0).abs() < 2e-3);
        // The sinc's first zero: 1/(2·f_c).
        assert!(kernel(1.0 / (2.0 * CUTOFF_HZ)).abs() < 1e-15);
        assert!((bessel_i0(1.0) - 1.266_065_877_752_008_4).abs() < 1e-15);
    }

    #[test]
    fn a_constant_gives_the_constant_and_a_gap_is_missing() {
        let dt = NANOS_PER_SECOND / 10;
        let times: Vec<i64> = (0..400).map(|k| k * dt).collect();
        let mut values = vec![[48_000.25]; times.len()];
        let [v] = filter_at(&times, &values, 20 * NANOS_PER_SECOND, dt);
        assert!((v - 48_000.25).abs() < 1e-9, "{v}");
        // Two seconds missing at the centre: below 90 % of the weight.
        for row in &mut values[190..210] {
            *row = [f64::NAN];
        }
        assert!(filter_at(&times, &values, 20 * NANOS_PER_SECOND, dt)[0].is_nan());
        // Before the record's first sample (+8 s reach): missing.
        assert!(filter_at(&times, &values, 0, dt)[0].is_nan());
    }
}
