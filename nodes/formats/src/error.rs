//! The one error of the readers: where (file, line, field) and what.

use std::fmt;
use std::path::PathBuf;

/// A file that could not be read, with the place of the fault.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FormatError {
    /// The file, when known.
    pub path: Option<PathBuf>,
    /// 1-based line number (0: the file as a whole).
    pub line: usize,
    /// The field or column concerned, if any.
    pub field: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl FormatError {
    /// An error at `line` (1-based) about `field`.
    pub fn at(line: usize, field: Option<&str>, message: impl Into<String>) -> FormatError {
        FormatError {
            path: None,
            line,
            field: field.map(str::to_string),
            message: message.into(),
        }
    }

    /// The same error, naming the file it came from.
    pub fn in_file(mut self, path: impl Into<PathBuf>) -> FormatError {
        self.path = Some(path.into());
        self
    }
}

impl fmt::Display for FormatError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.path {
            Some(path) => write!(f, "{}", path.display())?,
            None => f.write_str("<input>")?,
        }
        if self.line > 0 {
            write!(f, ":{}", self.line)?;
        }
        if let Some(field) = &self.field {
            write!(f, ": field {field}")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for FormatError {}
