//! Kernels (criterion): the codec per sample, one fit of N spots, correcting a day of 1 Hz
//! samples, IAGA-2002 parse and write of a real 1 Hz day.
//!
//! `cargo bench -p geomag-bench --bench kernels`; criterion prints time per iteration and the
//! throughput (elements = samples, spots or rows).

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion, Throughput};
use geomag_calibration::calibrator::Correction;
use geomag_calibration::fit::{fit, FitSettings};
use geomag_calibration::simulate::Scenario;
use geomag_calibration::CalibratorSettings;
use geomag_formats::iaga2002::{self, IagaFile};
use geomag_messages::time::NANOS_PER_DAY;
use geomag_messages::{codec, VariometerBatch, VariometerSample};
use std::hint::black_box;

fn day_of_samples() -> Vec<VariometerSample> {
    let mut s = Scenario::paper_case(1);
    s.duration_ns = NANOS_PER_DAY;
    s.variometer_samples().collect()
}

fn codec_per_sample(c: &mut Criterion) {
    let samples = day_of_samples();
    let mut group = c.benchmark_group("codec");
    for size in [1usize, 60] {
        let batch = VariometerBatch {
            station: "DOU".into(),
            sensor: "LEMI025".into(),
            samples: samples[..size].to_vec(),
        };
        let bytes = codec::encode(&batch).expect("encodes");
        group.throughput(Throughput::Elements(size as u64));
        let mut buffer = Vec::with_capacity(bytes.len());
        group.bench_function(BenchmarkId::new("encode VariometerBatch", size), |b| {
            b.iter(|| {
                buffer.clear();
                codec::encode_into(black_box(&batch), &mut buffer).expect("encodes");
                black_box(buffer.len())
            })
        });
        group.bench_function(BenchmarkId::new("decode VariometerBatch", size), |b| {
            b.iter(|| codec::decode::<VariometerBatch>(black_box(&bytes)).expect("decodes"))
        });
    }
    group.finish();
}

fn fit_of_n_spots(c: &mut Criterion) {
    // Spots every 30 min: 10 000 spots span 209 days; only the samples around each spot are
    // generated.
    let mut s = Scenario::paper_case(2);
    s.duration_ns = 210 * NANOS_PER_DAY;
    let pairs = s.spot_pairs();
    let settings = FitSettings::default();
    let mut group = c.benchmark_group("fit");
    group.sample_size(20);
    for n in [48usize, 192, 1000, 10_000] {
        let window = &pairs[..n.min(pairs.len())];
        group.throughput(Throughput::Elements(window.len() as u64));
        group.bench_with_input(BenchmarkId::new("tukey, spots", n), window, |b, w| {
            b.iter(|| fit(black_box(w), None, &settings).expect("fits"))
        });
    }
    group.finish();
}

fn correct_a_day(c: &mut Criterion) {
    let samples = day_of_samples();
    let mut s = Scenario::paper_case(1);
    s.duration_ns = 4 * NANOS_PER_DAY;
    let fitted = fit(&s.spot_pairs(), None, &FitSettings::default()).expect("fits");
    let matrix = fitted.to_message("DOU", "LEMI025", 1, s.start_ns, Vec::new());
    let settings = CalibratorSettings::default();
    let correction = Correction::of(&matrix);
    let mut group = c.benchmark_group("correct");
    group.throughput(Throughput::Elements(samples.len() as u64));
    group.bench_function("a day of 1 Hz samples", |b| {
        b.iter_batched_ref(
            || Vec::with_capacity(samples.len()),
            |out| {
                out.extend(
                    samples
                        .iter()
                        .map(|x| correction.correct(&settings, &matrix, x, &[f64::NAN; 2])),
                );
                black_box(out.len())
            },
            BatchSize::LargeInput,
        )
    });
    group.finish();
}

fn iaga2002_day(c: &mut Criterion) {
    let path = geomag_bench::shared_data("magpy/example5.sec");
    let text = std::fs::read_to_string(&path).expect("the shared 1 Hz day");
    let file = IagaFile::parse(&text).expect("parses");
    let header = file.header.clone();
    let mut group = c.benchmark_group("iaga2002");
    group.sample_size(20);
    group.throughput(Throughput::Elements(file.times_ns.len() as u64));
    group.bench_function("parse a 1 Hz day (example5.sec)", |b| {
        b.iter(|| IagaFile::parse(black_box(&text)).expect("parses"))
    });
    group.bench_function("write a 1 Hz day", |b| {
        b.iter(|| {
            iaga2002::write(
                &header,
                black_box(&file.times_ns),
                &file.values,
                [iaga2002::MISSING; 4],
            )
        })
    });
    group.finish();
}

criterion_group!(
    kernels,
    codec_per_sample,
    fit_of_n_spots,
    correct_a_day,
    iaga2002_day
);
criterion_main!(kernels);
