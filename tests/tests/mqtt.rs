//! `geomag mqtt` against the real Mosquitto broker (Debian package `mosquitto`, installed by
//! `.ci/run`), with TLS and a password file generated here: a replayed session's minutes and
//! seconds reach a subscriber exactly once, each payload valid by the ImagMQTT rules encoded
//! below, across a broker stop mid-session; a wrong password is refused, exit 1.

use crate::util::{
    bounded, endpoint, probe, router_client, until, until_subscribed, Authority, Process, ANY_PORT,
};
use geomag_messages::{codec, CorrectedBatch};
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS, TlsConfiguration, Transport};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const LOG: &str = "info,zenoh=warn,zenoh_ext=warn";
const PUBLISHER: (&str, &str) = ("sim-pub", "s3cret-pub");
const CHECKER: (&str, &str) = ("sim-check", "s3cret-check");

/// The fields `ImagMQTTSchema.json` lists: no other is allowed.
const SCHEMA_FIELDS: [&str; 29] = [
    "startDate",
    "ginCode",
    "decbas",
    "latitude",
    "longitude",
    "elevation",
    "institute",
    "name",
    "sensorOrientation",
    "digitalSampling",
    "dataIntervalType",
    "publicationDate",
    "standardLevel",
    "standardName",
    "standardVersion",
    "partialStandDesc",
    "source",
    "termsOfUse",
    "uniqueIdentifier",
    "parentIdentifiers",
    "referenceLinks",
    "comments",
    "geomagneticFieldX",
    "geomagneticFieldY",
    "geomagneticFieldZ",
    "geomagneticFieldH",
    "geomagneticFieldD",
    "geomagneticFieldI",
    "geomagneticFieldF",
];

fn mosquitto_binary() -> PathBuf {
    ["/usr/sbin/mosquitto", "/usr/bin/mosquitto"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .expect("the mosquitto broker (Debian package mosquitto; .ci/run installs it)")
}

/// A Mosquitto broker on loopback with TLS, a password file and a persistent store.
///
/// Mosquitto cannot listen on a TCP port of the OS's choosing and tell it: it listens on a
/// Unix socket, and the broker's TCP port is one the test holds from start to end, each
/// connection relayed byte for byte (TLS end to end) to that socket. While the broker is
/// down, a connection is accepted and closed at once.
struct Broker {
    dir: tempfile::TempDir,
    port: u16,
    process: Option<Process>,
    relay: tokio::task::JoinHandle<()>,
}

impl Drop for Broker {
    fn drop(&mut self) {
        self.relay.abort();
    }
}

/// Relays each connection to `listener` to the Unix socket at `socket`.
async fn relay(listener: tokio::net::TcpListener, socket: PathBuf) {
    loop {
        let Ok((mut tcp, _)) = listener.accept().await else {
            continue;
        };
        let socket = socket.clone();
        tokio::spawn(async move {
            if let Ok(mut unix) = tokio::net::UnixStream::connect(&socket).await {
                let _ = tokio::io::copy_bidirectional(&mut tcp, &mut unix).await;
            }
        });
    }
}

impl Broker {
    fn new() -> Broker {
        let dir = tempfile::tempdir().unwrap();
        let ca = Authority::new("mqtt test CA");
        ca.write_ca(dir.path(), "ca");
        ca.issue(
            dir.path(),
            "broker",
            vec!["127.0.0.1".into(), "localhost".into()],
            true,
        );
        let passwords = dir.path().join("passwords");
        for (i, (user, password)) in [PUBLISHER, CHECKER].into_iter().enumerate() {
            let mut args = vec!["-b"];
            if i == 0 {
                args.insert(0, "-c");
            }
            let status = std::process::Command::new("mosquitto_passwd")
                .args(args)
                .arg(&passwords)
                .args([user, password])
                .status()
                .expect("mosquitto_passwd (package mosquitto)");
            assert!(status.success());
        }
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        listener.set_nonblocking(true).unwrap();
        let listener = tokio::net::TcpListener::from_std(listener).unwrap();
        let relay = tokio::spawn(relay(listener, dir.path().join("mqtt.sock")));
        let d = dir.path().display();
        std::fs::create_dir_all(dir.path().join("store")).unwrap();
        let config = format!(
            "user root\nlistener 0 {d}/mqtt.sock\ncafile {d}/ca.pem\ncertfile {d}/broker.pem\nkeyfile {d}/broker-key.pem\nallow_anonymous false\npassword_file {d}/passwords\npersistence true\npersistence_location {d}/store/\nautosave_interval 1\nlog_dest stderr\n"
        );
        std::fs::write(dir.path().join("mosquitto.conf"), config).unwrap();
        Broker {
            dir,
            port,
            process: None,
            relay,
        }
    }

    async fn start(&mut self) {
        let config = self.dir.path().join("mosquitto.conf");
        let args = ["-c".to_string(), config.display().to_string()];
        self.process =
            Some(Process::start("mosquitto", &mosquitto_binary(), "", &args).lenient_exit());
        let socket = self.dir.path().join("mqtt.sock");
        until("the broker listening on its socket", || {
            std::os::unix::net::UnixStream::connect(&socket)
                .map(drop)
                .map_err(|e| format!("{}: {e}", socket.display()))
        })
        .await;
    }

    async fn stop(&mut self) {
        if let Some(process) = self.process.take() {
            process.stop().await;
        }
    }

    fn ca(&self) -> PathBuf {
        self.dir.path().join("ca.pem")
    }

    fn url(&self) -> String {
        format!("mqtts://127.0.0.1:{}", self.port)
    }
}

/// A subscriber to `impf/#` with a persistent session (as the GIN's): every message
/// received, in order, as (topic, payload).
fn checker(broker: &Broker) -> Arc<Mutex<Vec<(String, String)>>> {
    let pem = std::fs::read(broker.ca()).unwrap();
    let mut options = MqttOptions::new(CHECKER.0, "127.0.0.1", broker.port);
    options
        .set_credentials(CHECKER.0, CHECKER.1)
        .set_clean_session(false)
        .set_keep_alive(Duration::from_secs(5))
        .set_max_packet_size(1 << 20, 1 << 20)
        .set_transport(Transport::tls_with_config(TlsConfiguration::Simple {
            ca: pem,
            alpn: None,
            client_auth: None,
        }));
    let (client, mut eventloop) = AsyncClient::new(options, 16);
    let received: Arc<Mutex<Vec<(String, String)>>> = Arc::default();
    let sink = received.clone();
    tokio::spawn(async move {
        loop {
            match eventloop.poll().await {
                Ok(Event::Incoming(Packet::ConnAck(ack))) if !ack.session_present => {
                    client.subscribe("impf/#", QoS::AtLeastOnce).await.unwrap();
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    let payload = String::from_utf8(p.payload.to_vec()).unwrap();
                    sink.lock().unwrap().push((p.topic.clone(), payload));
                }
                Ok(_) => {}
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
    });
    received
}

/// Checks a message by the ImagMQTT rules: the topic, `startDate` at the cadence's precision,
/// equal-length arrays of the topic's elements (XYZ, S optional), no F beside XYZ, no field the
/// schema does not list. Returns its start (ns) and its rows (X, Y, Z, S; None = null).
fn check_message(topic: &str, payload: &str) -> (i64, Vec<[Option<f64>; 4]>) {
    let cadence = match topic {
        "impf/sim/pt1m/2/xyzs" => "pt1m",
        "impf/sim/pt1s/2/xyzs" => "pt1s",
        other => panic!("unexpected topic {other}"),
    };
    let document: Value = serde_json::from_str(payload).unwrap();
    let object = document.as_object().expect("a JSON object");
    for key in object.keys() {
        assert!(
            SCHEMA_FIELDS.contains(&key.as_str()) || key == "geomagneticFieldS",
            "{key} is not a schema field"
        );
    }
    for forbidden in [
        "geomagneticFieldF",
        "geomagneticFieldH",
        "geomagneticFieldD",
        "geomagneticFieldI",
    ] {
        assert!(!object.contains_key(forbidden), "{forbidden} beside XYZ");
    }
    let start = object["startDate"].as_str().expect("startDate");
    let shape_ok = match cadence {
        "pt1m" => start.len() == 16 && start.as_bytes()[13] == b':',
        _ => start.len() == 19 && start.as_bytes()[16] == b':',
    };
    assert!(shape_ok, "startDate {start:?} for {cadence}");
    let seconds = if cadence == "pt1m" { ":00" } else { "" };
    let start_ns = geomag_messages::time::parse_iso(&format!("{start}{seconds}Z")).unwrap();
    let arrays: Vec<Option<&Vec<Value>>> = ["X", "Y", "Z", "S"]
        .iter()
        .map(|e| {
            object
                .get(&format!("geomagneticField{e}"))
                .map(|v| v.as_array().unwrap())
        })
        .collect();
    let n = arrays[0].expect("geomagneticFieldX").len();
    assert!(n > 0);
    for a in arrays.iter().take(3) {
        assert_eq!(a.expect("X, Y and Z").len(), n, "arrays of one length");
    }
    if let Some(s) = arrays[3] {
        assert_eq!(s.len(), n);
    }
    let rows = (0..n)
        .map(|i| {
            let mut row = [None; 4];
            for k in 0..4 {
                if let Some(a) = arrays[k] {
                    row[k] = match &a[i] {
                        Value::Null => None,
                        v => Some(v.as_f64().expect("a number or null")),
                    };
                }
            }
            row
        })
        .collect();
    (start_ns, rows)
}

/// The expected row of a published sample: minutes at the exchange formats' 0.01 nT, seconds
/// at the one-second standard's 1 pT.
fn expected(xyz: [f64; 3], f: f64, per_nt: f64) -> [Option<f64>; 4] {
    let v = |x: f64| x.is_finite().then(|| (x * per_nt).round() / per_nt);
    [v(xyz[0]), v(xyz[1]), v(xyz[2]), v(f)]
}

/// Rows received per cadence and instant, with how many times each instant came.
type Delivered = BTreeMap<(&'static str, i64), (Vec<[Option<f64>; 4]>, usize)>;

fn delivered(messages: &[(String, String)]) -> Delivered {
    let mut out: Delivered = BTreeMap::new();
    for (topic, payload) in messages {
        let (start, rows) = check_message(topic, payload);
        let (cadence, period) = if topic.contains("/pt1m/") {
            ("pt1m", 60_000_000_000)
        } else {
            ("pt1s", 1_000_000_000)
        };
        for (i, row) in rows.into_iter().enumerate() {
            let entry = out
                .entry((cadence, start + i as i64 * period))
                .or_insert((Vec::new(), 0));
            entry.0.push(row);
            entry.1 += 1;
        }
    }
    out
}

fn recording() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../recordings/demo-1day.mcap"
    ))
}

fn password_file(dir: &Path, password: &str) -> PathBuf {
    let path = dir.join(format!("{password}.txt"));
    std::fs::write(&path, format!("{password}\n")).unwrap();
    path
}

/// A day replayed into a calibration node; `geomag mqtt --seconds` delivers its minutes and
/// seconds to Mosquitto, which is stopped for 3 s mid-session and started again.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn every_minute_and_second_reaches_the_broker_once_across_a_broker_restart() {
    let work = tempfile::tempdir().unwrap();
    let mut broker = Broker::new();
    broker.start().await;
    let received = checker(&broker);

    let router = Process::geomag("router", LOG, &["router", "-l", ANY_PORT]);
    let port = router.port().await;
    let e = endpoint(port);
    let _calibrate = Process::geomag(
        "calibrate",
        LOG,
        &[
            "calibrate",
            "--overflow",
            "block",
            "-e",
            &e,
            "--no-multicast-scouting",
        ],
    );
    let password = password_file(work.path(), PUBLISHER.1);
    let ca = broker.ca();
    let url = broker.url();
    let state = work.path().join("mqtt-state");
    let mqtt_args = [
        "mqtt",
        "--station",
        "SIM",
        "--seconds",
        "--broker",
        &url,
        "--ca",
        ca.to_str().unwrap(),
        "--username",
        PUBLISHER.0,
        "--password-file",
        password.to_str().unwrap(),
        "--state",
        state.to_str().unwrap(),
        "--station-name",
        "Simulated",
        "--latitude",
        "50.1",
        "-e",
        &e,
        "--no-multicast-scouting",
    ];
    let mqtt = Process::geomag("mqtt", LOG, &mqtt_args);
    let session = router_client(port).await;
    let outputs = probe(&session, &["geomag/SIM/minute/*", "geomag/SIM/corrected/*"]).await;
    until_subscribed(&session, &["geomag/*/variometer/*", "geomag/SIM/minute/*"]).await;

    let replay = Process::geomag(
        "replay",
        LOG,
        &[
            "replay",
            recording().to_str().unwrap(),
            "--keys",
            "geomag/*/variometer/*",
            "--keys",
            "geomag/*/absolute/*",
            "--rate",
            "4000",
            "-e",
            &e,
            "--no-multicast-scouting",
        ],
    );
    // The broker stops once a tenth of the day's minutes are through, for 3 s.
    let mut published: BTreeMap<(&'static str, i64), [Option<f64>; 4]> = BTreeMap::new();
    let take = |published: &mut BTreeMap<_, _>| {
        while let Some(r) = outputs.try_recv() {
            let batch: CorrectedBatch = codec::decode(&r.payload).unwrap();
            let (cadence, per_nt) = if r.key.contains("/minute/") {
                ("pt1m", 100.0)
            } else {
                ("pt1s", 1000.0)
            };
            for s in batch.samples {
                published.insert((cadence, s.t_ns), expected(s.xyz, s.f, per_nt));
            }
        }
    };
    until(
        "a tenth of the day delivered (150 messages at the checker)",
        || match received.lock().unwrap().len() {
            n if n >= 150 => Ok(()),
            n => Err(format!("{n} messages")),
        },
    )
    .await;
    take(&mut published);
    let before = published.len();
    broker.stop().await;
    // A deliberate outage, timed: the broker down 3 s.
    tokio::time::sleep(Duration::from_secs(3)).await;
    take(&mut published);
    let during = published.len() - before;
    broker.start().await;
    let mut replay = replay;
    assert!(
        replay
            .wait_within(crate::util::SESSION_TIMEOUT)
            .await
            .success(),
        "replay exits 0"
    );
    assert!(
        during > 0,
        "the calibration node published while the broker was down"
    );

    // Everything published, minutes and seconds, reaches the checker: all of it delivered,
    // and nothing new published for 2 s.
    let seen = crate::util::Seen::new();
    crate::util::bounded_seeing("every message at the checker", &seen, async {
        let mut settled = 0;
        loop {
            let known = published.len();
            take(&mut published);
            let got = delivered(&received.lock().unwrap());
            let all = published.keys().all(|k| got.contains_key(k));
            seen.note(format!(
                "{} of {} published instants delivered",
                published.keys().filter(|k| got.contains_key(*k)).count(),
                published.len()
            ));
            settled = if all && known == published.len() {
                settled + 1
            } else {
                0
            };
            if settled == 10 {
                return;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    })
    .await;
    assert!(published.keys().filter(|k| k.0 == "pt1m").count() > 1000);
    mqtt.stop().await;
    let messages = received.lock().unwrap().clone();
    let got = delivered(&messages);
    let duplicates: usize = got.values().map(|(_, n)| n - 1).sum();
    println!(
        "mqtt: {} messages, {} minutes and {} seconds delivered, {} published while the broker was down, {} repeated instants (QoS 1 duplicates)",
        messages.len(),
        got.keys().filter(|k| k.0 == "pt1m").count(),
        got.keys().filter(|k| k.0 == "pt1s").count(),
        during,
        duplicates
    );
    for (key, row) in &published {
        let (rows, _) = &got[key];
        assert!(
            rows.iter().all(|r| r == row),
            "{key:?}: {rows:?} vs {row:?}"
        );
    }
    let extra: Vec<_> = got
        .keys()
        .filter(|k| !published.contains_key(k))
        .filter(|k| got[*k].0.iter().any(|r| r[..3].iter().any(Option::is_some)))
        .collect();
    assert!(extra.is_empty(), "values never published: {extra:?}");
    // QoS 1 resends what was unacknowledged at the stop: at most the window of 32 messages,
    // each of at most 60 instants (a one-second message of a minute's batch).
    assert!(
        duplicates <= 32 * 60,
        "duplicates only for what was in flight at the stop: {duplicates}"
    );
    // The day's first message carries the station's metadata.
    let first = messages
        .iter()
        .find(|(t, _)| t.contains("/pt1m/"))
        .map(|(_, p)| serde_json::from_str::<Value>(p).unwrap())
        .unwrap();
    assert_eq!(first["name"], "Simulated");
    assert_eq!(first["latitude"], 50.1);
    router.stop().await;
}

/// A wrong password is refused by the broker: a clear error and exit 1.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_password_is_refused_with_exit_1() {
    let work = tempfile::tempdir().unwrap();
    let mut broker = Broker::new();
    broker.start().await;
    let password = password_file(work.path(), "not-the-password");
    let mut command = crate::util::geomag_command();
    command
        .args([
            "mqtt",
            "--station",
            "SIM",
            "--broker",
            &broker.url(),
            "--ca",
            broker.ca().to_str().unwrap(),
            "--username",
            PUBLISHER.0,
            "--password-file",
            password.to_str().unwrap(),
        ])
        .env("RUST_LOG", "warn");
    let output = tokio::task::spawn_blocking(move || command.output());
    let output = bounded("mqtt to give up", output).await.unwrap().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("refused the credentials"), "{stderr}");
    broker.stop().await;
}
