//! Distance-based identification (eq. 19), end to end: the state at the nominal, the
//! two-stage start, the solve (dense or streamed, told apart in one place), the analysis at
//! the optimum, the second route when a result looks wrong, and campaigns with rows the
//! nominal cannot assemble.

use faer::Mat;
use par4_model::{Geometry, ModelError, Pose};

use super::inverse::fit_inverse;
use super::options::OutlierHandling;
use super::registration::register_solution;
use super::result::{Before, Identification, InverseStage, NAN_POSE, Solution};
use super::{IdentifyOptions, Start, identify_positions};
use crate::analysis::{
    analyse_identifiability, analyse_identifiability_normal, analyse_solution_normal_propagated,
    analyse_solution_propagated,
};
use crate::campaign::SubCampaign;
use crate::problem::distance::DistanceProblem;
use crate::problem::distance_streamed::StreamedDistanceProblem;
use crate::problem::fkm_each;
use crate::solver::{
    LeastSquaresProblem, LmWorkspace, NormalEquationsProblem, NormalEquationsWorkspace,
    Termination, correct_linearisation, levenberg_marquardt_normal_equations,
    levenberg_marquardt_with_workspace,
};
use crate::{Campaign, ExcludedRow, Exclusion, IdentifyError, RowFailure, Stage, register_points};

/// Iterations of the inverse stage per iteration of the distance solve allowed by
/// `max_iterations`. Its iterations are closed form and cheap, and from far starts (+-8 mm and
/// +-1 deg, poses over the whole workspace) some crawl along a curved valley for several
/// hundred of them before converging: with the distance solve's 200, 4 of 1000 such campaigns
/// ended the stage early and the distance solve from there failed.
const INVERSE_STAGE_ITERATION_FACTOR: usize = 10;

/// The first stage only starts the distance solve, which polishes the parameters to the
/// user's tolerances from wherever the stage ends. With ftol and xtol of 1e-5 the stage's sum
/// of squares S ends within about 1e-5 S of its minimum, that is 1e-5 (m - n) residual
/// variances: the parameters within about 0.1 of their standard deviations for campaign_a
/// (m - n = 332), a few for 100,000 points, where the standard deviations are microns. That
/// is far inside the distance solve's basin, and saves the stage's last iteration, which
/// only polishes digits the distance solve does not use (campaign_a: 4 stage iterations
/// instead of 5, the same optimum; `docs/performance.md`, "Identifying on a worker of the
/// pool").
const INVERSE_STAGE_TOLERANCE: f64 = 1e-5;

/// Registration residuals far above the distance residuals mark a fit that found distances
/// but not the points. At a true optimum the ratio of the two rms was 1.72 for campaign_a and
/// 1.7 to 2.3 over simulated Table I runs, and 2.9 to 22 at the wrong minima of those runs.
/// A restart that was not needed costs time only: the better optimum is kept.
const RESTART_RATIO: f64 = 2.5;

/// Identifies the selected parameters from distances between measured points (eq. 19).
///
/// The tracker frame of the campaign's points is never needed. By default
/// ([`Start::Inverse`]) the solve starts from the estimate of the inverse formulation; rows
/// the nominal cannot assemble are then used too (see `docs/identification.md`).
pub fn identify_distances(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    super::on_worker(|| identify_distances_in_pool(nominal, campaign, pairs, options))
}

/// [`identify_distances`], on the thread it is called from.
fn identify_distances_in_pool(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    campaign.check_pairs(pairs, options.selection.len())?;
    options.selection.check_geometry(nominal)?;
    let nominal_poses = fkm_each(nominal, campaign.joints());
    if let Some(first) = nominal_poses.iter().position(Result::is_err) {
        return match options.start {
            // The nested solve follows every row from its pose under the nominal.
            Start::Nominal => Err(super::nominal_failure(
                Stage::Distances,
                campaign,
                first,
                nominal_poses[first].clone().expect_err("a failed row"),
            )),
            Start::Inverse => partly_assembled(nominal, campaign, pairs, options, nominal_poses),
        };
    }
    let poses = nominal_poses.into_iter().flatten().collect();
    assembled(nominal, campaign, pairs, options, poses)
}

/// The distance solve alone from `start`, whose poses of the campaign's rows are `poses`,
/// judged against the state `before`: the re-solve of the outlier test after it leaves a
/// shot out (no first stage, no second route: the start is the previous solution).
/// `sensitivities`, when given, are the derivatives of `poses` at `start` (rows x, y, z,
/// theta of the selected columns per row), which the dense solve then starts from instead
/// of evaluating its start again.
pub(crate) fn resolve_distances(
    start: &Geometry,
    poses: Vec<Pose>,
    sensitivities: Option<Vec<f64>>,
    before: &Before,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    let mut engine = Engine::new(start, campaign, poses, pairs, options);
    if let (Engine::Dense { problem, .. }, Some(sensitivities)) = (&mut engine, sensitivities) {
        problem.warm(&options.selection.extract(start), sensitivities);
    }
    engine.solve(start, before, campaign, pairs, options)
}

/// The distance problem, dense or streamed: the one place where the two are told apart.
enum Engine<'a> {
    Dense {
        problem: DistanceProblem<'a>,
        jacobian: Mat<f64>,
    },
    Streamed(StreamedDistanceProblem<'a>),
}

impl<'a> Engine<'a> {
    /// The problem at `geometry`, whose poses of the campaign's rows are `poses`.
    fn new(
        geometry: &Geometry,
        campaign: &'a Campaign,
        poses: Vec<Pose>,
        pairs: &'a [(usize, usize)],
        options: &'a IdentifyOptions,
    ) -> Self {
        Self::with_buffer(geometry, campaign, poses, pairs, options, None)
    }

    /// [`Engine::new`], taking over the Jacobian buffer of an engine of the same campaign,
    /// pairs and selection instead of allocating one (pairs x parameters, 1.26 MB for all
    /// pairs of 120 points): the dense problem writes every entry before it is read.
    fn with_buffer(
        geometry: &Geometry,
        campaign: &'a Campaign,
        poses: Vec<Pose>,
        pairs: &'a [(usize, usize)],
        options: &'a IdentifyOptions,
        buffer: Option<Mat<f64>>,
    ) -> Self {
        let selection = &options.selection;
        if options
            .distance_solver
            .streams(pairs.len(), selection.len())
        {
            Self::Streamed(StreamedDistanceProblem::new(
                geometry, selection, campaign, poses, pairs,
            ))
        } else {
            let (m, n) = (pairs.len(), selection.len());
            let jacobian = match buffer {
                Some(buffer) if buffer.nrows() == m && buffer.ncols() == n => buffer,
                _ => Mat::zeros(m, n),
            };
            Self::Dense {
                problem: DistanceProblem::new(geometry, selection, campaign, poses, pairs),
                jacobian,
            }
        }
    }

    /// The Jacobian buffer of a dense engine, for [`Engine::with_buffer`].
    fn into_buffer(self) -> Option<Mat<f64>> {
        match self {
            Self::Dense { jacobian, .. } => Some(jacobian),
            Self::Streamed(_) => None,
        }
    }

    /// The error for an evaluation that failed at `stage`, naming the row when the problem
    /// knows it.
    fn failure(&self, stage: Stage, geometry: &'static str, campaign: &Campaign) -> IdentifyError {
        let last = match self {
            Self::Dense { problem, .. } => problem.last_failure(),
            Self::Streamed(problem) => problem.last_failure(),
        };
        match last {
            Some((row, failure)) => IdentifyError::RowFailed {
                stage,
                geometry,
                row: *row,
                id: campaign.id(*row),
                failure: Box::new(failure.clone()),
            },
            None => IdentifyError::NotEvaluable {
                stage,
                what: geometry,
            },
        }
    }

    /// The state at `geometry`, the point the problem was built at: distances and
    /// identifiability (a rank-deficient selection is refused here, before any solve, unless
    /// allowed).
    fn before(
        &mut self,
        geometry: &Geometry,
        campaign: &Campaign,
        options: &IdentifyOptions,
    ) -> Result<Before, IdentifyError> {
        let selection = &options.selection;
        let x0 = selection.extract(geometry);
        let rcond = options.solver.rank_rcond;
        let (model_distances, identifiability) = match self {
            Self::Dense { problem, jacobian } => {
                let mut residuals = vec![0.0; problem.residual_count()];
                let evaluated = problem.residuals(&x0, &mut residuals).is_ok()
                    && problem.jacobian(&x0, jacobian.as_mut()).is_ok();
                if !evaluated {
                    return Err(self.failure(Stage::Nominal, "the nominal geometry", campaign));
                }
                let identifiability = analyse_identifiability(
                    jacobian.as_ref(),
                    &selection.columns(),
                    geometry,
                    rcond,
                );
                (add(&residuals, problem.measured()), identifiability)
            }
            Self::Streamed(problem) => {
                let n = selection.len();
                let (mut jtj, mut jtr) = (Mat::<f64>::zeros(n, n), vec![0.0; n]);
                let evaluated = problem.sum_of_squares(&x0).is_ok()
                    && problem
                        .normal_equations(&x0, jtj.as_mut(), &mut jtr)
                        .is_ok();
                if !evaluated {
                    return Err(self.failure(Stage::Nominal, "the nominal geometry", campaign));
                }
                let identifiability = analyse_identifiability_normal(
                    jtj.as_ref(),
                    problem.residual_count(),
                    &selection.columns(),
                    geometry,
                    rcond,
                );
                (problem.model_distances(), identifiability)
            }
        };
        identifiability.refuse_unless(options.solver.allow_rank_deficient)?;
        Ok(Before {
            nominal: *geometry,
            model_distances,
            identifiability,
        })
    }

    /// Levenberg-Marquardt from `geometry` (the start the problem was built at), then the
    /// analysis at the solution.
    fn solve(
        mut self,
        geometry: &Geometry,
        before: &Before,
        campaign: &Campaign,
        pairs: &[(usize, usize)],
        options: &IdentifyOptions,
    ) -> Result<Identification, IdentifyError> {
        let selection = &options.selection;
        let x0 = selection.extract(geometry);
        let rcond = options.solver.rank_rcond;
        let identified = |x: &[f64]| selection.geometry_of(&before.nominal, x);
        let (solution, measured) = match &mut self {
            Self::Dense { problem, jacobian } => {
                // The solver works in the engine's Jacobian buffer, which then takes the
                // Jacobian at the solution: one buffer of pairs x parameters, not three.
                let (m, n) = (problem.residual_count(), problem.parameter_count());
                let mut workspace =
                    LmWorkspace::with_jacobian(m, n, std::mem::replace(jacobian, Mat::new()));
                let result = levenberg_marquardt_with_workspace(
                    problem,
                    &x0,
                    &options.solver,
                    &mut workspace,
                );
                let geometry = identified(&result.x)?;
                // Re-evaluated at the solution so that poses, residuals and Jacobian all
                // belong to it (the problem's memo makes this free in the usual case).
                let mut residuals = vec![0.0; m];
                let evaluated = problem.residuals(&result.x, &mut residuals).is_ok()
                    && problem
                        .jacobian(&result.x, workspace.jacobian_mut())
                        .is_ok();
                if !evaluated {
                    return Err(self.failure(Stage::Solution, "the identified geometry", campaign));
                }
                // After a robust fit the analysis sees the solver's corrected linearisation:
                // rows and residuals weighted by the IRLS weights rho'(s) at the solution,
                // while the noise is estimated from the uncorrected one, so first.
                let problem_ref = &*problem;
                let analyse = || {
                    if options.solver.loss.is_squared() {
                        let (problem, jacobian) = (problem_ref, workspace.jacobian());
                        analyse_solution_propagated(
                            jacobian,
                            &residuals,
                            || problem.point_noise_from_jacobian(jacobian),
                            &selection.columns(),
                            &geometry,
                            rcond,
                        )
                    } else {
                        let problem = problem_ref;
                        let noise = problem.point_noise_from_jacobian(workspace.jacobian());
                        let mut jacobian = workspace.jacobian_mut();
                        let mut weighted_residuals = residuals.clone();
                        correct_linearisation(
                            &options.solver.loss,
                            1,
                            &mut weighted_residuals,
                            jacobian.as_mut(),
                        );
                        analyse_solution_propagated(
                            jacobian.as_ref(),
                            &weighted_residuals,
                            move || noise,
                            &selection.columns(),
                            &geometry,
                            rcond,
                        )
                    }
                };
                // The outlier test's registration of the solution, on the core the analysis
                // leaves idle.
                let register = || {
                    (options.outliers.handling != OutlierHandling::Keep)
                        .then(|| register_solution(problem_ref.poses(), campaign.points()))
                        .flatten()
                };
                let ((identifiability, uncertainty), registered) = rayon::join(analyse, register);
                let point_sensitivities = problem.take_point_sensitivities(&geometry);
                let solution = Solution {
                    geometry,
                    model_distances: add(&residuals, problem.measured()),
                    identifiability,
                    uncertainty,
                    report: result.report,
                    poses: problem.poses().to_vec(),
                    point_sensitivities,
                    registered,
                };
                (solution, problem.measured().to_vec())
            }
            Self::Streamed(problem) => {
                let (m, n) = (problem.residual_count(), problem.parameter_count());
                let mut workspace = NormalEquationsWorkspace::new(m, n);
                let result = levenberg_marquardt_normal_equations(
                    problem,
                    &x0,
                    &options.solver,
                    &mut workspace,
                );
                let geometry = identified(&result.x)?;
                // The solver's last linearisation is at its result, so this is normally the
                // memo; it also puts the poses of the solution in place.
                let (mut jtj, mut jtr) = (Mat::<f64>::zeros(n, n), vec![0.0; n]);
                // With a robust loss these are the corrected (IRLS-weighted) normal
                // equations, and the noise is estimated from the weighted residuals.
                let Ok(cost) = problem.normal_equations(&result.x, jtj.as_mut(), &mut jtr) else {
                    return Err(self.failure(Stage::Solution, "the identified geometry", campaign));
                };
                let sum_of_squares = if options.solver.loss.is_squared() {
                    cost
                } else {
                    problem.weighted_sum_of_squares()
                };
                let (identifiability, uncertainty) = analyse_solution_normal_propagated(
                    jtj.as_ref(),
                    m,
                    sum_of_squares,
                    &problem.point_noise(),
                    &selection.columns(),
                    &geometry,
                    rcond,
                );
                let solution = Solution {
                    geometry,
                    model_distances: problem.model_distances(),
                    identifiability,
                    uncertainty,
                    report: result.report,
                    poses: problem.poses().to_vec(),
                    point_sensitivities: None,
                    registered: None,
                };
                (solution, problem.measured_distances())
            }
        };
        Ok(Identification::new(
            before,
            selection,
            pairs.to_vec(),
            measured,
            solution,
        ))
    }
}

/// `residuals + measured`: the model distances of a residual vector.
fn add(residuals: &[f64], measured: &[f64]) -> Vec<f64> {
    residuals.iter().zip(measured).map(|(r, d)| r + d).collect()
}

/// [`identify_distances`] when the nominal assembles every row.
fn assembled(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    nominal_poses: Vec<Pose>,
) -> Result<Identification, IdentifyError> {
    let mut at_nominal = Engine::new(nominal, campaign, nominal_poses.clone(), pairs, options);
    // The state at the nominal and the first stage both start from the nominal poses: they
    // run side by side. The first stage is not used when the checks at the nominal refuse the
    // job.
    let (before, first_stage) = match options.start {
        Start::Nominal => (at_nominal.before(nominal, campaign, options)?, None),
        Start::Inverse => {
            let (before, stage) = rayon::join(
                || at_nominal.before(nominal, campaign, options),
                || inverse_start(nominal, campaign, options, &nominal_poses),
            );
            (before?, Some(stage))
        }
    };
    let (first, inverse_stage) = match first_stage {
        Some((Some((geometry, poses)), stage)) => (
            Engine::with_buffer(
                &geometry,
                campaign,
                poses,
                pairs,
                options,
                at_nominal.into_buffer(),
            )
            .solve(&geometry, &before, campaign, pairs, options),
            Some(stage),
        ),
        Some((None, stage)) => (
            at_nominal.solve(nominal, &before, campaign, pairs, options),
            Some(stage),
        ),
        None => (
            at_nominal.solve(nominal, &before, campaign, pairs, options),
            None,
        ),
    };
    let first = first.map(|mut result| {
        result.inverse_stage = inverse_stage.clone();
        result
    });
    // The distances of a few pairs can be fitted by a geometry that puts the points in the
    // wrong places. The measured points themselves tell: registered onto the model's points
    // they must fit about as well as the distances do. When they do not (or the first solve
    // failed), restart from the position-based identification, which uses every coordinate,
    // and keep the better of the two optima.
    let Some(reason) = suspicion(&first, campaign.points(), "the solve")
        .or_else(|| misfits_left(inverse_stage.as_ref()))
    else {
        return first;
    };
    let second = identify_positions(nominal, campaign, pairs, options)
        .ok()
        .and_then(|positions| {
            let start = positions.identification;
            Engine::new(&start.geometry, campaign, start.poses, pairs, options)
                .solve(&start.geometry, &before, campaign, pairs, options)
                .ok()
        })
        .map(|mut second| {
            second.inverse_stage = inverse_stage;
            second
        });
    Identification::keep_better(first, second, reason)
}

/// The options of the inverse stage of a two-stage identification.
fn inverse_stage_options(options: &IdentifyOptions) -> IdentifyOptions {
    // The selected defects too: the IKM residuals model the parallelograms, so the distance
    // solve that follows starts near them.
    let mut stage = options.clone();
    stage.solver.max_iterations = options
        .solver
        .max_iterations
        .saturating_mul(INVERSE_STAGE_ITERATION_FACTOR);
    stage.solver.ftol = options.solver.ftol.max(INVERSE_STAGE_TOLERANCE);
    stage.solver.xtol = options.solver.xtol.max(INVERSE_STAGE_TOLERANCE);
    stage
}

/// What the inverse stage found, as the summary of an identification.
fn stage_summary(fit: &super::inverse::InverseFit, not_used: Option<String>) -> InverseStage {
    InverseStage {
        termination: fit.report.termination,
        iterations: fit.report.iterations,
        before: fit.before,
        after: fit.after,
        excluded: fit.excluded.clone(),
        not_used,
    }
}

/// The inverse formulation from the nominal, and the poses of its estimate assembled by the
/// FKM under the estimated geometry (each started from the registered tracker point and theta
/// of its row, so it lands in the assembly mode the measurement saw).
#[allow(clippy::type_complexity)]
fn inverse_start(
    nominal: &Geometry,
    campaign: &Campaign,
    options: &IdentifyOptions,
    nominal_poses: &[Pose],
) -> (Option<(Geometry, Vec<Pose>)>, InverseStage) {
    let fit = match fit_inverse(
        nominal,
        campaign,
        &inverse_stage_options(options),
        nominal_poses.iter().copied().map(Ok).collect(),
        false,
        Stage::InverseStage,
    ) {
        Ok(fit) => fit,
        Err(e) => {
            return (
                None,
                InverseStage {
                    termination: Termination::InitialEvaluationFailed,
                    iterations: 0,
                    before: super::ResidualStats::of(&[]),
                    after: super::ResidualStats::of(&[]),
                    excluded: Vec::new(),
                    not_used: Some(format!("the inverse stage failed: {e}")),
                },
            );
        }
    };
    if !fit.report.termination.converged() {
        let reason = format!(
            "the inverse stage did not converge ({})",
            fit.report.termination.describe()
        );
        return (None, stage_summary(&fit, Some(reason)));
    }
    let poses: Result<Vec<Pose>, (usize, ModelError)> = fit
        .assemble_each(campaign)
        .into_iter()
        .enumerate()
        .map(|(k, pose)| pose.map_err(|e| (k, e)))
        .collect();
    match poses {
        Ok(poses) => {
            let stage = stage_summary(&fit, None);
            (Some((fit.geometry, poses)), stage)
        }
        Err((row, source)) => {
            let error = IdentifyError::RowFailed {
                stage: Stage::InverseStage,
                geometry: "the inverse stage's geometry",
                row,
                id: campaign.id(row),
                failure: Box::new(RowFailure::Model(source)),
            };
            (None, stage_summary(&fit, Some(error.to_string())))
        }
    }
}

/// Why a result looks wrong, if it does: it failed, did not converge, or the measured points
/// registered onto its model's points fit far worse than its distances.
fn suspicion(
    result: &Result<Identification, IdentifyError>,
    points: &[[f64; 3]],
    what: &str,
) -> Option<String> {
    let result = match result {
        Ok(result) => result,
        Err(e) => return Some(format!("{what} failed ({e})")),
    };
    if !result.report.termination.converged() {
        return Some(format!(
            "{what} did not converge ({})",
            result.report.termination.describe()
        ));
    }
    let used: Vec<usize> = (0..points.len())
        .filter(|&k| result.poses[k].x.is_finite())
        .collect();
    let model: Vec<[f64; 3]> = used.iter().map(|&k| result.poses[k].position()).collect();
    let measured: Vec<[f64; 3]> = used.iter().map(|&k| points[k]).collect();
    let registration = register_points(&model, &measured).ok()?;
    let distance_rms = result.after.rms_mm.max(1e-3);
    (registration.rms_mm > RESTART_RATIO * distance_rms).then(|| {
        format!(
            "the measured points fit the identified model with rms {:.4} mm after registration, against {:.4} mm for the distances",
            registration.rms_mm, result.after.rms_mm
        )
    })
}

/// Why a result that looks fine may still sit in a wrong basin: the inverse stage that started
/// it left rows that fit far worse than the others. In a campaign without blunders that is the
/// mark of a stage-1 estimate in a wrong minimum, from which the distance solve can converge
/// to a wrong minimum too; a second route costs a second solve.
fn misfits_left(stage: Option<&InverseStage>) -> Option<String> {
    let stage = stage?;
    let misfits: Vec<&ExcludedRow> = stage
        .excluded
        .iter()
        .filter(|row| row.kind == Exclusion::Misfit)
        .collect();
    let first = misfits.first()?;
    Some(format!(
        "the inverse stage left {} rows that fit far worse than the others (the first, {})",
        misfits.len(),
        crate::error::row_label(first.index, &first.id)
    ))
}

/// [`identify_distances`] (two-stage) when the nominal cannot assemble some rows. The inverse
/// stage needs no FKM of those rows; the distance solve then starts from its estimate and
/// uses every row that estimate assembles. The rest are excluded and listed, with the pairs
/// that touch them. The state before is that of the nominal over the pairs it can evaluate.
fn partly_assembled(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    nominal_poses: Vec<Result<Pose, ModelError>>,
) -> Result<Identification, IdentifyError> {
    let n = options.selection.len();
    let unassembled: Vec<usize> = (0..campaign.len())
        .filter(|&k| nominal_poses[k].is_err())
        .collect();
    let first = unassembled[0];
    let describe_first = || {
        format!(
            "{} of {} measurements cannot be assembled by the nominal geometry (the first, {}: {})",
            unassembled.len(),
            campaign.len(),
            crate::error::row_label(first, &campaign.id(first)),
            nominal_poses[first]
                .as_ref()
                .err()
                .map(ToString::to_string)
                .unwrap_or_default()
        )
    };
    let fit = fit_inverse(
        nominal,
        campaign,
        &inverse_stage_options(options),
        nominal_poses.clone(),
        false,
        Stage::InverseStage,
    )?;
    // Even an inverse stage that ran out of iterations is a better start than the nominal,
    // which cannot start those rows at all: the distance solve judges it (its termination is
    // in `inverse_stage`).
    let mut used = Vec::with_capacity(campaign.len());
    let mut start_poses = Vec::with_capacity(campaign.len());
    let mut excluded = Vec::new();
    for (k, pose) in fit.assemble_each(campaign).into_iter().enumerate() {
        match pose {
            Ok(pose) => {
                used.push(k);
                start_poses.push(pose);
            }
            Err(e) => excluded.push(ExcludedRow {
                index: k,
                id: campaign.id(k),
                kind: Exclusion::NotAssembled,
                reason: match &nominal_poses[k] {
                    Err(nominal_error) => format!(
                        "neither the nominal ({nominal_error}) nor the inverse stage's estimate ({e}) assembles it"
                    ),
                    Ok(_) => format!("the inverse stage's estimate does not assemble it ({e})"),
                },
            }),
        }
    }
    let sub = SubCampaign::of(campaign, &used, pairs);
    if sub.pairs.len() < n {
        return Err(IdentifyError::TooFewPairsLeft {
            stage: Stage::Distances,
            left: sub.pairs.len(),
            pairs: pairs.len(),
            parameters: n,
            why: format!(
                "{}, and {} cannot be assembled by the inverse stage's estimate either",
                describe_first(),
                excluded.len()
            ),
        });
    }
    sub.campaign.check_pairs(&sub.pairs, n)?;

    // Before: the nominal over the rows it assembles, among those used.
    let at_nominal: Vec<usize> = (0..used.len())
        .filter(|&j| nominal_poses[used[j]].is_ok())
        .collect();
    let nominal_sub = SubCampaign::of(&sub.campaign, &at_nominal, &sub.pairs);
    if nominal_sub.pairs.len() < n {
        return Err(IdentifyError::TooFewRows {
            stage: Stage::Nominal,
            usable: at_nominal.len(),
            total: campaign.len(),
            needed: n,
            why: format!(
                "{}: only {} pairs are left between rows it assembles, too few to judge the nominal by",
                describe_first(),
                nominal_sub.pairs.len()
            ),
        });
    }
    let nominal_start: Vec<Pose> = at_nominal
        .iter()
        .filter_map(|&j| nominal_poses[used[j]].clone().ok())
        .collect();
    let over_assembled = Engine::new(
        nominal,
        &nominal_sub.campaign,
        nominal_start.clone(),
        &nominal_sub.pairs,
        options,
    )
    .before(nominal, &nominal_sub.campaign, options)?;
    let mut model_distances = vec![f64::NAN; sub.pairs.len()];
    for (d, &p) in over_assembled
        .model_distances
        .iter()
        .zip(&nominal_sub.kept_pairs)
    {
        model_distances[p] = *d;
    }
    let before = Before {
        model_distances,
        ..over_assembled
    };
    let stage = stage_summary(&fit, None);
    let solve_from = |geometry: &Geometry, poses: Vec<Pose>| {
        Engine::new(geometry, &sub.campaign, poses, &sub.pairs, options).solve(
            geometry,
            &before,
            &sub.campaign,
            &sub.pairs,
            options,
        )
    };
    let first = solve_from(&fit.geometry, start_poses);
    // A stage-1 estimate in a wrong minimum (seen: every theta 0.78 times the true one) leads
    // the distance solve astray. The nested solve from the nominal over the rows it assembles
    // is a second, independent route: when the first result looks wrong, its geometry starts
    // the distance solve over every used row again, and the better optimum is kept.
    let mut result = match suspicion(
        &first,
        sub.campaign.points(),
        "the solve from the inverse stage's estimate",
    )
    .or_else(|| misfits_left(Some(&stage)))
    {
        None => first?,
        Some(reason) => {
            let nested = IdentifyOptions {
                start: Start::Nominal,
                ..options.clone()
            };
            let second = assembled(
                nominal,
                &nominal_sub.campaign,
                &nominal_sub.pairs,
                &nested,
                nominal_start,
            )
            .ok()
            .filter(|r| r.report.termination.converged())
            .and_then(|r| {
                let model = r.geometry.kinematics();
                let poses: Option<Vec<Pose>> = sub
                    .campaign
                    .joints()
                    .iter()
                    .map(|q| model.fkm_cold(q).ok())
                    .collect();
                poses.and_then(|poses| solve_from(&r.geometry, poses).ok())
            });
            Identification::keep_better(first, second, reason)?
        }
    };
    // Back to the campaign's row numbers.
    let mut poses = vec![NAN_POSE; campaign.len()];
    for (j, &k) in used.iter().enumerate() {
        poses[k] = result.poses[j];
    }
    result.poses = poses;
    if let Some(sensitivities) = result.point_sensitivities.as_mut() {
        sensitivities.renumber(&used);
    }
    if let Some(registered) = result.registered.as_mut() {
        registered.renumber(&used);
    }
    result.pairs = sub.kept_pairs.iter().map(|&p| pairs[p]).collect();
    result.inverse_stage = Some(stage);
    result.dropped_pairs = pairs.len() - result.pairs.len();
    result.excluded = excluded;
    Ok(result)
}
