//! The science guards (docs/guide.md, "Concepts": "Refusal and fallback", "Robust rule, before
//! counting", "Out-of-sample checks"), through the calibration node's own path: batches, pairing, the
//! window, the robust rule, the determinacy rule.

use crate::common::{alerts, diagnostics, draw, matrices, run};
use geomag_calibration::decompose::std_errors;
use geomag_calibration::lsq::prediction_std_error_at;
use geomag_calibration::simulate::{Scenario, Storm};
use geomag_calibration::{fit, FitSettings, Output};
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_HOUR};
use geomag_messages::{
    AlertKind, BaselineStatus, CalibrationMatrix, Decomposition, Model, Refusal, Verdict,
};
use std::sync::OnceLock;

const EXCURSION_NT: f64 = 100.0;

fn multiply(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// The true calibration of an instrument, written out here (not the library's `compose`):
/// `A = Rz(γ)·Ry(β)·Rx(α)·U·diag(k)`, U unit upper triangular with the tangents of the
/// non-orthogonality angles.
fn true_matrix(d: &Decomposition) -> [[f64; 3]; 3] {
    let (sa, ca) = d.alpha_deg.to_radians().sin_cos();
    let (sb, cb) = d.beta_deg.to_radians().sin_cos();
    let (sg, cg) = d.gamma_deg.to_radians().sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]];
    let ry = [[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]];
    let rz = [[cg, -sg, 0.0], [sg, cg, 0.0], [0.0, 0.0, 1.0]];
    let [n12, n13, n23] = d.non_orthogonality_deg.map(|n| n.to_radians().tan());
    let u = [[1.0, n12, n13], [0.0, 1.0, n23], [0.0, 0.0, 1.0]];
    let k = d.scale;
    let scale = [[k[0], 0.0, 0.0], [0.0, k[1], 0.0], [0.0, 0.0, k[2]]];
    multiply(&multiply(&multiply(&rz, &ry), &multiply(&rx, &u)), &scale)
}

/// A fault-free session: a random instrument, quiet (no storm) for odd seeds and disturbed
/// (a storm of 80–300 nT) for even ones.
fn fault_free(seed: u64) -> (Scenario, Decomposition) {
    let u = |k: u64, lo: f64, hi: f64| lo + (hi - lo) * draw(seed, k);
    let truth = Decomposition {
        scale: [u(1, 0.95, 1.05), u(2, 0.95, 1.05), u(3, 0.95, 1.05)],
        alpha_deg: u(4, -5.0, 5.0),
        beta_deg: u(5, -5.0, 5.0),
        gamma_deg: u(6, -20.0, 20.0),
        non_orthogonality_deg: [u(7, -0.5, 0.5), u(8, -0.5, 0.5), u(9, -0.5, 0.5)],
        reflection: false,
    };
    let mut scenario = Scenario::paper_case(3000 + seed).with_matrix(true_matrix(&truth));
    scenario.field.storms = if seed.is_multiple_of(2) {
        vec![Storm {
            onset_ns: scenario.start_ns + (u(10, 0.5, 3.0) * NANOS_PER_DAY as f64) as i64,
            depth_nt: u(11, 80.0, 300.0),
            recovery_hours: u(12, 8.0, 30.0),
        }]
    } else {
        Vec::new()
    };
    (scenario, truth)
}

/// The corrected field's error of `matrix` at ±E along each axis from `centre`, over its
/// predicted σ: `(error, σ)` per component, axis and sign.
fn excursion_errors(
    matrix: &CalibrationMatrix,
    scenario: &Scenario,
    centre: [f64; 3],
    at_ns: i64,
) -> Vec<(f64, f64)> {
    let truth = &scenario.variometer;
    let offset = matrix.offset_at(at_ns);
    let mut errors = Vec::new();
    for c in 0..3 {
        for k in 0..3 {
            for sign in [-1.0, 1.0] {
                let mut x = centre;
                x[k] += sign * EXCURSION_NT;
                let fitted: f64 =
                    (0..3).map(|j| matrix.matrix[c][j] * x[j]).sum::<f64>() + offset[c];
                let true_value: f64 =
                    (0..3).map(|j| truth.matrix[c][j] * x[j]).sum::<f64>() + truth.offset_nt[c];
                let sigma = prediction_std_error_at(&matrix.covariance[c], x);
                errors.push((fitted - true_value, sigma));
            }
        }
    }
    errors
}

/// The mean variometer value of the spots a matrix used, from the node's baselines
/// (v = spot − before, the spot being the simulator's).
fn window_mean(out: &[Output], scenario: &Scenario, matrix: &CalibrationMatrix) -> [f64; 3] {
    let spots: std::collections::HashMap<i64, [f64; 3]> =
        scenario.spots().iter().map(|s| (s.t_ns, s.xyz)).collect();
    let mut sum = [0.0; 3];
    let mut n = 0.0;
    for o in out {
        let Output::Baseline(b) = o else { continue };
        let inside = matrix.window_ns[0] <= b.t_ns && b.t_ns <= matrix.window_ns[1];
        if inside
            && matches!(b.status, BaselineStatus::Used | BaselineStatus::Rejected)
            && !matrix.spots_rejected_ns.contains(&b.t_ns)
        {
            let spot = spots[&b.t_ns];
            for j in 0..3 {
                sum[j] += spot[j] - b.before[j];
            }
            n += 1.0;
        }
    }
    sum.map(|s| s / n)
}

/// The 0.001 and 0.999 quantiles of sqrt(χ²_k / k) (Wilson–Hilferty).
fn rms_interval(k: usize) -> (f64, f64) {
    let k = k as f64;
    let a = 2.0 / (9.0 * k);
    let q = |z: f64| (1.0 - a + z * a.sqrt()).powi(3).sqrt();
    (q(-3.090_232), q(3.090_232))
}

struct SessionResult {
    /// (error, σ) at ±100 nT per component, axis and sign.
    field: Vec<(f64, f64)>,
    /// (fitted − truth, SE) of the nine decomposition numbers.
    decomposition: Vec<(f64, f64)>,
    /// Alerts of kinds jump, drift, scale, orientation raised: kind and text.
    false_alarms: Vec<(AlertKind, String)>,
    model: Model,
}

/// Fifty fault-free 4-day sessions through the node, computed once for the tests below.
fn fault_free_sessions() -> &'static [SessionResult] {
    static RESULTS: OnceLock<Vec<SessionResult>> = OnceLock::new();
    RESULTS.get_or_init(|| {
        (0..50)
            .map(|seed| {
                let (scenario, truth) = fault_free(seed);
                let out = run(&scenario);
                let last = *matrices(&out).last().expect("a matrix");
                let centre = window_mean(&out, &scenario, last);
                let end = scenario.start_ns + scenario.duration_ns;
                let field = excursion_errors(last, &scenario, centre, end);
                let se = std_errors(&last.matrix, &last.covariance);
                let d = &last.decomposition;
                let wrap = |x: f64| (x + 180.0).rem_euclid(360.0) - 180.0;
                let decomposition = vec![
                    (d.scale[0] - truth.scale[0], se.scale[0]),
                    (d.scale[1] - truth.scale[1], se.scale[1]),
                    (d.scale[2] - truth.scale[2], se.scale[2]),
                    (wrap(d.alpha_deg - truth.alpha_deg), se.alpha_deg),
                    (wrap(d.beta_deg - truth.beta_deg), se.beta_deg),
                    (wrap(d.gamma_deg - truth.gamma_deg), se.gamma_deg),
                    (
                        d.non_orthogonality_deg[0] - truth.non_orthogonality_deg[0],
                        se.non_orthogonality_deg[0],
                    ),
                    (
                        d.non_orthogonality_deg[1] - truth.non_orthogonality_deg[1],
                        se.non_orthogonality_deg[1],
                    ),
                    (
                        d.non_orthogonality_deg[2] - truth.non_orthogonality_deg[2],
                        se.non_orthogonality_deg[2],
                    ),
                ];
                let false_alarms = [
                    AlertKind::Jump,
                    AlertKind::Drift,
                    AlertKind::Scale,
                    AlertKind::Orientation,
                ]
                .into_iter()
                .flat_map(|k| alerts(&out, k))
                .filter(|a| !a.cleared)
                .map(|a| (a.kind, format!("seed {seed}: {}", a.text)))
                .collect();
                SessionResult {
                    field,
                    decomposition,
                    false_alarms,
                    model: last.model,
                }
            })
            .collect()
    })
}

fn pooled_rms(pairs: impl Iterator<Item = (f64, f64)>) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0);
    for (error, sigma) in pairs {
        assert!(sigma.is_finite() && sigma > 0.0, "σ {sigma}");
        sum += (error / sigma).powi(2);
        n += 1;
    }
    ((sum / n as f64).sqrt(), n)
}

#[test]
fn the_published_covariance_is_honest_over_fifty_sessions() {
    let sessions = fault_free_sessions();
    let full = sessions.iter().filter(|s| s.model == Model::Full).count();
    let (field_rms, n) = pooled_rms(sessions.iter().flat_map(|s| s.field.iter().copied()));
    // The six excursions of one component are combinations of its four parameters' errors:
    // at least one independent normal each, so the interval is taken for 3 per session.
    let (lo, hi) = rms_interval(3 * sessions.len());
    println!(
        "{} sessions ({full} ending on a full matrix): corrected-field error at ±{EXCURSION_NT} nT over its predicted σ, RMS {field_rms:.3} over {n} values; χ² 0.001–0.999 interval [{lo:.3}, {hi:.3}]",
        sessions.len()
    );
    assert!((lo..=hi).contains(&field_rms), "field z RMS {field_rms}");
    let (decomposition_rms, n) = pooled_rms(
        sessions
            .iter()
            .flat_map(|s| s.decomposition.iter().copied()),
    );
    // Nine numbers from one matrix: at least one independent normal per session.
    let (lo, hi) = rms_interval(sessions.len());
    println!(
        "decomposition (scale, angles, non-orthogonality) minus truth over its SE: RMS {decomposition_rms:.3} over {n} values; interval [{lo:.3}, {hi:.3}]"
    );
    assert!(
        (lo..=hi).contains(&decomposition_rms),
        "decomposition z RMS {decomposition_rms}"
    );
}

/// The expected false alarms (monitor.rs, "False alarms"): jumps and drifts at most 0.36 per
/// station-year each, so none in 200 station-days; the §2 detection on the innovations tests
/// nine slopes at 4 SE against one day of spots (44 degrees of freedom: P(|t| > 4) ≈ 2.4·10⁻⁴
/// per slope and day), about 0.4 in 200 station-days: at most 2 are accepted.
#[test]
fn fifty_fault_free_sessions_raise_no_more_false_alarms_than_expected() {
    let sessions = fault_free_sessions();
    let kinds = |kind: AlertKind| -> Vec<&String> {
        sessions
            .iter()
            .flat_map(|s| s.false_alarms.iter())
            .filter(|(k, _)| *k == kind)
            .map(|(_, text)| text)
            .collect()
    };
    let (jumps, drifts) = (kinds(AlertKind::Jump), kinds(AlertKind::Drift));
    let mut detection = kinds(AlertKind::Scale);
    detection.extend(kinds(AlertKind::Orientation));
    println!(
        "over 200 station-days: {} jumps, {} drifts, {} scale or orientation alerts {detection:#?}",
        jumps.len(),
        drifts.len(),
        detection.len()
    );
    assert!(jumps.is_empty(), "{jumps:#?}");
    assert!(drifts.is_empty(), "{drifts:#?}");
    assert!(detection.len() <= 2, "{detection:#?}");
}

/// Eight days: a storm of 350 nT on the first, quiet days after. The 4-day window that ends
/// on quiet days cannot determine the matrix; the storm's matrix stays in use.
#[test]
fn a_quiet_window_does_not_replace_a_storm_determined_matrix() {
    let mut scenario = Scenario::paper_case(61);
    scenario.duration_ns = 8 * NANOS_PER_DAY;
    scenario.field.storms = vec![Storm {
        onset_ns: scenario.start_ns + 20 * NANOS_PER_HOUR,
        depth_nt: 350.0,
        recovery_hours: 10.0,
    }];
    scenario.field.daily_amplitude_nt = [2.0, 2.0, 1.0];
    for p in &mut scenario.field.pulsations {
        p.amplitude_nt = p.amplitude_nt.map(|a| 0.2 * a);
    }
    let out = run(&scenario);
    let all = matrices(&out);
    let last = *all.last().expect("a matrix");
    let end = scenario.start_ns + scenario.duration_ns;
    let centre = window_mean(&out, &scenario, last);
    let errors = excursion_errors(last, &scenario, centre, end);
    let worst_ratio = errors.iter().map(|(e, s)| e.abs() / s).fold(0.0, f64::max);
    let worst_error = errors.iter().map(|(e, _)| e.abs()).fold(0.0, f64::max);
    // The quiet days alone, fitted from scratch.
    let quiet: Vec<_> = scenario
        .spot_pairs()
        .into_iter()
        .filter(|p| p.t_ns > end - 4 * NANOS_PER_DAY)
        .collect();
    let alone = fit(&quiet, None, &FitSettings::new()).unwrap();
    println!(
        "matrix in use at the end: seq {} {} ({}), excursion σ {:.3?} nT, true error at ±100 nT up to {worst_error:.3} nT ({worst_ratio:.2} σ); the quiet days alone: excursion σ {:.3?} nT",
        last.seq,
        last.model.as_str(),
        last.refusal.as_ref().map_or("no refusal".to_string(), |r| r.to_string()),
        last.excursion_uncertainty,
        alone.excursion_uncertainty
    );
    assert!(
        last.worst_excursion_uncertainty() < 1.0,
        "{:?}",
        last.excursion_uncertainty
    );
    assert!(worst_ratio <= 3.0, "true error {worst_ratio} σ");
    let alone_worst = alone
        .excursion_uncertainty
        .iter()
        .copied()
        .fold(0.0, f64::max);
    assert!(
        alone_worst > 3.0 * last.worst_excursion_uncertainty() && alone_worst > 1.0,
        "quiet fit {alone_worst} nT"
    );
    assert!(
        matches!(last.refusal, Some(Refusal::Undetermined { .. })),
        "{:?}",
        last.refusal
    );
}

/// 24 spots with one 10 nT blunder: the robust rule runs before the count, so the blunder is
/// rejected, 23 remain (refused for count) and the offsets-only fit is made without it.
#[test]
fn a_blunder_at_the_minimum_count_is_rejected_before_counting() {
    let scenario = Scenario::paper_case(5);
    let mut pairs = scenario.spot_pairs()[..24].to_vec();
    pairs[7].spot[0] += 10.0;
    let fitted = fit(&pairs, None, &FitSettings::new()).unwrap();
    assert_eq!(fitted.model, Model::OffsetsOnly);
    assert_eq!(
        fitted.refusal,
        Some(Refusal::TooFewSpots { got: 23, need: 24 })
    );
    let rejected: Vec<i64> = fitted.rejected.iter().map(|r| r.t_ns).collect();
    assert_eq!(rejected, vec![pairs[7].t_ns]);
    assert!(!fitted.used_ns.contains(&pairs[7].t_ns));
    // Offsets on the identity: the mean of spot − v over the 23 kept spots.
    for c in 0..3 {
        let kept: Vec<f64> = pairs
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != 7)
            .map(|(_, p)| p.spot[c] - p.variometer[c])
            .collect();
        let mean = kept.iter().sum::<f64>() / kept.len() as f64;
        assert!(
            (fitted.offset[c] - mean).abs() < 1e-9,
            "component {c}: {} vs {mean}",
            fitted.offset[c]
        );
    }
}

fn innovations_session(gain_change: bool) -> (Vec<Output>, Scenario) {
    let mut scenario = Scenario::paper_case(71);
    // The last day's spots (the innovations' window) all follow the change.
    scenario.duration_ns = 8 * NANOS_PER_DAY;
    scenario.field.storms = vec![
        Storm {
            onset_ns: scenario.start_ns + 30 * NANOS_PER_HOUR,
            depth_nt: 200.0,
            recovery_hours: 16.0,
        },
        Storm {
            onset_ns: scenario.start_ns + 7 * NANOS_PER_DAY + 4 * NANOS_PER_HOUR,
            depth_nt: 200.0,
            recovery_hours: 16.0,
        },
    ];
    // Variations on every component with shapes of their own, so that one day of spots
    // resolves the three slopes (a storm alone moves the components nearly together).
    for p in &mut scenario.field.pulsations {
        p.amplitude_nt = p.amplitude_nt.map(|a| 8.0 * a);
    }
    if gain_change {
        let mut changed = scenario.variometer.matrix;
        for j in 0..3 {
            changed[2][j] *= 1.03;
        }
        scenario.variometer.matrix_change = Some((scenario.start_ns + 7 * NANOS_PER_DAY, changed));
    }
    (run(&scenario), scenario)
}

#[test]
fn innovations_see_a_gain_change_the_in_sample_baselines_cannot() {
    let (out, _) = innovations_session(false);
    let last = *diagnostics(&out).last().unwrap();
    let innovations = last.innovations.expect("innovations after a week");
    println!(
        "correct variometer: innovations {:?}, after {:?}",
        innovations.map(|d| d.verdict),
        last.after.map(|d| d.verdict)
    );
    // A day of spots does not resolve the slopes to INTERMAGNET's tolerances (0.25 %, 2 mrad)
    // with the matrices' own uncertainty added: undetermined at worst, never an error.
    assert!(innovations
        .iter()
        .all(|d| matches!(d.verdict, Verdict::Ok | Verdict::Undetermined)));

    let (out, _) = innovations_session(true);
    let last = *diagnostics(&out).last().unwrap();
    let innovations = last.innovations.expect("innovations after a week");
    println!(
        "3 % gain change in Z after a week: innovations {:?} (Z slopes {:+.4?}), in-sample after {:?} (Z slopes {:+.4?})",
        innovations.map(|d| d.verdict),
        innovations[2].slopes,
        last.after.map(|d| d.verdict),
        last.after[2].slopes
    );
    assert_eq!(innovations[2].verdict, Verdict::Scale);
    assert_eq!(last.after[2].verdict, Verdict::Ok);
}

/// A logger glitch (one extra sample 1 ms after another) carries no information: the gap
/// tolerance comes from the median step, so the session's spots stay covered and its matrices
/// are those of the clean record.
#[test]
fn one_extra_sample_1_ms_after_another_changes_nothing() {
    use geomag_calibration::feed::{batches, merged};
    use geomag_calibration::{Calibrator, CalibratorSettings};
    let mut scenario = Scenario::paper_case(81);
    scenario.duration_ns = 2 * NANOS_PER_DAY;
    let spots = scenario.spots();
    let clean: Vec<_> = scenario.variometer_samples().collect();
    let mut glitched = clean.clone();
    let mut extra = glitched[3600];
    extra.t_ns += 1_000_000;
    glitched.insert(3601, extra);
    let outputs = |samples: Vec<geomag_messages::VariometerSample>| {
        let mut node = Calibrator::new(CalibratorSettings::default());
        let mut out = Vec::new();
        for record in merged(
            batches(samples, 60, &scenario.station, &scenario.sensor),
            spots.clone(),
        ) {
            node.on_record(record, &mut out);
        }
        node.flush(&mut out);
        (
            matrices(&out).into_iter().cloned().collect::<Vec<_>>(),
            node.stats().spots_uncovered,
        )
    };
    let (clean_matrices, clean_uncovered) = outputs(clean);
    let (glitched_matrices, glitched_uncovered) = outputs(glitched);
    assert_eq!((clean_uncovered, glitched_uncovered), (0, 0));
    assert_eq!(clean_matrices.len(), glitched_matrices.len());
    let last = |m: &[CalibrationMatrix]| m.last().unwrap().clone();
    let (a, b) = (last(&clean_matrices), last(&glitched_matrices));
    assert_eq!(a.spots_used, b.spots_used);
    for c in 0..3 {
        for j in 0..3 {
            assert!(
                (a.matrix[c][j] - b.matrix[c][j]).abs() <= 0.1 * a.std_error_matrix[c][j],
                "matrix[{c}][{j}]"
            );
        }
    }
}
