//! Following each measured point's assembly mode while the geometry changes.

use par4_model::{
    AssemblyMode, EXTENDED_PARAMETER_COUNT, Geometry, Joints, Kinematics, PARAMETER_COUNT, Pose,
};

use rayon::prelude::*;

use crate::solver::EvaluationFailed;
use crate::{ParameterSelection, RowFailure};

/// The poses of every measurement under the accepted and the trial geometry, and their
/// sensitivities, kept so that each point stays on the branch of solutions it started on.
///
/// A trial geometry K + dK is evaluated by predicting each pose to first order,
/// x + (dx/dK) dK, starting Newton there, and refusing the trial (an evaluation failure, which
/// shrinks the trust region) when the FKM fails, when det(df/dx) changes sign, or when Newton
/// lands far from the prediction. The last check matters: a solution of another assembly mode
/// with the same determinant sign is typically tens of millimetres away, and without it a
/// distance-only fit can settle with a point on the wrong branch (seen on simulated campaigns
/// with 60 consecutive pairs: a point 149 mm off while its pair's distance still fitted).
pub(crate) struct ModeTracker {
    pub(crate) accepted_poses: Vec<Pose>,
    pub(crate) trial_poses: Vec<Pose>,
    assembly_modes: Vec<Option<AssemblyMode>>,
    /// Per point, dx/dK (4 rows: X, Y, Z, theta) over the selected parameters, row-major.
    sensitivities: Vec<[f64; 4 * EXTENDED_PARAMETER_COUNT]>,
    accepted_x: Vec<f64>,
    has_sensitivities: bool,
    trial_kinematics: Option<Kinematics>,
    h: f64,
    /// The row and cause of the last failed evaluation, for the error that names it.
    last_failure: Option<(usize, RowFailure)>,
}

/// Allowed distance between the Newton solution and the first-order prediction: the predicted
/// motion itself plus 2 mm. Honest second-order drift stays well inside it (the first LM steps
/// of a Table I campaign move points by a few millimetres), while a jump to another branch is
/// tens to hundreds of millimetres.
const PREDICTION_SLACK_RATIO: f64 = 1.0;
const PREDICTION_SLACK_MM: f64 = 2.0;

/// Points per parallel task: a Newton solve or a sensitivity costs a few microseconds, so a
/// task of 32 outweighs its scheduling while a campaign of a hundred points still fills two
/// cores.
const POINTS_PER_TASK: usize = 32;

impl ModeTracker {
    pub(crate) fn new(
        nominal: &Geometry,
        joints: &[Joints],
        start_poses: Vec<Pose>,
        parameters: usize,
    ) -> Self {
        let model = nominal.kinematics();
        let assembly_modes = joints
            .iter()
            .zip(&start_poses)
            .map(|(q, p)| model.assembly_mode(p, q))
            .collect();
        Self {
            trial_poses: start_poses.clone(),
            accepted_poses: start_poses,
            assembly_modes,
            sensitivities: vec![[0.0; 4 * EXTENDED_PARAMETER_COUNT]; joints.len()],
            accepted_x: vec![0.0; parameters],
            has_sensitivities: false,
            trial_kinematics: None,
            h: nominal.h,
            last_failure: None,
        }
    }

    /// The FKM of every point under `model` (the geometry of the unknowns `x`) into
    /// `trial_poses`, or a failure if some point cannot be followed.
    pub(crate) fn evaluate(
        &mut self,
        model: Kinematics,
        x: &[f64],
        joints: &[Joints],
    ) -> Result<(), EvaluationFailed> {
        let n = self.accepted_x.len();
        let h = self.h;
        let (accepted_x, accepted_poses) = (&self.accepted_x, &self.accepted_poses);
        let (sensitivities, assembly_modes) = (&self.sensitivities, &self.assembly_modes);
        let has_sensitivities = self.has_sensitivities;
        let norm =
            |v: [f64; 4]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + h * h * v[3] * v[3]).sqrt();
        let follow = |i: usize| -> Result<Pose, RowFailure> {
            let accepted = accepted_poses[i].to_array();
            let mut motion = [0.0; 4];
            if has_sensitivities {
                let s = &sensitivities[i];
                for (c, (&xc, &ac)) in x.iter().zip(accepted_x).enumerate() {
                    let d = xc - ac;
                    for r in 0..4 {
                        motion[r] += s[r * n + c] * d;
                    }
                }
            }
            let predicted = Pose::from_array(std::array::from_fn(|r| accepted[r] + motion[r]));
            let (pose, mode) = model
                .fkm_with_mode(&joints[i], &predicted)
                .map_err(RowFailure::Model)?;
            if Some(mode) != assembly_modes[i] {
                return Err(RowFailure::AssemblyModeChanged);
            }
            let found = pose.to_array();
            let correction = norm(std::array::from_fn(|r| found[r] - predicted.to_array()[r]));
            let allowed = PREDICTION_SLACK_RATIO * norm(motion) + PREDICTION_SLACK_MM;
            if !(correction <= allowed) {
                return Err(RowFailure::BranchJump {
                    off_mm: correction,
                    allowed_mm: allowed,
                });
            }
            Ok(pose)
        };
        let followed: Result<(), ()> = self
            .trial_poses
            .par_iter_mut()
            .with_min_len(POINTS_PER_TASK)
            .enumerate()
            .try_for_each(|(i, trial)| {
                *trial = follow(i).map_err(|_| ())?;
                Ok(())
            });
        if followed.is_err() {
            // Which failure rayon stopped at depends on the threads: the error names the
            // first failing row.
            if let Some((i, failure)) =
                (0..joints.len()).find_map(|i| follow(i).err().map(|f| (i, f)))
            {
                return self.fail(i, failure);
            }
        }
        self.trial_kinematics = Some(model);
        Ok(())
    }

    /// Makes the last successful trial the accepted iterate and computes the sensitivities
    /// there.
    pub(crate) fn accept(
        &mut self,
        x: &[f64],
        joints: &[Joints],
        selection: &ParameterSelection,
    ) -> Result<(), EvaluationFailed> {
        std::mem::swap(&mut self.accepted_poses, &mut self.trial_poses);
        self.trial_poses.copy_from_slice(&self.accepted_poses);
        let n = self.accepted_x.len();
        self.accepted_x.copy_from_slice(&x[..n]);
        let model = self.trial_kinematics.ok_or(EvaluationFailed)?;
        let n = selection.len();
        let extended = selection.is_extended();
        let poses = &self.accepted_poses;
        // The paper's selections take dx/dK over K's 29 columns only, as before the extension;
        // a selection with a tilt takes the 33 of the extended vector.
        let sensitivity = |i: usize, s: &mut [f64; 4 * EXTENDED_PARAMETER_COUNT]| {
            if extended {
                let mut full = [[0.0; EXTENDED_PARAMETER_COUNT]; 4];
                model.pose_sensitivity_extended_into(&poses[i], &joints[i], &mut full)?;
                for (r, row) in full.iter().enumerate() {
                    selection.project(row, &mut s[r * n..(r + 1) * n]);
                }
            } else {
                let mut full = [[0.0; PARAMETER_COUNT]; 4];
                model.pose_sensitivity_into(&poses[i], &joints[i], &mut full)?;
                for (r, row) in full.iter().enumerate() {
                    selection.project(row, &mut s[r * n..(r + 1) * n]);
                }
            }
            Ok::<(), par4_model::ModelError>(())
        };
        let computed = self
            .sensitivities
            .par_iter_mut()
            .with_min_len(POINTS_PER_TASK)
            .enumerate()
            .try_for_each(|(i, s)| sensitivity(i, s).map_err(|_| ()));
        if computed.is_err() {
            let mut scratch = [0.0; 4 * EXTENDED_PARAMETER_COUNT];
            if let Some((i, e)) =
                (0..joints.len()).find_map(|i| sensitivity(i, &mut scratch).err().map(|e| (i, e)))
            {
                return self.fail(i, RowFailure::Model(e));
            }
        }
        self.has_sensitivities = true;
        Ok(())
    }

    /// Records why row `row` could not be evaluated.
    fn fail(&mut self, row: usize, failure: RowFailure) -> Result<(), EvaluationFailed> {
        self.last_failure = Some((row, failure));
        Err(EvaluationFailed)
    }

    /// The row and cause of the last failed evaluation.
    pub(crate) fn last_failure(&self) -> Option<&(usize, RowFailure)> {
        self.last_failure.as_ref()
    }

    /// dx/dK of point i at the accepted iterate: rows X, Y, Z, theta of `n` entries each.
    pub(crate) fn sensitivity(&self, i: usize) -> &[f64; 4 * EXTENDED_PARAMETER_COUNT] {
        &self.sensitivities[i]
    }
}
