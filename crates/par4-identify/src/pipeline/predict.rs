//! The sandwich covariance of `analysis/uncertainty.rs` for a known point noise, at a geometry
//! and the poses of a campaign's rows under it: the uncertainty a distance campaign is
//! predicted to give before it is measured (the measured points taken where the geometry puts
//! them), and the standard deviations of an identification for a noise the user knows
//! (`point_noise.rs`), computed once, here, by the point-noise coupling the identification's
//! own analysis uses.

use faer::Mat;
use par4_model::{Geometry, Joints, Pose};

use super::DistanceSolver;
use crate::analysis::{Identifiability, Uncertainty, predict_analysis};
use crate::problem::distance::DistanceProblem;
use crate::problem::distance_streamed::StreamedDistanceProblem;
use crate::solver::{LeastSquaresProblem, NormalEquationsProblem};
use crate::{Campaign, IdentifyError, ParameterSelection, Stage};

/// The covariance of the distance estimate (eq. 19) of `selection` predicted for a campaign
/// measured at `joints`, whose poses under `geometry` are `poses`, paired by `pairs`, with a
/// tracker noise of `point_sigma_mm` per coordinate (a repeatability that moves the reflector
/// isotropically adds its variance). Linear in the number of pairs, like the analysis of a
/// measured campaign.
pub fn predict_distance_uncertainty(
    geometry: &Geometry,
    selection: &ParameterSelection,
    joints: &[Joints],
    poses: &[Pose],
    pairs: &[(usize, usize)],
    point_sigma_mm: f64,
) -> Result<Uncertainty, IdentifyError> {
    let points: Vec<[f64; 3]> = poses.iter().map(Pose::position).collect();
    let campaign = Campaign::new(joints.to_vec(), points)?;
    campaign.check_pairs(pairs, selection.len())?;
    let (_, uncertainty) = distance_sandwich(
        geometry,
        selection,
        &campaign,
        poses.to_vec(),
        pairs,
        point_sigma_mm,
        Stage::Nominal,
        "the planned poses",
    )?;
    Ok(uncertainty)
}

/// The sandwich covariance of the distance residuals of `campaign` over `pairs` for a point
/// noise of `point_sigma_mm` per coordinate, linearised at `geometry` with the rows' poses
/// `poses` (the start of the mode tracking), with the identifiability of the same spectrum.
/// J is formed densely or its normal equations streamed, as the distance solve would.
#[allow(clippy::too_many_arguments)]
pub(super) fn distance_sandwich(
    geometry: &Geometry,
    selection: &ParameterSelection,
    campaign: &Campaign,
    poses: Vec<Pose>,
    pairs: &[(usize, usize)],
    point_sigma_mm: f64,
    stage: Stage,
    what: &'static str,
) -> Result<(Identifiability, Uncertainty), IdentifyError> {
    let n = selection.len();
    let x = selection.extract(geometry);
    let not_evaluable = || IdentifyError::NotEvaluable { stage, what };
    let mut jtj = Mat::<f64>::zeros(n, n);
    let noise = if DistanceSolver::Auto.streams(pairs.len(), n) {
        let mut problem = StreamedDistanceProblem::new(geometry, selection, campaign, poses, pairs);
        let mut jtr = vec![0.0; n];
        problem
            .normal_equations(&x, jtj.as_mut(), &mut jtr)
            .map_err(|_| not_evaluable())?;
        problem.point_noise()
    } else {
        let mut problem = DistanceProblem::new(geometry, selection, campaign, poses, pairs);
        let mut residuals = vec![0.0; pairs.len()];
        let mut jacobian = Mat::<f64>::zeros(pairs.len(), n);
        problem
            .residuals(&x, &mut residuals)
            .and_then(|()| problem.jacobian(&x, jacobian.as_mut()))
            .map_err(|_| not_evaluable())?;
        faer::linalg::matmul::matmul(
            jtj.as_mut(),
            faer::Accum::Replace,
            jacobian.transpose(),
            jacobian.as_ref(),
            1.0,
            faer::Par::Seq,
        );
        problem.point_noise()
    };
    Ok(predict_analysis(
        jtj.as_ref(),
        pairs.len(),
        &noise,
        point_sigma_mm,
        &selection.columns(),
        geometry,
        crate::DEFAULT_RANK_RCOND,
    ))
}
