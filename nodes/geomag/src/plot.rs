//! `geomag plot`: the pictures observatory staff judge a calibration by (Gonsette et al. 2017,
//! Figs. 2, 4 and 5), as PNG and SVG.
//!
//! - `baselines`: baselines before (spot − v, Eq. 2) and after (spot − M·v, final matrix)
//!   calibration over UTC time, per component (Fig. 4);
//! - `regression`: each baseline component against the variometer component it correlates
//!   with most, with the least-squares line, before and after (Fig. 2);
//! - `corrected-minus-reference`: the corrected field minus a reference, 1-minute means (Fig. 5);
//! - `coefficients`: the matrix coefficients and offsets of every fit over time, ±1 standard
//!   error.
//!
//! Alerts in a session are drawn as vertical lines labelled with their kind. Text goes through
//! ab_glyph with DejaVu Sans embedded in the binary: no system font library is needed.

use crate::recording;
use anyhow::{bail, Context, Result};
use geomag_messages::time::{format_iso, Civil, NANOS_PER_DAY, NANOS_PER_MINUTE};
use geomag_messages::{
    Alert, AnyMessage, BaselinePoint, BaselineStatus, CalibrationMatrix, Model, VariometerSample,
};
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// One absolute spot as the pictures need it.
#[derive(Debug, Clone, PartialEq)]
pub struct SpotPoint {
    /// Time of the spot (ns).
    pub t_ns: i64,
    /// Its status in the final fit.
    pub status: BaselineStatus,
    /// spot − v (nT).
    pub before: [f64; 3],
    /// spot − M·v with the final matrix (nT).
    pub after: [f64; 3],
    /// The variometer value paired with it, v (nT; NaN when uncovered).
    pub variometer: [f64; 3],
    /// Its innovation: spot − (M·v + o) with the matrix in use before it (nT; NaN before the
    /// first matrix).
    pub innovation: [f64; 3],
}

/// Everything drawn for one station and sensor.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlotData {
    /// Station id.
    pub station: String,
    /// Sensor id.
    pub sensor: String,
    /// The spots, in time order.
    pub spots: Vec<SpotPoint>,
    /// `seq` of the matrix the `after` baselines use.
    pub final_seq: Option<u64>,
    /// Every matrix published, in order.
    pub matrices: Vec<CalibrationMatrix>,
    /// Alerts about this station and sensor.
    pub alerts: Vec<Alert>,
    /// Corrected minus reference: `(bucket start, mean difference X, Y, Z in nT)` per minute.
    pub difference: Vec<(i64, [f64; 3])>,
}

impl SpotPoint {
    /// A spot from its baseline point and its absolute value; `after` uses `matrix`.
    pub fn new(b: &BaselinePoint, spot_xyz: &[f64; 3], matrix: &[[f64; 3]; 3]) -> SpotPoint {
        let variometer = [0, 1, 2].map(|c| spot_xyz[c] - b.before[c]);
        SpotPoint {
            t_ns: b.t_ns,
            status: b.status,
            before: b.before,
            after: geomag_calibration::baseline::after(spot_xyz, matrix, &variometer),
            variometer,
            innovation: b.innovation,
        }
    }
}

/// Corrected minus reference at the instants both have, as 1-minute means.
pub fn difference_series(
    corrected: impl IntoIterator<Item = (i64, [f64; 3])>,
    reference: &[VariometerSample],
) -> Vec<(i64, [f64; 3])> {
    let by_time: HashMap<i64, [f64; 3]> = reference.iter().map(|s| (s.t_ns, s.uvw)).collect();
    let mut buckets: BTreeMap<i64, ([f64; 3], [u32; 3])> = BTreeMap::new();
    for (t, x) in corrected {
        let Some(r) = by_time.get(&t) else { continue };
        let entry = buckets
            .entry(t.div_euclid(NANOS_PER_MINUTE) * NANOS_PER_MINUTE)
            .or_insert(([0.0; 3], [0; 3]));
        for c in 0..3 {
            let d = x[c] - r[c];
            if d.is_finite() {
                entry.0[c] += d;
                entry.1[c] += 1;
            }
        }
    }
    buckets
        .into_iter()
        .map(|(t, (sum, n))| {
            (
                t,
                [0, 1, 2].map(|c| {
                    if n[c] > 0 {
                        sum[c] / n[c] as f64
                    } else {
                        f64::NAN
                    }
                }),
            )
        })
        .collect()
}

/// The plot data of every station and sensor in a recorded session. Corrected batches are
/// compared with `reference` when given.
///
/// # Errors
/// The recording cannot be read, or it holds no calibration output to draw.
pub fn from_session(path: &Path, reference: Option<&[VariometerSample]>) -> Result<Vec<PlotData>> {
    let messages = recording::read(path)?;
    let mut spots: HashMap<(String, i64), [f64; 3]> = HashMap::new();
    let mut baselines: BTreeMap<(String, String), Vec<BaselinePoint>> = BTreeMap::new();
    let mut matrices: BTreeMap<(String, String), Vec<CalibrationMatrix>> = BTreeMap::new();
    let mut corrected: BTreeMap<(String, String), Vec<FieldRow>> = BTreeMap::new();
    let mut alerts = Vec::new();
    for m in &messages {
        let decoded = AnyMessage::decode(&m.schema, &m.payload).with_context(|| {
            format!(
                "{}: {} at {}",
                path.display(),
                m.key,
                format_iso(m.log_time_ns)
            )
        })?;
        match decoded {
            AnyMessage::AbsoluteSpot(s) => {
                spots.insert((s.station, s.t_ns), s.xyz);
            }
            AnyMessage::BaselinePoint(b) => baselines
                .entry((b.station.clone(), b.sensor.clone()))
                .or_default()
                .push(b),
            AnyMessage::CalibrationMatrix(c) => matrices
                .entry((c.station.clone(), c.sensor.clone()))
                .or_default()
                .push(c),
            AnyMessage::CorrectedBatch(b) if reference.is_some() => corrected
                .entry((b.station.clone(), b.sensor.clone()))
                .or_default()
                .extend(b.samples.iter().map(|s| (s.t_ns, s.xyz))),
            AnyMessage::Alert(a) => alerts.push(a),
            _ => {}
        }
    }
    if matrices.is_empty() {
        bail!(
            "{}: no calibration matrix in this recording: nothing to plot (record the calibration outputs, `geomag/*/calibration/**`)",
            path.display()
        );
    }
    let mut out = Vec::new();
    for ((station, sensor), mut ms) in matrices {
        ms.sort_by_key(|m| m.seq);
        let last = ms.last().expect("at least one matrix");
        let mut points: Vec<SpotPoint> = baselines
            .remove(&(station.clone(), sensor.clone()))
            .unwrap_or_default()
            .iter()
            .filter_map(|b| {
                spots
                    .get(&(station.clone(), b.t_ns))
                    .map(|xyz| SpotPoint::new(b, xyz, &last.matrix))
            })
            .collect();
        // The final fit decides which spots it used.
        for p in &mut points {
            if p.status == BaselineStatus::Used && last.spots_rejected_ns.contains(&p.t_ns) {
                p.status = BaselineStatus::Rejected;
            }
        }
        points.sort_by_key(|p| p.t_ns);
        let difference = match (
            reference,
            corrected.remove(&(station.clone(), sensor.clone())),
        ) {
            (Some(r), Some(mut c)) => {
                c.sort_by_key(|s| s.0);
                difference_series(c, r)
            }
            _ => Vec::new(),
        };
        out.push(PlotData {
            alerts: alerts
                .iter()
                .filter(|a| a.station == station && a.sensor.as_ref().is_none_or(|s| *s == sensor))
                .cloned()
                .collect(),
            final_seq: Some(last.seq),
            station,
            sensor,
            spots: points,
            matrices: ms,
            difference,
        });
    }
    Ok(out)
}

/// A time and three field components (nT).
type FieldRow = (i64, [f64; 3]);

fn csv_number(text: &str) -> Result<f64, String> {
    if text.is_empty() {
        return Ok(f64::NAN);
    }
    text.parse::<f64>()
        .map_err(|_| format!("not a number: {text:?}"))
}

/// The plot data of an output directory of `run` or `demo`: its `session.mcap` when there is
/// one (every matrix over time); else `calibration.json` and `baselines.csv` (the final matrix
/// only).
///
/// # Errors
/// Missing or malformed files, naming file, line and field.
pub fn from_dir(dir: &Path, reference: Option<&[VariometerSample]>) -> Result<Vec<PlotData>> {
    let session = dir.join("session.mcap");
    if session.is_file() {
        return from_session(&session, reference);
    }
    let json_path = dir.join("calibration.json");
    let csv_path = dir.join("baselines.csv");
    if !json_path.is_file() || !csv_path.is_file() {
        bail!(
            "{}: neither a session.mcap nor calibration.json and baselines.csv: not an output directory of `geomag run` or `geomag demo`",
            dir.display()
        );
    }
    let json: serde_json::Value = serde_json::from_str(&crate::sources::read_text(&json_path)?)
        .with_context(|| format!("{}", json_path.display()))?;
    let field = |name: &str| -> Result<&serde_json::Value> {
        json.get(name)
            .with_context(|| format!("{}: field {name} missing", json_path.display()))
    };
    let text = |name: &str| -> Result<String> {
        Ok(field(name)?.as_str().unwrap_or_default().to_string())
    };
    // The file must be one `correct` reads.
    crate::jobs::read_calibration(&json_path)?;
    let seq = json.get("seq").and_then(serde_json::Value::as_u64);
    let station = text("station")?;
    let sensor = text("sensor")?;

    let csv = crate::sources::read_text(&csv_path)?;
    let table =
        geomag_formats::csv::read_table(&csv).map_err(|e| anyhow::anyhow!(e.in_file(&csv_path)))?;
    let column = |name: &str| table.column(name);
    let (Some(t_col), Some(s_col)) = (column("time"), column("status")) else {
        bail!(
            "{}:{}: field time,status: missing columns",
            csv_path.display(),
            table.header_line
        );
    };
    let cols = |names: [&str; 3]| -> Option<[usize; 3]> {
        Some([column(names[0])?, column(names[1])?, column(names[2])?])
    };
    let before_cols = cols(["before_x", "before_y", "before_z"]);
    let after_cols = cols(["after_x", "after_y", "after_z"]);
    let (Some(before_cols), Some(after_cols)) = (before_cols, after_cols) else {
        bail!(
            "{}:{}: field before_x..after_z: missing columns",
            csv_path.display(),
            table.header_line
        );
    };
    let var_cols = cols(["var_u", "var_v", "var_w"]);
    let innovation_cols = cols(["innovation_x", "innovation_y", "innovation_z"]);
    let mut spots = Vec::new();
    for (line, fields) in &table.rows {
        let line = *line;
        // Every row has the header's fields (the table reader checks).
        let number = |col: usize, name: &str| -> Result<f64> {
            csv_number(&fields[col])
                .map_err(|e| anyhow::anyhow!("{}:{line}: field {name}: {e}", csv_path.display()))
        };
        let t_ns = geomag_messages::time::parse_iso(&fields[t_col])
            .map_err(|e| anyhow::anyhow!("{}:{line}: field time: {e}", csv_path.display()))?;
        let status = match fields[s_col].as_str() {
            "used" => BaselineStatus::Used,
            "rejected" => BaselineStatus::Rejected,
            "uncovered" => BaselineStatus::Uncovered,
            "late" => BaselineStatus::Late,
            other => bail!(
                "{}:{line}: field status: unknown status {other:?} (used, rejected, uncovered, late)",
                csv_path.display()
            ),
        };
        let three = |cols: [usize; 3], names: [&str; 3]| -> Result<[f64; 3]> {
            Ok([
                number(cols[0], names[0])?,
                number(cols[1], names[1])?,
                number(cols[2], names[2])?,
            ])
        };
        spots.push(SpotPoint {
            t_ns,
            status,
            before: three(before_cols, ["before_x", "before_y", "before_z"])?,
            after: three(after_cols, ["after_x", "after_y", "after_z"])?,
            variometer: match var_cols {
                Some(c) => three(c, ["var_u", "var_v", "var_w"])?,
                None => [f64::NAN; 3],
            },
            innovation: match innovation_cols {
                Some(c) => three(c, ["innovation_x", "innovation_y", "innovation_z"])?,
                None => [f64::NAN; 3],
            },
        });
    }
    let difference = match reference {
        Some(r) => {
            let corrected = crate::sources::load_corrected_dir(&dir.join("corrected"))?;
            difference_series(corrected, r)
        }
        None => Vec::new(),
    };
    Ok(vec![PlotData {
        station,
        sensor,
        spots,
        final_seq: seq,
        matrices: Vec::new(),
        alerts: Vec::new(),
        difference,
    }])
}

const BLUE_: RGBColor = RGBColor(31, 119, 180);
const ORANGE_: RGBColor = RGBColor(255, 127, 14);
const GREEN_: RGBColor = RGBColor(44, 160, 44);
const RED_: RGBColor = RGBColor(214, 39, 40);
const GREY_: RGBColor = RGBColor(127, 127, 127);
const FONT: &str = "sans-serif";

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // DejaVu Sans is a valid TrueType font: registration cannot fail.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

#[derive(Clone, Copy)]
enum Mark {
    Dot,
    Cross,
    Line,
    /// A thin line for long series.
    Trace,
}

struct Series {
    label: String,
    color: RGBColor,
    mark: Mark,
    points: Vec<(f64, f64)>,
    /// ±1 σ error bars, empty or one per point.
    errors: Vec<f64>,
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

/// The x axis of a panel.
enum XAxis {
    /// UTC time; x is in days since `t0`.
    Time { t0: i64 },
    /// A quantity, with its description.
    Value(String),
}

impl XAxis {
    /// Tick positions: round UTC hours or days for time, 1-2-5 steps for values.
    fn ticks(&self, range: &Range<f64>) -> Vec<f64> {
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
    fn label(&self, x: f64, step: f64) -> String {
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
    fn desc(&self, step: f64) -> String {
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
struct TickedAxis {
    range: Range<f64>,
    ticks: Vec<f64>,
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
fn fixed(v: f64, digits: usize) -> String {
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

fn days(t0: i64, t: i64) -> f64 {
    (t - t0) as f64 / NANOS_PER_DAY as f64
}

/// A range covering the finite values (with their error bars), padded by 8 %.
fn range_of(values: impl Iterator<Item = f64>) -> Option<Range<f64>> {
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
fn decimals(span: f64) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 2;
    }
    (2.0 - span.log10().floor()).clamp(0.0, 8.0) as usize
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Draws one panel: series with a legend, optional vertical markers (alerts).
#[allow(clippy::too_many_arguments)]
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    x: &XAxis,
    y_desc: &str,
    x_range: Range<f64>,
    series: &[Series],
    markers: &[(f64, String)],
    extra_y: &[f64],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let y_range = range_of(
        series
            .iter()
            .flat_map(|s| {
                s.points.iter().enumerate().flat_map(move |(i, p)| {
                    let e = s.errors.get(i).copied().unwrap_or(0.0);
                    [p.1 - e, p.1 + e]
                })
            })
            .chain(extra_y.iter().copied()),
    );
    let Some(y_range) = y_range else {
        area.draw(&Text::new(
            format!("{caption}: no data"),
            (20, 20),
            (FONT, 16).into_font(),
        ))?;
        return Ok(());
    };
    let y_decimals = decimals(y_range.end - y_range.start);
    let x_ticks = x.ticks(&x_range);
    let x_step = if x_ticks.len() > 1 {
        x_ticks[1] - x_ticks[0]
    } else {
        x_range.end - x_range.start
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 17).into_font())
        .margin(10)
        .margin_right(24)
        .x_label_area_size(44)
        .y_label_area_size(82)
        .build_cartesian_2d(
            TickedAxis {
                range: x_range.clone(),
                ticks: x_ticks,
            },
            y_range.clone(),
        )?;
    let x_fmt = |v: &f64| x.label(*v, x_step);
    let y_fmt = |v: &f64| fixed(*v, y_decimals);
    chart
        .configure_mesh()
        .x_desc(x.desc(x_step))
        .y_desc(y_desc)
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()?;
    for (mx, label) in markers {
        if !x_range.contains(mx) {
            continue;
        }
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(*mx, y_range.start), (*mx, y_range.end)],
            RED_.mix(0.7).stroke_width(1),
        )))?;
        chart.draw_series(std::iter::once(Text::new(
            label.clone(),
            (*mx, y_range.end),
            (FONT, 12).into_font().color(&RED_),
        )))?;
    }
    let mut any_label = false;
    for s in series {
        let color = s.color;
        if !s.errors.is_empty() {
            chart.draw_series(
                s.points
                    .iter()
                    .zip(&s.errors)
                    .filter(|(_, e)| e.is_finite())
                    .map(|(&(px, py), &e)| {
                        PathElement::new(vec![(px, py - e), (px, py + e)], color.mix(0.6))
                    }),
            )?;
        }
        let finite = s
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite());
        let drawn = match s.mark {
            Mark::Dot => chart.draw_series(finite.map(|p| Circle::new(p, 3, color.filled())))?,
            Mark::Cross => {
                chart.draw_series(finite.map(|p| Cross::new(p, 5, color.stroke_width(2))))?
            }
            Mark::Line => chart.draw_series(LineSeries::new(finite, color.stroke_width(2)))?,
            Mark::Trace => chart.draw_series(LineSeries::new(finite, color.stroke_width(1)))?,
        };
        if !s.label.is_empty() {
            any_label = true;
            let mark = s.mark;
            drawn.label(s.label.clone()).legend(move |(lx, ly)| {
                let element: DynElement<'static, DB, (i32, i32)> = match mark {
                    Mark::Dot => Circle::new((lx + 8, ly), 3, color.filled()).into_dyn(),
                    Mark::Cross => Cross::new((lx + 8, ly), 5, color.stroke_width(2)).into_dyn(),
                    Mark::Line | Mark::Trace => {
                        PathElement::new(vec![(lx, ly), (lx + 16, ly)], color.stroke_width(2))
                            .into_dyn()
                    }
                };
                element
            });
        }
    }
    if any_label {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .label_font((FONT, 13))
            .position(legend_corner(series, &x_range, &y_range))
            .draw()?;
    }
    Ok(())
}

/// The corner of the plot with the fewest data points, for the legend (upper right on ties).
fn legend_corner(series: &[Series], x: &Range<f64>, y: &Range<f64>) -> SeriesLabelPosition {
    // (right, upper) for upper right, lower right, upper left, lower left.
    let corners = [(true, true), (true, false), (false, true), (false, false)];
    let count = |(right, upper): (bool, bool)| {
        series
            .iter()
            .flat_map(|s| &s.points)
            .filter(|p| {
                let fx = (p.0 - x.start) / (x.end - x.start);
                let fy = (p.1 - y.start) / (y.end - y.start);
                let in_x = if right { fx > 0.55 } else { fx < 0.45 };
                let in_y = if upper { fy > 0.7 } else { fy < 0.3 };
                in_x && in_y
            })
            .count()
    };
    let best = (0..corners.len())
        .min_by_key(|&i| (count(corners[i]), i))
        .unwrap_or(0);
    match best {
        1 => SeriesLabelPosition::LowerRight,
        2 => SeriesLabelPosition::UpperLeft,
        3 => SeriesLabelPosition::LowerLeft,
        _ => SeriesLabelPosition::UpperRight,
    }
}

const XYZ: [&str; 3] = ["X", "Y", "Z"];
const UVW: [&str; 3] = ["U", "V", "W"];

impl PlotData {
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
            .collect()
    }

    fn title(&self, what: &str) -> String {
        format!("{} {} — {what}", self.station, self.sensor)
    }

    /// Paper Fig. 4: baselines before and after, per component, and beside them the
    /// innovations (the out-of-sample check the in-sample "after" cannot be).
    fn draw_baselines<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let seq = self
            .final_seq
            .map_or(String::new(), |s| format!(", seq {s}"));
        let root = root.titled(
            &self.title(&format!(
                "baselines before (spot − v), after (spot − M·v, final matrix{seq}: in-sample), innovations (spot − prediction of the matrix in use before it: out-of-sample)"
            )),
            (FONT, 20),
        )?;
        let panels = root.split_evenly((3, 3));
        let t0 = self.t0();
        let x_range = self.time_range(self.spots.iter().map(|s| s.t_ns));
        let markers = self.markers();
        let columns = ["before", "after (in-sample)", "innovation (out-of-sample)"];
        for c in 0..3 {
            for (col, title) in columns.iter().enumerate() {
                let mut used = Series::new("used", BLUE_, Mark::Dot);
                let mut rejected = Series::new("rejected", RED_, Mark::Cross);
                let mut late = Series::new("late", GREY_, Mark::Dot);
                for s in &self.spots {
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
                let series: Vec<Series> = [used, rejected, late]
                    .into_iter()
                    .filter(|s| !s.points.is_empty())
                    .collect();
                panel(
                    &panels[3 * c + col],
                    &format!("{} {title}", XYZ[c]),
                    &XAxis::Time { t0 },
                    &format!(
                        "{} {} (nT)",
                        XYZ[c],
                        if col == 2 { "innovation" } else { "baseline" }
                    ),
                    x_range.clone(),
                    &series,
                    &markers,
                    &[],
                )?;
            }
        }
        Ok(())
    }

    /// Paper Fig. 2: each baseline component against its most correlated variometer component.
    fn draw_regression<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(
            &self.title(
                "baselines against the variometer component they correlate with, least-squares line (used spots)",
            ),
            (FONT, 20),
        )?;
        let panels = root.split_evenly((3, 2));
        for c in 0..3 {
            let used: Vec<&SpotPoint> = self
                .spots
                .iter()
                .filter(|s| s.status == BaselineStatus::Used)
                .collect();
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
            for (col, after) in [(0usize, false), (1, true)] {
                let y_of = |s: &SpotPoint| if after { s.after[c] } else { s.before[c] };
                let mut points = Series::new("used", BLUE_, Mark::Dot);
                points.points = used.iter().map(|s| (s.variometer[j], y_of(s))).collect();
                let mut rejected = Series::new("rejected", RED_, Mark::Cross);
                rejected.points = self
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
                panel(
                    &panels[2 * c + col],
                    &format!(
                        "{} baseline {} vs variometer {}",
                        XYZ[c],
                        if after { "after" } else { "before" },
                        UVW[j]
                    ),
                    &XAxis::Value(format!("variometer {} (nT)", UVW[j])),
                    &format!("{} baseline (nT)", XYZ[c]),
                    x_range,
                    &series,
                    &[],
                    &[],
                )?;
            }
        }
        Ok(())
    }

    /// Paper Fig. 5: corrected minus reference.
    fn draw_difference<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(
            &self.title("corrected field minus reference, 1-minute means"),
            (FONT, 20),
        )?;
        let panels = root.split_evenly((3, 1));
        let t0 = self.t0();
        let x_range = self.time_range(self.difference.iter().map(|d| d.0));
        for c in 0..3 {
            let values: Vec<f64> = self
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
            line.points = self
                .difference
                .iter()
                .map(|d| (days(t0, d.0), d.1[c]))
                .collect();
            panel(
                &panels[c],
                &format!("{} corrected − reference", XYZ[c]),
                &XAxis::Time { t0 },
                &format!("Δ{} (nT)", XYZ[c]),
                x_range.clone(),
                &[line],
                &self.markers(),
                &[0.0],
            )?;
        }
        Ok(())
    }

    /// The coefficients and offsets of every fit over time, ±1 SE.
    fn draw_coefficients<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(
            &self.title("matrix coefficients and offsets of every fit, ±1 standard error"),
            (FONT, 20),
        )?;
        let panels = root.split_evenly((4, 3));
        let t0 = self.t0();
        let x_range = self.time_range(self.matrices.iter().map(|m| m.t_ns));
        let markers = self.markers();
        for i in 0..4 {
            for j in 0..3 {
                let mut full = Series::new("full fit", BLUE_, Mark::Dot);
                let mut offsets_only = Series::new("offsets-only fit", ORANGE_, Mark::Dot);
                for m in &self.matrices {
                    let (value, se) = if i < 3 {
                        (m.matrix[i][j], m.std_error_matrix[i][j])
                    } else {
                        (m.offset[j], m.std_error_offset[j])
                    };
                    let target = match m.model {
                        Model::Full => &mut full,
                        // An offsets-only fit carries the previous matrix: only its offsets
                        // were fitted.
                        Model::OffsetsOnly if i == 3 => &mut offsets_only,
                        Model::OffsetsOnly => continue,
                    };
                    target.points.push((days(t0, m.t_ns), value));
                    target.errors.push(se);
                }
                let series: Vec<Series> = [full, offsets_only]
                    .into_iter()
                    .filter(|s| !s.points.is_empty())
                    .collect();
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
                panel(
                    &panels[3 * i + j],
                    &caption,
                    &XAxis::Time { t0 },
                    &y_desc,
                    x_range.clone(),
                    &series,
                    &markers,
                    &[],
                )?;
            }
        }
        Ok(())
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

/// Pixel sizes of the figures.
const BASELINES_SIZE: (u32, u32) = (2000, 1100);
const REGRESSION_SIZE: (u32, u32) = (1500, 1100);
const DIFFERENCE_SIZE: (u32, u32) = (1500, 1000);
const COEFFICIENTS_SIZE: (u32, u32) = (1700, 1300);

/// A drawing surface of either backend.
enum Canvas<'r, 'b> {
    Bitmap(&'r DrawingArea<BitMapBackend<'b>, Shift>),
    Svg(&'r DrawingArea<SVGBackend<'b>, Shift>),
}

/// Draws one figure on either backend.
type FigureFn = fn(&PlotData, Canvas<'_, '_>) -> DrawResult;

fn render_png(size: (u32, u32), draw: impl Fn(Canvas<'_, '_>) -> DrawResult) -> Result<Vec<u8>> {
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        draw(Canvas::Bitmap(&root)).map_err(|e| anyhow::anyhow!("drawing: {e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, size.0, size.1);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&pixels)?;
        writer.finish()?;
    }
    Ok(bytes)
}

fn render_svg(size: (u32, u32), draw: impl Fn(Canvas<'_, '_>) -> DrawResult) -> Result<String> {
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        draw(Canvas::Svg(&root)).map_err(|e| anyhow::anyhow!("drawing: {e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(text)
}

/// Writes every figure of `data` as PNG and SVG into `dir` (created if needed); names are
/// `baselines`, `regression`, `coefficients` and, with a reference, `corrected-minus-reference`,
/// prefixed by `STATION-SENSOR-` when there are several stations or sensors. Returns the paths.
///
/// # Errors
/// Nothing to draw, a drawing or encoding failure, or an I/O error naming the file.
pub fn write_all(data: &[PlotData], dir: &Path) -> Result<Vec<PathBuf>> {
    register_font();
    if data.is_empty() {
        bail!("nothing to plot");
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut written = Vec::new();
    for d in data {
        let prefix = if data.len() > 1 {
            format!("{}-{}-", d.station, d.sensor)
        } else {
            String::new()
        };
        let mut figures: Vec<(&str, (u32, u32), FigureFn)> = vec![
            ("baselines", BASELINES_SIZE, |d, c| match c {
                Canvas::Bitmap(a) => d.draw_baselines(a),
                Canvas::Svg(a) => d.draw_baselines(a),
            }),
            ("regression", REGRESSION_SIZE, |d, c| match c {
                Canvas::Bitmap(a) => d.draw_regression(a),
                Canvas::Svg(a) => d.draw_regression(a),
            }),
        ];
        if !d.matrices.is_empty() {
            figures.push(("coefficients", COEFFICIENTS_SIZE, |d, c| match c {
                Canvas::Bitmap(a) => d.draw_coefficients(a),
                Canvas::Svg(a) => d.draw_coefficients(a),
            }));
        }
        if !d.difference.is_empty() {
            figures.push((
                "corrected-minus-reference",
                DIFFERENCE_SIZE,
                |d, c| match c {
                    Canvas::Bitmap(a) => d.draw_difference(a),
                    Canvas::Svg(a) => d.draw_difference(a),
                },
            ));
        }
        for (name, size, draw) in figures {
            let png_path = dir.join(format!("{prefix}{name}.png"));
            let png = render_png(size, |c| draw(d, c))
                .with_context(|| format!("{}", png_path.display()))?;
            std::fs::write(&png_path, png)
                .with_context(|| format!("cannot write {}", png_path.display()))?;
            written.push(png_path);
            let svg_path = dir.join(format!("{prefix}{name}.svg"));
            let svg = render_svg(size, |c| draw(d, c))
                .with_context(|| format!("{}", svg_path.display()))?;
            std::fs::write(&svg_path, svg)
                .with_context(|| format!("cannot write {}", svg_path.display()))?;
            written.push(svg_path);
        }
    }
    Ok(written)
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

    #[test]
    fn difference_series_averages_per_minute_at_common_instants() {
        let reference: Vec<VariometerSample> = (0..120)
            .map(|k| VariometerSample {
                t_ns: k * 1_000_000_000,
                uvw: [1.0, 2.0, 3.0],
                f: f64::NAN,
                temperature_c: f64::NAN,
            })
            .collect();
        let corrected = (0..180).map(|k| (k * 1_000_000_000, [1.5, 2.0, 3.0 + k as f64]));
        let d = difference_series(corrected, &reference);
        assert_eq!(d.len(), 2);
        assert_eq!(d[0].0, 0);
        assert_eq!(d[0].1[0], 0.5);
        assert_eq!(d[0].1[2], 29.5);
        assert_eq!(d[1].1[2], 89.5);
    }
}

#[cfg(test)]
mod alert_tests {
    use super::*;
    use geomag_messages::{AlertKind, Severity};

    fn synthetic() -> PlotData {
        let t0 = 1_748_736_000_000_000_000; // 2025-06-01T00:00:00Z
        let spots = (0..48)
            .map(|k| {
                let x = k as f64;
                let v = [20.0 + x, -80.0 + 3.0 * x.sin(), 5.0 + 2.0 * x.cos()];
                SpotPoint {
                    t_ns: t0 + k * 30 * NANOS_PER_MINUTE,
                    status: if k == 20 {
                        BaselineStatus::Rejected
                    } else {
                        BaselineStatus::Used
                    },
                    before: [20100.0 - 0.25 * v[1], 650.0 + 0.27 * v[0], 44377.0],
                    after: [20102.0 + 0.01 * (k % 5) as f64, 655.0, 44378.0],
                    variometer: v,
                    innovation: [0.1 * (k % 3) as f64, -0.2, 0.05 * (k % 4) as f64],
                }
            })
            .collect();
        PlotData {
            station: "TST".into(),
            sensor: "S1".into(),
            spots,
            final_seq: Some(47),
            matrices: Vec::new(),
            alerts: vec![Alert {
                station: "TST".into(),
                sensor: Some("S1".into()),
                node: None,
                stream: None,
                t_ns: t0 + 12 * 3_600_000_000_000,
                kind: AlertKind::Jump,
                severity: Severity::Warning,
                size: 3.0,
                span_ns: None,
                confidence: 0.9,
                cleared: false,
                text: "baseline jump".into(),
            }],
            difference: Vec::new(),
        }
    }

    #[test]
    fn alerts_are_drawn_as_labelled_markers() {
        register_font();
        let data = synthetic();
        let svg = render_svg(BASELINES_SIZE, |c| match c {
            Canvas::Bitmap(a) => data.draw_baselines(a),
            Canvas::Svg(a) => data.draw_baselines(a),
        })
        .unwrap();
        // One marker per panel (three components; before, after and innovations).
        assert_eq!(svg.matches("jump").count(), 9);
        let png = render_png(BASELINES_SIZE, |c| match c {
            Canvas::Bitmap(a) => data.draw_baselines(a),
            Canvas::Svg(a) => data.draw_baselines(a),
        })
        .unwrap();
        assert!(png.starts_with(b"\x89PNG"));
        // Without the alert, no marker.
        let mut quiet = data.clone();
        quiet.alerts.clear();
        let svg = render_svg(BASELINES_SIZE, |c| match c {
            Canvas::Bitmap(a) => quiet.draw_baselines(a),
            Canvas::Svg(a) => quiet.draw_baselines(a),
        })
        .unwrap();
        assert!(!svg.contains("jump"));
    }

    #[test]
    fn the_regression_picks_the_most_correlated_component() {
        register_font();
        let data = synthetic();
        let svg = render_svg(REGRESSION_SIZE, |c| match c {
            Canvas::Bitmap(a) => data.draw_regression(a),
            Canvas::Svg(a) => data.draw_regression(a),
        })
        .unwrap();
        // X follows V (slope −0.25), Y follows U (slope 0.27).
        assert!(svg.contains("X baseline before vs variometer V"), "X");
        assert!(svg.contains("Y baseline before vs variometer U"), "Y");
        assert!(svg.contains("slope -0.25000 nT/nT"), "slope");
    }
}
