//! The calibration node's state machine, in event time and without I/O.
//!
//! One [`Calibrator`] serves any number of stations and sensors. Feed it variometer batches and
//! absolute spots in any interleaving; it returns the messages to publish. Its semantics
//! (docs/contracts.md, "Determinism"):
//! - the *event time* of a sensor is the time of its newest variometer sample;
//! - a spot is *due* for a sensor when a sample later than `t_spot + lateness` arrives (the
//!   lateness of its instrument: `lateness_for`, else `lateness`); due spots are processed in
//!   the order they become due, one at a time: paired with the variometer values the spot
//!   carries, else the variometer interpolated at its instant (or declared uncovered), then
//!   one fit runs over the window's spots so far;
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
//!   [`Alert`], and so is its end;
//! - an operator event is due like a spot (its time plus the events' lateness) and is applied
//!   before the spots due with it: the monitor starts afresh, the window restarts there, or
//!   the state estimate re-opens what its kind concerns ([`crate::events`]);
//! - a spot carries the variometer's temperatures at its instant ([`temperature_at`]), and a
//!   sample is corrected with its own or the held ones ([`TemperatureHold`]), with the matrix's
//!   temperature terms ([`Correction`]).
//!
//! Memory per sensor: the samples of the last `lateness` (plus the gap tolerance, or the
//! temperature gap once the record has shown a temperature), the spot pairs of the window, the
//! monitor's recent spots and the state estimate's lean history.
//!
//! # Layout
//! - this file: [`Calibrator`] (its inputs, accessors and saved state), [`Output`], [`Stats`]
//!   and the per-station and per-sensor state;
//! - `settings.rs`: [`CalibratorSettings`] and [`Window`];
//! - `minute.rs`: the `minute` stream (`MinuteStream`);
//! - `due.rs`: due operator events and spots, paired and fitted under the window estimator,
//!   late spots;
//! - `estimate.rs`: a due spot under the state estimate (filter, monitor, posterior);
//! - `innovation.rs`: a spot's innovation, the detection on the recent ones and the
//!   diagnostic (paper §2) published with a fit;
//! - `correction.rs`: samples corrected with a matrix ([`Correction`], [`temperature_terms`]).
//!
//! [`temperature_at`]: crate::pairing::temperature_at

mod correction;
mod due;
mod estimate;
mod innovation;
mod minute;
mod settings;

pub use correction::{temperature_terms, Correction};
pub use settings::{CalibratorSettings, Window, EVENT_LATENESS_KEY};

use crate::alerts;
use crate::feed::Record;
use crate::fit::SpotPair;
use crate::kept::{spot_key, KeptSpots, SpotKey};
use crate::monitor::Monitor;
use crate::pairing::{TemperatureHold, SPIKE_HALF_WINDOW_NS};
use crate::state_space::{StateEstimator, Track};
use correction::flush_corrected;
use due::{late_outputs, process_due};
use geomag_messages::{
    AbsoluteSpot, Alert, BaselinePoint, CalibrationMatrix, CorrectedBatch, CorrectedSample,
    Diagnostic, EventKind, Message, OperatorEvent, VariometerBatch, VariometerSample,
};
use innovation::RecentInnovation;
use minute::MinuteStream;
use std::collections::{BTreeMap, VecDeque};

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
    /// One one-minute value of the corrected field (INTERMAGNET filter), on the `minute`
    /// topic: published once the variometer's time reaches mm:00 + 45 s, NaN when less than
    /// 90 % of the filter's weight was corrected.
    Minute(CorrectedBatch),
    /// Something an operator must hear about.
    Alert(Alert),
}

impl Output {
    /// The topic the output is published on.
    pub fn topic(&self) -> geomag_messages::Topic {
        match self {
            Output::Matrix(m) => m.topic(),
            Output::Baseline(b) => b.topic(),
            Output::Diagnostic(d) => d.topic(),
            Output::Corrected(c) => c.topic(),
            Output::Minute(m) => geomag_messages::Topic::Minute {
                station: m.station.clone(),
                sensor: m.sensor.clone(),
            },
            Output::Alert(a) => a.topic(),
        }
    }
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
    /// and spots the publishers' caches deliver again after a restart), and operator events
    /// received twice.
    pub repeated: u64,
    /// Operator events accepted (per sensor once it is known).
    pub events: u64,
    /// Operator events refused: past the events' lateness, or concerning no component.
    pub events_refused: u64,
}

/// An operator event's place among the pending ones: due time, instant, kind, components.
type EventKey = (i64, i64, EventKind, [bool; 3]);

/// Steps of the record over which its nominal interval is taken (their median).
const RECENT_STEPS: usize = 63;

#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct SensorState {
    samples: VecDeque<VariometerSample>,
    /// The most recent sample steps (ns), whose median is the record's nominal interval: one
    /// duplicated or resynchronised sample must not shrink the gap tolerance for good.
    recent_steps: VecDeque<i64>,
    /// The newest sample with U, V and W all present: where a hole in the record begins.
    last_complete_ns: Option<i64>,
    event_time_ns: Option<i64>,
    /// Spots waiting to be due, by the instant they become due (their time plus their
    /// instrument's lateness).
    pending: BTreeMap<(i64, SpotKey), AbsoluteSpot>,
    /// Operator events waiting to be due, by the instant they become due (their time plus
    /// the events' lateness); processed before the spots due at the same instant.
    pending_events: BTreeMap<EventKey, OperatorEvent>,
    /// The operator events applied (their keys without the due time): one received again is
    /// a repeat.
    applied_events: VecDeque<(i64, EventKind, [bool; 3])>,
    /// An operator event was applied at this instant: the first spot from it on, predicted
    /// by the calibration before it, does not go through the monitor.
    announced_ns: Option<i64>,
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
    /// A restored node's last sample, until its first new one: a hole between them is a
    /// `gap` (not saved: set by [`Calibrator::restore`]).
    #[serde(skip)]
    resumed_after_ns: Option<i64>,
    /// The full matrix in use is known wrong or stale (a scale or orientation alert, a
    /// window restart): a worse-determined full fit may replace it.
    protection_lifted: bool,
    /// The out-of-sample checks of the most recent spots used, for the detection on
    /// innovations.
    recent_innovations: VecDeque<RecentInnovation>,
    /// The corrected samples the coming one-minute values need.
    minutes: MinuteStream,
    /// The state estimate (under [`Estimator::State`], from the first covered spot).
    ///
    /// [`Estimator::State`]: geomag_messages::Estimator::State
    estimate: Option<Box<StateEstimator>>,
    /// Spots of the window span the state estimate rejected (robust rule or gate).
    rejected_ns: VecDeque<i64>,
    /// The temperatures a sample without its own is corrected with.
    held_temperature: TemperatureHold,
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
    /// Operator events for sensors not seen yet, handed to each when it appears.
    waiting_events: Vec<OperatorEvent>,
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
                sensor.resumed_after_ns = sensor.event_time_ns;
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

    /// The state estimate of a station's sensor through the span so far, smoothed (complete
    /// with [`CalibratorSettings::keep_state_history`]); `None` under the window estimator or
    /// before the start.
    pub fn track(&self, station: &str, sensor: &str) -> Option<Track> {
        let estimate = self
            .stations
            .get(station)?
            .sensors
            .get(sensor)?
            .estimate
            .as_deref()?;
        Track::of(estimate, &self.settings.state)
    }

    /// The station/sensor pairs served, in order.
    pub fn sensors(&self) -> Vec<(String, String)> {
        self.stations
            .iter()
            .flat_map(|(st, s)| s.sensors.keys().map(move |se| (st.clone(), se.clone())))
            .collect()
    }

    /// Takes an operator event (maintenance announced for a station's sensor). It becomes due
    /// like a spot, when the sensor's variometer passes its time plus the events' lateness
    /// ([`CalibratorSettings::event_lateness`]), before the spots due then; one older than
    /// that is refused with a `late` alert. When due, the monitor is reset at its instant (no
    /// jump alert for the announced step), the window restarts there (window estimator) or
    /// the states its kind concerns re-open there, backdated ([`events::reopens`]).
    ///
    /// [`events::reopens`]: crate::events::reopens
    pub fn on_event(&mut self, event: OperatorEvent, out: &mut Vec<Output>) {
        if !event.components.iter().any(|c| *c) {
            self.stats.events_refused += 1;
            return;
        }
        let lateness = self.settings.event_lateness();
        let station = self.stations.entry(event.station.clone()).or_default();
        let Some(sensor) = station.sensors.get_mut(&event.sensor) else {
            if station.waiting_events.contains(&event) {
                self.stats.repeated += 1;
            } else {
                self.stats.events += 1;
                station.waiting_events.push(event);
            }
            return;
        };
        let due_ns = event.t_ns.saturating_add(lateness);
        let key = (due_ns, event.t_ns, event.kind, event.components);
        if sensor.pending_events.contains_key(&key)
            || sensor.applied_events.contains(&(key.1, key.2, key.3))
        {
            self.stats.repeated += 1;
            return;
        }
        if let Some(now) = sensor.event_time_ns.filter(|now| due_ns < *now) {
            self.stats.events_refused += 1;
            self.stats.alerts += 1;
            out.push(Output::Alert(alerts::late_event(
                &event.station,
                &event.sensor,
                event.topic().key(),
                (event.t_ns, event.kind.as_str()),
                now,
                lateness,
            )));
            return;
        }
        self.stats.events += 1;
        sensor.pending_events.insert(key, event);
    }

    /// Takes one input record: a variometer batch, a spot or an operator event.
    pub fn on_record(&mut self, record: Record, out: &mut Vec<Output>) {
        match record {
            Record::Variometer(batch) => self.on_variometer(batch, out),
            Record::Spot(spot) => self.on_spot(spot, out),
            Record::Event(event) => self.on_event(event, out),
        }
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
                out.push(Output::Alert(alerts::absolute_back(
                    &spot.station,
                    sensor_id,
                    spot.topic().key(),
                    since,
                    spot.t_ns,
                )));
            }
            let due_ns = spot.t_ns + self.settings.lateness_of(&spot.instrument);
            let late = sensor.event_time_ns.is_some_and(|now| due_ns < now);
            if late {
                self.stats.spots_late += 1;
                out.extend(late_outputs(&self.settings, &spot, sensor_id, sensor));
            } else {
                sensor.pending.insert((due_ns, key), spot.clone());
            }
        }
        station.spots.insert(&spot);
        if let Window::Span(w) = self.settings.window {
            let newest = station.spots.newest_ns().unwrap_or(i64::MIN);
            station
                .spots
                .drop_until(newest.saturating_sub(w + self.settings.longest_lateness()));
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
            let sensor = new_sensor(settings, station, &batch.station, &batch.sensor);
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
        let mut corrected_sigma = [f64::NAN; 3];
        let mut corrected_with = sensor.current.as_ref().map(|m| (m.seq, m.t_ns));
        let mut correction: Option<(u64, Correction)> = None;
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
            record_gaps(
                settings,
                &mut self.stats,
                (&batch.station, &batch.sensor, &stream),
                sensor,
                &sample,
                out,
            );
            // Spots due before this sample are processed first, before it is corrected. The
            // sample already brackets them: a spot in a hole it closes is in a gap, not
            // outside the record.
            sensor.samples.push_back(sample);
            process_due(
                settings,
                &mut self.stats,
                (&batch.station, &batch.sensor),
                sensor,
                Some(sample.t_ns),
                out,
            );
            let newest = sensor.current.as_ref().map(|m| (m.seq, m.t_ns));
            if newest != corrected_with {
                // The matrix changed: what was corrected so far used the previous one.
                flush_corrected(
                    settings,
                    &mut self.stats,
                    &batch.station,
                    &batch.sensor,
                    corrected_with,
                    (&mut corrected, &mut corrected_sigma),
                    out,
                );
                corrected_with = newest;
            }
            sensor.event_time_ns = Some(sample.t_ns);
            sensor.first_sample_ns.get_or_insert(sample.t_ns);
            absolute_silence(
                settings,
                &mut self.stats,
                (&batch.station, &batch.sensor),
                station.newest_spot.as_ref(),
                sensor,
                sample.t_ns,
                out,
            );
            self.stats.samples += 1;
            let temperature = sensor
                .held_temperature
                .next(&sample, settings.temperature_gap_ns);
            if let Some(matrix) = &sensor.current {
                if correction
                    .as_ref()
                    .is_none_or(|(seq, _)| *seq != matrix.seq)
                {
                    correction = Some((matrix.seq, Correction::of(matrix)));
                }
                let (_, correction) = correction.as_ref().expect("set above");
                let sigma = correction.sigma(settings, matrix, &sample, &temperature);
                for c in 0..3 {
                    // f64::max keeps a number over NaN.
                    corrected_sigma[c] = corrected_sigma[c].max(sigma[c]);
                }
                let sample = correction.correct(settings, matrix, &sample, &temperature);
                let stale = sample.t_ns - matrix.t_ns > settings.stale_after_ns;
                sensor.minutes.push(sample, matrix.seq, stale);
                corrected.push(sample);
            }
        }
        flush_corrected(
            settings,
            &mut self.stats,
            &batch.station,
            &batch.sensor,
            corrected_with,
            (&mut corrected, &mut corrected_sigma),
            out,
        );
        if let Some(now) = sensor.event_time_ns {
            let interval = nominal_interval_ns(sensor);
            let ids = (batch.station.as_str(), batch.sensor.as_str());
            if sensor.minutes.emit(ids, now, interval, false, out) {
                self.stats.alerts += 1;
            }
        }
        keep_pairing_samples(settings, sensor);
    }

    /// End of input: every pending spot becomes due (spots after the last sample are
    /// uncovered), and the minutes up to the last sample are published.
    pub fn flush(&mut self, out: &mut Vec<Output>) {
        for (station_id, station) in &mut self.stations {
            for (sensor_id, sensor) in &mut station.sensors {
                process_due(
                    &self.settings,
                    &mut self.stats,
                    (station_id, sensor_id),
                    sensor,
                    None,
                    out,
                );
                // The minutes up to the last sample, with the taps there are.
                if let Some(now) = sensor.event_time_ns {
                    let interval = nominal_interval_ns(sensor);
                    let ids = (station_id.as_str(), sensor_id.as_str());
                    if sensor.minutes.emit(ids, now, interval, true, out) {
                        self.stats.alerts += 1;
                    }
                }
            }
        }
    }
}

/// A sensor's state as it first appears at a station: the spots the station kept pending (due
/// at their time plus their instrument's lateness), and the operator events that waited for it.
fn new_sensor(
    settings: &CalibratorSettings,
    station: &mut StationState,
    station_id: &str,
    sensor_id: &str,
) -> SensorState {
    let mut sensor = SensorState {
        pending: station
            .spots
            .to_messages(station_id)
            .into_iter()
            .map(|(key, spot)| {
                (
                    (spot.t_ns + settings.lateness_of(&spot.instrument), key),
                    spot,
                )
            })
            .collect(),
        ..SensorState::default()
    };
    let lateness = settings.event_lateness();
    let (theirs, others): (Vec<OperatorEvent>, Vec<OperatorEvent>) =
        std::mem::take(&mut station.waiting_events)
            .into_iter()
            .partition(|e| e.sensor == sensor_id);
    station.waiting_events = others;
    for event in theirs {
        let due_ns = event.t_ns.saturating_add(lateness);
        sensor
            .pending_events
            .insert((due_ns, event.t_ns, event.kind, event.components), event);
    }
    sensor
}

/// The gaps a new sample of the record closes, as alerts: the span since the state's last
/// sample for the first one after a restart, else the span since the last complete sample
/// when longer than `gap_alert`.
fn record_gaps(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    (station, sensor_id, stream): (&str, &str, &str),
    sensor: &mut SensorState,
    sample: &VariometerSample,
    out: &mut Vec<Output>,
) {
    // The first sample after a restart: what lies between it and the state's last one
    // never arrived. Said once, as exactly that span.
    let mut hole_reported = false;
    if let Some(last) = sensor.resumed_after_ns.take() {
        let interval = nominal_interval_ns(sensor);
        if interval > 0 && sample.t_ns - last > interval + interval / 2 {
            stats.alerts += 1;
            hole_reported = true;
            out.push(Output::Alert(alerts::restart_gap(
                station,
                sensor_id,
                stream,
                last,
                sample.t_ns,
                interval,
            )));
        }
    }
    if sample.uvw.iter().all(|x| x.is_finite()) {
        if let Some(since) = sensor.last_complete_ns.filter(|_| !hole_reported) {
            if sample.t_ns - since > settings.gap_alert_ns {
                stats.alerts += 1;
                out.push(Output::Alert(alerts::record_gap(
                    station,
                    sensor_id,
                    stream,
                    since,
                    sample.t_ns,
                    nominal_interval_ns(sensor),
                )));
            }
        }
        sensor.last_complete_ns = Some(sample.t_ns);
    }
}

/// Declares the absolute stream silent for a sensor whose variometer reached `t_ns`, once no
/// spot can break the silence in time any more.
fn absolute_silence(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    (station, sensor_id): (&str, &str),
    newest_spot: Option<&(i64, String)>,
    sensor: &mut SensorState,
    t_ns: i64,
    out: &mut Vec<Output>,
) {
    if sensor.absolute_silent_since_ns.is_none() {
        let (since, stream) = match newest_spot {
            Some((t, key)) => (*t, Some(key.clone())),
            None => (sensor.first_sample_ns.unwrap_or(t_ns), None),
        };
        let silent = &settings.monitor;
        // Declared only once no spot can still arrive in time to break the silence,
        // so that the alert does not depend on how the input was batched.
        if t_ns - since > silent.silent_after_ns + settings.lateness_ns {
            sensor.absolute_silent_since_ns = Some(since);
            stats.alerts += 1;
            out.push(Output::Alert(alerts::absolute_silent(
                station,
                sensor_id,
                stream,
                since,
                silent.silent_after_ns,
            )));
        }
    }
}

/// Keeps what pairing a not-yet-due spot can still need: its neighbours and the spike guard's
/// window.
fn keep_pairing_samples(settings: &CalibratorSettings, sensor: &mut SensorState) {
    if let Some(now) = sensor.event_time_ns {
        let tolerance = tolerance_ns(settings, sensor);
        let mut reach = (2 * tolerance).max(SPIKE_HALF_WINDOW_NS + tolerance);
        if sensor.held_temperature.seen() {
            // A spot's temperature may lie that far before it.
            reach = reach.max(settings.temperature_gap_ns);
        }
        let keep_after = now - settings.lateness_ns - reach;
        while sensor.samples.len() > 2 && sensor.samples[1].t_ns < keep_after {
            sensor.samples.pop_front();
        }
    }
}

/// The record's nominal sampling interval: the median of its recent steps (0 before two
/// samples).
fn nominal_interval_ns(sensor: &SensorState) -> i64 {
    let mut steps: Vec<i64> = sensor.recent_steps.iter().copied().collect();
    geomag_messages::time::median_step_ns(&mut steps).unwrap_or(0)
}

fn tolerance_ns(settings: &CalibratorSettings, sensor: &SensorState) -> i64 {
    (nominal_interval_ns(sensor) as f64 * settings.gap_tolerance_samples).round() as i64
}

/// Whether a due spot is the first from an applied operator event on: its prediction is the
/// calibration before the event, so the monitor does not judge it (and the mark is cleared).
fn first_after_event(sensor: &mut SensorState, t_ns: i64) -> bool {
    match sensor.announced_ns {
        Some(at) if t_ns >= at => {
            sensor.announced_ns = None;
            true
        }
        _ => false,
    }
}
