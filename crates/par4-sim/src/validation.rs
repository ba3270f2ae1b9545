//! The validations of paper section IV-E.3 on the simulated robot: rotation drift,
//! straightness of software lines (Table III) and absolute accuracy after registration
//! (Table IV), before calibration (the controller commands with the nominal IKM) and after (it
//! commands with the identified IKM). The real pose is always the FKM of the commanded joints
//! under the true geometry, and every measured point carries the validation noise.

use par4_identify::{RigidTransform, register_points};
use par4_model::{Geometry, Kinematics, Pose};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::measure::{Stream, Tracker, run_seed, stream_rng};
use crate::sampling::{
    Rejection, normalised_joint_extent, passes_selection, pose_error, sample_with, true_pose,
    usable_joints,
};
use crate::simulate::{
    ParameterErrorQuantiles, Progress, RunFailure, max_parameter_errors, parameter_errors,
    run_parallel, suspect_runs,
};
use crate::stats::{
    ErrorQuantiles, MaxRms, PERCENTILE_DEFINITION, Quantiles, max_pairwise_distance, percentile,
    straightness,
};
use crate::{PoseSampling, SimError, ValidationConfig, ValidationTests};

/// Resolution of the theta scan that clips the rotation test to the usable workspace (deg).
const THETA_SCAN_STEP_DEG: f64 = 0.5;

/// The centre of the workspace used by the validations: B'0 at the x and y of the home pose
/// (the plate centred under the motors), theta 0, and z in the middle of the longest interval of
/// z that is usable for `nominal` there (joint limits and singularity margins of `sampling`),
/// found by a scan of the sampling box at `step_mm`.
pub fn workspace_centre(
    nominal: &Geometry,
    sampling: &PoseSampling,
    step_mm: f64,
) -> Result<Pose, SimError> {
    let home = nominal.home_pose();
    let model = nominal.kinematics();
    let [z_min, z_max] = sampling.bounds.z_mm;
    let steps = ((z_max - z_min) / step_mm).ceil() as usize;
    let mut best: Option<(f64, f64)> = None;
    let mut current: Option<(f64, f64)> = None;
    for k in 0..=steps {
        let z = (z_min + k as f64 * step_mm).min(z_max);
        if model.in_workspace(&Pose::new(home.x, home.y, z, 0.0), &sampling.limits) {
            let (start, _) = current.unwrap_or((z, z));
            current = Some((start, z));
            if best.is_none_or(|(a, b)| z - start > b - a) {
                best = current;
            }
        } else {
            current = None;
        }
    }
    let (a, b) = best.ok_or(SimError::NoCentre {
        x: home.x,
        y: home.y,
        z_min,
        z_max,
    })?;
    Ok(Pose::new(home.x, home.y, 0.5 * (a + b), 0.0))
}

/// The interval [lo, hi] around `anchor`, within [min, max], where `usable` holds at every scan
/// point (spacing `step`); `None` when the anchor itself is not usable.
fn clip(
    usable: impl Fn(f64) -> bool,
    min: f64,
    max: f64,
    anchor: f64,
    step: f64,
) -> Option<[f64; 2]> {
    if !usable(anchor) {
        return None;
    }
    let walk = |direction: f64, limit: f64| {
        let mut last = anchor;
        let mut k = 1.0;
        loop {
            let t = anchor + direction * k * step;
            let t = if direction > 0.0 {
                t.min(limit)
            } else {
                t.max(limit)
            };
            if !usable(t) {
                return last;
            }
            last = t;
            if t == limit {
                return last;
            }
            k += 1.0;
        }
    };
    Some([walk(-1.0, min), walk(1.0, max)])
}

/// `count` values evenly spread over [lo, hi], ends included.
fn spread(range: [f64; 2], count: usize) -> Vec<f64> {
    let [lo, hi] = range;
    (0..count)
        .map(|k| lo + (hi - lo) * k as f64 / (count - 1) as f64)
        .collect()
}

/// Before and after calibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BeforeAfter {
    /// Commanded with the nominal IKM.
    pub before: f64,
    /// Commanded with the identified IKM.
    pub after: f64,
}

/// Mean and largest error (mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanMax {
    /// Mean.
    pub mean: f64,
    /// Largest.
    pub max: f64,
}

/// The rotation test of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RotationResult {
    /// The swept theta range after clipping to the usable workspace (deg).
    pub theta_range_deg: [f64; 2],
    /// Poses in the sweep.
    pub steps: usize,
    /// Drift: the largest distance between two measured points (mm).
    pub drift_mm: BeforeAfter,
}

/// One straightness test of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LineResult {
    /// `x`, `y` or `z`.
    pub axis: &'static str,
    /// Length asked for (mm).
    pub requested_length_mm: f64,
    /// Length after clipping to the part usable for both geometries (mm).
    pub length_mm: f64,
    /// The clipped line as offsets from the centre along the axis (mm).
    pub range_mm: [f64; 2],
    /// Points measured.
    pub points: usize,
    /// Largest distance of the measured points to their least-squares line (mm).
    pub straightness_mm: BeforeAfter,
}

/// The absolute-accuracy test of one run: |registered commanded - measured| (mm).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AbsoluteAccuracy {
    /// Validation poses.
    pub points: usize,
    /// Nominal IKM.
    pub before: MeanMax,
    /// Identified IKM.
    pub after: MeanMax,
}

/// The three validations of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationRun {
    /// The workspace centre (X, Y, Z) (mm).
    pub centre_mm: [f64; 3],
    /// Rotation drift.
    pub rotation: RotationResult,
    /// Straightness along x0, y0, z0.
    pub lines: [LineResult; 3],
    /// Absolute accuracy.
    pub absolute: AbsoluteAccuracy,
}

/// The controller, the robot and the tracker of a validation.
struct Bench<'a> {
    nominal: Kinematics,
    identified: Kinematics,
    truth: Kinematics,
    sampling: &'a PoseSampling,
    tracker: Tracker<'a>,
    repeatability: ChaCha8Rng,
    noise: ChaCha8Rng,
}

impl Bench<'_> {
    /// Where the true robot goes when `controller` commands `pose`: the commanded pose must be
    /// usable for the controller's geometry and the reached pose usable for the true one.
    fn reach(
        &self,
        controller: &Kinematics,
        who: &'static str,
        pose: &Pose,
    ) -> Result<Pose, Rejection> {
        let limits = &self.sampling.limits;
        let joints = usable_joints(controller, who, pose, limits)?;
        true_pose(&self.truth, &joints, limits)
    }

    /// Whether `pose` can be commanded both before and after calibration.
    fn reach_both(&self, pose: &Pose) -> Result<(), Rejection> {
        self.reach(&self.nominal, "nominal", pose)?;
        self.reach(&self.identified, "identified", pose)?;
        Ok(())
    }

    /// Commands `pose` with `controller`'s IKM, moves the true robot, measures B'0.
    fn measure(
        &mut self,
        controller: &Kinematics,
        who: &'static str,
        pose: &Pose,
        context: &'static str,
    ) -> Result<[f64; 3], SimError> {
        let real = self
            .reach(controller, who, pose)
            .map_err(|r| pose_error(context, pose, &r))?;
        Ok(self
            .tracker
            .measure(real.position(), &mut self.repeatability, &mut self.noise))
    }

    /// The measured points of `poses` commanded before, then after calibration.
    fn measure_both(
        &mut self,
        poses: &[Pose],
        context: &'static str,
    ) -> Result<[Vec<[f64; 3]>; 2], SimError> {
        let (nominal, identified) = (self.nominal, self.identified);
        let before = poses
            .iter()
            .map(|p| self.measure(&nominal, "nominal", p, context))
            .collect::<Result<Vec<_>, _>>()?;
        let after = poses
            .iter()
            .map(|p| self.measure(&identified, "identified", p, context))
            .collect::<Result<Vec<_>, _>>()?;
        Ok([before, after])
    }

    fn centre_error(&self, test: &'static str, centre: &Pose) -> SimError {
        SimError::CentreOutsideWorkspace {
            test,
            x: centre.x,
            y: centre.y,
            z: centre.z,
            theta_deg: centre.theta.to_degrees(),
            reason: self
                .reach_both(centre)
                .err()
                .map_or_else(String::new, |r| r.to_string()),
        }
    }
}

/// Runs the three validations on a robot of geometry `truth`, controlled with `nominal` (before)
/// and with `identified` (after), measured in `tracker_frame` with `tests.noise`. The random
/// numbers come from the validation streams of `run_seed`.
pub fn validate_geometry(
    nominal: &Geometry,
    identified: &Geometry,
    truth: &Geometry,
    tests: &ValidationTests,
    sampling: &PoseSampling,
    tracker_frame: &RigidTransform,
    run_seed: u64,
) -> Result<ValidationRun, SimError> {
    tests.validate()?;
    sampling.validate()?;
    let centre = workspace_centre(nominal, sampling, tests.lines.scan_step_mm)?;
    let mut bench = Bench {
        nominal: nominal.kinematics(),
        identified: identified.kinematics(),
        truth: truth.kinematics(),
        sampling,
        tracker: Tracker {
            frame: tracker_frame,
            noise: tests.noise,
        },
        repeatability: stream_rng(run_seed, Stream::ValidationRepeatability),
        noise: stream_rng(run_seed, Stream::ValidationNoise),
    };

    // Rotation: B'0 fixed at the centre, theta swept.
    let [t0, t1] = tests.rotation.theta_deg;
    let at = |theta_deg: f64| Pose::new(centre.x, centre.y, centre.z, theta_deg.to_radians());
    let theta_range_deg = clip(
        |t| bench.reach_both(&at(t)).is_ok(),
        t0,
        t1,
        0.5 * (t0 + t1),
        THETA_SCAN_STEP_DEG,
    )
    .ok_or_else(|| bench.centre_error("rotation", &at(0.5 * (t0 + t1))))?;
    let sweep: Vec<Pose> = spread(theta_range_deg, tests.rotation.steps)
        .into_iter()
        .map(at)
        .collect();
    let [before, after] = bench.measure_both(&sweep, "rotation test")?;
    let rotation = RotationResult {
        theta_range_deg,
        steps: sweep.len(),
        drift_mm: BeforeAfter {
            before: max_pairwise_distance(&before),
            after: max_pairwise_distance(&after),
        },
    };

    // Straightness along x0, y0, z0 through the centre.
    let mut lines = Vec::with_capacity(3);
    for (axis, name) in ["x", "y", "z"].into_iter().enumerate() {
        let requested = tests.lines.length_mm[axis];
        let along = |t: f64| {
            let mut p = centre;
            match axis {
                0 => p.x += t,
                1 => p.y += t,
                _ => p.z += t,
            }
            p
        };
        let range_mm = clip(
            |t| bench.reach_both(&along(t)).is_ok(),
            -0.5 * requested,
            0.5 * requested,
            0.0,
            tests.lines.scan_step_mm,
        )
        .ok_or_else(|| bench.centre_error("straightness", &centre))?;
        let poses: Vec<Pose> = spread(range_mm, tests.lines.points)
            .into_iter()
            .map(along)
            .collect();
        let [before, after] = bench.measure_both(&poses, "straightness test")?;
        lines.push(LineResult {
            axis: name,
            requested_length_mm: requested,
            length_mm: range_mm[1] - range_mm[0],
            range_mm,
            points: poses.len(),
            straightness_mm: BeforeAfter {
                before: straightness(&before),
                after: straightness(&after),
            },
        });
    }
    let lines: [LineResult; 3] = lines.try_into().map_err(|_| SimError::InvalidSetting {
        name: "tests.lines",
        value: 3.0,
        expected: "three lines",
    })?;

    // Absolute accuracy on fresh poses usable for both geometries.
    let limits = sampling.limits;
    let selection = tests.accuracy.selection;
    let (nominal_model, identified_model, true_model) =
        (bench.nominal, bench.identified, bench.truth);
    let validation_poses = sample_with(
        sampling,
        tests.accuracy.points,
        &mut stream_rng(run_seed, Stream::ValidationPoses),
        |candidate| {
            let joints = usable_joints(&nominal_model, "nominal", candidate, &limits)?;
            if !passes_selection(&selection, &joints, &limits) {
                return Err(Rejection::NotNearBoundary(normalised_joint_extent(
                    &joints, &limits,
                )));
            }
            let identified_joints =
                usable_joints(&identified_model, "identified", candidate, &limits)?;
            true_pose(&true_model, &joints, &limits)?;
            true_pose(&true_model, &identified_joints, &limits)?;
            Ok(*candidate)
        },
    )?;
    let commanded: Vec<[f64; 3]> = validation_poses.iter().map(Pose::position).collect();
    let [before, after] = bench.measure_both(&validation_poses, "absolute-accuracy test")?;
    let registered = |measured: &[[f64; 3]]| -> Result<MeanMax, SimError> {
        let r = register_points(&commanded, measured).map_err(|source| SimError::Registration {
            context: "absolute accuracy: commanded poses to measured points",
            source,
        })?;
        Ok(MeanMax {
            mean: r.mean_mm,
            max: r.max_mm,
        })
    };
    let absolute = AbsoluteAccuracy {
        points: commanded.len(),
        before: registered(&before)?,
        after: registered(&after)?,
    };
    Ok(ValidationRun {
        centre_mm: centre.position(),
        rotation,
        lines,
        absolute,
    })
}

/// A validation metric over runs: medians, 95th percentiles and the gain of the medians.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MetricSummary {
    /// Median before calibration.
    pub before: f64,
    /// Median after calibration.
    pub after: f64,
    /// 95th percentile before.
    pub before_p95: f64,
    /// 95th percentile after.
    pub after_p95: f64,
    /// 1 - after / before (of the medians), as in the paper's "Gain" rows.
    pub gain: f64,
}

impl MetricSummary {
    fn of(before: &[f64], after: &[f64]) -> Self {
        let (b, a) = (percentile(before, 0.5), percentile(after, 0.5));
        Self {
            before: b,
            after: a,
            before_p95: percentile(before, 0.95),
            after_p95: percentile(after, 0.95),
            gain: 1.0 - a / b,
        }
    }
}

/// The rotation test over runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RotationSummary {
    /// Median drift before calibration (mm).
    pub before: f64,
    /// Median drift after (mm).
    pub after: f64,
    /// 95th percentile before.
    pub before_p95: f64,
    /// 95th percentile after.
    pub after_p95: f64,
    /// 1 - after / before of the medians.
    pub gain: f64,
    /// The theta range swept in every run (the intersection over runs) (deg).
    pub theta_range_deg: [f64; 2],
    /// Poses per sweep.
    pub steps: usize,
}

/// One straightness test over runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LineSummary {
    /// Median straightness before (mm).
    pub before: f64,
    /// Median straightness after (mm).
    pub after: f64,
    /// 95th percentile before.
    pub before_p95: f64,
    /// 95th percentile after.
    pub after_p95: f64,
    /// 1 - after / before of the medians.
    pub gain: f64,
    /// Median clipped length (mm).
    pub length_mm: f64,
    /// Shortest clipped length over runs (mm).
    pub length_min_mm: f64,
    /// Longest clipped length over runs (mm).
    pub length_max_mm: f64,
    /// Length asked for (mm).
    pub requested_length_mm: f64,
    /// Points per line.
    pub points: usize,
}

/// Straightness along the three axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StraightnessSummary {
    /// Along x0.
    pub x: LineSummary,
    /// Along y0.
    pub y: LineSummary,
    /// Along z0.
    pub z: LineSummary,
}

/// Absolute accuracy over runs: medians of the per-run mean and max.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AbsoluteSummary {
    /// Medians before.
    pub before: MeanMax,
    /// Medians after.
    pub after: MeanMax,
    /// 95th percentiles before.
    pub before_p95: MeanMax,
    /// 95th percentiles after.
    pub after_p95: MeanMax,
    /// 1 - after / before of the medians.
    pub gain: MeanMax,
}

/// The validation block of the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationSummary {
    /// Rotation drift (mm).
    pub rotation_drift_mm: RotationSummary,
    /// Straightness (mm).
    pub straightness_mm: StraightnessSummary,
    /// Absolute accuracy (mm).
    pub absolute_accuracy_mm: AbsoluteSummary,
    /// The workspace centre (X, Y, Z) (mm).
    pub centre_mm: [f64; 3],
    /// What `before`/`after` are.
    pub statistic: &'static str,
}

/// The calibration of the validation runs, for reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CalibrationSummary {
    /// D^n - D^r, nominal model.
    pub distance_error_before_mm: ErrorQuantiles,
    /// D^n - D^r, identified model.
    pub distance_error_after_mm: ErrorQuantiles,
    /// Identified minus true.
    pub parameter_error: ParameterErrorQuantiles,
}

/// One run of the validation study.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationRunRecord {
    /// Run index.
    pub run: usize,
    /// Its seed.
    pub seed: u64,
    /// Whether its identification converged.
    pub converged: bool,
    /// D^n - D^r before (nominal).
    pub distance_error_before_mm: MaxRms,
    /// D^n - D^r after (identified).
    pub distance_error_after_mm: MaxRms,
    /// Largest length error (mm).
    pub max_linear_error_mm: f64,
    /// Largest angle error (deg).
    pub max_angular_error_deg: f64,
    /// The validations.
    pub validation: ValidationRun,
}

/// The result of [`validate`]; serialised as the CLI's summary.json.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationStudy {
    /// Runs asked for.
    pub runs: usize,
    /// Master seed.
    pub seed: u64,
    /// Runs that produced numbers.
    pub completed_runs: usize,
    /// Completed runs whose solver did not converge (kept in the statistics).
    pub non_converged: usize,
    /// Their indices.
    pub non_converged_runs: Vec<usize>,
    /// Runs that produced no numbers.
    pub failed_runs: Vec<RunFailure>,
    /// Completed runs whose calibration fit is worse than noise explains (see
    /// [`crate::SimulationSummary::suspect_runs`]). They stay in the statistics.
    pub suspect_runs: Vec<usize>,
    /// The calibrations.
    pub calibration: CalibrationSummary,
    /// The validations.
    pub validation: ValidationSummary,
    /// How the percentiles are computed.
    pub percentile_definition: &'static str,
    /// Every completed run.
    pub per_run: Vec<ValidationRunRecord>,
}

/// One run of the validation study: campaign, identification, validations.
pub fn validate_run(
    config: &ValidationConfig,
    run: usize,
) -> Result<ValidationRunRecord, SimError> {
    config.validate()?;
    let seed = run_seed(config.seed, run);
    let scenario = &config.scenario;
    let (truth, campaign, identification) =
        crate::simulate::calibrate(scenario, &config.identify, seed, run, None)?;
    let (max_linear_error_mm, max_angular_error_deg) =
        max_parameter_errors(&parameter_errors(&identification, &truth));
    let validation = validate_geometry(
        &scenario.nominal,
        &identification.geometry,
        &truth,
        &config.tests,
        &scenario.plan.sampling,
        &campaign.tracker_frame,
        seed,
    )?;
    Ok(ValidationRunRecord {
        run,
        seed,
        converged: identification.report.termination.converged(),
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
        validation,
    })
}

/// The Monte Carlo of calibrate-then-validate (paper section IV-E.3 on the simulated robot),
/// in parallel and deterministic like [`crate::simulate`].
pub fn validate(
    config: &ValidationConfig,
    progress: Progress<'_>,
) -> Result<ValidationStudy, SimError> {
    config.validate()?;
    let outcomes = run_parallel(config.runs, progress, |run| validate_run(config, run));
    let mut per_run = Vec::new();
    let mut failed_runs = Vec::new();
    for (run, outcome) in outcomes.into_iter().enumerate() {
        match outcome {
            Ok(record) => per_run.push(record),
            Err(e) => failed_runs.push(RunFailure {
                run,
                seed: run_seed(config.seed, run),
                message: e.full_message(),
            }),
        }
    }
    let Some(first) = per_run.first() else {
        let first = &failed_runs[0];
        return Err(SimError::AllRunsFailed {
            runs: config.runs,
            first_run: first.run,
            message: first.message.clone(),
        });
    };
    let centre_mm = first.validation.centre_mm;
    let values =
        |f: &dyn Fn(&ValidationRunRecord) -> f64| per_run.iter().map(f).collect::<Vec<f64>>();
    let metric = |b: &dyn Fn(&ValidationRunRecord) -> f64,
                  a: &dyn Fn(&ValidationRunRecord) -> f64| {
        MetricSummary::of(&values(b), &values(a))
    };
    let rotation = metric(&|r| r.validation.rotation.drift_mm.before, &|r| {
        r.validation.rotation.drift_mm.after
    });
    let theta_range_deg = per_run
        .iter()
        .fold([f64::NEG_INFINITY, f64::INFINITY], |[lo, hi], r| {
            let [a, b] = r.validation.rotation.theta_range_deg;
            [lo.max(a), hi.min(b)]
        });
    let line = |axis: usize| {
        let m = metric(&|r| r.validation.lines[axis].straightness_mm.before, &|r| {
            r.validation.lines[axis].straightness_mm.after
        });
        let lengths = values(&|r| r.validation.lines[axis].length_mm);
        LineSummary {
            before: m.before,
            after: m.after,
            before_p95: m.before_p95,
            after_p95: m.after_p95,
            gain: m.gain,
            length_mm: percentile(&lengths, 0.5),
            length_min_mm: lengths.iter().copied().fold(f64::INFINITY, f64::min),
            length_max_mm: lengths.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            requested_length_mm: config.tests.lines.length_mm[axis],
            points: config.tests.lines.points,
        }
    };
    let mean = metric(&|r| r.validation.absolute.before.mean, &|r| {
        r.validation.absolute.after.mean
    });
    let max = metric(&|r| r.validation.absolute.before.max, &|r| {
        r.validation.absolute.after.max
    });
    let pair = |m: fn(&MetricSummary) -> f64| MeanMax {
        mean: m(&mean),
        max: m(&max),
    };
    let validation = ValidationSummary {
        rotation_drift_mm: RotationSummary {
            before: rotation.before,
            after: rotation.after,
            before_p95: rotation.before_p95,
            after_p95: rotation.after_p95,
            gain: rotation.gain,
            theta_range_deg,
            steps: config.tests.rotation.steps,
        },
        straightness_mm: StraightnessSummary {
            x: line(0),
            y: line(1),
            z: line(2),
        },
        absolute_accuracy_mm: AbsoluteSummary {
            before: pair(|m| m.before),
            after: pair(|m| m.after),
            before_p95: pair(|m| m.before_p95),
            after_p95: pair(|m| m.after_p95),
            gain: pair(|m| m.gain),
        },
        centre_mm,
        statistic: "before/after: medians over the completed runs; *_p95: 95th percentiles; \
                    gain: 1 - after/before of the medians",
    };
    let calib = |f: fn(&ValidationRunRecord) -> MaxRms| per_run.iter().map(f).collect::<Vec<_>>();
    let calibration = CalibrationSummary {
        distance_error_before_mm: ErrorQuantiles::of(&calib(|r| r.distance_error_before_mm)),
        distance_error_after_mm: ErrorQuantiles::of(&calib(|r| r.distance_error_after_mm)),
        parameter_error: ParameterErrorQuantiles {
            max_linear_mm: Quantiles::of(&values(&|r| r.max_linear_error_mm)),
            max_angular_deg: Quantiles::of(&values(&|r| r.max_angular_error_deg)),
        },
    };
    let non_converged_runs: Vec<usize> = per_run
        .iter()
        .filter(|r| !r.converged)
        .map(|r| r.run)
        .collect();
    Ok(ValidationStudy {
        runs: config.runs,
        seed: config.seed,
        completed_runs: per_run.len(),
        non_converged: non_converged_runs.len(),
        non_converged_runs,
        failed_runs,
        suspect_runs: suspect_runs(
            config.scenario.noise.distance_sigma_mm(),
            per_run
                .iter()
                .map(|r| (r.run, r.distance_error_after_mm.rms)),
        ),
        calibration,
        validation,
        percentile_definition: PERCENTILE_DEFINITION,
        per_run,
    })
}
