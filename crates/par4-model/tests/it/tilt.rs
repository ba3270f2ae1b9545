//! The tilted motor axes, the extension beyond the paper's hypothesis ii: the reference IKM of a
//! tilted robot (`fixtures/reference/tilt`, computed by an independent implementation), the
//! IKM/FKM round trip, every derivative with tilt against central finite differences, the batch
//! kernels, and, with every tilt zero, the paper's formulas.

use std::path::PathBuf;

use par4_model::{
    EXTENDED_PARAMETER_COUNT, Geometry, Joints, Kinematics, ModelError, PARAMETER_COUNT,
    PARAMETERS_PER_CHAIN, ParameterKind, Pose, WorkspaceLimits, parameter_kind, tilt_index,
};
use proptest::prelude::*;

use crate::properties::{
    central, closure_rounding_floor, ikm_rounding_floor, max_abs, max_abs_diff, perturbed_geometry,
    pose_distance, relative_pose_error, richardson, tight_fkm, tight_fkm_floor,
};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures")
}

/// The nominal Par4 with every length moved by up to 4 mm, every angle by up to 1 deg, and each
/// motor axis tilted by up to 1 deg.
fn tilted_geometry() -> impl Strategy<Value = Geometry> {
    (perturbed_geometry(), prop::array::uniform4(-1.0..1.0_f64)).prop_map(|(mut g, tilts)| {
        for (c, t) in g.chains.iter_mut().zip(tilts) {
            c.tilt = t.to_radians();
        }
        g
    })
}

/// A tilted geometry and a pose inside its workspace, with its joints.
fn tilted_case() -> impl Strategy<Value = (Geometry, Pose, Joints)> {
    (
        tilted_geometry(),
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

/// A tilted geometry and up to 40 poses of its workspace with their joints and a warm-start
/// guess up to 5 mm and 0.5 deg off.
fn tilted_batch_case() -> impl Strategy<Value = (Geometry, Vec<(Pose, Joints, Pose)>)> {
    let raw = (
        -300.0..300.0_f64,
        -330.0..230.0_f64,
        -650.0..-200.0_f64,
        -45.0..45.0_f64,
        prop::array::uniform3(-5.0..5.0_f64),
        -0.5..0.5_f64,
    );
    (tilted_geometry(), prop::collection::vec(raw, 1..40)).prop_filter_map(
        "no pose inside the workspace",
        |(g, raw)| {
            let model = g.kinematics();
            let cases: Vec<_> = raw
                .into_iter()
                .filter_map(|(x, y, z, theta, d, dtheta)| {
                    let pose = Pose::from_degrees(x, y, z, theta);
                    if !model.in_workspace(&pose, &WorkspaceLimits::default()) {
                        return None;
                    }
                    let q = model.ikm(&pose).ok()?;
                    let guess = Pose::new(
                        pose.x + d[0],
                        pose.y + d[1],
                        pose.z + d[2],
                        pose.theta + dtheta.to_radians(),
                    );
                    Some((pose, q, guess))
                })
                .collect();
            (!cases.is_empty()).then_some((g, cases))
        },
    )
}

/// The central-difference step of parameter `p` of the extended vector.
fn parameter_step(p: usize, length: f64, angle: f64) -> f64 {
    match parameter_kind(p) {
        ParameterKind::Length => length,
        ParameterKind::Angle => angle,
    }
}

fn with_parameter(g: &Geometry, p: usize, t: f64) -> Kinematics {
    let mut k = g.to_extended_vector();
    k[p] += t;
    Geometry::from_extended_vector(&k).unwrap().kinematics()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    /// Cold and warm FKM of the IKM's joints land on the pose to 1e-9 mm on tilted geometries.
    ///
    /// The cold FKM follows the straight joint path from the home pose; on a geometry this far
    /// from the nominal (4 mm, 1 deg, tilts of 1 deg) that path can, rarely, pass too close to
    /// a singularity, and the FKM then reports `ContinuationFailed`, which is its contract. Such
    /// a case still checks the warm FKM; any other failure of the cold FKM fails the test.
    #[test]
    fn ikm_fkm_round_trip_with_tilt((g, pose, q) in tilted_case()) {
        let model = g.kinematics();
        match model.fkm_cold(&q) {
            Ok(cold) => {
                prop_assert!(pose_distance(&cold, &pose) < 1e-9, "cold {cold:?} vs {pose:?}");
                prop_assert!((cold.theta - pose.theta).abs() * g.h < 1e-9);
            }
            Err(ModelError::ContinuationFailed { .. }) => {}
            Err(e) => prop_assert!(false, "cold FKM: {e}"),
        }
        let guess = Pose::new(pose.x + 3.0, pose.y - 2.0, pose.z + 2.5, pose.theta + 0.01);
        let warm = model.fkm(&q, &guess).unwrap();
        prop_assert!(pose_distance(&warm, &pose) < 1e-9, "warm {warm:?} vs {pose:?}");
        prop_assert!((warm.theta - pose.theta).abs() * g.h < 1e-9);
        let residual = max_abs(&model.closure_errors_mm(&warm, &q));
        prop_assert!(residual < 1e-9, "closure error {residual:e} mm");
    }

    /// df/dx, df/dq and df/dK over the 33 parameters (tilts included) against central
    /// differences of the closure residuals, on tilted geometries.
    #[test]
    fn closure_jacobians_with_tilt_match_finite_differences((g, pose, q) in tilted_case()) {
        let model = g.kinematics();
        let dfdx = model.closure_jacobian_pose(&pose, &q);
        for k in 0..4 {
            let step = if k == 3 { 1e-6 } else { 1e-4 };
            let fd = central(|t| {
                let mut a = pose.to_array();
                a[k] += t;
                model.closure_residuals(&Pose::from_array(a), &q)
            }, step);
            let col: Vec<f64> = (0..4).map(|r| dfdx[(r, k)]).collect();
            let tolerance = 1e-7 * max_abs(&col) + closure_rounding_floor(step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "df/dx{k}: {col:?} vs {fd:?}");
        }
        let dfdq = model.closure_jacobian_joints(&pose, &q);
        for k in 0..4 {
            let fd = central(|t| {
                let mut qq = q;
                qq.0[k] += t;
                model.closure_residuals(&pose, &qq)
            }, 1e-6);
            for r in 0..4 {
                let expected = if r == k { dfdq[k] } else { 0.0 };
                let tolerance = 1e-7 * dfdq[k].abs() + closure_rounding_floor(1e-6);
                prop_assert!((fd[r] - expected).abs() <= tolerance, "df{r}/dq{k}");
            }
        }
        let dfdk = model.closure_jacobian_geometry_extended(&pose, &q);
        let paper = model.closure_jacobian_geometry(&pose, &q);
        let tilts = model.closure_jacobian_tilts(&pose, &q);
        for p in 0..EXTENDED_PARAMETER_COUNT {
            let step = parameter_step(p, 1e-2, 1e-6);
            let fd = central(|t| with_parameter(&g, p, t).closure_residuals(&pose, &q), step);
            let col: Vec<f64> = (0..4).map(|r| dfdk[(r, p)]).collect();
            let tolerance = 1e-7 * max_abs(&col) + closure_rounding_floor(step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "df/dK{p}: {col:?} vs {fd:?}");
            for r in 0..4 {
                let expected = if p < PARAMETER_COUNT {
                    paper[(r, p)]
                } else if r == p - PARAMETER_COUNT {
                    tilts[r]
                } else {
                    0.0
                };
                prop_assert_eq!(dfdk[(r, p)], expected, "df{}/dK{}", r, p);
            }
        }
    }

    /// dx/dq and dx/dK over the 33 parameters against Richardson-extrapolated central
    /// differences of the FKM converged to 1e-12 mm, on tilted geometries.
    #[test]
    fn kinematic_jacobian_and_extended_pose_sensitivity_with_tilt_match_finite_differences((g, pose, q) in tilted_case()) {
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
        let dxdk = model.pose_sensitivity_extended(&pose, &q).unwrap();
        let paper = model.pose_sensitivity(&pose, &q).unwrap();
        for p in 0..EXTENDED_PARAMETER_COUNT {
            let step = parameter_step(p, 1e-3, 2e-6);
            let fd = richardson(|t| tight_fkm(&with_parameter(&g, p, t), &q, &pose), step);
            let col: Vec<f64> = (0..4).map(|r| dxdk[(r, p)]).collect();
            let tolerance = 1e-6 * max_abs(&col) + 3.0 * tight_fkm_floor(0.5 * step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "dx/dK{p}: {col:?} vs {fd:?}");
            if p < PARAMETER_COUNT {
                for r in 0..4 {
                    prop_assert_eq!(dxdk[(r, p)], paper[(r, p)]);
                }
            }
        }
    }

    /// The fused IKM derivatives, tilts included, against central differences of the IKM, and
    /// against the closure quotients -(df_i/dz) / (df_i/dq_i) to 1e-12 relative.
    #[test]
    fn ikm_derivatives_with_tilt_match_finite_differences_and_closure_quotients((g, pose, q) in tilted_case()) {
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
        for p in 0..EXTENDED_PARAMETER_COUNT {
            let step = parameter_step(p, 1e-4, 1e-6);
            let fd = central(|t| ikm(&with_parameter(&g, p, t), &pose), step);
            let col: Vec<f64> = (0..4).map(|r| d.extended_geometry_row(r)[p]).collect();
            let tolerance = 1e-7 * max_abs(&col) + ikm_rounding_floor(step);
            prop_assert!(max_abs_diff(&col, &fd) <= tolerance, "dq/dK{p}: {col:?} vs {fd:?}");
        }
        let dfdq = model.closure_jacobian_joints(&pose, &q);
        let dfdx = model.closure_jacobian_pose(&pose, &q);
        let dfdk = model.closure_jacobian_geometry_extended(&pose, &q);
        for i in 0..4 {
            prop_assert!((d.df_dq[i] - dfdq[i]).abs() <= 1e-12 * dfdq[i].abs(), "df/dq{i}");
            let pose_row: Vec<f64> = (0..4).map(|k| -dfdx[(i, k)] / dfdq[i]).collect();
            prop_assert!(max_abs_diff(&d.dq_dpose[i], &pose_row) <= 1e-12 * max_abs(&pose_row), "dq{i}/dx");
            let row: Vec<f64> = (0..EXTENDED_PARAMETER_COUNT).map(|p| -dfdk[(i, p)] / dfdq[i]).collect();
            prop_assert!(max_abs_diff(&d.extended_geometry_row(i), &row) <= 1e-12 * max_abs(&row), "dq{i}/dK");
        }
    }

    /// The batch IKM and FKM against the scalar paths on tilted geometries: 1e-13 rad and 1e-12
    /// relative, as for the paper's model.
    #[test]
    fn batch_kernels_match_scalar_with_tilt((g, cases) in tilted_batch_case()) {
        let model = g.kinematics();
        let poses: Vec<Pose> = cases.iter().map(|c| c.0).collect();
        let mut out = vec![Joints::default(); poses.len()];
        model.ikm_batch(&poses, &mut out).unwrap();
        for (k, (_, q, _)) in cases.iter().enumerate() {
            prop_assert!(max_abs_diff(&out[k].0, &q.0) <= 1e-13, "{k}: {:?} vs {q:?}", out[k]);
        }
        let joints: Vec<Joints> = cases.iter().map(|c| c.1).collect();
        let guesses: Vec<Pose> = cases.iter().map(|c| c.2).collect();
        let mut found = vec![Pose::default(); joints.len()];
        let scalar: Vec<_> = joints.iter().zip(&guesses).map(|(q, guess)| model.fkm(q, guess)).collect();
        match (model.fkm_batch(&joints, &guesses, &mut found), scalar.iter().position(Result::is_err)) {
            (Ok(()), None) => for k in 0..joints.len() {
                let s = scalar[k].as_ref().unwrap();
                let err = relative_pose_error(&found[k], s, g.h);
                prop_assert!(err <= 1e-12, "{k}: {:?} vs {s:?} ({err:e})", found[k]);
            },
            (Err(ModelError::Batch { index, source }), Some(first)) => {
                prop_assert_eq!(index, first);
                prop_assert_eq!(Err(*source), scalar[first].clone());
            }
            (batch, first) => prop_assert!(false, "batch {batch:?}, first scalar failure {first:?}"),
        }
    }
}

/// A geometry of the paper's model is written exactly as before the extension: the files in
/// `tests/golden` were written by par4-model before it had tilts (commit 1b140d5).
#[test]
fn paper_geometries_write_the_toml_they_wrote_before_the_extension() {
    let nominal = Geometry::par4_nominal().to_toml_string("paper\nTable I");
    assert_eq!(nominal, include_str!("../golden/nominal.toml"));
    let mut g = Geometry::load(fixtures().join("table1_true.toml")).unwrap();
    g.chains[2].alpha += 1e-3;
    let text = g.to_toml_string("true");
    assert_eq!(text, include_str!("../golden/table1_true_alpha2.toml"));
    assert_eq!(Geometry::from_toml_str(&text).unwrap().tilts(), [0.0; 4]);
}

fn tilted_reference() -> Geometry {
    Geometry::load(fixtures().join("reference/tilt/tilted.toml")).unwrap()
}

/// `x, y, z, theta -> q0..q3` rows of a reference file without a geometry column.
fn tilt_rows(file: &str) -> Vec<[f64; 8]> {
    let text = std::fs::read_to_string(fixtures().join("reference/tilt").join(file)).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "x,y,z,theta,q0,q1,q2,q3");
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let values: Vec<f64> = l.split(',').map(|c| c.trim().parse().unwrap()).collect();
            values.try_into().unwrap()
        })
        .collect()
}

#[test]
fn tilted_reference_geometry_is_read_with_its_tilts() {
    let g = tilted_reference();
    let tilts = g.tilts().map(f64::to_degrees);
    for (t, want) in tilts.iter().zip([0.25, -0.18, 0.12, -0.3]) {
        assert!((t - want).abs() < 1e-12, "{tilts:?}");
    }
    assert!(g.is_tilted());
}

/// Half a unit of the last digit `tilted.toml` prints: 1e-6 mm, 1e-8 deg.
fn printed_half_unit(p: usize) -> f64 {
    match parameter_kind(p) {
        ParameterKind::Length => 0.5e-6,
        ParameterKind::Angle => 0.5e-8_f64.to_radians(),
    }
}

/// The geometry of `tilted.toml` moved, within the rounding of its printed digits, to fit the
/// reference joints of `ikm_cases.csv` by linear least squares on dq/dK (33 parameters): the
/// reference joints were computed from the unrounded geometry, whose rounding to the printed
/// digits moves the joints by up to 5e-7 deg. Returns the geometry, the largest change in
/// half-units of the printed digits, and the largest joint residual left (deg).
fn fitted_tilted_reference(cases: &[[f64; 8]]) -> (Geometry, f64, f64) {
    let printed = tilted_reference();
    let model = printed.kinematics();
    let n = 4 * cases.len();
    let mut a = nalgebra::DMatrix::<f64>::zeros(n, EXTENDED_PARAMETER_COUNT);
    let mut r = nalgebra::DVector::<f64>::zeros(n);
    for (k, v) in cases.iter().enumerate() {
        let d = model
            .ikm_derivatives(&Pose::from_degrees(v[0], v[1], v[2], v[3]))
            .unwrap();
        for i in 0..4 {
            let row = d.extended_geometry_row(i);
            for p in 0..EXTENDED_PARAMETER_COUNT {
                a[(4 * k + i, p)] = row[p] * printed_half_unit(p);
            }
            r[4 * k + i] = v[4 + i].to_radians() - d.joints.0[i];
        }
    }
    let change = a.clone().svd(true, true).solve(&r, 1e-14).unwrap();
    let mut k = printed.to_extended_vector();
    for p in 0..EXTENDED_PARAMETER_COUNT {
        k[p] += change[p] * printed_half_unit(p);
    }
    let fitted = Geometry::from_extended_vector(&k).unwrap();
    let model = fitted.kinematics();
    let mut residual = 0.0_f64;
    for v in cases {
        let q = model
            .ikm(&Pose::from_degrees(v[0], v[1], v[2], v[3]))
            .unwrap()
            .to_degrees();
        for i in 0..4 {
            residual = residual.max((q[i] - v[4 + i]).abs());
        }
    }
    (fitted, change.amax(), residual)
}

/// The reference IKM of the tilted robot. The poses are printed to 1e-10 (mm, deg), so their
/// rounding is negligible; the geometry file's is not: printed to 1e-6 mm and 1e-8 deg, it moves
/// the joints by up to 5e-7 deg, and 62 of the 400 joints differ from the reference by more than
/// 1e-7 deg. So each joint is allowed 1e-7 deg plus what that rounding can cause through dq/dK
/// (at most 2e-6 deg), and the agreement is shown sharper by fitting: a geometry within the
/// rounding of the printed one reproduces every joint to 2e-10 deg (the joints are printed to
/// 1e-10 deg).
#[test]
fn ikm_reproduces_every_tilted_reference_row() {
    let model = tilted_reference().kinematics();
    let cases = tilt_rows("ikm_cases.csv");
    assert_eq!(cases.len(), 100);
    let (mut worst, mut within) = (0.0_f64, 0);
    for v in &cases {
        let pose = Pose::from_degrees(v[0], v[1], v[2], v[3]);
        let q = model.ikm(&pose).unwrap().to_degrees();
        let d = model.ikm_derivatives(&pose).unwrap();
        for i in 0..4 {
            let err = (q[i] - v[4 + i]).abs();
            worst = worst.max(err);
            within += usize::from(err < 1e-7);
            let row = d.extended_geometry_row(i);
            let spread: f64 = (0..EXTENDED_PARAMETER_COUNT)
                .map(|p| row[p].abs() * printed_half_unit(p))
                .sum();
            let allowance = spread.to_degrees();
            assert!(
                allowance < 2e-6,
                "a loose tolerance would hide errors: {allowance:e}"
            );
            assert!(
                err < 1e-7 + allowance,
                "{v:?}: q{i} = {} vs {} (allowance {allowance:e})",
                q[i],
                v[4 + i]
            );
        }
    }
    let (_, change, residual) = fitted_tilted_reference(&cases);
    eprintln!(
        "tilted ikm: worst error {worst:e} deg, {within} of 400 joints within 1e-7 deg; a geometry \
         {change:.2} half-units of the printed digits away reproduces every joint to {residual:e} deg"
    );
    assert!(change <= 1.0, "{change}");
    assert!(residual < 2e-10, "{residual:e}");
    // The same rows through the batch kernels.
    let poses: Vec<Pose> = cases
        .iter()
        .map(|v| Pose::from_degrees(v[0], v[1], v[2], v[3]))
        .collect();
    let mut out = vec![Joints::default(); poses.len()];
    model.ikm_batch(&poses, &mut out).unwrap();
    for (pose, q) in poses.iter().zip(&out) {
        let scalar = model.ikm(pose).unwrap();
        assert!(max_abs_diff(&q.0, &scalar.0) < 1e-13, "{q:?} vs {scalar:?}");
    }
}

#[test]
fn cold_fkm_maps_the_tilted_reference_joints_back_to_their_poses() {
    // The assembly mode reached continuously from home, on the tilted robot: on the geometry
    // fitted within the printed digits (see above), the printed joints (1e-10 deg) land on the
    // printed poses to 2e-8 mm (8e-9 seen; the fit leaves 7e-11 deg in the joints, which the
    // near-singular rows amplify). (On the printed geometry itself the rounding of its digits moves
    // the poses by up to some 1e-5 mm, more near the singular rows, so it is only reported.)
    let cases = tilt_rows("ikm_cases.csv");
    let (fitted, _, _) = fitted_tilted_reference(&cases);
    let mut worst = [0.0_f64; 2];
    for (g, geometry) in [fitted, tilted_reference()].into_iter().enumerate() {
        let model = geometry.kinematics();
        for v in &cases {
            let pose = model
                .fkm_cold(&Joints::from_degrees([v[4], v[5], v[6], v[7]]))
                .unwrap();
            let printed = Pose::from_degrees(v[0], v[1], v[2], v[3]);
            let err =
                pose_distance(&pose, &printed).max(geometry.h * (pose.theta - printed.theta).abs());
            worst[g] = worst[g].max(err);
            if g == 0 {
                assert!(err < 2e-8, "{err:e}: {v:?} -> {pose:?}");
            }
        }
    }
    eprintln!(
        "tilted cold fkm worst error {:e} mm (fitted geometry), {:e} mm (printed)",
        worst[0], worst[1]
    );
}

#[test]
fn tilted_campaign_points_are_its_robot_to_the_noise() {
    // The simulated campaign of a robot with tilted axes: its points (robot frame, noise of
    // 0.015/sqrt(3) mm per coordinate) against the FKM of its joints under its true geometry,
    // and under the same geometry with the tilts removed.
    let truth = Geometry::load(fixtures().join("reference/tilt/campaign/true.toml")).unwrap();
    let tilts = truth.tilts();
    assert_eq!((tilts[0], tilts[1]), (tilts[2], tilts[3]), "no rigid part");
    let mut untilted = truth;
    for c in &mut untilted.chains {
        c.tilt = 0.0;
    }
    let text =
        std::fs::read_to_string(fixtures().join("reference/tilt/campaign/points.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "q0,q1,q2,q3,x,y,z");
    let (model, paper) = (truth.kinematics(), untilted.kinematics());
    let (mut sum_sq, mut sum_sq_paper, mut rows) = (0.0, 0.0, 0);
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let v: Vec<f64> = line.split(',').map(|c| c.parse().unwrap()).collect();
        let q = Joints::from_degrees([v[0], v[1], v[2], v[3]]);
        let point = Pose::new(v[4], v[5], v[6], 0.0);
        sum_sq += pose_distance(&model.fkm_cold(&q).unwrap(), &point).powi(2);
        sum_sq_paper += pose_distance(&paper.fkm_cold(&q).unwrap(), &point).powi(2);
        rows += 1;
    }
    assert_eq!(rows, 120);
    let rms = (sum_sq / rows as f64).sqrt();
    let rms_paper = (sum_sq_paper / rows as f64).sqrt();
    eprintln!("campaign rms distance to the FKM: {rms:e} mm with tilts, {rms_paper:e} mm without");
    // The noise alone gives sqrt(3) * 0.015 / sqrt(3) = 0.015 mm rms in 3-D.
    assert!(rms < 0.02, "{rms}");
    assert!(rms_paper > 10.0 * rms, "{rms_paper} vs {rms}");
}

/// The paper's model (section III, with par4's conventions), written here from its equations
/// independently of par4-model: the arm tip (eq. 8), the closure (eq. 3), the IKM (eq. 10-17)
/// and the closure derivatives.
mod paper {
    use par4_model::{Geometry, Pose};

    pub(super) struct Chain {
        p: [f64; 3],
        u: [f64; 3],
        v: [f64; 3],
        arm: f64,
        forearm: f64,
        q_offset: f64,
        far: bool,
    }

    pub(super) fn chains(g: &Geometry) -> Vec<Chain> {
        g.chains
            .iter()
            .enumerate()
            .map(|(i, c)| Chain {
                p: [c.xp, c.yp, c.zp],
                u: [c.alpha.cos(), c.alpha.sin(), 0.0],
                v: [-c.alpha.sin(), c.alpha.cos(), 0.0],
                arm: c.arm,
                forearm: c.forearm,
                q_offset: c.q_offset,
                far: i >= 2,
            })
            .collect()
    }

    fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    /// B'_i (eq. 9).
    pub(super) fn plate_point(c: &Chain, h: f64, x: &Pose) -> [f64; 3] {
        if c.far {
            [x.x - h * x.theta.sin(), x.y + h * x.theta.cos(), x.z]
        } else {
            [x.x, x.y, x.z]
        }
    }

    /// e = A_i - B'_i with A_i = P_i + l (cos phi u_i - sin phi z0) (eq. 8).
    pub(super) fn e(c: &Chain, h: f64, x: &Pose, q: f64) -> [f64; 3] {
        let phi = q + c.q_offset;
        let b = plate_point(c, h, x);
        std::array::from_fn(|k| {
            c.p[k] + c.arm * (phi.cos() * c.u[k] - phi.sin() * [0.0, 0.0, 1.0][k]) - b[k]
        })
    }

    /// f_i = |A_i - B'_i|^2 - L_i^2 (eq. 3).
    pub(super) fn residual(c: &Chain, h: f64, x: &Pose, q: f64) -> f64 {
        let e = e(c, h, x, q);
        dot(e, e) - c.forearm * c.forearm
    }

    /// The IKM (eq. 10-17): I sin phi + J cos phi + K = 0 with I = 2 l d_z, J = -2 l d . u_i,
    /// K = l^2 - L^2 + |d|^2, and eq. 17's root written as 2 atan((J + K) / (sqrt(Delta) - I)).
    pub(super) fn joint(c: &Chain, h: f64, x: &Pose) -> f64 {
        let b = plate_point(c, h, x);
        let d: [f64; 3] = std::array::from_fn(|k| b[k] - c.p[k]);
        let i = 2.0 * c.arm * d[2];
        let j = -2.0 * c.arm * dot(d, c.u);
        let k = c.arm * c.arm - c.forearm * c.forearm + dot(d, d);
        let root = (i * i + j * j - k * k).sqrt();
        2.0 * ((j + k) / (root - i)).atan() - c.q_offset
    }

    /// df_i/dx (X, Y, Z, theta).
    pub(super) fn d_pose(c: &Chain, h: f64, x: &Pose, q: f64) -> [f64; 4] {
        let e = e(c, h, x, q);
        let d_theta = if c.far {
            2.0 * h * (e[0] * x.theta.cos() + e[1] * x.theta.sin())
        } else {
            0.0
        };
        [-2.0 * e[0], -2.0 * e[1], -2.0 * e[2], d_theta]
    }

    /// df_i/dq_i = 2 e . dA/dphi, dA/dphi = -l (sin phi u_i + cos phi z0).
    pub(super) fn d_joint(c: &Chain, h: f64, x: &Pose, q: f64) -> f64 {
        let phi = q + c.q_offset;
        let e = e(c, h, x, q);
        -2.0 * c.arm * (phi.sin() * dot(e, c.u) + phi.cos() * e[2])
    }

    /// df_i/d(xp, yp, zp, alpha, q_offset, arm, forearm), df_i/dh, and the derivative with
    /// respect to a tilt of the motor axis about u_i at zero tilt, 2 l sin(phi) e . v_i.
    pub(super) fn d_parameters(c: &Chain, h: f64, x: &Pose, q: f64) -> ([f64; 7], f64, f64) {
        let phi = q + c.q_offset;
        let e = e(c, h, x, q);
        let d_h = if c.far {
            2.0 * (e[0] * x.theta.sin() - e[1] * x.theta.cos())
        } else {
            0.0
        };
        (
            [
                2.0 * e[0],
                2.0 * e[1],
                2.0 * e[2],
                2.0 * c.arm * phi.cos() * dot(e, c.v),
                d_joint(c, h, x, q),
                2.0 * (phi.cos() * dot(e, c.u) - phi.sin() * e[2]),
                -2.0 * c.forearm,
            ],
            d_h,
            2.0 * c.arm * phi.sin() * dot(e, c.v),
        )
    }
}

/// |a - b| <= 1e-12 max(|b|, scale): "identical to 1e-12".
fn close(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= 1e-12 * b.abs().max(scale)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    /// With every tilt zero the model is the paper's: par4-model with zero tilts (the paper's
    /// formulas) and with tilts of 1e-300 rad (the tilted formulas, at a tilt too small to move
    /// any double) against the paper's equations written out above, to 1e-12: joints, closure
    /// residuals and every closure derivative, the IKM derivatives, and dx/dK.
    #[test]
    fn zero_tilts_are_the_papers_model((g, pose, q) in crate::properties::reachable_case(), dq in prop::array::uniform4(-0.01..0.01_f64)) {
        let mut almost = g;
        for c in &mut almost.chains {
            c.tilt = 1e-300;
        }
        prop_assert!(!g.is_tilted() && almost.is_tilted());
        let chains = paper::chains(&g);
        let h = g.h;
        // Joints off the closure too, so that the residuals are not all zero.
        let off = Joints(std::array::from_fn(|i| q.0[i] + dq[i]));
        let untilted = g.kinematics();
        let dxdk_untilted = untilted.pose_sensitivity(&pose, &q).unwrap();
        for model in [untilted, almost.kinematics()] {
            let joints = model.ikm(&pose).unwrap();
            let d = model.ikm_derivatives(&pose).unwrap();
            let residuals = model.closure_residuals(&pose, &off);
            let dfdx = model.closure_jacobian_pose(&pose, &off);
            let dfdq = model.closure_jacobian_joints(&pose, &off);
            let dfdk = model.closure_jacobian_geometry_extended(&pose, &off);
            for (i, c) in chains.iter().enumerate() {
                prop_assert!(close(joints.0[i], paper::joint(c, h, &pose), 1.0), "q{i}");
                // The residual of the closed chain is a difference of terms of about 3e5 mm^2.
                prop_assert!(close(residuals[i], paper::residual(c, h, &pose, off.0[i]), 3e5), "f{i}");
                let row = paper::d_pose(c, h, &pose, off.0[i]);
                for k in 0..4 {
                    prop_assert!(close(dfdx[(i, k)], row[k], max_abs(&row)), "df{i}/dx{k}");
                }
                let d_joint = paper::d_joint(c, h, &pose, off.0[i]);
                prop_assert!(close(dfdq[i], d_joint, 0.0), "df{i}/dq");
                let (block, d_h, d_tilt) = paper::d_parameters(c, h, &pose, off.0[i]);
                let scale = max_abs(&block);
                for j in 0..PARAMETERS_PER_CHAIN {
                    prop_assert!(close(dfdk[(i, i * PARAMETERS_PER_CHAIN + j)], block[j], scale), "df{i}/dK{j}");
                }
                prop_assert!(close(dfdk[(i, PARAMETER_COUNT - 1)], d_h, scale), "df{i}/dh");
                prop_assert!(close(dfdk[(i, tilt_index(i))], d_tilt, scale), "df{i}/dtilt");
                // The IKM derivatives, from the paper's closure derivatives at the IKM's joints.
                let at = paper::d_parameters(c, h, &pose, q.0[i]);
                let df_dq = paper::d_joint(c, h, &pose, q.0[i]);
                prop_assert!(close(d.df_dq[i], df_dq, 0.0), "df{i}/dq at q");
                let pose_row = paper::d_pose(c, h, &pose, q.0[i]).map(|v| -v / df_dq);
                for k in 0..4 {
                    prop_assert!(close(d.dq_dpose[i][k], pose_row[k], max_abs(&pose_row)), "dq{i}/dx{k}");
                }
                let block = at.0.map(|v| -v / df_dq);
                for j in 0..PARAMETERS_PER_CHAIN {
                    prop_assert!(close(d.dq_dchain[i][j], block[j], max_abs(&block)), "dq{i}/dK{j}");
                }
                prop_assert!(close(d.dq_dh[i], -at.1 / df_dq, max_abs(&block)), "dq{i}/dh");
                prop_assert!(close(d.dq_dtilt[i], -at.2 / df_dq, max_abs(&block)), "dq{i}/dtilt");
            }
            // dx/dK = -(df/dx)^-1 df/dK from the paper's closure derivatives.
            let dfdx_q = nalgebra::Matrix4::from_fn(|r, k| paper::d_pose(&chains[r], h, &pose, q.0[r])[k]);
            let mut dfdk_q = nalgebra::SMatrix::<f64, 4, EXTENDED_PARAMETER_COUNT>::zeros();
            for (i, c) in chains.iter().enumerate() {
                let (block, d_h, d_tilt) = paper::d_parameters(c, h, &pose, q.0[i]);
                for j in 0..PARAMETERS_PER_CHAIN {
                    dfdk_q[(i, i * PARAMETERS_PER_CHAIN + j)] = block[j];
                }
                dfdk_q[(i, PARAMETER_COUNT - 1)] = d_h;
                dfdk_q[(i, tilt_index(i))] = d_tilt;
            }
            // Against -(df/dx)^-1 df/dK solved by LU with the theta column of df/dx divided by h
            // (which makes the columns comparable and the solve well conditioned). par4's 4 x 4
            // adjugate inverse works on df/dx unscaled, whose theta column is about h times the
            // others: it is accurate to about 1e-11 relative there (A inv - I measured 1.4e-11 on
            // a shrunk case), so this comparison is to 1e-10; the comparison with the untilted
            // code (same algorithm) is to 1e-12.
            let mut scaled = dfdx_q;
            for r in 0..4 {
                scaled[(r, 3)] /= h;
            }
            let lu = scaled.lu();
            let dxdk = model.pose_sensitivity_extended(&pose, &q).unwrap();
            for p in 0..EXTENDED_PARAMETER_COUNT {
                let col: Vec<f64> = (0..4).map(|r| dxdk[(r, p)]).collect();
                let mut expected = lu.solve(&-dfdk_q.column(p).into_owned()).unwrap();
                expected[3] /= h;
                let expected: Vec<f64> = expected.iter().copied().collect();
                prop_assert!(max_abs_diff(&col, &expected) <= 1e-10 * max_abs(&expected), "dx/dK{p}: {col:?} vs {expected:?}");
                if p < PARAMETER_COUNT {
                    let untilted: Vec<f64> = (0..4).map(|r| dxdk_untilted[(r, p)]).collect();
                    prop_assert!(max_abs_diff(&col, &untilted) <= 1e-12 * max_abs(&untilted), "dx/dK{p} untilted");
                }
            }
            // The FKM, warm and cold, of the untilted model.
            let warm = model.fkm(&q, &Pose::new(pose.x + 2.0, pose.y, pose.z - 1.0, pose.theta)).unwrap();
            let reference = untilted.fkm(&q, &Pose::new(pose.x + 2.0, pose.y, pose.z - 1.0, pose.theta)).unwrap();
            prop_assert!(relative_pose_error(&warm, &reference, h) <= 1e-12);
            let cold = model.fkm_cold(&q).unwrap();
            prop_assert!(relative_pose_error(&cold, &untilted.fkm_cold(&q).unwrap(), h) <= 1e-12);
        }
    }
}
