//! `calibration.json`: the calibration a run found (`format: geomag-calibration/1`;
//! docs/reference.md, "Output files of `run`"). Numbers are written with full f64 precision
//! (shortest round-trip form), so they read back exactly; a value that is not a number is `null`.

use anyhow::{bail, Context, Result};
use geomag_calibration::baseline::{apply_with_temperature, TemperatureTerms};
use geomag_calibration::decompose::{std_errors, CONVENTION};
use geomag_calibration::state_space::Track;
use geomag_calibration::{AdoptedBaseline, AdoptionModel, BaselinePiece, PiecewiseBaseline};
use geomag_messages::time::{format_iso, parse_iso};
use geomag_messages::{CalibrationMatrix, ComponentDetection, Diagnostic};
use serde_json::{json, Map, Value};

/// The format name written in the file.
pub const FORMAT: &str = "geomag-calibration/1";

fn baseline_json(b: &AdoptedBaseline) -> Value {
    json!({
        "model": b.model.name(),
        "coefficients": {"x": b.coefficients[0], "y": b.coefficients[1], "z": b.coefficients[2]},
        "valid": {"start": format_iso(b.valid_start_ns), "end": format_iso(b.valid_end_ns)},
    })
}

fn detection(d: &[ComponentDetection; 3]) -> Value {
    let one = |c: &ComponentDetection| json!({"slopes": c.slopes, "std_errors": c.std_errors, "correlations": c.correlations, "verdict": c.verdict.as_str()});
    json!({"x": one(&d[0]), "y": one(&d[1]), "z": one(&d[2])})
}

/// Corrected minus reference, per component (nT).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceComparison {
    /// RMS of the differences.
    pub rms: [f64; 3],
    /// Largest absolute difference.
    pub max: [f64; 3],
    /// Samples compared.
    pub samples: usize,
}

/// Everything the file holds.
pub struct CalibrationFile<'a> {
    /// The final matrix.
    pub matrix: &'a CalibrationMatrix,
    /// The detection of the same fit.
    pub diagnostic: Option<&'a Diagnostic>,
    /// The adopted baseline, one piece per interval between baseline jumps.
    pub adopted: &'a PiecewiseBaseline,
    /// F pier correction (nT).
    pub f_pier_correction_nt: f64,
    /// Comparison with a reference, if one was given.
    pub reference: Option<ReferenceComparison>,
    /// Sentences an operator must read (also printed as `WARNING:` lines).
    pub warnings: &'a [String],
    /// Per UTC day, the largest 1σ of the corrected X, Y, Z (nT), `uncertainty.daily_max`.
    pub uncertainty_daily_max: &'a std::collections::BTreeMap<i64, [f64; 3]>,
}

/// Per component X, Y, Z as `{x, y, z}`.
fn xyz<T: serde::Serialize>(v: &[T; 3]) -> Value {
    json!({"x": v[0], "y": v[1], "z": v[2]})
}

impl CalibrationFile<'_> {
    /// The JSON document.
    pub fn to_json(&self) -> Value {
        let m = self.matrix;
        let d = &m.decomposition;
        let se = std_errors(&m.matrix, &m.covariance);
        let mut doc = json!({
            "format": FORMAT,
            "estimator": m.estimator.as_str(),
            "station": m.station,
            "sensor": m.sensor,
            "seq": m.seq,
            "model": m.model.as_str(),
            "window": {"start": format_iso(m.window_ns[0]), "end": format_iso(m.window_ns[1])},
            "matrix": m.matrix,
            "offset": m.offset,
            "std_error": {"matrix": m.std_error_matrix, "offset": m.std_error_offset},
            "residual_rms": m.residual_rms,
            "condition_number": m.condition_number,
            "field_uncertainty": m.field_uncertainty,
            "spots_used": m.spots_used,
            "spots_rejected": m.spots_rejected_ns.iter().map(|t| format_iso(*t)).collect::<Vec<_>>(),
            "spots_uncovered": m.spots_uncovered_ns.iter().map(|t| format_iso(*t)).collect::<Vec<_>>(),
            "decomposition": {
                "convention": CONVENTION,
                "scale": d.scale,
                "angles_deg": {"alpha": d.alpha_deg, "beta": d.beta_deg, "gamma": d.gamma_deg},
                "non_orthogonality_deg": d.non_orthogonality_deg,
                "reflection": d.reflection,
                "std_error": {
                    "scale": se.scale,
                    "angles_deg": {"alpha": se.alpha_deg, "beta": se.beta_deg, "gamma": se.gamma_deg},
                    "non_orthogonality_deg": se.non_orthogonality_deg,
                },
            },
            "covariance": xyz(&m.covariance),
            "excursion": {"nt": m.excursion_nt, "uncertainty": xyz(&m.excursion_uncertainty)},
            "offset_rate_nt_per_day": m.offset_rate_nt_per_day,
            "detection": match self.diagnostic {
                Some(diag) => json!({
                    "before": detection(&diag.before),
                    "after": detection(&diag.after),
                    "innovations": diag.innovations.as_ref().map_or(Value::Null, detection),
                }),
                None => Value::Null,
            },
            "adopted_baseline": baseline_json(self.adopted.current()),
            "adopted_baseline_pieces": self.adopted.pieces.iter().map(|p| {
                let mut piece = baseline_json(&p.baseline);
                piece["applies_from"] = p.from_ns.map_or(Value::Null, |t| Value::String(format_iso(t)));
                piece
            }).collect::<Vec<_>>(),
            "f_pier_correction": self.f_pier_correction_nt,
            "warnings": self.warnings,
        });
        if let Some(refusal) = &m.refusal {
            doc["refusal"] = Value::String(refusal.to_string());
        }
        if let Some(reference) = &m.variometer_reference {
            doc["variometer_reference"] = json!(reference);
        }
        if !m.state_covariance.is_empty() {
            doc["state_covariance"] = xyz(&[0, 1, 2].map(|k| m.state_covariance[k].clone()));
        }
        if m.estimator == geomag_messages::Estimator::State {
            // One entry per temperature the record carries (none: empty objects).
            let per = |f: fn(&geomag_messages::TemperatureTerm) -> Value| -> Value {
                m.temperature_terms
                    .iter()
                    .map(|t| (t.temperature.name().to_string(), f(t)))
                    .collect::<Map<String, Value>>()
                    .into()
            };
            doc["temperature_coefficient"] = per(|t| xyz(&t.coefficient_nt_per_c));
            doc["std_error"]["temperature_coefficient"] = per(|t| xyz(&t.std_error_nt_per_c));
            doc["temperature_reference_c"] = per(|t| json!(t.reference_c));
        }
        if let Some(r) = &self.reference {
            doc["reference"] = json!({"rms": r.rms, "max": r.max});
        }
        if !self.uncertainty_daily_max.is_empty() {
            let days: Map<String, Value> = self
                .uncertainty_daily_max
                .iter()
                .map(|(day, sigma)| (format_iso(*day)[..10].to_string(), xyz(sigma)))
                .collect();
            doc["uncertainty"] = json!({"daily_max": days});
        }
        doc
    }
}

/// What `correct` needs from a calibration file.
#[derive(Debug, Clone, PartialEq)]
pub struct AppliedCalibration {
    /// Rows map (u, v, w) to x, y, z.
    pub matrix: [[f64; 3]; 3],
    /// Offsets (nT), used when there is no adopted baseline.
    pub offset: [f64; 3],
    /// The adopted baseline, if the file has one.
    pub adopted: Option<PiecewiseBaseline>,
    /// Added to F (nT).
    pub f_pier_correction_nt: f64,
    /// `seq` of the matrix, if given.
    pub seq: Option<u64>,
    /// The station and the sensor calibrated, if given.
    pub station: Option<String>,
    /// The variometer id, if given.
    pub sensor: Option<String>,
    /// The state estimate's u_ref (nT), if given.
    pub variometer_reference: Option<[f64; 3]>,
    /// The state estimate through the span (`states.csv`): when given, its smoothed
    /// estimate is applied instead of `matrix` and the baseline.
    pub states: Option<Track>,
    /// The fit's covariance per component of (m1, m2, m3, offset), uncentred, if given
    /// (calibration.json `covariance`): the per-sample uncertainty without `states`.
    pub covariance: Option<[[[f64; 4]; 4]; 3]>,
    /// The temperature terms (calibration.json `temperature_coefficient` and
    /// `temperature_reference_c`), applied without `states`.
    pub temperature: TemperatureTerms,
    /// How old a temperature a sample without its own may be corrected with (ns).
    pub temperature_gap_ns: i64,
}

impl AppliedCalibration {
    /// The baseline (or offset) to add at `t_ns`.
    pub fn baseline_at(&self, t_ns: i64) -> [f64; 3] {
        self.adopted.as_ref().map_or(self.offset, |a| a.at(t_ns))
    }

    /// The matrix and offsets applied at `t_ns`: the state track's there, else `matrix` and
    /// the baseline.
    pub fn transform_at(&self, t_ns: i64) -> ([[f64; 3]; 3], [f64; 3]) {
        match &self.states {
            Some(track) => track.transform_at(t_ns),
            None => (self.matrix, self.baseline_at(t_ns)),
        }
    }

    /// The temperature terms applied at `t_ns`: the state track's there, else the file's.
    pub fn temperature_at(&self, t_ns: i64) -> TemperatureTerms {
        match &self.states {
            Some(track) => track.temperature_at(t_ns),
            None => self.temperature,
        }
    }

    /// The temperatures each sample of `samples` (a record in time order) is corrected with
    /// (`TemperatureHold`).
    pub fn temperatures(&self, samples: &[geomag_messages::VariometerSample]) -> Vec<[f64; 2]> {
        geomag_calibration::pairing::TemperatureHold::along(samples, self.temperature_gap_ns)
    }

    /// Whether the calibration has a temperature term.
    pub fn has_temperature_terms(&self) -> bool {
        match &self.states {
            Some(track) => track.temperature_reference.iter().any(Option::is_some),
            None => self.temperature.is_on(),
        }
    }

    /// The corrected X, Y, Z of the reading `u` with the temperatures `temperature` (°C; NaN:
    /// none) at `t_ns`: docs/contracts.md's formula with [`Self::transform_at`] and
    /// [`Self::temperature_at`].
    pub fn correct_at(&self, t_ns: i64, u: &[f64; 3], temperature: &[f64; 2]) -> [f64; 3] {
        let (matrix, offset) = self.transform_at(t_ns);
        apply_with_temperature(&matrix, &offset, &self.temperature_at(t_ns), u, temperature)
    }

    /// The 1σ of each corrected component (nT) of the variometer reading `u` with the
    /// temperatures `temperature` at `t_ns`: the state track's (its covariance at `t_ns`, see
    /// `Track::sigma_at`), else the fit's √(gᵀ·C·g) with g = (u, 1), the same at every time;
    /// `None` when neither is known. NaN where `u` has a missing component.
    pub fn sigma_at(&self, t_ns: i64, u: &[f64; 3], temperature: &[f64; 2]) -> Option<[f64; 3]> {
        if let Some(track) = &self.states {
            return Some(track.sigma_at(t_ns, u, temperature));
        }
        let covariance = self.covariance.as_ref()?;
        let g = [u[0], u[1], u[2], 1.0];
        Some(covariance.map(|c| geomag_calibration::state_space::sigma(&c, &g, &[0.0; 4], 0.0)))
    }
}

/// calibration.json's `covariance` `{x, y, z}` (4×4 each); `None` when absent, null or
/// holding a value that is not a number (an identity matrix's unknowns).
fn read_covariance(v: Option<&Value>) -> Result<Option<[[[f64; 4]; 4]; 3]>> {
    let Some(v @ Value::Object(_)) = v else {
        return Ok(None);
    };
    let mut out = [[[0.0; 4]; 4]; 3];
    for (k, name) in ["x", "y", "z"].iter().enumerate() {
        let rows = v[*name]
            .as_array()
            .filter(|rows| rows.len() == 4)
            .with_context(|| format!("covariance.{name}: expected 4 rows"))?;
        for (i, row) in rows.iter().enumerate() {
            let Some(row) = row.as_array().filter(|r| r.len() == 4) else {
                bail!("covariance.{name}[{i}]: expected 4 numbers");
            };
            for (j, x) in row.iter().enumerate() {
                match x.as_f64() {
                    Some(x) if x.is_finite() => out[k][i][j] = x,
                    _ => return Ok(None),
                }
            }
        }
    }
    Ok(Some(out))
}

fn numbers(v: &Value, what: &str) -> Result<Vec<f64>> {
    let items = v
        .as_array()
        .with_context(|| format!("{what}: expected an array of numbers"))?;
    items
        .iter()
        .map(|x| {
            x.as_f64()
                .with_context(|| format!("{what}: {x} is not a number"))
        })
        .collect()
}

fn triple(v: &Value, what: &str) -> Result<[f64; 3]> {
    let n = numbers(v, what)?;
    if n.len() != 3 {
        bail!("{what}: expected 3 numbers, got {}", n.len());
    }
    Ok([n[0], n[1], n[2]])
}

/// Reads a calibration file; only `matrix` and `offset` are required.
///
/// # Errors
/// Malformed JSON or a missing or malformed field, named.
pub fn read(text: &str) -> Result<AppliedCalibration> {
    let doc: Value = serde_json::from_str(text).context("not valid JSON")?;
    let obj: &Map<String, Value> = doc.as_object().context("expected a JSON object")?;
    let rows = obj
        .get("matrix")
        .context("field `matrix` is missing")?
        .as_array()
        .context("field `matrix`: expected 3 rows")?;
    if rows.len() != 3 {
        bail!("field `matrix`: expected 3 rows, got {}", rows.len());
    }
    let matrix = [
        triple(&rows[0], "matrix[0]")?,
        triple(&rows[1], "matrix[1]")?,
        triple(&rows[2], "matrix[2]")?,
    ];
    let offset = triple(
        obj.get("offset").context("field `offset` is missing")?,
        "offset",
    )?;
    if matrix
        .iter()
        .flatten()
        .chain(&offset)
        .any(|x| !x.is_finite())
    {
        bail!("fields `matrix` and `offset` must hold finite numbers");
    }
    let adopted = match (
        obj.get("adopted_baseline_pieces"),
        obj.get("adopted_baseline"),
    ) {
        (Some(Value::Array(pieces)), _) if !pieces.is_empty() => {
            let mut read = Vec::new();
            for (k, p) in pieces.iter().enumerate() {
                let from_ns =
                    match &p["applies_from"] {
                        Value::Null => None,
                        Value::String(t) => Some(parse_iso(t).with_context(|| {
                            format!("adopted_baseline_pieces[{k}].applies_from")
                        })?),
                        _ => bail!(
                            "adopted_baseline_pieces[{k}].applies_from: expected a time or null"
                        ),
                    };
                let baseline = read_baseline(p, &format!("adopted_baseline_pieces[{k}]"))?;
                read.push(BaselinePiece { from_ns, baseline });
            }
            if read
                .windows(2)
                .any(|w| w[1].from_ns.is_none() || w[0].from_ns >= w[1].from_ns)
            {
                bail!("adopted_baseline_pieces: pieces must be in time order, only the first without applies_from");
            }
            Some(PiecewiseBaseline { pieces: read })
        }
        (_, None | Some(Value::Null)) => None,
        (_, Some(a)) => Some(PiecewiseBaseline::single(read_baseline(
            a,
            "adopted_baseline",
        )?)),
    };
    let f_pier_correction_nt = match obj.get("f_pier_correction") {
        None | Some(Value::Null) => 0.0,
        Some(v) => v.as_f64().context("f_pier_correction: expected a number")?,
    };
    Ok(AppliedCalibration {
        matrix,
        offset,
        adopted,
        f_pier_correction_nt,
        seq: obj.get("seq").and_then(Value::as_u64),
        station: obj
            .get("station")
            .and_then(Value::as_str)
            .map(str::to_string),
        sensor: obj
            .get("sensor")
            .and_then(Value::as_str)
            .map(str::to_string),
        variometer_reference: match obj.get("variometer_reference") {
            None | Some(Value::Null) => None,
            Some(v) => Some(triple(v, "variometer_reference")?),
        },
        states: None,
        covariance: read_covariance(obj.get("covariance"))?,
        temperature: read_temperature(obj)?,
        temperature_gap_ns: geomag_calibration::CalibratorSettings::default().temperature_gap_ns,
    })
}

/// `temperature_coefficient {sensor: {x, y, z}, electronics: …}` with
/// `temperature_reference_c {sensor, electronics}`: a term needs both; absent: no term.
fn read_temperature(obj: &Map<String, Value>) -> Result<TemperatureTerms> {
    let mut terms = TemperatureTerms::NONE;
    let (Some(coefficients), Some(references)) = (
        obj.get("temperature_coefficient"),
        obj.get("temperature_reference_c"),
    ) else {
        return Ok(terms);
    };
    for (j, name) in geomag_calibration::state_space::TEMPERATURE_NAMES
        .iter()
        .enumerate()
    {
        let (kappa, reference) = (&coefficients[*name], &references[*name]);
        if kappa.is_null() && reference.is_null() {
            continue;
        }
        let reference = reference
            .as_f64()
            .with_context(|| format!("temperature_reference_c.{name}: expected a number"))?;
        let kappa = ["x", "y", "z"].map(|c| kappa[c].as_f64());
        let [Some(x), Some(y), Some(z)] = kappa else {
            bail!("temperature_coefficient.{name}: expected numbers x, y, z");
        };
        terms.reference[j] = Some(reference);
        for (k, value) in [x, y, z].into_iter().enumerate() {
            terms.coefficient[k][j] = value;
        }
    }
    Ok(terms)
}

/// Reads `calibration.json` (or another tool's file holding at least `matrix` and `offset`).
///
/// # Errors
/// The file cannot be read or is malformed; the error names it.
pub fn read_file(path: &std::path::Path) -> Result<AppliedCalibration> {
    let text = crate::inputs::files::read_text(path)?;
    read(&text).with_context(|| format!("{}", path.display()))
}

fn read_baseline(a: &Value, what: &str) -> Result<AdoptedBaseline> {
    let model: AdoptionModel = a["model"]
        .as_str()
        .with_context(|| format!("{what}.model: expected a string"))?
        .parse()
        .map_err(anyhow::Error::msg)?;
    let coefficients = [
        numbers(&a["coefficients"]["x"], &format!("{what}.coefficients.x"))?,
        numbers(&a["coefficients"]["y"], &format!("{what}.coefficients.y"))?,
        numbers(&a["coefficients"]["z"], &format!("{what}.coefficients.z"))?,
    ];
    if coefficients
        .iter()
        .any(|c| c.is_empty() || c.iter().any(|x| !x.is_finite()))
    {
        bail!("{what}.coefficients: each component needs finite coefficients");
    }
    let time = |key: &str| -> Result<i64> {
        let text = a["valid"][key]
            .as_str()
            .with_context(|| format!("{what}.valid.{key}: expected a time"))?;
        parse_iso(text).with_context(|| format!("{what}.valid.{key}"))
    };
    Ok(AdoptedBaseline {
        model,
        coefficients,
        valid_start_ns: time("start")?,
        valid_end_ns: time("end")?,
    })
}
