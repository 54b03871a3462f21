//! Samples corrected with a published matrix: its temperature terms, the corrected field and
//! its 1σ, the corrected batches.

use super::{CalibratorSettings, Output, SensorState, Stats};
use crate::baseline::{apply_with_temperature, TemperatureTerms};
use crate::pairing::temperature_at;
use crate::state_space::{StateCovariance, KAPPA, STATE_DIMENSION};
use geomag_messages::time::NANOS_PER_DAY;
use geomag_messages::{CalibrationMatrix, CorrectedBatch, CorrectedSample, VariometerSample};

/// A published matrix's temperature terms, as the correction applies them.
pub fn temperature_terms(matrix: &CalibrationMatrix) -> TemperatureTerms {
    let mut terms = TemperatureTerms::NONE;
    for term in &matrix.temperature_terms {
        let j = term.temperature.index();
        terms.reference[j] = Some(term.reference_c);
        for k in 0..3 {
            terms.coefficient[k][j] = term.coefficient_nt_per_c[k];
        }
    }
    terms
}

/// What correcting samples with a published matrix needs beyond the message, derived once per
/// matrix (not per sample): its temperature terms and, under the state estimate, its state
/// covariance in the full state's order.
#[derive(Debug, Clone, PartialEq)]
pub struct Correction {
    terms: TemperatureTerms,
    /// `u_ref` and the state covariance per X, Y, Z.
    state: Option<([f64; 3], [StateCovariance; 3])>,
}

impl Correction {
    /// The correction by `matrix`.
    pub fn of(matrix: &CalibrationMatrix) -> Correction {
        let terms = temperature_terms(matrix);
        // The published state's terms in the full state's order.
        let mut on: Vec<usize> = (0..KAPPA).collect();
        on.extend(
            matrix
                .temperature_terms
                .iter()
                .map(|t| KAPPA + t.temperature.index()),
        );
        let state = match (
            &matrix.variometer_reference,
            matrix.state_covariance.as_slice(),
        ) {
            (Some(reference), [x, y, z])
                if [x, y, z]
                    .iter()
                    .all(|c| c.len() == on.len() && c.iter().all(|row| row.len() == on.len())) =>
            {
                let covariance = [x, y, z].map(|c| {
                    let mut full = [[0.0; STATE_DIMENSION]; STATE_DIMENSION];
                    for (a, &i) in on.iter().enumerate() {
                        for (b, &j) in on.iter().enumerate() {
                            full[i][j] = c[a][b];
                        }
                    }
                    full
                });
                Some((*reference, covariance))
            }
            _ => None,
        };
        Correction { terms, state }
    }

    /// The 1σ (nT) of each component of a sample corrected with `matrix` (the one this was
    /// made of): √(gᵀ·C·g). Under the state estimate C is the matrix's state covariance grown
    /// by the random walks since its instant (the filter's prediction) and g = (u − u_ref, 1,
    /// T − T_ref …), a missing temperature's term 0; else C is the fit's covariance over (m1,
    /// m2, m3, offset) and g = (u, 1). NaN where unknown.
    pub fn sigma(
        &self,
        settings: &CalibratorSettings,
        matrix: &CalibrationMatrix,
        sample: &VariometerSample,
        temperature: &[f64; 2],
    ) -> [f64; 3] {
        use crate::state_space::{drift_per_day, regressors, sigma};
        let u = &sample.uvw;
        match &self.state {
            Some((reference, covariance)) => {
                let days = (sample.t_ns - matrix.t_ns).max(0) as f64 / NANOS_PER_DAY as f64;
                let g = regressors(u, reference, temperature, &self.terms.reference);
                let drift = drift_per_day(&settings.state);
                covariance.map(|c| sigma(&c, &g, &drift, days))
            }
            None => {
                let g = [u[0], u[1], u[2], 1.0];
                matrix.covariance.map(|c| sigma(&c, &g, &[0.0; 4], 0.0))
            }
        }
    }

    /// Corrects one sample with `matrix` (the formula of [`apply_with_temperature`]), the
    /// temperatures `temperature` (°C; NaN: none) being the sample's.
    pub fn correct(
        &self,
        settings: &CalibratorSettings,
        matrix: &CalibrationMatrix,
        sample: &VariometerSample,
        temperature: &[f64; 2],
    ) -> CorrectedSample {
        let xyz = apply_with_temperature(
            &matrix.matrix,
            &matrix.offset_at(sample.t_ns),
            &self.terms,
            &sample.uvw,
            temperature,
        );
        let extrapolated = (0..3).any(|j| {
            let [lo, hi] = matrix.variometer_range[j];
            let margin = settings.extrapolation_margin * (hi - lo);
            let v = sample.uvw[j];
            v.is_finite() && (v < lo - margin || v > hi + margin)
        });
        CorrectedSample {
            t_ns: sample.t_ns,
            xyz,
            f: sample.f + settings.f_pier_correction_nt,
            extrapolated,
        }
    }
}

/// The variometer's temperatures at a spot's instant ([`temperature_at`]; NaN: none).
pub(super) fn spot_temperature(
    settings: &CalibratorSettings,
    sensor: &SensorState,
    t_ns: i64,
) -> [f64; 2] {
    if !sensor.held_temperature.seen() {
        return [f64::NAN; 2];
    }
    temperature_at(sensor.samples.iter(), t_ns, settings.temperature_gap_ns)
}

pub(super) fn flush_corrected(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    station: &str,
    sensor: &str,
    matrix: Option<(u64, i64)>,
    (samples, sigma): (&mut Vec<CorrectedSample>, &mut [f64; 3]),
    out: &mut Vec<Output>,
) {
    let sigma_nt = std::mem::replace(sigma, [f64::NAN; 3]);
    let (Some((seq, matrix_t_ns)), Some(last)) = (matrix, samples.last()) else {
        return;
    };
    stats.corrected += samples.len() as u64;
    out.push(Output::Corrected(CorrectedBatch {
        station: station.to_string(),
        sensor: sensor.to_string(),
        matrix_seq: seq,
        stale: last.t_ns - matrix_t_ns > settings.stale_after_ns,
        sigma_nt,
        samples: std::mem::take(samples),
    }));
}
