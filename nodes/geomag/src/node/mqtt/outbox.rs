//! The delivery state of `geomag mqtt`, without I/O: the messages the broker has not
//! acknowledged, which of them are on the wire under which packet id, and where each stream
//! stands, so that samples received twice (a publisher's cache answering again after a
//! restart) are not sent twice.
//!
//! The client is driven with a clean session: after a reconnection the client has forgotten
//! what it had not delivered, so every message still unacknowledged is handed to it again.
//! A message acknowledged just before the link broke is sent once; one written but not
//! acknowledged may reach the broker twice (QoS 1: at least once).

use geomag_formats::impf::{self, Block, Cadence, FieldSample, ImpfError, Metadata};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};

/// One message for the broker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Queued {
    /// Number of the message, increasing.
    pub id: u64,
    /// The MQTT topic.
    pub topic: String,
    /// The stream's cadence.
    pub cadence: Cadence,
    /// Instant of the first sample (ns).
    pub start_ns: i64,
    /// Instant of the last sample (ns).
    pub end_ns: i64,
    /// The UTC day (days since 1970-01-01) whose metadata the message carries, if any.
    pub metadata_day: Option<i64>,
    /// The JSON document.
    pub payload: String,
}

/// Where the streams stand.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Cursor {
    /// The id of the next message.
    pub next_id: u64,
    /// Per cadence, the newest sample instant queued (ns): older samples are not sent again.
    pub queued_until_ns: BTreeMap<Cadence, i64>,
    /// Per cadence, the last UTC day whose metadata was queued.
    pub metadata_day: BTreeMap<Cadence, i64>,
}

impl Cursor {
    /// Takes a queued message into account (as it is queued, and when a journal is read back).
    pub fn observe(&mut self, message: &Queued) {
        self.next_id = self.next_id.max(message.id + 1);
        let until = self
            .queued_until_ns
            .entry(message.cadence)
            .or_insert(i64::MIN);
        *until = (*until).max(message.end_ns);
        if let Some(day) = message.metadata_day {
            let last = self.metadata_day.entry(message.cadence).or_insert(i64::MIN);
            *last = (*last).max(day);
        }
    }
}

/// A change of the delivery state, as the journal keeps it (one JSON line each).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Entry {
    /// The cursor (first line of a compacted journal).
    Cursor(Cursor),
    /// A message queued.
    Queued(Queued),
    /// A message acknowledged by the broker.
    Acked(u64),
    /// A message dropped unsent because the queue was full.
    Dropped(u64),
}

/// What the messages carry besides the samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    /// The station's IAGA code.
    pub iaga: String,
    /// The publication level (1–4).
    pub publication_level: u8,
    /// The optional metadata, sent with each day's first message (empty: none).
    pub metadata: Metadata,
}

/// Counters of the outbox.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OutboxStats {
    /// Messages queued.
    pub queued: u64,
    /// Messages the broker acknowledged.
    pub acked: u64,
    /// Messages dropped unsent (the queue was full).
    pub dropped: u64,
    /// Samples received again, at or before the stream's cursor, and not sent again.
    pub repeated_samples: u64,
}

/// The messages not yet acknowledged, and the client's view of them.
#[derive(Debug)]
pub struct Outbox {
    delivery: Delivery,
    cursor: Cursor,
    /// Not acknowledged, oldest first.
    queue: VecDeque<Queued>,
    /// The most messages kept; the oldest go first beyond it.
    limit: usize,
    /// The most messages handed to the client and not acknowledged.
    window: usize,
    connected: bool,
    /// Handed to the client since it connected, not acknowledged.
    requested: HashSet<u64>,
    /// Handed to the client and not yet written, in the order they will be (packet ids come
    /// when written).
    unwritten: VecDeque<u64>,
    /// Written, by packet id.
    in_flight: HashMap<u16, u64>,
    stats: OutboxStats,
}

impl Outbox {
    /// An outbox resuming at `cursor` with `pending` still to deliver, keeping at most `limit`
    /// messages and handing the client at most `window` at a time.
    pub fn new(
        delivery: Delivery,
        cursor: Cursor,
        pending: Vec<Queued>,
        limit: usize,
        window: usize,
    ) -> Outbox {
        Outbox {
            delivery,
            cursor,
            queue: pending.into(),
            limit: limit.max(1),
            window: window.max(1),
            connected: false,
            requested: HashSet::new(),
            unwritten: VecDeque::new(),
            in_flight: HashMap::new(),
            stats: OutboxStats::default(),
        }
    }

    /// Queues samples `(instant, [X, Y, Z, S])` of a stream, in increasing time, skipping
    /// those at or before the stream's cursor; the changes go to `out`.
    ///
    /// # Errors
    /// [`ImpfError`] for a sample off the cadence or out of order: nothing is queued then.
    pub fn offer(
        &mut self,
        cadence: Cadence,
        samples: &[FieldSample],
        out: &mut Vec<Entry>,
    ) -> Result<(), ImpfError> {
        let until = self.cursor.queued_until_ns.get(&cadence).copied();
        let fresh: Vec<FieldSample> = samples
            .iter()
            .copied()
            .filter(|(t, _)| until.is_none_or(|u| *t > u))
            .collect();
        self.stats.repeated_samples += (samples.len() - fresh.len()) as u64;
        for block in impf::blocks(cadence, fresh)? {
            self.queue_block(cadence, &block, out);
        }
        while self.queue.len() > self.limit {
            let oldest = self.queue.pop_front().expect("over the limit");
            self.stats.dropped += 1;
            out.push(Entry::Dropped(oldest.id));
        }
        Ok(())
    }

    fn queue_block(&mut self, cadence: Cadence, block: &Block, out: &mut Vec<Entry>) {
        let day = block.day();
        let with_metadata = !self.delivery.metadata.is_empty()
            && self
                .cursor
                .metadata_day
                .get(&cadence)
                .is_none_or(|last| *last < day);
        let message = Queued {
            id: self.cursor.next_id,
            topic: impf::topic(
                &self.delivery.iaga,
                cadence,
                self.delivery.publication_level,
            ),
            cadence,
            start_ns: block.start_ns,
            end_ns: block.end_ns(cadence),
            metadata_day: with_metadata.then_some(day),
            payload: block.payload(cadence, with_metadata.then_some(&self.delivery.metadata)),
        };
        self.cursor.observe(&message);
        self.stats.queued += 1;
        out.push(Entry::Queued(message.clone()));
        self.queue.push_back(message);
    }

    /// The client connected (a new session): everything unacknowledged is to be handed again.
    pub fn connected(&mut self) {
        self.forget_the_client();
        self.connected = true;
    }

    /// The link broke: the client forgets what it was given.
    pub fn disconnected(&mut self) {
        self.forget_the_client();
        self.connected = false;
    }

    fn forget_the_client(&mut self) {
        self.requested.clear();
        self.unwritten.clear();
        self.in_flight.clear();
    }

    /// The messages to hand to the client now, in order: those not handed since it connected,
    /// as many as the window allows (none while disconnected).
    pub fn next_requests(&mut self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        if !self.connected {
            return out;
        }
        for message in &self.queue {
            if self.requested.len() >= self.window {
                break;
            }
            if self.requested.insert(message.id) {
                self.unwritten.push_back(message.id);
                out.push((message.topic.clone(), message.payload.clone()));
            }
        }
        out
    }

    /// The client wrote the next message handed to it, with packet id `pkid`.
    pub fn written(&mut self, pkid: u16) {
        if let Some(id) = self.unwritten.pop_front() {
            self.in_flight.insert(pkid, id);
        }
    }

    /// The broker acknowledged packet `pkid`: its message is delivered (the change to `out`).
    pub fn acked(&mut self, pkid: u16, out: &mut Vec<Entry>) {
        let Some(id) = self.in_flight.remove(&pkid) else {
            return;
        };
        self.requested.remove(&id);
        if let Some(position) = self.queue.iter().position(|m| m.id == id) {
            self.queue.remove(position);
            self.stats.acked += 1;
            out.push(Entry::Acked(id));
        }
    }

    /// Messages not acknowledged.
    pub fn pending(&self) -> usize {
        self.queue.len()
    }

    /// The messages not acknowledged, oldest first.
    pub fn queue(&self) -> impl Iterator<Item = &Queued> {
        self.queue.iter()
    }

    /// Where the streams stand.
    pub fn cursor(&self) -> &Cursor {
        &self.cursor
    }

    /// The counters.
    pub fn stats(&self) -> OutboxStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_MINUTE};

    const T0: i64 = 1_748_736_000_000_000_000; // 2025-06-01T00:00:00Z

    fn outbox(metadata: Metadata, limit: usize, window: usize) -> Outbox {
        let delivery = Delivery {
            iaga: "DOU".into(),
            publication_level: 2,
            metadata,
        };
        Outbox::new(delivery, Cursor::default(), Vec::new(), limit, window)
    }

    fn minutes(from: i64, n: i64) -> Vec<(i64, [f64; 4])> {
        (from..from + n)
            .map(|k| (T0 + k * NANOS_PER_MINUTE, [k as f64, 0.0, 0.0, f64::NAN]))
            .collect()
    }

    /// Offers the minutes one by one, as the `minute` stream carries them.
    fn offer(outbox: &mut Outbox, samples: &[(i64, [f64; 4])]) -> Vec<Entry> {
        let mut out = Vec::new();
        for sample in samples {
            outbox
                .offer(Cadence::Minute, std::slice::from_ref(sample), &mut out)
                .unwrap();
        }
        out
    }

    #[test]
    fn samples_received_again_are_not_queued_again() {
        let mut outbox = outbox(Metadata::default(), 100, 10);
        assert_eq!(offer(&mut outbox, &minutes(0, 3)).len(), 3);
        assert_eq!(offer(&mut outbox, &minutes(1, 3)).len(), 1);
        assert_eq!(outbox.pending(), 4);
        assert_eq!(outbox.stats().repeated_samples, 2);
        let topics: Vec<String> = outbox.queue().map(|m| m.topic.clone()).collect();
        assert!(topics.iter().all(|t| t == "impf/dou/pt1m/2/xyzs"));
    }

    #[test]
    fn the_window_bounds_what_the_client_holds_and_acks_free_it() {
        let mut outbox = outbox(Metadata::default(), 100, 2);
        offer(&mut outbox, &minutes(0, 5));
        assert!(
            outbox.next_requests().is_empty(),
            "nothing while disconnected"
        );
        outbox.connected();
        assert_eq!(outbox.next_requests().len(), 2);
        assert!(outbox.next_requests().is_empty(), "the window is full");
        outbox.written(1);
        outbox.written(2);
        let mut out = Vec::new();
        outbox.acked(2, &mut out);
        assert_eq!(out, [Entry::Acked(1)]);
        let next = outbox.next_requests();
        assert_eq!(next.len(), 1);
        assert!(next[0].1.contains("\"startDate\":\"2025-06-01T00:02\""));
        outbox.acked(2, &mut out);
        assert_eq!(out.len(), 1, "an unknown or repeated ack changes nothing");
        assert_eq!(outbox.pending(), 4);
    }

    #[test]
    fn after_a_reconnection_every_unacknowledged_message_is_handed_again() {
        let mut outbox = outbox(Metadata::default(), 100, 10);
        offer(&mut outbox, &minutes(0, 3));
        outbox.connected();
        assert_eq!(outbox.next_requests().len(), 3);
        outbox.written(1);
        let mut out = Vec::new();
        outbox.acked(1, &mut out);
        outbox.written(2);
        outbox.disconnected();
        outbox.acked(2, &mut out);
        assert_eq!(
            out,
            [Entry::Acked(0)],
            "an ack from the old session is ignored"
        );
        assert!(outbox.next_requests().is_empty());
        outbox.connected();
        let again: Vec<String> = outbox.next_requests().into_iter().map(|r| r.1).collect();
        assert_eq!(again.len(), 2);
        assert!(again[0].contains("T00:01\""), "{again:?}");
    }

    #[test]
    fn a_full_queue_drops_its_oldest_messages() {
        let mut outbox = outbox(Metadata::default(), 3, 10);
        let out = offer(&mut outbox, &minutes(0, 5));
        assert_eq!(
            out.iter()
                .filter(|e| matches!(e, Entry::Dropped(_)))
                .count(),
            2
        );
        assert_eq!(outbox.queue().next().map(|m| m.id), Some(2));
        assert_eq!(outbox.stats().dropped, 2);
    }

    #[test]
    fn metadata_goes_with_each_days_first_message() {
        let metadata = Metadata {
            name: Some("Dourbes".into()),
            ..Metadata::default()
        };
        let mut outbox = outbox(metadata, 10_000, 10);
        let per_day = NANOS_PER_DAY / NANOS_PER_MINUTE;
        offer(&mut outbox, &minutes(per_day - 2, 4));
        let with: Vec<bool> = outbox
            .queue()
            .map(|m| m.payload.contains("\"name\":\"Dourbes\""))
            .collect();
        assert_eq!(with, [true, false, true, false]);
        assert_eq!(outbox.queue().nth(2).unwrap().start_ns, T0 + NANOS_PER_DAY);
    }

    #[test]
    fn the_cursor_reads_back_from_the_queued_messages() {
        let mut outbox = outbox(Metadata::default(), 100, 10);
        let entries = offer(&mut outbox, &minutes(0, 3));
        let mut cursor = Cursor::default();
        for entry in &entries {
            if let Entry::Queued(m) = entry {
                cursor.observe(m);
            }
        }
        assert_eq!(&cursor, outbox.cursor());
        let line = serde_json::to_string(&Entry::Cursor(cursor.clone())).unwrap();
        assert_eq!(
            serde_json::from_str::<Entry>(&line).unwrap(),
            Entry::Cursor(cursor)
        );
    }
}
