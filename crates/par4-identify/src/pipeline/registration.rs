//! The rigid registration the outlier test measures each shot's offset after, and the robust
//! noise estimate of those offsets (see `outliers.rs`): apart, so that the distance solve can
//! make the registration of its solution alongside the analysis there without the two files
//! importing each other.

use par4_model::Pose;

use crate::campaign::{bits_equal, point_distance};
use crate::{RigidTransform, register_points};

/// The median of chi-square with 3 degrees of freedom: the median squared offset of clean
/// shots is this many times the per-coordinate noise variance.
pub(super) const CHI_SQUARE_3_MEDIAN: f64 = 2.365_973_884_375_338;

/// Shots whose offset is above this many robust standard deviations do not take part in the
/// registration that the offsets are measured after (P(chi-square(3) > 16) = 1.1e-3 on clean
/// shots, which lose nothing by it: the registration of the others is as good).
pub(super) const REGISTRATION_CUTOFF: f64 = 4.0;

/// Rounds of the registration without the far shots; each round can only move the frame
/// closer to the bulk, and two already settle the 40 % of bad shots of the cap test.
pub(super) const REGISTRATION_ROUNDS: usize = 4;

/// The noise estimate never falls below this (mm): on noise-free data the offsets are
/// rounding, and a statistic of rounding divided by rounding would fail shots at random.
pub(super) const SCALE_FLOOR_MM: f64 = 1e-4;

/// Fewer shots than this are not tested: the median of a handful is no noise estimate.
pub(super) const MIN_TESTED_SHOTS: usize = 8;

/// The registration the offsets are measured after: of the rows `fit`, then again without
/// those far from the bulk (see [`REGISTRATION_CUTOFF`]); its transform, the robust noise
/// estimate of the plain offsets, and the rows it was last made over.
pub(super) fn register_fit(
    model: &[[f64; 3]],
    points: &[[f64; 3]],
    fit: &[usize],
) -> Option<(RigidTransform, f64, Vec<usize>)> {
    let offset =
        |transform: &RigidTransform, k: usize| point_distance(transform.apply(model[k]), points[k]);
    let mut inliers = fit.to_vec();
    let mut round = 0;
    loop {
        let from: Vec<[f64; 3]> = inliers.iter().map(|&k| model[k]).collect();
        let to: Vec<[f64; 3]> = inliers.iter().map(|&k| points[k]).collect();
        let transform = register_points(&from, &to).ok()?.transform;
        let offsets: Vec<f64> = fit.iter().map(|&k| offset(&transform, k)).collect();
        let scale = robust_scale(&offsets);
        let next: Vec<usize> = fit
            .iter()
            .zip(&offsets)
            .filter(|&(_, &d)| d <= REGISTRATION_CUTOFF * scale)
            .map(|(&k, _)| k)
            .collect();
        round += 1;
        if round == REGISTRATION_ROUNDS || next == inliers || 2 * next.len() < fit.len() {
            return Some((transform, scale, inliers));
        }
        inliers = next;
    }
}

/// The outlier test's registration of a solution, made where the solve ends (alongside the
/// analysis at the solution, which leaves a core idle): of every row with a pose, the model
/// points being the poses' B'_0 (the paper's path). The test takes it when its first round
/// judges the same rows at the same points.
#[derive(Clone)]
pub(crate) struct Registered {
    rows: Vec<usize>,
    model: Vec<[f64; 3]>,
    transform: RigidTransform,
    scale_mm: f64,
    inliers: Vec<usize>,
}

impl Registered {
    /// The transform, noise estimate and last rows of this registration, when it is one of
    /// the rows `fit` at the model points `model` (indexed by row).
    pub(super) fn of(
        &self,
        fit: &[usize],
        model: &[[f64; 3]],
    ) -> Option<(RigidTransform, f64, Vec<usize>)> {
        let same = self.rows == fit
            && self
                .model
                .iter()
                .zip(&self.rows)
                .all(|(m, &k)| model.get(k).is_some_and(|p| bits_equal(m, p)));
        same.then(|| (self.transform, self.scale_mm, self.inliers.clone()))
    }

    /// Row j becomes row `rows[j]`: a solve over a part of the campaign brought back to the
    /// campaign's row numbers.
    pub(crate) fn renumber(&mut self, rows: &[usize]) {
        for row in self.rows.iter_mut().chain(&mut self.inliers) {
            *row = rows[*row];
        }
    }
}

impl std::fmt::Debug for Registered {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Registered")
            .field("rows", &self.rows.len())
            .field("inliers", &self.inliers.len())
            .field("scale_mm", &self.scale_mm)
            .finish_non_exhaustive()
    }
}

/// [`Registered`] for the solution `poses` of the rows whose measured points are `points`;
/// None when too few rows have a pose or they cannot be registered.
pub(crate) fn register_solution(poses: &[Pose], points: &[[f64; 3]]) -> Option<Registered> {
    let model: Vec<[f64; 3]> = poses.iter().map(Pose::position).collect();
    let rows: Vec<usize> = (0..poses.len())
        .filter(|&k| poses[k].x.is_finite())
        .collect();
    if rows.len() < MIN_TESTED_SHOTS {
        return None;
    }
    let (transform, scale_mm, inliers) = register_fit(&model, points, &rows)?;
    Some(Registered {
        model: rows.iter().map(|&k| model[k]).collect(),
        rows,
        transform,
        scale_mm,
        inliers,
    })
}

/// The per-coordinate noise of 3-D offsets, from their median square (robust to up to half
/// of them being gross), at least [`SCALE_FLOOR_MM`].
pub(super) fn robust_scale(offsets: &[f64]) -> f64 {
    let mut values = offsets.to_vec();
    robust_scale_in_place(&mut values)
}

/// [`robust_scale`] reordering `offsets` in place (no allocation).
pub(super) fn robust_scale_in_place(offsets: &mut [f64]) -> f64 {
    let middle = offsets.len() / 2;
    let (_, median, _) = offsets.select_nth_unstable_by(middle, |a, b| a.abs().total_cmp(&b.abs()));
    (*median * *median / CHI_SQUARE_3_MEDIAN)
        .sqrt()
        .max(SCALE_FLOOR_MM)
}
