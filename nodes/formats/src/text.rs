//! Bytes of a file as text, the way loggers and spreadsheets write them: a UTF-8 byte-order
//! mark is dropped, and a file that is not UTF-8 (an old logger's or a spreadsheet's Latin-1)
//! is read as Latin-1 with a note. The formats' values are ASCII, so only names and comments
//! can differ.

/// Text decoded from a file's bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Decoded {
    /// The text, without a byte-order mark.
    pub text: String,
    /// What was done that the user should hear about (a Latin-1 reading).
    pub note: Option<String>,
}

/// The UTF-8 byte-order mark, which spreadsheets put at the start of a CSV export.
const BOM: &[u8] = b"\xEF\xBB\xBF";

/// Decodes a file's bytes (see the module documentation).
pub fn decode(bytes: &[u8]) -> Decoded {
    let bytes = bytes.strip_prefix(BOM).unwrap_or(bytes);
    match std::str::from_utf8(bytes) {
        Ok(text) => Decoded {
            text: text.to_string(),
            note: None,
        },
        Err(e) => {
            let line = 1 + bytes[..e.valid_up_to()]
                .iter()
                .filter(|b| **b == b'\n')
                .count();
            Decoded {
                // Latin-1 maps every byte to the code point of the same number.
                text: bytes.iter().map(|b| char::from(*b)).collect(),
                note: Some(format!(
                    "not UTF-8 (first at line {line}): read as Latin-1; names and comments may show other characters than intended"
                )),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_the_byte_order_mark_and_reads_latin1() {
        assert_eq!(decode(b"\xEF\xBB\xBFtime,x\n").text, "time,x\n");
        assert_eq!(decode(b"time,x\n").note, None);
        let latin = decode(b"# Beobachter: M\xFCller\ntime,x\n");
        assert_eq!(latin.text, "# Beobachter: M\u{fc}ller\ntime,x\n");
        assert!(latin.note.unwrap().contains("line 1"));
    }
}

/// The lines a growing file completes: bytes are appended as they come, and each call gives
/// back the text of the lines ended since the last one (a partial last line waits for its
/// newline), decoded as [`decode`] does.
#[derive(Debug, Default)]
pub struct CompleteLines {
    partial: Vec<u8>,
}

impl CompleteLines {
    /// Appends `bytes`; the text of the lines they complete (empty when none).
    pub fn push(&mut self, bytes: &[u8]) -> String {
        self.partial.extend_from_slice(bytes);
        match self.partial.iter().rposition(|b| *b == b'\n') {
            Some(end) => {
                let complete: Vec<u8> = self.partial.drain(..=end).collect();
                decode(&complete).text
            }
            None => String::new(),
        }
    }
}
