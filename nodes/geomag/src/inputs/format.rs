//! The variometer record formats, each implemented once for every reader: a whole file (`run`,
//! `correct`, a directory of files, a node's `--source`) and the lines appended to a growing
//! one (a follower). A new format implements [`RecordFormat`] and takes its place in
//! [`FORMATS`].

use super::files::{account_for_skipped, in_file, Strictness};
use anyhow::Result;
use geomag_formats::csv::{read_variometer, VariometerTail};
use geomag_formats::iaga2002::{self, IagaFile, Tail};
use geomag_formats::FormatError;
use geomag_messages::VariometerSample;
use std::path::Path;

/// What a whole file of a record format holds.
#[derive(Debug, Clone, PartialEq)]
pub struct FileRecord {
    /// Its samples in time order.
    pub samples: Vec<VariometerSample>,
    /// The station the file names, if its format names one (IAGA-2002's `IAGA Code`).
    pub station: Option<String>,
    /// What was done to the columns, for the log.
    pub description: String,
    /// The IAGA-2002 file, for its header.
    pub iaga: Option<IagaFile>,
    /// The rows dropped (tolerated), said as a warning.
    pub warnings: Vec<String>,
}

/// The lines of a growing file read as they are completed.
pub trait LineReader: Send {
    /// The samples of the complete lines in `bytes` (appended to what came before), and the
    /// lines refused.
    ///
    /// # Errors
    /// A header or structure the format cannot read on.
    fn push(
        &mut self,
        bytes: &[u8],
    ) -> Result<(Vec<VariometerSample>, Vec<FormatError>), FormatError>;

    /// The station the file names, once its header is read (IAGA-2002's).
    fn station(&self) -> Option<&str>;
}

/// A variometer record format.
pub trait RecordFormat: Sync + std::fmt::Debug {
    /// The prefix a node's `--source PREFIX:FILE` names it by.
    fn prefix(&self) -> &'static str;

    /// Whether a file's text is in this format.
    fn recognises(&self, text: &str) -> bool;

    /// Reads a whole file's text (`path` names it in errors and warnings).
    ///
    /// # Errors
    /// A format error naming the file and line; with [`Strictness::Strict`], a dropped row.
    fn read(&self, path: &Path, text: &str, strictness: Strictness) -> Result<FileRecord>;

    /// A reader of the lines appended to a growing file of this format.
    fn lines(&self) -> Box<dyn LineReader>;
}

/// Two formats are the same when they have the same prefix.
impl PartialEq for dyn RecordFormat {
    fn eq(&self, other: &Self) -> bool {
        self.prefix() == other.prefix()
    }
}

/// IAGA-2002.
#[derive(Debug)]
pub struct Iaga2002;

/// The variometer CSV (`time,u,v,w[,f,temperature,temperature_electronics]`).
#[derive(Debug)]
pub struct Csv;

/// The formats, in the order a file's text is tried against them (CSV, which takes any text,
/// last).
pub const FORMATS: [&dyn RecordFormat; 2] = [&Iaga2002, &Csv];

/// The format of a file's text: the first of [`FORMATS`] that recognises it.
pub fn of_text(text: &str) -> &'static dyn RecordFormat {
    FORMATS
        .into_iter()
        .find(|f| f.recognises(text))
        .unwrap_or(&Csv)
}

impl RecordFormat for Iaga2002 {
    fn prefix(&self) -> &'static str {
        "iaga2002"
    }

    fn recognises(&self, text: &str) -> bool {
        iaga2002::looks_like(text)
    }

    fn read(&self, path: &Path, text: &str, strictness: Strictness) -> Result<FileRecord> {
        let file = IagaFile::parse(text).map_err(in_file(path))?;
        let warnings =
            account_for_skipped(path, &file.skipped, "DATE/TIME", strictness, "samples")?
                .into_iter()
                .collect();
        let (samples, frame) = file.to_variometer_samples();
        // IAGA codes are upper case; a file may spell them otherwise.
        let station = file
            .header_value("IAGA Code")
            .map(str::to_ascii_uppercase)
            .filter(|c| !c.is_empty())
            .or_else(|| Some(file.header.station.clone()))
            .filter(|c| !c.is_empty());
        Ok(FileRecord {
            samples,
            station,
            description: format!("{}; {}", frame.describe(), file.scalar().describe()),
            iaga: Some(file),
            warnings,
        })
    }

    fn lines(&self) -> Box<dyn LineReader> {
        Box::new(Tail::new())
    }
}

impl RecordFormat for Csv {
    fn prefix(&self) -> &'static str {
        "csv"
    }

    fn recognises(&self, _text: &str) -> bool {
        true
    }

    fn read(&self, path: &Path, text: &str, strictness: Strictness) -> Result<FileRecord> {
        let parsed = read_variometer(text).map_err(in_file(path))?;
        for note in &parsed.notes {
            tracing::info!(file = %path.display(), "{note}");
        }
        let warnings = account_for_skipped(path, &parsed.skipped, "time", strictness, "samples")?
            .into_iter()
            .collect();
        Ok(FileRecord {
            samples: parsed.records,
            station: None,
            description: "CSV columns u, v, w".to_string(),
            iaga: None,
            warnings,
        })
    }

    fn lines(&self) -> Box<dyn LineReader> {
        Box::new(VariometerTail::new())
    }
}

impl LineReader for Tail {
    fn push(
        &mut self,
        bytes: &[u8],
    ) -> Result<(Vec<VariometerSample>, Vec<FormatError>), FormatError> {
        Tail::push(self, bytes)
    }

    fn station(&self) -> Option<&str> {
        Tail::station(self)
    }
}

impl LineReader for VariometerTail {
    fn push(
        &mut self,
        bytes: &[u8],
    ) -> Result<(Vec<VariometerSample>, Vec<FormatError>), FormatError> {
        VariometerTail::push(self, bytes)
    }

    fn station(&self) -> Option<&str> {
        None
    }
}
