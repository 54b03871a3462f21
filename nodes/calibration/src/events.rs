//! Operator events: maintenance the operator knows of and the spots would only reveal later
//! (a re-levelled sensor, a moved pier, a replaced board). The one place that says which
//! states an event re-opens under the state estimate ([`reopens`]); the calibration node
//! ([`crate::calibrator`]) applies them at the event's instant, backdated like a late spot,
//! resets its monitor there (the announced step is no jump alert), and under the window
//! estimator restarts the window there as for a confirmed jump.

use crate::state_space::Reopen;
use geomag_messages::EventKind;

/// The SD (nT) an event re-opens an offset by: wide, so that the first spots after it set
/// the new level whatever the step (a moved pier can shift it by hundreds of nT).
pub const EVENT_OFFSET_SD_NT: f64 = 1000.0;

/// The SD a `relevel` re-opens each matrix coefficient of a row by (dimensionless): 1 %
/// (about 0.6° of rotation), a few times what re-levelling a sensor changes, so that the
/// spots after it decide.
pub const RELEVEL_MATRIX_SD: f64 = 0.01;

/// The SD a `replace` re-opens each matrix coefficient of a row by: 2 % (about 1.1°, or a
/// gain 2 % off), what a new sensor or board may change.
pub const REPLACE_MATRIX_SD: f64 = 0.02;

/// The SD a `replace` re-opens each temperature coefficient by (nT/°C): the prior's, since a
/// new sensor or board has coefficients of its own.
pub const REPLACE_TEMPERATURE_SD_NT_PER_C: f64 = 1.0;

/// The states an event of `kind` re-opens, for each component it concerns (X = 0): `jump`
/// the offsets, `relevel` the matrix row and the offset, `replace` the matrix row, the offset
/// and the temperature coefficients (everything a replaced part may change).
pub fn reopens(kind: EventKind, components: &[bool; 3]) -> Vec<Reopen> {
    let mut reopens = Vec::new();
    for component in (0..3).filter(|k| components[*k]) {
        let matrix_sd = match kind {
            EventKind::Jump => None,
            EventKind::Relevel => Some(RELEVEL_MATRIX_SD),
            EventKind::Replace => Some(REPLACE_MATRIX_SD),
        };
        if let Some(sd) = matrix_sd {
            reopens.push(Reopen::Matrix {
                component,
                variance: sd * sd,
            });
        }
        if kind == EventKind::Replace {
            reopens.push(Reopen::Temperature {
                component,
                variance: REPLACE_TEMPERATURE_SD_NT_PER_C.powi(2),
            });
        }
        reopens.push(Reopen::Offset {
            component,
            variance_nt2: EVENT_OFFSET_SD_NT.powi(2),
        });
    }
    reopens
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_reopens_its_states_for_the_components_listed() {
        let xz = [true, false, true];
        let jump = reopens(EventKind::Jump, &xz);
        assert_eq!(jump.len(), 2);
        assert!(jump
            .iter()
            .all(|r| matches!(r, Reopen::Offset { component, .. } if *component != 1)));
        let relevel = reopens(EventKind::Relevel, &[true; 3]);
        assert_eq!(
            relevel
                .iter()
                .filter(|r| matches!(r, Reopen::Matrix { .. }))
                .count(),
            3
        );
        assert_eq!(relevel.len(), 6);
        let replace = reopens(EventKind::Replace, &[false, true, false]);
        assert_eq!(replace.len(), 3);
        assert!(replace
            .iter()
            .any(|r| matches!(r, Reopen::Temperature { component: 1, .. })));
    }
}
