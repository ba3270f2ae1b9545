//! The distance problem of eq. 19: r_k(K) = D^n_k(K) - D^r_k over the measured pairs.

use faer::MatMut;
use par4_model::{Geometry, Joints, Kinematics, PARAMETER_COUNT, Pose};

use crate::solver::{EvaluationFailed, LeastSquaresProblem};
use crate::{IdentifyError, ParameterSelection};

/// Distances between measured points, for the pairs of a campaign.
pub fn measured_distances(points: &[[f64; 3]], pairs: &[(usize, usize)]) -> Vec<f64> {
    pairs
        .iter()
        .map(|&(a, b)| distance(points[a], points[b]))
        .collect()
}

pub(crate) fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The cold FKM of every joint reading under `geometry`: the assembly mode of the home pose.
pub fn cold_poses(
    geometry: &Geometry,
    joints: &[Joints],
    ids: &[Option<String>],
) -> Result<Vec<Pose>, IdentifyError> {
    let model = geometry.kinematics();
    joints
        .iter()
        .enumerate()
        .map(|(index, q)| {
            model.fkm_cold(q).map_err(|source| IdentifyError::Model {
                index,
                id: ids.get(index).cloned().flatten(),
                source,
            })
        })
        .collect()
}

/// The nested least-squares problem of eq. 19 over the selected parameters.
///
/// Every residual evaluation runs the FKM of every point under the trial geometry, warm-started
/// from the poses of the last accepted iterate, so each point stays in the assembly mode it had
/// under the nominal geometry. A trial where some FKM fails, or lands in the other sign of
/// det(df/dx) (another assembly mode), is reported to the solver as an evaluation failure, which
/// shrinks the trust region instead of aborting.
pub struct DistanceProblem<'a> {
    base: [f64; PARAMETER_COUNT],
    selection: &'a ParameterSelection,
    joints: &'a [Joints],
    pairs: &'a [(usize, usize)],
    measured: Vec<f64>,
    accepted_poses: Vec<Pose>,
    trial_poses: Vec<Pose>,
    assembly_signs: Vec<f64>,
    /// Per point, the rows dp/dK (3 x selected) of the last Jacobian.
    sensitivities: Vec<[f64; 3 * PARAMETER_COUNT]>,
    trial_kinematics: Option<Kinematics>,
}

impl<'a> DistanceProblem<'a> {
    /// A problem from the nominal geometry (which supplies the unselected parameters), the
    /// joint readings, the poses of the assembly mode to track, the pairs and measured points.
    pub fn new(
        nominal: &Geometry,
        selection: &'a ParameterSelection,
        joints: &'a [Joints],
        start_poses: Vec<Pose>,
        pairs: &'a [(usize, usize)],
        points: &[[f64; 3]],
    ) -> Self {
        let model = nominal.kinematics();
        let assembly_signs = joints
            .iter()
            .zip(&start_poses)
            .map(|(q, p)| model.assembly_sign(p, q))
            .collect();
        Self {
            base: nominal.to_vector(),
            selection,
            joints,
            pairs,
            measured: measured_distances(points, pairs),
            trial_poses: start_poses.clone(),
            accepted_poses: start_poses,
            assembly_signs,
            sensitivities: vec![[0.0; 3 * PARAMETER_COUNT]; joints.len()],
            trial_kinematics: None,
        }
    }

    /// The measured distances D^r.
    pub fn measured(&self) -> &[f64] {
        &self.measured
    }

    /// The poses of the last accepted iterate.
    pub fn poses(&self) -> &[Pose] {
        &self.accepted_poses
    }

    /// The model distances D^n at the poses of the last accepted iterate.
    pub fn model_distances(&self) -> Vec<f64> {
        self.pairs
            .iter()
            .map(|&(a, b)| {
                distance(
                    self.accepted_poses[a].position(),
                    self.accepted_poses[b].position(),
                )
            })
            .collect()
    }

    fn geometry_of(&self, x: &[f64]) -> Result<Geometry, EvaluationFailed> {
        Geometry::from_vector(&self.selection.insert(&self.base, x)).map_err(|_| EvaluationFailed)
    }
}

impl LeastSquaresProblem for DistanceProblem<'_> {
    fn residual_count(&self) -> usize {
        self.pairs.len()
    }

    fn parameter_count(&self) -> usize {
        self.selection.len()
    }

    fn residuals(&mut self, x: &[f64], residuals: &mut [f64]) -> Result<(), EvaluationFailed> {
        let model = self.geometry_of(x)?.kinematics();
        for (i, q) in self.joints.iter().enumerate() {
            let (pose, sign) = model
                .fkm_with_mode(q, &self.accepted_poses[i])
                .map_err(|_| EvaluationFailed)?;
            // A jump to another assembly mode flips the sign of det(df/dx).
            if sign != self.assembly_signs[i] {
                return Err(EvaluationFailed);
            }
            self.trial_poses[i] = pose;
        }
        for (k, &(a, b)) in self.pairs.iter().enumerate() {
            residuals[k] = distance(
                self.trial_poses[a].position(),
                self.trial_poses[b].position(),
            ) - self.measured[k];
        }
        self.trial_kinematics = Some(model);
        Ok(())
    }

    fn jacobian(
        &mut self,
        _x: &[f64],
        mut jacobian: MatMut<'_, f64>,
    ) -> Result<(), EvaluationFailed> {
        // The solver only asks for the Jacobian at the point it has just accepted.
        std::mem::swap(&mut self.accepted_poses, &mut self.trial_poses);
        self.trial_poses.copy_from_slice(&self.accepted_poses);
        let model = self.trial_kinematics.ok_or(EvaluationFailed)?;
        let columns = self.selection.indices();
        let n = columns.len();
        let mut full = [[0.0; PARAMETER_COUNT]; 4];
        for (i, q) in self.joints.iter().enumerate() {
            model
                .pose_sensitivity_into(&self.accepted_poses[i], q, &mut full)
                .map_err(|_| EvaluationFailed)?;
            let s = &mut self.sensitivities[i];
            for r in 0..3 {
                for (c, &col) in columns.iter().enumerate() {
                    s[r * n + c] = full[r][col];
                }
            }
        }
        for (k, &(a, b)) in self.pairs.iter().enumerate() {
            let pa = self.accepted_poses[a].position();
            let pb = self.accepted_poses[b].position();
            let d = distance(pa, pb);
            // The distance gradient is the unit vector between the two points; a pair of
            // coincident points carries no information on the parameters.
            let u = if d > 0.0 {
                [
                    (pa[0] - pb[0]) / d,
                    (pa[1] - pb[1]) / d,
                    (pa[2] - pb[2]) / d,
                ]
            } else {
                [0.0; 3]
            };
            let (sa, sb) = (&self.sensitivities[a], &self.sensitivities[b]);
            for c in 0..n {
                jacobian[(k, c)] = u[0] * (sa[c] - sb[c])
                    + u[1] * (sa[n + c] - sb[n + c])
                    + u[2] * (sa[2 * n + c] - sb[2 * n + c]);
            }
        }
        Ok(())
    }
}
