//! Silence of a variometer stream, on the live clock.
//!
//! A silent variometer stops the calibration node's event time, so the state machine cannot
//! see it; only the shell, watching the wall clock, can. These alerts are outside the
//! determinism contract (docs/contracts.md, "Determinism"): a replay raises them only if it pauses.
//! The clock is passed in, so the rules are tested without waiting.

use geomag_messages::keys::Topic;
use geomag_messages::Alert;
use std::collections::BTreeMap;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

#[derive(Debug, Clone, Copy)]
struct Stream {
    last_seen: SystemTime,
    silent: bool,
}

/// The variometer streams a node has seen, and which have fallen silent.
#[derive(Debug, Clone)]
pub struct SilenceWatch {
    after: Duration,
    streams: BTreeMap<(String, String), Stream>,
}

fn nanos(t: SystemTime) -> i64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

fn alert(station: &str, sensor: &str, since: SystemTime, now: SystemTime, cleared: bool) -> Alert {
    let key = Topic::Variometer {
        station: station.to_string(),
        sensor: sensor.to_string(),
    }
    .key();
    let seconds = now.duration_since(since).unwrap_or_default().as_secs_f64();
    geomag_calibration::alerts::variometer_silent(
        station,
        sensor,
        key,
        nanos(since),
        nanos(now),
        seconds,
        cleared,
    )
}

impl SilenceWatch {
    /// Declares a stream silent after `after` without a batch.
    pub fn new(after: Duration) -> SilenceWatch {
        SilenceWatch {
            after,
            streams: BTreeMap::new(),
        }
    }

    /// A batch arrived; the alert that clears an earlier silence, if there was one.
    pub fn seen(&mut self, station: &str, sensor: &str, now: SystemTime) -> Option<Alert> {
        let key = (station.to_string(), sensor.to_string());
        let previous = self.streams.insert(
            key,
            Stream {
                last_seen: now,
                silent: false,
            },
        );
        previous
            .filter(|p| p.silent)
            .map(|p| alert(station, sensor, p.last_seen, now, true))
    }

    /// The streams that have just fallen silent.
    pub fn check(&mut self, now: SystemTime) -> Vec<Alert> {
        let mut alerts = Vec::new();
        for ((station, sensor), stream) in &mut self.streams {
            let quiet = now.duration_since(stream.last_seen).unwrap_or_default();
            if !stream.silent && quiet >= self.after {
                stream.silent = true;
                alerts.push(alert(station, sensor, stream.last_seen, now, false));
            }
        }
        alerts
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_messages::AlertKind;

    #[test]
    fn a_stream_falls_silent_once_and_clears_when_data_return() {
        let t0 = UNIX_EPOCH + Duration::from_secs(1_800_000_000);
        let mut watch = SilenceWatch::new(Duration::from_secs(60));
        assert!(watch.seen("DOU", "lemi", t0).is_none());
        assert!(watch.check(t0 + Duration::from_secs(59)).is_empty());
        let raised = watch.check(t0 + Duration::from_secs(61));
        assert_eq!(raised.len(), 1);
        assert!(!raised[0].cleared && raised[0].kind == AlertKind::Silent);
        assert_eq!(
            raised[0].stream.as_deref(),
            Some("geomag/DOU/variometer/lemi")
        );
        assert!(
            watch.check(t0 + Duration::from_secs(120)).is_empty(),
            "once"
        );
        let cleared = watch
            .seen("DOU", "lemi", t0 + Duration::from_secs(130))
            .unwrap();
        assert!(cleared.cleared);
        assert_eq!(cleared.size, 130.0);
    }
}
