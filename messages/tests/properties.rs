//! Property tests of the wire contract: every registered message type round-trips, its field
//! description names its fields, and no byte string makes a decoder panic.

use geomag_messages::codec::{self, CodecError};
use geomag_messages::*;
use proptest::prelude::*;

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -1e6f64..1e6,
        1 => Just(f64::NAN),
        1 => any::<f64>(),
    ]
}

fn id() -> impl Strategy<Value = String> {
    "[A-Za-z0-9_.-]{1,12}"
}

fn triple() -> impl Strategy<Value = [f64; 3]> {
    [any_f64(), any_f64(), any_f64()]
}

fn quad() -> impl Strategy<Value = [f64; 4]> {
    [any_f64(), any_f64(), any_f64(), any_f64()]
}

fn sample() -> impl Strategy<Value = VariometerSample> {
    (any::<i64>(), triple(), any_f64(), any_f64(), any_f64()).prop_map(
        |(t_ns, uvw, f, temperature_c, temperature_electronics_c)| VariometerSample {
            t_ns,
            uvw,
            f,
            temperature_c,
            temperature_electronics_c,
        },
    )
}

fn batch() -> impl Strategy<Value = VariometerBatch> {
    (id(), id(), prop::collection::vec(sample(), 0..40)).prop_map(|(station, sensor, samples)| {
        VariometerBatch {
            station,
            sensor,
            samples,
        }
    })
}

fn spot() -> impl Strategy<Value = AbsoluteSpot> {
    (
        id(),
        id(),
        ".{0,8}",
        any::<i64>(),
        triple(),
        any_f64(),
        any_f64(),
        any_f64(),
        prop::option::of(triple()),
        prop::option::of(triple()),
    )
        .prop_map(
            |(station, instrument, pier, t_ns, xyz, f, d_deg, i_deg, sigma, variometer)| {
                AbsoluteSpot {
                    station,
                    instrument,
                    pier,
                    t_ns,
                    xyz,
                    f,
                    d_deg,
                    i_deg,
                    sigma,
                    variometer,
                }
            },
        )
}

fn refusal() -> impl Strategy<Value = Option<Refusal>> {
    prop_oneof![
        Just(None),
        (any::<u32>(), any::<u32>())
            .prop_map(|(got, need)| Some(Refusal::TooFewSpots { got, need })),
        (any_f64(), any_f64()).prop_map(|(condition_number, limit)| Some(
            Refusal::IllConditioned {
                condition_number,
                limit
            }
        )),
        (any_f64(), any_f64()).prop_map(|(uncertainty_nt, limit_nt)| Some(
            Refusal::FieldUncertainty {
                uncertainty_nt,
                limit_nt
            }
        )),
        (triple(), triple())
            .prop_map(|(new, current)| Some(Refusal::Undetermined { new, current })),
        (triple(), triple()).prop_map(|(scale, non_orthogonality_deg)| Some(
            Refusal::Implausible {
                scale,
                non_orthogonality_deg
            }
        )),
    ]
}

fn matrix() -> impl Strategy<Value = CalibrationMatrix> {
    let decomposition = (triple(), triple(), triple(), any::<bool>()).prop_map(
        |(scale, angles, non_orthogonality_deg, reflection)| Decomposition {
            scale,
            alpha_deg: angles[0],
            beta_deg: angles[1],
            gamma_deg: angles[2],
            non_orthogonality_deg,
            reflection,
        },
    );
    (
        (
            id(),
            id(),
            any::<u64>(),
            any::<i64>(),
            any::<bool>(),
            [any::<i64>(), any::<i64>()],
        ),
        (
            [triple(), triple(), triple()],
            triple(),
            [triple(), triple(), triple()],
            triple(),
        ),
        (triple(), triple(), triple(), any::<u32>()),
        (
            prop::collection::vec(any::<i64>(), 0..5),
            prop::collection::vec(any::<i64>(), 0..5),
            [
                [any_f64(), any_f64()],
                [any_f64(), any_f64()],
                [any_f64(), any_f64()],
            ],
        ),
        (decomposition, refusal()),
        (
            [quad(), quad(), quad(), quad()],
            any_f64(),
            triple(),
            triple(),
        ),
        (
            any::<bool>(),
            prop::option::of(triple()),
            prop::collection::vec(prop::collection::vec(any_f64(), 0..6), 0..6),
            prop::collection::vec((any::<bool>(), any_f64(), triple(), triple()), 0..3),
        ),
    )
        .prop_map(
            |(
                (station, sensor, seq, t_ns, full, window_ns),
                (matrix, offset, std_error_matrix, std_error_offset),
                (residual_rms, field_uncertainty, condition_number, spots_used),
                (spots_rejected_ns, spots_uncovered_ns, variometer_range),
                (decomposition, refusal),
                (block, excursion_nt, excursion_uncertainty, offset_rate_nt_per_day),
                (state, variometer_reference, state_block, terms),
            )| {
                CalibrationMatrix {
                    station,
                    sensor,
                    seq,
                    t_ns,
                    model: if full {
                        Model::Full
                    } else {
                        Model::OffsetsOnly
                    },
                    window_ns,
                    matrix,
                    offset,
                    std_error_matrix,
                    std_error_offset,
                    residual_rms,
                    field_uncertainty,
                    condition_number,
                    spots_used,
                    spots_rejected_ns,
                    spots_uncovered_ns,
                    variometer_range,
                    decomposition,
                    refusal,
                    // One random 4×4 block for the three components: the layout is what is
                    // under test.
                    covariance: [block; 3],
                    excursion_nt,
                    excursion_uncertainty,
                    offset_rate_nt_per_day,
                    estimator: if state {
                        Estimator::State
                    } else {
                        Estimator::Window
                    },
                    variometer_reference,
                    state_covariance: vec![state_block.clone(), state_block, Vec::new()],
                    temperature_terms: terms
                        .into_iter()
                        .map(
                            |(sensor, reference_c, coefficient, std_error)| TemperatureTerm {
                                temperature: if sensor {
                                    Temperature::Sensor
                                } else {
                                    Temperature::Electronics
                                },
                                reference_c,
                                coefficient_nt_per_c: coefficient,
                                std_error_nt_per_c: std_error,
                            },
                        )
                        .collect(),
                }
            },
        )
}

fn status() -> impl Strategy<Value = BaselineStatus> {
    prop_oneof![
        Just(BaselineStatus::Used),
        Just(BaselineStatus::Rejected),
        Just(BaselineStatus::Uncovered),
        Just(BaselineStatus::Late)
    ]
}

fn baseline() -> impl Strategy<Value = BaselinePoint> {
    (
        id(),
        id(),
        any::<i64>(),
        status(),
        triple(),
        triple(),
        any::<u64>(),
        triple(),
        prop::option::of(prop_oneof![
            Just(UncoveredReason::Gap),
            Just(UncoveredReason::Missing),
            Just(UncoveredReason::Outside),
            Just(UncoveredReason::Spike)
        ]),
        prop::option::of(prop_oneof![
            Just(RejectedReason::Robust),
            Just(RejectedReason::Outlier)
        ]),
        [any_f64(), any_f64()],
    )
        .prop_map(
            |(
                station,
                sensor,
                t_ns,
                status,
                before,
                after,
                matrix_seq,
                innovation,
                uncovered_reason,
                rejected_reason,
                temperature,
            )| BaselinePoint {
                station,
                sensor,
                t_ns,
                status,
                before,
                after,
                matrix_seq,
                innovation,
                uncovered_reason,
                rejected_reason,
                temperature,
            },
        )
}

fn detection() -> impl Strategy<Value = ComponentDetection> {
    let verdict = prop_oneof![
        Just(Verdict::Ok),
        Just(Verdict::Scale),
        Just(Verdict::Orientation),
        Just(Verdict::Undetermined)
    ];
    (triple(), triple(), triple(), verdict).prop_map(
        |(slopes, std_errors, correlations, verdict)| ComponentDetection {
            slopes,
            std_errors,
            correlations,
            verdict,
        },
    )
}

fn diagnostic() -> impl Strategy<Value = Diagnostic> {
    (
        id(),
        id(),
        any::<i64>(),
        any::<u64>(),
        [detection(), detection(), detection()],
        [detection(), detection(), detection()],
        prop::option::of([detection(), detection(), detection()]),
    )
        .prop_map(
            |(station, sensor, t_ns, matrix_seq, before, after, innovations)| Diagnostic {
                station,
                sensor,
                t_ns,
                matrix_seq,
                before,
                after,
                innovations,
            },
        )
}

fn corrected() -> impl Strategy<Value = CorrectedBatch> {
    let sample = (any::<i64>(), triple(), any_f64(), any::<bool>()).prop_map(
        |(t_ns, xyz, f, extrapolated)| CorrectedSample {
            t_ns,
            xyz,
            f,
            extrapolated,
        },
    );
    (
        id(),
        id(),
        any::<u64>(),
        any::<bool>(),
        triple(),
        prop::collection::vec(sample, 0..40),
    )
        .prop_map(
            |(station, sensor, matrix_seq, stale, sigma_nt, samples)| CorrectedBatch {
                station,
                sensor,
                matrix_seq,
                stale,
                sigma_nt,
                samples,
            },
        )
}

fn alert() -> impl Strategy<Value = Alert> {
    let kind = prop_oneof![
        Just(AlertKind::Gap),
        Just(AlertKind::Jump),
        Just(AlertKind::Drift),
        Just(AlertKind::Scale),
        Just(AlertKind::Orientation),
        Just(AlertKind::Residuals),
        Just(AlertKind::Silent),
        Just(AlertKind::Late)
    ];
    let severity = prop_oneof![
        Just(Severity::Info),
        Just(Severity::Warning),
        Just(Severity::Critical)
    ];
    (
        (
            id(),
            prop::option::of(id()),
            prop::option::of(id()),
            prop::option::of(".{0,20}"),
            any::<i64>(),
        ),
        (
            kind,
            severity,
            any_f64(),
            prop::option::of([any::<i64>(), any::<i64>()]),
            any_f64(),
            any::<bool>(),
            ".{0,40}",
        ),
    )
        .prop_map(
            |(
                (station, sensor, node, stream, t_ns),
                (kind, severity, size, span_ns, confidence, cleared, text),
            )| Alert {
                station,
                sensor,
                node,
                stream,
                t_ns,
                kind,
                severity,
                size,
                span_ns,
                confidence,
                cleared,
                text,
            },
        )
}

fn event() -> impl Strategy<Value = OperatorEvent> {
    let kind = prop_oneof![
        Just(EventKind::Jump),
        Just(EventKind::Relevel),
        Just(EventKind::Replace)
    ];
    (
        id(),
        id(),
        any::<i64>(),
        kind,
        [any::<bool>(), any::<bool>(), any::<bool>()],
        ".{0,40}",
    )
        .prop_map(
            |(station, sensor, t_ns, kind, components, note)| OperatorEvent {
                station,
                sensor,
                t_ns,
                kind,
                components,
                note,
            },
        )
}

/// One strategy per registered message type, in registry order (checked by
/// `every_registered_type_has_a_strategy`).
fn strategies() -> Vec<BoxedStrategy<AnyMessage>> {
    vec![
        batch().prop_map(AnyMessage::VariometerBatch).boxed(),
        spot().prop_map(AnyMessage::AbsoluteSpot).boxed(),
        matrix().prop_map(AnyMessage::CalibrationMatrix).boxed(),
        baseline().prop_map(AnyMessage::BaselinePoint).boxed(),
        diagnostic().prop_map(AnyMessage::Diagnostic).boxed(),
        corrected().prop_map(AnyMessage::CorrectedBatch).boxed(),
        alert().prop_map(AnyMessage::Alert).boxed(),
        event().prop_map(AnyMessage::OperatorEvent).boxed(),
    ]
}

/// One generated value of each registered type.
fn one_of_each() -> Vec<AnyMessage> {
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    strategies()
        .iter()
        .map(|s| s.new_tree(&mut runner).unwrap().current())
        .collect()
}

#[test]
fn every_registered_type_has_a_strategy() {
    let generated: Vec<String> = one_of_each().iter().map(AnyMessage::schema).collect();
    let registered: Vec<String> = schemas().into_iter().map(|(name, _)| name).collect();
    assert_eq!(generated, registered);
}

/// The field names a `FIELDS` description lists at its top level (`a, b: T` names a and b).
fn described_fields(fields: &str) -> std::collections::BTreeSet<String> {
    let mut names = std::collections::BTreeSet::new();
    let (mut depth, mut item) = (0, String::new());
    for c in fields.chars().chain([',']) {
        match c {
            '{' | '[' | '(' | '<' => depth += 1,
            '}' | ']' | ')' | '>' => depth -= 1,
            ',' if depth == 0 => {
                let name = item
                    .split(':')
                    .next()
                    .unwrap_or_default()
                    .trim()
                    .to_string();
                names.insert(name);
                item.clear();
                continue;
            }
            _ => {}
        }
        item.push(c);
    }
    names
}

#[test]
fn each_field_description_names_the_fields_of_its_type() {
    let descriptions: std::collections::HashMap<String, &str> = schemas().into_iter().collect();
    for message in one_of_each() {
        let json = serde_json::to_value(&message).unwrap();
        let fields: std::collections::BTreeSet<String> =
            json.as_object().unwrap().keys().cloned().collect();
        let schema = message.schema();
        assert_eq!(described_fields(descriptions[&schema]), fields, "{schema}");
    }
}

/// Round trip compared on bytes, so that NaN payloads count as equal.
fn round_trips(message: &AnyMessage) -> Result<(), TestCaseError> {
    let bytes = message.encode().unwrap();
    let schema = message.schema();
    let version: u16 = schema.rsplit('/').next().unwrap().parse().unwrap();
    prop_assert_eq!(codec::version(&bytes).unwrap(), version);
    let back = AnyMessage::decode(&schema, &bytes).unwrap();
    prop_assert_eq!(back.encode().unwrap(), bytes);
    Ok(())
}

/// Decoding as every registered type; returns how many attempts succeeded (must never panic).
fn decode_all(bytes: &[u8]) -> usize {
    schemas()
        .iter()
        .filter(|(schema, _)| AnyMessage::decode(schema, bytes).is_ok())
        .count()
}

proptest! {
    // 256 cases per type.
    #![proptest_config(ProptestConfig::with_cases(256 * 8))]

    #[test]
    fn every_message_round_trips(m in prop::strategy::Union::new(strategies())) { round_trips(&m)?; }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        decode_all(&bytes);
    }

    /// Random bytes after a valid version prefix reach the body decoder.
    #[test]
    fn random_bodies_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        let mut payload = 1u16.to_le_bytes().to_vec();
        payload.extend_from_slice(&bytes);
        decode_all(&payload);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Every strict prefix of a valid payload is an error when decoded as its own type, and
    /// decoding it as any type never panics.
    #[test]
    fn truncated_payloads_are_errors(m in matrix(), b in batch(), a in alert()) {
        let (m, b, a) = (codec::encode(&m).unwrap(), codec::encode(&b).unwrap(), codec::encode(&a).unwrap());
        for cut in 0..m.len() {
            prop_assert!(codec::decode::<CalibrationMatrix>(&m[..cut]).is_err(), "matrix prefix of {} bytes decoded", cut);
            decode_all(&m[..cut]);
        }
        for cut in 0..b.len() {
            prop_assert!(codec::decode::<VariometerBatch>(&b[..cut]).is_err(), "batch prefix of {} bytes decoded", cut);
            decode_all(&b[..cut]);
        }
        for cut in 0..a.len() {
            prop_assert!(codec::decode::<Alert>(&a[..cut]).is_err(), "alert prefix of {} bytes decoded", cut);
            decode_all(&a[..cut]);
        }
    }
}

#[test]
fn unknown_version_and_trailing_bytes_are_named() {
    let spot = AbsoluteSpot::new("DOU", "autodif", 0, [1.0, 2.0, 3.0]);
    let mut bytes = codec::encode(&spot).unwrap();
    bytes[0] = 9;
    assert!(matches!(
        codec::decode::<AbsoluteSpot>(&bytes),
        Err(CodecError::UnknownVersion {
            found: 9,
            supported: 2,
            ..
        })
    ));
    let mut bytes = codec::encode(&spot).unwrap();
    bytes.push(0);
    assert!(matches!(
        codec::decode::<AbsoluteSpot>(&bytes),
        Err(CodecError::TrailingBytes { extra: 1, .. })
    ));
    assert!(matches!(
        codec::decode::<AbsoluteSpot>(&[1]),
        Err(CodecError::Truncated(1))
    ));
}

#[test]
fn a_huge_length_prefix_is_refused_without_allocating() {
    // version 1, then a station string claiming u64::MAX bytes.
    let mut bytes = vec![1, 0, 0xFF];
    bytes.extend_from_slice(&u64::MAX.to_le_bytes());
    assert!(codec::decode::<VariometerBatch>(&bytes).is_err());
}

#[test]
fn schema_names_carry_type_and_version() {
    assert_eq!(VariometerBatch::schema(), "geomag/VariometerBatch/2");
    assert_eq!(CalibrationMatrix::schema(), "geomag/CalibrationMatrix/4");
    assert_eq!(BaselinePoint::schema(), "geomag/BaselinePoint/4");
    assert_eq!(Diagnostic::schema(), "geomag/Diagnostic/2");
    assert_eq!(AbsoluteSpot::schema(), "geomag/AbsoluteSpot/2");
    assert_eq!(Alert::schema(), "geomag/Alert/3");
    assert_eq!(OperatorEvent::schema(), "geomag/OperatorEvent/1");
}

#[test]
fn event_kinds_and_components_parse_as_operators_write_them() {
    assert_eq!("Relevel".parse::<EventKind>(), Ok(EventKind::Relevel));
    assert!("relevelled".parse::<EventKind>().is_err());
    assert_eq!(parse_components(""), Ok([true; 3]));
    assert_eq!(parse_components("all"), Ok([true; 3]));
    assert_eq!(parse_components("xz"), Ok([true, false, true]));
    assert_eq!(parse_components("Z"), Ok([false, false, true]));
    for bad in ["w", "xx", "x,z", "xyzw"] {
        assert!(parse_components(bad).is_err(), "{bad}");
    }
    assert_eq!(components_name(&[true, false, true]), "xz");
}

/// The payload of version 1 of `OperatorEvent`, committed: it must decode as long as the
/// type lives (`messages/tests/v1/OperatorEvent.bin`).
#[test]
fn the_committed_version_1_event_decodes() {
    let event = OperatorEvent {
        station: "DOU".into(),
        sensor: "LEMI025".into(),
        t_ns: 1_700_000_000_000_000_000,
        kind: EventKind::Relevel,
        components: [true, false, true],
        note: "pier 2 re-levelled".into(),
    };
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/v1/OperatorEvent.bin");
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(codec::decode::<OperatorEvent>(&bytes).unwrap(), event);
}

#[test]
fn version_1_and_2_alerts_decode_as_version_3() {
    // Version 2 appended the kind `Claim`, version 3 `Cadence`: a version 1 or 2 body is a
    // version 3 one.
    let alert = Alert {
        station: "DOU".into(),
        sensor: None,
        node: Some("recorder".into()),
        stream: Some("geomag/DOU/variometer/LEMI025".into()),
        t_ns: 1_700_000_000_000_000_000,
        kind: AlertKind::Gap,
        severity: Severity::Warning,
        size: 60.0,
        span_ns: Some([1, 2]),
        confidence: 1.0,
        cleared: false,
        text: "a gap".into(),
    };
    let mut bytes = codec::encode(&alert).unwrap();
    assert_eq!(bytes[..2], [3, 0]);
    for version in [1u16, 2] {
        bytes[..2].copy_from_slice(&version.to_le_bytes());
        assert_eq!(
            codec::decode::<Alert>(&bytes).unwrap(),
            alert,
            "version {version}"
        );
    }
}

#[test]
fn messages_derive_their_topics() {
    let alert = Alert {
        station: "DOU".into(),
        sensor: None,
        node: Some("recorder".into()),
        stream: Some("geomag/DOU/variometer/L".into()),
        t_ns: 0,
        kind: AlertKind::Gap,
        severity: Severity::Warning,
        size: 12.0,
        span_ns: Some([0, 12]),
        confidence: 1.0,
        cleared: false,
        text: "12 samples lost".into(),
    };
    assert_eq!(alert.topic().key(), "geomag/DOU/alert/recorder");
    let batch = VariometerBatch {
        station: "DOU".into(),
        sensor: "L".into(),
        samples: vec![],
    };
    assert_eq!(batch.topic().key(), "geomag/DOU/variometer/L");
}

/// The in-place log time agrees with a full decode: the same time for a valid payload, an
/// error exactly when the full decode fails.
fn log_time_agrees(schema: &str, bytes: &[u8]) -> Result<(), TestCaseError> {
    let full = AnyMessage::decode(schema, bytes).map(|m| m.log_time_ns());
    let fast = AnyMessage::log_time_of(schema, bytes);
    prop_assert_eq!(
        full.is_ok(),
        fast.is_ok(),
        "{} of {} bytes",
        schema,
        bytes.len()
    );
    if let (Ok(a), Ok(b)) = (full, fast) {
        prop_assert_eq!(a, b);
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn batch_log_times_read_in_place_agree_with_decoding(
        b in batch(),
        c in corrected(),
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..4),
        noise in prop::collection::vec(any::<u8>(), 0..120),
    ) {
        for (schema, bytes) in [
            (VariometerBatch::schema(), codec::encode(&b).unwrap()),
            (CorrectedBatch::schema(), codec::encode(&c).unwrap()),
        ] {
            log_time_agrees(&schema, &bytes)?;
            for cut in 0..bytes.len() {
                log_time_agrees(&schema, &bytes[..cut])?;
            }
            let mut longer = bytes.clone();
            longer.push(0);
            log_time_agrees(&schema, &longer)?;
            let mut corrupt = bytes.clone();
            for (at, value) in &flips {
                corrupt[at.index(bytes.len())] = *value;
            }
            log_time_agrees(&schema, &corrupt)?;
            let mut random = bytes[..2].to_vec();
            random.extend_from_slice(&noise);
            log_time_agrees(&schema, &random)?;
        }
    }
}

#[test]
fn log_time_of_other_schemas_decodes() {
    let spot = AbsoluteSpot::new("DOU", "autodif", 42, [1.0, 2.0, 3.0]);
    let bytes = codec::encode(&spot).unwrap();
    assert_eq!(
        AnyMessage::log_time_of(&AbsoluteSpot::schema(), &bytes).unwrap(),
        42
    );
    assert!(AnyMessage::log_time_of("geomag/Nothing/1", &bytes).is_err());
    assert!(AnyMessage::log_time_of(&AbsoluteSpot::schema(), &bytes[..5]).is_err());
}

/// Version 1 payloads, as the first-stage recording holds them (the last matrix, baseline,
/// diagnostic and spot of `recordings/demo-1day.mcap` before version 2; its last corrected
/// batch before `CorrectedBatch` 2), decode into the current types with the fields version 1
/// did not carry unknown.
#[test]
fn version_1_payloads_still_decode() {
    let read = |name: &str| {
        let path = format!("{}/tests/v1/{name}.bin", env!("CARGO_MANIFEST_DIR"));
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        assert_eq!(codec::version(&bytes).unwrap(), 1, "{path}");
        bytes
    };
    let matrix: CalibrationMatrix = codec::decode(&read("CalibrationMatrix")).unwrap();
    assert_eq!(
        (matrix.station.as_str(), matrix.sensor.as_str()),
        ("SIM", "LEMI025")
    );
    assert_eq!(matrix.seq, 48);
    assert_eq!(matrix.model, Model::Full);
    assert!(
        (matrix.matrix[0][0] - 0.95).abs() < 0.05,
        "{:?}",
        matrix.matrix
    );
    assert!(matrix.excursion_uncertainty.iter().all(|u| u.is_nan()));
    assert!(matrix
        .covariance
        .iter()
        .flatten()
        .flatten()
        .all(|c| c.is_nan()));
    assert_eq!(matrix.offset_rate_nt_per_day, [0.0; 3]);

    let baseline: BaselinePoint = codec::decode(&read("BaselinePoint")).unwrap();
    assert_eq!(baseline.matrix_seq, 48);
    assert!(baseline.innovation.iter().all(|i| i.is_nan()));
    assert_eq!(baseline.uncovered_reason, None);

    let diagnostic: Diagnostic = codec::decode(&read("Diagnostic")).unwrap();
    assert_eq!(diagnostic.matrix_seq, 48);
    assert_eq!(diagnostic.innovations, None);

    let batch: VariometerBatch = codec::decode(&read("VariometerBatch")).unwrap();
    assert_eq!(batch.station, "SIM");
    assert!(!batch.samples.is_empty());
    assert!(batch
        .samples
        .iter()
        .all(|s| s.temperature_electronics_c.is_nan()));
    // The recorder's in-place log time reads version 1 too.
    assert_eq!(
        AnyMessage::log_time_of("geomag/VariometerBatch/1", &read("VariometerBatch")).unwrap(),
        batch.samples[0].t_ns
    );

    let corrected: CorrectedBatch = codec::decode(&read("CorrectedBatch")).unwrap();
    assert_eq!(corrected.station, "SIM");
    assert!(corrected.sigma_nt.iter().all(|s| s.is_nan()));
    assert_eq!(
        AnyMessage::log_time_of("geomag/CorrectedBatch/1", &read("CorrectedBatch")).unwrap(),
        corrected.samples[0].t_ns
    );

    let spot: AbsoluteSpot = codec::decode(&read("AbsoluteSpot")).unwrap();
    assert_eq!(spot.instrument, "autodif");
    assert_eq!(spot.variometer, None);
    // Through the schema name, as a recording names it.
    let any = AnyMessage::decode("geomag/AbsoluteSpot/1", &read("AbsoluteSpot")).unwrap();
    let AnyMessage::AbsoluteSpot(again) = any else {
        panic!("{any:?}")
    };
    // Bytes, not values: D and I are NaN.
    assert_eq!(
        codec::encode(&again).unwrap(),
        codec::encode(&spot).unwrap()
    );
}

/// Version 2 payloads (the last matrix and baseline of `recordings/demo-1day.mcap` before
/// version 3) decode as the window estimator's, with no state fields.
#[test]
fn version_2_payloads_still_decode() {
    let read = |name: &str| {
        let path = format!("{}/tests/v2/{name}.bin", env!("CARGO_MANIFEST_DIR"));
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        assert_eq!(codec::version(&bytes).unwrap(), 2, "{path}");
        bytes
    };
    let matrix: CalibrationMatrix = codec::decode(&read("CalibrationMatrix")).unwrap();
    assert_eq!(matrix.station, "SIM");
    assert_eq!(matrix.model, Model::Full);
    assert!(matrix.covariance[0][0][0] > 0.0, "{:?}", matrix.covariance);
    assert!(matrix.excursion_uncertainty.iter().all(|u| u.is_finite()));
    assert_eq!(matrix.estimator, Estimator::Window);
    assert_eq!(matrix.variometer_reference, None);
    assert!(matrix.state_covariance.is_empty());
    let baseline: BaselinePoint = codec::decode(&read("BaselinePoint")).unwrap();
    assert_eq!(baseline.station, "SIM");
    assert_eq!(
        baseline.rejected_reason,
        (baseline.status == BaselineStatus::Rejected).then_some(RejectedReason::Robust)
    );
    assert!(baseline.innovation.iter().all(|i| i.is_finite()));
}

/// Version 3 payloads (the last matrix and baseline of `recordings/demo-1day.mcap` before
/// version 4) decode with no temperature term and no temperature at the spot.
#[test]
fn version_3_payloads_still_decode() {
    let read = |name: &str| {
        let path = format!("{}/tests/v3/{name}.bin", env!("CARGO_MANIFEST_DIR"));
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        assert_eq!(codec::version(&bytes).unwrap(), 3, "{path}");
        bytes
    };
    let matrix: CalibrationMatrix = codec::decode(&read("CalibrationMatrix")).unwrap();
    assert_eq!(matrix.station, "SIM");
    assert_eq!(matrix.model, Model::Full);
    assert!(matrix.covariance[0][0][0] > 0.0, "{:?}", matrix.covariance);
    assert!(matrix.temperature_terms.is_empty());
    let baseline: BaselinePoint = codec::decode(&read("BaselinePoint")).unwrap();
    assert_eq!(baseline.station, "SIM");
    assert!(baseline.innovation.iter().all(|i| i.is_finite()));
    assert!(baseline.temperature.iter().all(|t| t.is_nan()));
}
