//! What the data can and cannot tell: the spectrum of the column-scaled Jacobian (or of the
//! information matrix of the normal equations), its null space in named parameters, and the
//! covariance of the estimates.
//!
//! - [`identifiability`]: rank, condition number, singular values and the null space, with
//!   the rigid motions of the base named;
//! - [`uncertainty`]: standard deviations and correlations: sigma^2 (J^T J)^+ for independent
//!   residuals, and the sandwich (J^T J)^+ J^T Sigma_r J (J^T J)^+ with Sigma_r propagated from
//!   the noise of the measured points for distances and joint residuals;
//! - [`statistics`]: the F distribution's tail, for the test between nested models;
//! - [`spectrum`]: the scaled SVD they share, from J, from `J^T J`, or from a reduced
//!   information matrix.

mod identifiability;
mod parallelogram;
mod spectrum;
mod statistics;
mod uncertainty;

pub use identifiability::{DEFAULT_RANK_RCOND, Identifiability, NullCombination};
pub use statistics::{chi_square_upper_tail, f_distribution_upper_tail};
pub use uncertainty::Uncertainty;

use faer::{Mat, MatRef};
use par4_model::{Geometry, ParameterKind};

use crate::ParameterSelection;
use crate::problem::point_noise::PointNoise;
use crate::problem::position::FRAME_PARAMETER_NAMES;
use identifiability::identifiability_from;
use spectrum::{ScaledSvd, normal_svd, scaled_svd};
use uncertainty::{
    uncertainty_from, uncertainty_from_rss, uncertainty_predicted, uncertainty_sandwich,
};

/// What one column of a Jacobian stands for.
#[derive(Debug, Clone, PartialEq)]
pub struct ColumnInfo {
    /// Its name in reports, such as `arm2` or `frame_phi`.
    pub name: String,
    /// Length or angle, for units.
    pub kind: par4_model::ParameterKind,
    /// Its index in the extended vector (the 29 of K, then the tilts, then the defects of the
    /// parallelograms from [`crate::DEFECT_COLUMN_OFFSET`]), if it is a geometric parameter;
    /// for a tied pair of tilts, the leading tilt's.
    pub geometry_index: Option<usize>,
    /// For a tied pair of tilts, the index of the tilt that follows the leading one.
    pub tied_index: Option<usize>,
}

impl ParameterSelection {
    /// The columns of a Jacobian over this selection.
    pub fn columns(&self) -> Vec<ColumnInfo> {
        self.indices()
            .iter()
            .zip(self.names())
            .enumerate()
            .map(|(column, (&i, name))| ColumnInfo {
                name: name.to_owned(),
                kind: crate::selection::selectable_parameter_kind(i),
                geometry_index: Some(i),
                tied_index: self.tied_index(column),
            })
            .collect()
    }
}

/// The columns of the selected parameters followed by the six frame unknowns, which have no
/// geometric index (they take no part in naming a null space).
pub(crate) fn with_frame_columns(selection: &ParameterSelection) -> Vec<ColumnInfo> {
    let mut columns = selection.columns();
    for (k, name) in FRAME_PARAMETER_NAMES.iter().enumerate() {
        let kind = if k < 3 {
            ParameterKind::Angle
        } else {
            ParameterKind::Length
        };
        columns.push(ColumnInfo {
            name: (*name).to_owned(),
            kind,
            geometry_index: None,
            tied_index: None,
        });
    }
    columns
}

/// The identifiability of the unknowns whose columns are described by `columns`, from a
/// Jacobian of the residuals with respect to them.
///
/// `geometry` is the point of linearisation; it gives the rigid-motion generators that name the
/// null space.
pub fn analyse_identifiability(
    jacobian: MatRef<'_, f64>,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> Identifiability {
    // A full-rank Jacobian needs only its singular values (see `full_rank_singular_values`).
    let svd = match spectrum::full_rank_singular_values(jacobian, rcond) {
        Some((scales, singular_values)) => Some(ScaledSvd {
            scales,
            singular_values,
            v: Mat::new(),
        }),
        None => scaled_svd(jacobian),
    };
    identifiability_from(svd.as_ref(), jacobian.ncols(), columns, geometry, rcond)
}

/// Identifiability and uncertainty at a solution, from one SVD of the scaled Jacobian.
pub fn analyse_solution(
    jacobian: MatRef<'_, f64>,
    residuals: &[f64],
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> (Identifiability, Uncertainty) {
    let svd = scaled_svd(jacobian);
    (
        identifiability_from(svd.as_ref(), jacobian.ncols(), columns, geometry, rcond),
        uncertainty_from(
            svd.as_ref(),
            jacobian.nrows(),
            jacobian.ncols(),
            residuals,
            rcond,
        ),
    )
}

/// [`analyse_identifiability`] from the normal equations `J^T J` of an m-row Jacobian, for
/// problems that never form J (see [`crate::levenberg_marquardt_normal_equations`]).
///
/// The spectrum is that of `D^-1 J^T J D^-1` with D = sqrt(diag(J^T J)) = the column norms, as
/// from J. When its smallest eigenvalue is resolved (the test of the dense Gram route) the
/// result is the dense one up to rounding; otherwise, where the dense analysis would take a QR
/// of J, eigenvalues at or below 100 times the rounding level are reported as zero singular
/// values (null directions), so the rank is decided at about `5.6e-6 s_max` for m = 2e6 rather
/// than at `rcond s_max`, and the null vectors are known only to about that relative accuracy.
pub fn analyse_identifiability_normal(
    jtj: MatRef<'_, f64>,
    residual_count: usize,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> Identifiability {
    identifiability_from(
        normal_svd(jtj, residual_count).as_ref(),
        jtj.ncols(),
        columns,
        geometry,
        rcond,
    )
}

/// [`analyse_solution`] from the normal equations `J^T J` of an m-row Jacobian and the residual
/// sum of squares (see [`analyse_identifiability_normal`] for the accuracy).
pub fn analyse_solution_normal(
    jtj: MatRef<'_, f64>,
    residual_count: usize,
    sum_of_squares: f64,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> (Identifiability, Uncertainty) {
    analyse_information(
        jtj,
        residual_count,
        sum_of_squares,
        residual_count.saturating_sub(jtj.ncols()),
        columns,
        geometry,
        rcond,
    )
}

/// The covariance of the estimates at the optimum, sigma^2 (J^T J)^+, from the scaled SVD.
pub fn estimate_uncertainty(
    jacobian: MatRef<'_, f64>,
    residuals: &[f64],
    rcond: f64,
) -> Uncertainty {
    uncertainty_from(
        scaled_svd(jacobian).as_ref(),
        jacobian.nrows(),
        jacobian.ncols(),
        residuals,
        rcond,
    )
}

/// Identifiability and uncertainty from an information matrix `J^T J` of the unknowns that
/// is not the Gram matrix of an m-row Jacobian alone: e.g. the Schur complement left after
/// eliminating nuisance unknowns. `residual_count` sets the rounding level (as in
/// [`analyse_identifiability_normal`]), and the degrees of freedom are given, because the
/// eliminated unknowns take some.
pub(crate) fn analyse_information(
    information: MatRef<'_, f64>,
    residual_count: usize,
    sum_of_squares: f64,
    degrees_of_freedom: usize,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> (Identifiability, Uncertainty) {
    let n = information.ncols();
    let svd = normal_svd(information, residual_count);
    (
        identifiability_from(svd.as_ref(), n, columns, geometry, rcond),
        uncertainty_from_rss(svd.as_ref(), n, sum_of_squares, degrees_of_freedom, rcond),
    )
}

/// [`analyse_solution`] for residuals driven by the noise of the measured points (`noise`):
/// the covariance is the sandwich of `uncertainty.rs`, with the point noise estimated from
/// the residuals by `noise`. The spectrum and the noise estimate are computed side by side,
/// then the identifiability and the uncertainty: the analysis is sequential work at the end
/// of every identification.
pub(crate) fn analyse_solution_propagated(
    jacobian: MatRef<'_, f64>,
    residuals: &[f64],
    noise: impl FnOnce() -> PointNoise + Send,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> (Identifiability, Uncertainty) {
    let (m, n) = (jacobian.nrows(), jacobian.ncols());
    let (svd, noise) = rayon::join(|| scaled_svd(jacobian), noise);
    let rss: f64 = residuals.iter().map(|r| r * r).sum();
    rayon::join(
        || identifiability_from(svd.as_ref(), n, columns, geometry, rcond),
        || uncertainty_sandwich(svd.as_ref(), n, rss, m.saturating_sub(n), &noise, rcond),
    )
}

/// [`analyse_solution_normal`] for residuals driven by the noise of the measured points.
pub(crate) fn analyse_solution_normal_propagated(
    jtj: MatRef<'_, f64>,
    residual_count: usize,
    sum_of_squares: f64,
    noise: &PointNoise,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> (Identifiability, Uncertainty) {
    analyse_information_propagated(
        jtj,
        residual_count,
        sum_of_squares,
        residual_count.saturating_sub(jtj.ncols()),
        noise,
        columns,
        geometry,
        rcond,
    )
}

/// [`analyse_information`] for residuals driven by the noise of the measured points, `noise`
/// projected like the information (the eliminated unknowns taken out).
#[allow(clippy::too_many_arguments)]
pub(crate) fn analyse_information_propagated(
    information: MatRef<'_, f64>,
    residual_count: usize,
    sum_of_squares: f64,
    degrees_of_freedom: usize,
    noise: &PointNoise,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> (Identifiability, Uncertainty) {
    let n = information.ncols();
    let svd = normal_svd(information, residual_count);
    (
        identifiability_from(svd.as_ref(), n, columns, geometry, rcond),
        uncertainty_sandwich(
            svd.as_ref(),
            n,
            sum_of_squares,
            degrees_of_freedom,
            noise,
            rcond,
        ),
    )
}

/// The sandwich covariance predicted for a known point noise `point_sigma` (mm per
/// coordinate), from the normal equations `J^T J` of an m-row Jacobian and the coupling of
/// the point noise, with the identifiability of the same spectrum, so that a caller can refuse
/// a selection the distances cannot see rather than report the pseudo-inverse's std.
pub(crate) fn predict_analysis(
    jtj: MatRef<'_, f64>,
    residual_count: usize,
    noise: &PointNoise,
    point_sigma: f64,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> (Identifiability, Uncertainty) {
    let n = jtj.ncols();
    let svd = normal_svd(jtj, residual_count);
    (
        identifiability_from(svd.as_ref(), n, columns, geometry, rcond),
        uncertainty_predicted(
            svd.as_ref(),
            n,
            residual_count.saturating_sub(n),
            noise,
            point_sigma,
            rcond,
        ),
    )
}
