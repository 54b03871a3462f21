//! The calibration state machine under each estimator: the paper's case (4 days at 1 Hz, a
//! storm, AutoDIF spots every 30 min) in batches of 60 samples, the window's refit at every
//! spot beside the state estimate's filter step, in the same run.
//!
//! `cargo bench -p geomag-calibration --bench estimators`; elements are variometer samples.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::{Calibrator, CalibratorSettings};
use geomag_messages::Estimator;
use std::hint::black_box;

fn estimators(c: &mut Criterion) {
    let scenario = Scenario::paper_case(1);
    let records = scenario.records(60);
    let mut group = c.benchmark_group("calibration state machine");
    group.sample_size(10);
    group.throughput(Throughput::Elements(scenario.sample_count()));
    for estimator in [Estimator::Window, Estimator::State] {
        let settings = CalibratorSettings {
            estimator,
            ..CalibratorSettings::default()
        };
        group.bench_function(
            format!("{} estimator, 4 days at 1 Hz", estimator.as_str()),
            |b| {
                b.iter_batched(
                    || records.clone(),
                    |records| {
                        let mut node = Calibrator::new(settings.clone());
                        let mut out = Vec::new();
                        for record in records {
                            node.on_record(record, &mut out);
                            out.clear();
                        }
                        node.flush(&mut out);
                        black_box(node.stats())
                    },
                    BatchSize::LargeInput,
                )
            },
        );
    }
    group.finish();
}

criterion_group!(benches, estimators);
criterion_main!(benches);
