//! A growing file read as its logger writes it.

use super::read::{parse_data_line, DataLine, IagaFile, ScalarColumn, VectorFrame};
use crate::error::FormatError;
use geomag_messages::VariometerSample;

/// A growing IAGA-2002 file read as its logger writes it: each call takes the bytes appended
/// since the last one and returns the samples of the lines they complete. A partial last line
/// waits for its newline; a complete line that does not parse is returned as an error beside
/// the samples (the file goes on).
#[derive(Debug, Default)]
pub struct Tail {
    lines_so_far: crate::text::CompleteLines,
    /// Lines read so far.
    lines: usize,
    /// The header lines up to the column header.
    header: String,
    /// Known once the column header is read.
    columns: Option<TailColumns>,
}

#[derive(Debug)]
struct TailColumns {
    frame: VectorFrame,
    scalar: ScalarColumn,
    code: String,
}

impl Tail {
    /// A tail at the start of a file.
    pub fn new() -> Tail {
        Tail::default()
    }

    /// The station code (the `IAGA Code` header, else the columns'), once the header is read.
    pub fn station(&self) -> Option<&str> {
        self.columns.as_ref().map(|c| c.code.as_str())
    }

    /// Takes appended bytes; returns the samples of the lines completed and the errors of the
    /// complete lines that did not parse.
    ///
    /// # Errors
    /// The header (everything before the first data line) is not IAGA-2002.
    pub fn push(
        &mut self,
        appended: &[u8],
    ) -> Result<(Vec<VariometerSample>, Vec<FormatError>), FormatError> {
        let text = self.lines_so_far.push(appended);
        let mut samples = Vec::new();
        let mut errors = Vec::new();
        for raw in text.split_terminator('\n') {
            self.lines += 1;
            let line = raw.strip_suffix('\r').unwrap_or(raw);
            let Some(columns) = &self.columns else {
                self.header.push_str(line);
                self.header.push('\n');
                if line
                    .get(..4)
                    .is_some_and(|w| w.eq_ignore_ascii_case("DATE"))
                {
                    let file = IagaFile::parse(&self.header)?;
                    let code = file
                        .header_value("IAGA Code")
                        .map(str::to_ascii_uppercase)
                        .filter(|c| !c.is_empty())
                        .unwrap_or_else(|| file.header.station.clone());
                    self.columns = Some(TailColumns {
                        frame: VectorFrame::from_elements(&file.header.elements),
                        scalar: file.scalar(),
                        code,
                    });
                }
                continue;
            };
            if line.trim().is_empty() {
                continue;
            }
            match parse_data_line(line, self.lines) {
                Ok(DataLine::Sample(t_ns, row)) => samples.push(VariometerSample {
                    t_ns,
                    uvw: columns.frame.uvw(&row),
                    f: columns.scalar.f(&row),
                    temperature_c: f64::NAN,
                    temperature_electronics_c: f64::NAN,
                }),
                Ok(DataLine::LeapSecond(_)) => {}
                Err(e) => errors.push(e),
            }
        }
        Ok((samples, errors))
    }
}
