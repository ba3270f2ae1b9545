//! Job files: TOML descriptions of an identification, simulation or validation run.
//!
//! A job is read in two stages, as ripgrep turns low-level arguments into high-level ones:
//! first into raw serde structs that mirror the file and refuse unknown keys
//! (`deny_unknown_fields`), then, with [`TryFrom`], into typed configs holding absolute paths,
//! enums and checked numbers. Every message names the job file and, where a key is involved,
//! its line, because the user's next step is to open the file at that line.
//!
//! Paths inside a job are relative to the job file's folder, never to the working directory,
//! so that a job and its data can be moved or shared together.
//!
//! This file owns the top level: the `kind` key, which picks the schema, and [`Job`], the
//! validated job of any kind. The rest, each depending only on the files listed before it:
//!
//! - `source.rs`: the job file being read, and spans turned into `file:line:` messages;
//! - `settings.rs`: keys shared between kinds (`[solver]`, `parameters`, `start`);
//! - `loss.rs`: `loss` and `loss_scale_mm`, shared by identify and study jobs;
//! - `measurements.rs`: the `measurements` key of an identify job;
//! - `identify.rs`: `kind = "identify"`;
//! - `study.rs`: `kind = "simulate"` and `kind = "validate"`;
//! - `plan.rs`: `kind = "plan"`.
//!
//! Every module of `job/` names its siblings through `super::`, never `crate::`: the fuzz test
//! of the binary compiles these files on their own (`tests/it/fuzz.rs`).

use std::fmt::{self, Display, Write as _};
use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use serde::Deserialize;
use toml::Spanned;

mod defects;
mod identify;
mod loss;
mod measurements;
mod plan;
mod settings;
mod source;
mod study;
#[cfg(test)]
mod testing;

pub use identify::{IdentifyJob, Pairs, ResidualMode};
pub use measurements::Measurements;
pub use plan::PlanJob;
pub use study::{Study, StudyJob};

use identify::RawIdentifyJob;
use plan::RawPlanJob;
use source::{Located, Source};
use study::RawStudyJob;

/// The kinds of job, named by the top-level `kind` key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobKind {
    /// Identify the geometry from measurements.
    Identify,
    /// Simulate measurement campaigns.
    Simulate,
    /// Validate an identified geometry on held-out measurements.
    Validate,
    /// Plan the poses of a campaign before measuring it.
    Plan,
}

impl JobKind {
    /// Every kind, in the order listed in messages.
    pub const ALL: [Self; 4] = [Self::Identify, Self::Simulate, Self::Validate, Self::Plan];

    /// The value of `kind` in a job file.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Identify => "identify",
            Self::Simulate => "simulate",
            Self::Validate => "validate",
            Self::Plan => "plan",
        }
    }

    fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    fn list() -> String {
        backticked(Self::ALL.iter().map(|k| k.name()))
    }
}

impl Display for JobKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A parsed and validated job file.
#[derive(Debug, Clone)]
pub struct Job {
    /// The job file as the user named it, for messages.
    pub label: String,
    /// The job file's absolute path.
    pub file: PathBuf,
    /// The job file's text, kept so that it can be copied next to the results.
    pub text: String,
    /// The typed configuration of its kind.
    pub config: JobConfig,
}

/// The typed configuration of a job, one variant per kind this build can read.
///
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant, reason = "one job is read per process")]
pub enum JobConfig {
    /// `kind = "identify"`.
    Identify(IdentifyJob),
    /// `kind = "simulate"` or `kind = "validate"`.
    Study(StudyJob),
    /// `kind = "plan"`.
    Plan(PlanJob),
}

impl Job {
    /// Reads, parses and validates a job file, including that every file it refers to exists.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let label = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read job file {label}"))?;
        let file = std::path::absolute(path)
            .with_context(|| format!("cannot resolve the path of {label}"))?;
        let dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let source = Source {
            label: label.clone(),
            dir,
            stem: file
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "job".to_owned()),
            text,
        };

        // Only `kind` is read here; the full schema of that kind then refuses unknown keys.
        #[derive(Deserialize)]
        struct Probe {
            kind: Option<Spanned<String>>,
        }
        let probe: Probe = source.parse()?;
        let Some(kind) = probe.kind else {
            bail!(
                "{label}: missing key `kind`; expected one of {}",
                JobKind::list()
            );
        };
        let Some(job_kind) = JobKind::from_name(kind.get_ref()) else {
            return Err(source.at(
                kind.span(),
                format!(
                    "unknown kind `{}`, expected one of {}",
                    kind.get_ref(),
                    JobKind::list()
                ),
            ));
        };
        let config = match job_kind {
            JobKind::Identify => {
                let raw: RawIdentifyJob = source.parse()?;
                JobConfig::Identify(IdentifyJob::try_from(Located {
                    raw,
                    source: &source,
                })?)
            }
            JobKind::Simulate | JobKind::Validate => {
                let raw: RawStudyJob = source.parse()?;
                JobConfig::Study(StudyJob::try_from(Located {
                    raw,
                    source: &source,
                })?)
            }
            JobKind::Plan => {
                let raw: RawPlanJob = source.parse()?;
                JobConfig::Plan(PlanJob::try_from(Located {
                    raw,
                    source: &source,
                })?)
            }
        };
        Ok(Self {
            label,
            file,
            text: source.text,
            config,
        })
    }

    /// The kind of job.
    pub fn kind(&self) -> JobKind {
        match &self.config {
            JobConfig::Identify(_) => JobKind::Identify,
            JobConfig::Study(study) => match study.study {
                Study::Simulate(_) => JobKind::Simulate,
                Study::Validate(_) => JobKind::Validate,
            },
            JobConfig::Plan(_) => JobKind::Plan,
        }
    }

    /// The output folder the job asks for (before any `--output` override).
    pub fn output(&self) -> &Path {
        match &self.config {
            JobConfig::Identify(job) => &job.output,
            JobConfig::Study(job) => &job.output,
            JobConfig::Plan(job) => &job.output,
        }
    }

    /// A one-line description of what the job will do, for `par4 check`.
    pub fn summary(&self) -> String {
        match &self.config {
            JobConfig::Identify(job) => job.summary(),
            JobConfig::Study(job) => job.summary(),
            JobConfig::Plan(job) => job.summary(),
        }
    }
}

fn backticked<'a>(items: impl IntoIterator<Item = &'a str>) -> String {
    let mut out = String::new();
    for (i, item) in items.into_iter().enumerate() {
        let sep = if i == 0 { "" } else { ", " };
        let _ = write!(out, "{sep}`{item}`");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::testing::Scratch;

    #[test]
    fn missing_keys_and_kinds_are_named() {
        let s = Scratch::new();
        let e = s.error("kind = \"identify\"\nnominal = \"nominal.toml\"\n");
        // No line: the span of a missing key is the whole file.
        assert!(e.ends_with("calib.toml: missing key `measurements`"), "{e}");
        let e = s.error("kind = 3\n");
        assert!(
            e.contains(":1: invalid type: integer `3`, expected a string"),
            "{e}"
        );
        let e = s.error("kind = \"validate\"\nrotation_steps = 19\n");
        assert!(e.contains(":2: unknown key `rotation_steps`"), "{e}");
    }
}
