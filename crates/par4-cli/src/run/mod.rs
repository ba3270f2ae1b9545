//! The plug-in points of `par4 run`: one function per job kind.
//!
//! Each `run_*` receives a validated job and an [`OutputDir`] to write its results into. It
//! must not commit the folder: the caller commits it when the function returns `Ok`, and an
//! `Err` leaves no output folder behind. The job file is already in `out`, under its own file
//! name, so that a result folder records how it was made. Numerical failures (no convergence, a refused
//! rank-deficient selection) should come back as [`ExitKind::Numerical`] so that `par4` exits
//! with code 2; `?` on a `par4_identify::IdentifyError` already classifies them (see
//! `crate::exit`), and `CliError::numerical` marks anything else.
//!
//! [`ExitKind::Numerical`]: crate::exit::ExitKind::Numerical

pub mod identify;
pub mod plan;
pub mod plan_rows;
pub mod repeats;
pub mod study;

use crate::exit::CliError;
use crate::job::{Job, JobConfig};
use crate::output::OutputDir;

/// How a job that produced its results ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunOutcome {
    /// Everything converged.
    Success,
    /// Results were written (so the user can see what happened) but a numerical failure, such
    /// as no convergence, must make `par4` exit with code 2.
    NumericalFailure(String),
}

/// Runs a job of any kind into `out`.
pub fn run(job: &Job, out: &OutputDir) -> Result<RunOutcome, CliError> {
    match &job.config {
        JobConfig::Identify(config) => identify::run_identify(config, out),
        JobConfig::Study(config) => study::run_study(config, out),
        JobConfig::Plan(config) => plan::run_plan(config, out),
    }
}
