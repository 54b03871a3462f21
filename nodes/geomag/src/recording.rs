//! MCAP recordings: one channel per key, one schema per message type and version, zstd
//! chunks with summary and indexes, a session metadata record. Messages are the wire payloads
//! byte for byte (message encoding `x-bincode2`); `log_time` is the instant the message
//! describes, `publish_time` when the recorder received it.

use crate::gaps::GapTracker;
use anyhow::{anyhow, bail, Context, Result};
use geomag_bus::{Inbox, Overflow, Publishers, Received, Retention};
use geomag_messages::time::format_iso;
use geomag_messages::types::schemas;
use geomag_messages::{Alert, AnyMessage};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::future::Future;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Message encoding of every channel: the wire payload.
pub const MESSAGE_ENCODING: &str = "x-bincode2";
/// Schema encoding: the schema data describes the fields in text.
pub const SCHEMA_ENCODING: &str = "x-geomag-rust";
/// Name of the session metadata record.
pub const SESSION_METADATA: &str = "geomag-session";
/// The recorder closes a chunk at least this often (wall time), so a killed recorder loses
/// little.
pub const FLUSH_EVERY: Duration = Duration::from_secs(2);
/// zstd level of the chunks.
pub const ZSTD_LEVEL: u32 = 1;

fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Writes one MCAP file.
pub struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schema_ids: HashMap<String, u16>,
    channel_ids: HashMap<String, u16>,
    sequence: u32,
    first_log_time_ns: Option<i64>,
    bytes: u64,
}

impl McapFile {
    /// Creates the file and writes the session metadata.
    ///
    /// # Errors
    /// The file cannot be created.
    pub fn create(path: &Path, metadata: &BTreeMap<String, String>) -> Result<McapFile> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // Level 1 and no worker threads: the payloads are mostly f64s that compress
            // little at any level, and the recorder shares its cores with the nodes.
            .compression_level(ZSTD_LEVEL)
            .compression_threads(0)
            .chunk_size(Some(1 << 20))
            .profile("")
            .library(format!("geomag {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .with_context(|| format!("cannot start {}", path.display()))?;
        writer.write_metadata(&mcap::records::Metadata {
            name: SESSION_METADATA.to_string(),
            metadata: metadata.clone(),
        })?;
        Ok(McapFile {
            path: path.to_path_buf(),
            writer,
            schema_ids: HashMap::new(),
            channel_ids: HashMap::new(),
            sequence: 0,
            first_log_time_ns: None,
            bytes: 0,
        })
    }

    fn channel(&mut self, key: &str, schema: &str) -> Result<u16> {
        if let Some(id) = self.channel_ids.get(key) {
            return Ok(*id);
        }
        let schema_id = match self.schema_ids.get(schema) {
            Some(id) => *id,
            None => {
                let fields = schemas()
                    .into_iter()
                    .find(|(name, _)| name == schema)
                    .map_or("", |(_, f)| f);
                let id = self
                    .writer
                    .add_schema(schema, SCHEMA_ENCODING, fields.as_bytes())?;
                self.schema_ids.insert(schema.to_string(), id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, key, MESSAGE_ENCODING, &BTreeMap::new())?;
        self.channel_ids.insert(key.to_string(), id);
        Ok(id)
    }

    /// Writes one message.
    ///
    /// # Errors
    /// An I/O error.
    pub fn write(
        &mut self,
        key: &str,
        schema: &str,
        log_time_ns: i64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<()> {
        let channel_id = self.channel(key, schema)?;
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns.max(0) as u64,
            publish_time: publish_time_ns,
        };
        self.writer.write_to_known_channel(&header, payload)?;
        self.first_log_time_ns.get_or_insert(log_time_ns);
        self.bytes += payload.len() as u64;
        Ok(())
    }

    /// Closes the current chunk, so that what was written survives a kill.
    ///
    /// # Errors
    /// An I/O error.
    pub fn flush(&mut self) -> Result<()> {
        self.writer
            .flush()
            .with_context(|| format!("cannot flush {}", self.path.display()))
    }

    /// Writes the summary and indexes and closes the file.
    ///
    /// # Errors
    /// An I/O error.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.writer
            .finish()
            .with_context(|| format!("cannot finish {}", self.path.display()))?;
        Ok(self.path)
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
    ready: Option<tokio::sync::oneshot::Sender<()>>,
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
    metadata.insert("started".into(), format_iso(wall_clock_ns() as i64));
    metadata.insert("keys".into(), config.keys.join(" "));
    let mut part = 0;
    let mut file = McapFile::create(&part_path(&config.out, part), &metadata)?;
    let mut report = RecordReport::default();
    if let Some(ready) = ready {
        let _ = ready.send(());
    }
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
                    wall_clock_ns(),
                    &received.payload,
                )?;
                report.messages += 1;
                Ok(Some(log_time_ns))
            }
            Err(e) => {
                report.refused += 1;
                if report.refused <= 10 || report.refused.is_multiple_of(1000) {
                    tracing::warn!(key = %received.key, refused = report.refused, "not recorded: {e}");
                }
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
                let too_big = config.split_size.is_some_and(|s| file.bytes >= s);
                let too_long = match (config.split_duration_ns, file.first_log_time_ns, log_time_ns) {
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

/// A message read back from a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// Channel topic (the key).
    pub key: String,
    /// Schema name.
    pub schema: String,
    /// Instant the message describes (ns).
    pub log_time_ns: i64,
    /// The payload.
    pub payload: Vec<u8>,
}

/// Reads every message of a complete recording, in `log_time` order (file order for ties).
///
/// # Errors
/// Not an MCAP file, a truncated one (use `geomag inspect`), or an unknown schema.
pub fn read(path: &Path) -> Result<Vec<Recorded>> {
    read_span(path, None, None)
}

/// Reads the messages with `start ≤ log_time < end`, in `log_time` order. Only the chunks whose
/// time range (from the summary's chunk index) overlaps the span are decompressed.
///
/// # Errors
/// Not an MCAP file, a truncated one (use `geomag inspect`), or an unknown schema.
pub fn read_span(path: &Path, start_ns: Option<i64>, end_ns: Option<i64>) -> Result<Vec<Recorded>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        bail!("{}: not an MCAP file", path.display());
    }
    let summary = match mcap::Summary::read(&bytes) {
        Ok(Some(summary)) => summary,
        _ => bail!("{}: truncated or damaged MCAP file (no summary); `geomag inspect` shows what it still holds", path.display()),
    };
    let (lo, hi) = (start_ns.unwrap_or(i64::MIN), end_ns.unwrap_or(i64::MAX));
    let known: Vec<String> = schemas().into_iter().map(|(name, _)| name).collect();
    let mut messages = Vec::new();
    let mut take = |message: mcap::McapResult<mcap::Message>| -> Result<()> {
        let message = message.map_err(|e| anyhow!("{}: {e}", path.display()))?;
        let t = message.log_time as i64;
        if t < lo || t >= hi {
            return Ok(());
        }
        let schema = message
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        if !known.contains(&schema) {
            bail!(
                "{}: channel {} has unknown schema {schema:?} (this build reads {})",
                path.display(),
                message.channel.topic,
                known.join(", ")
            );
        }
        messages.push(Recorded {
            key: message.channel.topic.clone(),
            schema,
            log_time_ns: t,
            payload: message.data.into_owned(),
        });
        Ok(())
    };
    if summary.chunk_indexes.is_empty() {
        for message in
            mcap::MessageStream::new(&bytes).with_context(|| format!("{}", path.display()))?
        {
            take(message)?;
        }
    } else {
        for index in &summary.chunk_indexes {
            let (first, last) = (
                index.message_start_time as i64,
                index.message_end_time as i64,
            );
            if last < lo || first >= hi {
                continue;
            }
            for message in summary
                .stream_chunk(&bytes, index)
                .with_context(|| format!("{}", path.display()))?
            {
                take(message)?;
            }
        }
    }
    messages.sort_by_key(|m| m.log_time_ns);
    Ok(messages)
}
