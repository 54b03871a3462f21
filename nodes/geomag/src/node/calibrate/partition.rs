//! The calibration node's place among others (the shell of [`super::claims`]): its liveliness
//! tokens per station, the other nodes' tokens as they come and go, the outputs other nodes
//! publish (what a standby need not publish again), and the `geomag/@status/calibrate/<node>`
//! queryable `geomag status` asks.

use super::claims::{self, output_hash, Change, Role};
use anyhow::{anyhow, Result};
use geomag_calibration::Output;
use geomag_messages::{codec, Alert, AlertKind, Severity};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use zenoh::liveliness::LivelinessToken;
use zenoh::sample::SampleKind;

/// The key of a node's status queryable.
pub fn status_key(node: &str) -> String {
    format!("geomag/@status/calibrate/{node}")
}

/// The key of a node's state queryable: its `--state` bytes, for a standby catching up.
pub fn state_key(node: &str) -> String {
    format!("geomag/@state/calibrate/{node}")
}

/// The state queryables of every calibration node.
pub const STATES: &str = "geomag/@state/calibrate/*";

/// What `geomag status` is told of one station.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StationStatus {
    /// `primary` or `standby`.
    pub role: String,
    /// The last matrix `seq` computed (published, for a primary).
    pub matrix_seq: Option<u64>,
    /// The last corrected sample computed (ns).
    pub corrected_until_ns: Option<i64>,
    /// Outputs kept while standing by (not published by the primary yet).
    pub kept: usize,
}

/// A node's answer to `geomag status`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NodeStatus {
    /// The node id.
    pub node: String,
    /// Started with `--standby`.
    pub standby: bool,
    /// Per station.
    pub stations: BTreeMap<String, StationStatus>,
}

/// The node's tokens, the others', and the outputs it watches.
pub struct Partition {
    session: zenoh::Session,
    node: String,
    tokens: HashMap<String, LivelinessToken>,
    token_events: tokio::sync::Mutex<tokio::sync::mpsc::UnboundedReceiver<(String, bool)>>,
    _token_subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    /// Other nodes' outputs on the bus (the primary's, for a standby): key and hash.
    published: tokio::sync::Mutex<tokio::sync::mpsc::UnboundedReceiver<(String, u64)>>,
    _output_subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    status: Arc<Mutex<NodeStatus>>,
    _queryable: zenoh::query::Queryable<()>,
    /// Queries for the node's state, answered by the node's loop (which owns the state).
    state_queries: tokio::sync::Mutex<tokio::sync::mpsc::UnboundedReceiver<zenoh::query::Query>>,
    _state_queryable: zenoh::query::Queryable<()>,
}

fn zenoh_error(what: &'static str, key: &str) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    let key = key.to_string();
    move |e| anyhow!("{what} on {key}: {e}")
}

impl Partition {
    /// Watches the tokens and outputs of the stations `stations` (key chunk patterns) and
    /// answers status queries for node `node`.
    ///
    /// # Errors
    /// A declaration failed.
    pub async fn declare(
        session: &zenoh::Session,
        stations: &[&str],
        node: &str,
        standby: bool,
    ) -> Result<Partition> {
        let (sender, token_events) = tokio::sync::mpsc::unbounded_channel();
        let mut subscribers = Vec::new();
        let token_keys = stations.iter().flat_map(|s| {
            [Role::Primary, Role::Standby].map(|r| format!("geomag/{s}/{}/*", r.token_chunk()))
        });
        for key in token_keys {
            let sender = sender.clone();
            let subscriber = session
                .liveliness()
                .declare_subscriber(key.clone())
                .history(true)
                .callback(move |sample| {
                    let alive = sample.kind() == SampleKind::Put;
                    let _ = sender.send((sample.key_expr().as_str().to_string(), alive));
                })
                .await
                .map_err(zenoh_error("liveliness subscriber", &key))?;
            subscribers.push(subscriber);
        }
        // Other nodes' outputs only (this node's own are not delivered back): their keys and
        // hashes, all a standby needs to know what not to publish again.
        let (published_sender, published) = tokio::sync::mpsc::unbounded_channel();
        let mut output_subscribers = Vec::new();
        for key in stations.iter().flat_map(|s| {
            [
                format!("geomag/{s}/calibration/*/*"),
                format!("geomag/{s}/corrected/*"),
                format!("geomag/{s}/minute/*"),
            ]
        }) {
            let sender = published_sender.clone();
            let subscriber = session
                .declare_subscriber(key.clone())
                .allowed_origin(zenoh::sample::Locality::Remote)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str();
                    let hash = output_hash(key, &sample.payload().to_bytes());
                    let _ = sender.send((key.to_string(), hash));
                })
                .await
                .map_err(zenoh_error("output subscriber", &key))?;
            output_subscribers.push(subscriber);
        }
        let status = Arc::new(Mutex::new(NodeStatus {
            node: node.to_string(),
            standby,
            stations: BTreeMap::new(),
        }));
        let key = status_key(node);
        let answer = status.clone();
        let reply_key = key.clone();
        let queryable = session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let text = answer
                    .lock()
                    .map(|s| serde_json::to_string(&*s).expect("the status serialises"))
                    .unwrap_or_default();
                let _ = zenoh::Wait::wait(query.reply(reply_key.clone(), text));
            })
            .await
            .map_err(zenoh_error("status queryable", &key))?;
        let (state_sender, state_queries) = tokio::sync::mpsc::unbounded_channel();
        let key = state_key(node);
        let state_queryable = session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let _ = state_sender.send(query);
            })
            .await
            .map_err(zenoh_error("state queryable", &key))?;
        Ok(Partition {
            session: session.clone(),
            node: node.to_string(),
            tokens: HashMap::new(),
            token_events: tokio::sync::Mutex::new(token_events),
            _token_subscribers: subscribers,
            published: tokio::sync::Mutex::new(published),
            _output_subscribers: output_subscribers,
            status,
            _queryable: queryable,
            state_queries: tokio::sync::Mutex::new(state_queries),
            _state_queryable: state_queryable,
        })
    }

    /// The next query for this node's state.
    pub async fn next_state_query(&self) -> Option<zenoh::query::Query> {
        self.state_queries.lock().await.recv().await
    }

    /// Answers a state query with `state` (the node's `--state` bytes).
    pub async fn answer_state(&self, query: zenoh::query::Query, state: Vec<u8>) {
        if let Err(e) = query.reply(state_key(&self.node), state).await {
            tracing::warn!(node = %self.node, "answering a state query: {e}");
        }
    }

    /// The next change of another node's token: (station, node, role, alive).
    pub async fn next_token(&self) -> Option<(String, String, Role, bool)> {
        loop {
            let (key, alive) = self.token_events.lock().await.recv().await?;
            if let Some((station, role, node)) = claims::parse_token(&key) {
                return Some((station, node, role, alive));
            }
        }
    }

    /// The next output another node published: its key and hash.
    pub async fn next_published(&self) -> Option<(String, u64)> {
        self.published.lock().await.recv().await
    }

    /// Applies a change of claims: the station's token for its new role; with `alert`, the
    /// alert that says so (a yield, a takeover: logged as it is published), else a log line.
    ///
    /// # Errors
    /// The token declaration failed.
    pub async fn apply(&mut self, change: &Change, alert: bool) -> Result<Option<Alert>> {
        let Change::Serve {
            station,
            role,
            reason,
        } = change;
        self.tokens.remove(station);
        let key = claims::token_key(station, *role, &self.node);
        let token = self
            .session
            .liveliness()
            .declare_token(key.clone())
            .await
            .map_err(zenoh_error("liveliness token", &key))?;
        self.tokens.insert(station.clone(), token);
        if let Ok(mut status) = self.status.lock() {
            status.stations.entry(station.clone()).or_default().role = role.as_str().to_string();
        }
        if !alert {
            tracing::info!(station = %station, node = %self.node, "{reason}");
            return Ok(None);
        }
        Ok(Some(Alert {
            station: station.clone(),
            sensor: None,
            node: Some("calibrate".to_string()),
            stream: None,
            t_ns: super::super::wall_clock_ns(),
            kind: AlertKind::Claim,
            severity: Severity::Warning,
            size: 0.0,
            span_ns: None,
            confidence: 1.0,
            cleared: false,
            text: reason.clone(),
        }))
    }

    /// Notes an output computed for the status: a matrix's seq, a corrected batch's last
    /// instant, with the outputs kept for the station (other outputs change nothing here).
    pub fn computed(&self, station: &str, output: &Output, kept: usize) {
        let (seq, until) = match output {
            Output::Matrix(m) => (Some(m.seq), None),
            Output::Corrected(c) => (None, c.samples.last().map(|s| s.t_ns)),
            _ => return,
        };
        let Ok(mut status) = self.status.lock() else {
            return;
        };
        let entry = match status.stations.get_mut(station) {
            Some(entry) => entry,
            None => status.stations.entry(station.to_string()).or_default(),
        };
        if seq.is_some() {
            entry.matrix_seq = seq;
        }
        if until.is_some() {
            entry.corrected_until_ns = until;
        }
        entry.kept = kept;
    }
}

/// The hash a standby compares an output by: its key and encoded bytes.
pub fn hash_of(output: &Output) -> (String, u64) {
    let key = output.topic().key();
    let bytes = match output {
        Output::Matrix(m) => codec::encode(m),
        Output::Baseline(b) => codec::encode(b),
        Output::Diagnostic(d) => codec::encode(d),
        Output::Corrected(c) | Output::Minute(c) => codec::encode(c),
        Output::Alert(a) => codec::encode(a),
    }
    .unwrap_or_default();
    let hash = output_hash(&key, &bytes);
    (key, hash)
}

/// The station chunk of a geomag key (`geomag/<station>/…`), without parsing the rest: read
/// for every input and every output seen.
pub fn station_of(key: &str) -> Option<&str> {
    key.strip_prefix("geomag/")?.split('/').next()
}
