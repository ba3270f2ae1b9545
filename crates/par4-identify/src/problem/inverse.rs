//! The inverse (IKM-residual) problem: joint errors of the closed-form IKM at the measured
//! points, with the tracker frame and each point's plate rotation as unknowns.
//!
//! For measurement k with joint readings q_k and tracker point m_k, and chain i,
//!
//! r_{4k+i} = w_i wrap(q_{i,k} - IKM_i(R(phi, gamma, psi) R0 m_k + o, theta_k; K)),
//!
//! where (phi, gamma, psi, o) is the tracker-to-robot transform (a rotation R0 fixed at the
//! start times a Z-Y-X correction, so the parametrisation has no gimbal lock near the start) and
//! theta_k is the plate rotation at point k, which the tracker does not see. The weight w_i is
//! the nominal arm length l_i: w_i dq is the displacement of the arm tip in mm, so the cost is
//! in mm^2 like the distance formulation's. The residuals are closed form: no FKM, no assembly
//! mode, only the IKM branch of `docs/model.md`.
//!
//! With q_i = IKM_i and f_i the closure equation of chain i, f_i(x, q_i, K) = 0 gives the
//! analytic derivatives dq_i/dz = -(df_i/dz) / (df_i/dq_i) for z in x = (X, Y, Z, theta) and K.
//!
//! Each point's four residuals touch the shared unknowns (the selected parameters and the 6
//! frame parameters) and its own theta: a [`BlockSparseProblem`] with one private unknown per
//! point, solved by the block backend of the one Levenberg-Marquardt.

use std::ops::Range;

use faer::MatMut;
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use par4_model::{
    EXTENDED_PARAMETER_COUNT, Geometry, Joints, Kinematics, PARAMETER_COUNT, PARAMETERS_PER_CHAIN,
    Pose, tilt_index, wrap_angle,
};

use super::inverse_parallelogram::{InverseParallelograms, PlateContext, frame_rotation_entries};
use super::point_noise::PointNoise;
use crate::frame::frame_rotation;
use crate::selection::SELECTABLE_PARAMETER_COUNT;
use crate::solver::{BlockSparseProblem, EvaluationFailed};
use crate::{ParameterSelection, RigidTransform};

/// The theta scan: a step of 1 deg over a full turn, then golden-section refinement.
pub(crate) const THETA_SCAN_STEPS: usize = 360;
pub(crate) const THETA_SCAN_STEP: f64 = std::f64::consts::TAU / THETA_SCAN_STEPS as f64;

/// A theta whose Gauss-Newton step is below this (rad, 6e-8 deg) is fitted: the next
/// Levenberg-Marquardt step moves it anyway.
const REFINE_TOLERANCE: f64 = 1e-9;

/// The entries of [`InverseProblem::chain_columns`] past a chain's own 7 parameters.
const H_ENTRY: usize = PARAMETERS_PER_CHAIN;
const TILT_ENTRY: usize = PARAMETERS_PER_CHAIN + 1;

/// Gauss-Newton steps of a point's theta per refinement.
const REFINE_STEPS: usize = 3;

/// The joint readings and turned tracker points of the rows in use, and what the residuals
/// need of the geometry.
#[derive(Clone)]
pub(crate) struct InverseProblem<'a> {
    base: [f64; EXTENDED_PARAMETER_COUNT],
    selection: &'a ParameterSelection,
    /// Per chain, the selected parameters that chain's closure depends on: (column among the
    /// shared unknowns, index within the chain's 7, or [`H_ENTRY`] for h, [`TILT_ENTRY`] for
    /// the chain's tilt).
    chain_columns: [Vec<(usize, usize)>; 4],
    joints: Vec<Joints>,
    /// R0 m_k: the measured points turned by the rotation of the start registration.
    turned: Vec<[f64; 3]>,
    rotation0: Matrix3<f64>,
    weights: [f64; 4],
    /// The parallelograms, when the base geometry's are not perfect or some defect is
    /// selected: then every residual takes the plate's rotation into account
    /// (`inverse_parallelogram.rs`); otherwise the paper's path, which never enters it.
    parallelograms: Option<InverseParallelograms>,
}

/// What every point's evaluation shares at one value of the shared unknowns.
pub(crate) struct InverseContext {
    pub(crate) model: Kinematics,
    /// The frame correction R(phi, gamma, psi) and its three partial derivatives.
    rotation: [Matrix3<f64>; 4],
    origin: Vector3<f64>,
    /// The model with the parallelograms, when the problem has them (boxed: the paper's path
    /// moves contexts by value, and a None box adds one word to them).
    plate: Option<Box<PlateContext>>,
}

impl<'a> InverseProblem<'a> {
    /// The problem over the rows with joint readings `joints` and tracker points `points`,
    /// the unselected parameters taken from `base`, the arm weights from `weights_from`, and
    /// the frame angles measured from the rotation `rotation0` (tracker to robot).
    pub(crate) fn new(
        base: &Geometry,
        weights_from: &Geometry,
        selection: &'a ParameterSelection,
        joints: Vec<Joints>,
        points: &[[f64; 3]],
        rotation0: Matrix3<f64>,
    ) -> Self {
        let chain_columns = std::array::from_fn(|chain| {
            let entry_of = |p: usize| -> Option<usize> {
                if p == PARAMETER_COUNT - 1 {
                    (chain >= 2).then_some(H_ENTRY)
                } else if p >= PARAMETER_COUNT {
                    (p == tilt_index(chain)).then_some(TILT_ENTRY)
                } else {
                    (p / PARAMETERS_PER_CHAIN == chain).then_some(p % PARAMETERS_PER_CHAIN)
                }
            };
            // A tied pair of tilts is one column that both of its chains depend on.
            selection
                .indices()
                .iter()
                .enumerate()
                .filter_map(|(column, &p)| {
                    let tied = selection.tied_index(column).and_then(entry_of);
                    entry_of(p).or(tied).map(|entry| (column, entry))
                })
                .collect()
        });
        Self {
            base: base.to_extended_vector(),
            selection,
            chain_columns,
            joints,
            turned: turn(points, &rotation0),
            rotation0,
            weights: std::array::from_fn(|i| weights_from.chains[i].arm),
            parallelograms: InverseParallelograms::new(base, selection),
        }
    }

    /// The same problem with the parallelograms `parallelograms` whatever their defects (to
    /// compare that path with the paper's).
    #[cfg(test)]
    pub(crate) fn with_parallelograms(mut self, parallelograms: InverseParallelograms) -> Self {
        self.parallelograms = Some(parallelograms);
        self
    }

    /// The same problem over other rows.
    pub(crate) fn with_rows(&self, joints: Vec<Joints>, points: &[[f64; 3]]) -> Self {
        Self {
            joints,
            turned: turn(points, &self.rotation0),
            ..self.clone()
        }
    }

    /// Number of rows (points) in use.
    pub(crate) fn points(&self) -> usize {
        self.joints.len()
    }

    /// The joint readings of point k.
    pub(crate) fn joints(&self, k: usize) -> Joints {
        self.joints[k]
    }

    /// The geometry of the shared unknowns `x`.
    pub(crate) fn geometry(&self, x: &[f64]) -> Option<Geometry> {
        self.selection
            .geometry(&self.base, &x[..self.selection.len()])
            .ok()
    }

    /// The tracker-to-robot transform of the shared unknowns `x`.
    pub(crate) fn transform(&self, x: &[f64]) -> RigidTransform {
        let n = self.selection.len();
        RigidTransform {
            rotation: frame_rotation(x[n], x[n + 1], x[n + 2])[0] * self.rotation0,
            translation: Vector3::new(x[n + 3], x[n + 4], x[n + 5]),
        }
    }

    /// The context at the shared unknowns `x`, or None when they are not a valid geometry.
    pub(crate) fn context_at(&self, x: &[f64]) -> Option<InverseContext> {
        let n = self.selection.len();
        let geometry = self.geometry(x)?;
        let plate = match &self.parallelograms {
            Some(p) => Some(Box::new(p.context(&geometry, self.selection, &x[..n])?)),
            None => None,
        };
        Some(InverseContext {
            model: geometry.kinematics(),
            rotation: frame_rotation(x[n], x[n + 1], x[n + 2]),
            origin: Vector3::new(x[n + 3], x[n + 4], x[n + 5]),
            plate,
        })
    }

    /// B'_0 of point k at plate rotation theta: its robot-frame position, less the turn of
    /// the reflector's lever arm when the plate turns; None when that cannot be evaluated.
    #[inline]
    pub(crate) fn plate_position(
        &self,
        context: &InverseContext,
        theta: f64,
        k: usize,
    ) -> Option<Vector3<f64>> {
        let p = self.position(context, k);
        match &context.plate {
            Some(plate) => plate.plate_position(&p, theta, &self.joints[k]),
            None => Some(p),
        }
    }

    /// The robot-frame position of point k.
    pub(crate) fn position(&self, context: &InverseContext, k: usize) -> Vector3<f64> {
        context.rotation[0] * Vector3::from(self.turned[k]) + context.origin
    }

    /// The 4 residuals of point k at `position` and plate rotation theta.
    pub(crate) fn point_residuals(
        &self,
        context: &InverseContext,
        position: &Vector3<f64>,
        theta: f64,
        k: usize,
    ) -> Option<[f64; 4]> {
        if let Some(plate) = &context.plate {
            return plate.residuals(position, theta, &self.joints[k], &self.weights);
        }
        let q = context
            .model
            .ikm(&Pose::new(position.x, position.y, position.z, theta))
            .ok()?;
        Some(std::array::from_fn(|i| {
            self.weights[i] * wrap_angle(self.joints[k].0[i] - q.0[i])
        }))
    }

    /// Sum of squared residuals of point k at plate rotation theta (infinite when out of
    /// reach).
    pub(crate) fn point_cost(
        &self,
        context: &InverseContext,
        position: &Vector3<f64>,
        theta: f64,
        k: usize,
    ) -> f64 {
        self.point_residuals(context, position, theta, k)
            .map_or(f64::INFINITY, |r| r.iter().map(|e| e * e).sum())
    }

    /// The best plate rotation of point k at `position`: a scan over a full turn, then
    /// golden-section refinement around the best sample. Its cost is infinite when no rotation
    /// puts the point within reach.
    pub(crate) fn best_theta(
        &self,
        context: &InverseContext,
        position: &Vector3<f64>,
        k: usize,
    ) -> (f64, f64) {
        let step = THETA_SCAN_STEP;
        let (mut best, mut best_cost) = (0.0, f64::INFINITY);
        for s in 0..THETA_SCAN_STEPS {
            let theta = -std::f64::consts::PI + s as f64 * step;
            let c = self.point_cost(context, position, theta, k);
            if c < best_cost {
                (best, best_cost) = (theta, c);
            }
        }
        if !best_cost.is_finite() {
            return (best, best_cost);
        }
        let (mut lo, mut hi) = (best - step, best + step);
        let g = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..60 {
            let (a, b) = (hi - g * (hi - lo), lo + g * (hi - lo));
            if self.point_cost(context, position, a, k) < self.point_cost(context, position, b, k) {
                hi = b;
            } else {
                lo = a;
            }
        }
        let refined = 0.5 * (lo + hi);
        let refined_cost = self.point_cost(context, position, refined, k);
        if refined_cost < best_cost {
            (best, best_cost) = (refined, refined_cost);
        }
        (best, best_cost)
    }

    /// The squared length (mm^2) of the displacement of point k's measured position that
    /// would make its joints fit exactly at plate rotation theta (theta free as well): its
    /// misfit in the tracker's units. Joint residuals alone do not compare across poses,
    /// because the same tracker error moves the joints by dq/dx, which grows near the serial
    /// singularities. Infinite for a point that cannot be evaluated.
    pub(crate) fn position_discrepancy(
        &self,
        context: &InverseContext,
        theta: f64,
        k: usize,
    ) -> f64 {
        let p = self.position(context, k);
        if let Some(plate) = &context.plate {
            let Some(d) = plate.linearise(&p, theta, &self.joints[k], &self.weights, false) else {
                return f64::INFINITY;
            };
            let sensitivity =
                Matrix4::from_fn(|i, j| if j < 3 { d.measured[i][j] } else { d.theta[i] });
            return discrepancy(&sensitivity, &Vector4::from(d.residuals));
        }
        let pose = Pose::new(p.x, p.y, p.z, theta);
        let Ok(d) = context.model.ikm_derivatives(&pose) else {
            return f64::INFINITY;
        };
        // Residual change per pose change: -w_i dq_i/dx.
        let sensitivity = Matrix4::from_fn(|i, j| -self.weights[i] * d.dq_dpose[i][j]);
        let residual = Vector4::from_fn(|i, _| {
            self.weights[i] * wrap_angle(self.joints[k].0[i] - d.joints.0[i])
        });
        match sensitivity.lu().solve(&residual) {
            Some(dp) if dp.iter().all(|v| v.is_finite()) => {
                dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2]
            }
            _ => f64::INFINITY,
        }
    }

    /// How the noise of the measured points reaches the joint residuals at the shared unknowns
    /// `x` and plate rotations `thetas`, each point's theta projected out as the Schur
    /// complement eliminates it; None where the IKM cannot be differentiated.
    ///
    /// The residuals of point k move with its measured point by A_k = dr_k/dm_k, which is the
    /// block of the frame's translation columns turned by the frame's rotation; for an
    /// isotropic noise only A_k A_k^T matters, and the rotation drops out of it. With t_k the
    /// theta column and P_k = I - t_k t_k^T / |t_k|^2, the reduced rows are P_k J_k, so the
    /// coupling is sum_k (A_k^T P_k J_k)^T (A_k^T P_k J_k) and the trace sum_k tr(P_k A_k A_k^T).
    pub(crate) fn point_noise(&self, x: &[f64], thetas: &[f64]) -> Option<PointNoise> {
        let context = self.context_at(x)?;
        let ns = self.selection.len() + 6;
        let mut rows = faer::Mat::<f64>::zeros(4, ns);
        let mut reduced = vec![0.0; 4 * ns];
        let mut coupled = vec![0.0; 3 * ns];
        let mut total = PointNoise::zeros(ns);
        for (k, &theta) in thetas.iter().enumerate() {
            let t = match &context.plate {
                Some(plate) => {
                    self.plate_point_jacobian(plate, &context, theta, k, 0, &mut rows.as_mut())?
                }
                None => self.point_jacobian(&context, theta, k, 0, &mut rows.as_mut())?,
            };
            let tt: f64 = t.iter().map(|v| v * v).sum();
            let translation = |i: usize, a: usize| rows[(i, ns - 3 + a)];
            for c in 0..ns {
                let along = if tt > 0.0 {
                    (0..4).map(|i| t[i] * rows[(i, c)]).sum::<f64>() / tt
                } else {
                    0.0
                };
                for i in 0..4 {
                    reduced[i * ns + c] = rows[(i, c)] - t[i] * along;
                }
            }
            for a in 0..3 {
                for c in 0..ns {
                    coupled[a * ns + c] = (0..4)
                        .map(|i| translation(i, a) * reduced[i * ns + c])
                        .sum();
                }
                let norm: f64 = (0..4).map(|i| translation(i, a).powi(2)).sum();
                let along_theta: f64 = (0..4).map(|i| translation(i, a) * t[i]).sum();
                total.trace += norm
                    - if tt > 0.0 {
                        along_theta * along_theta / tt
                    } else {
                        0.0
                    };
            }
            for i in 0..ns {
                for j in 0..ns {
                    total.coupling[i * ns + j] += (0..3)
                        .map(|a| coupled[a * ns + i] * coupled[a * ns + j])
                        .sum::<f64>();
                }
            }
        }
        Some(total)
    }

    /// The Jacobian rows of point k at plate rotation theta: the shared entries of its 4
    /// residuals into rows `4 j..4 j + 4` of `shared` and the theta entries returned.
    #[inline(always)]
    fn point_jacobian(
        &self,
        context: &InverseContext,
        theta: f64,
        k: usize,
        j: usize,
        shared: &mut MatMut<'_, f64>,
    ) -> Option<[f64; 4]> {
        let n = self.selection.len();
        let [_, d_phi, d_gamma, d_psi] = &context.rotation;
        let p = self.position(context, k);
        let d = context
            .model
            .ikm_derivatives(&Pose::new(p.x, p.y, p.z, theta))
            .ok()?;
        let m = Vector3::from(self.turned[k]);
        let frame_columns = [d_phi * m, d_gamma * m, d_psi * m];
        let mut theta_entries = [0.0; 4];
        for i in 0..4 {
            let row = 4 * j + i;
            // dr/dz = -w dq/dz; the other chains' parameters do not move this joint.
            let w = -self.weights[i];
            for column in 0..n {
                shared[(row, column)] = 0.0;
            }
            for &(column, within) in &self.chain_columns[i] {
                let dq = match within {
                    H_ENTRY => d.dq_dh[i],
                    TILT_ENTRY => d.dq_dtilt[i],
                    _ => d.dq_dchain[i][within],
                };
                shared[(row, column)] = w * dq;
            }
            let dx = &d.dq_dpose[i];
            for (a, v) in frame_columns.iter().enumerate() {
                shared[(row, n + a)] = w * (dx[0] * v.x + dx[1] * v.y + dx[2] * v.z);
            }
            // d(R R0 m + o)/do = I.
            for a in 0..3 {
                shared[(row, n + 3 + a)] = w * dx[a];
            }
            theta_entries[i] = w * dx[3];
        }
        Some(theta_entries)
    }

    /// [`Self::point_jacobian`] with the parallelograms. Kept out of line, so that the paper's
    /// path compiles as it did without it.
    #[cold]
    #[inline(never)]
    fn plate_point_jacobian(
        &self,
        plate: &PlateContext,
        context: &InverseContext,
        theta: f64,
        k: usize,
        j: usize,
        shared: &mut MatMut<'_, f64>,
    ) -> Option<[f64; 4]> {
        let n = self.selection.len();
        let p = self.position(context, k);
        let d = plate.linearise(&p, theta, &self.joints[k], &self.weights, true)?;
        let m = Vector3::from(self.turned[k]);
        let mut projected = [0.0; SELECTABLE_PARAMETER_COUNT];
        for i in 0..4 {
            self.selection.project(&d.parameters[i], &mut projected);
            for (column, v) in projected.iter().enumerate().take(n) {
                shared[(4 * j + i, column)] = *v;
            }
        }
        for (a, derivative) in context.rotation[1..].iter().enumerate() {
            let entries = frame_rotation_entries(&d.measured, derivative, &m);
            for (i, v) in entries.iter().enumerate() {
                shared[(4 * j + i, n + a)] = *v;
            }
        }
        for i in 0..4 {
            for a in 0..3 {
                shared[(4 * j + i, n + 3 + a)] = d.measured[i][a];
            }
        }
        Some(d.theta)
    }
}

impl InverseProblem<'_> {
    /// [`BlockSparseProblem::residuals`] with the parallelograms, point by point (out of line,
    /// as [`Self::plate_point_jacobian`]).
    #[cold]
    #[inline(never)]
    fn plate_residuals(
        &self,
        plate: &PlateContext,
        context: &InverseContext,
        blocks: Range<usize>,
        private: &[f64],
        residuals: &mut [f64],
    ) -> Result<(), EvaluationFailed> {
        for ((k, &theta), out) in blocks.zip(private).zip(residuals.chunks_exact_mut(4)) {
            let p = self.position(context, k);
            let r = plate
                .residuals(&p, theta, &self.joints[k], &self.weights)
                .ok_or(EvaluationFailed)?;
            out.copy_from_slice(&r);
        }
        Ok(())
    }

    /// [`BlockSparseProblem::jacobian`] with the parallelograms (out of line, as
    /// [`Self::plate_point_jacobian`]).
    #[cold]
    #[inline(never)]
    fn plate_jacobian(
        &self,
        plate: &PlateContext,
        context: &InverseContext,
        blocks: Range<usize>,
        private: &[f64],
        mut shared: MatMut<'_, f64>,
        private_column: &mut [f64],
    ) -> Result<(), EvaluationFailed> {
        for (j, (k, &theta)) in blocks.zip(private).enumerate() {
            let entries = self
                .plate_point_jacobian(plate, context, theta, k, j, &mut shared)
                .ok_or(EvaluationFailed)?;
            private_column[4 * j..4 * j + 4].copy_from_slice(&entries);
        }
        Ok(())
    }
}

/// The squared length of the position part of the solution of `sensitivity` dp = `residual`
/// (infinite when it has none).
fn discrepancy(sensitivity: &Matrix4<f64>, residual: &Vector4<f64>) -> f64 {
    match sensitivity.lu().solve(residual) {
        Some(dp) if dp.iter().all(|v| v.is_finite()) => {
            dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2]
        }
        _ => f64::INFINITY,
    }
}

fn turn(points: &[[f64; 3]], rotation0: &Matrix3<f64>) -> Vec<[f64; 3]> {
    points
        .iter()
        .map(|p| {
            let t = rotation0 * Vector3::from(*p);
            [t.x, t.y, t.z]
        })
        .collect()
}

impl BlockSparseProblem for InverseProblem<'_> {
    type Context = InverseContext;

    fn shared_count(&self) -> usize {
        self.selection.len() + 6
    }

    fn block_count(&self) -> usize {
        self.joints.len()
    }

    fn rows_per_block(&self) -> usize {
        4
    }

    fn context(&self, shared: &[f64]) -> Result<InverseContext, EvaluationFailed> {
        self.context_at(shared).ok_or(EvaluationFailed)
    }

    /// Through the vectorised batch IKM, a group of points at a time.
    fn residuals(
        &self,
        context: &InverseContext,
        blocks: Range<usize>,
        private: &[f64],
        residuals: &mut [f64],
    ) -> Result<(), EvaluationFailed> {
        if let Some(plate) = &context.plate {
            return self.plate_residuals(plate, context, blocks, private, residuals);
        }
        const GROUP: usize = 32;
        let mut poses = [Pose::new(0.0, 0.0, 0.0, 0.0); GROUP];
        let mut joints = [Joints([0.0; 4]); GROUP];
        let start = blocks.start;
        for (g, (thetas, out)) in private
            .chunks(GROUP)
            .zip(residuals.chunks_mut(4 * GROUP))
            .enumerate()
        {
            let first = start + g * GROUP;
            for (j, (pose, &theta)) in poses.iter_mut().zip(thetas).enumerate() {
                let p = self.position(context, first + j);
                *pose = Pose::new(p.x, p.y, p.z, theta);
            }
            let count = thetas.len();
            context
                .model
                .ikm_batch(&poses[..count], &mut joints[..count])
                .map_err(|_| EvaluationFailed)?;
            for (j, (q, r)) in joints[..count]
                .iter()
                .zip(out.chunks_exact_mut(4))
                .enumerate()
            {
                let measured = &self.joints[first + j].0;
                for i in 0..4 {
                    r[i] = self.weights[i] * wrap_angle(measured[i] - q.0[i]);
                }
            }
        }
        Ok(())
    }

    fn jacobian(
        &self,
        context: &InverseContext,
        blocks: Range<usize>,
        private: &[f64],
        mut shared: MatMut<'_, f64>,
        private_column: &mut [f64],
    ) -> Result<(), EvaluationFailed> {
        if let Some(plate) = &context.plate {
            return self.plate_jacobian(plate, context, blocks, private, shared, private_column);
        }
        for (j, (k, &theta)) in blocks.zip(private).enumerate() {
            let entries = self
                .point_jacobian(context, theta, k, j, &mut shared)
                .ok_or(EvaluationFailed)?;
            private_column[4 * j..4 * j + 4].copy_from_slice(&entries);
        }
        Ok(())
    }

    /// Up to two one-dimensional Gauss-Newton steps on each theta, each kept only when it
    /// lowers that point's cost. With K far off, the thetas and K are coupled along a long
    /// curved valley in which the joint step crawls; fitting the thetas out of it (as variable
    /// projection does) leaves the joint step the shared unknowns to move.
    fn refine_private(
        &self,
        context: &InverseContext,
        blocks: Range<usize>,
        private: &mut [f64],
        residuals: &mut [f64],
    ) {
        let cost = |v: &[f64]| v.iter().map(|e| e * e).sum::<f64>();
        for ((k, theta), res) in blocks.zip(private).zip(residuals.chunks_exact_mut(4)) {
            let p = self.position(context, k);
            for _ in 0..REFINE_STEPS {
                let slope: [f64; 4] = if let Some(plate) = &context.plate {
                    let Some(d) =
                        plate.linearise(&p, *theta, &self.joints[k], &self.weights, false)
                    else {
                        break;
                    };
                    d.theta
                } else {
                    let Ok(d) = context
                        .model
                        .ikm_derivatives(&Pose::new(p.x, p.y, p.z, *theta))
                    else {
                        break;
                    };
                    std::array::from_fn(|i| -self.weights[i] * d.dq_dpose[i][3])
                };
                let curvature = cost(&slope);
                if !(curvature > 0.0) {
                    break;
                }
                let delta = -(0..4).map(|i| slope[i] * res[i]).sum::<f64>() / curvature;
                let mut fraction = 1.0;
                let mut moved = false;
                for _ in 0..4 {
                    let trial = *theta + fraction * delta;
                    if let Some(v) = self.point_residuals(context, &p, trial, k)
                        && cost(&v) < cost(res)
                    {
                        *theta = trial;
                        res.copy_from_slice(&v);
                        moved = true;
                        break;
                    }
                    fraction *= 0.5;
                }
                if !moved || delta.abs() < REFINE_TOLERANCE {
                    break;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;
    use proptest::prelude::*;

    /// The names of a selection over the tilts: the tied pairs with the paper's 22, or the four
    /// free tilts with every parameter of K but P0.
    fn selection(free: bool) -> ParameterSelection {
        if free {
            let names: Vec<&str> = par4_model::EXTENDED_PARAMETER_NAMES
                .iter()
                .copied()
                .filter(|n| !["xp0", "yp0", "zp0"].contains(n))
                .collect();
            ParameterSelection::from_names(&names).unwrap()
        } else {
            ParameterSelection::extended_default()
        }
    }

    fn poses() -> Vec<Pose> {
        (0..6)
            .map(|k| {
                let t = k as f64;
                Pose::from_degrees(
                    120.0 * (0.9 * t).sin(),
                    -50.0 + 110.0 * (1.3 * t).cos(),
                    -450.0 + 60.0 * (0.5 * t).sin(),
                    20.0 * (1.1 * t).sin(),
                )
            })
            .collect()
    }

    /// The residuals and the Jacobian (shared columns, theta column) of `problem` at
    /// (`shared`, `thetas`).
    fn linearised(
        problem: &InverseProblem<'_>,
        shared: &[f64],
        thetas: &[f64],
    ) -> (Vec<f64>, Mat<f64>, Vec<f64>) {
        let m = 4 * thetas.len();
        let context = problem.context(shared).unwrap();
        let mut r = vec![0.0; m];
        problem
            .residuals(&context, 0..thetas.len(), thetas, &mut r)
            .unwrap();
        let mut jacobian = Mat::<f64>::zeros(m, shared.len());
        let mut private_column = vec![0.0; m];
        problem
            .jacobian(
                &context,
                0..thetas.len(),
                thetas,
                jacobian.as_mut(),
                &mut private_column,
            )
            .unwrap();
        (r, jacobian, private_column)
    }

    /// The Jacobian of `problem` over the shared unknowns (the selection's, then the frame's
    /// six: three angles, three lengths) and the plate rotations at (`shared`, `thetas`),
    /// against central differences of its residuals.
    fn check_jacobian(
        problem: &InverseProblem<'_>,
        selection: &ParameterSelection,
        shared: &[f64],
        thetas: &[f64],
    ) -> Result<(), TestCaseError> {
        let (_, jacobian, private_column) = linearised(problem, shared, thetas);
        let (m, n) = (4 * thetas.len(), shared.len());
        let residuals_at = |shared: &[f64], thetas: &[f64]| {
            let context = problem.context(shared).unwrap();
            let mut r = vec![0.0; m];
            problem
                .residuals(&context, 0..thetas.len(), thetas, &mut r)
                .unwrap();
            r
        };
        let kinds = selection.kinds();
        for c in 0..n {
            let angle = if c < selection.len() {
                kinds[c] == par4_model::ParameterKind::Angle
            } else {
                c < selection.len() + 3
            };
            let step = if angle { 1e-6 } else { 1e-4 };
            let (mut plus, mut minus) = (shared.to_vec(), shared.to_vec());
            plus[c] += step;
            minus[c] -= step;
            let (rp, rm) = (residuals_at(&plus, thetas), residuals_at(&minus, thetas));
            let name = if c < selection.len() {
                selection.names()[c]
            } else {
                "frame"
            };
            for row in 0..m {
                let fd = (rp[row] - rm[row]) / (2.0 * step);
                let analytic = jacobian[(row, c)];
                prop_assert!(
                    (fd - analytic).abs() <= 1e-6 * analytic.abs().max(1.0),
                    "row {row}, column {c} ({name}): {analytic} vs {fd}"
                );
            }
        }
        for k in 0..thetas.len() {
            let step = 1e-6;
            let (mut plus, mut minus) = (thetas.to_vec(), thetas.to_vec());
            plus[k] += step;
            minus[k] -= step;
            let (rp, rm) = (residuals_at(shared, &plus), residuals_at(shared, &minus));
            for i in 0..4 {
                let row = 4 * k + i;
                let fd = (rp[row] - rm[row]) / (2.0 * step);
                prop_assert!(
                    (fd - private_column[row]).abs() <= 1e-6 * fd.abs().max(1.0),
                    "theta {k}, chain {i}: {} vs {fd}",
                    private_column[row]
                );
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

        /// The inverse problem's Jacobian over the shared unknowns (tilts included) and the
        /// plate rotations against central differences of its residuals.
        #[test]
        fn inverse_jacobian_over_the_tilts_matches_finite_differences(
            tilts in proptest::array::uniform4(-1.0f64..1.0),
            offset in -5.0f64..5.0,
            free in any::<bool>(),
        ) {
            let mut truth = Geometry::par4_nominal();
            truth.chains[1].arm += offset;
            truth.chains[3].q_offset += 0.01 * offset.to_radians();
            for (chain, t) in truth.chains.iter_mut().zip(tilts) {
                chain.tilt = t.to_radians();
            }
            if !free {
                // The tied pairs linearise at tilts they can represent.
                truth.chains[2].tilt = truth.chains[0].tilt;
                truth.chains[3].tilt = truth.chains[1].tilt;
            }
            let model = truth.kinematics();
            let poses = poses();
            let joints: Vec<Joints> = poses.iter().map(|p| model.ikm(p).unwrap()).collect();
            let points: Vec<[f64; 3]> = poses.iter().map(|p| p.position()).collect();
            let selection = selection(free);
            let problem = InverseProblem::new(
                &truth, &truth, &selection, joints, &points, Matrix3::identity(),
            );
            let mut shared = selection.extract(&truth);
            // Off the solution, so that the residuals are not zero.
            shared.extend_from_slice(&[0.002, -0.001, 0.003, 0.4, -0.3, 0.2]);
            let thetas: Vec<f64> = poses.iter().map(|p| p.theta + 0.01).collect();
            check_jacobian(&problem, &selection, &shared, &thetas)?;
        }
    }

    /// The residuals with the parallelograms (`inverse_parallelogram.rs`): their Jacobian
    /// against finite differences, and the paper's path reproduced at perfect parallelograms.
    mod parallelograms {
        use super::super::*;
        use super::{check_jacobian, linearised, poses};
        use crate::problem::inverse_parallelogram::InverseParallelograms;
        use par4_model::{
            PARALLELOGRAM_PARAMETER_COUNT, PARALLELOGRAM_PARAMETER_NAMES, ParallelogramGeometry,
            ParameterKind, parallelogram_parameter_kind,
        };
        use proptest::prelude::*;

        /// Spacings of 60 mm, plate joints and a reflector offset as on a drawing, and `defects`
        /// (mm, rad).
        fn parallelograms(defects: &[f64]) -> ParallelogramGeometry {
            let mut p = ParallelogramGeometry::perfect(60.0);
            p.reflector = [10.0, 50.0, 30.0];
            let joints = [
                [-40.0, 0.0, 5.0],
                [0.0, -40.0, 0.0],
                [40.0, 10.0, 0.0],
                [0.0, 40.0, -5.0],
            ];
            for (chain, s) in p.chains.iter_mut().zip(joints) {
                chain.plate_joint = s;
            }
            p.with_defect_vector(defects).unwrap()
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

            /// The inverse problem's Jacobian with the parallelograms, over K, the tied tilts, the
            /// 24 defects, the frame and the plate rotations, against central differences of its
            /// residuals, at a robot with defects and tilts, off the solution.
            #[test]
            fn defect_inverse_jacobian_matches_finite_differences(
                defects in proptest::collection::vec(-1.0f64..1.0, PARALLELOGRAM_PARAMETER_COUNT),
                size in 0.01f64..0.3,
                tilts in proptest::array::uniform2(-0.5f64..0.5),
                offset in -5.0f64..5.0,
            ) {
                let defects: Vec<f64> = defects
                    .iter()
                    .enumerate()
                    .map(|(k, v)| match parallelogram_parameter_kind(k) {
                        ParameterKind::Length => size * v,
                        ParameterKind::Angle => (size * v).to_radians(),
                    })
                    .collect();
                let mut truth = Geometry::par4_nominal();
                truth.chains[1].arm += offset;
                truth.chains[3].q_offset += 0.01 * offset.to_radians();
                for (chain, t) in truth.chains.iter_mut().zip([tilts[0], tilts[1], tilts[0], tilts[1]]) {
                    chain.tilt = t.to_radians();
                }
                let truth = truth.with_parallelogram(Some(parallelograms(&defects))).unwrap();
                let model = truth.parallelogram_kinematics();
                let poses = poses();
                let mut joints = Vec::new();
                for p in &poses {
                    let found = model.ikm(p);
                    prop_assume!(found.is_ok());
                    joints.push(found.unwrap().0);
                }
                let points: Vec<[f64; 3]> = poses.iter().map(|p| p.position()).collect();
                let mut names = ParameterSelection::extended_default().names();
                names.push("defects");
                let selection = ParameterSelection::from_names(&names).unwrap();
                let problem = InverseProblem::new(
                    &truth, &truth, &selection, joints, &points, Matrix3::identity(),
                );
                let mut shared = selection.extract(&truth);
                shared.extend_from_slice(&[0.002, -0.001, 0.003, 0.4, -0.3, 0.2]);
                let thetas: Vec<f64> = poses.iter().map(|p| p.theta + 0.01).collect();
                check_jacobian(&problem, &selection, &shared, &thetas)?;
            }
        }

        /// The defect model's path with perfect parallelograms (lever arms and reflector offset
        /// included) and no defect selected gives the paper path's residuals, Jacobian and
        /// position discrepancies to 1e-12: omega is zero and so are its derivatives.
        #[test]
        fn perfect_parallelograms_give_the_papers_inverse_residuals() {
            let mut truth = Geometry::par4_nominal();
            truth.chains[1].arm += 1.5;
            truth.chains[0].tilt = 0.2f64.to_radians();
            truth.chains[2].tilt = 0.2f64.to_radians();
            let perfect = parallelograms(&[0.0; PARALLELOGRAM_PARAMETER_COUNT]);
            let truth = truth.with_parallelogram(Some(perfect)).unwrap();
            let poses = poses();
            let model = truth.kinematics();
            let joints: Vec<Joints> = poses.iter().map(|p| model.ikm(p).unwrap()).collect();
            let points: Vec<[f64; 3]> = poses.iter().map(|p| p.position()).collect();
            let selection = ParameterSelection::extended_default();
            let paper = InverseProblem::new(
                &truth,
                &truth,
                &selection,
                joints,
                &points,
                Matrix3::identity(),
            );
            let plate = paper
                .clone()
                .with_parallelograms(InverseParallelograms::always(perfect));
            let mut shared = selection.extract(&truth);
            shared.extend_from_slice(&[0.002, -0.001, 0.003, 0.4, -0.3, 0.2]);
            let thetas: Vec<f64> = poses.iter().map(|p| p.theta + 0.01).collect();
            let (r0, j0, t0) = linearised(&paper, &shared, &thetas);
            let (r1, j1, t1) = linearised(&plate, &shared, &thetas);
            let worst = |a: &[f64], b: &[f64]| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max)
            };
            let jacobian_worst = (0..j0.nrows())
                .flat_map(|r| (0..j0.ncols()).map(move |c| (r, c)))
                .map(|(r, c)| (j0[(r, c)] - j1[(r, c)]).abs())
                .fold(0.0, f64::max);
            let (c0, c1) = (
                paper.context(&shared).unwrap(),
                plate.context(&shared).unwrap(),
            );
            let d0: Vec<f64> = (0..thetas.len())
                .map(|k| paper.position_discrepancy(&c0, thetas[k], k))
                .collect();
            let d1: Vec<f64> = (0..thetas.len())
                .map(|k| plate.position_discrepancy(&c1, thetas[k], k))
                .collect();
            let largest = r0.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(largest > 1e-3, "off the solution: {largest}");
            assert!(worst(&r0, &r1) <= 1e-12, "residuals {}", worst(&r0, &r1));
            assert!(jacobian_worst <= 1e-12, "Jacobian {jacobian_worst}");
            assert!(worst(&t0, &t1) <= 1e-12, "theta column {}", worst(&t0, &t1));
            assert!(
                worst(&d0, &d1) <= 1e-12,
                "discrepancies {}",
                worst(&d0, &d1)
            );
            // The defects' own columns are not zero there: omega reacts to them.
            let mut names = selection.names();
            names.extend(PARALLELOGRAM_PARAMETER_NAMES);
            let with_defects = ParameterSelection::from_names(&names).unwrap();
            let problem = InverseProblem::new(
                &truth,
                &truth,
                &with_defects,
                (0..poses.len()).map(|k| paper.joints(k)).collect(),
                &points,
                Matrix3::identity(),
            );
            let mut x = with_defects.extract(&truth);
            x.extend_from_slice(&shared[selection.len()..]);
            let (r2, j2, _) = linearised(&problem, &x, &thetas);
            assert!(worst(&r0, &r2) <= 1e-12);
            let smallest_defect_column = (selection.len()..with_defects.len())
                .map(|c| {
                    (0..j2.nrows())
                        .map(|r| j2[(r, c)].abs())
                        .fold(0.0, f64::max)
                })
                .fold(f64::INFINITY, f64::min);
            assert!(smallest_defect_column > 1e-3, "{smallest_defect_column}");
        }
    }
}
