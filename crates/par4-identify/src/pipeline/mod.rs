//! The identification pipelines: what runs, in which order, from the nominal to the reported
//! result, for each formulation. The maths of the residuals is in [`crate::problem`], the
//! solver in [`crate::solver`], the analysis in [`crate::analysis`].
//!
//! - [`options`]: [`IdentifyOptions`] and the choices they hold (formulation, start, dense or
//!   streamed distances);
//! - [`distances`]: eq. 19, with the two-stage start, restarts and campaigns with rows the
//!   nominal cannot assemble;
//! - [`inverse`]: the inverse (IKM-residual) formulation, its rounds, pending rows and misfit
//!   re-solves;
//! - [`positions`]: the position formulation with the tracker frame;
//! - [`predict`]: the uncertainty a campaign is predicted to give before it is measured;
//! - [`model_selection`]: the paper's model against the extended one (tilted motor axes),
//!   by cross-validation, an F-test and held-out validation data;
//! - [`point_noise`]: standard deviations propagated from the points' noise, right for any
//!   pair set;
//! - [`outliers`]: the per-shot outlier test and the loop that leaves bad shots out;
//! - [`registration`]: the rigid registration and robust noise estimate the test measures
//!   offsets with, which the distance solve makes of its solution alongside its analysis;
//! - [`result`]: what they return.
//!
//! [`identify`] dispatches on the formulation, once, for the command line and the simulation
//! alike.

mod distances;
mod inverse;
mod model_selection;
mod options;
mod outliers;
mod point_noise;
mod positions;
mod predict;
mod registration;
mod result;

pub use distances::identify_distances;
pub use inverse::{identify_ikm, identify_inverse};
pub use model_selection::{
    CandidateEvaluation, CandidateFailure, CrossValidation, ModelChoice, ModelKind, ModelSelection,
    ModelSelectionOptions, Prediction, cross_validate, f_test, fold_of, predict_distances,
    predict_distances_from, select_model,
};
pub use options::{
    DEFAULT_LOSS_SCALE_MM, DEFAULT_MAX_OUTLIER_FRACTION, DEFAULT_OUTLIER_THRESHOLD, DistanceSolver,
    Formulation, IdentifyOptions, OutlierHandling, OutlierOptions, STREAMED_JACOBIAN_ENTRIES,
    Start,
};
pub use point_noise::{point_noise_covariance, point_noise_std};
pub use positions::identify_positions;
pub use predict::predict_distance_uncertainty;
pub use result::{
    ExcludedRow, Exclusion, Identification, Identified, IkmIdentification, InverseIdentification,
    InverseStage, Outlier, OutlierAction, PositionDetails, PositionIdentification, ResidualStats,
    Restart, ShotTest,
};

use par4_model::{Geometry, Pose};
use result::Before;

use crate::{Campaign, IdentifyError};

/// Identifies the selected parameters with the formulation of `options`, then tests every
/// shot for a gross error and, by default, leaves the worst failing shot out and solves again
/// while one fails ([`IdentifyOptions::outliers`]): the one entry point of the command line
/// and of the simulation studies.
pub fn identify(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<Identified, IdentifyError> {
    on_worker(|| identify_in_pool(nominal, campaign, pairs, options))
}

/// [`identify`], on the thread it is called from.
fn identify_in_pool(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<Identified, IdentifyError> {
    let first = identify_formulation(nominal, campaign, pairs, options)?;
    outliers::test_shots(nominal, campaign, pairs, options, first)
}

/// The formulation of `options`, without the outlier test.
fn identify_formulation(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<Identified, IdentifyError> {
    Ok(match options.formulation {
        Formulation::Distances => Identified {
            identification: identify_distances(nominal, campaign, pairs, options)?,
            positions: None,
            inverse: None,
        },
        Formulation::Positions => {
            let found = identify_positions(nominal, campaign, pairs, options)?;
            Identified {
                identification: found.identification,
                positions: Some(PositionDetails {
                    frame: found.frame,
                    positions_before: found.positions_before,
                    positions_after: found.positions_after,
                }),
                inverse: None,
            }
        }
        Formulation::Ikm => {
            let found = identify_ikm(nominal, campaign, pairs, options)?;
            Identified {
                identification: found.identification,
                positions: None,
                inverse: Some(found.inverse),
            }
        }
    })
}

/// The model distances of `pairs` between `poses` (NaN where a pose is).
/// The error for a row the nominal geometry cannot assemble where `stage` needs every row.
fn nominal_failure(
    stage: crate::Stage,
    campaign: &Campaign,
    row: usize,
    source: par4_model::ModelError,
) -> IdentifyError {
    IdentifyError::RowFailed {
        stage,
        geometry: "the nominal geometry",
        row,
        id: campaign.id(row),
        failure: Box::new(crate::RowFailure::Model(source)),
    }
}

fn model_distances(poses: &[Pose], pairs: &[(usize, usize)]) -> Vec<f64> {
    pairs
        .iter()
        .map(|&(a, b)| crate::campaign::point_distance(poses[a].position(), poses[b].position()))
        .collect()
}

/// Runs `op` on a worker thread of rayon's global pool, or directly when the caller is one.
///
/// An identification opens tens of parallel regions: the FKM of every row, each
/// linearisation, each trial geometry of the mode tracker. Opened from a thread outside the
/// pool, every region is a job injected into the pool while the caller sleeps on a latch
/// until it ends, two context switches a region; from a worker the regions are plain joins.
/// The public entry points run their whole work here (`docs/performance.md`, "Identifying on
/// a worker of the pool").
pub(crate) fn on_worker<R: Send>(op: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| op())
}

#[cfg(test)]
mod tests {
    #[test]
    fn work_handed_to_the_pool_runs_on_one_of_its_workers() {
        // The test harness's threads are not rayon workers.
        assert_eq!(rayon::current_thread_index(), None);
        assert!(super::on_worker(rayon::current_thread_index).is_some());
    }
}
