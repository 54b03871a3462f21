//! The real Dourbes AutoDIF day (2020-08-01): the 19:41 blunder is rejected by the default rule.

use geomag_calibration::pairing::{interpolate, nominal_interval_ns};
use geomag_calibration::{fit, FitSettings, RobustRule, SpotPair};
use geomag_formats::csv::{read_spots, read_variometer};
use geomag_messages::time::{format_iso, Civil};

fn pairs() -> Vec<SpotPair> {
    let dir = format!(
        "{}/../../../shared/data/magpy/dou-autodif-2020-08-01",
        env!("CARGO_MANIFEST_DIR")
    );
    let spots = read_spots(
        &std::fs::read_to_string(format!("{dir}/spots-2020-08-01.csv")).unwrap(),
        "DOU",
        "autodif",
    )
    .unwrap()
    .records;
    let vario = read_variometer(
        &std::fs::read_to_string(format!("{dir}/variometer-implied-2020-08-01.csv")).unwrap(),
    )
    .unwrap()
    .records;
    let tolerance = 2 * nominal_interval_ns(&vario).unwrap();
    spots
        .iter()
        .map(|s| SpotPair {
            t_ns: s.t_ns,
            spot: s.xyz,
            variometer: interpolate(&vario, s.t_ns, tolerance).unwrap(),
            sigma: s.sigma,
        })
        .collect()
}

fn hhmm(t_ns: i64) -> String {
    let c = Civil::from_nanos(t_ns);
    format!("{:02}:{:02}", c.hour, c.minute)
}

#[test]
fn the_1941_set_is_rejected_by_the_tukey_rule_and_the_outcome_is_reported() {
    let pairs = pairs();
    assert_eq!(pairs.len(), 48);
    let fitted = fit(&pairs, None, &FitSettings::new()).unwrap();
    let rejected: Vec<String> = fitted.rejected.iter().map(|r| hhmm(r.t_ns)).collect();
    for r in &fitted.rejected {
        eprintln!(
            "rejected {} residual {:?} nT",
            format_iso(r.t_ns),
            r.residual
        );
    }
    eprintln!(
        "model {:?}, refusal {:?}, field uncertainty {:?} nT, SE {:?}",
        fitted.model,
        fitted.refusal.as_ref().map(ToString::to_string),
        fitted.field_uncertainty,
        fitted.std_error_matrix
    );
    assert!(
        rejected.contains(&"19:41".to_string()),
        "rejected: {rejected:?}"
    );
    assert!(fitted.rejected.len() <= 3, "rejected: {rejected:?}");
    let blunder = fitted
        .rejected
        .iter()
        .find(|r| hhmm(r.t_ns) == "19:41")
        .unwrap();
    assert!(
        blunder.residual[0] > 8.0,
        "the blunder is about +11 nT in X: {:?}",
        blunder.residual
    );
    // Whichever model is published, its uncertainty is reported and finite.
    assert!(fitted.field_uncertainty.iter().all(|u| u.is_finite()));
    assert_eq!(fitted.used_ns.len() + fitted.rejected.len(), 48);
}

#[test]
fn the_iqr_rule_rejects_the_blunder_too() {
    let fitted = fit(
        &pairs(),
        None,
        &FitSettings::new().with_robust(RobustRule::Iqr),
    )
    .unwrap();
    assert!(fitted.rejected.iter().any(|r| hhmm(r.t_ns) == "19:41"));
}
