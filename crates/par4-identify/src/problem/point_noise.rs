//! How the noise of the measured points reaches the distance residuals, for the sandwich
//! covariance of `analysis/uncertainty.rs`.
//!
//! The measured distance of pair k = (a, b) is D^r_k = |m_a - m_b|, so a noise e_a, e_b on the
//! two points moves it by w_k^T (e_a - e_b) with w_k the measured unit vector from b to a: the
//! row of G for pair k holds w_k^T at point a and -w_k^T at point b. With an isotropic point
//! noise s_p per coordinate the residuals have covariance s_p^2 G G^T, and the analysis needs
//! J^T G G^T J = sum_points C_a^T C_a with the 3 x n blocks C_a = sum_{b paired with a}
//! w_ab J_ab (w_ab the unit vector from b to a, J_ab the pair's Jacobian row): one pass over
//! the pairs of each point, linear in the number of pairs, J never stored.

use crate::selection::SELECTABLE_PARAMETER_COUNT;
use rayon::prelude::*;

use super::tracking::ModeTracker;
use crate::campaign::point_distance;

/// Contiguous groups of points whose contributions are summed in a fixed order, so the result
/// does not depend on the number of threads.
const GROUPS: usize = 64;

/// How the noise of the measured points reaches the residuals, for an isotropic noise of
/// s_p per coordinate: `coupling` is J^T G G^T J (n x n, row-major) with G the derivative of
/// the residuals with respect to the measured coordinates, and `trace` is tr(G G^T) (both
/// after projecting out any unknowns eliminated before the analysis, such as the plate
/// rotations of the inverse formulation).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PointNoise {
    pub(crate) coupling: Vec<f64>,
    pub(crate) trace: f64,
}

impl PointNoise {
    /// An empty accumulator over n unknowns.
    pub(crate) fn zeros(n: usize) -> Self {
        Self {
            coupling: vec![0.0; n * n],
            trace: 0.0,
        }
    }

    /// Adds `other` (same size).
    pub(crate) fn add(&mut self, other: &Self) {
        for (a, b) in self.coupling.iter_mut().zip(&other.coupling) {
            *a += b;
        }
        self.trace += other.trace;
    }
}

/// The partners of every point.
enum Partners {
    /// Every other point.
    All { count: usize },
    /// From a pair list: `partners[offsets[a]..offsets[a + 1]]`.
    Listed {
        offsets: Vec<usize>,
        partners: Vec<usize>,
    },
}

impl Partners {
    fn of(listed: Option<&[(usize, usize)]>, count: usize) -> Self {
        match listed {
            None => Partners::All { count },
            Some(list) => {
                let mut offsets = vec![0; count + 1];
                for &(a, b) in list {
                    offsets[a + 1] += 1;
                    offsets[b + 1] += 1;
                }
                for a in 0..count {
                    offsets[a + 1] += offsets[a];
                }
                let mut next = offsets.clone();
                let mut partners = vec![0; 2 * list.len()];
                for &(a, b) in list {
                    partners[next[a]] = b;
                    next[a] += 1;
                    partners[next[b]] = a;
                    next[b] += 1;
                }
                Partners::Listed { offsets, partners }
            }
        }
    }

    #[inline(always)]
    fn for_each(&self, a: usize, mut f: impl FnMut(usize)) {
        match self {
            Partners::All { count } => {
                for b in (0..*count).filter(|&b| b != a) {
                    f(b);
                }
            }
            Partners::Listed { offsets, partners } => {
                for &b in &partners[offsets[a]..offsets[a + 1]] {
                    f(b);
                }
            }
        }
    }
}

/// The unit vector from q to p, or None when they coincide.
#[inline(always)]
fn unit(p: [f64; 3], q: [f64; 3]) -> Option<[f64; 3]> {
    let d = point_distance(p, q);
    (d > 0.0).then(|| [(p[0] - q[0]) / d, (p[1] - q[1]) / d, (p[2] - q[2]) / d])
}

/// J^T G G^T J and tr(G G^T) of the distance residuals over the pairs `listed` (every pair
/// (a, b), a < b, when None) at the tracker's accepted poses and sensitivities (the
/// linearisation of the last Jacobian), with `points` the measured points.
pub(crate) fn distance_point_noise(
    tracker: &ModeTracker,
    n: usize,
    points: &[[f64; 3]],
    listed: Option<&[(usize, usize)]>,
) -> PointNoise {
    let count = points.len();
    let partners = Partners::of(listed, count);
    let model_points = &tracker.accepted_points;
    let size = count.div_ceil(GROUPS).max(1);
    let starts: Vec<usize> = (0..count).step_by(size).collect();
    let parts: Vec<PointNoise> = starts
        .into_par_iter()
        .map(|start| {
            let mut part = PointNoise::zeros(n);
            let mut c = [[0.0; SELECTABLE_PARAMETER_COUNT]; 3];
            for a in start..(start + size).min(count) {
                for row in &mut c {
                    row[..n].fill(0.0);
                }
                let sa = tracker.sensitivity(a);
                let pa = model_points[a];
                let mut trace = 0.0;
                partners.for_each(a, |b| {
                    let Some(w) = unit(points[a], points[b]) else {
                        return;
                    };
                    trace += 1.0;
                    // A pair whose model points coincide has a zero Jacobian row.
                    let Some(u) = unit(pa, model_points[b]) else {
                        return;
                    };
                    let sb = tracker.sensitivity(b);
                    for j in 0..n {
                        let g = u[0] * (sa[j] - sb[j])
                            + u[1] * (sa[n + j] - sb[n + j])
                            + u[2] * (sa[2 * n + j] - sb[2 * n + j]);
                        c[0][j] += w[0] * g;
                        c[1][j] += w[1] * g;
                        c[2][j] += w[2] * g;
                    }
                });
                part.trace += trace;
                for i in 0..n {
                    let row = &mut part.coupling[i * n..(i + 1) * n];
                    for (j, v) in row.iter_mut().enumerate() {
                        *v += c[0][i] * c[0][j] + c[1][i] * c[1][j] + c[2][i] * c[2][j];
                    }
                }
            }
            part
        })
        .collect();
    let mut total = PointNoise::zeros(n);
    for part in &parts {
        total.add(part);
    }
    total
}
