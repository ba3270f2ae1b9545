//! `kind = "plan"`: the planned poses (`poses.csv`, `joints.csv`, in the order to measure
//! them), `summary.json` with the predicted standard deviations, the criterion and the
//! efficiency against random poses, and `report.md` / `report.html` with the figures and the
//! optional Monte Carlo check.

use std::fmt::Write as _;

use anyhow::Context as _;
use par4_identify::{CsvTable, CsvValue};
use par4_model::{ParameterKind, parameter_kind};
use par4_sim::plan::{AccuracyMap, Plan, PlanVerification, accuracy_map_over, plan, verify_plan};
use par4_sim::{PairMode, SimError};
use serde_json::json;

use crate::exit::CliError;
use crate::job::PlanJob;
use crate::output::OutputDir;
use crate::report::{accuracy_map as accuracy_figure, poses_view, render_html, std_against_random};
use crate::run::RunOutcome;

/// Grid points per side of the accuracy map.
pub const MAP_STEPS: usize = 41;

/// A failure of the planner: settings and files that leave no plan are input errors.
fn plan_error(e: SimError) -> CliError {
    match e {
        SimError::InvalidSetting { .. }
        | SimError::TooFewDistances { .. }
        | SimError::PoseSampling { .. }
        | SimError::ExistingRow { .. } => CliError::input(anyhow::Error::new(e)),
        other => CliError::numerical(anyhow::Error::new(other)),
    }
}

/// A value in file units: mm for lengths, deg for angles.
fn in_file_units(index: usize, value: f64) -> (f64, &'static str) {
    match parameter_kind(index) {
        ParameterKind::Length => (value, "mm"),
        ParameterKind::Angle => (value.to_degrees(), "deg"),
    }
}

/// Runs a plan job into `out`.
pub fn run_plan(job: &PlanJob, out: &OutputDir) -> Result<RunOutcome, CliError> {
    let config = &job.config;
    let planned = plan(config).map_err(plan_error)?;
    let verification = if job.verify > 0 {
        Some(
            verify_plan(config, &planned, job.verify, config.seed.wrapping_add(1))
                .map_err(plan_error)?,
        )
    } else {
        None
    };
    let mut poses = CsvTable::new(["x_mm", "y_mm", "z_mm", "theta_deg"]);
    let mut joints = CsvTable::new(["q0", "q1", "q2", "q3"]);
    for (p, q) in planned.poses.iter().zip(&planned.joints) {
        poses.numbers([p.x, p.y, p.z, p.theta.to_degrees()]);
        joints.row(q.0.map(|v| CsvValue::Number(v.to_degrees())));
    }
    out.write("poses.csv", poses.finish())?;
    out.write("joints.csv", joints.finish())?;
    let map = accuracy_map_over(
        &config.nominal,
        &config.selection,
        &planned.covariance,
        &config.limits,
        &planned.poses,
        MAP_STEPS,
    );
    out.write(
        "summary.json",
        serde_json::to_string_pretty(&summary(job, &planned, verification.as_ref(), &map))
            .context("summary.json")?
            + "\n",
    )?;
    let figures = figures(job, &planned, &map);
    for (name, svg) in &figures {
        out.write(name, svg)?;
    }
    let sections = sections(job, &planned, verification.as_ref(), &map);
    let mut md = String::from("# par4 campaign plan\n\n");
    for (heading, body) in &sections {
        let _ = writeln!(md, "## {heading}\n\n{body}");
    }
    out.write("report.md", md)?;
    out.write(
        "report.html",
        render_html("par4 campaign plan", &sections, &figures),
    )?;
    if !crate::progress::quiet() {
        eprintln!(
            "planned {} poses: efficiency against random poses {:.2}, criterion {} = {:.4e}",
            planned.poses.len(),
            planned.efficiency_vs_random,
            config.criterion.name(),
            planned.criterion_value
        );
    }
    Ok(RunOutcome::Success)
}

fn summary(
    job: &PlanJob,
    planned: &Plan,
    verification: Option<&PlanVerification>,
    map: &AccuracyMap,
) -> serde_json::Value {
    let config = &job.config;
    let finite = |v: f64| if v.is_finite() { json!(v) } else { json!(null) };
    let predicted: Vec<_> = config
        .selection
        .indices()
        .iter()
        .enumerate()
        .map(|(j, &i)| {
            let (std, unit) = in_file_units(i, planned.predicted_std[j]);
            let (random, _) = in_file_units(i, planned.random_predicted_std[j]);
            let mut entry = json!({
                "name": par4_model::PARAMETER_NAMES[i],
                "std": finite(std),
                "random_std": finite(random),
                "unit": unit,
            });
            if let Some(v) = verification {
                entry["achieved_std"] = finite(in_file_units(i, v.achieved_std[j]).0);
            }
            entry
        })
        .collect();
    let (map_max, map_median) = map.max_and_median();
    json!({
        "nominal": job.nominal_path.as_ref().map(|p| p.display().to_string()),
        "existing": job.existing_path.as_ref().map(|p| p.display().to_string()),
        "points": planned.poses.len(),
        "existing_points": config.existing.len(),
        "pairs": match config.pairs { PairMode::All => "all", PairMode::Consecutive => "consecutive" },
        "criterion": config.criterion.name(),
        "criterion_value": finite(planned.criterion_value),
        "efficiency_vs_random": finite(planned.efficiency_vs_random),
        "random_designs": config.random_designs,
        "tracker_sigma_mm": config.tracker_sigma_mm,
        "candidates": planned.candidate_count,
        "candidate_attempts": planned.candidate_attempts,
        "seed": config.seed,
        "prior": {
            "length_mm": config.prior.length_mm,
            "angle_deg": config.prior.angle_deg,
            "h_mm": config.prior.h_mm,
            "samples": config.prior.samples,
        },
        "predicted_std": predicted,
        "accuracy_map": {
            "z_mm": map.z_mm,
            "max_mm": finite(map_max),
            "median_mm": finite(map_median),
        },
        "verify": verification.map(|v| {
            let (mm, deg) = v.median_worst();
            json!({
                "runs": v.runs,
                "failed": v.failed,
                "lost_poses": v.lost_poses,
                "lost_pairs": v.lost_pairs,
                "median_worst_length_error_mm": finite(mm),
                "median_worst_angle_error_deg": finite(deg),
            })
        }),
    })
}

fn figures(job: &PlanJob, planned: &Plan, map: &AccuracyMap) -> Vec<(String, String)> {
    let config = &job.config;
    let points: Vec<[f64; 4]> = planned
        .poses
        .iter()
        .map(|p| [p.x, p.y, p.z, p.theta.to_degrees()])
        .collect();
    let mut figures = vec![
        (
            "poses_top.svg".to_owned(),
            poses_view(
                &points,
                (0, 1),
                ("x (mm)", "y (mm)"),
                "planned poses, top view",
            ),
        ),
        (
            "poses_side.svg".to_owned(),
            poses_view(
                &points,
                (0, 2),
                ("x (mm)", "z (mm)"),
                "planned poses, side view",
            ),
        ),
    ];
    for (kind, file, unit) in [
        (ParameterKind::Length, "predicted_std_lengths.svg", "mm"),
        (ParameterKind::Angle, "predicted_std_angles.svg", "deg"),
    ] {
        let (mut names, mut plan_std, mut random_std) = (Vec::new(), Vec::new(), Vec::new());
        for (j, &i) in config.selection.indices().iter().enumerate() {
            if parameter_kind(i) == kind {
                names.push(par4_model::PARAMETER_NAMES[i].to_owned());
                plan_std.push(in_file_units(i, planned.predicted_std[j]).0);
                random_std.push(in_file_units(i, planned.random_predicted_std[j]).0);
            }
        }
        if !names.is_empty() {
            figures.push((
                file.to_owned(),
                std_against_random(&names, &plan_std, &random_std, unit),
            ));
        }
    }
    figures.push((
        "accuracy_map.svg".to_owned(),
        accuracy_figure(
            &map.xs,
            &map.ys,
            &map.values,
            &format!(
                "predicted std of the plate point after calibration, z = {:.0} mm",
                map.z_mm
            ),
        ),
    ));
    figures
}

fn sections(
    job: &PlanJob,
    planned: &Plan,
    verification: Option<&PlanVerification>,
    map: &AccuracyMap,
) -> Vec<(String, String)> {
    let config = &job.config;
    let mut sections = Vec::new();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "- {} poses to measure, in the order of `poses.csv` and `joints.csv`{}",
        planned.poses.len(),
        match config.pairs {
            PairMode::All => ", every pair of points a distance (`pairs = \"all\"`)".to_owned(),
            PairMode::Consecutive =>
                ", rows 2k and 2k+1 paired (`pairs = \"consecutive\"`)".to_owned(),
        }
    );
    if !config.existing.is_empty() {
        let _ = writeln!(
            s,
            "- added to the {} rows of the existing campaign (they come first in the identification)",
            config.existing.len()
        );
    }
    let _ = writeln!(
        s,
        "- criterion {}: {:.6e}; efficiency against random reachable poses of the same N, (det Cov_random / det Cov_plan)^(1/n), median over {} random designs: {:.3}",
        config.criterion.name(),
        planned.criterion_value,
        config.random_designs,
        planned.efficiency_vs_random
    );
    let _ = writeln!(
        s,
        "- {} candidates (from {} drawn poses), each usable for the nominal and for {} geometries sampled from the prior (+-{} mm, +-{} deg, h +-{} mm)",
        planned.candidate_count,
        planned.candidate_attempts,
        config.prior.samples,
        config.prior.length_mm,
        config.prior.angle_deg,
        config.prior.h_mm
    );
    let _ = writeln!(
        s,
        "- tracker noise {} mm per coordinate; standard deviations from the sandwich covariance of the distance estimate (docs/identification.md)",
        config.tracker_sigma_mm
    );
    sections.push(("Plan".to_owned(), s));

    let mut s = String::new();
    let header = if verification.is_some() {
        "| parameter | predicted std | random poses | achieved (Monte Carlo) | unit |\n| --- | ---: | ---: | ---: | --- |"
    } else {
        "| parameter | predicted std | random poses | unit |\n| --- | ---: | ---: | --- |"
    };
    let _ = writeln!(s, "{header}");
    for (j, &i) in config.selection.indices().iter().enumerate() {
        let (std, unit) = in_file_units(i, planned.predicted_std[j]);
        let random = in_file_units(i, planned.random_predicted_std[j]).0;
        match verification {
            Some(v) => {
                let achieved = in_file_units(i, v.achieved_std[j]).0;
                let _ = writeln!(
                    s,
                    "| {} | {std:.3e} | {random:.3e} | {achieved:.3e} | {unit} |",
                    par4_model::PARAMETER_NAMES[i]
                );
            }
            None => {
                let _ = writeln!(
                    s,
                    "| {} | {std:.3e} | {random:.3e} | {unit} |",
                    par4_model::PARAMETER_NAMES[i]
                );
            }
        }
    }
    let _ = writeln!(
        s,
        "\n![Predicted std of the lengths](predicted_std_lengths.svg)\n"
    );
    let _ = writeln!(
        s,
        "![Predicted std of the angles](predicted_std_angles.svg)"
    );
    sections.push(("Predicted uncertainty".to_owned(), s));

    if let Some(v) = verification {
        let (mm, deg) = v.median_worst();
        let (mm95, deg95) = v.p95_worst();
        let s = format!(
            "{} simulated true robots drawn from the prior, driven by the planned joints, measured by a tracker in a random frame with the planned noise, identified from the nominal ({} failed, not counted). {} poses were lost (a true robot could not reach them inside the margins), with {} distances. Worst parameter error, median over the runs: {mm:.4} mm, {deg:.5} deg; 95th percentile: {mm95:.4} mm, {deg95:.5} deg. The achieved column above is the root mean square of the errors of each parameter.\n",
            v.runs, v.failed, v.lost_poses, v.lost_pairs
        );
        sections.push(("Monte Carlo check".to_owned(), s));
    }

    let (max, median) = map.max_and_median();
    sections.push((
        "Predicted accuracy".to_owned(),
        format!(
            "The predicted standard deviation of the plate point after calibration, sqrt(tr(S Cov S^T)) with S = dp/dK at the nominal, on the slice z = {:.1} mm (theta 0) through the middle of the planned poses (grey: outside the workspace): median {median:.4} mm, largest {max:.4} mm.\n\n![Predicted accuracy map](accuracy_map.svg)\n",
            map.z_mm
        ),
    ));
    sections.push((
        "Poses".to_owned(),
        "![Top view](poses_top.svg)\n\n![Side view](poses_side.svg)\n".to_owned(),
    ));
    sections
}
