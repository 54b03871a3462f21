//! `quality.csv`: the INTERMAGNET checks of each UTC day — the spots used, the scatter of the
//! observed baselines about their daily mean and their largest deviation from the adopted
//! baseline (nT), whether that deviation is within ±2.5 nT (1-second data) and ±5 nT
//! (definitive 1-minute data), and the day's ΔF (|corrected X, Y, Z| − F) mean and standard
//! deviation, empty when the record carries no F.

use anyhow::{anyhow, bail, Result};
use geomag_calibration::{baseline, DailyQuality};
use geomag_messages::time::{format_iso, parse_iso};
use std::fmt::Write as _;
use std::path::Path;

/// The header of the file.
pub const HEADER: &str = "date,spots,scatter_x_nt,scatter_y_nt,scatter_z_nt,max_dev_x_nt,max_dev_y_nt,max_dev_z_nt,within_2.5nt_1s,within_5nt_1min,delta_f_mean_nt,delta_f_sd_nt";

/// The file's text (numbers to 0.001 nT).
pub fn to_csv(days: &[DailyQuality]) -> String {
    let mut out = format!("{HEADER}\n");
    for d in days {
        let [sx, sy, sz] = d.scatter_nt;
        let [mx, my, mz] = d.max_deviation_nt;
        let pass = |ok: bool| if ok { "pass" } else { "fail" };
        let millis = |x: f64| {
            if x.is_finite() {
                format!("{x:.3}")
            } else {
                String::new()
            }
        };
        let _ = writeln!(
            out,
            "{},{},{sx:.3},{sy:.3},{sz:.3},{mx:.3},{my:.3},{mz:.3},{},{},{},{}",
            &format_iso(d.day_ns)[..10],
            d.spots,
            pass(d.within(baseline::ONE_SECOND_LIMIT_NT)),
            pass(d.within(baseline::ONE_MINUTE_LIMIT_NT)),
            millis(d.delta_f_nt[0]),
            millis(d.delta_f_nt[1])
        );
    }
    out
}

/// Reads a file written by [`to_csv`]; the pass/fail columns are checked against the numbers.
///
/// # Errors
/// A missing column, a malformed field, or a verdict the numbers contradict, naming the file,
/// line and field.
pub fn read(path: &Path) -> Result<Vec<DailyQuality>> {
    let text = crate::inputs::files::read_text(path)?;
    let table = geomag_formats::csv::read_table(&text).map_err(|e| anyhow!(e.in_file(path)))?;
    let names: Vec<&str> = HEADER.split(',').collect();
    let Some(cols) = table.columns(&names) else {
        bail!(
            "{}:{}: missing columns: expected {HEADER}",
            path.display(),
            table.header_line
        );
    };
    let mut days = Vec::with_capacity(table.rows.len());
    for (line, fields) in &table.rows {
        let field = |i: usize| fields[cols[i]].as_str();
        let at =
            |i: usize, why: String| anyhow!("{}:{line}: field {}: {why}", path.display(), names[i]);
        let number = |i: usize| -> Result<f64> {
            field(i)
                .parse()
                .map_err(|_| at(i, format!("not a number: {:?}", field(i))))
        };
        // Empty: the record carried no F that day.
        let optional = |i: usize| {
            if field(i).is_empty() {
                Ok(f64::NAN)
            } else {
                number(i)
            }
        };
        let day_ns =
            parse_iso(&format!("{}T00:00:00Z", field(0))).map_err(|e| at(0, e.to_string()))?;
        let spots = field(1)
            .parse()
            .map_err(|_| at(1, format!("not a count: {:?}", field(1))))?;
        let day = DailyQuality {
            day_ns,
            spots,
            scatter_nt: [number(2)?, number(3)?, number(4)?],
            max_deviation_nt: [number(5)?, number(6)?, number(7)?],
            delta_f_nt: [optional(10)?, optional(11)?],
        };
        for (i, limit) in [
            (8, baseline::ONE_SECOND_LIMIT_NT),
            (9, baseline::ONE_MINUTE_LIMIT_NT),
        ] {
            let expected = if day.within(limit) { "pass" } else { "fail" };
            if field(i) != expected {
                return Err(at(
                    i,
                    format!("{:?}, but the deviations say {expected}", field(i)),
                ));
            }
        }
        days.push(day);
    }
    Ok(days)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn days_read_back_as_written() {
        let days = vec![
            DailyQuality {
                day_ns: 1_596_240_000_000_000_000,
                spots: 48,
                scatter_nt: [0.25, 0.5, 0.125],
                max_deviation_nt: [1.0, 2.25, 0.5],
                delta_f_nt: [-0.125, 0.25],
            },
            DailyQuality {
                day_ns: 1_596_326_400_000_000_000,
                spots: 3,
                scatter_nt: [1.5, 0.5, 0.125],
                max_deviation_nt: [6.0, 2.0, 0.5],
                delta_f_nt: [f64::NAN; 2],
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("quality.csv");
        let text = to_csv(&days);
        assert!(text.contains("2020-08-01,48,"), "{text}");
        assert!(
            text.contains(",pass,pass,-0.125,0.250\n") && text.contains(",fail,fail,,\n"),
            "{text}"
        );
        std::fs::write(&path, &text).unwrap();
        // Debug text: NaN (no F) is not == NaN.
        assert_eq!(format!("{:?}", read(&path).unwrap()), format!("{days:?}"));
        std::fs::write(&path, text.replacen("pass,pass", "pass,fail", 1)).unwrap();
        let err = read(&path).unwrap_err().to_string();
        assert!(
            err.contains("quality.csv:2: field within_5nt_1min"),
            "{err}"
        );
    }
}
