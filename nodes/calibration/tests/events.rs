//! Operator events: an announced re-levelling re-opens the states at its instant, the
//! estimate converges on the new instrument within a dozen spots, and the announced step
//! raises no jump alert; a late event is refused with an alert; the event's arrival within
//! its lateness changes nothing.

use crate::common::{alerts, feed, matrices};
use geomag_calibration::feed::{with_events, Record};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::time::{Iso, NANOS_PER_HOUR, NANOS_PER_MINUTE};
use geomag_messages::{AlertKind, CalibrationMatrix, Estimator, EventKind, OperatorEvent};

/// Spots after the event within which the estimate must have converged.
const CONVERGED_WITHIN: usize = 12;

/// The paper's session, re-levelled on its second day at 07:00, an hour into its storm (the
/// field varies enough for the spots to say something of the matrix): the true matrix turns
/// by 0.25° about north, 0.15° about east and 0.3° about down, and the offsets step by
/// (8, −6, 5) nT, at the same instant.
fn relevelled(seed: u64) -> (Scenario, i64) {
    relevelled_at(seed, 31)
}

/// [`relevelled`] at `hours` from the start.
fn relevelled_at(seed: u64, hours: i64) -> (Scenario, i64) {
    let mut scenario = Scenario::paper_case(seed);
    let at = scenario.start_ns + hours * NANOS_PER_HOUR;
    let turn = Scenario::rotation(0.25, 0.15, 0.3);
    let m = scenario.variometer.matrix;
    let changed = [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| turn[i][k] * m[k][j]).sum()));
    scenario.variometer.matrix_change = Some((at, changed));
    scenario.variometer.jumps = vec![(at, [8.0, -6.0, 5.0])];
    (scenario, at)
}

fn relevel_event(scenario: &Scenario, at: i64) -> OperatorEvent {
    OperatorEvent {
        station: scenario.station.clone(),
        sensor: scenario.sensor.clone(),
        t_ns: at,
        kind: EventKind::Relevel,
        components: [true; 3],
        note: "sensor re-levelled".to_string(),
    }
}

fn run(records: Vec<Record>, estimator: Estimator) -> (Calibrator, Vec<Output>) {
    let mut node = Calibrator::new(CalibratorSettings {
        estimator,
        ..CalibratorSettings::default()
    });
    let mut out = Vec::new();
    for record in records {
        node.on_record(record, &mut out);
    }
    node.flush(&mut out);
    (node, out)
}

/// The true calibration after the change, `x = M·u + o`.
fn truth_after(scenario: &Scenario, at: i64) -> ([[f64; 3]; 3], [f64; 3]) {
    let (_, m) = scenario.variometer.matrix_change.expect("changed");
    (m, scenario.variometer.offset_at(scenario.start_ns, at))
}

/// Per component, the worst |error| / SE of the matrix coefficients (counting as zero a
/// coefficient within INTERMAGNET's 2 mrad of the truth), and the error of the field it
/// predicts at `u` with its 1σ (from the matrix's covariance over m1, m2, m3, offset).
fn errors(
    matrix: &CalibrationMatrix,
    truth: &([[f64; 3]; 3], [f64; 3]),
    u: &[f64; 3],
) -> [(f64, f64, f64); 3] {
    let (m, o) = truth;
    [0, 1, 2].map(|c| {
        let worst_z = (0..3)
            .map(|j| {
                let error = (matrix.matrix[c][j] - m[c][j]).abs();
                if error <= 0.002 {
                    0.0
                } else {
                    error / matrix.std_error_matrix[c][j]
                }
            })
            .fold(0.0, f64::max);
        let g = [u[0], u[1], u[2], 1.0];
        let estimated = (0..3).map(|j| matrix.matrix[c][j] * u[j]).sum::<f64>() + matrix.offset[c];
        let true_field = (0..3).map(|j| m[c][j] * u[j]).sum::<f64>() + o[c];
        let variance: f64 = (0..4)
            .map(|a| {
                (0..4)
                    .map(|b| g[a] * matrix.covariance[c][a][b] * g[b])
                    .sum::<f64>()
            })
            .sum();
        (worst_z, estimated - true_field, variance.sqrt())
    })
}

/// The matrix published at the `n`th covered spot from `at` on (1-based), with its spot's
/// variometer value.
fn after_spots(
    scenario: &Scenario,
    out: &[Output],
    at: i64,
    n: usize,
) -> (CalibrationMatrix, [f64; 3]) {
    let matrix = matrices(out)
        .into_iter()
        .filter(|m| m.t_ns >= at)
        .nth(n - 1)
        .expect("enough spots after the event")
        .clone();
    let k = ((matrix.t_ns - scenario.start_ns) / scenario.sample_interval_ns) as u64;
    (matrix, scenario.variometer_sample(k).uvw)
}

/// Under the state estimate, a `relevel` announced at the instant the orientation and offsets
/// change: at the 12th spot after it every matrix coefficient is within 3 SE of the new truth
/// (or within INTERMAGNET's 2 mrad of it), and the field predicted at the spot's variometer
/// value (the offsets, in the state's terms) within 3σ (at least 0.3 nT) and within 1 nT; no
/// jump alert from the event on. (Six hours of spots do not pin the matrix down: its SEs stay
/// near the re-opened 1 %, and the Y row's spot noise of 1 nT keeps them so; what the event
/// buys is an honest SE and the right field at once.) Without the event the same session is
/// not there yet, or raises a jump alert for the step (the change is found from the spots,
/// later). Three seeds, re-levelled an hour into the storm and on a quiet afternoon (day 3,
/// 14:00).
#[test]
fn an_announced_relevel_converges_within_twelve_spots_without_a_jump_alert() {
    for (seed, hours) in [(1, 31), (2, 31), (3, 31), (1, 62), (2, 62), (3, 62)] {
        let (scenario, at) = relevelled_at(seed, hours);
        let truth = truth_after(&scenario, at);
        let announced = with_events(feed(&scenario), &[relevel_event(&scenario, at)]);
        let (node, out) = run(announced, Estimator::State);
        assert_eq!(node.stats().events, 1);
        let mut converged_at = None;
        for n in 1..=CONVERGED_WITHIN {
            let (matrix, u) = after_spots(&scenario, &out, at, n);
            let errors = errors(&matrix, &truth, &u);
            let ok = errors.iter().all(|(z, e, sigma)| {
                *z <= 3.0 && e.abs() <= (3.0 * sigma).max(0.3) && e.abs() <= 1.0
            });
            if ok && converged_at.is_none() {
                converged_at = Some(n);
            }
            if n == CONVERGED_WITHIN {
                println!(
                    "seed {seed} at {hours} h: converged after {converged_at:?} spots; at spot {n}: {}",
                    errors
                        .iter()
                        .map(|(z, e, s)| format!(
                            "worst |Δm|/SE {z:.2}, field error {e:+.3} nT (σ {s:.3})"
                        ))
                        .collect::<Vec<_>>()
                        .join("; ")
                );
                assert!(ok, "seed {seed}: not converged after {n} spots: {errors:?}");
            }
        }
        let jumps: Vec<String> = alerts(&out, AlertKind::Jump)
            .iter()
            .filter(|a| a.t_ns >= at)
            .map(|a| format!("{} {}", Iso(a.t_ns), a.text))
            .collect();
        assert!(jumps.is_empty(), "seed {seed}: {jumps:?}");

        // The same session unannounced: the estimate is not within the criterion at the
        // twelfth spot, or a jump alert is raised for the step.
        let (_, unannounced) = run(feed(&scenario), Estimator::State);
        let (matrix, u) = after_spots(&scenario, &unannounced, at, CONVERGED_WITHIN);
        let errors = errors(&matrix, &truth, &u);
        let converged = errors
            .iter()
            .all(|(z, e, sigma)| *z <= 3.0 && e.abs() <= (3.0 * sigma).max(0.3) && e.abs() <= 1.0);
        let jumped = alerts(&unannounced, AlertKind::Jump)
            .iter()
            .any(|a| a.t_ns >= at && !a.cleared);
        println!("seed {seed} at {hours} h unannounced: {errors:?}, jump alert {jumped}");
        assert!(
            !converged || jumped,
            "seed {seed}: the event made no difference"
        );
    }
}

/// Under the window estimator the event restarts the window at its instant, as a confirmed
/// jump does: every matrix fitted after it rests on spots from the event on, and no jump
/// alert is raised for the step.
#[test]
fn an_announced_relevel_restarts_the_window() {
    let (scenario, at) = relevelled(1);
    let announced = with_events(feed(&scenario), &[relevel_event(&scenario, at)]);
    let (_, out) = run(announced, Estimator::Window);
    let after: Vec<&CalibrationMatrix> = matrices(&out)
        .into_iter()
        .filter(|m| m.t_ns >= at)
        .collect();
    assert!(!after.is_empty());
    for m in &after {
        assert!(
            m.window_ns[0] >= at,
            "seq {}: window from {}",
            m.seq,
            Iso(m.window_ns[0])
        );
    }
    let jumps = alerts(&out, AlertKind::Jump);
    assert!(jumps.iter().all(|a| a.t_ns < at), "{jumps:#?}");
}

/// The event's arrival within its lateness changes no bit: published at its instant, or ten
/// minutes of data later (the lateness is 15 min), the node publishes the same.
#[test]
fn the_event_arriving_later_within_its_lateness_changes_nothing() {
    let (scenario, at) = relevelled(2);
    let event = relevel_event(&scenario, at);
    let on_time = with_events(feed(&scenario), std::slice::from_ref(&event));
    let mut later = feed(&scenario);
    let position = later
        .iter()
        .position(|r| r.t_ns() > at + 10 * NANOS_PER_MINUTE)
        .expect("records after the event");
    later.insert(position, Record::Event(event));
    for estimator in [Estimator::State, Estimator::Window] {
        let (_, a) = run(on_time.clone(), estimator);
        let (_, b) = run(later.clone(), estimator);
        assert_eq!(matrices(&a).len(), matrices(&b).len(), "{estimator:?}");
        for (x, y) in matrices(&a).iter().zip(matrices(&b)) {
            assert_eq!(format!("{x:?}"), format!("{y:?}"), "{estimator:?}");
        }
    }
}

/// An event older than the events' lateness when it arrives is refused with a `late` alert,
/// counted, and changes nothing; `--lateness-for event=…` widens it.
#[test]
fn a_too_late_event_is_refused_with_an_alert() {
    let (scenario, at) = relevelled(3);
    let event = relevel_event(&scenario, at);
    let mut records = feed(&scenario);
    let position = records
        .iter()
        .position(|r| r.t_ns() > at + 2 * NANOS_PER_HOUR)
        .expect("records after the event");
    records.insert(position, Record::Event(event));
    let (node, out) = run(records.clone(), Estimator::State);
    assert_eq!(node.stats().events_refused, 1);
    assert_eq!(node.stats().events, 0);
    let late: Vec<_> = alerts(&out, AlertKind::Late)
        .into_iter()
        .filter(|a| a.text.contains("relevel event"))
        .collect();
    assert_eq!(late.len(), 1, "{late:#?}");
    assert_eq!(late[0].span_ns.unwrap()[0], at);
    let (_, unannounced) = run(feed(&scenario), Estimator::State);
    assert_eq!(
        format!("{:?}", matrices(&out)),
        format!("{:?}", matrices(&unannounced))
    );

    let mut settings = CalibratorSettings {
        estimator: Estimator::State,
        ..CalibratorSettings::default()
    };
    settings
        .lateness_for
        .insert("event".to_string(), 3 * NANOS_PER_HOUR);
    assert_eq!(settings.event_lateness(), 3 * NANOS_PER_HOUR);
    let mut node = Calibrator::new(settings);
    let mut out = Vec::new();
    for record in records {
        node.on_record(record, &mut out);
    }
    node.flush(&mut out);
    assert_eq!((node.stats().events, node.stats().events_refused), (1, 0));
}
