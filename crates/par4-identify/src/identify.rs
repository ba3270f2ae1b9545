//! Distance-based identification (eq. 19), end to end: start-up FKM, identifiability at the
//! nominal, Levenberg-Marquardt, and the analysis at the optimum.

use faer::Mat;
use par4_model::{Geometry, Joints, Pose};

use crate::distances::{DistanceProblem, cold_poses};
use crate::identifiability::{
    DEFAULT_RANK_RCOND, Identifiability, Uncertainty, analyse_identifiability, analyse_solution,
};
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
    let model_distances_before = problem_distances(&residuals_before, problem.measured());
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
    if !identifiability_before.is_full_rank() && !options.solver.allow_rank_deficient {
        return Err(IdentifyError::RankDeficient {
            rank: identifiability_before.rank,
            parameters: n,
            combinations: identifiability_before.describe_null_space(),
        });
    }

    let solver_options = LmOptions {
        rank_rcond: options.rank_rcond,
        ..options.solver
    };
    let result = levenberg_marquardt(&mut problem, &x0, &solver_options);
    let geometry = Geometry::from_vector(&selection.insert(&nominal.to_vector(), &result.x))?;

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
        nominal: *nominal,
        geometry,
        selection: selection.clone(),
        pairs: pairs.to_vec(),
        measured_distances: problem.measured().to_vec(),
        model_distances_after: problem_distances(&residuals_after, problem.measured()),
        model_distances_before,
        before: ResidualStats::of(&residuals_before),
        after: ResidualStats::of(&residuals_after),
        identifiability_before,
        identifiability_after,
        uncertainty,
        report: result.report,
        poses: problem.poses().to_vec(),
    })
}

fn problem_distances(residuals: &[f64], measured: &[f64]) -> Vec<f64> {
    residuals.iter().zip(measured).map(|(r, d)| r + d).collect()
}
