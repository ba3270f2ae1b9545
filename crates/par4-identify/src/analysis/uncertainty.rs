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
    let product: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| (0..n).map(|k| inverse[i][k] * coupling(k, j)).sum())
                .collect()
        })
        .collect();
    let shape = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| (0..n).map(|k| product[i][k] * inverse[k][j]).sum::<f64>())
                .collect()
        })
        .collect();
    (shape, absorbed)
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
