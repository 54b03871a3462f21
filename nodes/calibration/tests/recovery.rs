//! The fit recovers simulated instruments, and its uncertainties are honest.

use geomag_calibration::simulate::Scenario;
use geomag_calibration::{apply, fit, FitSettings};
use geomag_messages::Model;

const SESSIONS: u64 = 50;

#[test]
fn recovers_fifty_random_instruments_within_their_standard_errors() {
    let mut normalised_sq = 0.0;
    let mut coefficients = 0usize;
    for seed in 0..SESSIONS {
        let scenario = Scenario::random_case(1000 + seed);
        let pairs = scenario.spot_pairs();
        assert!(pairs.len() >= 190, "seed {seed}: {} spots", pairs.len());
        let fitted = fit(&pairs, None, &FitSettings::new()).unwrap();
        assert_eq!(
            fitted.model,
            Model::Full,
            "seed {seed}: {:?}",
            fitted.refusal
        );
        let truth = scenario.variometer.offset_nt;
        for i in 0..3 {
            for j in 0..3 {
                let z = (fitted.matrix[i][j] - scenario.variometer.matrix[i][j])
                    / fitted.std_error_matrix[i][j];
                assert!(
                    z.abs() < 4.0,
                    "seed {seed}: matrix[{i}][{j}] off by {z:.2} SE"
                );
                normalised_sq += z * z;
                coefficients += 1;
            }
            let z = (fitted.offset[i] - truth[i]) / fitted.std_error_offset[i];
            assert!(z.abs() < 4.0, "seed {seed}: offset[{i}] off by {z:.2} SE");
            normalised_sq += z * z;
            coefficients += 1;
        }

        // Corrected field against the truth, every 7th sample of the 4 days.
        let mut sq = [0.0; 3];
        let mut n = 0.0;
        for k in (0..scenario.sample_count()).step_by(7) {
            let sample = scenario.variometer_sample(k);
            let corrected = apply(&fitted.matrix, &fitted.offset, &sample.uvw);
            let truth = scenario.true_field(sample.t_ns);
            for c in 0..3 {
                sq[c] += (corrected[c] - truth[c]).powi(2);
            }
            n += 1.0;
        }
        for (c, s) in sq.iter().enumerate() {
            let rms = (s / n).sqrt();
            assert!(
                rms < 0.3,
                "seed {seed}: corrected component {c} is {rms:.3} nT RMS from the truth"
            );
        }
    }
    let rms = (normalised_sq / coefficients as f64).sqrt();
    assert!(
        (0.75..=1.3).contains(&rms),
        "RMS of error/SE over {coefficients} coefficients is {rms:.3}"
    );
}

#[test]
fn the_paper_case_is_recovered_and_decomposed() {
    let scenario = Scenario::paper_case(3);
    let fitted = fit(&scenario.spot_pairs(), None, &FitSettings::new()).unwrap();
    assert_eq!(fitted.model, Model::Full);
    assert!(fitted.rejected.is_empty(), "{:?}", fitted.rejected);
    let d = fitted.decomposition;
    // A matrix SE of about 0.002 is about 0.1° of rotation.
    assert!((d.gamma_deg - 15.0).abs() < 0.5, "gamma {}", d.gamma_deg);
    assert!(
        (d.alpha_deg - 2.3).abs() < 0.5 && (d.beta_deg + 3.1).abs() < 0.5,
        "{d:?}"
    );
    for (got, want) in d.scale.iter().zip([1.021, 0.987, 1.012]) {
        assert!((got - want).abs() < 0.01, "{d:?}");
    }
    assert!(!d.reflection);
    for c in 0..3 {
        assert!(
            fitted.field_uncertainty[c] < 0.2,
            "field uncertainty {:?}",
            fitted.field_uncertainty
        );
        assert!(fitted.condition_number[c] < 100.0);
    }
}

#[test]
fn a_blunder_is_rejected_with_its_residual() {
    let mut scenario = Scenario::paper_case(11);
    scenario.spots.blunders = vec![(40, [11.4, 0.0, -5.3])];
    let spots = scenario.spots();
    let fitted = fit(&scenario.spot_pairs(), None, &FitSettings::new()).unwrap();
    assert_eq!(fitted.rejected.len(), 1, "{:?}", fitted.rejected);
    assert_eq!(fitted.rejected[0].t_ns, spots[40].t_ns);
    assert!((fitted.rejected[0].residual[0] - 11.4).abs() < 1.0);
}
