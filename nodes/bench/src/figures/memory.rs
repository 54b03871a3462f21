//! Memory: a calibration node's resident size with many stations' windows filled.

use super::*;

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
pub(super) fn memory_sizes(sizes: &Sizes) -> Result<Vec<(usize, u64)>> {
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
