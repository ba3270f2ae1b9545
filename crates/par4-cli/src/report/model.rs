//! The model chosen (`model = "paper" | "extended" | "auto"`), the model-selection table, and
//! the validation on held-out measurements: their summary.json entries and report sections.

use std::fmt::Write as _;

use par4_identify::{ModelKind, ModelSelection, Prediction};
use serde_json::{Value, json};

/// What the identify report says of the model and of the validation data.
pub struct ModelReport {
    /// The model of the result.
    pub chosen: ModelKind,
    /// With `model = "auto"`: every candidate, and why one was chosen.
    pub selection: Option<ModelSelection>,
    /// With `validation`: the distances between the validation shots.
    pub validation: Option<Validation>,
}

/// Distances between held-out shots, before and after calibration (the paper's Table IV).
pub struct Validation {
    /// The file they came from, for the report.
    pub label: String,
    /// Number of shots.
    pub points: usize,
    /// Under the nominal geometry.
    pub before: Prediction,
    /// Under the identified geometry.
    pub after: Prediction,
}

fn finite(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn prediction_json(p: &Prediction) -> Value {
    json!({
        "rms_mm": finite(p.stats.rms_mm),
        "max_mm": finite(p.stats.max_mm),
        "mean_mm": finite(p.stats.mean_mm),
        "distances": p.distances,
        "rows_not_assembled": p.rows_not_assembled,
    })
}

/// The `model_selection` table of summary.json (null unless `model = "auto"`).
pub fn model_selection_json(report: &ModelReport) -> Value {
    let Some(selection) = &report.selection else {
        return Value::Null;
    };
    json!({
        "reason": selection.reason,
        "chosen": selection.chosen.name(),
        "candidates": selection.candidates.iter().map(|c| json!({
            "model": c.model.name(),
            "parameters": c.parameters,
            "parameter_names": c.identified.identification.selection.names(),
            "distances": c.residual_count,
            "sum_of_squares_mm2": finite(c.sum_of_squares),
            "rms_after_mm": finite(c.identified.identification.after.rms_mm),
            "max_after_mm": finite(c.identified.identification.after.max_mm),
            "expected_rms_from_noise_mm": c.expected_rms_mm.map(finite),
            "cross_validated": prediction_json(&c.cross_validation.prediction),
            "folds": c.cross_validation.folds,
            "folds_not_converged": c.cross_validation.folds_not_converged,
            "validation": c.validation.as_ref().map(prediction_json),
            "f_statistic": c.f_statistic.map(finite),
            "p_value": c.p_value.map(finite),
            "wald_statistic": c.wald_statistic.map(finite),
            "wald_p_value": c.wald_p_value.map(finite),
            "converged": c.identified.identification.report.termination.converged(),
            "chosen": c.chosen,
            "failed": false,
            "error": Value::Null,
        })).chain(selection.failed.iter().map(|f| json!({
            "model": f.model.name(),
            "parameters": f.parameters,
            "failed": true,
            "error": f.error.to_string(),
            "chosen": false,
        }))).collect::<Vec<_>>(),
    })
}

/// The `validation` entry of summary.json (null without validation data).
pub fn validation_json(report: &ModelReport) -> Value {
    let Some(v) = &report.validation else {
        return Value::Null;
    };
    json!({
        "file": v.label,
        "points": v.points,
        "before": prediction_json(&v.before),
        "after": prediction_json(&v.after),
    })
}

fn opt(v: Option<f64>, format: impl Fn(f64) -> String) -> String {
    v.filter(|v| v.is_finite()).map_or("-".to_owned(), format)
}

/// The report sections: the model (and its selection table), then the validation.
pub fn sections(report: &ModelReport) -> Vec<(String, String)> {
    let mut sections = Vec::new();
    let mut s = String::new();
    match &report.selection {
        None => {
            let _ = writeln!(
                s,
                "Model: **{}** (as the job asks; `model = \"auto\"` would compare both).",
                report.chosen.name()
            );
        }
        Some(selection) => {
            let _ = writeln!(
                s,
                "Model chosen: **{}**: {}.\n",
                selection.chosen.name(),
                selection.reason
            );
            let _ = writeln!(
                s,
                "| model | parameters | rms after (mm) | expected from noise (mm) | cross-validated rms (mm) | validation rms (mm) | F | p (F) | Wald W | p (Wald) | chosen |\n\
                 | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"
            );
            for c in &selection.candidates {
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.4} | {} | {:.4} | {} | {} | {} | {} | {} | {} |",
                    c.model.name(),
                    c.parameters,
                    c.identified.identification.after.rms_mm,
                    opt(c.expected_rms_mm, |v| format!("{v:.4}")),
                    c.cross_validation.prediction.stats.rms_mm,
                    opt(c.validation.map(|v| v.stats.rms_mm), |v| format!("{v:.4}")),
                    opt(c.f_statistic, |v| format!("{v:.3}")),
                    opt(c.p_value, |v| format!("{v:.3e}")),
                    opt(c.wald_statistic, |v| format!("{v:.3}")),
                    opt(c.wald_p_value, |v| format!("{v:.3e}")),
                    if c.chosen { "yes" } else { "no" }
                );
            }
            for f in &selection.failed {
                let _ = writeln!(
                    s,
                    "| {} | {} | fit failed: {} | | | | | | | | no |",
                    f.model.name(),
                    f.parameters,
                    f.error.to_string().replace('|', "\\|").replace('\n', " ")
                );
            }
            let _ = writeln!(
                s,
                "\nCross-validation: {} folds over the shots (rows dealt two at a time), each \
                 fold's fit predicting every distance between its held-out shots.",
                selection.candidates[0].cross_validation.folds
            );
        }
    }
    sections.push(("Model".to_owned(), s));
    if let Some(v) = &report.validation {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Distances between the {} shots of `{}`, which took no part in the identification \
             (the paper's Table IV):\n",
            v.points, v.label
        );
        let _ = writeln!(
            s,
            "| | distances | rms (mm) | max (mm) | mean (mm) |\n| --- | ---: | ---: | ---: | ---: |"
        );
        for (name, p) in [
            ("before calibration", &v.before),
            ("after calibration", &v.after),
        ] {
            let _ = writeln!(
                s,
                "| {name} | {} | {:.4} | {:.4} | {:+.4} |",
                p.distances, p.stats.rms_mm, p.stats.max_mm, p.stats.mean_mm
            );
        }
        if v.after.rows_not_assembled > 0 || v.before.rows_not_assembled > 0 {
            let _ = writeln!(
                s,
                "\nShots whose joints the geometry cannot assemble are left out: {} before, {} after.",
                v.before.rows_not_assembled, v.after.rows_not_assembled
            );
        }
        sections.push(("Validation on held-out data".to_owned(), s));
    }
    sections
}
