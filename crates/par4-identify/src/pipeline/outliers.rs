//! Bad shots: the per-shot outlier test, and the loop that leaves the worst failing shot out
//! and solves again from the previous solution while some shot fails, for every formulation
//! (see `docs/robustness.md`).
//!
//! The unit is the measured shot: one bad point spoils every pair it is in, and with the
//! paper's consecutive pairs (2k, 2k+1) a distance cannot tell which of its two shots is bad.
//! Each shot is therefore judged on its own: its measured point against the identified
//! model's point of its joints, the two point sets brought together by a rigid registration
//! that leaves out the shots far from the bulk (so that bad shots do not drag the frame
//! towards them and make good shots look bad). The offset is divided by a robust estimate of
//! the per-coordinate noise, from the median squared offset, and by the leverage of the shot:
//! the offset a shot may show from the uncertainty of the identified geometry alone,
//! S~_k C S~_k^T with S~_k the part of dp/dK at its pose that the registration does not
//! absorb (a change of the geometry that moves every point rigidly is taken out by the
//! registration, not seen in any offset) and C the covariance of the estimates. With
//! consecutive pairs the distances leave the geometry uncertain in directions that move some
//! poses (near the edges of the workspace) by ten to thirty times the noise, and without
//! this term sound shots there fail the test. The covariance is that of the fit scaled to the
//! robust noise estimate (a fit with bad shots in it has a sum of squares that would inflate
//! it and hide them). On clean data with Gaussian noise the square of the statistic is then
//! about chi-square with 3 degrees of freedom, or smaller (a shot in the fit pulls the
//! geometry towards itself). Counting the rigid part as uncertainty of every offset
//! over-discounted most of them, the median that sets the noise estimate came out low, and
//! the shots of little leverage were judged against too small a noise: a tail heavier than
//! chi(3) and false alarms with consecutive pairs.
//!
//! A shot in few distances (one, with the paper's consecutive pairs) is judged as a
//! prediction of the fit without them ([`Deletion`]): its one distance can bend the weakly
//! determined directions of the geometry until it fits, which shrinks its own offset and
//! inflates every other and the noise estimate, and only the shot's position at a geometry
//! its pair did not bend says which of the two shots is bad.
//!
//! Only the worst failing shot is left out at a time: a bad shot bends the geometry, which
//! can push good shots over the threshold (swamping) until it is gone, and the solve
//! without it may bring out another that it hid (masking). A good shot can still have been
//! left out before the bad shot that swamped it: once no shot fails, the shots left out are
//! judged again at the final geometry, as predictions, and those that pass come back (once).

use std::collections::HashMap;

use faer::{Accum, MatMut, MatRef, Par};
use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3};
use par4_model::{
    EXTENDED_PARAMETER_COUNT, Geometry, Joints, Kinematics, PARAMETER_COUNT,
    ParallelogramKinematics, Pose,
};
use rayon::prelude::*;

use super::distances::resolve_distances;
use super::inverse::identify_ikm;
use super::options::{Formulation, IdentifyOptions, OutlierHandling};
use super::positions::identify_positions;
use super::registration::{
    CHI_SQUARE_3_MEDIAN, MIN_TESTED_SHOTS, Registered, SCALE_FLOOR_MM, register_fit, robust_scale,
};
use super::result::{
    Before, ExcludedRow, Exclusion, Identified, NAN_POSE, Outlier, OutlierAction, PositionDetails,
    ResidualStats, ShotTest,
};
use crate::campaign::{SubCampaign, bits_equal, point_distance};
use crate::error::FlaggedShot;
use crate::problem::tracking::PointSensitivities;
use crate::{Campaign, IdentifyError, Loss, ParameterSelection, RigidTransform, Stage};

/// The re-solves inside the exclusion loop stop at this ftol and xtol (or the job's, when
/// looser), and the loop's last result is then solved again to the job's tolerances. From the
/// previous solution the cost falls by some 1e-5 of itself in the second iteration and 1e-9
/// in the third (the four re-solves of the outlier bench's spoiled campaign_a): a re-solve
/// stops after two iterations instead of four or five, within about 1e-3 standard
/// deviations of its optimum, which the statistics of the next round do not feel.
const INTERMEDIATE_TOLERANCE: f64 = 1e-4;

/// A shot in at most this many distances is also judged with its distances deleted from the
/// fit (see [`Deletion`]): with the paper's consecutive pairs every shot is in one. A shot in
/// more distances is seen by the others through all of them and cannot bend the geometry
/// alone; the deletion of many rows would cost a solve of their size per shot.
const MAX_DELETED_PAIRS: usize = 4;

/// A deletion whose rows carry more than this share of the information in some direction
/// (1 - leverage below 1e-6) leaves the geometry undetermined there: not judged by it.
const MIN_DELETION_RESIDUAL_VARIANCE: f64 = 1e-6;

/// Rows per parallel task of the test's per-row work (a few microseconds each).
const ROWS_PER_TASK: usize = 16;

/// Deleted fits per parallel task (each a microsecond or two with campaign_a's 120 shots:
/// a deleted geometry, or the offsets of every shot there and their median).
const DELETIONS_PER_TASK: usize = 16;

/// The statistic and offset of every row, and the scale they are judged by.
struct Evidence {
    statistic: Vec<f64>,
    offset_mm: Vec<f64>,
    scale_mm: f64,
}

/// What the leverage term of the statistic needs: the identified model, the joints, the
/// selected columns of the extended vector, the covariance of their estimates per unit
/// residual variance ((J^T J)^-1, row-major) and the variance of a residual per unit
/// variance of a tracker coordinate (2 for a distance, which has two endpoints; 1 otherwise).
pub(crate) struct Leverage<'a> {
    model: Kinematics,
    joints: &'a [Joints],
    columns: Vec<usize>,
    selection: ParameterSelection,
    covariance: Vec<f64>,
    residual_variance: f64,
    /// The distances of the fit (campaign rows) and the loss it minimised; empty for the
    /// other formulations.
    pairs: Vec<(usize, usize)>,
    loss: Loss,
    /// dp/dK as the solve left it at the same geometry, and the entry of each campaign row
    /// there: taken instead of computed where the row's pose is the one they belong to.
    solved: Option<(&'a PointSensitivities, Vec<Option<usize>>)>,
}

impl<'a> Leverage<'a> {
    /// The leverage of `result`'s estimates, or None when their covariance is not known (a
    /// rank-deficient selection, a fit without residual degrees of freedom).
    fn of(
        result: &'a Identified,
        joints: &'a [Joints],
        formulation: Formulation,
        loss: Loss,
    ) -> Option<Self> {
        let id = &result.identification;
        let sigma = id.uncertainty.sigma.filter(|s| s.is_finite() && *s > 0.0)?;
        // The leverage is that of the model with perfect parallelograms (its rows take dx/dK
        // over the extended vector); a selection of defects has none here.
        if id.selection.has_defects() {
            return None;
        }
        let columns: Vec<usize> = id.selection.indices().to_vec();
        let n = columns.len();
        // (The deletions keep their columns in arrays of the extended vector's length.)
        if n == 0 || n > EXTENDED_PARAMETER_COUNT {
            return None;
        }
        let std = id.uncertainty.std.get(..n)?;
        if std.iter().any(|s| !s.is_finite()) || id.uncertainty.correlation.len() < n {
            return None;
        }
        // Symmetric to the bit (from the upper triangle), so that its rows are its columns.
        let mut covariance = vec![0.0; n * n];
        for i in 0..n {
            for j in i..n {
                let rho = *id.uncertainty.correlation[i].get(j)?;
                let value = std[i] * std[j] * rho / (sigma * sigma);
                covariance[i * n + j] = value;
                covariance[j * n + i] = value;
            }
        }
        let solved = id
            .point_sensitivities
            .as_ref()
            .filter(|s| {
                s.columns == n && bits_equal(&s.geometry, &id.geometry.to_extended_vector())
            })
            .map(|s| (s, s.entries(joints.len())));
        Some(Self {
            solved,
            model: id.geometry.kinematics(),
            joints,
            columns,
            selection: id.selection.clone(),
            covariance,
            residual_variance: match formulation {
                Formulation::Distances => 2.0,
                Formulation::Positions | Formulation::Ikm => 1.0,
            },
            pairs: match formulation {
                Formulation::Distances => id.pairs.clone(),
                Formulation::Positions | Formulation::Ikm => Vec::new(),
            },
            loss,
        })
    }

    /// dp/dK at the pose of row k as the solve left it, when it did for this pose.
    fn solved_entry(&self, k: usize, pose: &Pose) -> Option<&[f64]> {
        let (solved, entry) = self.solved.as_ref()?;
        let i = (*entry.get(k)?)?;
        bits_equal(&pose_values(&solved.poses[i]), &pose_values(pose)).then(|| solved.position(i))
    }

    /// dp/dK at the pose of row k in the selected columns, into `out` (3 rows of n, row
    /// after row); zeros where the sensitivity cannot be evaluated. Those of the solve when
    /// it left them for this pose.
    fn sensitivity_into(&self, k: usize, pose: &Pose, out: &mut [f64]) {
        if let Some(solved) = self.solved_entry(k, pose) {
            out.copy_from_slice(solved);
            return;
        }
        let mut sensitivity = [[0.0; EXTENDED_PARAMETER_COUNT]; 4];
        let evaluated = if self.columns.iter().all(|&c| c < PARAMETER_COUNT) {
            // The 29 columns of K are cheaper than the extended 33 (no tilt derivatives).
            let mut plain = [[0.0; PARAMETER_COUNT]; 4];
            let ok = self
                .model
                .pose_sensitivity_into(pose, &self.joints[k], &mut plain)
                .is_ok();
            for (row, from) in sensitivity.iter_mut().zip(&plain) {
                row[..PARAMETER_COUNT].copy_from_slice(from);
            }
            ok
        } else {
            self.model
                .pose_sensitivity_extended_into(pose, &self.joints[k], &mut sensitivity)
                .is_ok()
        };
        let n = self.columns.len();
        for (a, to) in out.chunks_exact_mut(n).take(3).enumerate() {
            // A tied pair of tilts moves both entries: its column is their sum.
            self.selection.project(&sensitivity[a], to);
            for v in to.iter_mut() {
                if !(evaluated && v.is_finite()) {
                    *v = 0.0;
                }
            }
        }
    }

    /// Per row, the covariance (per unit noise variance, robot frame) of the offset the
    /// registered model point shows from the uncertainty of the estimates and of the
    /// registration: c S~ (J^T J)^-1 S~^T + h, with S~_k = S_k - G_k A the part of dp/dK at
    /// row k that the rigid registration over `inliers` does not absorb (G_k = [-[p_k]x | I]
    /// the first-order rigid motions at p_k, A = (sum G^T G)^-1 sum G^T S over the inliers)
    /// and h = -/+ G_k (sum G^T G)^-1 G_k^T the registration's own leverage on the noise
    /// (minus for a row in the registration, whose noise it fits in part; plus for the
    /// others). Without the projection the geometry directions that move every point
    /// rigidly, which distances cannot see and the registration takes out anyway, would
    /// count as uncertainty of every offset and inflate the statistic's denominator.
    ///
    /// The rows are stacked (3 per shot) so that S~ C is one matrix product per block of
    /// rows; S~ is formed in place of S, which the deletions do not need (a distance's row
    /// u^T (S_a - S_b) equals u^T (S~_a - S~_b): the rigid motions it drops move both ends of
    /// the distance alike to first order).
    ///
    /// With them, each row's offset e_k (robot frame; NaN where the row is not judged) is
    /// judged against V_k = I + spread = L L^T, and e and S~ are whitened by L (L^-1 e and
    /// L^-1 S~, in place of S~) for the deletions.
    fn spreads(
        &self,
        poses: &[Pose],
        model: &[[f64; 3]],
        inliers: &[usize],
        offsets: &[Vector3<f64>],
    ) -> Spreads {
        let n = self.columns.len();
        let width = 3 * n;
        let rows = poses.len();
        let mut s = vec![0.0; rows * width];
        let fill = |(k, out): (usize, &mut [f64])| {
            if poses[k].x.is_finite() {
                self.sensitivity_into(k, &poses[k], out);
            }
        };
        // Copying those the solve left is cheaper than a parallel region.
        if (0..rows).all(|k| !poses[k].x.is_finite() || self.solved_entry(k, &poses[k]).is_some()) {
            s.chunks_exact_mut(width.max(1)).enumerate().for_each(fill);
        } else {
            s.par_chunks_mut(width.max(1))
                .enumerate()
                .with_min_len(ROWS_PER_TASK)
                .for_each(fill);
        }
        let centroid = inliers
            .iter()
            .fold(Vector3::zeros(), |sum, &k| sum + Vector3::from(model[k]))
            / inliers.len().max(1) as f64;
        let arm = |k: usize| Vector3::from(model[k]) - centroid;
        let rigid = |k: usize| -> SMatrix<f64, 3, 6> {
            let mut g = SMatrix::<f64, 3, 6>::zeros();
            g.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&(-arm(k).cross_matrix()));
            g.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&Matrix3::identity());
            g
        };
        // sum G^T G and sum G^T S: G^T = [[p]x ; I] (the cross matrix is skew).
        let mut normal = Matrix6::<f64>::zeros();
        let mut coupling = [0.0; 6 * EXTENDED_PARAMETER_COUNT];
        for &k in inliers {
            let g = rigid(k);
            normal += g.transpose() * g;
            let p = arm(k);
            let sk = &s[k * width..(k + 1) * width];
            let (s0, rest) = sk.split_at(n);
            let (s1, s2) = rest.split_at(n);
            let (c012, c345) = coupling[..6 * n].split_at_mut(3 * n);
            let (c0, rest) = c012.split_at_mut(n);
            let (c1, c2) = rest.split_at_mut(n);
            let (c3, rest) = c345.split_at_mut(n);
            let (c4, c5) = rest.split_at_mut(n);
            for i in 0..n {
                // [p]x S_k, then S_k.
                c0[i] += p[1] * s2[i] - p[2] * s1[i];
                c1[i] += p[2] * s0[i] - p[0] * s2[i];
                c2[i] += p[0] * s1[i] - p[1] * s0[i];
                c3[i] += s0[i];
                c4[i] += s1[i];
                c5[i] += s2[i];
            }
        }
        let Some(normal_inverse) = normal.try_inverse() else {
            return Spreads {
                motions: Vec::new(),
                factors: vec![None; rows],
                normalised: vec![f64::NAN; rows],
                whitened: vec![Vector3::zeros(); rows],
            };
        };
        let mut absorbed = [0.0; 6 * EXTENDED_PARAMETER_COUNT];
        for r in 0..6 {
            for i in 0..n {
                absorbed[r * n + i] = (0..6)
                    .map(|c| normal_inverse[(r, c)] * coupling[c * n + i])
                    .sum();
            }
        }
        let mut in_registration = vec![false; rows];
        for &k in inliers {
            in_registration[k] = true;
        }
        let covariance = MatRef::from_row_major_slice(&self.covariance, n, n);
        let mut spread = vec![Matrix3::zeros(); rows];
        let mut factors = vec![None; rows];
        let mut normalised = vec![f64::NAN; rows];
        let mut whitened = vec![Vector3::zeros(); rows];
        spread
            .par_chunks_mut(ROWS_PER_TASK)
            .zip(s.par_chunks_mut((ROWS_PER_TASK * width).max(1)))
            .zip(factors.par_chunks_mut(ROWS_PER_TASK))
            .zip(normalised.par_chunks_mut(ROWS_PER_TASK))
            .zip(whitened.par_chunks_mut(ROWS_PER_TASK))
            .enumerate()
            .for_each(
                |(block, ((((spread, unabsorbed), factors), normalised), whitened))| {
                    let first = block * ROWS_PER_TASK;
                    for (j, out) in unabsorbed.chunks_exact_mut(width.max(1)).enumerate() {
                        let k = first + j;
                        if !poses[k].x.is_finite() {
                            continue;
                        }
                        // S_k - G_k A with G_k A = -[p]x A_rotation + A_translation.
                        let p = arm(k);
                        let (o0, rest) = out.split_at_mut(n);
                        let (o1, o2) = rest.split_at_mut(n);
                        for (i, ((o0, o1), o2)) in o0.iter_mut().zip(o1).zip(o2).enumerate() {
                            let (a0, a1, a2) = (absorbed[i], absorbed[n + i], absorbed[2 * n + i]);
                            let (a3, a4, a5) = (
                                absorbed[3 * n + i],
                                absorbed[4 * n + i],
                                absorbed[5 * n + i],
                            );
                            *o0 -= p[2] * a1 - p[1] * a2 + a3;
                            *o1 -= p[0] * a2 - p[2] * a0 + a4;
                            *o2 -= p[1] * a0 - p[0] * a1 + a5;
                        }
                    }
                    // S~ C for the block's rows, then each row's S~ C S~^T.
                    let block_rows = 3 * spread.len();
                    let mut weighted = [0.0; 3 * ROWS_PER_TASK * EXTENDED_PARAMETER_COUNT];
                    let weighted = &mut weighted[..block_rows * n];
                    faer::linalg::matmul::matmul(
                        MatMut::from_row_major_slice_mut(weighted, block_rows, n),
                        Accum::Replace,
                        MatRef::from_row_major_slice(unabsorbed, block_rows, n),
                        covariance,
                        1.0,
                        Par::Seq,
                    );
                    for (j, to) in spread.iter_mut().enumerate() {
                        let k = first + j;
                        if !poses[k].x.is_finite() {
                            continue;
                        }
                        let g = rigid(k);
                        let u = &unabsorbed[j * width..(j + 1) * width];
                        let w = &weighted[j * width..(j + 1) * width];
                        let spread = Matrix3::from(products_3x3(w, u, n));
                        let registration = g * normal_inverse * g.transpose();
                        let sign = if in_registration[k] { -1.0 } else { 1.0 };
                        *to = spread * self.residual_variance + registration * sign;
                    }
                    for (j, spread) in spread.iter().enumerate() {
                        let e = offsets[first + j];
                        if !(poses[first + j].x.is_finite() && e.iter().all(|v| v.is_finite())) {
                            continue;
                        }
                        let Some(factor) = (Matrix3::identity() + spread).cholesky() else {
                            continue;
                        };
                        normalised[j] = e.dot(&factor.solve(&e)).sqrt();
                        let lower = factor.l();
                        whitened[j] = lower.solve_lower_triangular(&e).unwrap_or_default();
                        let motion = &mut unabsorbed[j * width..(j + 1) * width];
                        let (m0, rest) = motion.split_at_mut(n);
                        let (m1, m2) = rest.split_at_mut(n);
                        for ((m0, m1), m2) in m0.iter_mut().zip(m1).zip(m2) {
                            let y0 = *m0 / lower[(0, 0)];
                            let y1 = (*m1 - lower[(1, 0)] * y0) / lower[(1, 1)];
                            let y2 =
                                (*m2 - lower[(2, 0)] * y0 - lower[(2, 1)] * y1) / lower[(2, 2)];
                            (*m0, *m1, *m2) = (y0, y1, y2);
                        }
                        factors[j] = Some(factor);
                    }
                },
            );
        Spreads {
            motions: s,
            factors,
            normalised,
            whitened,
        }
    }
}

/// What [`Leverage::spreads`] found, per row: the Cholesky factor L of V = I + the
/// covariance of its offset (per unit noise variance), its normalised offset |L^-1 e| and
/// L^-1 e, where the row is judged and V has a factor (None, NaN and zero otherwise); and,
/// row after row (3 x n each, row-major), the part S~ of dp/dK at its pose that the
/// registration does not absorb, whitened (L^-1 S~) where the row has a factor (`motions`,
/// empty when the registration is degenerate).
struct Spreads {
    motions: Vec<f64>,
    factors: Vec<Option<nalgebra::Cholesky<f64, nalgebra::U3>>>,
    normalised: Vec<f64>,
    whitened: Vec<Vector3<f64>>,
}

/// The statistic of a shot with its own distances deleted from the fit, to first order: the
/// externally studentised form of the test, for the shots in few distances.
///
/// With the paper's disjoint pairs the geometry is weakly determined in directions that move
/// some poses by ten to thirty times the noise, and the one distance of a bad shot can bend
/// it there until that distance fits: the bad shot's own offset shrinks (run 99 of the
/// robustness study at 3 %: a shot 2.94 mm off showed 0.66 mm), every other offset grows by
/// the bend, the robust noise estimate with them (0.09 mm against 0.0087 mm), and no shot
/// fails. Its pair's residual cannot say which of its two shots is bad; only each shot's own
/// position can, at a geometry the pair did not bend. So for each shot k in at most
/// [`MAX_DELETED_PAIRS`] distances D: the geometry without D is x + dx, dx = C J_D^T (I - J_D
/// C J_D^T)^-1 r_D (the exact deletion of rows from a linear least-squares fit, C = (J^T
/// J)^-1 per unit variance, J_D and r_D the rows and residuals of D weighted by the loss's
/// IRLS weights rho'), every offset moves by S~ dx, the noise is estimated again from the
/// moved offsets of the other shots, and k is judged as a prediction of the fit without D,
/// its covariance C + C J_D^T (I - J_D C J_D^T)^-1 J_D C. Deleting the distance of a bad
/// shot unbends the geometry: the noise estimate falls back to the tracker's, the bad shot
/// stands at its gross error, and its good partner (the same deletion) at its noise.
/// Deleting the distance of a good shot changes little: its statistic is then that of the
/// shot in the fit, as on clean data.
struct Deletion<'l, 'a> {
    leverage: &'l Leverage<'a>,
    spreads: &'l Spreads,
}

impl Deletion<'_, '_> {
    /// Per row, the deleted statistic (NaN where it is not computed: rows out of `in_fit`,
    /// in no distance or more than [`MAX_DELETED_PAIRS`], without a factor of V, or whose
    /// deletion leaves the geometry undetermined).
    ///
    /// The deleted geometries are found one per set of deleted distances (the two shots of a
    /// disjoint pair share theirs). With each offset and its motion with the geometry
    /// whitened by [`Leverage::spreads`], the normalised offset at a deleted geometry is
    /// |L^-1 e + L^-1 S~ dx|, and the offsets of every shot at a block of deleted geometries
    /// one matrix product.
    fn statistics(
        self,
        poses: &[Pose],
        model: &[[f64; 3]],
        points: &[[f64; 3]],
        in_fit: &[bool],
    ) -> Vec<f64> {
        let rows = poses.len();
        let mut out = vec![f64::NAN; rows];
        let leverage = self.leverage;
        let n = leverage.columns.len();
        let width = 3 * n;
        let Spreads {
            motions,
            factors,
            whitened,
            ..
        } = self.spreads;
        if motions.is_empty() || leverage.pairs.is_empty() {
            return out;
        }
        // The distances of each row, as far as MAX_DELETED_PAIRS (a row in more is not
        // judged by deletion: its count goes on, its list stops).
        let mut pairs_of = vec![([0; MAX_DELETED_PAIRS], 0_usize); rows];
        for (i, &(a, b)) in leverage.pairs.iter().enumerate() {
            if a < rows && b < rows && in_fit[a] && in_fit[b] {
                for row in [a, b] {
                    let (list, count) = &mut pairs_of[row];
                    if let Some(slot) = list.get_mut(*count) {
                        *slot = i;
                    }
                    *count += 1;
                }
            }
        }

        // The deleted geometries, one for each run of shots deleting the same distances.
        let mut deleted_sets: Vec<&[usize]> = Vec::new();
        let mut deletion_of: Vec<Option<usize>> = vec![None; rows];
        for k in 0..rows {
            let (list, count) = &pairs_of[k];
            if !in_fit[k] || *count == 0 || *count > MAX_DELETED_PAIRS {
                continue;
            }
            let deleted = &list[..*count];
            if deleted_sets.last() != Some(&deleted) {
                deleted_sets.push(deleted);
            }
            deletion_of[k] = Some(deleted_sets.len() - 1);
        }
        if deleted_sets.is_empty() {
            return out;
        }
        // The first row of each deletion's run of shots.
        let mut set_start = vec![rows; deleted_sets.len() + 1];
        for k in (0..rows).rev() {
            if let Some(d) = deletion_of[k] {
                set_start[d] = k;
            }
        }

        let fit: Vec<usize> = (0..rows)
            .filter(|&k| in_fit[k] && factors[k].is_some())
            .collect();
        let motion = |k: usize| &motions[k * width..(k + 1) * width];
        // The rate u^T S~_k of a distance's end k along the unit vector u, from the whitened
        // row: u^T L (L^-1 S~) = (L^T u)^T (L^-1 S~).
        let rate = |k: usize, u: Vector3<f64>, out: &mut [f64]| {
            let along = factors[k].as_ref().map_or(u, |f| f.l().transpose() * u);
            let m = motion(k);
            let (m0, rest) = m.split_at(n);
            let (m1, m2) = rest.split_at(n);
            for (((to, m0), m1), m2) in out.iter_mut().zip(m0).zip(m1).zip(m2) {
                *to = along[0] * m0 + along[1] * m1 + along[2] * m2;
            }
        };
        let motions_transposed = MatRef::from_row_major_slice(motions, 3 * rows, n).transpose();
        // The shot whose normalised offset is the median: a deletion moves the offsets a
        // little, and this shot's stays near the median of the moved ones.
        let median_position = {
            let mut offsets: Vec<(u64, usize)> = fit
                .iter()
                .enumerate()
                .map(|(p, &l)| (whitened[l].norm_squared().to_bits(), p))
                .collect();
            let middle = offsets.len() / 2;
            (!offsets.is_empty()).then(|| offsets.select_nth_unstable(middle).1.1)
        };
        let mut fit_position = vec![None; rows];
        for (p, &l) in fit.iter().enumerate() {
            fit_position[l] = Some(p);
        }

        // One task per block of deletions: their deleted geometries, the whitened motions of
        // every row at each of them (one product), the noise there from the offsets of the
        // shots outside the deleted distances, and each of their shots as a prediction of
        // the fit without its distances.
        let judged: Vec<Vec<(usize, f64)>> = deleted_sets
            .par_chunks(DELETIONS_PER_TASK)
            .enumerate()
            .map(|(block, sets)| {
                let first = block * DELETIONS_PER_TASK;
                let deletions: Vec<Option<DeletedFit>> = sets
                    .iter()
                    .map(|deleted| deleted_fit(leverage, &rate, deleted, model, points))
                    .collect();
                // (A deletion that leaves the geometry undetermined has no step: zeros,
                // never used.)
                let mut steps = vec![0.0; sets.len() * n];
                for (to, deletion) in steps.chunks_exact_mut(n.max(1)).zip(&deletions) {
                    if let Some(deletion) = deletion {
                        to.copy_from_slice(&deletion.step[..n]);
                    }
                }
                let mut moved_by_deletion = vec![0.0; sets.len() * 3 * rows];
                faer::linalg::matmul::matmul(
                    MatMut::from_row_major_slice_mut(&mut moved_by_deletion, sets.len(), 3 * rows),
                    Accum::Replace,
                    MatRef::from_row_major_slice(&steps, sets.len(), n),
                    motions_transposed,
                    1.0,
                    Par::Seq,
                );
                let mut moved = vec![0_u64; fit.len()];
                let mut judged = Vec::new();
                for (j, (deletion, motions)) in deletions
                    .iter()
                    .zip(moved_by_deletion.chunks_exact(3 * rows))
                    .enumerate()
                {
                    let Some(deletion) = deletion.as_ref() else {
                        continue;
                    };
                    for (to, &l) in moved.iter_mut().zip(&fit) {
                        let (w, m) = (whitened[l], &motions[3 * l..3 * l + 3]);
                        *to = Vector3::new(w[0] + m[0], w[1] + m[1], w[2] + m[2])
                            .norm_squared()
                            .to_bits();
                    }
                    // The deleted distances' shots out of the median: above every square.
                    let mut hint = median_position;
                    let mut count = fit.len();
                    for &l in deletion.shots() {
                        if let Some(p) = fit_position[l]
                            && moved[p] != u64::MAX
                        {
                            moved[p] = u64::MAX;
                            count -= 1;
                            if hint == Some(p) {
                                hint = None;
                            }
                        }
                    }
                    if count < MIN_TESTED_SHOTS {
                        continue;
                    }
                    let scale = robust_scale_of_squares(&mut moved, count / 2, hint);
                    // Its shots, in whitened coordinates: with t = L^-1 S~_k C J_D^T, the
                    // covariance L (I + c t F^-1 t^T) L^T (F the factor of I - J_D C J_D^T)
                    // and the offset L (L^-1 e + L^-1 S~_k dx).
                    let d = first + j;
                    for k in set_start[d]..set_start[d + 1] {
                        if deletion_of[k] != Some(d) || factors[k].is_none() {
                            continue;
                        }
                        let m = motion(k);
                        let e = moved_offset(whitened[k], m, &deletion.step[..n]);
                        if deletion.count == 1 {
                            // One distance: V = I + a t t^T with a = c / (1 - J_D C J_D^T),
                            // and e^T V^-1 e = (|e|^2 + a |e x t|^2) / (1 + a |t|^2).
                            let t = Vector3::from(row_products(m, &deletion.spread[..n]));
                            let f = deletion.factor.l()[(0, 0)];
                            let a = leverage.residual_variance / (f * f);
                            let quadratic = (e.norm_squared() + a * e.cross(&t).norm_squared())
                                / (1.0 + a * t.norm_squared());
                            judged.push((k, quadratic.sqrt() / scale));
                            continue;
                        }
                        let mut through = SMatrix::<f64, 3, MAX_DELETED_PAIRS>::zeros();
                        for (c, spread) in deletion.spread.chunks_exact(n.max(1)).enumerate() {
                            let column = row_products(m, spread);
                            for a in 0..3 {
                                through[(a, c)] = column[a];
                            }
                        }
                        let added = through * deletion.factor.solve(&through.transpose());
                        let v = Matrix3::identity()
                            + Matrix3::from_fn(|a, b| added[(a, b)]) * leverage.residual_variance;
                        if let Some(f) = v.cholesky() {
                            judged.push((k, e.dot(&f.solve(&e)).sqrt() / scale));
                        }
                    }
                }
                judged
            })
            .collect();
        for (k, statistic) in judged.into_iter().flatten() {
            out[k] = statistic;
        }
        out
    }
}

/// The fit without the distances `deleted` (indices into the pairs), to first order, from
/// the rows S~ of [`Leverage::spreads`] (`rate(k, u, out)` writes u^T S~_k, n entries); None
/// when their rows carry almost all of the information in some direction.
fn deleted_fit(
    leverage: &Leverage<'_>,
    rate: &impl Fn(usize, Vector3<f64>, &mut [f64]),
    deleted: &[usize],
    model: &[[f64; 3]],
    points: &[[f64; 3]],
) -> Option<DeletedFit> {
    let n = leverage.columns.len();
    let m = deleted.len();
    let (mut ra, mut rb) = (
        [0.0; EXTENDED_PARAMETER_COUNT],
        [0.0; EXTENDED_PARAMETER_COUNT],
    );
    // The weighted rows and residuals of the deleted distances.
    let mut rows_d = [[0.0; EXTENDED_PARAMETER_COUNT]; MAX_DELETED_PAIRS];
    let mut residual_d = SVector::<f64, MAX_DELETED_PAIRS>::zeros();
    let mut shots = [0; 2 * MAX_DELETED_PAIRS];
    for (j, &i) in deleted.iter().enumerate() {
        let (a, b) = leverage.pairs[i];
        shots[2 * j] = a;
        shots[2 * j + 1] = b;
        let pa = Vector3::from(model[a]);
        let pb = Vector3::from(model[b]);
        let distance = (pa - pb).norm();
        let measured = point_distance(points[a], points[b]);
        if !(distance > 0.0) {
            continue;
        }
        let u = (pa - pb) / distance;
        let r = distance - measured;
        let weight = leverage.loss.evaluate(r * r).first.max(0.0).sqrt();
        rate(a, u, &mut ra[..n]);
        rate(b, u, &mut rb[..n]);
        for ((to, ra), rb) in rows_d[j][..n].iter_mut().zip(&ra).zip(&rb) {
            *to = weight * (ra - rb);
        }
        residual_d[j] = weight * r;
    }
    // C J_D^T (column j for distance j), and the information I - J_D C J_D^T padded with
    // the identity (its factor's leading block is that of the m x m matrix, and the padding
    // solves to zero).
    let mut spread = vec![0.0; m * n];
    for (column, row_d) in spread.chunks_exact_mut(n.max(1)).zip(&rows_d) {
        // C J_D^T a row of C at a time (C is symmetric), each entry summed in the order of its
        // own dot product: n independent sums instead of one chain of n^2 additions.
        for (&x, c) in row_d[..n].iter().zip(leverage.covariance.chunks_exact(n)) {
            for (to, c) in column.iter_mut().zip(c) {
                *to += c * x;
            }
        }
    }
    let mut information = SMatrix::<f64, MAX_DELETED_PAIRS, MAX_DELETED_PAIRS>::identity();
    for a in 0..m {
        for b in 0..m {
            information[(a, b)] -= dot(&rows_d[a][..n], &spread[b * n..(b + 1) * n]);
        }
    }
    let factor = information.cholesky()?;
    if (0..m).any(|j| information[(j, j)] < MIN_DELETION_RESIDUAL_VARIANCE) {
        return None;
    }
    let solved = factor.solve(&residual_d);
    let mut step = [0.0; EXTENDED_PARAMETER_COUNT];
    for (r, to) in step[..n].iter_mut().enumerate() {
        *to = (0..m).map(|j| spread[j * n + r] * solved[j]).sum();
    }
    Some(DeletedFit {
        count: m,
        shots,
        step,
        spread,
        factor,
    })
}

/// The fit without some distances, to first order (see [`Deletion`]), over the n selected
/// columns (the arrays' first n entries).
struct DeletedFit {
    /// The number of deleted distances, and the shots they join (two per distance).
    count: usize,
    shots: [usize; 2 * MAX_DELETED_PAIRS],
    /// dx = C J_D^T (I - J_D C J_D^T)^-1 r_D.
    step: [f64; EXTENDED_PARAMETER_COUNT],
    /// C J_D^T, column after column (n entries each, one per deleted distance).
    spread: Vec<f64>,
    /// The Cholesky factor of I - J_D C J_D^T, padded with the identity.
    factor: nalgebra::Cholesky<f64, nalgebra::Const<MAX_DELETED_PAIRS>>,
}

impl DeletedFit {
    fn shots(&self) -> &[usize] {
        &self.shots[..2 * self.count]
    }
}

/// x, y, z and theta of a pose.
fn pose_values(pose: &Pose) -> [f64; 4] {
    [pose.x, pose.y, pose.z, pose.theta]
}

/// The sum of the products of `a` and `b`, in order.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The robot-frame offset e + S~ dx of a shot whose model point moves with the geometry.
fn moved_offset(e: Vector3<f64>, unabsorbed: &[f64], dx: &[f64]) -> Vector3<f64> {
    let motion = row_products(unabsorbed, dx);
    Vector3::new(e[0] + motion[0], e[1] + motion[1], e[2] + motion[2])
}

/// The dot products of the three rows of `rows` (3 x n, row-major) with `v` (n), summed
/// side by side: each in the order of [`dot`], without one chain of additions after the
/// other.
fn row_products(rows: &[f64], v: &[f64]) -> [f64; 3] {
    let n = v.len();
    let (r0, rest) = rows[..3 * n].split_at(n);
    let (r1, r2) = rest.split_at(n);
    let mut sums = [0.0; 3];
    for (((x, a), b), c) in v.iter().zip(r0).zip(r1).zip(r2) {
        sums[0] += a * x;
        sums[1] += b * x;
        sums[2] += c * x;
    }
    sums
}

/// `a b^T` of two 3 x n row-major blocks, the nine sums side by side.
fn products_3x3(a: &[f64], b: &[f64], n: usize) -> [[f64; 3]; 3] {
    let mut sums = [[0.0; 3]; 3];
    for i in 0..n {
        let (bx, by, bz) = (b[i], b[n + i], b[2 * n + i]);
        for (r, row) in sums.iter_mut().enumerate() {
            let x = a[r * n + i];
            row[0] += x * bx;
            row[1] += x * by;
            row[2] += x * bz;
        }
    }
    // (Rows of the array are columns of nalgebra's matrix.)
    [
        [sums[0][0], sums[1][0], sums[2][0]],
        [sums[0][1], sums[1][1], sums[2][1]],
        [sums[0][2], sums[1][2], sums[2][2]],
    ]
}

/// The measured point of each pose: B'_0 of the pose with perfect parallelograms, the
/// reflector (which turns with the plate) of the closure of `reflector`'s model and joints
/// otherwise; NaN where that closure cannot be solved.
fn model_points(
    poses: &[Pose],
    reflector: Option<(&ParallelogramKinematics, &[Joints])>,
) -> Vec<[f64; 3]> {
    match reflector {
        None => poses.iter().map(Pose::position).collect(),
        Some((model, joints)) => poses
            .par_iter()
            .zip(joints)
            .with_min_len(ROWS_PER_TASK)
            .map(|(pose, q)| {
                if !pose.x.is_finite() {
                    return [f64::NAN; 3];
                }
                model
                    .fkm(q, pose)
                    .map_or([f64::NAN; 3], |plate| model.reflector_point(&plate))
            })
            .collect(),
    }
}

/// The outlier statistic of every row with a finite pose: registration and scale come from
/// the rows with `in_fit` set, the offsets of the others are measured against them. None when
/// too few rows are in the fit or they cannot be registered (collinear points). `reflector`
/// is the model with non-perfect parallelograms and the joints, when the geometry has them.
fn evidence(
    points: &[[f64; 3]],
    poses: &[Pose],
    reflector: Option<(&ParallelogramKinematics, &[Joints])>,
    in_fit: &[bool],
    leverage: Option<&Leverage<'_>>,
) -> Option<Evidence> {
    evidence_registered(points, poses, reflector, in_fit, leverage, None)
}

/// [`evidence`], taking the registration from `registered` when it is that of the same rows
/// and model points (`registration::register_solution`).
fn evidence_registered(
    points: &[[f64; 3]],
    poses: &[Pose],
    reflector: Option<(&ParallelogramKinematics, &[Joints])>,
    in_fit: &[bool],
    leverage: Option<&Leverage<'_>>,
    registered: Option<&Registered>,
) -> Option<Evidence> {
    let model = model_points(poses, reflector);
    // A row whose measured point cannot be evaluated is not judged.
    let mut poses = poses.to_vec();
    for (pose, point) in poses.iter_mut().zip(&model) {
        if !point[0].is_finite() {
            *pose = NAN_POSE;
        }
    }
    let poses = poses.as_slice();
    let fit: Vec<usize> = (0..poses.len())
        .filter(|&k| in_fit[k] && poses[k].x.is_finite())
        .collect();
    if fit.len() < MIN_TESTED_SHOTS {
        return None;
    }
    let offset =
        |transform: &RigidTransform, k: usize| point_distance(transform.apply(model[k]), points[k]);
    let (transform, scale_mm, inliers) = match registered.and_then(|r| r.of(&fit, &model)) {
        Some(found) => found,
        None => register_fit(&model, points, &fit)?,
    };
    let offset_mm: Vec<f64> = (0..poses.len())
        .map(|k| {
            if poses[k].x.is_finite() {
                offset(&transform, k)
            } else {
                f64::NAN
            }
        })
        .collect();
    // Each offset against I + c S C S^T in the robot frame (mm, per unit noise variance): the
    // part the uncertainty of the geometry explains is discounted, at the poses where it is
    // large. The geometry error a bad shot causes lies in those same poorly determined
    // directions, so this also discounts what it does to the good shots.
    let spreads = leverage.map(|l| {
        let offsets: Vec<Vector3<f64>> = (0..poses.len())
            .map(|k| {
                if !offset_mm[k].is_finite() {
                    return Vector3::repeat(f64::NAN);
                }
                let seen = transform.apply(model[k]);
                let e = Vector3::from_fn(|c, _| seen[c] - points[k][c]);
                transform.rotation.transpose() * e
            })
            .collect();
        l.spreads(poses, &model, &inliers, &offsets)
    });
    // (A row whose V has no factor keeps its plain offset.)
    let normalised: Vec<f64> = match spreads.as_ref() {
        Some(spreads) => spreads
            .normalised
            .iter()
            .zip(&offset_mm)
            .map(|(&d, &plain)| if d.is_finite() { d } else { plain })
            .collect(),
        None => offset_mm.clone(),
    };
    let in_scale: Vec<f64> = fit.iter().map(|&k| normalised[k]).collect();
    let scale_mm = if leverage.is_some() {
        robust_scale(&in_scale)
    } else {
        scale_mm
    };
    let mut statistic: Vec<f64> = normalised.iter().map(|d| d / scale_mm).collect();
    if let (Some(leverage), Some(spreads)) = (leverage, spreads.as_ref()) {
        let deleted = Deletion { leverage, spreads }.statistics(poses, &model, points, in_fit);
        // A shot in few distances is judged as a prediction of the fit without them: the
        // externally studentised statistic, chi(3)-like on clean data like the other. After
        // a robust fit, which has already down-weighted a bad shot's distance instead of
        // bending the geometry to it, the statistic in the fit sees some bad shots that the
        // deletion (whose prediction covariance grows with the information removed) does
        // not: the larger of the two is taken there.
        let robust = !leverage.loss.is_squared();
        for (t, d) in statistic.iter_mut().zip(deleted) {
            if d.is_finite() && (!robust || d > *t) {
                *t = d;
            }
        }
    }
    Some(Evidence {
        statistic,
        offset_mm,
        scale_mm,
    })
}

/// [`robust_scale`] of offsets given by the bits of their squares (the bits of
/// non-negative numbers sort as the numbers do, and faster), the median being of rank
/// `middle` (entries above it may stand for offsets left out), `hint` the index of one that
/// is likely near it.
fn robust_scale_of_squares(square_bits: &mut [u64], middle: usize, hint: Option<usize>) -> f64 {
    let median = element_of_rank(square_bits, middle, hint);
    (f64::from_bits(median) / CHI_SQUARE_3_MEDIAN)
        .sqrt()
        .max(SCALE_FLOOR_MM)
}

/// The element of rank `middle` of `values` (reordered when the hint does not settle it).
/// With `values[hint]` as pivot, one pass counts the values below and equal to it; when the
/// element is the pivot or one of the few values next to it, one more pass finds it among
/// those, and only otherwise does a full selection run.
fn element_of_rank(values: &mut [u64], middle: usize, hint: Option<usize>) -> u64 {
    /// How far from the pivot, in rank, the second pass looks.
    const NEAR: usize = 8;
    if let Some(pivot) = hint.and_then(|h| values.get(h).copied()) {
        let (mut below, mut equal) = (0, 0);
        for &v in values.iter() {
            below += usize::from(v < pivot);
            equal += usize::from(v == pivot);
        }
        if below <= middle && middle < below + equal {
            return pivot;
        }
        // The k-th largest value below the pivot, or the k-th smallest above it, kept in a
        // short sorted list (nearest to the pivot first).
        let nearest = |k: usize, side: &dyn Fn(u64) -> bool, nearer: &dyn Fn(u64, u64) -> bool| {
            let mut kept = [0_u64; NEAR];
            let mut len = 0;
            for &v in values.iter().filter(|&&v| side(v)) {
                if len == k && !nearer(v, kept[k - 1]) {
                    continue;
                }
                let mut at = len.min(k - 1);
                if len < k {
                    len += 1;
                }
                while at > 0 && nearer(v, kept[at - 1]) {
                    kept[at] = kept[at - 1];
                    at -= 1;
                }
                kept[at] = v;
            }
            kept[k - 1]
        };
        if middle < below && below - middle <= NEAR {
            return nearest(below - middle, &|v| v < pivot, &|a, b| a > b);
        }
        if middle >= below + equal && middle - (below + equal) < NEAR {
            return nearest(middle - (below + equal) + 1, &|v| v > pivot, &|a, b| a < b);
        }
    }
    *values.select_nth_unstable(middle).1
}

/// Rows that the result does not fit whatever the test says: left out for a numerical
/// reason (no geometry could assemble them, the inverse formulation could not reach them) or
/// as misfits by the inverse formulation itself, which are bad shots the test would have found.
fn not_fitted(result: &Identified, rows: usize) -> Vec<bool> {
    let mut out = vec![false; rows];
    for row in left_out_by_formulation(result) {
        if let Some(flag) = out.get_mut(row.index) {
            *flag = true;
        }
    }
    out
}

/// The rows the formulation itself left out, for any reason.
fn left_out_by_formulation(result: &Identified) -> impl Iterator<Item = &ExcludedRow> {
    let inverse_excluded = result.inverse.iter().flat_map(|inverse| &inverse.excluded);
    result
        .identification
        .excluded
        .iter()
        .chain(inverse_excluded)
}

/// The outlier test of `options.outliers` on the result `first` of the formulation: with
/// [`OutlierHandling::Exclude`] the worst failing shot is left out and the formulation solved
/// again from the previous solution, while a shot fails; with [`OutlierHandling::Report`] the
/// failing shots are only listed. The result is `first` itself, with the test recorded, when
/// no shot is left out.
pub(crate) fn test_shots(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    first: Identified,
) -> Result<Identified, IdentifyError> {
    let test = options.outliers;
    if test.handling == OutlierHandling::Keep {
        return Ok(first);
    }
    let rows = campaign.len();
    let numerical = not_fitted(&first, rows);
    let fitted = |result: &Identified, left_out: &[bool]| -> Vec<bool> {
        (0..rows)
            .map(|k| !left_out[k] && !numerical[k] && result.identification.poses[k].x.is_finite())
            .collect()
    };
    let mut left_out = vec![false; rows];
    let initial = fitted(&first, &left_out);
    let shots = initial.iter().filter(|&&f| f).count();
    let cap = (test.max_fraction * shots as f64).floor() as usize;
    // The distances at the nominal of every pair the first result evaluated, by pair: the
    // state before of every re-solve.
    // (Built at the first exclusion: a campaign without bad shots does not pay for it.)
    let mut before_by_pair: Option<HashMap<(usize, usize), f64>> = None;
    // The test of a result that nothing was left out of, which `record` then reuses.
    let mut settled: Option<Evidence> = None;
    let mut found: Vec<(usize, f64, f64)> = Vec::new();
    let mut last_poses = first.identification.poses.clone();
    let mut resolved: Option<Identified> = None;
    let mut readmitted = false;
    loop {
        let current = resolved.as_ref().unwrap_or(&first);
        let in_fit = fitted(current, &left_out);
        let leverage = Leverage::of(
            current,
            campaign.joints(),
            options.formulation,
            options.solver.loss,
        );
        // The shots left out are judged in the same evidence, as predictions at this
        // geometry (their statistics do not enter the registration, the noise estimate nor
        // the deletions, so those of the shots in the fit are as without them): the
        // readmission and the record below need them.
        let judged = judged_poses(campaign, current, &left_out, &last_poses);
        let reflector = reflector_model(current);
        let Some(ev) = evidence_registered(
            campaign.points(),
            &judged,
            reflector.as_ref().map(|m| (m, campaign.joints())),
            &in_fit,
            leverage.as_ref(),
            current.identification.registered.as_ref(),
        ) else {
            break;
        };
        let Some(worst) = (0..rows)
            .filter(|&k| in_fit[k] && ev.statistic[k] > test.threshold)
            .max_by(|&a, &b| ev.statistic[a].total_cmp(&ev.statistic[b]))
        else {
            // Once no shot fails, the shots left out are judged again at this geometry: a
            // good shot that a bad one swamped (pushed over the threshold by bending the
            // geometry) passes now that the bad one is out, and comes back. Once only, so
            // that the loop ends; a shot that fails after it came back is left out again.
            if !readmitted
                && test.handling == OutlierHandling::Exclude
                && current.identification.report.termination.converged()
                && let Some(before_by_pair) = before_by_pair.as_ref()
                && let Some((back, start)) =
                    readmissible(current, &left_out, judged, &ev, test.threshold)
            {
                readmitted = true;
                for &k in &back {
                    left_out[k] = false;
                }
                found.retain(|f| !back.contains(&f.0));
                let next = resolve(
                    nominal,
                    campaign,
                    pairs,
                    options,
                    &start,
                    &first,
                    &left_out,
                    before_by_pair,
                    true,
                )?;
                for (k, pose) in next.identification.poses.iter().enumerate() {
                    if pose.x.is_finite() {
                        last_poses[k] = *pose;
                    }
                }
                resolved = Some(next);
                continue;
            }
            // The record reuses this evidence unless it judges rows this one did not: the
            // misfits of the inverse formulation, which it adds to the shots left out.
            settled = (found.is_empty() || !has_misfits(current)).then_some(ev);
            break;
        };
        let converged = current.identification.report.termination.converged();
        if test.handling == OutlierHandling::Report {
            settled = found.is_empty().then_some(ev);
            break;
        }
        if found.len() >= cap {
            // A fit that did not converge is reported as such, not as bad data.
            if !converged {
                break;
            }
            return Err(too_many(campaign, &found, &ev, &in_fit, shots, cap, test));
        }
        // A fit that did not converge still tells its worst shot: a robust loss's fit can
        // crawl for its whole iteration budget with many bad shots down-weighted but in it
        // (Huber with 10 % bad shots and consecutive pairs: 200 iterations), and the solve
        // from it without them converges. Its statistics are robust to the rest of its
        // error (registration and noise estimate from the bulk of the shots).
        left_out[worst] = true;
        found.push((worst, ev.statistic[worst], ev.offset_mm[worst]));
        let before_by_pair = before_by_pair.get_or_insert_with(|| {
            first
                .identification
                .pairs
                .iter()
                .copied()
                .zip(first.identification.model_distances_before.iter().copied())
                .collect()
        });
        let next = resolve(
            nominal,
            campaign,
            pairs,
            options,
            current,
            &first,
            &left_out,
            before_by_pair,
            true,
        )?;
        for (k, pose) in next.identification.poses.iter().enumerate() {
            if pose.x.is_finite() {
                last_poses[k] = *pose;
            }
        }
        resolved = Some(next);
    }
    // The last re-solve stopped at the loop's tolerance: to the job's from there. The shots
    // were judged at its geometry, which this moves by a small part of a standard deviation.
    let mut current = match (resolved, before_by_pair.as_ref()) {
        (Some(last), Some(before_by_pair)) => resolve(
            nominal,
            campaign,
            pairs,
            options,
            &last,
            &first,
            &left_out,
            before_by_pair,
            false,
        )?,
        (last, _) => last.unwrap_or(first),
    };
    record(
        campaign,
        &mut current,
        &found,
        &left_out,
        &last_poses,
        options,
        settled,
    );
    Ok(current)
}

/// The poses the test judges at the geometry of `current`: those of its fit, and for each shot
/// left out the FKM of its joints from its last pose (NaN where that fails).
fn judged_poses(
    campaign: &Campaign,
    current: &Identified,
    left_out: &[bool],
    last_poses: &[Pose],
) -> Vec<Pose> {
    let mut poses = current.identification.poses.clone();
    if left_out.iter().any(|&l| l) {
        let model = current.identification.geometry.kinematics();
        for k in 0..poses.len() {
            if left_out[k] && last_poses[k].x.is_finite() {
                poses[k] = model
                    .fkm(&campaign.joints()[k], &last_poses[k])
                    .unwrap_or(NAN_POSE);
            }
        }
    }
    poses
}

/// The model with non-perfect parallelograms of `result`'s geometry, when it has a
/// `[parallelogram]` section: its measured points are the reflector's.
fn reflector_model(result: &Identified) -> Option<ParallelogramKinematics> {
    let geometry = &result.identification.geometry;
    geometry
        .parallelogram
        .is_some()
        .then(|| geometry.parallelogram_kinematics())
}

/// True when the inverse formulation left out misfits of its own, which [`record`] judges
/// with the shots the test left out.
fn has_misfits(result: &Identified) -> bool {
    left_out_by_formulation(result).any(|row| row.kind == Exclusion::Misfit)
}

/// The shots left out whose statistic in `ev` (the evidence at the geometry of `current`,
/// their model points `judged` by the FKM of their joints from their last pose, against the
/// registration of the shots in the fit, as predictions: see [`Leverage::spreads`]) is
/// within the threshold, and `current` with those model points to start the solve with
/// them from; None when there is none.
fn readmissible(
    current: &Identified,
    left_out: &[bool],
    judged: Vec<Pose>,
    ev: &Evidence,
    threshold: f64,
) -> Option<(Vec<usize>, Identified)> {
    let back: Vec<usize> = (0..judged.len())
        .filter(|&k| left_out[k] && judged[k].x.is_finite() && ev.statistic[k] <= threshold)
        .collect();
    if back.is_empty() {
        return None;
    }
    let mut start = current.clone();
    start.identification.poses = judged;
    Some((back, start))
}

/// The error of a test that would leave out more than `cap` shots, listing the worst: those
/// left out so far and those failing now, worst first by the statistic they failed with.
fn too_many(
    campaign: &Campaign,
    found: &[(usize, f64, f64)],
    ev: &Evidence,
    in_fit: &[bool],
    shots: usize,
    cap: usize,
    test: super::options::OutlierOptions,
) -> IdentifyError {
    let mut worst: Vec<FlaggedShot> = found
        .iter()
        .map(|&(row, statistic, offset_mm)| FlaggedShot {
            row,
            id: campaign.id(row),
            statistic,
            offset_mm,
        })
        .chain(
            (0..campaign.len())
                .filter(|&k| in_fit[k] && ev.statistic[k] > test.threshold)
                .map(|k| FlaggedShot {
                    row: k,
                    id: campaign.id(k),
                    statistic: ev.statistic[k],
                    offset_mm: ev.offset_mm[k],
                }),
        )
        .collect();
    worst.sort_by(|a, b| b.statistic.total_cmp(&a.statistic));
    IdentifyError::TooManyOutliers {
        shots,
        cap,
        max_fraction: test.max_fraction,
        threshold: test.threshold,
        worst,
    }
}

/// The test at the final result: every row's statistic (the shots left out measured by the
/// FKM of their joints under the final geometry, from their last pose, against the
/// registration of the shots in the fit), the shots left out, and those failing but kept.
fn record(
    campaign: &Campaign,
    result: &mut Identified,
    found: &[(usize, f64, f64)],
    left_out: &[bool],
    last_poses: &[Pose],
    options: &IdentifyOptions,
    settled: Option<Evidence>,
) {
    let test = options.outliers;
    let rows = campaign.len();
    let numerical = not_fitted(result, rows);
    // The inverse formulation's misfits are bad shots it left out itself.
    let mut found = found.to_vec();
    for row in left_out_by_formulation(result) {
        if row.kind == Exclusion::Misfit && !found.iter().any(|&(k, _, _)| k == row.index) {
            found.push((row.index, f64::NAN, f64::NAN));
        }
    }
    let mut poses = result.identification.poses.clone();
    let model = result.identification.geometry.kinematics();
    for &(k, _, _) in &found {
        if last_poses[k].x.is_finite() {
            poses[k] = model
                .fkm(&campaign.joints()[k], &last_poses[k])
                .unwrap_or(NAN_POSE);
        }
    }
    let in_fit: Vec<bool> = (0..rows)
        .map(|k| !left_out[k] && !numerical[k] && result.identification.poses[k].x.is_finite())
        .collect();
    let ev = match settled {
        Some(ev) => ev,
        None => {
            let leverage = Leverage::of(
                result,
                campaign.joints(),
                options.formulation,
                options.solver.loss,
            );
            let reflector = reflector_model(result);
            let Some(ev) = evidence(
                campaign.points(),
                &poses,
                reflector.as_ref().map(|m| (m, campaign.joints())),
                &in_fit,
                leverage.as_ref(),
            ) else {
                return;
            };
            ev
        }
    };
    let found = &found;
    let identification = &mut result.identification;
    identification.outliers = found
        .iter()
        .map(|&(k, statistic, offset_mm)| {
            // A shot the final geometry cannot assemble keeps the figures it failed with.
            let (statistic, offset_mm) = if ev.statistic[k].is_finite() {
                (ev.statistic[k], ev.offset_mm[k])
            } else {
                (statistic, offset_mm)
            };
            Outlier {
                index: k,
                id: campaign.id(k),
                statistic,
                offset_mm,
                action: OutlierAction::Excluded,
            }
        })
        .collect();
    let mut reported: Vec<usize> = (0..rows)
        .filter(|&k| in_fit[k] && ev.statistic[k] > test.threshold)
        .collect();
    reported.sort_by(|&a, &b| ev.statistic[b].total_cmp(&ev.statistic[a]));
    identification
        .outliers
        .extend(reported.into_iter().map(|k| Outlier {
            index: k,
            id: campaign.id(k),
            statistic: ev.statistic[k],
            offset_mm: ev.offset_mm[k],
            action: OutlierAction::Reported,
        }));
    identification.shot_test = Some(ShotTest {
        statistic: ev.statistic,
        offset_mm: ev.offset_mm,
        scale_mm: ev.scale_mm,
        threshold: test.threshold,
    });
}

/// The formulation solved again over the rows of `current` not left out, from its geometry,
/// and the result in the campaign's row numbers, judged against the nominal like `first`.
#[allow(clippy::too_many_arguments)]
fn resolve(
    nominal: &Geometry,
    campaign: &Campaign,
    pairs: &[(usize, usize)],
    options: &IdentifyOptions,
    current: &Identified,
    first: &Identified,
    left_out: &[bool],
    before_by_pair: &HashMap<(usize, usize), f64>,
    intermediate: bool,
) -> Result<Identified, IdentifyError> {
    let loose;
    let options = if intermediate {
        let mut changed = options.clone();
        changed.solver.ftol = options.solver.ftol.max(INTERMEDIATE_TOLERANCE);
        changed.solver.xtol = options.solver.xtol.max(INTERMEDIATE_TOLERANCE);
        loose = changed;
        &loose
    } else {
        options
    };
    let poses = &current.identification.poses;
    let kept: Vec<usize> = (0..campaign.len())
        .filter(|&k| !left_out[k] && poses[k].x.is_finite())
        .collect();
    let sub = SubCampaign::of(campaign, &kept, pairs);
    let n = options.selection.len();
    let start = &current.identification.geometry;
    let before_of = |sub_pairs: &[(usize, usize)]| -> Vec<f64> {
        sub_pairs
            .iter()
            .map(|&(a, b)| {
                before_by_pair
                    .get(&(kept[a], kept[b]))
                    .copied()
                    .unwrap_or(f64::NAN)
            })
            .collect()
    };
    let solved = match options.formulation {
        Formulation::Distances => {
            if sub.pairs.len() < n {
                return Err(IdentifyError::TooFewPairsLeft {
                    stage: Stage::Distances,
                    left: sub.pairs.len(),
                    pairs: pairs.len(),
                    parameters: n,
                    why: format!(
                        "{} shots were left out by the outlier test",
                        left_out.iter().filter(|&&l| l).count()
                    ),
                });
            }
            let before = Before {
                nominal: *nominal,
                model_distances: before_of(&sub.pairs),
                identifiability: first.identification.identifiability_before.clone(),
            };
            let start_poses = kept.iter().map(|&k| poses[k]).collect();
            Identified {
                identification: resolve_distances(
                    start,
                    start_poses,
                    kept_sensitivities(current, &kept),
                    &before,
                    &sub.campaign,
                    &sub.pairs,
                    options,
                )?,
                positions: None,
                inverse: None,
            }
        }
        Formulation::Positions => {
            let found = identify_positions(start, &sub.campaign, &sub.pairs, options)?;
            Identified {
                identification: found.identification,
                positions: Some(PositionDetails {
                    frame: found.frame,
                    positions_before: first
                        .positions
                        .as_ref()
                        .map_or(found.positions_before, |p| p.positions_before),
                    positions_after: found.positions_after,
                }),
                inverse: None,
            }
        }
        Formulation::Ikm => {
            let found = identify_ikm(start, &sub.campaign, &sub.pairs, options)?;
            Identified {
                identification: found.identification,
                positions: None,
                inverse: Some(found.inverse),
            }
        }
    };
    Ok(lift(
        solved,
        &kept,
        campaign.len(),
        pairs.len(),
        nominal,
        first,
        before_by_pair,
    ))
}

/// The derivatives (rows x, y, z, theta) that the solve of `current` left for the poses of
/// the rows `kept`, in that order; None unless it left them for every one at its geometry.
fn kept_sensitivities(current: &Identified, kept: &[usize]) -> Option<Vec<f64>> {
    let id = &current.identification;
    let solved = id.point_sensitivities.as_ref()?;
    if !bits_equal(&solved.geometry, &id.geometry.to_extended_vector()) {
        return None;
    }
    let entry = solved.entries(id.poses.len());
    let mut out = Vec::with_capacity(kept.len() * 4 * solved.columns);
    for &k in kept {
        let i = (*entry.get(k)?)?;
        if !bits_equal(&pose_values(&solved.poses[i]), &pose_values(&id.poses[k])) {
            return None;
        }
        out.extend_from_slice(solved.state(i));
    }
    Some(out)
}

/// A result over the rows `kept` of the campaign, in the campaign's row numbers, with the
/// state before of the nominal and what `first` recorded of the pipeline (its first stage,
/// its restart, the rows it could not assemble).
fn lift(
    mut solved: Identified,
    kept: &[usize],
    rows: usize,
    given_pairs: usize,
    nominal: &Geometry,
    first: &Identified,
    before_by_pair: &HashMap<(usize, usize), f64>,
) -> Identified {
    let id = &mut solved.identification;
    let mut poses = vec![NAN_POSE; rows];
    for (j, &k) in kept.iter().enumerate() {
        poses[k] = id.poses[j];
    }
    id.poses = poses;
    if let Some(sensitivities) = id.point_sensitivities.as_mut() {
        sensitivities.renumber(kept);
    }
    if let Some(registered) = id.registered.as_mut() {
        registered.renumber(kept);
    }
    for pair in &mut id.pairs {
        *pair = (kept[pair.0], kept[pair.1]);
    }
    id.nominal = *nominal;
    id.model_distances_before = id
        .pairs
        .iter()
        .map(|pair| before_by_pair.get(pair).copied().unwrap_or(f64::NAN))
        .collect();
    id.before = ResidualStats::of_differences(&id.model_distances_before, &id.measured_distances);
    id.identifiability_before = first.identification.identifiability_before.clone();
    for row in &mut id.excluded {
        row.index = kept[row.index];
    }
    for row in &first.identification.excluded {
        if !id.excluded.iter().any(|e| e.index == row.index) {
            id.excluded.push(row.clone());
        }
    }
    id.excluded.sort_by_key(|row| row.index);
    id.dropped_pairs = given_pairs - id.pairs.len();
    id.inverse_stage = first.identification.inverse_stage.clone();
    id.restart = first.identification.restart.clone();
    if let Some(inverse) = &mut solved.inverse {
        for k in &mut inverse.used_rows {
            *k = kept[*k];
        }
        for row in &mut inverse.excluded {
            row.index = kept[row.index];
        }
        inverse.nominal = *nominal;
    }
    solved
}

#[cfg(test)]
mod tests {
    use super::super::registration::robust_scale_in_place;
    use super::*;
    use crate::register_points;
    use nalgebra::DMatrix;

    /// What the row-by-row form of [`Leverage::spreads`] finds: per row the covariance of its
    /// offset (per unit noise variance), and, row after row (3 x n each, row-major), S~ and
    /// dp/dK at its pose.
    struct ReferenceSpreads {
        spread: Vec<Matrix3<f64>>,
        unabsorbed: Vec<f64>,
        sensitivity: Vec<f64>,
    }

    /// The row-by-row forms of [`Leverage::spreads`] and [`Deletion::statistics`], as they
    /// were first written.
    impl Leverage<'_> {
        /// Per row, the covariance (per unit noise variance, robot frame) of the offset the
        /// registered model point shows from the uncertainty of the estimates and of the
        /// registration: c S~ (J^T J)^-1 S~^T + h, with S~_k = S_k - G_k A the part of dp/dK at
        /// row k that the rigid registration over `inliers` does not absorb (G_k = [-[p_k]x | I]
        /// the first-order rigid motions at p_k, A = (sum G^T G)^-1 sum G^T S over the inliers)
        /// and h = -/+ G_k (sum G^T G)^-1 G_k^T the registration's own leverage on the noise
        /// (minus for a row in the registration, whose noise it fits in part; plus for the
        /// others). Without the projection the geometry directions that move every point
        /// rigidly, which distances cannot see and the registration takes out anyway, would
        /// count as uncertainty of every offset and inflate the statistic's denominator.
        fn reference_spreads(&self, poses: &[Pose], inliers: &[usize]) -> ReferenceSpreads {
            let n = self.columns.len();
            let rows = poses.len();
            let mut s = vec![0.0; rows * 3 * n];
            for k in 0..rows {
                if poses[k].x.is_finite() {
                    self.sensitivity_into(k, &poses[k], &mut s[k * 3 * n..(k + 1) * 3 * n]);
                }
            }
            let centroid = inliers.iter().fold(Vector3::zeros(), |sum, &k| {
                sum + Vector3::from(poses[k].position())
            }) / inliers.len().max(1) as f64;
            let rigid = |k: usize| -> SMatrix<f64, 3, 6> {
                let p = Vector3::from(poses[k].position()) - centroid;
                let mut g = SMatrix::<f64, 3, 6>::zeros();
                g.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&(-p.cross_matrix()));
                g.fixed_view_mut::<3, 3>(0, 3)
                    .copy_from(&Matrix3::identity());
                g
            };
            let mut normal = Matrix6::<f64>::zeros();
            let mut coupling = DMatrix::<f64>::zeros(6, n);
            for &k in inliers {
                let g = rigid(k);
                normal += g.transpose() * g;
                let sk = DMatrix::from_row_slice(3, n, &s[k * 3 * n..(k + 1) * 3 * n]);
                coupling += g.transpose() * sk;
            }
            let Some(normal_inverse) = normal.try_inverse() else {
                return ReferenceSpreads {
                    spread: vec![Matrix3::zeros(); rows],
                    unabsorbed: Vec::new(),
                    sensitivity: s,
                };
            };
            let absorbed = normal_inverse * coupling;
            let covariance = DMatrix::from_row_slice(n, n, &self.covariance);
            let mut in_registration = vec![false; rows];
            for &k in inliers {
                in_registration[k] = true;
            }
            let mut unabsorbed_all = vec![0.0; rows * 3 * n];
            let spread = (0..rows)
                .map(|k| {
                    if !poses[k].x.is_finite() {
                        return Matrix3::zeros();
                    }
                    let g = rigid(k);
                    let unabsorbed = DMatrix::from_row_slice(3, n, &s[k * 3 * n..(k + 1) * 3 * n])
                        - g * &absorbed;
                    for a in 0..3 {
                        for i in 0..n {
                            unabsorbed_all[k * 3 * n + a * n + i] = unabsorbed[(a, i)];
                        }
                    }
                    let spread = &unabsorbed * &covariance * unabsorbed.transpose();
                    let registration = g * normal_inverse * g.transpose();
                    let sign = if in_registration[k] { -1.0 } else { 1.0 };
                    Matrix3::from_fn(|a, b| spread[(a, b)]) * self.residual_variance
                        + registration * sign
                })
                .collect();
            ReferenceSpreads {
                spread,
                unabsorbed: unabsorbed_all,
                sensitivity: s,
            }
        }

        /// Per row, the deleted statistic (NaN where it is not computed: rows out of `in_fit`,
        /// in no distance or more than [`MAX_DELETED_PAIRS`], or whose deletion leaves the
        /// geometry undetermined). `offsets` are the robot-frame offsets e_k, `factors` the
        /// Cholesky factors of each row's I + spread.
        fn reference_statistics(
            &self,
            reference: &ReferenceSpreads,
            poses: &[Pose],
            points: &[[f64; 3]],
            offsets: &[Vector3<f64>],
            factors: &[Option<nalgebra::Cholesky<f64, nalgebra::U3>>],
            in_fit: &[bool],
        ) -> Vec<f64> {
            let rows = poses.len();
            let mut out = vec![f64::NAN; rows];
            let leverage = self;
            let n = leverage.columns.len();
            if reference.unabsorbed.is_empty() || leverage.pairs.is_empty() {
                return out;
            }
            let mut pairs_of: Vec<Vec<usize>> = vec![Vec::new(); rows];
            for (i, &(a, b)) in leverage.pairs.iter().enumerate() {
                if a < rows && b < rows && in_fit[a] && in_fit[b] {
                    pairs_of[a].push(i);
                    pairs_of[b].push(i);
                }
            }
            let covariance = DMatrix::from_row_slice(n, n, &leverage.covariance);
            let unabsorbed = |k: usize| &reference.unabsorbed[k * 3 * n..(k + 1) * 3 * n];
            let sensitivity = |k: usize| &reference.sensitivity[k * 3 * n..(k + 1) * 3 * n];
            let fit: Vec<usize> = (0..rows)
                .filter(|&k| in_fit[k] && factors[k].is_some())
                .collect();
            // Each offset and its motion with the geometry, whitened by its covariance once
            // (L^-1 e and L^-1 S~ with V = L L^T): the normalised offset at a deleted geometry is
            // then |L^-1 e + L^-1 S~ dx|, n multiply-adds per coordinate.
            let mut whitened = vec![Vector3::zeros(); rows];
            let mut whitened_motion = vec![0.0; rows * 3 * n];
            for &l in &fit {
                let Some(f) = factors[l].as_ref() else {
                    continue;
                };
                let lower = f.l();
                whitened[l] = lower
                    .solve_lower_triangular(&offsets[l])
                    .unwrap_or_default();
                let motion = DMatrix::from_row_slice(3, n, unabsorbed(l));
                for i in 0..n {
                    let column = Vector3::new(motion[(0, i)], motion[(1, i)], motion[(2, i)]);
                    let w = lower.solve_lower_triangular(&column).unwrap_or_default();
                    for a in 0..3 {
                        whitened_motion[l * 3 * n + a * n + i] = w[a];
                    }
                }
            }
            let mut moved = vec![0.0; fit.len()];
            let mut dx = vec![0.0; n];
            // The two shots of a disjoint pair delete the same distance: the deleted geometry and
            // its noise estimate are computed once for both.
            let mut last: Option<(Vec<usize>, f64)> = None;
            for k in 0..rows {
                let deleted = &pairs_of[k];
                if !in_fit[k] || deleted.is_empty() || deleted.len() > MAX_DELETED_PAIRS {
                    continue;
                }
                let m = deleted.len();
                // The weighted rows and residuals of the deleted distances.
                let mut rows_d = DMatrix::<f64>::zeros(m, n);
                let mut residual_d = nalgebra::DVector::<f64>::zeros(m);
                for (j, &i) in deleted.iter().enumerate() {
                    let (a, b) = leverage.pairs[i];
                    let pa = Vector3::from(poses[a].position());
                    let pb = Vector3::from(poses[b].position());
                    let model = (pa - pb).norm();
                    let measured = point_distance(points[a], points[b]);
                    if !(model > 0.0) {
                        continue;
                    }
                    let u = (pa - pb) / model;
                    let r = model - measured;
                    let weight = leverage.loss.evaluate(r * r).first.max(0.0).sqrt();
                    let (sa, sb) = (sensitivity(a), sensitivity(b));
                    for c in 0..n {
                        let d: f64 = (0..3).map(|x| u[x] * (sa[x * n + c] - sb[x * n + c])).sum();
                        rows_d[(j, c)] = weight * d;
                    }
                    residual_d[j] = weight * r;
                }
                let spread_d = &covariance * rows_d.transpose(); // n x m
                let information = nalgebra::DMatrix::<f64>::identity(m, m) - &rows_d * &spread_d;
                let Some(factor) = information.clone().cholesky() else {
                    continue;
                };
                if (0..m).any(|j| information[(j, j)] < MIN_DELETION_RESIDUAL_VARIANCE) {
                    continue;
                }
                let step = &spread_d * factor.solve(&residual_d);
                dx.copy_from_slice(step.as_slice());
                // The noise again, from the offsets at the deleted geometry of the shots outside
                // the deleted distances.
                let scale = match &last {
                    Some((set, scale)) if set == deleted => *scale,
                    _ => {
                        let mut count = 0;
                        for &l in &fit {
                            if deleted.iter().any(|&i| {
                                let (a, b) = leverage.pairs[i];
                                a == l || b == l
                            }) {
                                continue;
                            }
                            let motion = &whitened_motion[l * 3 * n..(l + 1) * 3 * n];
                            moved[count] = moved_offset(whitened[l], motion, &dx).norm();
                            count += 1;
                        }
                        if count < MIN_TESTED_SHOTS {
                            continue;
                        }
                        let scale = robust_scale_in_place(&mut moved[..count]);
                        last = Some((deleted.clone(), scale));
                        scale
                    }
                };
                // Shot k as a prediction of the fit without its distances.
                let e = moved_offset(offsets[k], unabsorbed(k), &dx);
                let s_k = DMatrix::from_row_slice(3, n, unabsorbed(k));
                let through = &s_k * &spread_d; // 3 x m
                let added = &through * factor.solve(&through.transpose());
                let v = Matrix3::identity()
                    + reference.spread[k]
                    + Matrix3::from_fn(|a, b| added[(a, b)]) * leverage.residual_variance;
                if let Some(f) = v.cholesky() {
                    out[k] = e.dot(&f.solve(&e)).sqrt() / scale;
                }
            }
            out
        }
    }

    fn pose(p: [f64; 3]) -> Pose {
        Pose::new(p[0], p[1], p[2], 0.0)
    }

    /// Points on a 5 x 5 x 4 grid, moved by a rigid transform, with a small deterministic
    /// pattern of offsets as noise.
    fn grid() -> (Vec<Pose>, Vec<[f64; 3]>, RigidTransform) {
        let frame = RigidTransform::from_euler_zyx(0.3, -0.2, 1.1, [1000.0, -200.0, 50.0]);
        let mut poses = Vec::new();
        let mut points = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                for l in 0..4 {
                    let p = [
                        100.0 * i as f64 - 200.0,
                        90.0 * j as f64,
                        -400.0 - 60.0 * l as f64,
                    ];
                    let k = points.len() as f64;
                    let noise = [
                        0.01 * (1.7 * k).sin(),
                        0.01 * (2.3 * k).cos(),
                        0.01 * (0.7 * k + 0.4).sin(),
                    ];
                    let seen = frame.apply(p);
                    poses.push(pose(p));
                    points.push(std::array::from_fn(|c| seen[c] + noise[c]));
                }
            }
        }
        (poses, points, frame)
    }

    /// campaign_a identified with consecutive or all pairs, with some shots moved by
    /// millimetres, kept in the fit, and the inputs of the statistic at its solution.
    fn identified_campaign_a(
        pairs: crate::PairSelection,
        loss: Loss,
    ) -> (Campaign, Vec<(usize, usize)>, Identified, IdentifyOptions) {
        let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
        let nominal = Geometry::load(fixtures.join("par4_nominal.toml")).expect("nominal");
        let data = crate::read_measurements(
            &fixtures.join("campaign_a/points.csv"),
            &crate::CsvFormat::default(),
        )
        .expect("campaign_a");
        let clean = Campaign::from_measurements(&data).expect("campaign_a");
        let mut points = clean.points().to_vec();
        for (row, offset) in [
            (7, [1.2, -0.9, 0.8]),
            (30, [-2.0, 0.5, 1.5]),
            (61, [0.3, 2.2, -0.4]),
        ] {
            for c in 0..3 {
                points[row][c] += offset[c];
            }
        }
        let campaign = Campaign::new(clean.joints().to_vec(), points).expect("campaign");
        let pairs = pairs.pairs(campaign.len()).expect("pairs");
        let mut options = IdentifyOptions::default();
        options.solver.loss = loss;
        let identification =
            crate::identify_distances(&nominal, &campaign, &pairs, &options).expect("identified");
        let first = Identified {
            identification,
            positions: None,
            inverse: None,
        };
        (campaign, pairs, first, options)
    }

    #[test]
    fn stacked_statistics_equal_the_row_by_row_ones() {
        for (selection, loss) in [
            (crate::PairSelection::Consecutive, Loss::Squared),
            (
                crate::PairSelection::Consecutive,
                Loss::Cauchy { scale: 0.02 },
            ),
            (crate::PairSelection::All, Loss::Squared),
        ] {
            let (campaign, _, first, options) = identified_campaign_a(selection.clone(), loss);
            let poses = &first.identification.poses;
            let rows = poses.len();
            let leverage = Leverage::of(&first, campaign.joints(), options.formulation, loss)
                .expect("leverage");
            // One shot out of the fit and out of the registration, as after an exclusion.
            let mut in_fit = vec![true; rows];
            in_fit[30] = false;
            let inliers: Vec<usize> = (0..rows).filter(|&k| k != 30 && k != 61).collect();
            let model: Vec<[f64; 3]> = poses.iter().map(Pose::position).collect();
            let reference = leverage.reference_spreads(poses, &inliers);
            let close = |a: f64, b: f64, what: &str| {
                assert!(
                    (a - b).abs() <= 1e-10 * (1.0 + b.abs()),
                    "{what}: {a} against {b} ({selection:?}, {loss:?})"
                );
            };
            let frame = register_points(
                &inliers
                    .iter()
                    .map(|&k| poses[k].position())
                    .collect::<Vec<_>>(),
                &inliers
                    .iter()
                    .map(|&k| campaign.points()[k])
                    .collect::<Vec<_>>(),
            )
            .expect("registration")
            .transform;
            let offsets: Vec<Vector3<f64>> = (0..rows)
                .map(|k| {
                    let seen = frame.apply(poses[k].position());
                    frame.rotation.transpose()
                        * Vector3::from_fn(|c, _| seen[c] - campaign.points()[k][c])
                })
                .collect();
            let stacked = leverage.spreads(poses, &model, &inliers, &offsets);
            let factors: Vec<_> = (0..rows)
                .map(|k| (Matrix3::identity() + reference.spread[k]).cholesky())
                .collect();
            let n = leverage.columns.len();
            assert_eq!(stacked.motions.len(), reference.unabsorbed.len());
            for k in 0..rows {
                let (Some(fast), Some(slow)) = (&stacked.factors[k], &factors[k]) else {
                    panic!("row {k} has no factor ({selection:?}, {loss:?})");
                };
                // V = L L^T, the offset against it, and L^-1 S~.
                let (v, v_reference) = (
                    fast.l() * fast.l().transpose(),
                    slow.l() * slow.l().transpose(),
                );
                for a in 0..3 {
                    for b in 0..3 {
                        close(v[(a, b)], v_reference[(a, b)], "spread");
                    }
                }
                let e = offsets[k];
                close(
                    stacked.normalised[k],
                    e.dot(&slow.solve(&e)).sqrt(),
                    "normalised offset",
                );
                let s_k = DMatrix::from_row_slice(
                    3,
                    n,
                    &reference.unabsorbed[k * 3 * n..(k + 1) * 3 * n],
                );
                let lower = DMatrix::from_fn(3, 3, |a, b| slow.l()[(a, b)]);
                let whitened = lower.solve_lower_triangular(&s_k).expect("triangular");
                for a in 0..3 {
                    for i in 0..n {
                        close(
                            stacked.motions[k * 3 * n + a * n + i],
                            whitened[(a, i)],
                            "whitened motion",
                        );
                    }
                }
            }
            let slow = leverage.reference_statistics(
                &reference,
                poses,
                campaign.points(),
                &offsets,
                &factors,
                &in_fit,
            );
            let fast = Deletion {
                leverage: &leverage,
                spreads: &stacked,
            }
            .statistics(poses, &model, campaign.points(), &in_fit);
            let mut computed = 0;
            for (k, (a, b)) in fast.iter().zip(&slow).enumerate() {
                assert_eq!(a.is_finite(), b.is_finite(), "row {k}: {a} against {b}");
                if b.is_finite() {
                    close(*a, *b, "deleted statistic");
                    computed += 1;
                }
            }
            // Consecutive pairs: most shots in the fit are judged by the deletion (not 30,
            // out of the fit, nor its partner 31, left in no distance); all pairs: none, each
            // shot being in 118 distances.
            match selection {
                crate::PairSelection::Consecutive => {
                    assert!(computed >= 100 && !fast[31].is_finite(), "{computed}")
                }
                _ => assert_eq!(computed, 0),
            }
        }
    }

    /// The leverage takes dp/dK from the solve where it left them: they are those it would
    /// compute, and a row whose pose is not the solve's is computed.
    #[test]
    fn sensitivities_left_by_the_solve_are_those_of_its_poses() {
        for selection in [crate::PairSelection::Consecutive, crate::PairSelection::All] {
            let (campaign, _, first, options) =
                identified_campaign_a(selection.clone(), Loss::Squared);
            let poses = &first.identification.poses;
            let of = || {
                Leverage::of(
                    &first,
                    campaign.joints(),
                    options.formulation,
                    options.solver.loss,
                )
                .expect("leverage")
            };
            let (cached, mut computed) = (of(), of());
            computed.solved = None;
            let n = cached.columns.len();
            let (mut a, mut b) = (vec![0.0; 3 * n], vec![0.0; 3 * n]);
            for (k, pose) in poses.iter().enumerate() {
                assert!(
                    cached.solved_entry(k, pose).is_some(),
                    "row {k} ({selection:?})"
                );
                cached.sensitivity_into(k, pose, &mut a);
                computed.sensitivity_into(k, pose, &mut b);
                for (x, y) in a.iter().zip(&b) {
                    assert!(
                        (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                        "row {k}: {x} against {y}"
                    );
                }
            }
            // Another pose of row 0 is not the solve's.
            let moved = Pose::new(poses[0].x + 0.5, poses[0].y, poses[0].z, poses[0].theta);
            assert!(cached.solved_entry(0, &moved).is_none());
        }
    }

    #[test]
    fn leverage_rows_are_the_derivatives_of_the_model_points_over_the_selection() {
        // The extended selection ties opposite tilts: one column moves two entries of the
        // extended vector, and its derivative is the sum of theirs.
        let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
        let nominal = Geometry::load(fixtures.join("par4_nominal.toml")).expect("nominal");
        let data = crate::read_measurements(
            &fixtures.join("campaign_a/points.csv"),
            &crate::CsvFormat::default(),
        )
        .expect("campaign_a");
        let campaign = Campaign::from_measurements(&data).expect("campaign_a");
        let pairs = crate::PairSelection::All
            .pairs(campaign.len())
            .expect("pairs");
        let options = IdentifyOptions {
            selection: ParameterSelection::extended_default(),
            ..IdentifyOptions::default()
        };
        let identification =
            crate::identify_distances(&nominal, &campaign, &pairs, &options).expect("identified");
        let first = Identified {
            identification,
            positions: None,
            inverse: None,
        };
        let leverage = Leverage::of(
            &first,
            campaign.joints(),
            options.formulation,
            options.solver.loss,
        )
        .expect("leverage");
        let id = &first.identification;
        let selection = &options.selection;
        let values = selection.extract(&id.geometry);
        let n = values.len();
        for k in [0, 37, 101] {
            let pose = id.poses[k];
            let mut rows = vec![0.0; 3 * n];
            leverage.sensitivity_into(k, &pose, &mut rows);
            for i in 0..n {
                let h = 1e-6;
                let at = |d: f64| {
                    let mut v = values.clone();
                    v[i] += d;
                    let g = selection.geometry_of(&id.geometry, &v).expect("geometry");
                    g.kinematics()
                        .fkm(&campaign.joints()[k], &pose)
                        .expect("fkm")
                        .position()
                };
                let (plus, minus) = (at(h), at(-h));
                for a in 0..3 {
                    let numeric = (plus[a] - minus[a]) / (2.0 * h);
                    assert!(
                        (rows[a * n + i] - numeric).abs() <= 1e-5 * (1.0 + numeric.abs()),
                        "row {k}, column {} ({}), coordinate {a}: {} against {numeric}",
                        i,
                        selection.names()[i],
                        rows[a * n + i]
                    );
                }
            }
        }
    }

    #[test]
    fn a_gross_shot_stands_out_and_does_not_drag_the_others() {
        let (poses, mut points, _) = grid();
        points[17][1] += 2.0;
        points[42][0] -= 1.5;
        let in_fit = vec![true; poses.len()];
        let ev = evidence(&points, &poses, None, &in_fit, None).expect("enough shots");
        // The noise pattern has an rms of about 0.01 mm per coordinate.
        assert!(
            (0.004..0.015).contains(&ev.scale_mm),
            "scale {} mm",
            ev.scale_mm
        );
        assert!(
            (ev.offset_mm[17] - 2.0).abs() < 0.05,
            "{}",
            ev.offset_mm[17]
        );
        assert!(
            (ev.offset_mm[42] - 1.5).abs() < 0.05,
            "{}",
            ev.offset_mm[42]
        );
        let worst_good = (0..poses.len())
            .filter(|&k| k != 17 && k != 42)
            .map(|k| ev.statistic[k])
            .fold(0.0_f64, f64::max);
        // The registration without the two gross shots leaves the others at noise level.
        assert!(worst_good < 4.0, "a good shot at {worst_good}");
        assert!(ev.statistic[17] > 100.0 && ev.statistic[42] > 100.0);
    }

    #[test]
    fn rows_out_of_the_fit_are_measured_against_the_others() {
        let (poses, mut points, _) = grid();
        points[5][2] += 3.0;
        let mut in_fit = vec![true; poses.len()];
        in_fit[5] = false;
        in_fit[6] = false;
        let ev = evidence(&points, &poses, None, &in_fit, None).expect("enough shots");
        assert!((ev.offset_mm[5] - 3.0).abs() < 0.05);
        assert!(ev.statistic[6] < 4.0);
    }

    #[test]
    fn noise_free_shots_are_judged_against_the_floor() {
        let (poses, _, frame) = grid();
        let points: Vec<[f64; 3]> = poses.iter().map(|p| frame.apply(p.position())).collect();
        let ev =
            evidence(&points, &poses, None, &vec![true; poses.len()], None).expect("enough shots");
        assert_eq!(ev.scale_mm, SCALE_FLOOR_MM);
        assert!(ev.statistic.iter().all(|&t| t < 1e-3), "{:?}", ev.statistic);
    }

    /// The loop judges the shots at re-solves stopped at [`INTERMEDIATE_TOLERANCE`] and the
    /// result is solved again to the job's tolerances: judged again at the final geometry,
    /// the same shots fail and the statistics differ by little.
    #[test]
    fn shots_judged_in_the_loop_are_judged_alike_at_the_final_geometry() {
        for selection in [crate::PairSelection::Consecutive, crate::PairSelection::All] {
            let (campaign, pairs, first, options) =
                identified_campaign_a(selection.clone(), Loss::Squared);
            let rows = campaign.len();
            let nominal = first.identification.nominal;
            let first_poses = first.identification.poses.clone();
            let result = test_shots(&nominal, &campaign, &pairs, &options, first).expect("tested");
            let id = &result.identification;
            assert!(id.report.termination.converged(), "{selection:?}");
            let mut excluded: Vec<usize> = id
                .outliers
                .iter()
                .filter(|o| o.action == OutlierAction::Excluded)
                .map(|o| o.index)
                .collect();
            excluded.sort_unstable();
            assert_eq!(excluded, [7, 30, 61], "{selection:?}");
            let recorded = id.shot_test.as_ref().expect("the test is recorded");
            let left_out: Vec<bool> = (0..rows).map(|k| excluded.contains(&k)).collect();
            let in_fit: Vec<bool> = (0..rows)
                .map(|k| !left_out[k] && id.poses[k].x.is_finite())
                .collect();
            let judged = judged_poses(&campaign, &result, &left_out, &first_poses);
            let leverage = Leverage::of(
                &result,
                campaign.joints(),
                options.formulation,
                options.solver.loss,
            );
            let again = evidence(campaign.points(), &judged, None, &in_fit, leverage.as_ref())
                .expect("evidence at the final geometry");
            let mut worst: f64 = 0.0;
            for k in 0..rows {
                let (a, b) = (again.statistic[k], recorded.statistic[k]);
                assert_eq!(a.is_finite(), b.is_finite(), "row {k}");
                if a.is_finite() {
                    worst = worst.max((a - b).abs());
                    assert_eq!(
                        a > recorded.threshold,
                        b > recorded.threshold,
                        "row {k}: {a} at the final geometry, {b} in the loop"
                    );
                }
            }
            println!("{selection:?}: statistics moved by at most {worst:.2e}");
            assert!(worst <= 1e-3, "{selection:?}: {worst}");
        }
    }

    /// The median found from a pivot is the one of a full selection, wherever the pivot is
    /// and with ties.
    #[test]
    fn a_median_found_near_its_hint_is_the_median() {
        let mut next = crate::test_support::xorshift(0x9e37_79b9_7f4a_7c15);
        let mut settled_by_the_hint = 0;
        for case in 0..2000 {
            let len = 1 + (next() % 130) as usize;
            // Few distinct values in some cases, so that ties occur.
            let spread = if case % 3 == 0 { 7 } else { 1 << 40 };
            let values: Vec<u64> = (0..len).map(|_| next() % spread).collect();
            let mut sorted = values.clone();
            sorted.sort_unstable();
            let want = sorted[len / 2];
            for hint in [
                None,
                Some((next() % len as u64) as usize),
                values.iter().position(|&v| v == want),
            ] {
                let mut work = values.clone();
                assert_eq!(
                    element_of_rank(&mut work, len / 2, hint),
                    want,
                    "case {case}, hint {hint:?}"
                );
                let mut again = values.clone();
                if hint.is_some()
                    && element_of_rank(&mut again, len / 2, hint) == want
                    && again == values
                {
                    settled_by_the_hint += 1;
                }
            }
        }
        // (The hint settles a share of the cases without reordering the values.)
        assert!(settled_by_the_hint > 1000, "{settled_by_the_hint}");
        // Entries above every value stand for values left out: the element of rank
        // remaining / 2 is the median of the others.
        for case in 0..500 {
            let len = 10 + (next() % 120) as usize;
            let mut values: Vec<u64> = (0..len).map(|_| next() % (1 << 40)).collect();
            let removed = 1 + (next() % 4) as usize;
            for _ in 0..removed {
                let at = (next() % len as u64) as usize;
                values[at] = u64::MAX;
            }
            let kept: Vec<u64> = values.iter().copied().filter(|&v| v != u64::MAX).collect();
            let mut sorted = kept.clone();
            sorted.sort_unstable();
            let want = sorted[kept.len() / 2];
            let hint = values.iter().position(|&v| v != u64::MAX);
            assert_eq!(
                element_of_rank(&mut values, kept.len() / 2, hint),
                want,
                "case {case}"
            );
        }
    }

    #[test]
    fn too_few_shots_are_not_tested() {
        let (poses, points, _) = grid();
        let mut in_fit = vec![false; poses.len()];
        in_fit[..MIN_TESTED_SHOTS - 1].fill(true);
        assert!(evidence(&points, &poses, None, &in_fit, None).is_none());
    }
}
