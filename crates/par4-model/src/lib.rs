//! # par4-model: the kinematic model of the Par4 parallel robot
//!
//! Par4 (Nabat et al., IROS'05) moves its traveling plate with four arms driven by rotary
//! motors; the plate's articulated parallelogram turns a plate rotation theta into a tool
//! rotation (x4). Following Corbel et al. (MMAR'06), the plate is contracted to a bar of
//! length `h`, and the robot is described by the 29 parameters of eq. 1,
//!
//! K = [xp_i, yp_i, zp_i, alpha_i, q_offset_i, l_i, L_i  (i = 0..3), h],
//!
//! stored chain-major in a [`Geometry`]. With u_i = (cos alpha_i, sin alpha_i, 0) and the
//! geometric arm angle phi_i = q_i + q_offset_i, the arm tip and the plate points are
//!
//! A_i = P_i + l_i (cos(phi_i) u_i - sin(phi_i) z0),
//! B'_0 = B'_1 = (X, Y, Z),  B'_2 = B'_3 = (X - h sin(theta), Y + h cos(theta), Z),
//!
//! and each chain closes when f_i = |A_i - B'_i|^2 - L_i^2 = 0 (eq. 3, with the forearm length).
//! Everything here is built on that one closure function:
//!
//! - [`Kinematics::ikm`]: eq. 10-17, `I sin(phi) + J cos(phi) + K = 0` solved in closed form on a
//!   fixed branch, with [`Kinematics::ikm_batch`] for throughput;
//! - [`Kinematics::fkm`]: Newton on f(x, q) = 0 (eq. 18) with the analytic 4x4 Jacobian, warm
//!   from a guess, and [`Kinematics::fkm_cold`], which follows the assembly mode of the home
//!   pose by continuation in joint space;
//! - the derivatives df/dx, df/dq, df/dK, the kinematic Jacobian dx/dq and the pose
//!   sensitivity dx/dK = -(df/dx)^-1 df/dK;
//! - [`SingularityMeasures`] and the workspace predicate [`Kinematics::in_workspace`];
//! - [`Kinematics::ikm_derivatives`]: the joints of a pose with their derivatives with respect
//!   to the pose and the parameters, for the inverse (joint-residual) identification.
//!
//! An extension relaxes the paper's hypothesis ii (horizontal motor axes): each chain may carry
//! a tilt beta_i of its motor axis about u_i ([`ChainGeometry::tilt`]), and then
//! A_i = P_i + l_i (cos(phi_i) u_i - sin(phi_i) w_i), w_i = cos(beta_i) z0 - sin(beta_i) v_i. The
//! tilts are not in K: they are entries 29..=32 of the extended vector
//! ([`Geometry::to_extended_vector`]). With every tilt zero the model is the paper's, computed
//! by the same code as before the extension.
//!
//! A second extension relaxes hypotheses i and iv (a plate parallel to the base, perfect
//! forearm parallelograms): the optional [`Geometry::parallelogram`] section describes unequal
//! rods, unequal spacings and skewed bars ([`ParallelogramGeometry`], 24 defects with their own
//! vector), and [`ParallelogramKinematics`] solves the closure with the small plate rotation
//! omega they cause, to first order, and its effect on the reflector. [`Kinematics`] remains
//! the model with perfect parallelograms.
//!
//! Units: mm and radians inside; geometry files use mm and degrees.
//!
//! ```
//! use par4_model::{Geometry, Pose};
//!
//! let geometry = Geometry::par4_nominal();
//! let model = geometry.kinematics();
//! let pose = Pose::from_degrees(100.0, -20.0, -400.0, 15.0);
//! let joints = model.ikm(&pose)?;
//! let back = model.fkm_cold(&joints)?;
//! assert!((back.x - pose.x).abs() < 1e-9 && (back.theta - pose.theta).abs() < 1e-12);
//! # Ok::<(), par4_model::ModelError>(())
//! ```

mod batch;
mod error;
mod follow;
mod geometry;
mod kinematics;
mod parallelogram;
mod pose;
mod scalar;
mod singularity;

pub use error::{ColdFkmCheck, ModelError};
pub use follow::{FOLLOW_STEP_MM, follow_geometry_change};
pub use geometry::{
    CHAIN_KEYS, ChainGeometry, EXTENDED_PARAMETER_COUNT, EXTENDED_PARAMETER_NAMES, Geometry,
    PARAMETER_COUNT, PARAMETER_NAMES, PARAMETERS_PER_CHAIN, ParameterKind,
    extended_parameter_index, parameter_index, parameter_kind, tilt_index,
};
pub use kinematics::{
    AssemblyMode, COLD_CORRECTION_RATIO, COLD_JOINT_TOLERANCE_RAD, ExtendedGeometryJacobian,
    FkmOptions, GeometryJacobian, IkmDerivatives, Kinematics,
};
pub use parallelogram::kinematics::{
    PLATE_STATE_COUNT, ParallelogramKinematics, PlateDefectJacobian, PlateGeometryJacobian,
    PlateJointJacobian, PlatePose, PlateStateJacobian,
};
pub use parallelogram::{
    ChainParallelogram, DEFECT_KEYS, DEFECTS_PER_CHAIN, PARALLELOGRAM_PARAMETER_COUNT,
    PARALLELOGRAM_PARAMETER_NAMES, ParallelogramGeometry, parallelogram_parameter_index,
    parallelogram_parameter_kind,
};
pub use pose::{Joints, Pose, TOOL_AMPLIFICATION, plate_angle, tool_angle};
pub use scalar::wrap_angle;
pub use singularity::{SingularityMeasures, WorkspaceLimits, WorkspaceVerdict};
