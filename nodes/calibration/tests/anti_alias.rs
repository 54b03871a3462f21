//! The anti-alias filter (`geomag_calibration::second`) that reduces a record faster than
//! 1 Hz to one-second values, measured on simulated 10 Hz records against the one-second
//! standard's instrumentation specifications (the manual's chapter *Instrumentation
//! specifications*, ImagCDF's IMOS table):
//!
//! - IMOS-01/02: values centred on the UTC second, group delay at most ±0.01 s;
//! - IMOS-03: filter width at most 25 s;
//! - IMOS-06/22: pass band DC to 0.2 Hz, gain within ±3 dB;
//! - IMOS-31: at least 50 dB of attenuation from 0.5 Hz.

use geomag_calibration::second;
use geomag_messages::time::NANOS_PER_SECOND;
use std::f64::consts::PI;

const DT: i64 = NANOS_PER_SECOND / 10;
const SPAN_S: i64 = 1200;

/// A 10 Hz record of `amplitude·sin(2π f t + phase)` (t in s), offset `phase_ns` from the
/// whole tenths, and its 1-s values from 20 s to `SPAN_S` − 20 s.
fn filtered(f_hz: f64, phase: f64, offset_ns: i64) -> Vec<(f64, f64)> {
    let times: Vec<i64> = (0..SPAN_S * 10).map(|k| k * DT + offset_ns).collect();
    let values: Vec<[f64; 1]> = times
        .iter()
        .map(|t| [(2.0 * PI * f_hz * (*t as f64 / 1e9) + phase).sin()])
        .collect();
    second::seconds(
        &times,
        &values,
        DT,
        20 * NANOS_PER_SECOND,
        (SPAN_S - 20) * NANOS_PER_SECOND,
    )
    .into_iter()
    .map(|(t, [v])| {
        assert_eq!(t % NANOS_PER_SECOND, 0, "on the second");
        (t as f64 / 1e9, v)
    })
    .collect()
}

/// Gain and phase lag (radians) of the 1-s values against the input sinusoid, by least
/// squares on sin and cos.
fn response(f_hz: f64, offset_ns: i64) -> (f64, f64) {
    let out = filtered(f_hz, 0.3, offset_ns);
    let (mut ss, mut sc, mut cc, mut ys, mut yc) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (t, y) in &out {
        let (s, c) = (2.0 * PI * f_hz * t + 0.3).sin_cos();
        ss += s * s;
        sc += s * c;
        cc += c * c;
        ys += y * s;
        yc += y * c;
    }
    let det = ss * cc - sc * sc;
    let a = (ys * cc - yc * sc) / det;
    let b = (yc * ss - ys * sc) / det;
    // y = a sin(φ) + b cos(φ) = g sin(φ − lag)
    (a.hypot(b), (-b).atan2(a))
}

fn db(gain: f64) -> f64 {
    20.0 * gain.log10()
}

#[test]
fn the_pass_band_is_flat_and_without_delay() {
    for offset_ns in [0, 50_000_000, 30_000_000] {
        for f in [0.002, 0.008, 0.05, 0.1, 0.15, 0.2] {
            let (gain, lag) = response(f, offset_ns);
            let delay_s = lag / (2.0 * PI * f);
            println!(
                "pass band {f} Hz (samples at +{} ms): {:+.4} dB, delay {:+.2e} s",
                offset_ns / 1_000_000,
                db(gain),
                delay_s
            );
            assert!(db(gain).abs() < 3.0, "IMOS-22 at {f} Hz: {} dB", db(gain));
            assert!(db(gain).abs() < 0.01, "{f} Hz: {} dB", db(gain));
            assert!(delay_s.abs() <= 0.01, "IMOS-02 at {f} Hz: {delay_s} s");
        }
    }
}

#[test]
fn the_stop_band_is_attenuated_by_more_than_50_db() {
    for offset_ns in [0, 50_000_000] {
        for f in [0.5, 0.55, 0.7, 1.0, 1.5, 2.0, 3.3, 4.9] {
            let worst = [0.0, 0.7, 1.9]
                .iter()
                .flat_map(|phase| filtered(f, *phase, offset_ns))
                .map(|(_, v)| v.abs())
                .fold(0.0, f64::max);
            println!(
                "stop band {f} Hz (samples at +{} ms): largest 1-s value {:.2e}, {:.1} dB",
                offset_ns / 1_000_000,
                worst,
                db(worst)
            );
            assert!(db(worst) <= -50.0, "IMOS-31 at {f} Hz: {} dB", db(worst));
        }
    }
}

/// An impulse changes the 1-s values within ±8 s of it only (17 values over 16 s: IMOS-03's
/// 25 s at most), symmetrically about its second: centred, no delay.
#[test]
fn the_filter_is_16_s_wide_and_centred_on_the_second() {
    let times: Vec<i64> = (0..600).map(|k| k * DT).collect();
    let at = 300;
    let values: Vec<[f64; 1]> = (0..600)
        .map(|k| [if k == at { 1.0 } else { 0.0 }])
        .collect();
    let out = second::seconds(
        &times,
        &values,
        DT,
        9 * NANOS_PER_SECOND,
        52 * NANOS_PER_SECOND,
    );
    let touched: Vec<i64> = out
        .iter()
        .filter(|(_, v)| v[0] != 0.0)
        .map(|(t, _)| t / NANOS_PER_SECOND)
        .collect();
    let centre = times[at as usize] / NANOS_PER_SECOND;
    assert_eq!(touched.first(), Some(&(centre - 8)), "{touched:?}");
    assert_eq!(touched.last(), Some(&(centre + 8)), "{touched:?}");
    let width_s = second::HALF_WIDTH_S * 2.0;
    assert!(width_s <= 25.0, "IMOS-03: {width_s} s");
    for k in 1..=8 {
        let before = out
            .iter()
            .find(|(t, _)| *t == (centre - k) * NANOS_PER_SECOND);
        let after = out
            .iter()
            .find(|(t, _)| *t == (centre + k) * NANOS_PER_SECOND);
        assert_eq!(
            before.map(|b| b.1),
            after.map(|a| a.1),
            "symmetric at ±{k} s"
        );
    }
}
