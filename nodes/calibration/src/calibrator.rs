//! The calibration node's state machine, in event time and without I/O.
//!
//! One [`Calibrator`] serves any number of stations and sensors. Feed it variometer batches and
//! absolute spots in any interleaving; it returns the messages to publish. Its semantics
//! (architecture.md):
//! - the *event time* of a sensor is the time of its newest variometer sample;
//! - a spot is *due* for a sensor when a sample later than `t_spot + lateness` arrives; due
//!   spots are processed in spot-time order, one at a time: paired with the variometer
//!   interpolated at the spot's instant (or declared uncovered), then one fit runs over the
//!   window `(t_spot − W, t_spot]`;
//! - a spot that arrives after it was due is *late*: reported, never fitted;
//! - each sample is corrected with the newest matrix published before it (batches are split at
//!   matrix changes), so the corrected field does not depend on how samples were batched;
//! - nothing is corrected before the first matrix.
//!
//! Memory per sensor: the samples of the last `lateness` (plus the gap tolerance) and the spot
//! pairs of the window.

use crate::baseline::{self, apply};
use crate::detection::detect;
use crate::fit::{fit, FitSettings, SpotPair};
use crate::pairing::interpolate;
use geomag_messages::time::{Iso, NANOS_PER_DAY, NANOS_PER_MINUTE};
use geomag_messages::{
    AbsoluteSpot, Alert, AlertKind, BaselinePoint, BaselineStatus, CalibrationMatrix,
    CorrectedBatch, CorrectedSample, Diagnostic, Message, Model, Severity, VariometerBatch,
    VariometerSample,
};
use std::collections::{BTreeMap, VecDeque};

/// How far back the fit looks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Window {
    /// Spots in `(t_spot − duration, t_spot]`.
    Span(i64),
    /// Every spot so far.
    All,
}

/// Settings of the calibration node.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibratorSettings {
    /// The fit window (default 4 days).
    pub window: Window,
    /// How long after its instant a spot may still arrive (default 15 min).
    pub lateness_ns: i64,
    /// The fit's settings.
    pub fit: FitSettings,
    /// A spot is covered when its bracketing samples are at most this many nominal sample
    /// intervals apart (default 2).
    pub gap_tolerance_samples: f64,
    /// A matrix older than this (event time minus its spot time) marks corrected batches
    /// stale (default 1 day).
    pub stale_after_ns: i64,
    /// Corrected samples are flagged as extrapolated when a component lies outside the
    /// window's range widened by this fraction of its span on each side (default 0.5).
    pub extrapolation_margin: f64,
    /// Added to F in the corrected field (nT, default 0).
    pub f_pier_correction_nt: f64,
}

impl Default for CalibratorSettings {
    fn default() -> Self {
        CalibratorSettings {
            window: Window::Span(4 * NANOS_PER_DAY),
            lateness_ns: 15 * NANOS_PER_MINUTE,
            fit: FitSettings::default(),
            gap_tolerance_samples: 2.0,
            stale_after_ns: NANOS_PER_DAY,
            extrapolation_margin: 0.5,
            f_pier_correction_nt: 0.0,
        }
    }
}

/// A message the node publishes.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// A new matrix.
    Matrix(CalibrationMatrix),
    /// A spot's baseline.
    Baseline(BaselinePoint),
    /// Detection over the window.
    Diagnostic(Diagnostic),
    /// Corrected samples.
    Corrected(CorrectedBatch),
    /// Something an operator must hear about.
    Alert(Alert),
}

/// Counters of what the node saw (for the status line and tests).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Variometer samples accepted.
    pub samples: u64,
    /// Samples dropped because their time did not increase.
    pub samples_out_of_order: u64,
    /// Spots accepted.
    pub spots: u64,
    /// Spots refused: non-finite values, or exact duplicates.
    pub spots_invalid: u64,
    /// Spots that arrived after they were due (per sensor).
    pub spots_late: u64,
    /// Spots without variometer coverage (per sensor).
    pub spots_uncovered: u64,
    /// Matrices published.
    pub matrices: u64,
    /// Corrected samples published.
    pub corrected: u64,
}

/// Spots are ordered by time, then by their values, so that two different spots at one instant
/// are processed in an order that does not depend on arrival.
type SpotKey = (i64, [u64; 3]);

fn spot_key(spot: &AbsoluteSpot) -> SpotKey {
    (spot.t_ns, spot.xyz.map(f64::to_bits))
}

#[derive(Debug, Default)]
struct SensorState {
    samples: VecDeque<VariometerSample>,
    nominal_interval_ns: Option<i64>,
    event_time_ns: Option<i64>,
    pending: BTreeMap<SpotKey, AbsoluteSpot>,
    pairs: VecDeque<SpotPair>,
    uncovered_ns: VecDeque<i64>,
    seq: u64,
    current: Option<CalibrationMatrix>,
    last_full_matrix: Option<[[f64; 3]; 3]>,
}

#[derive(Debug, Default)]
struct StationState {
    /// Spots kept for sensors that appear later (the last window's worth).
    spots: BTreeMap<SpotKey, AbsoluteSpot>,
    sensors: BTreeMap<String, SensorState>,
}

/// The calibration node's state for every station and sensor it serves.
#[derive(Debug, Default)]
pub struct Calibrator {
    settings: CalibratorSettings,
    stations: BTreeMap<String, StationState>,
    stats: Stats,
}

impl Calibrator {
    /// A fresh node (no persisted state).
    pub fn new(settings: CalibratorSettings) -> Calibrator {
        Calibrator {
            settings,
            stations: BTreeMap::new(),
            stats: Stats::default(),
        }
    }

    /// The settings in use.
    pub fn settings(&self) -> &CalibratorSettings {
        &self.settings
    }

    /// What the node has seen so far.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// The newest matrix of a station's sensor.
    pub fn current_matrix(&self, station: &str, sensor: &str) -> Option<&CalibrationMatrix> {
        self.stations
            .get(station)?
            .sensors
            .get(sensor)?
            .current
            .as_ref()
    }

    /// The station/sensor pairs served, in order.
    pub fn sensors(&self) -> Vec<(String, String)> {
        self.stations
            .iter()
            .flat_map(|(st, s)| s.sensors.keys().map(move |se| (st.clone(), se.clone())))
            .collect()
    }

    /// Takes an absolute spot.
    pub fn on_spot(&mut self, spot: AbsoluteSpot, out: &mut Vec<Output>) {
        if !spot.xyz.iter().all(|x| x.is_finite())
            || spot
                .sigma
                .is_some_and(|s| !s.iter().all(|s| s.is_finite() && *s > 0.0))
        {
            self.stats.spots_invalid += 1;
            return;
        }
        let key = spot_key(&spot);
        let station = self.stations.entry(spot.station.clone()).or_default();
        if station.spots.contains_key(&key) {
            self.stats.spots_invalid += 1;
            return;
        }
        self.stats.spots += 1;
        for (sensor_id, sensor) in &mut station.sensors {
            let late = sensor
                .event_time_ns
                .is_some_and(|now| spot.t_ns + self.settings.lateness_ns < now);
            if late {
                self.stats.spots_late += 1;
                out.extend(late_outputs(&self.settings, &spot, sensor_id, sensor));
            } else {
                sensor.pending.insert(key, spot.clone());
            }
        }
        station.spots.insert(key, spot);
        if let Window::Span(w) = self.settings.window {
            let newest = station.spots.keys().next_back().map_or(i64::MIN, |k| k.0);
            let horizon = newest.saturating_sub(w + self.settings.lateness_ns);
            station.spots.retain(|k, _| k.0 > horizon);
        }
    }

    /// Takes a variometer batch.
    pub fn on_variometer(&mut self, batch: VariometerBatch, out: &mut Vec<Output>) {
        let settings = &self.settings;
        let station = self.stations.entry(batch.station.clone()).or_default();
        if !station.sensors.contains_key(&batch.sensor) {
            let sensor = SensorState {
                pending: station.spots.clone(),
                ..SensorState::default()
            };
            station.sensors.insert(batch.sensor.clone(), sensor);
        }
        let sensor = station
            .sensors
            .get_mut(&batch.sensor)
            .expect("inserted above");
        let mut corrected: Vec<CorrectedSample> = Vec::new();
        let mut corrected_with = sensor.current.as_ref().map(|m| (m.seq, m.t_ns));
        for sample in batch.samples {
            if sensor.event_time_ns.is_some_and(|last| sample.t_ns <= last) {
                self.stats.samples_out_of_order += 1;
                continue;
            }
            if let Some(last) = sensor.samples.back() {
                let step = sample.t_ns - last.t_ns;
                sensor.nominal_interval_ns =
                    Some(sensor.nominal_interval_ns.map_or(step, |n| n.min(step)));
            }
            // Spots due before this sample are processed first, with the samples so far.
            while let Some((key, _)) = sensor.pending.first_key_value() {
                if key.0 + settings.lateness_ns >= sample.t_ns {
                    break;
                }
                let (_, spot) = sensor.pending.pop_first().expect("non-empty");
                process_due_spot(
                    settings,
                    &mut self.stats,
                    &batch.station,
                    &batch.sensor,
                    sensor,
                    &spot,
                    out,
                );
            }
            let newest = sensor.current.as_ref().map(|m| (m.seq, m.t_ns));
            if newest != corrected_with {
                // The matrix changed: what was corrected so far used the previous one.
                flush_corrected(
                    settings,
                    &mut self.stats,
                    &batch.station,
                    &batch.sensor,
                    corrected_with,
                    &mut corrected,
                    out,
                );
                corrected_with = newest;
            }
            sensor.event_time_ns = Some(sample.t_ns);
            sensor.samples.push_back(sample);
            self.stats.samples += 1;
            if let Some(matrix) = &sensor.current {
                corrected.push(correct(settings, matrix, &sample));
            }
        }
        flush_corrected(
            settings,
            &mut self.stats,
            &batch.station,
            &batch.sensor,
            corrected_with,
            &mut corrected,
            out,
        );
        // Keep what pairing a not-yet-due spot can still need.
        if let Some(now) = sensor.event_time_ns {
            let keep_after = now - settings.lateness_ns - 2 * tolerance_ns(settings, sensor);
            while sensor.samples.len() > 2 && sensor.samples[1].t_ns < keep_after {
                sensor.samples.pop_front();
            }
        }
    }

    /// End of input: every pending spot becomes due (spots after the last sample are
    /// uncovered).
    pub fn flush(&mut self, out: &mut Vec<Output>) {
        for (station_id, station) in &mut self.stations {
            for (sensor_id, sensor) in &mut station.sensors {
                while let Some((_, spot)) = sensor.pending.pop_first() {
                    process_due_spot(
                        &self.settings,
                        &mut self.stats,
                        station_id,
                        sensor_id,
                        sensor,
                        &spot,
                        out,
                    );
                }
            }
        }
    }
}

fn tolerance_ns(settings: &CalibratorSettings, sensor: &SensorState) -> i64 {
    let interval = sensor.nominal_interval_ns.unwrap_or(0);
    (interval as f64 * settings.gap_tolerance_samples).round() as i64
}

fn pair_spot(
    settings: &CalibratorSettings,
    sensor: &SensorState,
    spot: &AbsoluteSpot,
) -> Option<[f64; 3]> {
    let (a, b) = sensor.samples.as_slices();
    let samples: Vec<VariometerSample>;
    let slice = if b.is_empty() {
        a
    } else {
        samples = sensor.samples.iter().copied().collect();
        &samples
    };
    interpolate(slice, spot.t_ns, tolerance_ns(settings, sensor)).ok()
}

fn late_outputs(
    settings: &CalibratorSettings,
    spot: &AbsoluteSpot,
    sensor_id: &str,
    sensor: &SensorState,
) -> Vec<Output> {
    let v = pair_spot(settings, sensor, spot);
    let (matrix, seq) = sensor
        .current
        .as_ref()
        .map_or((crate::fit::IDENTITY, 0), |m| (m.matrix, m.seq));
    let baseline = BaselinePoint {
        station: spot.station.clone(),
        sensor: sensor_id.to_string(),
        t_ns: spot.t_ns,
        status: BaselineStatus::Late,
        before: v.map_or([f64::NAN; 3], |v| baseline::before(&spot.xyz, &v)),
        after: v.map_or([f64::NAN; 3], |v| baseline::after(&spot.xyz, &matrix, &v)),
        matrix_seq: seq,
    };
    let now = sensor.event_time_ns.unwrap_or(spot.t_ns);
    let alert = Alert {
        station: spot.station.clone(),
        sensor: Some(sensor_id.to_string()),
        node: None,
        stream: Some(spot.topic().key()),
        t_ns: now,
        kind: AlertKind::Late,
        severity: Severity::Warning,
        size: (now - spot.t_ns) as f64 / 1e9,
        span_ns: Some([spot.t_ns, now]),
        confidence: 1.0,
        cleared: false,
        text: format!(
            "spot {} arrived when the variometer was at {}, past the lateness of {} s: not used",
            Iso(spot.t_ns),
            Iso(now),
            settings.lateness_ns / 1_000_000_000
        ),
    };
    vec![Output::Baseline(baseline), Output::Alert(alert)]
}

fn process_due_spot(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    station: &str,
    sensor_id: &str,
    sensor: &mut SensorState,
    spot: &AbsoluteSpot,
    out: &mut Vec<Output>,
) {
    if let Window::Span(w) = settings.window {
        let start = spot.t_ns - w;
        while sensor.pairs.front().is_some_and(|p| p.t_ns <= start) {
            sensor.pairs.pop_front();
        }
        while sensor.uncovered_ns.front().is_some_and(|t| *t <= start) {
            sensor.uncovered_ns.pop_front();
        }
    }
    let Some(variometer) = pair_spot(settings, sensor, spot) else {
        stats.spots_uncovered += 1;
        sensor.uncovered_ns.push_back(spot.t_ns);
        out.push(Output::Baseline(BaselinePoint {
            station: station.to_string(),
            sensor: sensor_id.to_string(),
            t_ns: spot.t_ns,
            status: BaselineStatus::Uncovered,
            before: [f64::NAN; 3],
            after: [f64::NAN; 3],
            matrix_seq: sensor.current.as_ref().map_or(0, |m| m.seq),
        }));
        return;
    };
    let pair = SpotPair {
        t_ns: spot.t_ns,
        spot: spot.xyz,
        variometer,
        sigma: spot.sigma,
    };
    sensor.pairs.push_back(pair);
    let pairs: Vec<SpotPair> = sensor.pairs.iter().copied().collect();
    let Ok(fitted) = fit(&pairs, sensor.last_full_matrix.as_ref(), &settings.fit) else {
        return;
    };
    sensor.seq += 1;
    stats.matrices += 1;
    let matrix = fitted.to_message(
        station,
        sensor_id,
        sensor.seq,
        spot.t_ns,
        sensor.uncovered_ns.iter().copied().collect(),
    );
    if matrix.model == Model::Full {
        sensor.last_full_matrix = Some(matrix.matrix);
    }
    let rejected = fitted.rejected.iter().any(|r| r.t_ns == spot.t_ns);
    out.push(Output::Baseline(BaselinePoint {
        station: station.to_string(),
        sensor: sensor_id.to_string(),
        t_ns: spot.t_ns,
        status: if rejected {
            BaselineStatus::Rejected
        } else {
            BaselineStatus::Used
        },
        before: baseline::before(&spot.xyz, &variometer),
        after: baseline::after(&spot.xyz, &matrix.matrix, &variometer),
        matrix_seq: matrix.seq,
    }));
    let used: Vec<&SpotPair> = pairs
        .iter()
        .filter(|p| !fitted.rejected.iter().any(|r| r.t_ns == p.t_ns))
        .collect();
    let v: Vec<[f64; 3]> = used.iter().map(|p| p.variometer).collect();
    let w: Vec<[f64; 3]> = used.iter().map(|p| p.weights()).collect();
    let before: Vec<[f64; 3]> = used
        .iter()
        .map(|p| baseline::before(&p.spot, &p.variometer))
        .collect();
    let after: Vec<[f64; 3]> = used
        .iter()
        .map(|p| baseline::after(&p.spot, &matrix.matrix, &p.variometer))
        .collect();
    out.push(Output::Diagnostic(Diagnostic {
        station: station.to_string(),
        sensor: sensor_id.to_string(),
        t_ns: spot.t_ns,
        matrix_seq: matrix.seq,
        before: detect(&v, &before, &w),
        after: detect(&v, &after, &w),
    }));
    out.push(Output::Matrix(matrix.clone()));
    sensor.current = Some(matrix);
}

/// Corrects one sample with a published matrix (the formula of [`apply`]).
pub fn correct(
    settings: &CalibratorSettings,
    matrix: &CalibrationMatrix,
    sample: &VariometerSample,
) -> CorrectedSample {
    let xyz = apply(&matrix.matrix, &matrix.offset, &sample.uvw);
    let extrapolated = (0..3).any(|j| {
        let [lo, hi] = matrix.variometer_range[j];
        let margin = settings.extrapolation_margin * (hi - lo);
        let v = sample.uvw[j];
        v.is_finite() && (v < lo - margin || v > hi + margin)
    });
    CorrectedSample {
        t_ns: sample.t_ns,
        xyz,
        f: sample.f + settings.f_pier_correction_nt,
        extrapolated,
    }
}

fn flush_corrected(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    station: &str,
    sensor: &str,
    matrix: Option<(u64, i64)>,
    samples: &mut Vec<CorrectedSample>,
    out: &mut Vec<Output>,
) {
    let (Some((seq, matrix_t_ns)), Some(last)) = (matrix, samples.last()) else {
        return;
    };
    stats.corrected += samples.len() as u64;
    out.push(Output::Corrected(CorrectedBatch {
        station: station.to_string(),
        sensor: sensor.to_string(),
        matrix_seq: seq,
        stale: last.t_ns - matrix_t_ns > settings.stale_after_ns,
        samples: std::mem::take(samples),
    }));
}
