//! `geomag record`: the MCAP recorder, every message of the keys it subscribes to.

use super::support::gaps::GapTracker;
use super::{signal, wall_clock_ns, Ready, STATUS_EVERY};
use crate::flag::{Period, Size, Span};
use crate::recording::McapFile;
use anyhow::{bail, Result};
use clap::Args;
use geomag_bus::{BusArgs, Inbox, Overflow, Publishers, Received, Retention};
use geomag_messages::time::format_iso;
use geomag_messages::{Alert, AnyMessage};
use std::collections::BTreeMap;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The recorder closes a chunk at least this often (wall time), so a killed recorder loses
/// little.
pub const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_secs(2);

/// Flags of `geomag record`.
#[derive(Debug, Clone, Args)]
pub struct RecordFlags {
    /// Output file.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// Key expressions to record (repeatable).
    #[arg(long, default_value = "geomag/**")]
    pub keys: Vec<String>,
    /// Start a new file past this size (e.g. 512MiB).
    #[arg(long, value_name = "SIZE")]
    pub split_size: Option<Size>,
    /// Start a new file past this span of data time (e.g. 1d).
    #[arg(long, value_name = "DURATION")]
    pub split_duration: Option<Span>,
    /// What a full queue does: block (back-pressure) or drop (counted).
    #[arg(long, default_value = "drop")]
    pub overflow: Overflow,
    /// Period of the one-line status log (`30s`, `5m`; `off` for none).
    #[arg(long, default_value = STATUS_EVERY, value_name = "DURATION|off")]
    pub status_every: Period,
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

impl TryFrom<&RecordFlags> for RecordConfig {
    type Error = anyhow::Error;
    fn try_from(flags: &RecordFlags) -> Result<Self> {
        if flags.split_size.is_some_and(|s| s.0 == 0) {
            bail!("--split-size must be positive");
        }
        if flags.split_duration.is_some_and(|d| d.ns() == 0) {
            bail!("--split-duration must be positive");
        }
        let mode = if flags.bus.is_embedded() {
            "embedded"
        } else {
            "networked"
        };
        Ok(RecordConfig {
            out: flags.out.clone(),
            keys: flags.keys.clone(),
            overflow: flags.overflow,
            split_size: flags.split_size.map(|s| s.0),
            split_duration_ns: flags.split_duration.map(Span::ns),
            metadata: [("mode".to_string(), mode.to_string())]
                .into_iter()
                .collect(),
            status_every: flags.status_every.0,
            retention: flags.bus.retention(),
        })
    }
}

/// Settings of the recorder.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// Output file (split parts are named `<stem>-<n>.mcap`).
    pub out: PathBuf,
    /// Key expressions recorded.
    pub keys: Vec<String>,
    /// What a full queue does.
    pub overflow: Overflow,
    /// Start a new file past this many payload bytes.
    pub split_size: Option<u64>,
    /// Start a new file past this span of log time.
    pub split_duration_ns: Option<i64>,
    /// Written in the session metadata record (configuration, stations, …).
    pub metadata: BTreeMap<String, String>,
    /// Period of the one-line status log (none: no status line).
    pub status_every: Option<std::time::Duration>,
    /// What the publisher of the recorder's `gap` alerts keeps.
    pub retention: Retention,
}

impl RecordConfig {
    /// Every message under `keys` into `out`, whole (no split), blocking when full, with no
    /// metadata, no status line and the default retention of its alerts: what a job's or a
    /// test's recorder is.
    pub fn whole(out: PathBuf, keys: &[&str]) -> RecordConfig {
        RecordConfig {
            out,
            keys: keys.iter().map(|k| k.to_string()).collect(),
            overflow: Overflow::Block,
            split_size: None,
            split_duration_ns: None,
            metadata: BTreeMap::new(),
            status_every: None,
            retention: Retention::default(),
        }
    }
}

/// What the recorder did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordReport {
    /// Messages written.
    pub messages: u64,
    /// Samples dropped by a full queue (`drop` policy).
    pub dropped: u64,
    /// Payloads not recorded because they did not decode (checked without building the batch
    /// types, see [`AnyMessage::log_time_of`]).
    pub refused: u64,
    /// Losses the bus could not recover, each published as a `gap` alert.
    pub gaps: u64,
    /// Files written.
    pub files: Vec<PathBuf>,
}

fn part_path(out: &Path, part: u32) -> PathBuf {
    if part == 0 {
        return out.to_path_buf();
    }
    let stem = out
        .file_stem()
        .map_or("session".into(), |s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{stem}-{part:03}.mcap"))
}

/// Publishes a loss as a `gap` alert on `geomag/<station>/alert/recorder`; the recorder's own
/// subscription writes it into the recording beside the hole.
async fn report_gap(
    gaps: &mut GapTracker,
    alerts: &mut Publishers<Alert>,
    received: &Received,
    report: &mut RecordReport,
) -> Result<()> {
    if let Some(gap) = gaps.on_received(received) {
        let alert = gap.alert("recorder");
        tracing::warn!(stream = %received.key, "{}", alert.text);
        report.gaps += 1;
        alerts.put(&alert).await?;
    }
    Ok(())
}

/// Starts a recorder on `session` as a task of this process and waits until it has
/// subscribed.
///
/// # Errors
/// The recorder failed before subscribing (its error).
pub async fn start_embedded(
    session: &zenoh::Session,
    config: RecordConfig,
) -> Result<crate::embedded::Embedded<RecordReport>> {
    let session = session.clone();
    crate::embedded::Embedded::start("the recorder", |ready, shutdown| async move {
        run(&session, config, Some(ready), shutdown).await
    })
    .await
}

/// Records until `shutdown`, then drains the queue and finishes the file.
///
/// # Errors
/// A file cannot be written, or a subscription cannot be declared.
pub async fn run(
    session: &zenoh::Session,
    config: RecordConfig,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<RecordReport> {
    let mut inbox = Inbox::subscribe(session, &config.keys, 4096, config.overflow).await?;
    let mut gaps = GapTracker::new();
    let mut alerts: Publishers<Alert> = Publishers::new(session, config.retention);
    let mut metadata = config.metadata.clone();
    metadata.insert(
        "software".into(),
        format!("geomag {}", env!("CARGO_PKG_VERSION")),
    );
    metadata.insert("started".into(), format_iso(wall_clock_ns()));
    metadata.insert("keys".into(), config.keys.join(" "));
    let mut part = 0;
    let mut file = McapFile::create(&part_path(&config.out, part), &metadata)?;
    let mut report = RecordReport::default();
    signal(ready);
    let mut last_flush = Instant::now();
    // Returns the log time of what was written.
    let write = |file: &mut McapFile,
                 received: Received,
                 report: &mut RecordReport|
     -> Result<Option<i64>> {
        let schema = received.schema.clone().unwrap_or_default();
        match AnyMessage::log_time_of(&schema, &received.payload) {
            Ok(log_time_ns) => {
                file.write(
                    &received.key,
                    &schema,
                    log_time_ns,
                    wall_clock_ns() as u64,
                    &received.payload,
                )?;
                report.messages += 1;
                Ok(Some(log_time_ns))
            }
            Err(e) => {
                report.refused += 1;
                super::log_refused(report.refused, &received.key, &format!("not recorded: {e}"));
                Ok(None)
            }
        }
    };
    let mut tick = tokio::time::interval(FLUSH_EVERY);
    let mut status = crate::progress::status_ticker(config.status_every);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = status.tick(), if config.status_every.is_some() => {
                tracing::info!(
                    node = "record",
                    "status: messages written {}, dropped {} samples, refused {} payloads, files {} (writing {})",
                    report.messages,
                    inbox.dropped(),
                    report.refused,
                    report.files.len() + 1,
                    part_path(&config.out, part).display()
                );
            }
            received = inbox.recv() => {
                let Some(received) = received else { break };
                report_gap(&mut gaps, &mut alerts, &received, &mut report).await?;
                let log_time_ns = write(&mut file, received, &mut report)?;
                let too_big = config.split_size.is_some_and(|s| file.bytes() >= s);
                let too_long = match (config.split_duration_ns, file.first_log_time_ns(), log_time_ns) {
                    (Some(d), Some(first), Some(t)) => t - first >= d,
                    _ => false,
                };
                if too_big || too_long {
                    report.files.push(file.finish()?);
                    part += 1;
                    file = McapFile::create(&part_path(&config.out, part), &metadata)?;
                }
            }
            _ = tick.tick() => {
                if last_flush.elapsed() >= FLUSH_EVERY {
                    file.flush()?;
                    last_flush = Instant::now();
                }
            }
            _ = &mut shutdown => break,
        }
    }
    inbox.close();
    while let Some(received) = inbox.try_recv() {
        report_gap(&mut gaps, &mut alerts, &received, &mut report).await?;
        write(&mut file, received, &mut report)?;
    }
    report.dropped = inbox.dropped();
    report.files.push(file.finish()?);
    if report.dropped > 0 {
        tracing::warn!(
            dropped = report.dropped,
            "the recorder's queue overflowed: samples were dropped"
        );
    }
    tracing::info!(messages = report.messages, files = ?report.files, "recording finished");
    Ok(report)
}
