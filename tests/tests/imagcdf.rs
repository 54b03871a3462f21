//! ImagCDF: files `geomag convert` writes, read by the reference Python reader (`cdflib`,
//! installed by `.ci/run`): every time, value and global attribute as in the IAGA-2002 source;
//! and converted back, the same data lines.

use geomag_formats::iaga2002::IagaFile;
use geomag_messages::time::{parse_iso, NANOS_PER_DAY};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn shared(path: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../../shared/data/{path}",
        env!("CARGO_MANIFEST_DIR")
    ))
}

fn convert(input: &Path, to: &str, out: &Path) -> PathBuf {
    let output = crate::util::geomag_command()
        .args([
            "convert".as_ref(),
            input.as_os_str(),
            "--to".as_ref(),
            to.as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8(output.stdout).unwrap();
    PathBuf::from(stdout.trim().strip_prefix("Wrote ").unwrap())
}

/// The reference reader's version, installed here when missing (`.ci/run` installs it too).
const CDFLIB: &str = "cdflib==1.3.16";

/// Makes sure `python3` can import cdflib, installing it once when it cannot.
fn ensure_cdflib() {
    static READY: std::sync::OnceLock<()> = std::sync::OnceLock::new();
    READY.get_or_init(|| {
        let importable = |_: ()| {
            Command::new("python3")
                .args(["-c", "import cdflib"])
                .status()
                .is_ok_and(|s| s.success())
        };
        if !importable(()) {
            let status = Command::new("python3")
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--quiet",
                    "--disable-pip-version-check",
                    CDFLIB,
                ])
                .status()
                .expect("python3 runs");
            assert!(
                status.success() && importable(()),
                "cannot install {CDFLIB}"
            );
        }
    });
}

/// What cdflib reads of a file.
fn cdflib(path: &Path) -> Value {
    ensure_cdflib();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/check_imagcdf.py");
    let output = Command::new("python3")
        .args([script.as_ref(), path.as_os_str()])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "cdflib cannot read {} (the test tooling installs it: .ci/run): {}",
        path.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

fn check(source: &Path, expected_name: &str) {
    let dir = tempfile::tempdir().unwrap();
    let iaga = IagaFile::parse(&std::fs::read_to_string(source).unwrap()).unwrap();
    let cdf_path = convert(source, "imagcdf", &dir.path().join("cdf"));
    assert_eq!(cdf_path.file_name().unwrap(), expected_name);
    let read = cdflib(&cdf_path);
    let global = |name: &str| read["globals"][name][0].clone();
    let header = |key: &str| iaga.header_value(key).unwrap().to_string();
    // Global attributes from the header, per docs/guide.md's table ("ImagCDF").
    assert_eq!(global("FormatVersion"), "1.3");
    assert_eq!(global("IagaCode"), header("IAGA Code").to_uppercase());
    assert_eq!(global("ObservatoryName"), header("Station Name"));
    assert_eq!(global("Institution"), header("Source of Data"));
    // The vector's orientation code (a scalar letter after it is not the vector's).
    let orientation = header("Sensor Orientation");
    assert_eq!(
        global("VectorSensOrient"),
        orientation.trim_end_matches('F'),
        "{orientation}"
    );
    assert_eq!(global("PublicationLevel"), "1", "variation data");
    assert_eq!(global("DigitalSampling"), header("Digital Sampling"));
    assert_eq!(global("DataIntervalType"), header("Data Interval Type"));
    for (attribute, key) in [
        ("Latitude", "Geodetic Latitude"),
        ("Longitude", "Geodetic Longitude"),
        ("Elevation", "Elevation"),
    ] {
        assert_eq!(
            global(attribute).as_f64().unwrap(),
            header(key).parse::<f64>().unwrap(),
            "{attribute}"
        );
    }
    // The date of publication: SOURCE_DATE_EPOCH as the tests set it.
    let published: i64 = crate::util::SOURCE_DATE_EPOCH.parse().unwrap();
    assert_eq!(
        parse_iso(global("PublicationDate").as_str().unwrap()).unwrap(),
        published * 1_000_000_000
    );
    // Every time.
    let times: Vec<i64> = read["times"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| parse_iso(t.as_str().unwrap()).unwrap())
        .collect();
    assert_eq!(times, iaga.times_ns);
    // Every value, D in degrees; missing as the FILLVAL.
    let recorded = global("ElementsRecorded");
    let recorded = recorded.as_str().unwrap();
    for (c, element) in iaga.header.elements.iter().enumerate() {
        // The scalar magnetometer's F is S (an independent scalar), as the manual names it.
        let code = match element.to_uppercase().as_str() {
            "F" => "S".to_string(),
            other => other.to_string(),
        };
        let name = format!("GeomagneticField{code}");
        if !recorded.contains(code.as_str()) {
            assert!(
                read["variables"].get(&name).is_none(),
                "{name}: not recorded, no variable"
            );
            continue;
        }
        let values = read["variables"][&name].as_array().unwrap();
        assert_eq!(values.len(), iaga.times_ns.len(), "{name}");
        let scale = if element.eq_ignore_ascii_case("D") {
            1.0 / 60.0
        } else {
            1.0
        };
        for (k, v) in values.iter().enumerate() {
            let expected = iaga.values[k][c];
            let got = v.as_f64().unwrap();
            if expected.is_finite() {
                assert!(
                    (got - expected * scale).abs() < 1e-9,
                    "{name}[{k}]: {got} vs {expected}"
                );
            } else {
                assert_eq!(got, 99999.0, "{name}[{k}]");
            }
        }
        let attributes = &read["attributes"][&name];
        assert_eq!(attributes["FILLVAL"], 99999.0);
        assert_eq!(attributes["DEPEND_0"], "DataTimes");
        assert_eq!(
            attributes["FIELDNAM"],
            format!("Geomagnetic Field Element {code}")
        );
    }
    // And back: the same data lines.
    let back = convert(&cdf_path, "iaga2002", &dir.path().join("back"));
    let data = |text: &str| -> Vec<String> {
        text.lines()
            .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
            .map(|l| l.trim_end().to_string())
            .collect()
    };
    assert!(
        data(&std::fs::read_to_string(&back).unwrap())
            == data(&std::fs::read_to_string(source).unwrap()),
        "{}: the data lines differ after IAGA-2002 → ImagCDF → IAGA-2002",
        source.display()
    );
}

#[test]
fn a_1s_day_and_a_1min_day_read_back_by_cdflib_as_their_iaga2002_source() {
    check(&shared("magpy/example5.sec"), "wic_20180829_pt1s_1.cdf");
    check(
        &shared("usgs/bou20141101vmin.min"),
        "bou_20141101_pt1m_1.cdf",
    );
}

#[test]
fn a_file_that_is_not_a_cdf_is_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let output = crate::util::geomag_command()
        .args([
            "convert".as_ref(),
            shared("usgs/bou20141101vmin.min").as_os_str(),
            "--to".as_ref(),
            "iaga2002".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("bou20141101vmin.min") && stderr.contains("not a CDF version 3 file"),
        "{stderr}"
    );
    assert!(!out.exists() || std::fs::read_dir(&out).unwrap().count() == 0);
}

/// `correct --imagcdf` writes `imagcdf/` beside `corrected/`: the same field, unrounded.
#[test]
fn correct_writes_the_corrected_field_as_imagcdf_too() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = crate::util::small_calibration(dir.path());
    let out = dir.path().join("out");
    let output = crate::util::geomag_command()
        .args([
            "correct".as_ref(),
            "--variometer".as_ref(),
            shared("magpy/example5.sec").as_os_str(),
            "--calibration".as_ref(),
            calibration.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--imagcdf".as_ref(),
        ])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let read = cdflib(&out.join("imagcdf/wic_20180829_pt1s_2.cdf"));
    assert_eq!(read["globals"]["ElementsRecorded"][0], "XYZS");
    assert_eq!(read["globals"]["PublicationLevel"][0], "2", "provisional");
    let corrected = IagaFile::parse(
        &std::fs::read_to_string(out.join("corrected/wic20180829psec.sec")).unwrap(),
    )
    .unwrap();
    for (c, name) in ["X", "Y", "Z", "S"].iter().enumerate() {
        let values = read["variables"][format!("GeomagneticField{name}")]
            .as_array()
            .unwrap();
        assert_eq!(values.len(), corrected.times_ns.len());
        for (k, v) in values.iter().enumerate() {
            let expected = corrected.values[k][c];
            if expected.is_finite() {
                assert!(
                    (v.as_f64().unwrap() - expected).abs() <= 0.005 + 1e-6,
                    "{name}[{k}]"
                );
            }
        }
    }
}

/// Files the reference writer (cdflib) compresses with GZIP, per variable as the manual's
/// example is and as a whole file, convert to IAGA-2002 with every value.
#[test]
fn gzip_compressed_files_of_the_reference_writer_convert_to_iaga2002() {
    ensure_cdflib();
    let dir = tempfile::tempdir().unwrap();
    for mode in ["variables", "file"] {
        let cdf = dir.path().join(format!("tst-{mode}.cdf"));
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/make_imagcdf.py");
        let status = Command::new("python3")
            .args([script.as_ref(), cdf.as_os_str(), mode.as_ref()])
            .status()
            .unwrap();
        assert!(status.success(), "cdflib writes the {mode}-compressed file");
        let iaga = convert(&cdf, "iaga2002", &dir.path().join(mode));
        assert_eq!(
            iaga.file_name().unwrap(),
            "tst20200601dmin.min",
            "definitive, 1 min"
        );
        let file = IagaFile::parse(&std::fs::read_to_string(&iaga).unwrap()).unwrap();
        assert_eq!(file.times_ns.len(), 1440, "{mode}");
        for (k, row) in file.values.iter().enumerate() {
            let k = k as f64;
            assert_eq!(row[..3], [k / 2.0, -k, 40000.0 + k], "{mode} minute {k}");
            if (k as usize).is_multiple_of(100) {
                assert!(row[3].is_nan(), "{mode}: F missing at minute {k}");
            } else {
                assert_eq!(row[3], 48000.0 + k * 0.25, "{mode} minute {k}");
            }
        }
    }
}

/// Runs the binary under test and asserts it succeeded.
fn run_ok(args: &[&std::ffi::OsStr]) {
    let output = crate::util::geomag_command().args(args).output().unwrap();
    assert!(
        output.status.success(),
        "geomag {args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The numbers of a cdflib variable (fills as 99999.0).
fn numbers(read: &Value, name: &str) -> Vec<f64> {
    read["variables"][name]
        .as_array()
        .unwrap_or_else(|| panic!("no variable {name}"))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

fn instants(read: &Value, variable: &str) -> Vec<i64> {
    read["time_variables"][variable]
        .as_array()
        .unwrap_or_else(|| panic!("no time variable {variable}"))
        .iter()
        .map(|t| parse_iso(t.as_str().unwrap()).unwrap())
        .collect()
}

/// A real day (example5.sec, WIC 2018-08-29) as a variometer CSV with a 10-minute hole
/// (10:00:00–10:09:59), a sensor temperature every second and an electronics temperature
/// every minute: `correct --imagcdf` writes 86 400 records at a 1 s step with 600 fills in
/// every element, `XYZS`, `Temperature1` (sensor) and `Temperature2` (electronics, on its own
/// minutes); `corrected/`
/// has 86 400 data lines, 600 of them 99999.00; the one-minute ImagCDF equals the `.min`.
#[test]
fn a_day_with_a_gap_is_a_regular_day_in_imagcdf_and_iaga2002() {
    let dir = tempfile::tempdir().unwrap();
    let source =
        IagaFile::parse(&std::fs::read_to_string(shared("magpy/example5.sec")).unwrap()).unwrap();
    let day = source.times_ns[0].div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY;
    let hole = day + 36_000 * 1_000_000_000..day + 36_600 * 1_000_000_000;
    let temperature = |t: i64| 20.0 + ((t - day) / 1_000_000_000) as f64 / 86_400.0;
    let electronics = |t: i64| 30.0 + ((t - day) / 60_000_000_000) as f64 / 1_440.0;
    let on_minute = |t: i64| (t - day) % 60_000_000_000 == 0;
    let mut csv = String::from("time,u,v,w,f,temperature,temperature_electronics\n");
    for (t, row) in source.times_ns.iter().zip(&source.values) {
        if hole.contains(t) {
            continue;
        }
        // E H Z F: u north = H, v east = E, w = Z.
        let electronics = if on_minute(*t) {
            electronics(*t).to_string()
        } else {
            String::new()
        };
        csv.push_str(&format!(
            "{},{},{},{},{},{},{electronics}\n",
            geomag_messages::time::format_iso(*t),
            row[1],
            row[0],
            row[2],
            row[3],
            temperature(*t)
        ));
    }
    let input = dir.path().join("wic.csv");
    std::fs::write(&input, csv).unwrap();
    let calibration = crate::util::small_calibration(dir.path());
    let out = dir.path().join("out");
    run_ok(&[
        "correct".as_ref(),
        "--variometer".as_ref(),
        input.as_os_str(),
        "--station".as_ref(),
        "WIC".as_ref(),
        "--calibration".as_ref(),
        calibration.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--imagcdf".as_ref(),
    ]);
    // corrected/: the whole day, the hole as 99999.00.
    let text = std::fs::read_to_string(out.join("corrected/wic20180829psec.sec")).unwrap();
    let data: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
        .collect();
    assert_eq!(data.len(), 86_400);
    // The hole's 600 lines are all fill; the day's own missing values stay what they were.
    let all_fill = |l: &str| l.matches("99999.00").count() == 4;
    assert_eq!(data.iter().filter(|l| all_fill(l)).count(), 600);
    assert!(data[36_000..36_600].iter().all(|l| all_fill(l)));
    let source_fills = source
        .values
        .iter()
        .filter(|r| r.iter().any(|v| v.is_nan()))
        .count();
    assert_eq!(
        data.iter().filter(|l| l.contains("99999.00")).count(),
        600 + source_fills
    );
    assert!(
        data[36_000].starts_with("2018-08-29 10:00:00.000") && data[36_000].contains("99999.00")
    );
    assert!(!data[36_600].contains("99999.00"));
    let corrected = IagaFile::parse(&text).unwrap();
    assert_eq!(corrected.times_ns.len(), 86_400);
    // The 1-s ImagCDF: the regular day, read by cdflib.
    let read = cdflib(&out.join("imagcdf/wic_20180829_pt1s_2.cdf"));
    assert_eq!(read["globals"]["ElementsRecorded"][0], "XYZS");
    assert!(
        read["globals"].get("VectorSensOrient").is_none(),
        "a CSV's orientation is not known"
    );
    // The vector's times are GeomagneticVectorTimes: the electronics temperature has its own.
    let times = instants(&read, "GeomagneticVectorTimes");
    assert_eq!(times.len(), 86_400);
    assert!(times
        .iter()
        .enumerate()
        .all(|(k, t)| *t == day + k as i64 * 1_000_000_000));
    for (c, name) in ["X", "Y", "Z", "S"].iter().enumerate() {
        let values = numbers(&read, &format!("GeomagneticField{name}"));
        assert_eq!(values.len(), 86_400, "{name}");
        assert!(
            values[36_000..36_600].iter().all(|v| *v == 99999.0),
            "{name}"
        );
        for (k, v) in values.iter().enumerate() {
            let expected = corrected.values[k][c];
            if expected.is_finite() {
                assert!(
                    (v - expected).abs() <= 0.005 + 1e-6,
                    "{name}[{k}]: {v} vs {expected}"
                );
            } else {
                assert_eq!(*v, 99999.0, "{name}[{k}]");
            }
        }
    }
    let t1 = numbers(&read, "Temperature1");
    assert_eq!(t1.len(), 86_400);
    for (k, v) in t1.iter().enumerate() {
        let t = times[k];
        if hole.contains(&t) {
            assert_eq!(*v, 99999.0, "Temperature1[{k}]");
        } else {
            assert!((v - temperature(t)).abs() < 1e-9, "Temperature1[{k}]");
        }
    }
    let attributes = &read["attributes"]["Temperature1"];
    assert_eq!(attributes["UNITS"], "Celsius");
    assert_eq!(attributes["FIELDNAM"], "Temperature sensor");
    // The electronics temperature every minute: its own times, the minutes of the day.
    let t2 = numbers(&read, "Temperature2");
    let t2_times = instants(&read, "Temperature2Times");
    assert_eq!(t2.len(), 1_440);
    assert_eq!(t2_times.len(), 1_440);
    for (t, v) in t2_times.iter().zip(&t2) {
        assert!(on_minute(*t));
        if hole.contains(t) {
            assert_eq!(*v, 99999.0);
        } else {
            assert!((v - electronics(*t)).abs() < 1e-9, "Temperature2 at {t}");
        }
    }
    let attributes = &read["attributes"]["Temperature2"];
    assert_eq!(attributes["UNITS"], "Celsius");
    assert_eq!(attributes["FIELDNAM"], "Temperature electronics");
    // The one-minute ImagCDF beside it: the `.min` of corrected-minute/ within 0.01 nT.
    let minute = IagaFile::parse(
        &std::fs::read_to_string(out.join("corrected-minute/wic20180829pmin.min")).unwrap(),
    )
    .unwrap();
    let read = cdflib(&out.join("imagcdf/wic_20180829_pt1m_2.cdf"));
    assert_eq!(instants(&read, "DataTimes"), minute.times_ns);
    assert_eq!(minute.times_ns.len(), 1440);
    for (c, name) in ["X", "Y", "Z", "S"].iter().enumerate() {
        let values = numbers(&read, &format!("GeomagneticField{name}"));
        for (k, v) in values.iter().enumerate() {
            let expected = minute.values[k][c];
            if expected.is_finite() {
                assert!(
                    (v - expected).abs() <= 0.01,
                    "{name} minute {k}: {v} vs {expected}"
                );
            } else {
                assert_eq!(*v, 99999.0, "{name} minute {k}");
            }
        }
    }
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/fixtures/magpy/{name}",
        env!("CARGO_MANIFEST_DIR")
    ))
}

/// MagPy's ImagCDF of our corrected day (`GeomagneticTimes`, `XYZS`, written by
/// tests/fixtures/magpy/make_fixtures.py) and of the same day with a 5-s scalar
/// (`GeomagneticScalarTimes`): `geomag convert` reads both to our corrected day's values, the
/// 5-s scalar on its own seconds and 99999.00 between.
#[test]
fn magpy_files_convert_to_the_corrected_day_they_were_made_of() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = crate::util::small_calibration(dir.path());
    let out = dir.path().join("out");
    run_ok(&[
        "correct".as_ref(),
        "--variometer".as_ref(),
        shared("magpy/example5.sec").as_os_str(),
        "--calibration".as_ref(),
        calibration.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    let ours = IagaFile::parse(
        &std::fs::read_to_string(out.join("corrected/wic20180829psec.sec")).unwrap(),
    )
    .unwrap();
    for (name, scalar_step) in [
        ("wic_20180829_pt1s_2.cdf", 1),
        ("wic_20180829_pt1s_2_scalar5s.cdf", 5),
    ] {
        let cdf = geomag_formats::imagcdf::read(&std::fs::read(fixture(name)).unwrap()).unwrap();
        let s = cdf.elements.iter().find(|e| e.code == "S").expect("S");
        // MagPy keeps the scalar's own times where it has a value.
        let on_its_seconds = ours
            .values
            .iter()
            .step_by(scalar_step)
            .filter(|r| r[3].is_finite())
            .count();
        let expected = if scalar_step == 1 {
            86_400
        } else {
            on_its_seconds
        };
        assert_eq!(cdf.times_of(s).len(), expected, "{name}");
        assert_eq!(s.times_ns.is_some(), scalar_step > 1, "{name}");
        let back = convert(&fixture(name), "iaga2002", &dir.path().join(name));
        let file = IagaFile::parse(&std::fs::read_to_string(&back).unwrap()).unwrap();
        assert_eq!(file.times_ns, ours.times_ns, "{name}");
        // The date MagPy wrote (a TT2000 in a CDF_INT8): our day's own, which the fixtures'
        // script set with SOURCE_DATE_EPOCH as the tests do.
        let published: i64 = crate::util::SOURCE_DATE_EPOCH.parse().unwrap();
        let date = geomag_messages::time::format_iso(published * 1_000_000_000);
        assert_eq!(
            file.header_value("Publication Date"),
            Some(&date[..10]),
            "{name}"
        );
        for (k, (row, expected)) in file.values.iter().zip(&ours.values).enumerate() {
            let same = |a: f64, b: f64| (a - b).abs() < 1e-6 || (a.is_nan() && b.is_nan());
            for c in 0..3 {
                assert!(same(row[c], expected[c]), "{name} [{k}][{c}]");
            }
            if k % scalar_step == 0 {
                assert!(same(row[3], expected[3]), "{name} F[{k}]");
            } else {
                assert!(
                    row[3].is_nan(),
                    "{name} F[{k}]: between the scalar's seconds"
                );
            }
        }
    }
}

/// A file of the reference writer (cdflib) with the scalar and two thermometers at their own
/// rates (`GeomagneticScalarTimes`, `Temperature1Times` by DEPEND_0, `TemperatureTimes` by
/// name): every variable at its own times, and as IAGA-2002 the scalar on its own minutes.
#[test]
fn separate_scalar_and_temperature_times_of_the_reference_writer_read_right() {
    ensure_cdflib();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tst.cdf");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/make_imagcdf.py");
    let status = Command::new("python3")
        .args([script.as_ref(), path.as_os_str(), "separate".as_ref()])
        .status()
        .unwrap();
    assert!(status.success());
    let cdf = geomag_formats::imagcdf::read(&std::fs::read(&path).unwrap()).unwrap();
    let day = parse_iso("2020-06-01T00:00:00Z").unwrap();
    let minute = 60_000_000_000i64;
    assert_eq!(cdf.times_ns.len(), 1440);
    let s = cdf.elements.iter().find(|e| e.code == "S").unwrap();
    let own = s.times_ns.as_ref().expect("the scalar's own times");
    assert_eq!(own.len(), 288);
    for (k, (t, v)) in own.iter().zip(&s.values).enumerate() {
        assert_eq!(*t, day + 5 * k as i64 * minute);
        if k == 20 {
            assert!(v.is_nan());
        } else {
            assert_eq!(*v, 48000.0 + (5 * k) as f64 / 4.0);
        }
    }
    assert_eq!(cdf.temperatures.len(), 2);
    for (n, (t, location)) in cdf
        .temperatures
        .iter()
        .zip(["sensor", "electronics"])
        .enumerate()
    {
        assert_eq!(t.location, location);
        let times = t.times_ns.as_ref().expect("hourly times");
        assert_eq!(times.len(), 24);
        for (h, (time, v)) in times.iter().zip(&t.values).enumerate() {
            assert_eq!(*time, day + 60 * h as i64 * minute);
            let expected = if n == 0 {
                20.0 + h as f64 / 2.0
            } else {
                30.0 - h as f64
            };
            assert_eq!(*v, expected);
        }
    }
    let iaga = convert(&path, "iaga2002", &dir.path().join("iaga"));
    let file = IagaFile::parse(&std::fs::read_to_string(&iaga).unwrap()).unwrap();
    assert_eq!(file.header_value("Publication Date"), Some("2021-03-04"));
    assert_eq!(file.times_ns.len(), 1440);
    for (k, row) in file.values.iter().enumerate() {
        assert_eq!(row[..3], [k as f64 / 2.0, -(k as f64), 40000.0 + k as f64]);
        if k % 5 == 0 && k != 100 {
            assert_eq!(row[3], 48000.0 + k as f64 / 4.0, "F minute {k}");
        } else {
            assert!(row[3].is_nan(), "F minute {k}");
        }
    }
}

/// Truncated and bit-flipped copies of the files other writers make (MagPy's, compressed;
/// cdflib's per-variable and whole-file compressed and its separate-times layout): each is an
/// error or a read whose variables match their times, and converts or fails cleanly; never a
/// panic.
#[test]
fn truncated_and_bit_flipped_files_of_other_writers_never_panic() {
    ensure_cdflib();
    let dir = tempfile::tempdir().unwrap();
    let mut files = vec![std::fs::read(fixture("wic_20180829_pt1s_2_scalar5s.cdf")).unwrap()];
    for mode in ["variables", "file", "separate"] {
        let path = dir.path().join(format!("{mode}.cdf"));
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/make_imagcdf.py");
        let status = Command::new("python3")
            .args([script.as_ref(), path.as_os_str(), mode.as_ref()])
            .status()
            .unwrap();
        assert!(status.success());
        files.push(std::fs::read(path).unwrap());
    }
    let mut outcomes = [0usize; 2];
    for bytes in &files {
        let mut check = |b: &[u8]| match geomag_formats::imagcdf::read(b) {
            Ok(cdf) => {
                outcomes[0] += 1;
                for e in &cdf.elements {
                    assert_eq!(e.values.len(), cdf.times_of(e).len());
                }
                let _ = geomag::outputs::imagcdf::to_iaga2002(&cdf, false, None);
            }
            Err(e) => {
                outcomes[1] += 1;
                assert!(!e.message.is_empty());
            }
        };
        let step = (bytes.len() / 400).max(1);
        for end in (0..bytes.len()).step_by(step) {
            check(&bytes[..end]);
        }
        // Every byte of the headers and attributes, then a sample of the values.
        let flips = (0..bytes.len().min(4096)).chain((4096..bytes.len()).step_by(step));
        for at in flips {
            let mut flipped = bytes.clone();
            flipped[at] ^= 1 << (at % 8);
            check(&flipped);
        }
    }
    assert!(outcomes[0] > 0 && outcomes[1] > 0, "{outcomes:?}");
}

/// `--partial-days`: a 15-minute record (BOU, 2020-01-01 00:00:00–00:15:00) converts to the
/// covered span only, named as the manuals name part-day files, with IAGA-2002's `Start Time`
/// and `Duration-in-seconds` comments; without it, the whole day.
#[test]
fn partial_days_write_the_covered_span_named_as_a_fragment() {
    let dir = tempfile::tempdir().unwrap();
    let source = shared("usgs/BOU20200101vsec.sec");
    let iaga = IagaFile::parse(&std::fs::read_to_string(&source).unwrap()).unwrap();
    let run = |input: &Path, args: &[&str], out: &Path| -> Vec<PathBuf> {
        let output = crate::util::geomag_command()
            .arg("convert")
            .arg(input)
            .args(args)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        String::from_utf8(output.stdout)
            .unwrap()
            .lines()
            .filter_map(|l| l.strip_prefix("Wrote "))
            .map(PathBuf::from)
            .collect()
    };
    let cdf = run(
        &source,
        &["--to", "imagcdf", "--partial-days"],
        &dir.path().join("part"),
    );
    assert_eq!(cdf.len(), 1);
    assert_eq!(
        cdf[0].file_name().unwrap(),
        "bou_20200101_000000_pt1s_1.cdf"
    );
    let read = cdflib(&cdf[0]);
    assert_eq!(instants(&read, "DataTimes"), iaga.times_ns);
    let back = run(
        &cdf[0],
        &["--to", "iaga2002", "--partial-days"],
        &dir.path().join("part-back"),
    );
    assert_eq!(back[0].file_name().unwrap(), "bou20200101000000vsec.sec");
    let text = std::fs::read_to_string(&back[0]).unwrap();
    let file = IagaFile::parse(&text).unwrap();
    assert_eq!(file.times_ns, iaga.times_ns);
    let seconds = iaga.times_ns.len();
    assert!(file
        .header
        .comments
        .iter()
        .any(|c| c == "Start Time 00:00:00"));
    assert!(file
        .header
        .comments
        .iter()
        .any(|c| *c == format!("Duration-in-seconds {seconds}")));
    // Without the flag: the whole day.
    let whole = run(&source, &["--to", "imagcdf"], &dir.path().join("whole"));
    assert_eq!(whole[0].file_name().unwrap(), "bou_20200101_pt1s_1.cdf");
    let read = cdflib(&whole[0]);
    assert_eq!(instants(&read, "DataTimes").len(), 86_400);
}

/// `--publication-level 3 --standard-level full` on `correct`: the IAGA-2002 files say
/// quasi-definitive (letter q), the ImagCDF files carry level 3 in their attribute and name;
/// the one-minute file claims `INTERMAGNET_1-Minute_QD`, the 1-s one no standard (none covers
/// 1-s quasi-definitive data); cdflib reads both. `convert` and `minute` keep the input's level
/// unless asked; a partial claim needs its text.
#[test]
fn publication_levels_and_claims_label_every_file() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = crate::util::small_calibration(dir.path());
    let out = dir.path().join("qd");
    run_ok(&[
        "correct".as_ref(),
        "--variometer".as_ref(),
        shared("magpy/example5.sec").as_os_str(),
        "--calibration".as_ref(),
        calibration.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--imagcdf".as_ref(),
        "--publication-level".as_ref(),
        "3".as_ref(),
        "--standard-level".as_ref(),
        "full".as_ref(),
    ]);
    for path in [
        "corrected/wic20180829qsec.sec",
        "corrected-minute/wic20180829qmin.min",
    ] {
        let file = IagaFile::parse(&std::fs::read_to_string(out.join(path)).unwrap()).unwrap();
        assert_eq!(
            file.header_value("Data Type").map(str::trim),
            Some("quasi-definitive"),
            "{path}"
        );
    }
    let minute = cdflib(&out.join("imagcdf/wic_20180829_pt1m_3.cdf"));
    let global = |read: &Value, name: &str| read["globals"][name][0].clone();
    assert_eq!(global(&minute, "PublicationLevel"), "3");
    assert_eq!(global(&minute, "StandardLevel"), "Full");
    assert_eq!(global(&minute, "StandardName"), "INTERMAGNET_1-Minute_QD");
    assert_eq!(numbers(&minute, "GeomagneticFieldX").len(), 1440);
    let second = cdflib(&out.join("imagcdf/wic_20180829_pt1s_3.cdf"));
    assert_eq!(global(&second, "PublicationLevel"), "3");
    assert_eq!(global(&second, "StandardLevel"), "None");
    assert!(second["globals"].get("StandardName").is_none());

    // convert keeps the level it reads, or writes the one asked for.
    let kept = convert(
        &out.join("imagcdf/wic_20180829_pt1m_3.cdf"),
        "iaga2002",
        &dir.path().join("kept"),
    );
    assert_eq!(kept.file_name().unwrap(), "wic20180829qmin.min");
    let definitive = dir.path().join("definitive");
    run_ok(&[
        "convert".as_ref(),
        out.join("corrected-minute/wic20180829qmin.min").as_os_str(),
        "--to".as_ref(),
        "imagcdf".as_ref(),
        "--out".as_ref(),
        definitive.as_os_str(),
        "--publication-level".as_ref(),
        "4".as_ref(),
        "--standard-level".as_ref(),
        "partial".as_ref(),
        "--partial-standard".as_ref(),
        "IMOM-11,IMOM-12".as_ref(),
    ]);
    let read = cdflib(&definitive.join("wic_20180829_pt1m_4.cdf"));
    assert_eq!(global(&read, "StandardName"), "INTERMAGNET_1-Minute");
    assert_eq!(global(&read, "PartialStandDesc"), "IMOM-11,IMOM-12");

    // minute: the 1-s input's level (q) unless asked.
    let minutes = dir.path().join("minutes");
    run_ok(&[
        "minute".as_ref(),
        out.join("corrected/wic20180829qsec.sec").as_os_str(),
        "--out".as_ref(),
        minutes.as_os_str(),
    ]);
    assert!(minutes.join("wic20180829qmin.min").exists());

    let refused = crate::util::geomag_command()
        .args([
            "convert".as_ref(),
            out.join("corrected/wic20180829qsec.sec").as_os_str(),
            "--to".as_ref(),
            "imagcdf".as_ref(),
            "--out".as_ref(),
            dir.path().join("refused").as_os_str(),
            "--standard-level".as_ref(),
            "partial".as_ref(),
        ])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--partial-standard"));
    assert!(!dir.path().join("refused").exists());
}
