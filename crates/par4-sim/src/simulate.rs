//! One simulated calibration campaign, its identification, and the Monte Carlo over runs
//! (paper section IV-D: Table I, Fig. 7).

use std::sync::atomic::{AtomicUsize, Ordering};

use par4_identify::{Identification, RigidTransform};
use par4_model::{Geometry, Joints, ParameterKind, parameter_kind};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::design::{design_rows, execute_design};
use crate::measure::{
    Stream, Tracker, add_gross_errors, random_tracker_frame, run_seed, stream_rng,
};
use crate::sampling::{SampledPose, sample_poses};
use crate::stats::{ErrorQuantiles, MaxRms, PERCENTILE_DEFINITION, Quantiles, distance};
use crate::{
    AccuracyCheck, PairMode, PlannedDesign, Scenario, SimError, SimulationConfig, TrueGeometry,
};

/// A progress callback: `(runs done, runs in total)`, called from worker threads.
pub type Progress<'a> = Option<&'a (dyn Fn(usize, usize) + Sync)>;

/// The geometry of the simulated robot for a run.
pub fn draw_true_geometry(
    nominal: &Geometry,
    source: &TrueGeometry,
    rng: &mut ChaCha8Rng,
) -> Result<Geometry, SimError> {
    match source {
        TrueGeometry::Fixed(g) => Ok(*g),
        TrueGeometry::Random(errors) => {
            let mut k = nominal.to_vector();
            for &i in errors.parameters.indices() {
                let size = match (parameter_kind(i), errors.h_mm) {
                    (_, Some(h)) if i == par4_model::PARAMETER_COUNT - 1 => h,
                    (ParameterKind::Length, _) => errors.length_mm,
                    (ParameterKind::Angle, _) => errors.angle_deg.to_radians(),
                };
                k[i] += size * (2.0 * rng.random::<f64>() - 1.0);
            }
            let mut geometry = Geometry::from_vector(&k)?;
            // Drawn after K, and only when asked for, so that a study without tilts draws
            // the same robots as before the tilts existed.
            if errors.tilt_deg > 0.0 {
                for chain in 0..2 {
                    let tilt = errors.tilt_deg.to_radians() * (2.0 * rng.random::<f64>() - 1.0);
                    geometry.chains[chain].tilt = tilt;
                    geometry.chains[chain + 2].tilt = tilt;
                }
                geometry.validate()?;
            }
            Ok(geometry)
        }
    }
}

/// One simulated calibration campaign.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// The geometry of the simulated robot.
    pub true_geometry: Geometry,
    /// Base frame to tracker frame.
    pub tracker_frame: RigidTransform,
    /// Commanded poses, joint readings (nominal IKM) and real poses (true FKM).
    pub poses: Vec<SampledPose>,
    /// The joint readings, as identification takes them.
    pub joints: Vec<Joints>,
    /// B'0 as the tracker reports it, in its own frame.
    pub measured: Vec<[f64; 3]>,
    /// The rows that carry a gross error ([`crate::NoiseModel::outlier_fraction`]),
    /// ascending.
    pub bad_shots: Vec<usize>,
    /// The pairs of measurements whose distances are compared.
    pub pairs: Vec<(usize, usize)>,
    /// Rows of the design (0-based, design order) the true robot could not reach inside the
    /// limits: not measured ([`crate::PoseDesign`]; always empty for the sampler).
    pub lost_rows: Vec<usize>,
    /// The design's pairs lost with them.
    pub lost_pairs: usize,
}

/// Simulates the measurements of `scenario` on a robot of geometry `truth`, with the random
/// streams of `run_seed`. A scenario with [`crate::PoseDesign::Plan`] needs its plan:
/// [`simulate_design_campaign`].
pub fn simulate_campaign(
    scenario: &Scenario,
    truth: &Geometry,
    run_seed: u64,
) -> Result<Campaign, SimError> {
    simulate_design_campaign(scenario, truth, run_seed, None)
}

/// [`simulate_campaign`] with the plan of a [`crate::PoseDesign::Plan`] scenario, made once by
/// [`crate::plan_design`] (ignored for the other designs).
pub fn simulate_design_campaign(
    scenario: &Scenario,
    truth: &Geometry,
    run_seed: u64,
    planned: Option<&PlannedDesign>,
) -> Result<Campaign, SimError> {
    // Public entry point: an unchecked plan could leave a row silently unpaired.
    scenario.validate(0)?;
    let nominal_model = scenario.nominal.kinematics();
    let true_model = truth.kinematics();
    let plan = &scenario.plan;
    let mut pose_rng = stream_rng(run_seed, Stream::CalibrationPoses);
    let (poses, lost_rows, pairs, lost_pairs) = match design_rows(scenario, planned, &mut pose_rng)?
    {
        None => (
            sample_poses(
                &nominal_model,
                &true_model,
                &plan.sampling,
                &plan.sampling.selection,
                plan.points,
                &mut pose_rng,
            )?,
            Vec::new(),
            pair_list(plan.pairs, plan.points),
            0,
        ),
        Some(rows) => {
            // The design was made on the nominal; the true robot may not reach all of it.
            let executed = execute_design(&true_model, &rows, &plan.sampling.limits);
            let designed = pair_list(plan.pairs, rows.len());
            let pairs = executed.surviving_pairs(&designed);
            let lost_pairs = designed.len() - pairs.len();
            (executed.reached, executed.lost, pairs, lost_pairs)
        }
    };
    let tracker_frame = random_tracker_frame(
        &scenario.tracker,
        &mut stream_rng(run_seed, Stream::TrackerFrame),
    );
    let tracker = Tracker {
        frame: &tracker_frame,
        noise: scenario.noise,
    };
    let mut repeatability = stream_rng(run_seed, Stream::CalibrationRepeatability);
    let mut noise = stream_rng(run_seed, Stream::CalibrationNoise);
    let mut measured: Vec<[f64; 3]> = poses
        .iter()
        .map(|p| tracker.measure(p.real.position(), &mut repeatability, &mut noise))
        .collect();
    let bad_shots = add_gross_errors(
        &mut measured,
        scenario.noise.outlier_fraction,
        scenario.noise.outlier_mm,
        &mut stream_rng(run_seed, Stream::GrossErrors),
    );
    Ok(Campaign {
        true_geometry: *truth,
        tracker_frame,
        joints: poses.iter().map(|p| p.joints).collect(),
        poses,
        measured,
        bad_shots,
        pairs,
        lost_rows,
        lost_pairs,
    })
}

/// The error of one identified parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParameterError {
    /// Its name, such as `arm2`.
    pub name: &'static str,
    /// `mm` or `deg`.
    pub unit: &'static str,
    /// True value minus nominal.
    pub true_error: f64,
    /// Identified value minus nominal.
    pub identified_error: f64,
    /// Identified minus true.
    pub error: f64,
}

/// The errors of every identified parameter (file units).
pub fn parameter_errors(identification: &Identification, truth: &Geometry) -> Vec<ParameterError> {
    let nominal = identification.nominal.to_extended_vector();
    let identified = identification.geometry.to_extended_vector();
    let truth = truth.to_extended_vector();
    let selection = &identification.selection;
    selection
        .indices()
        .iter()
        .zip(selection.names())
        .map(|(&i, name)| {
            let kind = parameter_kind(i);
            let unit = kind.to_file_units(1.0);
            ParameterError {
                name,
                unit: kind.file_unit(),
                true_error: (truth[i] - nominal[i]) * unit,
                identified_error: (identified[i] - nominal[i]) * unit,
                error: (identified[i] - truth[i]) * unit,
            }
        })
        .collect()
}

/// The largest |error| over the length parameters (mm) and over the angle parameters (deg);
/// 0 for a kind with no identified parameter.
pub fn max_parameter_errors(errors: &[ParameterError]) -> (f64, f64) {
    let worst = |unit: &str| {
        errors
            .iter()
            .filter(|e| e.unit == unit)
            .fold(0.0_f64, |m, e| m.max(e.error.abs()))
    };
    (
        worst(ParameterKind::Length.file_unit()),
        worst(ParameterKind::Angle.file_unit()),
    )
}

/// Distance errors on fresh, noise-free poses: the identified and the nominal model against
/// the true robot.
#[derive(Debug, Clone, PartialEq)]
pub struct AccuracyResult {
    /// D(nominal model) - D(true) per pair (mm).
    pub before_mm: Vec<f64>,
    /// D(identified model) - D(true) per pair (mm), over the pairs whose two poses the
    /// identified model could compute.
    pub after_mm: Vec<f64>,
    /// Poses where the FKM of the identified geometry failed or left the assembly mode of the
    /// true robot: their pairs are missing from `after_mm`. Nonzero only for a wrong
    /// identification.
    pub unpredicted_poses: Vec<usize>,
}

/// The accuracy check: fresh poses commanded with the nominal IKM, as in a campaign, and the
/// distances between them as the true robot, the nominal model and the identified model see
/// them from the same joint readings.
///
/// The identified model's pose is its FKM warm from the true robot's pose, in the same assembly
/// mode (same sign of det(df/dx)): that is how the identification itself follows each point,
/// and it does not depend on the continuation path of the cold FKM.
pub fn accuracy_check(
    scenario: &Scenario,
    check: &AccuracyCheck,
    truth: &Geometry,
    identified: &Geometry,
    run_seed: u64,
) -> Result<AccuracyResult, SimError> {
    check.validate()?;
    let true_model = truth.kinematics();
    let poses = sample_poses(
        &scenario.nominal.kinematics(),
        &true_model,
        &scenario.plan.sampling,
        &check.selection,
        check.points,
        &mut stream_rng(run_seed, Stream::AccuracyPoses),
    )?;
    let model = identified.kinematics();
    let mode = |m: &par4_model::Kinematics, pose: &par4_model::Pose, q: &Joints| {
        m.closure_jacobian_pose(pose, q).determinant().signum()
    };
    let seen: Vec<Option<[f64; 3]>> = poses
        .iter()
        .map(|p| {
            let pose = model.fkm(&p.joints, &p.real).ok()?;
            (mode(&model, &pose, &p.joints) == mode(&true_model, &p.real, &p.joints))
                .then_some(pose.position())
        })
        .collect();
    let unpredicted_poses = seen
        .iter()
        .enumerate()
        .filter(|(_, s)| s.is_none())
        .map(|(i, _)| i)
        .collect();
    let pairs = pair_list(check.pairs, poses.len());
    let mut before_mm = Vec::with_capacity(pairs.len());
    let mut after_mm = Vec::with_capacity(pairs.len());
    for (a, b) in pairs {
        let truth = distance(poses[a].real.position(), poses[b].real.position());
        before_mm
            .push(distance(poses[a].commanded.position(), poses[b].commanded.position()) - truth);
        if let (Some(sa), Some(sb)) = (seen[a], seen[b]) {
            after_mm.push(distance(sa, sb) - truth);
        }
    }
    Ok(AccuracyResult {
        before_mm,
        after_mm,
        unpredicted_poses,
    })
}

/// The pairs of `count` rows, in the order of [`par4_identify::PairSelection`] (the configs are
/// validated, so an odd count in consecutive mode never reaches here).
pub(crate) fn pair_list(mode: PairMode, count: usize) -> Vec<(usize, usize)> {
    match mode {
        PairMode::Consecutive => (0..count / 2).map(|k| (2 * k, 2 * k + 1)).collect(),
        PairMode::All => (0..count)
            .flat_map(|i| (i + 1..count).map(move |j| (i, j)))
            .collect(),
    }
}

/// The numbers of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRecord {
    /// Run index.
    pub run: usize,
    /// The run's seed ([`run_seed`] of the master seed and the index).
    pub seed: u64,
    /// Whether the solver met a convergence test.
    pub converged: bool,
    /// Why it stopped.
    pub termination: String,
    /// Solver iterations.
    pub iterations: usize,
    /// D^n - D^r on the calibration pairs, nominal model.
    pub distance_error_before_mm: MaxRms,
    /// D^n - D^r on the calibration pairs, identified model.
    pub distance_error_after_mm: MaxRms,
    /// Largest |identified - true| over the identified lengths (mm).
    pub max_linear_error_mm: f64,
    /// Largest |identified - true| over the identified angles (deg).
    pub max_angular_error_deg: f64,
    /// Nominal model against the true distances, fresh noise-free poses.
    pub true_accuracy_before_mm: MaxRms,
    /// Identified model against the true distances, fresh noise-free poses.
    pub true_accuracy_after_mm: MaxRms,
    /// Accuracy-check poses the identified model could not compute (left out of
    /// `true_accuracy_after_mm`; see [`AccuracyResult::unpredicted_poses`]).
    pub unpredicted_poses: usize,
    /// Shots given a gross error ([`crate::NoiseModel::outlier_fraction`]).
    pub bad_shots: usize,
    /// Of those, the ones the outlier test left out.
    pub bad_shots_excluded: usize,
    /// Shots without a gross error that the outlier test left out.
    pub good_shots_excluded: usize,
    /// Poses of the design the true robot could not reach ([`Campaign::lost_rows`]).
    pub lost_poses: usize,
    /// Pairs of the design lost with them.
    pub lost_pairs: usize,
}

/// Everything about one run.
#[derive(Debug, Clone)]
pub struct RunDetail {
    /// The summary numbers.
    pub record: RunRecord,
    /// The campaign.
    pub campaign: Campaign,
    /// The identification.
    pub identification: Identification,
    /// Per identified parameter.
    pub parameter_errors: Vec<ParameterError>,
    /// The accuracy check.
    pub accuracy: AccuracyResult,
}

/// The calibration of one run: its true geometry, its campaign, and the identification from
/// the nominal, all drawn from the run's seed.
pub(crate) fn calibrate(
    scenario: &Scenario,
    identify: &par4_identify::IdentifyOptions,
    seed: u64,
    run: usize,
    planned: Option<&PlannedDesign>,
) -> Result<(Geometry, Campaign, Identification), SimError> {
    let truth = draw_true_geometry(
        &scenario.nominal,
        &scenario.true_geometry,
        &mut stream_rng(seed, Stream::TrueGeometry),
    )?;
    let campaign = simulate_design_campaign(scenario, &truth, seed, planned)?;
    let identification =
        par4_identify::Campaign::new(campaign.joints.clone(), campaign.measured.clone())
            .and_then(|measured| {
                par4_identify::identify(&scenario.nominal, &measured, &campaign.pairs, identify)
            })
            .map(|found| found.identification)
            .map_err(|source| SimError::Identify { run, source })?;
    Ok((truth, campaign, identification))
}

/// Simulates, identifies and checks run `run` of `config`. The result depends only on
/// `config` and `run`. With [`crate::PoseDesign::Plan`] it plans first; [`simulate_planned_run`]
/// takes a plan made once.
pub fn simulate_run(config: &SimulationConfig, run: usize) -> Result<RunDetail, SimError> {
    config.validate()?;
    let planned = crate::plan_design(&config.scenario, &config.identify.selection)?;
    simulate_planned_run(config, run, planned.as_ref())
}

/// [`simulate_run`] with the plan of a [`crate::PoseDesign::Plan`] study ([`crate::plan_design`]).
pub fn simulate_planned_run(
    config: &SimulationConfig,
    run: usize,
    planned: Option<&PlannedDesign>,
) -> Result<RunDetail, SimError> {
    config.validate()?;
    let seed = run_seed(config.seed, run);
    let scenario = &config.scenario;
    let (truth, campaign, identification) =
        calibrate(scenario, &config.identify, seed, run, planned)?;
    let parameter_errors = parameter_errors(&identification, &truth);
    let (max_linear_error_mm, max_angular_error_deg) = max_parameter_errors(&parameter_errors);
    let excluded: Vec<usize> = identification
        .outliers
        .iter()
        .filter(|o| o.action == par4_identify::OutlierAction::Excluded)
        .map(|o| o.index)
        .collect();
    let bad_shots_excluded = excluded
        .iter()
        .filter(|k| campaign.bad_shots.binary_search(k).is_ok())
        .count();
    let good_shots_excluded = excluded.len() - bad_shots_excluded;
    let accuracy = accuracy_check(
        scenario,
        &config.accuracy,
        &truth,
        &identification.geometry,
        seed,
    )?;
    let record = RunRecord {
        run,
        seed,
        converged: identification.report.termination.converged(),
        termination: identification.report.termination.to_string(),
        iterations: identification.report.iterations,
        distance_error_before_mm: MaxRms {
            max: identification.before.max_mm,
            rms: identification.before.rms_mm,
        },
        distance_error_after_mm: MaxRms {
            max: identification.after.max_mm,
            rms: identification.after.rms_mm,
        },
        max_linear_error_mm,
        max_angular_error_deg,
        true_accuracy_before_mm: MaxRms::of(&accuracy.before_mm),
        true_accuracy_after_mm: MaxRms::of(&accuracy.after_mm),
        unpredicted_poses: accuracy.unpredicted_poses.len(),
        bad_shots: campaign.bad_shots.len(),
        bad_shots_excluded,
        good_shots_excluded,
        lost_poses: campaign.lost_rows.len(),
        lost_pairs: campaign.lost_pairs,
    };
    Ok(RunDetail {
        record,
        campaign,
        identification,
        parameter_errors,
        accuracy,
    })
}

/// A run that produced no numbers, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunFailure {
    /// Run index.
    pub run: usize,
    /// Its seed.
    pub seed: u64,
    /// The error, with each of its causes ([`SimError::full_message`]).
    pub message: String,
}

/// Quantiles over runs of the largest parameter errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ParameterErrorQuantiles {
    /// Of the largest length error per run (mm).
    pub max_linear_mm: Quantiles,
    /// Of the largest angle error per run (deg).
    pub max_angular_deg: Quantiles,
}

/// The Fig. 7 analog: the per-pair distance errors of the first successful run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairErrors {
    /// The run they come from.
    pub run: usize,
    /// The measurement pairs.
    pub pairs: Vec<(usize, usize)>,
    /// D^n - D^r under the nominal geometry (mm).
    pub before_mm: Vec<f64>,
    /// D^n - D^r under the identified geometry (mm).
    pub after_mm: Vec<f64>,
    /// Every identified parameter of that run.
    pub parameters: Vec<ParameterError>,
}

/// The result of [`simulate`]; serialised as the CLI's summary.json.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimulationSummary {
    /// Runs asked for.
    pub runs: usize,
    /// Master seed.
    pub seed: u64,
    /// D^n - D^r on the calibration pairs, nominal model (quantiles over runs of max and rms).
    pub distance_error_before_mm: ErrorQuantiles,
    /// The same, identified model.
    pub distance_error_after_mm: ErrorQuantiles,
    /// Largest parameter errors, identified minus true, over the identified parameters.
    pub parameter_error: ParameterErrorQuantiles,
    /// Identified model against the true distances on fresh, noise-free poses.
    pub true_accuracy_after_mm: ErrorQuantiles,
    /// The same for the nominal model, for scale.
    pub true_accuracy_before_mm: ErrorQuantiles,
    /// Runs that produced numbers (all quantiles are over these, converged or not).
    pub completed_runs: usize,
    /// Completed runs whose solver stopped without meeting a convergence test.
    pub non_converged: usize,
    /// Their indices.
    pub non_converged_runs: Vec<usize>,
    /// Runs that produced no numbers.
    pub failed_runs: Vec<RunFailure>,
    /// The standard deviation of a measured distance that the noise model implies
    /// ([`crate::NoiseModel::distance_sigma_mm`]): the rms after calibration of a run at the
    /// least-squares optimum is about this times sqrt((pairs - parameters) / pairs).
    pub distance_noise_sigma_mm: f64,
    /// Completed runs whose rms distance error after calibration exceeds
    /// [`SUSPECT_FACTOR`] times `distance_noise_sigma_mm` (plus 1 um, for noise-free studies):
    /// noise cannot explain such a fit, so the solver stopped in a local minimum or stalled,
    /// whatever its termination test says. They stay in the statistics.
    pub suspect_runs: Vec<usize>,
    /// Completed runs whose identified model could not compute some accuracy-check poses
    /// (see [`RunRecord::unpredicted_poses`]).
    pub runs_with_unpredicted_poses: Vec<usize>,
    /// How the percentiles are computed.
    pub percentile_definition: &'static str,
    /// Shots given a gross error, over the completed runs.
    pub bad_shots: usize,
    /// Of those, the ones the outlier test left out.
    pub bad_shots_excluded: usize,
    /// Shots without a gross error left out, over the completed runs.
    pub good_shots_excluded: usize,
    /// Completed runs in which some shot without a gross error was left out.
    pub runs_with_good_shots_excluded: usize,
    /// Where the poses came from: "sampled", "random", "boundary" or "plan"
    /// ([`crate::PoseDesign`]).
    pub design: &'static str,
    /// The plan every run measured, for the design "plan".
    pub plan: Option<PlannedDesign>,
    /// Poses of the designs lost on the true robots, over the completed runs (a lost pose is
    /// not measured, and loses its pairs).
    pub lost_poses: usize,
    /// Pairs lost with them, over the completed runs.
    pub lost_pairs: usize,
    /// Completed runs that lost some pose.
    pub runs_with_lost_poses: usize,
    /// Poses of the designs lost in the failed runs (whose campaign could be made): a run
    /// often fails because its losses left too few distances.
    pub lost_poses_in_failed_runs: usize,
    /// Every completed run, for histograms.
    pub per_run: Vec<RunRecord>,
    /// Per-pair errors of the first completed run (Fig. 7 analog).
    pub first_run_pairs: Option<PairErrors>,
}

pub(crate) fn run_parallel<T: Send>(
    runs: usize,
    progress: Progress<'_>,
    job: impl Fn(usize) -> T + Sync,
) -> Vec<T> {
    let done = AtomicUsize::new(0);
    (0..runs)
        .into_par_iter()
        .map(|run| {
            let out = job(run);
            let finished = done.fetch_add(1, Ordering::Relaxed) + 1;
            if let Some(report) = progress {
                report(finished, runs);
            }
            out
        })
        .collect()
}

/// The Monte Carlo of [`SimulationConfig`]: `runs` independent campaigns and identifications,
/// in parallel. Deterministic for a given config, whatever the number of threads.
///
/// A run that fails (pose sampling, identification error) is listed in `failed_runs`; a run
/// whose solver did not converge is kept in the statistics and listed in `non_converged_runs`.
/// Fails only on an invalid config or when no run completes.
pub fn simulate(
    config: &SimulationConfig,
    progress: Progress<'_>,
) -> Result<SimulationSummary, SimError> {
    config.validate()?;
    let planned = crate::plan_design(&config.scenario, &config.identify.selection)?;
    let outcomes = run_parallel(config.runs, progress, |run| {
        simulate_planned_run(config, run, planned.as_ref()).map(|detail| {
            let first = PairErrors {
                run,
                pairs: detail.identification.pairs.clone(),
                before_mm: differences(
                    &detail.identification.model_distances_before,
                    &detail.identification.measured_distances,
                ),
                after_mm: differences(
                    &detail.identification.model_distances_after,
                    &detail.identification.measured_distances,
                ),
                parameters: detail.parameter_errors,
            };
            (detail.record, first)
        })
    });
    let mut per_run = Vec::new();
    let mut failed_runs = Vec::new();
    let mut lost_poses_in_failed_runs = 0;
    let mut first_run_pairs = None;
    for (run, outcome) in outcomes.into_iter().enumerate() {
        match outcome {
            Ok((record, pairs)) => {
                first_run_pairs.get_or_insert(pairs);
                per_run.push(record);
            }
            Err(e) => {
                lost_poses_in_failed_runs +=
                    lost_in_run(config, run, planned.as_ref()).unwrap_or(0);
                failed_runs.push(RunFailure {
                    run,
                    seed: run_seed(config.seed, run),
                    message: e.full_message(),
                });
            }
        }
    }
    if per_run.is_empty() {
        let first = &failed_runs[0];
        return Err(SimError::AllRunsFailed {
            runs: config.runs,
            first_run: first.run,
            message: first.message.clone(),
        });
    }
    let collect = |f: fn(&RunRecord) -> MaxRms| per_run.iter().map(f).collect::<Vec<_>>();
    let linear: Vec<f64> = per_run.iter().map(|r| r.max_linear_error_mm).collect();
    let angular: Vec<f64> = per_run.iter().map(|r| r.max_angular_error_deg).collect();
    let non_converged_runs: Vec<usize> = per_run
        .iter()
        .filter(|r| !r.converged)
        .map(|r| r.run)
        .collect();
    let sigma_d = config.scenario.noise.distance_sigma_mm();
    Ok(SimulationSummary {
        runs: config.runs,
        seed: config.seed,
        distance_error_before_mm: ErrorQuantiles::of(&collect(|r| r.distance_error_before_mm)),
        distance_error_after_mm: ErrorQuantiles::of(&collect(|r| r.distance_error_after_mm)),
        parameter_error: ParameterErrorQuantiles {
            max_linear_mm: Quantiles::of(&linear),
            max_angular_deg: Quantiles::of(&angular),
        },
        true_accuracy_after_mm: ErrorQuantiles::of(&collect(|r| r.true_accuracy_after_mm)),
        true_accuracy_before_mm: ErrorQuantiles::of(&collect(|r| r.true_accuracy_before_mm)),
        completed_runs: per_run.len(),
        non_converged: non_converged_runs.len(),
        non_converged_runs,
        failed_runs,
        distance_noise_sigma_mm: sigma_d,
        suspect_runs: suspect_runs(
            sigma_d,
            per_run
                .iter()
                .map(|r| (r.run, r.distance_error_after_mm.rms)),
        ),
        runs_with_unpredicted_poses: per_run
            .iter()
            .filter(|r| r.unpredicted_poses > 0)
            .map(|r| r.run)
            .collect(),
        percentile_definition: PERCENTILE_DEFINITION,
        bad_shots: per_run.iter().map(|r| r.bad_shots).sum(),
        bad_shots_excluded: per_run.iter().map(|r| r.bad_shots_excluded).sum(),
        good_shots_excluded: per_run.iter().map(|r| r.good_shots_excluded).sum(),
        runs_with_good_shots_excluded: per_run.iter().filter(|r| r.good_shots_excluded > 0).count(),
        design: config.scenario.design.name(),
        plan: planned,
        lost_poses: per_run.iter().map(|r| r.lost_poses).sum(),
        lost_pairs: per_run.iter().map(|r| r.lost_pairs).sum(),
        lost_poses_in_failed_runs,
        runs_with_lost_poses: per_run.iter().filter(|r| r.lost_poses > 0).count(),
        per_run,
        first_run_pairs,
    })
}

/// The poses the design lost in run `run` of `config` (0 for the sampler; None when the
/// campaign itself cannot be made), drawn again from the run's streams.
fn lost_in_run(
    config: &SimulationConfig,
    run: usize,
    planned: Option<&PlannedDesign>,
) -> Option<usize> {
    let seed = run_seed(config.seed, run);
    let scenario = &config.scenario;
    let truth = draw_true_geometry(
        &scenario.nominal,
        &scenario.true_geometry,
        &mut stream_rng(seed, Stream::TrueGeometry),
    )
    .ok()?;
    simulate_design_campaign(scenario, &truth, seed, planned)
        .ok()
        .map(|c| c.lost_rows.len())
}

/// How far above the distance noise an rms after calibration must be to flag a run: the rms
/// of N residuals at the optimum is sigma_d sqrt(chi^2 / N) with chi^2 of about N - parameters
/// degrees of freedom, and three times sigma_d is out of reach of noise for any plan with more
/// distances than parameters.
pub const SUSPECT_FACTOR: f64 = 3.0;

pub(crate) fn suspect_runs(
    sigma_d: f64,
    rms_after: impl Iterator<Item = (usize, f64)>,
) -> Vec<usize> {
    let threshold = SUSPECT_FACTOR * sigma_d + 1e-3;
    rms_after
        .filter(|&(_, rms)| rms > threshold)
        .map(|(run, _)| run)
        .collect()
}

fn differences(model: &[f64], measured: &[f64]) -> Vec<f64> {
    model.iter().zip(measured).map(|(n, r)| n - r).collect()
}
