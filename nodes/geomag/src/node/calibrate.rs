//! The calibration node's shell: subscribe, decode, hand to the state machine, publish.
//!
//! With a state directory, the node writes its state there (at most once a second, and when
//! it stops) and starts from it: a restarted node continues its window, its monitor and its
//! matrix `seq`, and skips what the publishers' caches deliver again.

pub mod claims;
pub mod partition;
mod watch;

use super::support::gaps::GapTracker;
use super::{log_refused, period, signal, Ready, STATUS_EVERY};
use crate::flag::{InstrumentLateness, Period, Span};
use anyhow::{bail, Context, Result};
use claims::{Claims, Role};
use clap::Args;
use geomag_bus::{BusArgs, Inbox, Overflow, Publishers, Received, Retention};
use geomag_calibration::state_space::StateSettings;
use geomag_calibration::{
    Calibrator, CalibratorSettings, FitSettings, MonitorSettings, Output, RobustRule, Stats, Window,
};
use geomag_messages::keys::{absolutes_of, events_of, variometers_of};
use geomag_messages::{
    codec, AbsoluteSpot, Alert, AlertKind, BaselinePoint, BaselineStatus, CalibrationMatrix,
    CorrectedBatch, Diagnostic, Estimator, Message, Model, OperatorEvent, Topic, VariometerBatch,
};
use partition::Partition;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::SystemTime;
use watch::SilenceWatch;

/// Flags of `geomag calibrate`.
#[derive(Debug, Clone, Args)]
pub struct CalibrateFlags {
    /// Stations served: a key chunk pattern (`*`, `DOU`), or several separated by commas
    /// (`DOU,MAB,BEL`): the node's share of a deployment's stations.
    #[arg(long, default_value = "*")]
    pub stations: String,
    /// Fit window: a duration (4d, 36h) or `all`.
    #[arg(long, default_value = "4d", value_name = "DURATION|all")]
    pub window: Window,
    /// How late a spot may arrive, in variometer time.
    #[arg(long, default_value = "15m", value_name = "DURATION")]
    pub lateness: Span,
    /// Matrices older than this mark the corrected field stale.
    #[arg(long, default_value = "1d", value_name = "DURATION")]
    pub stale_after: Span,
    /// The fit's rules.
    #[command(flatten)]
    pub fit: FitFlags,
    /// What a full input queue does: block (back-pressure) or drop (counted).
    #[arg(long, default_value = "drop")]
    pub overflow: Overflow,
    /// A variometer stream without data this long on the wall clock raises a `silent` alert
    /// (`off` disables the watch).
    #[arg(long, default_value = "2m", value_name = "DURATION|off")]
    pub variometer_silent_after: Period,
    /// Period of the one-line status log (`30s`, `5m`; `off` for none).
    #[arg(long, default_value = STATUS_EVERY, value_name = "DURATION|off")]
    pub status_every: Period,
    /// Persist the node's state in DIR and start from it: a restarted node continues its
    /// window, monitor and matrix `seq` (default: a fresh node, nothing persisted).
    #[arg(long, value_name = "DIR")]
    pub state: Option<PathBuf>,
    /// This node's id among the calibration nodes of a deployment: of two nodes claiming one
    /// station, the lower id keeps it, and of the standbys the lowest takes a station over
    /// (default: the zenoh session id).
    #[arg(long, value_name = "ID")]
    pub node_id: Option<String>,
    /// Stand by: compute every station's outputs without publishing them, and take a
    /// station over when its primary's token goes, publishing from the first output the
    /// primary did not publish. Without a `--state` of its own, it starts from a running
    /// node's state.
    #[arg(long)]
    pub standby: bool,
    /// The bus.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The fit's rules, shared by `calibrate` and `run`.
#[derive(Debug, Clone, Args)]
pub struct FitFlags {
    /// Robust rule: none, huber, tukey or iqr.
    #[arg(long, default_value = "tukey")]
    pub robust: RobustRule,
    /// Fewest spots for a full matrix.
    #[arg(long, default_value_t = 24)]
    pub min_spots: usize,
    /// Largest 1-σ corrected-field uncertainty at the window's own variometer values for a
    /// full matrix (nT): the scatter guard.
    #[arg(long, default_value_t = 0.5, value_name = "NT")]
    pub max_field_uncertainty: f64,
    /// Field excursion from the window's mean at which a matrix's determinacy is judged (nT).
    #[arg(long, default_value_t = 100.0, value_name = "NT")]
    pub excursion: f64,
    /// A new full fit whose 1-σ uncertainty at the excursion exceeds this, and that of the
    /// full matrix in use, does not replace it (nT).
    #[arg(long, default_value_t = 1.0, value_name = "NT")]
    pub max_excursion_uncertainty: f64,
    /// Largest condition number of the centred, scaled design.
    #[arg(long, default_value_t = 1000.0)]
    pub max_condition: f64,
    /// Added to F in the corrected field (nT): the scalar magnetometer's F reduced to the
    /// absolute pier. `run`: also replaces the DI reading files' own values (default: the
    /// readings' value); `calibrate`: default 0 (the node does not see the reading files).
    #[arg(long, value_name = "NT", allow_hyphen_values = true)]
    pub pier_correction: Option<f64>,
    /// Smallest baseline step alerted as a jump (nT).
    #[arg(long, default_value_t = 2.0, value_name = "NT")]
    pub jump_threshold: f64,
    /// Spots after a jump that confirm it.
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub jump_spots: usize,
    /// Smallest baseline drift alerted (nT/day).
    #[arg(long, default_value_t = 10.0, value_name = "NT_PER_DAY")]
    pub drift_threshold: f64,
    /// Spot residuals beyond this are out of tolerance (nT).
    #[arg(long, default_value_t = 2.5, value_name = "NT")]
    pub residual_tolerance: f64,
    /// The absolute stream is silent when the variometer runs this far past the newest spot.
    #[arg(long, default_value = "3h", value_name = "DURATION")]
    pub absolute_silent_after: Span,
    /// A hole in the variometer record longer than this (missing samples, fill values or a
    /// forward clock jump) raises a `gap` alert.
    #[arg(long, default_value = "60s", value_name = "DURATION")]
    pub gap_alert: Span,
    /// An instrument whose spots may arrive this late (readings typed in days later), fitted
    /// when the variometer passes their time plus it; repeatable. Such spots are paired with
    /// the variometer values they carry (DI readings reduced with the station variometer).
    /// `event=DURATION` is the operator events' lateness (default: the longest of all).
    #[arg(long, value_name = "INSTRUMENT=DURATION")]
    pub lateness_for: Vec<InstrumentLateness>,
    /// How the calibration is estimated through time: `window` (the paper's method: a fit of
    /// the window's spots at every spot) or `state` (one recursive estimate: a Kalman filter
    /// with a prior and random walks; `run` applies its smoother).
    #[arg(long, default_value = "window", value_name = "window|state")]
    pub estimator: Estimator,
    /// State estimate: the prior matrix from a calibration.json (its `matrix`, and its
    /// `variometer_reference` as u_ref and `temperature_reference_c` as T_ref when it has
    /// them); default the identity.
    #[arg(long, value_name = "FILE")]
    pub prior: Option<PathBuf>,
    /// State estimate: the prior's SD per matrix coefficient (dimensionless; `inf`: diffuse).
    #[arg(long, default_value_t = 0.5, value_name = "SD")]
    pub prior_sd: f64,
    /// State estimate: the offsets' random walk (nT/√day; INTERMAGNET's 5 nT/year is 0.25).
    #[arg(long, default_value_t = 0.25, value_name = "NT_PER_SQRT_DAY")]
    pub offset_drift: f64,
    /// State estimate: each matrix coefficient's random walk (1/√day).
    #[arg(long, default_value_t = 2e-5, value_name = "PER_SQRT_DAY")]
    pub matrix_drift: f64,
    /// State estimate: a spot whose standardised innovation exceeds this in any component is
    /// rejected as an outlier (σ, widened for Student's t while σ̂ rests on few spots).
    #[arg(long, default_value_t = 4.0, value_name = "SIGMA")]
    pub gate: f64,
    /// State estimate: a coefficient per temperature the record carries (sensor, electronics;
    /// nT/°C), `on` or `off`.
    #[arg(long, default_value = "on", value_name = "on|off", value_parser = ["on", "off"])]
    pub temperature: String,
    /// State estimate: each temperature coefficient's random walk (nT/°C per √day).
    #[arg(long, default_value_t = 0.01, value_name = "NT_PER_C_PER_SQRT_DAY")]
    pub temperature_drift: f64,
    /// A temperature further than this from a spot, or older than this at a sample, counts as
    /// missing there (a temperature every minute is normal).
    #[arg(long, default_value = "5m", value_name = "DURATION")]
    pub temperature_gap: Span,
}

impl Default for FitFlags {
    /// The flags' own defaults.
    fn default() -> Self {
        crate::flag::defaults()
    }
}

impl TryFrom<&FitFlags> for CalibratorSettings {
    type Error = anyhow::Error;
    /// The calibrator with these rules; window, lateness and staleness at the core's defaults.
    fn try_from(flags: &FitFlags) -> Result<Self> {
        let fit = FitSettings::new()
            .with_min_spots(flags.min_spots)?
            .with_max_field_uncertainty_nt(flags.max_field_uncertainty)?
            .with_max_condition(flags.max_condition)?
            .with_excursion_nt(flags.excursion)?
            .with_max_excursion_uncertainty_nt(flags.max_excursion_uncertainty)?
            .with_robust(flags.robust);
        if flags.pier_correction.is_some_and(|p| !p.is_finite()) {
            bail!("--pier-correction must be a finite number of nT");
        }
        let positive = |value: f64, flag: &str| {
            if value.is_finite() && value > 0.0 {
                Ok(value)
            } else {
                Err(anyhow::anyhow!(
                    "{flag} must be a positive number, got {value}"
                ))
            }
        };
        if flags.jump_spots < 2 {
            bail!("--jump-spots must be at least 2 (one spot cannot tell a jump from a blunder)");
        }
        if flags.gap_alert.ns() == 0 {
            bail!("--gap-alert must be a positive duration");
        }
        let monitor = MonitorSettings {
            jump_threshold_nt: positive(flags.jump_threshold, "--jump-threshold")?,
            jump_spots: flags.jump_spots,
            drift_threshold_nt_per_day: positive(flags.drift_threshold, "--drift-threshold")?,
            residual_tolerance_nt: positive(flags.residual_tolerance, "--residual-tolerance")?,
            silent_after_ns: flags.absolute_silent_after.ns(),
            ..MonitorSettings::default()
        };
        let mut lateness_for = std::collections::BTreeMap::new();
        for l in &flags.lateness_for {
            if lateness_for
                .insert(l.instrument.clone(), l.lateness.ns())
                .is_some()
            {
                bail!("--lateness-for names {} twice", l.instrument);
            }
        }
        let state = state_settings(flags)?;
        Ok(CalibratorSettings {
            fit,
            f_pier_correction_nt: flags.pier_correction.unwrap_or(0.0),
            monitor,
            estimator: flags.estimator,
            state,
            gap_alert_ns: flags.gap_alert.ns(),
            temperature_gap_ns: flags.temperature_gap.ns(),
            lateness_for,
            ..CalibratorSettings::default()
        })
    }
}

/// The state estimate's settings from the flags (the prior read from its file).
fn state_settings(flags: &FitFlags) -> Result<StateSettings> {
    let non_negative = |value: f64, flag: &str| {
        if value.is_finite() && value >= 0.0 {
            Ok(value)
        } else {
            Err(anyhow::anyhow!(
                "{flag} must be a finite number ≥ 0, got {value}"
            ))
        }
    };
    if flags.prior_sd.is_nan() || flags.prior_sd <= 0.0 {
        bail!(
            "--prior-sd must be positive (inf for a diffuse prior), got {}",
            flags.prior_sd
        );
    }
    if flags.gate.is_nan() || flags.gate <= 0.0 {
        bail!(
            "--gate must be a positive number of σ (inf: off), got {}",
            flags.gate
        );
    }
    let (prior_matrix, prior_reference, prior_temperature_reference) = match &flags.prior {
        Some(path) => {
            let prior = crate::outputs::calibration_json::read_file(path).context("--prior")?;
            (
                prior.matrix,
                prior.variometer_reference,
                prior.temperature.reference,
            )
        }
        None => (geomag_calibration::IDENTITY, None, [None; 2]),
    };
    Ok(StateSettings {
        prior_matrix,
        prior_reference,
        prior_sd: flags.prior_sd,
        offset_drift_nt_per_sqrt_day: non_negative(flags.offset_drift, "--offset-drift")?,
        matrix_drift_per_sqrt_day: non_negative(flags.matrix_drift, "--matrix-drift")?,
        gate_sigma: flags.gate,
        robust: flags.robust,
        temperature: flags.temperature == "on",
        prior_temperature_reference,
        temperature_drift_nt_per_c_per_sqrt_day: non_negative(
            flags.temperature_drift,
            "--temperature-drift",
        )?,
        ..StateSettings::default()
    })
}

impl TryFrom<&CalibrateFlags> for CalibrateConfig {
    type Error = anyhow::Error;
    fn try_from(flags: &CalibrateFlags) -> Result<Self> {
        for pattern in flags.stations.split(',') {
            geomag_messages::keys::validate_id("station pattern", &pattern.replace('*', "x"))
                .context("--stations")?;
        }
        if let Some(id) = &flags.node_id {
            geomag_messages::keys::validate_id("node id", id).context("--node-id")?;
        }
        Ok(CalibrateConfig {
            stations: flags.stations.clone(),
            calibrator: CalibratorSettings {
                window: flags.window,
                lateness_ns: flags.lateness.ns(),
                stale_after_ns: flags.stale_after.ns(),
                ..CalibratorSettings::try_from(&flags.fit)?
            },
            overflow: flags.overflow,
            variometer_silent_after: flags.variometer_silent_after.0,
            status_every: flags.status_every.0,
            retention: flags.bus.retention(),
            state_dir: flags.state.clone(),
            node_id: flags.node_id.clone(),
            standby: flags.standby,
            claim_wait: if flags.bus.is_embedded() {
                std::time::Duration::ZERO
            } else {
                CLAIM_WAIT
            },
            ..CalibrateConfig::default()
        })
    }
}

/// Settings of the node's shell.
#[derive(Debug, Clone)]
pub struct CalibrateConfig {
    /// Station patterns served, separated by commas (key chunks: `*`, `DOU`, …).
    pub stations: String,
    /// The state machine's settings.
    pub calibrator: CalibratorSettings,
    /// Capacity of the input queue (samples).
    pub queue: usize,
    /// What a full input queue does.
    pub overflow: Overflow,
    /// A variometer stream without a batch for this long (wall clock) raises a `silent`
    /// alert; `None` turns the watch off.
    pub variometer_silent_after: Option<std::time::Duration>,
    /// Period of the one-line status log (none: no status line).
    pub status_every: Option<std::time::Duration>,
    /// What the node's publishers keep for subscribers that recover.
    pub retention: Retention,
    /// Where the node persists its state (none: a fresh node, nothing persisted).
    pub state_dir: Option<PathBuf>,
    /// The node's id among calibration nodes (none: the zenoh session id).
    pub node_id: Option<String>,
    /// Stands by for every station (`--standby`).
    pub standby: bool,
    /// How long a new claim keeps its outputs (default [`CLAIM_WAIT`]); zero on the embedded
    /// bus, where no other calibration node can exist.
    pub claim_wait: std::time::Duration,
}

/// The state file in a state directory.
pub const STATE_FILE: &str = "calibrate.state";
/// The state is written at most this often while inputs arrive.
pub const STATE_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// The node's state machine: restored from `state_dir` when a state is there, else fresh.
///
/// # Errors
/// The state cannot be read, is damaged, or was written with other settings.
pub fn load_state(config: &CalibrateConfig) -> Result<Calibrator> {
    let Some(dir) = &config.state_dir else {
        return Ok(Calibrator::new(config.calibrator.clone()));
    };
    let path = dir.join(STATE_FILE);
    match std::fs::read(&path) {
        Ok(bytes) => {
            let node = Calibrator::restore(config.calibrator.clone(), &bytes)
                .with_context(|| format!("{}", path.display()))?;
            tracing::info!(state = %path.display(), stats = ?node.stats(), "calibration node restored");
            Ok(node)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            tracing::info!(state = %path.display(), "no state yet: a fresh node");
            Ok(Calibrator::new(config.calibrator.clone()))
        }
        Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
    }
}

/// Writes the state beside its final name, then renames it: a kill leaves the old state or
/// the new one, never half of one.
///
/// # Errors
/// The file cannot be written.
pub fn save_state(dir: &Path, node: &Calibrator) -> Result<()> {
    let path = dir.join(STATE_FILE);
    let partial = dir.join(format!("{STATE_FILE}.partial"));
    std::fs::write(&partial, node.save_state())
        .with_context(|| format!("cannot write {}", partial.display()))?;
    std::fs::rename(&partial, &path)
        .with_context(|| format!("cannot rename {} to {}", partial.display(), path.display()))
}

impl Default for CalibrateConfig {
    fn default() -> Self {
        CalibrateConfig {
            stations: "*".to_string(),
            calibrator: CalibratorSettings::default(),
            queue: 1024,
            overflow: Overflow::Block,
            variometer_silent_after: Some(std::time::Duration::from_secs(120)),
            status_every: None,
            retention: Retention::default(),
            state_dir: None,
            node_id: None,
            standby: false,
            claim_wait: CLAIM_WAIT,
        }
    }
}

/// Saves the state in its directory at most once per [`STATE_EVERY`] while inputs arrive.
struct StateSaver {
    dir: PathBuf,
    last_saved: std::time::Instant,
    /// Inputs were taken since the last save.
    unsaved: bool,
}

impl StateSaver {
    fn new(dir: PathBuf) -> StateSaver {
        StateSaver {
            dir,
            last_saved: std::time::Instant::now(),
            unsaved: false,
        }
    }

    /// An input was taken: saves if the last save is [`STATE_EVERY`] old.
    fn changed(&mut self, node: &Calibrator) -> Result<()> {
        self.unsaved = true;
        if self.last_saved.elapsed() >= STATE_EVERY {
            self.save_if_unsaved(node)?;
        }
        Ok(())
    }

    fn save_if_unsaved(&mut self, node: &Calibrator) -> Result<()> {
        if self.unsaved {
            save_state(&self.dir, node)?;
            self.last_saved = std::time::Instant::now();
            self.unsaved = false;
        }
        Ok(())
    }
}

/// What the node did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Report {
    /// The state machine's counters.
    pub stats: Stats,
    /// Payloads that did not decode, or whose ids did not match their key.
    pub bad_payloads: u64,
    /// Samples dropped by a full queue (`drop` policy).
    pub dropped: u64,
}

struct Outputs {
    matrices: Publishers<CalibrationMatrix>,
    baselines: Publishers<BaselinePoint>,
    diagnostics: Publishers<Diagnostic>,
    corrected: Publishers<CorrectedBatch>,
    minutes: Publishers<CorrectedBatch>,
    alerts: Publishers<Alert>,
    /// Spots paired with the variometer (baselines published as used or rejected).
    paired: u64,
    /// Gap alerts published.
    gaps: u64,
    /// The sensors whose newest full matrix is outside the plausible range by less than
    /// 3 SE (warned once on entering, logged on leaving).
    doubtful: std::collections::BTreeSet<(String, String)>,
}

impl Outputs {
    fn new(session: &zenoh::Session, retention: Retention) -> Outputs {
        Outputs {
            matrices: Publishers::new(session, retention).with_period(period::per_spot),
            baselines: Publishers::new(session, retention).with_period(period::per_spot),
            diagnostics: Publishers::new(session, retention).with_period(period::per_spot),
            corrected: Publishers::new(session, retention).with_period(period::corrected),
            minutes: Publishers::new(session, retention).with_period(period::minute),
            // Alerts are rare: a span keeps the last few.
            alerts: Publishers::new(session, retention),
            paired: 0,
            gaps: 0,
            doubtful: std::collections::BTreeSet::new(),
        }
    }

    async fn publish(&mut self, outputs: &mut Vec<Output>) -> Result<()> {
        for output in outputs.drain(..) {
            match output {
                Output::Matrix(m) => {
                    tracing::debug!(station = %m.station, sensor = %m.sensor, seq = m.seq, model = m.model.as_str(), spots = m.spots_used, "matrix");
                    if m.model == Model::Full {
                        self.judge_plausibility(&m);
                    }
                    self.matrices.put(&m).await?
                }
                Output::Baseline(b) => {
                    if matches!(b.status, BaselineStatus::Used | BaselineStatus::Rejected) {
                        self.paired += 1;
                    }
                    self.baselines.put(&b).await?
                }
                Output::Diagnostic(d) => self.diagnostics.put(&d).await?,
                Output::Corrected(c) => self.corrected.put(&c).await?,
                Output::Minute(ref m) => self.minutes.put_on(output.topic().key(), m).await?,
                Output::Alert(a) => {
                    if a.kind == AlertKind::Gap {
                        self.gaps += 1;
                    }
                    tracing::warn!(station = %a.station, kind = ?a.kind, "{}", a.text);
                    self.alerts.put(&a).await?
                }
            }
        }
        Ok(())
    }
}

impl Outputs {
    /// Warns when a published full matrix leaves the plausible range within 3 SE (poorly
    /// determined), once per episode.
    fn judge_plausibility(&mut self, m: &CalibrationMatrix) {
        let key = (m.station.clone(), m.sensor.clone());
        match geomag_calibration::plausibility(&m.matrix, &m.covariance) {
            geomag_calibration::Plausibility::Doubtful(doubts) => {
                if self.doubtful.insert(key) {
                    let what: Vec<String> = doubts.iter().map(ToString::to_string).collect();
                    tracing::warn!(station = %m.station, sensor = %m.sensor, seq = m.seq, "matrix outside the plausible range of a variometer by less than 3 standard errors (poorly determined, not implausible): {}", what.join("; "));
                }
            }
            _ => {
                if self.doubtful.remove(&key) {
                    tracing::info!(station = %m.station, sensor = %m.sensor, seq = m.seq, "matrix back inside the plausible range");
                }
            }
        }
    }
}

/// Hands a received sample to the state machine; one that is refused is counted and logged.
fn take(
    node: &mut Calibrator,
    watch: &mut Option<SilenceWatch>,
    gaps: &mut GapTracker,
    received: &Received,
    out: &mut Vec<Output>,
    report: &mut Report,
) {
    if let Err(reason) = handle(node, watch, gaps, received, out) {
        report.bad_payloads += 1;
        log_refused(report.bad_payloads, &received.key, &reason);
    }
}

/// How long a new claim keeps its outputs before publishing them: long enough for a claim of
/// a lower node id made at the same moment to reach this node through the router.
pub const CLAIM_WAIT: std::time::Duration = std::time::Duration::from_secs(1);

/// Sleeps until the oldest claim waiting is due.
async fn sleep_until_first(claiming: &std::collections::VecDeque<(tokio::time::Instant, String)>) {
    match claiming.front() {
        Some((due, _)) => tokio::time::sleep_until(*due).await,
        None => std::future::pending().await,
    }
}

/// How long a standby waits for a running node's state.
const CATCH_UP_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

/// A standby's start without a state of its own: the state of a running calibration node
/// (its answer on `geomag/@state/calibrate/<id>`; a 4-day window is older than any cache).
/// Asked before the inputs are subscribed, so that the round trip does not wait behind a full
/// inbox; the inputs since come from the publishers' caches, and the restored node skips what
/// it has. None when no node answers with a state these settings restore (then: fresh).
async fn catch_up(session: &zenoh::Session, settings: &CalibratorSettings) -> Option<Calibrator> {
    let replies = match session.get(partition::STATES).timeout(CATCH_UP_WAIT).await {
        Ok(replies) => replies,
        Err(e) => {
            tracing::warn!("asking for a running node's state: {e}");
            return None;
        }
    };
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let from = sample
            .key_expr()
            .as_str()
            .rsplit('/')
            .next()
            .unwrap_or("?")
            .to_string();
        match Calibrator::restore(settings.clone(), &sample.payload().to_bytes()) {
            Ok(node) => {
                tracing::info!(from = %from, stats = ?node.stats(), "standby caught up from node {from}'s state");
                return Some(node);
            }
            Err(e) => {
                tracing::warn!(from = %from, "node {from}'s state does not restore here: {e}")
            }
        }
    }
    tracing::info!("no running node's state: the standby starts fresh");
    None
}

/// The first input of a station: the node claims it (the station returned: its claim to be
/// confirmed after [`CLAIM_WAIT`]), or stands by for it (naming the node that serves it, with
/// an alert). No round trip: the tokens are those the liveliness subscription has delivered
/// (a query here would wait on the link the full inbox holds).
async fn claim_on_first_input(
    claims: &mut Claims<Output>,
    partition: &mut Partition,
    key: &str,
    out: &mut Vec<Output>,
) -> Result<Option<String>> {
    let Some(station) = partition::station_of(key) else {
        return Ok(None);
    };
    if claims.role(station).is_some() {
        return Ok(None);
    }
    let station = station.to_string();
    let Some(change) = claims.first_seen(&station) else {
        return Ok(None);
    };
    let claimed = matches!(
        &change,
        claims::Change::Serve {
            role: Role::Primary,
            ..
        }
    );
    // A node that would serve the station but finds it served says so; a `--standby` node
    // standing by does what it was started for.
    let refused = !claimed && !claims.standby();
    out.extend(partition.apply(&change, refused).await?.map(Output::Alert));
    Ok(claimed.then_some(station))
}

/// Keeps in `out` what this node publishes: everything of the stations it serves; of a new
/// claim not yet confirmed, its alerts only (the rest kept until the claim stands); of the
/// stations it stands by for, its claim alerts only (their outputs kept until the primary
/// publishes them, other alerts dropped: the primary raises its own).
fn gate(claims: &mut Claims<Output>, partition: &Partition, out: &mut Vec<Output>) {
    let computed = std::mem::take(out);
    for output in computed {
        let station = output_station(&output);
        partition.computed(station, &output, claims.kept(station));
        if claims.publishes(station) {
            out.push(output);
            continue;
        }
        let station = station.to_string();
        let standby = claims.role(&station) == Some(Role::Standby);
        match &output {
            Output::Alert(a) if !standby || a.kind == AlertKind::Claim => out.push(output),
            Output::Alert(_) => {}
            _ => {
                let (key, hash) = partition::hash_of(&output);
                if let Some(output) = claims.gate(&station, &key, hash, output) {
                    out.push(output);
                }
            }
        }
    }
}

/// The station an output is for (its message's own field: no topic built).
fn output_station(output: &Output) -> &str {
    match output {
        Output::Matrix(m) => &m.station,
        Output::Baseline(b) => &b.station,
        Output::Diagnostic(d) => &d.station,
        Output::Corrected(c) | Output::Minute(c) => &c.station,
        Output::Alert(a) => &a.station,
    }
}

/// Decodes a received sample and hands it to the state machine; the reason if it was refused.
fn handle(
    node: &mut Calibrator,
    watch: &mut Option<SilenceWatch>,
    gaps: &mut GapTracker,
    received: &Received,
    out: &mut Vec<Output>,
) -> Result<(), String> {
    if let Some(gap) = gaps.on_received(received) {
        out.push(Output::Alert(gap.alert("calibrate")));
    }
    let topic = Topic::parse(&received.key).map_err(|e| e.to_string())?;
    match topic {
        Topic::Variometer { station, sensor } => {
            let batch: VariometerBatch =
                codec::decode(&received.payload).map_err(|e| e.to_string())?;
            if batch.station != station || batch.sensor != sensor {
                return Err(format!(
                    "payload names {} but arrived on {}",
                    batch.topic().key(),
                    received.key
                ));
            }
            if let Some(cleared) = watch
                .as_mut()
                .and_then(|w| w.seen(&station, &sensor, SystemTime::now()))
            {
                out.push(Output::Alert(cleared));
            }
            node.on_variometer(batch, out);
        }
        Topic::Absolute {
            station,
            instrument,
        } => {
            let spot: AbsoluteSpot = codec::decode(&received.payload).map_err(|e| e.to_string())?;
            if spot.station != station || spot.instrument != instrument {
                return Err(format!(
                    "payload names {} but arrived on {}",
                    spot.topic().key(),
                    received.key
                ));
            }
            node.on_spot(spot, out);
        }
        Topic::Event { station, sensor } => {
            let event: OperatorEvent =
                codec::decode(&received.payload).map_err(|e| e.to_string())?;
            if event.station != station || event.sensor != sensor {
                return Err(format!(
                    "payload names {} but arrived on {}",
                    event.topic().key(),
                    received.key
                ));
            }
            node.on_event(event, out);
        }
        other => return Err(format!("not an input topic: {}", other.key())),
    }
    Ok(())
}

/// The node's one-line status.
fn log_status(stats: &Stats, outputs: &Outputs, refused: u64, dropped: u64) {
    tracing::info!(
        node = "calibrate",
        "status: samples in {}, corrected samples out {}, spots in {} (paired {}, late {}, uncovered {}), events in {} (refused {}), matrices published {}, dropped {} samples, refused {} payloads, gaps {}",
        stats.samples,
        stats.corrected,
        stats.spots,
        outputs.paired,
        stats.spots_late,
        stats.spots_uncovered,
        stats.events,
        stats.events_refused,
        stats.matrices,
        dropped,
        refused,
        outputs.gaps
    );
}

/// A calibration node running as a task of this process (jobs, tests, embedded runs).
pub type EmbeddedNode = crate::embedded::Embedded<Report>;

/// Starts a calibration node on `session` as a task of this process and waits until it has
/// subscribed.
///
/// # Errors
/// The node failed before subscribing (its error).
pub async fn start_embedded(
    session: &zenoh::Session,
    config: CalibrateConfig,
) -> Result<EmbeddedNode> {
    let session = session.clone();
    crate::embedded::Embedded::start("the calibration node", |ready, shutdown| async move {
        run(&session, config, Some(ready), shutdown).await
    })
    .await
}

/// Runs the node until `shutdown` completes; then drains its queue, makes every pending spot
/// due (as at the end of an input), publishes what follows and returns. A node with a state
/// directory does not make its pending spots due when it stops: it saves them, and its next
/// start continues them.
///
/// `ready` is told once the subscriptions are declared.
///
/// # Errors
/// A failed declaration or put.
pub async fn run(
    session: &zenoh::Session,
    config: CalibrateConfig,
    ready: Ready,
    shutdown: impl Future<Output = ()>,
) -> Result<Report> {
    let patterns: Vec<&str> = config.stations.split(',').collect();
    let keys: Vec<String> = patterns
        .iter()
        .flat_map(|p| [variometers_of(p), absolutes_of(p), events_of(p)])
        .collect();
    let own_state = config
        .state_dir
        .as_ref()
        .is_some_and(|dir| dir.join(STATE_FILE).exists());
    let mut node = load_state(&config)?;
    if config.standby && !own_state {
        if let Some(caught_up) = catch_up(session, &config.calibrator).await {
            node = caught_up;
        }
    }
    let mut inbox = Inbox::subscribe(session, &keys, config.queue, config.overflow).await?;
    let node_id = config
        .node_id
        .clone()
        .unwrap_or_else(|| session.zid().to_string());
    let mut claims: Claims<Output> = Claims::new(node_id.clone(), config.standby);
    let mut partition = Partition::declare(session, &patterns, &node_id, config.standby).await?;
    tracing::info!(keys = ?keys, node = %node_id, standby = config.standby, "calibration node subscribed");
    signal(ready);
    let mut saver = config.state_dir.clone().map(StateSaver::new);
    let mut gaps = GapTracker::new();
    let mut outputs = Outputs::new(session, config.retention);
    let mut out = Vec::new();
    let mut report = Report::default();
    let mut watch = config.variometer_silent_after.map(SilenceWatch::new);
    let mut watch_tick = tokio::time::interval(
        config
            .variometer_silent_after
            .map_or(std::time::Duration::from_secs(3600), |d| d / 4)
            .max(std::time::Duration::from_millis(10)),
    );
    let mut status = crate::progress::status_ticker(config.status_every);
    let mut save_tick = tokio::time::interval(STATE_EVERY);
    // New claims, confirmed after the claim wait (oldest first).
    let mut claiming: std::collections::VecDeque<(tokio::time::Instant, String)> =
        std::collections::VecDeque::new();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = save_tick.tick(), if saver.as_ref().is_some_and(|s| s.unsaved) => {
                if let Some(saver) = saver.as_mut() {
                    saver.save_if_unsaved(&node)?;
                }
            }
            _ = watch_tick.tick(), if watch.is_some() => {
                if let Some(watch) = watch.as_mut() {
                    out.extend(watch.check(SystemTime::now()).into_iter().map(Output::Alert));
                    outputs.publish(&mut out).await?;
                }
            }
            _ = status.tick(), if config.status_every.is_some() => {
                log_status(&node.stats(), &outputs, report.bad_payloads, inbox.dropped());
            }
            received = inbox.recv() => {
                let Some(received) = received else { break };
                if let Some(station) =
                    claim_on_first_input(&mut claims, &mut partition, &received.key, &mut out).await?
                {
                    if config.claim_wait.is_zero() {
                        out.extend(claims.confirm(&station));
                    } else {
                        claiming.push_back((tokio::time::Instant::now() + config.claim_wait, station));
                    }
                }
                take(&mut node, &mut watch, &mut gaps, &received, &mut out, &mut report);
                gate(&mut claims, &partition, &mut out);
                outputs.publish(&mut out).await?;
                if let Some(saver) = saver.as_mut() {
                    saver.changed(&node)?;
                }
            }
            token = partition.next_token() => {
                let Some((station, other, role, alive)) = token else { continue };
                let (change, kept) = claims.token(&station, &other, role, alive);
                if let Some(change) = change {
                    out.extend(partition.apply(&change, true).await?.map(Output::Alert));
                    out.extend(kept);
                    outputs.publish(&mut out).await?;
                }
            }
            () = sleep_until_first(&claiming), if !claiming.is_empty() => {
                // Every claim whose wait is over, not one a turn: under a flood of inputs this
                // branch wins a turn only now and then, and each waiting claim keeps its
                // station's outputs until it is confirmed.
                let now = tokio::time::Instant::now();
                while claiming.front().is_some_and(|(at, _)| *at <= now) {
                    if let Some((_, station)) = claiming.pop_front() {
                        out.extend(claims.confirm(&station));
                    }
                }
                outputs.publish(&mut out).await?;
            }
            query = partition.next_state_query() => {
                let Some(query) = query else { continue };
                partition.answer_state(query, node.save_state()).await;
            }
            published = partition.next_published() => {
                let Some((key, hash)) = published else { continue };
                if let Some(station) = partition::station_of(&key) {
                    claims.published_by_primary(station, &key, hash);
                }
            }
            _ = &mut shutdown => break,
        }
    }
    inbox.close();
    // Stopping: claims still waiting are confirmed, so that nothing kept is lost.
    for (_, station) in claiming.drain(..) {
        out.extend(claims.confirm(&station));
    }
    outputs.publish(&mut out).await?;
    while let Some(received) = inbox.try_recv() {
        take(
            &mut node,
            &mut watch,
            &mut gaps,
            &received,
            &mut out,
            &mut report,
        );
        gate(&mut claims, &partition, &mut out);
        outputs.publish(&mut out).await?;
        if let Some(saver) = saver.as_mut() {
            saver.unsaved = true;
        }
    }
    match saver.as_mut() {
        Some(saver) => saver.save_if_unsaved(&node)?,
        None => {
            node.flush(&mut out);
            gate(&mut claims, &partition, &mut out);
            outputs.publish(&mut out).await?;
        }
    }
    report.stats = node.stats();
    report.dropped = inbox.dropped();
    tracing::info!(?report, "calibration node stopped");
    Ok(report)
}
