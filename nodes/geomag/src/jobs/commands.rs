//! The file commands' flags and what each does with them: `run`, `correct`, `demo`.

use super::{RunOutcome, RunSettings};
use crate::flag::Instant;
use crate::inputs::files::{self, Strictness};
use crate::inputs::readings::{evaluate_reading, to_usgs, Evaluated, Frame};
use crate::inputs::sources;
use crate::inputs::spots::SpotSeries;
use crate::inputs::variometer::{self, VariometerSeries};
use crate::node::calibrate::FitFlags;
use crate::outputs::corrected::{StationFlags, StationInfo};
use crate::outputs::level::Level;
use crate::outputs::{LevelFlags, PublishFlags};
use anyhow::{bail, Result};
use clap::Args;
use geomag_calibration::simulate::Scenario;
use geomag_calibration::theodolite::{scenario_readings, ReadingNoise, Technique, Theodolite};
use geomag_calibration::{AdoptionModel, CalibratorSettings, Window};
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_SECOND};
use geomag_messages::{CalibrationMatrix, Estimator, Model};
use std::path::{Path, PathBuf};

/// Flags of `geomag run`.
#[derive(Debug, Clone, Args)]
pub struct RunFlags {
    /// Variometer record: IAGA-2002 or variometer CSV files, a directory of them (.sec, .min,
    /// .csv) or a quoted glob; repeatable. The files are joined by time into one record.
    #[arg(long, required = true, value_name = "FILE|DIR|GLOB")]
    pub variometer: Vec<PathBuf>,
    /// Spot-value CSV files or DI-flux reading files (USGS JSON, MagPy DI text: evaluated
    /// with the variometer record), a directory of them or a quoted glob; repeatable.
    #[arg(long, required = true, value_name = "FILE|DIR|GLOB")]
    pub absolutes: Vec<PathBuf>,
    /// Reference: definitive X, Y, Z of a correctly installed variometer (IAGA-2002 or CSV).
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Operator events (maintenance the operator knows of): a CSV `time,kind,components,note`,
    /// kind `jump`, `relevel` or `replace`, components `x`, `y`, `z` in any combination or
    /// `all` (empty: all). Each re-opens what its kind may have changed at its instant.
    #[arg(long, value_name = "FILE")]
    pub events: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Fit window: a duration or `all`.
    #[arg(long, default_value = "all", value_name = "DURATION|all")]
    pub window: Window,
    /// Adopted baseline: constant or poly:N.
    #[arg(long, default_value = "constant")]
    pub adopt: AdoptionModel,
    /// Sensor id.
    #[arg(long, default_value = "variometer")]
    pub sensor: String,
    /// The fit's rules.
    #[command(flatten)]
    pub fit: FitFlags,
    /// Record every topic of the run to this MCAP file.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// The station, strictness and publication.
    #[command(flatten)]
    pub products: ProductFlags,
    /// corrected/ applies, at each sample, what the calibration node streamed for these
    /// inputs (the filtered estimate under `state`; the matrices in use, drift lines included,
    /// under `window`) instead of the whole span's estimate (the smoother; the final matrix
    /// and adopted baseline). Level 2 only.
    #[arg(long)]
    pub as_streamed: bool,
    /// First instant of the corrected time series written (inclusive), ISO-8601 UTC. Limits
    /// the outputs (corrected/, corrected-minute/, imagcdf/), not the inputs: the estimate
    /// and the one-minute filter use the whole record and every absolute.
    #[arg(long, value_name = "ISO-8601")]
    pub start: Option<Instant>,
    /// End of the corrected time series written (exclusive), ISO-8601 UTC.
    #[arg(long, value_name = "ISO-8601")]
    pub end: Option<Instant>,
}

impl TryFrom<&RunFlags> for RunSettings {
    type Error = anyhow::Error;
    fn try_from(flags: &RunFlags) -> Result<Self> {
        let level = flags.products.level.level(Some(Level::Provisional));
        if flags.as_streamed && level > Some(Level::Provisional) {
            bail!(
                "--as-streamed applies what the node streamed in real time, adjusted data (level 2); a quasi-definitive or definitive file (--publication-level 3 or 4) applies the whole span's estimate: drop --as-streamed"
            );
        }
        let span = match (flags.start, flags.end) {
            (None, None) => None,
            (start, end) => {
                let (start, end) = (
                    start.map_or(i64::MIN, |t| t.0),
                    end.map_or(i64::MAX, |t| t.0),
                );
                if start >= end {
                    bail!("--start must be before --end");
                }
                Some((start, end))
            }
        };
        let publish = flags.products.publication()?;
        Ok(RunSettings {
            calibrator: CalibratorSettings {
                window: flags.window,
                ..CalibratorSettings::try_from(&flags.fit)?
            },
            pier_correction: flags.fit.pier_correction,
            adopt: flags.adopt,
            station_info: flags.products.station_flags.info(),
            record: flags.record.clone(),
            strictness: flags.products.strictness(),
            imagcdf: flags.products.imagcdf,
            publish: crate::outputs::imagcdf::CdfOptions { span, ..publish },
            as_streamed: flags.as_streamed,
        })
    }
}

/// Flags of `geomag correct`.
#[derive(Debug, Clone, Args)]
pub struct CorrectFlags {
    /// Variometer record: IAGA-2002 or variometer CSV files, a directory of them (.sec, .min,
    /// .csv) or a quoted glob; repeatable.
    #[arg(long, required = true, value_name = "FILE|DIR|GLOB")]
    pub variometer: Vec<PathBuf>,
    /// calibration.json (needs at least `matrix` and `offset`).
    #[arg(long)]
    pub calibration: PathBuf,
    /// A run's states.csv (`--estimator state`): apply its smoothed estimate through time, as
    /// `run` did, instead of the calibration's matrix and adopted baseline (F's pier
    /// correction still comes from the calibration).
    #[arg(long, value_name = "FILE")]
    pub states: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// The station, strictness and publication.
    #[command(flatten)]
    pub products: ProductFlags,
}

/// The flags `run` and `correct` share: the station the products name, how strict the job
/// is, and how the corrected field is published.
#[derive(Debug, Clone, Args)]
pub struct ProductFlags {
    /// Station id (default: the IAGA Code of the file, else XXX).
    #[arg(long)]
    pub station: Option<String>,
    /// Station metadata.
    #[command(flatten)]
    pub station_flags: StationFlags,
    /// Warnings are errors: a record's dropped rows or overlapping files (and, for `run`, no
    /// full matrix or most spots uncovered) end the job with exit status 1 and nothing
    /// written.
    #[arg(long)]
    pub strict: bool,
    /// Also write the corrected field as ImagCDF 1.3 files, one per UTC day (1-s and
    /// one-minute), into `imagcdf/`.
    #[arg(long)]
    pub imagcdf: bool,
    /// Publication date and day coverage.
    #[command(flatten)]
    pub publish: PublishFlags,
    /// Publication level (default 2, adjusted) and standard claim.
    #[command(flatten)]
    pub level: LevelFlags,
}

impl ProductFlags {
    /// The strictness `--strict` asks for.
    fn strictness(&self) -> Strictness {
        if self.strict {
            Strictness::Strict
        } else {
            Strictness::Tolerant
        }
    }

    /// The publication options, at `level` unless `--publication-level` says otherwise.
    fn publication(&self) -> Result<crate::outputs::imagcdf::CdfOptions> {
        self.level
            .apply(self.publish.options()?, Some(Level::Provisional))
    }
}

/// Flags of `geomag demo`.
#[derive(Debug, Clone, Args)]
pub struct DemoFlags {
    /// Output directory.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Seed of the simulated session.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Length of the simulated session in days (1 to 366).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(i64).range(1..=366))]
    pub days: i64,
    /// The session recording (default DIR/session.mcap).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// The absolute measurements: `autodif` (spot values with AutoDIF scatter) or `di`
    /// (DI-flux readings simulated from a theodolite's geometry every 30 min, evaluated by
    /// the residual method; DIR gets di-readings.json, readings.json and spots.csv).
    #[arg(long, default_value = "autodif", value_parser = ["autodif", "di"])]
    pub absolutes: String,
    /// The estimator whose results the outputs hold: `window` (the paper's method) or `state`;
    /// the report ends with one line for each.
    #[arg(long, default_value = "window", value_name = "window|state")]
    pub estimator: Estimator,
    /// The publication date written in the files (YYYY-MM-DD; default: SOURCE_DATE_EPOCH
    /// when set, else the day the files are written).
    #[arg(long, value_name = "DATE")]
    pub publication_date: Option<String>,
}

/// Runs `geomag run`: reads the inputs, runs the pipeline, writes the outputs.
///
/// # Errors
/// Bad settings, unreadable or malformed inputs, a failed node, or (with `--strict`) warnings.
pub async fn run_files(flags: RunFlags) -> Result<RunOutcome> {
    let settings = RunSettings::try_from(&flags)?;
    let strictness = settings.strictness;
    let series = variometer::load_variometer(
        &flags.variometer,
        flags.products.station.as_deref(),
        &flags.sensor,
        strictness,
    )?;
    let spots = crate::inputs::readings::load_absolutes(
        &flags.absolutes,
        &series,
        "absolute",
        flags.fit.pier_correction,
        strictness,
    )?;
    let reference = match &flags.reference {
        Some(path) => Some(
            variometer::load_variometer_file(path, Some(&series.station), "reference", strictness)?
                .samples,
        ),
        None => None,
    };
    let events = match &flags.events {
        Some(path) => {
            let text = files::read_text(path)?;
            geomag_formats::csv::read_events(&text, &series.station, &series.sensor)
                .map_err(|e| anyhow::anyhow!(e.in_file(path)))?
        }
        None => Vec::new(),
    };
    super::run(
        &series,
        (&spots, &events),
        reference.as_deref(),
        &settings,
        &flags.out,
    )
    .await
}

/// Runs `geomag correct`.
///
/// # Errors
/// An unreadable calibration or record, or (with `--strict`) warnings.
pub fn correct_files(flags: CorrectFlags) -> Result<super::CorrectOutcome> {
    let mut calibration = crate::outputs::calibration_json::read_file(&flags.calibration)?;
    if let Some(path) = &flags.states {
        calibration.states = Some(crate::outputs::states_csv::read(path)?);
    }
    let strictness = flags.products.strictness();
    let series = variometer::load_variometer(
        &flags.variometer,
        flags.products.station.as_deref(),
        "variometer",
        strictness,
    )?;
    super::correct(
        &series,
        &calibration,
        &flags.products.station_flags.info(),
        &flags.out,
        strictness,
        flags.products.imagcdf,
        &flags.products.publication()?,
    )
}

/// Runs `geomag demo`: returns the outcome and the report text.
///
/// # Errors
/// A failed node or an output that cannot be written.
pub async fn demo(flags: DemoFlags) -> Result<(RunOutcome, String)> {
    let mut scenario = sources::scenario(flags.seed, "SIM", "LEMI025", "autodif");
    scenario.duration_ns = flags.days * NANOS_PER_DAY;
    let series = VariometerSeries {
        station: scenario.station.clone(),
        sensor: scenario.sensor.clone(),
        samples: scenario.variometer_samples().collect(),
        iaga: None,
        description: "simulated LEMI-025-like variometer".to_string(),
        warnings: Vec::new(),
    };
    let reference: Vec<_> = (0..scenario.sample_count())
        .map(|k| scenario.reference_sample(k))
        .collect();
    let settings = RunSettings {
        calibrator: CalibratorSettings {
            window: Window::All,
            estimator: flags.estimator,
            ..CalibratorSettings::default()
        },
        pier_correction: None,
        adopt: AdoptionModel::Constant,
        station_info: StationInfo {
            name: Some("Simulated observatory".to_string()),
            latitude: Some("50.098".to_string()),
            longitude: Some("4.595".to_string()),
            elevation: Some("225".to_string()),
        },
        record: Some(
            flags
                .record
                .clone()
                .unwrap_or_else(|| flags.out.join("session.mcap")),
        ),
        strictness: Strictness::Tolerant,
        imagcdf: false,
        as_streamed: false,
        publish: crate::outputs::PublishFlags {
            publication_date: flags.publication_date.clone(),
            partial_days: false,
        }
        .options()?,
    };
    let readings = (flags.absolutes == "di").then(|| simulated_readings(&scenario, &flags.out));
    let spots = SpotSeries {
        spots: match &readings {
            Some(evaluated) => {
                crate::outputs::readings::spots(evaluated, crate::inputs::readings::DI_INSTRUMENT)
            }
            None => scenario.spots(),
        },
        warnings: Vec::new(),
        pier_corrections: readings.as_ref().map_or_else(Vec::new, |evaluated| {
            crate::inputs::readings::pier_corrections(
                evaluated,
                crate::inputs::readings::DI_INSTRUMENT,
            )
        }),
    };
    let mut outcome = super::run(
        &series,
        (&spots, &[]),
        Some(&reference),
        &settings,
        &flags.out,
    )
    .await?;
    if let Some(evaluated) = &readings {
        outcome
            .written
            .extend(write_simulated_readings(&scenario, evaluated, &flags.out)?);
    }
    let truth = geomag_calibration::decompose::decompose(&scenario.variometer.matrix);
    let absolutes = match &readings {
        Some(_) => {
            "DI-flux readings every 30 min (simulated theodolite, evaluated by the residual method)"
        }
        None => "AutoDIF spots every 30 min",
    };
    let mut text = format!(
        "geomag demo: {} days of {} Hz samples from a misoriented LEMI-025-like variometer at {}, {absolutes}, a reference variometer beside it; all nodes on the embedded bus\n",
        scenario.duration_ns / NANOS_PER_DAY,
        NANOS_PER_SECOND / scenario.sample_interval_ns,
        scenario.station
    );
    text.push_str(&crate::jobs::report::render(&outcome, Some(&truth)));
    text.push_str("The two estimators on the same inputs (final matrix; error against the simulated truth at ±200 nT from the session's mean, largest over U, V, W):\n");
    for estimator in [Estimator::Window, Estimator::State] {
        // The run's own estimator ended with the run's matrix; the other runs once more.
        let matrix = if estimator == flags.estimator {
            Some(outcome.matrix.clone())
        } else {
            super::final_matrix(&series, &spots.spots, &settings.calibrator, estimator)
        };
        text.push_str(&estimator_line(
            &scenario,
            &series,
            estimator,
            matrix.as_ref(),
        ));
    }
    Ok((outcome, text))
}

/// One line of the demo's comparison of the estimators.
fn estimator_line(
    scenario: &Scenario,
    series: &VariometerSeries,
    estimator: Estimator,
    matrix: Option<&CalibrationMatrix>,
) -> String {
    let name = match estimator {
        Estimator::Window => "window (the paper's least squares over the session)",
        Estimator::State => "state (Kalman filter, prior and random walks)",
    };
    let Some(m) = matrix.filter(|m| m.model == Model::Full) else {
        return format!("  {name}: no full matrix\n");
    };
    let n = series.samples.len().max(1) as f64;
    let centre = [0, 1, 2].map(|j| series.samples.iter().map(|s| s.uvw[j]).sum::<f64>() / n);
    let end = scenario.start_ns + scenario.duration_ns;
    let offset = scenario.variometer.offset_at(scenario.start_ns, end);
    let error = [0, 1, 2].map(|c| {
        let mut worst = 0.0_f64;
        for j in 0..3 {
            for sign in [-1.0, 1.0] {
                let mut u = centre;
                u[j] += sign * 200.0;
                let estimated = (0..3).map(|i| m.matrix[c][i] * u[i]).sum::<f64>() + m.offset[c];
                let truth = (0..3)
                    .map(|i| scenario.variometer.matrix[c][i] * u[i])
                    .sum::<f64>()
                    + offset[c];
                worst = worst.max((estimated - truth).abs());
            }
        }
        worst
    });
    let [ux, uy, uz] = m.excursion_uncertainty;
    format!(
        "  {name}: {} spots, error X {:.2} Y {:.2} Z {:.2} nT, excursion uncertainty X {ux:.2} Y {uy:.2} Z {uz:.2} nT at ±{} nT\n",
        m.spots_used, error[0], error[1], error[2], m.excursion_nt
    )
}

/// The file the demo's simulated readings are written to (USGS reading JSON).
pub const DI_READINGS_INPUT: &str = "di-readings.json";

/// The demo's DI readings: a null-technique reading every 30 min with an AutoDIF's angle
/// noise, reduced with the station's HEZ variometer (`theodolite::scenario_readings`).
fn simulated_readings(scenario: &Scenario, out: &Path) -> Vec<Evaluated> {
    let noise = ReadingNoise {
        angle_deg: 4e-4,
        residual_nt: 0.1,
    };
    scenario_readings(scenario, &Theodolite::default(), Technique::Null, noise)
        .into_iter()
        .enumerate()
        .map(|(k, reading)| {
            evaluate_reading(
                &out.join(DI_READINGS_INPUT),
                k + 1,
                scenario.station.clone(),
                "A".to_string(),
                reading,
                Frame::File,
                false,
            )
        })
        .collect()
}

/// Writes the readings (as USGS JSON), their evaluation and their spots beside the run's
/// outputs; returns the files written.
fn write_simulated_readings(
    scenario: &Scenario,
    evaluated: &[Evaluated],
    out: &Path,
) -> Result<Vec<PathBuf>> {
    use crate::outputs::readings::{readings_json, spots, spots_csv, READINGS_JSON, SPOTS_CSV};
    let usgs: Vec<_> = evaluated
        .iter()
        .filter_map(|e| {
            e.reading
                .as_ref()
                .map(|r| to_usgs(r, &scenario.station, &e.pier))
        })
        .collect();
    let staging = crate::outputs::Staging::new(out)?;
    staging.write(DI_READINGS_INPUT, &geomag_formats::di::write_usgs(&usgs))?;
    staging.write(READINGS_JSON, &readings_json(evaluated))?;
    staging.write(
        SPOTS_CSV,
        &spots_csv(&spots(evaluated, crate::inputs::readings::DI_INSTRUMENT)),
    )?;
    let written = [DI_READINGS_INPUT, READINGS_JSON, SPOTS_CSV]
        .map(|name| out.join(name))
        .to_vec();
    staging.commit()?;
    Ok(written)
}
