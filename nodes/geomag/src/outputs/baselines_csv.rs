//! `baselines.csv`: one row per spot — the published columns (`time,status,before_*,after_*`),
//! the variometer value paired with it (`var_u,var_v,var_w` = spot − before, nT) so the file
//! alone can be plotted, why it was uncovered (`reason`), the out-of-sample
//! `innovation_x,y,z`, the final fit's `final_status`, why the node rejected it, the
//! variometer's temperatures at the spot (`temperature_sensor,temperature_electronics`, °C;
//! empty where the record has none within `--temperature-gap`: such a spot entered the state
//! estimate without its temperature term), and the operator events announced since the spot
//! before (`event`, e.g. `relevel:xyz`). Empty cells are NaN.

use super::named;
use anyhow::{anyhow, bail, Result};
use geomag_calibration::adopted::FinalStatus;
use geomag_messages::time::{format_iso, parse_iso};
use geomag_messages::{BaselinePoint, BaselineStatus, RejectedReason, UncoveredReason};
use std::fmt::Write as _;
use std::path::Path;

/// The header of the file.
pub const HEADER: &str = "time,status,before_x,before_y,before_z,after_x,after_y,after_z,var_u,var_v,var_w,reason,innovation_x,innovation_y,innovation_z,final_status,rejected_reason,temperature_sensor,temperature_electronics,event";

const STATUSES: [BaselineStatus; 4] = [
    BaselineStatus::Used,
    BaselineStatus::Rejected,
    BaselineStatus::Uncovered,
    BaselineStatus::Late,
];

const REASONS: [UncoveredReason; 4] = [
    UncoveredReason::Gap,
    UncoveredReason::Missing,
    UncoveredReason::Outside,
    UncoveredReason::Spike,
];

/// One row.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineRow {
    /// Time of the spot (ns).
    pub t_ns: i64,
    /// What the node published for it at its own fit.
    pub status: BaselineStatus,
    /// spot − v (nT).
    pub before: [f64; 3],
    /// spot − M·v with the final matrix (nT).
    pub after: [f64; 3],
    /// The variometer value paired with it, v (nT; NaN when uncovered).
    pub variometer: [f64; 3],
    /// Why it was uncovered.
    pub reason: Option<UncoveredReason>,
    /// spot − (M·v + o) with the matrix in use before it (nT; NaN before the first matrix).
    pub innovation: [f64; 3],
    /// The final fit's view (absent in files written before the column existed).
    pub final_status: Option<FinalStatus>,
    /// Why the node rejected it: `robust` (the robust rule) or `outlier` (the state
    /// estimate's gate).
    pub rejected_reason: Option<RejectedReason>,
    /// The variometer's sensor and electronics temperatures at the spot (°C; NaN: none).
    pub temperature: [f64; 2],
    /// The operator events announced after the spot before and up to this one's instant, as
    /// `kind:components` separated by spaces (`relevel:xyz jump:z`); empty for none.
    pub event: String,
}

impl BaselineRow {
    /// The row of a published baseline, its spot's field `spot_xyz` (none: unknown) and the
    /// final fit's view.
    pub fn new(
        b: &BaselinePoint,
        spot_xyz: Option<&[f64; 3]>,
        final_status: Option<FinalStatus>,
    ) -> BaselineRow {
        BaselineRow {
            t_ns: b.t_ns,
            status: b.status,
            before: b.before,
            after: b.after,
            variometer: spot_xyz.map_or([f64::NAN; 3], |s| [0, 1, 2].map(|c| s[c] - b.before[c])),
            reason: b.uncovered_reason,
            innovation: b.innovation,
            final_status,
            rejected_reason: b.rejected_reason,
            temperature: b.temperature,
            event: String::new(),
        }
    }
}

/// Marks each operator event on the earliest row at or after its instant: the spot it
/// announces a change before.
pub fn mark_events(rows: &mut [BaselineRow], events: &[geomag_messages::OperatorEvent]) {
    for e in events {
        let first = rows
            .iter_mut()
            .filter(|r| r.t_ns >= e.t_ns)
            .min_by_key(|r| r.t_ns);
        if let Some(row) = first {
            if !row.event.is_empty() {
                row.event.push(' ');
            }
            row.event.push_str(&format!(
                "{}:{}",
                e.kind,
                geomag_messages::components_name(&e.components)
            ));
        }
    }
}

/// The file's text.
pub fn to_csv(rows: &[BaselineRow]) -> String {
    let mut out = format!("{HEADER}\n");
    let v = crate::outputs::csv_number;
    for r in rows {
        let _ = write!(out, "{},{}", format_iso(r.t_ns), r.status.as_str());
        for x in r.before.iter().chain(&r.after).chain(&r.variometer) {
            let _ = write!(out, ",{}", v(*x));
        }
        let _ = write!(out, ",{}", r.reason.map_or("", UncoveredReason::as_str));
        for x in &r.innovation {
            let _ = write!(out, ",{}", v(*x));
        }
        let _ = writeln!(
            out,
            ",{},{},{},{},{}",
            r.final_status.map_or("", FinalStatus::as_str),
            r.rejected_reason.map_or("", RejectedReason::as_str),
            v(r.temperature[0]),
            v(r.temperature[1]),
            r.event
        );
    }
    out
}

/// Reads a file written by [`to_csv`] (the columns after `after_z` may be absent, as in files
/// of earlier versions).
///
/// # Errors
/// A missing column or a malformed field, naming the file, line and field.
pub fn read(path: &Path) -> Result<Vec<BaselineRow>> {
    let text = crate::inputs::files::read_text(path)?;
    let table = geomag_formats::csv::read_table(&text).map_err(|e| anyhow!(e.in_file(path)))?;
    let column = |name: &str| table.column(name);
    let three = |names: [&str; 3]| -> Option<[usize; 3]> {
        Some([column(names[0])?, column(names[1])?, column(names[2])?])
    };
    const BEFORE: [&str; 3] = ["before_x", "before_y", "before_z"];
    const AFTER: [&str; 3] = ["after_x", "after_y", "after_z"];
    const VAR: [&str; 3] = ["var_u", "var_v", "var_w"];
    const INNOVATION: [&str; 3] = ["innovation_x", "innovation_y", "innovation_z"];
    let (Some(t_col), Some(s_col), Some(before_cols), Some(after_cols)) = (
        column("time"),
        column("status"),
        three(BEFORE),
        three(AFTER),
    ) else {
        bail!(
            "{}:{}: missing columns: expected at least time,status,before_x..after_z",
            path.display(),
            table.header_line
        );
    };
    let (var_cols, innovation_cols) = (three(VAR), three(INNOVATION));
    let (reason_col, final_col) = (column("reason"), column("final_status"));
    let rejected_col = column("rejected_reason");
    let temperature_cols = [
        column("temperature_sensor"),
        column("temperature_electronics"),
    ];
    let event_col = column("event");
    let mut rows = Vec::with_capacity(table.rows.len());
    for (line, fields) in &table.rows {
        let at =
            |name: &str, why: String| anyhow!("{}:{line}: field {name}: {why}", path.display());
        // Every row has the header's fields (the table reader checks).
        let numbers = |cols: Option<[usize; 3]>, names: [&str; 3]| -> Result<[f64; 3]> {
            let Some(cols) = cols else {
                return Ok([f64::NAN; 3]);
            };
            let mut out = [f64::NAN; 3];
            for c in 0..3 {
                let text = fields[cols[c]].as_str();
                if !text.is_empty() {
                    out[c] = text
                        .parse()
                        .map_err(|_| at(names[c], format!("not a number: {text:?}")))?;
                }
            }
            Ok(out)
        };
        let t_ns = parse_iso(&fields[t_col]).map_err(|e| at("time", e.to_string()))?;
        let status = named(&STATUSES, &fields[s_col], BaselineStatus::as_str).ok_or_else(|| {
            at(
                "status",
                format!(
                    "unknown status {:?} (used, rejected, uncovered, late)",
                    fields[s_col]
                ),
            )
        })?;
        let optional =
            |col: Option<usize>| col.map(|c| fields[c].as_str()).filter(|s| !s.is_empty());
        let reason = optional(reason_col)
            .map(|name| {
                named(&REASONS, name, UncoveredReason::as_str).ok_or_else(|| {
                    at(
                        "reason",
                        format!("unknown reason {name:?} (gap, missing, outside, spike)"),
                    )
                })
            })
            .transpose()?;
        let final_status = optional(final_col)
            .map(|name| {
                named(&FinalStatus::ALL, name, FinalStatus::as_str).ok_or_else(|| {
                    at(
                        "final_status",
                        format!(
                            "unknown status {name:?} (used, rejected, outside, uncovered, late)"
                        ),
                    )
                })
            })
            .transpose()?;
        let rejected_reason = optional(rejected_col)
            .map(|name| {
                named(
                    &[RejectedReason::Robust, RejectedReason::Outlier],
                    name,
                    RejectedReason::as_str,
                )
                .ok_or_else(|| {
                    at(
                        "rejected_reason",
                        format!("unknown reason {name:?} (robust, outlier)"),
                    )
                })
            })
            .transpose()?;
        const TEMPERATURE: [&str; 2] = ["temperature_sensor", "temperature_electronics"];
        let mut temperature = [f64::NAN; 2];
        for j in 0..2 {
            if let Some(text) = optional(temperature_cols[j]) {
                temperature[j] = text
                    .parse()
                    .map_err(|_| at(TEMPERATURE[j], format!("not a number: {text:?}")))?;
            }
        }
        rows.push(BaselineRow {
            t_ns,
            status,
            before: numbers(Some(before_cols), BEFORE)?,
            after: numbers(Some(after_cols), AFTER)?,
            variometer: numbers(var_cols, VAR)?,
            reason,
            innovation: numbers(innovation_cols, INNOVATION)?,
            final_status,
            rejected_reason,
            temperature,
            event: optional(event_col).unwrap_or_default().to_string(),
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_read_back_as_written() {
        let rows = vec![
            BaselineRow {
                t_ns: 1_600_000_000_000_000_000,
                status: BaselineStatus::Used,
                before: [1.5, -2.25, 3.0],
                after: [0.125, 0.0, -0.5],
                variometer: [20_000.1, -300.7, 44_000.0],
                reason: None,
                innovation: [f64::NAN; 3],
                final_status: Some(FinalStatus::Used),
                rejected_reason: None,
                temperature: [21.25, f64::NAN],
                event: "relevel:xyz".into(),
            },
            BaselineRow {
                t_ns: 1_600_000_060_000_000_000,
                status: BaselineStatus::Uncovered,
                before: [f64::NAN; 3],
                after: [f64::NAN; 3],
                variometer: [f64::NAN; 3],
                reason: Some(UncoveredReason::Spike),
                innovation: [f64::NAN; 3],
                final_status: Some(FinalStatus::Uncovered),
                rejected_reason: Some(RejectedReason::Outlier),
                temperature: [f64::NAN; 2],
                event: String::new(),
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("baselines.csv");
        std::fs::write(&path, to_csv(&rows)).unwrap();
        let back = read(&path).unwrap();
        // NaN ≠ NaN: compare the text each would write.
        assert_eq!(to_csv(&back), to_csv(&rows));
        assert_eq!(back[1].reason, Some(UncoveredReason::Spike));
        std::fs::write(&path, to_csv(&rows).replace(",spike,", ",spiky,")).unwrap();
        let err = read(&path).unwrap_err().to_string();
        assert!(
            err.contains("baselines.csv:3: field reason: unknown reason \"spiky\""),
            "{err}"
        );
    }
}
