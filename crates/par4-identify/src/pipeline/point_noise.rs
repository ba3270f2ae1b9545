//! The standard deviations of a distance identification from the noise of the measured
//! points, for any pair set.
//!
//! `Uncertainty` takes the distance residuals as independent with one variance, which holds
//! for consecutive pairs (each point in one pair) but not for all pairs: there the 7140
//! distances of 120 points share their points' noise, and sigma^2 (J^T J)^-1 is several
//! times too small. Propagating the points' noise instead: with independent noise of sigma
//! per coordinate on every point, the measured distance of pair k moves by
//! u_k . (e_a - e_b) (u_k the unit vector between the two points), so the residuals have the
//! covariance sigma^2 A A^T with row k of A holding u_k at point a and -u_k at point b, and the
//! least-squares estimate K = K0 - (J^T J)^-1 J^T r has
//!
//! Cov(K) = sigma^2 (J^T J)^-1 (J^T A)(J^T A)^T (J^T J)^-1.
//!
//! For consecutive pairs A A^T = 2 I and this is 2 sigma^2 (J^T J)^-1, the usual formula with
//! the distance variance 2 sigma^2.

use faer::Mat;
use nalgebra::DMatrix;

use crate::problem::cold_poses;
use crate::problem::distance::DistanceProblem;
use crate::solver::LeastSquaresProblem;
use crate::{Campaign, Identification, IdentifyError, Stage};

/// The standard deviation of each identified parameter (mm, rad; in the order of
/// `identification.selection`) when every measured point carries independent noise of
/// `sigma_mm` per coordinate, linearised at the identified geometry.
///
/// Errors when a row cannot be assembled by the identified geometry, or when J^T J there is
/// singular (a parameter the distances cannot see has no finite std).
pub fn point_noise_std(
    identification: &Identification,
    campaign: &Campaign,
    sigma_mm: f64,
) -> Result<Vec<f64>, IdentifyError> {
    let covariance = point_noise_covariance(identification, campaign, sigma_mm)?;
    Ok((0..covariance.nrows())
        .map(|i| covariance[(i, i)].max(0.0).sqrt())
        .collect())
}

/// The covariance of the identified parameters under the same noise (mm^2, mm rad, rad^2).
pub fn point_noise_covariance(
    identification: &Identification,
    campaign: &Campaign,
    sigma_mm: f64,
) -> Result<DMatrix<f64>, IdentifyError> {
    let geometry = &identification.geometry;
    let selection = &identification.selection;
    let pairs = &identification.pairs;
    let poses = cold_poses(geometry, campaign)?;
    let positions: Vec<[f64; 3]> = poses.iter().map(|p| p.position()).collect();
    let mut problem = DistanceProblem::new(geometry, selection, campaign, poses, pairs);
    let x = selection.extract(geometry);
    let (m, n) = (pairs.len(), x.len());
    let mut residuals = vec![0.0; m];
    let mut jacobian = Mat::<f64>::zeros(m, n);
    let failed = || IdentifyError::NotEvaluable {
        stage: Stage::Distances,
        what: "the distance Jacobian at the identified geometry",
    };
    problem
        .residuals(&x, &mut residuals)
        .map_err(|_| failed())?;
    problem
        .jacobian(&x, jacobian.as_mut())
        .map_err(|_| failed())?;
    let normal = DMatrix::from_fn(n, n, |a, b| {
        (0..m)
            .map(|k| jacobian[(k, a)] * jacobian[(k, b)])
            .sum::<f64>()
    });
    // J^T A: per point, 3 columns.
    let mut jta = DMatrix::<f64>::zeros(n, 3 * campaign.len());
    for (k, &(a, b)) in pairs.iter().enumerate() {
        let (pa, pb) = (positions[a], positions[b]);
        let d = crate::campaign::point_distance(pa, pb);
        if !(d > 0.0) {
            continue;
        }
        for c in 0..3 {
            let u = (pa[c] - pb[c]) / d;
            for p in 0..n {
                let v = jacobian[(k, p)] * u;
                jta[(p, 3 * a + c)] += v;
                jta[(p, 3 * b + c)] -= v;
            }
        }
    }
    let inverse = normal.try_inverse().ok_or(IdentifyError::NotEvaluable {
        stage: Stage::Distances,
        what: "the inverse of J^T J at the identified geometry",
    })?;
    let b = &inverse * &jta;
    Ok(&b * b.transpose() * (sigma_mm * sigma_mm))
}
