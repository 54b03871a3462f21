//! `geomag variometer --follow`: a logger's growing IAGA-2002 or CSV file (or its directory of
//! daily files) published as it is written.
//!
//! Each write the file system notifies (and each poll, the safety net: network file systems
//! send no events) wakes the follower: what was appended since it last read (complete lines
//! only) is published as one batch, so a line reaches the bus as it is written. A file (a
//! directory's first daily file) that does not exist yet is waited for. A file that
//! shrinks or is replaced (another inode) is read again from its start, its samples already
//! published skipped by time. In a directory the next UTC day's file takes over once it
//! exists and the current one has nothing more. With `--state DIR` the last instant
//! published is kept in `DIR/variometer.state`, and a restart resumes after it.

use super::feeder::Published;
use super::status::PublisherStatus;
use super::wake::Wake;
use crate::inputs::format::{LineReader, RecordFormat};
use crate::node::{signal, Follower};
use anyhow::{anyhow, bail, Context, Result};
use geomag_bus::Publishers;
use geomag_messages::keys::validate_id;
use geomag_messages::time::{format_iso, parse_iso};
use geomag_messages::{VariometerBatch, VariometerSample};
use std::future::Future;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// How often the file is looked at beside the write notifications.
pub const POLL: Duration = Duration::from_millis(200);

/// The name of the state file in `--state DIR`.
pub const STATE_FILE: &str = "variometer.state";

/// The names of daily files: `%Y`, `%m`, `%d` and `{code}` fields, other characters literal
/// (any case). The default is IAGA-2002's: `{code}%Y%m%d` then anything (`dou20200801vsec.sec`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DailyPattern(String);

impl Default for DailyPattern {
    fn default() -> Self {
        DailyPattern("{code}%Y%m%d*".to_string())
    }
}

impl std::str::FromStr for DailyPattern {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        if !(text.contains("%Y") && text.contains("%m") && text.contains("%d")) {
            return Err(format!(
                "a daily file pattern needs %Y, %m and %d, got {text:?}"
            ));
        }
        Ok(DailyPattern(text.to_string()))
    }
}

impl DailyPattern {
    /// The UTC day a file name stands for (`YYYY-MM-DD`), if it matches. `*` matches the rest.
    pub fn day_of(&self, name: &str) -> Option<String> {
        let name = name.as_bytes();
        let pattern = self.0.as_bytes();
        let (mut i, mut k) = (0, 0);
        let (mut year, mut month, mut day) = (None, None, None);
        let digits = |at: usize, n: usize| -> Option<&str> {
            let s = name.get(at..at + n)?;
            s.iter()
                .all(u8::is_ascii_digit)
                .then(|| std::str::from_utf8(s).ok())
                .flatten()
        };
        while k < pattern.len() {
            if pattern[k..].starts_with(b"{code}") {
                let code = name.get(i..i + 3)?;
                if !code.iter().all(u8::is_ascii_alphanumeric) {
                    return None;
                }
                i += 3;
                k += 6;
            } else if pattern[k] == b'%' && k + 1 < pattern.len() {
                let (n, slot) = match pattern[k + 1] {
                    b'Y' => (4, &mut year),
                    b'm' => (2, &mut month),
                    b'd' => (2, &mut day),
                    _ => return None,
                };
                *slot = Some(digits(i, n)?.to_string());
                i += n;
                k += 2;
            } else if pattern[k] == b'*' {
                i = name.len();
                k += 1;
            } else {
                if !name.get(i)?.eq_ignore_ascii_case(&pattern[k]) {
                    return None;
                }
                i += 1;
                k += 1;
            }
        }
        if i != name.len() {
            return None;
        }
        let day = format!("{}-{}-{}", year?, month?, day?);
        parse_iso(&format!("{day}T00:00:00Z")).ok().map(|_| day)
    }
}

/// What is followed: one file, or a directory of daily files.
#[derive(Debug, Clone)]
pub enum Followed {
    /// One file.
    File(PathBuf),
    /// A directory of daily files named by the pattern.
    Daily(PathBuf, DailyPattern),
}

impl Followed {
    /// The daily files of the directory, by day.
    fn days(dir: &Path, pattern: &DailyPattern) -> Result<Vec<(String, PathBuf)>> {
        let mut days: Vec<(String, PathBuf)> = std::fs::read_dir(dir)
            .with_context(|| format!("cannot read {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .filter_map(|p| {
                let day = pattern.day_of(p.file_name()?.to_str()?)?;
                Some((day, p))
            })
            .collect();
        days.sort();
        Ok(days)
    }
}

/// The last instant published, kept across restarts.
fn read_state(dir: &Path) -> Result<Option<i64>> {
    let path = dir.join(STATE_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(anyhow!(e).context(format!("cannot read {}", path.display()))),
    };
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("last_published_ns "))
        .ok_or_else(|| anyhow!("{}: no `last_published_ns` line", path.display()))?;
    line.trim()
        .parse()
        .map(Some)
        .with_context(|| format!("{}: not a number of nanoseconds: {line:?}", path.display()))
}

fn write_state(dir: &Path, t_ns: i64) -> Result<()> {
    let text = format!(
        "# the last sample published ({})\nlast_published_ns {t_ns}\n",
        format_iso(t_ns)
    );
    crate::node::write_state_file(dir, STATE_FILE, &text)
}

/// The file being read: where, how far, and what identifies it.
struct Reading {
    path: PathBuf,
    day: Option<String>,
    offset: u64,
    identity: Option<(u64, u64)>,
    format: &'static dyn RecordFormat,
    tail: Box<dyn LineReader>,
}

impl Reading {
    fn new(path: PathBuf, day: Option<String>, format: &'static dyn RecordFormat) -> Reading {
        Reading {
            path,
            day,
            offset: 0,
            identity: None,
            format,
            tail: format.lines(),
        }
    }

    /// The bytes appended since the last call; from the start again when the file was
    /// truncated or replaced.
    fn appended(&mut self) -> Result<Vec<u8>> {
        let mut file = match std::fs::File::open(&self.path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => {
                return Err(anyhow!(e).context(format!("cannot read {}", self.path.display())))
            }
        };
        let meta = file.metadata()?;
        let identity = identity(&meta);
        if meta.len() < self.offset || self.identity.is_some_and(|i| Some(i) != identity) {
            tracing::info!(file = %self.path.display(), "the file was truncated or replaced: read again from its start");
            self.offset = 0;
            self.tail = self.format.lines();
        }
        self.identity = identity;
        file.seek(SeekFrom::Start(self.offset))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes)?;
        self.offset += bytes.len() as u64;
        Ok(bytes)
    }
}

#[cfg(unix)]
fn identity(meta: &std::fs::Metadata) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    Some((meta.dev(), meta.ino()))
}

#[cfg(not(unix))]
fn identity(_: &std::fs::Metadata) -> Option<(u64, u64)> {
    None
}

/// The file to start with in a directory's daily files (sorted by day): the file of the last
/// day published (`resume`, `YYYY-MM-DD`) or the next one after it, else the newest; none
/// while the directory holds no daily file.
fn start_day(days: &[(String, PathBuf)], resume: Option<&str>) -> Option<(String, PathBuf)> {
    match resume {
        Some(r) => days.iter().find(|(d, _)| d.as_str() >= r).or(days.last()),
        None => days.last(),
    }
    .cloned()
}

impl Followed {
    /// The directory whose writes wake the follower: the directory followed, or the file's.
    pub fn dir(&self) -> PathBuf {
        match self {
            Followed::File(path) => parent_of(path),
            Followed::Daily(dir, _) => dir.clone(),
        }
    }

    /// What is followed, as the log names it while it is not there (`DIR/{code}%Y%m%d*`).
    pub fn describe(&self) -> String {
        match self {
            Followed::File(path) => path.display().to_string(),
            Followed::Daily(dir, pattern) => dir.join(&pattern.0).display().to_string(),
        }
    }

    /// The file to read first, once there is one (`last`: the last instant published).
    fn first(
        &self,
        last: Option<i64>,
        format: &'static dyn RecordFormat,
    ) -> Result<Option<Reading>> {
        Ok(match self {
            Followed::File(path) => path
                .exists()
                .then(|| Reading::new(path.clone(), None, format)),
            Followed::Daily(dir, pattern) => {
                let resume = last.map(|t| format_iso(t)[..10].to_string());
                start_day(&Followed::days(dir, pattern)?, resume.as_deref())
                    .map(|(day, path)| Reading::new(path, Some(day), format))
            }
        })
    }
}

/// The directory a file is in (`.` for a bare name).
pub(crate) fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Checks that the file to follow can come to exist: its directory exists (a mistyped path is
/// an error, not a wait).
///
/// # Errors
/// The directory does not exist or is not a directory.
pub(crate) fn check_parent(path: &Path) -> Result<()> {
    let dir = parent_of(path);
    if !dir.is_dir() {
        bail!(
            "{}: no such directory (to follow {})",
            dir.display(),
            path.display()
        );
    }
    Ok(())
}

/// Follows the logger's file(s) and publishes what they gain until `shutdown` completes. A
/// file (a directory's daily file) not there yet is waited for. The follower wakes on the
/// directory's write notifications, and polls every [`POLL`] as well.
///
/// # Errors
/// The directory cannot be read, its header is not IAGA-2002, the state cannot be read or
/// written, or a put fails.
pub async fn run(
    follower: Follower<'_>,
    followed: Followed,
    format: &'static dyn RecordFormat,
    station: Option<&str>,
    sensor: &str,
    shutdown: impl Future<Output = ()>,
) -> Result<Published> {
    let mut last = follower.restored(read_state)?;
    let mut publishers: Publishers<VariometerBatch> =
        follower.publishers(crate::node::period::logger_write);
    let mut published = Published::default();
    let status = PublisherStatus::start("variometer", follower.status_every);
    let mut wake = Wake::watch(&followed.dir(), POLL);
    let mut reading: Option<Reading> = None;
    // Whether the wait for the first file was logged (once).
    let mut told = false;
    tokio::pin!(shutdown);
    signal(follower.ready);
    loop {
        tokio::select! {
            () = wake.next() => {}
            _ = &mut shutdown => break,
        }
        let reading = match &mut reading {
            Some(reading) => reading,
            None => match followed.first(last, format)? {
                Some(first) => {
                    status.waiting_for(None);
                    tracing::info!(file = %first.path.display(), "following");
                    reading.insert(first)
                }
                None => {
                    if !told {
                        told = true;
                        let what = followed.describe();
                        tracing::info!("waiting for {what} to appear");
                        status.waiting_for(Some(what));
                    }
                    continue;
                }
            },
        };
        let bytes = reading.appended()?;
        let (samples, errors) = reading
            .tail
            .push(&bytes)
            .map_err(|e| anyhow!(e.in_file(&reading.path)))?;
        for e in errors {
            tracing::warn!("{}", e.in_file(&reading.path));
        }
        let fresh: Vec<VariometerSample> = samples
            .into_iter()
            .filter(|s| last.is_none_or(|t| s.t_ns > t))
            .collect();
        if let Some(newest) = fresh.last().map(|s| s.t_ns) {
            let station = station
                .map(str::to_string)
                .or_else(|| reading.tail.station().map(str::to_string))
                .unwrap_or_else(|| crate::inputs::files::UNKNOWN_STATION.to_string());
            validate_id("station", &station)?;
            published.batches += 1;
            published.samples += fresh.len() as u64;
            status.batch(fresh.len());
            publishers
                .put(&VariometerBatch {
                    station,
                    sensor: sensor.to_string(),
                    samples: fresh,
                })
                .await?;
            last = Some(newest);
            if let Some(dir) = follower.state {
                write_state(dir, newest)?;
            }
        } else if let Followed::Daily(dir, pattern) = &followed {
            // Nothing new here: the next day's file takes over once it exists.
            let next = Followed::days(dir, pattern)?
                .into_iter()
                .find(|(d, _)| reading.day.as_ref().is_some_and(|current| d > current));
            if let Some((day, path)) = next {
                tracing::info!(file = %path.display(), "the next day's file");
                *reading = Reading::new(path, Some(day), format);
            }
        }
    }
    Ok(published)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn daily_names_give_their_day() {
        let iaga = DailyPattern::default();
        assert_eq!(
            iaga.day_of("dou20200801vsec.sec").as_deref(),
            Some("2020-08-01")
        );
        assert_eq!(
            iaga.day_of("DOU20200801VSEC.SEC").as_deref(),
            Some("2020-08-01")
        );
        assert_eq!(iaga.day_of("dou20201301vsec.sec"), None, "no 13th month");
        assert_eq!(iaga.day_of("notes.txt"), None);
        let logger: DailyPattern = "{code}_%Y-%m-%d.sec".parse().unwrap();
        assert_eq!(
            logger.day_of("dou_2020-08-01.sec").as_deref(),
            Some("2020-08-01")
        );
        assert_eq!(logger.day_of("dou_2020-08-01.min"), None);
        assert!("%Y%m.sec".parse::<DailyPattern>().is_err());
    }

    #[test]
    fn a_directory_starts_at_the_last_day_published_else_the_newest() {
        let days: Vec<(String, PathBuf)> = ["2026-06-29", "2026-06-30", "2026-07-02"]
            .iter()
            .map(|d| (d.to_string(), PathBuf::from(format!("log{d}.sec"))))
            .collect();
        let day = |resume: Option<&str>| start_day(&days, resume).map(|(d, _)| d);
        assert_eq!(day(None).as_deref(), Some("2026-07-02"));
        assert_eq!(day(Some("2026-06-30")).as_deref(), Some("2026-06-30"));
        assert_eq!(day(Some("2026-07-01")).as_deref(), Some("2026-07-02"));
        assert_eq!(day(Some("2026-08-01")).as_deref(), Some("2026-07-02"));
        assert_eq!(start_day(&[], None), None, "an empty directory: wait");
        assert_eq!(start_day(&[], Some("2026-07-01")), None);
    }

    #[test]
    fn a_file_to_follow_needs_its_directory() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(parent_of(Path::new("vario.csv")), PathBuf::from("."));
        check_parent(&dir.path().join("not-yet.sec")).unwrap();
        let e = check_parent(&dir.path().join("typo/not-yet.sec"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("typo: no such directory"), "{e}");
    }

    #[test]
    fn the_state_keeps_the_last_instant() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read_state(dir.path()).unwrap(), None);
        write_state(dir.path(), 1_750_000_000_123_000_000).unwrap();
        assert_eq!(
            read_state(dir.path()).unwrap(),
            Some(1_750_000_000_123_000_000)
        );
        std::fs::write(dir.path().join(STATE_FILE), "garbage\n").unwrap();
        let e = read_state(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("variometer.state: no `last_published_ns` line"),
            "{e}"
        );
    }
}
