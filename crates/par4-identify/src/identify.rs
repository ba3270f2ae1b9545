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
    let mut problem = DistanceProblem::new(nominal, selection, joints, start, pairs, points);
    let x0 = selection.extract(nominal);
    let m = pairs.len();

    let mut residuals_before = vec![0.0; m];
    problem.residuals(&x0, &mut residuals_before).map_err(|_| {
        IdentifyError::Invalid(
            "the nominal geometry cannot be evaluated at the measured joints".into(),
        )
    })?;
    let mut jacobian = Mat::<f64>::zeros(m, n);
    problem
        .jacobian(&x0, jacobian.as_mut())
        .map_err(|_| IdentifyError::Invalid("a pose of the nominal geometry is singular".into()))?;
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

    let first = solve_and_finish(problem, &x0, &before, options, &mut jacobian);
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
    let problem = DistanceProblem::new(
        &start_geometry,
        selection,
        joints,
        positions.identification.poses.clone(),
        pairs,
        points,
    );
    let restarted = solve_and_finish(
        problem,
        &selection.extract(&start_geometry),
        &before,
        options,
        &mut jacobian,
    );
    let first_ss = first
        .as_ref()
        .map_or(f64::INFINITY, Identification::sum_of_squares);
    match restarted {
        Ok(mut second) if second.sum_of_squares() < first_ss => {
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

/// What the solve needs to know of the start.
struct Before {
    nominal: Geometry,
    model_distances: Vec<f64>,
    stats: ResidualStats,
    identifiability: Identifiability,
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
    })
}

fn problem_distances(residuals: &[f64], measured: &[f64]) -> Vec<f64> {
    residuals.iter().zip(measured).map(|(r, d)| r + d).collect()
}
