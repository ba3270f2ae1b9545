//! `kind = "identify"`: the schema of an identification job, its raw serde struct, and its
//! validation into [`IdentifyJob`].
//!
//! ```toml
//! kind = "identify"
//! nominal = "nominal.toml"                 # geometry file
//! measurements = "points.csv"              # or one of the two tables below
//! measurements = { file = "points.csv", delimiter = "comma" | "semicolon" | "tab" | "whitespace",
//!                  comment = "#" | "//", decimal_comma = false, header = true,
//!                  length_unit = "mm" | "m", angle_unit = "deg" | "rad",
//!                  average_repeated_shots = false,
//!                  columns = { q0 = "...", q1, q2, q3, x, y, z, id } }  # names, or 1-based
//!                                                                      # numbers if no header
//! measurements = { tracker_export = "points.txt", joint_log = "joints.csv",
//!                  length_unit, angle_unit, decimal_comma (both files), delimiter and
//!                  comment (joint log), unmatched = "error" | "skip",
//!                  columns = { name = "name", q0, q1, q2, q3 } }       # joint log header
//! pairs = "consecutive" | "all"            # or pairs_file = "pairs.csv", not both
//! plan = "plan/joints.csv"                 # or the plan's folder: rows matched to the plan's
//! plan_tolerance_deg = 0.01                #   rows by joints, the plan's pairs
//! parameters = ["arm0", ...]               # default: the paper's 22
//! mode = "distances" | "positions" | "ikm"
//! start = "inverse" | "nominal"            # mode "distances" only; default "inverse"
//! allow_rank_deficient = false
//! outliers = "exclude" | "report" | "keep" # default "exclude"
//! outlier_threshold = 6.0                  # the statistic above which a shot fails
//! outlier_max_fraction = 0.2               # more failing shots than this: exit 2
//! loss = "squared" | "huber" | "soft_l1" | "cauchy"  # default "squared"
//! loss_scale_mm = 0.05                     # robust losses only: the scale a of rho
//! model = "paper" | "extended" | "auto"    # default "paper"
//! extended_parameters = ["tilt02", "tilt13"]  # added for "extended" and "auto" (this default)
//! folds = 5                                # "auto": cross-validation folds
//! noise_mm = 0.00866                       # optional: tracker noise per coordinate
//! validation = "validation.csv"            # optional held-out measurements (same forms as
//!                                          # `measurements`)
//! output = "folder"                        # default: next to the job, named after it
//! [solver]
//! ftol = 1e-12, xtol = 1e-12, gtol = 0.0, max_iterations = 200
//! ```

use std::path::PathBuf;

use par4_identify as identify;
use par4_model::{Geometry, PARAMETER_NAMES};
use serde::Deserialize;
use toml::Spanned;

use super::loss::{RawLoss, loss_option};
use super::measurements::{Measurements, RawMeasurements};
use super::settings::{
    RawOutliers, RawSolver, RawStart, SolverSettings, default_parameters, outlier_options,
    select_parameters,
};
use super::source::Located;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawIdentifyJob {
    // Read by the probe; listed so that `deny_unknown_fields` accepts it.
    #[serde(rename = "kind")]
    _kind: String,
    nominal: Spanned<String>,
    measurements: Spanned<RawMeasurements>,
    pairs: Option<Spanned<RawPairs>>,
    pairs_file: Option<Spanned<String>>,
    plan: Option<Spanned<String>>,
    plan_tolerance_deg: Option<Spanned<f64>>,
    parameters: Option<Spanned<Vec<Spanned<String>>>>,
    mode: Option<ResidualMode>,
    start: Option<Spanned<RawStart>>,
    #[serde(default)]
    allow_rank_deficient: bool,
    outliers: Option<RawOutliers>,
    outlier_threshold: Option<Spanned<f64>>,
    outlier_max_fraction: Option<Spanned<f64>>,
    loss: Option<Spanned<RawLoss>>,
    loss_scale_mm: Option<Spanned<f64>>,
    #[serde(default)]
    solver: RawSolver,
    output: Option<Spanned<String>>,
    model: Option<Spanned<RawModel>>,
    extended_parameters: Option<Spanned<Vec<Spanned<String>>>>,
    folds: Option<Spanned<i64>>,
    noise_mm: Option<Spanned<f64>>,
    validation: Option<Spanned<RawMeasurements>>,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawModel {
    Paper,
    Extended,
    Auto,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawPairs {
    Consecutive,
    All,
}

/// A validated `kind = "identify"` job. Paths are absolute.
#[derive(Debug, Clone)]
pub struct IdentifyJob {
    /// The nominal geometry file (`nominal`).
    pub nominal_path: PathBuf,
    /// The nominal geometry, loaded and validated: the starting point of the identification.
    #[allow(dead_code, reason = "for run_identify, which is not written yet")]
    pub nominal: Geometry,
    /// Where the measurements are and how they are written (`measurements`).
    pub measurements: Measurements,
    /// Which pairs of measurements give the distances (`pairs` or `pairs_file`).
    pub pairs: Pairs,
    /// The plan the measurements follow (`plan`, `plan_tolerance_deg`): the rows are matched
    /// to its rows and `pairs` pairs them as the plan does.
    pub plan: Option<PlanRows>,
    /// Indices into [`PARAMETER_NAMES`] of the parameters to identify, ascending (`parameters`).
    pub parameters: Vec<usize>,
    /// The defects of the parallelograms in `parameters` (names, vector order).
    pub defects: Vec<&'static str>,
    /// What the residuals are (`mode`).
    pub mode: ResidualMode,
    /// Where the distance solve starts (`start`, mode "distances" only).
    pub start: identify::Start,
    /// Whether to go on with a rank-deficient selection instead of refusing it.
    pub allow_rank_deficient: bool,
    /// The outlier test (`outliers`, `outlier_threshold`, `outlier_max_fraction`).
    pub outliers: identify::OutlierOptions,
    /// The robust loss of every residual block (`loss`, `loss_scale_mm`).
    pub loss: identify::Loss,
    /// Stopping rules of the least-squares solver (`[solver]`).
    pub solver: SolverSettings,
    /// The output folder (`output`, default: next to the job, named after its file stem).
    pub output: PathBuf,
    /// Which model is fitted (`model`, default the paper's).
    pub model: identify::ModelChoice,
    /// The parameters the extended model adds to `parameters` (`extended_parameters`,
    /// default the two tilt pairs without rigid part), in the order given.
    pub extended_parameters: Vec<String>,
    /// Cross-validation folds of `model = "auto"` (`folds`, default 5).
    pub folds: usize,
    /// The tracker's noise per coordinate (`noise_mm`), when known.
    pub noise_mm: Option<f64>,
    /// Held-out measurements (`validation`): distances between them before and after.
    pub validation: Option<Measurements>,
}

/// A plan's `joints.csv` and the tolerance a measured row's joints must match it within.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanRows {
    /// The plan's `joints.csv` (absolute).
    pub file: PathBuf,
    /// The largest difference of a joint between a measured row and its plan row (deg).
    pub tolerance_deg: f64,
}

/// Default of `plan_tolerance_deg`: joint readings of a robot driven to a planned row differ
/// from the commands by its encoder resolution and servo error, far below this; two planned
/// rows this close would be the same pose to a tracker.
pub const DEFAULT_PLAN_TOLERANCE_DEG: f64 = 0.01;

/// The pairs of measurements whose distances are compared.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pairs {
    /// Consecutive rows (`pairs = "consecutive"`, the default), as
    /// `par4_identify::PairSelection::Consecutive` pairs them.
    Consecutive,
    /// Every pair (`pairs = "all"`).
    All,
    /// The pairs listed in a file (`pairs_file`), for `par4_identify::read_pairs`.
    File(PathBuf),
}

/// What the identification fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ResidualMode {
    /// Distances between measured points, independent of the tracker frame (the default).
    #[default]
    Distances,
    /// Measured positions, with the tracker frame registered.
    Positions,
    /// Joint errors of the closed-form IKM at the measured points, with the tracker frame and
    /// each point's plate rotation as unknowns (the inverse formulation).
    Ikm,
}

impl TryFrom<Located<'_, RawIdentifyJob>> for IdentifyJob {
    type Error = anyhow::Error;

    fn try_from(located: Located<'_, RawIdentifyJob>) -> anyhow::Result<Self> {
        let Located { raw, source } = located;
        let nominal_path = source.existing_file(&raw.nominal, "nominal")?;
        let nominal = Geometry::load(&nominal_path)
            .map_err(|e| source.at(raw.nominal.span(), format!("nominal geometry: {e}")))?;
        let measurements = Measurements::try_from(Located {
            raw: raw.measurements,
            source,
        })?;
        let pairs = match (raw.pairs, raw.pairs_file) {
            (Some(_), Some(file)) => {
                return Err(source.at(
                    file.span(),
                    "`pairs` and `pairs_file` are exclusive: give one of them",
                ));
            }
            (_, Some(file)) => Pairs::File(source.existing_file(&file, "pairs_file")?),
            (Some(pairs), None) => match pairs.into_inner() {
                RawPairs::Consecutive => Pairs::Consecutive,
                RawPairs::All => Pairs::All,
            },
            (None, None) => Pairs::Consecutive,
        };
        let plan = match (&raw.plan, &pairs) {
            (None, _) => {
                if let Some(t) = &raw.plan_tolerance_deg {
                    return Err(source.at(t.span(), "`plan_tolerance_deg` needs `plan`"));
                }
                None
            }
            (Some(plan), Pairs::File(_)) => {
                return Err(source.at(
                    plan.span(),
                    "`plan` and `pairs_file` both give the pairs: with `plan`, `pairs` pairs \
                     the plan's rows",
                ));
            }
            (Some(plan), _) => {
                let mut file = source.resolve(plan, "plan")?;
                if file.is_dir() {
                    file = file.join("joints.csv");
                }
                if !file.is_file() {
                    return Err(source.at(
                        plan.span(),
                        format!(
                            "`plan`: {} is not a file (a plan's joints.csv or its folder)",
                            file.display()
                        ),
                    ));
                }
                let tolerance_deg = match &raw.plan_tolerance_deg {
                    None => DEFAULT_PLAN_TOLERANCE_DEG,
                    Some(t) if t.get_ref().is_finite() && *t.get_ref() > 0.0 => *t.get_ref(),
                    Some(t) => {
                        return Err(source.at(
                            t.span(),
                            format!(
                                "`plan_tolerance_deg` = {} must be a finite number > 0",
                                t.get_ref()
                            ),
                        ));
                    }
                };
                Some(PlanRows {
                    file,
                    tolerance_deg,
                })
            }
        };
        let (parameters, defects) = match raw.parameters {
            Some(list) => {
                let (rest, defects) = super::defects::split_defects(list, source)?;
                let parameters = if rest.get_ref().is_empty() && !defects.is_empty() {
                    Vec::new()
                } else {
                    select_parameters(&rest, source)?
                };
                (parameters, defects)
            }
            None => (default_parameters(), Vec::new()),
        };
        let solver = SolverSettings::try_from(Located {
            raw: raw.solver,
            source,
        })?;
        let output = match &raw.output {
            Some(path) => source.resolve(path, "output")?,
            None => source.dir.join(&source.stem),
        };
        let mode = raw.mode.unwrap_or_default();
        let start = match (&raw.start, mode) {
            (None, _) => identify::Start::default(),
            (Some(start), ResidualMode::Distances) => match start.get_ref() {
                RawStart::Inverse => identify::Start::Inverse,
                RawStart::Nominal => identify::Start::Nominal,
            },
            (Some(start), _) => {
                return Err(source.at(
                    start.span(),
                    "`start` applies to mode \"distances\" only".to_owned(),
                ));
            }
        };
        let outliers = outlier_options(
            raw.outliers,
            raw.outlier_threshold.as_ref(),
            raw.outlier_max_fraction.as_ref(),
            source,
        )?;
        let loss = loss_option(raw.loss.as_ref(), raw.loss_scale_mm.as_ref(), source)?;
        let model = match raw.model.as_ref().map(|m| *m.get_ref()) {
            None | Some(RawModel::Paper) => identify::ModelChoice::Paper,
            Some(RawModel::Extended) => identify::ModelChoice::Extended,
            Some(RawModel::Auto) => identify::ModelChoice::Auto,
        };
        let extended_parameters =
            extended_parameters(raw.extended_parameters.as_ref(), &parameters, source)?;
        let folds = match &raw.folds {
            None => 5,
            Some(v) => match usize::try_from(*v.get_ref()) {
                Ok(k) if k >= 2 => k,
                _ => {
                    return Err(source.at(
                        v.span(),
                        format!("`folds` = {} must be at least 2", v.get_ref()),
                    ));
                }
            },
        };
        let noise_mm = match &raw.noise_mm {
            None => None,
            Some(v) if v.get_ref().is_finite() && *v.get_ref() > 0.0 => Some(*v.get_ref()),
            Some(v) => {
                return Err(source.at(
                    v.span(),
                    format!("`noise_mm` = {} must be a finite number > 0", v.get_ref()),
                ));
            }
        };
        let validation = match raw.validation {
            None => None,
            Some(v) => Some(Measurements::try_from(Located { raw: v, source })?),
        };
        Ok(Self {
            nominal_path,
            nominal,
            measurements,
            pairs,
            plan,
            parameters,
            defects,
            mode,
            start,
            allow_rank_deficient: raw.allow_rank_deficient,
            outliers,
            loss,
            solver,
            output,
            model,
            extended_parameters,
            folds,
            noise_mm,
            validation,
        })
    }
}

/// The names `extended_parameters` adds (default `tilt02`, `tilt13`): each must be a name
/// the identification knows that is not already in `parameters`.
fn extended_parameters(
    list: Option<&Spanned<Vec<Spanned<String>>>>,
    parameters: &[usize],
    source: &super::source::Source,
) -> anyhow::Result<Vec<String>> {
    let Some(list) = list else {
        return Ok(identify::TIED_TILT_NAMES.map(str::to_owned).to_vec());
    };
    if list.get_ref().is_empty() {
        return Err(source.at(
            list.span(),
            "`extended_parameters` is empty: name at least one",
        ));
    }
    let mut names: Vec<String> = parameters
        .iter()
        .map(|&i| PARAMETER_NAMES[i].to_owned())
        .collect();
    for name in list.get_ref() {
        names.push(name.get_ref().clone());
        if let Err(e) = identify::ParameterSelection::from_names(&names) {
            return Err(source.at(name.span(), format!("`extended_parameters`: {e}")));
        }
    }
    Ok(list.get_ref().iter().map(|n| n.get_ref().clone()).collect())
}

impl IdentifyJob {
    /// The names of the extended model's parameters: `parameters`, then
    /// `extended_parameters`.
    pub fn extended_parameter_names(&self) -> Vec<String> {
        let mut names: Vec<String> = self
            .parameter_names()
            .iter()
            .map(|n| (*n).to_owned())
            .collect();
        names.extend(self.extended_parameters.iter().cloned());
        names
    }

    /// The names of the selected parameters, in vector order: those of K, then the defects.
    pub fn parameter_names(&self) -> Vec<&'static str> {
        self.parameters
            .iter()
            .map(|&i| PARAMETER_NAMES[i])
            .chain(self.defects.iter().copied())
            .collect()
    }

    /// A one-line description for `par4 check`.
    pub(super) fn summary(&self) -> String {
        let pairs = match &self.pairs {
            Pairs::Consecutive => "consecutive".to_owned(),
            Pairs::All => "all".to_owned(),
            Pairs::File(file) => format!("from {}", file.display()),
        };
        let mode = match self.mode {
            ResidualMode::Distances => "distances",
            ResidualMode::Positions => "positions",
            ResidualMode::Ikm => "ikm",
        };
        let rank = if self.allow_rank_deficient {
            ", rank deficiency allowed"
        } else {
            ""
        };
        let start = match (self.mode, self.start) {
            (ResidualMode::Distances, identify::Start::Inverse) => ", start inverse (two stages)",
            (ResidualMode::Distances, identify::Start::Nominal) => ", start nominal",
            _ => "",
        };
        let outliers = match self.outliers.handling {
            identify::OutlierHandling::Exclude => format!(
                ", outliers excluded above {} (at most {} %)",
                self.outliers.threshold,
                100.0 * self.outliers.max_fraction
            ),
            identify::OutlierHandling::Report => {
                format!(", outliers reported above {}", self.outliers.threshold)
            }
            identify::OutlierHandling::Keep => ", outliers kept untested".to_owned(),
        };
        let outliers = match self.loss.scale() {
            None => outliers,
            Some(scale) => format!("{outliers}, loss {} at {scale} mm", self.loss.name()),
        };
        let s = &self.solver;
        tracing::info!("parameters: {}", self.parameter_names().join(", "));
        let model = match self.model {
            identify::ModelChoice::Paper => String::new(),
            identify::ModelChoice::Extended => {
                format!(
                    ", model extended (+ {})",
                    self.extended_parameters.join(", ")
                )
            }
            identify::ModelChoice::Auto => format!(
                ", model auto (paper or + {}, {} folds)",
                self.extended_parameters.join(", "),
                self.folds
            ),
        };
        let validation = self
            .validation
            .as_ref()
            .map_or(String::new(), |v| format!(", validation {}", v.describe()));
        let pairs = match &self.plan {
            Some(plan) => format!(
                "{pairs} of the plan {} (joints within {} deg)",
                plan.file.display(),
                plan.tolerance_deg
            ),
            None => pairs,
        };
        format!(
            "kind identify, nominal {}, measurements {}, {} parameters{model}{validation}, mode {mode}, \
             pairs {pairs}{start}{rank}{outliers}, solver ftol {:?} xtol {:?} gtol {:?} max_iterations {}, \
             output {}",
            self.nominal_path.display(),
            self.measurements.describe(),
            self.parameter_names().len(),
            s.ftol,
            s.xtol,
            s.gtol,
            s.max_iterations,
            self.output.display()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::{HEAD, Scratch};
    use super::*;

    #[test]
    fn outlier_settings_out_of_range_are_refused_at_their_line() {
        let s = Scratch::new();
        for (line, expected) in [
            (
                "outlier_threshold = 0.0",
                "`outlier_threshold` must be a positive number",
            ),
            (
                "outlier_threshold = -3.0",
                "`outlier_threshold` must be a positive number",
            ),
            (
                "outlier_max_fraction = 1.0",
                "`outlier_max_fraction` must be in [0, 1)",
            ),
            (
                "outlier_max_fraction = -0.1",
                "`outlier_max_fraction` must be in [0, 1)",
            ),
            ("outliers = \"drop\"", "unknown variant `drop`"),
        ] {
            let e = s.error(&format!("{HEAD}measurements = \"points.csv\"\n{line}\n"));
            assert!(e.contains(expected), "{line}: {e}");
        }
    }

    #[test]
    fn defects_in_parameters_reach_the_typed_config_and_are_checked() {
        let s = Scratch::new();
        let base = format!("{HEAD}measurements = \"points.csv\"\n");
        let job = s.identify(&format!(
            "{base}parameters = [\"plate_bar_vertical2\", \"h\", \"rod_difference0\"]\n"
        ));
        assert_eq!(
            job.parameter_names(),
            ["h", "rod_difference0", "plate_bar_vertical2"]
        );
        let job = s.identify(&format!("{base}parameters = [\"arm0\", \"defects\"]\n"));
        assert_eq!(job.parameter_names().len(), 25);
        assert_eq!(job.parameter_names()[1], "rod_difference0");
        let job = s.identify(&format!("{base}parameters = [\"defects\"]\n"));
        assert_eq!(job.parameter_names().len(), 24);
        let e = s.error(&format!(
            "{base}parameters = [\"arm0\", \"defects\", \"rod_difference3\"]\n"
        ));
        assert!(
            e.contains(
                "`rod_difference3` selects `rod_difference3`, which is already in `parameters`"
            ),
            "{e}"
        );
        let e = s.error(&format!(
            "{base}parameters = [\"arm0\", \"rod_diference3\"]\n"
        ));
        assert!(e.contains("unknown parameter `rod_diference3`"), "{e}");
    }

    #[test]
    fn the_loss_keys_reach_the_typed_config_and_are_checked() {
        let s = Scratch::new();
        let base = format!("{HEAD}measurements = \"points.csv\"\n");
        assert_eq!(s.identify(&base).loss, identify::Loss::Squared);
        for (lines, expected) in [
            (
                "loss = \"huber\"",
                identify::Loss::Huber {
                    scale: identify::DEFAULT_LOSS_SCALE_MM,
                },
            ),
            (
                "loss = \"soft_l1\"\nloss_scale_mm = 0.02",
                identify::Loss::SoftL1 { scale: 0.02 },
            ),
            (
                "loss = \"cauchy\"\nloss_scale_mm = 0.1",
                identify::Loss::Cauchy { scale: 0.1 },
            ),
            ("loss = \"squared\"", identify::Loss::Squared),
        ] {
            assert_eq!(
                s.identify(&format!("{base}{lines}\n")).loss,
                expected,
                "{lines}"
            );
        }
        for (lines, expected) in [
            ("loss = \"tukey\"", "unknown variant `tukey`"),
            (
                "loss_scale_mm = 0.05",
                "`loss_scale_mm` needs a robust `loss`",
            ),
            (
                "loss = \"huber\"\nloss_scale_mm = 0.0",
                "`loss_scale_mm` must be a finite number > 0",
            ),
            (
                "loss = \"cauchy\"\nloss_scale_mm = -1.0",
                "`loss_scale_mm` must be a finite number > 0",
            ),
        ] {
            let e = s.error(&format!("{base}{lines}\n"));
            assert!(e.contains(expected), "{lines}: {e}");
        }
    }

    #[test]
    fn defaults_follow_the_paper_and_paths_are_absolute() {
        let s = Scratch::new();
        let job = s.identify(&format!("{HEAD}measurements = \"points.csv\"\n"));
        let dir = s.dir.path();
        assert!(job.nominal_path.is_absolute());
        assert_eq!(
            job.nominal_path,
            std::path::absolute(dir.join("nominal.toml")).unwrap()
        );
        assert_eq!(job.nominal, Geometry::par4_nominal());
        assert_eq!(job.output, std::path::absolute(dir.join("calib")).unwrap());
        assert_eq!(job.pairs, Pairs::Consecutive);
        assert_eq!(job.mode, ResidualMode::Distances);
        assert!(!job.allow_rank_deficient);
        assert_eq!(job.outliers, identify::OutlierOptions::default());
        assert_eq!(job.outliers.handling, identify::OutlierHandling::Exclude);
        assert_eq!(job.solver, SolverSettings::default());
        assert_eq!(job.parameters.len(), 22);
        let names = job.parameter_names();
        for fixed in ["xp0", "yp0", "zp0", "alpha0", "alpha1", "alpha2", "alpha3"] {
            assert!(!names.contains(&fixed), "{fixed} is selected by default");
        }
        assert!(names.contains(&"q_offset0") && names.contains(&"h"));
        let Measurements::Csv { file, format } = job.measurements else {
            panic!("a path gives a csv table");
        };
        assert_eq!(file, std::path::absolute(dir.join("points.csv")).unwrap());
        assert!(format.header);
        assert_eq!(format.columns, identify::ColumnMap::default());
        assert_eq!(format, identify::CsvFormat::default());
    }

    #[test]
    fn every_key_reaches_the_typed_config() {
        let s = Scratch::new();
        let job = s.identify(&format!(
            "{HEAD}\
             parameters = [\"h\", \"arm0\"]\n\
             mode = \"positions\"\n\
             pairs = \"all\"\n\
             allow_rank_deficient = true\n\
             outliers = \"report\"\n\
             outlier_threshold = 7.5\n\
             outlier_max_fraction = 0.1\n\
             output = \"out/run1\"\n\
             [measurements]\n\
             file = \"points.csv\"\n\
             delimiter = \"tab\"\n\
             comment = \"//\"\n\
             decimal_comma = true\n\
             header = false\n\
             length_unit = \"m\"\n\
             angle_unit = \"rad\"\n\
             average_repeated_shots = true\n\
             columns = {{ x = 8, y = 9, z = 10, id = 1, q0 = 2, q1 = 3, q2 = 4, q3 = 5 }}\n\
             [solver]\n\
             ftol = 1e-8\n\
             xtol = 1e-9\n\
             gtol = 1e-10\n\
             max_iterations = 7\n"
        ));
        // Sorted into vector order.
        assert_eq!(job.parameter_names(), ["arm0", "h"]);
        assert_eq!(job.mode, ResidualMode::Positions);
        assert_eq!(job.pairs, Pairs::All);
        assert!(job.allow_rank_deficient);
        assert_eq!(
            job.outliers,
            identify::OutlierOptions {
                handling: identify::OutlierHandling::Report,
                threshold: 7.5,
                max_fraction: 0.1,
            }
        );
        assert_eq!(
            job.output,
            std::path::absolute(s.dir.path().join("out/run1")).unwrap()
        );
        assert_eq!(
            job.solver,
            SolverSettings {
                ftol: 1e-8,
                xtol: 1e-9,
                gtol: 1e-10,
                max_iterations: 7
            }
        );
        let Measurements::Csv { format, .. } = job.measurements else {
            panic!("a `file` table gives a csv table");
        };
        assert_eq!(format.delimiter, identify::Delimiter::Tab);
        assert_eq!(format.comment.as_deref(), Some("//"));
        assert!(format.decimal_comma && !format.header && format.average_repeated_shots);
        assert_eq!(format.length_unit, identify::LengthUnit::Metre);
        assert_eq!(format.angle_unit, identify::AngleUnit::Radian);
        // Numbered from 1 in the job, from 0 in par4_identify.
        assert_eq!(
            format.columns,
            identify::ColumnMap::positions([1, 2, 3, 4], 7, 8, 9, Some(0))
        );
    }

    #[test]
    fn the_model_keys_reach_the_typed_config_and_are_checked() {
        let s = Scratch::new();
        let job = s.identify(&format!("{HEAD}measurements = \"points.csv\"\n"));
        assert_eq!(job.model, identify::ModelChoice::Paper);
        assert_eq!(job.extended_parameters, ["tilt02", "tilt13"]);
        assert_eq!((job.folds, job.noise_mm), (5, None));
        assert!(job.validation.is_none());
        let job = s.identify(&format!(
            "{HEAD}measurements = \"points.csv\"\nmodel = \"auto\"\nfolds = 4\nnoise_mm = 0.01\n\
             extended_parameters = [\"tilt0\", \"tilt1\", \"tilt2\", \"tilt3\", \"alpha1\"]\n\
             validation = \"points.csv\"\n"
        ));
        assert_eq!(job.model, identify::ModelChoice::Auto);
        assert_eq!((job.folds, job.noise_mm), (4, Some(0.01)));
        assert_eq!(job.extended_parameter_names().len(), 27);
        assert!(job.validation.is_some());
        for (text, expected) in [
            ("model = \"tilted\"", "unknown variant"),
            ("folds = 1", "`folds` = 1 must be at least 2"),
            (
                "noise_mm = -1.0",
                "`noise_mm` = -1 must be a finite number > 0",
            ),
            (
                "extended_parameters = [\"tilt9\"]",
                "unknown parameter `tilt9`",
            ),
            ("extended_parameters = [\"arm0\"]", "`arm0`"),
            ("extended_parameters = [\"tilt02\", \"tilt2\"]", "`tilt2`"),
            ("validation = \"missing.csv\"", "missing.csv"),
        ] {
            let message = s.error(&format!("{HEAD}measurements = \"points.csv\"\n{text}\n"));
            assert!(message.contains(expected), "{text}: {message}");
        }
    }
}
