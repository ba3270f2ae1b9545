//! Where the poses of a simulated campaign come from: the study's sampler, or a design made on
//! the nominal alone (random, near the boundary, or planned) and then executed on the true
//! robot, which may not reach all of it.
//!
//! The sampler of [`crate::PoseSampling`] keeps only poses the true robot reaches inside the
//! margins, which a real campaign cannot know in advance. A design is made before measuring,
//! from the nominal: the joints it commands go to the true robot as they are, and a pose the
//! true robot cannot reach inside the limits is lost, with its pairs. The planner's check
//! ([`crate::plan::verify_designs`]) and the studies count lost poses with the same code.

use par4_identify::ParameterSelection;
use par4_model::{Geometry, Joints, Kinematics, Pose, WorkspaceLimits};
use rand_chacha::ChaCha8Rng;

use crate::plan::{Criterion, PlanConfig, PlanPrior};
use crate::sampling::{SampledPose, sample_poses, true_pose};
use crate::{PoseSampling, PoseSelection, Scenario, SimError};

/// How the commanded poses of each run of a study are chosen.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum PoseDesign {
    /// The sampler of `plan.sampling`, drawn anew in every run: poses usable by the nominal
    /// and reached by the true robot inside the margins, so no pose is lost.
    #[default]
    Sampled,
    /// Reachable poses of the nominal, uniform in the box, drawn anew in every run and driven
    /// on the true robot as they are (poses it cannot reach are lost).
    Random,
    /// The paper's "near the boundary of the workspace" (the band of
    /// [`PoseSelection::Boundary`]) on the nominal, drawn anew in every run and driven on the
    /// true robot as they are.
    Boundary {
        /// The band, in (0, 1].
        outer_fraction: f64,
    },
    /// One plan made on the nominal before the runs ([`crate::plan::plan`]); every run measures
    /// the same planned joints, with consecutive pairs the plan's pairs.
    Plan(PlannerSettings),
}

impl PoseDesign {
    /// Its name in job files and reports.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Sampled => "sampled",
            Self::Random => "random",
            Self::Boundary { .. } => "boundary",
            Self::Plan(_) => "plan",
        }
    }
}

/// The planner's own settings for a study with [`PoseDesign::Plan`]; the nominal, the number
/// of points, the pairs, the parameters, the limits, the box and the tracker noise are the
/// study's.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerSettings {
    /// What the selection optimises.
    pub criterion: Criterion,
    /// Candidate poses to choose from.
    pub candidates: usize,
    /// Seed of the candidates and of the prior's geometries.
    pub seed: u64,
    /// Geometry errors the plan must be robust to.
    pub prior: PlanPrior,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        let d = PlanConfig::default();
        Self {
            criterion: d.criterion,
            candidates: d.candidates,
            seed: d.seed,
            prior: d.prior,
        }
    }
}

impl PlannerSettings {
    /// The planner configuration for the campaigns of `scenario`, identifying `selection`.
    pub fn plan_config(&self, scenario: &Scenario, selection: &ParameterSelection) -> PlanConfig {
        PlanConfig {
            nominal: scenario.nominal,
            points: scenario.plan.points,
            pairs: scenario.plan.pairs,
            criterion: self.criterion,
            selection: selection.clone(),
            limits: scenario.plan.sampling.limits,
            bounds: scenario.plan.sampling.bounds,
            candidates: self.candidates,
            tracker_sigma_mm: scenario.noise.tracker_sigma_mm,
            prior: self.prior,
            seed: self.seed,
            ..PlanConfig::default()
        }
    }
}

/// A pose of a design: commanded on the nominal, with the joints that command it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignPose {
    /// The pose the nominal reaches with `joints`.
    pub commanded: Pose,
    /// The joint commands.
    pub joints: Joints,
}

/// The plan of a study made once before its runs: its poses and how it compares.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PlannedDesign {
    /// The criterion.
    pub criterion: &'static str,
    /// Candidates the plan chose from.
    pub candidates: usize,
    /// The criterion's value.
    pub criterion_value: f64,
    /// (det Cov_random / det Cov_plan)^(1/n) ([`crate::plan::Plan::efficiency_vs_random`]).
    pub efficiency_vs_random: f64,
    /// The planned rows, in the order to measure them.
    #[serde(skip)]
    pub rows: Vec<DesignPose>,
}

/// Plans the design of a study with [`PoseDesign::Plan`] (None for the other designs).
pub fn plan_design(
    scenario: &Scenario,
    selection: &ParameterSelection,
) -> Result<Option<PlannedDesign>, SimError> {
    let PoseDesign::Plan(settings) = &scenario.design else {
        return Ok(None);
    };
    let config = settings.plan_config(scenario, selection);
    let planned = crate::plan::plan(&config)?;
    Ok(Some(PlannedDesign {
        criterion: config.criterion.name(),
        candidates: planned.candidate_count,
        criterion_value: planned.criterion_value,
        efficiency_vs_random: planned.efficiency_vs_random,
        rows: planned
            .poses
            .iter()
            .zip(&planned.joints)
            .map(|(&commanded, &joints)| DesignPose { commanded, joints })
            .collect(),
    }))
}

/// `count` poses usable by `nominal` that pass `selection`, drawn from `rng`, as a campaign
/// prepared on the nominal alone draws them (random or near the boundary).
pub fn nominal_design(
    nominal: &Kinematics,
    sampling: &PoseSampling,
    selection: &PoseSelection,
    count: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<DesignPose>, SimError> {
    Ok(
        sample_poses(nominal, nominal, sampling, selection, count, rng)?
            .into_iter()
            .map(|p| DesignPose {
                commanded: p.commanded,
                joints: p.joints,
            })
            .collect(),
    )
}

/// A design driven on the true robot: the rows it reached and where, and the rows it lost.
#[derive(Debug, Clone, PartialEq)]
pub struct Executed {
    /// The reached rows, in design order: commanded, joints and the real pose.
    pub reached: Vec<SampledPose>,
    /// The design rows lost (0-based, ascending): the true robot's cold FKM failed, left the
    /// limits or margins, or closed a chain on the other branch.
    pub lost: Vec<usize>,
    /// `index[k]`: the position in `reached` of design row k, None when it was lost.
    pub index: Vec<Option<usize>>,
}

impl Executed {
    /// The pairs of design rows (`pairs`, design indices) whose two rows were reached,
    /// renumbered into `reached`.
    pub fn surviving_pairs(&self, pairs: &[(usize, usize)]) -> Vec<(usize, usize)> {
        surviving_pairs(pairs, &self.index)
    }
}

/// The pairs of `pairs` whose two rows have an entry in `index` (the position of each row
/// among the rows kept), renumbered: a lost row loses its pairs and shifts no other pair.
pub fn surviving_pairs(pairs: &[(usize, usize)], index: &[Option<usize>]) -> Vec<(usize, usize)> {
    pairs
        .iter()
        .filter_map(|&(a, b)| Some((index[a]?, index[b]?)))
        .collect()
}

/// Where `truth` goes with each of `joints`, inside `limits` (None: the row is lost).
pub fn reached_poses(
    truth: &Kinematics,
    joints: &[Joints],
    limits: &WorkspaceLimits,
) -> Vec<Option<Pose>> {
    joints
        .iter()
        .map(|q| true_pose(truth, q, limits).ok())
        .collect()
}

/// Drives `rows` on `truth`: where it goes with each row's joints, inside `limits`.
pub fn execute_design(
    truth: &Kinematics,
    rows: &[DesignPose],
    limits: &WorkspaceLimits,
) -> Executed {
    let joints: Vec<Joints> = rows.iter().map(|r| r.joints).collect();
    let mut reached = Vec::with_capacity(rows.len());
    let mut lost = Vec::new();
    let mut index = Vec::with_capacity(rows.len());
    for (k, (row, real)) in rows
        .iter()
        .zip(reached_poses(truth, &joints, limits))
        .enumerate()
    {
        match real {
            Some(real) => {
                index.push(Some(reached.len()));
                reached.push(SampledPose {
                    commanded: row.commanded,
                    joints: row.joints,
                    real,
                });
            }
            None => {
                index.push(None);
                lost.push(k);
            }
        }
    }
    Executed {
        reached,
        lost,
        index,
    }
}

/// The rows of run `seed`'s design: drawn anew from the nominal for [`PoseDesign::Random`] and
/// [`PoseDesign::Boundary`], the plan's for [`PoseDesign::Plan`] (`planned`, made once by
/// [`plan_design`]); None for [`PoseDesign::Sampled`].
pub(crate) fn design_rows(
    scenario: &Scenario,
    planned: Option<&PlannedDesign>,
    rng: &mut ChaCha8Rng,
) -> Result<Option<Vec<DesignPose>>, SimError> {
    let selection = match &scenario.design {
        PoseDesign::Sampled => return Ok(None),
        PoseDesign::Random => PoseSelection::Uniform,
        PoseDesign::Boundary { outer_fraction } => PoseSelection::Boundary {
            outer_fraction: *outer_fraction,
        },
        PoseDesign::Plan(_) => {
            return match planned {
                Some(p) => Ok(Some(p.rows.clone())),
                None => Err(SimError::InvalidSetting {
                    name: "design",
                    value: 0.0,
                    expected: "a plan made before the runs (plan_design) for design \"plan\"",
                }),
            };
        }
    };
    let nominal = scenario.nominal.kinematics();
    nominal_design(
        &nominal,
        &scenario.plan.sampling,
        &selection,
        scenario.plan.points,
        rng,
    )
    .map(Some)
}

/// The joints of [`nominal_design`] for `nominal`.
pub fn nominal_design_joints(
    nominal: &Geometry,
    sampling: &PoseSampling,
    selection: &PoseSelection,
    count: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Joints>, SimError> {
    Ok(
        nominal_design(&nominal.kinematics(), sampling, selection, count, rng)?
            .iter()
            .map(|p| p.joints)
            .collect(),
    )
}
