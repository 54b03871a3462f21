//! `--settings FILE.toml`: a command's flags from a file, one table per command, overridden by
//! the command line.
//!
//! The keys are derived from the commands' own flag declarations: each key of `[command]` is
//! one of that command's long flags with `_` for `-` (`min_spots` for `--min-spots`), the bus
//! flags included on the commands that open a bus. A value is checked by the flag's own parser.
//! An unknown table or key, or a refused value, is an error naming the file, line and column.
//! The file's flags are placed before the command line's, so a flag given on the command line
//! wins; a repeatable flag (`--keys`, `--variometer`, …) given on the command line replaces
//! the file's list.
//!
//! ```toml
//! [calibrate]
//! stations = "DOU"
//! window = "4d"
//! min_spots = 24
//! max_field_uncertainty = 0.5   # nT
//! ```

use anyhow::{anyhow, Context, Result};
use clap::parser::ValueSource;
use clap::{ArgAction, ArgMatches};
use std::ffi::OsString;
use std::ops::Range;
use std::path::{Path, PathBuf};
use toml::de::{DeTable, DeValue};

/// Why the command line was refused.
#[derive(Debug)]
pub enum ParseFailure {
    /// clap's own error (or `--help`/`--version`): print it with `exit()`.
    Clap(clap::Error),
    /// The settings file is unreadable or malformed, or one of its values is refused.
    Settings(anyhow::Error),
}

/// Flags no settings file sets: the file itself, and clap's own.
const NOT_KEYS: [&str; 3] = ["settings", "help", "version"];

/// The command line with the settings file's flags inserted right after the subcommand, when
/// it names a `--settings FILE`; unchanged otherwise.
///
/// # Errors
/// [`ParseFailure::Clap`] for a command line clap refuses; [`ParseFailure::Settings`] when the
/// file cannot be read or one of its keys or values is refused.
pub fn expand(cli: &clap::Command, args: Vec<OsString>) -> Result<Vec<OsString>, ParseFailure> {
    // Required flags may come from the file: find the file and the command with them relaxed.
    let matches = match relaxed(cli.clone()).try_get_matches_from(&args) {
        Ok(matches) => matches,
        Err(_) => {
            return Err(ParseFailure::Clap(
                cli.clone()
                    .try_get_matches_from(&args)
                    .err()
                    .unwrap_or_else(|| {
                        clap::Error::raw(clap::error::ErrorKind::InvalidValue, "unparsable")
                    }),
            ))
        }
    };
    let Some((name, given)) = matches.subcommand() else {
        return Ok(args);
    };
    let Some(path) = given.get_one::<PathBuf>("settings").cloned() else {
        return Ok(args);
    };
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))
        .map_err(ParseFailure::Settings)?;
    let flags = flags_for(cli, &path, &text, name, given).map_err(ParseFailure::Settings)?;
    let position = args
        .iter()
        .skip(1)
        .position(|a| a == name)
        .map_or(args.len(), |i| i + 2);
    let mut out = args;
    out.splice(position..position, flags);
    Ok(out)
}

/// Every command's arguments made optional, so that a command line leaving a required flag to
/// the settings file still parses far enough to find the file.
fn relaxed(command: clap::Command) -> clap::Command {
    let names: Vec<String> = command
        .get_subcommands()
        .map(|s| s.get_name().to_string())
        .collect();
    let mut command = command.mut_args(|a| a.required(false));
    for name in names {
        command = command.mut_subcommand(name, relaxed);
    }
    command
}

/// The flags the settings file gives command `name`, as `--flag=value` words in key order.
/// `given` holds what the command line set (its repeatable flags replace the file's lists).
///
/// # Errors
/// TOML syntax, an unknown table or key, or a refused value: the message names the file, line
/// and column.
pub fn flags_for(
    cli: &clap::Command,
    path: &Path,
    text: &str,
    name: &str,
    given: &ArgMatches,
) -> Result<Vec<OsString>> {
    let at = |span: Range<usize>, message: String| {
        anyhow!(
            "{}: {}: {message}",
            path.display(),
            locate(text, span.start)
        )
    };
    let document = DeTable::parse(text).map_err(|e| {
        at(
            e.span().unwrap_or(0..0),
            e.message().trim().trim_end_matches('.').to_string(),
        )
    })?;
    let mut cli = cli.clone();
    cli.build();
    let commands: Vec<&str> = cli.get_subcommands().map(|c| c.get_name()).collect();
    let mut flags = Vec::new();
    // Every table is checked, so that a mistake shows on any command's first start.
    for (table, section) in document.get_ref() {
        let table_name = table.get_ref().as_ref();
        let Some(command) = cli.find_subcommand(table_name) else {
            return Err(at(
                table.span(),
                format!(
                    "unknown table `[{table_name}]`, expected one of {}",
                    commands.join(", ")
                ),
            ));
        };
        let DeValue::Table(section) = section.get_ref() else {
            return Err(at(
                section.span(),
                format!("[{table_name}] must be a table"),
            ));
        };
        let own = table_name == name;
        let section_flags = command_flags(command, section, own.then_some(given), &at)?;
        if own {
            flags = section_flags;
        }
    }
    Ok(flags)
}

/// The flags of one command's table; `given` (for the command being run) holds what the
/// command line set.
fn command_flags(
    command: &clap::Command,
    section: &DeTable,
    given: Option<&ArgMatches>,
    at: &dyn Fn(Range<usize>, String) -> anyhow::Error,
) -> Result<Vec<OsString>> {
    let name = command.get_name();
    let keys: Vec<&clap::Arg> = command
        .get_arguments()
        .filter(|a| a.get_long().is_some_and(|l| !NOT_KEYS.contains(&l)))
        .collect();
    let mut flags = Vec::new();
    for (key, value) in section {
        let long = key.get_ref().replace('_', "-");
        let Some(arg) = keys.iter().find(|a| a.get_long() == Some(long.as_str())) else {
            let expected: Vec<String> = keys
                .iter()
                .filter_map(|a| a.get_long())
                .map(|l| l.replace('-', "_"))
                .collect();
            return Err(at(
                key.span(),
                format!(
                    "unknown field `{}` for [{name}], expected one of {}",
                    key.get_ref(),
                    expected.join(", ")
                ),
            ));
        };
        let refuse = |span: Range<usize>, why: String| {
            at(span, format!("[{name}] {}: {why}", key.get_ref()))
        };
        match arg.get_action() {
            ArgAction::SetTrue => match value.get_ref() {
                DeValue::Boolean(true) => flags.push(OsString::from(format!("--{long}"))),
                DeValue::Boolean(false) => {}
                other => {
                    return Err(refuse(
                        value.span(),
                        format!("expected true or false, got a {}", other.type_str()),
                    ))
                }
            },
            action => {
                let repeatable = matches!(action, ArgAction::Append);
                let on_command_line = given.is_some_and(|g| {
                    g.value_source(arg.get_id().as_str()) == Some(ValueSource::CommandLine)
                });
                let items: Vec<&toml::Spanned<DeValue>> = match value.get_ref() {
                    DeValue::Array(items) if repeatable => items.iter().collect(),
                    DeValue::Array(_) => {
                        return Err(refuse(
                            value.span(),
                            format!("--{long} takes one value, not a list"),
                        ))
                    }
                    _ => vec![value],
                };
                for item in items {
                    let text = scalar(item.get_ref()).map_err(|e| refuse(item.span(), e))?;
                    check_value(arg, &long, &text).map_err(|e| refuse(item.span(), e))?;
                    if !(repeatable && on_command_line) {
                        flags.push(OsString::from(format!("--{long}={text}")));
                    }
                }
            }
        }
    }
    Ok(flags)
}

/// Whether the flag's own parser takes `text`: the flag alone in a command of its own.
fn check_value(arg: &clap::Arg, long: &str, text: &str) -> Result<(), String> {
    clap::Command::new("settings")
        .no_binary_name(true)
        .arg(arg.clone().required(false))
        .try_get_matches_from([format!("--{long}={text}")])
        .map(drop)
        .map_err(|e| clap_message(&e))
}

/// A TOML scalar as the text a flag would be given.
fn scalar(value: &DeValue) -> Result<String, String> {
    match value {
        DeValue::String(s) => Ok(s.to_string()),
        DeValue::Integer(i) => i64::from_str_radix(&i.as_str().replace('_', ""), i.radix())
            .map(|i| i.to_string())
            .map_err(|e| format!("integer {i}: {e}")),
        DeValue::Float(f) => Ok(f.as_str().replace('_', "")),
        other => Err(format!(
            "expected a string or a number, got a {}",
            other.type_str()
        )),
    }
}

/// The first paragraph of a clap error, without its `error: ` prefix.
fn clap_message(e: &clap::Error) -> String {
    let text = e.to_string();
    let text = text.trim().trim_start_matches("error: ");
    text.split("\n\n").next().unwrap_or(text).trim().to_string()
}

/// `line L, column C` (1-based) of a byte offset.
fn locate(text: &str, offset: usize) -> String {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    format!("line {line}, column {column}")
}
