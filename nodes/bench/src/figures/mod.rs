//! The end-to-end figures: each measured beside its ceiling (raw zenoh, in the same run) and
//! the target, and printed as one table.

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
use geomag_calibration::{Calibrator, Output};
use geomag_formats::iaga2002::IagaFile;
use geomag_messages::time::NANOS_PER_SECOND;
use geomag_messages::{codec, AbsoluteSpot, AnyMessage, CorrectedBatch, Message, VariometerBatch};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;

mod day_job;
mod latency;
mod memory;
mod pipeline;
mod stages;

pub use day_job::*;
pub use latency::*;
pub use memory::*;
pub use pipeline::*;
pub use stages::*;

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
    /// The target.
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

    /// A live-case figure: the pipeline's messages/s beside raw zenoh's over the same `path`
    /// (`rate`: the pipeline's, then raw's), met at half of raw.
    fn add_live(&mut self, name: &str, (rate, raw): (f64, f64), path: &str) {
        self.add(
            name,
            format!("{} messages/s", mega(rate)),
            format!(
                "raw zenoh {path} {} messages/s ({:.0} %)",
                mega(raw),
                100.0 * rate / raw
            ),
            "≥ 50 % of raw",
            Some(rate >= 0.5 * raw),
        );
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
    println!(
        "geomag pipeline figures ({sizes:?}), calibration nodes under --estimator {}",
        crate::estimator()?.as_str()
    );

    let only = std::env::var("GEOMAG_BENCH_ONLY").unwrap_or_default();
    let wanted = |section: &str| only.is_empty() || only.split(',').any(|s| s == section);

    if wanted("correct") {
        correct_figures(sizes, dir.path(), &mut report)?;
    }
    let router_ep = free_endpoint()?;
    let router = Process::start("router", std::slice::from_ref(&router_ep))?;
    if wanted("replay") {
        replay_figures(&runtime, &router_ep, sizes, dir.path(), &mut report)?;
    }
    if wanted("latency") {
        latency_figures(&runtime, &router_ep, sizes, &mut report)?;
    }
    if wanted("memory") {
        memory_figures(&runtime, &router_ep, sizes, &mut report)?;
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

/// IAGA-2002 parsing and the correct job, whole process, beside MagPy and the minimal numpy
/// script.
fn correct_figures(sizes: &Sizes, dir: &Path, report: &mut Report) -> Result<()> {
    let (parse_s, rows) = iaga_parse(if sizes.correct_runs > 1 { 11 } else { 1 })?;
    report.add(
        &format!("IAGA-2002 parse of a 1 Hz day ({rows} rows, median)"),
        format!("{:.1} ms", parse_s * 1e3),
        "-".to_string(),
        "≤ 50 ms",
        Some(parse_s <= 0.050),
    );
    let (ours_s, binary_s) = correct_whole_process(dir, sizes.correct_runs)?;
    let numpy_s = numpy_whole_process(dir, sizes.correct_runs)?;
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
    Ok(())
}

/// Replay throughput, in one process and across processes, batched and live, each beside raw
/// zenoh, with the per-stage table.
fn replay_figures(
    runtime: &tokio::runtime::Runtime,
    router_ep: &str,
    sizes: &Sizes,
    dir: &Path,
    report: &mut Report,
) -> Result<()> {
    let replay = replayable(dir, "replay.mcap", sizes.replay_days, sizes.batch)?;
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
        &dir.join("inproc.mcap"),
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
    let stages = stages(&replay.selection, samples, dir)?;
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
        runtime,
        router_ep,
        &replay.selection,
        inproc.node.stats.corrected,
        &dir.join("cross.mcap"),
    )
    .and_then(|(cross, cross_samples, cross_recorded)| {
        if cross_samples != samples {
            bail!("the node process took {cross_samples} of {samples} samples");
        }
        let raw_cross = raw_across_processes(runtime, router_ep, &replay.selection)?;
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
    let live = replayable(dir, "live.mcap", sizes.live_days, 1)?;
    let live_msgs = live.counts.messages();
    let live_in = runtime.block_on(pipeline_in_process(
        &live.selection,
        &dir.join("live-in.mcap"),
    ))?;
    let live_raw_in = runtime.block_on(raw_in_process(&live.selection))?;
    let (a, b) = (
        rate(live_msgs, live_in.elapsed),
        rate(live_msgs, live_raw_in),
    );
    report.add_live(
        &format!(
            "live case, 1 sample/message, in one process ({} messages)",
            live_msgs
        ),
        (a, b),
        "in-process",
    );
    let name = "live case, 1 sample/message, across processes via a router";
    let live_cross = pipeline_across_processes(
        runtime,
        router_ep,
        &live.selection,
        live_in.node.stats.corrected,
        &dir.join("live-cross.mcap"),
    )
    .and_then(|(live_cross, _, _)| {
        let live_raw_cross = raw_across_processes(runtime, router_ep, &live.selection)?;
        Ok((live_cross, live_raw_cross))
    });
    match live_cross {
        Ok((live_cross, live_raw_cross)) => {
            let (a, b) = (rate(live_msgs, live_cross), rate(live_msgs, live_raw_cross));
            report.add_live(name, (a, b), "via the router");
        }
        Err(e) => report.failed(name, &e),
    }
    drop(live);
    Ok(())
}

/// Latency, publish to corrected received, one station and many, beside raw zenoh.
fn latency_figures(
    runtime: &tokio::runtime::Runtime,
    router_ep: &str,
    sizes: &Sizes,
    report: &mut Report,
) -> Result<()> {
    let one_size = codec::encode(&SparseStation::new(0).batch(&[session::SPARSE_START_NS]))?.len();
    let raw1 = raw_one_way(
        runtime,
        router_ep,
        1,
        sizes.latency_messages,
        sizes.latency_spacing,
        false,
        one_size,
    )?;
    let l1 = pipeline_latency(
        runtime,
        router_ep,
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
            runtime,
            router_ep,
            sizes.many_stations,
            sizes.many_ticks,
            sizes.tick,
            staggered,
            one_size,
        )?;
        let l = pipeline_latency(
            runtime,
            router_ep,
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
    Ok(())
}

/// The calibration node's peak memory.
fn memory_figures(
    runtime: &tokio::runtime::Runtime,
    router_ep: &str,
    sizes: &Sizes,
    report: &mut Report,
) -> Result<()> {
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
        let (base, peak, matrices) = match node_memory(runtime, router_ep, n, days) {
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
    Ok(())
}
