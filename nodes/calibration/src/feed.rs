//! Input streams merged in data-time order, as `demo`, `run` and `replay` publish them, so that
//! a fast variometer source can never race ahead of the spots and make them late; and the other
//! arrival orders the lateness absorbs ([`spots_first`], [`spots_delayed`]), which the
//! determinism checks feed and expect the in-order matrices from.

use geomag_messages::time::NANOS_PER_SECOND;
use geomag_messages::{AbsoluteSpot, OperatorEvent, VariometerBatch, VariometerSample};
use std::iter::Peekable;

/// One input message.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    /// A variometer batch.
    Variometer(VariometerBatch),
    /// An absolute spot.
    Spot(AbsoluteSpot),
    /// An operator event.
    Event(OperatorEvent),
}

impl Record {
    /// The data time of the record (a batch: its first sample).
    pub fn t_ns(&self) -> i64 {
        match self {
            Record::Variometer(b) => b.samples.first().map_or(i64::MIN, |s| s.t_ns),
            Record::Spot(s) => s.t_ns,
            Record::Event(e) => e.t_ns,
        }
    }
}

/// Groups samples into batches of `size` (the last may be shorter).
pub fn batches<I>(
    samples: I,
    size: usize,
    station: &str,
    sensor: &str,
) -> impl Iterator<Item = VariometerBatch>
where
    I: IntoIterator<Item = VariometerSample>,
{
    let (station, sensor) = (station.to_string(), sensor.to_string());
    let mut samples = samples.into_iter().peekable();
    let size = size.max(1);
    std::iter::from_fn(move || {
        samples.peek()?;
        let batch: Vec<VariometerSample> = samples.by_ref().take(size).collect();
        Some(VariometerBatch {
            station: station.clone(),
            sensor: sensor.clone(),
            samples: batch,
        })
    })
}

/// Merges batches and spots (each in time order): a spot comes before the first batch whose
/// last sample is at or after the spot's time; spots after the last batch come at the end.
pub struct Merged<B: Iterator<Item = VariometerBatch>, S: Iterator<Item = AbsoluteSpot>> {
    batches: Peekable<B>,
    spots: Peekable<S>,
}

impl<B: Iterator<Item = VariometerBatch>, S: Iterator<Item = AbsoluteSpot>> Iterator
    for Merged<B, S>
{
    type Item = Record;
    fn next(&mut self) -> Option<Record> {
        let batch_end = self
            .batches
            .peek()
            .map(|b| b.samples.last().map_or(i64::MIN, |s| s.t_ns));
        match (batch_end, self.spots.peek()) {
            (Some(end), Some(spot)) if spot.t_ns <= end => self.spots.next().map(Record::Spot),
            (Some(_), _) => self.batches.next().map(Record::Variometer),
            (None, Some(_)) => self.spots.next().map(Record::Spot),
            (None, None) => None,
        }
    }
}

/// Merges variometer batches and spots in data-time order.
pub fn merged<B, S>(batches: B, spots: S) -> Merged<B::IntoIter, S::IntoIter>
where
    B: IntoIterator<Item = VariometerBatch>,
    S: IntoIterator<Item = AbsoluteSpot>,
{
    Merged {
        batches: batches.into_iter().peekable(),
        spots: spots.into_iter().peekable(),
    }
}

/// `records` with the operator events inserted in data time: each before the first record
/// whose time is after it (a batch: its first sample), as the jobs publish them.
pub fn with_events(
    records: impl IntoIterator<Item = Record>,
    events: &[OperatorEvent],
) -> Vec<Record> {
    let mut events: Vec<&OperatorEvent> = events.iter().collect();
    events.sort_by_key(|e| e.t_ns);
    let mut events = events.into_iter().peekable();
    let mut all = Vec::new();
    for record in records {
        while let Some(event) = events.next_if(|e| e.t_ns < record.t_ns()) {
            all.push(Record::Event(event.clone()));
        }
        all.push(record);
    }
    all.extend(events.cloned().map(Record::Event));
    all
}

/// Every spot first, then every batch, each stream in its own order: the spots early, as when
/// the absolute node starts before the variometer's backlog arrives.
pub fn spots_first(records: &[Record]) -> Vec<Record> {
    let (spots, batches): (Vec<Record>, Vec<Record>) = records
        .iter()
        .cloned()
        .partition(|r| matches!(r, Record::Spot(_)));
    spots.into_iter().chain(batches).collect()
}

/// Each spot delayed by up to `max_delay_s` seconds of data (a fixed scatter over the spots),
/// the batches in order: late spots within the lateness, some overtaking others.
pub fn spots_delayed(records: &[Record], max_delay_s: usize) -> Vec<Record> {
    let mut delayed: Vec<(i64, usize, Record)> = records
        .iter()
        .cloned()
        .enumerate()
        .map(|(i, r)| {
            let delay_s = match r {
                // 7919 is prime: the delays cover 0..max_delay_s without a pattern.
                Record::Spot(_) => ((i * 7919) % max_delay_s.max(1)) as i64,
                Record::Variometer(_) | Record::Event(_) => 0,
            };
            (r.t_ns() + delay_s * NANOS_PER_SECOND, i, r)
        })
        .collect();
    delayed.sort_by_key(|(t, i, _)| (*t, *i));
    delayed.into_iter().map(|(_, _, r)| r).collect()
}

/// Several stations' records interleaved in data time (ties in the order of `feeds`), as one
/// bus carries them.
pub fn interleaved(feeds: impl IntoIterator<Item = Vec<Record>>) -> Vec<Record> {
    let mut all: Vec<(i64, usize, Record)> = feeds
        .into_iter()
        .enumerate()
        .flat_map(|(k, feed)| feed.into_iter().map(move |r| (r.t_ns(), k, r)))
        .collect();
    // A stable sort: each station's own order is kept among equal times.
    all.sort_by_key(|(t, k, _)| (*t, *k));
    all.into_iter().map(|(_, _, r)| r).collect()
}
