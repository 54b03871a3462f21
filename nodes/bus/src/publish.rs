//! Typed publishers: the payload is the messages codec, the encoding names the schema.
//!
//! Every publisher is a zenoh-ext advanced publisher: it numbers its samples, keeps the last
//! ones in a cache that subscribers query when they join late or recover from a cut link, and
//! sends a heartbeat with its newest sequence number, so that a subscriber notices a loss even
//! when nothing new is published.

use crate::error::BusError;
use geomag_messages::{codec, Message};
use std::collections::HashMap;
use std::marker::PhantomData;
use std::time::Duration;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

/// How much of its stream each publisher keeps for subscribers that recover: a number of
/// samples per key, or a span of the stream's time that each publisher turns into its own
/// count from its stream's period (an hour is 60 batches of a minute, a few matrices).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cache {
    /// Samples per key (0: no cache, nothing can be recovered).
    Samples(usize),
    /// At least this span of each stream.
    Span(Duration),
}

impl std::str::FromStr for Cache {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        if let Ok(samples) = text.parse::<usize>() {
            return Ok(Cache::Samples(samples));
        }
        match geomag_messages::time::parse_duration(text) {
            Ok(ns) if ns > 0 => Ok(Cache::Span(Duration::from_nanos(ns as u64))),
            _ => Err(format!(
                "expected a number of samples (3600) or a duration (1h, 90m), got {text:?}"
            )),
        }
    }
}

/// What a publisher keeps so that subscribers can recover what a router restart or a cut link
/// lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    /// The cache of each key.
    pub cache: Cache,
    /// Period of the heartbeat announcing the newest sequence number (`None`: no heartbeat; a
    /// loss is then noticed only when the next sample arrives).
    pub heartbeat: Option<Duration>,
}

impl Retention {
    /// The default cache: an hour of 1 Hz samples per key.
    pub const DEFAULT_CACHE: Cache = Cache::Samples(3600);
    /// The default heartbeat period.
    pub const DEFAULT_HEARTBEAT: Duration = Duration::from_secs(1);
    /// The fewest samples a span keeps on a key: a slow stream's last few (matrices, alerts),
    /// and any stream whose period is not known.
    pub const FEWEST_SAMPLES: usize = 4;

    /// The samples to keep on a key whose messages come every `period` (`None`: not known):
    /// a count as given, or enough for the span (at least [`Retention::FEWEST_SAMPLES`]).
    pub fn samples_for(&self, period: Option<Duration>) -> usize {
        match self.cache {
            Cache::Samples(samples) => samples,
            Cache::Span(span) => match period {
                Some(period) if !period.is_zero() => {
                    let samples = span.as_nanos().div_ceil(period.as_nanos());
                    usize::try_from(samples)
                        .unwrap_or(usize::MAX)
                        .max(Retention::FEWEST_SAMPLES)
                }
                _ => Retention::FEWEST_SAMPLES,
            },
        }
    }
}

impl Default for Retention {
    fn default() -> Self {
        Retention {
            cache: Retention::DEFAULT_CACHE,
            heartbeat: Some(Retention::DEFAULT_HEARTBEAT),
        }
    }
}

/// Yields once after a put. Delivered in-process, a put runs the subscribers' callbacks on this
/// worker and wakes their consumers into its LIFO slot, which other workers never steal. If the
/// next put then blocked on a subscriber's lock (held by a callback waiting for room in that
/// consumer's full queue), the consumer would never run: yielding lets it drain first.
async fn let_woken_consumers_run() {
    tokio::task::yield_now().await;
}

/// Polls `condition` every 20 ms until it holds or `timeout` passes; whether it held. The one
/// way to wait for a route (a matching subscriber) to exist, for every kind of publisher.
pub async fn wait_until<F>(timeout: Duration, mut condition: impl FnMut() -> F) -> bool
where
    F: std::future::Future<Output = bool>,
{
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if condition().await {
            return true;
        }
        if tokio::time::Instant::now() >= deadline {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits until at least one subscriber matches `publisher`, or `timeout` passes; whether one
/// did.
async fn wait_for_matching(publisher: &AdvancedPublisher<'static>, timeout: Duration) -> bool {
    wait_until(timeout, || async {
        publisher
            .matching_status()
            .await
            .is_ok_and(|s| s.matching())
    })
    .await
}

/// Declares an advanced publisher on `key` with blocking congestion control, caching
/// `cache_samples` samples.
async fn declare_advanced(
    session: &zenoh::Session,
    key: &str,
    encoding: Encoding,
    cache_samples: usize,
    heartbeat: Option<Duration>,
) -> Result<AdvancedPublisher<'static>, BusError> {
    let mut builder = session
        .declare_publisher(key.to_string())
        .congestion_control(CongestionControl::Block)
        .encoding(encoding)
        .publisher_detection();
    if cache_samples > 0 {
        builder = builder.cache(CacheConfig::default().max_samples(cache_samples));
    }
    let miss_detection = match heartbeat {
        Some(period) => MissDetectionConfig::default().heartbeat(period),
        None => MissDetectionConfig::default(),
    };
    builder
        .sample_miss_detection(miss_detection)
        .await
        .map_err(|e| BusError::Zenoh {
            what: "publisher declaration",
            key: key.to_string(),
            reason: e.to_string(),
        })
}

/// The zenoh encoding of a message type: `application/octet-stream;geomag/<Type>/<version>`.
pub fn encoding_of<M: Message>() -> Encoding {
    Encoding::APPLICATION_OCTET_STREAM.with_schema(M::schema())
}

/// A publisher of one message type on one key. Puts block under congestion: no sample is
/// silently dropped.
pub struct TypedPublisher<M> {
    key: String,
    inner: AdvancedPublisher<'static>,
    buffer: Vec<u8>,
    _message: PhantomData<fn(M)>,
}

impl<M: Message> TypedPublisher<M> {
    /// Declares a publisher on `key` whose messages come every `period` (`None`: not known),
    /// keeping what `retention` says of such a stream.
    ///
    /// # Errors
    /// [`BusError::Zenoh`] when the declaration fails.
    pub async fn declare(
        session: &zenoh::Session,
        key: String,
        retention: Retention,
        period: Option<Duration>,
    ) -> Result<Self, BusError> {
        let cache = retention.samples_for(period);
        let inner = declare_advanced(
            session,
            &key,
            encoding_of::<M>(),
            cache,
            retention.heartbeat,
        )
        .await?;
        Ok(TypedPublisher {
            key,
            inner,
            buffer: Vec::with_capacity(256),
            _message: PhantomData,
        })
    }

    /// The key published on.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Encodes and publishes a message.
    ///
    /// # Errors
    /// [`BusError`] when encoding or the put fails.
    pub async fn put(&mut self, message: &M) -> Result<(), BusError> {
        self.buffer.clear();
        codec::encode_into(message, &mut self.buffer)?;
        self.put_encoded(self.buffer.clone()).await
    }

    /// Publishes an already-encoded payload (replay forwards recorded bytes untouched).
    ///
    /// # Errors
    /// [`BusError::Zenoh`] when the put fails.
    pub async fn put_encoded(&self, payload: Vec<u8>) -> Result<(), BusError> {
        self.inner.put(payload).await.map_err(|e| BusError::Zenoh {
            what: "put",
            key: self.key.clone(),
            reason: e.to_string(),
        })?;
        let_woken_consumers_run().await;
        Ok(())
    }

    /// Waits until at least one subscriber matches, or the timeout passes; returns whether
    /// one did.
    pub async fn wait_for_subscriber(&self, timeout: std::time::Duration) -> bool {
        wait_for_matching(&self.inner, timeout).await
    }

    /// Whether a subscriber matches now.
    pub async fn is_matched(&self) -> bool {
        self.inner
            .matching_status()
            .await
            .is_ok_and(|s| s.matching())
    }
}

/// The period of a stream, told by one of its messages (the time a batch covers).
pub type PeriodOf<M> = fn(&M) -> Option<Duration>;

/// Publishers of one type on many keys, declared on first use: the message encoded, then
/// published through a [`RawPublishers`] with its type's encoding.
pub struct Publishers<M> {
    raw: RawPublishers,
    /// The period of each key's stream, from its first message (none: not known).
    period_of: Option<PeriodOf<M>>,
    buffer: Vec<u8>,
    _message: PhantomData<fn(M)>,
}

impl<M: Message> Publishers<M> {
    /// An empty set on `session`, each publisher keeping what `retention` says.
    pub fn new(session: &zenoh::Session, retention: Retention) -> Self {
        Publishers {
            raw: RawPublishers::new(session, retention),
            period_of: None,
            buffer: Vec::with_capacity(256),
            _message: PhantomData,
        }
    }

    /// Whether a subscriber ever matched one of the keys published: when it was first
    /// published (with [`Publishers::waiting_for_subscriber`]) or now.
    pub async fn ever_matched(&self) -> bool {
        self.raw.ever_matched().await
    }

    /// Before the first put on a new key, wait up to `timeout` for a subscriber to match (see
    /// [`RawPublishers::waiting_for_subscriber`]).
    pub fn waiting_for_subscriber(mut self, timeout: Option<std::time::Duration>) -> Self {
        self.raw = self.raw.waiting_for_subscriber(timeout);
        self
    }

    /// Each key's stream period, from its first message: a cache given as a span keeps that
    /// many of its messages (without it, [`Retention::FEWEST_SAMPLES`]).
    pub fn with_period(mut self, period_of: PeriodOf<M>) -> Self {
        self.period_of = Some(period_of);
        self
    }

    /// Publishes a message on the key derived from its ids.
    ///
    /// # Errors
    /// [`BusError`] when the declaration, encoding or put fails.
    pub async fn put(&mut self, message: &M) -> Result<(), BusError> {
        self.put_on(message.topic().key(), message).await
    }

    /// Publishes a message on `key` (a type published on more than one topic: corrected
    /// batches on `corrected` and on `minute`).
    ///
    /// # Errors
    /// [`BusError`] when the declaration, encoding or put fails.
    pub async fn put_on(&mut self, key: String, message: &M) -> Result<(), BusError> {
        let period = self.period_of.and_then(|period_of| period_of(message));
        self.buffer.clear();
        codec::encode_into(message, &mut self.buffer)?;
        self.raw
            .put_with(&key, encoding_of::<M>, period, self.buffer.clone())
            .await
    }
}

/// Publishers of already-encoded payloads on many keys, each with the encoding of its schema
/// (replay forwards recorded bytes untouched), declared on first use.
pub struct RawPublishers {
    session: zenoh::Session,
    retention: Retention,
    /// The period of each key's stream (a key not listed: not known).
    periods: HashMap<String, Duration>,
    by_key: HashMap<String, AdvancedPublisher<'static>>,
    wait_for_subscriber: Option<std::time::Duration>,
    /// Whether a subscriber matched one of the keys when it was first published.
    matched: bool,
}

impl RawPublishers {
    /// An empty set on `session`, each publisher keeping what `retention` says.
    pub fn new(session: &zenoh::Session, retention: Retention) -> Self {
        RawPublishers {
            session: session.clone(),
            retention,
            periods: HashMap::new(),
            by_key: HashMap::new(),
            wait_for_subscriber: None,
            matched: false,
        }
    }

    /// Whether a subscriber ever matched one of the keys published: when it was first
    /// published (with [`RawPublishers::waiting_for_subscriber`]) or now.
    pub async fn ever_matched(&self) -> bool {
        if self.matched {
            return true;
        }
        for publisher in self.by_key.values() {
            if publisher
                .matching_status()
                .await
                .is_ok_and(|s| s.matching())
            {
                return true;
            }
        }
        false
    }

    /// Before the first put on a new key, wait up to `timeout` for a subscriber to match: a
    /// session just opened learns of remote subscribers a moment later, and a sample put before
    /// that goes nowhere (and a subscriber that sees this publisher's next one first does not
    /// ask its cache for it).
    pub fn waiting_for_subscriber(mut self, timeout: Option<std::time::Duration>) -> Self {
        self.wait_for_subscriber = timeout;
        self
    }

    /// The period of each key's stream: a cache given as a span keeps that many of its
    /// messages (a key not listed: [`Retention::FEWEST_SAMPLES`]).
    pub fn with_periods(mut self, periods: HashMap<String, Duration>) -> Self {
        self.periods = periods;
        self
    }

    /// Publishes `payload` on `key` with encoding `application/octet-stream;<schema>`.
    ///
    /// # Errors
    /// [`BusError::Zenoh`] when the declaration or put fails.
    pub async fn put(&mut self, key: &str, schema: &str, payload: Vec<u8>) -> Result<(), BusError> {
        let period = self.periods.get(key).copied();
        let encoding = || Encoding::APPLICATION_OCTET_STREAM.with_schema(schema.to_string());
        self.put_with(key, encoding, period, payload).await
    }

    /// Publishes `payload` on `key`, declaring its publisher first when new: with `encoding`,
    /// the cache of a stream of `period`, and the wait for a subscriber.
    async fn put_with(
        &mut self,
        key: &str,
        encoding: impl FnOnce() -> Encoding,
        period: Option<Duration>,
        payload: Vec<u8>,
    ) -> Result<(), BusError> {
        if !self.by_key.contains_key(key) {
            let cache = self.retention.samples_for(period);
            let publisher = declare_advanced(
                &self.session,
                key,
                encoding(),
                cache,
                self.retention.heartbeat,
            )
            .await?;
            if let Some(timeout) = self.wait_for_subscriber {
                if wait_for_matching(&publisher, timeout).await {
                    self.matched = true;
                } else {
                    tracing::warn!(key, "no subscriber after {timeout:?}; publishing anyway");
                }
            }
            self.by_key.insert(key.to_string(), publisher);
        }
        let publisher = &self.by_key[key];
        publisher.put(payload).await.map_err(|e| BusError::Zenoh {
            what: "put",
            key: key.to_string(),
            reason: e.to_string(),
        })?;
        let_woken_consumers_run().await;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bare_number_is_a_sample_count_and_a_duration_a_span() {
        assert_eq!("0".parse::<Cache>(), Ok(Cache::Samples(0)));
        assert_eq!("3600".parse::<Cache>(), Ok(Cache::Samples(3600)));
        assert_eq!(
            "1h".parse::<Cache>(),
            Ok(Cache::Span(Duration::from_secs(3600)))
        );
        assert!("0s".parse::<Cache>().is_err());
        assert!("an hour".parse::<Cache>().is_err());
    }

    #[test]
    fn each_publisher_turns_a_span_into_its_own_count() {
        let hour = Retention {
            cache: Cache::Span(Duration::from_secs(3600)),
            ..Retention::default()
        };
        let minute = Duration::from_secs(60);
        assert_eq!(hour.samples_for(Some(minute)), 60, "batches of a minute");
        assert_eq!(
            hour.samples_for(Some(Duration::from_secs(7))),
            515,
            "rounded up"
        );
        assert_eq!(
            hour.samples_for(Some(Duration::from_secs(1800))),
            Retention::FEWEST_SAMPLES,
            "a few of a slow stream"
        );
        assert_eq!(hour.samples_for(None), Retention::FEWEST_SAMPLES);
        let count = Retention::default();
        assert_eq!(
            count.samples_for(Some(minute)),
            3600,
            "a count stays a count"
        );
    }
}
