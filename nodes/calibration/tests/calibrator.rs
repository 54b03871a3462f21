//! The calibration node's state machine: event-time semantics, determinism, many stations.

use geomag_calibration::feed::{batches, interleaved, merged, spots_delayed, spots_first, Record};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::time::{NANOS_PER_MINUTE, NANOS_PER_SECOND};
use geomag_messages::{codec, BaselineStatus, CalibrationMatrix, Model};

fn run(records: impl IntoIterator<Item = Record>) -> (Calibrator, Vec<Output>) {
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut out = Vec::new();
    for record in records {
        node.on_record(record, &mut out);
    }
    node.flush(&mut out);
    (node, out)
}

fn matrices(out: &[Output]) -> Vec<&CalibrationMatrix> {
    out.iter()
        .filter_map(|o| {
            if let Output::Matrix(m) = o {
                Some(m)
            } else {
                None
            }
        })
        .collect()
}

fn matrix_bytes(out: &[Output]) -> Vec<Vec<u8>> {
    matrices(out)
        .into_iter()
        .map(|m| codec::encode(m).unwrap())
        .collect()
}

/// Two-day paper case: a test-sized session with enough spots for full matrices.
fn two_days(seed: u64) -> Scenario {
    let mut s = Scenario::paper_case(seed);
    s.duration_ns = 2 * geomag_messages::time::NANOS_PER_DAY;
    s
}

#[test]
fn a_merged_session_publishes_full_matrices_and_a_corrected_field_near_the_truth() {
    let scenario = Scenario::paper_case(1);
    let (node, out) = run(scenario.records(60));
    let all = matrices(&out);
    let full: Vec<_> = all.iter().filter(|m| m.model == Model::Full).collect();
    assert!(full.len() >= 10, "{} full matrices", full.len());
    assert_eq!(
        all.iter().map(|m| m.seq).collect::<Vec<_>>(),
        (1..=all.len() as u64).collect::<Vec<_>>()
    );
    assert_eq!(node.stats().spots_late, 0);
    let last = full.last().unwrap();
    for i in 0..3 {
        for j in 0..3 {
            let z = (last.matrix[i][j] - scenario.variometer.matrix[i][j])
                / last.std_error_matrix[i][j];
            assert!(z.abs() < 4.0, "[{i}][{j}] {z}");
        }
    }
    // Corrected samples from the first full matrix on: the published formula, and the truth.
    let first_full = full[0].seq;
    let by_seq: std::collections::HashMap<u64, &CalibrationMatrix> =
        all.iter().map(|m| (m.seq, *m)).collect();
    let (mut sq, mut n) = ([0.0; 3], 0.0);
    for o in &out {
        let Output::Corrected(batch) = o else {
            continue;
        };
        if batch.matrix_seq < first_full {
            continue;
        }
        let m = by_seq[&batch.matrix_seq];
        for s in &batch.samples {
            let k = ((s.t_ns - scenario.start_ns) / scenario.sample_interval_ns) as u64;
            let v = scenario.variometer_sample(k).uvw;
            for c in 0..3 {
                let expected = ((m.matrix[c][0] * v[0] + m.matrix[c][1] * v[1])
                    + m.matrix[c][2] * v[2])
                    + m.offset_at(s.t_ns)[c];
                assert_eq!(s.xyz[c].to_bits(), expected.to_bits());
                sq[c] += (s.xyz[c] - scenario.true_field(s.t_ns)[c]).powi(2);
            }
            n += 1.0;
        }
    }
    assert!(n > 50_000.0);
    for c in 0..3 {
        assert!(
            (sq[c] / n).sqrt() < 0.3,
            "component {c}: {} nT RMS",
            (sq[c] / n).sqrt()
        );
    }
}

/// The one-minute outputs, as `(minute, [x, y, z, f], matrix seq, stale, extrapolated)`.
fn minute_values(out: &[Output]) -> Vec<(i64, [f64; 4], u64, bool, bool)> {
    out.iter()
        .filter_map(|o| match o {
            Output::Minute(m) => {
                assert_eq!(m.samples.len(), 1, "one minute per message");
                let s = &m.samples[0];
                let [x, y, z] = s.xyz;
                Some((
                    s.t_ns,
                    [x, y, z, s.f],
                    m.matrix_seq,
                    m.stale,
                    s.extrapolated,
                ))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn every_minute_is_published_once_as_the_filter_of_the_corrected_samples() {
    let (_, out) = run(two_days(4).records(60));
    // Every corrected sample, with the matrix it used.
    let mut times = Vec::new();
    let mut values = Vec::new();
    let mut seqs = Vec::new();
    for o in &out {
        if let Output::Corrected(b) = o {
            for s in &b.samples {
                times.push(s.t_ns);
                let [x, y, z] = s.xyz;
                values.push([x, y, z, s.f]);
                seqs.push(b.matrix_seq);
            }
        }
    }
    let minutes = minute_values(&out);
    let first = times[0].div_euclid(NANOS_PER_MINUTE) + i64::from(times[0] % NANOS_PER_MINUTE != 0);
    let last = *times.last().unwrap();
    let expected =
        geomag_calibration::minute::minutes(&times, &values, first * NANOS_PER_MINUTE, last + 1);
    assert_eq!(
        minutes.len(),
        expected.len(),
        "every minute, once, in order"
    );
    let reach = 45 * NANOS_PER_SECOND;
    for ((t, v, seq, _, _), (te, ve)) in minutes.iter().zip(&expected) {
        assert_eq!(t, te);
        assert_eq!(format!("{v:?}"), format!("{ve:?}"), "minute at {t}");
        let newest = times
            .iter()
            .zip(&seqs)
            .filter(|(ts, _)| (**ts - t).abs() <= reach)
            .map(|(_, s)| *s)
            .max();
        if let Some(newest) = newest {
            assert_eq!(*seq, newest, "the newest matrix among the taps");
        }
    }
    // Complete minutes are the norm on an unbroken record.
    let missing = minutes.iter().filter(|m| m.1[0].is_nan()).count();
    assert!(missing <= 1, "{missing} minutes missing");
}

#[test]
fn early_late_and_shuffled_spots_give_the_same_matrices() {
    let scenario = two_days(2);
    let reference = matrix_bytes(&run(scenario.records(60)).1);
    assert!(reference.len() >= 10);

    let in_order = scenario.records(60);
    assert_eq!(
        matrix_bytes(&run(spots_first(&in_order)).1),
        reference,
        "spots early"
    );
    // Each spot delayed by up to 10 min of data: some overtake others.
    let (_, delayed) = run(spots_delayed(&in_order, 600));
    assert_eq!(
        matrix_bytes(&delayed),
        reference,
        "spots late within the lateness"
    );
    assert_eq!(
        format!("{:?}", minute_values(&delayed)),
        format!("{:?}", minute_values(&run(in_order.clone()).1)),
        "the one-minute values too"
    );

    let mut batch_sizes = scenario.records(17);
    batch_sizes.swap(3, 4);
    assert_eq!(
        matrix_bytes(&run(batch_sizes).1),
        reference,
        "other batch sizes"
    );
}

#[test]
fn a_spot_beyond_the_lateness_is_reported_and_skipped() {
    let scenario = two_days(3);
    let mut records = scenario.records(60);
    let index = records
        .iter()
        .position(|r| matches!(r, Record::Spot(_)))
        .unwrap();
    let late = records.remove(index);
    let late_t = late.t_ns();
    // Re-insert it 30 min of data later.
    let at = records
        .iter()
        .position(|r| r.t_ns() > late_t + 30 * 60 * 1_000_000_000)
        .unwrap();
    records.insert(at, late);
    let (node, out) = run(records);
    assert_eq!(node.stats().spots_late, 1);
    let reported = out.iter().any(|o| matches!(o, Output::Baseline(b) if b.t_ns == late_t && b.status == BaselineStatus::Late));
    assert!(reported);
    assert!(out
        .iter()
        .any(|o| matches!(o, Output::Alert(a) if a.kind == geomag_messages::AlertKind::Late)));
    assert!(matrices(&out).iter().all(|m| m.window_ns[0] != late_t));
}

#[test]
fn three_stations_keep_separate_states() {
    let scenarios: Vec<Scenario> = ["AAA", "BBB", "CCC"]
        .iter()
        .enumerate()
        .map(|(k, id)| {
            let mut s = two_days(10 + k as u64).with_matrix(Scenario::rotation(
                k as f64 * 5.0,
                -2.0,
                10.0 * k as f64,
            ));
            s.station = id.to_string();
            s
        })
        .collect();
    let (node, out) = run(interleaved(scenarios.iter().map(|s| s.records(60))));
    for s in &scenarios {
        let alone = matrix_bytes(&run(s.records(60)).1);
        let together: Vec<Vec<u8>> = matrices(&out)
            .into_iter()
            .filter(|m| m.station == s.station)
            .map(|m| codec::encode(m).unwrap())
            .collect();
        assert_eq!(together, alone, "{}", s.station);
        let m = node.current_matrix(&s.station, &s.sensor).unwrap();
        assert!((m.matrix[0][1] - s.variometer.matrix[0][1]).abs() < 0.01);
    }
    assert_eq!(node.sensors().len(), 3);
}

#[test]
fn garbage_samples_and_spots_are_counted_and_change_nothing() {
    let scenario = two_days(4);
    let reference = matrix_bytes(&run(scenario.records(60)).1);
    let mut records = Vec::new();
    for r in scenario.records(60) {
        if let Record::Variometer(b) = &r {
            // A duplicate of the batch (out of order) and a spot without values.
            records.push(r.clone());
            records.push(Record::Variometer(b.clone()));
            let mut bad = scenario.spots()[0].clone();
            bad.xyz[1] = f64::NAN;
            records.push(Record::Spot(bad));
        } else {
            records.push(r);
        }
    }
    let (node, out) = run(records);
    assert_eq!(matrix_bytes(&out), reference);
    assert!(node.stats().samples_out_of_order > 0 && node.stats().spots_invalid > 0);
}

#[test]
fn spots_after_the_last_sample_are_uncovered_at_the_end() {
    let scenario = two_days(5);
    let mut spots = scenario.spots();
    let mut extra = spots.last().unwrap().clone();
    extra.t_ns += 3_600_000_000_000;
    spots.push(extra.clone());
    let records: Vec<Record> = merged(
        batches(
            scenario.variometer_samples(),
            60,
            &scenario.station,
            &scenario.sensor,
        ),
        spots,
    )
    .collect();
    let (node, out) = run(records);
    assert!(out.iter().any(|o| matches!(o, Output::Baseline(b) if b.t_ns == extra.t_ns && b.status == BaselineStatus::Uncovered)));
    assert_eq!(node.stats().spots_uncovered, 1);
}

#[test]
fn nothing_is_corrected_before_the_first_matrix() {
    let scenario = two_days(6);
    let (_, out) = run(scenario.records(60));
    let first_matrix_t = matrices(&out)[0].t_ns;
    let first_corrected = out
        .iter()
        .find_map(|o| {
            if let Output::Corrected(b) = o {
                Some(b)
            } else {
                None
            }
        })
        .unwrap();
    assert_eq!(first_corrected.matrix_seq, 1);
    assert!(first_corrected.samples[0].t_ns > first_matrix_t);
}

#[test]
fn a_restored_node_continues_as_if_it_had_never_stopped() {
    let records = two_days(7).records(60);
    let (_, uninterrupted) = run(records.clone());

    // Stop a third of the way through; restart from the saved state, and deliver again the
    // last 200 records before the stop, as the publishers' caches do.
    let stop = records.len() / 3;
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut out = Vec::new();
    for record in records[..stop].iter().cloned() {
        node.on_record(record, &mut out);
    }
    let saved = node.save_state();
    let mut restored = Calibrator::restore(CalibratorSettings::default(), &saved).unwrap();
    assert_eq!(restored.stats(), node.stats());
    for record in records[stop - 200..].iter().cloned() {
        restored.on_record(record, &mut out);
    }
    restored.flush(&mut out);
    // Debug text, not `==`: the outputs hold NaN (no value), which is never equal to itself.
    assert_eq!(
        format!("{out:?}"),
        format!("{uninterrupted:?}"),
        "the same outputs, in the same order"
    );
    assert!(
        restored.stats().repeated > 0,
        "the repeated records were skipped"
    );
    assert!(matrices(&out).len() > 40);
}

#[test]
fn a_state_is_refused_with_other_settings_or_damaged() {
    let (node, _) = run(two_days(7).records(60).into_iter().take(500));
    let saved = node.save_state();
    let other = CalibratorSettings {
        lateness_ns: 2 * CalibratorSettings::default().lateness_ns,
        ..CalibratorSettings::default()
    };
    let refused = Calibrator::restore(other, &saved).unwrap_err();
    assert!(refused.to_string().contains("other settings"), "{refused}");
    let damaged =
        Calibrator::restore(CalibratorSettings::default(), &saved[..saved.len() / 2]).unwrap_err();
    assert!(damaged.to_string().contains("damaged"), "{damaged}");
    let not_a_state = Calibrator::restore(CalibratorSettings::default(), b"hello").unwrap_err();
    assert!(not_a_state
        .to_string()
        .contains("not a calibration node state"));
}
