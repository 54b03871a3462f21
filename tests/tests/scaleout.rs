//! Several calibration nodes sharing a deployment's stations (docs/sites.md "Scaling out"), as
//! processes at one router on loopback. The standby's takeover and a second primary's refusal
//! run across the two sites (`sites.rs`).

use crate::nodes::pure;
use crate::util::{
    bounded, bounded_for, endpoint, probe, router_client, until_recorded, until_subscribed,
    Process, Seen, ANY_PORT, RECORDER_LOG, SESSION_TIMEOUT,
};
use geomag::node::support::feeder::{self, Pace};
use geomag_bus::Retention;
use geomag_calibration::feed::interleaved;
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_SECOND};
use geomag_messages::{codec, CalibrationMatrix, CorrectedBatch, Topic};
use std::collections::{BTreeMap, HashMap};
use std::time::Duration;

const LOG: &str = "warn,zenoh=error,zenoh_ext=error";

/// Two primaries with disjoint station sets (3 stations each) fed six simulated stations, a
/// recorder beside them: each station's matrices and corrected batches are recorded once,
/// equal to the state machine's alone (what a single node publishes), and each sample is
/// corrected once.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_primaries_with_disjoint_station_sets_publish_each_station_once() {
    let router = Process::geomag("router", LOG, &["router", "-l", ANY_PORT]);
    let port = router.port().await;
    let e = endpoint(port);
    let node = |id: &str, stations: &str| {
        Process::geomag(
            format!("calibrate {id}"),
            LOG,
            &[
                "calibrate",
                "--node-id",
                id,
                "--stations",
                stations,
                "--overflow",
                "block",
                "--variometer-silent-after",
                "off",
                "--status-every",
                "off",
                "-e",
                &e,
                "--no-multicast-scouting",
            ],
        )
    };
    let a = node("a", "A1,A2,A3");
    let b = node("b", "B1,B2,B3");
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("scale-out.mcap");
    let recorder = Process::geomag(
        "record",
        RECORDER_LOG,
        &[
            "record",
            "--out",
            recording.to_str().unwrap(),
            "--overflow",
            "block",
            "--status-every",
            "100ms",
            "-e",
            &e,
            "--no-multicast-scouting",
        ],
    );
    let session = router_client(port).await;
    let outputs = probe(
        &session,
        &["geomag/*/calibration/*/matrix", "geomag/*/corrected/*"],
    )
    .await;
    // Everything the recorder subscribes to (`geomag/**`), counted.
    let everything = probe(&session, &["geomag/*/**"]).await;
    let stations = ["A1", "A2", "A3", "B1", "B2", "B3"];
    let subscriptions: Vec<String> = ["A1", "B1"]
        .iter()
        .map(|s| format!("geomag/{s}/variometer/*"))
        .chain(["geomag/**".to_string()])
        .collect();
    let subscriptions: Vec<&str> = subscriptions.iter().map(String::as_str).collect();
    until_subscribed(&session, &subscriptions).await;

    let scenarios: Vec<Scenario> = stations
        .iter()
        .enumerate()
        .map(|(k, id)| {
            let mut s = Scenario::paper_case(60 + k as u64);
            s.station = id.to_string();
            s.sample_interval_ns = 10 * NANOS_PER_SECOND;
            s.duration_ns = NANOS_PER_DAY;
            s
        })
        .collect();
    let last: HashMap<String, i64> = scenarios
        .iter()
        .map(|s| {
            let t = s.variometer_samples().last().unwrap().t_ns;
            (s.station.clone(), t)
        })
        .collect();
    let records = interleaved(scenarios.iter().map(|s| s.records(60)));
    feeder::publish(
        &session,
        Retention::default(),
        records,
        Pace::Max,
        Some(Duration::from_secs(10)),
        std::future::pending(),
    )
    .await
    .unwrap();

    // Each station's last sample corrected; then the nodes stop (their pending spots fitted).
    let mut matrices: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    let mut corrected: BTreeMap<String, Vec<i64>> = BTreeMap::new();
    let mut take = |received: geomag_bus::Received| {
        let station = Topic::parse(&received.key).unwrap().station().to_string();
        if received.key.ends_with("/matrix") {
            let m: CalibrationMatrix = codec::decode(&received.payload).unwrap();
            assert_eq!(m.station, station);
            matrices.entry(station).or_default().push(received.payload);
        } else {
            let batch: CorrectedBatch = codec::decode(&received.payload).unwrap();
            let done = batch
                .samples
                .last()
                .is_some_and(|s| s.t_ns >= last[&station]);
            let times = corrected.entry(station.clone()).or_default();
            times.extend(batch.samples.iter().map(|s| s.t_ns));
            if done {
                return Some(station);
            }
        }
        None
    };
    // Matrices received per station (`take` holds the matrices themselves).
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let count = |counts: &mut BTreeMap<String, usize>, received: &geomag_bus::Received| {
        if received.key.ends_with("/matrix") {
            let station = Topic::parse(&received.key).unwrap().station().to_string();
            *counts.entry(station).or_default() += 1;
        }
    };
    let mut finished = std::collections::BTreeSet::new();
    let seen = Seen::new();
    bounded_for(
        SESSION_TIMEOUT,
        "every station's last sample corrected",
        &seen,
        async {
            while finished.len() < stations.len() {
                let received = outputs.recv().await.unwrap();
                count(&mut counts, &received);
                if let Some(station) = take(received) {
                    finished.insert(station);
                    seen.note(format!("the last sample corrected at {finished:?}"));
                }
            }
        },
    )
    .await;
    a.stop().await;
    b.stop().await;
    // The stopped nodes' last matrices (their pending spots fitted): as many as the state
    // machine gives each station alone.
    let expected: BTreeMap<String, Vec<Vec<u8>>> = scenarios
        .iter()
        .map(|s| (s.station.clone(), pure(&s.records(60))))
        .collect();
    crate::util::until("every station's matrices at the probe", || {
        while let Some(received) = outputs.try_recv() {
            count(&mut counts, &received);
            take(received);
        }
        let counts: Vec<(&String, usize, usize)> = expected
            .iter()
            .map(|(s, e)| (s, counts.get(s).copied().unwrap_or(0), e.len()))
            .collect();
        if counts.iter().all(|(_, got, want)| got >= want) {
            Ok(())
        } else {
            Err(format!("matrices (station, got, expected): {counts:?}"))
        }
    })
    .await;
    // The recorder has written as many messages as the probe of the same keys received.
    let mut messages = 0;
    while everything.try_recv().is_some() {
        messages += 1;
    }
    until_recorded(&recorder, messages).await;
    recorder.stop().await;
    router.stop().await;

    // The recording holds what the probe saw: each matrix and corrected batch once.
    let recorded = geomag::recording::read(&recording).unwrap();
    let mut recorded_matrices: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    let mut recorded_batches = std::collections::BTreeSet::new();
    for m in &recorded {
        let station = Topic::parse(&m.key).unwrap().station().to_string();
        if m.key.contains("/corrected/") {
            let batch: CorrectedBatch = codec::decode(&m.payload).unwrap();
            assert!(
                recorded_batches.insert((station, batch.samples[0].t_ns)),
                "a corrected batch recorded twice"
            );
        } else if m.key.ends_with("/matrix") {
            recorded_matrices
                .entry(station)
                .or_default()
                .push(m.payload.clone());
        }
    }
    assert_eq!(
        recorded_matrices, matrices,
        "the recording holds every matrix once"
    );
    let corrected_batches = recorded_batches.len();
    assert!(
        corrected_batches >= 6 * 140,
        "{corrected_batches} corrected batches recorded"
    );
    // Each recorded corrected batch is the single node's (the state machine alone).
    let mut single: BTreeMap<(String, i64), Vec<u8>> = BTreeMap::new();
    for s in &scenarios {
        let mut node = Calibrator::new(CalibratorSettings::default());
        let mut out = Vec::new();
        for r in s.records(60) {
            node.on_record(r, &mut out);
        }
        node.flush(&mut out);
        for o in out {
            if let Output::Corrected(c) = o {
                single.insert(
                    (c.station.clone(), c.samples[0].t_ns),
                    codec::encode(&c).unwrap(),
                );
            }
        }
    }
    for m in recorded.iter().filter(|m| m.key.contains("/corrected/")) {
        let batch: CorrectedBatch = codec::decode(&m.payload).unwrap();
        let key = (batch.station.clone(), batch.samples[0].t_ns);
        assert_eq!(
            single.get(&key),
            Some(&m.payload),
            "the corrected batch {key:?}"
        );
    }

    for s in &scenarios {
        let expected = &expected[&s.station];
        assert!(expected.len() > 10, "{}: a day of matrices", s.station);
        assert_eq!(
            matrices.get(&s.station),
            Some(expected),
            "{}: every matrix once, the single node's",
            s.station
        );
        let times = &corrected[&s.station];
        let mut unique = times.clone();
        unique.dedup();
        assert_eq!(
            &unique, times,
            "{}: each sample corrected once, in order",
            s.station
        );
        let first = times[0];
        let samples: Vec<i64> = s
            .variometer_samples()
            .map(|v| v.t_ns)
            .filter(|t| *t >= first)
            .collect();
        assert_eq!(times, &samples, "{}: no sample missing", s.station);
    }
}

/// `geomag status` behind one router with a primary and a standby serving a station, in peer
/// mode (`-e ROUTER`, docs/sites.md's own example) and in client mode, ten times each: both nodes
/// listed every time, each with its answer.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn status_lists_the_primary_and_the_standby_every_time_in_peer_and_client_mode() {
    let router = Process::geomag("router", LOG, &["router", "-l", ANY_PORT]);
    let port = router.port().await;
    let e = endpoint(port);
    let node = |id: &str, standby: bool| {
        let mut args = vec![
            "calibrate",
            "--node-id",
            id,
            "--variometer-silent-after",
            "off",
            "--status-every",
            "off",
            "-e",
            &e,
            "--no-multicast-scouting",
        ];
        if standby {
            args.push("--standby");
        }
        Process::geomag(format!("calibrate {id}"), LOG, &args)
    };
    let primary = node("primary-a", false);
    let standby = node("standby-b", true);
    let session = router_client(port).await;
    until_subscribed(&session, &["geomag/*/variometer/*"]).await;
    // A station's first input makes the primary claim it and the standby stand by for it.
    let mut scenario = Scenario::paper_case(81);
    scenario.sample_interval_ns = 10 * NANOS_PER_SECOND;
    scenario.duration_ns = NANOS_PER_DAY / 4;
    feeder::publish(
        &session,
        Retention::default(),
        scenario.records(60),
        Pace::Max,
        Some(Duration::from_secs(10)),
        std::future::pending(),
    )
    .await
    .unwrap();
    let station = scenario.station.clone();
    let tokens = [
        format!("geomag/{station}/@calibrate/primary-a"),
        format!("geomag/{station}/@standby/standby-b"),
    ];
    bounded(
        "the primary's and the standby's tokens at the router",
        async {
            loop {
                let mut seen = Vec::new();
                // `*` matches no `@` chunk: one query per token chunk.
                for key in ["geomag/*/@calibrate/*", "geomag/*/@standby/*"] {
                    let replies = session.liveliness().get(key).await.unwrap();
                    while let Ok(reply) = replies.recv_async().await {
                        if let Ok(sample) = reply.result() {
                            seen.push(sample.key_expr().as_str().to_string());
                        }
                    }
                }
                if tokens.iter().all(|t| seen.contains(t)) {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        },
    )
    .await;

    for mode in ["peer", "client"] {
        for run in 0..10 {
            // Peer mode is zenoh's default: docs/sites.md's `geomag status -e ROUTER`.
            let mut args = vec!["status".to_string()];
            if mode == "client" {
                args.extend(["-m".to_string(), "client".to_string()]);
            }
            args.extend([
                "-e".to_string(),
                e.clone(),
                "--no-multicast-scouting".into(),
            ]);
            let output = bounded(
                "geomag status",
                tokio::task::spawn_blocking(move || {
                    std::process::Command::new(crate::util::geomag_binary())
                        .args(&args)
                        .env("RUST_LOG", "warn")
                        .output()
                        .unwrap()
                }),
            )
            .await
            .unwrap();
            let table = String::from_utf8(output.stdout).unwrap();
            assert!(output.status.success(), "{mode} run {run}: exit 0\n{table}");
            for (node, role) in [("primary-a", "primary"), ("standby-b", "standby")] {
                let row = table
                    .lines()
                    .find(|l| {
                        let words: Vec<&str> = l.split_whitespace().collect();
                        words.len() >= 3
                            && words[0] == station
                            && words[1] == node
                            && words[2] == role
                    })
                    .unwrap_or_else(|| {
                        panic!("{mode} run {run}: {node} as {role} of {station}:\n{table}")
                    });
                assert!(
                    !row.contains("(no answer)"),
                    "{mode} run {run}: {node} answered:\n{table}"
                );
            }
        }
    }
    primary.stop().await;
    standby.stop().await;
    router.stop().await;
}
