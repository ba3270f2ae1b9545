//! Distance-based identification (eq. 19), end to end: start-up FKM, identifiability at the
//! nominal, Levenberg-Marquardt, and the analysis at the optimum.

use faer::Mat;
use par4_model::{Geometry, Joints, Pose};

use crate::distances::{DistanceProblem, cold_poses};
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
    /// D^n under the nominal geometry.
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
    let selection = &options.selection;
    let n = selection.len();
    validate_inputs(joints, points, pairs, 1, n)?;
    let start = cold_poses(nominal, joints, ids)?;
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
        let m = pairs.len();

        let mut residuals_before = vec![0.0; m];
        problem.residuals(&x0, &mut residuals_before).map_err(|_| {
            IdentifyError::Invalid(
                "the nominal geometry cannot be evaluated at the measured joints".into(),
            )
        })?;
        jacobian = Mat::<f64>::zeros(m, n);
        problem.jacobian(&x0, jacobian.as_mut()).map_err(|_| {
            IdentifyError::Invalid("a pose of the nominal geometry is singular".into())
        })?;
        let identifiability_before = analyse_identifiability(
            jacobian.as_ref(),
            &selection.columns(),
            nominal,
            options.rank_rcond,
        );
        identifiability_before.refuse_unless(options.solver.allow_rank_deficient)?;
        let before = Before {
            nominal: *nominal,
            model_distances: problem_distances(&residuals_before, problem.measured()),
            stats: ResidualStats::of(&residuals_before),
            identifiability: identifiability_before,
        };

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
        options,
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

/// Why and how an identification was restarted from the position-based solution.
#[derive(Debug, Clone, PartialEq)]
pub struct Restart {
    /// What looked wrong with the solve from the nominal.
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
    /// identified geometry, both by FKM of the measured joints). Its identifiability,
    /// uncertainty and report are those of the inverse formulation: the selected parameters
    /// then the 6 frame parameters.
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
    let before_poses = cold_poses(nominal, joints, ids)?;
    let poses = inverse.assemble(joints, ids)?;
    let measured = crate::measured_distances(points, pairs);
    let model_distances = |poses: &[Pose]| -> Vec<f64> {
        pairs
            .iter()
            .map(|&(a, b)| crate::distances::distance(poses[a].position(), poses[b].position()))
            .collect()
    };
    let (before, after) = (model_distances(&before_poses), model_distances(&poses));
    let diff = |d: &[f64]| -> Vec<f64> { d.iter().zip(&measured).map(|(a, b)| a - b).collect() };
    let identification = Identification {
        nominal: *nominal,
        geometry: inverse.geometry,
        selection: options.selection.clone(),
        pairs: pairs.to_vec(),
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
    };
    Ok(IkmIdentification {
        identification,
        inverse,
    })
}
