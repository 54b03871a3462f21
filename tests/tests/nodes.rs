//! Nodes on the bus: the calibration node in its own session, sources in another, a probe
//! beside the calibration node collecting what it publishes.

use crate::util::calibration_node;
use geomag::node::calibrate::Report;
use geomag::node::support::feeder::{self, Pace};
use geomag_bus::Retention;
use geomag_calibration::feed::{interleaved, spots_delayed, spots_first, Record};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::keys::CalibrationStream;
use geomag_messages::time::NANOS_PER_DAY;
use geomag_messages::{
    codec, BaselinePoint, BaselineStatus, CalibrationMatrix, CorrectedBatch, Model, Topic,
};
use std::collections::HashMap;
use std::time::Duration;

/// What the probe saw, decoded, in arrival order, with the raw matrix payloads.
#[derive(Default)]
struct Seen {
    matrices: Vec<CalibrationMatrix>,
    matrix_bytes: Vec<Vec<u8>>,
    baselines: Vec<BaselinePoint>,
    corrected: Vec<CorrectedBatch>,
}

impl Seen {
    fn take(&mut self, key: &str, payload: &[u8]) {
        match Topic::parse(key).unwrap() {
            Topic::Calibration {
                stream: CalibrationStream::Matrix,
                ..
            } => {
                self.matrices.push(codec::decode(payload).unwrap());
                self.matrix_bytes.push(payload.to_vec());
            }
            Topic::Calibration {
                stream: CalibrationStream::Baseline,
                ..
            } => self.baselines.push(codec::decode(payload).unwrap()),
            Topic::Corrected { .. } => self.corrected.push(codec::decode(payload).unwrap()),
            _ => {}
        }
    }

    fn matrices_of(&self, station: &str) -> Vec<Vec<u8>> {
        self.matrices
            .iter()
            .zip(&self.matrix_bytes)
            .filter(|(m, _)| m.station == station)
            .map(|(_, b)| b.clone())
            .collect()
    }
}

/// Extra payloads to publish among the records: `(key, bytes)` inserted after record `i`.
type Garbage = Vec<(usize, String, Vec<u8>)>;

/// Runs the calibration node in one session and publishes `records` from another.
async fn through_the_bus(records: Vec<Record>, garbage: Garbage) -> (Seen, Report) {
    let mut last_sample: HashMap<String, i64> = HashMap::new();
    for r in &records {
        if let Record::Variometer(b) = r {
            let t = b.samples.last().map_or(i64::MIN, |s| s.t_ns);
            let e = last_sample.entry(b.station.clone()).or_insert(t);
            *e = (*e).max(t);
        }
    }
    let (received, report) = calibration_node(last_sample, |source| async move {
        let wait = Some(Duration::from_secs(10));
        if garbage.is_empty() {
            feeder::publish(
                &source,
                Retention::default(),
                records,
                Pace::Max,
                wait,
                std::future::pending(),
            )
            .await
            .unwrap();
            return;
        }
        let mut garbage = garbage.into_iter().peekable();
        for (i, record) in records.into_iter().enumerate() {
            feeder::publish(
                &source,
                Retention::default(),
                [record],
                Pace::Max,
                wait,
                std::future::pending(),
            )
            .await
            .unwrap();
            while let Some((_, key, bytes)) = garbage.next_if(|(at, _, _)| *at == i) {
                source
                    .put(key, bytes)
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .await
                    .unwrap();
            }
        }
    })
    .await;
    let mut seen = Seen::default();
    for r in &received {
        seen.take(&r.key, &r.payload);
    }
    (seen, report)
}

/// The state machine alone on the same records: what the bus must reproduce.
pub(crate) fn pure(records: &[Record]) -> Vec<Vec<u8>> {
    let mut node = Calibrator::new(CalibratorSettings::default());
    let mut out = Vec::new();
    for r in records.iter().cloned() {
        node.on_record(r, &mut out);
    }
    node.flush(&mut out);
    out.iter()
        .filter_map(|o| {
            if let Output::Matrix(m) = o {
                Some(codec::encode(m).unwrap())
            } else {
                None
            }
        })
        .collect()
}

fn days(seed: u64, n: i64) -> Scenario {
    let mut s = Scenario::paper_case(seed);
    s.duration_ns = n * NANOS_PER_DAY;
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_four_day_session_calibrates_through_the_bus() {
    let scenario = Scenario::paper_case(1);
    let records = scenario.records(60);
    let (seen, report) = through_the_bus(records.clone(), Vec::new()).await;
    assert_eq!(report.bad_payloads, 0);
    assert_eq!(report.stats.spots_late, 0);
    assert_eq!(seen.matrix_bytes, pure(&records), "the bus changes nothing");

    let full: Vec<&CalibrationMatrix> = seen
        .matrices
        .iter()
        .filter(|m| m.model == Model::Full)
        .collect();
    assert!(full.len() >= 10, "{} full matrices", full.len());
    let last = full.last().unwrap();
    for i in 0..3 {
        for j in 0..3 {
            let z = (last.matrix[i][j] - scenario.variometer.matrix[i][j])
                / last.std_error_matrix[i][j];
            assert!(
                z.abs() < 4.0,
                "matrix[{i}][{j}] is {z:.2} SE from the truth"
            );
        }
    }
    // The corrected field from the first full matrix on: the published formula, and the truth.
    let by_seq: HashMap<u64, &CalibrationMatrix> =
        seen.matrices.iter().map(|m| (m.seq, m)).collect();
    let (mut sq, mut n) = ([0.0f64; 3], 0usize);
    for batch in seen
        .corrected
        .iter()
        .filter(|b| b.matrix_seq >= full[0].seq)
    {
        let m = by_seq[&batch.matrix_seq];
        for s in &batch.samples {
            let k = ((s.t_ns - scenario.start_ns) / scenario.sample_interval_ns) as u64;
            let v = scenario.variometer_sample(k).uvw;
            let truth = scenario.true_field(s.t_ns);
            for c in 0..3 {
                let x = ((m.matrix[c][0] * v[0] + m.matrix[c][1] * v[1]) + m.matrix[c][2] * v[2])
                    + m.offset_at(s.t_ns)[c];
                assert_eq!(
                    s.xyz[c].to_bits(),
                    x.to_bits(),
                    "corrected value at {} differs from M·v + offset",
                    s.t_ns
                );
                sq[c] += (s.xyz[c] - truth[c]).powi(2);
            }
            n += 1;
        }
    }
    assert!(n > 250_000, "{n} corrected samples");
    for c in 0..3 {
        let rms = (sq[c] / n as f64).sqrt();
        assert!(
            rms < 0.3,
            "component {c}: corrected field {rms:.3} nT RMS from the truth"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn three_stations_through_one_node_keep_separate_states() {
    let scenarios: Vec<Scenario> = ["AAA", "BBB", "CCC"]
        .iter()
        .enumerate()
        .map(|(k, id)| {
            let mut s = days(30 + k as u64, 2).with_matrix(Scenario::rotation(
                3.0 * k as f64,
                -2.0,
                12.0 * k as f64,
            ));
            s.station = id.to_string();
            s
        })
        .collect();
    let all = interleaved(scenarios.iter().map(|s| s.records(60)));
    let (seen, _) = through_the_bus(all, Vec::new()).await;
    for s in &scenarios {
        assert_eq!(
            seen.matrices_of(&s.station),
            pure(&s.records(60)),
            "{}: not the state of a station alone",
            s.station
        );
        let last = seen
            .matrices
            .iter()
            .rfind(|m| m.station == s.station && m.model == Model::Full)
            .unwrap();
        let expected_gamma = s.variometer.matrix[1][0]
            .atan2(s.variometer.matrix[0][0])
            .to_degrees();
        assert!(
            (last.decomposition.gamma_deg - expected_gamma).abs() < 0.5,
            "{}: gamma {}",
            s.station,
            last.decomposition.gamma_deg
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn early_late_and_shuffled_spots_give_the_in_order_matrices() {
    let scenario = days(40, 2);
    let in_order = scenario.records(60);
    let reference = pure(&in_order);
    assert!(reference.len() >= 10);

    // Early: every spot before any sample.
    assert_eq!(
        through_the_bus(spots_first(&in_order), Vec::new())
            .await
            .0
            .matrix_bytes,
        reference,
        "spots early"
    );

    // Late within the lateness: each spot delayed by 0–12 min of data.
    assert_eq!(
        through_the_bus(spots_delayed(&in_order, 720), Vec::new())
            .await
            .0
            .matrix_bytes,
        reference,
        "spots late within the lateness"
    );

    // Shuffled: the spots of each 3-hour block arrive in reverse order at the block's start.
    let block = 3 * 3600 * 1_000_000_000i64;
    let mut shuffled: Vec<(i64, i64, Record)> = in_order
        .iter()
        .cloned()
        .map(|r| match r {
            Record::Spot(ref s) => (s.t_ns - s.t_ns.rem_euclid(block), -s.t_ns, r),
            Record::Variometer(ref b) => (b.samples[0].t_ns, i64::MIN, r),
            Record::Event(ref e) => (e.t_ns, i64::MIN, r),
        })
        .collect();
    shuffled.sort_by_key(|(t, order, _)| (*t, *order));
    let shuffled: Vec<Record> = shuffled.into_iter().map(|(_, _, r)| r).collect();
    let spot_order: Vec<i64> = shuffled
        .iter()
        .filter_map(|r| {
            if let Record::Spot(s) = r {
                Some(s.t_ns)
            } else {
                None
            }
        })
        .collect();
    assert!(
        spot_order.windows(2).any(|w| w[0] > w[1]),
        "the spots are out of order"
    );
    assert_eq!(
        through_the_bus(shuffled, Vec::new()).await.0.matrix_bytes,
        reference,
        "spots shuffled"
    );

    // One spot beyond the lateness: reported and skipped.
    let mut beyond = in_order.clone();
    let index = beyond
        .iter()
        .enumerate()
        .filter(|(_, r)| matches!(r, Record::Spot(_)))
        .nth(30)
        .unwrap()
        .0;
    let spot = beyond.remove(index);
    let t = spot.t_ns();
    let at = beyond
        .iter()
        .position(|r| r.t_ns() > t + 20 * 60 * 1_000_000_000)
        .unwrap();
    beyond.insert(at, spot);
    let (seen, report) = through_the_bus(beyond, Vec::new()).await;
    assert_eq!(report.stats.spots_late, 1);
    assert!(
        seen.baselines
            .iter()
            .any(|b| b.t_ns == t && b.status == BaselineStatus::Late),
        "the late spot is reported"
    );
    assert!(seen
        .matrices
        .iter()
        .all(|m| m.spots_rejected_ns.iter().all(|r| *r != t)));
    assert_eq!(
        seen.matrices.len(),
        reference.len() - 1,
        "one fit fewer: the late spot is skipped"
    );
}

/// A small deterministic generator for garbage bytes.
fn lcg(state: &mut u64) -> u64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    *state >> 33
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn garbage_and_truncated_payloads_are_counted_and_change_nothing() {
    let scenario = days(50, 2);
    let records = scenario.records(60);
    let reference = pure(&records);
    let variometer_key = format!("geomag/{}/variometer/{}", scenario.station, scenario.sensor);
    let absolute_key = format!(
        "geomag/{}/absolute/{}",
        scenario.station, scenario.instrument
    );
    let valid_batch = match &records[0] {
        Record::Variometer(b) => codec::encode(b).unwrap(),
        Record::Spot(_) | Record::Event(_) => panic!("the feed starts with a batch"),
    };
    let valid_spot = codec::encode(&scenario.spots()[0]).unwrap();
    let mut state = 7u64;
    let mut garbage: Garbage = Vec::new();
    for k in 0..1200usize {
        let at = k * (records.len() - 1) / 1200;
        for (key, valid) in [
            (&variometer_key, &valid_batch),
            (&absolute_key, &valid_spot),
        ] {
            let bytes = if k % 2 == 0 {
                (0..(lcg(&mut state) % 200))
                    .map(|_| lcg(&mut state) as u8)
                    .collect()
            } else {
                valid[..(lcg(&mut state) as usize % valid.len())].to_vec()
            };
            garbage.push((at, key.clone(), bytes));
        }
    }
    let (seen, report) = through_the_bus(records, garbage).await;
    assert_eq!(report.bad_payloads, 2400, "every bad payload counted");
    assert_eq!(seen.matrix_bytes, reference, "results unchanged");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_silent_variometer_is_alerted_on_the_live_clock_and_clears_when_data_return() {
    use crate::util::{bounded, connected, listening, probe};
    use geomag::node::calibrate::CalibrateConfig;
    use geomag_bus::{Overflow, TypedPublisher};
    use geomag_messages::{Alert, AlertKind, Message, VariometerBatch};
    let scenario = Scenario::paper_case(5);
    let (node_session, port) = listening().await;
    let alerts = probe(&node_session, &["geomag/*/calibration/*/alert"]).await;
    let node = geomag::node::calibrate::start_embedded(
        &node_session,
        CalibrateConfig {
            overflow: Overflow::Block,
            variometer_silent_after: Some(Duration::from_millis(300)),
            ..CalibrateConfig::default()
        },
    )
    .await
    .unwrap();
    let source = connected(port).await;
    let batch = |from: u64| VariometerBatch {
        station: scenario.station.clone(),
        sensor: scenario.sensor.clone(),
        samples: (from..from + 10)
            .map(|k| scenario.variometer_sample(k))
            .collect(),
    };
    let mut publisher = TypedPublisher::<VariometerBatch>::declare(
        &source,
        batch(0).topic().key(),
        Retention::default(),
        None,
    )
    .await
    .unwrap();
    publisher.wait_for_subscriber(Duration::from_secs(10)).await;
    publisher.put(&batch(0)).await.unwrap();
    let raised: Alert = bounded("the silent alert", async {
        codec::decode(&alerts.recv().await.unwrap().payload).unwrap()
    })
    .await;
    assert_eq!(raised.kind, AlertKind::Silent);
    assert!(!raised.cleared);
    assert_eq!(
        raised.stream.as_deref(),
        Some(batch(0).topic().key().as_str())
    );
    assert!(raised.size >= 0.3, "silent for {} s", raised.size);
    publisher.put(&batch(10)).await.unwrap();
    let cleared: Alert = bounded("the clearing alert", async {
        codec::decode(&alerts.recv().await.unwrap().payload).unwrap()
    })
    .await;
    assert!(cleared.kind == AlertKind::Silent && cleared.cleared);
    bounded("node stop", node.stop()).await.unwrap();
}
