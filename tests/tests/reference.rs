//! docs/reference.md against the command line's own declarations: under each `### geomag
//! <command>` heading every long flag of that command is named as `--flag`, and no flag the
//! command does not have; README's commands table has a row per command; the state format's
//! version is written once, in docs/contracts.md, as `geomag_calibration::state` has it.

use clap::CommandFactory;
use geomag::cli::Cli;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

fn doc(name: &str) -> String {
    let path = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The `--flag` names a text holds (`--window DURATION` gives `window`; a table rule `|---|`
/// none).
fn flags_in(text: &str) -> Vec<String> {
    let bytes = text.as_bytes();
    let mut flags = Vec::new();
    let mut i = 0;
    while let Some(at) = text[i..].find("--") {
        let start = i + at;
        let name_start = start + 2;
        let before_ok =
            start == 0 || !(bytes[start - 1].is_ascii_alphanumeric() || bytes[start - 1] == b'-');
        let mut end = name_start;
        while end < bytes.len()
            && (bytes[end].is_ascii_lowercase()
                || bytes[end].is_ascii_digit()
                || bytes[end] == b'-')
        {
            end += 1;
        }
        let name = text[name_start..end].trim_end_matches('-');
        if before_ok && name.starts_with(|c: char| c.is_ascii_lowercase()) {
            flags.push(name.to_string());
        }
        i = end.max(name_start);
    }
    flags
}

/// Per `### geomag <command>` heading of reference.md, the flags named under it (up to the next
/// heading; lines in code blocks count as text).
fn documented_flags(reference: &str) -> BTreeMap<String, BTreeSet<String>> {
    let mut sections: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut current: Option<String> = None;
    let mut fenced = false;
    for line in reference.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if !fenced && line.starts_with('#') {
            let heading = line.trim_start_matches('#').trim().replace('`', "");
            current = match (line.starts_with("### "), heading.strip_prefix("geomag ")) {
                (true, Some(name)) => {
                    let name = name.trim().to_string();
                    assert!(
                        !sections.contains_key(&name),
                        "docs/reference.md: two headings for geomag {name}"
                    );
                    sections.insert(name.clone(), BTreeSet::new());
                    Some(name)
                }
                _ => None,
            };
            continue;
        }
        if let Some(name) = &current {
            sections.get_mut(name).unwrap().extend(flags_in(line));
        }
    }
    sections
}

#[test]
fn the_references_flag_lists_are_the_command_lines() {
    let reference = doc("docs/reference.md");
    let documented = documented_flags(&reference);
    let mut cli = Cli::command();
    cli.build();
    let mut problems = Vec::new();
    let mut commands = BTreeSet::new();
    let mut flags_checked = 0;
    for command in cli.get_subcommands().filter(|c| c.get_name() != "help") {
        let name = command.get_name().to_string();
        commands.insert(name.clone());
        let longs: BTreeSet<String> = command
            .get_arguments()
            .filter_map(|a| a.get_long())
            .map(str::to_string)
            .collect();
        let Some(named) = documented.get(&name) else {
            problems.push(format!("no `### geomag {name}` heading"));
            continue;
        };
        for long in &longs {
            if ["settings", "help", "version"].contains(&long.as_str()) {
                continue;
            }
            flags_checked += 1;
            if !named.contains(long) {
                problems.push(format!("geomag {name}: --{long} is not listed"));
            }
        }
        for flag in named.difference(&longs) {
            problems.push(format!(
                "geomag {name}: --{flag} is named but the command has no such flag"
            ));
        }
    }
    for name in documented.keys().filter(|n| !commands.contains(*n)) {
        problems.push(format!("`### geomag {name}`: no such command"));
    }
    assert!(
        problems.is_empty(),
        "docs/reference.md disagrees with the command line:\n{}",
        problems.join("\n")
    );
    assert!(flags_checked > 100, "only {flags_checked} flags checked");
}

#[test]
fn the_flag_names_are_read_as_written() {
    assert_eq!(
        flags_in("`--window DURATION|all`, `--station-name/--latitude`; |---|---| a--b -x --2"),
        ["window", "station-name", "latitude"]
    );
}

#[test]
fn readme_lists_every_command() {
    let readme = doc("README.md");
    let cli = Cli::command();
    for command in cli.get_subcommands().filter(|c| c.get_name() != "help") {
        let row = format!("| `geomag {}` |", command.get_name());
        assert!(
            readme.contains(&row),
            "README.md's commands table has no row {row}"
        );
    }
}

#[test]
fn the_state_format_version_is_written_once_in_contracts() {
    let version = geomag_calibration::state::FORMAT_VERSION;
    let contracts = doc("docs/contracts.md");
    assert!(
        contracts.contains(&format!("The state's format version is {version} ")),
        "docs/contracts.md does not state the state format version {version}"
    );
    for name in [
        "README.md",
        "ARCHITECTURE.md",
        "docs/guide.md",
        "docs/observatory.md",
        "docs/sites.md",
        "docs/reference.md",
    ] {
        let text = doc(name).to_lowercase();
        for restated in ["state format is", "format version is"] {
            assert!(
                !text.contains(restated),
                "{name} restates the state format version (\"{restated}\"): refer to docs/contracts.md"
            );
        }
    }
}
