//! Following a logger: `geomag variometer --follow` on daily IAGA-2002 files as a logger writes
//! them, across midnight, a SIGKILL and a restart, a half-written line and a rewritten file.

use crate::util::{bounded, endpoint, listening, probe, until_file, Process};
use geomag_formats::iaga2002::{self, IagaHeader, MISSING};
use geomag_messages::time::{parse_iso, NANOS_PER_SECOND};
use geomag_messages::{codec, VariometerBatch};
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

/// A day's file as a logger writes it.
struct Day {
    /// The header, through the column line.
    header: String,
    /// One line per second.
    lines: Vec<String>,
    /// Each line's instant and X, Y, Z.
    expected: Vec<(i64, [f64; 3])>,
}

/// A day's file of `seconds` lines from `start`.
fn day(start: &str, seconds: i64) -> Day {
    let t0 = parse_iso(start).unwrap();
    let header = IagaHeader {
        fields: iaga2002::MANDATORY_KEYS
            .iter()
            .map(|k| {
                let value = match *k {
                    "Format" => "IAGA-2002",
                    "IAGA Code" => "LOG",
                    "Reported" => "XYZF",
                    _ => "test",
                };
                (k.to_string(), value.to_string())
            })
            .collect(),
        comments: vec![],
        station: "LOG".to_string(),
        elements: ["X", "Y", "Z", "F"].map(String::from),
    };
    let times: Vec<i64> = (0..seconds).map(|k| t0 + k * NANOS_PER_SECOND).collect();
    let values: Vec<[f64; 4]> = (0..seconds)
        .map(|k| {
            let k = k as f64;
            [
                20_100.0 + 0.01 * k,
                600.0 - 0.02 * k,
                44_300.0 + 0.03 * k,
                MISSING,
            ]
        })
        .collect();
    let text = iaga2002::write(&header, &times, &values, [MISSING; 4]);
    let mut lines: Vec<&str> = text.lines().collect();
    let first_data = lines.iter().position(|l| l.starts_with("20")).unwrap();
    let data: Vec<String> = lines
        .split_off(first_data)
        .iter()
        .map(|l| format!("{l}\n"))
        .collect();
    let header: String = lines.iter().map(|l| format!("{l}\n")).collect();
    let expected = times
        .iter()
        .zip(&values)
        .map(|(t, v)| (*t, [v[0], v[1], v[2]]))
        .collect();
    Day {
        header,
        lines: data,
        expected,
    }
}

/// Waits until a variometer follower's state file says the sample at `t_ns` is published.
async fn until_published(state: &Path, t_ns: i64) {
    let line = format!("last_published_ns {t_ns}");
    until_file(&format!("{line:?} in {}", state.display()), state, |text| {
        if text.contains(&line) {
            Ok(())
        } else {
            Err(format!("{text:?}"))
        }
    })
    .await;
}

fn append(path: &Path, text: &str) {
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .unwrap();
    file.write_all(text.as_bytes()).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_followed_logger_is_published_once_across_midnight_a_kill_and_a_rewrite() {
    let dir = tempfile::tempdir().unwrap();
    let logger = dir.path().join("logger");
    let state = dir.path().join("state");
    std::fs::create_dir(&logger).unwrap();
    let Day {
        header: header1,
        lines: lines1,
        expected: expected1,
    } = day("2026-06-30T23:59:00Z", 60);
    let Day {
        header: header2,
        lines: lines2,
        expected: expected2,
    } = day("2026-07-01T00:00:00Z", 60);
    let file1 = logger.join("log20260630vsec.sec");
    let file2 = logger.join("log20260701vsec.sec");
    append(&file1, &header1);

    let (session, port) = listening().await;
    let batches = probe(&session, &["geomag/LOG/variometer/*"]).await;
    let source = format!("iaga2002:{}", logger.display());
    let state_arg = state.to_str().unwrap().to_string();
    let follower = || {
        Process::geomag(
            "follower",
            "warn",
            &[
                "variometer",
                "--source",
                &source,
                "--follow",
                "--state",
                &state_arg,
                "--sensor",
                "L1",
                "-e",
                &endpoint(port),
                "--no-multicast-scouting",
            ],
        )
    };
    let mut follower_process = follower();
    let received = tokio::spawn(async move {
        let mut samples = Vec::new();
        let mut arrivals = Vec::new();
        bounded("every sample of both days", async {
            while samples.len() < 120 {
                let r = batches.recv().await.unwrap();
                let batch: VariometerBatch = codec::decode(&r.payload).unwrap();
                for s in batch.samples {
                    arrivals.push((s.t_ns, Instant::now()));
                    samples.push(s);
                }
                if samples
                    .last()
                    .is_some_and(|s| s.t_ns == parse_iso("2026-07-01T00:00:59Z").unwrap())
                {
                    break;
                }
            }
        })
        .await;
        (samples, arrivals)
    });
    // The logger writes a line every 20 ms; line 31 is written in two halves 0.5 s apart (a
    // deliberate pause: the follower sees the half line alone); the follower is killed once
    // its state says line 41 is published, and started again.
    let mut appended = Vec::new();
    for (k, line) in lines1.iter().enumerate() {
        if k == 30 {
            let (a, b) = line.split_at(30);
            append(&file1, a);
            tokio::time::sleep(Duration::from_millis(500)).await;
            append(&file1, b);
        } else {
            append(&file1, line);
        }
        appended.push(Instant::now());
        if k == 40 {
            until_published(&state.join("variometer.state"), expected1[40].0).await;
            follower_process.kill().await;
            follower_process = follower();
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Midnight: the next day's file; half-way, the logger rewrites it whole (a replaced file).
    append(&file2, &header2);
    for (k, line) in lines2.iter().enumerate() {
        append(&file2, line);
        appended.push(Instant::now());
        if k == 29 {
            // A deliberate pause before the rewrite: the follower reads the file it replaces.
            tokio::time::sleep(Duration::from_millis(500)).await;
            let rewritten = logger.join("rewrite.tmp");
            append(&rewritten, &header2);
            for l in &lines2[..=k] {
                append(&rewritten, l);
            }
            std::fs::rename(&rewritten, &file2).unwrap();
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (samples, arrivals) = received.await.unwrap();
    follower_process.stop().await;
    let expected: Vec<(i64, [f64; 3])> = expected1.into_iter().chain(expected2).collect();
    let got: Vec<i64> = samples.iter().map(|s| s.t_ns).collect();
    let want: Vec<i64> = expected.iter().map(|(t, _)| *t).collect();
    assert_eq!(got, want, "every sample once, in order");
    for (s, (_, v)) in samples.iter().zip(&expected) {
        for c in 0..3 {
            assert!((s.uvw[c] - v[c]).abs() < 1e-6, "{:?} vs {v:?}", s.uvw);
        }
    }
    // Append to publish, for the lines not held up by the kill or the halves.
    let mut latencies: Vec<Duration> = arrivals
        .iter()
        .zip(&appended)
        .map(|((_, at), written)| at.saturating_duration_since(*written))
        .collect();
    latencies.sort();
    eprintln!(
        "append-to-publish latency over {} lines: median {:?}, 90th percentile {:?}",
        latencies.len(),
        latencies[latencies.len() / 2],
        latencies[latencies.len() * 9 / 10]
    );
    let _ = session.close().await;
}

/// `absolute --follow` on a spot CSV an AutoDIF appends to (killed and restarted with its
/// state) and on a directory observers drop DI reading files into (one written in two goes):
/// every spot published once.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn followed_spots_and_readings_are_published_once() {
    use geomag_messages::AbsoluteSpot;
    let dir = tempfile::tempdir().unwrap();
    let (session, port) = listening().await;
    let spots = probe(&session, &["geomag/SIM/absolute/*"]).await;
    let received = tokio::spawn(async move {
        let mut got: Vec<(i64, String)> = Vec::new();
        bounded("12 spots", async {
            while got.len() < 12 {
                let r = spots.recv().await.unwrap();
                let spot: AbsoluteSpot = codec::decode(&r.payload).unwrap();
                got.push((spot.t_ns, spot.instrument));
            }
        })
        .await;
        // Anything more within a second is a duplicate.
        let extra = tokio::time::timeout(Duration::from_secs(1), spots.recv()).await;
        (got, extra.is_ok())
    });

    // The AutoDIF's CSV: 4 spots, a kill, 4 more (the last written in two halves).
    let csv = dir.path().join("autodif.csv");
    let state = dir.path().join("state");
    let csv_arg = format!("csv:{}", csv.display());
    let state_arg = state.to_str().unwrap().to_string();
    let follower = || {
        Process::geomag(
            "spot follower",
            "warn",
            &[
                "absolute",
                "--source",
                &csv_arg,
                "--follow",
                "--state",
                &state_arg,
                "-e",
                &endpoint(port),
                "--no-multicast-scouting",
            ],
        )
    };
    append(&csv, "time,x,y,z\n");
    let line = |k: i64| {
        format!(
            "2026-07-01T00:{:02}:13Z,20170.5,590.25,44390.{k}\n",
            30 * k / 60 + k
        )
    };
    let process = follower();
    for k in 0..4 {
        append(&csv, &line(k));
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    // Killed once its state holds the 4 spots.
    let state_file = state.join("absolute.state");
    until_file("4 spots in the follower's state", &state_file, |text| {
        let spots = text.lines().filter(|l| !l.starts_with('#')).count();
        if spots == 4 {
            Ok(())
        } else {
            Err(format!("{spots} spots"))
        }
    })
    .await;
    process.kill().await;
    let process = follower();
    for k in 4..8 {
        let l = line(k);
        if k == 7 {
            // A deliberate pause, longer than the follower's poll: it sees the half line alone.
            append(&csv, &l[..12]);
            tokio::time::sleep(Duration::from_millis(1500)).await;
            append(&csv, &l[12..]);
        } else {
            append(&csv, &l);
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }

    // Observers' DI readings: a USGS file of 4 readings, written in two goes.
    let readings = dir.path().join("readings");
    std::fs::create_dir(&readings).unwrap();
    let di_arg = format!("di:{}", readings.display());
    let di = Process::geomag(
        "reading follower",
        "warn",
        &[
            "absolute",
            "--source",
            &di_arg,
            "--follow",
            "-e",
            &endpoint(port),
            "--no-multicast-scouting",
        ],
    );
    let fixture = std::fs::read_to_string(format!(
        "{}/../../shared/data/usgs/residual/BOU20190702.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let file = readings.join("BOU20190702.json");
    append(&file, &fixture[..fixture.len() / 2]);
    // The rest once the follower has found the file unreadable as it stands.
    di.until_text("BOU20190702.json").await;
    append(&file, &fixture[fixture.len() / 2..]);

    let (got, duplicate) = received.await.unwrap();
    process.stop().await;
    di.stop().await;
    assert!(!duplicate, "a spot published twice");
    let autodif: Vec<i64> = got
        .iter()
        .filter(|(_, i)| i == "autodif")
        .map(|(t, _)| *t)
        .collect();
    let mut sorted = autodif.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), 8, "{autodif:?}");
    assert_eq!(got.iter().filter(|(_, i)| i == "di").count(), 4);
    let _ = session.close().await;
}

/// A variometer CSV followed as its logger writes it: a half line completed later, a kill and
/// a restart from the state; every sample once.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_followed_csv_is_published_once() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("vario.csv");
    let state = dir.path().join("state");
    let (session, port) = listening().await;
    let batches = probe(&session, &["geomag/CSV/variometer/*"]).await;
    let t0 = parse_iso("2026-07-01T00:00:00Z").unwrap();
    let received = tokio::spawn(async move {
        let mut times = Vec::new();
        bounded("60 samples", async {
            while times.len() < 60 {
                let r = batches.recv().await.unwrap();
                let batch: VariometerBatch = codec::decode(&r.payload).unwrap();
                times.extend(batch.samples.iter().map(|s| s.t_ns));
            }
        })
        .await;
        times
    });
    let source = format!("csv:{}", file.display());
    let state_arg = state.to_str().unwrap().to_string();
    let follower = || {
        Process::geomag(
            "csv follower",
            "warn",
            &[
                "variometer",
                "--source",
                &source,
                "--follow",
                "--state",
                &state_arg,
                "--station",
                "CSV",
                "-e",
                &endpoint(port),
                "--no-multicast-scouting",
            ],
        )
    };
    append(&file, "time,u,v,w\n");
    let mut process = follower();
    for k in 0..60i64 {
        let line = format!(
            "{},{},{},{}\n",
            geomag_messages::time::format_iso(t0 + k * NANOS_PER_SECOND),
            k,
            -k,
            2 * k
        );
        if k == 20 {
            // A deliberate pause: the follower sees the half line alone.
            append(&file, &line[..10]);
            tokio::time::sleep(Duration::from_millis(500)).await;
            append(&file, &line[10..]);
        } else {
            append(&file, &line);
        }
        if k == 35 {
            until_published(&state.join("variometer.state"), t0 + k * NANOS_PER_SECOND).await;
            process.kill().await;
            process = follower();
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let times = received.await.unwrap();
    process.stop().await;
    let want: Vec<i64> = (0..60).map(|k| t0 + k * NANOS_PER_SECOND).collect();
    assert_eq!(times, want, "every sample once, in order");
    let _ = session.close().await;
}

/// A follower started before its logger (a service that comes up first) on an empty
/// directory: it says once that it waits, its status line says what for, and when the logger
/// starts writing after that every sample arrives once, in order.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_follower_on_an_empty_directory_waits_for_its_logger() {
    let dir = tempfile::tempdir().unwrap();
    let logger = dir.path().join("logger");
    std::fs::create_dir(&logger).unwrap();
    let (session, port) = listening().await;
    let batches = probe(&session, &["geomag/LOG/variometer/*"]).await;
    let source = format!("iaga2002:{}", logger.display());
    let follower = Process::start(
        "follower",
        &crate::util::geomag_binary(),
        "info,zenoh=warn,zenoh_ext=warn",
        &[
            "variometer",
            "--source",
            &source,
            "--follow",
            "--sensor",
            "L1",
            "--status-every",
            "1s",
            "-e",
            &endpoint(port),
            "--no-multicast-scouting",
        ],
    );
    let waiting = format!("waiting for {}/{{code}}%Y%m%d*", logger.display());
    follower.until_text(&format!("{waiting} to appear")).await;
    // The logger comes up once the follower's status line says what it waits for.
    follower
        .until_text(&format!("samples out 0, spots out 0, {waiting}"))
        .await;

    let Day {
        header,
        lines,
        expected,
    } = day("2026-07-01T00:00:00Z", 60);
    let file = logger.join("log20260701vsec.sec");
    append(&file, &header);
    let received = tokio::spawn(async move {
        let mut times = Vec::new();
        bounded("the 60 samples the logger wrote", async {
            while times.len() < 60 {
                let r = batches.recv().await.unwrap();
                let batch: VariometerBatch = codec::decode(&r.payload).unwrap();
                times.extend(batch.samples.iter().map(|s| s.t_ns));
            }
        })
        .await;
        times
    });
    for (k, line) in lines.iter().enumerate() {
        if k == 10 {
            let (a, b) = line.split_at(20);
            append(&file, a);
            tokio::time::sleep(Duration::from_millis(300)).await;
            append(&file, b);
        } else {
            append(&file, line);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let times = received.await.unwrap();
    follower.until_text("following").await;
    let waits = follower.count_text(&format!("{waiting} to appear"));
    follower.stop().await;
    let want: Vec<i64> = expected.iter().map(|(t, _)| *t).collect();
    assert_eq!(times, want, "every sample once, in order");
    assert_eq!(waits, 1, "the wait is logged once");
    let _ = session.close().await;
}

/// `absolute --follow` started before anything is written: on a directory without DI readings
/// and on a spot CSV that does not exist yet; the readings and the CSV written once each
/// follower's status line says what it waits for are published, every spot once.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn spot_followers_wait_for_their_readings_and_their_csv() {
    use geomag_messages::AbsoluteSpot;
    let dir = tempfile::tempdir().unwrap();
    let readings = dir.path().join("readings");
    std::fs::create_dir(&readings).unwrap();
    let csv = dir.path().join("autodif.csv");
    let (session, port) = listening().await;
    let spots = probe(&session, &["geomag/SIM/absolute/*"]).await;
    let follower = |what: &str, source: String| {
        Process::start(
            what,
            &crate::util::geomag_binary(),
            "info,zenoh=warn,zenoh_ext=warn",
            &[
                "absolute",
                "--source",
                &source,
                "--follow",
                "--status-every",
                "1s",
                "-e",
                &endpoint(port),
                "--no-multicast-scouting",
            ],
        )
    };
    let di = follower("reading follower", format!("di:{}", readings.display()));
    let autodif = follower("spot follower", format!("csv:{}", csv.display()));
    let di_waits = format!("waiting for a DI reading file in {}", readings.display());
    let autodif_waits = format!("waiting for {}", csv.display());
    di.until_text(&format!("{di_waits} to appear")).await;
    autodif
        .until_text(&format!("{autodif_waits} to appear"))
        .await;
    // The observers and the AutoDIF start once each follower's status line says what it
    // waits for.
    di.until_text(&format!("spots out 0, {di_waits}")).await;
    autodif
        .until_text(&format!("spots out 0, {autodif_waits}"))
        .await;
    let fixture = std::fs::read_to_string(format!(
        "{}/../../shared/data/usgs/residual/BOU20190702.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    std::fs::write(readings.join("BOU20190702.json"), fixture).unwrap();
    append(&csv, "time,x,y,z\n");
    for k in 0..3 {
        append(
            &csv,
            &format!("2026-07-01T00:{:02}:13Z,20170.5,590.25,44390.{k}\n", 10 * k),
        );
    }
    let got = bounded("4 readings and 3 AutoDIF spots", async {
        let mut got: Vec<(i64, String)> = Vec::new();
        while got.len() < 7 {
            let r = spots.recv().await.unwrap();
            let spot: AbsoluteSpot = codec::decode(&r.payload).unwrap();
            got.push((spot.t_ns, spot.instrument));
        }
        got
    })
    .await;
    di.until_text("following").await;
    autodif.until_text("following").await;
    di.stop().await;
    autodif.stop().await;
    let mut unique = got.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), 7, "every spot once: {got:?}");
    assert_eq!(got.iter().filter(|(_, i)| i == "di").count(), 4);
    assert_eq!(got.iter().filter(|(_, i)| i == "autodif").count(), 3);
    let _ = session.close().await;
}

/// A follower whose directory does not exist (a mistyped path) exits 1 at once, naming it.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_follower_on_a_missing_directory_exits_1() {
    let dir = tempfile::tempdir().unwrap();
    let typo = dir.path().join("loger");
    let cases = [
        vec![
            "variometer".to_string(),
            "--source".into(),
            format!("iaga2002:{}", typo.join("log20260701vsec.sec").display()),
        ],
        vec![
            "variometer".to_string(),
            "--source".into(),
            format!("csv:{}", typo.join("vario.csv").display()),
        ],
        vec![
            "absolute".to_string(),
            "--source".into(),
            format!("csv:{}", typo.join("spots.csv").display()),
        ],
        vec![
            "absolute".to_string(),
            "--source".into(),
            format!("di:{}", typo.display()),
        ],
    ];
    // An endpoint no one listens on (a port this test holds): the path is refused before
    // the bus is tried.
    let held = crate::util::refusing_port();
    let silent = endpoint(held.port);
    for mut args in cases {
        args.extend([
            "--follow".into(),
            "-e".into(),
            silent.clone(),
            "--no-multicast-scouting".into(),
        ]);
        let mut process = Process::geomag(args.join(" "), "warn", &args);
        let status = process.wait().await;
        assert_eq!(status.code(), Some(1), "{args:?}");
        process
            .until_text(&format!("{}: no such directory", typo.display()))
            .await;
    }
}
