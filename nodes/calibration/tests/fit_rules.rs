//! The refusal rule, the offsets-only fallback, quiet windows and detection verdicts.

use geomag_calibration::detection::{detect, settling_excursion};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{
    baseline, fit, plausibility, FitSettings, InUse, Plausibility, SpotPair, IDENTITY,
};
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
    // A 400 nT storm resolves Z's slopes (0.15 nT of scatter) within INTERMAGNET's tolerances;
    // X's slope on W (0.3 nT over 110 nT of W) stays undetermined: honest, never an error.
    let not_an_error = |v: Verdict| matches!(v, Verdict::Ok | Verdict::Undetermined);
    let scale_on_y = [[1.0, 0.0, 0.0], [0.0, 1.02, 0.0], [0.0, 0.0, 1.0]];
    let [x, y, z] = verdicts(scale_on_y);
    assert!(not_an_error(x), "{x:?}");
    assert_eq!((y, z), (Verdict::Scale, Verdict::Ok));
    let about_z = Scenario::rotation(0.0, 0.0, 3.0);
    assert_eq!(
        verdicts(about_z),
        [Verdict::Orientation, Verdict::Orientation, Verdict::Ok]
    );
    let [x, y, z] = verdicts(IDENTITY);
    assert!(not_an_error(x) && not_an_error(y), "{x:?} {y:?}");
    assert_eq!(z, Verdict::Ok);
}

/// The verdicts at INTERMAGNET's tolerances (0.25 % on scale, 2 mrad on orientation): a 0.3 %
/// scale error on Z resolved by a storm is `scale`; the same on quiet days is `undetermined`
/// (its SE leaves room for an error beyond the tolerance), with the span that would settle
/// it; a correct variometer through the storm is `ok` on Z.
#[test]
fn verdicts_hold_intermagnet_tolerances_with_their_uncertainty() {
    let session = |gain: f64, storm: bool| {
        let mut scenario =
            stormy(21).with_matrix([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, gain]]);
        if storm {
            // Variations on every component with shapes of their own.
            for p in &mut scenario.field.pulsations {
                p.amplitude_nt = p.amplitude_nt.map(|a| 8.0 * a);
            }
        } else {
            scenario.field.storms.clear();
        }
        let pairs = scenario.spot_pairs();
        let v: Vec<[f64; 3]> = pairs.iter().map(|p| p.variometer).collect();
        let b: Vec<[f64; 3]> = pairs
            .iter()
            .map(|p| baseline::before(&p.spot, &p.variometer))
            .collect();
        let w: Vec<[f64; 3]> = pairs.iter().map(|p| p.weights()).collect();
        let range = [0, 1, 2].map(|j| {
            v.iter()
                .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], u| {
                    [lo.min(u[j]), hi.max(u[j])]
                })
        });
        (detect(&v, &b, &w), range)
    };
    let (stormy_error, _) = session(1.003, true);
    assert_eq!(
        stormy_error[2].verdict,
        Verdict::Scale,
        "{:?}",
        stormy_error[2]
    );
    let (quiet_error, range) = session(1.003, false);
    assert_eq!(
        quiet_error[2].verdict,
        Verdict::Undetermined,
        "{:?}",
        quiet_error[2]
    );
    let settle = settling_excursion(&quiet_error, &range);
    let span_w = range[2][1] - range[2][0];
    assert!(
        settle[2].is_some_and(|s| s > span_w),
        "a wider W span settles it: {settle:?} vs {span_w:.1} nT"
    );
    let (stormy_correct, _) = session(1.0, true);
    assert_eq!(
        stormy_correct[2].verdict,
        Verdict::Ok,
        "{:?}",
        stormy_correct[2]
    );
    assert!(stormy_correct
        .iter()
        .all(|d| matches!(d.verdict, Verdict::Ok | Verdict::Undetermined)));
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

/// Plausibility with the uncertainty: a matrix 6° non-orthogonal is doubtful when its SE is
/// about 1° (poorly determined, as a quiet window leaves it) and implausible when it is 0.1°.
#[test]
fn plausibility_weighs_the_bound_against_the_standard_error() {
    let matrix = geomag_calibration::decompose::compose(&geomag_messages::Decomposition {
        scale: [1.0, 1.0, 1.0],
        alpha_deg: 0.0,
        beta_deg: 0.0,
        gamma_deg: 0.0,
        non_orthogonality_deg: [6.0, 0.0, 0.0],
        reflection: false,
    });
    let covariance = |coefficient_sd: f64| {
        [0, 1, 2].map(|_| {
            let mut c = [[0.0; 4]; 4];
            for (k, row) in c.iter_mut().enumerate() {
                row[k] = if k < 3 { coefficient_sd.powi(2) } else { 1.0 };
            }
            c
        })
    };
    let one_degree = 1f64.to_radians();
    match plausibility(&matrix, &covariance(one_degree)) {
        Plausibility::Doubtful(doubts) => {
            assert_eq!(doubts.len(), 1, "{doubts:?}");
            let d = &doubts[0];
            assert_eq!(d.quantity, "non-orthogonality (U, V)");
            assert!((d.value - 6.0).abs() < 1e-9 && d.bound == 5.0, "{d:?}");
            assert!((0.5..2.0).contains(&d.std_error), "{d:?}");
            let text = d.to_string();
            assert!(
                text.contains("6.0000°") && text.contains("bound 5°"),
                "{text}"
            );
        }
        other => panic!("doubtful expected: {other:?}"),
    }
    assert!(matches!(
        plausibility(&matrix, &covariance(0.1 * one_degree)),
        Plausibility::Implausible(_)
    ));
    assert_eq!(
        plausibility(&IDENTITY, &covariance(one_degree)),
        Plausibility::Plausible
    );
}

/// Quiet days leave a variometer's non-orthogonality uncertain by about 1.3°: a true 3° lands
/// beyond the 5° bound in some sessions. Each of those is published (poorly determined, its
/// SE says so), never refused as implausible; plausibility names the quantity.
#[test]
fn a_poorly_determined_matrix_beyond_the_bound_is_published_not_refused() {
    let matrix = geomag_calibration::decompose::compose(&geomag_messages::Decomposition {
        scale: [1.0, 1.0, 1.0],
        alpha_deg: 0.0,
        beta_deg: 0.0,
        gamma_deg: 0.0,
        non_orthogonality_deg: [3.0, 0.0, 0.0],
        reflection: false,
    });
    let mut beyond = 0;
    for seed in 1..=40 {
        let mut scenario = Scenario::paper_case(seed).with_matrix(matrix);
        scenario.duration_ns = NANOS_PER_DAY;
        scenario.field.storms.clear();
        for p in &mut scenario.field.pulsations {
            p.amplitude_nt = p.amplitude_nt.map(|a| 0.3 * a);
        }
        let fitted = fit(&scenario.spot_pairs(), None, &FitSettings::new()).unwrap();
        let n12 = fitted.decomposition.non_orthogonality_deg[0];
        if n12.abs() <= 5.0 {
            continue;
        }
        beyond += 1;
        assert_eq!(fitted.refusal, None, "seed {seed}: {n12:.2}°");
        assert_eq!(fitted.model, Model::Full);
        match plausibility(&fitted.matrix, &fitted.covariance) {
            Plausibility::Doubtful(doubts) => {
                assert_eq!(doubts[0].quantity, "non-orthogonality (U, V)");
                assert!(doubts[0].std_error > 0.5, "{:?}", doubts[0]);
            }
            other => panic!("seed {seed}: {other:?}"),
        }
    }
    assert!(beyond > 0, "no session landed beyond 5°");
}
