//! `corrected/`: the corrected field as daily IAGA-2002 files (elements XYZF, Data Type
//! `provisional`), written and read back.

use super::calibration_json::AppliedCalibration;
use crate::sources::{self, Strictness, VariometerSeries};
use anyhow::{bail, Context, Result};
use geomag_calibration::apply;
use geomag_formats::iaga2002::{self, IagaHeader, MISSING, NOT_RECORDED};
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

fn header(
    series: &VariometerSeries,
    info: &StationInfo,
    interval_ns: i64,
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
            from_file("Digital Sampling").unwrap_or_else(|| iaga2002::sampling_text(interval_ns)),
        ),
        ("Data Interval Type", interval),
        ("Data Type", "provisional".to_string()),
    ];
    let seq = calibration
        .seq
        .map_or(String::new(), |s| format!(" seq {s}"));
    IagaHeader {
        fields: fields
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
        comments: vec![
            format!("Corrected by geomag: M·v + baseline, calibration{seq}"),
            format!("F pier correction {} nT", calibration.f_pier_correction_nt),
        ],
        station: series.station.clone(),
        elements: ["X", "Y", "Z", "F"].map(String::from),
    }
}

/// The corrected record, as `corrected/` writes it: computed once, written as `corrected/`,
/// `corrected-minute/` and `imagcdf/`, and read for ΔF and the difference figure.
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
}

/// The corrected record of `series`: F is the input's F plus the pier correction, or not
/// recorded when the input has no F.
pub fn field(
    series: &VariometerSeries,
    calibration: &AppliedCalibration,
    info: &StationInfo,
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
    let values = series
        .samples
        .iter()
        .map(|s| {
            let (matrix, offset) = calibration.transform_at(s.t_ns);
            let xyz = apply(&matrix, &offset, &s.uvw);
            [
                xyz[0],
                xyz[1],
                xyz[2],
                s.f + calibration.f_pier_correction_nt,
            ]
        })
        .collect();
    Corrected {
        header: header(series, info, interval_ns, calibration),
        times_ns: series.samples.iter().map(|s| s.t_ns).collect(),
        values,
        fills,
        interval_ns,
    }
}

/// Writes one file per UTC day into `dir`, returning the paths written. F is the input's F plus
/// the pier correction, or 88888.00 when the input has no F.
///
/// # Errors
/// I/O errors, naming the file.
pub fn write_daily(dir: &Path, record: &Corrected) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut written = Vec::new();
    for (day_start, range) in iaga2002::utc_days(&record.times_ns) {
        let path = dir.join(iaga2002::daily_file_name(
            &record.header.station,
            day_start,
            'p',
            record.interval_ns,
        ));
        std::fs::write(
            &path,
            iaga2002::write(
                &record.header,
                &record.times_ns[range.clone()],
                &record.values[range],
                record.fills,
            ),
        )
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
pub fn write_minutes(dir: &Path, record: &Corrected) -> Result<Vec<PathBuf>> {
    if !super::minute::is_one_second(record.interval_ns) {
        return Ok(Vec::new());
    }
    super::minute::write_daily(
        dir,
        &record.header,
        'p',
        &record.times_ns,
        &record.values,
        record.fills,
    )
}

/// Writes the corrected field as ImagCDF files into `dir` (`imagcdf/`), one per UTC day, from
/// the unrounded values (the header of `corrected/`, mapped as `geomag convert` maps it).
///
/// # Errors
/// A time before 1972 (TT2000), or an I/O error naming the file.
pub fn write_imagcdf(dir: &Path, record: &Corrected) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let header = &record.header;
    let mut written = Vec::new();
    for (_, range) in iaga2002::utc_days(&record.times_ns) {
        let day = iaga2002::IagaFile {
            header: header.fields.clone(),
            comments: header.comments.clone(),
            station: header.station.clone(),
            elements: header.elements.clone(),
            times_ns: record.times_ns[range.clone()].to_vec(),
            values: record.values[range].to_vec(),
            skipped: Vec::new(),
        };
        let cdf = super::imagcdf::from_iaga2002(&day);
        let bytes = geomag_formats::imagcdf::write(&cdf).map_err(|e| anyhow::anyhow!(e))?;
        let path = dir.join(super::imagcdf::file_name(&cdf, &day));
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
        let series = sources::load_variometer_file(&path, None, "corrected", Strictness::Strict)?;
        rows.extend(series.samples.iter().map(|s| {
            let [x, y, z] = s.uvw;
            (s.t_ns, [x, y, z, s.f])
        }));
    }
    rows.sort_by_key(|r| r.0);
    Ok(rows)
}
