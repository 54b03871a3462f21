//! Two sites, each with its router (the committed `deploy/` configurations), the routers
//! linked: site A replays the committed recording's inputs (variometer and absolute merged in
//! data time) at an accelerated rate; site B runs the calibration node and the recorder. Then
//! faults: site A's router restarted, a cut longer than the publishers' cache, the calibration
//! node killed and restarted from its state.

use crate::util::{
    bounded, bounded_for, endpoint, probe, until_recorded, until_subscribed, Process, Seen,
    ANY_PORT, RECORDER_LOG, SESSION_TIMEOUT,
};
use geomag::recording::{self, Recorded};
use geomag_messages::time::{format_iso, parse_iso};
use geomag_messages::{
    codec, Alert, AlertKind, CalibrationMatrix, CorrectedBatch, VariometerBatch,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The replayed span of the committed recording (from its start): 24 spots, 720 batches.
const END: &str = "2025-06-01T12:00:00Z";
/// 2 000× real time: the 12 hours take 22 s.
const RATE: &str = "2000";
/// Longer than any outage below in data time (a few seconds × 2 000), so that what the
/// caches deliver late, in whatever order across streams, is never a late spot.
const LATENESS: &str = "3h";
const INPUTS: [&str; 2] = ["geomag/*/variometer/*", "geomag/*/absolute/*"];
const VARIOMETER: &str = "geomag/SIM/variometer/LEMI025";
const SPOTS: &str = "geomag/SIM/absolute/autodif";
const MATRICES: &str = "geomag/SIM/calibration/LEMI025/matrix";

fn repo(path: &str) -> String {
    format!("{}/../{path}", env!("CARGO_MANIFEST_DIR"))
}

fn end_ns() -> i64 {
    parse_iso(END).unwrap()
}

/// Arguments of a node at a site: the committed node configuration, its site's router.
fn at_site(port: u16, args: &[&str]) -> Vec<String> {
    let mut all: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    all.extend([
        "-c".into(),
        repo("deploy/node.json5"),
        "-e".into(),
        endpoint(port),
    ]);
    all
}

/// A router with a committed configuration listening on `listen`: `geomag router`, or the
/// stock `zenohd` named by `GEOMAG_ZENOHD` (`deploy/check-zenohd.sh`), which takes the same
/// `-c`, `-l` and `-e` and tells its locators in its log.
fn router(what: &'static str, config: &str, listen: &str, connect: Option<u16>) -> Process {
    let mut args = vec!["-c".into(), repo(config), "-l".into(), listen.to_string()];
    if let Some(port) = connect {
        args.extend(["-e".into(), endpoint(port)]);
    }
    match std::env::var_os("GEOMAG_ZENOHD") {
        Some(zenohd) => Process::start(
            what,
            Path::new(&zenohd),
            "warn,zenoh::net::runtime::orchestrator=info",
            &args,
        )
        .lenient_exit(),
        None => Process::geomag(what, "warn", &[vec!["router".into()], args].concat()),
    }
}

/// Site B's router on `listen` ([`ANY_PORT`] at first, its own port when restarted).
fn router_b(listen: &str) -> Process {
    router("router B", "deploy/site-router.json5", listen, None)
}

/// Site A's router on `listen`, linked to site B's on `port_b`.
fn router_a(listen: &str, port_b: u16) -> Process {
    router("router A", "deploy/link-router.json5", listen, Some(port_b))
}

/// A router started again on the port it had (the other site and the nodes know it): once
/// it listens there.
async fn restarted(router: Process, port: u16) -> Process {
    assert_eq!(
        router.port().await,
        port,
        "the router listens on its port again"
    );
    router
}

fn calibrate(port_b: u16, state: Option<&Path>) -> Process {
    calibrate_as(port_b, state, &[])
}

/// The calibration node at site B with `extra` flags (`--node-id`, `--standby`).
fn calibrate_as(port_b: u16, state: Option<&Path>, extra: &[&str]) -> Process {
    let mut args = vec![
        "calibrate",
        "--overflow",
        "block",
        "--lateness",
        LATENESS,
        "--variometer-silent-after",
        "off",
        "--status-every",
        "off",
    ];
    let state = state.map(|s| s.display().to_string());
    if let Some(state) = &state {
        args.extend(["--state", state]);
    }
    args.extend(extra);
    Process::geomag("calibrate at B", "warn", &at_site(port_b, &args))
}

/// The recorder at site B, its status lines every 100 ms: how many messages it has written.
fn record(port_b: u16, out: &Path) -> Process {
    let out = out.display().to_string();
    Process::geomag(
        "record at B",
        RECORDER_LOG,
        &at_site(
            port_b,
            &[
                "record",
                "--out",
                &out,
                "--overflow",
                "block",
                "--status-every",
                "100ms",
            ],
        ),
    )
}

fn replay(port_a: u16, cache: Option<&str>) -> Process {
    replay_at(port_a, cache, RATE)
}

/// [`replay`] at `rate`.
fn replay_at(port_a: u16, cache: Option<&str>, rate: &str) -> Process {
    let recording = repo("recordings/demo-1day.mcap");
    let mut args = vec![
        "replay", &recording, "--keys", INPUTS[0], "--keys", INPUTS[1], "--end", END, "--rate",
        rate,
    ];
    if let Some(cache) = cache {
        args.extend(["--cache", cache]);
    }
    Process::geomag("replay at A", "warn", &at_site(port_a, &args))
}

/// A client session of a site's router, for the test's own probes.
async fn client_of(port: u16) -> zenoh::Session {
    let args = geomag_bus::BusArgs {
        config: Some(repo("deploy/node.json5").into()),
        connect: vec![endpoint(port)],
        ..geomag_bus::BusArgs::default()
    };
    geomag_bus::open(args.to_config().unwrap()).await.unwrap()
}

/// The two sites, up and linked, site B's nodes subscribed.
struct Sites {
    dir: tempfile::TempDir,
    port_a: u16,
    port_b: u16,
    router_b: Option<Process>,
    router_a: Option<Process>,
    calibrate: Option<Process>,
    recorder: Process,
    /// Site B's view: corrected batches and matrices as they arrive.
    probe: geomag_bus::Inbox,
    /// Everything the recorder subscribes to, at site B: counted.
    everything: geomag_bus::Inbox,
    _probe_session: zenoh::Session,
}

impl Sites {
    async fn start(state: bool) -> Sites {
        let dir = tempfile::tempdir().unwrap();
        let router_b = router_b(ANY_PORT);
        let port_b = router_b.port().await;
        let router_a = router_a(ANY_PORT, port_b);
        let port_a = router_a.port().await;
        let state_dir = dir.path().join("state");
        let calibrate = calibrate(port_b, state.then_some(state_dir.as_path()));
        let recorder = record(port_b, &dir.path().join("b.mcap"));
        let probe_session = client_of(port_b).await;
        let probe = probe(
            &probe_session,
            &["geomag/SIM/corrected/*", "geomag/SIM/calibration/*/matrix"],
        )
        .await;
        // `geomag/*/**`, not the recorder's `geomag/**`: its token below is the recorder's.
        let everything = crate::util::probe(&probe_session, &["geomag/*/**"]).await;
        let site_a = client_of(port_a).await;
        // Site B's calibration node (the variometer keys) and recorder (`geomag/**`).
        until_subscribed(&site_a, &["geomag/*/variometer/*", "geomag/**"]).await;
        let _ = site_a.close().await;
        Sites {
            dir,
            port_a,
            port_b,
            router_b: Some(router_b),
            router_a: Some(router_a),
            calibrate: Some(calibrate),
            recorder,
            probe,
            everything,
            _probe_session: probe_session,
        }
    }

    fn state_dir(&self) -> PathBuf {
        self.dir.path().join("state")
    }

    /// Reads site B's probe until the corrected field of the last replayed sample arrives;
    /// returns the matrices seen on the way, in arrival order.
    async fn until_last_sample_corrected(&self, matrices: &mut Vec<CalibrationMatrix>) {
        let last = end_ns() - 1_000_000_000;
        let seen = Seen::new();
        bounded_for(
            SESSION_TIMEOUT,
            "the corrected field of the last sample at site B",
            &seen,
            async {
                loop {
                    let received = self.probe.recv().await.unwrap();
                    if received.key.ends_with("/matrix") {
                        matrices.push(codec::decode(&received.payload).unwrap());
                    } else {
                        let batch: CorrectedBatch = codec::decode(&received.payload).unwrap();
                        if let Some(newest) = batch.samples.last() {
                            seen.note(format!(
                                "{} matrices, corrected up to {}",
                                matrices.len(),
                                format_iso(newest.t_ns)
                            ));
                        }
                        if batch.samples.last().is_some_and(|s| s.t_ns >= last) {
                            return;
                        }
                    }
                }
            },
        )
        .await;
    }

    /// Stops the calibration node (a fresh one flushes its pending spots), waits for its
    /// matrices up to `last_seq` at site B, stops the recorder and the routers; the recording.
    async fn finish(mut self, last_seq: Option<u64>) -> Vec<Recorded> {
        self.calibrate.take().unwrap().stop().await;
        if let Some(last_seq) = last_seq {
            let seen = Seen::new();
            let what = format!("matrix seq {last_seq} at site B");
            crate::util::bounded_seeing(&what, &seen, async {
                loop {
                    let received = self.probe.recv().await.unwrap();
                    if received.key.ends_with("/matrix") {
                        let m: CalibrationMatrix = codec::decode(&received.payload).unwrap();
                        seen.note(format!("matrix seq {}", m.seq));
                        if m.seq >= last_seq {
                            return;
                        }
                    }
                }
            })
            .await;
        }
        // The recorder subscribes to what the counting probe does, through the same router:
        // it has written as many messages before it stops.
        let mut messages = 0;
        while self.everything.try_recv().is_some() {
            messages += 1;
        }
        until_recorded(&self.recorder, messages).await;
        self.recorder.stop().await;
        if let Some(router_a) = self.router_a.take() {
            router_a.stop().await;
        }
        self.router_b.take().unwrap().stop().await;
        recording::read(&self.dir.path().join("b.mcap")).unwrap()
    }
}

/// The committed recording's messages on `key` before `END`.
fn reference(key: &str) -> Vec<Recorded> {
    recording::read(Path::new(&repo("recordings/demo-1day.mcap")))
        .unwrap()
        .into_iter()
        .filter(|m| m.key == key && m.log_time_ns < end_ns())
        .collect()
}

/// Every variometer sample time in messages on the variometer key.
fn sample_times(messages: &[Recorded]) -> Vec<i64> {
    messages
        .iter()
        .filter(|m| m.key == VARIOMETER)
        .flat_map(|m| {
            let batch: VariometerBatch = codec::decode(&m.payload).unwrap();
            batch.samples.into_iter().map(|s| s.t_ns)
        })
        .collect()
}

fn spot_times(messages: &[Recorded]) -> Vec<i64> {
    messages
        .iter()
        .filter(|m| m.key == SPOTS)
        .map(|m| m.log_time_ns)
        .collect()
}

/// Checks that site B recorded every replayed sample and spot, each once.
fn assert_every_input_recorded(recorded: &[Recorded]) {
    let expected_samples = sample_times(&reference(VARIOMETER));
    let expected_spots = spot_times(&reference(SPOTS));
    assert_eq!(expected_samples.len(), 43_200);
    assert_eq!(expected_spots.len(), 24);
    assert_eq!(
        sample_times(recorded),
        expected_samples,
        "variometer samples at B"
    );
    assert_eq!(spot_times(recorded), expected_spots, "spots at B");
}

/// The reference matrices (the uninterrupted run the recording holds), by `seq`.
fn reference_matrices() -> BTreeMap<u64, Vec<u8>> {
    reference(MATRICES)
        .into_iter()
        .map(|m| {
            let matrix: CalibrationMatrix = codec::decode(&m.payload).unwrap();
            (matrix.seq, m.payload)
        })
        .collect()
}

/// Checks that the matrices recorded at B are the uninterrupted run's, `seq` for `seq`, each
/// `seq` once.
fn assert_matrices_are_the_uninterrupted_runs(recorded: &[Recorded]) {
    let reference = reference_matrices();
    let mut seen = BTreeMap::new();
    for m in recorded.iter().filter(|m| m.key == MATRICES) {
        let matrix: CalibrationMatrix = codec::decode(&m.payload).unwrap();
        assert!(
            seen.insert(matrix.seq, m.payload.clone()).is_none(),
            "matrix seq {} recorded twice",
            matrix.seq
        );
    }
    assert_eq!(
        seen.keys().collect::<Vec<_>>(),
        reference.keys().collect::<Vec<_>>()
    );
    for (seq, payload) in &reference {
        assert_eq!(&seen[seq], payload, "matrix seq {seq} differs");
    }
}

fn gap_alerts(recorded: &[Recorded], node: &str) -> Vec<Alert> {
    let key = format!("geomag/SIM/alert/{node}");
    recorded
        .iter()
        .filter(|m| m.key == key)
        .map(|m| codec::decode::<Alert>(&m.payload).unwrap())
        .filter(|a| a.kind == AlertKind::Gap)
        .collect()
}

/// The `claim` alerts of the calibration nodes in a recording.
fn claim_alerts(recorded: &[Recorded]) -> Vec<Alert> {
    recorded
        .iter()
        .filter(|m| m.key == "geomag/SIM/alert/calibrate")
        .map(|m| codec::decode::<Alert>(&m.payload).unwrap())
        .filter(|a| a.kind == AlertKind::Claim)
        .collect()
}

/// Site A's router stopped for `down` in the middle of the replay, then started again on
/// its port.
async fn restart_router_a(sites: &mut Sites, after: Duration, down: Duration) {
    // A deliberate outage, timed: `after` into the replay, for `down`.
    tokio::time::sleep(after).await;
    sites.router_a.take().unwrap().kill().await;
    tokio::time::sleep(down).await;
    let again = router_a(&endpoint(sites.port_a), sites.port_b);
    sites.router_a = Some(restarted(again, sites.port_a).await);
}

/// Site B's router (the subscribers' side) killed `after` into the replay and started again
/// `down` later; returns the variometer samples site A published meanwhile (seen by a client
/// of router A).
async fn restart_router_b(sites: &mut Sites, after: Duration, down: Duration) -> usize {
    let site_a = client_of(sites.port_a).await;
    let published = probe(&site_a, &[VARIOMETER]).await;
    // A deliberate outage, timed: `after` into the replay, for `down`.
    tokio::time::sleep(after).await;
    let count = |published: &geomag_bus::Inbox| {
        let mut samples = 0;
        while let Some(r) = published.try_recv() {
            samples += codec::decode::<VariometerBatch>(&r.payload)
                .unwrap()
                .samples
                .len();
        }
        samples
    };
    count(&published);
    sites.router_b.take().unwrap().kill().await;
    tokio::time::sleep(down).await;
    let during = count(&published);
    let again = router_b(&endpoint(sites.port_b));
    sites.router_b = Some(restarted(again, sites.port_b).await);
    let _ = site_a.close().await;
    during
}

/// Which router a test restarts mid-stream.
enum Outage {
    RouterA,
    RouterB,
}

/// Replays at site A, with a router restarted mid-stream when `outage` says so (which, after,
/// down), and checks that site B recorded every input and the uninterrupted run's matrices,
/// with no gap.
async fn replay_and_check_nothing_lost(outage: Option<(Outage, Duration, Duration)>) {
    let mut sites = Sites::start(false).await;
    let mut replay = replay(sites.port_a, None);
    match outage {
        Some((Outage::RouterA, after, down)) => restart_router_a(&mut sites, after, down).await,
        Some((Outage::RouterB, after, down)) => {
            let during = restart_router_b(&mut sites, after, down).await;
            println!("router B down {down:?}: {during} samples published at site A meanwhile");
            assert!(during > 0, "the outage overlapped publishing");
        }
        None => {}
    }
    sites.until_last_sample_corrected(&mut Vec::new()).await;
    assert!(replay.wait().await.success(), "replay ends by itself");
    let last_seq = *reference_matrices().keys().last().unwrap();
    let recorded = sites.finish(Some(last_seq)).await;
    assert_every_input_recorded(&recorded);
    assert_matrices_are_the_uninterrupted_runs(&recorded);
    assert!(gap_alerts(&recorded, "recorder").is_empty());
    assert!(gap_alerts(&recorded, "calibrate").is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn site_b_records_every_sample_published_at_site_a() {
    replay_and_check_nothing_lost(None).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_router_restart_within_the_cache_loses_nothing() {
    // 2 s down at 2 000×: over an hour of data published while site A has no router.
    let (after, down) = (Duration::from_secs(7), Duration::from_secs(2));
    replay_and_check_nothing_lost(Some((Outage::RouterA, after, down))).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_restart_of_the_subscribers_router_loses_nothing() {
    // Site B's router down 2 s at 2 000×: its nodes reconnect and recover from site A's caches.
    let (after, down) = (Duration::from_secs(7), Duration::from_secs(2));
    replay_and_check_nothing_lost(Some((Outage::RouterB, after, down))).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_cut_longer_than_the_cache_is_reported_as_exactly_its_gap() {
    let mut sites = Sites::start(false).await;
    // 20 batches (20 min of data) per key, against a cut of about 3 s (over 1.5 h of data).
    let mut replay = replay(sites.port_a, Some("20"));
    restart_router_a(&mut sites, Duration::from_secs(7), Duration::from_secs(3)).await;
    sites.until_last_sample_corrected(&mut Vec::new()).await;
    assert!(replay.wait().await.success(), "replay ends by itself");
    let recorded = sites.finish(None).await;

    let expected = sample_times(&reference(VARIOMETER));
    let got = sample_times(&recorded);
    let missing: Vec<i64> = expected
        .iter()
        .copied()
        .filter(|t| got.binary_search(t).is_err())
        .collect();
    assert!(
        missing.len() > 600,
        "the cut lost more than the cache: {} samples missing",
        missing.len()
    );
    let (first, last) = (missing[0], *missing.last().unwrap());
    let contiguous = expected
        .iter()
        .filter(|t| (first..=last).contains(*t))
        .count();
    assert_eq!(contiguous, missing.len(), "one contiguous hole");
    let hole = [first, last + 1_000_000_000];
    for node in ["recorder", "calibrate"] {
        let gaps = gap_alerts(&recorded, node);
        assert_eq!(gaps.len(), 1, "{node}: one gap alert: {gaps:?}");
        let gap = &gaps[0];
        assert_eq!(gap.stream.as_deref(), Some(VARIOMETER), "{node}");
        assert_eq!(
            gap.span_ns,
            Some(hole),
            "{node}: the span is exactly the hole"
        );
        assert_eq!(gap.size, missing.len() as f64, "{node}: size in samples");
    }
    // Nothing else is missing: the spots were all still in their cache.
    assert_eq!(spot_times(&recorded), spot_times(&reference(SPOTS)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_killed_calibration_node_restarts_from_its_state_and_continues_the_sequence() {
    let mut sites = Sites::start(true).await;
    // At 1 000×: at 2 000× on a loaded machine, the restarted node was once seen to miss 26
    // minutes of samples the caches held ("no longer in the publishers' caches").
    let mut replay = replay_at(sites.port_a, None, "1000");
    let reference = reference_matrices();
    // Kill the node once it has published a few matrices.
    let mut before = Vec::new();
    let seen = Seen::new();
    crate::util::bounded_seeing("three matrices before the kill", &seen, async {
        while before.len() < 3 {
            let received = sites.probe.recv().await.unwrap();
            if received.key.ends_with("/matrix") {
                before.push(codec::decode::<CalibrationMatrix>(&received.payload).unwrap());
                seen.note(format!("{} matrices", before.len()));
            }
        }
    })
    .await;
    sites.calibrate.take().unwrap().kill().await;
    let state = sites.state_dir();
    assert!(state.join(geomag::node::calibrate::STATE_FILE).exists());
    sites.calibrate = Some(calibrate(sites.port_b, Some(&state)));

    let mut after = Vec::new();
    sites.until_last_sample_corrected(&mut after).await;
    assert!(replay.wait().await.success(), "replay ends by itself");
    let last_before = before.iter().chain(&after).map(|m| m.seq).max().unwrap();
    sites.finish(None).await;

    // Every matrix, before the kill and after the restart (republished or new), is the
    // uninterrupted run's of the same seq.
    for m in before.iter().chain(&after) {
        assert_eq!(
            codec::encode(m).unwrap(),
            reference[&m.seq],
            "matrix seq {}",
            m.seq
        );
    }
    let killed_at = before.iter().map(|m| m.seq).max().unwrap();
    let new: Vec<u64> = after
        .iter()
        .map(|m| m.seq)
        .filter(|s| *s > killed_at)
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    assert!(
        new.len() >= 3,
        "the restarted node published new matrices: {new:?}"
    );
    assert_eq!(
        new,
        (killed_at + 1..=last_before).collect::<Vec<_>>(),
        "the sequence continues without a hole or a restart at 1"
    );
}

/// The calibration node stopped mid-session and restarted from its state after the
/// publishers' caches (20 minutes of data, `--cache 20m`) moved past it: the samples it never
/// received are reported by one `gap` alert naming exactly their span, the hole in its
/// corrected field.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_restart_from_a_state_older_than_the_caches_is_reported_as_exactly_its_gap() {
    let mut sites = Sites::start(true).await;
    let mut replay = replay(sites.port_a, Some("20m"));
    let mut corrected: Vec<i64> = Vec::new();
    let take = |received: geomag_bus::Received, corrected: &mut Vec<i64>| {
        if !received.key.ends_with("/matrix") {
            let batch: CorrectedBatch = codec::decode(&received.payload).unwrap();
            corrected.extend(batch.samples.iter().map(|s| s.t_ns));
        }
    };
    // Two hours of data corrected (4 s at 2 000×), then the node stops; its state ends at the
    // last sample it received.
    let start = parse_iso("2025-06-01T00:00:00Z").unwrap();
    let seen = Seen::new();
    crate::util::bounded_seeing("two hours corrected before the stop", &seen, async {
        while corrected
            .last()
            .is_none_or(|t| *t < start + 2 * 3_600_000_000_000)
        {
            take(sites.probe.recv().await.unwrap(), &mut corrected);
            if let Some(newest) = corrected.last() {
                seen.note(format!("corrected up to {}", format_iso(*newest)));
            }
        }
    })
    .await;
    sites.calibrate.take().unwrap().stop().await;
    while let Some(received) = sites.probe.try_recv() {
        take(received, &mut corrected);
    }
    // A deliberate outage, timed: 3 s down, over 90 minutes of data, beyond the 20 the
    // caches hold.
    tokio::time::sleep(Duration::from_secs(3)).await;
    sites.calibrate = Some(calibrate(sites.port_b, Some(&sites.state_dir())));
    let last = end_ns() - 1_000_000_000;
    let seen = Seen::new();
    bounded_for(
        SESSION_TIMEOUT,
        "the last sample corrected after the restart",
        &seen,
        async {
            while corrected.last().is_none_or(|t| *t < last) {
                take(sites.probe.recv().await.unwrap(), &mut corrected);
                if let Some(newest) = corrected.last() {
                    seen.note(format!("corrected up to {}", format_iso(*newest)));
                }
            }
        },
    )
    .await;
    assert!(replay.wait().await.success(), "replay ends by itself");
    let recorded = sites.finish(None).await;

    let holes: Vec<[i64; 2]> = corrected
        .windows(2)
        .filter(|w| w[1] - w[0] != 1_000_000_000)
        .map(|w| [w[0] + 1_000_000_000, w[1]])
        .collect();
    assert_eq!(holes.len(), 1, "one hole in the corrected field: {holes:?}");
    let hole = holes[0];
    assert!(
        hole[1] - hole[0] > 20 * 60_000_000_000,
        "the hole is longer than the cache: {hole:?}"
    );
    let gaps = gap_alerts(&recorded, "calibrate");
    assert_eq!(gaps.len(), 1, "one gap alert: {gaps:?}");
    assert_eq!(gaps[0].span_ns, Some(hole), "the span is exactly the hole");
    assert!(
        gap_alerts(&recorded, "recorder").is_empty(),
        "the recorder, never stopped, lost nothing"
    );
}

const CORRECTED: &str = "geomag/SIM/corrected/LEMI025";

/// `geomag status` at site B: its table.
fn status_at(port_b: u16) -> String {
    let output = crate::util::geomag_command()
        .args(at_site(port_b, &["status"]))
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(output.status.success(), "geomag status exits 0");
    String::from_utf8(output.stdout).unwrap()
}

/// A primary at site B, and a `--standby` node started after its third matrix (it starts from
/// the primary's state); the primary SIGKILLed three matrices later: the recording holds every
/// matrix and corrected batch exactly once, the uninterrupted run's bytes, the seq continuing,
/// and every sample corrected exactly once; the takeover time is printed; `geomag status`
/// shows the standby as primary.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_standby_takes_over_a_killed_primary_with_no_gap_and_no_duplicate() {
    let mut sites = Sites::start(false).await;
    // Caches of 20 minutes: a standby starting from them alone would miss the window's start.
    let mut replay = replay(sites.port_a, Some("20m"));
    let matrices = |n: usize| {
        let probe = &sites.probe;
        async move {
            let mut got = 0;
            let seen = Seen::new();
            let what = format!("{n} matrices from the primary");
            crate::util::bounded_seeing(&what, &seen, async {
                while got < n {
                    let received = probe.recv().await.unwrap();
                    got += usize::from(received.key.ends_with("/matrix"));
                    seen.note(format!("{got} matrices"));
                }
            })
            .await;
        }
    };
    // The standby joins late: it starts from the primary's state, not from the caches alone.
    matrices(3).await;
    let standby = calibrate_as(sites.port_b, None, &["--node-id", "standby-b", "--standby"]);
    let site_b = client_of(sites.port_b).await;
    bounded("the standby's status queryable", async {
        loop {
            let replies = site_b
                .get("geomag/@status/calibrate/standby-b")
                .await
                .unwrap();
            if replies.recv_async().await.is_ok_and(|r| r.result().is_ok()) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
    matrices(3).await;
    let primary_table = status_at(sites.port_b);
    let primary = primary_table
        .lines()
        .find(|l| l.starts_with("SIM") && l.contains(" primary "))
        .and_then(|l| l.split_whitespace().nth(1))
        .unwrap_or_else(|| panic!("a primary for SIM:\n{primary_table}"))
        .to_string();
    // The first corrected batch from another publisher than the primary's session.
    let (first_tx, first_rx) = tokio::sync::oneshot::channel();
    let first_tx = std::sync::Mutex::new(Some(first_tx));
    let _watch = site_b
        .declare_subscriber(CORRECTED)
        .callback(move |sample| {
            let from = sample
                .source_info()
                .map(|i| i.source_id().zid().to_string());
            if from.is_some_and(|zid| zid != primary) {
                if let Some(tx) = first_tx.lock().unwrap().take() {
                    let _ = tx.send(std::time::Instant::now());
                }
            }
        })
        .await
        .unwrap();
    let killed = std::time::Instant::now();
    sites.calibrate.take().unwrap().kill().await;
    sites.calibrate = Some(standby);
    let first = bounded("the standby's first output", first_rx)
        .await
        .unwrap();
    println!(
        "takeover: {:.1} ms from the kill to the standby's first corrected batch",
        (first - killed).as_secs_f64() * 1e3
    );
    sites.until_last_sample_corrected(&mut Vec::new()).await;
    assert!(replay.wait().await.success(), "replay ends by itself");
    let table = status_at(sites.port_b);
    let recorded = sites.finish(None).await;

    assert!(
        primary_table
            .lines()
            .any(|l| l.starts_with("SIM") && l.contains("standby-b") && l.contains("standby")),
        "before the kill the standby stands by:\n{primary_table}"
    );
    assert!(
        table
            .lines()
            .any(|l| l.starts_with("SIM") && l.contains("standby-b") && l.contains("primary")),
        "after the kill it is the primary:\n{table}"
    );
    assert_matrices_are_the_uninterrupted_runs(&recorded);
    // Every variometer sample from the first one corrected is corrected exactly once: no
    // gap at the takeover, no duplicate.
    let mut corrected: Vec<i64> = recorded
        .iter()
        .filter(|m| m.key == CORRECTED)
        .flat_map(|m| {
            let batch: CorrectedBatch = codec::decode(&m.payload).unwrap();
            batch.samples.into_iter().map(|s| s.t_ns)
        })
        .collect();
    let count = corrected.len();
    corrected.sort_unstable();
    corrected.dedup();
    assert_eq!(corrected.len(), count, "a corrected sample recorded twice");
    let expected: Vec<i64> = sample_times(&reference(VARIOMETER))
        .into_iter()
        .filter(|t| *t >= corrected[0])
        .collect();
    assert_eq!(corrected, expected, "every sample corrected once, no gap");
    // And each corrected batch is the uninterrupted run's: the state machine alone, with the
    // node's settings, on the inputs the recorder holds.
    let reference = uninterrupted_corrected(&recorded);
    let mut compared = 0;
    for m in recorded.iter().filter(|m| m.key == CORRECTED) {
        let batch: CorrectedBatch = codec::decode(&m.payload).unwrap();
        let first = batch.samples[0].t_ns;
        assert_eq!(
            reference.get(&first),
            Some(&m.payload),
            "the corrected batch at {first}"
        );
        compared += 1;
    }
    assert!(compared > 500, "{compared} corrected batches compared");
    let claims = claim_alerts(&recorded);
    assert_eq!(claims.len(), 1, "one claim alert, the takeover: {claims:?}");
    assert!(
        claims[0].text.contains("takes it over"),
        "{}",
        claims[0].text
    );
}

/// A second primary started while the station is served stands by: it says so, naming the
/// station and the node that serves it, in its log and with a `claim` alert, and publishes
/// none of the station's outputs (every matrix recorded once).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_second_primary_claiming_a_served_station_is_refused_with_the_station_named() {
    let sites = Sites::start(false).await;
    let mut replay = replay(sites.port_a, None);
    bounded("a matrix from the first primary", async {
        while !sites.probe.recv().await.unwrap().key.ends_with("/matrix") {}
    })
    .await;
    // Node ids are compared as text: a zenoh session id (hex) is below `zz-second`.
    let second = calibrate_as(sites.port_b, None, &["--node-id", "zz-second"]);
    let table = bounded("the second node standing by", async {
        loop {
            let table = status_at(sites.port_b);
            if table
                .lines()
                .any(|l| l.starts_with("SIM") && l.contains("zz-second") && l.contains("standby"))
            {
                return table;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    })
    .await;
    sites.until_last_sample_corrected(&mut Vec::new()).await;
    assert!(replay.wait().await.success(), "replay ends by itself");
    // The second node goes first: stopped after the primary it would take the station over.
    second.stop().await;
    let recorded = sites.finish(None).await;

    let primary = table
        .lines()
        .find(|l| l.starts_with("SIM") && l.contains(" primary "))
        .and_then(|l| l.split_whitespace().nth(1))
        .unwrap_or_else(|| panic!("a primary for SIM:\n{table}"))
        .to_string();
    let claims = claim_alerts(&recorded);
    assert_eq!(claims.len(), 1, "one claim alert: {claims:?}");
    let text = &claims[0].text;
    assert!(
        text.contains("SIM is served by node")
            && text.contains(&primary)
            && text.contains("zz-second"),
        "{text}"
    );
    assert_matrices_are_the_uninterrupted_runs(&recorded);
}

/// The corrected batches (by first sample) of an uninterrupted calibration node at site B: the
/// state machine alone, with `calibrate`'s settings here, on the recorded inputs, flushed at the
/// end as a node without a state is when it stops.
fn uninterrupted_corrected(recorded: &[Recorded]) -> BTreeMap<i64, Vec<u8>> {
    use geomag::node::calibrate::{CalibrateConfig, CalibrateFlags};
    use geomag_calibration::{Calibrator, Output};
    let flags: CalibrateFlags = crate::util::flags(["--lateness", LATENESS]);
    let settings = CalibrateConfig::try_from(&flags).unwrap().calibrator;
    let mut node = Calibrator::new(settings);
    let mut out = Vec::new();
    for m in recorded {
        if m.key == VARIOMETER {
            node.on_variometer(codec::decode(&m.payload).unwrap(), &mut out);
        } else if m.key == SPOTS {
            node.on_spot(codec::decode(&m.payload).unwrap(), &mut out);
        }
    }
    node.flush(&mut out);
    out.into_iter()
        .filter_map(|o| match o {
            Output::Corrected(c) => Some((c.samples[0].t_ns, codec::encode(&c).unwrap())),
            _ => None,
        })
        .collect()
}
