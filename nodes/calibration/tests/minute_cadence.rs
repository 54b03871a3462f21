//! The node's `minute` stream at each record cadence: a 1-minute record's own values passed
//! through (no NaN), a 10 Hz record reduced to 1-s values by the anti-alias filter before the
//! Gaussian, a 1-s record with a 5-s scalar (the manual's five-second column for F), and a
//! cadence it cannot filter (10 s) raising one `cadence` alert and publishing no minute.

use geomag_calibration::simulate::Scenario;
use geomag_calibration::{minute, second, Calibrator, CalibratorSettings, Output};
use geomag_messages::time::{NANOS_PER_MINUTE, NANOS_PER_SECOND};
use geomag_messages::AlertKind;

fn run(scenario: &Scenario, batch: usize) -> Vec<Output> {
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut out = Vec::new();
    for record in scenario.records(batch) {
        node.on_record(record, &mut out);
    }
    node.flush(&mut out);
    out
}

/// Every corrected sample published, `(t, [x, y, z, f])`, in time order.
fn corrected(out: &[Output]) -> Vec<(i64, [f64; 4])> {
    let mut rows: Vec<(i64, [f64; 4])> = out
        .iter()
        .filter_map(|o| match o {
            Output::Corrected(b) => Some(b.samples.iter().map(|s| {
                let [x, y, z] = s.xyz;
                (s.t_ns, [x, y, z, s.f])
            })),
            _ => None,
        })
        .flatten()
        .collect();
    rows.sort_by_key(|r| r.0);
    rows
}

fn minutes(out: &[Output]) -> Vec<(i64, [f64; 4])> {
    out.iter()
        .filter_map(|o| match o {
            Output::Minute(m) => {
                let s = m.samples[0];
                let [x, y, z] = s.xyz;
                Some((s.t_ns, [x, y, z, s.f]))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn a_one_minute_record_gives_its_own_minutes() {
    let mut scenario = Scenario::paper_case(3);
    scenario.sample_interval_ns = NANOS_PER_MINUTE;
    scenario.duration_ns = 2 * geomag_messages::time::NANOS_PER_DAY;
    let out = run(&scenario, 10);
    let corrected = corrected(&out);
    let minutes = minutes(&out);
    assert!(minutes.len() > 2000, "{} minutes", minutes.len());
    // Every minute from the first corrected sample on, once, equal to that sample.
    assert_eq!(minutes.len(), corrected.len());
    for ((t, v), (tc, vc)) in minutes.iter().zip(&corrected) {
        assert_eq!(t, tc);
        assert_eq!(format!("{v:?}"), format!("{vc:?}"), "minute at {t}");
        assert!(v.iter().all(|x| x.is_finite()), "NaN at {t}: {v:?}");
    }
    assert!(!out
        .iter()
        .any(|o| matches!(o, Output::Alert(a) if a.kind == AlertKind::Cadence)));
}

#[test]
fn a_10_hz_record_is_reduced_to_seconds_before_the_minutes() {
    let mut scenario = Scenario::paper_case(5);
    scenario.sample_interval_ns = NANOS_PER_SECOND / 10;
    scenario.duration_ns = 40 * NANOS_PER_MINUTE;
    scenario.spots.first_ns = NANOS_PER_MINUTE;
    scenario.spots.interval_ns = 5 * NANOS_PER_MINUTE;
    let out = run(&scenario, 100);
    let corrected = corrected(&out);
    let minutes = minutes(&out);
    assert!(minutes.len() >= 10, "{} minutes", minutes.len());
    let (times, values): (Vec<i64>, Vec<[f64; 4]>) = corrected.iter().copied().unzip();
    let first_full = times[0] + 53 * NANOS_PER_SECOND;
    let mut compared = 0;
    for (t, v) in &minutes {
        if *t < first_full || *t + 53 * NANOS_PER_SECOND > *times.last().unwrap() {
            continue;
        }
        // By hand: the anti-alias filter's 1-s values over ±45 s, then the 1-s table.
        let seconds = second::seconds(
            &times,
            &values,
            NANOS_PER_SECOND / 10,
            t - 45 * NANOS_PER_SECOND,
            t + 46 * NANOS_PER_SECOND,
        );
        let (st, sv): (Vec<i64>, Vec<[f64; 4]>) = seconds.into_iter().unzip();
        let expected = minute::filter_at(&st, &sv, *t);
        // And the Gaussian of the samples at whole seconds alone, which the filter's 1-s
        // values must stay close to (the field is smooth; the record's noise is averaged).
        let picked: Vec<(i64, [f64; 4])> = corrected
            .iter()
            .filter(|(ts, _)| ts % NANOS_PER_SECOND == 0)
            .copied()
            .collect();
        let (pt, pv): (Vec<i64>, Vec<[f64; 4]>) = picked.into_iter().unzip();
        let at_seconds = minute::filter_at(&pt, &pv, *t);
        for c in 0..4 {
            assert!(v[c].is_finite(), "NaN at {t}: {v:?}");
            assert!(
                (v[c] - expected[c]).abs() < 1e-9,
                "{t} element {c}: {} vs {}",
                v[c],
                expected[c]
            );
            assert!(
                (v[c] - at_seconds[c]).abs() < 0.05,
                "{t} element {c}: {} vs {} from whole seconds",
                v[c],
                at_seconds[c]
            );
        }
        compared += 1;
    }
    assert!(compared >= 10, "{compared} minutes compared");
}

#[test]
fn a_record_every_10_s_raises_one_cadence_alert_and_publishes_no_minute() {
    let mut scenario = Scenario::paper_case(7);
    scenario.sample_interval_ns = 10 * NANOS_PER_SECOND;
    scenario.duration_ns = geomag_messages::time::NANOS_PER_DAY;
    let out = run(&scenario, 30);
    assert!(!corrected(&out).is_empty(), "the corrected stream goes on");
    assert!(minutes(&out).is_empty(), "no minute");
    let alerts: Vec<_> = out
        .iter()
        .filter_map(|o| match o {
            Output::Alert(a) if a.kind == AlertKind::Cadence => Some(a),
            _ => None,
        })
        .collect();
    assert_eq!(alerts.len(), 1, "{alerts:?}");
    assert!(
        alerts[0].text.contains("every 10 s") && alerts[0].size == 10.0,
        "{}",
        alerts[0].text
    );
}

/// A 1-s record whose scalar is sampled every 5 s: the node filters F with the manual's
/// five-second column (by hand here), X, Y, Z with the 1-s table as before.
#[test]
fn a_scalar_every_5_s_in_a_1_s_record_gets_the_five_second_column() {
    use geomag_calibration::feed::Record;
    let mut scenario = Scenario::paper_case(9);
    scenario.duration_ns = 2 * 3600 * NANOS_PER_SECOND;
    scenario.spots.first_ns = NANOS_PER_MINUTE;
    scenario.spots.interval_ns = 10 * NANOS_PER_MINUTE;
    let records: Vec<Record> = scenario
        .records(60)
        .into_iter()
        .map(|r| match r {
            Record::Variometer(mut b) => {
                for s in &mut b.samples {
                    if s.t_ns % (5 * NANOS_PER_SECOND) != 0 {
                        s.f = f64::NAN;
                    }
                }
                Record::Variometer(b)
            }
            other => other,
        })
        .collect();
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut out = Vec::new();
    for record in records {
        node.on_record(record, &mut out);
    }
    node.flush(&mut out);
    let corrected = corrected(&out);
    let minutes = minutes(&out);
    let (times, values): (Vec<i64>, Vec<[f64; 4]>) = corrected.iter().copied().unzip();
    let mut compared = 0;
    for (t, v) in &minutes {
        if *t - 50 * NANOS_PER_SECOND < times[0]
            || *t + 50 * NANOS_PER_SECOND > *times.last().unwrap()
        {
            continue;
        }
        let (mut sum, mut weight) = (0.0, 0.0);
        for k in -9i64..=9 {
            let at = t + k * 5 * NANOS_PER_SECOND;
            let w = minute::FIVE_SECOND[k.unsigned_abs() as usize];
            if let Ok(i) = times.binary_search(&at) {
                if values[i][3].is_finite() {
                    sum += w * values[i][3];
                    weight += w;
                }
            }
        }
        assert!(v[3].is_finite(), "F NaN at {t}");
        assert!(
            (v[3] - sum / weight).abs() < 1e-9,
            "{t}: F {} vs {}",
            v[3],
            sum / weight
        );
        let xyz = minute::filter_at(&times, &values, *t);
        for c in 0..3 {
            assert_eq!(v[c], xyz[c], "{t} element {c}");
        }
        compared += 1;
    }
    assert!(compared >= 60, "{compared} minutes compared");
}
