//! DI-flux readings from the command line: `geomag di` on USGS and MagPy files, bad readings,
//! `run` on reading files, `demo --absolutes di`.

use crate::util::until_subscribed;

/// The calibration node's input keys, as it subscribes to them.
const INPUTS: [&str; 2] = ["geomag/*/variometer/*", "geomag/*/absolute/*"];
use geomag::inputs::readings::to_usgs;
use geomag_calibration::simulate::Scenario;
use geomag_calibration::theodolite::{scenario_readings, ReadingNoise, Technique, Theodolite};
use geomag_formats::csv::write_variometer;
use geomag_formats::di::write_usgs;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;

fn shared(path: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../../shared/data/{path}",
        env!("CARGO_MANIFEST_DIR")
    ))
}

/// The instant of the spot of a simulated reading (on MagPy's sheet) written as a USGS file:
/// the file's first WestDown pointing, the sheet's first WestUp (`to_usgs`).
fn first_west_down(reading: &geomag_calibration::di::Reading) -> i64 {
    reading
        .pointings
        .iter()
        .filter(|p| p.position == geomag_calibration::di::Position::WestUp)
        .map(|p| p.t_ns)
        .min()
        .unwrap()
}

fn geomag(args: &[&std::ffi::OsStr]) -> Output {
    crate::util::geomag_command().args(args).output().unwrap()
}

fn di(files: &[&Path], extra: &[&str], out: &Path) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec!["di".as_ref()];
    args.extend(files.iter().map(|p| p.as_os_str()));
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    args.extend(["--out".as_ref(), out.as_os_str()]);
    geomag(&args)
}

fn readings(out: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(out.join("readings.json")).unwrap();
    serde_json::from_str::<Value>(&text)
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

fn spots_csv(out: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(out.join("spots.csv"))
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
fn usgs_readings_become_readings_json_and_spots_csv() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let file = shared("usgs/residual/BOU20200422.json");
    let output = di(&[&file], &[], &out);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let list = readings(&out);
    assert_eq!(list.len(), 4);
    let fixture: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    let west_down = fixture[0]["measurements"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["measurement_type"] == "WestDown")
        .unwrap()["time"]
        .as_str()
        .unwrap()
        .to_string();
    let first = &list[0];
    assert_eq!(first["time"], format!("{west_down}Z"));
    assert_eq!(first["station"], "BOU");
    assert_eq!(first["collimation"], Value::Null);
    assert_eq!(first["scale_value"], Value::Null);
    let elements: Vec<&str> = first["absolutes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["element"].as_str().unwrap())
        .collect();
    assert_eq!(elements, ["D", "H", "Z"]);
    let d = first["absolutes"][0]["absolute"].as_f64().unwrap();
    let published = fixture[0]["absolutes"][0]["absolute"].as_f64().unwrap();
    assert!((d - published).abs() < 1e-4, "{d} vs {published}");
    let rows = spots_csv(&out);
    assert_eq!(rows[0], ["time", "x", "y", "z", "f", "instrument", "pier"]);
    assert_eq!(rows.len(), 5);
    for (row, reading) in rows[1..].iter().zip(&list) {
        assert_eq!(row[0], reading["spot"]["time"].as_str().unwrap());
        let v: Vec<f64> = row[1..5].iter().map(|x| x.parse().unwrap()).collect();
        // f is the magnitude of x, y, z: the spot reader's consistency check holds.
        assert!(((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() - v[3]).abs() < 1e-6);
        assert_eq!(row[5..], ["di", "MainPCDCP"]);
    }
}

#[test]
fn magpy_readings_take_the_variometer_and_the_pier_correction() {
    let dir = tempfile::tempdir().unwrap();
    let file = shared("magpy/di/2015-02-04_19-02-00_2_NXY.txt");
    let variometer = shared("magpy/di/NXY20150204vsec-18-21.sec");
    let v = variometer.to_str().unwrap();
    let out = dir.path().join("out");
    let output = di(&[&file], &["--variometer", v], &out);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let reading = &readings(&out)[0];
    assert_eq!(reading["station"], "NXY");
    assert_eq!(reading["pier"], "2");
    assert_eq!(reading["pier_correction_nt"], -0.8);
    assert_eq!(reading["frame"], "variometer u, v, w as h, e, z");
    let dec_s0 = reading["collimation"]["dec_s0"].as_f64().unwrap();
    assert!((dec_s0 - 16.815).abs() < 0.01, "{dec_s0}");
    let f = reading["f_nt"].as_f64().unwrap();

    let again = dir.path().join("again");
    let output = di(
        &[&file],
        &["--variometer", v, "--pier-correction", "1.2"],
        &again,
    );
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let overridden = &readings(&again)[0];
    assert_eq!(overridden["pier_correction_nt"], 1.2);
    let shifted = overridden["f_nt"].as_f64().unwrap() - f;
    assert!((shifted - 2.0).abs() < 1e-6, "F moved by {shifted}");

    // Without the variometer the reading has no ordinates: an error naming the position.
    let blind = dir.path().join("blind");
    let output = di(&[&file], &[], &blind);
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("reading 1: WestDown pointing at 2015-02-04T19:03:30Z: no variometer ordinates (the file has none: give --variometer)"), "{stderr}");
    assert!(!blind.exists(), "nothing written");
}

/// A USGS file with three bad readings out of four, and MagPy files with 15 positions and an
/// unknown unit: each reported with file, reading and field; the good one still evaluated.
#[test]
fn bad_readings_are_named_and_the_others_evaluated() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(shared("usgs/residual/BOU20190702.json")).unwrap();
    let mut list: Vec<Value> = serde_json::from_str(&text).unwrap();
    let measurements = |r: &mut Value| r["measurements"].as_array_mut().unwrap().clone();
    // Reading 2: no EastUp. Reading 3: a pointing without ordinates. Reading 4: a residual
    // larger than the field.
    let m = measurements(&mut list[1]);
    list[1]["measurements"] = Value::Array(
        m.into_iter()
            .filter(|m| m["measurement_type"] != "EastUp")
            .collect(),
    );
    assert_eq!(list[2]["measurements"][6]["measurement_type"], "WestUp");
    list[2]["measurements"][6]["h"] = Value::Null;
    list[3]["measurements"][9]["residual"] = serde_json::json!(60000.0);
    let usgs = dir.path().join("BOU-bad.json");
    std::fs::write(&usgs, serde_json::to_string(&list).unwrap()).unwrap();

    let magpy = std::fs::read_to_string(shared("magpy/di/2015-02-04_19-02-00_2_NXY.txt")).unwrap();
    let fifteen: String = {
        let mut lines: Vec<&str> = magpy.lines().collect();
        let at = lines.iter().position(|l| *l == "Positions:").unwrap();
        lines.drain(at + 15..at + 17);
        lines.join("\n") + "\n"
    };
    let short = dir.path().join("2015-02-04_19-02-00_2_NXY-short.txt");
    std::fs::write(&short, fifteen).unwrap();
    let mil = dir.path().join("2015-02-04_19-02-00_2_NXY-mil.txt");
    std::fs::write(
        &mil,
        magpy.replace("Abs-TheoUnit: gon", "Abs-TheoUnit: mil"),
    )
    .unwrap();

    let out = dir.path().join("out");
    let output = di(&[&usgs, &short, &mil], &[], &out);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let warnings: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("WARNING: "))
        .collect();
    let u = usgs.display().to_string();
    assert_eq!(warnings.len(), 5, "{stderr}");
    assert!(
        warnings[0].starts_with(&format!("WARNING: {u}: reading 2: no EastUp pointing")),
        "{stderr}"
    );
    let west_up = list[2]["measurements"][6]["time"].as_str().unwrap();
    assert!(
        warnings[1].starts_with(&format!(
            "WARNING: {u}: reading 3: WestUp pointing at {west_up}Z: no variometer ordinates"
        )),
        "{stderr}"
    );
    assert!(
        warnings[2].starts_with(&format!(
            "WARNING: {u}: reading 4: NorthUp residual 60000 nT is not smaller than the field"
        )),
        "{stderr}"
    );
    assert!(
        warnings[3].contains("reading 1: field Positions: 15 position lines"),
        "{stderr}"
    );
    assert!(
        warnings[4].contains("reading 1: field # Abs-TheoUnit: unknown angle unit \"mil\""),
        "{stderr}"
    );
    let evaluated = readings(&out);
    assert_eq!(evaluated.len(), 6);
    assert!(evaluated[0].get("error").is_none());
    assert!(evaluated[1]["error"]
        .as_str()
        .unwrap()
        .contains("no EastUp pointing"));
    assert_eq!(spots_csv(&out).len(), 2, "one spot: the good reading's");

    // A file of bad readings alone: exit 1, nothing written.
    let none = dir.path().join("none");
    let output = di(&[&short], &[], &none);
    assert_eq!(output.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&output.stderr).contains("no reading could be evaluated"));
    assert!(!none.exists());
}

/// Four days of simulated readings every 30 min, written as USGS reading JSON beside the
/// misoriented variometer's record: `run` on them fits the true matrix within 4 SE.
#[test]
fn run_on_four_days_of_readings_finds_the_true_matrix() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Scenario::paper_case(11);
    let noise = ReadingNoise {
        angle_deg: 4e-4,
        residual_nt: 0.1,
    };
    let readings = scenario_readings(
        &scenario,
        &Theodolite::default(),
        Technique::Residual { off_deg: 0.02 },
        noise,
    );
    let usgs: Vec<_> = readings.iter().map(|r| to_usgs(r, "SIM", "A")).collect();
    let file = dir.path().join("SIM-readings.json");
    std::fs::write(&file, write_usgs(&usgs)).unwrap();
    let variometer = dir.path().join("vario.csv");
    let samples: Vec<_> = scenario.variometer_samples().collect();
    std::fs::write(&variometer, write_variometer(&samples)).unwrap();
    let out = dir.path().join("out");
    let output = geomag(&[
        "run".as_ref(),
        "--variometer".as_ref(),
        variometer.as_os_str(),
        "--absolutes".as_ref(),
        file.as_os_str(),
        "--station".as_ref(),
        "SIM".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("calibration.json")).unwrap())
            .unwrap();
    assert_eq!(json["model"], "full");
    assert_eq!(
        json["spots_used"].as_u64().unwrap() as usize,
        readings.len()
    );
    crate::jobs::assert_matches_truth(&json, &scenario);
}

#[test]
fn the_demo_runs_on_di_readings() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let output = geomag(&[
        "demo".as_ref(),
        "--absolutes".as_ref(),
        "di".as_ref(),
        "--days".as_ref(),
        "1".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("DI-flux readings every 30 min"), "{stdout}");
    assert!(stdout.contains("48 used"), "{stdout}");
    // The simulated readings read back through `geomag di` to the same spots.
    let again = dir.path().join("again");
    let output = di(&[&out.join("di-readings.json")], &[], &again);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(spots_csv(&again), spots_csv(&out));
}

/// The processes of a session: a calibration node giving the DI instrument 3.5 days of
/// lateness, a recorder, and the sources in the order of the story: AutoDIF spots, the
/// variometer up to day 3.3, a DI reading of day 0.2 typed in then (3.1 days late), the rest
/// of the variometer. The reading is fitted; replaying the recording into a fresh node gives
/// the same matrices.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_reading_typed_in_three_days_late_is_fitted_and_replays_the_same() {
    use crate::util::{
        bounded_for, endpoint, number_after, probe, until_recorded, Process, Seen, ANY_PORT,
        RECORDER_LOG, SESSION_TIMEOUT,
    };
    use geomag_formats::csv::write_spots;
    use geomag_messages::time::NANOS_PER_DAY;
    use geomag_messages::{
        codec, BaselinePoint, BaselineStatus, CalibrationMatrix, CorrectedBatch,
    };

    const LOG: &str = "warn";
    // The sources also say what they published when they are done.
    const SOURCE_LOG: &str = "warn,geomag::node::support::feeder=info";
    let dir = tempfile::tempdir().unwrap();
    let mut scenario = Scenario::paper_case(17);
    scenario.sample_interval_ns = 10 * 1_000_000_000;
    let samples: Vec<_> = scenario.variometer_samples().collect();
    let split = scenario.start_ns + 3 * NANOS_PER_DAY + 3 * NANOS_PER_DAY / 10;
    let at = samples.partition_point(|s| s.t_ns < split);
    let part = |name: &str, s: &[geomag_messages::VariometerSample]| {
        let path = dir.path().join(name);
        std::fs::write(&path, write_variometer(s)).unwrap();
        path
    };
    let first = part("part1.csv", &samples[..at]);
    let second = part("part2.csv", &samples[at..]);
    let spots = dir.path().join("spots.csv");
    std::fs::write(&spots, write_spots(&scenario.spots())).unwrap();
    // A reading of day 0.2 without ordinates: the absolute node reduces it with the record.
    let reading = scenario_readings(
        &scenario,
        &Theodolite::default(),
        Technique::Null,
        ReadingNoise::default(),
    )
    .swap_remove(10);
    let spot_ns = first_west_down(&reading);
    let mut usgs = to_usgs(&reading, "SIM", "A");
    for m in &mut usgs.measurements {
        m.hez = None;
    }
    let di_file = dir.path().join("typed-in.json");
    std::fs::write(&di_file, write_usgs(&[usgs])).unwrap();
    let last_t = samples.last().unwrap().t_ns;

    // Every process meets at one router, which knows every subscription.
    let router = Process::geomag(
        "router",
        LOG,
        &["router", "-l", ANY_PORT, "--no-multicast-scouting"],
    );
    let port = router.port().await;
    let at_router = |args: &[&str]| {
        let mut all: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        all.extend([
            "-e".to_string(),
            endpoint(port),
            "--no-multicast-scouting".to_string(),
        ]);
        all
    };
    let calibrate = || {
        Process::geomag(
            "calibrate process",
            LOG,
            &at_router(&[
                "calibrate",
                "--overflow",
                "block",
                "--lateness-for",
                "di=84h",
            ]),
        )
    };
    let session = crate::util::router_client(port).await;
    let outputs = || {
        probe(
            &session,
            &["geomag/SIM/calibration/*/*", "geomag/SIM/corrected/*"],
        )
    };
    let node = calibrate();
    let recording = dir.path().join("session.mcap");
    // The recorder keeps the inputs (what is replayed below), and says every 100 ms how many
    // messages it has written.
    let recorder = Process::geomag(
        "record process",
        RECORDER_LOG,
        &at_router(&[
            "record",
            "--overflow",
            "block",
            "--keys",
            "geomag/SIM/variometer/*",
            "--keys",
            "geomag/SIM/absolute/*",
            "--status-every",
            "100ms",
            "--out",
            recording.to_str().unwrap(),
        ]),
    );
    // Sources start once the node and the recorder subscribe (their subscribers' liveliness
    // tokens at the router): what is published before would reach neither.
    until_subscribed(
        &session,
        &[
            INPUTS[0],
            INPUTS[1],
            "geomag/SIM/variometer/*",
            "geomag/SIM/absolute/*",
        ],
    )
    .await;
    let wait_for_end = |outputs: geomag_bus::Inbox| async move {
        let mut matrices: Vec<CalibrationMatrix> = Vec::new();
        let mut di_status = None;
        let seen = Seen::new();
        bounded_for(
            SESSION_TIMEOUT,
            "the corrected field of the last sample",
            &seen,
            async {
                loop {
                    let received = outputs.recv().await.unwrap();
                    if received.key.ends_with("/matrix") {
                        matrices.push(codec::decode(&received.payload).unwrap());
                    } else if received.key.ends_with("/baseline") {
                        let b: BaselinePoint = codec::decode(&received.payload).unwrap();
                        if b.t_ns == spot_ns {
                            di_status = Some(b.status);
                        }
                    } else if received.key.contains("/corrected/") {
                        let batch: CorrectedBatch = codec::decode(&received.payload).unwrap();
                        if let Some(last) = batch.samples.last() {
                            seen.note(format!(
                                "{} matrices, corrected up to {}",
                                matrices.len(),
                                geomag_messages::time::format_iso(last.t_ns)
                            ));
                        }
                        if batch.samples.last().map(|s| s.t_ns) == Some(last_t) {
                            break;
                        }
                    }
                }
            },
        )
        .await;
        (matrices, di_status)
    };
    // Drained while the sources publish: the probe's queue is bounded.
    let live = tokio::spawn(wait_for_end(outputs().await));
    // What the sources published, as each says when it is done: batches, samples, spots.
    let mut published = [0usize; 3];
    let spots_arg = format!("csv:{}", spots.display());
    let first_arg = format!("csv:{}", first.display());
    let second_arg = format!("csv:{}", second.display());
    let di_arg = format!("di:{}", di_file.display());
    for (what, args) in [
        ("autodif spots", vec!["absolute", "--source", &spots_arg]),
        (
            "variometer to day 3.3",
            vec!["variometer", "--source", &first_arg, "--sensor", "LEMI025"],
        ),
        (
            "the reading typed in",
            vec![
                "absolute",
                "--source",
                &di_arg,
                "--variometer",
                first.to_str().unwrap(),
            ],
        ),
        (
            "variometer to the end",
            vec!["variometer", "--source", &second_arg, "--sensor", "LEMI025"],
        ),
    ] {
        let mut all = args.clone();
        all.extend(["--station", "SIM", "--pace", "max"]);
        let mut p = Process::geomag(what, SOURCE_LOG, &at_router(&all));
        assert!(p.wait().await.success(), "{what}");
        let done = p
            .until_line("what it published", |l| {
                l.contains("source done").then(|| {
                    ["batches: ", "samples: ", "spots: "].map(|field| {
                        number_after(l, field)
                            .unwrap_or_else(|| panic!("{what}: no counts in {l:?}"))
                            as usize
                    })
                })
            })
            .await;
        for (total, n) in published.iter_mut().zip(done) {
            *total += n;
        }
    }
    let (live, di_status) = live.await.unwrap();
    assert_eq!(
        di_status,
        Some(BaselineStatus::Used),
        "the reading typed in is fitted"
    );
    // Every input published, as the sources count them: each sample and each spot once. The
    // recorder has written as many messages before it stops.
    let [batches, input_samples, input_spots] = published;
    assert_eq!(input_samples, samples.len(), "every sample published");
    assert_eq!(
        input_spots,
        scenario.spots().len() + 1,
        "every spot published"
    );
    until_recorded(&recorder, (batches + input_spots) as u64).await;
    recorder.stop().await;
    node.stop().await;
    let recorded = geomag::recording::read(&recording).unwrap();
    let recorded_samples: usize = recorded
        .iter()
        .filter(|m| m.key.contains("/variometer/"))
        .map(|m| {
            codec::decode::<geomag_messages::VariometerBatch>(&m.payload)
                .unwrap()
                .samples
                .len()
        })
        .sum();
    assert_eq!(
        recorded_samples,
        samples.len(),
        "the recording holds every sample"
    );
    let recorded_spots = recorded
        .iter()
        .filter(|m| m.key.contains("/absolute/"))
        .count();
    assert_eq!(recorded_spots, scenario.spots().len() + 1, "and every spot");

    // Replay the recorded inputs into a fresh node.
    let node = calibrate();
    until_subscribed(&session, &INPUTS).await;
    let outputs = outputs().await;
    let mut replay = Process::geomag(
        "replay process",
        LOG,
        &at_router(&[
            "replay",
            recording.to_str().unwrap(),
            "--rate",
            "max",
            "--keys",
            "geomag/*/variometer/*",
            "--keys",
            "geomag/*/absolute/*",
        ]),
    );
    let (replayed, di_status) = wait_for_end(outputs).await;
    assert!(replay.wait().await.success());
    assert_eq!(di_status, Some(BaselineStatus::Used));
    node.stop().await;
    router.stop().await;
    let _ = session.close().await;
    let text = |m: &[CalibrationMatrix]| m.iter().map(|m| format!("{m:?}")).collect::<Vec<_>>();
    assert!(live.len() > 100, "{} matrices", live.len());
    assert_eq!(
        text(&live),
        text(&replayed),
        "the replay gives the same matrices"
    );
}

/// A reading without ordinates published by `absolute --source di:` with no `--variometer`:
/// the node waits for the station's variometer stream to cover it, then publishes its spot
/// with the variometer values it was reduced with.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_reading_without_ordinates_waits_for_the_variometer_stream() {
    use crate::util::{bounded, connected, endpoint, probe, Process, ANY_PORT};
    use geomag_messages::time::NANOS_PER_DAY;
    use geomag_messages::{codec, AbsoluteSpot};

    let dir = tempfile::tempdir().unwrap();
    let mut scenario = Scenario::paper_case(23);
    scenario.sample_interval_ns = 10 * 1_000_000_000;
    scenario.duration_ns = NANOS_PER_DAY / 4;
    let samples: Vec<_> = scenario.variometer_samples().collect();
    let variometer = dir.path().join("vario.csv");
    std::fs::write(&variometer, write_variometer(&samples)).unwrap();
    let reading = scenario_readings(
        &scenario,
        &Theodolite::default(),
        Technique::Null,
        ReadingNoise::default(),
    )
    .swap_remove(2);
    let mut usgs = to_usgs(&reading, "SIM", "A");
    for m in &mut usgs.measurements {
        m.hez = None;
    }
    let file = dir.path().join("reading.json");
    std::fs::write(&file, write_usgs(&[usgs])).unwrap();

    let source = format!("di:{}", file.display());
    let mut absolute = Process::geomag(
        "absolute process",
        "warn",
        &[
            "absolute",
            "--source",
            &source,
            "--station",
            "SIM",
            "--pace",
            "max",
            "-l",
            ANY_PORT,
            "--no-multicast-scouting",
        ],
    );
    let port = absolute.port().await;
    let session = connected(port).await;
    let spots = probe(&session, &["geomag/SIM/absolute/*"]).await;
    let csv = format!("csv:{}", variometer.display());
    let mut vario = Process::geomag(
        "variometer process",
        "warn",
        &[
            "variometer",
            "--source",
            &csv,
            "--station",
            "SIM",
            "--sensor",
            "LEMI025",
            "--pace",
            "max",
            "-e",
            &endpoint(port),
            "--no-multicast-scouting",
        ],
    );
    let received = bounded("the DI spot", spots.recv()).await.unwrap();
    let spot: AbsoluteSpot = codec::decode(&received.payload).unwrap();
    assert!(vario.wait().await.success());
    assert!(absolute.wait().await.success());
    assert_eq!(spot.instrument, "di");
    assert_eq!(spot.t_ns, first_west_down(&reading));
    // The stream's values at the spot: 10 s samples, the spot on one of them or between two.
    let k = samples.partition_point(|s| s.t_ns < spot.t_ns);
    let (a, b) = (samples[k - 1], samples[k]);
    let w = (spot.t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
    let expected: Vec<f64> = (0..3)
        .map(|c| a.uvw[c] + w * (b.uvw[c] - a.uvw[c]))
        .collect();
    let got = spot
        .variometer
        .expect("the variometer values the reading was reduced with");
    for c in 0..3 {
        assert!(
            (got[c] - expected[c]).abs() < 1e-9,
            "{got:?} vs {expected:?}"
        );
    }
    let _ = session.close().await;
}

/// A 1-s variometer CSV (u, v, w = the reading file's h, e, z; f its F) interpolated linearly
/// between the instants of the file's measurements, every second from the first to the last.
fn record_from_readings(readings: &[Value]) -> String {
    let mut rows: Vec<(i64, [f64; 4])> = Vec::new();
    for reading in readings {
        for m in reading["measurements"].as_array().unwrap() {
            let (Some(t), Some(h), Some(e), Some(z), Some(f)) = (
                m["time"].as_str(),
                m["h"].as_f64(),
                m["e"].as_f64(),
                m["z"].as_f64(),
                m["f"].as_f64(),
            ) else {
                continue;
            };
            let t_ns = geomag_messages::time::parse_iso(t).unwrap();
            rows.push((t_ns, [h, e, z, f]));
        }
    }
    rows.sort_by_key(|r| r.0);
    rows.dedup_by_key(|r| r.0);
    let second = 1_000_000_000;
    let mut text = String::from("time,u,v,w,f\n");
    for pair in rows.windows(2) {
        let ((t0, a), (t1, b)) = (pair[0], pair[1]);
        let mut t = t0;
        while t < t1 {
            let w = (t - t0) as f64 / (t1 - t0) as f64;
            let v: Vec<String> = (0..4)
                .map(|c| format!("{:.4}", a[c] + w * (b[c] - a[c])))
                .collect();
            text.push_str(&format!(
                "{},{}\n",
                geomag_messages::time::format_iso(t),
                v.join(",")
            ));
            t += second;
        }
    }
    let (t, last) = rows.last().unwrap();
    text.push_str(&format!(
        "{},{:.4},{:.4},{:.4},{:.4}\n",
        geomag_messages::time::format_iso(*t),
        last[0],
        last[1],
        last[2],
        last[3]
    ));
    text
}

/// Each real BOU reading day run on its own with a record made of its own ordinates and F:
/// the spots' F and the corrected field's F are both reduced to the DI pier with the files'
/// −22 nT, so ΔF (quality.csv, the BLV's daily ΔF) is near zero, not −22 or +22 nT.
#[test]
fn bou_readings_give_delta_f_near_zero_with_their_own_pier_correction() {
    for name in ["BOU20190702.json", "BOU20200422.json"] {
        let path = shared(&format!("usgs/residual/{name}"));
        let readings: Vec<Value> =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(readings[0]["pier_correction"], -22.0);
        let dir = tempfile::tempdir().unwrap();
        let record = dir.path().join("bou-record.csv");
        std::fs::write(&record, record_from_readings(&readings)).unwrap();
        let out = dir.path().join("out");
        let output = geomag(&[
            "run".as_ref(),
            "--variometer".as_ref(),
            record.as_os_str(),
            "--absolutes".as_ref(),
            path.as_os_str(),
            "--station".as_ref(),
            "BOU".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{name}: {stderr}");
        let quality = std::fs::read_to_string(out.join("quality.csv")).unwrap();
        let header: Vec<&str> = quality.lines().next().unwrap().split(',').collect();
        let column = header.iter().position(|h| *h == "delta_f_mean_nt").unwrap();
        let days: Vec<Vec<&str>> = quality
            .lines()
            .skip(1)
            .map(|l| l.split(',').collect())
            .collect();
        assert_eq!(days.len(), 1, "{name}: {quality}");
        let delta_f: f64 = days[0][column].parse().unwrap();
        println!("{name}: ΔF mean {delta_f:.3} nT");
        assert!(delta_f.abs() < 0.5, "{name}: ΔF {delta_f} nT\n{quality}");
        // The calibration names the pier correction its corrected F took.
        let calibration: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("calibration.json")).unwrap())
                .unwrap();
        assert_eq!(calibration["f_pier_correction"], -22.0, "{name}");
        // The BLV's daily ΔF is the same value, to its two decimals.
        let year = &name[3..7];
        let blv = std::fs::read_to_string(out.join(format!("BOU{year}.blv"))).unwrap();
        let day: usize = {
            let (y, m, d) = (
                year.parse::<i64>().unwrap(),
                name[7..9].parse::<u32>().unwrap(),
                name[9..11].parse::<u32>().unwrap(),
            );
            geomag_messages::time::day_of_year(y, m, d) as usize
        };
        let adopted = blv
            .lines()
            .skip_while(|l| l.trim() != "*")
            .skip(1)
            .nth(day - 1)
            .unwrap();
        let blv_delta_f: f64 = adopted.split_whitespace().nth(5).unwrap().parse().unwrap();
        assert!(
            (blv_delta_f - delta_f).abs() <= 0.005 + 1e-9,
            "{name}: BLV ΔF {blv_delta_f} vs {delta_f}: {adopted}"
        );
        // --pier-correction overrides the files' value for the spots and the corrected F
        // alike: ΔF stays near zero.
        let out = dir.path().join("out-flag");
        let output = geomag(&[
            "run".as_ref(),
            "--variometer".as_ref(),
            record.as_os_str(),
            "--absolutes".as_ref(),
            path.as_os_str(),
            "--station".as_ref(),
            "BOU".as_ref(),
            "--pier-correction".as_ref(),
            "-10".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ]);
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        let quality = std::fs::read_to_string(out.join("quality.csv")).unwrap();
        let line: Vec<&str> = quality.lines().nth(1).unwrap().split(',').collect();
        let flagged: f64 = line[column].parse().unwrap();
        assert!(
            flagged.abs() < 0.5,
            "{name} --pier-correction -10: ΔF {flagged}"
        );
        let spots = std::fs::read_to_string(out.join("baselines.csv")).unwrap();
        assert!(!spots.is_empty());
    }
}
