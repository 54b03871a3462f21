//! Which stations this calibration node publishes for, decided from the other nodes'
//! liveliness tokens, without I/O.
//!
//! A node serves a station as its **primary** (token `geomag/<station>/@calibrate/<node-id>`)
//! or **stands by** for it (`geomag/<station>/@standby/<node-id>`). Of two primaries of one
//! station the lower node id keeps it and the other yields; a new claim keeps its outputs until
//! it is confirmed (the shell waits long enough for the tokens to meet), so two primaries never
//! both publish for one station. A node standing by computes the same outputs as the primary
//! (determinism makes them byte-identical) and keeps those the primary has not published yet
//! (seen on the bus, compared by their bytes; an output of the primary also settles every older
//! one kept on its key); when the primary's token goes and no other primary or lower standby
//! is left, it takes the station over and publishes what it kept: subscribers see no gap and no
//! duplicate.

use std::collections::hash_map::DefaultHasher;
use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::hash::{Hash, Hasher};

/// The most outputs kept per station while standing by, and of the primary's output hashes
/// not yet matched: beyond it the oldest go (the primary is that far ahead or behind).
const KEPT_PER_STATION: usize = 8192;

/// How a node serves a station.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// It publishes the station's outputs.
    Primary,
    /// It computes them and keeps what the primary has not published.
    Standby,
}

impl Role {
    /// `primary` or `standby`.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Primary => "primary",
            Role::Standby => "standby",
        }
    }

    /// The token chunk: `@calibrate` or `@standby`.
    pub fn token_chunk(self) -> &'static str {
        match self {
            Role::Primary => "@calibrate",
            Role::Standby => "@standby",
        }
    }
}

/// The liveliness token of `node` serving `station` as `role`.
pub fn token_key(station: &str, role: Role, node: &str) -> String {
    format!("geomag/{station}/{}/{node}", role.token_chunk())
}

/// Reads a token key back: (station, role, node id).
pub fn parse_token(key: &str) -> Option<(String, Role, String)> {
    let chunks: Vec<&str> = key.split('/').collect();
    match chunks.as_slice() {
        ["geomag", station, "@calibrate", node] => {
            Some((station.to_string(), Role::Primary, node.to_string()))
        }
        ["geomag", station, "@standby", node] => {
            Some((station.to_string(), Role::Standby, node.to_string()))
        }
        _ => None,
    }
}

/// What the shell must do after a change of claims.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    /// Serve `station` as `role` from now on: declare that token, undeclare the other.
    Serve {
        /// The station.
        station: String,
        /// The new role.
        role: Role,
        /// Why, for the log and the alert.
        reason: String,
    },
}

/// One output kept while standing by: its key, its encoded bytes' hash, and the output.
#[derive(Debug)]
struct Kept<O> {
    key: String,
    hash: u64,
    output: O,
}

/// A station's claim.
#[derive(Debug)]
struct Station<O> {
    role: Role,
    /// A primary's claim has stood its wait (see [`Claims::confirm`]): it publishes.
    confirmed: bool,
    /// While standing by: outputs computed that the primary has not published, in order.
    kept: VecDeque<Kept<O>>,
    /// Hashes of the primary's outputs not (yet) computed here, per key.
    published: HashMap<String, VecDeque<u64>>,
}

/// A role with an order, for the sets of tokens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum RoleOrder {
    Primary,
    Standby,
}

impl From<Role> for RoleOrder {
    fn from(role: Role) -> Self {
        match role {
            Role::Primary => RoleOrder::Primary,
            Role::Standby => RoleOrder::Standby,
        }
    }
}

/// The claims of one node over the stations it has seen; `O` is the output type.
#[derive(Debug)]
pub struct Claims<O> {
    node: String,
    /// `--standby`: never claims a station another primary serves, nor one without a primary
    /// until one has served it and gone.
    standby: bool,
    stations: BTreeMap<String, Station<O>>,
    /// Other nodes' live tokens per station, seen or not yet: (node id, role).
    tokens: BTreeMap<String, BTreeSet<(String, RoleOrder)>>,
}

/// The hash outputs are compared by (the key and the encoded bytes).
pub fn output_hash(key: &str, bytes: &[u8]) -> u64 {
    let mut hasher = DefaultHasher::new();
    key.hash(&mut hasher);
    bytes.hash(&mut hasher);
    hasher.finish()
}

impl<O> Claims<O> {
    /// The claims of node `node` (`standby`: started with `--standby`).
    pub fn new(node: impl Into<String>, standby: bool) -> Claims<O> {
        Claims {
            node: node.into(),
            standby,
            stations: BTreeMap::new(),
            tokens: BTreeMap::new(),
        }
    }

    /// Started with `--standby`.
    pub fn standby(&self) -> bool {
        self.standby
    }

    /// The role for `station`, if the node has seen it.
    pub fn role(&self, station: &str) -> Option<Role> {
        self.stations.get(station).map(|s| s.role)
    }

    /// Whether the node publishes `station`'s outputs as they come: a station it serves with
    /// its claim confirmed, or one it has not seen.
    pub fn publishes(&self, station: &str) -> bool {
        self.stations
            .get(station)
            .is_none_or(|c| c.role == Role::Primary && c.confirmed)
    }

    /// The first input of `station`: the node claims it, or stands by, from the tokens it
    /// has seen (the liveliness subscription's history and changes; two nodes that claim at
    /// once meet through their tokens a moment later, and the higher id yields).
    pub fn first_seen(&mut self, station: &str) -> Option<Change> {
        if self.stations.contains_key(station) {
            return None;
        }
        let others = self.tokens.get(station).cloned().unwrap_or_default();
        let lower_primary = others
            .iter()
            .find(|(node, role)| *role == RoleOrder::Primary && (self.standby || *node < self.node))
            .map(|(node, _)| node.clone());
        let (role, reason) = match (&lower_primary, self.standby) {
            (Some(primary), _) => (
                Role::Standby,
                format!(
                    "{station} is served by node {primary}: {} stands by",
                    self.node
                ),
            ),
            (None, true) => (
                Role::Standby,
                format!(
                    "{station} has no primary yet: {} stands by (--standby)",
                    self.node
                ),
            ),
            (None, false) => (Role::Primary, format!("{} serves {station}", self.node)),
        };
        self.stations.insert(
            station.to_string(),
            Station {
                role,
                confirmed: false,
                kept: VecDeque::new(),
                published: HashMap::new(),
            },
        );
        Some(Change::Serve {
            station: station.to_string(),
            role,
            reason,
        })
    }

    /// Another node's token appeared (`alive`) or went: the node may yield the station or
    /// take it over. Returns the change and, on a takeover, the outputs kept to publish now.
    pub fn token(
        &mut self,
        station: &str,
        node: &str,
        role: Role,
        alive: bool,
    ) -> (Option<Change>, Vec<O>) {
        let me = self.node.clone();
        let standby_flag = self.standby;
        if node == me {
            return (None, Vec::new());
        }
        let others = self.tokens.entry(station.to_string()).or_default();
        let entry = (node.to_string(), RoleOrder::from(role));
        if alive {
            others.insert(entry);
        } else {
            others.remove(&entry);
        }
        let Some(claim) = self.stations.get_mut(station) else {
            return (None, Vec::new());
        };
        match claim.role {
            Role::Primary if alive && role == Role::Primary && *node < *me.as_str() => {
                claim.role = Role::Standby;
                let change = Change::Serve {
                    station: station.to_string(),
                    role: Role::Standby,
                    reason: format!(
                        "{station} is claimed by node {node} too, whose id is lower: {me} yields it and stands by"
                    ),
                };
                (Some(change), Vec::new())
            }
            Role::Standby if !alive => {
                let primaries = others.iter().any(|(_, r)| *r == RoleOrder::Primary);
                let lower_standby = others
                    .iter()
                    .any(|(n, r)| *r == RoleOrder::Standby && *n < me);
                // A --standby node takes over only from a primary that went.
                let took_over_from = (role == Role::Primary).then_some(node);
                if primaries || lower_standby || (standby_flag && took_over_from.is_none()) {
                    return (None, Vec::new());
                }
                claim.role = Role::Primary;
                claim.confirmed = true;
                claim.published.clear();
                // Taken, not drained: the queue's buffer goes with it.
                let kept: Vec<O> = std::mem::take(&mut claim.kept)
                    .into_iter()
                    .map(|k| k.output)
                    .collect();
                let change = Change::Serve {
                    station: station.to_string(),
                    role: Role::Primary,
                    reason: format!(
                        "the primary {node} of {station} is gone: {me} takes it over, publishing {} outputs it had not published",
                        kept.len()
                    ),
                };
                (Some(change), kept)
            }
            _ => (None, Vec::new()),
        }
    }

    /// An output of this node for `station` on `key` (encoded bytes hashed by
    /// [`output_hash`]): `Some` to publish it now, `None` when standing by (kept unless the
    /// primary published it already).
    pub fn gate(&mut self, station: &str, key: &str, hash: u64, output: O) -> Option<O> {
        let Some(claim) = self.stations.get_mut(station) else {
            return Some(output);
        };
        if claim.role == Role::Primary && claim.confirmed {
            return Some(output);
        }
        if let Some(published) = claim.published.get_mut(key) {
            if let Some(position) = published.iter().position(|h| *h == hash) {
                published.remove(position);
                // What this node kept on the key before it, the primary published too (or
                // before this node joined): not to be published again.
                claim.kept.retain(|k| k.key != key);
                return None;
            }
        }
        claim.kept.push_back(Kept {
            key: key.to_string(),
            hash,
            output,
        });
        // A standby's bound (the primary is that far ahead or behind); a claim waiting for
        // its confirmation keeps everything: it publishes it all a moment later.
        if claim.role == Role::Standby && claim.kept.len() > KEPT_PER_STATION {
            claim.kept.pop_front();
        }
        None
    }

    /// The primary (another node) published an output for `station` on `key`: what this node
    /// kept of it, or will compute, is not published again.
    pub fn published_by_primary(&mut self, station: &str, key: &str, hash: u64) {
        let Some(claim) = self.stations.get_mut(station) else {
            return;
        };
        if claim.role == Role::Primary && claim.confirmed {
            return;
        }
        if let Some(position) = claim
            .kept
            .iter()
            .position(|k| k.hash == hash && k.key == key)
        {
            // This output and the older ones on its key: the primary published them.
            let mut index = 0;
            claim.kept.retain(|k| {
                let older = index <= position && k.key == key;
                index += 1;
                !older
            });
            return;
        }
        let published = claim.published.entry(key.to_string()).or_default();
        published.push_back(hash);
        if published.len() > KEPT_PER_STATION {
            published.pop_front();
        }
    }

    /// A new claim of `station` has waited long enough for a lower node's token to reach this
    /// node: if the node is still its primary, it publishes from now on, starting with what
    /// it kept meanwhile (returned). Two nodes that claim a station at once thus never both
    /// publish: each keeps its outputs until the higher id has yielded.
    pub fn confirm(&mut self, station: &str) -> Vec<O> {
        match self.stations.get_mut(station) {
            Some(claim) if claim.role == Role::Primary && !claim.confirmed => {
                claim.confirmed = true;
                claim.published.clear();
                // Taken, not drained: a confirmed claim keeps nothing, and no buffer either.
                std::mem::take(&mut claim.kept)
                    .into_iter()
                    .map(|k| k.output)
                    .collect()
            }
            _ => Vec::new(),
        }
    }

    /// Outputs kept for `station` while standing by (not published by the primary yet).
    pub fn kept(&self, station: &str) -> usize {
        self.stations.get(station).map_or(0, |c| c.kept.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `claims` has seen `tokens` on DOU, then DOU's first input.
    fn first_seen_with<O>(claims: &mut Claims<O>, tokens: &[(&str, Role)]) -> Option<Change> {
        for (node, role) in tokens {
            claims.token("DOU", node, *role, true);
        }
        claims.first_seen("DOU")
    }

    fn role_of(change: Option<Change>) -> Role {
        match change {
            Some(Change::Serve { role, .. }) => role,
            None => panic!("no change"),
        }
    }

    #[test]
    fn the_lower_node_id_keeps_a_station_the_other_yields() {
        let mut b: Claims<u32> = Claims::new("b", false);
        assert_eq!(role_of(first_seen_with(&mut b, &[])), Role::Primary);
        // Until its claim is confirmed, b keeps its outputs.
        assert_eq!(b.gate("DOU", "k", 1, 1), None);
        // Node a claims DOU too, before b's claim is confirmed: b yields, naming the station.
        let (change, kept) = b.token("DOU", "a", Role::Primary, true);
        let Some(Change::Serve { role, reason, .. }) = change else {
            panic!()
        };
        assert_eq!(role, Role::Standby);
        assert!(
            reason.contains("DOU") && reason.contains("node a"),
            "{reason}"
        );
        assert!(kept.is_empty());
        assert!(
            b.confirm("DOU").is_empty(),
            "a yielded claim is not confirmed"
        );
        assert_eq!(b.gate("DOU", "k", 2, 2), None);
        // A higher id claiming does not move a.
        let mut a: Claims<u32> = Claims::new("a", false);
        first_seen_with(&mut a, &[("b", Role::Primary)]);
        assert_eq!(a.role("DOU"), Some(Role::Primary));
        assert_eq!(a.token("DOU", "b", Role::Primary, true).0, None);
        assert_eq!(a.gate("DOU", "k", 1, 1), None);
        assert_eq!(a.confirm("DOU"), [1], "confirmed: what it kept, then live");
        assert_eq!(a.gate("DOU", "k", 2, 2), Some(2));
        // A node seeing a lower primary first stands by from the start.
        let mut c: Claims<u32> = Claims::new("c", false);
        assert_eq!(
            role_of(first_seen_with(&mut c, &[("a", Role::Primary)])),
            Role::Standby
        );
    }

    #[test]
    fn a_standby_publishes_from_the_first_output_the_primary_did_not() {
        let mut s: Claims<&str> = Claims::new("s", true);
        first_seen_with(&mut s, &[("p", Role::Primary)]);
        let key = "geomag/DOU/corrected/X";
        // Outputs 1 and 2 published by the primary (2 before the standby computed it).
        assert_eq!(s.gate("DOU", key, 1, "one"), None);
        s.published_by_primary("DOU", key, 1);
        s.published_by_primary("DOU", key, 2);
        assert_eq!(s.gate("DOU", key, 2, "two"), None);
        assert_eq!(s.gate("DOU", key, 3, "three"), None);
        assert_eq!(s.gate("DOU", key, 4, "four"), None);
        assert_eq!(s.kept("DOU"), 2);
        // A standby that joined late: what it computed before the primary's first output it
        // saw, on the same key, goes with it.
        let other = "geomag/DOU/calibration/X/matrix";
        s.gate("DOU", other, 10, "early");
        s.gate("DOU", other, 11, "seen");
        s.published_by_primary("DOU", other, 11);
        assert_eq!(s.kept("DOU"), 2);
        let (change, kept) = s.token("DOU", "p", Role::Primary, false);
        assert_eq!(role_of(change), Role::Primary);
        assert_eq!(kept, ["three", "four"]);
        assert_eq!(s.gate("DOU", key, 5, "five"), Some("five"));
    }

    #[test]
    fn only_the_lowest_standby_takes_over() {
        let mut s2: Claims<u8> = Claims::new("s2", true);
        first_seen_with(&mut s2, &[("p", Role::Primary), ("s1", Role::Standby)]);
        assert_eq!(s2.token("DOU", "p", Role::Primary, false).0, None);
        // s1 took over; then s1 goes too.
        s2.token("DOU", "s1", Role::Primary, true);
        s2.token("DOU", "s1", Role::Standby, false);
        assert_eq!(s2.role("DOU"), Some(Role::Standby));
        let (change, _) = s2.token("DOU", "s1", Role::Primary, false);
        assert_eq!(role_of(change), Role::Primary);
    }

    #[test]
    fn token_keys_read_back() {
        let key = token_key("DOU", Role::Standby, "node-2");
        assert_eq!(key, "geomag/DOU/@standby/node-2");
        assert_eq!(
            parse_token(&key),
            Some(("DOU".into(), Role::Standby, "node-2".into()))
        );
        assert_eq!(parse_token("geomag/DOU/variometer/x"), None);
    }
}
