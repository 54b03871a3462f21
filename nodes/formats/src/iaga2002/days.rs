//! UTC days of a record, their regular grid, the manual's file names and interval texts.

use super::write::IagaHeader;
use geomag_messages::time::{Civil, NANOS_PER_DAY, NANOS_PER_SECOND};

/// Splits times (in increasing order) into UTC days: `(day start, index range)` per day.
pub fn utc_days(times_ns: &[i64]) -> Vec<(i64, std::ops::Range<usize>)> {
    let mut days = Vec::new();
    let mut start = 0;
    while start < times_ns.len() {
        let day = times_ns[start].div_euclid(NANOS_PER_DAY);
        let end = start
            + times_ns[start..]
                .iter()
                .position(|t| t.div_euclid(NANOS_PER_DAY) != day)
                .unwrap_or(times_ns.len() - start);
        days.push((day * NANOS_PER_DAY, start..end));
        start = end;
    }
    days
}

/// One UTC day of a record as a regular time series: the grid's times and, for each, the
/// index of the record's sample on it (`None`: missing, written 99999.00 or ImagCDF's fill).
///
/// The grid steps by `interval_ns` over the whole UTC day from 00:00:00, or with `partial`
/// over the span the day's samples cover only. A sample off the grid goes to the nearest grid
/// time within half a step; an interval that does not divide the day keeps the samples as
/// they are.
pub fn day_grid(
    times_ns: &[i64],
    range: std::ops::Range<usize>,
    day_start_ns: i64,
    interval_ns: i64,
    partial: bool,
) -> (Vec<i64>, Vec<Option<usize>>) {
    let day = &times_ns[range.clone()];
    if interval_ns <= 0 || NANOS_PER_DAY % interval_ns != 0 || day.is_empty() {
        return (day.to_vec(), range.map(Some).collect());
    }
    let slot = |t: i64| (t - day_start_ns + interval_ns / 2).div_euclid(interval_ns);
    let slots = NANOS_PER_DAY / interval_ns;
    let (first, last) = if partial {
        (
            slot(day[0]).clamp(0, slots - 1),
            slot(*day.last().expect("not empty")).clamp(0, slots - 1),
        )
    } else {
        (0, slots - 1)
    };
    let times: Vec<i64> = (first..=last)
        .map(|k| day_start_ns + k * interval_ns)
        .collect();
    let mut on = vec![None; times.len()];
    for (i, t) in day.iter().enumerate() {
        let k = slot(*t);
        if (first..=last).contains(&k) {
            let cell = &mut on[(k - first) as usize];
            if cell.is_none() {
                *cell = Some(range.start + i);
            }
        }
    }
    (times, on)
}

/// The header comments of a file that covers part of its day, as the manual writes them:
/// `Start Time hh:mm:ss` and `Duration-in-seconds sssss`.
pub fn partial_day_comments(times_ns: &[i64], interval_ns: i64) -> Vec<String> {
    let (Some(first), Some(last)) = (times_ns.first(), times_ns.last()) else {
        return Vec::new();
    };
    let c = Civil::from_nanos(*first);
    let seconds = (last - first + interval_ns) / NANOS_PER_SECOND;
    vec![
        format!("Start Time {:02}:{:02}:{:02}", c.hour, c.minute, c.second),
        format!("Duration-in-seconds {seconds}"),
    ]
}

/// The file name of a daily file: `<code lower-case><yyyymmdd><type letter><sec|min>.<sec|min>`.
pub fn daily_file_name(
    station: &str,
    day_start_ns: i64,
    type_letter: char,
    interval_ns: i64,
) -> String {
    let c = Civil::from_nanos(day_start_ns);
    let kind = if interval_ns >= 60 * NANOS_PER_SECOND {
        "min"
    } else {
        "sec"
    };
    format!(
        "{}{:04}{:02}{:02}{type_letter}{kind}.{kind}",
        station.to_ascii_lowercase(),
        c.year,
        c.month,
        c.day
    )
}

/// The manual's name of a part-day file: `<code><yyyymmddhhMM[ss]><type><min|sec>.<min|sec>`
/// (seconds for second data only).
pub fn fragment_file_name(
    station: &str,
    start_ns: i64,
    type_letter: char,
    interval_ns: i64,
) -> String {
    let c = Civil::from_nanos(start_ns);
    let (kind, seconds) = if interval_ns >= 60 * NANOS_PER_SECOND {
        ("min", String::new())
    } else {
        ("sec", format!("{:02}", c.second))
    };
    format!(
        "{}{:04}{:02}{:02}{:02}{:02}{seconds}{type_letter}{kind}.{kind}",
        station.to_ascii_lowercase(),
        c.year,
        c.month,
        c.day,
        c.hour,
        c.minute
    )
}

/// The `Digital Sampling` text for a sampling interval, as the files in the wild write it
/// (`1 second`, `0.01 second`, `60 second`).
pub fn sampling_text(interval_ns: i64) -> String {
    format!("{} second", interval_ns as f64 / NANOS_PER_SECOND as f64)
}

/// The `Data Interval Type` text for an interval (`1-second`, `1-minute`, `10-second`).
pub fn interval_text(interval_ns: i64) -> String {
    let seconds = interval_ns as f64 / NANOS_PER_SECOND as f64;
    if interval_ns % (60 * NANOS_PER_SECOND) == 0 {
        format!("{}-minute", interval_ns / (60 * NANOS_PER_SECOND))
    } else {
        format!("{seconds}-second")
    }
}

/// A day file's name and header: the day's name when `times` cover the whole UTC day, else
/// the manual's part-day name with the `Start Time` and `Duration-in-seconds` comments.
pub fn day_file(
    header: &IagaHeader,
    day_start: i64,
    times: &[i64],
    type_letter: char,
    interval_ns: i64,
) -> (String, IagaHeader) {
    let whole =
        times.first() == Some(&day_start) && times.len() as i64 * interval_ns == NANOS_PER_DAY;
    if whole || times.is_empty() {
        let name = daily_file_name(&header.station, day_start, type_letter, interval_ns);
        return (name, header.clone());
    }
    let mut header = header.clone();
    header
        .comments
        .extend(partial_day_comments(times, interval_ns));
    let name = fragment_file_name(&header.station, times[0], type_letter, interval_ns);
    (name, header)
}
