//! The inverse (IKM-residual) formulation: joint errors of the closed-form IKM at the measured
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
//! With d = IKM_i and f_i the closure equation of chain i, f_i(x, d(x, K), K) = 0 gives the
//! analytic derivatives dd/dz = -(df_i/dz) / (df_i/dq_i) for z in x = (X, Y, Z, theta) and K.
//!
//! The Jacobian is block sparse: the 4 rows of a point touch the shared columns (the selected
//! parameters and the 6 frame parameters) and their own theta column. Levenberg-Marquardt
//! eliminates the thetas from the damped normal equations (a Schur complement: a diagonal block
//! per point), so a step costs O(points x shared^2) and memory O(points x shared). The same
//! damped system can be solved by faer's sparse Cholesky instead ([`LinearSolver`]), which is
//! slower (`docs/performance.md`) and kept as an independent check.

use faer::Mat;
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use par4_model::{Geometry, Joints, PARAMETER_COUNT, Pose};
use rayon::prelude::*;

use crate::identifiability::{ColumnInfo, Identifiability, Uncertainty, analyse_information};
use crate::identify::{IdentifyOptions, ResidualStats};
use crate::positions::frame_rotation;
use crate::solver::{LmReport, Termination, sum_of_squares};
use crate::{IdentifyError, ParameterSelection, RigidTransform, register_points};

/// How the damped normal equations of the inverse formulation are solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinearSolver {
    /// Eliminate the per-point thetas (a Schur complement) and solve the dense shared block.
    #[default]
    Schur,
    /// faer's sparse Cholesky of the whole damped normal matrix (AMD ordering).
    SparseCholesky,
}

/// A measurement left out of the inverse stage, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcludedRow {
    /// Row index in the campaign.
    pub index: usize,
    /// Its identifier, if the data has one.
    pub id: Option<String>,
    /// Why it could not be used.
    pub reason: String,
}

/// The outcome of the inverse formulation.
#[derive(Debug, Clone)]
pub struct InverseIdentification {
    /// The starting geometry.
    pub nominal: Geometry,
    /// The identified geometry.
    pub geometry: Geometry,
    /// The identified parameters.
    pub selection: ParameterSelection,
    /// The tracker-to-robot transform: robot point = `frame.apply(tracker point)`.
    pub frame: RigidTransform,
    /// Rows used, in order; `poses[j]` and `thetas[j]` belong to `used_rows[j]`.
    pub used_rows: Vec<usize>,
    /// Rows left out, with the reason (never dropped silently).
    pub excluded: Vec<ExcludedRow>,
    /// The model poses of the used rows: the registered tracker point and its theta.
    pub poses: Vec<Pose>,
    /// Arm-weighted joint residuals w_i (q - IKM) (mm) at the start, all chains together.
    pub before: ResidualStats,
    /// The same at the solution.
    pub after: ResidualStats,
    /// The residuals at the solution, four per used row (mm).
    pub residuals: Vec<f64>,
    /// Identifiability of the shared unknowns (selected parameters, then the 6 frame
    /// parameters) at the start, after eliminating the thetas.
    pub identifiability_before: Identifiability,
    /// The same at the solution.
    pub identifiability_after: Identifiability,
    /// Standard deviations and correlations of the shared unknowns at the solution.
    pub uncertainty: Uncertainty,
    /// The solver's report (its rank is the rank of the reduced system).
    pub report: LmReport,
    /// How the damped systems were solved.
    pub linear_solver: LinearSolver,
    /// Thetas moved by the global scan after convergence (each move resumes the solve).
    pub reseated_thetas: usize,
}

/// Iterations per round of the solve between theta scans.
const ROUND_ITERATIONS: usize = 25;

/// The theta scan: a step of 1 deg over a full turn, then golden-section refinement.
const THETA_SCAN_STEPS: usize = 360;
const THETA_SCAN_STEP: f64 = std::f64::consts::TAU / THETA_SCAN_STEPS as f64;

/// Points whose fit is worse than this many times the median point's are scanned.
const OUTLIER_RATIO: f64 = 25.0;

/// A row whose position discrepancy (the squared displacement of its measured point that would
/// make it fit) exceeds this many times the median row's is a misfit: solved again, and
/// left out as a blunder if it stays one. Ten times the median length: near the parallel
/// singularities the remaining errors of K reach 5 times it on sound rows.
const MISFIT_RATIO: f64 = 100.0;

/// A theta whose Gauss-Newton step is below this (rad, 6e-8 deg) is fitted: the next
/// Levenberg-Marquardt step moves it anyway.
const POLISH_TOLERANCE: f64 = 1e-9;

/// A theta moves only when its fit improves this much: far more than the refinement's
/// rounding, and enough that a point which already fits is never touched.
const RESEAT_GAIN: f64 = 0.25;

impl InverseIdentification {
    /// The FKM of every row under the identified geometry, each started from its registered
    /// tracker point and theta (so it lands in the assembly mode the measurement saw); rows
    /// left out start cold. Fails on the first row that cannot be assembled, naming it.
    pub fn assemble(
        &self,
        joints: &[Joints],
        ids: &[Option<String>],
    ) -> Result<Vec<Pose>, IdentifyError> {
        self.assemble_each(joints)
            .into_iter()
            .enumerate()
            .map(|(k, pose)| {
                pose.map_err(|source| IdentifyError::Model {
                    index: k,
                    id: ids.get(k).cloned().flatten(),
                    source,
                })
            })
            .collect()
    }

    /// [`Self::assemble`] row by row: the pose of each row, or why the identified geometry
    /// cannot assemble it.
    pub fn assemble_each(&self, joints: &[Joints]) -> Vec<Result<Pose, par4_model::ModelError>> {
        let model = self.geometry.kinematics();
        let mut guesses: Vec<Option<Pose>> = vec![None; joints.len()];
        for (j, &k) in self.used_rows.iter().enumerate() {
            if let Some(slot) = guesses.get_mut(k) {
                *slot = Some(self.poses[j]);
            }
        }
        joints
            .par_iter()
            .zip(guesses)
            .with_min_len(64)
            .map(|(q, guess)| guess.map_or_else(|| model.fkm_cold(q), |guess| model.fkm(q, &guess)))
            .collect()
    }
}

/// Weights w_i (mm/rad): the nominal arm lengths.
fn chain_weights(nominal: &Geometry) -> [f64; 4] {
    std::array::from_fn(|i| nominal.chains[i].arm)
}

/// Points per parallel task: large enough that a task's private n x n accumulator is cheap
/// next to its points, small enough that both cores get work at a few thousand points.
const CHUNK: usize = 256;

/// The problem: fixed data and the current linearisation.
#[derive(Clone)]
struct InverseProblem<'a> {
    base: [f64; PARAMETER_COUNT],
    selection: &'a ParameterSelection,
    joints: Vec<Joints>,
    points: Vec<[f64; 3]>,
    rotation0: Matrix3<f64>,
    weights: [f64; 4],
    /// Shared unknowns: selected parameters then frame (phi, gamma, psi, ox, oy, oz).
    shared: usize,
}

/// Everything a Levenberg-Marquardt step needs, accumulated at one iterate.
struct Normal {
    /// Shared-shared block of J^T J (shared x shared, row-major, full).
    hss: Vec<f64>,
    /// Shared part of J^T r.
    gs: Vec<f64>,
    /// Per point: J_s^T j_theta (shared entries each).
    hst: Vec<f64>,
    /// Per point: j_theta^T j_theta.
    htt: Vec<f64>,
    /// Per point: j_theta^T r.
    gt: Vec<f64>,
}

impl Normal {
    fn new(shared: usize, points: usize) -> Self {
        Self {
            hss: vec![0.0; shared * shared],
            gs: vec![0.0; shared],
            hst: vec![0.0; shared * points],
            htt: vec![0.0; points],
            gt: vec![0.0; points],
        }
    }
}

impl InverseProblem<'_> {
    fn geometry(&self, x: &[f64]) -> Option<Geometry> {
        Geometry::from_vector(
            &self
                .selection
                .insert(&self.base, &x[..self.selection.len()]),
        )
        .ok()
    }

    fn frame(&self, x: &[f64]) -> [Matrix3<f64>; 4] {
        let n = self.selection.len();
        frame_rotation(x[n], x[n + 1], x[n + 2])
    }

    fn origin(&self, x: &[f64]) -> Vector3<f64> {
        let n = self.selection.len();
        Vector3::new(x[n + 3], x[n + 4], x[n + 5])
    }

    /// The robot-frame pose of point k under the unknowns x.
    fn pose(&self, x: &[f64], r: &Matrix3<f64>, origin: &Vector3<f64>, k: usize) -> Pose {
        let seen = r * (self.rotation0 * Vector3::from(self.points[k])) + origin;
        Pose::new(seen.x, seen.y, seen.z, x[self.shared + k])
    }

    /// Residuals into `out` (4 per point); None when some point is unreachable.
    fn residuals(&self, x: &[f64], out: &mut [f64]) -> Option<()> {
        let geometry = self.geometry(x)?;
        let model = geometry.kinematics();
        let [r, ..] = self.frame(x);
        let origin = self.origin(x);
        let ok = out.par_chunks_mut(4 * CHUNK).enumerate().all(|(c, block)| {
            block.chunks_exact_mut(4).enumerate().all(|(j, res)| {
                let k = c * CHUNK + j;
                let Ok(q) = model.ikm(&self.pose(x, &r, &origin, k)) else {
                    return false;
                };
                for i in 0..4 {
                    res[i] = self.weights[i] * wrap(self.joints[k].0[i] - q.0[i]);
                }
                res.iter().all(|v| v.is_finite())
            })
        });
        ok.then_some(())
    }

    /// The normal equations at x, whose residuals are `residuals`. None when a derivative is
    /// not finite (a point at a serial singularity of some chain).
    fn normal_equations(&self, x: &[f64], residuals: &[f64], normal: &mut Normal) -> Option<()> {
        let geometry = self.geometry(x)?;
        let model = geometry.kinematics();
        let frame = self.frame(x);
        let ns = self.shared;
        let partials: Option<Vec<(Vec<f64>, Vec<f64>)>> = normal
            .hst
            .par_chunks_mut(ns * CHUNK)
            .zip(normal.htt.par_chunks_mut(CHUNK))
            .zip(normal.gt.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(c, ((hst, htt), gt))| {
                let len = htt.len();
                // The chunk's shared Jacobian block and residuals, so that its share of J^T J
                // is one matrix product (the rank-one updates it replaces were most of the
                // time of an iteration).
                let mut block = Mat::<f64>::zeros(4 * len, ns);
                let mut block_residuals = Mat::<f64>::zeros(4 * len, 1);
                let mut rows = vec![0.0; 4 * ns];
                for j in 0..len {
                    let k = c * CHUNK + j;
                    let theta_entries = self.point_jacobian(&model, &frame, x, k, &mut rows)?;
                    let hst = &mut hst[j * ns..(j + 1) * ns];
                    hst.fill(0.0);
                    htt[j] = 0.0;
                    gt[j] = 0.0;
                    for i in 0..4 {
                        let row = &rows[i * ns..(i + 1) * ns];
                        let theta_entry = theta_entries[i];
                        let res = residuals[4 * k + i];
                        for (a, &ra) in row.iter().enumerate() {
                            block[(4 * j + i, a)] = ra;
                            hst[a] += ra * theta_entry;
                        }
                        block_residuals[(4 * j + i, 0)] = res;
                        htt[j] += theta_entry * theta_entry;
                        gt[j] += theta_entry * res;
                    }
                }
                let hss = transpose_times(block.as_ref(), block.as_ref());
                let gs = transpose_times(block.as_ref(), block_residuals.as_ref());
                let hss: Vec<f64> = (0..ns * ns).map(|e| hss[(e / ns, e % ns)]).collect();
                let gs: Vec<f64> = (0..ns).map(|a| gs[(a, 0)]).collect();
                Some((hss, gs))
            })
            .collect();
        // Summed in chunk order, so the result does not depend on the thread count.
        normal.hss.fill(0.0);
        normal.gs.fill(0.0);
        for (hss, gs) in partials? {
            for (a, v) in normal.hss.iter_mut().zip(&hss) {
                *a += v;
            }
            for (a, v) in normal.gs.iter_mut().zip(&gs) {
                *a += v;
            }
        }
        Some(())
    }
}

impl InverseProblem<'_> {
    /// Sum of squared residuals of point k at plate rotation theta (infinite when unreachable).
    fn point_cost(
        &self,
        model: &par4_model::Kinematics,
        position: &Vector3<f64>,
        theta: f64,
        k: usize,
    ) -> f64 {
        match model.ikm(&Pose::new(position.x, position.y, position.z, theta)) {
            Ok(q) => (0..4)
                .map(|i| (self.weights[i] * wrap(self.joints[k].0[i] - q.0[i])).powi(2))
                .sum(),
            Err(_) => f64::INFINITY,
        }
    }

    /// The 4 residuals of point k at `position` and plate rotation theta under `model`.
    fn point_residuals(
        &self,
        model: &par4_model::Kinematics,
        position: &Vector3<f64>,
        theta: f64,
        k: usize,
    ) -> Option<[f64; 4]> {
        let q = model
            .ikm(&Pose::new(position.x, position.y, position.z, theta))
            .ok()?;
        Some(std::array::from_fn(|i| {
            self.weights[i] * wrap(self.joints[k].0[i] - q.0[i])
        }))
    }

    /// Per point, the squared length (mm^2) of the displacement of its measured position that
    /// would make its joints fit exactly at x (with theta free as well): its misfit in the
    /// tracker's units. Joint residuals alone do not compare across poses, because the same
    /// tracker error moves the joints by dq/dx, which grows near the serial singularities.
    /// Infinite for a point that cannot be evaluated.
    fn position_discrepancies(&self, x: &[f64]) -> Vec<f64> {
        let Some(geometry) = self.geometry(x) else {
            return vec![f64::INFINITY; self.points.len()];
        };
        let model = geometry.kinematics();
        let [r, ..] = self.frame(x);
        let origin = self.origin(x);
        (0..self.points.len())
            .into_par_iter()
            .with_min_len(64)
            .map(|k| {
                let pose = self.pose(x, &r, &origin, k);
                let Ok(q) = model.ikm(&pose) else {
                    return f64::INFINITY;
                };
                let dfdx = model.closure_jacobian_pose(&pose, &q);
                let dfdq = model.closure_jacobian_joints(&pose, &q);
                // Residual change per pose change: w_i dIKM_i/dp = -w_i (df_i/dp) / (df_i/dq_i).
                let sensitivity =
                    Matrix4::from_fn(|i, j| -self.weights[i] * dfdx[(i, j)] / dfdq[i]);
                let residual =
                    Vector4::from_fn(|i, _| self.weights[i] * wrap(self.joints[k].0[i] - q.0[i]));
                match sensitivity.lu().solve(&residual) {
                    Some(dp) if dp.iter().all(|v| v.is_finite()) => {
                        dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2]
                    }
                    _ => f64::INFINITY,
                }
            })
            .collect()
    }

    /// Moves each theta to the best fit of its own point for the shared unknowns of x (a few
    /// one-dimensional Gauss-Newton steps, each kept only when it lowers that point's cost),
    /// updating `residuals`. With K far off, the thetas and K are coupled along a long curved
    /// valley in which the joint step crawls; fitting the thetas out of it (as variable
    /// projection does) leaves the joint step the shared unknowns to move.
    fn polish_thetas(&self, x: &mut [f64], residuals: &mut [f64]) {
        let Some(geometry) = self.geometry(x) else {
            return;
        };
        let model = geometry.kinematics();
        let [r, ..] = self.frame(x);
        let origin = self.origin(x);
        let ns = self.shared;
        let rotation0 = self.rotation0;
        let cost = |v: &[f64; 4]| v.iter().map(|e| e * e).sum::<f64>();
        x[ns..]
            .par_iter_mut()
            .zip(residuals.par_chunks_mut(4))
            .enumerate()
            .with_min_len(64)
            .for_each(|(k, (theta, res))| {
                let position = r * (rotation0 * Vector3::from(self.points[k])) + origin;
                let mut current: [f64; 4] = [res[0], res[1], res[2], res[3]];
                for _ in 0..3 {
                    let h = 1e-7;
                    let Some(ahead) = self.point_residuals(&model, &position, *theta + h, k) else {
                        break;
                    };
                    let slope: [f64; 4] = std::array::from_fn(|i| (ahead[i] - current[i]) / h);
                    let curvature = cost(&slope);
                    if !(curvature > 0.0) {
                        break;
                    }
                    let delta = -(0..4).map(|i| slope[i] * current[i]).sum::<f64>() / curvature;
                    let mut fraction = 1.0;
                    let mut moved = false;
                    for _ in 0..4 {
                        let trial = *theta + fraction * delta;
                        if let Some(v) = self.point_residuals(&model, &position, trial, k)
                            && cost(&v) < cost(&current)
                        {
                            (*theta, current, moved) = (trial, v, true);
                            break;
                        }
                        fraction *= 0.5;
                    }
                    if !moved || delta.abs() < POLISH_TOLERANCE {
                        break;
                    }
                }
                res.copy_from_slice(&current);
            });
    }

    /// The best plate rotation of point k at `position` under `model`: a scan over a full
    /// turn, then golden-section refinement around the best sample. Its cost is infinite when
    /// no rotation puts the point within reach.
    fn best_theta(
        &self,
        model: &par4_model::Kinematics,
        position: &Vector3<f64>,
        k: usize,
    ) -> (f64, f64) {
        let step = THETA_SCAN_STEP;
        let (mut best, mut best_cost) = (0.0, f64::INFINITY);
        for s in 0..THETA_SCAN_STEPS {
            let theta = -std::f64::consts::PI + s as f64 * step;
            let c = self.point_cost(model, position, theta, k);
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
            if self.point_cost(model, position, a, k) < self.point_cost(model, position, b, k) {
                hi = b;
            } else {
                lo = a;
            }
        }
        let refined = 0.5 * (lo + hi);
        let refined_cost = self.point_cost(model, position, refined, k);
        if refined_cost < best_cost {
            (best, best_cost) = (refined, refined_cost);
        }
        (best, best_cost)
    }

    /// Scans every theta over a full turn at the current K and frame and moves those whose
    /// best fit is much better than their current one. Returns how many moved.
    fn reseat_thetas(&self, x: &mut [f64]) -> usize {
        let Some(geometry) = self.geometry(x) else {
            return 0;
        };
        let model = geometry.kinematics();
        let [r, ..] = self.frame(x);
        let origin = self.origin(x);
        let ns = self.shared;
        let rotation0 = self.rotation0;
        let position = |k: usize| r * (rotation0 * Vector3::from(self.points[k])) + origin;
        let costs: Vec<f64> = (0..self.points.len())
            .map(|k| self.point_cost(&model, &position(k), x[ns + k], k))
            .collect();
        let mut sorted = costs.clone();
        sorted.sort_by(f64::total_cmp);
        let floor = OUTLIER_RATIO * sorted[sorted.len() / 2];
        let moved: Vec<Option<f64>> = (0..self.points.len())
            .into_par_iter()
            .with_min_len(64)
            .map(|k| {
                let cost = costs[k];
                let current = x[ns + k];
                // Points that fit like the bulk are where they belong; only misfits are scanned.
                if !(cost > floor) {
                    return None;
                }
                let (best, best_cost) = self.best_theta(&model, &position(k), k);
                // Near the edge of the workspace only a sliver of rotations is within reach,
                // which the scan can step over; the FKM of the joints under the current
                // geometry lands in it once the geometry is close. That rotation is the one
                // the assembly-mode convention gives the measurement, so it is taken as soon
                // as it fits better than the current one and lies in another basin.
                if let Ok(pose) = model.fkm_cold(&self.joints[k]) {
                    let assembled = self.point_cost(&model, &position(k), pose.theta, k);
                    let elsewhere = wrap(pose.theta - current).abs() > THETA_SCAN_STEP;
                    if elsewhere && assembled < cost.min(best_cost / RESEAT_GAIN) {
                        return Some(pose.theta);
                    }
                }
                (best_cost < RESEAT_GAIN * cost).then_some(best)
            })
            .collect();
        let mut count = 0;
        for (k, theta) in moved.into_iter().enumerate() {
            if let Some(theta) = theta {
                x[ns + k] = theta;
                count += 1;
            }
        }
        count
    }
}

impl InverseProblem<'_> {
    /// The Jacobian rows of point k: the shared entries of its 4 residuals into `rows`
    /// (4 x shared, row-major) and the theta entries returned. None when not finite.
    fn point_jacobian(
        &self,
        model: &par4_model::Kinematics,
        frame: &[Matrix3<f64>; 4],
        x: &[f64],
        k: usize,
        rows: &mut [f64],
    ) -> Option<[f64; 4]> {
        let ns = self.shared;
        let n = self.selection.len();
        let [r, d_phi, d_gamma, d_psi] = frame;
        let origin = self.origin(x);
        let pose = self.pose(x, r, &origin, k);
        let q = model.ikm(&pose).ok()?;
        let dfdx = model.closure_jacobian_pose(&pose, &q);
        let dfdq = model.closure_jacobian_joints(&pose, &q);
        let dfdk = model.closure_jacobian_geometry(&pose, &q);
        let m_rot = self.rotation0 * Vector3::from(self.points[k]);
        let frame_columns = [d_phi * m_rot, d_gamma * m_rot, d_psi * m_rot];
        let mut theta_entries = [0.0; 4];
        for i in 0..4 {
            let row = &mut rows[i * ns..(i + 1) * ns];
            // dr/dz = -w dq/dz = w (df/dz) / (df/dq).
            let scale = self.weights[i] / dfdq[i];
            for (col, &p) in self.selection.indices().iter().enumerate() {
                row[col] = scale * dfdk[(i, p)];
            }
            let dx = [dfdx[(i, 0)], dfdx[(i, 1)], dfdx[(i, 2)]];
            for (a, v) in frame_columns.iter().enumerate() {
                row[n + a] = scale * (dx[0] * v.x + dx[1] * v.y + dx[2] * v.z);
            }
            // d(R R0 m + o)/do = I.
            for a in 0..3 {
                row[n + 3 + a] = scale * dx[a];
            }
            theta_entries[i] = scale * dfdx[(i, 3)];
        }
        (rows.iter().all(|v| v.is_finite()) && theta_entries.iter().all(|v| v.is_finite()))
            .then_some(theta_entries)
    }
}

/// A^T B, single-threaded: the callers already run one per rayon task.
fn transpose_times(a: faer::MatRef<'_, f64>, b: faer::MatRef<'_, f64>) -> Mat<f64> {
    let mut product = Mat::<f64>::zeros(a.ncols(), b.ncols());
    faer::linalg::matmul::matmul(
        product.as_mut(),
        faer::Accum::Replace,
        a.transpose(),
        b,
        1.0,
        faer::Par::Seq,
    );
    product
}

fn wrap(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    a - TAU * ((a + PI) / TAU).floor()
}

/// The reduced (thetas eliminated) normal matrix at damping mu, and its right-hand side.
fn reduce(
    normal: &Normal,
    diag_s: &[f64],
    diag_t: &[f64],
    mu: f64,
    reduced: &mut Mat<f64>,
    rhs: &mut [f64],
) {
    let ns = normal.gs.len();
    let points = normal.htt.len();
    let partials: Vec<(Vec<f64>, Vec<f64>)> = (0..points.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut s = vec![0.0; ns * ns];
            let mut g = vec![0.0; ns];
            for k in c * CHUNK..((c + 1) * CHUNK).min(points) {
                let b = &normal.hst[k * ns..(k + 1) * ns];
                let inv = 1.0 / (normal.htt[k] + mu * diag_t[k]);
                for a in 0..ns {
                    let ba = b[a] * inv;
                    g[a] += ba * normal.gt[k];
                    let line = &mut s[a * ns..(a + 1) * ns];
                    for (l, &bb) in line[a..].iter_mut().zip(&b[a..]) {
                        *l += ba * bb;
                    }
                }
            }
            (s, g)
        })
        .collect();
    for a in 0..ns {
        rhs[a] = -normal.gs[a];
        for b in 0..ns {
            reduced[(a, b)] = normal.hss[a * ns + b];
        }
        reduced[(a, a)] += mu * diag_s[a];
    }
    for (s, g) in &partials {
        for a in 0..ns {
            rhs[a] += g[a];
            for b in a..ns {
                reduced[(a, b)] -= s[a * ns + b];
            }
        }
    }
    for a in 0..ns {
        for b in 0..a {
            reduced[(a, b)] = reduced[(b, a)];
        }
    }
}

/// Solves the damped system for the full step by the Schur complement. None when the reduced
/// matrix is not positive definite.
fn schur_step(
    normal: &Normal,
    diag_s: &[f64],
    diag_t: &[f64],
    mu: f64,
    step: &mut [f64],
) -> Option<()> {
    let ns = normal.gs.len();
    let mut reduced = Mat::<f64>::zeros(ns, ns);
    let mut rhs = vec![0.0; ns];
    reduce(normal, diag_s, diag_t, mu, &mut reduced, &mut rhs);
    let llt = reduced.llt(faer::Side::Lower).ok()?;
    let mut b = Mat::from_fn(ns, 1, |r, _| rhs[r]);
    faer::linalg::solvers::SolveCore::solve_in_place_with_conj(&llt, faer::Conj::No, b.as_mut());
    for a in 0..ns {
        step[a] = b[(a, 0)];
    }
    back_substitute(normal, diag_t, mu, step);
    step.iter().all(|v| v.is_finite()).then_some(())
}

/// theta_k = -(g_k + b_k . ds) / (d_k + mu D_k).
fn back_substitute(normal: &Normal, diag_t: &[f64], mu: f64, step: &mut [f64]) {
    let ns = normal.gs.len();
    let (shared, thetas) = step.split_at_mut(ns);
    thetas
        .par_iter_mut()
        .enumerate()
        .with_min_len(CHUNK)
        .for_each(|(k, t)| {
            let b = &normal.hst[k * ns..(k + 1) * ns];
            let coupling: f64 = b.iter().zip(shared.iter()).map(|(x, y)| x * y).sum();
            *t = -(normal.gt[k] + coupling) / (normal.htt[k] + mu * diag_t[k]);
        });
}

/// The damped system by faer's sparse Cholesky of the whole (shared + points) normal matrix.
struct SparseCholesky {
    symbolic: faer::sparse::linalg::cholesky::SymbolicCholesky<usize>,
    /// Upper-triangle pattern, column-major: for column c, rows in `row_idx[col_ptr[c]..]`.
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    values: Vec<f64>,
    l_values: Vec<f64>,
    buffer: faer::dyn_stack::MemBuffer,
}

impl SparseCholesky {
    /// The pattern: unknowns ordered shared first, then one theta per point. Column j < ns
    /// holds the dense upper triangle of the shared block; column ns + k holds its coupling to
    /// every shared unknown and its diagonal.
    fn new(ns: usize, points: usize) -> Result<Self, IdentifyError> {
        let n = ns + points;
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for c in 0..n {
            if c < ns {
                row_idx.extend(0..=c);
            } else {
                row_idx.extend(0..ns);
                row_idx.push(c);
            }
            col_ptr.push(row_idx.len());
        }
        let pattern =
            faer::sparse::SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
        let symbolic = faer::sparse::linalg::cholesky::factorize_symbolic_cholesky(
            pattern,
            faer::Side::Upper,
            faer::sparse::linalg::cholesky::SymmetricOrdering::Amd,
            Default::default(),
        )
        .map_err(|e| IdentifyError::Invalid(format!("sparse Cholesky (symbolic): {e:?}")))?;
        let par = faer::Par::Seq;
        let scratch = symbolic
            .factorize_numeric_llt_scratch::<f64>(par, Default::default())
            .or(symbolic.solve_in_place_scratch::<f64>(1, par));
        let l_values = vec![0.0; symbolic.len_val()];
        let values = vec![0.0; row_idx.len()];
        Ok(Self {
            symbolic,
            col_ptr,
            row_idx,
            values,
            l_values,
            buffer: faer::dyn_stack::MemBuffer::new(scratch),
        })
    }

    fn step(
        &mut self,
        normal: &Normal,
        diag_s: &[f64],
        diag_t: &[f64],
        mu: f64,
        step: &mut [f64],
    ) -> Option<()> {
        let ns = normal.gs.len();
        let points = normal.htt.len();
        let n = ns + points;
        for c in 0..n {
            let range = self.col_ptr[c]..self.col_ptr[c + 1];
            let values = &mut self.values[range];
            if c < ns {
                for r in 0..=c {
                    values[r] = normal.hss[r * ns + c];
                }
                values[c] += mu * diag_s[c];
            } else {
                let k = c - ns;
                values[..ns].copy_from_slice(&normal.hst[k * ns..(k + 1) * ns]);
                values[ns] = normal.htt[k] + mu * diag_t[k];
            }
        }
        let matrix = faer::sparse::SparseColMatRef::new(
            faer::sparse::SymbolicSparseColMatRef::new_checked(
                n,
                n,
                &self.col_ptr,
                None,
                &self.row_idx,
            ),
            &self.values,
        );
        let stack = faer::dyn_stack::MemStack::new(&mut self.buffer);
        let llt = self
            .symbolic
            .factorize_numeric_llt::<f64>(
                &mut self.l_values,
                matrix,
                faer::Side::Upper,
                Default::default(),
                faer::Par::Seq,
                stack,
                Default::default(),
            )
            .ok()?;
        let mut rhs = Mat::from_fn(n, 1, |r, _| {
            if r < ns {
                -normal.gs[r]
            } else {
                -normal.gt[r - ns]
            }
        });
        let stack = faer::dyn_stack::MemStack::new(&mut self.buffer);
        llt.solve_in_place_with_conj(faer::Conj::No, rhs.as_mut(), faer::Par::Seq, stack);
        for (r, s) in step.iter_mut().enumerate() {
            *s = rhs[(r, 0)];
        }
        step.iter().all(|v| v.is_finite()).then_some(())
    }
}

/// Identifies K, the tracker frame and the plate rotations from the IKM residuals.
///
/// The frame starts from the registration of the measured points onto the nominal FKM
/// positions, and each theta_k from the nominal FKM. Rows that the nominal cannot assemble, or
/// whose registered point the nominal IKM cannot reach, wait: once the solve without them has
/// converged, those within reach of its geometry at some theta (the best of a full scan) join
/// and the solve resumes. The rest are left out and listed in `excluded`, with the reason.
pub fn identify_inverse(
    nominal: &Geometry,
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
    options: &IdentifyOptions,
    linear_solver: LinearSolver,
) -> Result<InverseIdentification, IdentifyError> {
    crate::identify::validate_inputs(joints, points, &[], 0, 0)?;
    let model = nominal.kinematics();
    let nominal_poses: Vec<_> = joints
        .par_iter()
        .with_min_len(64)
        .map(|q| model.fkm_cold(q))
        .collect();
    identify_inverse_from(
        nominal,
        joints,
        points,
        ids,
        options,
        linear_solver,
        nominal_poses,
    )
}

/// [`identify_inverse`] given the cold FKM of every row under the nominal (which the two-stage
/// pipeline has already computed).
pub(crate) fn identify_inverse_from(
    nominal: &Geometry,
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
    options: &IdentifyOptions,
    linear_solver: LinearSolver,
    nominal_poses: Vec<Result<Pose, par4_model::ModelError>>,
) -> Result<InverseIdentification, IdentifyError> {
    let selection = &options.selection;
    let n = selection.len();
    let ns = n + 6;
    let id_of = |k: usize| ids.get(k).cloned().flatten();
    let model = nominal.kinematics();
    // Rows with no start under the nominal wait: the solve without them may bring a geometry
    // under which they are within reach (`admit_pending`). Those it does not are excluded.
    let mut pending = Vec::new();
    let mut start_poses = Vec::with_capacity(joints.len());
    let mut rows = Vec::with_capacity(joints.len());
    for (k, found) in nominal_poses.into_iter().enumerate() {
        match found {
            Ok(p) => {
                start_poses.push(p);
                rows.push(k);
            }
            Err(e) => pending.push(ExcludedRow {
                index: k,
                id: id_of(k),
                reason: format!("the nominal FKM fails: {e}"),
            }),
        }
    }
    if 3 * rows.len() < 6 || rows.len() < 3 {
        return Err(IdentifyError::Invalid(format!(
            "only {} of {} measurements can be assembled by the nominal geometry",
            rows.len(),
            joints.len()
        )));
    }
    let model_points: Vec<[f64; 3]> = start_poses.iter().map(|p| p.position()).collect();
    let measured: Vec<[f64; 3]> = rows.iter().map(|&k| points[k]).collect();
    let registration = register_points(&measured, &model_points)?.transform;
    let mut used = Vec::with_capacity(rows.len());
    let mut thetas = Vec::with_capacity(rows.len());
    for (j, &k) in rows.iter().enumerate() {
        let seen = registration.apply(points[k]);
        let pose = Pose::new(seen[0], seen[1], seen[2], start_poses[j].theta);
        match model.ikm(&pose) {
            Ok(_) => {
                used.push(k);
                thetas.push(start_poses[j].theta);
            }
            Err(e) => pending.push(ExcludedRow {
                index: k,
                id: id_of(k),
                reason: format!(
                    "the registered point is out of reach of the nominal IKM at its nominal theta: {e}"
                ),
            }),
        }
    }
    pending.sort_by_key(|e| e.index);
    let m = 4 * used.len();
    if m < ns + used.len() {
        return Err(IdentifyError::TooFewResiduals {
            residuals: m,
            parameters: ns + used.len(),
        });
    }
    let problem = InverseProblem {
        base: nominal.to_vector(),
        selection,
        joints: used.iter().map(|&k| joints[k]).collect(),
        points: used.iter().map(|&k| points[k]).collect(),
        rotation0: registration.rotation,
        weights: chain_weights(nominal),
        shared: ns,
    };
    let t0 = registration.translation;
    let mut x0 = selection.extract(nominal);
    x0.extend_from_slice(&[0.0, 0.0, 0.0, t0.x, t0.y, t0.z]);
    x0.extend_from_slice(&thetas);

    let columns = crate::positions::with_frame_columns(selection);
    let mut residuals = vec![0.0; m];
    problem
        .residuals(&x0, &mut residuals)
        .ok_or_else(|| IdentifyError::Invalid("the start cannot be evaluated".into()))?;
    let before = ResidualStats::of(&residuals);
    let mut normal = Normal::new(ns, used.len());
    problem
        .normal_equations(&x0, &residuals, &mut normal)
        .ok_or_else(|| {
            IdentifyError::Invalid("a joint derivative is not finite at the start".into())
        })?;
    let identifiability_before =
        reduced_analysis(&normal, &residuals, &columns, nominal, options).0;
    identifiability_before.refuse_unless(options.solver.allow_rank_deficient)?;

    // The solve polishes the thetas after every step, which rescues starts that crawl along
    // the K-theta valley but now and then settles elsewhere; a result with misfit rows is
    // solved again without it, and the better fit of the two is kept.
    let first = solve_with_pending(
        problem.clone(),
        x0.clone(),
        residuals,
        normal,
        used.clone(),
        pending.clone(),
        joints,
        points,
        options,
        linear_solver,
        true,
    )?;
    let solved = if first.misfit() {
        let mut best = first;
        // The start again (evaluated anew rather than kept: at 100 000 points its normal
        // equations are 30 MB).
        let mut residuals = vec![0.0; m];
        let mut normal = Normal::new(ns, used.len());
        let second = problem
            .residuals(&x0, &mut residuals)
            .and_then(|()| problem.normal_equations(&x0, &residuals, &mut normal))
            .ok_or_else(|| IdentifyError::Invalid("the start cannot be evaluated".into()))
            .and_then(|()| {
                solve_with_pending(
                    problem,
                    x0,
                    residuals,
                    normal,
                    used,
                    pending,
                    joints,
                    points,
                    options,
                    linear_solver,
                    false,
                )
            });
        if let Ok(second) = second
            && second.better_than(&best)
        {
            best = second;
        }
        // Still misfit rows: solve without them, from the better result, and let them back
        // in where they fit its geometry (a theta in a wrong fit is found again from the
        // FKM of its joints there). Those that still do not fit are blunders, listed.
        let third = if best.misfit() {
            best.without_misfits(joints, points).and_then(|start| {
                solve_with_pending(
                    start.problem,
                    start.x,
                    start.residuals,
                    start.normal,
                    start.used,
                    start.pending,
                    joints,
                    points,
                    options,
                    linear_solver,
                    true,
                )
                .ok()
            })
        } else {
            None
        };
        if let Some(third) = third
            && third.better_than(&best)
        {
            best = third;
        }
        best
    } else {
        first
    };
    let Solved {
        problem,
        x,
        mut report,
        reseated_thetas,
        used,
        mut excluded,
    } = solved;
    for row in &mut excluded {
        row.id = id_of(row.index);
    }
    let m = 4 * used.len();
    let geometry = problem
        .geometry(&x)
        .ok_or_else(|| IdentifyError::Invalid("the identified geometry is not valid".into()))?;
    let mut residuals = vec![0.0; m];
    let mut normal = Normal::new(ns, used.len());
    problem
        .residuals(&x, &mut residuals)
        .and_then(|()| problem.normal_equations(&x, &residuals, &mut normal))
        .ok_or_else(|| {
            IdentifyError::Invalid("the identified geometry cannot be evaluated".into())
        })?;
    let (identifiability_after, uncertainty) =
        reduced_analysis(&normal, &residuals, &columns, &geometry, options);
    report.rank = identifiability_after.rank;
    let [r, ..] = problem.frame(&x);
    let frame = RigidTransform {
        rotation: r * problem.rotation0,
        translation: problem.origin(&x),
    };
    let poses = (0..used.len())
        .map(|k| problem.pose(&x, &r, &problem.origin(&x), k))
        .collect();
    Ok(InverseIdentification {
        nominal: *nominal,
        geometry,
        selection: selection.clone(),
        frame,
        used_rows: used,
        excluded,
        poses,
        before,
        after: ResidualStats::of(&residuals),
        residuals,
        identifiability_before,
        identifiability_after,
        uncertainty,
        report,
        linear_solver,
        reseated_thetas,
    })
}

/// A start of [`solve_with_pending`].
struct Restart<'a> {
    problem: InverseProblem<'a>,
    x: Vec<f64>,
    residuals: Vec<f64>,
    normal: Normal,
    used: Vec<usize>,
    pending: Vec<ExcludedRow>,
}

/// A solve of the inverse problem with its pending rows admitted where they fit.
struct Solved<'a> {
    problem: InverseProblem<'a>,
    x: Vec<f64>,
    report: LmReport,
    reseated_thetas: usize,
    used: Vec<usize>,
    excluded: Vec<ExcludedRow>,
}

impl<'a> Solved<'a> {
    /// Per used row, its position discrepancy (mm^2).
    fn discrepancies(&self) -> Vec<f64> {
        self.problem.position_discrepancies(&self.x)
    }

    /// Not converged, or some row fits far worse than the median row, in the tracker's units
    /// (the mark of a theta, or of K, in a wrong local fit; or of a blunder in the data).
    fn misfit(&self) -> bool {
        if !self.report.termination.converged() {
            return true;
        }
        let mut costs = self.discrepancies();
        costs.sort_by(f64::total_cmp);
        let median = costs[costs.len() / 2];
        costs
            .last()
            .is_some_and(|&worst| !(worst <= MISFIT_RATIO * median.max(1e-24)))
    }

    /// A start without the misfit rows: the result with their thetas taken out, and the
    /// rows moved to the pending list (with the other rows still pending). None when there
    /// is nothing to take out or too little would be left.
    fn without_misfits(&self, joints: &[Joints], points: &[[f64; 3]]) -> Option<Restart<'a>> {
        let costs = self.discrepancies();
        let mut sorted = costs.clone();
        sorted.sort_by(f64::total_cmp);
        let ceiling = MISFIT_RATIO * sorted[sorted.len() / 2].max(1e-24);
        let keep: Vec<usize> = (0..self.used.len())
            .filter(|&j| costs[j] <= ceiling)
            .collect();
        let shared = self.problem.shared;
        if keep.len() == self.used.len() || 3 * keep.len() < shared {
            return None;
        }
        let mut pending = self.excluded.clone();
        for (j, &k) in self.used.iter().enumerate() {
            if !(costs[j] <= ceiling) {
                pending.push(ExcludedRow {
                    index: k,
                    id: None,
                    reason: format!(
                        "it fits far worse than the other rows: its measured point would have to move {:.4} mm to fit, more than {} times the median row's",
                        costs[j].sqrt(),
                        MISFIT_RATIO.sqrt()
                    ),
                });
            }
        }
        pending.sort_by_key(|row| row.index);
        let used: Vec<usize> = keep.iter().map(|&j| self.used[j]).collect();
        let problem = InverseProblem {
            joints: used.iter().map(|&k| joints[k]).collect(),
            points: used.iter().map(|&k| points[k]).collect(),
            ..self.problem.clone()
        };
        let mut x = self.x[..shared].to_vec();
        x.extend(keep.iter().map(|&j| self.x[shared + j]));
        let mut residuals = vec![0.0; 4 * used.len()];
        let mut normal = Normal::new(shared, used.len());
        problem
            .residuals(&x, &mut residuals)
            .and_then(|()| problem.normal_equations(&x, &residuals, &mut normal))?;
        Some(Restart {
            problem,
            x,
            residuals,
            normal,
            used,
            pending,
        })
    }

    /// Converged where `other` did not, or with a lower mean cost per used row.
    fn better_than(&self, other: &Self) -> bool {
        let mean = |s: &Self| s.report.final_sum_of_squares / s.used.len().max(1) as f64;
        match (
            self.report.termination.converged(),
            other.report.termination.converged(),
        ) {
            (true, false) => true,
            (false, true) => false,
            _ => mean(self) < mean(other),
        }
    }
}

/// Solves from x0, then admits the pending rows that fit the result and solves again with
/// them; the rows still pending are excluded, each with the reason.
#[allow(clippy::too_many_arguments)]
fn solve_with_pending<'a>(
    mut problem: InverseProblem<'a>,
    x0: Vec<f64>,
    residuals: Vec<f64>,
    normal: Normal,
    mut used: Vec<usize>,
    mut pending: Vec<ExcludedRow>,
    joints: &[Joints],
    points: &[[f64; 3]],
    options: &IdentifyOptions,
    linear_solver: LinearSolver,
    polish: bool,
) -> Result<Solved<'a>, IdentifyError> {
    let ns = problem.shared;
    let budget = options.solver.max_iterations.max(1);
    let (mut x, mut report, mut reseated_thetas) = solve_in_rounds(
        &problem,
        x0,
        residuals,
        normal,
        options,
        linear_solver,
        budget,
        polish,
    )?;
    // Why each row still waiting at the end is out, by row.
    let mut admitted_but_not_added = Vec::new();
    let mut tried = false;
    if !pending.is_empty() && report.termination.converged() {
        tried = true;
        let admitted = problem.admit_pending(&x, &pending, joints, points);
        if !admitted.is_empty() {
            let (grown, x_grown, used_grown) = problem.grown(&x, &used, &admitted, joints, points);
            let mut residuals = vec![0.0; 4 * used_grown.len()];
            let mut normal = Normal::new(ns, used_grown.len());
            let evaluated = grown
                .residuals(&x_grown, &mut residuals)
                .and_then(|()| grown.normal_equations(&x_grown, &residuals, &mut normal))
                .is_some();
            let remaining = budget.saturating_sub(report.iterations);
            let admitted_rows: Vec<usize> = admitted.iter().map(|&(k, _)| k).collect();
            if evaluated && remaining > 0 {
                let (x_next, next, reseated) = solve_in_rounds(
                    &grown,
                    x_grown,
                    residuals,
                    normal,
                    options,
                    linear_solver,
                    remaining,
                    polish,
                )?;
                // The admitted rows joined the sum of squares: the history jumps there.
                continue_report(&mut report, &next, 0);
                reseated_thetas += reseated;
                x = x_next;
                problem = grown;
                used = used_grown;
                pending.retain(|row| !admitted_rows.contains(&row.index));
            } else {
                admitted_but_not_added = admitted_rows;
            }
        }
    }
    let excluded: Vec<ExcludedRow> = pending
        .into_iter()
        .map(|mut row| {
            row.reason.push_str(if !tried {
                "; the solve without it did not converge, so it was not tried again"
            } else if admitted_but_not_added.contains(&row.index) {
                "; it is within reach of the identified geometry, but the solve could not \
                 continue with it (not evaluable, or no iterations left)"
            } else {
                "; nor does it fit the identified geometry like the other rows, at any theta"
            });
            row
        })
        .collect();
    Ok(Solved {
        problem,
        x,
        report,
        reseated_thetas,
        used,
        excluded,
    })
}

/// `report` extended by a solve that continued it: counts added, the cost history appended
/// (without its first `repeated` entries), the ending taken from `next`.
fn continue_report(report: &mut LmReport, next: &LmReport, repeated: usize) {
    report.iterations += next.iterations;
    report.residual_evaluations += next.residual_evaluations;
    report.failed_evaluations += next.failed_evaluations;
    report.rejected_steps += next.rejected_steps;
    report
        .cost_history
        .extend_from_slice(next.cost_history.get(repeated..).unwrap_or_default());
    report.termination = next.termination;
    report.final_sum_of_squares = next.final_sum_of_squares;
}

/// The solve in rounds of at most ROUND_ITERATIONS, with a theta scan between rounds: each
/// theta_k is a one-dimensional unknown with more than one local fit when the geometry is far
/// off (a +-1 deg error can move theta by 25 deg), and a theta on the wrong one leaves the
/// solve crawling. The run ends when a round converges and no theta moves. Returns the
/// unknowns, the report and how many thetas the scans moved.
fn solve_in_rounds(
    problem: &InverseProblem<'_>,
    x0: Vec<f64>,
    residuals: Vec<f64>,
    normal: Normal,
    options: &IdentifyOptions,
    linear_solver: LinearSolver,
    budget: usize,
    polish: bool,
) -> Result<(Vec<f64>, LmReport, usize), IdentifyError> {
    let ns = problem.shared;
    let points = problem.points.len();
    let m = 4 * points;
    let mut sparse = match linear_solver {
        LinearSolver::Schur => None,
        LinearSolver::SparseCholesky => Some(SparseCholesky::new(ns, points)?),
    };
    let mut solve = |normal: &Normal, ds: &[f64], dt: &[f64], mu: f64, step: &mut [f64]| {
        match sparse.as_mut() {
            None => schur_step(normal, ds, dt, mu, step),
            Some(solver) => solver.step(normal, ds, dt, mu, step),
        }
    };
    let mut round_cap = ROUND_ITERATIONS.min(budget);
    let (mut x, mut report) = levenberg_marquardt_sparse(
        problem, x0, residuals, normal, options, round_cap, polish, &mut solve,
    );
    let mut reseated_thetas = 0;
    loop {
        let remaining = budget.saturating_sub(report.iterations);
        let changed = problem.reseat_thetas(&mut x);
        reseated_thetas += changed;
        let resume = match report.termination {
            t if t.converged() => changed > 0,
            Termination::MaxIterations => true,
            _ => changed > 0,
        };
        if !resume || remaining == 0 {
            if remaining == 0 && !report.termination.converged() {
                report.termination = Termination::MaxIterations;
            }
            break;
        }
        round_cap = ROUND_ITERATIONS.min(remaining);
        let mut residuals = vec![0.0; m];
        let mut normal = Normal::new(ns, points);
        if problem
            .residuals(&x, &mut residuals)
            .and_then(|()| problem.normal_equations(&x, &residuals, &mut normal))
            .is_none()
        {
            break;
        }
        let (x_next, next) = levenberg_marquardt_sparse(
            problem,
            x.clone(),
            residuals,
            normal,
            options,
            round_cap,
            polish,
            &mut solve,
        );
        // The first entry repeats the last cost of the previous round.
        continue_report(&mut report, &next, 1);
        x = x_next;
    }
    Ok((x, report, reseated_thetas))
}

impl<'a> InverseProblem<'a> {
    /// The pending rows that fit like the bulk under the geometry and frame of x, each with
    /// its best theta, as (row, theta). Candidates for theta: the plate rotation of the FKM of
    /// its joints under that geometry (at a good geometry the one the measurement saw, even
    /// where only a sliver of rotations is within reach), and the best of a full scan.
    fn admit_pending(
        &self,
        x: &[f64],
        pending: &[ExcludedRow],
        joints: &[Joints],
        points: &[[f64; 3]],
    ) -> Vec<(usize, f64)> {
        let Some(geometry) = self.geometry(x) else {
            return Vec::new();
        };
        let model = geometry.kinematics();
        let [r, ..] = self.frame(x);
        let origin = self.origin(x);
        let position_of = |point: [f64; 3]| r * (self.rotation0 * Vector3::from(point)) + origin;
        let mut bulk = self.position_discrepancies(x);
        bulk.sort_by(f64::total_cmp);
        // A row that fits far worse than the median row is a blunder, not a missing row; the
        // floor keeps exact (noise-free) fits from setting a threshold of zero.
        let ceiling = (MISFIT_RATIO * bulk[bulk.len() / 2]).max(1e-18);
        // A problem of the pending rows alone, to evaluate them with the same code.
        let probe = InverseProblem {
            joints: pending.iter().map(|row| joints[row.index]).collect(),
            points: pending.iter().map(|row| points[row.index]).collect(),
            ..self.clone()
        };
        let thetas: Vec<Option<f64>> = (0..pending.len())
            .into_par_iter()
            .map(|j| {
                let position = position_of(probe.points[j]);
                let (mut theta, mut cost) = probe.best_theta(&model, &position, j);
                if let Ok(pose) = model.fkm_cold(&probe.joints[j]) {
                    let assembled = probe.point_cost(&model, &position, pose.theta, j);
                    if assembled < cost {
                        (theta, cost) = (pose.theta, assembled);
                    }
                }
                cost.is_finite().then_some(theta)
            })
            .collect();
        let mut x_probe = x[..self.shared].to_vec();
        x_probe.extend(thetas.iter().map(|t| t.unwrap_or(0.0)));
        let discrepancies = probe.position_discrepancies(&x_probe);
        pending
            .iter()
            .zip(thetas)
            .zip(discrepancies)
            .filter_map(|((row, theta), d)| theta.filter(|_| d <= ceiling).map(|t| (row.index, t)))
            .collect()
    }

    /// The problem with the admitted rows added, in row order, and its unknowns (x with the
    /// admitted thetas inserted) and used rows.
    fn grown(
        &self,
        x: &[f64],
        used: &[usize],
        admitted: &[(usize, f64)],
        joints: &[Joints],
        points: &[[f64; 3]],
    ) -> (InverseProblem<'a>, Vec<f64>, Vec<usize>) {
        let ns = self.shared;
        let mut rows: Vec<(usize, f64)> = used
            .iter()
            .enumerate()
            .map(|(j, &k)| (k, x[ns + j]))
            .chain(admitted.iter().copied())
            .collect();
        rows.sort_by_key(|&(k, _)| k);
        let mut x_grown = x[..ns].to_vec();
        x_grown.extend(rows.iter().map(|&(_, theta)| theta));
        let problem = InverseProblem {
            base: self.base,
            selection: self.selection,
            joints: rows.iter().map(|&(k, _)| joints[k]).collect(),
            points: rows.iter().map(|&(k, _)| points[k]).collect(),
            rotation0: self.rotation0,
            weights: self.weights,
            shared: ns,
        };
        (problem, x_grown, rows.iter().map(|&(k, _)| k).collect())
    }
}

/// Identifiability and uncertainty of the shared unknowns with the thetas eliminated: the
/// reduced matrix S = H_ss - H_st H_tt^-1 H_ts is the information on the shared unknowns
/// (sigma^2 S^-1 is their covariance), analysed like a Gram matrix: eigenvalues at the rounding
/// level of the product count as zero, since their square roots (about sqrt(eps) of the
/// largest singular value) would pass any singular-value threshold. The frame columns have no geometric index, so they
/// take no part in naming the null space.
fn reduced_analysis(
    normal: &Normal,
    residuals: &[f64],
    columns: &[ColumnInfo],
    geometry: &Geometry,
    options: &IdentifyOptions,
) -> (Identifiability, Uncertainty) {
    let ns = normal.gs.len();
    let points = normal.htt.len();
    let mut reduced = Mat::<f64>::zeros(ns, ns);
    let mut rhs = vec![0.0; ns];
    let zeros = vec![0.0; points.max(ns)];
    reduce(
        normal,
        &zeros[..ns],
        &zeros[..points],
        0.0,
        &mut reduced,
        &mut rhs,
    );
    let dof = residuals.len().saturating_sub(ns + points);
    let rss: f64 = residuals.iter().map(|r| r * r).sum();
    analyse_information(
        reduced.as_ref(),
        residuals.len(),
        rss,
        dof,
        columns,
        geometry,
        options.rank_rcond,
    )
}

/// Levenberg-Marquardt with Marquardt's diagonal scaling and Nielsen's damping update on the
/// block-sparse normal equations. `solve(normal, D_shared, D_theta, mu, step)` solves
/// (J^T J + mu D) step = -J^T r.
fn levenberg_marquardt_sparse(
    problem: &InverseProblem<'_>,
    mut x: Vec<f64>,
    mut residuals: Vec<f64>,
    mut normal: Normal,
    options: &IdentifyOptions,
    max_iterations: usize,
    polish: bool,
    solve: &mut impl FnMut(&Normal, &[f64], &[f64], f64, &mut [f64]) -> Option<()>,
) -> (Vec<f64>, LmReport) {
    let opts = &options.solver;
    let ns = problem.shared;
    let points = normal.htt.len();
    let mut ss = sum_of_squares(&residuals);
    let mut report = LmReport {
        termination: Termination::NoProgress,
        iterations: 1,
        residual_evaluations: 1,
        failed_evaluations: 0,
        rejected_steps: 0,
        cost_history: vec![ss],
        initial_sum_of_squares: ss,
        final_sum_of_squares: ss,
        rank: ns,
    };
    // MINPACK's scaling: the largest column norm seen so far, squared.
    let mut diag_s: Vec<f64> = (0..ns)
        .map(|a| normal.hss[a * ns + a].max(f64::MIN_POSITIVE))
        .collect();
    let mut diag_t: Vec<f64> = normal
        .htt
        .iter()
        .map(|v| v.max(f64::MIN_POSITIVE))
        .collect();
    let mut mu = 1e-3;
    let mut nu = 2.0;
    let mut step = vec![0.0; ns + points];
    let mut trial = vec![0.0; ns + points];
    let mut trial_residuals = vec![0.0; residuals.len()];
    let mut consecutive_failures = 0usize;
    let mut polishing = polish;
    loop {
        if ss == 0.0 {
            report.termination = Termination::ZeroResidual;
            break;
        }
        let gradient_cosine = (0..ns)
            .map(|a| normal.gs[a].abs() / (normal.hss[a * ns + a].sqrt() * ss.sqrt()))
            .chain((0..points).map(|k| normal.gt[k].abs() / (normal.htt[k].sqrt() * ss.sqrt())))
            .filter(|v| v.is_finite())
            .fold(0.0_f64, f64::max);
        if gradient_cosine <= opts.gtol.max(f64::EPSILON) {
            report.termination = Termination::Gtol;
            break;
        }
        let solved = solve(&normal, &diag_s, &diag_t, mu, &mut step).is_some();
        let mut accepted = false;
        if solved {
            for ((t, xv), s) in trial.iter_mut().zip(&x).zip(&step) {
                *t = xv + s;
            }
            let evaluated = problem.residuals(&trial, &mut trial_residuals).is_some();
            report.residual_evaluations += 1;
            let scaled_step = scaled_norm(&step, &diag_s, &diag_t, ns);
            let scaled_x = scaled_norm(&x, &diag_s, &diag_t, ns);
            if evaluated {
                consecutive_failures = 0;
                let new_ss = sum_of_squares(&trial_residuals);
                // ||r||^2 - ||r + J s||^2 = -g.s + mu s.D.s, with g = J^T r from the normal
                // equations (H + mu D) s = -g.
                let g_dot_s: f64 = (0..ns).map(|a| normal.gs[a] * step[a]).sum::<f64>()
                    + (0..points)
                        .map(|k| normal.gt[k] * step[ns + k])
                        .sum::<f64>();
                let damp: f64 = (0..ns).map(|a| diag_s[a] * step[a] * step[a]).sum::<f64>()
                    + (0..points)
                        .map(|k| diag_t[k] * step[ns + k] * step[ns + k])
                        .sum::<f64>();
                let predicted = -g_dot_s + mu * damp;
                let actual = ss - new_ss;
                let rho = actual / predicted;
                if new_ss < ss && rho > 1e-4 {
                    accepted = true;
                    std::mem::swap(&mut x, &mut trial);
                    std::mem::swap(&mut residuals, &mut trial_residuals);
                    let new_ss = if polishing {
                        problem.polish_thetas(&mut x, &mut residuals);
                        let polished = sum_of_squares(&residuals);
                        // Near the optimum the step fits the thetas itself and the polish only
                        // costs time: once it gains less than 1 % of what the step gained, it
                        // stops for the rest of the solve.
                        if new_ss - polished < 0.01 * actual {
                            polishing = false;
                        }
                        polished
                    } else {
                        new_ss
                    };
                    let actual = ss - new_ss;
                    let previous = ss;
                    ss = new_ss;
                    report.cost_history.push(ss);
                    mu *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                    nu = 2.0;
                    let ftol_met =
                        actual <= opts.ftol * previous && predicted <= opts.ftol * previous;
                    let xtol_met = scaled_step <= opts.xtol * scaled_x;
                    if ftol_met || xtol_met {
                        report.termination = match (ftol_met, xtol_met) {
                            (true, true) => Termination::FtolAndXtol,
                            (true, false) => Termination::Ftol,
                            _ => Termination::Xtol,
                        };
                        break;
                    }
                } else {
                    report.rejected_steps += 1;
                    // A step too small to change x cannot make progress.
                    if scaled_step <= f64::EPSILON * scaled_x {
                        report.termination = Termination::Xtol;
                        break;
                    }
                }
            } else {
                report.failed_evaluations += 1;
                report.rejected_steps += 1;
                consecutive_failures += 1;
            }
        }
        if accepted {
            if report.iterations >= max_iterations {
                report.termination = Termination::MaxIterations;
                break;
            }
            if problem
                .normal_equations(&x, &residuals, &mut normal)
                .is_none()
            {
                report.termination = Termination::JacobianEvaluationFailed;
                break;
            }
            report.iterations += 1;
            for (a, d) in diag_s.iter_mut().enumerate() {
                *d = d.max(normal.hss[a * ns + a]);
            }
            for (d, v) in diag_t.iter_mut().zip(&normal.htt) {
                *d = d.max(*v);
            }
        } else {
            mu *= nu;
            nu *= 2.0;
            if !(mu < 1e30) || consecutive_failures > 50 {
                report.termination = Termination::NoProgress;
                break;
            }
        }
    }
    report.final_sum_of_squares = ss;
    (x, report)
}

fn scaled_norm(v: &[f64], diag_s: &[f64], diag_t: &[f64], ns: usize) -> f64 {
    let shared: f64 = (0..ns).map(|a| diag_s[a] * v[a] * v[a]).sum();
    let thetas: f64 = diag_t.iter().zip(&v[ns..]).map(|(d, t)| d * t * t).sum();
    (shared + thetas).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use par4_model::ParameterKind;
    use proptest::prelude::*;

    /// A problem whose robot-frame points are reachable poses of a perturbed geometry, seen
    /// through a tracker rotation `rotation0` and the origin `origin`.
    fn problem_at<'s>(
        selection: &'s ParameterSelection,
        perturbation: &[f64],
        frame: [f64; 6],
    ) -> (InverseProblem<'s>, Vec<f64>) {
        let nominal = Geometry::par4_nominal();
        let mut k = nominal.to_vector();
        for (j, &i) in selection.indices().iter().enumerate() {
            k[i] += perturbation[j % perturbation.len()]
                * if parameter_kind_is_angle(i) {
                    0.01
                } else {
                    1.0
                };
        }
        let geometry = Geometry::from_vector(&k).expect("valid perturbed geometry");
        let model = geometry.kinematics();
        let rotation0 = frame_rotation(0.7, -0.2, 0.3)[0];
        let origin = Vector3::new(frame[3], frame[4], frame[5]);
        let [r, ..] = frame_rotation(frame[0], frame[1], frame[2]);
        let poses: Vec<Pose> = (0..6)
            .map(|j| {
                let t = j as f64;
                Pose::from_degrees(
                    120.0 * (0.9 * t).sin(),
                    -50.0 + 100.0 * (1.7 * t).cos(),
                    -430.0 + 60.0 * (0.5 * t).sin(),
                    20.0 * (1.1 * t).sin(),
                )
            })
            .collect();
        // Joints of the perturbed geometry, slightly off so that residuals are not zero.
        let joints: Vec<Joints> = poses
            .iter()
            .enumerate()
            .map(|(j, p)| {
                let q = model.ikm(p).expect("reachable pose");
                Joints(std::array::from_fn(|i| {
                    q.0[i] + 1e-3 * ((j + i) as f64).sin()
                }))
            })
            .collect();
        // m = R0^T R^T (p - o): the tracker point that the frame maps onto the pose.
        let points: Vec<[f64; 3]> = poses
            .iter()
            .map(|p| {
                let m = rotation0.transpose()
                    * (r.transpose() * (Vector3::from(p.position()) - origin));
                [m.x, m.y, m.z]
            })
            .collect();
        let mut x = selection.extract(&geometry);
        x.extend_from_slice(&frame);
        x.extend(poses.iter().map(|p| p.theta));
        let problem = InverseProblem {
            base: nominal.to_vector(),
            selection,
            joints,
            points,
            rotation0,
            weights: chain_weights(&nominal),
            shared: selection.len() + 6,
        };
        (problem, x)
    }

    fn parameter_kind_is_angle(i: usize) -> bool {
        par4_model::parameter_kind(i) == ParameterKind::Angle
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// The analytic rows of every point match central differences of the residuals, for
        /// every shared unknown and every theta.
        #[test]
        fn jacobian_matches_central_differences(
            perturbation in prop::collection::vec(-2.0..2.0_f64, 29),
            angles in prop::array::uniform3(-0.05..0.05_f64),
            origin in prop::array::uniform3(-3.0..3.0_f64),
            all_parameters in any::<bool>(),
        ) {
            let selection = if all_parameters {
                ParameterSelection::all()
            } else {
                ParameterSelection::paper_default()
            };
            let frame = [angles[0], angles[1], angles[2], origin[0], origin[1], origin[2]];
            let (problem, x) = problem_at(&selection, &perturbation, frame);
            let ns = problem.shared;
            let points = problem.points.len();
            let geometry = problem.geometry(&x).expect("geometry");
            let model = geometry.kinematics();
            let rotations = problem.frame(&x);
            let mut rows = vec![0.0; 4 * ns];
            let mut plus = vec![0.0; 4 * points];
            let mut minus = vec![0.0; 4 * points];
            for k in 0..points {
                let thetas = problem
                    .point_jacobian(&model, &rotations, &x, k, &mut rows)
                    .expect("finite Jacobian");
                for column in 0..ns + points {
                    // Only the point's own theta column is nonzero among the thetas.
                    if column >= ns && column != ns + k {
                        continue;
                    }
                    let h = 1e-6 * x[column].abs().max(1.0);
                    let mut xp = x.clone();
                    xp[column] += h;
                    let mut xm = x.clone();
                    xm[column] -= h;
                    problem.residuals(&xp, &mut plus).expect("residuals at x + h");
                    problem.residuals(&xm, &mut minus).expect("residuals at x - h");
                    for i in 0..4 {
                        let numeric = (plus[4 * k + i] - minus[4 * k + i]) / (2.0 * h);
                        let analytic = if column < ns { rows[i * ns + column] } else { thetas[i] };
                        prop_assert!(
                            (numeric - analytic).abs() <= 1e-6 * analytic.abs().max(1.0),
                            "point {k}, chain {i}, column {column}: analytic {analytic}, numeric {numeric}"
                        );
                    }
                }
            }
        }
    }

    /// The two linear solvers give the same step on the same damped system.
    #[test]
    fn schur_and_sparse_cholesky_steps_agree() {
        let selection = ParameterSelection::paper_default();
        let (problem, x) = problem_at(
            &selection,
            &[0.5, -1.0, 1.5],
            [0.01, -0.02, 0.03, 1.0, -2.0, 0.5],
        );
        let ns = problem.shared;
        let points = problem.points.len();
        let mut residuals = vec![0.0; 4 * points];
        problem.residuals(&x, &mut residuals).expect("residuals");
        let mut normal = Normal::new(ns, points);
        problem
            .normal_equations(&x, &residuals, &mut normal)
            .expect("normal equations");
        let diag_s: Vec<f64> = (0..ns).map(|a| normal.hss[a * ns + a]).collect();
        let diag_t = normal.htt.clone();
        let mut sparse = SparseCholesky::new(ns, points).expect("symbolic");
        for mu in [1e-6, 1e-3, 1.0] {
            let mut a = vec![0.0; ns + points];
            let mut b = vec![0.0; ns + points];
            schur_step(&normal, &diag_s, &diag_t, mu, &mut a).expect("Schur step");
            sparse
                .step(&normal, &diag_s, &diag_t, mu, &mut b)
                .expect("sparse step");
            let scale = a.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            for (u, v) in a.iter().zip(&b) {
                assert!((u - v).abs() <= 1e-7 * scale, "mu {mu}: {u} vs {v}");
            }
        }
    }
}
