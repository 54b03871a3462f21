//! The nodes: each module holds one node's flags (a `clap::Args` struct, the only place a flag
//! and its default are written), the validated configuration built from them (`TryFrom`, the
//! only validation), and `run(session, config, ready, shutdown)`.
//!
//! - [`variometer`], [`absolute`]: the sources, publishing through [`support::feeder`].
//! - [`calibrate`]: the calibration node's shell around `geomag_calibration::Calibrator`.
//! - [`event`]: one operator event (maintenance announced), published.
//! - [`record`], [`replay`]: MCAP recording and replay on the bus.
//! - [`router`]: zenoh's router mode.
//! - [`mqtt`]: INTERMAGNET real-time delivery of the minute (and second) streams to a broker.
//! - [`support`]: what the nodes share (the feeder, the followers, the gap tracker, the
//!   status line); no node of its own.

pub mod absolute;
pub mod calibrate;
pub mod event;
pub mod mqtt;
pub mod record;
pub mod replay;
pub mod router;
pub mod support;
pub mod variometer;

/// Told once a node is ready: its subscriptions are declared (a source: it starts publishing).
pub type Ready = Option<tokio::sync::oneshot::Sender<()>>;

/// What a follower runs with besides what it follows: the bus, where it keeps what it
/// published, what its publishers keep, how often it logs, and whom it tells it is ready.
pub struct Follower<'a> {
    /// The session it publishes on.
    pub session: &'a zenoh::Session,
    /// `--state DIR`: what it published, kept across restarts (none: not kept).
    pub state: Option<&'a std::path::Path>,
    /// What its publishers keep for subscribers that recover.
    pub retention: geomag_bus::Retention,
    /// Period of its status line (none: no status line).
    pub status_every: Option<std::time::Duration>,
    /// Told once it follows.
    pub ready: Ready,
}

impl Follower<'_> {
    /// What it published before a restart, read by `read` from its state directory (created
    /// when new); `T::default()` without a state directory.
    ///
    /// # Errors
    /// The directory cannot be created, or `read` fails.
    pub(crate) fn restored<T: Default>(
        &self,
        read: impl FnOnce(&std::path::Path) -> anyhow::Result<T>,
    ) -> anyhow::Result<T> {
        use anyhow::Context;
        let Some(dir) = self.state else {
            return Ok(T::default());
        };
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        read(dir)
    }

    /// Its publishers of `M`, keeping what its retention says, with each key's period from
    /// `period`.
    pub(crate) fn publishers<M: geomag_messages::Message>(
        &self,
        period: geomag_bus::PeriodOf<M>,
    ) -> geomag_bus::Publishers<M> {
        geomag_bus::Publishers::new(self.session, self.retention).with_period(period)
    }
}

/// Tells `ready`, if anyone waits.
pub(crate) fn signal(ready: Ready) {
    if let Some(ready) = ready {
        let _ = ready.send(());
    }
}

/// Default period of the nodes' one-line status log.
pub const STATUS_EVERY: &str = "60s";

/// Closes a node's session; a failure to close is logged, the node's work is done.
pub async fn close(session: zenoh::Session) {
    if let Err(e) = session.close().await {
        tracing::warn!("closing the zenoh session: {e}");
    }
}

/// Writes a node's state file `DIR/name` whole or not at all: a temporary file, synced, renamed
/// over it, so that a kill or a power cut leaves the previous state or the new one (the
/// followers' `*.state`, the MQTT node's compacted `mqtt.state`).
///
/// # Errors
/// The file cannot be written.
pub(crate) fn write_state_file(
    dir: &std::path::Path,
    name: &str,
    text: &str,
) -> anyhow::Result<()> {
    use anyhow::Context;
    use std::io::Write;
    let path = dir.join(name);
    let temporary = dir.join(format!("{name}.tmp"));
    let write = || -> std::io::Result<()> {
        let mut file = std::fs::File::create(&temporary)?;
        file.write_all(text.as_bytes())?;
        file.sync_all()?;
        std::fs::rename(&temporary, &path)?;
        std::fs::File::open(dir)?.sync_all()
    };
    write().with_context(|| format!("cannot write {}", path.display()))
}

/// The wall clock in ns since the Unix epoch: only the shells read it (status lines, the live
/// simulator, a recording's start time), never the state machines.
pub fn wall_clock_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// Logs a refused payload, rate limited: the first ten, then one in a thousand (`count` is the
/// number refused so far, this one included).
pub(crate) fn log_refused(count: u64, key: &str, reason: &str) {
    if count <= 10 || count.is_multiple_of(1000) {
        tracing::warn!(key, refused = count, "payload refused: {reason}");
    }
}

/// The stream periods a cache given as a span (`--cache 1h`) is counted in: each publisher
/// keeps span / period of its stream's messages (at least a few).
pub(crate) mod period {
    use geomag_messages::{CorrectedBatch, VariometerBatch};
    use std::time::Duration;

    /// A sample of a 1 Hz record: the period of a batch of one.
    const SECOND: Duration = Duration::from_secs(1);

    /// Spots, and what each spot makes (matrices, baselines, diagnostics): an AutoDIF's fastest
    /// cadence, so that a span keeps at least its spots.
    const SPOT: Duration = Duration::from_secs(600);

    /// A variometer batch: the time it covers.
    pub fn variometer(batch: &VariometerBatch) -> Option<Duration> {
        Some(
            batch
                .span_ns()
                .map_or(SECOND, |ns| Duration::from_nanos(ns as u64)),
        )
    }

    /// A corrected batch: the time it covers.
    pub fn corrected(batch: &CorrectedBatch) -> Option<Duration> {
        Some(
            batch
                .span_ns()
                .map_or(SECOND, |ns| Duration::from_nanos(ns as u64)),
        )
    }

    /// A one-minute value.
    pub fn minute(_: &CorrectedBatch) -> Option<Duration> {
        Some(Duration::from_secs(60))
    }

    /// A followed logger's batch: what one write added, a line (a logger writes each sample
    /// as it is measured): its samples' step, 1 s for a batch of one (a 1-s record). A
    /// catch-up batch after a restart, the first of its key, counts as one line too, so that
    /// it does not set the cache of the lines that follow.
    pub fn logger_write(batch: &VariometerBatch) -> Option<Duration> {
        Some(batch.span_ns().map_or(SECOND, |ns| {
            Duration::from_nanos((ns / batch.samples.len() as i64) as u64)
        }))
    }

    /// A spot, or an output made per spot.
    pub fn per_spot<M>(_: &M) -> Option<Duration> {
        Some(SPOT)
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use geomag_messages::VariometerSample;

        fn batch(times_s: &[i64]) -> VariometerBatch {
            VariometerBatch {
                station: "LOG".into(),
                sensor: "L1".into(),
                samples: times_s
                    .iter()
                    .map(|t| VariometerSample {
                        t_ns: t * 1_000_000_000,
                        uvw: [0.0; 3],
                        f: f64::NAN,
                        temperature_c: f64::NAN,
                        temperature_electronics_c: f64::NAN,
                    })
                    .collect(),
            }
        }

        #[test]
        fn a_followed_loggers_batch_counts_as_one_line() {
            let s = Duration::from_secs;
            assert_eq!(
                logger_write(&batch(&[10])),
                Some(s(1)),
                "a line of 1-s data"
            );
            let catch_up: Vec<i64> = (0..3600).collect();
            assert_eq!(logger_write(&batch(&catch_up)), Some(s(1)));
            assert_eq!(logger_write(&batch(&[0, 60, 120])), Some(s(60)), "minutes");
        }
    }
}

/// The simulated session for a live (`realtime`) source: today's, from now on.
fn live_scenario(
    seed: u64,
    station: &str,
    sensor: &str,
    instrument: &str,
) -> geomag_calibration::simulate::Scenario {
    use geomag_messages::time::NANOS_PER_DAY;
    let mut s = crate::inputs::sources::scenario(seed, station, sensor, instrument);
    let now = wall_clock_ns();
    s.start_ns = now - now.rem_euclid(NANOS_PER_DAY);
    s.duration_ns = 30 * NANOS_PER_DAY;
    s
}
