//! `DIR/mqtt.state`: the outbox on disk, so that a restart loses nothing the broker has not
//! acknowledged and sends nothing again that it has.
//!
//! One JSON [`Entry`] per line, appended and synced as the outbox changes: messages queued,
//! acknowledged, dropped. On opening, the lines are read back into the cursor and the pending
//! messages, and the file is compacted (the cursor, then the pending messages), as it is again
//! after every [`COMPACT_AFTER`] lines. A last line cut short by a kill is ignored.

use super::outbox::{Cursor, Entry, Outbox, Queued};
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The journal's file name in the state directory.
pub const FILE: &str = "mqtt.state";

/// Lines appended after which the journal is compacted.
const COMPACT_AFTER: usize = 4096;

/// The journal, open for appending.
pub struct Journal {
    path: PathBuf,
    file: File,
    appended: usize,
}

/// What a journal held: where the streams stood and the messages not acknowledged.
pub struct Restored {
    /// The cursor.
    pub cursor: Cursor,
    /// The pending messages, oldest first.
    pub pending: Vec<Queued>,
}

impl Journal {
    /// Opens (or creates) `DIR/mqtt.state`, reads it back, and compacts it.
    ///
    /// # Errors
    /// The directory or file cannot be read or written, or a line (other than a last line cut
    /// short) is not a journal entry: named with its line number.
    pub fn open(dir: &Path) -> Result<(Journal, Restored)> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the state directory {}", dir.display()))?;
        let path = dir.join(FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
        };
        let restored = read_back(&path, &text)?;
        let file = compact(&path, &restored.cursor, restored.pending.iter())?;
        Ok((
            Journal {
                path,
                file,
                appended: 0,
            },
            restored,
        ))
    }

    /// Appends `entries` and syncs them to disk; compacts from `outbox` now and then.
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn append(&mut self, entries: &[Entry], outbox: &Outbox) -> Result<()> {
        if entries.is_empty() {
            return Ok(());
        }
        let mut text = String::new();
        for entry in entries {
            text.push_str(&serde_json::to_string(entry).expect("entries serialise"));
            text.push('\n');
        }
        let written = self
            .file
            .write_all(text.as_bytes())
            .and_then(|()| self.file.sync_data());
        written.with_context(|| format!("cannot write {}", self.path.display()))?;
        self.appended += entries.len();
        if self.appended >= COMPACT_AFTER {
            self.file = compact(&self.path, outbox.cursor(), outbox.queue())?;
            self.appended = 0;
        }
        Ok(())
    }

    /// The journal's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The cursor and pending messages of a journal's text.
fn read_back(path: &Path, text: &str) -> Result<Restored> {
    let mut cursor = Cursor::default();
    let mut pending: BTreeMap<u64, Queued> = BTreeMap::new();
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    for (index, line) in lines.iter().enumerate() {
        let entry = match serde_json::from_str::<Entry>(line.trim_end()) {
            Ok(entry) => entry,
            Err(_) if index + 1 == lines.len() && !line.ends_with('\n') => {
                tracing::warn!(
                    "{}:{}: last line cut short (a kill while writing it), ignored",
                    path.display(),
                    index + 1
                );
                break;
            }
            Err(e) if line.trim().is_empty() => {
                bail!("{}:{}: an empty line ({e})", path.display(), index + 1)
            }
            Err(e) => bail!("{}:{}: not a journal entry: {e}", path.display(), index + 1),
        };
        match entry {
            Entry::Cursor(c) => cursor = c,
            Entry::Queued(message) => {
                cursor.observe(&message);
                pending.insert(message.id, message);
            }
            Entry::Acked(id) | Entry::Dropped(id) => {
                pending.remove(&id);
            }
        }
    }
    Ok(Restored {
        cursor,
        pending: pending.into_values().collect(),
    })
}

/// Writes the cursor and the pending messages over the journal (whole or not at all, synced);
/// returns it open for appending.
fn compact<'a>(
    path: &Path,
    cursor: &Cursor,
    pending: impl Iterator<Item = &'a Queued>,
) -> Result<File> {
    let mut text = serde_json::to_string(&Entry::Cursor(cursor.clone())).expect("serialises");
    text.push('\n');
    for message in pending {
        text.push_str(&serde_json::to_string(&Entry::Queued(message.clone())).expect("serialises"));
        text.push('\n');
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    crate::node::write_state_file(dir, FILE, &text)?;
    OpenOptions::new()
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::mqtt::outbox::Delivery;
    use geomag_formats::impf::{Cadence, Metadata};

    const T0: i64 = 1_748_736_000_000_000_000;

    fn outbox(restored: Restored) -> Outbox {
        let delivery = Delivery {
            iaga: "DOU".into(),
            publication_level: 2,
            metadata: Metadata::default(),
        };
        Outbox::new(delivery, restored.cursor, restored.pending, 100, 10)
    }

    #[test]
    fn a_restart_resumes_with_the_unacknowledged_messages_and_the_cursor() {
        let dir = tempfile::tempdir().unwrap();
        let (mut journal, restored) = Journal::open(dir.path()).unwrap();
        let mut first = outbox(restored);
        let samples: Vec<(i64, [f64; 4])> = (0..3)
            .map(|k| (T0 + k * 60_000_000_000, [1.0, 2.0, 3.0, f64::NAN]))
            .collect();
        let mut entries = Vec::new();
        for sample in &samples {
            let one = std::slice::from_ref(sample);
            first.offer(Cadence::Minute, one, &mut entries).unwrap();
        }
        first.connected();
        first.next_requests();
        first.written(7);
        first.acked(7, &mut entries);
        journal.append(&entries, &first).unwrap();
        // A kill in the middle of a line.
        let path = dir.path().join(FILE);
        let mut file = OpenOptions::new().append(true).open(&path).unwrap();
        file.write_all(b"{\"acked\":").unwrap();
        drop(journal);

        let (_journal, restored) = Journal::open(dir.path()).unwrap();
        let mut second = outbox(restored);
        let ids: Vec<u64> = second.queue().map(|m| m.id).collect();
        assert_eq!(ids, [1, 2]);
        assert_eq!(second.cursor(), first.cursor());
        let mut entries = Vec::new();
        second
            .offer(Cadence::Minute, &samples, &mut entries)
            .unwrap();
        assert!(
            entries.is_empty(),
            "samples already queued are not queued again"
        );
        let compacted = std::fs::read_to_string(&path).unwrap();
        assert_eq!(compacted.lines().count(), 3, "{compacted}");
    }

    #[test]
    fn a_line_that_is_not_an_entry_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(FILE),
            "{\"acked\":1}\nnonsense\n{\"acked\":2}\n",
        )
        .unwrap();
        let error = Journal::open(dir.path()).err().unwrap().to_string();
        assert!(
            error.contains("mqtt.state:2: not a journal entry"),
            "{error}"
        );
    }
}
