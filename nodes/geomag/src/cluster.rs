//! `geomag status`: the live calibration nodes of a deployment, the stations each serves,
//! primary or standby, and each station's last matrix `seq` and corrected time, from their
//! liveliness tokens and the status queryable each node answers.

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

/// The rows of the deployment, ordered by station then node.
///
/// # Errors
/// A query could not be sent.
pub async fn rows(session: &zenoh::Session, timeout: Duration) -> Result<Vec<Row>> {
    let mut tokens: BTreeMap<(String, String), Role> = BTreeMap::new();
    for chunk in ["@calibrate", "@standby"] {
        let key = format!("geomag/*/{chunk}/*");
        let replies = session
            .liveliness()
            .get(key.clone())
            .timeout(timeout)
            .await
            .map_err(|e| anyhow!("liveliness query {key}: {e}"))?;
        while let Ok(reply) = replies.recv_async().await {
            if let Some((station, role, node)) = reply
                .result()
                .ok()
                .and_then(|s| parse_token(s.key_expr().as_str()))
            {
                tokens.insert((station, node), role);
            }
        }
    }
    let mut answers: BTreeMap<String, NodeStatus> = BTreeMap::new();
    let replies = session
        .get("geomag/@status/calibrate/*")
        .timeout(timeout)
        .await
        .map_err(|e| anyhow!("status query: {e}"))?;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let text = sample.payload().try_to_string().unwrap_or_default();
        match serde_json::from_str::<NodeStatus>(&text) {
            Ok(status) => {
                answers.insert(status.node.clone(), status);
            }
            Err(e) => {
                tracing::warn!(key = %sample.key_expr(), "a status reply not understood: {e}")
            }
        }
    }
    Ok(tokens
        .into_iter()
        .map(|((station, node), role)| {
            let status = answers
                .get(&node)
                .and_then(|a| a.stations.get(&station))
                .cloned();
            Row {
                node,
                station,
                role,
                status,
            }
        })
        .collect())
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
