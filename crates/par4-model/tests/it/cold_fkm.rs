//! The cold FKM (`Kinematics::fkm_cold`) returns the pose of the home pose's assembly mode, the
//! one reached continuously along the straight joint path, or a typed error: never another
//! closure solution. The row that used to end on another solution (`fixtures/cold_fkm/`), and
//! a sweep over random geometries checked against an independent, densely stepped
//! continuation and against `follow_geometry_change` from the nominal.

use std::path::PathBuf;

use par4_model::{
    Geometry, Joints, Kinematics, ModelError, Pose, WorkspaceLimits, follow_geometry_change,
};
use proptest::prelude::*;

use crate::properties::{pose_distance, tilted_case};

fn fixture(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/cold_fkm")
        .join(file)
}

/// The joints of the fixture's row and the pose the identification followed it to.
fn fixture_row() -> (Joints, Pose) {
    let text = std::fs::read_to_string(fixture("rows.csv")).unwrap();
    let cells: Vec<f64> = text
        .lines()
        .find(|l| l.starts_with("77,"))
        .unwrap()
        .split(',')
        .skip(1)
        .map(|c| c.parse().unwrap())
        .collect();
    (
        Joints([cells[0], cells[1], cells[2], cells[3]]),
        Pose::new(cells[4], cells[5], cells[6], cells[7]),
    )
}

#[path = "../support/dense_continuation.rs"]
mod dense;
use dense::dense_continuation;

fn max_joint_error(model: &Kinematics, pose: &Pose, joints: &Joints) -> f64 {
    let back = model.ikm(pose).unwrap();
    (0..4)
        .map(|i| (back.0[i] - joints.0[i]).abs())
        .fold(0.0, f64::max)
}

/// Row 77 of the fixture: the cold FKM's continuation used to accept two half-path steps whose
/// Newton corrections were 35 and 119 mm and to end on a closure solution 24.6 mm (49 deg of
/// plate rotation) from the pose the identification followed. That other solution has the same
/// determinant sign and the IKM gives back the joints from it, so no check of the answer alone
/// can tell it: the fix is in the acceptance of the continuation's steps.
#[test]
fn the_row_that_jumped_is_assembled_on_its_branch() {
    let geometry = Geometry::load(fixture("paper_fit.toml")).unwrap();
    let model = geometry.kinematics();
    let (q, followed) = fixture_row();

    let cold = model.fkm_cold(&q).unwrap();
    assert!(
        pose_distance(&cold, &followed) < 1e-6 && (cold.theta - followed.theta).abs() < 1e-8,
        "cold {cold:?}, followed {followed:?}"
    );
    assert!(max_joint_error(&model, &cold, &q) < 1e-9);
    let dense = dense_continuation(&model, &q, 20_000).unwrap();
    assert!(pose_distance(&cold, &dense) < 1e-8, "dense {dense:?}");

    // The solution the old continuation ended on: Newton from near it.
    let guess = Pose::from_degrees(-92.56, 71.92, -115.71, 93.64);
    let (other, other_mode) = model.fkm_with_mode(&q, &guess).unwrap();
    let gap = pose_distance(&other, &followed);
    assert!((gap - 24.62).abs() < 0.01, "gap {gap} mm");
    assert!((other.theta - followed.theta).abs().to_degrees() > 45.0);
    assert_eq!(Some(other_mode), model.assembly_mode(&cold, &q));
    assert!(max_joint_error(&model, &other, &q) < 1e-9);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1024, max_global_rejects: 1_000_000, ..ProptestConfig::default() })]

    /// Every success of the cold FKM gives back the joints through the IKM, closes the chains
    /// to 1e-10 mm, has the home pose's assembly mode, is the densely stepped continuation's
    /// pose, and is the pose `follow_geometry_change` carries the nominal's pose of the joints
    /// to; every failure is a typed error.
    #[test]
    fn every_cold_fkm_answer_is_the_home_modes_pose((changed, _pose, q) in tilted_case(-450.0..450.0, -500.0..400.0, -700.0..0.0)) {
        let model = changed.kinematics();
        let home = changed.home_pose();
        let home_mode = model.assembly_mode(&home, &model.ikm(&home).unwrap());
        match model.fkm_cold(&q) {
            Ok(cold) => {
                let error = max_joint_error(&model, &cold, &q);
                prop_assert!(error < 1e-9, "IKM round trip {error:e} rad");
                // Converged as the warm FKM is (its default tolerance).
                let closure = model
                    .closure_errors_mm(&cold, &q)
                    .iter()
                    .fold(0.0_f64, |m, e| m.max(e.abs()));
                prop_assert!(closure <= 1e-10, "closure error {closure:e} mm");
                prop_assert_eq!(model.assembly_mode(&cold, &q), home_mode);
                if let Some(dense) = dense_continuation(&model, &q, 4_000) {
                    prop_assert!(
                        pose_distance(&cold, &dense) < 1e-8 && (cold.theta - dense.theta).abs() < 1e-10,
                        "cold {cold:?}, dense continuation {dense:?}"
                    );
                }
                // The nominal's pose of the joints, carried through the change. A change of a
                // few millimetres moves a pose of the usable workspace by a few millimetres; a
                // nominal pose farther away is on the far side of a fold of the closure
                // solutions, where the two paths need not meet. The turn counts, as h theta:
                // a nominal pose 11 mm from the answer but turned 73 deg from it was carried
                // to another solution than the answer's.
                let nominal = Geometry::par4_nominal();
                if let Ok(start) = nominal.kinematics().fkm_cold(&q)
                    && nominal.kinematics().in_workspace(&start, &WorkspaceLimits::default())
                    && pose_distance(&start, &cold)
                        .max(changed.h * (start.theta - cold.theta).abs()) < 20.0
                    && let Ok(followed) = follow_geometry_change(&nominal, &start, &changed, &q)
                {
                    prop_assert!(
                        pose_distance(&cold, &followed) < 1e-8 && (cold.theta - followed.theta).abs() < 1e-10,
                        "cold {cold:?}, followed from the nominal {followed:?}"
                    );
                }
            }
            Err(e) => prop_assert!(
                e.is_numerical()
                    || matches!(e, ModelError::Unreachable { .. } | ModelError::SerialSingularity { .. }),
                "{e}"
            ),
        }
    }
}

/// A refused answer is a numerical failure (exit 2 in the CLI) whose message names the joints
/// and the numbers of the check that failed.
#[test]
fn a_refused_answer_names_the_joints_and_the_check() {
    let e = ModelError::ColdFkmRefused {
        joints_deg: [1.0, -2.0, 3.5, 0.25],
        check: par4_model::ColdFkmCheck::JointsNotReproduced {
            max_error_rad: 0.3,
            tolerance_rad: 1e-9,
        },
    };
    let text = e.to_string();
    assert!(
        text.contains("(1.000000, -2.000000, 3.500000, 0.250000) deg"),
        "{text}"
    );
    assert!(text.contains("3.000e-1 rad"), "{text}");
    assert!(e.is_numerical());
}
