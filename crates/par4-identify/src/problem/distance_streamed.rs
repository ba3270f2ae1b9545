//! The distance problem of eq. 19 as streamed normal equations: `J^T J`, `J^T r` and the sum
//! of squares accumulated pair by pair, in parallel, without ever storing J or r.
//!
//! With all pairs of N points there are N (N - 1) / 2 residuals: 2 million for N = 2000, whose
//! dense 22-column Jacobian alone would take 350 MB (and the dense solver keeps two, plus the
//! residual vectors). Here the memory is O(N + n^2): the poses and the transposed position
//! sensitivities of the points, and one n x n accumulator per block of pairs.
//!
//! The pairs are split into a fixed number of blocks, independent of the number of threads,
//! and the block results are added in block order, so the sums (and therefore the iterates) do
//! not depend on how rayon schedules the blocks: a run is reproducible bit for bit on any
//! number of cores. Each block has its own preallocated accumulator; the inner loop allocates
//! nothing.

use faer::MatMut;
use par4_model::{EXTENDED_PARAMETER_COUNT, Geometry, Joints, Pose};
use rayon::prelude::*;

use super::point_noise::{PointNoise, distance_point_noise};
use super::tracking::ModeTracker;
use crate::campaign::point_distance;
use crate::selection::SELECTABLE_PARAMETER_COUNT;
use crate::solver::{CompensatedSum, EvaluationFailed, Loss, NormalEquationsProblem};
use crate::{Campaign, ParameterSelection, RowFailure};

/// Number of blocks the pairs are split into: enough for load balance on a few cores (blocks
/// hold about the same number of pairs), few enough that the per-block n x n accumulators and
/// their reduction cost nothing next to the pairs (64 x 29^2 doubles = 430 kB at most).
const BLOCKS: usize = 64;

/// Which pairs the residuals run over.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Pairs<'a> {
    /// Every (a, b) with a < b among `count` points, generated on the fly.
    All { count: usize },
    /// An explicit list.
    Listed(&'a [(usize, usize)]),
}

impl Pairs<'_> {
    /// The pairs as `PairSelection::All` lists them, if `pairs` is exactly that list.
    pub(crate) fn recognise(pairs: &[(usize, usize)], count: usize) -> Pairs<'_> {
        let all = count >= 2
            && pairs.len() == count * (count - 1) / 2
            && (0..count)
                .flat_map(|a| (a + 1..count).map(move |b| (a, b)))
                .zip(pairs)
                .all(|(expected, &got)| expected == got);
        if all {
            Pairs::All { count }
        } else {
            Pairs::Listed(pairs)
        }
    }

    pub(crate) fn len(&self) -> usize {
        match self {
            Pairs::All { count } => count * count.saturating_sub(1) / 2,
            Pairs::Listed(list) => list.len(),
        }
    }

    /// Contiguous blocks of about equal numbers of pairs: ranges of first points a for `All`,
    /// ranges of list positions for `Listed`.
    fn blocks(&self) -> Vec<(usize, usize)> {
        match *self {
            Pairs::All { count } => {
                let total = self.len();
                let mut blocks = Vec::with_capacity(BLOCKS);
                let (mut start, mut done) = (0, 0);
                for a in 0..count {
                    done += count - 1 - a;
                    // Close the block once it holds its share of the pairs.
                    if done * BLOCKS >= (blocks.len() + 1) * total && a + 1 > start {
                        blocks.push((start, a + 1));
                        start = a + 1;
                    }
                }
                if start < count {
                    blocks.push((start, count));
                }
                blocks
            }
            Pairs::Listed(list) => {
                let size = list.len().div_ceil(BLOCKS).max(1);
                (0..list.len())
                    .step_by(size)
                    .map(|s| (s, (s + size).min(list.len())))
                    .collect()
            }
        }
    }

    /// Calls `f(a, b)` for every pair of a block, in order.
    #[inline(always)]
    fn for_each_in(&self, block: (usize, usize), mut f: impl FnMut(usize, usize)) {
        match *self {
            Pairs::All { count } => {
                for a in block.0..block.1 {
                    for b in a + 1..count {
                        f(a, b);
                    }
                }
            }
            Pairs::Listed(list) => {
                for &(a, b) in &list[block.0..block.1] {
                    f(a, b);
                }
            }
        }
    }
}

/// One block's share of the sums.
#[derive(Debug, Clone)]
struct Accumulator {
    /// Upper triangle of `J^T J`, row-major n x n (the lower part stays zero).
    jtj: Vec<f64>,
    jtr: Vec<f64>,
    sum_of_squares: CompensatedSum,
    reduction: CompensatedSum,
}

impl Accumulator {
    fn new(n: usize) -> Self {
        Self {
            jtj: vec![0.0; n * n],
            jtr: vec![0.0; n],
            sum_of_squares: CompensatedSum::default(),
            reduction: CompensatedSum::default(),
        }
    }

    fn clear(&mut self) {
        self.jtj.fill(0.0);
        self.jtr.fill(0.0);
        self.sum_of_squares = CompensatedSum::default();
        self.reduction = CompensatedSum::default();
    }
}

/// The normal equations of the last `normal_equations` call, and where they were computed.
struct NormalMemo {
    x: Vec<f64>,
    jtj: Vec<f64>,
    jtr: Vec<f64>,
    sum_of_squares: f64,
    /// With a robust loss, `|r~|^2` of the corrected residuals.
    weighted_sum_of_squares: f64,
    valid: bool,
}

fn same_point(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(u, v)| u.to_bits() == v.to_bits())
}

/// The distance problem of eq. 19 over the selected parameters, evaluated as normal equations.
///
/// The same model as [`crate::DistanceProblem`] (same mode tracking, same residuals and
/// Jacobian rows), for [`crate::levenberg_marquardt_normal_equations`]. The parallel loops run
/// on the current rayon pool (the global one unless the caller installs another).
pub struct StreamedDistanceProblem<'a> {
    base: [f64; EXTENDED_PARAMETER_COUNT],
    selection: &'a ParameterSelection,
    joints: &'a [Joints],
    points: &'a [[f64; 3]],
    pairs: Pairs<'a>,
    tracker: ModeTracker,
    blocks: Vec<(usize, usize)>,
    accumulators: Vec<Accumulator>,
    /// Per point, dp/dK transposed: n rows of (x, y, z), so that a pair's Jacobian row
    /// `(G_a - G_b) u` reads contiguous memory.
    transposed: Vec<f64>,
    /// Where the trial poses of the tracker were last evaluated successfully.
    evaluated_x: Option<Vec<f64>>,
    /// Whether the tracker's accepted poses are those of the last `normal_equations` point.
    accepted_is_linearised: bool,
    last_reduction: Option<f64>,
    memo: NormalMemo,
    /// The loss of each pair's residual (see [`NormalEquationsProblem::use_loss`]).
    loss: Loss,
}

impl<'a> StreamedDistanceProblem<'a> {
    /// A problem from a geometry (which supplies the unselected parameters and the assembly
    /// modes to track), the campaign, the poses of its rows under that geometry, and the
    /// pairs. When `pairs` is the list of [`crate::PairSelection::All`], the pairs are
    /// generated instead of read.
    ///
    /// # Panics
    /// If `start_poses` does not have one pose per row, or a pair refers to a row that does
    /// not exist (the checks of `identify_distances` exclude both).
    pub fn new(
        geometry: &Geometry,
        selection: &'a ParameterSelection,
        campaign: &'a Campaign,
        start_poses: Vec<Pose>,
        pairs: &'a [(usize, usize)],
    ) -> Self {
        Self::with_pairs(
            geometry,
            selection,
            campaign,
            start_poses,
            Pairs::recognise(pairs, campaign.len()),
        )
    }

    /// [`StreamedDistanceProblem::new`] with every pair (a, b), a < b, of the rows, without a
    /// pair list.
    pub fn all_pairs(
        geometry: &Geometry,
        selection: &'a ParameterSelection,
        campaign: &'a Campaign,
        start_poses: Vec<Pose>,
    ) -> Self {
        let count = campaign.len();
        Self::with_pairs(
            geometry,
            selection,
            campaign,
            start_poses,
            Pairs::All { count },
        )
    }

    fn with_pairs(
        nominal: &Geometry,
        selection: &'a ParameterSelection,
        campaign: &'a Campaign,
        start_poses: Vec<Pose>,
        pairs: Pairs<'a>,
    ) -> Self {
        let (joints, points) = (campaign.joints(), campaign.points());
        assert!(start_poses.len() == joints.len(), "one start pose per row");
        let n = selection.len();
        let blocks = pairs.blocks();
        Self {
            base: nominal.to_extended_vector(),
            selection,
            joints,
            points,
            pairs,
            tracker: ModeTracker::new(nominal, joints, start_poses, selection),
            accumulators: vec![Accumulator::new(n); blocks.len()],
            blocks,
            transposed: vec![0.0; joints.len() * n * 3],
            evaluated_x: None,
            accepted_is_linearised: false,
            last_reduction: None,
            loss: Loss::Squared,
            memo: NormalMemo {
                x: vec![f64::NAN; n],
                jtj: vec![0.0; n * n],
                jtr: vec![0.0; n],
                sum_of_squares: f64::NAN,
                weighted_sum_of_squares: f64::NAN,
                valid: false,
            },
        }
    }

    /// With a robust loss, the sum of squares of the corrected residuals `|r~|^2` at the
    /// point of the last `normal_equations` call (NaN before one).
    pub(crate) fn weighted_sum_of_squares(&self) -> f64 {
        self.memo.weighted_sum_of_squares
    }

    /// The poses of the last `normal_equations` point.
    pub fn poses(&self) -> &[Pose] {
        &self.tracker.accepted_poses
    }

    /// The row and cause of the last evaluation that failed.
    pub fn last_failure(&self) -> Option<&(usize, RowFailure)> {
        self.tracker.last_failure()
    }

    /// How the noise of the measured points reaches the residuals, at the linearisation of
    /// the last `normal_equations` point.
    pub(crate) fn point_noise(&self) -> PointNoise {
        distance_point_noise(
            &self.tracker,
            self.selection.len(),
            self.points,
            match self.pairs {
                Pairs::All { .. } => None,
                Pairs::Listed(list) => Some(list),
            },
        )
    }

    /// D^r of every pair, in the order of [`Self::model_distances`] (the pair order).
    pub fn measured_distances(&self) -> Vec<f64> {
        let points = self.points;
        let mut out = Vec::with_capacity(self.pairs.len());
        for &block in &self.blocks {
            self.pairs.for_each_in(block, |a, b| {
                out.push(point_distance(points[a], points[b]));
            });
        }
        out
    }

    /// D^n of every pair at the poses of the last `normal_equations` point, in pair order:
    /// O(pairs) memory, for reports only.
    pub fn model_distances(&self) -> Vec<f64> {
        let points = &self.tracker.accepted_points;
        let mut out = Vec::with_capacity(self.pairs.len());
        for &block in &self.blocks {
            self.pairs.for_each_in(block, |a, b| {
                out.push(point_distance(points[a], points[b]));
            });
        }
        out
    }

    /// The FKM of every point at x into the tracker's trial poses.
    fn evaluate(&mut self, x: &[f64]) -> Result<(), EvaluationFailed> {
        if self
            .evaluated_x
            .as_deref()
            .is_some_and(|e| same_point(e, x))
        {
            return Ok(());
        }
        // A failed evaluation leaves the trial poses half written.
        self.evaluated_x = None;
        let geometry = self
            .selection
            .geometry(&self.base, x)
            .map_err(|_| EvaluationFailed)?;
        self.tracker
            .evaluate_geometry(&geometry, self.selection, x, self.joints)?;
        self.evaluated_x = Some(x.to_vec());
        Ok(())
    }
}

impl NormalEquationsProblem for StreamedDistanceProblem<'_> {
    fn residual_count(&self) -> usize {
        self.pairs.len()
    }

    fn parameter_count(&self) -> usize {
        self.selection.len()
    }

    fn sum_of_squares(&mut self, x: &[f64]) -> Result<f64, EvaluationFailed> {
        self.last_reduction = None;
        self.evaluate(x)?;
        let with_reduction = self.accepted_is_linearised;
        let (pairs, points) = (self.pairs, self.points);
        let (trial, accepted) = (&self.tracker.trial_points, &self.tracker.accepted_points);
        let loss = self.loss;
        let robust = !loss.is_squared();
        self.accumulators
            .par_iter_mut()
            .zip(&self.blocks)
            .for_each(|(acc, &block)| {
                acc.clear();
                pairs.for_each_in(block, |a, b| {
                    let measured = point_distance(points[a], points[b]);
                    let r = point_distance(trial[a], trial[b]) - measured;
                    if robust {
                        let cost = loss.evaluate(r * r).rho;
                        acc.sum_of_squares.add_product(cost, 1.0);
                        if with_reduction {
                            let r0 = point_distance(accepted[a], accepted[b]) - measured;
                            acc.reduction
                                .add_product(loss.evaluate(r0 * r0).rho - cost, 1.0);
                        }
                        return;
                    }
                    acc.sum_of_squares.add_product(r, r);
                    if with_reduction {
                        // The product form of the dense solver: the residuals at the accepted
                        // point are recomputed from its poses instead of being stored.
                        let r0 = point_distance(accepted[a], accepted[b]) - measured;
                        acc.reduction.add_product(r0 - r, r0 + r);
                    }
                });
            });
        let (mut ss, mut reduction) = (CompensatedSum::default(), CompensatedSum::default());
        for acc in &self.accumulators {
            ss.merge(&acc.sum_of_squares);
            reduction.merge(&acc.reduction);
        }
        let ss = ss.value();
        if with_reduction {
            self.last_reduction = Some(reduction.value());
        }
        // An overflowed product leaves NaN error terms; report it as an infinite cost.
        Ok(if ss.is_nan() { f64::INFINITY } else { ss })
    }

    fn normal_equations(
        &mut self,
        x: &[f64],
        mut jtj: MatMut<'_, f64>,
        jtr: &mut [f64],
    ) -> Result<f64, EvaluationFailed> {
        let n = self.selection.len();
        if !(self.memo.valid && same_point(&self.memo.x, x)) {
            self.memo.valid = false;
            self.accepted_is_linearised = false;
            self.evaluate(x)?;
            self.tracker.accept(x, self.joints, self.selection)?;
            self.accepted_is_linearised = true;
            for (k, t) in self.transposed.chunks_exact_mut(3 * n).enumerate() {
                let s = self.tracker.sensitivity(k);
                for c in 0..n {
                    for r in 0..3 {
                        t[3 * c + r] = s[r * n + c];
                    }
                }
            }
            let (pairs, points, transposed) = (self.pairs, self.points, &self.transposed);
            let model_points = &self.tracker.accepted_points;
            let loss = self.loss;
            let robust = !loss.is_squared();
            self.accumulators
                .par_iter_mut()
                .zip(&self.blocks)
                .for_each(|(acc, &block)| {
                    acc.clear();
                    let mut g = [0.0; SELECTABLE_PARAMETER_COUNT];
                    pairs.for_each_in(block, |a, b| {
                        let (pa, pb) = (model_points[a], model_points[b]);
                        let d = point_distance(pa, pb);
                        let r = d - point_distance(points[a], points[b]);
                        // The corrected pair: J~^T J~ = c_h g g^T and J~^T r~ = c_g g r.
                        let (c_h, c_g) = if robust {
                            acc.sum_of_squares
                                .add_product(loss.evaluate(r * r).rho, 1.0);
                            let corrector = loss.corrector(&[r]);
                            let mut corrected = [r];
                            corrector.correct_residuals(&mut corrected);
                            // In the normal equations the reduction accumulator is free: it
                            // takes the weighted sum of squares.
                            acc.reduction.add_product(corrected[0], corrected[0]);
                            corrector.scalar_factors(r)
                        } else {
                            acc.sum_of_squares.add_product(r, r);
                            (1.0, 1.0)
                        };
                        // Coincident points carry no information on the parameters.
                        if !(d > 0.0) {
                            return;
                        }
                        let u = [
                            (pa[0] - pb[0]) / d,
                            (pa[1] - pb[1]) / d,
                            (pa[2] - pb[2]) / d,
                        ];
                        let ga = &transposed[a * 3 * n..(a + 1) * 3 * n];
                        let gb = &transposed[b * 3 * n..(b + 1) * 3 * n];
                        for ((gc, sa), sb) in g[..n]
                            .iter_mut()
                            .zip(ga.chunks_exact(3))
                            .zip(gb.chunks_exact(3))
                        {
                            *gc = u[0] * (sa[0] - sb[0])
                                + u[1] * (sa[1] - sb[1])
                                + u[2] * (sa[2] - sb[2]);
                        }
                        let g = &mut g[..n];
                        if robust {
                            // sqrt(c_h) g is the corrected row; its gradient factor is then
                            // c_g / sqrt(c_h) (both are 0 together when rho' underflows).
                            let root = c_h.sqrt();
                            let r_corrected = if root > 0.0 { c_g / root * r } else { 0.0 };
                            for gi in g.iter_mut() {
                                *gi *= root;
                            }
                            for (i, &gi) in g.iter().enumerate() {
                                acc.jtr[i] += gi * r_corrected;
                                let row = &mut acc.jtj[i * n + i..(i + 1) * n];
                                for (v, &gj) in row.iter_mut().zip(&g[i..]) {
                                    *v += gi * gj;
                                }
                            }
                            return;
                        }
                        let g = &*g;
                        for (i, &gi) in g.iter().enumerate() {
                            acc.jtr[i] += gi * r;
                            let row = &mut acc.jtj[i * n + i..(i + 1) * n];
                            for (v, &gj) in row.iter_mut().zip(&g[i..]) {
                                *v += gi * gj;
                            }
                        }
                    });
                });
            self.memo.jtj.fill(0.0);
            self.memo.jtr.fill(0.0);
            let mut ss = CompensatedSum::default();
            let mut weighted = CompensatedSum::default();
            for acc in &self.accumulators {
                weighted.merge(&acc.reduction);
                for (m, &v) in self.memo.jtj.iter_mut().zip(&acc.jtj) {
                    *m += v;
                }
                for (m, &v) in self.memo.jtr.iter_mut().zip(&acc.jtr) {
                    *m += v;
                }
                ss.merge(&acc.sum_of_squares);
            }
            for i in 0..n {
                for j in 0..i {
                    self.memo.jtj[i * n + j] = self.memo.jtj[j * n + i];
                }
            }
            let ss = ss.value();
            self.memo.sum_of_squares = if ss.is_nan() { f64::INFINITY } else { ss };
            self.memo.weighted_sum_of_squares = weighted.value();
            self.memo.x.copy_from_slice(x);
            self.memo.valid = true;
        }
        for i in 0..n {
            for j in 0..n {
                jtj[(i, j)] = self.memo.jtj[i * n + j];
            }
        }
        jtr.copy_from_slice(&self.memo.jtr);
        Ok(self.memo.sum_of_squares)
    }

    fn last_reduction(&self) -> Option<f64> {
        self.last_reduction
    }

    fn use_loss(&mut self, loss: Loss) {
        if loss != self.loss {
            self.loss = loss;
            // The memo and the reduction belong to the previous cost.
            self.memo.valid = false;
            self.accepted_is_linearised = false;
            self.last_reduction = None;
        }
    }
}
