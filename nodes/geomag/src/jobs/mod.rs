//! The jobs observatory staff run first: `run` (the pipeline on files), `demo` (the paper's
//! case study, simulated) and `correct` (apply a known calibration). All nodes run in one
//! process on the embedded bus.

mod commands;
pub mod report;

pub use commands::{correct_files, demo, run_files, CorrectFlags, DemoFlags, RunFlags};

use crate::inputs::files::Strictness;
use crate::inputs::spots::SpotSeries;
use crate::inputs::variometer::VariometerSeries;
use crate::node::calibrate::{self, CalibrateConfig, Report};
use crate::node::record::{self, RecordConfig};
use crate::node::support::feeder::{self, Pace};
use crate::outputs::baselines_csv::{self, BaselineRow};
use crate::outputs::calibration_json::{AppliedCalibration, CalibrationFile, ReferenceComparison};
use crate::outputs::corrected::{self, StationInfo};
use crate::outputs::{
    blv, BASELINES_CSV, CALIBRATION_JSON, CORRECTED_DIR, CORRECTED_MINUTE_DIR, IMAGCDF_DIR,
    PLOTS_DIR, QUALITY_CSV,
};
use crate::outputs::{quality_csv, states_csv, uncertainty, Staging, STATES_CSV};
use crate::plot;
use anyhow::{bail, Context, Result};
use geomag_bus::{Inbox, Overflow, Retention};
use geomag_calibration::adopted::{self, Adoption, FinalStatus};
use geomag_calibration::feed::{batches, merged, with_events};
use geomag_calibration::state_space::{Track, STARTUP_SPOTS};
use geomag_calibration::{
    daily_delta_f, daily_quality, delta_f, AdoptionModel, Calibrator, CalibratorSettings,
    DailyQuality, PiecewiseBaseline,
};
use geomag_messages::keys::CalibrationStream;
use geomag_messages::{
    codec, AbsoluteSpot, Alert, BaselinePoint, BaselineStatus, CalibrationMatrix, CorrectedBatch,
    Diagnostic, Estimator, Model, OperatorEvent, Topic, VariometerSample,
};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Samples per published batch in the jobs (well under the lateness at 1 Hz).
pub const JOB_BATCH: usize = 60;

/// Settings of a run.
#[derive(Debug, Clone)]
pub struct RunSettings {
    /// The calibration node's settings (`run` defaults to `--window all`); its F pier
    /// correction is replaced by the run's ([`RunSettings::pier_correction`], else the DI
    /// readings').
    pub calibrator: CalibratorSettings,
    /// `--pier-correction`: the F pier correction of the DI readings, the corrected field and
    /// ΔF; `None`: the DI readings' own (0 without readings).
    pub pier_correction: Option<f64>,
    /// The adopted baseline model.
    pub adopt: AdoptionModel,
    /// Header metadata for the corrected files.
    pub station_info: StationInfo,
    /// Record every topic to this MCAP file.
    pub record: Option<PathBuf>,
    /// Whether warnings are errors (`--strict`).
    pub strictness: Strictness,
    /// Whether to write `imagcdf/` (`--imagcdf`).
    pub imagcdf: bool,
    /// Publication date and day coverage, level, claim and span of the IAGA-2002 and ImagCDF
    /// files.
    pub publish: crate::outputs::imagcdf::CdfOptions,
    /// corrected/ applies what the node streamed (`--as-streamed`), not the span's estimate.
    pub as_streamed: bool,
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
    /// The operator events of the run (`--events`), in time order.
    pub events: Vec<OperatorEvent>,
    /// INTERMAGNET checks per UTC day.
    pub quality: Vec<DailyQuality>,
    /// Corrected minus reference.
    pub reference: Option<ReferenceComparison>,
    /// The node's counters.
    pub report: Report,
    /// Per UTC day, the largest 1σ (nT) of the corrected X, Y, Z (`uncertainty/`); empty when
    /// none was written.
    pub uncertainty_daily_max: BTreeMap<i64, [f64; 3]>,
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
    /// X, Y, Z of each sample as the node streamed it on the corrected topic, by time (only
    /// when asked: `run --as-streamed`).
    streamed: HashMap<i64, [f64; 3]>,
}

/// Publishes the inputs merged in data-time order into a calibration node on the embedded bus
/// and collects what it publishes (the corrected stream too with `streamed`); with `record`, a
/// recorder writes every topic there.
async fn calibrate_on_embedded_bus(
    series: &VariometerSeries,
    (spots, events): (&[AbsoluteSpot], &[OperatorEvent]),
    settings: &CalibratorSettings,
    record: Option<&Path>,
    streamed: bool,
) -> Result<NodeOutputs> {
    let session = geomag_bus::open(geomag_bus::args::embedded_config()?).await?;
    let recorder = match record {
        Some(path) => {
            let mut metadata = BTreeMap::new();
            metadata.insert("stations".to_string(), series.station.clone());
            metadata.insert("configuration".to_string(), format!("{settings:?}"));
            let config = RecordConfig {
                metadata,
                ..RecordConfig::whole(path.to_path_buf(), &["geomag/**"])
            };
            Some(record::start_embedded(&session, config).await?)
        }
        None => None,
    };
    let mut outputs = vec![format!(
        "geomag/{}/calibration/{}/*",
        series.station, series.sensor
    )];
    if streamed {
        outputs.push(format!(
            "geomag/{}/corrected/{}",
            series.station, series.sensor
        ));
    }
    let collector = Inbox::subscribe(&session, &outputs, 1 << 20, Overflow::Block).await?;
    let config = CalibrateConfig {
        stations: series.station.clone(),
        calibrator: settings.clone(),
        overflow: Overflow::Block,
        // A job's result depends on its input only.
        variometer_silent_after: None,
        // The embedded bus holds no other calibration node to yield to.
        claim_wait: std::time::Duration::ZERO,
        ..CalibrateConfig::default()
    };
    let node = calibrate::start_embedded(&session, config).await?;
    let records = job_records(series, spots, events);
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
    let mut streamed = HashMap::new();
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
            Topic::Corrected { .. } => {
                let batch: CorrectedBatch = codec::decode(&received.payload)?;
                streamed.extend(batch.samples.iter().map(|s| (s.t_ns, s.xyz)));
            }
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
        streamed,
    })
}

fn compare_with_reference(
    record: &corrected::Corrected,
    reference: &[VariometerSample],
) -> Option<ReferenceComparison> {
    let by_time: HashMap<i64, [f64; 3]> = reference.iter().map(|s| (s.t_ns, s.uvw)).collect();
    let (mut sq, mut max, mut n) = ([0.0f64; 3], [0.0f64; 3], 0usize);
    for (t, v) in record.times_ns.iter().zip(&record.values) {
        let Some(r) = by_time.get(t) else {
            continue;
        };
        let x = [v[0], v[1], v[2]];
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

/// A job's inputs as its sources publish them: batches of [`JOB_BATCH`] samples and the spots,
/// merged in data time, and the operator events, each before the first record after it.
fn job_records(
    series: &VariometerSeries,
    spots: &[AbsoluteSpot],
    events: &[OperatorEvent],
) -> impl Iterator<Item = geomag_calibration::feed::Record> {
    with_events(
        merged(
            batches(
                series.samples.iter().copied(),
                JOB_BATCH,
                &series.station,
                &series.sensor,
            ),
            spots.iter().cloned(),
        ),
        events,
    )
    .into_iter()
}

/// The calibration node's state machine alone on the same inputs in the same batches as the
/// node of [`run`], flushed: what it publishes is the node's (deterministic), and what it keeps
/// can be asked afterwards.
fn state_machine_on(
    series: &VariometerSeries,
    (spots, events): (&[AbsoluteSpot], &[OperatorEvent]),
    settings: &CalibratorSettings,
) -> Calibrator {
    let mut node = Calibrator::new(settings.clone());
    let mut scratch = Vec::new();
    for record in job_records(series, spots, events) {
        node.on_record(record, &mut scratch);
        scratch.clear();
    }
    node.flush(&mut scratch);
    node
}

/// The state estimate over the whole span, smoothed: the state machine run once more keeping
/// its whole history. `None` when it never started.
fn state_track(
    series: &VariometerSeries,
    inputs: (&[AbsoluteSpot], &[OperatorEvent]),
    settings: &CalibratorSettings,
) -> Option<Track> {
    let settings = CalibratorSettings {
        keep_state_history: true,
        ..settings.clone()
    };
    state_machine_on(series, inputs, &settings).track(&series.station, &series.sensor)
}

/// The final matrix `estimator` reaches on the same inputs and settings (what the node of a
/// [`run`] with it would end with).
pub fn final_matrix(
    series: &VariometerSeries,
    spots: &[AbsoluteSpot],
    settings: &CalibratorSettings,
    estimator: Estimator,
) -> Option<CalibrationMatrix> {
    let settings = CalibratorSettings {
        estimator,
        ..settings.clone()
    };
    state_machine_on(series, (spots, &[]), &settings)
        .current_matrix(&series.station, &series.sensor)
        .cloned()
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
            "{} full matrices (seq {} to {}) were published with an excursion uncertainty over the limit of {limit} nT at ±{} nT (the last: {:.2} nT): the field at the spots varied too little to determine them well; each was the best available",
            over.len(),
            first.seq,
            last.seq,
            fit.excursion_nt(),
            last.worst_excursion_uncertainty()
        ));
    }
    // Published outside the plausible range, though within 3 SE of it: poorly determined.
    let doubtful: Vec<(&CalibrationMatrix, Vec<geomag_calibration::Doubt>)> = matrices
        .iter()
        .filter(|m| m.model == Model::Full)
        .filter_map(
            |m| match geomag_calibration::plausibility(&m.matrix, &m.covariance) {
                geomag_calibration::Plausibility::Doubtful(doubts) => Some((m, doubts)),
                _ => None,
            },
        )
        .collect();
    if let Some((last, doubts)) = doubtful.last() {
        let what: Vec<String> = doubts.iter().map(ToString::to_string).collect();
        warnings.push(format!(
            "{} full matrices were published outside the plausible range of a variometer by less than 3 standard errors (poorly determined, not implausible); the last (seq {}): {}",
            doubtful.len(),
            last.seq,
            what.join("; ")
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
    (spots, events): (&SpotSeries, &[OperatorEvent]),
    reference: Option<&[VariometerSample]>,
    settings: &RunSettings,
    out: &Path,
) -> Result<RunOutcome> {
    let mut input_warnings: Vec<String> = series
        .warnings
        .iter()
        .chain(&spots.warnings)
        .cloned()
        .collect();
    // One F pier correction for the corrected field, ΔF and the spots: the flag, else the DI
    // readings' own.
    let (pier_correction, pier_warning) = spots.pier_correction(settings.pier_correction);
    input_warnings.extend(pier_warning);
    let settings = &RunSettings {
        calibrator: CalibratorSettings {
            f_pier_correction_nt: pier_correction.unwrap_or(0.0),
            ..settings.calibrator.clone()
        },
        ..settings.clone()
    };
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
        (spots, events),
        &settings.calibrator,
        partial_record.as_deref(),
        settings.as_streamed,
    )
    .await;
    let NodeOutputs {
        matrices,
        baselines: node_baselines,
        diagnostics,
        alerts,
        report,
        streamed,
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

    let breaks = adopted::breaks(&series.samples, (spots, events), &matrix, &alerts);
    let spots_by_time: HashMap<i64, &AbsoluteSpot> = spots.iter().map(|s| (s.t_ns, s)).collect();
    let Adoption {
        baselines,
        final_status: final_statuses,
        spots: adopted_spots,
        adopted,
    } = adopted::adopt(node_baselines, spots, &matrix, &breaks, settings.adopt)?;
    let times_used: Vec<i64> = adopted_spots.iter().map(|s| s.t_ns).collect();
    let values_used: Vec<[f64; 3]> = adopted_spots.iter().map(|s| s.after).collect();
    let mut quality = daily_quality(&times_used, &values_used, &adopted);
    let mut warnings = input_warnings.to_vec();
    let track = match settings.calibrator.estimator {
        Estimator::Window => None,
        Estimator::State
            if matches!(
                matrix.refusal,
                Some(geomag_messages::Refusal::Implausible { .. })
            ) =>
        {
            warnings.push(
                "the state estimate is implausible for a variometer (see the refusal): corrected/ applies the final offsets-only matrix and the adopted baseline, and no states.csv is written".to_string(),
            );
            None
        }
        Estimator::State => {
            let track = state_track(series, (spots, events), &settings.calibrator);
            if track.is_none() {
                warnings.push(format!(
                    "the state estimate never started (it needs {STARTUP_SPOTS} covered spots): corrected/ applies the final offsets-only matrix and the adopted baseline, and no states.csv is written"
                ));
            }
            track
        }
    };
    let applied = AppliedCalibration {
        matrix: matrix.matrix,
        offset: matrix.offset,
        adopted: Some(adopted.clone()),
        f_pier_correction_nt: settings.calibrator.f_pier_correction_nt,
        seq: Some(matrix.seq),
        station: Some(series.station.clone()),
        sensor: Some(series.sensor.clone()),
        variometer_reference: matrix.variometer_reference,
        states: track.clone(),
        covariance: Some(matrix.covariance)
            .filter(|c| c.iter().flatten().flatten().all(|x| x.is_finite())),
        temperature: geomag_calibration::calibrator::temperature_terms(&matrix),
        temperature_gap_ns: settings.calibrator.temperature_gap_ns,
    };
    // The per-sample uncertainty is the whole span's estimate's: none for what was streamed.
    let uncertainty = (!settings.as_streamed)
        .then(|| uncertainty::per_minute(&series.samples, &applied, &settings.publish))
        .flatten();
    let uncertainty_daily_max = uncertainty
        .as_ref()
        .map(uncertainty::daily_max)
        .unwrap_or_default();
    let corrected_field = if settings.as_streamed {
        corrected::streamed(series, &applied, &settings.station_info, &streamed)
    } else {
        corrected::field(series, &applied, &settings.station_info)
    };
    // ΔF of the corrected record, per day with spots.
    let delta_f_nt: Vec<f64> = corrected_field
        .values
        .iter()
        .map(|v| delta_f(&[v[0], v[1], v[2]], v[3]))
        .collect();
    let delta_f_by_day = daily_delta_f(&corrected_field.times_ns, &delta_f_nt);
    for day in &mut quality {
        if let Some(d) = delta_f_by_day.get(&day.day_ns) {
            day.delta_f_nt = *d;
        }
    }
    let rows_xyzf = || {
        corrected_field
            .times_ns
            .iter()
            .copied()
            .zip(corrected_field.values.iter().copied())
    };
    let difference = reference
        .map(|r| plot::difference_series(rows_xyzf().map(|(t, v)| (t, [v[0], v[1], v[2]])), r));
    // Drawn beside the difference, so only with a reference.
    let delta_f = match reference {
        Some(_) => plot::delta_f_series(rows_xyzf()),
        None => Vec::new(),
    };
    let reference = reference.and_then(|r| compare_with_reference(&corrected_field, r));
    // A spot's observed baseline: under the state estimate, the b(t) it implies.
    let observed: Vec<blv::Observed> = adopted_spots
        .iter()
        .map(|spot| {
            let xyz = spots_by_time[&spot.t_ns].xyz;
            blv::Observed {
                t_ns: spot.t_ns,
                xyz: match &track {
                    Some(track) => adopted::observed_under_state(track, &xyz, spot),
                    None => spot.after,
                },
                f: spots_by_time
                    .get(&spot.t_ns)
                    .map_or(f64::NAN, |s| s.f - scalar_at(&series.samples, spot.t_ns)),
            }
        })
        .collect();
    let blv_delta_f: BTreeMap<i64, f64> = delta_f_by_day
        .iter()
        .map(|(day, [mean, _])| (*day, *mean))
        .collect();
    let annual_means = annual_means(&corrected_field);
    let mut blv_comments = match &track {
        Some(track) => blv::state_comments(track),
        None => blv::comments(matrix.seq, &matrix.matrix, &settings.adopt.name()),
    };
    if let Some(largest) = uncertainty_daily_max
        .values()
        .copied()
        .reduce(|a, b| [0, 1, 2].map(|c| a[c].max(b[c])))
    {
        blv_comments.push(format!(
            "Uncertainty of the corrected data (1 sigma of the calibration applied, largest over the run, per minute in uncertainty/): X {:.3} Y {:.3} Z {:.3} nT.",
            largest[0], largest[1], largest[2]
        ));
    }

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
        uncertainty_daily_max: &uncertainty_daily_max,
    };
    staging.write(
        CALIBRATION_JSON,
        &(serde_json::to_string_pretty(&file.to_json())? + "\n"),
    )?;
    let mut rows: Vec<BaselineRow> = baselines
        .iter()
        .zip(&final_statuses)
        .map(|(b, f)| BaselineRow::new(b, spots_by_time.get(&b.t_ns).map(|s| &s.xyz), Some(*f)))
        .collect();
    baselines_csv::mark_events(&mut rows, events);
    staging.write(BASELINES_CSV, &baselines_csv::to_csv(&rows))?;
    staging.write(QUALITY_CSV, &quality_csv::to_csv(&quality))?;
    if let Some(track) = &track {
        staging.write(STATES_CSV, &states_csv::to_csv(track))?;
    }
    let publish = &settings.publish;
    let corrected =
        corrected::write_daily(&staging.path(CORRECTED_DIR), &corrected_field, publish)?;
    let corrected_minute = corrected::write_minutes(
        &staging.path(CORRECTED_MINUTE_DIR),
        &corrected_field,
        publish,
    )?;
    let imagcdf_files = if settings.imagcdf {
        corrected::write_imagcdf(&staging.path(IMAGCDF_DIR), &corrected_field, publish)?
    } else {
        Vec::new()
    };
    let uncertainty_files = match &uncertainty {
        Some(minutes) => uncertainty::write_daily(
            &staging.path(uncertainty::UNCERTAINTY_DIR),
            &series.station,
            minutes,
        )?,
        None => Vec::new(),
    };
    let baseline_files = blv::write(
        &staging.path(""),
        &blv::Baselines {
            station: &series.station,
            observed: &observed,
            adopted: match &track {
                Some(track) => blv::Adopted::States(track),
                None => blv::Adopted::Pieces(&adopted),
            },
            span_ns: (
                series.samples.first().map_or(0, |s| s.t_ns),
                series.samples.last().map_or(0, |s| s.t_ns),
            ),
            has_scalar: series.samples.iter().any(|s| s.f.is_finite()),
            delta_f_by_day: &blv_delta_f,
            annual_means: &annual_means,
            comments: &blv_comments,
        },
    )?;
    let plot_data = plot::PlotData {
        station: series.station.clone(),
        sensor: series.sensor.clone(),
        spots: rows,
        final_seq: Some(matrix.seq),
        matrices: matrices.clone(),
        alerts: alerts.clone(),
        difference: difference.unwrap_or_default(),
        delta_f,
        events: events.to_vec(),
    };
    let plots = plot::write_all(std::slice::from_ref(&plot_data), &staging.path(PLOTS_DIR))?;
    let written: Vec<PathBuf> = [CALIBRATION_JSON, BASELINES_CSV, QUALITY_CSV]
        .iter()
        .chain(track.as_ref().map(|_| &STATES_CSV))
        .map(|n| out.join(n))
        .chain(
            baseline_files
                .iter()
                .chain(&corrected)
                .chain(&corrected_minute)
                .chain(&imagcdf_files)
                .chain(&uncertainty_files)
                .chain(&plots)
                .map(|p| staging.final_path(p)),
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
        events: events.to_vec(),
        quality,
        reference,
        report,
        uncertainty_daily_max,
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
    imagcdf: bool,
    publish: &crate::outputs::imagcdf::CdfOptions,
) -> Result<CorrectOutcome> {
    check_strict(strictness, &series.warnings)?;
    let staging = Staging::new(out)?;
    let record = corrected::field(series, calibration, info);
    let mut written = corrected::write_daily(&staging.path(CORRECTED_DIR), &record, publish)?;
    written.extend(corrected::write_minutes(
        &staging.path(CORRECTED_MINUTE_DIR),
        &record,
        publish,
    )?);
    if imagcdf {
        written.extend(corrected::write_imagcdf(
            &staging.path(IMAGCDF_DIR),
            &record,
            publish,
        )?);
    }
    if let Some(minutes) = uncertainty::per_minute(&series.samples, calibration, publish) {
        written.extend(uncertainty::write_daily(
            &staging.path(uncertainty::UNCERTAINTY_DIR),
            &series.station,
            &minutes,
        )?);
    }
    let written = written.iter().map(|p| staging.final_path(p)).collect();
    staging.commit()?;
    let mut warnings = series.warnings.clone();
    warnings.extend(missing_temperature_warnings(series, calibration));
    Ok(CorrectOutcome { written, warnings })
}

/// What `correct` says when the calibration has a temperature term and the record lacks its
/// temperature at some samples (there the term adds nothing: the field as at T_ref).
fn missing_temperature_warnings(
    series: &VariometerSeries,
    calibration: &AppliedCalibration,
) -> Vec<String> {
    if !calibration.has_temperature_terms() || series.samples.is_empty() {
        return Vec::new();
    }
    let held = calibration.temperatures(&series.samples);
    let last = series.samples.last().map_or(0, |s| s.t_ns);
    let terms = calibration.temperature_at(last);
    geomag_calibration::state_space::TEMPERATURE_NAMES
        .iter()
        .enumerate()
        .filter(|(j, _)| terms.reference[*j].is_some())
        .filter_map(|(j, name)| {
            let missing = held.iter().filter(|t| !t[j].is_finite()).count();
            (missing > 0).then(|| {
                let k = [0, 1, 2].map(|c| terms.coefficient[c][j]);
                format!(
                    "the calibration has a {name} temperature term (X {:.3}, Y {:.3}, Z {:.3} nT/°C) but {missing} of the record's {} samples have no {name} temperature within the temperature gap: those are corrected without it (as at T_ref)",
                    k[0],
                    k[1],
                    k[2],
                    series.samples.len()
                )
            })
        })
        .collect()
}

/// The scalar F of the record at `t_ns`, linear between the samples either side (NaN when one
/// lacks F or the instant is outside the record).
fn scalar_at(samples: &[VariometerSample], t_ns: i64) -> f64 {
    let after = samples.partition_point(|s| s.t_ns < t_ns);
    match (samples.get(after.wrapping_sub(1)), samples.get(after)) {
        (_, Some(b)) if b.t_ns == t_ns => b.f,
        (Some(a), Some(b)) => {
            let w = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
            a.f + w * (b.f - a.f)
        }
        _ => f64::NAN,
    }
}

/// Annual means of H = |X, Y| and F = |X, Y, Z| of the corrected field, per year (nT).
fn annual_means(field: &corrected::Corrected) -> BTreeMap<i64, (f64, f64)> {
    let mut sums: BTreeMap<i64, (f64, f64, u64)> = BTreeMap::new();
    for (t, v) in field.times_ns.iter().zip(&field.values) {
        let (h, f) = (
            v[0].hypot(v[1]),
            (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt(),
        );
        if h.is_finite() && f.is_finite() {
            let year = geomag_messages::time::Civil::from_nanos(*t).year;
            let entry = sums.entry(year).or_insert((0.0, 0.0, 0));
            entry.0 += h;
            entry.1 += f;
            entry.2 += 1;
        }
    }
    sums.into_iter()
        .map(|(year, (h, f, n))| (year, (h / n as f64, f / n as f64)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomag_calibration::simulate::Scenario;

    /// A published full matrix 6° non-orthogonal with an SE near 1° (poorly determined) is
    /// named among the run's warnings with its value, SE and bound.
    #[test]
    fn a_doubtful_matrix_is_named_among_the_warnings() {
        let scenario = Scenario::paper_case(3);
        let settings = geomag_calibration::FitSettings::new();
        let fitted = geomag_calibration::fit(&scenario.spot_pairs(), None, &settings).unwrap();
        let mut matrix = fitted.to_message("SIM", "LEMI025", 7, scenario.start_ns, Vec::new());
        matrix.matrix = geomag_calibration::decompose::compose(&geomag_messages::Decomposition {
            scale: [1.0; 3],
            alpha_deg: 0.0,
            beta_deg: 0.0,
            gamma_deg: 0.0,
            non_orthogonality_deg: [6.0, 0.0, 0.0],
            reflection: false,
        });
        let sd = 1f64.to_radians();
        matrix.covariance = [0, 1, 2].map(|_| {
            let mut c = [[0.0; 4]; 4];
            for (k, row) in c.iter_mut().enumerate() {
                row[k] = if k < 3 { sd * sd } else { 1.0 };
            }
            c
        });
        let warnings = run_warnings(&[matrix], &[], &settings, 0);
        let doubt = warnings
            .iter()
            .find(|w| w.contains("plausible range"))
            .unwrap_or_else(|| panic!("{warnings:?}"));
        assert!(doubt.contains("(seq 7)"), "{doubt}");
        assert!(
            doubt.contains("non-orthogonality (U, V) 6.0000°") && doubt.contains("bound 5°"),
            "{doubt}"
        );
    }
}
