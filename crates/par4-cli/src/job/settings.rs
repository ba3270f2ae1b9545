//! Settings that more than one kind of job reads, each as a raw serde struct and its
//! validation: the stopping rules of the solver (`[solver]`), the parameter selection
//! (`parameters`) and where the distance solve starts (`start`).

use std::ops::Range;

use std::path::PathBuf;

use anyhow::Context as _;
use par4_identify::ParameterSelection;
use par4_model::{Geometry, PARAMETER_COUNT, PARAMETER_NAMES, parameter_index};
use serde::Deserialize;
use toml::Spanned;

use super::source::{Located, Source};

/// `start = "inverse" | "nominal"`: mode "distances" only, which each kind checks.
#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
pub(super) enum RawStart {
    Inverse,
    Nominal,
}

/// `outliers = "exclude" | "report" | "keep"`.
#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
pub(super) enum RawOutliers {
    Exclude,
    Report,
    Keep,
}

/// The outlier test of `outliers`, `outlier_threshold` and `outlier_max_fraction` (each
/// optional), a value out of range refused at its line.
pub(super) fn outlier_options(
    handling: Option<RawOutliers>,
    threshold: Option<&Spanned<f64>>,
    max_fraction: Option<&Spanned<f64>>,
    source: &Source,
) -> anyhow::Result<par4_identify::OutlierOptions> {
    let mut outliers = par4_identify::OutlierOptions::default();
    if let Some(handling) = handling {
        outliers.handling = match handling {
            RawOutliers::Exclude => par4_identify::OutlierHandling::Exclude,
            RawOutliers::Report => par4_identify::OutlierHandling::Report,
            RawOutliers::Keep => par4_identify::OutlierHandling::Keep,
        };
    }
    if let Some(threshold) = threshold {
        let value = *threshold.get_ref();
        if !(value.is_finite() && value > 0.0) {
            return Err(source.at(
                threshold.span(),
                format!("`outlier_threshold` must be a positive number, not {value}"),
            ));
        }
        outliers.threshold = value;
    }
    if let Some(fraction) = max_fraction {
        let value = *fraction.get_ref();
        if !(0.0..1.0).contains(&value) {
            return Err(source.at(
                fraction.span(),
                format!("`outlier_max_fraction` must be in [0, 1), not {value}"),
            ));
        }
        outliers.max_fraction = value;
    }
    Ok(outliers)
}

/// `[solver]`: every key optional.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSolver {
    ftol: Option<Spanned<f64>>,
    xtol: Option<Spanned<f64>>,
    gtol: Option<Spanned<f64>>,
    max_iterations: Option<Spanned<i64>>,
}

/// The parameters identified when a job does not list them: the paper's 22, all but the
/// position of motor 0 and the four motor orientations, which fix the base frame and cannot
/// be seen in distances.
pub(super) fn default_parameters() -> Vec<usize> {
    const FIXED: [&str; 7] = ["xp0", "yp0", "zp0", "alpha0", "alpha1", "alpha2", "alpha3"];
    (0..PARAMETER_COUNT)
        .filter(|&i| !FIXED.contains(&PARAMETER_NAMES[i]))
        .collect()
}

/// Stopping rules of the Levenberg-Marquardt solver (MINPACK meanings).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    /// Relative reduction of the sum of squares below which the solver stops.
    pub ftol: f64,
    /// Relative step size below which the solver stops.
    pub xtol: f64,
    /// Cosine between residuals and Jacobian columns below which the solver stops.
    pub gtol: f64,
    /// Iteration limit.
    pub max_iterations: usize,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self {
            ftol: 1e-12,
            xtol: 1e-12,
            gtol: 0.0,
            max_iterations: 200,
        }
    }
}

/// The indices into [`PARAMETER_NAMES`] of a `parameters` list, ascending; an empty list, an
/// unknown name or a name listed twice is refused at its line.
pub(super) fn select_parameters(
    list: &Spanned<Vec<Spanned<String>>>,
    source: &Source,
) -> anyhow::Result<Vec<usize>> {
    if list.get_ref().is_empty() {
        return Err(source.at(list.span(), "`parameters` is empty: name at least one"));
    }
    let mut selected: Vec<(usize, Range<usize>)> = Vec::with_capacity(list.get_ref().len());
    for name in list.get_ref() {
        let Some(index) = parameter_index(name.get_ref()) else {
            return Err(source.at(
                name.span(),
                format!(
                    "unknown parameter `{}`; valid names are {}",
                    name.get_ref(),
                    PARAMETER_NAMES.join(", ")
                ),
            ));
        };
        if let Some((_, first)) = selected.iter().find(|(i, _)| *i == index) {
            return Err(source.at(
                name.span(),
                format!(
                    "parameter `{}` is listed twice (first on line {})",
                    name.get_ref(),
                    source.line(first.start)
                ),
            ));
        }
        selected.push((index, name.span()));
    }
    let mut indices: Vec<usize> = selected.into_iter().map(|(i, _)| i).collect();
    indices.sort_unstable();
    Ok(indices)
}

impl TryFrom<Located<'_, RawSolver>> for SolverSettings {
    type Error = anyhow::Error;

    fn try_from(located: Located<'_, RawSolver>) -> anyhow::Result<Self> {
        let Located { raw, source } = located;
        let defaults = Self::default();
        let tolerance = |value: Option<Spanned<f64>>, key: &str, default: f64| match value {
            None => Ok(default),
            Some(v) if v.get_ref().is_finite() && *v.get_ref() >= 0.0 => Ok(*v.get_ref()),
            Some(v) => Err(source.at(
                v.span(),
                format!(
                    "solver `{key}` = {} must be a finite number >= 0",
                    v.get_ref()
                ),
            )),
        };
        let max_iterations = match raw.max_iterations {
            None => defaults.max_iterations,
            Some(v) => match usize::try_from(*v.get_ref()) {
                Ok(n) if n >= 1 => n,
                _ => {
                    return Err(source.at(
                        v.span(),
                        format!(
                            "solver `max_iterations` = {} must be at least 1",
                            v.get_ref()
                        ),
                    ));
                }
            },
        };
        Ok(Self {
            ftol: tolerance(raw.ftol, "ftol", defaults.ftol)?,
            xtol: tolerance(raw.xtol, "xtol", defaults.xtol)?,
            gtol: tolerance(raw.gtol, "gtol", defaults.gtol)?,
            max_iterations,
        })
    }
}

/// The `nominal` key of a job: its path, and the geometry it names (the paper's nominal when
/// the key is absent).
pub(super) fn nominal_geometry(
    nominal: Option<&Spanned<String>>,
    source: &Source,
) -> anyhow::Result<(Option<PathBuf>, Geometry)> {
    let path = nominal
        .map(|p| source.existing_file(p, "nominal"))
        .transpose()?;
    let geometry = match &path {
        Some(path) => {
            Geometry::load(path).with_context(|| format!("{}: `nominal`", source.label))?
        }
        None => Geometry::par4_nominal(),
    };
    Ok((path, geometry))
}

/// The `parameters` key of a job as a selection (the paper's 22 when the key is absent).
pub(super) fn parameter_selection(
    parameters: Option<&Spanned<Vec<Spanned<String>>>>,
    source: &Source,
) -> anyhow::Result<ParameterSelection> {
    Ok(match parameters {
        Some(list) => {
            let indices = select_parameters(list, source)?;
            ParameterSelection::from_names(
                &indices
                    .iter()
                    .map(|&i| PARAMETER_NAMES[i])
                    .collect::<Vec<_>>(),
            )?
        }
        None => ParameterSelection::paper_default(),
    })
}

#[cfg(test)]
mod tests {
    use super::super::testing::{HEAD, Scratch};

    #[test]
    fn parameter_lists_are_checked_by_name() {
        let s = Scratch::new();
        let body = format!("{HEAD}measurements = \"points.csv\"\n");
        let e = s.error(&format!("{body}parameters = []\n"));
        assert!(e.contains(":4: `parameters` is empty"), "{e}");
        let e = s.error(&format!(
            "{body}parameters = [\n  \"h\",\n  \"arm1\",\n  \"h\",\n]\n"
        ));
        assert!(
            e.contains(":7: parameter `h` is listed twice (first on line 5)"),
            "{e}"
        );
        let e = s.error(&format!("{body}parameters = [\"Arm1\"]\n"));
        assert!(
            e.contains(":4: unknown parameter `Arm1`; valid names are xp0, "),
            "{e}"
        );
    }

    #[test]
    fn solver_settings_are_range_checked() {
        let s = Scratch::new();
        let body = format!("{HEAD}measurements = \"points.csv\"\n[solver]\n");
        let e = s.error(&format!("{body}ftol = -1e-9\n"));
        assert!(
            e.contains(":5: solver `ftol` = -0.000000001 must be a finite number >= 0"),
            "{e}"
        );
        let e = s.error(&format!("{body}xtol = nan\n"));
        assert!(e.contains(":5: solver `xtol`"), "{e}");
        let e = s.error(&format!("{body}max_iterations = -3\n"));
        assert!(
            e.contains(":5: solver `max_iterations` = -3 must be at least 1"),
            "{e}"
        );
    }
}
