//! The jobs: `run`, `correct` and `demo` on simulated and real files; bad input.

use crate::util::corrected_files;
use crate::util::flags;
use geomag::jobs::{self, CorrectFlags, DemoFlags, RunFlags};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::AdoptionModel;
use geomag_formats::csv::{write_spots, write_variometer};
use geomag_formats::iaga2002::{self, IagaHeader, MISSING};
use geomag_messages::time::NANOS_PER_DAY;
use geomag_messages::Estimator;
use serde_json::Value;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn shared(path: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../../shared/data/{path}",
        env!("CARGO_MANIFEST_DIR")
    ))
}

fn run_args(variometer: &Path, absolutes: &Path, out: &Path) -> RunFlags {
    flags([
        "--variometer".as_ref(),
        variometer.as_os_str(),
        "--absolutes".as_ref(),
        absolutes.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
}

fn correct_args(variometer: &Path, calibration: &Path, out: &Path) -> CorrectFlags {
    flags([
        "--variometer".as_ref(),
        variometer.as_os_str(),
        "--calibration".as_ref(),
        calibration.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
}

fn two_days() -> Scenario {
    let mut s = Scenario::paper_case(61);
    s.duration_ns = 2 * NANOS_PER_DAY;
    s
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

pub(crate) fn assert_matches_truth(json: &Value, scenario: &Scenario) {
    for i in 0..3 {
        for j in 0..3 {
            let fitted = json["matrix"][i][j].as_f64().unwrap();
            let se = json["std_error"]["matrix"][i][j].as_f64().unwrap();
            let z = (fitted - scenario.variometer.matrix[i][j]) / se;
            assert!(
                z.abs() < 4.0,
                "matrix[{i}][{j}] is {z:.2} SE from the truth"
            );
        }
    }
}

/// calibration.json's determinacy fields (docs/reference.md, "Output files of `run`"), consistent
/// with each other: the covariance's diagonal gives the published standard errors.
fn assert_second_stage_fields(json: &Value) {
    for (c, name) in ["x", "y", "z"].iter().enumerate() {
        let covariance = &json["covariance"][name];
        for j in 0..3 {
            let variance = covariance[j][j].as_f64().unwrap();
            let se = json["std_error"]["matrix"][c][j].as_f64().unwrap();
            assert!((variance.sqrt() - se).abs() <= 1e-9 * se, "{name}[{j}]");
        }
        let offset_se = json["std_error"]["offset"][c].as_f64().unwrap();
        assert!((covariance[3][3].as_f64().unwrap().sqrt() - offset_se).abs() <= 1e-6 * offset_se);
        let u = json["excursion"]["uncertainty"][name].as_f64().unwrap();
        assert!(
            u > 0.0 && u.is_finite(),
            "excursion uncertainty {name}: {u}"
        );
    }
    assert_eq!(json["excursion"]["nt"], 100.0);
    for key in ["scale", "non_orthogonality_deg"] {
        let se = json["decomposition"]["std_error"][key].as_array().unwrap();
        assert!(se.iter().all(|v| v.as_f64().unwrap() > 0.0), "{key}");
    }
    assert!(
        json["decomposition"]["std_error"]["angles_deg"]["gamma"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    assert!(json["detection"]["innovations"]["x"]["verdict"].is_string());
    assert!(json["warnings"].is_array());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_on_simulated_files_reproduces_the_truth_and_correct_reproduces_its_files() {
    let scenario = two_days();
    let dir = tempfile::tempdir().unwrap();
    let samples: Vec<_> = scenario.variometer_samples().collect();
    let csv = dir.path().join("variometer.csv");
    std::fs::write(&csv, write_variometer(&samples)).unwrap();
    let iaga = dir.path().join("sim.sec");
    let header = IagaHeader {
        fields: iaga2002::MANDATORY_KEYS
            .iter()
            .map(|k| {
                (
                    k.to_string(),
                    match *k {
                        "Format" => "IAGA-2002".to_string(),
                        "IAGA Code" => "SIM".to_string(),
                        "Reported" => "XYZF".to_string(),
                        _ => "test".to_string(),
                    },
                )
            })
            .collect(),
        comments: vec![],
        station: "SIM".to_string(),
        elements: ["X", "Y", "Z", "F"].map(String::from),
    };
    let values: Vec<[f64; 4]> = samples
        .iter()
        .map(|s| [s.uvw[0], s.uvw[1], s.uvw[2], s.f])
        .collect();
    std::fs::write(
        &iaga,
        iaga2002::write(
            &header,
            &samples.iter().map(|s| s.t_ns).collect::<Vec<_>>(),
            &values,
            [MISSING; 4],
        ),
    )
    .unwrap();
    let spots = dir.path().join("spots.csv");
    std::fs::write(&spots, write_spots(&scenario.spots())).unwrap();

    for variometer in [&csv, &iaga] {
        let out = dir.path().join(format!(
            "out-{}",
            variometer.extension().unwrap().to_string_lossy()
        ));
        let outcome = jobs::run_files(run_args(variometer, &spots, &out))
            .await
            .unwrap();
        assert_eq!(outcome.report.stats.spots_late, 0, "no spot reported late");
        assert_eq!(outcome.report.stats.spots, scenario.spots().len() as u64);
        let json = read_json(&out.join("calibration.json"));
        assert_eq!(json["format"], "geomag-calibration/1");
        assert_eq!(json["model"], "full");
        assert_matches_truth(&json, &scenario);
        assert_second_stage_fields(&json);
        assert_eq!(corrected_files(&out).len(), 2, "one file per UTC day");

        let again = dir.path().join("again");
        let _ = std::fs::remove_dir_all(&again);
        jobs::correct_files(correct_args(
            variometer,
            &out.join("calibration.json"),
            &again,
        ))
        .unwrap();
        assert_eq!(
            corrected_files(&again),
            corrected_files(&out),
            "correct reproduces run's corrected files byte for byte"
        );
    }
}

/// `run --estimator state` on simulated files: the smoothed estimate is applied, `states.csv`
/// is written, calibration.json says which estimator and stays self-consistent, and
/// `correct --states` reproduces `run`'s corrected files byte for byte.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_with_the_state_estimate_writes_its_states_and_correct_reproduces_them() {
    let scenario = two_days();
    let dir = tempfile::tempdir().unwrap();
    let samples: Vec<_> = scenario.variometer_samples().collect();
    let csv = dir.path().join("variometer.csv");
    std::fs::write(&csv, write_variometer(&samples)).unwrap();
    let spots = dir.path().join("spots.csv");
    std::fs::write(&spots, write_spots(&scenario.spots())).unwrap();
    let out = dir.path().join("out");
    let mut args = run_args(&csv, &spots, &out);
    args.fit.estimator = Estimator::State;
    jobs::run_files(args).await.unwrap();
    let json = read_json(&out.join("calibration.json"));
    assert_eq!(json["estimator"], "state");
    assert_eq!(json["model"], "full");
    assert!(json["variometer_reference"].is_array());
    assert_eq!(json["state_covariance"]["x"].as_array().unwrap().len(), 4);
    assert_matches_truth(&json, &scenario);
    assert_second_stage_fields(&json);
    let states = std::fs::read_to_string(out.join("states.csv")).unwrap();
    let rows: Vec<&str> = states.lines().collect();
    assert!(rows[0].starts_with("time,u_ref_u_nt,u_ref_v_nt,u_ref_w_nt,x_m1_filtered,"));
    // The start, then one row per spot used since.
    assert!(rows.len() > 80, "{} rows", rows.len());

    let again = dir.path().join("again");
    let mut correct = correct_args(&csv, &out.join("calibration.json"), &again);
    correct.states = Some(out.join("states.csv"));
    jobs::correct_files(correct).unwrap();
    assert_eq!(
        corrected_files(&again),
        corrected_files(&out),
        "correct --states reproduces run's corrected files byte for byte"
    );
    // The per-sample uncertainty: a row per minute, the same from run and from correct.
    let sigma =
        |dir: &Path, day: &str| std::fs::read_to_string(dir.join("uncertainty").join(day)).unwrap();
    for day in ["xxx20250601.csv", "xxx20250602.csv"] {
        let text = sigma(&out, day);
        assert_eq!(text, sigma(&again, day), "{day}");
        assert_eq!(text.lines().next(), Some("time,sigma_x,sigma_y,sigma_z"));
        assert_eq!(text.lines().count(), 1441, "{day}");
    }
    // The baseline file under the state estimate: its adopted lines are the smoothed b(t) at
    // noon, its comments say so.
    let blv = geomag::outputs::blv::read(&out.join("XXX2025.blv")).unwrap();
    let track = geomag::outputs::states_csv::read(&out.join("states.csv")).unwrap();
    let comments = blv.comments.join(" ");
    assert!(comments.contains("state estimate"), "{comments}");
    assert!(
        comments.contains("Adopted baseline uncertainty (1 sigma of b(t) at noon"),
        "{comments}"
    );
    for (doy, adopted, _, marker) in &blv.adopted[151..153] {
        let noon = geomag_messages::time::parse_iso("2025-01-01T12:00:00Z").unwrap()
            + (*doy as i64 - 1) * NANOS_PER_DAY;
        let b = track.state_at(noon);
        for c in 0..3 {
            assert!(
                (adopted[c] - b[c][3]).abs() <= 0.005 + 1e-9,
                "day {doy} {c}"
            );
        }
        assert_eq!(*marker, 'c');
    }
    assert!(
        blv.observed.len() >= rows.len() - 1,
        "an observed line per spot used"
    );
    let daily = &json["uncertainty"]["daily_max"];
    for day in ["2025-06-01", "2025-06-02"] {
        for c in ["x", "y", "z"] {
            let s = daily[day][c].as_f64().unwrap();
            assert!(s > 0.0 && s < 1.0, "{day} {c}: {s} nT");
        }
    }
    // Without the states, the final matrix and the adopted baseline: other bits.
    let plain = dir.path().join("plain");
    jobs::correct_files(correct_args(&csv, &out.join("calibration.json"), &plain)).unwrap();
    assert_ne!(corrected_files(&plain), corrected_files(&out));
}

/// The real Dourbes AutoDIF day under the state estimate: a matrix is published, its
/// excursion uncertainty says it is poorly determined (a warning names it), its standard
/// errors agree with its covariance, and the 19:41 blunder is rejected by the gate.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_real_dourbes_day_under_the_state_estimate_is_published_as_poorly_determined() {
    let dir = tempfile::tempdir().unwrap();
    let base = shared("magpy/dou-autodif-2020-08-01");
    let mut args = run_args(
        &base.join("variometer-implied-2020-08-01.csv"),
        &base.join("spots-2020-08-01.csv"),
        dir.path(),
    );
    args.products.station = Some("DOU".to_string());
    args.fit.estimator = Estimator::State;
    jobs::run_files(args).await.unwrap();
    let json = read_json(&dir.path().join("calibration.json"));
    assert_eq!(json["estimator"], "state");
    assert_eq!(json["model"], "full");
    let worst = ["x", "y", "z"]
        .iter()
        .map(|c| json["excursion"]["uncertainty"][c].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert!(worst > 1.0, "excursion uncertainty {worst} nT");
    assert!(
        json["warnings"].as_array().unwrap().iter().any(|w| w
            .as_str()
            .unwrap()
            .contains("excursion uncertainty over the limit")),
        "{}",
        json["warnings"]
    );
    assert_second_stage_fields(&json);
    let baselines = std::fs::read_to_string(dir.path().join("baselines.csv")).unwrap();
    assert!(
        baselines.lines().any(|l| l.starts_with("2020-08-01T19:41")
            && l.contains(",rejected,")
            && l.ends_with(",outlier,,,")),
        "{baselines}"
    );
}

/// The real Dourbes baseline file parses as IBFV2.00 (the grammar the writer follows).
#[test]
fn the_real_dourbes_baseline_file_parses_as_ibfv2() {
    let file = geomag::outputs::blv::read(&shared("magpy/example7.blv")).unwrap();
    assert_eq!(
        (file.components.as_str(), file.station.as_str(), file.year),
        ("DIF", "DOU", 2020)
    );
    assert_eq!((file.annual_h, file.annual_f), (20173.0, 48762.0));
    assert_eq!(file.adopted.len(), 366, "2020 is a leap year");
    assert_eq!(file.observed.len(), 205);
    assert_eq!(file.observed[0], (6, [112.08, 3933.77, 48779.32, 88888.0]));
    assert_eq!(
        file.adopted[0],
        (1, [112.10, 3933.83, 48778.98, 88888.0], 888.0, 'c')
    );
    assert!(file.comments.iter().any(|c| c.contains("polynomial")));
    // A line one character short is refused with its number.
    let text = std::fs::read_to_string(shared("magpy/example7.blv")).unwrap();
    let broken = text.replacen("  6    112.08", "  6   112.08", 1);
    let err = geomag::outputs::blv::parse(&broken)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("line 2: an observed line has 43 characters"),
        "{err}"
    );
}

/// `run` writes `<CODE><YYYY>.blv`: its observed baselines are baselines.csv's "after" values of
/// the spots used, its adopted values the adopted baseline of calibration.json on the days of
/// the run and 99999.00 on the others, and every line has the format's length.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_writes_an_ibfv2_baseline_file_of_its_baselines() {
    use geomag::outputs::baselines_csv;
    use geomag_calibration::adopted::FinalStatus;
    let mut scenario = two_days();
    scenario.variometer.f_pier_difference_nt = Some(3.0);
    let dir = tempfile::tempdir().unwrap();
    let samples: Vec<_> = scenario.variometer_samples().collect();
    let csv = dir.path().join("variometer.csv");
    std::fs::write(&csv, write_variometer(&samples)).unwrap();
    let spots = dir.path().join("spots.csv");
    let scenario_spots = scenario.spots();
    std::fs::write(&spots, write_spots(&scenario_spots)).unwrap();
    let out = dir.path().join("out");
    let mut args = run_args(&csv, &spots, &out);
    args.products.station = Some("SIM".to_string());
    jobs::run_files(args).await.unwrap();
    let path = out.join("SIM2025.blv");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\r\n"), "CR LF line ends");
    let file = geomag::outputs::blv::read(&path).unwrap();
    assert_eq!((file.components.as_str(), file.year), ("XYZF", 2025));
    assert_eq!(file.adopted.len(), 365);
    assert!(text
        .lines()
        .skip(file.observed.len() + file.adopted.len() + 3)
        .all(|l| l.trim_end().chars().count() <= 53));

    let rows = baselines_csv::read(&out.join("baselines.csv")).unwrap();
    let used: Vec<_> = rows
        .iter()
        .filter(|r| r.final_status == Some(FinalStatus::Used))
        .collect();
    assert_eq!(file.observed.len(), used.len());
    for ((day, v), row) in file.observed.iter().zip(&used) {
        let c = geomag_messages::time::Civil::from_nanos(row.t_ns);
        assert_eq!(
            *day,
            geomag_messages::time::day_of_year(c.year, c.month, c.day)
        );
        for k in 0..3 {
            assert!(
                (v[k] - row.after[k]).abs() <= 0.005 + 1e-9,
                "{v:?} vs {:?}",
                row.after
            );
        }
        // Absolute F − scalar F (the simulated scalar stands 3 nT off the absolute pier): the
        // spot's F minus the record's, linear between the samples either side.
        let spot = scenario_spots.iter().find(|s| s.t_ns == row.t_ns).unwrap();
        let k = samples.partition_point(|s| s.t_ns < row.t_ns);
        let (a, b) = (&samples[k - 1], &samples[k]);
        let w = (row.t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
        let expected = spot.f - (a.f + w * (b.f - a.f));
        assert!(
            (v[3] - expected).abs() <= 0.005 + 1e-9,
            "F baseline {} vs {expected}",
            v[3]
        );
        assert!((v[3] + 3.0).abs() < 1.0, "F baseline {}", v[3]);
    }
    let json = read_json(&out.join("calibration.json"));
    let adopted = [0, 1, 2].map(|k| {
        json["adopted_baseline"]["coefficients"][["x", "y", "z"][k]][0]
            .as_f64()
            .unwrap()
    });
    for (day, v, delta_f, marker) in &file.adopted {
        assert_eq!(*marker, 'c', "no jump");
        if (152..=153).contains(day) {
            for k in 0..3 {
                assert!(
                    (v[k] - adopted[k]).abs() <= 0.005 + 1e-9,
                    "day {day}: {v:?}"
                );
            }
            assert!(delta_f.abs() < 3.5, "day {day}: ΔF {delta_f}");
        } else {
            assert_eq!(v[..3], [99999.0; 3], "day {day} is outside the run");
            assert_eq!(*delta_f, 999.0);
        }
    }
}

/// ΔF = |corrected X, Y, Z| − (F + pier correction): near zero after calibration with a scalar
/// magnetometer beside the variometer, a clear offset on the raw variometer.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn delta_f_is_near_zero_after_calibration_and_far_from_it_before() {
    const PIER_NT: f64 = 22.0;
    let mut scenario = two_days();
    scenario.variometer.f_pier_difference_nt = Some(PIER_NT);
    let dir = tempfile::tempdir().unwrap();
    let samples: Vec<_> = scenario.variometer_samples().collect();
    let csv = dir.path().join("variometer.csv");
    std::fs::write(&csv, write_variometer(&samples)).unwrap();
    let spots = dir.path().join("spots.csv");
    std::fs::write(&spots, write_spots(&scenario.spots())).unwrap();
    let out = dir.path().join("out");
    let mut args = run_args(&csv, &spots, &out);
    args.fit.pier_correction = Some(-PIER_NT);
    jobs::run_files(args).await.unwrap();
    let quality = geomag::outputs::quality_csv::read(&out.join("quality.csv")).unwrap();
    assert_eq!(quality.len(), 2);
    for day in &quality {
        let [mean, sd] = day.delta_f_nt;
        assert!(mean.abs() < 0.2 && sd < 0.3, "ΔF after: {mean} ± {sd} nT");
    }
    // Before: the raw variometer (misoriented, mis-scaled, offsets) against the same F.
    let before: Vec<f64> = samples
        .iter()
        .map(|s| geomag_calibration::delta_f(&s.uvw, s.f + -PIER_NT))
        .collect();
    let mean_before = before.iter().sum::<f64>() / before.len() as f64;
    assert!(mean_before.abs() > 100.0, "ΔF before: {mean_before} nT");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_on_the_real_dourbes_pair_rejects_the_1941_set() {
    let dir = tempfile::tempdir().unwrap();
    let base = shared("magpy/dou-autodif-2020-08-01");
    let mut args = run_args(
        &base.join("variometer-implied-2020-08-01.csv"),
        &base.join("spots-2020-08-01.csv"),
        dir.path(),
    );
    args.products.station = Some("DOU".to_string());
    let outcome = jobs::run_files(args).await.unwrap();
    let json = read_json(&dir.path().join("calibration.json"));
    let rejected: Vec<&str> = json["spots_rejected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(
        rejected.iter().any(|t| t.starts_with("2020-08-01T19:41")),
        "spots_rejected = {rejected:?}"
    );
    assert_eq!(json["station"], "DOU");
    assert!(json["field_uncertainty"]
        .as_array()
        .unwrap()
        .iter()
        .all(|u| u.as_f64().unwrap() < 0.5));
    let baselines = std::fs::read_to_string(dir.path().join("baselines.csv")).unwrap();
    assert!(
        baselines
            .lines()
            .any(|l| l.starts_with("2020-08-01T19:41") && l.contains(",rejected,")),
        "{baselines}"
    );
    assert_eq!(outcome.report.stats.spots, 48);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn demo_writes_its_outputs_and_the_corrected_field_matches_the_reference() {
    let dir = tempfile::tempdir().unwrap();
    let (outcome, report) = jobs::demo(DemoFlags {
        out: dir.path().to_path_buf(),
        seed: 1,
        days: 4,
        record: None,
        absolutes: "autodif".to_string(),
        estimator: Estimator::Window,
        publication_date: Some("2020-01-01".to_string()),
    })
    .await
    .unwrap();
    let reference = outcome.reference.unwrap();
    assert!(
        reference.rms.iter().chain(&reference.max).all(|d| *d < 1.0),
        "corrected − reference {reference:?}"
    );
    for needle in [
        "Baseline range before",
        "Matrix seq",
        "truth",
        "Detection before calibration",
        "Corrected - reference",
        "window (the paper's least squares over the session):",
        "state (Kalman filter, prior and random walks):",
    ] {
        assert!(
            report.contains(needle),
            "report lacks {needle:?}:\n{report}"
        );
    }
    let json = read_json(&dir.path().join("calibration.json"));
    assert!(json["reference"]["rms"].is_array());
    assert_eq!(corrected_files(dir.path()).len(), 4);
    assert!(
        dir.path().join("session.mcap").exists(),
        "the demo always records its session"
    );
}

fn correct_file(input: &Path, calibration: &str) -> (tempfile::TempDir, Vec<(String, Vec<u8>)>) {
    let dir = tempfile::tempdir().unwrap();
    let cal = dir.path().join("cal.json");
    std::fs::write(&cal, calibration).unwrap();
    let out = dir.path().join("out");
    jobs::correct_files(correct_args(input, &cal, &out)).unwrap();
    let files = corrected_files(&out);
    (dir, files)
}

/// Checks a corrected file value by value: X, Y, Z = M·(u, v, w) + offset, with u, v, w from
/// the input's columns by their letters (HEZ and XYZ as they are, EHZ swapped, HDZ as
/// H·cos D, H·sin D with D in minutes of arc), F as read; to the two decimals written.
fn assert_corrected_by_formula(input: &Path, corrected: &iaga2002::IagaFile, calibration: &str) {
    let json: Value = serde_json::from_str(calibration).unwrap();
    let m = |i: usize, j: usize| json["matrix"][i][j].as_f64().unwrap();
    let o = |i: usize| json["offset"][i].as_f64().unwrap();
    let source = iaga2002::IagaFile::parse(&std::fs::read_to_string(input).unwrap()).unwrap();
    let letters: String = source.header.elements[..3].concat();
    // The corrected day file has every second of the day; the source's rows are among them.
    let written_rows = crate::util::rows_at(corrected, &source.times_ns);
    let mut checked = 0;
    for (row, written) in source.values.iter().zip(&written_rows) {
        let uvw = match letters.as_str() {
            // HENUL: unknown letters are kept in file order (the NUL column is missing).
            "HEZ" | "XYZ" | "HENUL" => [row[0], row[1], row[2]],
            "EHZ" => [row[1], row[0], row[2]],
            "HDZ" => {
                let d = (row[1] / 60.0).to_radians();
                [row[0] * d.cos(), row[0] * d.sin(), row[2]]
            }
            other => panic!("{other}: no formula in this test"),
        };
        for i in 0..3 {
            let expected = m(i, 0) * uvw[0] + m(i, 1) * uvw[1] + m(i, 2) * uvw[2] + o(i);
            if expected.is_finite() {
                assert!(
                    (written[i] - expected).abs() <= 0.005 + 1e-6,
                    "{}: component {i}: {} written, {expected} expected",
                    input.display(),
                    written[i]
                );
                checked += 1;
            } else {
                assert!(
                    written[i].is_nan(),
                    "{}: a missing input stays missing",
                    input.display()
                );
            }
        }
        if source.header.elements[3] == "F" && row[3].is_finite() {
            assert!(
                (written[3] - row[3]).abs() <= 0.005 + 1e-6,
                "{}: F",
                input.display()
            );
        }
    }
    // With W missing on every row (HENUL) every corrected component is missing.
    assert!(checked > 0 || letters == "HENUL", "{}", input.display());
}

#[test]
fn correct_works_on_every_shared_iaga_file_and_on_xyzf_and_88888_fixtures() {
    let calibration = crate::util::SMALL_CALIBRATION;
    for name in [
        "usgs/bou20141101vmin.min",
        "usgs/BOU20200101vsec.sec",
        "magpy/example5.sec",
        "usgs/BOU202005vmin.min",
    ] {
        let (_dir, files) = correct_file(&shared(name), calibration);
        assert_eq!(files.len(), 1, "{name}");
        let text = String::from_utf8(files[0].1.clone()).unwrap();
        let parsed = geomag_formats::iaga2002::IagaFile::parse(&text).unwrap();
        assert_eq!(
            parsed.header.elements,
            ["X", "Y", "Z", "F"].map(String::from),
            "{name}"
        );
        assert_eq!(parsed.header_value("Data Type"), Some("provisional"));
        assert_corrected_by_formula(&shared(name), &parsed, calibration);
        if name.contains("BOU202005") {
            // H and E only: a missing input component gives missing outputs.
            assert!(text.lines().last().unwrap().contains("99999.00"), "{name}");
        } else {
            // Of the source's own rows (the day file has the whole day around them).
            let source = geomag_formats::iaga2002::IagaFile::parse(
                &std::fs::read_to_string(shared(name)).unwrap(),
            )
            .unwrap();
            let rows = crate::util::rows_at(&parsed, &source.times_ns);
            let complete = rows.iter().filter(|v| v[0].is_finite()).count();
            assert!(
                complete * 100 >= rows.len() * 99,
                "{name}: {complete} of {} rows corrected",
                rows.len()
            );
        }
    }
    assert_eq!(
        correct_file(&shared("magpy/example5.sec"), calibration).1[0].0,
        "wic20180829psec.sec"
    );
    assert_eq!(
        correct_file(&shared("usgs/bou20141101vmin.min"), calibration).1[0].0,
        "bou20141101pmin.min"
    );

    // XYZF input with F not recorded (88888) on one row: built from a shared file.
    let source = std::fs::read_to_string(shared("usgs/BOU20200101vsec.sec")).unwrap();
    let fixture: String = source
        .lines()
        .map(|l| {
            if l.starts_with("DATE") {
                l.replace("BOUH ", "BOUX ").replace("BOUE ", "BOUY ")
            } else if l.starts_with("2020-01-01 00:00:07") {
                format!("{}  88888.00", &l[..60])
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("bou20200101vsec.sec");
    std::fs::write(&input, fixture).unwrap();
    let (_d, files) = correct_file(&input, calibration);
    let text = String::from_utf8(files[0].1.clone()).unwrap();
    assert_corrected_by_formula(
        &input,
        &geomag_formats::iaga2002::IagaFile::parse(&text).unwrap(),
        calibration,
    );
    let row = text
        .lines()
        .find(|l| l.starts_with("2020-01-01 00:00:07"))
        .unwrap();
    assert!(
        row.ends_with("99999.00"),
        "a missing F stays missing: {row}"
    );
    let row = text
        .lines()
        .find(|l| l.starts_with("2020-01-01 00:00:06"))
        .unwrap();
    assert!(
        row.ends_with("51815.06"),
        "the row beside keeps its F as read: {row}"
    );
}

/// Runs the binary and expects a clean failure naming `needle`, leaving no outputs behind.
pub(crate) fn fails_cleanly(args: &[&str], out: &Path, needle: &str) {
    let output = crate::util::geomag_command().args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{args:?} succeeded");
    assert_eq!(output.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains(needle),
        "{args:?}: stderr lacks {needle:?}:\n{stderr}"
    );
    assert!(
        !out.join("calibration.json").exists() && !out.join("corrected").exists(),
        "outputs left behind in {}",
        out.display()
    );
    if out.exists() {
        assert_eq!(
            std::fs::read_dir(out).unwrap().count(),
            0,
            "nothing at all is left in {}",
            out.display()
        );
    }
}

#[test]
fn bad_input_gives_a_clear_error_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name);
    let good_spots = shared("magpy/dou-autodif-2020-08-01/spots-2020-08-01.csv");
    let good_vario = shared("magpy/dou-autodif-2020-08-01/variometer-implied-2020-08-01.csv");
    let vario_text = std::fs::read_to_string(&good_vario).unwrap();
    let lines: Vec<&str> = vario_text.lines().collect();

    std::fs::write(d("bad-header.sec"), " Format                 IAGA-2002                                    |\nnot a header line\n").unwrap();
    let mut swapped = lines.clone();
    swapped.swap(4, 5);
    std::fs::write(d("non-increasing.csv"), swapped.join("\n")).unwrap();
    std::fs::write(d("no-columns.csv"), "time,x,y\n2020-08-01T00:11:13Z,1,2\n").unwrap();
    let mut unparsable = lines.iter().map(|l| l.to_string()).collect::<Vec<_>>();
    unparsable[2] = unparsable[2].replace("252.535", "25x.535");
    std::fs::write(d("unparsable.csv"), unparsable.join("\n")).unwrap();

    let out = d("out");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let run = |vario: &Path, spots: &Path| {
        vec![
            "run".to_string(),
            "--variometer".into(),
            s(vario),
            "--absolutes".into(),
            s(spots),
            "--out".into(),
            s(&out),
        ]
    };
    let cases: Vec<(Vec<String>, String)> = vec![
        (
            run(&d("missing.csv"), &good_spots),
            format!("{}", d("missing.csv").display()),
        ),
        (
            run(&d("bad-header.sec"), &good_spots),
            format!("{}:2", d("bad-header.sec").display()),
        ),
        (
            // Tolerated with a warning; `--strict` refuses it at its line.
            [
                run(&d("non-increasing.csv"), &good_spots),
                vec!["--strict".into()],
            ]
            .concat(),
            format!("{}:6: field time", d("non-increasing.csv").display()),
        ),
        (
            run(&good_vario, &d("no-columns.csv")),
            format!("{}:1: field x,y,z", d("no-columns.csv").display()),
        ),
        (
            run(&d("unparsable.csv"), &good_spots),
            format!("{}:3: field v", d("unparsable.csv").display()),
        ),
        (
            vec![
                "correct".into(),
                "--variometer".into(),
                s(&d("bad-header.sec")),
                "--calibration".into(),
                s(&d("missing.json")),
                "--out".into(),
                s(&out),
            ],
            format!("{}", d("missing.json").display()),
        ),
    ];
    for (args, needle) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        fails_cleanly(&args, &out, &needle);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_with_a_3_nt_jump_in_x_has_no_step_in_corrected() {
    run_with_a_jump(0, 3.0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_with_a_10_nt_jump_in_y_has_no_step_in_corrected() {
    run_with_a_jump(1, 10.0).await;
}

/// A blunder before a jump: rejected at its own fit, it stays `rejected` in baselines.csv
/// (its `final_status` is `outside`: the final window restarted at the jump) and out of the
/// adopted baseline's first piece.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_keeps_a_blunder_before_a_jump_rejected() {
    run_with_a_jump_and(0, 3.0, true).await;
}

/// `run` on a session whose baseline steps: a piecewise adopted baseline broken at the step's
/// sample, and corrected files that follow the truth across it. With `blunder`, spot 40 (day 1)
/// is 15 nT off in X.
async fn run_with_a_jump(component: usize, size_nt: f64) {
    run_with_a_jump_and(component, size_nt, false).await;
}

async fn run_with_a_jump_and(component: usize, size_nt: f64, blunder: bool) {
    use geomag_messages::time::{NANOS_PER_HOUR, NANOS_PER_MINUTE};
    use geomag_messages::AlertKind;
    let mut scenario = Scenario::paper_case(62);
    scenario.duration_ns = 3 * NANOS_PER_DAY;
    let jump_at =
        scenario.start_ns + 2 * NANOS_PER_DAY + 3 * NANOS_PER_HOUR + 23 * NANOS_PER_MINUTE;
    let mut step = [0.0; 3];
    step[component] = size_nt;
    scenario.variometer.jumps = vec![(jump_at, step)];
    let dir = tempfile::tempdir().unwrap();
    let samples: Vec<_> = scenario.variometer_samples().collect();
    let csv = dir.path().join("variometer.csv");
    std::fs::write(&csv, write_variometer(&samples)).unwrap();
    let mut spot_values = scenario.spots();
    let blunder_at = spot_values[40].t_ns;
    if blunder {
        spot_values[40].xyz[0] += 15.0;
    }
    let spots = dir.path().join("spots.csv");
    std::fs::write(&spots, write_spots(&spot_values)).unwrap();
    let out = dir.path().join("out");
    let mut args = run_args(&csv, &spots, &out);
    args.adopt = AdoptionModel::Polynomial(1);
    let outcome = jobs::run_files(args).await.unwrap();
    if blunder {
        let csv = std::fs::read_to_string(out.join("baselines.csv")).unwrap();
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(
            header[11..],
            [
                "reason",
                "innovation_x",
                "innovation_y",
                "innovation_z",
                "final_status",
                "rejected_reason",
                "temperature_sensor",
                "temperature_electronics",
                "event"
            ]
        );
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        let row = rows
            .iter()
            .find(|r| r[0] == geomag_messages::time::format_iso(blunder_at))
            .expect("the blunder's row");
        assert_eq!((row[1], row[15]), ("rejected", "outside"), "{row:?}");
        // Its innovation (against the matrix in use before it) shows the blunder.
        let innovation_x: f64 = row[12].parse().unwrap();
        assert!((innovation_x - 15.0).abs() < 2.0, "{row:?}");
        // Spots before the first matrix have no innovation.
        assert_eq!(rows[0][12..15], ["", "", ""]);
        // Day 1 in quality.csv counts the spots the adopted baseline used: all but the blunder.
        let day_one = scenario.start_ns + NANOS_PER_DAY;
        let covered_day_one = rows
            .iter()
            .filter(|r| {
                let t = geomag_messages::time::parse_iso(r[0]).unwrap();
                t < day_one && r[1] != "uncovered" && r[1] != "late"
            })
            .count();
        let quality = std::fs::read_to_string(out.join("quality.csv")).unwrap();
        let first_day: Vec<&str> = quality.lines().nth(1).unwrap().split(',').collect();
        assert_eq!(first_day[1], (covered_day_one - 1).to_string(), "{quality}");
    }

    let jumps: Vec<_> = outcome
        .alerts
        .iter()
        .filter(|a| a.kind == AlertKind::Jump)
        .collect();
    assert_eq!(jumps.len(), 1, "{:#?}", outcome.alerts);
    assert_eq!(outcome.adopted.pieces.len(), 2);
    let json = read_json(&out.join("calibration.json"));
    let pieces = json["adopted_baseline_pieces"].as_array().unwrap();
    assert_eq!(pieces.len(), 2);
    assert!(pieces[0]["applies_from"].is_null());
    // The break is located in the 1 Hz record, at the sample where the step happened.
    let from =
        geomag_messages::time::parse_iso(pieces[1]["applies_from"].as_str().unwrap()).unwrap();
    assert_eq!(from, jump_at, "the first sample after the step");
    let quality = std::fs::read_to_string(out.join("quality.csv")).unwrap();
    assert_eq!(
        quality.lines().count(),
        1 + 3,
        "a header and one line per day:\n{quality}"
    );
    // The 1-minute limit holds every day; the 1-second one may not with a 1 nT Y scatter.
    assert!(
        quality
            .lines()
            .skip(1)
            .all(|l| l.split(',').nth(9) == Some("pass")),
        "{quality}"
    );

    // corrected/ follows the truth across the jump: no step.
    let mut worst = [0.0_f64; 3];
    for (_, bytes) in corrected_files(&out) {
        let file = iaga2002::IagaFile::parse(std::str::from_utf8(&bytes).unwrap()).unwrap();
        for (t, v) in file.times_ns.iter().zip(&file.values) {
            if (t - jump_at).abs() > 6 * NANOS_PER_HOUR {
                continue;
            }
            let truth = scenario.true_field(*t);
            for c in 0..3 {
                worst[c] = worst[c].max((v[c] - truth[c]).abs());
            }
        }
    }
    println!(
        "{size_nt} nT in component {component}: corrected − truth within 6 h of the jump: max {worst:.3?} nT"
    );
    assert!(
        worst.iter().all(|w| *w < 1.0),
        "a step in corrected/: {worst:?}"
    );
}

/// A simulated session's files for `run --estimator state`: the variometer, the spots and the
/// true field as the reference.
struct StateSession {
    dir: tempfile::TempDir,
    csv: PathBuf,
    spots: PathBuf,
    reference: PathBuf,
}

impl StateSession {
    fn new(scenario: &Scenario) -> StateSession {
        let dir = tempfile::tempdir().unwrap();
        let (csv, spots, reference) = (
            dir.path().join("variometer.csv"),
            dir.path().join("spots.csv"),
            dir.path().join("reference.csv"),
        );
        let samples: Vec<_> = scenario.variometer_samples().collect();
        std::fs::write(&csv, write_variometer(&samples)).unwrap();
        std::fs::write(&spots, write_spots(&scenario.spots())).unwrap();
        let truth: Vec<_> = (0..scenario.sample_count())
            .map(|k| scenario.reference_sample(k))
            .collect();
        std::fs::write(&reference, write_variometer(&truth)).unwrap();
        StateSession {
            dir,
            csv,
            spots,
            reference,
        }
    }

    /// `run --estimator state` on the session into `out`, with `extra` flags.
    fn args(&self, out: &Path, extra: &[&str]) -> RunFlags {
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "--variometer".as_ref(),
            self.csv.as_os_str(),
            "--absolutes".as_ref(),
            self.spots.as_os_str(),
            "--reference".as_ref(),
            self.reference.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--estimator".as_ref(),
            "state".as_ref(),
        ];
        args.extend(extra.iter().map(std::ffi::OsStr::new));
        flags::<RunFlags>(args)
    }

    /// `run --as-streamed --imagcdf` into `out`, recorded: its outcome and the corrected
    /// stream the node published (X, Y, Z by time, from the recording).
    async fn streamed(&self, out: &Path) -> (jobs::RunOutcome, HashMap<i64, [f64; 3]>) {
        let recording = self.dir.path().join("session.mcap");
        let mut args = self.args(out, &["--as-streamed", "--imagcdf"]);
        args.record = Some(recording.clone());
        let outcome = jobs::run_files(args).await.unwrap();
        let mut stream = HashMap::new();
        for message in geomag::recording::read(&recording).unwrap() {
            if message.key.contains("/corrected/") {
                let batch: geomag_messages::CorrectedBatch =
                    geomag_messages::codec::decode(&message.payload).unwrap();
                stream.extend(batch.samples.iter().map(|s| (s.t_ns, s.xyz)));
            }
        }
        (outcome, stream)
    }
}

/// Every value of the ImagCDF `files` is the stream's at its time, bit for bit, or missing
/// where nothing was streamed: the count of values compared.
fn files_against_the_stream(files: &[PathBuf], stream: &HashMap<i64, [f64; 3]>) -> usize {
    let mut compared = 0;
    for file in files {
        let cdf = geomag_formats::imagcdf::read(&std::fs::read(file).unwrap()).unwrap();
        for (k, t) in cdf.times_ns.iter().enumerate() {
            match stream.get(t) {
                Some(xyz) => {
                    for c in 0..3 {
                        assert_eq!(
                            cdf.elements[c].values[k].to_bits(),
                            xyz[c].to_bits(),
                            "{} {k}",
                            file.display()
                        );
                    }
                    compared += 1;
                }
                None => assert!(
                    cdf.elements[0].values[k].is_nan(),
                    "{} {k}: not streamed",
                    file.display()
                ),
            }
        }
    }
    compared
}

/// `run --as-streamed` applies what the calibration node streamed: its ImagCDF values are the
/// recorded corrected topic's, unrounded, and missing before the node's first matrix. The
/// whole span's estimate (the smoother, `run` without the flag) is closer to the truth.
/// `--start/--end` limit the files, not the estimate; levels 3 and 4 refuse the flag.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_as_streamed_applies_the_nodes_stream_and_the_smoother_is_closer_to_the_truth() {
    let scenario = two_days();
    let session = StateSession::new(&scenario);
    let dir = &session.dir;
    let streamed_out = dir.path().join("streamed");
    let (streamed, stream) = session.streamed(&streamed_out).await;
    assert!(
        stream.len() as u64 > scenario.sample_count() / 2,
        "{} streamed",
        stream.len()
    );
    let days = ["xxx_20250601_pt1s_2.cdf", "xxx_20250602_pt1s_2.cdf"]
        .map(|day| streamed_out.join("imagcdf").join(day));
    assert_eq!(files_against_the_stream(&days, &stream), stream.len());

    let smoothed = jobs::run_files(session.args(&dir.path().join("smoothed"), &[]))
        .await
        .unwrap();
    let (streamed_rms, smoothed_rms) = (
        streamed.reference.unwrap().rms,
        smoothed.reference.unwrap().rms,
    );
    for c in 0..3 {
        assert!(
            smoothed_rms[c] < streamed_rms[c],
            "component {c}: smoothed {smoothed_rms:?} nT, streamed {streamed_rms:?} nT"
        );
    }

    // The second day only: its files, from the same estimate.
    let day_two = dir.path().join("day-two");
    jobs::run_files(session.args(&day_two, &["--start", "2025-06-02T00:00:00Z"]))
        .await
        .unwrap();
    let files: Vec<String> = std::fs::read_dir(day_two.join("corrected"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(files, ["xxx20250602psec.sec"]);
    let read = |dir: &Path| std::fs::read(dir.join("corrected/xxx20250602psec.sec")).unwrap();
    assert_eq!(read(&day_two), read(&dir.path().join("smoothed")));
    let minute =
        |dir: &Path| std::fs::read(dir.join("corrected-minute/xxx20250602pmin.min")).unwrap();
    assert_eq!(
        minute(&day_two),
        minute(&dir.path().join("smoothed")),
        "the first minutes filtered across midnight"
    );

    let err = jobs::run_files(session.args(
        &dir.path().join("refused"),
        &["--as-streamed", "--publication-level", "3"],
    ))
    .await
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("--as-streamed"), "{err}");
    assert!(!dir.path().join("refused").exists());
}

/// The publication levels' session at a 60 s cadence: 60 days whose offsets wander as a random
/// walk (0.25 nT/√day, INTERMAGNET's 5 nT/year, in hourly steps). `run --as-streamed` writes,
/// unrounded (ImagCDF), exactly the corrected stream the node published (the run's recording),
/// and the smoothed run (the whole span's estimate) is closer to the truth in X, Y and Z.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sixty_days_at_a_minute_cadence_as_streamed_and_smoothed() {
    let mut scenario = Scenario::paper_case(62);
    scenario.duration_ns = 60 * NANOS_PER_DAY;
    scenario.sample_interval_ns = 60_000_000_000;
    // Standard normal draws: splitmix64 and Box–Muller, the test's own.
    let mut state = 0x5EED_0060_u64;
    let mut uniform = move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut normal = move || {
        let (a, b) = (1.0 - uniform(), uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    };
    let hour = NANOS_PER_DAY / 24;
    let step_sd = 0.25 / 24f64.sqrt();
    scenario.variometer.jumps = (1..60 * 24)
        .map(|h| {
            (
                scenario.start_ns + h * hour,
                [0; 3].map(|_| step_sd * normal()),
            )
        })
        .collect();
    let session = StateSession::new(&scenario);
    let streamed_out = session.dir.path().join("streamed");
    let (streamed, stream) = session.streamed(&streamed_out).await;
    let mut days: Vec<PathBuf> = std::fs::read_dir(streamed_out.join("imagcdf"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    days.sort();
    assert_eq!(days.len(), 60);
    let compared = files_against_the_stream(&days, &stream);
    assert_eq!(compared, stream.len());
    assert!(compared > 80_000, "{compared} samples streamed");

    let smoothed = jobs::run_files(session.args(&session.dir.path().join("smoothed"), &[]))
        .await
        .unwrap();
    let (streamed_rms, smoothed_rms) = (
        streamed.reference.unwrap().rms,
        smoothed.reference.unwrap().rms,
    );
    eprintln!(
        "corrected − truth RMS (nT): streamed {streamed_rms:.3?}, smoothed {smoothed_rms:.3?}"
    );
    for c in 0..3 {
        assert!(
            smoothed_rms[c] < streamed_rms[c],
            "component {c}: smoothed {smoothed_rms:?} nT, streamed {streamed_rms:?} nT"
        );
    }
}

/// `run --estimator state` on a record whose output follows its sensor and electronics
/// temperatures (one reading a minute, 1 Hz samples): calibration.json carries both
/// coefficients within 4 SE of the truth with their SEs and T_ref, baselines.csv the
/// temperatures at each spot, states.csv the κ columns, the plots κ over time; the terms bring
/// the corrected field closer to the truth than `--temperature off`; `correct --states`
/// reproduces `run`'s corrected files byte for byte, and `correct` on the record without its
/// temperatures warns.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn run_with_temperatures_estimates_their_terms_and_correct_applies_them() {
    use geomag_calibration::simulate::{TemperatureCycle, TemperatureModel};
    let cycle = |mean_c, amplitude, warmest_hour, trend| TemperatureCycle {
        mean_c,
        diurnal_amplitude_c: amplitude,
        warmest_hour,
        trend_c_per_day: trend,
        noise_sd_c: 0.2,
        noise_hours: 2.0,
    };
    let kappa = [[0.9, 0.3], [-0.7, 0.2], [1.2, -0.4]];
    let mut scenario = two_days();
    scenario.variometer.temperature = Some(TemperatureModel::new(
        61,
        scenario.start_ns,
        scenario.duration_ns,
        60 * 1_000_000_000,
        [
            Some(cycle(20.0, 2.5, 14.0, 0.6)),
            Some(cycle(28.0, 4.0, 16.0, 0.2)),
        ],
        kappa,
    ));
    let session = StateSession::new(&scenario);
    let out = session.dir.path().join("out");
    jobs::run_files(session.args(&out, &[])).await.unwrap();
    let json = read_json(&out.join("calibration.json"));
    for (j, name) in ["sensor", "electronics"].iter().enumerate() {
        assert!(json["temperature_reference_c"][name].is_f64(), "{name}");
        for (c, axis) in ["x", "y", "z"].iter().enumerate() {
            let k = json["temperature_coefficient"][name][axis]
                .as_f64()
                .unwrap();
            let se = json["std_error"]["temperature_coefficient"][name][axis]
                .as_f64()
                .unwrap();
            assert!(se > 0.0 && se < 0.5, "{name} {axis}: SE {se}");
            assert!(
                (k - kappa[c][j]).abs() < 4.0 * se,
                "{name} {axis}: {k} vs {} (SE {se})",
                kappa[c][j]
            );
        }
    }
    assert_eq!(json["state_covariance"]["x"].as_array().unwrap().len(), 6);
    let baselines = std::fs::read_to_string(out.join("baselines.csv")).unwrap();
    assert!(baselines
        .lines()
        .next()
        .unwrap()
        .ends_with(",temperature_sensor,temperature_electronics,event"));
    let rows = geomag::outputs::baselines_csv::read(&out.join("baselines.csv")).unwrap();
    assert!(rows
        .iter()
        .all(|r| r.temperature.iter().all(|t| t.is_finite())));
    let states = std::fs::read_to_string(out.join("states.csv")).unwrap();
    assert!(states
        .lines()
        .next()
        .unwrap()
        .contains(",x_kappa_sensor_smoothed,"));
    // The plots show κ over time beside the bound, a row per temperature.
    let svg = std::fs::read_dir(out.join("plots"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.to_string_lossy()
                .ends_with("temperature-coefficients.svg")
        })
        .map(|p| std::fs::read_to_string(p).unwrap())
        .expect("plots/…temperature-coefficients.svg");
    for needle in [
        "per sensor temperature",
        "per electronics temperature",
        "±1 nT/°C bound",
    ] {
        assert!(svg.contains(needle), "{needle}");
    }
    let off = session.dir.path().join("off");
    jobs::run_files(session.args(&off, &["--temperature", "off"]))
        .await
        .unwrap();
    let rms = |dir: &Path| -> f64 {
        let json = read_json(&dir.join("calibration.json"));
        (0..3)
            .map(|c| json["reference"]["rms"][c].as_f64().unwrap().powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let (with_terms, without) = (rms(&out), rms(&off));
    assert!(
        with_terms < 0.5 * without,
        "corrected − truth RMS: {with_terms:.3} nT with the terms, {without:.3} nT without"
    );

    let again = session.dir.path().join("again");
    let mut correct = correct_args(&session.csv, &out.join("calibration.json"), &again);
    correct.states = Some(out.join("states.csv"));
    let outcome = jobs::correct_files(correct).unwrap();
    assert!(outcome.warnings.is_empty(), "{:?}", outcome.warnings);
    assert_eq!(corrected_files(&again), corrected_files(&out));

    // The same record without its temperatures: corrected without the terms, and said so.
    let bare: Vec<_> = scenario
        .variometer_samples()
        .map(|mut s| {
            s.temperature_c = f64::NAN;
            s.temperature_electronics_c = f64::NAN;
            s
        })
        .collect();
    let bare_csv = session.dir.path().join("bare.csv");
    std::fs::write(&bare_csv, write_variometer(&bare)).unwrap();
    let outcome = jobs::correct_files(correct_args(
        &bare_csv,
        &out.join("calibration.json"),
        &session.dir.path().join("bare"),
    ))
    .unwrap();
    let warnings = outcome.warnings.join("\n");
    for name in ["sensor", "electronics"] {
        assert!(
            warnings.contains(&format!("has a {name} temperature term")),
            "{warnings}"
        );
    }
}
