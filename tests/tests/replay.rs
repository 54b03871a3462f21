//! Replaying committed recordings: the determinism contract.

use crate::util::calibration_node;
use geomag::node::replay::{self, ReplayConfig};
use geomag::node::support::feeder::Pace;
use geomag::recording::{self, Recorded};
use geomag_bus::{Received, Retention};
use geomag_messages::{codec, CalibrationMatrix, Model, VariometerBatch};
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

fn recording_path() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../recordings/demo-1day.mcap"
    ))
}

const INPUTS: [&str; 2] = ["geomag/*/variometer/*", "geomag/*/absolute/*"];

/// Replays the recording's input topics into a fresh calibration node; returns what it published.
async fn replay_inputs() -> Vec<Received> {
    let recorded = recording::read(&recording_path()).unwrap();
    let mut last_sample = HashMap::new();
    for m in recorded.iter().filter(|m| m.key.contains("/variometer/")) {
        let batch: VariometerBatch = codec::decode(&m.payload).unwrap();
        let t = batch.samples.last().unwrap().t_ns;
        let e = last_sample.entry(batch.station.clone()).or_insert(t);
        *e = (*e).max(t);
    }
    let config = ReplayConfig {
        files: vec![recording_path()],
        pace: Pace::Max,
        start_ns: None,
        end_ns: None,
        keys: INPUTS.iter().map(|k| k.to_string()).collect(),
        looped: false,
        retention: Retention::default(),
        remap: vec![],
    };
    let (published, _) = calibration_node(last_sample, |source| async move {
        replay::run(&source, config, None, std::future::pending())
            .await
            .unwrap();
    })
    .await;
    published
}

/// The calibration outputs (matrix, baseline, diagnostic, alert), per key, in order.
fn calibration_outputs<'a>(
    messages: impl Iterator<Item = (&'a str, &'a [u8])>,
) -> BTreeMap<String, Vec<Vec<u8>>> {
    let mut by_key: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for (key, payload) in messages {
        if key.contains("/calibration/") {
            by_key
                .entry(key.to_string())
                .or_default()
                .push(payload.to_vec());
        }
    }
    by_key
}

/// Panics naming the first differing message.
fn assert_same(what: &str, expected: &[Vec<u8>], got: &[Vec<u8>]) {
    for (i, (e, g)) in expected.iter().zip(got).enumerate() {
        if e != g {
            let detail = match (
                codec::decode::<CalibrationMatrix>(e),
                codec::decode::<CalibrationMatrix>(g),
            ) {
                (Ok(e), Ok(g)) => format!(" (seq {} vs seq {})", e.seq, g.seq),
                _ => String::new(),
            };
            panic!("{what}: message {i} differs{detail}");
        }
    }
    assert_eq!(
        expected.len(),
        got.len(),
        "{what}: {} messages expected, {} received",
        expected.len(),
        got.len()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn replaying_the_inputs_reproduces_the_recorded_matrices() {
    let recorded: Vec<Recorded> = recording::read(&recording_path()).unwrap();
    let recorded_matrices: Vec<Vec<u8>> = recorded
        .iter()
        .filter(|m| m.key.ends_with("/matrix"))
        .map(|m| m.payload.clone())
        .collect();
    let full = recorded_matrices
        .iter()
        .filter(|b| codec::decode::<CalibrationMatrix>(b).unwrap().model == Model::Full)
        .count();
    assert!(full >= 10, "the recording holds {full} full matrices");
    let seqs: Vec<u64> = recorded_matrices
        .iter()
        .map(|b| codec::decode::<CalibrationMatrix>(b).unwrap().seq)
        .collect();
    assert_eq!(seqs, (1..=seqs.len() as u64).collect::<Vec<_>>());

    let published = replay_inputs().await;
    let replayed: Vec<Vec<u8>> = published
        .iter()
        .filter(|r| r.key.ends_with("/matrix"))
        .map(|r| r.payload.clone())
        .collect();
    assert_same("matrices", &recorded_matrices, &replayed);

    // The baselines and diagnostics too.
    let expected = calibration_outputs(
        recorded
            .iter()
            .map(|m| (m.key.as_str(), m.payload.as_slice())),
    );
    let got = calibration_outputs(
        published
            .iter()
            .map(|r| (r.key.as_str(), r.payload.as_slice())),
    );
    assert_eq!(
        expected.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>()
    );
    for (key, messages) in &expected {
        assert_same(key, messages, &got[key]);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_replays_give_byte_identical_calibration_outputs() {
    let first = replay_inputs().await;
    let second = replay_inputs().await;
    let a = calibration_outputs(first.iter().map(|r| (r.key.as_str(), r.payload.as_slice())));
    let b = calibration_outputs(
        second
            .iter()
            .map(|r| (r.key.as_str(), r.payload.as_slice())),
    );
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (key, messages) in &a {
        assert_same(key, messages, &b[key]);
    }
    let minutes = |published: &[Received]| -> Vec<Vec<u8>> {
        published
            .iter()
            .filter(|r| r.key == "geomag/SIM/minute/LEMI025")
            .map(|r| r.payload.clone())
            .collect()
    };
    assert_same("minutes", &minutes(&first), &minutes(&second));
    assert_minutes_filter_the_corrected_stream(&first);
}

/// The `minute` stream is `geomag minute` on the corrected stream written as a 1-s IAGA-2002
/// day: the same minutes, equal to the file's two decimals (the file rounds its samples).
fn assert_minutes_filter_the_corrected_stream(published: &[Received]) {
    use geomag_formats::iaga2002::{self, IagaFile, IagaHeader, MISSING};
    use geomag_messages::CorrectedBatch;
    let decoded = |key: &str| -> Vec<CorrectedBatch> {
        published
            .iter()
            .filter(|r| r.key == key)
            .map(|r| codec::decode(&r.payload).unwrap())
            .collect()
    };
    let (times, values): (Vec<i64>, Vec<[f64; 4]>) = decoded("geomag/SIM/corrected/LEMI025")
        .iter()
        .flat_map(|b| b.samples.clone())
        .map(|s| (s.t_ns, [s.xyz[0], s.xyz[1], s.xyz[2], s.f]))
        .unzip();
    let stream: Vec<(i64, [f64; 4])> = decoded("geomag/SIM/minute/LEMI025")
        .iter()
        .map(|b| {
            let s = &b.samples[0];
            (s.t_ns, [s.xyz[0], s.xyz[1], s.xyz[2], s.f])
        })
        .collect();
    assert!(stream.len() > 1000, "{} minutes", stream.len());
    let header = IagaHeader {
        fields: vec![
            ("Format".into(), "IAGA-2002".into()),
            ("IAGA Code".into(), "SIM".into()),
            ("Data Interval Type".into(), "1-second".into()),
            ("Data Type".into(), "provisional".into()),
        ],
        comments: Vec::new(),
        station: "SIM".into(),
        elements: ["X", "Y", "Z", "F"].map(String::from),
    };
    let dir = tempfile::tempdir().unwrap();
    let day = dir.path().join("sim20250601psec.sec");
    std::fs::write(
        &day,
        iaga2002::write(&header, &times, &values, [MISSING; 4]),
    )
    .unwrap();
    let out = dir.path().join("minute");
    let status = crate::util::geomag_command()
        .args([
            "minute".as_ref(),
            day.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
        .status()
        .unwrap();
    assert!(status.success());
    let text = std::fs::read_to_string(out.join("sim20250601pmin.min")).unwrap();
    let file = IagaFile::parse(&text).unwrap();
    for (t, v) in &stream {
        let k = file
            .times_ns
            .binary_search(t)
            .expect("the minute is in the file");
        for c in 0..4 {
            let f = file.values[k][c];
            assert!(
                (v[c].is_nan() && f.is_nan()) || (v[c] - f).abs() <= 0.01 + 1e-9,
                "{} column {c}: stream {} file {f}",
                geomag_messages::time::format_iso(*t),
                v[c]
            );
        }
    }
}

#[test]
fn a_truncated_recording_is_refused_by_replay_and_read_by_inspect() {
    let bytes = std::fs::read(recording_path()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let err = recording::read(&cut).unwrap_err().to_string();
    assert!(err.contains("truncated"), "{err}");
    let report = geomag::commands::inspect::inspect(&cut).unwrap();
    assert!(
        report.contains("file incomplete") && report.contains("file ends early"),
        "{report}"
    );
    assert!(report.contains("geomag/SIM/variometer/LEMI025"), "{report}");

    let not_mcap = dir.path().join("not.mcap");
    std::fs::write(&not_mcap, b"time,u,v,w\n").unwrap();
    assert!(recording::read(&not_mcap)
        .unwrap_err()
        .to_string()
        .contains("not an MCAP file"));

    let full = geomag::commands::inspect::inspect(&recording_path()).unwrap();
    assert!(full.contains("4506 messages on 7 channels"), "{full}");
    assert!(
        full.contains("[geomag/CalibrationMatrix/4]  48 messages"),
        "{full}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_replay_recorded_again_holds_the_same_messages_and_remaps_keys() {
    use crate::util::bounded;
    use geomag::node::record::RecordConfig;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("again.mcap");
    // One embedded session: delivery to the recorder is synchronous, so when the replay
    // returns every message is queued at the recorder.
    let session = geomag_bus::open(geomag_bus::args::embedded_config().unwrap())
        .await
        .unwrap();
    let config = RecordConfig::whole(out.clone(), &["replay/**"]);
    let recorder = bounded(
        "recorder ready",
        geomag::node::record::start_embedded(&session, config),
    )
    .await
    .unwrap();
    let source = session.clone();
    let config = ReplayConfig {
        files: vec![recording_path()],
        pace: Pace::Max,
        start_ns: Some(geomag_messages::time::parse_iso("2025-06-01T06:00:00Z").unwrap()),
        end_ns: Some(geomag_messages::time::parse_iso("2025-06-01T12:00:00Z").unwrap()),
        keys: vec![
            "geomag/*/variometer/*".to_string(),
            "geomag/*/calibration/*/matrix".to_string(),
        ],
        looped: false,
        retention: Retention::default(),
        remap: vec![("geomag/".to_string(), "replay/geomag/".to_string())],
    };
    let expected = replay::selection(&config).unwrap();
    assert!(expected.len() > 300);
    let published = bounded(
        "replay",
        replay::run(&source, config, None, std::future::pending()),
    )
    .await
    .unwrap();
    assert_eq!(published as usize, expected.len());
    let report = bounded("recorder stop", recorder.stop()).await.unwrap();
    assert_eq!(report.messages as usize, expected.len(), "{report:?}");
    let again = recording::read(&out).unwrap();
    assert_eq!(
        again
            .iter()
            .map(|m| (&m.key, &m.payload))
            .collect::<Vec<_>>(),
        expected
            .iter()
            .map(|m| (&m.key, &m.payload))
            .collect::<Vec<_>>()
    );
    assert!(again.iter().all(|m| m.key.starts_with("replay/geomag/")));
}

#[test]
fn export_writes_json_mcap_csv_and_iaga2002_that_read_back() {
    use geomag::commands::export::{export, Format};
    let dir = tempfile::tempdir().unwrap();
    let recorded = recording::read(&recording_path()).unwrap();
    let samples: Vec<geomag_messages::VariometerSample> = recorded
        .iter()
        .filter(|m| m.key.contains("/variometer/"))
        .flat_map(|m| {
            codec::decode::<VariometerBatch>(&m.payload)
                .unwrap()
                .samples
        })
        .collect();

    let json_path = dir.path().join("session-json.mcap");
    export(&recording_path(), Format::JsonMcap, &json_path, &PUBLISH).unwrap();
    let bytes = std::fs::read(&json_path).unwrap();
    let summary = mcap_summary_channels(&bytes);
    assert_eq!(summary.len(), 7);
    assert!(summary
        .iter()
        .all(|(encoding, schema_encoding)| encoding == "json" && schema_encoding == "jsonschema"));

    let csv = export(
        &recording_path(),
        Format::Csv,
        &dir.path().join("csv"),
        &PUBLISH,
    )
    .unwrap();
    let variometer_csv = csv
        .iter()
        .find(|p| p.to_string_lossy().contains("variometer"))
        .unwrap();
    let parsed =
        geomag_formats::csv::read_variometer(&std::fs::read_to_string(variometer_csv).unwrap())
            .unwrap()
            .records;
    assert_eq!(
        parsed.iter().map(|s| (s.t_ns, s.uvw)).collect::<Vec<_>>(),
        samples.iter().map(|s| (s.t_ns, s.uvw)).collect::<Vec<_>>(),
        "CSV holds the recorded values exactly"
    );

    let iaga = export(
        &recording_path(),
        Format::Iaga2002,
        &dir.path().join("iaga"),
        &PUBLISH,
    )
    .unwrap();
    let variometer_file = iaga
        .iter()
        .find(|p| p.to_string_lossy().contains("variometer"))
        .unwrap();
    let file = geomag_formats::iaga2002::IagaFile::parse(
        &std::fs::read_to_string(variometer_file).unwrap(),
    )
    .unwrap();
    let (back, _) = file.to_variometer_samples();
    assert_eq!(back.len(), samples.len());
    for (a, b) in back.iter().zip(&samples) {
        assert_eq!(a.t_ns, b.t_ns);
        assert!(
            (0..3).all(|c| (a.uvw[c] - b.uvw[c]).abs() <= 0.005 + 1e-9),
            "two decimals in IAGA-2002"
        );
    }
}

/// The publication date of the exported files: 2020-01-01, whole days.
const PUBLISH: geomag::outputs::imagcdf::CdfOptions = geomag::outputs::imagcdf::CdfOptions {
    publication_date_ns: 1_577_836_800_000_000_000,
    partial_days: false,
    level: None,
    claim: geomag::outputs::level::Claim {
        level: geomag::outputs::level::StandardLevel::None,
        partial: None,
    },
    span: None,
};

/// (message encoding, schema encoding) of every channel, read with the mcap crate.
fn mcap_summary_channels(bytes: &[u8]) -> Vec<(String, String)> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    summary
        .channels
        .values()
        .map(|c| {
            (
                c.message_encoding.clone(),
                c.schema.as_ref().unwrap().encoding.clone(),
            )
        })
        .collect()
}
