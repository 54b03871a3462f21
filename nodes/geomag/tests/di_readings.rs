//! DI-flux readings of USGS and MagPy evaluated against the results those tools published.

use geomag::inputs::files::Strictness;
use geomag::inputs::readings::{evaluate_files, Evaluated, Reductions};
use geomag::inputs::variometer::load_variometer_file;
use geomag_formats::di::{DiFile, UsgsReading};
use std::path::PathBuf;

fn shared(path: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../../../shared/data/{path}",
        env!("CARGO_MANIFEST_DIR")
    ))
}

fn published(path: &PathBuf) -> Vec<UsgsReading> {
    let text = std::fs::read_to_string(path).unwrap();
    let DiFile::Usgs(readings) = DiFile::parse(&text).unwrap() else {
        panic!("a USGS file");
    };
    readings.into_iter().map(Result::unwrap).collect()
}

fn value(r: &UsgsReading, element: &str) -> (f64, f64) {
    let a = r.published.iter().find(|a| a.element == element).unwrap();
    (a.absolute, a.baseline)
}

#[test]
fn usgs_readings_give_the_published_absolutes() {
    for name in ["BOU20190702.json", "BOU20200422.json"] {
        let path = shared(&format!("usgs/residual/{name}"));
        let evaluated =
            evaluate_files(std::slice::from_ref(&path), &Reductions::default()).unwrap();
        let published = published(&path);
        assert_eq!(evaluated.len(), published.len());
        for (e, p) in evaluated.iter().zip(&published) {
            let r = e.outcome.as_ref().unwrap_or_else(|why| panic!("{why}"));
            let context = format!("{name} reading {}", e.index);
            let (d, d_baseline) = value(p, "D");
            let (h, h_baseline) = value(p, "H");
            let (z, z_baseline) = value(p, "Z");
            assert!(
                (r.declination.absolute - d).abs() < 1e-4,
                "{context}: D {} vs {d}",
                r.declination.absolute
            );
            assert!(
                (r.declination.baseline - d_baseline).abs() < 1e-4,
                "{context}: D baseline {} vs {d_baseline}",
                r.declination.baseline
            );
            assert!(
                (r.horizontal.absolute - h).abs() < 0.01,
                "{context}: H {} vs {h}",
                r.horizontal.absolute
            );
            assert!(
                (r.vertical.absolute - z).abs() < 0.01,
                "{context}: Z {} vs {z}",
                r.vertical.absolute
            );
            assert!(
                (r.vertical.baseline - z_baseline).abs() < 0.01,
                "{context}: Z baseline {} vs {z_baseline}",
                r.vertical.baseline
            );
            // The files' H baseline is H − h̄; ours is √(H² − ē²) − h̄.
            let reading = e.reading.as_ref().unwrap();
            let i_positions: Vec<f64> = reading
                .pointings
                .iter()
                .filter(|p| !p.position.is_declination())
                .map(|p| p.ordinates.unwrap().e)
                .collect();
            let e_mean = i_positions.iter().sum::<f64>() / i_positions.len() as f64;
            let expected = h_baseline - (h - (h * h - e_mean * e_mean).sqrt());
            assert!(
                (r.horizontal.baseline - expected).abs() < 0.01,
                "{context}: H baseline {} vs {expected}",
                r.horizontal.baseline
            );
            assert_eq!(r.scale_value, None);
            assert_eq!(r.collimation, None);
            assert_eq!(e.station, "BOU");
            assert_eq!(e.pier, "MainPCDCP");
        }
    }
}

/// MagPy 2.0.2's results for the three NXY files (data/magpy/di/README.md): I, D, F, then
/// S0, δH, εZ of D, S0, εZ of I, the scale value, and the H, D, Z baselines.
const MAGPY: [(&str, [f64; 12]); 3] = [
    (
        "2015-02-04_19-02-00_2_NXY.txt",
        [
            85.80928, 311.27127, 56326.928, 16.815, -19.762, -93.383, 15.972, -93.267, 1.000,
            3903.646, -52.868, 56121.089,
        ],
    ),
    (
        "2015-02-04_19-02-01_2_NXY.txt",
        [
            85.80917, 311.28514, 56326.832, 15.773, -18.595, -93.703, 14.109, -92.806, 0.991,
            3903.983, -52.856, 56121.064,
        ],
    ),
    (
        "2015-02-04_19-02-02_2_NXY.txt",
        [
            85.80928, 311.28673, 56326.824, -0.047, -18.582, -93.714, 0.000, -92.806, 0.918,
            3903.983, -52.856, 56121.064,
        ],
    ),
];

fn magpy_evaluated() -> Vec<Evaluated> {
    let variometer = load_variometer_file(
        &shared("magpy/di/NXY20150204vsec-18-21.sec"),
        None,
        "variometer",
        Strictness::Tolerant,
    )
    .unwrap();
    let files: Vec<PathBuf> = MAGPY
        .iter()
        .map(|(f, _)| shared(&format!("magpy/di/{f}")))
        .collect();
    evaluate_files(
        &files,
        &Reductions {
            variometer: Some(&variometer),
            ..Reductions::default()
        },
    )
    .unwrap()
}

#[test]
fn magpy_readings_give_magpys_results() {
    for (e, (name, expected)) in magpy_evaluated().iter().zip(MAGPY) {
        let r = e
            .outcome
            .as_ref()
            .unwrap_or_else(|why| panic!("{name}: {why}"));
        let [i, d, f, dec_s0, dec_dh, dec_ez, inc_s0, inc_ez, scale, hb, db, zb] = expected;
        // MagPy restates D, I and F at the reading's first pointing.
        let first = e.reading.as_ref().unwrap().pointings[0].ordinates.unwrap();
        let at_first = r.baselines.restate(first);
        let close = |what: &str, ours: f64, theirs: f64, within: f64| {
            assert!(
                (ours - theirs).abs() <= within,
                "{name}: {what} {ours} vs MagPy's {theirs}"
            );
        };
        close("I", at_first.i_deg, i, 0.001);
        close("D", at_first.d_deg.rem_euclid(360.0), d, 0.001);
        close("F", at_first.f_nt, f, 0.01);
        close("H baseline", r.baselines.h_nt, hb, 0.01);
        close("D baseline", r.baselines.d_deg, db, 0.001);
        close("Z baseline", r.baselines.z_nt, zb, 0.01);
        let c = r.collimation.unwrap();
        close("Dec S0", c.dec_s0, dec_s0, 0.01);
        close("Dec δH", c.dec_delta_h, dec_dh, 0.01);
        close("Dec εZ", c.dec_epsilon_z, dec_ez, 0.01);
        close("Inc S0", c.inc_s0, inc_s0, 0.01);
        close("Inc εZ", c.inc_epsilon_z, inc_ez, 0.01);
        close("scale value", r.scale_value.unwrap(), scale, 0.01);
        if name.contains("19-02-02") {
            // S0 was entered as the residual: what is left of it is nothing.
            assert!(
                c.dec_s0.abs() < 0.1 && c.inc_s0.abs() < 0.1,
                "{name}: {c:?}"
            );
        }
        assert_eq!(e.station, "NXY");
        assert_eq!(e.pier, "2");
    }
}

/// The USGS files state `hemisphere: 1`; BOU's I is +64°: no warning. The same file stating
/// the southern hemisphere gets a warning naming the file and the reading, and the reading is
/// still evaluated.
#[test]
fn a_stated_hemisphere_contradicted_by_i_is_a_warning_naming_the_reading() {
    let path = shared("usgs/residual/BOU20190702.json");
    let evaluated = evaluate_files(std::slice::from_ref(&path), &Reductions::default()).unwrap();
    assert!(evaluated.iter().all(|e| e.warning().is_none()));
    assert_eq!(
        geomag::inputs::readings::check(&evaluated).unwrap(),
        Vec::<String>::new()
    );
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    json[2]["hemisphere"] = serde_json::json!(-1);
    let dir = tempfile::tempdir().unwrap();
    let south = dir.path().join("BOU20190702-south.json");
    std::fs::write(&south, json.to_string()).unwrap();
    let evaluated = evaluate_files(std::slice::from_ref(&south), &Reductions::default()).unwrap();
    let warnings = geomag::inputs::readings::check(&evaluated).unwrap();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].contains(
            "BOU20190702-south.json: reading 3: the reading states the southern hemisphere"
        ),
        "{}",
        warnings[0]
    );
    assert!(evaluated[2].outcome.is_ok());
    // A hemisphere that is neither 1 nor −1 is refused, naming the field.
    json[0]["hemisphere"] = serde_json::json!(0.5);
    std::fs::write(&south, json.to_string()).unwrap();
    let evaluated = evaluate_files(std::slice::from_ref(&south), &Reductions::default()).unwrap();
    let why = evaluated[0].error().unwrap();
    assert!(
        why.contains("hemisphere") && why.contains("expected 1 (north) or -1 (south)"),
        "{why}"
    );
}
