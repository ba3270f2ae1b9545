//! The spectrum of the column-scaled Jacobian J D^-1 (D = column norms), which does not depend
//! on the units or scale of the parameters: from J (QR, or the Gram matrix when it is
//! resolved), or from `J^T J` alone.

use faer::{Mat, MatRef};

pub(super) struct ScaledSvd {
    pub(super) scales: Vec<f64>,
    pub(super) singular_values: Vec<f64>,
    pub(super) v: Mat<f64>,
}

pub(super) fn scaled_svd(jacobian: MatRef<'_, f64>) -> Option<ScaledSvd> {
    let (m, n) = (jacobian.nrows(), jacobian.ncols());
    let scales: Vec<f64> = (0..n)
        .map(|c| {
            let norm = match jacobian.col(c).try_as_col_major() {
                Some(col) => crate::solver::column_norm(col.as_slice()),
                None => jacobian.col(c).norm_l2(),
            };
            if norm > 0.0 { norm } else { 1.0 }
        })
        .collect();
    if m > n
        && let Some(svd) = gram_svd(jacobian, &scales)
    {
        return Some(svd);
    }
    let scaled = Mat::from_fn(m, n, |r, c| jacobian[(r, c)] / scales[c]);
    // For a tall Jacobian the SVD of its R factor is the same and much cheaper than a direct
    // bidiagonalisation.
    let svd = if m > 2 * n {
        scaled.qr().thin_R().to_owned().thin_svd().ok()?
    } else {
        scaled.thin_svd().ok()?
    };
    let singular_values: Vec<f64> = (0..svd.S().dim()).map(|i| svd.S()[i]).collect();
    if singular_values.iter().any(|s| !s.is_finite()) {
        return None;
    }
    Some(ScaledSvd {
        scales,
        singular_values,
        v: svd.V().to_owned(),
    })
}

/// The SVD of the scaled Jacobian from the eigendecomposition of its Gram matrix, which for all
/// pairs (7140 x 22) costs one n x n product instead of a 7140-row QR. Squaring the matrix
/// squares its condition number, so the result is used only when the smallest eigenvalue is
/// well above the rounding level of the product (the test the solver uses too); otherwise,
/// in particular for rank-deficient selections, the caller falls back to the QR route.
fn gram_svd(jacobian: MatRef<'_, f64>, scales: &[f64]) -> Option<ScaledSvd> {
    let (m, n) = (jacobian.nrows(), jacobian.ncols());
    // The lower triangle only: the eigensolver reads no other (Side::Lower).
    let mut gram = Mat::<f64>::zeros(n, n);
    faer::linalg::matmul::triangular::matmul(
        gram.as_mut(),
        faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
        faer::Accum::Replace,
        jacobian.transpose(),
        faer::linalg::matmul::triangular::BlockStructure::Rectangular,
        jacobian,
        faer::linalg::matmul::triangular::BlockStructure::Rectangular,
        1.0,
        faer::Par::Seq,
    );
    for j in 0..n {
        for i in j..n {
            gram[(i, j)] /= scales[i] * scales[j];
        }
    }
    let evd = gram.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let lambda: Vec<f64> = (0..n).map(|i| evd.S()[i]).collect();
    let (lambda_min, lambda_max) = (lambda[0], lambda[n - 1]);
    let rounding = ((m as f64).sqrt() + n as f64) * f64::EPSILON * lambda_max;
    if !(lambda_min > 1e4 * rounding) {
        return None;
    }
    // Eigenvalues come non-decreasing; singular values go decreasing.
    let singular_values: Vec<f64> = lambda.iter().rev().map(|l| l.sqrt()).collect();
    let u = evd.U();
    let v = Mat::from_fn(n, n, |r, c| u[(r, n - 1 - c)]);
    Some(ScaledSvd {
        scales: scales.to_vec(),
        singular_values,
        v,
    })
}

pub(super) fn normal_svd(jtj: MatRef<'_, f64>, m: usize) -> Option<ScaledSvd> {
    let n = jtj.ncols();
    if n == 0 || jtj.nrows() != n {
        return None;
    }
    let scales: Vec<f64> = (0..n)
        .map(|c| {
            let norm = jtj[(c, c)].max(0.0).sqrt();
            if norm > 0.0 { norm } else { 1.0 }
        })
        .collect();
    let gram = Mat::from_fn(n, n, |i, j| jtj[(i, j)] / (scales[i] * scales[j]));
    let evd = gram.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let lambda: Vec<f64> = (0..n).map(|i| evd.S()[i]).collect();
    if lambda.iter().any(|l| !l.is_finite()) {
        return None;
    }
    let (lambda_min, lambda_max) = (lambda[0], lambda[n - 1]);
    let rounding = crate::solver::gram_rounding(m, n, lambda_max);
    let zero_floor = if lambda_min > crate::solver::GRAM_TRUST * rounding {
        0.0
    } else {
        crate::solver::GRAM_FLOOR * rounding
    };
    let singular_values: Vec<f64> = lambda
        .iter()
        .rev()
        .map(|&l| if l > zero_floor { l.sqrt() } else { 0.0 })
        .collect();
    let u = evd.U();
    let v = Mat::from_fn(n, n, |r, c| u[(r, n - 1 - c)]);
    Some(ScaledSvd {
        scales,
        singular_values,
        v,
    })
}
