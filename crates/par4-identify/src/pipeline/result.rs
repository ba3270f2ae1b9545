//! What an identification returns: the geometry, the distances before and after, the
//! identifiability and uncertainty, the solver's report, and what the pipeline did on the way
//! (the first stage, restarts, rows left out).

use par4_model::{Geometry, Joints, ModelError, Pose};
use rayon::prelude::*;

use super::registration::Registered;
use crate::analysis::{Identifiability, Uncertainty};
use crate::problem::tracking::PointSensitivities;
use crate::solver::{LmReport, Termination};
use crate::{IdentifyError, ParameterSelection, RigidTransform};

/// The pose of a row left out: NaN everywhere.
pub(crate) const NAN_POSE: Pose = Pose {
    x: f64::NAN,
    y: f64::NAN,
    z: f64::NAN,
    theta: f64::NAN,
};

/// Summary statistics of a set of residuals (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResidualStats {
    /// Root mean square.
    pub rms_mm: f64,
    /// Largest absolute value.
    pub max_mm: f64,
    /// Mean (signed).
    pub mean_mm: f64,
}

impl ResidualStats {
    /// The statistics of `residuals` (zeros for an empty slice).
    pub fn of(residuals: &[f64]) -> Self {
        if residuals.is_empty() {
            return Self {
                rms_mm: 0.0,
                max_mm: 0.0,
                mean_mm: 0.0,
            };
        }
        let n = residuals.len() as f64;
        Self {
            rms_mm: (residuals.iter().map(|r| r * r).sum::<f64>() / n).sqrt(),
            max_mm: residuals.iter().fold(0.0_f64, |m, r| m.max(r.abs())),
            mean_mm: residuals.iter().sum::<f64>() / n,
        }
    }

    /// The statistics of `model - measured` over the pairs where the model distance is a
    /// number (a pair with a row the geometry cannot assemble has none).
    pub fn of_differences(model: &[f64], measured: &[f64]) -> Self {
        let differences: Vec<f64> = model
            .iter()
            .zip(measured)
            .map(|(a, b)| a - b)
            .filter(|r| r.is_finite())
            .collect();
        Self::of(&differences)
    }
}

/// A measurement left out of an identification or one of its stages, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcludedRow {
    /// Row index in the campaign.
    pub index: usize,
    /// Its identifier, if the data has one.
    pub id: Option<String>,
    /// What kind of reason left it out.
    pub kind: Exclusion,
    /// Why it could not be used, in words.
    pub reason: String,
}

/// The kinds of reason a row is left out for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exclusion {
    /// A geometry cannot assemble its joints (the FKM fails).
    NotAssembled,
    /// Its point is out of reach of a geometry's IKM.
    OutOfReach,
    /// It fits far worse than the other rows: a blunder in the data, or a row the solve could
    /// not bring into its basin.
    Misfit,
}

/// What the first (inverse) stage of a two-stage identification did.
#[derive(Debug, Clone, PartialEq)]
pub struct InverseStage {
    /// Why the stage stopped.
    pub termination: Termination,
    /// Its iterations.
    pub iterations: usize,
    /// Arm-weighted joint residuals before and after (mm).
    pub before: ResidualStats,
    /// The same after.
    pub after: ResidualStats,
    /// Rows the stage could not use, with the reason.
    pub excluded: Vec<ExcludedRow>,
    /// None when its estimate started the distance solve; otherwise why it did not (the
    /// distance solve then started from the nominal).
    pub not_used: Option<String>,
}

/// Why and how an identification was solved a second time: from the position-based solution,
/// or, in a campaign with rows the nominal cannot assemble, from the nested solve over the rows
/// it assembles.
#[derive(Debug, Clone, PartialEq)]
pub struct Restart {
    /// What looked wrong with the first solve.
    pub reason: String,
    /// Its sum of squares (infinite when it failed).
    pub first_sum_of_squares: f64,
    /// Whether the restarted solve was better and is the result.
    pub kept_restart: bool,
}

/// The outcome of an identification. A run that did not converge is still an `Identification`:
/// `report.termination` says why it stopped.
#[derive(Debug, Clone)]
pub struct Identification {
    /// The starting geometry.
    pub nominal: Geometry,
    /// The identified geometry (the nominal with the selected parameters replaced).
    pub geometry: Geometry,
    /// The identified parameters.
    pub selection: ParameterSelection,
    /// The pairs of measurement rows.
    pub pairs: Vec<(usize, usize)>,
    /// D^r: distances between the measured points.
    pub measured_distances: Vec<f64>,
    /// D^n under the nominal geometry (NaN for a pair with a row the nominal cannot assemble;
    /// `before` is then over the other pairs).
    pub model_distances_before: Vec<f64>,
    /// D^n under the identified geometry (NaN for a pair with a row it cannot assemble).
    pub model_distances_after: Vec<f64>,
    /// Statistics of D^n - D^r before.
    pub before: ResidualStats,
    /// Statistics of D^n - D^r after.
    pub after: ResidualStats,
    /// Identifiability at the nominal.
    pub identifiability_before: Identifiability,
    /// Identifiability at the solution.
    pub identifiability_after: Identifiability,
    /// Standard deviations and correlations at the solution.
    pub uncertainty: Uncertainty,
    /// The solver's report.
    pub report: LmReport,
    /// Poses of every measurement under the identified geometry (NaN for a row left out).
    pub poses: Vec<Pose>,
    /// Set when the first solve looked wrong and a second route was tried.
    pub restart: Option<Restart>,
    /// The first stage of a two-stage identification ([`crate::Start::Inverse`]).
    pub inverse_stage: Option<InverseStage>,
    /// Rows no geometry along the way could assemble (neither the nominal nor the estimate
    /// that started the solve), with the reason: they are in no pair, and their `poses` are
    /// NaN. Empty when every row was used.
    pub excluded: Vec<ExcludedRow>,
    /// Pairs left out because they touch an excluded row or a shot left out by the outlier
    /// test (`pairs` holds the others).
    pub dropped_pairs: usize,
    /// Shots that failed the outlier test, in the order they were found: left out of the fit
    /// (with their pairs; their `poses` are NaN) or only reported. Empty when none failed or
    /// the test was not run ([`crate::OutlierHandling::Keep`]).
    pub outliers: Vec<Outlier>,
    /// The outlier test at the result, when it was run.
    pub shot_test: Option<ShotTest>,
    /// dp/dK at `poses`, when the solve that found them left them (the dense distance
    /// formulation on the paper's path): the outlier test takes them instead of computing
    /// them again.
    pub(crate) point_sensitivities: Option<PointSensitivities>,
    /// The outlier test's registration of `poses`, when the solve made it.
    pub(crate) registered: Option<Registered>,
}

/// What was done with a shot that failed the outlier test.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutlierAction {
    /// Left out of the fit, with its pairs.
    Excluded,
    /// Kept in the fit and listed ([`crate::OutlierHandling::Report`]).
    Reported,
}

/// A shot that failed the outlier test.
#[derive(Debug, Clone, PartialEq)]
pub struct Outlier {
    /// Row index in the campaign.
    pub index: usize,
    /// Its identifier, if the data has one.
    pub id: Option<String>,
    /// Its statistic at the result (robust standard deviations; see
    /// [`crate::OutlierOptions`]).
    pub statistic: f64,
    /// How far its measured point is from the identified model's point of its joints, after
    /// registration (mm).
    pub offset_mm: f64,
    /// Left out or only reported.
    pub action: OutlierAction,
}

/// The outlier test at an identification's result: every shot's statistic, the scale and the
/// threshold they were judged by.
#[derive(Debug, Clone, PartialEq)]
pub struct ShotTest {
    /// Per campaign row, its statistic (NaN for a row without a model point). Shots left out
    /// are evaluated too, against the registration and scale of the shots in the fit.
    pub statistic: Vec<f64>,
    /// Per campaign row, its offset (mm; NaN likewise).
    pub offset_mm: Vec<f64>,
    /// The robust per-coordinate noise estimate the offsets were divided by (mm).
    pub scale_mm: f64,
    /// The threshold.
    pub threshold: f64,
}

/// The solved part of an [`Identification`]: the geometry and what was found at it.
pub(crate) struct Solution {
    pub(crate) geometry: Geometry,
    pub(crate) model_distances: Vec<f64>,
    pub(crate) identifiability: Identifiability,
    pub(crate) uncertainty: Uncertainty,
    pub(crate) report: LmReport,
    pub(crate) poses: Vec<Pose>,
    pub(crate) point_sensitivities: Option<PointSensitivities>,
    pub(crate) registered: Option<Registered>,
}

/// The state at the nominal geometry that an identification starts from.
#[derive(Clone)]
pub(crate) struct Before {
    pub(crate) nominal: Geometry,
    pub(crate) model_distances: Vec<f64>,
    pub(crate) identifiability: Identifiability,
}

impl Identification {
    /// The identification of `solution`, judged on the distances of `pairs`.
    pub(crate) fn new(
        before: &Before,
        selection: &ParameterSelection,
        pairs: Vec<(usize, usize)>,
        measured_distances: Vec<f64>,
        solution: Solution,
    ) -> Self {
        Self {
            nominal: before.nominal,
            geometry: solution.geometry,
            selection: selection.clone(),
            pairs,
            before: ResidualStats::of_differences(&before.model_distances, &measured_distances),
            after: ResidualStats::of_differences(&solution.model_distances, &measured_distances),
            measured_distances,
            model_distances_before: before.model_distances.clone(),
            model_distances_after: solution.model_distances,
            identifiability_before: before.identifiability.clone(),
            identifiability_after: solution.identifiability,
            uncertainty: solution.uncertainty,
            report: solution.report,
            poses: solution.poses,
            point_sensitivities: solution.point_sensitivities,
            registered: solution.registered,
            restart: None,
            inverse_stage: None,
            excluded: Vec::new(),
            dropped_pairs: 0,
            outliers: Vec::new(),
            shot_test: None,
        }
    }

    /// Sum of squared distance residuals at the solution (mm^2), over the pairs it can
    /// evaluate.
    pub fn sum_of_squares(&self) -> f64 {
        self.model_distances_after
            .iter()
            .zip(&self.measured_distances)
            .map(|(n, r)| (n - r).powi(2))
            .filter(|v| v.is_finite())
            .sum()
    }

    /// Of two solves of the same problem, the one with the lower sum of squares, with the
    /// [`Restart`] that records why the second was tried. `first` may have failed; the second
    /// route is `None` when it could not be taken.
    pub(crate) fn keep_better(
        first: Result<Self, IdentifyError>,
        second: Option<Self>,
        reason: String,
    ) -> Result<Self, IdentifyError> {
        let first_ss = first
            .as_ref()
            .map_or(f64::INFINITY, Identification::sum_of_squares);
        match second {
            Some(mut second) if second.sum_of_squares() < first_ss => {
                second.restart = Some(Restart {
                    reason,
                    first_sum_of_squares: first_ss,
                    kept_restart: true,
                });
                Ok(second)
            }
            _ => first.map(|mut result| {
                result.restart = Some(Restart {
                    reason,
                    first_sum_of_squares: first_ss,
                    kept_restart: false,
                });
                result
            }),
        }
    }
}

/// The outcome of [`crate::identify_positions`]: the geometry, and the tracker frame.
#[derive(Debug, Clone)]
pub struct PositionIdentification {
    /// The geometry part, with distance statistics over `pairs` for comparison with the
    /// distance method.
    pub identification: Identification,
    /// The identified transform from the robot frame R0 to the tracker frame.
    pub frame: RigidTransform,
    /// |R p_i + O - m_i| statistics with the nominal geometry and its best frame.
    pub positions_before: ResidualStats,
    /// The same at the solution.
    pub positions_after: ResidualStats,
}

/// The outcome of the inverse formulation on its own ([`crate::identify_inverse`]).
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
    /// Rows used, in order; `poses[j]` belongs to `used_rows[j]`.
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
    /// Thetas moved by the global scan after convergence (each move resumes the solve).
    pub reseated_thetas: usize,
}

impl InverseIdentification {
    /// The FKM of every row under the identified geometry, each started from its registered
    /// tracker point and theta (so it lands in the assembly mode the measurement saw); rows
    /// left out start cold. Fails on the first row that cannot be assembled, naming it.
    pub fn assemble(&self, campaign: &crate::Campaign) -> Result<Vec<Pose>, IdentifyError> {
        assemble_each(
            &self.geometry,
            &self.used_rows,
            &self.poses,
            campaign.joints(),
        )
        .into_iter()
        .enumerate()
        .map(|(k, pose)| {
            pose.map_err(|source| IdentifyError::Model {
                index: k,
                id: campaign.id(k),
                source,
            })
        })
        .collect()
    }

    /// [`Self::assemble`] row by row: the pose of each row, or why the identified geometry
    /// cannot assemble it.
    pub fn assemble_each(&self, campaign: &crate::Campaign) -> Vec<Result<Pose, ModelError>> {
        assemble_each(
            &self.geometry,
            &self.used_rows,
            &self.poses,
            campaign.joints(),
        )
    }
}

/// Rows per task of the warm FKM in [`assemble_each`]: a campaign of a hundred points is
/// split between two cores, and a task's lane kernel outweighs its scheduling.
const WARM_FKM_CHUNK: usize = 64;

/// The FKM of every row under `geometry`, the rows `used_rows[j]` started from `poses[j]`,
/// the others cold.
pub(crate) fn assemble_each(
    geometry: &Geometry,
    used_rows: &[usize],
    poses: &[Pose],
    joints: &[Joints],
) -> Vec<Result<Pose, ModelError>> {
    let model = geometry.kinematics();
    let mut guesses: Vec<Option<Pose>> = vec![None; joints.len()];
    for (j, &k) in used_rows.iter().enumerate() {
        if let Some(slot) = guesses.get_mut(k) {
            *slot = Some(poses[j]);
        }
    }
    // Every row with its guess (the usual case): the lane kernels of the warm FKM, which give
    // `fkm`'s result on each, a chunk of rows per task. When a row has no guess or some chunk
    // fails, every row takes the scalar path below, which says why each one fails.
    if let Some(warm) = guesses.iter().copied().collect::<Option<Vec<Pose>>>() {
        let mut found = vec![NAN_POSE; joints.len()];
        let assembled = found
            .par_chunks_mut(WARM_FKM_CHUNK)
            .zip(joints.par_chunks(WARM_FKM_CHUNK))
            .zip(warm.par_chunks(WARM_FKM_CHUNK))
            .try_for_each(|((out, q), guess)| model.fkm_batch(q, guess, out));
        if assembled.is_ok() {
            return found.into_iter().map(Ok).collect();
        }
    }
    joints
        .par_iter()
        .zip(guesses)
        .with_min_len(16)
        .map(|(q, guess)| guess.map_or_else(|| model.fkm_cold(q), |guess| model.fkm(q, &guess)))
        .collect()
}

/// The outcome of [`crate::identify_ikm`]: the inverse formulation, and its geometry judged on
/// the campaign's distances like the other formulations.
#[derive(Debug, Clone)]
pub struct IkmIdentification {
    /// The geometry with distance statistics over `pairs` (before: nominal, after: the
    /// identified geometry, both by FKM of the measured joints). Rows the identified geometry
    /// cannot assemble are in its `excluded`, without their pairs; a pair with a row the
    /// nominal cannot assemble has a NaN distance before. Its identifiability, uncertainty and
    /// report are those of the inverse formulation: the selected parameters then the 6 frame
    /// parameters.
    pub identification: Identification,
    /// The inverse formulation itself: frame, thetas, joint residuals, excluded rows.
    pub inverse: InverseIdentification,
}

/// The outcome of [`crate::identify`], whatever the formulation: the identification, and
/// what the formulation found besides.
#[derive(Debug, Clone)]
pub struct Identified {
    /// The geometry, the distances before and after, the analysis and the report.
    pub identification: Identification,
    /// With [`crate::Formulation::Positions`]: the tracker frame and the position residuals.
    pub positions: Option<PositionDetails>,
    /// With [`crate::Formulation::Ikm`]: the inverse formulation itself.
    pub inverse: Option<InverseIdentification>,
}

/// What the position formulation finds besides the geometry.
#[derive(Debug, Clone)]
pub struct PositionDetails {
    /// The identified transform from the robot frame R0 to the tracker frame.
    pub frame: RigidTransform,
    /// |R p_i + O - m_i| statistics with the nominal geometry and its best frame.
    pub positions_before: ResidualStats,
    /// The same at the solution.
    pub positions_after: ResidualStats,
}
