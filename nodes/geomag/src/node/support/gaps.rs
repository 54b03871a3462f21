//! Losses the bus could not recover, as `gap` alerts naming their stream and data span.
//!
//! A subscriber learns of a loss from zenoh-ext on the next sample of the publisher concerned
//! ([`Received::lost_before`]); the span lost lies between the data of the last message
//! received on that key and the data of this one. Only the last payload per key is kept, and
//! decoded only when a loss is reported, so the tracker costs one copy per message.

use geomag_bus::Received;
use geomag_messages::{Alert, AnyMessage, Topic};
use std::collections::HashMap;

/// The data times a message covers: first and last instant, and its sample period if it
/// carries several samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataTimes {
    /// First instant described (ns since the epoch).
    pub first_ns: i64,
    /// Last instant described.
    pub last_ns: i64,
    /// Interval between its samples, when it has two or more.
    pub period_ns: Option<i64>,
}

/// The data times of a message.
pub fn data_times(message: &AnyMessage) -> DataTimes {
    let times: Vec<i64> = match message {
        AnyMessage::VariometerBatch(b) => b.samples.iter().map(|s| s.t_ns).collect(),
        AnyMessage::CorrectedBatch(b) => b.samples.iter().map(|s| s.t_ns).collect(),
        other => vec![other.log_time_ns()],
    };
    let first_ns = times.first().copied().unwrap_or_default();
    let last_ns = times.last().copied().unwrap_or(first_ns);
    let period_ns = (times.len() >= 2).then(|| (last_ns - first_ns) / (times.len() as i64 - 1));
    DataTimes {
        first_ns,
        last_ns,
        period_ns,
    }
}

/// What was lost on one stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// Key of the stream.
    pub stream: String,
    /// Messages lost.
    pub messages: u32,
    /// Data span lost, `[start, end)`: from one sample period after the last data received
    /// to the first data received again. `None` when nothing had been received before.
    pub span_ns: Option<[i64; 2]>,
    /// Samples lost, when the stream's sample period is known.
    pub samples: Option<i64>,
    /// First data time received after the loss.
    pub resumed_ns: i64,
}

impl Gap {
    /// The gap as an alert raised by `node`, on `geomag/<station>/alert/<node>`.
    pub fn alert(&self, node: &str) -> Alert {
        let station = Topic::parse(&self.stream)
            .map(|t| t.station().to_string())
            .unwrap_or_else(|_| "unknown".to_string());
        geomag_calibration::alerts::bus_loss(
            station,
            node,
            &self.stream,
            self.messages,
            self.samples,
            self.span_ns,
            self.resumed_ns,
        )
    }
}

/// The last two messages of a key (two, so that single-sample batches show their period).
#[derive(Debug, Default)]
struct Stream {
    schema: String,
    last: Vec<u8>,
    before_last: Vec<u8>,
}

/// Remembers the last message of every key, to name the span of a loss.
#[derive(Debug, Default)]
pub struct GapTracker {
    streams: HashMap<String, Stream>,
}

impl GapTracker {
    /// An empty tracker.
    pub fn new() -> GapTracker {
        GapTracker::default()
    }

    /// Notes a received message; the gap before it, if the bus reported one.
    pub fn on_received(&mut self, received: &Received) -> Option<Gap> {
        let schema = received.schema.as_deref().unwrap_or_default();
        // Looked up before inserting: no copy of the key for every message.
        if !self.streams.contains_key(&received.key) {
            self.streams.insert(received.key.clone(), Stream::default());
        }
        let stream = self.streams.get_mut(&received.key).expect("inserted above");
        let gap = (received.lost_before > 0).then(|| {
            let decode = |schema: &str, payload: &[u8]| AnyMessage::decode(schema, payload).ok();
            let after = decode(schema, &received.payload);
            let is_batch = matches!(
                after,
                Some(AnyMessage::VariometerBatch(_) | AnyMessage::CorrectedBatch(_))
            );
            let mut before = decode(&stream.schema, &stream.last).map(|m| data_times(&m));
            if let (true, Some(b), Some(bb)) = (
                is_batch,
                before.as_mut(),
                decode(&stream.schema, &stream.before_last).map(|m| data_times(&m)),
            ) {
                b.period_ns = b.period_ns.or(Some(b.first_ns - bb.last_ns));
            }
            gap_between(
                &received.key,
                received.lost_before,
                before,
                after.map(|m| data_times(&m)),
            )
        });
        stream.schema.clear();
        stream.schema.push_str(schema);
        std::mem::swap(&mut stream.last, &mut stream.before_last);
        stream.last.clear();
        stream.last.extend_from_slice(&received.payload);
        gap
    }
}

/// The gap between the last message received before a loss and the first after it.
fn gap_between(
    stream: &str,
    messages: u32,
    before: Option<DataTimes>,
    after: Option<DataTimes>,
) -> Gap {
    let resumed_ns = after.map_or(0, |a| a.first_ns);
    let period_ns = after
        .and_then(|a| a.period_ns)
        .or(before.and_then(|b| b.period_ns));
    let span_ns = before.map(|b| [b.last_ns + period_ns.unwrap_or(1), resumed_ns]);
    let samples = match (span_ns, period_ns) {
        (Some([start, end]), Some(p)) if p > 0 => Some(((end - start) / p).max(0)),
        _ => None,
    };
    Gap {
        stream: stream.to_string(),
        messages,
        span_ns,
        samples,
        resumed_ns,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_messages::AlertKind;
    use geomag_messages::{codec, AbsoluteSpot, Message, VariometerBatch, VariometerSample};

    fn batch(first_s: i64, n: i64) -> Received {
        let batch = VariometerBatch {
            station: "DOU".into(),
            sensor: "LEMI025".into(),
            samples: (0..n)
                .map(|i| VariometerSample {
                    t_ns: (first_s + i) * 1_000_000_000,
                    uvw: [1.0, 2.0, 3.0],
                    f: f64::NAN,
                    temperature_c: f64::NAN,
                    temperature_electronics_c: f64::NAN,
                })
                .collect(),
        };
        Received {
            key: batch.topic().key(),
            schema: Some(VariometerBatch::schema()),
            payload: codec::encode(&batch).unwrap(),
            lost_before: 0,
        }
    }

    #[test]
    fn a_loss_names_exactly_the_samples_missing() {
        let mut tracker = GapTracker::new();
        assert_eq!(tracker.on_received(&batch(0, 60)), None);
        assert_eq!(tracker.on_received(&batch(60, 60)), None);
        // Batches 120 and 180 lost.
        let mut resumed = batch(240, 60);
        resumed.lost_before = 2;
        let gap = tracker.on_received(&resumed).unwrap();
        assert_eq!(gap.stream, "geomag/DOU/variometer/LEMI025");
        assert_eq!(gap.span_ns, Some([120_000_000_000, 240_000_000_000]));
        assert_eq!(gap.samples, Some(120));
        let alert = gap.alert("recorder");
        assert_eq!(alert.kind, AlertKind::Gap);
        assert_eq!(alert.topic().key(), "geomag/DOU/alert/recorder");
        assert_eq!(alert.size, 120.0);
        assert!(
            alert.text.contains("120 samples (2 messages)"),
            "{}",
            alert.text
        );
    }

    #[test]
    fn single_sample_messages_take_the_period_from_their_neighbours() {
        let mut tracker = GapTracker::new();
        tracker.on_received(&batch(0, 1));
        tracker.on_received(&batch(1, 1));
        let mut resumed = batch(10, 1);
        resumed.lost_before = 8;
        let gap = tracker.on_received(&resumed).unwrap();
        assert_eq!(gap.span_ns, Some([2_000_000_000, 10_000_000_000]));
        assert_eq!(gap.samples, Some(8));
    }

    #[test]
    fn spots_lost_are_bounded_by_their_neighbours() {
        let spot = |t_s: i64, lost: u32| {
            let spot = AbsoluteSpot::new("DOU", "autodif", t_s * 1_000_000_000, [1.0, 2.0, 3.0]);
            Received {
                key: spot.topic().key(),
                schema: Some(AbsoluteSpot::schema()),
                payload: codec::encode(&spot).unwrap(),
                lost_before: lost,
            }
        };
        let mut tracker = GapTracker::new();
        tracker.on_received(&spot(0, 0));
        let gap = tracker.on_received(&spot(5400, 2)).unwrap();
        assert_eq!(gap.span_ns, Some([1, 5_400_000_000_000]));
        assert_eq!(gap.samples, None);
        assert!(gap.alert("calibrate").text.contains("2 messages"));
    }
}
