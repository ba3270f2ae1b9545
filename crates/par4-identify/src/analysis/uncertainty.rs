//! Uncertainty of the estimates, propagated from the noise of the measured points.
//!
//! Residuals that are independent with one variance (the position formulation: each residual
//! is one coordinate of one measured point) give the classical sigma^2 (J^T J)^+. Distances
//! and joint residuals are not independent: the N (N - 1) / 2 distances of all pairs share
//! their N measured points, and the four joint residuals of a point share its three
//! coordinates. For those the covariance is the sandwich
//!
//! Cov = (J^T J)^+ J^T Sigma_r J (J^T J)^+,  Sigma_r = s_p^2 G G^T,
//!
//! with G how each residual moves with the measured points and s_p the point noise per
//! coordinate, estimated from the residuals by E[RSS] = s_p^2 (tr(G G^T) - tr((J^T J)^+
//! J^T G G^T J)) (see `docs/identification.md`).

use super::spectrum::ScaledSvd;
use crate::problem::point_noise::PointNoise;

/// Standard deviations and correlations of the estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct Uncertainty {
    /// Residual standard deviation sigma = sqrt(RSS / (m - n)) (mm); `None` when m = n.
    pub sigma: Option<f64>,
    /// Degrees of freedom m - n.
    pub degrees_of_freedom: usize,
    /// The noise of the measured points per coordinate (mm) estimated from the residuals, which
    /// the covariance propagates; `None` when the residuals cannot tell it.
    pub point_noise_mm: Option<f64>,
    /// Standard deviation of each selected parameter (mm or rad), the square root of the
    /// diagonal of `covariance`.
    pub std: Vec<f64>,
    /// Covariance of the selected parameters (row-major, n x n, mm and rad).
    pub covariance: Vec<Vec<f64>>,
    /// Correlation matrix of the selected parameters (row-major, n x n).
    pub correlation: Vec<Vec<f64>>,
    /// Pairs (i, j, rho) with |rho| > 0.95, i < j, strongest first.
    pub strong_correlations: Vec<(usize, usize, f64)>,
}

pub(super) fn uncertainty_from(
    svd: Option<&ScaledSvd>,
    m: usize,
    n: usize,
    residuals: &[f64],
    rcond: f64,
) -> Uncertainty {
    let rss: f64 = residuals.iter().map(|r| r * r).sum();
    uncertainty_from_rss(svd, n, rss, m.saturating_sub(n), rcond)
}

/// The pseudo-inverse (J^T J)^+ from the scaled SVD, dropping the directions below rcond.
fn pseudo_inverse(svd: &ScaledSvd, n: usize, rcond: f64) -> Vec<Vec<f64>> {
    let s_max = svd.singular_values.first().copied().unwrap_or(0.0);
    let mut inverse = vec![vec![0.0; n]; n];
    for (k, &s) in svd.singular_values.iter().enumerate() {
        if s <= rcond * s_max {
            continue;
        }
        let w = 1.0 / (s * s);
        for (i, row) in inverse.iter_mut().enumerate() {
            let vi = svd.v[(i, k)] / svd.scales[i];
            for (j, entry) in row.iter_mut().enumerate() {
                *entry += w * vi * svd.v[(j, k)] / svd.scales[j];
            }
        }
    }
    inverse
}

/// sigma^2 (J^T J)^+ for independent residuals of one variance.
pub(super) fn uncertainty_from_rss(
    svd: Option<&ScaledSvd>,
    n: usize,
    rss: f64,
    degrees_of_freedom: usize,
    rcond: f64,
) -> Uncertainty {
    let sigma = (degrees_of_freedom > 0).then(|| (rss / degrees_of_freedom as f64).sqrt());
    let Some(svd) = svd else {
        return undetermined(n, sigma, degrees_of_freedom);
    };
    let variance = sigma.map_or(f64::NAN, |s| s * s);
    finish(
        pseudo_inverse(svd, n, rcond),
        variance,
        sigma,
        degrees_of_freedom,
        None,
    )
}

/// The sandwich covariance for residuals driven by the noise of the measured points, with
/// the point noise estimated from the residual sum of squares.
pub(super) fn uncertainty_sandwich(
    svd: Option<&ScaledSvd>,
    n: usize,
    rss: f64,
    degrees_of_freedom: usize,
    noise: &PointNoise,
    rcond: f64,
) -> Uncertainty {
    let sigma = (degrees_of_freedom > 0).then(|| (rss / degrees_of_freedom as f64).sqrt());
    let Some(svd) = svd else {
        return undetermined(n, sigma, degrees_of_freedom);
    };
    let (shape, absorbed) = sandwich(svd, n, noise, rcond);
    // E[RSS] = s_p^2 (tr(G G^T) - tr(H^+ M)): the residuals keep the part of the noise the
    // fit cannot absorb.
    let effective = noise.trace - absorbed;
    let point_variance = if effective > 0.0 && rss.is_finite() {
        rss / effective
    } else {
        f64::NAN
    };
    let point_noise = point_variance.is_finite().then(|| point_variance.sqrt());
    finish(
        shape,
        point_variance,
        sigma,
        degrees_of_freedom,
        point_noise,
    )
}

/// The sandwich covariance for a known point noise `point_sigma` per coordinate: the
/// uncertainty a campaign is predicted to give before it is measured.
pub(super) fn uncertainty_predicted(
    svd: Option<&ScaledSvd>,
    n: usize,
    degrees_of_freedom: usize,
    noise: &PointNoise,
    point_sigma: f64,
    rcond: f64,
) -> Uncertainty {
    let Some(svd) = svd else {
        return undetermined(n, None, degrees_of_freedom);
    };
    let (shape, _) = sandwich(svd, n, noise, rcond);
    finish(
        shape,
        point_sigma * point_sigma,
        None,
        degrees_of_freedom,
        Some(point_sigma),
    )
}

/// H^+ M H^+ and tr(H^+ M), with H^+ from the scaled SVD and M the coupling of `noise`.
fn sandwich(svd: &ScaledSvd, n: usize, noise: &PointNoise, rcond: f64) -> (Vec<Vec<f64>>, f64) {
    let inverse = pseudo_inverse(svd, n, rcond);
    let coupling = |i: usize, j: usize| noise.coupling[i * n + j];
    let absorbed: f64 = (0..n)
        .flat_map(|i| (0..n).map(move |j| (i, j)))
        .map(|(i, j)| inverse[i][j] * coupling(j, i))
        .sum();
    (sandwich_product(&inverse, &noise.coupling), absorbed)
}

/// `A B A` for a symmetric n x n `a` (rows) and `b` (row-major), by two faer products: the
/// same sums as the triple loops, several times cheaper for n = 22.
fn sandwich_product(a: &[Vec<f64>], b: &[f64]) -> Vec<Vec<f64>> {
    let n = a.len();
    let a = faer::Mat::from_fn(n, n, |i, j| a[i][j]);
    let b = faer::MatRef::from_row_major_slice(b, n, n);
    let mut product = faer::Mat::<f64>::zeros(n, n);
    faer::linalg::matmul::matmul(
        product.as_mut(),
        faer::Accum::Replace,
        a.as_ref(),
        b,
        1.0,
        faer::Par::Seq,
    );
    let mut shape = faer::Mat::<f64>::zeros(n, n);
    faer::linalg::matmul::matmul(
        shape.as_mut(),
        faer::Accum::Replace,
        product.as_ref(),
        a.as_ref(),
        1.0,
        faer::Par::Seq,
    );
    (0..n)
        .map(|i| (0..n).map(|j| shape[(i, j)]).collect())
        .collect()
}

fn undetermined(n: usize, sigma: Option<f64>, degrees_of_freedom: usize) -> Uncertainty {
    Uncertainty {
        sigma,
        degrees_of_freedom,
        point_noise_mm: None,
        std: vec![f64::NAN; n],
        covariance: vec![vec![f64::NAN; n]; n],
        correlation: vec![vec![f64::NAN; n]; n],
        strong_correlations: Vec::new(),
    }
}

/// The uncertainty of covariance `variance * shape`; the correlations come from `shape`, so
/// they are known even when the variance is not.
fn finish(
    shape: Vec<Vec<f64>>,
    variance: f64,
    sigma: Option<f64>,
    degrees_of_freedom: usize,
    point_noise_mm: Option<f64>,
) -> Uncertainty {
    let n = shape.len();
    let correlation: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| shape[i][j] / (shape[i][i] * shape[j][j]).sqrt())
                .collect()
        })
        .collect();
    let covariance: Vec<Vec<f64>> = shape
        .into_iter()
        .map(|row| row.into_iter().map(|v| variance * v).collect())
        .collect();
    let std: Vec<f64> = (0..n).map(|i| covariance[i][i].sqrt()).collect();
    let mut strong_correlations: Vec<(usize, usize, f64)> = (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .map(|(i, j)| (i, j, correlation[i][j]))
        .filter(|(_, _, rho)| rho.abs() > 0.95)
        .collect();
    strong_correlations.sort_by(|a, b| b.2.abs().total_cmp(&a.2.abs()));
    Uncertainty {
        sigma,
        degrees_of_freedom,
        point_noise_mm,
        std,
        covariance,
        correlation,
        strong_correlations,
    }
}

#[cfg(test)]
mod tests {
    use super::sandwich_product;

    /// The faer products give the triple loops' `A B A` (up to rounding), for a symmetric A
    /// and a B that is not symmetric, so that the order of the factors is checked too.
    #[test]
    fn sandwich_product_equals_the_triple_loops() {
        for n in [1, 3, 22, 29] {
            let a: Vec<Vec<f64>> = (0..n)
                .map(|i| {
                    (0..n)
                        .map(|j| {
                            ((i * j + i + j) % 7) as f64 - 2.5 + if i == j { 9.0 } else { 0.0 }
                        })
                        .collect()
                })
                .collect();
            let b: Vec<f64> = (0..n * n).map(|k| ((k * 13) % 11) as f64 - 4.0).collect();
            let product: Vec<Vec<f64>> = (0..n)
                .map(|i| {
                    (0..n)
                        .map(|j| (0..n).map(|k| a[i][k] * b[k * n + j]).sum())
                        .collect()
                })
                .collect();
            let expected: Vec<Vec<f64>> = (0..n)
                .map(|i| {
                    (0..n)
                        .map(|j| (0..n).map(|k| product[i][k] * a[k][j]).sum::<f64>())
                        .collect()
                })
                .collect();
            let got = sandwich_product(&a, &b);
            let scale = expected
                .iter()
                .flatten()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(scale > 0.0);
            for i in 0..n {
                for j in 0..n {
                    assert!(
                        (got[i][j] - expected[i][j]).abs() <= 1e-13 * scale,
                        "n = {n}, ({i}, {j}): {} vs {}",
                        got[i][j],
                        expected[i][j]
                    );
                }
            }
        }
    }
}
