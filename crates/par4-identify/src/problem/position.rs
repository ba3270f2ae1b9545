//! The position problem: the measured points themselves, in the tracker frame, with the six
//! frame parameters of eq. 23 (phi, gamma, psi, O) as unknowns next to K:
//! r_{3i+c} = (R p_i(K) + O - m_i)_c, with R = Rz(phi) Ry(gamma) Rx(psi) R0.

use faer::MatMut;
use nalgebra::{Matrix3, Vector3};
use par4_model::{EXTENDED_PARAMETER_COUNT, Geometry, Joints, Pose};

use super::tracking::ModeTracker;
use crate::frame::frame_rotation;
use crate::solver::{EvaluationFailed, LeastSquaresProblem};
use crate::{Campaign, ParameterSelection, RigidTransform, RowFailure};

/// Names of the six frame unknowns, after the selected geometric parameters.
pub const FRAME_PARAMETER_NAMES: [&str; 6] = [
    "frame_phi",
    "frame_gamma",
    "frame_psi",
    "frame_ox",
    "frame_oy",
    "frame_oz",
];

/// Residuals R p_i(K) + O - m_i, three per point.
pub(crate) struct PositionProblem<'a> {
    base: [f64; EXTENDED_PARAMETER_COUNT],
    selection: &'a ParameterSelection,
    joints: &'a [Joints],
    points: &'a [[f64; 3]],
    /// The rotation of the start registration: the three frame angles are a Z-Y-X correction
    /// on top of it, near zero, so a frame of any orientation is far from their gimbal lock.
    rotation0: Matrix3<f64>,
    tracker: ModeTracker,
}

impl<'a> PositionProblem<'a> {
    /// The problem at `geometry` (which supplies the unselected parameters and the assembly
    /// modes), the campaign and the poses of its rows there, with the frame's start
    /// `start_frame` (robot to tracker); returns it with its unknowns at the start.
    pub(crate) fn new(
        geometry: &Geometry,
        selection: &'a ParameterSelection,
        campaign: &'a Campaign,
        start_poses: Vec<Pose>,
        start_frame: &RigidTransform,
    ) -> (Self, Vec<f64>) {
        let t = start_frame.translation;
        let mut x0 = selection.extract(geometry);
        x0.extend_from_slice(&[0.0, 0.0, 0.0, t.x, t.y, t.z]);
        let problem = Self {
            base: geometry.to_extended_vector(),
            selection,
            joints: campaign.joints(),
            points: campaign.points(),
            rotation0: start_frame.rotation,
            tracker: ModeTracker::new(geometry, campaign.joints(), start_poses, selection),
        };
        (problem, x0)
    }

    /// The geometric unknowns and the frame of x.
    pub(crate) fn split<'x>(&self, x: &'x [f64]) -> (&'x [f64], [f64; 6]) {
        let n = self.selection.len();
        let mut frame = [0.0; 6];
        frame.copy_from_slice(&x[n..n + 6]);
        (&x[..n], frame)
    }

    /// The robot-to-tracker transform of x.
    pub(crate) fn frame(&self, x: &[f64]) -> RigidTransform {
        let (_, frame) = self.split(x);
        RigidTransform {
            rotation: frame_rotation(frame[0], frame[1], frame[2])[0] * self.rotation0,
            translation: Vector3::new(frame[3], frame[4], frame[5]),
        }
    }

    /// The poses of the last accepted iterate.
    pub(crate) fn accepted_poses(&self) -> &[Pose] {
        &self.tracker.accepted_poses
    }

    /// The model's measured points (B'_0, or the reflector with non-perfect parallelograms)
    /// of the last accepted iterate, and of the last evaluation.
    pub(crate) fn accepted_points(&self) -> &[[f64; 3]] {
        &self.tracker.accepted_points
    }

    pub(crate) fn trial_points(&self) -> &[[f64; 3]] {
        &self.tracker.trial_points
    }

    /// The row and cause of the last evaluation that failed.
    pub(crate) fn last_failure(&self) -> Option<&(usize, RowFailure)> {
        self.tracker.last_failure()
    }
}

impl LeastSquaresProblem for PositionProblem<'_> {
    fn residual_count(&self) -> usize {
        3 * self.points.len()
    }

    fn parameter_count(&self) -> usize {
        self.selection.len() + 6
    }

    /// The three coordinates of a measured point are one block of a robust loss: a shot is
    /// down-weighted as a whole, whatever the direction of its error.
    fn residual_block_size(&self) -> usize {
        3
    }

    fn residuals(&mut self, x: &[f64], residuals: &mut [f64]) -> Result<(), EvaluationFailed> {
        let (k, frame) = self.split(x);
        let geometry = self
            .selection
            .geometry(&self.base, k)
            .map_err(|_| EvaluationFailed)?;
        self.tracker
            .evaluate_geometry(&geometry, self.selection, k, self.joints)?;
        let [r, ..] = frame_rotation(frame[0], frame[1], frame[2]);
        let r = r * self.rotation0;
        let origin = Vector3::new(frame[3], frame[4], frame[5]);
        for (i, point) in self.tracker.trial_points.iter().enumerate() {
            let seen = r * Vector3::from(*point) + origin;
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
        for (i, point) in self.tracker.accepted_points.iter().enumerate() {
            let s = self.tracker.sensitivity(i);
            let p = self.rotation0 * Vector3::from(*point);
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

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;
    use par4_model::ParameterKind;

    #[test]
    fn position_jacobian_matches_finite_differences() {
        let mut truth = Geometry::par4_nominal();
        truth.chains[1].arm += 2.0;
        truth.chains[2].q_offset += 0.2_f64.to_radians();
        check_jacobian(
            truth,
            Geometry::par4_nominal(),
            ParameterSelection::paper_default(),
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 12, ..Default::default() })]

        /// The same over the tilts, tied and free, linearised at a tilted geometry.
        #[test]
        fn position_jacobian_over_the_tilts_matches_finite_differences(
            tilts in proptest::array::uniform4(-1.0f64..1.0),
            free in proptest::prelude::any::<bool>(),
        ) {
            let mut at = Geometry::par4_nominal();
            for (chain, t) in at.chains.iter_mut().zip(tilts) {
                chain.tilt = t.to_radians();
            }
            if !free {
                // The tied pairs linearise at tilts they can represent.
                at.chains[2].tilt = at.chains[0].tilt;
                at.chains[3].tilt = at.chains[1].tilt;
            }
            let mut truth = at;
            truth.chains[1].arm += 1.0;
            let selection = if free {
                ParameterSelection::from_names(&["arm1", "q_offset2", "tilt0", "tilt1", "tilt2", "tilt3", "alpha1"]).unwrap()
            } else {
                ParameterSelection::extended_default()
            };
            check_jacobian(truth, at, selection);
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 8, ..Default::default() })]

        /// The same over the defects of the parallelograms (and K, a tied tilt), linearised at
        /// a geometry with defects and lever arms: the reflector and its derivatives through
        /// the plate's state sensitivities.
        #[test]
        fn position_jacobian_over_the_defects_matches_finite_differences(
            defects in proptest::collection::vec(-0.1f64..0.1, 24),
            reflector in proptest::array::uniform3(-60.0f64..60.0),
        ) {
            let mut parallelogram = par4_model::ParallelogramGeometry::perfect(60.0);
            parallelogram.reflector = reflector;
            for (i, c) in parallelogram.chains.iter_mut().enumerate() {
                c.plate_joint = [if i % 2 == 0 { -40.0 } else { 40.0 }, 0.0, 5.0];
            }
            // Lengths in mm, angles in deg: the size of each defect.
            let defects: Vec<f64> = defects
                .iter()
                .enumerate()
                .map(|(k, v)| match par4_model::parallelogram_parameter_kind(k) {
                    ParameterKind::Length => *v,
                    ParameterKind::Angle => v.to_radians(),
                })
                .collect();
            let parallelogram = parallelogram.with_defect_vector(&defects).unwrap();
            let mut at = Geometry::par4_nominal();
            at.chains[1].tilt = 0.1f64.to_radians();
            at.chains[3].tilt = 0.1f64.to_radians();
            let at = at.with_parallelogram(Some(parallelogram)).unwrap();
            let mut truth = at;
            truth.chains[1].arm += 1.0;
            let selection = ParameterSelection::from_names(&[
                "arm1", "q_offset2", "h", "tilt13", "defects",
            ])
            .unwrap();
            check_jacobian(truth, at, selection);
        }
    }

    fn check_jacobian(truth: Geometry, nominal: Geometry, selection: ParameterSelection) {
        // Joints commanded by the geometry of linearisation, so that its poses are its own.
        let model = nominal.kinematics();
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
            let real = truth.parallelogram_kinematics();
            let p = real.reflector_point(&real.fkm_cold(&q).unwrap());
            joints.push(q);
            points.push(frame.apply(p));
        }
        let campaign = Campaign::new(joints, points).unwrap();
        let start = crate::cold_poses(&nominal, &campaign).unwrap();
        let start_frame = RigidTransform {
            rotation: frame_rotation(0.3, -0.1, 0.05)[0],
            translation: Vector3::new(1490.0, -790.0, 310.0),
        };
        let (mut problem, _) =
            PositionProblem::new(&nominal, &selection, &campaign, start, &start_frame);
        let (phi, gamma, psi) = frame.euler_zyx();
        let mut x0 = selection.extract(&nominal);
        x0.extend_from_slice(&[phi + 0.01, gamma - 0.01, psi + 0.02, 1490.0, -790.0, 310.0]);
        let (m, n) = (problem.residual_count(), problem.parameter_count());
        let mut r = vec![0.0; m];
        if problem.residuals(&x0, &mut r).is_err() {
            panic!("at the start: {:?}", problem.last_failure());
        }
        let mut jacobian = Mat::<f64>::zeros(m, n);
        problem.jacobian(&x0, jacobian.as_mut()).unwrap();
        for col in 0..n {
            let angle = if col < selection.len() {
                crate::selectable_parameter_kind(selection.indices()[col]) == ParameterKind::Angle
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
