//! The state-space estimate of the calibration (method.md, "State-space estimate"): one linear
//! Gaussian model per component k of X, Y, Z,
//!
//! `x_k = m_k·(u − u_ref) + b_k + Σ_j κ_kj·(T_j − T_j,ref) + ε_k`,
//!
//! with the state `s_k = (m_k1, m_k2, m_k3, b_k, κ_k1, κ_k2)` (κ per temperature: sensor,
//! electronics) evolving as random walks, estimated by a
//! Kalman filter spot by spot (what a node streams) and by a Rauch–Tung–Striebel smoother over a
//! finished span (what a file job applies).
//!
//! - **Reference**: `u_ref` is fixed per sensor (given, else the mean of u over the start-up
//!   spots), so that a random walk on m does not move the field at `u_ref` and m and b stay
//!   nearly uncorrelated on full-field records. Likewise `T_j,ref` (given, else the mean over
//!   the start-up spots that have the temperature, else its first value at a spot).
//! - **Temperature terms**: a temperature the record never carries keeps its κ at 0 with no
//!   variance (the state stays exactly the 4-term one); a spot without a temperature the
//!   record carries enters with that term's regressor 0 and the term's spread at the spots
//!   (κ̂² + var κ)·var T added to its noise.
//! - **Start**: the robust rule over the first [`STARTUP_SPOTS`] covered spots rejects their
//!   blunders; the kept ones enter the filter through its information form, which is the exact
//!   diffuse start for the offsets (and for m when the prior is diffuse).
//! - **Prior**: m_k = the prior matrix's row with SD `prior_sd` per coefficient.
//! - **Evolution**: random walks, `offset_drift` nT/√day and `matrix_drift` /√day per
//!   coefficient; events re-open states ([`StateEstimator::reopen`]), in time, so that a
//!   re-filter and the smoother see them where they happened.
//! - **Noise scale**: σ_k is unknown and carried as an inverse-gamma scale with ν_k degrees of
//!   freedom (Student-t innovations). The covariances are kept divided by σ̂_k²; the update is
//!   the conjugate one. It is exact only when the prior and the process noise scale with σ²;
//!   here the process noise is physical (nT²/day), so it is divided by the current σ̂_k² when
//!   it is added: that is the approximation.
//! - **Correlated spots**: the residuals of successive spots of one instrument are AR(1) in
//!   time, correlation `φ^(Δt/τ)` between spots Δt apart, τ the instrument's median spot
//!   interval. The filter *whitens*: a spot enters as `y − ρ·y_prev` on `h − ρ·h_prev` with the
//!   noise variance scaled by `1 − ρ²` (Prais–Winsten), which is exact generalised least
//!   squares for a constant state. φ is estimated online per instrument from the lag-one
//!   products of the filtered residuals, bounded to [0, 0.9].
//! - **Gate**: a spot whose standardised innovation exceeds `gate` in any component is
//!   rejected (it still reaches the jump test of the caller).
//!
//! Spots enter in time order, ties by instrument name: a spot older than the newest one
//! filtered re-filters from its instant, so that the estimate depends on the set of spots and
//! not on the order they came in. The history this needs is kept for `retain_ns` (all of it
//! when `None`, as the smoother needs); a node's history is lean, the filter state kept every
//! [`CHECKPOINT_STEPS`] steps, a re-filter starting at the checkpoint before its instant.
//!
//! With no process noise, φ = 0, σ fixed, the gate off and a diffuse prior, the filter's
//! estimate is the batch least-squares fit over all spots and the smoother's is that at every
//! instant (the check in the tests).

use crate::baseline::TemperatureTerms;
use crate::fit::{fit, FitSettings, SpotPair};
use crate::lsq::PARAMETERS;
use crate::robust::RobustRule;
use geomag_messages::time::NANOS_PER_DAY;
use nalgebra::{DMatrix, DVector, Matrix4};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Spots the start-up's robust rule looks at before the first matrix.
pub const STARTUP_SPOTS: usize = 8;

/// Temperatures a state may carry a coefficient for: the sensor's, the electronics'.
pub const TEMPERATURES: usize = 2;

/// Their names, as calibration.json and states.csv spell them.
pub const TEMPERATURE_NAMES: [&str; TEMPERATURES] = ["sensor", "electronics"];

/// A temperature coefficient beyond this is implausible for an observatory variometer and
/// named (report, plots; nT/°C): fluxgates follow their sensor's temperature by a few tenths of
/// a nT per °C.
pub const TEMPERATURE_BOUND_NT_PER_C: f64 = 1.0;

/// INTERMAGNET's variometer specification of the temperature coefficient (nT/°C).
pub const INTERMAGNET_TEMPERATURE_NT_PER_C: f64 = 0.25;

/// Dimension of a component's state: three matrix coefficients, the offset, and one
/// coefficient per temperature.
pub const STATE_DIMENSION: usize = PARAMETERS + TEMPERATURES;

/// Index of the offset b in a state.
pub const OFFSET: usize = 3;

/// Index of the first temperature coefficient in a state.
pub const KAPPA: usize = 4;

/// A component's state (m1, m2, m3, b, κ_sensor, κ_electronics).
pub type StateVector = [f64; STATE_DIMENSION];

/// A covariance over [`StateVector`].
pub type StateCovariance = [[f64; STATE_DIMENSION]; STATE_DIMENSION];

type Vector = nalgebra::SVector<f64, STATE_DIMENSION>;
type Matrix = nalgebra::SMatrix<f64, STATE_DIMENSION, STATE_DIMENSION>;

const INDICES: [usize; STATE_DIMENSION] = [0, 1, 2, 3, 4, 5];

/// In a lean history every this-many-th step keeps the filter state after it (the last one
/// always does): a re-filter from an instant starts at the checkpoint before it. A node then
/// holds a few filter states per sensor instead of one per step kept.
pub const CHECKPOINT_STEPS: usize = 16;

/// Lag-one pairs of an instrument before its φ is used (below: φ = 0).
const MIN_CORRELATION_PAIRS: f64 = 16.0;

/// Memory of the online φ estimate (pairs): old products are forgotten by `1 − 1/this`.
const CORRELATION_MEMORY_PAIRS: f64 = 200.0;

/// Upper bound of φ.
pub const MAX_CORRELATION: f64 = 0.9;

/// Intervals of an instrument whose median is its τ.
const RECENT_INTERVALS: usize = 15;

/// How the noise scale σ_k is known.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Noise {
    /// Estimated with the state (inverse-gamma).
    Estimated,
    /// Fixed: σ per X, Y, Z (nT for spots without their own σ; a factor on their σ otherwise).
    Fixed([f64; 3]),
}

/// How the correlation of successive spots is known.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Correlation {
    /// Estimated online per instrument, in [0, 0.9].
    Estimated,
    /// Fixed φ for every instrument.
    Fixed(f64),
}

/// Settings of the state estimate, with the defaults of method.md.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateSettings {
    /// The prior matrix (rows map u, v, w to x, y, z): the identity, or the last known one.
    pub prior_matrix: [[f64; 3]; 3],
    /// The variometer reference `u_ref`, when the prior gives it (nT).
    pub prior_reference: Option<[f64; 3]>,
    /// SD of each prior matrix coefficient (dimensionless; infinite: diffuse).
    pub prior_sd: f64,
    /// Random walk of the offsets (nT/√day).
    pub offset_drift_nt_per_sqrt_day: f64,
    /// Random walk of each matrix coefficient (1/√day).
    pub matrix_drift_per_sqrt_day: f64,
    /// Gate on the standardised innovation (σ; infinite: off).
    pub gate_sigma: f64,
    /// The noise scale.
    pub noise: Noise,
    /// The correlation of successive spots.
    pub correlation: Correlation,
    /// The start-up's robust rule.
    pub robust: RobustRule,
    /// Estimate a coefficient per temperature the record carries (`--temperature on`).
    pub temperature: bool,
    /// `T_ref` per temperature (°C), when the prior gives it.
    pub prior_temperature_reference: [Option<f64>; TEMPERATURES],
    /// SD of the prior κ = 0 (nT/°C).
    pub prior_temperature_sd: f64,
    /// Random walk of each κ (nT/°C per √day).
    pub temperature_drift_nt_per_c_per_sqrt_day: f64,
}

impl Default for StateSettings {
    fn default() -> Self {
        StateSettings {
            prior_matrix: crate::fit::IDENTITY,
            prior_reference: None,
            prior_sd: 0.5,
            offset_drift_nt_per_sqrt_day: 0.25,
            matrix_drift_per_sqrt_day: 2e-5,
            gate_sigma: 4.0,
            noise: Noise::Estimated,
            correlation: Correlation::Estimated,
            robust: RobustRule::Tukey,
            temperature: true,
            prior_temperature_reference: [None; TEMPERATURES],
            prior_temperature_sd: 1.0,
            temperature_drift_nt_per_c_per_sqrt_day: 0.01,
        }
    }
}

/// A spot as the estimate takes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// The spot paired with the variometer at its instant.
    pub pair: SpotPair,
    /// The absolute instrument that made it (its residuals correlate in time).
    pub instrument: String,
    /// The variometer's temperatures at its instant, sensor and electronics (°C; NaN: none).
    pub temperature: [f64; TEMPERATURES],
}

impl Observation {
    fn order_key(&self) -> (i64, &str) {
        (self.pair.t_ns, self.instrument.as_str())
    }
}

/// A state re-opened by an event, from an instant on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Reopen {
    /// The offset of a component gets this variance (nT²) at once (a jump).
    Offset {
        /// Component (0 = X).
        component: usize,
        /// Variance added (nT²).
        variance_nt2: f64,
    },
    /// The matrix row of a component gets this variance per coefficient at once (a scale or
    /// orientation error appearing).
    Matrix {
        /// Component.
        component: usize,
        /// Variance added per coefficient.
        variance: f64,
    },
    /// The temperature coefficients of a component (those that are on) get this variance
    /// ((nT/°C)²) at once (a replaced sensor or board).
    Temperature {
        /// Component.
        component: usize,
        /// Variance added per coefficient.
        variance: f64,
    },
    /// The offset of a component walks at this rate from now on (a drift; `None`: back to the
    /// default).
    OffsetDrift {
        /// Component.
        component: usize,
        /// nT/√day, or the default.
        nt_per_sqrt_day: Option<f64>,
    },
}

/// Mean and covariance (divided by the noise scale σ̂²) of one component's state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// (m1, m2, m3, b, κ1, κ2).
    pub mean: StateVector,
    /// Covariance / σ̂².
    pub covariance: StateCovariance,
}

impl Moments {
    fn matrix(&self) -> Matrix {
        Matrix::from_fn(|i, j| self.covariance[i][j])
    }

    fn set(&mut self, mean: Vector, covariance: Matrix) {
        self.mean = INDICES.map(|i| mean[i]);
        // Symmetrised: rounding must not build up an asymmetry over thousands of updates.
        self.covariance =
            INDICES.map(|i| INDICES.map(|j| 0.5 * (covariance[(i, j)] + covariance[(j, i)])));
    }
}

/// The noise scale of one component: σ̂² with ν degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scale {
    /// Degrees of freedom.
    pub dof: f64,
    /// σ̂² (nT² for spots without σ).
    pub variance: f64,
}

impl Scale {
    /// The factor that turns σ̂²-scaled covariances into variances: σ̂² · ν/(ν − 2), the
    /// variance of Student's t (ν below 3 counted as 3).
    pub fn variance_factor(&self) -> f64 {
        if self.dof.is_infinite() {
            return self.variance;
        }
        let dof = self.dof.max(3.0);
        self.variance * dof / (dof - 2.0)
    }
}

/// The posterior of one component in physical units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Posterior {
    /// (m1, m2, m3, b, κ1, κ2): the matrix row, the offset at `u_ref` (nT) and the
    /// temperature coefficients (nT/°C).
    pub mean: StateVector,
    /// Covariance of `mean` (slopes dimensionless, b in nT, κ in nT/°C).
    pub covariance: StateCovariance,
    /// σ̂ (nT) and its degrees of freedom.
    pub scale: Scale,
}

impl Posterior {
    /// The offset `o` of `x = m·u + o` (nT).
    pub fn offset(&self, reference: &[f64; 3]) -> f64 {
        self.mean[3] - (0..3).map(|j| self.mean[j] * reference[j]).sum::<f64>()
    }

    /// The covariance over (m1, m2, m3, o), uncentred: `o = b − m·u_ref` (the temperature
    /// terms, referred to their own `T_ref`, do not enter o).
    pub fn uncentred_covariance(&self, reference: &[f64; 3]) -> [[f64; 4]; 4] {
        let mut jacobian = Matrix4::identity();
        for j in 0..3 {
            jacobian[(3, j)] = -reference[j];
        }
        let c = jacobian * Matrix4::from_fn(|i, j| self.covariance[i][j]) * jacobian.transpose();
        [0, 1, 2, 3].map(|i| [0, 1, 2, 3].map(|j| 0.5 * (c[(i, j)] + c[(j, i)])))
    }
}

/// The last used spot of an instrument and its correlation statistics.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct InstrumentMemory {
    last: Option<LastUsed>,
    /// Σ ε_t·ε_{t−1} and Σ (ε_t² + ε_{t−1}²)/2 over lag-one pairs (standardised), forgotten
    /// slowly; `pairs` their weight.
    lag_products: f64,
    lag_squares: f64,
    pairs: f64,
    intervals: Vec<i64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct LastUsed {
    t_ns: i64,
    regressors: StateVector,
    y: [f64; 3],
    /// Filtered residual / σ̂ per component.
    residual: [f64; 3],
}

impl InstrumentMemory {
    fn interval_ns(&self) -> Option<i64> {
        let mut steps = self.intervals.clone();
        geomag_messages::time::median_step_ns(&mut steps)
    }

    fn phi(&self, correlation: Correlation) -> f64 {
        match correlation {
            Correlation::Fixed(phi) => phi,
            Correlation::Estimated if self.pairs >= MIN_CORRELATION_PAIRS => {
                (self.lag_products / self.lag_squares).clamp(0.0, MAX_CORRELATION)
            }
            Correlation::Estimated => 0.0,
        }
    }

    /// The correlation of a spot at `t_ns` with the last used one.
    fn rho(&self, correlation: Correlation, t_ns: i64) -> f64 {
        // Before two spots the instrument's interval τ is unknown: no correlation yet.
        let (Some(last), Some(tau)) = (self.last, self.interval_ns()) else {
            return 0.0;
        };
        let phi = self.phi(correlation);
        if phi <= 0.0 || tau <= 0 {
            return 0.0;
        }
        phi.powf((t_ns - last.t_ns).max(0) as f64 / tau as f64)
    }
}

/// The filter's whole state at an instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct FilterState {
    t_ns: i64,
    components: [Moments; 3],
    scales: [Scale; 3],
    instruments: BTreeMap<String, InstrumentMemory>,
    /// Offset random walk per component when an event set one (nT/√day).
    offset_drift: [Option<f64>; 3],
    /// `T_ref` per temperature once the record has shown it (°C); `None`: the term is off.
    temperature_reference: [Option<f64>; TEMPERATURES],
    /// Σ (T − T_ref)² and their count over the used spots, per temperature: the spread a spot
    /// without the temperature is uncertain by.
    temperature_squares: [(f64, f64); TEMPERATURES],
    used: u32,
    first_used_ns: i64,
    range: [[f64; 2]; 3],
}

/// What became of a spot in the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outcome {
    /// Waiting for the start-up spots.
    Startup,
    /// Rejected by the start-up's robust rule.
    RejectedRobust,
    /// Entered the filter.
    Used,
    /// Rejected by the gate.
    RejectedGate,
}

/// One spot through the filter, with what the smoother needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// The spot.
    pub observation: Observation,
    /// What became of it.
    pub outcome: Outcome,
    /// spot − predicted field per X, Y, Z (nT), before the spot entered.
    pub innovation: [f64; 3],
    /// Predicted 1-σ of the innovation (nT), the spot's own noise included.
    pub innovation_sigma: [f64; 3],
    /// The state predicted at the spot (σ̂²-scaled), before it entered; `None` for the start
    /// and in a lean history.
    pub predicted: Option<[Moments; 3]>,
    /// The state after it; `None` in a lean history (a node's: the smoother never runs on
    /// it).
    pub filtered: Option<[Moments; 3]>,
    /// The noise scales after it.
    pub scales: [Scale; 3],
}

/// The state estimate of one sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateEstimator {
    /// Covered spots before the start, in time order.
    startup: Vec<Observation>,
    reference: Option<[f64; 3]>,
    /// The state before `history[0]` (after the start-up once it is over).
    base: Option<FilterState>,
    /// Steps since `base`, in time order, with the state after each: all of them when the
    /// whole history is kept; else (a lean history) only every [`CHECKPOINT_STEPS`]th and the
    /// last, the steps without their predicted and filtered moments.
    history: Vec<(Step, Option<FilterState>)>,
    /// The start-up's outcome: its step (for the smoother) and the spots it rejected.
    start: Option<Step>,
    startup_rejected: Vec<i64>,
    /// Events by instant.
    events: Vec<(i64, Reopen)>,
    /// How much history to keep behind the newest spot (`None`: all).
    retain_ns: Option<i64>,
}

/// What `observe` reports about a spot.
#[derive(Debug, Clone, PartialEq)]
pub struct Observed {
    /// Its outcome.
    pub outcome: Outcome,
    /// Its innovation against the prediction at its instant (NaN before the start).
    pub innovation: [f64; 3],
    /// The innovation's predicted 1-σ (nT; NaN before the start).
    pub innovation_sigma: [f64; 3],
    /// The start-up rule's rejections, when this spot completed the start.
    pub startup_rejected: Vec<i64>,
}

impl StateEstimator {
    /// A fresh estimate, keeping `retain_ns` of filter history behind the newest spot (what
    /// re-filtering a late spot or backdating an event needs; `None` keeps all for the
    /// smoother).
    pub fn new(settings: &StateSettings, retain_ns: Option<i64>) -> StateEstimator {
        StateEstimator {
            reference: settings.prior_reference,
            startup: Vec::new(),
            base: None,
            history: Vec::new(),
            start: None,
            startup_rejected: Vec::new(),
            events: Vec::new(),
            retain_ns,
        }
    }

    /// `u_ref`, once known.
    pub fn reference(&self) -> Option<[f64; 3]> {
        self.reference
    }

    /// The covered spots waiting for the start, in time order.
    pub fn startup_spots(&self) -> &[Observation] {
        &self.startup
    }

    /// Takes a covered spot. Before the start it waits; the [`STARTUP_SPOTS`]th starts the
    /// filter. Afterwards a spot older than the newest filtered one re-filters from there.
    pub fn observe(&mut self, settings: &StateSettings, observation: Observation) -> Observed {
        if self.base.is_none() {
            let t_ns = observation.pair.t_ns;
            let at = self
                .startup
                .partition_point(|o| o.order_key() <= observation.order_key());
            self.startup.insert(at, observation);
            if self.startup.len() < STARTUP_SPOTS || !self.start_up(settings) {
                return Observed {
                    outcome: Outcome::Startup,
                    innovation: [f64::NAN; 3],
                    innovation_sigma: [f64::NAN; 3],
                    startup_rejected: Vec::new(),
                };
            }
            let rejected = self.startup_rejected.clone();
            let outcome = if rejected.contains(&t_ns) {
                Outcome::RejectedRobust
            } else {
                Outcome::Used
            };
            return Observed {
                outcome,
                innovation: [f64::NAN; 3],
                innovation_sigma: [f64::NAN; 3],
                startup_rejected: rejected,
            };
        }
        let at = self
            .history
            .partition_point(|(s, _)| s.observation.order_key() <= observation.order_key());
        let first = self
            .refilter(settings, at, Some(observation))
            .expect("the inserted observation's step");
        self.prune();
        Observed {
            outcome: first.outcome,
            innovation: first.innovation,
            innovation_sigma: first.innovation_sigma,
            startup_rejected: Vec::new(),
        }
    }

    /// Re-opens a state from `at_ns` on: the steps after it are filtered again with it (the
    /// spots the gate rejected there get another chance), as far back as the history reaches.
    pub fn reopen(&mut self, settings: &StateSettings, at_ns: i64, reopen: Reopen) {
        // An instant the kept history no longer reaches takes effect at its oldest step.
        let at_ns = match &self.base {
            Some(base) => at_ns.max(base.t_ns + 1),
            None => at_ns,
        };
        let at = self.events.partition_point(|(t, _)| *t <= at_ns);
        self.events.insert(at, (at_ns, reopen));
        if self.base.is_none() {
            return;
        }
        let from = self
            .history
            .partition_point(|(s, _)| s.observation.pair.t_ns < at_ns);
        if from < self.history.len() {
            self.refilter(settings, from, None);
        }
    }

    /// Whether only a lean history is kept (a node's).
    fn lean(&self) -> bool {
        self.retain_ns.is_some()
    }

    /// Filters the history again from position `at` on, with `inserted` placed there when
    /// given, starting from the nearest kept state at or before it; returns `inserted`'s step.
    fn refilter(
        &mut self,
        settings: &StateSettings,
        at: usize,
        inserted: Option<Observation>,
    ) -> Option<Step> {
        // In a lean history the state before `at` is kept at a checkpoint, or after the last.
        let start = if self.lean() && at < self.history.len() {
            at / CHECKPOINT_STEPS * CHECKPOINT_STEPS
        } else {
            at
        };
        let mut state = match start.checked_sub(1) {
            Some(before) => self.history[before].1.clone().expect("a kept state"),
            None => self.base.clone().expect("started"),
        };
        let mut observations: Vec<Observation> = self
            .history
            .drain(start..)
            .map(|(s, _)| s.observation)
            .collect();
        let target = inserted.map(|o| {
            observations.insert(at - start, o);
            at - start
        });
        let reference = self.reference.expect("set at the start");
        let mut found = None;
        for (i, observation) in observations.into_iter().enumerate() {
            let step = self.step(settings, &mut state, &reference, observation);
            if target == Some(i) {
                found = Some(step.clone());
            }
            self.push(step, &state);
        }
        found
    }

    /// Appends a step and the state after it (a lean history: the previous last keeps its
    /// state only at a checkpoint, and the step drops its moments).
    fn push(&mut self, mut step: Step, state: &FilterState) {
        if self.lean() {
            let k = self.history.len();
            if !k.is_multiple_of(CHECKPOINT_STEPS) {
                if let Some((_, previous)) = self.history.last_mut() {
                    *previous = None;
                }
            }
            step.predicted = None;
            step.filtered = None;
        }
        self.history.push((step, Some(state.clone())));
    }

    /// One spot through the filter.
    fn step(
        &self,
        settings: &StateSettings,
        state: &mut FilterState,
        reference: &[f64; 3],
        observation: Observation,
    ) -> Step {
        let t_ns = observation.pair.t_ns;
        let from_ns = state.t_ns;
        // Prediction: the random walks over the elapsed time, then the events since.
        let days = (t_ns - from_ns).max(0) as f64 / NANOS_PER_DAY as f64;
        for (_, event) in self
            .events
            .iter()
            .filter(|(at, _)| *at <= t_ns && *at > from_ns)
        {
            if let Reopen::OffsetDrift {
                component,
                nt_per_sqrt_day,
            } = event
            {
                state.offset_drift[*component] = *nt_per_sqrt_day;
            }
        }
        for k in 0..3 {
            let scale = state.scales[k].variance;
            let c = &mut state.components[k].covariance;
            let matrix_q = settings.matrix_drift_per_sqrt_day.powi(2) * days / scale;
            let offset_rate =
                state.offset_drift[k].unwrap_or(settings.offset_drift_nt_per_sqrt_day);
            for j in 0..3 {
                c[j][j] += matrix_q;
            }
            c[OFFSET][OFFSET] += offset_rate.powi(2) * days / scale;
            let kappa_q = settings.temperature_drift_nt_per_c_per_sqrt_day.powi(2) * days / scale;
            for j in 0..TEMPERATURES {
                if state.temperature_reference[j].is_some() {
                    c[KAPPA + j][KAPPA + j] += kappa_q;
                }
            }
        }
        for (_, event) in self
            .events
            .iter()
            .filter(|(at, _)| *at <= t_ns && *at > from_ns)
        {
            match *event {
                Reopen::Offset {
                    component,
                    variance_nt2,
                } => {
                    state.components[component].covariance[OFFSET][OFFSET] +=
                        variance_nt2 / state.scales[component].variance;
                }
                Reopen::Matrix {
                    component,
                    variance,
                } => {
                    for j in 0..3 {
                        state.components[component].covariance[j][j] +=
                            variance / state.scales[component].variance;
                    }
                }
                Reopen::Temperature {
                    component,
                    variance,
                } => {
                    for j in 0..TEMPERATURES {
                        if state.temperature_reference[j].is_some() {
                            state.components[component].covariance[KAPPA + j][KAPPA + j] +=
                                variance / state.scales[component].variance;
                        }
                    }
                }
                Reopen::OffsetDrift { .. } => {}
            }
        }
        state.t_ns = state.t_ns.max(t_ns);
        // A temperature the record shows for the first time opens its term at the prior.
        for j in 0..TEMPERATURES {
            let t = observation.temperature[j];
            if settings.temperature && state.temperature_reference[j].is_none() && t.is_finite() {
                state.temperature_reference[j] =
                    Some(settings.prior_temperature_reference[j].unwrap_or(t));
                for k in 0..3 {
                    state.components[k].covariance[KAPPA + j][KAPPA + j] =
                        settings.prior_temperature_sd.powi(2) / state.scales[k].variance;
                }
            }
        }
        let predicted = state.components;
        let h = regressors(
            &observation.pair.variometer,
            reference,
            &observation.temperature,
            &state.temperature_reference,
        );
        let unknown_term = [0, 1, 2].map(|k| missing_temperature_variance(state, k, &observation));
        let weights = observation.pair.weights();
        let memory = state
            .instruments
            .get(&observation.instrument)
            .cloned()
            .unwrap_or_default();
        let rho = memory.rho(settings.correlation, t_ns);
        let last = memory.last.filter(|_| rho > 0.0);
        let h_white: StateVector = match &last {
            Some(last) => INDICES.map(|i| h[i] - rho * last.regressors[i]),
            None => h,
        };
        let mut innovation = [0.0; 3];
        let mut innovation_sigma = [0.0; 3];
        let mut white = [(0.0, 0.0, 0.0); 3];
        let mut gated = false;
        for k in 0..3 {
            let m = &predicted[k];
            let y = observation.pair.spot[k];
            let y_white = last.as_ref().map_or(y, |l| y - rho * l.y[k]);
            let scale = state.scales[k].variance;
            let noise = (1.0 - rho * rho) / weights[k] + unknown_term[k] / scale;
            let e = y_white - dot(&h_white, &m.mean);
            let s = quadratic(&m.covariance, &h_white) + noise;
            // The innovation reported is the plain one (spot − predicted field), with its own
            // predicted spread: what an operator compares with the baseline.
            innovation[k] = y - dot(&h, &m.mean);
            innovation_sigma[k] =
                ((quadratic(&m.covariance, &h) + 1.0 / weights[k] + unknown_term[k] / scale)
                    * state.scales[k].variance_factor())
                .sqrt();
            if (e / (s * scale).sqrt()).abs()
                > student_gate(settings.gate_sigma, state.scales[k].dof)
            {
                gated = true;
            }
            white[k] = (e, s, noise);
        }
        if gated {
            return Step {
                observation,
                outcome: Outcome::RejectedGate,
                innovation,
                innovation_sigma,
                predicted: Some(predicted),
                filtered: Some(state.components),
                scales: state.scales,
            };
        }
        for k in 0..3 {
            let (e, s, noise) = white[k];
            let p = state.components[k].matrix();
            let hv = Vector::from(h_white);
            let gain = p * hv / s;
            let mean = Vector::from(state.components[k].mean) + gain * e;
            // Joseph form: stays positive definite whatever the rounding.
            let i_kh = Matrix::identity() - gain * hv.transpose();
            let covariance = i_kh * p * i_kh.transpose() + gain * gain.transpose() * noise;
            state.components[k].set(mean, covariance);
            if settings.noise == Noise::Estimated {
                let scale = &mut state.scales[k];
                let dof = scale.dof + 1.0;
                scale.variance =
                    ((scale.dof * scale.variance + e * e / s) / dof).max(f64::MIN_POSITIVE);
                scale.dof = dof;
            }
        }
        // The filtered residuals, standardised, for φ.
        let residual = [0, 1, 2].map(|k| {
            (observation.pair.spot[k] - dot(&h, &state.components[k].mean))
                * (weights[k] / state.scales[k].variance).sqrt()
        });
        let memory = state
            .instruments
            .entry(observation.instrument.clone())
            .or_default();
        if let Some(previous) = memory.last {
            let interval = t_ns - previous.t_ns;
            let tau = memory.interval_ns();
            if tau.is_none_or(|tau| interval <= tau + tau / 2) {
                let forget = 1.0 - 1.0 / CORRELATION_MEMORY_PAIRS;
                let products: f64 = (0..3).map(|k| residual[k] * previous.residual[k]).sum();
                let squares: f64 = (0..3)
                    .map(|k| 0.5 * (residual[k].powi(2) + previous.residual[k].powi(2)))
                    .sum();
                memory.lag_products = forget * memory.lag_products + products;
                memory.lag_squares = forget * memory.lag_squares + squares;
                memory.pairs = forget * memory.pairs + 1.0;
            }
            memory.intervals.push(interval);
            if memory.intervals.len() > RECENT_INTERVALS {
                memory.intervals.remove(0);
            }
        }
        memory.last = Some(LastUsed {
            t_ns,
            regressors: h,
            y: observation.pair.spot,
            residual,
        });
        state.used += 1;
        for j in 0..3 {
            let v = observation.pair.variometer[j];
            state.range[j] = [state.range[j][0].min(v), state.range[j][1].max(v)];
        }
        add_temperature_squares(state, &observation.temperature);
        Step {
            observation,
            outcome: Outcome::Used,
            innovation,
            innovation_sigma,
            predicted: Some(predicted),
            filtered: Some(state.components),
            scales: state.scales,
        }
    }

    /// The start-up: the robust rule over the waiting spots, `u_ref`, and the first state by
    /// the information form. `false` when the spots cannot determine it yet (the prior is
    /// diffuse and they do not vary enough).
    fn start_up(&mut self, settings: &StateSettings) -> bool {
        let pairs: Vec<SpotPair> = self.startup.iter().map(|o| o.pair).collect();
        let robust = FitSettings::new()
            .with_min_spots(PARAMETERS + 1)
            .expect("5 is valid")
            .with_robust(settings.robust);
        let rejected: Vec<i64> = fit(&pairs, None, &robust)
            .map(|f| f.rejected.iter().map(|r| r.t_ns).collect())
            .unwrap_or_default();
        let kept: Vec<&Observation> = self
            .startup
            .iter()
            .filter(|o| !rejected.contains(&o.pair.t_ns))
            .collect();
        let reference = self.reference.unwrap_or_else(|| {
            let n = kept.len() as f64;
            [0, 1, 2].map(|j| kept.iter().map(|o| o.pair.variometer[j]).sum::<f64>() / n)
        });
        // A temperature term is on when a kept start-up spot has the temperature; later
        // spots may still open the others (`step`).
        let temperature_reference: [Option<f64>; TEMPERATURES] = std::array::from_fn(|j| {
            let seen: Vec<f64> = kept
                .iter()
                .map(|o| o.temperature[j])
                .filter(|t| t.is_finite())
                .collect();
            if !settings.temperature || seen.is_empty() {
                return None;
            }
            Some(
                settings.prior_temperature_reference[j]
                    .unwrap_or_else(|| seen.iter().sum::<f64>() / seen.len() as f64),
            )
        });
        let Some(state) = information_start(settings, &kept, &reference, &temperature_reference)
        else {
            return false;
        };
        let last = self.startup.last().expect("non-empty").clone();
        self.start = Some(Step {
            observation: last,
            outcome: Outcome::Used,
            innovation: [f64::NAN; 3],
            innovation_sigma: [f64::NAN; 3],
            predicted: None,
            filtered: Some(state.components),
            scales: state.scales,
        });
        self.reference = Some(reference);
        self.startup_rejected = rejected;
        self.base = Some(state);
        true
    }

    /// Drops the history older than `retain_ns` behind the newest spot (keeping at least the
    /// last 64 steps, which an event found a few spots late may reach back into).
    fn prune(&mut self) {
        let Some(retain) = self.retain_ns else {
            return;
        };
        let Some(newest) = self.history.last().map(|(s, _)| s.observation.pair.t_ns) else {
            return;
        };
        let keep_from = newest - retain;
        let old = self
            .history
            .partition_point(|(s, _)| s.observation.pair.t_ns < keep_from)
            .min(self.history.len().saturating_sub(64));
        // Up to a checkpoint, whose state becomes the base; positions stay checkpoint-aligned.
        let old = old / CHECKPOINT_STEPS * CHECKPOINT_STEPS;
        if old > 0 {
            let (_, state) = self.history.drain(..old).next_back().expect("old > 0");
            let state = state.expect("a checkpoint's state");
            // Events up to the new base are in it; a drift rate set by one is in its state.
            self.events.retain(|(t, _)| *t > state.t_ns);
            self.base = Some(state);
        }
    }

    /// The state after the newest step (the last one always keeps it), else the base.
    fn newest_state(&self) -> Option<&FilterState> {
        match self.history.last() {
            Some((_, state)) => state.as_ref(),
            None => self.base.as_ref(),
        }
    }

    /// The current estimate per component (`None` before the start).
    pub fn posterior(&self) -> Option<[Posterior; 3]> {
        let state = self.newest_state()?;
        Some(posterior_of(&state.components, &state.scales))
    }

    /// Spots in the filter, first one used, `[min, max]` of U, V, W over them.
    pub fn coverage(&self) -> Option<(u32, i64, [[f64; 2]; 3])> {
        let state = self.newest_state()?;
        Some((state.used, state.first_used_ns, state.range))
    }

    /// The filtered estimate at each spot that entered, in time order, from the start (the
    /// history kept).
    pub fn steps(&self) -> impl Iterator<Item = &Step> {
        self.start.iter().chain(self.history.iter().map(|(s, _)| s))
    }

    /// The smoothed estimate at each step of [`StateEstimator::steps`] (Rauch–Tung–
    /// Striebel), scaled by the final noise scale: the estimate at each instant from all the
    /// spots. Complete only when the whole history was kept.
    pub fn smoothed(&self) -> Vec<[Posterior; 3]> {
        let steps: Vec<&Step> = self.steps().collect();
        // A lean history keeps no moments: nothing to smooth.
        let (Some(last), Some(filtered)) = (
            steps.last(),
            steps.iter().map(|s| s.filtered).collect::<Option<Vec<_>>>(),
        ) else {
            return Vec::new();
        };
        let scales = last.scales;
        let mut smoothed: Vec<[Moments; 3]> = filtered.clone();
        for t in (0..steps.len().saturating_sub(1)).rev() {
            let Some(predicted) = steps[t + 1].predicted else {
                smoothed[t] = smoothed[t + 1];
                continue;
            };
            for k in 0..3 {
                let filtered = &filtered[t][k];
                let p_f = filtered.matrix();
                let p_p = predicted[k].matrix();
                // A term that is off has no variance: a unit one in the gain's inverse keeps
                // it decoupled (its row of P_f is zero, so its gain row is too).
                let mut invertible = p_p;
                for i in KAPPA..STATE_DIMENSION {
                    if p_p[(i, i)] == 0.0 {
                        invertible[(i, i)] = 1.0;
                    }
                }
                let Some(gain_t) = invertible.cholesky().map(|c| c.solve(&p_f)) else {
                    smoothed[t][k] = *filtered;
                    continue;
                };
                // G = P_f·P_p⁻¹ (P_p symmetric: Gᵀ = P_p⁻¹·P_f).
                let gain = gain_t.transpose();
                let next = &smoothed[t + 1][k];
                let mean = Vector::from(filtered.mean)
                    + gain * (Vector::from(next.mean) - Vector::from(predicted[k].mean));
                let covariance = p_f + gain * (next.matrix() - p_p) * gain.transpose();
                smoothed[t][k].set(mean, covariance);
            }
        }
        smoothed
            .iter()
            .map(|moments| posterior_of(moments, &scales))
            .collect()
    }
}

fn posterior_of(components: &[Moments; 3], scales: &[Scale; 3]) -> [Posterior; 3] {
    [0, 1, 2].map(|k| {
        let factor = scales[k].variance_factor();
        Posterior {
            mean: components[k].mean,
            covariance: components[k].covariance.map(|row| row.map(|c| c * factor)),
            scale: scales[k],
        }
    })
}

/// The gate on a Student-t innovation with `dof` degrees of freedom at the tail probability
/// of `z` on a normal one: the first three terms of the Cornish–Fisher expansion of t's
/// quantile in 1/ν (a few per cent high at ν = 4, exact as ν grows). Early, when σ̂ rests on a
/// few spots, the gate widens instead of rejecting every spot against an unlucky small σ̂.
pub fn student_gate(z: f64, dof: f64) -> f64 {
    if !z.is_finite() || dof.is_infinite() {
        return z;
    }
    let nu = dof.max(1.0);
    let z2 = z * z;
    z + (z2 * z + z) / (4.0 * nu)
        + (5.0 * z2 * z2 * z + 16.0 * z2 * z + 3.0 * z) / (96.0 * nu * nu)
        + (3.0 * z2 * z2 * z2 * z + 19.0 * z2 * z2 * z + 17.0 * z2 * z - 15.0 * z)
            / (384.0 * nu * nu * nu)
}

/// The 1σ of g·s for a state s of covariance `c`, plus random walks of `drift_per_day` over
/// `days`: √(gᵀ·C·g + days·Σ drift_i·g_i²) (nT). NaN where g or C has a missing value (a
/// NaN, unlike a negative rounding residue, is not clamped to 0). Any length: the fit's
/// (m, o) covariance and the state's.
pub fn sigma<const N: usize>(
    c: &[[f64; N]; N],
    g: &[f64; N],
    drift_per_day: &[f64; N],
    days: f64,
) -> f64 {
    let walked: f64 = (0..N).map(|i| drift_per_day[i] * g[i] * g[i]).sum();
    let variance = quadratic(c, g) + days * walked;
    if variance.is_nan() {
        f64::NAN
    } else {
        variance.max(0.0).sqrt()
    }
}

/// `(u − u_ref, 1, T − T_ref)`: a temperature whose term is off, or missing here, gives 0.
pub fn regressors(
    u: &[f64; 3],
    reference: &[f64; 3],
    temperature: &[f64; TEMPERATURES],
    temperature_reference: &[Option<f64>; TEMPERATURES],
) -> StateVector {
    let [t1, t2] = crate::baseline::temperature_deltas(temperature, temperature_reference);
    [
        u[0] - reference[0],
        u[1] - reference[1],
        u[2] - reference[2],
        1.0,
        t1,
        t2,
    ]
}

/// The variance (nT²) a spot's missing temperatures add to component `k`: per term that is on
/// and missing at the spot, (κ̂² + var κ)·(mean (T − T_ref)² at the spots so far).
fn missing_temperature_variance(state: &FilterState, k: usize, observation: &Observation) -> f64 {
    let m = &state.components[k];
    (0..TEMPERATURES)
        .filter(|j| {
            state.temperature_reference[*j].is_some() && !observation.temperature[*j].is_finite()
        })
        .map(|j| {
            let (squares, count) = state.temperature_squares[j];
            let spread = if count > 0.0 { squares / count } else { 0.0 };
            let i = KAPPA + j;
            (m.mean[i].powi(2) + m.covariance[i][i] * state.scales[k].variance) * spread
        })
        .sum()
}

/// Adds a used spot's temperatures to the spread of each term that is on.
fn add_temperature_squares(state: &mut FilterState, temperature: &[f64; TEMPERATURES]) {
    for j in 0..TEMPERATURES {
        if let (Some(t_ref), true) = (state.temperature_reference[j], temperature[j].is_finite()) {
            let (squares, count) = &mut state.temperature_squares[j];
            *squares += (temperature[j] - t_ref).powi(2);
            *count += 1.0;
        }
    }
}

fn dot<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    (0..N).map(|i| a[i] * b[i]).sum()
}

/// gᵀ·C·g.
fn quadratic<const N: usize>(c: &[[f64; N]; N], g: &[f64; N]) -> f64 {
    let mut q = 0.0;
    for i in 0..N {
        for j in 0..N {
            q += g[i] * c[i][j] * g[j];
        }
    }
    q
}

/// The first state from the start-up spots and the prior, per component, by QR of the stacked
/// square-root information: a row per spot (whitened when φ is fixed), a row per prior
/// coefficient, none for the offset (diffuse). The noise scale is the weighted residual
/// variance over `n − tr(H)` degrees of freedom, iterated with the prior's weight.
fn information_start(
    settings: &StateSettings,
    kept: &[&Observation],
    reference: &[f64; 3],
    temperature_reference: &[Option<f64>; TEMPERATURES],
) -> Option<FilterState> {
    let n = kept.len();
    if n == 0 {
        return None;
    }
    let phi = match settings.correlation {
        Correlation::Fixed(phi) => phi,
        Correlation::Estimated => 0.0,
    };
    // Prais–Winsten rows per instrument, in time order.
    let mut instruments: BTreeMap<String, InstrumentMemory> = BTreeMap::new();
    let mut rows: Vec<(StateVector, [f64; 3], [f64; 3])> = Vec::with_capacity(n);
    for o in kept {
        let h = regressors(
            &o.pair.variometer,
            reference,
            &o.temperature,
            temperature_reference,
        );
        let memory = instruments.entry(o.instrument.clone()).or_default();
        let weights = o.pair.weights();
        if let Some(previous) = memory.last {
            memory.intervals.push(o.pair.t_ns - previous.t_ns);
        }
        let rho = if phi > 0.0 {
            memory.rho(Correlation::Fixed(phi), o.pair.t_ns)
        } else {
            0.0
        };
        let (hw, yw) = match memory.last.filter(|_| rho > 0.0) {
            Some(l) => (
                INDICES.map(|i| h[i] - rho * l.regressors[i]),
                [0, 1, 2].map(|k| o.pair.spot[k] - rho * l.y[k]),
            ),
            None => (h, o.pair.spot),
        };
        let root_weights = [0, 1, 2].map(|k| (weights[k] / (1.0 - rho * rho)).sqrt());
        rows.push((hw, yw, root_weights));
        memory.last = Some(LastUsed {
            t_ns: o.pair.t_ns,
            regressors: h,
            y: o.pair.spot,
            residual: [0.0; 3],
        });
    }
    // The columns of the terms that are on; a term that is off keeps κ = 0, variance 0.
    let columns: Vec<usize> = (0..KAPPA)
        .chain(
            (0..TEMPERATURES)
                .filter(|j| temperature_reference[*j].is_some())
                .map(|j| KAPPA + j),
        )
        .collect();
    let p = columns.len();
    // Prior rows: (column, prior mean, prior SD).
    let mut priors: Vec<(usize, usize, f64)> = Vec::new();
    if settings.prior_sd.is_finite() {
        priors.extend((0..3).map(|j| (j, j, settings.prior_sd)));
    }
    if settings.prior_temperature_sd.is_finite() {
        priors.extend((KAPPA..p).map(|c| (c, usize::MAX, settings.prior_temperature_sd)));
    }
    let prior_rows = priors.len();
    let mut components = [Moments {
        mean: [0.0; STATE_DIMENSION],
        covariance: [[0.0; STATE_DIMENSION]; STATE_DIMENSION],
    }; 3];
    let mut scales = [Scale {
        dof: 0.0,
        variance: 1.0,
    }; 3];
    for k in 0..3 {
        let fixed = match settings.noise {
            Noise::Fixed(sigma) => Some(sigma[k] * sigma[k]),
            Noise::Estimated => None,
        };
        // A first noise scale from the spread about the weighted mean.
        let mean = rows.iter().map(|r| r.1[k] * r.2[k].powi(2)).sum::<f64>()
            / rows.iter().map(|r| r.2[k].powi(2)).sum::<f64>();
        let spread = rows
            .iter()
            .map(|r| ((r.1[k] - mean) * r.2[k]).powi(2))
            .sum::<f64>()
            / (n.max(2) - 1) as f64;
        let mut variance = fixed.unwrap_or(spread.max(1e-6));
        let mut solution = None;
        for _ in 0..3 {
            let mut a = DMatrix::<f64>::zeros(n + prior_rows, p);
            let mut b = DVector::<f64>::zeros(n + prior_rows);
            for (i, (h, y, w)) in rows.iter().enumerate() {
                for (c, &j) in columns.iter().enumerate() {
                    a[(i, c)] = h[j] * w[k];
                }
                b[i] = y[k] * w[k];
            }
            for (row, &(column, coefficient, sd)) in priors.iter().enumerate() {
                let root = variance.sqrt() / sd;
                a[(n + row, column)] = root;
                // The matrix coefficients' prior is the prior row; κ's is 0.
                b[n + row] = match coefficient {
                    usize::MAX => 0.0,
                    j => root * settings.prior_matrix[k][j],
                };
            }
            let qr = a.clone().qr();
            let r = qr.r();
            let largest = (0..p).map(|i| r[(i, i)].abs()).fold(0.0, f64::max);
            if (0..p).any(|i| r[(i, i)].abs() <= 1e-10 * largest) || largest == 0.0 {
                return None;
            }
            let qtb = qr.q().transpose() * &b;
            let x = r.solve_upper_triangular(&qtb)?;
            let r_inv = r.solve_upper_triangular(&DMatrix::identity(p, p))?;
            let covariance = &r_inv * r_inv.transpose();
            // Residuals of the spot rows and the hat matrix's trace over them.
            let mut rss = 0.0;
            let mut leverage = 0.0;
            for i in 0..n {
                let row = a.row(i);
                rss += (b[i] - (row * &x)[0]).powi(2);
                leverage += (row * &covariance * row.transpose())[0];
            }
            let dof = (n as f64 - leverage).max(0.0);
            solution = Some((x, covariance, dof));
            match fixed {
                Some(_) => break,
                None if dof > 0.5 => variance = (rss / dof).max(1e-12),
                None => break,
            }
        }
        let (x, covariance, dof) = solution?;
        let mut mean = Vector::zeros();
        let mut full = Matrix::zeros();
        for (a, &i) in columns.iter().enumerate() {
            mean[i] = x[a];
            for (b, &j) in columns.iter().enumerate() {
                full[(i, j)] = covariance[(a, b)];
            }
        }
        components[k].set(mean, full);
        scales[k] = Scale {
            dof: if fixed.is_some() { f64::INFINITY } else { dof },
            variance,
        };
    }
    let mut range = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
    for o in kept {
        for j in 0..3 {
            let v = o.pair.variometer[j];
            range[j] = [range[j][0].min(v), range[j][1].max(v)];
        }
    }
    // The AR memory continues from the start-up spots, with residuals of the first state.
    for (name, memory) in instruments.iter_mut() {
        if let Some(last) = memory.last.as_mut() {
            let o = kept
                .iter()
                .rev()
                .find(|o| &o.instrument == name)
                .expect("an instrument's spot");
            let h = regressors(
                &o.pair.variometer,
                reference,
                &o.temperature,
                temperature_reference,
            );
            let w = o.pair.weights();
            last.residual = [0, 1, 2].map(|k| {
                (o.pair.spot[k] - dot(&h, &components[k].mean)) * (w[k] / scales[k].variance).sqrt()
            });
        }
    }
    let mut state = FilterState {
        t_ns: kept.iter().map(|o| o.pair.t_ns).max().unwrap_or(0),
        components,
        scales,
        instruments,
        offset_drift: [None; 3],
        temperature_reference: *temperature_reference,
        temperature_squares: [(0.0, 0.0); TEMPERATURES],
        used: n as u32,
        first_used_ns: kept.iter().map(|o| o.pair.t_ns).min().unwrap_or(0),
        range,
    };
    for o in kept {
        add_temperature_squares(&mut state, &o.temperature);
    }
    Some(state)
}

/// One point of a [`Track`]: the estimate at a spot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackPoint {
    /// The spot's instant.
    pub t_ns: i64,
    /// The filtered estimate there (from the spots up to it).
    pub filtered: [Posterior; 3],
    /// The smoothed estimate there (from all the spots).
    pub smoothed: [Posterior; 3],
}

/// The state estimate through a finished span: per used spot, the filtered and smoothed
/// estimates. Between two spots the smoothed mean is interpolated linearly in time (the
/// conditional mean of a random walk between two instants); before the first and after the
/// last it stays at the end's.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// `u_ref` (nT).
    pub reference: [f64; 3],
    /// `T_ref` per temperature (°C); `None` where the term is off.
    pub temperature_reference: [Option<f64>; TEMPERATURES],
    /// In time order, at least one.
    pub points: Vec<TrackPoint>,
    /// The random walks' variance per day of (m1, m2, m3, b, κ1, κ2) (dimensionless², nT²,
    /// (nT/°C)²): the covariance between and beyond the points ([`Track::covariance_at`]).
    pub drift_per_day: StateVector,
}

/// The random walks' variance per day of (m1, m2, m3, b, κ1, κ2) under `settings`.
pub fn drift_per_day(settings: &StateSettings) -> StateVector {
    let m = settings.matrix_drift_per_sqrt_day.powi(2);
    let k = settings.temperature_drift_nt_per_c_per_sqrt_day.powi(2);
    [m, m, m, settings.offset_drift_nt_per_sqrt_day.powi(2), k, k]
}

impl StateEstimator {
    /// `T_ref` per temperature once its term is on (°C).
    pub fn temperature_reference(&self) -> [Option<f64>; TEMPERATURES] {
        self.newest_state()
            .map_or([None; TEMPERATURES], |s| s.temperature_reference)
    }
}

impl Track {
    /// The estimator's track: one point at the start and one per spot it used since.
    pub fn of(estimator: &StateEstimator, settings: &StateSettings) -> Option<Track> {
        let reference = estimator.reference()?;
        let smoothed = estimator.smoothed();
        let points: Vec<TrackPoint> = estimator
            .steps()
            .zip(smoothed)
            .filter(|(step, _)| step.outcome == Outcome::Used)
            .filter_map(|(step, smoothed)| {
                Some(TrackPoint {
                    t_ns: step.observation.pair.t_ns,
                    filtered: posterior_of(&step.filtered?, &step.scales),
                    smoothed,
                })
            })
            .collect();
        (!points.is_empty()).then_some(Track {
            reference,
            temperature_reference: estimator.temperature_reference(),
            points,
            drift_per_day: drift_per_day(settings),
        })
    }

    /// The smoothed state per component at `t_ns`: (m1, m2, m3, b, κ1, κ2).
    pub fn state_at(&self, t_ns: i64) -> [StateVector; 3] {
        let points = &self.points;
        let after = points.partition_point(|p| p.t_ns <= t_ns);
        let mean = |k: usize, p: &TrackPoint| p.smoothed[k].mean;
        if after == 0 {
            return [0, 1, 2].map(|k| mean(k, &points[0]));
        }
        if after == points.len() {
            return [0, 1, 2].map(|k| mean(k, &points[after - 1]));
        }
        let (a, b) = (&points[after - 1], &points[after]);
        let f = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
        [0, 1, 2].map(|k| {
            let (ma, mb) = (mean(k, a), mean(k, b));
            INDICES.map(|i| ma[i] + f * (mb[i] - ma[i]))
        })
    }

    /// The smoothed covariance of the state per component at `t_ns`. Between two points
    /// a, b at the fraction f of the way: (1 − f)·C_a + f·C_b + f(1 − f)·Δt·Q, the random walk's
    /// bridge between the two estimates (their cross-covariance bounded by the convex
    /// combination, so the result errs high); beyond an end, C_end + |t − t_end|·Q.
    pub fn covariance_at(&self, t_ns: i64) -> [StateCovariance; 3] {
        let points = &self.points;
        let after = points.partition_point(|p| p.t_ns <= t_ns);
        let days = |ns: i64| ns as f64 / NANOS_PER_DAY as f64;
        let walked = |c: StateCovariance, variance_days: f64| {
            let mut c = c;
            for i in INDICES {
                c[i][i] += self.drift_per_day[i] * variance_days;
            }
            c
        };
        let covariance = |k: usize, p: &TrackPoint| p.smoothed[k].covariance;
        if after == 0 {
            let first = &points[0];
            return [0, 1, 2].map(|k| walked(covariance(k, first), days(first.t_ns - t_ns)));
        }
        if after == points.len() {
            let last = &points[after - 1];
            return [0, 1, 2].map(|k| walked(covariance(k, last), days(t_ns - last.t_ns)));
        }
        let (a, b) = (&points[after - 1], &points[after]);
        let f = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
        [0, 1, 2].map(|k| {
            let (ca, cb) = (covariance(k, a), covariance(k, b));
            let mixed = INDICES.map(|i| INDICES.map(|j| (1.0 - f) * ca[i][j] + f * cb[i][j]));
            walked(mixed, f * (1.0 - f) * days(b.t_ns - a.t_ns))
        })
    }

    /// The 1σ of each corrected component (nT) of the variometer reading `u` with the
    /// temperatures `temperature` at `t_ns`: √(gᵀ·C(t)·g) with g = (u − u_ref, 1, T − T_ref)
    /// and C(t) of [`Track::covariance_at`]. NaN where `u` has a missing component.
    pub fn sigma_at(&self, t_ns: i64, u: &[f64; 3], temperature: &[f64; TEMPERATURES]) -> [f64; 3] {
        let g = regressors(u, &self.reference, temperature, &self.temperature_reference);
        self.covariance_at(t_ns)
            .map(|c| sigma(&c, &g, &self.drift_per_day, 0.0))
    }

    /// The matrix and offsets (`x = M·u + o`) at `t_ns`.
    pub fn transform_at(&self, t_ns: i64) -> ([[f64; 3]; 3], [f64; 3]) {
        let state = self.state_at(t_ns);
        let matrix = state.map(|s| [s[0], s[1], s[2]]);
        let offset = [0, 1, 2].map(|k| {
            state[k][OFFSET] - (0..3).map(|j| state[k][j] * self.reference[j]).sum::<f64>()
        });
        (matrix, offset)
    }

    /// The temperature terms at `t_ns`.
    pub fn temperature_at(&self, t_ns: i64) -> TemperatureTerms {
        let state = self.state_at(t_ns);
        TemperatureTerms {
            coefficient: state.map(|s| [s[KAPPA], s[KAPPA + 1]]),
            reference: self.temperature_reference,
        }
    }
}
