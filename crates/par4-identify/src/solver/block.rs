//! The block-sparse backend: problems whose residuals come in blocks that each depend on the
//! shared unknowns and on one private unknown of their own (in par4, the four joint residuals
//! of a measured point and its plate rotation theta).
//!
//! The Jacobian is `[J_s | blockdiag(t_k)]`, so `J^T J` has a dense shared block `H_ss`, a
//! diagonal private block `h_k = |t_k|^2` and couplings `b_k = J_k^T t_k`. Every private
//! unknown is an unknown of the trust region like the shared ones (its scaling, its share of
//! `||D p||`, its gradient test); only the damped system is solved by block elimination: for
//! each lambda,
//!
//! S(lambda) = H_ss + lambda D_s^2 - sum_k b_k b_k^T / (h_k + lambda d_k^2)
//!
//! gives the shared step, and each private step follows by back-substitution, so lmpar's
//! iteration on lambda costs O(blocks x shared^2) per evaluation and the memory is
//! O(blocks x shared), whatever the number of blocks. Rank decisions are made on S(0), the
//! information on the shared unknowns: when it is not certified full rank, the shared step is
//! restricted to its kept eigenvectors, as the spectral routes of the other backends do.
//!
//! The problem may also refine the private unknowns at each trial point
//! ([`BlockSparseProblem::refine_private`], variable projection).
//!
//! The blocks are processed in chunks of a fixed size, in parallel on the current rayon pool;
//! the chunk results are added in chunk order, so a run is reproducible bit for bit on any
//! number of threads. Every buffer is allocated once per run.

use std::ops::Range;
use std::sync::{Mutex, TryLockError};

use faer::{Accum, Mat, MatMut, Par};
use rayon::prelude::*;

use super::factor::{
    DecompositionFailed, Route, ScaledGram, cholesky, cholesky_solve, kept_directions,
};
use super::lmpar::{DampedStep, DampedSystem, lm_parameter};
use super::loss::Loss;
use super::sums::{compensated_dot, reduction, sum_of_squares};
use super::{
    Backend, Core, EvaluationFailed, LmOptions, LmReport, check_shape, empty_report, solve,
};

/// A least-squares problem of blocks of residuals, each block depending on the shared
/// unknowns and on one private unknown of its own.
///
/// Every method takes `&self` and a [`Self::Context`], so that chunks of blocks are evaluated in
/// parallel; `blocks` is a range of block indices and the slices passed with it hold that
/// range only.
pub trait BlockSparseProblem: Sync {
    /// What every block's evaluation shares at one value of the shared unknowns (for example
    /// the kinematic model of a geometry): computed once per evaluation.
    type Context: Sync;
    /// Number of shared unknowns.
    fn shared_count(&self) -> usize;
    /// Number of blocks (and of private unknowns).
    fn block_count(&self) -> usize;
    /// Residuals per block.
    fn rows_per_block(&self) -> usize;
    /// The context at the shared unknowns `shared`; Err when the model cannot be evaluated
    /// there (the solver then treats the point as a failed evaluation).
    fn context(&self, shared: &[f64]) -> Result<Self::Context, EvaluationFailed>;
    /// The residuals of `blocks` at their private unknowns `private` into `residuals`.
    fn residuals(
        &self,
        context: &Self::Context,
        blocks: Range<usize>,
        private: &[f64],
        residuals: &mut [f64],
    ) -> Result<(), EvaluationFailed>;
    /// The Jacobian of the residuals of `blocks`: with respect to the shared unknowns into
    /// `shared` (one row per residual; every entry is to be written, zeros included) and with
    /// respect to each block's private unknown into `private_column`.
    fn jacobian(
        &self,
        context: &Self::Context,
        blocks: Range<usize>,
        private: &[f64],
        shared: MatMut<'_, f64>,
        private_column: &mut [f64],
    ) -> Result<(), EvaluationFailed>;
    /// May move the private unknowns of `blocks` to lower each block's own cost, keeping
    /// `residuals` up to date (variable projection). Called at the start and at every trial
    /// point while it pays (see [`levenberg_marquardt_block`]). The default does nothing.
    fn refine_private(
        &self,
        context: &Self::Context,
        blocks: Range<usize>,
        private: &mut [f64],
        residuals: &mut [f64],
    ) {
        let _ = (context, blocks, private, residuals);
    }
}

/// The outcome of [`levenberg_marquardt_block`].
#[derive(Debug, Clone, PartialEq)]
pub struct BlockResult {
    /// The shared unknowns at the best point found.
    pub shared: Vec<f64>,
    /// The private unknowns there, one per block.
    pub private: Vec<f64>,
    /// The residuals there (NaN if the start could not be evaluated).
    pub residuals: Vec<f64>,
    /// Statistics and the reason for stopping. Its rank is that of the shared unknowns' system.
    pub report: LmReport,
}

/// Blocks per chunk: large enough that a chunk's private n x n accumulator is cheap next to
/// its blocks (64 blocks are 256 rows), small enough that a campaign of a hundred points is
/// already split between two cores. Fixed, so that the sums do not depend on the thread count.
const CHUNK: usize = 64;

/// A refinement of the private unknowns that gains less than this fraction of the step's own
/// reduction is not worth its evaluations: it stops for the rest of the run.
const REFINE_WORTH: f64 = 0.01;

/// One chunk's results, kept until they are summed in chunk order.
struct ChunkWork {
    gram: Mat<f64>,
    /// Its share of the shared gradient.
    sums: Vec<f64>,
}

/// The buffers a chunk needs only while it is processed: one set per thread that can run at
/// once, not one per chunk, so that their memory does not grow with the number of blocks.
struct Scratch {
    /// The chunk's Jacobian rows over the shared unknowns, or its weighted couplings;
    /// row-major.
    rows: Vec<f64>,
    private_column: Vec<f64>,
    /// The chunk's corrected residuals, with a robust loss.
    corrected: Vec<f64>,
}

/// A pool of [`Scratch`] sets. A task takes a free set for the length of one chunk; chunks
/// make no rayon calls, so with at least one set per thread one is always free.
struct ScratchPool {
    sets: Vec<Mutex<Scratch>>,
}

impl ScratchPool {
    fn new(chunk_rows: usize, n: usize, chunk_count: usize) -> Self {
        let sets = rayon::current_num_threads().min(chunk_count).max(1);
        Self {
            sets: (0..sets)
                .map(|_| {
                    Mutex::new(Scratch {
                        rows: vec![0.0; chunk_rows * n],
                        private_column: vec![0.0; chunk_rows],
                        corrected: vec![0.0; chunk_rows],
                    })
                })
                .collect(),
        }
    }

    /// Runs `f` with a free set.
    fn with<R>(&self, f: impl FnOnce(&mut Scratch) -> R) -> R {
        loop {
            for set in &self.sets {
                match set.try_lock() {
                    Ok(mut scratch) => return f(&mut scratch),
                    // A chunk that panicked left only scratch behind, which is rewritten.
                    Err(TryLockError::Poisoned(poisoned)) => return f(&mut poisoned.into_inner()),
                    Err(TryLockError::WouldBlock) => {}
                }
            }
            // Only reached when the pool was built for fewer threads than now run it.
            std::thread::yield_now();
        }
    }
}

/// A linearisation of a block-sparse problem: `H_ss` (or, projected, `S(0)`), the shared
/// gradient, and per block the coupling, curvature and slope of its private unknown.
pub(crate) struct Linearisation {
    n: usize,
    rows: usize,
    chunks: Vec<ChunkWork>,
    scratch: ScratchPool,
    /// Per block: `b_k = J_k^T t_k` (n entries), `h_k = |t_k|^2` and `t_k . r_k`.
    coupling: Vec<f64>,
    curvature: Vec<f64>,
    slope: Vec<f64>,
    /// `H_ss = J_s^T J_s`, or with `project`, `S(0) = sum_k J_k^T (I - P_k) J_k`.
    pub(crate) information: Mat<f64>,
    /// `J_s^T r`, or with `project`, `J_s^T (I - P) r`.
    pub(crate) gradient: Vec<f64>,
}

impl Linearisation {
    pub(crate) fn new(n: usize, blocks: usize, rows: usize) -> Self {
        let chunk_count = blocks.div_ceil(CHUNK).max(1);
        let chunk_rows = CHUNK.min(blocks.max(1)) * rows;
        Self {
            n,
            rows,
            chunks: (0..chunk_count)
                .map(|_| ChunkWork {
                    gram: Mat::zeros(n, n),
                    sums: vec![0.0; n],
                })
                .collect(),
            scratch: ScratchPool::new(chunk_rows, n, chunk_count),
            coupling: vec![0.0; blocks * n],
            curvature: vec![0.0; blocks],
            slope: vec![0.0; blocks],
            information: Mat::zeros(n, n),
            gradient: vec![0.0; n],
        }
    }

    /// Linearises `problem` at (`shared`, `private`), whose residuals are `residuals`. With
    /// `project`, each block's rows are projected off its private column first, which gives
    /// the information on the shared unknowns without the cancellation of `H_ss - B H^-1 B^T`.
    pub(crate) fn linearise<P: BlockSparseProblem + ?Sized>(
        &mut self,
        problem: &P,
        shared: &[f64],
        private: &[f64],
        residuals: &[f64],
        project: bool,
        loss: &Loss,
    ) -> Result<(), EvaluationFailed> {
        let context = problem.context(shared)?;
        let (n, rows) = (self.n, self.rows);
        let blocks = private.len();
        let pool = &self.scratch;
        let work = |c: usize,
                    chunk: &mut ChunkWork,
                    coupling: &mut [f64],
                    curvature: &mut [f64],
                    slope: &mut [f64]|
         -> Result<(), EvaluationFailed> {
            pool.with(|scratch| {
                let start = c * CHUNK;
                let range = start..(start + CHUNK).min(blocks);
                let count = range.len();
                let raw = &residuals[start * rows..(start + count) * rows];
                let column = &mut scratch.private_column[..count * rows];
                // Row-major, so that each residual's row is a contiguous slice for the updates
                // below; the problem writes every entry.
                let buffer = &mut scratch.rows[..count * rows * n];
                problem.jacobian(
                    &context,
                    range.clone(),
                    &private[range],
                    MatMut::from_row_major_slice_mut(buffer, count * rows, n),
                    column,
                )?;
                let r: &[f64] = if loss.is_squared() {
                    raw
                } else {
                    // Triggs' correction of each block: its residuals, its rows over the
                    // shared unknowns (row-major, so a column's entries are n apart) and its
                    // private column.
                    let corrected = &mut scratch.corrected[..count * rows];
                    corrected.copy_from_slice(raw);
                    for j in 0..count {
                        let block = &raw[j * rows..(j + 1) * rows];
                        let corrector = loss.corrector(block);
                        corrector.correct_residuals(&mut corrected[j * rows..(j + 1) * rows]);
                        let shared_rows = &mut buffer[j * rows * n..(j + 1) * rows * n];
                        for c in 0..n {
                            corrector.correct_column(block, &mut shared_rows[c..], n);
                        }
                        corrector.correct_column(block, &mut column[j * rows..(j + 1) * rows], 1);
                    }
                    corrected
                };
                let gradient = &mut chunk.sums;
                gradient.fill(0.0);
                for j in 0..count {
                    let t = &column[j * rows..(j + 1) * rows];
                    let rj = &r[j * rows..(j + 1) * rows];
                    let htt: f64 = t.iter().map(|v| v * v).sum();
                    curvature[j] = htt;
                    slope[j] = t.iter().zip(rj).map(|(a, b)| a * b).sum();
                    // b_k = J_k^T t_k and J_k^T r_k, row by row.
                    let b = &mut coupling[j * n..(j + 1) * n];
                    b.fill(0.0);
                    let block = &mut buffer[j * rows * n..(j + 1) * rows * n];
                    for ((row, &ti), &ri) in block.chunks_exact(n).zip(t).zip(rj) {
                        for ((bv, gv), &x) in b.iter_mut().zip(gradient.iter_mut()).zip(row) {
                            *bv += ti * x;
                            *gv += ri * x;
                        }
                    }
                    if project && htt > 0.0 {
                        // Each row projected off t_k: J_k - t_k b_k^T / |t_k|^2.
                        for (row, &ti) in block.chunks_exact_mut(n).zip(t) {
                            let scale = ti / htt;
                            for (x, &bv) in row.iter_mut().zip(b.iter()) {
                                *x -= scale * bv;
                            }
                        }
                    }
                }
                if project {
                    // The projected rows' gradient: J_s^T (I - P) r = J_s^T r - sum_k b_k t_k.r_k / h_k.
                    for j in 0..count {
                        let htt = curvature[j];
                        if htt > 0.0 {
                            let scale = slope[j] / htt;
                            for (gv, &bv) in gradient.iter_mut().zip(&coupling[j * n..(j + 1) * n])
                            {
                                *gv -= scale * bv;
                            }
                        }
                    }
                }
                let jacobian = faer::MatRef::from_row_major_slice(buffer, count * rows, n);
                // Only the lower triangle of the Gram matrix: the sums read no other.
                faer::linalg::matmul::triangular::matmul(
                    chunk.gram.as_mut(),
                    faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
                    Accum::Replace,
                    jacobian.transpose(),
                    faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                    jacobian,
                    faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                    1.0,
                    Par::Seq,
                );
                Ok(())
            })
        };
        let chunk_count = blocks.div_ceil(CHUNK);
        let chunks = &mut self.chunks[..chunk_count];
        if chunk_count <= 1 {
            for (c, chunk) in chunks.iter_mut().enumerate() {
                work(
                    c,
                    chunk,
                    &mut self.coupling,
                    &mut self.curvature,
                    &mut self.slope,
                )?;
            }
        } else {
            chunks
                .par_iter_mut()
                .zip(self.coupling.par_chunks_mut(CHUNK * n))
                .zip(self.curvature.par_chunks_mut(CHUNK))
                .zip(self.slope.par_chunks_mut(CHUNK))
                .enumerate()
                .try_for_each(|(c, (((chunk, coupling), curvature), slope))| {
                    work(c, chunk, coupling, curvature, slope)
                })?;
        }
        // Summed in chunk order, so the result does not depend on the thread count.
        self.information.fill(0.0);
        self.gradient.fill(0.0);
        for chunk in chunks.iter() {
            for j in 0..n {
                for i in j..n {
                    self.information[(i, j)] += chunk.gram[(i, j)];
                }
                self.gradient[j] += chunk.sums[j];
            }
        }
        for j in 0..n {
            for i in 0..j {
                self.information[(i, j)] = self.information[(j, i)];
            }
        }
        let finite = self.gradient.iter().all(|v| v.is_finite())
            && self.curvature.iter().all(|v| v.is_finite())
            && self.slope.iter().all(|v| v.is_finite())
            && (0..n).all(|j| self.information.col(j).iter().all(|v| v.is_finite()));
        if finite {
            Ok(())
        } else {
            Err(EvaluationFailed)
        }
    }

    /// `sum_k w_k b_k b_k^T` into `out` (n x n) with the block weights `weight`, chunk by chunk
    /// in parallel and summed in chunk order.
    fn weighted_couplings(&mut self, weight: &[f64], out: &mut Mat<f64>) {
        let n = self.n;
        let blocks = weight.len();
        let chunk_count = blocks.div_ceil(CHUNK);
        let coupling = &self.coupling;
        let pool = &self.scratch;
        let work = |c: usize, chunk: &mut ChunkWork| {
            pool.with(|scratch| {
                let start = c * CHUNK;
                let count = (start + CHUNK).min(blocks) - start;
                // Row-major: block k's row is its coupling (contiguous) times sqrt(w_k).
                let buffer = &mut scratch.rows[..count * n];
                for ((row, b), &w) in buffer
                    .chunks_exact_mut(n)
                    .zip(coupling[start * n..(start + count) * n].chunks_exact(n))
                    .zip(&weight[start..start + count])
                {
                    let root = w.sqrt();
                    for (v, &x) in row.iter_mut().zip(b) {
                        *v = root * x;
                    }
                }
                let rows = faer::MatRef::from_row_major_slice(buffer, count, n);
                // The lower triangle only; the sum below mirrors it.
                faer::linalg::matmul::triangular::matmul(
                    chunk.gram.as_mut(),
                    faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
                    Accum::Replace,
                    rows.transpose(),
                    faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                    rows,
                    faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                    1.0,
                    Par::Seq,
                );
            })
        };
        let chunks = &mut self.chunks[..chunk_count];
        if chunk_count <= 1 {
            for (c, chunk) in chunks.iter_mut().enumerate() {
                work(c, chunk);
            }
        } else {
            chunks
                .par_iter_mut()
                .enumerate()
                .for_each(|(c, chunk)| work(c, chunk));
        }
        out.fill(0.0);
        for chunk in chunks.iter() {
            for j in 0..n {
                for i in j..n {
                    out[(i, j)] += chunk.gram[(i, j)];
                }
            }
        }
        for j in 0..n {
            for i in 0..j {
                out[(i, j)] = out[(j, i)];
            }
        }
    }
}

/// The reduced information matrix `S(0) = sum_k J_k^T (I - P_k) J_k` of the shared unknowns
/// at (`shared`, `private`), whose residuals are `residuals`: the covariance of the shared
/// unknowns is sigma^2 S^-1 with the private unknowns eliminated.
pub(crate) fn reduced_information<P: BlockSparseProblem + ?Sized>(
    problem: &P,
    shared: &[f64],
    private: &[f64],
    residuals: &[f64],
    loss: &Loss,
) -> Result<Mat<f64>, EvaluationFailed> {
    let mut linearisation = Linearisation::new(
        problem.shared_count(),
        problem.block_count(),
        problem.rows_per_block(),
    );
    linearisation.linearise(problem, shared, private, residuals, true, loss)?;
    Ok(linearisation.information)
}

/// The damped system of one linearisation, solved by eliminating the private unknowns.
struct SchurSystem {
    n: usize,
    /// The scaling of the shared and of the private unknowns.
    diag_shared: Vec<f64>,
    diag_private: Vec<f64>,
    /// The kept directions of the shared unknowns (scaled coordinates), when S(0) is not
    /// certified full rank.
    kept: Option<Mat<f64>>,
    lambda: f64,
    /// Per block, `1 / (h_k + lambda d_k^2)` (0 where that is 0).
    weight: Vec<f64>,
    /// S(lambda) (unscaled) and the Cholesky factor of its scaled, possibly restricted, form,
    /// and S(0).
    reduced: Mat<f64>,
    at_zero: Mat<f64>,
    factor: Vec<f64>,
    /// The step of the last solve (unscaled), shared and private.
    step_shared: Vec<f64>,
    step_private: Vec<f64>,
    /// Right-hand sides and solutions of the eliminations.
    rhs_shared: Vec<f64>,
    rhs_private: Vec<f64>,
    out_private: Vec<f64>,
    v_shared: Vec<f64>,
    restricted: Vec<f64>,
    restricted_matrix: Vec<f64>,
    product: Vec<f64>,
    /// Scratch of the rank decision on S(0).
    certification: ScaledGram,
}

impl SchurSystem {
    fn new(n: usize, blocks: usize) -> Self {
        Self {
            n,
            diag_shared: vec![1.0; n],
            diag_private: vec![1.0; blocks],
            kept: None,
            lambda: f64::NAN,
            weight: vec![0.0; blocks],
            reduced: Mat::zeros(n, n),
            at_zero: Mat::zeros(n, n),
            factor: vec![0.0; n * n],
            step_shared: vec![0.0; n],
            step_private: vec![0.0; blocks],
            rhs_shared: vec![0.0; n],
            rhs_private: vec![0.0; blocks],
            out_private: vec![0.0; blocks],
            v_shared: vec![0.0; n],
            restricted: vec![0.0; n],
            restricted_matrix: vec![0.0; n * n],
            product: vec![0.0; n],
            certification: ScaledGram::new(n),
        }
    }

    /// The dimension of the shared system that is factored.
    fn dimension(&self) -> usize {
        self.kept.as_ref().map_or(self.n, |k| k.ncols())
    }

    /// Factors S(lambda), scaled and restricted to the kept directions.
    fn factor_at(&mut self, lambda: f64, linearisation: &mut Linearisation) {
        let n = self.n;
        for (w, (&h, &d)) in self
            .weight
            .iter_mut()
            .zip(linearisation.curvature.iter().zip(&self.diag_private))
        {
            let denominator = h + lambda * d * d;
            *w = if denominator > 0.0 {
                1.0 / denominator
            } else {
                0.0
            };
        }
        if lambda == 0.0 && self.kept.is_none() {
            // The rank decision certified S(0) by factoring it with these scales: that factor
            // is the one needed.
            self.reduced.copy_from(&self.at_zero);
            self.factor
                .copy_from_slice(&self.certification.zero_factor()[..n * n]);
            self.lambda = lambda;
            return;
        }
        if lambda == 0.0 {
            // S(0) is the matrix whose rank `compress` judged.
            self.reduced.copy_from(&self.at_zero);
        } else {
            linearisation.weighted_couplings(&self.weight, &mut self.reduced);
            for j in 0..n {
                for i in 0..n {
                    self.reduced[(i, j)] = linearisation.information[(i, j)] - self.reduced[(i, j)];
                }
                self.reduced[(j, j)] += lambda * self.diag_shared[j] * self.diag_shared[j];
            }
        }
        let d = &self.diag_shared;
        let r = self.dimension();
        let reduced = &self.reduced;
        let scaled = |i: usize, j: usize| reduced[(i, j)] / (d[i] * d[j]);
        let matrix = &mut self.restricted_matrix[..r * r];
        match &self.kept {
            None => {
                for i in 0..n {
                    for j in 0..n {
                        matrix[i * n + j] = scaled(i, j);
                    }
                }
            }
            Some(kept) => {
                // V^T G V, column by column of V.
                let gv = &mut self.product;
                for b in 0..r {
                    for (i, g) in gv.iter_mut().enumerate() {
                        *g = (0..n).map(|j| scaled(i, j) * kept[(j, b)]).sum();
                    }
                    for a in 0..r {
                        matrix[a * r + b] = (0..n).map(|i| kept[(i, a)] * gv[i]).sum();
                    }
                }
            }
        }
        // S(lambda) is positive definite on the kept directions for lambda >= 0; a failure
        // (rounding at lambda = 0 on a direction at the rank threshold) is met by a tiny shift.
        if !cholesky(matrix, r, 0.0, &mut self.factor[..r * r]) {
            let shift = 1e-12 * (0..r).map(|i| matrix[i * r + i]).fold(0.0, f64::max);
            let _ = cholesky(
                matrix,
                r,
                shift.max(f64::MIN_POSITIVE),
                &mut self.factor[..r * r],
            );
        }
        self.lambda = lambda;
    }

    /// Solves S(lambda) x = rhs (unscaled), in place.
    fn solve_shared(&mut self, rhs: &mut [f64]) {
        let n = self.n;
        let r = self.dimension();
        let d = &self.diag_shared;
        match &self.kept {
            None => {
                for (v, &di) in rhs.iter_mut().zip(d) {
                    *v /= di;
                }
                cholesky_solve(&self.factor[..r * r], r, rhs);
                for (v, &di) in rhs.iter_mut().zip(d) {
                    *v /= di;
                }
            }
            Some(kept) => {
                let y = &mut self.restricted[..r];
                for (a, ya) in y.iter_mut().enumerate() {
                    *ya = (0..n).map(|i| kept[(i, a)] * rhs[i] / d[i]).sum();
                }
                cholesky_solve(&self.factor[..r * r], r, y);
                for i in 0..n {
                    rhs[i] = (0..r).map(|a| kept[(i, a)] * y[a]).sum::<f64>() / d[i];
                }
            }
        }
    }
}

/// The system of the current linearisation as lmpar sees it.
struct Damped<'a> {
    system: &'a mut SchurSystem,
    linearisation: &'a mut Linearisation,
}

impl Damped<'_> {
    /// The full solve at the current factor: `[S, B; B^T, H + lambda D^2] (x_s, x_p) =
    /// (rhs_s, rhs_p)` by elimination, from the system's right-hand sides: the shared part
    /// replaces `rhs_shared`, the private part goes to `out_private`.
    fn eliminate(&mut self) {
        let n = self.system.n;
        let coupling = &self.linearisation.coupling;
        let system = &mut *self.system;
        for (k, (&w, &rp)) in system.weight.iter().zip(&system.rhs_private).enumerate() {
            if w > 0.0 {
                let b = &coupling[k * n..(k + 1) * n];
                for (v, &bk) in system.rhs_shared.iter_mut().zip(b) {
                    *v -= w * rp * bk;
                }
            }
        }
        let mut rhs = std::mem::take(&mut system.rhs_shared);
        system.solve_shared(&mut rhs);
        system.rhs_shared = rhs;
        for (k, (o, (&w, &rp))) in system
            .out_private
            .iter_mut()
            .zip(system.weight.iter().zip(&system.rhs_private))
            .enumerate()
        {
            let b = &coupling[k * n..(k + 1) * n];
            let bx: f64 = b.iter().zip(&system.rhs_shared).map(|(x, y)| x * y).sum();
            *o = w * (rp - bx);
        }
    }

    fn scaled_step_norm(&self) -> f64 {
        let s = &self.system;
        let shared: f64 = s
            .step_shared
            .iter()
            .zip(&s.diag_shared)
            .map(|(p, d)| (p * d) * (p * d))
            .sum();
        let private: f64 = s
            .step_private
            .iter()
            .zip(&s.diag_private)
            .map(|(p, d)| (p * d) * (p * d))
            .sum();
        (shared + private).sqrt()
    }
}

impl DampedSystem for Damped<'_> {
    fn is_empty(&self) -> bool {
        self.system.n + self.system.weight.len() == 0
    }

    fn gradient_norm(&self) -> f64 {
        let l = &self.linearisation;
        let s = &self.system;
        let shared: f64 = l
            .gradient
            .iter()
            .zip(&s.diag_shared)
            .map(|(g, d)| (g / d) * (g / d))
            .sum();
        let private: f64 = l
            .slope
            .iter()
            .zip(&s.diag_private)
            .map(|(g, d)| (g / d) * (g / d))
            .sum();
        (shared + private).sqrt()
    }

    fn solve(&mut self, lambda: f64) -> f64 {
        if lambda != self.system.lambda {
            self.system.factor_at(lambda, self.linearisation);
        }
        // (H + lambda D^2) p = -g.
        for (v, g) in self
            .system
            .rhs_shared
            .iter_mut()
            .zip(&self.linearisation.gradient)
        {
            *v = -g;
        }
        for (v, g) in self
            .system
            .rhs_private
            .iter_mut()
            .zip(&self.linearisation.slope)
        {
            *v = -g;
        }
        self.eliminate();
        let s = &mut *self.system;
        s.step_shared.copy_from_slice(&s.rhs_shared);
        s.step_private.copy_from_slice(&s.out_private);
        self.scaled_step_norm()
    }

    fn inverse_curvature(&mut self) -> f64 {
        // v = D^2 p; y = (H + lambda D^2)^-1 v; the curvature is v . y.
        let s = &mut *self.system;
        for ((v, &p), &d) in s
            .rhs_shared
            .iter_mut()
            .zip(&s.step_shared)
            .zip(&s.diag_shared)
        {
            *v = p * d * d;
        }
        s.v_shared.copy_from_slice(&s.rhs_shared);
        for ((v, &p), &d) in s
            .rhs_private
            .iter_mut()
            .zip(&s.step_private)
            .zip(&s.diag_private)
        {
            *v = p * d * d;
        }
        self.eliminate();
        let s = &*self.system;
        s.v_shared
            .iter()
            .zip(&s.rhs_shared)
            .map(|(a, b)| a * b)
            .sum::<f64>()
            + s.rhs_private
                .iter()
                .zip(&s.out_private)
                .map(|(a, b)| a * b)
                .sum::<f64>()
    }
}

/// Levenberg-Marquardt on a block-sparse problem, from the shared unknowns `shared0` and the
/// private unknowns `private0` (one per block): the trust-region iteration of every backend,
/// the private unknowns eliminated in each damped system (see the module documentation).
///
/// With `refine_private`, the problem's [`BlockSparseProblem::refine_private`] runs at the
/// start and after every trial step until a refinement gains less than 1 % of its step's own
/// reduction.
///
/// # Panics
/// As [`super::levenberg_marquardt`], and if `private0` does not hold one value per block.
#[must_use]
pub fn levenberg_marquardt_block<P: BlockSparseProblem + ?Sized>(
    problem: &P,
    shared0: &[f64],
    private0: &[f64],
    options: &LmOptions,
    refine_private: bool,
) -> BlockResult {
    let n = problem.shared_count();
    let blocks = problem.block_count();
    let rows = problem.rows_per_block();
    let m = blocks * rows;
    check_shape(m, n, shared0, options);
    assert_eq!(
        private0.len(),
        blocks,
        "one private unknown per block ({blocks}), got {}",
        private0.len()
    );
    let mut core = Core::new(n);
    let mut report = empty_report(options);
    let mut backend = Block {
        problem,
        rows,
        m,
        linearisation: Linearisation::new(n, blocks, rows),
        system: SchurSystem::new(n, blocks),
        private_scaled: false,
        private: private0.to_vec(),
        private_trial: private0.to_vec(),
        residuals: vec![0.0; m],
        residuals_trial: vec![0.0; m],
        refine: refine_private,
        trial_before_refinement: f64::NAN,
        trial_ss: f64::NAN,
        accepted_ss: f64::NAN,
        loss: options.loss,
    };
    let termination = solve(&mut core, &mut backend, options, &mut report, shared0);
    report.termination = termination;
    let residuals = if termination == super::Termination::InitialEvaluationFailed {
        vec![f64::NAN; m]
    } else {
        backend.residuals
    };
    BlockResult {
        shared: core.x,
        private: backend.private,
        residuals,
        report,
    }
}

struct Block<'a, P: ?Sized> {
    problem: &'a P,
    rows: usize,
    m: usize,
    linearisation: Linearisation,
    system: SchurSystem,
    /// Whether the private unknowns' scaling has been set (at the first linearisation).
    private_scaled: bool,
    private: Vec<f64>,
    private_trial: Vec<f64>,
    residuals: Vec<f64>,
    residuals_trial: Vec<f64>,
    refine: bool,
    /// The sum of squares of the last trial before its refinement.
    trial_before_refinement: f64,
    /// The cost of the last trial, after its refinement: that of the residuals `accept` takes.
    trial_ss: f64,
    accepted_ss: f64,
    /// The loss of each block's residuals as a whole.
    loss: Loss,
}

/// The cost of `residuals`, blocks of `rows`: the compensated sum of squares, or with a robust
/// loss `sum_b rho(|r_b|^2)`.
fn block_cost(loss: &Loss, rows: usize, residuals: &[f64]) -> f64 {
    if loss.is_squared() {
        return sum_of_squares(residuals);
    }
    let total = compensated_dot(
        residuals
            .chunks_exact(rows)
            .map(|block| (loss.block_cost(block), 1.0)),
    );
    if total.is_nan() && residuals.iter().all(|v| v.is_finite()) {
        f64::INFINITY
    } else {
        total
    }
}

impl<P: BlockSparseProblem + ?Sized> Block<'_, P> {
    /// Residuals at `shared` and the trial private unknowns into the trial buffers, refined
    /// when refinement is on. Returns the sum of squares before and after the refinement.
    fn evaluate(&mut self, shared: &[f64]) -> Result<(f64, f64), EvaluationFailed> {
        let context = self.problem.context(shared)?;
        let rows = self.rows;
        let problem = self.problem;
        let refine = self.refine;
        let loss = self.loss;
        let blocks = self.private_trial.len();
        let evaluate_chunk = |c: usize,
                              private: &mut [f64],
                              residuals: &mut [f64]|
         -> Result<(f64, f64), EvaluationFailed> {
            let start = c * CHUNK;
            let range = start..start + private.len();
            problem.residuals(&context, range.clone(), private, residuals)?;
            let before = block_cost(&loss, rows, residuals);
            if refine {
                // Each block's refinement lowers its own |r_b|^2, hence its rho too.
                problem.refine_private(&context, range, private, residuals);
            }
            Ok((before, block_cost(&loss, rows, residuals)))
        };
        let sums: Vec<(f64, f64)> = if blocks <= CHUNK {
            vec![evaluate_chunk(
                0,
                &mut self.private_trial,
                &mut self.residuals_trial,
            )?]
        } else {
            self.private_trial
                .par_chunks_mut(CHUNK)
                .zip(self.residuals_trial.par_chunks_mut(CHUNK * rows))
                .enumerate()
                .map(|(c, (private, residuals))| evaluate_chunk(c, private, residuals))
                .collect::<Result<_, EvaluationFailed>>()?
        };
        let before: f64 = sums.iter().map(|s| s.0).sum();
        // The chunk sums are compensated; the total of a few hundred of them needs no more.
        let after = if refine {
            block_cost(&loss, rows, &self.residuals_trial)
        } else {
            before
        };
        Ok((before, after))
    }
}

impl<P: BlockSparseProblem + ?Sized> Backend for Block<'_, P> {
    fn start(&mut self, x: &[f64]) -> Result<f64, EvaluationFailed> {
        let (_, ss) = self.evaluate(x)?;
        std::mem::swap(&mut self.private, &mut self.private_trial);
        std::mem::swap(&mut self.residuals, &mut self.residuals_trial);
        self.accepted_ss = ss;
        Ok(ss)
    }

    fn linearise(&mut self, x: &[f64], column_norms: &mut [f64]) -> bool {
        if self
            .linearisation
            .linearise(
                self.problem,
                x,
                &self.private,
                &self.residuals,
                false,
                &self.loss,
            )
            .is_err()
        {
            return false;
        }
        for (j, norm) in column_norms.iter_mut().enumerate() {
            *norm = self.linearisation.information[(j, j)].max(0.0).sqrt();
        }
        // MINPACK's scaling for the private unknowns too: the column norm at the first
        // linearisation (1 for a zero column), then the largest seen.
        for (d, &h) in self
            .system
            .diag_private
            .iter_mut()
            .zip(&self.linearisation.curvature)
        {
            let norm = h.max(0.0).sqrt();
            *d = if self.private_scaled {
                d.max(norm)
            } else if norm == 0.0 {
                1.0
            } else {
                norm
            };
        }
        self.private_scaled = true;
        true
    }

    fn compress(
        &mut self,
        diag: &[f64],
        rank_rcond: f64,
        gradient: &mut [f64],
    ) -> Result<Route, DecompositionFailed> {
        gradient.copy_from_slice(&self.linearisation.gradient);
        self.system.diag_shared.copy_from_slice(diag);
        // The rank of the shared unknowns: S(0), their information with the private
        // unknowns eliminated.
        let system = &mut self.system;
        for (w, &h) in system.weight.iter_mut().zip(&self.linearisation.curvature) {
            *w = if h > 0.0 { 1.0 / h } else { 0.0 };
        }
        let n = system.n;
        self.linearisation
            .weighted_couplings(&system.weight, &mut system.at_zero);
        for j in 0..n {
            for i in 0..n {
                system.at_zero[(i, j)] =
                    self.linearisation.information[(i, j)] - system.at_zero[(i, j)];
            }
        }
        self.system.kept = kept_directions(
            self.system.at_zero.as_ref(),
            diag,
            self.m,
            rank_rcond,
            &mut self.system.certification,
        )?;
        self.system.lambda = f64::NAN;
        Ok(if self.system.kept.is_none() {
            Route::Cholesky
        } else {
            Route::GramTruncated
        })
    }

    fn rank(&self) -> usize {
        self.system.dimension()
    }

    fn step(&mut self, delta: f64, par: f64) -> DampedStep {
        let mut damped = Damped {
            system: &mut self.system,
            linearisation: &mut self.linearisation,
        };
        lm_parameter(&mut damped, delta, par)
    }

    fn scaled_step(&self, out: &mut [f64]) {
        for ((o, &p), &d) in out
            .iter_mut()
            .zip(&self.system.step_shared)
            .zip(&self.system.diag_shared)
        {
            *o = p * d;
        }
    }

    fn model_norm_sq(&self) -> f64 {
        // p^T H p = p_s^T H_ss p_s + 2 sum_k p_k (b_k . p_s) + sum_k h_k p_k^2.
        let n = self.system.n;
        let (ps, pp) = (&self.system.step_shared, &self.system.step_private);
        let h = &self.linearisation.information;
        let shared: f64 = (0..n)
            .map(|i| ps[i] * (0..n).map(|j| h[(i, j)] * ps[j]).sum::<f64>())
            .sum();
        let coupling = &self.linearisation.coupling;
        let private: f64 = pp
            .iter()
            .zip(&self.linearisation.curvature)
            .enumerate()
            .map(|(k, (&p, &hk))| {
                let b = &coupling[k * n..(k + 1) * n];
                let bp: f64 = b.iter().zip(ps).map(|(x, y)| x * y).sum();
                2.0 * p * bp + hk * p * p
            })
            .sum();
        (shared + private).max(0.0)
    }

    fn trial(&mut self, x: &[f64], _step: &[f64]) -> Result<f64, EvaluationFailed> {
        for ((t, &p), &dp) in self
            .private_trial
            .iter_mut()
            .zip(&self.private)
            .zip(&self.system.step_private)
        {
            *t = p + dp;
        }
        let (before, after) = self.evaluate(x)?;
        self.trial_before_refinement = before;
        self.trial_ss = after;
        Ok(after)
    }

    fn reduction(&mut self, _ss: f64, _ss_trial: f64) -> f64 {
        if self.loss.is_squared() {
            return reduction(&self.residuals, &self.residuals_trial);
        }
        let loss = self.loss;
        // Block by block, so that the differences of nearly equal costs cancel term by term.
        compensated_dot(
            self.residuals
                .chunks_exact(self.rows)
                .zip(self.residuals_trial.chunks_exact(self.rows))
                .map(|(a, b)| (loss.block_cost(a) - loss.block_cost(b), 1.0)),
        )
    }

    fn accept(&mut self) {
        std::mem::swap(&mut self.private, &mut self.private_trial);
        std::mem::swap(&mut self.residuals, &mut self.residuals_trial);
        // The trial's cost, computed when it was evaluated: with refinement on, the cost of
        // these very residuals (`block_cost`); without, it is not read again.
        let after = self.trial_ss;
        if self.refine {
            let step_gain = self.accepted_ss - self.trial_before_refinement;
            let refinement_gain = self.trial_before_refinement - after;
            if refinement_gain < REFINE_WORTH * step_gain {
                self.refine = false;
            }
        }
        self.accepted_ss = after;
    }

    fn private_scaled_norm_sq(&self) -> f64 {
        self.private
            .iter()
            .zip(&self.system.diag_private)
            .map(|(x, d)| (x * d) * (x * d))
            .sum()
    }

    fn private_gradient_cosine(&self, fnorm: f64) -> f64 {
        self.linearisation
            .slope
            .iter()
            .zip(&self.linearisation.curvature)
            .filter(|&(_, &h)| h > 0.0)
            .map(|(&g, &h)| (g / (h.sqrt() * fnorm)).abs())
            .fold(0.0, f64::max)
    }
}
