//! `geomag replay`: recorded sessions back on the bus, original bytes on original (or
//! remapped) keys, in `log_time` order, paced by `log_time` × rate or as fast as the bus
//! accepts. And `geomag inspect`.

use crate::feeder::Pace;
use crate::recording::{self, Recorded};
use anyhow::{bail, Context, Result};
use geomag_bus::{RawPublishers, Retention};
use geomag_messages::time::format_iso;
use geomag_messages::AnyMessage;
use std::collections::BTreeMap;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::Duration;
use zenoh::key_expr::KeyExpr;

/// How long the first put on each key waits for a subscriber to match.
pub const WAIT_FOR_SUBSCRIBER: Duration = Duration::from_secs(5);

/// Settings of a replay.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// Recordings, replayed one after the other (merged by log time).
    pub files: Vec<PathBuf>,
    /// Pace.
    pub pace: Pace,
    /// First log time replayed (inclusive).
    pub start_ns: Option<i64>,
    /// End of the replay (exclusive).
    pub end_ns: Option<i64>,
    /// Key expressions replayed (empty: all).
    pub keys: Vec<String>,
    /// Start again at the end, until shut down.
    pub looped: bool,
    /// Key prefix replacements `FROM=TO`.
    pub remap: Vec<(String, String)>,
    /// What the replay's publishers keep for subscribers that recover.
    pub retention: Retention,
}

/// Parses `--remap FROM=TO`.
pub fn parse_remap(text: &str) -> Result<(String, String), String> {
    match text.split_once('=') {
        Some((from, to)) if !from.is_empty() => Ok((from.to_string(), to.to_string())),
        _ => Err(format!("expected FROM=TO, got {text:?}")),
    }
}

/// The messages a replay publishes, in order.
///
/// # Errors
/// A file cannot be read, or a key expression is malformed.
pub fn selection(config: &ReplayConfig) -> Result<Vec<Recorded>> {
    let filters: Vec<KeyExpr<'static>> = config
        .keys
        .iter()
        .map(|k| KeyExpr::try_from(k.clone()).map_err(|e| anyhow::anyhow!("--keys {k:?}: {e}")))
        .collect::<Result<_>>()?;
    let mut all = Vec::new();
    for file in &config.files {
        all.extend(recording::read_span(file, config.start_ns, config.end_ns)?);
    }
    all.sort_by_key(|m| m.log_time_ns);
    let mut selected = Vec::with_capacity(all.len());
    for mut m in all {
        if config.start_ns.is_some_and(|s| m.log_time_ns < s)
            || config.end_ns.is_some_and(|e| m.log_time_ns >= e)
        {
            continue;
        }
        if !filters.is_empty() {
            let key = KeyExpr::try_from(m.key.as_str())
                .map_err(|e| anyhow::anyhow!("recorded key {:?}: {e}", m.key))?;
            if !filters.iter().any(|f| f.intersects(&key)) {
                continue;
            }
        }
        if let Some((from, to)) = config
            .remap
            .iter()
            .find(|(from, _)| m.key.starts_with(from.as_str()))
        {
            m.key = format!("{to}{}", &m.key[from.len()..]);
        }
        selected.push(m);
    }
    Ok(selected)
}

/// Replays until the selection is exhausted (or, with `looped`, until `shutdown`). Returns the
/// number of messages published.
///
/// # Errors
/// A file cannot be read, or a put fails.
pub async fn run(
    session: &zenoh::Session,
    config: &ReplayConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<u64> {
    let messages = selection(config)?;
    if messages.is_empty() {
        bail!(
            "nothing to replay: no message in {:?} matches the keys and time range",
            config.files
        );
    }
    // Paced or not, the first sample of each key waits (a little) for its subscribers.
    let mut publishers = RawPublishers::new(session, config.retention)
        .waiting_for_subscriber(Some(WAIT_FOR_SUBSCRIBER));
    let mut published = 0;
    let bar = crate::progress::bar(messages.len() as u64, "replay", "messages");
    tokio::pin!(shutdown);
    loop {
        bar.reset();
        let wall0 = tokio::time::Instant::now();
        let data0 = messages[0].log_time_ns;
        for m in &messages {
            if let Pace::Rate(rate) = config.pace {
                let due = wall0
                    + Duration::from_secs_f64(((m.log_time_ns - data0).max(0) as f64 / 1e9) / rate);
                tokio::select! {
                    _ = tokio::time::sleep_until(due) => {}
                    _ = &mut shutdown => return Ok(published),
                }
            }
            publishers.put(&m.key, &m.schema, m.payload.clone()).await?;
            published += 1;
            bar.inc(1);
            if published % 256 == 1 {
                bar.set_message(format!("at {}", format_iso(m.log_time_ns)));
            }
        }
        if !config.looped {
            bar.finish_and_clear();
            return Ok(published);
        }
    }
}

/// What `inspect` found in a file.
pub fn inspect(path: &Path) -> Result<String> {
    use std::fmt::Write as _;
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        bail!("{}: not an MCAP file", path.display());
    }
    let mut out = String::new();
    let complete = matches!(mcap::Summary::read(&bytes), Ok(Some(_)));
    let options = if complete {
        enumset::EnumSet::empty()
    } else {
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic)
    };
    struct Channel {
        schema: String,
        count: u64,
        first: i64,
        last: i64,
        sample: String,
    }
    let mut channels: BTreeMap<String, Channel> = BTreeMap::new();
    let mut alerts: Vec<geomag_messages::Alert> = Vec::new();
    let mut total = 0u64;
    let mut failure = None;
    match mcap::MessageStream::new_with_options(&bytes, options) {
        Err(e) => failure = Some(e.to_string()),
        Ok(stream) => {
            for message in stream {
                let message = match message {
                    Ok(m) => m,
                    Err(e) => {
                        failure = Some(e.to_string());
                        break;
                    }
                };
                total += 1;
                let schema = message
                    .channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                let t = message.log_time as i64;
                if schema.starts_with("geomag/Alert/") {
                    if let Ok(AnyMessage::Alert(alert)) = AnyMessage::decode(&schema, &message.data)
                    {
                        alerts.push(alert);
                    }
                }
                let entry = channels
                    .entry(message.channel.topic.clone())
                    .or_insert_with(|| {
                        let sample = match AnyMessage::decode(&schema, &message.data) {
                            Ok(m) => {
                                let text = format!("{m:?}");
                                if text.len() > 300 {
                                    format!(
                                        "{}…",
                                        &text[..text
                                            .char_indices()
                                            .nth(300)
                                            .map_or(text.len(), |(i, _)| i)]
                                    )
                                } else {
                                    text
                                }
                            }
                            Err(e) => format!("(does not decode: {e})"),
                        };
                        Channel {
                            schema: schema.clone(),
                            count: 0,
                            first: t,
                            last: t,
                            sample,
                        }
                    });
                entry.count += 1;
                entry.first = entry.first.min(t);
                entry.last = entry.last.max(t);
            }
        }
    }
    let _ = writeln!(
        out,
        "{}: {} messages on {} channels{}",
        path.display(),
        total,
        channels.len(),
        if complete {
            ""
        } else {
            " (file incomplete: linear read of its finished chunks)"
        }
    );
    if let (Some(first), Some(last)) = (
        channels.values().map(|c| c.first).min(),
        channels.values().map(|c| c.last).max(),
    ) {
        let _ = writeln!(
            out,
            "log time {} .. {}",
            format_iso(first),
            format_iso(last)
        );
    }
    for (topic, c) in &channels {
        let _ = writeln!(
            out,
            "  {topic}  [{}]  {} messages, {} .. {}",
            c.schema,
            c.count,
            format_iso(c.first),
            format_iso(c.last)
        );
        let _ = writeln!(out, "    first: {}", c.sample);
    }
    if !alerts.is_empty() {
        let _ = writeln!(out, "alerts ({}):", alerts.len());
        for a in &alerts {
            let _ = writeln!(
                out,
                "  {} {}{} {} {:?}: {}",
                format_iso(a.t_ns),
                a.station,
                a.sensor
                    .as_deref()
                    .map_or(String::new(), |s| format!("/{s}")),
                a.kind.as_str(),
                a.severity,
                if a.cleared {
                    format!("cleared: {}", a.text)
                } else {
                    a.text.clone()
                }
            );
        }
    }
    if let Some(reason) = failure {
        let _ = writeln!(out, "file ends early: {reason}; messages after the last finished chunk are lost (at most {} s of data at the recorder's flush interval)", recording::FLUSH_EVERY.as_secs());
    }
    Ok(out)
}
