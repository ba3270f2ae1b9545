//! Distance-based identification (eq. 19), end to end: start-up FKM, identifiability at the
//! nominal, Levenberg-Marquardt, and the analysis at the optimum.

use faer::Mat;
use par4_model::{Geometry, Joints, ModelError, Pose};

use crate::distances::{DistanceProblem, fkm_each};
use crate::identifiability::{
    DEFAULT_RANK_RCOND, Identifiability, Uncertainty, analyse_identifiability, analyse_solution,
};
use crate::positions::identify_positions;
use crate::solver::{LeastSquaresProblem, LmOptions, LmReport, levenberg_marquardt};
use crate::streamed::StreamedDistanceProblem;
use crate::{IdentifyError, ParameterSelection};

/// Options of an identification.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyOptions {
    /// The parameters to identify (default: the paper's 22).
    pub selection: ParameterSelection,
    /// Solver tolerances. `allow_rank_deficient` there decides whether a rank-deficient
    /// selection is refused (the default) or solved with minimum-norm steps.
    pub solver: LmOptions,
    /// Relative singular-value threshold for the rank of the scaled Jacobian.
    pub rank_rcond: f64,
    /// Dense Jacobian or streamed normal equations for the distance problem (default
    /// [`DistanceSolver::Auto`]).
    pub distance_solver: DistanceSolver,
    /// Where the distance solve starts (default: from the inverse formulation's estimate).
    pub start: Start,
}

/// The starting point of the distance-based identification.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Start {
    /// Two stages: the inverse (IKM-residual) formulation from the nominal, whose residuals are
    /// closed form and have no assembly mode to lose, then the distance solve from its
    /// estimate. Falls back to the nominal when the first stage fails.
    #[default]
    Inverse,
    /// The nested distance solve straight from the nominal, as in the paper.
    Nominal,
}

/// What the first (inverse) stage of a two-stage identification did.
#[derive(Debug, Clone, PartialEq)]
pub struct InverseStage {
    /// Why the stage stopped.
    pub termination: crate::solver::Termination,
    /// Its iterations.
    pub iterations: usize,
    /// Arm-weighted joint residuals before and after (mm).
    pub before: ResidualStats,
    /// The same after.
    pub after: ResidualStats,
    /// Rows the stage could not use, with the reason.
    pub excluded: Vec<crate::ExcludedRow>,
    /// None when its estimate started the distance solve; otherwise why it did not (the
    /// distance solve then started from the nominal).
    pub not_used: Option<String>,
}

/// How [`identify_distances`] evaluates its linearisations.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum DistanceSolver {
    /// [`DistanceSolver::Streamed`] when the dense Jacobian would have more than
    /// [`STREAMED_JACOBIAN_ENTRIES`] entries, else [`DistanceSolver::Dense`].
    #[default]
    Auto,
    /// The pairs x parameters Jacobian, compressed by QR or through its Gram matrix.
    Dense,
    /// `J^T J` and `J^T r` accumulated pair by pair on the current rayon pool, never storing
    /// J: O(points + parameters^2) memory in the solver (see `docs/identification.md`).
    Streamed,
}

/// Dense Jacobians above this many entries (32 MiB; the dense path keeps two of them plus a QR
/// copy when the Gram spectrum is rejected) are replaced by streamed normal equations under
/// [`DistanceSolver::Auto`]: all pairs of about 620 points for the paper's 22 parameters.
/// Below it the dense path is as fast and resolves rank decisions more finely.
pub const STREAMED_JACOBIAN_ENTRIES: usize = 1 << 22;

impl DistanceSolver {
    fn streams(self, pairs: usize, parameters: usize) -> bool {
        match self {
            Self::Auto => pairs.saturating_mul(parameters) > STREAMED_JACOBIAN_ENTRIES,
            Self::Dense => false,
            Self::Streamed => true,
        }
    }
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            selection: ParameterSelection::paper_default(),
            solver: LmOptions {
                rank_rcond: DEFAULT_RANK_RCOND,
                ..LmOptions::default()
            },
            rank_rcond: DEFAULT_RANK_RCOND,
            distance_solver: DistanceSolver::Auto,
            start: Start::default(),
        }
    }
}

/// Summary statistics of a set of residuals (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResidualStats {
    /// Root mean square.
    pub rms_mm: f64,
    /// Largest absolute value.
    pub max_mm: f64,
    /// Mean (signed).
    pub mean_mm: f64,
}

impl ResidualStats {
    /// The statistics of `residuals` (zeros for an empty slice).
    pub fn of(residuals: &[f64]) -> Self {
        if residuals.is_empty() {
            return Self {
                rms_mm: 0.0,
                max_mm: 0.0,
                mean_mm: 0.0,
            };
        }
        let n = residuals.len() as f64;
        Self {
            rms_mm: (residuals.iter().map(|r| r * r).sum::<f64>() / n).sqrt(),
            max_mm: residuals.iter().fold(0.0_f64, |m, r| m.max(r.abs())),
            mean_mm: residuals.iter().sum::<f64>() / n,
        }
    }
}

/// The outcome of an identification. A run that did not converge is still an `Identification`:
/// `report.termination` says why it stopped.
#[derive(Debug, Clone)]
pub struct Identification {
    /// The starting geometry.
    pub nominal: Geometry,
    /// The identified geometry (the nominal with the selected parameters replaced).
    pub geometry: Geometry,
    /// The identified parameters.
    pub selection: ParameterSelection,
    /// The pairs of measurement rows.
    pub pairs: Vec<(usize, usize)>,
    /// D^r: distances between the measured points.
    pub measured_distances: Vec<f64>,
    /// D^n under the nominal geometry (NaN for a pair with a row the nominal cannot assemble;
    /// `before` is then over the other pairs).
    pub model_distances_before: Vec<f64>,
    /// D^n under the identified geometry.
    pub model_distances_after: Vec<f64>,
    /// Statistics of D^n - D^r before.
    pub before: ResidualStats,
    /// Statistics of D^n - D^r after.
    pub after: ResidualStats,
    /// Identifiability at the nominal.
    pub identifiability_before: Identifiability,
    /// Identifiability at the solution.
    pub identifiability_after: Identifiability,
    /// Standard deviations and correlations at the solution.
    pub uncertainty: Uncertainty,
    /// The solver's report.
    pub report: LmReport,
    /// Poses of every measurement under the identified geometry.
    pub poses: Vec<Pose>,
    /// Set when the solve from the nominal looked wrong and a restart from the position-based
    /// solution was tried.
    pub restart: Option<Restart>,
    /// The first stage of a two-stage identification ([`Start::Inverse`]).
    pub inverse_stage: Option<InverseStage>,
    /// Rows no geometry along the way could assemble (neither the nominal nor the estimate
    /// that started the solve), with the reason: they are in no pair, and their `poses` are
    /// NaN. Empty when every row was used.
    pub excluded: Vec<crate::ExcludedRow>,
    /// Pairs left out because they touch an excluded row (`pairs` holds the others).
    pub dropped_pairs: usize,
}

impl Identification {
    /// Sum of squared distance residuals at the solution (mm^2).
    pub fn sum_of_squares(&self) -> f64 {
        self.model_distances_after
            .iter()
            .zip(&self.measured_distances)
            .map(|(n, r)| (n - r).powi(2))
            .sum()
    }
}

/// Checks the inputs of an identification.
pub(crate) fn validate_inputs(
    joints: &[Joints],
    points: &[[f64; 3]],
    pairs: &[(usize, usize)],
    residuals_per_pair: usize,
    parameters: usize,
) -> Result<(), IdentifyError> {
    if joints.len() != points.len() {
        return Err(IdentifyError::Invalid(format!(
            "{} joint readings but {} measured points",
            joints.len(),
            points.len()
        )));
    }
    // The formulations that use every point (positions, inverse) would otherwise carry a NaN
    // into the registration of the tracker frame and lose every row with it.
    for (k, (q, p)) in joints.iter().zip(points).enumerate() {
        if !(q.0.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite())) {
            return Err(IdentifyError::Invalid(format!(
                "measurement {k}: joints {:?} (rad) and point {p:?} (mm) must be finite numbers",
                q.0
            )));
        }
    }
    for (k, &(a, b)) in pairs.iter().enumerate() {
        if a >= points.len() || b >= points.len() || a == b {
            return Err(IdentifyError::Invalid(format!(
                "pair {k} = ({a}, {b}) is not a pair of distinct rows among {} measurements",
                points.len()
            )));
        }
        // Finite coordinates beyond about 1e154 mm overflow when squared: the residuals could
        // not be evaluated, and the solver would report that as a numerical failure.
        if !crate::distances::distance(points[a], points[b]).is_finite() {
            return Err(IdentifyError::Invalid(format!(
                "pair {k} = ({a}, {b}): the distance between the measured points is not a \
                 finite number of mm (coordinates {:?} and {:?})",
                points[a], points[b]
            )));
        }
    }
    let residuals = pairs.len() * residuals_per_pair;
    if residuals < parameters {
        return Err(IdentifyError::TooFewResiduals {
            residuals,
            parameters,
        });
    }
    Ok(())
}

/// Identifies the selected parameters from distances between measured points (eq. 19).
///
/// `joints[i]` are the joint readings of measurement i and `points[i]` the point B'0 measured by
/// the tracker in its own frame, which is never needed. `ids` (may be empty) name measurements
/// in error messages.
pub fn identify_distances(
    nominal: &Geometry,
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    let n = options.selection.len();
    validate_inputs(joints, points, pairs, 1, n)?;
    let nominal_poses = fkm_each(nominal, joints);
    let first_failure = nominal_poses
        .iter()
        .enumerate()
        .find_map(|(k, pose)| pose.as_ref().err().map(|e| (k, e.clone())));
    if let Some((first, source)) = first_failure {
        return match options.start {
            // The nested solve follows every row from its pose under the nominal.
            Start::Nominal => Err(IdentifyError::Model {
                index: first,
                id: ids.get(first).cloned().flatten(),
                source,
            }),
            Start::Inverse => identify_partly_assembled(
                nominal,
                joints,
                points,
                ids,
                pairs,
                options,
                nominal_poses,
            ),
        };
    }
    let start: Vec<Pose> = nominal_poses.into_iter().flatten().collect();
    identify_assembled(nominal, joints, points, ids, pairs, options, start)
}

/// [`identify_distances`] when the nominal assembles every row.
fn identify_assembled(
    nominal: &Geometry,
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    start: Vec<Pose>,
) -> Result<Identification, IdentifyError> {
    let selection = &options.selection;
    let n = selection.len();
    let nominal_poses = start.clone();
    let x0 = selection.extract(nominal);
    let streamed = options.distance_solver.streams(pairs.len(), n);
    let mut jacobian = Mat::<f64>::zeros(0, 0);
    // The two-stage start (run after the checks at the nominal, which may refuse the job).
    let mut inverse_stage = None;
    let mut first_stage = || match options.start {
        Start::Nominal => None,
        Start::Inverse => {
            let (start, stage) =
                inverse_start(nominal, joints, points, ids, options, &nominal_poses);
            inverse_stage = Some(stage);
            start
        }
    };
    let (before, first) = if streamed {
        let mut problem =
            StreamedDistanceProblem::new(nominal, selection, joints, start, pairs, points);
        let before = crate::streamed::before(&mut problem, &x0, nominal, options)?;
        let first = match first_stage() {
            Some((geometry, poses)) => {
                let problem = StreamedDistanceProblem::new(
                    &geometry, selection, joints, poses, pairs, points,
                );
                let x1 = selection.extract(&geometry);
                crate::streamed::solve_and_finish(problem, &x1, &before, pairs, options)
            }
            None => crate::streamed::solve_and_finish(problem, &x0, &before, pairs, options),
        };
        (before, first)
    } else {
        let mut problem = DistanceProblem::new(nominal, selection, joints, start, pairs, points);
        jacobian = Mat::<f64>::zeros(pairs.len(), n);
        let before = before_dense(&mut problem, &x0, nominal, options, &mut jacobian)?;

        let first = match first_stage() {
            Some((geometry, poses)) => {
                let problem =
                    DistanceProblem::new(&geometry, selection, joints, poses, pairs, points);
                let x1 = selection.extract(&geometry);
                solve_and_finish(problem, &x1, &before, options, &mut jacobian)
            }
            None => solve_and_finish(problem, &x0, &before, options, &mut jacobian),
        };
        (before, first)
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
    let suspicion = match &first {
        Ok(result) => suspicious_fit(result, points),
        Err(e) => Some(format!("the solve from the nominal failed ({e})")),
    };
    let Some(reason) = suspicion else {
        return first;
    };
    let Ok(positions) = identify_positions(nominal, joints, points, ids, pairs, options) else {
        return first;
    };
    let start_geometry = positions.identification.geometry;
    let restart_x0 = selection.extract(&start_geometry);
    let start_poses = positions.identification.poses.clone();
    drop(positions);
    let restarted = if streamed {
        let problem = StreamedDistanceProblem::new(
            &start_geometry,
            selection,
            joints,
            start_poses,
            pairs,
            points,
        );
        crate::streamed::solve_and_finish(problem, &restart_x0, &before, pairs, options)
    } else {
        let problem = DistanceProblem::new(
            &start_geometry,
            selection,
            joints,
            start_poses,
            pairs,
            points,
        );
        solve_and_finish(problem, &restart_x0, &before, options, &mut jacobian)
    };
    let first_ss = first
        .as_ref()
        .map_or(f64::INFINITY, Identification::sum_of_squares);
    match restarted {
        Ok(mut second) if second.sum_of_squares() < first_ss => {
            second.inverse_stage = inverse_stage;
            second.restart = Some(Restart {
                reason,
                first_sum_of_squares: first_ss,
                kept_restart: true,
            });
            Ok(second)
        }
        _ => first.map(|mut result| {
            result.restart = Some(Restart {
                reason,
                first_sum_of_squares: first_ss,
                kept_restart: false,
            });
            result
        }),
    }
}

/// The state at the nominal of a dense problem built at the nominal: distances, residual
/// statistics and identifiability (a rank-deficient selection is refused here, before the
/// solve, unless allowed). Leaves the Jacobian at the nominal in `jacobian`.
fn before_dense(
    problem: &mut DistanceProblem<'_>,
    x0: &[f64],
    nominal: &Geometry,
    options: &IdentifyOptions,
    jacobian: &mut Mat<f64>,
) -> Result<Before, IdentifyError> {
    let mut residuals_before = vec![0.0; problem.residual_count()];
    problem.residuals(x0, &mut residuals_before).map_err(|_| {
        IdentifyError::Invalid(
            "the nominal geometry cannot be evaluated at the measured joints".into(),
        )
    })?;
    problem
        .jacobian(x0, jacobian.as_mut())
        .map_err(|_| IdentifyError::Invalid("a pose of the nominal geometry is singular".into()))?;
    let identifiability = analyse_identifiability(
        jacobian.as_ref(),
        &options.selection.columns(),
        nominal,
        options.rank_rcond,
    );
    identifiability.refuse_unless(options.solver.allow_rank_deficient)?;
    Ok(Before {
        nominal: *nominal,
        model_distances: problem_distances(&residuals_before, problem.measured()),
        stats: ResidualStats::of(&residuals_before),
        identifiability,
    })
}

/// The rows, points, ids and pairs of a campaign restricted to `rows` (in order), the pairs
/// renumbered, and the original index of each kept pair.
struct SubCampaign {
    joints: Vec<Joints>,
    points: Vec<[f64; 3]>,
    ids: Vec<Option<String>>,
    pairs: Vec<(usize, usize)>,
    kept_pairs: Vec<usize>,
}

impl SubCampaign {
    fn of(
        rows: &[usize],
        joints: &[Joints],
        points: &[[f64; 3]],
        ids: &[Option<String>],
        pairs: &[(usize, usize)],
    ) -> Self {
        let mut renumbered = vec![usize::MAX; joints.len()];
        for (j, &k) in rows.iter().enumerate() {
            renumbered[k] = j;
        }
        let (mut kept_pairs, mut sub_pairs) = (Vec::new(), Vec::new());
        for (p, &(a, b)) in pairs.iter().enumerate() {
            let (ja, jb) = (renumbered[a], renumbered[b]);
            if ja != usize::MAX && jb != usize::MAX {
                kept_pairs.push(p);
                sub_pairs.push((ja, jb));
            }
        }
        Self {
            joints: rows.iter().map(|&k| joints[k]).collect(),
            points: rows.iter().map(|&k| points[k]).collect(),
            ids: rows
                .iter()
                .map(|&k| ids.get(k).cloned().flatten())
                .collect(),
            pairs: sub_pairs,
            kept_pairs,
        }
    }
}

/// [`identify_distances`] (two-stage) when the nominal cannot assemble some rows. The inverse
/// stage needs no FKM of those rows; the distance solve then starts from its estimate and
/// uses every row that estimate assembles. The rest are excluded and listed, with the pairs
/// that touch them. The state before is that of the nominal over the pairs it can evaluate.
fn identify_partly_assembled(
    nominal: &Geometry,
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    nominal_poses: Vec<Result<Pose, ModelError>>,
) -> Result<Identification, IdentifyError> {
    let selection = &options.selection;
    let n = selection.len();
    let unassembled: Vec<usize> = (0..joints.len())
        .filter(|&k| nominal_poses[k].is_err())
        .collect();
    let first = unassembled[0];
    let describe_first = || {
        let id = ids.get(first).cloned().flatten();
        format!(
            "{} of {} measurements cannot be assembled by the nominal geometry (the first, measurement {first}{}: {})",
            unassembled.len(),
            joints.len(),
            id.map(|id| format!(" (`{id}`)")).unwrap_or_default(),
            nominal_poses[first]
                .as_ref()
                .err()
                .map(ToString::to_string)
                .unwrap_or_default()
        )
    };
    let inverse = crate::inverse::identify_inverse_from(
        nominal,
        joints,
        points,
        ids,
        &inverse_stage_options(options),
        crate::LinearSolver::Schur,
        nominal_poses.clone(),
    )
    .map_err(|e| {
        IdentifyError::Invalid(format!(
            "{}, and the inverse stage, which could have started the solve elsewhere, failed: {e}",
            describe_first()
        ))
    })?;
    // Even an inverse stage that ran out of iterations is a better start than the nominal,
    // which cannot start those rows at all: the distance solve judges it (its termination is
    // in `inverse_stage`).
    let mut used = Vec::with_capacity(joints.len());
    let mut start_poses = Vec::with_capacity(joints.len());
    let mut excluded = Vec::new();
    for (k, pose) in inverse.assemble_each(joints).into_iter().enumerate() {
        match pose {
            Ok(pose) => {
                used.push(k);
                start_poses.push(pose);
            }
            Err(e) => excluded.push(crate::ExcludedRow {
                index: k,
                id: ids.get(k).cloned().flatten(),
                reason: match &nominal_poses[k] {
                    Err(nominal_error) => format!(
                        "neither the nominal ({nominal_error}) nor the inverse stage's estimate ({e}) assembles it"
                    ),
                    Ok(_) => format!("the inverse stage's estimate does not assemble it ({e})"),
                },
            }),
        }
    }
    let sub = SubCampaign::of(&used, joints, points, ids, pairs);
    validate_inputs(&sub.joints, &sub.points, &sub.pairs, 1, n)?;
    let streamed = options.distance_solver.streams(sub.pairs.len(), n);

    // Before: the nominal over the rows it assembles, among those used.
    let at_nominal: Vec<usize> = (0..used.len())
        .filter(|&j| nominal_poses[used[j]].is_ok())
        .collect();
    let nominal_sub = SubCampaign::of(&at_nominal, &sub.joints, &sub.points, &sub.ids, &sub.pairs);
    if nominal_sub.pairs.len() < n {
        return Err(IdentifyError::Invalid(format!(
            "{}: only {} pairs are left between rows it assembles, too few to judge the nominal by",
            describe_first(),
            nominal_sub.pairs.len()
        )));
    }
    let nominal_start: Vec<Pose> = at_nominal
        .iter()
        .filter_map(|&j| nominal_poses[used[j]].clone().ok())
        .collect();
    let x0 = selection.extract(nominal);
    let before_over_assembled = if streamed {
        let mut problem = StreamedDistanceProblem::new(
            nominal,
            selection,
            &nominal_sub.joints,
            nominal_start.clone(),
            &nominal_sub.pairs,
            &nominal_sub.points,
        );
        crate::streamed::before(&mut problem, &x0, nominal, options)?
    } else {
        let mut problem = DistanceProblem::new(
            nominal,
            selection,
            &nominal_sub.joints,
            nominal_start.clone(),
            &nominal_sub.pairs,
            &nominal_sub.points,
        );
        let mut jacobian = Mat::<f64>::zeros(nominal_sub.pairs.len(), n);
        before_dense(&mut problem, &x0, nominal, options, &mut jacobian)?
    };
    let mut model_distances = vec![f64::NAN; sub.pairs.len()];
    for (d, &p) in before_over_assembled
        .model_distances
        .iter()
        .zip(&nominal_sub.kept_pairs)
    {
        model_distances[p] = *d;
    }
    let before = Before {
        model_distances,
        ..before_over_assembled
    };

    let stage = InverseStage {
        termination: inverse.report.termination,
        iterations: inverse.report.iterations,
        before: inverse.before,
        after: inverse.after,
        excluded: inverse.excluded.clone(),
        not_used: None,
    };
    let solve_from = |geometry: &Geometry, poses: Vec<Pose>| {
        let x1 = selection.extract(geometry);
        if streamed {
            let problem = StreamedDistanceProblem::new(
                geometry,
                selection,
                &sub.joints,
                poses,
                &sub.pairs,
                &sub.points,
            );
            crate::streamed::solve_and_finish(problem, &x1, &before, &sub.pairs, options)
        } else {
            let problem = DistanceProblem::new(
                geometry,
                selection,
                &sub.joints,
                poses,
                &sub.pairs,
                &sub.points,
            );
            let mut jacobian = Mat::<f64>::zeros(sub.pairs.len(), n);
            solve_and_finish(problem, &x1, &before, options, &mut jacobian)
        }
    };
    let first = solve_from(&inverse.geometry, start_poses);
    // A stage-1 estimate in a wrong minimum (seen: every theta 0.78 times the true one) leads
    // the distance solve astray. The nested solve from the nominal over the rows it assembles
    // is a second, independent route: when the first result looks wrong, its geometry starts
    // the distance solve over every used row again, and the better optimum is kept.
    let suspicion = match &first {
        Ok(result) => suspicious_fit(result, &sub.points),
        Err(e) => Some(format!(
            "the solve from the inverse stage's estimate failed ({e})"
        )),
    };
    let mut result = match suspicion {
        None => first?,
        Some(reason) => {
            let nested = IdentifyOptions {
                start: Start::Nominal,
                ..options.clone()
            };
            let second = identify_assembled(
                nominal,
                &nominal_sub.joints,
                &nominal_sub.points,
                &nominal_sub.ids,
                &nominal_sub.pairs,
                &nested,
                nominal_start,
            )
            .ok()
            .filter(|r| r.report.termination.converged())
            .and_then(|r| {
                let model = r.geometry.kinematics();
                let poses: Option<Vec<Pose>> =
                    sub.joints.iter().map(|q| model.fkm_cold(q).ok()).collect();
                poses.and_then(|poses| solve_from(&r.geometry, poses).ok())
            });
            let first_ss = first
                .as_ref()
                .map_or(f64::INFINITY, Identification::sum_of_squares);
            match second {
                Some(mut second) if second.sum_of_squares() < first_ss => {
                    second.restart = Some(Restart {
                        reason,
                        first_sum_of_squares: first_ss,
                        kept_restart: true,
                    });
                    second
                }
                _ => {
                    let mut first = first?;
                    first.restart = Some(Restart {
                        reason,
                        first_sum_of_squares: first_ss,
                        kept_restart: false,
                    });
                    first
                }
            }
        }
    };
    // Back to the campaign's row numbers.
    let nan_pose = Pose::new(f64::NAN, f64::NAN, f64::NAN, f64::NAN);
    let mut poses = vec![nan_pose; joints.len()];
    for (j, &k) in used.iter().enumerate() {
        poses[k] = result.poses[j];
    }
    result.poses = poses;
    result.pairs = sub.kept_pairs.iter().map(|&p| pairs[p]).collect();
    result.inverse_stage = Some(stage);
    result.dropped_pairs = pairs.len() - result.pairs.len();
    result.excluded = excluded;
    Ok(result)
}

/// Iterations of the inverse stage per iteration of the distance solve allowed by
/// `max_iterations`. Its iterations are closed form and cheap, and from far starts (+-8 mm and
/// +-1 deg, poses over the whole workspace) some crawl along a curved valley for several
/// hundred of them before converging: with the distance solve's 200, 4 of 1000 such campaigns
/// ended the stage early and the distance solve from there failed.
const INVERSE_STAGE_ITERATION_FACTOR: usize = 10;

/// The options of the inverse stage of a two-stage identification.
fn inverse_stage_options(options: &IdentifyOptions) -> IdentifyOptions {
    let mut stage = options.clone();
    stage.solver.max_iterations = options
        .solver
        .max_iterations
        .saturating_mul(INVERSE_STAGE_ITERATION_FACTOR);
    stage
}

/// The inverse formulation from the nominal, and the poses of its estimate assembled by the
/// FKM under the estimated geometry (each started from the registered tracker point and theta
/// of its row, so it lands in the assembly mode the measurement saw).
fn inverse_start(
    nominal: &Geometry,
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
    options: &IdentifyOptions,
    nominal_poses: &[Pose],
) -> (Option<(Geometry, Vec<Pose>)>, InverseStage) {
    let inverse = match crate::inverse::identify_inverse_from(
        nominal,
        joints,
        points,
        ids,
        &inverse_stage_options(options),
        crate::LinearSolver::Schur,
        nominal_poses.iter().copied().map(Ok).collect(),
    ) {
        Ok(inverse) => inverse,
        Err(e) => {
            return (
                None,
                InverseStage {
                    termination: crate::solver::Termination::InitialEvaluationFailed,
                    iterations: 0,
                    before: ResidualStats::of(&[]),
                    after: ResidualStats::of(&[]),
                    excluded: Vec::new(),
                    not_used: Some(format!("the inverse stage failed: {e}")),
                },
            );
        }
    };
    let mut stage = InverseStage {
        termination: inverse.report.termination,
        iterations: inverse.report.iterations,
        before: inverse.before,
        after: inverse.after,
        excluded: inverse.excluded.clone(),
        not_used: None,
    };
    if !inverse.report.termination.converged() {
        stage.not_used = Some(format!(
            "the inverse stage did not converge ({})",
            inverse.report.termination.describe()
        ));
        return (None, stage);
    }
    let poses = match inverse.assemble(joints, ids) {
        Ok(poses) => poses,
        Err(e) => {
            stage.not_used = Some(format!(
                "the inverse stage's geometry cannot assemble every row: {e}"
            ));
            return (None, stage);
        }
    };
    (Some((inverse.geometry, poses)), stage)
}

/// What the solve needs to know of the start.
pub(crate) struct Before {
    pub(crate) nominal: Geometry,
    pub(crate) model_distances: Vec<f64>,
    pub(crate) stats: ResidualStats,
    pub(crate) identifiability: Identifiability,
}

/// Why and how an identification was restarted: from the position-based solution, or, in a
/// campaign with rows the nominal cannot assemble, from the nested solve over the rows it
/// assembles.
#[derive(Debug, Clone, PartialEq)]
pub struct Restart {
    /// What looked wrong with the first solve.
    pub reason: String,
    /// Its sum of squares (infinite when it failed).
    pub first_sum_of_squares: f64,
    /// Whether the restarted solve was better and is the result.
    pub kept_restart: bool,
}

/// Registration residuals far above the distance residuals mark a fit that found distances
/// but not the points. At a true optimum the ratio of the two rms was 1.72 for campaign_a and
/// 1.7 to 2.3 over simulated Table I runs, and 2.9 to 22 at the wrong minima of those runs.
/// A restart that was not needed costs time only: the better optimum is kept.
const RESTART_RATIO: f64 = 2.5;

fn suspicious_fit(result: &Identification, points: &[[f64; 3]]) -> Option<String> {
    if !result.report.termination.converged() {
        return Some(format!(
            "the solve from the nominal did not converge ({})",
            result.report.termination.describe()
        ));
    }
    let model: Vec<[f64; 3]> = result.poses.iter().map(|p| p.position()).collect();
    let registration = crate::register_points(&model, points).ok()?;
    let distance_rms = result.after.rms_mm.max(1e-3);
    (registration.rms_mm > RESTART_RATIO * distance_rms).then(|| {
        format!(
            "the measured points fit the identified model with rms {:.4} mm after registration, against {:.4} mm for the distances",
            registration.rms_mm, result.after.rms_mm
        )
    })
}

fn solve_and_finish(
    mut problem: DistanceProblem<'_>,
    x0: &[f64],
    before: &Before,
    options: &IdentifyOptions,
    jacobian: &mut Mat<f64>,
) -> Result<Identification, IdentifyError> {
    let selection = &options.selection;
    let m = problem.residual_count();
    let solver_options = LmOptions {
        rank_rcond: options.rank_rcond,
        ..options.solver
    };
    let result = levenberg_marquardt(&mut problem, x0, &solver_options);
    let geometry =
        Geometry::from_vector(&selection.insert(&before.nominal.to_vector(), &result.x))?;
    // Re-evaluate at the solution so that poses, residuals and Jacobian all belong to it.
    let mut residuals_after = vec![0.0; m];
    let evaluated = problem.residuals(&result.x, &mut residuals_after).is_ok()
        && problem.jacobian(&result.x, jacobian.as_mut()).is_ok();
    if !evaluated {
        return Err(IdentifyError::Invalid(
            "the identified geometry cannot be evaluated at the measured joints".into(),
        ));
    }
    let (identifiability_after, uncertainty) = analyse_solution(
        jacobian.as_ref(),
        &residuals_after,
        &selection.columns(),
        &geometry,
        options.rank_rcond,
    );
    Ok(Identification {
        nominal: before.nominal,
        geometry,
        selection: selection.clone(),
        pairs: problem.pairs().to_vec(),
        measured_distances: problem.measured().to_vec(),
        model_distances_after: problem_distances(&residuals_after, problem.measured()),
        model_distances_before: before.model_distances.clone(),
        before: before.stats,
        after: ResidualStats::of(&residuals_after),
        identifiability_before: before.identifiability.clone(),
        identifiability_after,
        uncertainty,
        report: result.report,
        poses: problem.poses().to_vec(),
        restart: None,
        inverse_stage: None,
        excluded: Vec::new(),
        dropped_pairs: 0,
    })
}

fn problem_distances(residuals: &[f64], measured: &[f64]) -> Vec<f64> {
    residuals.iter().zip(measured).map(|(r, d)| r + d).collect()
}

/// The outcome of [`identify_ikm`]: the inverse formulation, and its geometry judged on the
/// campaign's distances like the other formulations.
#[derive(Debug, Clone)]
pub struct IkmIdentification {
    /// The geometry with distance statistics over `pairs` (before: nominal, after: the
    /// identified geometry, both by FKM of the measured joints). Rows the identified geometry
    /// cannot assemble are in its `excluded`, without their pairs; a pair with a row the
    /// nominal cannot assemble has a NaN distance before. Its identifiability, uncertainty and
    /// report are those of the inverse formulation: the selected parameters then the 6 frame
    /// parameters.
    pub identification: Identification,
    /// The inverse formulation itself: frame, thetas, joint residuals, excluded rows.
    pub inverse: crate::InverseIdentification,
}

/// Identifies the selected parameters by the inverse (IKM-residual) formulation alone
/// ([`crate::identify_inverse`] with the Schur complement), with distance statistics over
/// `pairs` for comparison with the distance formulation.
pub fn identify_ikm(
    nominal: &Geometry,
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<IkmIdentification, IdentifyError> {
    validate_inputs(joints, points, pairs, 0, 0)?;
    let inverse = crate::identify_inverse(
        nominal,
        joints,
        points,
        ids,
        options,
        crate::LinearSolver::Schur,
    )?;
    // Distances by FKM of the measured joints: rows the identified geometry cannot assemble
    // leave the comparison with their pairs (listed in `excluded`); pairs with a row the
    // nominal cannot assemble have no distance before (NaN, left out of its statistics).
    let nan_pose = Pose::new(f64::NAN, f64::NAN, f64::NAN, f64::NAN);
    let before_poses: Vec<Pose> = fkm_each(nominal, joints)
        .into_iter()
        .map(|pose| pose.unwrap_or(nan_pose))
        .collect();
    let mut excluded = Vec::new();
    let poses: Vec<Pose> = inverse
        .assemble_each(joints)
        .into_iter()
        .enumerate()
        .map(|(k, pose)| {
            pose.unwrap_or_else(|e| {
                excluded.push(crate::ExcludedRow {
                    index: k,
                    id: ids.get(k).cloned().flatten(),
                    reason: format!("the identified geometry does not assemble it ({e})"),
                });
                nan_pose
            })
        })
        .collect();
    let kept: Vec<(usize, usize)> = pairs
        .iter()
        .copied()
        .filter(|&(a, b)| poses[a].x.is_finite() && poses[b].x.is_finite())
        .collect();
    let measured = crate::measured_distances(points, &kept);
    let model_distances = |poses: &[Pose]| -> Vec<f64> {
        kept.iter()
            .map(|&(a, b)| crate::distances::distance(poses[a].position(), poses[b].position()))
            .collect()
    };
    let (before, after) = (model_distances(&before_poses), model_distances(&poses));
    let diff = |d: &[f64]| -> Vec<f64> {
        d.iter()
            .zip(&measured)
            .map(|(a, b)| a - b)
            .filter(|r| r.is_finite())
            .collect()
    };
    let identification = Identification {
        nominal: *nominal,
        geometry: inverse.geometry,
        selection: options.selection.clone(),
        dropped_pairs: pairs.len() - kept.len(),
        pairs: kept,
        before: ResidualStats::of(&diff(&before)),
        after: ResidualStats::of(&diff(&after)),
        measured_distances: measured,
        model_distances_before: before,
        model_distances_after: after,
        identifiability_before: inverse.identifiability_before.clone(),
        identifiability_after: inverse.identifiability_after.clone(),
        uncertainty: inverse.uncertainty.clone(),
        report: inverse.report.clone(),
        poses,
        restart: None,
        inverse_stage: None,
        excluded,
    };
    Ok(IkmIdentification {
        identification,
        inverse,
    })
}
