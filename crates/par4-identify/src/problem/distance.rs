//! The distance problem of eq. 19: r_k(K) = D^n_k(K) - D^r_k over the measured pairs, with the
//! dense pairs x parameters Jacobian dr_k/dK = u_k^T (dp_a/dK - dp_b/dK).

use faer::{Mat, MatMut, MatRef};
use par4_model::{EXTENDED_PARAMETER_COUNT, Geometry, Joints, Pose};

use super::measured_distances;
use super::point_noise::{PointNoise, distance_point_noise};
use super::tracking::{ModeTracker, PointSensitivities};
use crate::campaign::point_distance;
use crate::selection::SELECTABLE_PARAMETER_COUNT;
use crate::solver::{EvaluationFailed, LeastSquaresProblem};
use crate::{Campaign, ParameterSelection, RowFailure};

/// The nested least-squares problem of eq. 19 over the selected parameters.
///
/// Every residual evaluation runs the FKM of every point under the trial geometry, started
/// from the first-order prediction of its pose, so each point stays in the assembly mode it had
/// under the nominal geometry (see the tracking rules in `tracking.rs`). A trial where some
/// point cannot be followed is reported to the solver as an evaluation failure, which shrinks
/// the trust region instead of aborting.
pub struct DistanceProblem<'a> {
    base: [f64; EXTENDED_PARAMETER_COUNT],
    selection: &'a ParameterSelection,
    joints: &'a [Joints],
    points: &'a [[f64; 3]],
    pairs: &'a [(usize, usize)],
    measured: Vec<f64>,
    tracker: ModeTracker,
    /// Per pair, the unit vector from b to a at the last Jacobian.
    directions: Vec<[f64; 3]>,
    /// The last successful residual evaluation, and the last Jacobian: the solver and the
    /// analysis around it ask for both at the same points (x0, the solution) more than once.
    residual_memo: Memo<Vec<f64>>,
    jacobian_memo: Memo<Mat<f64>>,
}

/// Pairs whose Jacobian rows are formed together before they are written to the columns.
const PAIRS_PER_BLOCK: usize = 64;

/// Largest Jacobian (entries) kept in the memo.
const JACOBIAN_MEMO_ENTRIES: usize = 20_000;

/// A value and the unknowns it was computed at.
struct Memo<T> {
    x: Vec<f64>,
    value: T,
    valid: bool,
}

impl<T> Memo<T> {
    fn new(n: usize, value: T) -> Self {
        Self {
            x: vec![f64::NAN; n],
            value,
            valid: false,
        }
    }

    fn hit(&self, x: &[f64]) -> bool {
        self.valid
            && self
                .x
                .iter()
                .zip(x)
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }

    fn store(&mut self, x: &[f64]) {
        self.x.copy_from_slice(x);
        self.valid = true;
    }
}

impl<'a> DistanceProblem<'a> {
    /// A problem from a geometry (which supplies the unselected parameters and the assembly
    /// modes to track), the campaign, the poses of its rows under that geometry, and the pairs.
    ///
    /// # Panics
    /// If `start_poses` does not have one pose per row.
    pub fn new(
        geometry: &Geometry,
        selection: &'a ParameterSelection,
        campaign: &'a Campaign,
        start_poses: Vec<Pose>,
        pairs: &'a [(usize, usize)],
    ) -> Self {
        assert_eq!(start_poses.len(), campaign.len(), "one start pose per row");
        let joints = campaign.joints();
        Self {
            base: geometry.to_extended_vector(),
            selection,
            joints,
            points: campaign.points(),
            pairs,
            measured: measured_distances(campaign.points(), pairs),
            tracker: ModeTracker::new(geometry, joints, start_poses, selection),
            directions: vec![[0.0; 3]; pairs.len()],
            residual_memo: Memo::new(selection.len(), vec![0.0; pairs.len()]),
            jacobian_memo: Memo::new(
                selection.len(),
                if pairs.len() * selection.len() <= JACOBIAN_MEMO_ENTRIES {
                    Mat::zeros(pairs.len(), selection.len())
                } else {
                    Mat::zeros(0, 0)
                },
            ),
        }
    }

    /// The pairs of measurement rows.
    pub fn pairs(&self) -> &[(usize, usize)] {
        self.pairs
    }

    /// The measured distances D^r.
    pub fn measured(&self) -> &[f64] {
        &self.measured
    }

    /// The poses of the last accepted iterate.
    pub fn poses(&self) -> &[Pose] {
        &self.tracker.accepted_poses
    }

    /// The row and cause of the last evaluation that failed.
    pub fn last_failure(&self) -> Option<&(usize, RowFailure)> {
        self.tracker.last_failure()
    }

    /// Starts the problem at `x`, the unknowns of the geometry it was built at, whose start
    /// poses are the solution there and `sensitivities` their derivatives (see
    /// [`ModeTracker::warm`]): the solver's first residuals and Jacobian at `x` are formed
    /// from them, with no FKM and no sensitivity computed. False (and nothing changed) when
    /// the tracker refuses them.
    pub(crate) fn warm(&mut self, x: &[f64], sensitivities: Vec<f64>) -> bool {
        if !self.tracker.warm(x, sensitivities) {
            return false;
        }
        let points = &self.tracker.accepted_points;
        for (k, &(a, b)) in self.pairs.iter().enumerate() {
            self.residual_memo.value[k] = point_distance(points[a], points[b]) - self.measured[k];
        }
        self.residual_memo.store(x);
        true
    }

    /// The point sensitivities of the last Jacobian, taken out of the problem (see
    /// [`ModeTracker::take_point_sensitivities`]); `geometry` is the geometry of its unknowns.
    pub(crate) fn take_point_sensitivities(
        &mut self,
        geometry: &Geometry,
    ) -> Option<PointSensitivities> {
        self.jacobian_memo.valid = false;
        self.tracker
            .take_point_sensitivities(geometry.to_extended_vector())
    }

    /// [`Self::point_noise`] from `jacobian`, this problem's (uncorrected) Jacobian at the
    /// last linearisation: C = G^T J, 3 rows per point, is accumulated pair by pair from the
    /// rows of J already formed, and the coupling is sum over the points of C_a^T C_a. The same sum as from the
    /// sensitivities, in another order, without forming each pair's row a second time
    /// (twice per pair, once from each end): for all pairs of campaign_a the sensitivity route
    /// costs more than the solve's Jacobian.
    pub(crate) fn point_noise_from_jacobian(&self, jacobian: MatRef<'_, f64>) -> PointNoise {
        let n = self.selection.len();
        debug_assert_eq!(jacobian.shape(), (self.pairs.len(), n));
        // The measured unit vector of every pair, zero (and not counted) where the two
        // measured points coincide, whose distance has no direction.
        let mut trace = 0.0;
        let measured_directions: Vec<[f64; 3]> = self
            .pairs
            .iter()
            .map(|&(a, b)| {
                let (pa, pb) = (self.points[a], self.points[b]);
                let d = point_distance(pa, pb);
                if d > 0.0 {
                    trace += 2.0;
                    [
                        (pa[0] - pb[0]) / d,
                        (pa[1] - pb[1]) / d,
                        (pa[2] - pb[2]) / d,
                    ]
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        // C_a = sum_k G_k,a^T J_k, per point a three rows of n (row-major), by `point_rows`.
        // Once per solve, so on the heap: n is up to the selectable count with the defects.
        let stride = n.max(1);
        let rows = 3 * self.points.len();
        let mut c = vec![0.0; rows * stride];
        point_rows(self.pairs, &measured_directions, jacobian, n, &mut c);
        // J^T G G^T J = C^T C = sum_a C_a^T C_a: the lower triangle by one product, mirrored.
        let c = MatRef::from_row_major_slice_with_stride(&c, rows, n, stride);
        let mut lower = Mat::<f64>::zeros(n, n);
        faer::linalg::matmul::triangular::matmul(
            lower.as_mut(),
            faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
            faer::Accum::Replace,
            c.transpose(),
            faer::linalg::matmul::triangular::BlockStructure::Rectangular,
            c,
            faer::linalg::matmul::triangular::BlockStructure::Rectangular,
            1.0,
            faer::Par::Seq,
        );
        let mut coupling = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                coupling[i * n + j] = lower[(i, j)];
                coupling[j * n + i] = lower[(i, j)];
            }
        }
        PointNoise { coupling, trace }
    }

    /// How the noise of the measured points reaches the residuals, at the linearisation of
    /// the last Jacobian.
    pub(crate) fn point_noise(&self) -> PointNoise {
        distance_point_noise(
            &self.tracker,
            self.selection.len(),
            self.points,
            Some(self.pairs),
        )
    }
}

impl LeastSquaresProblem for DistanceProblem<'_> {
    fn residual_count(&self) -> usize {
        self.pairs.len()
    }

    /// Every row is formed and written, zero rows included.
    fn writes_every_jacobian_entry(&self) -> bool {
        true
    }

    fn parameter_count(&self) -> usize {
        self.selection.len()
    }

    fn residuals(&mut self, x: &[f64], residuals: &mut [f64]) -> Result<(), EvaluationFailed> {
        if self.residual_memo.hit(x) {
            residuals.copy_from_slice(&self.residual_memo.value);
            return Ok(());
        }
        // A failed evaluation leaves the trial poses half written.
        self.residual_memo.valid = false;
        let geometry = self
            .selection
            .geometry(&self.base, x)
            .map_err(|_| EvaluationFailed)?;
        self.tracker
            .evaluate_geometry(&geometry, self.selection, x, self.joints)?;
        let points = &self.tracker.trial_points;
        for (k, &(a, b)) in self.pairs.iter().enumerate() {
            residuals[k] = point_distance(points[a], points[b]) - self.measured[k];
        }
        self.residual_memo.value.copy_from_slice(residuals);
        self.residual_memo.store(x);
        Ok(())
    }

    fn jacobian(
        &mut self,
        x: &[f64],
        mut jacobian: MatMut<'_, f64>,
    ) -> Result<(), EvaluationFailed> {
        if self.jacobian_memo.hit(x) {
            // The accepted state is still at x: only `accept` moves it.
            jacobian.copy_from(&self.jacobian_memo.value);
            return Ok(());
        }
        self.jacobian_memo.valid = false;
        // The solver only asks for the Jacobian at the point it has just accepted.
        self.tracker.accept(x, self.joints, self.selection)?;
        let n = self.selection.len();
        let points = &self.tracker.accepted_points;
        for (k, &(a, b)) in self.pairs.iter().enumerate() {
            let (pa, pb) = (points[a], points[b]);
            let d = point_distance(pa, pb);
            // The distance gradient is the unit vector between the two points; a pair of
            // coincident points carries no information on the parameters.
            self.directions[k] = if d > 0.0 {
                [
                    (pa[0] - pb[0]) / d,
                    (pa[1] - pb[1]) / d,
                    (pa[2] - pb[2]) / d,
                ]
            } else {
                [0.0; 3]
            };
        }
        // Each row is u^T (dp_a/dK - dp_b/dK): a combination of three contiguous rows of the
        // sensitivities, which vectorises. The rows of a block of pairs are formed in a small
        // row-major buffer and then written column by column, because faer stores columns
        // contiguously: writing across a row of a 7140-row Jacobian would touch n cache lines
        // per residual.
        // The paper's selections and the tilts fit the buffer of the extended vector, as
        // before the defects; a selection with defects takes the wider one.
        if n <= EXTENDED_PARAMETER_COUNT {
            write_rows::<EXTENDED_PARAMETER_COUNT>(
                self.pairs,
                &self.directions,
                &self.tracker,
                n,
                jacobian.as_mut(),
            )?;
        } else {
            write_rows::<SELECTABLE_PARAMETER_COUNT>(
                self.pairs,
                &self.directions,
                &self.tracker,
                n,
                jacobian.as_mut(),
            )?;
        }
        // Copying a large Jacobian (all pairs: 7140 x 22) into the memo at every iteration
        // costs more than the two recomputations it would save.
        if self.pairs.len() * n <= JACOBIAN_MEMO_ENTRIES {
            self.jacobian_memo.value.copy_from(&jacobian);
            self.jacobian_memo.store(x);
        }
        Ok(())
    }
}

/// Whether the per-pair loops below may run with AVX2: their entries are independent, so the
/// wider vectors only do more of them at once (no fused multiply-add, no change of order: the
/// same bits as the portable build). Detected once and cached by the standard library.
#[cfg(target_arch = "x86_64")]
fn wide_vectors() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// The Jacobian rows u^T (dp_a/dK - dp_b/dK) of every pair into `jacobian`, through a
/// row-major buffer of `PAIRS_PER_BLOCK` rows of `W` >= n entries on the stack.
fn write_rows<const W: usize>(
    all_pairs: &[(usize, usize)],
    all_directions: &[[f64; 3]],
    tracker: &ModeTracker,
    n: usize,
    jacobian: MatMut<'_, f64>,
) -> Result<(), EvaluationFailed> {
    #[cfg(target_arch = "x86_64")]
    if wide_vectors() {
        // SAFETY: the processor has AVX2 (checked just above), all that the function enables.
        #[allow(unsafe_code)]
        return unsafe { write_rows_avx2::<W>(all_pairs, all_directions, tracker, n, jacobian) };
    }
    write_rows_portable::<W>(all_pairs, all_directions, tracker, n, jacobian)
}

/// [`write_rows_portable`] compiled with AVX2.
///
/// # Safety
/// The processor must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
unsafe fn write_rows_avx2<const W: usize>(
    all_pairs: &[(usize, usize)],
    all_directions: &[[f64; 3]],
    tracker: &ModeTracker,
    n: usize,
    jacobian: MatMut<'_, f64>,
) -> Result<(), EvaluationFailed> {
    write_rows_portable::<W>(all_pairs, all_directions, tracker, n, jacobian)
}

/// [`write_rows`] in the instructions of the build's target.
#[inline(always)]
fn write_rows_portable<const W: usize>(
    all_pairs: &[(usize, usize)],
    all_directions: &[[f64; 3]],
    tracker: &ModeTracker,
    n: usize,
    mut jacobian: MatMut<'_, f64>,
) -> Result<(), EvaluationFailed> {
    let mut rows = [[0.0; W]; PAIRS_PER_BLOCK];
    for (block, (pairs, directions)) in all_pairs
        .chunks(PAIRS_PER_BLOCK)
        .zip(all_directions.chunks(PAIRS_PER_BLOCK))
        .enumerate()
    {
        for ((row, &(a, b)), u) in rows.iter_mut().zip(pairs).zip(directions) {
            pair_row(
                &mut row[..n],
                tracker.sensitivity(a),
                tracker.sensitivity(b),
                *u,
            );
        }
        let start = block * PAIRS_PER_BLOCK;
        for c in 0..n {
            let column = jacobian
                .as_mut()
                .col_mut(c)
                .try_as_col_major_mut()
                .ok_or(EvaluationFailed)?
                .as_slice_mut();
            for (entry, row) in column[start..start + pairs.len()].iter_mut().zip(&rows) {
                *entry = row[c];
            }
        }
    }
    Ok(())
}

/// One pair's Jacobian row u^T (dp_a/dK - dp_b/dK) into `row` (n entries), from the
/// sensitivity rows x, y, z of its two points (`sa`, `sb`, row-major with n columns).
///
/// Every slice is cut to n first and the entries are indexed in one counted loop, so that the
/// loop vectorises; a chain of six zipped iterators here stayed scalar, at about 15
/// instructions per entry, the largest share of a Jacobian of all pairs.
#[inline(always)]
fn pair_row(row: &mut [f64], sa: &[f64], sb: &[f64], u: [f64; 3]) {
    let n = row.len();
    let (xa, ya, za) = (&sa[..n], &sa[n..2 * n], &sa[2 * n..3 * n]);
    let (xb, yb, zb) = (&sb[..n], &sb[n..2 * n], &sb[2 * n..3 * n]);
    for c in 0..n {
        row[c] = u[0] * (xa[c] - xb[c]) + u[1] * (ya[c] - yb[c]) + u[2] * (za[c] - zb[c]);
    }
}

/// C = G^T J of the point-noise coupling into `c` (zeroed, per point three rows of
/// `stride` >= n entries, row-major): C_a = sum over the pairs k of a of +-w_k J_k, with w_k the
/// measured unit vector of pair k (`directions`) and J_k its row of `jacobian`.
fn point_rows(
    pairs: &[(usize, usize)],
    directions: &[[f64; 3]],
    jacobian: MatRef<'_, f64>,
    n: usize,
    c: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if wide_vectors() {
        // SAFETY: the processor has AVX2 (checked just above), all that the function enables.
        #[allow(unsafe_code)]
        unsafe {
            point_rows_avx2(pairs, directions, jacobian, n, c)
        };
        return;
    }
    point_rows_portable(pairs, directions, jacobian, n, c);
}

/// [`point_rows_portable`] compiled with AVX2.
///
/// # Safety
/// The processor must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
unsafe fn point_rows_avx2(
    pairs: &[(usize, usize)],
    directions: &[[f64; 3]],
    jacobian: MatRef<'_, f64>,
    n: usize,
    c: &mut [f64],
) {
    point_rows_portable(pairs, directions, jacobian, n, c);
}

/// [`point_rows`] in the instructions of the build's target. The rows of J are gathered a
/// block of pairs at a time from its columns (as `jacobian` writes them), so that every update
/// is a contiguous run of n entries.
#[inline(always)]
fn point_rows_portable(
    pairs: &[(usize, usize)],
    directions: &[[f64; 3]],
    jacobian: MatRef<'_, f64>,
    n: usize,
    c: &mut [f64],
) {
    let stride = n.max(1);
    let mut block_buffer = vec![0.0; PAIRS_PER_BLOCK * stride];
    for (block, (pairs, directions)) in pairs
        .chunks(PAIRS_PER_BLOCK)
        .zip(directions.chunks(PAIRS_PER_BLOCK))
        .enumerate()
    {
        let start = block * PAIRS_PER_BLOCK;
        for j in 0..n {
            let column = jacobian.col(j).subrows(start, pairs.len());
            for (row, &value) in block_buffer.chunks_exact_mut(stride).zip(column.iter()) {
                row[j] = value;
            }
        }
        for ((&(a, b), w), row) in pairs
            .iter()
            .zip(directions)
            .zip(block_buffer.chunks_exact(stride))
        {
            for (r, &wr) in w.iter().enumerate() {
                let at_a = (3 * a + r) * stride;
                accumulate_scaled(&mut c[at_a..at_a + n], row, wr, true);
                let at_b = (3 * b + r) * stride;
                accumulate_scaled(&mut c[at_b..at_b + n], row, wr, false);
            }
        }
    }
}

/// `target += scale * source` (`add`) or `target -= scale * source`, entry by entry: a
/// separate function so that the two slices, which come from different buffers, are known not
/// to overlap and the loop vectorises.
#[inline(always)]
fn accumulate_scaled(target: &mut [f64], source: &[f64], scale: f64, add: bool) {
    let source = &source[..target.len()];
    if add {
        for (t, &v) in target.iter_mut().zip(source) {
            *t += scale * v;
        }
    } else {
        for (t, &v) in target.iter_mut().zip(source) {
            *t -= scale * v;
        }
    }
}

/// The point-noise coupling of this problem, proven here rather than in `point_noise` so that
/// the test does not make the two files import each other.
#[cfg(test)]
mod point_noise_tests {
    use par4_model::{Geometry, Joints, Pose};
    use proptest::prelude::*;

    use super::DistanceProblem;
    use crate::problem::measured_distances;
    use crate::solver::LeastSquaresProblem;
    use crate::{Campaign, ParameterSelection};

    /// Poses around the workspace centre moved by the first four offsets (mm, mm, mm, deg),
    /// their joints under `geometry`, and measured points off the model's by the last three
    /// (mm), so that measured and model directions differ.
    pub(super) fn poses_joints_points(
        geometry: &Geometry,
        offsets: &[(f64, f64, f64, f64, f64, f64, f64)],
    ) -> (Vec<Pose>, Vec<Joints>, Vec<[f64; 3]>) {
        let model = geometry.kinematics();
        let poses: Vec<Pose> = offsets
            .iter()
            .map(|o| Pose::from_degrees(o.0, -50.0 + o.1, -450.0 + o.2, o.3))
            .collect();
        let joints = poses.iter().map(|p| model.ikm(p).unwrap()).collect();
        let points = poses
            .iter()
            .zip(offsets)
            .map(|(p, o)| [p.x + o.4, p.y + o.5, p.z + o.6])
            .collect();
        (poses, joints, points)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(12))]

        /// The coupling J^T G G^T J assembled point by point equals the product of the dense
        /// Jacobian with G, the derivative of the measured distances with respect to the
        /// measured points taken by central finite differences; and tr(G G^T) agrees.
        #[test]
        fn distance_coupling_matches_finite_differences(
            offsets in proptest::collection::vec(
                (-120.0..120.0f64, -120.0..120.0f64, -60.0..60.0f64, -20.0..20.0f64,
                 -0.05..0.05f64, -0.05..0.05f64, -0.05..0.05f64),
                8,
            ),
            all in any::<bool>(),
        ) {
            let geometry = Geometry::par4_nominal();
            let (poses, joints, points) = poses_joints_points(&geometry, &offsets);
            let campaign = Campaign::new(joints, points.clone()).unwrap();
            let pairs: Vec<(usize, usize)> = if all {
                (0..8).flat_map(|a| (a + 1..8).map(move |b| (a, b))).collect()
            } else {
                (0..4).map(|k| (2 * k, 2 * k + 1)).collect()
            };
            let selection = ParameterSelection::paper_default();
            let n = selection.len();
            let mut problem = DistanceProblem::new(&geometry, &selection, &campaign, poses, &pairs);
            let x = selection.extract(&geometry);
            let mut residuals = vec![0.0; pairs.len()];
            let mut jacobian = faer::Mat::<f64>::zeros(pairs.len(), n);
            problem.residuals(&x, &mut residuals).unwrap();
            problem.jacobian(&x, jacobian.as_mut()).unwrap();
            let noise = problem.point_noise();
            // G by central differences, (pairs) x (3 points).
            let step = 1e-6;
            let mut g = vec![vec![0.0; 3 * points.len()]; pairs.len()];
            for i in 0..points.len() {
                for c in 0..3 {
                    let (mut plus, mut minus) = (points.clone(), points.clone());
                    plus[i][c] += step;
                    minus[i][c] -= step;
                    let (dp, dm) = (measured_distances(&plus, &pairs), measured_distances(&minus, &pairs));
                    for k in 0..pairs.len() {
                        g[k][3 * i + c] = (dp[k] - dm[k]) / (2.0 * step);
                    }
                }
            }
            let trace: f64 = g.iter().flatten().map(|v| v * v).sum();
            prop_assert!((trace - noise.trace).abs() <= 1e-6 * noise.trace, "{trace} vs {}", noise.trace);
            // C = G^T J, coupling = C^T C.
            let c: Vec<Vec<f64>> = (0..3 * points.len())
                .map(|r| (0..n).map(|j| (0..pairs.len()).map(|k| g[k][r] * jacobian[(k, j)]).sum()).collect())
                .collect();
            let scale = noise.coupling.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for i in 0..n {
                for j in 0..n {
                    let expected: f64 = c.iter().map(|row| row[i] * row[j]).sum();
                    let got = noise.coupling[i * n + j];
                    prop_assert!(
                        (expected - got).abs() <= 1e-6 * scale,
                        "({i}, {j}): {got} vs {expected} (finite differences)"
                    );
                }
            }
        }

        /// The coupling accumulated from the rows of the Jacobian (the analysis's route)
        /// equals the one formed again from the sensitivities, for consecutive and all pairs,
        /// with and without a pair whose measured points coincide (no direction, not counted).
        #[test]
        fn coupling_from_the_jacobian_equals_the_one_from_the_sensitivities(
            offsets in proptest::collection::vec(
                (-120.0..120.0f64, -120.0..120.0f64, -60.0..60.0f64, -20.0..20.0f64,
                 -0.05..0.05f64, -0.05..0.05f64, -0.05..0.05f64),
                9,
            ),
            all in any::<bool>(),
            coincident in any::<bool>(),
        ) {
            let geometry = Geometry::par4_nominal();
            let (poses, joints, mut points) = poses_joints_points(&geometry, &offsets);
            if coincident {
                points[1] = points[0];
            }
            let campaign = Campaign::new(joints, points).unwrap();
            let count = offsets.len();
            let pairs: Vec<(usize, usize)> = if all {
                (0..count).flat_map(|a| (a + 1..count).map(move |b| (a, b))).collect()
            } else {
                (0..count - 1).map(|k| (k, k + 1)).collect()
            };
            let selection = ParameterSelection::paper_default();
            let n = selection.len();
            let mut problem = DistanceProblem::new(&geometry, &selection, &campaign, poses, &pairs);
            let x = selection.extract(&geometry);
            let mut residuals = vec![0.0; pairs.len()];
            let mut jacobian = faer::Mat::<f64>::zeros(pairs.len(), n);
            problem.residuals(&x, &mut residuals).unwrap();
            problem.jacobian(&x, jacobian.as_mut()).unwrap();
            let from_sensitivities = problem.point_noise();
            let from_jacobian = problem.point_noise_from_jacobian(jacobian.as_ref());
            let expected_trace = if coincident { 2 * pairs.len() - 2 } else { 2 * pairs.len() };
            prop_assert_eq!(from_sensitivities.trace, expected_trace as f64);
            prop_assert_eq!(from_jacobian.trace, from_sensitivities.trace);
            let scale = from_sensitivities.coupling.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            prop_assert!(scale > 0.0);
            for (k, (a, b)) in from_jacobian.coupling.iter().zip(&from_sensitivities.coupling).enumerate() {
                prop_assert!(
                    (a - b).abs() <= 1e-12 * scale,
                    "({}, {}): {a} from the Jacobian, {b} from the sensitivities", k / n, k % n
                );
            }
        }
    }
}

/// The per-pair loops compiled with AVX2 give the bits of the portable build.
#[cfg(test)]
mod wide_vector_tests {
    use par4_model::{EXTENDED_PARAMETER_COUNT, Geometry};
    use proptest::prelude::*;

    use super::point_noise_tests::poses_joints_points;
    use super::{DistanceProblem, point_rows, point_rows_portable, write_rows_portable};
    use crate::solver::LeastSquaresProblem;
    use crate::{Campaign, ParameterSelection};

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(12))]

        /// The Jacobian the problem writes (through the AVX2 loops where the processor has
        /// them) and C = G^T J of the point-noise coupling equal, bit for bit, the portable
        /// loops' on the same data, for consecutive and all pairs and for the paper's and the
        /// full selection.
        #[test]
        fn wide_loops_give_the_portable_bits(
            offsets in proptest::collection::vec(
                (-120.0..120.0f64, -120.0..120.0f64, -60.0..60.0f64, -20.0..20.0f64,
                 -0.05..0.05f64, -0.05..0.05f64, -0.05..0.05f64),
                9,
            ),
            all in any::<bool>(),
            full in any::<bool>(),
        ) {
            #[cfg(target_arch = "x86_64")]
            if !super::wide_vectors() {
                eprintln!("no AVX2 on this processor: the dispatched loops are the portable ones");
            }
            let geometry = Geometry::par4_nominal();
            let (poses, joints, points) = poses_joints_points(&geometry, &offsets);
            let campaign = Campaign::new(joints, points.clone()).unwrap();
            let count = offsets.len();
            let pairs: Vec<(usize, usize)> = if all {
                (0..count).flat_map(|a| (a + 1..count).map(move |b| (a, b))).collect()
            } else {
                (0..count - 1).map(|k| (k, k + 1)).collect()
            };
            let selection = if full {
                ParameterSelection::all()
            } else {
                ParameterSelection::paper_default()
            };
            let n = selection.len();
            let mut problem = DistanceProblem::new(&geometry, &selection, &campaign, poses, &pairs);
            let x = selection.extract(&geometry);
            let mut residuals = vec![0.0; pairs.len()];
            let mut dispatched = faer::Mat::<f64>::zeros(pairs.len(), n);
            problem.residuals(&x, &mut residuals).unwrap();
            problem.jacobian(&x, dispatched.as_mut()).unwrap();
            let mut portable = faer::Mat::<f64>::zeros(pairs.len(), n);
            write_rows_portable::<EXTENDED_PARAMETER_COUNT>(
                &pairs,
                &problem.directions,
                &problem.tracker,
                n,
                portable.as_mut(),
            )
            .unwrap();
            let mut nonzero = 0;
            for i in 0..pairs.len() {
                for j in 0..n {
                    prop_assert_eq!(dispatched[(i, j)].to_bits(), portable[(i, j)].to_bits(), "J ({}, {})", i, j);
                    nonzero += usize::from(portable[(i, j)] != 0.0);
                }
            }
            prop_assert!(nonzero > pairs.len());
            let directions: Vec<[f64; 3]> = pairs
                .iter()
                .map(|&(a, b)| {
                    let d = crate::campaign::point_distance(points[a], points[b]);
                    std::array::from_fn(|r| (points[a][r] - points[b][r]) / d)
                })
                .collect();
            let mut c_dispatched = vec![0.0; 3 * count * n];
            let mut c_portable = vec![0.0; 3 * count * n];
            point_rows(&pairs, &directions, dispatched.as_ref(), n, &mut c_dispatched);
            point_rows_portable(&pairs, &directions, dispatched.as_ref(), n, &mut c_portable);
            prop_assert!(c_portable.iter().any(|&v| v != 0.0));
            for (k, (a, b)) in c_dispatched.iter().zip(&c_portable).enumerate() {
                prop_assert_eq!(a.to_bits(), b.to_bits(), "C entry {}", k);
            }
        }
    }
}
