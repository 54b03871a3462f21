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
//! Alerts and operator events in a session are drawn as vertical lines labelled with their
//! kind.
//!
//! [`load`] reads what is drawn, [`figures`] turns it into backend-free figure specs,
//! [`axes`] places ticks and formats numbers, [`render`] draws a spec as PNG or SVG.

mod axes;
mod figures;
mod load;
mod render;

pub use load::{delta_f_series, difference_series, from_dir, from_session, PlotData};

use crate::inputs::files::Strictness;
use crate::inputs::variometer;
use crate::outputs::Staging;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// Flags of `geomag plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotFlags {
    /// A session recording (`.mcap`) or an output directory of `run`/`demo`.
    #[arg(value_name = "SESSION.mcap|DIR")]
    pub input: PathBuf,
    /// Output directory for the PNG and SVG files.
    #[arg(long)]
    pub out: PathBuf,
    /// Reference field (IAGA-2002 or variometer CSV with X, Y, Z): adds corrected minus
    /// reference.
    #[arg(long)]
    pub reference: Option<PathBuf>,
}

/// Runs `geomag plot`: returns the files written.
///
/// # Errors
/// An unreadable input or reference, or a picture that cannot be written.
pub fn plot(flags: PlotFlags) -> Result<Vec<PathBuf>> {
    let reference = match &flags.reference {
        Some(path) => Some(
            variometer::load_variometer_file(path, None, "reference", Strictness::Tolerant)?
                .samples,
        ),
        None => None,
    };
    let data = if flags.input.is_dir() {
        from_dir(&flags.input, reference.as_deref())?
    } else if flags.input.is_file() {
        from_session(&flags.input, reference.as_deref())?
    } else {
        bail!("{}: no such file or directory", flags.input.display());
    };
    let staging = Staging::new(&flags.out)?;
    let written = write_all(&data, &staging.path(""))?;
    let written = written.iter().map(|p| staging.final_path(p)).collect();
    staging.commit()?;
    Ok(written)
}

/// Writes every figure of `data` as PNG and SVG into `dir` (created if needed); names are
/// `baselines`, `regression`, `coefficients` and, with a reference, `corrected-minus-reference`,
/// prefixed by `STATION-SENSOR-` when there are several stations or sensors. Returns the paths.
///
/// # Errors
/// Nothing to draw, a drawing or encoding failure, or an I/O error naming the file.
pub fn write_all(data: &[PlotData], dir: &Path) -> Result<Vec<PathBuf>> {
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
        for figure in figures::all(d) {
            let png_path = dir.join(format!("{prefix}{}.png", figure.name));
            let png = render::png(&figure).with_context(|| format!("{}", png_path.display()))?;
            std::fs::write(&png_path, png)
                .with_context(|| format!("cannot write {}", png_path.display()))?;
            written.push(png_path);
            let svg_path = dir.join(format!("{prefix}{}.svg", figure.name));
            let svg = render::svg(&figure).with_context(|| format!("{}", svg_path.display()))?;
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
    use crate::outputs::baselines_csv::BaselineRow;
    use geomag_messages::time::NANOS_PER_MINUTE;
    use geomag_messages::{Alert, AlertKind, BaselineStatus, Severity};

    fn synthetic() -> PlotData {
        let t0 = 1_748_736_000_000_000_000; // 2025-06-01T00:00:00Z
        let spots = (0..48)
            .map(|k| {
                let x = k as f64;
                let v = [20.0 + x, -80.0 + 3.0 * x.sin(), 5.0 + 2.0 * x.cos()];
                BaselineRow {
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
                    reason: None,
                    final_status: None,
                    rejected_reason: None,
                    temperature: [f64::NAN; 2],
                    event: String::new(),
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
            delta_f: Vec::new(),
            events: Vec::new(),
        }
    }

    #[test]
    fn alerts_are_drawn_as_labelled_markers() {
        let data = synthetic();
        let svg = render::svg(&figures::baselines(&data)).unwrap();
        // One marker per panel (three components; before, after and innovations).
        assert_eq!(svg.matches("jump").count(), 9);
        let png = render::png(&figures::baselines(&data)).unwrap();
        assert!(png.starts_with(b"\x89PNG"));
        // Without the alert, no marker.
        let mut quiet = data.clone();
        quiet.alerts.clear();
        let svg = render::svg(&figures::baselines(&quiet)).unwrap();
        assert!(!svg.contains("jump"));
        // An operator event is drawn like an alert, labelled with its kind.
        quiet.events.push(geomag_messages::OperatorEvent {
            station: "TST".into(),
            sensor: "S1".into(),
            t_ns: data.alerts[0].t_ns,
            kind: geomag_messages::EventKind::Relevel,
            components: [true; 3],
            note: String::new(),
        });
        let svg = render::svg(&figures::baselines(&quiet)).unwrap();
        assert_eq!(svg.matches("relevel event").count(), 9);
    }

    #[test]
    fn the_regression_picks_the_most_correlated_component() {
        let data = synthetic();
        let svg = render::svg(&figures::regression(&data)).unwrap();
        // X follows V (slope −0.25), Y follows U (slope 0.27).
        assert!(svg.contains("X baseline before vs variometer V"), "X");
        assert!(svg.contains("Y baseline before vs variometer U"), "Y");
        assert!(svg.contains("slope -0.25000 nT/nT"), "slope");
    }
}
