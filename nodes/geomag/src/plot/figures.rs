//! The figures, as backend-free specs: what each panel shows, built from [`PlotData`] alone.
//! `render` draws them.

use super::axes::{days, fixed, range_of, XAxis};
use super::load::PlotData;
use crate::outputs::baselines_csv::BaselineRow;
use geomag_messages::time::NANOS_PER_DAY;
use geomag_messages::{BaselineStatus, Model};
use plotters::style::RGBColor;
use std::ops::Range;

const BLUE_: RGBColor = RGBColor(31, 119, 180);
const ORANGE_: RGBColor = RGBColor(255, 127, 14);
const GREEN_: RGBColor = RGBColor(44, 160, 44);
pub const RED_: RGBColor = RGBColor(214, 39, 40);
const GREY_: RGBColor = RGBColor(127, 127, 127);

const XYZ: [&str; 3] = ["X", "Y", "Z"];
const UVW: [&str; 3] = ["U", "V", "W"];

/// Pixel sizes of the figures.
const BASELINES_SIZE: (u32, u32) = (2000, 1100);
const REGRESSION_SIZE: (u32, u32) = (1500, 1100);
const DIFFERENCE_SIZE: (u32, u32) = (1500, 1000);
const DIFFERENCE_WITH_DELTA_F_SIZE: (u32, u32) = (1500, 1300);
const COEFFICIENTS_SIZE: (u32, u32) = (1700, 1300);
const TEMPERATURE_SIZE: (u32, u32) = (1700, 800);

/// How a series' points are drawn.
#[derive(Clone, Copy)]
pub enum Mark {
    Dot,
    Cross,
    Line,
    /// A thin line for long series.
    Trace,
}

/// A labelled set of points of one colour.
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    pub mark: Mark,
    pub points: Vec<(f64, f64)>,
    /// ±1 σ error bars, empty or one per point.
    pub errors: Vec<f64>,
}

impl Series {
    fn new(label: impl Into<String>, color: RGBColor, mark: Mark) -> Series {
        Series {
            label: label.into(),
            color,
            mark,
            points: Vec::new(),
            errors: Vec::new(),
        }
    }
}

/// One panel: its axes, series and vertical markers (alerts).
pub struct Panel {
    pub caption: String,
    pub x: XAxis,
    pub y_desc: String,
    pub x_range: Range<f64>,
    pub series: Vec<Series>,
    /// `(x, label)` of each vertical marker.
    pub markers: Vec<(f64, String)>,
    /// Values the y range must include besides the data (the zero line of a difference).
    pub extra_y: Vec<f64>,
}

impl Panel {
    /// A panel over UTC time (days since `t0`) with those of `series` that have points, and the
    /// alert markers.
    fn over_time(
        caption: String,
        t0: i64,
        y_desc: String,
        x_range: &Range<f64>,
        series: impl IntoIterator<Item = Series>,
        markers: &[(f64, String)],
    ) -> Panel {
        Panel {
            caption,
            x: XAxis::Time { t0 },
            y_desc,
            x_range: x_range.clone(),
            series: series
                .into_iter()
                .filter(|s| !s.points.is_empty())
                .collect(),
            markers: markers.to_vec(),
            extra_y: Vec::new(),
        }
    }
}

/// A figure: a file name, a pixel size, a title and a grid of panels, row by row.
pub struct Figure {
    pub name: &'static str,
    pub size: (u32, u32),
    pub title: String,
    /// (rows, columns).
    pub grid: (usize, usize),
    pub panels: Vec<Panel>,
}

/// Every figure `data` can fill: baselines and regression always, coefficients with matrices
/// over time, corrected minus reference with a reference.
pub fn all(data: &PlotData) -> Vec<Figure> {
    let mut figures = vec![baselines(data), regression(data)];
    if !data.matrices.is_empty() {
        figures.push(coefficients(data));
    }
    if data
        .matrices
        .iter()
        .any(|m| !m.temperature_terms.is_empty())
    {
        figures.push(temperature_coefficients(data));
    }
    if !data.difference.is_empty() {
        figures.push(difference(data));
    }
    figures
}

impl PlotData {
    /// The UTC midnight before the first instant drawn: the origin of time axes.
    fn t0(&self) -> i64 {
        let first = self
            .spots
            .iter()
            .map(|s| s.t_ns)
            .chain(self.matrices.iter().map(|m| m.t_ns))
            .chain(self.difference.iter().map(|d| d.0))
            .min()
            .unwrap_or(0);
        first.div_euclid(NANOS_PER_DAY) * NANOS_PER_DAY
    }

    fn time_range(&self, times: impl Iterator<Item = i64>) -> Range<f64> {
        let t0 = self.t0();
        let (lo, hi) = times.fold((i64::MAX, i64::MIN), |(lo, hi), t| (lo.min(t), hi.max(t)));
        if lo > hi {
            return 0.0..1.0;
        }
        let (a, b) = (days(t0, lo), days(t0, hi));
        let pad = ((b - a) * 0.03).max(1.0 / 48.0);
        a - pad..b + pad
    }

    fn markers(&self) -> Vec<(f64, String)> {
        let t0 = self.t0();
        self.alerts
            .iter()
            .map(|a| {
                let kind = format!("{:?}", a.kind).to_lowercase();
                (
                    days(t0, a.t_ns),
                    if a.cleared {
                        format!("{kind} cleared")
                    } else {
                        kind
                    },
                )
            })
            .chain(
                self.events
                    .iter()
                    .map(|e| (days(t0, e.t_ns), format!("{} event", e.kind))),
            )
            .collect()
    }

    fn title(&self, what: &str) -> String {
        format!("{} {} — {what}", self.station, self.sensor)
    }
}

/// Paper Fig. 4: baselines before and after, per component, and beside them the innovations
/// (the out-of-sample check the in-sample "after" cannot be).
pub fn baselines(data: &PlotData) -> Figure {
    let seq = data
        .final_seq
        .map_or(String::new(), |s| format!(", seq {s}"));
    let t0 = data.t0();
    let x_range = data.time_range(data.spots.iter().map(|s| s.t_ns));
    let markers = data.markers();
    let columns = ["before", "after (in-sample)", "innovation (out-of-sample)"];
    let mut panels = Vec::new();
    for c in 0..3 {
        for (col, title) in columns.iter().enumerate() {
            let mut used = Series::new("used", BLUE_, Mark::Dot);
            let mut rejected = Series::new("rejected", RED_, Mark::Cross);
            let mut late = Series::new("late", GREY_, Mark::Dot);
            for s in &data.spots {
                let y = [s.before[c], s.after[c], s.innovation[c]][col];
                if !y.is_finite() {
                    continue;
                }
                let p = (days(t0, s.t_ns), y);
                match s.status {
                    BaselineStatus::Used => used.points.push(p),
                    BaselineStatus::Rejected => rejected.points.push(p),
                    BaselineStatus::Late => late.points.push(p),
                    BaselineStatus::Uncovered => {}
                }
            }
            panels.push(Panel::over_time(
                format!("{} {title}", XYZ[c]),
                t0,
                format!(
                    "{} {} (nT)",
                    XYZ[c],
                    if col == 2 { "innovation" } else { "baseline" }
                ),
                &x_range,
                [used, rejected, late],
                &markers,
            ));
        }
    }
    Figure {
        name: "baselines",
        size: BASELINES_SIZE,
        title: data.title(&format!(
            "baselines before (spot − v), after (spot − M·v, final matrix{seq}: in-sample), innovations (spot − prediction of the matrix in use before it: out-of-sample)"
        )),
        grid: (3, 3),
        panels,
    }
}

/// Paper Fig. 2: each baseline component against its most correlated variometer component.
pub fn regression(data: &PlotData) -> Figure {
    let used: Vec<&BaselineRow> = data
        .spots
        .iter()
        .filter(|s| s.status == BaselineStatus::Used)
        .collect();
    let mut panels = Vec::new();
    for c in 0..3 {
        // The variometer component this baseline correlates with most (before calibration).
        let j = (0..3)
            .max_by(|&a, &b| {
                let r = |k: usize| {
                    let (x, y): (Vec<f64>, Vec<f64>) =
                        used.iter().map(|s| (s.variometer[k], s.before[c])).unzip();
                    line_fit(&x, &y).map_or(0.0, |f| f.r.abs())
                };
                r(a).total_cmp(&r(b))
            })
            .unwrap_or(c);
        for after in [false, true] {
            let y_of = |s: &BaselineRow| if after { s.after[c] } else { s.before[c] };
            let mut points = Series::new("used", BLUE_, Mark::Dot);
            points.points = used.iter().map(|s| (s.variometer[j], y_of(s))).collect();
            let mut rejected = Series::new("rejected", RED_, Mark::Cross);
            rejected.points = data
                .spots
                .iter()
                .filter(|s| s.status == BaselineStatus::Rejected)
                .map(|s| (s.variometer[j], y_of(s)))
                .collect();
            let x_range = range_of(points.points.iter().chain(&rejected.points).map(|p| p.0))
                .unwrap_or(0.0..1.0);
            let (xs, ys): (Vec<f64>, Vec<f64>) = points.points.iter().copied().unzip();
            let mut series = vec![points];
            if let Some(fit) = line_fit(&xs, &ys) {
                let mut line = Series::new(
                    format!(
                        "least squares: slope {} nT/nT, r = {}",
                        fixed(fit.slope, 5),
                        fixed(fit.r, 3)
                    ),
                    ORANGE_,
                    Mark::Line,
                );
                line.points = [x_range.start, x_range.end]
                    .iter()
                    .map(|&x| (x, fit.intercept + fit.slope * x))
                    .collect();
                series.push(line);
            }
            if !rejected.points.is_empty() {
                series.push(rejected);
            }
            panels.push(Panel {
                caption: format!(
                    "{} baseline {} vs variometer {}",
                    XYZ[c],
                    if after { "after" } else { "before" },
                    UVW[j]
                ),
                x: XAxis::Value(format!("variometer {} (nT)", UVW[j])),
                y_desc: format!("{} baseline (nT)", XYZ[c]),
                x_range,
                series,
                markers: Vec::new(),
                extra_y: Vec::new(),
            });
        }
    }
    Figure {
        name: "regression",
        size: REGRESSION_SIZE,
        title: data.title(
            "baselines against the variometer component they correlate with, least-squares line (used spots)",
        ),
        grid: (3, 2),
        panels,
    }
}

/// Paper Fig. 5: corrected minus reference.
pub fn difference(data: &PlotData) -> Figure {
    let t0 = data.t0();
    let x_range = data.time_range(data.difference.iter().map(|d| d.0));
    let markers = data.markers();
    let mut panels: Vec<Panel> = (0..3)
        .map(|c| {
            let values: Vec<f64> = data
                .difference
                .iter()
                .map(|d| d.1[c])
                .filter(|v| v.is_finite())
                .collect();
            let rms =
                (values.iter().map(|v| v * v).sum::<f64>() / values.len().max(1) as f64).sqrt();
            let max = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let mut line = Series::new(
                format!("RMS {rms:.3} nT, max |Δ| {max:.3} nT (of the 1-minute means)"),
                GREEN_,
                Mark::Trace,
            );
            line.points = data
                .difference
                .iter()
                .map(|d| (days(t0, d.0), d.1[c]))
                .collect();
            Panel {
                // The zero line is always in view.
                extra_y: vec![0.0],
                ..Panel::over_time(
                    format!("{} corrected − reference", XYZ[c]),
                    t0,
                    format!("Δ{} (nT)", XYZ[c]),
                    &x_range,
                    [line],
                    &markers,
                )
            }
        })
        .collect();
    if data.delta_f.is_empty() {
        return Figure {
            name: "corrected-minus-reference",
            size: DIFFERENCE_SIZE,
            title: data.title("corrected field minus reference, 1-minute means"),
            grid: (3, 1),
            panels,
        };
    }
    // With a scalar magnetometer: ΔF, the check that needs no reference.
    let values: Vec<f64> = data.delta_f.iter().map(|d| d.1).collect();
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    let mut line = Series::new(
        format!("mean {mean:.3} nT, standard deviation {sd:.3} nT (of the 1-minute means)"),
        GREEN_,
        Mark::Trace,
    );
    line.points = data
        .delta_f
        .iter()
        .map(|(t, d)| (days(t0, *t), *d))
        .collect();
    panels.push(Panel {
        extra_y: vec![0.0],
        ..Panel::over_time(
            "ΔF = |corrected X, Y, Z| − F".to_string(),
            t0,
            "ΔF (nT)".to_string(),
            &x_range,
            [line],
            &markers,
        )
    });
    Figure {
        name: "corrected-minus-reference",
        size: DIFFERENCE_WITH_DELTA_F_SIZE,
        title: data.title("corrected field minus reference, and ΔF, 1-minute means"),
        grid: (4, 1),
        panels,
    }
}

/// The coefficients and offsets of every fit over time, ±1 SE.
pub fn coefficients(data: &PlotData) -> Figure {
    let t0 = data.t0();
    let x_range = data.time_range(data.matrices.iter().map(|m| m.t_ns));
    let markers = data.markers();
    let mut panels = Vec::new();
    for i in 0..4 {
        for j in 0..3 {
            let mut full = Series::new("full fit", BLUE_, Mark::Dot);
            let mut offsets_only = Series::new("offsets-only fit", ORANGE_, Mark::Dot);
            for m in &data.matrices {
                let (value, se) = if i < 3 {
                    (m.matrix[i][j], m.std_error_matrix[i][j])
                } else {
                    (m.offset[j], m.std_error_offset[j])
                };
                let target = match m.model {
                    Model::Full => &mut full,
                    // An offsets-only fit carries the previous matrix: only its offsets were
                    // fitted.
                    Model::OffsetsOnly if i == 3 => &mut offsets_only,
                    Model::OffsetsOnly => continue,
                };
                target.points.push((days(t0, m.t_ns), value));
                target.errors.push(se);
            }
            let (caption, y_desc) = if i < 3 {
                (
                    format!("m{}{} ({} from {})", i + 1, j + 1, XYZ[i], UVW[j]),
                    format!("m{}{} (nT/nT)", i + 1, j + 1),
                )
            } else {
                (
                    format!("{} offset {}0", XYZ[j], XYZ[j].to_lowercase()),
                    format!("{}0 (nT)", XYZ[j].to_lowercase()),
                )
            };
            panels.push(Panel::over_time(
                caption,
                t0,
                y_desc,
                &x_range,
                [full, offsets_only],
                &markers,
            ));
        }
    }
    Figure {
        name: "coefficients",
        size: COEFFICIENTS_SIZE,
        title: data.title("matrix coefficients and offsets of every fit, ±1 standard error"),
        grid: (4, 3),
        panels,
    }
}

/// The temperature coefficients of the state estimate over time, ±1 SE, beside the
/// plausibility bound (±1 nT/°C, named in the report) and INTERMAGNET's 0.25 nT/°C: a row per
/// temperature the record carries, a column per component.
pub fn temperature_coefficients(data: &PlotData) -> Figure {
    use geomag_calibration::state_space::{
        INTERMAGNET_TEMPERATURE_NT_PER_C, TEMPERATURE_BOUND_NT_PER_C,
    };
    let t0 = data.t0();
    let x_range = data.time_range(data.matrices.iter().map(|m| m.t_ns));
    let markers = data.markers();
    let mut panels = Vec::new();
    let mut rows = 0;
    for temperature in geomag_messages::Temperature::ALL {
        let terms: Vec<(i64, &geomag_messages::TemperatureTerm)> = data
            .matrices
            .iter()
            .flat_map(|m| {
                m.temperature_terms
                    .iter()
                    .filter(|t| t.temperature == temperature)
                    .map(|t| (m.t_ns, t))
            })
            .collect();
        if terms.is_empty() {
            continue;
        }
        rows += 1;
        for c in 0..3 {
            let mut kappa = Series::new("state estimate", BLUE_, Mark::Dot);
            for (t, term) in &terms {
                kappa
                    .points
                    .push((days(t0, *t), term.coefficient_nt_per_c[c]));
                kappa.errors.push(term.std_error_nt_per_c[c]);
            }
            let bound = |label: &str, value: f64, color| {
                let mut line = Series::new(label, color, Mark::Line);
                line.points = vec![(x_range.start, value), (x_range.end, value)];
                line
            };
            let mut panel = Panel::over_time(
                format!("{} per {} temperature", XYZ[c], temperature.name()),
                t0,
                format!("κ {} (nT/°C)", XYZ[c]),
                &x_range,
                [
                    kappa,
                    bound(
                        &format!("±{TEMPERATURE_BOUND_NT_PER_C} nT/°C bound"),
                        TEMPERATURE_BOUND_NT_PER_C,
                        RED_,
                    ),
                    bound("", -TEMPERATURE_BOUND_NT_PER_C, RED_),
                    bound(
                        &format!("INTERMAGNET ±{INTERMAGNET_TEMPERATURE_NT_PER_C} nT/°C"),
                        INTERMAGNET_TEMPERATURE_NT_PER_C,
                        GREY_,
                    ),
                    bound("", -INTERMAGNET_TEMPERATURE_NT_PER_C, GREY_),
                ],
                &markers,
            );
            panel.extra_y = vec![0.0];
            panels.push(panel);
        }
    }
    Figure {
        name: "temperature-coefficients",
        size: TEMPERATURE_SIZE,
        title: data.title("temperature coefficients of the state estimate, ±1 standard error"),
        grid: (rows, 3),
        panels,
    }
}

/// An ordinary least-squares line `y = intercept + slope·x` and the correlation r.
struct LineFit {
    intercept: f64,
    slope: f64,
    r: f64,
}

fn line_fit(x: &[f64], y: &[f64]) -> Option<LineFit> {
    let pairs: Vec<(f64, f64)> = x
        .iter()
        .zip(y)
        .map(|(a, b)| (*a, *b))
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .collect();
    if pairs.len() < 3 {
        return None;
    }
    let n = pairs.len() as f64;
    let mx = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pairs.iter().map(|p| p.1).sum::<f64>() / n;
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for (a, b) in &pairs {
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
        sxy += (a - mx) * (b - my);
    }
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let r = if syy > 0.0 {
        sxy / (sxx * syy).sqrt()
    } else {
        0.0
    };
    Some(LineFit {
        intercept: my - slope * mx,
        slope,
        r,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_fit_recovers_a_line_and_its_correlation() {
        let x = [1.0, 2.0, 3.0, 4.0];
        let y = [3.0, 5.0, 7.0, 9.0];
        let fit = line_fit(&x, &y).unwrap();
        assert!((fit.slope - 2.0).abs() < 1e-12 && (fit.intercept - 1.0).abs() < 1e-12);
        assert!((fit.r - 1.0).abs() < 1e-12);
        assert!(line_fit(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_none());
    }
}
