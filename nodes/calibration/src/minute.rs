//! INTERMAGNET one-minute values: the technical manual's Gaussian filter, centred on the
//! minute, applied to each element at its own cadence.
//!
//! - **1-s samples**: the table's 91 taps, from mm:00 − 45 s to mm:00 + 45 s.
//! - **5-s and 10-s samples** (a scalar magnetometer's usual rates): the manual's five-second
//!   (19 taps, ±45 s) and ten-second (11 taps, ±50 s) columns.
//! - **30-s samples** (the slowest scalar the one-minute standard allows): the manual has no
//!   column; ours is the same Gaussian, the 1-s table's coefficients at 0 and ±30 s,
//!   renormalised to sum 1 (0.7477, 0.1261).
//! - **60-s samples**: passed through (the sample at mm:00 is the minute).
//!
//! A sample is the tap of the grid point mm:00 + k·step it lies within ±0.5 s of; a sample
//! further from every grid point is refused ([`check_grid`]). A minute of an element is
//! computed when the samples present (finite) carry at least 90 % of its filter's weight; their
//! coefficients are then renormalised to sum 1. Otherwise the minute is missing (NaN; 99999 in
//! a file). Nothing is interpolated across a gap. Each element is filtered on its own: a
//! sample missing in Z only takes nothing from X.

use geomag_messages::time::{NANOS_PER_MINUTE, NANOS_PER_SECOND};

/// Half the 1-s filter's width (s): taps at −45 … +45 s.
pub const HALF_WIDTH_S: i64 = 45;

/// How far a sample may lie from its tap's grid point (ns): ±0.5 s.
pub const GRID_TOLERANCE_NS: i64 = NANOS_PER_SECOND / 2;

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

/// The manual's five-second column: offsets 0, 5, …, 45 s (19 symmetric taps, summing to 1).
pub const FIVE_SECOND: [f64; 10] = [
    0.12578865, 0.11972085, 0.10321785, 0.0806114, 0.05702885, 0.0365468, 0.02121585, 0.01115655,
    0.0053144, 0.0022932,
];

/// The manual's ten-second column: offsets 0, 10, …, 50 s (11 symmetric taps, summing to 1).
pub const TEN_SECOND: [f64; 6] = [
    0.25100743, 0.20596804, 0.11379931, 0.04233562, 0.01060471, 0.0017886,
];

/// The sampling interval of one element's values, as the one-minute filter takes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Cadence {
    /// One value a second: the manual's 91-tap table.
    OneSecond,
    /// Every 5 s: the manual's five-second column.
    FiveSeconds,
    /// Every 10 s: the manual's ten-second column.
    TenSeconds,
    /// Every 30 s: the 1-s Gaussian at 0 and ±30 s, renormalised (ours).
    ThirtySeconds,
    /// Every minute: passed through.
    OneMinute,
}

impl Cadence {
    /// Every cadence the filter takes, fastest first.
    pub const ALL: [Cadence; 5] = [
        Cadence::OneSecond,
        Cadence::FiveSeconds,
        Cadence::TenSeconds,
        Cadence::ThirtySeconds,
        Cadence::OneMinute,
    ];

    /// The step between samples (s).
    pub fn step_s(self) -> i64 {
        match self {
            Cadence::OneSecond => 1,
            Cadence::FiveSeconds => 5,
            Cadence::TenSeconds => 10,
            Cadence::ThirtySeconds => 30,
            Cadence::OneMinute => 60,
        }
    }

    /// The step between samples (ns).
    pub fn step_ns(self) -> i64 {
        self.step_s() * NANOS_PER_SECOND
    }

    /// The taps on each side of the centre: 45, 9, 5, 1 and 0.
    pub fn half_taps(self) -> i64 {
        match self {
            Cadence::OneSecond => HALF_WIDTH_S,
            Cadence::FiveSeconds => 9,
            Cadence::TenSeconds => 5,
            Cadence::ThirtySeconds => 1,
            Cadence::OneMinute => 0,
        }
    }

    /// How far from the minute the furthest tap's samples may lie (ns).
    pub fn reach_ns(self) -> i64 {
        self.half_taps() * self.step_ns() + GRID_TOLERANCE_NS
    }

    /// The cadence of a nominal step: within a tenth of one of 1, 5, 10, 30 or 60 s.
    pub fn from_step_ns(step_ns: i64) -> Option<Cadence> {
        Cadence::ALL
            .into_iter()
            .find(|c| (step_ns - c.step_ns()).abs() * 10 <= c.step_ns())
    }

    /// The coefficient of tap `k` (the sample at mm:00 + k·step; 0 beyond the filter).
    pub fn coefficient(self, k: i64) -> f64 {
        let at = |table: &[f64]| {
            usize::try_from(k.unsigned_abs())
                .ok()
                .and_then(|k| table.get(k))
                .copied()
                .unwrap_or(0.0)
        };
        match self {
            Cadence::OneSecond => at(&COEFFICIENTS),
            Cadence::FiveSeconds => at(&FIVE_SECOND),
            Cadence::TenSeconds => at(&TEN_SECOND),
            Cadence::ThirtySeconds => {
                let sum = COEFFICIENTS[0] + 2.0 * COEFFICIENTS[30];
                at(&[COEFFICIENTS[0] / sum, COEFFICIENTS[30] / sum])
            }
            Cadence::OneMinute => at(&[1.0]),
        }
    }

    /// The sum of the filter's coefficients (1.0000019 for the 1-s table, 1 within the
    /// manual's rounding for the others).
    pub fn total_weight(self) -> f64 {
        let n = self.half_taps();
        (-n..=n).map(|k| self.coefficient(k)).sum()
    }

    /// As docs/reference.md and messages name it: `1 s`, `5 s`, `10 s`, `30 s`, `60 s`.
    pub fn name(self) -> String {
        format!("{} s", self.step_s())
    }
}

/// Why an element's samples cannot be filtered into one-minute values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CadenceError {
    /// The element's nominal step (the median of its steps) is none the filter takes.
    #[error(
        "samples every {} s (the median step): the one-minute filter takes an element sampled every 1, 5, 10, 30 or 60 s",
        seconds(*step_ns)
    )]
    Unfilterable {
        /// The element's index in the row.
        element: usize,
        /// Its median step (ns).
        step_ns: i64,
    },
    /// A sample further than ±0.5 s from every point of its cadence's grid.
    #[error(
        "the sample at {} is {} s from the {}-s grid (mm:00 + k·{} s): the filter takes a sample within ±0.5 s of its grid point",
        geomag_messages::time::format_iso(*t_ns),
        seconds(*distance_ns),
        cadence.step_s(),
        cadence.step_s()
    )]
    OffGrid {
        /// The element's index in the row.
        element: usize,
        /// The sample's instant.
        t_ns: i64,
        /// The element's cadence.
        cadence: Cadence,
        /// Its distance from the nearest grid point (ns).
        distance_ns: i64,
    },
}

impl CadenceError {
    /// The index of the element concerned.
    pub fn element(&self) -> usize {
        match self {
            CadenceError::Unfilterable { element, .. } | CadenceError::OffGrid { element, .. } => {
                *element
            }
        }
    }
}

/// Nanoseconds as seconds, to the millisecond, without trailing zeros.
fn seconds(ns: i64) -> String {
    let text = format!("{:.3}", ns as f64 / NANOS_PER_SECOND as f64);
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The cadence of element `c` of `values`: the median step between its finite samples, `None`
/// with fewer than two.
///
/// # Errors
/// [`CadenceError::Unfilterable`] when the median step is none the filter takes.
pub fn element_cadence<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    c: usize,
) -> Result<Option<Cadence>, CadenceError> {
    let Some(step_ns) = element_step_ns(times_ns, values, c) else {
        return Ok(None);
    };
    Cadence::from_step_ns(step_ns)
        .map(Some)
        .ok_or(CadenceError::Unfilterable {
            element: c,
            step_ns,
        })
}

/// The median step between the finite samples of element `c` (ns), `None` with fewer than
/// two.
pub fn element_step_ns<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    c: usize,
) -> Option<i64> {
    let present: Vec<i64> = times_ns
        .iter()
        .zip(values)
        .filter(|(_, v)| v[c].is_finite())
        .map(|(t, _)| *t)
        .collect();
    let mut steps: Vec<i64> = present.windows(2).map(|w| w[1] - w[0]).collect();
    geomag_messages::time::median_step_ns(&mut steps)
}

/// How a stream of samples becomes one-minute values, by the record's nominal interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// Faster than 1 Hz: each element sampled faster than 1 Hz is first reduced to 1-s values
    /// by the anti-alias filter ([`crate::second`]), then filtered as a 1-s element.
    Faster {
        /// The record's nominal interval (ns).
        interval_ns: i64,
    },
    /// 1-s samples: the Gaussian, each element at its own cadence.
    Seconds,
    /// 1-min samples: passed through.
    Minutes,
}

impl Source {
    /// The source of a record sampled every `interval_ns`: within a tenth of 1 s or of 1 min,
    /// or faster than 0.9 s; `None` for any other interval (2 s, 10 s, …), which the node does
    /// not filter.
    pub fn of(interval_ns: i64) -> Option<Source> {
        match Cadence::from_step_ns(interval_ns) {
            Some(Cadence::OneSecond) => Some(Source::Seconds),
            Some(Cadence::OneMinute) => Some(Source::Minutes),
            _ if interval_ns > 0 && interval_ns * 10 < 9 * NANOS_PER_SECOND => {
                Some(Source::Faster { interval_ns })
            }
            _ => None,
        }
    }

    /// How far from the minute the samples a value needs lie (ns): the widest column's
    /// (±50 s of the ten-second one, ±0.5 s), plus the anti-alias filter's ±8 s when faster
    /// than 1 Hz; 0.5 s for a 1-minute record.
    pub fn reach_ns(self) -> i64 {
        match self {
            Source::Seconds => Cadence::TenSeconds.reach_ns(),
            Source::Faster { .. } => Cadence::TenSeconds.reach_ns() + crate::second::HALF_WIDTH_NS,
            Source::Minutes => GRID_TOLERANCE_NS,
        }
    }
}

impl Source {
    /// How far from the minute the vector's samples lie (ns): ±45 s of the 1-s table, plus
    /// ±8 s faster than 1 Hz, ±0.5 s for a 1-minute record.
    pub fn vector_reach_ns(self) -> i64 {
        let table = HALF_WIDTH_S * NANOS_PER_SECOND;
        match self {
            Source::Seconds => table,
            Source::Faster { .. } => table + crate::second::HALF_WIDTH_NS,
            Source::Minutes => GRID_TOLERANCE_NS,
        }
    }
}

/// The one-minute value at `centre_ns` of each element of a stream's samples (those within
/// `source.reach_ns()` of it): each element at its own cadence, found among them (NaN for an
/// element at a cadence the filter does not take); an element faster than 1 Hz reduced to 1-s
/// values first; every element passed through for a 1-minute record.
pub fn stream_minute<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    centre_ns: i64,
    source: Source,
) -> [f64; N] {
    std::array::from_fn(|c| {
        if source == Source::Minutes {
            return filter_element(times_ns, values, c, Cadence::OneMinute, centre_ns);
        }
        let step = element_step_ns(times_ns, values, c);
        match (source, step) {
            (Source::Faster { interval_ns }, Some(step)) if step * 10 < 9 * NANOS_PER_SECOND => {
                let reach = HALF_WIDTH_S * NANOS_PER_SECOND;
                let column: Vec<[f64; 1]> = values.iter().map(|v| [v[c]]).collect();
                let seconds = crate::second::seconds(
                    times_ns,
                    &column,
                    interval_ns,
                    centre_ns - reach,
                    centre_ns + reach + 1,
                );
                let (times, values): (Vec<i64>, Vec<[f64; 1]>) = seconds.into_iter().unzip();
                filter_element(&times, &values, 0, Cadence::OneSecond, centre_ns)
            }
            (_, None) => filter_element(times_ns, values, c, Cadence::OneSecond, centre_ns),
            (_, Some(step)) => match Cadence::from_step_ns(step) {
                Some(cadence) => filter_element(times_ns, values, c, cadence, centre_ns),
                None => f64::NAN,
            },
        }
    })
}

/// The distance of `t_ns` from the nearest point of the cadence's grid (ns).
pub fn grid_distance_ns(t_ns: i64, cadence: Cadence) -> i64 {
    let r = t_ns.rem_euclid(cadence.step_ns());
    r.min(cadence.step_ns() - r)
}

/// Checks that every finite sample of element `c` lies within ±0.5 s of its cadence's grid.
///
/// # Errors
/// [`CadenceError::OffGrid`] naming the first that does not.
pub fn check_grid<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    c: usize,
    cadence: Cadence,
) -> Result<(), CadenceError> {
    for (t, v) in times_ns.iter().zip(values) {
        let distance_ns = grid_distance_ns(*t, cadence);
        if v[c].is_finite() && distance_ns > GRID_TOLERANCE_NS {
            return Err(CadenceError::OffGrid {
                element: c,
                t_ns: *t,
                cadence,
                distance_ns,
            });
        }
    }
    Ok(())
}

/// Each element's cadence ([`element_cadence`], `default` for an element with fewer than two
/// samples), its samples checked against its grid ([`check_grid`]).
///
/// # Errors
/// The first element whose cadence the filter does not take or with a sample off its grid.
pub fn cadences<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    default: Cadence,
) -> Result<[Cadence; N], CadenceError> {
    let mut out = [default; N];
    for (c, cadence) in out.iter_mut().enumerate() {
        *cadence = element_cadence(times_ns, values, c)?.unwrap_or(default);
        check_grid(times_ns, values, c, *cadence)?;
    }
    Ok(out)
}

/// The least fraction of the filter's weight that must be present for a value.
pub const MIN_WEIGHT_FRACTION: f64 = 0.9;

/// The coefficient of the 1-s tap `offset_s` seconds from the minute (0 outside ±45 s).
pub fn coefficient(offset_s: i64) -> f64 {
    Cadence::OneSecond.coefficient(offset_s)
}

/// The sum of the 91 coefficients (1.0000019: the table's rounding).
pub fn total_weight() -> f64 {
    Cadence::OneSecond.total_weight()
}

/// The one-minute value at `centre_ns` (a whole minute) of element `c` of `values` at
/// `times_ns` (increasing), sampled at `cadence`: NaN when its present samples carry less than
/// 90 % of the weight. A sample is the tap of the grid point it lies within ±0.5 s of (the
/// first such sample of a tap counts); one further from every grid point is no tap.
pub fn filter_element<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    c: usize,
    cadence: Cadence,
    centre_ns: i64,
) -> f64 {
    let reach = cadence.reach_ns();
    let step = cadence.step_ns();
    let from = times_ns.partition_point(|t| *t < centre_ns - reach);
    let to = times_ns.partition_point(|t| *t <= centre_ns + reach);
    let mut taken = vec![false; 2 * cadence.half_taps() as usize + 1];
    let (mut sum, mut weight) = (0.0, 0.0);
    for (t, row) in times_ns[from..to].iter().zip(&values[from..to]) {
        let offset = t - centre_ns;
        let k = (offset as f64 / step as f64).round() as i64;
        if (offset - k * step).abs() > GRID_TOLERANCE_NS
            || k.abs() > cadence.half_taps()
            || !row[c].is_finite()
        {
            continue;
        }
        let slot = (k + cadence.half_taps()) as usize;
        if std::mem::replace(&mut taken[slot], true) {
            continue;
        }
        let w = cadence.coefficient(k);
        sum += w * row[c];
        weight += w;
    }
    if weight >= MIN_WEIGHT_FRACTION * cadence.total_weight() {
        sum / weight
    } else {
        f64::NAN
    }
}

/// The one-minute value of each of the `N` elements at `centre_ns`, each at its own cadence
/// (see [`filter_element`]).
pub fn filter_at_cadences<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    cadences: [Cadence; N],
    centre_ns: i64,
) -> [f64; N] {
    std::array::from_fn(|c| filter_element(times_ns, values, c, cadences[c], centre_ns))
}

/// The one-minute value of each of the `N` elements at `centre_ns` (a whole minute) from
/// 1-s `values` at `times_ns` (increasing): NaN for an element whose present samples carry
/// less than 90 % of the weight.
pub fn filter_at<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    centre_ns: i64,
) -> [f64; N] {
    filter_at_cadences(times_ns, values, [Cadence::OneSecond; N], centre_ns)
}

/// Every minute from the one at or after `from_ns` to the last before `to_ns`, with its values,
/// each element at its own cadence (see [`filter_element`]): `(minute, values)`.
pub fn minutes_at_cadences<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    cadences: [Cadence; N],
    from_ns: i64,
    to_ns: i64,
) -> Vec<(i64, [f64; N])> {
    let first =
        from_ns.div_euclid(NANOS_PER_MINUTE) + i64::from(from_ns.rem_euclid(NANOS_PER_MINUTE) != 0);
    let mut out = Vec::new();
    let mut minute = first * NANOS_PER_MINUTE;
    while minute < to_ns {
        out.push((
            minute,
            filter_at_cadences(times_ns, values, cadences, minute),
        ));
        minute += NANOS_PER_MINUTE;
    }
    out
}

/// Every minute from the one at or after `from_ns` to the last before `to_ns` of a 1-s record
/// (see [`filter_at`]): `(minute, values)`.
pub fn minutes<const N: usize>(
    times_ns: &[i64],
    values: &[[f64; N]],
    from_ns: i64,
    to_ns: i64,
) -> Vec<(i64, [f64; N])> {
    minutes_at_cadences(times_ns, values, [Cadence::OneSecond; N], from_ns, to_ns)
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

    /// The manual's five- and ten-second columns as the shared CSV holds them.
    fn shared_columns() -> Vec<(i64, Option<f64>, Option<f64>)> {
        let path = format!(
            "{}/../../../shared/data/intermagnet/gaussian-1min-from-5s-10s.csv",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).unwrap();
        text.lines()
            .filter(|l| !l.starts_with('#') && !l.starts_with("offset"))
            .map(|l| {
                let fields: Vec<&str> = l.split(',').collect();
                let value = |f: &str| (!f.is_empty()).then(|| f.parse::<f64>().unwrap());
                (
                    fields[0].parse().unwrap(),
                    value(fields[1]),
                    value(fields[2]),
                )
            })
            .collect()
    }

    #[test]
    fn the_five_and_ten_second_columns_are_the_manuals() {
        let rows = shared_columns();
        let mut five = 0;
        let mut ten = 0;
        for (offset, f, t) in rows {
            if let Some(f) = f {
                assert_eq!(offset % 5, 0);
                assert_eq!(Cadence::FiveSeconds.coefficient(offset / 5), f, "{offset}");
                assert_eq!(Cadence::FiveSeconds.coefficient(-offset / 5), f, "{offset}");
                five += 1;
            }
            if let Some(t) = t {
                assert_eq!(offset % 10, 0);
                assert_eq!(Cadence::TenSeconds.coefficient(offset / 10), t, "{offset}");
                assert_eq!(Cadence::TenSeconds.coefficient(-offset / 10), t, "{offset}");
                ten += 1;
            }
        }
        assert_eq!((five, ten), (FIVE_SECOND.len(), TEN_SECOND.len()));
        assert_eq!(Cadence::FiveSeconds.coefficient(10), 0.0);
        assert_eq!(Cadence::TenSeconds.coefficient(6), 0.0);
        for cadence in [Cadence::FiveSeconds, Cadence::TenSeconds] {
            let total = cadence.total_weight();
            assert!((total - 1.0).abs() < 5e-7, "{cadence:?}: {total}");
        }
        // The same Gaussian: each column's ratios are the 1-s table's at the same offsets.
        for k in 1..=9 {
            let ratio = FIVE_SECOND[k] / FIVE_SECOND[0];
            let one = COEFFICIENTS[5 * k] / COEFFICIENTS[0];
            assert!((ratio - one).abs() < 2e-4, "{k}: {ratio} {one}");
        }
    }

    #[test]
    fn thirty_seconds_is_the_gaussian_at_0_and_30_s_renormalised() {
        let c = Cadence::ThirtySeconds;
        let sum = 0.0251958 + 2.0 * 0.0042496;
        assert!((c.coefficient(0) - 0.0251958 / sum).abs() < 1e-15);
        assert!((c.coefficient(1) - 0.0042496 / sum).abs() < 1e-15);
        assert_eq!(c.coefficient(-1), c.coefficient(1));
        assert_eq!(c.coefficient(2), 0.0);
        assert!((c.total_weight() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn cadences_are_told_from_the_median_step() {
        let s = NANOS_PER_SECOND;
        let times: Vec<i64> = (0..600).map(|k| MINUTE + k * s).collect();
        let every = |n: i64| -> Vec<[f64; 2]> {
            (0..600)
                .map(|k| [1.0, if k % n == 0 { 2.0 } else { f64::NAN }])
                .collect()
        };
        for (n, cadence) in [
            (1, Cadence::OneSecond),
            (5, Cadence::FiveSeconds),
            (10, Cadence::TenSeconds),
            (30, Cadence::ThirtySeconds),
            (60, Cadence::OneMinute),
        ] {
            let got = cadences(&times, &every(n), Cadence::OneSecond).unwrap();
            assert_eq!(got, [Cadence::OneSecond, cadence], "{n}");
        }
        let err = cadences(&times, &every(7), Cadence::OneSecond).unwrap_err();
        assert_eq!(
            err,
            CadenceError::Unfilterable {
                element: 1,
                step_ns: 7 * s
            }
        );
        assert!(err.to_string().contains("every 7 s"), "{err}");
        // One sample or none: the default.
        let lone: Vec<[f64; 2]> = (0..600)
            .map(|k| [1.0, if k == 60 { 2.0 } else { f64::NAN }])
            .collect();
        assert_eq!(
            cadences(&times, &lone, Cadence::OneMinute).unwrap(),
            [Cadence::OneSecond, Cadence::OneMinute]
        );
    }

    #[test]
    fn samples_within_half_a_second_of_the_grid_are_taps_others_refused() {
        let s = NANOS_PER_SECOND;
        // F every 5 s, each 0.4 s late, but one 0.7 s early.
        let times: Vec<i64> = (-20..=20)
            .map(|k| MINUTE + k * 5 * s + 4 * s / 10)
            .collect();
        let values: Vec<[f64; 1]> = times.iter().map(|_| [3.0]).collect();
        check_grid(&times, &values, 0, Cadence::FiveSeconds).unwrap();
        let v = filter_element(&times, &values, 0, Cadence::FiveSeconds, MINUTE);
        assert!((v - 3.0).abs() < 1e-12, "{v}");
        let mut off = times.clone();
        off[20] = MINUTE - 7 * s / 10;
        let err = check_grid(&off, &values, 0, Cadence::FiveSeconds).unwrap_err();
        assert_eq!(
            err,
            CadenceError::OffGrid {
                element: 0,
                t_ns: MINUTE - 7 * s / 10,
                cadence: Cadence::FiveSeconds,
                distance_ns: 7 * s / 10
            }
        );
        let text = err.to_string();
        assert!(
            text.contains("0.7 s from the 5-s grid") && text.contains("00:09:59.3Z"),
            "{text}"
        );
        // A missing sample off the grid is no sample.
        let mut values = values;
        values[20] = [f64::NAN];
        check_grid(&off, &values, 0, Cadence::FiveSeconds).unwrap();
    }

    /// F every 5 s (and 10 s) in a 1-s record: the manual's column applied by hand.
    #[test]
    fn a_scalar_every_5_or_10_s_is_filtered_with_its_column() {
        let s = NANOS_PER_SECOND;
        let times = seconds(MINUTE, 120);
        let f = |t: i64| 48_000.0 + 0.01 * ((t - MINUTE) / s) as f64 + ((t / s) as f64).sin();
        for (n, cadence, table) in [
            (5, Cadence::FiveSeconds, &FIVE_SECOND[..]),
            (10, Cadence::TenSeconds, &TEN_SECOND[..]),
        ] {
            let values: Vec<[f64; 2]> = times
                .iter()
                .map(|t| {
                    let on = ((t - MINUTE) / s) % n == 0;
                    [1.0, if on { f(*t) } else { f64::NAN }]
                })
                .collect();
            let found = cadences(&times, &values, Cadence::OneSecond).unwrap();
            assert_eq!(found, [Cadence::OneSecond, cadence]);
            let [x, v] = filter_at_cadences(&times, &values, found, MINUTE);
            let half = table.len() as i64 - 1;
            let (mut sum, mut weight) = (0.0, 0.0);
            for k in -half..=half {
                let w = table[k.unsigned_abs() as usize];
                sum += w * f(MINUTE + k * n * s);
                weight += w;
            }
            assert!((v - sum / weight).abs() < 1e-9, "{n} s: {v}");
            assert!((x - 1.0).abs() < 1e-12);
            // With the 1-s table instead, the scalar carries a fifth (a tenth) of the weight.
            assert!(filter_at(&times, &values, MINUTE)[1].is_nan());
        }
    }

    #[test]
    fn a_scalar_every_minute_passes_through() {
        let s = NANOS_PER_SECOND;
        let times: Vec<i64> = (-3..=3).map(|k| MINUTE + k * 60 * s).collect();
        let values: Vec<[f64; 1]> = (-3..=3).map(|k| [48_000.0 + f64::from(k)]).collect();
        let out = minutes_at_cadences(
            &times,
            &values,
            [Cadence::OneMinute],
            MINUTE - 3 * NANOS_PER_MINUTE,
            MINUTE + 4 * NANOS_PER_MINUTE,
        );
        let got: Vec<f64> = out.iter().map(|(_, v)| v[0]).collect();
        assert_eq!(got, values.iter().map(|v| v[0]).collect::<Vec<_>>());
        // A missing minute stays missing: nothing is borrowed from its neighbours.
        let mut holed = values.clone();
        holed[3] = [f64::NAN];
        assert!(filter_at_cadences(&times, &holed, [Cadence::OneMinute], MINUTE)[0].is_nan());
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
