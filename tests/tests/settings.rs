//! `--settings FILE.toml`: the committed example loads, flags override it, bad files are refused
//! with their line.

use clap::parser::ValueSource;
use clap::{ArgAction, CommandFactory};
use geomag::cli::{self, Cli, Command, ParseFailure};
use geomag::flag::{Period, Span};
use geomag::node::calibrate::{CalibrateConfig, FitFlags};
use geomag::node::support::follow::Followed;
use geomag_calibration::{CalibratorSettings, RobustRule, Window};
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
    assert_eq!(
        calibrate.status_every,
        Period(Some(std::time::Duration::from_secs(60)))
    );
    let settings = CalibrateConfig::try_from(&calibrate).unwrap().calibrator;
    assert_eq!(settings.window, Window::Span(4 * 86_400_000_000_000));
    assert_eq!(settings.lateness_ns, 15 * 60_000_000_000);
    assert_eq!(settings.fit.robust(), RobustRule::Tukey);
    assert_eq!(settings.fit.excursion_nt(), 100.0);
    assert_eq!(settings.fit.max_excursion_uncertainty_nt(), 1.5);
    assert_eq!(settings.monitor.jump_threshold_nt, 3.0);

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
    assert_eq!(calibrate.window, Window::Span(2 * 86_400_000_000_000));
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
    assert_eq!(
        record.split_duration.map(Span::ns),
        Some(86_400_000_000_000)
    );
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
    assert_eq!(run.products.station.as_deref(), Some("DOU"));
    assert_eq!(
        run.products.station_flags.latitude.as_deref(),
        Some("50.098")
    );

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
    assert_eq!(replay.rate, geomag::node::support::feeder::Pace::Max);
}

#[test]
fn a_bad_settings_file_is_refused_with_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "[calibrate]\nwindow = \"4d\"\nmin_spot = 3\n",
            "line 3, column 1: unknown field `min_spot`",
        ),
        (
            "[calibrate]\nmin_spots = \"many\"\n",
            "line 2, column 13: [calibrate] min_spots: invalid value 'many' for '--min-spots",
        ),
        (
            "[calibrat]\nwindow = \"4d\"\n",
            "line 1, column 2: unknown table `[calibrat]`",
        ),
        (
            "[calibrate]\nrobust = \"tukee\"\n",
            "line 2, column 10: [calibrate] robust: invalid value 'tukee' for '--robust <ROBUST>'",
        ),
        (
            "[calibrate]\nlateness = \"15 minutes\"\n",
            "[calibrate] lateness: invalid value '15 minutes' for '--lateness <DURATION>'",
        ),
    ];
    for (text, needle) in cases {
        let path = dir.path().join("site.toml");
        std::fs::write(&path, text).unwrap();
        let output = crate::util::geomag_command()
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

/// A value the flag's own parser accepts and that differs from its default.
fn sample_value(arg: &clap::Arg) -> String {
    const CANDIDATES: [&str; 23] = [
        "7",
        "2.5",
        "7s",
        "sim:3",
        "huber",
        "poly:2",
        "block",
        "csv",
        "2026-01-01T00:00:00Z",
        "a=b",
        "512MiB",
        "XYZG",
        "imagcdf",
        "x",
        "x=7s",
        "di",
        "x%Y%m%d",
        "3",
        "mqtts://x",
        "state",
        "full",
        "off",
        "relevel",
    ];
    let long = arg.get_long().unwrap();
    let default: Vec<String> = arg
        .get_default_values()
        .iter()
        .map(|v| v.to_string_lossy().into_owned())
        .collect();
    CANDIDATES
        .iter()
        .find(|value| {
            !default.iter().any(|d| d == *value)
                && clap::Command::new("probe")
                    .no_binary_name(true)
                    .arg(arg.clone().required(false))
                    .try_get_matches_from([format!("--{long}={value}")])
                    .is_ok()
        })
        .unwrap_or_else(|| panic!("no sample value for --{long}"))
        .to_string()
}

#[test]
fn every_long_flag_of_every_command_is_a_settings_key() {
    let dir = tempfile::tempdir().unwrap();
    let mut cli = Cli::command();
    cli.build();
    let mut keys_set = 0;
    for command in cli.get_subcommands().filter(|c| c.get_name() != "help") {
        let name = command.get_name();
        let mut toml = format!("[{name}]\n");
        let mut expected = Vec::new();
        let mut positionals: Vec<OsString> = Vec::new();
        for arg in command.get_arguments() {
            let Some(long) = arg.get_long() else {
                if arg.is_positional() {
                    positionals.push("x.mcap".into());
                }
                continue;
            };
            if ["settings", "help", "version"].contains(&long) {
                continue;
            }
            let key = long.replace('-', "_");
            match arg.get_action() {
                ArgAction::SetTrue => {
                    toml.push_str(&format!("{key} = true\n"));
                    expected.push((arg.get_id().to_string(), vec!["true".to_string()]));
                }
                ArgAction::Append => {
                    let value = sample_value(arg);
                    toml.push_str(&format!("{key} = [{value:?}]\n"));
                    expected.push((arg.get_id().to_string(), vec![value]));
                }
                _ => {
                    let value = sample_value(arg);
                    toml.push_str(&format!("{key} = {value:?}\n"));
                    expected.push((arg.get_id().to_string(), vec![value]));
                }
            }
            keys_set += 1;
        }
        let path = dir.path().join(format!("{name}.toml"));
        std::fs::write(&path, &toml).unwrap();
        let mut argv: Vec<OsString> = vec!["geomag".into(), name.into()];
        argv.extend(positionals);
        argv.extend(["--settings".into(), path.clone().into()]);
        // The typed parse takes the whole file (a value refused would fail here)...
        if let Err(e) = cli::parse(argv.clone()) {
            match e {
                ParseFailure::Clap(e) => panic!("[{name}]\n{toml}: {e}"),
                ParseFailure::Settings(e) => panic!("[{name}]\n{toml}: {e:#}"),
            }
        }
        // ...and every key reached its flag.
        let expanded =
            geomag::settings::expand(&Cli::command(), argv).unwrap_or_else(|_| panic!("{name}"));
        let matches = Cli::command().try_get_matches_from(expanded).unwrap();
        let (_, matches) = matches.subcommand().unwrap();
        for (id, values) in expected {
            assert_eq!(
                matches.value_source(&id),
                Some(ValueSource::CommandLine),
                "[{name}] {id} was not set from the file"
            );
            let got: Vec<String> = matches
                .get_raw(&id)
                .unwrap()
                .map(|v| v.to_string_lossy().into_owned())
                .collect();
            assert_eq!(got, values, "[{name}] {id}");
        }
    }
    assert!(keys_set > 100, "only {keys_set} flags walked");
}

#[test]
fn bus_flags_belong_to_the_commands_that_open_a_bus() {
    let cli = Cli::command();
    let bus = [
        "config",
        "mode",
        "connect",
        "listen",
        "no-multicast-scouting",
        "cfg",
        "cache",
        "heartbeat",
    ];
    for command in cli.get_subcommands() {
        let longs: Vec<&str> = command
            .get_arguments()
            .filter_map(|a| a.get_long())
            .collect();
        let opens_a_bus = [
            "variometer",
            "absolute",
            "calibrate",
            "event",
            "record",
            "replay",
            "router",
            "mqtt",
            "status",
        ]
        .contains(&command.get_name());
        for flag in bus {
            assert_eq!(
                longs.contains(&flag),
                opens_a_bus,
                "{} --{flag}",
                command.get_name()
            );
        }
    }
    let output = crate::util::geomag_command()
        .args(["export", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&output.stdout);
    assert!(help.contains("--format"), "{help}");
    for flag in [
        "--cache",
        "--heartbeat",
        "--listen",
        "--connect",
        "-l,",
        "-e,",
    ] {
        assert!(!help.contains(flag), "export --help lists {flag}:\n{help}");
    }
}

#[test]
fn bad_durations_and_sizes_are_refused_by_clap_with_the_flag() {
    for (args, flag) in [
        (
            vec!["record", "--out", "x", "--split-size", "12XB"],
            "--split-size <SIZE>",
        ),
        (
            vec!["record", "--out", "x", "--split-duration", "1 day"],
            "--split-duration <DURATION>",
        ),
        (
            vec!["calibrate", "--lateness", "15"],
            "--lateness <DURATION>",
        ),
        (
            vec!["calibrate", "--window", "forever"],
            "--window <DURATION|all>",
        ),
        (
            vec!["replay", "s.mcap", "--start", "yesterday"],
            "--start <ISO-8601>",
        ),
        (
            vec!["variometer", "--heartbeat", "soon"],
            "--heartbeat <DURATION|off>",
        ),
    ] {
        let mut argv = vec!["geomag"];
        argv.extend(&args);
        let err = match cli::parse(argv.iter().map(OsString::from).collect()) {
            Err(ParseFailure::Clap(e)) => e,
            Err(ParseFailure::Settings(e)) => panic!("{args:?}: {e:#}"),
            Ok(_) => panic!("{args:?} accepted"),
        };
        assert_eq!(
            err.kind(),
            clap::error::ErrorKind::ValueValidation,
            "{args:?}"
        );
        assert!(err.to_string().contains(flag), "{args:?}: {err}");
    }
}

#[test]
fn the_command_lines_defaults_are_the_cores() {
    let settings = CalibratorSettings::try_from(&FitFlags::default()).unwrap();
    assert_eq!(settings, CalibratorSettings::default());
    let Command::Calibrate(calibrate) = cli::parse(vec!["geomag".into(), "calibrate".into()])
        .unwrap_or_else(|_| panic!("calibrate"))
        .command
    else {
        panic!("not calibrate")
    };
    let config = CalibrateConfig::try_from(&calibrate).unwrap();
    assert_eq!(config.calibrator, CalibratorSettings::default());
}

// The expansion itself: where the file's flags go, what is refused and where.
fn os(list: &[&str]) -> Vec<OsString> {
    list.iter().map(OsString::from).collect()
}

fn expand_with(text: &str, args: &[&str]) -> Result<Vec<OsString>, String> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.toml");
    std::fs::write(&path, text).unwrap();
    let mut argv = os(args);
    argv.extend(os(&["--settings", path.to_str().unwrap()]));
    geomag::settings::expand(&Cli::command(), argv)
        .map(|mut a| {
            a.truncate(a.len() - 2);
            a
        })
        .map_err(|e| match e {
            ParseFailure::Clap(e) => e.to_string(),
            ParseFailure::Settings(e) => format!("{e:#}"),
        })
}

#[test]
fn file_flags_go_before_the_command_lines_own() {
    let text = "[calibrate]\nwindow = \"2d\"\nmin_spots = 12\nmax_condition = 500.5\n\n[record]\nkeys = [\"a/**\", \"b/**\"]\n";
    let out = expand_with(text, &["geomag", "calibrate", "--window", "1d"]).unwrap();
    assert_eq!(
        out,
        os(&[
            "geomag",
            "calibrate",
            "--max-condition=500.5",
            "--min-spots=12",
            "--window=2d",
            "--window",
            "1d"
        ])
    );
    let out = expand_with(text, &["geomag", "record", "--out", "x.mcap"]).unwrap();
    assert_eq!(
        out,
        os(&[
            "geomag",
            "record",
            "--keys=a/**",
            "--keys=b/**",
            "--out",
            "x.mcap"
        ])
    );
    let out = expand_with(text, &["geomag", "record", "--out", "x", "--keys", "c/**"]).unwrap();
    assert_eq!(
        out,
        os(&["geomag", "record", "--out", "x", "--keys", "c/**"])
    );
}

#[test]
fn a_required_flag_may_come_from_the_file() {
    let out = expand_with("[record]\nout = \"x.mcap\"\n", &["geomag", "record"]).unwrap();
    assert_eq!(out, os(&["geomag", "record", "--out=x.mcap"]));
}

#[test]
fn unknown_keys_and_refused_values_name_line_and_column() {
    let err = expand_with(
        "[calibrate]\nwindow = \"4d\"\nwindwo = \"1d\"\n",
        &["geomag", "calibrate"],
    )
    .unwrap_err();
    assert!(
        err.contains("s.toml: line 3, column 1: unknown field `windwo`"),
        "{err}"
    );
    let err = expand_with(
        "[calibrate]\nmin_spots = \"many\"\n",
        &["geomag", "calibrate"],
    )
    .unwrap_err();
    assert!(
        err.contains(
            "line 2, column 13: [calibrate] min_spots: invalid value 'many' for '--min-spots"
        ),
        "{err}"
    );
    let err = expand_with("[calibrate]\nstrict = true\n", &["geomag", "calibrate"]).unwrap_err();
    assert!(err.contains("unknown field `strict`"), "{err}");
    let err = expand_with("[run]\nstrict = \"yes\"\n", &["geomag", "calibrate"]).unwrap_err();
    assert!(
        err.contains("line 2, column 10: [run] strict: expected true or false"),
        "every table is checked, not only the command's: {err}"
    );
    let err =
        expand_with("[calibrate]\nwindow = [\"4d\"]\n", &["geomag", "calibrate"]).unwrap_err();
    assert!(err.contains("takes one value"), "{err}");
    let err = expand_with("[calibrat]\n", &["geomag", "calibrate"]).unwrap_err();
    assert!(
        err.contains("line 1, column 2: unknown table `[calibrat]`"),
        "{err}"
    );
    let err = expand_with("[calibrate\n", &["geomag", "calibrate"]).unwrap_err();
    assert!(err.contains("line 1"), "{err}");
}

/// The observatory's systemd units (deploy/observatory/) start commands that parse, with the
/// flags they name, and validate into node configurations.
#[test]
fn the_observatory_units_start_valid_commands() {
    let dir = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/observatory"
    ));
    // The site's data directories, here under a temporary root: a follower's directory must
    // exist (a mistyped path is an error, not a wait).
    let root = tempfile::tempdir().unwrap();
    for data in ["data/logger/variometer", "data/logger/autodif", "data/di"] {
        std::fs::create_dir_all(root.path().join(data)).unwrap();
    }
    let data = format!("{}/data/", root.path().display());
    let mut units = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        let station = text
            .lines()
            .find_map(|l| l.strip_prefix("Environment=STATION="))
            .unwrap_or("XXX");
        let exec = text
            .lines()
            .find_map(|l| l.strip_prefix("ExecStart=/usr/local/bin/geomag "))
            .unwrap_or_else(|| panic!("{}: no ExecStart of geomag", path.display()));
        let words: Vec<String> = exec
            .replace("${STATION}", station)
            .replace("/data/", &data)
            .split_whitespace()
            .map(|w| w.trim_matches('\'').to_string())
            .collect();
        let mut args = vec![OsString::from("geomag")];
        args.extend(words.iter().map(OsString::from));
        let cli = cli::parse(args).unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
        match cli.command {
            Command::Variometer(flags) => {
                let config = geomag::node::variometer::VariometerConfig::try_from(&flags);
                let config = config.unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                assert!(
                    matches!(config.follow, Some((Followed::Daily(..), _, Some(_)))),
                    "{}: the logger's directory of daily files, with a state",
                    path.display()
                );
            }
            Command::Absolute(flags) => {
                let config = geomag::node::absolute::AbsoluteConfig::try_from(&flags);
                let config = config.unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                assert!(
                    matches!(config.follow, Some((_, Some(_)))),
                    "{}: followed, with a state",
                    path.display()
                );
            }
            Command::Calibrate(flags) => {
                let config = CalibrateConfig::try_from(&flags).unwrap();
                assert_eq!(config.calibrator.lateness_of("di"), 7 * 86_400_000_000_000);
                assert!(config.state_dir.is_some());
            }
            Command::Mqtt(flags) => {
                // The password file and station header are the host's; the rest validates.
                assert!(
                    flags.broker.tls,
                    "{}: INTERMAGNET takes TLS only",
                    path.display()
                );
                assert!(flags.state.is_some());
                assert!(flags.seconds);
            }
            Command::Record(_) | Command::Router(_) => {}
            other => panic!("{}: unexpected command {other:?}", path.display()),
        }
        units += 1;
    }
    assert_eq!(units, 7);
}
