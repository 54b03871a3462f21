//! What becomes due: operator events and spots, in the order they become due; a spot paired,
//! fitted (window estimator) or handed to the state estimate, late spots reported.

use super::correction::spot_temperature;
use super::estimate::{state_spot, SpotStep};
use super::innovation::{
    diagnostic, innovation_against, innovation_of, push_recent, RecentInnovation,
};
use super::{
    first_after_event, tolerance_ns, CalibratorSettings, Output, SensorState, Stats, Window,
};
use crate::alerts;
use crate::baseline;
use crate::events;
use crate::fit::{fit, follow_drift, InUse, SpotPair};
use crate::monitor::Finding;
use crate::pairing::{interpolate, spike_deviation, Uncovered};
use geomag_messages::{
    AbsoluteSpot, BaselinePoint, BaselineStatus, Estimator, Message, Model, OperatorEvent,
    RejectedReason, UncoveredReason, VariometerSample,
};

/// How many applied operator events a sensor remembers, to recognise repeats.
const APPLIED_EVENTS_KEPT: usize = 64;

/// The variometer at the spot's instant: the values the spot was reduced with when it
/// carries them, else interpolated in the record and checked by the spike guard.
fn pair_spot(
    settings: &CalibratorSettings,
    sensor: &SensorState,
    spot: &AbsoluteSpot,
) -> Result<[f64; 3], Uncovered> {
    if let Some(v) = spot.variometer.filter(|v| v.iter().all(|x| x.is_finite())) {
        return Ok(v);
    }
    let (a, b) = sensor.samples.as_slices();
    let samples: Vec<VariometerSample>;
    let slice = if b.is_empty() {
        a
    } else {
        samples = sensor.samples.iter().copied().collect();
        &samples
    };
    let value = interpolate(slice, spot.t_ns, tolerance_ns(settings, sensor))?;
    match spike_deviation(slice, spot.t_ns, &value) {
        Some(deviation_nt) => Err(Uncovered::Spike { deviation_nt }),
        None => Ok(value),
    }
}

/// Processes the spots and operator events due before `before_ns` (`None`: all), in the order
/// they become due, an event before the spots due at the same instant.
pub(super) fn process_due(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    (station, sensor_id): (&str, &str),
    sensor: &mut SensorState,
    before_ns: Option<i64>,
    out: &mut Vec<Output>,
) {
    loop {
        let spot_due = sensor.pending.first_key_value().map(|((due, _), _)| *due);
        let event_due = sensor
            .pending_events
            .first_key_value()
            .map(|((due, ..), _)| *due);
        let (due, is_event) = match (event_due, spot_due) {
            (Some(e), Some(s)) if e <= s => (e, true),
            (Some(e), None) => (e, true),
            (_, Some(s)) => (s, false),
            (None, None) => return,
        };
        if before_ns.is_some_and(|before| due >= before) {
            return;
        }
        if is_event {
            let (_, event) = sensor.pending_events.pop_first().expect("non-empty");
            process_due_event(settings, sensor, &event);
        } else {
            let (_, spot) = sensor.pending.pop_first().expect("non-empty");
            process_due_spot(settings, stats, station, sensor_id, sensor, &spot, out);
        }
    }
}

/// A due operator event: the monitor starts afresh at its instant, and the window restarts
/// there (as at a confirmed jump) or the states its kind concerns re-open there, backdated
/// over the spots already filtered after it.
fn process_due_event(
    settings: &CalibratorSettings,
    sensor: &mut SensorState,
    event: &OperatorEvent,
) {
    sensor
        .applied_events
        .push_back((event.t_ns, event.kind, event.components));
    while sensor.applied_events.len() > APPLIED_EVENTS_KEPT {
        sensor.applied_events.pop_front();
    }
    sensor.monitor.reset();
    sensor.recent_innovations.clear();
    sensor.protection_lifted = true;
    sensor.announced_ns = Some(event.t_ns);
    match settings.estimator {
        Estimator::Window => {
            sensor.window_start_ns = Some(
                sensor
                    .window_start_ns
                    .map_or(event.t_ns, |start| start.max(event.t_ns)),
            );
        }
        Estimator::State => {
            if let Some(estimate) = sensor.estimate.as_deref_mut() {
                for reopen in events::reopens(event.kind, &event.components) {
                    estimate.reopen(&settings.state, event.t_ns, reopen);
                }
            }
        }
    }
}

pub(super) fn late_outputs(
    settings: &CalibratorSettings,
    spot: &AbsoluteSpot,
    sensor_id: &str,
    sensor: &SensorState,
) -> Vec<Output> {
    let v = pair_spot(settings, sensor, spot);
    let (matrix, seq) = sensor
        .current
        .as_ref()
        .map_or((crate::fit::IDENTITY, 0), |m| (m.matrix, m.seq));
    let innovation = match (&v, &sensor.current) {
        (Ok(variometer), Some(current)) => innovation_against(
            current,
            &SpotPair {
                t_ns: spot.t_ns,
                spot: spot.xyz,
                variometer: *variometer,
                sigma: spot.sigma,
            },
        ),
        _ => [f64::NAN; 3],
    };
    let baseline = BaselinePoint {
        station: spot.station.clone(),
        sensor: sensor_id.to_string(),
        t_ns: spot.t_ns,
        status: BaselineStatus::Late,
        before: v.map_or([f64::NAN; 3], |v| baseline::before(&spot.xyz, &v)),
        after: v.map_or([f64::NAN; 3], |v| baseline::after(&spot.xyz, &matrix, &v)),
        matrix_seq: seq,
        innovation,
        uncovered_reason: v.err().map(uncovered_reason),
        rejected_reason: None,
        temperature: spot_temperature(settings, sensor, spot.t_ns),
    };
    let now = sensor.event_time_ns.unwrap_or(spot.t_ns);
    let alert = alerts::late_spot(
        &spot.station,
        sensor_id,
        spot.topic().key(),
        spot.t_ns,
        now,
        settings.lateness_ns,
    );
    vec![Output::Baseline(baseline), Output::Alert(alert)]
}

fn process_due_spot(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    station: &str,
    sensor_id: &str,
    sensor: &mut SensorState,
    spot: &AbsoluteSpot,
    out: &mut Vec<Output>,
) {
    // The window ends at the newest spot processed: a spot of a later instrument, due after
    // newer ones, joins the window it falls in, and the matrix keeps the window's time.
    let window_end_ns = sensor
        .pairs
        .back()
        .map_or(spot.t_ns, |p| p.t_ns.max(spot.t_ns));
    if let Window::Span(w) = settings.window {
        let start = window_end_ns - w;
        while sensor.pairs.front().is_some_and(|p| p.t_ns <= start) {
            sensor.pairs.pop_front();
        }
        while sensor.uncovered_ns.front().is_some_and(|t| *t <= start) {
            sensor.uncovered_ns.pop_front();
        }
        while sensor.rejected_ns.front().is_some_and(|t| *t <= start) {
            sensor.rejected_ns.pop_front();
        }
        if spot.t_ns <= start {
            // Older than the window by the time it became due: reported, not used.
            stats.spots_late += 1;
            out.extend(late_outputs(settings, spot, sensor_id, sensor));
            return;
        }
    }
    let temperature = spot_temperature(settings, sensor, spot.t_ns);
    let variometer = match pair_spot(settings, sensor, spot) {
        Ok(v) => v,
        Err(why) => {
            stats.spots_uncovered += 1;
            let at = sensor.uncovered_ns.partition_point(|t| *t <= spot.t_ns);
            sensor.uncovered_ns.insert(at, spot.t_ns);
            out.push(Output::Baseline(BaselinePoint {
                station: station.to_string(),
                sensor: sensor_id.to_string(),
                t_ns: spot.t_ns,
                status: BaselineStatus::Uncovered,
                before: [f64::NAN; 3],
                after: [f64::NAN; 3],
                matrix_seq: sensor.current.as_ref().map_or(0, |m| m.seq),
                innovation: [f64::NAN; 3],
                uncovered_reason: Some(uncovered_reason(why)),
                rejected_reason: None,
                temperature,
            }));
            return;
        }
    };
    let pair = SpotPair {
        t_ns: spot.t_ns,
        spot: spot.xyz,
        variometer,
        sigma: spot.sigma,
    };
    if settings.estimator == Estimator::State {
        let step = SpotStep {
            station,
            sensor_id,
            spot,
            pair,
            temperature,
            window_end_ns,
        };
        state_spot(settings, stats, sensor, &step, out);
        return;
    }
    // The out-of-sample check: the spot against the matrix in use before it, whose
    // coefficients' errors are those of the newest full matrix (an offsets-only matrix keeps
    // its coefficients).
    let innovation = sensor
        .current
        .as_ref()
        .map_or([f64::NAN; 3], |m| innovation_against(m, &pair));
    let predictor_std_error = sensor.last_full.as_ref().map(|m| m.std_error_matrix);
    let announced = first_after_event(sensor, spot.t_ns);
    if !announced {
        monitor_window(settings, stats, (station, sensor_id), sensor, &pair, out);
    }
    if let Some(start) = sensor.window_start_ns {
        sensor.pairs.retain(|p| p.t_ns >= start);
        sensor.uncovered_ns.retain(|t| *t >= start);
    }
    let drifting = sensor.monitor.drifting();
    if drifting {
        // The offsets follow the drift: only the most recent spots enter the fit, and the
        // offsets-only fit on them becomes a line in time.
        let keep = settings.monitor.drift_refit_spots.max(1) - 1;
        while sensor.pairs.len() > keep {
            sensor.pairs.pop_front();
        }
    }
    let at = sensor.pairs.partition_point(|p| p.t_ns <= pair.t_ns);
    sensor.pairs.insert(at, pair);
    let pairs: Vec<SpotPair> = sensor.pairs.iter().copied().collect();
    let in_use = sensor.last_full.as_ref().map(|m| InUse {
        protected: !sensor.protection_lifted,
        ..InUse::of(m)
    });
    let Ok(mut fitted) = fit(&pairs, in_use.as_ref(), &settings.fit) else {
        return;
    };
    if drifting && fitted.model == Model::OffsetsOnly {
        follow_drift(&mut fitted, &pairs, window_end_ns);
    }
    sensor.seq += 1;
    stats.matrices += 1;
    let matrix = fitted.to_message(
        station,
        sensor_id,
        sensor.seq,
        window_end_ns,
        sensor.uncovered_ns.iter().copied().collect(),
    );
    if matrix.model == Model::Full {
        sensor.last_full = Some(matrix.clone());
        sensor.protection_lifted = false;
    }
    let rejected = fitted.rejected.iter().any(|r| r.t_ns == spot.t_ns);
    // The first spot after an operator event was predicted by the instrument before it: its
    // innovation says nothing of the matrix now.
    if let (false, true, Some(predictor)) = (
        rejected || announced,
        innovation.iter().all(|i| i.is_finite()),
        &predictor_std_error,
    ) {
        push_recent(
            &mut sensor.recent_innovations,
            RecentInnovation {
                variometer,
                innovation,
                weights: pair.weights(),
                matrix_std_error: *predictor,
            },
            &settings.monitor,
        );
    }
    out.push(Output::Baseline(BaselinePoint {
        station: station.to_string(),
        sensor: sensor_id.to_string(),
        t_ns: spot.t_ns,
        status: if rejected {
            BaselineStatus::Rejected
        } else {
            BaselineStatus::Used
        },
        before: baseline::before(&spot.xyz, &variometer),
        after: baseline::after(&spot.xyz, &matrix.matrix, &variometer),
        matrix_seq: matrix.seq,
        innovation,
        uncovered_reason: None,
        rejected_reason: rejected.then_some(RejectedReason::Robust),
        temperature,
    }));
    let used: Vec<&SpotPair> = pairs
        .iter()
        .filter(|p| !fitted.rejected.iter().any(|r| r.t_ns == p.t_ns))
        .collect();
    out.push(Output::Diagnostic(diagnostic(
        spot.t_ns,
        &matrix,
        &used,
        &sensor.recent_innovations,
    )));
    out.push(Output::Matrix(matrix.clone()));
    sensor.current = Some(matrix);
}

/// The automatic control under the window estimator: the spot's innovation against the matrix
/// in use ([`innovation_of`]), once the newest full matrix holds `arm_after_spots`; a jump or
/// the end of a drift restarts the window there, and they and an error appearing lift the
/// full matrix's protection.
fn monitor_window(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    (station, sensor_id): (&str, &str),
    sensor: &mut SensorState,
    pair: &SpotPair,
    out: &mut Vec<Output>,
) {
    if let (Some(full), Some(current)) = (&sensor.last_full, &sensor.current) {
        if full.spots_used as usize >= settings.monitor.arm_after_spots {
            let centre = *sensor
                .level_centre
                .get_or_insert(full.variometer_range.map(|[lo, hi]| 0.5 * (lo + hi)));
            let innovation = innovation_of(&settings.monitor, full, current, centre, pair);
            let findings = sensor.monitor.observe(&settings.monitor, innovation);
            for finding in findings {
                match finding {
                    Finding::Jump { first_after_ns, .. } => {
                        sensor.window_start_ns = Some(first_after_ns);
                        sensor.monitor.reset();
                        sensor.protection_lifted = true;
                    }
                    Finding::DriftEnded {
                        stable_since_ns, ..
                    } => {
                        sensor.window_start_ns = Some(stable_since_ns);
                        sensor.protection_lifted = true;
                    }
                    Finding::Appearing { .. } => sensor.protection_lifted = true,
                    _ => {}
                }
                let alert =
                    alerts::of_finding(station, sensor_id, pair.t_ns, &finding, settings.estimator);
                if !alert.cleared {
                    stats.alerts += 1;
                }
                out.push(Output::Alert(alert));
            }
        }
    }
}

fn uncovered_reason(why: Uncovered) -> UncoveredReason {
    match why {
        Uncovered::OutsideSpan => UncoveredReason::Outside,
        Uncovered::Gap { .. } => UncoveredReason::Gap,
        Uncovered::MissingValue => UncoveredReason::Missing,
        Uncovered::Spike { .. } => UncoveredReason::Spike,
    }
}
