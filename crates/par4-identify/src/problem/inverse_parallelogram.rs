//! The IKM residuals of a Par4 with non-perfect forearm parallelograms, for the inverse
//! problem (`inverse.rs`), and their derivatives (derivation: `docs/model.md`, "The inverse
//! formulation with the defects").
//!
//! The joints are measured, so the plate rotation omega of par4-model's
//! `ParallelogramKinematics` needs no forward kinematics: with the tracker's point turned into
//! the robot frame, X0 = R m + o (the reflector's constant offset absorbed by o, as on the
//! paper's path), the plate state y = (X, omega) solves the six equations
//!
//! E(y) = [ X + omega x r - X0 ; H(X, theta, omega, q_measured) ] = 0,
//!
//! the reflector's position and the three orientation equations (the normal equations of the
//! weighted least squares of the four chains' g_i). H is linear in omega and depends on X only
//! through the forearm directions, so Newton from (X0, 0) converges fast (quadratically); with
//! every defect zero, E is zero there and y = (X0, 0) exactly.
//!
//! Chain i's closure is then the paper's with the plate-side attachment moved by the plate's
//! rotation, |A_i(q_i) - B'_i - omega x rho_i|^2 = L_i^2: the paper's closed-form IKM of chain
//! i at the pose (X + omega x rho_i, theta) is its joint q*_i, and the residual is
//! w_i wrap(q_i - q*_i), as on the paper's path.
//!
//! Derivatives, by the implicit function theorem on E and the chain rule through the IKM:
//!
//! ```text
//! dy/dz = -(dE/dy)^-1 dE/dz          (z: X0, theta, K, the tilts, the defects)
//! dq*_i/dz = dq_i/dX' . (dX/dz + domega/dz x rho_i + omega x drho_i/dz)
//!            + dq_i/dtheta dtheta/dz + dq_i/dK (direct)
//! ```
//!
//! omega's derivatives come from the model's closure Jacobians, evaluated at the measured
//! joints; the IKM's from the paper's `ikm_derivatives` at the shifted pose.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use par4_model::{
    EXTENDED_PARAMETER_COUNT, Geometry, Joints, PARALLELOGRAM_PARAMETER_COUNT, PARAMETER_COUNT,
    ParallelogramGeometry, ParallelogramKinematics, PlatePose, Pose, wrap_angle,
};

use crate::ParameterSelection;
use crate::selection::SELECTABLE_PARAMETER_COUNT;

/// Newton steps on the plate state at most; H is linear in omega, so a few are enough.
const PLATE_STEPS: usize = 12;

/// The plate state is solved when the last step moved B'_0 by less than this (mm), omega
/// counted as the displacement it gives at [`ROTATION_LENGTH`].
const PLATE_TOLERANCE: f64 = 1e-12;

/// The length (mm) at which a plate rotation is counted as a displacement: a forearm's.
const ROTATION_LENGTH: f64 = 1000.0;

/// Index of h in the extended vector.
const H_INDEX: usize = PARAMETER_COUNT - 1;

type Matrix6 = SMatrix<f64, 6, 6>;
type Vector6 = SVector<f64, 6>;

/// The parallelograms of an inverse problem: the drawing values (spacings, lever arms) and
/// the defects that no column selects.
#[derive(Debug, Clone, Copy)]
pub(crate) struct InverseParallelograms {
    parallelogram: ParallelogramGeometry,
}

impl InverseParallelograms {
    /// The parallelograms of `base` when it has a `[parallelogram]` section with some defect
    /// selected or not zero (as for the mode tracker, `parallelogram.rs`); otherwise the plate
    /// stays parallel, omega is zero, and the paper's path computes the same residuals.
    pub(crate) fn new(base: &Geometry, selection: &ParameterSelection) -> Option<Self> {
        let parallelogram = base.parallelogram?;
        if parallelogram.is_perfect() && !selection.has_defects() {
            return None;
        }
        Some(Self { parallelogram })
    }

    /// These parallelograms whatever their defects (to compare this path with the paper's).
    #[cfg(test)]
    pub(crate) fn always(parallelogram: ParallelogramGeometry) -> Self {
        Self { parallelogram }
    }

    /// The context at the geometry of the shared unknowns (K and the tilts, `geometry`) with
    /// the selected defects of `values`; None when they are not valid.
    pub(crate) fn context(
        &self,
        geometry: &Geometry,
        selection: &ParameterSelection,
        values: &[f64],
    ) -> Option<PlateContext> {
        let parallelogram = selection.defects_of(&self.parallelogram, values).ok()?;
        let geometry = geometry.with_parallelogram(Some(parallelogram)).ok()?;
        Some(PlateContext {
            model: geometry.parallelogram_kinematics(),
            parallelogram,
            h: geometry.h,
        })
    }
}

/// What every point's evaluation shares at one value of the shared unknowns.
pub(crate) struct PlateContext {
    model: ParallelogramKinematics,
    parallelogram: ParallelogramGeometry,
    h: f64,
}

/// The residuals of one point and their derivatives (residual units: mm, w_i dq_i).
pub(crate) struct PointLinearisation {
    pub(crate) residuals: [f64; 4],
    /// dr_i / dX0: the derivatives with respect to the measured point in the robot frame.
    pub(crate) measured: [[f64; 3]; 4],
    /// dr_i / dtheta.
    pub(crate) theta: [f64; 4],
    /// dr_i over the selectable parameters (K and the tilts, then the defects); zero when not
    /// asked for.
    pub(crate) parameters: [[f64; SELECTABLE_PARAMETER_COUNT]; 4],
}

/// The plate state of a point and what its derivatives need.
struct Plate {
    position: Vector3<f64>,
    rotation: Vector3<f64>,
}

impl PlateContext {
    /// rho_i (the lever arm of chain i's plate-side bar about B'_0) and its derivatives with
    /// respect to theta and h.
    fn lever_arm(&self, chain: usize, theta: f64) -> [Vector3<f64>; 3] {
        let s = Vector3::from(self.parallelogram.chains[chain].plate_joint);
        if chain >= 2 {
            let (sin, cos) = theta.sin_cos();
            let h = self.h;
            [
                s + Vector3::new(-h * sin, h * cos, 0.0),
                Vector3::new(-h * cos, -h * sin, 0.0),
                Vector3::new(-sin, cos, 0.0),
            ]
        } else {
            [s, Vector3::zeros(), Vector3::zeros()]
        }
    }

    /// dE/dy at a plate state: [[I, d(omega x r)/d omega], [dH/dX, dH/domega]], and the
    /// model's state Jacobian there.
    fn plate_jacobian(&self, state: &SMatrix<f64, 7, 7>, reflector: &Vector3<f64>) -> Matrix6 {
        let mut m = Matrix6::zeros();
        for a in 0..3 {
            m[(a, a)] = 1.0;
            let column = Vector3::ith(a, 1.0).cross(reflector);
            for row in 0..3 {
                m[(row, 3 + a)] = column[row];
            }
        }
        for row in 0..3 {
            for a in 0..3 {
                m[(3 + row, a)] = state[(4 + row, a)];
                m[(3 + row, 3 + a)] = state[(4 + row, 4 + a)];
            }
        }
        m
    }

    fn plate_pose(position: &Vector3<f64>, theta: f64, rotation: &Vector3<f64>) -> PlatePose {
        PlatePose {
            pose: Pose::new(position.x, position.y, position.z, theta),
            rotation: [rotation.x, rotation.y, rotation.z],
        }
    }

    /// The plate state (B'_0, omega) of a point measured at X0 = `measured` with plate angle
    /// theta and joint readings `joints`; None when Newton does not settle.
    fn plate(&self, measured: &Vector3<f64>, theta: f64, joints: &Joints) -> Option<Plate> {
        let reflector = Vector3::from(self.parallelogram.reflector);
        let (mut position, mut rotation) = (*measured, Vector3::zeros());
        for _ in 0..PLATE_STEPS {
            let plate = Self::plate_pose(&position, theta, &rotation);
            let f = self.model.closure_residuals(&plate, joints);
            let top = position + rotation.cross(&reflector) - measured;
            let e = Vector6::new(top.x, top.y, top.z, f[4], f[5], f[6]);
            if e.iter().all(|v| *v == 0.0) {
                return Some(Plate { position, rotation });
            }
            let state = self.model.closure_jacobian_state(&plate, joints);
            let step = self.plate_jacobian(&state, &reflector).lu().solve(&(-e))?;
            position += step.fixed_rows::<3>(0);
            rotation += step.fixed_rows::<3>(3);
            let moved =
                step.fixed_rows::<3>(0).norm() + ROTATION_LENGTH * step.fixed_rows::<3>(3).norm();
            if !moved.is_finite() {
                return None;
            }
            if moved < PLATE_TOLERANCE {
                return Some(Plate { position, rotation });
            }
        }
        None
    }

    /// B'_0 of a point measured at X0 = `measured` (the measured point less omega x r).
    #[cold]
    #[inline(never)]
    pub(crate) fn plate_position(
        &self,
        measured: &Vector3<f64>,
        theta: f64,
        joints: &Joints,
    ) -> Option<Vector3<f64>> {
        self.plate(measured, theta, joints).map(|p| p.position)
    }

    /// The pose at which the paper's closed-form IKM of chain i gives its joint: B'_0 moved by
    /// the rotation of the chain's plate-side bar.
    fn chain_pose(plate: &Plate, arm: &Vector3<f64>, theta: f64) -> Pose {
        let p = plate.position + plate.rotation.cross(arm);
        Pose::new(p.x, p.y, p.z, theta)
    }

    /// The four residuals w_i wrap(q_i - q*_i) of a point.
    #[cold]
    #[inline(never)]
    pub(crate) fn residuals(
        &self,
        measured: &Vector3<f64>,
        theta: f64,
        joints: &Joints,
        weights: &[f64; 4],
    ) -> Option<[f64; 4]> {
        let plate = self.plate(measured, theta, joints)?;
        let mut out = [0.0; 4];
        for (i, r) in out.iter_mut().enumerate() {
            let [arm, _, _] = self.lever_arm(i, theta);
            let q = self
                .model
                .perfect()
                .ikm(&Self::chain_pose(&plate, &arm, theta))
                .ok()?;
            *r = weights[i] * wrap_angle(joints.0[i] - q.0[i]);
        }
        Some(out)
    }

    /// The residuals of a point and their derivatives with respect to X0 and theta, and to the
    /// selectable parameters when `parameters` is set.
    #[cold]
    #[inline(never)]
    pub(crate) fn linearise(
        &self,
        measured: &Vector3<f64>,
        theta: f64,
        joints: &Joints,
        weights: &[f64; 4],
        parameters: bool,
    ) -> Option<PointLinearisation> {
        let plate = self.plate(measured, theta, joints)?;
        let reflector = Vector3::from(self.parallelogram.reflector);
        let at = Self::plate_pose(&plate.position, theta, &plate.rotation);
        let state = self.model.closure_jacobian_state(&at, joints);
        let inverse = self.plate_jacobian(&state, &reflector).try_inverse()?;
        // dy/dX0 = inverse [I; 0]; dy/d(H's inputs) = -inverse [0; I].
        let d_measured = inverse.fixed_columns::<3>(0).into_owned();
        let d_orientation: SMatrix<f64, 6, 3> = -inverse.fixed_columns::<3>(3);
        let h_theta = Vector3::new(state[(4, 3)], state[(5, 3)], state[(6, 3)]);
        let d_theta: Vector6 = d_orientation * h_theta;
        let (geometry, defects) = if parameters {
            (
                Some(self.model.closure_jacobian_geometry(&at, joints)),
                Some(self.model.closure_jacobian_defects(&at, joints)),
            )
        } else {
            (None, None)
        };
        let mut out = PointLinearisation {
            residuals: [0.0; 4],
            measured: [[0.0; 3]; 4],
            theta: [0.0; 4],
            parameters: [[0.0; SELECTABLE_PARAMETER_COUNT]; 4],
        };
        for i in 0..4 {
            let [arm, arm_dtheta, arm_dh] = self.lever_arm(i, theta);
            let d = self
                .model
                .perfect()
                .ikm_derivatives(&Self::chain_pose(&plate, &arm, theta))
                .ok()?;
            let w = -weights[i];
            out.residuals[i] = weights[i] * wrap_angle(joints.0[i] - d.joints.0[i]);
            let dq = Vector3::new(d.dq_dpose[i][0], d.dq_dpose[i][1], d.dq_dpose[i][2]);
            // dq*_i/dy: through X' = X + omega x rho_i, d(omega x rho)/domega . dq = rho x dq.
            let along_rotation = arm.cross(&dq);
            let gradient = Vector6::new(
                dq.x,
                dq.y,
                dq.z,
                along_rotation.x,
                along_rotation.y,
                along_rotation.z,
            );
            let through_measured = gradient.transpose() * d_measured;
            for a in 0..3 {
                out.measured[i][a] = w * through_measured[a];
            }
            out.theta[i] = w
                * (gradient.dot(&d_theta)
                    + dq.dot(&plate.rotation.cross(&arm_dtheta))
                    + d.dq_dpose[i][3]);
            if let (Some(geometry), Some(defects)) = (&geometry, &defects) {
                // dq*_i through omega per unit of H's change: gradient^T dy/d(H's inputs).
                let through_h = (gradient.transpose() * d_orientation).transpose();
                let direct = d.extended_geometry_row(i);
                let row = &mut out.parameters[i];
                for (c, v) in row.iter_mut().enumerate().take(EXTENDED_PARAMETER_COUNT) {
                    let dh = Vector3::new(geometry[(4, c)], geometry[(5, c)], geometry[(6, c)]);
                    let mut dq_dc = through_h.dot(&dh) + direct[c];
                    if c == H_INDEX {
                        dq_dc += dq.dot(&plate.rotation.cross(&arm_dh));
                    }
                    *v = w * dq_dc;
                }
                for c in 0..PARALLELOGRAM_PARAMETER_COUNT {
                    let dh = Vector3::new(defects[(4, c)], defects[(5, c)], defects[(6, c)]);
                    row[EXTENDED_PARAMETER_COUNT + c] = w * through_h.dot(&dh);
                }
            }
        }
        Some(out)
    }
}

/// The 4 x 3 block of `rows` (dr/dX0) applied to the columns of a rotation's derivative
/// times the turned point: the frame's rotation columns.
pub(crate) fn frame_rotation_entries(
    measured: &[[f64; 3]; 4],
    derivative: &Matrix3<f64>,
    turned: &Vector3<f64>,
) -> [f64; 4] {
    let v = derivative * turned;
    std::array::from_fn(|i| measured[i][0] * v.x + measured[i][1] * v.y + measured[i][2] * v.z)
}
