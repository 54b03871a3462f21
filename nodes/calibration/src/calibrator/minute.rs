//! The calibration node's `minute` stream: one-minute values of the corrected field.

use super::Output;
use crate::alerts;
use crate::minute;
use geomag_messages::time::NANOS_PER_MINUTE;
use geomag_messages::{CorrectedBatch, CorrectedSample};
use std::collections::VecDeque;

/// The one-minute values of a sensor's corrected field as they become due: the corrected
/// samples the coming minute needs (with the matrix each used, `minute::Source::reach_ns`)
/// and the next minute to publish. A record at a cadence the filter cannot take publishes no
/// minute and raises one `cadence` alert.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct MinuteStream {
    taps: VecDeque<Tap>,
    /// The next minute to publish (set by the first corrected sample).
    next_ns: Option<i64>,
    /// The newest matrix seq seen: named by a minute without any corrected sample.
    last_seq: u64,
    /// The `cadence` alert was raised: the record's cadence cannot be filtered.
    refused: bool,
}

/// A corrected sample as a tap of the one-minute filter.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Tap {
    sample: CorrectedSample,
    seq: u64,
    stale: bool,
}

impl MinuteStream {
    /// Takes a corrected sample.
    pub(super) fn push(&mut self, sample: CorrectedSample, seq: u64, stale: bool) {
        let first = sample.t_ns.div_euclid(NANOS_PER_MINUTE)
            + i64::from(sample.t_ns.rem_euclid(NANOS_PER_MINUTE) != 0);
        self.next_ns.get_or_insert(first * NANOS_PER_MINUTE);
        self.last_seq = seq;
        self.taps.push_back(Tap { sample, seq, stale });
    }

    /// Publishes every minute whose last tap is at or before `now_ns` (with `flush`, every
    /// minute up to `now_ns`), for a record sampled every `interval_ns` (0: not known yet).
    /// Whether it raised the `cadence` alert.
    pub(super) fn emit(
        &mut self,
        (station, sensor): (&str, &str),
        now_ns: i64,
        interval_ns: i64,
        flush: bool,
        out: &mut Vec<Output>,
    ) -> bool {
        let Some(source) = minute::Source::of(interval_ns) else {
            if interval_ns > 0 && !std::mem::replace(&mut self.refused, true) {
                let stream = geomag_messages::Topic::Variometer {
                    station: station.to_string(),
                    sensor: sensor.to_string(),
                }
                .to_string();
                out.push(Output::Alert(alerts::unfilterable_cadence(
                    station,
                    sensor,
                    &stream,
                    now_ns,
                    interval_ns,
                )));
                self.taps.clear();
                return true;
            }
            if interval_ns > 0 {
                self.taps.clear();
            }
            return false;
        };
        let reach = source.reach_ns();
        let until_ns = if flush { now_ns + reach } else { now_ns };
        while let Some(centre) = self.next_ns.filter(|m| m + reach <= until_ns) {
            let window: Vec<&Tap> = self
                .taps
                .iter()
                .filter(|t| (t.sample.t_ns - centre).abs() <= reach)
                .collect();
            let times: Vec<i64> = window.iter().map(|t| t.sample.t_ns).collect();
            let values: Vec<[f64; 4]> = window
                .iter()
                .map(|t| {
                    let [x, y, z] = t.sample.xyz;
                    [x, y, z, t.sample.f]
                })
                .collect();
            let [x, y, z, f] = minute::stream_minute(&times, &values, centre, source);
            // The matrix, staleness and extrapolation of the vector's taps.
            let vector_reach = source.vector_reach_ns();
            let taps: Vec<&&Tap> = window
                .iter()
                .filter(|t| (t.sample.t_ns - centre).abs() <= vector_reach)
                .collect();
            out.push(Output::Minute(CorrectedBatch {
                station: station.to_string(),
                sensor: sensor.to_string(),
                matrix_seq: taps.iter().map(|t| t.seq).max().unwrap_or(self.last_seq),
                stale: taps.iter().any(|t| t.stale),
                // The filter's output carries no uncertainty of its own.
                sigma_nt: [f64::NAN; 3],
                samples: vec![CorrectedSample {
                    t_ns: centre,
                    xyz: [x, y, z],
                    f,
                    extrapolated: taps.iter().any(|t| t.sample.extrapolated),
                }],
            }));
            let next = centre + NANOS_PER_MINUTE;
            self.next_ns = Some(next);
            while self
                .taps
                .front()
                .is_some_and(|t| t.sample.t_ns < next - reach)
            {
                self.taps.pop_front();
            }
        }
        false
    }
}
