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
//!                                        #   tilt_deg = 0.0, h_mm = 1.5 }  (motor-axis tilts,
//!                                        #   opposite alike; h_mm default length_mm)
//! [plan]
//! points = 120, pairs = "consecutive" | "all", poses = "boundary" | "uniform",
//! boundary_fraction = 0.2, joint_limit_deg = 45, max_parallel_condition = 50,
//! min_serial_margin = 0.2
//! design = "random" | "boundary" | "plan"  # instead of `poses`: a design made on the nominal
//! criterion = "D", candidates = 5000, seed = 1   # design = "plan" only: the plan job's keys
//! [plan.prior]                           # design = "plan" only, as the plan job's `[prior]`
//! length_mm = 3.0, angle_deg = 0.3, h_mm = 1.5, samples = 16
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
    NoiseModel, PairMode, PlannerSettings, PoseDesign, PoseSelection, RandomErrors,
    SimulationConfig, TrueGeometry, ValidationConfig,
};
use serde::Deserialize;
use toml::Spanned;

use super::loss::{RawLoss, loss_option};
use super::plan::{RawCriterion, RawPrior, criterion, planner_count, prior};
use super::settings::{
    RawOutliers, RawSolver, RawStart, SolverSettings, nominal_geometry, outlier_options,
    parameter_selection,
};
use super::source::{Located, Source};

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
    h_mm: Option<f64>,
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
    design: Option<Spanned<RawDesign>>,
    criterion: Option<Spanned<RawCriterion>>,
    candidates: Option<Spanned<i64>>,
    seed: Option<Spanned<i64>>,
    prior: Option<Spanned<RawPrior>>,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
enum RawDesign {
    Random,
    Boundary,
    Plan,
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

/// The design of `[plan]`: `design` and the keys that go with it, checked against the
/// sampler's `poses` (which it replaces); the planner's keys are taken out of `plan`.
fn design(plan: &mut RawPlan, source: &Source) -> anyhow::Result<PoseDesign> {
    let planner_keys = [
        plan.criterion.as_ref().map(|v| ("criterion", v.span())),
        plan.candidates.as_ref().map(|v| ("candidates", v.span())),
        plan.seed.as_ref().map(|v| ("seed", v.span())),
        plan.prior.as_ref().map(|v| ("prior", v.span())),
    ];
    let Some(design) = &plan.design else {
        if let Some((key, span)) = planner_keys.into_iter().flatten().next() {
            return Err(source.at(
                span,
                format!("`plan.{key}` is a planner setting: it needs `design = \"plan\"`"),
            ));
        }
        return Ok(PoseDesign::Sampled);
    };
    let span = design.span();
    let design = *design.get_ref();
    if plan.poses.is_some() {
        return Err(source.at(
            span,
            "`plan.design` and `plan.poses` both say where the poses are: `poses` chooses the \
             sampler's band (poses the true robot is known to reach), `design` a design made on \
             the nominal; keep one",
        ));
    }
    if design != RawDesign::Boundary && plan.boundary_fraction.is_some() {
        return Err(source.at(
            span,
            "`plan.boundary_fraction` is the band of `poses = \"boundary\"` or \
             `design = \"boundary\"`, not of this design",
        ));
    }
    if design != RawDesign::Plan
        && let Some((key, span)) = planner_keys.into_iter().flatten().next()
    {
        return Err(source.at(
            span,
            format!("`plan.{key}` is a planner setting: it needs `design = \"plan\"`"),
        ));
    }
    Ok(match design {
        RawDesign::Random => PoseDesign::Random,
        RawDesign::Boundary => PoseDesign::Boundary {
            outer_fraction: plan.boundary_fraction.take().unwrap_or(0.2),
        },
        RawDesign::Plan => {
            let mut settings = PlannerSettings {
                criterion: criterion(plan.criterion.take().map(Spanned::into_inner)),
                prior: prior(plan.prior.take().map(Spanned::into_inner)),
                ..PlannerSettings::default()
            };
            if let Some(c) = &plan.candidates {
                settings.candidates = planner_count(c, "plan.candidates", 2, source)?;
            }
            if let Some(s) = &plan.seed {
                settings.seed = planner_count(s, "plan.seed", 0, source)? as u64;
            }
            PoseDesign::Plan(settings)
        }
    })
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
                h_mm: r.h_mm,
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
        if let Some(mut plan) = raw.plan {
            scenario.design = design(&mut plan, source)?;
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
            if scenario.design != PoseDesign::Sampled {
                anyhow::bail!(
                    "{}: `plan.design` belongs to simulate jobs; a validate job samples its poses",
                    source.label
                );
            }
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
            "kind {kind}, {runs} runs from seed {seed}, mode {mode}, {} points (design {}), tracker sigma {} mm, repeatability {} mm, output {}",
            scenario.plan.points,
            scenario.design.name(),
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

    #[test]
    fn the_design_keys_reach_the_config_and_contradictions_are_refused() {
        let s = Scratch::new();
        let design = |text: &str| {
            let Study::Simulate(c) = s
                .study(&format!("kind = \"simulate\"\n[plan]\n{text}\n"))
                .study
            else {
                panic!("a simulate job");
            };
            c.scenario.design
        };
        assert_eq!(design("poses = \"uniform\""), PoseDesign::Sampled);
        assert_eq!(design("design = \"random\""), PoseDesign::Random);
        assert_eq!(
            design("design = \"boundary\"\nboundary_fraction = 0.3"),
            PoseDesign::Boundary {
                outer_fraction: 0.3
            }
        );
        let PoseDesign::Plan(settings) = design(
            "design = \"plan\"\ncriterion = \"A\"\ncandidates = 900\nseed = 5\n\
             [plan.prior]\nh_mm = 0.5",
        ) else {
            panic!("design = \"plan\" gives a plan");
        };
        assert_eq!(settings.criterion, par4_sim::plan::Criterion::A);
        assert_eq!((settings.candidates, settings.seed), (900, 5));
        assert_eq!(settings.prior.h_mm, 0.5);
        assert_eq!(settings.prior.length_mm, 3.0);
        for (text, expected) in [
            (
                "design = \"random\"\nposes = \"boundary\"",
                "calib.toml:3: `plan.design` and `plan.poses` both say where the poses are",
            ),
            (
                "design = \"random\"\nboundary_fraction = 0.3",
                "`plan.boundary_fraction` is the band of",
            ),
            (
                "design = \"boundary\"\ncriterion = \"D\"",
                "calib.toml:4: `plan.criterion` is a planner setting: it needs `design = \"plan\"`",
            ),
            ("candidates = 100", "`plan.candidates` is a planner setting"),
            ("design = \"planned\"", "unknown variant `planned`"),
            (
                "design = \"plan\"\ncandidates = 10",
                "invalid simulation setting `design.candidates` = 10",
            ),
        ] {
            let e = s.error(&format!("kind = \"simulate\"\n[plan]\n{text}\n"));
            assert!(e.contains(expected), "{text}: {e}");
        }
        let e = s.error("kind = \"validate\"\n[plan]\ndesign = \"random\"\n");
        assert!(e.contains("`plan.design` belongs to simulate jobs"), "{e}");
    }
}
