//! Automatic control: baseline jumps, a developing tilt, a gain change and a silent absolute
//! stream, on simulated 4-day sessions through the calibration node (fault-free sessions:
//! `guards.rs`).

use crate::common::{alerts, matrices, run, worst_error_after};
use geomag_calibration::feed::{batches, merged};
use geomag_calibration::simulate::{Scenario, Tilt};
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::time::{Iso, NANOS_PER_DAY, NANOS_PER_HOUR, NANOS_PER_MINUTE};
use geomag_messages::{Alert, AlertKind, CalibrationMatrix, Model};

/// Spots of the scenario in `(from, to]`.
fn spots_between(scenario: &Scenario, from: i64, to: i64) -> usize {
    scenario
        .spots()
        .iter()
        .filter(|s| s.t_ns > from && s.t_ns <= to)
        .count()
}

fn check_jump(seed: u64, component: usize, size_nt: f64) {
    let mut scenario = Scenario::paper_case(seed);
    let at = scenario.start_ns + 2 * NANOS_PER_DAY + 15 * NANOS_PER_HOUR + 7 * NANOS_PER_MINUTE;
    let mut step = [0.0; 3];
    step[component] = size_nt;
    scenario.variometer.jumps = vec![(at, step)];
    let out = run(&scenario);
    let jumps = alerts(&out, AlertKind::Jump);
    assert_eq!(jumps.len(), 1, "one jump alert: {jumps:#?}");
    let jump = jumps[0];
    let settings = CalibratorSettings::default().monitor;
    let delay = spots_between(&scenario, at, jump.t_ns);
    println!(
        "{size_nt} nT in component {component}: alerted {} ({delay} spots after), size {:.2} nT, confidence {:.6}",
        Iso(jump.t_ns),
        jump.size,
        jump.confidence
    );
    assert!(delay <= settings.jump_spots, "alerted {delay} spots after");
    assert!(
        (jump.size - size_nt).abs() <= 0.2 * size_nt.abs(),
        "size {} for {size_nt}",
        jump.size
    );
    let [from, to] = jump.span_ns.expect("a jump names its span");
    assert!(
        from <= at && at <= to,
        "the span [{from}, {to}] holds the jump"
    );
    assert!(jump.text.contains("stale"), "{}", jump.text);
    // The window restarts at the jump: the matrices after it use only post-jump spots, the
    // first ones offsets-only on the previous full matrix, then full again.
    let after: Vec<&CalibrationMatrix> = matrices(&out)
        .into_iter()
        .filter(|m| m.t_ns >= jump.t_ns)
        .collect();
    assert!(
        after.iter().all(|m| m.window_ns[0] > at),
        "window restarted"
    );
    assert_eq!(after[0].model, Model::OffsetsOnly);
    let before_jump = matrices(&out)
        .into_iter()
        .rfind(|m| m.t_ns < jump.t_ns && m.model == Model::Full)
        .expect("a full matrix before the jump");
    assert_eq!(after[0].matrix, before_jump.matrix, "previous matrix kept");
    assert!(
        (after[0].offset[component] - before_jump.offset[component] - size_nt).abs()
            < 0.2 * size_nt.abs(),
        "the offsets-only refit follows the step"
    );
    assert!(
        after.iter().any(|m| m.model == Model::Full),
        "a full matrix again once the new window holds enough spots"
    );
    assert!(alerts(&out, AlertKind::Drift).is_empty());
}

#[test]
fn a_3_nt_jump_in_x_is_alerted_and_restarts_the_window() {
    check_jump(11, 0, 3.0);
}

#[test]
fn a_3_nt_jump_in_z_is_alerted_and_restarts_the_window() {
    check_jump(12, 2, -3.0);
}

#[test]
fn a_10_nt_jump_in_y_is_alerted_and_restarts_the_window() {
    check_jump(13, 1, 10.0);
}

#[test]
fn a_developing_tilt_raises_a_drift_and_the_offsets_follow_it() {
    let mut scenario = Scenario::paper_case(21);
    let start = scenario.start_ns + 2 * NANOS_PER_DAY + 5 * NANOS_PER_MINUTE;
    scenario.variometer.tilt = Some(Tilt {
        start_ns: start,
        axis: 1,
        rate_deg_per_day: 0.05,
    });
    let out = run(&scenario);
    let drifts: Vec<&Alert> = alerts(&out, AlertKind::Drift)
        .into_iter()
        .filter(|a| !a.cleared)
        .collect();
    assert!(!drifts.is_empty(), "a drift alert");
    let drift = drifts[0];
    let delay = spots_between(&scenario, start, drift.t_ns);
    println!(
        "tilt of 0.05°/day from {}: drift alert at {} ({delay} spots after the start), {:.1} nT/day",
        Iso(start),
        Iso(drift.t_ns),
        drift.size
    );
    assert!(delay <= 4, "drift alerted {delay} spots after its start");
    assert!(
        alerts(&out, AlertKind::Jump).is_empty(),
        "a drift is not a jump"
    );
    // While the drift lasts the offsets follow its fitted line to each sample's time: from the
    // first sample corrected with such a matrix to the end of the session, the corrected field
    // stays within the INTERMAGNET 1-s limit of 2.5 nT of the truth. Before the drift is
    // confirmed (a few spots) the error grows with the tilt; it is reported, not asserted.
    let spots: Vec<i64> = scenario
        .spots()
        .iter()
        .map(|s| s.t_ns)
        .filter(|t| *t > start)
        .collect();
    let on_line: Vec<&CalibrationMatrix> = matrices(&out)
        .into_iter()
        .filter(|m| m.offset_rate_nt_per_day != [0.0; 3])
        .collect();
    let first_seq = on_line
        .first()
        .expect("the offsets follow a drift line")
        .seq;
    let followed_from = out
        .iter()
        .find_map(|o| match o {
            Output::Corrected(b) if b.matrix_seq == first_seq => Some(b.samples[0].t_ns),
            _ => None,
        })
        .expect("samples corrected on the drift line");
    let worst = worst_error_after(&scenario, &out, followed_from);
    let from_third = worst_error_after(&scenario, &out, spots[2]);
    println!(
        "corrected minus truth: from the third spot after the tilt's start, worst {from_third:.2?} nT; from the first sample on a drift line ({}, {} matrices on one), worst {worst:.2?} nT",
        Iso(followed_from),
        on_line.len()
    );
    assert!(
        worst.iter().all(|e| *e <= 2.5),
        "worst {worst:.2?} nT beyond 2.5 nT"
    );
}

#[test]
fn a_silent_absolute_stream_is_alerted_in_event_time_and_clears() {
    let mut scenario = Scenario::paper_case(31);
    scenario.duration_ns = 2 * NANOS_PER_DAY;
    let cut_from = scenario.start_ns + NANOS_PER_DAY;
    let cut_to = cut_from + 8 * NANOS_PER_HOUR;
    let spots: Vec<_> = scenario
        .spots()
        .into_iter()
        .filter(|s| s.t_ns < cut_from || s.t_ns >= cut_to)
        .collect();
    let last_before = spots.iter().rfind(|s| s.t_ns < cut_from).unwrap().t_ns;
    let first_after = spots.iter().find(|s| s.t_ns >= cut_to).unwrap().t_ns;
    let samples = scenario.variometer_samples().step_by(10);
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut out = Vec::new();
    for record in merged(
        batches(samples, 60, &scenario.station, &scenario.sensor),
        spots,
    ) {
        node.on_record(record, &mut out);
    }
    let silent = alerts(&out, AlertKind::Silent);
    assert_eq!(silent.len(), 2, "raised and cleared: {silent:#?}");
    let after = CalibratorSettings::default().monitor.silent_after_ns;
    assert!(!silent[0].cleared && silent[1].cleared);
    assert_eq!(silent[0].t_ns, last_before + after);
    assert_eq!(silent[0].span_ns, Some([last_before, last_before + after]));
    assert!(silent[0].stream.as_deref().unwrap().contains("/absolute/"));
    assert_eq!(silent[1].t_ns, first_after);
    assert_eq!(silent[1].span_ns, Some([last_before, first_after]));
}

#[test]
fn a_gain_change_appears_as_a_scale_alert() {
    let mut scenario = Scenario::paper_case(41);
    let at = scenario.start_ns + 27 * NANOS_PER_HOUR;
    let mut changed = scenario.variometer.matrix;
    for j in 0..3 {
        changed[0][j] *= 1.03;
    }
    scenario.variometer.matrix_change = Some((at, changed));
    let out = run(&scenario);
    let raised: Vec<&Alert> = [AlertKind::Scale, AlertKind::Orientation]
        .into_iter()
        .flat_map(|k| alerts(&out, k))
        .filter(|a| !a.cleared)
        .collect();
    println!(
        "3 % gain change in X at {}: {:?}",
        Iso(at),
        raised
            .iter()
            .map(|a| format!("{} {:?} {:+.4}", Iso(a.t_ns), a.kind, a.size))
            .collect::<Vec<_>>()
    );
    let first = raised.first().expect("the gain change is seen");
    assert_eq!(first.kind, AlertKind::Scale);
    assert!(
        first.t_ns > at && first.text.contains(" X "),
        "{}",
        first.text
    );
    assert!((first.size - 0.03).abs() < 0.01, "slope {}", first.size);
}
