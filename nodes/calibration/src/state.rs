//! The node's persisted state: what a calibration node started with `--state DIR` writes, so
//! that a restarted node continues its window, its monitor and its matrix `seq` instead of
//! starting fresh.
//!
//! Layout: a magic line, the format version, a digest of the settings the state was made
//! with (a state is only valid with the settings that made it), then the state in bincode.
//!
//! The digest is taken over the settings' canonical serialisation (bincode: the values in
//! declaration order, enum variants by index, floats by their bits), not over their names, so
//! renaming a setting that keeps its meaning keeps the digest, and so keeps saved states.

use serde::{de::DeserializeOwned, Serialize};

/// First bytes of every state.
const MAGIC: &[u8] = b"geomag-calibrator-state\n";
/// Bumped whenever the layout of the state changes.
pub const FORMAT_VERSION: u16 = 10;

/// Why a state could not be restored.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StateError {
    /// Not a state.
    #[error("not a calibration node state")]
    Format,
    /// A state of another format version (an earlier build's).
    #[error("the state is of format version {found}, this build reads format version {FORMAT_VERSION}: remove the state file (or give another --state directory) to start fresh")]
    Version {
        /// The state's format version.
        found: u16,
    },
    /// Written with other settings.
    #[error("the state was written with other settings (digest {found:016x}, these settings give {expected:016x}): restart with the same settings, or remove the state to start fresh")]
    Settings {
        /// Digest of the state's settings.
        found: u64,
        /// Digest of the settings given now.
        expected: u64,
    },
    /// The body did not decode.
    #[error("the state is damaged: {0}")]
    Damaged(String),
}

/// FNV-1a of the settings' canonical serialisation: stable across runs, platforms and builds
/// that keep the settings' meaning.
pub fn settings_digest<S: Serialize>(settings: &S) -> u64 {
    // Encoding plain data into a Vec cannot fail.
    bincode::serde::encode_to_vec(settings, config())
        .unwrap_or_default()
        .iter()
        .fold(0xcbf2_9ce4_8422_2325, |h, b| {
            (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
        })
}

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// Encodes `state`, made with `settings`.
pub(crate) fn encode<S: Serialize, T: Serialize>(settings: &S, state: &T) -> Vec<u8> {
    let mut bytes = MAGIC.to_vec();
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&settings_digest(settings).to_le_bytes());
    // Encoding plain data into a Vec cannot fail.
    bytes.extend(bincode::serde::encode_to_vec(state, config()).unwrap_or_default());
    bytes
}

/// Decodes a state written by [`encode`] with the same settings.
pub(crate) fn decode<S: Serialize, T: DeserializeOwned>(
    settings: &S,
    bytes: &[u8],
) -> Result<T, StateError> {
    let rest = bytes.strip_prefix(MAGIC).ok_or(StateError::Format)?;
    if rest.len() < 10 {
        return Err(StateError::Format);
    }
    let found = u16::from_le_bytes([rest[0], rest[1]]);
    if found != FORMAT_VERSION {
        return Err(StateError::Version { found });
    }
    let found = u64::from_le_bytes(rest[2..10].try_into().map_err(|_| StateError::Format)?);
    let expected = settings_digest(settings);
    if found != expected {
        return Err(StateError::Settings { found, expected });
    }
    let (state, used) = bincode::serde::decode_from_slice(&rest[10..], config())
        .map_err(|e| StateError::Damaged(e.to_string()))?;
    if used != rest.len() - 10 {
        return Err(StateError::Damaged(format!(
            "{} bytes after the end of the state",
            rest.len() - 10 - used
        )));
    }
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CalibratorSettings, FitSettings, MonitorSettings, Window};

    /// The calibrator's settings with every field renamed, same meaning, same order.
    #[derive(Serialize)]
    struct Renamed {
        fit_window: Window,
        spot_lateness_ns: i64,
        lateness_by_instrument: std::collections::BTreeMap<String, i64>,
        fit_settings: FitSettings,
        gap_tolerance: f64,
        gap_alert_after_ns: i64,
        stale_after: i64,
        margin: f64,
        pier_correction_nt: f64,
        monitor_settings: MonitorSettings,
        how: geomag_messages::Estimator,
        state_settings: crate::state_space::StateSettings,
        keep_all: bool,
    }

    #[test]
    fn a_rename_keeps_the_digest_and_a_new_value_changes_it() {
        let s = CalibratorSettings::default();
        let renamed = Renamed {
            fit_window: s.window,
            spot_lateness_ns: s.lateness_ns,
            lateness_by_instrument: s.lateness_for.clone(),
            fit_settings: s.fit,
            gap_tolerance: s.gap_tolerance_samples,
            gap_alert_after_ns: s.gap_alert_ns,
            stale_after: s.stale_after_ns,
            margin: s.extrapolation_margin,
            pier_correction_nt: s.f_pier_correction_nt,
            monitor_settings: s.monitor.clone(),
            how: s.estimator,
            state_settings: s.state.clone(),
            keep_all: s.keep_state_history,
        };
        assert_eq!(settings_digest(&renamed), settings_digest(&s));
        let bytes = encode(&renamed, &7u8);
        assert_eq!(
            decode::<_, u8>(&s, &bytes),
            Ok(7),
            "a state saved under the old names restores"
        );
        let other = CalibratorSettings {
            lateness_ns: s.lateness_ns + 1,
            ..s.clone()
        };
        assert_ne!(settings_digest(&other), settings_digest(&s));
        let window = CalibratorSettings {
            window: Window::All,
            ..s.clone()
        };
        assert_ne!(settings_digest(&window), settings_digest(&s));
    }

    #[test]
    fn a_state_of_another_format_is_refused_saying_how_to_start_fresh() {
        let settings = CalibratorSettings::default();
        let mut bytes = encode(&settings, &1u8);
        assert_eq!(decode::<_, u8>(&settings, &bytes), Ok(1));
        bytes[MAGIC.len()..MAGIC.len() + 2].copy_from_slice(&2u16.to_le_bytes());
        let err = decode::<_, u8>(&settings, &bytes).unwrap_err();
        assert_eq!(err, StateError::Version { found: 2 });
        assert!(err.to_string().contains("start fresh"), "{err}");
        assert_eq!(
            decode::<_, u8>(&settings, b"not a state"),
            Err(StateError::Format)
        );
    }
}
