//! Position-based identification: the measured points themselves, in the tracker frame, with
//! the six frame parameters of eq. 23 (phi, gamma, psi, O) identified together with K.

use faer::{Mat, MatMut};
use nalgebra::{Matrix3, Vector3};
use par4_model::{Geometry, Joints, PARAMETER_COUNT, ParameterKind};

use crate::distances::{cold_poses, distance, measured_distances};
use crate::identifiability::{ColumnInfo, analyse_identifiability, analyse_solution};
use crate::identify::{Identification, IdentifyOptions, ResidualStats, validate_inputs};
use crate::solver::{EvaluationFailed, LeastSquaresProblem, LmOptions, levenberg_marquardt};
use crate::tracking::ModeTracker;
use crate::{IdentifyError, ParameterSelection, RigidTransform, register_points};

/// Names of the six frame unknowns, after the selected geometric parameters.
pub const FRAME_PARAMETER_NAMES: [&str; 6] = [
    "frame_phi",
    "frame_gamma",
    "frame_psi",
    "frame_ox",
    "frame_oy",
    "frame_oz",
];

fn rot(axis: usize, a: f64) -> (Matrix3<f64>, Matrix3<f64>) {
    let (s, c) = a.sin_cos();
    match axis {
        0 => (
            Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c),
            Matrix3::new(0.0, 0.0, 0.0, 0.0, -s, -c, 0.0, c, -s),
        ),
        1 => (
            Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c),
            Matrix3::new(-s, 0.0, c, 0.0, 0.0, 0.0, -c, 0.0, -s),
        ),
        _ => (
            Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
            Matrix3::new(-s, -c, 0.0, c, -s, 0.0, 0.0, 0.0, 0.0),
        ),
    }
}

/// The columns of the selected parameters followed by the six frame unknowns, which have no
/// geometric index (they take no part in naming a null space).
pub(crate) fn with_frame_columns(selection: &ParameterSelection) -> Vec<ColumnInfo> {
    let mut columns = selection.columns();
    for (k, name) in FRAME_PARAMETER_NAMES.iter().enumerate() {
        let kind = if k < 3 {
            ParameterKind::Angle
        } else {
            ParameterKind::Length
        };
        columns.push(ColumnInfo {
            name: (*name).to_owned(),
            kind,
            geometry_index: None,
        });
    }
    columns
}

/// R = Rz(phi) Ry(gamma) Rx(psi) and its three partial derivatives.
pub(crate) fn frame_rotation(phi: f64, gamma: f64, psi: f64) -> [Matrix3<f64>; 4] {
    let (rz, drz) = rot(2, phi);
    let (ry, dry) = rot(1, gamma);
    let (rx, drx) = rot(0, psi);
    [rz * ry * rx, drz * ry * rx, rz * dry * rx, rz * ry * drx]
}

/// Residuals R p_i(K) + O - m_i, three per point.
struct PositionProblem<'a> {
    base: [f64; PARAMETER_COUNT],
    selection: &'a ParameterSelection,
    joints: &'a [Joints],
    points: &'a [[f64; 3]],
    /// The rotation of the start registration: the three frame angles are a Z-Y-X correction
    /// on top of it, near zero, so a frame of any orientation is far from their gimbal lock.
    rotation0: Matrix3<f64>,
    tracker: ModeTracker,
}

impl PositionProblem<'_> {
    fn split<'x>(&self, x: &'x [f64]) -> (&'x [f64], [f64; 6]) {
        let n = self.selection.len();
        let mut frame = [0.0; 6];
        frame.copy_from_slice(&x[n..n + 6]);
        (&x[..n], frame)
    }
}

impl LeastSquaresProblem for PositionProblem<'_> {
    fn residual_count(&self) -> usize {
        3 * self.points.len()
    }

    fn parameter_count(&self) -> usize {
        self.selection.len() + 6
    }

    fn residuals(&mut self, x: &[f64], residuals: &mut [f64]) -> Result<(), EvaluationFailed> {
        let (k, frame) = self.split(x);
        let geometry = Geometry::from_vector(&self.selection.insert(&self.base, k))
            .map_err(|_| EvaluationFailed)?;
        self.tracker
            .evaluate(geometry.kinematics(), k, self.joints)?;
        let [r, ..] = frame_rotation(frame[0], frame[1], frame[2]);
        let r = r * self.rotation0;
        let origin = Vector3::new(frame[3], frame[4], frame[5]);
        for (i, pose) in self.tracker.trial_poses.iter().enumerate() {
            let seen = r * Vector3::from(pose.position()) + origin;
            for c in 0..3 {
                residuals[3 * i + c] = seen[c] - self.points[i][c];
            }
        }
        Ok(())
    }

    fn jacobian(
        &mut self,
        x: &[f64],
        mut jacobian: MatMut<'_, f64>,
    ) -> Result<(), EvaluationFailed> {
        let (k, frame) = self.split(x);
        self.tracker.accept(k, self.joints, self.selection)?;
        let [r, d_phi, d_gamma, d_psi] = frame_rotation(frame[0], frame[1], frame[2]);
        let r = r * self.rotation0;
        let n = self.selection.len();
        for (i, pose) in self.tracker.accepted_poses.iter().enumerate() {
            let s = self.tracker.sensitivity(i);
            let p = self.rotation0 * Vector3::from(pose.position());
            for c in 0..n {
                let dp = r * Vector3::new(s[c], s[n + c], s[2 * n + c]);
                for row in 0..3 {
                    jacobian[(3 * i + row, c)] = dp[row];
                }
            }
            for (c, d) in [d_phi, d_gamma, d_psi].iter().enumerate() {
                let dp = d * p;
                for row in 0..3 {
                    jacobian[(3 * i + row, n + c)] = dp[row];
                }
            }
            for row in 0..3 {
                for c in 0..3 {
                    jacobian[(3 * i + row, n + 3 + c)] = if row == c { 1.0 } else { 0.0 };
                }
            }
        }
        Ok(())
    }
}

/// The outcome of a position-based identification: the geometry, and the tracker frame.
#[derive(Debug, Clone)]
pub struct PositionIdentification {
    /// The geometry part, with distance statistics over `pairs` for comparison with the
    /// distance method.
    pub identification: Identification,
    /// The identified transform from the robot frame R0 to the tracker frame.
    pub frame: RigidTransform,
    /// |R p_i + O - m_i| statistics with the nominal geometry and its best frame.
    pub positions_before: ResidualStats,
    /// The same at the solution.
    pub positions_after: ResidualStats,
}

fn point_errors(residuals: &[f64]) -> Vec<f64> {
    residuals
        .chunks_exact(3)
        .map(|c| (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt())
        .collect()
}

/// Identifies K together with the tracker frame from the measured positions (eq. 22-25 used as
/// the identification model rather than only for validation).
///
/// The frame starts from the closed-form registration of the nominal model's points onto the
/// measured ones. `pairs` only serve the distance statistics of the result.
pub fn identify_positions(
    nominal: &Geometry,
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<PositionIdentification, IdentifyError> {
    let selection = &options.selection;
    let n = selection.len() + 6;
    validate_inputs(joints, points, &[], 0, 0)?;
    if 3 * points.len() < n {
        return Err(IdentifyError::TooFewResiduals {
            residuals: 3 * points.len(),
            parameters: n,
        });
    }
    let start = cold_poses(nominal, joints, ids)?;
    let model_points: Vec<[f64; 3]> = start.iter().map(|p| p.position()).collect();
    let initial_frame = register_points(&model_points, points)?.transform;
    let t = initial_frame.translation;
    let mut x0 = selection.extract(nominal);
    x0.extend_from_slice(&[0.0, 0.0, 0.0, t.x, t.y, t.z]);

    let mut problem = PositionProblem {
        base: nominal.to_vector(),
        selection,
        joints,
        points,
        rotation0: initial_frame.rotation,
        tracker: ModeTracker::new(nominal, joints, start, selection.len()),
    };
    let m = problem.residual_count();
    let columns = with_frame_columns(selection);

    let mut residuals_before = vec![0.0; m];
    problem.residuals(&x0, &mut residuals_before).map_err(|_| {
        IdentifyError::Invalid(
            "the nominal geometry cannot be evaluated at the measured joints".into(),
        )
    })?;
    let distances_before: Vec<f64> = pairs
        .iter()
        .map(|&(a, b)| {
            distance(
                problem.tracker.trial_poses[a].position(),
                problem.tracker.trial_poses[b].position(),
            )
        })
        .collect();
    let mut jacobian = Mat::<f64>::zeros(m, n);
    problem
        .jacobian(&x0, jacobian.as_mut())
        .map_err(|_| IdentifyError::Invalid("a pose of the nominal geometry is singular".into()))?;
    let identifiability_before =
        analyse_identifiability(jacobian.as_ref(), &columns, nominal, options.rank_rcond);
    identifiability_before.refuse_unless(options.solver.allow_rank_deficient)?;
    let solver_options = LmOptions {
        rank_rcond: options.rank_rcond,
        ..options.solver
    };
    let result = levenberg_marquardt(&mut problem, &x0, &solver_options);
    let (k, frame) = problem.split(&result.x);
    let geometry = Geometry::from_vector(&selection.insert(&nominal.to_vector(), k))?;
    let mut residuals_after = vec![0.0; m];
    if problem.residuals(&result.x, &mut residuals_after).is_err()
        || problem.jacobian(&result.x, jacobian.as_mut()).is_err()
    {
        return Err(IdentifyError::Invalid(
            "the identified geometry cannot be evaluated at the measured joints".into(),
        ));
    }
    let (identifiability_after, uncertainty) = analyse_solution(
        jacobian.as_ref(),
        &residuals_after,
        &columns,
        &geometry,
        options.rank_rcond,
    );
    let measured = measured_distances(points, pairs);
    let poses = problem.tracker.accepted_poses.clone();
    let distances_after: Vec<f64> = pairs
        .iter()
        .map(|&(a, b)| distance(poses[a].position(), poses[b].position()))
        .collect();
    let diff = |d: &[f64]| {
        d.iter()
            .zip(&measured)
            .map(|(a, b)| a - b)
            .collect::<Vec<_>>()
    };
    let identification = Identification {
        nominal: *nominal,
        geometry,
        selection: selection.clone(),
        pairs: pairs.to_vec(),
        before: ResidualStats::of(&diff(&distances_before)),
        after: ResidualStats::of(&diff(&distances_after)),
        measured_distances: measured,
        model_distances_before: distances_before,
        model_distances_after: distances_after,
        identifiability_before,
        identifiability_after,
        uncertainty,
        report: result.report,
        poses,
        restart: None,
        inverse_stage: None,
        excluded: Vec::new(),
        dropped_pairs: 0,
    };
    Ok(PositionIdentification {
        identification,
        frame: RigidTransform {
            rotation: frame_rotation(frame[0], frame[1], frame[2])[0] * problem.rotation0,
            translation: Vector3::new(frame[3], frame[4], frame[5]),
        },
        positions_before: ResidualStats::of(&point_errors(&residuals_before)),
        positions_after: ResidualStats::of(&point_errors(&residuals_after)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use par4_model::{Pose, parameter_kind};

    #[test]
    fn position_jacobian_matches_finite_differences() {
        let mut truth = Geometry::par4_nominal();
        truth.chains[1].arm += 2.0;
        truth.chains[2].q_offset += 0.2_f64.to_radians();
        let model = Geometry::par4_nominal().kinematics();
        let frame = RigidTransform::from_euler_zyx(0.7, -0.2, 0.15, [1500.0, -800.0, 300.0]);
        let mut joints = Vec::new();
        let mut points = Vec::new();
        for k in 0..12 {
            let t = k as f64;
            let pose = Pose::from_degrees(
                120.0 * (0.9 * t).sin(),
                -50.0 + 120.0 * (1.7 * t).cos(),
                -430.0 + 60.0 * (0.5 * t).sin(),
                25.0 * (1.1 * t).sin(),
            );
            let q = model.ikm(&pose).unwrap();
            let p = truth.kinematics().fkm_cold(&q).unwrap().position();
            joints.push(q);
            points.push(frame.apply(p));
        }
        let nominal = Geometry::par4_nominal();
        let selection = ParameterSelection::paper_default();
        let start = crate::cold_poses(&nominal, &joints, &[]).unwrap();
        let mut problem = PositionProblem {
            base: nominal.to_vector(),
            selection: &selection,
            joints: &joints,
            points: &points,
            rotation0: frame_rotation(0.3, -0.1, 0.05)[0],
            tracker: ModeTracker::new(&nominal, &joints, start, selection.len()),
        };
        let (phi, gamma, psi) = frame.euler_zyx();
        let mut x0 = selection.extract(&nominal);
        x0.extend_from_slice(&[phi + 0.01, gamma - 0.01, psi + 0.02, 1490.0, -790.0, 310.0]);
        let (m, n) = (problem.residual_count(), problem.parameter_count());
        let mut r = vec![0.0; m];
        problem.residuals(&x0, &mut r).unwrap();
        let mut jacobian = Mat::<f64>::zeros(m, n);
        problem.jacobian(&x0, jacobian.as_mut()).unwrap();
        for col in 0..n {
            let angle = if col < selection.len() {
                parameter_kind(selection.indices()[col]) == ParameterKind::Angle
            } else {
                col < selection.len() + 3
            };
            let step = if angle { 1e-6 } else { 1e-4 };
            let mut eval = |delta: f64| {
                let mut x = x0.clone();
                x[col] += delta;
                let mut out = vec![0.0; m];
                problem.residuals(&x, &mut out).unwrap();
                out
            };
            let (plus, minus) = (eval(step), eval(-step));
            for k in 0..m {
                let fd = (plus[k] - minus[k]) / (2.0 * step);
                let analytic = jacobian[(k, col)];
                // Points about 2 m away: their coordinates carry ~1e-12 mm of rounding.
                let tolerance = 1e-6 * analytic.abs().max(1.0) + 1e-9 / step;
                assert!(
                    (fd - analytic).abs() <= tolerance,
                    "row {k}, column {col}: {analytic} vs {fd}"
                );
            }
        }
    }
}
