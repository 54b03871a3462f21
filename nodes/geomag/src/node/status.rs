//! The periodic status line of a source node: what it has published so far.

use geomag_calibration::feed::Record;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::Arc;
use std::time::Duration;

/// Counts what a source publishes and logs it every period.
pub(crate) struct PublisherStatus {
    /// Batches, samples, spots.
    counts: Arc<[AtomicU64; 3]>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl PublisherStatus {
    /// Starts the status line of `node` (none without a period).
    pub(crate) fn start(node: &'static str, every: Option<Duration>) -> PublisherStatus {
        let counts: Arc<[AtomicU64; 3]> = Default::default();
        let task = every.map(|every| {
            let counts = counts.clone();
            tokio::spawn(async move {
                let mut ticker = crate::progress::status_ticker(Some(every));
                loop {
                    ticker.tick().await;
                    let [batches, samples, spots] = [0, 1, 2].map(|i| counts[i].load(Relaxed));
                    tracing::info!(
                        node,
                        "status: batches out {batches}, samples out {samples}, spots out {spots}"
                    );
                }
            })
        });
        PublisherStatus { counts, task }
    }

    /// Counts the records as the feed takes them.
    pub(crate) fn count(
        &self,
        records: impl Iterator<Item = Record>,
    ) -> impl Iterator<Item = Record> {
        let counts = self.counts.clone();
        records.inspect(move |r| match r {
            Record::Variometer(b) => {
                counts[0].fetch_add(1, Relaxed);
                counts[1].fetch_add(b.samples.len() as u64, Relaxed);
            }
            Record::Spot(_) => {
                counts[2].fetch_add(1, Relaxed);
            }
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
