//! # par4-identify: geometric identification of Par4 from laser-tracker measurements
//!
//! A campaign is a set of measurements i = 1..N: the joint readings q_i of the four motors and
//! the point m_i of the plate's reflector B'0, measured by a laser tracker in its own, unknown
//! frame. For pairs (a, b) of measurements, Corbel et al. (MMAR'06, eq. 19) identify the
//! geometry K by
//!
//! min_K sum_k (D^n_k(K) - D^r_k)^2,  D^n_k = |p(q_a, K) - p(q_b, K)|,  D^r_k = |m_a - m_b|,
//!
//! where p(q, K) is B'0 from the forward kinematics of par4-model. Distances do not depend on
//! the tracker frame. The Jacobian is analytic: dr_k/dK = u_k^T (dp_a/dK - dp_b/dK) with u_k
//! the unit vector between the two points and dp/dK from the pose sensitivity
//! dx/dK = -(df/dx)^-1 df/dK of the model.
//!
//! - [`identify_distances`]: the distance problem, solved by [`levenberg_marquardt`] (MINPACK
//!   lmder: scaled trust region on faer), each point's assembly mode tracked, with
//!   [`Identifiability`] (SVD of the column-scaled Jacobian, null space in named parameters)
//!   and [`Uncertainty`] (propagated from the noise of the measured points, correlations)
//!   before and after ([`predict_distance_uncertainty`]: the same for a planned campaign). By
//!   default ([`Start::Inverse`]) the distance solve starts from the estimate of the inverse
//!   formulation below (two stages); with `pairs` large it accumulates J^T J and J^T r pair by
//!   pair ([`DistanceSolver`], [`StreamedDistanceProblem`]) instead of storing J;
//! - [`identify_inverse`]: the inverse (IKM-residual) formulation,
//!   r_{4k+i} = l_i (q_{i,k} - IKM_i(T m_k, theta_k; K)), with the tracker-to-robot transform T
//!   and one plate rotation theta_k per point as unknowns, and
//!   dIKM_i/dz = -(df_i/dz) / (df_i/dq_i) from the closure equation. Its Jacobian is block
//!   sparse (each point touches the shared columns and its own theta), so the same
//!   Levenberg-Marquardt eliminates the thetas by a Schur complement
//!   ([`levenberg_marquardt_block`]): linear in the number of points. [`identify_ikm`] adds
//!   the campaign's distance statistics;
//! - [`identify_positions`]: the measured positions with the tracker frame (eq. 22-25) as six
//!   more unknowns; [`register_points`] is the closed-form Kabsch registration;
//! - [`identify`]: any of the three, as [`IdentifyOptions::formulation`] says, with the
//!   outlier test of every shot ([`OutlierOptions`], `pipeline/outliers.rs`): by default the
//!   worst shot that fails it is left out and the formulation solved again, while one fails;
//!   and, in every formulation, a robust [`Loss`] (Huber, soft L1, Cauchy; [`LmOptions::loss`])
//!   of each shot's residual block, inside the one Levenberg-Marquardt (`solver/loss.rs`);
//! - [`select_model`]: the paper's parameters against the extended model (the tilts of the
//!   motor axes, [`ParameterSelection::extended_default`]), by k-fold cross-validation over
//!   shots, an F-test of the residual reduction and, when given, a validation campaign;
//! - [`read_measurements`], [`read_tracker_export`], [`read_joint_log`], [`join_by_name`],
//!   [`PairSelection`], [`read_pairs`]: the data, from many file dialects, with errors that name
//!   the file, the line and the column, validated once into a [`Campaign`];
//!   [`read_numeric_columns`] reads named numeric columns of a table with the same reader, and
//!   [`CsvTable`] writes CSV with numbers to full precision.
//!
//! | the paper | where par4 implements it |
//! | --- | --- |
//! | eq. 1-2, the vector K | `par4_model::Geometry`; the subset identified: [`ParameterSelection`] |
//! | eq. 3-18, IKM, FKM and their Jacobians | `par4-model` |
//! | eq. 19, the distance least squares | `problem/distance.rs` (dense), `problem/distance_streamed.rs` (streamed), `pipeline/distances.rs` |
//! | Levenberg-Marquardt | `solver/` (one trust-region core: `solver/mod.rs`; dense, normal-equations and block-sparse backends) |
//! | section IV-C, the parameters identified | [`ParameterSelection::paper_default`] |
//! | eq. 22-24, the tracker frame | `frame.rs` ([`RigidTransform`], Z-Y-X angles, [`register_points`]) |
//! | eq. 25, positions least squares | `problem/position.rs`, `pipeline/positions.rs` |
//! | identifiability and uncertainty (beyond the paper) | `analysis/` |
//! | the inverse formulation (beyond the paper) | `problem/inverse.rs`, `pipeline/inverse.rs` |
//! | the defects of the forearm parallelograms (beyond the paper) | [`ParameterSelection`] (`defects`), `problem/parallelogram.rs`, `analysis/parallelogram.rs` |
//!
//! ```
//! use par4_identify::{Campaign, IdentifyOptions, PairSelection, identify_distances};
//! use par4_model::{Geometry, Joints, Pose};
//!
//! // A robot whose arm 0 is 2 mm longer than the nominal, measured at 60 poses by a tracker
//! // whose frame is shifted and turned.
//! let nominal = Geometry::par4_nominal();
//! let mut real = nominal;
//! real.chains[0].arm += 2.0;
//! let (nominal_model, real_model) = (nominal.kinematics(), real.kinematics());
//! let (mut joints, mut points) = (Vec::new(), Vec::new());
//! for k in 0..60 {
//!     let t = k as f64;
//!     let commanded = Pose::from_degrees(150.0 * (0.7 * t).sin(), -50.0 + 150.0 * (1.3 * t).cos(), -420.0 + 80.0 * (0.4 * t).sin(), 30.0 * (0.9 * t).sin());
//!     let q = nominal_model.ikm(&commanded)?;
//!     let p = real_model.fkm_cold(&q)?.position();
//!     joints.push(q);
//!     points.push([p[1] + 1000.0, -p[0] + 2000.0, p[2] - 500.0]);
//! }
//! let options = IdentifyOptions {
//!     selection: par4_identify::ParameterSelection::from_names(&["arm0", "arm1", "arm2", "arm3"])?,
//!     ..IdentifyOptions::default()
//! };
//! let campaign = Campaign::new(joints, points)?;
//! let pairs = PairSelection::Consecutive.pairs(campaign.len())?;
//! let result = identify_distances(&nominal, &campaign, &pairs, &options)?;
//! assert!(result.report.termination.converged());
//! assert!((result.geometry.chains[0].arm - real.chains[0].arm).abs() < 1e-6);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod analysis;
mod campaign;
mod error;
mod frame;
mod io;
mod pipeline;
mod problem;
mod selection;
mod solver;
#[cfg(test)]
mod test_support;

pub use analysis::{
    ColumnInfo, DEFAULT_RANK_RCOND, Identifiability, NullCombination, Uncertainty,
    analyse_identifiability, analyse_identifiability_normal, analyse_solution,
    analyse_solution_normal, chi_square_upper_tail, estimate_uncertainty,
    f_distribution_upper_tail,
};
pub use campaign::Campaign;
pub use error::{FlaggedShot, IdentifyError, RegistrationFailure, RowFailure, Stage};
pub use frame::{Registration, RigidTransform, register_points};
pub use io::{
    AngleUnit, CLOSEST_SIBLING_MEDIAN, ColumnMap, CsvFormat, CsvTable, CsvValue, Delimiter, Joined,
    JointLogFormat, LengthUnit, Measurement, Measurements, NumericColumns, PairSelection,
    REPEAT_JOINT_TOLERANCE_RAD, REPEAT_OUTLIER_THRESHOLD, REPEAT_SCALE_FLOOR_MM, RepeatOutlier,
    TrackerExportFormat, TrackerPoint, Unmatched, join_by_name, join_by_name_with, parse_joint_log,
    parse_measurements, parse_numeric_columns, parse_pairs, parse_tracker_export, read_joint_log,
    read_measurements, read_numeric_columns, read_pairs, read_tracker_export,
};
pub use pipeline::{
    CandidateEvaluation, CandidateFailure, CrossValidation, DEFAULT_LOSS_SCALE_MM,
    DEFAULT_MAX_OUTLIER_FRACTION, DEFAULT_OUTLIER_THRESHOLD, DistanceSolver, ExcludedRow,
    Exclusion, Formulation, Identification, Identified, IdentifyOptions, IkmIdentification,
    InverseIdentification, InverseStage, ModelChoice, ModelKind, ModelSelection,
    ModelSelectionOptions, Outlier, OutlierAction, OutlierHandling, OutlierOptions,
    PositionDetails, PositionIdentification, Prediction, ResidualStats, Restart,
    STREAMED_JACOBIAN_ENTRIES, ShotTest, Start, cross_validate, f_test, fold_of, identify,
    identify_distances, identify_ikm, identify_inverse, identify_positions, point_noise_covariance,
    point_noise_std, predict_distance_uncertainty, predict_distances, predict_distances_from,
    select_model,
};
pub use problem::distance::DistanceProblem;
pub use problem::distance_streamed::StreamedDistanceProblem;
pub use problem::position::FRAME_PARAMETER_NAMES;
pub use problem::{cold_poses, measured_distances};
pub use selection::{
    DEFECT_COLUMN_OFFSET, DEFECTS_SHORTHAND, ParameterSelection, SELECTABLE_PARAMETER_COUNT,
    TIED_TILT_NAMES, selectable_parameter_kind, selectable_parameter_name,
};
pub use solver::{
    BlockResult, BlockSparseProblem, Corrector, EvaluationFailed, FactorizationCounts,
    LeastSquaresProblem, LmOptions, LmReport, LmResult, LmWorkspace, Loss, LossValue,
    NormalEquationsProblem, NormalEquationsResult, NormalEquationsWorkspace, Termination,
    levenberg_marquardt, levenberg_marquardt_block, levenberg_marquardt_normal_equations,
    levenberg_marquardt_with_workspace,
};
