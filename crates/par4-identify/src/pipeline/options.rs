//! What an identification is asked to do: the parameters, the formulation, where the distance
//! solve starts, how its linearisations are evaluated, and the solver's tolerances.

use crate::ParameterSelection;
use crate::analysis::DEFAULT_RANK_RCOND;
use crate::solver::LmOptions;

/// Options of an identification.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyOptions {
    /// The parameters to identify (default: the paper's 22).
    pub selection: ParameterSelection,
    /// Solver tolerances, and the one `rank_rcond`: the relative singular-value threshold of
    /// every rank decision (the solver's steps, identifiability and uncertainty alike;
    /// default [`DEFAULT_RANK_RCOND`]). `allow_rank_deficient` decides whether a
    /// rank-deficient selection is refused (the default) or solved with minimum-norm steps.
    pub solver: LmOptions,
    /// Which residuals are minimised (default: the distances of eq. 19).
    pub formulation: Formulation,
    /// Where the distance solve starts (default: from the inverse formulation's estimate).
    pub start: Start,
    /// Dense Jacobian or streamed normal equations for the distance problem (default
    /// [`DistanceSolver::Auto`]).
    pub distance_solver: DistanceSolver,
    /// What [`crate::identify`] does with shots that fit far worse than the others (default:
    /// leave the worst out and solve again, while one fails; see [`OutlierOptions`]).
    pub outliers: OutlierOptions,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            selection: ParameterSelection::paper_default(),
            solver: LmOptions {
                rank_rcond: DEFAULT_RANK_RCOND,
                ..LmOptions::default()
            },
            formulation: Formulation::default(),
            start: Start::default(),
            distance_solver: DistanceSolver::Auto,
            outliers: OutlierOptions::default(),
        }
    }
}

/// The residuals an identification minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Formulation {
    /// The distances between measured points (eq. 19): the tracker frame is never needed.
    #[default]
    Distances,
    /// The measured points themselves, with the tracker frame as six more unknowns
    /// (eq. 22-25).
    Positions,
    /// The joint residuals of the closed-form IKM at the registered points (the inverse
    /// formulation), with the frame and a plate rotation per point as unknowns.
    Ikm,
}

/// The starting point of the distance-based identification.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Start {
    /// Two stages: the inverse (IKM-residual) formulation from the nominal, whose residuals are
    /// closed form and have no assembly mode to lose, then the distance solve from its
    /// estimate. Falls back to the nominal when the first stage fails.
    #[default]
    Inverse,
    /// The nested distance solve straight from the nominal, as in the paper.
    Nominal,
}

/// How the distance problem evaluates its linearisations.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum DistanceSolver {
    /// [`DistanceSolver::Streamed`] when the dense Jacobian would have more than
    /// [`STREAMED_JACOBIAN_ENTRIES`] entries, else [`DistanceSolver::Dense`].
    #[default]
    Auto,
    /// The pairs x parameters Jacobian, compressed by QR or through its Gram matrix.
    Dense,
    /// `J^T J` and `J^T r` accumulated pair by pair on the current rayon pool, never storing
    /// J: O(points + parameters^2) memory in the solver (see `docs/identification.md`).
    Streamed,
}

/// Dense Jacobians above this many entries (32 MiB; the dense path keeps two of them plus a QR
/// copy when the Gram spectrum is rejected) are replaced by streamed normal equations under
/// [`DistanceSolver::Auto`]: all pairs of about 620 points for the paper's 22 parameters.
/// Below it the dense path is as fast and resolves rank decisions more finely.
pub const STREAMED_JACOBIAN_ENTRIES: usize = 1 << 22;

impl DistanceSolver {
    pub(crate) fn streams(self, pairs: usize, parameters: usize) -> bool {
        match self {
            Self::Auto => pairs.saturating_mul(parameters) > STREAMED_JACOBIAN_ENTRIES,
            Self::Dense => false,
            Self::Streamed => true,
        }
    }
}

/// What happens to shots that fail the outlier test (see `docs/robustness.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutlierHandling {
    /// Leave the worst failing shot out, with its pairs, and solve again from the previous
    /// solution, while some shot fails (the default).
    #[default]
    Exclude,
    /// Test every shot and list those that fail, but keep them in the fit.
    Report,
    /// No test: every shot is fitted, as in the paper.
    Keep,
}

/// The outlier test of [`crate::identify`]: each shot's statistic is the distance between its
/// measured point and the identified model's point of its joints, after a robust rigid
/// registration of the two point sets, divided by a robust estimate of the per-coordinate
/// noise (the median squared distance over the chi-square(3) median). On clean data with
/// Gaussian noise its square is about chi-square with 3 degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutlierOptions {
    /// Exclude, report or keep.
    pub handling: OutlierHandling,
    /// A shot fails when its statistic is above this (default
    /// [`DEFAULT_OUTLIER_THRESHOLD`]).
    pub threshold: f64,
    /// When more than this fraction of the shots would have to be left out, the
    /// identification stops with [`crate::IdentifyError::TooManyOutliers`] (default
    /// [`DEFAULT_MAX_OUTLIER_FRACTION`]).
    pub max_fraction: f64,
}

/// The default threshold of the outlier statistic (robust standard deviations of the 3-D
/// offset). For Gaussian noise alone, P(chi-square(3) > 6^2) = 7.5e-8 per shot; the
/// residual errors of an identified geometry make the tails of real statistics heavier, and
/// the false-alarm rates measured on simulated clean campaigns are in `docs/robustness.md`.
pub const DEFAULT_OUTLIER_THRESHOLD: f64 = 6.0;

/// The default scale `a` of a robust loss ([`crate::Loss`]), mm: about 4 times the standard
/// deviation of a distance residual (0.0122 mm) and 3.3 times the norm of a position residual
/// block (0.015 mm) under the paper's tracker noise of 0.015 / sqrt(3) mm per coordinate, so
/// that clean residuals stay in the quadratic part of rho (the fit stays nearly as efficient
/// as least squares) while a gross error of 1 mm or more weighs as its square root (Huber,
/// soft L1) or its logarithm (Cauchy). A fixed value rather than one estimated from a first
/// least-squares fit: gross errors inflate every residual of that fit. A campaign with a
/// noisier tracker should set `loss_scale_mm` to about 3 to 4 times its distance noise.
pub const DEFAULT_LOSS_SCALE_MM: f64 = 0.05;

/// The default cap on the shots left out: 20 %.
pub const DEFAULT_MAX_OUTLIER_FRACTION: f64 = 0.2;

impl Default for OutlierOptions {
    fn default() -> Self {
        Self {
            handling: OutlierHandling::default(),
            threshold: DEFAULT_OUTLIER_THRESHOLD,
            max_fraction: DEFAULT_MAX_OUTLIER_FRACTION,
        }
    }
}
