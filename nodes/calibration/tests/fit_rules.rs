//! The refusal rule, the offsets-only fallback, quiet windows and detection verdicts.

use geomag_calibration::detection::detect;
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{baseline, fit, FitSettings, InUse, SpotPair, IDENTITY};
use geomag_messages::time::NANOS_PER_DAY;
use geomag_messages::{Model, Refusal, Verdict};

#[test]
fn a_short_window_is_refused_and_falls_back_to_offsets() {
    let scenario = Scenario::paper_case(5);
    let pairs = scenario.spot_pairs();
    let previous = fit(&pairs, None, &FitSettings::new()).unwrap();
    let short = &pairs[..10];
    let fitted = fit(short, Some(&InUse::of_fit(&previous)), &FitSettings::new()).unwrap();
    assert_eq!(fitted.model, Model::OffsetsOnly);
    assert_eq!(
        fitted.refusal,
        Some(Refusal::TooFewSpots { got: 10, need: 24 })
    );
    assert_eq!(
        fitted.matrix, previous.matrix,
        "the previous matrix is kept"
    );
    for c in 0..3 {
        for j in 0..3 {
            let (kept, published) = (
                previous.std_error_matrix[c][j],
                fitted.std_error_matrix[c][j],
            );
            assert!(
                (kept - published).abs() <= 1e-12 * kept,
                "the kept matrix's standard errors, as its covariance: {published} vs {kept}"
            );
        }
    }
    for c in 0..3 {
        assert!(
            (fitted.offset[c] - previous.offset[c]).abs() < 5.0 * fitted.std_error_offset[c] + 0.5
        );
    }
    let first = fit(short, None, &FitSettings::new()).unwrap();
    assert_eq!(
        first.matrix, IDENTITY,
        "without a previous matrix the identity is used"
    );
    assert!(first
        .refusal
        .unwrap()
        .to_string()
        .contains("too few spots: 10 kept after the robust rule, 24 needed"));
}

#[test]
fn a_rank_deficient_window_is_refused_as_degenerate() {
    // The variometer's W stays constant: the design has rank 2.
    let scenario = Scenario::paper_case(6);
    let pairs: Vec<SpotPair> = scenario
        .spot_pairs()
        .into_iter()
        .map(|mut p| {
            p.variometer[2] = 123.0;
            p
        })
        .collect();
    let fitted = fit(&pairs, None, &FitSettings::new()).unwrap();
    assert_eq!(fitted.model, Model::OffsetsOnly);
    match fitted.refusal {
        Some(Refusal::IllConditioned {
            condition_number,
            limit,
        }) => {
            assert!(condition_number > limit, "{condition_number}");
        }
        other => panic!("expected a degenerate design, got {other:?}"),
    }
    // Nearly collinear: W follows U to 1e-6.
    let pairs: Vec<SpotPair> = scenario
        .spot_pairs()
        .into_iter()
        .map(|mut p| {
            p.variometer[2] = p.variometer[0] * 0.5 + 1e-6 * (p.t_ns % 7) as f64;
            p
        })
        .collect();
    let fitted = fit(&pairs, None, &FitSettings::new()).unwrap();
    assert!(
        matches!(fitted.refusal, Some(Refusal::IllConditioned { .. })),
        "{:?}",
        fitted.refusal
    );
}

#[test]
fn a_quiet_window_has_large_coefficient_errors_but_a_small_field_uncertainty() {
    let mut scenario = Scenario::paper_case(8);
    scenario.duration_ns = NANOS_PER_DAY;
    scenario.field.storms.clear();
    scenario.field.daily_amplitude_nt = [4.0, 4.0, 2.0];
    for p in &mut scenario.field.pulsations {
        p.amplitude_nt = p.amplitude_nt.map(|a| a * 0.5);
    }
    let fitted = fit(&scenario.spot_pairs(), None, &FitSettings::new()).unwrap();
    let largest_se = fitted
        .std_error_matrix
        .iter()
        .flatten()
        .copied()
        .fold(0.0, f64::max);
    assert!(
        largest_se > 0.02,
        "coefficient SEs {:?}",
        fitted.std_error_matrix
    );
    for c in 0..3 {
        assert!(
            fitted.field_uncertainty[c] < 0.5,
            "field uncertainty {:?}",
            fitted.field_uncertainty
        );
    }
    assert_eq!(fitted.model, Model::Full, "{:?}", fitted.refusal);
    // A tight limit refuses it, naming the uncertainty.
    let strict = FitSettings::new()
        .with_max_field_uncertainty_nt(0.01)
        .unwrap();
    let refused = fit(&scenario.spot_pairs(), None, &strict).unwrap();
    assert!(
        matches!(refused.refusal, Some(Refusal::FieldUncertainty { .. })),
        "{:?}",
        refused.refusal
    );
    assert_eq!(refused.model, Model::OffsetsOnly);
}

#[test]
fn settings_validate_their_ranges() {
    assert!(FitSettings::new().with_min_spots(4).is_err());
    assert!(FitSettings::new().with_max_condition(0.5).is_err());
    assert!(FitSettings::new()
        .with_max_field_uncertainty_nt(0.0)
        .is_err());
    assert!(fit(&[], None, &FitSettings::new()).is_err());
}

/// Four days with a 400 nT storm: enough variation on every component to resolve slopes of 1 %
/// with the Dourbes spot scatter (a quiet window gives `undetermined`, as it should).
fn stormy(seed: u64) -> Scenario {
    let mut scenario = Scenario::paper_case(seed);
    scenario.field.storms[0].depth_nt = 400.0;
    scenario
}

fn verdicts(matrix: [[f64; 3]; 3]) -> [Verdict; 3] {
    let scenario = stormy(21).with_matrix(matrix);
    let pairs = scenario.spot_pairs();
    let v: Vec<[f64; 3]> = pairs.iter().map(|p| p.variometer).collect();
    let b: Vec<[f64; 3]> = pairs
        .iter()
        .map(|p| baseline::before(&p.spot, &p.variometer))
        .collect();
    let w: Vec<[f64; 3]> = pairs.iter().map(|p| p.weights()).collect();
    detect(&v, &b, &w).map(|d| d.verdict)
}

#[test]
fn detection_names_scale_orientation_and_ok() {
    let scale_on_y = [[1.0, 0.0, 0.0], [0.0, 1.02, 0.0], [0.0, 0.0, 1.0]];
    assert_eq!(
        verdicts(scale_on_y),
        [Verdict::Ok, Verdict::Scale, Verdict::Ok]
    );
    let about_z = Scenario::rotation(0.0, 0.0, 3.0);
    assert_eq!(
        verdicts(about_z),
        [Verdict::Orientation, Verdict::Orientation, Verdict::Ok]
    );
    assert_eq!(verdicts(IDENTITY), [Verdict::Ok, Verdict::Ok, Verdict::Ok]);
}

#[test]
fn after_calibration_the_baselines_no_longer_correlate() {
    let scenario = stormy(22);
    let pairs = scenario.spot_pairs();
    let fitted = fit(&pairs, None, &FitSettings::new()).unwrap();
    let v: Vec<[f64; 3]> = pairs.iter().map(|p| p.variometer).collect();
    let w: Vec<[f64; 3]> = pairs.iter().map(|p| p.weights()).collect();
    let before: Vec<[f64; 3]> = pairs
        .iter()
        .map(|p| baseline::before(&p.spot, &p.variometer))
        .collect();
    let after: Vec<[f64; 3]> = pairs
        .iter()
        .map(|p| baseline::after(&p.spot, &fitted.matrix, &p.variometer))
        .collect();
    assert!(detect(&v, &before, &w)
        .iter()
        .all(|d| d.verdict == Verdict::Orientation));
    for d in detect(&v, &after, &w) {
        assert!(
            matches!(d.verdict, Verdict::Ok | Verdict::Undetermined),
            "{d:?}"
        );
        assert!(d.slopes.iter().all(|s| s.abs() < 1e-9), "{d:?}");
    }
}

#[test]
fn a_quiet_day_is_undetermined_rather_than_ok() {
    let mut scenario = Scenario::paper_case(23).with_matrix(IDENTITY);
    scenario.duration_ns = NANOS_PER_DAY;
    scenario.field.storms.clear();
    let pairs = scenario.spot_pairs();
    let v: Vec<[f64; 3]> = pairs.iter().map(|p| p.variometer).collect();
    let b: Vec<[f64; 3]> = pairs
        .iter()
        .map(|p| baseline::before(&p.spot, &p.variometer))
        .collect();
    let w: Vec<[f64; 3]> = pairs.iter().map(|p| p.weights()).collect();
    assert!(detect(&v, &b, &w)
        .iter()
        .any(|d| d.verdict == Verdict::Undetermined));
}
