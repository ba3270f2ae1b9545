//! The Levenberg-Marquardt parameter (MINPACK `lmpar`), solved in the spectral basis of the
//! column-scaled Jacobian factor.
//!
//! With `R D^-1 = U S V^T` and `w = U^T (Q^T r)`, the scaled step `z = D p` of the damped
//! subproblem is `z(lambda) = -V diag(s_i / (s_i^2 + lambda)) w`, so `||z(lambda)||` and its
//! derivative cost O(rank) per evaluation. MINPACK obtains the same quantities from a QR
//! factorization of `[R; sqrt(lambda) D]` per trial lambda; the iteration on lambda (bounds,
//! safeguarded Newton on `phi(lambda) = ||z(lambda)|| - delta`, tolerance `0.1 delta`, at most
//! 10 evaluations) is kept exactly.

/// Smallest positive normalised f64, MINPACK's `dwarf`.
const DWARF: f64 = f64::MIN_POSITIVE;

/// Relative tolerance on `||z|| - delta` accepted by lmpar.
const RADIUS_TOLERANCE: f64 = 0.1;

/// MINPACK stops the lambda iteration after this many evaluations.
const MAX_PARAMETER_ITERATIONS: usize = 10;

/// The chosen damping and the norm of the resulting scaled step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct DampedStep {
    /// The Levenberg-Marquardt parameter lambda (0 for the Gauss-Newton step).
    pub par: f64,
    /// `||D p||`.
    pub norm: f64,
}

fn fill_step(s: &[f64], w: &[f64], par: f64, zp: &mut [f64]) -> f64 {
    let mut sum = 0.0;
    for ((z, &si), &wi) in zp.iter_mut().zip(s).zip(w) {
        *z = -si * wi / (si * si + par);
        sum += *z * *z;
    }
    sum.sqrt()
}

/// Chooses lambda for the trust-region radius `delta` and writes the step's coordinates in the
/// right singular basis into `zp` (`z = V zp`).
///
/// `s` holds the kept (non-truncated, strictly positive) singular values, `w` the matching
/// components of the compressed residual, and `par` the previous lambda, used as a warm start.
/// Singular directions outside `s` get no step component: that makes the Gauss-Newton step the
/// minimum-norm one and restricts the whole subproblem to the identifiable subspace, where it is
/// full rank, so the Newton lower bound `parl` is valid there even for a rank-deficient Jacobian
/// (MINPACK has to drop it to 0 in that case).
pub(super) fn lm_parameter(
    s: &[f64],
    w: &[f64],
    delta: f64,
    par: f64,
    zp: &mut [f64],
) -> DampedStep {
    debug_assert!(s.len() == w.len() && s.len() == zp.len());
    debug_assert!(s.iter().all(|&si| si > 0.0));
    if s.is_empty() {
        return DampedStep {
            par: 0.0,
            norm: 0.0,
        };
    }

    let mut dxnorm = fill_step(s, w, 0.0, zp);
    let mut fp = dxnorm - delta;
    if fp <= RADIUS_TOLERANCE * delta {
        return DampedStep {
            par: 0.0,
            norm: dxnorm,
        };
    }

    // Newton step for phi from lambda = 0: phi is convex and decreasing, so it cannot overshoot
    // the root and is a lower bound for it (Moré 1978).
    let inverse_curvature: f64 = zp
        .iter()
        .zip(s)
        .map(|(&z, &si)| (z / si) * (z / si))
        .sum::<f64>()
        / (dxnorm * dxnorm);
    let mut parl = (fp / delta) / inverse_curvature;

    let gnorm = s
        .iter()
        .zip(w)
        .map(|(&si, &wi)| (si * wi) * (si * wi))
        .sum::<f64>()
        .sqrt();
    let mut paru = gnorm / delta;
    if paru == 0.0 {
        paru = DWARF / delta.min(RADIUS_TOLERANCE);
    }

    let mut par = par.max(parl).min(paru);
    if par == 0.0 {
        par = gnorm / dxnorm;
    }

    let mut iteration = 0;
    loop {
        iteration += 1;
        if par == 0.0 {
            par = DWARF.max(0.001 * paru);
        }
        dxnorm = fill_step(s, w, par, zp);
        let previous_fp = fp;
        fp = dxnorm - delta;
        if fp.abs() <= RADIUS_TOLERANCE * delta
            || (parl == 0.0 && fp <= previous_fp && previous_fp < 0.0)
            || iteration == MAX_PARAMETER_ITERATIONS
            // Only reachable when lambda overflowed: no finite correction exists.
            || dxnorm == 0.0
        {
            break;
        }
        let inverse_curvature: f64 = zp
            .iter()
            .zip(s)
            .map(|(&z, &si)| z * z / (si * si + par))
            .sum::<f64>()
            / (dxnorm * dxnorm);
        let parc = (fp / delta) / inverse_curvature;
        if fp > 0.0 {
            parl = parl.max(par);
        }
        if fp < 0.0 {
            paru = paru.min(par);
        }
        par = parl.max(par + parc);
    }
    DampedStep { par, norm: dxnorm }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn norm(v: &[f64]) -> f64 {
        v.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    /// Root of ||z(lambda)|| = delta by bisection, independent of the Newton iteration.
    fn bisect_lambda(s: &[f64], w: &[f64], delta: f64) -> f64 {
        let mut zp = vec![0.0; s.len()];
        let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
        while fill_step(s, w, hi, &mut zp) > delta {
            hi *= 2.0;
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if fill_step(s, w, mid, &mut zp) > delta {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    #[test]
    fn gauss_newton_step_inside_the_region_is_returned_undamped() {
        let s = [3.0, 1.0, 0.5];
        let w = [0.3, -0.2, 0.1];
        let mut zp = [0.0; 3];
        // Gauss-Newton norm: sqrt(0.01 + 0.04 + 0.04) = 0.3
        let step = lm_parameter(&s, &w, 1.0, 0.0, &mut zp);
        assert_eq!(step.par, 0.0);
        assert!((step.norm - 0.3).abs() < 1e-15);
        assert!((zp[0] + 0.1).abs() < 1e-15);
        assert!((zp[1] - 0.2).abs() < 1e-15);
        assert!((zp[2] + 0.2).abs() < 1e-15);
    }

    #[test]
    fn constrained_step_lands_within_tolerance_of_the_radius_and_near_the_true_root() {
        let s = [10.0, 2.0, 0.3, 1e-3];
        let w = [1.0, -4.0, 2.0, 0.5];
        let mut zp = [0.0; 4];
        for &delta in &[1e-3, 0.1, 1.0, 7.0, 100.0] {
            for &warm in &[0.0, 1e-6, 1.0, 1e6] {
                let step = lm_parameter(&s, &w, delta, warm, &mut zp);
                let gn_norm = fill_step(&s, &w, 0.0, &mut [0.0; 4]);
                assert!(delta < gn_norm, "test radius must constrain the step");
                assert!(step.par > 0.0);
                assert!(
                    (step.norm - delta).abs() <= RADIUS_TOLERANCE * delta,
                    "delta {delta} warm {warm}: |z| = {}",
                    step.norm
                );
                assert!((norm(&zp) - step.norm).abs() <= 1e-12 * step.norm);
                // ||z(lambda)|| is monotone, so being within 10 % of delta brackets lambda
                // between the roots for 0.9 delta and 1.1 delta.
                let lo = bisect_lambda(&s, &w, (1.0 + RADIUS_TOLERANCE) * delta);
                let hi = bisect_lambda(&s, &w, (1.0 - RADIUS_TOLERANCE) * delta);
                assert!(
                    step.par >= lo * (1.0 - 1e-9) && step.par <= hi * (1.0 + 1e-9),
                    "lambda {} outside [{lo}, {hi}]",
                    step.par
                );
            }
        }
    }

    #[test]
    fn no_kept_direction_gives_a_zero_step() {
        let step = lm_parameter(&[], &[], 1.0, 3.0, &mut []);
        assert_eq!(
            step,
            DampedStep {
                par: 0.0,
                norm: 0.0
            }
        );
    }
}
