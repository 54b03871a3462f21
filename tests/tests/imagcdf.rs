//! ImagCDF: files `geomag convert` writes, read by the reference Python reader (`cdflib`,
//! installed by `.ci/run`): every time, value and global attribute as in the IAGA-2002 source;
//! and converted back, the same data lines.

use crate::util::geomag_binary;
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
    let output = Command::new(geomag_binary())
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
    // Global attributes from the header, per README's table.
    assert_eq!(global("FormatVersion"), "1.3");
    assert_eq!(global("IagaCode"), header("IAGA Code").to_uppercase());
    assert_eq!(global("ObservatoryName"), header("Station Name"));
    assert_eq!(global("Institution"), header("Source of Data"));
    assert_eq!(global("VectorSensOrient"), header("Sensor Orientation"));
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
    // The file's own date, whatever day it is converted on.
    let day = iaga.times_ns[0].div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY;
    assert_eq!(
        parse_iso(global("PublicationDate").as_str().unwrap()).unwrap(),
        day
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
    for (c, element) in iaga.elements.iter().enumerate() {
        let name = format!("GeomagneticField{}", element.to_uppercase());
        if !recorded.contains(element.to_uppercase().as_str()) {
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
            format!("Geomagnetic Field Element {}", element.to_uppercase())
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
    let output = Command::new(geomag_binary())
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
    let output = Command::new(geomag_binary())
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
    assert_eq!(read["globals"]["ElementsRecorded"][0], "XYZF");
    assert_eq!(read["globals"]["PublicationLevel"][0], "2", "provisional");
    let corrected = IagaFile::parse(
        &std::fs::read_to_string(out.join("corrected/wic20180829psec.sec")).unwrap(),
    )
    .unwrap();
    for (c, name) in ["X", "Y", "Z", "F"].iter().enumerate() {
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
