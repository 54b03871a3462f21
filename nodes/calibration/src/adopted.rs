//! What the end of a run makes of its spots: each spot's baseline with the final matrix and
//! the final fit's view of it ([`FinalStatus`]), where the adopted baseline breaks
//! ([`breaks`]: confirmed jumps and operator events), the adopted baseline fitted piecewise
//! between the breaks ([`adopt`]), and under the state estimate the baseline a spot observes
//! ([`observed_under_state`]).

use crate::baseline::{self, AdoptionModel, PiecewiseBaseline};
use crate::lsq::LsqError;
use crate::monitor;
use crate::state_space::Track;
use geomag_messages::{
    AbsoluteSpot, Alert, AlertKind, BaselinePoint, BaselineStatus, CalibrationMatrix, Message,
    OperatorEvent, VariometerSample,
};
use std::collections::HashMap;

/// What the final fit of a run makes of a spot (baselines.csv's `final_status`;
/// calibration.json's lists agree with it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FinalStatus {
    /// In the final window and used by the final fit.
    Used,
    /// Rejected by the final fit's robust rule.
    Rejected,
    /// Not in the final fit's window (before a window restart, or dropped by a sliding
    /// window).
    Outside,
    /// Among the final window's spots without variometer coverage.
    Uncovered,
    /// Arrived after it was due; never fitted.
    Late,
}

impl FinalStatus {
    /// Every status, in the order of the file's documentation.
    pub const ALL: [FinalStatus; 5] = [
        FinalStatus::Used,
        FinalStatus::Rejected,
        FinalStatus::Outside,
        FinalStatus::Uncovered,
        FinalStatus::Late,
    ];

    /// The name in the file: `used`, `rejected`, `outside`, `uncovered`, `late`.
    pub fn as_str(self) -> &'static str {
        match self {
            FinalStatus::Used => "used",
            FinalStatus::Rejected => "rejected",
            FinalStatus::Outside => "outside",
            FinalStatus::Uncovered => "uncovered",
            FinalStatus::Late => "late",
        }
    }

    /// The final matrix's view of a spot the node published as `b`.
    pub fn of(b: &BaselinePoint, last: &CalibrationMatrix) -> FinalStatus {
        let in_window = last.window_ns[0] <= b.t_ns && b.t_ns <= last.window_ns[1];
        match b.status {
            BaselineStatus::Late => FinalStatus::Late,
            _ if last.spots_rejected_ns.contains(&b.t_ns) => FinalStatus::Rejected,
            _ if last.spots_uncovered_ns.contains(&b.t_ns) => FinalStatus::Uncovered,
            BaselineStatus::Used | BaselineStatus::Rejected if in_window => FinalStatus::Used,
            _ => FinalStatus::Outside,
        }
    }
}

/// Where the adopted baseline breaks: at each jump the node confirmed, located in the 1 Hz
/// record between the last spot before it and the first after it (or at that first spot when
/// the record does not show the step), and at each operator event's instant (unless the node
/// refused it: a refused event is named by a `late` alert).
pub fn breaks(
    samples: &[VariometerSample],
    (spots, events): (&[AbsoluteSpot], &[OperatorEvent]),
    matrix: &CalibrationMatrix,
    alerts: &[Alert],
) -> Vec<i64> {
    let refused = |e: &OperatorEvent| {
        alerts.iter().any(|a| {
            a.kind == AlertKind::Late
                && a.span_ns.is_some_and(|[from, _]| from == e.t_ns)
                && a.stream.as_deref() == Some(e.topic().key().as_str())
        })
    };
    let mut breaks: Vec<i64> = alerts
        .iter()
        .filter(|a| a.kind == AlertKind::Jump && !a.cleared)
        .filter_map(|a| {
            let [before, _] = a.span_ns?;
            let first_after = spots.iter().map(|s| s.t_ns).filter(|t| *t > before).min()?;
            Some(
                monitor::locate_step(samples, &matrix.matrix, before, first_after)
                    .unwrap_or(first_after),
            )
        })
        .chain(events.iter().filter(|e| !refused(e)).map(|e| e.t_ns))
        .collect();
    breaks.sort_unstable();
    breaks.dedup();
    breaks
}

/// A spot the adopted baseline is fitted on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdoptedSpot {
    /// Its instant (ns).
    pub t_ns: i64,
    /// Its baseline with the final matrix, spot − M·v (nT).
    pub after: [f64; 3],
    /// The variometer value the node paired with it, v (nT).
    pub variometer: [f64; 3],
    /// Its weight per component, 1/σ² (1 without a σ).
    pub weight: [f64; 3],
}

/// The end of a run: the node's baselines restated with the final matrix, the final fit's
/// view of each, and the adopted baseline with the spots it was fitted on.
#[derive(Debug, Clone, PartialEq)]
pub struct Adoption {
    /// The node's baselines with the final matrix: `after` = spot − M·v and `matrix_seq` the
    /// final matrix's; `status` stays what the node published at the spot's own fit.
    pub baselines: Vec<BaselinePoint>,
    /// The final fit's view of each of `baselines`.
    pub final_status: Vec<FinalStatus>,
    /// The spots the adopted baseline is fitted on, in the order of `baselines`.
    pub spots: Vec<AdoptedSpot>,
    /// The adopted baseline, one piece per interval between `breaks`.
    pub adopted: PiecewiseBaseline,
}

/// Why no baseline could be adopted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot adopt a {model} baseline on {spots} spots in {pieces} pieces: {source}")]
pub struct AdoptError {
    /// The model's name (`constant`, `poly:N`).
    pub model: String,
    /// The spots it would have been fitted on.
    pub spots: usize,
    /// The pieces asked for.
    pub pieces: usize,
    /// What the fit said.
    pub source: LsqError,
}

/// Restates the node's `baselines` with the final `matrix` and fits the adopted baseline of
/// `model` between `breaks`: the final fit's spots for the last piece, the spots the node used
/// at their own fits (and the final fit did not reject) for the earlier ones.
///
/// # Errors
/// [`AdoptError`] when a piece's spots cannot determine the model.
pub fn adopt(
    mut baselines: Vec<BaselinePoint>,
    spots: &[AbsoluteSpot],
    matrix: &CalibrationMatrix,
    breaks: &[i64],
    model: AdoptionModel,
) -> Result<Adoption, AdoptError> {
    let last_piece_from = breaks.last().copied().unwrap_or(i64::MIN);
    let spots_by_time: HashMap<i64, &AbsoluteSpot> = spots.iter().map(|s| (s.t_ns, s)).collect();
    let final_status: Vec<FinalStatus> = baselines
        .iter()
        .map(|b| FinalStatus::of(b, matrix))
        .collect();
    let mut used = Vec::new();
    for (b, status) in baselines.iter_mut().zip(&final_status) {
        b.matrix_seq = matrix.seq;
        let Some(spot) = spots_by_time.get(&b.t_ns) else {
            continue;
        };
        if b.status == BaselineStatus::Uncovered {
            continue;
        }
        // before = spot − v gives back the variometer value the node paired.
        let v = [0, 1, 2].map(|c| spot.xyz[c] - b.before[c]);
        b.after = baseline::after(&spot.xyz, &matrix.matrix, &v);
        let earlier_piece = b.t_ns < last_piece_from
            && b.status == BaselineStatus::Used
            && *status != FinalStatus::Rejected;
        if *status == FinalStatus::Used || earlier_piece {
            used.push(AdoptedSpot {
                t_ns: b.t_ns,
                after: b.after,
                variometer: v,
                weight: spot.sigma.map_or([1.0; 3], |s| s.map(|s| 1.0 / (s * s))),
            });
        }
    }
    let times: Vec<i64> = used.iter().map(|s| s.t_ns).collect();
    let values: Vec<[f64; 3]> = used.iter().map(|s| s.after).collect();
    let weights: Vec<[f64; 3]> = used.iter().map(|s| s.weight).collect();
    let adopted =
        PiecewiseBaseline::fit(model, breaks, &times, &values, &weights).map_err(|source| {
            AdoptError {
                model: model.name(),
                spots: used.len(),
                pieces: breaks.len() + 1,
                source,
            }
        })?;
    Ok(Adoption {
        baselines,
        final_status,
        spots: used,
        adopted,
    })
}

/// The baseline a spot at `spot_xyz` observes under the state estimate `track`: the data
/// there are m(t)·(u − u_ref) + b(t), so the spot implies b(t) = spot − m(t)·(v − u_ref),
/// with v the variometer value paired with it (nT).
pub fn observed_under_state(track: &Track, spot_xyz: &[f64; 3], spot: &AdoptedSpot) -> [f64; 3] {
    let state = track.state_at(spot.t_ns);
    [0, 1, 2].map(|k| {
        spot_xyz[k]
            - (0..3)
                .map(|j| state[k][j] * (spot.variometer[j] - track.reference[j]))
                .sum::<f64>()
    })
}
