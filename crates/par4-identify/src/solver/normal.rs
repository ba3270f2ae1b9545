//! The normal-equations backend: problems that supply `J^T J`, `J^T r` and sums of squares
//! but never J, so that millions of residuals fit in O(n^2) memory.

use faer::Mat;

use super::factor::{DecompositionFailed, NormalCompressor, Route, StepSolver};
use super::lmpar::DampedStep;
use super::loss::Loss;
use super::{
    Backend, Core, EvaluationFailed, FactorizationCounts, LmOptions, LmReport, all_finite,
    check_shape, empty_report, solve, step_solver_backend,
};

/// A nonlinear least-squares problem given by its normal equations: the solver never sees the
/// Jacobian or the residual vector, only `J^T J`, `J^T r` and sums of squares, so a problem
/// with millions of residuals can be solved in O(n^2) memory (see
/// [`levenberg_marquardt_normal_equations`]).
pub trait NormalEquationsProblem {
    /// Number of residuals m (it sets the rounding level of `J^T J`, see the factor module).
    fn residual_count(&self) -> usize;
    /// Number of unknowns n.
    fn parameter_count(&self) -> usize;
    /// `sum_i r_i(x)^2`, as accurately as the problem can (compensated summation is expected).
    /// Err when the model cannot be evaluated at x, with the same meaning as
    /// [`LeastSquaresProblem::residuals`].
    fn sum_of_squares(&mut self, x: &[f64]) -> Result<f64, EvaluationFailed>;
    /// `J^T J` (n x n, both triangles) into `jtj` and `J^T r` into `jtr` at x; returns the sum
    /// of squares at x. The solver only calls it at the point of its last successful
    /// `sum_of_squares` call (so cached state may be reused) and zeroes nothing beforehand.
    fn normal_equations(
        &mut self,
        x: &[f64],
        jtj: faer::MatMut<'_, f64>,
        jtr: &mut [f64],
    ) -> Result<f64, EvaluationFailed>;
    /// `||r(x_ne)||^2 - ||r(x_ss)||^2`, with x_ne the point of the last `normal_equations` call
    /// and x_ss that of the last successful `sum_of_squares` call, if the problem can evaluate
    /// it without cancellation (as `sum (r_i - r_new_i)(r_i + r_new_i)`, which the dense solver
    /// uses). `None` (the default) makes the solver subtract the two sums of squares, which
    /// cannot resolve a reduction below about `eps ||r||^2`.
    fn last_reduction(&self) -> Option<f64> {
        None
    }
    /// From now on, the problem evaluates the robust cost of `loss` instead of the sum of
    /// squares: `sum_of_squares` returns `sum_b rho(|r_b|^2)` over its residual blocks,
    /// `normal_equations` accumulates the corrected blocks `J~^T J~` and `J~^T r~` (each block
    /// through [`Loss::corrector`]) and returns that cost, and `last_reduction` is the
    /// difference of the two costs. [`levenberg_marquardt_normal_equations`] calls it with
    /// [`LmOptions::loss`] before its first evaluation; [`Loss::Squared`] restores the plain
    /// sums of squares.
    fn use_loss(&mut self, loss: Loss);
}

/// Every buffer a normal-equations run needs: O(n^2), whatever the number of residuals.
#[derive(Debug)]
pub struct NormalEquationsWorkspace {
    core: Core,
    jtj: Mat<f64>,
    jtr: Vec<f64>,
    compressor: NormalCompressor,
    solver: StepSolver,
}

impl NormalEquationsWorkspace {
    /// Allocates the buffers for problems with `residual_count` residuals and
    /// `parameter_count` unknowns.
    pub fn new(residual_count: usize, parameter_count: usize) -> Self {
        let n = parameter_count;
        Self {
            core: Core::new(n),
            jtj: Mat::zeros(n, n),
            jtr: vec![0.0; n],
            compressor: NormalCompressor::new(residual_count, n),
            solver: StepSolver::new(n),
        }
    }

    /// The `(residual_count, parameter_count)` this workspace is sized for.
    pub fn shape(&self) -> (usize, usize) {
        self.compressor.shape()
    }

    /// How the normal equations of the most recent run were compressed: `gram` counts trusted
    /// Gram spectra, `gram_rejected` those whose unresolved eigenvalues were truncated (there
    /// is no Jacobian to fall back on); `qr` is always 0.
    pub fn last_run_factorizations(&self) -> FactorizationCounts {
        self.core.counts
    }
}

/// The outcome of [`levenberg_marquardt_normal_equations`].
#[derive(Debug, Clone, PartialEq)]
pub struct NormalEquationsResult {
    /// The best point found (the last accepted iterate; x0 if no step was accepted).
    pub x: Vec<f64>,
    /// Statistics and the reason for stopping.
    pub report: LmReport,
}

/// [`levenberg_marquardt`] on a problem given by its normal equations. The iteration is the
/// same code (scaling, trust region, `lmpar`, ratio test, termination tests, report); what
/// differs is what the problem can supply:
///
/// * the column norms are `sqrt(diag(J^T J))`, and the spectrum always comes from the Gram
///   route. Where the dense solver falls back to a QR of J because the Gram spectrum is not
///   resolved, this one truncates the eigenvalues at or below 100 times their rounding level
///   `(sqrt(m) + n) eps lambda_max`: steps and the rank then ignore directions with scaled
///   singular values below about `10 sqrt((sqrt(m) + n) eps) s_max` (5.6e-6 s_max at m = 2e6),
///   where the dense solver resolves `rank_rcond`. Steps in a rank-deficient problem are
///   minimum-norm only to that accuracy;
/// * the actual reduction is [`NormalEquationsProblem::last_reduction`] when the problem
///   supplies it, else the difference of the two compensated sums of squares, which cannot
///   resolve reductions below about `eps ||r||^2` (the product form of the dense solver can):
///   near the optimum the ratio test then sees rounding a little earlier, so the ftol test may
///   end the run one iteration sooner or later;
/// * the gradient `J^T r` comes from the problem, accumulated in whatever order it chooses.
///
/// # Panics
/// As [`levenberg_marquardt`].
#[must_use]
pub fn levenberg_marquardt_normal_equations<P: NormalEquationsProblem + ?Sized>(
    problem: &mut P,
    x0: &[f64],
    options: &LmOptions,
    workspace: &mut NormalEquationsWorkspace,
) -> NormalEquationsResult {
    let (m, n) = (problem.residual_count(), problem.parameter_count());
    check_shape(m, n, x0, options);
    if workspace.shape() != (m, n) {
        *workspace = NormalEquationsWorkspace::new(m, n);
    }
    workspace.core.counts = FactorizationCounts::default();
    problem.use_loss(options.loss);
    let mut report = empty_report(options);
    let ws = &mut *workspace;
    let mut normal = Normal {
        problem,
        jtj: &mut ws.jtj,
        jtr: &mut ws.jtr,
        compressor: &mut ws.compressor,
        solver: &mut ws.solver,
    };
    report.termination = solve(&mut ws.core, &mut normal, options, &mut report, x0);
    NormalEquationsResult {
        x: ws.core.x.clone(),
        report,
    }
}

struct Normal<'a, P: ?Sized> {
    problem: &'a mut P,
    jtj: &'a mut Mat<f64>,
    jtr: &'a mut Vec<f64>,
    compressor: &'a mut NormalCompressor,
    solver: &'a mut StepSolver,
}

impl<P: NormalEquationsProblem + ?Sized> Backend for Normal<'_, P> {
    fn start(&mut self, x: &[f64]) -> Result<f64, EvaluationFailed> {
        self.problem.sum_of_squares(x)
    }

    fn linearise(&mut self, x: &[f64], column_norms: &mut [f64]) -> bool {
        if self
            .problem
            .normal_equations(x, self.jtj.as_mut(), self.jtr)
            .is_err()
            || !all_finite(self.jtj.as_ref())
            || !self.jtr.iter().all(|v| v.is_finite())
        {
            return false;
        }
        for (j, norm) in column_norms.iter_mut().enumerate() {
            // A Gram diagonal is a sum of squares; rounding cannot make it negative.
            *norm = self.jtj[(j, j)].max(0.0).sqrt();
        }
        true
    }

    fn compress(
        &mut self,
        diag: &[f64],
        rank_rcond: f64,
        gradient: &mut [f64],
    ) -> Result<Route, DecompositionFailed> {
        gradient.copy_from_slice(self.jtr);
        self.compressor
            .compress(self.jtj.as_ref(), self.jtr, diag, rank_rcond, self.solver)
    }

    step_solver_backend!();

    fn trial(&mut self, x: &[f64], _step: &[f64]) -> Result<f64, EvaluationFailed> {
        self.problem.sum_of_squares(x)
    }

    fn reduction(&mut self, ss: f64, ss_trial: f64) -> f64 {
        self.problem.last_reduction().unwrap_or(ss - ss_trial)
    }

    fn accept(&mut self) {}
}
