//! What wakes a follower: the file system's notifications of the writes in the directory it
//! follows (inotify on Linux, through the `notify` crate), and a poll kept as the safety net
//! (network file systems send no events; watch limits run out).

use notify::event::{AccessKind, AccessMode};
use notify::{EventKind, RecursiveMode, Watcher};
use std::path::Path;
use std::time::Duration;

/// Whether an event may mean new bytes or a new file: anything but a read (the follower's own
/// reads of the directory's files are access events; a file closed after writing counts).
pub(crate) fn may_have_written(kind: &EventKind) -> bool {
    match kind {
        EventKind::Access(AccessKind::Close(AccessMode::Write)) => true,
        EventKind::Access(_) => false,
        _ => true,
    }
}

/// A follower's wake-ups: a write notified in its directory, or the next poll.
pub(crate) struct Wake {
    /// None when the directory could not be watched: the poll alone.
    _watcher: Option<notify::RecommendedWatcher>,
    writes: tokio::sync::mpsc::Receiver<()>,
    poll: tokio::time::Interval,
}

impl Wake {
    /// Watches `dir` (not its subdirectories), polling every `poll` beside the notifications.
    /// A directory that cannot be watched is logged, and polled only.
    pub(crate) fn watch(dir: &Path, poll: Duration) -> Wake {
        // One pending wake-up is enough: the follower reads everything new when it wakes.
        let (sender, writes) = tokio::sync::mpsc::channel(1);
        let watcher =
            notify::recommended_watcher(move |event: notify::Result<notify::Event>| match event {
                Ok(event) if may_have_written(&event.kind) => {
                    let _ = sender.try_send(());
                }
                Ok(_) => {}
                Err(e) => {
                    tracing::debug!("file-system notification: {e}");
                    let _ = sender.try_send(());
                }
            })
            .and_then(|mut watcher| {
                watcher.watch(dir, RecursiveMode::NonRecursive)?;
                Ok(watcher)
            });
        let watcher = match watcher {
            Ok(watcher) => Some(watcher),
            Err(e) => {
                tracing::warn!(
                    dir = %dir.display(),
                    "no file-system notifications ({e}): polling every {poll:?} only"
                );
                None
            }
        };
        let mut poll = tokio::time::interval(poll);
        poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        Wake {
            _watcher: watcher,
            writes,
            poll,
        }
    }

    /// Waits for a write in the directory or the next poll, whichever comes first (the first
    /// call returns at once).
    pub(crate) async fn next(&mut self) {
        tokio::select! {
            Some(()) = self.writes.recv() => {}
            _ = self.poll.tick() => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use notify::event::{CreateKind, DataChange, ModifyKind, RemoveKind, RenameMode};

    #[test]
    fn writes_wake_a_follower_and_its_own_reads_do_not() {
        for kind in [
            EventKind::Create(CreateKind::File),
            EventKind::Modify(ModifyKind::Data(DataChange::Any)),
            EventKind::Modify(ModifyKind::Name(RenameMode::To)),
            EventKind::Remove(RemoveKind::File),
            EventKind::Access(AccessKind::Close(AccessMode::Write)),
            EventKind::Any,
            EventKind::Other,
        ] {
            assert!(may_have_written(&kind), "{kind:?}");
        }
        for kind in [
            EventKind::Access(AccessKind::Open(AccessMode::Any)),
            EventKind::Access(AccessKind::Read),
            EventKind::Access(AccessKind::Close(AccessMode::Read)),
        ] {
            assert!(!may_have_written(&kind), "{kind:?}");
        }
    }
}
