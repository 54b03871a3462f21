//! Readings typed in later: a DI spot arriving days after its instant, with the variometer
//! values it was reduced with, is fitted when its instrument's lateness covers it, and the
//! outcome does not depend on how the input was batched.

use geomag_calibration::feed::Record;
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::time::NANOS_PER_DAY;
use geomag_messages::{AbsoluteSpot, BaselineStatus, CalibrationMatrix, Estimator};

/// The paper's case, 4 days, with one DI reading of day 0.2 arriving when the variometer is
/// at day 3.3.
fn session(batch: usize) -> (Vec<Record>, AbsoluteSpot) {
    let scenario = Scenario::paper_case(29);
    let arrives = scenario.start_ns + 3 * NANOS_PER_DAY + 3 * NANOS_PER_DAY / 10;
    session_arriving(batch, arrives)
}

/// The same session with the reading arriving at `arrives` (variometer time).
fn session_arriving(batch: usize, arrives: i64) -> (Vec<Record>, AbsoluteSpot) {
    let scenario = Scenario::paper_case(29);
    let t_ns = scenario.start_ns + NANOS_PER_DAY / 5 + 7 * 60 * 1_000_000_000;
    let k = ((t_ns - scenario.start_ns) / scenario.sample_interval_ns) as u64;
    let mut spot = AbsoluteSpot::new(&scenario.station, "di", t_ns, scenario.true_field(t_ns));
    spot.variometer = Some(scenario.variometer_sample(k).uvw);
    let mut records = scenario.records(batch);
    let at = records
        .iter()
        .position(|r| matches!(r, Record::Variometer(b) if b.samples[0].t_ns > arrives))
        .unwrap();
    records.insert(at, Record::Spot(spot.clone()));
    (records, spot)
}

fn calibrate(records: Vec<Record>, settings: CalibratorSettings) -> Vec<Output> {
    let mut node = Calibrator::new(settings);
    let mut out = Vec::new();
    for record in records {
        node.on_record(record, &mut out);
    }
    node.flush(&mut out);
    out
}

fn matrices(out: &[Output]) -> Vec<CalibrationMatrix> {
    out.iter()
        .filter_map(|o| match o {
            Output::Matrix(m) => Some(m.clone()),
            _ => None,
        })
        .collect()
}

fn status_of(out: &[Output], t_ns: i64) -> Vec<BaselineStatus> {
    out.iter()
        .filter_map(|o| match o {
            Output::Baseline(b) if b.t_ns == t_ns => Some(b.status),
            _ => None,
        })
        .collect()
}

/// The DI instrument given 3.5 days of lateness.
fn with_di_lateness() -> CalibratorSettings {
    let mut settings = CalibratorSettings::default();
    settings
        .lateness_for
        .insert("di".to_string(), 7 * NANOS_PER_DAY / 2);
    settings
}

#[test]
fn a_reading_three_days_late_is_fitted_when_its_lateness_covers_it() {
    let (records, spot) = session(3600);
    let out = calibrate(records.clone(), with_di_lateness());
    assert_eq!(status_of(&out, spot.t_ns), [BaselineStatus::Used]);
    let all = matrices(&out);
    // Fitted once the variometer passed day 0.2 + 3.5, into a matrix whose time (the
    // window's newest spot) does not go back.
    assert!(all.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));
    let due = spot.t_ns + 7 * NANOS_PER_DAY / 2;
    let fitted_at = out
        .iter()
        .position(|o| matches!(o, Output::Baseline(b) if b.t_ns == spot.t_ns))
        .unwrap();
    let previous_matrix = out[..fitted_at]
        .iter()
        .rev()
        .find_map(|o| match o {
            Output::Matrix(m) => Some(m.t_ns),
            _ => None,
        })
        .unwrap();
    assert!(previous_matrix < due && due - previous_matrix < 3600 * 1_000_000_000);
    let last = all.last().unwrap();
    let without = calibrate(
        records
            .iter()
            .filter(|r| !matches!(r, Record::Spot(s) if s.instrument == "di"))
            .cloned()
            .collect(),
        CalibratorSettings::default(),
    );
    let last_without = matrices(&without).last().unwrap().clone();
    assert_eq!(last.spots_used, last_without.spots_used + 1);

    // Without its own lateness it is late: reported, not fitted.
    let out = calibrate(records, CalibratorSettings::default());
    assert_eq!(status_of(&out, spot.t_ns), [BaselineStatus::Late]);
}

#[test]
fn the_late_reading_gives_the_same_matrices_however_the_input_is_batched() {
    let (by_hour, _) = session(3600);
    let (by_minute, _) = session(60);
    // Compared as text: the matrices hold NaN where a value is undetermined.
    let text = |m: Vec<CalibrationMatrix>| format!("{m:?}");
    assert_eq!(
        text(matrices(&calibrate(by_hour, with_di_lateness()))),
        text(matrices(&calibrate(by_minute, with_di_lateness())))
    );
}

/// Under the state estimate the late reading, filtered when due three and a half days later,
/// re-filters from its instant: the final estimate has the same bits as when the reading came
/// in on time and was filtered in time order.
#[test]
fn under_the_state_estimate_a_late_reading_gives_the_bits_of_one_on_time() {
    let state = |mut settings: CalibratorSettings| {
        settings.estimator = Estimator::State;
        settings
    };
    let (late, spot) = session(600);
    let (on_time, _) = session_arriving(600, spot.t_ns + 60 * 1_000_000_000);
    let late_out = calibrate(late, state(with_di_lateness()));
    let on_time_out = calibrate(on_time, state(CalibratorSettings::default()));
    assert_eq!(status_of(&late_out, spot.t_ns), [BaselineStatus::Used]);
    assert_eq!(status_of(&on_time_out, spot.t_ns), [BaselineStatus::Used]);
    let last = |out: &[Output]| {
        let m = matrices(out).last().unwrap().clone();
        assert_eq!(m.estimator, Estimator::State);
        // Compared as text: bits, NaN included.
        format!(
            "{:?} {:?} {:?} {:?} {}",
            m.matrix, m.offset, m.covariance, m.state_covariance, m.spots_used
        )
    };
    assert_eq!(last(&late_out), last(&on_time_out));
}
