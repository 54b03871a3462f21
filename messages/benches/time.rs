//! The UTC time code of every message and file against jiff, on a day of 1 Hz instants: ISO
//! 8601 parsing (every input file's time column; ours, kept because it is faster), and
//! formatting and the civil split (jiff's behind our API since it measured faster than the
//! hand-written code: these two rows give the cost of the wrapper).
//!
//! `cargo bench -p geomag-messages --bench time`; elements are instants.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use geomag_messages::time::{parse_iso, Civil, Iso, NANOS_PER_SECOND};
use jiff::tz::Offset;
use jiff::Timestamp;
use std::fmt::Write;
use std::hint::black_box;

/// 2020-01-01T00:00:00Z.
const START_NS: i64 = 1_577_836_800 * NANOS_PER_SECOND;
const DAY: i64 = 86_400;

fn instants() -> Vec<i64> {
    (0..DAY).map(|k| START_NS + k * NANOS_PER_SECOND).collect()
}

fn format(c: &mut Criterion) {
    let times = instants();
    let mut group = c.benchmark_group("time/format ISO 8601");
    group.throughput(Throughput::Elements(times.len() as u64));
    let mut out = String::with_capacity(32);
    group.bench_function("geomag", |b| {
        b.iter(|| {
            let mut total = 0;
            for &t in &times {
                out.clear();
                write!(out, "{}", Iso(black_box(t))).expect("formats");
                total += out.len();
            }
            total
        })
    });
    group.bench_function("jiff", |b| {
        b.iter(|| {
            let mut total = 0;
            for &t in &times {
                out.clear();
                let ts = Timestamp::from_nanosecond(i128::from(black_box(t))).expect("in range");
                write!(out, "{ts}").expect("formats");
                total += out.len();
            }
            total
        })
    });
    group.finish();
}

fn parse(c: &mut Criterion) {
    let texts: Vec<String> = instants().into_iter().map(|t| Iso(t).to_string()).collect();
    let mut group = c.benchmark_group("time/parse ISO 8601");
    group.throughput(Throughput::Elements(texts.len() as u64));
    group.bench_function("geomag", |b| {
        b.iter(|| {
            texts
                .iter()
                .map(|s| parse_iso(black_box(s)).expect("parses"))
                .fold(0i64, i64::wrapping_add)
        })
    });
    group.bench_function("jiff", |b| {
        b.iter(|| {
            texts
                .iter()
                .map(|s| {
                    let ts: Timestamp = black_box(s).parse().expect("parses");
                    ts.as_nanosecond() as i64
                })
                .fold(0i64, i64::wrapping_add)
        })
    });
    group.finish();
}

fn civil(c: &mut Criterion) {
    let times = instants();
    let mut group = c.benchmark_group("time/civil UTC fields");
    group.throughput(Throughput::Elements(times.len() as u64));
    group.bench_function("geomag", |b| {
        b.iter(|| {
            times
                .iter()
                .map(|&t| {
                    let c = Civil::from_nanos(black_box(t));
                    c.day + c.hour + c.second
                })
                .sum::<u32>()
        })
    });
    group.bench_function("jiff", |b| {
        b.iter(|| {
            times
                .iter()
                .map(|&t| {
                    let ts =
                        Timestamp::from_nanosecond(i128::from(black_box(t))).expect("in range");
                    let dt = Offset::UTC.to_datetime(ts);
                    dt.day() as u32 + dt.hour() as u32 + dt.second() as u32
                })
                .sum::<u32>()
        })
    });
    group.finish();
}

/// Both libraries give the same instants and texts for the benchmarked day (the comparison is
/// between equals).
fn agree() {
    for t in instants().into_iter().step_by(997) {
        let ts = Timestamp::from_nanosecond(i128::from(t)).expect("in range");
        assert_eq!(Iso(t).to_string(), ts.to_string());
        let dt = Offset::UTC.to_datetime(ts);
        let c = Civil::from_nanos(t);
        assert_eq!(
            (c.year, c.month, c.day, c.hour, c.minute, c.second),
            (
                i64::from(dt.year()),
                dt.month() as u32,
                dt.day() as u32,
                dt.hour() as u32,
                dt.minute() as u32,
                dt.second() as u32
            )
        );
    }
}

fn all(c: &mut Criterion) {
    agree();
    format(c);
    parse(c);
    civil(c);
}

criterion_group!(benches, all);
criterion_main!(benches);
