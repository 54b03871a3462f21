//! Reading the input files: a file's text (UTF-8, else Latin-1), the files an input names (a
//! file, a directory or a pattern), and the rows a reader did not keep (dropped and counted, or
//! refused with `--strict`).

use anyhow::{anyhow, bail, Context, Result};
use geomag_formats::rows::{SkipCounts, SkippedRow};
use geomag_formats::text::{self, Decoded};
use geomag_formats::FormatError;
use std::path::{Path, PathBuf};

/// The station id of a file that names none (docs/guide.md, "Input files").
pub const UNKNOWN_STATION: &str = "XXX";

/// Reads a whole text file, naming it in the error. A byte-order mark is dropped and a file
/// that is not UTF-8 is read as Latin-1, with a warning in the log.
pub fn read_text(path: &Path) -> Result<String> {
    let decoded = read_decoded(path)?;
    if let Some(note) = &decoded.note {
        tracing::warn!(file = %path.display(), "{note}");
    }
    Ok(decoded.text)
}

/// [`read_text`] keeping the decoder's note for the caller.
pub(super) fn read_decoded(path: &Path) -> Result<Decoded> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(text::decode(&bytes))
}

/// The decoder's note (a Latin-1 reading) as a warning naming the file.
pub(super) fn decoding_warnings(path: &Path, decoded: &Decoded) -> Vec<String> {
    decoded
        .note
        .iter()
        .map(|n| format!("{}: {n}", path.display()))
        .collect()
}

pub(super) fn in_file(path: &Path) -> impl FnOnce(FormatError) -> anyhow::Error + '_ {
    move |e| anyhow!(e.in_file(path))
}

/// How strictly the records are taken (`--strict`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Strictness {
    /// Rows a logger got wrong are dropped, counted and warned about.
    #[default]
    Tolerant,
    /// Such a row is an error naming its file and line.
    Strict,
}

/// Drops the rows a reader did not keep, or refuses them when strict; logs leap seconds and
/// returns the warning for the others.
pub(super) fn account_for_skipped(
    path: &Path,
    skipped: &[SkippedRow],
    time_field: &str,
    strictness: Strictness,
    what: &str,
) -> Result<Option<String>> {
    if strictness == Strictness::Strict {
        if let Some(fault) = skipped.iter().find(|s| s.is_fault()) {
            return Err(anyhow!(fault.to_error(time_field).in_file(path)));
        }
    }
    for row in skipped {
        if row.is_fault() {
            tracing::warn!(file = %path.display(), line = row.line, "{}", row.describe());
        } else {
            tracing::info!(file = %path.display(), line = row.line, "{}", row.describe());
        }
    }
    let counts = SkipCounts::of(skipped);
    if counts.faults() == 0 {
        return Ok(None);
    }
    let mut parts = Vec::new();
    if counts.duplicates > 0 {
        parts.push(format!(
            "{} duplicated times (first kept)",
            counts.duplicates
        ));
    }
    if counts.out_of_order > 0 {
        parts.push(format!("{} back in time", counts.out_of_order));
    }
    if counts.spots_refused > 0 {
        parts.push(format!(
            "{} with a fill value or an impossible field",
            counts.spots_refused
        ));
    }
    if counts.truncated > 0 {
        parts.push("the last line cut short".to_string());
    }
    let first = skipped.iter().find(|s| s.is_fault()).expect("a fault");
    Ok(Some(format!(
        "{}: {} {what} dropped: {} (first at line {}: {})",
        path.display(),
        counts.faults(),
        parts.join(", "),
        first.line,
        first.describe()
    )))
}

/// The files named by inputs: each a file, a directory (its files ending in one of
/// `extensions`, any case, not recursing) or a glob pattern the program expands (quoted, so
/// that the shell does not), in the order given; a directory's or pattern's files in name
/// order.
///
/// # Errors
/// An input names nothing: a missing file, a directory without such files, a pattern that
/// matches none.
pub fn expand_inputs(inputs: &[PathBuf], extensions: &[&str]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(input)
                .with_context(|| format!("cannot read {}", input.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.is_file()
                        && p.extension()
                            .and_then(|x| x.to_str())
                            .is_some_and(|x| extensions.iter().any(|e| x.eq_ignore_ascii_case(e)))
                })
                .collect();
            if found.is_empty() {
                bail!(
                    "{}: a directory without input files (.{})",
                    input.display(),
                    extensions.join(", .")
                );
            }
            found.sort();
            files.extend(found);
            continue;
        }
        let text = input.to_string_lossy();
        if !input.exists() && text.contains(['*', '?', '[']) {
            let pattern =
                glob::glob(&text).with_context(|| format!("{text}: not a valid glob pattern"))?;
            let mut found = Vec::new();
            for entry in pattern {
                let path = entry.with_context(|| format!("{text}: cannot read a match"))?;
                if path.is_file() {
                    found.push(path);
                }
            }
            if found.is_empty() {
                bail!("{text}: the pattern matches no file");
            }
            found.sort();
            files.extend(found);
            continue;
        }
        if !input.is_file() {
            bail!("cannot read {}: no such file", input.display());
        }
        files.push(input.clone());
    }
    Ok(files)
}
