//! # par4-sim: the simulation study of Corbel et al. (MMAR'06), by Monte Carlo
//!
//! The paper checks its distance-based calibration on a simulated Par4 (section IV-D, Table I,
//! Fig. 7) and then validates the calibrated robot with a rotation test, the straightness of
//! software lines (Table III) and the absolute accuracy after registration (Table IV). This
//! crate reproduces both on a simulated robot, over many random campaigns:
//!
//! - [`simulate`]: runs of "measure a campaign on the true robot, identify from the nominal",
//!   with quantiles over runs of the distance errors before and after, the parameter errors
//!   and the true accuracy of the identified model on fresh noise-free poses;
//! - [`validate`]: runs of "calibrate, then validate before and after", with the three
//!   validations of section IV-E.3;
//! - [`plan`]: planning a campaign before measuring it (poses, pairs, predicted uncertainty)
//!   and checking the plan on simulated true robots.
//!
//! A campaign is built as a controller and a tracker would build it: commanded poses in the
//! usable workspace ([`sample_poses`]), joint readings from the nominal IKM, the real pose from
//! the FKM of those readings under the true geometry, B'0 moved by the robot's repeatability,
//! seen by a tracker standing at a random place, with Gaussian noise. Every run draws its
//! numbers from ChaCha streams seeded by (seed, run index) only ([`run_seed`]), so results do
//! not depend on the number of threads. `docs/simulation.md` explains every interpretation of
//! the paper made here.
//!
//! ```
//! use par4_sim::{SimulationConfig, simulate};
//!
//! // Table I with 8 runs instead of 200.
//! let config = SimulationConfig { runs: 8, ..SimulationConfig::table1() };
//! let summary = simulate(&config, None)?;
//! assert_eq!(summary.runs, 8);
//! assert!(summary.distance_error_after_mm.max.median < 0.05);
//! println!("median max distance error after: {} mm", summary.distance_error_after_mm.max.median);
//! # Ok::<(), par4_sim::SimError>(())
//! ```

mod config;
mod design;
mod error;
mod extended;
mod measure;
pub mod plan;
mod sampling;
mod simulate;
mod stats;
mod validation;

pub use config::{
    AbsoluteAccuracyTest, AccuracyCheck, LineTests, MeasurementPlan, NoiseModel,
    PAPER_REPEATABILITY_MM, PAPER_TRACKER_SIGMA_MM, PairMode, PoseBox, PoseSampling, PoseSelection,
    RandomErrors, RotationTest, Scenario, SimulationConfig, TrackerPlacement, TrueGeometry,
    ValidationConfig, ValidationTests, table1_errors, table1_true_geometry,
};
pub use design::{
    DesignPose, Executed, PlannedDesign, PlannerSettings, PoseDesign, execute_design,
    nominal_design, nominal_design_joints, plan_design, reached_poses, surviving_pairs,
};
pub use error::SimError;
pub use extended::{CandidateRecord, ModelSelectionRun, model_selection_run};
pub use measure::{Stream, random_tracker_frame, run_seed, stream_rng};
pub use sampling::{SampledPose, normalised_joint_extent, passes_selection, sample_poses};
pub use simulate::{
    AccuracyResult, Campaign, PairErrors, ParameterError, ParameterErrorQuantiles, Progress,
    RunDetail, RunFailure, RunRecord, SUSPECT_FACTOR, SimulationSummary, accuracy_check,
    draw_true_geometry, max_parameter_errors, parameter_errors, simulate, simulate_campaign,
    simulate_design_campaign, simulate_planned_run, simulate_run,
};
pub use stats::{
    ErrorQuantiles, MaxRms, PERCENTILE_DEFINITION, Quantiles, distance, fit_line,
    max_pairwise_distance, percentile, straightness,
};
pub use validation::{
    AbsoluteAccuracy, AbsoluteSummary, BeforeAfter, CalibrationSummary, LineResult, LineSummary,
    MeanMax, MetricSummary, RotationResult, RotationSummary, StraightnessSummary, ValidationRun,
    ValidationRunRecord, ValidationStudy, ValidationSummary, validate, validate_geometry,
    validate_run, workspace_centre,
};
