//! Subscribers that drain into a bounded queue of the node's own, with an explicit overflow
//! policy: `block` back-pressures the publishers (batch and replay runs: nothing is lost),
//! `drop` discards and counts (a slow live consumer must not stall the sites).
//!
//! Every subscription is a zenoh-ext advanced subscriber: it asks the publishers' caches for
//! their history when it (or a publisher) appears, and for what it missed when a sequence
//! number jumps or a heartbeat announces samples it never saw. What no cache holds any more is
//! reported on the next sample from that publisher as [`Received::lost_before`].

use crate::error::BusError;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use zenoh::session::EntityGlobalId;
use zenoh::Wait;
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig, RecoveryConfig};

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
    /// Samples of the same publisher that were lost just before this one: neither delivered
    /// nor recoverable from its cache (0 almost always).
    pub lost_before: u32,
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
    subscribers: Vec<Subscription>,
    session: zenoh::Session,
    /// The exact keys received so far, declared to the session (see [`Inbox::declare_key`]).
    declared: Mutex<HashMap<String, zenoh::key_expr::KeyExpr<'static>>>,
}

/// One advanced subscriber and the listener of its unrecoverable losses.
struct Subscription {
    _listener: zenoh_ext::SampleMissListener<()>,
    _subscriber: zenoh_ext::AdvancedSubscriber<()>,
}

/// Losses reported by the miss listener, waiting for the next sample of their publisher.
/// zenoh-ext calls the listener just before it delivers that sample, under the same lock.
type PendingLosses = Arc<Mutex<HashMap<EntityGlobalId, u32>>>;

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
            let losses: PendingLosses = Arc::default();
            let losses_in = losses.clone();
            let declaration_error = |e: zenoh::Error| BusError::Zenoh {
                what: "subscriber declaration",
                key: key.clone(),
                reason: e.to_string(),
            };
            let subscriber = session
                .declare_subscriber(key.clone())
                .history(HistoryConfig::default().detect_late_publishers())
                .recovery(RecoveryConfig::default().heartbeat())
                .subscriber_detection()
                .callback(move |sample| {
                    let lost_before = sample
                        .source_info()
                        .and_then(|info| {
                            losses_in
                                .lock()
                                .ok()
                                .and_then(|mut l| l.remove(info.source_id()))
                        })
                        .unwrap_or(0);
                    let received = Received {
                        key: sample.key_expr().as_str().to_string(),
                        schema: sample
                            .encoding()
                            .schema()
                            .map(|s| String::from_utf8_lossy(s).into_owned()),
                        payload: sample.payload().to_bytes().into_owned(),
                        lost_before,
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
                .map_err(declaration_error)?;
            let listener = subscriber
                .sample_miss_listener()
                .callback(move |miss| {
                    if let Ok(mut pending) = losses.lock() {
                        *pending.entry(miss.source()).or_default() += miss.nb();
                    }
                })
                .await
                .map_err(declaration_error)?;
            subscribers.push(Subscription {
                _listener: listener,
                _subscriber: subscriber,
            });
        }
        Ok(Inbox {
            receiver,
            dropped,
            subscribers,
            session: session.clone(),
            declared: Mutex::default(),
        })
    }

    /// The next sample; `None` once every subscription is gone.
    pub async fn recv(&self) -> Option<Received> {
        self.receiver
            .recv_async()
            .await
            .ok()
            .inspect(|r| self.declare_key(&r.key))
    }

    /// The next sample, without waiting.
    pub fn try_recv(&self) -> Option<Received> {
        self.receiver
            .try_recv()
            .ok()
            .inspect(|r| self.declare_key(&r.key))
    }

    /// The next sample, blocking the thread (for consumers on threads of their own).
    pub fn recv_blocking(&self) -> Option<Received> {
        self.receiver
            .recv()
            .ok()
            .inspect(|r| self.declare_key(&r.key))
    }

    /// Declares a key received for the first time to the session. A sample arriving on a key
    /// the session has no resource for (a subscription with wildcards) has its route computed
    /// again for every sample, by a walk over every resource that could match: with 1 000
    /// stations, most of a node's time. Declared, the route is computed once and cached.
    fn declare_key(&self, key: &str) {
        let Ok(mut declared) = self.declared.lock() else {
            return;
        };
        if declared.contains_key(key) {
            return;
        }
        match self.session.declare_keyexpr(key.to_string()).wait() {
            Ok(expr) => {
                declared.insert(key.to_string(), expr);
            }
            Err(e) => tracing::debug!(key, "key not declared: {e}"),
        }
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

/// Which of `keys` (the key expressions subscribers declared, e.g. `geomag/*/variometer/*`)
/// have an advanced subscriber somewhere, as `session` sees their liveliness tokens
/// (`<key>/@adv/sub/…`) now: one liveliness query. A source that starts before its
/// subscribers' tokens are seen publishes to no one.
pub async fn subscribed(session: &zenoh::Session, keys: &[&str]) -> Result<Vec<bool>, BusError> {
    let prefixes: Vec<String> = keys.iter().map(|k| format!("{k}/@adv/sub/")).collect();
    let replies = session
        .liveliness()
        .get("geomag/**/@adv/sub/**")
        .await
        .map_err(|e| BusError::Zenoh {
            what: "liveliness query",
            key: "geomag/**/@adv/sub/**".to_string(),
            reason: e.to_string(),
        })?;
    let mut seen = vec![false; prefixes.len()];
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let key = sample.key_expr().as_str();
            for (prefix, seen) in prefixes.iter().zip(&mut seen) {
                *seen |= key.starts_with(prefix.as_str());
            }
        }
    }
    Ok(seen)
}

/// Waits until every one of `keys` has an advanced subscriber ([`subscribed`]), polling every
/// 50 ms, or `timeout` passes.
///
/// # Errors
/// The keys still without a subscriber at the timeout, named; a failed query.
pub async fn wait_subscribed(
    session: &zenoh::Session,
    keys: &[&str],
    timeout: std::time::Duration,
) -> Result<(), BusError> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let seen = subscribed(session, keys).await?;
        if seen.iter().all(|s| *s) {
            return Ok(());
        }
        if tokio::time::Instant::now() >= deadline {
            let missing: Vec<&str> = keys
                .iter()
                .zip(&seen)
                .filter(|(_, s)| !**s)
                .map(|(k, _)| *k)
                .collect();
            return Err(BusError::NotSubscribed {
                keys: format!("{missing:?}"),
                waited: timeout,
            });
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}
