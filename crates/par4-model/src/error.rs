//! [`ModelError`]: every failure of the kinematic model, with the numbers that explain it.

use thiserror::Error;

/// Everything that can go wrong in the kinematic model.
///
/// Each variant carries the numbers needed to diagnose the failure without a debugger.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    /// A pose that chain `chain` cannot reach: the discriminant `I^2 + J^2 - K^2` of eq. 15 is negative.
    #[error("pose unreachable by chain {chain}: discriminant {discriminant:.6e} < 0")]
    Unreachable {
        /// Chain index 0..3.
        chain: usize,
        /// The discriminant of eq. 15 (mm^4); negative means the forearm cannot close the loop.
        discriminant: f64,
    },
    /// A pose where chain `chain` is at a serial singularity: df_i/dq_i = 0 (the forearm lies
    /// along the arm tip's direction of motion, the edge of the chain's workspace), so the
    /// joint does not depend smoothly on the pose and its derivatives do not exist.
    #[error(
        "serial singularity of chain {chain}: df/dq = {derivative:.3e} mm^2/rad, the joint derivatives do not exist"
    )]
    SerialSingularity {
        /// Chain index 0..3.
        chain: usize,
        /// df_i/dq_i (mm^2/rad): zero, or not finite.
        derivative: f64,
    },
    /// Newton's method (eq. 18) did not reach the tolerance.
    #[error(
        "forward kinematics did not converge after {iterations} iterations (closure residual {residual:.3e} mm)"
    )]
    NotConverged {
        /// Newton iterations performed.
        iterations: usize,
        /// Largest closure residual, expressed as a length error (mm).
        residual: f64,
    },
    /// The closure Jacobian df/dx is singular: a parallel singularity.
    #[error(
        "singular closure Jacobian after {iterations} iterations (closure residual {residual:.3e} mm, pivot {pivot:.3e})"
    )]
    SingularJacobian {
        /// Newton iterations performed.
        iterations: usize,
        /// Largest closure residual, expressed as a length error (mm).
        residual: f64,
        /// The smallest pivot met in the elimination.
        pivot: f64,
    },
    /// The continuation path from the home pose could not be followed.
    #[error(
        "continuation from the home pose failed at fraction {fraction:.6} of the joint path ({cause})"
    )]
    ContinuationFailed {
        /// How far along the straight joint path from home to the target the tracking got, 0..1.
        fraction: f64,
        /// The failure met at the smallest allowed step.
        cause: Box<ModelError>,
    },
    /// The cold FKM ([`crate::Kinematics::fkm_cold`]) reached a pose that fails one of the
    /// checks of its answer: it is not returned, since it may be another closure solution than
    /// the one of the home pose's assembly mode.
    #[error(
        "the cold forward kinematics of joints ({:.6}, {:.6}, {:.6}, {:.6}) deg is refused: {check}",
        joints_deg[0], joints_deg[1], joints_deg[2], joints_deg[3]
    )]
    ColdFkmRefused {
        /// The joints asked for (deg).
        joints_deg: [f64; 4],
        /// The check the pose failed.
        check: ColdFkmCheck,
    },
    /// A pose could not be followed, at fixed joints, through a change of geometry
    /// ([`crate::follow_geometry_change`]).
    #[error(
        "following the pose through the change of geometry failed at fraction {fraction:.6} of the change ({cause})"
    )]
    FollowFailed {
        /// How far along the straight path from the first geometry to the second the pose
        /// was followed, 0..1.
        fraction: f64,
        /// The failure met at the smallest allowed step.
        cause: Box<ModelError>,
    },
    /// One step of following a pose through a change of geometry landed too far from where it
    /// started, or in another assembly mode: the signs of a jump to another branch.
    #[error(
        "the step landed {moved_mm:.3e} mm from its start (limit {limit_mm} mm){}",
        if *mode_changed { ", in another assembly mode" } else { "" }
    )]
    FollowStepRefused {
        /// How far the step moved the pose (mm, the turn counted as h theta).
        moved_mm: f64,
        /// The most a step may move it (mm).
        limit_mm: f64,
        /// Whether det(df/dx) changed sign.
        mode_changed: bool,
    },
    /// A failure inside a batch call, with the index of the element that failed.
    #[error("element {index}: {source}")]
    Batch {
        /// 0-based index in the batch.
        index: usize,
        /// The failure.
        source: Box<ModelError>,
    },
    /// A geometry value that is not acceptable.
    #[error("invalid geometry parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// The parameter name, such as `forearm2` or `h`.
        name: String,
        /// The offending value, in file units (mm or deg).
        value: f64,
        /// Why it was refused.
        reason: &'static str,
    },
    /// A geometry file with other than four `[[chain]]` tables.
    #[error("a Par4 geometry has exactly 4 [[chain]] tables, found {found}")]
    ChainCount {
        /// How many were found.
        found: usize,
    },
    /// A `[parallelogram]` section with other than four `[[parallelogram.chain]]` tables.
    #[error(
        "a [parallelogram] section has exactly 4 [[parallelogram.chain]] tables, found {found}"
    )]
    ParallelogramChainCount {
        /// How many were found.
        found: usize,
    },
    /// A flat parameter vector of the wrong length.
    #[error("a geometry vector has {expected} entries, got {found}")]
    VectorLength {
        /// 29 for K, 33 for the extended vector, 24 for the parallelogram defects.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// A geometry file that is not valid TOML or does not follow the schema.
    #[error("{0}")]
    Toml(String),
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's message.
        message: String,
    },
}

/// The check of the cold FKM's answer that a pose failed ([`ModelError::ColdFkmRefused`]).
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ColdFkmCheck {
    /// The IKM of the pose, on the conventioned branch, does not give back the joints: some
    /// chain closes on its other elbow.
    #[error(
        "the IKM of the pose gives back the joints only to {max_error_rad:.3e} rad (at most {tolerance_rad:.1e} rad)"
    )]
    JointsNotReproduced {
        /// Largest |IKM(pose)_i - q_i| (rad); infinite when the IKM fails at the pose.
        max_error_rad: f64,
        /// The allowed difference (rad).
        tolerance_rad: f64,
    },
    /// det(df/dx) at the pose has not the sign it has at the home pose.
    #[error(
        "det(df/dx) is {det:.3e} at the pose and {home_det:.3e} at the home pose: another assembly mode"
    )]
    AssemblyModeChanged {
        /// det(df/dx) at the pose.
        det: f64,
        /// det(df/dx) at the home pose.
        home_det: f64,
    },
}

impl ModelError {
    /// Whether this is a failure of the computation on acceptable input (a Newton iteration or a
    /// continuation that does not converge, a singular Jacobian), as opposed to an input that
    /// cannot be accepted (an unreachable pose, an invalid geometry, a bad file).
    pub fn is_numerical(&self) -> bool {
        match self {
            Self::NotConverged { .. }
            | Self::SingularJacobian { .. }
            | Self::ContinuationFailed { .. }
            | Self::ColdFkmRefused { .. }
            | Self::FollowFailed { .. }
            | Self::FollowStepRefused { .. } => true,
            Self::Batch { source, .. } => source.is_numerical(),
            _ => false,
        }
    }
}
