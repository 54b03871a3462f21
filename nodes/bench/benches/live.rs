//! The live figure: a followed logger's append-to-publish latency (`variometer --follow` on a
//! growing IAGA-2002 file, the real Boulder day's lines appended one by one), beside raw zenoh's
//! one-way latency between the same two sessions measured in the same run.
//!
//! `cargo bench -p geomag-bench --bench live` appends 300 lines 50 ms apart; under
//! `cargo test` it appends 20 (a check that it works, not a measurement).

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
    let bench = std::env::args().any(|a| a == "--bench");
    let lines = if bench { 300 } else { 20 };
    if !bench {
        println!("check run at small sizes (cargo test): the figure works; it measures nothing");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    if let Err(e) = runtime.block_on(run(lines)) {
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
    let matched = geomag_bus::wait_until(Duration::from_secs(10), || async {
        publisher
            .matching_status()
            .await
            .is_ok_and(|s| s.matching())
    })
    .await;
    anyhow::ensure!(matched, "the raw subscriber never matched");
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
            let now = Instant::now();
            let batch: VariometerBatch = codec::decode(&received.payload)?;
            for s in &batch.samples {
                if let Some(at) = written.get(&s.t_ns) {
                    follow_latency.push(ms(now - *at));
                    arrivals += 1;
                }
            }
        }
    }
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while arrivals < data.len() {
        let Ok(Some(received)) = tokio::time::timeout_at(deadline, inbox.recv()).await else {
            break;
        };
        let now = Instant::now();
        let batch: VariometerBatch = codec::decode(&received.payload)?;
        for s in &batch.samples {
            if let Some(at) = written.get(&s.t_ns) {
                follow_latency.push(ms(now - *at));
                arrivals += 1;
            }
        }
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
        "append-to-publish latency, variometer --follow, {} lines {} ms apart: median {:.1} ms, p90 {:.1} ms, max {:.1} ms   beside: raw zenoh one way between the same sessions, median {:.3} ms, p90 {:.3} ms   (the follower polls every 200 ms)",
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
