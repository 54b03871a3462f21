//! `geomag compare`: two publications of the field, A − B per day and month, and the
//! quasi-definitive verdict per month (exit status 3 when a month fails).

use geomag_formats::iaga2002::{self, IagaHeader, MISSING};
use geomag_messages::time::{parse_iso, NANOS_PER_DAY, NANOS_PER_MINUTE};
use std::path::Path;
use std::process::Output;

/// One-minute XYZF day files of station SIM from 2025-06-29 for four days, each value
/// `field(t) + offset(t)`, written into `dir`.
fn write_days(dir: &Path, offset: impl Fn(i64) -> [f64; 3]) {
    std::fs::create_dir_all(dir).unwrap();
    let header = IagaHeader {
        fields: iaga2002::MANDATORY_KEYS
            .iter()
            .map(|k| {
                let value = match *k {
                    "Format" => "IAGA-2002",
                    "IAGA Code" => "SIM",
                    "Reported" => "XYZF",
                    "Sensor Orientation" => "XYZ",
                    "Data Interval Type" => "Filtered 1-minute (00:15-01:45)",
                    "Data Type" => "provisional",
                    _ => "test",
                };
                (k.to_string(), value.to_string())
            })
            .collect(),
        comments: vec![],
        station: "SIM".to_string(),
        elements: ["X", "Y", "Z", "F"].map(String::from),
    };
    let first = parse_iso("2025-06-29T00:00:00Z").unwrap();
    for day in 0..4 {
        let start = first + day * NANOS_PER_DAY;
        let times: Vec<i64> = (0..1440).map(|k| start + k * NANOS_PER_MINUTE).collect();
        let values: Vec<[f64; 4]> = times
            .iter()
            .map(|t| {
                let phase = (*t - first) as f64 / NANOS_PER_DAY as f64 * std::f64::consts::TAU;
                let o = offset(*t);
                let [x, y, z] = [
                    20_000.0 + 20.0 * phase.sin() + o[0],
                    600.0 + 15.0 * phase.cos() + o[1],
                    44_000.0 - 10.0 * phase.sin() + o[2],
                ];
                [x, y, z, (x * x + y * y + z * z).sqrt()]
            })
            .collect();
        let name = format!("sim202506{:02}pmin.min", 29 + day);
        let name = if day >= 2 {
            format!("sim202507{:02}pmin.min", day - 1)
        } else {
            name
        };
        std::fs::write(
            dir.join(name),
            iaga2002::write(&header, &times, &values, [MISSING; 4]),
        )
        .unwrap();
    }
}

fn compare(a: &Path, b: &Path, out: &Path) -> Output {
    crate::util::geomag_command()
        .args([
            "compare".as_ref(),
            a.as_os_str(),
            b.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
        .output()
        .unwrap()
}

/// Rows of a stats CSV: (period, component, mean, n).
fn rows(path: &Path) -> Vec<(String, String, f64, usize)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("period,component,mean,sd,max_abs,n"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].to_string(),
                f[1].to_string(),
                f[2].parse().unwrap(),
                f[5].parse().unwrap(),
            )
        })
        .collect()
}

/// A known offset (2 nT in X through June, 6 nT in Y in July) is reported per day and month;
/// July fails the 5 nT criterion and the command exits with status 3. The same days as
/// ImagCDF compare equal to their IAGA-2002 source.
#[test]
fn compare_reports_a_known_offset_and_a_failing_month_exits_3() {
    let dir = tempfile::tempdir().unwrap();
    let july = parse_iso("2025-07-01T00:00:00Z").unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    write_days(&a, |t| {
        if t < july {
            [2.0, 0.0, 0.0]
        } else {
            [0.0, 6.0, 0.0]
        }
    });
    write_days(&b, |_| [0.0; 3]);

    let out = dir.path().join("ab");
    let output = compare(&a, &b, &out);
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(3), "{stdout}{stderr}");
    assert!(
        stdout.contains("2025-06: monthly mean of A - B X +2.000 Y +0.000 Z +0.000 nT: passes"),
        "{stdout}"
    );
    assert!(
        stdout.contains("2025-07: monthly mean of A - B X +0.000 Y +6.000 Z +0.000 nT: FAILS"),
        "{stdout}"
    );
    assert!(stderr.contains("1 of 2 months fail"), "{stderr}");
    let monthly = rows(&out.join("monthly.csv"));
    assert_eq!(monthly.len(), 6);
    for (period, component, mean, n) in &monthly {
        let expected = match (period.as_str(), component.as_str()) {
            ("2025-06", "X") => 2.0,
            ("2025-07", "Y") => 6.0,
            _ => 0.0,
        };
        // IAGA-2002 keeps 0.01 nT: the offset survives its rounding to within it.
        assert!(
            (mean - expected).abs() < 0.006,
            "{period} {component}: {mean}"
        );
        assert_eq!(*n, 2 * 1440);
    }
    let daily = rows(&out.join("daily.csv"));
    assert_eq!(daily.len(), 12);
    assert_eq!(daily[0].0, "2025-06-29");

    // The reference set as ImagCDF (one file per day) against its IAGA-2002 source.
    let cdf = dir.path().join("b-cdf");
    let mut files: Vec<_> = std::fs::read_dir(&b)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let convert = crate::util::geomag_command()
        .arg("convert")
        .args(&files)
        .args([
            "--to".as_ref(),
            "imagcdf".as_ref(),
            "--out".as_ref(),
            cdf.as_os_str(),
        ])
        .output()
        .unwrap();
    assert!(
        convert.status.success(),
        "{}",
        String::from_utf8_lossy(&convert.stderr)
    );
    let output = compare(&b, &cdf, &dir.path().join("b-cdf-out"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        stdout.contains(&format!("{} instants compared", 4 * 1440)),
        "{stdout}"
    );
    for (_, _, mean, _) in rows(&dir.path().join("b-cdf-out/monthly.csv")) {
        assert_eq!(mean, 0.0);
    }
}

/// Sets of different cadences, or a file that is not a publication of X, Y, Z: an error
/// naming them, exit status 1, nothing written.
#[test]
fn compare_refuses_what_it_cannot_compare() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    write_days(&a, |_| [0.0; 3]);
    let second = dir.path().join("sec.sec");
    let one_second = format!(
        "{}/../../shared/data/usgs/BOU20200101vsec.sec",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::copy(&one_second, &second).unwrap();
    let out = dir.path().join("out");
    let output = compare(&a, &second, &out);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("compare publications of one cadence")
            || stderr.contains("are not X, Y, Z or H, D, Z"),
        "{stderr}"
    );
    assert!(!out.join("daily.csv").exists());
}

/// `--uncertainty DIR`: A − B over A's per-minute σ. A is B plus ±1 nT alternating in X, ±2
/// nT in Y and 0.5 nT in Z; with σ = 0.5, 1 and 1 nT, the RMS ratios are 2, 2 and 0.5.
#[test]
fn compare_with_the_uncertainty_reports_the_differences_over_sigma() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let first = parse_iso("2025-06-29T00:00:00Z").unwrap();
    let sign = |t: i64| {
        if ((t - first) / NANOS_PER_MINUTE) % 2 == 0 {
            1.0
        } else {
            -1.0
        }
    };
    write_days(&a, |t| [sign(t), 2.0 * sign(t), 0.5]);
    write_days(&b, |_| [0.0; 3]);
    let sigma = dir.path().join("uncertainty");
    std::fs::create_dir_all(&sigma).unwrap();
    let mut text = "time,sigma_x,sigma_y,sigma_z\n".to_string();
    for k in 0..4 * 1440 {
        let t = first + k * NANOS_PER_MINUTE;
        text += &format!(
            "{},0.500,1.000,1.000\n",
            geomag_messages::time::format_iso(t)
        );
    }
    std::fs::write(sigma.join("sim.csv"), text).unwrap();
    let output = crate::util::geomag_command()
        .args([
            "compare".as_ref(),
            a.as_os_str(),
            b.as_os_str(),
            "--uncertainty".as_ref(),
            sigma.as_os_str(),
            "--out".as_ref(),
            dir.path().join("out").as_os_str(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}");
    assert!(
        stdout.contains(
            "RMS of (A - B)/sigma(A) X 2.000 Y 2.000 Z 0.500 over 5760, 5760, 5760 instants"
        ),
        "{stdout}"
    );
}
