//! The short report `demo` and `run` print: every number with its unit.

use super::RunOutcome;
use geomag_calibration::adopted::FinalStatus;
use geomag_calibration::decompose::std_errors;
use geomag_calibration::state_space::{
    INTERMAGNET_TEMPERATURE_NT_PER_C, TEMPERATURE_BOUND_NT_PER_C,
};
use geomag_messages::{BaselineStatus, Decomposition, Model};
use std::fmt::Write as _;

fn range(values: impl Iterator<Item = f64>) -> f64 {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if hi >= lo {
        hi - lo
    } else {
        f64::NAN
    }
}

/// The report; `truth` is the simulated instrument when known.
pub fn render(outcome: &RunOutcome, truth: Option<&Decomposition>) -> String {
    let mut s = String::new();
    let m = &outcome.matrix;
    let count = |status: FinalStatus| {
        outcome
            .final_status
            .iter()
            .filter(|f| **f == status)
            .count()
    };
    let used: Vec<_> = outcome
        .baselines
        .iter()
        .zip(&outcome.final_status)
        .filter(|(_, f)| **f == FinalStatus::Used)
        .map(|(b, _)| b)
        .collect();
    let names = ["X", "Y", "Z"];
    // Why spots were uncovered, as baselines.csv's `reason` names it.
    let mut reasons: Vec<(&str, usize)> = Vec::new();
    for b in &outcome.baselines {
        if let Some(reason) = b
            .uncovered_reason
            .filter(|_| b.status == BaselineStatus::Uncovered)
        {
            match reasons.iter_mut().find(|(r, _)| *r == reason.as_str()) {
                Some((_, n)) => *n += 1,
                None => reasons.push((reason.as_str(), 1)),
            }
        }
    }
    let reasons = if reasons.is_empty() {
        String::new()
    } else {
        let list: Vec<String> = reasons.iter().map(|(r, n)| format!("{n} {r}")).collect();
        format!(" ({})", list.join(", "))
    };
    let _ = writeln!(
        s,
        "Spots in the final fit: {} used (kept after the robust rule), {} rejected, {} outside its window, {} uncovered{reasons}, {} late",
        used.len(),
        count(FinalStatus::Rejected),
        count(FinalStatus::Outside),
        outcome.report.stats.spots_uncovered,
        outcome.report.stats.spots_late
    );
    for (label, pick) in [("before (spot - v)", 0usize), ("after (spot - M.v)", 1)] {
        let _ = write!(s, "Baseline range {label:<19}:");
        for c in 0..3 {
            let r = range(
                used.iter()
                    .map(|b| if pick == 0 { b.before[c] } else { b.after[c] }),
            );
            let _ = write!(s, "  {} {r:9.3} nT", names[c]);
        }
        s.push('\n');
    }
    let refusal = m
        .refusal
        .as_ref()
        .map_or(String::new(), |r| format!(" (full model refused: {r})"));
    // An offsets-only matrix does not fit its coefficients (their `std_error_matrix` is 0);
    // the ones it keeps have the standard errors its covariance carries.
    let kept = m.model == Model::OffsetsOnly;
    let _ = writeln!(
        s,
        "Matrix seq {}, model {}{refusal}; x = M.v + offset, 1-sigma standard errors{}:",
        m.seq,
        m.model.as_str(),
        if kept {
            " (coefficients kept from the full matrix in use, with its standard errors)"
        } else {
            ""
        }
    );
    for i in 0..3 {
        let _ = write!(s, "  {}:", names[i]);
        for j in 0..3 {
            let se = if kept {
                m.covariance[i][j][j].sqrt()
            } else {
                m.std_error_matrix[i][j]
            };
            let _ = write!(s, " {:10.6} +- {:8.6}", m.matrix[i][j], se);
        }
        let _ = writeln!(
            s,
            "   offset {:10.3} +- {:.3} nT",
            m.offset[i], m.std_error_offset[i]
        );
    }
    let _ = writeln!(
        s,
        "Residual RMS (nT): X {:.3} Y {:.3} Z {:.3}; in-window field uncertainty (nT, 1 sigma at the window's own variometer values, the scatter guard): X {:.3} Y {:.3} Z {:.3}; condition number {:.1}",
        m.residual_rms[0], m.residual_rms[1], m.residual_rms[2], m.field_uncertainty[0], m.field_uncertainty[1], m.field_uncertainty[2],
        m.condition_number.iter().copied().fold(0.0, f64::max)
    );
    for term in &m.temperature_terms {
        let _ = write!(
            s,
            "Temperature coefficient ({} temperature, T_ref {:.2} degC), 1-sigma standard errors:",
            term.temperature.name(),
            term.reference_c
        );
        for c in 0..3 {
            let _ = write!(
                s,
                "  {} {:.3} +- {:.3} nT/degC",
                names[c], term.coefficient_nt_per_c[c], term.std_error_nt_per_c[c]
            );
        }
        let over: Vec<&str> = (0..3)
            .filter(|c| term.coefficient_nt_per_c[*c].abs() > TEMPERATURE_BOUND_NT_PER_C)
            .map(|c| names[c])
            .collect();
        if over.is_empty() {
            let _ = writeln!(
                s,
                " (plausible: |k| <= {TEMPERATURE_BOUND_NT_PER_C} nT/degC; INTERMAGNET asks {INTERMAGNET_TEMPERATURE_NT_PER_C})"
            );
        } else {
            let _ = writeln!(
                s,
                " — {} beyond {TEMPERATURE_BOUND_NT_PER_C} nT/degC: check the sensor's thermal installation (INTERMAGNET asks {INTERMAGNET_TEMPERATURE_NT_PER_C} nT/degC)",
                over.join(", ")
            );
        }
    }
    let over = m.worst_excursion_uncertainty() > outcome.excursion_limit_nt;
    let _ = writeln!(
        s,
        "Excursion uncertainty (nT, 1 sigma of the corrected field {:.0} nT from the window's mean variometer value, worst of U, V, W): X {:.3} Y {:.3} Z {:.3}{}",
        m.excursion_nt,
        m.excursion_uncertainty[0],
        m.excursion_uncertainty[1],
        m.excursion_uncertainty[2],
        if over {
            format!(
                " — over the {} nT limit: the field at the spots varied too little to determine this matrix well",
                outcome.excursion_limit_nt
            )
        } else {
            String::new()
        }
    );
    let d = &m.decomposition;
    let _ = writeln!(
        s,
        "Decomposition (A = Rz(gamma).Ry(beta).Rx(alpha).U.diag(scale)){}:",
        if truth.is_some() {
            ", fitted vs simulated truth"
        } else {
            ""
        }
    );
    let se = std_errors(&m.matrix, &m.covariance);
    // fitted ± its standard error (and the truth with its distance in SEs).
    let pair = |fitted: f64, se: f64, truth: Option<f64>, digits: usize| match truth {
        Some(t) => format!(
            "{fitted:.digits$} +- {se:.digits$} (truth {t:.digits$}, {:+.1} SE)",
            (fitted - t) / se
        ),
        None => format!("{fitted:.digits$} +- {se:.digits$}"),
    };
    for c in 0..3 {
        let _ = writeln!(
            s,
            "  scale {}: {}",
            ["U", "V", "W"][c],
            pair(d.scale[c], se.scale[c], truth.map(|t| t.scale[c]), 5)
        );
    }
    let _ = writeln!(
        s,
        "  alpha {} deg, beta {} deg, gamma {} deg",
        pair(d.alpha_deg, se.alpha_deg, truth.map(|t| t.alpha_deg), 3),
        pair(d.beta_deg, se.beta_deg, truth.map(|t| t.beta_deg), 3),
        pair(d.gamma_deg, se.gamma_deg, truth.map(|t| t.gamma_deg), 3)
    );
    let _ = writeln!(
        s,
        "  non-orthogonality {} / {} / {} deg{}",
        pair(
            d.non_orthogonality_deg[0],
            se.non_orthogonality_deg[0],
            truth.map(|t| t.non_orthogonality_deg[0]),
            3
        ),
        pair(
            d.non_orthogonality_deg[1],
            se.non_orthogonality_deg[1],
            truth.map(|t| t.non_orthogonality_deg[1]),
            3
        ),
        pair(
            d.non_orthogonality_deg[2],
            se.non_orthogonality_deg[2],
            truth.map(|t| t.non_orthogonality_deg[2]),
            3
        ),
        if d.reflection {
            ", reflection (det < 0)"
        } else {
            ""
        }
    );
    if let Some(diag) = &outcome.diagnostic {
        let verdicts = |d: &[geomag_messages::ComponentDetection; 3]| {
            d.iter()
                .zip(names)
                .map(|(c, n)| format!("{n} {}", c.verdict.as_str()))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let _ = writeln!(
            s,
            "Detection before calibration: {}; after (in-sample: the matrix was fitted on these spots, flat by construction): {}",
            verdicts(&diag.before),
            verdicts(&diag.after)
        );
        let _ = writeln!(
            s,
            "Detection on innovations (out-of-sample: each recent spot against the matrix in use before it): {}",
            diag.innovations
                .as_ref()
                .map_or("too few spots yet".to_string(), verdicts)
        );
        // What would settle an undetermined verdict before calibration.
        let settle =
            geomag_calibration::detection::settling_excursion(&diag.before, &m.variometer_range);
        let needed: Vec<String> = settle
            .iter()
            .zip(["U", "V", "W"])
            .zip(&m.variometer_range)
            .filter_map(|((s, axis), [lo, hi])| {
                s.map(|s| format!("{axis} over {s:.0} nT (the spots span {:.0} nT)", hi - lo))
            })
            .collect();
        if !needed.is_empty() {
            let _ = writeln!(
                s,
                "Undetermined at INTERMAGNET's tolerances (0.25 % scale, 2 mrad orientation): spots spanning about {} would settle it",
                needed.join(", ")
            );
        }
    }
    if let Some(r) = &outcome.reference {
        let _ = writeln!(
            s,
            "Corrected - reference over {} samples (nT): RMS X {:.3} Y {:.3} Z {:.3}; max |diff| X {:.3} Y {:.3} Z {:.3}",
            r.samples, r.rms[0], r.rms[1], r.rms[2], r.max[0], r.max[1], r.max[2]
        );
    }
    if outcome.alerts.is_empty() {
        let _ = writeln!(s, "Alerts: none");
    } else {
        let _ = writeln!(s, "Alerts ({}):", outcome.alerts.len());
        for a in &outcome.alerts {
            let _ = writeln!(
                s,
                "  {} {}{}: {}",
                geomag_messages::time::format_iso(a.t_ns),
                a.kind.as_str(),
                if a.cleared { " (cleared)" } else { "" },
                a.text
            );
        }
    }
    if !outcome.events.is_empty() {
        let _ = writeln!(s, "Operator events ({}):", outcome.events.len());
        for e in &outcome.events {
            let _ = writeln!(
                s,
                "  {} {} {}{}",
                geomag_messages::time::format_iso(e.t_ns),
                e.kind,
                geomag_messages::components_name(&e.components),
                if e.note.is_empty() {
                    String::new()
                } else {
                    format!(": {}", e.note)
                }
            );
        }
    }
    if outcome.adopted.pieces.len() > 1 {
        let _ = writeln!(
            s,
            "Adopted baseline in {} pieces, breaking at {}",
            outcome.adopted.pieces.len(),
            outcome
                .adopted
                .pieces
                .iter()
                .filter_map(|p| p.from_ns.map(geomag_messages::time::format_iso))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let _ = writeln!(
        s,
        "Daily quality (observed − adopted baselines; INTERMAGNET ±2.5 nT 1-s, ±5 nT 1-min):"
    );
    for d in &outcome.quality {
        let _ = writeln!(
            s,
            "  {} {} spots: scatter X {:.2} Y {:.2} Z {:.2} nT, max |dev| X {:.2} Y {:.2} Z {:.2} nT: 1-s {}, 1-min {}",
            &geomag_messages::time::format_iso(d.day_ns)[..10],
            d.spots,
            d.scatter_nt[0],
            d.scatter_nt[1],
            d.scatter_nt[2],
            d.max_deviation_nt[0],
            d.max_deviation_nt[1],
            d.max_deviation_nt[2],
            if d.within(geomag_calibration::baseline::ONE_SECOND_LIMIT_NT) { "pass" } else { "fail" },
            if d.within(geomag_calibration::baseline::ONE_MINUTE_LIMIT_NT) { "pass" } else { "fail" }
        );
    }
    if !outcome.uncertainty_daily_max.is_empty() {
        let _ = writeln!(
            s,
            "Per-sample uncertainty of the corrected field (1σ of the calibration, largest of the day; uncertainty/):"
        );
        for (day, sigma) in &outcome.uncertainty_daily_max {
            let _ = writeln!(
                s,
                "  {}: X {:.3} Y {:.3} Z {:.3} nT",
                &geomag_messages::time::format_iso(*day)[..10],
                sigma[0],
                sigma[1],
                sigma[2]
            );
        }
    }
    for path in &outcome.written {
        let _ = writeln!(s, "Wrote {}", path.display());
    }
    s
}
