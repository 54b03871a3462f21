//! Simulated sessions through the calibration node, shared by the node-level suites.
#![allow(dead_code)] // Each suite uses what it needs.

use geomag_calibration::feed::{batches, merged, Record};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::{
    AbsoluteSpot, Alert, AlertKind, CalibrationMatrix, Diagnostic, VariometerSample,
};

/// The variometer at one sample a minute plus the two samples around each spot: the node
/// pairs spots exactly as from the full 1 Hz stream, and the corrected field is checked at
/// every minute.
pub fn feed(scenario: &Scenario) -> Vec<Record> {
    feed_with_spots(scenario, scenario.spots())
}

/// [`feed`] with other spots than the scenario's own (their noise drawn by the suite).
pub fn feed_with_spots(scenario: &Scenario, spots: Vec<AbsoluteSpot>) -> Vec<Record> {
    let interval = scenario.sample_interval_ns;
    let mut indexes: Vec<u64> = (0..scenario.sample_count()).step_by(60).collect();
    for spot in &spots {
        let k = ((spot.t_ns - scenario.start_ns) / interval) as u64;
        indexes.extend([k, k + 1]);
    }
    indexes.sort_unstable();
    indexes.dedup();
    let samples: Vec<VariometerSample> = indexes
        .iter()
        .map(|k| scenario.variometer_sample(*k))
        .collect();
    merged(
        batches(samples, 60, &scenario.station, &scenario.sensor),
        spots,
    )
    .collect()
}

/// splitmix64: a suite's own draws (instrument parameters, noise), uniform in [0, 1).
pub fn draw(seed: u64, k: u64) -> f64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(k.wrapping_mul(0xD1B5_4A32_D192_ED03));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// A whole session through a node with `settings`; everything it published.
pub fn run_with(scenario: &Scenario, settings: CalibratorSettings) -> Vec<Output> {
    let mut node = Calibrator::new(settings);
    let mut out = Vec::new();
    for record in feed(scenario) {
        node.on_record(record, &mut out);
    }
    node.flush(&mut out);
    out
}

/// A whole session through a node with the default settings.
pub fn run(scenario: &Scenario) -> Vec<Output> {
    run_with(scenario, CalibratorSettings::default())
}

/// The alerts of one kind.
pub fn alerts(out: &[Output], kind: AlertKind) -> Vec<&Alert> {
    out.iter()
        .filter_map(|o| match o {
            Output::Alert(a) if a.kind == kind => Some(a),
            _ => None,
        })
        .collect()
}

/// The matrices, in publication order.
pub fn matrices(out: &[Output]) -> Vec<&CalibrationMatrix> {
    out.iter()
        .filter_map(|o| match o {
            Output::Matrix(m) => Some(m),
            _ => None,
        })
        .collect()
}

/// The diagnostics, in publication order.
pub fn diagnostics(out: &[Output]) -> Vec<&Diagnostic> {
    out.iter()
        .filter_map(|o| match o {
            Output::Diagnostic(d) => Some(d),
            _ => None,
        })
        .collect()
}

/// The largest |corrected − truth| per component over the samples from `from` on.
pub fn worst_error_after(scenario: &Scenario, out: &[Output], from: i64) -> [f64; 3] {
    let mut worst = [0.0_f64; 3];
    for o in out {
        let Output::Corrected(batch) = o else {
            continue;
        };
        for s in batch.samples.iter().filter(|s| s.t_ns >= from) {
            let truth = scenario.true_field(s.t_ns);
            for c in 0..3 {
                worst[c] = worst[c].max((s.xyz[c] - truth[c]).abs());
            }
        }
    }
    worst
}

/// The χ² interval (0.001–0.999) of a mean of `n` squared standard normals
/// (Wilson–Hilferty).
pub fn chi2_mean_interval(n: usize) -> (f64, f64) {
    let n = n as f64;
    let q = |z: f64| (1.0 - 2.0 / (9.0 * n) + z * (2.0 / (9.0 * n)).sqrt()).powi(3);
    (q(-3.090), q(3.090))
}
