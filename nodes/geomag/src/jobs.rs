//! The jobs observatory staff run first: `run` (the pipeline on files), `demo` (the paper's
//! case study, simulated) and `correct` (apply a known calibration). All nodes run in one
//! process on the embedded bus.

use crate::calibrate::{self, CalibrateConfig, Report};
use crate::calibration_file::{self, AppliedCalibration, CalibrationFile, ReferenceComparison};
use crate::corrected::{self, StationInfo};
use crate::feeder::{self, Pace};
use crate::plot;
use crate::recording::{self, RecordConfig};
use crate::sources::{SpotSeries, Strictness, VariometerSeries};
use anyhow::{bail, Context, Result};
use geomag_bus::{Inbox, Overflow, Retention};
use geomag_calibration::feed::{batches, merged};
use geomag_calibration::{
    baseline, daily_quality, monitor, AdoptionModel, CalibratorSettings, DailyQuality,
    PiecewiseBaseline,
};
use geomag_messages::keys::CalibrationStream;
use geomag_messages::time::format_iso;
use geomag_messages::{
    codec, AbsoluteSpot, Alert, AlertKind, BaselinePoint, BaselineStatus, CalibrationMatrix,
    Diagnostic, Model, Topic, VariometerSample,
};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Samples per published batch in the jobs (well under the lateness at 1 Hz).
pub const JOB_BATCH: usize = 60;

/// A staging directory inside the output directory: outputs appear in place only when the
/// whole job succeeded.
pub struct Staging {
    out: PathBuf,
    dir: PathBuf,
    committed: bool,
}

impl Staging {
    /// Creates `out` if needed and a fresh staging directory inside it.
    ///
    /// # Errors
    /// I/O errors, naming the directory.
    pub fn new(out: &Path) -> Result<Staging> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let dir = out.join(format!(".geomag-partial-{}", std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("cannot clear {}", dir.display()))?;
        }
        std::fs::create_dir(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(Staging {
            out: out.to_path_buf(),
            dir,
            committed: false,
        })
    }

    /// Where to write a staged output.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Moves every staged output into place (replacing older ones of the same name).
    ///
    /// # Errors
    /// I/O errors, naming the file.
    pub fn commit(mut self) -> Result<()> {
        for entry in std::fs::read_dir(&self.dir)? {
            let entry = entry?;
            let target = self.out.join(entry.file_name());
            if target.is_dir() {
                std::fs::remove_dir_all(&target)
                    .with_context(|| format!("cannot replace {}", target.display()))?;
            }
            std::fs::rename(entry.path(), &target)
                .with_context(|| format!("cannot move {} into place", target.display()))?;
        }
        std::fs::remove_dir(&self.dir)?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Settings of a run.
#[derive(Debug, Clone)]
pub struct RunSettings {
    /// The calibration node's settings (`run` defaults to `--window all`).
    pub calibrator: CalibratorSettings,
    /// The adopted baseline model.
    pub adopt: AdoptionModel,
    /// Header metadata for the corrected files.
    pub station_info: StationInfo,
    /// Record every topic to this MCAP file.
    pub record: Option<PathBuf>,
    /// Whether warnings are errors (`--strict`).
    pub strictness: Strictness,
}

/// Refuses to write anything when warnings are errors.
fn check_strict(strictness: Strictness, warnings: &[String]) -> Result<()> {
    if strictness == Strictness::Strict && !warnings.is_empty() {
        bail!(
            "--strict: {} warning(s), nothing written:\n  {}",
            warnings.len(),
            warnings.join("\n  ")
        );
    }
    Ok(())
}

/// What a run produced.
pub struct RunOutcome {
    /// The final matrix.
    pub matrix: CalibrationMatrix,
    /// Its detection.
    pub diagnostic: Option<Diagnostic>,
    /// Every matrix published, in order.
    pub matrices: Vec<CalibrationMatrix>,
    /// Baselines of every spot with the final matrix, with the status the node published.
    pub baselines: Vec<BaselinePoint>,
    /// The final fit's view of each spot of `baselines`, in the same order.
    pub final_status: Vec<FinalStatus>,
    /// Sentences an operator must read (calibration.json `warnings`, `WARNING:` lines).
    pub warnings: Vec<String>,
    /// The excursion uncertainty limit the run used (nT).
    pub excursion_limit_nt: f64,
    /// The adopted baseline, one piece per interval between baseline jumps.
    pub adopted: PiecewiseBaseline,
    /// Alerts the calibration node raised.
    pub alerts: Vec<Alert>,
    /// INTERMAGNET checks per UTC day.
    pub quality: Vec<DailyQuality>,
    /// Corrected minus reference.
    pub reference: Option<ReferenceComparison>,
    /// The node's counters.
    pub report: Report,
    /// Files written.
    pub written: Vec<PathBuf>,
}

/// What the calibration node published during a run.
struct NodeOutputs {
    matrices: Vec<CalibrationMatrix>,
    baselines: Vec<BaselinePoint>,
    diagnostics: Vec<Diagnostic>,
    alerts: Vec<Alert>,
    report: Report,
}

/// Publishes the inputs merged in data-time order into a calibration node on the embedded bus
/// and collects what it publishes; with `record`, a recorder writes every topic there.
async fn calibrate_on_embedded_bus(
    series: &VariometerSeries,
    spots: &[AbsoluteSpot],
    settings: &CalibratorSettings,
    record: Option<&Path>,
) -> Result<NodeOutputs> {
    let session = geomag_bus::open(geomag_bus::args::embedded_config()?).await?;
    let recorder = match record {
        Some(path) => {
            let mut metadata = std::collections::BTreeMap::new();
            metadata.insert("stations".to_string(), series.station.clone());
            metadata.insert("configuration".to_string(), format!("{settings:?}"));
            let config = RecordConfig {
                out: path.to_path_buf(),
                keys: vec!["geomag/**".to_string()],
                overflow: Overflow::Block,
                split_size: None,
                split_duration_ns: None,
                metadata,
                status_every: None,
                retention: Retention::default(),
            };
            Some(recording::start_embedded(&session, config).await?)
        }
        None => None,
    };
    let outputs = format!("geomag/{}/calibration/{}/*", series.station, series.sensor);
    let collector = Inbox::subscribe(&session, &[outputs], 1 << 20, Overflow::Block).await?;
    let config = CalibrateConfig {
        stations: series.station.clone(),
        calibrator: settings.clone(),
        overflow: Overflow::Block,
        // A job's result depends on its input only.
        variometer_silent_after: None,
        ..CalibrateConfig::default()
    };
    let node = calibrate::start_embedded(&session, config).await?;
    let records = merged(
        batches(
            series.samples.iter().copied(),
            JOB_BATCH,
            &series.station,
            &series.sensor,
        ),
        spots.iter().cloned(),
    );
    let bar = crate::progress::bar(series.samples.len() as u64, "run", "samples");
    let records = records.inspect(|r| {
        if let geomag_calibration::feed::Record::Variometer(b) = r {
            bar.inc(b.samples.len() as u64);
        }
    });
    feeder::publish(
        &session,
        Retention::default(),
        records,
        Pace::Max,
        None,
        std::future::pending(),
    )
    .await?;
    bar.finish_and_clear();
    // In-process delivery is synchronous: every input is queued at the node by now.
    let report = node.stop().await?;
    if let Some(recorder) = recorder {
        let recorded = recorder.stop().await?;
        tracing::info!(messages = recorded.messages, "session recorded");
    }
    let (mut matrices, mut baselines, mut diagnostics, mut alerts) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    while let Some(received) = collector.try_recv() {
        match Topic::parse(&received.key)? {
            Topic::Calibration {
                stream: CalibrationStream::Matrix,
                ..
            } => matrices.push(codec::decode(&received.payload)?),
            Topic::Calibration {
                stream: CalibrationStream::Baseline,
                ..
            } => baselines.push(codec::decode(&received.payload)?),
            Topic::Calibration {
                stream: CalibrationStream::Diagnostic,
                ..
            } => diagnostics.push(codec::decode(&received.payload)?),
            Topic::Calibration {
                stream: CalibrationStream::Alert,
                ..
            } => alerts.push(codec::decode(&received.payload)?),
            _ => {}
        }
    }
    let _ = session.close().await;
    Ok(NodeOutputs {
        matrices,
        baselines,
        diagnostics,
        alerts,
        report,
    })
}

fn compare_with_reference(
    series: &VariometerSeries,
    calibration: &AppliedCalibration,
    reference: &[VariometerSample],
) -> Option<ReferenceComparison> {
    let by_time: HashMap<i64, [f64; 3]> = reference.iter().map(|s| (s.t_ns, s.uvw)).collect();
    let (mut sq, mut max, mut n) = ([0.0f64; 3], [0.0f64; 3], 0usize);
    for s in &series.samples {
        let Some(r) = by_time.get(&s.t_ns) else {
            continue;
        };
        let x = geomag_calibration::apply(
            &calibration.matrix,
            &calibration.baseline_at(s.t_ns),
            &s.uvw,
        );
        if x.iter().chain(r).any(|v| !v.is_finite()) {
            continue;
        }
        for c in 0..3 {
            let d = x[c] - r[c];
            sq[c] += d * d;
            max[c] = max[c].max(d.abs());
        }
        n += 1;
    }
    (n > 0).then(|| ReferenceComparison {
        rms: sq.map(|s| (s / n as f64).sqrt()),
        max,
        samples: n,
    })
}

/// Where the adopted baseline breaks: at each jump the node confirmed, located in the 1 Hz
/// record between the last spot before it and the first after it (or at that first spot when
/// the record does not show the step).
fn baseline_breaks(
    series: &VariometerSeries,
    spots: &[AbsoluteSpot],
    matrix: &CalibrationMatrix,
    alerts: &[Alert],
) -> Vec<i64> {
    let mut breaks: Vec<i64> = alerts
        .iter()
        .filter(|a| a.kind == AlertKind::Jump && !a.cleared)
        .filter_map(|a| {
            let [before, _] = a.span_ns?;
            let first_after = spots.iter().map(|s| s.t_ns).filter(|t| *t > before).min()?;
            Some(
                monitor::locate_step(&series.samples, &matrix.matrix, before, first_after)
                    .unwrap_or(first_after),
            )
        })
        .collect();
    breaks.sort_unstable();
    breaks.dedup();
    breaks
}

/// `quality.csv`: the INTERMAGNET checks of each UTC day.
fn quality_csv(days: &[DailyQuality]) -> String {
    let mut out = String::from(
        "date,spots,scatter_x_nt,scatter_y_nt,scatter_z_nt,max_dev_x_nt,max_dev_y_nt,max_dev_z_nt,within_2.5nt_1s,within_5nt_1min\n",
    );
    for d in days {
        let [sx, sy, sz] = d.scatter_nt;
        let [mx, my, mz] = d.max_deviation_nt;
        let pass = |ok: bool| if ok { "pass" } else { "fail" };
        out.push_str(&format!(
            "{},{},{sx:.3},{sy:.3},{sz:.3},{mx:.3},{my:.3},{mz:.3},{},{}\n",
            &format_iso(d.day_ns)[..10],
            d.spots,
            pass(d.within(baseline::ONE_SECOND_LIMIT_NT)),
            pass(d.within(baseline::ONE_MINUTE_LIMIT_NT))
        ));
    }
    out
}

/// What the final fit of a run makes of a spot (baselines.csv `final_status`; calibration.json's
/// lists agree with it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FinalStatus {
    /// In the final window and used by the final fit.
    Used,
    /// Rejected by the final fit's robust rule.
    Rejected,
    /// Not in the final fit's window (before a window restart, or dropped by a sliding
    /// window).
    Outside,
    /// Among the final window's spots without variometer coverage.
    Uncovered,
    /// Arrived after it was due; never fitted.
    Late,
}

impl FinalStatus {
    /// The name in baselines.csv: `used`, `rejected`, `outside`, `uncovered`, `late`.
    pub fn as_str(self) -> &'static str {
        match self {
            FinalStatus::Used => "used",
            FinalStatus::Rejected => "rejected",
            FinalStatus::Outside => "outside",
            FinalStatus::Uncovered => "uncovered",
            FinalStatus::Late => "late",
        }
    }

    /// The final matrix's view of a spot the node published as `b`.
    pub fn of(b: &BaselinePoint, last: &CalibrationMatrix) -> FinalStatus {
        let in_window = last.window_ns[0] <= b.t_ns && b.t_ns <= last.window_ns[1];
        match b.status {
            BaselineStatus::Late => FinalStatus::Late,
            _ if last.spots_rejected_ns.contains(&b.t_ns) => FinalStatus::Rejected,
            _ if last.spots_uncovered_ns.contains(&b.t_ns) => FinalStatus::Uncovered,
            BaselineStatus::Used | BaselineStatus::Rejected if in_window => FinalStatus::Used,
            _ => FinalStatus::Outside,
        }
    }
}

/// `baselines.csv`: the spec's columns, then the variometer value paired with each spot
/// (`var_u,var_v,var_w` = spot − before, nT) so that the file alone can be plotted, then the
/// second stage's `reason` (why uncovered), the out-of-sample `innovation_x,y,z` and the final
/// fit's `final_status`.
fn baselines_csv(
    rows: &[(BaselinePoint, FinalStatus)],
    spots: &HashMap<i64, &AbsoluteSpot>,
) -> String {
    let mut out = String::from(
        "time,status,before_x,before_y,before_z,after_x,after_y,after_z,var_u,var_v,var_w,reason,innovation_x,innovation_y,innovation_z,final_status\n",
    );
    let v = |x: f64| {
        if x.is_finite() {
            format!("{x}")
        } else {
            String::new()
        }
    };
    for (b, final_status) in rows {
        let var = spots
            .get(&b.t_ns)
            .map_or([f64::NAN; 3], |s| [0, 1, 2].map(|c| s.xyz[c] - b.before[c]));
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            format_iso(b.t_ns),
            b.status.as_str(),
            v(b.before[0]),
            v(b.before[1]),
            v(b.before[2]),
            v(b.after[0]),
            v(b.after[1]),
            v(b.after[2]),
            v(var[0]),
            v(var[1]),
            v(var[2]),
            b.uncovered_reason.map_or("", |r| r.as_str()),
            v(b.innovation[0]),
            v(b.innovation[1]),
            v(b.innovation[2]),
            final_status.as_str()
        );
    }
    out
}

/// What an operator must not miss in a run's result: no full matrix, a final offsets-only
/// model, full matrices published over the excursion limit, most spots uncovered.
fn run_warnings(
    matrices: &[CalibrationMatrix],
    baselines: &[BaselinePoint],
    fit: &geomag_calibration::FitSettings,
    spots: usize,
) -> Vec<String> {
    let mut warnings = Vec::new();
    if !matrices.iter().any(|m| m.model == Model::Full) {
        warnings.push(
            "no full matrix was determined: the corrected field uses offsets only on the identity matrix".to_string(),
        );
    } else if let Some(last) = matrices.last().filter(|m| m.model == Model::OffsetsOnly) {
        let why = last
            .refusal
            .as_ref()
            .map_or(String::new(), |r| format!(" ({r})"));
        warnings.push(format!(
            "the final matrix (seq {}) is offsets-only on an earlier full matrix{why}",
            last.seq
        ));
    }
    let limit = fit.max_excursion_uncertainty_nt();
    let over: Vec<&CalibrationMatrix> = matrices
        .iter()
        .filter(|m| m.model == Model::Full && m.worst_excursion_uncertainty() > limit)
        .collect();
    if let (Some(first), Some(last)) = (over.first(), over.last()) {
        warnings.push(format!(
            "{} full matrices (seq {} to {}) were published with an excursion uncertainty over the limit of {limit} nT at ±{} nT (the last: {:.2} nT): the window's field varied too little to determine them well; each was the best available",
            over.len(),
            first.seq,
            last.seq,
            fit.excursion_nt(),
            last.worst_excursion_uncertainty()
        ));
    }
    let uncovered = baselines
        .iter()
        .filter(|b| b.status == BaselineStatus::Uncovered)
        .count();
    if spots > 0 && 2 * uncovered > spots {
        warnings.push(format!(
            "{uncovered} of {spots} spots had no variometer value at their instant (uncovered): check the variometer record's gaps and time span"
        ));
    }
    warnings
}

/// Runs the pipeline on a variometer series and its spots and writes `calibration.json`,
/// `baselines.csv` and `corrected/` into `out` — all of them, or none. The warnings of
/// loading (the series' and the spots') come first in the run's.
///
/// # Errors
/// No spot could be paired, an output could not be written, or warnings with `--strict`.
pub async fn run(
    series: &VariometerSeries,
    spots: &SpotSeries,
    reference: Option<&[VariometerSample]>,
    settings: &RunSettings,
    out: &Path,
) -> Result<RunOutcome> {
    let input_warnings: Vec<String> = series
        .warnings
        .iter()
        .chain(&spots.warnings)
        .cloned()
        .collect();
    let spots = spots.spots.as_slice();
    if series.samples.is_empty() {
        bail!("the variometer input holds no sample");
    }
    // A recording appears under its name only when the whole run succeeded.
    let partial_record = settings
        .record
        .as_ref()
        .map(|p| p.with_extension("mcap.partial"));
    let result = calibrate_on_embedded_bus(
        series,
        spots,
        &settings.calibrator,
        partial_record.as_deref(),
    )
    .await;
    let NodeOutputs {
        matrices,
        baselines: node_baselines,
        diagnostics,
        alerts,
        report,
    } = match result {
        Ok(r) => r,
        Err(e) => {
            if let Some(p) = &partial_record {
                let _ = std::fs::remove_file(p);
            }
            return Err(e);
        }
    };
    let Some(matrix) = matrices.last().cloned() else {
        bail!(
            "no calibration: none of the {} spots could be paired with the variometer ({} uncovered, {} late)",
            spots.len(),
            report.stats.spots_uncovered,
            report.stats.spots_late
        );
    };
    let diagnostic = diagnostics
        .iter()
        .rfind(|d| d.matrix_seq == matrix.seq)
        .cloned();

    let breaks = baseline_breaks(series, spots, &matrix, &alerts);
    // Baselines of every spot with the final matrix. `status` stays what the node published
    // at the spot's own fit; `final_status` is the final fit's view. The adopted baseline has
    // one piece per interval between jumps: the final fit's spots for the last piece, the
    // spots the node used at their own fits for the earlier ones.
    let last_piece_from = breaks.last().copied().unwrap_or(i64::MIN);
    let spots_by_time: HashMap<i64, &AbsoluteSpot> = spots.iter().map(|s| (s.t_ns, s)).collect();
    let mut baselines = node_baselines;
    let final_statuses: Vec<FinalStatus> = baselines
        .iter()
        .map(|b| FinalStatus::of(b, &matrix))
        .collect();
    let (mut times_used, mut values_used, mut weights_used) = (Vec::new(), Vec::new(), Vec::new());
    for (b, final_status) in baselines.iter_mut().zip(&final_statuses) {
        b.matrix_seq = matrix.seq;
        let Some(spot) = spots_by_time.get(&b.t_ns) else {
            continue;
        };
        if b.status == BaselineStatus::Uncovered {
            continue;
        }
        // before = spot − v gives back the variometer value the node paired.
        let v = [0, 1, 2].map(|c| spot.xyz[c] - b.before[c]);
        b.after = baseline::after(&spot.xyz, &matrix.matrix, &v);
        let earlier_piece = b.t_ns < last_piece_from
            && b.status == BaselineStatus::Used
            && *final_status != FinalStatus::Rejected;
        if *final_status == FinalStatus::Used || earlier_piece {
            times_used.push(b.t_ns);
            values_used.push(b.after);
            weights_used.push(spot.sigma.map_or([1.0; 3], |s| s.map(|s| 1.0 / (s * s))));
        }
    }
    let adopted = PiecewiseBaseline::fit(
        settings.adopt,
        &breaks,
        &times_used,
        &values_used,
        &weights_used,
    )
    .with_context(|| {
        format!(
            "cannot adopt a {} baseline on {} spots in {} pieces",
            settings.adopt.name(),
            times_used.len(),
            breaks.len() + 1
        )
    })?;
    let quality = daily_quality(&times_used, &values_used, &adopted);
    let applied = AppliedCalibration {
        matrix: matrix.matrix,
        offset: matrix.offset,
        adopted: Some(adopted.clone()),
        f_pier_correction_nt: settings.calibrator.f_pier_correction_nt,
        seq: Some(matrix.seq),
    };
    let difference = reference.map(|r| {
        plot::difference_series(
            series.samples.iter().map(|s| {
                (
                    s.t_ns,
                    geomag_calibration::apply(
                        &applied.matrix,
                        &applied.baseline_at(s.t_ns),
                        &s.uvw,
                    ),
                )
            }),
            r,
        )
    });
    let reference = reference.and_then(|r| compare_with_reference(series, &applied, r));

    let mut warnings = input_warnings.to_vec();
    warnings.extend(run_warnings(
        &matrices,
        &baselines,
        &settings.calibrator.fit,
        spots.len(),
    ));
    check_strict(settings.strictness, &warnings)?;
    let staging = Staging::new(out)?;
    let file = CalibrationFile {
        matrix: &matrix,
        diagnostic: diagnostic.as_ref(),
        adopted: &adopted,
        f_pier_correction_nt: settings.calibrator.f_pier_correction_nt,
        reference,
        warnings: &warnings,
    };
    let json = serde_json::to_string_pretty(&file.to_json())? + "\n";
    std::fs::write(staging.path("calibration.json"), json)?;
    std::fs::write(
        staging.path("baselines.csv"),
        baselines_csv(
            &baselines
                .iter()
                .cloned()
                .zip(final_statuses.iter().copied())
                .collect::<Vec<_>>(),
            &spots_by_time,
        ),
    )?;
    std::fs::write(staging.path("quality.csv"), quality_csv(&quality))?;
    let corrected = corrected::write_daily(
        &staging.path("corrected"),
        series,
        &applied,
        &settings.station_info,
    )?;
    let plot_data = plot::PlotData {
        station: series.station.clone(),
        sensor: series.sensor.clone(),
        spots: baselines
            .iter()
            .map(|b| {
                let variometer = spots_by_time
                    .get(&b.t_ns)
                    .map_or([f64::NAN; 3], |s| [0, 1, 2].map(|c| s.xyz[c] - b.before[c]));
                plot::SpotPoint {
                    t_ns: b.t_ns,
                    status: b.status,
                    before: b.before,
                    after: b.after,
                    variometer,
                    innovation: b.innovation,
                }
            })
            .collect(),
        final_seq: Some(matrix.seq),
        matrices: matrices.clone(),
        alerts: alerts.clone(),
        difference: difference.unwrap_or_default(),
    };
    let plots = plot::write_all(std::slice::from_ref(&plot_data), &staging.path("plots"))?;
    let written: Vec<PathBuf> = ["calibration.json", "baselines.csv", "quality.csv"]
        .iter()
        .map(|n| out.join(n))
        .chain(corrected.iter().map(|p| {
            out.join("corrected")
                .join(p.file_name().expect("a file name"))
        }))
        .chain(
            plots
                .iter()
                .map(|p| out.join("plots").join(p.file_name().expect("a file name"))),
        )
        .collect();
    staging.commit()?;
    let mut written = written;
    if let (Some(partial), Some(path)) = (&partial_record, &settings.record) {
        std::fs::rename(partial, path)
            .with_context(|| format!("cannot move {} into place", path.display()))?;
        written.push(path.clone());
    }
    Ok(RunOutcome {
        matrix,
        diagnostic,
        matrices,
        baselines,
        final_status: final_statuses,
        warnings,
        excursion_limit_nt: settings.calibrator.fit.max_excursion_uncertainty_nt(),
        adopted,
        alerts,
        quality,
        reference,
        report,
        written,
    })
}

/// What `correct` wrote, and the warnings of loading its input.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrectOutcome {
    /// The files written.
    pub written: Vec<PathBuf>,
    /// The warnings the command ends with.
    pub warnings: Vec<String>,
}

/// Applies a known calibration to a variometer series, writing `corrected/` into `out`.
///
/// # Errors
/// An output could not be written, or the input's warnings with `--strict`.
pub fn correct(
    series: &VariometerSeries,
    calibration: &AppliedCalibration,
    info: &StationInfo,
    out: &Path,
    strictness: Strictness,
) -> Result<CorrectOutcome> {
    check_strict(strictness, &series.warnings)?;
    let staging = Staging::new(out)?;
    let written = corrected::write_daily(&staging.path("corrected"), series, calibration, info)?;
    let written = written
        .iter()
        .map(|p| {
            out.join("corrected")
                .join(p.file_name().expect("a file name"))
        })
        .collect();
    staging.commit()?;
    Ok(CorrectOutcome {
        written,
        warnings: series.warnings.clone(),
    })
}

/// Reads `calibration.json` (or another tool's file holding at least `matrix` and `offset`).
///
/// # Errors
/// The file cannot be read or is malformed; the error names it.
pub fn read_calibration(path: &Path) -> Result<AppliedCalibration> {
    let text = crate::sources::read_text(path)?;
    calibration_file::read(&text).with_context(|| format!("{}", path.display()))
}
