//! The least-squares problems of par4, one file per formulation, each only the maths of its
//! residuals and their Jacobian (or normal equations):
//!
//! - [`distance`]: eq. 19, the distances between measured points, dense Jacobian;
//! - [`distance_streamed`]: the same problem as streamed normal equations, for all pairs of
//!   large campaigns;
//! - [`position`]: the measured points themselves with the tracker frame (eq. 22-25);
//! - [`inverse`]: the joint residuals of the closed-form IKM at the registered points, with a
//!   plate rotation per point (block sparse);
//! - [`inverse_parallelogram`]: the same residuals with non-perfect forearm parallelograms (the
//!   plate's small rotation explicit given the pose and the measured joints);
//! - [`point_noise`]: how the noise of the measured points reaches the distances, for the
//!   uncertainty of the estimates;
//! - [`tracking`]: how the nested formulations follow each point's assembly mode;
//! - [`parallelogram`]: the measured point (the reflector) and its derivatives with
//!   non-perfect forearm parallelograms, for the tracker.

pub(crate) mod distance;
pub(crate) mod distance_streamed;
pub(crate) mod inverse;
pub(crate) mod inverse_parallelogram;
pub(crate) mod parallelogram;
pub(crate) mod point_noise;
pub(crate) mod position;
pub(crate) mod tracking;

use par4_model::{Geometry, Joints, ModelError, Pose};
use rayon::prelude::*;

use crate::campaign::point_distance;
use crate::{Campaign, IdentifyError};

/// Distances between measured points, for the pairs of a campaign.
pub fn measured_distances(points: &[[f64; 3]], pairs: &[(usize, usize)]) -> Vec<f64> {
    pairs
        .iter()
        .map(|&(a, b)| point_distance(points[a], points[b]))
        .collect()
}

/// The cold FKM of every joint reading of a campaign under `geometry` (the assembly mode of
/// the home pose); fails on the first row that cannot be assembled, naming it.
pub fn cold_poses(geometry: &Geometry, campaign: &Campaign) -> Result<Vec<Pose>, IdentifyError> {
    // In parallel, then in row order, so that the error is always the first failing row's.
    fkm_each(geometry, campaign.joints())
        .into_iter()
        .enumerate()
        .map(|(index, pose)| {
            pose.map_err(|source| IdentifyError::Model {
                index,
                id: campaign.id(index),
                source,
            })
        })
        .collect()
}

/// Rows per parallel task of a cold FKM over a campaign. A cold FKM is a continuation of a
/// few microseconds (about 11,000 instructions on campaign_a's rows), so 16 outweigh their
/// scheduling; rayon only splits a range whose halves keep this minimum, so a campaign of 120
/// rows runs in four tasks (with 64, in one).
const COLD_FKM_ROWS_PER_TASK: usize = 16;

/// The cold FKM of each joint reading under `geometry`, in parallel.
pub(crate) fn fkm_each(geometry: &Geometry, joints: &[Joints]) -> Vec<Result<Pose, ModelError>> {
    let model = geometry.kinematics();
    joints
        .par_iter()
        .with_min_len(COLD_FKM_ROWS_PER_TASK)
        .map(|q| model.fkm_cold(q))
        .collect()
}
