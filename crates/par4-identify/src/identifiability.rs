//! What the data can and cannot tell: the spectrum of the column-scaled Jacobian, its null
//! space in named parameters, and the covariance of the estimates.

use faer::{Mat, MatRef};
use par4_model::{Geometry, PARAMETER_COUNT};

use crate::ParameterSelection;

/// What one column of a Jacobian stands for.
#[derive(Debug, Clone, PartialEq)]
pub struct ColumnInfo {
    /// Its name in reports, such as `arm2` or `frame_phi`.
    pub name: String,
    /// Length or angle, for units.
    pub kind: par4_model::ParameterKind,
    /// Its index among the 29 of K, if it is a geometric parameter.
    pub geometry_index: Option<usize>,
}

impl ParameterSelection {
    /// The columns of a Jacobian over this selection.
    pub fn columns(&self) -> Vec<ColumnInfo> {
        self.indices()
            .iter()
            .map(|&i| ColumnInfo {
                name: par4_model::PARAMETER_NAMES[i].to_owned(),
                kind: par4_model::parameter_kind(i),
                geometry_index: Some(i),
            })
            .collect()
    }
}

/// Default relative threshold below which a singular value of the column-scaled Jacobian
/// counts as zero. Distance data of a healthy campaign gives a condition number of a few
/// hundred; exact invariances give singular values at rounding level, about 1e-14.
pub const DEFAULT_RANK_RCOND: f64 = 1e-9;

/// One direction of parameter space that the data cannot see.
#[derive(Debug, Clone, PartialEq)]
pub struct NullCombination {
    /// (parameter name, coefficient in file units per unit of the leading parameter).
    pub terms: Vec<(String, f64)>,
    /// The combination written out, such as `xp0 + xp1 + xp2 + xp3`.
    pub expression: String,
    /// What it means physically, when it is a rigid motion of the base.
    pub meaning: String,
}

/// The spectrum of the column-scaled Jacobian J D^-1 (D = column norms), which does not depend
/// on the units or scale of the parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Identifiability {
    /// Numerical rank.
    pub rank: usize,
    /// sigma_max / sigma_min (infinite when rank deficient).
    pub condition_number: f64,
    /// Singular values, decreasing.
    pub singular_values: Vec<f64>,
    /// The null space in named parameters (empty when full rank).
    pub null_space: Vec<NullCombination>,
}

impl Identifiability {
    /// Whether every selected parameter is identifiable.
    pub fn is_full_rank(&self) -> bool {
        self.rank == self.singular_values.len()
    }

    /// A rank-deficient spectrum as the error that names its invisible combinations, unless
    /// the caller allows rank deficiency.
    pub fn refuse_unless(&self, allow_rank_deficient: bool) -> Result<(), crate::IdentifyError> {
        if self.is_full_rank() || allow_rank_deficient {
            return Ok(());
        }
        Err(crate::IdentifyError::RankDeficient {
            rank: self.rank,
            parameters: self.singular_values.len(),
            combinations: self.describe_null_space(),
        })
    }

    /// The null space as text, one combination per line.
    pub fn describe_null_space(&self) -> String {
        self.null_space
            .iter()
            .map(|c| format!("  {}: {}", c.expression, c.meaning))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// Standard deviations and correlations of the estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct Uncertainty {
    /// Residual standard deviation sigma = sqrt(RSS / (m - n)) (mm); `None` when m = n.
    pub sigma: Option<f64>,
    /// Degrees of freedom m - n.
    pub degrees_of_freedom: usize,
    /// Standard deviation of each selected parameter (mm or rad), from sigma^2 (J^T J)^-1.
    pub std: Vec<f64>,
    /// Correlation matrix of the selected parameters (row-major, n x n).
    pub correlation: Vec<Vec<f64>>,
    /// Pairs (i, j, rho) with |rho| > 0.95, i < j, strongest first.
    pub strong_correlations: Vec<(usize, usize, f64)>,
}

struct ScaledSvd {
    scales: Vec<f64>,
    singular_values: Vec<f64>,
    v: Mat<f64>,
}

fn scaled_svd(jacobian: MatRef<'_, f64>) -> Option<ScaledSvd> {
    let (m, n) = (jacobian.nrows(), jacobian.ncols());
    let scales: Vec<f64> = (0..n)
        .map(|c| {
            let norm = match jacobian.col(c).try_as_col_major() {
                Some(col) => crate::solver::column_norm(col.as_slice()),
                None => jacobian.col(c).norm_l2(),
            };
            if norm > 0.0 { norm } else { 1.0 }
        })
        .collect();
    if m > n
        && let Some(svd) = gram_svd(jacobian, &scales)
    {
        return Some(svd);
    }
    let scaled = Mat::from_fn(m, n, |r, c| jacobian[(r, c)] / scales[c]);
    // For a tall Jacobian the SVD of its R factor is the same and much cheaper than a direct
    // bidiagonalisation.
    let svd = if m > 2 * n {
        scaled.qr().thin_R().to_owned().thin_svd().ok()?
    } else {
        scaled.thin_svd().ok()?
    };
    let singular_values: Vec<f64> = (0..svd.S().dim()).map(|i| svd.S()[i]).collect();
    if singular_values.iter().any(|s| !s.is_finite()) {
        return None;
    }
    Some(ScaledSvd {
        scales,
        singular_values,
        v: svd.V().to_owned(),
    })
}

/// The SVD of the scaled Jacobian from the eigendecomposition of its Gram matrix, which for all
/// pairs (7140 x 22) costs one n x n product instead of a 7140-row QR. Squaring the matrix
/// squares its condition number, so the result is used only when the smallest eigenvalue is
/// well above the rounding level of the product (the test the solver uses too); otherwise,
/// in particular for rank-deficient selections, the caller falls back to the QR route.
fn gram_svd(jacobian: MatRef<'_, f64>, scales: &[f64]) -> Option<ScaledSvd> {
    let (m, n) = (jacobian.nrows(), jacobian.ncols());
    let mut gram = Mat::<f64>::zeros(n, n);
    faer::linalg::matmul::matmul(
        gram.as_mut(),
        faer::Accum::Replace,
        jacobian.transpose(),
        jacobian,
        1.0,
        faer::Par::Seq,
    );
    for j in 0..n {
        for i in 0..n {
            gram[(i, j)] /= scales[i] * scales[j];
        }
    }
    let evd = gram.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let lambda: Vec<f64> = (0..n).map(|i| evd.S()[i]).collect();
    let (lambda_min, lambda_max) = (lambda[0], lambda[n - 1]);
    let rounding = ((m as f64).sqrt() + n as f64) * f64::EPSILON * lambda_max;
    if !(lambda_min > 1e4 * rounding) {
        return None;
    }
    // Eigenvalues come non-decreasing; singular values go decreasing.
    let singular_values: Vec<f64> = lambda.iter().rev().map(|l| l.sqrt()).collect();
    let u = evd.U();
    let v = Mat::from_fn(n, n, |r, c| u[(r, n - 1 - c)]);
    Some(ScaledSvd {
        scales: scales.to_vec(),
        singular_values,
        v,
    })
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
    identifiability_from(
        scaled_svd(jacobian).as_ref(),
        jacobian.ncols(),
        columns,
        geometry,
        rcond,
    )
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
    let n = jtj.ncols();
    let svd = normal_svd(jtj, residual_count);
    (
        identifiability_from(svd.as_ref(), n, columns, geometry, rcond),
        uncertainty_from_rss(
            svd.as_ref(),
            n,
            sum_of_squares,
            residual_count.saturating_sub(n),
            rcond,
        ),
    )
}

fn normal_svd(jtj: MatRef<'_, f64>, m: usize) -> Option<ScaledSvd> {
    let n = jtj.ncols();
    if n == 0 || jtj.nrows() != n {
        return None;
    }
    let scales: Vec<f64> = (0..n)
        .map(|c| {
            let norm = jtj[(c, c)].max(0.0).sqrt();
            if norm > 0.0 { norm } else { 1.0 }
        })
        .collect();
    let gram = Mat::from_fn(n, n, |i, j| jtj[(i, j)] / (scales[i] * scales[j]));
    let evd = gram.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let lambda: Vec<f64> = (0..n).map(|i| evd.S()[i]).collect();
    if lambda.iter().any(|l| !l.is_finite()) {
        return None;
    }
    let (lambda_min, lambda_max) = (lambda[0], lambda[n - 1]);
    let rounding = crate::solver::gram_rounding(m, n, lambda_max);
    let zero_floor = if lambda_min > crate::solver::GRAM_TRUST * rounding {
        0.0
    } else {
        crate::solver::GRAM_FLOOR * rounding
    };
    let singular_values: Vec<f64> = lambda
        .iter()
        .rev()
        .map(|&l| if l > zero_floor { l.sqrt() } else { 0.0 })
        .collect();
    let u = evd.U();
    let v = Mat::from_fn(n, n, |r, c| u[(r, n - 1 - c)]);
    Some(ScaledSvd {
        scales,
        singular_values,
        v,
    })
}

fn identifiability_from(
    svd: Option<&ScaledSvd>,
    n: usize,
    columns: &[ColumnInfo],
    geometry: &Geometry,
    rcond: f64,
) -> Identifiability {
    let Some(svd) = svd else {
        return Identifiability {
            rank: 0,
            condition_number: f64::INFINITY,
            singular_values: vec![f64::NAN; n],
            null_space: Vec::new(),
        };
    };
    let s = &svd.singular_values;
    let s_max = s.first().copied().unwrap_or(0.0);
    let rank = s.iter().filter(|&&v| v > rcond * s_max).count();
    let condition_number = if rank == n && n > 0 {
        s_max / s[n - 1]
    } else {
        f64::INFINITY
    };
    // Null directions in parameter space: delta = D^-1 v for the right singular vectors of the
    // zero singular values (also those missing when m < n).
    let null: Vec<Vec<f64>> = (rank..n)
        .map(|k| (0..n).map(|i| svd.v[(i, k)] / svd.scales[i]).collect())
        .collect();
    let null_space = name_null_space(null, columns, geometry);
    Identifiability {
        rank,
        condition_number,
        singular_values: s.clone(),
        null_space,
    }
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

fn uncertainty_from(
    svd: Option<&ScaledSvd>,
    m: usize,
    n: usize,
    residuals: &[f64],
    rcond: f64,
) -> Uncertainty {
    let rss: f64 = residuals.iter().map(|r| r * r).sum();
    uncertainty_from_rss(svd, n, rss, m.saturating_sub(n), rcond)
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

fn uncertainty_from_rss(
    svd: Option<&ScaledSvd>,
    n: usize,
    rss: f64,
    degrees_of_freedom: usize,
    rcond: f64,
) -> Uncertainty {
    let sigma = (degrees_of_freedom > 0).then(|| (rss / degrees_of_freedom as f64).sqrt());
    let nan = || Uncertainty {
        sigma,
        degrees_of_freedom,
        std: vec![f64::NAN; n],
        correlation: vec![vec![f64::NAN; n]; n],
        strong_correlations: Vec::new(),
    };
    let Some(svd) = svd else { return nan() };
    let s_max = svd.singular_values.first().copied().unwrap_or(0.0);
    let mut cov = vec![vec![0.0; n]; n];
    for (k, &s) in svd.singular_values.iter().enumerate() {
        if s <= rcond * s_max {
            continue;
        }
        let w = 1.0 / (s * s);
        for i in 0..n {
            let vi = svd.v[(i, k)] / svd.scales[i];
            for j in 0..n {
                cov[i][j] += w * vi * svd.v[(j, k)] / svd.scales[j];
            }
        }
    }
    let variance = sigma.map_or(f64::NAN, |s| s * s);
    let std: Vec<f64> = (0..n).map(|i| (variance * cov[i][i]).sqrt()).collect();
    let correlation: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| cov[i][j] / (cov[i][i] * cov[j][j]).sqrt())
                .collect()
        })
        .collect();
    let mut strong_correlations: Vec<(usize, usize, f64)> = (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .map(|(i, j)| (i, j, correlation[i][j]))
        .filter(|(_, _, rho)| rho.abs() > 0.95)
        .collect();
    strong_correlations.sort_by(|a, b| b.2.abs().total_cmp(&a.2.abs()));
    Uncertainty {
        sigma,
        degrees_of_freedom,
        std,
        correlation,
        strong_correlations,
    }
}

/// The rigid motions of the base that distance data cannot see: translations along x0, y0, z0
/// and the rotation about z0, as tangent vectors in the 29-parameter space.
fn rigid_motion_generators(geometry: &Geometry) -> [([f64; PARAMETER_COUNT], &'static str); 4] {
    let mut generators = [([0.0; PARAMETER_COUNT], ""); 4];
    for (i, c) in geometry.chains.iter().enumerate() {
        let base = i * 7;
        generators[0].0[base] = 1.0;
        generators[1].0[base + 1] = 1.0;
        generators[2].0[base + 2] = 1.0;
        generators[3].0[base] = -c.yp;
        generators[3].0[base + 1] = c.xp;
        generators[3].0[base + 3] = 1.0;
    }
    generators[0].1 = "translation along x0";
    generators[1].1 = "translation along y0";
    generators[2].1 = "translation along z0";
    generators[3].1 = "rotation about z0";
    generators
}

/// Puts a null-space basis in reduced row-echelon form, so each combination leads with one
/// parameter, and names what each means.
fn name_null_space(
    basis: Vec<Vec<f64>>,
    columns: &[ColumnInfo],
    geometry: &Geometry,
) -> Vec<NullCombination> {
    let n = columns.len();
    let mut rows = basis;
    let mut pivots = Vec::new();
    let mut row = 0;
    for col in 0..n {
        if row == rows.len() {
            break;
        }
        let best =
            (row..rows.len()).max_by(|&a, &b| rows[a][col].abs().total_cmp(&rows[b][col].abs()));
        let Some(best) = best else { break };
        let scale = rows.iter().flatten().fold(0.0_f64, |m, v| m.max(v.abs()));
        if rows[best][col].abs() <= 1e-8 * scale {
            continue;
        }
        rows.swap(row, best);
        let p = rows[row][col];
        rows[row].iter_mut().for_each(|v| *v /= p);
        for other in 0..rows.len() {
            if other != row {
                let f = rows[other][col];
                for c in 0..n {
                    rows[other][c] -= f * rows[row][c];
                }
            }
        }
        pivots.push(col);
        row += 1;
    }
    let generators = rigid_motion_generators(geometry);
    rows.into_iter()
        .take(pivots.len())
        .map(|r| {
            // Coefficients in file units (mm, deg) per unit of the leading parameter.
            let lead = r.iter().position(|v| v.abs() > 1e-9).unwrap_or(0);
            let to_file = |i: usize, v: f64| columns[i].kind.to_file_units(v);
            let lead_file = to_file(lead, r[lead]);
            let terms: Vec<(String, f64)> = r
                .iter()
                .enumerate()
                .filter(|(_, v)| v.abs() > 1e-9)
                .map(|(i, &v)| (columns[i].name.clone(), to_file(i, v) / lead_file))
                .collect();
            let expression = format_terms(&terms);
            let mut full = [0.0; PARAMETER_COUNT];
            let mut outside_geometry = false;
            for (i, &v) in r.iter().enumerate() {
                match columns[i].geometry_index {
                    Some(k) => full[k] = v,
                    None => outside_geometry |= v.abs() > 1e-9,
                }
            }
            let meaning = if outside_geometry {
                "these unknowns compensate each other exactly for the measured poses".to_owned()
            } else {
                describe_direction(&full, &generators)
            };
            NullCombination {
                terms,
                expression,
                meaning,
            }
        })
        .collect()
}

fn format_terms(terms: &[(String, f64)]) -> String {
    let mut out = String::new();
    for (k, (name, c)) in terms.iter().enumerate() {
        let sign = if *c < 0.0 { "-" } else { "+" };
        let magnitude = c.abs();
        let coefficient = if (magnitude - 1.0).abs() < 1e-6 {
            String::new()
        } else {
            format!("{magnitude:.4} ")
        };
        if k == 0 {
            out.push_str(&format!(
                "{}{coefficient}{name}",
                if *c < 0.0 { "-" } else { "" }
            ));
        } else {
            out.push_str(&format!(" {sign} {coefficient}{name}"));
        }
    }
    out
}

/// Whether a direction of parameter space is a rigid motion of the base, and which.
fn describe_direction(
    direction: &[f64; PARAMETER_COUNT],
    generators: &[([f64; PARAMETER_COUNT], &'static str); 4],
) -> String {
    // Least squares of the direction on the generators (4 x 4 normal equations).
    let g = nalgebra::SMatrix::<f64, PARAMETER_COUNT, 4>::from_fn(|r, c| generators[c].0[r]);
    let d = nalgebra::SVector::<f64, PARAMETER_COUNT>::from_column_slice(direction);
    let Some(coefficients) = (g.transpose() * g).lu().solve(&(g.transpose() * d)) else {
        return "these parameters compensate each other exactly for the measured poses".to_owned();
    };
    let misfit = (g * coefficients - d).norm();
    if misfit > 1e-6 * d.norm() {
        return "not a rigid motion of the base: these parameters compensate each other exactly for the measured poses (add poses or remove one of them)".to_owned();
    }
    let parts: Vec<&str> = (0..4)
        .filter(|&c| coefficients[c].abs() * g.column(c).norm() > 1e-6 * d.norm())
        .map(|c| generators[c].1)
        .collect();
    let motion = if parts.len() == 1 {
        format!("a {} of the whole base", parts[0])
    } else {
        format!("a rigid motion of the whole base ({})", parts.join(" + "))
    };
    format!("{motion} is invisible to distances: fix one of these parameters")
}
