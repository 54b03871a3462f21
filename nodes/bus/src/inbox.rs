//! Subscribers that drain into a bounded queue of the node's own, with an explicit overflow
//! policy: `block` back-pressures the publishers (batch and replay runs: nothing is lost),
//! `drop` discards and counts (a slow live consumer must not stall the sites).

use crate::args::BusError;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// What a full queue does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overflow {
    /// Wait for room: back-pressure reaches the publishers.
    Block,
    /// Discard the new sample and count it.
    Drop,
}

impl std::str::FromStr for Overflow {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "block" => Ok(Overflow::Block),
            "drop" => Ok(Overflow::Drop),
            _ => Err(format!(
                "unknown overflow policy {s:?} (expected block or drop)"
            )),
        }
    }
}

/// A received sample: its key, the schema its encoding names and the payload bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// Key expression of the sample.
    pub key: String,
    /// Schema from the encoding (`geomag/<Type>/<version>`), if any.
    pub schema: Option<String>,
    /// The payload.
    pub payload: Vec<u8>,
}

/// Waits for room in a full queue. Delivered in-process, a subscriber callback runs on the
/// publisher's tokio worker; a consumer task parked in that worker's LIFO slot (which other
/// workers never steal) would then never drain the queue. `block_in_place` first hands the
/// worker's tasks to another thread.
fn wait_for_room(wait: impl FnOnce()) {
    use tokio::runtime::{Handle, RuntimeFlavor};
    match Handle::try_current() {
        Ok(handle) if handle.runtime_flavor() == RuntimeFlavor::MultiThread => {
            tokio::task::block_in_place(wait)
        }
        _ => wait(),
    }
}

/// A bounded queue fed by one or more subscriptions.
pub struct Inbox {
    receiver: flume::Receiver<Received>,
    dropped: Arc<AtomicU64>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Inbox {
    /// Subscribes to every key expression in `keys`, into one queue of `capacity` samples.
    ///
    /// # Errors
    /// [`BusError::Zenoh`] when a declaration fails.
    pub async fn subscribe(
        session: &zenoh::Session,
        keys: &[String],
        capacity: usize,
        overflow: Overflow,
    ) -> Result<Inbox, BusError> {
        let (sender, receiver) = flume::bounded(capacity.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        let mut subscribers = Vec::new();
        for key in keys {
            let sender = sender.clone();
            let dropped = dropped.clone();
            let subscriber = session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let received = Received {
                        key: sample.key_expr().as_str().to_string(),
                        schema: sample
                            .encoding()
                            .schema()
                            .map(|s| String::from_utf8_lossy(s).into_owned()),
                        payload: sample.payload().to_bytes().into_owned(),
                    };
                    match overflow {
                        // A disconnected queue means the node is shutting down.
                        Overflow::Block => {
                            if let Err(flume::TrySendError::Full(received)) =
                                sender.try_send(received)
                            {
                                wait_for_room(|| {
                                    let _ = sender.send(received);
                                });
                            }
                        }
                        Overflow::Drop => {
                            if sender.try_send(received).is_err() {
                                dropped.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                })
                .await
                .map_err(|e| BusError::Zenoh {
                    what: "subscriber declaration",
                    key: key.clone(),
                    reason: e.to_string(),
                })?;
            subscribers.push(subscriber);
        }
        Ok(Inbox {
            receiver,
            dropped,
            subscribers,
        })
    }

    /// The next sample; `None` once every subscription is gone.
    pub async fn recv(&self) -> Option<Received> {
        self.receiver.recv_async().await.ok()
    }

    /// The next sample, without waiting.
    pub fn try_recv(&self) -> Option<Received> {
        self.receiver.try_recv().ok()
    }

    /// The next sample, blocking the thread (for consumers on threads of their own).
    pub fn recv_blocking(&self) -> Option<Received> {
        self.receiver.recv().ok()
    }

    /// Samples discarded by the `drop` policy so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Undeclares the subscriptions; queued samples can still be drained.
    pub fn close(&mut self) {
        self.subscribers.clear();
    }
}
