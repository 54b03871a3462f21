//! Every alert the pipeline raises, worded in one place: the monitor's findings (jumps,
//! drifts, residuals, errors appearing), silence of the absolute stream (event time) and of a
//! variometer stream (live clock), late spots, holes in a record, and losses on the bus. The
//! state machine and the node shells decide *when*; these functions say *what*.

use crate::monitor::{confidence, Finding};
use geomag_messages::time::{Iso, NANOS_PER_SECOND};
use geomag_messages::{Alert, AlertKind, Estimator, Severity, Verdict};

/// The absolute stream has been silent for `silent_after_ns` of variometer time since the
/// spot at `since` (or the first sample, when `stream` is unknown).
pub fn absolute_silent(
    station: &str,
    sensor: &str,
    stream: Option<String>,
    since: i64,
    silent_after_ns: i64,
) -> Alert {
    Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        stream,
        t_ns: since + silent_after_ns,
        kind: AlertKind::Silent,
        severity: Severity::Warning,
        size: silent_after_ns as f64 / NANOS_PER_SECOND as f64,
        span_ns: Some([since, since + silent_after_ns]),
        confidence: 1.0,
        cleared: false,
        text: format!(
            "no absolute spot since {}: the absolute stream has been silent for {} s of variometer time",
            Iso(since),
            silent_after_ns / NANOS_PER_SECOND
        ),
    }
}

/// A spot at `t_ns` on `stream` ends the absolute stream's silence since `since`.
pub fn absolute_back(station: &str, sensor: &str, stream: String, since: i64, t_ns: i64) -> Alert {
    Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        stream: Some(stream),
        t_ns,
        kind: AlertKind::Silent,
        severity: Severity::Info,
        size: (t_ns - since) as f64 / NANOS_PER_SECOND as f64,
        span_ns: Some([since, t_ns]),
        confidence: 1.0,
        cleared: true,
        text: format!(
            "absolute spots are back at {} after a silence from {}",
            Iso(t_ns),
            Iso(since)
        ),
    }
}

/// The spot at `spot_ns` on `stream` arrived when the variometer was at `now`, past the
/// lateness: reported, not used.
pub fn late_spot(
    station: &str,
    sensor: &str,
    stream: String,
    spot_ns: i64,
    now: i64,
    lateness_ns: i64,
) -> Alert {
    let text = format!(
        "spot {} arrived when the variometer was at {}, past the lateness of {} s: not used",
        Iso(spot_ns),
        Iso(now),
        lateness_ns / 1_000_000_000
    );
    late(station, sensor, stream, spot_ns, now, text)
}

/// An operator event (`kind` at `event_ns`) that arrived when the variometer was at `now`,
/// past the events' lateness: refused, the calibration goes on as if it had not happened.
pub fn late_event(
    station: &str,
    sensor: &str,
    stream: String,
    (event_ns, kind): (i64, &str),
    now: i64,
    lateness_ns: i64,
) -> Alert {
    let text = format!(
        "{kind} event {} arrived when the variometer was at {}, past the events' lateness of {} s: refused (the calibration finds the change from the spots)",
        Iso(event_ns),
        Iso(now),
        lateness_ns / 1_000_000_000
    );
    late(station, sensor, stream, event_ns, now, text)
}

/// A `late` alert: what was made at `made_ns` on `stream` arrived when the variometer was at
/// `now` (its size the delay in seconds).
fn late(
    station: &str,
    sensor: &str,
    stream: String,
    made_ns: i64,
    now: i64,
    text: String,
) -> Alert {
    Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        stream: Some(stream),
        t_ns: now,
        kind: AlertKind::Late,
        severity: Severity::Warning,
        size: (now - made_ns) as f64 / 1e9,
        span_ns: Some([made_ns, now]),
        confidence: 1.0,
        cleared: false,
        text,
    }
}

/// A variometer stream `stream` silent on the live clock from `since_ns` to `now_ns`, or
/// (`cleared`) back after such a silence. Outside the determinism contract: the wall clock
/// decides it.
pub fn variometer_silent(
    station: &str,
    sensor: &str,
    stream: String,
    since_ns: i64,
    now_ns: i64,
    seconds: f64,
    cleared: bool,
) -> Alert {
    Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        text: if cleared {
            format!("{stream} is back after {seconds:.0} s of silence (live clock)")
        } else {
            format!("{stream} has been silent for {seconds:.0} s (live clock)")
        },
        stream: Some(stream),
        t_ns: now_ns,
        kind: AlertKind::Silent,
        severity: if cleared {
            Severity::Info
        } else {
            Severity::Warning
        },
        size: seconds,
        span_ns: Some([since_ns, now_ns]),
        confidence: 1.0,
        cleared,
    }
}

/// Messages lost on `stream` on the way to `node` and no longer in the publisher's cache:
/// `messages` of them (`samples` samples when the stream's period is known), the data span
/// `span_ns` when data had been received before, noticed when data resumed at `resumed_ns`.
pub fn bus_loss(
    station: String,
    node: &str,
    stream: &str,
    messages: u32,
    samples: Option<i64>,
    span_ns: Option<[i64; 2]>,
    resumed_ns: i64,
) -> Alert {
    let what = match samples {
        Some(n) => format!("{n} samples ({messages} messages)"),
        None => format!("{messages} messages"),
    };
    let when = match span_ns {
        Some([start, end]) => format!("data from {} to {}", Iso(start), Iso(end)),
        None => format!("data before {}", Iso(resumed_ns)),
    };
    Alert {
        station,
        sensor: None,
        node: Some(node.to_string()),
        stream: Some(stream.to_string()),
        t_ns: resumed_ns,
        kind: AlertKind::Gap,
        severity: Severity::Warning,
        size: samples.unwrap_or(i64::from(messages)) as f64,
        span_ns,
        confidence: 1.0,
        cleared: false,
        text: format!(
            "{stream}: {what} lost on the way and no longer in the publisher's cache: {when} is missing here"
        ),
    }
}

/// The `gap` alert of a hole in a record from its last complete sample `since` to the next,
/// at `until`.
pub fn record_gap(
    station: &str,
    sensor: &str,
    stream: &str,
    since: i64,
    until: i64,
    interval_ns: i64,
) -> Alert {
    let missing = if interval_ns > 0 {
        ((until - since) as f64 / interval_ns as f64).round() - 1.0
    } else {
        f64::NAN
    };
    Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        stream: Some(stream.to_string()),
        t_ns: until,
        kind: AlertKind::Gap,
        severity: Severity::Warning,
        size: missing,
        span_ns: Some([since, until]),
        confidence: 1.0,
        cleared: false,
        text: format!(
            "the variometer record has no complete sample from {} to {} ({} s, {missing} samples): spots there are uncovered",
            Iso(since),
            Iso(until),
            (until - since) as f64 / NANOS_PER_SECOND as f64
        ),
    }
}

/// The `gap` alert of a node restarted from its state whose first sample since is later than
/// the next one it expected: the span `[last + interval, first)` never reached it (it was no
/// longer in the publishers' caches).
pub fn restart_gap(
    station: &str,
    sensor: &str,
    stream: &str,
    last_ns: i64,
    first_ns: i64,
    interval_ns: i64,
) -> Alert {
    let start = last_ns + interval_ns;
    let missing = ((first_ns - start) as f64 / interval_ns as f64).round();
    Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: Some("calibrate".to_string()),
        stream: Some(stream.to_string()),
        t_ns: first_ns,
        kind: AlertKind::Gap,
        severity: Severity::Warning,
        size: missing,
        span_ns: Some([start, first_ns]),
        confidence: 1.0,
        cleared: false,
        text: format!(
            "{stream}: restarted from its state at {}, the node received {} next: data from {} to {} ({missing} samples) never reached it (no longer in the publishers' caches)",
            Iso(last_ns),
            Iso(first_ns),
            Iso(start),
            Iso(first_ns)
        ),
    }
}

const COMPONENTS: [&str; 3] = ["X", "Y", "Z"];

/// The alert that tells an operator about a finding of the monitor, at event time `t_ns`.
pub fn of_finding(
    station: &str,
    sensor: &str,
    t_ns: i64,
    finding: &Finding,
    estimator: Estimator,
) -> Alert {
    // What the finding does to the estimate, in its estimator's terms.
    let (restart_at, drift_follows, drift_ends) = match estimator {
        Estimator::Window => (
            "the window restarts at",
            "the offsets now follow a drift line through the most recent spots",
            "the window restarts there",
        ),
        Estimator::State => (
            "the offsets re-open at",
            "the offset walks at that rate until the drift ends",
            "the offset walks at its default rate again",
        ),
    };
    let alert = |kind, severity, size, span_ns, confidence, cleared, text| Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        stream: None,
        t_ns,
        kind,
        severity,
        size,
        span_ns,
        confidence,
        cleared,
        text,
    };
    match *finding {
        Finding::Jump {
            component,
            size_nt,
            z,
            last_before_ns,
            first_after_ns,
        } => {
            let from = last_before_ns.unwrap_or(first_after_ns);
            alert(
                AlertKind::Jump,
                if size_nt.abs() >= 5.0 { Severity::Critical } else { Severity::Warning },
                size_nt,
                Some([from, t_ns]),
                confidence(z),
                false,
                format!(
                    "baseline jump of {size_nt:+.2} nT in {} between {} and {} ({:.1} σ); {restart_at} {}; corrected data from {} to {} are stale",
                    COMPONENTS[component],
                    Iso(from),
                    Iso(first_after_ns),
                    z.abs(),
                    Iso(first_after_ns),
                    Iso(from),
                    Iso(t_ns)
                ),
            )
        }
        Finding::DriftStarted {
            component,
            rate_nt_per_day,
            z,
            since_ns,
        } => alert(
            AlertKind::Drift,
            Severity::Warning,
            rate_nt_per_day,
            Some([since_ns, t_ns]),
            confidence(z),
            false,
            format!(
                "baseline drift of {rate_nt_per_day:+.1} nT/day in {} since {} ({:.1} σ); {drift_follows}",
                COMPONENTS[component],
                Iso(since_ns),
                z.abs()
            ),
        ),
        Finding::DriftEnded {
            component,
            rate_nt_per_day,
            stable_since_ns,
        } => alert(
            AlertKind::Drift,
            Severity::Info,
            rate_nt_per_day,
            Some([stable_since_ns, t_ns]),
            1.0,
            true,
            format!(
                "the baseline drift in {} stopped ({rate_nt_per_day:+.1} nT/day since {}); {drift_ends}",
                COMPONENTS[component],
                Iso(stable_since_ns)
            ),
        ),
        Finding::ResidualsOut {
            component,
            worst_nt,
            since_ns,
        } => alert(
            AlertKind::Residuals,
            Severity::Warning,
            worst_nt,
            Some([since_ns, t_ns]),
            1.0,
            false,
            format!(
                "spots disagree with the calibration in {} by up to {worst_nt:.2} nT since {}",
                COMPONENTS[component],
                Iso(since_ns)
            ),
        ),
        Finding::ResidualsBack {
            component,
            since_ns,
        } => alert(
            AlertKind::Residuals,
            Severity::Info,
            0.0,
            Some([since_ns, t_ns]),
            1.0,
            true,
            format!(
                "spots agree with the calibration in {} again since {}",
                COMPONENTS[component],
                Iso(since_ns)
            ),
        ),
        Finding::Appearing {
            verdict,
            component,
            slope,
        } => alert(
            if verdict == Verdict::Scale { AlertKind::Scale } else { AlertKind::Orientation },
            Severity::Warning,
            slope,
            None,
            1.0,
            false,
            format!(
                "the recent spots' residuals in {} follow the variometer (slope {slope:+.4}): {} error appearing",
                COMPONENTS[component],
                verdict.as_str()
            ),
        ),
        Finding::Disappeared { verdict, component } => alert(
            if verdict == Verdict::Scale { AlertKind::Scale } else { AlertKind::Orientation },
            Severity::Info,
            0.0,
            None,
            1.0,
            true,
            format!(
                "the {} error in {} is no longer seen in the recent spots",
                verdict.as_str(),
                COMPONENTS[component]
            ),
        ),
    }
}

/// The record of `sensor` has a nominal interval the one-minute filter cannot take (neither
/// faster than 1 Hz, 1 s nor 1 minute): no minute is published for it. Raised once, at `t_ns`.
pub fn unfilterable_cadence(
    station: &str,
    sensor: &str,
    stream: &str,
    t_ns: i64,
    interval_ns: i64,
) -> Alert {
    let seconds = interval_ns as f64 / NANOS_PER_SECOND as f64;
    Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        stream: Some(stream.to_string()),
        t_ns,
        kind: AlertKind::Cadence,
        severity: Severity::Warning,
        size: seconds,
        span_ns: None,
        confidence: 1.0,
        cleared: false,
        text: format!(
            "the variometer record is sampled every {seconds} s: one-minute values are filtered from a record faster than 1 Hz, of 1 s or of 1 minute; no minute is published for it"
        ),
    }
}
