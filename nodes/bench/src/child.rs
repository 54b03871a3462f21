//! The processes of the cross-process figures. The bench executable re-executes itself with
//! `GEOMAG_BENCH_ROLE` set; each role prints `ready` once its subscriptions are declared and
//! one `done …` line when it stops, and reads nothing but its stop signal.
//!
//! | role | what it runs | stops on |
//! |---|---|---|
//! | `router ENDPOINT` | a zenoh router (`geomag router`'s configuration) | stdin closed |
//! | `calibrate ENDPOINT [WINDOW_DAYS [ZID [standby]]]` | the calibration node (`geomag calibrate`, window of 4 days unless given; session id `ZID`; `--standby`), `done` with its counters and peak RSS | a put on [`FENCE`] |
//! | `record ENDPOINT FILE` | the recorder (`geomag record`, blocking queue) | a put on [`FENCE`] |
//! | `sink ENDPOINT N` | a raw zenoh subscriber on `geomag/**` that only counts | N samples |
//! | `echo ENDPOINT` | raw zenoh: every `bench/ping/X` put back on `bench/pong/X` | stdin closed |
//! | `correct ARGS…` | `geomag correct ARGS…` (the same function as the command) | the job's end |
//!
//! A put on [`FENCE`] reaches a subscriber after everything the router forwarded to it before
//! (one link, one priority: first in, first out), so a node stopped by it has received every
//! input published before the fence.

use crate::stats::proc_status_kb;
use anyhow::{bail, Context, Result};
use geomag::node::calibrate::{self, CalibrateConfig};
use geomag::node::record::{self, RecordConfig};
use geomag_bus::{BusArgs, Overflow};
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The environment variable naming a child's role.
pub const ROLE_VAR: &str = "GEOMAG_BENCH_ROLE";
/// The key whose put stops the calibrate and record children.
pub const FENCE: &str = "bench/fence";

/// A free TCP endpoint on loopback (`tcp/127.0.0.1:PORT`).
///
/// # Errors
/// No port could be bound.
pub fn free_endpoint() -> Result<String> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    let port = listener.local_addr()?.port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

/// Bus flags of a client of `router` (the router knows every subscription, so publishers can
/// wait until theirs match).
pub fn client_of(router: &str) -> BusArgs {
    BusArgs {
        mode: Some("client".to_string()),
        connect: vec![router.to_string()],
        no_multicast_scouting: true,
        ..BusArgs::default()
    }
}

/// A command prefix (program and arguments, split on spaces) that the calibration node's
/// process runs under, e.g. `valgrind --tool=massif --massif-out-file=/tmp/node.%p`.
pub const NODE_WRAPPER_VAR: &str = "GEOMAG_BENCH_NODE_WRAPPER";

/// A running child process.
pub struct Process {
    role: String,
    child: Child,
    stdin: Option<ChildStdin>,
    stdout: BufReader<ChildStdout>,
}

impl Process {
    /// Starts `role` with `args` and waits for its `ready` line.
    ///
    /// # Errors
    /// The process cannot start, or exits before it is ready.
    pub fn start(role: &str, args: &[String]) -> Result<Process> {
        let exe = std::env::current_exe().context("the bench executable")?;
        // A profiler in front of the calibration node (its memory and time, not the bench's).
        let wrapper = std::env::var(NODE_WRAPPER_VAR).unwrap_or_default();
        let mut command = match wrapper.split_whitespace().collect::<Vec<_>>().split_first() {
            Some((program, wrapper_args)) if role == "calibrate" => {
                let mut command = Command::new(program);
                command.args(wrapper_args).arg(exe);
                command
            }
            _ => Command::new(exe),
        };
        let mut child = command
            .env(ROLE_VAR, role)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start the {role} process"))?;
        let stdin = child.stdin.take();
        let stdout = BufReader::new(child.stdout.take().expect("piped"));
        let mut process = Process {
            role: role.to_string(),
            child,
            stdin,
            stdout,
        };
        if role != "correct" {
            let line = process.line()?;
            if line != "ready" {
                bail!("the {role} process said {line:?} instead of ready");
            }
        }
        Ok(process)
    }

    /// The next line the child prints.
    ///
    /// # Errors
    /// The child exited first.
    pub fn line(&mut self) -> Result<String> {
        let mut line = String::new();
        if self.stdout.read_line(&mut line)? == 0 {
            let status = self.child.wait()?;
            bail!("the {} process ended ({status}) without a word", self.role);
        }
        Ok(line.trim_end().to_string())
    }

    /// Waits for the `done …` line and returns its fields `key=value`.
    ///
    /// # Errors
    /// The child exited first or printed something else.
    pub fn done(&mut self) -> Result<Vec<(String, String)>> {
        let line = self.line()?;
        let Some(rest) = line.strip_prefix("done") else {
            bail!("the {} process said {line:?}", self.role);
        };
        Ok(rest
            .split_whitespace()
            .filter_map(|kv| kv.split_once('='))
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect())
    }

    /// SIGKILL: no goodbye (the takeover figure's primary).
    ///
    /// # Errors
    /// The child could not be killed.
    pub fn kill(mut self) -> Result<()> {
        self.child.kill()?;
        self.child.wait()?;
        Ok(())
    }

    /// Closes its stdin (the stop signal of `router` and `echo`) and waits for it to exit.
    ///
    /// # Errors
    /// The child failed.
    pub fn stop(mut self) -> Result<()> {
        drop(self.stdin.take());
        let status = self.child.wait()?;
        if !status.success() {
            bail!("the {} process failed: {status}", self.role);
        }
        Ok(())
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        drop(self.stdin.take());
        if matches!(self.child.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(200));
            if matches!(self.child.try_wait(), Ok(None)) {
                let _ = self.child.kill();
            }
            let _ = self.child.wait();
        }
    }
}

/// A field of a `done` line.
pub fn field(fields: &[(String, String)], key: &str) -> Option<u64> {
    fields
        .iter()
        .find(|(k, _)| k == key)
        .and_then(|(_, v)| v.parse().ok())
}

/// Runs the role named in the environment, if any; returns whether one ran.
pub fn run_role_from_env() -> bool {
    let Ok(role) = std::env::var(ROLE_VAR) else {
        return false;
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(4)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    match runtime.block_on(run_role(&role, &args)) {
        Ok(()) => std::process::exit(0),
        Err(e) => {
            eprintln!("bench {role} process: error: {e:#}");
            std::process::exit(1)
        }
    }
}

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// Completes when stdin reaches its end.
async fn stdin_closed() {
    let _ = tokio::task::spawn_blocking(|| {
        let mut sink = String::new();
        let stdin = std::io::stdin();
        while stdin
            .lock()
            .read_line(&mut sink)
            .map(|n| n > 0)
            .unwrap_or(false)
        {
            sink.clear();
        }
    })
    .await;
}

/// Completes at the first put on [`FENCE`].
async fn fence(session: &zenoh::Session) -> Result<impl std::future::Future<Output = ()>> {
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let tx = std::sync::Mutex::new(Some(tx));
    let subscriber = session
        .declare_subscriber(FENCE)
        .callback(move |_| {
            if let Some(tx) = tx.lock().expect("not poisoned").take() {
                let _ = tx.send(());
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("fence subscriber: {e}"))?;
    Ok(async move {
        let _ = rx.await;
        drop(subscriber);
    })
}

fn arg<'a>(args: &'a [String], i: usize, what: &str) -> Result<&'a str> {
    args.get(i)
        .map(String::as_str)
        .with_context(|| format!("missing argument {i}: {what}"))
}

async fn run_role(role: &str, args: &[String]) -> Result<()> {
    match role {
        "router" => {
            let bus = BusArgs {
                listen: vec![arg(args, 0, "endpoint")?.to_string()],
                no_multicast_scouting: true,
                ..BusArgs::default()
            };
            let session = geomag_bus::open(geomag::node::router::config(&bus)?).await?;
            say("ready");
            stdin_closed().await;
            session
                .close()
                .await
                .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
            say("done");
        }
        "calibrate" => {
            let mut bus = client_of(arg(args, 0, "router endpoint")?);
            // A session id of the bench's choosing (the takeover figure tells the primary's
            // outputs from the standby's by it), and the standby role.
            if let Some(zid) = args.get(2) {
                bus.cfg.push(format!("id:{zid:?}"));
            }
            let standby = args.get(3).is_some_and(|a| a == "standby");
            let session = geomag_bus::open(bus.to_config()?).await?;
            let stop = fence(&session).await?;
            let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
            let mut config = CalibrateConfig {
                overflow: Overflow::Block,
                standby,
                calibrator: crate::calibrator_settings()?,
                ..CalibrateConfig::default()
            };
            // The node's publisher cache (samples per key, or a span: `1h`) instead of the
            // default, to show its share of the node's memory.
            if let Ok(cache) = std::env::var("GEOMAG_BENCH_NODE_CACHE") {
                config.retention.cache = cache
                    .parse()
                    .map_err(|e: String| anyhow::anyhow!("GEOMAG_BENCH_NODE_CACHE: {e}"))?;
            }
            if let Some(days) = args.get(1) {
                let days: i64 = days.parse().context("window in days")?;
                config.calibrator.window =
                    geomag_calibration::Window::Span(days * geomag_messages::time::NANOS_PER_DAY);
            }
            let node = {
                let session = session.clone();
                tokio::spawn(
                    async move { calibrate::run(&session, config, Some(ready_tx), stop).await },
                )
            };
            if ready_rx.await.is_err() {
                node.await??;
                bail!("the calibration node did not start");
            }
            let base_kb = proc_status_kb("VmRSS").unwrap_or(0);
            say("ready");
            let report = node.await??;
            let peak_kb = proc_status_kb("VmHWM").unwrap_or(0);
            say(&format!(
                "done samples={} spots={} matrices={} corrected={} bad={} base_kb={base_kb} peak_kb={peak_kb}",
                report.stats.samples,
                report.stats.spots,
                report.stats.matrices,
                report.stats.corrected,
                report.bad_payloads
            ));
        }
        "record" => {
            let bus = client_of(arg(args, 0, "router endpoint")?);
            let out = std::path::PathBuf::from(arg(args, 1, "output file")?);
            let session = geomag_bus::open(bus.to_config()?).await?;
            let stop = fence(&session).await?;
            let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
            let config = RecordConfig::whole(out, &["geomag/**"]);
            let task = {
                let session = session.clone();
                tokio::spawn(
                    async move { record::run(&session, config, Some(ready_tx), stop).await },
                )
            };
            if ready_rx.await.is_err() {
                task.await??;
                bail!("the recorder did not start");
            }
            say("ready");
            let report = task.await??;
            say(&format!(
                "done messages={} dropped={} refused={}",
                report.messages, report.dropped, report.refused
            ));
        }
        "sink" => {
            let bus = client_of(arg(args, 0, "router endpoint")?);
            let expected: u64 = arg(args, 1, "message count")?.parse()?;
            let session = geomag_bus::open(bus.to_config()?).await?;
            let count = Arc::new(AtomicU64::new(0));
            let bytes = Arc::new(AtomicU64::new(0));
            let (tx, rx) = tokio::sync::oneshot::channel::<()>();
            let tx = std::sync::Mutex::new(Some(tx));
            let _subscriber = {
                let (count, bytes) = (count.clone(), bytes.clone());
                session
                    .declare_subscriber("geomag/**")
                    .callback(move |sample| {
                        bytes.fetch_add(sample.payload().len() as u64, Ordering::Relaxed);
                        if count.fetch_add(1, Ordering::Relaxed) + 1 == expected {
                            if let Some(tx) = tx.lock().expect("not poisoned").take() {
                                let _ = tx.send(());
                            }
                        }
                    })
                    .await
                    .map_err(|e| anyhow::anyhow!("sink subscriber: {e}"))?
            };
            say("ready");
            let _ = rx.await;
            say(&format!(
                "done messages={} bytes={}",
                count.load(Ordering::Relaxed),
                bytes.load(Ordering::Relaxed)
            ));
        }
        "echo" => {
            let bus = client_of(arg(args, 0, "router endpoint")?);
            let session = geomag_bus::open(bus.to_config()?).await?;
            let publisher = session
                .declare_publisher("bench/pong")
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .map_err(|e| anyhow::anyhow!("echo publisher: {e}"))?;
            let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<zenoh::bytes::ZBytes>();
            let _subscriber = session
                .declare_subscriber("bench/ping")
                .callback(move |sample| {
                    let _ = tx.send(sample.payload().clone());
                })
                .await
                .map_err(|e| anyhow::anyhow!("echo subscriber: {e}"))?;
            say("ready");
            let forward = async {
                while let Some(payload) = rx.recv().await {
                    if publisher.put(payload).await.is_err() {
                        break;
                    }
                }
            };
            tokio::select! {
                _ = forward => {}
                _ = stdin_closed() => {}
            }
            say("done");
        }
        "correct" => {
            use clap::Parser as _;
            let mut argv = vec!["geomag".to_string(), "correct".to_string()];
            argv.extend(args.iter().cloned());
            let cli = geomag::cli::Cli::try_parse_from(argv)?;
            let geomag::cli::Command::Correct(correct) = cli.command else {
                bail!("not a correct command");
            };
            let outcome = geomag::jobs::correct_files(correct)?;
            say(&format!("done files={}", outcome.written.len()));
        }
        other => bail!("unknown bench role {other:?}"),
    }
    Ok(())
}
