//! `kind = "identify"`: read the measurements, identify, and write the result folder.

use anyhow::Context as _;
use par4_identify::{
    self as identify, CsvTable, Identification, IdentifyOptions, LmOptions, Measurements as Data,
    PairSelection, ParameterSelection,
};
use serde_json::json;

use crate::exit::CliError;
use crate::job::{IdentifyJob, Measurements, Pairs, ResidualMode};
use crate::output::OutputDir;
use crate::progress::Progress;
use crate::report::{self, IdentifyReport};
use crate::run::{RunOutcome, plan_rows};

/// Reads the measurements of a job.
pub fn read_measurements(spec: &Measurements) -> Result<(Data, Vec<String>), CliError> {
    Ok(match spec {
        Measurements::Csv { file, format } => {
            (identify::read_measurements(file, format)?, Vec::new())
        }
        Measurements::TrackerExport {
            tracker_export,
            export,
            joint_log,
            log,
            unmatched,
        } => {
            let points = identify::read_tracker_export(tracker_export, export)?;
            let joints = identify::read_joint_log(joint_log, log)?;
            let joined = identify::join_by_name_with(
                &points,
                &joints,
                &tracker_export.display().to_string(),
                *unmatched,
            )?;
            (joined.measurements, joined.skipped)
        }
    })
}

/// Runs an identification job into `out`.
pub fn run_identify(job: &IdentifyJob, out: &OutputDir) -> Result<RunOutcome, CliError> {
    let (data, skipped) = read_measurements(&job.measurements)?;
    for name in &skipped {
        tracing::warn!(
            "target `{name}` is in only one of the tracker export and the joint log: skipped"
        );
    }
    super::repeats::warn_repeat_outliers(&data);
    let plan_match = match &job.plan {
        Some(plan) => {
            let rows = plan_rows::read_plan_joints(&plan.file).map_err(CliError::input)?;
            let matched = plan_rows::match_plan(
                &rows,
                &plan.file.display().to_string(),
                &data,
                &job.pairs,
                plan.tolerance_deg,
            )
            .map_err(CliError::input)?;
            matched.warn();
            Some(matched)
        }
        None => None,
    };
    let pairs = match (&plan_match, &job.pairs) {
        (Some(matched), _) => matched.pairs.clone(),
        (None, Pairs::Consecutive) => PairSelection::Consecutive.pairs(data.len())?,
        (None, Pairs::All) => PairSelection::All.pairs(data.len())?,
        (None, Pairs::File(path)) => identify::read_pairs(path, &data)?,
    };
    let names = job.parameter_names();
    let selection = ParameterSelection::from_names(&names)?;
    let options = IdentifyOptions {
        selection,
        solver: LmOptions {
            ftol: job.solver.ftol,
            xtol: job.solver.xtol,
            gtol: job.solver.gtol,
            max_iterations: job.solver.max_iterations,
            allow_rank_deficient: job.allow_rank_deficient,
            loss: job.loss,
            ..IdentifyOptions::default().solver
        },
        start: job.start,
        formulation: match job.mode {
            ResidualMode::Distances => identify::Formulation::Distances,
            ResidualMode::Positions => identify::Formulation::Positions,
            ResidualMode::Ikm => identify::Formulation::Ikm,
        },
        outliers: job.outliers,
        ..IdentifyOptions::default()
    };
    let campaign = identify::Campaign::from_measurements(&data)?;
    let validation = match &job.validation {
        Some(spec) => {
            let (validation_data, _) = read_measurements(spec)?;
            Some((
                spec.file_label(),
                identify::Campaign::from_measurements(&validation_data)?,
            ))
        }
        None => None,
    };
    tracing::info!(
        "{} measurements, {} pairs, {} parameters",
        data.len(),
        pairs.len(),
        options.selection.len()
    );
    // With `pairs = "all"` on a large campaign the identification and the figures of every pair
    // take seconds to minutes.
    let spinner = Progress::spinner(format!(
        "identifying {} parameters from {} pairs",
        options.selection.len(),
        pairs.len()
    ));
    let (identified, model_report) =
        identify_model(job, &campaign, &pairs, &options, validation.as_ref())?;
    let identify::Identified {
        identification: result,
        positions: frame,
        inverse,
    } = identified;
    if let Some(inverse) = &inverse {
        for row in &inverse.excluded {
            tracing::warn!(
                "row {}{} left out of the inverse formulation: {}",
                row.index + 1,
                row.id
                    .as_ref()
                    .map_or(String::new(), |id| format!(" ({id})")),
                row.reason
            );
        }
    }
    for row in &result.excluded {
        tracing::warn!(
            "row {}{} left out of the identification with its pairs: {}",
            row.index + 1,
            row.id
                .as_ref()
                .map_or(String::new(), |id| format!(" ({id})")),
            row.reason
        );
    }
    warn_outliers(&result);
    spinner.set_message(format!(
        "writing the results into {}",
        out.final_path().display()
    ));
    let converged = result.report.termination.converged();
    let header = format!(
        "identified by par4 from {} ({} measurements, {} pairs, {} parameters, mode {:?})\ntermination: {}",
        job.measurements.file_label(),
        data.len(),
        pairs.len(),
        options.selection.len(),
        job.mode,
        result.report.termination.describe()
    );
    let params = result.geometry.to_toml_string(&header);
    // A run that did not converge must not leave a params.toml that looks usable.
    let params_name = if converged {
        "params.toml"
    } else {
        "params.not-converged.toml"
    };
    out.write(params_name, params)?;
    out.write("residuals.csv", residuals_csv(&result, &data, &pairs))?;
    let mut summary = summary_json(&result, &data, frame.as_ref(), inverse.as_ref(), job);
    summary["model"] = json!(model_report.chosen.name());
    summary["model_selection"] = report::model_selection_json(&model_report);
    summary["validation"] = report::validation_json(&model_report);
    if let Some(matched) = &plan_match {
        summary["plan"] = matched.summary_json();
        summary["plan_rows_missing"] = matched.summary_json()["plan_rows_missing"].clone();
    }
    out.write(
        "summary.json",
        serde_json::to_string_pretty(&summary).context("summary.json")? + "\n",
    )?;
    let figures = report::identify_figures(&result);
    for (name, svg) in &figures {
        out.write(name, svg)?;
    }
    let report = IdentifyReport {
        result: &result,
        data: &data,
        frame: frame.as_ref(),
        inverse: inverse.as_ref(),
        job,
        params_name,
        figures: &figures,
        model: &model_report,
        plan: plan_match.as_ref().map(plan_rows::PlanMatch::markdown),
    };
    out.write("report.md", report.markdown())?;
    out.write("report.html", report.html())?;
    drop(spinner);
    if !crate::progress::quiet() {
        eprintln!(
            "{}: {} after {} iterations; distance errors rms {:.4} -> {:.4} mm, max {:.4} -> {:.4} mm",
            out.final_path().display(),
            result.report.termination.describe(),
            result.report.iterations,
            result.before.rms_mm,
            result.after.rms_mm,
            result.before.max_mm,
            result.after.max_mm
        );
    }
    Ok(if converged {
        RunOutcome::Success
    } else {
        RunOutcome::NumericalFailure(format!(
            "{} did not converge after {} iterations ({}); results written with {params_name}",
            match job.mode {
                ResidualMode::Distances => "the distance solve",
                ResidualMode::Positions => "the position solve",
                ResidualMode::Ikm => "the solve of the inverse formulation",
            },
            result.report.iterations,
            result.report.termination.describe()
        ))
    })
}

/// Warnings listed one per line up to this many; the rest are counted.
const MAX_WARNED_OUTLIERS: usize = 10;

/// One warning line per shot that failed the outlier test (the first ten, then a count).
fn warn_outliers(result: &Identification) {
    for outlier in result.outliers.iter().take(MAX_WARNED_OUTLIERS) {
        let what = match outlier.action {
            identify::OutlierAction::Excluded => "left out of the fit with its pairs",
            identify::OutlierAction::Reported => "kept in the fit (outliers = \"report\")",
        };
        tracing::warn!(
            "row {}{}: bad shot, its measured point is {:.3} mm from the identified model's (statistic {:.1}, threshold {}); {what}",
            outlier.index + 1,
            outlier
                .id
                .as_ref()
                .map_or(String::new(), |id| format!(" ({id})")),
            outlier.offset_mm,
            outlier.statistic,
            result.shot_test.as_ref().map_or(f64::NAN, |t| t.threshold)
        );
    }
    if result.outliers.len() > MAX_WARNED_OUTLIERS {
        tracing::warn!(
            "and {} more bad shots (summary.json lists them all)",
            result.outliers.len() - MAX_WARNED_OUTLIERS
        );
    }
}

/// Per row, why it is not in the fit: a bad shot, or a row left out for a numerical reason.
fn row_status(result: &Identification, rows: usize) -> Vec<Option<String>> {
    let mut status = vec![None; rows];
    for row in &result.excluded {
        if let Some(slot) = status.get_mut(row.index) {
            *slot = Some(format!("row {} not assembled", row.index + 1));
        }
    }
    for outlier in &result.outliers {
        if outlier.action == identify::OutlierAction::Excluded
            && let Some(slot) = status.get_mut(outlier.index)
        {
            *slot = Some(format!("row {} excluded as a bad shot", outlier.index + 1));
        }
    }
    status
}

/// The identification of the model the job asks for (`model`), the model-selection table
/// with `model = "auto"`, and the validation distances when the job has `validation`.
fn identify_model(
    job: &IdentifyJob,
    campaign: &identify::Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    validation: Option<&(String, identify::Campaign)>,
) -> Result<(identify::Identified, report::ModelReport), CliError> {
    let extended = ParameterSelection::from_names(&job.extended_parameter_names())?;
    let (identified, chosen, selection) = match job.model {
        identify::ModelChoice::Paper => (
            identify::identify(&job.nominal, campaign, pairs, options)?,
            identify::ModelKind::Paper,
            None,
        ),
        identify::ModelChoice::Extended => {
            let extended_options = IdentifyOptions {
                selection: extended,
                ..options.clone()
            };
            (
                identify::identify(&job.nominal, campaign, pairs, &extended_options)?,
                identify::ModelKind::Extended,
                None,
            )
        }
        identify::ModelChoice::Auto => {
            let selection_options = identify::ModelSelectionOptions {
                extended,
                folds: job.folds,
                noise_mm: job.noise_mm,
                ..identify::ModelSelectionOptions::default()
            };
            let selection = identify::select_model(
                &job.nominal,
                campaign,
                pairs,
                options,
                &selection_options,
                validation.map(|(_, c)| c),
            )?;
            tracing::info!("model {}: {}", selection.chosen.name(), selection.reason);
            (
                selection.chosen_candidate().identified.clone(),
                selection.chosen,
                Some(selection),
            )
        }
    };
    let validation = validation.map(|(label, v)| report::Validation {
        label: label.clone(),
        points: v.len(),
        before: identify::predict_distances(&job.nominal, v),
        after: identify::predict_distances_from(
            &job.nominal,
            &identified.identification.geometry,
            v,
        ),
    });
    Ok((
        identified,
        report::ModelReport {
            chosen,
            selection,
            validation,
        },
    ))
}

/// Above this many pairs `residuals.csv` summarises per point: all pairs of 2000 points would
/// make 2 million rows, a 220 MB file that takes longer to write than the identification.
const MAX_RESIDUAL_ROWS: usize = 100_000;

/// The residuals of every fitted pair, then the pairs left out with the row that left them
/// out (`status`): a bad shot, or a row no geometry could assemble.
fn residuals_csv(result: &Identification, data: &Data, pairs: &[(usize, usize)]) -> String {
    let status = row_status(result, data.len());
    if result.pairs.len() > MAX_RESIDUAL_ROWS {
        return point_residuals_csv(result, &status);
    }
    let mut csv = CsvTable::new([
        "pair",
        "a",
        "b",
        "measured_mm",
        "model_before_mm",
        "model_after_mm",
        "error_before_mm",
        "error_after_mm",
        "status",
    ]);
    for (k, &(a, b)) in result.pairs.iter().enumerate() {
        let (dr, before, after) = (
            result.measured_distances[k],
            result.model_distances_before[k],
            result.model_distances_after[k],
        );
        csv.row([
            k.into(),
            a.into(),
            b.into(),
            dr.into(),
            before.into(),
            after.into(),
            (before - dr).into(),
            (after - dr).into(),
            "fitted".into(),
        ]);
    }
    let points = data.points();
    for (k, &(a, b)) in pairs.iter().enumerate() {
        let Some(why) = status
            .get(a)
            .and_then(Option::as_ref)
            .or_else(|| status.get(b).and_then(Option::as_ref))
        else {
            continue;
        };
        let (pa, pb) = (points[a], points[b]);
        let dr =
            ((pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2) + (pa[2] - pb[2]).powi(2)).sqrt();
        let why = format!("left out: {why}");
        csv.row([
            k.into(),
            a.into(),
            b.into(),
            dr.into(),
            f64::NAN.into(),
            f64::NAN.into(),
            f64::NAN.into(),
            f64::NAN.into(),
            why.as_str().into(),
        ]);
    }
    csv.finish()
}

/// Per point, the distance errors of the pairs it takes part in: which points fit badly is
/// what a reader of a per-pair file of a large campaign would look for.
fn point_residuals_csv(result: &Identification, status: &[Option<String>]) -> String {
    let points = result.poses.len();
    let mut count = vec![0usize; points];
    let mut before = vec![0.0_f64; points];
    let mut after = vec![0.0_f64; points];
    let mut worst = vec![0.0_f64; points];
    for (k, &(a, b)) in result.pairs.iter().enumerate() {
        let dr = result.measured_distances[k];
        let (e0, e1) = (
            result.model_distances_before[k] - dr,
            result.model_distances_after[k] - dr,
        );
        for i in [a, b] {
            count[i] += 1;
            before[i] += e0 * e0;
            after[i] += e1 * e1;
            worst[i] = worst[i].max(e1.abs());
        }
    }
    let mut csv = CsvTable::new([
        "point",
        "pairs",
        "rms_error_before_mm",
        "rms_error_after_mm",
        "max_abs_error_after_mm",
        "status",
    ]);
    for i in 0..points {
        let c = count[i].max(1) as f64;
        csv.row([
            i.into(),
            count[i].into(),
            (before[i] / c).sqrt().into(),
            (after[i] / c).sqrt().into(),
            worst[i].into(),
            status[i].as_deref().unwrap_or("fitted").into(),
        ]);
    }
    csv.finish()
}

/// One row of the estimates table: (name, nominal, identified, delta, std, unit), in file units.
pub fn estimates(result: &Identification) -> Vec<(&'static str, f64, f64, f64, f64, &'static str)> {
    let (nominal, identified) = (
        result.nominal.to_extended_vector(),
        result.geometry.to_extended_vector(),
    );
    result
        .selection
        .indices()
        .iter()
        .zip(result.selection.names())
        .enumerate()
        .map(|(k, (&i, name))| {
            let kind = par4_model::parameter_kind(i);
            let f = |v: f64| kind.to_file_units(v);
            (
                name,
                f(nominal[i]),
                f(identified[i]),
                f(identified[i] - nominal[i]),
                f(result.uncertainty.std.get(k).copied().unwrap_or(f64::NAN)),
                kind.file_unit(),
            )
        })
        .collect()
}

fn finite_or_null(v: f64) -> serde_json::Value {
    if v.is_finite() {
        json!(v)
    } else {
        serde_json::Value::Null
    }
}

fn summary_json(
    result: &Identification,
    data: &Data,
    frame: Option<&identify::PositionDetails>,
    inverse: Option<&identify::InverseIdentification>,
    job: &IdentifyJob,
) -> serde_json::Value {
    let names: Vec<String> = result
        .selection
        .names()
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    let spectrum = |i: &identify::Identifiability| {
        json!({
            "rank": i.rank,
            "condition_number": finite_or_null(i.condition_number),
            "singular_values": i.singular_values.iter().map(|&v| finite_or_null(v)).collect::<Vec<_>>(),
            "null_space": i.null_space.iter().map(|c| json!({"combination": c.expression, "meaning": c.meaning})).collect::<Vec<_>>(),
        })
    };
    let mut summary = json!({
        "kind": "identify",
        "mode": format!("{:?}", job.mode).to_lowercase(),
        "points": data.len(),
        "distances": result.pairs.len(),
        "distances_dropped": result.dropped_pairs,
        "rows_left_out": result.excluded.iter().map(|e| json!({"row": e.index + 1, "id": e.id, "reason": e.reason})).collect::<Vec<_>>(),
        "parameters": result.selection.len(),
        "parameter_names": names,
        "termination": result.report.termination.describe(),
        "converged": result.report.termination.converged(),
        "iterations": result.report.iterations,
        "residual_evaluations": result.report.residual_evaluations,
        "rejected_steps": result.report.rejected_steps,
        "failed_evaluations": result.report.failed_evaluations,
        "cost_history": result.report.cost_history,
        "sum_of_squares_mm2": result.sum_of_squares(),
        "before": {"rms_mm": result.before.rms_mm, "max_mm": result.before.max_mm},
        "after": {"rms_mm": result.after.rms_mm, "max_mm": result.after.max_mm},
        "identifiability": spectrum(&result.identifiability_after),
        "identifiability_at_nominal": spectrum(&result.identifiability_before),
        "sigma_mm": result.uncertainty.sigma,
        "point_noise_mm": result.uncertainty.point_noise_mm,
        "degrees_of_freedom": result.uncertainty.degrees_of_freedom,
        "estimates": estimates(result).iter().map(|(name, nominal, identified, delta, std, unit)| json!({
            "name": name, "nominal": nominal, "identified": identified, "delta": delta,
            "std": finite_or_null(*std), "unit": unit,
        })).collect::<Vec<_>>(),
        "strong_correlations": result.uncertainty.strong_correlations.iter().map(|&(i, j, rho)| json!({
            "a": result.selection.names().get(i).copied().unwrap_or("frame"),
            "b": result.selection.names().get(j).copied().unwrap_or("frame"),
            "rho": rho,
        })).collect::<Vec<_>>(),
        "restart": result.restart.as_ref().map(|r| json!({
            "reason": r.reason, "kept": r.kept_restart, "first_sum_of_squares_mm2": finite_or_null(r.first_sum_of_squares),
        })),
        "outliers": result.outliers.iter().map(|o| json!({
            "row": o.index + 1,
            "id": o.id,
            "statistic": finite_or_null(o.statistic),
            "offset_mm": finite_or_null(o.offset_mm),
            "action": match o.action {
                identify::OutlierAction::Excluded => "excluded",
                identify::OutlierAction::Reported => "reported",
            },
        })).collect::<Vec<_>>(),
        "outlier_test": json!({
            "handling": match job.outliers.handling {
                identify::OutlierHandling::Exclude => "exclude",
                identify::OutlierHandling::Report => "report",
                identify::OutlierHandling::Keep => "keep",
            },
            "threshold": job.outliers.threshold,
            "max_fraction": job.outliers.max_fraction,
            "scale_mm": result.shot_test.as_ref().map(|t| finite_or_null(t.scale_mm)),
        }),
        "loss": json!({
            "kind": job.loss.name(),
            "scale_mm": job.loss.scale(),
            "cost": if job.loss.is_squared() { "sum of squares" } else { "sum of rho(|r|^2) over the residual blocks" },
            "uncertainty_weights": if job.loss.is_squared() { "none (unweighted)" } else { "IRLS weights rho'(|r|^2) at the solution" },
        }),
        "repeated_targets": data.repeated_targets(),
        "max_shot_spread_mm": data.max_spread_mm(),
        "repeat_outliers": super::repeats::repeat_outliers_json(data),
        "repeat_scale_mm": data.repeat_scale_mm,
    });
    if let Some(f) = frame {
        let (phi, gamma, psi) = f.frame.euler_zyx();
        let t = f.frame.translation;
        summary["frame"] = json!({
            "phi_deg": phi.to_degrees(), "gamma_deg": gamma.to_degrees(), "psi_deg": psi.to_degrees(),
            "origin_mm": [t.x, t.y, t.z],
        });
        summary["positions_before"] = json!({"rms_mm": f.positions_before.rms_mm, "max_mm": f.positions_before.max_mm, "mean_mm": f.positions_before.mean_mm});
        summary["positions_after"] = json!({"rms_mm": f.positions_after.rms_mm, "max_mm": f.positions_after.max_mm, "mean_mm": f.positions_after.mean_mm});
    }
    if let Some(stage) = &result.inverse_stage {
        summary["inverse_stage"] = json!({
            "termination": stage.termination.describe(),
            "iterations": stage.iterations,
            "joint_residuals_before": {"rms_mm": stage.before.rms_mm, "max_mm": stage.before.max_mm},
            "joint_residuals_after": {"rms_mm": stage.after.rms_mm, "max_mm": stage.after.max_mm},
            "excluded_rows": stage.excluded.iter().map(|e| json!({"row": e.index + 1, "id": e.id, "reason": e.reason})).collect::<Vec<_>>(),
            "not_used": stage.not_used,
        });
    }
    if let Some(r) = inverse {
        let (phi, gamma, psi) = r.frame.euler_zyx();
        let t = r.frame.translation;
        summary["tracker_to_robot"] = json!({
            "phi_deg": phi.to_degrees(), "gamma_deg": gamma.to_degrees(), "psi_deg": psi.to_degrees(),
            "origin_mm": [t.x, t.y, t.z],
        });
        summary["joint_residuals_before"] =
            json!({"rms_mm": r.before.rms_mm, "max_mm": r.before.max_mm});
        summary["joint_residuals_after"] =
            json!({"rms_mm": r.after.rms_mm, "max_mm": r.after.max_mm});
        summary["reseated_thetas"] = json!(r.reseated_thetas);
        summary["excluded_rows"] = json!(
            r.excluded
                .iter()
                .map(|e| json!({"row": e.index + 1, "id": e.id, "reason": e.reason}))
                .collect::<Vec<_>>()
        );
    }
    summary
}
