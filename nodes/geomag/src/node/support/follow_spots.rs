//! `geomag absolute --follow`: a spot CSV an AutoDIF appends to, or a directory observers add
//! DI reading files to, published as they grow.
//!
//! Each write the file system notifies in the CSV's directory or the readings' directory (and
//! each poll, every second, the safety net) reads the CSV's complete lines, or the reading
//! files that are new or have changed, and publishes the spots not published yet. A CSV not
//! there yet, or a directory without readings, is waited for. A reading whose pointings the
//! `--variometer` record does not cover yet is tried again a minute later (the record is read
//! again then). With `--state DIR` the instants published are kept in
//! `DIR/absolute.state`, and a restart publishes none twice.

use super::feeder::Published;
use super::follow::parent_of;
use super::status::PublisherStatus;
use super::wake::Wake;
use crate::inputs::files;
use crate::inputs::readings::{evaluate_files, Evaluated, Records, DI_EXTENSIONS};
use crate::node::{signal, Follower};
use anyhow::{anyhow, Context, Result};
use geomag_bus::Publishers;
use geomag_formats::csv::read_spots;
use geomag_messages::AbsoluteSpot;
use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// How often the file or directory is looked at beside the write notifications.
pub const POLL: Duration = Duration::from_secs(1);

/// How often readings the record does not cover yet are tried again.
pub const RETRY: Duration = Duration::from_secs(60);

/// The name of the state file in `--state DIR`.
pub const STATE_FILE: &str = "absolute.state";

impl FollowedSpots {
    /// The directory whose writes wake the follower.
    fn dir(&self) -> PathBuf {
        match self {
            FollowedSpots::Csv(path) => parent_of(path),
            FollowedSpots::Di { dir, .. } => dir.clone(),
        }
    }
}

/// What is followed.
#[derive(Debug, Clone)]
pub enum FollowedSpots {
    /// A spot CSV.
    Csv(PathBuf),
    /// A directory of DI reading files, reduced with these variometer inputs.
    Di {
        /// The directory.
        dir: PathBuf,
        /// The variometer record (files, directories, globs), read again at each poll that
        /// has a reading to evaluate.
        variometer: Vec<PathBuf>,
        /// Replaces the files' pier corrections (nT).
        pier_correction_nt: Option<f64>,
    },
}

/// The spots published so far, by (instant, instrument).
#[derive(Debug, Default)]
struct PublishedSpots {
    keys: BTreeSet<(i64, String)>,
}

impl PublishedSpots {
    fn read(dir: &Path) -> Result<PublishedSpots> {
        let path = dir.join(STATE_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok(PublishedSpots::default())
            }
            Err(e) => return Err(anyhow!(e).context(format!("cannot read {}", path.display()))),
        };
        let mut keys = BTreeSet::new();
        for (k, line) in text.lines().enumerate() {
            if line.starts_with('#') || line.trim().is_empty() {
                continue;
            }
            let (t, instrument) = line.split_once(' ').ok_or_else(|| {
                anyhow!(
                    "{}:{}: expected `NANOSECONDS INSTRUMENT`",
                    path.display(),
                    k + 1
                )
            })?;
            let t: i64 = t.parse().with_context(|| {
                format!("{}:{}: not a number of nanoseconds", path.display(), k + 1)
            })?;
            keys.insert((t, instrument.to_string()));
        }
        Ok(PublishedSpots { keys })
    }

    fn write(&self, dir: &Path) -> Result<()> {
        let mut text = String::from("# the spots published: instant (ns) and instrument\n");
        for (t, instrument) in &self.keys {
            text.push_str(&format!("{t} {instrument}\n"));
        }
        crate::node::write_state_file(dir, STATE_FILE, &text)
    }
}

/// A spot CSV's spots, from its complete lines (a line being written waits).
fn csv_spots(path: &Path, station: &str, instrument: &str) -> Result<Vec<AbsoluteSpot>> {
    let text = match files::read_text(path) {
        Ok(text) => text,
        Err(_) if !path.exists() => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let complete = &text[..text.rfind('\n').map_or(0, |k| k + 1)];
    if complete.trim().is_empty() {
        return Ok(Vec::new());
    }
    let parsed = read_spots(complete, station, instrument).map_err(|e| anyhow!(e.in_file(path)))?;
    for row in &parsed.skipped {
        tracing::debug!(file = %path.display(), line = row.line, "{}", row.describe());
    }
    Ok(parsed.records)
}

/// The reading files of a directory with their size and modification time.
fn reading_files(dir: &Path) -> Result<BTreeMap<PathBuf, (u64, Option<SystemTime>)>> {
    let mut files = BTreeMap::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let path = entry?.path();
        let wanted = path
            .extension()
            .and_then(|x| x.to_str())
            .is_some_and(|x| DI_EXTENSIONS.iter().any(|e| x.eq_ignore_ascii_case(e)));
        if wanted && path.is_file() {
            let meta = path.metadata()?;
            files.insert(path, (meta.len(), meta.modified().ok()));
        }
    }
    Ok(files)
}

/// Whether a reading may yet be evaluated: it lacks ordinates the record may come to cover.
fn waits_for_the_record(e: &Evaluated) -> bool {
    e.outcome.is_err()
        && e.reading
            .as_ref()
            .is_some_and(|r| r.pointings.iter().any(|p| p.ordinates.is_none()))
}

/// Follows the CSV or the directory and publishes what it gains until `shutdown` completes.
///
/// # Errors
/// The directory cannot be read, the state cannot be read or written, or a put fails.
pub async fn run(
    follower: Follower<'_>,
    followed: FollowedSpots,
    station: &str,
    instrument: &str,
    shutdown: impl Future<Output = ()>,
) -> Result<Published> {
    let mut done = follower.restored(PublishedSpots::read)?;
    let mut publishers: Publishers<AbsoluteSpot> =
        follower.publishers(crate::node::period::per_spot);
    let mut published = Published::default();
    // DI files as last seen, and those whose readings wait for the record.
    let mut seen: BTreeMap<PathBuf, (u64, Option<SystemTime>)> = BTreeMap::new();
    let mut waiting: BTreeSet<PathBuf> = BTreeSet::new();
    let mut retried = tokio::time::Instant::now();
    let status = PublisherStatus::start("absolute", follower.status_every);
    let mut wake = Wake::watch(&followed.dir(), POLL);
    // What the follower waits for (none: it has something to read), logged once.
    let mut absent: Option<String> = None;
    let mut wait_for = |what: Option<String>| {
        if what == absent {
            return;
        }
        match &what {
            Some(what) => tracing::info!("waiting for {what} to appear"),
            None => tracing::info!("following {}", followed.dir().display()),
        }
        status.waiting_for(what.clone());
        absent = what;
    };
    tokio::pin!(shutdown);
    signal(follower.ready);
    loop {
        tokio::select! {
            () = wake.next() => {}
            _ = &mut shutdown => break,
        }
        let spots: Vec<AbsoluteSpot> = match &followed {
            FollowedSpots::Csv(path) => {
                wait_for((!path.exists()).then(|| path.display().to_string()));
                csv_spots(path, station, instrument)?
            }
            FollowedSpots::Di {
                dir,
                variometer,
                pier_correction_nt,
            } => {
                let files = reading_files(dir)?;
                wait_for(
                    files
                        .is_empty()
                        .then(|| format!("a DI reading file in {}", dir.display())),
                );
                // Readings waiting for the record are tried again once a minute (the record
                // is read again for them).
                let retry = retried.elapsed() >= RETRY;
                if retry {
                    retried = tokio::time::Instant::now();
                }
                let changed: Vec<PathBuf> = files
                    .iter()
                    .filter(|(p, m)| seen.get(*p) != Some(m) || (retry && waiting.contains(*p)))
                    .map(|(p, _)| p.clone())
                    .collect();
                seen = files;
                if changed.is_empty() {
                    continue;
                }
                let records = Records::load(variometer, &[], Some(station))?;
                let reductions = records.reductions(*pier_correction_nt, Some(station));
                let mut spots = Vec::new();
                for path in changed {
                    let evaluated = match evaluate_files(std::slice::from_ref(&path), &reductions) {
                        Ok(e) => e,
                        Err(e) => {
                            // A file being written may not parse yet: tried again when it changes.
                            tracing::warn!("{e:#}");
                            continue;
                        }
                    };
                    if evaluated.iter().any(waits_for_the_record) {
                        waiting.insert(path.clone());
                    } else {
                        waiting.remove(&path);
                    }
                    for e in &evaluated {
                        if let Some(why) = e.error().filter(|_| !waits_for_the_record(e)) {
                            tracing::warn!("{why}");
                        }
                    }
                    spots.extend(evaluated.iter().filter_map(|e| e.spot(instrument)));
                }
                spots
            }
        };
        let spots: Vec<AbsoluteSpot> = spots
            .into_iter()
            .filter(|s| !done.keys.contains(&(s.t_ns, s.instrument.clone())))
            .collect();
        if spots.is_empty() {
            continue;
        }
        for spot in &spots {
            publishers.put(spot).await?;
            published.spots += 1;
            status.spot();
            done.keys.insert((spot.t_ns, spot.instrument.clone()));
        }
        if let Some(dir) = follower.state {
            done.write(dir)?;
        }
    }
    Ok(published)
}
