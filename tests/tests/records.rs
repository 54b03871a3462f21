//! Real records in: the messy-records corpus, built at test time from the shared real files
//! and the simulator, one test per case with its documented behaviour (docs/guide.md, "Input
//! files"). The glitches at the calibration node itself are in
//! `nodes/calibration/tests/records.rs`.

use crate::util::corrected_files;
use crate::util::flags;
use geomag::inputs::files::Strictness;
use geomag::inputs::spots;
use geomag::inputs::variometer;
use geomag::jobs::{self, CorrectFlags, RunFlags};
use geomag_calibration::simulate::Scenario;
use geomag_formats::csv::write_spots;
use geomag_formats::iaga2002::{self, IagaFile, IagaHeader, MISSING};
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_SECOND};
use geomag_messages::{AbsoluteSpot, VariometerSample};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn shared(path: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../../shared/data/{path}",
        env!("CARGO_MANIFEST_DIR")
    ))
}

fn shared_text(path: &str) -> String {
    std::fs::read_to_string(shared(path)).unwrap()
}

fn run_args(variometer: Vec<PathBuf>, absolutes: Vec<PathBuf>, out: &Path) -> RunFlags {
    let mut args: Vec<std::ffi::OsString> = vec!["--out".into(), out.into()];
    for v in variometer {
        args.extend(["--variometer".into(), v.into()]);
    }
    for a in absolutes {
        args.extend(["--absolutes".into(), a.into()]);
    }
    flags(args)
}

fn correct_args(variometer: Vec<PathBuf>, calibration: &Path, out: &Path) -> CorrectFlags {
    let mut args: Vec<std::ffi::OsString> = vec![
        "--calibration".into(),
        calibration.into(),
        "--out".into(),
        out.into(),
    ];
    for v in variometer {
        args.extend(["--variometer".into(), v.into()]);
    }
    flags(args)
}

/// A simulated record as an IAGA-2002 text (XYZF, station SIM).
fn iaga_text(samples: &[VariometerSample]) -> String {
    let header = IagaHeader {
        fields: iaga2002::MANDATORY_KEYS
            .iter()
            .map(|k| {
                let value = match *k {
                    "Format" => "IAGA-2002",
                    "IAGA Code" => "SIM",
                    "Reported" => "XYZF",
                    "Sensor Orientation" => "XYZ",
                    _ => "test",
                };
                (k.to_string(), value.to_string())
            })
            .collect(),
        comments: vec![],
        station: "SIM".to_string(),
        elements: ["X", "Y", "Z", "F"].map(String::from),
    };
    let times: Vec<i64> = samples.iter().map(|s| s.t_ns).collect();
    let values: Vec<[f64; 4]> = samples
        .iter()
        .map(|s| [s.uvw[0], s.uvw[1], s.uvw[2], s.f])
        .collect();
    iaga2002::write(&header, &times, &values, [MISSING; 4])
}

/// The simulated days written as daily files into `dir`, and the whole record as one file.
fn daily_files(scenario: &Scenario, dir: &Path) -> (Vec<PathBuf>, PathBuf) {
    // The record as a file writes it: two decimals.
    let samples: Vec<VariometerSample> = scenario.variometer_samples().collect();
    let times: Vec<i64> = samples.iter().map(|s| s.t_ns).collect();
    let days = dir.join("days");
    std::fs::create_dir_all(&days).unwrap();
    let mut files = Vec::new();
    for (start, range) in iaga2002::utc_days(&times) {
        let path = days.join(iaga2002::daily_file_name(
            "SIM",
            start,
            'v',
            NANOS_PER_SECOND,
        ));
        std::fs::write(&path, iaga_text(&samples[range])).unwrap();
        files.push(path);
    }
    let joined = dir.join("joined.sec");
    std::fs::write(&joined, iaga_text(&samples)).unwrap();
    (files, joined)
}

fn two_days(seed: u64) -> Scenario {
    let mut s = Scenario::paper_case(seed);
    s.duration_ns = 2 * NANOS_PER_DAY;
    s
}

fn load(inputs: &[PathBuf]) -> variometer::VariometerSeries {
    variometer::load_variometer(inputs, None, "variometer", Strictness::Tolerant).unwrap()
}

fn times_and_values(series: &variometer::VariometerSeries) -> Vec<(i64, [u64; 3])> {
    series
        .samples
        .iter()
        .map(|s| (s.t_ns, s.uvw.map(f64::to_bits)))
        .collect()
}

/// `DIR/cal.json`: the identity matrix with `offset` (nT), a calibration `correct` reads.
fn identity_calibration(dir: &Path, offset: [f64; 3]) -> PathBuf {
    let path = dir.join("cal.json");
    let json = serde_json::json!({
        "matrix": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "offset": offset,
    });
    std::fs::write(&path, json.to_string()).unwrap();
    path
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn daily_files_given_separately_as_a_directory_or_a_glob_are_one_record() {
    let scenario = two_days(91);
    let dir = tempfile::tempdir().unwrap();
    let (days, joined) = daily_files(&scenario, dir.path());
    assert_eq!(days.len(), 2);
    let whole = load(std::slice::from_ref(&joined));
    let glob = PathBuf::from(format!(
        "{}/sim2025*vsec.SEC",
        days[0].parent().unwrap().display()
    ));
    let glob_lower = PathBuf::from(format!("{}/*.sec", days[0].parent().unwrap().display()));
    for inputs in [
        days.clone(),
        vec![days[1].clone(), days[0].clone()],
        vec![days[0].parent().unwrap().to_path_buf()],
        vec![glob_lower],
    ] {
        let series = load(&inputs);
        assert_eq!(
            times_and_values(&series),
            times_and_values(&whole),
            "{inputs:?}"
        );
        assert!(series.warnings.is_empty(), "{:?}", series.warnings);
    }
    // Glob patterns are matched as written: the names are lower case.
    assert!(variometer::load_variometer(&[glob], None, "v", Strictness::Tolerant).is_err());

    // Overlapping files: the earlier wins, and the overlap is a warning.
    let series = load(&[joined.clone(), days[1].clone()]);
    assert_eq!(times_and_values(&series), times_and_values(&whole));
    assert_eq!(series.warnings.len(), 1, "{:?}", series.warnings);
    assert!(
        series.warnings[0].contains("overlaps"),
        "{:?}",
        series.warnings
    );

    // The calibration of the directory is the joined record's.
    let spots = dir.path().join("spots.csv");
    std::fs::write(&spots, write_spots(&scenario.spots())).unwrap();
    let out_joined = dir.path().join("out-joined");
    let out_dir = dir.path().join("out-dir");
    jobs::run_files(run_args(vec![joined], vec![spots.clone()], &out_joined))
        .await
        .unwrap();
    let outcome = jobs::run_files(run_args(
        vec![days[0].parent().unwrap().to_path_buf()],
        vec![dir.path().to_path_buf()],
        &out_dir,
    ))
    .await
    .unwrap();
    assert!(
        !outcome
            .warnings
            .iter()
            .any(|w| w.contains("dropped") || w.contains("overlaps")),
        "{:?}",
        outcome.warnings
    );
    assert_eq!(
        std::fs::read_to_string(out_joined.join("calibration.json")).unwrap(),
        std::fs::read_to_string(out_dir.join("calibration.json")).unwrap()
    );
}

#[test]
fn correct_on_four_daily_files_writes_four_daily_files() {
    let mut scenario = Scenario::paper_case(92);
    scenario.duration_ns = 4 * NANOS_PER_DAY;
    let dir = tempfile::tempdir().unwrap();
    let (days, joined) = daily_files(&scenario, dir.path());
    assert_eq!(days.len(), 4);
    let calibration = dir.path().join("calibration.json");
    std::fs::write(
        &calibration,
        r#"{"matrix": [[1.0, 0.002, 0.0], [-0.002, 1.0, 0.001], [0.0, 0.0, 0.999]], "offset": [3.0, -2.0, 1.0]}"#,
    )
    .unwrap();
    let corrected = |inputs: Vec<PathBuf>, name: &str| {
        let out = dir.path().join(name);
        jobs::correct_files(correct_args(inputs, &calibration, &out)).unwrap();
        corrected_files(&out)
    };
    let from_days = corrected(days.clone(), "from-days");
    let names: Vec<&str> = from_days.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "sim20250601psec.sec",
            "sim20250602psec.sec",
            "sim20250603psec.sec",
            "sim20250604psec.sec"
        ]
    );
    assert_eq!(from_days, corrected(vec![joined], "from-joined"));
    for (day, file) in days.iter().zip(&from_days) {
        assert_eq!(&corrected(vec![day.clone()], "one-day")[0], file);
        std::fs::remove_dir_all(dir.path().join("one-day")).unwrap();
    }
}

/// A line of a shared file's data section, and a builder of variants.
struct Fixture {
    lines: Vec<String>,
    data_start: usize,
}

impl Fixture {
    fn of(path: &str) -> Fixture {
        let text = shared_text(path);
        let lines: Vec<String> = text.lines().map(str::to_string).collect();
        let data_start = lines.iter().position(|l| l.starts_with("DATE")).unwrap() + 1;
        Fixture { lines, data_start }
    }
    fn text(&self) -> String {
        self.lines.join("\n") + "\n"
    }
    fn write(&self, dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }
}

fn load_file(path: &Path, strictness: Strictness) -> anyhow::Result<variometer::VariometerSeries> {
    variometer::load_variometer_file(path, None, "variometer", strictness)
}

#[test]
fn logger_glitches_in_a_real_file_are_dropped_counted_or_refused_with_strict() {
    let fixture = Fixture::of("usgs/BOU20200101vsec.sec");
    let dir = tempfile::tempdir().unwrap();
    let clean_path = fixture.write(dir.path(), "clean.sec", &fixture.text());
    let clean = load_file(&clean_path, Strictness::Strict).unwrap();
    let d = fixture.data_start;
    let line = |i: usize| fixture.lines[d + i].clone();
    let with = |edit: &dyn Fn(&mut Vec<String>)| {
        let mut lines = fixture.lines.clone();
        edit(&mut lines);
        lines.join("\n") + "\n"
    };
    // (case, text, samples dropped, the line a strict reading names)
    let cases: Vec<(&str, String, usize, usize)> = vec![
        (
            "duplicated time",
            with(&|l| l.insert(d + 11, line(10))),
            1,
            d + 12,
        ),
        (
            "a sample out of order",
            with(&|l| l.insert(d + 21, line(5))),
            1,
            d + 22,
        ),
        (
            "a 2 s step back",
            with(&|l| {
                let repeated = [line(28), line(29)];
                l.splice(d + 31..d + 31, repeated);
            }),
            2,
            d + 32,
        ),
    ];
    for (case, text, dropped, strict_line) in cases {
        let path = fixture.write(dir.path(), "glitch.sec", &text);
        let series = load_file(&path, Strictness::Tolerant).unwrap();
        assert_eq!(
            times_and_values(&series),
            times_and_values(&clean),
            "{case}: the first of each time kept"
        );
        assert_eq!(series.warnings.len(), 1, "{case}: {:?}", series.warnings);
        assert!(
            series.warnings[0].contains(&format!("{dropped} samples dropped")),
            "{case}: {:?}",
            series.warnings
        );
        let err = load_file(&path, Strictness::Strict)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("glitch.sec:{strict_line}: field DATE/TIME")),
            "{case}: {err}"
        );
        assert!(err.contains("does not increase"), "{case}: {err}");
    }

    // A 1 ms step: a sample like any other (the node's tolerance is the median step).
    let mut extra = line(40);
    extra.replace_range(20..23, "001");
    let text = with(&|l| l.insert(d + 41, extra.clone()));
    let series = load_file(
        &fixture.write(dir.path(), "ms.sec", &text),
        Strictness::Strict,
    )
    .unwrap();
    assert_eq!(series.samples.len(), clean.samples.len() + 1);

    // Spelling: CRLF, a byte-order mark, trailing spaces, lower-case keys and column header,
    // Latin-1 in a comment — the same samples; Latin-1 is a warning.
    let crlf = fixture.lines.join("\r\n") + "\r\n";
    let bom = format!("\u{feff}{}", fixture.text());
    let trailing = fixture
        .lines
        .iter()
        .map(|l| format!("{l}   "))
        .collect::<Vec<_>>()
        .join("\n");
    let lower = with(&|l| {
        for line in l.iter_mut().take(d) {
            if !line.starts_with(" #") {
                *line = line.to_lowercase();
            }
        }
    });
    for (case, text) in [
        ("crlf", crlf),
        ("bom", bom),
        ("trailing", trailing),
        ("lower", lower),
    ] {
        let path = fixture.write(dir.path(), "spelt.sec", &text);
        let series = load_file(&path, Strictness::Strict).unwrap();
        assert_eq!(
            times_and_values(&series),
            times_and_values(&clean),
            "{case}"
        );
        assert_eq!(series.station, "BOU", "{case}");
    }
    let mut latin = fixture.text().into_bytes();
    let comment = latin.windows(6).position(|w| w == b"DECBAS").unwrap();
    latin.splice(comment..comment, *b"Beobachter M\xFCller ");
    let path = dir.path().join("latin.sec");
    std::fs::write(&path, &latin).unwrap();
    let series = load_file(&path, Strictness::Tolerant).unwrap();
    assert_eq!(times_and_values(&series), times_and_values(&clean));
    assert!(
        series.warnings[0].contains("Latin-1"),
        "{:?}",
        series.warnings
    );

    // A truncated last line (a logger stopped mid-write): dropped with a warning.
    let mut cut = fixture.text();
    cut.truncate(cut.len() - 30);
    let path = fixture.write(dir.path(), "cut.sec", &cut);
    let series = load_file(&path, Strictness::Tolerant).unwrap();
    assert_eq!(series.samples.len(), clean.samples.len() - 1);
    assert!(
        series.warnings[0].contains("cut short"),
        "{:?}",
        series.warnings
    );
    assert!(load_file(&path, Strictness::Strict).is_err());

    // `correct --strict` refuses the duplicated time and writes nothing; without it, the same
    // corrected file as the clean record's, and the warning.
    let calibration = identity_calibration(dir.path(), [1.0, 2.0, 3.0]);
    let duplicated = fixture.write(
        dir.path(),
        "dup.sec",
        &with(&|l| l.insert(d + 11, line(10))),
    );
    let strict_out = dir.path().join("strict-out");
    let mut args = correct_args(vec![duplicated.clone()], &calibration, &strict_out);
    args.products.strict = true;
    assert!(jobs::correct_files(args).is_err());
    assert!(!strict_out.exists(), "nothing written");
    let outcome = jobs::correct_files(correct_args(
        vec![duplicated],
        &calibration,
        &dir.path().join("a"),
    ))
    .unwrap();
    assert_eq!(outcome.warnings.len(), 1);
    jobs::correct_files(correct_args(
        vec![clean_path],
        &calibration,
        &dir.path().join("b"),
    ))
    .unwrap();
    let file = "bou20200101psec.sec";
    assert_eq!(
        std::fs::read(dir.path().join("a/corrected").join(file)).unwrap(),
        std::fs::read(dir.path().join("b/corrected").join(file)).unwrap()
    );
}

/// Data lines of one day ending in a leap second, as a file of that day writes them.
fn leap_second_day(date: &str, doy: u32) -> String {
    let fixture = Fixture::of("usgs/BOU20200101vsec.sec");
    let mut lines: Vec<String> = fixture.lines[..fixture.data_start].to_vec();
    for (k, second) in ["23:59:57", "23:59:58", "23:59:59", "23:59:60"]
        .iter()
        .enumerate()
    {
        let values = &fixture.lines[fixture.data_start + k][30..];
        lines.push(format!("{date} {second}.000 {doy:03}   {values}"));
    }
    lines.join("\n") + "\n"
}

#[test]
fn leap_seconds_are_read_dropped_and_no_next_day_file_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = identity_calibration(dir.path(), [0.0; 3]);
    for (date, doy, name) in [
        ("2016-12-31", 366, "bou20161231psec.sec"),
        ("2005-12-31", 365, "bou20051231psec.sec"),
    ] {
        let input = dir.path().join(format!("{date}.sec"));
        std::fs::write(&input, leap_second_day(date, doy)).unwrap();
        let series = load_file(&input, Strictness::Strict).unwrap();
        assert_eq!(series.samples.len(), 3, "{date}: the leap second dropped");
        assert!(
            series.warnings.is_empty(),
            "{date}: a leap second is no fault"
        );
        let out = dir.path().join(format!("out-{date}"));
        jobs::correct_files(correct_args(vec![input], &calibration, &out)).unwrap();
        let files: Vec<String> = std::fs::read_dir(out.join("corrected"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(files, [name], "{date}: no file for the next day");
        let written = std::fs::read_to_string(out.join("corrected").join(name)).unwrap();
        let last = written.lines().last().unwrap();
        assert!(
            last.starts_with(&format!("{date} 23:59:59.000 {doy:03}")),
            "{last}"
        );
        // Read back: the file the program wrote is the whole day, the three samples in it.
        let back = IagaFile::parse(&written).unwrap();
        let times: Vec<i64> = series.samples.iter().map(|s| s.t_ns).collect();
        assert_eq!(back.times_ns.len(), 86_400);
        let rows = crate::util::rows_at(&back, &times);
        assert!(rows.iter().all(|r| r[0].is_finite()));
    }
    // `:60` elsewhere is an error naming the line.
    let bad = leap_second_day("2016-12-30", 365);
    let err = IagaFile::parse(&bad).unwrap_err();
    assert_eq!(err.field.as_deref(), Some("DATE/TIME"));
    assert!(err.message.contains("second out of range"), "{err}");
}

#[test]
fn the_fourth_element_is_read_by_its_letter() {
    let fixture = Fixture::of("usgs/BOU20200101vsec.sec");
    let dir = tempfile::tempdir().unwrap();
    let calibration = identity_calibration(dir.path(), [0.0; 3]);
    let source = IagaFile::parse(&fixture.text()).unwrap();
    for (letter, f_kept) in [("G", false), ("S", true), ("T", false)] {
        let text = fixture
            .lines
            .iter()
            .map(|l| {
                if l.starts_with("DATE") {
                    l.replace("BOUH ", "BOUX ")
                        .replace("BOUE ", "BOUY ")
                        .replace("BOUF ", &format!("BOU{letter} "))
                } else if l.starts_with(" Reported") {
                    l.replace("HEZF", &format!("XYZ{letter}"))
                } else {
                    l.clone()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        let input = fixture.write(dir.path(), &format!("bou20200101vsec-{letter}.sec"), &text);
        let series = load_file(&input, Strictness::Strict).unwrap();
        assert_eq!(series.samples[0].f.is_finite(), f_kept, "{letter}");
        let out = dir.path().join(format!("out-{letter}"));
        jobs::correct_files(correct_args(vec![input], &calibration, &out)).unwrap();
        let written = std::fs::read_to_string(out.join("corrected/bou20200101psec.sec")).unwrap();
        let corrected = IagaFile::parse(&written).unwrap();
        assert_eq!(corrected.header_value("Reported"), Some("XYZF"), "{letter}");
        assert_eq!(
            corrected.header_value("Sensor Orientation"),
            Some("HDZF"),
            "{letter}"
        );
        // The source's last sample, inside the whole day the corrected file has.
        let last = *source.times_ns.last().unwrap();
        let k = corrected.times_ns.binary_search(&last).unwrap();
        let row = written
            .lines()
            .filter(|l| l.starts_with("2020"))
            .nth(k)
            .unwrap();
        if f_kept {
            let f = source.values.last().unwrap()[3];
            assert_eq!(corrected.values[k][3], f, "{letter}: S is F");
        } else {
            assert!(
                row.ends_with("88888.00"),
                "{letter}: no F is written as not recorded: {row}"
            );
        }
    }
}

/// The Dourbes spots written as a spreadsheet would.
#[test]
fn spot_files_as_spreadsheets_write_them_read_as_the_clean_file() {
    let dir = tempfile::tempdir().unwrap();
    let clean_path = shared("magpy/dou-autodif-2020-08-01/spots-2020-08-01.csv");
    let clean = spots::load_spots(
        std::slice::from_ref(&clean_path),
        "DOU",
        "autodif",
        Strictness::Strict,
    )
    .unwrap()
    .spots;
    let text = std::fs::read_to_string(&clean_path).unwrap();
    let semicolon_comma: String = text
        .lines()
        .map(|l| {
            if l.starts_with('#') {
                l.to_string()
            } else {
                l.replace(',', ";").replace('.', ",")
            }
        })
        .collect::<Vec<_>>()
        .join("\r\n");
    let quoted: String = text
        .lines()
        .map(|l| {
            if l.starts_with('#') {
                l.to_string()
            } else {
                l.split(',')
                    .map(|f| format!("\"{f}\""))
                    .collect::<Vec<_>>()
                    .join(",")
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let bom = format!("\u{feff}{text}");
    let key = |spots: &[AbsoluteSpot]| -> Vec<(i64, [u64; 3])> {
        spots
            .iter()
            .map(|s| (s.t_ns, s.xyz.map(f64::to_bits)))
            .collect()
    };
    for (case, variant) in [
        ("semicolon", semicolon_comma),
        ("quoted", quoted),
        ("bom", bom),
    ] {
        let path = dir.path().join(format!("{case}.csv"));
        std::fs::write(&path, variant).unwrap();
        let loaded = spots::load_spots(&[path], "DOU", "autodif", Strictness::Strict).unwrap();
        assert_eq!(key(&loaded.spots), key(&clean), "{case}");
        assert!(loaded.warnings.is_empty(), "{case}: {:?}", loaded.warnings);
    }
    let mut latin = b"# observer: J. Dupr\xE9\n".to_vec();
    latin.extend_from_slice(text.as_bytes());
    let path = dir.path().join("latin.csv");
    std::fs::write(&path, latin).unwrap();
    let loaded = spots::load_spots(&[path], "DOU", "autodif", Strictness::Tolerant).unwrap();
    assert_eq!(key(&loaded.spots), key(&clean));
    assert!(
        loaded.warnings[0].contains("Latin-1"),
        "{:?}",
        loaded.warnings
    );

    // Fill values in any spot column: the spot was not measured, dropped with a warning.
    let header = text.lines().find(|l| !l.starts_with('#')).unwrap();
    let columns: Vec<&str> = header.split(',').collect();
    let rows: Vec<&str> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .skip(1)
        .collect();
    for (column, fill) in [("x", "99999"), ("y", "88888.00"), ("z", "99999.00")] {
        let at = columns
            .iter()
            .position(|c| c.eq_ignore_ascii_case(column))
            .unwrap();
        let mut edited: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
        let mut fields: Vec<&str> = rows[3].split(',').collect();
        fields[at] = fill;
        edited[3] = fields.join(",");
        let path = dir.path().join("fill.csv");
        std::fs::write(&path, format!("{header}\n{}\n", edited.join("\n"))).unwrap();
        let loaded = spots::load_spots(
            std::slice::from_ref(&path),
            "DOU",
            "autodif",
            Strictness::Tolerant,
        )
        .unwrap();
        assert_eq!(loaded.spots.len(), clean.len() - 1, "{column}");
        assert!(
            loaded.warnings[0].contains("fill value"),
            "{:?}",
            loaded.warnings
        );
        assert!(spots::load_spots(&[path], "DOU", "autodif", Strictness::Strict).is_err());
    }
}

/// D and I given in radians: every spot's |F| is right, so each is accepted, but the fit is
/// implausible: no full matrix, offsets only on the identity, and the refusal says why.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn d_and_i_in_radians_drive_the_fit_into_a_refusal_with_a_hint() {
    let scenario = two_days(93);
    let dir = tempfile::tempdir().unwrap();
    let samples: Vec<VariometerSample> = scenario.variometer_samples().collect();
    let variometer = dir.path().join("sim.sec");
    std::fs::write(&variometer, iaga_text(&samples)).unwrap();
    let mut rows = String::from("time,d,i,f\n");
    for spot in scenario.spots() {
        let [x, y, z] = spot.xyz;
        let h = x.hypot(y);
        let f = (h * h + z * z).sqrt();
        rows.push_str(&format!(
            "{},{},{},{f}\n",
            geomag_messages::time::Iso(spot.t_ns),
            y.atan2(x),
            z.atan2(h)
        ));
    }
    let spots = dir.path().join("radians.csv");
    std::fs::write(&spots, &rows).unwrap();
    let out = dir.path().join("out");
    let outcome = jobs::run_files(run_args(
        vec![variometer.clone()],
        vec![spots.clone()],
        &out,
    ))
    .await
    .unwrap();
    let json = read_json(&out.join("calibration.json"));
    assert_eq!(json["model"], "offsets-only");
    let refusal = json["refusal"].as_str().unwrap();
    assert!(refusal.contains("implausible"), "{refusal}");
    assert!(refusal.contains("D and I in degrees"), "{refusal}");
    assert!(
        outcome
            .warnings
            .iter()
            .any(|w| w.contains("no full matrix")),
        "{:?}",
        outcome.warnings
    );
    // Offsets only on the identity: each offset is the weighted mean of spot − variometer
    // over the spots used (equal weights), computed here from the spots as read and the
    // record's samples at their instants.
    let read = spots::load_spots(
        std::slice::from_ref(&spots),
        "SIM",
        "absolute",
        Strictness::Strict,
    )
    .unwrap()
    .spots;
    let baselines = std::fs::read_to_string(out.join("baselines.csv")).unwrap();
    let header: Vec<&str> = baselines.lines().next().unwrap().split(',').collect();
    let status = header.iter().position(|h| *h == "final_status").unwrap();
    let used: Vec<i64> = baselines
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(status) == Some("used"))
        .map(|l| geomag_messages::time::parse_iso(l.split(',').next().unwrap()).unwrap())
        .collect();
    assert!(used.len() > 40, "{}", used.len());
    let recorded = load(std::slice::from_ref(&variometer));
    for c in 0..3 {
        let mean = used
            .iter()
            .map(|t| {
                let spot = read.iter().find(|s| s.t_ns == *t).unwrap();
                // The record linearly interpolated at the spot's instant.
                let k = recorded.samples.partition_point(|s| s.t_ns <= *t) - 1;
                let (a, b) = (&recorded.samples[k], &recorded.samples[k + 1]);
                let w = (*t - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
                spot.xyz[c] - (a.uvw[c] + w * (b.uvw[c] - a.uvw[c]))
            })
            .sum::<f64>()
            / used.len() as f64;
        let offset = json["offset"][c].as_f64().unwrap();
        assert!(
            (offset - mean).abs() < 1e-6,
            "offset {c}: {offset} vs {mean}"
        );
        assert_eq!(json["matrix"][c][c], 1.0);
    }
    // The state estimate refuses it the same way, and applies no state track.
    let state_out = dir.path().join("state");
    let mut args = run_args(vec![variometer.clone()], vec![spots.clone()], &state_out);
    args.fit.estimator = geomag_messages::Estimator::State;
    let outcome = jobs::run_files(args).await.unwrap();
    let json = read_json(&state_out.join("calibration.json"));
    assert_eq!(
        (&json["estimator"], &json["model"]),
        (&"state".into(), &"offsets-only".into())
    );
    let refusal = json["refusal"].as_str().unwrap();
    assert!(refusal.contains("D and I in degrees"), "{refusal}");
    assert!(!state_out.join("states.csv").exists());
    assert!(
        outcome.warnings.iter().any(|w| w.contains("implausible")),
        "{:?}",
        outcome.warnings
    );
    // With --strict the warning is an error and nothing is written.
    let strict_out = dir.path().join("strict");
    let mut args = run_args(vec![variometer], vec![spots], &strict_out);
    args.products.strict = true;
    let err = jobs::run_files(args).await.err().unwrap().to_string();
    assert!(err.contains("--strict"), "{err}");
    assert!(!strict_out.exists());
}

/// A 5 000 nT logger hit at a spot instant and a 1 h hole in the record, through `run`: the
/// spot is uncovered for a spike, the hole is a `gap` alert, both in the outputs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_spike_and_a_clock_jump_reach_baselines_csv_and_the_report() {
    let scenario = two_days(94);
    let dir = tempfile::tempdir().unwrap();
    let mut samples: Vec<VariometerSample> = scenario.variometer_samples().collect();
    let spots = scenario.spots();
    let at = |t_ns: i64| ((t_ns - scenario.start_ns) / scenario.sample_interval_ns) as usize;
    samples[at(spots[30].t_ns)].uvw[1] += 5000.0;
    let hole_from = at(spots[60].t_ns) + 60;
    samples.drain(hole_from..hole_from + 3600);
    let variometer = dir.path().join("sim.sec");
    std::fs::write(&variometer, iaga_text(&samples)).unwrap();
    let spot_file = dir.path().join("spots.csv");
    std::fs::write(&spot_file, write_spots(&spots)).unwrap();
    let out = dir.path().join("out");
    let outcome = jobs::run_files(run_args(vec![variometer], vec![spot_file], &out))
        .await
        .unwrap();
    let baselines = std::fs::read_to_string(out.join("baselines.csv")).unwrap();
    let header: Vec<&str> = baselines.lines().next().unwrap().split(',').collect();
    let reason = header.iter().position(|h| *h == "reason").unwrap();
    let reasons: Vec<(String, String)> = baselines
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_string(), f[reason].to_string())
        })
        .filter(|(_, r)| !r.is_empty())
        .collect();
    let spike_time = geomag_messages::time::format_iso(spots[30].t_ns);
    assert!(
        reasons.contains(&(spike_time, "spike".to_string())),
        "{reasons:?}"
    );
    assert_eq!(
        reasons.iter().filter(|(_, r)| r == "gap").count(),
        2,
        "{reasons:?}"
    );
    let gaps: Vec<_> = outcome
        .alerts
        .iter()
        .filter(|a| a.kind == geomag_messages::AlertKind::Gap)
        .collect();
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    assert_eq!(gaps[0].size, 3600.0);
    let report = geomag::jobs::report::render(&outcome, None);
    assert!(report.contains("3 uncovered (1 spike, 2 gap)"), "{report}");
    assert!(report.contains("no complete sample from"), "{report}");
    assert_eq!(outcome.matrix.model, geomag_messages::Model::Full);
}
