//! IAGA-2002: fixed 70-column lines. Header lines have a space in column 1, the label from
//! column 2, the value from column 25 and `|` in column 70; comment lines start ` #`; the
//! column header starts `DATE`; data lines are `YYYY-MM-DD hh:mm:ss.sss DDD` and four values.
//! 99999.00 marks a missing value and 88888.00 one not recorded; both read as NaN.
//!
//! The reader accepts LF and CRLF, keys and the column header in any case, free-text
//! `Digital Sampling`, any `Data Type`, trailing spaces, and records as loggers write them: a
//! duplicated time keeps its first row, a row back in time is dropped, and a leap second
//! (`23:59:60` on 30 June or 31 December, with that day's DOY) is dropped, and so is a last
//! line cut short, each listed in [`IagaFile::skipped`]. The fourth element is read by its letter ([`ScalarColumn`]).
//!
//! # Layout
//! - `read.rs`: the reader ([`IagaFile`]) and how columns become U, V, W and F;
//! - `tail.rs`: a growing file read as its logger writes it ([`Tail`]);
//! - `write.rs`: the writer ([`IagaHeader`], [`write()`]);
//! - `days.rs`: UTC days, their regular grid, file names and interval texts.

mod days;
mod read;
mod tail;
mod write;

pub use days::*;
pub use read::*;
pub use tail::*;
pub use write::*;

/// Value written for a missing sample.
pub const MISSING: f64 = 99999.0;
/// Value written for a component that is not recorded (typically F).
pub const NOT_RECORDED: f64 = 88888.0;

/// The header keys every file must carry, in their usual order.
pub const MANDATORY_KEYS: [&str; 12] = [
    "Format",
    "Source of Data",
    "Station Name",
    "IAGA Code",
    "Geodetic Latitude",
    "Geodetic Longitude",
    "Elevation",
    "Reported",
    "Sensor Orientation",
    "Digital Sampling",
    "Data Interval Type",
    "Data Type",
];

#[cfg(test)]
mod tests {
    use super::write::{ascii, day_of_year, value_10_2, VALUE_FIELD};
    use super::*;
    use geomag_messages::time::{self, Civil, NANOS_PER_DAY};
    use std::fmt::Write as _;

    #[test]
    fn a_tail_publishes_complete_lines_only() {
        let text = std::fs::read_to_string(format!(
            "{}/../../../shared/data/magpy/example5.sec",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap();
        let whole = IagaFile::parse(&text).unwrap();
        let (expected, _) = whole.to_variometer_samples();
        // Fed in odd-sized pieces, a line cut anywhere: the same samples, none half.
        let mut tail = Tail::new();
        let mut got = Vec::new();
        for piece in text.as_bytes()[..200_000].chunks(997) {
            let (samples, errors) = tail.push(piece).unwrap();
            assert!(errors.is_empty());
            got.extend(samples);
        }
        let n = got.len();
        assert!(n > 100);
        for (a, b) in got.iter().zip(&expected[..n]) {
            assert_eq!(a.t_ns, b.t_ns);
            assert_eq!(a.uvw.map(f64::to_bits), b.uvw.map(f64::to_bits));
        }
        assert_eq!(tail.station(), Some("WIC"));
        // The rest of a cut line completes it.
        let at = 200_000 + text[200_000..].find('\n').unwrap() + 1;
        let (samples, _) = tail.push(&text.as_bytes()[200_000..at]).unwrap();
        assert_eq!(samples.len(), 1);
        assert_eq!(samples[0].t_ns, expected[n].t_ns);
    }

    /// The data-line writer as it was before the fast paths: the reference the output must
    /// equal byte for byte.
    fn reference_write_data_line(out: &mut String, t_ns: i64, row: &[f64; 4], fills: &[f64; 4]) {
        let c = Civil::from_nanos(t_ns);
        let millis = c.nanos / 1_000_000;
        let _ = write!(
            out,
            "{:04}-{:02}-{:02} {:02}:{:02}:{:02}.{:03} {:03}   ",
            c.year,
            c.month,
            c.day,
            c.hour,
            c.minute,
            c.second,
            millis,
            time::day_of_year(c.year, c.month, c.day)
        );
        for (v, fill) in row.iter().zip(fills) {
            let v = if v.is_finite() { *v } else { *fill };
            let _ = write!(out, "{v:10.2}");
        }
        out.push('\n');
    }

    /// Deterministic pseudo-random numbers (xorshift64*).
    struct XorShift(u64);

    impl XorShift {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }

        /// Uniform in [0, 1).
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// The fast path's text for `v`, if it takes `v`.
    fn fast(v: f64) -> Option<String> {
        let mut field = [0u8; VALUE_FIELD];
        value_10_2(&mut field, v).map(|n| ascii(&field[..n]).to_string())
    }

    /// Checks the fast path against `{:10.2}`; whether it took `v`.
    fn check_value(v: f64) -> bool {
        let fast = fast(v);
        if let Some(text) = &fast {
            assert_eq!(*text, format!("{v:10.2}"), "{v:e} ({:#018x})", v.to_bits());
        }
        fast.is_some()
    }

    /// Checks a whole line with `v` in it against the reference, and the fast path.
    fn check_line(v: f64) -> bool {
        let row = [v, -v, 1.0, v];
        let (mut ours, mut theirs) = (String::new(), String::new());
        write_data_line(&mut ours, 1_600_000_000_000_000_000, &row, &[MISSING; 4]);
        reference_write_data_line(&mut theirs, 1_600_000_000_000_000_000, &row, &[MISSING; 4]);
        assert_eq!(ours, theirs, "{v:e}");
        check_value(v)
    }

    /// [`check_line`] for one value in 16, [`check_value`] for the others.
    fn check(i: usize, v: f64) -> bool {
        if i.is_multiple_of(16) {
            check_line(v)
        } else {
            check_value(v)
        }
    }

    #[test]
    fn values_match_the_fmt_machinery() {
        let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
        let mut fast_taken = 0;
        let count = 400_000;
        for i in 0..count {
            // Magnitudes 1e-4 to 1e12, log-uniform, both signs.
            let v = 10f64.powf(-4.0 + 16.0 * rng.unit());
            let v = if i % 2 == 0 { v } else { -v };
            if check(i, v) {
                fast_taken += 1;
            }
        }
        // Near-ties are rare: nearly every value takes the fast path.
        assert!(fast_taken > count * 99 / 100, "{fast_taken} of {count}");

        // Values with two decimals as files carry them (and their neighbours in binary), which
        // are never ties but sit close to the half-cent boundaries when computed.
        for i in 0..200_000 {
            let cents = (rng.next() % 20_000_000) as i64 - 10_000_000;
            let v = cents as f64 / 100.0;
            assert!(check(i, v), "{v} should take the fast path");
            check(i + 1, f64::from_bits(v.to_bits() + 1));
            check(i + 2, f64::from_bits(v.to_bits().wrapping_sub(1)));
            // Half-cents: v ± 0.005, most of them not exact ties in binary.
            let half = (2 * cents + if i % 2 == 0 { 1 } else { -1 }) as f64 / 200.0;
            check(i + 3, half);
            check(i + 4, f64::from_bits(half.to_bits() + 1));
            check(i + 5, f64::from_bits(half.to_bits().wrapping_sub(1)));
        }

        // Random bit patterns: every exponent, subnormals, NaNs and infinities (a line writes
        // the fill for those; the fast path must refuse them).
        for i in 0..200_000 {
            check(i, f64::from_bits(rng.next()));
        }
    }

    #[test]
    fn edge_values_match_the_fmt_machinery() {
        let edges = [
            0.125,
            0.375,
            0.625,
            0.875,
            2.675,
            1.005,
            1.015,
            1.025,
            0.005,
            0.015,
            0.045,
            -0.005,
            -0.004,
            -0.001,
            -0.0,
            0.0,
            0.5,
            1.5,
            2.5,
            -2.5,
            99999.0,
            88888.0,
            99998.995,
            9999999.99,
            9999999.995,
            -999999.995,
            10000000.0,
            12345678.9,
            -1234567.891,
            999_999_999_999.99,
            999_999_999_999.995,
            1e12,
            -1e12,
            f64::from_bits(1e12f64.to_bits() - 1),
            -f64::from_bits(1e12f64.to_bits() - 1),
            f64::from_bits(1e11f64.to_bits() - 1),
            -f64::from_bits(1e11f64.to_bits() - 1),
            1e15 + 0.5,
            4503599627370495.5,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324,
            -5e-324,
            1e-310,
            f64::EPSILON,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for v in edges {
            check_line(v);
        }
        // What the fast path says on the cases the formatting is subtle about.
        assert_eq!(fast(-0.0).as_deref(), Some("     -0.00"));
        assert_eq!(fast(-0.004).as_deref(), Some("     -0.00"));
        assert_eq!(fast(-5e-324).as_deref(), Some("     -0.00"));
        // -0.005 is a little beyond -0.005 in binary and `{:.2}` gives -0.01, but |v|·100
        // rounds to exactly 0.5: `write!` has to decide.
        assert_eq!(format!("{:10.2}", -0.005), "     -0.01");
        assert_eq!(fast(-0.005), None);
        assert_eq!(fast(12345678.9).as_deref(), Some("12345678.90"));
        assert_eq!(fast(-1234567.891).as_deref(), Some("-1234567.89"));
        assert_eq!(fast(99999.0).as_deref(), Some("  99999.00"));
        // The widest: just below the bound, |v|·100 rounds up to 10¹⁴.
        let below = -f64::from_bits(1e12f64.to_bits() - 1);
        assert_eq!(fast(below).as_deref(), Some("-1000000000000.00"));
        // Exact ties (odd multiples of 1/8) and near-ties go to `write!`, which rounds ties to
        // even: 0.125 gives 0.12, 0.375 gives 0.38.
        for tie in [0.125, 0.375, -0.625, 2.675, 1.005, 9999999.995] {
            assert_eq!(fast(tie), None, "{tie}");
        }
        assert_eq!(format!("{:10.2}", 0.125), "      0.12");
        assert_eq!(format!("{:10.2}", 0.375), "      0.38");
        for big in [1e12, f64::MAX, f64::NAN, f64::INFINITY] {
            assert_eq!(fast(big), None, "{big}");
        }
    }

    #[test]
    fn fills_replace_non_finite_values_as_before() {
        let fills = [MISSING, NOT_RECORDED, f64::NAN, f64::INFINITY];
        for row in [
            [f64::NAN; 4],
            [f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 1.0],
            [21027.32, 16.56, 43859.29, f64::NAN],
        ] {
            let (mut ours, mut theirs) = (String::new(), String::new());
            write_data_line(&mut ours, 0, &row, &fills);
            reference_write_data_line(&mut theirs, 0, &row, &fills);
            assert_eq!(ours, theirs);
        }
    }

    #[test]
    fn date_and_time_match_the_fmt_machinery() {
        let row = [21027.32, 16.56, 43859.29, 88888.0];
        let check = |t_ns: i64| {
            let (mut ours, mut theirs) = (String::new(), String::new());
            write_data_line(&mut ours, t_ns, &row, &[MISSING; 4]);
            reference_write_data_line(&mut theirs, t_ns, &row, &[MISSING; 4]);
            assert_eq!(ours, theirs, "{t_ns}");
        };
        // Every whole day that i64 nanoseconds reach (1677-09-22 to 2262-04-10: leap years,
        // 1700, 1800, 1900, 2100, 2200 not leap, 2000 leap, day 366, before and after 1970),
        // at its first and last nanosecond and a pseudo-random time of day with millisecond
        // and sub-millisecond fractions.
        let mut rng = XorShift(12345);
        let first = i64::MIN.div_euclid(NANOS_PER_DAY) + 1;
        let last = i64::MAX.div_euclid(NANOS_PER_DAY) - 1;
        assert_eq!(Civil::from_nanos(first * NANOS_PER_DAY).year, 1677);
        assert_eq!(Civil::from_nanos(last * NANOS_PER_DAY).year, 2262);
        for day in first..=last {
            let start = day * NANOS_PER_DAY;
            check(start);
            check(start + NANOS_PER_DAY - 1);
            check(start + (rng.next() % NANOS_PER_DAY as u64) as i64);
        }
        let last_of_2020 = time::days_from_civil(2020, 12, 31) * NANOS_PER_DAY;
        let mut line = String::new();
        write_data_line(&mut line, last_of_2020 + 1_500_000, &row, &[MISSING; 4]);
        assert!(line.starts_with("2020-12-31 00:00:00.001 366   "), "{line}");
        // Instants over the whole range, and its ends.
        for _ in 0..200_000 {
            check(rng.next() as i64);
        }
        for t_ns in [i64::MIN, i64::MAX, -1, 0, 1, -NANOS_PER_DAY] {
            check(t_ns);
        }
        // Day of year against the calendar's own, over years i64 nanoseconds do not reach too.
        for year in -401..10_001 {
            let february = if time::is_leap_year(year) { 29 } else { 28 };
            let lengths = [31, february, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31];
            for (month, length) in (1..=12).zip(lengths) {
                for day in 1..=length {
                    let c = Civil {
                        year,
                        month,
                        day,
                        hour: 0,
                        minute: 0,
                        second: 0,
                        nanos: 0,
                    };
                    assert_eq!(
                        day_of_year(&c),
                        time::day_of_year(year, month, day),
                        "{c:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_shared_1hz_day_is_written_as_before() {
        let path = format!(
            "{}/../../../shared/data/magpy/example5.sec",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let file = IagaFile::parse(&text).unwrap();
        assert_eq!(file.times_ns.len(), 86_400);
        let header = file.header.clone();
        for fills in [[MISSING; 4], [MISSING, MISSING, MISSING, NOT_RECORDED]] {
            let written = write(&header, &file.times_ns, &file.values, fills);
            let mut expected = write(&header, &[], &[], fills);
            for (t_ns, row) in file.times_ns.iter().zip(&file.values) {
                reference_write_data_line(&mut expected, *t_ns, row, &fills);
            }
            assert!(
                written == expected,
                "the written day differs from the reference"
            );
        }
        // And the values a correction computes: the day's rows scaled and shifted.
        let mut ours = String::new();
        let mut theirs = String::new();
        for (t_ns, row) in file.times_ns.iter().zip(&file.values) {
            let computed = row.map(|v| v * 1.000_137 - 17.372_905_1);
            write_data_line(&mut ours, *t_ns, &computed, &[MISSING; 4]);
            reference_write_data_line(&mut theirs, *t_ns, &computed, &[MISSING; 4]);
        }
        assert!(ours == theirs, "computed values are written differently");
    }
}
