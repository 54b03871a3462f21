//! Earlier payload layouts and the version dispatch: each type's reader of the versions before
//! its current one. A version is decoded as its own layout and converted forward one version
//! at a time, so that adding a version touches only the newest conversion.

mod v1;
mod v2;
mod v3;

use crate::types::{
    AbsoluteSpot, Alert, BaselinePoint, CalibrationMatrix, CorrectedBatch, Diagnostic,
    VariometerBatch,
};
use crate::CodecError;

type Older<T> = Option<Result<T, CodecError>>;

fn decode<T: serde::de::DeserializeOwned>(
    type_name: &'static str,
    body: &[u8],
) -> Result<T, CodecError> {
    crate::codec::decode_body(type_name, body)
}

/// `AbsoluteSpot` 1.
pub(crate) fn absolute_spot(version: u16, body: &[u8]) -> Older<AbsoluteSpot> {
    (version == 1).then(|| decode::<v1::AbsoluteSpotV1>("AbsoluteSpot", body).map(Into::into))
}

/// `CalibrationMatrix` 1 to 3.
pub(crate) fn calibration_matrix(version: u16, body: &[u8]) -> Older<CalibrationMatrix> {
    let name = "CalibrationMatrix";
    let v3 = match version {
        1 => decode::<v1::CalibrationMatrixV1>(name, body)
            .map(|v| v3::CalibrationMatrixV3::from(v2::CalibrationMatrixV2::from(v))),
        2 => decode::<v2::CalibrationMatrixV2>(name, body).map(Into::into),
        3 => decode::<v3::CalibrationMatrixV3>(name, body),
        _ => return None,
    };
    Some(v3.map(Into::into))
}

/// `BaselinePoint` 1 to 3.
pub(crate) fn baseline_point(version: u16, body: &[u8]) -> Older<BaselinePoint> {
    let name = "BaselinePoint";
    let v3 = match version {
        1 => decode::<v1::BaselinePointV1>(name, body)
            .map(|v| v3::BaselinePointV3::from(v2::BaselinePointV2::from(v))),
        2 => decode::<v2::BaselinePointV2>(name, body).map(Into::into),
        3 => decode::<v3::BaselinePointV3>(name, body),
        _ => return None,
    };
    Some(v3.map(Into::into))
}

/// `Diagnostic` 1.
pub(crate) fn diagnostic(version: u16, body: &[u8]) -> Older<Diagnostic> {
    (version == 1).then(|| decode::<v1::DiagnosticV1>("Diagnostic", body).map(Into::into))
}

/// `Alert` 1 and 2: version 2 added the kind `Claim` after the others, version 3 `Cadence`
/// after it, so a version 1 or 2 body is a version 3 one.
pub(crate) fn alert(version: u16, body: &[u8]) -> Older<Alert> {
    (version == 1 || version == 2).then(|| decode("Alert", body))
}

/// `VariometerBatch` 1: no electronics temperature.
pub(crate) fn variometer_batch(version: u16, body: &[u8]) -> Older<VariometerBatch> {
    (version == 1).then(|| decode::<v1::VariometerBatchV1>("VariometerBatch", body).map(Into::into))
}

/// `CorrectedBatch` 1: no uncertainty (NaN).
pub(crate) fn corrected_batch(version: u16, body: &[u8]) -> Older<CorrectedBatch> {
    (version == 1).then(|| decode::<v1::CorrectedBatchV1>("CorrectedBatch", body).map(Into::into))
}
