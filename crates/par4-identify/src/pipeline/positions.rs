//! Position-based identification (eq. 22-25 used as the identification model rather than only
//! for validation): the measured points themselves, with the tracker frame identified
//! together with K.

use faer::Mat;
use par4_model::Geometry;

use super::IdentifyOptions;
use super::result::{Before, Identification, PositionIdentification, ResidualStats, Solution};
use crate::analysis::{analyse_identifiability, analyse_solution, with_frame_columns};
use crate::problem::position::PositionProblem;
use crate::problem::{cold_poses, measured_distances};
use crate::solver::{LeastSquaresProblem, correct_linearisation, levenberg_marquardt};
use crate::{Campaign, IdentifyError, Stage, register_points};

/// Identifies K together with the tracker frame from the measured positions.
///
/// The frame starts from the closed-form registration of the nominal model's points onto the
/// measured ones. `pairs` only serve the distance statistics of the result.
pub fn identify_positions(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<PositionIdentification, IdentifyError> {
    super::on_worker(|| identify_positions_in_pool(nominal, campaign, pairs, options))
}

/// [`identify_positions`], on the thread it is called from.
fn identify_positions_in_pool(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<PositionIdentification, IdentifyError> {
    let selection = &options.selection;
    let n = selection.len() + 6;
    campaign.check_pairs(pairs, 0)?;
    selection.check_geometry(nominal)?;
    if 3 * campaign.len() < n {
        return Err(IdentifyError::TooFewResiduals {
            residuals: 3 * campaign.len(),
            parameters: n,
        });
    }
    let start = cold_poses(nominal, campaign).map_err(|e| match e {
        IdentifyError::Model { index, source, .. } => {
            super::nominal_failure(Stage::Positions, campaign, index, source)
        }
        other => other,
    })?;
    let model_points: Vec<[f64; 3]> = start.iter().map(|p| p.position()).collect();
    let initial_frame = register_points(&model_points, campaign.points())?.transform;
    let (mut problem, x0) =
        PositionProblem::new(nominal, selection, campaign, start, &initial_frame);
    let m = problem.residual_count();
    let columns = with_frame_columns(selection);
    let rcond = options.solver.rank_rcond;
    let failure = |problem: &PositionProblem<'_>, stage, geometry| match problem.last_failure() {
        Some((row, failure)) => IdentifyError::RowFailed {
            stage,
            geometry,
            row: *row,
            id: campaign.id(*row),
            failure: Box::new(failure.clone()),
        },
        None => IdentifyError::NotEvaluable {
            stage,
            what: geometry,
        },
    };

    let mut residuals_before = vec![0.0; m];
    let mut jacobian = Mat::<f64>::zeros(m, n);
    if problem.residuals(&x0, &mut residuals_before).is_err() {
        return Err(failure(&problem, Stage::Nominal, "the nominal geometry"));
    }
    let distances_before = measured_distances(problem.trial_points(), pairs);
    if problem.jacobian(&x0, jacobian.as_mut()).is_err() {
        return Err(failure(&problem, Stage::Nominal, "the nominal geometry"));
    }
    let identifiability_before =
        analyse_identifiability(jacobian.as_ref(), &columns, nominal, rcond);
    identifiability_before.refuse_unless(options.solver.allow_rank_deficient)?;
    let result = levenberg_marquardt(&mut problem, &x0, &options.solver);
    let (k, _) = problem.split(&result.x);
    let geometry = selection.geometry_of(nominal, k)?;
    let mut residuals_after = vec![0.0; m];
    if problem.residuals(&result.x, &mut residuals_after).is_err()
        || problem.jacobian(&result.x, jacobian.as_mut()).is_err()
    {
        return Err(failure(
            &problem,
            Stage::Solution,
            "the identified geometry",
        ));
    }
    // After a robust fit the analysis sees the solver's corrected linearisation: the rows
    // and residuals weighted by the IRLS weights rho'(s) at the solution.
    let mut weighted_residuals = residuals_after.clone();
    if !options.solver.loss.is_squared() {
        correct_linearisation(
            &options.solver.loss,
            problem.residual_block_size(),
            &mut weighted_residuals,
            jacobian.as_mut(),
        );
    }
    let (identifiability_after, mut uncertainty) = analyse_solution(
        jacobian.as_ref(),
        &weighted_residuals,
        &columns,
        &geometry,
        rcond,
    );
    // Each residual is one coordinate of one measured point: the residual noise is the
    // point noise, independent from residual to residual, and sigma^2 (J^T J)^+ is exact.
    uncertainty.point_noise_mm = uncertainty.sigma;
    let poses = problem.accepted_poses().to_vec();
    let before = Before {
        nominal: *nominal,
        model_distances: distances_before,
        identifiability: identifiability_before,
    };
    let solution = Solution {
        geometry,
        model_distances: measured_distances(problem.accepted_points(), pairs),
        identifiability: identifiability_after,
        uncertainty,
        report: result.report,
        poses,
        point_sensitivities: None,
        registered: None,
    };
    let identification = Identification::new(
        &before,
        selection,
        pairs.to_vec(),
        measured_distances(campaign.points(), pairs),
        solution,
    );
    Ok(PositionIdentification {
        identification,
        frame: problem.frame(&result.x),
        positions_before: ResidualStats::of(&point_errors(&residuals_before)),
        positions_after: ResidualStats::of(&point_errors(&residuals_after)),
    })
}

fn point_errors(residuals: &[f64]) -> Vec<f64> {
    residuals
        .chunks_exact(3)
        .map(|c| (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt())
        .collect()
}
