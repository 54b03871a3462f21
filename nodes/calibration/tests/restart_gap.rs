//! A node restarted from its state whose first sample since is later than the next it
//! expected raises one `gap` alert naming exactly the span it never received, however short.

use geomag_calibration::feed::batches;
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::time::{NANOS_PER_HOUR, NANOS_PER_SECOND};
use geomag_messages::{Alert, AlertKind, VariometerSample};

fn gaps(out: &[Output]) -> Vec<Alert> {
    out.iter()
        .filter_map(|o| match o {
            Output::Alert(a) if a.kind == AlertKind::Gap => Some(a.clone()),
            _ => None,
        })
        .collect()
}

/// Two hours at 1 Hz; the node saved and restored after the first hour, then fed from
/// `resume` on.
fn restarted(skip: usize) -> (Vec<Output>, Vec<VariometerSample>) {
    let mut scenario = Scenario::paper_case(41);
    scenario.duration_ns = 2 * NANOS_PER_HOUR;
    let samples: Vec<VariometerSample> = scenario.variometer_samples().collect();
    let half = samples.len() / 2;
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut out = Vec::new();
    for batch in batches(samples[..half].iter().copied(), 60, "SIM", "L") {
        node.on_variometer(batch, &mut out);
    }
    let state = node.save_state();
    let mut node = Calibrator::restore(CalibratorSettings::default(), &state).unwrap();
    let mut out = Vec::new();
    // The publishers' caches deliver again what the state holds, then the rest.
    for batch in batches(
        samples[half - 120..half]
            .iter()
            .chain(&samples[half + skip..])
            .copied(),
        60,
        "SIM",
        "L",
    ) {
        node.on_variometer(batch, &mut out);
    }
    (out, samples)
}

#[test]
fn a_restart_past_a_hole_names_exactly_the_hole() {
    let (out, samples) = restarted(30);
    let half = samples.len() / 2;
    let alerts = gaps(&out);
    assert_eq!(alerts.len(), 1, "{alerts:?}");
    let gap = &alerts[0];
    assert_eq!(
        gap.span_ns,
        Some([samples[half].t_ns, samples[half + 30].t_ns])
    );
    assert_eq!(gap.size, 30.0);
    assert_eq!(gap.stream.as_deref(), Some("geomag/SIM/variometer/L"));
    assert!(gap.text.contains("never reached it"), "{}", gap.text);
    assert_eq!(
        samples[half + 30].t_ns - samples[half].t_ns,
        30 * NANOS_PER_SECOND
    );
}

#[test]
fn a_restart_with_nothing_missing_raises_no_gap() {
    let (out, _) = restarted(0);
    assert_eq!(gaps(&out), Vec::<Alert>::new());
}
