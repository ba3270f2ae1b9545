//! The standard deviations of a distance identification for a point noise the user knows, for
//! any pair set.
//!
//! The identification's own `uncertainty` is already the sandwich of `analysis/uncertainty.rs`,
//! with the point noise estimated from its residuals. These functions give the same sandwich
//! for a given noise `sigma_mm` per coordinate (the tracker's specification, or the noise of a
//! simulation), by the same code (`predict.rs`): the distance problem rebuilt at the
//! identified geometry from the poses the identification tracked, its Jacobian, and the
//! coupling of the points' noise of `problem/point_noise.rs`. With independent noise of sigma
//! per coordinate on every point, the measured distance of pair k moves by u_k . (e_a - e_b),
//! so the residuals have the covariance sigma^2 G G^T and the estimate has
//!
//! Cov(K) = sigma^2 (J^T J)^-1 J^T G G^T J (J^T J)^-1.
//!
//! For consecutive pairs G G^T = 2 I and this is 2 sigma^2 (J^T J)^-1, the usual formula with
//! the distance variance 2 sigma^2.

use nalgebra::DMatrix;

use super::predict::distance_sandwich;
use crate::analysis::Uncertainty;
use crate::campaign::SubCampaign;
use crate::{Campaign, Identification, IdentifyError, Stage};

/// The standard deviation of each identified parameter (mm, rad; in the order of
/// `identification.selection`) when every measured point carries independent noise of
/// `sigma_mm` per coordinate, linearised at the identified geometry.
///
/// Errors when the identification's poses are not those of `campaign`'s rows, when a row
/// cannot be followed at the identified geometry, or when the selection is rank deficient
/// there (a parameter the distances cannot see has no finite std: the error names the
/// combination).
pub fn point_noise_std(
    identification: &Identification,
    campaign: &Campaign,
    sigma_mm: f64,
) -> Result<Vec<f64>, IdentifyError> {
    Ok(point_noise_uncertainty(identification, campaign, sigma_mm)?.std)
}

/// The covariance of the identified parameters under the same noise (mm^2, mm rad, rad^2).
pub fn point_noise_covariance(
    identification: &Identification,
    campaign: &Campaign,
    sigma_mm: f64,
) -> Result<DMatrix<f64>, IdentifyError> {
    let uncertainty = point_noise_uncertainty(identification, campaign, sigma_mm)?;
    let n = uncertainty.std.len();
    Ok(DMatrix::from_fn(n, n, |i, j| uncertainty.covariance[i][j]))
}

/// The sandwich for noise `sigma_mm`, over the rows the identification used, started from the
/// poses it tracked: a cold FKM of the identified geometry could land a row in another
/// assembly mode, or miss it, where the identification followed it.
fn point_noise_uncertainty(
    identification: &Identification,
    campaign: &Campaign,
    sigma_mm: f64,
) -> Result<Uncertainty, IdentifyError> {
    if identification.poses.len() != campaign.len() {
        return Err(IdentifyError::NotEvaluable {
            stage: Stage::Solution,
            what: "the point noise of an identification whose poses are not one per row of this campaign",
        });
    }
    // Rows left out (NaN poses) are in no pair of the identification.
    let rows: Vec<usize> = (0..campaign.len())
        .filter(|&k| {
            identification.poses[k]
                .to_array()
                .iter()
                .all(|v| v.is_finite())
        })
        .collect();
    let sub = SubCampaign::of(campaign, &rows, &identification.pairs);
    sub.campaign
        .check_pairs(&sub.pairs, identification.selection.len())?;
    let poses = rows.iter().map(|&k| identification.poses[k]).collect();
    let (identifiability, uncertainty) = distance_sandwich(
        &identification.geometry,
        &identification.selection,
        &sub.campaign,
        poses,
        &sub.pairs,
        sigma_mm,
        Stage::Solution,
        "the distance Jacobian at the identified geometry",
    )?;
    identifiability.refuse_unless(false)?;
    Ok(uncertainty)
}
