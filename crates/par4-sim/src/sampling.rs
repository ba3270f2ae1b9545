//! Commanded poses in the usable workspace, and what the true robot does with them.
//!
//! A candidate (X, Y, Z, theta) is drawn uniformly in the sampling box. It is kept only when
//! every geometry that commands it (the nominal, and in validations the identified one) puts it
//! inside the joint limits and the singularity margins, when its joints pass the boundary test,
//! and when the true robot, driven by those joints, reaches a pose that is itself inside the
//! margins. The real pose is the cold FKM (the assembly mode reached continuously from the home
//! pose), and the cold FKM of the commanding geometry must give back the commanded pose: so every
//! sampled pose is FKM-able under both geometries, in the assembly mode the identification
//! tracks.

use std::fmt;

use par4_model::{Joints, Kinematics, ModelError, Pose, WorkspaceLimits, WorkspaceVerdict};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::{PoseSampling, PoseSelection, SimError};

/// The FKM converges to 1e-10 mm; a cold FKM further than this from the commanded pose found
/// another solution.
pub(crate) const FKM_AGREEMENT_MM: f64 = 1e-6;

/// A commanded pose, the joint readings the controller sends for it, and where the true robot
/// goes with those readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampledPose {
    /// The pose asked for, in the base frame.
    pub commanded: Pose,
    /// The IKM of `commanded` under the commanding geometry.
    pub joints: Joints,
    /// The FKM of `joints` under the true geometry: where B'0 really is.
    pub real: Pose,
}

/// Why a candidate pose was refused (kept for the error message when sampling gives up).
#[derive(Debug, Clone)]
pub(crate) enum Rejection {
    Outside(&'static str, WorkspaceVerdict),
    NotNearBoundary(f64),
    Fkm(&'static str, ModelError),
    Disagree(&'static str, f64),
    /// The pose reached closes some chain on the other IKM branch (the other elbow): its IKM
    /// does not give back the joints that drove it there.
    OtherBranch(&'static str, f64),
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Outside(who, verdict) => write!(
                f,
                "outside the workspace of the {who} geometry ({verdict:?})"
            ),
            Self::NotNearBoundary(s) => write!(
                f,
                "largest normalised joint {s:.3} is not in the boundary band"
            ),
            Self::Fkm(who, e) => write!(f, "{who} FKM failed ({e})"),
            Self::OtherBranch(who, dq) => write!(
                f,
                "the {who} robot reaches a pose whose IKM differs from its joints by {dq:.3e} rad (another working mode)"
            ),
            Self::Disagree(who, d) => {
                write!(
                    f,
                    "{who} cold FKM lands {d:.3e} mm from the commanded pose (another assembly mode)"
                )
            }
        }
    }
}

/// The error for a pose the simulation needed but the model refused.
pub(crate) fn pose_error(context: &'static str, pose: &Pose, reason: &Rejection) -> SimError {
    SimError::Pose {
        context,
        x: pose.x,
        y: pose.y,
        z: pose.z,
        theta_deg: pose.theta.to_degrees(),
        reason: reason.to_string(),
    }
}

/// The distance between two poses as a length: position, and theta scaled by h.
pub(crate) fn pose_distance(a: &Pose, b: &Pose, h: f64) -> f64 {
    let (dx, dy, dz) = (a.x - b.x, a.y - b.y, a.z - b.z);
    (dx * dx + dy * dy + dz * dz)
        .sqrt()
        .max((h * (a.theta - b.theta)).abs())
}

/// The cold FKM of `joints`: the assembly mode reached continuously from the home pose, which
/// is the one the reference conventions define and par4-identify starts from.
pub(crate) fn cold_fkm(
    model: &Kinematics,
    who: &'static str,
    joints: &Joints,
) -> Result<Pose, Rejection> {
    model.fkm_cold(joints).map_err(|e| Rejection::Fkm(who, e))
}

/// Checks that the cold FKM of `joints` (the IKM of `commanded` under `model`) gives back
/// `commanded`: otherwise the pose lies in another assembly mode than the home pose's, and an
/// identification started from the cold FKM would track the wrong robot.
pub(crate) fn returns_to(
    model: &Kinematics,
    who: &'static str,
    joints: &Joints,
    commanded: &Pose,
) -> Result<(), Rejection> {
    let cold = cold_fkm(model, who, joints)?;
    let d = pose_distance(&cold, commanded, model.geometry().h);
    if d > FKM_AGREEMENT_MM {
        return Err(Rejection::Disagree(who, d));
    }
    Ok(())
}

/// max_i |2 q_i - (q_max + q_min)| / (q_max - q_min): 1 when some joint is on its limit.
pub fn normalised_joint_extent(joints: &Joints, limits: &WorkspaceLimits) -> f64 {
    let centre = limits.joint_max + limits.joint_min;
    let span = limits.joint_max - limits.joint_min;
    joints
        .0
        .iter()
        .map(|q| (2.0 * q - centre).abs() / span)
        .fold(0.0, f64::max)
}

/// Whether `joints` pass `selection` (always, for the uniform mode).
pub fn passes_selection(
    selection: &PoseSelection,
    joints: &Joints,
    limits: &WorkspaceLimits,
) -> bool {
    match *selection {
        PoseSelection::Uniform => true,
        PoseSelection::Boundary { outer_fraction } => {
            normalised_joint_extent(joints, limits) >= 1.0 - outer_fraction
        }
    }
}

/// The joints of `pose` under `model`, if the pose is in its usable workspace.
pub(crate) fn usable_joints(
    model: &Kinematics,
    who: &'static str,
    pose: &Pose,
    limits: &WorkspaceLimits,
) -> Result<Joints, Rejection> {
    match model.workspace_verdict(pose, limits) {
        WorkspaceVerdict::Inside { joints, .. } => Ok(joints),
        other => Err(Rejection::Outside(who, other)),
    }
}

/// Where the true robot goes when driven by `joints`: its cold FKM, which must itself be inside
/// the joint limits and singularity margins (a real robot is not driven next to a singularity).
pub(crate) fn true_pose(
    truth: &Kinematics,
    joints: &Joints,
    limits: &WorkspaceLimits,
) -> Result<Pose, Rejection> {
    let real = cold_fkm(truth, "true", joints)?;
    let back = usable_joints(truth, "true", &real, limits)?;
    // The margins were measured with the IKM's joints; they describe the real robot only if
    // those are the joints that drive it (a chain on its other elbow can sit next to a
    // singularity while the principal branch looks fine).
    let dq = back
        .0
        .iter()
        .zip(&joints.0)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    if dq > 1e-9 {
        return Err(Rejection::OtherBranch("true", dq));
    }
    Ok(real)
}

/// Draws candidates uniformly in the box until `count` pass `accept`, in order.
pub(crate) fn sample_with<T>(
    sampling: &PoseSampling,
    count: usize,
    rng: &mut ChaCha8Rng,
    mut accept: impl FnMut(&Pose) -> Result<T, Rejection>,
) -> Result<Vec<T>, SimError> {
    let b = &sampling.bounds;
    let uniform = |rng: &mut ChaCha8Rng, r: [f64; 2]| r[0] + (r[1] - r[0]) * rng.random::<f64>();
    let max_attempts = sampling.max_attempts_per_pose.saturating_mul(count.max(1));
    let mut out = Vec::with_capacity(count);
    let mut attempts = 0;
    let mut last_rejection = None;
    while out.len() < count {
        if attempts >= max_attempts {
            return Err(SimError::PoseSampling {
                wanted: count,
                found: out.len(),
                attempts,
                last_rejection: last_rejection
                    .map_or_else(|| "none".to_owned(), |r: Rejection| r.to_string()),
            });
        }
        attempts += 1;
        let candidate = Pose::new(
            uniform(rng, b.x_mm),
            uniform(rng, b.y_mm),
            uniform(rng, b.z_mm),
            uniform(rng, b.theta_deg).to_radians(),
        );
        match accept(&candidate) {
            Ok(value) => out.push(value),
            Err(reason) => last_rejection = Some(reason),
        }
    }
    Ok(out)
}

/// `count` poses commanded by `commanding` (the controller's geometry), driven on `truth`.
///
/// Every returned pose is in the usable workspace of `commanding` and, at the pose it really
/// reaches, of `truth`; its joints pass `selection`; the FKM of the joints under `commanding`
/// (cold) gives back the commanded pose and under `truth` (cold) gives `real`.
pub fn sample_poses(
    commanding: &Kinematics,
    truth: &Kinematics,
    sampling: &PoseSampling,
    selection: &PoseSelection,
    count: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<SampledPose>, SimError> {
    sampling.validate()?;
    selection.validate("selection.outer_fraction")?;
    let limits = &sampling.limits;
    sample_with(sampling, count, rng, |candidate| {
        let joints = usable_joints(commanding, "nominal", candidate, limits)?;
        if !passes_selection(selection, &joints, limits) {
            return Err(Rejection::NotNearBoundary(normalised_joint_extent(
                &joints, limits,
            )));
        }
        // The identification starts from the cold FKM of the commanding geometry: it must land
        // on the commanded pose, not in another assembly mode.
        returns_to(commanding, "nominal", &joints, candidate)?;
        let real = true_pose(truth, &joints, limits)?;
        Ok(SampledPose {
            commanded: *candidate,
            joints,
            real,
        })
    })
}
