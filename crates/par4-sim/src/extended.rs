//! One simulated campaign judged by the model selection of par4-identify: the paper's model
//! against the extended one (tilted motor axes), with the errors of what each identified.

use std::time::Instant;

use par4_identify::{ModelKind, ModelSelectionOptions, point_noise_std, select_model};
use serde::Serialize;

use crate::measure::{Stream, run_seed, stream_rng};
use crate::simulate::{draw_true_geometry, max_parameter_errors, parameter_errors};
use crate::{MaxRms, SimError, SimulationConfig, simulate_campaign};

/// What one candidate model did on one simulated campaign.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateRecord {
    /// Distance errors on the calibration pairs after the fit (mm).
    pub after_mm: MaxRms,
    /// Cross-validated rms of the held-out distances (mm).
    pub cross_validated_rms_mm: f64,
    /// Held-out rows of the cross-validation that a fold's geometry could not assemble (cold
    /// FKM), summed over the folds: their distances are not predicted.
    pub cross_validation_rows_not_assembled: usize,
    /// Largest |identified - true| over the paper's identified lengths (mm).
    pub max_linear_error_mm: f64,
    /// Largest |identified - true| over the paper's identified angles (deg; tilts excluded).
    pub max_angular_error_deg: f64,
    /// Whether its solve converged.
    pub converged: bool,
}

/// One run of a model-selection study.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelSelectionRun {
    /// Run index.
    pub run: usize,
    /// The true tilts beta_0 (= beta_2) and beta_1 (= beta_3) (deg).
    pub true_tilts_deg: [f64; 2],
    /// The model `auto` chose.
    pub chosen: &'static str,
    /// The paper's model, or None when its fit failed (then it is in `failed`).
    pub paper: Option<CandidateRecord>,
    /// The extended model, or None when its fit failed.
    pub extended: Option<CandidateRecord>,
    /// The candidates whose fit failed: the model (`"paper"` or `"extended"`) and the error.
    pub failed: Vec<(&'static str, String)>,
    /// The F-test p-value of the extended model's reduction of the residual.
    pub p_value: Option<f64>,
    /// The Wald statistic of the added parameters (chi^2(2) under the paper's model), which
    /// decides with the cross-validation.
    pub wald_statistic: Option<f64>,
    /// Its p-value.
    pub wald_p_value: Option<f64>,
    /// Extended model: identified minus true tilts `tilt02`, `tilt13` (deg; NaN when the
    /// extended fit failed).
    pub tilt_errors_deg: [f64; 2],
    /// Their standard deviations propagated from the tracker noise of the points (deg; NaN
    /// when the extended fit failed).
    pub tilt_std_deg: [f64; 2],
    /// Wall time of the whole selection: both fits and their cross-validations (s).
    pub selection_seconds: f64,
}

/// Simulates run `run` of `config` (its true robot drawn with `[truth] tilt_deg`) and runs the
/// model selection on it; `config.identify.selection` is the paper's candidate.
pub fn model_selection_run(
    config: &SimulationConfig,
    options: &ModelSelectionOptions,
    run: usize,
) -> Result<ModelSelectionRun, SimError> {
    config.validate()?;
    let seed = run_seed(config.seed, run);
    let scenario = &config.scenario;
    let truth = draw_true_geometry(
        &scenario.nominal,
        &scenario.true_geometry,
        &mut stream_rng(seed, Stream::TrueGeometry),
    )?;
    let campaign = simulate_campaign(scenario, &truth, seed)?;
    let measured = par4_identify::Campaign::new(campaign.joints.clone(), campaign.measured.clone())
        .map_err(|source| SimError::Identify { run, source })?;
    let started = Instant::now();
    let selection = select_model(
        &scenario.nominal,
        &measured,
        &campaign.pairs,
        &config.identify,
        options,
        None,
    )
    .map_err(|source| SimError::Identify { run, source })?;
    let total_seconds = started.elapsed().as_secs_f64();
    let record = |kind: ModelKind| {
        let c = selection.candidate(kind)?;
        let found = &c.identified.identification;
        let errors: Vec<_> = parameter_errors(found, &truth)
            .into_iter()
            .filter(|e| !e.name.starts_with("tilt"))
            .collect();
        let (max_linear_error_mm, max_angular_error_deg) = max_parameter_errors(&errors);
        let residuals: Vec<f64> = found
            .model_distances_after
            .iter()
            .zip(&found.measured_distances)
            .map(|(a, b)| a - b)
            .filter(|r| r.is_finite())
            .collect();
        Some(CandidateRecord {
            after_mm: MaxRms::of(&residuals),
            cross_validated_rms_mm: c.cross_validation.prediction.stats.rms_mm,
            cross_validation_rows_not_assembled: c.cross_validation.prediction.rows_not_assembled,
            max_linear_error_mm,
            max_angular_error_deg,
            converged: found.report.termination.converged(),
        })
    };
    let paper = record(ModelKind::Paper);
    let extended = record(ModelKind::Extended);
    let extended_candidate = selection.candidate(ModelKind::Extended);
    let mut tilt_errors_deg = [f64::NAN; 2];
    let mut tilt_std_deg = [f64::NAN; 2];
    if let Some(candidate) = extended_candidate {
        let found = &candidate.identified.identification;
        let names = found.selection.names();
        // The std propagated from the tracker noise of the points: right for all pairs too,
        // where the residual-based std of the fit takes the shared points' distances as
        // independent (docs/extended-model.md).
        let std = point_noise_std(found, &measured, scenario.noise.tracker_sigma_mm)
            .map_err(|source| SimError::Identify { run, source })?;
        for (k, name) in ["tilt02", "tilt13"].iter().enumerate() {
            if let Some(column) = names.iter().position(|n| n == name) {
                tilt_errors_deg[k] =
                    (found.geometry.chains[k].tilt - truth.chains[k].tilt).to_degrees();
                tilt_std_deg[k] = std[column].to_degrees();
            }
        }
    }
    let failed = selection
        .failed
        .iter()
        .map(|f| (f.model.name(), f.error.to_string()))
        .collect();
    Ok(ModelSelectionRun {
        run,
        true_tilts_deg: [
            truth.chains[0].tilt.to_degrees(),
            truth.chains[1].tilt.to_degrees(),
        ],
        chosen: selection.chosen.name(),
        paper,
        extended,
        failed,
        p_value: extended_candidate.and_then(|c| c.p_value),
        wald_statistic: extended_candidate.and_then(|c| c.wald_statistic),
        wald_p_value: extended_candidate.and_then(|c| c.wald_p_value),
        tilt_errors_deg,
        tilt_std_deg,
        selection_seconds: total_seconds,
    })
}
