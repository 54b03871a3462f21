//! The live figures: a followed logger's append-to-publish latency (`variometer --follow` on a
//! growing IAGA-2002 file, the real Boulder day's lines appended one by one), beside raw zenoh's
//! one-way latency between the same two sessions measured in the same run; and a standby's
//! takeover: a primary and a `--standby` calibration node as processes at a router, the primary
//! SIGKILLed mid-session, the time to the standby's first corrected batch.
//!
//! `cargo bench -p geomag-bench --bench live` appends 300 lines 50 ms apart and measures 5
//! takeovers; under `cargo test` it appends 20 and measures one (a check that it works, not a
//! measurement).

use anyhow::{Context, Result};
use clap::{Args, FromArgMatches};
use geomag::node::variometer::{self, VariometerConfig, VariometerFlags};
use geomag_bench::stats::{median, quantile};
use geomag_bus::{BusArgs, Inbox, Overflow};
use geomag_messages::{codec, VariometerBatch};
use std::collections::HashMap;
use std::io::Write;
use std::time::{Duration, Instant};

/// Time between two appended lines.
const SPACING: Duration = Duration::from_millis(50);

fn main() {
    // The takeover figure's processes: this executable again, in a role.
    if geomag_bench::child::run_role_from_env() {
        return;
    }
    let bench = std::env::args().any(|a| a == "--bench");
    let (lines, takeovers) = if bench { (300, 5) } else { (20, 1) };
    if !bench {
        println!("check run at small sizes (cargo test): the figure works; it measures nothing");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    let figures = async {
        run(lines).await?;
        takeover(takeovers).await
    };
    if let Err(e) = runtime.block_on(figures) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A duration in milliseconds.
fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

async fn run(lines: usize) -> Result<()> {
    let day = std::fs::read_to_string(geomag_bench::shared_data("usgs/BOU20200101vsec.sec"))
        .context("the Boulder 1-s day")?;
    let header_end = day
        .find("DATE ")
        .and_then(|i| day[i..].find('\n').map(|j| i + j + 1))
        .context("a column header")?;
    let data: Vec<&str> = day[header_end..].lines().take(lines).collect();
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("bou20200101vsec.sec");
    std::fs::write(&path, &day[..header_end])?;

    let port = port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let node_session =
        geomag_bus::open(BusArgs::peer(std::slice::from_ref(&endpoint), &[]).to_config()?).await?;
    let probe_session = geomag_bus::open(BusArgs::peer(&[], &[endpoint]).to_config()?).await?;
    let inbox = Inbox::subscribe(
        &probe_session,
        &["geomag/*/variometer/*".to_string()],
        4096,
        Overflow::Block,
    )
    .await?;
    let raw = probe_session
        .declare_subscriber("bench/raw")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let args = [
        "--source".to_string(),
        format!("iaga2002:{}", path.display()),
        "--follow".to_string(),
        "--status-every".to_string(),
        "off".to_string(),
    ];
    let command =
        VariometerFlags::augment_args(clap::Command::new("variometer").no_binary_name(true));
    let flags = VariometerFlags::from_arg_matches(&command.try_get_matches_from(args)?)?;
    let config = VariometerConfig::try_from(&flags)?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let follower = {
        let session = node_session.clone();
        tokio::spawn(async move {
            variometer::run(&session, config, None, async {
                let _ = stop_rx.await;
            })
            .await
        })
    };

    // The logger: a line every 50 ms; the instant each was written, by its sample time.
    let mut written: HashMap<i64, Instant> = HashMap::new();
    let mut file = std::fs::OpenOptions::new().append(true).open(&path)?;
    let mut follow_latency = Vec::new();
    let publisher = node_session
        .declare_publisher("bench/raw")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    geomag_bench::figures::wait_matching(&publisher).await?;
    let mut raw_latency = Vec::new();
    let mut arrivals = 0;
    for line in &data {
        let t_ns =
            geomag_messages::time::parse_iso(&format!("{}Z", line[..23].replacen(' ', "T", 1)))?;
        file.write_all(format!("{line}\n").as_bytes())?;
        file.flush()?;
        written.insert(t_ns, Instant::now());
        // Raw zenoh between the same sessions: one put, its arrival.
        let sent = Instant::now();
        publisher
            .put(vec![0u8; 64])
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Ok(Ok(_)) = tokio::time::timeout(SPACING, raw.recv_async()).await {
            raw_latency.push(ms(sent.elapsed()));
        }
        let deadline = tokio::time::Instant::now() + SPACING;
        while let Ok(Some(received)) = tokio::time::timeout_at(deadline, inbox.recv()).await {
            arrivals += arrived(&received.payload, &written, &mut follow_latency)?;
        }
    }
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while arrivals < data.len() {
        let Ok(Some(received)) = tokio::time::timeout_at(deadline, inbox.recv()).await else {
            break;
        };
        arrivals += arrived(&received.payload, &written, &mut follow_latency)?;
    }
    let _ = stop_tx.send(());
    follower.await??;
    anyhow::ensure!(
        arrivals == data.len(),
        "{arrivals} of {} lines arrived",
        data.len()
    );
    let max = follow_latency.iter().copied().fold(f64::NAN, f64::max);
    println!(
        "append-to-publish latency, variometer --follow, {} lines {} ms apart: median {:.1} ms, p90 {:.1} ms, max {:.1} ms   beside: raw zenoh one way between the same sessions, median {:.3} ms, p90 {:.3} ms   (the follower wakes on the file's write notifications, polling every 200 ms besides)",
        data.len(),
        SPACING.as_millis(),
        median(&follow_latency),
        quantile(&follow_latency, 0.9),
        max,
        median(&raw_latency),
        quantile(&raw_latency, 0.9),
    );
    let _ = probe_session.close().await;
    let _ = node_session.close().await;
    Ok(())
}

/// A batch arrived now: the latency of each of its lines from the instant it was written (in
/// ms, to `latencies`); how many lines it held.
fn arrived(
    payload: &[u8],
    written: &HashMap<i64, Instant>,
    latencies: &mut Vec<f64>,
) -> Result<usize> {
    let now = Instant::now();
    let batch: VariometerBatch = codec::decode(payload)?;
    let mut lines = 0;
    for s in &batch.samples {
        if let Some(at) = written.get(&s.t_ns) {
            latencies.push(ms(now - *at));
            lines += 1;
        }
    }
    Ok(lines)
}

/// The session ids the takeover figure gives its nodes (zenoh ids are hex).
const PRIMARY_ZID: &str = "a1a1a1a1";
const STANDBY_ZID: &str = "b2b2b2b2";

/// `runs` takeovers: each a router, a primary and a standby at it, a simulated day fed at
/// 8 640× (10 s), the primary SIGKILLed after 5 s; the time from the kill to the standby's
/// first corrected batch.
async fn takeover(runs: usize) -> Result<()> {
    use geomag::node::support::feeder::{self, Pace};
    use geomag_bench::child::{client_of, Process};
    use std::sync::{Arc, Mutex};
    let mut times = Vec::new();
    for run in 0..runs {
        let endpoint = format!("tcp/127.0.0.1:{}", port()?);
        let start = |role: &str, args: Vec<String>| {
            tokio::task::block_in_place(|| Process::start(role, &args))
        };
        let _router = start("router", vec![endpoint.clone()])?;
        let node = |zid: &str, standby: bool| {
            let mut args = vec![endpoint.clone(), "4".to_string(), zid.to_string()];
            if standby {
                args.push("standby".to_string());
            }
            start("calibrate", args)
        };
        let primary = node(PRIMARY_ZID, false)?;
        let _standby = node(STANDBY_ZID, true)?;
        let session = geomag_bus::open(client_of(&endpoint).to_config()?).await?;
        let first: Arc<Mutex<Option<Instant>>> = Arc::default();
        let seen = first.clone();
        let _watch = session
            .declare_subscriber("geomag/*/corrected/*")
            .callback(move |sample| {
                let from = sample
                    .source_info()
                    .map(|i| i.source_id().zid().to_string());
                if from.as_deref() == Some(STANDBY_ZID) {
                    if let Ok(mut first) = seen.lock() {
                        first.get_or_insert_with(Instant::now);
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut scenario = geomag_calibration::simulate::Scenario::paper_case(70 + run as u64);
        scenario.duration_ns = geomag_messages::time::NANOS_PER_DAY;
        let records = scenario.records(60);
        let feed = {
            let session = session.clone();
            tokio::spawn(async move {
                feeder::publish(
                    &session,
                    geomag_bus::Retention::default(),
                    records,
                    Pace::Rate(8640.0),
                    Some(Duration::from_secs(10)),
                    std::future::pending(),
                )
                .await
            })
        };
        tokio::time::sleep(Duration::from_secs(5)).await;
        let killed = Instant::now();
        tokio::task::block_in_place(|| primary.kill())?;
        let deadline = Instant::now() + Duration::from_secs(10);
        let taken = loop {
            if let Some(at) = *first.lock().expect("not poisoned") {
                break at;
            }
            anyhow::ensure!(Instant::now() < deadline, "no output from the standby");
            tokio::time::sleep(Duration::from_millis(1)).await;
        };
        times.push(ms(taken - killed));
        feed.abort();
        let _ = session.close().await;
    }
    println!(
        "takeover, primary SIGKILLed to the standby's first corrected batch, {} runs: median {:.1} ms, max {:.1} ms   (a day fed at 8 640x: a batch every 7 ms)",
        times.len(),
        median(&times),
        times.iter().copied().fold(f64::NAN, f64::max)
    );
    Ok(())
}
