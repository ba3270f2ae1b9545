//! Choosing N of the candidate poses: greedy selection, then an exchange pass (Fedorov /
//! DETMAX style), with rank-3 updates of the inverse information so that each step costs
//! O(candidates x unknowns) instead of a factorisation per candidate.
//!
//! Each pose contributes the information of its measured point: A_i = [S_i, F_i] (3 rows),
//! with S_i the position sensitivity dp/dK over the selected parameters (columns scaled to unit
//! root-mean-square over the candidates, so the criteria do not depend on units) and F_i the
//! six columns of an unknown rigid frame, [-[p_i]x, I]: distances between all pairs of points
//! determine the points up to a rigid motion, so they see K as the points do once the frame is
//! eliminated. The parameter information is the Schur complement S = M_KK - M_KF M_FF^-1 M_FK
//! of M = eps I + sum_i A_i^T A_i.

use nalgebra::{DMatrix, Matrix3};
use rayon::prelude::*;

use super::Criterion;

/// Rows of a pose's information.
pub(crate) const ROWS: usize = 3;
/// Columns of the frame.
pub(crate) const FRAME: usize = 6;

/// The regularisation eps of M, relative to the unit scale of the columns: it makes M
/// invertible before the design is, and is negligible once it is.
const REGULARISATION: f64 = 1e-6;

/// Candidates ranked by the D gain whose exact criterion an exchange step evaluates, for the
/// criteria without a rank-one update (O2 to O4).
const EXACT_EXCHANGE_CANDIDATES: usize = 24;

/// Exchange passes at most (each stops early when no exchange improves the criterion).
const EXCHANGE_PASSES: usize = 2;

/// The information rows of the candidates: `rows[i]` is A_i, row-major 3 x p.
pub(crate) struct Information {
    pub(crate) p: usize,
    pub(crate) n: usize,
    pub(crate) rows: Vec<Vec<f64>>,
}

/// Most unknowns of a pose's information: the 29 parameters and the frame.
const MAX_UNKNOWNS: usize = par4_model::PARAMETER_COUNT + FRAME;

/// One candidate's share of the state: V_i = A_i M^-1 A_i^T, W_i = F_i M_FF^-1 F_i^T, and
/// for the A criterion Q_i = M^-1 A_i^T (p x 3, row-major).
#[derive(Clone)]
struct CandidateState {
    v: Matrix3<f64>,
    w: Matrix3<f64>,
}

/// The state of a design: M^-1 and M_FF^-1, and every candidate's [`CandidateState`].
struct State<'a> {
    info: &'a Information,
    inverse: Vec<f64>,
    frame_inverse: Vec<f64>,
    candidates: Vec<CandidateState>,
    /// Q of every candidate (p x 3 each), kept only for the A criterion, whose gain needs
    /// it; empty otherwise, so the D updates stream less memory.
    q: Vec<f64>,
}

fn det3_log(m: &Matrix3<f64>) -> f64 {
    let d = m.determinant();
    if d > 0.0 { d.ln() } else { f64::NEG_INFINITY }
}

impl<'a> State<'a> {
    fn new(info: &'a Information, base: &[usize], track_q: bool) -> Self {
        let p = info.p;
        let empty = CandidateState {
            v: Matrix3::zeros(),
            w: Matrix3::zeros(),
        };
        let mut state = Self {
            info,
            inverse: vec![0.0; p * p],
            frame_inverse: vec![0.0; FRAME * FRAME],
            candidates: vec![empty; info.rows.len()],
            q: if track_q {
                vec![0.0; info.rows.len() * p * ROWS]
            } else {
                Vec::new()
            },
        };
        for i in 0..p {
            state.inverse[i * p + i] = 1.0 / REGULARISATION;
        }
        for i in 0..FRAME {
            state.frame_inverse[i * FRAME + i] = 1.0 / REGULARISATION;
        }
        state.refresh();
        for &k in base {
            state.update(k, 1.0);
        }
        state
    }

    /// Every candidate's state from the inverses.
    fn refresh(&mut self) {
        let (p, n) = (self.info.p, self.info.n);
        let (inverse, frame_inverse) = (&self.inverse, &self.frame_inverse);
        let fill = |state: &mut CandidateState, a: &Vec<f64>, q: &mut [f64]| {
            for row in 0..p {
                for col in 0..ROWS {
                    q[row * ROWS + col] =
                        (0..p).map(|k| inverse[row * p + k] * a[col * p + k]).sum();
                }
            }
            state.v = Matrix3::from_fn(|x, y| (0..p).map(|k| a[x * p + k] * q[k * ROWS + y]).sum());
            let mut r = [0.0; FRAME * ROWS];
            for row in 0..FRAME {
                for col in 0..ROWS {
                    r[row * ROWS + col] = (0..FRAME)
                        .map(|k| frame_inverse[row * FRAME + k] * a[col * p + n + k])
                        .sum();
                }
            }
            state.w = Matrix3::from_fn(|x, y| {
                (0..FRAME).map(|k| a[x * p + n + k] * r[k * ROWS + y]).sum()
            });
        };
        if self.q.is_empty() {
            self.candidates
                .par_iter_mut()
                .zip(&self.info.rows)
                .for_each(|(state, a)| fill(state, a, &mut [0.0; MAX_UNKNOWNS * ROWS]));
        } else {
            self.candidates
                .par_iter_mut()
                .zip(&self.info.rows)
                .zip(self.q.par_chunks_mut(p * ROWS))
                .for_each(|((state, a), q)| fill(state, a, q));
        }
    }

    /// Adds (sign 1) or removes (sign -1) candidate j: M += sign A_j^T A_j, with the inverses
    /// and every candidate's state by Woodbury.
    fn update(&mut self, j: usize, sign: f64) {
        let (p, n) = (self.info.p, self.info.n);
        let s = Matrix3::identity() * sign;
        let (Some(k), Some(kf)) = (
            (s + self.candidates[j].v).try_inverse(),
            (s + self.candidates[j].w).try_inverse(),
        ) else {
            return;
        };
        let aj = &self.info.rows[j];
        // U = M^-1 A_j^T and U_F = M_FF^-1 F_j^T, from the inverses.
        let mut u = [0.0; MAX_UNKNOWNS * ROWS];
        for t in 0..p {
            for y in 0..ROWS {
                u[t * ROWS + y] = (0..p)
                    .map(|k| self.inverse[t * p + k] * aj[y * p + k])
                    .sum();
            }
        }
        let mut uf = [0.0; FRAME * ROWS];
        for t in 0..FRAME {
            for y in 0..ROWS {
                uf[t * ROWS + y] = (0..FRAME)
                    .map(|k| self.frame_inverse[t * FRAME + k] * aj[y * p + n + k])
                    .sum();
            }
        }
        // M^-1 -= U K U^T, M_FF^-1 -= U_F K_F U_F^T.
        for a in 0..p {
            for b in 0..p {
                let mut acc = 0.0;
                for x in 0..ROWS {
                    for y in 0..ROWS {
                        acc += u[a * ROWS + x] * k[(x, y)] * u[b * ROWS + y];
                    }
                }
                self.inverse[a * p + b] -= acc;
            }
        }
        for a in 0..FRAME {
            for b in 0..FRAME {
                let mut acc = 0.0;
                for x in 0..ROWS {
                    for y in 0..ROWS {
                        acc += uf[a * ROWS + x] * kf[(x, y)] * uf[b * ROWS + y];
                    }
                }
                self.frame_inverse[a * FRAME + b] -= acc;
            }
        }
        let one = |state: &mut CandidateState, ai: &Vec<f64>, q: Option<&mut [f64]>| {
            // B = A_i U = A_i M^-1 A_j^T (3 x 3): V_i -= B K B^T, Q_i -= U K B^T.
            let b = Matrix3::from_fn(|x, y| (0..p).map(|t| ai[x * p + t] * u[t * ROWS + y]).sum());
            let kb = k * b.transpose();
            if let Some(q) = q {
                for t in 0..p {
                    for y in 0..ROWS {
                        q[t * ROWS + y] -=
                            (0..ROWS).map(|x| u[t * ROWS + x] * kb[(x, y)]).sum::<f64>();
                    }
                }
            }
            state.v -= b * kb;
            let bf = Matrix3::from_fn(|x, y| {
                (0..FRAME)
                    .map(|t| ai[x * p + n + t] * uf[t * ROWS + y])
                    .sum()
            });
            state.w -= bf * (kf * bf.transpose());
        };
        if self.q.is_empty() {
            self.candidates
                .par_iter_mut()
                .zip(&self.info.rows)
                .with_min_len(256)
                .for_each(|(state, ai)| one(state, ai, None));
        } else {
            self.candidates
                .par_iter_mut()
                .zip(&self.info.rows)
                .zip(self.q.par_chunks_mut(p * ROWS))
                .with_min_len(256)
                .for_each(|((state, ai), q)| one(state, ai, Some(q)));
        }
    }

    /// The improvement of the criterion by adding candidate i (log det S for D, the decrease
    /// of tr(S^-1) for A).
    fn gain(&self, i: usize, criterion: Criterion) -> f64 {
        let i3 = Matrix3::identity();
        let state = &self.candidates[i];
        match criterion {
            Criterion::A => {
                let n = self.info.n;
                let Some(k) = (i3 + state.v).try_inverse() else {
                    return f64::NEG_INFINITY;
                };
                let p = self.info.p;
                let q = &self.q[i * p * ROWS..(i + 1) * p * ROWS];
                let qq = Matrix3::from_fn(|x, y| {
                    (0..n).map(|t| q[t * ROWS + x] * q[t * ROWS + y]).sum()
                });
                (k * qq).trace()
            }
            _ => det3_log(&(i3 + state.v)) - det3_log(&(i3 + state.w)),
        }
    }

    /// For the D criterion, the candidate whose exchange with the chosen pose `out` raises
    /// det S the most, if one does: with M' = M - A_out^T A_out, each candidate's
    /// V'_j = V_j + B (I - V_out)^-1 B^T with B = A_j M^-1 A_out^T (and W' alike), so the
    /// gains after the removal come in one pass, without changing the state.
    fn best_exchange(&self, out: usize, taken: &[bool]) -> Option<usize> {
        let (p, n) = (self.info.p, self.info.n);
        let i3 = Matrix3::identity();
        let (Some(k), Some(kf)) = (
            (i3 - self.candidates[out].v).try_inverse(),
            (i3 - self.candidates[out].w).try_inverse(),
        ) else {
            return None;
        };
        let ao = &self.info.rows[out];
        let mut u = [0.0; MAX_UNKNOWNS * ROWS];
        for t in 0..p {
            for y in 0..ROWS {
                u[t * ROWS + y] = (0..p)
                    .map(|x| self.inverse[t * p + x] * ao[y * p + x])
                    .sum();
            }
        }
        let mut uf = [0.0; FRAME * ROWS];
        for t in 0..FRAME {
            for y in 0..ROWS {
                uf[t * ROWS + y] = (0..FRAME)
                    .map(|x| self.frame_inverse[t * FRAME + x] * ao[y * p + n + x])
                    .sum();
            }
        }
        let gain_after = |j: usize| {
            let (state, aj) = (&self.candidates[j], &self.info.rows[j]);
            let b: Matrix3<f64> =
                Matrix3::from_fn(|x, y| (0..p).map(|t| aj[x * p + t] * u[t * ROWS + y]).sum());
            let bf: Matrix3<f64> = Matrix3::from_fn(|x, y| {
                (0..FRAME)
                    .map(|t| aj[x * p + n + t] * uf[t * ROWS + y])
                    .sum()
            });
            let v = state.v + b * k * b.transpose();
            let w = state.w + bf * kf * bf.transpose();
            det3_log(&(i3 + v)) - det3_log(&(i3 + w))
        };
        let stay = gain_after(out);
        let (gain, best) = (0..self.candidates.len())
            .into_par_iter()
            .with_min_len(256)
            .filter(|&j| !taken[j])
            .map(|j| (gain_after(j), j))
            .reduce_with(|a, b| {
                if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
                    b
                } else {
                    a
                }
            })?;
        // A relative margin keeps rounding from trading a pose for an equal one.
        (gain > stay + 1e-9 * stay.abs().max(1.0)).then_some(best)
    }

    /// The candidate not `taken` with the largest gain (the first of equals).
    fn best(&self, taken: &[bool], criterion: Criterion) -> Option<usize> {
        (0..self.candidates.len())
            .into_par_iter()
            .with_min_len(256)
            .filter(|&i| !taken[i])
            .map(|i| (self.gain(i, criterion), i))
            .reduce_with(|a, b| {
                if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
                    b
                } else {
                    a
                }
            })
            .map(|(_, i)| i)
    }
}

/// The parameter information S (Schur complement of the frame) of the poses `chosen`
/// (with repetition), without regularisation.
pub(crate) fn parameter_information(info: &Information, chosen: &[usize]) -> DMatrix<f64> {
    let (p, n) = (info.p, info.n);
    let mut m = DMatrix::<f64>::zeros(p, p);
    for &k in chosen {
        let a = &info.rows[k];
        for x in 0..ROWS {
            for i in 0..p {
                let ai = a[x * p + i];
                if ai == 0.0 {
                    continue;
                }
                for j in 0..p {
                    m[(i, j)] += ai * a[x * p + j];
                }
            }
        }
    }
    let mkk = m.view((0, 0), (n, n)).into_owned();
    let mkf = m.view((0, n), (n, FRAME)).into_owned();
    let mff = m.view((n, n), (FRAME, FRAME)).into_owned();
    match mff.clone().try_inverse() {
        Some(inv) => mkk - &mkf * inv * mkf.transpose(),
        None => mkk,
    }
}

/// The value of `criterion` for a parameter information S (larger is better): D
/// det(S)^(1/n), A n / tr(S^-1), and the observability indices of Sun and Hollerbach from the
/// singular values sigma_i = sqrt(eig S) of the scaled Jacobian over m residual rows:
/// O1 (prod sigma)^(1/n) / sqrt(m), O2 sigma_min / sigma_max, O3 sigma_min,
/// O4 sigma_min^2 / sigma_max.
pub(crate) fn criterion_value(s: &DMatrix<f64>, criterion: Criterion, rows: usize) -> f64 {
    let n = s.nrows();
    let eig = s.clone().symmetric_eigen().eigenvalues;
    let lambda_min = eig.iter().copied().fold(f64::INFINITY, f64::min);
    let lambda_max = eig.iter().copied().fold(0.0, f64::max);
    if !(lambda_min > 0.0) {
        return 0.0;
    }
    let log_det: f64 = eig.iter().map(|l| l.ln()).sum();
    let (s_min, s_max) = (lambda_min.sqrt(), lambda_max.sqrt());
    match criterion {
        Criterion::D => (log_det / n as f64).exp(),
        Criterion::A => n as f64 / eig.iter().map(|l| 1.0 / l).sum::<f64>(),
        Criterion::O1 => (0.5 * log_det / n as f64).exp() / (rows.max(1) as f64).sqrt(),
        Criterion::O2 => s_min / s_max,
        Criterion::O3 => s_min,
        Criterion::O4 => s_min * s_min / s_max,
    }
}

/// Greedy selection of `count` candidates (distinct, not among `base`) by `criterion`, then
/// exchange passes: each chosen pose is taken out and the best candidate put back; the
/// exchange is kept when it is another candidate (the criterion then improved).
///
/// D, O1 (an increasing function of det S) and A use their rank-3 gains throughout. O2 to O4
/// have none: their greedy stage is D's, and their exchange evaluates the exact criterion on
/// the candidates with the best D gains.
pub(crate) fn select(
    info: &Information,
    base: &[usize],
    count: usize,
    criterion: Criterion,
) -> Vec<usize> {
    let c = info.rows.len();
    let greedy_criterion = match criterion {
        Criterion::A => Criterion::A,
        _ => Criterion::D,
    };
    let mut state = State::new(info, base, greedy_criterion == Criterion::A);
    let mut taken = vec![false; c];
    for &b in base {
        taken[b] = true;
    }
    let mut chosen = Vec::with_capacity(count);
    while chosen.len() < count {
        let Some(best) = state.best(&taken, greedy_criterion) else {
            break;
        };
        taken[best] = true;
        chosen.push(best);
        state.update(best, 1.0);
    }
    let rows = |chosen: &[usize]| (base.len() + chosen.len()) * ROWS;
    for _ in 0..EXCHANGE_PASSES {
        let mut changed = false;
        for slot in 0..chosen.len() {
            let out = chosen[slot];
            if greedy_criterion == Criterion::D {
                // The exchange is decided before the state is touched: most slots keep their
                // pose once the design has settled.
                match state.best_exchange(out, &taken) {
                    Some(incoming) => {
                        state.update(out, -1.0);
                        taken[out] = false;
                        if criterion == Criterion::D || criterion == Criterion::O1 {
                            chosen[slot] = incoming;
                            taken[incoming] = true;
                            state.update(incoming, 1.0);
                            changed = true;
                            continue;
                        }
                    }
                    None if criterion == Criterion::D || criterion == Criterion::O1 => continue,
                    None => {
                        state.update(out, -1.0);
                        taken[out] = false;
                    }
                }
            } else {
                state.update(out, -1.0);
                taken[out] = false;
            }
            let incoming = match criterion {
                Criterion::D | Criterion::O1 | Criterion::A => {
                    state.best(&taken, greedy_criterion).unwrap_or(out)
                }
                _ => {
                    let mut ranked: Vec<usize> = (0..c).filter(|&i| !taken[i]).collect();
                    ranked.sort_by(|&a, &b| {
                        state
                            .gain(b, Criterion::D)
                            .total_cmp(&state.gain(a, Criterion::D))
                    });
                    ranked.truncate(EXACT_EXCHANGE_CANDIDATES);
                    if !ranked.contains(&out) {
                        ranked.push(out);
                    }
                    let mut all: Vec<usize> =
                        base.iter().copied().chain(chosen.iter().copied()).collect();
                    let at = base.len() + slot;
                    let mut best = (out, f64::NEG_INFINITY);
                    for &candidate in &ranked {
                        all[at] = candidate;
                        let value = criterion_value(
                            &parameter_information(info, &all),
                            criterion,
                            rows(&chosen),
                        );
                        // Ties keep the pose already chosen.
                        if value > best.1 || (value == best.1 && candidate == out) {
                            best = (candidate, value);
                        }
                    }
                    best.0
                }
            };
            if incoming != out {
                changed = true;
            }
            chosen[slot] = incoming;
            taken[incoming] = true;
            state.update(incoming, 1.0);
        }
        if !changed {
            break;
        }
    }
    chosen
}
