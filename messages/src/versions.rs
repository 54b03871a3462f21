//! Each message type's identity on the wire ([`Message`]): its schema name, version and fields,
//! its topic and log time, and the older versions it still decodes (the layouts in
//! `old/`). Kept apart from the types themselves, which `old/` converts into, so that no two
//! modules import each other.

use crate::keys::{CalibrationStream, Topic};
use crate::message::Message;
use crate::types::{
    AbsoluteSpot, Alert, BaselinePoint, CalibrationMatrix, CorrectedBatch, Diagnostic,
    OperatorEvent, VariometerBatch,
};

impl Message for VariometerBatch {
    const TYPE: &'static str = "VariometerBatch";
    const VERSION: u16 = 2;
    const FIELDS: &'static str = "station: string, sensor: string, samples: [ { t_ns: i64 (ns since Unix epoch, UTC), uvw: [f64; 3] (nT, NaN = missing), f: f64 (nT, NaN = none), temperature_c: f64 (sensor, NaN = none), temperature_electronics_c: f64 (NaN = none) } ]";
    fn decode_older(version: u16, body: &[u8]) -> Option<Result<Self, crate::CodecError>> {
        crate::old::variometer_batch(version, body)
    }
    fn topic(&self) -> Topic {
        Topic::Variometer {
            station: self.station.clone(),
            sensor: self.sensor.clone(),
        }
    }
    fn log_time_ns(&self) -> i64 {
        self.samples.first().map_or(0, |s| s.t_ns)
    }
}

impl Message for AbsoluteSpot {
    const TYPE: &'static str = "AbsoluteSpot";
    const VERSION: u16 = 2;
    const FIELDS: &'static str = "station: string, instrument: string, pier: string, t_ns: i64, xyz: [f64; 3] (nT), f: f64 (nT, NaN = none), d_deg: f64, i_deg: f64, sigma: option<[f64; 3]> (nT), variometer: option<[f64; 3]> (nT, raw U, V, W the spot was reduced with)";
    fn decode_older(version: u16, body: &[u8]) -> Option<Result<Self, crate::CodecError>> {
        crate::old::absolute_spot(version, body)
    }
    fn topic(&self) -> Topic {
        Topic::Absolute {
            station: self.station.clone(),
            instrument: self.instrument.clone(),
        }
    }
    fn log_time_ns(&self) -> i64 {
        self.t_ns
    }
}

impl Message for CalibrationMatrix {
    const TYPE: &'static str = "CalibrationMatrix";
    const VERSION: u16 = 4;
    const FIELDS: &'static str = "station, sensor: string, seq: u64, t_ns: i64, model: enum { Full, OffsetsOnly }, window_ns: [i64; 2], matrix: [[f64; 3]; 3], offset: [f64; 3] (nT), std_error_matrix: [[f64; 3]; 3], std_error_offset: [f64; 3], residual_rms: [f64; 3], field_uncertainty: [f64; 3], condition_number: [f64; 3], spots_used: u32, spots_rejected_ns: [i64], spots_uncovered_ns: [i64], variometer_range: [[f64; 2]; 3], decomposition: { scale: [f64; 3], alpha_deg, beta_deg, gamma_deg: f64, non_orthogonality_deg: [f64; 3], reflection: bool }, refusal: option<enum { TooFewSpots { got, need: u32 }, IllConditioned { condition_number, limit: f64 }, FieldUncertainty { uncertainty_nt, limit_nt: f64 }, Undetermined { new, current: [f64; 3] (nT) }, Implausible { scale, non_orthogonality_deg: [f64; 3] } }>, covariance: [[[f64; 4]; 4]; 3] (per X, Y, Z over m1, m2, m3, offset), excursion_nt: f64, excursion_uncertainty: [f64; 3] (nT), offset_rate_nt_per_day: [f64; 3], estimator: enum { Window, State }, variometer_reference: option<[f64; 3]> (nT), state_covariance: [[[f64]]] (per X, Y, Z over m1, m2, m3, b, then each temperature term's κ), temperature_terms: [ { temperature: enum { Sensor, Electronics }, reference_c: f64 (°C), coefficient_nt_per_c: [f64; 3], std_error_nt_per_c: [f64; 3] (nT/°C) } ]";
    fn decode_older(version: u16, body: &[u8]) -> Option<Result<Self, crate::CodecError>> {
        crate::old::calibration_matrix(version, body)
    }
    fn topic(&self) -> Topic {
        Topic::Calibration {
            station: self.station.clone(),
            sensor: self.sensor.clone(),
            stream: CalibrationStream::Matrix,
        }
    }
    fn log_time_ns(&self) -> i64 {
        self.t_ns
    }
}

impl Message for BaselinePoint {
    const TYPE: &'static str = "BaselinePoint";
    const VERSION: u16 = 4;
    const FIELDS: &'static str = "station, sensor: string, t_ns: i64, status: enum { Used, Rejected, Uncovered, Late }, before: [f64; 3] (nT), after: [f64; 3] (nT), matrix_seq: u64, innovation: [f64; 3] (nT, NaN = none), uncovered_reason: option<enum { Gap, Missing, Outside, Spike }>, rejected_reason: option<enum { Robust, Outlier }>, temperature: [f64; 2] (°C, sensor and electronics at the spot, NaN = none)";
    fn decode_older(version: u16, body: &[u8]) -> Option<Result<Self, crate::CodecError>> {
        crate::old::baseline_point(version, body)
    }
    fn topic(&self) -> Topic {
        Topic::Calibration {
            station: self.station.clone(),
            sensor: self.sensor.clone(),
            stream: CalibrationStream::Baseline,
        }
    }
    fn log_time_ns(&self) -> i64 {
        self.t_ns
    }
}

impl Message for Diagnostic {
    const TYPE: &'static str = "Diagnostic";
    const VERSION: u16 = 2;
    const FIELDS: &'static str = "station, sensor: string, t_ns: i64, matrix_seq: u64, before, after: [ { slopes, std_errors, correlations: [f64; 3], verdict: enum { Ok, Scale, Orientation, Undetermined } }; 3 ], innovations: option<[ { slopes, std_errors, correlations: [f64; 3], verdict }; 3 ]>";
    fn decode_older(version: u16, body: &[u8]) -> Option<Result<Self, crate::CodecError>> {
        crate::old::diagnostic(version, body)
    }
    fn topic(&self) -> Topic {
        Topic::Calibration {
            station: self.station.clone(),
            sensor: self.sensor.clone(),
            stream: CalibrationStream::Diagnostic,
        }
    }
    fn log_time_ns(&self) -> i64 {
        self.t_ns
    }
}

impl Message for CorrectedBatch {
    const TYPE: &'static str = "CorrectedBatch";
    const VERSION: u16 = 2;
    const FIELDS: &'static str = "station, sensor: string, matrix_seq: u64, stale: bool, sigma_nt: [f64; 3] (nT, the batch's largest 1σ per X, Y, Z, NaN = unknown), samples: [ { t_ns: i64, xyz: [f64; 3] (nT, NaN = missing), f: f64 (nT, NaN = none), extrapolated: bool } ]";
    fn decode_older(version: u16, body: &[u8]) -> Option<Result<Self, crate::CodecError>> {
        crate::old::corrected_batch(version, body)
    }
    fn topic(&self) -> Topic {
        Topic::Corrected {
            station: self.station.clone(),
            sensor: self.sensor.clone(),
        }
    }
    fn log_time_ns(&self) -> i64 {
        self.samples.first().map_or(0, |s| s.t_ns)
    }
}

impl Message for Alert {
    const TYPE: &'static str = "Alert";
    const VERSION: u16 = 3;
    const FIELDS: &'static str = "station: string, sensor, node, stream: option<string>, t_ns: i64, kind: enum { Gap, Jump, Drift, Scale, Orientation, Residuals, Silent, Late, Claim, Cadence }, severity: enum { Info, Warning, Critical }, size: f64, span_ns: option<[i64; 2]>, confidence: f64, cleared: bool, text: string";
    fn topic(&self) -> Topic {
        match (&self.sensor, &self.node) {
            (Some(sensor), None) => Topic::Calibration {
                station: self.station.clone(),
                sensor: sensor.clone(),
                stream: CalibrationStream::Alert,
            },
            (_, node) => Topic::NodeAlert {
                station: self.station.clone(),
                node: node.clone().unwrap_or_else(|| "unknown".to_string()),
            },
        }
    }
    fn decode_older(version: u16, body: &[u8]) -> Option<Result<Self, crate::CodecError>> {
        crate::old::alert(version, body)
    }
    fn log_time_ns(&self) -> i64 {
        self.t_ns
    }
}

impl Message for OperatorEvent {
    const TYPE: &'static str = "OperatorEvent";
    const VERSION: u16 = 1;
    const FIELDS: &'static str = "station, sensor: string, t_ns: i64 (the change's instant), kind: enum { Jump, Relevel, Replace }, components: [bool; 3] (X, Y, Z concerned), note: string";
    fn topic(&self) -> Topic {
        Topic::Event {
            station: self.station.clone(),
            sensor: self.sensor.clone(),
        }
    }
    fn log_time_ns(&self) -> i64 {
        self.t_ns
    }
}
