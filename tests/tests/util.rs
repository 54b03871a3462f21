//! Helpers: loopback sessions, a probe that collects outputs, the real binary.

use geomag::node::calibrate::{self, CalibrateConfig, Report};
use geomag_bus::{BusArgs, Inbox, Overflow, Received};
use geomag_messages::{codec, CorrectedBatch};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::collections::HashMap;
use std::ffi::OsStr;
use std::future::Future;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

/// Every wait in these tests is bounded by this.
pub const TIMEOUT: Duration = Duration::from_secs(120);

/// The wait for a bus-fed calibration node to correct its input's last sample: sessions of
/// days, slower when the machine is loaded (seen over 60 s for a test that takes 5 s alone).
const NODE_TIMEOUT: Duration = Duration::from_secs(300);

/// A command's flags parsed from `args`, as they follow the command's name on a command line
/// (the declared defaults for the rest; a command that writes files gets the tests'
/// publication date, [`SOURCE_DATE_EPOCH`]'s day, unless `args` give one).
pub fn flags<T: clap::Args + clap::FromArgMatches>(
    args: impl IntoIterator<Item = impl Into<std::ffi::OsString> + Clone>,
) -> T {
    let command = T::augment_args(clap::Command::new("test").no_binary_name(true));
    let mut args: Vec<std::ffi::OsString> = args.into_iter().map(Into::into).collect();
    let dated = command
        .get_arguments()
        .any(|a| a.get_id() == "publication_date");
    if dated && !args.iter().any(|a| a == "--publication-date") {
        args.extend(["--publication-date".into(), "2020-01-01".into()]);
    }
    let matches = command
        .try_get_matches_from(args)
        .unwrap_or_else(|e| panic!("{e}"));
    T::from_arg_matches(&matches).unwrap_or_else(|e| panic!("{e}"))
}

/// A free TCP port on loopback.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The endpoint of a loopback port.
pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A peer session listening on `port`, scouting off.
pub async fn listening(port: u16) -> zenoh::Session {
    let config = BusArgs::peer(&[endpoint(port)], &[]).to_config().unwrap();
    geomag_bus::open(config).await.unwrap()
}

/// A peer session connected to `port`, scouting off.
pub async fn connected(port: u16) -> zenoh::Session {
    let config = BusArgs::peer(&[], &[endpoint(port)]).to_config().unwrap();
    geomag_bus::open(config).await.unwrap()
}

/// A probe: collects every sample on `keys` without loss.
pub async fn probe(session: &zenoh::Session, keys: &[&str]) -> Inbox {
    let keys: Vec<String> = keys.iter().map(|k| k.to_string()).collect();
    Inbox::subscribe(session, &keys, 1 << 20, Overflow::Block)
        .await
        .unwrap()
}

/// Awaits a future with the test timeout.
pub async fn bounded<F: std::future::Future>(what: &str, f: F) -> F::Output {
    tokio::time::timeout(TIMEOUT, f)
        .await
        .unwrap_or_else(|_| panic!("timed out after {TIMEOUT:?}: {what}"))
}

/// The `geomag` command under test: its main.rs built by cargo as a binary of this package.
pub fn geomag_binary() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_geomag-under-test"))
}

/// The publication date the tests write (`SOURCE_DATE_EPOCH`, 2020-01-01): files written on
/// different days are the same bytes.
pub const SOURCE_DATE_EPOCH: &str = "1577836800";

/// A command of the binary under test, with [`SOURCE_DATE_EPOCH`] set.
pub fn geomag_command() -> std::process::Command {
    let mut command = std::process::Command::new(geomag_binary());
    command.env("SOURCE_DATE_EPOCH", SOURCE_DATE_EPOCH);
    command
}

/// A child process of a test, killed and reaped when dropped: a failed assertion leaves no
/// process behind.
pub struct Process {
    what: String,
    child: Child,
    /// Whether SIGTERM must give exit status 0 (the stock `zenohd` has its own convention).
    clean_exit: bool,
}

impl Process {
    /// Starts the binary under test with `args`: stdout discarded, stderr shown, the log level
    /// `log`.
    pub fn geomag(what: impl Into<String>, log: &str, args: &[impl AsRef<OsStr>]) -> Process {
        Process::start(what, &geomag_binary(), log, args, Stdio::inherit())
    }

    /// Starts `program` with `args` and the log level `log`, stderr going to `stderr`.
    pub fn start(
        what: impl Into<String>,
        program: &Path,
        log: &str,
        args: &[impl AsRef<OsStr>],
        stderr: Stdio,
    ) -> Process {
        let what = what.into();
        let child = Command::new(program)
            .args(args)
            .env("RUST_LOG", log)
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
        Process {
            what,
            child,
            clean_exit: true,
        }
    }

    /// A process whose exit status on SIGTERM is its own affair (a stock router).
    pub fn lenient_exit(mut self) -> Process {
        self.clean_exit = false;
        self
    }

    /// The standard error, when started with `Stdio::piped()`.
    pub fn take_stderr(&mut self) -> std::process::ChildStderr {
        self.child.stderr.take().expect("stderr piped, taken once")
    }

    /// Sends `signal` (`-TERM`, `-KILL`, …) with kill(1).
    pub fn signal(&self, signal: &str) {
        let pid = self.child.id().to_string();
        let status = Command::new("kill").args([signal, &pid]).status().unwrap();
        assert!(status.success(), "kill {signal} {}", self.what);
    }

    /// Asks the process to finish (SIGTERM), as an operator would.
    pub fn terminate(&self) {
        self.signal("-TERM");
    }

    /// Waits (bounded) for the process to end; its exit status.
    pub async fn wait(&mut self) -> ExitStatus {
        let what = format!("{} to exit", self.what);
        let child = &mut self.child;
        bounded(&what, async {
            loop {
                if let Some(status) = child.try_wait().unwrap() {
                    return status;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        })
        .await
    }

    /// SIGTERM, then waits for a clean exit.
    pub async fn stop(mut self) {
        self.terminate();
        let status = self.wait().await;
        assert!(
            status.success() || !self.clean_exit,
            "{} exits cleanly on SIGTERM ({status})",
            self.what
        );
    }

    /// SIGKILL: no goodbye.
    pub async fn kill(mut self) {
        self.signal("-KILL");
        self.wait().await;
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// Waits until something listens on a loopback port (a process starting up).
pub async fn wait_listening(port: u16) {
    bounded("a listener on the port", async {
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
}

/// Runs a fresh calibration node in a session of its own, lets `feed` publish from another
/// session, waits until the node has corrected each station's last sample (`last_sample`),
/// stops it, and returns everything it published, in order, with its report.
pub async fn calibration_node<F, Fut>(
    last_sample: HashMap<String, i64>,
    feed: F,
) -> (Vec<Received>, Report)
where
    F: FnOnce(zenoh::Session) -> Fut,
    Fut: Future<Output = ()>,
{
    // One node at a time: these tests compare exact outputs with a pure run, and two nodes
    // fed at full speed on two cores starve each other's transports until spots arrive past
    // their lateness (seen as a spot missing, or a last sample never corrected).
    static ONE_NODE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());
    let _turn = ONE_NODE_AT_A_TIME.lock().await;
    let port = free_port();
    let node_session = listening(port).await;
    let probe = probe(
        &node_session,
        &[
            "geomag/*/calibration/*/*",
            "geomag/*/corrected/*",
            "geomag/*/minute/*",
        ],
    )
    .await;
    let node = calibrate::start_embedded(
        &node_session,
        CalibrateConfig {
            overflow: Overflow::Block,
            ..CalibrateConfig::default()
        },
    )
    .await
    .unwrap();
    let source = connected(port).await;
    bounded("publishing", feed(source.clone())).await;

    let mut seen = Vec::new();
    let mut reached: HashMap<String, bool> =
        last_sample.keys().map(|s| (s.clone(), false)).collect();
    // The newest corrected instant per station: on a timeout it tells a slow node (behind)
    // from a lost message (stuck).
    let mut newest: HashMap<String, i64> = HashMap::new();
    let waited = tokio::time::timeout(NODE_TIMEOUT, async {
        while reached.values().any(|r| !r) {
            let received = probe.recv().await.unwrap();
            if received.key.contains("/corrected/") {
                let batch: CorrectedBatch = codec::decode(&received.payload).unwrap();
                if let Some(last) = batch.samples.last() {
                    newest.insert(batch.station.clone(), last.t_ns);
                }
                if batch.samples.last().map(|s| s.t_ns) == last_sample.get(&batch.station).copied()
                {
                    reached.insert(batch.station.clone(), true);
                }
            }
            seen.push(received);
        }
    })
    .await;
    if waited.is_err() {
        let progress: Vec<String> = last_sample
            .iter()
            .map(|(station, last)| {
                let at = newest.get(station).map_or("none".to_string(), |t| {
                    geomag_messages::time::format_iso(*t)
                });
                format!(
                    "{station}: corrected up to {at} of {}",
                    geomag_messages::time::format_iso(*last)
                )
            })
            .collect();
        panic!(
            "timed out after {NODE_TIMEOUT:?}: the corrected field of the last sample ({} messages seen; {})",
            seen.len(),
            progress.join("; ")
        );
    }
    let report = bounded("calibration node stop", node.stop()).await.unwrap();
    // The probe shares the node's session: everything published is already queued.
    while let Some(received) = probe.try_recv() {
        seen.push(received);
    }
    let _ = source.close().await;
    let _ = node_session.close().await;
    (seen, report)
}

/// A calibration.json of a slightly rotated matrix and offsets, for `correct`.
pub const SMALL_CALIBRATION: &str = r#"{"matrix": [[1.0, 0.01, 0.0], [-0.01, 1.0, 0.0], [0.0, 0.0, 1.0]], "offset": [10.0, -5.0, 2.0]}"#;

/// Writes [`SMALL_CALIBRATION`] as `DIR/cal.json`; its path.
pub fn small_calibration(dir: &Path) -> PathBuf {
    let path = dir.join("cal.json");
    std::fs::write(&path, SMALL_CALIBRATION).unwrap();
    path
}

/// The files of `DIR/corrected/`, sorted by name: `(name, bytes)`.
pub fn corrected_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir.join("corrected"))
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    files.sort();
    files
}

/// A certificate authority that writes PEM files.
pub struct Authority {
    issuer: Issuer<'static, KeyPair>,
    pem: String,
}

impl Authority {
    pub fn new(name: &str) -> Authority {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.distinguished_name.push(DnType::CommonName, name);
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let key = KeyPair::generate().unwrap();
        let pem = params.self_signed(&key).unwrap().pem();
        Authority {
            issuer: Issuer::new(params, key),
            pem,
        }
    }

    pub fn write_ca(&self, dir: &Path, name: &str) {
        std::fs::write(dir.join(format!("{name}.pem")), &self.pem).unwrap();
    }

    /// `<cn>.pem` and `<cn>-key.pem`, with the common name `cn` (a foreign certificate's file
    /// name has a `foreign-` prefix, its CN not). A router's certificate serves both ends of
    /// a link.
    pub fn issue(&self, dir: &Path, file: &str, names: Vec<String>, router: bool) {
        let cn = file.strip_prefix("foreign-").unwrap_or(file);
        let mut params = CertificateParams::new(names).unwrap();
        params.distinguished_name.push(DnType::CommonName, cn);
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = if router {
            vec![
                ExtendedKeyUsagePurpose::ServerAuth,
                ExtendedKeyUsagePurpose::ClientAuth,
            ]
        } else {
            vec![ExtendedKeyUsagePurpose::ClientAuth]
        };
        let key = KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &self.issuer).unwrap();
        std::fs::write(dir.join(format!("{file}.pem")), cert.pem()).unwrap();
        std::fs::write(dir.join(format!("{file}-key.pem")), key.serialize_pem()).unwrap();
    }
}

/// A client of the loopback router on `port`, scouting off: its liveliness queries see the
/// router's subscribers (a peer's would not: peers do not route for each other).
pub async fn router_client(port: u16) -> zenoh::Session {
    let args = BusArgs {
        mode: Some("client".into()),
        connect: vec![endpoint(port)],
        no_multicast_scouting: true,
        ..BusArgs::default()
    };
    geomag_bus::open(args.to_config().unwrap()).await.unwrap()
}

/// Waits until `session` sees an advanced subscriber (its liveliness token) on each of
/// `keys`, the key expressions the subscribers declared (`geomag/*/variometer/*`): sources
/// started before that would publish to no one.
pub async fn until_subscribed(session: &zenoh::Session, keys: &[&str]) {
    let prefixes: Vec<String> = keys.iter().map(|k| format!("{k}/@adv/sub/")).collect();
    bounded("the subscribers' liveliness tokens", async {
        loop {
            let replies = session
                .liveliness()
                .get("geomag/**/@adv/sub/**")
                .await
                .unwrap();
            let mut seen = vec![false; prefixes.len()];
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    let key = sample.key_expr().as_str();
                    for (prefix, seen) in prefixes.iter().zip(&mut seen) {
                        *seen |= key.starts_with(prefix.as_str());
                    }
                }
            }
            if seen.iter().all(|s| *s) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
}

/// The rows of an IAGA-2002 day file at `times`: a day file has every sample of its UTC day,
/// and its rows at other times than the record's are all 99999.00.
pub fn rows_at(file: &geomag_formats::iaga2002::IagaFile, times: &[i64]) -> Vec<[f64; 4]> {
    let wanted: std::collections::HashSet<i64> = times.iter().copied().collect();
    for (t, row) in file.times_ns.iter().zip(&file.values) {
        if !wanted.contains(t) {
            assert!(
                row.iter().all(|v| v.is_nan()),
                "{t}: a time the record does not have, written {row:?}"
            );
        }
    }
    times
        .iter()
        .map(|t| {
            let k = file
                .times_ns
                .binary_search(t)
                .unwrap_or_else(|_| panic!("{t}: not in the day file"));
            file.values[k]
        })
        .collect()
}
