//! `kind = "plan"`: the schema of a planning job, its raw serde structs, and their validation
//! into [`PlanJob`], which holds the planner configuration of par4-sim.
//!
//! ```toml
//! kind = "plan"
//! nominal = "nominal.toml"          # default: the paper's nominal Par4
//! points = 60                       # N poses to plan
//! pairs = "all"                     # or "consecutive": rows 2k, 2k+1 pair up
//! criterion = "D"                   # "A", "O1", "O2", "O3", "O4"
//! parameters = ["arm0", ...]        # default: the paper's 22
//! candidates = 5000
//! tracker_sigma_mm = 0.00866
//! seed = 1
//! existing = "measured.csv"         # a campaign already measured (q0..q3 columns)
//! verify = 0                        # Monte Carlo runs on true robots from the prior
//! output = "folder"
//! [workspace]
//! joint_limit_deg = 45, max_parallel_condition = 50, min_serial_margin = 0.2,
//! x_mm = [-450, 450], y_mm = [-500, 400], z_mm = [-700, 0], theta_deg = [-45, 45]
//! [prior]
//! length_mm = 3.0, angle_deg = 0.3, h_mm = 1.5, samples = 16
//! ```

use std::path::PathBuf;

use anyhow::Context as _;
use par4_identify::{CsvFormat, read_measurements};
use par4_sim::PairMode;
use par4_sim::plan::{Criterion, PlanConfig, PlanPrior};
use serde::Deserialize;
use toml::Spanned;

use super::settings::{nominal_geometry, parameter_selection};
use super::source::Located;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPlanJob {
    #[allow(dead_code, reason = "checked by the probe before this struct is read")]
    kind: String,
    nominal: Option<Spanned<String>>,
    points: Spanned<i64>,
    pairs: Option<RawPlanPairs>,
    criterion: Option<RawCriterion>,
    parameters: Option<Spanned<Vec<Spanned<String>>>>,
    candidates: Option<Spanned<i64>>,
    tracker_sigma_mm: Option<Spanned<f64>>,
    seed: Option<Spanned<i64>>,
    existing: Option<Spanned<String>>,
    verify: Option<Spanned<i64>>,
    output: Option<Spanned<String>>,
    workspace: Option<RawWorkspace>,
    prior: Option<RawPrior>,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawPlanPairs {
    All,
    Consecutive,
}

/// `criterion = "D"`: also read by a study's `[plan]` with `design = "plan"`.
#[derive(Deserialize, Clone, Copy)]
pub(super) enum RawCriterion {
    D,
    A,
    O1,
    O2,
    O3,
    O4,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWorkspace {
    joint_limit_deg: Option<f64>,
    max_parallel_condition: Option<f64>,
    min_serial_margin: Option<f64>,
    x_mm: Option<[f64; 2]>,
    y_mm: Option<[f64; 2]>,
    z_mm: Option<[f64; 2]>,
    theta_deg: Option<[f64; 2]>,
}

/// `[prior]`: also a study's `[plan.prior]` with `design = "plan"`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPrior {
    length_mm: Option<f64>,
    angle_deg: Option<f64>,
    h_mm: Option<f64>,
    samples: Option<usize>,
}

/// The criterion a job names (default D).
pub(super) fn criterion(raw: Option<RawCriterion>) -> Criterion {
    match raw {
        None | Some(RawCriterion::D) => Criterion::D,
        Some(RawCriterion::A) => Criterion::A,
        Some(RawCriterion::O1) => Criterion::O1,
        Some(RawCriterion::O2) => Criterion::O2,
        Some(RawCriterion::O3) => Criterion::O3,
        Some(RawCriterion::O4) => Criterion::O4,
    }
}

/// The prior a job's table gives, each key defaulting to [`PlanPrior::default`].
pub(super) fn prior(raw: Option<RawPrior>) -> PlanPrior {
    let d = PlanPrior::default();
    match raw {
        None => d,
        Some(p) => PlanPrior {
            length_mm: p.length_mm.unwrap_or(d.length_mm),
            angle_deg: p.angle_deg.unwrap_or(d.angle_deg),
            h_mm: p.h_mm.unwrap_or(d.h_mm),
            samples: p.samples.unwrap_or(d.samples),
        },
    }
}

/// A count key of a planner (`candidates`, `seed`): an integer >= `min`.
pub(super) fn planner_count(
    value: &Spanned<i64>,
    key: &str,
    min: i64,
    source: &super::source::Source,
) -> anyhow::Result<usize> {
    usize::try_from(*value.get_ref())
        .ok()
        .filter(|&n| n as i64 >= min)
        .ok_or_else(|| {
            source.at(
                value.span(),
                format!("`{key}` = {} must be an integer >= {min}", value.get_ref()),
            )
        })
}

/// A validated `plan` job.
#[derive(Debug, Clone)]
pub struct PlanJob {
    /// The nominal geometry file, if the job names one.
    pub nominal_path: Option<PathBuf>,
    /// The existing campaign, if the job names one.
    pub existing_path: Option<PathBuf>,
    /// The planner's configuration.
    pub config: PlanConfig,
    /// Monte Carlo runs of the check (0: none).
    pub verify: usize,
    /// The output folder.
    pub output: PathBuf,
}

impl PlanJob {
    /// A one-line description for `par4 check`.
    pub fn summary(&self) -> String {
        format!(
            "plan {} poses ({} pairs, criterion {}) among {} candidates for {} parameters{}{}",
            self.config.points,
            match self.config.pairs {
                PairMode::All => "all",
                PairMode::Consecutive => "consecutive",
            },
            self.config.criterion.name(),
            self.config.candidates,
            self.config.selection.len(),
            if self.config.existing.is_empty() {
                String::new()
            } else {
                format!(", added to {} existing rows", self.config.existing.len())
            },
            if self.verify > 0 {
                format!(", checked on {} simulated robots", self.verify)
            } else {
                String::new()
            }
        )
    }
}

impl TryFrom<Located<'_, RawPlanJob>> for PlanJob {
    type Error = anyhow::Error;

    fn try_from(located: Located<'_, RawPlanJob>) -> anyhow::Result<Self> {
        let Located { raw, source } = located;
        let count = |v: &Spanned<i64>, key: &str, min: i64| planner_count(v, key, min, source);
        let (nominal_path, nominal) = nominal_geometry(raw.nominal.as_ref(), source)?;
        let selection = parameter_selection(raw.parameters.as_ref(), source)?;
        let existing_path = raw
            .existing
            .as_ref()
            .map(|p| source.existing_file(p, "existing"))
            .transpose()?;
        let existing = match &existing_path {
            Some(path) => read_measurements(path, &CsvFormat::default())
                .with_context(|| format!("{}: `existing`", source.label))?
                .joints(),
            None => Vec::new(),
        };
        let mut config = PlanConfig {
            nominal,
            points: count(&raw.points, "points", 2)?,
            pairs: match raw.pairs {
                None | Some(RawPlanPairs::All) => PairMode::All,
                Some(RawPlanPairs::Consecutive) => PairMode::Consecutive,
            },
            criterion: criterion(raw.criterion),
            selection,
            existing,
            ..PlanConfig::default()
        };
        if let Some(c) = &raw.candidates {
            config.candidates = count(c, "candidates", 2)?;
        }
        if let Some(s) = &raw.tracker_sigma_mm {
            config.tracker_sigma_mm = *s.get_ref();
        }
        if let Some(s) = &raw.seed {
            config.seed = count(s, "seed", 0)? as u64;
        }
        let verify = match &raw.verify {
            Some(v) => count(v, "verify", 0)?,
            None => 0,
        };
        if let Some(w) = raw.workspace {
            if let Some(q) = w.joint_limit_deg {
                config.limits.joint_min = -q.to_radians();
                config.limits.joint_max = q.to_radians();
            }
            if let Some(c) = w.max_parallel_condition {
                config.limits.max_parallel_condition = c;
            }
            if let Some(m) = w.min_serial_margin {
                config.limits.min_serial_margin = m;
            }
            let b = &mut config.bounds;
            for (slot, value) in [
                (&mut b.x_mm, w.x_mm),
                (&mut b.y_mm, w.y_mm),
                (&mut b.z_mm, w.z_mm),
                (&mut b.theta_deg, w.theta_deg),
            ] {
                if let Some(v) = value {
                    *slot = v;
                }
            }
        }
        config.prior = prior(raw.prior);
        for (name, [lo, hi]) in [
            ("workspace.x_mm", config.bounds.x_mm),
            ("workspace.y_mm", config.bounds.y_mm),
            ("workspace.z_mm", config.bounds.z_mm),
            ("workspace.theta_deg", config.bounds.theta_deg),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                anyhow::bail!(
                    "{}: `{name}` = [{lo}, {hi}] must be finite with low < high",
                    source.label
                );
            }
        }
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", source.label))?;
        let output = match &raw.output {
            Some(o) => source.resolve(o, "output")?,
            None => source.dir.join(&source.stem),
        };
        Ok(Self {
            nominal_path,
            existing_path,
            config,
            verify,
            output,
        })
    }
}
