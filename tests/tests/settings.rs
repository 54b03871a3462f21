//! `--settings FILE.toml`: the committed example loads, flags override it, bad files are refused
//! with their line.

use crate::util::geomag_binary;
use geomag::cli::{self, Cli, Command, ParseFailure};
use geomag_calibration::{RobustRule, Window};
use std::ffi::OsString;
use std::path::PathBuf;

fn example() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/settings.toml"
    ))
}

fn parse(args: &[&str]) -> Cli {
    let mut argv: Vec<OsString> = vec!["geomag".into()];
    argv.extend(args.iter().map(OsString::from));
    argv.push("--settings".into());
    argv.push(example().into());
    match cli::parse(argv) {
        Ok(cli) => cli,
        Err(ParseFailure::Clap(e)) => panic!("{args:?}: {e}"),
        Err(ParseFailure::Settings(e)) => panic!("{args:?}: {e:#}"),
    }
}

#[test]
fn the_example_settings_file_sets_every_node_and_flags_override_it() {
    let Command::Calibrate(calibrate) = parse(&["calibrate"]).command else {
        panic!("not calibrate")
    };
    assert_eq!(calibrate.stations, "DOU");
    assert_eq!(calibrate.status_every, "60s");
    let settings = calibrate.settings().unwrap();
    assert_eq!(settings.window, Window::Span(4 * 86_400_000_000_000));
    assert_eq!(settings.lateness_ns, 15 * 60_000_000_000);
    assert_eq!(settings.fit.robust(), RobustRule::Tukey);
    assert_eq!(settings.fit.excursion_nt(), 100.0);
    assert_eq!(settings.fit.max_excursion_uncertainty_nt(), 1.5);

    let Command::Calibrate(calibrate) = parse(&[
        "calibrate",
        "--window",
        "2d",
        "--robust=huber",
        "--min-spots",
        "30",
    ])
    .command
    else {
        panic!("not calibrate")
    };
    assert_eq!(calibrate.window, "2d");
    assert_eq!(calibrate.fit.robust, RobustRule::Huber);
    assert_eq!(calibrate.fit.min_spots, 30);
    assert_eq!(
        calibrate.stations, "DOU",
        "the file still sets what no flag gave"
    );

    let Command::Record(record) = parse(&["record", "--out", "x.mcap"]).command else {
        panic!("not record")
    };
    assert_eq!(record.keys, ["geomag/DOU/**"]);
    assert_eq!(record.split_duration.as_deref(), Some("1d"));
    let Command::Record(record) = parse(&[
        "record", "--out", "x.mcap", "--keys", "a/**", "--keys", "b/**",
    ])
    .command
    else {
        panic!("not record")
    };
    assert_eq!(
        record.keys,
        ["a/**", "b/**"],
        "flags replace the file's list"
    );

    let Command::Run(run) = parse(&[
        "run",
        "--variometer",
        "v.sec",
        "--absolutes",
        "s.csv",
        "--out",
        "o",
    ])
    .command
    else {
        panic!("not run")
    };
    assert_eq!(run.sensor, "LEMI025");
    assert_eq!(run.station.as_deref(), Some("DOU"));
    assert_eq!(run.station_flags.latitude.as_deref(), Some("50.098"));

    let Command::Variometer(variometer) = parse(&["variometer"]).command else {
        panic!("not variometer")
    };
    assert_eq!(
        (variometer.station.as_deref(), variometer.sensor.as_str()),
        (Some("DOU"), "LEMI025")
    );
    let Command::Absolute(absolute) = parse(&["absolute"]).command else {
        panic!("not absolute")
    };
    assert_eq!(absolute.station, "DOU");
    let Command::Replay(replay) = parse(&["replay", "s.mcap"]).command else {
        panic!("not replay")
    };
    assert_eq!(replay.rate, geomag::feeder::Pace::Max);
}

#[test]
fn a_bad_settings_file_is_refused_with_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "[calibrate]\nwindow = \"4d\"\nmin_spot = 3\n",
            "line 3, column 1: unknown field `min_spot`",
        ),
        ("[calibrate]\nmin_spots = \"many\"\n", "line 2"),
        ("[calibrat]\nwindow = \"4d\"\n", "line 1"),
        (
            "[calibrate]\nrobust = \"tukee\"\n",
            "[calibrate]: invalid value 'tukee' for '--robust <ROBUST>'",
        ),
    ];
    for (text, needle) in cases {
        let path = dir.path().join("site.toml");
        std::fs::write(&path, text).unwrap();
        let output = std::process::Command::new(geomag_binary())
            .args(["calibrate", "--settings"])
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{text}: {stderr}");
        assert!(
            stderr.contains(&path.display().to_string()) && stderr.contains(needle),
            "{text}: {stderr}"
        );
    }
}
