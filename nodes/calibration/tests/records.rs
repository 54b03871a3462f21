//! Real records at the calibration node (docs/guide.md, "Concepts": "Pairing"): the glitches a
//! logger makes, fed at 1 Hz through the node as the bus delivers them.
//!
//! Glitches that carry no information (a duplicated time, one sample 1 ms after another, a
//! sample out of order, an isolated missing value) leave the calibration as the clean record
//! gives it: the same spots used and every coefficient within 0.1 standard error. Holes longer
//! than the gap-alert duration raise a `gap` alert; a spike at a spot instant makes that spot
//! uncovered with reason `spike`.

use crate::common::{alerts, matrices};
use geomag_calibration::feed::{batches, merged};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_SECOND};
use geomag_messages::{
    AlertKind, BaselinePoint, BaselineStatus, CalibrationMatrix, UncoveredReason, VariometerSample,
};

/// One day of the paper's case at 1 Hz (48 spots).
fn scenario() -> Scenario {
    let mut s = Scenario::paper_case(83);
    s.duration_ns = NANOS_PER_DAY;
    s
}

struct Outcome {
    matrices: Vec<CalibrationMatrix>,
    baselines: Vec<BaselinePoint>,
    out: Vec<Output>,
}

fn run(scenario: &Scenario, samples: Vec<VariometerSample>) -> Outcome {
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut out = Vec::new();
    for record in merged(
        batches(samples, 60, &scenario.station, &scenario.sensor),
        scenario.spots(),
    ) {
        node.on_record(record, &mut out);
    }
    node.flush(&mut out);
    Outcome {
        matrices: matrices(&out).into_iter().cloned().collect(),
        baselines: out
            .iter()
            .filter_map(|o| match o {
                Output::Baseline(b) => Some(b.clone()),
                _ => None,
            })
            .collect(),
        out,
    }
}

/// The index of the sample at a spot's instant.
fn index_at(scenario: &Scenario, t_ns: i64) -> usize {
    ((t_ns - scenario.start_ns) / scenario.sample_interval_ns) as usize
}

/// The same spots used, and the final matrix's coefficients within 0.1 SE of the clean one's.
fn assert_same_calibration(clean: &Outcome, other: &Outcome, case: &str) {
    let used = |o: &Outcome| -> Vec<i64> {
        o.baselines
            .iter()
            .filter(|b| b.status == BaselineStatus::Used)
            .map(|b| b.t_ns)
            .collect()
    };
    assert_eq!(used(clean), used(other), "{case}: spots used");
    let (a, b) = (
        clean.matrices.last().expect("a matrix"),
        other.matrices.last().expect("a matrix"),
    );
    assert_eq!(a.model, b.model, "{case}");
    assert_eq!(a.spots_used, b.spots_used, "{case}");
    for c in 0..3 {
        for j in 0..3 {
            assert!(
                (a.matrix[c][j] - b.matrix[c][j]).abs() <= 0.1 * a.std_error_matrix[c][j],
                "{case}: matrix[{c}][{j}] {} vs {}",
                a.matrix[c][j],
                b.matrix[c][j]
            );
        }
        assert!(
            (a.offset[c] - b.offset[c]).abs() <= 0.1 * a.std_error_offset[c],
            "{case}: offset[{c}]"
        );
    }
}

#[test]
fn glitches_without_information_change_nothing() {
    let scenario = scenario();
    let clean: Vec<VariometerSample> = scenario.variometer_samples().collect();
    let reference = run(&scenario, clean.clone());
    assert_eq!(
        reference.matrices.last().unwrap().model,
        geomag_messages::Model::Full
    );
    let spot_index = index_at(&scenario, scenario.spots()[20].t_ns);
    let n = clean.len();
    type Glitch = Box<dyn Fn(&mut Vec<VariometerSample>)>;
    let one_ms_after = |at: usize| -> Glitch {
        Box::new(move |s: &mut Vec<VariometerSample>| {
            let mut extra = s[at];
            extra.t_ns += 1_000_000;
            s.insert(at + 1, extra);
        })
    };
    let cases: Vec<(&str, Glitch)> = vec![
        (
            "duplicated time",
            Box::new(|s| {
                let mut twin = s[40_000];
                twin.uvw[0] += 3.0;
                s.insert(40_001, twin);
            }),
        ),
        ("1 ms step at the start", one_ms_after(5)),
        ("1 ms step in the middle", one_ms_after(43_200)),
        ("1 ms step near the end", one_ms_after(n - 100)),
        (
            "a sample out of order",
            Box::new(|s| {
                let early = s[30_000];
                s.insert(30_010, early);
            }),
        ),
        (
            "isolated missing value at a spot instant",
            Box::new(move |s| s[spot_index].uvw[1] = f64::NAN),
        ),
        (
            "isolated missing value beside a spot instant",
            Box::new(move |s| s[spot_index + 1].uvw = [f64::NAN; 3]),
        ),
    ];
    for (case, glitch) in cases {
        let mut samples = clean.clone();
        glitch(&mut samples);
        let glitched = run(&scenario, samples);
        assert!(
            glitched
                .baselines
                .iter()
                .all(|b| b.status != BaselineStatus::Uncovered),
            "{case}: every spot covered"
        );
        assert!(alerts(&glitched.out, AlertKind::Gap).is_empty(), "{case}");
        assert_same_calibration(&reference, &glitched, case);
    }
}

#[test]
fn clock_jumps_and_fill_runs_are_holes_alerted_in_event_time() {
    let scenario = scenario();
    let clean: Vec<VariometerSample> = scenario.variometer_samples().collect();
    let spots = scenario.spots();
    // A 2 s step back: the repeated seconds are dropped, nothing is a hole.
    let mut back = clean.clone();
    let mut repeated: Vec<VariometerSample> = back[20_000..20_002].to_vec();
    for s in &mut repeated {
        s.uvw[2] += 1.0;
    }
    back.splice(20_002..20_002, repeated);
    let outcome = run(&scenario, back);
    assert!(alerts(&outcome.out, AlertKind::Gap).is_empty());
    assert!(outcome
        .baselines
        .iter()
        .all(|b| b.status != BaselineStatus::Uncovered));

    // A 1 h forward jump: the clock skips an hour of samples.
    let jump_at = index_at(&scenario, spots[10].t_ns) - 600;
    let mut jumped = clean.clone();
    jumped.drain(jump_at + 1..jump_at + 3600);
    let outcome = run(&scenario, jumped.clone());
    let gaps = alerts(&outcome.out, AlertKind::Gap);
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    let since = jumped[jump_at].t_ns;
    assert_eq!(
        gaps[0].span_ns,
        Some([since, since + 3600 * NANOS_PER_SECOND])
    );
    assert_eq!(gaps[0].size, 3599.0);
    assert_eq!(gaps[0].t_ns, since + 3600 * NANOS_PER_SECOND);
    assert_eq!(
        gaps[0].stream.as_deref(),
        Some(format!("geomag/{}/variometer/{}", scenario.station, scenario.sensor).as_str())
    );
    let in_hole: Vec<&BaselinePoint> = outcome
        .baselines
        .iter()
        .filter(|b| b.t_ns > since && b.t_ns < since + 3600 * NANOS_PER_SECOND)
        .collect();
    assert_eq!(in_hole.len(), 2);
    assert!(in_hole
        .iter()
        .all(|b| b.uncovered_reason == Some(UncoveredReason::Gap)));

    // Fill runs: 1 min is a hole of 61 s (alerted), and 1 h one of 3601 s with its spots
    // uncovered for missing values.
    for (length, spots_inside) in [(60, 0), (3600, 2)] {
        let from = index_at(&scenario, spots[30].t_ns) - 300;
        let mut filled = clean.clone();
        for s in &mut filled[from..from + length] {
            s.uvw = [f64::NAN; 3];
        }
        let outcome = run(&scenario, filled.clone());
        let gaps = alerts(&outcome.out, AlertKind::Gap);
        assert_eq!(gaps.len(), 1, "{length}: {gaps:?}");
        assert_eq!(gaps[0].size, length as f64, "{length}");
        let missing = outcome
            .baselines
            .iter()
            .filter(|b| b.uncovered_reason == Some(UncoveredReason::Missing))
            .count();
        assert_eq!(missing, spots_inside, "{length}");
    }
}

#[test]
fn a_spike_at_a_spot_uncovers_it_and_elsewhere_is_harmless() {
    let scenario = scenario();
    let clean: Vec<VariometerSample> = scenario.variometer_samples().collect();
    let reference = run(&scenario, clean.clone());
    let spot = scenario.spots()[25].t_ns;
    let mut at_spot = clean.clone();
    at_spot[index_at(&scenario, spot)].uvw[0] += 5000.0;
    let outcome = run(&scenario, at_spot);
    let uncovered: Vec<&BaselinePoint> = outcome
        .baselines
        .iter()
        .filter(|b| b.status == BaselineStatus::Uncovered)
        .collect();
    assert_eq!(uncovered.len(), 1);
    assert_eq!(uncovered[0].t_ns, spot);
    assert_eq!(uncovered[0].uncovered_reason, Some(UncoveredReason::Spike));
    let last = outcome.matrices.last().unwrap();
    assert_eq!(last.model, geomag_messages::Model::Full);
    assert_eq!(
        last.spots_used + 1,
        reference.matrices.last().unwrap().spots_used
    );

    // Away from every spot it reaches the corrected field only.
    let mut elsewhere = clean.clone();
    elsewhere[index_at(&scenario, spot) + 600].uvw[0] += 5000.0;
    let outcome = run(&scenario, elsewhere);
    assert_same_calibration(&reference, &outcome, "spike away from spots");
}
