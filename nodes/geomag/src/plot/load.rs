//! Loading what a figure draws: from a recorded session or from an output directory, through
//! [`crate::outputs`] (each run file's own reader).

use crate::outputs::baselines_csv::{self, BaselineRow};
use crate::outputs::{calibration_json, corrected};
use crate::outputs::{BASELINES_CSV, CALIBRATION_JSON, CORRECTED_DIR};
use crate::recording;
use anyhow::{bail, Context, Result};
use geomag_messages::time::{format_iso, NANOS_PER_MINUTE};
use geomag_messages::{
    Alert, AnyMessage, BaselinePoint, BaselineStatus, CalibrationMatrix, OperatorEvent, Topic,
    VariometerSample,
};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Everything drawn for one station and sensor.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlotData {
    /// Station id.
    pub station: String,
    /// Sensor id.
    pub sensor: String,
    /// The spots, in time order.
    pub spots: Vec<BaselineRow>,
    /// `seq` of the matrix the `after` baselines use.
    pub final_seq: Option<u64>,
    /// Every matrix published, in order.
    pub matrices: Vec<CalibrationMatrix>,
    /// Alerts about this station and sensor.
    pub alerts: Vec<Alert>,
    /// Corrected minus reference: `(bucket start, mean difference X, Y, Z in nT)` per minute.
    pub difference: Vec<(i64, [f64; 3])>,
    /// ΔF = |corrected X, Y, Z| − F, 1-minute means: `(bucket start, nT)`; empty when the
    /// record carries no F (or no reference was given: it is drawn beside the difference).
    pub delta_f: Vec<(i64, f64)>,
    /// Operator events of this station and sensor (drawn as the alerts are).
    pub events: Vec<OperatorEvent>,
}

/// A spot's row from its published baseline and its absolute value, `after` with the final
/// `matrix`.
fn spot_row(b: &BaselinePoint, spot_xyz: &[f64; 3], matrix: &[[f64; 3]; 3]) -> BaselineRow {
    let mut row = BaselineRow::new(b, Some(spot_xyz), None);
    row.after = geomag_calibration::baseline::after(spot_xyz, matrix, &row.variometer);
    row
}

/// ΔF (|X, Y, Z| − F) of corrected samples `(time, [X, Y, Z, F])` as 1-minute means of its
/// finite values; empty when no sample has F.
pub fn delta_f_series(corrected: impl IntoIterator<Item = (i64, [f64; 4])>) -> Vec<(i64, f64)> {
    let mut buckets: BTreeMap<i64, (f64, u32)> = BTreeMap::new();
    for (t, [x, y, z, f]) in corrected {
        let d = geomag_calibration::delta_f(&[x, y, z], f);
        if d.is_finite() {
            let entry = buckets
                .entry(t.div_euclid(NANOS_PER_MINUTE) * NANOS_PER_MINUTE)
                .or_insert((0.0, 0));
            entry.0 += d;
            entry.1 += 1;
        }
    }
    buckets
        .into_iter()
        .map(|(t, (sum, n))| (t, sum / f64::from(n)))
        .collect()
}

/// Corrected minus reference at the instants both have, as 1-minute means.
pub fn difference_series(
    corrected: impl IntoIterator<Item = (i64, [f64; 3])>,
    reference: &[VariometerSample],
) -> Vec<(i64, [f64; 3])> {
    let by_time: HashMap<i64, [f64; 3]> = reference.iter().map(|s| (s.t_ns, s.uvw)).collect();
    let mut buckets: BTreeMap<i64, ([f64; 3], [u32; 3])> = BTreeMap::new();
    for (t, x) in corrected {
        let Some(r) = by_time.get(&t) else { continue };
        let entry = buckets
            .entry(t.div_euclid(NANOS_PER_MINUTE) * NANOS_PER_MINUTE)
            .or_insert(([0.0; 3], [0; 3]));
        for c in 0..3 {
            let d = x[c] - r[c];
            if d.is_finite() {
                entry.0[c] += d;
                entry.1[c] += 1;
            }
        }
    }
    buckets
        .into_iter()
        .map(|(t, (sum, n))| {
            (
                t,
                [0, 1, 2].map(|c| {
                    if n[c] > 0 {
                        sum[c] / n[c] as f64
                    } else {
                        f64::NAN
                    }
                }),
            )
        })
        .collect()
}

/// The plot data of every station and sensor in a recorded session. Corrected batches are
/// compared with `reference` when given.
///
/// # Errors
/// The recording cannot be read, or it holds no calibration output to draw.
pub fn from_session(path: &Path, reference: Option<&[VariometerSample]>) -> Result<Vec<PlotData>> {
    let messages = recording::read(path)?;
    let mut spots: HashMap<(String, i64), [f64; 3]> = HashMap::new();
    let mut baselines: BTreeMap<(String, String), Vec<BaselinePoint>> = BTreeMap::new();
    let mut matrices: BTreeMap<(String, String), Vec<CalibrationMatrix>> = BTreeMap::new();
    let mut corrected: BTreeMap<(String, String), Vec<FieldRow>> = BTreeMap::new();
    let mut alerts = Vec::new();
    let mut events = Vec::new();
    for m in &messages {
        let decoded = AnyMessage::decode(&m.schema, &m.payload).with_context(|| {
            format!(
                "{}: {} at {}",
                path.display(),
                m.key,
                format_iso(m.log_time_ns)
            )
        })?;
        match decoded {
            AnyMessage::AbsoluteSpot(s) => {
                spots.insert((s.station, s.t_ns), s.xyz);
            }
            AnyMessage::BaselinePoint(b) => baselines
                .entry((b.station.clone(), b.sensor.clone()))
                .or_default()
                .push(b),
            AnyMessage::CalibrationMatrix(c) => matrices
                .entry((c.station.clone(), c.sensor.clone()))
                .or_default()
                .push(c),
            // The 1-s corrected stream, not the one-minute values (the same type).
            AnyMessage::CorrectedBatch(b)
                if reference.is_some()
                    && matches!(Topic::parse(&m.key), Ok(Topic::Corrected { .. })) =>
            {
                corrected
                    .entry((b.station.clone(), b.sensor.clone()))
                    .or_default()
                    .extend(b.samples.iter().map(|s| {
                        let [x, y, z] = s.xyz;
                        (s.t_ns, [x, y, z, s.f])
                    }))
            }
            AnyMessage::Alert(a) => alerts.push(a),
            AnyMessage::OperatorEvent(e) => events.push(e),
            _ => {}
        }
    }
    if matrices.is_empty() {
        bail!(
            "{}: no calibration matrix in this recording: nothing to plot (record the calibration outputs, `geomag/*/calibration/**`)",
            path.display()
        );
    }
    let mut out = Vec::new();
    for ((station, sensor), mut ms) in matrices {
        ms.sort_by_key(|m| m.seq);
        let last = ms.last().expect("at least one matrix");
        let mut points: Vec<BaselineRow> = baselines
            .remove(&(station.clone(), sensor.clone()))
            .unwrap_or_default()
            .iter()
            .filter_map(|b| {
                spots
                    .get(&(station.clone(), b.t_ns))
                    .map(|xyz| spot_row(b, xyz, &last.matrix))
            })
            .collect();
        // The final fit decides which spots it used.
        for p in &mut points {
            if p.status == BaselineStatus::Used && last.spots_rejected_ns.contains(&p.t_ns) {
                p.status = BaselineStatus::Rejected;
            }
        }
        points.sort_by_key(|p| p.t_ns);
        let (difference, delta_f) = match (
            reference,
            corrected.remove(&(station.clone(), sensor.clone())),
        ) {
            (Some(r), Some(mut c)) => {
                c.sort_by_key(|s| s.0);
                (
                    difference_series(c.iter().map(|(t, v)| (*t, [v[0], v[1], v[2]])), r),
                    delta_f_series(c),
                )
            }
            _ => (Vec::new(), Vec::new()),
        };
        out.push(PlotData {
            alerts: alerts
                .iter()
                .filter(|a| a.station == station && a.sensor.as_ref().is_none_or(|s| *s == sensor))
                .cloned()
                .collect(),
            events: events
                .iter()
                .filter(|e| e.station == station && e.sensor == sensor)
                .cloned()
                .collect(),
            final_seq: Some(last.seq),
            station,
            sensor,
            spots: points,
            matrices: ms,
            difference,
            delta_f,
        });
    }
    Ok(out)
}

/// A time and X, Y, Z, F (nT).
type FieldRow = (i64, [f64; 4]);

/// The plot data of an output directory of `run` or `demo`: its `session.mcap` when there is
/// one (every matrix over time); else `calibration.json` and `baselines.csv` (the final matrix
/// only).
///
/// # Errors
/// Missing or malformed files, naming file, line and field.
pub fn from_dir(dir: &Path, reference: Option<&[VariometerSample]>) -> Result<Vec<PlotData>> {
    let session = dir.join("session.mcap");
    if session.is_file() {
        return from_session(&session, reference);
    }
    let json_path = dir.join(CALIBRATION_JSON);
    let csv_path = dir.join(BASELINES_CSV);
    if !json_path.is_file() || !csv_path.is_file() {
        bail!(
            "{}: neither a session.mcap nor calibration.json and baselines.csv: not an output directory of `geomag run` or `geomag demo`",
            dir.display()
        );
    }
    let calibration = calibration_json::read_file(&json_path)?;
    let spots = baselines_csv::read(&csv_path)?;
    let (difference, delta_f) = match reference {
        Some(r) => {
            let corrected = corrected::read_dir(&dir.join(CORRECTED_DIR))?;
            (
                difference_series(corrected.iter().map(|(t, v)| (*t, [v[0], v[1], v[2]])), r),
                delta_f_series(corrected),
            )
        }
        None => (Vec::new(), Vec::new()),
    };
    Ok(vec![PlotData {
        station: calibration.station.unwrap_or_default(),
        sensor: calibration.sensor.unwrap_or_default(),
        spots,
        final_seq: calibration.seq,
        matrices: Vec::new(),
        alerts: Vec::new(),
        difference,
        delta_f,
        events: Vec::new(),
    }])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn difference_series_averages_per_minute_at_common_instants() {
        let reference: Vec<VariometerSample> = (0..120)
            .map(|k| VariometerSample {
                t_ns: k * 1_000_000_000,
                uvw: [1.0, 2.0, 3.0],
                f: f64::NAN,
                temperature_c: f64::NAN,
                temperature_electronics_c: f64::NAN,
            })
            .collect();
        let corrected = (0..180).map(|k| (k * 1_000_000_000, [1.5, 2.0, 3.0 + k as f64]));
        let d = difference_series(corrected, &reference);
        assert_eq!(d.len(), 2);
        assert_eq!(d[0].0, 0);
        assert_eq!(d[0].1[0], 0.5);
        assert_eq!(d[0].1[2], 29.5);
        assert_eq!(d[1].1[2], 89.5);
    }
}
