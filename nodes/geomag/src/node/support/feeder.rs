//! Publishing input records: in data-time order, paced by data time or as fast as the bus
//! accepts (nothing dropped).

use super::status::PublisherStatus;
use crate::node::{signal, Ready};
use anyhow::Result;
use geomag_bus::{Publishers, Retention};
use geomag_calibration::feed::Record;
use geomag_messages::{AbsoluteSpot, OperatorEvent, VariometerBatch};
use std::future::Future;
use std::time::Duration;

/// How fast records are published.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// As fast as the bus accepts, with back-pressure.
    Max,
    /// Following data time: a record is published when the wall clock has advanced, since the
    /// first record, as much as data time has divided by the rate (1 = real time).
    Rate(f64),
}

impl std::str::FromStr for Pace {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "max" => Ok(Pace::Max),
            "realtime" => Ok(Pace::Rate(1.0)),
            _ => match s.parse::<f64>() {
                Ok(r) if r.is_finite() && r > 0.0 => Ok(Pace::Rate(r)),
                _ => Err(format!(
                    "expected realtime, max or a positive rate, got {s:?}"
                )),
            },
        }
    }
}

impl Pace {
    /// How long a source waits for a subscriber before its first put on a key: at `max`, a
    /// node started just before on another host would otherwise miss the first batches.
    const SUBSCRIBER_WAIT: Duration = Duration::from_secs(10);

    /// Real time: the wall clock and data time advance together.
    pub fn is_live(self) -> bool {
        self == Pace::Rate(1.0)
    }

    /// The wait for a subscriber before the first put on each key (none when paced).
    pub fn subscriber_wait(self) -> Option<Duration> {
        (self == Pace::Max).then_some(Pace::SUBSCRIBER_WAIT)
    }
}

/// What a feed published.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Published {
    /// Variometer batches.
    pub batches: u64,
    /// Variometer samples in them.
    pub samples: u64,
    /// Spots.
    pub spots: u64,
    /// Operator events.
    pub events: u64,
}

/// Publishes records in order on their keys until they run out or `shutdown` completes, each
/// publisher keeping what `retention` says. With
/// `wait_for_subscriber`, each new key waits (up to that long) for a subscriber before its
/// first put, so that a node started just before on another host misses nothing.
///
/// # Errors
/// A failed declaration or put.
pub async fn publish(
    session: &zenoh::Session,
    retention: Retention,
    records: impl IntoIterator<Item = Record>,
    pace: Pace,
    wait_for_subscriber: Option<Duration>,
    shutdown: impl Future<Output = ()>,
) -> Result<Published> {
    let mut batches: Publishers<VariometerBatch> = Publishers::new(session, retention)
        .with_period(crate::node::period::variometer)
        .waiting_for_subscriber(wait_for_subscriber);
    let mut spots: Publishers<AbsoluteSpot> = Publishers::new(session, retention)
        .with_period(crate::node::period::per_spot)
        .waiting_for_subscriber(wait_for_subscriber);
    let mut events: Publishers<OperatorEvent> = Publishers::new(session, retention)
        .with_period(crate::node::period::per_spot)
        .waiting_for_subscriber(wait_for_subscriber);
    let mut published = Published::default();
    let mut clock: Option<(tokio::time::Instant, i64)> = None;
    tokio::pin!(shutdown);
    for record in records {
        if let Pace::Rate(rate) = pace {
            let t = record.t_ns();
            let (wall0, data0) = *clock.get_or_insert((tokio::time::Instant::now(), t));
            let due = wall0 + Duration::from_secs_f64(((t - data0).max(0) as f64 / 1e9) / rate);
            tokio::select! {
                _ = tokio::time::sleep_until(due) => {}
                _ = &mut shutdown => break,
            }
        }
        match record {
            Record::Variometer(batch) => {
                published.batches += 1;
                published.samples += batch.samples.len() as u64;
                batches.put(&batch).await?;
            }
            Record::Spot(spot) => {
                published.spots += 1;
                spots.put(&spot).await?;
            }
            Record::Event(event) => {
                published.events += 1;
                events.put(&event).await?;
            }
        }
        if pace == Pace::Max {
            // Let a shutdown request in between records.
            if is_ready_now(&mut shutdown) {
                break;
            }
        }
    }
    let anything = published.batches + published.spots + published.events > 0;
    if anything
        && !batches.ever_matched().await
        && !spots.ever_matched().await
        && !events.ever_matched().await
    {
        anyhow::bail!(
            "no subscriber ever matched what was published ({} batches, {} spots): nothing was received (is a calibration node or a recorder on the bus, and do the endpoints meet?)",
            published.batches,
            published.spots
        );
    }
    Ok(published)
}

/// A source node's run once its records are at hand (the variometer's batches, the absolute
/// node's spots): starts its status line, tells `ready`, publishes `records` at `pace` and logs
/// what was published.
///
/// # Errors
/// A failed declaration or put.
#[allow(clippy::too_many_arguments)]
pub(crate) async fn publish_source(
    session: &zenoh::Session,
    node: &'static str,
    status_every: Option<Duration>,
    retention: Retention,
    pace: Pace,
    records: impl Iterator<Item = Record>,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<Published> {
    let status = PublisherStatus::start(node, status_every);
    signal(ready);
    let published = publish(
        session,
        retention,
        status.count(records),
        pace,
        pace.subscriber_wait(),
        shutdown,
    )
    .await?;
    tracing::info!(?published, "{node} source done");
    Ok(published)
}

fn is_ready_now<F: Future<Output = ()> + Unpin>(f: &mut F) -> bool {
    let waker = std::task::Waker::noop();
    let mut cx = std::task::Context::from_waker(waker);
    std::pin::Pin::new(f).poll(&mut cx).is_ready()
}
