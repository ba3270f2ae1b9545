//! Following one measured pose, at fixed joints, through a change of geometry: how a pose
//! found under one geometry (the nominal, or an identified one) is carried to another so that
//! it stays on its branch of closure solutions, as identification carries every measured pose
//! from iterate to iterate.
//!
//! The cold FKM ([`crate::Kinematics::fkm_cold`]) instead finds a pose from the home pose
//! along the straight joint path: the convention's pose for that geometry, or an error (near
//! the top of the workspace, where the plate turns by tens of degrees along the path, it used
//! to stop short of rows or to reach another solution of the same determinant sign;
//! docs/extended-model.md, "Held-out rows"). Predicting held-out distances with an identified
//! geometry follows each row from a geometry under which its pose is known, the branch the
//! identification tracked, which needs no continuation from the home pose.

use crate::{EXTENDED_PARAMETER_COUNT, Geometry, Joints, ModelError, Pose};

/// The most one step may move the pose (mm, the plate's turn counted as h theta): a step that
/// moves it further is refused and halved. The identification's own tracker allows 2 mm
/// beyond its first-order prediction; a jump to another branch of solutions is tens to
/// hundreds of millimetres.
pub const FOLLOW_STEP_MM: f64 = 2.0;

/// Smallest fraction of the change one step may take before following gives up.
const SMALLEST_STEP: f64 = 1.0 / 1_048_576.0;

/// The pose of `joints` under `to`, followed from `pose`, its pose under `from`: along the
/// straight path between the two geometries (their extended parameter vectors), each step a
/// warm Newton solve from the previous pose, refused and halved when Newton fails, when the
/// assembly mode (the sign of det(df/dx)) changes or when the pose moves by more than
/// [`FOLLOW_STEP_MM`]. The whole change is tried in one step first: between an identified
/// geometry and a fold's refit of it the change is tiny, and that step is the only one.
pub fn follow_geometry_change(
    from: &Geometry,
    pose: &Pose,
    to: &Geometry,
    joints: &Joints,
) -> Result<Pose, ModelError> {
    let start_mode =
        from.kinematics()
            .assembly_mode(pose, joints)
            .ok_or(ModelError::SingularJacobian {
                iterations: 0,
                residual: from
                    .kinematics()
                    .closure_errors_mm(pose, joints)
                    .iter()
                    .fold(0.0_f64, |m, e| m.max(e.abs())),
                pivot: 0.0,
            })?;
    let (k0, k1) = (from.to_extended_vector(), to.to_extended_vector());
    let h = from.h.max(to.h);
    let moved = |a: &Pose, b: &Pose| {
        let d = [a.x - b.x, a.y - b.y, a.z - b.z];
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            .sqrt()
            .max((h * (a.theta - b.theta)).abs())
    };
    let mut current = *pose;
    let (mut fraction, mut step) = (0.0_f64, 1.0_f64);
    while fraction < 1.0 {
        let next = (fraction + step).min(1.0);
        let attempt = (|| {
            let geometry = if next == 1.0 {
                *to
            } else {
                let k: [f64; EXTENDED_PARAMETER_COUNT] =
                    std::array::from_fn(|i| k0[i] + next * (k1[i] - k0[i]));
                Geometry::from_extended_vector(&k)?
            };
            let (found, mode) = geometry.kinematics().fkm_with_mode(joints, &current)?;
            let moved_mm = moved(&found, &current);
            let mode_changed = mode != start_mode;
            if mode_changed || moved_mm > FOLLOW_STEP_MM {
                return Err(ModelError::FollowStepRefused {
                    moved_mm,
                    limit_mm: FOLLOW_STEP_MM,
                    mode_changed,
                });
            }
            Ok(found)
        })();
        match attempt {
            Ok(found) => {
                current = found;
                fraction = next;
                step = (step * 2.0).min(1.0);
            }
            Err(cause) => {
                step *= 0.5;
                if step < SMALLEST_STEP {
                    return Err(ModelError::FollowFailed {
                        fraction,
                        cause: Box::new(cause),
                    });
                }
            }
        }
    }
    Ok(current)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With no change of geometry, following is one Newton solve from the pose itself.
    #[test]
    fn no_change_returns_the_pose() {
        let g = Geometry::par4_nominal();
        let model = g.kinematics();
        let pose = Pose::new(60.0, -20.0, -520.0, 0.3);
        let q = model.ikm(&pose).unwrap();
        let found = follow_geometry_change(&g, &pose, &g, &q).unwrap();
        assert!((found.x - pose.x).abs() < 1e-9 && (found.theta - pose.theta).abs() < 1e-12);
    }
}
