//! Property tests: the IKM/FKM round trip and every analytic Jacobian against central finite
//! differences, over random reachable poses of random perturbed geometries.

use par4_model::{
    Geometry, Joints, Kinematics, PARAMETER_COUNT, ParameterKind, Pose, WorkspaceLimits,
    parameter_kind,
};
use proptest::prelude::*;

/// The nominal Par4 with every length moved by up to 4 mm and every angle by up to 1 deg.
pub(crate) fn perturbed_geometry() -> impl Strategy<Value = Geometry> {
    prop::collection::vec(-1.0..1.0_f64, PARAMETER_COUNT).prop_map(|u| {
        let mut k = Geometry::par4_nominal().to_vector();
        for (i, ui) in u.into_iter().enumerate() {
            k[i] += match parameter_kind(i) {
                ParameterKind::Length => 4.0 * ui,
                ParameterKind::Angle => 1.0_f64.to_radians() * ui,
            };
        }
        Geometry::from_vector(&k).unwrap()
    })
}

/// A geometry with lengths moved by up to 4 mm, angles by up to 1 deg and motor axes tilted by
/// up to 1 deg, and a pose of its workspace in the box `x` x `y` x `z` (mm; theta within
/// +-45 deg) with its joints.
pub(crate) fn tilted_case(
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    z: std::ops::Range<f64>,
) -> impl Strategy<Value = (Geometry, Pose, Joints)> {
    (
        perturbed_geometry(),
        prop::array::uniform4(-1.0..1.0_f64),
        x,
        y,
        z,
        -45.0..45.0_f64,
    )
        .prop_filter_map(
            "pose outside the workspace",
            |(mut g, tilts, x, y, z, theta)| {
                for (c, t) in g.chains.iter_mut().zip(tilts) {
                    c.tilt = t.to_radians();
                }
                let pose = Pose::from_degrees(x, y, z, theta);
                let model = g.kinematics();
                if !model.in_workspace(&pose, &WorkspaceLimits::default()) {
                    return None;
                }
                let q = model.ikm(&pose).ok()?;
                Some((g, pose, q))
            },
        )
}

/// A geometry and a pose inside its workspace (joints within +-45 deg, away from singularities).
pub(crate) fn reachable_case() -> impl Strategy<Value = (Geometry, Pose, Joints)> {
    (
        perturbed_geometry(),
        -300.0..300.0_f64,
        -330.0..230.0_f64,
        -650.0..-200.0_f64,
        -45.0..45.0_f64,
    )
        .prop_filter_map("pose outside the workspace", |(g, x, y, z, theta)| {
            let pose = Pose::from_degrees(x, y, z, theta);
            let model = g.kinematics();
            if !model.in_workspace(&pose, &WorkspaceLimits::default()) {
                return None;
            }
            let q = model.ikm(&pose).ok()?;
            Some((g, pose, q))
        })
}

/// A geometry and up to 40 poses inside its workspace, with their joints and a warm-start guess
/// up to 5 mm and 0.5 deg off each, as identification uses them.
fn batch_case() -> impl Strategy<Value = (Geometry, Vec<(Pose, Joints, Pose)>)> {
    let raw = (
        -300.0..300.0_f64,
        -330.0..230.0_f64,
        -650.0..-200.0_f64,
        -45.0..45.0_f64,
        -5.0..5.0_f64,
        -5.0..5.0_f64,
        -5.0..5.0_f64,
        -0.5..0.5_f64,
    );
    (perturbed_geometry(), prop::collection::vec(raw, 1..40)).prop_filter_map(
        "no pose inside the workspace",
        |(g, raw)| {
            let model = g.kinematics();
            let cases: Vec<_> = raw
                .into_iter()
                .filter_map(|(x, y, z, theta, dx, dy, dz, dtheta)| {
                    let pose = Pose::from_degrees(x, y, z, theta);
                    if !model.in_workspace(&pose, &WorkspaceLimits::default()) {
                        return None;
                    }
                    let q = model.ikm(&pose).ok()?;
                    let guess = Pose::new(
                        pose.x + dx,
                        pose.y + dy,
                        pose.z + dz,
                        pose.theta + dtheta.to_radians(),
                    );
                    Some((pose, q, guess))
                })
                .collect();
            (!cases.is_empty()).then_some((g, cases))
        },
    )
}

/// max(|dX|, h |dtheta|) relative to |B'0| (at least 200 mm in the workspace): what "equal to
/// 1e-12 relative" means for a pose.
pub(crate) fn relative_pose_error(a: &Pose, b: &Pose, h: f64) -> f64 {
    pose_distance(a, b).max(h * (a.theta - b.theta).abs()) / pose_distance(b, &Pose::default())
}

pub(crate) fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

pub(crate) fn max_abs(a: &[f64]) -> f64 {
    a.iter().fold(0.0_f64, |m, v| m.max(v.abs()))
}

pub(crate) fn pose_distance(a: &Pose, b: &Pose) -> f64 {
    ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2)).sqrt()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    #[test]
    fn ikm_fkm_round_trip((g, pose, q) in reachable_case()) {
        let model = g.kinematics();
        let cold = model.fkm_cold(&q).unwrap();
        prop_assert!(pose_distance(&cold, &pose) < 1e-9, "cold {cold:?} vs {pose:?}");
        prop_assert!((cold.theta - pose.theta).abs() * g.h < 1e-9);
        let guess = Pose::new(pose.x + 3.0, pose.y - 2.0, pose.z + 2.5, pose.theta + 0.01);
        let warm = model.fkm(&q, &guess).unwrap();
        prop_assert!(pose_distance(&warm, &pose) < 1e-9, "warm {warm:?} vs {pose:?}");
        let residual = max_abs(&model.closure_errors_mm(&warm, &q));
        prop_assert!(residual < 1e-9, "closure error {residual:e} mm");
    }

    #[test]
    fn ikm_batch_matches_scalar(cases in prop::collection::vec(reachable_case(), 1..40)) {
        let model = cases[0].0.kinematics();
        let poses: Vec<Pose> = cases.iter().map(|c| c.1).collect();
        let mut out = vec![Joints::default(); poses.len()];
        // Poses reachable for their own geometry may not be for the first one: compare only
        // when the whole batch is reachable, and check the failing index otherwise.
        match model.ikm_batch(&poses, &mut out) {
            Ok(()) => for (p, q) in poses.iter().zip(&out) {
                let s = model.ikm(p).unwrap();
                prop_assert!(max_abs_diff(&q.0, &s.0) < 1e-13, "{q:?} vs {s:?}");
            },
            Err(par4_model::ModelError::Batch { index, .. }) => {
                prop_assert!(model.ikm(&poses[index]).is_err());
                for k in 0..index {
                    prop_assert!(model.ikm(&poses[k]).is_ok());
                }
            }
            Err(other) => prop_assert!(false, "unexpected error {other}"),
        }
    }

    /// The SIMD IKM against the scalar IKM (libm atan2) on one perturbed geometry: 1e-13 rad,
    /// that is 1e-13 relative to the 1 rad scale of the angles.
    #[test]
    fn ikm_batch_matches_scalar_on_perturbed_geometry((g, cases) in batch_case()) {
        let model = g.kinematics();
        let poses: Vec<Pose> = cases.iter().map(|c| c.0).collect();
        let mut out = vec![Joints::default(); poses.len()];
        model.ikm_batch(&poses, &mut out).unwrap();
        for (k, (_, q, _)) in cases.iter().enumerate() {
            prop_assert!(max_abs_diff(&out[k].0, &q.0) <= 1e-13, "{k}: {:?} vs {q:?}", out[k]);
        }
    }

    /// The SIMD FKM against the scalar FKM from the same guesses, and against the scalar FKM run
    /// to 1e-12 mm (the root to rounding): both within 1e-12 relative (see
    /// `relative_pose_error`), and within the 1e-10 mm the FKM promises of the tight root.
    #[test]
    fn fkm_batch_matches_scalar((g, cases) in batch_case()) {
        let model = g.kinematics();
        let joints: Vec<Joints> = cases.iter().map(|c| c.1).collect();
        let guesses: Vec<Pose> = cases.iter().map(|c| c.2).collect();
        let mut out = vec![Pose::default(); joints.len()];
        let scalar: Vec<_> = joints.iter().zip(&guesses).map(|(q, guess)| model.fkm(q, guess)).collect();
        match (model.fkm_batch(&joints, &guesses, &mut out), scalar.iter().position(Result::is_err)) {
            (Ok(()), None) => {
                for k in 0..joints.len() {
                    let s = scalar[k].as_ref().unwrap();
                    let err = relative_pose_error(&out[k], s, g.h);
                    prop_assert!(err <= 1e-12, "{k}: {:?} vs {s:?} ({err:e})", out[k]);
                    let root = Pose::from_array(tight_fkm(&model, &joints[k], &guesses[k]));
                    let err = relative_pose_error(&out[k], &root, g.h);
                    prop_assert!(err <= 1e-12, "{k}: {:?} vs tight {root:?} ({err:e})", out[k]);
                    prop_assert!(pose_distance(&out[k], &root) < 1e-10);
                    prop_assert!((out[k].theta - root.theta).abs() * g.h < 1e-10);
                }
            }
            (Err(par4_model::ModelError::Batch { index, source }), Some(first)) => {
                prop_assert_eq!(index, first);
                prop_assert_eq!(Err(*source), scalar[first].clone());
            }
            (batch, first) => prop_assert!(false, "batch {batch:?}, first scalar failure {first:?}"),
        }
    }

    #[test]
    fn closure_pose_jacobian_matches_finite_differences((g, pose, q) in reachable_case()) {
        let model = g.kinematics();
        let analytic = model.closure_jacobian_pose(&pose, &q);
        for k in 0..4 {
            let step = if k == 3 { 1e-6 } else { 1e-4 };
            let fd = central(|t| {
                let mut a = pose.to_array();
                a[k] += t;
                model.closure_residuals(&Pose::from_array(a), &q)
            }, step);
            let col: Vec<f64> = (0..4).map(|r| analytic[(r, k)]).collect();
            let tolerance = 1e-7 * max_abs(&col) + closure_rounding_floor(step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "column {k}: {col:?} vs {fd:?}");
        }
    }

    #[test]
    fn closure_joint_and_geometry_jacobians_match_finite_differences((g, pose, q) in reachable_case()) {
        let model = g.kinematics();
        let dq = model.closure_jacobian_joints(&pose, &q);
        for k in 0..4 {
            let fd = central(|t| {
                let mut qq = q;
                qq.0[k] += t;
                model.closure_residuals(&pose, &qq)
            }, 1e-6);
            for r in 0..4 {
                let expected = if r == k { dq[k] } else { 0.0 };
                let tolerance = 1e-7 * dq[k].abs() + closure_rounding_floor(1e-6);
                prop_assert!((fd[r] - expected).abs() <= tolerance, "df{r}/dq{k}: {expected} vs {}", fd[r]);
            }
        }
        let dk = model.closure_jacobian_geometry(&pose, &q);
        let k0 = g.to_vector();
        for p in 0..PARAMETER_COUNT {
            // f is quadratic in the lengths, so a large step is exact up to rounding.
            let step = match parameter_kind(p) { ParameterKind::Length => 1e-2, ParameterKind::Angle => 1e-6 };
            let fd = central(|t| {
                let mut k = k0;
                k[p] += t;
                Geometry::from_vector(&k).unwrap().kinematics().closure_residuals(&pose, &q)
            }, step);
            let col: Vec<f64> = (0..4).map(|r| dk[(r, p)]).collect();
            let tolerance = 1e-7 * max_abs(&col) + closure_rounding_floor(step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "parameter {p}: {col:?} vs {fd:?}");
        }
    }

    #[test]
    fn kinematic_jacobian_and_pose_sensitivity_match_finite_differences((g, pose, q) in reachable_case()) {
        // Near the parallel-singularity margin the pose is very nonlinear in q and K (a case
        // with condition 48 had central differences off by 1e-2 at 1e-5 rad, converging to the
        // analytic value only below 1e-6 rad): small steps, Richardson's extrapolation, and the
        // FKM converged to 1e-12 mm so that the small steps are not drowned in its noise.
        let model = g.kinematics();
        let dxdq = model.kinematic_jacobian(&pose, &q).unwrap();
        for k in 0..4 {
            let step = 2e-6;
            let fd = richardson(|t| {
                let mut qq = q;
                qq.0[k] += t;
                tight_fkm(&model, &qq, &pose)
            }, step);
            let col: Vec<f64> = (0..4).map(|r| dxdq[(r, k)]).collect();
            let tolerance = 1e-6 * max_abs(&col) + 3.0 * tight_fkm_floor(0.5 * step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "dx/dq{k}: {col:?} vs {fd:?}");
        }
        let dxdk = model.pose_sensitivity(&pose, &q).unwrap();
        let k0 = g.to_vector();
        for p in 0..PARAMETER_COUNT {
            let step = match parameter_kind(p) { ParameterKind::Length => 1e-3, ParameterKind::Angle => 2e-6 };
            let fd = richardson(|t| {
                let mut k = k0;
                k[p] += t;
                let perturbed: Kinematics = Geometry::from_vector(&k).unwrap().kinematics();
                tight_fkm(&perturbed, &q, &pose)
            }, step);
            let col: Vec<f64> = (0..4).map(|r| dxdk[(r, p)]).collect();
            let tolerance = 1e-6 * max_abs(&col) + 3.0 * tight_fkm_floor(0.5 * step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "dx/dK{p}: {col:?} vs {fd:?}");
        }
    }

    #[test]
    fn singularity_measures_are_in_range((g, pose, q) in reachable_case()) {
        let m = g.kinematics().singularity_measures(&pose, &q);
        prop_assert!(m.parallel_condition >= 1.0 && m.parallel_condition <= WorkspaceLimits::default().max_parallel_condition);
        for s in m.serial_margins {
            prop_assert!((WorkspaceLimits::default().min_serial_margin..=1.0 + 1e-12).contains(&s), "{s}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    /// The fused IKM derivatives against central differences of the IKM itself.
    #[test]
    fn ikm_derivatives_match_finite_differences_of_the_ikm((g, pose, q) in reachable_case()) {
        let model = g.kinematics();
        let d = model.ikm_derivatives(&pose).unwrap();
        prop_assert_eq!(d.joints, q);
        let ikm = |m: &Kinematics, p: &Pose| m.ikm(p).unwrap().0;
        for k in 0..4 {
            let step = if k == 3 { 1e-6 } else { 1e-4 };
            let fd = central(|t| {
                let mut a = pose.to_array();
                a[k] += t;
                ikm(&model, &Pose::from_array(a))
            }, step);
            let col: Vec<f64> = (0..4).map(|r| d.dq_dpose[r][k]).collect();
            let tolerance = 1e-7 * max_abs(&col) + ikm_rounding_floor(step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "dq/dx{k}: {col:?} vs {fd:?}");
        }
        let k0 = g.to_vector();
        for p in 0..PARAMETER_COUNT {
            let step = match parameter_kind(p) { ParameterKind::Length => 1e-4, ParameterKind::Angle => 1e-6 };
            let fd = central(|t| {
                let mut k = k0;
                k[p] += t;
                ikm(&Geometry::from_vector(&k).unwrap().kinematics(), &pose)
            }, step);
            let col: Vec<f64> = (0..4).map(|r| d.geometry_row(r)[p]).collect();
            let tolerance = 1e-7 * max_abs(&col) + ikm_rounding_floor(step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "dq/dK{p}: {col:?} vs {fd:?}");
        }
    }

    /// The fused IKM derivatives are the implicit-function quotients of the closure
    /// derivatives, -(df_i/dz) / (df_i/dq_i), to 1e-12 relative, and df/dq is the closure's.
    #[test]
    fn ikm_derivatives_are_the_closure_quotients((g, pose, q) in reachable_case()) {
        let model = g.kinematics();
        let d = model.ikm_derivatives(&pose).unwrap();
        let dfdq = model.closure_jacobian_joints(&pose, &q);
        let dfdx = model.closure_jacobian_pose(&pose, &q);
        let dfdk = model.closure_jacobian_geometry(&pose, &q);
        for i in 0..4 {
            prop_assert!((d.df_dq[i] - dfdq[i]).abs() <= 1e-12 * dfdq[i].abs(), "df/dq{i}");
            let pose_row: Vec<f64> = (0..4).map(|k| -dfdx[(i, k)] / dfdq[i]).collect();
            prop_assert!(max_abs_diff(&d.dq_dpose[i], &pose_row) <= 1e-12 * max_abs(&pose_row), "dq{i}/dx");
            let geometry_row: Vec<f64> = (0..PARAMETER_COUNT).map(|p| -dfdk[(i, p)] / dfdq[i]).collect();
            prop_assert!(max_abs_diff(&d.geometry_row(i), &geometry_row) <= 1e-12 * max_abs(&geometry_row), "dq{i}/dK");
        }
        // The serial margin is built on the same df/dq.
        let margins = model.singularity_measures(&pose, &q).serial_margins;
        for i in 0..4 {
            let c = &g.chains[i];
            let margin = d.df_dq[i].abs() / (2.0 * c.arm * c.forearm);
            prop_assert!((margin - margins[i]).abs() <= 1e-12, "margin {i}");
        }
    }
}

/// The rounding noise of a central difference of IKM joints: a joint is known to about
/// 10 eps rad (I, J, K are sums of terms of 3e5 mm^2, df/dq is at least 2 l L 0.2 = 5e4 mm^2
/// in the workspace).
pub(crate) fn ikm_rounding_floor(step: f64) -> f64 {
    2.0 * 10.0 * f64::EPSILON / (2.0 * step)
}

/// The rounding noise of a central difference of closure residuals: the terms of f are about
/// 3e5 mm^2, each known to a few ulp.
pub(crate) fn closure_rounding_floor(step: f64) -> f64 {
    4.0 * f64::EPSILON * 3e5 / step
}

/// The FKM converged to 1e-12 mm, for difference quotients with small steps.
pub(crate) fn tight_fkm(model: &Kinematics, q: &Joints, guess: &Pose) -> [f64; 4] {
    let options = par4_model::FkmOptions {
        tolerance: 1e-12,
        max_iterations: 50,
    };
    model.fkm_with(q, guess, &options).unwrap().0.to_array()
}

/// The noise of a central difference of [`tight_fkm`] results.
pub(crate) fn tight_fkm_floor(step: f64) -> f64 {
    2e-12 / step
}

/// Richardson's extrapolation of central differences at `step` and `step / 2`: error O(step^4),
/// so that the FKM-based checks are limited by the FKM's convergence (the floor, amplified
/// about 3 times by the extrapolation) rather than by curvature near the workspace limits.
pub(crate) fn richardson<const N: usize>(f: impl Fn(f64) -> [f64; N], step: f64) -> Vec<f64> {
    let coarse = central(&f, step);
    let fine = central(&f, 0.5 * step);
    fine.iter()
        .zip(&coarse)
        .map(|(f2, f1)| f2 + (f2 - f1) / 3.0)
        .collect()
}

pub(crate) fn central<const N: usize>(f: impl Fn(f64) -> [f64; N], step: f64) -> Vec<f64> {
    let plus = f(step);
    let minus = f(-step);
    (0..N)
        .map(|i| (plus[i] - minus[i]) / (2.0 * step))
        .collect()
}

#[test]
fn tool_rotation_amplifies_by_four() {
    let quarter = std::f64::consts::FRAC_PI_4;
    assert_eq!(par4_model::tool_angle(quarter), std::f64::consts::PI);
    assert_eq!(par4_model::tool_angle(-quarter), -std::f64::consts::PI);
    assert_eq!(par4_model::plate_angle(par4_model::tool_angle(0.3)), 0.3);
}

#[test]
fn unreachable_pose_names_chain_and_discriminant() {
    let model = Geometry::par4_nominal().kinematics();
    let err = model.ikm(&Pose::new(0.0, -50.0, -2000.0, 0.0)).unwrap_err();
    match err {
        par4_model::ModelError::Unreachable {
            chain,
            discriminant,
        } => {
            assert_eq!(chain, 0);
            assert!(discriminant < 0.0);
        }
        other => panic!("expected Unreachable, got {other}"),
    }
    assert!(model.ikm(&Pose::new(0.0, f64::NAN, -300.0, 0.0)).is_err());
}

#[test]
fn ikm_derivatives_refuse_a_serial_singularity() {
    // Arm and forearm of 350 mm, and B'0 on the motor centre P0: chain 0's forearm folds back
    // onto its arm for every joint angle, df_0/dq_0 = 0, and the IKM's root is degenerate.
    let g = Geometry::par4_nominal();
    let model = g.kinematics();
    let c = &g.chains[0];
    let pose = Pose::new(c.xp, c.yp, c.zp, 0.0);
    assert!(model.ikm(&pose).is_ok());
    match model.ikm_derivatives(&pose) {
        Err(par4_model::ModelError::SerialSingularity { chain, derivative }) => {
            assert_eq!(chain, 0);
            assert!(
                !(derivative != 0.0 && derivative.is_finite()),
                "{derivative}"
            );
        }
        other => panic!("expected a serial singularity, got {other:?}"),
    }
    // Where the IKM fails, the derivatives fail in the same way.
    let far = Pose::new(0.0, -50.0, -2000.0, 0.0);
    assert_eq!(
        model.ikm_derivatives(&far).unwrap_err(),
        model.ikm(&far).unwrap_err()
    );
}

#[test]
fn an_unreachable_home_pose_is_an_error_of_the_cold_fkm_only() {
    // Arms and forearms of 10 mm cannot reach the home pose, 300 mm below the motors.
    let mut g = Geometry::par4_nominal();
    for c in &mut g.chains {
        c.arm = 10.0;
        c.forearm = 10.0;
    }
    let model = g.kinematics();
    let home_error = model.ikm(&g.home_pose()).unwrap_err();
    assert!(matches!(
        home_error,
        par4_model::ModelError::Unreachable { .. }
    ));
    assert_eq!(model.fkm_cold(&Joints::default()).unwrap_err(), home_error);
    // The rest of the model works: a pose under chain 0's motor, 15 mm down.
    let c = &g.chains[0];
    let near = Pose::new(c.xp, c.yp, c.zp - 15.0, 0.0);
    assert!(model.closure_residuals(&near, &Joints::default())[0].is_finite());
}

#[test]
fn singular_or_hopeless_fkm_reports_iterations_and_residual() {
    let model = Geometry::par4_nominal().kinematics();
    // Joints with every arm pointing straight up cannot be closed by the forearms.
    let q = Joints::from_degrees([-170.0, -170.0, -170.0, -170.0]);
    match model.fkm(&q, &Geometry::par4_nominal().home_pose()) {
        Err(par4_model::ModelError::NotConverged {
            iterations,
            residual,
        }) => {
            assert!(iterations > 0 && residual > 1.0, "{iterations} {residual}");
        }
        Err(par4_model::ModelError::SingularJacobian {
            iterations,
            residual,
            ..
        }) => {
            assert!(iterations > 0 && residual > 1.0, "{iterations} {residual}");
        }
        other => panic!("expected a failure, got {other:?}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    /// The warm FKM's stopping rule (step below the tolerance, or the quadratic-convergence
    /// estimate of the remaining error below a hundredth of it) really delivers 1e-10 mm.
    #[test]
    fn fkm_meets_its_tolerance((g, pose, q) in reachable_case(), dx in -5.0..5.0_f64, dy in -5.0..5.0_f64, dz in -5.0..5.0_f64) {
        let model = g.kinematics();
        let guess = Pose::new(pose.x + dx, pose.y + dy, pose.z + dz, pose.theta - 0.005);
        let found = model.fkm(&q, &guess).unwrap();
        prop_assert!(pose_distance(&found, &pose) < 1e-10, "{:e}", pose_distance(&found, &pose));
        prop_assert!((found.theta - pose.theta).abs() * g.h < 1e-10);
    }
}
