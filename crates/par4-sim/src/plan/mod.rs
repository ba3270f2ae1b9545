//! Planning a calibration campaign before measuring it: which poses to measure, and with
//! consecutive pairs which poses pair up, so that the identification is as precise as it can
//! be for the number of points, with the predicted uncertainty of every parameter.
//!
//! 1. Candidates (`candidates.rs`): poses drawn uniformly in a box and theta range, kept when
//!    the nominal commands them inside the joint limits and singularity margins and when every
//!    one of a few geometries sampled from a prior of geometry errors, driven by the same
//!    joints, reaches a pose inside the margins too: the robot that executes the plan is not
//!    the nominal.
//! 2. Selection (`design.rs`): greedy, then exchange, by the criterion (D, A or the
//!    observability indices O1 to O4 of Sun and Hollerbach), on the information of the measured
//!    points with the tracker frame eliminated, with rank-3 updates.
//! 3. Pairs (`matching.rs`): for consecutive pairs, a matching of the selected poses that
//!    maximises the information of the distances.
//! 4. Prediction: the sandwich covariance of the distance estimate for the plan
//!    ([`par4_identify::predict_distance_uncertainty`]), its efficiency against random
//!    reachable poses, and the predicted position accuracy over the workspace.
//!
//! [`verify_plan`] simulates true robots measured at the plan and reports the errors they
//! achieve beside the predicted ones.

mod candidates;
mod design;
mod matching;
mod verify;

pub use candidates::{Candidate, Candidates, generate_candidates};
pub use verify::{PlanVerification, verify_design, verify_designs, verify_plan};

use nalgebra::DMatrix;
use par4_identify::{ParameterSelection, predict_distance_uncertainty};
use par4_model::{EXTENDED_PARAMETER_COUNT, Geometry, Joints, Pose, WorkspaceLimits};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::{PairMode, PoseBox, SimError};
use design::{FRAME, Information, ROWS};

/// What a plan optimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Criterion {
    /// The determinant of the parameter information (the volume of the confidence
    /// ellipsoid): invariant to the units of the parameters. The default.
    #[default]
    D,
    /// The trace of the scaled covariance (the mean variance of the parameters).
    A,
    /// Sun and Hollerbach's O1: the geometric mean of the singular values over sqrt(m).
    O1,
    /// O2: the inverse condition number sigma_min / sigma_max.
    O2,
    /// O3: the smallest singular value.
    O3,
    /// O4: the noise amplification index sigma_min^2 / sigma_max.
    O4,
}

impl Criterion {
    /// Its name in job files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::D => "D",
            Self::A => "A",
            Self::O1 => "O1",
            Self::O2 => "O2",
            Self::O3 => "O3",
            Self::O4 => "O4",
        }
    }
}

/// The geometry errors a plan must be robust to: uniform half-widths on the identified
/// parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanPrior {
    /// Lengths (mm), except h.
    pub length_mm: f64,
    /// Angles (deg).
    pub angle_deg: f64,
    /// The plate offset h (mm).
    pub h_mm: f64,
    /// Extreme geometries of the prior (vertices of its box) on which every candidate must
    /// stay usable.
    pub samples: usize,
}

impl Default for PlanPrior {
    fn default() -> Self {
        Self {
            length_mm: 3.0,
            angle_deg: 0.3,
            h_mm: 1.5,
            samples: 16,
        }
    }
}

/// Everything a plan is made from.
#[derive(Debug, Clone)]
pub struct PlanConfig {
    /// The geometry the controller commands with and the identification starts from.
    pub nominal: Geometry,
    /// Poses to plan (N).
    pub points: usize,
    /// All pairs, or consecutive pairs matched by the plan (rows 2k and 2k+1).
    pub pairs: PairMode,
    /// What the selection optimises.
    pub criterion: Criterion,
    /// The parameters to identify.
    pub selection: ParameterSelection,
    /// Joint limits and singularity margins.
    pub limits: WorkspaceLimits,
    /// The box and theta range the candidates are drawn in.
    pub bounds: PoseBox,
    /// Candidate poses to choose from.
    pub candidates: usize,
    /// Candidates drawn per wanted candidate before giving up.
    pub max_attempts_per_candidate: usize,
    /// Tracker noise per coordinate (mm).
    pub tracker_sigma_mm: f64,
    /// Geometry errors the plan must be robust to.
    pub prior: PlanPrior,
    /// Seed of the candidates, the prior's geometries and the random designs compared with.
    pub seed: u64,
    /// Joints of a campaign already measured: the plan adds the N most informative poses to it
    /// (with consecutive pairs, its rows pair as 2k, 2k+1 and the new poses among themselves).
    pub existing: Vec<Joints>,
    /// Random designs of the same N the plan is compared with (`efficiency_vs_random`).
    pub random_designs: usize,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            nominal: Geometry::par4_nominal(),
            points: 60,
            pairs: PairMode::All,
            criterion: Criterion::D,
            selection: ParameterSelection::paper_default(),
            limits: WorkspaceLimits::default(),
            bounds: PoseBox::default(),
            candidates: 5000,
            max_attempts_per_candidate: 200,
            tracker_sigma_mm: crate::PAPER_TRACKER_SIGMA_MM,
            prior: PlanPrior::default(),
            seed: 1,
            existing: Vec::new(),
            random_designs: 10,
        }
    }
}

impl PlanConfig {
    /// Checks the values that the plan cannot work with.
    pub fn validate(&self) -> Result<(), SimError> {
        let invalid = |name: &'static str, value: f64, expected: &'static str| {
            Err(SimError::InvalidSetting {
                name,
                value,
                expected,
            })
        };
        if self.points < 2 {
            return invalid("plan.points", self.points as f64, "at least 2");
        }
        if self.pairs == PairMode::Consecutive && self.points % 2 == 1 {
            return invalid(
                "plan.points",
                self.points as f64,
                "even with consecutive pairs",
            );
        }
        if self.existing.len() % 2 == 1 && self.pairs == PairMode::Consecutive {
            return invalid(
                "plan.existing",
                self.existing.len() as f64,
                "an even number of rows with consecutive pairs",
            );
        }
        if self.candidates < self.points {
            return invalid(
                "plan.candidates",
                self.candidates as f64,
                "at least the number of points",
            );
        }
        if !(self.tracker_sigma_mm > 0.0 && self.tracker_sigma_mm.is_finite()) {
            return invalid("plan.tracker_sigma_mm", self.tracker_sigma_mm, "positive");
        }
        for (name, v) in [
            ("prior.length_mm", self.prior.length_mm),
            ("prior.angle_deg", self.prior.angle_deg),
            ("prior.h_mm", self.prior.h_mm),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return invalid(name, v, "finite and >= 0");
            }
        }
        let pairs = self.pairs.pair_count(self.points + self.existing.len());
        if pairs < self.selection.len() {
            return Err(SimError::TooFewDistances {
                points: self.points + self.existing.len(),
                pairs,
                parameters: self.selection.len(),
            });
        }
        Ok(())
    }
}

/// A planned campaign.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The poses to measure, in the order to measure them (with consecutive pairs, rows 2k and
    /// 2k+1 form a pair).
    pub poses: Vec<Pose>,
    /// Their joint commands under the nominal.
    pub joints: Vec<Joints>,
    /// The predicted standard deviation of every selected parameter (mm, rad) for the
    /// campaign the plan completes (with `existing`), from the sandwich covariance.
    pub predicted_std: Vec<f64>,
    /// The predicted covariance (mm, rad).
    pub covariance: Vec<Vec<f64>>,
    /// The criterion's value for the plan (larger is better; see [`Criterion`]).
    pub criterion_value: f64,
    /// (det Cov_random / det Cov_plan)^(1/n), the median over the random designs.
    pub efficiency_vs_random: f64,
    /// The predicted standard deviation of every parameter with random reachable poses of the
    /// same N (median over the random designs).
    pub random_predicted_std: Vec<f64>,
    /// Candidates generated, and candidates drawn to find them.
    pub candidate_count: usize,
    /// Candidate poses drawn.
    pub candidate_attempts: usize,
}

/// With consecutive pairs, the pool the pairs are chosen from holds this many times N of the
/// most informative poses: the distance between two poses informs along one direction only,
/// so which poses are worth measuring depends on their partners.
const CONSECUTIVE_POOL_FACTOR: usize = 3;

/// The scaled information of every candidate and their scaled position sensitivities.
struct Scaled {
    info: Information,
    sensitivities: Vec<Vec<f64>>,
}

fn scaled_information(candidates: &[Candidate], selection: &ParameterSelection) -> Scaled {
    let n = selection.len();
    let p = n + FRAME;
    let columns = selection.indices();
    let mut scale = vec![0.0; n];
    for c in candidates {
        for r in 0..3 {
            for (j, &col) in columns.iter().enumerate() {
                scale[j] += c.sensitivity[r][col].powi(2);
            }
        }
    }
    let count = candidates.len().max(1) as f64;
    let scale: Vec<f64> = scale
        .iter()
        .map(|s| {
            let s = (s / count).sqrt();
            if s > 0.0 { s } else { 1.0 }
        })
        .collect();
    let mut rows = Vec::with_capacity(candidates.len());
    let mut sensitivities = Vec::with_capacity(candidates.len());
    for c in candidates {
        let pos = c.pose.position();
        let mut a = vec![0.0; ROWS * p];
        let mut s = vec![0.0; 3 * n];
        for r in 0..3 {
            for (j, &col) in columns.iter().enumerate() {
                a[r * p + j] = c.sensitivity[r][col] / scale[j];
                s[r * n + j] = a[r * p + j];
            }
        }
        // An unknown small rotation w and translation t of the frame move the point by
        // w x p + t = -[p]x w + t. Positions in metres keep the columns near unit scale.
        let (x, y, z) = (pos[0] * 1e-3, pos[1] * 1e-3, pos[2] * 1e-3);
        let skew = [[0.0, z, -y], [-z, 0.0, x], [y, -x, 0.0]];
        for r in 0..3 {
            for k in 0..3 {
                a[r * p + n + k] = skew[r][k];
            }
            a[r * p + n + 3 + r] = 1.0;
        }
        rows.push(a);
        sensitivities.push(s);
    }
    Scaled {
        info: Information { p, n, rows },
        sensitivities,
    }
}

/// The pairs of a campaign of `count` rows.
fn pairs_of(mode: PairMode, count: usize) -> Vec<(usize, usize)> {
    match mode {
        PairMode::All => (0..count)
            .flat_map(|a| (a + 1..count).map(move |b| (a, b)))
            .collect(),
        PairMode::Consecutive => (0..count / 2).map(|k| (2 * k, 2 * k + 1)).collect(),
    }
}

/// The predicted covariance of a campaign of candidate rows (the existing rows first), paired
/// by `mode`.
fn predict(
    config: &PlanConfig,
    rows: &[&Candidate],
    mode: PairMode,
) -> Result<par4_identify::Uncertainty, SimError> {
    let joints: Vec<Joints> = rows.iter().map(|c| c.joints).collect();
    let poses: Vec<Pose> = rows.iter().map(|c| c.pose).collect();
    predict_distance_uncertainty(
        &config.nominal,
        &config.selection,
        &joints,
        &poses,
        &pairs_of(mode, rows.len()),
        config.tracker_sigma_mm,
    )
    .map_err(|source| SimError::Identify { run: 0, source })
}

fn log_det(covariance: &[Vec<f64>]) -> f64 {
    let n = covariance.len();
    let m = DMatrix::from_fn(n, n, |i, j| covariance[i][j]);
    match m.cholesky() {
        Some(c) => 2.0 * c.l().diagonal().iter().map(|v| v.ln()).sum::<f64>(),
        None => f64::INFINITY,
    }
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Plans a campaign: candidates, selection, pairs and prediction (see the module
/// documentation).
pub fn plan(config: &PlanConfig) -> Result<Plan, SimError> {
    config.validate()?;
    let generated = generate_candidates(config)?;
    let existing = candidates::existing_rows(config)?;
    plan_from_candidates(config, &generated.candidates, &existing, generated.attempts)
}

/// The selection step alone: the indices into `candidates` of the `config.points` poses the
/// criterion chooses (greedy and exchange), in the order chosen, for a campaign with no
/// existing rows (the benchmark `plan/select_5000_120` times this).
pub fn select_poses(config: &PlanConfig, candidates: &[Candidate]) -> Vec<usize> {
    let scaled = scaled_information(candidates, &config.selection);
    design::select(&scaled.info, &[], config.points, config.criterion)
}

/// `config.points` random reachable poses of the nominal (uniform in the box, inside the
/// limits and margins, no robustness to the prior: what a campaign without a plan measures),
/// in drawn order, from `seed`.
pub fn random_reachable_joints(config: &PlanConfig, seed: u64) -> Result<Vec<Joints>, SimError> {
    let random = PlanConfig {
        candidates: config.points,
        prior: PlanPrior {
            samples: 0,
            ..config.prior
        },
        seed,
        ..config.clone()
    };
    Ok(generate_candidates(&random)?
        .candidates
        .iter()
        .map(|c| c.joints)
        .collect())
}

/// [`plan`] from candidates already generated (and the rows of `existing`, as candidates).
pub fn plan_from_candidates(
    config: &PlanConfig,
    candidates: &[Candidate],
    existing: &[Candidate],
    attempts: usize,
) -> Result<Plan, SimError> {
    let n = config.selection.len();
    // The existing rows go first, so their indices are 0..existing.len().
    let all: Vec<Candidate> = existing.iter().chain(candidates).copied().collect();
    let scaled = scaled_information(&all, &config.selection);
    let base: Vec<usize> = (0..existing.len()).collect();
    let order: Vec<usize> = match config.pairs {
        PairMode::All => design::select(&scaled.info, &base, config.points, config.criterion),
        PairMode::Consecutive => {
            let positions: Vec<[f64; 3]> = all.iter().map(|c| c.pose.position()).collect();
            let mut measured = DMatrix::<f64>::zeros(n, n);
            for k in 0..existing.len() / 2 {
                let g = nalgebra::DVector::from_vec(matching::pair_row(
                    &positions,
                    &scaled.sensitivities,
                    n,
                    2 * k,
                    2 * k + 1,
                ));
                measured += &g * g.transpose();
            }
            // The pairs are chosen among a pool of the most informative poses, larger than
            // N, so that the matching also decides which poses are measured.
            let pool_size = (CONSECUTIVE_POOL_FACTOR * config.points).min(candidates.len());
            let pool = design::select(&scaled.info, &base, pool_size, config.criterion);
            matching::match_pairs(
                &positions,
                &scaled.sensitivities,
                n,
                &measured,
                &pool,
                config.points / 2,
            )
            .into_iter()
            .flat_map(|(a, b)| [a, b])
            .collect()
        }
    };
    let rows: Vec<&Candidate> = base.iter().chain(&order).map(|&k| &all[k]).collect();
    let predicted = predict(config, &rows, config.pairs)?;
    let information = design::parameter_information(
        &scaled.info,
        &base.iter().chain(&order).copied().collect::<Vec<_>>(),
    );
    let criterion_value =
        design::criterion_value(&information, config.criterion, rows.len() * ROWS);
    // Random reachable designs of the same N, from the same candidates, in drawn order.
    let mut rng = ChaCha8Rng::seed_from_u64(crate::run_seed(config.seed, usize::MAX));
    let plan_log_det = log_det(&predicted.covariance);
    let mut ratios = Vec::new();
    let mut random_std: Vec<Vec<f64>> = vec![Vec::new(); n];
    for _ in 0..config.random_designs {
        let mut indices: Vec<usize> = (existing.len()..all.len()).collect();
        indices.shuffle(&mut rng);
        indices.truncate(config.points);
        let rows: Vec<&Candidate> = base.iter().chain(&indices).map(|&k| &all[k]).collect();
        let Ok(random) = predict(config, &rows, config.pairs) else {
            continue;
        };
        ratios.push(((log_det(&random.covariance) - plan_log_det) / n as f64).exp());
        for (j, s) in random.std.iter().enumerate() {
            random_std[j].push(*s);
        }
    }
    let efficiency_vs_random = median(&mut ratios);
    let random_predicted_std = random_std.iter_mut().map(|v| median(v)).collect();
    Ok(Plan {
        poses: order.iter().map(|&k| all[k].pose).collect(),
        joints: order.iter().map(|&k| all[k].joints).collect(),
        predicted_std: predicted.std.clone(),
        covariance: predicted.covariance.clone(),
        criterion_value,
        efficiency_vs_random,
        random_predicted_std,
        candidate_count: candidates.len(),
        candidate_attempts: attempts,
    })
}

/// The predicted standard deviation (mm) of the plate point after calibration at each of
/// `poses` (poses the nominal cannot reach give NaN): sqrt(tr(S Cov S^T)) with S the position
/// sensitivity over the selected parameters at the nominal.
pub fn predicted_position_std(
    nominal: &Geometry,
    selection: &ParameterSelection,
    covariance: &[Vec<f64>],
    poses: &[Pose],
) -> Vec<f64> {
    let model = nominal.kinematics();
    let columns = selection.indices();
    poses
        .iter()
        .map(|pose| {
            let Ok(q) = model.ikm(pose) else {
                return f64::NAN;
            };
            // Over the extended vector, so that a selection with tilts (a tied pair moves two
            // entries at once) is as welcome as the paper's.
            let mut s = [[0.0; EXTENDED_PARAMETER_COUNT]; 4];
            if model
                .pose_sensitivity_extended_into(pose, &q, &mut s)
                .is_err()
            {
                return f64::NAN;
            }
            let mut variance = 0.0;
            for row in s.iter().take(3) {
                let along: Vec<f64> = columns
                    .iter()
                    .enumerate()
                    .map(|(a, &i)| row[i] + selection.tied_index(a).map_or(0.0, |t| row[t]))
                    .collect();
                for (a, &sa) in along.iter().enumerate() {
                    for (b, &sb) in along.iter().enumerate() {
                        variance += sa * covariance[a][b] * sb;
                    }
                }
            }
            variance.max(0.0).sqrt()
        })
        .collect()
}

/// The predicted position accuracy on a horizontal slice: [`predicted_position_std`] on a
/// grid of `steps` x `steps` points over `x_mm` and `y_mm` at height `z_mm` and theta 0.
#[derive(Debug, Clone, PartialEq)]
pub struct AccuracyMap {
    /// Grid abscissae (mm).
    pub xs: Vec<f64>,
    /// Grid ordinates (mm).
    pub ys: Vec<f64>,
    /// The slice's height (mm).
    pub z_mm: f64,
    /// `values[iy][ix]`: the predicted std of the plate point (mm); NaN where the geometry
    /// cannot reach the point inside `limits`.
    pub values: Vec<Vec<f64>>,
}

impl AccuracyMap {
    /// The largest and the median value over the reachable points.
    pub fn max_and_median(&self) -> (f64, f64) {
        let finite: Vec<f64> = self
            .values
            .iter()
            .flatten()
            .copied()
            .filter(|v| v.is_finite())
            .collect();
        (
            finite.iter().copied().fold(f64::NAN, f64::max),
            crate::percentile(&finite, 0.5),
        )
    }
}

/// The [`AccuracyMap`] of `covariance` (over `selection`) for `geometry`.
#[allow(clippy::too_many_arguments)]
pub fn accuracy_map(
    geometry: &Geometry,
    selection: &ParameterSelection,
    covariance: &[Vec<f64>],
    limits: &WorkspaceLimits,
    x_mm: [f64; 2],
    y_mm: [f64; 2],
    z_mm: f64,
    steps: usize,
) -> AccuracyMap {
    let steps = steps.max(2);
    let axis = |r: [f64; 2]| -> Vec<f64> {
        (0..steps)
            .map(|k| r[0] + (r[1] - r[0]) * k as f64 / (steps - 1) as f64)
            .collect()
    };
    let (xs, ys) = (axis(x_mm), axis(y_mm));
    let model = geometry.kinematics();
    let values = ys
        .iter()
        .map(|&y| {
            let poses: Vec<Pose> = xs.iter().map(|&x| Pose::new(x, y, z_mm, 0.0)).collect();
            let std = predicted_position_std(geometry, selection, covariance, &poses);
            poses
                .iter()
                .zip(std)
                .map(|(p, s)| {
                    if model.in_workspace(p, limits) {
                        s
                    } else {
                        f64::NAN
                    }
                })
                .collect()
        })
        .collect();
    AccuracyMap {
        xs,
        ys,
        z_mm,
        values,
    }
}

/// The [`AccuracyMap`] of `covariance` on the slice through the middle of the heights of
/// `poses`, over their horizontal extent (poses with NaN coordinates are ignored).
pub fn accuracy_map_over(
    geometry: &Geometry,
    selection: &ParameterSelection,
    covariance: &[Vec<f64>],
    limits: &WorkspaceLimits,
    poses: &[Pose],
    steps: usize,
) -> AccuracyMap {
    let extent = |f: fn(&Pose) -> f64| {
        poses
            .iter()
            .map(f)
            .filter(|v| v.is_finite())
            .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| {
                [lo.min(v), hi.max(v)]
            })
    };
    let (x, y, z) = (extent(|p| p.x), extent(|p| p.y), extent(|p| p.z));
    accuracy_map(
        geometry,
        selection,
        covariance,
        limits,
        x,
        y,
        0.5 * (z[0] + z[1]),
        steps,
    )
}
