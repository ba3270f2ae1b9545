//! Following a pose, at fixed joints, through a change of geometry
//! (`follow_geometry_change`): from the nominal to a geometry with Table I-sized errors and
//! tilted motor axes, the pose reached is that geometry's own pose of the joints, the one on
//! the branch the nominal's pose is on.

use par4_model::{FOLLOW_STEP_MM, Geometry, ModelError, Pose, follow_geometry_change};
use proptest::prelude::*;

use crate::properties::{pose_distance, tilted_case};

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    /// The nominal's pose of the joints of a pose of the changed geometry, found by Newton from
    /// that pose, followed back through the change: the pose itself.
    #[test]
    fn following_the_change_reaches_the_geometrys_own_pose((changed, pose, q) in tilted_case(-300.0..300.0, -330.0..230.0, -650.0..-200.0)) {
        let nominal = Geometry::par4_nominal();
        let model = nominal.kinematics();
        let Ok((start, mode)) = model.fkm_with_mode(&q, &pose) else {
            return Err(TestCaseError::reject("the nominal cannot assemble these joints"));
        };
        // Newton from the pose finds the nominal's solution on the same branch when the change
        // moves it little; a start that lands far away is on another branch, not the subject.
        prop_assume!(pose_distance(&start, &pose) < 20.0 && (start.theta - pose.theta).abs() < 0.1);
        prop_assume!(Some(mode) == changed.kinematics().assembly_mode(&pose, &q));
        let followed = follow_geometry_change(&nominal, &start, &changed, &q)
            .map_err(|e| TestCaseError::fail(format!("{e}")))?;
        prop_assert!(
            pose_distance(&followed, &pose) < 1e-8 && (followed.theta - pose.theta).abs() < 1e-10,
            "followed {followed:?}, pose {pose:?}"
        );
    }
}

/// A change that moves the pose by more than a step allows is taken in smaller steps, and the
/// refusal to jump is reported with its numbers when no step is small enough.
#[test]
fn a_step_that_jumps_is_refused() {
    let nominal = Geometry::par4_nominal();
    let pose = Pose::from_degrees(40.0, -30.0, -480.0, 5.0);
    let q = nominal.kinematics().ikm(&pose).unwrap();
    // A forearm 30 mm longer moves the plate by tens of mm: many steps, the same branch.
    let mut longer = nominal;
    for c in &mut longer.chains {
        c.forearm += 30.0;
    }
    let followed = follow_geometry_change(&nominal, &pose, &longer, &q).unwrap();
    let moved = pose_distance(&followed, &pose);
    assert!(moved > 5.0 * FOLLOW_STEP_MM, "moved {moved} mm");
    let back = follow_geometry_change(&longer, &followed, &nominal, &q).unwrap();
    assert!(pose_distance(&back, &pose) < 1e-8);
    // A pose that is not a closure solution under `from` at all cannot be followed.
    let off = Pose::new(pose.x + 200.0, pose.y, pose.z, pose.theta);
    match follow_geometry_change(&nominal, &off, &longer, &q) {
        Err(ModelError::FollowFailed { cause, .. }) => {
            assert!(
                matches!(*cause, ModelError::FollowStepRefused { .. }),
                "{cause:?}"
            )
        }
        other => panic!("{other:?}"),
    }
}
