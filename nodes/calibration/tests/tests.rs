//! Integration tests of the calibration science: one binary, a module per area.

// Simulated sessions through the calibration node, shared by the node-level suites.
mod common;

// The anti-alias filter to one-second values, against the one-second standard.
mod anti_alias;

// The calibration node's state machine: event-time semantics, determinism, many stations.
mod calibrator;

// The DI-flux evaluation: simulated geometry, the formulas written out, refused readings.
mod di;

// The real Dourbes AutoDIF day: the 19:41 blunder rejected by the default rule.
mod dourbes;

// The refusal rule, the offsets-only fallback, quiet windows and detection verdicts.
mod fit_rules;

// Published least-squares solutions, reproduced.
mod golden;

// The science guards, through the calibration node's own path.
mod guards;

// Readings typed in later: a DI spot days after its instant, fitted within its lateness.
mod late_readings;

// The node's minute stream at each record cadence.
mod minute_cadence;

// Automatic control: baseline jumps, a developing tilt, a gain change, a silent stream.
mod monitoring;

// Declination over the full circle: polar DI-flux readings.
mod polar_di;

// Real records at the calibration node: a logger's glitches, fed at 1 Hz.
mod records;

// The fit recovers simulated instruments, and its uncertainties are honest.
mod recovery;

// A node restarted from its state: one `gap` alert naming exactly the span it missed.
mod restart_gap;

// The state-space estimate against what it must reduce to, and the window method.
mod state_space;

// Temperature terms: simulated temperature-sensitive variometers, terms on and off.
mod temperature;

// Operator events: an announced re-levelling, a late event, arrival within the lateness.
mod events;
