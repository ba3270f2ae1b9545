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
    let scales = column_scales(jacobian);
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

/// The column norms of the Jacobian (1 for a zero column): the scaling D.
fn column_scales(jacobian: MatRef<'_, f64>) -> Vec<f64> {
    (0..jacobian.ncols())
        .map(|c| {
            let norm = match jacobian.col(c).try_as_col_major() {
                Some(col) => crate::solver::column_norm(col.as_slice()),
                None => jacobian.col(c).norm_l2(),
            };
            if norm > 0.0 { norm } else { 1.0 }
        })
        .collect()
}

/// The SVD of the scaled Jacobian from the eigendecomposition of its Gram matrix, which for all
/// pairs (7140 x 22) costs one n x n product instead of a 7140-row QR. Squaring the matrix
/// squares its condition number, so the result is used only when the smallest eigenvalue is
/// well above the rounding level of the product (the test the solver uses too); otherwise,
/// in particular for rank-deficient selections, the caller falls back to the QR route.
fn gram_svd(jacobian: MatRef<'_, f64>, scales: &[f64]) -> Option<ScaledSvd> {
    let (m, n) = (jacobian.nrows(), jacobian.ncols());
    let gram = scaled_gram(jacobian, scales);
    let evd = gram.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let lambda: Vec<f64> = (0..n).map(|i| evd.S()[i]).collect();
    if !gram_resolved(m, n, &lambda) {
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

/// `D^-1 J^T J D^-1`, the Gram matrix of the scaled Jacobian.
fn scaled_gram(jacobian: MatRef<'_, f64>, scales: &[f64]) -> Mat<f64> {
    let n = jacobian.ncols();
    // The lower triangle only: the eigensolvers read no other (Side::Lower).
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
    gram
}

/// Whether the eigenvalues `lambda` (non-decreasing) of the scaled Gram matrix of an m x n
/// Jacobian are resolved: the smallest well above the rounding level of the product.
fn gram_resolved(m: usize, n: usize, lambda: &[f64]) -> bool {
    let (lambda_min, lambda_max) = (lambda[0], lambda[n - 1]);
    let rounding = ((m as f64).sqrt() + n as f64) * f64::EPSILON * lambda_max;
    lambda_min > 1e4 * rounding
}

/// The column scales and the singular values (non-increasing) of the scaled Jacobian, from the
/// eigenvalues of its Gram matrix alone, when the Gram route of [`scaled_svd`] applies (a tall
/// Jacobian whose eigenvalues are resolved) and they show full rank at `rcond`; None otherwise.
///
/// The identifiability of a full-rank Jacobian needs no singular vector (its null space is
/// empty), and the eigenvalues without the eigenvectors cost a fraction of the whole
/// decomposition. Which route a Jacobian takes is decided as in [`scaled_svd`], so a caller
/// that falls back to it on None sees the same decisions.
pub(super) fn full_rank_singular_values(
    jacobian: MatRef<'_, f64>,
    rcond: f64,
) -> Option<(Vec<f64>, Vec<f64>)> {
    let (m, n) = (jacobian.nrows(), jacobian.ncols());
    if m <= n {
        return None;
    }
    let scales = column_scales(jacobian);
    let lambda = scaled_gram(jacobian, &scales)
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .ok()?;
    if lambda.len() != n || lambda.iter().any(|l| !l.is_finite()) || !gram_resolved(m, n, &lambda) {
        return None;
    }
    let singular_values: Vec<f64> = lambda.iter().rev().map(|l| l.sqrt()).collect();
    let s_max = singular_values[0];
    singular_values
        .iter()
        .all(|&s| s > rcond * s_max)
        .then_some((scales, singular_values))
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// An m x n matrix of entries in [-1, 1], column c scaled by 10^exponents[c].
    fn scaled_matrix(m: usize, entries: &[f64], exponents: &[f64]) -> Mat<f64> {
        let n = exponents.len();
        Mat::from_fn(m, n, |r, c| entries[r * n + c] * 10f64.powf(exponents[c]))
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// The singular values from the eigenvalues alone are those of the whole decomposition
        /// (to rounding), for tall Jacobians whose columns differ in scale by up to 10^6, and
        /// they are offered exactly when the whole route finds full rank through the Gram
        /// matrix.
        #[test]
        fn full_rank_values_match_the_whole_decomposition(
            (m, n, entries, exponents) in (2usize..14).prop_flat_map(|n| {
                (n + 1..4 * n + 40).prop_flat_map(move |m| (
                    Just(m),
                    Just(n),
                    proptest::collection::vec(-1.0f64..1.0, m * n),
                    proptest::collection::vec(-3.0f64..3.0, n),
                ))
            }),
            rcond_exponent in -12.0f64..-2.0,
        ) {
            let jacobian = scaled_matrix(m, &entries, &exponents);
            let rcond = 10f64.powf(rcond_exponent);
            let whole = scaled_svd(jacobian.as_ref()).expect("a finite matrix decomposes");
            let s = &whole.singular_values;
            let whole_full_rank = s.iter().all(|&v| v > rcond * s[0]);
            match full_rank_singular_values(jacobian.as_ref(), rcond) {
                Some((scales, values)) => {
                    prop_assert!(whole_full_rank);
                    prop_assert_eq!(&scales, &whole.scales);
                    prop_assert_eq!(values.len(), n);
                    for (a, b) in values.iter().zip(s) {
                        prop_assert!((a - b).abs() <= 1e-12 * s[0], "{values:?} vs {s:?}");
                    }
                }
                None => {
                    // Declined only where the Gram route does not apply or the rank is short.
                    let gram = scaled_gram(jacobian.as_ref(), &whole.scales);
                    let lambda = gram.self_adjoint_eigenvalues(faer::Side::Lower).unwrap();
                    prop_assert!(!gram_resolved(m, n, &lambda) || !whole_full_rank);
                }
            }
        }
    }

    /// A Jacobian with two equal columns has a null direction: the eigenvalues alone are not
    /// offered, so its identifiability goes through the singular vectors.
    #[test]
    fn a_rank_deficient_jacobian_is_declined() {
        let (m, n) = (30, 4);
        let jacobian = Mat::from_fn(m, n, |r, c| {
            let t = r as f64;
            match c {
                0 => (0.3 * t).sin(),
                1 => (0.7 * t).cos(),
                2 => 1.0 + 0.01 * t,
                _ => (0.3 * t).sin(),
            }
        });
        assert!(full_rank_singular_values(jacobian.as_ref(), 1e-10).is_none());
        let whole = scaled_svd(jacobian.as_ref()).unwrap();
        assert!(whole.singular_values[n - 1] < 1e-10 * whole.singular_values[0]);
    }
}
