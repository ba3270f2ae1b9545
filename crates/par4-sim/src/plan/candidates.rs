//! Candidate poses of a plan: reachable and well conditioned for the nominal, and for every
//! geometry of a sample of extreme robots of the prior of geometry errors, driven by the
//! nominal's joints.

use par4_model::{Geometry, Joints, PARAMETER_COUNT, ParameterKind, Pose, parameter_kind};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::{PlanConfig, PlanPrior};
use crate::SimError;
use crate::sampling::{Rejection, returns_to, true_pose, usable_joints};

/// Candidates drawn at once and checked in parallel (kept in drawn order).
const BATCH: usize = 1024;

/// A pose the plan may choose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// The pose (base frame).
    pub pose: Pose,
    /// Its joint command under the nominal.
    pub joints: Joints,
    /// dx/dK at the nominal: rows X, Y, Z, theta over the 29 parameters.
    pub sensitivity: [[f64; PARAMETER_COUNT]; 4],
}

/// The candidates of a plan and how many poses were drawn to find them.
#[derive(Debug, Clone)]
pub struct Candidates {
    /// In drawn order.
    pub candidates: Vec<Candidate>,
    /// Poses drawn.
    pub attempts: usize,
}

/// Geometries at vertices of the prior's box around `nominal` (every selected parameter at
/// plus or minus its full half-width, the signs drawn at random): the extreme robots, which
/// move a pose furthest, so that a pose usable for all of them is usable for the robots
/// inside the box with few exceptions.
pub(crate) fn prior_geometries(
    nominal: &Geometry,
    selection: &par4_identify::ParameterSelection,
    prior: &PlanPrior,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Geometry>, SimError> {
    (0..prior.samples)
        .map(|_| {
            let mut k = nominal.to_vector();
            for &i in selection.indices() {
                k[i] += half_width(prior, i) * (2.0 * rng.random::<f64>() - 1.0);
            }
            Ok(Geometry::from_vector(&k)?)
        })
        .collect()
}

/// The prior's half-width of parameter i, in model units.
fn half_width(prior: &PlanPrior, i: usize) -> f64 {
    if i == PARAMETER_COUNT - 1 {
        prior.h_mm
    } else {
        match parameter_kind(i) {
            ParameterKind::Length => prior.length_mm,
            ParameterKind::Angle => prior.angle_deg.to_radians(),
        }
    }
}

/// One geometry with uniform errors within the prior on the selected parameters.
pub(crate) fn draw_from_prior(
    nominal: &Geometry,
    selection: &par4_identify::ParameterSelection,
    prior: &PlanPrior,
    rng: &mut ChaCha8Rng,
) -> Result<Geometry, SimError> {
    let mut k = nominal.to_vector();
    for &i in selection.indices() {
        k[i] += half_width(prior, i) * (2.0 * rng.random::<f64>() - 1.0);
    }
    Ok(Geometry::from_vector(&k)?)
}

/// The candidate at `pose`, or why it is refused.
fn accept(
    nominal: &par4_model::Kinematics,
    prior: &[par4_model::Kinematics],
    config: &PlanConfig,
    pose: &Pose,
) -> Result<Candidate, Rejection> {
    let limits = &config.limits;
    let joints = usable_joints(nominal, "nominal", pose, limits)?;
    returns_to(nominal, "nominal", &joints, pose)?;
    for model in prior {
        true_pose(model, &joints, limits)?;
    }
    let mut sensitivity = [[0.0; PARAMETER_COUNT]; 4];
    nominal
        .pose_sensitivity_into(pose, &joints, &mut sensitivity)
        .map_err(|e| Rejection::Fkm("nominal", e))?;
    Ok(Candidate {
        pose: *pose,
        joints,
        sensitivity,
    })
}

/// `config.candidates` candidates drawn uniformly in `config.bounds`, robust to the prior.
pub fn generate_candidates(config: &PlanConfig) -> Result<Candidates, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(crate::run_seed(config.seed, 0));
    let prior: Vec<par4_model::Kinematics> =
        prior_geometries(&config.nominal, &config.selection, &config.prior, &mut rng)?
            .iter()
            .map(Geometry::kinematics)
            .collect();
    let nominal = config.nominal.kinematics();
    let b = &config.bounds;
    let uniform = |rng: &mut ChaCha8Rng, r: [f64; 2]| r[0] + (r[1] - r[0]) * rng.random::<f64>();
    let wanted = config.candidates;
    let max_attempts = config
        .max_attempts_per_candidate
        .saturating_mul(wanted.max(1));
    let mut candidates = Vec::with_capacity(wanted);
    let mut attempts = 0;
    let mut last_rejection: Option<Rejection> = None;
    while candidates.len() < wanted {
        if attempts >= max_attempts {
            return Err(SimError::PoseSampling {
                wanted,
                found: candidates.len(),
                attempts,
                last_rejection: last_rejection.map_or_else(|| "none".to_owned(), |r| r.to_string()),
            });
        }
        let batch: Vec<Pose> = (0..BATCH.min(max_attempts - attempts))
            .map(|_| {
                Pose::new(
                    uniform(&mut rng, b.x_mm),
                    uniform(&mut rng, b.y_mm),
                    uniform(&mut rng, b.z_mm),
                    uniform(&mut rng, b.theta_deg).to_radians(),
                )
            })
            .collect();
        let results: Vec<Result<Candidate, Rejection>> = batch
            .par_iter()
            .map(|pose| accept(&nominal, &prior, config, pose))
            .collect();
        for result in results {
            if candidates.len() == wanted {
                break;
            }
            attempts += 1;
            match result {
                Ok(c) => candidates.push(c),
                Err(r) => last_rejection = Some(r),
            }
        }
    }
    Ok(Candidates {
        candidates,
        attempts,
    })
}

/// The rows of the existing campaign as candidates: their poses by the nominal's cold FKM.
pub(crate) fn existing_rows(config: &PlanConfig) -> Result<Vec<Candidate>, SimError> {
    let model = config.nominal.kinematics();
    config
        .existing
        .iter()
        .enumerate()
        .map(|(row, q)| {
            let existing = |reason: String| SimError::ExistingRow {
                row: row + 1,
                reason,
            };
            let pose = model.fkm_cold(q).map_err(|e| existing(e.to_string()))?;
            let mut sensitivity = [[0.0; PARAMETER_COUNT]; 4];
            model
                .pose_sensitivity_into(&pose, q, &mut sensitivity)
                .map_err(|e| existing(e.to_string()))?;
            Ok(Candidate {
                pose,
                joints: *q,
                sensitivity,
            })
        })
        .collect()
}
