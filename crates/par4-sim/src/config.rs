//! Typed configurations of the studies. The CLI parses its TOML jobs into these; every
//! `Default` reproduces the paper's simulation (section IV-D) and validation (IV-E.3).

use par4_identify::{IdentifyOptions, PairSelection, ParameterSelection};
use par4_model::{Geometry, PARAMETER_COUNT, WorkspaceLimits};

use crate::{PoseDesign, SimError};

/// Tracker noise of the paper: Gaussian, sigma 0.015/sqrt(3) mm on each coordinate, so that
/// the expected norm of the 3-D error is about the tracker's 15 um accuracy.
pub const PAPER_TRACKER_SIGMA_MM: f64 = 0.015 / 1.732_050_807_568_877_2;

/// Robot repeatability of the paper's second simulation: uniform on each coordinate with this
/// half-width, so that the error vector stays within the 0.4 mm sphere of the repeatability
/// test (0.4/sqrt(3) * sqrt(3) = 0.4).
pub const PAPER_REPEATABILITY_MM: f64 = 0.4 / 1.732_050_807_568_877_2;

/// The simulated errors of Table I, as a 29-vector in the order of
/// [`par4_model::PARAMETER_NAMES`] (mm, rad). P0 and the four alpha have no error.
pub fn table1_errors() -> [f64; PARAMETER_COUNT] {
    let deg = f64::to_radians;
    // Per chain: xp, yp, zp, alpha, q_offset, arm, forearm.
    let chains: [[f64; 7]; 4] = [
        [0.0, 0.0, 0.0, 0.0, deg(-0.1), 2.0, -1.0],
        [-1.0, -3.0, 2.0, 0.0, deg(0.2), 3.0, 1.0],
        [-2.0, -3.0, -1.0, 0.0, deg(-0.3), 3.0, 1.0],
        [-2.0, 1.0, 3.0, 0.0, deg(0.1), -1.0, -3.0],
    ];
    let mut k = [0.0; PARAMETER_COUNT];
    for (i, chain) in chains.iter().enumerate() {
        k[7 * i..7 * i + 7].copy_from_slice(chain);
    }
    k[PARAMETER_COUNT - 1] = 1.0;
    k
}

/// The nominal Par4 plus the errors of Table I.
pub fn table1_true_geometry() -> Geometry {
    let errors = table1_errors();
    let mut geometry = Geometry::par4_nominal();
    for (i, chain) in geometry.chains.iter_mut().enumerate() {
        let e = &errors[7 * i..7 * i + 7];
        chain.xp += e[0];
        chain.yp += e[1];
        chain.zp += e[2];
        chain.alpha += e[3];
        chain.q_offset += e[4];
        chain.arm += e[5];
        chain.forearm += e[6];
    }
    geometry.h += errors[PARAMETER_COUNT - 1];
    geometry
}

/// Where the true robot comes from.
#[derive(Debug, Clone, PartialEq)]
#[allow(
    clippy::large_enum_variant,
    reason = "one value per study; a Geometry (264 bytes with the tilts) is cheap to move"
)]
pub enum TrueGeometry {
    /// The same true geometry in every run: Table I by default, or a file the CLI loaded.
    Fixed(Geometry),
    /// A new error vector dK drawn in every run.
    Random(RandomErrors),
}

impl Default for TrueGeometry {
    fn default() -> Self {
        Self::Fixed(table1_true_geometry())
    }
}

/// Random errors dK, uniform in [-size, size] on each chosen parameter, independently.
#[derive(Debug, Clone, PartialEq)]
pub struct RandomErrors {
    /// Half-width for length parameters (mm).
    pub length_mm: f64,
    /// Half-width for angle parameters (deg).
    pub angle_deg: f64,
    /// The parameters that receive an error; the others keep their nominal value.
    pub parameters: ParameterSelection,
    /// Half-width for the tilts of the motor axes (deg; 0, the default, for the paper's
    /// model): beta_0 = beta_2 and beta_1 = beta_3 drawn uniform in [-tilt, tilt], opposite
    /// chains tilted alike as in the reference data, so the tilts have no rigid part.
    pub tilt_deg: f64,
    /// Half-width for the plate offset h (mm); None: `length_mm`, as every length. The
    /// planner's prior ([`crate::plan::PlanPrior`]) gives h a half-width of its own.
    pub h_mm: Option<f64>,
}

impl Default for RandomErrors {
    /// Sizes of the order of Table I (lengths up to 3 mm, angles up to 0.3 deg) on the paper's
    /// 22 identified parameters.
    fn default() -> Self {
        Self {
            length_mm: 3.0,
            angle_deg: 0.3,
            parameters: ParameterSelection::paper_default(),
            tilt_deg: 0.0,
            h_mm: None,
        }
    }
}

/// Which pairs of points give the distances of eq. 19.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PairMode {
    /// (2k, 2k+1): N points give N/2 distances (the paper: 120 points, 60 distances).
    #[default]
    Consecutive,
    /// Every pair: N points give N (N - 1) / 2 distances.
    All,
}

impl PairMode {
    /// The pair rule of par4-identify.
    pub fn selection(self) -> PairSelection {
        match self {
            Self::Consecutive => PairSelection::Consecutive,
            Self::All => PairSelection::All,
        }
    }

    /// The number of distances for `points` points (0 when the mode cannot pair them).
    pub fn pair_count(self, points: usize) -> usize {
        match self {
            Self::Consecutive if points.is_multiple_of(2) => points / 2,
            Self::Consecutive => 0,
            Self::All => points * points.saturating_sub(1) / 2,
        }
    }
}

/// How commanded poses are spread over the usable workspace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseSelection {
    /// The paper's "near the boundary of the workspace": a pose is kept only when at least one
    /// joint lies in the outer `outer_fraction` of its half-range, i.e. when
    /// max_i |2 q_i - (q_max + q_min)| / (q_max - q_min) >= 1 - outer_fraction.
    /// With +-45 deg limits and 0.2, some joint is beyond +-36 deg.
    Boundary {
        /// The band, in (0, 1]; 1 keeps every pose (the uniform mode).
        outer_fraction: f64,
    },
    /// Uniform in (X, Y, Z, theta) over the usable workspace.
    Uniform,
}

impl Default for PoseSelection {
    fn default() -> Self {
        Self::Boundary {
            outer_fraction: 0.2,
        }
    }
}

/// The box from which candidate poses are drawn uniformly before the workspace test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseBox {
    /// X range (mm).
    pub x_mm: [f64; 2],
    /// Y range (mm).
    pub y_mm: [f64; 2],
    /// Z range (mm).
    pub z_mm: [f64; 2],
    /// Plate rotation range (deg).
    pub theta_deg: [f64; 2],
}

impl Default for PoseBox {
    /// A box around the usable workspace of the nominal Par4 with +-45 deg joints, with margin
    /// (a test checks that no usable pose lies outside it), and the plate's natural rotation
    /// range of +-45 deg.
    fn default() -> Self {
        Self {
            x_mm: [-450.0, 450.0],
            y_mm: [-500.0, 400.0],
            z_mm: [-700.0, 0.0],
            theta_deg: [-45.0, 45.0],
        }
    }
}

/// The pose sampler: a candidate is drawn uniformly in `bounds` and kept when it is in the
/// usable workspace of every geometry involved and passes `selection`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSampling {
    /// Boundary band or uniform.
    pub selection: PoseSelection,
    /// Joint limits and singularity margins (default: +-45 deg, condition <= 50, margin >= 0.2).
    pub limits: WorkspaceLimits,
    /// The candidate box.
    pub bounds: PoseBox,
    /// Candidates drawn per wanted pose before giving up with [`SimError::PoseSampling`].
    pub max_attempts_per_pose: usize,
}

impl Default for PoseSampling {
    fn default() -> Self {
        Self {
            selection: PoseSelection::default(),
            limits: WorkspaceLimits::default(),
            bounds: PoseBox::default(),
            max_attempts_per_pose: 2000,
        }
    }
}

/// The measurement plan of one calibration campaign.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasurementPlan {
    /// Number of measured points (paper: 120).
    pub points: usize,
    /// How they are paired into distances (paper: 60 consecutive pairs).
    pub pairs: PairMode,
    /// Where the poses are.
    pub sampling: PoseSampling,
}

impl Default for MeasurementPlan {
    fn default() -> Self {
        Self {
            points: 120,
            pairs: PairMode::Consecutive,
            sampling: PoseSampling::default(),
        }
    }
}

/// What perturbs a measured point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Tracker noise: Gaussian standard deviation on each tracker coordinate (mm).
    pub tracker_sigma_mm: f64,
    /// Robot repeatability: uniform in [-a, a] on each base-frame coordinate of the reached
    /// point, with this half-width a (mm). 0 disables it.
    pub repeatability_mm: f64,
    /// The fraction of the shots that carry a gross error (a bad shot), in [0, 1): that many
    /// shots, rounded to the nearest whole number and drawn at random, are moved by
    /// `outlier_mm` in a uniformly random direction. 0 disables it.
    pub outlier_fraction: f64,
    /// The size of a gross error (mm): uniform in [min, max].
    pub outlier_mm: [f64; 2],
}

impl Default for NoiseModel {
    /// The paper's first simulation: tracker noise only.
    fn default() -> Self {
        Self {
            tracker_sigma_mm: PAPER_TRACKER_SIGMA_MM,
            repeatability_mm: 0.0,
            outlier_fraction: 0.0,
            outlier_mm: [1.5, 3.0],
        }
    }
}

impl NoiseModel {
    /// The standard deviation of the error on a measured distance, to first order: each of the
    /// two points carries a tracker error of variance sigma^2 and a repeatability error of
    /// variance a^2/3 per coordinate, independent, and only their difference along the line
    /// between the points changes the distance: sqrt(2 sigma^2 + 2 a^2 / 3).
    pub fn distance_sigma_mm(&self) -> f64 {
        let a = self.repeatability_mm;
        (2.0 * self.tracker_sigma_mm.powi(2) + 2.0 * a * a / 3.0).sqrt()
    }

    /// The paper's second simulation: tracker noise and repeatability.
    pub fn paper_with_repeatability() -> Self {
        Self {
            tracker_sigma_mm: PAPER_TRACKER_SIGMA_MM,
            repeatability_mm: PAPER_REPEATABILITY_MM,
            ..Self::default()
        }
    }
}

/// Where the tracker stands: a rotation uniform over SO(3) and the robot origin at a distance
/// drawn uniformly in `distance_mm`, in a uniformly random direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerPlacement {
    /// Range of the distance from the tracker origin to the robot origin (mm).
    pub distance_mm: [f64; 2],
}

impl Default for TrackerPlacement {
    /// Around the paper's 2.5 m.
    fn default() -> Self {
        Self {
            distance_mm: [2000.0, 3000.0],
        }
    }
}

/// One calibration campaign: the robot, the plan, the noise and the tracker.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The geometry the controller believes in and the identification starts from.
    pub nominal: Geometry,
    /// The geometry of the simulated robot.
    pub true_geometry: TrueGeometry,
    /// Points, pairs and poses.
    pub plan: MeasurementPlan,
    /// Measurement noise.
    pub noise: NoiseModel,
    /// Tracker frame.
    pub tracker: TrackerPlacement,
    /// Where the commanded poses come from (default: the sampler of `plan.sampling`).
    pub design: PoseDesign,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            nominal: Geometry::par4_nominal(),
            true_geometry: TrueGeometry::default(),
            plan: MeasurementPlan::default(),
            noise: NoiseModel::default(),
            tracker: TrackerPlacement::default(),
            design: PoseDesign::default(),
        }
    }
}

/// The noise-free check of the identified model against the true robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccuracyCheck {
    /// Fresh poses (joints from the nominal IKM, like the calibration poses).
    pub points: usize,
    /// How they are paired into distances.
    pub pairs: PairMode,
    /// Where they are (the sampler's limits and box are those of the plan).
    pub selection: PoseSelection,
}

impl Default for AccuracyCheck {
    /// 120 poses spread uniformly, all pairs: accuracy over the whole workspace, not only where
    /// the calibration looked.
    fn default() -> Self {
        Self {
            points: 120,
            pairs: PairMode::All,
            selection: PoseSelection::Uniform,
        }
    }
}

/// A Monte Carlo simulation of the calibration (Table I, Fig. 7).
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationConfig {
    /// The campaign of each run.
    pub scenario: Scenario,
    /// The identification of each run (default: the paper's 22 parameters, fitted to the
    /// distances of eq. 19; `identify.formulation` says which residuals it fits).
    pub identify: IdentifyOptions,
    /// The noise-free accuracy check after calibration.
    pub accuracy: AccuracyCheck,
    /// Number of runs.
    pub runs: usize,
    /// Master seed; run r uses the stream seeded by [`crate::run_seed`] (seed, r).
    pub seed: u64,
}

impl Default for SimulationConfig {
    /// Table I: its errors, 120 points near the boundary, 60 consecutive pairs, Gaussian
    /// tracker noise 0.015/sqrt(3) mm, no repeatability, 200 runs.
    fn default() -> Self {
        Self {
            scenario: Scenario::default(),
            identify: IdentifyOptions::default(),
            accuracy: AccuracyCheck::default(),
            runs: 200,
            seed: 1,
        }
    }
}

impl SimulationConfig {
    /// The paper's first simulation (the default).
    pub fn table1() -> Self {
        Self::default()
    }

    /// The paper's second simulation: Table I with repeatability 0.4/sqrt(3) mm as well.
    pub fn table1_repeatability() -> Self {
        let mut config = Self::default();
        config.scenario.noise = NoiseModel::paper_with_repeatability();
        config
    }
}

/// The rotation test: B'0 held at the workspace centre while theta sweeps a range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotationTest {
    /// Sweep range (deg).
    pub theta_deg: [f64; 2],
    /// Number of poses, ends included.
    pub steps: usize,
}

impl Default for RotationTest {
    /// -45 to 45 deg in 5 deg steps.
    fn default() -> Self {
        Self {
            theta_deg: [-45.0, 45.0],
            steps: 19,
        }
    }
}

/// The straightness tests of Table III: software lines through the workspace centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineTests {
    /// Requested lengths along x0, y0 and z0 (mm), centred on the workspace centre.
    pub length_mm: [f64; 3],
    /// Points per line, spread evenly over the clipped line, ends included.
    pub points: usize,
    /// Resolution of the scans that find the workspace centre and clip a line to the usable
    /// workspace (mm, at least 0.01).
    pub scan_step_mm: f64,
}

impl Default for LineTests {
    /// The paper's 800, 800 and 500 mm, 41 points, clipped to 1 mm.
    fn default() -> Self {
        Self {
            length_mm: [800.0, 800.0, 500.0],
            points: 41,
            scan_step_mm: 1.0,
        }
    }
}

/// The absolute-accuracy test of Table IV.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AbsoluteAccuracyTest {
    /// Fresh validation poses.
    pub points: usize,
    /// Where they are.
    pub selection: PoseSelection,
}

impl Default for AbsoluteAccuracyTest {
    /// 100 poses spread uniformly over the usable workspace.
    fn default() -> Self {
        Self {
            points: 100,
            selection: PoseSelection::Uniform,
        }
    }
}

/// The three validations of section IV-E.3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationTests {
    /// Rotation drift.
    pub rotation: RotationTest,
    /// Straightness.
    pub lines: LineTests,
    /// Absolute accuracy.
    pub accuracy: AbsoluteAccuracyTest,
    /// Noise on the validation measurements (default: tracker noise and repeatability).
    pub noise: NoiseModel,
}

impl Default for ValidationTests {
    fn default() -> Self {
        Self {
            rotation: RotationTest::default(),
            lines: LineTests::default(),
            accuracy: AbsoluteAccuracyTest::default(),
            noise: NoiseModel::paper_with_repeatability(),
        }
    }
}

/// A Monte Carlo of calibrate-then-validate: each run simulates a campaign, identifies, and
/// runs the three validations before (nominal IKM) and after (identified IKM) calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidationConfig {
    /// The calibration campaign of each run.
    pub scenario: Scenario,
    /// Its identification (`identify.formulation` says which residuals it fits).
    pub identify: IdentifyOptions,
    /// The validation tests.
    pub tests: ValidationTests,
    /// Number of runs.
    pub runs: usize,
    /// Master seed.
    pub seed: u64,
}

impl Default for ValidationConfig {
    /// The paper's experimental situation simulated: Table I errors, calibration with tracker
    /// noise and repeatability 0.4/sqrt(3) mm, validation measurements with the same, 200 runs.
    fn default() -> Self {
        Self {
            scenario: Scenario {
                noise: NoiseModel::paper_with_repeatability(),
                ..Scenario::default()
            },
            identify: IdentifyOptions::default(),
            tests: ValidationTests::default(),
            runs: 200,
            seed: 1,
        }
    }
}

fn finite_at_least(name: &'static str, value: f64, min: f64) -> Result<(), SimError> {
    if value.is_finite() && value >= min {
        Ok(())
    } else {
        Err(SimError::InvalidSetting {
            name,
            value,
            expected: "a finite number, not below the minimum (0 unless stated)",
        })
    }
}

fn range(name: &'static str, r: [f64; 2]) -> Result<(), SimError> {
    if r[0].is_finite() && r[1].is_finite() && r[0] < r[1] {
        Ok(())
    } else {
        Err(SimError::InvalidSetting {
            name,
            value: r[1] - r[0],
            expected: "a finite range [min, max] with min < max (the value is max - min)",
        })
    }
}

fn count_at_least(name: &'static str, value: usize, min: usize) -> Result<(), SimError> {
    if value >= min {
        Ok(())
    } else {
        Err(SimError::InvalidSetting {
            name,
            value: value as f64,
            expected: "a larger count (see the documentation of the setting)",
        })
    }
}

impl PoseSelection {
    pub(crate) fn validate(&self, name: &'static str) -> Result<(), SimError> {
        match *self {
            Self::Boundary { outer_fraction }
                if !(outer_fraction > 0.0 && outer_fraction <= 1.0) =>
            {
                Err(SimError::InvalidSetting {
                    name,
                    value: outer_fraction,
                    expected: "an outer fraction in (0, 1]",
                })
            }
            _ => Ok(()),
        }
    }
}

impl PoseSampling {
    pub(crate) fn validate(&self) -> Result<(), SimError> {
        self.selection
            .validate("sampling.selection.outer_fraction")?;
        let l = &self.limits;
        range("sampling.limits.joint", [l.joint_min, l.joint_max])?;
        finite_at_least(
            "sampling.limits.max_parallel_condition",
            l.max_parallel_condition,
            1.0,
        )?;
        if !(l.min_serial_margin.is_finite() && (0.0..1.0).contains(&l.min_serial_margin)) {
            return Err(SimError::InvalidSetting {
                name: "sampling.limits.min_serial_margin",
                value: l.min_serial_margin,
                expected: "a margin in [0, 1)",
            });
        }
        range("sampling.bounds.x_mm", self.bounds.x_mm)?;
        range("sampling.bounds.y_mm", self.bounds.y_mm)?;
        range("sampling.bounds.z_mm", self.bounds.z_mm)?;
        range("sampling.bounds.theta_deg", self.bounds.theta_deg)?;
        count_at_least(
            "sampling.max_attempts_per_pose",
            self.max_attempts_per_pose,
            1,
        )
    }
}

impl NoiseModel {
    pub(crate) fn validate(&self) -> Result<(), SimError> {
        finite_at_least("noise.tracker_sigma_mm", self.tracker_sigma_mm, 0.0)?;
        finite_at_least("noise.repeatability_mm", self.repeatability_mm, 0.0)?;
        if !(0.0..1.0).contains(&self.outlier_fraction) {
            return Err(SimError::InvalidSetting {
                name: "noise.outlier_fraction",
                value: self.outlier_fraction,
                expected: "a fraction in [0, 1)",
            });
        }
        let [lo, hi] = self.outlier_mm;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi) {
            return Err(SimError::InvalidSetting {
                name: "noise.outlier_mm",
                value: hi - lo,
                expected: "a finite range [min, max] with 0 <= min <= max (the value is max - min)",
            });
        }
        Ok(())
    }
}

impl Scenario {
    /// Checks every setting, and that the plan gives at least as many distances as
    /// `parameters` to identify (0 checks the settings only).
    pub fn validate(&self, parameters: usize) -> Result<(), SimError> {
        self.nominal.validate()?;
        match &self.true_geometry {
            TrueGeometry::Fixed(g) => g.validate()?,
            TrueGeometry::Random(r) => {
                finite_at_least("true_geometry.length_mm", r.length_mm, 0.0)?;
                finite_at_least("true_geometry.angle_deg", r.angle_deg, 0.0)?;
                finite_at_least("true_geometry.tilt_deg", r.tilt_deg, 0.0)?;
                if let Some(h) = r.h_mm {
                    finite_at_least("true_geometry.h_mm", h, 0.0)?;
                }
            }
        }
        self.plan.sampling.validate()?;
        match &self.design {
            PoseDesign::Boundary { outer_fraction } => PoseSelection::Boundary {
                outer_fraction: *outer_fraction,
            }
            .validate("design.outer_fraction")?,
            PoseDesign::Plan(settings) => {
                count_at_least("design.candidates", settings.candidates, self.plan.points)?;
                for (name, v) in [
                    ("design.prior.length_mm", settings.prior.length_mm),
                    ("design.prior.angle_deg", settings.prior.angle_deg),
                    ("design.prior.h_mm", settings.prior.h_mm),
                ] {
                    finite_at_least(name, v, 0.0)?;
                }
            }
            PoseDesign::Sampled | PoseDesign::Random => {}
        }
        self.noise.validate()?;
        let d = self.tracker.distance_mm;
        if !(d[0].is_finite() && d[1].is_finite() && 0.0 <= d[0] && d[0] <= d[1]) {
            return Err(SimError::InvalidSetting {
                name: "tracker.distance_mm",
                value: d[1] - d[0],
                expected: "a finite range [min, max] with 0 <= min <= max (the value is max - min)",
            });
        }
        count_at_least("plan.points", self.plan.points, 2)?;
        if self.plan.pairs == PairMode::Consecutive && self.plan.points % 2 == 1 {
            return Err(SimError::InvalidSetting {
                name: "plan.points",
                value: self.plan.points as f64,
                expected: "an even number of points for consecutive pairs",
            });
        }
        let pairs = self.plan.pairs.pair_count(self.plan.points);
        if pairs < parameters {
            return Err(SimError::TooFewDistances {
                points: self.plan.points,
                pairs,
                parameters,
            });
        }
        Ok(())
    }
}

/// Checks what par4-identify would otherwise refuse by panicking.
pub(crate) fn validate_identify(options: &IdentifyOptions) -> Result<(), SimError> {
    let s = &options.solver;
    finite_at_least("identify.solver.ftol", s.ftol, 0.0)?;
    finite_at_least("identify.solver.xtol", s.xtol, 0.0)?;
    finite_at_least("identify.solver.gtol", s.gtol, 0.0)?;
    if !(s.step_bound.is_finite() && s.step_bound > 0.0) {
        return Err(SimError::InvalidSetting {
            name: "identify.solver.step_bound",
            value: s.step_bound,
            expected: "a finite positive number",
        });
    }
    if !(0.0..1.0).contains(&s.rank_rcond) {
        return Err(SimError::InvalidSetting {
            name: "identify.solver.rank_rcond",
            value: s.rank_rcond,
            expected: "a relative threshold in [0, 1)",
        });
    }
    Ok(())
}

impl AccuracyCheck {
    pub(crate) fn validate(&self) -> Result<(), SimError> {
        self.selection
            .validate("accuracy.selection.outer_fraction")?;
        count_at_least("accuracy.points", self.points, 2)?;
        if self.pairs.pair_count(self.points) == 0 {
            return Err(SimError::InvalidSetting {
                name: "accuracy.points",
                value: self.points as f64,
                expected: "an even number of points for consecutive pairs",
            });
        }
        Ok(())
    }
}

impl SimulationConfig {
    /// Checks every setting; the simulation calls it before any run.
    pub fn validate(&self) -> Result<(), SimError> {
        validate_identify(&self.identify)?;
        self.scenario.validate(self.identify.selection.len())?;
        self.accuracy.validate()?;
        count_at_least("runs", self.runs, 1)
    }
}

impl ValidationTests {
    pub(crate) fn validate(&self) -> Result<(), SimError> {
        range("tests.rotation.theta_deg", self.rotation.theta_deg)?;
        count_at_least("tests.rotation.steps", self.rotation.steps, 2)?;
        for length in self.lines.length_mm {
            if !(length.is_finite() && length > 0.0) {
                return Err(SimError::InvalidSetting {
                    name: "tests.lines.length_mm",
                    value: length,
                    expected: "a finite positive length",
                });
            }
        }
        count_at_least("tests.lines.points", self.lines.points, 3)?;
        // The scans walk the box at this step: below 0.01 mm they would only cost time.
        if !(self.lines.scan_step_mm.is_finite() && self.lines.scan_step_mm >= 0.01) {
            return Err(SimError::InvalidSetting {
                name: "tests.lines.scan_step_mm",
                value: self.lines.scan_step_mm,
                expected: "a finite step of at least 0.01 mm",
            });
        }
        self.accuracy
            .selection
            .validate("tests.accuracy.selection.outer_fraction")?;
        count_at_least("tests.accuracy.points", self.accuracy.points, 3)?;
        self.noise.validate()
    }
}

impl ValidationConfig {
    /// Checks every setting; the study calls it before any run.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.scenario.design != PoseDesign::Sampled {
            return Err(SimError::InvalidSetting {
                name: "design",
                value: 0.0,
                expected: "the sampler (the default): designs are studied by simulate studies",
            });
        }
        validate_identify(&self.identify)?;
        self.scenario.validate(self.identify.selection.len())?;
        self.tests.validate()?;
        count_at_least("runs", self.runs, 1)
    }
}
