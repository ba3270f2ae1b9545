//! Compression of a linearisation to the form in which the damped subproblem is solved: the
//! column-scaled Gram matrix with its Cholesky factor, or the spectrum of the column-scaled
//! factor.
//!
//! The LM subproblem only needs `G = D^-1 J^T J D^-1` and `g = D^-1 J^T r`. Three routes lead
//! to a [`StepSolver`]:
//! * **Cholesky** (tried first, for every backend): `G` from `J^T J` (or from the problem's
//!   normal equations), factored as `L L^T`. It is taken only when the factor certifies that the
//!   system is well conditioned: `lambda_min(G) >= 1 / ||L^-1||_F^2` and
//!   `lambda_max(G) <= trace(G)`, and the lower bound must exceed both the rounding level of the
//!   Gram matrix (times [`GRAM_TRUST`]) and `rank_rcond^2` times the upper bound. Then every
//!   eigenvalue is resolved and none is truncated, so the step is the one the spectral routes
//!   would compute, at the cost of a few n x n Cholesky factorisations per step instead of an
//!   eigendecomposition per iteration (about a tenth of the time for n = 28). The bounds are
//!   loose by at most a factor n^2, so only conditions above about 1e7 / n^2 go elsewhere.
//! * **QR** (`m <= 8 n`, and as a fallback): Householder QR of `J` in place, `Q^T r`, then the
//!   SVD of the n x n triangle `R D^-1 = U S V^T`, with `w = U^T Q^T r`.
//! * **Gram spectrum** (`m > 8 n`, or normal equations without J): the symmetric
//!   eigendecomposition of `G = V S^2 V^T`. That *is* the SVD of `R D^-1` for any `R` with
//!   `R^T R = J^T J`, so no explicit factor is formed; and `U^T Q^T r = S^-1 V^T g`.
//!
//! In the spectral forms [`super::lmpar`] solves the subproblem for any lambda in O(n), and the
//! numerical rank is read off directly; directions below `rank_rcond` are truncated, which makes
//! every step minimum-norm in the identifiable subspace.
//!
//! Squaring the condition number is the price of the Gram and Cholesky routes. The column
//! scaling keeps it mild for reasonably posed problems, and the LM iteration re-evaluates
//! `J^T r` from fresh residuals at every step, so a slightly inaccurate step only costs another
//! iteration. What they cannot do is resolve singular values below about `sqrt(eps) s_max`: a
//! (near) rank-deficient Jacobian would be declared full rank with a garbage step in the null
//! space. So a Gram spectrum is only used when its smallest eigenvalue is well above its
//! rounding level (see [`GRAM_TRUST`]); otherwise the same Jacobian goes through the QR route,
//! and rank decisions are the QR route's in all cases. Normal equations given without J have no
//! QR to fall back on: their unresolved eigenvalues are truncated (see [`GRAM_FLOOR`]).

use faer::diag::DiagMut;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::evd::{self, ComputeEigenvectors};
use faer::linalg::householder;
use faer::linalg::matmul::matmul;
use faer::linalg::qr::no_pivoting::factor as qr;
use faer::linalg::svd::{self, ComputeSvdVectors};
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Conj, Mat, MatMut, MatRef, Par};

use super::lmpar::{DampedStep, DampedSystem, SpectralSystem, lm_parameter};

/// The callers parallelise across solver runs, so every faer kernel here runs sequentially.
const PAR: Par = Par::Seq;

/// Jacobians with more than this many rows per column are compressed through `J^T J`.
pub(super) const GRAM_ROW_RATIO: usize = 8;

/// A Gram spectrum is trusted when its smallest eigenvalue exceeds `GRAM_TRUST` times the
/// rounding level of its eigenvalues, `(sqrt(m) + n) eps lambda_max` (the m-term dot products
/// forming `J^T J` plus the backward error of the eigensolver). It is then known to a relative
/// accuracy of about 1 / GRAM_TRUST, so LM steps computed from it are accurate to ~1e-4 and the
/// refinement described in the module documentation converges within a step or two. For
/// m = 7140, n = 22 this accepts scaled condition numbers up to about 6e4.
pub(crate) const GRAM_TRUST: f64 = 1e4;

/// How a Jacobian was compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Route {
    /// Cholesky factor of the scaled Gram matrix, certified well conditioned.
    Cholesky,
    /// Householder QR of J.
    Qr,
    /// Eigendecomposition of the scaled Gram matrix.
    Gram,
    /// The Gram spectrum was not accurate enough; QR of J was used instead.
    GramRejected,
    /// Normal equations without J whose Gram spectrum was not accurate enough: its unresolved
    /// eigenvalues were truncated (see [`GRAM_FLOOR`]).
    GramTruncated,
}

/// A faer decomposition failed to converge (never observed for finite input).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct DecompositionFailed;

/// The spectral form of the scaled Jacobian factor: `R D^-1 = U S V^T`, `w = U^T Q^T r`.
#[derive(Debug, Clone)]
pub(super) struct Spectrum {
    /// Singular values of `R D^-1`, non-increasing.
    pub s: Vec<f64>,
    /// Right singular vectors, column i for `s[i]`.
    pub v: Mat<f64>,
    /// Components of the compressed residual along the left singular vectors.
    pub w: Vec<f64>,
    /// Number of leading singular values kept: positive and not below `rank_rcond * s[0]`.
    pub rank: usize,
}

impl Spectrum {
    pub(super) fn new(n: usize) -> Self {
        Self {
            s: vec![0.0; n],
            v: Mat::zeros(n, n),
            w: vec![0.0; n],
            rank: 0,
        }
    }
}

/// The scaled Gram matrix `G` and gradient `g` of a well-conditioned linearisation, with the
/// Cholesky factors of `G` and of the last `G + lambda I` (lower triangles, row-major).
#[derive(Debug, Clone)]
pub(super) struct ScaledGram {
    n: usize,
    gram: Vec<f64>,
    gradient: Vec<f64>,
    /// The factor of `G` (lambda = 0).
    zero: Vec<f64>,
    /// The factor of `G + lambda I` for `lambda`.
    damped: Vec<f64>,
    lambda: f64,
    /// `L^-1 z` and other length-n work.
    work: Vec<f64>,
    /// The step of the last solve, `D p`.
    z: Vec<f64>,
}

impl ScaledGram {
    pub(super) fn new(n: usize) -> Self {
        Self {
            n,
            gram: vec![0.0; n * n],
            gradient: vec![0.0; n],
            zero: vec![0.0; n * n],
            damped: vec![0.0; n * n],
            lambda: 0.0,
            work: vec![0.0; n],
            z: vec![0.0; n],
        }
    }

    /// Loads `D^-1 gram D^-1` (lower triangle of `gram` read) and `D^-1 gradient` (zero when
    /// `None`), and factors it. True when the factor certifies the conditions of the module documentation for an
    /// m-row Jacobian.
    fn load_and_certify(
        &mut self,
        gram: MatRef<'_, f64>,
        gradient: Option<&[f64]>,
        diag: &[f64],
        m: usize,
        rank_rcond: f64,
    ) -> bool {
        let n = self.n;
        let mut trace = 0.0;
        // Column by column of the (column-major) lower triangle, mirrored.
        for j in 0..n {
            let column = gram.col(j);
            for i in j..n {
                let v = column[i] / (diag[i] * diag[j]);
                self.gram[i * n + j] = v;
                self.gram[j * n + i] = v;
            }
            trace += self.gram[j * n + j];
            self.gradient[j] = gradient.map_or(0.0, |g| g[j] / diag[j]);
        }
        if !(trace > 0.0 && trace.is_finite() && cholesky(&self.gram, n, 0.0, &mut self.zero)) {
            return false;
        }
        // ||L^-1||_F^2 = ||G^-1||_F >= ||G^-1||_2, column by column of L^-1.
        let mut inverse_frobenius = 0.0;
        for j in 0..n {
            let y = &mut self.work;
            for i in j..n {
                let row = &self.zero[i * n..(i + 1) * n];
                let dot: f64 = row[j..i].iter().zip(&y[j..i]).map(|(l, v)| l * v).sum();
                let v = if i == j { 1.0 } else { 0.0 } - dot;
                y[i] = v / row[i];
                inverse_frobenius += y[i] * y[i];
            }
        }
        let lambda_min = 1.0 / inverse_frobenius;
        let resolved = lambda_min > GRAM_TRUST * gram_rounding(m, n, trace);
        let kept = lambda_min >= rank_rcond * rank_rcond * trace;
        if !(resolved && kept && lambda_min.is_finite()) {
            return false;
        }
        self.damped.copy_from_slice(&self.zero);
        self.lambda = 0.0;
        true
    }

    /// The factor of `G` (row-major lower triangle) from the last successful certification.
    pub(super) fn zero_factor(&self) -> &[f64] {
        &self.zero
    }

    /// `z^T G z`.
    fn quadratic_form(&self, z: &[f64]) -> f64 {
        let n = self.n;
        (0..n)
            .map(|i| {
                let row = &self.gram[i * n..(i + 1) * n];
                z[i] * row.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
            })
            .sum()
    }
}

impl DampedSystem for ScaledGram {
    fn is_empty(&self) -> bool {
        self.n == 0
    }

    fn gradient_norm(&self) -> f64 {
        self.gradient.iter().map(|g| g * g).sum::<f64>().sqrt()
    }

    fn solve(&mut self, lambda: f64) -> f64 {
        let n = self.n;
        let z = &mut self.z;
        if lambda != self.lambda {
            // G + lambda I is positive definite whenever G is (certified when loaded).
            let factor = if lambda == 0.0 {
                self.damped.copy_from_slice(&self.zero);
                true
            } else {
                cholesky(&self.gram, n, lambda, &mut self.damped)
            };
            debug_assert!(factor, "G + lambda I lost definiteness at lambda {lambda}");
            self.lambda = lambda;
        }
        let l = &self.damped;
        // L y = -g, then L^T z = y.
        for i in 0..n {
            let mut v = -self.gradient[i];
            for k in 0..i {
                v -= l[i * n + k] * z[k];
            }
            z[i] = v / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = z[i];
            for k in i + 1..n {
                v -= l[k * n + i] * z[k];
            }
            z[i] = v / l[i * n + i];
        }
        z.iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    fn inverse_curvature(&mut self) -> f64 {
        let n = self.n;
        let z = &self.z;
        let l = &self.damped;
        let y = &mut self.work;
        let mut sum = 0.0;
        for i in 0..n {
            let mut v = z[i];
            for k in 0..i {
                v -= l[i * n + k] * y[k];
            }
            y[i] = v / l[i * n + i];
            sum += y[i] * y[i];
        }
        sum
    }
}

/// Cholesky factor of `a + shift I` (n x n, row-major, symmetric) into the lower triangle of
/// `l`; false when it is not numerically positive definite.
pub(super) fn cholesky(a: &[f64], n: usize, shift: f64, l: &mut [f64]) -> bool {
    for j in 0..n {
        let row_j = j * n;
        let d = a[row_j + j] + shift - l[row_j..row_j + j].iter().map(|v| v * v).sum::<f64>();
        if !(d > 0.0) || !d.is_finite() {
            return false;
        }
        let pivot = d.sqrt();
        l[row_j + j] = pivot;
        for i in j + 1..n {
            let row_i = i * n;
            let dot: f64 = l[row_i..row_i + j]
                .iter()
                .zip(&l[row_j..row_j + j])
                .map(|(x, y)| x * y)
                .sum();
            l[row_i + j] = (a[row_i + j] - dot) / pivot;
        }
    }
    true
}

/// Solves `L L^T x = b` in place, with `l` from [`cholesky`].
pub(super) fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let v = b[i]
            - l[i * n..i * n + i]
                .iter()
                .zip(&b[..i])
                .map(|(x, y)| x * y)
                .sum::<f64>();
        b[i] = v / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut v = b[i];
        for k in i + 1..n {
            v -= l[k * n + i] * b[k];
        }
        b[i] = v / l[i * n + i];
    }
}

/// The directions an information matrix `gram` (unscaled, n x n, lower triangle read) of an
/// m-row problem keeps at `rank_rcond`, in the coordinates scaled by `diag`: `None` when the
/// certified Cholesky route says all of them, else the kept eigenvectors of the scaled matrix
/// (n x rank; the unresolved eigenvalues truncated, as the normal-equations route does).
/// `scratch` (of dimension n) holds the certification, so the common case allocates nothing.
pub(super) fn kept_directions(
    gram: MatRef<'_, f64>,
    diag: &[f64],
    m: usize,
    rank_rcond: f64,
    scratch: &mut ScaledGram,
) -> Result<Option<Mat<f64>>, DecompositionFailed> {
    let n = gram.nrows();
    debug_assert_eq!(scratch.n, n, "a certification scratch of another dimension");
    if scratch.load_and_certify(gram, None, diag, m, rank_rcond) {
        return Ok(None);
    }
    let zeros = vec![0.0; n];
    let mut eigen = GramEigen::new(n);
    for j in 0..n {
        for i in j..n {
            eigen.gram[(i, j)] = gram[(i, j)];
        }
    }
    let mut spectrum = Spectrum::new(n);
    eigen
        .spectrum(m, &zeros, diag, rank_rcond, true, &mut spectrum)
        .ok_or(DecompositionFailed)?;
    let rank = numerical_rank(&spectrum.s, rank_rcond);
    Ok(Some(Mat::from_fn(n, rank, |i, k| spectrum.v[(i, k)])))
}

/// How the damped subproblem of the current linearisation is solved: the certified Cholesky
/// form, or the spectrum.
#[derive(Debug, Clone)]
pub(super) struct StepSolver {
    n: usize,
    cholesky: bool,
    pub(super) spectrum: Spectrum,
    gram: ScaledGram,
    /// The last spectral step, in V coordinates (the Cholesky form keeps its own).
    z: Vec<f64>,
}

impl StepSolver {
    pub(super) fn new(n: usize) -> Self {
        Self {
            n,
            cholesky: false,
            spectrum: Spectrum::new(n),
            gram: ScaledGram::new(n),
            z: vec![0.0; n],
        }
    }

    /// Numerical rank of the linearisation.
    pub(super) fn rank(&self) -> usize {
        if self.cholesky {
            self.n
        } else {
            self.spectrum.rank
        }
    }

    /// Tries the Cholesky route on an unscaled Gram matrix (lower triangle read).
    pub(super) fn try_cholesky(
        &mut self,
        gram: MatRef<'_, f64>,
        gradient: &[f64],
        diag: &[f64],
        m: usize,
        rank_rcond: f64,
    ) -> bool {
        self.cholesky = self
            .gram
            .load_and_certify(gram, Some(gradient), diag, m, rank_rcond);
        self.cholesky
    }

    /// Marks the spectrum (filled by a spectral route) as the way to solve.
    pub(super) fn use_spectrum(&mut self) {
        self.cholesky = false;
    }

    /// The damped step for the trust-region radius `delta`, from the previous lambda `par`.
    pub(super) fn lm_step(&mut self, delta: f64, par: f64) -> DampedStep {
        if self.cholesky {
            lm_parameter(&mut self.gram, delta, par)
        } else {
            let rank = self.spectrum.rank;
            let mut system = SpectralSystem {
                s: &self.spectrum.s[..rank],
                w: &self.spectrum.w[..rank],
                lambda: 0.0,
                z: &mut self.z[..rank],
            };
            lm_parameter(&mut system, delta, par)
        }
    }

    /// The scaled step `D p` of the last [`Self::lm_step`].
    pub(super) fn scaled_step(&self, out: &mut [f64]) {
        if self.cholesky {
            out.copy_from_slice(&self.gram.z);
            return;
        }
        out.fill(0.0);
        for (i, &zi) in self.z[..self.spectrum.rank].iter().enumerate() {
            for (p, &vji) in out.iter_mut().zip(self.spectrum.v.col_as_slice(i)) {
                *p += vji * zi;
            }
        }
    }

    /// `||J p||^2` of the last step.
    pub(super) fn model_norm_sq(&self) -> f64 {
        if self.cholesky {
            return self.gram.quadratic_form(&self.gram.z);
        }
        let rank = self.spectrum.rank;
        self.spectrum.s[..rank]
            .iter()
            .zip(&self.z[..rank])
            .map(|(&s, &z)| (s * z) * (s * z))
            .sum()
    }
}

/// Preallocated buffers and faer scratch for compressing Jacobians of one shape.
pub(super) struct Compressor {
    m: usize,
    n: usize,
    use_gram: bool,
    /// Householder block coefficients of the QR, `block x min(m, n)`.
    q_coeff: Mat<f64>,
    /// `r`, then `Q^T r` (m x 1).
    qtr: Mat<f64>,
    /// `R D^-1` (n x n), rows past `min(m, n)` zero.
    rhat: Mat<f64>,
    u: Mat<f64>,
    /// `J^T J` for the Cholesky and Gram routes, and the Gram route's eigensolver.
    gram: GramEigen,
    cholesky_enabled: bool,
    /// Leading n entries of `Q^T r`.
    c: Vec<f64>,
    scratch: MemBuffer,
}

impl std::fmt::Debug for Compressor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Compressor")
            .field("m", &self.m)
            .field("n", &self.n)
            .field("use_gram", &self.use_gram)
            .finish_non_exhaustive()
    }
}

impl Compressor {
    pub(super) fn new(m: usize, n: usize) -> Self {
        let size = m.min(n);
        let block = qr::recommended_block_size::<f64>(m, n);
        let use_gram = m > GRAM_ROW_RATIO * n;
        let requirements = vec![
            qr::qr_in_place_scratch::<f64>(m, n, block, PAR, Default::default()),
            householder::apply_block_householder_sequence_transpose_on_the_left_in_place_scratch::<
                f64,
            >(m, block, 1),
            svd::svd_scratch::<f64>(
                n,
                n,
                ComputeSvdVectors::Full,
                ComputeSvdVectors::Full,
                PAR,
                Default::default(),
            ),
        ];
        Self {
            m,
            n,
            use_gram,
            q_coeff: Mat::zeros(block, size),
            qtr: Mat::zeros(m, 1),
            rhat: Mat::zeros(n, n),
            u: Mat::zeros(n, n),
            gram: GramEigen::new(n),
            cholesky_enabled: true,
            c: vec![0.0; n],
            scratch: MemBuffer::new(StackReq::any_of(&requirements)),
        }
    }

    pub(super) fn shape(&self) -> (usize, usize) {
        (self.m, self.n)
    }

    /// Compresses `jac` (destroyed when a spectral route is taken) with residuals `r` and
    /// column scaling `diag` into `out`, and writes the unscaled gradient `J^T r` into
    /// `gradient`.
    pub(super) fn compress(
        &mut self,
        mut jac: MatMut<'_, f64>,
        r: &[f64],
        diag: &[f64],
        rank_rcond: f64,
        gradient: &mut [f64],
        out: &mut StepSolver,
    ) -> Result<Route, DecompositionFailed> {
        let (m, n) = (self.m, self.n);
        debug_assert_eq!(jac.shape(), (m, n));
        let r_col = MatRef::from_column_major_slice(r, m, 1);
        matmul(
            MatMut::from_column_major_slice_mut(gradient, n, 1),
            Accum::Replace,
            jac.rb().transpose(),
            r_col,
            1.0,
            PAR,
        );
        // Only the lower triangle of J^T J: the Cholesky certification and the eigensolver
        // read no other, and it halves the product (all pairs: 7140 x 22, every iteration).
        faer::linalg::matmul::triangular::matmul(
            self.gram.gram.as_mut(),
            faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
            Accum::Replace,
            jac.rb().transpose(),
            faer::linalg::matmul::triangular::BlockStructure::Rectangular,
            jac.rb(),
            faer::linalg::matmul::triangular::BlockStructure::Rectangular,
            1.0,
            PAR,
        );
        if self.cholesky_enabled
            && out.try_cholesky(self.gram.gram.as_ref(), gradient, diag, m, rank_rcond)
        {
            return Ok(Route::Cholesky);
        }
        out.use_spectrum();
        let spectrum = &mut out.spectrum;
        let route = if self.use_gram {
            if self
                .gram
                .spectrum(m, gradient, diag, rank_rcond, false, spectrum)
                .is_some_and(|trusted| trusted)
            {
                Route::Gram
            } else {
                self.qr_spectrum(jac.rb_mut(), r, diag, spectrum)?;
                Route::GramRejected
            }
        } else {
            self.qr_spectrum(jac.rb_mut(), r, diag, spectrum)?;
            Route::Qr
        };
        spectrum.rank = numerical_rank(&spectrum.s, rank_rcond);
        Ok(route)
    }

    /// Whether [`Self::compress`] may take the Cholesky route (always, except in tests of the
    /// spectral routes).
    #[cfg(test)]
    pub(super) fn disable_cholesky(&mut self) {
        self.cholesky_enabled = false;
    }

    fn qr_spectrum(
        &mut self,
        mut jac: MatMut<'_, f64>,
        r: &[f64],
        diag: &[f64],
        out: &mut Spectrum,
    ) -> Result<(), DecompositionFailed> {
        let (m, n) = (self.m, self.n);
        let size = m.min(n);
        let stack = MemStack::new(&mut self.scratch);
        for (q, &ri) in self.qtr.col_as_slice_mut(0).iter_mut().zip(r) {
            *q = ri;
        }
        qr::qr_in_place(
            jac.rb_mut(),
            self.q_coeff.as_mut(),
            PAR,
            stack,
            Default::default(),
        );
        householder::apply_block_householder_sequence_transpose_on_the_left_in_place_with_conj(
            jac.rb().subcols(0, size),
            self.q_coeff.as_ref(),
            Conj::Yes,
            self.qtr.as_mut(),
            PAR,
            stack,
        );
        // faer's QR skips columns that are already zero below the current row, which leaves a
        // staircase R; entries on or above the diagonal are still R, the rest is Householder data.
        for j in 0..n {
            for i in 0..n {
                self.rhat[(i, j)] = if i <= j && i < size {
                    jac[(i, j)] / diag[j]
                } else {
                    0.0
                };
            }
        }
        for (i, c) in self.c.iter_mut().enumerate() {
            *c = if i < size { self.qtr[(i, 0)] } else { 0.0 };
        }

        // The n x n spectrum: the eigendecomposition of Rhat^T Rhat costs about a third of
        // faer's SVD for n = 22, which makes it the largest saving per iteration on the paper's
        // problem; like the Gram route it is used only when the eigenvalues are resolved, and
        // the SVD remains the fallback for ill-conditioned and rank-deficient Jacobians.
        if small_gram_spectrum(self.rhat.as_ref(), &self.c, out) {
            return Ok(());
        }
        svd::svd(
            self.rhat.as_ref(),
            DiagMut::from_slice_mut(&mut out.s),
            Some(self.u.as_mut()),
            Some(out.v.as_mut()),
            PAR,
            stack,
            Default::default(),
        )
        .map_err(|_| DecompositionFailed)?;
        for (i, w) in out.w.iter_mut().enumerate() {
            *w = self
                .u
                .col_as_slice(i)
                .iter()
                .zip(&self.c)
                .map(|(a, b)| a * b)
                .sum();
        }
        Ok(())
    }
}

/// Eigenvalues of a Gram matrix at or below `GRAM_FLOOR` times its rounding level
/// `(sqrt(m) + n) eps lambda_max` are indistinguishable from zero. The normal-equations route,
/// which has no Jacobian to fall back on, truncates them; 100 leaves room for rounding that is
/// larger than the random-walk estimate while still resolving scaled condition numbers up to
/// about 1.8e5 at m = 2e6 (6.5e5 at m = 7140).
pub(crate) const GRAM_FLOOR: f64 = 100.0;

/// The rounding level of the eigenvalues of an m-row Gram matrix of dimension n.
pub(crate) fn gram_rounding(m: usize, n: usize, lambda_max: f64) -> f64 {
    ((m as f64).sqrt() + n as f64) * f64::EPSILON * lambda_max
}

/// Buffers and scratch for the spectrum of a scaled Gram matrix `D^-1 J^T J D^-1`.
pub(super) struct GramEigen {
    /// `J^T J` on input (only the lower triangle is read), scaled in place.
    pub(super) gram: Mat<f64>,
    eigenvectors: Mat<f64>,
    eigenvalues: Vec<f64>,
    /// `D^-1 J^T r`.
    scaled_gradient: Vec<f64>,
    scratch: MemBuffer,
}

impl GramEigen {
    pub(super) fn new(n: usize) -> Self {
        Self {
            gram: Mat::zeros(n, n),
            eigenvectors: Mat::zeros(n, n),
            eigenvalues: vec![0.0; n],
            scaled_gradient: vec![0.0; n],
            // faer's scratch query underflows for n = 0 (a QR-only compressor).
            scratch: MemBuffer::new(if n == 0 {
                StackReq::empty()
            } else {
                evd::self_adjoint_evd_scratch::<f64>(
                    n,
                    ComputeEigenvectors::Yes,
                    PAR,
                    Default::default(),
                )
            }),
        }
    }

    /// The spectrum from the unscaled `J^T J` in `self.gram` (lower triangle) of an m-row
    /// Jacobian, and its gradient `J^T r`. Returns whether every eigenvalue that matters was
    /// resolved (see [`GRAM_TRUST`]), or None if the eigensolver failed. When it was not and
    /// `truncate_unresolved` is false, `out` is left unusable (the caller falls back to QR);
    /// when it is true, the eigenvalues at or below [`GRAM_FLOOR`] times the rounding level
    /// are set to zero, which removes their directions from the step and the rank.
    pub(super) fn spectrum(
        &mut self,
        m: usize,
        gradient: &[f64],
        diag: &[f64],
        rank_rcond: f64,
        truncate_unresolved: bool,
        out: &mut Spectrum,
    ) -> Option<bool> {
        let n = self.gram.nrows();
        for j in 0..n {
            for i in j..n {
                self.gram[(i, j)] /= diag[i] * diag[j];
            }
        }
        for ((g, &gi), &d) in self.scaled_gradient.iter_mut().zip(gradient).zip(diag) {
            *g = gi / d;
        }
        let stack = MemStack::new(&mut self.scratch);
        if evd::self_adjoint_evd(
            self.gram.as_ref(),
            DiagMut::from_slice_mut(&mut self.eigenvalues),
            Some(self.eigenvectors.as_mut()),
            PAR,
            stack,
            Default::default(),
        )
        .is_err()
        {
            return None;
        }

        // Eigenvalues come non-decreasing.
        let lambda_max = self.eigenvalues[n - 1];
        let lambda_min = self.eigenvalues[0];
        let rounding = gram_rounding(m, n, lambda_max);
        let trust_floor = GRAM_TRUST * rounding;
        let cut = rank_rcond * rank_rcond * lambda_max;
        // Either every eigenvalue is resolved, or the user's cut is coarse enough that whatever
        // is unresolved is discarded anyway.
        let trusted = lambda_min > trust_floor || cut >= 2.0 * trust_floor;
        if !trusted && !truncate_unresolved {
            return Some(false);
        }
        let zero_floor = if trusted { 0.0 } else { GRAM_FLOOR * rounding };
        for i in 0..n {
            let src = n - 1 - i;
            let lambda = self.eigenvalues[src];
            let si = if lambda > zero_floor {
                lambda.sqrt()
            } else {
                0.0
            };
            out.s[i] = si;
            let (vi, ei) = (
                out.v.col_as_slice_mut(i),
                self.eigenvectors.col_as_slice(src),
            );
            vi.copy_from_slice(ei);
            out.w[i] = if si > 0.0 {
                vi.iter()
                    .zip(&self.scaled_gradient)
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
                    / si
            } else {
                0.0
            };
        }
        Some(trusted)
    }
}

/// Compression of normal equations `J^T J`, `J^T r` given without `J` (the streamed route):
/// only the Gram route exists, with truncation of what it cannot resolve.
pub(super) struct NormalCompressor {
    m: usize,
    gram: GramEigen,
}

impl std::fmt::Debug for NormalCompressor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NormalCompressor")
            .field("m", &self.m)
            .field("n", &self.gram.gram.nrows())
            .finish_non_exhaustive()
    }
}

impl NormalCompressor {
    pub(super) fn new(m: usize, n: usize) -> Self {
        Self {
            m,
            gram: GramEigen::new(n),
        }
    }

    pub(super) fn shape(&self) -> (usize, usize) {
        (self.m, self.gram.gram.nrows())
    }

    /// `D^-1 jtj D^-1` (lower triangle of `jtj` read) with gradient `jtr` into `out`: the
    /// Cholesky form when certified, else its spectrum with the unresolved eigenvalues
    /// truncated.
    pub(super) fn compress(
        &mut self,
        jtj: MatRef<'_, f64>,
        jtr: &[f64],
        diag: &[f64],
        rank_rcond: f64,
        out: &mut StepSolver,
    ) -> Result<Route, DecompositionFailed> {
        if out.try_cholesky(jtj, jtr, diag, self.m, rank_rcond) {
            return Ok(Route::Cholesky);
        }
        out.use_spectrum();
        let out = &mut out.spectrum;
        let n = self.gram.gram.nrows();
        for j in 0..n {
            for i in j..n {
                self.gram.gram[(i, j)] = jtj[(i, j)];
            }
        }
        let trusted = self
            .gram
            .spectrum(self.m, jtr, diag, rank_rcond, true, out)
            .ok_or(DecompositionFailed)?;
        out.rank = numerical_rank(&out.s, rank_rcond);
        Ok(if trusted {
            Route::Gram
        } else {
            Route::GramTruncated
        })
    }
}

/// The spectrum of an n x n `rhat` from the symmetric eigendecomposition of `rhat^T rhat`,
/// with `w = U^T c` computed as `V^T (rhat^T c) / s`. Returns false, leaving `out` to the SVD,
/// when the smallest eigenvalue is not clearly above the rounding level of the product.
fn small_gram_spectrum(rhat: MatRef<'_, f64>, c: &[f64], out: &mut Spectrum) -> bool {
    let n = rhat.ncols();
    let r = nalgebra::DMatrix::<f64>::from_fn(n, n, |i, j| rhat[(i, j)]);
    let gram = r.transpose() * &r;
    let eigen = gram.symmetric_eigen();
    let lambda_max = eigen.eigenvalues.max();
    let lambda_min = eigen.eigenvalues.min();
    let rounding = (2.0 * n as f64) * f64::EPSILON * lambda_max;
    if !(lambda_min > GRAM_TRUST * rounding) || !lambda_max.is_finite() {
        return false;
    }
    let g = r.transpose() * nalgebra::DVector::<f64>::from_column_slice(c);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    for (i, &k) in order.iter().enumerate() {
        let si = eigen.eigenvalues[k].max(0.0).sqrt();
        out.s[i] = si;
        let vi = out.v.col_as_slice_mut(i);
        for (row, v) in vi.iter_mut().enumerate() {
            *v = eigen.eigenvectors[(row, k)];
        }
        out.w[i] = if si > 0.0 {
            vi.iter().zip(g.iter()).map(|(a, b)| a * b).sum::<f64>() / si
        } else {
            0.0
        };
    }
    true
}

/// Leading singular values that are positive and not below `rank_rcond * s_max`.
pub(super) fn numerical_rank(s: &[f64], rank_rcond: f64) -> usize {
    let cut = rank_rcond * s.first().copied().unwrap_or(0.0);
    s.iter().take_while(|&&si| si > 0.0 && si >= cut).count()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-random numbers in [-1, 1) (SplitMix64), so the unit tests need no
    /// dev-dependency.
    fn pseudo_random(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = *seed;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    fn column_norms(j: &Mat<f64>) -> Vec<f64> {
        (0..j.ncols()).map(|c| j.col(c).norm_l2()).collect()
    }

    /// `||R D^-1 z||^2` and `(R D^-1)^T c` are what the LM step uses: check both routes reproduce
    /// them from the spectrum, against values computed directly from J.
    fn check_spectrum_reproduces_jacobian(m: usize, n: usize, expected: Route) {
        let mut seed = 7 + m as u64;
        let mut j = Mat::<f64>::zeros(m, n);
        for c in 0..n {
            let scale = 10f64.powi(c as i32 % 5 - 2);
            for r in 0..m {
                j[(r, c)] = scale * pseudo_random(&mut seed);
            }
        }
        let r: Vec<f64> = (0..m).map(|_| pseudo_random(&mut seed)).collect();
        let diag = column_norms(&j);
        let z: Vec<f64> = (0..n).map(|_| pseudo_random(&mut seed)).collect();

        let mut compressor = Compressor::new(m, n);
        compressor.disable_cholesky();
        let mut solver = StepSolver::new(n);
        let mut gradient = vec![0.0; n];
        let mut work = j.clone();
        let route = compressor
            .compress(work.as_mut(), &r, &diag, 1e-10, &mut gradient, &mut solver)
            .unwrap();
        assert_eq!(route, expected);
        let spectrum = &solver.spectrum;
        assert_eq!(spectrum.rank, n);

        // Direct: ||J D^-1 z||^2.
        let jz: Vec<f64> = (0..m)
            .map(|row| (0..n).map(|c| j[(row, c)] * z[c] / diag[c]).sum())
            .collect();
        let direct: f64 = jz.iter().map(|v| v * v).sum();
        // Spectral: sum_i s_i^2 (v_i . z)^2.
        let spectral: f64 = (0..n)
            .map(|i| {
                let vz: f64 = spectrum
                    .v
                    .col_as_slice(i)
                    .iter()
                    .zip(&z)
                    .map(|(a, b)| a * b)
                    .sum();
                (spectrum.s[i] * vz).powi(2)
            })
            .sum();
        assert!(
            (direct - spectral).abs() <= 1e-12 * direct,
            "{direct} vs {spectral}"
        );

        for c in 0..n {
            let direct_gradient: f64 = (0..m).map(|row| j[(row, c)] * r[row]).sum();
            assert!((gradient[c] - direct_gradient).abs() <= 1e-12 * (1.0 + direct_gradient.abs()));
            // (R D^-1)^T c = V S w must equal D^-1 J^T r.
            let from_spectrum: f64 = (0..n)
                .map(|i| spectrum.v[(c, i)] * spectrum.s[i] * spectrum.w[i])
                .sum();
            let scaled = direct_gradient / diag[c];
            assert!(
                (from_spectrum - scaled).abs() <= 1e-11 * (1.0 + scaled.abs()),
                "column {c}: {from_spectrum} vs {scaled}"
            );
        }
    }

    #[test]
    fn qr_route_spectrum_reproduces_the_jacobian() {
        check_spectrum_reproduces_jacobian(40, 6, Route::Qr);
    }

    #[test]
    fn gram_route_spectrum_reproduces_the_jacobian() {
        check_spectrum_reproduces_jacobian(400, 6, Route::Gram);
    }

    #[test]
    fn wide_jacobian_pads_the_factor_and_reports_its_rank() {
        let (m, n) = (2, 4);
        let mut seed = 3;
        let mut j = Mat::<f64>::zeros(m, n);
        for c in 0..n {
            for r in 0..m {
                j[(r, c)] = pseudo_random(&mut seed);
            }
        }
        let diag = column_norms(&j);
        let mut compressor = Compressor::new(m, n);
        let mut solver = StepSolver::new(n);
        let mut gradient = vec![0.0; n];
        let route = compressor
            .compress(
                j.as_mut(),
                &[1.0, -2.0],
                &diag,
                1e-10,
                &mut gradient,
                &mut solver,
            )
            .unwrap();
        // A wide Jacobian has a singular Gram matrix: the Cholesky route refuses it.
        assert_eq!(route, Route::Qr);
        let spectrum = &solver.spectrum;
        assert_eq!(spectrum.rank, 2);
        assert!(spectrum.s[2] <= 1e-14 * spectrum.s[0]);
    }

    #[test]
    fn duplicated_column_is_rank_deficient_on_both_routes() {
        for (m, expected) in [(20, Route::Qr), (500, Route::GramRejected)] {
            let n = 3;
            let mut seed = 11;
            let mut j = Mat::<f64>::zeros(m, n);
            for r in 0..m {
                j[(r, 0)] = pseudo_random(&mut seed);
                j[(r, 1)] = pseudo_random(&mut seed);
                j[(r, 2)] = j[(r, 0)];
            }
            let diag = column_norms(&j);
            let r: Vec<f64> = (0..m).map(|_| pseudo_random(&mut seed)).collect();
            let mut compressor = Compressor::new(m, n);
            let mut solver = StepSolver::new(n);
            let mut gradient = vec![0.0; n];
            let route = compressor
                .compress(j.as_mut(), &r, &diag, 1e-10, &mut gradient, &mut solver)
                .unwrap();
            // A duplicated column is rank deficient: the Cholesky certification refuses it.
            assert_eq!(route, expected, "m = {m}");
            assert_eq!(solver.rank(), 2, "m = {m}: s = {:?}", solver.spectrum.s);
        }
    }

    #[test]
    fn numerical_rank_counts_leading_values_above_the_cut() {
        assert_eq!(numerical_rank(&[2.0, 1.0, 1e-11, 0.0], 1e-10), 2);
        assert_eq!(numerical_rank(&[2.0, 1.0, 3e-10, 0.0], 1e-10), 3);
        assert_eq!(numerical_rank(&[0.0, 0.0], 1e-10), 0);
        assert_eq!(numerical_rank(&[1.0, 1.0], 0.0), 2);
    }

    /// On a well-conditioned Jacobian the Cholesky route is taken, and every damped step it
    /// gives (lambda, ||D p||, D p and ||J p||^2) is the spectral route's.
    #[test]
    fn cholesky_route_gives_the_spectral_steps() {
        for (m, n) in [(40, 6), (400, 6), (60, 22)] {
            let mut seed = 17 + m as u64;
            let mut j = Mat::<f64>::zeros(m, n);
            for c in 0..n {
                let scale = 10f64.powi(c as i32 % 5 - 2);
                for r in 0..m {
                    j[(r, c)] = scale * pseudo_random(&mut seed);
                }
            }
            let r: Vec<f64> = (0..m).map(|_| pseudo_random(&mut seed)).collect();
            let diag = column_norms(&j);
            let mut steps = Vec::new();
            for cholesky in [true, false] {
                let mut compressor = Compressor::new(m, n);
                if !cholesky {
                    compressor.disable_cholesky();
                }
                let mut solver = StepSolver::new(n);
                let mut gradient = vec![0.0; n];
                let mut work = j.clone();
                let route = compressor
                    .compress(work.as_mut(), &r, &diag, 1e-10, &mut gradient, &mut solver)
                    .unwrap();
                assert_eq!(route == Route::Cholesky, cholesky, "m = {m}: {route:?}");
                assert_eq!(solver.rank(), n);
                let mut found = Vec::new();
                for delta in [1e-4, 1e-2, 1.0, 1e3] {
                    let step = solver.lm_step(delta, 0.0);
                    let mut scaled = vec![0.0; n];
                    solver.scaled_step(&mut scaled);
                    found.push((step, scaled, solver.model_norm_sq()));
                }
                steps.push(found);
            }
            for ((a, da, ma), (b, db, mb)) in steps[0].iter().zip(&steps[1]) {
                let close =
                    |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1e-300);
                assert!(
                    close(a.par, b.par),
                    "m = {m}: lambda {} vs {}",
                    a.par,
                    b.par
                );
                assert!(
                    close(a.norm, b.norm),
                    "m = {m}: |Dp| {} vs {}",
                    a.norm,
                    b.norm
                );
                assert!(close(*ma, *mb), "m = {m}: |Jp|^2 {ma} vs {mb}");
                let scale = da.iter().fold(0.0_f64, |s, v| s.max(v.abs()));
                for (x, y) in da.iter().zip(db) {
                    assert!((x - y).abs() <= 1e-9 * scale, "m = {m}: {x} vs {y}");
                }
            }
        }
    }

    /// A Gram matrix too ill-conditioned to certify goes to the spectral routes.
    #[test]
    fn ill_conditioned_jacobian_is_not_solved_by_cholesky() {
        // m <= 8 n: the spectral route is the QR one.
        let (m, n) = (20, 3);
        let mut seed = 5;
        let mut j = Mat::<f64>::zeros(m, n);
        for r in 0..m {
            j[(r, 0)] = pseudo_random(&mut seed);
            j[(r, 1)] = pseudo_random(&mut seed);
            // Nearly the first column: scaled condition about 1e7.
            j[(r, 2)] = j[(r, 0)] + 1e-7 * pseudo_random(&mut seed);
        }
        let r: Vec<f64> = (0..m).map(|_| pseudo_random(&mut seed)).collect();
        let diag = column_norms(&j);
        let mut compressor = Compressor::new(m, n);
        let mut solver = StepSolver::new(n);
        let mut gradient = vec![0.0; n];
        let route = compressor
            .compress(j.as_mut(), &r, &diag, 1e-10, &mut gradient, &mut solver)
            .unwrap();
        assert_eq!(route, Route::Qr);
    }
}
