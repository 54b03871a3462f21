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
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Every wait in these tests is bounded by this, unless it names a longer bound of its own.
pub const TIMEOUT: Duration = Duration::from_secs(30);

/// The bound of a wait through a whole simulated session (days of data through the bus to
/// a calibration node): slower when the machine is loaded (seen over 60 s for a test that
/// takes 5 s alone). Such a wait reports how far the session got.
pub const SESSION_TIMEOUT: Duration = Duration::from_secs(300);

/// How often a polled condition is checked.
const POLL: Duration = Duration::from_millis(20);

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

/// A loopback endpoint whose port the OS chooses when the listener binds: the listener holds
/// it from then on, and tells its port (a session: [`port_of`]; a process: [`Process::port`]).
pub const ANY_PORT: &str = "tcp/127.0.0.1:0";

/// A loopback port held bound but not listening, for as long as the socket lives: a
/// connection to it is refused, and no other process can take it meanwhile.
pub struct RefusingPort {
    _socket: socket2::Socket,
    pub port: u16,
}

pub fn refusing_port() -> RefusingPort {
    use socket2::{Domain, Socket, Type};
    let socket = Socket::new(Domain::IPV4, Type::STREAM, None).unwrap();
    let any: std::net::SocketAddr = "127.0.0.1:0".parse().unwrap();
    socket.bind(&any.into()).unwrap();
    let port = socket
        .local_addr()
        .unwrap()
        .as_socket()
        .expect("an IP address")
        .port();
    RefusingPort {
        _socket: socket,
        port,
    }
}

/// The endpoint of a loopback port.
pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// The port of a locator or endpoint (`tcp/127.0.0.1:40123`, `tls/[::1]:7447`).
pub fn port_in(locator: &str) -> u16 {
    let address = locator.split('#').next().unwrap_or(locator);
    address
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {locator:?}"))
}

/// The port `session` listens on (its first listener's).
pub async fn port_of(session: &zenoh::Session) -> u16 {
    let locators = geomag_bus::locators(session).await;
    port_in(
        locators
            .first()
            .unwrap_or_else(|| panic!("the session listens on nothing")),
    )
}

/// A peer session listening on a loopback port of the OS's choosing, scouting off; the port.
pub async fn listening() -> (zenoh::Session, u16) {
    let config = BusArgs::peer(&[ANY_PORT.to_string()], &[])
        .to_config()
        .unwrap();
    let session = geomag_bus::open(config).await.unwrap();
    let port = port_of(&session).await;
    (session, port)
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

/// What a wait saw last, told when it times out: a loop notes its progress as it goes.
#[derive(Debug, Clone, Default)]
pub struct Seen(Arc<Mutex<String>>);

impl Seen {
    pub fn new() -> Seen {
        Seen::default()
    }

    /// Records what the wait sees now (replacing what it saw before).
    pub fn note(&self, what: impl Into<String>) {
        *self.0.lock().unwrap() = what.into();
    }

    fn told(&self) -> String {
        let seen = self.0.lock().unwrap();
        if seen.is_empty() {
            "nothing yet".to_string()
        } else {
            seen.clone()
        }
    }
}

/// Awaits `f` at most [`TIMEOUT`]; a timeout panics naming `what`, the condition waited for.
pub async fn bounded<F: Future>(what: &str, f: F) -> F::Output {
    bounded_seeing(what, &Seen::new(), f).await
}

/// [`bounded`], and a timeout also says what `seen` last noted.
pub async fn bounded_seeing<F: Future>(what: &str, seen: &Seen, f: F) -> F::Output {
    bounded_for(TIMEOUT, what, seen, f).await
}

/// Awaits `f` at most `limit`; a timeout panics naming `what` and what `seen` last noted.
pub async fn bounded_for<F: Future>(limit: Duration, what: &str, seen: &Seen, f: F) -> F::Output {
    match tokio::time::timeout(limit, f).await {
        Ok(out) => out,
        Err(_) => panic!(
            "timed out after {limit:?} waiting for {what}; saw {}",
            seen.told()
        ),
    }
}

/// Polls `check` until it gives `Ok`, at most [`TIMEOUT`]; its `Err` says what it saw, told
/// on a timeout.
pub async fn until<T>(what: &str, check: impl FnMut() -> Result<T, String>) -> T {
    until_within(TIMEOUT, what, check).await
}

/// [`until`], at most `limit`.
pub async fn until_within<T>(
    limit: Duration,
    what: &str,
    mut check: impl FnMut() -> Result<T, String>,
) -> T {
    let seen = Seen::new();
    bounded_for(limit, what, &seen, async {
        loop {
            match check() {
                Ok(out) => return out,
                Err(saw) => seen.note(saw),
            }
            tokio::time::sleep(POLL).await;
        }
    })
    .await
}

/// Waits until the file at `path` holds what `check` looks for (`Err`: what it holds instead).
pub async fn until_file<T>(
    what: &str,
    path: &Path,
    mut check: impl FnMut(&str) -> Result<T, String>,
) -> T {
    until(what, || match std::fs::read_to_string(path) {
        Ok(text) => check(&text),
        Err(e) => Err(format!("{}: {e}", path.display())),
    })
    .await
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
/// process behind. Its standard error is read as it writes it, each line echoed to the
/// test's own (prefixed with the process's name) and kept: the tests wait on its lines (the
/// port it listens on, a status line) rather than for a while.
pub struct Process {
    what: String,
    child: Child,
    /// Whether SIGTERM must give exit status 0 (the stock `zenohd` has its own convention).
    clean_exit: bool,
    stderr: Lines,
}

/// The lines a process has written to its standard error so far, and whether it closed it.
#[derive(Debug, Clone, Default)]
struct Lines(Arc<Mutex<(Vec<String>, bool)>>);

impl Lines {
    /// Reads `stderr` on a thread of its own until it closes.
    fn read(what: &str, stderr: std::process::ChildStderr) -> Lines {
        let lines = Lines::default();
        let kept = lines.clone();
        let what = what.to_string();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                eprintln!("[{what}] {line}");
                kept.0.lock().unwrap().0.push(line);
            }
            kept.0.lock().unwrap().1 = true;
        });
        lines
    }
}

/// A line without its terminal colours (a stock router's log).
fn plain(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The locators a line of a process's standard error announces: the binary under test's
/// `listening on LOCATOR…`, or a stock router's `Zenoh can be reached at: LOCATOR`.
fn announced(line: &str) -> Vec<String> {
    let line = plain(line);
    if let Some(rest) = line.strip_prefix("listening on ") {
        return rest.split_whitespace().map(str::to_string).collect();
    }
    match line.split_once("Zenoh can be reached at: ") {
        Some((_, locator)) => vec![locator.trim().to_string()],
        None => Vec::new(),
    }
}

impl Process {
    /// Starts the binary under test with `args` and the log level `log`.
    pub fn geomag(what: impl Into<String>, log: &str, args: &[impl AsRef<OsStr>]) -> Process {
        Process::start(what, &geomag_binary(), log, args)
    }

    /// Starts `program` with `args` and the log level `log` (`RUST_LOG`); stdout discarded.
    pub fn start(
        what: impl Into<String>,
        program: &Path,
        log: &str,
        args: &[impl AsRef<OsStr>],
    ) -> Process {
        let what = what.into();
        let mut child = Command::new(program)
            .args(args)
            .env("RUST_LOG", log)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
        let stderr = Lines::read(&what, child.stderr.take().expect("stderr piped"));
        Process {
            what,
            child,
            clean_exit: true,
            stderr,
        }
    }

    /// A process whose exit status on SIGTERM is its own affair (a stock router).
    pub fn lenient_exit(mut self) -> Process {
        self.clean_exit = false;
        self
    }

    /// Waits (bounded) for a line of the process's standard error that `check` picks, and
    /// gives what `check` made of it. A process that closes its standard error (exits)
    /// without one fails the wait at once.
    pub async fn until_line<T>(&self, what: &str, mut check: impl FnMut(&str) -> Option<T>) -> T {
        let mut read = 0;
        until(&format!("{what} (in the stderr of {})", self.what), || {
            let (lines, closed) = &*self.stderr.0.lock().unwrap();
            for line in &lines[read..] {
                if let Some(out) = check(line) {
                    return Ok(out);
                }
            }
            read = lines.len();
            let last = lines
                .last()
                .map_or("no line".to_string(), |l| format!("last line {l:?}"));
            if *closed {
                panic!("{} ended without {what}; {last}", self.what);
            }
            Err(last)
        })
        .await
    }

    /// Waits for a line containing `text`.
    pub async fn until_text(&self, text: &str) {
        self.until_line(&format!("a line with {text:?}"), |l| {
            l.contains(text).then_some(())
        })
        .await;
    }

    /// The lines written so far containing `text`.
    pub fn count_text(&self, text: &str) -> usize {
        let (lines, _) = &*self.stderr.0.lock().unwrap();
        lines.iter().filter(|l| l.contains(text)).count()
    }

    /// The locators the process says it listens on, once it has bound them.
    pub async fn locators(&self) -> Vec<String> {
        self.until_line("the locators it listens on", |l| {
            Some(announced(l)).filter(|l| !l.is_empty())
        })
        .await
    }

    /// The port of the first locator the process listens on, once it has bound it.
    pub async fn port(&self) -> u16 {
        port_in(&self.locators().await[0])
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
        self.wait_within(TIMEOUT).await
    }

    /// Waits at most `limit` for the process to end (a source publishing a whole session).
    pub async fn wait_within(&mut self, limit: Duration) -> ExitStatus {
        let what = format!("{} to exit", self.what);
        let child = &mut self.child;
        let stderr = &self.stderr;
        until_within(limit, &what, || match child.try_wait().unwrap() {
            Some(status) => Ok(status),
            None => {
                let (lines, _) = &*stderr.0.lock().unwrap();
                Err(lines
                    .last()
                    .map_or("it still running, nothing on its stderr".to_string(), |l| {
                        format!("it still running, its last line {l:?}")
                    }))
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

/// The log level of a recorder whose status lines a test reads (with `--status-every`).
pub const RECORDER_LOG: &str = "warn,geomag::node::record=info";

/// The count of a recorder's status line (`status: messages written N, …`).
pub fn written_in(line: &str) -> Option<u64> {
    number_after(line, "messages written ")
}

/// The whole number that follows `label` in a log line (`batches: 476` after `batches: `).
pub fn number_after(line: &str, label: &str) -> Option<u64> {
    let rest = line.split_once(label)?.1;
    rest.split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// Waits until a recorder (started with `--status-every` and [`RECORDER_LOG`]) says it has
/// written at least `n` messages.
pub async fn until_recorded(recorder: &Process, n: u64) {
    recorder
        .until_line(
            &format!("a status line of {n} messages written or more"),
            |l| written_in(l).filter(|w| *w >= n),
        )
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
    calibration_node_with(
        CalibrateConfig {
            overflow: Overflow::Block,
            ..CalibrateConfig::default()
        },
        last_sample,
        |source, _| feed(source),
    )
    .await
}

/// [`calibration_node`] with the node's `config`; `feed` also gets the port the node's session
/// listens on (for a process of the binary to connect to).
pub async fn calibration_node_with<F, Fut>(
    config: CalibrateConfig,
    last_sample: HashMap<String, i64>,
    feed: F,
) -> (Vec<Received>, Report)
where
    F: FnOnce(zenoh::Session, u16) -> Fut,
    Fut: Future<Output = ()>,
{
    // One node at a time: these tests compare exact outputs with a pure run, and two nodes
    // fed at full speed on two cores starve each other's transports until spots arrive past
    // their lateness (seen as a spot missing, or a last sample never corrected).
    static ONE_NODE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());
    let _turn = ONE_NODE_AT_A_TIME.lock().await;
    let (node_session, port) = listening().await;
    let probe = probe(
        &node_session,
        &[
            "geomag/*/calibration/*/*",
            "geomag/*/corrected/*",
            "geomag/*/minute/*",
        ],
    )
    .await;
    let node = calibrate::start_embedded(&node_session, config)
        .await
        .unwrap();
    let source = connected(port).await;
    bounded_for(
        SESSION_TIMEOUT,
        "the feed to publish the session",
        &Seen::new(),
        feed(source.clone(), port),
    )
    .await;

    let mut seen = Vec::new();
    let mut reached: HashMap<String, bool> =
        last_sample.keys().map(|s| (s.clone(), false)).collect();
    // The newest corrected instant per station: on a timeout it tells a slow node (behind)
    // from a lost message (stuck).
    let mut newest: HashMap<String, i64> = HashMap::new();
    let waited = tokio::time::timeout(SESSION_TIMEOUT, async {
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
            "timed out after {SESSION_TIMEOUT:?}: the corrected field of the last sample ({} messages seen; {})",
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
    let noted = Seen::new();
    let what = format!("the subscribers' liveliness tokens on {keys:?}");
    bounded_seeing(&what, &noted, async {
        loop {
            let seen = geomag_bus::subscribed(session, keys).await.unwrap();
            if seen.iter().all(|s| *s) {
                return;
            }
            let missing: Vec<&str> = keys
                .iter()
                .zip(&seen)
                .filter(|(_, s)| !**s)
                .map(|(k, _)| *k)
                .collect();
            noted.note(format!("no token yet on {missing:?}"));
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
