//! Order statistics over Monte Carlo runs, and the geometric measures of the validations.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::Serialize;

/// How [`percentile`] is defined, written into every summary.
pub const PERCENTILE_DEFINITION: &str = "linear interpolation between order statistics: with the n \
values sorted as x_0 <= ... <= x_(n-1), the p-quantile is x_k + f (x_(k+1) - x_k) where \
k + f = p (n - 1) (Hyndman and Fan type 7, numpy's default); the median is p = 0.5";

/// The p-quantile (p in [0, 1]) of `values` as defined by [`PERCENTILE_DEFINITION`]; NaN for an
/// empty slice. NaN values sort last.
pub fn percentile(values: &[f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    percentile_of_sorted(&sorted, p)
}

fn percentile_of_sorted(sorted: &[f64], p: f64) -> f64 {
    let position = p.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let k = position.floor() as usize;
    let f = position - k as f64;
    match sorted.get(k + 1) {
        Some(next) if f > 0.0 => sorted[k] + f * (next - sorted[k]),
        _ => sorted[k],
    }
}

/// The median and the 95th percentile of a statistic over runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantiles {
    /// 50th percentile.
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
}

impl Quantiles {
    /// The quantiles of `values` (NaN for an empty slice).
    pub fn of(values: &[f64]) -> Self {
        Self {
            median: percentile(values, 0.5),
            p95: percentile(values, 0.95),
        }
    }
}

/// The largest absolute value and the root mean square of a set of errors (mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MaxRms {
    /// Largest |error|.
    pub max: f64,
    /// Root mean square.
    pub rms: f64,
}

impl MaxRms {
    /// Of `errors` (zeros for an empty slice).
    pub fn of(errors: &[f64]) -> Self {
        if errors.is_empty() {
            return Self { max: 0.0, rms: 0.0 };
        }
        Self {
            max: errors.iter().fold(0.0, |m: f64, e| m.max(e.abs())),
            rms: (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt(),
        }
    }
}

/// The quantiles over runs of the max and rms of a per-run error set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorQuantiles {
    /// Quantiles of the per-run largest error.
    pub max: Quantiles,
    /// Quantiles of the per-run rms error.
    pub rms: Quantiles,
}

impl ErrorQuantiles {
    /// Over the per-run values.
    pub fn of(per_run: &[MaxRms]) -> Self {
        let max: Vec<f64> = per_run.iter().map(|e| e.max).collect();
        let rms: Vec<f64> = per_run.iter().map(|e| e.rms).collect();
        Self {
            max: Quantiles::of(&max),
            rms: Quantiles::of(&rms),
        }
    }
}

/// The largest distance between any two of `points` (the rotation test's drift). 0 for fewer
/// than two points.
pub fn max_pairwise_distance(points: &[[f64; 3]]) -> f64 {
    let mut best = 0.0_f64;
    for (i, a) in points.iter().enumerate() {
        for b in &points[i + 1..] {
            best = best.max(distance(*a, *b));
        }
    }
    best
}

/// |a - b|.
pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The least-squares line of `points`: their centroid and the unit direction of largest spread
/// (the principal axis of the scatter matrix), which minimises the sum of squared orthogonal
/// distances. `None` for fewer than two points or when all coincide.
pub fn fit_line(points: &[[f64; 3]]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let centroid = points
        .iter()
        .fold(Vector3::zeros(), |s, p| s + Vector3::from(*p))
        / n;
    let mut scatter = Matrix3::zeros();
    for p in points {
        let d = Vector3::from(*p) - centroid;
        scatter += d * d.transpose();
    }
    let eigen = SymmetricEigen::new(scatter);
    let (k, &largest) = eigen
        .eigenvalues
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    // NaN coordinates give a NaN eigenvalue, which must also end here.
    if largest.is_nan() || largest <= 0.0 {
        return None;
    }
    Some((centroid, eigen.eigenvectors.column(k).normalize()))
}

/// Straightness: the largest orthogonal distance of `points` to their least-squares line
/// ([`fit_line`]). 0 when there is no line to fit (fewer than two distinct points).
pub fn straightness(points: &[[f64; 3]]) -> f64 {
    let Some((centroid, direction)) = fit_line(points) else {
        return 0.0;
    };
    points
        .iter()
        .map(|p| {
            let d = Vector3::from(*p) - centroid;
            (d - direction * d.dot(&direction)).norm()
        })
        .fold(0.0, f64::max)
}
