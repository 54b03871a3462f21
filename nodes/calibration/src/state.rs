//! The node's persisted state: what a calibration node started with `--state DIR` writes, so
//! that a restarted node continues its window, its monitor and its matrix `seq` instead of
//! starting fresh.
//!
//! Layout: a magic line, the format version, a digest of the settings the state was made
//! with (a state is only valid with the settings that made it), then the state in bincode.

use crate::calibrator::CalibratorSettings;
use serde::{de::DeserializeOwned, Serialize};

/// First bytes of every state.
const MAGIC: &[u8] = b"geomag-calibrator-state\n";
/// Bumped whenever the layout of the state changes.
pub const FORMAT_VERSION: u16 = 4;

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

/// FNV-1a of the settings' debug text: stable across runs and platforms of one build.
fn settings_digest(settings: &CalibratorSettings) -> u64 {
    format!("{settings:?}")
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        })
}

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// Encodes `state`, made with `settings`.
pub(crate) fn encode<T: Serialize>(settings: &CalibratorSettings, state: &T) -> Vec<u8> {
    let mut bytes = MAGIC.to_vec();
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&settings_digest(settings).to_le_bytes());
    // Encoding plain data into a Vec cannot fail.
    bytes.extend(bincode::serde::encode_to_vec(state, config()).unwrap_or_default());
    bytes
}

/// Decodes a state written by [`encode`] with the same settings.
pub(crate) fn decode<T: DeserializeOwned>(
    settings: &CalibratorSettings,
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

    #[test]
    fn a_state_of_another_format_is_refused_saying_how_to_start_fresh() {
        let settings = CalibratorSettings::default();
        let mut bytes = encode(&settings, &1u8);
        assert_eq!(decode::<u8>(&settings, &bytes), Ok(1));
        bytes[MAGIC.len()..MAGIC.len() + 2].copy_from_slice(&2u16.to_le_bytes());
        let err = decode::<u8>(&settings, &bytes).unwrap_err();
        assert_eq!(err, StateError::Version { found: 2 });
        assert!(err.to_string().contains("start fresh"), "{err}");
        assert_eq!(
            decode::<u8>(&settings, b"not a state"),
            Err(StateError::Format)
        );
    }
}
