//! Published least-squares solutions, reproduced.

use geomag_calibration::lsq::fit_component;
use geomag_calibration::robust::RobustRule;
use geomag_calibration::{fit, FitSettings, SpotPair};
use serde_json::Value;

fn shared(path: &str) -> Value {
    let path = format!("{}/../../../shared/data/{path}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}")))
        .unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn triples(v: &Value) -> Vec<[f64; 3]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|row| {
            let r = floats(row);
            [r[0], r[1], r[2]]
        })
        .collect()
}

fn assert_rel(got: f64, want: f64, what: &str) {
    let rel = (got - want).abs() / want.abs().max(1e-300);
    assert!(
        rel <= 1e-6 || (got - want).abs() < 1e-12,
        "{what}: {got} vs {want} (relative {rel:e})"
    );
}

#[test]
fn reproduces_the_weighted_and_unweighted_golden_solutions() {
    let g = shared("golden-weighted-lsq.json");
    let u = triples(&g["u"]);
    let absolute = triples(&g["absolute"]);
    let weights = floats(&g["weights"]);
    for (key, w) in [
        ("expected_weighted", weights.clone()),
        ("expected_unweighted", vec![1.0; weights.len()]),
    ] {
        let expected = &g[key];
        for c in 0..3 {
            let y: Vec<f64> = absolute.iter().map(|a| a[c]).collect();
            let fit = fit_component(&u, &y, &w).unwrap();
            let row = floats(&expected["matrix"][c]);
            for j in 0..3 {
                assert_rel(fit.slopes[j], row[j], &format!("{key} matrix[{c}][{j}]"));
            }
            assert_rel(
                fit.intercept,
                floats(&expected["offset"])[c],
                &format!("{key} offset[{c}]"),
            );
            if key == "expected_weighted" {
                let se = floats(&expected["std_error_matrix"][c]);
                for j in 0..3 {
                    assert_rel(
                        fit.std_error_slopes[j],
                        se[j],
                        &format!("SE matrix[{c}][{j}]"),
                    );
                }
                if let Some(se_offset) = expected.get("std_error_offset") {
                    assert_rel(
                        fit.std_error_intercept,
                        floats(se_offset)[c],
                        &format!("SE offset[{c}]"),
                    );
                }
            }
        }
    }
}

#[test]
fn sigmas_on_spots_weigh_the_full_fit_like_the_golden_weights() {
    let g = shared("golden-weighted-lsq.json");
    let u = triples(&g["u"]);
    let absolute = triples(&g["absolute"]);
    let sigma = floats(&g["sigma"]);
    let pairs: Vec<SpotPair> = (0..u.len())
        .map(|k| SpotPair {
            t_ns: k as i64,
            spot: absolute[k],
            variometer: u[k],
            sigma: Some([sigma[k]; 3]),
        })
        .collect();
    let settings = FitSettings::new()
        .with_robust(RobustRule::None)
        .with_max_field_uncertainty_nt(100.0)
        .unwrap();
    let fitted = fit(&pairs, None, &settings).unwrap();
    let expected = &g["expected_weighted"];
    for c in 0..3 {
        let row = floats(&expected["matrix"][c]);
        for j in 0..3 {
            assert_rel(fitted.matrix[c][j], row[j], "matrix");
        }
    }
}

#[test]
fn reproduces_the_usgs_least_squares_transform() {
    let g = shared("usgs/synthetic.json");
    let v = &g["variables"];
    let (h, e, z) = (
        floats(&v["h_ord"]),
        floats(&v["e_ord"]),
        floats(&v["z_ord"]),
    );
    let absolute = [
        floats(&v["x_abs"]),
        floats(&v["y_abs"]),
        floats(&v["z_abs"]),
    ];
    let x: Vec<[f64; 3]> = (0..h.len()).map(|k| [h[k], e[k], z[k]]).collect();
    let expected = &g["results"]["LeastSq"];
    for c in 0..3 {
        let fit = fit_component(&x, &absolute[c], &vec![1.0; x.len()]).unwrap();
        let row = floats(&expected[c]);
        for j in 0..3 {
            assert_rel(fit.slopes[j], row[j], &format!("LeastSq[{c}][{j}]"));
        }
        assert_rel(fit.intercept, row[3], &format!("LeastSq[{c}][3]"));
        assert!(
            fit.residual_rms < 1e-6,
            "exact data leave residuals of {}",
            fit.residual_rms
        );
    }
}
