//! One Levenberg-Marquardt: the trust-region iteration of MINPACK's `lmder` (Moré 1978),
//! written once, behind a [`Backend`] trait with three implementations, one per way a problem
//! can supply its linearisation:
//!
//! * [`dense`]: residuals and the m x n Jacobian ([`LeastSquaresProblem`]);
//! * [`normal`]: the normal equations `J^T J`, `J^T r` and sums of squares, for problems too
//!   large to store J ([`NormalEquationsProblem`]);
//! * [`block`]: block-sparse problems with one private unknown per block of residuals (the
//!   plate rotation of each measured point in the inverse formulation), eliminated by a Schur
//!   complement so that the iteration runs on the shared unknowns ([`BlockSparseProblem`]).
//!
//! The outer iteration, the column scaling, the trust-region updates and the termination tests
//! follow MINPACK's `lmder` line by line, for every backend; the differences are deliberate
//! and listed here:
//!
//! * **Step computation.** Each linearisation is compressed to the column-scaled Gram matrix
//!   with a certified Cholesky factor, or to the spectrum of the column-scaled factor
//!   `R D^-1` (see [`factor`]). The LM subproblem is solved there with MINPACK's safeguarded
//!   Newton iteration on lambda (see [`lmpar`]). In the spectral form, singular values below
//!   `rank_rcond * s_max` are truncated, which makes every step minimum-norm (in the `D` norm)
//!   within the identifiable subspace of the current Jacobian: a step never moves along an
//!   unidentifiable direction, so on a linear problem the unidentifiable combinations keep
//!   their starting values exactly (MINPACK's column-pivoted QR gives basic solutions instead).
//! * **Actual reduction.** `||r||^2 - ||r_new||^2` is evaluated as
//!   `sum (r_i - r_new_i)(r_i + r_new_i)` with compensated summation instead of
//!   `1 - (||r_new|| / ||r||)^2`, which cannot represent a reduction below about
//!   `eps ||r||^2`. This takes the cancellation of subtracting two nearly equal costs out of the
//!   ratio test; what is left near the optimum is the rounding of the residuals themselves,
//!   which no acceptance test can see through. Sums of squares are also compensated (accurate to
//!   a few ulps for any m), and a step whose computed sum of squares went up is never accepted,
//!   so `cost_history` is non-increasing as reported.
//! * **Failed evaluations.** A trial point where the problem cannot be evaluated (or returns a
//!   non-finite sum of squares) is rejected and the radius shrinks to a quarter of the failed
//!   step's length, so the same point is never tried twice (MINPACK's update for a cost increase
//!   can leave the radius above a small Gauss-Newton step and retry it). The run ends with
//!   [`Termination::NoProgress`] when the radius collapses during such a streak.
//! * **Iteration limit.** `max_iterations` bounds Jacobian evaluations (MINPACK bounds function
//!   evaluations). The inner loop needs no limit: every rejection at least halves the radius, so
//!   the ftol, xtol or machine-precision tests end it.
//! * **Stringent tolerances.** MINPACK's "tolerance too small" outcomes (info 6, 7, 8) mean the
//!   corresponding criterion was met at machine precision and are reported as `Ftol`, `Xtol` and
//!   `Gtol`.
//! * **Private unknowns.** The block backend's private unknowns are unknowns like the others
//!   for the trust region, the scaling and the tests (their scaled norms join `||D x||`,
//!   `||D p||` and the gradient test); only their linear algebra is the backend's.

mod block;
mod dense;
mod factor;
mod lmpar;
mod loss;
mod normal;
mod sums;

use std::fmt;

use faer::MatRef;

pub(crate) use block::reduced_information;
pub use block::{BlockResult, BlockSparseProblem, levenberg_marquardt_block};
pub(crate) use dense::correct_linearisation;
pub use dense::{
    LeastSquaresProblem, LmResult, LmWorkspace, levenberg_marquardt,
    levenberg_marquardt_with_workspace,
};
pub(crate) use loss::corrected_sum_of_squares;
pub use loss::{Corrector, Loss, LossValue};
pub use normal::{
    NormalEquationsProblem, NormalEquationsResult, NormalEquationsWorkspace,
    levenberg_marquardt_normal_equations,
};

pub(crate) use factor::{GRAM_FLOOR, GRAM_TRUST, gram_rounding};
pub(crate) use sums::{CompensatedSum, sum_of_squares};

use factor::{DecompositionFailed, Route};
use lmpar::DampedStep;

/// Returned by a problem when it cannot be evaluated at x (e.g. a forward kinematics failure).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvaluationFailed;

impl fmt::Display for EvaluationFailed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("the model could not be evaluated at this point")
    }
}

impl std::error::Error for EvaluationFailed {}

/// Tolerances and limits of [`levenberg_marquardt`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmOptions {
    /// Stop when both the actual and the predicted relative reduction of the sum of squares are
    /// at most `ftol` (MINPACK meaning). Default 1e-12.
    pub ftol: f64,
    /// Stop when the trust region radius is at most `xtol * ||D x||`, i.e. the relative change
    /// of the scaled x is at most about `xtol` (MINPACK meaning). Default 1e-12.
    pub xtol: f64,
    /// Stop when the largest cosine between the residual vector and a Jacobian column is at most
    /// `gtol` (MINPACK meaning). Default 0.0: off, except that a cosine at machine precision
    /// still ends the run (MINPACK's "gtol is too small" outcome, reported as `Gtol`).
    pub gtol: f64,
    /// Maximum number of outer iterations, i.e. Jacobian evaluations. Default 200.
    pub max_iterations: usize,
    /// MINPACK `factor`: the initial trust region radius is `step_bound * ||D x0||`, or
    /// `step_bound` when that is zero. Default 100.
    pub step_bound: f64,
    /// Singular values of the column-scaled Jacobian below `rank_rcond * sigma_max` count as
    /// zero; their directions are left out of every step. Must lie in [0, 1). Default 1e-10.
    pub rank_rcond: f64,
    /// If false and the scaled Jacobian at x0 is rank deficient, the run stops with
    /// [`Termination::RankDeficient`] before any step. If true, steps are minimum-norm in the
    /// identifiable subspace (truncated SVD). Steps at later iterates are truncated the same way
    /// in both cases. Default false.
    pub allow_rank_deficient: bool,
    /// The loss of every residual block (default [`Loss::Squared`]): the iteration minimises
    /// `sum_b rho(|r_b|^2)`, and every backend linearises the corrected blocks (see [`loss`]).
    /// Every cost the run reports (`cost_history`, the initial and final sums) is that robust
    /// cost.
    pub loss: Loss,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            ftol: 1e-12,
            xtol: 1e-12,
            gtol: 0.0,
            max_iterations: 200,
            step_bound: 100.0,
            rank_rcond: 1e-10,
            allow_rank_deficient: false,
            loss: Loss::Squared,
        }
    }
}

impl LmOptions {
    fn validate(&self) {
        for (name, value) in [
            ("ftol", self.ftol),
            ("xtol", self.xtol),
            ("gtol", self.gtol),
        ] {
            assert!(
                value.is_finite() && value >= 0.0,
                "LmOptions::{name} must be finite and non-negative, got {value}"
            );
        }
        assert!(
            self.step_bound.is_finite() && self.step_bound > 0.0,
            "LmOptions::step_bound must be finite and positive, got {}",
            self.step_bound
        );
        assert!(
            (0.0..1.0).contains(&self.rank_rcond),
            "LmOptions::rank_rcond must lie in [0, 1), got {}",
            self.rank_rcond
        );
        if let Some(scale) = self.loss.scale() {
            assert!(
                scale.is_finite() && scale > 0.0,
                "the scale of LmOptions::loss must be finite and positive, got {scale}"
            );
        }
    }
}

/// Why a run stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// Actual and predicted relative reductions of the sum of squares are at most `ftol`.
    Ftol,
    /// The relative change of the scaled x is at most `xtol`.
    Xtol,
    /// Both the `ftol` and the `xtol` tests passed.
    FtolAndXtol,
    /// The residual vector is orthogonal to the Jacobian columns to within `gtol`.
    Gtol,
    /// `max_iterations` Jacobian evaluations were used.
    MaxIterations,
    /// residuals failed at x0: nothing could be done
    InitialEvaluationFailed,
    /// the Jacobian failed at an accepted point
    JacobianEvaluationFailed,
    /// the trust region shrank to nothing without finding a decrease (e.g. every trial point
    /// failed to evaluate)
    NoProgress,
    /// the scaled Jacobian at x0 is rank deficient and allow_rank_deficient is false
    RankDeficient {
        /// Numerical rank of the scaled Jacobian at x0.
        rank: usize,
    },
    /// exact zero residual
    ZeroResidual,
}

impl Termination {
    /// Whether the run ended at a point that satisfies a convergence test.
    pub fn converged(&self) -> bool {
        matches!(
            self,
            Self::Ftol | Self::Xtol | Self::FtolAndXtol | Self::Gtol | Self::ZeroResidual
        )
    }

    /// A one-line human-readable explanation (the rank of [`Termination::RankDeficient`] is
    /// included by the `Display` implementation).
    pub fn describe(&self) -> &'static str {
        match self {
            Self::Ftol => "relative reduction of the sum of squares is at most ftol",
            Self::Xtol => "relative change of the scaled parameters is at most xtol",
            Self::FtolAndXtol => {
                "relative reduction of the sum of squares is at most ftol and relative change \
                 of the scaled parameters is at most xtol"
            }
            Self::Gtol => "residuals are orthogonal to the Jacobian columns to within gtol",
            Self::MaxIterations => "maximum number of iterations reached",
            Self::InitialEvaluationFailed => "the residuals could not be evaluated at x0",
            Self::JacobianEvaluationFailed => {
                "the Jacobian could not be evaluated (or was not finite) at an accepted point"
            }
            Self::NoProgress => {
                "the trust region collapsed without finding a point that decreases the cost"
            }
            Self::RankDeficient { .. } => "the scaled Jacobian at x0 is rank deficient",
            Self::ZeroResidual => "the residuals are exactly zero",
        }
    }
}

impl fmt::Display for Termination {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::RankDeficient { rank } => write!(f, "{} (rank {rank})", self.describe()),
            _ => f.write_str(self.describe()),
        }
    }
}

/// Statistics of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct LmReport {
    /// Why the run stopped.
    pub termination: Termination,
    /// Jacobian evaluations (each at an accepted point).
    pub iterations: usize,
    /// Calls to [`LeastSquaresProblem::residuals`], including the one at x0.
    pub residual_evaluations: usize,
    /// Trial points where `residuals()` returned Err.
    pub failed_evaluations: usize,
    /// Trial points that were not accepted: every failed evaluation, every cost increase, and
    /// decreases too small compared with the model's prediction (ratio below 1e-4).
    pub rejected_steps: usize,
    /// Sum of squares at x0 and after every accepted step (empty if x0 failed).
    pub cost_history: Vec<f64>,
    /// Sum of squares at x0 (NaN if x0 could not be evaluated).
    pub initial_sum_of_squares: f64,
    /// Sum of squares at the returned x (NaN if x0 could not be evaluated).
    pub final_sum_of_squares: f64,
    /// Numerical rank of the scaled Jacobian at the last point where the Jacobian was evaluated
    /// (0 if it never was).
    pub rank: usize,
}

impl LmReport {
    /// Extends this report by a solve that continued it (the same problem, or the same with
    /// rows added): counts added, the cost history appended without its first `repeated`
    /// entries, the ending taken from `next`.
    pub fn continue_with(&mut self, next: &LmReport, repeated: usize) {
        self.iterations += next.iterations;
        self.residual_evaluations += next.residual_evaluations;
        self.failed_evaluations += next.failed_evaluations;
        self.rejected_steps += next.rejected_steps;
        self.cost_history
            .extend_from_slice(next.cost_history.get(repeated..).unwrap_or_default());
        self.termination = next.termination;
        self.final_sum_of_squares = next.final_sum_of_squares;
        self.rank = next.rank;
    }
}

/// How the Jacobians of the last run were compressed (see the `factor` module documentation).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FactorizationCounts {
    /// Linearisations certified well conditioned and solved through the Cholesky factor of the
    /// scaled Gram matrix.
    pub cholesky: usize,
    /// Jacobians compressed by Householder QR because `m <= 8 n` (and the Cholesky route was
    /// not certified).
    pub qr: usize,
    /// Jacobians compressed through `J^T J` (`m > 8 n`).
    pub gram: usize,
    /// Jacobians with `m > 8 n` whose Gram spectrum was too ill-conditioned to be trusted and
    /// that were compressed by QR instead (for normal equations, where there is no Jacobian:
    /// whose unresolved eigenvalues were truncated).
    pub gram_rejected: usize,
}

/// The buffers of the trust-region iteration itself, shared by every backend: everything of
/// size n.
#[derive(Debug)]
struct Core {
    n: usize,
    x: Vec<f64>,
    x_trial: Vec<f64>,
    column_norms: Vec<f64>,
    diag: Vec<f64>,
    gradient: Vec<f64>,
    /// The step p, and its scaled form D p.
    step: Vec<f64>,
    scaled_step: Vec<f64>,
    counts: FactorizationCounts,
}

impl Core {
    fn new(n: usize) -> Self {
        Self {
            n,
            x: vec![0.0; n],
            x_trial: vec![0.0; n],
            column_norms: vec![0.0; n],
            diag: vec![0.0; n],
            gradient: vec![0.0; n],
            step: vec![0.0; n],
            scaled_step: vec![0.0; n],
            counts: FactorizationCounts::default(),
        }
    }
}

fn check_shape(m: usize, n: usize, x0: &[f64], options: &LmOptions) {
    assert!(
        m > 0 && n > 0,
        "the problem must have residuals and parameters (m = {m}, n = {n})"
    );
    assert_eq!(
        x0.len(),
        n,
        "x0 has {} entries but the problem has {n} parameters",
        x0.len()
    );
    options.validate();
}

fn empty_report(options: &LmOptions) -> LmReport {
    LmReport {
        termination: Termination::NoProgress,
        iterations: 0,
        residual_evaluations: 0,
        failed_evaluations: 0,
        rejected_steps: 0,
        cost_history: Vec::with_capacity(options.max_iterations.min(4096) + 1),
        initial_sum_of_squares: f64::NAN,
        final_sum_of_squares: f64::NAN,
        rank: 0,
    }
}

/// What the trust-region iteration needs of a problem, whatever form its linearisation takes:
/// each backend owns the linear algebra of its damped subproblem.
trait Backend {
    /// The sum of squares at x0.
    fn start(&mut self, x: &[f64]) -> Result<f64, EvaluationFailed>;
    /// Linearises at the accepted x and writes the column norms of J; false if that failed or
    /// gave non-finite values.
    fn linearise(&mut self, x: &[f64], column_norms: &mut [f64]) -> bool;
    /// Prepares the damped subproblem of the last linearisation for the column scaling
    /// `diag`, and writes the gradient `J^T r` there.
    fn compress(
        &mut self,
        diag: &[f64],
        rank_rcond: f64,
        gradient: &mut [f64],
    ) -> Result<Route, DecompositionFailed>;
    /// Numerical rank of the last linearisation.
    fn rank(&self) -> usize;
    /// The damped step for the radius `delta` (the lambda iteration warm-started at `par`).
    fn step(&mut self, delta: f64, par: f64) -> DampedStep;
    /// The scaled step `D p` of the last [`Self::step`] over the unknowns the iteration sees.
    fn scaled_step(&self, out: &mut [f64]);
    /// `||J p||^2` of the last step, over every unknown.
    fn model_norm_sq(&self) -> f64;
    /// The sum of squares at a trial point `x`, the accepted one plus `step`.
    fn trial(&mut self, x: &[f64], step: &[f64]) -> Result<f64, EvaluationFailed>;
    /// `ss - ss_trial` between the accepted and the last trial point, for `ss_trial <= ss`.
    fn reduction(&mut self, ss: f64, ss_trial: f64) -> f64;
    /// The last trial point becomes the accepted one.
    fn accept(&mut self);
    /// `||D x||^2` of unknowns the backend keeps to itself, at the accepted point (zero but
    /// for the block backend's private unknowns).
    fn private_scaled_norm_sq(&self) -> f64 {
        0.0
    }
    /// The largest cosine between the residuals and a Jacobian column of those unknowns.
    fn private_gradient_cosine(&self, fnorm: f64) -> f64 {
        let _ = fnorm;
        0.0
    }
}

/// The delegation of a backend's step to its [`StepSolver`].
macro_rules! step_solver_backend {
    () => {
        fn rank(&self) -> usize {
            self.solver.rank()
        }

        fn step(&mut self, delta: f64, par: f64) -> DampedStep {
            self.solver.lm_step(delta, par)
        }

        fn scaled_step(&self, out: &mut [f64]) {
            self.solver.scaled_step(out);
        }

        fn model_norm_sq(&self) -> f64 {
            self.solver.model_norm_sq()
        }
    };
}
pub(crate) use step_solver_backend;

/// Acceptance threshold on actual / predicted reduction (MINPACK `p0001`).
const ACCEPT_RATIO: f64 = 1e-4;

/// On a failed evaluation the radius becomes this fraction of the failed step's length.
const FAILURE_SHRINK: f64 = 0.25;

/// Consecutive failed evaluations after which the run gives up. Each one divides the radius by
/// at least 4, so 50 of them shrink it by 1e30: beyond the resolution of x whenever `||D x||` is
/// nonzero (the radius test fires long before); the cap matters only for x = 0.
const MAX_CONSECUTIVE_FAILURES: usize = 50;

/// The trust-region iteration from x0; returns why it stopped, with the accepted x in `ws.x`.
fn solve<B: Backend>(
    ws: &mut Core,
    backend: &mut B,
    opts: &LmOptions,
    report: &mut LmReport,
    x0: &[f64],
) -> Termination {
    let opts = *opts;
    let n = ws.n;
    let eps = f64::EPSILON;

    ws.x.copy_from_slice(x0);
    report.residual_evaluations = 1;
    let Ok(mut ss) = backend.start(&ws.x) else {
        return Termination::InitialEvaluationFailed;
    };
    if !ss.is_finite() {
        return Termination::InitialEvaluationFailed;
    }
    let mut fnorm = ss.sqrt();
    report.cost_history.push(ss);
    report.initial_sum_of_squares = ss;
    report.final_sum_of_squares = ss;

    let mut par = 0.0;
    let mut delta = 0.0;
    let mut xnorm = 0.0;
    let mut accepted_any = false;

    loop {
        // ---- outer iteration: a new Jacobian at the current (accepted) x ----
        if report.iterations >= opts.max_iterations {
            return Termination::MaxIterations;
        }
        let jac_ok = backend.linearise(&ws.x, &mut ws.column_norms);
        report.iterations += 1;
        if !jac_ok {
            return Termination::JacobianEvaluationFailed;
        }
        let first = report.iterations == 1;
        if first {
            for (d, &c) in ws.diag.iter_mut().zip(&ws.column_norms) {
                *d = if c == 0.0 { 1.0 } else { c };
            }
            xnorm = full_norm(
                scaled_norm(&ws.diag, &ws.x),
                backend.private_scaled_norm_sq(),
            );
            delta = opts.step_bound * xnorm;
            if delta == 0.0 {
                delta = opts.step_bound;
            }
        } else {
            for (d, &c) in ws.diag.iter_mut().zip(&ws.column_norms) {
                *d = d.max(c);
            }
        }

        let route = backend.compress(&ws.diag, opts.rank_rcond, &mut ws.gradient);
        match route {
            Ok(Route::Cholesky) => ws.counts.cholesky += 1,
            Ok(Route::Qr) => ws.counts.qr += 1,
            Ok(Route::Gram) => ws.counts.gram += 1,
            Ok(Route::GramRejected | Route::GramTruncated) => ws.counts.gram_rejected += 1,
            // No step direction can be computed; the current point is the best one known.
            Err(_) => return Termination::NoProgress,
        }
        let rank = backend.rank();
        report.rank = rank;
        if first && rank < n && !opts.allow_rank_deficient {
            return Termination::RankDeficient { rank };
        }
        if ss == 0.0 {
            return Termination::ZeroResidual;
        }

        // MINPACK's gradient test: largest cosine between r and a column of J.
        let mut gnorm: f64 = backend.private_gradient_cosine(fnorm);
        for (&g, &c) in ws.gradient.iter().zip(&ws.column_norms) {
            if c != 0.0 {
                gnorm = gnorm.max((g / (c * fnorm)).abs());
            }
        }
        if gnorm <= opts.gtol {
            return Termination::Gtol;
        }

        // Failed evaluations in the current streak of rejections.
        let mut failures_since_accept = 0usize;
        let mut consecutive_failures = 0usize;
        loop {
            // ---- inner iteration: trial steps until one is accepted ----
            let damped = backend.step(delta, par);
            par = damped.par;
            let pnorm = damped.norm;
            backend.scaled_step(&mut ws.scaled_step);
            for (((p, &dp), &d), (xt, &x)) in ws
                .step
                .iter_mut()
                .zip(&ws.scaled_step)
                .zip(&ws.diag)
                .zip(ws.x_trial.iter_mut().zip(&ws.x))
            {
                *p = dp / d;
                *xt = x + *p;
            }
            if !accepted_any {
                delta = delta.min(pnorm);
            }

            report.residual_evaluations += 1;
            let ss_trial =
                backend
                    .trial(&ws.x_trial, &ws.step)
                    .unwrap_or_else(|EvaluationFailed| {
                        report.failed_evaluations += 1;
                        f64::NAN
                    });
            if !ss_trial.is_finite() {
                report.rejected_steps += 1;
                failures_since_accept += 1;
                consecutive_failures += 1;
                delta = FAILURE_SHRINK * delta.min(pnorm);
                par /= FAILURE_SHRINK;
                if consecutive_failures >= MAX_CONSECUTIVE_FAILURES
                    || delta <= opts.xtol.max(eps) * xnorm
                {
                    return Termination::NoProgress;
                }
                continue;
            }
            consecutive_failures = 0;
            let fnorm_trial = ss_trial.sqrt();

            // Scaled actual reduction; see the module documentation for the product form.
            let actred = if 0.1 * fnorm_trial >= fnorm {
                -1.0
            } else if ss_trial > ss {
                // The compensated sums are the reference for the sign: never accept a step
                // whose computed cost went up, even by an ulp.
                (ss - ss_trial) / ss
            } else {
                backend.reduction(ss, ss_trial) / ss
            };
            // Scaled predicted reduction and directional derivative.
            let temp1 = backend.model_norm_sq().sqrt() / fnorm;
            let temp2 = if pnorm == 0.0 {
                0.0
            } else {
                par.sqrt() * pnorm / fnorm
            };
            let prered = temp1 * temp1 + temp2 * temp2 / 0.5;
            let dirder = -(temp1 * temp1 + temp2 * temp2);
            let ratio = if prered != 0.0 { actred / prered } else { 0.0 };

            // MINPACK's radius update.
            if ratio <= 0.25 {
                let mut temp = if actred >= 0.0 {
                    0.5
                } else {
                    0.5 * dirder / (dirder + 0.5 * actred)
                };
                if 0.1 * fnorm_trial >= fnorm || temp < 0.1 {
                    temp = 0.1;
                }
                delta = temp * delta.min(pnorm / 0.1);
                par /= temp;
            } else if par == 0.0 || ratio >= 0.75 {
                delta = pnorm / 0.5;
                par *= 0.5;
            }

            let accepted = ratio >= ACCEPT_RATIO;
            if accepted {
                std::mem::swap(&mut ws.x, &mut ws.x_trial);
                backend.accept();
                ss = ss_trial;
                fnorm = fnorm_trial;
                xnorm = full_norm(
                    scaled_norm(&ws.diag, &ws.x),
                    backend.private_scaled_norm_sq(),
                );
                report.cost_history.push(ss);
                report.final_sum_of_squares = ss;
                accepted_any = true;
                failures_since_accept = 0;
                if ss == 0.0 {
                    return Termination::ZeroResidual;
                }
            } else {
                report.rejected_steps += 1;
            }

            // MINPACK's convergence tests.
            let ftol_met = actred.abs() <= opts.ftol && prered <= opts.ftol && 0.5 * ratio <= 1.0;
            let xtol_met = delta <= opts.xtol * xnorm;
            // A radius that collapsed while trial points kept failing is not convergence.
            let collapsed_on_failures = failures_since_accept > 0;
            match (ftol_met, xtol_met) {
                (true, true) if !collapsed_on_failures => return Termination::FtolAndXtol,
                (true, _) => return Termination::Ftol,
                (false, true) if collapsed_on_failures => return Termination::NoProgress,
                (false, true) => return Termination::Xtol,
                (false, false) => {}
            }
            if actred.abs() <= eps && prered <= eps && 0.5 * ratio <= 1.0 {
                return Termination::Ftol;
            }
            if delta <= eps * xnorm {
                return if collapsed_on_failures {
                    Termination::NoProgress
                } else {
                    Termination::Xtol
                };
            }
            if gnorm <= eps {
                return Termination::Gtol;
            }
            if accepted {
                break;
            }
        }
    }
}

fn all_finite(jacobian: MatRef<'_, f64>) -> bool {
    (0..jacobian.ncols()).all(|j| jacobian.col(j).iter().all(|v| v.is_finite()))
}

/// `sqrt(norm^2 + private_sq)`: `||D x||` with the private unknowns' part.
fn full_norm(norm: f64, private_sq: f64) -> f64 {
    if private_sq == 0.0 {
        norm
    } else {
        (norm * norm + private_sq).sqrt()
    }
}

/// `||D x||`, scaled so that it neither overflows nor underflows.
fn scaled_norm(diag: &[f64], x: &[f64]) -> f64 {
    let largest = diag
        .iter()
        .zip(x)
        .fold(0.0_f64, |acc, (&d, &xi)| acc.max((d * xi).abs()));
    if largest == 0.0 || !largest.is_finite() {
        return largest;
    }
    let sum: f64 = diag
        .iter()
        .zip(x)
        .map(|(&d, &xi)| {
            let t = d * xi / largest;
            t * t
        })
        .sum();
    largest * sum.sqrt()
}

/// The Euclidean norm of a column: a plain sum of squares with four accumulators, which is
/// several times faster than faer's overflow-safe `norm_l2` (a quarter of the run time on the
/// 7140-row all-pairs problem); MINPACK's `enorm` idea of rescaling is kept for the rare column
/// whose sum of squares overflows or underflows.
pub(crate) fn column_norm(column: &[f64]) -> f64 {
    let mut acc = [0.0_f64; 4];
    let chunks = column.chunks_exact(4);
    let tail = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            acc[k] += c[k] * c[k];
        }
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for v in tail {
        sum += v * v;
    }
    if sum.is_finite() && sum > 1e-280 {
        return sum.sqrt();
    }
    let scale = column.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if !(scale > 0.0) || !scale.is_finite() {
        return if scale.is_nan() { f64::NAN } else { scale };
    }
    scale
        * column
            .iter()
            .map(|v| (v / scale) * (v / scale))
            .sum::<f64>()
            .sqrt()
}

#[cfg(test)]
mod tests {
    #[test]
    fn column_norm_is_accurate_and_safe_at_the_extremes() {
        let v: Vec<f64> = (1..=7).map(f64::from).collect();
        assert!((column_norm(&v) - 140f64.sqrt()).abs() < 1e-14);
        assert_eq!(column_norm(&[]), 0.0);
        assert_eq!(column_norm(&[0.0; 5]), 0.0);
        let big = [3e200, 4e200];
        assert!((column_norm(&big) / 5e200 - 1.0).abs() < 1e-15);
        let tiny = [3e-200, 4e-200];
        assert!((column_norm(&tiny) / 5e-200 - 1.0).abs() < 1e-15);
        assert!(column_norm(&[1.0, f64::NAN]).is_nan());
        assert_eq!(column_norm(&[1.0, f64::INFINITY]), f64::INFINITY);
    }

    use super::*;

    #[test]
    fn scaled_norm_survives_extreme_magnitudes() {
        let d = [1.0, 1.0];
        assert!((scaled_norm(&d, &[3e200, 4e200]) - 5e200).abs() <= 1e186);
        assert!((scaled_norm(&d, &[3e-200, 4e-200]) - 5e-200).abs() <= 1e-214);
        assert_eq!(scaled_norm(&d, &[0.0, 0.0]), 0.0);
    }

    #[test]
    fn termination_classification() {
        for t in [
            Termination::Ftol,
            Termination::Xtol,
            Termination::FtolAndXtol,
            Termination::Gtol,
            Termination::ZeroResidual,
        ] {
            assert!(t.converged(), "{t:?}");
        }
        for t in [
            Termination::MaxIterations,
            Termination::InitialEvaluationFailed,
            Termination::JacobianEvaluationFailed,
            Termination::NoProgress,
            Termination::RankDeficient { rank: 3 },
        ] {
            assert!(!t.converged(), "{t:?}");
        }
        assert!(
            Termination::RankDeficient { rank: 3 }
                .to_string()
                .contains("rank 3")
        );
    }
}
