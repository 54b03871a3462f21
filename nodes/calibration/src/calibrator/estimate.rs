//! A due spot under the state estimate: filtered, monitored, its posterior published.

use super::correction::temperature_terms;
use super::innovation::{diagnostic, innovation_against, push_recent, RecentInnovation};
use super::{first_after_event, CalibratorSettings, Output, SensorState, Stats, Window};
use crate::alerts;
use crate::baseline;
use crate::fit::{plausibility, FittedCalibration, Plausibility, SpotPair};
use crate::lsq::excursion_std_error;
use crate::monitor::{Finding, Innovation};
use crate::state_space::{Observation, Outcome, Posterior, Reopen, StateEstimator, KAPPA};
use geomag_messages::time::NANOS_PER_DAY;
use geomag_messages::{
    AbsoluteSpot, BaselinePoint, BaselineStatus, CalibrationMatrix, Estimator, Model, Refusal,
    RejectedReason, Temperature, TemperatureTerm,
};

/// A due, covered spot on its way into the estimate.
#[derive(Clone, Copy)]
pub(super) struct SpotStep<'a> {
    pub(super) station: &'a str,
    pub(super) sensor_id: &'a str,
    pub(super) spot: &'a AbsoluteSpot,
    pub(super) pair: SpotPair,
    /// The variometer's temperatures at the spot (°C; NaN: none).
    pub(super) temperature: [f64; 2],
    /// The newest spot time processed (the matrix's time).
    pub(super) window_end_ns: i64,
}

/// How far back the state estimate keeps its filter history: what a late instrument's spot
/// re-filters from, and a day for an event found a few spots after it happened.
fn state_history_ns(settings: &CalibratorSettings) -> i64 {
    settings.longest_lateness() + NANOS_PER_DAY
}

/// A due spot under the state estimate (docs/guide.md, "State estimate"): before the start it
/// waits and the offsets alone are published, as under the window; from the start on it is
/// filtered, goes through the monitor (whose events re-open states), and the posterior is
/// published.
pub(super) fn state_spot(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    sensor: &mut SensorState,
    step: &SpotStep,
    out: &mut Vec<Output>,
) {
    let SpotStep {
        station,
        sensor_id,
        spot,
        pair,
        temperature,
        window_end_ns,
    } = *step;
    let estimate = sensor.estimate.get_or_insert_with(|| {
        Box::new(StateEstimator::new(
            &settings.state,
            (!settings.keep_state_history).then(|| state_history_ns(settings)),
        ))
    });
    let observed = estimate.observe(
        &settings.state,
        Observation {
            pair,
            instrument: spot.instrument.clone(),
            temperature: if settings.state.temperature {
                temperature
            } else {
                [f64::NAN; 2]
            },
        },
    );
    let at = sensor.pairs.partition_point(|p| p.t_ns <= pair.t_ns);
    sensor.pairs.insert(at, pair);
    let startup_rejected = &observed.startup_rejected;
    if !startup_rejected.is_empty() {
        sensor.pairs.retain(|p| !startup_rejected.contains(&p.t_ns));
    }
    let mut rejected_reason = None;
    let mut announced = false;
    let (matrix, innovation) = if observed.outcome == Outcome::Startup {
        // Before the start: the offsets alone on the matrix in use (the identity), as the
        // window estimator does before its first full matrix.
        let pairs: Vec<SpotPair> = estimate.startup_spots().iter().map(|o| o.pair).collect();
        let Ok(fitted) = crate::fit::fit_offsets(&pairs, None, &settings.fit) else {
            return;
        };
        if fitted.rejected.iter().any(|r| r.t_ns == pair.t_ns) {
            rejected_reason = Some(RejectedReason::Robust);
        }
        let innovation = sensor
            .current
            .as_ref()
            .map_or([f64::NAN; 3], |m| innovation_against(m, &pair));
        (offsets_matrix(&fitted, step, sensor), innovation)
    } else {
        match observed.outcome {
            Outcome::RejectedRobust => rejected_reason = Some(RejectedReason::Robust),
            Outcome::RejectedGate => rejected_reason = Some(RejectedReason::Outlier),
            Outcome::Used | Outcome::Startup => {}
        }
        for t_ns in startup_rejected
            .iter()
            .chain(rejected_reason.is_some().then_some(&pair.t_ns))
        {
            let at = sensor.rejected_ns.partition_point(|t| t < t_ns);
            sensor.rejected_ns.insert(at, *t_ns);
        }
        if rejected_reason.is_some() {
            sensor.pairs.retain(|p| p.t_ns != pair.t_ns);
        }
        // The spot that completed the start has no prediction to check, nor has the first
        // after an operator event.
        announced = first_after_event(sensor, pair.t_ns);
        if !announced && observed.innovation.iter().all(|i| i.is_finite()) {
            monitor_state(settings, stats, sensor, step, &observed, out);
        }
        let estimate = sensor.estimate.as_deref().expect("created above");
        let Some(mut matrix) = state_matrix(
            settings,
            estimate,
            station,
            sensor_id,
            sensor.seq + 1,
            window_end_ns,
            sensor.uncovered_ns.iter().copied().collect(),
            sensor.rejected_ns.iter().copied().collect(),
        ) else {
            return;
        };
        if let Plausibility::Implausible(_) = plausibility(&matrix.matrix, &matrix.covariance) {
            // Not a variometer (wrong units or inputs): the posterior is not published; the
            // offsets alone on the identity over the window's spots, as the window does.
            let from = match settings.window {
                Window::Span(w) => window_end_ns - w,
                Window::All => i64::MIN,
            };
            let recent: Vec<SpotPair> = sensor
                .pairs
                .iter()
                .filter(|p| p.t_ns >= from)
                .copied()
                .collect();
            let Ok(mut fitted) = crate::fit::fit_offsets(&recent, None, &settings.fit) else {
                return;
            };
            fitted.refusal = Some(Refusal::Implausible {
                scale: matrix.decomposition.scale,
                non_orthogonality_deg: matrix.decomposition.non_orthogonality_deg,
            });
            let posterior = matrix;
            matrix = offsets_matrix(&fitted, step, sensor);
            matrix.variometer_reference = posterior.variometer_reference;
        }
        (matrix, observed.innovation)
    };
    sensor.seq += 1;
    stats.matrices += 1;
    if rejected_reason.is_none() && !announced && innovation.iter().all(|i| i.is_finite()) {
        if let Some(current) = sensor.current.as_ref().filter(|m| m.model == Model::Full) {
            push_recent(
                &mut sensor.recent_innovations,
                RecentInnovation {
                    variometer: pair.variometer,
                    innovation,
                    weights: pair.weights(),
                    matrix_std_error: current.std_error_matrix,
                },
                &settings.monitor,
            );
        }
    }
    out.push(Output::Baseline(BaselinePoint {
        station: station.to_string(),
        sensor: sensor_id.to_string(),
        t_ns: spot.t_ns,
        status: if rejected_reason.is_some() {
            BaselineStatus::Rejected
        } else {
            BaselineStatus::Used
        },
        before: baseline::before(&spot.xyz, &pair.variometer),
        after: baseline::after(&spot.xyz, &matrix.matrix, &pair.variometer),
        matrix_seq: matrix.seq,
        innovation,
        uncovered_reason: None,
        rejected_reason,
        temperature,
    }));
    let used: Vec<&SpotPair> = sensor.pairs.iter().collect();
    out.push(Output::Diagnostic(diagnostic(
        spot.t_ns,
        &matrix,
        &used,
        &sensor.recent_innovations,
    )));
    if matrix.model == Model::Full {
        sensor.last_full = Some(matrix.clone());
    }
    out.push(Output::Matrix(matrix.clone()));
    sensor.current = Some(matrix);
}

/// The offsets alone fitted on the identity (`fitted`), published by the state estimate as
/// the sensor's next matrix: before the filter's start, and in place of an implausible
/// posterior.
fn offsets_matrix(
    fitted: &FittedCalibration,
    step: &SpotStep,
    sensor: &SensorState,
) -> CalibrationMatrix {
    let mut matrix = fitted.to_message(
        step.station,
        step.sensor_id,
        sensor.seq + 1,
        step.window_end_ns,
        sensor.uncovered_ns.iter().copied().collect(),
    );
    matrix.estimator = Estimator::State;
    matrix
}

/// The automatic control under the state estimate: the spot's innovation against the
/// filter's prediction (gated spots included: they are what a jump looks like), once the
/// filter holds `arm_after_spots`; each event re-opens the states it concerns, backdated to
/// where the monitor places it.
fn monitor_state(
    settings: &CalibratorSettings,
    stats: &mut Stats,
    sensor: &mut SensorState,
    step: &SpotStep,
    observed: &crate::state_space::Observed,
    out: &mut Vec<Output>,
) {
    let Some(estimate) = sensor.estimate.as_deref_mut() else {
        return;
    };
    let (Some(reference), Some((used, _, _)), Some(current)) = (
        estimate.reference(),
        estimate.coverage(),
        sensor.current.as_ref(),
    ) else {
        return;
    };
    if (used as usize) < settings.monitor.arm_after_spots {
        return;
    }
    let centre = *sensor.level_centre.get_or_insert(reference);
    let pair = &step.pair;
    let from_centre = [0, 1, 2].map(|j| pair.variometer[j] - centre[j]);
    // The level the offsets explain: what the temperature terms explain taken out.
    let explained = temperature_terms(current).at(&step.temperature);
    let after = baseline::after(&pair.spot, &current.matrix, &from_centre);
    let innovation = Innovation {
        t_ns: pair.t_ns,
        residual: observed.innovation,
        level: [0, 1, 2].map(|c| after[c] - explained[c]),
        sigma: observed
            .innovation_sigma
            .map(|s| s.max(settings.monitor.min_sigma_nt)),
        variometer: pair.variometer,
        matrix_std_error: current.std_error_matrix,
    };
    for finding in sensor.monitor.observe(&settings.monitor, innovation) {
        let state = &settings.state;
        match finding {
            Finding::Jump {
                size_nt,
                first_after_ns,
                ..
            } => {
                // A step seen in one component is an event of the instrument (a pier, a
                // board, a re-levelling): every offset re-opens, wide, as the window restarts
                // for all three; the spots after the step (the gate rejected them) decide.
                let variance_nt2 = (10.0 * size_nt.abs()).max(100.0).powi(2);
                for component in 0..3 {
                    estimate.reopen(
                        state,
                        first_after_ns,
                        Reopen::Offset {
                            component,
                            variance_nt2,
                        },
                    );
                }
                sensor.monitor.reset();
            }
            Finding::DriftStarted {
                component,
                rate_nt_per_day,
                since_ns,
                ..
            } => estimate.reopen(
                state,
                since_ns,
                Reopen::OffsetDrift {
                    component,
                    nt_per_sqrt_day: Some(
                        rate_nt_per_day
                            .abs()
                            .max(state.offset_drift_nt_per_sqrt_day),
                    ),
                },
            ),
            Finding::DriftEnded {
                component,
                stable_since_ns,
                ..
            } => estimate.reopen(
                state,
                stable_since_ns,
                Reopen::OffsetDrift {
                    component,
                    nt_per_sqrt_day: None,
                },
            ),
            // The row's coefficients get the uncertainty of the error seen (SD the slope), at
            // most 1 %: four times INTERMAGNET's tolerances, so that a false alarm (the
            // detection's slopes are noisier than their SEs say) does not throw the row away.
            Finding::Appearing {
                component, slope, ..
            } => estimate.reopen(
                state,
                pair.t_ns,
                Reopen::Matrix {
                    component,
                    variance: slope.abs().min(MAX_MATRIX_REOPEN).powi(2),
                },
            ),
            _ => {}
        }
        let alert = alerts::of_finding(
            step.station,
            step.sensor_id,
            pair.t_ns,
            &finding,
            settings.estimator,
        );
        if !alert.cleared {
            stats.alerts += 1;
        }
        out.push(Output::Alert(alert));
    }
}

/// The largest SD a scale or orientation alert re-opens a matrix coefficient by.
const MAX_MATRIX_REOPEN: f64 = 0.01;

/// The state estimate's posterior as a matrix message.
#[allow(clippy::too_many_arguments)]
fn state_matrix(
    settings: &CalibratorSettings,
    estimate: &StateEstimator,
    station: &str,
    sensor: &str,
    seq: u64,
    t_ns: i64,
    spots_uncovered_ns: Vec<i64>,
    spots_rejected_ns: Vec<i64>,
) -> Option<CalibrationMatrix> {
    let posterior = estimate.posterior()?;
    let reference = estimate.reference()?;
    let (used, first_ns, range) = estimate.coverage()?;
    let covariance = posterior.map(|p| p.uncentred_covariance(&reference));
    let matrix = posterior.map(|p| [p.mean[0], p.mean[1], p.mean[2]]);
    let excursion_nt = settings.fit.excursion_nt();
    let (terms, temperature_terms) = published_terms(estimate, &posterior);
    Some(CalibrationMatrix {
        station: station.to_string(),
        sensor: sensor.to_string(),
        seq,
        t_ns,
        model: Model::Full,
        window_ns: [first_ns, t_ns],
        matrix,
        offset: posterior.map(|p| p.offset(&reference)),
        std_error_matrix: [0, 1, 2].map(|k| [0, 1, 2].map(|j| covariance[k][j][j].sqrt())),
        std_error_offset: [0, 1, 2].map(|k| covariance[k][3][3].sqrt()),
        residual_rms: posterior.map(|p| p.scale.variance.sqrt()),
        field_uncertainty: posterior.map(|p| p.covariance[3][3].sqrt()),
        condition_number: [f64::NAN; 3],
        spots_used: used,
        spots_rejected_ns,
        spots_uncovered_ns,
        variometer_range: range,
        decomposition: crate::decompose::decompose(&matrix),
        refusal: None,
        covariance,
        excursion_nt,
        excursion_uncertainty: [0, 1, 2]
            .map(|k| excursion_std_error(&covariance[k], reference, excursion_nt)),
        offset_rate_nt_per_day: [0.0; 3],
        estimator: Estimator::State,
        variometer_reference: Some(reference),
        state_covariance: posterior
            .iter()
            .map(|p| {
                terms
                    .iter()
                    .map(|&i| terms.iter().map(|&j| p.covariance[i][j]).collect())
                    .collect()
            })
            .collect(),
        temperature_terms,
    })
}

/// The state's terms that are on, in state order: (m1, m2, m3, b), then the κ of each
/// temperature the record carries; and those temperature terms as published.
fn published_terms(
    estimate: &StateEstimator,
    posterior: &[Posterior; 3],
) -> (Vec<usize>, Vec<TemperatureTerm>) {
    let mut terms: Vec<usize> = (0..KAPPA).collect();
    let mut temperature_terms = Vec::new();
    for (j, reference) in estimate.temperature_reference().iter().enumerate() {
        let Some(reference_c) = *reference else {
            continue;
        };
        let i = KAPPA + j;
        terms.push(i);
        temperature_terms.push(TemperatureTerm {
            temperature: Temperature::ALL[j],
            reference_c,
            coefficient_nt_per_c: posterior.map(|p| p.mean[i]),
            std_error_nt_per_c: posterior.map(|p| p.covariance[i][i].max(0.0).sqrt()),
        });
    }
    (terms, temperature_terms)
}
