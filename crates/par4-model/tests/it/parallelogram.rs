//! Non-perfect forearm parallelograms (the extension beyond hypotheses i and iv): every closure
//! derivative against central differences, the IKM/FKM round trip, the sensitivities against
//! differences of the FKM, the paper's model when the parallelograms are perfect, the
//! first-order model against an exact closure of the eight rods, and the `[parallelogram]`
//! section of the geometry files.

use nalgebra::{DMatrix, DVector, Matrix3};
use par4_model::{
    DEFECTS_PER_CHAIN, EXTENDED_PARAMETER_COUNT, Geometry, Joints, ModelError,
    PARALLELOGRAM_PARAMETER_COUNT, PARALLELOGRAM_PARAMETER_NAMES, PLATE_STATE_COUNT,
    ParallelogramGeometry, ParameterKind, PlatePose, Pose, WorkspaceLimits,
    parallelogram_parameter_index, parallelogram_parameter_kind, parameter_kind,
};
use proptest::prelude::*;

use crate::properties::{max_abs, perturbed_geometry, richardson};

const DEFECTS: &str = include_str!("../../../../fixtures/parallelogram/defects.toml");

/// Parallelograms with defects up to `size` mm and `size` deg, spacings of 40-80 mm, plate
/// joints and reflector up to 100 mm from the plate points.
fn parallelograms(size: f64) -> impl Strategy<Value = ParallelogramGeometry> {
    (
        prop::collection::vec(-1.0..1.0_f64, PARALLELOGRAM_PARAMETER_COUNT),
        prop::array::uniform4(40.0..80.0_f64),
        prop::collection::vec(-100.0..100.0_f64, 15),
    )
        .prop_map(move |(u, spacing, levers)| {
            let mut p = ParallelogramGeometry::default();
            for (i, c) in p.chains.iter_mut().enumerate() {
                c.bar_spacing = spacing[i];
                c.plate_joint = [levers[3 * i], levers[3 * i + 1], 0.2 * levers[3 * i + 2]];
            }
            p.reflector = [levers[12], levers[13], levers[14]];
            let d: Vec<f64> = u
                .iter()
                .enumerate()
                .map(|(k, v)| match parallelogram_parameter_kind(k) {
                    ParameterKind::Length => size * v,
                    ParameterKind::Angle => (size * v).to_radians(),
                })
                .collect();
            p.with_defect_vector(&d).unwrap()
        })
}

/// A perturbed, tilted geometry with defective parallelograms (defects up to 1 mm and 1 deg,
/// twenty times their typical size), a pose of its workspace, its joints under the perfect
/// model (near, not on, the closure) and a plate rotation up to 0.01 rad: a point where every
/// term of every derivative is active.
fn case() -> impl Strategy<Value = (Geometry, PlatePose, Joints)> {
    case_with_defects(1.0)
}

/// [`case`] with defects up to `size` mm and deg.
fn case_with_defects(size: f64) -> impl Strategy<Value = (Geometry, PlatePose, Joints)> {
    (
        perturbed_geometry(),
        prop::array::uniform4(-1.0..1.0_f64),
        parallelograms(size),
        (
            -300.0..300.0_f64,
            -330.0..230.0_f64,
            -650.0..-200.0_f64,
            -45.0..45.0_f64,
        ),
        prop::array::uniform3(-0.01..0.01_f64),
    )
        .prop_filter_map(
            "pose outside the workspace",
            |(g, tilts, p, (x, y, z, t), w)| {
                let mut g = g;
                for (c, b) in g.chains.iter_mut().zip(tilts) {
                    c.tilt = b.to_radians();
                }
                let g = g.with_parallelogram(Some(p)).unwrap();
                let pose = Pose::from_degrees(x, y, z, t);
                let model = g.kinematics();
                if !model.in_workspace(&pose, &WorkspaceLimits::default()) {
                    return None;
                }
                let q = model.ikm(&pose).ok()?;
                Some((g, PlatePose { pose, rotation: w }, q))
            },
        )
}

/// Asserts `analytic` = `numeric` entry by entry within `relative` of the larger plus `floor`.
fn assert_derivative(
    analytic: &[f64],
    numeric: &[f64],
    relative: f64,
    floor: f64,
    what: &str,
) -> Result<(), TestCaseError> {
    for (k, (a, n)) in analytic.iter().zip(numeric).enumerate() {
        let tolerance = relative * a.abs().max(n.abs()) + floor;
        prop_assert!(
            (a - n).abs() <= tolerance,
            "{} entry {}: analytic {} vs differences {} (tolerance {})",
            what,
            k,
            a,
            n,
            tolerance
        );
    }
    Ok(())
}

/// The rounding floor of a central difference of the seven residuals (terms up to 3e5 mm^2 in
/// the centre equations, up to 1e4 mm^2 rad in the orientation ones), per row.
fn floors(step: f64) -> [f64; PLATE_STATE_COUNT] {
    std::array::from_fn(|r| {
        let scale = if r < 4 { 3e5 } else { 1e4 };
        8.0 * f64::EPSILON * scale / step
    })
}

fn check_column(
    analytic: impl Fn(usize) -> f64,
    numeric: &[f64],
    step: f64,
    what: &str,
) -> Result<(), TestCaseError> {
    let floor = floors(step);
    for r in 0..PLATE_STATE_COUNT {
        assert_derivative(
            &[analytic(r)],
            &[numeric[r]],
            1e-7,
            floor[r],
            &format!("{what} row {r}"),
        )?;
    }
    Ok(())
}

fn geometry_step(index: usize) -> f64 {
    match parameter_kind(index) {
        ParameterKind::Length => 1e-3,
        ParameterKind::Angle => 1e-5,
    }
}

fn defect_step(index: usize) -> f64 {
    match parallelogram_parameter_kind(index) {
        ParameterKind::Length => 1e-3,
        ParameterKind::Angle => 1e-5,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    #[test]
    fn closure_jacobian_state_matches_differences((g, plate, q) in case()) {
        let model = g.parallelogram_kinematics();
        let analytic = model.closure_jacobian_state(&plate, &q);
        for var in 0..PLATE_STATE_COUNT {
            let step = match var { 0..=2 => 1e-3, 3 => 1e-5, _ => 1e-6 };
            let numeric = richardson(|d| {
                let mut s = plate.to_array();
                s[var] += d;
                model.closure_residuals(&PlatePose::from_array(s), &q)
            }, step);
            check_column(|r| analytic[(r, var)], &numeric, step, &format!("df/ds column {var}"))?;
        }
    }

    #[test]
    fn closure_jacobian_joints_matches_differences((g, plate, q) in case()) {
        let model = g.parallelogram_kinematics();
        let analytic = model.closure_jacobian_joints(&plate, &q);
        for j in 0..4 {
            let numeric = richardson(|d| {
                let mut qq = q;
                qq.0[j] += d;
                model.closure_residuals(&plate, &qq)
            }, 1e-5);
            check_column(|r| analytic[(r, j)], &numeric, 1e-5, &format!("df/dq column {j}"))?;
        }
    }

    #[test]
    fn closure_jacobian_geometry_matches_differences((g, plate, q) in case()) {
        let model = g.parallelogram_kinematics();
        let analytic = model.closure_jacobian_geometry(&plate, &q);
        let k = g.to_extended_vector();
        for index in 0..EXTENDED_PARAMETER_COUNT {
            let step = geometry_step(index);
            let numeric = richardson(|d| {
                let mut kk = k;
                kk[index] += d;
                let moved = Geometry::from_extended_vector(&kk).unwrap()
                    .with_parallelogram(g.parallelogram).unwrap();
                moved.parallelogram_kinematics().closure_residuals(&plate, &q)
            }, step);
            check_column(|r| analytic[(r, index)], &numeric, step, &format!("df/dK column {index}"))?;
        }
    }

    #[test]
    fn closure_jacobian_defects_matches_differences((g, plate, q) in case()) {
        let model = g.parallelogram_kinematics();
        let analytic = model.closure_jacobian_defects(&plate, &q);
        let p = g.parallelogram.unwrap();
        let d0 = p.defect_vector();
        for index in 0..PARALLELOGRAM_PARAMETER_COUNT {
            let step = defect_step(index);
            let numeric = richardson(|d| {
                let mut dd = d0;
                dd[index] += d;
                let moved = g.with_parallelogram(Some(p.with_defect_vector(&dd).unwrap())).unwrap();
                moved.parallelogram_kinematics().closure_residuals(&plate, &q)
            }, step);
            check_column(|r| analytic[(r, index)], &numeric, step, &format!("df/dp column {index}"))?;
        }
    }

    /// The reflector's derivative with respect to the plate state, [I 0 -[r]x], against central
    /// differences of `reflector_point`.
    #[test]
    fn reflector_jacobian_matches_differences((g, plate, _q) in case()) {
        let model = g.parallelogram_kinematics();
        let analytic = model.reflector_jacobian_state();
        for var in 0..PLATE_STATE_COUNT {
            let step = if var < 4 { 1e-3 } else { 1e-6 };
            let numeric = richardson(|d| {
                let mut s = plate.to_array();
                s[var] += d;
                model.reflector_point(&PlatePose::from_array(s))
            }, step);
            let column: Vec<f64> = (0..3).map(|r| analytic[(r, var)]).collect();
            // Coordinates of about 1e3 mm, known to a few ulp.
            assert_derivative(&column, &numeric, 1e-9, 8.0 * f64::EPSILON * 1e3 / step, &format!("dR/ds column {var}"))?;
        }
    }

    #[test]
    fn ikm_fkm_round_trip((g, plate, _q) in case_with_defects(0.2)) {
        let model = g.parallelogram_kinematics();
        let (q, omega) = model.ikm(&plate.pose).unwrap();
        let residual = model.closure_residuals(&PlatePose { pose: plate.pose, rotation: omega }, &q);
        prop_assert!(max_abs(&residual[..4]) < 1e-7, "{:?}", residual);
        // The cold FKM starts from the paper's cold FKM: where that continuation fails (rarely,
        // on tilted geometries), there is nothing of this model to test.
        prop_assume!(g.kinematics().fkm_cold(&q).is_ok());
        let guess = Pose::new(plate.pose.x + 2.0, plate.pose.y - 3.0, plate.pose.z + 1.0, plate.pose.theta);
        for (label, back) in [("warm", model.fkm(&q, &guess).unwrap()), ("cold", model.fkm_cold(&q).unwrap())] {
            let d = back.to_array();
            let s = [plate.pose.x, plate.pose.y, plate.pose.z, plate.pose.theta, omega[0], omega[1], omega[2]];
            let position = ((d[0] - s[0]).powi(2) + (d[1] - s[1]).powi(2) + (d[2] - s[2]).powi(2)).sqrt();
            prop_assert!(position < 1e-9, "{} position {}", label, position);
            prop_assert!(g.h * (d[3] - s[3]).abs() < 1e-9, "{} theta {}", label, d[3] - s[3]);
            let rotation = (4..7).map(|k| (d[k] - s[k]).abs()).fold(0.0, f64::max);
            prop_assert!(350.0 * rotation < 1e-9, "{} omega {}", label, rotation);
        }
    }

    /// d(pose, omega)/dp and d(pose, omega)/dK against central differences of the FKM: the
    /// implicit function theorem applied to the seven equations.
    #[test]
    fn state_sensitivities_match_differences_of_the_fkm((g, plate, _q) in case_with_defects(0.2)) {
        let model = g.parallelogram_kinematics();
        let (q, _) = model.ikm(&plate.pose).unwrap();
        let solved = model.fkm(&q, &plate.pose).unwrap();
        let p = g.parallelogram.unwrap();
        let fkm_of = |moved: &Geometry| moved.parallelogram_kinematics().fkm(&q, &solved.pose).unwrap().to_array();
        // The FKM stops within 1e-10 mm: the floor of its differences.
        let noise = |step: f64| 4e-10 / step;
        let analytic = model.state_sensitivity_defects(&solved, &q).unwrap();
        for index in 0..PARALLELOGRAM_PARAMETER_COUNT {
            let step = 10.0 * defect_step(index);
            let numeric = richardson(|d| {
                let mut dd = p.defect_vector();
                dd[index] += d;
                fkm_of(&g.with_parallelogram(Some(p.with_defect_vector(&dd).unwrap())).unwrap())
            }, step);
            let column: Vec<f64> = (0..PLATE_STATE_COUNT).map(|r| analytic[(r, index)]).collect();
            assert_derivative(&column, &numeric, 1e-5, noise(step), &format!("ds/dp column {index}"))?;
        }
        let analytic = model.state_sensitivity_geometry(&solved, &q).unwrap();
        let k = g.to_extended_vector();
        for index in 0..EXTENDED_PARAMETER_COUNT {
            let step = 10.0 * geometry_step(index);
            let numeric = richardson(|d| {
                let mut kk = k;
                kk[index] += d;
                fkm_of(&Geometry::from_extended_vector(&kk).unwrap().with_parallelogram(g.parallelogram).unwrap())
            }, step);
            let column: Vec<f64> = (0..PLATE_STATE_COUNT).map(|r| analytic[(r, index)]).collect();
            assert_derivative(&column, &numeric, 1e-5, noise(step), &format!("ds/dK column {index}"))?;
        }
        let analytic = model.state_sensitivity_joints(&solved, &q).unwrap();
        for j in 0..4 {
            let numeric = richardson(|d| {
                let mut qq = q;
                qq.0[j] += d;
                model.fkm(&qq, &solved.pose).unwrap().to_array()
            }, 1e-4);
            let column: Vec<f64> = (0..PLATE_STATE_COUNT).map(|r| analytic[(r, j)]).collect();
            assert_derivative(&column, &numeric, 1e-5, noise(1e-4), &format!("ds/dq column {j}"))?;
        }
    }

    /// Perfect parallelograms (a `[parallelogram]` section with every defect zero, lever arms
    /// and all) give the paper's model: omega = 0 and the paper's pose and joints to 1e-12.
    #[test]
    fn perfect_parallelograms_are_the_papers_model((g, plate, _q) in case()) {
        let mut p = g.parallelogram.unwrap();
        p = p.with_defect_vector(&[0.0; PARALLELOGRAM_PARAMETER_COUNT]).unwrap();
        prop_assert!(p.is_perfect());
        let g = g.with_parallelogram(Some(p)).unwrap();
        let model = g.parallelogram_kinematics();
        let paper = g.kinematics();
        let pose = plate.pose;
        let q = paper.ikm(&pose).unwrap();
        let (qq, omega) = model.ikm(&pose).unwrap();
        prop_assert!(max_abs(&omega) <= 1e-15, "{:?}", omega);
        for i in 0..4 {
            prop_assert!((qq.0[i] - q.0[i]).abs() <= 1e-12, "{:?} vs {:?}", qq, q);
        }
        let paper_cold = paper.fkm_cold(&q);
        prop_assume!(paper_cold.is_ok());
        let paper_cold = paper_cold.unwrap();
        let cold = model.fkm_cold(&q).unwrap();
        prop_assert!(max_abs(&cold.rotation) <= 1e-15, "{:?}", cold.rotation);
        for (a, b) in cold.pose.to_array().iter().zip(paper_cold.to_array()) {
            prop_assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{:?} vs {:?}", cold.pose, paper_cold);
        }
        // The sensitivities to the paper's parameters are the paper's.
        let ours = model.state_sensitivity_geometry(&cold, &q).unwrap();
        let theirs = paper.pose_sensitivity_extended(&paper_cold, &q).unwrap();
        for r in 0..4 {
            for c in 0..EXTENDED_PARAMETER_COUNT {
                let (a, b) = (ours[(r, c)], theirs[(r, c)]);
                prop_assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "dx/dK ({}, {}): {} vs {}", r, c, a, b);
            }
        }
    }
}

/// The batch FKM and IKM give the scalar results, element for element, and name the element
/// that fails.
#[test]
fn batch_kinematics_are_the_scalar_ones() {
    let g = Geometry::from_toml_str(DEFECTS).unwrap();
    let model = g.parallelogram_kinematics();
    let paper = g.kinematics();
    let mut poses = Vec::new();
    for x in [-200.0, -50.0, 100.0, 250.0] {
        for y in [-300.0, -150.0, 0.0, 150.0] {
            for (z, theta) in [
                (-350.0, -30.0),
                (-450.0, 10.0),
                (-550.0, 40.0),
                (-500.0, -5.0),
            ] {
                let pose = Pose::from_degrees(x, y, z, theta);
                if paper.in_workspace(&pose, &WorkspaceLimits::default()) {
                    poses.push(pose);
                }
            }
        }
    }
    // More than one chunk of the batch FKM.
    while poses.len() < 150 {
        let p = poses[poses.len() % 20];
        poses.push(Pose::new(p.x + 0.5, p.y - 0.25, p.z, p.theta));
    }
    let mut joints = vec![Joints::default(); poses.len()];
    let mut rotations = vec![[0.0; 3]; poses.len()];
    model
        .ikm_batch(&poses, &mut joints, &mut rotations)
        .unwrap();
    for (k, pose) in poses.iter().enumerate() {
        let (q, omega) = model.ikm(pose).unwrap();
        for i in 0..4 {
            assert!(
                (q.0[i] - joints[k].0[i]).abs() <= 1e-13,
                "{k}: {q:?} vs {:?}",
                joints[k]
            );
        }
        assert!(
            max_abs(&[
                omega[0] - rotations[k][0],
                omega[1] - rotations[k][1],
                omega[2] - rotations[k][2]
            ]) <= 1e-15
        );
    }
    let mut out = vec![PlatePose::default(); poses.len()];
    model.fkm_batch(&joints, &poses, &mut out).unwrap();
    for (k, pose) in poses.iter().enumerate() {
        let scalar = model.fkm(&joints[k], pose).unwrap();
        let (a, b) = (scalar.to_array(), out[k].to_array());
        for c in 0..PLATE_STATE_COUNT {
            assert!(
                (a[c] - b[c]).abs() <= 1e-12 * a[c].abs().max(1.0),
                "{k}: {a:?} vs {b:?}"
            );
        }
    }
    // An unreachable reading in the second chunk is named by its index.
    let mut bad = joints.clone();
    bad[70] = Joints([3.0, -3.0, 3.0, -3.0]);
    match model.fkm_batch(&bad, &poses, &mut out).unwrap_err() {
        ModelError::Batch { index, .. } => assert_eq!(index, 70),
        other => panic!("{other:?}"),
    }
    let mut far = poses.clone();
    far[3] = Pose::new(0.0, -50.0, -2000.0, 0.0);
    match model
        .ikm_batch(&far, &mut joints, &mut rotations)
        .unwrap_err()
    {
        ModelError::Batch { index, .. } => assert_eq!(index, 3),
        other => panic!("{other:?}"),
    }
}

/// Without a `[parallelogram]` section the model is the paper's, bit for bit.
#[test]
fn no_parallelogram_section_is_the_papers_model_exactly() {
    let mut g = Geometry::par4_nominal();
    g.chains[1].arm += 1.5;
    g.chains[2].tilt = 0.2_f64.to_radians();
    let model = g.parallelogram_kinematics();
    let paper = g.kinematics();
    for pose in [
        Pose::from_degrees(40.0, -70.0, -420.0, 12.0),
        Pose::from_degrees(-150.0, 100.0, -500.0, -30.0),
    ] {
        let q = paper.ikm(&pose).unwrap();
        assert_eq!(model.ikm(&pose).unwrap(), (q, [0.0; 3]));
        let cold = model.fkm_cold(&q).unwrap();
        assert_eq!(cold.pose, paper.fkm_cold(&q).unwrap());
        assert_eq!(cold.rotation, [0.0; 3]);
        assert_eq!(model.reflector_point(&cold), pose_position(&cold.pose));
    }
}

fn pose_position(p: &Pose) -> [f64; 3] {
    p.position()
}

// ---------------------------------------------------------------------------------------------
// The exact closure: eight rods, the plate turned by a finite rotation, solved by Gauss-Newton
// in the least squares of the rod-length errors, written from the geometry of the rods alone.

type V3 = [f64; 3];

fn unit(a: V3) -> V3 {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

fn rotation(w: V3) -> Matrix3<f64> {
    let angle = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let k = Matrix3::new(0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0);
    if angle == 0.0 {
        return Matrix3::identity();
    }
    Matrix3::identity()
        + k * (angle.sin() / angle)
        + k * k * ((1.0 - angle.cos()) / (angle * angle))
}

/// The eight rod-length errors (mm) at the state (X, Y, Z, theta, rotation vector).
fn rod_errors(g: &Geometry, q: &Joints, s: &[f64]) -> [f64; 8] {
    let p = g.parallelogram.unwrap();
    let r = rotation([s[4], s[5], s[6]]);
    let b0 = nalgebra::Vector3::new(s[0], s[1], s[2]);
    let mut out = [0.0; 8];
    for (i, (c, par)) in g.chains.iter().zip(&p.chains).enumerate() {
        let (sa, ca) = c.alpha.sin_cos();
        let (sb, cb) = c.tilt.sin_cos();
        let u = [ca, sa, 0.0];
        let v = [-sa, ca, 0.0];
        let w = [sb * sa, -sb * ca, cb];
        let (sp, cp) = (q.0[i] + c.q_offset).sin_cos();
        let radial = [
            cp * u[0] - sp * w[0],
            cp * u[1] - sp * w[1],
            cp * u[2] - sp * w[2],
        ];
        let tangential = [
            -(sp * u[0] + cp * w[0]),
            -(sp * u[1] + cp * w[1]),
            -(sp * u[2] + cp * w[2]),
        ];
        let tip = [
            c.xp + c.arm * radial[0],
            c.yp + c.arm * radial[1],
            c.zp + c.arm * radial[2],
        ];
        let a = unit(std::array::from_fn(|k| {
            v[k] + par.arm_bar_radial * radial[k] + par.arm_bar_tangential * tangential[k]
        }));
        let b = unit(std::array::from_fn(|k| {
            v[k] + par.plate_bar_radial * u[k] + par.plate_bar_vertical * [0.0, 0.0, 1.0][k]
        }));
        let bar = if i >= 2 {
            [-g.h * s[3].sin(), g.h * s[3].cos(), 0.0]
        } else {
            [0.0; 3]
        };
        for (side, sign) in [(0, 1.0), (1, -1.0)] {
            let arm_end: V3 = std::array::from_fn(|k| {
                tip[k] + par.plate_joint[k] + sign * 0.5 * par.bar_spacing * a[k]
            });
            let on_plate = nalgebra::Vector3::from(std::array::from_fn(|k| {
                bar[k]
                    + par.plate_joint[k]
                    + sign * 0.5 * (par.bar_spacing + par.spacing_difference) * b[k]
            }));
            let plate_end = b0 + r * on_plate;
            let d: V3 = std::array::from_fn(|k| arm_end[k] - plate_end[k]);
            let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            out[2 * i + side] = length - (c.forearm + sign * 0.5 * par.rod_difference);
        }
    }
    out
}

/// Gauss-Newton on the eight rod errors from `start`, with a central-difference Jacobian.
fn exact_closure(g: &Geometry, q: &Joints, start: [f64; 7]) -> [f64; 7] {
    let mut s = DVector::from_row_slice(&start);
    for _ in 0..30 {
        let f = DVector::from_row_slice(&rod_errors(g, q, s.as_slice()));
        let mut jac = DMatrix::zeros(8, 7);
        for k in 0..7 {
            let step = if k < 3 { 1e-5 } else { 1e-8 };
            let (mut plus, mut minus) = (s.clone(), s.clone());
            plus[k] += step;
            minus[k] -= step;
            let column = (DVector::from_row_slice(&rod_errors(g, q, plus.as_slice()))
                - DVector::from_row_slice(&rod_errors(g, q, minus.as_slice())))
                / (2.0 * step);
            jac.set_column(k, &column);
        }
        let step = (jac.transpose() * &jac)
            .lu()
            .solve(&(jac.transpose() * &f))
            .unwrap();
        s -= &step;
        if step.norm() < 1e-13 {
            break;
        }
    }
    std::array::from_fn(|k| s[k])
}

/// The reflector point of an exact state.
fn exact_reflector(g: &Geometry, s: &[f64; 7]) -> V3 {
    let r = nalgebra::Vector3::from(g.parallelogram.unwrap().reflector);
    let p = nalgebra::Vector3::new(s[0], s[1], s[2]) + rotation([s[4], s[5], s[6]]) * r;
    [p[0], p[1], p[2]]
}

fn distance(a: V3, b: V3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The first-order model against the exact closure, on the fixture's robot with its defects
/// scaled by 1, 1/2 and 1/4: the reflector's displacement by the defects is first order, the
/// model's error second order (it falls by about four when the defects halve), and small.
#[test]
fn first_order_model_matches_the_exact_closure_to_second_order() {
    let base = Geometry::from_toml_str(DEFECTS).unwrap();
    let p = base.parallelogram.unwrap();
    let paper = base.kinematics();
    let mut poses = Vec::new();
    for x in [-200.0, 0.0, 150.0] {
        for y in [-250.0, -50.0, 150.0] {
            for (z, theta) in [(-350.0, -30.0), (-450.0, 10.0), (-550.0, 40.0)] {
                let pose = Pose::from_degrees(x, y, z, theta);
                if paper.in_workspace(&pose, &WorkspaceLimits::default()) {
                    poses.push(pose);
                }
            }
        }
    }
    assert!(poses.len() >= 8, "{} poses", poses.len());
    let mut previous: Option<f64> = None;
    for scale_factor in [4.0, 2.0, 1.0, 0.5, 0.25] {
        let scaled = p
            .with_defect_vector(&p.defect_vector().map(|d| d * scale_factor))
            .unwrap();
        let g = base.with_parallelogram(Some(scaled)).unwrap();
        let model = g.parallelogram_kinematics();
        let (mut effect, mut error, mut rotation_error, mut rotation) =
            (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
        for pose in &poses {
            let q = g.kinematics().ikm(pose).unwrap();
            let perfect = g.kinematics().fkm(&q, pose).unwrap();
            let first = model.fkm(&q, pose).unwrap();
            let exact = exact_closure(&g, &q, first.to_array());
            let reflector_perfect: V3 = std::array::from_fn(|k| {
                perfect.position()[k] + g.parallelogram.unwrap().reflector[k]
            });
            let first_point = model.reflector_point(&first);
            let exact_point = exact_reflector(&g, &exact);
            effect = effect.max(distance(exact_point, reflector_perfect));
            error = error.max(distance(exact_point, first_point));
            rotation = rotation.max(max_abs(&exact[4..]));
            rotation_error = rotation_error.max(
                (0..3)
                    .map(|k| (exact[4 + k] - first.rotation[k]).abs())
                    .fold(0.0, f64::max),
            );
        }
        eprintln!(
            "defects x{scale_factor}: exact plate rotation up to {:.3e} rad, reflector moved up to {:.4e} mm; \
             first-order model off by up to {:.3e} mm, {:.3e} rad",
            rotation, effect, error, rotation_error
        );
        assert!(
            error < 0.02 * effect,
            "error {error} against effect {effect}"
        );
        if let Some(before) = previous {
            let ratio = before / error;
            eprintln!("  error ratio to the previous scale: {ratio:.2}");
            assert!((3.0..5.0).contains(&ratio), "second order: ratio {ratio}");
        }
        previous = Some(error);
    }
}

// ---------------------------------------------------------------------------------------------
// The `[parallelogram]` section of the geometry files.

#[test]
fn defect_vector_names_and_kinds() {
    assert_eq!(PARALLELOGRAM_PARAMETER_NAMES.len(), 24);
    assert_eq!(parallelogram_parameter_index("rod_difference0"), Some(0));
    assert_eq!(
        parallelogram_parameter_index("plate_bar_vertical3"),
        Some(23)
    );
    assert_eq!(
        parallelogram_parameter_index("arm_bar_radial2"),
        Some(2 * DEFECTS_PER_CHAIN + 2)
    );
    assert_eq!(parallelogram_parameter_index("tilt0"), None);
    assert_eq!(parallelogram_parameter_kind(1), ParameterKind::Length);
    assert_eq!(parallelogram_parameter_kind(9), ParameterKind::Angle);
    let p = Geometry::from_toml_str(DEFECTS)
        .unwrap()
        .parallelogram
        .unwrap();
    let d = p.defect_vector();
    assert_eq!(d[0], 0.05);
    assert!((d[3].to_degrees() + 0.04).abs() < 1e-15);
    assert_eq!(p.with_defect_vector(&d).unwrap(), p);
    assert_eq!(
        p.with_defect_vector(&d[..23]).unwrap_err(),
        ModelError::VectorLength {
            expected: 24,
            found: 23
        }
    );
    let mut bad = d;
    bad[14] = f64::NAN;
    let e = p.with_defect_vector(&bad).unwrap_err().to_string();
    assert!(e.contains("arm_bar_radial2"), "{e}");
}

#[test]
fn parallelogram_section_round_trips_and_is_absent_from_the_papers_files() {
    let g = Geometry::from_toml_str(DEFECTS).unwrap();
    let text = g.to_toml_string("with parallelograms");
    assert!(
        text.contains("[parallelogram]") && text.matches("[[parallelogram.chain]]").count() == 4
    );
    let back = Geometry::from_toml_str(&text).unwrap();
    let (a, b) = (g.parallelogram.unwrap(), back.parallelogram.unwrap());
    for (x, y) in a.defect_vector().iter().zip(b.defect_vector()) {
        assert!((x - y).abs() <= 1e-15 * x.abs(), "{x} vs {y}");
    }
    assert_eq!(a.reflector, b.reflector);
    for (x, y) in a.chains.iter().zip(&b.chains) {
        assert_eq!(
            (x.bar_spacing, x.plate_joint),
            (y.bar_spacing, y.plate_joint)
        );
    }
    assert_eq!(back.to_vector(), g.to_vector());
    // Without the section: the paper's file, as before the extension.
    let paper = g.with_parallelogram(None).unwrap();
    let paper_text = paper.to_toml_string("paper");
    assert!(!paper_text.contains("parallelogram"));
    assert_eq!(paper_text, Geometry::par4_nominal().to_toml_string("paper"));
}

#[test]
fn parallelogram_section_refuses_what_it_cannot_use() {
    let replace = |from: &str, to: &str| DEFECTS.replacen(from, to, 1);
    for (text, needle) in [
        (
            replace("rod_difference = 0.05", "rod_difference = nan"),
            "rod_difference0",
        ),
        (
            replace("arm_bar_tangential = 0.01", "arm_bar_tangential = inf"),
            "arm_bar_tangential1",
        ),
        (
            replace("bar_spacing = 60.0", "bar_spacing = 0.0"),
            "bar_spacing0",
        ),
        (
            replace("bar_spacing = 60.0", "bar_spacing = -60.0"),
            "bar_spacing0",
        ),
        (
            replace(
                "plate_joint = [-40.0, 0.0, 0.0]",
                "plate_joint = [-40.0, nan, 0.0]",
            ),
            "plate_joint0",
        ),
        (
            replace(
                "reflector = [0.0, 50.0, 30.0]",
                "reflector = [0.0, inf, 30.0]",
            ),
            "reflector",
        ),
        (
            replace("reflector = [0.0, 50.0, 30.0]", "reflector = [0.0, 30.0]"),
            "reflector",
        ),
        (
            replace("rod_difference = 0.05", "rod_diference = 0.05"),
            "rod_diference",
        ),
        (
            replace(
                "reflector = [0.0, 50.0, 30.0]",
                "reflektor = [0.0, 50.0, 30.0]",
            ),
            "reflektor",
        ),
        (replace("bar_spacing = 60.0\n", ""), "bar_spacing"),
        (
            replace(
                "spacing_difference = -0.03",
                "spacing_difference = \"-0.03\"",
            ),
            "spacing_difference",
        ),
    ] {
        let e = Geometry::from_toml_str(&text).unwrap_err().to_string();
        assert!(e.contains(needle), "{needle}: {e}");
    }
    let three = DEFECTS
        .rsplit_once("[[parallelogram.chain]]")
        .unwrap()
        .0
        .to_owned();
    assert_eq!(
        Geometry::from_toml_str(&three).unwrap_err(),
        ModelError::ParallelogramChainCount { found: 3 }
    );
    // Every defect but the spacing is optional (absent: zero).
    let spare = "\n[parallelogram]\n".to_owned()
        + &"\n[[parallelogram.chain]]\nbar_spacing = 50.0\n".repeat(4);
    let g =
        Geometry::from_toml_str(&(Geometry::par4_nominal().to_toml_string("") + &spare)).unwrap();
    let p = g.parallelogram.unwrap();
    assert!(p.is_perfect());
    assert_eq!(p.reflector, [0.0; 3]);
    assert_eq!(p.chains[3].bar_spacing, 50.0);
}
