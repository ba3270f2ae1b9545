use par4_model::{
    EXTENDED_PARAMETER_COUNT, EXTENDED_PARAMETER_NAMES, Geometry, PARALLELOGRAM_PARAMETER_COUNT,
    PARALLELOGRAM_PARAMETER_NAMES, PARAMETER_COUNT, PARAMETER_NAMES, ParallelogramGeometry,
    ParameterKind, extended_parameter_index, parallelogram_parameter_index,
    parallelogram_parameter_kind, parameter_kind, tilt_index,
};

use crate::IdentifyError;

/// The parameters to identify: a named subset of the extended vector of par4-model (the 29 of
/// K, then the tilts `tilt0..tilt3` of the motor axes) and of the 24 defects of the forearm
/// parallelograms (`rod_difference0` .. `plate_bar_vertical3`, index
/// [`DEFECT_COLUMN_OFFSET`] + their index in the defect vector), in that order.
///
/// The defects need a geometry with a `[parallelogram]` section, which gives the drawing
/// values (spacings, lever arms) they act through; [`DEFECTS_SHORTHAND`] names all 24.
///
/// Besides single entries, a column can be a *tied pair of tilts*: `tilt02` sets
/// beta_0 = beta_2 to one value and `tilt13` sets beta_1 = beta_3. These are the tilts with no
/// rigid part (see `docs/model.md`, "What the data can see of the tilts"): the combination of
/// the extended model, [`Self::extended_default`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParameterSelection {
    columns: Vec<SelectedColumn>,
    /// `columns[c].index`, kept as a slice for [`Self::indices`].
    indices: Vec<usize>,
    /// Whether some column is a tied pair: without one, [`Self::project`] is a plain gather.
    has_tied: bool,
}

/// One unknown: the entry `index` of the extended vector, and `tied` set to the same value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SelectedColumn {
    index: usize,
    tied: Option<usize>,
}

/// The tied tilt pairs: name, the chain that leads, the opposite chain that follows it.
pub const TIED_TILT_NAMES: [&str; 2] = ["tilt02", "tilt13"];

/// Index of the first defect in a selection's index space: the defects follow the extended
/// vector.
pub const DEFECT_COLUMN_OFFSET: usize = EXTENDED_PARAMETER_COUNT;

/// Size of a selection's index space: the extended vector and the defect vector.
pub const SELECTABLE_PARAMETER_COUNT: usize =
    EXTENDED_PARAMETER_COUNT + PARALLELOGRAM_PARAMETER_COUNT;

/// The name that selects all 24 defects of the parallelograms at once.
pub const DEFECTS_SHORTHAND: &str = "defects";

/// The name of entry `index` of a selection's index space.
pub fn selectable_parameter_name(index: usize) -> &'static str {
    match index.checked_sub(DEFECT_COLUMN_OFFSET) {
        Some(d) => PARALLELOGRAM_PARAMETER_NAMES[d],
        None => EXTENDED_PARAMETER_NAMES[index],
    }
}

/// The kind (length or angle) of entry `index` of a selection's index space.
pub fn selectable_parameter_kind(index: usize) -> ParameterKind {
    match index.checked_sub(DEFECT_COLUMN_OFFSET) {
        Some(d) => parallelogram_parameter_kind(d),
        None => parameter_kind(index),
    }
}

fn tied_tilt(name: &str) -> Option<SelectedColumn> {
    let chain = TIED_TILT_NAMES.iter().position(|n| *n == name)?;
    Some(SelectedColumn {
        index: tilt_index(chain),
        tied: Some(tilt_index(chain + 2)),
    })
}

impl Default for ParameterSelection {
    fn default() -> Self {
        Self::paper_default()
    }
}

impl ParameterSelection {
    /// The paper's 22 parameters: all but xp0, yp0, zp0 (P0 fixes the frame) and the four alpha
    /// (hypothesis iii, orthogonal motor axes).
    pub fn paper_default() -> Self {
        let excluded = ["xp0", "yp0", "zp0", "alpha0", "alpha1", "alpha2", "alpha3"];
        Self::of_indices(
            (0..PARAMETER_COUNT)
                .filter(|&i| !excluded.contains(&PARAMETER_NAMES[i]))
                .collect(),
        )
    }

    /// The extended model: the paper's 22 and the two tilt pairs without rigid part,
    /// `tilt02` (beta_0 = beta_2) and `tilt13` (beta_1 = beta_3): 24 unknowns.
    pub fn extended_default() -> Self {
        let mut columns = Self::paper_default().columns;
        columns.extend(TIED_TILT_NAMES.iter().filter_map(|n| tied_tilt(n)));
        Self::of_columns(columns)
    }

    /// All 29 parameters of K (rank deficient for distance data: see
    /// [`crate::Identifiability`]).
    pub fn all() -> Self {
        Self::of_indices((0..PARAMETER_COUNT).collect())
    }

    fn of_indices(indices: Vec<usize>) -> Self {
        Self::of_columns(
            indices
                .into_iter()
                .map(|index| SelectedColumn { index, tied: None })
                .collect(),
        )
    }

    fn of_columns(columns: Vec<SelectedColumn>) -> Self {
        Self {
            indices: columns.iter().map(|c| c.index).collect(),
            has_tied: columns.iter().any(|c| c.tied.is_some()),
            columns,
        }
    }

    /// A selection from names such as `["arm0", "forearm0", "h", "tilt02", "rod_difference1"]`:
    /// any name of the extended vector, a tied tilt pair of [`TIED_TILT_NAMES`], a defect of
    /// the parallelograms, or [`DEFECTS_SHORTHAND`] for all 24; sorted into index order.
    /// A tilt named both alone and in a pair is refused as a duplicate, and so is a defect
    /// named both alone and through the shorthand.
    pub fn from_names<S: AsRef<str>>(names: &[S]) -> Result<Self, IdentifyError> {
        let mut columns: Vec<SelectedColumn> = Vec::with_capacity(names.len());
        let mut expanded: Vec<&str> = Vec::with_capacity(names.len());
        for name in names {
            let name = name.as_ref();
            if name == DEFECTS_SHORTHAND {
                expanded.extend(PARALLELOGRAM_PARAMETER_NAMES);
            } else {
                expanded.push(name);
            }
        }
        for name in expanded {
            let column = match extended_parameter_index(name) {
                Some(index) => SelectedColumn { index, tied: None },
                None => match parallelogram_parameter_index(name) {
                    Some(d) => SelectedColumn {
                        index: DEFECT_COLUMN_OFFSET + d,
                        tied: None,
                    },
                    None => tied_tilt(name).ok_or_else(|| IdentifyError::UnknownParameter {
                        name: name.to_owned(),
                    })?,
                },
            };
            let entries = |c: &SelectedColumn| [Some(c.index), c.tied];
            let overlaps = columns.iter().any(|c| {
                entries(c)
                    .iter()
                    .flatten()
                    .any(|i| entries(&column).contains(&Some(*i)))
            });
            if overlaps {
                return Err(IdentifyError::DuplicateParameter {
                    name: name.to_owned(),
                });
            }
            columns.push(column);
        }
        if columns.is_empty() {
            return Err(IdentifyError::EmptySelection);
        }
        columns.sort_unstable_by_key(|c| c.index);
        Ok(Self::of_columns(columns))
    }

    /// Per column, the index into the extended vector that it sets (for a tied pair, the
    /// leading tilt's; [`Self::tied_index`] gives the other), increasing.
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// The second extended index that column `column` sets, for a tied pair of tilts.
    pub fn tied_index(&self, column: usize) -> Option<usize> {
        self.columns[column].tied
    }

    /// Whether some column is a tilt or a defect, so that the Jacobians need the derivatives
    /// with respect to the tilts (the 33 columns of the extended vector rather than K's 29).
    pub fn is_extended(&self) -> bool {
        self.columns.iter().any(|c| c.index >= PARAMETER_COUNT)
    }

    /// Whether some column is a defect of the parallelograms.
    pub fn has_defects(&self) -> bool {
        self.columns.iter().any(|c| c.index >= DEFECT_COLUMN_OFFSET)
    }

    /// This selection without its defect columns (for a formulation that does not model the
    /// parallelograms), or `None` when nothing else is selected.
    pub fn without_defects(&self) -> Option<Self> {
        let columns: Vec<SelectedColumn> = self
            .columns
            .iter()
            .copied()
            .filter(|c| c.index < DEFECT_COLUMN_OFFSET)
            .collect();
        (!columns.is_empty()).then(|| Self::of_columns(columns))
    }

    /// Refuses a selection of defects for a geometry without a `[parallelogram]` section: the
    /// defects act through its spacings and lever arms, which come from the drawing.
    pub fn check_geometry(&self, geometry: &Geometry) -> Result<(), IdentifyError> {
        match self
            .columns
            .iter()
            .find(|c| c.index >= DEFECT_COLUMN_OFFSET)
        {
            Some(c) if geometry.parallelogram.is_none() => {
                Err(IdentifyError::DefectsWithoutParallelogram {
                    name: selectable_parameter_name(c.index).to_owned(),
                })
            }
            _ => Ok(()),
        }
    }

    /// Number of selected parameters.
    pub fn len(&self) -> usize {
        self.columns.len()
    }

    /// Whether nothing is selected (never true for a constructed selection).
    pub fn is_empty(&self) -> bool {
        self.columns.is_empty()
    }

    /// Names of the selected parameters (a tied pair under its name, `tilt02` or `tilt13`).
    pub fn names(&self) -> Vec<&'static str> {
        self.columns
            .iter()
            .map(|c| match c.tied {
                Some(_) => TIED_TILT_NAMES[c.index - PARAMETER_COUNT],
                None => selectable_parameter_name(c.index),
            })
            .collect()
    }

    /// Kinds (length or angle) of the selected parameters.
    pub fn kinds(&self) -> Vec<ParameterKind> {
        self.columns
            .iter()
            .map(|c| selectable_parameter_kind(c.index))
            .collect()
    }

    /// The selected values of a geometry (mm, rad); a tied pair reads its leading tilt (and
    /// [`Self::insert`] then sets the other to it: a geometry whose opposite tilts differ
    /// becomes one whose rigid part is zero, beta_2 = beta_0 and beta_3 = beta_1).
    /// A defect reads the geometry's `[parallelogram]` section (zero without one).
    pub fn extract(&self, geometry: &Geometry) -> Vec<f64> {
        let k = geometry.to_extended_vector();
        let defects = geometry
            .parallelogram
            .map_or([0.0; PARALLELOGRAM_PARAMETER_COUNT], |p| p.defect_vector());
        self.columns
            .iter()
            .map(|c| match c.index.checked_sub(DEFECT_COLUMN_OFFSET) {
                Some(d) => defects[d],
                None => k[c.index],
            })
            .collect()
    }

    /// `base` with the selected parameters replaced by `values` (both entries of a tied pair),
    /// as an extended vector; the defect columns are not in it (see [`Self::defects_of`]).
    pub fn insert(
        &self,
        base: &[f64; EXTENDED_PARAMETER_COUNT],
        values: &[f64],
    ) -> [f64; EXTENDED_PARAMETER_COUNT] {
        let mut k = *base;
        for (c, &v) in self.columns.iter().zip(values) {
            if c.index >= DEFECT_COLUMN_OFFSET {
                continue;
            }
            k[c.index] = v;
            if let Some(t) = c.tied {
                k[t] = v;
            }
        }
        k
    }

    /// The geometry of `base` with the selected parameters of the extended vector set to
    /// `values`, validated, without a `[parallelogram]` section (the defect columns are left
    /// out: [`Self::geometry_of`] keeps them).
    pub fn geometry(
        &self,
        base: &[f64; EXTENDED_PARAMETER_COUNT],
        values: &[f64],
    ) -> Result<Geometry, par4_model::ModelError> {
        Geometry::from_extended_vector(&self.insert(base, values))
    }

    /// `base`'s parallelograms with the selected defects set to `values` (the columns of
    /// the selection, all of them), validated.
    pub fn defects_of(
        &self,
        base: &ParallelogramGeometry,
        values: &[f64],
    ) -> Result<ParallelogramGeometry, par4_model::ModelError> {
        if !self.has_defects() {
            return Ok(*base);
        }
        let mut p = base.defect_vector();
        for (c, &v) in self.columns.iter().zip(values) {
            if let Some(d) = c.index.checked_sub(DEFECT_COLUMN_OFFSET) {
                p[d] = v;
            }
        }
        base.with_defect_vector(&p)
    }

    /// The whole geometry of `base` with the selected parameters set to `values`: K and the
    /// tilts, and the selected defects in `base`'s `[parallelogram]` section (kept with its
    /// drawing values), validated.
    pub fn geometry_of(
        &self,
        base: &Geometry,
        values: &[f64],
    ) -> Result<Geometry, par4_model::ModelError> {
        let geometry = self.geometry(&base.to_extended_vector(), values)?;
        let parallelogram = match &base.parallelogram {
            Some(p) => Some(self.defects_of(p, values)?),
            None => None,
        };
        geometry.with_parallelogram(parallelogram)
    }

    /// The derivatives over the selected columns of a row of derivatives over the extended
    /// vector (`full` of 29 entries when no tilt is selected, else 33, and
    /// [`SELECTABLE_PARAMETER_COUNT`] with the defects): a tied pair's column is the sum of
    /// its two entries' (chain rule). Writes `out[..self.len()]`.
    pub fn project(&self, full: &[f64], out: &mut [f64]) {
        // The mode tracker projects four rows per point at every accepted iterate: without a
        // tied pair the projection is a gather through the index slice, with no branch per
        // entry.
        if !self.has_tied {
            for (o, &index) in out.iter_mut().zip(&self.indices) {
                *o = full[index];
            }
            return;
        }
        for (o, c) in out.iter_mut().zip(&self.columns) {
            *o = full[c.index] + c.tied.map_or(0.0, |t| full[t]);
        }
    }

    /// [`Self::project`] of the four rows of a pose sensitivity (x, y, z, theta over the
    /// first `C` entries of the extended vector) into `out`, row-major with `self.len()`
    /// columns: one pass over the selected columns for all four rows, which the mode tracker
    /// runs for every point at every accepted iterate.
    pub(crate) fn project_rows<const C: usize>(&self, full: &[[f64; C]; 4], out: &mut [f64]) {
        let n = self.len();
        if self.has_tied {
            for (row, o) in full.iter().zip(out.chunks_exact_mut(n)) {
                self.project(row, o);
            }
            return;
        }
        let (o0, rest) = out.split_at_mut(n);
        let (o1, rest) = rest.split_at_mut(n);
        let (o2, o3) = rest.split_at_mut(n);
        for (c, &index) in self.indices.iter().enumerate() {
            o0[c] = full[0][index];
            o1[c] = full[1][index];
            o2[c] = full[2][index];
            o3[c] = full[3][index];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_default_has_22_parameters() {
        let s = ParameterSelection::paper_default();
        assert_eq!(s.len(), 22);
        assert!(!s.names().contains(&"xp0"));
        assert!(s.names().contains(&"q_offset0"));
        assert!(!s.names().iter().any(|n| n.starts_with("alpha")));
        assert!(!s.is_extended());
    }

    #[test]
    fn extended_default_adds_the_two_tilt_pairs() {
        let s = ParameterSelection::extended_default();
        assert_eq!(s.len(), 24);
        assert!(s.is_extended());
        assert_eq!(&s.names()[22..], &["tilt02", "tilt13"]);
        assert_eq!(s.tied_index(22), Some(tilt_index(2)));
        let base = Geometry::par4_nominal().to_extended_vector();
        let mut values = s.extract(&Geometry::par4_nominal());
        values[22] = 0.01;
        values[23] = -0.02;
        let k = s.insert(&base, &values);
        assert_eq!(
            [k[29], k[30], k[31], k[32]],
            [0.01, -0.02, 0.01, -0.02],
            "a tied pair sets both tilts"
        );
        let mut full = [0.0; EXTENDED_PARAMETER_COUNT];
        full[29] = 1.0;
        full[31] = 2.0;
        full[32] = 5.0;
        let mut out = vec![0.0; s.len()];
        s.project(&full, &mut out);
        assert_eq!(&out[22..], &[3.0, 5.0]);
    }

    #[test]
    fn projection_without_a_tied_pair_takes_each_selected_entry() {
        let full: Vec<f64> = (0..EXTENDED_PARAMETER_COUNT)
            .map(|i| 1.0 + i as f64 * 0.5)
            .collect();
        for s in [
            ParameterSelection::paper_default(),
            ParameterSelection::all(),
            ParameterSelection::from_names(&["arm0", "h", "tilt2"]).unwrap(),
        ] {
            let mut out = vec![f64::NAN; s.len()];
            s.project(&full, &mut out);
            let expected: Vec<f64> = s.indices().iter().map(|&i| full[i]).collect();
            assert_eq!(out, expected);
        }
    }

    #[test]
    fn four_rows_project_as_each_row_does() {
        let full: [[f64; EXTENDED_PARAMETER_COUNT]; 4] =
            std::array::from_fn(|r| std::array::from_fn(|c| (r * 100 + c) as f64 * 0.25 - 3.0));
        for s in [
            ParameterSelection::paper_default(),
            ParameterSelection::extended_default(),
            ParameterSelection::all(),
            ParameterSelection::from_names(&["arm0", "h", "tilt2"]).unwrap(),
        ] {
            let n = s.len();
            let mut together = vec![f64::NAN; 4 * n];
            s.project_rows(&full, &mut together);
            let mut one_by_one = vec![f64::NAN; 4 * n];
            for (row, out) in full.iter().zip(one_by_one.chunks_exact_mut(n)) {
                s.project(row, out);
            }
            assert_eq!(together, one_by_one);
        }
    }

    #[test]
    fn names_are_checked() {
        assert!(matches!(
            ParameterSelection::from_names(&["arm0", "forarm1"]),
            Err(IdentifyError::UnknownParameter { name }) if name == "forarm1"
        ));
        assert!(matches!(
            ParameterSelection::from_names(&["h", "h"]),
            Err(IdentifyError::DuplicateParameter { .. })
        ));
        assert!(matches!(
            ParameterSelection::from_names(&["tilt2", "tilt02"]),
            Err(IdentifyError::DuplicateParameter { name }) if name == "tilt02"
        ));
        let s = ParameterSelection::from_names(&["h", "arm0"]).unwrap();
        assert_eq!(s.indices(), &[5, 28]);
        let s = ParameterSelection::from_names(&["tilt3", "h", "tilt02"]).unwrap();
        assert_eq!(s.indices(), &[28, 29, 32]);
        assert_eq!(s.names(), vec!["h", "tilt02", "tilt3"]);
    }
}
