//! `uncertainty/`: the per-sample uncertainty of the corrected field, one CSV per UTC day
//! (`<code><yyyymmdd>.csv`, columns `time,sigma_x,sigma_y,sigma_z`, nT), one row per minute
//! holding the largest 1σ of the minute's samples. The 1σ of a corrected component is
//! √(gᵀ·C·g) at the sample's time and variometer reading (method.md, "Publication levels"):
//! under the state estimate C is the smoothed covariance there and g = (u − u_ref, 1, T − T_ref)
//! (the temperatures the sample is corrected with); under
//! the window, C is the final fit's and g = (u, 1). It is the calibration's uncertainty, not
//! the variometer's noise.

use super::calibration_json::AppliedCalibration;
use super::imagcdf::CdfOptions;
use anyhow::{Context, Result};
use geomag_messages::time::{format_iso, Civil, NANOS_PER_DAY, NANOS_PER_MINUTE};
use geomag_messages::VariometerSample;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The folder beside `corrected/`.
pub const UNCERTAINTY_DIR: &str = "uncertainty";

/// Per minute (its start, ns), the largest 1σ (nT) of X, Y, Z over the minute's samples; NaN
/// for a component no sample of the minute has. `None` when the calibration carries no
/// covariance.
pub fn per_minute(
    samples: &[VariometerSample],
    calibration: &AppliedCalibration,
    options: &CdfOptions,
) -> Option<BTreeMap<i64, [f64; 3]>> {
    let mut minutes: BTreeMap<i64, [f64; 3]> = BTreeMap::new();
    let temperatures = calibration.temperatures(samples);
    for (sample, temperature) in samples
        .iter()
        .zip(&temperatures)
        .filter(|(s, _)| options.keeps(s.t_ns))
    {
        let sigma = calibration.sigma_at(sample.t_ns, &sample.uvw, temperature)?;
        let minute = sample.t_ns.div_euclid(NANOS_PER_MINUTE) * NANOS_PER_MINUTE;
        let largest = minutes.entry(minute).or_insert([f64::NAN; 3]);
        for c in 0..3 {
            // f64::max keeps the number over a NaN: a missing component does not hide the
            // others.
            largest[c] = largest[c].max(sigma[c]);
        }
    }
    Some(minutes)
}

/// Per UTC day (its start, ns), the largest 1σ (nT) of X, Y, Z over its minutes.
pub fn daily_max(minutes: &BTreeMap<i64, [f64; 3]>) -> BTreeMap<i64, [f64; 3]> {
    let mut days: BTreeMap<i64, [f64; 3]> = BTreeMap::new();
    for (t, sigma) in minutes {
        let day = days
            .entry(t.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY)
            .or_insert([f64::NAN; 3]);
        for c in 0..3 {
            day[c] = day[c].max(sigma[c]);
        }
    }
    days
}

/// Writes one file per UTC day into `dir` (created): every minute that has a sample, σ with
/// three decimals (pT resolution, as the corrected files' 0.01 nT calls for), empty where a
/// component is missing.
///
/// # Errors
/// An I/O error, naming the file.
pub fn write_daily(
    dir: &Path,
    station: &str,
    minutes: &BTreeMap<i64, [f64; 3]>,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut days: BTreeMap<i64, String> = BTreeMap::new();
    for (t, sigma) in minutes {
        let text = days
            .entry(t.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY)
            .or_insert_with(|| "time,sigma_x,sigma_y,sigma_z\n".to_string());
        let _ = write!(text, "{}", format_iso(*t));
        for s in sigma {
            if s.is_finite() {
                let _ = write!(text, ",{s:.3}");
            } else {
                text.push(',');
            }
        }
        text.push('\n');
    }
    let mut written = Vec::new();
    for (day, text) in days {
        let c = Civil::from_nanos(day);
        let name = format!(
            "{}{:04}{:02}{:02}.csv",
            station.to_ascii_lowercase(),
            c.year,
            c.month,
            c.day
        );
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calibration(offset_variance: f64) -> AppliedCalibration {
        let mut covariance = [[[0.0; 4]; 4]; 3];
        for (k, c) in covariance.iter_mut().enumerate() {
            c[3][3] = offset_variance * (k + 1) as f64;
        }
        AppliedCalibration {
            matrix: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            offset: [0.0; 3],
            adopted: None,
            f_pier_correction_nt: 0.0,
            seq: None,
            station: None,
            sensor: None,
            variometer_reference: None,
            states: None,
            covariance: Some(covariance),
            temperature: geomag_calibration::baseline::TemperatureTerms::NONE,
            temperature_gap_ns: 0,
        }
    }

    #[test]
    fn minutes_hold_their_largest_sigma_and_days_their_largest_minute() {
        let mut samples: Vec<VariometerSample> = (0..180)
            .map(|k| VariometerSample {
                t_ns: k * 1_000_000_000,
                uvw: [20_000.0, 0.0, 44_000.0],
                f: f64::NAN,
                temperature_c: f64::NAN,
                temperature_electronics_c: f64::NAN,
            })
            .collect();
        let options = CdfOptions {
            publication_date_ns: 0,
            partial_days: false,
            level: None,
            claim: Default::default(),
            span: None,
        };
        samples[70].uvw[1] = f64::NAN;
        let minutes = per_minute(&samples, &calibration(0.04), &options).unwrap();
        assert_eq!(minutes.len(), 3);
        for sigma in minutes.values() {
            assert!((sigma[0] - 0.2).abs() < 1e-12);
            assert!((sigma[2] - 0.12f64.sqrt()).abs() < 1e-12);
        }
        let days = daily_max(&minutes);
        assert_eq!(days.len(), 1);
        assert_eq!(*days.keys().next().unwrap(), 0);
        let dir = tempfile::tempdir().unwrap();
        let written = write_daily(dir.path(), "TST", &minutes).unwrap();
        let text = std::fs::read_to_string(&written[0]).unwrap();
        assert!(written[0].ends_with("tst19700101.csv"));
        assert_eq!(text.lines().count(), 4);
        assert_eq!(
            text.lines().nth(1),
            Some("1970-01-01T00:00:00Z,0.200,0.283,0.346")
        );
        let mut none = calibration(0.0);
        none.covariance = None;
        assert!(per_minute(&samples, &none, &options).is_none());
    }
}
