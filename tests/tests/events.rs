//! Operator events end to end: `run --events` on a simulated session re-levelled at a known
//! instant; the same event published with `geomag event` into a running calibration node, and
//! the recording replayed, give the file job's matrices bit for bit; bad event files.

use crate::jobs::fails_cleanly;
use crate::util::{calibration_node_with, endpoint, flags, geomag_command, Process};
use geomag::node::calibrate::{CalibrateConfig, CalibrateFlags};
use geomag::node::replay::{self, ReplayConfig};
use geomag::node::support::feeder::Pace;
use geomag::recording::{self, Recorded};
use geomag_bus::{Overflow, Retention};
use geomag_calibration::simulate::Scenario;
use geomag_formats::csv::{write_spots, write_variometer};
use geomag_messages::time::{format_iso, NANOS_PER_DAY, NANOS_PER_HOUR};
use geomag_messages::{codec, Alert, AlertKind, CalibrationMatrix, EventKind, OperatorEvent};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The log level of the processes.
const LOG: &str = "warn";

/// Where the pieces of a run's adopted baseline (calibration.json in `out`) after the first
/// begin.
fn adopted_piece_starts(out: &Path) -> Vec<String> {
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("calibration.json")).unwrap())
            .unwrap();
    json["adopted_baseline_pieces"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|p| p["applies_from"].as_str().map(str::to_string))
        .collect()
}

/// Two days of the paper's session re-levelled an hour into its storm (07:00 on the second
/// day): the matrix turns by 0.25° about north, 0.15° about east and 0.3° about down, the
/// offsets step by (8, −6, 5) nT.
fn relevelled() -> (Scenario, i64) {
    let mut scenario = Scenario::paper_case(5);
    scenario.duration_ns = 2 * NANOS_PER_DAY;
    let at = scenario.start_ns + 31 * NANOS_PER_HOUR;
    let turn = Scenario::rotation(0.25, 0.15, 0.3);
    let m = scenario.variometer.matrix;
    let changed = [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| turn[i][k] * m[k][j]).sum()));
    scenario.variometer.matrix_change = Some((at, changed));
    scenario.variometer.jumps = vec![(at, [8.0, -6.0, 5.0])];
    (scenario, at)
}

/// The session's files: variometer.csv, spots.csv and events.csv (the re-levelling).
struct Session {
    dir: tempfile::TempDir,
    scenario: Scenario,
    at: i64,
}

impl Session {
    fn new() -> Session {
        let (scenario, at) = relevelled();
        let dir = tempfile::tempdir().unwrap();
        let samples: Vec<_> = scenario.variometer_samples().collect();
        std::fs::write(
            dir.path().join("variometer.csv"),
            write_variometer(&samples),
        )
        .unwrap();
        std::fs::write(dir.path().join("spots.csv"), write_spots(&scenario.spots())).unwrap();
        std::fs::write(
            dir.path().join("events.csv"),
            format!(
                "time,kind,components,note\n{},relevel,,sensor re-levelled\n",
                format_iso(at)
            ),
        )
        .unwrap();
        Session { dir, scenario, at }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// `geomag run` on the files into `out`, with `extra` flags: its stdout.
    fn run(&self, out: &Path, extra: &[&str]) -> String {
        let s = |p: PathBuf| p.to_string_lossy().into_owned();
        let output = geomag_command()
            .args([
                "run".to_string(),
                "--variometer".into(),
                s(self.path("variometer.csv")),
                "--absolutes".into(),
                s(self.path("spots.csv")),
                "--station".into(),
                self.scenario.station.clone(),
                "--sensor".into(),
                self.scenario.sensor.clone(),
                "--out".into(),
                s(out.to_path_buf()),
            ])
            .args(extra)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "run failed: {stderr}");
        String::from_utf8(output.stdout).unwrap()
    }

    fn event(&self) -> OperatorEvent {
        OperatorEvent {
            station: self.scenario.station.clone(),
            sensor: self.scenario.sensor.clone(),
            t_ns: self.at,
            kind: EventKind::Relevel,
            components: [true; 3],
            note: "sensor re-levelled".into(),
        }
    }
}

fn matrices(recorded: &[Recorded]) -> Vec<Vec<u8>> {
    recorded
        .iter()
        .filter(|m| m.key.ends_with("/matrix"))
        .map(|m| m.payload.clone())
        .collect()
}

fn alerts(recorded: &[Recorded]) -> Vec<Alert> {
    recorded
        .iter()
        .filter(|m| m.key.ends_with("/alert"))
        .map(|m| codec::decode(&m.payload).unwrap())
        .collect()
}

/// The calibration node configured as `run --estimator state` configures its own.
fn node_config() -> CalibrateConfig {
    let flags: CalibrateFlags = flags(["--window", "all", "--estimator", "state"]);
    CalibrateConfig {
        overflow: Overflow::Block,
        variometer_silent_after: None,
        ..CalibrateConfig::try_from(&flags).unwrap()
    }
}

/// Replays `keys` of `recording` into a fresh node (after `before`, given the node's port);
/// the matrices it published.
async fn replayed_matrices(
    recording: &Path,
    keys: &[&str],
    last_sample: HashMap<String, i64>,
    before: impl AsyncFnOnce(u16),
) -> Vec<Vec<u8>> {
    let config = ReplayConfig {
        files: vec![recording.to_path_buf()],
        pace: Pace::Max,
        start_ns: None,
        end_ns: None,
        keys: keys.iter().map(|k| k.to_string()).collect(),
        looped: false,
        retention: Retention::default(),
        remap: vec![],
    };
    let (published, _) =
        calibration_node_with(node_config(), last_sample, |source, port| async move {
            before(port).await;
            replay::run(&source, config, None, std::future::pending())
                .await
                .unwrap();
        })
        .await;
    published
        .iter()
        .filter(|r| r.key.ends_with("/matrix"))
        .map(|r| r.payload.clone())
        .collect()
}

fn assert_same_matrices(what: &str, expected: &[Vec<u8>], got: &[Vec<u8>]) {
    for (i, (e, g)) in expected.iter().zip(got).enumerate() {
        if e != g {
            let (e, g): (CalibrationMatrix, CalibrationMatrix) =
                (codec::decode(e).unwrap(), codec::decode(g).unwrap());
            panic!("{what}: matrix {i} differs (seq {} vs {})", e.seq, g.seq);
        }
    }
    assert_eq!(expected.len(), got.len(), "{what}: matrices published");
}

/// `run --events` with a `relevel` at the instant the session's orientation and offsets
/// change: the run says so, raises no jump alert for the step, breaks the adopted baseline
/// there, marks the first spot after it in baselines.csv and records the event. Then the node
/// on the bus: the recording's inputs replayed (the event among them), and the same event
/// published by `geomag event` before the variometer and spots are replayed without it, give
/// the run's matrices bit for bit.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn an_event_file_and_a_published_event_give_the_same_matrices() {
    let session = Session::new();
    let out = session.path("out");
    let recording = session.path("session.mcap");
    let report = session.run(
        &out,
        &[
            "--events",
            session.path("events.csv").to_str().unwrap(),
            "--estimator",
            "state",
            "--record",
            recording.to_str().unwrap(),
        ],
    );
    let at_iso = format_iso(session.at);
    assert!(
        report.contains(&format!(
            "Operator events (1):\n  {at_iso} relevel xyz: sensor re-levelled"
        )),
        "{report}"
    );

    // The adopted baseline breaks at the event.
    assert_eq!(adopted_piece_starts(&out), [at_iso.as_str()]);
    // The first spot after it carries it in baselines.csv.
    let csv = std::fs::read_to_string(out.join("baselines.csv")).unwrap();
    assert!(csv.lines().next().unwrap().ends_with(",event"));
    let marked: Vec<&str> = csv
        .lines()
        .filter(|l| l.ends_with(",relevel:xyz"))
        .collect();
    assert_eq!(marked.len(), 1, "{csv}");
    let first_after = session
        .scenario
        .spots()
        .into_iter()
        .map(|s| s.t_ns)
        .filter(|t| *t >= session.at)
        .min()
        .unwrap();
    assert!(
        marked[0].starts_with(&format_iso(first_after)),
        "{}",
        marked[0]
    );

    // Recorded with its own topic; no jump alert for the announced step, none refused.
    let recorded = recording::read(&recording).unwrap();
    let events: Vec<OperatorEvent> = recorded
        .iter()
        .filter(|m| m.key == "geomag/SIM/event/LEMI025")
        .map(|m| codec::decode(&m.payload).unwrap())
        .collect();
    assert_eq!(events, [session.event()]);
    let raised = alerts(&recorded);
    assert!(
        !raised
            .iter()
            .any(|a| matches!(a.kind, AlertKind::Jump | AlertKind::Late) && !a.cleared),
        "{raised:#?}"
    );
    let expected = matrices(&recorded);
    assert!(expected.len() > 50, "{} matrices", expected.len());

    let last_sample = HashMap::from([(
        session.scenario.station.clone(),
        session
            .scenario
            .sample_time(session.scenario.sample_count() - 1),
    )]);
    // The recording replayed, the event among its inputs.
    let replayed = replayed_matrices(
        &recording,
        &[
            "geomag/*/variometer/*",
            "geomag/*/absolute/*",
            "geomag/*/event/*",
        ],
        last_sample.clone(),
        async |_| {},
    )
    .await;
    assert_same_matrices("replay", &expected, &replayed);

    // `geomag event` into the running node, then the variometer and spots without it.
    let time = at_iso.clone();
    let published = replayed_matrices(
        &recording,
        &["geomag/*/variometer/*", "geomag/*/absolute/*"],
        last_sample,
        async move |port| {
            let mut event = Process::geomag(
                "event process",
                LOG,
                &[
                    "event",
                    "--station",
                    "SIM",
                    "--sensor",
                    "LEMI025",
                    "--kind",
                    "relevel",
                    "--time",
                    &time,
                    "--note",
                    "sensor re-levelled",
                    "-e",
                    &endpoint(port),
                    "--no-multicast-scouting",
                ],
            );
            assert!(event.wait().await.success());
        },
    )
    .await;
    assert_same_matrices("geomag event", &expected, &published);

    // Without the event the step is found from the spots: a jump alert.
    let unannounced = session.path("unannounced");
    session.run(
        &unannounced,
        &[
            "--estimator",
            "state",
            "--record",
            session.path("plain.mcap").to_str().unwrap(),
        ],
    );
    let plain = recording::read(&session.path("plain.mcap")).unwrap();
    assert!(
        alerts(&plain)
            .iter()
            .any(|a| a.kind == AlertKind::Jump && a.t_ns >= session.at),
        "the unannounced step raised no jump alert"
    );
}

/// An event file with a bad row ends the run with exit status 1, nothing written, naming the
/// file, the line and the field.
#[test]
fn bad_event_rows_name_file_line_and_field() {
    let session = Session::new();
    let out = session.path("out");
    for (row, field) in [
        ("2025-06-02T07:00:00Z,moved,,", "kind"),
        ("2025-06-02T07:00:00Z,relevel,xw,", "components"),
        ("2025-06-02 07h00,relevel,,", "time"),
    ] {
        let events = session.path("bad-events.csv");
        std::fs::write(
            &events,
            format!("time,kind,components,note\n2025-06-01T12:00:00Z,jump,z,ok\n{row}\n"),
        )
        .unwrap();
        let s = |p: PathBuf| p.to_string_lossy().into_owned();
        let args = [
            "run".to_string(),
            "--variometer".into(),
            s(session.path("variometer.csv")),
            "--absolutes".into(),
            s(session.path("spots.csv")),
            "--events".into(),
            s(events.clone()),
            "--out".into(),
            s(out.clone()),
        ];
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        fails_cleanly(
            &args,
            &out,
            &format!("{}:3: field {field}", events.display()),
        );
    }
}

/// Under the window estimator (`run`'s default) the event restarts the window at its instant,
/// as a confirmed jump does: every matrix after it rests on spots from it on, the adopted
/// baseline breaks there, and no jump alert is raised for the step.
#[test]
fn under_the_window_estimator_the_event_restarts_the_window() {
    let session = Session::new();
    let out = session.path("out");
    let recording = session.path("window.mcap");
    session.run(
        &out,
        &[
            "--events",
            session.path("events.csv").to_str().unwrap(),
            "--record",
            recording.to_str().unwrap(),
        ],
    );
    assert_eq!(
        adopted_piece_starts(&out),
        [format_iso(session.at).as_str()]
    );
    let recorded = recording::read(&recording).unwrap();
    let after: Vec<CalibrationMatrix> = matrices(&recorded)
        .iter()
        .map(|b| codec::decode::<CalibrationMatrix>(b).unwrap())
        .filter(|m| m.t_ns >= session.at)
        .collect();
    assert!(after.len() > 20, "{} matrices after the event", after.len());
    assert!(
        after.iter().all(|m| m.window_ns[0] >= session.at),
        "a window reaching before the event"
    );
    assert!(!alerts(&recorded)
        .iter()
        .any(|a| a.kind == AlertKind::Jump && !a.cleared));
}
