//! # par4-identify (under construction)

mod error;

pub use error::IdentifyError;

mod solver;
pub use solver::{
    EvaluationFailed, FactorizationCounts, LeastSquaresProblem, LmOptions, LmReport, LmResult,
    LmWorkspace, Termination, levenberg_marquardt, levenberg_marquardt_with_workspace,
};

mod measurements;
mod pairs;
mod registration;

pub use measurements::{
    AngleUnit, ColumnMap, CsvFormat, Delimiter, Joined, JointLogFormat, LengthUnit, Measurement,
    Measurements, REPEAT_JOINT_TOLERANCE_RAD, TrackerExportFormat, TrackerPoint, Unmatched,
    join_by_name, join_by_name_with, parse_joint_log, parse_measurements, parse_tracker_export,
    read_joint_log, read_measurements, read_tracker_export,
};
pub use pairs::{PairSelection, parse_pairs, read_pairs};
pub use registration::{Registration, RigidTransform, register_points};

mod distances;
mod identifiability;
mod identify;
mod positions;
mod selection;
mod tracking;

pub use distances::{DistanceProblem, cold_poses, measured_distances};
pub use identifiability::{
    ColumnInfo, DEFAULT_RANK_RCOND, Identifiability, NullCombination, Uncertainty,
    analyse_identifiability, analyse_solution, estimate_uncertainty,
};
pub use identify::{Identification, IdentifyOptions, ResidualStats, Restart, identify_distances};
pub use positions::{FRAME_PARAMETER_NAMES, PositionIdentification, identify_positions};
pub use selection::ParameterSelection;
