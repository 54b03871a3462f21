//! Replay throughput: the pipeline and raw zenoh in one process and across processes.

use super::*;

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
        pace: geomag::node::support::feeder::Pace::Max,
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
    let config = RecordConfig::whole(out.to_path_buf(), &["geomag/**"]);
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
            calibrator: crate::calibrator_settings()?,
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
