//! The INTERMAGNET one-minute filter on a real 1 Hz day (Conrad Observatory, 86 400 rows, four
//! elements): the 1 440 minutes of `corrected-minute/` and `geomag minute`.
//!
//! `cargo bench -p geomag-calibration --bench minute`; elements are minutes.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use geomag_calibration::minute::minutes;
use geomag_formats::iaga2002::IagaFile;
use geomag_messages::time::NANOS_PER_DAY;
use std::hint::black_box;

fn filter_a_day(c: &mut Criterion) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/magpy/example5.sec"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let day = IagaFile::parse(&text).expect("the shared day parses");
    let start = day.times_ns[0];
    let mut group = c.benchmark_group("minute");
    group.throughput(Throughput::Elements(1440));
    group.bench_function("filter a 1 Hz day (4 elements)", |b| {
        b.iter(|| {
            minutes(
                black_box(&day.times_ns),
                &day.values,
                start,
                start + NANOS_PER_DAY,
            )
        })
    });
    group.finish();
}

criterion_group!(benches, filter_a_day);
criterion_main!(benches);
