//! The calibration science of the geomag pipeline, as a pure library: no bus, no async
//! runtime, no file and no wall clock. Everything here is a function of the data passed in,
//! which is what makes a replay reproduce a live run.
//!
//! # Layout
//! - [`pairing`]: the variometer interpolated at a spot's instant, or why it cannot be.
//! - [`lsq`]: weighted least squares of one component on U, V, W (centred, scaled, QR).
//! - [`robust`]: outlying DI sets (Tukey, Huber, IQR).
//! - [`fit`]: the calibration fit, the refusal rule and the offsets-only fallback.
//! - [`decompose`]: scale factors, rotation angles and non-orthogonality of a matrix.
//! - [`baseline`]: baselines before and after (Eq. 2), the corrected field, adopted baselines.
//! - [`detection`]: scale and orientation errors seen in the baselines (§2).
//! - [`di`]: DI-flux readings evaluated by the residual method (D, I, F, baselines,
//!   scale value, collimation).
//! - [`events`]: operator events (maintenance announced) and the states each kind re-opens.
//! - [`feed`]: input streams merged in data-time order.
//! - [`monitor`]: automatic control: jumps, drifts, residuals, errors appearing.
//! - [`minute`]: INTERMAGNET one-minute values from 1-s samples (the Gaussian filter).
//! - [`calibrator`]: the calibration node's state machine (event time, lateness, window);
//!   `kept`: the spots a station keeps for sensors that appear later.
//! - [`alerts`]: every alert's wording, from findings, silence, lateness, gaps and losses.
//! - [`state_space`]: the state-space estimate (Kalman filter and RTS smoother) of the
//!   matrix and offsets through time, with a prior, random walks and its own noise scale.
//! - [`compare`]: two publications of the field compared per day and month, with
//!   INTERMAGNET's quasi-definitive criterion.
//! - [`state`]: the node's persisted state (`--state DIR`): bytes in, bytes out, no I/O.
//! - [`simulate`]: a seeded observatory: field, misoriented variometer, reference, AutoDIF;
//!   [`theodolite`]: DI-flux readings made from the geometry of a theodolite and fluxgate.
//!
//! # Example
//! ```
//! use geomag_calibration::{fit, FitSettings, SpotPair};
//! use geomag_calibration::simulate::Scenario;
//! let scenario = Scenario::paper_case(7);
//! let pairs: Vec<SpotPair> = scenario.spot_pairs();
//! let fitted = fit(&pairs, None, &FitSettings::new())?;
//! assert_eq!(fitted.model, geomag_messages::Model::Full);
//! assert!((fitted.matrix[0][0] - scenario.variometer.matrix[0][0]).abs() < 0.01);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

pub mod adopted;
pub mod alerts;
pub mod baseline;
pub mod calibrator;
pub mod compare;
pub mod decompose;
pub mod detection;
pub mod di;
pub mod events;
pub mod feed;
pub mod fit;
mod kept;
pub mod lsq;
pub mod minute;
pub mod monitor;
pub mod pairing;
pub mod robust;
pub mod second;
pub mod simulate;
pub mod state;
pub mod state_space;
pub mod theodolite;

pub use baseline::{
    apply, daily_delta_f, daily_quality, delta_f, AdoptedBaseline, AdoptionModel, BaselinePiece,
    DailyQuality, PiecewiseBaseline,
};
pub use calibrator::{Calibrator, CalibratorSettings, Output, Stats, Window};
pub use fit::{
    fit, fit_offsets, follow_drift, plausibility, Doubt, FitError, FitSettings, FittedCalibration,
    InUse, Plausibility, Rejection, SpotPair, IDENTITY,
};
pub use monitor::MonitorSettings;
pub use robust::RobustRule;
