//! The node's settings: the window, the lateness, the fit's, the monitor's and the estimator's.

use crate::fit::FitSettings;
use crate::monitor::MonitorSettings;
use crate::state_space::StateSettings;
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};
use geomag_messages::Estimator;
use std::collections::BTreeMap;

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
    ///
    /// [`Calibrator::track`]: super::Calibrator::track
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
    pub(super) fn longest_lateness(&self) -> i64 {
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
