//! MCAP recordings: one channel per key, one schema per message type and version, zstd
//! chunks with summary and indexes, a session metadata record. Messages are the wire payloads
//! byte for byte (message encoding `x-bincode2`); `log_time` is the instant the message
//! describes, `publish_time` when the recorder received it.

use anyhow::{anyhow, bail, Context, Result};
use geomag_messages::schemas;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Message encoding of every channel: the wire payload.
pub const MESSAGE_ENCODING: &str = "x-bincode2";
/// Schema encoding: the schema data describes the fields in text.
pub const SCHEMA_ENCODING: &str = "x-geomag-rust";
/// Name of the session metadata record.
pub const SESSION_METADATA: &str = "geomag-session";
/// zstd level of the chunks.
pub const ZSTD_LEVEL: u32 = 1;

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

    /// Payload bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Log time of the first message written (none yet: `None`).
    pub fn first_log_time_ns(&self) -> Option<i64> {
        self.first_log_time_ns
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
        let schema = schema_name(&message);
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

/// The schema name of a message's channel (empty when the channel has none).
pub fn schema_name(message: &mcap::Message<'_>) -> String {
    message
        .channel
        .schema
        .as_ref()
        .map(|s| s.name.clone())
        .unwrap_or_default()
}
