//! `--settings FILE.toml`: node settings from a file, one table per command, overridden by
//! flags.
//!
//! Each key of a table is the long flag of that command with `_` for `-` (`min_spots` for
//! `--min-spots`); its value is checked by the same parser as the flag. A key
//! the command does not know, or a value of the wrong type, is an error naming the file, line
//! and column. The file's values are placed before the command line's own flags, so a flag
//! given on the command line wins; a repeatable flag (`--keys`, `--remap`, `--variometer`, `--absolutes`) given on the command
//! line replaces the file's list.
//!
//! ```toml
//! [calibrate]
//! stations = "DOU"
//! window = "4d"
//! lateness = "15m"
//! robust = "tukey"
//! min_spots = 24
//! max_field_uncertainty = 0.5   # nT
//! ```

use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::ffi::OsString;
use std::path::Path;

/// Keys of `[calibrate]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)] // Read for validation; the values reach the flags through `to_flags`.
struct Calibrate {
    stations: Option<String>,
    window: Option<String>,
    lateness: Option<String>,
    stale_after: Option<String>,
    robust: Option<String>,
    min_spots: Option<u64>,
    max_field_uncertainty: Option<f64>,
    excursion: Option<f64>,
    max_excursion_uncertainty: Option<f64>,
    max_condition: Option<f64>,
    pier_correction: Option<f64>,
    gap_alert: Option<String>,
    overflow: Option<String>,
}

/// A key that takes one value or a list (a repeatable flag).
#[derive(Debug, Deserialize)]
#[serde(untagged)]
#[allow(dead_code)]
enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

/// Keys of `[run]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct Run {
    variometer: Option<OneOrMany>,
    absolutes: Option<OneOrMany>,
    reference: Option<String>,
    out: Option<String>,
    window: Option<String>,
    adopt: Option<String>,
    station: Option<String>,
    sensor: Option<String>,
    record: Option<String>,
    station_name: Option<String>,
    latitude: Option<String>,
    longitude: Option<String>,
    elevation: Option<String>,
    robust: Option<String>,
    min_spots: Option<u64>,
    max_field_uncertainty: Option<f64>,
    excursion: Option<f64>,
    max_excursion_uncertainty: Option<f64>,
    max_condition: Option<f64>,
    pier_correction: Option<f64>,
    gap_alert: Option<String>,
    strict: Option<bool>,
}

/// Keys of `[record]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct Record {
    out: Option<String>,
    keys: Option<Vec<String>>,
    split_size: Option<String>,
    split_duration: Option<String>,
    overflow: Option<String>,
}

/// Keys of `[variometer]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct Variometer {
    source: Option<String>,
    station: Option<String>,
    sensor: Option<String>,
    pace: Option<String>,
    batch: Option<u64>,
}

/// Keys of `[absolute]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct Absolute {
    source: Option<String>,
    station: Option<String>,
    instrument: Option<String>,
    pace: Option<String>,
}

/// Keys of `[replay]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct Replay {
    rate: Option<String>,
    start: Option<String>,
    end: Option<String>,
    keys: Option<Vec<String>>,
    #[serde(rename = "loop")]
    looped: Option<bool>,
    remap: Option<Vec<String>>,
}

/// Keys of `[demo]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct Demo {
    out: Option<String>,
    seed: Option<u64>,
    days: Option<i64>,
    record: Option<String>,
}

/// The whole file: one optional table per command.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct SettingsFile {
    calibrate: Option<Calibrate>,
    run: Option<Run>,
    record: Option<Record>,
    variometer: Option<Variometer>,
    absolute: Option<Absolute>,
    replay: Option<Replay>,
    demo: Option<Demo>,
}

/// Commands a settings file has a table for.
pub const COMMANDS: [&str; 7] = [
    "calibrate",
    "run",
    "record",
    "variometer",
    "absolute",
    "replay",
    "demo",
];

/// Flags that may be repeated: the command line's occurrences replace the file's list.
const REPEATABLE: [&str; 4] = ["keys", "remap", "variometer", "absolutes"];

/// The flags a settings file gives `command`, in key order: `--key value` pairs (`--key`
/// alone for a `true` switch; a list repeats its flag).
///
/// # Errors
/// TOML syntax, an unknown table or key, or a value of the wrong type: the message names the
/// file, line and column.
pub fn flags_for(path: &Path, text: &str, command: &str) -> Result<Vec<(String, Vec<String>)>> {
    let checked: Result<SettingsFile, _> = toml::from_str(text);
    if let Err(e) = checked {
        bail!("{}: {}", path.display(), locate(text, &e));
    }
    let table: toml::Table = toml::from_str(text).with_context(|| format!("{}", path.display()))?;
    let Some(section) = table.get(command) else {
        return Ok(Vec::new());
    };
    let Some(section) = section.as_table() else {
        bail!("{}: [{command}] must be a table", path.display());
    };
    let mut flags = Vec::new();
    for (key, value) in section {
        let flag = key.replace('_', "-");
        let values = match value {
            toml::Value::String(s) => vec![s.clone()],
            toml::Value::Integer(i) => vec![i.to_string()],
            toml::Value::Float(f) => vec![f.to_string()],
            toml::Value::Boolean(true) => Vec::new(),
            toml::Value::Boolean(false) => continue,
            toml::Value::Array(items) => items
                .iter()
                .map(|v| v.as_str().map_or_else(|| v.to_string(), str::to_string))
                .collect(),
            other => bail!(
                "{}: [{command}] {key}: unsupported value {other}",
                path.display()
            ),
        };
        flags.push((flag, values));
    }
    Ok(flags)
}

/// A TOML error with its line and column (1-based), from its span.
fn locate(text: &str, e: &toml::de::Error) -> String {
    let message = e.message().trim().to_string();
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            format!("line {line}, column {column}: {message}")
        }
        None => message,
    }
}

/// The command line with the settings file's flags inserted right after the subcommand, when
/// the command line names a `--settings FILE`; unchanged otherwise.
///
/// # Errors
/// The file cannot be read, or [`flags_for`] refuses it.
pub fn expand(args: Vec<OsString>, command: &str, file: Option<&Path>) -> Result<Vec<OsString>> {
    let Some(path) = file else {
        return Ok(args);
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--settings: cannot read {}", path.display()))?;
    let flags = flags_for(path, &text, command)?;
    let Some(position) = args.iter().position(|a| a == command) else {
        return Ok(args);
    };
    let given = |flag: &str| {
        let long = format!("--{flag}");
        args.iter().any(|a| {
            a.to_str()
                .is_some_and(|a| a == long || a.starts_with(&format!("{long}=")))
        })
    };
    let mut inserted = Vec::new();
    for (flag, values) in flags {
        if REPEATABLE.contains(&flag.as_str()) && given(&flag) {
            continue;
        }
        if values.is_empty() {
            inserted.push(OsString::from(format!("--{flag}")));
        }
        for value in values {
            inserted.push(OsString::from(format!("--{flag}={value}")));
        }
    }
    let mut out = args;
    out.splice(position + 1..position + 1, inserted);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(list: &[&str]) -> Vec<OsString> {
        list.iter().map(OsString::from).collect()
    }

    #[test]
    fn file_flags_go_before_the_command_lines_own() {
        let dir = tempdir();
        let path = dir.join("s.toml");
        std::fs::write(
            &path,
            "[calibrate]\nwindow = \"2d\"\nmin_spots = 12\nmax_condition = 500.5\n\n[record]\nkeys = [\"a/**\", \"b/**\"]\n",
        )
        .unwrap();
        let out = expand(
            args(&["geomag", "calibrate", "--window", "1d"]),
            "calibrate",
            Some(&path),
        )
        .unwrap();
        assert_eq!(
            out,
            args(&[
                "geomag",
                "calibrate",
                "--max-condition=500.5",
                "--min-spots=12",
                "--window=2d",
                "--window",
                "1d"
            ])
        );
        let out = expand(args(&["geomag", "record"]), "record", Some(&path)).unwrap();
        assert_eq!(
            out,
            args(&["geomag", "record", "--keys=a/**", "--keys=b/**"])
        );
        let out = expand(
            args(&["geomag", "record", "--keys", "c/**"]),
            "record",
            Some(&path),
        )
        .unwrap();
        assert_eq!(out, args(&["geomag", "record", "--keys", "c/**"]));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_line_and_column() {
        let path = Path::new("site.toml");
        let err = flags_for(
            path,
            "[calibrate]\nwindow = \"4d\"\nwindwo = \"1d\"\n",
            "calibrate",
        )
        .unwrap_err()
        .to_string();
        assert!(err.starts_with("site.toml: line 3, column 1:"), "{err}");
        assert!(err.contains("windwo"), "{err}");
        let err = flags_for(path, "[calibrate]\nmin_spots = \"many\"\n", "calibrate")
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 2"), "{err}");
        let err = flags_for(path, "[calibrat]\n", "calibrate")
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 1") && err.contains("calibrat"), "{err}");
        let err = flags_for(path, "[calibrate\n", "calibrate")
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 1"), "{err}");
    }

    fn tempdir() -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "geomag-settings-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }
}
