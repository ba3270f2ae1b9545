//! `kind = "simulate"` and `kind = "validate"`: the schema of a study job, its raw serde
//! structs, and their validation into [`StudyJob`], which holds the configurations of
//! par4-sim.
//!
//! ```toml
//! kind = "simulate"                      # or "validate"
//! runs = 200
//! seed = 1
//! nominal = "nominal.toml"               # default: the paper's nominal Par4
//! parameters = ["arm0", ...]             # identified parameters, default the paper's 22
//! mode = "distances" | "ikm"             # default "distances"
//! start = "inverse" | "nominal"          # mode "distances" only; default "inverse"
//! outliers = "exclude" | "report" | "keep", outlier_threshold = 6.0, outlier_max_fraction = 0.2
//! loss = "squared" | "huber" | "soft_l1" | "cauchy", loss_scale_mm = 0.05   # as in identify
//! output = "folder"
//! [truth]                                # default: Table I's errors
//! file = "true.toml"                     # or: random = { length_mm = 3.0, angle_deg = 0.3,
//!                                        #   tilt_deg = 0.0 }  (motor-axis tilts, opposite alike)
//! [plan]
//! points = 120, pairs = "consecutive" | "all", poses = "boundary" | "uniform",
//! boundary_fraction = 0.2, joint_limit_deg = 45, max_parallel_condition = 50,
//! min_serial_margin = 0.2
//! [noise]
//! tracker_sigma_mm = 0.00866, repeatability_mm = 0.0,
//! outlier_fraction = 0.0, outlier_mm = [1.5, 3.0]    # or one size: outlier_mm = 2.0
//! [accuracy]                             # simulate only: the noise-free check
//! points = 120, pairs = "all", poses = "uniform"
//! [validation]                           # validate only
//! rotation_steps = 19, rotation_theta_deg = [-45, 45], line_points = 41,
//! line_lengths_mm = [800, 800, 500], accuracy_points = 100,
//! tracker_sigma_mm = ..., repeatability_mm = ...   # noise of the validation measurements
//! [solver]                               # as for identify
//! ```

use std::path::PathBuf;

use anyhow::Context as _;
use par4_identify::{Formulation, IdentifyOptions, LmOptions};
use par4_model::Geometry;
use par4_sim::{
    NoiseModel, PairMode, PoseSelection, RandomErrors, SimulationConfig, TrueGeometry,
    ValidationConfig,
};
use serde::Deserialize;
use toml::Spanned;

use super::loss::{RawLoss, loss_option};
use super::settings::{
    RawOutliers, RawSolver, RawStart, SolverSettings, nominal_geometry, outlier_options,
    parameter_selection,
};
use super::source::Located;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawStudyJob {
    // Checked by the probe before this struct is read; it picks the study.
    kind: RawStudyKind,
    runs: Option<Spanned<i64>>,
    seed: Option<Spanned<i64>>,
    nominal: Option<Spanned<String>>,
    parameters: Option<Spanned<Vec<Spanned<String>>>>,
    mode: Option<Spanned<RawStudyMode>>,
    start: Option<Spanned<RawStart>>,
    outliers: Option<RawOutliers>,
    outlier_threshold: Option<Spanned<f64>>,
    outlier_max_fraction: Option<Spanned<f64>>,
    loss: Option<Spanned<RawLoss>>,
    loss_scale_mm: Option<Spanned<f64>>,
    output: Option<Spanned<String>>,
    truth: Option<RawTruth>,
    plan: Option<RawPlan>,
    noise: Option<RawNoise>,
    accuracy: Option<RawAccuracy>,
    validation: Option<Spanned<RawValidation>>,
    #[serde(default)]
    solver: RawSolver,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
enum RawStudyKind {
    Simulate,
    Validate,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawStudyMode {
    Distances,
    Ikm,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTruth {
    file: Option<Spanned<String>>,
    random: Option<RawRandom>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRandom {
    length_mm: f64,
    angle_deg: f64,
    #[serde(default)]
    tilt_deg: f64,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawPairs {
    Consecutive,
    All,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawPoses {
    Boundary,
    Uniform,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlan {
    points: Option<usize>,
    pairs: Option<RawPairs>,
    poses: Option<RawPoses>,
    boundary_fraction: Option<f64>,
    joint_limit_deg: Option<f64>,
    max_parallel_condition: Option<f64>,
    min_serial_margin: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNoise {
    tracker_sigma_mm: Option<f64>,
    repeatability_mm: Option<f64>,
    outlier_fraction: Option<f64>,
    outlier_mm: Option<RawOutlierSize>,
}

/// `outlier_mm = 2.0` (every gross error that size) or `[min, max]` (uniform between).
#[derive(Deserialize, Clone, Copy)]
#[serde(untagged)]
enum RawOutlierSize {
    One(f64),
    Range([f64; 2]),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAccuracy {
    points: Option<usize>,
    pairs: Option<RawPairs>,
    poses: Option<RawPoses>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawValidation {
    rotation_steps: Option<usize>,
    rotation_theta_deg: Option<[f64; 2]>,
    line_points: Option<usize>,
    line_lengths_mm: Option<[f64; 3]>,
    accuracy_points: Option<usize>,
    tracker_sigma_mm: Option<f64>,
    repeatability_mm: Option<f64>,
}

/// A validated `simulate` or `validate` job.
#[derive(Debug, Clone)]
pub struct StudyJob {
    /// The nominal geometry file, if the job names one.
    pub nominal_path: Option<PathBuf>,
    /// The true geometry file, if the job names one.
    pub truth_path: Option<PathBuf>,
    /// The output folder.
    pub output: PathBuf,
    /// The study.
    pub study: Study,
}

/// The study a job runs.
#[derive(Debug, Clone)]
pub enum Study {
    /// `kind = "simulate"`.
    Simulate(SimulationConfig),
    /// `kind = "validate"`.
    Validate(ValidationConfig),
}

fn pairs(raw: RawPairs) -> PairMode {
    match raw {
        RawPairs::Consecutive => PairMode::Consecutive,
        RawPairs::All => PairMode::All,
    }
}

fn poses(raw: RawPoses, fraction: Option<f64>) -> PoseSelection {
    match raw {
        RawPoses::Boundary => PoseSelection::Boundary {
            outer_fraction: fraction.unwrap_or(0.2),
        },
        RawPoses::Uniform => PoseSelection::Uniform,
    }
}

impl TryFrom<Located<'_, RawStudyJob>> for StudyJob {
    type Error = anyhow::Error;

    fn try_from(located: Located<'_, RawStudyJob>) -> anyhow::Result<Self> {
        let Located { raw, source } = located;
        let validate = raw.kind == RawStudyKind::Validate;
        let count = |v: &Option<Spanned<i64>>, key: &str, default: u64| -> anyhow::Result<u64> {
            match v {
                None => Ok(default),
                Some(v) => u64::try_from(*v.get_ref())
                    .ok()
                    .filter(|&n| key == "seed" || n >= 1)
                    .ok_or_else(|| {
                        source.at(
                            v.span(),
                            format!("`{key}` = {} must be a positive integer", v.get_ref()),
                        )
                    }),
            }
        };
        let runs = count(&raw.runs, "runs", 200)? as usize;
        let seed = count(&raw.seed, "seed", 1)?;
        let (nominal_path, nominal) = nominal_geometry(raw.nominal.as_ref(), source)?;
        let selection = parameter_selection(raw.parameters.as_ref(), source)?;
        let solver = SolverSettings::try_from(Located {
            raw: raw.solver,
            source,
        })?;
        let formulation = match raw.mode.as_ref().map(|m| *m.get_ref()) {
            None | Some(RawStudyMode::Distances) => Formulation::Distances,
            Some(RawStudyMode::Ikm) => Formulation::Ikm,
        };
        let outliers = outlier_options(
            raw.outliers,
            raw.outlier_threshold.as_ref(),
            raw.outlier_max_fraction.as_ref(),
            source,
        )?;
        let loss = loss_option(raw.loss.as_ref(), raw.loss_scale_mm.as_ref(), source)?;
        let identify = IdentifyOptions {
            selection: selection.clone(),
            formulation,
            outliers,
            solver: LmOptions {
                ftol: solver.ftol,
                xtol: solver.xtol,
                gtol: solver.gtol,
                max_iterations: solver.max_iterations,
                loss,
                ..IdentifyOptions::default().solver
            },
            start: match raw.start.as_ref().map(|s| *s.get_ref()) {
                None | Some(RawStart::Inverse) => par4_identify::Start::Inverse,
                Some(RawStart::Nominal) => par4_identify::Start::Nominal,
            },
            ..IdentifyOptions::default()
        };
        if let (Some(start), Formulation::Ikm) = (&raw.start, formulation) {
            return Err(source.at(start.span(), "`start` applies to mode \"distances\" only"));
        }
        let mut truth_path = None;
        let true_geometry = match raw.truth {
            None => TrueGeometry::default(),
            Some(RawTruth {
                file: Some(file),
                random: None,
            }) => {
                let path = source.existing_file(&file, "truth.file")?;
                let g = Geometry::load(&path)
                    .with_context(|| format!("{}: `truth.file`", source.label))?;
                truth_path = Some(path);
                TrueGeometry::Fixed(g)
            }
            Some(RawTruth {
                file: None,
                random: Some(r),
            }) => TrueGeometry::Random(RandomErrors {
                length_mm: r.length_mm,
                angle_deg: r.angle_deg,
                parameters: selection,
                tilt_deg: r.tilt_deg,
            }),
            Some(_) => anyhow::bail!(
                "{}: `[truth]` takes exactly one of `file` and `random`",
                source.label
            ),
        };

        let mut scenario = par4_sim::Scenario {
            nominal,
            true_geometry,
            ..par4_sim::Scenario::default()
        };
        if validate {
            scenario.noise = NoiseModel::paper_with_repeatability();
        }
        if let Some(plan) = raw.plan {
            if let Some(points) = plan.points {
                scenario.plan.points = points;
            }
            if let Some(p) = plan.pairs {
                scenario.plan.pairs = pairs(p);
            }
            if let Some(p) = plan.poses {
                scenario.plan.sampling.selection = poses(p, plan.boundary_fraction);
            } else if let Some(fraction) = plan.boundary_fraction {
                scenario.plan.sampling.selection = PoseSelection::Boundary {
                    outer_fraction: fraction,
                };
            }
            let limits = &mut scenario.plan.sampling.limits;
            if let Some(q) = plan.joint_limit_deg {
                limits.joint_min = -q.to_radians();
                limits.joint_max = q.to_radians();
            }
            if let Some(c) = plan.max_parallel_condition {
                limits.max_parallel_condition = c;
            }
            if let Some(m) = plan.min_serial_margin {
                limits.min_serial_margin = m;
            }
        }
        if let Some(noise) = raw.noise {
            if let Some(s) = noise.tracker_sigma_mm {
                scenario.noise.tracker_sigma_mm = s;
            }
            if let Some(a) = noise.repeatability_mm {
                scenario.noise.repeatability_mm = a;
            }
            if let Some(f) = noise.outlier_fraction {
                scenario.noise.outlier_fraction = f;
            }
            match noise.outlier_mm {
                Some(RawOutlierSize::One(size)) => scenario.noise.outlier_mm = [size, size],
                Some(RawOutlierSize::Range(range)) => scenario.noise.outlier_mm = range,
                None => {}
            }
        }
        let output = match &raw.output {
            Some(o) => source.resolve(o, "output")?,
            None => source.dir.join(&source.stem),
        };
        let study = if validate {
            if raw.accuracy.is_some() {
                anyhow::bail!(
                    "{}: `[accuracy]` belongs to simulate jobs; a validate job has `[validation]`",
                    source.label
                );
            }
            let mut config = ValidationConfig {
                scenario,
                identify,
                runs,
                seed,
                ..ValidationConfig::default()
            };
            if let Some(v) = raw.validation {
                let v = v.into_inner();
                let tests = &mut config.tests;
                if let Some(s) = v.rotation_steps {
                    tests.rotation.steps = s;
                }
                if let Some(t) = v.rotation_theta_deg {
                    tests.rotation.theta_deg = t;
                }
                if let Some(p) = v.line_points {
                    tests.lines.points = p;
                }
                if let Some(l) = v.line_lengths_mm {
                    tests.lines.length_mm = l;
                }
                if let Some(p) = v.accuracy_points {
                    tests.accuracy.points = p;
                }
                if let Some(s) = v.tracker_sigma_mm {
                    tests.noise.tracker_sigma_mm = s;
                }
                if let Some(a) = v.repeatability_mm {
                    tests.noise.repeatability_mm = a;
                }
            }
            config
                .validate()
                .map_err(|e| anyhow::anyhow!("{}: {e}", source.label))?;
            Study::Validate(config)
        } else {
            if let Some(v) = &raw.validation {
                return Err(source.at(v.span(), "`[validation]` belongs to validate jobs"));
            }
            let mut config = SimulationConfig {
                scenario,
                identify,
                runs,
                seed,
                ..SimulationConfig::default()
            };
            if let Some(a) = raw.accuracy {
                if let Some(p) = a.points {
                    config.accuracy.points = p;
                }
                if let Some(p) = a.pairs {
                    config.accuracy.pairs = pairs(p);
                }
                if let Some(p) = a.poses {
                    config.accuracy.selection = poses(p, None);
                }
            }
            config
                .validate()
                .map_err(|e| anyhow::anyhow!("{}: {e}", source.label))?;
            Study::Simulate(config)
        };
        Ok(Self {
            nominal_path,
            truth_path,
            output,
            study,
        })
    }
}

impl StudyJob {
    /// A one-line description for `par4 check`.
    pub fn summary(&self) -> String {
        let (kind, runs, seed, scenario, formulation, start) = match &self.study {
            Study::Simulate(c) => (
                "simulate",
                c.runs,
                c.seed,
                &c.scenario,
                c.identify.formulation,
                c.identify.start,
            ),
            Study::Validate(c) => (
                "validate",
                c.runs,
                c.seed,
                &c.scenario,
                c.identify.formulation,
                c.identify.start,
            ),
        };
        let mode = match (formulation, start) {
            (Formulation::Ikm, _) => "ikm",
            (Formulation::Positions, _) => "positions",
            (Formulation::Distances, par4_identify::Start::Inverse) => {
                "distances, start inverse (two stages)"
            }
            (Formulation::Distances, par4_identify::Start::Nominal) => "distances, start nominal",
        };
        format!(
            "kind {kind}, {runs} runs from seed {seed}, mode {mode}, {} points, tracker sigma {} mm, repeatability {} mm, output {}",
            scenario.plan.points,
            scenario.noise.tracker_sigma_mm,
            scenario.noise.repeatability_mm,
            self.output.display()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::Scratch;
    use super::*;

    #[test]
    fn the_kind_picks_the_study_and_its_own_tables() {
        let s = Scratch::new();
        let Study::Simulate(simulate) = s.study("kind = \"simulate\"\n").study else {
            panic!("kind = \"simulate\" gives a simulation");
        };
        assert_eq!(simulate.scenario.noise.repeatability_mm, 0.0);
        let Study::Validate(validate) = s.study("kind = \"validate\"\n").study else {
            panic!("kind = \"validate\" gives a validation");
        };
        // The paper's validations are measured on a robot with its repeatability.
        assert!(validate.scenario.noise.repeatability_mm > 0.0);

        let e = s.error("kind = \"simulate\"\n[validation]\nline_points = 5\n");
        assert!(
            e.contains("calib.toml:2: `[validation]` belongs to validate jobs"),
            "{e}"
        );
        let e = s.error("kind = \"validate\"\n[accuracy]\npoints = 5\n");
        assert!(
            e.ends_with(
                "calib.toml: `[accuracy]` belongs to simulate jobs; a validate job has `[validation]`"
            ),
            "{e}"
        );
    }
}
