//! The Monte Carlo check of a plan: true robots drawn from the prior, driven by the plan's
//! joints, measured by a tracker in a random frame with noise, identified from the nominal;
//! the errors they achieve beside the predicted standard deviations. A pose a true robot
//! cannot reach inside the margins is lost, and with consecutive pairs its pair with it.

use par4_identify::{Campaign, IdentifyOptions, identify};
use par4_model::{Joints, ParameterKind, parameter_kind};
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use super::PlanConfig;
use super::candidates::draw_from_prior;
use crate::{SimError, Stream, TrackerPlacement, random_tracker_frame, run_seed, stream_rng};

/// What the simulated true robots achieved with a design.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanVerification {
    /// Runs simulated.
    pub runs: usize,
    /// Runs whose identification failed or did not converge (their errors are not counted).
    pub failed: usize,
    /// Poses lost over all runs (a true robot could not reach them inside the margins).
    pub lost_poses: usize,
    /// Distances lost with them.
    pub lost_pairs: usize,
    /// Per parameter, the root mean square of (identified - true) over the runs (mm, rad).
    pub achieved_std: Vec<f64>,
    /// Per run, the worst length error (mm) and the worst angle error (deg).
    pub worst_errors: Vec<(f64, f64)>,
}

impl PlanVerification {
    /// Median over the runs of the worst length error (mm) and of the worst angle error (deg).
    pub fn median_worst(&self) -> (f64, f64) {
        let mm: Vec<f64> = self.worst_errors.iter().map(|e| e.0).collect();
        let deg: Vec<f64> = self.worst_errors.iter().map(|e| e.1).collect();
        (crate::percentile(&mm, 0.5), crate::percentile(&deg, 0.5))
    }

    /// The 95th percentile over the runs of the worst length and angle errors.
    pub fn p95_worst(&self) -> (f64, f64) {
        let mm: Vec<f64> = self.worst_errors.iter().map(|e| e.0).collect();
        let deg: Vec<f64> = self.worst_errors.iter().map(|e| e.1).collect();
        (crate::percentile(&mm, 0.95), crate::percentile(&deg, 0.95))
    }
}

/// One run's outcome: the errors of the selected parameters, or None on a failure, and the
/// poses and pairs lost.
type RunOutcome = (Option<Vec<f64>>, usize, usize);

/// Simulates `runs` true robots measured at `joints` (the rows of `config.existing` first),
/// paired by `config.pairs`, with seeds from `seed`.
pub fn verify_design(
    config: &PlanConfig,
    joints: &[Joints],
    runs: usize,
    seed: u64,
) -> Result<PlanVerification, SimError> {
    verify_designs(config, &|_| Ok(joints.to_vec()), runs, seed)
}

/// [`verify_design`] with a design of its own for every run: `design(run)` gives the joints
/// run `run` measures (for example random poses drawn anew for each simulated robot).
pub fn verify_designs(
    config: &PlanConfig,
    design: &(dyn Fn(usize) -> Result<Vec<Joints>, SimError> + Sync),
    runs: usize,
    seed: u64,
) -> Result<PlanVerification, SimError> {
    let outcomes: Vec<Result<RunOutcome, SimError>> = (0..runs)
        .into_par_iter()
        .map(|run| {
            let rows: Vec<Joints> = config
                .existing
                .iter()
                .copied()
                .chain(design(run)?)
                .collect();
            simulate_run(config, &rows, run_seed(seed, run))
        })
        .collect();
    let n = config.selection.len();
    let mut sums = vec![0.0; n];
    let (mut failed, mut lost_poses, mut lost_pairs, mut counted) = (0, 0, 0, 0);
    let mut worst_errors = Vec::new();
    for outcome in outcomes {
        let (errors, lost, pairs) = outcome?;
        lost_poses += lost;
        lost_pairs += pairs;
        let Some(errors) = errors else {
            failed += 1;
            continue;
        };
        counted += 1;
        let (mut mm, mut deg) = (0.0_f64, 0.0_f64);
        for (j, (&i, e)) in config.selection.indices().iter().zip(&errors).enumerate() {
            sums[j] += e * e;
            match parameter_kind(i) {
                ParameterKind::Length => mm = mm.max(e.abs()),
                ParameterKind::Angle => deg = deg.max(e.abs().to_degrees()),
            }
        }
        worst_errors.push((mm, deg));
    }
    let achieved_std = sums
        .iter()
        .map(|s| (s / counted.max(1) as f64).sqrt())
        .collect();
    Ok(PlanVerification {
        runs,
        failed,
        lost_poses,
        lost_pairs,
        achieved_std,
        worst_errors,
    })
}

/// [`verify_design`] of a plan's joints.
pub fn verify_plan(
    config: &PlanConfig,
    plan: &super::Plan,
    runs: usize,
    seed: u64,
) -> Result<PlanVerification, SimError> {
    verify_design(config, &plan.joints, runs, seed)
}

fn simulate_run(config: &PlanConfig, rows: &[Joints], seed: u64) -> Result<RunOutcome, SimError> {
    let mut truth_rng = stream_rng(seed, Stream::TrueGeometry);
    let truth = draw_from_prior(
        &config.nominal,
        &config.selection,
        &config.prior,
        &mut truth_rng,
    )?;
    let frame = random_tracker_frame(
        &TrackerPlacement::default(),
        &mut stream_rng(seed, Stream::TrackerFrame),
    );
    let mut noise = stream_rng(seed, Stream::CalibrationNoise);
    let model = truth.kinematics();
    let reached = crate::design::reached_poses(&model, rows, &config.limits);
    let mut kept = Vec::with_capacity(rows.len());
    let mut index = vec![None; rows.len()];
    let mut points = Vec::with_capacity(rows.len());
    for (k, (q, real)) in rows.iter().zip(&reached).enumerate() {
        let Some(real) = real else {
            continue;
        };
        let seen = frame.apply(real.position());
        let point: [f64; 3] = std::array::from_fn(|c| {
            let e: f64 = StandardNormal.sample(&mut noise);
            seen[c] + config.tracker_sigma_mm * e
        });
        index[k] = Some(kept.len());
        kept.push(*q);
        points.push(point);
    }
    let lost = rows.len() - kept.len();
    let all_pairs = super::pairs_of(config.pairs, rows.len());
    let pairs = crate::design::surviving_pairs(&all_pairs, &index);
    let lost_pairs = all_pairs.len() - pairs.len();
    if pairs.len() < config.selection.len() {
        return Ok((None, lost, lost_pairs));
    }
    let Ok(campaign) = Campaign::new(kept, points) else {
        return Ok((None, lost, lost_pairs));
    };
    let options = IdentifyOptions {
        selection: config.selection.clone(),
        ..IdentifyOptions::default()
    };
    let errors = identify(&config.nominal, &campaign, &pairs, &options)
        .ok()
        .filter(|found| found.identification.report.termination.converged())
        .map(|found| {
            let (a, b) = (found.identification.geometry.to_vector(), truth.to_vector());
            config
                .selection
                .indices()
                .iter()
                .map(|&i| a[i] - b[i])
                .collect()
        });
    Ok((errors, lost, lost_pairs))
}
