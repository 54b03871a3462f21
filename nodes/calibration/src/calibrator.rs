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

use crate::alerts;
use crate::baseline::{self, apply, apply_with_temperature, TemperatureTerms};
use crate::detection::{detect, detect_innovations, worst_std_error};
use crate::events;
use crate::feed::Record;
use crate::fit::{fit, follow_drift, plausibility, FitSettings, InUse, Plausibility, SpotPair};
use crate::kept::{spot_key, KeptSpots, SpotKey};
use crate::lsq::{excursion_std_error, PARAMETERS};
use crate::minute;
use crate::monitor::{Finding, Innovation, Monitor, MonitorSettings};
use crate::pairing::{
    interpolate, spike_deviation, temperature_at, TemperatureHold, Uncovered, SPIKE_HALF_WINDOW_NS,
};
use crate::state_space::{
    Observation, Outcome, Posterior, Reopen, StateCovariance, StateEstimator, StateSettings, Track,
    KAPPA, STATE_DIMENSION,
};
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};
use geomag_messages::{
    AbsoluteSpot, Alert, BaselinePoint, BaselineStatus, CalibrationMatrix, CorrectedBatch,
    CorrectedSample, Diagnostic, Estimator, EventKind, Message, Model, OperatorEvent, Refusal,
    RejectedReason, Temperature, TemperatureTerm, UncoveredReason, VariometerBatch,
    VariometerSample,
};
use std::collections::{BTreeMap, VecDeque};

/// How far back the fit looks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Window {
    /// Spots in `(t_spot − duration, t_spot]`.
    Span(i64),
    /// Every spot so far.
    All,
}

impl std::str::FromStr for Window {
    type Err = String;
    /// `all`, or a duration (`4d`, `36h`).
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        if text == "all" {
            return Ok(Window::All);
        }
        match geomag_messages::time::parse_duration(text) {
            Ok(ns) if ns > 0 => Ok(Window::Span(ns)),
            _ => Err(format!(
                "expected a positive duration (4d, 36h) or all, got {text:?}"
            )),
        }
    }
}

/// Settings of the calibration node.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CalibratorSettings {
    /// The fit window (default 4 days).
    pub window: Window,
    /// How long after its instant a spot may still arrive (default 15 min).
    pub lateness_ns: i64,
    /// Instruments whose spots may arrive later than that, with their own lateness (readings
    /// typed in hours or days after they were made; they carry their variometer values).
    pub lateness_for: BTreeMap<String, i64>,
    /// The fit's settings.
    pub fit: FitSettings,
    /// A spot is covered when its bracketing samples are at most this many nominal sample
    /// intervals apart (default 2).
    pub gap_tolerance_samples: f64,
    /// A hole in the variometer record longer than this — samples absent (a gap, a forward
    /// clock jump) or incomplete (fill values) — raises a `gap` alert (default 60 s).
    pub gap_alert_ns: i64,
    /// A temperature further than this from a spot, or older than this at a sample, counts
    /// as missing there (default 5 min: a temperature every minute is normal).
    pub temperature_gap_ns: i64,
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
    /// How the calibration is estimated through time: the window's refit or the state
    /// estimate.
    pub estimator: Estimator,
    /// The state estimate's settings (used under [`Estimator::State`]).
    pub state: StateSettings,
    /// Keep the state estimate's whole history, for its smoother over the span
    /// ([`Calibrator::track`]); a node keeps only what late spots and events need.
    pub keep_state_history: bool,
}

impl CalibratorSettings {
    /// How long after its instant a spot of `instrument` may still arrive.
    pub fn lateness_of(&self, instrument: &str) -> i64 {
        self.lateness_for
            .get(instrument)
            .copied()
            .unwrap_or(self.lateness_ns)
    }

    /// How long after its instant an operator event may still arrive: `lateness_for`'s
    /// `event` key, else the longest lateness of any instrument.
    pub fn event_lateness(&self) -> i64 {
        self.lateness_for
            .get(EVENT_LATENESS_KEY)
            .copied()
            .unwrap_or_else(|| self.longest_lateness())
    }

    /// The longest lateness of any instrument.
    fn longest_lateness(&self) -> i64 {
        self.lateness_for
            .values()
            .copied()
            .fold(self.lateness_ns, i64::max)
    }
}

/// The key of [`CalibratorSettings::lateness_for`] that gives operator events their lateness
/// (`--lateness-for event=DURATION`).
pub const EVENT_LATENESS_KEY: &str = "event";

impl Default for CalibratorSettings {
    fn default() -> Self {
        CalibratorSettings {
            window: Window::Span(4 * NANOS_PER_DAY),
            lateness_ns: 15 * NANOS_PER_MINUTE,
            lateness_for: BTreeMap::new(),
            fit: FitSettings::default(),
            gap_tolerance_samples: 2.0,
            gap_alert_ns: 60 * NANOS_PER_SECOND,
            temperature_gap_ns: 5 * NANOS_PER_MINUTE,
            stale_after_ns: NANOS_PER_DAY,
            extrapolation_margin: 0.5,
            f_pier_correction_nt: 0.0,
            monitor: MonitorSettings::default(),
            estimator: Estimator::Window,
            state: StateSettings::default(),
            keep_state_history: false,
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

/// How many applied operator events a sensor remembers, to recognise repeats.
const APPLIED_EVENTS_KEPT: usize = 64;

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
    estimate: Option<Box<StateEstimator>>,
    /// Spots of the window span the state estimate rejected (robust rule or gate).
    rejected_ns: VecDeque<i64>,
    /// The temperatures a sample without its own is corrected with.
    held_temperature: TemperatureHold,
}

/// The one-minute values of a sensor's corrected field as they become due: the corrected
/// samples the coming minute needs (with the matrix each used, `minute::Source::reach_ns`)
/// and the next minute to publish. A record at a cadence the filter cannot take publishes no
/// minute and raises one `cadence` alert.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct MinuteStream {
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
    fn push(&mut self, sample: CorrectedSample, seq: u64, stale: bool) {
        let first = sample.t_ns.div_euclid(NANOS_PER_MINUTE)
            + i64::from(sample.t_ns.rem_euclid(NANOS_PER_MINUTE) != 0);
        self.next_ns.get_or_insert(first * NANOS_PER_MINUTE);
        self.last_seq = seq;
        self.taps.push_back(Tap { sample, seq, stale });
    }

    /// Publishes every minute whose last tap is at or before `now_ns` (with `flush`, every
    /// minute up to `now_ns`), for a record sampled every `interval_ns` (0: not known yet).
    /// Whether it raised the `cadence` alert.
    fn emit(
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

/// One spot's out-of-sample check, as the detection on innovations needs it.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct RecentInnovation {
    variometer: [f64; 3],
    innovation: [f64; 3],
    weights: [f64; 3],
    /// Standard errors of the coefficients of the matrix that predicted it.
    matrix_std_error: [[f64; 3]; 3],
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
            let mut sensor = SensorState {
                pending: station
                    .spots
                    .to_messages(&batch.station)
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
                    .partition(|e| e.sensor == batch.sensor);
            station.waiting_events = others;
            for event in theirs {
                let due_ns = event.t_ns.saturating_add(lateness);
                sensor
                    .pending_events
                    .insert((due_ns, event.t_ns, event.kind, event.components), event);
            }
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
            // The first sample after a restart: what lies between it and the state's last one
            // never arrived. Said once, as exactly that span.
            let mut hole_reported = false;
            if let Some(last) = sensor.resumed_after_ns.take() {
                let interval = nominal_interval_ns(sensor);
                if interval > 0 && sample.t_ns - last > interval + interval / 2 {
                    self.stats.alerts += 1;
                    hole_reported = true;
                    out.push(Output::Alert(alerts::restart_gap(
                        &batch.station,
                        &batch.sensor,
                        &stream,
                        last,
                        sample.t_ns,
                        interval,
                    )));
                }
            }
            if sample.uvw.iter().all(|x| x.is_finite()) {
                if let Some(since) = sensor.last_complete_ns.filter(|_| !hole_reported) {
                    if sample.t_ns - since > settings.gap_alert_ns {
                        self.stats.alerts += 1;
                        out.push(Output::Alert(alerts::record_gap(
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
                    out.push(Output::Alert(alerts::absolute_silent(
                        &batch.station,
                        &batch.sensor,
                        stream,
                        since,
                        silent.silent_after_ns,
                    )));
                }
            }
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
        // Keep what pairing a not-yet-due spot can still need: its neighbours and the spike
        // guard's window.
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

/// The record's nominal sampling interval: the median of its recent steps (0 before two
/// samples).
fn nominal_interval_ns(sensor: &SensorState) -> i64 {
    let mut steps: Vec<i64> = sensor.recent_steps.iter().copied().collect();
    geomag_messages::time::median_step_ns(&mut steps).unwrap_or(0)
}

fn tolerance_ns(settings: &CalibratorSettings, sensor: &SensorState) -> i64 {
    (nominal_interval_ns(sensor) as f64 * settings.gap_tolerance_samples).round() as i64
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

/// Processes the spots and operator events due before `before_ns` (`None`: all), in the order
/// they become due, an event before the spots due at the same instant.
fn process_due(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    (station, sensor_id): (&str, &str),
    sensor: &mut SensorState,
    before_ns: Option<i64>,
    out: &mut Vec<Output>,
) {
    loop {
        let spot_due = sensor.pending.first_key_value().map(|((due, _), _)| *due);
        let event_due = sensor
            .pending_events
            .first_key_value()
            .map(|((due, ..), _)| *due);
        let (due, is_event) = match (event_due, spot_due) {
            (Some(e), Some(s)) if e <= s => (e, true),
            (Some(e), None) => (e, true),
            (_, Some(s)) => (s, false),
            (None, None) => return,
        };
        if before_ns.is_some_and(|before| due >= before) {
            return;
        }
        if is_event {
            let (_, event) = sensor.pending_events.pop_first().expect("non-empty");
            process_due_event(settings, sensor, &event);
        } else {
            let (_, spot) = sensor.pending.pop_first().expect("non-empty");
            process_due_spot(settings, stats, station, sensor_id, sensor, &spot, out);
        }
    }
}

/// A due operator event: the monitor starts afresh at its instant, and the window restarts
/// there (as at a confirmed jump) or the states its kind concerns re-open there, backdated
/// over the spots already filtered after it.
fn process_due_event(
    settings: &CalibratorSettings,
    sensor: &mut SensorState,
    event: &OperatorEvent,
) {
    sensor
        .applied_events
        .push_back((event.t_ns, event.kind, event.components));
    while sensor.applied_events.len() > APPLIED_EVENTS_KEPT {
        sensor.applied_events.pop_front();
    }
    sensor.monitor.reset();
    sensor.recent_innovations.clear();
    sensor.protection_lifted = true;
    sensor.announced_ns = Some(event.t_ns);
    match settings.estimator {
        Estimator::Window => {
            sensor.window_start_ns = Some(
                sensor
                    .window_start_ns
                    .map_or(event.t_ns, |start| start.max(event.t_ns)),
            );
        }
        Estimator::State => {
            if let Some(estimate) = sensor.estimate.as_deref_mut() {
                for reopen in events::reopens(event.kind, &event.components) {
                    estimate.reopen(&settings.state, event.t_ns, reopen);
                }
            }
        }
    }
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
        rejected_reason: None,
        temperature: spot_temperature(settings, sensor, spot.t_ns),
    };
    let now = sensor.event_time_ns.unwrap_or(spot.t_ns);
    let alert = alerts::late_spot(
        &spot.station,
        sensor_id,
        spot.topic().key(),
        spot.t_ns,
        now,
        settings.lateness_ns,
    );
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
    // The window ends at the newest spot processed: a spot of a later instrument, due after
    // newer ones, joins the window it falls in, and the matrix keeps the window's time.
    let window_end_ns = sensor
        .pairs
        .back()
        .map_or(spot.t_ns, |p| p.t_ns.max(spot.t_ns));
    if let Window::Span(w) = settings.window {
        let start = window_end_ns - w;
        while sensor.pairs.front().is_some_and(|p| p.t_ns <= start) {
            sensor.pairs.pop_front();
        }
        while sensor.uncovered_ns.front().is_some_and(|t| *t <= start) {
            sensor.uncovered_ns.pop_front();
        }
        while sensor.rejected_ns.front().is_some_and(|t| *t <= start) {
            sensor.rejected_ns.pop_front();
        }
        if spot.t_ns <= start {
            // Older than the window by the time it became due: reported, not used.
            stats.spots_late += 1;
            out.extend(late_outputs(settings, spot, sensor_id, sensor));
            return;
        }
    }
    let temperature = spot_temperature(settings, sensor, spot.t_ns);
    let variometer = match pair_spot(settings, sensor, spot) {
        Ok(v) => v,
        Err(why) => {
            stats.spots_uncovered += 1;
            let at = sensor.uncovered_ns.partition_point(|t| *t <= spot.t_ns);
            sensor.uncovered_ns.insert(at, spot.t_ns);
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
                rejected_reason: None,
                temperature,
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
    if settings.estimator == Estimator::State {
        let step = SpotStep {
            station,
            sensor_id,
            spot,
            pair,
            temperature,
            window_end_ns,
        };
        state_spot(settings, stats, sensor, &step, out);
        return;
    }
    // The out-of-sample check: the spot against the matrix in use before it, whose
    // coefficients' errors are those of the newest full matrix (an offsets-only matrix keeps
    // its coefficients).
    let innovation = sensor
        .current
        .as_ref()
        .map_or([f64::NAN; 3], |m| innovation_against(m, &pair));
    let predictor_std_error = sensor.last_full.as_ref().map(|m| m.std_error_matrix);
    let announced = first_after_event(sensor, spot.t_ns);
    if let (false, Some(full), Some(current)) = (announced, &sensor.last_full, &sensor.current) {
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
                let alert =
                    alerts::of_finding(station, sensor_id, spot.t_ns, &finding, settings.estimator);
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
    let at = sensor.pairs.partition_point(|p| p.t_ns <= pair.t_ns);
    sensor.pairs.insert(at, pair);
    let pairs: Vec<SpotPair> = sensor.pairs.iter().copied().collect();
    let in_use = sensor.last_full.as_ref().map(|m| InUse {
        protected: !sensor.protection_lifted,
        ..InUse::of(m)
    });
    let Ok(mut fitted) = fit(&pairs, in_use.as_ref(), &settings.fit) else {
        return;
    };
    if drifting && fitted.model == Model::OffsetsOnly {
        follow_drift(&mut fitted, &pairs, window_end_ns);
    }
    sensor.seq += 1;
    stats.matrices += 1;
    let matrix = fitted.to_message(
        station,
        sensor_id,
        sensor.seq,
        window_end_ns,
        sensor.uncovered_ns.iter().copied().collect(),
    );
    if matrix.model == Model::Full {
        sensor.last_full = Some(matrix.clone());
        sensor.protection_lifted = false;
    }
    let rejected = fitted.rejected.iter().any(|r| r.t_ns == spot.t_ns);
    // The first spot after an operator event was predicted by the instrument before it: its
    // innovation says nothing of the matrix now.
    if let (false, true, Some(predictor)) = (
        rejected || announced,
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
        rejected_reason: rejected.then_some(RejectedReason::Robust),
        temperature,
    }));
    let used: Vec<&SpotPair> = pairs
        .iter()
        .filter(|p| !fitted.rejected.iter().any(|r| r.t_ns == p.t_ns))
        .collect();
    out.push(Output::Diagnostic(diagnostic(
        spot.t_ns,
        &matrix,
        &used,
        &sensor.recent_innovations,
    )));
    out.push(Output::Matrix(matrix.clone()));
    sensor.current = Some(matrix);
}

/// The detection of paper §2 over the spots used, before and after `matrix`, and on the recent
/// innovations.
fn diagnostic(
    t_ns: i64,
    matrix: &CalibrationMatrix,
    used: &[&SpotPair],
    recent: &VecDeque<RecentInnovation>,
) -> Diagnostic {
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
    Diagnostic {
        station: matrix.station.clone(),
        sensor: matrix.sensor.clone(),
        t_ns,
        matrix_seq: matrix.seq,
        before: detect(&v, &before, &w),
        after: detect(&v, &after, &w),
        innovations: innovations_detection(recent),
    }
}

/// A due, covered spot on its way into the estimate.
#[derive(Clone, Copy)]
struct SpotStep<'a> {
    station: &'a str,
    sensor_id: &'a str,
    spot: &'a AbsoluteSpot,
    pair: SpotPair,
    /// The variometer's temperatures at the spot (°C; NaN: none).
    temperature: [f64; 2],
    /// The newest spot time processed (the matrix's time).
    window_end_ns: i64,
}

/// How far back the state estimate keeps its filter history: what a late instrument's spot
/// re-filters from, and a day for an event found a few spots after it happened.
fn state_history_ns(settings: &CalibratorSettings) -> i64 {
    settings.longest_lateness() + NANOS_PER_DAY
}

/// A due spot under the state estimate (docs/guide.md, "State estimate"): before the start it
/// waits and the offsets alone are published, as under the window; from the start on it is
/// filtered, goes through the monitor (whose events re-open states), and the posterior is
/// published.
fn state_spot(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    sensor: &mut SensorState,
    step: &SpotStep,
    out: &mut Vec<Output>,
) {
    let SpotStep {
        station,
        sensor_id,
        spot,
        pair,
        temperature,
        window_end_ns,
    } = *step;
    let estimate = sensor.estimate.get_or_insert_with(|| {
        Box::new(StateEstimator::new(
            &settings.state,
            (!settings.keep_state_history).then(|| state_history_ns(settings)),
        ))
    });
    let observed = estimate.observe(
        &settings.state,
        Observation {
            pair,
            instrument: spot.instrument.clone(),
            temperature: if settings.state.temperature {
                temperature
            } else {
                [f64::NAN; 2]
            },
        },
    );
    let at = sensor.pairs.partition_point(|p| p.t_ns <= pair.t_ns);
    sensor.pairs.insert(at, pair);
    let startup_rejected = &observed.startup_rejected;
    if !startup_rejected.is_empty() {
        sensor.pairs.retain(|p| !startup_rejected.contains(&p.t_ns));
    }
    let mut rejected_reason = None;
    let mut announced = false;
    let (matrix, innovation) = if observed.outcome == Outcome::Startup {
        // Before the start: the offsets alone on the matrix in use (the identity), as the
        // window estimator does before its first full matrix.
        let pairs: Vec<SpotPair> = estimate.startup_spots().iter().map(|o| o.pair).collect();
        let Ok(fitted) = crate::fit::fit_offsets(&pairs, None, &settings.fit) else {
            return;
        };
        if fitted.rejected.iter().any(|r| r.t_ns == pair.t_ns) {
            rejected_reason = Some(RejectedReason::Robust);
        }
        let innovation = sensor
            .current
            .as_ref()
            .map_or([f64::NAN; 3], |m| innovation_against(m, &pair));
        let mut matrix = fitted.to_message(
            station,
            sensor_id,
            sensor.seq + 1,
            window_end_ns,
            sensor.uncovered_ns.iter().copied().collect(),
        );
        matrix.estimator = Estimator::State;
        (matrix, innovation)
    } else {
        match observed.outcome {
            Outcome::RejectedRobust => rejected_reason = Some(RejectedReason::Robust),
            Outcome::RejectedGate => rejected_reason = Some(RejectedReason::Outlier),
            Outcome::Used | Outcome::Startup => {}
        }
        for t_ns in startup_rejected
            .iter()
            .chain(rejected_reason.is_some().then_some(&pair.t_ns))
        {
            let at = sensor.rejected_ns.partition_point(|t| t < t_ns);
            sensor.rejected_ns.insert(at, *t_ns);
        }
        if rejected_reason.is_some() {
            sensor.pairs.retain(|p| p.t_ns != pair.t_ns);
        }
        // The spot that completed the start has no prediction to check, nor has the first
        // after an operator event.
        announced = first_after_event(sensor, pair.t_ns);
        if !announced && observed.innovation.iter().all(|i| i.is_finite()) {
            monitor_state(settings, stats, sensor, step, &observed, out);
        }
        let estimate = sensor.estimate.as_deref().expect("created above");
        let Some(mut matrix) = state_matrix(
            settings,
            estimate,
            station,
            sensor_id,
            sensor.seq + 1,
            window_end_ns,
            sensor.uncovered_ns.iter().copied().collect(),
            sensor.rejected_ns.iter().copied().collect(),
        ) else {
            return;
        };
        if let Plausibility::Implausible(_) = plausibility(&matrix.matrix, &matrix.covariance) {
            // Not a variometer (wrong units or inputs): the posterior is not published; the
            // offsets alone on the identity over the window's spots, as the window does.
            let from = match settings.window {
                Window::Span(w) => window_end_ns - w,
                Window::All => i64::MIN,
            };
            let recent: Vec<SpotPair> = sensor
                .pairs
                .iter()
                .filter(|p| p.t_ns >= from)
                .copied()
                .collect();
            let Ok(mut fitted) = crate::fit::fit_offsets(&recent, None, &settings.fit) else {
                return;
            };
            fitted.refusal = Some(Refusal::Implausible {
                scale: matrix.decomposition.scale,
                non_orthogonality_deg: matrix.decomposition.non_orthogonality_deg,
            });
            let posterior = matrix;
            matrix = fitted.to_message(
                station,
                sensor_id,
                sensor.seq + 1,
                window_end_ns,
                sensor.uncovered_ns.iter().copied().collect(),
            );
            matrix.estimator = Estimator::State;
            matrix.variometer_reference = posterior.variometer_reference;
        }
        (matrix, observed.innovation)
    };
    sensor.seq += 1;
    stats.matrices += 1;
    if rejected_reason.is_none() && !announced && innovation.iter().all(|i| i.is_finite()) {
        if let Some(current) = sensor.current.as_ref().filter(|m| m.model == Model::Full) {
            sensor.recent_innovations.push_back(RecentInnovation {
                variometer: pair.variometer,
                innovation,
                weights: pair.weights(),
                matrix_std_error: current.std_error_matrix,
            });
            while sensor.recent_innovations.len() > settings.monitor.detection_spots.max(1) {
                sensor.recent_innovations.pop_front();
            }
        }
    }
    out.push(Output::Baseline(BaselinePoint {
        station: station.to_string(),
        sensor: sensor_id.to_string(),
        t_ns: spot.t_ns,
        status: if rejected_reason.is_some() {
            BaselineStatus::Rejected
        } else {
            BaselineStatus::Used
        },
        before: baseline::before(&spot.xyz, &pair.variometer),
        after: baseline::after(&spot.xyz, &matrix.matrix, &pair.variometer),
        matrix_seq: matrix.seq,
        innovation,
        uncovered_reason: None,
        rejected_reason,
        temperature,
    }));
    let used: Vec<&SpotPair> = sensor.pairs.iter().collect();
    out.push(Output::Diagnostic(diagnostic(
        spot.t_ns,
        &matrix,
        &used,
        &sensor.recent_innovations,
    )));
    if matrix.model == Model::Full {
        sensor.last_full = Some(matrix.clone());
    }
    out.push(Output::Matrix(matrix.clone()));
    sensor.current = Some(matrix);
}

/// The automatic control under the state estimate: the spot's innovation against the
/// filter's prediction (gated spots included: they are what a jump looks like), once the
/// filter holds `arm_after_spots`; each event re-opens the states it concerns, backdated to
/// where the monitor places it.
fn monitor_state(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    sensor: &mut SensorState,
    step: &SpotStep,
    observed: &crate::state_space::Observed,
    out: &mut Vec<Output>,
) {
    let Some(estimate) = sensor.estimate.as_deref_mut() else {
        return;
    };
    let (Some(reference), Some((used, _, _)), Some(current)) = (
        estimate.reference(),
        estimate.coverage(),
        sensor.current.as_ref(),
    ) else {
        return;
    };
    if (used as usize) < settings.monitor.arm_after_spots {
        return;
    }
    let centre = *sensor.level_centre.get_or_insert(reference);
    let pair = &step.pair;
    let from_centre = [0, 1, 2].map(|j| pair.variometer[j] - centre[j]);
    // The level the offsets explain: what the temperature terms explain taken out.
    let explained = temperature_terms(current).at(&step.temperature);
    let after = baseline::after(&pair.spot, &current.matrix, &from_centre);
    let innovation = Innovation {
        t_ns: pair.t_ns,
        residual: observed.innovation,
        level: [0, 1, 2].map(|c| after[c] - explained[c]),
        sigma: observed
            .innovation_sigma
            .map(|s| s.max(settings.monitor.min_sigma_nt)),
        variometer: pair.variometer,
        matrix_std_error: current.std_error_matrix,
    };
    for finding in sensor.monitor.observe(&settings.monitor, innovation) {
        let state = &settings.state;
        match finding {
            Finding::Jump {
                size_nt,
                first_after_ns,
                ..
            } => {
                // A step seen in one component is an event of the instrument (a pier, a
                // board, a re-levelling): every offset re-opens, wide, as the window restarts
                // for all three; the spots after the step (the gate rejected them) decide.
                let variance_nt2 = (10.0 * size_nt.abs()).max(100.0).powi(2);
                for component in 0..3 {
                    estimate.reopen(
                        state,
                        first_after_ns,
                        Reopen::Offset {
                            component,
                            variance_nt2,
                        },
                    );
                }
                sensor.monitor.reset();
            }
            Finding::DriftStarted {
                component,
                rate_nt_per_day,
                since_ns,
                ..
            } => estimate.reopen(
                state,
                since_ns,
                Reopen::OffsetDrift {
                    component,
                    nt_per_sqrt_day: Some(
                        rate_nt_per_day
                            .abs()
                            .max(state.offset_drift_nt_per_sqrt_day),
                    ),
                },
            ),
            Finding::DriftEnded {
                component,
                stable_since_ns,
                ..
            } => estimate.reopen(
                state,
                stable_since_ns,
                Reopen::OffsetDrift {
                    component,
                    nt_per_sqrt_day: None,
                },
            ),
            // The row's coefficients get the uncertainty of the error seen (SD the slope), at
            // most 1 %: four times INTERMAGNET's tolerances, so that a false alarm (the
            // detection's slopes are noisier than their SEs say) does not throw the row away.
            Finding::Appearing {
                component, slope, ..
            } => estimate.reopen(
                state,
                pair.t_ns,
                Reopen::Matrix {
                    component,
                    variance: slope.abs().min(MAX_MATRIX_REOPEN).powi(2),
                },
            ),
            _ => {}
        }
        let alert = alerts::of_finding(
            step.station,
            step.sensor_id,
            pair.t_ns,
            &finding,
            settings.estimator,
        );
        if !alert.cleared {
            stats.alerts += 1;
        }
        out.push(Output::Alert(alert));
    }
}

/// The largest SD a scale or orientation alert re-opens a matrix coefficient by.
const MAX_MATRIX_REOPEN: f64 = 0.01;

/// The state estimate's posterior as a matrix message.
#[allow(clippy::too_many_arguments)]
fn state_matrix(
    settings: &CalibratorSettings,
    estimate: &StateEstimator,
    station: &str,
    sensor: &str,
    seq: u64,
    t_ns: i64,
    spots_uncovered_ns: Vec<i64>,
    spots_rejected_ns: Vec<i64>,
) -> Option<CalibrationMatrix> {
    let posterior = estimate.posterior()?;
    let reference = estimate.reference()?;
    let (used, first_ns, range) = estimate.coverage()?;
    let covariance = posterior.map(|p| p.uncentred_covariance(&reference));
    let matrix = posterior.map(|p| [p.mean[0], p.mean[1], p.mean[2]]);
    let excursion_nt = settings.fit.excursion_nt();
    let (terms, temperature_terms) = published_terms(estimate, &posterior);
    Some(CalibrationMatrix {
        station: station.to_string(),
        sensor: sensor.to_string(),
        seq,
        t_ns,
        model: Model::Full,
        window_ns: [first_ns, t_ns],
        matrix,
        offset: posterior.map(|p| p.offset(&reference)),
        std_error_matrix: [0, 1, 2].map(|k| [0, 1, 2].map(|j| covariance[k][j][j].sqrt())),
        std_error_offset: [0, 1, 2].map(|k| covariance[k][3][3].sqrt()),
        residual_rms: posterior.map(|p| p.scale.variance.sqrt()),
        field_uncertainty: posterior.map(|p| p.covariance[3][3].sqrt()),
        condition_number: [f64::NAN; 3],
        spots_used: used,
        spots_rejected_ns,
        spots_uncovered_ns,
        variometer_range: range,
        decomposition: crate::decompose::decompose(&matrix),
        refusal: None,
        covariance,
        excursion_nt,
        excursion_uncertainty: [0, 1, 2]
            .map(|k| excursion_std_error(&covariance[k], reference, excursion_nt)),
        offset_rate_nt_per_day: [0.0; 3],
        estimator: Estimator::State,
        variometer_reference: Some(reference),
        state_covariance: posterior
            .iter()
            .map(|p| {
                terms
                    .iter()
                    .map(|&i| terms.iter().map(|&j| p.covariance[i][j]).collect())
                    .collect()
            })
            .collect(),
        temperature_terms,
    })
}

/// The state's terms that are on, in state order: (m1, m2, m3, b), then the κ of each
/// temperature the record carries; and those temperature terms as published.
fn published_terms(
    estimate: &StateEstimator,
    posterior: &[Posterior; 3],
) -> (Vec<usize>, Vec<TemperatureTerm>) {
    let mut terms: Vec<usize> = (0..KAPPA).collect();
    let mut temperature_terms = Vec::new();
    for (j, reference) in estimate.temperature_reference().iter().enumerate() {
        let Some(reference_c) = *reference else {
            continue;
        };
        let i = KAPPA + j;
        terms.push(i);
        temperature_terms.push(TemperatureTerm {
            temperature: Temperature::ALL[j],
            reference_c,
            coefficient_nt_per_c: posterior.map(|p| p.mean[i]),
            std_error_nt_per_c: posterior.map(|p| p.covariance[i][i].max(0.0).sqrt()),
        });
    }
    (terms, temperature_terms)
}

/// A published matrix's temperature terms, as the correction applies them.
pub fn temperature_terms(matrix: &CalibrationMatrix) -> TemperatureTerms {
    let mut terms = TemperatureTerms::NONE;
    for term in &matrix.temperature_terms {
        let j = term.temperature.index();
        terms.reference[j] = Some(term.reference_c);
        for k in 0..3 {
            terms.coefficient[k][j] = term.coefficient_nt_per_c[k];
        }
    }
    terms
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

/// What correcting samples with a published matrix needs beyond the message, derived once per
/// matrix (not per sample): its temperature terms and, under the state estimate, its state
/// covariance in the full state's order.
#[derive(Debug, Clone, PartialEq)]
pub struct Correction {
    terms: TemperatureTerms,
    /// `u_ref` and the state covariance per X, Y, Z.
    state: Option<([f64; 3], [StateCovariance; 3])>,
}

impl Correction {
    /// The correction by `matrix`.
    pub fn of(matrix: &CalibrationMatrix) -> Correction {
        let terms = temperature_terms(matrix);
        // The published state's terms in the full state's order.
        let mut on: Vec<usize> = (0..KAPPA).collect();
        on.extend(
            matrix
                .temperature_terms
                .iter()
                .map(|t| KAPPA + t.temperature.index()),
        );
        let state = match (
            &matrix.variometer_reference,
            matrix.state_covariance.as_slice(),
        ) {
            (Some(reference), [x, y, z])
                if [x, y, z]
                    .iter()
                    .all(|c| c.len() == on.len() && c.iter().all(|row| row.len() == on.len())) =>
            {
                let covariance = [x, y, z].map(|c| {
                    let mut full = [[0.0; STATE_DIMENSION]; STATE_DIMENSION];
                    for (a, &i) in on.iter().enumerate() {
                        for (b, &j) in on.iter().enumerate() {
                            full[i][j] = c[a][b];
                        }
                    }
                    full
                });
                Some((*reference, covariance))
            }
            _ => None,
        };
        Correction { terms, state }
    }

    /// The 1σ (nT) of each component of a sample corrected with `matrix` (the one this was
    /// made of): √(gᵀ·C·g). Under the state estimate C is the matrix's state covariance grown
    /// by the random walks since its instant (the filter's prediction) and g = (u − u_ref, 1,
    /// T − T_ref …), a missing temperature's term 0; else C is the fit's covariance over (m1,
    /// m2, m3, offset) and g = (u, 1). NaN where unknown.
    pub fn sigma(
        &self,
        settings: &CalibratorSettings,
        matrix: &CalibrationMatrix,
        sample: &VariometerSample,
        temperature: &[f64; 2],
    ) -> [f64; 3] {
        use crate::state_space::{drift_per_day, regressors, sigma};
        let u = &sample.uvw;
        match &self.state {
            Some((reference, covariance)) => {
                let days = (sample.t_ns - matrix.t_ns).max(0) as f64 / NANOS_PER_DAY as f64;
                let g = regressors(u, reference, temperature, &self.terms.reference);
                let drift = drift_per_day(&settings.state);
                covariance.map(|c| sigma(&c, &g, &drift, days))
            }
            None => {
                let g = [u[0], u[1], u[2], 1.0];
                matrix.covariance.map(|c| sigma(&c, &g, &[0.0; 4], 0.0))
            }
        }
    }

    /// Corrects one sample with `matrix` (the formula of [`apply_with_temperature`]), the
    /// temperatures `temperature` (°C; NaN: none) being the sample's.
    pub fn correct(
        &self,
        settings: &CalibratorSettings,
        matrix: &CalibrationMatrix,
        sample: &VariometerSample,
        temperature: &[f64; 2],
    ) -> CorrectedSample {
        let xyz = apply_with_temperature(
            &matrix.matrix,
            &matrix.offset_at(sample.t_ns),
            &self.terms,
            &sample.uvw,
            temperature,
        );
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
}

/// The variometer's temperatures at a spot's instant ([`temperature_at`]; NaN: none).
fn spot_temperature(settings: &CalibratorSettings, sensor: &SensorState, t_ns: i64) -> [f64; 2] {
    if !sensor.held_temperature.seen() {
        return [f64::NAN; 2];
    }
    temperature_at(sensor.samples.iter(), t_ns, settings.temperature_gap_ns)
}

fn flush_corrected(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    station: &str,
    sensor: &str,
    matrix: Option<(u64, i64)>,
    (samples, sigma): (&mut Vec<CorrectedSample>, &mut [f64; 3]),
    out: &mut Vec<Output>,
) {
    let sigma_nt = std::mem::replace(sigma, [f64::NAN; 3]);
    let (Some((seq, matrix_t_ns)), Some(last)) = (matrix, samples.last()) else {
        return;
    };
    stats.corrected += samples.len() as u64;
    out.push(Output::Corrected(CorrectedBatch {
        station: station.to_string(),
        sensor: sensor.to_string(),
        matrix_seq: seq,
        stale: last.t_ns - matrix_t_ns > settings.stale_after_ns,
        sigma_nt,
        samples: std::mem::take(samples),
    }));
}
