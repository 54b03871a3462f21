//! Time as carried by every message: `i64` nanoseconds since the Unix epoch, UTC, the instant
//! the value describes. Leap seconds are not counted (POSIX time), as in IAGA-2002 practice.
//!
//! Formatting and the civil (year … second) split are jiff's; parsing is written here: it is
//! faster than jiff's on the readers' hot path (86 400 rows a day; `cargo bench -p
//! geomag-messages --bench time`, BENCHMARKS.md), takes the shapes real files carry (a space for
//! `T`, no `Z`) and tells a leap second apart, which jiff folds into second 59.

use jiff::tz::Offset;
use jiff::Timestamp;
use std::fmt;

/// Nanoseconds in one second.
pub const NANOS_PER_SECOND: i64 = 1_000_000_000;
/// Nanoseconds in one minute.
pub const NANOS_PER_MINUTE: i64 = 60 * NANOS_PER_SECOND;
/// Nanoseconds in one hour.
pub const NANOS_PER_HOUR: i64 = 60 * NANOS_PER_MINUTE;
/// Nanoseconds in one day.
pub const NANOS_PER_DAY: i64 = 24 * NANOS_PER_HOUR;

/// Why a time string could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TimeParseError {
    /// The text does not have the shape `YYYY-MM-DD[T ]hh:mm:ss[.fff][Z]`.
    #[error("expected an ISO-8601 UTC time like 2025-06-01T12:00:00Z, got {0:?}")]
    Shape(String),
    /// A field is out of range (month 13, hour 25, …).
    #[error("{field} out of range in {text:?}")]
    Range {
        /// The field that is out of range.
        field: &'static str,
        /// The text that was read.
        text: String,
    },
    /// A leap second (`23:59:60` on 30 June or 31 December): it has no instant on POSIX time.
    #[error("{0:?} is a leap second, which has no instant on POSIX time")]
    LeapSecond(String),
}

/// What an ISO-8601 text names: an instant, or a leap second (which POSIX time skips).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reading {
    /// Nanoseconds since the epoch.
    Instant(i64),
    /// `23:59:60` (any fraction) on 30 June or 31 December.
    LeapSecond,
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's `days_from_civil`).
pub fn days_from_civil(year: i64, month: u32, day: u32) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let m = month as i64;
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + day as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Whether `year` is a Gregorian leap year.
pub fn is_leap_year(year: i64) -> bool {
    (year % 4 == 0 && year % 100 != 0) || year % 400 == 0
}

/// Day of the year, 1-based, of a date.
pub fn day_of_year(year: i64, month: u32, day: u32) -> u32 {
    (days_from_civil(year, month, day) - days_from_civil(year, 1, 1) + 1) as u32
}

/// Broken-down UTC time of an instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Civil {
    /// Year.
    pub year: i64,
    /// Month, 1–12.
    pub month: u32,
    /// Day of month, 1–31.
    pub day: u32,
    /// Hour, 0–23.
    pub hour: u32,
    /// Minute, 0–59.
    pub minute: u32,
    /// Second, 0–59.
    pub second: u32,
    /// Nanoseconds within the second.
    pub nanos: u32,
}

impl Civil {
    /// The broken-down UTC time of `t_ns`.
    pub fn from_nanos(t_ns: i64) -> Civil {
        let t = Offset::UTC.to_datetime(timestamp(t_ns));
        Civil {
            year: i64::from(t.year()),
            month: t.month() as u32,
            day: t.day() as u32,
            hour: t.hour() as u32,
            minute: t.minute() as u32,
            second: t.second() as u32,
            nanos: t.subsec_nanosecond() as u32,
        }
    }
}

/// `t_ns` as a jiff timestamp.
fn timestamp(t_ns: i64) -> Timestamp {
    // jiff spans the years -9999 to 9999; i64 nanoseconds, 1677 to 2262.
    Timestamp::from_nanosecond(i128::from(t_ns)).expect("i64 nanoseconds lie in jiff's range")
}

/// Formats nanoseconds since the epoch as ISO-8601 UTC: `2020-08-01T00:11:13Z`, with as many
/// fractional digits as needed (up to 9) to be exact.
pub fn format_iso(t_ns: i64) -> String {
    Iso(t_ns).to_string()
}

/// Display adapter writing an instant as ISO-8601 UTC (see [`format_iso`]).
#[derive(Debug, Clone, Copy)]
pub struct Iso(pub i64);

impl fmt::Display for Iso {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // jiff writes the fraction only when there is one, trailing zeros trimmed.
        fmt::Display::fmt(&timestamp(self.0), f)
    }
}

fn digits(bytes: &[u8], field: &'static str, text: &str) -> Result<u32, TimeParseError> {
    let mut value = 0u32;
    for &b in bytes {
        if !b.is_ascii_digit() {
            return Err(TimeParseError::Shape(text.to_string()));
        }
        value = value * 10 + u32::from(b - b'0');
    }
    if bytes.is_empty() {
        return Err(TimeParseError::Range {
            field,
            text: text.to_string(),
        });
    }
    Ok(value)
}

/// The nominal interval of a record from its steps (successive differences of its instants):
/// their median, the upper middle one for an even count, or `None` without steps. The median,
/// not the minimum: one duplicated or resynchronised sample does not shrink it. Reorders
/// `steps`.
pub fn median_step_ns(steps: &mut [i64]) -> Option<i64> {
    if steps.is_empty() {
        return None;
    }
    let middle = steps.len() / 2;
    Some(*steps.select_nth_unstable(middle).1)
}

/// Parses an ISO-8601 UTC instant: `YYYY-MM-DD`, then `T` or a space, `hh:mm`, optional `:ss`
/// and fraction (up to nanoseconds), optional `Z` or `+00:00`.
///
/// # Errors
/// [`TimeParseError`] for any other shape, an out-of-range field, or a leap second (see
/// [`parse_reading`] to read those).
pub fn parse_iso(text: &str) -> Result<i64, TimeParseError> {
    match parse_reading(text)? {
        Reading::Instant(t_ns) => Ok(t_ns),
        Reading::LeapSecond => Err(TimeParseError::LeapSecond(text.trim().to_string())),
    }
}

/// Parses an ISO-8601 UTC text as [`parse_iso`] does, telling a leap second apart: second 60
/// is a leap second at `23:59:60` on 30 June and 31 December (the days IERS inserts them, any
/// year) and out of range anywhere else.
///
/// # Errors
/// [`TimeParseError`] for another shape or an out-of-range field.
pub fn parse_reading(text: &str) -> Result<Reading, TimeParseError> {
    let shape = || TimeParseError::Shape(text.to_string());
    let s = text.trim();
    let s = s
        .strip_suffix('Z')
        .or_else(|| s.strip_suffix("+00:00"))
        .unwrap_or(s);
    let b = s.as_bytes();
    if b.len() < 16 || b[4] != b'-' || b[7] != b'-' || !(b[10] == b'T' || b[10] == b' ') {
        return Err(shape());
    }
    if b[13] != b':' {
        return Err(shape());
    }
    let year = digits(&b[0..4], "year", text)? as i64;
    let month = digits(&b[5..7], "month", text)?;
    let day = digits(&b[8..10], "day", text)?;
    let hour = digits(&b[11..13], "hour", text)?;
    let minute = digits(&b[14..16], "minute", text)?;
    let (second, nanos) = if b.len() == 16 {
        (0, 0)
    } else {
        if b[16] != b':' || b.len() < 19 {
            return Err(shape());
        }
        let second = digits(&b[17..19], "second", text)?;
        let nanos = if b.len() == 19 {
            0
        } else {
            if b[19] != b'.' || b.len() > 29 {
                return Err(shape());
            }
            let frac = &b[20..];
            let value = digits(frac, "fraction", text)?;
            value * 10u32.pow(9 - frac.len() as u32)
        };
        (second, nanos)
    };
    let range = |field| TimeParseError::Range {
        field,
        text: text.to_string(),
    };
    if !(1..=12).contains(&month) {
        return Err(range("month"));
    }
    let month_days = [
        31,
        28 + u32::from(is_leap_year(year)),
        31,
        30,
        31,
        30,
        31,
        31,
        30,
        31,
        30,
        31,
    ];
    if day == 0 || day > month_days[month as usize - 1] {
        return Err(range("day"));
    }
    if hour > 23 {
        return Err(range("hour"));
    }
    if minute > 59 {
        return Err(range("minute"));
    }
    if second == 60 {
        let end_of_half_year = (month, day) == (6, 30) || (month, day) == (12, 31);
        if end_of_half_year && hour == 23 && minute == 59 {
            return Ok(Reading::LeapSecond);
        }
        return Err(range("second"));
    }
    if second > 60 {
        return Err(range("second"));
    }
    let days = days_from_civil(year, month, day);
    let secs = days * 86_400 + i64::from(hour) * 3600 + i64::from(minute) * 60 + i64::from(second);
    // i64 nanoseconds hold 1677-09-21 to 2262-04-11: a year beyond is out of range, not an
    // overflow.
    let t_ns = i128::from(secs) * i128::from(NANOS_PER_SECOND) + i128::from(nanos);
    i64::try_from(t_ns)
        .map(Reading::Instant)
        .map_err(|_| range("year"))
}

/// Why a duration string could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("expected a duration like 90s, 15m, 36h or 4d, got {0:?}")]
pub struct DurationParseError(pub String);

/// Parses a duration `<number><unit>` with unit `ms`, `s`, `m`, `h` or `d` into nanoseconds.
///
/// # Errors
/// [`DurationParseError`] when the text has another shape or the number is negative.
pub fn parse_duration(text: &str) -> Result<i64, DurationParseError> {
    let err = || DurationParseError(text.to_string());
    let s = text.trim();
    let split = s
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .ok_or_else(err)?;
    let (number, unit) = s.split_at(split);
    let value: f64 = number.parse().map_err(|_| err())?;
    let scale = match unit {
        "ms" => 1e6,
        "s" => 1e9,
        "m" | "min" => 6e10,
        "h" => 3.6e12,
        "d" => 8.64e13,
        _ => return Err(err()),
    };
    let ns = value * scale;
    if !ns.is_finite() || ns < 0.0 || ns > i64::MAX as f64 {
        return Err(err());
    }
    Ok(ns.round() as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_round_trip_over_the_years_i64_nanoseconds_hold() {
        for days in (days_from_civil(1678, 1, 1)..days_from_civil(2262, 1, 1)).step_by(7) {
            let c = Civil::from_nanos(days * NANOS_PER_DAY);
            assert_eq!(days_from_civil(c.year, c.month, c.day), days);
        }
    }

    #[test]
    fn parses_and_formats_iso_instants() {
        let t = parse_iso("2020-08-01T00:11:13Z").unwrap();
        assert_eq!(t, 1_596_240_673 * NANOS_PER_SECOND);
        assert_eq!(format_iso(t), "2020-08-01T00:11:13Z");
        let t = parse_iso("2020-08-01 00:11:13.250").unwrap();
        assert_eq!(format_iso(t), "2020-08-01T00:11:13.25Z");
        assert_eq!(
            parse_iso("1969-12-31T23:59:59.5Z").unwrap(),
            -NANOS_PER_SECOND / 2
        );
    }

    #[test]
    fn formats_fractions_trimmed_and_instants_before_the_epoch() {
        for (t, text) in [
            (1_748_736_662_609_947_087, "2025-06-01T00:11:02.609947087Z"),
            (1_748_736_669_561_677_560, "2025-06-01T00:11:09.56167756Z"),
            (1_748_736_669_500_000_000, "2025-06-01T00:11:09.5Z"),
            (-1, "1969-12-31T23:59:59.999999999Z"),
            (-NANOS_PER_DAY, "1969-12-31T00:00:00Z"),
            (i64::MIN, "1677-09-21T00:12:43.145224192Z"),
            (i64::MAX, "2262-04-11T23:47:16.854775807Z"),
            (951_782_400 * NANOS_PER_SECOND, "2000-02-29T00:00:00Z"),
        ] {
            assert_eq!(format_iso(t), text);
            assert_eq!(parse_iso(text).unwrap(), t, "{text}");
        }
        for beyond in [
            "1677-09-21T00:12:43.145224191Z",
            "2262-04-11T23:47:16.854775808Z",
            "1600-01-01T00:00:00Z",
        ] {
            assert!(
                matches!(
                    parse_iso(beyond),
                    Err(TimeParseError::Range { field: "year", .. })
                ),
                "{beyond}"
            );
        }
    }

    #[test]
    fn tells_leap_seconds_apart() {
        for leap in [
            "2016-12-31T23:59:60Z",
            "2005-12-31 23:59:60.000",
            "2015-06-30T23:59:60.5Z",
        ] {
            assert_eq!(parse_reading(leap), Ok(Reading::LeapSecond), "{leap}");
            assert!(matches!(
                parse_iso(leap),
                Err(TimeParseError::LeapSecond(_))
            ));
        }
        for not_leap in [
            "2016-12-30T23:59:60Z",
            "2016-12-31T22:59:60Z",
            "2016-12-31T23:58:60Z",
        ] {
            assert!(
                matches!(
                    parse_reading(not_leap),
                    Err(TimeParseError::Range {
                        field: "second",
                        ..
                    })
                ),
                "{not_leap}"
            );
        }
    }

    #[test]
    fn rejects_malformed_instants() {
        for bad in [
            "",
            "2020-08-01",
            "2020-13-01T00:00:00Z",
            "2021-02-29T00:00:00Z",
            "2020-08-01T24:00:00Z",
            "2020-08-01T00:00:0xZ",
            "yesterday",
        ] {
            assert!(parse_iso(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn parses_durations() {
        assert_eq!(parse_duration("90s").unwrap(), 90 * NANOS_PER_SECOND);
        assert_eq!(parse_duration("15m").unwrap(), 15 * NANOS_PER_MINUTE);
        assert_eq!(parse_duration("36h").unwrap(), 36 * NANOS_PER_HOUR);
        assert_eq!(parse_duration("4d").unwrap(), 4 * NANOS_PER_DAY);
        assert!(parse_duration("4").is_err());
        assert!(parse_duration("-4d").is_err());
        assert!(parse_duration("4y").is_err());
    }
}
