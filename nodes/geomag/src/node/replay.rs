//! `geomag replay`: recorded sessions back on the bus, original bytes on original (or
//! remapped) keys, in `log_time` order, paced by `log_time` × rate or as fast as the bus
//! accepts.

use super::support::feeder::Pace;
use super::{signal, Ready};
use crate::flag::Instant;
use crate::recording::{self, Recorded};
use anyhow::{bail, Result};
use clap::Args;
use geomag_bus::{BusArgs, RawPublishers, Retention};
use geomag_messages::time::format_iso;
use std::collections::HashMap;
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;
use zenoh::key_expr::KeyExpr;

/// Flags of `geomag replay`.
#[derive(Debug, Clone, Args)]
pub struct ReplayFlags {
    /// Recordings.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Speed factor (2 = twice as fast as recorded) or `max`.
    #[arg(long, default_value = "1")]
    pub rate: Pace,
    /// First data time replayed (inclusive), ISO-8601 UTC.
    #[arg(long, value_name = "ISO-8601")]
    pub start: Option<Instant>,
    /// End of the replay (exclusive), ISO-8601 UTC.
    #[arg(long, value_name = "ISO-8601")]
    pub end: Option<Instant>,
    /// Key expressions replayed (repeatable; default all).
    #[arg(long)]
    pub keys: Vec<String>,
    /// Start again at the end, until interrupted.
    #[arg(long = "loop")]
    pub looped: bool,
    /// Replace a key prefix, FROM=TO (repeatable).
    #[arg(long, value_parser = parse_remap, value_name = "FROM=TO")]
    pub remap: Vec<(String, String)>,
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

impl TryFrom<&ReplayFlags> for ReplayConfig {
    type Error = anyhow::Error;
    fn try_from(flags: &ReplayFlags) -> Result<Self> {
        if let (Some(start), Some(end)) = (flags.start, flags.end) {
            if end.0 <= start.0 {
                bail!("--end must be after --start");
            }
        }
        for key in &flags.keys {
            KeyExpr::try_from(key.as_str()).map_err(|e| anyhow::anyhow!("--keys {key:?}: {e}"))?;
        }
        Ok(ReplayConfig {
            files: flags.files.clone(),
            pace: flags.rate,
            start_ns: flags.start.map(|t| t.0),
            end_ns: flags.end.map(|t| t.0),
            keys: flags.keys.clone(),
            looped: flags.looped,
            remap: flags.remap.clone(),
            retention: flags.bus.retention(),
        })
    }
}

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

/// Each key's period in the selection: the median step of its log times (a key with one
/// message has none).
fn periods(messages: &[Recorded]) -> HashMap<String, Duration> {
    let mut times: HashMap<&str, Vec<i64>> = HashMap::new();
    for m in messages {
        times.entry(&m.key).or_default().push(m.log_time_ns);
    }
    times
        .into_iter()
        .filter_map(|(key, times)| {
            let mut steps: Vec<i64> = times.windows(2).map(|w| w[1] - w[0]).collect();
            let step = geomag_messages::time::median_step_ns(&mut steps).filter(|s| *s > 0)?;
            Some((key.to_string(), Duration::from_nanos(step as u64)))
        })
        .collect()
}

/// Replays until the selection is exhausted (or, with `looped`, until `shutdown`). Returns the
/// number of messages published.
///
/// # Errors
/// A file cannot be read, or a put fails.
pub async fn run(
    session: &zenoh::Session,
    config: ReplayConfig,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<u64> {
    let messages = selection(&config)?;
    if messages.is_empty() {
        bail!(
            "nothing to replay: no message in {:?} matches the keys and time range",
            config.files
        );
    }
    // Paced or not, the first sample of each key waits (a little) for its subscribers.
    let mut publishers = RawPublishers::new(session, config.retention)
        .with_periods(periods(&messages))
        .waiting_for_subscriber(Some(WAIT_FOR_SUBSCRIBER));
    let mut published = 0;
    let bar = crate::progress::bar(messages.len() as u64, "replay", "messages");
    signal(ready);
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
            if !publishers.ever_matched().await {
                bail!(
                    "no subscriber ever matched the {published} messages replayed: nothing was received (is a node or a recorder on the bus, and do the endpoints meet?)"
                );
            }
            return Ok(published);
        }
    }
}
