//! The measured point of a Par4 with non-perfect forearm parallelograms, for the distance and
//! position problems: the reflector p = B'_0 + r + omega x r of par4-model's
//! `ParallelogramKinematics`, and its derivatives with respect to the selected parameters of
//! K, the tilts and the defects,
//!
//! dp/dz = [I 0 -[r]x] ds/dz,  ds/dz = -(df/ds)^-1 df/dz,  s = (X, Y, Z, theta, omega),
//!
//! from the model's state sensitivities (`state_sensitivity_geometry`, `_defects`) and the
//! reflector's Jacobian (`reflector_jacobian_state`). The lever arms (plate joints, reflector)
//! are drawing values of the geometry's `[parallelogram]` section, never unknowns: they
//! multiply omega, which is zero at perfect parallelograms (`docs/model.md`).
//!
//! The mode tracker (`tracking.rs`) holds one of these when the geometry it starts from has a
//! `[parallelogram]` section with some defect selected or not zero; otherwise it never enters
//! this file, and the paper's path is unchanged.

use par4_model::{
    EXTENDED_PARAMETER_COUNT, Geometry, Joints, ModelError, PARALLELOGRAM_PARAMETER_COUNT,
    PLATE_STATE_COUNT, ParallelogramGeometry, ParallelogramKinematics, PlatePose, Pose,
};
use rayon::prelude::*;

use crate::ParameterSelection;
use crate::selection::SELECTABLE_PARAMETER_COUNT;
use crate::solver::EvaluationFailed;

/// Points per parallel task (as in `tracking.rs`).
const POINTS_PER_TASK: usize = 32;

/// The state of the rows under non-perfect parallelograms, beside the poses of the tracker.
pub(crate) struct PlateTracking {
    /// The parallelograms of the start geometry: the drawing values (spacings, lever arms) and
    /// the defects that no column selects.
    parallelogram: ParallelogramGeometry,
    /// The model of the last successful trial.
    pub(super) trial_model: Option<ParallelogramKinematics>,
    /// omega of every row at the trial and the accepted iterate.
    pub(super) trial_rotations: Vec<[f64; 3]>,
    accepted_rotations: Vec<[f64; 3]>,
    /// Per row, d(X, Y, Z, theta, omega)/d(selected), 7 rows of n, row-major: the prediction of
    /// the next trial's pose.
    pub(super) state_sensitivities: Vec<f64>,
}

impl PlateTracking {
    /// The tracking of `rows` rows over the unknowns of `selection`, when `nominal` has a
    /// `[parallelogram]` section and some defect is selected or not zero. Perfect
    /// parallelograms with no defect selected keep the plate parallel (omega = 0 exactly:
    /// the orientation equations are linear in omega with g = 0), so the paper's path computes
    /// the same points, with the reflector's constant offset.
    pub(super) fn new(
        nominal: &Geometry,
        selection: &ParameterSelection,
        rows: usize,
    ) -> Option<Self> {
        let parallelogram = nominal.parallelogram?;
        if parallelogram.is_perfect() && !selection.has_defects() {
            return None;
        }
        let parameters = selection.len();
        Some(Self {
            parallelogram,
            trial_model: None,
            trial_rotations: vec![[0.0; 3]; rows],
            accepted_rotations: vec![[0.0; 3]; rows],
            state_sensitivities: vec![0.0; rows * PLATE_STATE_COUNT * parameters],
        })
    }

    /// Moves the start poses (from the paper's FKM, perfect parallelograms) to the solutions
    /// of the closure with the parallelograms of `nominal`, and the points to its reflector,
    /// so that the first trial is judged from where the start geometry puts each row. A row
    /// that does not converge keeps its pose: the first evaluation then reports it.
    pub(super) fn settle(
        &mut self,
        nominal: &Geometry,
        joints: &[Joints],
        poses: &mut [Pose],
        points: &mut [[f64; 3]],
    ) {
        let model = nominal.parallelogram_kinematics();
        poses
            .par_iter_mut()
            .zip(points.par_iter_mut())
            .zip(self.accepted_rotations.par_iter_mut())
            .zip(joints.par_iter())
            .with_min_len(POINTS_PER_TASK)
            .for_each(|(((pose, point), rotation), q)| {
                if let Ok(plate) = model.fkm(q, pose) {
                    *pose = plate.pose;
                    *rotation = plate.rotation;
                    *point = model.reflector_point(&plate);
                }
            });
        self.trial_rotations
            .copy_from_slice(&self.accepted_rotations);
    }

    /// The model of `geometry` (K and the tilts of the unknowns) with the tracker's
    /// parallelograms, their selected defects set from `x`.
    pub(super) fn model(
        &self,
        geometry: &Geometry,
        selection: &ParameterSelection,
        x: &[f64],
    ) -> Result<ParallelogramKinematics, EvaluationFailed> {
        let parallelogram = selection
            .defects_of(&self.parallelogram, x)
            .map_err(|_| EvaluationFailed)?;
        let geometry = geometry
            .with_parallelogram(Some(parallelogram))
            .map_err(|_| EvaluationFailed)?;
        Ok(geometry.parallelogram_kinematics())
    }

    /// Makes the trial (evaluated with `model`) the accepted iterate and writes, per row, the measured point's
    /// sensitivity rows (x, y, z, theta; 4 n per row) into `point_sensitivities`, and the
    /// state's into [`Self::state_sensitivities`]; the first row that fails, with its error.
    pub(super) fn accept(
        &mut self,
        poses: &[Pose],
        joints: &[Joints],
        selection: &ParameterSelection,
        point_sensitivities: &mut [f64],
        model: ParallelogramKinematics,
    ) -> Result<(), (usize, ModelError)> {
        std::mem::swap(&mut self.accepted_rotations, &mut self.trial_rotations);
        self.trial_rotations
            .copy_from_slice(&self.accepted_rotations);
        let n = selection.len();
        let rotations = &self.accepted_rotations;
        let sensitivity = |i: usize, state: &mut [f64], point: &mut [f64]| {
            let plate = PlatePose {
                pose: poses[i],
                rotation: rotations[i],
            };
            state_and_point_rows(&model, &plate, &joints[i], selection, state, point)
        };
        let computed = self
            .state_sensitivities
            .par_chunks_mut(PLATE_STATE_COUNT * n)
            .zip(point_sensitivities.par_chunks_mut(4 * n))
            .with_min_len(POINTS_PER_TASK)
            .enumerate()
            .try_for_each(|(i, (state, point))| sensitivity(i, state, point).map_err(|_| ()));
        if computed.is_err() {
            let (mut state, mut point) = (vec![0.0; PLATE_STATE_COUNT * n], vec![0.0; 4 * n]);
            if let Some(failure) = (0..joints.len())
                .find_map(|i| sensitivity(i, &mut state, &mut point).err().map(|e| (i, e)))
            {
                return Err(failure);
            }
        }
        Ok(())
    }
}

/// The rows of d(X, Y, Z, theta, omega)/d(selected) (7 of n, into `state`) and of the
/// reflector point and theta (4 of n, into `point`) of one row at its plate state.
pub(crate) fn state_and_point_rows(
    model: &ParallelogramKinematics,
    plate: &PlatePose,
    joints: &Joints,
    selection: &ParameterSelection,
    state: &mut [f64],
    point: &mut [f64],
) -> Result<(), ModelError> {
    let n = selection.len();
    let geometry = model.state_sensitivity_geometry(plate, joints)?;
    let defects = model.state_sensitivity_defects(plate, joints)?;
    // The full rows over K, the tilts and the defects, in the order of the selection's
    // indices (SELECTABLE_PARAMETER_COUNT entries).
    let mut full = [[0.0; SELECTABLE_PARAMETER_COUNT]; PLATE_STATE_COUNT];
    for (r, row) in full.iter_mut().enumerate() {
        for c in 0..EXTENDED_PARAMETER_COUNT {
            row[c] = geometry[(r, c)];
        }
        for c in 0..PARALLELOGRAM_PARAMETER_COUNT {
            row[EXTENDED_PARAMETER_COUNT + c] = defects[(r, c)];
        }
    }
    for (r, row) in full.iter().enumerate() {
        selection.project(row, &mut state[r * n..(r + 1) * n]);
    }
    let reflector = model.reflector_jacobian_state();
    let mut row = [0.0; SELECTABLE_PARAMETER_COUNT];
    for a in 0..3 {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..PLATE_STATE_COUNT)
                .map(|r| reflector[(a, r)] * full[r][c])
                .sum();
        }
        selection.project(&row, &mut point[a * n..(a + 1) * n]);
    }
    selection.project(&full[3], &mut point[3 * n..4 * n]);
    Ok(())
}
