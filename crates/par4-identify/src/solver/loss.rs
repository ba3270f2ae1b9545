//! Robust losses of the residual blocks, and Triggs' correction of a block's residuals and
//! Jacobian rows, as Ceres' `Corrector` makes it.
//!
//! The cost of a problem is `sum_b rho(s_b)` over its residual blocks `b`, with `s_b = |r_b|^2`
//! (a block is one residual of a distance, the three coordinates of a position, the residuals of
//! one point of the inverse formulation). With the corrected block
//!
//! `r~ = sqrt(rho') / (1 - alpha) r`,  `J~ = sqrt(rho') (I - alpha r r^T / s) J`,
//! `alpha = 1 - sqrt(1 + 2 s rho'' / rho')` (0 when `rho'' <= 0` or `s = 0`),
//!
//! `J~^T r~ = rho' J^T r` is half the gradient of `rho(s)` and `J~^T J~` its Gauss-Newton
//! curvature (Triggs et al., *Bundle adjustment: a modern synthesis*, 2000). The losses here are
//! concave in `s` (`rho'' <= 0`), so, as in Ceres, `alpha` is 0 and the correction is the
//! scaling of the block by `sqrt(rho')`: iteratively reweighted least squares with the weights
//! `rho'(s_b)` re-evaluated at every linearisation.

use super::sums::{compensated_dot, sum_of_squares};

/// The largest residual block a robust loss corrects (a point of the inverse formulation has 4
/// residuals, a position 3).
pub(crate) const MAX_BLOCK: usize = 8;

/// The loss `rho(s)` applied to the squared norm `s` of each residual block. `scale` is `a`
/// (in the unit of the residuals, mm for every formulation of par4): residual blocks of norm
/// below it are treated nearly as by least squares, those far above it are down-weighted.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Loss {
    /// `rho(s) = s`: ordinary least squares (the default; the solver then runs exactly as
    /// without a loss).
    #[default]
    Squared,
    /// `rho(s) = s` for `s <= a^2`, `2 a sqrt(s) - a^2` beyond.
    Huber {
        /// `a`, > 0.
        scale: f64,
    },
    /// `rho(s) = 2 a^2 (sqrt(1 + s / a^2) - 1)`.
    SoftL1 {
        /// `a`, > 0.
        scale: f64,
    },
    /// `rho(s) = a^2 log(1 + s / a^2)`.
    Cauchy {
        /// `a`, > 0.
        scale: f64,
    },
}

/// `rho(s)` and its first two derivatives with respect to `s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossValue {
    /// `rho(s)`.
    pub rho: f64,
    /// `rho'(s)`.
    pub first: f64,
    /// `rho''(s)`.
    pub second: f64,
}

impl Loss {
    /// True for [`Loss::Squared`].
    pub fn is_squared(&self) -> bool {
        matches!(self, Self::Squared)
    }

    /// The scale `a`, or `None` for [`Loss::Squared`].
    pub fn scale(&self) -> Option<f64> {
        match *self {
            Self::Squared => None,
            Self::Huber { scale } | Self::SoftL1 { scale } | Self::Cauchy { scale } => Some(scale),
        }
    }

    /// The name used in job files and reports: `squared`, `huber`, `soft_l1`, `cauchy`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Squared => "squared",
            Self::Huber { .. } => "huber",
            Self::SoftL1 { .. } => "soft_l1",
            Self::Cauchy { .. } => "cauchy",
        }
    }

    /// `rho(s)`, `rho'(s)`, `rho''(s)` at `s >= 0`.
    pub fn evaluate(&self, s: f64) -> LossValue {
        match *self {
            Self::Squared => LossValue {
                rho: s,
                first: 1.0,
                second: 0.0,
            },
            Self::Huber { scale } => {
                let b = scale * scale;
                if s <= b {
                    LossValue {
                        rho: s,
                        first: 1.0,
                        second: 0.0,
                    }
                } else {
                    let r = s.sqrt();
                    LossValue {
                        rho: 2.0 * scale * r - b,
                        first: scale / r,
                        second: -0.5 * scale / (s * r),
                    }
                }
            }
            Self::SoftL1 { scale } => {
                let b = scale * scale;
                let t = 1.0 + s / b;
                let root = t.sqrt();
                LossValue {
                    rho: 2.0 * b * (root - 1.0),
                    first: 1.0 / root,
                    second: -0.5 / (b * t * root),
                }
            }
            Self::Cauchy { scale } => {
                let b = scale * scale;
                let t = 1.0 + s / b;
                LossValue {
                    // ln_1p keeps rho(s) ~ s accurate for s far below a^2.
                    rho: b * (s / b).ln_1p(),
                    first: 1.0 / t,
                    second: -1.0 / (b * t * t),
                }
            }
        }
    }

    /// `rho(|r|^2)` of one residual block.
    pub fn block_cost(&self, block: &[f64]) -> f64 {
        let s: f64 = block.iter().map(|v| v * v).sum();
        self.evaluate(s).rho
    }

    /// The correction of the residual block `block` (Ceres' `Corrector`).
    pub fn corrector(&self, block: &[f64]) -> Corrector {
        let s: f64 = block.iter().map(|v| v * v).sum();
        let value = self.evaluate(s);
        // A block whose rho' underflows (far beyond the scale) carries no weight.
        let sqrt_first = value.first.max(0.0).sqrt();
        if s == 0.0 || value.second <= 0.0 || value.first <= 0.0 {
            return Corrector {
                residual_scaling: sqrt_first,
                sqrt_first,
                alpha_over_s: 0.0,
            };
        }
        let d = 1.0 + 2.0 * s * value.second / value.first;
        let alpha = 1.0 - d.sqrt();
        Corrector {
            residual_scaling: sqrt_first / (1.0 - alpha),
            sqrt_first,
            alpha_over_s: alpha / s,
        }
    }
}

/// Triggs' correction of one residual block (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corrector {
    residual_scaling: f64,
    sqrt_first: f64,
    alpha_over_s: f64,
}

impl Corrector {
    /// `r~ = sqrt(rho') / (1 - alpha) r`, in place.
    pub fn correct_residuals(&self, block: &mut [f64]) {
        for v in block {
            *v *= self.residual_scaling;
        }
    }

    /// The block's entries of one Jacobian column, `column[i] = dr_i/dx_j` (with `stride`
    /// between consecutive rows of the block), corrected in place against the uncorrected
    /// residuals `block`.
    pub fn correct_column(&self, block: &[f64], column: &mut [f64], stride: usize) {
        if self.alpha_over_s == 0.0 {
            for i in 0..block.len() {
                column[i * stride] *= self.sqrt_first;
            }
            return;
        }
        let dot: f64 = (0..block.len())
            .map(|i| block[i] * column[i * stride])
            .sum();
        for (i, &r) in block.iter().enumerate() {
            let v = &mut column[i * stride];
            *v = self.sqrt_first * (*v - self.alpha_over_s * r * dot);
        }
    }

    /// For a block of one residual: the factors `(c_h, c_g)` with `J~^T J~ = c_h J^T J` and
    /// `J~^T r~ = c_g J^T r` (for problems that accumulate normal equations).
    pub fn scalar_factors(&self, r: f64) -> (f64, f64) {
        let c = self.sqrt_first * (1.0 - self.alpha_over_s * r * r);
        (c * c, c * self.residual_scaling)
    }
}

/// `|r~|^2` over the blocks of `size` residuals: the weighted sum of squares of the corrected
/// residuals, from which the analysis after a robust fit estimates the noise (the plain sum of
/// squares for [`Loss::Squared`]).
pub(crate) fn corrected_sum_of_squares(loss: &Loss, size: usize, residuals: &[f64]) -> f64 {
    if loss.is_squared() {
        return sum_of_squares(residuals);
    }
    let mut corrected = [0.0; MAX_BLOCK];
    let terms = residuals.chunks_exact(size).map(|block| {
        let corrected = &mut corrected[..size];
        corrected.copy_from_slice(block);
        loss.corrector(block).correct_residuals(corrected);
        corrected.iter().map(|v| v * v).sum::<f64>()
    });
    compensated_dot(terms.map(|t| (t, 1.0)))
}
