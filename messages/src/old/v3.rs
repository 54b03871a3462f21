//! Layouts of version 3 of the types that have a version 4 (`recordings/` made before the
//! temperature terms), converted to the current types: a version 3 matrix has no temperature
//! term, and a version 3 baseline no temperature at its spot.

use crate::types::{
    BaselinePoint, BaselineStatus, CalibrationMatrix, Decomposition, Estimator, Model, Refusal,
    RejectedReason, UncoveredReason,
};
use serde::Deserialize;

/// `geomag/CalibrationMatrix/3`.
#[derive(Deserialize)]
pub(crate) struct CalibrationMatrixV3 {
    pub(crate) station: String,
    pub(crate) sensor: String,
    pub(crate) seq: u64,
    pub(crate) t_ns: i64,
    pub(crate) model: Model,
    pub(crate) window_ns: [i64; 2],
    pub(crate) matrix: [[f64; 3]; 3],
    pub(crate) offset: [f64; 3],
    pub(crate) std_error_matrix: [[f64; 3]; 3],
    pub(crate) std_error_offset: [f64; 3],
    pub(crate) residual_rms: [f64; 3],
    pub(crate) field_uncertainty: [f64; 3],
    pub(crate) condition_number: [f64; 3],
    pub(crate) spots_used: u32,
    pub(crate) spots_rejected_ns: Vec<i64>,
    pub(crate) spots_uncovered_ns: Vec<i64>,
    pub(crate) variometer_range: [[f64; 2]; 3],
    pub(crate) decomposition: Decomposition,
    pub(crate) refusal: Option<Refusal>,
    pub(crate) covariance: [[[f64; 4]; 4]; 3],
    pub(crate) excursion_nt: f64,
    pub(crate) excursion_uncertainty: [f64; 3],
    pub(crate) offset_rate_nt_per_day: [f64; 3],
    pub(crate) estimator: Estimator,
    pub(crate) variometer_reference: Option<[f64; 3]>,
    pub(crate) state_covariance: Vec<Vec<Vec<f64>>>,
}

impl From<CalibrationMatrixV3> for CalibrationMatrix {
    fn from(v: CalibrationMatrixV3) -> CalibrationMatrix {
        CalibrationMatrix {
            station: v.station,
            sensor: v.sensor,
            seq: v.seq,
            t_ns: v.t_ns,
            model: v.model,
            window_ns: v.window_ns,
            matrix: v.matrix,
            offset: v.offset,
            std_error_matrix: v.std_error_matrix,
            std_error_offset: v.std_error_offset,
            residual_rms: v.residual_rms,
            field_uncertainty: v.field_uncertainty,
            condition_number: v.condition_number,
            spots_used: v.spots_used,
            spots_rejected_ns: v.spots_rejected_ns,
            spots_uncovered_ns: v.spots_uncovered_ns,
            variometer_range: v.variometer_range,
            decomposition: v.decomposition,
            refusal: v.refusal,
            covariance: v.covariance,
            excursion_nt: v.excursion_nt,
            excursion_uncertainty: v.excursion_uncertainty,
            offset_rate_nt_per_day: v.offset_rate_nt_per_day,
            estimator: v.estimator,
            variometer_reference: v.variometer_reference,
            state_covariance: v.state_covariance,
            temperature_terms: Vec::new(),
        }
    }
}

/// `geomag/BaselinePoint/3`.
#[derive(Deserialize)]
pub(crate) struct BaselinePointV3 {
    pub(crate) station: String,
    pub(crate) sensor: String,
    pub(crate) t_ns: i64,
    pub(crate) status: BaselineStatus,
    pub(crate) before: [f64; 3],
    pub(crate) after: [f64; 3],
    pub(crate) matrix_seq: u64,
    pub(crate) innovation: [f64; 3],
    pub(crate) uncovered_reason: Option<UncoveredReason>,
    pub(crate) rejected_reason: Option<RejectedReason>,
}

impl From<BaselinePointV3> for BaselinePoint {
    fn from(v: BaselinePointV3) -> BaselinePoint {
        BaselinePoint {
            station: v.station,
            sensor: v.sensor,
            t_ns: v.t_ns,
            status: v.status,
            before: v.before,
            after: v.after,
            matrix_seq: v.matrix_seq,
            innovation: v.innovation,
            uncovered_reason: v.uncovered_reason,
            rejected_reason: v.rejected_reason,
            temperature: [f64::NAN; 2],
        }
    }
}
