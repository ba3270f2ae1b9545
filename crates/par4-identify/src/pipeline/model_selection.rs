//! Which model the data supports: the paper's parameters, or the extended model with the tilts
//! of the motor axes, decided by evidence the user can check.
//!
//! Both candidates are fitted to the whole campaign. Then, for each:
//!
//! - **k-fold cross-validation over shots**: the rows are dealt into k folds, two consecutive
//!   rows at a time (row r in fold (r / 2) mod k, so that the consecutive pairs (2j, 2j + 1)
//!   stay whole); for each fold the candidate is fitted on the pairs between the other rows and
//!   predicts every distance between the held-out rows; the cross-validated rms is over all
//!   those predictions;
//! - **the F-test** of the residual reduction of the larger model over the smaller,
//!   F = ((RSS_p - RSS_e) / (n_e - n_p)) / (RSS_e / (m - n_e)), with m the distances fitted;
//! - the residual's **expected level from the noise** when the tracker noise is known: a
//!   distance between two points with independent noise sigma per coordinate carries noise of
//!   variance 2 sigma^2, so the rms after a fit of n parameters to m independent distances is
//!   about sigma sqrt(2 (m - n) / m);
//! - when the user has one, a **validation** campaign: the distances between its shots,
//!   predicted by each fitted geometry.
//!
//! - the **Wald test** of the parameters the extended model adds: W = d^T C^-1 d, d their
//!   estimates less their nominal values and C their covariance propagated from the points'
//!   noise, chi^2 with as many degrees of freedom under the paper's model; right for every
//!   pair set.
//!
//! A candidate whose fit to the whole campaign fails numerically is evidence against it: the
//! other is chosen, with the failure listed ([`ModelSelection::failed`]) and said in the
//! reason; when both fail, [`IdentifyError::NoCandidateFitted`] names each failure.
//!
//! Held-out rows are predicted by following each from a pose the identification knows (the
//! whole campaign's tracked pose for a fold, the nominal's cold FKM for a validation shot)
//! to the geometry that predicts, not by that geometry's cold FKM, which can miss rows near
//! the top of the workspace or reach another closure solution (docs/extended-model.md).
//!
//! `auto` chooses the extended model when the Wald test (the F-test where the Wald test
//! cannot be formed) rejects the paper's at the significance level *and* the extended model
//! predicts the held-out distances better (lower cross-validated rms, and lower validation rms
//! when a validation campaign is given); otherwise it keeps the paper's. The F-test is exact
//! for independent distances (consecutive pairs, each row in one pair); with all pairs the
//! distances share points and are correlated, and its p-value is far too small: on 200
//! untilted simulated robots with all pairs, deciding by the F-test and the cross-validation
//! chose the extended model in 36 (docs/extended-model.md).

use std::sync::Arc;

use par4_model::{Geometry, Pose, follow_geometry_change};

use super::identify;
use super::point_noise::point_noise_covariance;
use super::result::{Identified, ResidualStats};
use crate::analysis::{chi_square_upper_tail, f_distribution_upper_tail};
use crate::campaign::{SubCampaign, point_distance};
use crate::problem::fkm_each;
use crate::{
    Campaign, IdentifyError, IdentifyOptions, OutlierHandling, OutlierOptions, ParameterSelection,
    Start,
};

/// Which model an identification fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ModelChoice {
    /// The selection of [`IdentifyOptions::selection`] alone (by default the paper's 22).
    #[default]
    Paper,
    /// The extended selection of [`ModelSelectionOptions::extended`] alone.
    Extended,
    /// Both, and the one the evidence supports (see the module documentation).
    Auto,
}

/// The two candidate models.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelKind {
    /// The paper's hypotheses: motor axes horizontal.
    Paper,
    /// With the tilts of the motor axes.
    Extended,
}

impl ModelKind {
    /// `"paper"` or `"extended"`, as in job files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Extended => "extended",
        }
    }
}

/// How the candidates are compared.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSelectionOptions {
    /// The extended model's parameters (default: the paper's 22 and the two tilt pairs
    /// without rigid part, [`ParameterSelection::extended_default`]).
    pub extended: ParameterSelection,
    /// Folds of the cross-validation (default 5; at least 2).
    pub folds: usize,
    /// Significance level of the F-test (default 0.01).
    pub significance: f64,
    /// The tracker's noise per coordinate (mm), when known: gives the expected residual level.
    pub noise_mm: Option<f64>,
}

impl Default for ModelSelectionOptions {
    fn default() -> Self {
        Self {
            extended: ParameterSelection::extended_default(),
            folds: 5,
            significance: 0.01,
            noise_mm: None,
        }
    }
}

/// Distances predicted for rows a geometry was not fitted to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Predicted minus measured distance, over the predicted pairs.
    pub stats: ResidualStats,
    /// Distances predicted.
    pub distances: usize,
    /// Rows whose joints the geometry could not assemble (their distances are not predicted).
    pub rows_not_assembled: usize,
}

/// The cross-validation of one candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossValidation {
    /// Over every held-out distance of every fold.
    pub prediction: Prediction,
    /// Folds.
    pub folds: usize,
    /// Folds whose fit did not converge or failed (their distances are still predicted when
    /// the fit returned a geometry; a failed fit predicts none).
    pub folds_not_converged: usize,
}

/// One candidate, fitted and judged.
#[derive(Debug, Clone)]
pub struct CandidateEvaluation {
    /// Which model.
    pub model: ModelKind,
    /// The fit to the whole campaign.
    pub identified: Identified,
    /// Number of identified parameters.
    pub parameters: usize,
    /// Distances fitted (m).
    pub residual_count: usize,
    /// Sum of squared distance residuals after the fit (mm^2).
    pub sum_of_squares: f64,
    /// The cross-validation.
    pub cross_validation: CrossValidation,
    /// The distances of the validation campaign, when one is given.
    pub validation: Option<Prediction>,
    /// sigma sqrt(2 (m - n) / m), when the noise is known (mm).
    pub expected_rms_mm: Option<f64>,
    /// For the extended model: the F statistic of its reduction of the paper's residual.
    pub f_statistic: Option<f64>,
    /// Its p-value, P(F(n_e - n_p, m - n_e) > F).
    pub p_value: Option<f64>,
    /// For the extended model: the Wald statistic of its added parameters,
    /// W = d^T C^-1 d with d their change from the nominal and C their covariance propagated
    /// from the points' noise ([`crate::point_noise_covariance`]).
    pub wald_statistic: Option<f64>,
    /// Its p-value, P(chi^2(n_e - n_p) > W).
    pub wald_p_value: Option<f64>,
    /// Whether this candidate is the one chosen.
    pub chosen: bool,
}

/// A candidate whose fit to the whole campaign failed numerically: evidence against it (a
/// model that is wrong for the robot can fail where the right one fits), so the selection
/// goes on with the other candidate and lists this one with its error.
#[derive(Debug, Clone)]
pub struct CandidateFailure {
    /// Which model.
    pub model: ModelKind,
    /// Number of parameters it was to identify.
    pub parameters: usize,
    /// Why its fit failed (shared: a selection is cloned with its candidates).
    pub error: Arc<IdentifyError>,
}

/// The outcome of a model selection.
#[derive(Debug, Clone)]
pub struct ModelSelection {
    /// The candidates that were fitted, the paper's first; never empty (when no candidate can
    /// be fitted, [`select_model`] returns [`IdentifyError::NoCandidateFitted`]).
    pub candidates: Vec<CandidateEvaluation>,
    /// The candidates whose fit failed (at most one: when both fail there is no selection).
    pub failed: Vec<CandidateFailure>,
    /// The model chosen.
    pub chosen: ModelKind,
    /// One sentence saying why.
    pub reason: String,
    /// The validation distances under the nominal geometry (before calibration).
    pub validation_before: Option<Prediction>,
}

impl ModelSelection {
    /// The evaluation of candidate `model`, or None when its fit failed.
    pub fn candidate(&self, model: ModelKind) -> Option<&CandidateEvaluation> {
        self.candidates.iter().find(|c| c.model == model)
    }

    /// The failure of candidate `model`, or None when it was fitted.
    pub fn failure(&self, model: ModelKind) -> Option<&CandidateFailure> {
        self.failed.iter().find(|c| c.model == model)
    }

    /// The candidate chosen.
    pub fn chosen_candidate(&self) -> &CandidateEvaluation {
        self.candidates
            .iter()
            .find(|c| c.chosen)
            .unwrap_or(&self.candidates[0])
    }

    /// The chosen candidate's identification, taken out.
    pub fn into_chosen(self) -> Identified {
        let chosen = self.chosen;
        self.candidates
            .into_iter()
            .find(|c| c.model == chosen)
            .map(|c| c.identified)
            .expect("the chosen model is one of the candidates")
    }
}

/// Every distance between the rows of `campaign`, predicted by `geometry` (cold FKM), against
/// the measured ones: what the nominal geometry predicts before calibration, each row found
/// from the home pose as the identification finds its start.
pub fn predict_distances(geometry: &Geometry, campaign: &Campaign) -> Prediction {
    let poses: Vec<_> = fkm_each(geometry, campaign.joints())
        .into_iter()
        .map(Result::ok)
        .collect();
    prediction_of(&poses, campaign)
}

/// Every distance between the rows of `campaign` predicted by the identified `geometry`, each
/// row found as the identification would have found it: its cold FKM under `nominal` (the
/// identification's start), then followed through the change from `nominal` to `geometry`
/// ([`par4_model::follow_geometry_change`]). The cold FKM of the identified geometry itself
/// can miss rows near the top of the workspace, or reach another closure solution, because
/// which solution it reaches depends on the path from the home pose
/// (docs/extended-model.md, "Held-out rows").
pub fn predict_distances_from(
    nominal: &Geometry,
    geometry: &Geometry,
    campaign: &Campaign,
) -> Prediction {
    let poses: Vec<_> = fkm_each(nominal, campaign.joints())
        .into_iter()
        .zip(campaign.joints())
        .map(|(pose, q)| follow_geometry_change(nominal, &pose.ok()?, geometry, q).ok())
        .collect();
    prediction_of(&poses, campaign)
}

/// The distances between every two rows whose pose is known, against the measured ones.
fn prediction_of(poses: &[Option<Pose>], campaign: &Campaign) -> Prediction {
    let mut residuals = Vec::new();
    for a in 0..poses.len() {
        let Some(pa) = &poses[a] else { continue };
        for (b, pose) in poses.iter().enumerate().skip(a + 1) {
            let Some(pb) = pose else { continue };
            let model = point_distance(pa.position(), pb.position());
            let measured = point_distance(campaign.points()[a], campaign.points()[b]);
            residuals.push(model - measured);
        }
    }
    Prediction {
        stats: ResidualStats::of(&residuals),
        distances: residuals.len(),
        rows_not_assembled: poses.iter().filter(|p| p.is_none()).count(),
    }
}

/// The fold of row `row` among `folds`: rows are dealt two at a time.
pub fn fold_of(row: usize, folds: usize) -> usize {
    (row / 2) % folds
}

/// k-fold cross-validation of the parameters `selection` on `campaign` with `pairs`: each fold
/// is fitted from `start` (the fit to the whole campaign, so that the folds converge in a few
/// iterations to their own optimum) and predicts the distances between its held-out rows,
/// each held-out row followed from its pose under `start` (`start_poses`, the poses the
/// whole campaign's identification tracked; NaN for a row it left out, which is then not
/// predicted) through the small change to the fold's geometry.
pub fn cross_validate(
    start: &Geometry,
    start_poses: &[Pose],
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    folds: usize,
) -> CrossValidation {
    super::on_worker(|| cross_validate_in_pool(start, start_poses, campaign, pairs, options, folds))
}

/// [`cross_validate`], on the thread it is called from.
fn cross_validate_in_pool(
    start: &Geometry,
    start_poses: &[Pose],
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    folds: usize,
) -> CrossValidation {
    let folds = folds.max(2);
    let fold_options = IdentifyOptions {
        start: Start::Nominal,
        ..options.clone()
    };
    let mut squares = 0.0;
    let (mut max, mut sum) = (0.0_f64, 0.0);
    let (mut distances, mut not_assembled, mut not_converged) = (0, 0, 0);
    for fold in 0..folds {
        let (held_out, training): (Vec<usize>, Vec<usize>) =
            (0..campaign.len()).partition(|&r| fold_of(r, folds) == fold);
        if held_out.len() < 2 {
            continue;
        }
        let train = SubCampaign::of(campaign, &training, pairs);
        let geometry = match identify(start, &train.campaign, &train.pairs, &fold_options) {
            Ok(found) => {
                if !found.identification.report.termination.converged() {
                    not_converged += 1;
                }
                found.identification.geometry
            }
            Err(_) => {
                not_converged += 1;
                continue;
            }
        };
        let poses: Vec<_> = held_out
            .iter()
            .map(|&r| {
                let tracked = start_poses
                    .get(r)
                    .filter(|p| p.to_array().iter().all(|v| v.is_finite()))?;
                follow_geometry_change(start, tracked, &geometry, &campaign.joints()[r]).ok()
            })
            .collect();
        let prediction = prediction_of(&poses, &campaign.subset(&held_out));
        let n = prediction.distances as f64;
        squares += prediction.stats.rms_mm.powi(2) * n;
        sum += prediction.stats.mean_mm * n;
        max = max.max(prediction.stats.max_mm);
        distances += prediction.distances;
        not_assembled += prediction.rows_not_assembled;
    }
    let n = distances.max(1) as f64;
    CrossValidation {
        prediction: Prediction {
            stats: ResidualStats {
                rms_mm: (squares / n).sqrt(),
                max_mm: max,
                mean_mm: sum / n,
            },
            distances,
            rows_not_assembled: not_assembled,
        },
        folds,
        folds_not_converged: not_converged,
    }
}

/// Fits and judges one candidate.
fn evaluate(
    model: ModelKind,
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    selection: &ModelSelectionOptions,
    validation: Option<&Campaign>,
) -> Result<CandidateEvaluation, IdentifyError> {
    let identified = identify(nominal, campaign, pairs, options)?;
    let found = &identified.identification;
    let m = found.pairs.len();
    let n = found.selection.len();
    let sum_of_squares = found.after.rms_mm.powi(2) * m as f64;
    let cross_validation = cross_validate(
        &found.geometry,
        &found.poses,
        campaign,
        pairs,
        options,
        selection.folds,
    );
    let validation = validation.map(|v| predict_distances_from(nominal, &found.geometry, v));
    let expected_rms_mm = selection
        .noise_mm
        .filter(|_| m > n)
        .map(|sigma| sigma * (2.0 * (m - n) as f64 / m as f64).sqrt());
    Ok(CandidateEvaluation {
        model,
        identified,
        parameters: n,
        residual_count: m,
        sum_of_squares,
        cross_validation,
        validation,
        expected_rms_mm,
        f_statistic: None,
        p_value: None,
        wald_statistic: None,
        wald_p_value: None,
        chosen: false,
    })
}

/// The F statistic and its p-value for the reduction from `smaller` to `larger`, or None when
/// the models are not nested by size or no degree of freedom is left.
pub fn f_test(smaller: &CandidateEvaluation, larger: &CandidateEvaluation) -> Option<(f64, f64)> {
    let (np, ne, m) = (smaller.parameters, larger.parameters, larger.residual_count);
    if ne <= np || m <= ne || smaller.residual_count != m {
        return None;
    }
    let d1 = (ne - np) as f64;
    let d2 = (m - ne) as f64;
    let reduction = (smaller.sum_of_squares - larger.sum_of_squares).max(0.0);
    let f = (reduction / d1) / (larger.sum_of_squares / d2);
    if !f.is_finite() {
        return None;
    }
    Some((f, f_distribution_upper_tail(f, d1, d2)))
}

/// Fits the paper's model (`options.selection`) and the extended model
/// (`selection.extended`), and chooses between them as the module documentation says.
pub fn select_model(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    selection: &ModelSelectionOptions,
    validation: Option<&Campaign>,
) -> Result<ModelSelection, IdentifyError> {
    super::on_worker(|| {
        select_model_in_pool(nominal, campaign, pairs, options, selection, validation)
    })
}

/// [`select_model`], on the thread it is called from.
fn select_model_in_pool(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    selection: &ModelSelectionOptions,
    validation: Option<&Campaign>,
) -> Result<ModelSelection, IdentifyError> {
    // The candidates are compared on every shot: a model that is too simple makes good shots
    // look bad (a tilted robot fitted with the paper's 22 parameters fails dozens of them), so
    // an outlier test before the choice would judge the model by the shots it left out. The
    // chosen model is then identified again with the job's outlier handling.
    let compared = IdentifyOptions {
        outliers: OutlierOptions {
            handling: OutlierHandling::Keep,
            ..options.outliers
        },
        ..options.clone()
    };
    // A numerical failure of a candidate's fit is evidence about that model; an error of the
    // input is the same for every candidate and the user's to fix, so it is returned as is.
    let paper = match evaluate(
        ModelKind::Paper,
        nominal,
        campaign,
        pairs,
        &compared,
        selection,
        validation,
    ) {
        Err(e) if !e.is_numerical() => return Err(e),
        result => result,
    };
    let extended_options = IdentifyOptions {
        selection: selection.extended.clone(),
        ..compared.clone()
    };
    let extended = match evaluate(
        ModelKind::Extended,
        nominal,
        campaign,
        pairs,
        &extended_options,
        selection,
        validation,
    ) {
        Err(e) if !e.is_numerical() => return Err(e),
        result => result,
    };
    let (paper, mut extended) = match (paper, extended) {
        (Ok(paper), Ok(extended)) => (paper, extended),
        (Err(paper), Err(extended)) => {
            return Err(IdentifyError::NoCandidateFitted {
                paper_parameters: options.selection.len(),
                paper: Box::new(paper),
                extended_parameters: selection.extended.len(),
                extended: Box::new(extended),
            });
        }
        (Ok(fitted), Err(error)) => {
            let failure = CandidateFailure {
                model: ModelKind::Extended,
                parameters: selection.extended.len(),
                error: Arc::new(error),
            };
            return the_only_fitted(
                fitted, failure, nominal, campaign, pairs, options, validation,
            );
        }
        (Err(error), Ok(fitted)) => {
            let failure = CandidateFailure {
                model: ModelKind::Paper,
                parameters: options.selection.len(),
                error: Arc::new(error),
            };
            return the_only_fitted(
                fitted, failure, nominal, campaign, pairs, options, validation,
            );
        }
    };
    let test = f_test(&paper, &extended);
    if let Some((f, p)) = test {
        extended.f_statistic = Some(f);
        extended.p_value = Some(p);
    }
    let wald = wald_test(&paper, &extended, nominal, campaign, selection.noise_mm);
    if let Some((w, p)) = wald {
        extended.wald_statistic = Some(w);
        extended.wald_p_value = Some(p);
    }
    // The Wald test holds for any pair set (its covariance follows the points' noise); the
    // F-test, exact for independent distances only, decides when the Wald test cannot be
    // formed (a row the fitted geometry cannot assemble).
    let decisive = wald.or(test);
    let significant = decisive.is_some_and(|(_, p)| p < selection.significance);
    let (cv_paper, cv_extended) = (
        paper.cross_validation.prediction.stats.rms_mm,
        extended.cross_validation.prediction.stats.rms_mm,
    );
    let predicts_better = cv_extended < cv_paper;
    let validates_better = match (&paper.validation, &extended.validation) {
        (Some(p), Some(e)) => e.stats.rms_mm < p.stats.rms_mm,
        _ => true,
    };
    let converged = extended
        .identified
        .identification
        .report
        .termination
        .converged();
    let choose_extended = significant && predicts_better && validates_better && converged;
    let p_text = match (wald, test) {
        (Some((w, p)), _) => format!("Wald W = {w:.3}, p = {p:.3e}"),
        (None, Some((f, p))) => format!("F = {f:.3}, p = {p:.3e}"),
        (None, None) => "no test (too few distances)".to_owned(),
    };
    let reason = if choose_extended {
        format!(
            "the extended model reduces the residual significantly ({p_text} < {}) and predicts \
             held-out distances better (cross-validated rms {cv_extended:.4} mm against \
             {cv_paper:.4} mm{})",
            selection.significance,
            validation_sentence(&paper, &extended)
        )
    } else if !converged {
        "the extended model's solve did not converge, so the paper's model is kept".to_owned()
    } else if !significant {
        format!(
            "the extended model does not reduce the residual significantly ({p_text}, level {}), \
             so the paper's model is kept",
            selection.significance
        )
    } else if !predicts_better {
        format!(
            "the extended model fits better ({p_text}) but does not predict held-out distances \
             better (cross-validated rms {cv_extended:.4} mm against {cv_paper:.4} mm), so the \
             paper's model is kept"
        )
    } else {
        format!(
            "the extended model fits better ({p_text}) but predicts the validation distances \
             worse{}, so the paper's model is kept",
            validation_sentence(&paper, &extended)
        )
    };
    let chosen = if choose_extended {
        ModelKind::Extended
    } else {
        ModelKind::Paper
    };
    let mut candidates = vec![paper, extended];
    for c in &mut candidates {
        c.chosen = c.model == chosen;
        if c.chosen {
            with_outlier_handling(c, nominal, campaign, pairs, options)?;
        }
    }
    Ok(ModelSelection {
        candidates,
        failed: Vec::new(),
        chosen,
        reason,
        validation_before: validation.map(|v| predict_distances(nominal, v)),
    })
}

/// The chosen candidate identified again with the job's outlier handling (the comparison
/// kept every shot).
fn with_outlier_handling(
    chosen: &mut CandidateEvaluation,
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<(), IdentifyError> {
    if options.outliers.handling != OutlierHandling::Keep {
        let with_test = IdentifyOptions {
            selection: chosen.identified.identification.selection.clone(),
            ..options.clone()
        };
        chosen.identified = identify(nominal, campaign, pairs, &with_test)?;
    }
    Ok(())
}

/// The selection when one candidate's fit failed: the other is chosen, there being no
/// comparison to make, and the reason says which failed and why.
fn the_only_fitted(
    mut fitted: CandidateEvaluation,
    failure: CandidateFailure,
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    validation: Option<&Campaign>,
) -> Result<ModelSelection, IdentifyError> {
    let termination = &fitted.identified.identification.report.termination;
    let convergence = if termination.converged() {
        String::new()
    } else {
        format!(" (its own solve did not converge: {termination})")
    };
    let reason = format!(
        "the {} model could not be fitted ({}), so the {} model, the only candidate fitted, \
         is chosen{convergence}",
        failure.model.name(),
        failure.error,
        fitted.model.name(),
    );
    fitted.chosen = true;
    with_outlier_handling(&mut fitted, nominal, campaign, pairs, options)?;
    Ok(ModelSelection {
        chosen: fitted.model,
        candidates: vec![fitted],
        failed: vec![failure],
        reason,
        validation_before: validation.map(|v| predict_distances(nominal, v)),
    })
}

/// The Wald test of the parameters the extended model adds, or None when their covariance
/// cannot be formed. The noise is `noise_mm`, or else estimated from the extended fit's
/// residual: a distance carries noise of variance 2 sigma^2.
fn wald_test(
    paper: &CandidateEvaluation,
    extended: &CandidateEvaluation,
    nominal: &Geometry,
    campaign: &Campaign,
    noise_mm: Option<f64>,
) -> Option<(f64, f64)> {
    let found = &extended.identified.identification;
    let paper_names = paper.identified.identification.selection.names();
    let added: Vec<usize> = found
        .selection
        .names()
        .iter()
        .enumerate()
        .filter(|(_, n)| !paper_names.contains(n))
        .map(|(c, _)| c)
        .collect();
    let (m, n) = (extended.residual_count, extended.parameters);
    if added.is_empty() || m <= n {
        return None;
    }
    // Without a given noise, the one the extended fit's residuals imply, as its reported
    // uncertainty estimates it for its pair set.
    let sigma = noise_mm
        .or(found.uncertainty.point_noise_mm)
        .unwrap_or((extended.sum_of_squares / (2.0 * (m - n) as f64)).sqrt());
    let covariance = point_noise_covariance(found, campaign, sigma).ok()?;
    let (at, from) = (
        found.selection.extract(&found.geometry),
        found.selection.extract(nominal),
    );
    let d = added.len();
    let delta = nalgebra::DVector::from_fn(d, |i, _| at[added[i]] - from[added[i]]);
    let block = nalgebra::DMatrix::from_fn(d, d, |i, j| covariance[(added[i], added[j])]);
    let solved = block.lu().solve(&delta)?;
    let w = delta.dot(&solved);
    w.is_finite()
        .then(|| (w, chi_square_upper_tail(w, d as f64)))
}

fn validation_sentence(paper: &CandidateEvaluation, extended: &CandidateEvaluation) -> String {
    match (&paper.validation, &extended.validation) {
        (Some(p), Some(e)) => format!(
            "; validation rms {:.4} mm against {:.4} mm",
            e.stats.rms_mm, p.stats.rms_mm
        ),
        _ => String::new(),
    }
}
