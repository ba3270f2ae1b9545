//! Job files: TOML descriptions of an identification, simulation or validation run.
//!
//! A job is read in two stages, as ripgrep turns low-level arguments into high-level ones:
//! first into raw serde structs that mirror the file and refuse unknown keys
//! (`deny_unknown_fields`), then, with [`TryFrom`], into typed configs holding absolute paths,
//! enums and checked numbers. Every message names the job file and, where a key is involved,
//! its line, because the user's next step is to open the file at that line.
//!
//! Paths inside a job are relative to the job file's folder, never to the working directory,
//! so that a job and its data can be moved or shared together.

use std::fmt::{self, Display, Write as _};
use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, anyhow, bail};
use par4_identify as identify;
use par4_model::{Geometry, PARAMETER_COUNT, PARAMETER_NAMES, parameter_index};
use serde::Deserialize;
use serde::de::{self, Deserializer, MapAccess, Visitor};
use toml::Spanned;

mod sim;

pub use sim::{Study, StudyJob};

/// The kinds of job, named by the top-level `kind` key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobKind {
    /// Identify the geometry from measurements.
    Identify,
    /// Simulate measurement campaigns.
    Simulate,
    /// Validate an identified geometry on held-out measurements.
    Validate,
}

impl JobKind {
    /// Every kind, in the order listed in messages.
    pub const ALL: [Self; 3] = [Self::Identify, Self::Simulate, Self::Validate];

    /// The value of `kind` in a job file.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Identify => "identify",
            Self::Simulate => "simulate",
            Self::Validate => "validate",
        }
    }

    fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    fn list() -> String {
        backticked(Self::ALL.iter().map(|k| k.name()))
    }
}

impl Display for JobKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A parsed and validated job file.
#[derive(Debug, Clone)]
pub struct Job {
    /// The job file as the user named it, for messages.
    pub label: String,
    /// The job file's absolute path.
    pub file: PathBuf,
    /// The job file's text, kept so that it can be copied next to the results.
    pub text: String,
    /// The typed configuration of its kind.
    pub config: JobConfig,
}

/// The typed configuration of a job, one variant per kind this build can read.
///
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant, reason = "one job is read per process")]
pub enum JobConfig {
    /// `kind = "identify"`.
    Identify(IdentifyJob),
    /// `kind = "simulate"` or `kind = "validate"`.
    Study(StudyJob),
}

impl Job {
    /// Reads, parses and validates a job file, including that every file it refers to exists.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let label = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read job file {label}"))?;
        let file = std::path::absolute(path)
            .with_context(|| format!("cannot resolve the path of {label}"))?;
        let dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let source = Source {
            label: label.clone(),
            dir,
            stem: file
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "job".to_owned()),
            text,
        };

        // Only `kind` is read here; the full schema of that kind then refuses unknown keys.
        #[derive(Deserialize)]
        struct Probe {
            kind: Option<Spanned<String>>,
        }
        let probe: Probe = source.parse()?;
        let Some(kind) = probe.kind else {
            bail!(
                "{label}: missing key `kind`; expected one of {}",
                JobKind::list()
            );
        };
        let Some(job_kind) = JobKind::from_name(kind.get_ref()) else {
            return Err(source.at(
                kind.span(),
                format!(
                    "unknown kind `{}`, expected one of {}",
                    kind.get_ref(),
                    JobKind::list()
                ),
            ));
        };
        let config = match job_kind {
            JobKind::Identify => {
                let raw: RawIdentifyJob = source.parse()?;
                JobConfig::Identify(IdentifyJob::try_from(Located {
                    raw,
                    source: &source,
                })?)
            }
            JobKind::Simulate | JobKind::Validate => {
                let raw: sim::RawStudyJob = source.parse()?;
                JobConfig::Study(StudyJob::from_raw(
                    Located {
                        raw,
                        source: &source,
                    },
                    job_kind == JobKind::Validate,
                )?)
            }
        };
        Ok(Self {
            label,
            file,
            text: source.text,
            config,
        })
    }

    /// The kind of job.
    pub fn kind(&self) -> JobKind {
        match &self.config {
            JobConfig::Identify(_) => JobKind::Identify,
            JobConfig::Study(study) => match study.study {
                Study::Simulate(_) => JobKind::Simulate,
                Study::Validate(_) => JobKind::Validate,
            },
        }
    }

    /// The output folder the job asks for (before any `--output` override).
    pub fn output(&self) -> &Path {
        match &self.config {
            JobConfig::Identify(job) => &job.output,
            JobConfig::Study(job) => &job.output,
        }
    }

    /// A one-line description of what the job will do, for `par4 check`.
    pub fn summary(&self) -> String {
        match &self.config {
            JobConfig::Identify(job) => job.summary(),
            JobConfig::Study(job) => job.summary(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Where a job comes from, and how its errors are located.

/// The job file being read: its name for messages, its folder for relative paths, its text
/// for turning byte spans into line numbers.
#[derive(Debug)]
struct Source {
    label: String,
    dir: PathBuf,
    stem: String,
    text: String,
}

/// A raw config with the job file it came from: the input of the `TryFrom` validations.
struct Located<'a, T> {
    raw: T,
    source: &'a Source,
}

impl Source {
    fn parse<T: serde::de::DeserializeOwned>(&self) -> anyhow::Result<T> {
        toml::from_str(&self.text).map_err(|e| self.toml_error(&e))
    }

    /// The 1-based line of a byte offset.
    fn line(&self, offset: usize) -> usize {
        let end = offset.min(self.text.len());
        self.text.as_bytes()[..end]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1
    }

    /// An error at the line where `span` starts.
    fn at(&self, span: Range<usize>, message: impl Display) -> anyhow::Error {
        anyhow!("{}:{}: {message}", self.label, self.line(span.start))
    }

    /// A toml or serde error, in par4's words, at its line.
    fn toml_error(&self, error: &toml::de::Error) -> anyhow::Error {
        // serde speaks of fields; a job file has keys.
        let message = error
            .message()
            .trim_end()
            .replace("unknown field", "unknown key")
            .replace("missing field", "missing key");
        match error.span() {
            // A missing key is reported with the span of the whole table that lacks it, which
            // at the top level is the whole file: line 1 would only mislead.
            Some(span) if !(message.starts_with("missing key") && span.start == 0) => {
                self.at(span, message)
            }
            _ => anyhow!("{}: {message}", self.label),
        }
    }

    /// A path from the job, resolved against the job's folder.
    fn resolve(&self, value: &Spanned<String>, key: &str) -> anyhow::Result<PathBuf> {
        if value.get_ref().trim().is_empty() {
            return Err(self.at(value.span(), format!("`{key}` is an empty path")));
        }
        let joined = self.dir.join(value.get_ref());
        std::path::absolute(&joined)
            .map_err(|e| self.at(value.span(), format!("`{key}`: {}: {e}", joined.display())))
    }

    /// A path from the job that must name an existing file.
    fn existing_file(&self, value: &Spanned<String>, key: &str) -> anyhow::Result<PathBuf> {
        let path = self.resolve(value, key)?;
        match std::fs::metadata(&path) {
            Ok(meta) if meta.is_file() => Ok(path),
            Ok(_) => Err(self.at(
                value.span(),
                format!("`{key}`: {} is not a file", path.display()),
            )),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(self.at(
                value.span(),
                format!("`{key}`: {} does not exist", path.display()),
            )),
            Err(e) => Err(self.at(value.span(), format!("`{key}`: {}: {e}", path.display()))),
        }
    }
}

fn backticked<'a>(items: impl IntoIterator<Item = &'a str>) -> String {
    let mut out = String::new();
    for (i, item) in items.into_iter().enumerate() {
        let sep = if i == 0 { "" } else { ", " };
        let _ = write!(out, "{sep}`{item}`");
    }
    out
}

// ---------------------------------------------------------------------------------------------
// kind = "identify": raw structs.
//
// kind = "identify"
// nominal = "nominal.toml"                 # geometry file
// measurements = "points.csv"              # or one of the two tables below
// measurements = { file = "points.csv", delimiter = "comma" | "semicolon" | "tab" | "whitespace",
//                  comment = "#" | "//", decimal_comma = false, header = true,
//                  length_unit = "mm" | "m", angle_unit = "deg" | "rad",
//                  average_repeated_shots = false,
//                  columns = { q0 = "...", q1, q2, q3, x, y, z, id } }  # names, or 1-based
//                                                                      # numbers if no header
// measurements = { tracker_export = "points.txt", joint_log = "joints.csv",
//                  length_unit, angle_unit, decimal_comma (both files), delimiter and
//                  comment (joint log), unmatched = "error" | "skip",
//                  columns = { name = "name", q0, q1, q2, q3 } }       # joint log header
// pairs = "consecutive" | "all"            # or pairs_file = "pairs.csv", not both
// parameters = ["arm0", ...]               # default: the paper's 22
// mode = "distances" | "positions" | "ikm"
// start = "inverse" | "nominal"            # mode "distances" only; default "inverse"
// allow_rank_deficient = false
// output = "folder"                        # default: next to the job, named after it
// [solver]
// ftol = 1e-12, xtol = 1e-12, gtol = 0.0, max_iterations = 200

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawIdentifyJob {
    // Read by the probe; listed so that `deny_unknown_fields` accepts it.
    #[serde(rename = "kind")]
    _kind: String,
    nominal: Spanned<String>,
    measurements: Spanned<RawMeasurements>,
    pairs: Option<Spanned<RawPairs>>,
    pairs_file: Option<Spanned<String>>,
    parameters: Option<Spanned<Vec<Spanned<String>>>>,
    mode: Option<ResidualMode>,
    start: Option<Spanned<RawStart>>,
    #[serde(default)]
    allow_rank_deficient: bool,
    #[serde(default)]
    solver: RawSolver,
    output: Option<Spanned<String>>,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
pub(super) enum RawStart {
    Inverse,
    Nominal,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawPairs {
    Consecutive,
    All,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawSolver {
    ftol: Option<Spanned<f64>>,
    xtol: Option<Spanned<f64>>,
    gtol: Option<Spanned<f64>>,
    max_iterations: Option<Spanned<i64>>,
}

/// `measurements = "points.csv"` or `measurements = { ... }`.
enum RawMeasurements {
    Path(String),
    Table(Box<RawMeasurementTable>),
}

impl<'de> Deserialize<'de> for RawMeasurements {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        // Hand-written rather than `#[serde(untagged)]`, whose only message is "data did not
        // match any variant": the table keeps its unknown-key and wrong-type messages.
        struct RawMeasurementsVisitor;
        impl<'de> Visitor<'de> for RawMeasurementsVisitor {
            type Value = RawMeasurements;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a file name or a table such as { file = \"points.csv\" }")
            }

            fn visit_str<E: de::Error>(self, v: &str) -> Result<Self::Value, E> {
                Ok(RawMeasurements::Path(v.to_owned()))
            }

            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
                RawMeasurementTable::deserialize(de::value::MapAccessDeserializer::new(map))
                    .map(|t| RawMeasurements::Table(Box::new(t)))
            }
        }
        deserializer.deserialize_any(RawMeasurementsVisitor)
    }
}

/// The keys of both table forms (`file = ...` and `tracker_export = ...`): which apply to which
/// is checked after parsing, with a message that says so.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMeasurementTable {
    file: Option<Spanned<String>>,
    tracker_export: Option<Spanned<String>>,
    joint_log: Option<Spanned<String>>,
    delimiter: Option<Spanned<Delimiter>>,
    comment: Option<Spanned<Comment>>,
    decimal_comma: Option<Spanned<bool>>,
    header: Option<Spanned<bool>>,
    length_unit: Option<Spanned<LengthUnit>>,
    angle_unit: Option<Spanned<AngleUnit>>,
    average_repeated_shots: Option<Spanned<bool>>,
    unmatched: Option<Spanned<Unmatched>>,
    columns: Option<Spanned<RawColumns>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawColumns {
    q0: Option<Spanned<RawColumn>>,
    q1: Option<Spanned<RawColumn>>,
    q2: Option<Spanned<RawColumn>>,
    q3: Option<Spanned<RawColumn>>,
    x: Option<Spanned<RawColumn>>,
    y: Option<Spanned<RawColumn>>,
    z: Option<Spanned<RawColumn>>,
    id: Option<Spanned<RawColumn>>,
    name: Option<Spanned<RawColumn>>,
}

/// A column given by header name (a string) or by 1-based number (an integer).
enum RawColumn {
    Name(String),
    Number(i64),
}

impl<'de> Deserialize<'de> for RawColumn {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct RawColumnVisitor;
        impl Visitor<'_> for RawColumnVisitor {
            type Value = RawColumn;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a header name (string) or a 1-based column number (integer)")
            }

            fn visit_str<E: de::Error>(self, v: &str) -> Result<Self::Value, E> {
                Ok(RawColumn::Name(v.to_owned()))
            }

            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Self::Value, E> {
                Ok(RawColumn::Number(v))
            }
        }
        deserializer.deserialize_any(RawColumnVisitor)
    }
}

// ---------------------------------------------------------------------------------------------
// kind = "identify": typed config.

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
    /// Indices into [`PARAMETER_NAMES`] of the parameters to identify, ascending (`parameters`).
    pub parameters: Vec<usize>,
    /// What the residuals are (`mode`).
    pub mode: ResidualMode,
    /// Where the distance solve starts (`start`, mode "distances" only).
    pub start: identify::Start,
    /// Whether to go on with a rank-deficient selection instead of refusing it.
    pub allow_rank_deficient: bool,
    /// Stopping rules of the least-squares solver (`[solver]`).
    pub solver: SolverSettings,
    /// The output folder (`output`, default: next to the job, named after its file stem).
    pub output: PathBuf,
}

/// The parameters identified when a job does not list them: the paper's 22, all but the
/// position of motor 0 and the four motor orientations, which fix the base frame and cannot
/// be seen in distances.
pub fn default_parameters() -> Vec<usize> {
    const FIXED: [&str; 7] = ["xp0", "yp0", "zp0", "alpha0", "alpha1", "alpha2", "alpha3"];
    (0..PARAMETER_COUNT)
        .filter(|&i| !FIXED.contains(&PARAMETER_NAMES[i]))
        .collect()
}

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

/// Where the measurements are and how they are written, in the types of the readers of
/// `par4_identify` (`read_measurements`, `read_tracker_export`, `read_joint_log`,
/// `join_by_name_with`), so that running the job is a matter of calling them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Measurements {
    /// One table with joints and points per row (`measurements = "points.csv"` or
    /// `{ file = ... }`).
    Csv {
        /// The table.
        file: PathBuf,
        /// How it is written. Without a header, the column positions are 0-based there,
        /// while the job file numbers columns from 1.
        format: identify::CsvFormat,
    },
    /// A tracker point export joined by target name to a joint log
    /// (`{ tracker_export = ..., joint_log = ... }`).
    TrackerExport {
        /// The SpatialAnalyzer-style export: `Collection Group Target X Y Z` rows.
        tracker_export: PathBuf,
        /// How the export is written.
        export: identify::TrackerExportFormat,
        /// The joint log: one row per target.
        joint_log: PathBuf,
        /// How the joint log is written.
        log: identify::JointLogFormat,
        /// What to do with a target found in only one of the two files.
        unmatched: identify::Unmatched,
    },
}

impl Measurements {
    /// The measurement file, for headers and messages.
    pub fn file_label(&self) -> String {
        match self {
            Self::Csv { file, .. } => file.display().to_string(),
            Self::TrackerExport {
                tracker_export,
                joint_log,
                ..
            } => {
                format!(
                    "{} joined to {}",
                    tracker_export.display(),
                    joint_log.display()
                )
            }
        }
    }

    fn describe(&self) -> String {
        let comments = |c: &Option<String>| match c {
            Some(prefix) => format!("comments {prefix}"),
            None => "no comments".to_owned(),
        };
        match self {
            Self::Csv { file, format } => format!(
                "{} (table: {:?} delimiter, {}, {}{}{:?}, {:?}{})",
                file.display(),
                format.delimiter,
                comments(&format.comment),
                if format.header {
                    "header, "
                } else {
                    "no header, "
                },
                if format.decimal_comma {
                    "decimal comma, "
                } else {
                    ""
                },
                format.length_unit,
                format.angle_unit,
                if format.average_repeated_shots {
                    ", repeated shots averaged"
                } else {
                    ""
                },
            ),
            Self::TrackerExport {
                tracker_export,
                joint_log,
                log,
                unmatched,
                ..
            } => format!(
                "{} joined to {} (tracker export, joint log {:?} delimiter, {}, unmatched targets: {:?})",
                tracker_export.display(),
                joint_log.display(),
                log.delimiter,
                comments(&log.comment),
                unmatched,
            ),
        }
    }
}

// The values the job file spells out, each converted into its par4_identify counterpart.

/// What separates the cells of a row (`delimiter`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Delimiter {
    /// `,` (the default).
    #[default]
    Comma,
    /// `;`
    Semicolon,
    /// A tab.
    Tab,
    /// Any run of blanks.
    Whitespace,
}

/// Prefix of whole-line comments (`comment`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
enum Comment {
    /// `#` (the default).
    #[default]
    #[serde(rename = "#")]
    Hash,
    /// `//`, as in SpatialAnalyzer exports.
    #[serde(rename = "//")]
    Slashes,
}

impl From<Delimiter> for identify::Delimiter {
    fn from(d: Delimiter) -> Self {
        match d {
            Delimiter::Comma => Self::Comma,
            Delimiter::Semicolon => Self::Semicolon,
            Delimiter::Tab => Self::Tab,
            Delimiter::Whitespace => Self::Whitespace,
        }
    }
}

impl From<LengthUnit> for identify::LengthUnit {
    fn from(u: LengthUnit) -> Self {
        match u {
            LengthUnit::Millimetre => Self::Millimetre,
            LengthUnit::Metre => Self::Metre,
        }
    }
}

impl From<AngleUnit> for identify::AngleUnit {
    fn from(u: AngleUnit) -> Self {
        match u {
            AngleUnit::Degree => Self::Degree,
            AngleUnit::Radian => Self::Radian,
        }
    }
}

impl From<Unmatched> for identify::Unmatched {
    fn from(u: Unmatched) -> Self {
        match u {
            Unmatched::Error => Self::Error,
            Unmatched::Skip => Self::Skip,
        }
    }
}

impl Comment {
    /// The prefix.
    const fn prefix(self) -> &'static str {
        match self {
            Self::Hash => "#",
            Self::Slashes => "//",
        }
    }
}

/// Unit of the lengths in a file (`length_unit`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
enum LengthUnit {
    /// `"mm"` (the default).
    #[default]
    #[serde(rename = "mm")]
    Millimetre,
    /// `"m"`.
    #[serde(rename = "m")]
    Metre,
}

/// Unit of the joint readings in a file (`angle_unit`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
enum AngleUnit {
    /// `"deg"` (the default).
    #[default]
    #[serde(rename = "deg")]
    Degree,
    /// `"rad"`.
    #[serde(rename = "rad")]
    Radian,
}

/// What to do with a target found in only one of the tracker export and the joint log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Unmatched {
    /// Refuse the data (the default).
    #[default]
    Error,
    /// Leave the target out and report it.
    Skip,
}

/// A column of a table: by header name, or by 1-based number in a table without header.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Column {
    /// The header cell naming the column.
    Name(String),
    /// The 1-based position of the column.
    Number(usize),
}

impl Display for Column {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Name(name) => write!(f, "{name:?}"),
            Self::Number(n) => write!(f, "column {n}"),
        }
    }
}

impl Column {
    /// The same column for `par4_identify::ColumnMap`: a name, or a 0-based position.
    fn into_identify(self) -> String {
        match self {
            Self::Name(name) => name,
            Self::Number(n) => (n - 1).to_string(),
        }
    }

    /// Whether two entries pick the same column (names match ignoring ASCII case, as the
    /// readers of par4_identify do).
    fn same_as(&self, other: &Self) -> bool {
        match (self, other) {
            (Self::Name(a), Self::Name(b)) => a.eq_ignore_ascii_case(b),
            (Self::Number(a), Self::Number(b)) => a == b,
            _ => false,
        }
    }
}

/// Which columns of a measurement table hold what, as the job file gives them.
#[derive(Debug, Clone, PartialEq, Eq)]
struct CsvColumns {
    q: [Column; 4],
    x: Column,
    y: Column,
    z: Column,
    /// By default the column named `id` when the table has a header (the rows have no id if
    /// it lacks one), none without a header.
    id: Option<Column>,
}

impl CsvColumns {
    fn into_identify(self) -> identify::ColumnMap {
        let [q0, q1, q2, q3] = self.q;
        identify::ColumnMap {
            q: [q0, q1, q2, q3].map(Column::into_identify),
            x: self.x.into_identify(),
            y: self.y.into_identify(),
            z: self.z.into_identify(),
            id: self.id.map(Column::into_identify),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// kind = "identify": validation.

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
        let parameters = match raw.parameters {
            Some(list) => select_parameters(&list, source)?,
            None => default_parameters(),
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
        Ok(Self {
            nominal_path,
            nominal,
            measurements,
            pairs,
            parameters,
            mode,
            start,
            allow_rank_deficient: raw.allow_rank_deficient,
            solver,
            output,
        })
    }
}

fn select_parameters(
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

impl TryFrom<Located<'_, Spanned<RawMeasurements>>> for Measurements {
    type Error = anyhow::Error;

    fn try_from(located: Located<'_, Spanned<RawMeasurements>>) -> anyhow::Result<Self> {
        let Located { raw, source } = located;
        let span = raw.span();
        match raw.into_inner() {
            RawMeasurements::Path(path) => Ok(Self::Csv {
                file: source.existing_file(&Spanned::new(span, path), "measurements")?,
                format: identify::CsvFormat {
                    delimiter: Delimiter::default().into(),
                    comment: Some(Comment::default().prefix().to_owned()),
                    decimal_comma: false,
                    header: true,
                    columns: default_columns(true).into_identify(),
                    length_unit: LengthUnit::default().into(),
                    angle_unit: AngleUnit::default().into(),
                    average_repeated_shots: false,
                },
            }),
            RawMeasurements::Table(mut table) => {
                match (table.file.take(), table.tracker_export.take()) {
                    (Some(file), None) => csv_measurements(&file, &table, source),
                    (None, Some(export)) => tracker_measurements(&export, &table, source),
                    (Some(_), Some(export)) => Err(source.at(
                        export.span(),
                        "`file` and `tracker_export` are exclusive in `measurements`",
                    )),
                    (None, None) => Err(source.at(
                        span,
                        "`measurements` table needs `file` (one table of joints and points) or \
                     `tracker_export` and `joint_log` (a tracker export joined to a joint log)",
                    )),
                }
            }
        }
    }
}

fn default_columns(header: bool) -> CsvColumns {
    if header {
        let name = |s: &str| Column::Name(s.to_owned());
        CsvColumns {
            q: ["q0", "q1", "q2", "q3"].map(name),
            x: name("x"),
            y: name("y"),
            z: name("z"),
            id: Some(name("id")),
        }
    } else {
        CsvColumns {
            q: [1, 2, 3, 4].map(Column::Number),
            x: Column::Number(5),
            y: Column::Number(6),
            z: Column::Number(7),
            id: None,
        }
    }
}

/// Refuses a key of the `measurements` table that does not apply to its form.
fn not_for<T>(
    value: &Option<Spanned<T>>,
    key: &str,
    form: &str,
    source: &Source,
) -> anyhow::Result<()> {
    match value {
        Some(v) => Err(source.at(
            v.span(),
            format!("`{key}` does not apply to {form} measurements"),
        )),
        None => Ok(()),
    }
}

fn value_or<T: Copy>(value: &Option<Spanned<T>>, default: T) -> T {
    value.as_ref().map_or(default, |v| *v.get_ref())
}

fn check_decimal_comma(
    decimal_comma: &Option<Spanned<bool>>,
    delimiter: Delimiter,
    source: &Source,
) -> anyhow::Result<()> {
    match decimal_comma {
        Some(d) if *d.get_ref() && delimiter == Delimiter::Comma => Err(source.at(
            d.span(),
            "`decimal_comma` needs a delimiter other than comma (`1,5,2` is ambiguous); \
             set `delimiter` to \"semicolon\", \"tab\" or \"whitespace\"",
        )),
        _ => Ok(()),
    }
}

fn csv_measurements(
    file: &Spanned<String>,
    table: &RawMeasurementTable,
    source: &Source,
) -> anyhow::Result<Measurements> {
    const FORM: &str = "`file = ...`";
    not_for(&table.joint_log, "joint_log", FORM, source)?;
    not_for(&table.unmatched, "unmatched", FORM, source)?;
    let file = source.existing_file(file, "measurements.file")?;
    let delimiter = value_or(&table.delimiter, Delimiter::default());
    check_decimal_comma(&table.decimal_comma, delimiter, source)?;
    let header = value_or(&table.header, true);
    let mut columns = default_columns(header);
    if let Some(spanned) = &table.columns {
        let raw = spanned.get_ref();
        not_for(&raw.name, "columns.name", FORM, source)?;
        let slots: [(&str, &Option<Spanned<RawColumn>>); 7] = [
            ("q0", &raw.q0),
            ("q1", &raw.q1),
            ("q2", &raw.q2),
            ("q3", &raw.q3),
            ("x", &raw.x),
            ("y", &raw.y),
            ("z", &raw.z),
        ];
        let mut given = [None, None, None, None, None, None, None];
        for ((key, value), out) in slots.into_iter().zip(given.iter_mut()) {
            if let Some(v) = value {
                *out = Some(column(v, key, header, source)?);
            }
        }
        let [q0, q1, q2, q3, x, y, z] = given;
        let pick =
            |given: Option<Column>, default: &Column| given.unwrap_or_else(|| default.clone());
        columns = CsvColumns {
            q: [
                pick(q0, &columns.q[0]),
                pick(q1, &columns.q[1]),
                pick(q2, &columns.q[2]),
                pick(q3, &columns.q[3]),
            ],
            x: pick(x, &columns.x),
            y: pick(y, &columns.y),
            z: pick(z, &columns.z),
            id: match &raw.id {
                Some(v) => Some(column(v, "id", header, source)?),
                None => columns.id.clone(),
            },
        };
        check_distinct_columns(&columns, spanned.span(), source)?;
    }
    Ok(Measurements::Csv {
        file,
        format: identify::CsvFormat {
            delimiter: delimiter.into(),
            comment: Some(
                value_or(&table.comment, Comment::default())
                    .prefix()
                    .to_owned(),
            ),
            decimal_comma: value_or(&table.decimal_comma, false),
            header,
            columns: columns.into_identify(),
            length_unit: value_or(&table.length_unit, LengthUnit::default()).into(),
            angle_unit: value_or(&table.angle_unit, AngleUnit::default()).into(),
            average_repeated_shots: value_or(&table.average_repeated_shots, false),
        },
    })
}

fn column(
    value: &Spanned<RawColumn>,
    key: &str,
    header: bool,
    source: &Source,
) -> anyhow::Result<Column> {
    if header {
        header_column(value, key, source).map(Column::Name)
    } else {
        numbered_column(value, key, source).map(Column::Number)
    }
}

/// A column of a table with a header: its header name.
fn header_column(value: &Spanned<RawColumn>, key: &str, source: &Source) -> anyhow::Result<String> {
    match value.get_ref() {
        RawColumn::Name(name) if !name.trim().is_empty() => Ok(name.trim().to_owned()),
        RawColumn::Name(_) => {
            Err(source.at(value.span(), format!("column `{key}` is an empty name")))
        }
        RawColumn::Number(n) => Err(source.at(
            value.span(),
            format!(
                "column `{key}` = {n} is a number, but the table has a header: give the \
                 header name of the column"
            ),
        )),
    }
}

/// A column of a table without header: its 1-based number.
fn numbered_column(
    value: &Spanned<RawColumn>,
    key: &str,
    source: &Source,
) -> anyhow::Result<usize> {
    match value.get_ref() {
        RawColumn::Number(n) => match usize::try_from(*n) {
            Ok(n) if n >= 1 => Ok(n),
            _ => Err(source.at(
                value.span(),
                format!("column `{key}` = {n}: column numbers start at 1"),
            )),
        },
        RawColumn::Name(name) => Err(source.at(
            value.span(),
            format!(
                "column `{key}` = {name:?} is a header name, but `header = false`: give its \
                 1-based column number"
            ),
        )),
    }
}

fn check_distinct_columns(
    columns: &CsvColumns,
    span: Range<usize>,
    source: &Source,
) -> anyhow::Result<()> {
    let mut named: Vec<(&str, &Column)> = vec![
        ("q0", &columns.q[0]),
        ("q1", &columns.q[1]),
        ("q2", &columns.q[2]),
        ("q3", &columns.q[3]),
        ("x", &columns.x),
        ("y", &columns.y),
        ("z", &columns.z),
    ];
    if let Some(id) = &columns.id {
        named.push(("id", id));
    }
    for (i, (a, ca)) in named.iter().enumerate() {
        if let Some((b, _)) = named[i + 1..].iter().find(|(_, cb)| cb.same_as(ca)) {
            return Err(source.at(span, format!("columns `{a}` and `{b}` are both {ca}")));
        }
    }
    Ok(())
}

fn tracker_measurements(
    export: &Spanned<String>,
    table: &RawMeasurementTable,
    source: &Source,
) -> anyhow::Result<Measurements> {
    const FORM: &str = "`tracker_export = ...`";
    not_for(&table.header, "header", FORM, source)?;
    not_for(
        &table.average_repeated_shots,
        "average_repeated_shots",
        FORM,
        source,
    )?;
    let Some(log) = &table.joint_log else {
        return Err(source.at(
            export.span(),
            "`tracker_export` needs `joint_log`: the file of joint readings per target name",
        ));
    };
    let tracker_export = source.existing_file(export, "measurements.tracker_export")?;
    let joint_log = source.existing_file(log, "measurements.joint_log")?;
    let delimiter = value_or(&table.delimiter, Delimiter::default());
    check_decimal_comma(&table.decimal_comma, delimiter, source)?;
    let mut name = "name".to_owned();
    let mut q = ["q0", "q1", "q2", "q3"].map(String::from);
    if let Some(spanned) = &table.columns {
        let raw = spanned.get_ref();
        for (key, value) in [("x", &raw.x), ("y", &raw.y), ("z", &raw.z), ("id", &raw.id)] {
            not_for(value, &format!("columns.{key}"), FORM, source)?;
        }
        if let Some(v) = &raw.name {
            name = header_column(v, "name", source)?;
        }
        for (k, value) in [&raw.q0, &raw.q1, &raw.q2, &raw.q3].into_iter().enumerate() {
            if let Some(v) = value {
                q[k] = header_column(v, &format!("q{k}"), source)?;
            }
        }
        // Only a `columns` table can make two of them the same: the defaults differ.
        let all: Vec<&String> = std::iter::once(&name).chain(q.iter()).collect();
        for (i, a) in all.iter().enumerate() {
            if all[i + 1..].iter().any(|b| b.eq_ignore_ascii_case(a)) {
                return Err(source.at(
                    spanned.span(),
                    format!("joint log column {a:?} is given twice"),
                ));
            }
        }
    }
    let decimal_comma = value_or(&table.decimal_comma, false);
    Ok(Measurements::TrackerExport {
        tracker_export,
        export: identify::TrackerExportFormat {
            length_unit: value_or(&table.length_unit, LengthUnit::default()).into(),
            decimal_comma,
        },
        joint_log,
        log: identify::JointLogFormat {
            delimiter: delimiter.into(),
            comment: Some(
                value_or(&table.comment, Comment::default())
                    .prefix()
                    .to_owned(),
            ),
            decimal_comma,
            name,
            q,
            angle_unit: value_or(&table.angle_unit, AngleUnit::default()).into(),
        },
        unmatched: value_or(&table.unmatched, Unmatched::default()).into(),
    })
}

impl IdentifyJob {
    /// The names of the selected parameters, in vector order.
    pub fn parameter_names(&self) -> Vec<&'static str> {
        self.parameters
            .iter()
            .map(|&i| PARAMETER_NAMES[i])
            .collect()
    }

    fn summary(&self) -> String {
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
        let s = &self.solver;
        tracing::info!("parameters: {}", self.parameter_names().join(", "));
        format!(
            "kind identify, nominal {}, measurements {}, {} parameters, mode {mode}, \
             pairs {pairs}{start}{rank}, solver ftol {:?} xtol {:?} gtol {:?} max_iterations {}, \
             output {}",
            self.nominal_path.display(),
            self.measurements.describe(),
            self.parameters.len(),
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
    use super::*;

    const GEOMETRY: &str = include_str!("../../../fixtures/par4_nominal.toml");

    /// A scratch folder holding a geometry, a measurement table and the job `text`.
    struct Scratch {
        dir: tempfile::TempDir,
    }

    impl Scratch {
        fn new() -> Self {
            let dir = tempfile::tempdir().unwrap();
            std::fs::write(dir.path().join("nominal.toml"), GEOMETRY).unwrap();
            std::fs::write(dir.path().join("points.csv"), "q0,q1,q2,q3,x,y,z\n").unwrap();
            std::fs::write(dir.path().join("export.txt"), "").unwrap();
            std::fs::write(dir.path().join("log.csv"), "").unwrap();
            Self { dir }
        }

        fn load(&self, text: &str) -> anyhow::Result<Job> {
            let path = self.dir.path().join("calib.toml");
            std::fs::write(&path, text).unwrap();
            Job::load(&path)
        }

        fn identify(&self, text: &str) -> IdentifyJob {
            match self.load(text) {
                Ok(Job {
                    config: JobConfig::Identify(job),
                    ..
                }) => job,
                Ok(other) => panic!("not an identify job: {:?}", other.kind()),
                Err(e) => panic!("{e:#}"),
            }
        }

        fn error(&self, text: &str) -> String {
            match self.load(text) {
                Ok(_) => panic!("accepted:\n{text}"),
                Err(e) => format!("{e:#}"),
            }
        }
    }

    const HEAD: &str = "kind = \"identify\"\nnominal = \"nominal.toml\"\n";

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
    fn columns_must_match_the_header_setting_and_be_distinct() {
        let s = Scratch::new();
        let e = s.error(&format!(
            "{HEAD}measurements = {{ file = \"points.csv\", header = false, columns = {{ x = \"X\" }} }}\n"
        ));
        assert!(
            e.contains("calib.toml:3: column `x` = \"X\" is a header name"),
            "{e}"
        );
        let e = s.error(&format!(
            "{HEAD}measurements = {{ file = \"points.csv\", columns = {{ x = 3 }} }}\n"
        ));
        assert!(e.contains(":3: column `x` = 3 is a number"), "{e}");
        let e = s.error(&format!(
            "{HEAD}measurements = {{ file = \"points.csv\", header = false, columns = {{ x = 0 }} }}\n"
        ));
        assert!(e.contains("column numbers start at 1"), "{e}");
        let e = s.error(&format!(
            "{HEAD}measurements = {{ file = \"points.csv\", columns = {{ x = \"q0\" }} }}\n"
        ));
        assert!(e.contains("columns `q0` and `x` are both \"q0\""), "{e}");
        // par4_identify matches header names ignoring ASCII case: so must the duplicate check.
        let e = s.error(&format!(
            "{HEAD}measurements = {{ file = \"points.csv\", columns = {{ x = \"Q0\" }} }}\n"
        ));
        assert!(e.contains(":3: columns `q0` and `x` are both"), "{e}");
        let e = s.error(&format!(
            "{HEAD}measurements = {{ file = \"points.csv\", columns = {{ x = true }} }}\n"
        ));
        assert!(
            e.contains(":3:") && e.contains("a header name (string) or a 1-based column number"),
            "{e}"
        );
    }

    #[test]
    fn the_two_measurement_forms_keep_their_own_keys() {
        let s = Scratch::new();
        let job = s.identify(&format!(
            "{HEAD}measurements = {{ tracker_export = \"export.txt\", joint_log = \"log.csv\", \
             length_unit = \"m\", angle_unit = \"rad\", comment = \"//\", \
             columns = {{ name = \"target\", q3 = \"j4\" }} }}\n"
        ));
        let Measurements::TrackerExport {
            tracker_export,
            export,
            joint_log,
            log,
            unmatched,
        } = job.measurements
        else {
            panic!("a `tracker_export` table gives a tracker export");
        };
        assert!(tracker_export.ends_with("export.txt") && joint_log.ends_with("log.csv"));
        assert_eq!(export.length_unit, identify::LengthUnit::Metre);
        assert!(!export.decimal_comma);
        assert_eq!(log.angle_unit, identify::AngleUnit::Radian);
        assert_eq!(log.comment.as_deref(), Some("//"));
        assert_eq!(log.delimiter, identify::Delimiter::Comma);
        assert_eq!(log.name, "target");
        assert_eq!(log.q[3], "j4");
        assert_eq!(log.q[0], "q0");
        assert_eq!(unmatched, identify::Unmatched::Error);

        let e = s.error(&format!(
            "{HEAD}measurements = {{ tracker_export = \"export.txt\" }}\n"
        ));
        assert!(e.contains(":3: `tracker_export` needs `joint_log`"), "{e}");
        let e = s.error(&format!(
            "{HEAD}measurements = {{ tracker_export = \"export.txt\", joint_log = \"log.csv\", header = true }}\n"
        ));
        assert!(
            e.contains("`header` does not apply to `tracker_export = ...` measurements"),
            "{e}"
        );
        let e = s.error(&format!(
            "{HEAD}measurements = {{ file = \"points.csv\", joint_log = \"log.csv\" }}\n"
        ));
        assert!(
            e.contains("`joint_log` does not apply to `file = ...` measurements"),
            "{e}"
        );
        let e = s.error(&format!(
            "{HEAD}measurements = {{ file = \"points.csv\", tracker_export = \"export.txt\" }}\n"
        ));
        assert!(e.contains("exclusive"), "{e}");
        let e = s.error(&format!("{HEAD}measurements = {{ delimiter = \"tab\" }}\n"));
        assert!(e.contains(":3: `measurements` table needs `file`"), "{e}");
        let e = s.error(&format!("{HEAD}measurements = 3\n"));
        assert!(
            e.contains(":3:") && e.contains("a file name or a table"),
            "{e}"
        );
    }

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

    #[test]
    fn files_are_resolved_from_the_job_folder_and_must_exist() {
        let s = Scratch::new();
        let e = s.error(&format!("{HEAD}measurements = \"sub/missing.csv\"\n"));
        let expected = std::path::absolute(s.dir.path().join("sub/missing.csv")).unwrap();
        assert!(
            e.contains(&format!(
                ":3: `measurements`: {} does not exist",
                expected.display()
            )),
            "{e}"
        );
        let e = s.error(&format!("{HEAD}measurements = \".\"\n"));
        assert!(e.contains("is not a file"), "{e}");
        let e = s.error(&format!(
            "{HEAD}measurements = \"points.csv\"\npairs_file = \"pairs.csv\"\n"
        ));
        assert!(
            e.contains(":4: `pairs_file`: ") && e.contains("pairs.csv does not exist"),
            "{e}"
        );
        let e = s.error("kind = \"identify\"\nnominal = \"\"\nmeasurements = \"points.csv\"\n");
        assert!(e.contains(":2: `nominal` is an empty path"), "{e}");
    }

    #[test]
    fn missing_keys_and_kinds_are_named() {
        let s = Scratch::new();
        let e = s.error("kind = \"identify\"\nnominal = \"nominal.toml\"\n");
        // No line: the span of a missing key is the whole file.
        assert!(e.ends_with("calib.toml: missing key `measurements`"), "{e}");
        let e = s.error("kind = 3\n");
        assert!(
            e.contains(":1: invalid type: integer `3`, expected a string"),
            "{e}"
        );
        let e = s.error("kind = \"validate\"\nrotation_steps = 19\n");
        assert!(e.contains(":2: unknown key `rotation_steps`"), "{e}");
    }

    #[test]
    fn the_typed_formats_are_what_the_par4_identify_readers_accept() {
        let cli = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/cli");
        let load = |name: &str| match Job::load(&cli.join(name)) {
            Ok(Job {
                config: JobConfig::Identify(job),
                ..
            }) => job.measurements,
            Ok(other) => panic!("not an identify job: {:?}", other.kind()),
            Err(e) => panic!("{e:#}"),
        };
        let Measurements::Csv { file, format } = load("job_ok.toml") else {
            panic!("job_ok.toml has a table");
        };
        let rows = identify::read_measurements(&file, &format).unwrap();
        assert_eq!(rows.len(), 12);

        let Measurements::TrackerExport {
            tracker_export,
            export,
            joint_log,
            log,
            unmatched,
        } = load("job_tracker.toml")
        else {
            panic!("job_tracker.toml has a tracker export");
        };
        let points = identify::read_tracker_export(&tracker_export, &export).unwrap();
        let joints = identify::read_joint_log(&joint_log, &log).unwrap();
        let joined = identify::join_by_name_with(&points, &joints, "tracker", unmatched).unwrap();
        assert_eq!(joined.measurements.len(), 3);
        // The joint log is written with decimal commas: -3,372679 deg.
        let q0 = joined.measurements.rows[0].joints.0[0].to_degrees();
        assert!((q0 + 3.372679).abs() < 1e-9, "{q0}");
    }
}
