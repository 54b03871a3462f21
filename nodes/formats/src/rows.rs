//! Rows a reader reads and does not keep, as loggers and observers write them: a duplicated
//! timestamp, a sample written after a clock stepped back, a leap second, a spot with a fill
//! value or an impossible field. The readers keep the first of equal times and drop rows that
//! go back in time, listing what they dropped; `--strict` turns a dropped row into an error
//! ([`SkippedRow::to_error`]).

use crate::error::FormatError;
use geomag_messages::time;

/// Why a row was read but not kept.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SkipReason {
    /// Its time equals the previous row's (the first is kept).
    Duplicate,
    /// Its time is before the previous kept row's.
    OutOfOrder {
        /// The time of the newest row kept before it.
        previous_ns: i64,
    },
    /// A leap second, `23:59:60`: POSIX time has no instant for it.
    LeapSecond,
    /// A spot with a fill value (99999, 88888) in a column it needs: not measured.
    Fill {
        /// The column.
        column: &'static str,
    },
    /// A spot that cannot be a field measurement (the sentence says why).
    Implausible(String),
    /// The file's last line, cut short (no line end, fields missing): a logger stopped
    /// mid-write.
    Truncated,
}

/// A row read and not kept.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkippedRow {
    /// 1-based line number.
    pub line: usize,
    /// The row's time (for a leap second, the instant after it).
    pub t_ns: i64,
    /// Why.
    pub reason: SkipReason,
}

impl SkippedRow {
    /// Whether the row is a fault of the record, which `--strict` refuses; a leap second is
    /// not.
    pub fn is_fault(&self) -> bool {
        !matches!(self.reason, SkipReason::LeapSecond)
    }

    /// What happened, as a sentence without the line.
    pub fn describe(&self) -> String {
        match &self.reason {
            SkipReason::Duplicate => format!("time {} repeats: dropped", time::Iso(self.t_ns)),
            SkipReason::OutOfOrder { previous_ns } => format!(
                "time {} is before the previous row's {}: dropped",
                time::Iso(self.t_ns),
                time::Iso(*previous_ns)
            ),
            SkipReason::LeapSecond => format!(
                "leap second before {}: dropped (POSIX time has no instant for it)",
                time::Iso(self.t_ns)
            ),
            SkipReason::Fill { column } => {
                format!("fill value in column {column}: spot not measured, dropped")
            }
            SkipReason::Implausible(why) => format!("implausible spot: {why}; dropped"),
            SkipReason::Truncated => {
                "the last line is cut short (no line end): dropped".to_string()
            }
        }
    }

    /// The error a strict reading gives for the row; `time_field` names the time column.
    pub fn to_error(&self, time_field: &str) -> FormatError {
        let message = match &self.reason {
            SkipReason::Duplicate => format!(
                "time {} does not increase (it repeats the previous row's)",
                time::Iso(self.t_ns)
            ),
            SkipReason::OutOfOrder { previous_ns } => format!(
                "time {} does not increase (previous {})",
                time::Iso(self.t_ns),
                time::Iso(*previous_ns)
            ),
            SkipReason::LeapSecond => "a leap second (23:59:60)".to_string(),
            SkipReason::Fill { column } => {
                return FormatError::at(self.line, Some(column), "fill value in a spot column")
            }
            SkipReason::Implausible(why) => format!("implausible spot: {why}"),
            SkipReason::Truncated => "the last line is cut short (no line end)".to_string(),
        };
        FormatError::at(self.line, Some(time_field), message)
    }
}

/// Counts of the rows dropped, for logs and warnings.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SkipCounts {
    /// Duplicated timestamps.
    pub duplicates: usize,
    /// Rows back in time.
    pub out_of_order: usize,
    /// Leap seconds.
    pub leap_seconds: usize,
    /// Spots with a fill value or an impossible field.
    pub spots_refused: usize,
    /// A last line cut short.
    pub truncated: usize,
}

impl SkipCounts {
    /// Counts a list of dropped rows.
    pub fn of(rows: &[SkippedRow]) -> SkipCounts {
        let mut counts = SkipCounts::default();
        for row in rows {
            match row.reason {
                SkipReason::Duplicate => counts.duplicates += 1,
                SkipReason::OutOfOrder { .. } => counts.out_of_order += 1,
                SkipReason::LeapSecond => counts.leap_seconds += 1,
                SkipReason::Fill { .. } | SkipReason::Implausible(_) => counts.spots_refused += 1,
                SkipReason::Truncated => counts.truncated += 1,
            }
        }
        counts
    }

    /// Rows dropped as faults of the record (all but leap seconds).
    pub fn faults(&self) -> usize {
        self.duplicates + self.out_of_order + self.spots_refused + self.truncated
    }
}

/// Admits rows in increasing time, listing the others.
#[derive(Debug, Default)]
pub(crate) struct TimeOrder {
    newest_ns: Option<i64>,
    pub(crate) skipped: Vec<SkippedRow>,
}

impl TimeOrder {
    /// Whether a row at `t_ns` on `line` is kept.
    pub(crate) fn admit(&mut self, line: usize, t_ns: i64) -> bool {
        let reason = match self.newest_ns {
            Some(newest) if t_ns == newest => SkipReason::Duplicate,
            Some(newest) if t_ns < newest => SkipReason::OutOfOrder {
                previous_ns: newest,
            },
            _ => {
                self.newest_ns = Some(t_ns);
                return true;
            }
        };
        self.skipped.push(SkippedRow { line, t_ns, reason });
        false
    }

    /// Lists a leap-second row (never kept).
    pub(crate) fn leap_second(&mut self, line: usize, t_ns: i64) {
        self.skip(line, t_ns, SkipReason::LeapSecond);
    }

    /// Lists a last line cut short, if there was one (at the newest record's time).
    pub(crate) fn truncated<T>(
        &mut self,
        line: Option<usize>,
        records: &[T],
        time: impl Fn(&T) -> i64,
    ) {
        if let Some(line) = line {
            let newest = records.last().map_or(0, time);
            self.skip(line, newest, SkipReason::Truncated);
        }
    }

    /// Lists a row not kept for another reason.
    pub(crate) fn skip(&mut self, line: usize, t_ns: i64, reason: SkipReason) {
        self.skipped.push(SkippedRow { line, t_ns, reason });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_first_of_equal_times_and_drops_steps_back() {
        let mut order = TimeOrder::default();
        let kept: Vec<bool> = [(1, 10), (2, 11), (3, 11), (4, 9), (5, 12)]
            .iter()
            .map(|(line, t)| order.admit(*line, *t))
            .collect();
        assert_eq!(kept, [true, true, false, false, true]);
        assert_eq!(
            order.skipped,
            [
                SkippedRow {
                    line: 3,
                    t_ns: 11,
                    reason: SkipReason::Duplicate
                },
                SkippedRow {
                    line: 4,
                    t_ns: 9,
                    reason: SkipReason::OutOfOrder { previous_ns: 11 }
                }
            ]
        );
        let counts = SkipCounts::of(&order.skipped);
        assert_eq!(
            (counts.duplicates, counts.out_of_order, counts.faults()),
            (1, 1, 2)
        );
        assert!(order.skipped[1]
            .to_error("time")
            .message
            .contains("does not increase"));
    }
}
