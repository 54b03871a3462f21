//! The periodic status line of a source node: what it has published so far, and what a
//! follower waits for.

use geomag_calibration::feed::Record;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What a source has published, and what it waits for (none: nothing).
#[derive(Debug, Default)]
struct Counts {
    /// Batches, samples, spots.
    published: [AtomicU64; 3],
    /// A follower's file or directory not there yet, as the status line names it.
    waiting_for: Mutex<Option<String>>,
}

/// The status line of `node` with these counts (pure: the ticker logs it).
pub(crate) fn status_line(published: [u64; 3], waiting_for: Option<&str>) -> String {
    let [batches, samples, spots] = published;
    let mut line =
        format!("status: batches out {batches}, samples out {samples}, spots out {spots}");
    if let Some(what) = waiting_for {
        line.push_str(&format!(", waiting for {what}"));
    }
    line
}

/// Counts what a source publishes and logs it every period.
pub(crate) struct PublisherStatus {
    counts: Arc<Counts>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl PublisherStatus {
    /// Starts the status line of `node` (none without a period).
    pub(crate) fn start(node: &'static str, every: Option<Duration>) -> PublisherStatus {
        let counts: Arc<Counts> = Arc::default();
        let task = every.map(|every| {
            let counts = counts.clone();
            tokio::spawn(async move {
                let mut ticker = crate::progress::status_ticker(Some(every));
                loop {
                    ticker.tick().await;
                    let published = [0, 1, 2].map(|i| counts.published[i].load(Relaxed));
                    let waiting = counts.waiting_for.lock().ok().and_then(|w| w.clone());
                    tracing::info!(node, "{}", status_line(published, waiting.as_deref()));
                }
            })
        });
        PublisherStatus { counts, task }
    }

    /// Counts a variometer batch of `samples` samples.
    pub(crate) fn batch(&self, samples: usize) {
        self.counts.published[0].fetch_add(1, Relaxed);
        self.counts.published[1].fetch_add(samples as u64, Relaxed);
    }

    /// Counts a spot.
    pub(crate) fn spot(&self) {
        self.counts.published[2].fetch_add(1, Relaxed);
    }

    /// What the source waits for (none: it waits for nothing).
    pub(crate) fn waiting_for(&self, what: Option<String>) {
        if let Ok(mut waiting) = self.counts.waiting_for.lock() {
            *waiting = what;
        }
    }

    /// Counts the records as the feed takes them.
    pub(crate) fn count(
        &self,
        records: impl Iterator<Item = Record>,
    ) -> impl Iterator<Item = Record> {
        let counts = self.counts.clone();
        records.inspect(move |r| match r {
            Record::Variometer(b) => {
                counts.published[0].fetch_add(1, Relaxed);
                counts.published[1].fetch_add(b.samples.len() as u64, Relaxed);
            }
            Record::Spot(_) => {
                counts.published[2].fetch_add(1, Relaxed);
            }
            Record::Event(_) => {}
        })
    }
}

impl Drop for PublisherStatus {
    fn drop(&mut self) {
        if let Some(task) = self.task.take() {
            task.abort();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_line_counts_and_names_what_it_waits_for() {
        assert_eq!(
            status_line([2, 120, 0], None),
            "status: batches out 2, samples out 120, spots out 0"
        );
        assert_eq!(
            status_line([0, 0, 0], Some("/data/logger/{code}%Y%m%d*")),
            "status: batches out 0, samples out 0, spots out 0, waiting for /data/logger/{code}%Y%m%d*"
        );
    }
}
