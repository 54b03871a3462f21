//! INTERMAGNET publication levels and standard claims, as the files carry them: IAGA-2002's
//! `Data Type` and file-name letter, ImagCDF's `PublicationLevel` (and its file-name digit),
//! `StandardLevel`, `StandardName` and `PartialStandDesc`.

use geomag_formats::iaga2002::IagaHeader;
use geomag_messages::time::NANOS_PER_MINUTE;

/// A publication level (technical manual, ImagCDF `PublicationLevel`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// 1: raw variation data, no baseline applied.
    Variation,
    /// 2: adjusted (provisional) data, what a node streams and a run writes before adoption.
    Provisional,
    /// 3: quasi-definitive data, within three months.
    QuasiDefinitive,
    /// 4: definitive data, after the year's end.
    Definitive,
}

impl Level {
    /// The level of a `--publication-level` number (2, 3 or 4; 1 for variation data).
    pub fn of_number(n: u8) -> Option<Level> {
        match n {
            1 => Some(Level::Variation),
            2 => Some(Level::Provisional),
            3 => Some(Level::QuasiDefinitive),
            4 => Some(Level::Definitive),
            _ => None,
        }
    }

    /// The level an IAGA-2002 `Data Type` names (by its first letter, as file names do;
    /// `adjusted` is provisional); variation when it names none.
    pub fn of_data_type(text: &str) -> Level {
        match text.trim().to_ascii_lowercase().chars().next() {
            Some('p') | Some('a') => Level::Provisional,
            Some('q') => Level::QuasiDefinitive,
            Some('d') => Level::Definitive,
            _ => Level::Variation,
        }
    }

    /// The level of an ImagCDF `PublicationLevel` text; variation when it is none of 1–4.
    pub fn of_digit(text: &str) -> Level {
        text.trim()
            .parse()
            .ok()
            .and_then(Level::of_number)
            .unwrap_or(Level::Variation)
    }

    /// The level of a header: its `Data Type`.
    pub fn of_header(header: &IagaHeader) -> Level {
        header
            .fields
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case("Data Type"))
            .map_or(Level::Variation, |(_, v)| Level::of_data_type(v))
    }

    /// ImagCDF's `PublicationLevel` and file-name digit.
    pub fn digit(self) -> &'static str {
        match self {
            Level::Variation => "1",
            Level::Provisional => "2",
            Level::QuasiDefinitive => "3",
            Level::Definitive => "4",
        }
    }

    /// IAGA-2002's `Data Type`.
    pub fn data_type(self) -> &'static str {
        match self {
            Level::Variation => "variation",
            Level::Provisional => "provisional",
            Level::QuasiDefinitive => "quasi-definitive",
            Level::Definitive => "definitive",
        }
    }

    /// IAGA-2002's file-name letter.
    pub fn letter(self) -> char {
        match self {
            Level::Variation => 'v',
            Level::Provisional => 'p',
            Level::QuasiDefinitive => 'q',
            Level::Definitive => 'd',
        }
    }

    /// The INTERMAGNET standard that covers this level at this cadence, if one does (the
    /// manual's table of relevant standards): 1-s and 1-min definitive data, 1-min
    /// quasi-definitive data.
    pub fn standard_name(self, interval_ns: i64) -> Option<&'static str> {
        let minute = interval_ns >= NANOS_PER_MINUTE;
        match (self, minute) {
            (Level::Definitive, false) => Some("INTERMAGNET_1-Second"),
            (Level::Definitive, true) => Some("INTERMAGNET_1-Minute"),
            (Level::QuasiDefinitive, true) => Some("INTERMAGNET_1-Minute_QD"),
            _ => None,
        }
    }

    /// `header` labelled with this level: its `Data Type` replaced (or added after `Data
    /// Interval Type`).
    pub fn label(self, header: &IagaHeader) -> IagaHeader {
        let mut header = header.clone();
        let value = self.data_type().to_string();
        if let Some((_, v)) = header
            .fields
            .iter_mut()
            .find(|(k, _)| k.eq_ignore_ascii_case("Data Type"))
        {
            *v = value;
        } else {
            let at = header
                .fields
                .iter()
                .position(|(k, _)| k.eq_ignore_ascii_case("Data Interval Type"))
                .map_or(header.fields.len(), |k| k + 1);
            header.fields.insert(at, ("Data Type".to_string(), value));
        }
        header
    }
}

/// The producer's claim of conformity to an INTERMAGNET standard (`--standard-level`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum StandardLevel {
    /// No claim.
    #[default]
    None,
    /// Some of the standard's sections are met (named by `--partial-standard`).
    Partial,
    /// The whole standard is met.
    Full,
}

/// What a file claims: the level and, where a standard covers its product, the conformity.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Claim {
    /// `--standard-level`.
    pub level: StandardLevel,
    /// `--partial-standard`: the sections met (e.g. `IMOM-01,IMOM-16`), with `partial` only.
    pub partial: Option<String>,
}

impl Claim {
    /// ImagCDF's `StandardLevel`, `StandardName` and `PartialStandDesc` of a file of `level`
    /// at `interval_ns`: the claim where an INTERMAGNET standard covers that product, `None`
    /// where none does (level 2, level 3 at one second, variation data).
    pub fn attributes(&self, level: Level, interval_ns: i64) -> Vec<(&'static str, String)> {
        let name = level.standard_name(interval_ns);
        match (self.level, name) {
            (StandardLevel::None, _) | (_, None) => vec![("StandardLevel", "None".to_string())],
            (StandardLevel::Full, Some(name)) => vec![
                ("StandardLevel", "Full".to_string()),
                ("StandardName", name.to_string()),
            ],
            (StandardLevel::Partial, Some(name)) => vec![
                ("StandardLevel", "Partial".to_string()),
                ("StandardName", name.to_string()),
                ("PartialStandDesc", self.partial.clone().unwrap_or_default()),
            ],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_map_to_the_manuals_labels_both_ways() {
        for level in [
            Level::Variation,
            Level::Provisional,
            Level::QuasiDefinitive,
            Level::Definitive,
        ] {
            assert_eq!(Level::of_data_type(level.data_type()), level);
            assert_eq!(Level::of_digit(level.digit()), level);
            assert_eq!(
                Level::of_data_type(&level.letter().to_string()),
                level,
                "{level:?}"
            );
        }
        assert_eq!(Level::of_data_type("Adjusted"), Level::Provisional);
        assert_eq!(Level::of_data_type(""), Level::Variation);
    }

    #[test]
    fn a_claim_is_written_only_where_a_standard_covers_the_product() {
        let minute = NANOS_PER_MINUTE;
        let second = minute / 60;
        let full = Claim {
            level: StandardLevel::Full,
            partial: None,
        };
        assert_eq!(
            full.attributes(Level::QuasiDefinitive, minute),
            vec![
                ("StandardLevel", "Full".to_string()),
                ("StandardName", "INTERMAGNET_1-Minute_QD".to_string())
            ]
        );
        assert_eq!(
            full.attributes(Level::QuasiDefinitive, second),
            vec![("StandardLevel", "None".to_string())]
        );
        assert_eq!(
            full.attributes(Level::Provisional, minute),
            vec![("StandardLevel", "None".to_string())]
        );
        let partial = Claim {
            level: StandardLevel::Partial,
            partial: Some("IMOS-01,IMOS-11".to_string()),
        };
        assert_eq!(
            partial.attributes(Level::Definitive, second)[2],
            ("PartialStandDesc", "IMOS-01,IMOS-11".to_string())
        );
    }

    #[test]
    fn labelling_replaces_or_adds_the_data_type() {
        let header = IagaHeader {
            fields: vec![
                ("Data Interval Type".to_string(), "1-minute".to_string()),
                ("Data Type".to_string(), "provisional".to_string()),
            ],
            comments: Vec::new(),
            station: "BOU".to_string(),
            elements: ["X", "Y", "Z", "F"].map(String::from),
        };
        let labelled = Level::QuasiDefinitive.label(&header);
        assert_eq!(labelled.fields[1].1, "quasi-definitive");
        assert_eq!(Level::of_header(&labelled), Level::QuasiDefinitive);
        let mut bare = header.clone();
        bare.fields.pop();
        assert_eq!(Level::Definitive.label(&bare).fields[1].0, "Data Type");
    }
}
