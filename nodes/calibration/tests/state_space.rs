//! The state-space estimate against what it must reduce to, and against the window method.

use geomag_calibration::lsq::fit_component;
use geomag_calibration::simulate::Scenario;
use geomag_calibration::state_space::{
    Correlation, Noise, Observation, Outcome, StateEstimator, StateSettings,
};
use geomag_calibration::{RobustRule, SpotPair};

/// The exact case: no process noise, φ = 0, σ fixed, the gate off, a diffuse prior.
fn exact() -> StateSettings {
    StateSettings {
        prior_sd: f64::INFINITY,
        offset_drift_nt_per_sqrt_day: 0.0,
        matrix_drift_per_sqrt_day: 0.0,
        gate_sigma: f64::INFINITY,
        noise: Noise::Fixed([0.3, 1.0, 0.15]),
        correlation: Correlation::Fixed(0.0),
        robust: RobustRule::None,
        ..StateSettings::default()
    }
}

fn observations(pairs: &[SpotPair]) -> Vec<Observation> {
    pairs
        .iter()
        .map(|pair| Observation {
            pair: *pair,
            instrument: "autodif".to_string(),
            temperature: [f64::NAN; 2],
        })
        .collect()
}

/// The filter's final estimate and the smoother's at every spot equal batch least squares
/// over all spots, within 1e-6 of its standard errors; so do they when the spots arrive in
/// another order.
#[test]
fn exact_case_reduces_to_batch_least_squares() {
    let scenario = Scenario::paper_case(3);
    let pairs = scenario.spot_pairs();
    assert!(pairs.len() > 150, "{}", pairs.len());
    let settings = exact();
    let mut estimator = StateEstimator::new(&settings, None);
    for o in observations(&pairs) {
        let outcome = estimator.observe(&settings, o).outcome;
        assert!(
            matches!(outcome, Outcome::Used | Outcome::Startup),
            "{outcome:?}"
        );
    }
    let reference = estimator.reference().unwrap();
    let check = |posterior: &[geomag_calibration::state_space::Posterior; 3], what: &str| {
        for c in 0..3 {
            let x: Vec<[f64; 3]> = pairs.iter().map(|p| p.variometer).collect();
            let y: Vec<f64> = pairs.iter().map(|p| p.spot[c]).collect();
            let batch = fit_component(&x, &y, &vec![1.0; pairs.len()]).unwrap();
            for j in 0..3 {
                let error = (posterior[c].mean[j] - batch.slopes[j]).abs();
                assert!(
                    error <= 1e-6 * batch.std_error_slopes[j],
                    "{what}: m[{c}][{j}] {} vs {} (SE {})",
                    posterior[c].mean[j],
                    batch.slopes[j],
                    batch.std_error_slopes[j]
                );
            }
            let offset = posterior[c].offset(&reference);
            assert!(
                (offset - batch.intercept).abs() <= 1e-6 * batch.std_error_intercept,
                "{what}: offset[{c}] {offset} vs {} (SE {})",
                batch.intercept,
                batch.std_error_intercept
            );
        }
    };
    check(&estimator.posterior().unwrap(), "filter");
    let smoothed = estimator.smoothed();
    assert_eq!(smoothed.len(), pairs.len() - 7);
    for (k, posterior) in smoothed.iter().enumerate() {
        check(posterior, &format!("smoother at step {k}"));
    }
    // Reversed arrival after the start: each spot re-filters from its instant.
    let mut reordered = StateEstimator::new(&settings, None);
    let all = observations(&pairs);
    for o in all[..8].iter().chain(all[8..].iter().rev()) {
        reordered.observe(&settings, o.clone());
    }
    check(&reordered.posterior().unwrap(), "reordered");
}

/// The simulated corpus through the calibration node, both estimators on the same inputs.
mod corpus {
    use crate::common::{alerts, chi2_mean_interval, draw, feed_with_spots, matrices, run_with};
    use geomag_calibration::feed::Record;
    use geomag_calibration::lsq::{fit_component, fit_mean};
    use geomag_calibration::simulate::{Scenario, Storm, Tilt};
    use geomag_calibration::state_space::Track;
    use geomag_calibration::SpotPair;
    use geomag_calibration::{Calibrator, CalibratorSettings, Output};
    use geomag_messages::time::{NANOS_PER_DAY, NANOS_PER_HOUR};
    use geomag_messages::{
        AbsoluteSpot, AlertKind, BaselineStatus, CalibrationMatrix, Estimator, Model,
    };
    use nalgebra::{Matrix3, Vector3};

    const SEEDS: u64 = 4;

    /// A standard normal draw (Box–Muller).
    fn normal(seed: u64, k: u64) -> f64 {
        let (a, b) = (1.0 - draw(seed, 2 * k), draw(seed, 2 * k + 1));
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }

    /// A class of the corpus: its name, its session for a seed, and how the node receives it.
    struct Class {
        name: &'static str,
        session: fn(u64) -> Scenario,
        inputs: Inputs,
    }

    /// What the node receives of a session beyond the scenario's own spots and variometer.
    #[derive(Clone, Copy)]
    enum Inputs {
        /// As the scenario makes them: white spot noise, a complete record.
        AsSimulated,
        /// AR(1) spot noise with this φ between successive spots (the scenario's spots are
        /// then exact and this noise, of the scenario's σ, is added).
        Ar1(f64),
        /// The variometer record missing over these spans (hours from the start, length in
        /// hours): the spots inside are uncovered.
        Gaps(&'static [(f64, f64)]),
        /// Besides the AutoDIF, a DI reading each day at 10:40 (σ 0.2 nT per component) typed
        /// in two days later, with the variometer values it was reduced with; the node gives
        /// the `di` instrument three days of lateness.
        LateDi,
    }

    /// A DI reading's lateness in the `LateDi` class, and its instrument's in the node.
    const DI_TYPED_IN_AFTER_NS: i64 = 2 * NANOS_PER_DAY;
    const DI_LATENESS_NS: i64 = 3 * NANOS_PER_DAY;

    fn paper(seed: u64) -> Scenario {
        Scenario::paper_case(seed)
    }

    /// An HEZ record at a declination of −30°: the matrix is mostly a rotation about Z.
    fn hez(seed: u64) -> Scenario {
        Scenario::paper_case(seed).with_matrix(Scenario::rotation(0.3, -0.2, -30.0))
    }

    fn storm(seed: u64) -> Scenario {
        Scenario::random_case(seed)
    }

    fn quiet(seed: u64) -> Scenario {
        let mut s = Scenario::random_case(seed);
        s.field.storms.clear();
        s
    }

    /// A storm on the first day, then eight quiet days: the window has forgotten it by the end.
    fn storm_then_quiet(seed: u64) -> Scenario {
        let mut s = Scenario::paper_case(seed);
        s.duration_ns = 9 * NANOS_PER_DAY;
        s.field.storms = vec![Storm {
            onset_ns: s.start_ns + 8 * NANOS_PER_HOUR,
            depth_nt: 250.0,
            recovery_hours: 8.0,
        }];
        s
    }

    /// The sensor tilting about north at 0.02°/day from the second day.
    fn tilt(seed: u64) -> Scenario {
        let mut s = Scenario::paper_case(seed);
        s.variometer.tilt = Some(Tilt {
            start_ns: s.start_ns + NANOS_PER_DAY,
            axis: 0,
            rate_deg_per_day: 0.02,
        });
        s
    }

    /// A step of the offsets on the third day.
    fn jump(seed: u64) -> Scenario {
        let mut s = Scenario::paper_case(seed);
        s.variometer.jumps = vec![(s.start_ns + 62 * NANOS_PER_HOUR, [6.0, -5.0, 4.0])];
        s
    }

    /// Three blunders of 12–20 nT.
    fn blunders(seed: u64) -> Scenario {
        let mut s = Scenario::paper_case(seed);
        s.spots.blunders = vec![
            (30, [15.0, 0.0, 0.0]),
            (90, [0.0, 20.0, 0.0]),
            (150, [0.0, 0.0, -12.0]),
        ];
        s
    }

    /// The offsets wandering as a random walk of 0.25 nT/√day per component (INTERMAGNET's
    /// 5 nT/year long-term stability), in hourly steps, on the random instruments with storms.
    fn wandering(seed: u64) -> Scenario {
        wander(Scenario::random_case(seed), seed)
    }

    /// `s` with its offsets wandering as in [`wandering`] over its whole duration.
    fn wander(mut s: Scenario, seed: u64) -> Scenario {
        let hours = s.duration_ns / NANOS_PER_HOUR;
        let step_sd = 0.25 / 24f64.sqrt();
        s.variometer.jumps = (1..hours)
            .map(|h| {
                let k = 3 * h as u64;
                (
                    s.start_ns + h * NANOS_PER_HOUR,
                    [0u64, 1, 2].map(|c| step_sd * normal(seed ^ 0x3A4D, k + c)),
                )
            })
            .collect();
        s
    }

    const CLASSES: [Class; 12] = [
        Class {
            name: "paper (15°)",
            session: paper,
            inputs: Inputs::AsSimulated,
        },
        Class {
            name: "HEZ at D = −30°",
            session: hez,
            inputs: Inputs::AsSimulated,
        },
        Class {
            name: "storms",
            session: storm,
            inputs: Inputs::AsSimulated,
        },
        Class {
            name: "quiet",
            session: quiet,
            inputs: Inputs::AsSimulated,
        },
        Class {
            name: "storm then quiet",
            session: storm_then_quiet,
            inputs: Inputs::AsSimulated,
        },
        Class {
            name: "tilt",
            session: tilt,
            inputs: Inputs::AsSimulated,
        },
        Class {
            name: "jump",
            session: jump,
            inputs: Inputs::AsSimulated,
        },
        Class {
            name: "blunders",
            session: blunders,
            inputs: Inputs::AsSimulated,
        },
        Class {
            name: "AR(1) φ = 0.35",
            session: paper,
            inputs: Inputs::Ar1(0.35),
        },
        Class {
            name: "gaps",
            session: paper,
            // Six hours across the storm's onset, two on day 3, half an hour on day 4.
            inputs: Inputs::Gaps(&[(27.0, 6.0), (55.0, 2.0), (80.5, 0.5)]),
        },
        Class {
            name: "late DI readings",
            session: paper,
            inputs: Inputs::LateDi,
        },
        Class {
            name: "wandering offsets",
            session: wandering,
            inputs: Inputs::AsSimulated,
        },
    ];

    /// The node's inputs: one sample a minute and the two around each spot (as
    /// `common::feed`), with the class's spots and record.
    fn feed(scenario: &Scenario, inputs: Inputs) -> Vec<Record> {
        let mut spots = scenario.spots();
        match inputs {
            Inputs::AsSimulated | Inputs::LateDi => {}
            Inputs::Ar1(phi) => {
                let sigma = scenario.spots.noise_nt;
                let mut noise = [0.0; 3];
                for (k, spot) in spots.iter_mut().enumerate() {
                    let truth = scenario.true_field(spot.t_ns);
                    for c in 0..3 {
                        let white = normal(scenario.seed ^ (0x5EED << c), k as u64);
                        noise[c] = if k == 0 {
                            white
                        } else {
                            phi * noise[c] + (1.0 - phi * phi).sqrt() * white
                        };
                        spot.xyz[c] = truth[c] + sigma[c] * noise[c];
                    }
                }
            }
            Inputs::Gaps(gaps) => {
                let missing = |t_ns: i64| {
                    gaps.iter().any(|(from_h, hours)| {
                        let from = scenario.start_ns + (from_h * NANOS_PER_HOUR as f64) as i64;
                        (from..from + (hours * NANOS_PER_HOUR as f64) as i64).contains(&t_ns)
                    })
                };
                let mut records = feed_with_spots(scenario, spots);
                for record in &mut records {
                    if let Record::Variometer(batch) = record {
                        batch.samples.retain(|s| !missing(s.t_ns));
                    }
                }
                records.retain(|r| !matches!(r, Record::Variometer(b) if b.samples.is_empty()));
                return records;
            }
        }
        let mut records = feed_with_spots(scenario, spots);
        if matches!(inputs, Inputs::LateDi) {
            for day in 0..scenario.duration_ns / NANOS_PER_DAY {
                let t_ns = scenario.start_ns + day * NANOS_PER_DAY + 640 * 60 * 1_000_000_000;
                let truth = scenario.true_field(t_ns);
                let xyz = [0, 1, 2].map(|c| {
                    truth[c] + 0.2 * normal(scenario.seed ^ 0xD1, 3 * day as u64 + c as u64)
                });
                let mut reading = AbsoluteSpot::new(&scenario.station, "di", t_ns, xyz);
                let k = ((t_ns - scenario.start_ns) / scenario.sample_interval_ns) as u64;
                reading.variometer = Some(scenario.variometer_sample(k).uvw);
                let typed_in = t_ns + DI_TYPED_IN_AFTER_NS;
                let at = records
                    .iter()
                    .position(
                        |r| matches!(r, Record::Variometer(b) if b.samples[0].t_ns > typed_in),
                    )
                    .unwrap_or(records.len());
                records.insert(at, Record::Spot(reading));
            }
        }
        records
    }

    fn run(records: &[Record], estimator: Estimator) -> Vec<Output> {
        run_keeping(records, estimator).1
    }

    /// The node with the state estimate's whole history kept (the smoother's input), and its
    /// outputs.
    fn run_keeping(records: &[Record], estimator: Estimator) -> (Calibrator, Vec<Output>) {
        let mut settings = CalibratorSettings {
            estimator,
            keep_state_history: true,
            ..CalibratorSettings::default()
        };
        settings
            .lateness_for
            .insert("di".to_string(), DI_LATENESS_NS);
        let mut node = Calibrator::new(settings);
        let mut out = Vec::new();
        for record in records {
            node.on_record(record.clone(), &mut out);
        }
        node.flush(&mut out);
        (node, out)
    }

    /// A node keeps a lean history (the filter state at every `CHECKPOINT_STEPS`th step):
    /// it publishes the same bits as with the whole history kept, where late readings
    /// re-filter days back and events re-open states a few spots back.
    #[test]
    fn a_lean_history_publishes_the_same_bits_as_the_whole_one() {
        for class in CLASSES
            .iter()
            .filter(|c| matches!(c.name, "late DI readings" | "jump" | "tilt" | "blunders"))
        {
            let scenario = (class.session)(2);
            let records = feed(&scenario, class.inputs);
            let (_, whole) = run_keeping(&records, Estimator::State);
            let mut settings = CalibratorSettings {
                estimator: Estimator::State,
                ..CalibratorSettings::default()
            };
            settings
                .lateness_for
                .insert("di".to_string(), DI_LATENESS_NS);
            let mut node = Calibrator::new(settings);
            let mut lean = Vec::new();
            for record in &records {
                node.on_record(record.clone(), &mut lean);
            }
            node.flush(&mut lean);
            assert_eq!(whole.len(), lean.len(), "{}", class.name);
            for (a, b) in whole.iter().zip(&lean) {
                // Debug prints each f64 in its shortest round-trip form: equal text, equal bits.
                assert_eq!(format!("{a:?}"), format!("{b:?}"), "{}", class.name);
            }
        }
    }

    /// Per component, the smoothed corrected field's error over its per-sample uncertainty
    /// (`Track::sigma_at`) at one sample drawn from `from_ns` on.
    fn sample_errors(
        scenario: &Scenario,
        records: &[Record],
        track: &Track,
        from_ns: i64,
    ) -> [f64; 3] {
        let samples: Vec<_> = records
            .iter()
            .filter_map(|r| match r {
                Record::Variometer(b) => Some(b.samples.iter().filter(|s| s.t_ns >= from_ns)),
                _ => None,
            })
            .flatten()
            .collect();
        [0, 1, 2].map(|c| {
            let k = (draw(scenario.seed ^ 0x51C3A, c as u64) * samples.len() as f64) as usize;
            let s = samples[k.min(samples.len() - 1)];
            let (m, o) = track.transform_at(s.t_ns);
            let x = (0..3).map(|j| m[c][j] * s.uvw[j]).sum::<f64>() + o[c];
            (x - scenario.true_field(s.t_ns)[c]) / track.sigma_at(s.t_ns, &s.uvw, &[f64::NAN; 2])[c]
        })
    }

    /// The true transform `x = M·u + o` at `t_ns`: the tilt rotates both.
    fn truth_at(scenario: &Scenario, t_ns: i64) -> ([[f64; 3]; 3], [f64; 3]) {
        let m = Matrix3::from_fn(|i, j| scenario.variometer.matrix[i][j]);
        let o = Vector3::from(scenario.variometer.offset_at(scenario.start_ns, t_ns));
        // The tilted sensor sees Rᵀ·b: b = R·(M·u + o), R the rotation `seen` undoes.
        let r = match scenario.variometer.tilt {
            Some(tilt) => {
                let columns: Vec<Vector3<f64>> = (0..3)
                    .map(|j| tilt.seen(t_ns, Vector3::ith(j, 1.0)))
                    .collect();
                Matrix3::from_columns(&columns).transpose()
            }
            None => Matrix3::identity(),
        };
        let (rm, ro) = (r * m, r * o);
        (
            [0, 1, 2].map(|i| [rm[(i, 0)], rm[(i, 1)], rm[(i, 2)]]),
            [ro[0], ro[1], ro[2]],
        )
    }

    /// Per component, the errors of `matrix` at ±`excursion` nT from `centre` along U, V and
    /// W (six points), against the truth at the session's end, with their predicted 1-σ.
    fn excursion_errors(
        scenario: &Scenario,
        matrix: &CalibrationMatrix,
        centre: [f64; 3],
        excursion: f64,
    ) -> [Vec<(f64, f64)>; 3] {
        let (m, o) = truth_at(scenario, scenario.start_ns + scenario.duration_ns);
        [0, 1, 2].map(|c| {
            let mut errors = Vec::new();
            for j in 0..3 {
                for sign in [-1.0, 1.0] {
                    let mut u = centre;
                    u[j] += sign * excursion;
                    let est =
                        (0..3).map(|i| matrix.matrix[c][i] * u[i]).sum::<f64>() + matrix.offset[c];
                    let tru = (0..3).map(|i| m[c][i] * u[i]).sum::<f64>() + o[c];
                    let g = [u[0], u[1], u[2], 1.0];
                    let variance: f64 = (0..4)
                        .map(|a| {
                            (0..4)
                                .map(|b| g[a] * matrix.covariance[c][a][b] * g[b])
                                .sum::<f64>()
                        })
                        .sum();
                    errors.push((est - tru, variance.max(0.0).sqrt()));
                }
            }
            errors
        })
    }

    /// The squared errors of all components and their count.
    fn total((sum, n): ([f64; 3], usize)) -> (f64, usize) {
        (sum.iter().sum(), 3 * n)
    }

    /// Per component, the squared errors of the streamed corrected field from `from_ns` on,
    /// and the count.
    fn streamed_squares(scenario: &Scenario, out: &[Output], from_ns: i64) -> ([f64; 3], usize) {
        let (mut sum, mut n) = ([0.0; 3], 0);
        for o in out {
            let Output::Corrected(batch) = o else {
                continue;
            };
            for s in batch.samples.iter().filter(|s| s.t_ns >= from_ns) {
                let truth = scenario.true_field(s.t_ns);
                for c in 0..3 {
                    sum[c] += (s.xyz[c] - truth[c]).powi(2);
                }
                n += 1;
            }
        }
        (sum, n)
    }

    /// Per component, the squared errors of `track`'s corrected field from `from_ns` on.
    fn track_squares(
        scenario: &Scenario,
        records: &[Record],
        track: &Track,
        from_ns: i64,
    ) -> ([f64; 3], usize) {
        transform_squares(scenario, records, from_ns, |t| track.transform_at(t))
    }

    /// Per component, the squared errors of the adjusted-style field (recomputed at each
    /// UTC day's noon) from `from_ns` on.
    fn adjusted_squares(
        scenario: &Scenario,
        records: &[Record],
        pairs: &[SpotPair],
        from_ns: i64,
    ) -> ([f64; 3], usize) {
        let mut daily = std::collections::BTreeMap::new();
        transform_squares(scenario, records, from_ns, |t| {
            let day = t.div_euclid(NANOS_PER_DAY);
            *daily
                .entry(day)
                .or_insert_with(|| adjusted_style(pairs, day * NANOS_PER_DAY + NANOS_PER_DAY / 2))
        })
    }

    /// Per component, the squared errors of `M·u + o` (`transform_at(t)`) from `from_ns` on.
    fn transform_squares(
        scenario: &Scenario,
        records: &[Record],
        from_ns: i64,
        mut transform_at: impl FnMut(i64) -> ([[f64; 3]; 3], [f64; 3]),
    ) -> ([f64; 3], usize) {
        let (mut sum, mut n) = ([0.0; 3], 0);
        for r in records {
            let Record::Variometer(batch) = r else {
                continue;
            };
            for s in batch.samples.iter().filter(|s| s.t_ns >= from_ns) {
                let (m, o) = transform_at(s.t_ns);
                let truth = scenario.true_field(s.t_ns);
                for c in 0..3 {
                    let x = (0..3).map(|j| m[c][j] * s.uvw[j]).sum::<f64>() + o[c];
                    sum[c] += (x - truth[c]).powi(2);
                }
                n += 1;
            }
        }
        (sum, n)
    }

    /// The spots a node used, paired as it paired them (`before = spot − u`).
    fn used_pairs(out: &[Output], records: &[Record]) -> Vec<SpotPair> {
        let spots: std::collections::HashMap<i64, [f64; 3]> = records
            .iter()
            .filter_map(|r| match r {
                Record::Spot(s) => Some((s.t_ns, s.xyz)),
                _ => None,
            })
            .collect();
        out.iter()
            .filter_map(|o| match o {
                Output::Baseline(b) if b.status == BaselineStatus::Used => {
                    let spot = spots[&b.t_ns];
                    Some(SpotPair {
                        t_ns: b.t_ns,
                        spot,
                        variometer: [0, 1, 2].map(|c| spot[c] - b.before[c]),
                        sigma: None,
                    })
                }
                _ => None,
            })
            .collect()
    }

    /// geomag-algorithms' adjusted matrices as their description gives them (its `Affine`):
    /// at `at_ns`, the matrix by least squares over all the spots weighted by
    /// exp(−|t − at|/100 days), acausal, then the offsets as the mean of `spot − M·u` weighted
    /// by exp(−|t − at|/10 days). Written here from that description.
    fn adjusted_style(pairs: &[SpotPair], at_ns: i64) -> ([[f64; 3]; 3], [f64; 3]) {
        let weights = |memory_days: f64| -> Vec<f64> {
            pairs
                .iter()
                .map(|p| {
                    (-((p.t_ns - at_ns).abs() as f64 / NANOS_PER_DAY as f64) / memory_days).exp()
                })
                .collect()
        };
        let u: Vec<[f64; 3]> = pairs.iter().map(|p| p.variometer).collect();
        let (slow, fast) = (weights(100.0), weights(10.0));
        let matrix = [0, 1, 2].map(|c| {
            let y: Vec<f64> = pairs.iter().map(|p| p.spot[c]).collect();
            fit_component(&u, &y, &slow)
                .expect("a determined session")
                .slopes
        });
        let offset = [0, 1, 2].map(|c| {
            let b: Vec<f64> = pairs
                .iter()
                .map(|p| p.spot[c] - (0..3).map(|j| matrix[c][j] * p.variometer[j]).sum::<f64>())
                .collect();
            fit_mean(&b, &fast).expect("spots").mean
        });
        (matrix, offset)
    }

    /// The adjusted-style calibration as a matrix message (no covariance: it publishes none).
    fn as_matrix(
        matrix: [[f64; 3]; 3],
        offset: [f64; 3],
        like: &CalibrationMatrix,
    ) -> CalibrationMatrix {
        CalibrationMatrix {
            matrix,
            offset,
            covariance: [[[f64::NAN; 4]; 4]; 3],
            ..like.clone()
        }
    }

    /// One class's figures per estimator (window, state, adjusted-style): RMS error at ±200 nT
    /// of the final matrix, RMS error of the corrected field, and the normalised errors of the
    /// state estimate.
    struct Figures {
        excursion_rms: [f64; 3],
        /// Window, state (streamed: filtered), adjusted-style, state smoothed (`run`).
        corrected_rms: [f64; 4],
        normalised: Vec<f64>,
        /// (smoothed corrected − truth)/σ of the per-sample uncertainty, one sample per seed and
        /// component.
        sample_normalised: Vec<f64>,
    }

    fn figures(class: &Class) -> Figures {
        let mut excursion = [(0.0, 0usize); 3];
        let mut corrected = [(0.0, 0usize); 4];
        let mut normalised = Vec::new();
        let mut sample_normalised = Vec::new();
        for seed in 1..=SEEDS {
            let scenario = (class.session)(seed);
            let records = feed(&scenario, class.inputs);
            let outs = [Estimator::Window, Estimator::State].map(|e| run(&records, e));
            let (state_node, _) = run_keeping(&records, Estimator::State);
            let track = state_node
                .track(&scenario.station, &scenario.sensor)
                .expect("the state estimate started");
            let from_ns = matrices(&outs[0])
                .iter()
                .find(|m| m.model == Model::Full)
                .map_or(i64::MAX, |m| m.t_ns);
            let samples: Vec<[f64; 3]> = records
                .iter()
                .filter_map(|r| match r {
                    Record::Variometer(b) => {
                        Some(b.samples.iter().map(|s| s.uvw).collect::<Vec<_>>())
                    }
                    _ => None,
                })
                .flatten()
                .collect();
            let n = samples.len() as f64;
            let centre = [0, 1, 2].map(|j| samples.iter().map(|u| u[j]).sum::<f64>() / n);
            let pairs = used_pairs(&outs[0], &records);
            let end = scenario.start_ns + scenario.duration_ns;
            let (m, o) = adjusted_style(&pairs, end);
            let adjusted = as_matrix(m, o, matrices(&outs[0]).last().unwrap());
            for (e, _) in excursion_errors(&scenario, &adjusted, centre, 200.0)
                .iter()
                .flatten()
            {
                excursion[2].0 += e * e;
                excursion[2].1 += 1;
            }
            let (sum, count) = total(adjusted_squares(&scenario, &records, &pairs, from_ns));
            corrected[2].0 += sum;
            corrected[2].1 += count;
            let (sum, count) = total(track_squares(&scenario, &records, &track, from_ns));
            corrected[3].0 += sum;
            corrected[3].1 += count;
            sample_normalised.extend(sample_errors(&scenario, &records, &track, from_ns));
            if matches!(class.inputs, Inputs::LateDi) {
                let readings: Vec<i64> = records
                    .iter()
                    .filter_map(|r| match r {
                        Record::Spot(s) if s.instrument == "di" => Some(s.t_ns),
                        _ => None,
                    })
                    .collect();
                for out in &outs {
                    let used = used_pairs(out, &records);
                    assert!(
                        readings.iter().all(|t| used.iter().any(|p| p.t_ns == *t)),
                        "seed {seed}: every late DI reading is used"
                    );
                }
            }
            for (k, out) in outs.iter().enumerate() {
                let last = matrices(out).last().copied().cloned().expect("a matrix");
                let at_100 = excursion_errors(&scenario, &last, centre, 100.0);
                for (c, errors) in excursion_errors(&scenario, &last, centre, 200.0)
                    .iter()
                    .enumerate()
                {
                    for (e, _) in errors {
                        excursion[k].0 += e * e;
                        excursion[k].1 += 1;
                    }
                    if k == 1 {
                        // Two normalised errors per session and component, at +100 nT and
                        // +200 nT along its own axis.
                        for (e, sigma) in [at_100[c][2 * c + 1], errors[2 * c + 1]] {
                            normalised.push(e / sigma);
                        }
                    }
                }
                let (sum, count) = total(streamed_squares(&scenario, out, from_ns));
                corrected[k].0 += sum;
                corrected[k].1 += count;
            }
        }
        Figures {
            excursion_rms: excursion.map(|(s, n)| (s / n as f64).sqrt()),
            corrected_rms: corrected.map(|(s, n)| (s / n as f64).sqrt()),
            normalised,
            sample_normalised,
        }
    }

    /// docs/guide.md's table ("State estimate"): per class the errors of both estimators and of a
    /// USGS-adjusted-style fit; the state estimate within 1.1× the window's everywhere, better
    /// where a window forgets (storm then quiet) or refits across a change (jump, tilt), its
    /// smoothed corrected field better than the adjusted-style one across a change, and its
    /// covariance honest.
    #[test]
    fn the_state_estimate_is_at_least_as_good_as_the_window_on_every_class() {
        let mut normalised = Vec::new();
        let mut sample_normalised = Vec::new();
        let mut failures = Vec::new();
        eprintln!(
            "| class | ±200 nT: window, state, adjusted | corrected: window, state, adjusted, state smoothed |"
        );
        for class in &CLASSES {
            let f = figures(class);
            let [e0, e1, e2] = f.excursion_rms;
            let [c0, c1, c2, c3] = f.corrected_rms;
            eprintln!(
                "| {} | {e0:.3}, {e1:.3}, {e2:.3} | {c0:.3}, {c1:.3}, {c2:.3}, {c3:.3} |",
                class.name
            );
            let must_win = matches!(class.name, "storm then quiet" | "jump" | "tilt");
            let [c0, c1, ..] = f.corrected_rms;
            let [e0, e1, _] = f.excursion_rms;
            for (what, [window, state]) in [("±200 nT", [e0, e1]), ("corrected", [c0, c1])] {
                let limit = if must_win { window } else { 1.1 * window };
                if state.is_nan() || state > limit {
                    failures.push(format!(
                        "{}: {what}: state {state:.3} nT vs window {window:.3} nT",
                        class.name
                    ));
                }
            }
            // Where the offsets or the matrix wander, the smoothed estimate (what `run`
            // applies) beats the adjusted-style fit, whose 10- and 100-day memories average
            // across the change; so does the matrix where the offsets wander.
            if class.name == "wandering offsets" && (e1.is_nan() || e1 >= e2) {
                failures.push(format!(
                    "{}: ±200 nT: state {e1:.3} nT vs adjusted-style {e2:.3} nT",
                    class.name
                ));
            }
            if matches!(class.name, "jump" | "tilt" | "wandering offsets")
                && (c3.is_nan() || c3 >= c2)
            {
                failures.push(format!(
                    "{}: corrected: state smoothed {c3:.3} nT vs adjusted-style {c2:.3} nT",
                    class.name
                ));
            }
            normalised.extend(f.normalised);
            sample_normalised.extend(f.sample_normalised);
        }
        for (what, errors) in [
            ("normalised errors at ±100, ±200 nT", &normalised),
            ("normalised per-sample errors", &sample_normalised),
        ] {
            let rms2 = errors.iter().map(|z| z * z).sum::<f64>() / errors.len() as f64;
            let (lo, hi) = chi2_mean_interval(errors.len());
            eprintln!(
                "{what}: mean square {rms2:.3} over {} (χ² interval {lo:.3}–{hi:.3})",
                errors.len()
            );
            if !(lo..=hi).contains(&rms2) {
                failures.push(format!(
                    "{what}: mean square {rms2:.3} outside {lo:.3}–{hi:.3}"
                ));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    /// 50 fault-free sessions of 4 days (200 station-days), storms of random depth on random
    /// instruments: no jump and no drift alert under the state estimate; scale and
    /// orientation alerts (a slope beyond 4 SE and beyond INTERMAGNET's tolerance) within
    /// docs/guide.md's bound of one per 100 station-days under either estimator.
    #[test]
    fn two_hundred_station_days_raise_no_false_jump_or_drift() {
        let mut false_alarms = Vec::new();
        let mut false_verdicts = [0, 0];
        for seed in 100..150 {
            let scenario = Scenario::random_case(seed);
            for (k, estimator) in [Estimator::State, Estimator::Window]
                .into_iter()
                .enumerate()
            {
                let out = run_with(
                    &scenario,
                    CalibratorSettings {
                        estimator,
                        ..CalibratorSettings::default()
                    },
                );
                if estimator == Estimator::State {
                    for kind in [AlertKind::Jump, AlertKind::Drift] {
                        for a in alerts(&out, kind).into_iter().filter(|a| !a.cleared) {
                            false_alarms.push(format!("seed {seed}: {}", a.text));
                        }
                    }
                }
                for kind in [AlertKind::Scale, AlertKind::Orientation] {
                    for a in alerts(&out, kind).into_iter().filter(|a| !a.cleared) {
                        eprintln!("seed {seed}, {estimator:?}: {}", a.text);
                        false_verdicts[k] += 1;
                    }
                }
            }
        }
        eprintln!(
            "false scale/orientation alerts in 200 station-days: state {}, window {}",
            false_verdicts[0], false_verdicts[1]
        );
        assert!(false_alarms.is_empty(), "{false_alarms:#?}");
        assert!(false_verdicts.iter().all(|n| *n <= 2), "{false_verdicts:?}");
    }

    /// The publication levels on one estimate: 60-day sessions whose offsets wander as a
    /// random walk. Level 4 is the smoother over all 60 days; level 3 the smoother over the
    /// inputs up to 10 days after the first month (day 40), applied to that month. The
    /// smoothed field is closer to the truth than the streamed (filtered) one, and its RMS
    /// error at most half the USGS-adjusted-style fit's; per seed, the first month's mean of
    /// level 3 − level 4 is within 3× its predicted SD (a month shares one state error: the
    /// SD is bounded by the month's mean of √(σ₃² − σ₄²), the variance of the difference of
    /// two nested estimates); the per-sample normalised errors (corrected − truth)/σ of both,
    /// one draw per seed and component, and the stream's (a batch's largest error over its
    /// `sigma_nt`), have a mean square inside the χ² 0.001–0.999 interval.
    #[test]
    fn sixty_days_give_honest_levels_from_one_estimate() {
        const SEEDS_60: u64 = 6;
        let (mut streamed, mut smoothed, mut adjusted) =
            ([(0.0, 0usize); 3], [(0.0, 0usize); 3], [(0.0, 0usize); 3]);
        let mut normalised = [Vec::new(), Vec::new(), Vec::new()];
        let mut failures = Vec::new();
        eprintln!("| seed | month 1: mean of level 3 − level 4 (nT) | 3 × predicted SD (nT) |");
        for seed in 1..=SEEDS_60 {
            let mut scenario = Scenario::random_case(seed);
            scenario.duration_ns = 60 * NANOS_PER_DAY;
            let scenario = wander(scenario, seed);
            let month_end = scenario.start_ns + 30 * NANOS_PER_DAY;
            let records = feed(&scenario, Inputs::AsSimulated);
            let (definitive_node, out) = run_keeping(&records, Estimator::State);
            let definitive = definitive_node
                .track(&scenario.station, &scenario.sensor)
                .expect("the state estimate started");
            let early: Vec<Record> = records
                .iter()
                .filter(|r| r.t_ns() <= month_end + 10 * NANOS_PER_DAY)
                .cloned()
                .collect();
            let (qd_node, _) = run_keeping(&early, Estimator::State);
            let qd = qd_node
                .track(&scenario.station, &scenario.sensor)
                .expect("the state estimate started");
            let from_ns = definitive.points[0].t_ns;
            for (sums, (sum, n)) in [
                (&mut streamed, streamed_squares(&scenario, &out, from_ns)),
                (
                    &mut smoothed,
                    track_squares(&scenario, &records, &definitive, from_ns),
                ),
                (
                    &mut adjusted,
                    adjusted_squares(&scenario, &records, &used_pairs(&out, &records), from_ns),
                ),
            ] {
                for c in 0..3 {
                    sums[c].0 += sum[c];
                    sums[c].1 += n;
                }
            }
            // The first month: level 3 − level 4 and its predicted SD, per component.
            let month: Vec<&geomag_messages::VariometerSample> = records
                .iter()
                .filter_map(|r| match r {
                    Record::Variometer(b) => Some(b.samples.iter()),
                    _ => None,
                })
                .flatten()
                .filter(|s| (from_ns..month_end).contains(&s.t_ns))
                .collect();
            let corrected = |track: &Track, s: &geomag_messages::VariometerSample| {
                let (m, o) = track.transform_at(s.t_ns);
                [0, 1, 2].map(|c| (0..3).map(|j| m[c][j] * s.uvw[j]).sum::<f64>() + o[c])
            };
            // The smoother scales each track's covariances by its own final noise estimate σ̂²:
            // the variances are compared on level 4's.
            let factor =
                |track: &Track, c: usize| track.points[0].smoothed[c].scale.variance_factor();
            let rescale = [0, 1, 2].map(|c| factor(&definitive, c) / factor(&qd, c));
            let (mut mean, mut sd) = ([0.0; 3], [0.0; 3]);
            for s in &month {
                let (x3, x4) = (corrected(&qd, s), corrected(&definitive, s));
                let (s3, s4) = (
                    qd.sigma_at(s.t_ns, &s.uvw, &[f64::NAN; 2]),
                    definitive.sigma_at(s.t_ns, &s.uvw, &[f64::NAN; 2]),
                );
                for c in 0..3 {
                    mean[c] += (x3[c] - x4[c]) / month.len() as f64;
                    let variance = s3[c].powi(2) * rescale[c] - s4[c].powi(2);
                    sd[c] += variance.max(0.0).sqrt() / month.len() as f64;
                }
            }
            eprintln!(
                "| {seed} | {:+.5}, {:+.5}, {:+.5} | {:.5}, {:.5}, {:.5} | {rescale:.4?}",
                mean[0],
                mean[1],
                mean[2],
                3.0 * sd[0],
                3.0 * sd[1],
                3.0 * sd[2]
            );
            for c in 0..3 {
                if mean[c].abs() > 3.0 * sd[c] {
                    failures.push(format!(
                        "seed {seed} component {c}: level 3 − level 4 {:.4} nT beyond 3 × {:.4} nT",
                        mean[c], sd[c]
                    ));
                }
            }
            // Level 2, the stream: a batch's sigma_nt over its largest error.
            let batches: Vec<&geomag_messages::CorrectedBatch> = out
                .iter()
                .filter_map(|o| match o {
                    Output::Corrected(b) if b.samples[0].t_ns >= from_ns => Some(b),
                    _ => None,
                })
                .collect();
            for c in 0..3 {
                let i = (draw(seed ^ 0x5717, c as u64) * batches.len() as f64) as usize;
                let batch = batches[i.min(batches.len() - 1)];
                let error = batch
                    .samples
                    .iter()
                    .map(|s| (s.xyz[c] - scenario.true_field(s.t_ns)[c]).abs())
                    .fold(0.0, f64::max);
                normalised[2].push(error / batch.sigma_nt[c]);
            }
            for (k, track) in [&qd, &definitive].into_iter().enumerate() {
                for c in 0..3 {
                    let i = (draw(seed ^ 0x60DA, (3 * k + c) as u64) * month.len() as f64) as usize;
                    let s = month[i.min(month.len() - 1)];
                    let error = corrected(track, s)[c] - scenario.true_field(s.t_ns)[c];
                    normalised[k].push(error / track.sigma_at(s.t_ns, &s.uvw, &[f64::NAN; 2])[c]);
                }
            }
        }
        let rms = |sums: [(f64, usize); 3]| sums.map(|(s, n)| (s / n as f64).sqrt());
        let (streamed, smoothed, adjusted) = (rms(streamed), rms(smoothed), rms(adjusted));
        eprintln!(
            "corrected RMS (nT) X, Y, Z: streamed {streamed:.3?}, smoothed {smoothed:.3?}, adjusted-style {adjusted:.3?} (Peltier & Chulliat: QD − definitive monthly means ≤ 0.3 nT)"
        );
        for c in 0..3 {
            if !(smoothed[c] < streamed[c] && smoothed[c] <= 0.5 * adjusted[c]) {
                failures.push(format!(
                    "component {c}: smoothed {:.3} nT vs streamed {:.3} nT and half the adjusted-style {:.3} nT",
                    smoothed[c],
                    streamed[c],
                    0.5 * adjusted[c]
                ));
            }
        }
        for (name, errors) in [
            "level 3",
            "level 4",
            "level 2 (streamed: a batch's largest error over its sigma_nt)",
        ]
        .iter()
        .zip(&normalised)
        {
            let rms2 = errors.iter().map(|z| z * z).sum::<f64>() / errors.len() as f64;
            let (lo, hi) = chi2_mean_interval(errors.len());
            eprintln!(
                "{name}: normalised per-sample errors, mean square {rms2:.3} over {} (χ² interval {lo:.3}–{hi:.3})",
                errors.len()
            );
            if !(lo..=hi).contains(&rms2) {
                failures.push(format!(
                    "{name}: mean square {rms2:.3} outside {lo:.3}–{hi:.3}"
                ));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }
}
