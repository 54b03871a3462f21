//! `corrected/`: the corrected field as daily IAGA-2002 files (elements XYZF, Data Type
//! `provisional`), written and read back.

use super::calibration_json::AppliedCalibration;
use super::imagcdf::CdfOptions;
use super::level::Level;
use crate::inputs::files::Strictness;
use crate::inputs::variometer::{self, VariometerSeries};
use anyhow::{bail, Context, Result};
use geomag_formats::iaga2002::{self, IagaHeader, MISSING, NOT_RECORDED};
use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Station metadata for the header, from the input file or flags.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StationInfo {
    /// Station name.
    pub name: Option<String>,
    /// Geodetic latitude (degrees).
    pub latitude: Option<String>,
    /// Geodetic longitude (degrees).
    pub longitude: Option<String>,
    /// Elevation (m).
    pub elevation: Option<String>,
}

/// Station metadata flags for the corrected files' headers.
#[derive(Debug, Clone, clap::Args)]
pub struct StationFlags {
    /// Station name (default: from the input header).
    #[arg(long)]
    pub station_name: Option<String>,
    /// Geodetic latitude, degrees (default: from the input header).
    #[arg(long)]
    pub latitude: Option<String>,
    /// Geodetic longitude, degrees (default: from the input header).
    #[arg(long)]
    pub longitude: Option<String>,
    /// Elevation, m (default: from the input header).
    #[arg(long)]
    pub elevation: Option<String>,
}

impl StationFlags {
    /// The metadata these flags give.
    pub fn info(&self) -> StationInfo {
        StationInfo {
            name: self.station_name.clone(),
            latitude: self.latitude.clone(),
            longitude: self.longitude.clone(),
            elevation: self.elevation.clone(),
        }
    }
}

fn header(
    series: &VariometerSeries,
    info: &StationInfo,
    (sampling_ns, interval_ns): (i64, i64),
    calibration: &AppliedCalibration,
) -> IagaHeader {
    let from_file = |key: &str| {
        series
            .iaga
            .as_ref()
            .and_then(|f| f.header_value(key))
            .map(str::to_string)
    };
    let pick = |flag: &Option<String>, key: &str, default: &str| {
        flag.clone()
            .or_else(|| from_file(key))
            .unwrap_or_else(|| default.to_string())
    };
    let interval = iaga2002::interval_text(interval_ns);
    let fields = vec![
        ("Format", "IAGA-2002".to_string()),
        (
            "Source of Data",
            from_file("Source of Data").unwrap_or_else(|| "geomag".to_string()),
        ),
        (
            "Station Name",
            pick(&info.name, "Station Name", &series.station),
        ),
        ("IAGA Code", series.station.clone()),
        (
            "Geodetic Latitude",
            pick(&info.latitude, "Geodetic Latitude", ""),
        ),
        (
            "Geodetic Longitude",
            pick(&info.longitude, "Geodetic Longitude", ""),
        ),
        ("Elevation", pick(&info.elevation, "Elevation", "")),
        ("Reported", "XYZF".to_string()),
        (
            "Sensor Orientation",
            from_file("Sensor Orientation").unwrap_or_else(|| "UVW".to_string()),
        ),
        (
            "Digital Sampling",
            from_file("Digital Sampling").unwrap_or_else(|| iaga2002::sampling_text(sampling_ns)),
        ),
        ("Data Interval Type", interval),
        ("Data Type", "provisional".to_string()),
    ];
    let seq = calibration
        .seq
        .map_or(String::new(), |s| format!(" seq {s}"));
    let mut comments = vec![
        format!("Corrected by geomag: M·v + baseline, calibration{seq}"),
        format!("F pier correction {} nT", calibration.f_pier_correction_nt),
    ];
    if sampling_ns != interval_ns {
        comments.push(format!(
            "1-s values from the {} record: anti-alias filter, Kaiser-windowed sinc, 0.35 Hz, +-8 s",
            iaga2002::interval_text(sampling_ns)
        ));
    }
    IagaHeader {
        fields: fields
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
        comments,
        station: series.station.clone(),
        elements: ["X", "Y", "Z", "F"].map(String::from),
    }
}

/// The corrected record, as `corrected/` writes it: computed once, written as `corrected/`,
/// `corrected-minute/` and `imagcdf/`, and read for ΔF and the difference figure.
#[derive(Clone)]
pub struct Corrected {
    /// The header of `corrected/`.
    pub header: IagaHeader,
    /// Sample times (ns).
    pub times_ns: Vec<i64>,
    /// X, Y, Z (the calibration applied) and F (plus the pier correction), nT.
    pub values: Vec<[f64; 4]>,
    /// The fill of each column in a file: F not recorded when the input has none.
    pub fills: [f64; 4],
    /// The record's nominal interval (ns).
    pub interval_ns: i64,
    /// The variometer's sensor temperature (°C, NaN where not measured), one per time.
    pub temperature: Vec<f64>,
    /// Its electronics temperature (°C, NaN where not measured), one per time.
    pub temperature_electronics: Vec<f64>,
}

impl Corrected {
    /// The samples `options` write (its span, `run --start/--end`), the header kept: the
    /// record itself when no span limits it.
    pub fn within(&self, options: &CdfOptions) -> Cow<'_, Corrected> {
        if options.span.is_none() {
            return Cow::Borrowed(self);
        }
        let keep: Vec<usize> = (0..self.times_ns.len())
            .filter(|k| options.keeps(self.times_ns[*k]))
            .collect();
        let pick = |column: &[f64]| -> Vec<f64> {
            keep.iter()
                .map(|k| column.get(*k).copied().unwrap_or(f64::NAN))
                .collect()
        };
        Cow::Owned(Corrected {
            header: self.header.clone(),
            times_ns: keep.iter().map(|k| self.times_ns[*k]).collect(),
            values: keep.iter().map(|k| self.values[*k]).collect(),
            fills: self.fills,
            interval_ns: self.interval_ns,
            temperature: pick(&self.temperature),
            temperature_electronics: pick(&self.temperature_electronics),
        })
    }
}

/// The corrected record of `series`: F is the input's F plus the pier correction, or not
/// recorded when the input has no F. A record faster than 1 Hz gives its 1-s values, each
/// element reduced by the anti-alias filter (`geomag_calibration::second`) from the corrected
/// samples; its temperatures are the samples' at the whole seconds.
pub fn field(
    series: &VariometerSeries,
    calibration: &AppliedCalibration,
    info: &StationInfo,
) -> Corrected {
    let temperatures = calibration.temperatures(&series.samples);
    assemble(series, calibration, info, Vec::new(), |k, s| {
        calibration.correct_at(s.t_ns, &s.uvw, &temperatures[k])
    })
}

/// The corrected record of `series` as the calibration node streamed it (`run
/// --as-streamed`): X, Y, Z of each sample from `streamed` (by its time; missing where the node
/// corrected none, before its first matrix), F as in [`field`]; reduced to 1 s the same way.
pub fn streamed(
    series: &VariometerSeries,
    calibration: &AppliedCalibration,
    info: &StationInfo,
    streamed: &HashMap<i64, [f64; 3]>,
) -> Corrected {
    let comment = "Applied as streamed: each sample corrected by the estimate the calibration node held at its time".to_string();
    assemble(series, calibration, info, vec![comment], |_, s| {
        streamed.get(&s.t_ns).copied().unwrap_or([f64::NAN; 3])
    })
}

/// The corrected record of `series` with X, Y, Z from `xyz` ([`field`], [`streamed`]).
fn assemble(
    series: &VariometerSeries,
    calibration: &AppliedCalibration,
    info: &StationInfo,
    comments: Vec<String>,
    xyz: impl Fn(usize, &geomag_messages::VariometerSample) -> [f64; 3],
) -> Corrected {
    let interval_ns =
        geomag_calibration::pairing::nominal_interval_ns(&series.samples).unwrap_or(1_000_000_000);
    let has_f = series.samples.iter().any(|s| s.f.is_finite());
    let fills = [
        MISSING,
        MISSING,
        MISSING,
        if has_f { MISSING } else { NOT_RECORDED },
    ];
    let values: Vec<[f64; 4]> = series
        .samples
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let xyz = xyz(k, s);
            [
                xyz[0],
                xyz[1],
                xyz[2],
                s.f + calibration.f_pier_correction_nt,
            ]
        })
        .collect();
    let times_ns: Vec<i64> = series.samples.iter().map(|s| s.t_ns).collect();
    let mut record = if let Some(geomag_calibration::minute::Source::Faster { .. }) =
        geomag_calibration::minute::Source::of(interval_ns)
    {
        one_second(
            series,
            info,
            calibration,
            &times_ns,
            &values,
            fills,
            interval_ns,
        )
    } else {
        Corrected {
            header: header(series, info, (interval_ns, interval_ns), calibration),
            times_ns,
            values,
            fills,
            interval_ns,
            temperature: series.samples.iter().map(|s| s.temperature_c).collect(),
            temperature_electronics: series
                .samples
                .iter()
                .map(|s| s.temperature_electronics_c)
                .collect(),
        }
    };
    record.header.comments.extend(comments);
    record
}

/// The 1-s corrected record of a record faster than 1 Hz (see [`field`]).
fn one_second(
    series: &VariometerSeries,
    info: &StationInfo,
    calibration: &AppliedCalibration,
    times_ns: &[i64],
    values: &[[f64; 4]],
    fills: [f64; 4],
    sampling_ns: i64,
) -> Corrected {
    let second = geomag_messages::time::NANOS_PER_SECOND;
    let (Some(first), Some(last)) = (times_ns.first(), times_ns.last()) else {
        return Corrected {
            header: header(series, info, (sampling_ns, second), calibration),
            times_ns: Vec::new(),
            values: Vec::new(),
            fills,
            interval_ns: second,
            temperature: Vec::new(),
            temperature_electronics: Vec::new(),
        };
    };
    let rows = geomag_calibration::second::seconds(times_ns, values, sampling_ns, *first, last + 1);
    let at_second = |t: i64, of: fn(&geomag_messages::VariometerSample) -> f64| {
        times_ns
            .binary_search(&t)
            .map_or(f64::NAN, |k| of(&series.samples[k]))
    };
    Corrected {
        header: header(series, info, (sampling_ns, second), calibration),
        temperature: rows
            .iter()
            .map(|(t, _)| at_second(*t, |s| s.temperature_c))
            .collect(),
        temperature_electronics: rows
            .iter()
            .map(|(t, _)| at_second(*t, |s| s.temperature_electronics_c))
            .collect(),
        times_ns: rows.iter().map(|(t, _)| *t).collect(),
        values: rows.into_iter().map(|(_, v)| v).collect(),
        fills,
        interval_ns: second,
    }
}

/// Writes one file per UTC day into `dir`, returning the paths written: every sample of the
/// day, 99999.00 where the record has none (a day the record covers in part is written whole;
/// with `partial_days` only the covered span, named and commented as the manual says). F is
/// the input's F plus the pier correction, or 88888.00 when the input has no F.
///
/// # Errors
/// I/O errors, naming the file.
pub fn write_daily(dir: &Path, record: &Corrected, options: &CdfOptions) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let record = &record.within(options);
    let header = options
        .label(&record.header)
        .with_publication_date(options.publication_date_ns);
    let mut written = Vec::new();
    for (day_start, range) in iaga2002::utc_days(&record.times_ns) {
        let (times, on) = iaga2002::day_grid(
            &record.times_ns,
            range,
            day_start,
            record.interval_ns,
            options.partial_days,
        );
        let rows: Vec<[f64; 4]> = on
            .iter()
            .map(|k| k.map_or([f64::NAN; 4], |k| record.values[k]))
            .collect();
        let letter = Level::of_header(&header).letter();
        let (name, header) =
            iaga2002::day_file(&header, day_start, &times, letter, record.interval_ns);
        let path = dir.join(name);
        std::fs::write(&path, iaga2002::write(&header, &times, &rows, record.fills))
            .with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// Writes the one-minute values of the corrected field into `dir` (`corrected-minute/`), one
/// file per UTC day, when the record is 1-s; nothing for another interval (its corrected
/// files are the product already).
///
/// # Errors
/// I/O errors, naming the file.
pub fn write_minutes(dir: &Path, record: &Corrected, options: &CdfOptions) -> Result<Vec<PathBuf>> {
    if !super::minute::is_one_second(record.interval_ns) {
        return Ok(Vec::new());
    }
    super::minute::write_daily(
        dir,
        &record.header,
        &record.times_ns,
        &record.values,
        record.fills,
        options,
    )
}

/// Writes the corrected field as ImagCDF files into `dir` (`imagcdf/`), one per UTC day, from
/// the unrounded values (the header of `corrected/`, mapped as `geomag convert` maps it; F as
/// `S`, the temperature as `Temperature1`), and for a 1-s record the one-minute values of
/// `corrected-minute/` beside them (`<iaga>_<date>_pt1m_<level>.cdf`).
///
/// # Errors
/// A time before 1972 (TT2000), an unreadable `SOURCE_DATE_EPOCH`, or an I/O error naming the
/// file.
pub fn write_imagcdf(dir: &Path, record: &Corrected, options: &CdfOptions) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let header = &record.header;
    let file = |header: &IagaHeader, times: Vec<i64>, values: Vec<[f64; 4]>| iaga2002::IagaFile {
        header: header.clone(),
        times_ns: times,
        values,
        skipped: Vec::new(),
    };
    let within = record.within(options);
    let mut cdfs = super::imagcdf::from_iaga2002(
        &file(header, within.times_ns.clone(), within.values.clone()),
        &[
            ("sensor", within.temperature.as_slice()),
            ("electronics", within.temperature_electronics.as_slice()),
        ],
        options,
    );
    if super::minute::is_one_second(record.interval_ns) {
        let minute_header = super::minute::filtered_header(header);
        let cadences = super::minute::cadences(header, &record.times_ns, &record.values)?;
        for (_, rows) in
            super::minute::daily_minutes(&record.times_ns, &record.values, cadences, options)
        {
            let (times, values): (Vec<i64>, Vec<[f64; 4]>) = rows.into_iter().unzip();
            if times.is_empty() {
                continue;
            }
            cdfs.extend(super::imagcdf::from_iaga2002(
                &file(&minute_header, times, values),
                &[],
                options,
            ));
        }
    }
    let mut written = Vec::new();
    for cdf in cdfs {
        let bytes = geomag_formats::imagcdf::write(&cdf).map_err(|e| anyhow::anyhow!(e))?;
        let path = dir.join(super::imagcdf::file_name(&cdf));
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// The corrected field of a `corrected/` directory (daily IAGA-2002 files, XYZF): `(time, [X,
/// Y, Z, F])` in time order.
///
/// # Errors
/// The directory cannot be read, holds no `.sec`/`.min` file, or a file is malformed.
pub fn read_dir(dir: &Path) -> Result<Vec<(i64, [f64; 4])>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "sec" || x == "min"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no IAGA-2002 file (.sec, .min)", dir.display());
    }
    let mut rows = Vec::new();
    for path in files {
        let series =
            variometer::load_variometer_file(&path, None, "corrected", Strictness::Strict)?;
        rows.extend(series.samples.iter().map(|s| {
            let [x, y, z] = s.uvw;
            (s.t_ns, [x, y, z, s.f])
        }));
    }
    rows.sort_by_key(|r| r.0);
    Ok(rows)
}
