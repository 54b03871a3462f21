//! One-minute IAGA-2002 files filtered from a 1-s record (INTERMAGNET's Gaussian filter,
//! `geomag_calibration::minute`, each element at its own cadence: a scalar every 5, 10, 30 or
//! 60 s beside the 1-s vector): what `geomag minute` writes, and `corrected-minute/` beside
//! `corrected/` in the output of `run`, `correct` and `demo`. Read back as any IAGA-2002 file.

use super::imagcdf::CdfOptions;
use super::level::Level;
use anyhow::{anyhow, Context, Result};
use geomag_calibration::minute::{self, Cadence};
use geomag_formats::iaga2002::{self, IagaHeader};
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};
use std::path::{Path, PathBuf};

/// The `Data Interval Type` of a filtered file, as INTERMAGNET files name one-minute values of
/// the Gaussian filter.
pub const FILTERED_INTERVAL_TYPE: &str = "Filtered 1-minute (00:15-01:45)";

/// Whether a record's nominal interval is one second (the filter's input).
pub fn is_one_second(interval_ns: i64) -> bool {
    interval_ns == NANOS_PER_SECOND
}

/// Each element's cadence in a 1-s record (`minute::cadences`), the error naming the element
/// by the header's letter.
///
/// # Errors
/// An element sampled at a cadence the filter does not take, or a sample off its grid.
pub fn cadences(
    header: &IagaHeader,
    times_ns: &[i64],
    values: &[[f64; 4]],
) -> Result<[Cadence; 4]> {
    minute::cadences(times_ns, values, Cadence::OneSecond).map_err(|e| {
        let name = header
            .elements
            .get(e.element())
            .cloned()
            .unwrap_or_default();
        anyhow!("{} element {name}: {e}", header.station)
    })
}

/// Writes one file of one-minute values per UTC day the 1-s record covers (every minute of
/// the day, 99999 where less than 90 % of the filter's weight is present; each element at its
/// own cadence, see [`cadences`]), named
/// `<code><yyyymmdd><type>min.min`, into `dir` (created). The header is the record's own with
/// `Data Interval Type` filtered; `fills[c]` is written for a missing value in column `c`.
/// Samples of the days before and after, when the record has them, are used across midnight.
///
/// # Errors
/// An element the filter cannot take ([`cadences`]), or an I/O error naming the file.
pub fn write_daily(
    dir: &Path,
    header: &IagaHeader,
    times_ns: &[i64],
    values: &[[f64; 4]],
    fills: [f64; 4],
    options: &CdfOptions,
) -> Result<Vec<PathBuf>> {
    let cadences = cadences(header, times_ns, values)?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let header = options
        .label(&filtered_header(header))
        .with_publication_date(options.publication_date_ns);
    let type_letter = Level::of_header(&header).letter();
    let mut written = Vec::new();
    for (day_start, rows) in daily_minutes(times_ns, values, cadences, options) {
        let (times, values): (Vec<i64>, Vec<[f64; 4]>) = rows.into_iter().unzip();
        let (name, header) =
            iaga2002::day_file(&header, day_start, &times, type_letter, NANOS_PER_MINUTE);
        let path = dir.join(name);
        std::fs::write(&path, iaga2002::write(&header, &times, &values, fills))
            .with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// One day's minutes: `(minute start, X, Y, Z, F)`.
pub type MinuteRows = Vec<(i64, [f64; 4])>;

/// The one-minute values of a 1-s record, per UTC day `(day start, rows)`: every minute of
/// each day the record has samples in (within `options.span`), or with `partial_days` the
/// covered minutes; a minute outside the span is missing. The filter uses every sample given,
/// the span's neighbours included.
pub fn daily_minutes(
    times_ns: &[i64],
    values: &[[f64; 4]],
    cadences: [Cadence; 4],
    options: &CdfOptions,
) -> Vec<(i64, MinuteRows)> {
    let kept: Vec<i64> = times_ns
        .iter()
        .copied()
        .filter(|t| options.keeps(*t))
        .collect();
    iaga2002::utc_days(&kept)
        .into_iter()
        .map(|(day_start, _)| {
            let rows = minute::minutes_at_cadences(
                times_ns,
                values,
                cadences,
                day_start,
                day_start + NANOS_PER_DAY,
            );
            let rows = covered(rows, &kept, day_start, options.partial_days)
                .into_iter()
                .map(|(t, v)| (t, if options.keeps(t) { v } else { [f64::NAN; 4] }))
                .collect();
            (day_start, rows)
        })
        .collect()
}

/// A day's minutes, or with `partial` only those within the span the record's samples of that
/// day cover.
pub fn covered(
    rows: Vec<(i64, [f64; 4])>,
    times_ns: &[i64],
    day_start: i64,
    partial: bool,
) -> Vec<(i64, [f64; 4])> {
    if !partial {
        return rows;
    }
    let day: Vec<i64> = times_ns
        .iter()
        .copied()
        .filter(|t| t.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY == day_start)
        .collect();
    let (Some(first), Some(last)) = (day.first(), day.last()) else {
        return Vec::new();
    };
    let from = first.div_euclid(NANOS_PER_MINUTE) * NANOS_PER_MINUTE;
    rows.into_iter()
        .filter(|(t, _)| (from..=*last).contains(t))
        .collect()
}

/// The header of the 1-s record, its interval type now the filter's.
pub fn filtered_header(header: &IagaHeader) -> IagaHeader {
    let mut header = header.clone();
    let interval = (
        "Data Interval Type".to_string(),
        FILTERED_INTERVAL_TYPE.to_string(),
    );
    match header
        .fields
        .iter_mut()
        .find(|(key, _)| key.eq_ignore_ascii_case("Data Interval Type"))
    {
        Some(field) => *field = interval,
        None => header.fields.push(interval),
    }
    header
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_interval_type_is_replaced_or_added() {
        let mut header = IagaHeader {
            fields: vec![
                ("Format".into(), "IAGA-2002".into()),
                ("Data Interval Type".into(), "1-second".into()),
            ],
            comments: Vec::new(),
            station: "BOU".into(),
            elements: ["X", "Y", "Z", "F"].map(String::from),
        };
        assert_eq!(filtered_header(&header).fields[1].1, FILTERED_INTERVAL_TYPE);
        header.fields.pop();
        assert_eq!(
            filtered_header(&header).fields.last().unwrap().1,
            FILTERED_INTERVAL_TYPE
        );
    }
}
