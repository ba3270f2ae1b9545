//! The dense backend: problems that supply their residuals and their m x n Jacobian.

use faer::Mat;

use super::factor::{Compressor, DecompositionFailed, Route, StepSolver};
use super::lmpar::DampedStep;
use super::loss::{Loss, MAX_BLOCK};
use super::sums::{compensated_dot, reduction, sum_of_squares};
use super::{
    Backend, Core, EvaluationFailed, FactorizationCounts, LmOptions, LmReport, Termination,
    all_finite, check_shape, column_norm, empty_report, solve, step_solver_backend,
};

/// A nonlinear least-squares problem: minimise `sum_i r_i(x)^2`.
pub trait LeastSquaresProblem {
    /// Number of residuals m.
    fn residual_count(&self) -> usize;
    /// Number of unknowns n.
    fn parameter_count(&self) -> usize;
    /// r(x) into `residuals` (length m). Err when the model cannot be evaluated at x: the solver
    /// treats that trial point like one that increased the cost (the trust region shrinks); it
    /// never aborts the run.
    fn residuals(&mut self, x: &[f64], residuals: &mut [f64]) -> Result<(), EvaluationFailed>;
    /// The Jacobian dr/dx (m x n) at x, into `jacobian`. It is only called at an x where
    /// `residuals` was the last successful call, so a problem may reuse state cached by that
    /// call. The solver zeroes `jacobian` before the call, so only nonzero entries need writing.
    fn jacobian(
        &mut self,
        x: &[f64],
        jacobian: faer::MatMut<'_, f64>,
    ) -> Result<(), EvaluationFailed>;
    /// Residuals per block of the robust loss ([`LmOptions::loss`]): consecutive residuals
    /// `b * size .. (b + 1) * size` form block `b`, whose squared norm the loss sees as a whole
    /// (for example the three coordinates of one measured point). Must divide the residual
    /// count. Default 1.
    fn residual_block_size(&self) -> usize {
        1
    }
    /// True when [`Self::jacobian`] writes every entry of the Jacobian, so the solver need not
    /// zero it first (for all pairs of campaign_a the zeroing is a 1.26 MB fill per
    /// iteration). Default false.
    fn writes_every_jacobian_entry(&self) -> bool {
        false
    }
}

/// The outcome of [`levenberg_marquardt`].
#[derive(Debug, Clone, PartialEq)]
pub struct LmResult {
    /// The best point found (the last accepted iterate; x0 if no step was accepted).
    pub x: Vec<f64>,
    /// The residuals at `x` (NaN if x0 could not be evaluated).
    pub residuals: Vec<f64>,
    /// Statistics and the reason for stopping.
    pub report: LmReport,
}

/// Every buffer a run needs, for one problem shape. Reusing a workspace across runs of the same
/// shape (e.g. one per thread) avoids all allocation except the returned vectors.
#[derive(Debug)]
pub struct LmWorkspace {
    m: usize,
    core: Core,
    residuals: Vec<f64>,
    residuals_trial: Vec<f64>,
    jacobian: Mat<f64>,
    compressor: Compressor,
    solver: StepSolver,
    /// Only with a robust loss: the corrected residuals of the last linearisation, and the
    /// cost `rho` of each block at the accepted and at the trial point.
    corrected: Vec<f64>,
    block_cost: Vec<f64>,
    block_cost_trial: Vec<f64>,
}

impl LmWorkspace {
    /// Allocates the buffers for problems with `residual_count` residuals and
    /// `parameter_count` unknowns.
    pub fn new(residual_count: usize, parameter_count: usize) -> Self {
        let (m, n) = (residual_count, parameter_count);
        Self {
            m,
            core: Core::new(n),
            residuals: vec![0.0; m],
            residuals_trial: vec![0.0; m],
            jacobian: Mat::zeros(m, n),
            compressor: Compressor::new(m, n),
            solver: StepSolver::new(n),
            corrected: Vec::new(),
            block_cost: Vec::new(),
            block_cost_trial: Vec::new(),
        }
    }

    /// [`Self::new`] with `jacobian` (m x n, any contents) as the Jacobian buffer, so that a
    /// caller that already holds one does not allocate and zero a second.
    ///
    /// # Panics
    /// If `jacobian` is not `residual_count x parameter_count`.
    pub(crate) fn with_jacobian(
        residual_count: usize,
        parameter_count: usize,
        jacobian: Mat<f64>,
    ) -> Self {
        let (m, n) = (residual_count, parameter_count);
        assert_eq!(jacobian.shape(), (m, n), "the Jacobian buffer's shape");
        Self {
            m,
            core: Core::new(n),
            residuals: vec![0.0; m],
            residuals_trial: vec![0.0; m],
            jacobian,
            compressor: Compressor::new(m, n),
            solver: StepSolver::new(n),
            corrected: Vec::new(),
            block_cost: Vec::new(),
            block_cost_trial: Vec::new(),
        }
    }

    /// The Jacobian buffer, for a caller that evaluates one more Jacobian after the run (at
    /// the solution, for the analysis) without a buffer of its own.
    pub(crate) fn jacobian_mut(&mut self) -> faer::MatMut<'_, f64> {
        self.jacobian.as_mut()
    }

    /// The Jacobian buffer, as [`Self::jacobian_mut`] left it.
    pub(crate) fn jacobian(&self) -> faer::MatRef<'_, f64> {
        self.jacobian.as_ref()
    }

    /// The `(residual_count, parameter_count)` this workspace is sized for.
    pub fn shape(&self) -> (usize, usize) {
        debug_assert_eq!(self.compressor.shape(), (self.m, self.core.n));
        (self.m, self.core.n)
    }

    /// How the Jacobians of the most recent run with this workspace were compressed.
    pub fn last_run_factorizations(&self) -> FactorizationCounts {
        self.core.counts
    }
}

/// Minimises `||r(x)||^2` from `x0`; see the module documentation for the algorithm.
///
/// Allocates an [`LmWorkspace`] for the call; use [`levenberg_marquardt_with_workspace`] to
/// reuse one.
///
/// # Panics
/// If `x0.len()` differs from the problem's parameter count, if the problem has no residuals or
/// no parameters, or if an option is out of range (negative or NaN tolerances, non-positive
/// `step_bound`, `rank_rcond` outside [0, 1)).
#[must_use]
pub fn levenberg_marquardt<P: LeastSquaresProblem + ?Sized>(
    problem: &mut P,
    x0: &[f64],
    options: &LmOptions,
) -> LmResult {
    let mut workspace = LmWorkspace::new(problem.residual_count(), problem.parameter_count());
    levenberg_marquardt_with_workspace(problem, x0, options, &mut workspace)
}

/// [`levenberg_marquardt`] with caller-owned buffers. The workspace is reallocated only if its
/// shape differs from the problem's; the iteration itself never allocates (apart from growing
/// `cost_history` past `min(max_iterations, 4096) + 1` entries).
///
/// # Panics
/// As [`levenberg_marquardt`].
#[must_use]
pub fn levenberg_marquardt_with_workspace<P: LeastSquaresProblem + ?Sized>(
    problem: &mut P,
    x0: &[f64],
    options: &LmOptions,
    workspace: &mut LmWorkspace,
) -> LmResult {
    let (m, n) = (problem.residual_count(), problem.parameter_count());
    check_shape(m, n, x0, options);
    if workspace.shape() != (m, n) {
        *workspace = LmWorkspace::new(m, n);
    }
    workspace.core.counts = FactorizationCounts::default();
    let block_size = problem.residual_block_size();
    assert!(
        block_size > 0 && block_size <= MAX_BLOCK && m % block_size == 0,
        "the residual block size {block_size} must divide the residual count {m}"
    );
    if !options.loss.is_squared() {
        workspace.corrected.resize(m, 0.0);
        workspace.block_cost.resize(m / block_size, 0.0);
        workspace.block_cost_trial.resize(m / block_size, 0.0);
    }
    let mut report = empty_report(options);
    let ws = &mut *workspace;
    let mut dense = Dense {
        loss: options.loss,
        block_size,
        corrected: &mut ws.corrected,
        block_cost: &mut ws.block_cost,
        block_cost_trial: &mut ws.block_cost_trial,
        problem,
        residuals: &mut ws.residuals,
        residuals_trial: &mut ws.residuals_trial,
        jacobian: &mut ws.jacobian,
        compressor: &mut ws.compressor,
        solver: &mut ws.solver,
    };
    let termination = solve(&mut ws.core, &mut dense, options, &mut report, x0);
    report.termination = termination;
    let residuals = if termination == Termination::InitialEvaluationFailed {
        vec![f64::NAN; m]
    } else {
        ws.residuals.clone()
    };
    LmResult {
        x: ws.core.x.clone(),
        residuals,
        report,
    }
}

struct Dense<'a, P: ?Sized> {
    loss: Loss,
    block_size: usize,
    corrected: &'a mut Vec<f64>,
    block_cost: &'a mut Vec<f64>,
    block_cost_trial: &'a mut Vec<f64>,
    problem: &'a mut P,
    residuals: &'a mut Vec<f64>,
    residuals_trial: &'a mut Vec<f64>,
    jacobian: &'a mut Mat<f64>,
    compressor: &'a mut Compressor,
    solver: &'a mut StepSolver,
}

impl<P: LeastSquaresProblem + ?Sized> Backend for Dense<'_, P> {
    fn start(&mut self, x: &[f64]) -> Result<f64, EvaluationFailed> {
        self.problem.residuals(x, self.residuals)?;
        if self.loss.is_squared() {
            return Ok(sum_of_squares(self.residuals));
        }
        Ok(robust_cost(
            &self.loss,
            self.block_size,
            self.residuals,
            self.block_cost,
        ))
    }

    fn linearise(&mut self, x: &[f64], column_norms: &mut [f64]) -> bool {
        if !self.problem.writes_every_jacobian_entry() {
            self.jacobian.fill(0.0);
        }
        if self.problem.jacobian(x, self.jacobian.as_mut()).is_err() {
            return false;
        }
        if !self.loss.is_squared() {
            if !all_finite(self.jacobian.as_ref()) {
                return false;
            }
            self.corrected.copy_from_slice(self.residuals);
            correct_linearisation(
                &self.loss,
                self.block_size,
                self.corrected,
                self.jacobian.as_mut(),
            );
        }
        // With the squared loss the finiteness check rides on the column norms: a finite sum
        // of squares has finite entries, and only a column whose sum is not finite is
        // scanned, so each entry is read once instead of twice.
        let squared = self.loss.is_squared();
        for (j, norm) in column_norms.iter_mut().enumerate() {
            let column = self.jacobian.col_as_slice(j);
            *norm = if squared {
                match finite_column_norm(column) {
                    Some(value) => value,
                    None => return false,
                }
            } else {
                column_norm(column)
            };
        }
        true
    }

    fn compress(
        &mut self,
        diag: &[f64],
        rank_rcond: f64,
        gradient: &mut [f64],
    ) -> Result<Route, DecompositionFailed> {
        let residuals = if self.loss.is_squared() {
            &*self.residuals
        } else {
            &*self.corrected
        };
        self.compressor.compress(
            self.jacobian.as_mut(),
            residuals,
            diag,
            rank_rcond,
            gradient,
            self.solver,
        )
    }

    step_solver_backend!();

    fn trial(&mut self, x: &[f64], _step: &[f64]) -> Result<f64, EvaluationFailed> {
        self.problem.residuals(x, self.residuals_trial)?;
        if self.loss.is_squared() {
            return Ok(sum_of_squares(self.residuals_trial));
        }
        Ok(robust_cost(
            &self.loss,
            self.block_size,
            self.residuals_trial,
            self.block_cost_trial,
        ))
    }

    fn reduction(&mut self, _ss: f64, _ss_trial: f64) -> f64 {
        if self.loss.is_squared() {
            return reduction(self.residuals, self.residuals_trial);
        }
        // Block by block, so that the differences of nearly equal costs cancel term by term.
        compensated_dot(
            self.block_cost
                .iter()
                .zip(self.block_cost_trial.iter())
                .map(|(&a, &b)| (a - b, 1.0)),
        )
    }

    fn accept(&mut self) {
        std::mem::swap(self.residuals, self.residuals_trial);
        std::mem::swap(self.block_cost, self.block_cost_trial);
    }
}

/// The norm of a column ([`column_norm`]), or None if some entry is not finite.
fn finite_column_norm(column: &[f64]) -> Option<f64> {
    let norm = column_norm(column);
    if norm.is_finite() || column.iter().all(|v| v.is_finite()) {
        // A finite norm is a finite sum of squares (or its rescaled form), which a NaN or
        // infinite entry would have spoilt; an infinite norm of finite entries is an overflow
        // that the step's safeguards handle as before.
        Some(norm)
    } else {
        None
    }
}

/// Triggs' correction of every block of `size` residuals: `residuals` (the uncorrected ones on
/// entry) and the rows of `jacobian` become `r~` and `J~` (see [`Loss::corrector`]).
pub(crate) fn correct_linearisation(
    loss: &Loss,
    size: usize,
    residuals: &mut [f64],
    mut jacobian: faer::MatMut<'_, f64>,
) {
    let (mut raw, mut column) = ([0.0; MAX_BLOCK], [0.0; MAX_BLOCK]);
    for (b, block) in residuals.chunks_exact_mut(size).enumerate() {
        let raw = &mut raw[..size];
        raw.copy_from_slice(block);
        let corrector = loss.corrector(raw);
        corrector.correct_residuals(block);
        let column = &mut column[..size];
        for j in 0..jacobian.ncols() {
            for (i, v) in column.iter_mut().enumerate() {
                *v = jacobian[(b * size + i, j)];
            }
            corrector.correct_column(raw, column, 1);
            for (i, &v) in column.iter().enumerate() {
                jacobian[(b * size + i, j)] = v;
            }
        }
    }
}

/// `sum_b rho(|r_b|^2)` over the blocks of `residuals`, each block's cost into `costs`.
pub(crate) fn robust_cost(loss: &Loss, size: usize, residuals: &[f64], costs: &mut [f64]) -> f64 {
    for (cost, block) in costs.iter_mut().zip(residuals.chunks_exact(size)) {
        *cost = loss.block_cost(block);
    }
    let total = compensated_dot(costs.iter().map(|&c| (c, 1.0)));
    if total.is_nan() && costs.iter().all(|c| c.is_finite()) {
        f64::INFINITY
    } else {
        total
    }
}

#[cfg(test)]
mod tests {
    use super::{column_norm, finite_column_norm};

    #[test]
    fn finite_column_norm_refuses_exactly_the_columns_with_a_non_finite_entry() {
        assert_eq!(finite_column_norm(&[3.0, 4.0]), Some(5.0));
        assert_eq!(finite_column_norm(&[]), Some(0.0));
        assert_eq!(finite_column_norm(&[1.0, f64::NAN, 2.0]), None);
        assert_eq!(finite_column_norm(&[f64::INFINITY, 1.0]), None);
        assert_eq!(finite_column_norm(&[1.0, f64::NEG_INFINITY]), None);
        // Finite entries whose sum of squares overflows keep their (rescaled) norm.
        let big = [3e200, 4e200];
        assert_eq!(finite_column_norm(&big), Some(column_norm(&big)));
        assert!((column_norm(&big) / 5e200 - 1.0).abs() < 1e-15);
        let huge = [f64::MAX, f64::MAX];
        assert_eq!(finite_column_norm(&huge), Some(column_norm(&huge)));
    }
}
