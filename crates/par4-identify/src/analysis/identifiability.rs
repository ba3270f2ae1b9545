//! Identifiability: the numerical rank of the scaled Jacobian and its null space, each
//! direction written in named parameters and recognised when it is a rigid motion of the base.

use par4_model::{EXTENDED_PARAMETER_COUNT, Geometry, PARALLELOGRAM_PARAMETER_COUNT};

use super::parallelogram::describe_defect_direction;

use super::ColumnInfo;
use super::spectrum::ScaledSvd;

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

pub(super) fn identifiability_from(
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

/// The rigid motions of the base that distance data cannot see: translations along x0, y0, z0
/// and the rotation about z0, as tangent vectors in the space of the extended vector (they
/// leave the tilts alone: the tilts are about u_i, which turns with alpha_i).
fn rigid_motion_generators(
    geometry: &Geometry,
) -> [([f64; EXTENDED_PARAMETER_COUNT], &'static str); 4] {
    let mut generators = [([0.0; EXTENDED_PARAMETER_COUNT], ""); 4];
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
            let mut full = [0.0; EXTENDED_PARAMETER_COUNT];
            let mut defects = [0.0; PARALLELOGRAM_PARAMETER_COUNT];
            let mut outside_geometry = false;
            for (i, &v) in r.iter().enumerate() {
                match columns[i].geometry_index {
                    Some(k) if k >= EXTENDED_PARAMETER_COUNT => {
                        defects[k - EXTENDED_PARAMETER_COUNT] = v;
                    }
                    Some(k) => {
                        full[k] = v;
                        if let Some(t) = columns[i].tied_index {
                            full[t] = v;
                        }
                    }
                    None => outside_geometry |= v.abs() > 1e-9,
                }
            }
            let meaning = if defects.iter().any(|v| v.abs() > 1e-9) {
                describe_defect_direction(&defects)
            } else if outside_geometry {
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
    direction: &[f64; EXTENDED_PARAMETER_COUNT],
    generators: &[([f64; EXTENDED_PARAMETER_COUNT], &'static str); 4],
) -> String {
    // Least squares of the direction on the generators (4 x 4 normal equations).
    let g =
        nalgebra::SMatrix::<f64, EXTENDED_PARAMETER_COUNT, 4>::from_fn(|r, c| generators[c].0[r]);
    let d = nalgebra::SVector::<f64, EXTENDED_PARAMETER_COUNT>::from_column_slice(direction);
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
