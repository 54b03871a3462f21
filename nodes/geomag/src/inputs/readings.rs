//! DI-flux reading files made into readings and evaluated: each reading of a USGS or MagPy file
//! ([`geomag_formats::di`]) is given the evaluation's positions ([`geomag_calibration::di`]),
//! its variometer ordinates and its F, from the file where it has them, else from the
//! station's records (`--variometer`, `--scalar`).

use super::files::{expand_inputs, read_text, Strictness, UNKNOWN_STATION};
use super::spots::{load_spot_file, load_spots_with, PierCorrection, SpotSeries, SPOT_EXTENSIONS};
use super::variometer::{load_variometer, VariometerSeries};
use anyhow::{anyhow, bail, Context, Result};
use geomag_calibration::di::{
    evaluate, Evaluation, Mark, Ordinates, Pointing, Position, Reading, ScalarReading,
};
use geomag_calibration::pairing::interpolate;
use geomag_formats::di::{DiFile, MagPyReading, UsgsKind, UsgsMeasurement, UsgsReading};
use geomag_messages::time::median_step_ns;
use geomag_messages::AbsoluteSpot;
use std::path::{Path, PathBuf};

/// The instrument id DI spots carry unless told otherwise.
pub const DI_INSTRUMENT: &str = "di";

/// File name endings a directory given as DI input contributes.
pub const DI_EXTENSIONS: [&str; 2] = ["json", "txt"];

/// The records a reading is reduced with when its file lacks ordinates or F.
#[derive(Debug, Clone, Copy, Default)]
pub struct Reductions<'a> {
    /// The variometer (its U, V, W taken as h, e, z; its F when there is no other).
    pub variometer: Option<&'a VariometerSeries>,
    /// A scalar magnetometer record (its F).
    pub scalar: Option<&'a VariometerSeries>,
    /// Replaces the files' pier corrections (nT).
    pub pier_correction_nt: Option<f64>,
    /// The station id, over the files' own.
    pub station: Option<&'a str>,
}

/// The records named by `--variometer` and `--scalar`, loaded.
pub struct Records {
    /// The variometer.
    pub variometer: Option<VariometerSeries>,
    /// The scalar magnetometer.
    pub scalar: Option<VariometerSeries>,
}

impl Records {
    /// Loads the records (none for an empty list).
    ///
    /// # Errors
    /// A record that cannot be read.
    pub fn load(
        variometer: &[PathBuf],
        scalar: &[PathBuf],
        station: Option<&str>,
    ) -> Result<Records> {
        let load = |inputs: &[PathBuf], sensor: &str| {
            (!inputs.is_empty())
                .then(|| load_variometer(inputs, station, sensor, Strictness::Tolerant))
                .transpose()
        };
        Ok(Records {
            variometer: load(variometer, "variometer")?,
            scalar: load(scalar, "scalar")?,
        })
    }

    /// The reductions these records give.
    pub fn reductions<'a>(
        &'a self,
        pier_correction_nt: Option<f64>,
        station: Option<&'a str>,
    ) -> Reductions<'a> {
        Reductions {
            variometer: self.variometer.as_ref(),
            scalar: self.scalar.as_ref(),
            pier_correction_nt,
            station,
        }
    }
}

/// The readings that were not evaluated, as warnings naming file, reading and field, and the
/// evaluated readings whose stated hemisphere their I contradicts; an error when none was
/// evaluated.
///
/// # Errors
/// No reading was evaluated.
pub fn check(evaluated: &[Evaluated]) -> Result<Vec<String>> {
    let mut warnings: Vec<String> = evaluated.iter().filter_map(Evaluated::error).collect();
    warnings.extend(evaluated.iter().filter_map(Evaluated::warning));
    if evaluated.iter().all(|e| e.outcome.is_err()) {
        bail!(
            "no reading could be evaluated{}{}",
            if warnings.is_empty() { "" } else { ":\n  " },
            warnings.join("\n  ")
        );
    }
    Ok(warnings)
}

/// Where a reading's ordinates came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    /// The h, e, z the file carries.
    File,
    /// The variometer record's U, V, W, as h, e, z.
    Variometer,
}

impl Frame {
    /// How readings.json names it.
    pub fn describe(self) -> &'static str {
        match self {
            Frame::File => "reading h, e, z",
            Frame::Variometer => "variometer u, v, w as h, e, z",
        }
    }
}

/// One reading of a file, evaluated or not.
#[derive(Debug, Clone)]
pub struct Evaluated {
    /// The file.
    pub file: PathBuf,
    /// 1-based position of the reading in its file.
    pub index: usize,
    /// Station id.
    pub station: String,
    /// Pier (may be empty).
    pub pier: String,
    /// The reading handed to the evaluation (none when the file's reading could not be read).
    pub reading: Option<Reading>,
    /// Where the ordinates came from.
    pub frame: Frame,
    /// The evaluation, or why there is none (naming the field).
    pub outcome: Result<Evaluation, String>,
}

impl Evaluated {
    /// `FILE: reading N: why`, for a reading that was not evaluated.
    pub fn error(&self) -> Option<String> {
        self.outcome
            .as_ref()
            .err()
            .map(|why| format!("{}: reading {}: {why}", self.file.display(), self.index))
    }

    /// `FILE: reading N: …` for an evaluated reading whose stated hemisphere (USGS's
    /// `hemisphere`) its I contradicts.
    pub fn warning(&self) -> Option<String> {
        let e = self.outcome.as_ref().ok()?;
        e.hemisphere_disagreement.as_ref().map(|why| {
            format!(
                "{}: reading {}: {why}; the stated hemisphere signed its inclination residuals",
                self.file.display(),
                self.index
            )
        })
    }

    /// The spot the calibration takes: the field restated at the first WestDown pointing,
    /// with the variometer values it was reduced with when they are the station variometer's
    /// (a file's own h, e, z may be another instrument's: the calibration then pairs the spot
    /// with its own record).
    pub fn spot(&self, instrument: &str) -> Option<AbsoluteSpot> {
        let e = self.outcome.as_ref().ok()?;
        let mut spot = AbsoluteSpot::new(
            &self.station,
            instrument,
            e.spot_ns,
            [e.spot.x_nt, e.spot.y_nt, e.spot.z_nt],
        );
        spot.pier = self.pier.clone();
        spot.f = e.spot.f_nt;
        spot.d_deg = e.spot.d_deg;
        spot.i_deg = e.spot.i_deg;
        spot.variometer = (self.frame == Frame::Variometer).then(|| e.spot_ordinates.to_array());
        Some(spot)
    }
}

/// Reads and evaluates DI files (each a file, a directory or a pattern): every reading, in
/// input order.
///
/// # Errors
/// A file that cannot be read or is not a DI file (naming it).
pub fn evaluate_files(inputs: &[PathBuf], with: &Reductions) -> Result<Vec<Evaluated>> {
    let mut evaluated = Vec::new();
    for path in expand_inputs(inputs, &DI_EXTENSIONS)? {
        let text = read_text(&path)?;
        let file = DiFile::parse(&text).map_err(|e| anyhow!(e.in_file(&path)))?;
        match file {
            DiFile::Usgs(readings) => {
                for (k, reading) in readings.into_iter().enumerate() {
                    evaluated.push(match reading {
                        Ok(r) => from_usgs(&path, k + 1, &r, with),
                        Err(e) => unreadable(&path, k + 1, with, e.to_string()),
                    });
                }
            }
            DiFile::MagPy(reading) => evaluated.push(match reading {
                Ok(r) => from_magpy(&path, &r, with),
                Err(e) => unreadable(&path, 1, with, e.to_string()),
            }),
        }
    }
    Ok(evaluated)
}

/// The absolutes of `run`: spot CSVs and DI reading files (told apart by content), the
/// readings reduced with the run's variometer record; readings not evaluated are warnings.
///
/// # Errors
/// A file that cannot be read, a spot CSV without spots, a DI file without an evaluated
/// reading, or (strict) a reading not evaluated.
pub fn load_absolutes(
    inputs: &[PathBuf],
    variometer: &VariometerSeries,
    instrument: &str,
    pier_correction_nt: Option<f64>,
    strictness: Strictness,
) -> Result<SpotSeries> {
    let mut extensions = SPOT_EXTENSIONS.to_vec();
    extensions.extend(DI_EXTENSIONS);
    load_spots_with(inputs, &extensions, |path| {
        if !geomag_formats::di::looks_like_di(&read_text(path)?) {
            return load_spot_file(path, &variometer.station, instrument, strictness);
        }
        let with = Reductions {
            variometer: Some(variometer),
            station: Some(&variometer.station),
            pier_correction_nt,
            ..Reductions::default()
        };
        let evaluated = evaluate_files(&[path.to_path_buf()], &with)?;
        let warnings = check(&evaluated).with_context(|| format!("{}", path.display()))?;
        if strictness == Strictness::Strict {
            if let Some(first) = warnings.first() {
                bail!("{first} (--strict)");
            }
        }
        Ok(SpotSeries {
            spots: evaluated
                .iter()
                .filter_map(|e| e.spot(DI_INSTRUMENT))
                .collect(),
            warnings,
            pier_corrections: pier_corrections(&evaluated, DI_INSTRUMENT),
        })
    })
}

/// The pier correction each evaluated reading's spot was reduced with.
pub fn pier_corrections(evaluated: &[Evaluated], instrument: &str) -> Vec<PierCorrection> {
    evaluated
        .iter()
        .filter(|e| e.outcome.is_ok())
        .filter_map(|e| {
            Some(PierCorrection {
                instrument: instrument.to_string(),
                pier: e.pier.clone(),
                nt: e.reading.as_ref()?.pier_correction_nt,
            })
        })
        .collect()
}

fn unreadable(path: &Path, index: usize, with: &Reductions, why: String) -> Evaluated {
    Evaluated {
        file: path.to_path_buf(),
        index,
        station: station_of(with, magpy_station(path)),
        pier: String::new(),
        reading: None,
        frame: Frame::File,
        outcome: Err(why),
    }
}

/// `--station`, else the file's (USGS `metadata.station`; MagPy names its files
/// `…_PIER_STATION.txt`), else the variometer's, else `XXX`.
fn station_of(with: &Reductions, file: Option<&str>) -> String {
    with.station
        .map(str::to_string)
        .or_else(|| file.map(str::to_ascii_uppercase))
        .or_else(|| with.variometer.map(|v| v.station.clone()))
        .unwrap_or_else(|| UNKNOWN_STATION.to_string())
}

/// The station a MagPy file's name gives (its last `_` part, three letters or digits).
fn magpy_station(path: &Path) -> Option<&str> {
    let last = path.file_stem()?.to_str()?.rsplit('_').next()?;
    (last.len() == 3 && last.chars().all(|c| c.is_ascii_alphanumeric())).then_some(last)
}

/// The record's value at an instant, interpolated within twice its sampling interval.
fn at(series: &VariometerSeries, t_ns: i64) -> Option<([f64; 3], f64)> {
    let samples = &series.samples;
    let mut steps: Vec<i64> = samples
        .windows(2)
        .take(1000)
        .map(|w| w[1].t_ns - w[0].t_ns)
        .collect();
    let step = median_step_ns(&mut steps)?;
    let uvw = interpolate(samples, t_ns, 2 * step).ok()?;
    let k = samples.partition_point(|s| s.t_ns < t_ns);
    let f = match (
        k.checked_sub(1).and_then(|i| samples.get(i)),
        samples.get(k),
    ) {
        (_, Some(s)) if s.t_ns == t_ns => s.f,
        (Some(a), Some(b)) if b.t_ns - a.t_ns <= 2 * step => {
            let w = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
            a.f + w * (b.f - a.f)
        }
        _ => f64::NAN,
    };
    Some((uvw, f))
}

fn variometer_ordinates(with: &Reductions, t_ns: i64) -> Option<Ordinates> {
    let (uvw, _) = at(with.variometer?, t_ns)?;
    Some(Ordinates {
        h: uvw[0],
        e: uvw[1],
        z: uvw[2],
    })
}

/// F at an instant from the scalar record, else the variometer's F.
fn record_f(with: &Reductions, t_ns: i64) -> Option<f64> {
    [with.scalar, with.variometer]
        .into_iter()
        .flatten()
        .find_map(|s| at(s, t_ns).map(|(_, f)| f).filter(|f| f.is_finite()))
}

/// F at the inclination pointings from the records, when the file has none.
fn scalar_from_records(with: &Reductions, pointings: &[Pointing]) -> Vec<ScalarReading> {
    pointings
        .iter()
        .filter(|p| !p.position.is_declination())
        .filter_map(|p| {
            Some(ScalarReading {
                t_ns: p.t_ns,
                f_nt: record_f(with, p.t_ns)?,
                ordinates: p.ordinates?,
            })
        })
        .collect()
}

fn position_named(name: &str) -> Option<Position> {
    Position::DECLINATION
        .into_iter()
        .chain(Position::INCLINATION)
        .find(|p| p.name() == name)
}

fn from_usgs(path: &Path, index: usize, r: &UsgsReading, with: &Reductions) -> Evaluated {
    let mut frame = Frame::File;
    let mut marks = Vec::new();
    let mut pointings = Vec::new();
    let mut scale = Vec::new();
    let mut scalar = Vec::new();
    for m in &r.measurements {
        let Some(t_ns) = m.t_ns else {
            if let UsgsKind::Mark { first, up } = m.kind {
                marks.push((mark(first, up), m.angle_deg));
            }
            continue;
        };
        let ordinates = match m.hez {
            Some([h, e, z]) => Some(Ordinates { h, e, z }),
            None => {
                frame = Frame::Variometer;
                variometer_ordinates(with, t_ns)
            }
        };
        let position = match m.kind {
            UsgsKind::Mark { first, up } => {
                marks.push((mark(first, up), m.angle_deg));
                continue;
            }
            UsgsKind::Position(name) => position_named(name).expect("a USGS position name"),
            UsgsKind::NorthDownScale => Position::NorthDown,
        };
        let pointing = Pointing {
            position,
            t_ns,
            angle_deg: m.angle_deg,
            residual_nt: m.residual_nt,
            ordinates,
        };
        if m.kind == UsgsKind::NorthDownScale {
            scale.push(pointing);
            continue;
        }
        if let (false, Some(f), Some(ordinates)) = (position.is_declination(), m.f_nt, ordinates) {
            scalar.push(ScalarReading {
                t_ns,
                f_nt: f,
                ordinates,
            });
        }
        pointings.push(pointing);
    }
    if scalar.is_empty() {
        scalar = scalar_from_records(with, &pointings);
    }
    let reading = Reading {
        marks,
        scale: match scale.as_slice() {
            [first, .., last] => Some([*first, *last]),
            _ => None,
        },
        pointings,
        azimuth_deg: r.azimuth_deg,
        pier_correction_nt: with.pier_correction_nt.unwrap_or(r.pier_correction_nt),
        scalar,
        collimation: false,
        hemisphere: r.hemisphere,
    };
    evaluate_reading(
        path,
        index,
        station_of(with, r.station.as_deref()),
        r.pier.clone().unwrap_or_default(),
        reading,
        frame,
        with.variometer.is_some(),
    )
}

fn mark(first: bool, up: bool) -> Mark {
    match (first, up) {
        (true, true) => Mark::FirstUp,
        (true, false) => Mark::FirstDown,
        (false, true) => Mark::SecondUp,
        (false, false) => Mark::SecondDown,
    }
}

/// MagPy's sheet: the position of each of the 16 position lines.
const MAGPY_ORDER: [Position; 8] = [
    Position::EastUp,
    Position::WestDown,
    Position::EastDown,
    Position::WestUp,
    Position::NorthUp,
    Position::SouthDown,
    Position::NorthDown,
    Position::SouthUp,
];

/// MagPy takes as the scale pointing's partner the (last) inclination pointing its vertical
/// circle differs from by 0.03°–0.5°.
const SCALE_TURN_DEG: std::ops::RangeInclusive<f64> = 0.03..=0.5;

fn from_magpy(path: &Path, r: &MagPyReading, with: &Reductions) -> Evaluated {
    let pointings: Vec<Pointing> = r
        .positions
        .iter()
        .take(16)
        .enumerate()
        .map(|(k, line)| {
            let position = MAGPY_ORDER[k / 2];
            Pointing {
                position,
                t_ns: line.t_ns,
                angle_deg: if position.is_declination() {
                    line.horizontal_deg
                } else {
                    line.vertical_deg
                },
                residual_nt: line.residual_nt,
                ordinates: variometer_ordinates(with, line.t_ns),
            }
        })
        .collect();
    let scale = r.positions.get(16).and_then(|line| {
        let partner = pointings[8..]
            .iter()
            .rev()
            .find(|p| SCALE_TURN_DEG.contains(&(p.angle_deg - line.vertical_deg).abs()))?;
        Some([
            *partner,
            Pointing {
                position: partner.position,
                t_ns: line.t_ns,
                angle_deg: line.vertical_deg,
                residual_nt: line.residual_nt,
                ordinates: variometer_ordinates(with, line.t_ns),
            },
        ])
    });
    let marks = [
        Mark::FirstDown,
        Mark::FirstDown,
        Mark::FirstUp,
        Mark::FirstUp,
        Mark::SecondDown,
        Mark::SecondDown,
        Mark::SecondUp,
        Mark::SecondUp,
    ]
    .into_iter()
    .zip(r.marks)
    .collect();
    let mut scalar: Vec<ScalarReading> = r
        .ppm
        .iter()
        .filter_map(|(t_ns, f)| {
            Some(ScalarReading {
                t_ns: *t_ns,
                f_nt: *f,
                ordinates: variometer_ordinates(with, *t_ns)?,
            })
        })
        .collect();
    if scalar.is_empty() {
        scalar = scalar_from_records(with, &pointings);
    }
    let reading = Reading {
        marks,
        pointings,
        scale,
        azimuth_deg: r.azimuth_deg,
        pier_correction_nt: with.pier_correction_nt.unwrap_or(r.delta_f_nt),
        scalar,
        collimation: true,
        hemisphere: None,
    };
    evaluate_reading(
        path,
        1,
        station_of(with, magpy_station(path)),
        r.pier.clone().unwrap_or_default(),
        reading,
        Frame::Variometer,
        with.variometer.is_some(),
    )
}

/// Evaluates a reading of `path` (its `index`-th), naming what is missing in the terms of
/// the command line.
pub fn evaluate_reading(
    path: &Path,
    index: usize,
    station: String,
    pier: String,
    reading: Reading,
    frame: Frame,
    has_variometer: bool,
) -> Evaluated {
    let outcome = evaluate(&reading).map_err(|e| {
        let hint = match (&e, frame) {
            (geomag_calibration::di::DiError::MissingOrdinates { .. }, Frame::Variometer) => {
                if has_variometer {
                    " (the variometer record does not cover it)"
                } else {
                    " (the file has none: give --variometer)"
                }
            }
            (geomag_calibration::di::DiError::NoScalar, _) => {
                " (the file has no F: give --scalar, or a --variometer record with F)"
            }
            _ => "",
        };
        format!("{e}{hint}")
    });
    Evaluated {
        file: path.to_path_buf(),
        index,
        station,
        pier,
        reading: Some(reading),
        frame,
        outcome,
    }
}

/// A reading as USGS reading JSON holds it (the simulator's readings written to a file): F
/// at each inclination pointing from the scalar reading of its instant, the scale pair as
/// two `NorthDownScale` measurements. A reading on MagPy's sheet has its west positions
/// renamed to USGS's names of the same pointings (MagPy's `WestDown` is taken on the face of
/// the sensor-up marks, USGS's `WestUp`; and the other way round), so that the file evaluates
/// to the same D; its spot is then at USGS's first `WestDown`, MagPy's first `WestUp`.
pub fn to_usgs(reading: &Reading, station: &str, pier: &str) -> UsgsReading {
    let f_at = |t_ns: i64| {
        reading
            .scalar
            .iter()
            .find(|s| s.t_ns == t_ns)
            .map(|s| s.f_nt)
    };
    let measurement = |kind: UsgsKind, p: &Pointing, f_nt: Option<f64>| UsgsMeasurement {
        kind,
        angle_deg: p.angle_deg,
        residual_nt: p.residual_nt,
        t_ns: Some(p.t_ns),
        hez: p.ordinates.map(Ordinates::to_array),
        f_nt,
    };
    let mut measurements: Vec<UsgsMeasurement> = reading
        .marks
        .iter()
        .map(|(m, angle_deg)| UsgsMeasurement {
            kind: UsgsKind::Mark {
                first: matches!(m, Mark::FirstUp | Mark::FirstDown),
                up: m.is_up(),
            },
            angle_deg: *angle_deg,
            residual_nt: 0.0,
            t_ns: None,
            hez: None,
            f_nt: None,
        })
        .collect();
    for p in &reading.pointings {
        let position = match (reading.collimation, p.position) {
            (true, Position::WestDown) => Position::WestUp,
            (true, Position::WestUp) => Position::WestDown,
            (_, position) => position,
        };
        let name = geomag_formats::di::USGS_POSITIONS
            .into_iter()
            .find(|n| *n == position.name())
            .expect("every position has a USGS name");
        let f = (!p.position.is_declination())
            .then(|| f_at(p.t_ns))
            .flatten();
        measurements.push(measurement(UsgsKind::Position(name), p, f));
    }
    for p in reading.scale.iter().flatten() {
        measurements.push(measurement(UsgsKind::NorthDownScale, p, None));
    }
    UsgsReading {
        measurements,
        azimuth_deg: reading.azimuth_deg,
        pier_correction_nt: reading.pier_correction_nt,
        hemisphere: reading.hemisphere,
        station: Some(station.to_string()),
        pier: Some(pier.to_string()),
        published: Vec::new(),
    }
}
