//! The message types. Times are `i64` nanoseconds since the Unix epoch, UTC (`t_ns` fields),
//! the instant the value describes. Field values are in nT unless the name says otherwise.
//! A missing value is NaN (file fill values 99999 and 88888 become NaN at the readers).

use serde::{Deserialize, Serialize};

/// One variometer reading: relative components U, V, W (nT) in the sensor's frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VariometerSample {
    /// Instant of the reading.
    pub t_ns: i64,
    /// Components U, V, W (nT); NaN where missing.
    pub uvw: [f64; 3],
    /// Total field from a scalar magnetometer beside it (nT); NaN when not measured.
    pub f: f64,
    /// Sensor temperature (°C); NaN when not measured.
    pub temperature_c: f64,
    /// Electronics temperature (°C); NaN when not measured.
    pub temperature_electronics_c: f64,
}

/// One or more consecutive samples of one variometer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariometerBatch {
    /// Station (IAGA code).
    pub station: String,
    /// Variometer id.
    pub sensor: String,
    /// Samples in increasing time.
    pub samples: Vec<VariometerSample>,
}

impl VariometerBatch {
    /// The time the batch covers: its samples times their median step (ns); `None` under two
    /// samples.
    pub fn span_ns(&self) -> Option<i64> {
        covered_ns(self.samples.iter().map(|s| s.t_ns))
    }
}

/// The time consecutive instants cover: their count times their median step; `None` under
/// two instants or for instants that do not increase.
fn covered_ns(times: impl Iterator<Item = i64>) -> Option<i64> {
    let times: Vec<i64> = times.collect();
    let mut steps: Vec<i64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    crate::time::median_step_ns(&mut steps)
        .filter(|step| *step > 0)
        .map(|step| step * times.len() as i64)
}

/// An absolute spot value: the full field in the geodetic frame at one instant, from one
/// complete DI set (DIflux or AutoDIF) and a scalar magnetometer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AbsoluteSpot {
    /// Station (IAGA code).
    pub station: String,
    /// Absolute instrument id.
    pub instrument: String,
    /// Pier of the measurement (free text, may be empty).
    pub pier: String,
    /// Instant the spot value describes.
    pub t_ns: i64,
    /// X (north), Y (east), Z (down), nT.
    pub xyz: [f64; 3],
    /// Total field (nT); NaN when not reported.
    pub f: f64,
    /// Declination (degrees); NaN when not reported.
    pub d_deg: f64,
    /// Inclination (degrees); NaN when not reported.
    pub i_deg: f64,
    /// 1-σ uncertainty of X, Y, Z (nT); the fit weighs by 1/σ². `None`: equal weights.
    pub sigma: Option<[f64; 3]>,
    /// The raw variometer U, V, W (nT) the spot was reduced with at its instant (a DI
    /// reading carries them); the calibration pairs with these when present.
    pub variometer: Option<[f64; 3]>,
}

impl AbsoluteSpot {
    /// A spot with X, Y, Z only (no F, D, I, pier or sigma).
    pub fn new(station: &str, instrument: &str, t_ns: i64, xyz: [f64; 3]) -> AbsoluteSpot {
        AbsoluteSpot {
            station: station.to_string(),
            instrument: instrument.to_string(),
            pier: String::new(),
            t_ns,
            xyz,
            f: f64::NAN,
            d_deg: f64::NAN,
            i_deg: f64::NAN,
            sigma: None,
            variometer: None,
        }
    }

    /// Why the spot cannot be a geomagnetic field measurement, if it cannot: |F| (of X, Y, Z,
    /// and F when given) outside [`PLAUSIBLE_F_NT`], D outside −180..360°, I outside ±90°.
    pub fn implausibility(&self) -> Option<String> {
        let magnitude = self.xyz.iter().map(|c| c * c).sum::<f64>().sqrt();
        let range = PLAUSIBLE_F_NT;
        let outside = |f: f64| f.is_finite() && !range.contains(&f);
        if outside(magnitude) {
            return Some(format!(
                "|F| of x, y, z is {magnitude:.1} nT, outside {}–{} nT (values in nT?)",
                range.start(),
                range.end()
            ));
        }
        if outside(self.f) {
            return Some(format!(
                "f is {:.1} nT, outside {}–{} nT (values in nT?)",
                self.f,
                range.start(),
                range.end()
            ));
        }
        if self.d_deg.is_finite() && !(-180.0..=360.0).contains(&self.d_deg) {
            return Some(format!(
                "d is {}°, outside −180–360° (degrees?)",
                self.d_deg
            ));
        }
        if self.i_deg.is_finite() && !(-90.0..=90.0).contains(&self.i_deg) {
            return Some(format!("i is {}°, outside ±90° (degrees?)", self.i_deg));
        }
        None
    }
}

/// The total field a spot may have (nT): the geomagnetic field at the surface lies in about
/// 22 000–67 000 nT.
pub const PLAUSIBLE_F_NT: std::ops::RangeInclusive<f64> = 20_000.0..=70_000.0;

/// Which model a published matrix is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Model {
    /// Nine coefficients and three offsets fitted (paper Eq. 12).
    Full,
    /// Offsets fitted on a fixed matrix (the previous full matrix, or the identity).
    OffsetsOnly,
}

impl Model {
    /// The name used in files: `full` or `offsets-only`.
    pub fn as_str(self) -> &'static str {
        match self {
            Model::Full => "full",
            Model::OffsetsOnly => "offsets-only",
        }
    }
}

/// Why a full matrix was not published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Refusal {
    /// Fewer spots kept after the robust rule than the minimum.
    TooFewSpots {
        /// Usable spots in the window.
        got: u32,
        /// The configured minimum.
        need: u32,
    },
    /// The centred, scaled design is (nearly) rank deficient.
    IllConditioned {
        /// Largest condition number over the three components (infinite if singular).
        condition_number: f64,
        /// The configured limit.
        limit: f64,
    },
    /// The scatter guard: the propagated 1-σ uncertainty of the corrected field at the
    /// window's own variometer values is too large.
    FieldUncertainty {
        /// Largest component uncertainty (nT).
        uncertainty_nt: f64,
        /// The configured limit (nT).
        limit_nt: f64,
    },
    /// The new full fit is determined worse than the full matrix in use, beyond the limit:
    /// the matrix in use stays and only its offsets are refitted.
    Undetermined {
        /// Excursion uncertainty of the new fit per X, Y, Z (nT).
        new: [f64; 3],
        /// Excursion uncertainty of the full matrix in use per X, Y, Z (nT).
        current: [f64; 3],
    },
    /// The fitted matrix is physically implausible for a variometer (the units of the
    /// spots are the usual cause).
    Implausible {
        /// Scale factors of the fitted matrix.
        scale: [f64; 3],
        /// Non-orthogonality angles of the fitted matrix (degrees).
        non_orthogonality_deg: [f64; 3],
    },
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::TooFewSpots { got, need } => {
                write!(f, "too few spots: {got} kept after the robust rule, {need} needed")
            }
            Refusal::IllConditioned {
                condition_number,
                limit,
            } => write!(
                f,
                "degenerate design: condition number {condition_number:.3e} of the centred, scaled regressors exceeds {limit}"
            ),
            Refusal::FieldUncertainty {
                uncertainty_nt,
                limit_nt,
            } => write!(
                f,
                "in-window corrected-field uncertainty {uncertainty_nt:.3} nT (1 sigma, the scatter guard) exceeds {limit_nt} nT"
            ),
            Refusal::Undetermined { new, current } => write!(
                f,
                "undetermined: the new fit's excursion uncertainty [{:.3}, {:.3}, {:.3}] nT exceeds the limit and that of the full matrix in use [{:.3}, {:.3}, {:.3}] nT; the matrix in use is kept and its offsets refitted",
                new[0], new[1], new[2], current[0], current[1], current[2]
            ),
            Refusal::Implausible {
                scale,
                non_orthogonality_deg: n,
            } => write!(
                f,
                "implausible: scale factors [{:.4}, {:.4}, {:.4}] (0.8–1.2 expected), non-orthogonality [{:.3}, {:.3}, {:.3}]° (at most 5° expected), beyond by more than 3 standard errors; are D and I in degrees and X, Y, Z in nT?",
                scale[0], scale[1], scale[2], n[0], n[1], n[2]
            ),
        }
    }
}

/// The matrix factored as `A = Rz(γ)·Ry(β)·Rx(α) · U · diag(scale)`, U unit upper triangular
/// (the QR factorisation with positive diagonal, Q = Rz·Ry·Rx, R = U·diag(scale)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Decomposition {
    /// Scale factors diag(R) applied to U, V, W (dimensionless); the last is negative when the
    /// matrix is a reflection.
    pub scale: [f64; 3],
    /// Rotation about X (degrees).
    pub alpha_deg: f64,
    /// Rotation about Y (degrees).
    pub beta_deg: f64,
    /// Rotation about Z (degrees).
    pub gamma_deg: f64,
    /// Non-orthogonality angles atan(R12/R22), atan(R13/R33), atan(R23/R33) (degrees).
    pub non_orthogonality_deg: [f64; 3],
    /// det(A) < 0: the sensor frame is left-handed.
    pub reflection: bool,
}

/// A fitted calibration: `[x y z]ᵀ = matrix · [u v w]ᵀ + offset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationMatrix {
    /// Station (IAGA code).
    pub station: String,
    /// Variometer id.
    pub sensor: String,
    /// Fit counter of this station/sensor, 1 for the first.
    pub seq: u64,
    /// Time of the spot whose arrival made this fit due.
    pub t_ns: i64,
    /// Which model was fitted.
    pub model: Model,
    /// Span of the spots used: first and last spot time.
    pub window_ns: [i64; 2],
    /// Matrix rows map (u, v, w) to x, y, z (dimensionless).
    pub matrix: [[f64; 3]; 3],
    /// X0, Y0, Z0 (nT).
    pub offset: [f64; 3],
    /// 1-σ standard errors of the matrix coefficients, always the square roots of
    /// `covariance`'s diagonal (an offsets-only matrix: the kept matrix's; NaN on the identity).
    pub std_error_matrix: [[f64; 3]; 3],
    /// 1-σ standard errors of the offsets (nT).
    pub std_error_offset: [f64; 3],
    /// Weighted RMS of the spot residuals per component (nT).
    pub residual_rms: [f64; 3],
    /// Propagated 1-σ uncertainty of the corrected field over the window (nT, RMS).
    pub field_uncertainty: [f64; 3],
    /// Condition number of the centred, scaled design per component.
    pub condition_number: [f64; 3],
    /// Spots that entered the fit.
    pub spots_used: u32,
    /// Times of the spots rejected by the robust rule.
    pub spots_rejected_ns: Vec<i64>,
    /// Times of the spots in the window that had no variometer coverage.
    pub spots_uncovered_ns: Vec<i64>,
    /// Range of the variometer values the window spanned: `[min, max]` per U, V, W (nT).
    pub variometer_range: [[f64; 2]; 3],
    /// Decomposition of `matrix`.
    pub decomposition: Decomposition,
    /// Why the full model was refused (then `model` is `OffsetsOnly`).
    pub refusal: Option<Refusal>,
    /// Covariance per component X, Y, Z of (m1, m2, m3, offset), uncentred: slopes
    /// dimensionless, offset in nT (an offsets-only matrix: the kept matrix's slope covariance
    /// and the refitted offset's; NaN where unknown, as for the identity).
    pub covariance: [[[f64; 4]; 4]; 3],
    /// The field excursion E at which `excursion_uncertainty` is judged (nT).
    pub excursion_nt: f64,
    /// 1-σ uncertainty of the corrected X, Y, Z for an excursion of `excursion_nt` from the
    /// window's mean variometer value along U, V or W, the largest of the three (nT).
    pub excursion_uncertainty: [f64; 3],
    /// While a baseline drift lasts, the offsets follow the fitted drift line:
    /// `offset(t) = offset + offset_rate_nt_per_day · (t − t_ns) / 1 day`; zero otherwise.
    pub offset_rate_nt_per_day: [f64; 3],
    /// The estimator that made it.
    pub estimator: Estimator,
    /// The state estimate's `u_ref` (nT): the variometer value its offsets `b` refer to,
    /// `b = offset + matrix·u_ref`; `None` under the window estimator.
    pub variometer_reference: Option<[f64; 3]>,
    /// Per component X, Y, Z, the covariance of the state estimate's whole state (m1, m2, m3,
    /// b at `variometer_reference`, then the κ of `temperature_terms` in their order), row by
    /// row; empty under the window estimator.
    pub state_covariance: Vec<Vec<Vec<f64>>>,
    /// The state estimate's temperature terms, one per temperature the record carries (sensor
    /// first): `x_k += κ_k·(T − reference_c)`; empty under the window estimator or
    /// `--temperature off`.
    pub temperature_terms: Vec<TemperatureTerm>,
}

/// Which variometer temperature a term is of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Temperature {
    /// The sensor's (`VariometerSample::temperature_c`).
    Sensor,
    /// The electronics' (`VariometerSample::temperature_electronics_c`).
    Electronics,
}

impl Temperature {
    /// Both, in state order.
    pub const ALL: [Temperature; 2] = [Temperature::Sensor, Temperature::Electronics];

    /// The name calibration.json and the CSV files use.
    pub fn name(self) -> &'static str {
        match self {
            Temperature::Sensor => "sensor",
            Temperature::Electronics => "electronics",
        }
    }

    /// Its index in a `[sensor, electronics]` pair.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// One temperature term of a calibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TemperatureTerm {
    /// Of which temperature.
    pub temperature: Temperature,
    /// `T_ref` (°C): the temperature at which the term is 0.
    pub reference_c: f64,
    /// κ per X, Y, Z (nT/°C).
    pub coefficient_nt_per_c: [f64; 3],
    /// 1-σ standard errors of κ (nT/°C).
    pub std_error_nt_per_c: [f64; 3],
}

impl CalibrationMatrix {
    /// The offsets at `t_ns` (the drift line of `offset_rate_nt_per_day` from `t_ns`).
    pub fn offset_at(&self, t_ns: i64) -> [f64; 3] {
        if self.offset_rate_nt_per_day == [0.0; 3] {
            return self.offset;
        }
        let days = (t_ns - self.t_ns) as f64 / crate::time::NANOS_PER_DAY as f64;
        [0, 1, 2].map(|c| self.offset[c] + self.offset_rate_nt_per_day[c] * days)
    }

    /// The largest excursion uncertainty over X, Y, Z (nT; NaN when unknown).
    pub fn worst_excursion_uncertainty(&self) -> f64 {
        let [x, y, z] = self.excursion_uncertainty;
        if [x, y, z].iter().any(|u| u.is_nan()) {
            f64::NAN
        } else {
            x.max(y).max(z)
        }
    }
}

/// What became of a spot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BaselineStatus {
    /// Entered the fit.
    Used,
    /// Rejected by the robust rule.
    Rejected,
    /// No variometer value at its instant.
    Uncovered,
    /// Arrived after it was due; not used.
    Late,
}

impl BaselineStatus {
    /// The name used in files: `used`, `rejected`, `uncovered`, `late`.
    pub fn as_str(self) -> &'static str {
        match self {
            BaselineStatus::Used => "used",
            BaselineStatus::Rejected => "rejected",
            BaselineStatus::Uncovered => "uncovered",
            BaselineStatus::Late => "late",
        }
    }
}

/// The baseline of one spot (paper Eq. 2), before and after calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselinePoint {
    /// Station (IAGA code).
    pub station: String,
    /// Variometer id.
    pub sensor: String,
    /// Time of the spot.
    pub t_ns: i64,
    /// What became of the spot.
    pub status: BaselineStatus,
    /// spot − v (nT); NaN when uncovered.
    pub before: [f64; 3],
    /// spot − matrix·v (nT), with the matrix `matrix_seq`; NaN when uncovered.
    pub after: [f64; 3],
    /// The matrix used for `after` (0: none yet, identity used).
    pub matrix_seq: u64,
    /// The out-of-sample check: spot − (M·v + o) with the matrix in use *before* this spot
    /// entered a fit (nT); NaN before the first matrix or when uncovered.
    pub innovation: [f64; 3],
    /// Why an uncovered spot had no variometer value (`None` otherwise).
    pub uncovered_reason: Option<UncoveredReason>,
    /// Why a rejected spot was rejected (`None` otherwise).
    pub rejected_reason: Option<RejectedReason>,
    /// The variometer's sensor and electronics temperatures at the spot (°C); NaN where the
    /// record has none within `--temperature-gap`.
    pub temperature: [f64; 2],
}

/// Why a spot was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RejectedReason {
    /// By the robust rule (the window's fit, or the state estimate's start-up).
    Robust,
    /// By the state estimate's gate: its standardised innovation exceeded `--gate`.
    Outlier,
}

impl RejectedReason {
    /// The name used in files: `robust`, `outlier`.
    pub fn as_str(self) -> &'static str {
        match self {
            RejectedReason::Robust => "robust",
            RejectedReason::Outlier => "outlier",
        }
    }
}

/// How the calibration is estimated through time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Estimator {
    /// The paper's method: a least-squares fit over a sliding window, refitted at every spot.
    #[default]
    Window,
    /// One recursive state-space estimate: a Kalman filter in real time, a smoother over
    /// files.
    State,
}

impl Estimator {
    /// The name used on the command line and in files: `window`, `state`.
    pub fn as_str(self) -> &'static str {
        match self {
            Estimator::Window => "window",
            Estimator::State => "state",
        }
    }
}

impl std::str::FromStr for Estimator {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        match text {
            "window" => Ok(Estimator::Window),
            "state" => Ok(Estimator::State),
            _ => Err(format!("expected window or state, got {text:?}")),
        }
    }
}

/// Why a spot had no variometer value at its instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum UncoveredReason {
    /// The samples around the instant are further apart than the gap tolerance.
    Gap,
    /// The samples around the instant are missing (NaN) and cannot be bridged.
    Missing,
    /// The instant lies outside the variometer record.
    Outside,
    /// The variometer value at the instant is a spike against its neighbourhood.
    Spike,
}

impl UncoveredReason {
    /// The name used in files: `gap`, `missing`, `outside`, `spike`.
    pub fn as_str(self) -> &'static str {
        match self {
            UncoveredReason::Gap => "gap",
            UncoveredReason::Missing => "missing",
            UncoveredReason::Outside => "outside",
            UncoveredReason::Spike => "spike",
        }
    }
}

/// Detection verdict for one baseline component (paper §2), at INTERMAGNET's tolerances
/// (0.25 % on a scale slope, 2 mrad on an orientation slope; `geomag_calibration::detection`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Verdict {
    /// Every slope within its tolerance by 2 standard errors.
    Ok,
    /// The slope on the component's own axis beyond 4 SE and beyond the tolerance: a scale
    /// error.
    Scale,
    /// A slope on another axis beyond 4 SE and beyond the tolerance: an orientation error.
    Orientation,
    /// Neither: the field varied too little to tell.
    Undetermined,
}

impl Verdict {
    /// The name used in files: `ok`, `scale`, `orientation`, `undetermined`.
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Ok => "ok",
            Verdict::Scale => "scale",
            Verdict::Orientation => "orientation",
            Verdict::Undetermined => "undetermined",
        }
    }
}

/// Regression of one baseline component on the three variometer components.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ComponentDetection {
    /// Slopes on U, V, W (nT per nT).
    pub slopes: [f64; 3],
    /// 1-σ standard errors of the slopes.
    pub std_errors: [f64; 3],
    /// Pearson correlation of the baseline with U, V, W.
    pub correlations: [f64; 3],
    /// What the slopes say.
    pub verdict: Verdict,
}

/// Detection of scale and orientation errors over the window (paper §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Diagnostic {
    /// Station (IAGA code).
    pub station: String,
    /// Variometer id.
    pub sensor: String,
    /// Time of the spot that made the fit due.
    pub t_ns: i64,
    /// The matrix fitted at the same time.
    pub matrix_seq: u64,
    /// Baselines before calibration, per X, Y, Z.
    pub before: [ComponentDetection; 3],
    /// Baselines after calibration with the matrix `matrix_seq`, per X, Y, Z (in-sample:
    /// flat by construction when the matrix was fitted on the same spots).
    pub after: [ComponentDetection; 3],
    /// The out-of-sample detection: the same regression on the innovations of the last 48
    /// spots used (each against the matrix in use before it), per X, Y, Z; `None` until
    /// enough innovations exist.
    pub innovations: Option<[ComponentDetection; 3]>,
}

/// One corrected sample in the geodetic frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrectedSample {
    /// Instant of the variometer reading.
    pub t_ns: i64,
    /// X, Y, Z (nT); NaN where an input component was missing.
    pub xyz: [f64; 3],
    /// Input F plus the pier correction (nT); NaN when the input has none.
    pub f: f64,
    /// A variometer value lay outside the range the matrix's window spanned.
    pub extrapolated: bool,
}

/// The corrected field of one variometer batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorrectedBatch {
    /// Station (IAGA code).
    pub station: String,
    /// Variometer id.
    pub sensor: String,
    /// The matrix applied.
    pub matrix_seq: u64,
    /// The matrix is older than the configured age.
    pub stale: bool,
    /// Per X, Y, Z, the largest 1σ of the batch's corrected samples (nT): the uncertainty of the
    /// estimate in use at each sample (docs/reference.md, `uncertainty/`); NaN where unknown (the
    /// minute topic's, a matrix without a covariance).
    pub sigma_nt: [f64; 3],
    /// Samples in increasing time.
    pub samples: Vec<CorrectedSample>,
}

impl CorrectedBatch {
    /// The time the batch covers: its samples times their median step (ns); `None` under two
    /// samples.
    pub fn span_ns(&self) -> Option<i64> {
        covered_ns(self.samples.iter().map(|s| s.t_ns))
    }
}

/// What an alert is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AlertKind {
    /// Samples lost and not recoverable.
    Gap,
    /// A step in the baseline.
    Jump,
    /// A slow baseline drift.
    Drift,
    /// A scale error appearing.
    Scale,
    /// An orientation error appearing.
    Orientation,
    /// Spot residuals out of tolerance.
    Residuals,
    /// A stream fell silent.
    Silent,
    /// Data arrived too late to be used.
    Late,
    /// A calibration node yielded a station to another, or took one over (scale-out).
    Claim,
    /// A record at a cadence the node cannot filter into one-minute values.
    Cadence,
}

impl AlertKind {
    /// The name alerts are known by (docs/guide.md, "Automatic control"): `gap`, `jump`, `drift`, `scale`, `orientation`,
    /// `residuals`, `silent`, `late`, `claim`, `cadence`.
    pub fn as_str(self) -> &'static str {
        match self {
            AlertKind::Gap => "gap",
            AlertKind::Jump => "jump",
            AlertKind::Drift => "drift",
            AlertKind::Scale => "scale",
            AlertKind::Orientation => "orientation",
            AlertKind::Residuals => "residuals",
            AlertKind::Silent => "silent",
            AlertKind::Late => "late",
            AlertKind::Claim => "claim",
            AlertKind::Cadence => "cadence",
        }
    }
}

/// How urgent an alert is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Severity {
    /// For the record.
    Info,
    /// Look at it soon.
    Warning,
    /// Data are wrong until someone acts.
    Critical,
}

/// Anything an operator must hear about.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alert {
    /// Station (IAGA code).
    pub station: String,
    /// Variometer id, when the alert concerns one.
    pub sensor: Option<String>,
    /// Node that raised it, for alerts outside the calibration (`recorder`, …).
    pub node: Option<String>,
    /// Key expression of the stream concerned, if any.
    pub stream: Option<String>,
    /// Instant (data time) at which it was raised.
    pub t_ns: i64,
    /// What it is about.
    pub kind: AlertKind,
    /// How urgent.
    pub severity: Severity,
    /// Its size, in the unit of its kind (nT for jumps and residuals, samples for gaps, …).
    pub size: f64,
    /// The span concerned, `[start, end)`.
    pub span_ns: Option<[i64; 2]>,
    /// Confidence, 0–1.
    pub confidence: f64,
    /// This alert ends an earlier one of the same kind.
    pub cleared: bool,
    /// A sentence for the operator.
    pub text: String,
}

/// What an operator did to a variometer, as far as its calibration is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum EventKind {
    /// The offsets step (a board reset, a cable, a moved magnet): `jump`.
    Jump,
    /// The sensor was re-levelled or re-oriented: its orientation and offsets may change:
    /// `relevel`.
    Relevel,
    /// A part was replaced (sensor, electronics): everything may change: `replace`.
    Replace,
}

impl EventKind {
    /// Every kind, in order.
    pub const ALL: [EventKind; 3] = [EventKind::Jump, EventKind::Relevel, EventKind::Replace];

    /// The kind's name (`jump`, `relevel`, `replace`): the events file's and the command
    /// line's.
    pub fn as_str(self) -> &'static str {
        match self {
            EventKind::Jump => "jump",
            EventKind::Relevel => "relevel",
            EventKind::Replace => "replace",
        }
    }
}

impl std::fmt::Display for EventKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for EventKind {
    type Err = String;
    /// `jump`, `relevel` or `replace` (any case).
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let text = text.trim();
        EventKind::ALL
            .into_iter()
            .find(|k| k.as_str().eq_ignore_ascii_case(text))
            .ok_or_else(|| {
                format!("unknown event kind {text:?} (expected jump, relevel or replace)")
            })
    }
}

/// The components an event concerns, X, Y, Z: `x`, `y`, `z` in any combination (`xz`), or
/// `all`; empty is all.
///
/// # Errors
/// A sentence naming the text when it is none of these.
pub fn parse_components(text: &str) -> Result<[bool; 3], String> {
    let text = text.trim();
    if text.is_empty() || text.eq_ignore_ascii_case("all") {
        return Ok([true; 3]);
    }
    let mut components = [false; 3];
    for c in text.chars() {
        let k = match c.to_ascii_lowercase() {
            'x' => 0,
            'y' => 1,
            'z' => 2,
            _ => {
                return Err(format!(
                    "bad components {text:?} (expected x, y, z in any combination, or all)"
                ))
            }
        };
        if std::mem::replace(&mut components[k], true) {
            return Err(format!("bad components {text:?} ({c} twice)"));
        }
    }
    Ok(components)
}

/// The components as written: `xyz` for all three, else the letters in order (`xz`).
pub fn components_name(components: &[bool; 3]) -> String {
    ["x", "y", "z"]
        .iter()
        .zip(components)
        .filter(|(_, on)| **on)
        .map(|(name, _)| *name)
        .collect()
}

/// Maintenance an operator announces for one variometer: what changed, when, and for which
/// components. The calibration re-opens the states the kind concerns at its instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorEvent {
    /// Station (IAGA code).
    pub station: String,
    /// Variometer id.
    pub sensor: String,
    /// Instant of the change (data time).
    pub t_ns: i64,
    /// What changed.
    pub kind: EventKind,
    /// The components concerned, X, Y, Z.
    pub components: [bool; 3],
    /// The operator's words (free text, may be empty).
    pub note: String,
}
