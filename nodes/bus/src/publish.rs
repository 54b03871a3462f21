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

/// What a publisher keeps so that subscribers can recover what a router restart or a cut link
/// lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    /// Samples kept per key (0: no cache, nothing can be recovered).
    pub cache_samples: usize,
    /// Period of the heartbeat announcing the newest sequence number (`None`: no heartbeat; a
    /// loss is then noticed only when the next sample arrives).
    pub heartbeat: Option<Duration>,
}

impl Retention {
    /// The default cache: an hour of 1 Hz samples per key.
    pub const DEFAULT_CACHE_SAMPLES: usize = 3600;
    /// The default heartbeat period.
    pub const DEFAULT_HEARTBEAT: Duration = Duration::from_secs(1);
}

impl Default for Retention {
    fn default() -> Self {
        Retention {
            cache_samples: Retention::DEFAULT_CACHE_SAMPLES,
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

/// Declares an advanced publisher on `key` with blocking congestion control.
async fn declare_advanced(
    session: &zenoh::Session,
    key: &str,
    encoding: Encoding,
    retention: Retention,
) -> Result<AdvancedPublisher<'static>, BusError> {
    let mut builder = session
        .declare_publisher(key.to_string())
        .congestion_control(CongestionControl::Block)
        .encoding(encoding)
        .publisher_detection();
    if retention.cache_samples > 0 {
        builder = builder.cache(CacheConfig::default().max_samples(retention.cache_samples));
    }
    let miss_detection = match retention.heartbeat {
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
    /// Declares a publisher on `key`.
    ///
    /// # Errors
    /// [`BusError::Zenoh`] when the declaration fails.
    pub async fn declare(
        session: &zenoh::Session,
        key: String,
        retention: Retention,
    ) -> Result<Self, BusError> {
        let inner = declare_advanced(session, &key, encoding_of::<M>(), retention).await?;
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

/// Publishers of one type on many keys, declared on first use.
pub struct Publishers<M> {
    session: zenoh::Session,
    retention: Retention,
    by_key: HashMap<String, TypedPublisher<M>>,
    wait_for_subscriber: Option<std::time::Duration>,
    /// Whether a subscriber matched one of the keys when it was first published.
    matched: bool,
}

impl<M: Message> Publishers<M> {
    /// An empty set on `session`, each publisher keeping what `retention` says.
    pub fn new(session: &zenoh::Session, retention: Retention) -> Self {
        Publishers {
            session: session.clone(),
            retention,
            by_key: HashMap::new(),
            wait_for_subscriber: None,
            matched: false,
        }
    }

    /// Whether a subscriber ever matched one of the keys published: when it was first
    /// published (with [`Publishers::waiting_for_subscriber`]) or now.
    pub async fn ever_matched(&self) -> bool {
        if self.matched {
            return true;
        }
        for publisher in self.by_key.values() {
            if publisher.is_matched().await {
                return true;
            }
        }
        false
    }

    /// Before the first put on a new key, wait up to `timeout` for a subscriber to match.
    pub fn waiting_for_subscriber(mut self, timeout: Option<std::time::Duration>) -> Self {
        self.wait_for_subscriber = timeout;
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
        if !self.by_key.contains_key(&key) {
            let publisher =
                TypedPublisher::declare(&self.session, key.clone(), self.retention).await?;
            if let Some(timeout) = self.wait_for_subscriber {
                if publisher.wait_for_subscriber(timeout).await {
                    self.matched = true;
                } else {
                    tracing::warn!(key = %key, "no subscriber after {timeout:?}; publishing anyway");
                }
            }
            self.by_key.insert(key.clone(), publisher);
        }
        self.by_key
            .get_mut(&key)
            .expect("declared above")
            .put(message)
            .await
    }
}

/// Publishers of already-encoded payloads on many keys, each with the encoding of its schema
/// (replay forwards recorded bytes untouched).
pub struct RawPublishers {
    session: zenoh::Session,
    retention: Retention,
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

    /// Publishes `payload` on `key` with encoding `application/octet-stream;<schema>`.
    ///
    /// # Errors
    /// [`BusError::Zenoh`] when the declaration or put fails.
    pub async fn put(&mut self, key: &str, schema: &str, payload: Vec<u8>) -> Result<(), BusError> {
        if !self.by_key.contains_key(key) {
            let encoding = Encoding::APPLICATION_OCTET_STREAM.with_schema(schema.to_string());
            let publisher = declare_advanced(&self.session, key, encoding, self.retention).await?;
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
