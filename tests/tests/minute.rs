//! One-minute values: `geomag minute` on real 1-s days, against the manual's filter table read
//! here on its own; `corrected-minute/` of `correct` against `geomag minute` on `corrected/`.

use geomag::jobs::{self, CorrectFlags};
use geomag_formats::iaga2002::IagaFile;
use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_MINUTE, NANOS_PER_SECOND};
use std::path::{Path, PathBuf};
use std::process::Output;

fn shared(path: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../../shared/data/{path}",
        env!("CARGO_MANIFEST_DIR")
    ))
}

/// The manual's table, read from the shared CSV: coefficient per offset −45 … +45 s.
fn table() -> Vec<(i64, f64)> {
    let text = std::fs::read_to_string(shared("intermagnet/gaussian-1min-from-1s.csv")).unwrap();
    let half: Vec<(i64, f64)> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("offset"))
        .map(|l| {
            let (k, c) = l.split_once(',').unwrap();
            (k.parse().unwrap(), c.parse().unwrap())
        })
        .collect();
    assert_eq!(half.len(), 46);
    let mut taps: Vec<(i64, f64)> = half.iter().map(|(k, c)| (-k, *c)).collect();
    taps.extend(half.iter().filter(|(k, _)| *k > 0).copied());
    taps
}

fn geomag(args: &[&std::ffi::OsStr]) -> Output {
    crate::util::geomag_command().args(args).output().unwrap()
}

fn minute_files(inputs: &[&Path], out: &Path) -> Vec<IagaFile> {
    let mut args = vec!["minute".as_ref()];
    args.extend(inputs.iter().map(|p| p.as_os_str()));
    args.extend(["--out".as_ref(), out.as_os_str()]);
    let output = geomag(&args);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let mut names: Vec<PathBuf> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    names.sort();
    names
        .iter()
        .map(|p| IagaFile::parse(&std::fs::read_to_string(p).unwrap()).unwrap())
        .collect()
}

/// A real 1-s day (Conrad Observatory, 86 400 rows) with gaps cut into it: a value is missing
/// exactly where less than 90 % of the table's weight is left, and every other equals the
/// table's weighted mean of the samples present, to the two decimals written.
#[test]
fn a_real_day_with_gaps_is_filtered_as_the_table_says() {
    let source = std::fs::read_to_string(shared("magpy/example5.sec")).unwrap();
    let day = IagaFile::parse(&source).unwrap();
    let t0 = day.times_ns[0];
    // Gaps: 10 s around 01:00:00 (-5 … +4 s), the 30 s before 02:00:00, 60 s from 03:00:20,
    // and Z alone for the 20 s from 04:10:00.
    let cut = |t: i64, c: usize| {
        let s = (t - t0) / NANOS_PER_SECOND;
        (3595..3605).contains(&s)
            || (7170..7200).contains(&s)
            || (10_820..10_880).contains(&s)
            || (c == 2 && (15_000..15_020).contains(&s))
    };
    let lines: Vec<String> = source
        .lines()
        .map(|l| {
            if !l.starts_with("2018-") {
                return l.to_string();
            }
            let t = geomag_messages::time::parse_iso(&l[..23]).unwrap();
            let mut line = l[..30].to_string();
            for c in 0..4 {
                let field = &l[30 + 10 * c..(40 + 10 * c).min(l.len())];
                if cut(t, c) {
                    line.push_str(&format!("{:>10}", "99999.00"));
                } else {
                    line.push_str(field);
                }
            }
            line
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("wic20180829vsec.sec");
    std::fs::write(&input, lines.join("\n") + "\n").unwrap();
    let cut_day = IagaFile::parse(&std::fs::read_to_string(&input).unwrap()).unwrap();
    let files = minute_files(&[&input], &dir.path().join("out"));
    assert_eq!(files.len(), 1);
    let minutes = &files[0];
    assert_eq!(minutes.times_ns.len(), 1440);
    assert_eq!(
        minutes.header_value("Data Interval Type"),
        Some("Filtered 1-minute (00:15-01:45)")
    );
    let taps = table();
    let total: f64 = taps.iter().map(|t| t.1).sum();
    for (m, (t, row)) in minutes.times_ns.iter().zip(&minutes.values).enumerate() {
        assert_eq!(*t, t0 + m as i64 * NANOS_PER_MINUTE);
        for c in 0..4 {
            let (mut sum, mut weight) = (0.0, 0.0);
            for (k, w) in &taps {
                let at = t + k * NANOS_PER_SECOND;
                if at < t0 || at >= t0 + NANOS_PER_DAY {
                    continue;
                }
                let v = cut_day.values[((at - t0) / NANOS_PER_SECOND) as usize][c];
                if v.is_finite() {
                    sum += w * v;
                    weight += w;
                }
            }
            if weight < 0.9 * total {
                assert!(row[c].is_nan(), "minute {m} column {c}: {}", row[c]);
            } else {
                let expected = sum / weight;
                assert!(
                    (row[c] - expected).abs() <= 0.005 + 1e-9,
                    "minute {m} column {c}: {} vs {expected}",
                    row[c]
                );
            }
        }
    }
    // The day alone: 00:00 lacks its taps before midnight (23:59 has all of its own). 01:00 lost
    // its ten central taps (25 % of the weight); Z at 04:10 lost its centre and the 19 s after
    // (40 %), X, Y and F there are whole.
    assert!(minutes.values[0].iter().all(|v| v.is_nan()), "00:00");
    assert!(minutes.values[1439].iter().all(|v| v.is_finite()), "23:59");
    assert!(minutes.values[60].iter().all(|v| v.is_nan()), "01:00");
    let z_cut = minutes.values[250];
    assert!(
        z_cut[2].is_nan() && [0, 1, 3].iter().all(|c| z_cut[*c].is_finite()),
        "04:10 {z_cut:?}"
    );
}

/// The manual's five- and ten-second columns, read from the shared CSV: coefficient per
/// offset (s), both signs.
fn scalar_table(column: usize) -> Vec<(i64, f64)> {
    let text =
        std::fs::read_to_string(shared("intermagnet/gaussian-1min-from-5s-10s.csv")).unwrap();
    let half: Vec<(i64, f64)> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("offset"))
        .filter_map(|l| {
            let fields: Vec<&str> = l.split(',').collect();
            let c = fields[column];
            (!c.is_empty()).then(|| (fields[0].parse().unwrap(), c.parse().unwrap()))
        })
        .collect();
    let mut taps: Vec<(i64, f64)> = half.iter().map(|(k, c)| (-k, *c)).collect();
    taps.extend(half.iter().filter(|(k, _)| *k > 0).copied());
    taps
}

/// The real 1-s day with F kept only where `keep(second of the day)`, 99999.00 elsewhere.
fn with_scalar_at(keep: impl Fn(i64) -> bool) -> String {
    let source = std::fs::read_to_string(shared("magpy/example5.sec")).unwrap();
    let lines: Vec<String> = source
        .lines()
        .map(|l| {
            if !l.starts_with("2018-") {
                return l.to_string();
            }
            let h: i64 = l[11..13].parse().unwrap();
            let m: i64 = l[14..16].parse().unwrap();
            let sec: i64 = l[17..19].parse().unwrap();
            if keep(h * 3600 + m * 60 + sec) {
                l.to_string()
            } else {
                format!("{}{:>10}", &l[..60], "99999.00")
            }
        })
        .collect();
    lines.join("\n") + "\n"
}

/// F every 5 s, 10 s and 60 s beside the 1-s vector: F minutes are the manual's five- and
/// ten-second columns applied here by hand (the 60-s scalar passed through), X, Y, Z the 1-s
/// table as before.
#[test]
fn a_scalar_every_5_10_or_60_s_gives_the_manuals_columns() {
    let full =
        IagaFile::parse(&std::fs::read_to_string(shared("magpy/example5.sec")).unwrap()).unwrap();
    let t0 = full.times_ns[0];
    let f_at = |t: i64| -> Option<f64> {
        let k = (t - t0) / NANOS_PER_SECOND;
        (t >= t0 && k < 86_400).then(|| full.values[k as usize][3])
    };
    for (step, taps) in [
        (5, scalar_table(1)),
        (10, scalar_table(2)),
        (60, vec![(0, 1.0)]),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("wic20180829vsec.sec");
        std::fs::write(&input, with_scalar_at(|s| s % step == 0)).unwrap();
        let files = minute_files(&[&input], &dir.path().join("out"));
        let minutes = &files[0];
        let total: f64 = taps.iter().map(|t| t.1).sum();
        let mut computed = 0;
        for (m, (t, row)) in minutes.times_ns.iter().zip(&minutes.values).enumerate() {
            let (mut sum, mut weight) = (0.0, 0.0);
            for (offset, w) in &taps {
                if let Some(f) = f_at(t + offset * NANOS_PER_SECOND).filter(|f| f.is_finite()) {
                    sum += w * f;
                    weight += w;
                }
            }
            if weight < 0.9 * total {
                assert!(row[3].is_nan(), "{step} s, minute {m}: {}", row[3]);
            } else {
                computed += 1;
                let expected = sum / weight;
                assert!(
                    (row[3] - expected).abs() <= 0.005 + 1e-9,
                    "{step} s, minute {m}: F {} vs {expected}",
                    row[3]
                );
            }
            // X, Y, Z keep the 1-s filter: finite from 00:01 on.
            assert!(m == 0 || row[..3].iter().all(|v| v.is_finite()), "{m}");
        }
        // The day's first minute lacks its taps before midnight (and with the ten-second
        // column, ±50 s wide, the last one its taps after); the others are all there.
        assert!(computed >= 1438, "{step} s: {computed} F minutes");
    }
}

/// A 5-s scalar whose samples are 2 s off the grid (mm:02, mm:07, …) is refused, naming the
/// file, the element, the sample and the grid; nothing is written.
#[test]
fn a_scalar_off_its_grid_is_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("wic20180829vsec.sec");
    std::fs::write(&input, with_scalar_at(|s| s % 5 == 2)).unwrap();
    let out = dir.path().join("out");
    let output = geomag(&[
        "minute".as_ref(),
        input.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("wic20180829vsec.sec: WIC element F: the sample at 2018-08-29T00:00:02Z is 2 s from the 5-s grid"),
        "{stderr}"
    );
    assert!(!out.exists() || std::fs::read_dir(&out).unwrap().count() == 0);
}

/// Two consecutive days given together are filtered across midnight: the second day's 00:00
/// then has all its taps.
#[test]
fn consecutive_days_are_filtered_across_midnight() {
    let source = std::fs::read_to_string(shared("magpy/example5.sec")).unwrap();
    let next: String = source
        .lines()
        .map(|l| {
            if l.starts_with("2018-08-29") {
                let doy: u32 = l[24..27].parse().unwrap();
                format!("2018-08-30{} {:03}{}", &l[10..23], doy + 1, &l[27..])
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("wic20180829vsec.sec");
    let second = dir.path().join("wic20180830vsec.sec");
    std::fs::write(&first, &source).unwrap();
    std::fs::write(&second, next + "\n").unwrap();
    let both = minute_files(&[&first, &second], &dir.path().join("both"));
    assert_eq!(both.len(), 2);
    assert!(
        both[1].values[0].iter().all(|v| v.is_finite()),
        "{:?}",
        both[1].values[0]
    );
    assert!(both[0].values[1439].iter().all(|v| v.is_finite()));
    let alone = minute_files(&[&second], &dir.path().join("alone"));
    assert!(alone[0].values[0].iter().all(|v| v.is_nan()));
    // The rest of the day does not depend on the neighbour (Debug text: NaN is not == NaN).
    let text = |v: &[[f64; 4]]| format!("{v:?}");
    assert!(
        text(&alone[0].values[1..]) == text(&both[1].values[1..]),
        "minutes after 00:00 changed with the day before"
    );
}

#[test]
fn a_one_minute_input_is_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let input = shared("usgs/bou20141101vmin.min");
    let output = geomag(&[
        "minute".as_ref(),
        input.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(
            "bou20141101vmin.min: a 1-minute record: `geomag minute` filters 1-second data"
        ),
        "{stderr}"
    );
    assert!(!out.exists() || std::fs::read_dir(&out).unwrap().count() == 0);
}

/// `correct` on a 1-s file writes `corrected-minute/`: the filter of its own `corrected/`.
#[test]
fn corrected_minute_is_the_filter_of_corrected() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = crate::util::small_calibration(dir.path());
    let out = dir.path().join("out");
    let flags: CorrectFlags = crate::util::flags([
        "--variometer",
        shared("magpy/example5.sec").to_str().unwrap(),
        "--calibration",
        calibration.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    jobs::correct_files(flags).unwrap();
    let corrected = out.join("corrected/wic20180829psec.sec");
    let from_correct =
        std::fs::read_to_string(out.join("corrected-minute/wic20180829pmin.min")).unwrap();
    let again = minute_files(&[&corrected], &dir.path().join("again"));
    let again_text = std::fs::read_to_string(dir.path().join("again/wic20180829pmin.min")).unwrap();
    assert_eq!(again.len(), 1);
    // The same header; the same minutes, to the rounding of the 1-s file (two decimals):
    // `corrected-minute/` filters the unrounded values.
    let header = |t: &str| -> Vec<String> {
        t.lines()
            .take_while(|l| !l.starts_with("DATE"))
            .map(str::to_string)
            .collect()
    };
    assert_eq!(header(&from_correct), header(&again_text));
    let data = |t: &str| -> Vec<String> {
        t.lines()
            .filter(|l| l.starts_with("2018"))
            .map(str::to_string)
            .collect()
    };
    let (a, b) = (data(&from_correct), data(&again_text));
    assert_eq!(a.len(), 1440);
    let parse = |l: &str| -> Vec<f64> {
        l[30..]
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect()
    };
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x[..30], y[..30]);
        for (u, v) in parse(x).iter().zip(parse(y)) {
            assert!((u - v).abs() <= 0.011, "{x}\n{y}");
        }
    }

    // G = ΔF of each second, filtered: close to ΔF of the filtered values (the field varies
    // little within a minute), and an input other than XYZF is refused for it.
    let g_out = dir.path().join("g");
    let output = geomag(&[
        "minute".as_ref(),
        corrected.as_os_str(),
        "--elements".as_ref(),
        "XYZG".as_ref(),
        "--out".as_ref(),
        g_out.as_os_str(),
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let with_g =
        IagaFile::parse(&std::fs::read_to_string(g_out.join("wic20180829pmin.min")).unwrap())
            .unwrap();
    assert_eq!(with_g.header.elements[3], "G");
    assert_eq!(with_g.header_value("Reported"), Some("XYZG"));
    let mut compared = 0;
    for (g, f) in with_g.values.iter().zip(&again[0].values) {
        if g[3].is_finite() {
            let delta_f = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt() - f[3];
            assert!((g[3] - delta_f).abs() < 0.02, "G {} vs ΔF {delta_f}", g[3]);
            compared += 1;
        }
    }
    assert!(compared > 1400, "{compared} minutes with G");
    let refused = geomag(&[
        "minute".as_ref(),
        shared("magpy/example5.sec").as_os_str(),
        "--elements".as_ref(),
        "XYZG".as_ref(),
        "--out".as_ref(),
        dir.path().join("refused").as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("--elements XYZG needs an XYZF record"),
        "{stderr}"
    );
}

/// `correct` on a 10 Hz record: `corrected/` holds its 1-s values from the anti-alias filter
/// (the 2 Hz and 3.3 Hz components gone, the slow field kept), `corrected-minute/` their
/// minutes.
#[test]
fn a_10_hz_record_gives_1_s_corrected_files_and_their_minutes() {
    use std::f64::consts::PI;
    let dir = tempfile::tempdir().unwrap();
    let t0 = geomag_messages::time::parse_iso("2020-01-01T00:00:00Z").unwrap();
    let slow = |s: f64| {
        [
            20_000.0 + 5.0 * (2.0 * PI * 0.01 * s).sin(),
            100.0 + 2.0 * (2.0 * PI * 0.005 * s).cos(),
            45_000.0 + 0.5 * s / 60.0,
        ]
    };
    let mut csv = String::from("time,u,v,w,f\n");
    for k in 0..30 * 60 * 10 {
        let s = k as f64 / 10.0;
        let [u, v, w] = slow(s);
        let u = u + 3.0 * (2.0 * PI * 2.0 * s).sin();
        let v = v + (2.0 * PI * 3.3 * s + 0.4).sin();
        csv.push_str(&format!(
            "{},{u:.4},{v:.4},{w:.4},49000.0\n",
            geomag_messages::time::format_iso(t0 + k * NANOS_PER_SECOND / 10)
        ));
    }
    let record = dir.path().join("fast.csv");
    std::fs::write(&record, csv).unwrap();
    let calibration = crate::util::small_calibration(dir.path());
    let out = dir.path().join("out");
    let flags: CorrectFlags = crate::util::flags([
        "--variometer",
        record.to_str().unwrap(),
        "--calibration",
        calibration.to_str().unwrap(),
        "--station",
        "TST",
        "--out",
        out.to_str().unwrap(),
    ]);
    jobs::correct_files(flags).unwrap();
    let corrected = crate::util::corrected_files(&out);
    assert_eq!(
        corrected.len(),
        1,
        "{:?}",
        corrected.iter().map(|c| &c.0).collect::<Vec<_>>()
    );
    let file = IagaFile::parse(std::str::from_utf8(&corrected[0].1).unwrap()).unwrap();
    assert!(
        file.header_value("Data Interval Type")
            .is_some_and(|v| v.starts_with("1-second")),
        "{:?}",
        file.header_value("Data Interval Type")
    );
    let m = [[1.0, 0.01, 0.0], [-0.01, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let offset = [10.0, -5.0, 2.0];
    let mut compared = 0;
    for (t, row) in file.times_ns.iter().zip(&file.values) {
        assert_eq!(t % NANOS_PER_SECOND, 0);
        let s = (t - t0) as f64 / 1e9;
        if !(8.0..=1790.0).contains(&s) {
            continue;
        }
        let v = slow(s);
        for c in 0..3 {
            let expected = m[c][0] * v[0] + m[c][1] * v[1] + m[c][2] * v[2] + offset[c];
            assert!(
                (row[c] - expected).abs() < 0.02,
                "{s} s, element {c}: {} vs {expected}",
                row[c]
            );
        }
        compared += 1;
    }
    assert!(compared > 1700, "{compared} seconds compared");
    let minutes: Vec<_> = std::fs::read_dir(out.join("corrected-minute"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(minutes.len(), 1);
    let minute = IagaFile::parse(&std::fs::read_to_string(&minutes[0]).unwrap()).unwrap();
    // The minutes from 00:01 to 00:28 have all their taps.
    let finite = minute
        .values
        .iter()
        .filter(|v| v[..3].iter().all(|x| x.is_finite()))
        .count();
    assert!(finite >= 28, "{finite} minutes");
}
