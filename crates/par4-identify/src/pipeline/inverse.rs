//! The inverse (IKM-residual) formulation, end to end: its start from the nominal (the tracker
//! frame by registration, the thetas from the nominal FKM), the solve in rounds with theta
//! scans between them, the rows that wait for a geometry that can reach them, the re-solves
//! of results with misfit rows, and the analysis at the solution.

use par4_model::{Geometry, ModelError, Pose};
use rayon::prelude::*;

use super::result::{
    ExcludedRow, Exclusion, Identification, IkmIdentification, InverseIdentification, NAN_POSE,
    ResidualStats, Solution,
};
use super::{Before, IdentifyOptions};
use crate::analysis::{
    Identifiability, Uncertainty, analyse_information, analyse_information_propagated,
    with_frame_columns,
};
use crate::problem::fkm_each;
use crate::problem::inverse::{InverseProblem, THETA_SCAN_STEP};
use crate::solver::{
    BlockSparseProblem, LmOptions, LmReport, Loss, Termination, corrected_sum_of_squares,
    levenberg_marquardt_block, reduced_information,
};
use crate::{Campaign, IdentifyError, RigidTransform, Stage, register_points};

/// Iterations per round of the solve between theta scans.
const ROUND_ITERATIONS: usize = 25;

/// Points whose fit is worse than this many times the median point's are scanned.
const OUTLIER_RATIO: f64 = 25.0;

/// A row whose position discrepancy (the squared displacement of its measured point that would
/// make it fit) exceeds this many times the median row's is a misfit: solved again, and
/// left out as a blunder if it stays one. Ten times the median length: near the parallel
/// singularities the remaining errors of K reach 5 times it on sound rows.
const MISFIT_RATIO: f64 = 100.0;

/// Solves without the misfit rows of the best result so far, at most.
const MISFIT_RESOLVES: usize = 3;

/// A theta moves only when its fit improves this much: far more than the refinement's
/// rounding, and enough that a point which already fits is never touched.
const RESEAT_GAIN: f64 = 0.25;

/// The inverse formulation's result before its analysis.
pub(crate) struct InverseFit {
    pub(crate) geometry: Geometry,
    pub(crate) frame: RigidTransform,
    pub(crate) used_rows: Vec<usize>,
    pub(crate) excluded: Vec<ExcludedRow>,
    pub(crate) poses: Vec<Pose>,
    pub(crate) before: ResidualStats,
    pub(crate) after: ResidualStats,
    pub(crate) residuals: Vec<f64>,
    pub(crate) report: LmReport,
    pub(crate) reseated_thetas: usize,
    /// Identifiability before and after, and the uncertainty, when they were asked for.
    pub(crate) analysis: Option<(Identifiability, Identifiability, Uncertainty)>,
}

impl InverseFit {
    /// The FKM of every row of `campaign` under the identified geometry (see
    /// [`InverseIdentification::assemble_each`]).
    pub(crate) fn assemble_each(&self, campaign: &Campaign) -> Vec<Result<Pose, ModelError>> {
        super::result::assemble_each(
            &self.geometry,
            &self.used_rows,
            &self.poses,
            campaign.joints(),
        )
    }
}

/// Identifies K, the tracker frame and the plate rotations from the IKM residuals.
///
/// The frame starts from the registration of the measured points onto the nominal FKM
/// positions, and each theta_k from the nominal FKM. Rows that the nominal cannot assemble, or
/// whose registered point the nominal IKM cannot reach, wait: once the solve without them has
/// converged, those within reach of its geometry at some theta (the best of a full scan) join
/// and the solve resumes. The rest are left out and listed in `excluded`, with the reason.
pub fn identify_inverse(
    nominal: &Geometry,
    campaign: &Campaign,
    options: &IdentifyOptions,
) -> Result<InverseIdentification, IdentifyError> {
    super::on_worker(|| identify_inverse_in_pool(nominal, campaign, options))
}

/// [`identify_inverse`], on the thread it is called from.
fn identify_inverse_in_pool(
    nominal: &Geometry,
    campaign: &Campaign,
    options: &IdentifyOptions,
) -> Result<InverseIdentification, IdentifyError> {
    let nominal_poses = fkm_each(nominal, campaign.joints());
    let fit = fit_inverse(
        nominal,
        campaign,
        options,
        nominal_poses,
        true,
        Stage::Inverse,
    )?;
    let (identifiability_before, identifiability_after, uncertainty) =
        fit.analysis.expect("the analysis was asked for");
    Ok(InverseIdentification {
        nominal: *nominal,
        geometry: fit.geometry,
        selection: options.selection.clone(),
        frame: fit.frame,
        used_rows: fit.used_rows,
        excluded: fit.excluded,
        poses: fit.poses,
        before: fit.before,
        after: fit.after,
        residuals: fit.residuals,
        identifiability_before,
        identifiability_after,
        uncertainty,
        report: fit.report,
        reseated_thetas: fit.reseated_thetas,
    })
}

/// Identifies the selected parameters by the inverse (IKM-residual) formulation alone
/// ([`identify_inverse`]), with distance statistics over `pairs` for comparison with the
/// distance formulation.
pub fn identify_ikm(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<IkmIdentification, IdentifyError> {
    super::on_worker(|| identify_ikm_in_pool(nominal, campaign, pairs, options))
}

/// [`identify_ikm`], on the thread it is called from.
fn identify_ikm_in_pool(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
) -> Result<IkmIdentification, IdentifyError> {
    campaign.check_pairs(pairs, 0)?;
    let inverse = identify_inverse(nominal, campaign, options)?;
    // Distances by FKM of the measured joints: rows the identified geometry cannot assemble
    // leave the comparison with their pairs (listed in `excluded`); pairs with a row the
    // nominal cannot assemble have no distance before (NaN, left out of its statistics).
    let before_poses: Vec<Pose> = fkm_each(nominal, campaign.joints())
        .into_iter()
        .map(|pose| pose.unwrap_or(NAN_POSE))
        .collect();
    let mut excluded = Vec::new();
    let poses: Vec<Pose> = inverse
        .assemble_each(campaign)
        .into_iter()
        .enumerate()
        .map(|(k, pose)| {
            pose.unwrap_or_else(|e| {
                excluded.push(ExcludedRow {
                    index: k,
                    id: campaign.id(k),
                    kind: Exclusion::NotAssembled,
                    reason: format!("the identified geometry does not assemble it ({e})"),
                });
                NAN_POSE
            })
        })
        .collect();
    let kept: Vec<(usize, usize)> = pairs
        .iter()
        .copied()
        .filter(|&(a, b)| poses[a].x.is_finite() && poses[b].x.is_finite())
        .collect();
    let measured = crate::measured_distances(campaign.points(), &kept);
    let before = Before {
        nominal: *nominal,
        model_distances: measured_model_distances(nominal, &before_poses, campaign, &kept),
        identifiability: inverse.identifiability_before.clone(),
    };
    let solution = Solution {
        geometry: inverse.geometry,
        model_distances: measured_model_distances(&inverse.geometry, &poses, campaign, &kept),
        identifiability: inverse.identifiability_after.clone(),
        uncertainty: inverse.uncertainty.clone(),
        report: inverse.report.clone(),
        poses,
        point_sensitivities: None,
        registered: None,
    };
    let dropped_pairs = pairs.len() - kept.len();
    let mut identification =
        Identification::new(&before, &options.selection, kept, measured, solution);
    identification.excluded = excluded;
    identification.dropped_pairs = dropped_pairs;
    Ok(IkmIdentification {
        identification,
        inverse,
    })
}

/// The model's distances over `pairs` between the points the tracker measures: B'_0 of the
/// poses (the reflector less its constant offset), or, when `geometry`'s parallelograms are
/// not perfect, the reflector, which turns with the plate (the plate's FKM started from each
/// pose; NaN where it fails, or where the pose is NaN).
fn measured_model_distances(
    geometry: &Geometry,
    poses: &[Pose],
    campaign: &Campaign,
    pairs: &[(usize, usize)],
) -> Vec<f64> {
    let Some(parallelogram) = geometry.parallelogram.filter(|p| !p.is_perfect()) else {
        return super::model_distances(poses, pairs);
    };
    let model = geometry.parallelogram_kinematics();
    let offset = parallelogram.reflector;
    let points: Vec<[f64; 3]> = poses
        .par_iter()
        .zip(campaign.joints().par_iter())
        .with_min_len(32)
        .map(|(pose, q)| match model.fkm(q, pose) {
            Ok(plate) if pose.x.is_finite() => {
                let p = model.reflector_point(&plate);
                std::array::from_fn(|a| p[a] - offset[a])
            }
            _ => [f64::NAN; 3],
        })
        .collect();
    crate::measured_distances(&points, pairs)
}

/// [`identify_inverse`] given the cold FKM of every row under the nominal; `analyse` asks for
/// the identifiability before and after and the uncertainty (the first stage of the
/// two-stage distance identification needs none of them), and `stage` names the stage in
/// errors.
pub(crate) fn fit_inverse(
    nominal: &Geometry,
    campaign: &Campaign,
    options: &IdentifyOptions,
    nominal_poses: Vec<Result<Pose, ModelError>>,
    analyse: bool,
    stage: Stage,
) -> Result<InverseFit, IdentifyError> {
    let selection = &options.selection;
    selection.check_geometry(nominal)?;
    let ns = selection.len() + 6;
    let (joints, points) = (campaign.joints(), campaign.points());
    let model = nominal.kinematics();
    // Rows with no start under the nominal wait: the solve without them may bring a geometry
    // under which they are within reach (`admit_pending`). Those it does not are excluded.
    let mut pending = Vec::new();
    let mut start_poses = Vec::with_capacity(joints.len());
    let mut rows = Vec::with_capacity(joints.len());
    for (k, found) in nominal_poses.into_iter().enumerate() {
        match found {
            Ok(p) => {
                start_poses.push(p);
                rows.push(k);
            }
            Err(e) => pending.push(ExcludedRow {
                index: k,
                id: campaign.id(k),
                kind: Exclusion::NotAssembled,
                reason: format!("the nominal FKM fails: {e}"),
            }),
        }
    }
    if rows.len() < 3 {
        return Err(IdentifyError::TooFewRows {
            stage,
            usable: rows.len(),
            total: joints.len(),
            needed: 3,
            why: describe_first(&pending, "the nominal geometry cannot assemble the others"),
        });
    }
    let model_points: Vec<[f64; 3]> = start_poses.iter().map(|p| p.position()).collect();
    let measured: Vec<[f64; 3]> = rows.iter().map(|&k| points[k]).collect();
    let registration = register_points(&measured, &model_points)?.transform;
    let t0 = registration.translation;
    let mut x0 = selection.extract(nominal);
    x0.extend_from_slice(&[0.0, 0.0, 0.0, t0.x, t0.y, t0.z]);
    let new_problem = |used: &[usize]| {
        let used_points: Vec<[f64; 3]> = used.iter().map(|&k| points[k]).collect();
        InverseProblem::new(
            nominal,
            nominal,
            selection,
            used.iter().map(|&k| joints[k]).collect(),
            &used_points,
            registration.rotation,
        )
    };
    // Usually the nominal IKM reaches every registered point at its nominal theta: then one
    // batch evaluation of the residuals over every row both shows it and gives the residuals
    // at the start. Only when it fails are the rows tried one by one, to find those that wait.
    let start_thetas: Vec<f64> = start_poses.iter().map(|p| p.theta).collect();
    let every_row = new_problem(&rows);
    let reached_by_all = every_row.context(&x0).ok().and_then(|context| {
        let mut residuals = vec![0.0; 4 * rows.len()];
        every_row
            .residuals(&context, 0..rows.len(), &start_thetas, &mut residuals)
            .ok()
            .map(|()| residuals)
    });
    let (mut used, mut thetas) = if reached_by_all.is_some() {
        (rows.clone(), start_thetas.clone())
    } else {
        (
            Vec::with_capacity(rows.len()),
            Vec::with_capacity(rows.len()),
        )
    };
    if reached_by_all.is_none() {
        for (j, &k) in rows.iter().enumerate() {
            let seen = registration.apply(points[k]);
            let pose = Pose::new(seen[0], seen[1], seen[2], start_poses[j].theta);
            match model.ikm(&pose) {
                Ok(_) => {
                    used.push(k);
                    thetas.push(start_poses[j].theta);
                }
                Err(e) => pending.push(ExcludedRow {
                    index: k,
                    id: campaign.id(k),
                    kind: Exclusion::OutOfReach,
                    reason: format!(
                        "the registered point is out of reach of the nominal IKM at its nominal theta: {e}"
                    ),
                }),
            }
        }
    }
    pending.sort_by_key(|e| e.index);
    let m = 4 * used.len();
    if m < ns + used.len() {
        return Err(IdentifyError::TooFewResiduals {
            residuals: m,
            parameters: ns + used.len(),
        });
    }
    let columns = with_frame_columns(selection);
    let (problem, residuals) = match reached_by_all {
        Some(residuals) => (every_row, residuals),
        None => {
            let problem = new_problem(&used);
            let mut residuals = vec![0.0; m];
            let context = problem
                .context(&x0)
                .map_err(|_| IdentifyError::NotEvaluable {
                    stage,
                    what: "the nominal geometry",
                })?;
            problem
                .residuals(&context, 0..used.len(), &thetas, &mut residuals)
                .map_err(|_| IdentifyError::NotEvaluable {
                    stage,
                    what: "the IKM at the registered points",
                })?;
            (problem, residuals)
        }
    };
    let before = ResidualStats::of(&residuals);
    let identifiability_before = if analyse {
        let information = reduced_information(&problem, &x0, &thetas, &residuals, &Loss::Squared)
            .map_err(|_| IdentifyError::NotEvaluable {
            stage,
            what: "the joint derivatives at the start",
        })?;
        let identifiability = analyse_information(
            information.as_ref(),
            m,
            crate::solver::sum_of_squares(&residuals),
            m.saturating_sub(ns + used.len()),
            &columns,
            nominal,
            options.solver.rank_rcond,
        )
        .0;
        identifiability.refuse_unless(options.solver.allow_rank_deficient)?;
        Some(identifiability)
    } else {
        None
    };

    // A result with misfit rows (a theta, or K, in a wrong local fit; or a blunder) is solved
    // again with the thetas refined at every step, which rescues starts that crawl along the
    // K-theta valley but settles elsewhere now and then: the better fit of the two is kept.
    let start = Start {
        problem: problem.clone(),
        x: x0.clone(),
        thetas: thetas.clone(),
        used: used.clone(),
        pending: pending.clone(),
    };
    let first = solve_with_pending(start, campaign, options, false);
    let solved = if first.misfit() {
        let mut best = first;
        let second = solve_with_pending(
            Start {
                problem,
                x: x0,
                thetas,
                used,
                pending,
            },
            campaign,
            options,
            true,
        );
        if second.better_than(&best) {
            best = second;
        }
        // Still misfit rows: solve without them, from the better result, and let them back
        // in where they fit its geometry (a theta in a wrong fit is found again from the
        // FKM of its joints there). Each such solve can leave the basin of the last one, so
        // this repeats while it helps. The rows that still do not fit are blunders, listed.
        for _ in 0..MISFIT_RESOLVES {
            if !best.misfit() {
                break;
            }
            let Some(start) = best.without_misfits(campaign) else {
                break;
            };
            let next = solve_with_pending(start, campaign, options, true);
            if !next.better_than(&best) {
                break;
            }
            best = next;
        }
        best
    } else {
        first
    };
    let Solved {
        problem,
        x,
        thetas,
        mut report,
        reseated_thetas,
        used,
        mut excluded,
        ..
    } = solved;
    for row in &mut excluded {
        row.id = campaign.id(row.index);
    }
    let m = 4 * used.len();
    // The nominal's parallelograms with the identified defects (the drawing values and the
    // unselected defects as they are).
    let geometry = selection
        .geometry_of(nominal, &x[..selection.len()])
        .map_err(|_| IdentifyError::NotEvaluable {
            stage: Stage::Solution,
            what: "the identified geometry",
        })?;
    let context = problem
        .context(&x)
        .map_err(|_| IdentifyError::NotEvaluable {
            stage: Stage::Solution,
            what: "the identified geometry",
        })?;
    let mut residuals = vec![0.0; m];
    problem
        .residuals(&context, 0..used.len(), &thetas, &mut residuals)
        .map_err(|_| IdentifyError::NotEvaluable {
            stage: Stage::Solution,
            what: "the IKM at the registered points",
        })?;
    let analysis = match identifiability_before {
        Some(identifiability_before) => {
            let loss = options.solver.loss;
            let information = reduced_information(&problem, &x, &thetas, &residuals, &loss)
                .map_err(|_| IdentifyError::NotEvaluable {
                    stage: Stage::Solution,
                    what: "the joint derivatives",
                })?;
            let noise = problem
                .point_noise(&x, &thetas)
                .ok_or(IdentifyError::NotEvaluable {
                    stage: Stage::Solution,
                    what: "the joint derivatives",
                })?;
            let (identifiability_after, uncertainty) = analyse_information_propagated(
                information.as_ref(),
                m,
                corrected_sum_of_squares(&loss, problem.rows_per_block(), &residuals),
                m.saturating_sub(ns + used.len()),
                &noise,
                &columns,
                &geometry,
                options.solver.rank_rcond,
            );
            report.rank = identifiability_after.rank;
            Some((identifiability_before, identifiability_after, uncertainty))
        }
        None => None,
    };
    let frame = problem.transform(&x);
    let poses = (0..used.len())
        .map(|k| {
            let p = problem
                .plate_position(&context, thetas[k], k)
                .unwrap_or_else(|| problem.position(&context, k));
            Pose::new(p.x, p.y, p.z, thetas[k])
        })
        .collect();
    Ok(InverseFit {
        geometry,
        frame,
        used_rows: used,
        excluded,
        poses,
        before,
        after: ResidualStats::of(&residuals),
        residuals,
        report,
        reseated_thetas,
        analysis,
    })
}

/// "row 4 (`P4`): reason" of the first of `rows`, after `what`.
fn describe_first(rows: &[ExcludedRow], what: &str) -> String {
    match rows.first() {
        Some(row) => format!(
            "{what}: the first, {}: {}",
            crate::error::row_label(row.index, &row.id),
            row.reason
        ),
        None => what.to_owned(),
    }
}

/// A start of [`solve_with_pending`].
struct Start<'a> {
    problem: InverseProblem<'a>,
    x: Vec<f64>,
    thetas: Vec<f64>,
    used: Vec<usize>,
    pending: Vec<ExcludedRow>,
}

/// A solve of the inverse problem with its pending rows admitted where they fit.
struct Solved<'a> {
    problem: InverseProblem<'a>,
    x: Vec<f64>,
    thetas: Vec<f64>,
    report: LmReport,
    reseated_thetas: usize,
    used: Vec<usize>,
    excluded: Vec<ExcludedRow>,
}

impl<'a> Solved<'a> {
    /// Per used row, its position discrepancy (mm^2).
    fn discrepancies(&self) -> Vec<f64> {
        discrepancies(&self.problem, &self.x, &self.thetas)
    }

    /// Not converged, or some row fits far worse than the median row, in the tracker's units
    /// (the mark of a theta, or of K, in a wrong local fit; or of a blunder in the data).
    fn misfit(&self) -> bool {
        if !self.report.termination.converged() {
            return true;
        }
        let mut costs = self.discrepancies();
        costs.sort_by(f64::total_cmp);
        let median = costs[costs.len() / 2];
        costs
            .last()
            .is_some_and(|&worst| !(worst <= MISFIT_RATIO * median.max(1e-24)))
    }

    /// A start without the misfit rows: the result with their thetas taken out, and the
    /// rows moved to the pending list (with the other rows still pending). None when there
    /// is nothing to take out or too little would be left.
    fn without_misfits(&self, campaign: &Campaign) -> Option<Start<'a>> {
        let costs = self.discrepancies();
        let mut sorted = costs.clone();
        sorted.sort_by(f64::total_cmp);
        let ceiling = MISFIT_RATIO * sorted[sorted.len() / 2].max(1e-24);
        let keep: Vec<usize> = (0..self.used.len())
            .filter(|&j| costs[j] <= ceiling)
            .collect();
        let shared = self.problem.shared_count();
        if keep.len() == self.used.len() || 3 * keep.len() < shared {
            return None;
        }
        let mut pending = self.excluded.clone();
        for (j, &k) in self.used.iter().enumerate() {
            if !(costs[j] <= ceiling) {
                pending.push(ExcludedRow {
                    index: k,
                    id: None,
                    kind: Exclusion::Misfit,
                    reason: format!(
                        "it fits far worse than the other rows: its measured point would have to move {:.4} mm to fit, more than {} times the median row's",
                        costs[j].sqrt(),
                        MISFIT_RATIO.sqrt()
                    ),
                });
            }
        }
        pending.sort_by_key(|row| row.index);
        let used: Vec<usize> = keep.iter().map(|&j| self.used[j]).collect();
        let points: Vec<[f64; 3]> = used.iter().map(|&k| campaign.points()[k]).collect();
        let problem = self.problem.with_rows(
            used.iter().map(|&k| campaign.joints()[k]).collect(),
            &points,
        );
        Some(Start {
            problem,
            x: self.x.clone(),
            thetas: keep.iter().map(|&j| self.thetas[j]).collect(),
            used,
            pending,
        })
    }

    /// Converged where `other` did not, or with a lower mean cost per used row.
    fn better_than(&self, other: &Self) -> bool {
        let mean = |s: &Self| s.report.final_sum_of_squares / s.used.len().max(1) as f64;
        match (
            self.report.termination.converged(),
            other.report.termination.converged(),
        ) {
            (true, false) => true,
            (false, true) => false,
            _ => mean(self) < mean(other),
        }
    }
}

/// Per point of `problem`, its position discrepancy at (x, thetas) (mm^2; infinite where it
/// cannot be evaluated).
fn discrepancies(problem: &InverseProblem<'_>, x: &[f64], thetas: &[f64]) -> Vec<f64> {
    let Some(context) = problem.context_at(x) else {
        return vec![f64::INFINITY; problem.points()];
    };
    // Rayon splits a range only while its halves keep the minimum: with 32, a campaign of
    // 120 points runs in two tasks.
    thetas
        .par_iter()
        .enumerate()
        .with_min_len(32)
        .map(|(k, &theta)| problem.position_discrepancy(&context, theta, k))
        .collect()
}

/// The options of one round of at most `iterations`.
fn round_options(options: &IdentifyOptions, iterations: usize) -> LmOptions {
    LmOptions {
        max_iterations: iterations,
        ..options.solver
    }
}

/// Solves from the start, then admits the pending rows that fit the result and solves again
/// with them; the rows still pending are excluded, each with the reason.
fn solve_with_pending<'a>(
    start: Start<'a>,
    campaign: &Campaign,
    options: &IdentifyOptions,
    refine: bool,
) -> Solved<'a> {
    let Start {
        mut problem,
        x,
        thetas,
        mut used,
        mut pending,
    } = start;
    let budget = options.solver.max_iterations.max(1);
    let (mut x, mut thetas, mut report, mut reseated_thetas) =
        solve_in_rounds(&problem, x, thetas, options, budget, refine);
    // Why each row still waiting at the end is out, by row.
    let mut admitted_but_not_added = Vec::new();
    let mut tried = false;
    if !pending.is_empty() && report.termination.converged() {
        tried = true;
        let verdicts = admit_pending(&problem, &x, &thetas, &pending, campaign);
        let mut admitted = Vec::new();
        for (row, verdict) in pending.iter_mut().zip(verdicts) {
            match verdict {
                Ok(theta) => admitted.push((row.index, theta)),
                Err(kind) => row.kind = kind,
            }
        }
        if !admitted.is_empty() {
            let admitted_rows: Vec<usize> = admitted.iter().map(|&(k, _)| k).collect();
            let remaining = budget.saturating_sub(report.iterations);
            let (grown, thetas_grown, used_grown) =
                grow(&problem, &thetas, &used, &admitted, campaign);
            if remaining > 0 {
                let (x_next, thetas_next, next, reseated) =
                    solve_in_rounds(&grown, x.clone(), thetas_grown, options, remaining, refine);
                if next.termination != Termination::InitialEvaluationFailed {
                    // The admitted rows joined the sum of squares: the history jumps there.
                    report.continue_with(&next, 0);
                    reseated_thetas += reseated;
                    (x, thetas) = (x_next, thetas_next);
                    problem = grown;
                    used = used_grown;
                    pending.retain(|row| !admitted_rows.contains(&row.index));
                } else {
                    admitted_but_not_added = admitted_rows;
                }
            } else {
                admitted_but_not_added = admitted_rows;
            }
        }
    }
    let excluded: Vec<ExcludedRow> = pending
        .into_iter()
        .map(|mut row| {
            row.reason.push_str(if !tried {
                "; the solve without it did not converge, so it was not tried again"
            } else if admitted_but_not_added.contains(&row.index) {
                "; it is within reach of the identified geometry, but the solve could not \
                 continue with it (not evaluable, or no iterations left)"
            } else {
                "; nor does it fit the identified geometry like the other rows, at any theta"
            });
            row
        })
        .collect();
    Solved {
        problem,
        x,
        thetas,
        report,
        reseated_thetas,
        used,
        excluded,
    }
}

/// The solve in rounds of at most [`ROUND_ITERATIONS`], with a theta scan between rounds:
/// each theta_k is a one-dimensional unknown with more than one local fit when the geometry is
/// far off (a +-1 deg error can move theta by 25 deg), and a theta on the wrong one leaves the
/// solve crawling. The run ends when a round converges and no theta moves. Returns the shared
/// unknowns, the thetas, the report and how many thetas the scans moved.
fn solve_in_rounds(
    problem: &InverseProblem<'_>,
    x0: Vec<f64>,
    thetas0: Vec<f64>,
    options: &IdentifyOptions,
    budget: usize,
    refine: bool,
) -> (Vec<f64>, Vec<f64>, LmReport, usize) {
    let round = |x: &[f64], thetas: &[f64], cap: usize| {
        levenberg_marquardt_block(problem, x, thetas, &round_options(options, cap), refine)
    };
    let first = round(&x0, &thetas0, ROUND_ITERATIONS.min(budget));
    let (mut x, mut thetas, mut report) = (first.shared, first.private, first.report);
    if report.termination == Termination::InitialEvaluationFailed {
        return (x, thetas, report, 0);
    }
    // The residuals at (x, thetas), as the round left them: each point's cost for the scan.
    let mut residuals = first.residuals;
    let mut reseated_thetas = 0;
    loop {
        let remaining = budget.saturating_sub(report.iterations);
        let changed = reseat_thetas(problem, &x, &mut thetas, &residuals);
        reseated_thetas += changed;
        let resume = changed > 0 || report.termination == Termination::MaxIterations;
        if !resume || remaining == 0 {
            if remaining == 0 && !report.termination.converged() {
                report.termination = Termination::MaxIterations;
            }
            break;
        }
        let next = round(&x, &thetas, ROUND_ITERATIONS.min(remaining));
        if next.report.termination == Termination::InitialEvaluationFailed {
            break;
        }
        // The first entry repeats the last cost of the previous round (or the cost after the
        // rescan, which is lower).
        report.continue_with(&next.report, 1);
        (x, thetas, residuals) = (next.shared, next.private, next.residuals);
    }
    (x, thetas, report, reseated_thetas)
}

/// Scans every theta over a full turn at the current K and frame and moves those whose best
/// fit is much better than their current one. Returns how many moved.
///
/// `residuals` are the problem's residuals at (x, thetas), as the solve returned them: each
/// point's current cost is the sum of its block's squares, the cost the solve minimised, so
/// that no point's IKM is evaluated again to find it.
fn reseat_thetas(
    problem: &InverseProblem<'_>,
    x: &[f64],
    thetas: &mut [f64],
    residuals: &[f64],
) -> usize {
    let Some(context) = problem.context_at(x) else {
        return 0;
    };
    let costs: Vec<f64> = residuals
        .chunks_exact(problem.rows_per_block())
        .map(|block| block.iter().map(|r| r * r).sum())
        .collect();
    let mut sorted = costs.clone();
    sorted.sort_by(f64::total_cmp);
    let floor = OUTLIER_RATIO * sorted[sorted.len() / 2];
    // Points that fit like the bulk are where they belong; only misfits are scanned.
    let misfits: Vec<usize> = (0..problem.points())
        .filter(|&k| costs[k] > floor)
        .collect();
    let moved: Vec<(usize, f64)> = misfits
        .par_iter()
        .filter_map(|&k| {
            let cost = costs[k];
            let current = thetas[k];
            let position = problem.position(&context, k);
            let (best, best_cost) = problem.best_theta(&context, &position, k);
            // Near the edge of the workspace only a sliver of rotations is within reach,
            // which the scan can step over; the FKM of the joints under the current geometry
            // lands in it once the geometry is close. That rotation is the one the
            // assembly-mode convention gives the measurement, so it is taken as soon as it
            // fits better than the current one and lies in another basin.
            if let Ok(pose) = context.model.fkm_cold(&problem.joints(k)) {
                let assembled = problem.point_cost(&context, &position, pose.theta, k);
                let elsewhere =
                    par4_model::wrap_angle(pose.theta - current).abs() > THETA_SCAN_STEP;
                if elsewhere && assembled < cost.min(best_cost / RESEAT_GAIN) {
                    return Some((k, pose.theta));
                }
            }
            (best_cost < RESEAT_GAIN * cost).then_some((k, best))
        })
        .collect();
    for &(k, theta) in &moved {
        thetas[k] = theta;
    }
    moved.len()
}

/// For each pending row under the geometry and frame of x: its best theta when it fits like
/// the bulk, else why not (out of reach at every theta, or a misfit). Candidates for theta:
/// the plate rotation of the FKM of its joints under that geometry (at a good geometry the one
/// the measurement saw, even where only a sliver of rotations is within reach), and the best of
/// a full scan.
fn admit_pending(
    problem: &InverseProblem<'_>,
    x: &[f64],
    thetas: &[f64],
    pending: &[ExcludedRow],
    campaign: &Campaign,
) -> Vec<Result<f64, Exclusion>> {
    let Some(context) = problem.context_at(x) else {
        return vec![Err(Exclusion::OutOfReach); pending.len()];
    };
    let mut bulk = discrepancies(problem, x, thetas);
    bulk.sort_by(f64::total_cmp);
    // A row that fits far worse than the median row is a blunder, not a missing row; the
    // floor keeps exact (noise-free) fits from setting a threshold of zero.
    let ceiling = (MISFIT_RATIO * bulk[bulk.len() / 2]).max(1e-18);
    // A problem of the pending rows alone, to evaluate them with the same code.
    let points: Vec<[f64; 3]> = pending
        .iter()
        .map(|row| campaign.points()[row.index])
        .collect();
    let probe = problem.with_rows(
        pending
            .iter()
            .map(|row| campaign.joints()[row.index])
            .collect(),
        &points,
    );
    let thetas: Vec<Option<f64>> = (0..pending.len())
        .into_par_iter()
        .map(|j| {
            let position = probe.position(&context, j);
            let (mut theta, mut cost) = probe.best_theta(&context, &position, j);
            if let Ok(pose) = context.model.fkm_cold(&probe.joints(j)) {
                let assembled = probe.point_cost(&context, &position, pose.theta, j);
                if assembled < cost {
                    (theta, cost) = (pose.theta, assembled);
                }
            }
            cost.is_finite().then_some(theta)
        })
        .collect();
    let probe_thetas: Vec<f64> = thetas.iter().map(|t| t.unwrap_or(0.0)).collect();
    let found = discrepancies(&probe, x, &probe_thetas);
    thetas
        .into_iter()
        .zip(found)
        .map(|(theta, d)| match theta {
            None => Err(Exclusion::OutOfReach),
            Some(t) if d <= ceiling => Ok(t),
            Some(_) => Err(Exclusion::Misfit),
        })
        .collect()
}

/// The problem with the admitted rows added, in row order, with its thetas and used rows.
fn grow<'a>(
    problem: &InverseProblem<'a>,
    thetas: &[f64],
    used: &[usize],
    admitted: &[(usize, f64)],
    campaign: &Campaign,
) -> (InverseProblem<'a>, Vec<f64>, Vec<usize>) {
    let mut rows: Vec<(usize, f64)> = used
        .iter()
        .zip(thetas)
        .map(|(&k, &theta)| (k, theta))
        .chain(admitted.iter().copied())
        .collect();
    rows.sort_by_key(|&(k, _)| k);
    let points: Vec<[f64; 3]> = rows.iter().map(|&(k, _)| campaign.points()[k]).collect();
    let grown = problem.with_rows(
        rows.iter().map(|&(k, _)| campaign.joints()[k]).collect(),
        &points,
    );
    (
        grown,
        rows.iter().map(|&(_, theta)| theta).collect(),
        rows.iter().map(|&(k, _)| k).collect(),
    )
}
