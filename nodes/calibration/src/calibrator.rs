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
//! - nothing is corrected before the first matrix;
//! - each due spot's *innovation* (the spot against the matrix in use before it) is published
//!   on its baseline point, and the §2 detection runs on the innovations of the last
//!   `detection_spots` spots used (`Diagnostic.innovations`);
//! - the full matrix in use is *protected*: a new full fit worse determined at the excursion
//!   (and over the limit) does not replace it ([`crate::fit`]); a scale or orientation alert,
//!   a jump or the end of a drift lifts the protection until the next full matrix;
//! - once a full matrix is determined, every due spot goes through the [`Monitor`] before it
//!   enters the fit. A confirmed jump restarts the window at the jump (the previous matrix is
//!   kept, its offsets refitted on the post-jump spots until the new window determines a full
//!   matrix); while a drift lasts the offsets are refitted on the most recent spots; the
//!   absolute stream is declared silent when the variometer's event time runs
//!   `silent_after + lateness` past the newest spot. Each of these is published as an
//!   [`Alert`], and so is its end.
//!
//! Memory per sensor: the samples of the last `lateness` (plus the gap tolerance), the spot
//! pairs of the window and the monitor's recent spots.

use crate::baseline::{self, apply};
use crate::detection::{detect, detect_innovations, worst_std_error};
use crate::fit::{fit, follow_drift, FitSettings, InUse, SpotPair};
use crate::lsq::PARAMETERS;
use crate::monitor::{confidence, Finding, Innovation, Monitor, MonitorSettings};
use crate::pairing::{interpolate, spike_deviation, Uncovered, SPIKE_HALF_WINDOW_NS};
use geomag_messages::time::{Iso, NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};
use geomag_messages::{
    AbsoluteSpot, Alert, AlertKind, BaselinePoint, BaselineStatus, CalibrationMatrix,
    CorrectedBatch, CorrectedSample, Diagnostic, Message, Model, Severity, UncoveredReason,
    VariometerBatch, VariometerSample, Verdict,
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
    /// A hole in the variometer record longer than this — samples absent (a gap, a forward
    /// clock jump) or incomplete (fill values) — raises a `gap` alert (default 60 s).
    pub gap_alert_ns: i64,
    /// A matrix older than this (event time minus its spot time) marks corrected batches
    /// stale (default 1 day).
    pub stale_after_ns: i64,
    /// Corrected samples are flagged as extrapolated when a component lies outside the
    /// window's range widened by this fraction of its span on each side (default 0.5).
    pub extrapolation_margin: f64,
    /// Added to F in the corrected field (nT, default 0).
    pub f_pier_correction_nt: f64,
    /// Thresholds of the automatic control.
    pub monitor: MonitorSettings,
}

impl Default for CalibratorSettings {
    fn default() -> Self {
        CalibratorSettings {
            window: Window::Span(4 * NANOS_PER_DAY),
            lateness_ns: 15 * NANOS_PER_MINUTE,
            fit: FitSettings::default(),
            gap_tolerance_samples: 2.0,
            gap_alert_ns: 60 * NANOS_PER_SECOND,
            stale_after_ns: NANOS_PER_DAY,
            extrapolation_margin: 0.5,
            f_pier_correction_nt: 0.0,
            monitor: MonitorSettings::default(),
        }
    }
}

/// A message the node publishes.
// A matrix (with its covariance) is the largest variant; outputs are handed to the publisher
// one at a time, so the size costs nothing that a box per output would not cost more.
#[allow(clippy::large_enum_variant)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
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
    /// Alerts raised (not counting the ones that clear).
    pub alerts: u64,
    /// Inputs skipped by a restored node because its state already covers them (samples
    /// and spots the publishers' caches deliver again after a restart).
    pub repeated: u64,
}

/// Steps of the record over which its nominal interval is taken (their median).
const RECENT_STEPS: usize = 63;

/// Spots are ordered by time, then by their values, so that two different spots at one instant
/// are processed in an order that does not depend on arrival.
type SpotKey = (i64, [u64; 3]);

fn spot_key(spot: &AbsoluteSpot) -> SpotKey {
    (spot.t_ns, spot.xyz.map(f64::to_bits))
}

#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct SensorState {
    samples: VecDeque<VariometerSample>,
    /// The most recent sample steps (ns), whose median is the record's nominal interval: one
    /// duplicated or resynchronised sample must not shrink the gap tolerance for good.
    recent_steps: VecDeque<i64>,
    /// The newest sample with U, V and W all present: where a hole in the record begins.
    last_complete_ns: Option<i64>,
    event_time_ns: Option<i64>,
    pending: BTreeMap<SpotKey, AbsoluteSpot>,
    pairs: VecDeque<SpotPair>,
    uncovered_ns: VecDeque<i64>,
    seq: u64,
    current: Option<CalibrationMatrix>,
    /// The newest full matrix: the fallback of offsets-only fits and the monitor's measure of
    /// the spots' scatter.
    last_full: Option<CalibrationMatrix>,
    first_sample_ns: Option<i64>,
    /// Spots before this instant no longer enter the fit (set by a jump or a drift's end).
    window_start_ns: Option<i64>,
    monitor: Monitor,
    /// The variometer value the monitor's levels are referred to (fixed once armed, so that
    /// refitted matrices do not move the levels by `ΔM·v` when `v` is large).
    level_centre: Option<[f64; 3]>,
    /// Since when the absolute stream has been declared silent.
    absolute_silent_since_ns: Option<i64>,
    /// A restored node skips batches up to here: its state already holds them.
    repeats_until_ns: Option<i64>,
    /// The full matrix in use is known wrong or stale (a scale or orientation alert, a
    /// window restart): a worse-determined full fit may replace it.
    protection_lifted: bool,
    /// The out-of-sample checks of the most recent spots used, for the detection on
    /// innovations.
    recent_innovations: VecDeque<RecentInnovation>,
}

/// One spot's out-of-sample check, as the detection on innovations needs it.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct RecentInnovation {
    variometer: [f64; 3],
    innovation: [f64; 3],
    weights: [f64; 3],
    /// Standard errors of the coefficients of the matrix that predicted it.
    matrix_std_error: [[f64; 3]; 3],
}

/// A spot as its station keeps it: the message without the ids the station already holds.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct KeptSpot {
    t_ns: i64,
    xyz: [f64; 3],
    f: f64,
    d_deg: f64,
    i_deg: f64,
    sigma: Option<[f64; 3]>,
    variometer: Option<[f64; 3]>,
    /// Index of the spot's (instrument, pier) in [`KeptSpots::sources`].
    source: usize,
}

/// The spots a station keeps for sensors that appear later (the last window's worth), in
/// [`SpotKey`] order. Compact: a full 4-day window is a few hundred spots per station, and a
/// node serves many stations.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct KeptSpots {
    spots: VecDeque<KeptSpot>,
    /// The distinct (instrument, pier) of the kept spots.
    sources: Vec<(String, String)>,
}

impl KeptSpots {
    fn key(spot: &KeptSpot) -> SpotKey {
        (spot.t_ns, spot.xyz.map(f64::to_bits))
    }

    /// Where `key` is, or would be inserted.
    fn position(&self, key: &SpotKey) -> Result<usize, usize> {
        self.spots.binary_search_by(|s| KeptSpots::key(s).cmp(key))
    }

    fn contains(&self, key: &SpotKey) -> bool {
        self.position(key).is_ok()
    }

    fn insert(&mut self, spot: &AbsoluteSpot) {
        let key = spot_key(spot);
        let Err(at) = self.position(&key) else {
            return;
        };
        let source = (spot.instrument.as_str(), spot.pier.as_str());
        let source = match self
            .sources
            .iter()
            .position(|(i, p)| (i.as_str(), p.as_str()) == source)
        {
            Some(k) => k,
            None => {
                self.sources
                    .push((spot.instrument.clone(), spot.pier.clone()));
                self.sources.len() - 1
            }
        };
        self.spots.insert(
            at,
            KeptSpot {
                t_ns: spot.t_ns,
                xyz: spot.xyz,
                f: spot.f,
                d_deg: spot.d_deg,
                i_deg: spot.i_deg,
                sigma: spot.sigma,
                variometer: spot.variometer,
                source,
            },
        );
    }

    /// Drops the spots at or before `horizon`.
    fn drop_until(&mut self, horizon: i64) {
        while self.spots.front().is_some_and(|s| s.t_ns <= horizon) {
            self.spots.pop_front();
        }
    }

    fn newest_ns(&self) -> Option<i64> {
        self.spots.back().map(|s| s.t_ns)
    }

    /// The kept spots as messages of `station`, by key.
    fn to_messages(&self, station: &str) -> BTreeMap<SpotKey, AbsoluteSpot> {
        self.spots
            .iter()
            .map(|s| {
                let (instrument, pier) = &self.sources[s.source];
                let spot = AbsoluteSpot {
                    station: station.to_string(),
                    instrument: instrument.clone(),
                    pier: pier.clone(),
                    t_ns: s.t_ns,
                    xyz: s.xyz,
                    f: s.f,
                    d_deg: s.d_deg,
                    i_deg: s.i_deg,
                    sigma: s.sigma,
                    variometer: s.variometer,
                };
                (KeptSpots::key(s), spot)
            })
            .collect()
    }
}

#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct StationState {
    /// Spots kept for sensors that appear later.
    spots: KeptSpots,
    /// Boxed: a map node has room for eleven entries, and most stations have one sensor.
    sensors: BTreeMap<String, Box<SensorState>>,
    /// The newest spot received: its time and its stream's key.
    newest_spot: Option<(i64, String)>,
    /// The newest spot received per absolute instrument.
    newest_by_instrument: BTreeMap<String, i64>,
    /// A restored node skips spots of an instrument up to here: its state already holds them.
    repeats_until_by_instrument: BTreeMap<String, i64>,
}

/// The calibration node's state for every station and sensor it serves.
#[derive(Debug, Default)]
pub struct Calibrator {
    settings: CalibratorSettings,
    stations: BTreeMap<String, StationState>,
    stats: Stats,
}

impl Calibrator {
    /// The node's state as bytes, for a restart that continues where it stopped
    /// ([`Calibrator::restore`]). The settings are named in it, not stored.
    pub fn save_state(&self) -> Vec<u8> {
        crate::state::encode(&self.settings, &(&self.stations, &self.stats))
    }

    /// A node continuing from [`Calibrator::save_state`]'s bytes, with the same settings.
    ///
    /// # Errors
    /// [`StateError`](crate::state::StateError) when the bytes are not a state of this
    /// version, or were written with other settings.
    pub fn restore(
        settings: CalibratorSettings,
        bytes: &[u8],
    ) -> Result<Calibrator, crate::state::StateError> {
        let (mut stations, stats): (BTreeMap<String, StationState>, Stats) =
            crate::state::decode(&settings, bytes)?;
        for station in stations.values_mut() {
            station.repeats_until_by_instrument = station.newest_by_instrument.clone();
            for sensor in station.sensors.values_mut() {
                sensor.repeats_until_ns = sensor.event_time_ns;
            }
        }
        Ok(Calibrator {
            settings,
            stations,
            stats,
        })
    }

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
        if station
            .repeats_until_by_instrument
            .get(&spot.instrument)
            .is_some_and(|until| spot.t_ns <= *until)
        {
            self.stats.repeated += 1;
            return;
        }
        match station.newest_by_instrument.get_mut(&spot.instrument) {
            Some(newest) => *newest = (*newest).max(spot.t_ns),
            None => {
                station
                    .newest_by_instrument
                    .insert(spot.instrument.clone(), spot.t_ns);
            }
        }
        if station.spots.contains(&key) {
            self.stats.spots_invalid += 1;
            return;
        }
        self.stats.spots += 1;
        if station
            .newest_spot
            .as_ref()
            .is_none_or(|(t, _)| spot.t_ns > *t)
        {
            station.newest_spot = Some((spot.t_ns, spot.topic().key()));
        }
        for (sensor_id, sensor) in &mut station.sensors {
            if let Some(since) = sensor.absolute_silent_since_ns.take() {
                out.push(Output::Alert(Alert {
                    station: spot.station.clone(),
                    sensor: Some(sensor_id.clone()),
                    node: None,
                    stream: Some(spot.topic().key()),
                    t_ns: spot.t_ns,
                    kind: AlertKind::Silent,
                    severity: Severity::Info,
                    size: (spot.t_ns - since) as f64 / NANOS_PER_SECOND as f64,
                    span_ns: Some([since, spot.t_ns]),
                    confidence: 1.0,
                    cleared: true,
                    text: format!(
                        "absolute spots are back at {} after a silence from {}",
                        Iso(spot.t_ns),
                        Iso(since)
                    ),
                }));
            }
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
        station.spots.insert(&spot);
        if let Window::Span(w) = self.settings.window {
            let newest = station.spots.newest_ns().unwrap_or(i64::MIN);
            station
                .spots
                .drop_until(newest.saturating_sub(w + self.settings.lateness_ns));
        }
    }

    /// Takes a variometer batch.
    pub fn on_variometer(&mut self, batch: VariometerBatch, out: &mut Vec<Output>) {
        let settings = &self.settings;
        if !self.stations.contains_key(&batch.station) {
            self.stations
                .insert(batch.station.clone(), StationState::default());
        }
        let station = self
            .stations
            .get_mut(&batch.station)
            .expect("inserted above");
        if !station.sensors.contains_key(&batch.sensor) {
            let sensor = SensorState {
                pending: station.spots.to_messages(&batch.station),
                ..SensorState::default()
            };
            station
                .sensors
                .insert(batch.sensor.clone(), Box::new(sensor));
        }
        let sensor = station
            .sensors
            .get_mut(&batch.sensor)
            .expect("inserted above");
        if let (Some(until), Some(last)) = (sensor.repeats_until_ns, batch.samples.last()) {
            if last.t_ns <= until {
                self.stats.repeated += batch.samples.len() as u64;
                return;
            }
        }
        let mut corrected: Vec<CorrectedSample> = Vec::new();
        let mut corrected_with = sensor.current.as_ref().map(|m| (m.seq, m.t_ns));
        let stream = batch.topic().key();
        for sample in batch.samples {
            if sensor.event_time_ns.is_some_and(|last| sample.t_ns <= last) {
                self.stats.samples_out_of_order += 1;
                continue;
            }
            if let Some(last) = sensor.samples.back() {
                let step = sample.t_ns - last.t_ns;
                sensor.recent_steps.push_back(step);
                if sensor.recent_steps.len() > RECENT_STEPS {
                    sensor.recent_steps.pop_front();
                }
            }
            if sample.uvw.iter().all(|x| x.is_finite()) {
                if let Some(since) = sensor.last_complete_ns {
                    if sample.t_ns - since > settings.gap_alert_ns {
                        self.stats.alerts += 1;
                        out.push(Output::Alert(gap_alert(
                            &batch.station,
                            &batch.sensor,
                            &stream,
                            since,
                            sample.t_ns,
                            nominal_interval_ns(sensor),
                        )));
                    }
                }
                sensor.last_complete_ns = Some(sample.t_ns);
            }
            // Spots due before this sample are processed first, before it is corrected. The
            // sample already brackets them: a spot in a hole it closes is in a gap, not
            // outside the record.
            sensor.samples.push_back(sample);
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
            sensor.first_sample_ns.get_or_insert(sample.t_ns);
            if sensor.absolute_silent_since_ns.is_none() {
                let (since, stream) = match &station.newest_spot {
                    Some((t, key)) => (*t, Some(key.clone())),
                    None => (sensor.first_sample_ns.unwrap_or(sample.t_ns), None),
                };
                let silent = &settings.monitor;
                // Declared only once no spot can still arrive in time to break the silence,
                // so that the alert does not depend on how the input was batched.
                if sample.t_ns - since > silent.silent_after_ns + settings.lateness_ns {
                    sensor.absolute_silent_since_ns = Some(since);
                    self.stats.alerts += 1;
                    out.push(Output::Alert(Alert {
                        station: batch.station.clone(),
                        sensor: Some(batch.sensor.clone()),
                        node: None,
                        stream,
                        t_ns: since + silent.silent_after_ns,
                        kind: AlertKind::Silent,
                        severity: Severity::Warning,
                        size: silent.silent_after_ns as f64 / NANOS_PER_SECOND as f64,
                        span_ns: Some([since, since + silent.silent_after_ns]),
                        confidence: 1.0,
                        cleared: false,
                        text: format!(
                            "no absolute spot since {}: the absolute stream has been silent for {} s of variometer time",
                            Iso(since),
                            silent.silent_after_ns / NANOS_PER_SECOND
                        ),
                    }));
                }
            }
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
        // Keep what pairing a not-yet-due spot can still need: its neighbours and the spike
        // guard's window.
        if let Some(now) = sensor.event_time_ns {
            let tolerance = tolerance_ns(settings, sensor);
            let reach = (2 * tolerance).max(SPIKE_HALF_WINDOW_NS + tolerance);
            let keep_after = now - settings.lateness_ns - reach;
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

/// The record's nominal sampling interval: the median of its recent steps (0 before two
/// samples).
fn nominal_interval_ns(sensor: &SensorState) -> i64 {
    let mut steps: Vec<i64> = sensor.recent_steps.iter().copied().collect();
    if steps.is_empty() {
        return 0;
    }
    let middle = steps.len() / 2;
    *steps.select_nth_unstable(middle).1
}

fn tolerance_ns(settings: &CalibratorSettings, sensor: &SensorState) -> i64 {
    (nominal_interval_ns(sensor) as f64 * settings.gap_tolerance_samples).round() as i64
}

/// The `gap` alert of a hole in a record from its last complete sample `since` to the next,
/// at `until`.
fn gap_alert(
    station: &str,
    sensor: &str,
    stream: &str,
    since: i64,
    until: i64,
    interval_ns: i64,
) -> Alert {
    let missing = if interval_ns > 0 {
        ((until - since) as f64 / interval_ns as f64).round() - 1.0
    } else {
        f64::NAN
    };
    Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        stream: Some(stream.to_string()),
        t_ns: until,
        kind: AlertKind::Gap,
        severity: Severity::Warning,
        size: missing,
        span_ns: Some([since, until]),
        confidence: 1.0,
        cleared: false,
        text: format!(
            "the variometer record has no complete sample from {} to {} ({} s, {missing} samples): spots there are uncovered",
            Iso(since),
            Iso(until),
            (until - since) as f64 / NANOS_PER_SECOND as f64
        ),
    }
}

/// The variometer at the spot's instant: the values the spot was reduced with when it
/// carries them, else interpolated in the record and checked by the spike guard.
fn pair_spot(
    settings: &CalibratorSettings,
    sensor: &SensorState,
    spot: &AbsoluteSpot,
) -> Result<[f64; 3], Uncovered> {
    if let Some(v) = spot.variometer.filter(|v| v.iter().all(|x| x.is_finite())) {
        return Ok(v);
    }
    let (a, b) = sensor.samples.as_slices();
    let samples: Vec<VariometerSample>;
    let slice = if b.is_empty() {
        a
    } else {
        samples = sensor.samples.iter().copied().collect();
        &samples
    };
    let value = interpolate(slice, spot.t_ns, tolerance_ns(settings, sensor))?;
    match spike_deviation(slice, spot.t_ns, &value) {
        Some(deviation_nt) => Err(Uncovered::Spike { deviation_nt }),
        None => Ok(value),
    }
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
    let innovation = match (&v, &sensor.current) {
        (Ok(variometer), Some(current)) => innovation_against(
            current,
            &SpotPair {
                t_ns: spot.t_ns,
                spot: spot.xyz,
                variometer: *variometer,
                sigma: spot.sigma,
            },
        ),
        _ => [f64::NAN; 3],
    };
    let baseline = BaselinePoint {
        station: spot.station.clone(),
        sensor: sensor_id.to_string(),
        t_ns: spot.t_ns,
        status: BaselineStatus::Late,
        before: v.map_or([f64::NAN; 3], |v| baseline::before(&spot.xyz, &v)),
        after: v.map_or([f64::NAN; 3], |v| baseline::after(&spot.xyz, &matrix, &v)),
        matrix_seq: seq,
        innovation,
        uncovered_reason: v.err().map(uncovered_reason),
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
    let variometer = match pair_spot(settings, sensor, spot) {
        Ok(v) => v,
        Err(why) => {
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
                innovation: [f64::NAN; 3],
                uncovered_reason: Some(uncovered_reason(why)),
            }));
            return;
        }
    };
    let pair = SpotPair {
        t_ns: spot.t_ns,
        spot: spot.xyz,
        variometer,
        sigma: spot.sigma,
    };
    // The out-of-sample check: the spot against the matrix in use before it, whose
    // coefficients' errors are those of the newest full matrix (an offsets-only matrix keeps
    // its coefficients).
    let innovation = sensor
        .current
        .as_ref()
        .map_or([f64::NAN; 3], |m| innovation_against(m, &pair));
    let predictor_std_error = sensor.last_full.as_ref().map(|m| m.std_error_matrix);
    if let (Some(full), Some(current)) = (&sensor.last_full, &sensor.current) {
        if full.spots_used as usize >= settings.monitor.arm_after_spots {
            let centre = *sensor
                .level_centre
                .get_or_insert(full.variometer_range.map(|[lo, hi]| 0.5 * (lo + hi)));
            let innovation = innovation_of(&settings.monitor, full, current, centre, &pair);
            let findings = sensor.monitor.observe(&settings.monitor, innovation);
            for finding in findings {
                match finding {
                    Finding::Jump { first_after_ns, .. } => {
                        sensor.window_start_ns = Some(first_after_ns);
                        sensor.monitor.reset();
                        sensor.protection_lifted = true;
                    }
                    Finding::DriftEnded {
                        stable_since_ns, ..
                    } => {
                        sensor.window_start_ns = Some(stable_since_ns);
                        sensor.protection_lifted = true;
                    }
                    Finding::Appearing { .. } => sensor.protection_lifted = true,
                    _ => {}
                }
                let alert = alert_of(station, sensor_id, spot.t_ns, &finding);
                if !alert.cleared {
                    stats.alerts += 1;
                }
                out.push(Output::Alert(alert));
            }
        }
    }
    if let Some(start) = sensor.window_start_ns {
        sensor.pairs.retain(|p| p.t_ns >= start);
        sensor.uncovered_ns.retain(|t| *t >= start);
    }
    let drifting = sensor.monitor.drifting();
    if drifting {
        // The offsets follow the drift: only the most recent spots enter the fit, and the
        // offsets-only fit on them becomes a line in time.
        let keep = settings.monitor.drift_refit_spots.max(1) - 1;
        while sensor.pairs.len() > keep {
            sensor.pairs.pop_front();
        }
    }
    sensor.pairs.push_back(pair);
    let pairs: Vec<SpotPair> = sensor.pairs.iter().copied().collect();
    let in_use = sensor.last_full.as_ref().map(|m| InUse {
        protected: !sensor.protection_lifted,
        ..InUse::of(m)
    });
    let Ok(mut fitted) = fit(&pairs, in_use.as_ref(), &settings.fit) else {
        return;
    };
    if drifting && fitted.model == Model::OffsetsOnly {
        follow_drift(&mut fitted, &pairs, spot.t_ns);
    }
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
        sensor.last_full = Some(matrix.clone());
        sensor.protection_lifted = false;
    }
    let rejected = fitted.rejected.iter().any(|r| r.t_ns == spot.t_ns);
    if let (false, true, Some(predictor)) = (
        rejected,
        innovation.iter().all(|i| i.is_finite()),
        &predictor_std_error,
    ) {
        sensor.recent_innovations.push_back(RecentInnovation {
            variometer,
            innovation,
            weights: pair.weights(),
            matrix_std_error: *predictor,
        });
        while sensor.recent_innovations.len() > settings.monitor.detection_spots.max(1) {
            sensor.recent_innovations.pop_front();
        }
    }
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
        innovation,
        uncovered_reason: None,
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
        innovations: innovations_detection(&sensor.recent_innovations),
    }));
    out.push(Output::Matrix(matrix.clone()));
    sensor.current = Some(matrix);
}

/// The detection of paper §2 on the innovations of the recent spots, once they outnumber the
/// regression's parameters twice.
fn innovations_detection(
    recent: &VecDeque<RecentInnovation>,
) -> Option<[geomag_messages::ComponentDetection; 3]> {
    if recent.len() < 2 * PARAMETERS {
        return None;
    }
    let v: Vec<[f64; 3]> = recent.iter().map(|r| r.variometer).collect();
    let i: Vec<[f64; 3]> = recent.iter().map(|r| r.innovation).collect();
    let w: Vec<[f64; 3]> = recent.iter().map(|r| r.weights).collect();
    let matrix_se = worst_std_error(recent.iter().map(|r| &r.matrix_std_error));
    Some(detect_innovations(&v, &i, &w, &matrix_se))
}

/// `spot − (M·v + o(t))` with a published matrix (its offsets on their drift line).
fn innovation_against(matrix: &CalibrationMatrix, pair: &SpotPair) -> [f64; 3] {
    let predicted = apply(
        &matrix.matrix,
        &matrix.offset_at(pair.t_ns),
        &pair.variometer,
    );
    [0, 1, 2].map(|c| pair.spot[c] - predicted[c])
}

fn uncovered_reason(why: Uncovered) -> UncoveredReason {
    match why {
        Uncovered::OutsideSpan => UncoveredReason::Outside,
        Uncovered::Gap { .. } => UncoveredReason::Gap,
        Uncovered::MissingValue => UncoveredReason::Missing,
        Uncovered::Spike { .. } => UncoveredReason::Spike,
    }
}

/// The spot against the matrix in use before it, with the innovation's predicted standard
/// deviation (see [`crate::monitor`]): the scatter and the slopes' uncertainty come from the
/// newest full matrix (an offsets-only refit on a few spots cannot measure them), the
/// offsets' uncertainty from the matrix in use.
fn innovation_of(
    settings: &MonitorSettings,
    full: &CalibrationMatrix,
    current: &CalibrationMatrix,
    level_centre: [f64; 3],
    pair: &SpotPair,
) -> Innovation {
    let predicted = apply(
        &current.matrix,
        &current.offset_at(pair.t_ns),
        &pair.variometer,
    );
    // The spots' scatter σ from the n − 4 variance of the full fit's residuals (its RMS is
    // over n). σ is estimated with n − 4 degrees of freedom: widened by the first
    // Cornish–Fisher term of Student's t at the critical z, 1 + (z² + 1)/(4ν), the tests'
    // normal thresholds keep their false-alarm rate (12 % at the 48 spots the monitor arms
    // on, 3 % at 192).
    let n = f64::from(full.spots_used);
    let dof = n - PARAMETERS as f64;
    let student = 1.0 + (settings.z_critical.powi(2) + 1.0) / (4.0 * dof);
    let scatter = |c: usize| {
        if dof > 0.0 {
            full.residual_rms[c] * (n / dof).sqrt() * student
        } else {
            f64::INFINITY
        }
    };
    let from_level_centre = [0, 1, 2].map(|j| pair.variometer[j] - level_centre[j]);
    let level = baseline::after(&pair.spot, &current.matrix, &from_level_centre);
    // The slopes' errors weigh with the distance from the middle of the fitted range.
    let from_centre = [0, 1, 2].map(|j| {
        let [lo, hi] = full.variometer_range[j];
        pair.variometer[j] - 0.5 * (lo + hi)
    });
    Innovation {
        t_ns: pair.t_ns,
        residual: [0, 1, 2].map(|c| pair.spot[c] - predicted[c]),
        level,
        sigma: [0, 1, 2].map(|c| {
            let slopes: f64 = (0..3)
                .map(|j| (full.std_error_matrix[c][j] * from_centre[j]).powi(2))
                .sum();
            let offsets = if current.model == Model::Full {
                full.field_uncertainty[c]
            } else {
                current.field_uncertainty[c].max(full.field_uncertainty[c])
            };
            let variance = scatter(c).powi(2) + offsets.powi(2) + slopes;
            let sigma = variance.sqrt();
            if sigma.is_finite() {
                sigma.max(settings.min_sigma_nt)
            } else {
                f64::INFINITY
            }
        }),
        variometer: pair.variometer,
        matrix_std_error: full.std_error_matrix,
    }
}

const COMPONENTS: [&str; 3] = ["X", "Y", "Z"];

/// The alert that tells an operator about a finding of the monitor.
fn alert_of(station: &str, sensor: &str, t_ns: i64, finding: &Finding) -> Alert {
    let alert = |kind, severity, size, span_ns, confidence, cleared, text| Alert {
        station: station.to_string(),
        sensor: Some(sensor.to_string()),
        node: None,
        stream: None,
        t_ns,
        kind,
        severity,
        size,
        span_ns,
        confidence,
        cleared,
        text,
    };
    match *finding {
        Finding::Jump {
            component,
            size_nt,
            z,
            last_before_ns,
            first_after_ns,
        } => {
            let from = last_before_ns.unwrap_or(first_after_ns);
            alert(
                AlertKind::Jump,
                if size_nt.abs() >= 5.0 { Severity::Critical } else { Severity::Warning },
                size_nt,
                Some([from, t_ns]),
                confidence(z),
                false,
                format!(
                    "baseline jump of {size_nt:+.2} nT in {} between {} and {} ({:.1} σ); the window restarts at {}; corrected data from {} to {} are stale",
                    COMPONENTS[component],
                    Iso(from),
                    Iso(first_after_ns),
                    z.abs(),
                    Iso(first_after_ns),
                    Iso(from),
                    Iso(t_ns)
                ),
            )
        }
        Finding::DriftStarted {
            component,
            rate_nt_per_day,
            z,
            since_ns,
        } => alert(
            AlertKind::Drift,
            Severity::Warning,
            rate_nt_per_day,
            Some([since_ns, t_ns]),
            confidence(z),
            false,
            format!(
                "baseline drift of {rate_nt_per_day:+.1} nT/day in {} since {} ({:.1} σ); the offsets now follow a drift line through the most recent spots",
                COMPONENTS[component],
                Iso(since_ns),
                z.abs()
            ),
        ),
        Finding::DriftEnded {
            component,
            rate_nt_per_day,
            stable_since_ns,
        } => alert(
            AlertKind::Drift,
            Severity::Info,
            rate_nt_per_day,
            Some([stable_since_ns, t_ns]),
            1.0,
            true,
            format!(
                "the baseline drift in {} stopped ({rate_nt_per_day:+.1} nT/day since {}); the window restarts there",
                COMPONENTS[component],
                Iso(stable_since_ns)
            ),
        ),
        Finding::ResidualsOut {
            component,
            worst_nt,
            since_ns,
        } => alert(
            AlertKind::Residuals,
            Severity::Warning,
            worst_nt,
            Some([since_ns, t_ns]),
            1.0,
            false,
            format!(
                "spots disagree with the calibration in {} by up to {worst_nt:.2} nT since {}",
                COMPONENTS[component],
                Iso(since_ns)
            ),
        ),
        Finding::ResidualsBack {
            component,
            since_ns,
        } => alert(
            AlertKind::Residuals,
            Severity::Info,
            0.0,
            Some([since_ns, t_ns]),
            1.0,
            true,
            format!(
                "spots agree with the calibration in {} again since {}",
                COMPONENTS[component],
                Iso(since_ns)
            ),
        ),
        Finding::Appearing {
            verdict,
            component,
            slope,
        } => alert(
            if verdict == Verdict::Scale { AlertKind::Scale } else { AlertKind::Orientation },
            Severity::Warning,
            slope,
            None,
            1.0,
            false,
            format!(
                "the recent spots' residuals in {} follow the variometer (slope {slope:+.4}): {} error appearing",
                COMPONENTS[component],
                verdict.as_str()
            ),
        ),
        Finding::Disappeared { verdict, component } => alert(
            if verdict == Verdict::Scale { AlertKind::Scale } else { AlertKind::Orientation },
            Severity::Info,
            0.0,
            None,
            1.0,
            true,
            format!(
                "the {} error in {} is no longer seen in the recent spots",
                verdict.as_str(),
                COMPONENTS[component]
            ),
        ),
    }
}

/// Corrects one sample with a published matrix (the formula of [`apply`]).
pub fn correct(
    settings: &CalibratorSettings,
    matrix: &CalibrationMatrix,
    sample: &VariometerSample,
) -> CorrectedSample {
    let xyz = apply(&matrix.matrix, &matrix.offset_at(sample.t_ns), &sample.uvw);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn spot(t_s: i64, instrument: &str, pier: &str, x: f64) -> AbsoluteSpot {
        let mut spot = AbsoluteSpot::new("DOU", instrument, t_s * NANOS_PER_SECOND, [x, 1.0, 2.0]);
        spot.pier = pier.to_string();
        // Finite throughout, so that the messages compare equal.
        (spot.f, spot.d_deg, spot.i_deg) = (3.0, -1.5, 65.0);
        spot.sigma = Some([0.1, 0.2, 0.3]);
        spot
    }

    #[test]
    fn kept_spots_give_back_the_messages_in_key_order_once_each() {
        let spots = [
            spot(30, "autodif", "A", 1.0),
            spot(10, "diflux", "B", 2.0),
            spot(20, "autodif", "A", 3.0),
            spot(20, "autodif", "A", 0.5),
            spot(40, "diflux", "", 4.0),
        ];
        let mut kept = KeptSpots::default();
        for s in &spots {
            kept.insert(s);
        }
        kept.insert(&spots[0]);
        assert!(kept.contains(&spot_key(&spots[1])));
        assert_eq!(kept.sources.len(), 3, "(instrument, pier) kept once each");
        let mut expected: Vec<AbsoluteSpot> = spots.to_vec();
        expected.sort_by_key(spot_key);
        let back: Vec<AbsoluteSpot> = kept.to_messages("DOU").into_values().collect();
        assert_eq!(back, expected);

        kept.drop_until(20 * NANOS_PER_SECOND);
        let times: Vec<i64> = kept
            .spots
            .iter()
            .map(|s| s.t_ns / NANOS_PER_SECOND)
            .collect();
        assert_eq!(times, [30, 40]);
        assert_eq!(kept.newest_ns(), Some(40 * NANOS_PER_SECOND));
        assert!(!kept.contains(&spot_key(&spots[1])));
    }
}
