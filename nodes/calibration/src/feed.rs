//! Input streams merged in data-time order, as `demo`, `run` and `replay` publish them, so that
//! a fast variometer source can never race ahead of the spots and make them late.

use geomag_messages::{AbsoluteSpot, VariometerBatch, VariometerSample};
use std::iter::Peekable;

/// One input message.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    /// A variometer batch.
    Variometer(VariometerBatch),
    /// An absolute spot.
    Spot(AbsoluteSpot),
}

impl Record {
    /// The data time of the record (a batch: its first sample).
    pub fn t_ns(&self) -> i64 {
        match self {
            Record::Variometer(b) => b.samples.first().map_or(i64::MIN, |s| s.t_ns),
            Record::Spot(s) => s.t_ns,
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
