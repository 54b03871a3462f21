//! Latencies: variometer publish to corrected sample through a router, beside raw zenoh's
//! one-way latency.

use super::*;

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
pub(super) async fn put_fence(session: &zenoh::Session) -> Result<()> {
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
pub(super) async fn declare_keys(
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
