//! Axes: tick positions and labels, value ranges and number formatting.

use geomag_messages::time::{Civil, NANOS_PER_DAY};
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use std::ops::Range;

/// The x axis of a panel.
pub enum XAxis {
    /// UTC time; x is in days since `t0`.
    Time { t0: i64 },
    /// A quantity, with its description.
    Value(String),
}

impl XAxis {
    /// Tick positions: round UTC hours or days for time, 1-2-5 steps for values.
    pub fn ticks(&self, range: &Range<f64>) -> Vec<f64> {
        match self {
            XAxis::Time { .. } => {
                let hours = (range.end - range.start) * 24.0;
                let step_h = [
                    1.0, 2.0, 3.0, 6.0, 12.0, 24.0, 48.0, 96.0, 168.0, 336.0, 720.0,
                ]
                .into_iter()
                .find(|s| hours / s <= 7.0)
                .unwrap_or(2160.0);
                ticks_every(range, step_h / 24.0)
            }
            XAxis::Value(_) => nice_ticks(range),
        }
    }
    pub fn label(&self, x: f64, step: f64) -> String {
        match self {
            XAxis::Time { t0 } => {
                let c = Civil::from_nanos(t0 + (x * NANOS_PER_DAY as f64).round() as i64);
                if step >= 1.0 - 1e-9 {
                    format!("{:02}-{:02}", c.month, c.day)
                } else {
                    format!("{:02}-{:02} {:02}:{:02}", c.month, c.day, c.hour, c.minute)
                }
            }
            XAxis::Value(_) => format!("{x:.*}", decimals(step * 6.0).saturating_sub(1)),
        }
    }
    pub fn desc(&self, step: f64) -> String {
        match self {
            XAxis::Time { t0 } => {
                let c = Civil::from_nanos(*t0);
                if step >= 1.0 - 1e-9 {
                    format!("UTC date (month-day), {}", c.year)
                } else {
                    format!("UTC time (month-day hh:mm), {}", c.year)
                }
            }
            XAxis::Value(d) => d.clone(),
        }
    }
}

/// A linear f64 axis whose (bold) ticks are given: round hours or days on a time axis, which
/// plotters' decimal key points would not give.
pub struct TickedAxis {
    pub range: Range<f64>,
    pub ticks: Vec<f64>,
}

impl Ranged for TickedAxis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let fraction = (value - self.range.start) / (self.range.end - self.range.start);
        let pixels = f64::from(limit.1 - limit.0);
        if !fraction.is_finite() {
            return limit.1;
        }
        limit.0 + (pixels * fraction + 1e-3).floor() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> Range<f64> {
        self.range.clone()
    }
}

impl ValueFormatter<f64> for TickedAxis {
    fn format(value: &f64) -> String {
        format!("{value}")
    }
}

/// Multiples of `step` inside `range`.
fn ticks_every(range: &Range<f64>, step: f64) -> Vec<f64> {
    let first = (range.start / step).ceil() as i64;
    let last = (range.end / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// About six ticks at 1, 2 or 5 times a power of ten.
fn nice_ticks(range: &Range<f64>) -> Vec<f64> {
    let span = range.end - range.start;
    if !(span.is_finite() && span > 0.0) {
        return vec![range.start];
    }
    let raw = span / 6.0;
    let power = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * power)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * power);
    ticks_every(range, step)
}

/// A number rounded to `digits` decimals, without a minus sign on zero.
pub fn fixed(v: f64, digits: usize) -> String {
    let text = format!("{v:.digits$}");
    if text
        .trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        text.trim_start_matches('-').to_string()
    } else {
        text
    }
}

/// Days from `t0` to `t` (both in ns).
pub fn days(t0: i64, t: i64) -> f64 {
    (t - t0) as f64 / NANOS_PER_DAY as f64
}

/// A range covering the finite values (with their error bars), padded by 8 %.
pub fn range_of(values: impl Iterator<Item = f64>) -> Option<Range<f64>> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return None;
    }
    let span = hi - lo;
    let pad = if span > 0.0 {
        span * 0.08
    } else {
        (lo.abs() * 1e-6).max(0.5)
    };
    Some(lo - pad..hi + pad)
}

/// Enough decimals to tell the ticks of a span apart.
pub fn decimals(span: f64) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 2;
    }
    (2.0 - span.log10().floor()).clamp(0.0, 8.0) as usize
}
