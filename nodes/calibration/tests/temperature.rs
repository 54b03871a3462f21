//! Temperature terms in the state estimate: simulated variometers whose output follows their
//! sensor and electronics temperatures (a diurnal cycle, a trend, AR(1) noise, coefficients
//! of the order of 1 nT/°C), against a least-squares fit that knows the model, and the same
//! sessions with the terms off.

use crate::common::{alerts, chi2_mean_interval, feed};
use geomag_calibration::feed::Record;
use geomag_calibration::pairing::TemperatureHold;
use geomag_calibration::simulate::{Scenario, TemperatureCycle, TemperatureModel};
use geomag_calibration::state_space::Track;
use geomag_calibration::{Calibrator, CalibratorSettings, Output};
use geomag_messages::time::{NANOS_PER_MINUTE, NANOS_PER_SECOND};
use geomag_messages::{AlertKind, BaselineStatus, CalibrationMatrix, Estimator};
use nalgebra::{DMatrix, DVector};

const SEEDS: u64 = 6;

/// The sensor's temperature: a hut whose heating fails (0.6 °C/day), a 5 °C diurnal range.
const SENSOR: TemperatureCycle = TemperatureCycle {
    mean_c: 20.0,
    diurnal_amplitude_c: 2.5,
    warmest_hour: 14.0,
    trend_c_per_day: 0.6,
    noise_sd_c: 0.15,
    noise_hours: 3.0,
};

/// The electronics': warmer, a wider cycle two hours later, a faster noise.
const ELECTRONICS: TemperatureCycle = TemperatureCycle {
    mean_c: 28.0,
    diurnal_amplitude_c: 4.0,
    warmest_hour: 16.0,
    trend_c_per_day: 0.2,
    noise_sd_c: 0.3,
    noise_hours: 1.5,
};

/// κ per X, Y, Z of the sensor and of the electronics temperature (nT/°C).
const KAPPA_SENSOR: [f64; 3] = [0.8, -0.6, 1.1];
const KAPPA_ELECTRONICS: [f64; 3] = [0.3, 0.25, -0.35];

/// The paper's session with `temperatures` (1: sensor; 2: sensor and electronics), read every
/// minute.
fn session(seed: u64, temperatures: usize) -> Scenario {
    let mut s = Scenario::paper_case(seed);
    let two = temperatures == 2;
    let coefficient = [0, 1, 2].map(|k| {
        [
            KAPPA_SENSOR[k],
            if two { KAPPA_ELECTRONICS[k] } else { 0.0 },
        ]
    });
    s.variometer.temperature = Some(TemperatureModel::new(
        seed,
        s.start_ns,
        s.duration_ns,
        NANOS_PER_MINUTE,
        [Some(SENSOR), two.then_some(ELECTRONICS)],
        coefficient,
    ));
    s
}

fn settings(temperature: bool) -> CalibratorSettings {
    let mut settings = CalibratorSettings {
        estimator: Estimator::State,
        keep_state_history: true,
        ..CalibratorSettings::default()
    };
    settings.state.temperature = temperature;
    settings
}

fn run(records: &[Record], settings: CalibratorSettings) -> (Calibrator, Vec<Output>) {
    let mut node = Calibrator::new(settings);
    let mut out = Vec::new();
    for record in records {
        node.on_record(record.clone(), &mut out);
    }
    node.flush(&mut out);
    (node, out)
}

fn samples(records: &[Record]) -> Vec<geomag_messages::VariometerSample> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::Variometer(b) => Some(b.samples.clone()),
            _ => None,
        })
        .flatten()
        .collect()
}

/// Σ (corrected − truth)² and the count over `records`' samples from `from_ns` on, corrected
/// by `correct(t, u, temperature)`, the temperatures held as the node holds them.
fn squares(
    scenario: &Scenario,
    records: &[Record],
    from_ns: i64,
    correct: impl Fn(i64, &[f64; 3], &[f64; 2]) -> [f64; 3],
) -> (f64, usize) {
    let samples = samples(records);
    let held = TemperatureHold::along(&samples, 5 * NANOS_PER_MINUTE);
    let (mut sum, mut n) = (0.0, 0);
    for (s, t) in samples.iter().zip(&held) {
        if s.t_ns < from_ns {
            continue;
        }
        let x = correct(s.t_ns, &s.uvw, t);
        let truth = scenario.true_field(s.t_ns);
        for c in 0..3 {
            sum += (x[c] - truth[c]).powi(2);
            n += 1;
        }
    }
    (sum, n)
}

/// The smoothed estimate applied: `M(t)·u + o(t) + κ(t)·(T − T_ref)`.
fn track_correction(track: &Track) -> impl Fn(i64, &[f64; 3], &[f64; 2]) -> [f64; 3] + '_ {
    |t, u, temperature| {
        let (m, o) = track.transform_at(t);
        geomag_calibration::baseline::apply_with_temperature(
            &m,
            &o,
            &track.temperature_at(t),
            u,
            temperature,
        )
    }
}

/// A least-squares fit that knows the model: per component, x = m·u + o + Σ κ_j·T_j over the
/// spots the node used (their temperatures as the node paired them), by QR of the design
/// with centred columns; returns the correction it gives.
fn known_model_fit(
    out: &[Output],
    records: &[Record],
    temperatures: usize,
) -> impl Fn(i64, &[f64; 3], &[f64; 2]) -> [f64; 3] {
    let spots: std::collections::HashMap<i64, [f64; 3]> = records
        .iter()
        .filter_map(|r| match r {
            Record::Spot(s) => Some((s.t_ns, s.xyz)),
            _ => None,
        })
        .collect();
    let rows: Vec<([f64; 3], [f64; 2], [f64; 3])> = out
        .iter()
        .filter_map(|o| match o {
            Output::Baseline(b) if b.status == BaselineStatus::Used => {
                let spot = spots[&b.t_ns];
                let u = [0, 1, 2].map(|c| spot[c] - b.before[c]);
                Some((u, b.temperature, spot))
            }
            _ => None,
        })
        .collect();
    let columns = 3 + temperatures;
    let regressors = move |u: &[f64; 3], t: &[f64; 2]| -> Vec<f64> {
        u.iter().chain(&t[..temperatures]).copied().collect()
    };
    let n = rows.len() as f64;
    let mean: Vec<f64> = (0..columns)
        .map(|j| rows.iter().map(|r| regressors(&r.0, &r.1)[j]).sum::<f64>() / n)
        .collect();
    let design = DMatrix::from_fn(rows.len(), columns + 1, |i, j| {
        if j == columns {
            1.0
        } else {
            regressors(&rows[i].0, &rows[i].1)[j] - mean[j]
        }
    });
    let qr = design.qr();
    let (q, r) = (qr.q(), qr.r());
    let fits: Vec<DVector<f64>> = (0..3)
        .map(|k| {
            let y = DVector::from_iterator(rows.len(), rows.iter().map(|r| r.2[k]));
            r.solve_upper_triangular(&(q.transpose() * y))
                .expect("a determined fit")
        })
        .collect();
    move |_, u, t| {
        let g = regressors(u, t);
        [0, 1, 2].map(|k| {
            (0..columns)
                .map(|j| fits[k][j] * (g[j] - mean[j]))
                .sum::<f64>()
                + fits[k][columns]
        })
    }
}

/// One class's figures over the seeds.
#[derive(Default)]
struct Figures {
    /// (κ̂ − κ)/SE, one per seed, component and temperature.
    normalised: Vec<f64>,
    /// RMS of the smoothed corrected field: terms on, terms off; and the known-model fit's (nT).
    rms: [f64; 3],
    /// Uncleared jump and drift alerts, terms on and off.
    jumps_and_drifts: [usize; 2],
    /// Uncleared scale and orientation alerts, terms on and off.
    verdicts: [usize; 2],
}

fn figures(temperatures: usize) -> Figures {
    let mut f = Figures::default();
    let mut sums = [(0.0, 0usize); 3];
    for seed in 1..=SEEDS {
        let scenario = session(seed, temperatures);
        let records = feed(&scenario);
        for (k, on) in [true, false].into_iter().enumerate() {
            let (node, out) = run(&records, settings(on));
            let track = node
                .track(&scenario.station, &scenario.sensor)
                .expect("the state estimate started");
            let from_ns = track.points[0].t_ns;
            let (sum, count) = squares(&scenario, &records, from_ns, track_correction(&track));
            sums[k].0 += sum;
            sums[k].1 += count;
            f.jumps_and_drifts[k] += [AlertKind::Jump, AlertKind::Drift]
                .iter()
                .map(|kind| alerts(&out, *kind).iter().filter(|a| !a.cleared).count())
                .sum::<usize>();
            f.verdicts[k] += [AlertKind::Scale, AlertKind::Orientation]
                .iter()
                .map(|kind| alerts(&out, *kind).iter().filter(|a| !a.cleared).count())
                .sum::<usize>();
            if on {
                let last: &CalibrationMatrix = out
                    .iter()
                    .rev()
                    .find_map(|o| match o {
                        Output::Matrix(m) => Some(m),
                        _ => None,
                    })
                    .expect("a matrix");
                assert_eq!(
                    last.temperature_terms.len(),
                    temperatures,
                    "seed {seed}: a term per temperature the record carries"
                );
                for term in &last.temperature_terms {
                    let truth = if term.temperature.index() == 0 {
                        KAPPA_SENSOR
                    } else {
                        KAPPA_ELECTRONICS
                    };
                    for c in 0..3 {
                        f.normalised.push(
                            (term.coefficient_nt_per_c[c] - truth[c]) / term.std_error_nt_per_c[c],
                        );
                    }
                }
                let known = known_model_fit(&out, &records, temperatures);
                let (sum, count) = squares(&scenario, &records, from_ns, known);
                sums[2].0 += sum;
                sums[2].1 += count;
            }
        }
    }
    f.rms = sums.map(|(s, n)| (s / n as f64).sqrt());
    f
}

/// docs/guide.md's temperature table: with one and with two temperatures, the normalised κ
/// errors have a mean square inside the χ² 0.001–0.999 interval, the smoothed corrected
/// field is within 1.2× the RMS of a least-squares fit that knows the model, no jump or
/// drift alert is raised and scale and orientation alerts stay within the false-alarm bound
/// (one per 100 station-days: at most one in these 24 station-days); with the terms off the
/// field is worse.
#[test]
fn temperature_terms_are_estimated_honestly_and_buy_the_field_back() {
    let mut failures = Vec::new();
    eprintln!(
        "| temperatures | κ mean square (interval) | corrected RMS: on, off, known model (nT) | jump+drift alerts: on, off | scale+orientation: on, off |"
    );
    for temperatures in [1, 2] {
        let f = figures(temperatures);
        let ms = f.normalised.iter().map(|z| z * z).sum::<f64>() / f.normalised.len() as f64;
        let (lo, hi) = chi2_mean_interval(f.normalised.len());
        let [on, off, known] = f.rms;
        eprintln!(
            "| {temperatures} | {ms:.3} ({lo:.3}–{hi:.3}, {}) | {on:.3}, {off:.3}, {known:.3} | {}, {} | {}, {} |",
            f.normalised.len(),
            f.jumps_and_drifts[0],
            f.jumps_and_drifts[1],
            f.verdicts[0],
            f.verdicts[1]
        );
        if !(lo..=hi).contains(&ms) {
            failures.push(format!(
                "{temperatures}: κ mean square {ms:.3} outside {lo:.3}–{hi:.3}"
            ));
        }
        if on.is_nan() || on > 1.2 * known {
            failures.push(format!(
                "{temperatures}: corrected RMS {on:.3} nT vs the known model's {known:.3} nT"
            ));
        }
        if off <= on {
            failures.push(format!(
                "{temperatures}: the terms buy nothing: {off:.3} nT off vs {on:.3} nT on"
            ));
        }
        if f.jumps_and_drifts[0] > 0 {
            failures.push(format!(
                "{temperatures}: {} jump or drift alerts",
                f.jumps_and_drifts[0]
            ));
        }
        if f.verdicts[0] > 1 {
            failures.push(format!(
                "{temperatures}: {} scale or orientation alerts",
                f.verdicts[0]
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A day at 1 Hz whose temperatures come once a minute: every spot is paired, with its
/// temperatures interpolated between the minutes around it, and the estimate carries both
/// terms.
#[test]
fn temperatures_every_minute_beside_a_one_hertz_record_pair_every_spot() {
    let mut scenario = session(3, 2);
    scenario.duration_ns = 24 * 3600 * NANOS_PER_SECOND;
    let records = scenario.records(60);
    let (_, out) = run(&records, settings(true));
    let baselines: Vec<_> = out
        .iter()
        .filter_map(|o| match o {
            Output::Baseline(b) => Some(b),
            _ => None,
        })
        .collect();
    assert_eq!(baselines.len(), scenario.spots().len());
    let model = scenario.variometer.temperature.as_ref().unwrap();
    for b in &baselines {
        assert_ne!(b.status, BaselineStatus::Uncovered, "{b:?}");
        let truth = model.at(scenario.start_ns, b.t_ns);
        for j in 0..2 {
            assert!(
                (b.temperature[j] - truth[j]).abs() < 1e-9,
                "spot at {}: temperature {j} {} vs {}",
                b.t_ns,
                b.temperature[j],
                truth[j]
            );
        }
    }
    let last = out
        .iter()
        .rev()
        .find_map(|o| match o {
            Output::Matrix(m) => Some(m),
            _ => None,
        })
        .unwrap();
    assert_eq!(last.temperature_terms.len(), 2);
}

/// A `replace` event re-opens the temperature coefficients (a new sensor or board has its
/// own): right after it their standard errors are wider than just before, which a `relevel`
/// (matrix and offsets only) leaves them.
#[test]
fn a_replace_event_reopens_the_temperature_coefficients() {
    use geomag_messages::{EventKind, OperatorEvent};
    let scenario = session(4, 2);
    let at = scenario.start_ns + 48 * 3600 * NANOS_PER_SECOND;
    let se_around = |kind: EventKind| -> (f64, f64) {
        let event = OperatorEvent {
            station: scenario.station.clone(),
            sensor: scenario.sensor.clone(),
            t_ns: at,
            kind,
            components: [true; 3],
            note: String::new(),
        };
        let records = geomag_calibration::feed::with_events(feed(&scenario), &[event]);
        let (_, out) = run(&records, settings(true));
        let se = |m: &CalibrationMatrix| m.temperature_terms[0].std_error_nt_per_c[0];
        let matrices: Vec<&CalibrationMatrix> = out
            .iter()
            .filter_map(|o| match o {
                Output::Matrix(m) => Some(m),
                _ => None,
            })
            .collect();
        let before = matrices.iter().rfind(|m| m.t_ns < at).unwrap();
        let after = matrices.iter().find(|m| m.t_ns > at).unwrap();
        (se(before), se(after))
    };
    let (before, after) = se_around(EventKind::Replace);
    assert!(
        after > 3.0 * before,
        "replace: SE {before} then {after} nT/°C"
    );
    let (before, after) = se_around(EventKind::Relevel);
    assert!(
        after < 1.5 * before,
        "relevel: SE {before} then {after} nT/°C"
    );
}
