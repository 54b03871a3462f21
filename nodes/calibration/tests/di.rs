//! The DI-flux evaluation against readings simulated from geometry, against method.md's
//! formulas written out independently, and on readings it must refuse.

use geomag_calibration::di::{evaluate, DiError, Ordinates, Position, Reading};
use geomag_calibration::theodolite::{reading, ReadingNoise, Site, Technique, Theodolite};

const START_NS: i64 = 1_750_000_000 * 1_000_000_000;
const PIER_NT: f64 = -3.2;
/// The variometer's frame: turned this far from geographic north, with these baselines.
const SENSOR_AZIMUTH_DEG: f64 = 1.7;
const H_BASELINE: f64 = 19_850.0;
const Z_BASELINE: f64 = 44_120.0;

/// A quietly varying field near Dourbes.
fn field(t_ns: i64) -> [f64; 3] {
    let s = (t_ns - START_NS) as f64 / 1e9;
    [
        20_170.0 + 12.0 * (s / 900.0).sin(),
        590.0 + 6.0 * (s / 700.0).cos(),
        44_390.0 - 9.0 * (s / 1100.0).sin(),
    ]
}

/// An HEZ variometer exactly as the evaluation models it.
fn ordinates(t_ns: i64) -> Ordinates {
    let [x, y, z] = field(t_ns);
    let (s, c) = SENSOR_AZIMUTH_DEG.to_radians().sin_cos();
    Ordinates {
        h: x * c + y * s - H_BASELINE,
        e: -x * s + y * c,
        z: z - Z_BASELINE,
    }
}

fn scalar(t_ns: i64) -> f64 {
    let [x, y, z] = field(t_ns);
    (x * x + y * y + z * z).sqrt() - PIER_NT
}

fn simulated(technique: Technique, theodolite: &Theodolite, with_scale: bool) -> Reading {
    let site = Site {
        field: &field,
        ordinates: &ordinates,
        scalar: &scalar,
        pier_correction_nt: PIER_NT,
    };
    reading(
        theodolite,
        technique,
        &site,
        START_NS,
        with_scale,
        ReadingNoise::default(),
        &mut || 0.0,
    )
}

fn assert_true_field(r: &Reading, within_nt: f64, within_arcsec: f64) {
    let e = evaluate(r).unwrap();
    let truth = field(e.spot_ns);
    let got = [e.spot.x_nt, e.spot.y_nt, e.spot.z_nt];
    for c in 0..3 {
        assert!(
            (got[c] - truth[c]).abs() < within_nt,
            "component {c}: {} vs the truth {}",
            got[c],
            truth[c]
        );
    }
    let d_true = truth[1].atan2(truth[0]).to_degrees();
    let i_true = truth[2].atan2(truth[0].hypot(truth[1])).to_degrees();
    assert!(
        (e.spot.d_deg - d_true).abs() * 3600.0 < within_arcsec,
        "D {} vs {d_true}",
        e.spot.d_deg
    );
    assert!(
        (e.spot.i_deg - i_true).abs() * 3600.0 < within_arcsec,
        "I {} vs {i_true}",
        e.spot.i_deg
    );
    let f_true = (truth[0].powi(2) + truth[1].powi(2) + truth[2].powi(2)).sqrt();
    assert!(
        (e.spot.f_nt - f_true).abs() < within_nt,
        "F {} vs {f_true}",
        e.spot.f_nt
    );
    assert!(
        (e.baselines.h_nt - H_BASELINE).abs() < within_nt,
        "H baseline {}",
        e.baselines.h_nt
    );
    assert!(
        (e.baselines.z_nt - Z_BASELINE).abs() < within_nt,
        "Z baseline {}",
        e.baselines.z_nt
    );
    assert!(
        (e.baselines.d_deg - SENSOR_AZIMUTH_DEG).abs() * 3600.0 < within_arcsec,
        "D baseline {}",
        e.baselines.d_deg
    );
}

#[test]
fn a_null_reading_gives_the_true_field() {
    let r = simulated(Technique::Null, &Theodolite::default(), false);
    assert!(r.pointings.iter().all(|p| p.residual_nt == 0.0));
    assert_true_field(&r, 0.05, 1.0);
}

#[test]
fn residual_readings_give_the_true_field() {
    for off_deg in [0.02, -0.05, 0.1] {
        let r = simulated(
            Technique::Residual { off_deg },
            &Theodolite::default(),
            false,
        );
        assert!(r.pointings.iter().all(|p| p.residual_nt.abs() > 1.0));
        assert_true_field(&r, 0.1, 1.0);
    }
}

#[test]
fn the_collimation_terms_find_the_sensor_offset() {
    let theodolite = Theodolite {
        offset_nt: 4.0,
        ..Theodolite::default()
    };
    let e = evaluate(&simulated(Technique::Null, &theodolite, true)).unwrap();
    let c = e.collimation.unwrap();
    // An offset of the fluxgate is S0 in both halves (MagPy's sign: the reading's).
    assert!((c.dec_s0.abs() - 4.0).abs() < 0.05, "{c:?}");
    assert!((c.inc_s0.abs() - 4.0).abs() < 0.05, "{c:?}");
    // A true sensor turned 0.2° against a residual change of F·sin 0.2°.
    assert!(
        (e.scale_value.unwrap() - 1.0).abs() < 0.01,
        "{:?}",
        e.scale_value
    );
    let scaled = Theodolite {
        scale: 1.05,
        ..Theodolite::default()
    };
    let e = evaluate(&simulated(Technique::Null, &scaled, true)).unwrap();
    assert!(
        (e.scale_value.unwrap() - 1.05).abs() < 0.01,
        "{:?}",
        e.scale_value
    );
}

/// method.md's formulas, written out as the USGS convention states them: positions averaged,
/// I iterated from the SouthDown angle, F reduced to each I position, then D.
struct Expected {
    d: f64,
    d_baseline: f64,
    h: f64,
    h_baseline: f64,
    z: f64,
    z_baseline: f64,
    f: f64,
    i: f64,
    scale_value: f64,
}

fn by_method_md(r: &Reading, scale: [(f64, f64, Ordinates); 2]) -> Expected {
    let avg = |p: Position| {
        let ps: Vec<_> = r.pointings.iter().filter(|q| q.position == p).collect();
        let n = ps.len() as f64;
        let o =
            |f: fn(&Ordinates) -> f64| ps.iter().map(|q| f(&q.ordinates.unwrap())).sum::<f64>() / n;
        (
            ps.iter().map(|q| q.angle_deg).sum::<f64>() / n,
            ps.iter().map(|q| q.residual_nt).sum::<f64>() / n,
            Ordinates {
                h: o(|o| o.h),
                e: o(|o| o.e),
                z: o(|o| o.z),
            },
        )
    };
    let inc = [
        Position::SouthDown,
        Position::NorthUp,
        Position::SouthUp,
        Position::NorthDown,
    ];
    let means: Vec<_> = inc.iter().map(|p| avg(*p)).collect();
    let m = |f: fn(&Ordinates) -> f64| means.iter().map(|x| f(&x.2)).sum::<f64>() / 4.0;
    let (mh, me, mz) = (m(|o| o.h), m(|o| o.e), m(|o| o.z));
    // The residuals are read at the DI pier, so the evaluation takes them against F there:
    // the pier correction enters before the residual angles, where method.md adds it to the
    // result (the two differ by about 1e-3 nT in H here).
    let mf =
        r.scalar.iter().map(|s| s.f_nt).sum::<f64>() / r.scalar.len() as f64 + r.pier_correction_nt;
    let mut i = means[0].0;
    if i >= 90.0 {
        i -= 180.0;
    }
    let (direction, meridian, shift) = (
        [1.0, -1.0, -1.0, 1.0],
        [1.0, 1.0, -1.0, -1.0],
        [-180.0, 0.0, 180.0, 360.0],
    );
    let mut f_mean;
    loop {
        let mut sum = 0.0;
        let mut fs = 0.0;
        for (k, (angle, res, o)) in means.iter().enumerate() {
            let ir = i.to_radians();
            let f = mf
                + (o.h - mh) * ir.cos()
                + (o.z - mz) * ir.sin()
                + (o.e * o.e - me * me) / (2.0 * mf);
            fs += f / 4.0;
            sum += shift[k] + meridian[k] * (angle + direction[k] * (res / f).asin().to_degrees());
        }
        let next = sum / 4.0;
        f_mean = fs;
        let done = (next - i).abs() < 1e-12;
        i = next;
        if done {
            break;
        }
    }
    let fc = f_mean;
    let h = fc * i.to_radians().cos();
    let z = fc * i.to_radians().sin();
    let h_baseline = (h * h - me * me).sqrt() - mh;
    let z_baseline = z - mz;
    let marks: Vec<f64> = r.marks.iter().map(|(_, a)| *a).collect();
    let first_up = r
        .marks
        .iter()
        .find(|(m, _)| *m == geomag_calibration::di::Mark::FirstUp)
        .unwrap()
        .1;
    let first_down = r
        .marks
        .iter()
        .find(|(m, _)| *m == geomag_calibration::di::Mark::FirstDown)
        .unwrap()
        .1;
    let mark = marks.iter().sum::<f64>() / marks.len() as f64
        + if first_up < first_down { 90.0 } else { -90.0 };
    let dec = [
        Position::WestDown,
        Position::EastDown,
        Position::WestUp,
        Position::EastUp,
    ];
    let d_sign = [-1.0, 1.0, -1.0, 1.0];
    let mut meridian_sum = 0.0;
    let mut d_ordinates = (0.0, 0.0);
    for (k, p) in dec.iter().enumerate() {
        let (angle, res, o) = avg(*p);
        let across = o.h + h_baseline;
        meridian_sum += angle + d_sign[k] * (res / across.hypot(o.e)).asin().to_degrees()
            - (o.e / across).atan().to_degrees();
        d_ordinates.0 += o.h / 4.0;
        d_ordinates.1 += o.e / 4.0;
    }
    let mut d_baseline = meridian_sum / 4.0 - mark + r.azimuth_deg;
    if r.azimuth_deg > 180.0 {
        d_baseline -= 180.0;
    }
    let d = d_baseline
        + (d_ordinates.1 / (d_ordinates.0 + h_baseline))
            .atan()
            .to_degrees();
    let [(a1, r1, o1), (a2, r2, o2)] = scale;
    let ir = i.to_radians();
    let delta_b =
        ((-ir.sin() * (o2.h - o1.h) + ir.cos() * (o2.z - o1.z)) / fc).to_degrees() + (a2 - a1);
    Expected {
        d,
        d_baseline,
        h,
        h_baseline,
        z,
        z_baseline,
        f: fc,
        i,
        // method.md's ΔB in degrees; the evaluation states the scale value per radian.
        scale_value: (fc * delta_b / (r2 - r1).abs()).to_radians(),
    }
}

/// BOU 2019-07-02's first reading, with residuals written in and a NorthDownScale pair.
fn hand_built() -> Reading {
    use geomag_calibration::di::{Mark, Pointing, ScalarReading};
    let t = |s: &str| geomag_messages::time::parse_iso(s).unwrap();
    let rows = [
        (
            Position::WestDown,
            269.73833,
            2.1,
            "2019-07-02T16:20:46",
            [20819.185, -53.891, 46931.842, 51859.3],
        ),
        (
            Position::EastDown,
            89.601667,
            -1.4,
            "2019-07-02T16:22:00",
            [20818.702, -54.311, 46931.738, 51859.0],
        ),
        (
            Position::WestUp,
            89.63,
            3.3,
            "2019-07-02T16:22:49",
            [20818.452, -54.129, 46931.399, 51858.61],
        ),
        (
            Position::EastUp,
            269.76333,
            -0.7,
            "2019-07-02T16:24:25",
            [20817.584, -53.764, 46931.192, 51858.07],
        ),
        (
            Position::SouthDown,
            246.38333,
            4.2,
            "2019-07-02T16:27:13",
            [20817.561, -53.482, 46930.707, 51857.58],
        ),
        (
            Position::NorthUp,
            66.383333,
            -2.6,
            "2019-07-02T16:27:56",
            [20817.389, -53.323, 46930.486, 51857.32],
        ),
        (
            Position::SouthUp,
            113.55333,
            1.9,
            "2019-07-02T16:30:40",
            [20815.75, -53.589, 46930.115, 51856.33],
        ),
        (
            Position::NorthDown,
            293.55333,
            -3.8,
            "2019-07-02T16:31:40",
            [20815.299, -53.24, 46929.74, 51855.79],
        ),
    ];
    let mut pointings = Vec::new();
    let mut scalar = Vec::new();
    for (position, angle_deg, residual_nt, time, [h, e, z, f]) in rows {
        let ordinates = Ordinates { h, e, z };
        pointings.push(Pointing {
            position,
            t_ns: t(time),
            angle_deg,
            residual_nt,
            ordinates: Some(ordinates),
        });
        if !position.is_declination() {
            scalar.push(ScalarReading {
                t_ns: t(time),
                f_nt: f,
                ordinates,
            });
        }
    }
    let scale_1 = Pointing {
        position: Position::NorthDown,
        t_ns: t("2019-07-02T16:32:30"),
        angle_deg: 293.55333,
        residual_nt: -3.1,
        ordinates: Some(Ordinates {
            h: 20815.1,
            e: -53.2,
            z: 46929.6,
        }),
    };
    let scale_2 = Pointing {
        t_ns: t("2019-07-02T16:33:10"),
        angle_deg: 293.75333,
        residual_nt: 178.4,
        ordinates: Some(Ordinates {
            h: 20814.9,
            e: -53.1,
            z: 46929.5,
        }),
        ..scale_1
    };
    Reading {
        marks: vec![
            (Mark::SecondDown, 190.385),
            (Mark::FirstUp, 10.386667),
            (Mark::SecondUp, 10.385),
            (Mark::FirstDown, 190.38667),
        ],
        pointings,
        scale: Some([scale_1, scale_2]),
        azimuth_deg: 199.1383,
        pier_correction_nt: -22.0,
        scalar,
        collimation: false,
        hemisphere: None,
    }
}

#[test]
fn residuals_and_the_scale_pair_follow_method_md() {
    let r = hand_built();
    let [s1, s2] = r.scale.unwrap();
    let expected = by_method_md(
        &r,
        [
            (s1.angle_deg, s1.residual_nt, s1.ordinates.unwrap()),
            (s2.angle_deg, s2.residual_nt, s2.ordinates.unwrap()),
        ],
    );
    let e = evaluate(&r).unwrap();
    let close = |what: &str, ours: f64, theirs: f64, within: f64| {
        assert!((ours - theirs).abs() < within, "{what}: {ours} vs {theirs}");
    };
    close("D", e.declination.absolute, expected.d, 1e-6);
    close(
        "D baseline",
        e.declination.baseline,
        expected.d_baseline,
        1e-6,
    );
    close("H", e.horizontal.absolute, expected.h, 1e-4);
    close(
        "H baseline",
        e.horizontal.baseline,
        expected.h_baseline,
        1e-4,
    );
    close("Z", e.vertical.absolute, expected.z, 1e-4);
    close("Z baseline", e.vertical.baseline, expected.z_baseline, 1e-4);
    close("F", e.f_nt, expected.f, 1e-4);
    close("I", e.inclination_deg, expected.i, 1e-8);
    close(
        "scale value",
        e.scale_value.unwrap(),
        expected.scale_value,
        1e-9,
    );
    // The residuals moved the result: the same reading without them differs.
    let mut null = r.clone();
    for p in &mut null.pointings {
        p.residual_nt = 0.0;
    }
    let without = evaluate(&null).unwrap();
    assert!((without.declination.absolute - e.declination.absolute).abs() > 1e-3);
    assert!((without.inclination_deg - e.inclination_deg).abs() > 1e-3);
}

#[test]
fn bad_readings_name_the_field() {
    let r = hand_built();
    let mut missing = r.clone();
    missing.pointings.retain(|p| p.position != Position::EastUp);
    assert_eq!(
        evaluate(&missing),
        Err(DiError::MissingPosition(Position::EastUp))
    );

    let mut blind = r.clone();
    blind.pointings[5].ordinates = None;
    let e = evaluate(&blind).unwrap_err();
    assert!(
        matches!(
            e,
            DiError::MissingOrdinates {
                position: Position::NorthUp,
                ..
            }
        ),
        "{e}"
    );
    assert!(
        e.to_string()
            .starts_with("NorthUp pointing at 2019-07-02T16:27:56"),
        "{e}"
    );

    let mut huge = r.clone();
    huge.pointings[0].residual_nt = 60_000.0;
    let e = evaluate(&huge).unwrap_err();
    assert!(
        matches!(
            e,
            DiError::ResidualTooLarge {
                position: Position::WestDown,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("WestDown residual 60000 nT"), "{e}");

    let mut no_f = r.clone();
    no_f.scalar.clear();
    assert_eq!(evaluate(&no_f), Err(DiError::NoScalar));

    let mut no_marks = r;
    no_marks.marks.retain(|(m, _)| m.is_up());
    assert_eq!(evaluate(&no_marks), Err(DiError::MissingMark("down")));
}

/// Readings every 30 min of a simulated session: the spots they give, against the true field.
#[test]
fn scenario_readings_give_spots_near_the_truth() {
    use geomag_calibration::simulate::Scenario;
    use geomag_calibration::theodolite::scenario_readings;
    let mut scenario = Scenario::paper_case(3);
    scenario.duration_ns = geomag_messages::time::NANOS_PER_DAY;
    let readings = scenario_readings(&scenario, &Theodolite::default(), Technique::Null, NOISE);
    assert_eq!(readings.len(), 48);
    let mut worst = [0.0f64; 3];
    let mut sum = [0.0f64; 3];
    for r in &readings {
        let e = evaluate(r).unwrap();
        let truth = scenario.true_field(e.spot_ns);
        for (c, got) in [e.spot.x_nt, e.spot.y_nt, e.spot.z_nt]
            .into_iter()
            .enumerate()
        {
            worst[c] = worst[c].max((got - truth[c]).abs());
            sum[c] += (got - truth[c]).powi(2);
        }
    }
    let rms = sum.map(|s| (s / readings.len() as f64).sqrt());
    // The observer's noise (4e-4° per angle, 0.1 nT per residual) gives about 0.1 nT.
    assert!(
        rms.iter().all(|r| *r < 0.25),
        "rms {rms:?}, worst {worst:?}"
    );
}

const NOISE: ReadingNoise = ReadingNoise {
    angle_deg: 4e-4,
    residual_nt: 0.1,
};

/// Four days of readings every 30 min (six sessions), paired with the misoriented variometer
/// at their instants: the fitted matrix is the true one within 4 standard errors.
#[test]
fn four_days_of_readings_calibrate_the_variometer() {
    use geomag_calibration::simulate::Scenario;
    use geomag_calibration::theodolite::scenario_readings;
    use geomag_calibration::{fit, FitSettings, SpotPair};
    for seed in 1..=6 {
        let scenario = Scenario::paper_case(seed);
        let readings = scenario_readings(
            &scenario,
            &Theodolite::default(),
            Technique::Residual { off_deg: 0.03 },
            NOISE,
        );
        let pairs: Vec<SpotPair> = readings
            .iter()
            .map(|r| {
                let e = evaluate(r).unwrap();
                let k = ((e.spot_ns - scenario.start_ns) / scenario.sample_interval_ns) as u64;
                SpotPair {
                    t_ns: e.spot_ns,
                    spot: [e.spot.x_nt, e.spot.y_nt, e.spot.z_nt],
                    variometer: scenario.variometer_sample(k).uvw,
                    sigma: None,
                }
            })
            .collect();
        let fitted = fit(&pairs, None, &FitSettings::new()).unwrap();
        let truth = scenario.variometer.matrix;
        for i in 0..3 {
            for j in 0..3 {
                let se = fitted.std_error_matrix[i][j];
                let off = (fitted.matrix[i][j] - truth[i][j]).abs();
                assert!(
                    off < 4.0 * se,
                    "m[{i}][{j}] {} vs {} (SE {se})",
                    fitted.matrix[i][j],
                    truth[i][j]
                );
            }
        }
    }
}
