//! Security across sites: the committed `deploy/secure/` configurations, exercised by real
//! `geomag router` processes on loopback with certificates generated here (never committed).
//!
//! Each test derives its configurations from the templates in one way only: the certificate
//! directory `/etc/geomag/tls/` becomes the test's directory and, where a test uses another
//! station, `DOU`/`dou` become that station's name. Endpoints are given with `-l`/`-e`.

use crate::util::{bounded, probe, until_recorded, Authority, Process};
use geomag_bus::BusArgs;
use geomag_messages::{codec, AbsoluteSpot, VariometerBatch};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;
use zenoh_ext::{
    AdvancedPublisherBuilderExt, AdvancedSubscriberBuilderExt, CacheConfig, HistoryConfig,
    MissDetectionConfig, RecoveryConfig,
};

/// Where the committed configurations expect their certificates.
const TEMPLATE_CERT_DIR: &str = "/etc/geomag/tls/";

/// The log level of the processes: the recorder's status lines are read from its stderr.
const SECURITY_LOG: &str = "info,zenoh=warn,zenoh_ext=warn";

/// The station of the committed templates.
const TEMPLATE_STATION: &str = "DOU";

fn template(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/secure")).join(name)
}

/// A TLS endpoint on loopback (the router certificates carry 127.0.0.1).
fn tls(port: u16) -> String {
    format!("tls/127.0.0.1:{port}")
}

/// A TLS endpoint on loopback whose port the OS chooses when the router binds it.
const TLS_ANY_PORT: &str = "tls/127.0.0.1:0";

/// The deployment's certificates, in a temporary directory: a CA, the two routers, the site's
/// identity, the calibration service's, the recorder's, and a foreign CA with a certificate
/// of its own for the negative tests.
struct Pki {
    dir: tempfile::TempDir,
    station: String,
}

impl Pki {
    fn new(station: &str) -> Pki {
        let dir = tempfile::tempdir().unwrap();
        let site = station.to_lowercase();
        let ca = Authority::new("geomag test CA");
        ca.write_ca(dir.path(), "ca");
        let router = |name: &str| {
            vec![
                "127.0.0.1".to_string(),
                "localhost".to_string(),
                format!("{name}.example.org"),
            ]
        };
        let site_router = format!("router-{site}");
        ca.issue(dir.path(), &site_router, router(&site_router), true);
        ca.issue(dir.path(), "router-central", router("router-central"), true);
        ca.issue(dir.path(), &format!("site-{site}"), vec![], false);
        ca.issue(dir.path(), "calibration-central", vec![], false);
        ca.issue(dir.path(), "recorder-central", vec![], false);
        // Same names, another CA: what an impostor could make for itself.
        let foreign = Authority::new("foreign CA");
        foreign.write_ca(dir.path(), "foreign-ca");
        foreign.issue(dir.path(), "foreign-calibration-central", vec![], false);
        Pki {
            dir,
            station: station.to_string(),
        }
    }

    fn path(&self, file: &str) -> PathBuf {
        self.dir.path().join(file)
    }

    /// The committed template `name`, with this test's certificate directory and station.
    fn config(&self, name: &str) -> PathBuf {
        let text = std::fs::read_to_string(template(name)).unwrap();
        let cert_dir = format!("{}/", self.dir.path().display());
        let text = text
            .replace(TEMPLATE_CERT_DIR, &cert_dir)
            .replace(TEMPLATE_STATION, &self.station)
            .replace(
                &TEMPLATE_STATION.to_lowercase(),
                &self.station.to_lowercase(),
            );
        let out = self.path(name);
        std::fs::write(&out, text).unwrap();
        out
    }
}

/// `geomag router -c <config> -l tls/127.0.0.1:0 [-e tls/…:<upstream>]`, once it listens; its
/// port.
async fn router(config: &Path, upstream: Option<u16>) -> (Process, u16) {
    router_with(config, upstream, Acl::AsCommitted).await
}

/// A router's access control: as its configuration says, or opened (to test the other
/// router's rules alone).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Acl {
    AsCommitted,
    Opened,
}

/// `router`, its access control as `acl` says.
async fn router_with(config: &Path, upstream: Option<u16>, acl: Acl) -> (Process, u16) {
    let config = config.to_str().unwrap().to_string();
    let mut args = vec!["router", "-c", &config, "-l", TLS_ANY_PORT];
    let connect = upstream.map(tls);
    if let Some(connect) = &connect {
        args.extend(["-e", connect.as_str()]);
    }
    if acl == Acl::Opened {
        args.extend(["--cfg", "access_control/enabled:false"]);
    }
    let what = match upstream {
        Some(upstream) => format!("router linked to {upstream}"),
        None => "router".to_string(),
    };
    let process = Process::geomag(what, SECURITY_LOG, &args);
    let port = process.port().await;
    (process, port)
}

/// The two sites: the central router, and the station's site router linked to it.
struct Sites {
    pki: Pki,
    site_port: u16,
    central_port: u16,
    _central: Process,
    _site: Process,
}

impl Sites {
    async fn start(station: &str) -> Sites {
        Sites::start_with(station, Acl::AsCommitted, Acl::AsCommitted).await
    }

    /// The two sites, each router's access control as given.
    async fn start_with(station: &str, site_acl: Acl, central_acl: Acl) -> Sites {
        let pki = Pki::new(station);
        let central_config = pki.config("central-router.json5");
        let (central, central_port) = router_with(&central_config, None, central_acl).await;
        let (site, site_port) = router_with(
            &pki.config("site-router.json5"),
            Some(central_port),
            site_acl,
        )
        .await;
        Sites {
            pki,
            site_port,
            central_port,
            _central: central,
            _site: site,
        }
    }
}

/// Bus flags of a client: the derived configuration `config` connected to `port`, with
/// further `--cfg` settings.
fn client_args(config: &Path, port: u16, cfg: &[String]) -> BusArgs {
    BusArgs {
        config: Some(config.to_path_buf()),
        connect: vec![tls(port)],
        cfg: cfg.to_vec(),
        ..BusArgs::default()
    }
}

async fn open(args: BusArgs) -> Result<zenoh::Session, geomag_bus::BusError> {
    let config = args.to_config().unwrap();
    bounded("opening a session", geomag_bus::open(config)).await
}

async fn open_client(config: &Path, port: u16) -> zenoh::Session {
    open(client_args(config, port, &[])).await.unwrap()
}

/// A `--cfg` setting naming a file.
fn cfg_file(key: &str, path: &Path) -> String {
    format!("transport/link/tls/{key}:{:?}", path.display().to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_tls_only_router_refuses_tcp_and_certificates_of_another_ca() {
    let pki = Pki::new(TEMPLATE_STATION);
    let (_central, port) = router(&pki.config("central-router.json5"), None).await;
    let calibration = pki.config("calibration-node.json5");

    // A plain TCP client on the router's port: no session.
    let tcp = BusArgs {
        mode: Some("client".into()),
        connect: vec![crate::util::endpoint(port)],
        no_multicast_scouting: true,
        ..BusArgs::default()
    };
    assert!(open(tcp).await.is_err(), "a tcp/ client got a session");

    // The calibration service's configuration, but trusting another CA and presenting that
    // CA's certificate of the same name: no session.
    let foreign = client_args(
        &calibration,
        port,
        &[
            cfg_file("root_ca_certificate", &pki.path("foreign-ca.pem")),
            cfg_file(
                "connect_certificate",
                &pki.path("foreign-calibration-central.pem"),
            ),
            cfg_file(
                "connect_private_key",
                &pki.path("foreign-calibration-central-key.pem"),
            ),
        ],
    );
    assert!(
        open(foreign).await.is_err(),
        "a client of another CA got a session"
    );

    // Its own certificate but the wrong CA to check the router's: no session either.
    let wrong_ca = client_args(
        &calibration,
        port,
        &[cfg_file("root_ca_certificate", &pki.path("foreign-ca.pem"))],
    );
    assert!(
        open(wrong_ca).await.is_err(),
        "a client trusting another CA got a session"
    );

    // The configuration as committed opens one.
    let session = open_client(&calibration, port).await;
    let _ = session.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_client_without_credentials_cannot_open_a_session_with_either_router() {
    let sites = Sites::start(TEMPLATE_STATION).await;
    for (config, port) in [
        ("site-node.json5", sites.site_port),
        ("calibration-node.json5", sites.central_port),
    ] {
        // The right CA, so the router is trusted, but no certificate of its own.
        let anonymous = client_args(
            &sites.pki.config(config),
            port,
            &["transport/link/tls/enable_mtls:false".to_string()],
        );
        assert!(
            open(anonymous).await.is_err(),
            "a client without a certificate got a session on port {port}"
        );
    }
}

/// Waits until the far side's subscription is known to `publisher`'s session.
async fn wait_matching(publisher: &zenoh::pubsub::Publisher<'_>) {
    bounded("a matching subscriber across the sites", async {
        while !publisher.matching_status().await.unwrap().matching() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_site_puts_only_its_own_stations_raw_streams() {
    a_site_puts_only_its_own_raw_streams_through(Acl::AsCommitted, Acl::AsCommitted).await;
}

/// Each router's rules alone (the other's opened): either one, broken, would let the
/// forbidden puts through.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn each_routers_access_control_alone_keeps_a_site_to_its_own_raw_streams() {
    a_site_puts_only_its_own_raw_streams_through(Acl::AsCommitted, Acl::Opened).await;
    a_site_puts_only_its_own_raw_streams_through(Acl::Opened, Acl::AsCommitted).await;
}

/// A TLS-only router given a `tcp/` listener besides refuses to start (exit non-zero), rather
/// than open a plain port: it never says it listens.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tls_only_router_refuses_a_tcp_listener_at_start() {
    let pki = Pki::new(TEMPLATE_STATION);
    let config = pki.config("central-router.json5");
    let mut router = Process::geomag(
        "router with a tcp/ listener",
        SECURITY_LOG,
        &[
            "router",
            "-c",
            config.to_str().unwrap(),
            "-l",
            TLS_ANY_PORT,
            "-l",
            crate::util::ANY_PORT,
        ],
    );
    let status = router.wait().await;
    assert!(!status.success(), "the router started with a tcp/ listener");
    assert_eq!(
        router.count_text("listening on"),
        0,
        "the router announced a listener"
    );
}

async fn a_site_puts_only_its_own_raw_streams_through(site_acl: Acl, central_acl: Acl) {
    let sites = Sites::start_with(TEMPLATE_STATION, site_acl, central_acl).await;
    // On the far side, the recorder's identity, which may receive everything about DOU.
    let far = open_client(&sites.pki.config("recorder-node.json5"), sites.central_port).await;
    let inbox = probe(&far, &["geomag/**"]).await;

    let site = open_client(&sites.pki.config("site-node.json5"), sites.site_port).await;
    let declare = |key: &'static str| {
        site.declare_publisher(key)
            .congestion_control(zenoh::qos::CongestionControl::Block)
    };
    let other_station = declare("geomag/BOU/variometer/LEMI025").await.unwrap();
    // Operator events: the site's own station's pass, another station's do not.
    let other_event = declare("geomag/BOU/event/LEMI025").await.unwrap();
    let own_event = declare("geomag/DOU/event/LEMI025").await.unwrap();
    let own_outputs = declare("geomag/DOU/calibration/LEMI025/matrix")
        .await
        .unwrap();
    let marker = declare("geomag/DOU/variometer/LEMI025").await.unwrap();
    wait_matching(&marker).await;

    // The forbidden puts, then the site's own event and the marker, on the same session and
    // link: had the forbidden ones passed, they would arrive before the marker. Again until
    // the marker arrives: the test is about what does not pass, not about how fast the far
    // side's subscription settles.
    let seen = bounded("the allowed marker", async {
        let mut seen = Vec::new();
        loop {
            other_station
                .put("forbidden: another station")
                .await
                .unwrap();
            other_event
                .put("forbidden: another station's event")
                .await
                .unwrap();
            own_outputs
                .put("forbidden: calibration output")
                .await
                .unwrap();
            own_event.put("allowed").await.unwrap();
            marker.put("allowed").await.unwrap();
            while let Ok(Some(received)) =
                tokio::time::timeout(Duration::from_millis(500), inbox.recv()).await
            {
                let is_marker = received.key == "geomag/DOU/variometer/LEMI025";
                seen.push(received);
                if is_marker {
                    while let Some(more) = inbox.try_recv() {
                        seen.push(more);
                    }
                    return seen;
                }
            }
        }
    })
    .await;
    assert!(
        seen.iter().all(
            |r| ["geomag/DOU/variometer/LEMI025", "geomag/DOU/event/LEMI025"]
                .contains(&r.key.as_str())
                && r.payload == b"allowed"
        ),
        "received {seen:?}"
    );
    assert!(
        seen.iter().any(|r| r.key == "geomag/DOU/event/LEMI025"),
        "the site's own event did not pass: {seen:?}"
    );
    let _ = site.close().await;
    let _ = far.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_late_advanced_subscriber_receives_a_sites_cached_history_across_the_routers() {
    let sites = Sites::start(TEMPLATE_STATION).await;
    let site = open_client(&sites.pki.config("site-node.json5"), sites.site_port).await;
    let key = "geomag/DOU/variometer/LEMI025";
    let publisher = site
        .declare_publisher(key)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .cache(CacheConfig::default().max_samples(100))
        .sample_miss_detection(MissDetectionConfig::default().heartbeat(Duration::from_millis(200)))
        .publisher_detection()
        .await
        .unwrap();
    // Published before anyone listens: only the publisher's cache holds them.
    for i in 0..5u32 {
        publisher.put(format!("cached {i}")).await.unwrap();
    }

    // The calibration service joins late, subscribed the way the calibration node is (every
    // station's variometers), as an advanced subscriber.
    let central = open_client(
        &sites.pki.config("calibration-node.json5"),
        sites.central_port,
    )
    .await;
    let subscriber = central
        .declare_subscriber("geomag/*/variometer/*")
        .history(HistoryConfig::default().detect_late_publishers())
        .recovery(RecoveryConfig::default().heartbeat())
        .subscriber_detection()
        .await
        .unwrap();
    let misses = subscriber.sample_miss_listener().await.unwrap();

    let mut payloads = Vec::new();
    bounded("the cached history through both routers", async {
        while payloads.len() < 5 {
            let sample = subscriber.recv_async().await.unwrap();
            assert_eq!(sample.key_expr().as_str(), key);
            payloads.push(String::from_utf8(sample.payload().to_bytes().to_vec()).unwrap());
        }
    })
    .await;
    let expected: Vec<String> = (0..5).map(|i| format!("cached {i}")).collect();
    assert_eq!(payloads, expected, "the history, in order");

    // Then the live stream continues behind it.
    publisher.put("live").await.unwrap();
    let live = bounded("a live sample", subscriber.recv_async())
        .await
        .unwrap();
    assert_eq!(live.payload().to_bytes().as_ref(), b"live");
    assert!(misses.try_recv().unwrap().is_none(), "no sample was missed");

    drop(subscriber);
    drop(publisher);
    let _ = central.close().await;
    let _ = site.close().await;
}

/// Every sample time, per stream, of the replayed input streams in a recording.
fn sample_times(path: &Path) -> BTreeMap<String, Vec<i64>> {
    let mut times: BTreeMap<String, Vec<i64>> = BTreeMap::new();
    for m in geomag::recording::read(path).unwrap() {
        let entry = times.entry(m.key.clone()).or_default();
        if m.key.contains("/variometer/") {
            let batch: VariometerBatch = codec::decode(&m.payload).unwrap();
            entry.extend(batch.samples.iter().map(|s| s.t_ns));
        } else if m.key.contains("/absolute/") {
            let spot: AbsoluteSpot = codec::decode(&m.payload).unwrap();
            entry.push(spot.t_ns);
        }
    }
    times.retain(|key, _| key.contains("/variometer/") || key.contains("/absolute/"));
    times
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_replay_at_one_site_is_recorded_whole_at_the_other_through_secure_routers() {
    const STATION: &str = "SIM";
    let recording = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../recordings/demo-1day.mcap"
    ));
    let expected = sample_times(&recording);
    let expected_messages: u64 = geomag::recording::read(&recording)
        .unwrap()
        .iter()
        .filter(|m| m.key.contains("/variometer/") || m.key.contains("/absolute/"))
        .count() as u64;
    assert!(expected.keys().all(|k| k.starts_with("geomag/SIM/")));
    assert!(expected.len() >= 2, "streams {:?}", expected.keys());

    let sites = Sites::start(STATION).await;
    let out = sites.pki.path("recorded.mcap");
    let central = tls(sites.central_port);
    let recorder_config = sites.pki.config("recorder-node.json5");
    let mut recorder = Process::geomag(
        "recorder",
        SECURITY_LOG,
        &[
            "record",
            "--out",
            out.to_str().unwrap(),
            "--keys",
            "geomag/SIM/**",
            "--overflow",
            "block",
            "--status-every",
            "1s",
            "-c",
            recorder_config.to_str().unwrap(),
            "-e",
            &central,
        ],
    );

    // The recorder's subscription has crossed both routers when a site publisher sees it.
    let site_config = sites.pki.config("site-node.json5");
    let site = open_client(&site_config, sites.site_port).await;
    let watch = site
        .declare_publisher("geomag/SIM/variometer/LEMI025")
        .await
        .unwrap();
    wait_matching(&watch).await;
    drop(watch);
    let _ = site.close().await;

    let site = tls(sites.site_port);
    let mut replay = Process::geomag(
        "replay",
        SECURITY_LOG,
        &[
            "replay",
            recording.to_str().unwrap(),
            "--rate",
            "8640",
            "--keys",
            "geomag/*/variometer/*",
            "--keys",
            "geomag/*/absolute/*",
            "-c",
            site_config.to_str().unwrap(),
            "-e",
            &site,
        ],
    );
    assert!(
        replay
            .wait_within(crate::util::SESSION_TIMEOUT)
            .await
            .success(),
        "replay through the site"
    );

    until_recorded(&recorder, expected_messages).await;
    recorder.terminate();
    assert!(
        recorder.wait().await.success(),
        "the recorder exits cleanly"
    );

    let got = sample_times(&out);
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        expected.keys().collect::<Vec<_>>()
    );
    for (key, times) in &expected {
        assert_eq!(got[key].len(), times.len(), "{key}: sample count");
        assert_eq!(&got[key], times, "{key}: sample times");
    }
}

/// The tokens a node with `key` sees within a few seconds (retried until `expected` is among
/// them, or 5 s pass).
async fn tokens_seen(session: &zenoh::Session, key: &str, expected: &str) -> Vec<String> {
    let mut seen = Vec::new();
    for _ in 0..50 {
        seen.clear();
        let replies = session.liveliness().get(key).await.unwrap();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                seen.push(sample.key_expr().as_str().to_string());
            }
        }
        if seen.iter().any(|k| k == expected) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    seen
}

/// Scale-out through the secure central router: a calibration node's claim token and status
/// queryable (the calibration service's identity) reach another calibration node and
/// `geomag status` run with the recorder's identity; a token a site's identity declares does
/// not pass.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn calibration_claims_pass_the_central_router_and_a_site_cannot_claim() {
    use zenoh::Wait;
    let sites = Sites::start(TEMPLATE_STATION).await;
    let calibration = sites.pki.config("calibration-node.json5");
    let primary = open_client(&calibration, sites.central_port).await;
    let _token = primary
        .liveliness()
        .declare_token("geomag/DOU/@calibrate/a-central")
        .await
        .unwrap();
    let _status = primary
        .declare_queryable("geomag/@status/calibrate/a-central")
        .callback(|query| {
            let _ = query
                .reply(query.key_expr().clone(), "{\"node\":\"a-central\"}")
                .wait();
        })
        .await
        .unwrap();
    let site = open_client(&sites.pki.config("site-node.json5"), sites.site_port).await;
    let _forged = site
        .liveliness()
        .declare_token("geomag/DOU/@calibrate/0-forged")
        .await
        .unwrap();

    let standby = open_client(&calibration, sites.central_port).await;
    let expected = "geomag/DOU/@calibrate/a-central";
    let seen = tokens_seen(&standby, "geomag/*/@calibrate/*", expected).await;
    assert_eq!(
        seen,
        [expected],
        "another calibration node sees the primary only"
    );

    let recorder = open_client(&sites.pki.config("recorder-node.json5"), sites.central_port).await;
    let seen = tokens_seen(&recorder, "geomag/*/@calibrate/*", expected).await;
    assert_eq!(seen, [expected], "geomag status sees the primary only");
    let replies = recorder.get("geomag/@status/calibrate/*").await.unwrap();
    let reply = bounded("the status reply", replies.recv_async())
        .await
        .unwrap();
    let text = reply
        .result()
        .unwrap()
        .payload()
        .try_to_string()
        .unwrap()
        .into_owned();
    assert_eq!(text, "{\"node\":\"a-central\"}");
    for session in [primary, site, standby, recorder] {
        let _ = session.close().await;
    }
}
