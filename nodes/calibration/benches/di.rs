//! The DI-flux evaluation: one reading of the simulated theodolite (marks, 16 pointings, a
//! scale pair), the residual technique, evaluated with its collimation terms.
//!
//! `cargo bench -p geomag-calibration --bench di`; elements are readings.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use geomag_calibration::di::evaluate;
use geomag_calibration::simulate::Scenario;
use geomag_calibration::theodolite::{scenario_readings, ReadingNoise, Technique, Theodolite};
use std::hint::black_box;

fn evaluate_readings(c: &mut Criterion) {
    let mut scenario = Scenario::paper_case(1);
    scenario.duration_ns = geomag_messages::time::NANOS_PER_DAY;
    let noise = ReadingNoise {
        angle_deg: 4e-4,
        residual_nt: 0.1,
    };
    let readings = scenario_readings(
        &scenario,
        &Theodolite::default(),
        Technique::Residual { off_deg: 0.02 },
        noise,
    );
    let mut group = c.benchmark_group("di");
    group.throughput(Throughput::Elements(readings.len() as u64));
    group.bench_function("evaluate a day of readings (48)", |b| {
        b.iter(|| {
            for r in &readings {
                black_box(evaluate(black_box(r)).expect("a simulated reading evaluates"));
            }
        })
    });
    group.finish();
}

criterion_group!(benches, evaluate_readings);
criterion_main!(benches);
