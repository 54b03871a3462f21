//! Layouts of version 1, so that recordings made before version 2 still decode. Each converts
//! to the next version's layout (or the current type), with the fields version 1 did not carry
//! unknown (NaN, `None`) or neutral (a zero drift rate).

use super::v2::{BaselinePointV2, CalibrationMatrixV2};
use crate::types::{
    AbsoluteSpot, BaselineStatus, ComponentDetection, CorrectedBatch, CorrectedSample,
    Decomposition, Diagnostic, Model, Refusal, VariometerBatch, VariometerSample,
};
use serde::Deserialize;

/// `geomag/AbsoluteSpot/1`.
#[derive(Deserialize)]
pub(crate) struct AbsoluteSpotV1 {
    station: String,
    instrument: String,
    pier: String,
    t_ns: i64,
    xyz: [f64; 3],
    f: f64,
    d_deg: f64,
    i_deg: f64,
    sigma: Option<[f64; 3]>,
}

impl From<AbsoluteSpotV1> for AbsoluteSpot {
    fn from(v: AbsoluteSpotV1) -> AbsoluteSpot {
        AbsoluteSpot {
            station: v.station,
            instrument: v.instrument,
            pier: v.pier,
            t_ns: v.t_ns,
            xyz: v.xyz,
            f: v.f,
            d_deg: v.d_deg,
            i_deg: v.i_deg,
            sigma: v.sigma,
            variometer: None,
        }
    }
}

/// `geomag/CalibrationMatrix/1`. Its refusal reasons are the first three of version 2 (same
/// variant indexes on the wire).
#[derive(Deserialize)]
pub(crate) struct CalibrationMatrixV1 {
    station: String,
    sensor: String,
    seq: u64,
    t_ns: i64,
    model: Model,
    window_ns: [i64; 2],
    matrix: [[f64; 3]; 3],
    offset: [f64; 3],
    std_error_matrix: [[f64; 3]; 3],
    std_error_offset: [f64; 3],
    residual_rms: [f64; 3],
    field_uncertainty: [f64; 3],
    condition_number: [f64; 3],
    spots_used: u32,
    spots_rejected_ns: Vec<i64>,
    spots_uncovered_ns: Vec<i64>,
    variometer_range: [[f64; 2]; 3],
    decomposition: Decomposition,
    refusal: Option<Refusal>,
}

impl From<CalibrationMatrixV1> for CalibrationMatrixV2 {
    fn from(v: CalibrationMatrixV1) -> CalibrationMatrixV2 {
        CalibrationMatrixV2 {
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
            covariance: [[[f64::NAN; 4]; 4]; 3],
            excursion_nt: f64::NAN,
            excursion_uncertainty: [f64::NAN; 3],
            offset_rate_nt_per_day: [0.0; 3],
        }
    }
}

/// `geomag/BaselinePoint/1`.
#[derive(Deserialize)]
pub(crate) struct BaselinePointV1 {
    station: String,
    sensor: String,
    t_ns: i64,
    status: BaselineStatus,
    before: [f64; 3],
    after: [f64; 3],
    matrix_seq: u64,
}

impl From<BaselinePointV1> for BaselinePointV2 {
    fn from(v: BaselinePointV1) -> BaselinePointV2 {
        BaselinePointV2 {
            station: v.station,
            sensor: v.sensor,
            t_ns: v.t_ns,
            status: v.status,
            before: v.before,
            after: v.after,
            matrix_seq: v.matrix_seq,
            innovation: [f64::NAN; 3],
            uncovered_reason: None,
        }
    }
}

/// `geomag/Diagnostic/1`.
#[derive(Deserialize)]
pub(crate) struct DiagnosticV1 {
    station: String,
    sensor: String,
    t_ns: i64,
    matrix_seq: u64,
    before: [ComponentDetection; 3],
    after: [ComponentDetection; 3],
}

impl From<DiagnosticV1> for Diagnostic {
    fn from(v: DiagnosticV1) -> Diagnostic {
        Diagnostic {
            station: v.station,
            sensor: v.sensor,
            t_ns: v.t_ns,
            matrix_seq: v.matrix_seq,
            before: v.before,
            after: v.after,
            innovations: None,
        }
    }
}

/// `geomag/VariometerBatch/1`: its samples had no electronics temperature.
#[derive(Deserialize)]
pub(crate) struct VariometerBatchV1 {
    station: String,
    sensor: String,
    samples: Vec<VariometerSampleV1>,
}

#[derive(Deserialize)]
struct VariometerSampleV1 {
    t_ns: i64,
    uvw: [f64; 3],
    f: f64,
    temperature_c: f64,
}

impl From<VariometerBatchV1> for VariometerBatch {
    fn from(v: VariometerBatchV1) -> VariometerBatch {
        VariometerBatch {
            station: v.station,
            sensor: v.sensor,
            samples: v
                .samples
                .into_iter()
                .map(|s| VariometerSample {
                    t_ns: s.t_ns,
                    uvw: s.uvw,
                    f: s.f,
                    temperature_c: s.temperature_c,
                    temperature_electronics_c: f64::NAN,
                })
                .collect(),
        }
    }
}

/// `geomag/CorrectedBatch/1`: no `sigma_nt`.
#[derive(Deserialize)]
pub(crate) struct CorrectedBatchV1 {
    station: String,
    sensor: String,
    matrix_seq: u64,
    stale: bool,
    samples: Vec<CorrectedSample>,
}

impl From<CorrectedBatchV1> for CorrectedBatch {
    fn from(v: CorrectedBatchV1) -> CorrectedBatch {
        CorrectedBatch {
            station: v.station,
            sensor: v.sensor,
            matrix_seq: v.matrix_seq,
            stale: v.stale,
            sigma_nt: [f64::NAN; 3],
            samples: v.samples,
        }
    }
}
