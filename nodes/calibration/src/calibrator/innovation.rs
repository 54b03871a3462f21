//! A due spot against the matrix in use before it (its innovation), and the detection on the
//! recent innovations.

use crate::baseline::{self, apply};
use crate::detection::{detect, detect_innovations, worst_std_error};
use crate::fit::SpotPair;
use crate::lsq::PARAMETERS;
use crate::monitor::{Innovation, MonitorSettings};
use geomag_messages::{CalibrationMatrix, Diagnostic, Model};
use std::collections::VecDeque;

/// One spot's out-of-sample check, as the detection on innovations needs it.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub(super) struct RecentInnovation {
    pub(super) variometer: [f64; 3],
    pub(super) innovation: [f64; 3],
    pub(super) weights: [f64; 3],
    /// Standard errors of the coefficients of the matrix that predicted it.
    pub(super) matrix_std_error: [[f64; 3]; 3],
}

/// Adds a spot's innovation to the `recent` ones the detection runs on, keeping the newest
/// `detection_spots` of them (at least one).
pub(super) fn push_recent(
    recent: &mut VecDeque<RecentInnovation>,
    innovation: RecentInnovation,
    monitor: &MonitorSettings,
) {
    recent.push_back(innovation);
    while recent.len() > monitor.detection_spots.max(1) {
        recent.pop_front();
    }
}

/// The detection of paper §2 on the innovations of the recent spots, once they outnumber the
/// regression's parameters twice.
pub(super) fn innovations_detection(
    recent: &VecDeque<RecentInnovation>,
) -> Option<[geomag_messages::ComponentDetection; 3]> {
    if recent.len() < 2 * PARAMETERS {
        return None;
    }
    let v: Vec<[f64; 3]> = recent.iter().map(|r| r.variometer).collect();
    let i: Vec<[f64; 3]> = recent.iter().map(|r| r.innovation).collect();
    let w: Vec<[f64; 3]> = recent.iter().map(|r| r.weights).collect();
    let matrix_se = worst_std_error(recent.iter().map(|r| &r.matrix_std_error));
    Some(detect_innovations(&v, &i, &w, &matrix_se))
}

/// `spot − (M·v + o(t))` with a published matrix (its offsets on their drift line).
pub(super) fn innovation_against(matrix: &CalibrationMatrix, pair: &SpotPair) -> [f64; 3] {
    let predicted = apply(
        &matrix.matrix,
        &matrix.offset_at(pair.t_ns),
        &pair.variometer,
    );
    [0, 1, 2].map(|c| pair.spot[c] - predicted[c])
}

/// The spot against the matrix in use before it, with the innovation's predicted standard
/// deviation (see [`crate::monitor`]): the scatter and the slopes' uncertainty come from the
/// newest full matrix (an offsets-only refit on a few spots cannot measure them), the
/// offsets' uncertainty from the matrix in use.
pub(super) fn innovation_of(
    settings: &MonitorSettings,
    full: &CalibrationMatrix,
    current: &CalibrationMatrix,
    level_centre: [f64; 3],
    pair: &SpotPair,
) -> Innovation {
    let predicted = apply(
        &current.matrix,
        &current.offset_at(pair.t_ns),
        &pair.variometer,
    );
    // The spots' scatter σ from the n − 4 variance of the full fit's residuals (its RMS is
    // over n). σ is estimated with n − 4 degrees of freedom: widened by the first
    // Cornish–Fisher term of Student's t at the critical z, 1 + (z² + 1)/(4ν), the tests'
    // normal thresholds keep their false-alarm rate (12 % at the 48 spots the monitor arms
    // on, 3 % at 192).
    let n = f64::from(full.spots_used);
    let dof = n - PARAMETERS as f64;
    let student = 1.0 + (settings.z_critical.powi(2) + 1.0) / (4.0 * dof);
    let scatter = |c: usize| {
        if dof > 0.0 {
            full.residual_rms[c] * (n / dof).sqrt() * student
        } else {
            f64::INFINITY
        }
    };
    let from_level_centre = [0, 1, 2].map(|j| pair.variometer[j] - level_centre[j]);
    let level = baseline::after(&pair.spot, &current.matrix, &from_level_centre);
    // The slopes' errors weigh with the distance from the middle of the fitted range.
    let from_centre = [0, 1, 2].map(|j| {
        let [lo, hi] = full.variometer_range[j];
        pair.variometer[j] - 0.5 * (lo + hi)
    });
    Innovation {
        t_ns: pair.t_ns,
        residual: [0, 1, 2].map(|c| pair.spot[c] - predicted[c]),
        level,
        sigma: [0, 1, 2].map(|c| {
            let slopes: f64 = (0..3)
                .map(|j| (full.std_error_matrix[c][j] * from_centre[j]).powi(2))
                .sum();
            let offsets = if current.model == Model::Full {
                full.field_uncertainty[c]
            } else {
                current.field_uncertainty[c].max(full.field_uncertainty[c])
            };
            let variance = scatter(c).powi(2) + offsets.powi(2) + slopes;
            let sigma = variance.sqrt();
            if sigma.is_finite() {
                sigma.max(settings.min_sigma_nt)
            } else {
                f64::INFINITY
            }
        }),
        variometer: pair.variometer,
        matrix_std_error: full.std_error_matrix,
    }
}

/// The detection of paper §2 over the spots used, before and after `matrix`, and on the recent
/// innovations.
pub(super) fn diagnostic(
    t_ns: i64,
    matrix: &CalibrationMatrix,
    used: &[&SpotPair],
    recent: &VecDeque<RecentInnovation>,
) -> Diagnostic {
    let v: Vec<[f64; 3]> = used.iter().map(|p| p.variometer).collect();
    let w: Vec<[f64; 3]> = used.iter().map(|p| p.weights()).collect();
    let before: Vec<[f64; 3]> = used
        .iter()
        .map(|p| baseline::before(&p.spot, &p.variometer))
        .collect();
    let after: Vec<[f64; 3]> = used
        .iter()
        .map(|p| baseline::after(&p.spot, &matrix.matrix, &p.variometer))
        .collect();
    Diagnostic {
        station: matrix.station.clone(),
        sensor: matrix.sensor.clone(),
        t_ns,
        matrix_seq: matrix.seq,
        before: detect(&v, &before, &w),
        after: detect(&v, &after, &w),
        innovations: innovations_detection(recent),
    }
}
