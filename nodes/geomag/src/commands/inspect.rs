//! `geomag inspect`: what a recording holds, even a truncated one.

use anyhow::{bail, Context, Result};
use geomag_messages::time::format_iso;
use geomag_messages::AnyMessage;
use std::collections::BTreeMap;
use std::path::Path;

/// Flags of `geomag inspect`.
#[derive(Debug, Clone, clap::Args)]
pub struct InspectFlags {
    /// The recording.
    pub file: std::path::PathBuf,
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
                let schema = crate::recording::schema_name(&message);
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
        let _ = writeln!(out, "file ends early: {reason}; messages after the last finished chunk are lost (at most {} s of data at the recorder's flush interval)", crate::node::record::FLUSH_EVERY.as_secs());
    }
    Ok(out)
}
