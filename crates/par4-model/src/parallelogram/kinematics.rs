//! The kinematics of a Par4 with non-perfect forearm parallelograms, to first order in the
//! defects: the plate turns by a small rotation omega, the closure gains three orientation
//! equations, and the measured point moves with the plate (derivation: `docs/model.md`,
//! "Extension: non-perfect parallelograms").
//!
//! Unknowns s = (X, Y, Z, theta, omega_x, omega_y, omega_z). Seven closure equations:
//!
//! - four centre equations f_i = |c_i|^2 - L_i^2, c_i = A_i - B'_i - omega x rho_i, with the
//!   lever arm rho_i = B'_i - B'_0 + s_i (s_i the plate joint's offset from B'_i): the plate
//!   turns about B'_0, and the centre of chain i's plate-side bar with it;
//! - three orientation equations, the normal equations of the weighted least squares
//!   min_omega sum_i e_i^2 (k_i . omega - g_i)^2, H = sum_i e_i^2 k_i (k_i . omega - g_i),
//!   with n_i = (B'_i - A_i) / |B'_i - A_i|, k_i = v_i x n_i and
//!   g_i = dL_i/e_i - (de_i/e_i)(n_i . v_i) + n_i . (a_i - b_i).
//!
//! Every derivative is one directional derivative of these equations ([`Tangent`]), written once
//! ([`ParallelogramKinematics::chain_derivative`]).

use nalgebra::{SMatrix, SVector};

use crate::kinematics::ChainConstants;
use crate::parallelogram::{DEFECTS_PER_CHAIN, PARALLELOGRAM_PARAMETER_COUNT};
use crate::scalar::sin_cos;
use crate::{
    AssemblyMode, EXTENDED_PARAMETER_COUNT, FkmOptions, Geometry, Joints, Kinematics, ModelError,
    PARAMETER_COUNT, PARAMETERS_PER_CHAIN, ParallelogramGeometry, Pose,
};

/// Number of unknowns of the closure with plate rotation: the pose and omega.
pub const PLATE_STATE_COUNT: usize = 7;

/// d(closure)/d(X, Y, Z, theta, omega): 7 x 7.
pub type PlateStateJacobian = SMatrix<f64, PLATE_STATE_COUNT, PLATE_STATE_COUNT>;
/// d(closure)/dq: 7 x 4.
pub type PlateJointJacobian = SMatrix<f64, PLATE_STATE_COUNT, 4>;
/// d(closure)/dK over the extended vector: 7 x 33.
pub type PlateGeometryJacobian = SMatrix<f64, PLATE_STATE_COUNT, EXTENDED_PARAMETER_COUNT>;
/// d(closure)/dp over the defect vector: 7 x 24.
pub type PlateDefectJacobian = SMatrix<f64, PLATE_STATE_COUNT, PARALLELOGRAM_PARAMETER_COUNT>;

type V3 = [f64; 3];

#[inline(always)]
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline(always)]
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline(always)]
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline(always)]
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline(always)]
fn scale(k: f64, a: V3) -> V3 {
    [k * a[0], k * a[1], k * a[2]]
}
const Z0: V3 = [0.0, 0.0, 1.0];

/// The pose of the plate with its small rotation: what the forward kinematics with
/// parallelogram defects returns.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlatePose {
    /// X, Y, Z of B'_0 and the plate angle theta, as in the paper's model.
    pub pose: Pose,
    /// omega (rad): the small rotation of the plate about B'_0, in R0, beyond theta's
    /// translation of its two halves; zero for perfect parallelograms (hypothesis i).
    pub rotation: [f64; 3],
}

impl PlatePose {
    /// (X, Y, Z, theta, omega_x, omega_y, omega_z).
    pub fn to_array(&self) -> [f64; PLATE_STATE_COUNT] {
        let [x, y, z, t] = self.pose.to_array();
        let [a, b, c] = self.rotation;
        [x, y, z, t, a, b, c]
    }

    /// From (X, Y, Z, theta, omega_x, omega_y, omega_z).
    pub fn from_array(s: [f64; PLATE_STATE_COUNT]) -> Self {
        Self {
            pose: Pose::new(s[0], s[1], s[2], s[3]),
            rotation: [s[4], s[5], s[6]],
        }
    }
}

/// One chain at a plate state and joint reading.
#[derive(Debug, Clone, Copy)]
struct ChainEval {
    /// |e|, e = A_i - B'_i being the paper's forearm vector (mm).
    e_norm: f64,
    /// c = e - omega x rho: the forearm's centre line with the plate turned (mm).
    c: V3,
    /// n = -e / |e|, from the arm tip to the plate.
    n: V3,
    /// k = v x n.
    k: V3,
    /// a - b = radial r + tangential t - plate radial u - plate vertical z0 (rad).
    bar_error: V3,
    /// k . omega - g (rad): the chain's orientation mismatch.
    mismatch: f64,
    /// r = (A - P) / l and t = (dA/dphi) / l: the arm's two directions normal to its axis.
    radial: V3,
    tangential: V3,
    u: V3,
    v: V3,
    rho: V3,
    /// dB'_i/dtheta and dB'_i/dh (zero for chains 0 and 1).
    plate_dtheta: V3,
    plate_dh: V3,
}

/// A direction of differentiation: how every input of a chain's equations moves.
#[derive(Debug, Clone, Copy, Default)]
struct Tangent {
    /// dA_i, dB'_i, drho_i (mm per unit).
    tip: V3,
    plate: V3,
    rho: V3,
    /// d r, d t, d u, d v.
    radial: V3,
    tangential: V3,
    u: V3,
    v: V3,
    /// d omega.
    rotation: V3,
    /// d(L_i^2) (mm^2 per unit).
    forearm_sq: f64,
    /// The direct derivative of g_i, for the defects, which enter g_i alone.
    g: f64,
}

/// The precomputed model of a geometry with non-perfect parallelograms
/// ([`Geometry::parallelogram`]); with `None` there, every result is the paper's model's
/// ([`Kinematics`]) with omega = 0. Build with [`Geometry::parallelogram_kinematics`].
#[derive(Debug, Clone, Copy)]
pub struct ParallelogramKinematics {
    model: Kinematics,
    chains: [ChainConstants; 4],
    parallelogram: Option<ParallelogramGeometry>,
    /// The parallelograms as used: [`Self::parallelogram`], or perfect ones with no lever arms
    /// and a unit spacing weight (which then does not matter: every g_i is zero).
    used: ParallelogramGeometry,
    h: f64,
}

impl Geometry {
    /// The model of this geometry with its parallelograms (see [`ParallelogramKinematics`]).
    pub fn parallelogram_kinematics(&self) -> ParallelogramKinematics {
        ParallelogramKinematics::new(self)
    }
}

impl ParallelogramKinematics {
    /// Precomputes the model of `geometry`.
    pub fn new(geometry: &Geometry) -> Self {
        Self {
            model: geometry.kinematics(),
            chains: std::array::from_fn(|i| ChainConstants::new(geometry, i)),
            parallelogram: geometry.parallelogram,
            used: geometry
                .parallelogram
                .unwrap_or_else(|| ParallelogramGeometry::perfect(1.0)),
            h: geometry.h,
        }
    }

    /// The model with perfect parallelograms (the paper's, with the tilts of the geometry).
    pub fn perfect(&self) -> &Kinematics {
        &self.model
    }

    /// The parallelograms, or `None` when they are perfect by construction.
    pub fn parallelogram(&self) -> Option<&ParallelogramGeometry> {
        self.parallelogram.as_ref()
    }

    fn eval(&self, state: &[f64; PLATE_STATE_COUNT], joints: &Joints) -> [ChainEval; 4] {
        let p = &self.used;
        let (sin_t, cos_t) = sin_cos(state[3]);
        let pose = Pose::new(state[0], state[1], state[2], state[3]);
        let omega = [state[4], state[5], state[6]];
        let h = self.h;
        std::array::from_fn(|i| {
            let cc = &self.chains[i];
            let par = &p.chains[i];
            let (sin_phi, cos_phi) = sin_cos(joints.0[i] + cc.q_offset);
            let b = cc.plate_point(&pose, h, sin_t, cos_t);
            let s = cc.state::<true>(b, sin_phi, cos_phi);
            let u = [cc.cos_alpha, cc.sin_alpha, 0.0];
            let v = [-cc.sin_alpha, cc.cos_alpha, 0.0];
            let (plate_dtheta, plate_dh, bar) = if cc.on_far_side {
                (
                    [-h * cos_t, -h * sin_t, 0.0],
                    [-sin_t, cos_t, 0.0],
                    [-h * sin_t, h * cos_t, 0.0],
                )
            } else {
                ([0.0; 3], [0.0; 3], [0.0; 3])
            };
            let rho = add(bar, par.plate_joint);
            let e = s.e;
            let e_norm = dot(e, e).sqrt();
            let n = scale(-1.0 / e_norm, e);
            let k = cross(v, n);
            let radial = s.arm_direction;
            let tangential = scale(1.0 / cc.arm, s.tip_velocity);
            let bar_error = sub(
                add(
                    scale(par.arm_bar_radial, radial),
                    scale(par.arm_bar_tangential, tangential),
                ),
                add(
                    scale(par.plate_bar_radial, u),
                    scale(par.plate_bar_vertical, Z0),
                ),
            );
            let spacing = par.bar_spacing;
            let g = par.rod_difference / spacing - par.spacing_difference / spacing * dot(n, v)
                + dot(n, bar_error);
            ChainEval {
                e_norm,
                c: sub(e, cross(omega, rho)),
                n,
                k,
                bar_error,
                mismatch: dot(k, omega) - g,
                radial,
                tangential,
                u,
                v,
                rho,
                plate_dtheta,
                plate_dh,
            }
        })
    }

    /// The derivative of chain `i`'s centre equation and of its share of the orientation
    /// equations along `t`.
    fn chain_derivative(&self, i: usize, ev: &ChainEval, omega: V3, t: &Tangent) -> (f64, V3) {
        let p = &self.used;
        let par = &p.chains[i];
        let spacing = par.bar_spacing;
        let de = sub(t.tip, t.plate);
        let dc = sub(sub(de, cross(t.rotation, ev.rho)), cross(omega, t.rho));
        let d_centre = 2.0 * dot(ev.c, dc) - t.forearm_sq;
        let dn = scale(-1.0 / ev.e_norm, sub(de, scale(dot(ev.n, de), ev.n)));
        let dk = add(cross(t.v, ev.n), cross(ev.v, dn));
        let d_bar = sub(
            add(
                scale(par.arm_bar_radial, t.radial),
                scale(par.arm_bar_tangential, t.tangential),
            ),
            scale(par.plate_bar_radial, t.u),
        );
        let dg = -par.spacing_difference / spacing * (dot(dn, ev.v) + dot(ev.n, t.v))
            + dot(dn, ev.bar_error)
            + dot(ev.n, d_bar)
            + t.g;
        let d_mismatch = dot(dk, omega) + dot(ev.k, t.rotation) - dg;
        let w = spacing * spacing;
        let d_orientation = scale(w, add(scale(ev.mismatch, dk), scale(d_mismatch, ev.k)));
        (d_centre, d_orientation)
    }

    /// The seven closure residuals at a plate state: f_0..f_3 (mm^2), then H (mm^2 rad).
    pub fn closure_residuals(
        &self,
        plate: &PlatePose,
        joints: &Joints,
    ) -> [f64; PLATE_STATE_COUNT] {
        let ev = self.eval(&plate.to_array(), joints);
        self.residuals_of(&ev)
    }

    fn residuals_of(&self, ev: &[ChainEval; 4]) -> [f64; PLATE_STATE_COUNT] {
        let p = &self.used;
        let mut out = [0.0; PLATE_STATE_COUNT];
        for i in 0..4 {
            let forearm = self.chains[i].forearm;
            out[i] = dot(ev[i].c, ev[i].c) - forearm * forearm;
            let w = p.chains[i].bar_spacing * p.chains[i].bar_spacing;
            for a in 0..3 {
                out[4 + a] += w * ev[i].k[a] * ev[i].mismatch;
            }
        }
        out
    }

    /// Writes the derivative of the seven residuals along one tangent per chain into `column`.
    fn column(
        &self,
        ev: &[ChainEval; 4],
        omega: V3,
        tangents: impl Fn(usize, &ChainEval) -> Option<Tangent>,
    ) -> [f64; PLATE_STATE_COUNT] {
        let mut out = [0.0; PLATE_STATE_COUNT];
        for i in 0..4 {
            if let Some(t) = tangents(i, &ev[i]) {
                let (dc, dh) = self.chain_derivative(i, &ev[i], omega, &t);
                out[i] = dc;
                for a in 0..3 {
                    out[4 + a] += dh[a];
                }
            }
        }
        out
    }

    fn state_jacobian_of(&self, ev: &[ChainEval; 4], omega: V3) -> PlateStateJacobian {
        let mut m = PlateStateJacobian::zeros();
        for var in 0..PLATE_STATE_COUNT {
            let col = self.column(ev, omega, |_, e| {
                let mut t = Tangent::default();
                match var {
                    0..=2 => t.plate[var] = 1.0,
                    3 => {
                        t.plate = e.plate_dtheta;
                        t.rho = e.plate_dtheta;
                    }
                    _ => t.rotation[var - 4] = 1.0,
                }
                Some(t)
            });
            m.set_column(var, &SVector::from(col));
        }
        m
    }

    /// d(closure)/d(X, Y, Z, theta, omega): 7 x 7.
    pub fn closure_jacobian_state(&self, plate: &PlatePose, joints: &Joints) -> PlateStateJacobian {
        let s = plate.to_array();
        let ev = self.eval(&s, joints);
        self.state_jacobian_of(&ev, plate.rotation)
    }

    /// The tangent of a change of chain i's arm angle phi_i (a joint or its offset).
    fn arm_angle_tangent(&self, i: usize, e: &ChainEval) -> Tangent {
        Tangent {
            tip: scale(self.chains[i].arm, e.tangential),
            radial: e.tangential,
            tangential: scale(-1.0, e.radial),
            ..Tangent::default()
        }
    }

    /// d(closure)/dq: 7 x 4 (column j touches the centre equation of chain j and H).
    pub fn closure_jacobian_joints(
        &self,
        plate: &PlatePose,
        joints: &Joints,
    ) -> PlateJointJacobian {
        let ev = self.eval(&plate.to_array(), joints);
        self.joint_jacobian_of(&ev, plate.rotation)
    }

    fn joint_jacobian_of(&self, ev: &[ChainEval; 4], omega: V3) -> PlateJointJacobian {
        let mut m = PlateJointJacobian::zeros();
        for j in 0..4 {
            let col = self.column(ev, omega, |i, e| {
                (i == j).then(|| self.arm_angle_tangent(i, e))
            });
            m.set_column(j, &SVector::from(col));
        }
        m
    }

    /// The tangent of parameter `index` of the extended vector, for chain `i`, or `None` when
    /// chain i does not see it.
    fn geometry_tangent(
        &self,
        index: usize,
        i: usize,
        e: &ChainEval,
        joints: &Joints,
    ) -> Option<Tangent> {
        let cc = &self.chains[i];
        if index == PARAMETER_COUNT - 1 {
            return cc.on_far_side.then_some(Tangent {
                plate: e.plate_dh,
                rho: e.plate_dh,
                ..Tangent::default()
            });
        }
        let (chain, local) = if index < PARAMETER_COUNT {
            (index / PARAMETERS_PER_CHAIN, index % PARAMETERS_PER_CHAIN)
        } else {
            (index - PARAMETER_COUNT, PARAMETERS_PER_CHAIN)
        };
        if chain != i {
            return None;
        }
        let (sin_phi, cos_phi) = sin_cos(joints.0[i] + cc.q_offset);
        let l = cc.arm;
        let mut t = Tangent::default();
        match local {
            0..=2 => t.tip[local] = 1.0,
            3 => {
                // du/dalpha = v, dv/dalpha = -u, dw/dalpha = sin(beta) u.
                let dw = scale(cc.sin_tilt, e.u);
                let dr = sub(scale(cos_phi, e.v), scale(sin_phi, dw));
                t.tip = scale(l, dr);
                t.radial = dr;
                t.tangential = scale(-1.0, add(scale(sin_phi, e.v), scale(cos_phi, dw)));
                t.u = e.v;
                t.v = scale(-1.0, e.u);
            }
            4 => t = self.arm_angle_tangent(i, e),
            5 => t.tip = e.radial,
            6 => t.forearm_sq = 2.0 * cc.forearm,
            _ => {
                // The tilt: dw/dbeta = -sin(beta) z0 - cos(beta) v.
                let dw = sub(scale(-cc.sin_tilt, Z0), scale(cc.cos_tilt, e.v));
                t.tip = scale(-l * sin_phi, dw);
                t.radial = scale(-sin_phi, dw);
                t.tangential = scale(-cos_phi, dw);
            }
        }
        Some(t)
    }

    /// d(closure)/dK over the 33 parameters of the extended vector: 7 x 33.
    pub fn closure_jacobian_geometry(
        &self,
        plate: &PlatePose,
        joints: &Joints,
    ) -> PlateGeometryJacobian {
        let ev = self.eval(&plate.to_array(), joints);
        self.geometry_jacobian_of(&ev, plate.rotation, joints)
    }

    fn geometry_jacobian_of(
        &self,
        ev: &[ChainEval; 4],
        omega: V3,
        joints: &Joints,
    ) -> PlateGeometryJacobian {
        let mut m = PlateGeometryJacobian::zeros();
        for index in 0..EXTENDED_PARAMETER_COUNT {
            let col = self.column(ev, omega, |i, e| self.geometry_tangent(index, i, e, joints));
            m.set_column(index, &SVector::from(col));
        }
        m
    }

    /// d(closure)/dp over the 24 defects: 7 x 24. The defects enter g_i alone, so only the
    /// orientation rows see them: dH/dp = -e_i^2 k_i dg_i/dp.
    pub fn closure_jacobian_defects(
        &self,
        plate: &PlatePose,
        joints: &Joints,
    ) -> PlateDefectJacobian {
        let ev = self.eval(&plate.to_array(), joints);
        self.defect_jacobian_of(&ev, plate.rotation)
    }

    fn defect_jacobian_of(&self, ev: &[ChainEval; 4], omega: V3) -> PlateDefectJacobian {
        let p = &self.used;
        let mut m = PlateDefectJacobian::zeros();
        for index in 0..PARALLELOGRAM_PARAMETER_COUNT {
            let (chain, local) = (index / DEFECTS_PER_CHAIN, index % DEFECTS_PER_CHAIN);
            let col = self.column(ev, omega, |i, e| {
                if i != chain {
                    return None;
                }
                let spacing = p.chains[i].bar_spacing;
                let g = match local {
                    0 => 1.0 / spacing,
                    1 => -dot(e.n, e.v) / spacing,
                    2 => dot(e.n, e.radial),
                    3 => dot(e.n, e.tangential),
                    4 => -dot(e.n, e.u),
                    _ => -e.n[2],
                };
                Some(Tangent {
                    g,
                    ..Tangent::default()
                })
            });
            m.set_column(index, &SVector::from(col));
        }
        m
    }

    /// The reflector's position in R0: B'_0 + reflector + omega x reflector (first order in
    /// omega), the reflector offset being [`ParallelogramGeometry::reflector`] (zero when there
    /// is no `[parallelogram]` section).
    pub fn reflector_point(&self, plate: &PlatePose) -> [f64; 3] {
        let r = self.used.reflector;
        add(add(plate.pose.position(), r), cross(plate.rotation, r))
    }

    /// d(reflector point)/d(X, Y, Z, theta, omega): `[I 0 -[r]x]` (3 x 7), with `[r]x` the
    /// cross-product matrix of the reflector offset.
    pub fn reflector_jacobian_state(&self) -> SMatrix<f64, 3, PLATE_STATE_COUNT> {
        let r = self.used.reflector;
        let mut m = SMatrix::<f64, 3, PLATE_STATE_COUNT>::zeros();
        for a in 0..3 {
            m[(a, a)] = 1.0;
            // d(omega x r)/d omega_b = e_b x r.
            let mut eb = [0.0; 3];
            eb[a] = 1.0;
            let col = cross(eb, r);
            for row in 0..3 {
                m[(row, 4 + a)] = col[row];
            }
        }
        m
    }

    /// Newton on the seven closure equations from a plate state, with the joints fixed.
    fn newton_state(
        &self,
        joints: &Joints,
        start: [f64; PLATE_STATE_COUNT],
        options: &FkmOptions,
    ) -> Result<PlatePose, ModelError> {
        let lever = self.chains[0].forearm;
        let mut s = start;
        let mut residual = f64::INFINITY;
        let mut previous_move = f64::INFINITY;
        for iteration in 1..=options.max_iterations {
            let ev = self.eval(&s, joints);
            let f = self.residuals_of(&ev);
            residual = (0..4)
                .map(|i| f[i].abs() / (2.0 * self.chains[i].forearm))
                .fold(0.0, f64::max);
            let jac = self.state_jacobian_of(&ev, [s[4], s[5], s[6]]);
            let step = solve7(&jac, &f).ok_or(ModelError::SingularJacobian {
                iterations: iteration,
                residual,
                pivot: 0.0,
            })?;
            for k in 0..PLATE_STATE_COUNT {
                s[k] -= step[k];
            }
            let moved = (step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
                .sqrt()
                .max((self.h * step[3]).abs())
                .max(lever * (step[4] * step[4] + step[5] * step[5] + step[6] * step[6]).sqrt());
            if !moved.is_finite() {
                break;
            }
            // As in the paper's FKM: Newton converges quadratically, so the error left after
            // this step is about moved^3 / previous^2, and stopping on that estimate saves the
            // final confirming iteration.
            let remaining_error = moved * moved * (moved / (previous_move * previous_move));
            if moved <= options.tolerance
                || (moved < 1e-3 && remaining_error <= 0.01 * options.tolerance)
            {
                return Ok(PlatePose::from_array(s));
            }
            previous_move = moved;
        }
        Err(ModelError::NotConverged {
            iterations: options.max_iterations,
            residual,
        })
    }

    /// Forward kinematics from a guess: the paper's warm FKM ([`Kinematics::fkm`]), then Newton
    /// on the seven equations from there with omega = 0. Without a `[parallelogram]` section,
    /// the paper's pose and omega = 0.
    pub fn fkm(&self, joints: &Joints, guess: &Pose) -> Result<PlatePose, ModelError> {
        let pose = self.model.fkm(joints, guess)?;
        self.refine(joints, pose)
    }

    /// Forward kinematics from no guess: the paper's cold FKM ([`Kinematics::fkm_cold`], the
    /// assembly mode of the home pose), then Newton on the seven equations.
    pub fn fkm_cold(&self, joints: &Joints) -> Result<PlatePose, ModelError> {
        let pose = self.model.fkm_cold(joints)?;
        self.refine(joints, pose)
    }

    /// [`Self::fkm`] with the assembly mode of the paper's pose it starts from (the defects
    /// move the pose by much less than the distance between two modes), so that a caller can
    /// follow each reading on its branch as it does with [`Kinematics::fkm_with_mode`].
    pub fn fkm_with_mode(
        &self,
        joints: &Joints,
        guess: &Pose,
    ) -> Result<(PlatePose, AssemblyMode), ModelError> {
        let (pose, mode) = self.model.fkm_with_mode(joints, guess)?;
        Ok((self.refine(joints, pose)?, mode))
    }

    fn refine(&self, joints: &Joints, pose: Pose) -> Result<PlatePose, ModelError> {
        if self.parallelogram.is_none() {
            return Ok(PlatePose {
                pose,
                rotation: [0.0; 3],
            });
        }
        let [x, y, z, t] = pose.to_array();
        self.newton_state(joints, [x, y, z, t, 0.0, 0.0, 0.0], &FkmOptions::default())
    }

    /// Inverse kinematics: the joints that put B'_0 at `pose`, and the plate rotation omega
    /// they leave. Newton on the seven equations in (q, omega) from the paper's IKM and
    /// omega = 0; without a `[parallelogram]` section, the paper's IKM and omega = 0.
    pub fn ikm(&self, pose: &Pose) -> Result<(Joints, [f64; 3]), ModelError> {
        let q0 = self.model.ikm(pose)?;
        if self.parallelogram.is_none() {
            return Ok((q0, [0.0; 3]));
        }
        self.ikm_from(pose, q0)
    }

    /// Newton in (q, omega) from the joints `q0` of the paper's IKM and omega = 0.
    fn ikm_from(&self, pose: &Pose, q0: Joints) -> Result<(Joints, [f64; 3]), ModelError> {
        let options = FkmOptions::default();
        let [x, y, z, t] = pose.to_array();
        let mut q = q0;
        let mut omega = [0.0; 3];
        let mut residual = f64::INFINITY;
        for iteration in 1..=options.max_iterations {
            let s = [x, y, z, t, omega[0], omega[1], omega[2]];
            let ev = self.eval(&s, &q);
            let f = self.residuals_of(&ev);
            residual = (0..4)
                .map(|i| f[i].abs() / (2.0 * self.chains[i].forearm))
                .fold(0.0, f64::max);
            let dq = self.joint_jacobian_of(&ev, omega);
            let ds = self.state_jacobian_of(&ev, omega);
            let mut jac = PlateStateJacobian::zeros();
            for r in 0..PLATE_STATE_COUNT {
                for c in 0..4 {
                    jac[(r, c)] = dq[(r, c)];
                }
                for c in 4..PLATE_STATE_COUNT {
                    jac[(r, c)] = ds[(r, c)];
                }
            }
            let step = solve7(&jac, &f).ok_or(ModelError::SingularJacobian {
                iterations: iteration,
                residual,
                pivot: 0.0,
            })?;
            for i in 0..4 {
                q.0[i] -= step[i];
            }
            for a in 0..3 {
                omega[a] -= step[4 + a];
            }
            let moved = (0..4)
                .map(|i| (self.chains[i].arm * step[i]).abs())
                .fold(0.0, f64::max)
                .max(
                    self.chains[0].forearm
                        * (step[4] * step[4] + step[5] * step[5] + step[6] * step[6]).sqrt(),
                );
            if !moved.is_finite() {
                break;
            }
            if moved <= options.tolerance {
                return Ok((q, omega));
            }
        }
        Err(ModelError::NotConverged {
            iterations: options.max_iterations,
            residual,
        })
    }

    /// [`Self::fkm`] of many readings: the paper's vectorised [`Kinematics::fkm_batch`] for
    /// the start of each, in chunks on the stack, then the scalar Newton on the seven
    /// equations, one reading at a time (the defects have no lane kernel: cost in
    /// `docs/performance.md`, "Non-perfect parallelograms"). Allocates nothing. The first
    /// failure is returned as [`ModelError::Batch`] with its index.
    ///
    /// # Panics
    /// If `guesses` or `out` is shorter than `joints`.
    pub fn fkm_batch(
        &self,
        joints: &[Joints],
        guesses: &[Pose],
        out: &mut [PlatePose],
    ) -> Result<(), ModelError> {
        assert!(
            guesses.len() >= joints.len() && out.len() >= joints.len(),
            "fkm_batch: short slices"
        );
        let mut starts = [Pose::default(); BATCH_CHUNK];
        for (chunk, first) in (0..joints.len()).step_by(BATCH_CHUNK).enumerate() {
            let last = (first + BATCH_CHUNK).min(joints.len());
            let n = last - first;
            self.model
                .fkm_batch(
                    &joints[first..last],
                    &guesses[first..last],
                    &mut starts[..n],
                )
                .map_err(|e| offset_batch_error(e, chunk * BATCH_CHUNK))?;
            for k in 0..n {
                out[first + k] =
                    self.refine(&joints[first + k], starts[k])
                        .map_err(|e| ModelError::Batch {
                            index: first + k,
                            source: Box::new(e),
                        })?;
            }
        }
        Ok(())
    }

    /// [`Self::ikm`] of many poses: the paper's vectorised [`Kinematics::ikm_batch`] for the
    /// start of each, then the scalar Newton in (q, omega). Allocates nothing; the first failure
    /// is returned as [`ModelError::Batch`] with its index.
    ///
    /// # Panics
    /// If `joints` or `rotations` is shorter than `poses`.
    pub fn ikm_batch(
        &self,
        poses: &[Pose],
        joints: &mut [Joints],
        rotations: &mut [[f64; 3]],
    ) -> Result<(), ModelError> {
        assert!(
            joints.len() >= poses.len() && rotations.len() >= poses.len(),
            "ikm_batch: short slices"
        );
        self.model.ikm_batch(poses, &mut joints[..poses.len()])?;
        if self.parallelogram.is_none() {
            rotations[..poses.len()].fill([0.0; 3]);
            return Ok(());
        }
        for (k, pose) in poses.iter().enumerate() {
            let (q, omega) = self
                .ikm_from(pose, joints[k])
                .map_err(|e| ModelError::Batch {
                    index: k,
                    source: Box::new(e),
                })?;
            joints[k] = q;
            rotations[k] = omega;
        }
        Ok(())
    }

    /// d(X, Y, Z, theta, omega)/dq = -(df/ds)^-1 df/dq (7 x 4), by the implicit function
    /// theorem, at a solution of the closure.
    pub fn state_sensitivity_joints(
        &self,
        plate: &PlatePose,
        joints: &Joints,
    ) -> Result<PlateJointJacobian, ModelError> {
        let ev = self.eval(&plate.to_array(), joints);
        let inv = self.inverse_state_jacobian(&ev, plate.rotation)?;
        Ok(-inv * self.joint_jacobian_of(&ev, plate.rotation))
    }

    /// d(X, Y, Z, theta, omega)/dK over the extended vector (7 x 33), at a solution.
    pub fn state_sensitivity_geometry(
        &self,
        plate: &PlatePose,
        joints: &Joints,
    ) -> Result<PlateGeometryJacobian, ModelError> {
        let ev = self.eval(&plate.to_array(), joints);
        let inv = self.inverse_state_jacobian(&ev, plate.rotation)?;
        Ok(-inv * self.geometry_jacobian_of(&ev, plate.rotation, joints))
    }

    /// d(X, Y, Z, theta, omega)/dp over the defects (7 x 24), at a solution.
    pub fn state_sensitivity_defects(
        &self,
        plate: &PlatePose,
        joints: &Joints,
    ) -> Result<PlateDefectJacobian, ModelError> {
        let ev = self.eval(&plate.to_array(), joints);
        let inv = self.inverse_state_jacobian(&ev, plate.rotation)?;
        Ok(-inv * self.defect_jacobian_of(&ev, plate.rotation))
    }

    fn inverse_state_jacobian(
        &self,
        ev: &[ChainEval; 4],
        omega: V3,
    ) -> Result<PlateStateJacobian, ModelError> {
        let jac = self.state_jacobian_of(ev, omega);
        let residual = self
            .residuals_of(ev)
            .iter()
            .take(4)
            .zip(&self.chains)
            .map(|(f, c)| f.abs() / (2.0 * c.forearm))
            .fold(0.0, f64::max);
        jac.try_inverse().ok_or(ModelError::SingularJacobian {
            iterations: 0,
            residual,
            pivot: 0.0,
        })
    }
}

/// Readings per chunk of the batch FKM's start (on the stack).
const BATCH_CHUNK: usize = 64;

/// A batch error of a chunk, with its index moved to the whole batch's.
fn offset_batch_error(e: ModelError, offset: usize) -> ModelError {
    match e {
        ModelError::Batch { index, source } => ModelError::Batch {
            index: index + offset,
            source,
        },
        other => other,
    }
}

/// Solves J x = f by LU with partial pivoting on the stack; `None` when J is singular or the
/// solution is not finite.
fn solve7(
    jac: &PlateStateJacobian,
    f: &[f64; PLATE_STATE_COUNT],
) -> Option<[f64; PLATE_STATE_COUNT]> {
    let x = jac.lu().solve(&SVector::from(*f))?;
    x.iter()
        .all(|v| v.is_finite())
        .then(|| std::array::from_fn(|k| x[k]))
}
