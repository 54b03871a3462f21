//! Typed flag values, parsed by clap (through `FromStr`) so that a bad value is refused with
//! the flag's name before any node starts: durations, sizes, instants and periods.

use geomag_messages::time::{parse_duration, parse_iso};
use std::str::FromStr;

pub use geomag_bus::Period;

/// A flags struct at its declared defaults (for flags structs with no required flag).
///
/// # Panics
/// When `T` has a required flag: a programming error, caught by the tests.
pub fn defaults<T: clap::Args + clap::FromArgMatches>() -> T {
    let command = T::augment_args(clap::Command::new("defaults"));
    let matches = command
        .try_get_matches_from(["defaults"])
        .expect("a flags struct whose flags all have defaults");
    T::from_arg_matches(&matches).expect("the declared defaults parse")
}

/// A span of time given as `500ms`, `90s`, `15m`, `36h` or `4d` (non-negative).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Span(i64);

impl Span {
    /// The span in nanoseconds.
    pub fn ns(self) -> i64 {
        self.0
    }

    /// The span as a [`std::time::Duration`].
    pub fn duration(self) -> std::time::Duration {
        std::time::Duration::from_nanos(self.0 as u64)
    }
}

impl FromStr for Span {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        parse_duration(text)
            .map(Span)
            .map_err(|_| format!("expected a duration (500ms, 90s, 15m, 36h, 4d), got {text:?}"))
    }
}

/// An instrument's own lateness: `INSTRUMENT=DURATION` (`di=4d`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstrumentLateness {
    /// The instrument id.
    pub instrument: String,
    /// Its lateness.
    pub lateness: Span,
}

impl FromStr for InstrumentLateness {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let (instrument, duration) = text
            .split_once('=')
            .ok_or_else(|| format!("expected INSTRUMENT=DURATION (di=4d), got {text:?}"))?;
        geomag_messages::keys::validate_id("instrument", instrument).map_err(|e| e.to_string())?;
        Ok(InstrumentLateness {
            instrument: instrument.to_string(),
            lateness: duration.parse()?,
        })
    }
}

/// A size in bytes given as `1000`, `512KB`, `512KiB`, `64MB`, `64MiB`, `2GB` or `2GiB`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Size(pub u64);

impl FromStr for Size {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let split = text
            .find(|c: char| !c.is_ascii_digit())
            .unwrap_or(text.len());
        let (number, unit) = text.split_at(split);
        let scale: u64 = match unit {
            "" | "B" => 1,
            "KB" => 1000,
            "KiB" => 1 << 10,
            "MB" => 1_000_000,
            "MiB" => 1 << 20,
            "GB" => 1_000_000_000,
            "GiB" => 1 << 30,
            _ => {
                return Err(format!(
                    "size {text:?}: unknown unit {unit:?} (B, KB, KiB, MB, MiB, GB, GiB)"
                ))
            }
        };
        number
            .parse::<u64>()
            .ok()
            .and_then(|n| n.checked_mul(scale))
            .map(Size)
            .ok_or_else(|| format!("expected a size (1000, 512MiB, 2GB), got {text:?}"))
    }
}

/// An instant given as ISO-8601 UTC (`2025-06-02T00:00:00Z`), in ns since the Unix epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Instant(pub i64);

impl FromStr for Instant {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        parse_iso(text).map(Instant).map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_parse_and_refuse() {
        assert_eq!("15m".parse::<Span>().unwrap().ns(), 900_000_000_000);
        assert!("15 minutes".parse::<Span>().is_err());
        assert_eq!("512MiB".parse::<Size>(), Ok(Size(512 << 20)));
        assert_eq!("2GB".parse::<Size>(), Ok(Size(2_000_000_000)));
        assert!("2TB".parse::<Size>().is_err());
        assert!(
            "99999999999GiB".parse::<Size>().is_err(),
            "overflow is refused"
        );
        assert_eq!(
            "1970-01-01T00:00:01Z".parse::<Instant>(),
            Ok(Instant(1_000_000_000))
        );
        assert!("yesterday".parse::<Instant>().is_err());
        assert_eq!("off".parse::<Period>(), Ok(Period(None)));
        assert_eq!(
            "30s".parse::<Period>(),
            Ok(Period(Some(std::time::Duration::from_secs(30))))
        );
    }
}
