//! `geomag status`: the live calibration nodes of a deployment, the stations each serves,
//! primary or standby, and each station's last matrix `seq` and corrected time, from their
//! liveliness tokens and the status queryable each node answers.
//!
//! [`Survey`] is the pure part: what the rounds of queries have found, when they may stop, and
//! the rows; [`rows`] runs the rounds on a session.

use crate::node::calibrate::claims::{parse_token, Role};
use crate::node::calibrate::partition::{NodeStatus, StationStatus};
use anyhow::{anyhow, Result};
use clap::Args;
use geomag_bus::BusArgs;
use geomag_messages::time::format_iso;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::time::Duration;

/// Flags of `geomag status`.
#[derive(Debug, Clone, Args)]
pub struct StatusFlags {
    /// How long to wait for the nodes' answers.
    #[arg(long, default_value = "2s", value_name = "DURATION")]
    pub timeout: crate::flag::Span,
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// One row: a node serving a station.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// The node id.
    pub node: String,
    /// The station.
    pub station: String,
    /// Its role, from its token.
    pub role: Role,
    /// What the node says of the station (none: it did not answer).
    pub status: Option<StationStatus>,
}

/// What `geomag status` has learnt so far: the tokens seen and the nodes' answers.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Survey {
    /// (station, node) → role, from the liveliness tokens.
    pub tokens: BTreeMap<(String, String), Role>,
    /// Node id → its answer.
    pub answers: BTreeMap<String, NodeStatus>,
    /// The zenoh ids of the peers and routers the session is linked to (in peer mode, links to
    /// the peers gossip names come up after the first).
    pub links: std::collections::BTreeSet<String>,
}

impl Survey {
    /// Notes a liveliness token's key (other keys are ignored).
    pub fn token(&mut self, key: &str) {
        if let Some((station, role, node)) = parse_token(key) {
            self.tokens.insert((station, node), role);
        }
    }

    /// The nodes that hold a token and have not answered.
    pub fn unanswered(&self) -> Vec<String> {
        let mut nodes: Vec<String> = self
            .tokens
            .keys()
            .map(|(_, node)| node.clone())
            .filter(|node| !self.answers.contains_key(node))
            .collect();
        nodes.dedup();
        nodes
    }

    /// Whether another round can stop here: every node seen (by token or answer) answered,
    /// and the round before saw the same nodes over the same links (`previous`).
    pub fn settled(&self, previous: &Survey) -> bool {
        self.unanswered().is_empty() && self == previous
    }

    /// The rows, ordered by station then node: one per token, and one per station a node
    /// answered for whose token was not seen (its role from the answer).
    pub fn rows(&self) -> Vec<Row> {
        let mut rows: BTreeMap<(String, String), Row> = BTreeMap::new();
        for ((station, node), role) in &self.tokens {
            let status = self
                .answers
                .get(node)
                .and_then(|a| a.stations.get(station))
                .cloned();
            rows.insert(
                (station.clone(), node.clone()),
                Row {
                    node: node.clone(),
                    station: station.clone(),
                    role: *role,
                    status,
                },
            );
        }
        for (node, answer) in &self.answers {
            for (station, status) in &answer.stations {
                let role = match status.role.as_str() {
                    "primary" => Role::Primary,
                    "standby" => Role::Standby,
                    _ => continue,
                };
                rows.entry((station.clone(), node.clone()))
                    .or_insert_with(|| Row {
                        node: node.clone(),
                        station: station.clone(),
                        role,
                        status: Some(status.clone()),
                    });
            }
        }
        rows.into_values().collect()
    }
}

/// The token keys `geomag status` looks for.
const TOKENS: [&str; 2] = ["geomag/*/@calibrate/*", "geomag/*/@standby/*"];

/// How long a round waits for its replies, at most: a round ends when its queries' replies are
/// complete, which is at once on a loopback link.
const ROUND: Duration = Duration::from_millis(500);

/// The pause between two rounds: time for the links and declarations a round may have missed.
const BETWEEN_ROUNDS: Duration = Duration::from_millis(100);

/// The rows of the deployment, ordered by station then node.
///
/// The tokens come from a liveliness subscription (the tokens the session is told of as its
/// links come up, and later ones) and from liveliness queries; the answers from the status
/// queryables. Rounds of queries go on until a round finds what the one before found with
/// every node answered, or `timeout` has passed: a node that still has not answered is listed
/// `(no answer)`, never left out.
///
/// # Errors
/// A query could not be sent.
pub async fn rows(session: &zenoh::Session, timeout: Duration) -> Result<Vec<Row>> {
    let deadline = tokio::time::Instant::now() + timeout;
    let (sender, mut pushed) = tokio::sync::mpsc::unbounded_channel::<String>();
    let mut subscribers = Vec::new();
    for key in TOKENS {
        let sender = sender.clone();
        let subscriber = session
            .liveliness()
            .declare_subscriber(key)
            .history(true)
            .callback(move |sample| {
                if sample.kind() == zenoh::sample::SampleKind::Put {
                    let _ = sender.send(sample.key_expr().as_str().to_string());
                }
            })
            .await
            .map_err(|e| anyhow!("liveliness subscriber {key}: {e}"))?;
        subscribers.push(subscriber);
    }
    let mut survey = Survey::default();
    let mut previous: Option<Survey> = None;
    loop {
        let now = tokio::time::Instant::now();
        let wait = deadline.saturating_duration_since(now).min(ROUND);
        if wait.is_zero() {
            break;
        }
        round(session, &mut survey, wait).await?;
        while let Ok(key) = pushed.try_recv() {
            survey.token(&key);
        }
        let info = session.info();
        survey.links = info.peers_zid().await.map(|z| z.to_string()).collect();
        survey
            .links
            .extend(info.routers_zid().await.map(|z| z.to_string()));
        if previous.as_ref().is_some_and(|p| survey.settled(p)) {
            break;
        }
        previous = Some(survey.clone());
        tokio::time::sleep(BETWEEN_ROUNDS.min(deadline.saturating_duration_since(now))).await;
    }
    drop(subscribers);
    for node in survey.unanswered() {
        tracing::warn!(node, "no answer to the status query within {timeout:?}");
    }
    Ok(survey.rows())
}

/// One round: the liveliness queries and the status query, their replies into `survey`.
async fn round(session: &zenoh::Session, survey: &mut Survey, wait: Duration) -> Result<()> {
    for key in TOKENS {
        let replies = session
            .liveliness()
            .get(key)
            .timeout(wait)
            .await
            .map_err(|e| anyhow!("liveliness query {key}: {e}"))?;
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                survey.token(sample.key_expr().as_str());
            }
        }
    }
    let replies = session
        .get("geomag/@status/calibrate/*")
        .consolidation(zenoh::query::ConsolidationMode::None)
        .target(zenoh::query::QueryTarget::All)
        .timeout(wait)
        .await
        .map_err(|e| anyhow!("status query: {e}"))?;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let text = sample.payload().try_to_string().unwrap_or_default();
        match serde_json::from_str::<NodeStatus>(&text) {
            Ok(status) => {
                survey.answers.insert(status.node.clone(), status);
            }
            Err(e) => {
                tracing::warn!(key = %sample.key_expr(), "a status reply not understood: {e}")
            }
        }
    }
    Ok(())
}

/// The table `geomag status` prints.
pub fn render(rows: &[Row]) -> String {
    let mut out = String::new();
    if rows.is_empty() {
        out.push_str("No calibration node on the bus.\n");
        return out;
    }
    let _ = writeln!(
        out,
        "{:<8} {:<20} {:<8} {:>10}  {:<24} {:>6}",
        "station", "node", "role", "matrix seq", "corrected until", "kept"
    );
    for row in rows {
        let (seq, until, kept) = match &row.status {
            Some(s) => (
                s.matrix_seq.map_or("-".to_string(), |q| q.to_string()),
                s.corrected_until_ns.map_or("-".to_string(), format_iso),
                s.kept.to_string(),
            ),
            None => ("?".into(), "(no answer)".into(), "?".into()),
        };
        let _ = writeln!(
            out,
            "{:<8} {:<20} {:<8} {:>10}  {:<24} {:>6}",
            row.station,
            row.node,
            row.role.as_str(),
            seq,
            until,
            kept
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(node: &str, station: &str, role: &str) -> NodeStatus {
        NodeStatus {
            node: node.into(),
            standby: role == "standby",
            stations: [(
                station.to_string(),
                StationStatus {
                    role: role.into(),
                    ..StationStatus::default()
                },
            )]
            .into(),
        }
    }

    #[test]
    fn a_survey_settles_once_every_node_answered_twice_alike() {
        let mut first = Survey::default();
        first.token("geomag/DOU/@calibrate/a");
        first.token("geomag/DOU/@standby/b");
        first.token("geomag/DOU/variometer/L1");
        assert_eq!(first.tokens.len(), 2, "tokens only");
        assert_eq!(first.unanswered(), ["a", "b"]);
        let rows = first.rows();
        assert_eq!(rows.len(), 2, "a node that did not answer is listed");
        assert!(rows.iter().all(|r| r.status.is_none()));

        let mut second = first.clone();
        second
            .answers
            .insert("a".into(), answer("a", "DOU", "primary"));
        assert!(!second.settled(&first), "b has not answered");
        second
            .answers
            .insert("b".into(), answer("b", "DOU", "standby"));
        assert!(!second.settled(&first), "the round before saw less");
        let third = second.clone();
        assert!(third.settled(&second));
        assert!(
            Survey::default().settled(&Survey::default()),
            "nobody, twice"
        );
        let mut linked = third.clone();
        linked.links.insert("c0ffee".into());
        assert!(!linked.settled(&third), "a new link: its tokens may follow");
    }

    #[test]
    fn a_node_that_answered_is_listed_without_its_token() {
        let mut survey = Survey::default();
        survey.token("geomag/DOU/@calibrate/a");
        survey
            .answers
            .insert("a".into(), answer("a", "DOU", "primary"));
        survey
            .answers
            .insert("b".into(), answer("b", "DOU", "standby"));
        let rows = survey.rows();
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[1].node.as_str(), rows[1].role), ("b", Role::Standby));
        assert!(rows.iter().all(|r| r.status.is_some()));
    }

    #[test]
    fn the_table_names_each_station_node_and_role() {
        let rows = [
            Row {
                node: "a".into(),
                station: "DOU".into(),
                role: Role::Primary,
                status: Some(StationStatus {
                    role: "primary".into(),
                    matrix_seq: Some(12),
                    corrected_until_ns: Some(1_748_736_000_000_000_000),
                    kept: 0,
                }),
            },
            Row {
                node: "b".into(),
                station: "DOU".into(),
                role: Role::Standby,
                status: None,
            },
        ];
        let text = render(&rows);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3, "{text}");
        assert!(lines[1].starts_with("DOU") && lines[1].contains("primary"));
        assert!(lines[1].contains("12") && lines[1].contains("2025-06-01T00:00:00Z"));
        assert!(lines[2].contains("standby") && lines[2].contains("(no answer)"));
        assert_eq!(render(&[]), "No calibration node on the bus.\n");
    }
}
