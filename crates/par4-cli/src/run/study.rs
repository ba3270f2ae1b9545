//! `kind = "simulate"` and `kind = "validate"`: Monte Carlo studies of par4-sim, written as
//! summary.json, report.md, report.html and SVG figures.

use std::fmt::Write as _;

use anyhow::Context as _;
use par4_sim::{SimulationSummary, ValidationStudy};

use crate::exit::CliError;
use crate::job::{Study, StudyJob};
use crate::output::OutputDir;
use crate::progress::Progress;
use crate::report::{distance_errors, histogram, render_html};
use crate::run::RunOutcome;

/// Runs a simulate or validate job into `out`.
pub fn run_study(job: &StudyJob, out: &OutputDir) -> Result<RunOutcome, CliError> {
    match &job.study {
        Study::Simulate(config) => {
            let bar = Progress::counter("simulating", config.runs);
            let summary = par4_sim::simulate(config, Some(&|done, total| bar.set(done, total)))
                .map_err(|e| CliError::numerical(anyhow::Error::new(e)))?;
            drop(bar);
            out.write(
                "summary.json",
                serde_json::to_string_pretty(&summary).context("summary.json")? + "\n",
            )?;
            let figures = simulate_figures(&summary);
            for (name, svg) in &figures {
                out.write(name, svg)?;
            }
            let sections = simulate_sections(&summary, job);
            out.write("report.md", markdown("par4 simulation report", &sections))?;
            out.write(
                "report.html",
                render_html("par4 simulation report", &sections, &figures),
            )?;
            if !crate::progress::quiet() {
                eprintln!(
                    "{} runs: median max distance error {:.4} mm before, {:.5} mm after; median max parameter error {:.4} mm, {:.5} deg",
                    summary.completed_runs,
                    summary.distance_error_before_mm.max.median,
                    summary.distance_error_after_mm.max.median,
                    summary.parameter_error.max_linear_mm.median,
                    summary.parameter_error.max_angular_deg.median
                );
                if summary.design != par4_sim::PoseDesign::Sampled.name() {
                    eprintln!(
                        "design {}: p95 max parameter error {:.4} mm, {:.5} deg; {} poses lost, {} failed runs (which lost {} poses)",
                        summary.design,
                        summary.parameter_error.max_linear_mm.p95,
                        summary.parameter_error.max_angular_deg.p95,
                        summary.lost_poses,
                        summary.failed_runs.len(),
                        summary.lost_poses_in_failed_runs
                    );
                }
            }
            Ok(RunOutcome::Success)
        }
        Study::Validate(config) => {
            let bar = Progress::counter("validating", config.runs);
            let study = par4_sim::validate(config, Some(&|done, total| bar.set(done, total)))
                .map_err(|e| CliError::numerical(anyhow::Error::new(e)))?;
            drop(bar);
            out.write(
                "summary.json",
                serde_json::to_string_pretty(&study).context("summary.json")? + "\n",
            )?;
            let figures = validate_figures(&study);
            for (name, svg) in &figures {
                out.write(name, svg)?;
            }
            let sections = validate_sections(&study, job);
            out.write("report.md", markdown("par4 validation report", &sections))?;
            out.write(
                "report.html",
                render_html("par4 validation report", &sections, &figures),
            )?;
            let v = &study.validation;
            if !crate::progress::quiet() {
                eprintln!(
                    "{} runs: rotation drift {:.3} -> {:.3} mm, absolute accuracy mean {:.3} -> {:.3} mm",
                    study.completed_runs,
                    v.rotation_drift_mm.before,
                    v.rotation_drift_mm.after,
                    v.absolute_accuracy_mm.before.mean,
                    v.absolute_accuracy_mm.after.mean
                );
            }
            Ok(RunOutcome::Success)
        }
    }
}

fn markdown(title: &str, sections: &[(String, String)]) -> String {
    let mut md = format!("# {title}\n\n");
    for (heading, body) in sections {
        let _ = writeln!(md, "## {heading}\n\n{body}");
    }
    md
}

fn simulate_figures(summary: &SimulationSummary) -> Vec<(String, String)> {
    let mut figures = Vec::new();
    if let Some(first) = &summary.first_run_pairs {
        figures.push((
            "distance_errors.svg".to_owned(),
            distance_errors(
                &first.before_mm,
                &first.after_mm,
                &format!(
                    "Error on the distance between two measured points (run {})",
                    first.run
                ),
            ),
        ));
    }
    let linear: Vec<f64> = summary
        .per_run
        .iter()
        .map(|r| r.max_linear_error_mm)
        .collect();
    let angular: Vec<f64> = summary
        .per_run
        .iter()
        .map(|r| r.max_angular_error_deg)
        .collect();
    let after: Vec<f64> = summary
        .per_run
        .iter()
        .map(|r| r.distance_error_after_mm.max)
        .collect();
    figures.push((
        "parameter_error_linear.svg".to_owned(),
        histogram(&linear, 25, "Largest length-parameter error per run", "mm"),
    ));
    figures.push((
        "parameter_error_angular.svg".to_owned(),
        histogram(&angular, 25, "Largest angle-parameter error per run", "deg"),
    ));
    figures.push((
        "distance_error_after.svg".to_owned(),
        histogram(
            &after,
            25,
            "Largest distance error after calibration per run",
            "mm",
        ),
    ));
    figures
}

fn scenario_table(
    job: &StudyJob,
    runs: usize,
    seed: u64,
    completed: usize,
    non_converged: &[usize],
    suspect: &[usize],
) -> String {
    let scenario = match &job.study {
        Study::Simulate(c) => &c.scenario,
        Study::Validate(c) => &c.scenario,
    };
    let mut s = String::from("| | |\n| --- | --- |\n");
    let _ = writeln!(s, "| runs | {runs} (seed {seed}), {completed} completed |");
    let _ = writeln!(
        s,
        "| nominal | {} |",
        job.nominal_path
            .as_ref()
            .map_or("the paper's nominal Par4".to_owned(), |p| p
                .display()
                .to_string())
    );
    let truth = match (&scenario.true_geometry, &job.truth_path) {
        (_, Some(p)) => p.display().to_string(),
        (par4_sim::TrueGeometry::Fixed(_), None) => "Table I errors".to_owned(),
        (par4_sim::TrueGeometry::Random(r), None) => {
            format!("random, +-{} mm / +-{} deg", r.length_mm, r.angle_deg)
        }
    };
    let _ = writeln!(s, "| true geometry | {truth} |");
    let poses = match &scenario.design {
        par4_sim::PoseDesign::Sampled => format!("{:?} poses", scenario.plan.sampling.selection),
        design => format!("design {}", design.name()),
    };
    let _ = writeln!(
        s,
        "| points | {} ({:?} pairs, {poses}) |",
        scenario.plan.points, scenario.plan.pairs
    );
    let _ = writeln!(
        s,
        "| tracker noise | Gaussian, sigma {} mm per coordinate |",
        scenario.noise.tracker_sigma_mm
    );
    let _ = writeln!(
        s,
        "| repeatability | uniform, half-width {} mm per coordinate |",
        scenario.noise.repeatability_mm
    );
    let _ = writeln!(
        s,
        "| runs not converged | {} {:?} |",
        non_converged.len(),
        non_converged
    );
    let _ = writeln!(
        s,
        "| runs fitted worse than noise explains | {} {:?} |",
        suspect.len(),
        suspect
    );
    s
}

/// What the design lost on the true robots, and the plan's figures.
fn design_section(summary: &SimulationSummary) -> String {
    let mut s = format!(
        "Design `{}`, made on the nominal and driven on each true robot as it is: {} poses lost \
         over the {} completed runs ({} runs lost some), with {} pairs; {} runs failed and are \
         not in the statistics (they lost {} poses).\n",
        summary.design,
        summary.lost_poses,
        summary.completed_runs,
        summary.runs_with_lost_poses,
        summary.lost_pairs,
        summary.failed_runs.len(),
        summary.lost_poses_in_failed_runs
    );
    if let Some(plan) = &summary.plan {
        let _ = writeln!(
            s,
            "\nThe plan: criterion {} among {} candidates, value {:.6e}, efficiency against \
             random poses {:.3}.",
            plan.criterion, plan.candidates, plan.criterion_value, plan.efficiency_vs_random
        );
    }
    s
}

fn simulate_sections(summary: &SimulationSummary, job: &StudyJob) -> Vec<(String, String)> {
    let mut sections = vec![(
        "Scenario".to_owned(),
        scenario_table(
            job,
            summary.runs,
            summary.seed,
            summary.completed_runs,
            &summary.non_converged_runs,
            &summary.suspect_runs,
        ),
    )];
    if summary.design != par4_sim::PoseDesign::Sampled.name() {
        sections.push(("Design".to_owned(), design_section(summary)));
    }
    let mut s = format!(
        "Median and 95th percentile over runs ({}).\n\n",
        summary.percentile_definition
    );
    s.push_str("| metric | median | p95 |\n| --- | ---: | ---: |\n");
    let rows = [
        (
            "max distance error before (mm)",
            &summary.distance_error_before_mm.max,
        ),
        (
            "rms distance error before (mm)",
            &summary.distance_error_before_mm.rms,
        ),
        (
            "max distance error after (mm)",
            &summary.distance_error_after_mm.max,
        ),
        (
            "rms distance error after (mm)",
            &summary.distance_error_after_mm.rms,
        ),
        (
            "max parameter error, lengths (mm)",
            &summary.parameter_error.max_linear_mm,
        ),
        (
            "max parameter error, angles (deg)",
            &summary.parameter_error.max_angular_deg,
        ),
        (
            "true accuracy after, max (mm)",
            &summary.true_accuracy_after_mm.max,
        ),
        (
            "true accuracy after, rms (mm)",
            &summary.true_accuracy_after_mm.rms,
        ),
    ];
    for (name, q) in rows {
        let _ = writeln!(s, "| {name} | {:.5} | {:.5} |", q.median, q.p95);
    }
    let _ = writeln!(
        s,
        "\n![Error of each pair before and after calibration](distance_errors.svg)\n"
    );
    let _ = writeln!(
        s,
        "![Largest length-parameter error per run](parameter_error_linear.svg)\n"
    );
    let _ = writeln!(
        s,
        "![Largest angle-parameter error per run](parameter_error_angular.svg)\n"
    );
    let _ = writeln!(
        s,
        "![Largest distance error after calibration per run](distance_error_after.svg)"
    );
    sections.push(("Results".to_owned(), s));
    sections
}

fn validate_figures(study: &ValidationStudy) -> Vec<(String, String)> {
    let drift: Vec<f64> = study
        .per_run
        .iter()
        .map(|r| r.validation.rotation.drift_mm.after)
        .collect();
    let accuracy: Vec<f64> = study
        .per_run
        .iter()
        .map(|r| r.validation.absolute.after.mean)
        .collect();
    vec![
        (
            "rotation_drift_after.svg".to_owned(),
            histogram(&drift, 25, "Rotation drift after calibration per run", "mm"),
        ),
        (
            "absolute_accuracy_after.svg".to_owned(),
            histogram(
                &accuracy,
                25,
                "Mean absolute error after calibration per run",
                "mm",
            ),
        ),
    ]
}

fn validate_sections(study: &ValidationStudy, job: &StudyJob) -> Vec<(String, String)> {
    let mut sections = vec![(
        "Scenario".to_owned(),
        scenario_table(
            job,
            study.runs,
            study.seed,
            study.completed_runs,
            &study.non_converged_runs,
            &study.suspect_runs,
        ),
    )];
    let v = &study.validation;
    let mut s = String::from(
        "Medians over runs.\n\n| test | before | after | gain |\n| --- | ---: | ---: | ---: |\n",
    );
    let gain = |b: f64, a: f64| {
        if b > 0.0 {
            format!("{:.0} %", 100.0 * (1.0 - a / b))
        } else {
            "n/a".to_owned()
        }
    };
    let _ = writeln!(
        s,
        "| rotation drift (mm) | {:.3} | {:.3} | {} |",
        v.rotation_drift_mm.before,
        v.rotation_drift_mm.after,
        gain(v.rotation_drift_mm.before, v.rotation_drift_mm.after)
    );
    for (axis, line) in [
        ("x", &v.straightness_mm.x),
        ("y", &v.straightness_mm.y),
        ("z", &v.straightness_mm.z),
    ] {
        let _ = writeln!(
            s,
            "| straightness along {axis} (mm), {:.0} mm line | {:.3} | {:.3} | {} |",
            line.length_mm,
            line.before,
            line.after,
            gain(line.before, line.after)
        );
    }
    let a = &v.absolute_accuracy_mm;
    let _ = writeln!(
        s,
        "| absolute accuracy, mean (mm) | {:.3} | {:.3} | {} |",
        a.before.mean,
        a.after.mean,
        gain(a.before.mean, a.after.mean)
    );
    let _ = writeln!(
        s,
        "| absolute accuracy, max (mm) | {:.3} | {:.3} | {} |",
        a.before.max,
        a.after.max,
        gain(a.before.max, a.after.max)
    );
    let _ = writeln!(
        s,
        "\n![Rotation drift after calibration per run](rotation_drift_after.svg)\n"
    );
    let _ = writeln!(
        s,
        "![Mean absolute error after calibration per run](absolute_accuracy_after.svg)"
    );
    sections.push((
        "Validations (paper IV-E.3, Tables III and IV)".to_owned(),
        s,
    ));
    sections
}
