//! The real binary: separate processes talking over TCP loopback.

use crate::util::{bounded, connected, endpoint, probe, Process, ANY_PORT};
use geomag_messages::{codec, CalibrationMatrix, CorrectedBatch, Model};

/// The log level of the processes.
const LOG: &str = "warn";

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn variometer_absolute_and_calibrate_processes_talk_over_tcp() {
    let calibrate = Process::geomag(
        "calibrate process",
        LOG,
        &[
            "calibrate",
            "--overflow",
            "block",
            "-l",
            ANY_PORT,
            "--no-multicast-scouting",
        ],
    );
    let port = calibrate.port().await;
    let listen = endpoint(port);
    // A probe connected to the calibration process collects what it publishes.
    let session = connected(port).await;
    let probe = probe(
        &session,
        &["geomag/SIM/calibration/*/matrix", "geomag/SIM/corrected/*"],
    )
    .await;

    // Spots first (early, as allowed), then the variometer at full speed.
    let mut absolute = Process::geomag(
        "absolute process",
        LOG,
        &[
            "absolute",
            "--source",
            "sim",
            "--pace",
            "max",
            "-e",
            &listen,
            "--no-multicast-scouting",
        ],
    );
    assert!(absolute.wait().await.success());
    let mut variometer = Process::geomag(
        "variometer process",
        LOG,
        &[
            "variometer",
            "--source",
            "sim",
            "--pace",
            "max",
            "--sensor",
            "LEMI025",
            "-e",
            &listen,
            "--no-multicast-scouting",
        ],
    );
    assert!(variometer.wait().await.success());

    let scenario = geomag::inputs::sources::scenario(1, "SIM", "LEMI025", "autodif");
    let last_t = scenario.sample_time(scenario.sample_count() - 1);
    let mut matrices: Vec<CalibrationMatrix> = Vec::new();
    bounded("the corrected field of the last sample", async {
        loop {
            let received = probe.recv().await.unwrap();
            if received.key.ends_with("/matrix") {
                matrices.push(codec::decode(&received.payload).unwrap());
            } else {
                let batch: CorrectedBatch = codec::decode(&received.payload).unwrap();
                if batch.samples.last().map(|s| s.t_ns) == Some(last_t) {
                    break;
                }
            }
        }
    })
    .await;
    calibrate.stop().await;
    let full = matrices.iter().filter(|m| m.model == Model::Full).count();
    assert!(full >= 10, "{full} full matrices over TCP");
    let last = matrices.last().unwrap();
    assert!(
        (last.decomposition.gamma_deg - 15.0).abs() < 0.5,
        "gamma {}",
        last.decomposition.gamma_deg
    );
    let _ = session.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_router_carries_samples_between_clients() {
    use geomag_bus::{BusArgs, TypedPublisher};
    use geomag_messages::AbsoluteSpot;
    let router = Process::geomag(
        "router",
        LOG,
        &["router", "-l", ANY_PORT, "--no-multicast-scouting"],
    );
    let port = router.port().await;
    let client = |_: ()| BusArgs {
        mode: Some("client".into()),
        connect: vec![endpoint(port)],
        no_multicast_scouting: true,
        ..BusArgs::default()
    };
    let subscriber = geomag_bus::open(client(()).to_config().unwrap())
        .await
        .unwrap();
    let inbox = probe(&subscriber, &["geomag/**"]).await;
    let publisher_session = geomag_bus::open(client(()).to_config().unwrap())
        .await
        .unwrap();
    let spot = AbsoluteSpot::new("DOU", "autodif", 1, [20169.0, 589.0, 44398.0]);
    let mut publisher: TypedPublisher<AbsoluteSpot> = TypedPublisher::declare(
        &publisher_session,
        "geomag/DOU/absolute/autodif".to_string(),
        geomag_bus::Retention::default(),
        None,
    )
    .await
    .unwrap();
    assert!(
        publisher.wait_for_subscriber(crate::util::TIMEOUT).await,
        "the subscription crossed the router"
    );
    publisher.put(&spot).await.unwrap();
    let received = bounded("a sample through the router", inbox.recv())
        .await
        .unwrap();
    assert_eq!(received.key, "geomag/DOU/absolute/autodif");
    assert_eq!(
        received.schema.as_deref(),
        Some("geomag/AbsoluteSpot/2"),
        "the encoding names the schema"
    );
    let back: AbsoluteSpot = codec::decode(&received.payload).unwrap();
    assert_eq!(back.xyz, spot.xyz);
    drop(publisher);
    let _ = publisher_session.close().await;
    let _ = subscriber.close().await;
    router.stop().await;
}

/// Runs the binary under test to its end (off the async workers); its output.
async fn output_of(args: &[&str]) -> std::process::Output {
    let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    tokio::task::spawn_blocking(move || crate::util::geomag_command().args(args).output().unwrap())
        .await
        .unwrap()
}

/// A node pointed at an endpoint that never answers gives up within its `--connect-timeout`
/// with an error naming it; a source whose samples no subscriber ever matched exits non-zero.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_silent_endpoint_and_an_unheard_source_exit_non_zero() {
    // The silent end: a port this test holds, where nothing listens.
    let held = crate::util::refusing_port();
    let silent = endpoint(held.port);
    let started = std::time::Instant::now();
    let output = bounded(
        "the node to give up",
        output_of(&[
            "absolute",
            "--source",
            "sim",
            "-e",
            &silent,
            "--connect-timeout",
            "2s",
            "--no-multicast-scouting",
        ]),
    )
    .await;
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!("no answer from {silent} within 2s")),
        "{stderr}"
    );
    eprintln!("gave up after {:?}", started.elapsed());

    // Listening, but nobody comes: published to no one is an error, not a count.
    let output = bounded(
        "the source to finish",
        output_of(&[
            "absolute",
            "--source",
            "sim",
            "-l",
            ANY_PORT,
            "--no-multicast-scouting",
        ]),
    )
    .await;
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("no subscriber ever matched what was published"),
        "{stderr}"
    );
    drop(held);
}
