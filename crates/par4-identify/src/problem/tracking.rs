//! Following each measured point's assembly mode while the geometry changes.

use par4_model::{
    AssemblyMode, EXTENDED_PARAMETER_COUNT, Geometry, Joints, Kinematics, PARAMETER_COUNT, Pose,
};

use super::parallelogram::PlateTracking;

use rayon::prelude::*;

use crate::campaign::bits_equal;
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
    /// The model's measured point of every row at the accepted and the trial iterate: B'_0 of
    /// the pose, or with non-perfect parallelograms the reflector, which turns with the plate.
    pub(crate) accepted_points: Vec<[f64; 3]>,
    pub(crate) trial_points: Vec<[f64; 3]>,
    assembly_modes: Vec<Option<AssemblyMode>>,
    /// Per point, the derivatives of the measured point and of theta (4 rows: x, y, z, theta)
    /// over the selected parameters, row-major: 4 n entries per point.
    sensitivities: Vec<f64>,
    /// With a `[parallelogram]` section: the plate's rotation and the state sensitivities
    /// (`problem/parallelogram.rs`); `None` on the paper's path.
    plate: Option<PlateTracking>,
    /// On the paper's path, the reflector's offset from B'_0 of a perfect `[parallelogram]`
    /// section (zero without one): the plate does not turn, so the offset is a constant.
    offset: [f64; 3],
    accepted_x: Vec<f64>,
    has_sensitivities: bool,
    /// Set by `warm` until the next evaluation: the accepted state is that of `accepted_x`
    /// with its sensitivities, and the first `accept` there has nothing to do.
    warm: bool,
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
        selection: &ParameterSelection,
    ) -> Self {
        let parameters = selection.len();
        let model = nominal.kinematics();
        let assembly_modes = joints
            .iter()
            .zip(&start_poses)
            .map(|(q, p)| model.assembly_mode(p, q))
            .collect();
        let mut start_poses = start_poses;
        let offset = reflector_offset(nominal);
        let mut points: Vec<[f64; 3]> = start_poses
            .iter()
            .map(|p| offset_point(p.position(), offset))
            .collect();
        let mut plate = PlateTracking::new(nominal, selection, joints.len());
        if let Some(plate) = plate.as_mut() {
            plate.settle(nominal, joints, &mut start_poses, &mut points);
        }
        Self {
            trial_poses: start_poses.clone(),
            accepted_poses: start_poses,
            trial_points: points.clone(),
            accepted_points: points,
            assembly_modes,
            sensitivities: vec![0.0; joints.len() * 4 * parameters],
            plate,
            offset,
            accepted_x: vec![0.0; parameters],
            has_sensitivities: false,
            warm: false,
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
        self.warm = false;
        let n = self.accepted_x.len();
        let h = self.h;
        let (accepted_x, accepted_poses) = (&self.accepted_x, &self.accepted_poses);
        let (sensitivities, assembly_modes) = (&self.sensitivities, &self.assembly_modes);
        let has_sensitivities = self.has_sensitivities;
        let offset = self.offset;
        let follow = |i: usize| -> Result<Pose, RowFailure> {
            let motion = if has_sensitivities {
                predicted_motion(&sensitivities[i * 4 * n..(i + 1) * 4 * n], x, accepted_x)
            } else {
                [0.0; 4]
            };
            let accepted = accepted_poses[i].to_array();
            let predicted = Pose::from_array(std::array::from_fn(|r| accepted[r] + motion[r]));
            let (pose, mode) = model
                .fkm_with_mode(&joints[i], &predicted)
                .map_err(RowFailure::Model)?;
            if Some(mode) != assembly_modes[i] {
                return Err(mode_change(&model, &pose, &joints[i]));
            }
            no_branch_jump(&pose, &predicted, motion, h)?;
            Ok(pose)
        };
        let followed: Result<(), ()> = self
            .trial_poses
            .par_iter_mut()
            .zip(self.trial_points.par_iter_mut())
            .with_min_len(POINTS_PER_TASK)
            .enumerate()
            .try_for_each(|(i, (trial, point))| {
                *trial = follow(i).map_err(|_| ())?;
                *point = offset_point(trial.position(), offset);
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

    /// The measured points of every row under `geometry` (the geometry of the unknowns `x`,
    /// whose defect columns, if any, `selection` sets on the tracker's parallelograms) into
    /// `trial_points`, or a failure if some point cannot be followed.
    pub(crate) fn evaluate_geometry(
        &mut self,
        geometry: &Geometry,
        selection: &ParameterSelection,
        x: &[f64],
        joints: &[Joints],
    ) -> Result<(), EvaluationFailed> {
        if self.plate.is_none() {
            return self.evaluate(geometry.kinematics(), x, joints);
        }
        self.evaluate_plate(geometry, selection, x, joints)
    }

    /// [`Self::evaluate_geometry`] with non-perfect parallelograms: the same tracking rules on
    /// the pose (X, Y, Z, theta), predicted from the state sensitivities, and the reflector as
    /// the measured point.
    fn evaluate_plate(
        &mut self,
        geometry: &Geometry,
        selection: &ParameterSelection,
        x: &[f64],
        joints: &[Joints],
    ) -> Result<(), EvaluationFailed> {
        self.warm = false;
        let Some(plate) = self.plate.as_mut() else {
            return Err(EvaluationFailed);
        };
        let model = plate.model(geometry, selection, x)?;
        let n = self.accepted_x.len();
        let h = self.h;
        let (accepted_x, accepted_poses) = (&self.accepted_x, &self.accepted_poses);
        let assembly_modes = &self.assembly_modes;
        let has_sensitivities = self.has_sensitivities;
        let state_sensitivities = &plate.state_sensitivities;
        let follow = |i: usize| -> Result<par4_model::PlatePose, RowFailure> {
            let motion = if has_sensitivities {
                predicted_motion(
                    &state_sensitivities[i * 7 * n..(i + 1) * 7 * n],
                    x,
                    accepted_x,
                )
            } else {
                [0.0; 4]
            };
            let accepted = accepted_poses[i].to_array();
            let predicted = Pose::from_array(std::array::from_fn(|r| accepted[r] + motion[r]));
            let (found, mode) = model
                .fkm_with_mode(&joints[i], &predicted)
                .map_err(RowFailure::Model)?;
            if Some(mode) != assembly_modes[i] {
                return Err(RowFailure::AssemblyModeChanged);
            }
            no_branch_jump(&found.pose, &predicted, motion, h)?;
            Ok(found)
        };
        let trial_rotations = &mut plate.trial_rotations;
        let followed: Result<(), ()> = self
            .trial_poses
            .par_iter_mut()
            .zip(self.trial_points.par_iter_mut())
            .zip(trial_rotations.par_iter_mut())
            .with_min_len(POINTS_PER_TASK)
            .enumerate()
            .try_for_each(|(i, ((trial, point), rotation))| {
                let found = follow(i).map_err(|_| ())?;
                *trial = found.pose;
                *rotation = found.rotation;
                *point = model.reflector_point(&found);
                Ok(())
            });
        if followed.is_err()
            && let Some((i, failure)) =
                (0..joints.len()).find_map(|i| follow(i).err().map(|f| (i, f)))
        {
            return self.fail(i, failure);
        }
        plate.trial_model = Some(model);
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
        if std::mem::take(&mut self.warm)
            && bits_equal(&self.accepted_x, &x[..self.accepted_x.len()])
        {
            return Ok(());
        }
        std::mem::swap(&mut self.accepted_poses, &mut self.trial_poses);
        self.trial_poses.copy_from_slice(&self.accepted_poses);
        std::mem::swap(&mut self.accepted_points, &mut self.trial_points);
        self.trial_points.copy_from_slice(&self.accepted_points);
        let n = self.accepted_x.len();
        self.accepted_x.copy_from_slice(&x[..n]);
        if let Some(plate) = self.plate.as_mut() {
            let model = plate.trial_model.ok_or(EvaluationFailed)?;
            let computed = plate.accept(
                &self.accepted_poses,
                joints,
                selection,
                &mut self.sensitivities,
                model,
            );
            return match computed {
                Ok(()) => {
                    self.has_sensitivities = true;
                    Ok(())
                }
                Err((i, e)) => self.fail(i, RowFailure::Model(e)),
            };
        }
        let model = self.trial_kinematics.ok_or(EvaluationFailed)?;
        let n = selection.len();
        // (Empty once taken out by `take_point_sensitivities`.)
        self.sensitivities.resize(joints.len() * 4 * n, 0.0);
        let extended = selection.is_extended();
        let poses = &self.accepted_poses;
        // The paper's selections take dx/dK over K's 29 columns only, as before the extension;
        // a selection with a tilt takes the 33 of the extended vector.
        let sensitivity = |i: usize, s: &mut [f64]| {
            if extended {
                let mut full = [[0.0; EXTENDED_PARAMETER_COUNT]; 4];
                model.pose_sensitivity_extended_into(&poses[i], &joints[i], &mut full)?;
                selection.project_rows(&full, s);
            } else {
                let mut full = [[0.0; PARAMETER_COUNT]; 4];
                model.pose_sensitivity_into(&poses[i], &joints[i], &mut full)?;
                selection.project_rows(&full, s);
            }
            Ok::<(), par4_model::ModelError>(())
        };
        let computed = self
            .sensitivities
            .par_chunks_mut(4 * n)
            .with_min_len(POINTS_PER_TASK)
            .enumerate()
            .try_for_each(|(i, s)| sensitivity(i, s).map_err(|_| ()));
        if computed.is_err() {
            let mut scratch = vec![0.0; 4 * n];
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

    /// The derivatives of point i's measured point and theta at the accepted iterate: rows
    /// x, y, z, theta of `n` entries each (dx/dK on the paper's path).
    pub(crate) fn sensitivity(&self, i: usize) -> &[f64] {
        let n4 = 4 * self.accepted_x.len();
        &self.sensitivities[i * n4..(i + 1) * n4]
    }

    /// Starts the tracker at the unknowns `x` of the geometry it was built at, its start
    /// poses being the solution there (their FKM) and `sensitivities` (rows x, y, z, theta of
    /// n per row, as [`Self::sensitivity`]) their derivatives: the first evaluation and the
    /// first sensitivities at `x` are then not computed again. Refused (false) on the plate's
    /// path or with sensitivities of another size.
    pub(crate) fn warm(&mut self, x: &[f64], sensitivities: Vec<f64>) -> bool {
        let n = self.accepted_x.len();
        if self.plate.is_some()
            || x.len() != n
            || sensitivities.len() != self.accepted_poses.len() * 4 * n
        {
            return false;
        }
        self.accepted_x.copy_from_slice(x);
        self.sensitivities = sensitivities;
        self.has_sensitivities = true;
        self.warm = true;
        true
    }

    /// The sensitivities of the accepted iterate, taken out of the tracker (which needs them
    /// again only after another `accept`), with the poses they belong to; `geometry` is the
    /// extended vector of the accepted iterate. None on the plate's path, whose rows are the
    /// reflector's derivatives rather than those of the pose.
    pub(crate) fn take_point_sensitivities(
        &mut self,
        geometry: [f64; EXTENDED_PARAMETER_COUNT],
    ) -> Option<PointSensitivities> {
        if self.plate.is_some() || !self.has_sensitivities {
            return None;
        }
        self.has_sensitivities = false;
        Some(PointSensitivities {
            geometry,
            poses: self.accepted_poses.clone(),
            rows: (0..self.accepted_poses.len()).collect(),
            values: std::mem::take(&mut self.sensitivities),
            columns: self.accepted_x.len(),
        })
    }
}

/// dp/dK of every pose of a solution over the selected parameters, as the mode tracker last
/// computed them, kept for the outlier test, which needs the same derivatives at the same
/// geometry and poses.
#[derive(Clone)]
pub(crate) struct PointSensitivities {
    /// The extended vector of the geometry they were taken at.
    pub(crate) geometry: [f64; EXTENDED_PARAMETER_COUNT],
    /// The pose of each entry, and its row in the campaign.
    pub(crate) poses: Vec<Pose>,
    pub(crate) rows: Vec<usize>,
    /// Per entry, the rows x, y, z, theta of `columns` derivatives each.
    values: Vec<f64>,
    pub(crate) columns: usize,
}

impl PointSensitivities {
    /// Entry i's derivatives of the position and theta (rows x, y, z, theta).
    pub(crate) fn state(&self, i: usize) -> &[f64] {
        let n = self.columns;
        &self.values[4 * n * i..4 * n * (i + 1)]
    }

    /// Entry i's derivatives of the position (rows x, y, z of `columns` entries).
    pub(crate) fn position(&self, i: usize) -> &[f64] {
        let n = self.columns;
        &self.values[4 * n * i..4 * n * i + 3 * n]
    }

    /// For each of `rows` campaign rows, its entry here, if it has one.
    pub(crate) fn entries(&self, rows: usize) -> Vec<Option<usize>> {
        let mut entry = vec![None; rows];
        for (i, &row) in self.rows.iter().enumerate() {
            if let Some(to) = entry.get_mut(row) {
                *to = Some(i);
            }
        }
        entry
    }

    /// Entry j moves to row `rows[j]`: a solve over a part of the campaign brought back to
    /// the campaign's row numbers.
    pub(crate) fn renumber(&mut self, rows: &[usize]) {
        for row in &mut self.rows {
            *row = rows[*row];
        }
    }
}

impl std::fmt::Debug for PointSensitivities {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PointSensitivities")
            .field("poses", &self.poses.len())
            .field("columns", &self.columns)
            .finish_non_exhaustive()
    }
}

/// The reflector's offset from B'_0 when the tracker takes the paper's path: that of a
/// `[parallelogram]` section (perfect, or the plate path would be taken), else zero.
fn reflector_offset(nominal: &Geometry) -> [f64; 3] {
    nominal.parallelogram.map_or([0.0; 3], |p| p.reflector)
}

/// B'_0 moved by the reflector offset (adding zeros leaves every finite coordinate as it is).
#[inline(always)]
fn offset_point(p: [f64; 3], offset: [f64; 3]) -> [f64; 3] {
    [p[0] + offset[0], p[1] + offset[1], p[2] + offset[2]]
}

/// The first-order motion dx = (dx/dK) (x - x_accepted) of a row's pose (X, Y, Z, theta), from
/// its sensitivity rows (row-major, n = x.len() columns; rows past the fourth are ignored).
///
/// The four rows are walked side by side, column by column: each motion entry is summed in
/// column order, as a plain loop over the columns would, without an index computation per
/// entry (this runs for every point at every trial geometry).
fn predicted_motion(sensitivity: &[f64], x: &[f64], accepted_x: &[f64]) -> [f64; 4] {
    let n = x.len();
    let (row_x, rest) = sensitivity.split_at(n);
    let (row_y, rest) = rest.split_at(n);
    let (row_z, rest) = rest.split_at(n);
    let row_theta = &rest[..n];
    let mut motion = [0.0; 4];
    for (((((&xc, &ac), &sx), &sy), &sz), &st) in x
        .iter()
        .zip(accepted_x)
        .zip(row_x)
        .zip(row_y)
        .zip(row_z)
        .zip(row_theta)
    {
        let d = xc - ac;
        motion[0] += sx * d;
        motion[1] += sy * d;
        motion[2] += sz * d;
        motion[3] += st * d;
    }
    motion
}

/// A Newton solution `found` that corrected the first-order prediction by more than the slack
/// allows jumped to another branch of the closure (theta weighted by the lever arm h).
/// The parallel condition number ([`par4_model::SingularityMeasures::parallel_condition`])
/// beyond which a change of assembly mode is reported as the row reaching a parallel
/// singularity: 200 times the usable workspace's limit of 50. A row there is where its two
/// assembly modes meet, and the sign of det(df/dx) that Newton ends with is no longer a
/// reliable tell of the branch.
const SINGULAR_CONDITION: f64 = 1e4;

/// The failure of a row whose FKM ended in another assembly mode than the row's: at a
/// parallel singularity of the geometry when df/dx is that ill-conditioned there, else a jump.
fn mode_change(model: &Kinematics, pose: &Pose, joints: &Joints) -> RowFailure {
    let condition = model.singularity_measures(pose, joints).parallel_condition;
    if !(condition <= SINGULAR_CONDITION) {
        RowFailure::AtParallelSingularity {
            parallel_condition: condition,
            limit: SINGULAR_CONDITION,
        }
    } else {
        RowFailure::AssemblyModeChanged
    }
}

fn no_branch_jump(
    found: &Pose,
    predicted: &Pose,
    motion: [f64; 4],
    h: f64,
) -> Result<(), RowFailure> {
    let norm = |v: [f64; 4]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + h * h * v[3] * v[3]).sqrt();
    let (found, predicted) = (found.to_array(), predicted.to_array());
    let correction = norm(std::array::from_fn(|r| found[r] - predicted[r]));
    let allowed = PREDICTION_SLACK_RATIO * norm(motion) + PREDICTION_SLACK_MM;
    if correction <= allowed {
        Ok(())
    } else {
        Err(RowFailure::BranchJump {
            off_mm: correction,
            allowed_mm: allowed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::predicted_motion;

    /// The motion as the sum over the columns, entry by entry through the row-major index.
    fn motion_by_index(sensitivity: &[f64], x: &[f64], accepted_x: &[f64]) -> [f64; 4] {
        let n = x.len();
        let mut motion = [0.0; 4];
        for c in 0..n {
            let d = x[c] - accepted_x[c];
            for (r, m) in motion.iter_mut().enumerate() {
                *m += sensitivity[r * n + c] * d;
            }
        }
        motion
    }

    #[test]
    fn predicted_motion_is_the_column_sum_of_the_first_four_rows() {
        let mut bits = crate::test_support::xorshift(0x2545_f491_4f6c_dd1d);
        let mut next = || (bits() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
        // Four rows (the paper's path) and seven (the plate path's state rows), several widths.
        for (n, rows) in [(1, 4), (22, 4), (24, 7), (46, 7)] {
            let sensitivity: Vec<f64> = (0..rows * n).map(|_| 50.0 * next()).collect();
            let x: Vec<f64> = (0..n).map(|_| 300.0 * next()).collect();
            let accepted_x: Vec<f64> = x.iter().map(|v| v + 1e-3 * next()).collect();
            let got = predicted_motion(&sensitivity, &x, &accepted_x);
            let want = motion_by_index(&sensitivity, &x, &accepted_x);
            assert_eq!(got.map(f64::to_bits), want.map(f64::to_bits), "n = {n}");
            assert!(got.iter().any(|&m| m != 0.0));
        }
    }
}
