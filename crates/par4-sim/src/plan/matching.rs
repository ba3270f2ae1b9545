//! Which planned poses pair up into the distances of `pairs = "consecutive"`: a greedy
//! matching that maximises log det of the information of the distances, then exchanges of
//! partners between two pairs while they improve it.
//!
//! The distance of pair (a, b) has the Jacobian row g_ab = u_ab^T (S_a - S_b) (u_ab the unit
//! vector between the nominal points, S the scaled position sensitivities), so a matching has
//! the information M = eps I + sum g g^T: rank-one updates by Sherman-Morrison in the greedy
//! stage, and the determinant lemma for the low-rank change of an exchange.

use nalgebra::{DMatrix, DVector};

/// Regularisation of M relative to the unit scale of the columns (see `design.rs`).
const REGULARISATION: f64 = 1e-6;

/// Exchange passes at most.
const PASSES: usize = 6;

/// The Jacobian row of the distance between two poses, from their nominal positions and
/// scaled sensitivities (3 x n, row-major).
pub(crate) fn pair_row(
    positions: &[[f64; 3]],
    sensitivities: &[Vec<f64>],
    n: usize,
    a: usize,
    b: usize,
) -> Vec<f64> {
    let (pa, pb) = (positions[a], positions[b]);
    let d = [pa[0] - pb[0], pa[1] - pb[1], pa[2] - pb[2]];
    let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if !(length > 0.0) {
        return vec![0.0; n];
    }
    let u = [d[0] / length, d[1] / length, d[2] / length];
    let (sa, sb) = (&sensitivities[a], &sensitivities[b]);
    (0..n)
        .map(|c| (0..3).map(|r| u[r] * (sa[r * n + c] - sb[r * n + c])).sum())
        .collect()
}

/// Chooses `wanted` disjoint pairs among the poses `free`, given the information `base` of
/// distances already measured. Returns the pairs as indices into `positions`.
pub(crate) fn match_pairs(
    positions: &[[f64; 3]],
    sensitivities: &[Vec<f64>],
    n: usize,
    base: &DMatrix<f64>,
    free: &[usize],
    wanted: usize,
) -> Vec<(usize, usize)> {
    let mut m = base.clone();
    for i in 0..n {
        m[(i, i)] += REGULARISATION;
    }
    let Some(mut inverse) = m.clone().try_inverse() else {
        return free
            .chunks_exact(2)
            .take(wanted)
            .map(|c| (c[0], c[1]))
            .collect();
    };
    // Every possible pair, its row and its current q = g M^-1 g^T.
    let mut candidates: Vec<(usize, usize, DVector<f64>)> = Vec::new();
    for (x, &a) in free.iter().enumerate() {
        for &b in &free[x + 1..] {
            candidates.push((
                a,
                b,
                DVector::from_vec(pair_row(positions, sensitivities, n, a, b)),
            ));
        }
    }
    let mut q: Vec<f64> = candidates
        .iter()
        .map(|(_, _, g)| g.dot(&(&inverse * g)))
        .collect();
    let mut used = vec![false; positions.len()];
    let mut pairs = Vec::with_capacity(wanted);
    while pairs.len() < wanted {
        let best = (0..candidates.len())
            .filter(|&k| !used[candidates[k].0] && !used[candidates[k].1])
            .max_by(|&a, &b| q[a].total_cmp(&q[b]));
        let Some(best) = best else { break };
        let (a, b, g) = candidates[best].clone();
        used[a] = true;
        used[b] = true;
        pairs.push((a, b));
        let v = &inverse * &g;
        let denominator = 1.0 + q[best];
        for (k, (x, y, h)) in candidates.iter().enumerate() {
            if !used[*x] && !used[*y] {
                let hv = h.dot(&v);
                q[k] -= hv * hv / denominator;
            }
        }
        inverse -= &v * v.transpose() / denominator;
        m += &g * g.transpose();
    }
    let mut unused: Vec<usize> = free.iter().copied().filter(|&k| !used[k]).collect();
    improve(positions, sensitivities, n, &mut m, &mut pairs, &mut unused);
    pairs
}

/// det(M + sum_k s_k u_k u_k^T) / det(M) by the determinant lemma, for `inverse` = M^-1.
fn determinant_ratio(inverse: &DMatrix<f64>, rows: &[&DVector<f64>], signs: &[f64]) -> f64 {
    let k = rows.len();
    let mu: Vec<DVector<f64>> = rows.iter().map(|x| inverse * *x).collect();
    let capacitance = DMatrix::from_fn(k, k, |r, c| {
        (if r == c { signs[r] } else { 0.0 }) + rows[r].dot(&mu[c])
    });
    // det(D) = +-1 with the signs of D; the product of the signs fixes the sign.
    capacitance.determinant() * signs.iter().product::<f64>()
}

/// Exchanges while one raises det M: partners between two pairs, (a, b), (c, d) to (a, c),
/// (b, d) or (a, d), (b, c); and a pose of a pair for an unused pose of the pool.
fn improve(
    positions: &[[f64; 3]],
    sensitivities: &[Vec<f64>],
    n: usize,
    m: &mut DMatrix<f64>,
    pairs: &mut [(usize, usize)],
    unused: &mut [usize],
) {
    let row = |a: usize, b: usize| DVector::from_vec(pair_row(positions, sensitivities, n, a, b));
    for _ in 0..PASSES {
        let mut changed = false;
        for i in 0..pairs.len() {
            for j in i + 1..pairs.len() {
                let Some(inverse) = m.clone().try_inverse() else {
                    return;
                };
                let ((a, b), (c, d)) = (pairs[i], pairs[j]);
                let (g1, g2) = (row(a, b), row(c, d));
                let mut best = (1.0 + 1e-12, None);
                for (p1, p2) in [((a, c), (b, d)), ((a, d), (b, c))] {
                    let (h1, h2) = (row(p1.0, p1.1), row(p2.0, p2.1));
                    let ratio =
                        determinant_ratio(&inverse, &[&g1, &g2, &h1, &h2], &[-1.0, -1.0, 1.0, 1.0]);
                    if ratio > best.0 {
                        best = (ratio, Some((p1, p2, h1, h2)));
                    }
                }
                if let (_, Some((p1, p2, h1, h2))) = best {
                    *m += &h1 * h1.transpose() + &h2 * h2.transpose()
                        - &g1 * g1.transpose()
                        - &g2 * g2.transpose();
                    pairs[i] = p1;
                    pairs[j] = p2;
                    changed = true;
                }
            }
        }
        for i in 0..pairs.len() {
            let Some(inverse) = m.clone().try_inverse() else {
                return;
            };
            let (a, b) = pairs[i];
            let g = row(a, b);
            let mut best = (1.0 + 1e-12, None);
            for (slot, &c) in unused.iter().enumerate() {
                for (pair, out) in [((c, b), a), ((a, c), b)] {
                    let h = row(pair.0, pair.1);
                    let ratio = determinant_ratio(&inverse, &[&g, &h], &[-1.0, 1.0]);
                    if ratio > best.0 {
                        best = (ratio, Some((slot, pair, out, h)));
                    }
                }
            }
            if let (_, Some((slot, pair, out, h))) = best {
                *m += &h * h.transpose() - &g * g.transpose();
                pairs[i] = pair;
                unused[slot] = out;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
}
