//! Where the variometer and absolute nodes' samples and spots come from: the simulator or a
//! file, as the node's flag names it (`sim`, `sim:SEED`, `iaga2002:FILE`, `csv:FILE` — a
//! record format's prefix and a file —, `di:FILE|DIR`).

use super::format::{RecordFormat, FORMATS};
use geomag_calibration::simulate::Scenario;
use std::path::PathBuf;
use std::str::FromStr;

/// Where variometer samples come from.
#[derive(Debug, Clone, PartialEq)]
pub enum VariometerSource {
    /// The simulator (`sim` or `sim:SEED`).
    Sim(u64),
    /// A file (or, followed, a directory of daily files) of a record format (`iaga2002:FILE`,
    /// `csv:FILE`: the format's prefix). A whole file is read in the format its content is;
    /// followed lines in the format named.
    File(&'static dyn RecordFormat, PathBuf),
}

/// Where spots come from.
#[derive(Debug, Clone, PartialEq)]
pub enum AbsoluteSource {
    /// The simulator (`sim` or `sim:SEED`).
    Sim(u64),
    /// A spot CSV (`csv:FILE`).
    Csv(PathBuf),
    /// DI-flux reading files (`di:FILE` or `di:DIR`), evaluated.
    Di(PathBuf),
}

fn parse_sim(s: &str) -> Option<Result<u64, String>> {
    match s {
        "sim" => Some(Ok(1)),
        _ => s.strip_prefix("sim:").map(|seed| {
            seed.parse()
                .map_err(|_| format!("sim:SEED needs an integer seed, got {seed:?}"))
        }),
    }
}

impl FromStr for VariometerSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(seed) = parse_sim(s) {
            return seed.map(VariometerSource::Sim);
        }
        for format in FORMATS {
            if let Some(path) = s
                .strip_prefix(format.prefix())
                .and_then(|rest| rest.strip_prefix(':'))
            {
                return Ok(VariometerSource::File(format, path.into()));
            }
        }
        let files: Vec<String> = FORMATS
            .iter()
            .map(|f| format!("{}:FILE", f.prefix()))
            .collect();
        Err(format!(
            "unknown source {s:?} (expected one of sim, sim:SEED, {})",
            files.join(", ")
        ))
    }
}

impl FromStr for AbsoluteSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(seed) = parse_sim(s) {
            return seed.map(AbsoluteSource::Sim);
        }
        if let Some(path) = s.strip_prefix("csv:") {
            return Ok(AbsoluteSource::Csv(path.into()));
        }
        if let Some(path) = s.strip_prefix("di:") {
            return Ok(AbsoluteSource::Di(path.into()));
        }
        Err(format!(
            "unknown source {s:?} (expected sim, sim:SEED, csv:FILE or di:FILE|DIR)"
        ))
    }
}

/// The simulated session of a seed, named after the node's ids.
pub fn scenario(seed: u64, station: &str, sensor: &str, instrument: &str) -> Scenario {
    let mut s = Scenario::paper_case(seed);
    s.station = station.to_string();
    s.sensor = sensor.to_string();
    s.instrument = instrument.to_string();
    s
}
