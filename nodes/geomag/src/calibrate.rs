//! The calibration node's shell: subscribe, decode, hand to the state machine, publish.
//!
//! With a state directory, the node writes its state there (at most once a second, and when
//! it stops) and starts from it: a restarted node continues its window, its monitor and its
//! matrix `seq`, and skips what the publishers' caches deliver again.

use crate::gaps::GapTracker;
use crate::watch::SilenceWatch;
use anyhow::{Context, Result};
use geomag_bus::{Inbox, Overflow, Publishers, Received, Retention};
use geomag_calibration::{Calibrator, CalibratorSettings, Output, Stats};
use geomag_messages::keys::{absolutes_of, variometers_of};
use geomag_messages::{
    codec, AbsoluteSpot, Alert, AlertKind, BaselinePoint, BaselineStatus, CalibrationMatrix,
    CorrectedBatch, Diagnostic, Message, Topic, VariometerBatch,
};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Settings of the node's shell.
#[derive(Debug, Clone)]
pub struct CalibrateConfig {
    /// Station pattern served (a key chunk: `*`, `DOU`, …).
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
    alerts: Publishers<Alert>,
    /// Spots paired with the variometer (baselines published as used or rejected).
    paired: u64,
    /// Gap alerts published.
    gaps: u64,
}

impl Outputs {
    fn new(session: &zenoh::Session, retention: Retention) -> Outputs {
        Outputs {
            matrices: Publishers::new(session, retention),
            baselines: Publishers::new(session, retention),
            diagnostics: Publishers::new(session, retention),
            corrected: Publishers::new(session, retention),
            alerts: Publishers::new(session, retention),
            paired: 0,
            gaps: 0,
        }
    }

    async fn publish(&mut self, outputs: &mut Vec<Output>) -> Result<()> {
        for output in outputs.drain(..) {
            match output {
                Output::Matrix(m) => {
                    tracing::debug!(station = %m.station, sensor = %m.sensor, seq = m.seq, model = m.model.as_str(), spots = m.spots_used, "matrix");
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
        other => return Err(format!("not an input topic: {}", other.key())),
    }
    Ok(())
}

/// The node's one-line status.
fn log_status(stats: &Stats, outputs: &Outputs, refused: u64, dropped: u64) {
    tracing::info!(
        node = "calibrate",
        "status: samples in {}, corrected samples out {}, spots in {} (paired {}, late {}, uncovered {}), matrices published {}, dropped {} samples, refused {} payloads, gaps {}",
        stats.samples,
        stats.corrected,
        stats.spots,
        outputs.paired,
        stats.spots_late,
        stats.spots_uncovered,
        stats.matrices,
        dropped,
        refused,
        outputs.gaps
    );
}

/// Logs refused payloads: the first ten, then one in a thousand.
fn log_refused(count: u64, key: &str, reason: &str) {
    if count <= 10 || count.is_multiple_of(1000) {
        tracing::warn!(key, refused = count, "payload refused: {reason}");
    }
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
    crate::embedded::Embedded::start("the calibration node", |ready, shutdown| {
        run(session, config, Some(ready), shutdown)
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
    session: zenoh::Session,
    config: CalibrateConfig,
    ready: Option<tokio::sync::oneshot::Sender<()>>,
    shutdown: impl Future<Output = ()>,
) -> Result<Report> {
    let keys = [
        variometers_of(&config.stations),
        absolutes_of(&config.stations),
    ];
    let mut node = load_state(&config)?;
    let mut inbox = Inbox::subscribe(&session, &keys, config.queue, config.overflow).await?;
    tracing::info!(keys = ?keys, "calibration node subscribed");
    if let Some(ready) = ready {
        let _ = ready.send(());
    }
    let mut saver = config.state_dir.clone().map(StateSaver::new);
    let mut gaps = GapTracker::new();
    let mut outputs = Outputs::new(&session, config.retention);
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
                take(&mut node, &mut watch, &mut gaps, &received, &mut out, &mut report);
                outputs.publish(&mut out).await?;
                if let Some(saver) = saver.as_mut() {
                    saver.changed(&node)?;
                }
            }
            _ = &mut shutdown => break,
        }
    }
    inbox.close();
    while let Some(received) = inbox.try_recv() {
        take(
            &mut node,
            &mut watch,
            &mut gaps,
            &received,
            &mut out,
            &mut report,
        );
        outputs.publish(&mut out).await?;
        if let Some(saver) = saver.as_mut() {
            saver.unsaved = true;
        }
    }
    match saver.as_mut() {
        Some(saver) => saver.save_if_unsaved(&node)?,
        None => {
            node.flush(&mut out);
            outputs.publish(&mut out).await?;
        }
    }
    report.stats = node.stats();
    report.dropped = inbox.dropped();
    tracing::info!(?report, "calibration node stopped");
    Ok(report)
}
