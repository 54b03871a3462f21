//! The end-to-end figures: each measured beside its ceiling (raw zenoh, in the same run) and
//! the issue's target, and printed as one table.

use crate::child::{self, field, free_endpoint, Process, FENCE};
use crate::session::{self, SessionCounts, SparseStation};
use crate::stats::{median, quantile};
use anyhow::{bail, Context, Result};
use geomag::node::calibrate::{self, CalibrateConfig};
use geomag::node::record::{self, RecordConfig};
use geomag::node::replay::{self, ReplayConfig};
use geomag::recording::{McapFile, Recorded};
use geomag_bus::{Overflow, Publishers, RawPublishers, Retention};
use geomag_calibration::feed::Record;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_formats::iaga2002::IagaFile;
use geomag_messages::time::NANOS_PER_SECOND;
use geomag_messages::{codec, AbsoluteSpot, AnyMessage, CorrectedBatch, Message, VariometerBatch};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;

/// Sizes of one run.
#[derive(Debug, Clone)]
pub struct Sizes {
    /// Days of 1 Hz data replayed for the throughput figures.
    pub replay_days: f64,
    /// Samples per message in that replay.
    pub batch: usize,
    /// Days replayed with one sample per message (the live case).
    pub live_days: f64,
    /// Messages of the one-station latency figure.
    pub latency_messages: usize,
    /// Spacing of those messages (isolated, as at 1 Hz, however many are sent).
    pub latency_spacing: Duration,
    /// Stations of the many-station latency figures.
    pub many_stations: usize,
    /// Ticks (1 sample per station each) of the many-station figures.
    pub many_ticks: usize,
    /// Tick of the many-station figures (1 s: 1 Hz).
    pub tick: Duration,
    /// The memory figures: (stations, window in days); each window is filled and trimmed.
    pub memory: Vec<(usize, u64)>,
    /// Runs of the whole-process `correct` figures (median reported).
    pub correct_runs: usize,
    /// A measurement (`cargo bench`), or a check that every figure works (`cargo test`): a
    /// check prints no met / missed verdict.
    pub measure: bool,
}

impl Sizes {
    /// The sizes of the issue (a `cargo bench` run).
    pub fn bench() -> Sizes {
        Sizes {
            replay_days: 30.0,
            batch: 60,
            live_days: 3.0,
            latency_messages: 2000,
            latency_spacing: Duration::from_millis(10),
            many_stations: 1000,
            many_ticks: 20,
            tick: Duration::from_secs(1),
            memory: vec![(1, 4), (100, 4), (1000, 4), (1000, 2)],
            correct_runs: 5,
            measure: true,
        }
    }

    /// Small sizes: a check that every figure works (`cargo test`), not a measurement.
    pub fn check() -> Sizes {
        Sizes {
            replay_days: 0.2,
            batch: 60,
            live_days: 0.02,
            latency_messages: 30,
            latency_spacing: Duration::from_millis(5),
            many_stations: 5,
            many_ticks: 3,
            tick: Duration::from_millis(100),
            memory: vec![(1, 1), (3, 1)],
            correct_runs: 1,
            measure: false,
        }
    }
}

/// One printed figure.
#[derive(Debug, Clone)]
pub struct Figure {
    /// What was measured.
    pub name: String,
    /// The value with its unit.
    pub value: String,
    /// What it is compared with (measured in the same run unless it says otherwise).
    pub beside: String,
    /// The issue's target.
    pub target: String,
    /// Whether the target is met (None: no target, reported only).
    pub met: Option<bool>,
}

/// Every figure of a run, printed as they come and as a table at the end.
#[derive(Debug, Default)]
pub struct Report {
    /// The figures in order.
    pub figures: Vec<Figure>,
    /// Whether verdicts are printed (a measurement, not a check run).
    pub measure: bool,
    /// The figures that could not complete, with why: the others still run, and the run
    /// ends in an error naming these.
    pub failures: Vec<String>,
}

impl Report {
    fn add(&mut self, name: &str, value: String, beside: String, target: &str, met: Option<bool>) {
        let met = met.filter(|_| self.measure);
        let f = Figure {
            name: name.to_string(),
            value,
            beside,
            target: target.to_string(),
            met,
        };
        println!(
            "{:<58} {:>26}   beside: {}   target: {} {}",
            f.name,
            f.value,
            f.beside,
            f.target,
            verdict(f.met)
        );
        self.figures.push(f);
    }

    /// A figure that could not complete: printed and kept, the run goes on.
    fn failed(&mut self, name: &str, error: &anyhow::Error) {
        println!("{name:<58} FAILED: {error:#}");
        self.figures.push(Figure {
            name: name.to_string(),
            value: "failed".to_string(),
            beside: format!("{error:#}"),
            target: String::new(),
            met: Some(false),
        });
        self.failures.push(format!("{name}: {error:#}"));
    }

    /// The table.
    pub fn table(&self) -> String {
        let mut s = String::from(
            "| figure | value | beside (same run) | target | |\n|---|---|---|---|---|\n",
        );
        for f in &self.figures {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                f.name,
                f.value,
                f.beside,
                f.target,
                verdict(f.met)
            ));
        }
        s
    }
}

fn verdict(met: Option<bool>) -> &'static str {
    match met {
        Some(true) => "met",
        Some(false) => "MISSED",
        None => "",
    }
}

fn rate(count: u64, elapsed: Duration) -> f64 {
    count as f64 / elapsed.as_secs_f64()
}

fn mega(x: f64) -> String {
    format!("{:.3} M", x / 1e6)
}

fn zerr(what: &'static str) -> impl Fn(zenoh::Error) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e}")
}

/// A replayable session on disk and what `geomag replay` reads from it.
pub struct Replayable {
    /// The generated session.
    pub counts: SessionCounts,
    /// The messages in replay order (read back from the recording).
    pub selection: Vec<Recorded>,
    /// Time to read the recording back (s).
    pub read_s: f64,
}

/// Generates a session of `days` with `batch` samples per message, writes it, reads it back.
///
/// # Errors
/// The recording cannot be written or read.
pub fn replayable(dir: &Path, name: &str, days: f64, batch: usize) -> Result<Replayable> {
    let path = dir.join(name);
    let counts = session::write_replay_session(&path, days, batch)?;
    let t0 = Instant::now();
    let selection = replay::selection(&ReplayConfig {
        files: vec![path],
        pace: geomag::node::feeder::Pace::Max,
        start_ns: None,
        end_ns: None,
        keys: Vec::new(),
        looped: false,
        retention: Retention::default(),
        remap: Vec::new(),
    })?;
    let read_s = t0.elapsed().as_secs_f64();
    if selection.len() as u64 != counts.messages() {
        bail!(
            "the recording holds {} messages, {} were written",
            selection.len(),
            counts.messages()
        );
    }
    Ok(Replayable {
        counts,
        selection,
        read_s,
    })
}

/// What an in-process pipeline run did.
pub struct PipelineRun {
    /// Wall time from the first put to the recording finished.
    pub elapsed: Duration,
    /// The calibration node's counters.
    pub node: calibrate::Report,
    /// Messages the recorder wrote.
    pub recorded: u64,
}

/// Replays `selection` as fast as possible into a calibration node and a recorder, all in one
/// process on the embedded bus (as `geomag run --record` does).
///
/// # Errors
/// A node failed.
pub async fn pipeline_in_process(selection: &[Recorded], out: &Path) -> Result<PipelineRun> {
    let session = geomag_bus::open(geomag_bus::args::embedded_config()?).await?;
    let (rec_ready_tx, rec_ready_rx) = tokio::sync::oneshot::channel();
    let (rec_stop_tx, rec_stop_rx) = tokio::sync::oneshot::channel::<()>();
    let config = RecordConfig {
        out: out.to_path_buf(),
        keys: vec!["geomag/**".to_string()],
        overflow: Overflow::Block,
        split_size: None,
        split_duration_ns: None,
        metadata: BTreeMap::new(),
        status_every: None,
        retention: Retention::default(),
    };
    // The recorder runs on a thread and runtime of its own: a subscriber callback that blocks
    // on a full queue blocks the tokio worker it runs on, and a recorder task parked on that
    // same worker (tokio's LIFO slot is not stolen by other workers) would never drain it.
    let recorder = {
        let session = session.clone();
        std::thread::spawn(move || -> Result<record::RecordReport> {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            runtime.block_on(record::run(&session, config, Some(rec_ready_tx), async {
                let _ = rec_stop_rx.await;
            }))
        })
    };
    rec_ready_rx.await.context("the recorder did not start")?;
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let node = {
        let session = session.clone();
        let config = CalibrateConfig {
            overflow: Overflow::Block,
            ..CalibrateConfig::default()
        };
        tokio::spawn(async move {
            calibrate::run(&session, config, Some(ready_tx), async {
                let _ = stop_rx.await;
            })
            .await
        })
    };
    ready_rx
        .await
        .context("the calibration node did not start")?;
    let t0 = Instant::now();
    let mut publishers = RawPublishers::new(&session, Retention::default());
    for m in selection {
        publishers.put(&m.key, &m.schema, m.payload.clone()).await?;
    }
    let _ = stop_tx.send(());
    let node = node.await??;
    let _ = rec_stop_tx.send(());
    let recorded = tokio::task::spawn_blocking(move || recorder.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))??;
    let elapsed = t0.elapsed();
    session.close().await.map_err(zerr("closing"))?;
    Ok(PipelineRun {
        elapsed,
        node,
        recorded: recorded.messages,
    })
}

/// Raw zenoh in one process: the same payloads on the same keys, one subscriber that counts.
///
/// # Errors
/// A declaration or put failed.
pub async fn raw_in_process(selection: &[Recorded]) -> Result<Duration> {
    let session = geomag_bus::open(geomag_bus::args::embedded_config()?).await?;
    let expected = selection.len() as u64;
    let count = Arc::new(AtomicU64::new(0));
    let done = Arc::new(tokio::sync::Notify::new());
    let _subscriber = {
        let (count, done) = (count.clone(), done.clone());
        session
            .declare_subscriber("geomag/**")
            .callback(move |sample| {
                std::hint::black_box(sample.payload().len());
                if count.fetch_add(1, Ordering::Relaxed) + 1 == expected {
                    done.notify_one();
                }
            })
            .await
            .map_err(zerr("raw subscriber"))?
    };
    let publishers = declare_raw_publishers(&session, selection).await?;
    let t0 = Instant::now();
    put_all(&publishers, selection).await?;
    if count.load(Ordering::Relaxed) < expected {
        done.notified().await;
    }
    let elapsed = t0.elapsed();
    session.close().await.map_err(zerr("closing"))?;
    Ok(elapsed)
}

async fn declare_raw_publishers(
    session: &zenoh::Session,
    selection: &[Recorded],
) -> Result<BTreeMap<String, zenoh::pubsub::Publisher<'static>>> {
    let mut publishers = BTreeMap::new();
    for m in selection {
        if !publishers.contains_key(&m.key) {
            let p = session
                .declare_publisher(m.key.clone())
                .congestion_control(CongestionControl::Block)
                .encoding(
                    zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(m.schema.clone()),
                )
                .await
                .map_err(zerr("raw publisher"))?;
            publishers.insert(m.key.clone(), p);
        }
    }
    Ok(publishers)
}

/// Puts every recorded message on its key's publisher, in order.
async fn put_all(
    publishers: &BTreeMap<String, zenoh::pubsub::Publisher<'static>>,
    selection: &[Recorded],
) -> Result<()> {
    for m in selection {
        publishers[&m.key]
            .put(m.payload.clone())
            .await
            .map_err(zerr("put"))?;
    }
    Ok(())
}

/// Waits until each publisher has a subscriber.
async fn wait_all_matching(
    publishers: &BTreeMap<String, zenoh::pubsub::Publisher<'static>>,
) -> Result<()> {
    for p in publishers.values() {
        wait_matching(p).await?;
    }
    Ok(())
}

pub async fn wait_matching(publisher: &zenoh::pubsub::Publisher<'_>) -> Result<()> {
    let matched = geomag_bus::wait_until(Duration::from_secs(10), || async {
        publisher
            .matching_status()
            .await
            .is_ok_and(|s| s.matching())
    })
    .await;
    if !matched {
        bail!("no subscriber matched {} in 10 s", publisher.key_expr());
    }
    // Every subscriber declared before `ready` is known a moment after the first.
    tokio::time::sleep(Duration::from_millis(300)).await;
    Ok(())
}

/// The key expressions the calibration node and the recorder subscribe: a source waits for
/// each by name (the recorder alone matches every key).
const CROSS_PROCESS_SUBSCRIPTIONS: [&str; 3] =
    ["geomag/*/variometer/*", "geomag/*/absolute/*", "geomag/**"];

/// How long the node's corrected field may stop arriving before the figure fails.
const CORRECTED_SILENCE: Duration = Duration::from_secs(60);

/// Replays `selection` from this process through a router into a calibration node and a
/// recorder in processes of their own; ends when the recorder has finished its file after
/// the node's last corrected sample (`expected_corrected`, from the in-process run). Before
/// publishing it waits for the node's and the recorder's subscriptions by name (their
/// liveliness tokens).
///
/// # Errors
/// A process or put failed, a subscription did not appear within 30 s, or the corrected field
/// stopped arriving for [`CORRECTED_SILENCE`]: the error says what each process saw.
pub fn pipeline_across_processes(
    runtime: &tokio::runtime::Runtime,
    router: &str,
    selection: &[Recorded],
    expected_corrected: u64,
    out: &Path,
) -> Result<(Duration, u64, u64)> {
    let mut node = Process::start("calibrate", &[router.to_string()])?;
    let mut recorder = Process::start("record", &[router.to_string(), out.display().to_string()])?;
    let session = runtime.block_on(geomag_bus::open(child::client_of(router).to_config()?))?;
    let corrected = Arc::new(AtomicU64::new(0));
    let done = Arc::new(tokio::sync::Notify::new());
    let elapsed_until_fence = runtime.block_on(async {
        let _subscriber = {
            let (corrected, done) = (corrected.clone(), done.clone());
            session
                .declare_subscriber("geomag/*/corrected/*")
                .callback(move |sample| {
                    let n = codec::decode::<CorrectedBatch>(&sample.payload().to_bytes())
                        .map_or(0, |b| b.samples.len() as u64);
                    if corrected.fetch_add(n, Ordering::Relaxed) + n >= expected_corrected {
                        done.notify_one();
                    }
                })
                .await
                .map_err(zerr("corrected subscriber"))?
        };
        let publishers = declare_raw_publishers(&session, selection).await?;
        geomag_bus::wait_subscribed(
            &session,
            &CROSS_PROCESS_SUBSCRIPTIONS,
            Duration::from_secs(30),
        )
        .await?;
        wait_all_matching(&publishers).await?;
        let fence = session
            .declare_publisher(FENCE)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zerr("fence"))?;
        let t0 = Instant::now();
        put_all(&publishers, selection).await?;
        // Complete, or silent for CORRECTED_SILENCE: the fence stops the children either way.
        let mut last = corrected.load(Ordering::Relaxed);
        let complete = loop {
            if last >= expected_corrected {
                break true;
            }
            let _ = tokio::time::timeout(CORRECTED_SILENCE, done.notified()).await;
            let now = corrected.load(Ordering::Relaxed);
            if now == last {
                break now >= expected_corrected;
            }
            last = now;
        };
        fence
            .put(Vec::<u8>::new())
            .await
            .map_err(zerr("fence put"))?;
        anyhow::Ok((t0, complete))
    })?;
    let (t0, complete) = elapsed_until_fence;
    let recorder_done = recorder.done()?;
    let recorded = field(&recorder_done, "messages").unwrap_or(0);
    let elapsed = t0.elapsed();
    let node_done = node.done()?;
    runtime
        .block_on(async { session.close().await })
        .map_err(zerr("closing"))?;
    if !complete {
        bail!(
            "the corrected field stopped arriving: {} of {expected_corrected} corrected samples received in {:?}, none for {CORRECTED_SILENCE:?}; the node saw {node_done:?}, the recorder {recorder_done:?}",
            corrected.load(Ordering::Relaxed),
            elapsed
        );
    }
    let samples = field(&node_done, "samples").unwrap_or(0);
    Ok((elapsed, samples, recorded))
}

/// Raw zenoh across processes: the same payloads on the same keys through the router to a
/// subscriber process that only counts.
///
/// # Errors
/// A process or put failed.
pub fn raw_across_processes(
    runtime: &tokio::runtime::Runtime,
    router: &str,
    selection: &[Recorded],
) -> Result<Duration> {
    let mut sink = Process::start("sink", &[router.to_string(), selection.len().to_string()])?;
    let session = runtime.block_on(geomag_bus::open(child::client_of(router).to_config()?))?;
    let t0 = runtime.block_on(async {
        let publishers = declare_raw_publishers(&session, selection).await?;
        wait_all_matching(&publishers).await?;
        let t0 = Instant::now();
        put_all(&publishers, selection).await?;
        anyhow::Ok(t0)
    })?;
    let fields = sink.done()?;
    let elapsed = t0.elapsed();
    if field(&fields, "messages") != Some(selection.len() as u64) {
        bail!("the raw sink counted {fields:?}");
    }
    runtime
        .block_on(async { session.close().await })
        .map_err(zerr("closing"))?;
    Ok(elapsed)
}

/// Latencies (s) of the pipeline: variometer publish → corrected sample received, through the
/// router and a calibration node in its own process, `stations` stations, `ticks` samples each
/// at `tick` intervals; `staggered` spreads the stations over the tick, else all publish at
/// once.
///
/// # Errors
/// A process or put failed.
pub fn pipeline_latency(
    runtime: &tokio::runtime::Runtime,
    router: &str,
    stations: usize,
    ticks: usize,
    tick: Duration,
    staggered: bool,
) -> Result<Vec<f64>> {
    let mut node = Process::start("calibrate", &[router.to_string()])?;
    let session = runtime.block_on(geomag_bus::open(child::client_of(router).to_config()?))?;
    let sites: Vec<SparseStation> = (0..stations).map(SparseStation::new).collect();
    // One matrix per station first: one spot, made due 16 min later.
    let live_start: Vec<i64> = sites.iter().map(|s| s.after_fill(1)).collect();
    let base = Instant::now();
    let sent: Arc<Vec<AtomicU64>> = Arc::new(
        (0..stations * (ticks + 1))
            .map(|_| AtomicU64::new(0))
            .collect(),
    );
    let latencies = Arc::new(Mutex::new(Vec::with_capacity(stations * ticks)));
    let warm = Arc::new(AtomicU64::new(0));
    let all_in = Arc::new(tokio::sync::Notify::new());
    let result = runtime.block_on(async {
        let _subscriber = {
            let (sent, latencies, warm, all_in) = (
                sent.clone(),
                latencies.clone(),
                warm.clone(),
                all_in.clone(),
            );
            let live_start = live_start.clone();
            let expected = (stations * ticks) as u64;
            session
                .declare_subscriber("geomag/*/corrected/*")
                .callback(move |sample| {
                    let now = base.elapsed().as_nanos() as u64;
                    let Ok(batch) = codec::decode::<CorrectedBatch>(&sample.payload().to_bytes())
                    else {
                        return;
                    };
                    let Some(index) = batch
                        .station
                        .strip_prefix('S')
                        .and_then(|s| s.parse::<usize>().ok())
                    else {
                        return;
                    };
                    for s in &batch.samples {
                        let Some(start) = live_start.get(index) else {
                            continue;
                        };
                        let k = ((s.t_ns - start) / NANOS_PER_SECOND) as usize;
                        if k > ticks {
                            continue;
                        }
                        if k == 0 {
                            warm.fetch_add(1, Ordering::Relaxed);
                            all_in.notify_one();
                            continue;
                        }
                        let at = sent[index * (ticks + 1) + k].load(Ordering::Relaxed);
                        let mut l = latencies.lock().expect("not poisoned");
                        l.push((now - at) as f64 / 1e9);
                        if l.len() as u64 == expected {
                            all_in.notify_one();
                        }
                    }
                })
                .await
                .map_err(zerr("corrected subscriber"))?
        };
        let _declared = declare_keys(
            &session,
            sites.iter().map(|site| {
                let batch = site.batch(&[]);
                geomag_messages::Topic::Corrected {
                    station: batch.station,
                    sensor: batch.sensor,
                }
            }),
        )
        .await?;
        let mut spots: Publishers<AbsoluteSpot> = Publishers::new(&session, Retention::default())
            .waiting_for_subscriber(Some(Duration::from_secs(10)));
        let mut batches: Publishers<VariometerBatch> =
            Publishers::new(&session, Retention::default())
                .waiting_for_subscriber(Some(Duration::from_secs(10)));
        for site in &sites {
            for record in site.fill(1) {
                match record {
                    Record::Spot(s) => spots.put(&s).await?,
                    Record::Variometer(b) => batches.put(&b).await?,
                    Record::Event(_) => {}
                }
            }
        }
        while warm.load(Ordering::Relaxed) < stations as u64 {
            tokio::time::timeout(Duration::from_secs(30), all_in.notified())
                .await
                .context("no first matrix from the calibration node")?;
        }
        let t0 = tokio::time::Instant::now() + tick;
        for k in 1..=ticks {
            for (i, site) in sites.iter().enumerate() {
                await_turn(t0, tick, k - 1, i, stations, staggered).await;
                let batch = site.batch(&[live_start[i] + k as i64 * NANOS_PER_SECOND]);
                sent[i * (ticks + 1) + k]
                    .store(base.elapsed().as_nanos() as u64, Ordering::Relaxed);
                batches.put(&batch).await?;
            }
        }
        await_latencies(&latencies, stations * ticks, &all_in, "corrected samples").await?;
        put_fence(&session).await?;
        anyhow::Ok(())
    });
    result?;
    node.done()?;
    collected(runtime, session, &latencies)
}

/// Puts the fence: the calibrate and record children stop at it, having received every input
/// published before it.
async fn put_fence(session: &zenoh::Session) -> Result<()> {
    let fence = session
        .declare_publisher(FENCE)
        .await
        .map_err(zerr("fence"))?;
    fence.put(Vec::<u8>::new()).await.map_err(zerr("fence put"))
}

/// Closes the bench's session and hands over the latencies its subscriber collected.
fn collected(
    runtime: &tokio::runtime::Runtime,
    session: zenoh::Session,
    latencies: &Mutex<Vec<f64>>,
) -> Result<Vec<f64>> {
    runtime
        .block_on(async { session.close().await })
        .map_err(zerr("closing"))?;
    let l = latencies.lock().expect("not poisoned").clone();
    Ok(l)
}

/// Sleeps until sender `i`'s turn in tick `k` of the latency figures' schedule (ticks from
/// `t0`): every sender at the tick's start, or, `staggered`, spread evenly over the tick.
async fn await_turn(
    t0: tokio::time::Instant,
    tick: Duration,
    k: usize,
    i: usize,
    senders: usize,
    staggered: bool,
) {
    let due = t0 + tick * k as u32;
    let at = if staggered {
        due + tick.mul_f64(i as f64 / senders as f64)
    } else {
        due
    };
    if at > tokio::time::Instant::now() {
        tokio::time::sleep_until(at).await;
    }
}

/// Waits until `expected` latencies are in, 30 s at most: else an error saying how many of
/// the `what` arrived.
async fn await_latencies(
    latencies: &Mutex<Vec<f64>>,
    expected: usize,
    all_in: &tokio::sync::Notify,
    what: &str,
) -> Result<()> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    while latencies.lock().expect("not poisoned").len() < expected {
        if tokio::time::timeout_at(deadline, all_in.notified())
            .await
            .is_err()
        {
            bail!(
                "{} of {expected} {what} arrived",
                latencies.lock().expect("not poisoned").len()
            );
        }
    }
    Ok(())
}

/// Declares the keys of `topics` to `session`, as a node's inbox declares the keys it receives:
/// through a wildcard subscription, zenoh 1.10 otherwise computes each sample's route again, a
/// walk over every station's keys, and the bench's own subscriber would become the bottleneck
/// (and, behind blocking congestion control, stall the node). Keep the result alive.
async fn declare_keys(
    session: &zenoh::Session,
    topics: impl Iterator<Item = geomag_messages::Topic>,
) -> Result<Vec<zenoh::key_expr::KeyExpr<'static>>> {
    let mut declared = Vec::new();
    for topic in topics {
        declared.push(
            session
                .declare_keyexpr(topic.key())
                .await
                .map_err(zerr("key declaration"))?,
        );
    }
    Ok(declared)
}

/// Raw zenoh one-way latencies (s): round trip through the router to an echo process and
/// back, halved; `senders` payloads of `size` bytes per tick, with the pattern of
/// [`pipeline_latency`].
///
/// # Errors
/// A process or put failed.
pub fn raw_one_way(
    runtime: &tokio::runtime::Runtime,
    router: &str,
    senders: usize,
    ticks: usize,
    tick: Duration,
    staggered: bool,
    size: usize,
) -> Result<Vec<f64>> {
    let echo = Process::start("echo", &[router.to_string()])?;
    let session = runtime.block_on(geomag_bus::open(child::client_of(router).to_config()?))?;
    let base = Instant::now();
    let sent: Arc<Vec<AtomicU64>> =
        Arc::new((0..senders * ticks).map(|_| AtomicU64::new(0)).collect());
    let latencies = Arc::new(Mutex::new(Vec::with_capacity(senders * ticks)));
    let all_in = Arc::new(tokio::sync::Notify::new());
    let result = runtime.block_on(async {
        let _subscriber = {
            let (sent, latencies, all_in) = (sent.clone(), latencies.clone(), all_in.clone());
            let expected = senders * ticks;
            session
                .declare_subscriber("bench/pong")
                .callback(move |sample| {
                    let now = base.elapsed().as_nanos() as u64;
                    let bytes = sample.payload().to_bytes();
                    let Some(id) = bytes
                        .get(..8)
                        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
                    else {
                        return;
                    };
                    let Some(at) = sent.get(id as usize) else {
                        return;
                    };
                    let mut l = latencies.lock().expect("not poisoned");
                    l.push((now - at.load(Ordering::Relaxed)) as f64 / 2e9);
                    if l.len() == expected {
                        all_in.notify_one();
                    }
                })
                .await
                .map_err(zerr("pong subscriber"))?
        };
        let ping = session
            .declare_publisher("bench/ping")
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zerr("ping publisher"))?;
        wait_matching(&ping).await?;
        // The echo's publisher must be known here too: one warm-up round trip.
        let mut payload = vec![0u8; size.max(8)];
        let t0 = tokio::time::Instant::now() + tick;
        for k in 0..ticks {
            for i in 0..senders {
                await_turn(t0, tick, k, i, senders, staggered).await;
                let id = k * senders + i;
                payload[..8].copy_from_slice(&(id as u64).to_le_bytes());
                sent[id].store(base.elapsed().as_nanos() as u64, Ordering::Relaxed);
                ping.put(payload.clone()).await.map_err(zerr("ping"))?;
            }
        }
        await_latencies(&latencies, senders * ticks, &all_in, "pongs").await?;
        anyhow::Ok(())
    });
    result?;
    echo.stop()?;
    collected(runtime, session, &latencies)
}

/// Peak and base resident memory (kB) of a calibration node process with a window of
/// `window_days` serving `stations` stations whose windows were filled (and trimmed) with
/// spots, and the number of matrices fitted.
///
/// The feed keeps at most about one and a half rounds of spots (one per station) ahead of the
/// matrices received. Left unbounded it outran the node (one fit per spot, ≈ 0.5 ms in a
/// full window) by seconds of work: the router's socket to the node held ~4 MB (≈ 13 000
/// messages), so a put from the router with blocking congestion control waited longer than
/// zenoh's `wait_before_close` (5 s) and zenoh closed the node's transport, losing what was
/// queued on it (the node reconnected and sat idle; seen as new client ports on the router).
///
/// # Errors
/// A process or put failed, or the node stopped fitting.
pub fn node_memory(
    runtime: &tokio::runtime::Runtime,
    router: &str,
    stations: usize,
    window_days: u64,
) -> Result<(u64, u64, u64)> {
    let spots = session::full_window_spots(window_days);
    let mut node = Process::start("calibrate", &[router.to_string(), window_days.to_string()])?;
    let session = runtime.block_on(geomag_bus::open(child::client_of(router).to_config()?))?;
    let sites: Vec<SparseStation> = (0..stations).map(SparseStation::new).collect();
    let matrices = Arc::new(AtomicU64::new(0));
    let done = Arc::new(tokio::sync::Notify::new());
    let expected = stations as u64 * spots;
    runtime.block_on(async {
        let _declared = declare_keys(
            &session,
            sites.iter().map(|site| {
                let batch = site.batch(&[]);
                geomag_messages::Topic::Calibration {
                    station: batch.station,
                    sensor: batch.sensor,
                    stream: geomag_messages::keys::CalibrationStream::Matrix,
                }
            }),
        )
        .await?;
        let _subscriber = {
            let (matrices, done) = (matrices.clone(), done.clone());
            session
                .declare_subscriber("geomag/*/calibration/*/matrix")
                .callback(move |_| {
                    if matrices.fetch_add(1, Ordering::Relaxed) + 1 == expected {
                        done.notify_one();
                    }
                })
                .await
                .map_err(zerr("matrix subscriber"))?
        };
        let mut spot_pubs: Publishers<AbsoluteSpot> =
            Publishers::new(&session, Retention::default())
                .waiting_for_subscriber(Some(Duration::from_secs(10)));
        let mut batch_pubs: Publishers<VariometerBatch> =
            Publishers::new(&session, Retention::default())
                .waiting_for_subscriber(Some(Duration::from_secs(10)));
        // Data-time order across stations, generated as it is published. Round k makes the
        // spots of round k − 1 due; at most `credit` spots (about one and a half rounds) wait
        // for their matrix. The slack also covers matrices lost right after the node declares
        // a station's publisher (see below); should the count still stop moving, the feed goes
        // on after 10 s and the node's own count decides.
        let credit = 3 * stations as u64 / 2 + 256;
        // Matrices that never came back (given up after 10 s), not awaited again.
        let mut missing = 0;
        for k in 0..spots {
            let target = (k * stations as u64).saturating_sub(credit + missing);
            let (mut seen, mut since) = (matrices.load(Ordering::Relaxed), Instant::now());
            while seen < target {
                tokio::time::sleep(Duration::from_millis(1)).await;
                let now = matrices.load(Ordering::Relaxed);
                if now > seen {
                    (seen, since) = (now, Instant::now());
                } else if since.elapsed() > Duration::from_secs(10) {
                    println!("  note: {seen} matrices received, {target} awaited before round {k}; feeding on");
                    missing += target - seen;
                    break;
                }
            }
            for site in &sites {
                spot_pubs.put(&site.spot(k)).await?;
                batch_pubs.put(&site.around_spot(k)).await?;
            }
        }
        for site in &sites {
            batch_pubs
                .put(&site.batch(&[site.after_fill(spots)]))
                .await?;
        }
        // Wait for the node to finish: every matrix seen, or none for 5 s (a put right after
        // a publisher's declaration can be lost before the router's interest reply; the
        // node's own count, in its `done` line, is the one checked).
        let mut seen = matrices.load(Ordering::Relaxed);
        while seen < expected {
            let _ = tokio::time::timeout(Duration::from_secs(5), done.notified()).await;
            let now = matrices.load(Ordering::Relaxed);
            if now == seen {
                break;
            }
            seen = now;
        }
        put_fence(&session).await?;
        anyhow::Ok(())
    })?;
    let fields = node.done()?;
    // Waits for the exit: a profiler wrapping the node writes its report then.
    node.stop()?;
    runtime
        .block_on(async { session.close().await })
        .map_err(zerr("closing"))?;
    let m = field(&fields, "matrices").unwrap_or(0);
    if m != expected {
        bail!("the node fitted {m} matrices, {expected} expected");
    }
    let received = matrices.load(Ordering::Relaxed);
    if received != m {
        println!("  note: {received} of the node's {m} matrices reached the bench process");
    }
    Ok((
        field(&fields, "base_kb").unwrap_or(0),
        field(&fields, "peak_kb").unwrap_or(0),
        m,
    ))
}

/// The memory figures' (stations, window in days): `GEOMAG_BENCH_MEMORY` (e.g. `100x4,1000x2`)
/// or the sizes'.
fn memory_sizes(sizes: &Sizes) -> Result<Vec<(usize, u64)>> {
    let Ok(list) = std::env::var("GEOMAG_BENCH_MEMORY") else {
        return Ok(sizes.memory.clone());
    };
    list.split(',')
        .map(|item| {
            let (n, days) = item
                .split_once('x')
                .with_context(|| format!("GEOMAG_BENCH_MEMORY: {item:?} is not STATIONSxDAYS"))?;
            Ok((
                n.trim().parse().context("GEOMAG_BENCH_MEMORY: stations")?,
                days.trim().parse().context("GEOMAG_BENCH_MEMORY: days")?,
            ))
        })
        .collect()
}

/// Where the pipeline's time goes: each stage of the in-process replay run alone on one
/// thread over the same session (ns per variometer sample).
#[derive(Debug, Clone, Copy)]
pub struct Stages {
    /// Decoding the input payloads.
    pub decode: f64,
    /// The calibration state machine (pairing, fits, correction).
    pub calibrate: f64,
    /// Encoding the node's outputs.
    pub encode: f64,
    /// The recorder's work for inputs and outputs: reading the log time (checking the
    /// payload), MCAP write with zstd chunks.
    pub record: f64,
}

/// Measures [`Stages`] over `selection`.
///
/// # Errors
/// A payload does not decode, or the MCAP file cannot be written.
pub fn stages(selection: &[Recorded], samples: u64, scratch: &Path) -> Result<Stages> {
    let per = |d: Duration| d.as_nanos() as f64 / samples as f64;
    let t = Instant::now();
    let mut decoded = Vec::with_capacity(selection.len());
    for m in selection {
        decoded.push(AnyMessage::decode(&m.schema, &m.payload)?);
    }
    let decode = per(t.elapsed());
    let t = Instant::now();
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut outputs = Vec::new();
    for m in decoded {
        match m {
            AnyMessage::VariometerBatch(b) => node.on_variometer(b, &mut outputs),
            AnyMessage::AbsoluteSpot(s) => node.on_spot(s, &mut outputs),
            _ => {}
        }
    }
    let calibrate = per(t.elapsed());
    let t = Instant::now();
    let mut encoded: Vec<(String, String, Vec<u8>)> = Vec::with_capacity(outputs.len());
    for o in &outputs {
        encoded.push(match o {
            Output::Matrix(m) => (
                m.topic().key(),
                geomag_messages::CalibrationMatrix::schema(),
                codec::encode(m)?,
            ),
            Output::Baseline(m) => (
                m.topic().key(),
                geomag_messages::BaselinePoint::schema(),
                codec::encode(m)?,
            ),
            Output::Diagnostic(m) => (
                m.topic().key(),
                geomag_messages::Diagnostic::schema(),
                codec::encode(m)?,
            ),
            Output::Corrected(m) => (m.topic().key(), CorrectedBatch::schema(), codec::encode(m)?),
            Output::Minute(m) => (o.topic().key(), CorrectedBatch::schema(), codec::encode(m)?),
            Output::Alert(m) => (
                m.topic().key(),
                geomag_messages::Alert::schema(),
                codec::encode(m)?,
            ),
        });
    }
    let encode = per(t.elapsed());
    let t = Instant::now();
    let mut file = McapFile::create(&scratch.join("stages.mcap"), &BTreeMap::new())?;
    let all = selection
        .iter()
        .map(|m| (m.key.as_str(), m.schema.as_str(), m.payload.as_slice()))
        .chain(
            encoded
                .iter()
                .map(|(k, s, p)| (k.as_str(), s.as_str(), p.as_slice())),
        );
    for (key, schema, payload) in all {
        let log_time_ns = AnyMessage::log_time_of(schema, payload)?;
        file.write(key, schema, log_time_ns, 0, payload)?;
    }
    file.finish()?;
    let record = per(t.elapsed());
    Ok(Stages {
        decode,
        calibrate,
        encode,
        record,
    })
}

fn correct_inputs(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let day = crate::shared_data("magpy/example5.sec");
    let calibration = dir.join("calibration.json");
    std::fs::write(
        &calibration,
        r#"{"matrix": [[1.0021, 0.0132, -0.0051], [-0.0127, 0.9984, 0.0023], [0.0049, -0.0018, 1.0012]], "offset": [12.5, -3.25, 7.75]}"#,
    )?;
    Ok((day, calibration))
}

/// Wall times (s) of whole `geomag correct` processes on the 1 Hz day, the median of `runs`:
/// (this executable running the command's function, the `geomag` binary when built beside).
///
/// # Errors
/// A run failed.
pub fn correct_whole_process(dir: &Path, runs: usize) -> Result<(f64, Option<f64>)> {
    let (day, calibration) = correct_inputs(dir)?;
    let args = |out: &str| {
        vec![
            "--variometer".to_string(),
            day.display().to_string(),
            "--calibration".to_string(),
            calibration.display().to_string(),
            "--out".to_string(),
            dir.join(out).display().to_string(),
        ]
    };
    let mut ours = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let mut p = Process::start("correct", &args("ours"))?;
        let fields = p.done()?;
        p.stop()?;
        ours.push(t.elapsed().as_secs_f64());
        // The day's corrected 1-s file and its one-minute values.
        if field(&fields, "files") != Some(2) {
            bail!("geomag correct wrote {fields:?}");
        }
    }
    let binary = std::env::current_exe()?
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("geomag"))
        .filter(|p| p.is_file());
    let binary_time = match binary {
        Some(bin) => {
            let mut times = Vec::new();
            for _ in 0..runs {
                let t = Instant::now();
                let status = std::process::Command::new(&bin)
                    .arg("correct")
                    .args(args("binary"))
                    .stdout(std::process::Stdio::null())
                    .status()?;
                times.push(t.elapsed().as_secs_f64());
                if !status.success() {
                    bail!("{} correct failed: {status}", bin.display());
                }
            }
            Some(median(&times))
        }
        None => None,
    };
    Ok((median(&ours), binary_time))
}

/// The numpy the bench installs when python3 lacks it, as `.ci/run` installs its packages.
const NUMPY: &str = "numpy==2.4.6";

/// Makes sure python3 imports numpy, installing [`NUMPY`] with pip when it does not; why not
/// when it cannot.
fn ensure_numpy() -> std::result::Result<(), String> {
    let importable = || {
        std::process::Command::new("python3")
            .args(["-c", "import numpy"])
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if importable() {
        return Ok(());
    }
    println!("numpy missing: installing {NUMPY} with pip");
    let install = std::process::Command::new("python3")
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            NUMPY,
        ])
        .output()
        .map_err(|e| format!("python3 does not run: {e}"))?;
    if install.status.success() && importable() {
        Ok(())
    } else {
        Err(format!(
            "pip could not install {NUMPY}: {}",
            String::from_utf8_lossy(&install.stderr).trim()
        ))
    }
}

/// The committed minimal numpy script doing the same job, whole process, median of `runs` (s);
/// `Err` saying why when numpy cannot be installed ([`ensure_numpy`]).
///
/// # Errors
/// The script ran and failed.
pub fn numpy_whole_process(dir: &Path, runs: usize) -> Result<std::result::Result<f64, String>> {
    if let Err(why) = ensure_numpy() {
        return Ok(Err(why));
    }
    let (day, calibration) = correct_inputs(dir)?;
    let script = PathBuf::from(format!(
        "{}/scripts/correct_numpy.py",
        env!("CARGO_MANIFEST_DIR")
    ));
    let mut times = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let status = std::process::Command::new("python3")
            .arg(&script)
            .arg(&day)
            .arg(&calibration)
            .arg(dir.join("numpy.sec"))
            .status()?;
        times.push(t.elapsed().as_secs_f64());
        if !status.success() {
            bail!("{} failed: {status}", script.display());
        }
    }
    Ok(Ok(median(&times)))
}

/// Median time (s) to parse the 1 Hz IAGA-2002 day already in memory, over `runs`.
///
/// # Errors
/// The file cannot be read or parsed.
pub fn iaga_parse(runs: usize) -> Result<(f64, usize)> {
    let path = crate::shared_data("magpy/example5.sec");
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    let mut times = Vec::new();
    let mut rows = 0;
    for _ in 0..runs {
        let t = Instant::now();
        let file =
            IagaFile::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        times.push(t.elapsed().as_secs_f64());
        rows = file.times_ns.len();
    }
    Ok((median(&times), rows))
}

fn us(x: f64) -> String {
    format!("{:.0} µs", x * 1e6)
}

/// Runs every figure at `sizes` and prints them.
///
/// # Errors
/// A measurement failed.
pub fn run(sizes: &Sizes) -> Result<Report> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(4)
        .enable_all()
        .build()?;
    let dir = tempfile::tempdir()?;
    let mut report = Report {
        measure: sizes.measure,
        ..Report::default()
    };
    println!("geomag pipeline figures ({sizes:?})");

    let only = std::env::var("GEOMAG_BENCH_ONLY").unwrap_or_default();
    let wanted = |section: &str| only.is_empty() || only.split(',').any(|s| s == section);

    // 1. IAGA-2002 and the correct job.
    if wanted("correct") {
        let (parse_s, rows) = iaga_parse(if sizes.correct_runs > 1 { 11 } else { 1 })?;
        report.add(
            &format!("IAGA-2002 parse of a 1 Hz day ({rows} rows, median)"),
            format!("{:.1} ms", parse_s * 1e3),
            "-".to_string(),
            "≤ 50 ms",
            Some(parse_s <= 0.050),
        );
        let (ours_s, binary_s) = correct_whole_process(dir.path(), sizes.correct_runs)?;
        let numpy_s = numpy_whole_process(dir.path(), sizes.correct_runs)?;
        const MAGPY_S: f64 = 5.98;
        let whole = binary_s.unwrap_or(ours_s);
        report.add(
            &format!(
                "geomag correct, 1 Hz day, whole process ({}, median of {})",
                if binary_s.is_some() {
                    "geomag binary"
                } else {
                    "bench process running the command"
                },
                sizes.correct_runs
            ),
            format!("{:.3} s", whole),
            format!(
                "MagPy 2.0.2 {MAGPY_S} s (quoted: measured on a 2-core machine of this kind, not in this run): {:.0}×",
                MAGPY_S / whole
            ),
            "≥ 20× MagPy",
            Some(MAGPY_S / whole >= 20.0),
        );
        let name = "geomag correct vs the minimal numpy script (whole process)";
        match numpy_s {
            Ok(n) => report.add(
                name,
                format!("{:.1}×", n / whole),
                format!("numpy script {:.3} s, measured", n),
                "≥ 10×",
                Some(n / whole >= 10.0),
            ),
            Err(why) => report.add(name, "not measured".to_string(), why, "≥ 10×", None),
        }
    }

    let router_ep = free_endpoint()?;
    let router = Process::start("router", std::slice::from_ref(&router_ep))?;

    // 2. Replay throughput.
    if wanted("replay") {
        let replay = replayable(dir.path(), "replay.mcap", sizes.replay_days, sizes.batch)?;
        let samples = replay.counts.samples;
        println!(
        "session: {} days at 1 Hz, {} samples in {} batches of {} + {} spots, {:.1} MB of payload; read back in {:.2} s",
        sizes.replay_days,
        samples,
        replay.counts.batches,
        sizes.batch,
        replay.counts.spots,
        replay.counts.bytes as f64 / 1e6,
        replay.read_s
    );
        let inproc = runtime.block_on(pipeline_in_process(
            &replay.selection,
            &dir.path().join("inproc.mcap"),
        ))?;
        if inproc.node.stats.samples != samples {
            bail!(
                "the node took {} of {samples} samples",
                inproc.node.stats.samples
            );
        }
        let raw_inproc = runtime.block_on(raw_in_process(&replay.selection))?;
        let pipe_rate = rate(samples, inproc.elapsed);
        let raw_rate = rate(samples, raw_inproc);
        report.add(
            &format!(
                "replay, in one process, {} samples/message (calibration + recorder)",
                sizes.batch
            ),
            format!("{} samples/s", mega(pipe_rate)),
            format!(
                "raw zenoh in-process {} samples/s ({:.0} %)",
                mega(raw_rate),
                100.0 * pipe_rate / raw_rate
            ),
            "≥ 2 M samples/s",
            Some(pipe_rate >= 2e6),
        );
        let stages = stages(&replay.selection, samples, dir.path())?;
        let total = stages.decode + stages.calibrate + stages.encode + stages.record;
        println!(
        "  where the time goes, one thread, per sample: decode {:.0} ns, calibration state machine {:.0} ns, encode outputs {:.0} ns, recorder (log time + MCAP/zstd) {:.0} ns; sum {:.0} ns = {} samples/s on one core; pipeline wall {:.0} ns/sample",
        stages.decode,
        stages.calibrate,
        stages.encode,
        stages.record,
        total,
        mega(1e9 / total),
        inproc.elapsed.as_nanos() as f64 / samples as f64
    );

        let name = format!(
            "replay, across processes via a router, {} samples/message",
            sizes.batch
        );
        let cross = pipeline_across_processes(
            &runtime,
            &router_ep,
            &replay.selection,
            inproc.node.stats.corrected,
            &dir.path().join("cross.mcap"),
        )
        .and_then(|(cross, cross_samples, cross_recorded)| {
            if cross_samples != samples {
                bail!("the node process took {cross_samples} of {samples} samples");
            }
            let raw_cross = raw_across_processes(&runtime, &router_ep, &replay.selection)?;
            Ok((cross, cross_recorded, raw_cross))
        });
        match cross {
            Ok((cross, cross_recorded, raw_cross)) => {
                let cross_rate = rate(samples, cross);
                let raw_cross_rate = rate(samples, raw_cross);
                report.add(
                    &name,
                    format!("{} samples/s", mega(cross_rate)),
                    format!(
                        "raw zenoh via the router {} samples/s ({:.0} %)",
                        mega(raw_cross_rate),
                        100.0 * cross_rate / raw_cross_rate
                    ),
                    "≥ 1 M samples/s",
                    Some(cross_rate >= 1e6),
                );
                println!(
                    "  recorded: {} messages in one process, {} across processes (inputs + outputs)",
                    inproc.recorded, cross_recorded
                );
            }
            Err(e) => report.failed(&name, &e),
        }

        // The live case: one sample per message.
        let live = replayable(dir.path(), "live.mcap", sizes.live_days, 1)?;
        let live_msgs = live.counts.messages();
        let live_in = runtime.block_on(pipeline_in_process(
            &live.selection,
            &dir.path().join("live-in.mcap"),
        ))?;
        let live_raw_in = runtime.block_on(raw_in_process(&live.selection))?;
        let (a, b) = (
            rate(live_msgs, live_in.elapsed),
            rate(live_msgs, live_raw_in),
        );
        report.add(
            &format!(
                "live case, 1 sample/message, in one process ({} messages)",
                live_msgs
            ),
            format!("{} messages/s", mega(a)),
            format!(
                "raw zenoh in-process {} messages/s ({:.0} %)",
                mega(b),
                100.0 * a / b
            ),
            "≥ 50 % of raw",
            Some(a >= 0.5 * b),
        );
        let name = "live case, 1 sample/message, across processes via a router";
        let live_cross = pipeline_across_processes(
            &runtime,
            &router_ep,
            &live.selection,
            live_in.node.stats.corrected,
            &dir.path().join("live-cross.mcap"),
        )
        .and_then(|(live_cross, _, _)| {
            let live_raw_cross = raw_across_processes(&runtime, &router_ep, &live.selection)?;
            Ok((live_cross, live_raw_cross))
        });
        match live_cross {
            Ok((live_cross, live_raw_cross)) => {
                let (a, b) = (rate(live_msgs, live_cross), rate(live_msgs, live_raw_cross));
                report.add(
                    name,
                    format!("{} messages/s", mega(a)),
                    format!(
                        "raw zenoh via the router {} messages/s ({:.0} %)",
                        mega(b),
                        100.0 * a / b
                    ),
                    "≥ 50 % of raw",
                    Some(a >= 0.5 * b),
                );
            }
            Err(e) => report.failed(name, &e),
        }
        drop(live);
    }

    // 3. Latency.
    if wanted("latency") {
        let one_size =
            codec::encode(&SparseStation::new(0).batch(&[session::SPARSE_START_NS]))?.len();
        let raw1 = raw_one_way(
            &runtime,
            &router_ep,
            1,
            sizes.latency_messages,
            sizes.latency_spacing,
            false,
            one_size,
        )?;
        let l1 = pipeline_latency(
            &runtime,
            &router_ep,
            1,
            sizes.latency_messages,
            sizes.latency_spacing,
            false,
        )?;
        let (p50, p99) = (quantile(&l1, 0.5), quantile(&l1, 0.99));
        let (r50, r99) = (quantile(&raw1, 0.5), quantile(&raw1, 0.99));
        report.add(
            &format!(
                "latency, 1 station, publish → corrected received, p50 / p99 ({} samples)",
                l1.len()
            ),
            format!("{} / {}", us(p50), us(p99)),
            format!(
                "raw zenoh one way (RTT/2) p50 {} / p99 {}",
                us(r50),
                us(r99)
            ),
            "p99 ≤ 2 × raw p99 + 100 µs",
            Some(p99 <= 2.0 * r99 + 100e-6),
        );
        for staggered in [false, true] {
            let raw = raw_one_way(
                &runtime,
                &router_ep,
                sizes.many_stations,
                sizes.many_ticks,
                sizes.tick,
                staggered,
                one_size,
            )?;
            let l = pipeline_latency(
                &runtime,
                &router_ep,
                sizes.many_stations,
                sizes.many_ticks,
                sizes.tick,
                staggered,
            )?;
            report.add(
                &format!(
                    "latency, {} stations at 1 Hz {}, p50 / p99 ({} samples)",
                    sizes.many_stations,
                    if staggered {
                        "staggered"
                    } else {
                        "time-aligned"
                    },
                    l.len()
                ),
                format!("{} / {}", us(quantile(&l, 0.5)), us(quantile(&l, 0.99))),
                format!(
                    "raw zenoh one way, same pattern, p50 {} / p99 {}",
                    us(quantile(&raw, 0.5)),
                    us(quantile(&raw, 0.99))
                ),
                "reported",
                None,
            );
        }
    }

    // 4. Memory.
    if wanted("memory") {
        for (n, days) in memory_sizes(sizes)? {
            let spots = session::full_window_spots(days);
            let name = format!(
                "peak RSS, calibration node, {n} station{} × {spots} spots ({days}-day window)",
                if n == 1 { "" } else { "s" }
            );
            let target = if n == 1000 && days == 4 {
                "≤ 200 MB"
            } else {
                "reported"
            };
            let (base, peak, matrices) = match node_memory(&runtime, &router_ep, n, days) {
                Ok(x) => x,
                Err(e) if sizes.measure => {
                    report.add(
                        &name,
                        "not measured".to_string(),
                        format!("{e:#}"),
                        target,
                        None,
                    );
                    continue;
                }
                Err(e) => return Err(e),
            };
            let per = (peak.saturating_sub(base)) as f64 / n as f64;
            report.add(
                &name,
                format!("{:.1} MB", peak as f64 / 1024.0),
                format!(
                    "node at start {:.1} MB; {:.1} kB/station above it; {matrices} matrices fitted",
                    base as f64 / 1024.0,
                    per
                ),
                target,
                (target != "reported").then_some(peak as f64 / 1024.0 <= 200.0),
            );
        }
    }
    router.stop()?;
    println!("\n{}", report.table());
    println!("(value: measured in this run; ceilings beside it measured in this run unless marked quoted)");
    if !report.failures.is_empty() {
        bail!(
            "{} figure(s) could not complete:\n  {}",
            report.failures.len(),
            report.failures.join("\n  ")
        );
    }
    Ok(report)
}
