//! Benchmarks of the geomag pipeline, measured beside the raw zenoh bus in the same run.
//!
//! `cargo bench -p geomag-bench` runs three targets:
//! - `kernels` (criterion): codec, fit, correction, IAGA-2002 parse and write;
//! - `pipeline` (this library): replay throughput in one process and across processes through a
//!   router on loopback, latency, memory, and the `geomag correct` job, each figure printed
//!   beside the ceiling it is compared with (raw zenoh, measured in the same run) and the target;
//! - `live`: a followed logger's append-to-publish latency beside raw zenoh's, and a standby's
//!   takeover after its primary's SIGKILL.
//!
//! Under `cargo test` both run once at small sizes (a check that they work, not a measurement).
//!
//! # Layout
//! - [`session`]: the simulated sessions the benchmarks replay, and sparse window fills.
//! - [`stats`]: percentiles, medians, peak RSS.
//! - [`child`]: the processes of the cross-process figures (the bench re-executes itself).
//! - [`figures`]: the measurements and the printed table.

pub mod child;
pub mod figures;
pub mod session;
pub mod stats;

/// The estimator every calibration node of the figures runs: `GEOMAG_BENCH_ESTIMATOR`
/// (`state` or `window`), default `state` (the targets assume it).
///
/// # Errors
/// The variable names neither.
pub fn estimator() -> anyhow::Result<geomag_messages::Estimator> {
    match std::env::var("GEOMAG_BENCH_ESTIMATOR") {
        Ok(name) => name
            .parse()
            .map_err(|e| anyhow::anyhow!("GEOMAG_BENCH_ESTIMATOR: {e}")),
        Err(_) => Ok(geomag_messages::Estimator::State),
    }
}

/// The calibrator settings of the figures: the defaults under [`estimator`].
///
/// # Errors
/// As [`estimator`].
pub fn calibrator_settings() -> anyhow::Result<geomag_calibration::CalibratorSettings> {
    Ok(geomag_calibration::CalibratorSettings {
        estimator: estimator()?,
        ..geomag_calibration::CalibratorSettings::default()
    })
}

/// The shared real observatory files beside the project.
pub fn shared_data(path: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(format!(
        "{}/../../../shared/data/{path}",
        env!("CARGO_MANIFEST_DIR")
    ))
}
