//! The human-readable reports of a run: `report.md` with SVG figures beside it, and a
//! self-contained `report.html` with the same figures inline.

mod figures;
mod model;
mod plan_figures;
mod repeats;

use std::fmt::Write as _;

use par4_identify::{
    ExcludedRow, Identification, InverseIdentification, Measurements as Data, PositionDetails,
};

use crate::job::IdentifyJob;
use crate::run::identify::estimates;

pub use figures::{
    correlation_heatmap, distance_errors, histogram, html_escape, shot_statistics, spectrum,
};
pub use model::{ModelReport, Validation, model_selection_json, validation_json};
pub use plan_figures::{accuracy_map, poses_view, std_against_random};

/// File name and SVG text of each figure of an identification report.
pub fn identify_figures(result: &Identification) -> Vec<(String, String)> {
    let before: Vec<f64> = result
        .model_distances_before
        .iter()
        .zip(&result.measured_distances)
        .map(|(n, r)| n - r)
        .collect();
    let after: Vec<f64> = result
        .model_distances_after
        .iter()
        .zip(&result.measured_distances)
        .map(|(n, r)| n - r)
        .collect();
    let names: Vec<String> = result
        .selection
        .names()
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    let n = names.len();
    let correlation: Vec<Vec<f64>> = result
        .uncertainty
        .correlation
        .iter()
        .take(n)
        .map(|row| row.iter().take(n).copied().collect())
        .collect();
    let mut figures = vec![
        (
            "distance_errors.svg".to_owned(),
            distance_errors(
                &before,
                &after,
                "Error on the distance between two measured points",
            ),
        ),
        (
            "residual_histogram.svg".to_owned(),
            histogram(
                &after,
                20,
                "Distance residuals after calibration",
                "Dn - Dr (mm)",
            ),
        ),
        (
            "identifiability_spectrum.svg".to_owned(),
            spectrum(
                &result.identifiability_after.singular_values,
                "Singular values of the column-scaled Jacobian",
            ),
        ),
        (
            "correlation.svg".to_owned(),
            correlation_heatmap(&names, &correlation),
        ),
        (
            "accuracy_map.svg".to_owned(),
            match identified_accuracy_map(result) {
                Some(map) => accuracy_map(
                    &map.xs,
                    &map.ys,
                    &map.values,
                    &format!(
                        "predicted std of the plate point of the identified geometry, z = {:.0} mm",
                        map.z_mm
                    ),
                ),
                None => accuracy_map(&[], &[], &[], "no covariance"),
            },
        ),
    ];
    if let Some(test) = &result.shot_test {
        let mut left_out = vec![false; test.statistic.len()];
        for outlier in &result.outliers {
            if outlier.action == par4_identify::OutlierAction::Excluded
                && let Some(flag) = left_out.get_mut(outlier.index)
            {
                *flag = true;
            }
        }
        figures.push((
            "shot_statistics.svg".to_owned(),
            shot_statistics(
                &test.statistic,
                &left_out,
                test.threshold,
                "Outlier statistic of every shot",
            ),
        ));
    }
    figures
}

/// The shots that failed the outlier test, as a table (an empty test says so).
fn outlier_table(s: &mut String, result: &Identification) {
    let Some(test) = &result.shot_test else {
        let _ = writeln!(
            s,
            "No outlier test was run (`outliers = \"keep\"`, or too few shots to test)."
        );
        return;
    };
    let _ = writeln!(
        s,
        "Each shot's statistic is the distance between its measured point and the identified \
         model's point of its joints, after a robust registration, over the robust noise \
         estimate {} mm per coordinate; a shot fails above {}.",
        fmt_g(test.scale_mm),
        test.threshold
    );
    if result.outliers.is_empty() {
        let _ = writeln!(s, "\nNo shot failed.");
    } else {
        outlier_rows(s, result);
    }
    let _ = writeln!(
        s,
        "\n![Outlier statistic of every shot](shot_statistics.svg)"
    );
}

fn outlier_rows(s: &mut String, result: &Identification) {
    let _ = writeln!(
        s,
        "\n| row | id | statistic | offset (mm) | action |\n| --- | --- | --- | --- | --- |"
    );
    for o in &result.outliers {
        let _ = writeln!(
            s,
            "| {} | {} | {:.1} | {:.4} | {} |",
            o.index + 1,
            o.id.as_deref().unwrap_or(""),
            o.statistic,
            o.offset_mm,
            match o.action {
                par4_identify::OutlierAction::Excluded => "excluded with its pairs",
                par4_identify::OutlierAction::Reported => "reported, kept in the fit",
            }
        );
    }
}

/// The predicted position accuracy of the identified geometry (the covariance of the selected
/// parameters) on the slice through the middle of the campaign's poses, within the default
/// workspace limits; None without a finite covariance or poses.
pub fn identified_accuracy_map(result: &Identification) -> Option<par4_sim::plan::AccuracyMap> {
    let n = result.selection.len();
    let covariance: Vec<Vec<f64>> = result
        .uncertainty
        .covariance
        .iter()
        .take(n)
        .map(|row| row.iter().take(n).copied().collect())
        .collect();
    let finite = covariance.len() == n && covariance.iter().flatten().all(|v| v.is_finite());
    if !finite || !result.poses.iter().any(|p| p.x.is_finite()) {
        return None;
    }
    Some(par4_sim::plan::accuracy_map_over(
        &result.geometry,
        &result.selection,
        &covariance,
        &par4_model::WorkspaceLimits::default(),
        &result.poses,
        crate::run::plan::MAP_STEPS,
    ))
}

/// Everything an identification report shows.
pub struct IdentifyReport<'a> {
    /// The identification.
    pub result: &'a Identification,
    /// The measurements it used.
    pub data: &'a Data,
    /// The frame, for position-based identification.
    pub frame: Option<&'a PositionDetails>,
    /// The inverse formulation, for `mode = "ikm"`.
    pub inverse: Option<&'a InverseIdentification>,
    /// The job.
    pub job: &'a IdentifyJob,
    /// The name of the parameter file written.
    pub params_name: &'a str,
    /// The figures, as from [`identify_figures`].
    pub figures: &'a [(String, String)],
    /// The model chosen, the model-selection table and the validation on held-out data.
    pub model: &'a ModelReport,
    /// With `plan`: how the measured rows matched the plan's (markdown).
    pub plan: Option<String>,
}

/// The rows a formulation left out, one line each: never dropped silently.
fn excluded_rows(s: &mut String, rows: &[ExcludedRow]) {
    if rows.is_empty() {
        let _ = writeln!(s, "\nEvery row was used.");
        return;
    }
    let _ = writeln!(s, "\n{} rows were left out:\n", rows.len());
    for row in rows {
        let _ = writeln!(
            s,
            "- row {}{}: {}",
            row.index + 1,
            row.id
                .as_ref()
                .map_or(String::new(), |id| format!(" ({id})")),
            row.reason
        );
    }
}

fn fmt_g(v: f64) -> String {
    if !v.is_finite() {
        "n/a".to_owned()
    } else if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e6) {
        format!("{v:.3e}")
    } else {
        format!("{v:.6}")
    }
}

impl IdentifyReport<'_> {
    /// The sections of the report as (title, markdown body) pairs; figures are referenced by
    /// file name as `![title](file)` lines.
    fn sections(&self) -> Vec<(String, String)> {
        let r = self.result;
        let mut sections = Vec::new();
        let mut s = String::new();
        let _ = writeln!(s, "| | |\n| --- | --- |");
        let _ = writeln!(
            s,
            "| measurements | {} ({} points) |",
            self.job.measurements.file_label(),
            self.data.len()
        );
        let _ = writeln!(
            s,
            "| nominal geometry | {} |",
            self.job.nominal_path.display()
        );
        let _ = writeln!(s, "| mode | {:?} |", self.job.mode);
        let _ = writeln!(s, "| distances (pairs) | {} |", r.pairs.len());
        if !r.excluded.is_empty() {
            let _ = writeln!(
                s,
                "| rows left out | {} ({} pairs with them dropped; see below) |",
                r.excluded.len(),
                r.dropped_pairs
            );
        }
        let _ = writeln!(s, "| identified parameters | {} |", r.selection.len());
        let _ = writeln!(
            s,
            "| repeated targets averaged | {} (largest spread {:.4} mm) |",
            self.data.repeated_targets(),
            self.data.max_spread_mm()
        );
        let _ = writeln!(s, "| result | `{}` |", self.params_name);
        if !r.excluded.is_empty() {
            let _ = writeln!(
                s,
                "\nNo geometry along the way could assemble these rows, so no distance uses them \
                 (before: the nominal over the pairs it can evaluate):"
            );
            excluded_rows(&mut s, &r.excluded);
        }
        repeats::repeat_outlier_table(&mut s, self.data);
        sections.push(("Data".to_owned(), s));
        if let Some(plan) = &self.plan {
            sections.push(("Plan".to_owned(), plan.clone()));
        }

        let mut s = String::new();
        outlier_table(&mut s, r);
        sections.push(("Bad shots".to_owned(), s));

        let mut s = String::new();
        let rep = &r.report;
        let _ = writeln!(s, "| | |\n| --- | --- |");
        let _ = writeln!(s, "| termination | {} |", rep.termination.describe());
        let _ = writeln!(s, "| converged | {} |", rep.termination.converged());
        let _ = writeln!(s, "| iterations | {} |", rep.iterations);
        let _ = writeln!(
            s,
            "| residual evaluations | {} ({} rejected steps, {} failed evaluations) |",
            rep.residual_evaluations, rep.rejected_steps, rep.failed_evaluations
        );
        let _ = writeln!(
            s,
            "| sum of squares | {:.6e} -> {:.10e} mm^2 |",
            rep.initial_sum_of_squares, rep.final_sum_of_squares
        );
        if let Some(restart) = &r.restart {
            let _ = writeln!(
                s,
                "| restart from the position-based solution | {} (why: {}; the first solve's sum of squares {:.6e} mm^2) |",
                if restart.kept_restart {
                    "kept"
                } else {
                    "tried, not better"
                },
                restart.reason,
                restart.first_sum_of_squares
            );
        }
        let history: Vec<String> = rep
            .cost_history
            .iter()
            .map(|c| format!("{c:.4e}"))
            .collect();
        let _ = writeln!(s, "\nCost history: {}", history.join(", "));
        sections.push(("Solver".to_owned(), s));

        if let Some(stage) = &r.inverse_stage {
            let mut s = String::new();
            let _ = writeln!(
                s,
                "The distance solve started from the estimate of the inverse (IKM-residual) \
                 formulation, whose residuals are arm-weighted joint errors."
            );
            let _ = writeln!(s, "\n| | |\n| --- | --- |");
            let _ = writeln!(s, "| termination | {} |", stage.termination.describe());
            let _ = writeln!(s, "| iterations | {} |", stage.iterations);
            let _ = writeln!(
                s,
                "| joint residuals (mm at the arm tip), rms / max | {:.4} / {:.4} before, {:.5} / {:.5} after |",
                stage.before.rms_mm, stage.before.max_mm, stage.after.rms_mm, stage.after.max_mm
            );
            let _ = writeln!(
                s,
                "| used as the start | {} |",
                stage
                    .not_used
                    .as_ref()
                    .map_or("yes".to_owned(), |why| format!(
                        "no, the nominal was: {why}"
                    ))
            );
            excluded_rows(&mut s, &stage.excluded);
            sections.push(("First stage: inverse formulation".to_owned(), s));
        }
        if let Some(inverse) = self.inverse {
            let mut s = String::new();
            let (phi, gamma, psi) = inverse.frame.euler_zyx();
            let t = inverse.frame.translation;
            let _ = writeln!(s, "| | |\n| --- | --- |");
            let _ = writeln!(
                s,
                "| joint residuals (mm at the arm tip), rms / max | {:.4} / {:.4} before, {:.5} / {:.5} after |",
                inverse.before.rms_mm,
                inverse.before.max_mm,
                inverse.after.rms_mm,
                inverse.after.max_mm
            );
            let _ = writeln!(
                s,
                "| tracker to robot | phi {:.6} deg, gamma {:.6} deg, psi {:.6} deg, origin ({:.4}, {:.4}, {:.4}) mm |",
                phi.to_degrees(),
                gamma.to_degrees(),
                psi.to_degrees(),
                t.x,
                t.y,
                t.z
            );
            let _ = writeln!(
                s,
                "| plate rotations moved by the global scan | {} |",
                inverse.reseated_thetas
            );
            let _ = writeln!(s, "| rows used | {} |", inverse.used_rows.len());
            excluded_rows(&mut s, &inverse.excluded);
            sections.push(("Inverse formulation".to_owned(), s));
        }

        let mut s = String::new();
        let _ = writeln!(
            s,
            "| distance error D^n - D^r (mm) | rms | max |\n| --- | --- | --- |"
        );
        let _ = writeln!(
            s,
            "| before calibration | {:.4} | {:.4} |",
            r.before.rms_mm, r.before.max_mm
        );
        let _ = writeln!(
            s,
            "| after calibration | {:.5} | {:.5} |",
            r.after.rms_mm, r.after.max_mm
        );
        if let Some(f) = self.frame {
            let (phi, gamma, psi) = f.frame.euler_zyx();
            let t = f.frame.translation;
            let _ = writeln!(
                s,
                "\nPosition errors after registering the tracker frame: mean {:.4} / max {:.4} mm before, mean {:.5} / max {:.5} mm after.",
                f.positions_before.mean_mm,
                f.positions_before.max_mm,
                f.positions_after.mean_mm,
                f.positions_after.max_mm
            );
            let _ = writeln!(
                s,
                "Tracker frame (eq. 23): phi {:.6} deg, gamma {:.6} deg, psi {:.6} deg, origin ({:.4}, {:.4}, {:.4}) mm.",
                phi.to_degrees(),
                gamma.to_degrees(),
                psi.to_degrees(),
                t.x,
                t.y,
                t.z
            );
        }
        let _ = writeln!(
            s,
            "\n![Distance errors before and after calibration](distance_errors.svg)\n"
        );
        let _ = writeln!(s, "![Residual histogram](residual_histogram.svg)");
        sections.push(("Distance errors".to_owned(), s));

        let mut s = String::new();
        let u = &r.uncertainty;
        let _ = writeln!(
            s,
            "Standard deviations propagated from the noise of the measured points, estimated from the residuals at {} mm per coordinate: the sandwich (J^T J)^-1 J^T Sigma J (J^T J)^-1 (docs/identification.md). Residual sigma = sqrt(RSS / (m - n)) = {} mm ({} degrees of freedom).\n",
            u.point_noise_mm
                .map_or("n/a".to_owned(), |v| format!("{v:.5}")),
            u.sigma.map_or("n/a".to_owned(), |v| format!("{v:.5}")),
            u.degrees_of_freedom
        );
        let _ = writeln!(
            s,
            "| parameter | nominal | identified | delta | std | unit |\n| --- | ---: | ---: | ---: | ---: | --- |"
        );
        for (name, nominal, identified, delta, std, unit) in estimates(r) {
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {} | {} | {unit} |",
                fmt_g(nominal),
                fmt_g(identified),
                fmt_g(delta),
                fmt_g(std)
            );
        }
        sections.push(("Estimates".to_owned(), s));

        if let Some(map) = identified_accuracy_map(r) {
            let (max, median) = map.max_and_median();
            sections.push((
                "Predicted accuracy".to_owned(),
                format!(
                    "The predicted standard deviation of the plate point of the identified geometry, sqrt(tr(S Cov S^T)) with S = dp/dK and Cov the covariance of the estimates above, on the slice z = {:.1} mm (theta 0) through the middle of the measured poses, within the default workspace limits (grey outside): median {median:.4} mm, largest {max:.4} mm.\n\n![Predicted accuracy map](accuracy_map.svg)\n",
                    map.z_mm
                ),
            ));
        }

        let mut s = String::new();
        for (label, i) in [
            ("at the nominal", &r.identifiability_before),
            ("at the solution", &r.identifiability_after),
        ] {
            let _ = writeln!(
                s,
                "- {label}: rank {} of {}, condition number {}",
                i.rank,
                i.singular_values.len(),
                fmt_g(i.condition_number)
            );
        }
        let sv: Vec<String> = r
            .identifiability_after
            .singular_values
            .iter()
            .map(|v| format!("{v:.4e}"))
            .collect();
        let _ = writeln!(
            s,
            "\nSingular values of the column-scaled Jacobian at the solution: {}\n",
            sv.join(", ")
        );
        if !r.identifiability_after.null_space.is_empty() {
            let _ = writeln!(s, "Unidentifiable combinations:\n");
            for c in &r.identifiability_after.null_space {
                let _ = writeln!(s, "- `{}`: {}", c.expression, c.meaning);
            }
        }
        let _ = writeln!(
            s,
            "\n![Identifiability spectrum](identifiability_spectrum.svg)\n"
        );
        if u.strong_correlations.is_empty() {
            let _ = writeln!(
                s,
                "No pair of parameters is correlated beyond |rho| = 0.95.\n"
            );
        } else {
            let _ = writeln!(
                s,
                "Pairs correlated beyond |rho| = 0.95:\n\n| a | b | rho |\n| --- | --- | ---: |"
            );
            let names = r.selection.names();
            for &(a, b, rho) in &u.strong_correlations {
                let _ = writeln!(
                    s,
                    "| {} | {} | {rho:.4} |",
                    names.get(a).copied().unwrap_or("frame"),
                    names.get(b).copied().unwrap_or("frame")
                );
            }
            s.push('\n');
        }
        let _ = writeln!(s, "![Correlation matrix](correlation.svg)");
        sections.push(("Identifiability and correlations".to_owned(), s));
        sections.extend(model::sections(self.model));
        sections
    }

    /// `report.md`.
    pub fn markdown(&self) -> String {
        let mut md = String::from("# par4 identification report\n\n");
        for (title, body) in self.sections() {
            let _ = writeln!(md, "## {title}\n\n{body}");
        }
        md
    }

    /// `report.html`: the same content, self-contained (figures inline, no external resource).
    pub fn html(&self) -> String {
        render_html("par4 identification report", &self.sections(), self.figures)
    }
}

/// Renders report sections (markdown subset: tables, bullet lists, `![..](file.svg)` figure
/// lines, paragraphs) as one self-contained HTML page with the figures inline.
pub fn render_html(
    title: &str,
    sections: &[(String, String)],
    figures: &[(String, String)],
) -> String {
    let mut html = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title>\n<style>\nbody {{ font-family: sans-serif; max-width: 1000px; margin: 2em auto; color: #222; }}\ntable {{ border-collapse: collapse; margin: 0.5em 0; }}\ntd, th {{ border: 1px solid #ccc; padding: 2px 8px; text-align: left; }}\ncode {{ background: #f4f4f4; }}\nfigure {{ margin: 1em 0; }}\n</style></head>\n<body>\n<h1>{t}</h1>\n",
        t = html_escape(title)
    );
    for (title, body) in sections {
        let _ = writeln!(html, "<h2>{}</h2>", html_escape(title));
        let mut in_table = false;
        let mut in_list = false;
        for line in body.lines() {
            let trimmed = line.trim();
            if trimmed.starts_with('|') {
                if trimmed.starts_with("| ---") || trimmed.starts_with("| :--") {
                    continue;
                }
                if !in_table {
                    html.push_str("<table>\n");
                    in_table = true;
                }
                let cells: Vec<&str> = trimmed
                    .trim_matches('|')
                    .split('|')
                    .map(str::trim)
                    .collect();
                html.push_str("<tr>");
                for c in cells {
                    let _ = write!(html, "<td>{}</td>", inline(c));
                }
                html.push_str("</tr>\n");
                continue;
            } else if in_table {
                html.push_str("</table>\n");
                in_table = false;
            }
            if let Some(item) = trimmed.strip_prefix("- ") {
                if !in_list {
                    html.push_str("<ul>\n");
                    in_list = true;
                }
                let _ = writeln!(html, "<li>{}</li>", inline(item));
                continue;
            } else if in_list {
                html.push_str("</ul>\n");
                in_list = false;
            }
            if let Some(rest) = trimmed.strip_prefix("![") {
                let (caption, file) = rest.split_once("](").unwrap_or((rest, ""));
                let file = file.trim_end_matches(')');
                if let Some((_, svg)) = figures.iter().find(|(name, _)| name == file) {
                    let _ = writeln!(
                        html,
                        "<figure>{svg}<figcaption>{}</figcaption></figure>",
                        html_escape(caption)
                    );
                }
                continue;
            }
            if !trimmed.is_empty() {
                let _ = writeln!(html, "<p>{}</p>", inline(trimmed));
            }
        }
        if in_table {
            html.push_str("</table>\n");
        }
        if in_list {
            html.push_str("</ul>\n");
        }
    }
    html.push_str("</body></html>\n");
    html
}

/// Escapes a cell and turns `code` spans into `<code>` elements.
fn inline(text: &str) -> String {
    let escaped = html_escape(text);
    let mut out = String::new();
    for (k, part) in escaped.split('`').enumerate() {
        if k % 2 == 1 {
            let _ = write!(out, "<code>{part}</code>");
        } else {
            out.push_str(part);
        }
    }
    out
}
