//! The closure equations of the four chains, and everything built on them: IKM, FKM and the
//! closure derivatives. The maths of one chain is written once, in [`ChainConstants`].

use nalgebra::{Matrix4, SMatrix, Vector4};

use crate::error::ColdFkmCheck;
use crate::geometry::tilt_index;
use crate::scalar::{sin_cos, wrap_angle};
use crate::{
    EXTENDED_PARAMETER_COUNT, Geometry, Joints, ModelError, PARAMETER_COUNT, PARAMETERS_PER_CHAIN,
    Pose,
};

/// The Jacobian of the closure residuals with respect to the 29 parameters (4 x 29).
pub type GeometryJacobian = SMatrix<f64, 4, PARAMETER_COUNT>;

/// The Jacobian with respect to the 33 parameters of the extended vector (4 x 33): the 29 of
/// [`GeometryJacobian`], then the tilts.
pub type ExtendedGeometryJacobian = SMatrix<f64, 4, EXTENDED_PARAMETER_COUNT>;

/// Constants of one chain that do not change with pose or joints: hoisted out of every loop.
///
/// The methods with a `const TILTED: bool` parameter are written twice over: with `TILTED`
/// the motor axis may be tilted (the extension), without it they are the paper's formulas,
/// operation for operation as before the extension, so that the paper's model pays nothing for
/// it. [`Kinematics`] picks one per geometry; for a zero tilt both give the same numbers.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChainConstants {
    pub(crate) p: [f64; 3],
    pub(crate) cos_alpha: f64,
    pub(crate) sin_alpha: f64,
    pub(crate) q_offset: f64,
    pub(crate) arm: f64,
    pub(crate) forearm: f64,
    /// l^2 - L^2, the constant part of K_i.
    pub(crate) arm_sq_minus_forearm_sq: f64,
    /// Whether B'_i is offset by h from B'_0 (chains 2 and 3).
    pub(crate) on_far_side: bool,
    /// sin and cos of the tilt beta_i.
    pub(crate) sin_tilt: f64,
    pub(crate) cos_tilt: f64,
    /// w_i = cos(beta) z0 - sin(beta) v_i = (sin beta sin alpha, -sin beta cos alpha, cos beta):
    /// with u_i, the plane the arm turns in; z0 when the axis is not tilted.
    pub(crate) w: [f64; 3],
}

/// One chain's row of [`IkmDerivatives`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChainDerivatives {
    joint: f64,
    df_dq: f64,
    dq_dpose: [f64; 4],
    dq_dchain: [f64; PARAMETERS_PER_CHAIN],
    dq_dh: f64,
    dq_dtilt: f64,
}

/// The state of one chain at a given pose and joint reading.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChainState {
    /// e = A_i - B'_i (mm).
    pub(crate) e: [f64; 3],
    /// (A_i - P_i) / l_i = cos(phi) u_i - sin(phi) w_i: the unit vector along the arm.
    pub(crate) arm_direction: [f64; 3],
    /// dA_i / dphi_i = -l (sin(phi) u_i + cos(phi) w_i): the arm tip velocity per radian.
    pub(crate) tip_velocity: [f64; 3],
    pub(crate) cos_phi: f64,
}

#[inline(always)]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl ChainConstants {
    pub(crate) fn new(geometry: &Geometry, chain: usize) -> Self {
        let c = &geometry.chains[chain];
        let (sin_alpha, cos_alpha) = c.alpha.sin_cos();
        let (sin_tilt, cos_tilt) = c.tilt.sin_cos();
        Self {
            p: [c.xp, c.yp, c.zp],
            cos_alpha,
            sin_alpha,
            q_offset: c.q_offset,
            arm: c.arm,
            forearm: c.forearm,
            arm_sq_minus_forearm_sq: c.arm * c.arm - c.forearm * c.forearm,
            on_far_side: chain >= 2,
            sin_tilt,
            cos_tilt,
            w: [sin_tilt * sin_alpha, -sin_tilt * cos_alpha, cos_tilt],
        }
    }

    /// The arm tip A_i = P_i + l (cos(phi) u_i - sin(phi) w_i) (eq. 8, with w_i = z0 when not
    /// tilted) for the geometric arm angle phi = q + q_offset.
    #[inline(always)]
    pub(crate) fn arm_tip<const TILTED: bool>(&self, sin_phi: f64, cos_phi: f64) -> [f64; 3] {
        if TILTED {
            let (lc, ls) = (self.arm * cos_phi, self.arm * sin_phi);
            [
                self.p[0] + lc * self.cos_alpha - ls * self.w[0],
                self.p[1] + lc * self.sin_alpha - ls * self.w[1],
                self.p[2] - ls * self.w[2],
            ]
        } else {
            [
                self.p[0] + self.arm * cos_phi * self.cos_alpha,
                self.p[1] + self.arm * cos_phi * self.sin_alpha,
                self.p[2] - self.arm * sin_phi,
            ]
        }
    }

    /// The closure state for a plate point `b` = B'_i and arm angle phi.
    #[inline(always)]
    pub(crate) fn state<const TILTED: bool>(
        &self,
        b: [f64; 3],
        sin_phi: f64,
        cos_phi: f64,
    ) -> ChainState {
        let a = self.arm_tip::<TILTED>(sin_phi, cos_phi);
        let (ca, sa) = (self.cos_alpha, self.sin_alpha);
        let arm_direction = if TILTED {
            let w = self.w;
            [
                cos_phi * ca - sin_phi * w[0],
                cos_phi * sa - sin_phi * w[1],
                -sin_phi * w[2],
            ]
        } else {
            [cos_phi * ca, cos_phi * sa, -sin_phi]
        };
        ChainState {
            e: [a[0] - b[0], a[1] - b[1], a[2] - b[2]],
            arm_direction,
            tip_velocity: self.tip_velocity::<TILTED>(sin_phi, cos_phi),
            cos_phi,
        }
    }

    /// dA_i/dphi_i = -l (sin(phi) u_i + cos(phi) w_i), the arm tip velocity per radian.
    #[inline(always)]
    pub(crate) fn tip_velocity<const TILTED: bool>(&self, sin_phi: f64, cos_phi: f64) -> [f64; 3] {
        let (ca, sa) = (self.cos_alpha, self.sin_alpha);
        if TILTED {
            let w = self.w;
            [
                -self.arm * (sin_phi * ca + cos_phi * w[0]),
                -self.arm * (sin_phi * sa + cos_phi * w[1]),
                -self.arm * cos_phi * w[2],
            ]
        } else {
            [
                -self.arm * sin_phi * ca,
                -self.arm * sin_phi * sa,
                -self.arm * cos_phi,
            ]
        }
    }

    /// df_i/dalpha_i = 2 l (cos(phi) e . v_i - sin(phi) sin(beta) e . u_i), from dv_i/dalpha =
    /// -u_i and dw_i/dalpha = sin(beta) u_i; 2 l cos(phi) e . v_i untilted.
    #[inline(always)]
    fn alpha_derivative<const TILTED: bool>(&self, s: &ChainState) -> f64 {
        let e = s.e;
        let (ca, sa) = (self.cos_alpha, self.sin_alpha);
        if TILTED {
            let ev = -e[0] * sa + e[1] * ca;
            let eu = e[0] * ca + e[1] * sa;
            let sin_phi = s.sin_phi::<TILTED>(self);
            2.0 * self.arm * (s.cos_phi * ev - sin_phi * self.sin_tilt * eu)
        } else {
            2.0 * self.arm * s.cos_phi * (-e[0] * sa + e[1] * ca)
        }
    }

    /// df_i/dbeta_i = 2 l sin(phi) (sin(beta) e_z + cos(beta) e . v_i), from
    /// dw_i/dbeta = -sin(beta) z0 - cos(beta) v_i; 2 l sin(phi) e . v_i untilted.
    #[inline(always)]
    fn tilt_derivative<const TILTED: bool>(&self, s: &ChainState) -> f64 {
        let e = s.e;
        let ev = -e[0] * self.sin_alpha + e[1] * self.cos_alpha;
        let sin_phi = s.sin_phi::<TILTED>(self);
        if TILTED {
            2.0 * self.arm * sin_phi * (self.sin_tilt * e[2] + self.cos_tilt * ev)
        } else {
            2.0 * self.arm * sin_phi * ev
        }
    }

    /// The coefficients (I, J, K) of eq. 10, `I sin(phi) + J cos(phi) + K = 0`, for the plate
    /// point `b`. Derived from |A_i - B'_i|^2 = L_i^2 with d = B'_i - P_i:
    /// `I = 2 l (d . w_i)` (`2 l d_z` untilted), `J = -2 l (d . u_i)`, `K = l^2 - L^2 + |d|^2`.
    #[inline(always)]
    pub(crate) fn ijk<const TILTED: bool>(&self, b: [f64; 3]) -> (f64, f64, f64) {
        let d = [b[0] - self.p[0], b[1] - self.p[1], b[2] - self.p[2]];
        let du = d[0] * self.cos_alpha + d[1] * self.sin_alpha;
        let dw = if TILTED { dot(d, self.w) } else { d[2] };
        let two_l = 2.0 * self.arm;
        (
            two_l * dw,
            -two_l * du,
            self.arm_sq_minus_forearm_sq + dot(d, d),
        )
    }

    /// The IKM root of this chain for the plate point `b` (eq. 16-17) as the quotient
    /// tan(phi/2) = num / den, on the branch par4 uses: `(J + K) / (sqrt(Delta) - I)`, which is
    /// the paper's `(-I - sqrt(Delta)) / (K - J)` written without its cancellation, or that
    /// quotient itself when it has the larger denominator.
    ///
    /// Also returns sqrt(Delta).
    #[inline(always)]
    fn half_angle_tangent<const TILTED: bool>(
        &self,
        chain: usize,
        b: [f64; 3],
    ) -> Result<(f64, f64, f64), ModelError> {
        let (i, j, k) = self.ijk::<TILTED>(b);
        let discriminant = i * i + j * j - k * k;
        if !(discriminant >= 0.0) {
            return Err(ModelError::Unreachable {
                chain,
                discriminant,
            });
        }
        let root = discriminant.sqrt();
        // Both quotients are tan(phi/2); take the one with the larger denominator.
        Ok(if (root - i).abs() >= (k - j).abs() {
            (j + k, root - i, root)
        } else {
            (-i - root, k - j, root)
        })
    }

    /// The joint reading that closes this chain for the plate point `b` (eq. 16-17).
    #[inline(always)]
    pub(crate) fn joint<const TILTED: bool>(
        &self,
        chain: usize,
        b: [f64; 3],
    ) -> Result<f64, ModelError> {
        let (num, den, _) = self.half_angle_tangent::<TILTED>(chain, b)?;
        Ok(wrap_angle(2.0 * crate::scalar::atan2(num, den)) - self.q_offset)
    }

    /// The joint of [`Self::joint`] for the plate point `b` and its derivatives: one evaluation
    /// of the chain, lean enough for the inverse identification's inner loop.
    ///
    /// sin and cos of the arm angle come from the half-angle tangent t = num / den, not from
    /// another call of sin and cos. With d = B'_i - P_i (mm) and
    /// e = A_i - B'_i = l (cos phi u_i - sin phi w_i) - d, df_i/dz for each variable z is the
    /// closure derivative of [`Kinematics::closure_jacobian_pose`] and
    /// [`Kinematics::closure_jacobian_geometry`], and dq_i/dz = -(df_i/dz) / (df_i/dq_i).
    #[inline(always)]
    fn joint_derivatives<const TILTED: bool>(
        &self,
        chain: usize,
        b: [f64; 3],
        h: f64,
        sin_t: f64,
        cos_t: f64,
    ) -> Result<ChainDerivatives, ModelError> {
        let (num, den, root) = self.half_angle_tangent::<TILTED>(chain, b)?;
        let q = wrap_angle(2.0 * crate::scalar::atan2(num, den)) - self.q_offset;
        // On par4's root, df/dphi = -sqrt(Delta): with f = g(t) / (1 + t^2),
        // g(t) = (K - J) t^2 + 2 I t + (J + K) and dt/dphi = (1 + t^2) / 2, df/dphi = g'(t) / 2
        // = (K - J) t + I, which is -sqrt(Delta) at t = (-I - sqrt(Delta)) / (K - J). So the
        // division by num^2 + den^2 (for sin and cos of phi) and the division by df/dphi share
        // one reciprocal.
        let tangent_sq = num * num + den * den;
        let reciprocal = 1.0 / (tangent_sq * root);
        let (scale, m) = if reciprocal > 0.0 && reciprocal < f64::INFINITY {
            (reciprocal * root, reciprocal * tangent_sq)
        } else if root > 0.0 && root < f64::INFINITY {
            // The product over- or underflowed (lengths far beyond a robot's): divide twice.
            (1.0 / tangent_sq, 1.0 / root)
        } else {
            return Err(ModelError::SerialSingularity {
                chain,
                derivative: -root,
            });
        };
        let d_phi = -root;
        let (sin_phi, cos_phi) = sin_cos_of_half_angle_tangent(num, den, scale);
        let (ca, sa) = (self.cos_alpha, self.sin_alpha);
        let lc = self.arm * cos_phi;
        let ls = self.arm * sin_phi;
        let e = if TILTED {
            let w = self.w;
            [
                lc * ca - ls * w[0] - (b[0] - self.p[0]),
                lc * sa - ls * w[1] - (b[1] - self.p[1]),
                -ls * w[2] - (b[2] - self.p[2]),
            ]
        } else {
            [
                lc * ca - (b[0] - self.p[0]),
                lc * sa - (b[1] - self.p[1]),
                -ls - (b[2] - self.p[2]),
            ]
        };
        // e . u_i, e . v_i (v_i = z0 x u_i = (-sin alpha, cos alpha, 0)) and e . w_i.
        let eu = e[0] * ca + e[1] * sa;
        let ev = e[1] * ca - e[0] * sa;
        let ew = if TILTED { dot(e, self.w) } else { e[2] };
        // dq/dP = 2 e m, and dq/d(X, Y, Z) = -dq/dP.
        let dp = [2.0 * e[0] * m, 2.0 * e[1] * m, 2.0 * e[2] * m];
        let d_theta = if self.on_far_side {
            2.0 * h * (e[0] * cos_t + e[1] * sin_t) * m
        } else {
            0.0
        };
        let (d_alpha, d_tilt) = if TILTED {
            (
                2.0 * (lc * ev - ls * self.sin_tilt * eu),
                2.0 * ls * (self.sin_tilt * e[2] + self.cos_tilt * ev),
            )
        } else {
            (2.0 * lc * ev, 2.0 * ls * ev)
        };
        Ok(ChainDerivatives {
            joint: q,
            df_dq: d_phi,
            dq_dpose: [-dp[0], -dp[1], -dp[2], d_theta],
            dq_dchain: [
                dp[0],
                dp[1],
                dp[2],
                d_alpha * m,
                // -(df/dphi) / (df/dphi), exactly.
                -1.0,
                2.0 * (cos_phi * eu - sin_phi * ew) * m,
                -2.0 * self.forearm * m,
            ],
            dq_dh: if self.on_far_side {
                2.0 * (e[0] * sin_t - e[1] * cos_t) * m
            } else {
                0.0
            },
            dq_dtilt: d_tilt * m,
        })
    }

    /// B'_i for a pose, given sin and cos of theta.
    #[inline(always)]
    pub(crate) fn plate_point(
        &self,
        pose: &Pose,
        h: f64,
        sin_theta: f64,
        cos_theta: f64,
    ) -> [f64; 3] {
        if self.on_far_side {
            [pose.x - h * sin_theta, pose.y + h * cos_theta, pose.z]
        } else {
            [pose.x, pose.y, pose.z]
        }
    }
}

impl ChainState {
    /// sin(phi), from the arm direction cos(phi) u_i - sin(phi) w_i (u_i . w_i = 0).
    #[inline(always)]
    fn sin_phi<const TILTED: bool>(&self, c: &ChainConstants) -> f64 {
        if TILTED {
            -dot(self.arm_direction, c.w)
        } else {
            -self.arm_direction[2]
        }
    }

    /// f_i = |A_i - B'_i|^2 - L_i^2 (mm^2).
    #[inline(always)]
    pub(crate) fn residual(&self, forearm: f64) -> f64 {
        dot(self.e, self.e) - forearm * forearm
    }

    /// df_i/dphi_i = 2 e . dA/dphi.
    #[inline(always)]
    pub(crate) fn d_phi(&self) -> f64 {
        2.0 * dot(self.e, self.tip_velocity)
    }
}

/// An assembly mode of the robot: the sign of det(df/dx), the closure Jacobian with respect to
/// the pose. The forward kinematics has several solutions for the same joints; solutions with
/// different signs are different assemblies, separated by a parallel singularity (det = 0),
/// where a pose has no mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AssemblyMode {
    /// det(df/dx) > 0.
    Positive,
    /// det(df/dx) < 0.
    Negative,
}

impl AssemblyMode {
    /// The mode of a determinant of df/dx: `None` for zero, NaN or an infinity.
    pub fn of_determinant(det: f64) -> Option<Self> {
        if !det.is_finite() || det == 0.0 {
            None
        } else if det > 0.0 {
            Some(Self::Positive)
        } else {
            Some(Self::Negative)
        }
    }

    /// The sign of the determinant, +1 or -1.
    pub const fn sign(self) -> f64 {
        match self {
            Self::Positive => 1.0,
            Self::Negative => -1.0,
        }
    }
}

/// sin and cos of phi = 2 atan2(num, den), from the quotient itself: 2 n d s and
/// (d - n)(d + n) s, `scale` s being 1 / (n^2 + d^2) (as [`ChainConstants::joint_derivatives`]
/// computes it, from a reciprocal it shares). Within a few eps of libm's sin and cos of the
/// rounded phi (unit test `half_angle_sin_cos_matches_libm`).
#[inline(always)]
pub(crate) fn sin_cos_of_half_angle_tangent(num: f64, den: f64, scale: f64) -> (f64, f64) {
    (2.0 * num * den * scale, (den - num) * (den + num) * scale)
}

/// The joints of a pose and their derivatives, from one evaluation of the four chains: what the
/// inverse (joint-residual) identification needs at every point ([`Kinematics::ikm_derivatives`]).
///
/// Each chain's closure f_i(x, q_i, K) = 0 involves only its own joint, so by the implicit
/// function theorem dq_i/dz = -(df_i/dz) / (df_i/dq_i) for any variable z: row i of every
/// derivative below is chain i's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkmDerivatives {
    /// q = IKM(pose), the same values as [`Kinematics::ikm`].
    pub joints: Joints,
    /// dq_i / d(X, Y, Z, theta): row i is chain i (rad/mm, and rad/rad for theta).
    pub dq_dpose: [[f64; 4]; 4],
    /// dq_i / dK for the 7 parameters of chain i, in vector order
    /// (xp, yp, zp, alpha, q_offset, arm, forearm): rad/mm or rad/rad. The joint of chain i
    /// depends on no other chain's parameters; dq_i/dq_offset_i is exactly -1.
    pub dq_dchain: [[f64; PARAMETERS_PER_CHAIN]; 4],
    /// dq_i / dh (rad/mm): zero for chains 0 and 1, whose plate point does not depend on h.
    pub dq_dh: [f64; 4],
    /// df_i/dq_i (mm^2/rad), the closure derivative, which is -sqrt(Delta_i) on par4's branch;
    /// |df_i/dq_i| / (2 l_i L_i) is the serial margin of [`crate::SingularityMeasures`].
    pub df_dq: [f64; 4],
    /// dq_i / dbeta_i (rad/rad): the derivative with respect to the tilt of chain i's motor
    /// axis (entry 29 + i of the extended vector), nonzero even where the tilt is zero.
    pub dq_dtilt: [f64; 4],
}

impl IkmDerivatives {
    /// Row `chain` of dq/dK over the 29 parameters (the chain's 7 and h; zero elsewhere).
    ///
    /// # Panics
    /// If `chain` is not 0..=3.
    pub fn geometry_row(&self, chain: usize) -> [f64; PARAMETER_COUNT] {
        let mut row = [0.0; PARAMETER_COUNT];
        row[chain * PARAMETERS_PER_CHAIN..(chain + 1) * PARAMETERS_PER_CHAIN]
            .copy_from_slice(&self.dq_dchain[chain]);
        row[PARAMETER_COUNT - 1] = self.dq_dh[chain];
        row
    }

    /// Row `chain` of dq/dK over the 33 parameters of the extended vector: the 29 of
    /// [`Self::geometry_row`], then the tilts (only chain `chain`'s is nonzero).
    ///
    /// # Panics
    /// If `chain` is not 0..=3.
    pub fn extended_geometry_row(&self, chain: usize) -> [f64; EXTENDED_PARAMETER_COUNT] {
        let mut row = [0.0; EXTENDED_PARAMETER_COUNT];
        row[..PARAMETER_COUNT].copy_from_slice(&self.geometry_row(chain));
        row[tilt_index(chain)] = self.dq_dtilt[chain];
        row
    }
}

/// The most Newton's correction of a continuation step of the cold FKM may be, as a fraction
/// of the step's predicted motion (mm, the turn counted as h theta). The Euler prediction's
/// error grows as the square of the step, so an honest step's correction is a small fraction
/// of its motion, while a landing on another closure solution of the same determinant sign is
/// a correction of the order of the motion: with a bound of 1, the continuation of the cold
/// FKM was seen to accept corrections of 35 and 119 mm on predicted motions of 204 and 198 mm
/// and to end 24.6 mm from the pose of its assembly mode (`fixtures/cold_fkm/`).
pub const COLD_CORRECTION_RATIO: f64 = 0.25;

/// How near the path of joints the cold FKM's continuation keeps its points inside the path
/// (mm): the error its Newton corrector leaves there, as estimated from the quadratic
/// convergence. The next step predicts from the point and its corrector removes the error, so
/// the point only has to be near the path, and the correction each step measures only has to
/// be exact to a small part of itself: the estimate can be a few times short, but the points
/// stay within 2e-3 mm of the path and 2e-4 of the correction (unit test
/// `points_near_the_path_are_close_to_it_for_the_correction_they_measure`), against a
/// correction allowed to be a quarter of the motion.
const COLD_PATH_TOLERANCE_MM: f64 = 1e-4;

/// The step below which the Newton of the cold FKM's last continuation step has converged on
/// its answer (mm). Convergence being quadratic, the error left after a step of 1e-6 mm is of
/// the order of 1e-15 mm, at the rounding of the coordinates: the answer's closure error is
/// that of an answer polished by the warm FKM.
const COLD_LAST_STEP_MM: f64 = 1e-6;

/// How closely the IKM of a cold FKM answer must give back the joints (rad). The final Newton
/// solve leaves a closure error below 1e-10 mm, a joint error of about 1e-12 rad.
pub const COLD_JOINT_TOLERANCE_RAD: f64 = 1e-9;

/// Options of the Newton forward kinematics (eq. 18).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FkmOptions {
    /// Converged when the last Newton step moved B'0 by less than this and h * dtheta is also
    /// below it (mm). The step bounds the error, since convergence is quadratic.
    pub tolerance: f64,
    /// Iteration limit.
    pub max_iterations: usize,
}

impl Default for FkmOptions {
    fn default() -> Self {
        Self {
            tolerance: 1e-10,
            max_iterations: 30,
        }
    }
}

/// The kinematic model of one geometry, with everything that does not depend on the pose
/// precomputed, the start of the cold FKM included. Cheap to build (one IKM and one Jacobian
/// at the home pose beyond the constants of each chain): identification builds one per
/// iterate.
#[derive(Debug, Clone, Copy)]
pub struct Kinematics {
    geometry: Geometry,
    pub(crate) chains: [ChainConstants; 4],
    /// Whether some motor axis is tilted: the chains' formulas with tilt, or the paper's.
    pub(crate) tilted: bool,
    /// The start of [`Kinematics::fkm_cold`] at [`Geometry::home_pose`], or `None` when the
    /// home pose is unreachable or singular (then `fkm_cold` reports why).
    cold_start: Option<ColdStart>,
}

/// Where the continuation of the cold FKM starts: a home pose, its joints, and the
/// linearisation of the closure there.
#[derive(Debug, Clone, Copy)]
struct ColdStart {
    home: Pose,
    joints: Joints,
    linearisation: Linearisation,
}

/// The linearisation of the closure at a point: (df/dx)^-1, det(df/dx) and the diagonal of
/// df/dq, all the continuation of the cold FKM needs to predict its next step and to watch the
/// sign of the determinant. Newton returns the one at its last iterate, whose distance to the
/// answer is the last step: below 1e-6 mm at the end of the path, a fraction of a millimetre
/// inside it, where it only sets the direction of the next prediction (an error of a
/// thousandth of its motion, against corrections of a tenth of it).
#[derive(Debug, Clone, Copy)]
struct Linearisation {
    inverse: [[f64; 4]; 4],
    det: f64,
    d_joints: [f64; 4],
}

impl Linearisation {
    /// The Euler prediction of the motion for a joint change `dq`:
    /// dx = -(df/dx)^-1 (df/dq dq), df/dq being diagonal.
    #[inline(always)]
    fn motion(&self, dq: [f64; 4]) -> [f64; 4] {
        multiply4(
            &self.inverse,
            std::array::from_fn(|i| -self.d_joints[i] * dq[i]),
        )
    }
}

/// How Newton decides it has converged, beyond a step below the tolerance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NewtonStop {
    /// The FKM's answer ([`FkmOptions`]): once a step is below 1e-3 mm, the error left after
    /// it, estimated from the quadratic convergence, is below 0.01 of the tolerance.
    Answer,
    /// A point of the cold FKM's continuation path: the estimated error left is below the
    /// tolerance, once the steps shrink at least tenfold.
    NearPath,
    /// Only a step below the tolerance, no estimate: the cold FKM's answer, which Newton
    /// reaches from the continuation's last prediction, millimetres away. From there the
    /// estimate of [`Self::Answer`] can be fooled: a first step of millimetres followed by one
    /// below 1e-3 mm makes the measured constant of the quadratic convergence too small, and
    /// answers were seen to stop with closure errors up to 1.3e-9 mm.
    StepBelowTolerance,
}

impl Geometry {
    /// The precomputed kinematic model of this geometry.
    pub fn kinematics(&self) -> Kinematics {
        Kinematics::new(self)
    }

    /// The home pose used as the start of the cold forward kinematics.
    ///
    /// B'0 sits below the barycentre of the motors, offset by -h/2 in y so that the plate is
    /// centred, at a depth of 6/7 of the mean arm length below them, with theta = 0. For the
    /// nominal Par4 this is (0, -50, -300, 0), the home pose of the reference conventions.
    pub fn home_pose(&self) -> Pose {
        let n = self.chains.len() as f64;
        let mean = |f: fn(&crate::ChainGeometry) -> f64| self.chains.iter().map(f).sum::<f64>() / n;
        Pose::new(
            mean(|c| c.xp),
            mean(|c| c.yp) - 0.5 * self.h,
            mean(|c| c.zp) - 6.0 / 7.0 * mean(|c| c.arm),
            0.0,
        )
    }
}

impl Kinematics {
    /// Precomputes the model of `geometry`.
    ///
    /// An unreachable or singular home pose is not an error here: it is the error of
    /// [`Self::fkm_cold`], the only user of the home pose.
    pub fn new(geometry: &Geometry) -> Self {
        let mut model = Self {
            geometry: *geometry,
            chains: std::array::from_fn(|i| ChainConstants::new(geometry, i)),
            tilted: geometry.is_tilted(),
            cold_start: None,
        };
        model.cold_start = model.cold_start_at(&geometry.home_pose()).ok();
        model
    }

    /// The geometry this model was built from.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Closed-form inverse kinematics (eq. 10-17): the joint readings that put B'0 at `pose`.
    pub fn ikm(&self, pose: &Pose) -> Result<Joints, ModelError> {
        if self.tilted {
            self.ikm_with::<true>(pose)
        } else {
            self.ikm_with::<false>(pose)
        }
    }

    #[inline(always)]
    fn ikm_with<const TILTED: bool>(&self, pose: &Pose) -> Result<Joints, ModelError> {
        let (sin_t, cos_t) = sin_cos(pose.theta);
        let mut q = [0.0; 4];
        for (i, chain) in self.chains.iter().enumerate() {
            q[i] =
                chain.joint::<TILTED>(i, chain.plate_point(pose, self.geometry.h, sin_t, cos_t))?;
        }
        Ok(Joints(q))
    }

    /// The IKM of `pose` with the derivatives of every joint with respect to the pose and the
    /// parameters, and df/dq, from one evaluation of the chains (see [`IkmDerivatives`]).
    /// Allocates nothing.
    ///
    /// Fails where [`Self::ikm`] fails, and with [`ModelError::SerialSingularity`] where a
    /// chain's df_i/dq_i is zero, so that the derivatives do not exist.
    pub fn ikm_derivatives(&self, pose: &Pose) -> Result<IkmDerivatives, ModelError> {
        if self.tilted {
            self.ikm_derivatives_with::<true>(pose)
        } else {
            self.ikm_derivatives_with::<false>(pose)
        }
    }

    #[inline(always)]
    fn ikm_derivatives_with<const TILTED: bool>(
        &self,
        pose: &Pose,
    ) -> Result<IkmDerivatives, ModelError> {
        let (sin_t, cos_t) = sin_cos(pose.theta);
        let h = self.geometry.h;
        let c = &self.chains;
        let b_near = c[0].plate_point(pose, h, sin_t, cos_t);
        let b_far = c[2].plate_point(pose, h, sin_t, cos_t);
        // Four named results rather than a loop writing into a zeroed struct, so that the struct
        // is built in place (the zeroing measured 14 % of the call).
        let r0 = c[0].joint_derivatives::<TILTED>(0, b_near, h, sin_t, cos_t)?;
        let r1 = c[1].joint_derivatives::<TILTED>(1, b_near, h, sin_t, cos_t)?;
        let r2 = c[2].joint_derivatives::<TILTED>(2, b_far, h, sin_t, cos_t)?;
        let r3 = c[3].joint_derivatives::<TILTED>(3, b_far, h, sin_t, cos_t)?;
        Ok(IkmDerivatives {
            joints: Joints([r0.joint, r1.joint, r2.joint, r3.joint]),
            dq_dpose: [r0.dq_dpose, r1.dq_dpose, r2.dq_dpose, r3.dq_dpose],
            dq_dchain: [r0.dq_dchain, r1.dq_dchain, r2.dq_dchain, r3.dq_dchain],
            dq_dh: [r0.dq_dh, r1.dq_dh, r2.dq_dh, r3.dq_dh],
            df_dq: [r0.df_dq, r1.df_dq, r2.df_dq, r3.df_dq],
            dq_dtilt: [r0.dq_dtilt, r1.dq_dtilt, r2.dq_dtilt, r3.dq_dtilt],
        })
    }

    /// The states of the four chains, for functions that are not hot: the hot ones choose the
    /// formulas once, at their top, and call [`Self::states_with`], so that each of their two
    /// versions keeps its states in registers (choosing here measured 5 to 8 % slower for
    /// `closure_jacobian_geometry` and `pose_sensitivity_into`).
    #[inline(always)]
    fn states(&self, pose: &Pose, joints: &Joints) -> [ChainState; 4] {
        if self.tilted {
            self.states_with::<true>(pose, joints)
        } else {
            self.states_with::<false>(pose, joints)
        }
    }

    #[inline(always)]
    fn states_with<const TILTED: bool>(&self, pose: &Pose, joints: &Joints) -> [ChainState; 4] {
        let (sin_t, cos_t) = sin_cos(pose.theta);
        std::array::from_fn(|i| {
            let c = &self.chains[i];
            let (sin_phi, cos_phi) = sin_cos(joints.0[i] + c.q_offset);
            c.state::<TILTED>(
                c.plate_point(pose, self.geometry.h, sin_t, cos_t),
                sin_phi,
                cos_phi,
            )
        })
    }

    /// The closure residuals f_i = |A_i - B'_i|^2 - L_i^2 (mm^2); zero when the loops close.
    pub fn closure_residuals(&self, pose: &Pose, joints: &Joints) -> [f64; 4] {
        if self.tilted {
            self.closure_residuals_with::<true>(pose, joints)
        } else {
            self.closure_residuals_with::<false>(pose, joints)
        }
    }

    #[inline(always)]
    fn closure_residuals_with<const TILTED: bool>(&self, pose: &Pose, joints: &Joints) -> [f64; 4] {
        let s = self.states_with::<TILTED>(pose, joints);
        std::array::from_fn(|i| s[i].residual(self.chains[i].forearm))
    }

    /// The closure errors as lengths, |A_i - B'_i| - L_i (mm).
    pub fn closure_errors_mm(&self, pose: &Pose, joints: &Joints) -> [f64; 4] {
        if self.tilted {
            self.closure_errors_mm_with::<true>(pose, joints)
        } else {
            self.closure_errors_mm_with::<false>(pose, joints)
        }
    }

    #[inline(always)]
    fn closure_errors_mm_with<const TILTED: bool>(&self, pose: &Pose, joints: &Joints) -> [f64; 4] {
        let s = self.states_with::<TILTED>(pose, joints);
        std::array::from_fn(|i| dot(s[i].e, s[i].e).sqrt() - self.chains[i].forearm)
    }

    /// df/dx: the 4 x 4 derivative of the closure residuals with respect to (X, Y, Z, theta).
    pub fn closure_jacobian_pose(&self, pose: &Pose, joints: &Joints) -> Matrix4<f64> {
        if self.tilted {
            self.closure_jacobian_pose_with::<true>(pose, joints)
        } else {
            self.closure_jacobian_pose_with::<false>(pose, joints)
        }
    }

    #[inline(always)]
    fn closure_jacobian_pose_with<const TILTED: bool>(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> Matrix4<f64> {
        let s = self.states_with::<TILTED>(pose, joints);
        let (sin_t, cos_t) = sin_cos(pose.theta);
        pose_jacobian_rows(&self.chains, self.geometry.h, &s, sin_t, cos_t)
    }

    /// df/dq: the closure derivative with respect to the joints, which is diagonal; this is its
    /// diagonal, df_i/dq_i (mm^2/rad).
    pub fn closure_jacobian_joints(&self, pose: &Pose, joints: &Joints) -> [f64; 4] {
        if self.tilted {
            self.closure_jacobian_joints_with::<true>(pose, joints)
        } else {
            self.closure_jacobian_joints_with::<false>(pose, joints)
        }
    }

    #[inline(always)]
    fn closure_jacobian_joints_with<const TILTED: bool>(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> [f64; 4] {
        let s = self.states_with::<TILTED>(pose, joints);
        std::array::from_fn(|i| s[i].d_phi())
    }

    /// df/dK: the 4 x 29 derivative of the closure residuals with respect to all parameters.
    pub fn closure_jacobian_geometry(&self, pose: &Pose, joints: &Joints) -> GeometryJacobian {
        if self.tilted {
            self.closure_jacobian_columns::<PARAMETER_COUNT, true>(pose, joints)
        } else {
            self.closure_jacobian_columns::<PARAMETER_COUNT, false>(pose, joints)
        }
    }

    /// df/dK over the 33 parameters of the extended vector: [`Self::closure_jacobian_geometry`],
    /// then the tilts (see [`Self::closure_jacobian_tilts`]).
    pub fn closure_jacobian_geometry_extended(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> ExtendedGeometryJacobian {
        if self.tilted {
            self.closure_jacobian_columns::<EXTENDED_PARAMETER_COUNT, true>(pose, joints)
        } else {
            self.closure_jacobian_columns::<EXTENDED_PARAMETER_COUNT, false>(pose, joints)
        }
    }

    /// df_i/dbeta_i (mm^2/rad), the derivative of each closure residual with respect to the
    /// tilt of its own motor axis: df/dbeta is diagonal, since only chain i sees beta_i.
    /// With A_i = P_i + l (cos phi u_i - sin phi w_i) and dw_i/dbeta_i = -sin(beta) z0 -
    /// cos(beta) v_i, it is 2 l sin(phi) (sin(beta) e_z + cos(beta) e . v_i).
    pub fn closure_jacobian_tilts(&self, pose: &Pose, joints: &Joints) -> [f64; 4] {
        if self.tilted {
            self.closure_jacobian_tilts_with::<true>(pose, joints)
        } else {
            self.closure_jacobian_tilts_with::<false>(pose, joints)
        }
    }

    #[inline(always)]
    fn closure_jacobian_tilts_with<const TILTED: bool>(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> [f64; 4] {
        let s = self.states_with::<TILTED>(pose, joints);
        std::array::from_fn(|i| self.chains[i].tilt_derivative::<TILTED>(&s[i]))
    }

    /// df/dK over the first `C` parameters of the extended vector, `C` being 29 or 33.
    ///
    /// Not inlined: each version then builds its matrix in the caller's result. Inlined into
    /// one function with both versions, the zeroing of the matrix was no longer merged with its
    /// stores: 14 % more instructions for the paper's model (counted with cachegrind).
    #[inline(never)]
    fn closure_jacobian_columns<const C: usize, const TILTED: bool>(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> SMatrix<f64, 4, C> {
        let s = self.states_with::<TILTED>(pose, joints);
        let (sin_t, cos_t) = sin_cos(pose.theta);
        let mut jac = SMatrix::<f64, 4, C>::zeros();
        for i in 0..4 {
            let block = geometry_row_block::<TILTED>(&self.chains[i], &s[i]);
            for (j, v) in block.into_iter().enumerate() {
                jac[(i, i * PARAMETERS_PER_CHAIN + j)] = v;
            }
            jac[(i, PARAMETER_COUNT - 1)] = h_derivative(&self.chains[i], &s[i], sin_t, cos_t);
            if C == EXTENDED_PARAMETER_COUNT {
                jac[(i, tilt_index(i))] = self.chains[i].tilt_derivative::<TILTED>(&s[i]);
            }
        }
        jac
    }

    /// dx/dq = -(df/dx)^-1 df/dq: the kinematic Jacobian of the pose with respect to the joints.
    pub fn kinematic_jacobian(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> Result<Matrix4<f64>, ModelError> {
        let inv = self.inverse_pose_jacobian(pose, joints)?;
        let dq = self.closure_jacobian_joints(pose, joints);
        Ok(-inv * Matrix4::from_diagonal(&Vector4::from(dq)))
    }

    /// dx/dK = -(df/dx)^-1 df/dK: how the pose reached at fixed joints moves with each of the 29
    /// parameters. Identification builds its Jacobian on this.
    pub fn pose_sensitivity(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> Result<GeometryJacobian, ModelError> {
        let mut out = [[0.0; PARAMETER_COUNT]; 4];
        self.pose_sensitivity_into(pose, joints, &mut out)?;
        Ok(GeometryJacobian::from_fn(|r, c| out[r][c]))
    }

    /// [`Self::pose_sensitivity`] into a caller-owned row-major array, without allocating.
    ///
    /// df/dK is block-sparse (row i touches only chain i and h), so each column of dx/dK is a
    /// column of (df/dx)^-1 times one scalar.
    pub fn pose_sensitivity_into(
        &self,
        pose: &Pose,
        joints: &Joints,
        out: &mut [[f64; PARAMETER_COUNT]; 4],
    ) -> Result<(), ModelError> {
        if self.tilted {
            self.pose_sensitivity_columns::<PARAMETER_COUNT, true>(pose, joints, out)
        } else {
            self.pose_sensitivity_columns::<PARAMETER_COUNT, false>(pose, joints, out)
        }
    }

    /// dx/dK over the 33 parameters of the extended vector: [`Self::pose_sensitivity`], then
    /// dx/dbeta_j for the four tilts.
    pub fn pose_sensitivity_extended(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> Result<ExtendedGeometryJacobian, ModelError> {
        let mut out = [[0.0; EXTENDED_PARAMETER_COUNT]; 4];
        self.pose_sensitivity_extended_into(pose, joints, &mut out)?;
        Ok(ExtendedGeometryJacobian::from_fn(|r, c| out[r][c]))
    }

    /// [`Self::pose_sensitivity_extended`] into a caller-owned row-major array, without
    /// allocating. Column 29 + j is -(df/dx)^-1 column j times df_j/dbeta_j.
    pub fn pose_sensitivity_extended_into(
        &self,
        pose: &Pose,
        joints: &Joints,
        out: &mut [[f64; EXTENDED_PARAMETER_COUNT]; 4],
    ) -> Result<(), ModelError> {
        if self.tilted {
            self.pose_sensitivity_columns::<EXTENDED_PARAMETER_COUNT, true>(pose, joints, out)
        } else {
            self.pose_sensitivity_columns::<EXTENDED_PARAMETER_COUNT, false>(pose, joints, out)
        }
    }

    /// dx/dK over the first `C` parameters of the extended vector, `C` being 29 or 33.
    #[inline(always)]
    fn pose_sensitivity_columns<const C: usize, const TILTED: bool>(
        &self,
        pose: &Pose,
        joints: &Joints,
        out: &mut [[f64; C]; 4],
    ) -> Result<(), ModelError> {
        let s = self.states_with::<TILTED>(pose, joints);
        let (sin_t, cos_t) = sin_cos(pose.theta);
        let dfdx = pose_jacobian_rows(&self.chains, self.geometry.h, &s, sin_t, cos_t);
        let inv = invert4(&dfdx).ok_or_else(|| ModelError::SingularJacobian {
            iterations: 0,
            residual: max_closure_error_mm(&self.chains, &s),
            pivot: 0.0,
        })?;
        let mut d_h = [0.0; 4];
        for i in 0..4 {
            let block = geometry_row_block::<TILTED>(&self.chains[i], &s[i]);
            for (j, g) in block.into_iter().enumerate() {
                let col = i * PARAMETERS_PER_CHAIN + j;
                for r in 0..4 {
                    out[r][col] = -inv[(r, i)] * g;
                }
            }
            d_h[i] = h_derivative(&self.chains[i], &s[i], sin_t, cos_t);
            if C == EXTENDED_PARAMETER_COUNT {
                let d_tilt = self.chains[i].tilt_derivative::<TILTED>(&s[i]);
                for r in 0..4 {
                    out[r][tilt_index(i)] = -inv[(r, i)] * d_tilt;
                }
            }
        }
        for r in 0..4 {
            out[r][PARAMETER_COUNT - 1] = -(0..4).map(|i| inv[(r, i)] * d_h[i]).sum::<f64>();
        }
        Ok(())
    }

    fn inverse_pose_jacobian(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> Result<Matrix4<f64>, ModelError> {
        let s = self.states(pose, joints);
        let (sin_t, cos_t) = sin_cos(pose.theta);
        let dfdx = pose_jacobian_rows(&self.chains, self.geometry.h, &s, sin_t, cos_t);
        invert4(&dfdx).ok_or_else(|| ModelError::SingularJacobian {
            iterations: 0,
            residual: max_closure_error_mm(&self.chains, &s),
            pivot: 0.0,
        })
    }

    /// Forward kinematics by Newton's method (eq. 18) from a guess: the warm start used inside
    /// identification, which stays in the assembly mode of the guess when the guess is close.
    pub fn fkm(&self, joints: &Joints, guess: &Pose) -> Result<Pose, ModelError> {
        self.fkm_with(joints, guess, &FkmOptions::default())
            .map(|(pose, _)| pose)
    }

    /// [`Self::fkm`] with explicit options; also returns the number of iterations.
    pub fn fkm_with(
        &self,
        joints: &Joints,
        guess: &Pose,
        options: &FkmOptions,
    ) -> Result<(Pose, usize), ModelError> {
        self.newton(joints, guess, options)
            .map(|(pose, iterations, _)| (pose, iterations))
    }

    /// The warm FKM together with the assembly mode of the solution (the sign of det(df/dx) at
    /// the last Newton iterate): two solutions in different modes are different assemblies of
    /// the robot, which lets a caller that tracks a mode detect a jump at no extra cost.
    ///
    /// A converged solution always has a mode: Newton refuses a singular df/dx.
    pub fn fkm_with_mode(
        &self,
        joints: &Joints,
        guess: &Pose,
    ) -> Result<(Pose, AssemblyMode), ModelError> {
        self.newton(joints, guess, &FkmOptions::default())
            .map(|(pose, _, det)| {
                // `inverse4` accepted the last matrix, so `det` is finite and nonzero.
                let mode = if det > 0.0 {
                    AssemblyMode::Positive
                } else {
                    AssemblyMode::Negative
                };
                (pose, mode)
            })
    }

    /// The assembly mode at a pose, as [`Self::fkm_with_mode`] reports it; `None` at a parallel
    /// singularity, that is when df/dx is singular to working precision (|det| at most 1e-12
    /// of Hadamard's bound, the product of its row norms: the test with which the FKM refuses
    /// a Newton step), or when it is not finite.
    pub fn assembly_mode(&self, pose: &Pose, joints: &Joints) -> Option<AssemblyMode> {
        if self.tilted {
            self.assembly_mode_with::<true>(pose, joints)
        } else {
            self.assembly_mode_with::<false>(pose, joints)
        }
    }

    #[inline(always)]
    fn assembly_mode_with<const TILTED: bool>(
        &self,
        pose: &Pose,
        joints: &Joints,
    ) -> Option<AssemblyMode> {
        let s = self.states_with::<TILTED>(pose, joints);
        let (sin_t, cos_t) = sin_cos(pose.theta);
        let m = pose_jacobian_rows(&self.chains, self.geometry.h, &s, sin_t, cos_t);
        let rows: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
        let (_, det) = inverse4(&rows).ok()?;
        AssemblyMode::of_determinant(det)
    }

    /// Newton on the closure equations; also returns det(df/dx) at the last iterate, whose sign
    /// tells the assembly mode.
    fn newton(
        &self,
        joints: &Joints,
        guess: &Pose,
        options: &FkmOptions,
    ) -> Result<(Pose, usize, f64), ModelError> {
        self.newton_core::<false>(joints, guess, options, NewtonStop::Answer)
            .map(|(pose, iterations, linearisation)| (pose, iterations, linearisation.det))
    }

    /// Newton as a corrector of the cold FKM's continuation: also returns the linearisation at
    /// its last iterate, from which the continuation predicts its next step.
    fn newton_corrector(
        &self,
        joints: &Joints,
        guess: &Pose,
        options: &FkmOptions,
        stop: NewtonStop,
    ) -> Result<(Pose, Linearisation), ModelError> {
        self.newton_core::<true>(joints, guess, options, stop)
            .map(|(pose, _, linearisation)| (pose, linearisation))
    }

    /// Newton on the closure equations, stopping by `stop`. With `CORRECTOR` (the cold FKM's
    /// corrector) the linearisation at the last iterate is complete, and df/dx is inverted
    /// without the products with its two structural zeros; without it (the warm FKM) only the
    /// determinant of the linearisation is, computed as the warm FKM always did.
    #[inline(always)]
    fn newton_core<const CORRECTOR: bool>(
        &self,
        joints: &Joints,
        guess: &Pose,
        options: &FkmOptions,
        stop: NewtonStop,
    ) -> Result<(Pose, usize, Linearisation), ModelError> {
        let h = self.geometry.h;
        // The arm tips do not move while the plate is searched for: compute them once, and
        // their velocities when df/dq is wanted.
        let mut tip_velocities = [[0.0; 3]; 4];
        let tips: [[f64; 3]; 4] = std::array::from_fn(|i| {
            let c = &self.chains[i];
            let (s, co) = sin_cos(joints.0[i] + c.q_offset);
            if self.tilted {
                if CORRECTOR {
                    tip_velocities[i] = c.tip_velocity::<true>(s, co);
                }
                c.arm_tip::<true>(s, co)
            } else {
                if CORRECTOR {
                    tip_velocities[i] = c.tip_velocity::<false>(s, co);
                }
                c.arm_tip::<false>(s, co)
            }
        });
        let forearm_sq: [f64; 4] =
            std::array::from_fn(|i| self.chains[i].forearm * self.chains[i].forearm);
        let mut x = [guess.x, guess.y, guess.z, guess.theta];
        let mut residual = f64::INFINITY;
        let mut previous_move = f64::INFINITY;
        for iteration in 1..=options.max_iterations {
            let (sin_t, cos_t) = sin_cos(x[3]);
            let far = [x[0] - h * sin_t, x[1] + h * cos_t, x[2]];
            let near = [x[0], x[1], x[2]];
            let mut jac = [[0.0; 4]; 4];
            let mut rhs = [0.0; 4];
            residual = 0.0_f64;
            for i in 0..4 {
                let b = if i >= 2 { far } else { near };
                let e = [tips[i][0] - b[0], tips[i][1] - b[1], tips[i][2] - b[2]];
                let f = dot(e, e) - forearm_sq[i];
                residual = residual.max(f.abs() / (2.0 * self.chains[i].forearm));
                rhs[i] = -f;
                jac[i] = [
                    -2.0 * e[0],
                    -2.0 * e[1],
                    -2.0 * e[2],
                    if i >= 2 {
                        2.0 * h * (e[0] * cos_t + e[1] * sin_t)
                    } else {
                        0.0
                    },
                ];
            }
            if !residual.is_finite() {
                return Err(ModelError::NotConverged {
                    iterations: iteration,
                    residual,
                });
            }
            // The inverse is kept for the linearisation.
            let inverted = if CORRECTOR {
                inverse4_theta_free_top(&jac)
            } else {
                inverse4(&jac)
            };
            let (inverse, det) = match inverted {
                Ok(inverse) => inverse,
                Err(pivot) => {
                    return Err(ModelError::SingularJacobian {
                        iterations: iteration,
                        residual,
                        pivot,
                    });
                }
            };
            let step = multiply4(&inverse, rhs);
            for k in 0..4 {
                x[k] += step[k];
            }
            let moved = (step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
                .sqrt()
                .max((h * step[3]).abs());
            // Newton converges quadratically, so the error left after this step is about
            // c * moved^2, with c = moved / previous^2 measured on the last two steps. Stopping on
            // that estimate saves the final confirming iteration.
            let remaining_error = moved * moved * (moved / (previous_move * previous_move));
            let converged = moved <= options.tolerance
                || match stop {
                    NewtonStop::Answer => {
                        moved < 1e-3 && remaining_error <= 0.01 * options.tolerance
                    }
                    // The estimate is trusted once the steps shrink by a factor of ten or more
                    // (on the first step there is no estimate).
                    NewtonStop::NearPath => {
                        iteration > 1
                            && moved <= 0.1 * previous_move
                            && remaining_error <= options.tolerance
                    }
                    NewtonStop::StepBelowTolerance => false,
                };
            if converged {
                // df_i/dq_i = 2 e . dA_i/dphi_i, e being -1/2 of the first three entries of row i
                // of df/dx.
                let d_joints = if CORRECTOR {
                    std::array::from_fn(|i| {
                        -(jac[i][0] * tip_velocities[i][0]
                            + jac[i][1] * tip_velocities[i][1]
                            + jac[i][2] * tip_velocities[i][2])
                    })
                } else {
                    [0.0; 4]
                };
                return Ok((
                    Pose::from_array(x),
                    iteration,
                    Linearisation {
                        inverse,
                        det,
                        d_joints,
                    },
                ));
            }
            previous_move = moved;
            if !moved.is_finite() || moved > 1e6 {
                break;
            }
        }
        Err(ModelError::NotConverged {
            iterations: options.max_iterations,
            residual,
        })
    }

    /// Forward kinematics from no guess: follows the assembly mode of the home pose by
    /// continuation along the straight joint path from the home joints to `joints`.
    ///
    /// Each continuation step predicts with dx/dq, corrects with Newton, and is refused (then
    /// halved) when Newton fails, when the correction exceeds [`COLD_CORRECTION_RATIO`] of the
    /// predicted motion, or when det(df/dx) changes sign: all signs of a jump to another closure
    /// solution. The answer is then checked: the IKM of the pose must give back `joints` (every
    /// chain on the conventioned branch) and det(df/dx) must have the home pose's sign. A pose
    /// that fails a check is tried once more with steps four times stricter, then refused with
    /// [`ModelError::ColdFkmRefused`]: a wrong pose is never returned.
    pub fn fkm_cold(&self, joints: &Joints) -> Result<Pose, ModelError> {
        match &self.cold_start {
            Some(start) => self.continue_and_check(start, joints),
            None => self.fkm_cold_from(joints, &self.geometry.home_pose()),
        }
    }

    /// [`Self::fkm_cold`] from an explicit home pose, whose assembly mode is followed.
    pub fn fkm_cold_from(&self, joints: &Joints, home: &Pose) -> Result<Pose, ModelError> {
        let same_bits = |a: &Pose| {
            a.to_array()
                .iter()
                .zip(home.to_array())
                .all(|(x, y)| x.to_bits() == y.to_bits())
        };
        match &self.cold_start {
            Some(start) if same_bits(&start.home) => self.continue_and_check(start, joints),
            _ => self.continue_and_check(&self.cold_start_at(home)?, joints),
        }
    }

    /// The joints and the linearisation at `home`: what every continuation from there starts
    /// with.
    fn cold_start_at(&self, home: &Pose) -> Result<ColdStart, ModelError> {
        let joints = self.ikm(home)?;
        let linearisation = self.linearisation_at(home, &joints)?;
        Ok(ColdStart {
            home: *home,
            joints,
            linearisation,
        })
    }

    /// The continuation from `start` to `joints`, its answer checked, and tried once more with
    /// stricter steps when a check fails.
    fn continue_and_check(&self, start: &ColdStart, joints: &Joints) -> Result<Pose, ModelError> {
        let mut check = None;
        for ratio in [COLD_CORRECTION_RATIO, 0.25 * COLD_CORRECTION_RATIO] {
            let (pose, det) = self.continue_from(start, joints, ratio)?;
            match self.check_cold_answer(start, joints, &pose, det) {
                Ok(()) => return Ok(pose),
                Err(failed) => check = Some(failed),
            }
        }
        Err(ModelError::ColdFkmRefused {
            joints_deg: joints.to_degrees(),
            check: check.expect("the loop runs at least once"),
        })
    }

    /// The checks of a cold FKM answer: the IKM gives back the joints and the assembly mode is
    /// the home pose's.
    fn check_cold_answer(
        &self,
        start: &ColdStart,
        joints: &Joints,
        pose: &Pose,
        det: f64,
    ) -> Result<(), ColdFkmCheck> {
        if det.signum() != start.linearisation.det.signum() {
            return Err(ColdFkmCheck::AssemblyModeChanged {
                det,
                home_det: start.linearisation.det,
            });
        }
        let max_error_rad = self.ikm(pose).map_or(f64::INFINITY, |back| {
            back.0
                .iter()
                .zip(&joints.0)
                .map(|(a, b)| wrap_angle(a - b).abs())
                .fold(0.0, f64::max)
        });
        // NaN fails too.
        if !(max_error_rad <= COLD_JOINT_TOLERANCE_RAD) {
            return Err(ColdFkmCheck::JointsNotReproduced {
                max_error_rad,
                tolerance_rad: COLD_JOINT_TOLERANCE_RAD,
            });
        }
        Ok(())
    }

    /// The continuation of [`Self::fkm_cold`] from `start` to `joints`, each step's Newton
    /// correction at most `ratio` of its predicted motion; the pose and det(df/dx) there.
    fn continue_from(
        &self,
        start: &ColdStart,
        joints: &Joints,
        ratio: f64,
    ) -> Result<(Pose, f64), ModelError> {
        let start_joints = start.joints;
        // The steps inside the path need only a point near it, which the next step predicts
        // from; the step that ends the path is the answer.
        let on_path = FkmOptions {
            tolerance: COLD_PATH_TOLERANCE_MM,
            max_iterations: 8,
        };
        let at_end = FkmOptions {
            tolerance: COLD_LAST_STEP_MM,
            max_iterations: 8,
        };
        let h = self.geometry.h;
        let norm =
            |v: [f64; 4]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + h * h * v[3] * v[3]).sqrt();
        let mut pose = start.home;
        let mut q = start_joints;
        let mut linearisation = start.linearisation;
        let mut fraction = 0.0_f64;
        let mut step = 0.5_f64;
        let target = joints.0;
        while fraction < 1.0 {
            let next = (fraction + step).min(1.0);
            let (q_next, options, stop) = if next == 1.0 {
                (*joints, at_end, NewtonStop::StepBelowTolerance)
            } else {
                let q_next = Joints(std::array::from_fn(|i| {
                    start_joints.0[i] + next * (target[i] - start_joints.0[i])
                }));
                (q_next, on_path, NewtonStop::NearPath)
            };
            let attempt = (|| {
                let motion = linearisation.motion(std::array::from_fn(|i| q_next.0[i] - q.0[i]));
                let predicted =
                    Pose::from_array(std::array::from_fn(|i| pose.to_array()[i] + motion[i]));
                let (corrected, corrected_linearisation) =
                    self.newton_corrector(&q_next, &predicted, &options, stop)?;
                let correction = norm(std::array::from_fn(|i| {
                    corrected.to_array()[i] - predicted.to_array()[i]
                }));
                let predicted_motion = norm(motion);
                if correction > ratio * predicted_motion + 1e-6
                    || corrected_linearisation.det.signum() != linearisation.det.signum()
                {
                    return Err(ModelError::NotConverged {
                        iterations: 0,
                        residual: correction,
                    });
                }
                Ok((
                    corrected,
                    corrected_linearisation,
                    correction / predicted_motion.max(1e-300),
                ))
            })();
            match attempt {
                Ok((corrected, corrected_linearisation, observed_ratio)) => {
                    pose = corrected;
                    q = q_next;
                    fraction = next;
                    linearisation = corrected_linearisation;
                    // The Euler error grows as the step squared, the observed ratio as the
                    // step: aim the next step at half the allowed ratio.
                    let growth = if observed_ratio > 0.0 {
                        (0.5 * ratio / observed_ratio).clamp(0.5, 2.0)
                    } else {
                        2.0
                    };
                    step = (step * growth).min(1.0);
                }
                Err(e) => {
                    // A step cut short at the end of the path is halved until it ends before
                    // the end: the halves that still reach past it would repeat the attempt
                    // that failed.
                    loop {
                        step *= 0.5;
                        if step < 1e-5 {
                            return Err(ModelError::ContinuationFailed {
                                fraction,
                                cause: Box::new(e),
                            });
                        }
                        if (fraction + step).min(1.0) != next {
                            break;
                        }
                    }
                }
            }
        }
        Ok((pose, linearisation.det))
    }

    /// The linearisation of the closure at a pose, from one evaluation of the chain states:
    /// where the continuation of the cold FKM starts. Fails where df/dx is singular to working
    /// precision.
    fn linearisation_at(&self, pose: &Pose, joints: &Joints) -> Result<Linearisation, ModelError> {
        let s = self.states(pose, joints);
        let (sin_t, cos_t) = sin_cos(pose.theta);
        let m = pose_jacobian_rows(&self.chains, self.geometry.h, &s, sin_t, cos_t);
        let rows: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
        let (inverse, det) = inverse4(&rows).map_err(|pivot| ModelError::SingularJacobian {
            iterations: 0,
            residual: max_closure_error_mm(&self.chains, &s),
            pivot,
        })?;
        Ok(Linearisation {
            inverse,
            det,
            d_joints: std::array::from_fn(|i| s[i].d_phi()),
        })
    }
}

/// The closure derivatives of chain i with respect to its own 7 parameters, in vector order
/// (xp, yp, zp, alpha, q_offset, arm, forearm).
#[inline(always)]
fn geometry_row_block<const TILTED: bool>(
    c: &ChainConstants,
    s: &ChainState,
) -> [f64; PARAMETERS_PER_CHAIN] {
    let e = s.e;
    [
        2.0 * e[0],
        2.0 * e[1],
        2.0 * e[2],
        c.alpha_derivative::<TILTED>(s),
        s.d_phi(),
        2.0 * dot(e, s.arm_direction),
        -2.0 * c.forearm,
    ]
}

/// df_i/dh: only chains 2 and 3 see h, through B'_i = B'_0 + h (-sin theta, cos theta, 0).
#[inline(always)]
fn h_derivative(c: &ChainConstants, s: &ChainState, sin_t: f64, cos_t: f64) -> f64 {
    if c.on_far_side {
        2.0 * (s.e[0] * sin_t - s.e[1] * cos_t)
    } else {
        0.0
    }
}

/// Row i of df/dx: [-2 e, dtheta], dtheta = 2 h (e_x cos theta + e_y sin theta) for chains 2
/// and 3, whose plate point turns with theta, and 0 for chains 0 and 1.
#[inline(always)]
fn pose_jacobian_row(
    c: &ChainConstants,
    h: f64,
    s: &ChainState,
    sin_t: f64,
    cos_t: f64,
) -> [f64; 4] {
    let e = s.e;
    [
        -2.0 * e[0],
        -2.0 * e[1],
        -2.0 * e[2],
        if c.on_far_side {
            2.0 * h * (e[0] * cos_t + e[1] * sin_t)
        } else {
            0.0
        },
    ]
}

#[inline(always)]
fn pose_jacobian_rows(
    chains: &[ChainConstants; 4],
    h: f64,
    s: &[ChainState; 4],
    sin_t: f64,
    cos_t: f64,
) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    for i in 0..4 {
        let row = pose_jacobian_row(&chains[i], h, &s[i], sin_t, cos_t);
        for c in 0..4 {
            m[(i, c)] = row[c];
        }
    }
    m
}

fn max_closure_error_mm(chains: &[ChainConstants; 4], s: &[ChainState; 4]) -> f64 {
    (0..4)
        .map(|i| (dot(s[i].e, s[i].e).sqrt() - chains[i].forearm).abs())
        .fold(0.0, f64::max)
}

fn invert4(m: &Matrix4<f64>) -> Option<Matrix4<f64>> {
    let rows: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
    let (inv, _) = inverse4(&rows).ok()?;
    Some(Matrix4::from_fn(|r, c| inv[r][c]))
}

/// The inverse of a 4 x 4 matrix from the adjugate built with 2 x 2 minors, and its
/// determinant: branch-free, so it pipelines well, and accurate to about cond * eps, which is
/// ample for Newton steps and sensitivities away from singularity (each Newton iteration
/// re-evaluates the residual, so an inexact step only costs speed, never accuracy).
///
/// Returns `Err(ratio)` when |det| is below 1e-12 of Hadamard's bound (the product of the row
/// norms), a scale-free sign of a singular matrix.
#[inline(always)]
pub(crate) fn inverse4(a: &[[f64; 4]; 4]) -> Result<([[f64; 4]; 4], f64), f64> {
    let [
        [a00, a01, a02, a03],
        [a10, a11, a12, a13],
        [a20, a21, a22, a23],
        [a30, a31, a32, a33],
    ] = *a;
    let s0 = a00 * a11 - a10 * a01;
    let s1 = a00 * a12 - a10 * a02;
    let s2 = a00 * a13 - a10 * a03;
    let s3 = a01 * a12 - a11 * a02;
    let s4 = a01 * a13 - a11 * a03;
    let s5 = a02 * a13 - a12 * a03;
    let c5 = a22 * a33 - a32 * a23;
    let c4 = a21 * a33 - a31 * a23;
    let c3 = a21 * a32 - a31 * a22;
    let c2 = a20 * a33 - a30 * a23;
    let c1 = a20 * a32 - a30 * a22;
    let c0 = a20 * a31 - a30 * a21;
    let det = s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0;
    let row_norms: f64 = a
        .iter()
        .map(|r| (r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]).sqrt())
        .product();
    let ratio = det.abs() / row_norms;
    if !(ratio > 1e-12) {
        return Err(if ratio.is_finite() { ratio } else { 0.0 });
    }
    let d = 1.0 / det;
    let inv = [
        [
            d * (a11 * c5 - a12 * c4 + a13 * c3),
            d * (-a01 * c5 + a02 * c4 - a03 * c3),
            d * (a31 * s5 - a32 * s4 + a33 * s3),
            d * (-a21 * s5 + a22 * s4 - a23 * s3),
        ],
        [
            d * (-a10 * c5 + a12 * c2 - a13 * c1),
            d * (a00 * c5 - a02 * c2 + a03 * c1),
            d * (-a30 * s5 + a32 * s2 - a33 * s1),
            d * (a20 * s5 - a22 * s2 + a23 * s1),
        ],
        [
            d * (a10 * c4 - a11 * c2 + a13 * c0),
            d * (-a00 * c4 + a01 * c2 - a03 * c0),
            d * (a30 * s4 - a31 * s2 + a33 * s0),
            d * (-a20 * s4 + a21 * s2 - a23 * s0),
        ],
        [
            d * (-a10 * c3 + a11 * c1 - a12 * c0),
            d * (a00 * c3 - a01 * c1 + a02 * c0),
            d * (-a30 * s3 + a31 * s1 - a32 * s0),
            d * (a20 * s3 - a21 * s1 + a22 * s0),
        ],
    ];
    Ok((inv, det))
}

/// [`inverse4`] for a matrix whose first two rows end in an exact zero, as df/dx does (chains 0
/// and 1 do not see theta): the terms that multiply those zeros are left out and every other
/// operation is [`inverse4`]'s in the same order, so the inverse and the determinant are the
/// same numbers (up to the sign of an exact zero) for a third fewer operations. The singularity
/// test is [`inverse4`]'s.
#[inline(always)]
fn inverse4_theta_free_top(a: &[[f64; 4]; 4]) -> Result<([[f64; 4]; 4], f64), f64> {
    let (inv, det) = theta_free_top_adjugate(a);
    let [
        [a00, a01, a02, _],
        [a10, a11, a12, _],
        [a20, a21, a22, a23],
        [a30, a31, a32, a33],
    ] = *a;
    let row_norms = (a00 * a00 + a01 * a01 + a02 * a02).sqrt()
        * (a10 * a10 + a11 * a11 + a12 * a12).sqrt()
        * (a20 * a20 + a21 * a21 + a22 * a22 + a23 * a23).sqrt()
        * (a30 * a30 + a31 * a31 + a32 * a32 + a33 * a33).sqrt();
    let ratio = det.abs() / row_norms;
    if !(ratio > 1e-12) {
        return Err(if ratio.is_finite() { ratio } else { 0.0 });
    }
    Ok((inv, det))
}

/// The inverse (adjugate over determinant) and the determinant of a 4 x 4 matrix whose first
/// two rows end in an exact zero, without any singularity test: the elimination that
/// [`inverse4_theta_free_top`] and the batch FKM's `solve4_theta_free_top` share, each with
/// its own test of the determinant (branch-free in the batch).
#[inline(always)]
pub(crate) fn theta_free_top_adjugate(a: &[[f64; 4]; 4]) -> ([[f64; 4]; 4], f64) {
    let [
        [a00, a01, a02, _],
        [a10, a11, a12, _],
        [a20, a21, a22, a23],
        [a30, a31, a32, a33],
    ] = *a;
    let s0 = a00 * a11 - a10 * a01;
    let s1 = a00 * a12 - a10 * a02;
    let s3 = a01 * a12 - a11 * a02;
    let c5 = a22 * a33 - a32 * a23;
    let c4 = a21 * a33 - a31 * a23;
    let c3 = a21 * a32 - a31 * a22;
    let c2 = a20 * a33 - a30 * a23;
    let c1 = a20 * a32 - a30 * a22;
    let c0 = a20 * a31 - a30 * a21;
    let det = s0 * c5 - s1 * c4 + s3 * c2;
    let d = 1.0 / det;
    let inv = [
        [
            d * (a11 * c5 - a12 * c4),
            d * (-a01 * c5 + a02 * c4),
            d * (a33 * s3),
            d * -(a23 * s3),
        ],
        [
            d * (-a10 * c5 + a12 * c2),
            d * (a00 * c5 - a02 * c2),
            d * -(a33 * s1),
            d * (a23 * s1),
        ],
        [
            d * (a10 * c4 - a11 * c2),
            d * (-a00 * c4 + a01 * c2),
            d * (a33 * s0),
            d * -(a23 * s0),
        ],
        [
            d * (-a10 * c3 + a11 * c1 - a12 * c0),
            d * (a00 * c3 - a01 * c1 + a02 * c0),
            d * (-a30 * s3 + a31 * s1 - a32 * s0),
            d * (a20 * s3 - a21 * s1 + a22 * s0),
        ],
    ];
    (inv, det)
}

/// The product of a 4 x 4 matrix (such as an inverse from [`inverse4`]) and a vector.
#[inline(always)]
fn multiply4(m: &[[f64; 4]; 4], v: [f64; 4]) -> [f64; 4] {
    std::array::from_fn(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2] + m[r][3] * v[3])
}

/// Solves a 4 x 4 system through [`inverse4`]; returns the solution and the determinant. The
/// FKM's Newton does the same in two steps, keeping the inverse; this is what the tests of the
/// solvers compare against.
#[cfg(test)]
pub(crate) fn solve4(a: [[f64; 4]; 4], b: [f64; 4]) -> Result<([f64; 4], f64), f64> {
    let (inv, det) = inverse4(&a)?;
    Ok((multiply4(&inv, b), det))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adjugate_solve_matches_lu() {
        let a = [
            [3.0, -1.0, 2.0, 0.0],
            [1.0, 4.0, -2.0, 0.0],
            [0.5, 2.0, 5.0, 7.0],
            [-1.0, 3.0, 1.0, -6.0],
        ];
        let b = [1.0, -2.0, 3.0, 0.5];
        let (x, _) = solve4(a, b).unwrap();
        let m = Matrix4::from_fn(|r, c| a[r][c]);
        let expected = m.lu().solve(&Vector4::from(b)).unwrap();
        for k in 0..4 {
            assert!((x[k] - expected[k]).abs() < 1e-14, "{x:?} vs {expected:?}");
        }
        let singular = [
            [1.0, 2.0, 3.0, 4.0],
            [2.0, 4.0, 6.0, 8.0],
            [0.0, 1.0, 0.0, 1.0],
            [1.0, 0.0, 1.0, 0.0],
        ];
        assert!(solve4(singular, b).is_err());
    }

    #[test]
    fn assembly_mode_is_the_sign_of_the_determinant_and_none_at_a_singularity() {
        assert_eq!(
            AssemblyMode::of_determinant(2.5),
            Some(AssemblyMode::Positive)
        );
        assert_eq!(
            AssemblyMode::of_determinant(-1e-300),
            Some(AssemblyMode::Negative)
        );
        for det in [0.0, -0.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(AssemblyMode::of_determinant(det), None, "{det}");
        }
        assert_eq!(AssemblyMode::Positive.sign(), 1.0);
        assert_eq!(AssemblyMode::Negative.sign(), -1.0);

        let g = Geometry::par4_nominal();
        let model = g.kinematics();
        let pose = Pose::from_degrees(40.0, -70.0, -420.0, 12.0);
        let q = model.ikm(&pose).unwrap();
        let guess = Pose::new(pose.x + 2.0, pose.y - 1.0, pose.z + 3.0, pose.theta);
        let (found, mode) = model.fkm_with_mode(&q, &guess).unwrap();
        assert!((found.z - pose.z).abs() < 1e-9);
        assert_eq!(model.assembly_mode(&pose, &q), Some(mode));
        let m = model.closure_jacobian_pose(&pose, &q);
        assert_eq!(mode.sign(), m.determinant().signum());

        // Chain 1 built on top of chain 0: with equal joints their rows of df/dx are equal.
        let mut twin = g;
        twin.chains[1] = twin.chains[0];
        let twin = twin.kinematics();
        let q = Joints([0.1, 0.1, 0.2, -0.1]);
        assert_eq!(twin.assembly_mode(&pose, &q), None);
        assert!(twin.fkm_with_mode(&q, &pose).is_err());
    }

    /// A geometry with lengths moved by up to 4 mm and angles by up to 1 deg, tilted by up to
    /// 1 deg when `tilted`, a pose of its workspace, its joints, and a guess off it by up to
    /// `guess_off` mm along each coordinate (and theta by the same length over h).
    fn linearisation_case(
        guess_off: f64,
    ) -> impl proptest::strategy::Strategy<Value = (Kinematics, Pose, Joints, Pose)> {
        use proptest::prelude::*;
        (
            proptest::collection::vec(-1.0..1.0_f64, PARAMETER_COUNT + 4),
            any::<bool>(),
            (
                -450.0..450.0_f64,
                -500.0..400.0_f64,
                -700.0..0.0_f64,
                -45.0..45.0_f64,
            ),
            proptest::array::uniform4(-1.0..1.0_f64),
        )
            .prop_filter_map(
                "pose outside the workspace",
                move |(u, tilted, (x, y, z, theta), off)| {
                    let mut k = Geometry::par4_nominal().to_vector();
                    for (i, v) in k.iter_mut().enumerate() {
                        *v += match crate::parameter_kind(i) {
                            crate::ParameterKind::Length => 4.0 * u[i],
                            crate::ParameterKind::Angle => 1.0_f64.to_radians() * u[i],
                        };
                    }
                    let mut g = Geometry::from_vector(&k).ok()?;
                    if tilted {
                        for (c, t) in g.chains.iter_mut().zip(&u[PARAMETER_COUNT..]) {
                            c.tilt = t.to_radians();
                        }
                    }
                    let model = g.kinematics();
                    let pose = Pose::from_degrees(x, y, z, theta);
                    if !model.in_workspace(&pose, &crate::WorkspaceLimits::default()) {
                        return None;
                    }
                    let q = model.ikm(&pose).ok()?;
                    let guess = Pose::new(
                        pose.x + guess_off * off[0],
                        pose.y + guess_off * off[1],
                        pose.z + guess_off * off[2],
                        pose.theta + guess_off * off[3] / g.h,
                    );
                    Some((model, pose, q, guess))
                },
            )
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 512, ..proptest::prelude::ProptestConfig::default() })]

        /// The linearisation the cold FKM's corrector returns with its answer is the closure's
        /// there: df/dq against central differences of the residuals in each joint, the
        /// inverse of df/dx against central differences in each coordinate, the determinant's
        /// sign against the assembly mode; and the structured inverse is `inverse4`'s.
        #[test]
        fn the_correctors_linearisation_is_the_closures((model, pose, q, guess) in linearisation_case(5.0)) {
            let options = FkmOptions { tolerance: COLD_LAST_STEP_MM, max_iterations: 8 };
            let Ok((answer, linearisation)) =
                model.newton_corrector(&q, &guess, &options, NewtonStop::StepBelowTolerance)
            else {
                return Err(proptest::test_runner::TestCaseError::reject("Newton failed"));
            };
            proptest::prop_assert!(crate::pose::Pose::to_array(&answer).iter().zip(pose.to_array()).all(|(a, b)| (a - b).abs() < 1e-8));

            let step = 1e-5;
            let residuals = |p: &Pose, j: &Joints| model.closure_residuals(p, j);
            let d_joints_fd: [f64; 4] = std::array::from_fn(|i| {
                let (mut up, mut down) = (q, q);
                up.0[i] += step;
                down.0[i] -= step;
                (residuals(&answer, &up)[i] - residuals(&answer, &down)[i]) / (2.0 * step)
            });
            let scale = d_joints_fd.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            for i in 0..4 {
                proptest::prop_assert!(
                    (linearisation.d_joints[i] - d_joints_fd[i]).abs() <= 1e-7 * scale,
                    "df/dq {:?} vs central differences {:?}", linearisation.d_joints, d_joints_fd
                );
            }

            // Columns of df/dx by central differences; (df/dx)^-1 df/dx must be the identity.
            let columns: [[f64; 4]; 4] = std::array::from_fn(|c| {
                let h = if c == 3 { step / model.geometry.h } else { step };
                let (mut up, mut down) = (answer.to_array(), answer.to_array());
                up[c] += h;
                down[c] -= h;
                let (fu, fd) = (
                    residuals(&Pose::from_array(up), &q),
                    residuals(&Pose::from_array(down), &q),
                );
                std::array::from_fn(|r| (fu[r] - fd[r]) / (2.0 * h))
            });
            for r in 0..4 {
                for c in 0..4 {
                    let product: f64 = (0..4).map(|k| linearisation.inverse[r][k] * columns[c][k]).sum();
                    let identity = if r == c { 1.0 } else { 0.0 };
                    // Row 3 is d theta, whose entries are about 1/h of the others.
                    let unit = if r == 3 && c != 3 { 1.0 / model.geometry.h } else if c == 3 && r != 3 { model.geometry.h } else { 1.0 };
                    proptest::prop_assert!(
                        (product - identity).abs() <= 1e-6 * unit,
                        "(df/dx)^-1 df/dx entry ({r}, {c}) is {product:e}"
                    );
                }
            }
            proptest::prop_assert_eq!(
                AssemblyMode::of_determinant(linearisation.det),
                model.assembly_mode(&answer, &q)
            );

            let m = model.closure_jacobian_pose(&answer, &q);
            let rows: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
            let (structured, full) = (inverse4_theta_free_top(&rows), inverse4(&rows));
            proptest::prop_assert_eq!(structured, full);
        }
    }

    /// A corrector that stops near the path ([`NewtonStop::NearPath`]) leaves its point close to
    /// the answer, compared with the correction it measures: on 5,000 cases for each size of
    /// guess error (up to 5, 20 and 50 mm per coordinate; the continuation accepts corrections
    /// of up to a quarter of motions of a hundred millimetres or two), the point is within
    /// 2e-3 mm of the answer and within 2e-4 of the correction. Newton's estimate of the error
    /// is fooled by a few times at most, so these bounds are about three times what was seen.
    #[test]
    fn points_near_the_path_are_close_to_it_for_the_correction_they_measure() {
        use proptest::strategy::{Strategy, ValueTree};
        let on_path = FkmOptions {
            tolerance: COLD_PATH_TOLERANCE_MM,
            max_iterations: 8,
        };
        let tight = FkmOptions {
            tolerance: COLD_LAST_STEP_MM,
            max_iterations: 30,
        };
        for guess_off in [5.0, 20.0, 50.0] {
            let mut runner = proptest::test_runner::TestRunner::deterministic();
            let cases = linearisation_case(guess_off);
            let (mut checked, mut worst_gap, mut worst_ratio) = (0, 0.0_f64, 0.0_f64);
            while checked < 5_000 {
                let Ok(tree) = cases.new_tree(&mut runner) else {
                    continue;
                };
                let (model, _, q, guess) = tree.current();
                let (Ok((near, _)), Ok((answer, _))) = (
                    model.newton_corrector(&q, &guess, &on_path, NewtonStop::NearPath),
                    model.newton_corrector(&q, &guess, &tight, NewtonStop::StepBelowTolerance),
                ) else {
                    continue;
                };
                checked += 1;
                let h = model.geometry.h;
                let distance = |a: &Pose, b: &Pose| {
                    ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2))
                        .sqrt()
                        .max(h * (a.theta - b.theta).abs())
                };
                let (gap, correction) = (distance(&near, &answer), distance(&guess, &answer));
                assert!(
                    gap <= 2e-3 && gap <= 2e-4 * correction,
                    "{gap:e} mm from the answer, for a correction of {correction:e} mm"
                );
                worst_gap = worst_gap.max(gap);
                worst_ratio = worst_ratio.max(gap / correction);
            }
            eprintln!(
                "guesses up to {guess_off} mm off: {checked} points near the path, at most {worst_gap:.2e} mm and {worst_ratio:.2e} of the correction from the answer"
            );
        }
    }

    #[test]
    fn precomputed_cold_start_is_the_cold_start_computed_at_the_call() {
        let mut g = Geometry::par4_nominal();
        g.chains[1].arm += 2.0;
        g.chains[3].q_offset -= 0.01;
        let model = g.kinematics();
        let home = g.home_pose();
        for (k, pose) in [
            Pose::from_degrees(40.0, -70.0, -420.0, 12.0),
            Pose::from_degrees(-150.0, 100.0, -500.0, -30.0),
            Pose::from_degrees(120.0, -200.0, -300.0, 30.0),
        ]
        .iter()
        .enumerate()
        {
            let q = model.ikm(pose).unwrap();
            let fresh = model.cold_start_at(&home).unwrap();
            let cached = model.fkm_cold(&q).unwrap();
            assert_eq!(cached, model.continue_and_check(&fresh, &q).unwrap(), "{k}");
            assert_eq!(cached, model.fkm_cold_from(&q, &home).unwrap(), "{k}");
            assert!((cached.x - pose.x).abs() < 1e-9, "{k}");
        }
    }

    /// |a - b| <= 1e-12 max |b| elementwise; returns the largest relative difference.
    fn assert_close(a: &[f64], b: &[f64], what: &str) -> f64 {
        let scale = b.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let diff = a
            .iter()
            .zip(b)
            .fold(0.0_f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(diff <= 1e-12 * scale, "{what}: {a:?} vs {b:?}");
        if scale > 0.0 { diff / scale } else { 0.0 }
    }

    /// The tilted formulas run on a geometry whose tilts are all zero give the paper's results,
    /// for every output of the model.
    #[test]
    fn the_tilted_formulas_with_zero_tilts_are_the_papers() {
        let mut g = Geometry::par4_nominal();
        g.chains[0].xp += 1.5;
        g.chains[1].alpha += 0.01;
        g.chains[2].q_offset -= 0.004;
        g.chains[3].forearm += 2.0;
        g.h -= 1.0;
        let paper = g.kinematics();
        assert!(!paper.tilted);
        let mut forced = paper;
        forced.tilted = true;
        forced.cold_start = forced.cold_start_at(&g.home_pose()).ok();
        let mut poses = Vec::new();
        for x in [-200.0, 0.0, 150.0] {
            for y in [-250.0, -50.0, 150.0] {
                for (z, theta) in [(-300.0, -30.0), (-450.0, 10.0), (-600.0, 40.0)] {
                    let pose = Pose::from_degrees(x, y, z, theta);
                    if paper.in_workspace(&pose, &crate::WorkspaceLimits::default()) {
                        poses.push(pose);
                    }
                }
            }
        }
        assert!(poses.len() > 10, "{}", poses.len());
        let mut worst = 0.0_f64;
        let flat4 = |m: Matrix4<f64>| m.iter().copied().collect::<Vec<f64>>();
        for pose in &poses {
            let q = paper.ikm(pose).unwrap();
            worst = worst.max(assert_close(&forced.ikm(pose).unwrap().0, &q.0, "ikm"));
            let (a, b) = (
                forced.ikm_derivatives(pose).unwrap(),
                paper.ikm_derivatives(pose).unwrap(),
            );
            for i in 0..4 {
                worst = worst.max(assert_close(
                    &a.extended_geometry_row(i),
                    &b.extended_geometry_row(i),
                    "dq/dK",
                ));
                worst = worst.max(assert_close(&a.dq_dpose[i], &b.dq_dpose[i], "dq/dx"));
            }
            worst = worst.max(assert_close(&a.df_dq, &b.df_dq, "df/dq"));
            let off = Joints(q.0.map(|v| v + 0.003));
            for joints in [q, off] {
                worst = worst.max(assert_close(
                    &forced.closure_residuals(pose, &joints),
                    &paper.closure_residuals(pose, &joints),
                    "residuals",
                ));
                worst = worst.max(assert_close(
                    &flat4(forced.closure_jacobian_pose(pose, &joints)),
                    &flat4(paper.closure_jacobian_pose(pose, &joints)),
                    "df/dx",
                ));
                worst = worst.max(assert_close(
                    &forced.closure_jacobian_joints(pose, &joints),
                    &paper.closure_jacobian_joints(pose, &joints),
                    "df/dq",
                ));
                let (a, b) = (
                    forced.closure_jacobian_geometry_extended(pose, &joints),
                    paper.closure_jacobian_geometry_extended(pose, &joints),
                );
                for r in 0..4 {
                    let (ra, rb): (Vec<f64>, Vec<f64>) = (0..EXTENDED_PARAMETER_COUNT)
                        .map(|c| (a[(r, c)], b[(r, c)]))
                        .unzip();
                    worst = worst.max(assert_close(&ra, &rb, "df/dK"));
                }
            }
            let (a, b) = (
                forced.pose_sensitivity_extended(pose, &q).unwrap(),
                paper.pose_sensitivity_extended(pose, &q).unwrap(),
            );
            for c in 0..EXTENDED_PARAMETER_COUNT {
                let (ca, cb): (Vec<f64>, Vec<f64>) = (0..4).map(|r| (a[(r, c)], b[(r, c)])).unzip();
                worst = worst.max(assert_close(&ca, &cb, "dx/dK"));
            }
            worst = worst.max(assert_close(
                &flat4(forced.kinematic_jacobian(pose, &q).unwrap()),
                &flat4(paper.kinematic_jacobian(pose, &q).unwrap()),
                "dx/dq",
            ));
            let guess = Pose::new(pose.x + 3.0, pose.y - 2.0, pose.z + 1.0, pose.theta);
            worst = worst.max(assert_close(
                &forced.fkm(&q, &guess).unwrap().to_array(),
                &paper.fkm(&q, &guess).unwrap().to_array(),
                "fkm",
            ));
            worst = worst.max(assert_close(
                &forced.fkm_cold(&q).unwrap().to_array(),
                &paper.fkm_cold(&q).unwrap().to_array(),
                "fkm_cold",
            ));
            assert_eq!(
                forced.assembly_mode(pose, &q),
                paper.assembly_mode(pose, &q)
            );
        }
        let joints: Vec<Joints> = poses.iter().map(|p| paper.ikm(p).unwrap()).collect();
        for &isa in crate::batch::Isa::supported() {
            let (mut a, mut b) = (
                vec![Joints::default(); poses.len()],
                vec![Joints::default(); poses.len()],
            );
            forced.ikm_batch_on(isa, &poses, &mut a).unwrap();
            paper.ikm_batch_on(isa, &poses, &mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                worst = worst.max(assert_close(&x.0, &y.0, "ikm_batch"));
            }
            let (mut a, mut b) = (
                vec![Pose::default(); poses.len()],
                vec![Pose::default(); poses.len()],
            );
            forced.fkm_batch_on(isa, &joints, &poses, &mut a).unwrap();
            paper.fkm_batch_on(isa, &joints, &poses, &mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                worst = worst.max(assert_close(&x.to_array(), &y.to_array(), "fkm_batch"));
            }
        }
        eprintln!(
            "tilted formulas at zero tilt: largest relative difference {worst:e} over {} poses",
            poses.len()
        );
    }

    /// sin and cos of the arm angle from the IKM's half-angle tangent, against libm's sin and cos
    /// of the angle the IKM returns: within 4 eps relative over arm angles of +-1.2 rad (the
    /// workspace's are within +-1) with a positive denominator (par4's usual quotient), and
    /// within 4 eps absolute over the whole circle with denominators of either sign, for
    /// denominators of every scale the IKM meets (|I|, |J|, |K| from 1e2 to 1e8 mm^2).
    #[test]
    fn half_angle_sin_cos_matches_libm() {
        let mut state = 0x2545_F491_4F6C_DD1D_u64;
        let mut unit = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut relative, mut absolute) = (0.0_f64, 0.0_f64);
        for k in 0..1_000_000 {
            let wide = k % 2 == 1;
            let half_range = if wide { std::f64::consts::PI } else { 1.2 };
            let t = ((unit() - 0.5) * half_range).tan();
            let den =
                10.0_f64.powf(2.0 + 6.0 * unit()) * (1.0 - 2.0 * f64::from(u8::from(unit() < 0.1)));
            let num = t * den;
            let phi = 2.0 * num.atan2(den);
            // The scale as `joint_derivatives` computes it, with sqrt(Delta) of the size of den.
            let root = den.abs() * (0.5 + unit());
            let reciprocal = 1.0 / ((num * num + den * den) * root);
            let (s, c) = sin_cos_of_half_angle_tangent(num, den, reciprocal * root);
            let (ls, lc) = phi.sin_cos();
            // With a negative denominator phi is near +-2 pi, where libm's sin of the rounded
            // phi is only accurate in absolute terms.
            if !wide && den > 0.0 {
                relative = relative.max(ulps(s, ls)).max(ulps(c, lc));
            }
            absolute = absolute.max((s - ls).abs().max((c - lc).abs()) / f64::EPSILON);
        }
        eprintln!("half-angle sin/cos: {relative} eps relative, {absolute} eps absolute");
        assert!(relative <= 4.0, "{relative} eps relative");
        assert!(absolute <= 4.0, "{absolute} eps absolute");
    }

    /// |a - b| in units of eps |b|.
    fn ulps(a: f64, b: f64) -> f64 {
        (a - b).abs() / f64::EPSILON / b.abs().max(f64::MIN_POSITIVE)
    }
}
