//! INTERMAGNET one-minute values from one-second samples: the technical manual's Gaussian
//! filter of 91 taps, from mm:00 − 45 s to mm:00 + 45 s, centred on the minute.
//!
//! A minute of an element is computed when the samples present (finite, at whole seconds from
//! the centre) carry at least 90 % of the filter's weight; their coefficients are then
//! renormalised to sum 1. Otherwise the minute is missing (NaN; 99999 in a file). Nothing is
//! interpolated across a gap. Each element is filtered on its own: a sample missing in Z only
//! takes nothing from X.

use geomag_messages::time::{NANOS_PER_MINUTE, NANOS_PER_SECOND};

/// Half the filter's width (s): taps at −45 … +45 s.
pub const HALF_WIDTH_S: i64 = 45;

/// The manual's coefficients for the offsets 0, 1, …, 45 s from the minute ("Filter
/// Coefficients to Produce One Minute Values", one-second column). The filter is symmetric:
/// offset −k has the coefficient of +k. They sum to 1.0000019 over the 91 taps.
pub const COEFFICIENTS: [f64; 46] = [
    0.0251958, 0.02514602, 0.02499727, 0.02475132, 0.02441104, 0.0239804, 0.02346437, 0.02286881,
    0.02220039, 0.02146643, 0.0206748, 0.01983377, 0.01895183, 0.01803763, 0.01709976, 0.01614667,
    0.01518651, 0.01422707, 0.01327563, 0.01233892, 0.01142303, 0.01053338, 0.0096747, 0.0088509,
    0.0080653, 0.0073204, 0.0066181, 0.0059596, 0.0053454, 0.0047755, 0.0042496, 0.0037667,
    0.0033254, 0.0029243, 0.0025614, 0.0022347, 0.0019419, 0.0016809, 0.0014492, 0.0012445,
    0.0010645, 0.000907, 0.00077, 0.000651, 0.000548, 0.000459,
];

/// The least fraction of the filter's weight that must be present for a value.
pub const MIN_WEIGHT_FRACTION: f64 = 0.9;

/// The coefficient of the tap `offset_s` seconds from the minute (0 outside ±45 s).
pub fn coefficient(offset_s: i64) -> f64 {
    usize::try_from(offset_s.unsigned_abs())
        .ok()
        .and_then(|k| COEFFICIENTS.get(k))
        .copied()
        .unwrap_or(0.0)
}

/// The sum of the 91 coefficients (1.0000019: the table's rounding).
pub fn total_weight() -> f64 {
    (-HALF_WIDTH_S..=HALF_WIDTH_S).map(coefficient).sum()
}

/// The one-minute value of each of the `N` elements at `centre_ns` (a whole minute) from
/// 1-s `values` at `times_ns` (increasing): NaN for an element whose present samples carry
/// less than 90 % of the weight. Samples off the whole seconds from the centre are not taps.
pub fn filter_at<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    centre_ns: i64,
) -> [f64; N] {
    let reach = HALF_WIDTH_S * NANOS_PER_SECOND;
    let from = times_ns.partition_point(|t| *t < centre_ns - reach);
    let to = times_ns.partition_point(|t| *t <= centre_ns + reach);
    let mut sum = [0.0; N];
    let mut weight = [0.0; N];
    for (t, row) in times_ns[from..to].iter().zip(&values[from..to]) {
        let offset = t - centre_ns;
        if offset % NANOS_PER_SECOND != 0 {
            continue;
        }
        let w = coefficient(offset / NANOS_PER_SECOND);
        for c in 0..N {
            if row[c].is_finite() {
                sum[c] += w * row[c];
                weight[c] += w;
            }
        }
    }
    let needed = MIN_WEIGHT_FRACTION * total_weight();
    std::array::from_fn(|c| {
        if weight[c] >= needed {
            sum[c] / weight[c]
        } else {
            f64::NAN
        }
    })
}

/// Every minute from the one at or after `from_ns` to the last before `to_ns`, with its values
/// (see [`filter_at`]): `(minute, values)`.
pub fn minutes<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    from_ns: i64,
    to_ns: i64,
) -> Vec<(i64, [f64; N])> {
    let first =
        from_ns.div_euclid(NANOS_PER_MINUTE) + i64::from(from_ns.rem_euclid(NANOS_PER_MINUTE) != 0);
    let mut out = Vec::new();
    let mut minute = first * NANOS_PER_MINUTE;
    while minute < to_ns {
        out.push((minute, filter_at(times_ns, values, minute)));
        minute += NANOS_PER_MINUTE;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINUTE: i64 = 1_577_836_800 * NANOS_PER_SECOND + 10 * NANOS_PER_MINUTE;

    fn seconds(around: i64, half: i64) -> Vec<i64> {
        (-half..=half)
            .map(|k| around + k * NANOS_PER_SECOND)
            .collect()
    }

    #[test]
    fn the_coefficients_sum_as_the_manual_says() {
        assert!(
            (total_weight() - 1.0000019).abs() < 1e-12,
            "{}",
            total_weight()
        );
        assert_eq!(coefficient(-45), coefficient(45));
        assert_eq!(coefficient(46), 0.0);
    }

    #[test]
    fn a_constant_gives_the_constant() {
        let times = seconds(MINUTE, 120);
        let values = vec![[20_000.5, -3.25]; times.len()];
        let [x, y] = filter_at(&times, &values, MINUTE);
        assert!(
            (x - 20_000.5).abs() < 1e-9 && (y + 3.25).abs() < 1e-12,
            "{x} {y}"
        );
    }

    #[test]
    fn an_impulse_gives_the_coefficients_over_their_sum() {
        let times = seconds(MINUTE, 120);
        for k in [-45i64, -7, 0, 3, 45] {
            let values: Vec<[f64; 1]> = times
                .iter()
                .map(|t| [f64::from(u8::from(*t == MINUTE + k * NANOS_PER_SECOND))])
                .collect();
            let [v] = filter_at(&times, &values, MINUTE);
            assert!((v - coefficient(k) / 1.0000019).abs() < 1e-15, "{k}: {v}");
        }
    }

    /// A step of 100 nT from the first second after the minute, with the taps at `missing`
    /// offsets absent: the values below were computed by hand from the table (decimal
    /// arithmetic), Σ₁ c_k·100 / Σ c_k over the taps present.
    fn step(missing: impl Fn(i64) -> bool) -> f64 {
        let times: Vec<i64> = seconds(MINUTE, 45)
            .into_iter()
            .filter(|t| !missing((t - MINUTE) / NANOS_PER_SECOND))
            .collect();
        let values: Vec<[f64; 1]> = times
            .iter()
            .map(|t| [if *t > MINUTE { 100.0 } else { 0.0 }])
            .collect();
        filter_at(&times, &values, MINUTE)[0]
    }

    #[test]
    fn hand_computed_minutes_at_the_edges() {
        // Every tap present.
        assert!((step(|_| false) - 48.740_212_393_596_45).abs() < 1e-9);
        // A gap at the centre: the rest, renormalised.
        let times: Vec<i64> = seconds(MINUTE, 45)
            .into_iter()
            .filter(|t| *t != MINUTE)
            .collect();
        let values: Vec<[f64; 1]> = times
            .iter()
            .map(|t| {
                let k = ((t - MINUTE) / NANOS_PER_SECOND) as f64;
                [k * k]
            })
            .collect();
        let v = filter_at(&times, &values, MINUTE)[0];
        assert!((v - 249.462_789_369_085_8).abs() < 1e-9, "{v}");
        // +21 … +45 s missing: 90.31 % of the weight is left, the minute is computed.
        assert!((step(|k| k >= 21) - 43.238_854_271_820_63).abs() < 1e-9);
        // +20 … +45 s missing: 89.17 %, below 90 %: missing.
        assert!(step(|k| k >= 20).is_nan());
    }

    #[test]
    fn minutes_cover_whole_minutes_only_and_skip_nothing() {
        let times = seconds(MINUTE, 190);
        let values = vec![[1.0]; times.len()];
        let out = minutes(
            &times,
            &values,
            MINUTE - 189 * NANOS_PER_SECOND,
            MINUTE + 3 * NANOS_PER_MINUTE,
        );
        let centres: Vec<i64> = out
            .iter()
            .map(|(t, _)| (t - MINUTE) / NANOS_PER_MINUTE)
            .collect();
        assert_eq!(centres, vec![-3, -2, -1, 0, 1, 2]);
        // −3 min lacks the samples before −190 s: its taps −45 … −11 s, 25 % of the weight.
        assert!(out[0].1[0].is_nan());
        assert!(out[1..].iter().all(|(_, v)| v[0] == 1.0));
    }
}
