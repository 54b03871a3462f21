//! Layouts of version 2 of the types that have a version 3 (`recordings/` made before the
//! state estimate), converted to version 3: a version 2 matrix was made by the window
//! estimator, and a version 2 rejection was the robust rule's.

use super::v3::{BaselinePointV3, CalibrationMatrixV3};
use crate::types::{
    BaselineStatus, Decomposition, Estimator, Model, Refusal, RejectedReason, UncoveredReason,
};
use serde::Deserialize;

/// `geomag/CalibrationMatrix/2`.
#[derive(Deserialize)]
pub(crate) struct CalibrationMatrixV2 {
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
}

impl From<CalibrationMatrixV2> for CalibrationMatrixV3 {
    fn from(v: CalibrationMatrixV2) -> CalibrationMatrixV3 {
        CalibrationMatrixV3 {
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
            estimator: Estimator::Window,
            variometer_reference: None,
            state_covariance: Vec::new(),
        }
    }
}

/// `geomag/BaselinePoint/2`.
#[derive(Deserialize)]
pub(crate) struct BaselinePointV2 {
    pub(crate) station: String,
    pub(crate) sensor: String,
    pub(crate) t_ns: i64,
    pub(crate) status: BaselineStatus,
    pub(crate) before: [f64; 3],
    pub(crate) after: [f64; 3],
    pub(crate) matrix_seq: u64,
    pub(crate) innovation: [f64; 3],
    pub(crate) uncovered_reason: Option<UncoveredReason>,
}

impl From<BaselinePointV2> for BaselinePointV3 {
    fn from(v: BaselinePointV2) -> BaselinePointV3 {
        BaselinePointV3 {
            rejected_reason: (v.status == BaselineStatus::Rejected)
                .then_some(RejectedReason::Robust),
            station: v.station,
            sensor: v.sensor,
            t_ns: v.t_ns,
            status: v.status,
            before: v.before,
            after: v.after,
            matrix_seq: v.matrix_seq,
            innovation: v.innovation,
            uncovered_reason: v.uncovered_reason,
        }
    }
}
