use par4_identify::IdentifyError;
use par4_model::ModelError;
use thiserror::Error;

/// Everything that can go wrong in a simulation or a validation study.
///
/// Each variant carries the numbers needed to see what went wrong without a debugger: the
/// offending value, the run, the pose.
#[derive(Debug, Error)]
pub enum SimError {
    /// A configuration value outside its valid range.
    #[error("invalid simulation setting `{name}` = {value}: {expected}")]
    InvalidSetting {
        /// The setting, as a dotted path such as `plan.points`.
        name: &'static str,
        /// The value given (converted to f64 for integers).
        value: f64,
        /// What would have been accepted.
        expected: &'static str,
    },
    /// Fewer distances than parameters to identify: the identification cannot be determined.
    #[error(
        "{points} points give {pairs} distances, fewer than the {parameters} parameters to identify"
    )]
    TooFewDistances {
        /// Measured points of the plan.
        points: usize,
        /// Distances (pairs) they give.
        pairs: usize,
        /// Selected parameters.
        parameters: usize,
    },
    /// The pose sampler gave up: the box, the limits or the boundary band leave (almost) no pose.
    #[error(
        "pose sampling found {found} of {wanted} poses in {attempts} attempts (acceptance too low; \
         last rejection: {last_rejection})"
    )]
    PoseSampling {
        /// Poses wanted.
        wanted: usize,
        /// Poses accepted before giving up.
        found: usize,
        /// Candidate poses drawn.
        attempts: usize,
        /// Why the last candidate was refused.
        last_rejection: String,
    },
    /// A pose the simulation needed (a test or check pose) that the model refused: outside a
    /// workspace, an FKM failure, or warm and cold FKM in different assembly modes.
    #[error(
        "{context} at commanded pose ({x:.3}, {y:.3}, {z:.3}) mm, theta {theta_deg:.3} deg: {reason}"
    )]
    Pose {
        /// What was being computed.
        context: &'static str,
        /// Commanded X (mm).
        x: f64,
        /// Commanded Y (mm).
        y: f64,
        /// Commanded Z (mm).
        z: f64,
        /// Commanded theta (deg).
        theta_deg: f64,
        /// Why the model refused it.
        reason: String,
    },
    /// A geometry built by the simulation is not valid (for example a drawn error making a
    /// length negative). The model error is the source.
    #[error("invalid simulated geometry")]
    Geometry(#[from] ModelError),
    /// The workspace centre of the validation tests is not usable.
    #[error(
        "no usable z at the workspace centre (x {x:.3}, y {y:.3}) mm between {z_min:.1} and \
         {z_max:.1} mm"
    )]
    NoCentre {
        /// X of the centre (mm).
        x: f64,
        /// Y of the centre (mm).
        y: f64,
        /// Lowest z scanned (mm).
        z_min: f64,
        /// Highest z scanned (mm).
        z_max: f64,
    },
    /// A validation test has no usable pose to start from: its anchor at the workspace centre
    /// cannot be commanded with the nominal or the identified geometry, or the true robot it
    /// reaches is outside the margins.
    #[error(
        "validation {test}: the centre pose ({x:.3}, {y:.3}, {z:.3}) mm, theta {theta_deg:.3} deg \
         is not usable: {reason}"
    )]
    CentreOutsideWorkspace {
        /// The test (`rotation`, `straightness`).
        test: &'static str,
        /// Centre X (mm).
        x: f64,
        /// Centre Y (mm).
        y: f64,
        /// Centre Z (mm).
        z: f64,
        /// Theta of the anchor pose (deg).
        theta_deg: f64,
        /// Why.
        reason: String,
    },
    /// An identification failed in a way that is not a run outcome (the run could not even start).
    /// The identification error is the source (printed after the message by error chains, and
    /// in the failed runs' messages).
    #[error("identification in run {run}")]
    Identify {
        /// The run index.
        run: usize,
        /// The identification error.
        source: IdentifyError,
    },
    /// Every run of a Monte Carlo study failed, so there is no statistic to report.
    #[error("all {runs} runs failed; run {first_run}: {message}")]
    AllRunsFailed {
        /// Runs attempted.
        runs: usize,
        /// The first failed run.
        first_run: usize,
        /// Its error.
        message: String,
    },
    /// A row of the existing campaign of a plan that the nominal cannot assemble.
    #[error("row {row} of the existing campaign: the nominal cannot assemble its joints: {reason}")]
    ExistingRow {
        /// The row (1-based).
        row: usize,
        /// Why.
        reason: String,
    },
    /// A point-set computation (registration) failed; the error is the source.
    #[error("{context}")]
    Registration {
        /// What was being registered.
        context: &'static str,
        /// The error.
        source: IdentifyError,
    },
}

impl SimError {
    /// The message of the error and of each of its sources, joined by `: ` (what a failed run
    /// records: every cause once, as an error chain prints it).
    pub fn full_message(&self) -> String {
        let mut message = self.to_string();
        let mut source = std::error::Error::source(self);
        while let Some(cause) = source {
            message.push_str(": ");
            message.push_str(&cause.to_string());
            source = cause.source();
        }
        message
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_identification_says_its_run_and_every_cause_once() {
        let cause = ModelError::ContinuationFailed {
            fraction: 0.5,
            cause: Box::new(ModelError::NotConverged {
                iterations: 8,
                residual: 2e-3,
            }),
        };
        let e = SimError::Identify {
            run: 3,
            source: IdentifyError::Model {
                index: 7,
                id: None,
                source: cause.clone(),
            },
        };
        assert_eq!(
            e.full_message(),
            format!("identification in run 3: the kinematic model fails at row 8: {cause}")
        );
        let e = SimError::Geometry(ModelError::NotConverged {
            iterations: 8,
            residual: 2e-3,
        });
        assert_eq!(
            e.full_message(),
            format!(
                "invalid simulated geometry: {}",
                ModelError::NotConverged {
                    iterations: 8,
                    residual: 2e-3
                }
            )
        );
        let e = SimError::Registration {
            context: "absolute accuracy",
            source: IdentifyError::Registration(par4_identify::RegistrationFailure::TooFew {
                count: 2,
            }),
        };
        assert_eq!(
            e.full_message(),
            "absolute accuracy: registration: at least 3 non-collinear points are needed, 2 given"
        );
    }
}
