//! Rendering: one figure spec drawn on either backend, encoded as PNG or SVG. Text goes through
//! ab_glyph with DejaVu Sans embedded in the binary: no system font library is needed.

use super::axes::{decimals, fixed, range_of, TickedAxis};
use super::figures::{Figure, Mark, Panel, Series, RED_};
use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;

const FONT: &str = "sans-serif";

/// Registers the embedded font once per process.
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // DejaVu Sans is a valid TrueType font: registration cannot fail.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// The figure as PNG bytes (8-bit RGB).
///
/// # Errors
/// A drawing or encoding failure.
pub fn png(figure: &Figure) -> Result<Vec<u8>> {
    register_font();
    let size = figure.size;
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        draw(figure, &root).map_err(|e| anyhow::anyhow!("drawing: {e}"))?;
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

/// The figure as an SVG document.
///
/// # Errors
/// A drawing failure.
pub fn svg(figure: &Figure) -> Result<String> {
    register_font();
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, figure.size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        draw(figure, &root).map_err(|e| anyhow::anyhow!("drawing: {e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(text)
}

/// The one figure scaffold: a title over a grid of panels, filled row by row.
fn draw<DB: DrawingBackend>(figure: &Figure, root: &DrawingArea<DB, Shift>) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let root = root.titled(&figure.title, (FONT, 20))?;
    let areas = root.split_evenly(figure.grid);
    for (area, spec) in areas.iter().zip(&figure.panels) {
        panel(area, spec)?;
    }
    Ok(())
}

/// Draws one panel: series with a legend, optional vertical markers (alerts).
fn panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, spec: &Panel) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let Panel {
        caption,
        x,
        y_desc,
        x_range,
        series,
        markers,
        extra_y,
    } = spec;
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
    let x_ticks = x.ticks(x_range);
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
            .position(legend_corner(series, x_range, &y_range))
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
