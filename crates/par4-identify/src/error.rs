use thiserror::Error;

use par4_model::ModelError;

/// Everything that can go wrong in par4-identify. Variants carry what is needed to diagnose:
/// the file and line, the row, the parameter, the stage, the counts.
///
/// [`IdentifyError::is_numerical`] tells the failures of the computation on accepted input
/// (par4 exits with 2 on them) from the errors of the input itself (exit 1).
///
/// A variant whose cause is its [`std::error::Error::source`] (`Io`, `Model`) does not repeat
/// that cause in its own message, so that a printed error chain says it once; a cause that is
/// not a source (`RowFailed`'s failure, `Registration`'s) is part of the message.
#[derive(Debug, Error)]
pub enum IdentifyError {
    /// A file that cannot be read. The message names the file; the operating system's reason
    /// is the error's source (printed after it by error chains such as `anyhow`'s `{:#}`).
    #[error("{path}: cannot be read")]
    Io {
        /// The file.
        path: String,
        /// What the operating system reported.
        #[source]
        source: std::io::Error,
    },
    /// A malformed cell, row or header in a data file.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file (or a name for in-memory text).
        path: String,
        /// 1-based line number in the file.
        line: usize,
        /// 1-based column (cell) of the row, when the problem is in one cell or one column; the
        /// message names the column too.
        column: Option<usize>,
        /// What is wrong, naming the column where there is one.
        message: String,
    },
    /// A required column is absent from a header.
    #[error("{path}:{line}: missing column `{column}` (found: {found})")]
    MissingColumn {
        /// The file.
        path: String,
        /// Line of the header.
        line: usize,
        /// The column that was looked for.
        column: String,
        /// The columns that were there, comma-separated.
        found: String,
    },
    /// A parameter name that is not one of the 29.
    #[error(
        "unknown parameter `{name}`; valid names are xp0..xp3, yp0..yp3, zp0..zp3, alpha0..alpha3, q_offset0..q_offset3, arm0..arm3, forearm0..forearm3 and h"
    )]
    UnknownParameter {
        /// The name given.
        name: String,
    },
    /// A parameter named twice in a selection.
    #[error("parameter `{name}` is selected twice")]
    DuplicateParameter {
        /// The name given twice.
        name: String,
    },
    /// A selection of no parameter.
    #[error("the parameter selection is empty")]
    EmptySelection,
    /// Too few distances (residuals) for the parameters to identify.
    #[error(
        "{residuals} distances cannot identify {parameters} parameters: at least as many distances as parameters are needed"
    )]
    TooFewResiduals {
        /// Number of residuals (distances or coordinates).
        residuals: usize,
        /// Number of parameters to identify.
        parameters: usize,
    },
    /// The selected parameters are not all identifiable from the data.
    #[error(
        "rank-deficient parameter selection: rank {rank} of {parameters}; unidentifiable combinations:\n{combinations}"
    )]
    RankDeficient {
        /// Numerical rank of the column-scaled Jacobian.
        rank: usize,
        /// Number of selected parameters.
        parameters: usize,
        /// The null-space directions in named parameters, one per line.
        combinations: String,
    },
    /// A defect of the parallelograms selected for a geometry without a `[parallelogram]`
    /// section (the defects act through its spacings and lever arms, drawing values).
    #[error(
        "`{name}` is a defect of the forearm parallelograms, but the geometry has no [parallelogram] section giving their spacings and lever arms"
    )]
    DefectsWithoutParallelogram {
        /// The first defect selected.
        name: String,
    },
    /// A formulation or step asked for defects of the parallelograms, which it does not model.
    #[error(
        "{what} does not model the forearm parallelograms of a geometry with a [parallelogram] section: identify the defects with `outliers = \"keep\"`"
    )]
    DefectsNotModelled {
        /// What does not model them.
        what: &'static str,
    },
    /// A pair refers to a row or id that does not exist.
    #[error("{path}:{line}: pair refers to `{reference}`, which is not a measurement row or id")]
    BadPair {
        /// The pairs file.
        path: String,
        /// Line of the pair.
        line: usize,
        /// The index or id that was not found.
        reference: String,
    },
    /// A format that asks for a decimal comma in a comma-separated table.
    #[error(
        "{path}: a decimal comma cannot be read from a comma-separated file (`1,5,2` is ambiguous); use the semicolon, tab or whitespace delimiter"
    )]
    DecimalCommaWithComma {
        /// The file the format was to read.
        path: String,
    },
    /// A format whose comment prefix is empty or blank.
    #[error("{path}: an empty comment prefix would skip every line; use None for no comments")]
    EmptyCommentPrefix {
        /// The file the format was to read.
        path: String,
    },
    /// Without a header, a column mapped to something that is not a 0-based cell position.
    #[error(
        "{path}: without a header, columns are 0-based cell positions, but `{role}` is mapped to `{text}` (see ColumnMap::positions)"
    )]
    NotAPosition {
        /// The file the format was to read.
        path: String,
        /// The column's role (`q0`, `x`, `id`, ...).
        role: String,
        /// What it is mapped to.
        text: String,
    },
    /// One target name shot in two collections or groups of a tracker export.
    #[error(
        "{path}: target `{target}` is shot in `{}` (tracker export line {first_line}) and in `{}` (line {line}); a target name must identify one point",
        groups[0], groups[1]
    )]
    TargetInTwoGroups {
        /// What is being joined (both files).
        path: String,
        /// The target name.
        target: String,
        /// `collection::group` of its first shot and of the shot in another group (boxed: the
        /// error stays small).
        groups: Box<[String; 2]>,
        /// Tracker export line of its first shot.
        first_line: usize,
        /// Tracker export line of the shot in another group.
        line: usize,
    },
    /// Two joint readings for one target in what is joined.
    #[error(
        "{path}: target `{target}` has joint readings on joint-log lines {first_line} and {line}"
    )]
    DuplicateJointReading {
        /// What is being joined (both files).
        path: String,
        /// The target name.
        target: String,
        /// Joint-log line of the first reading.
        first_line: usize,
        /// Joint-log line of the second.
        line: usize,
    },
    /// A joint reading whose target the tracker export does not hold (refused by
    /// `Unmatched::Error`).
    #[error("{path}: joint reading `{target}` (joint-log line {line}) has no tracker point")]
    NoTrackerPoint {
        /// What is being joined (both files).
        path: String,
        /// The target name.
        target: String,
        /// Its joint-log line.
        line: usize,
    },
    /// A tracker target without joint reading (refused by `Unmatched::Error`).
    #[error("{path}: target `{target}` (tracker export line {line}) has no joint reading")]
    NoJointReading {
        /// What is being joined (both files).
        path: String,
        /// The target name.
        target: String,
        /// Tracker export line of its first shot.
        line: usize,
    },
    /// The shots of one target so far apart that their mean or spread overflows.
    #[error(
        "{path}: the shots of target `{target}` (tracker export lines {}) are too far apart to be averaged: their mean or spread is not a finite number of mm",
        lines.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")
    )]
    ShotsTooFarApart {
        /// What is being joined (both files).
        path: String,
        /// The target name.
        target: String,
        /// Tracker export lines of its shots.
        lines: Vec<usize>,
    },
    /// A join that leaves no measurement.
    #[error("{path}: no target has both a tracker point and joint readings")]
    NothingJoined {
        /// What is being joined (both files).
        path: String,
    },
    /// Consecutive pairs of an odd number of rows, or of fewer than 2.
    #[error(
        "consecutive pairs (2k, 2k+1) need an even number of rows, at least 2; {rows} given{}",
        if *rows > 1 && rows % 2 == 1 { format!(" (row {} would be unpaired)", rows - 1) } else { String::new() }
    )]
    UnpairedRow {
        /// Number of rows.
        rows: usize,
    },
    /// Pairs of fewer than 2 rows.
    #[error("pairs need at least 2 rows; {rows} given")]
    TooFewRowsForPairs {
        /// Number of rows.
        rows: usize,
    },
    /// An empty list of pairs.
    #[error("the pair list is empty")]
    EmptyPairList,
    /// A listed pair with a row beyond the rows.
    #[error("pair {pair} ({a}, {b}) refers to row {}, but there are {rows} rows", a.max(b))]
    PairOutOfRange {
        /// 0-based position of the pair in the list.
        pair: usize,
        /// Its first row.
        a: usize,
        /// Its second row.
        b: usize,
        /// Number of rows.
        rows: usize,
    },
    /// A listed pair of a row with itself.
    #[error("pair {pair} ({row}, {row}) pairs a row with itself")]
    PairWithItself {
        /// 0-based position of the pair in the list.
        pair: usize,
        /// The row.
        row: usize,
    },
    /// A listed pair given twice (also as (b, a)).
    #[error("pair {pair} ({a}, {b}) repeats pair {previous}")]
    RepeatedPair {
        /// 0-based position of the pair in the list.
        pair: usize,
        /// Its first row.
        a: usize,
        /// Its second row.
        b: usize,
        /// 0-based position of the same pair earlier in the list.
        previous: usize,
    },
    /// Joint readings and measured points of different counts.
    #[error("{joints} joint readings but {points} measured points")]
    LengthMismatch {
        /// Number of joint readings.
        joints: usize,
        /// Number of measured points.
        points: usize,
    },
    /// A measurement with a coordinate or joint that is not a finite number.
    #[error("{}: joints {joints_deg:?} (deg) and point {point:?} (mm) must be finite numbers", row_label(*row, id))]
    NonFinite {
        /// Row index of the measurement (0-based).
        row: usize,
        /// Its id, if any.
        id: Option<String>,
        /// Its joint readings (deg).
        joints_deg: [f64; 4],
        /// Its point (mm).
        point: [f64; 3],
    },
    /// The distance between two measured points overflows.
    #[error(
        "pair {pair} = ({a}, {b}): the distance between the measured points is not a finite number of mm"
    )]
    DistanceOverflow {
        /// Index of the pair.
        pair: usize,
        /// Its first row.
        a: usize,
        /// Its second row.
        b: usize,
    },
    /// Point sets that cannot be registered onto each other.
    #[error("registration: {0}")]
    Registration(RegistrationFailure),
    /// The kinematic model failed for a measurement (for example the FKM of its joints). The
    /// message names the row; the model's failure is the error's source (printed after it by
    /// error chains such as `anyhow`'s `{:#}`).
    #[error("the kinematic model fails at {}", row_label(*index, id))]
    Model {
        /// Row index of the measurement.
        index: usize,
        /// Its id, if any.
        id: Option<String>,
        /// The model failure.
        source: ModelError,
    },
    /// A geometry failure outside any measurement (for example an invalid identified vector).
    #[error(transparent)]
    Geometry(#[from] ModelError),
    /// A stage of an identification could not evaluate its model at one measured row.
    #[error("{stage}: {geometry} cannot be evaluated at {}: {failure}", row_label(*row, id))]
    RowFailed {
        /// Where it happened.
        stage: Stage,
        /// Which geometry was evaluated (`the nominal geometry`, `the identified geometry`,
        /// ...).
        geometry: &'static str,
        /// Row index of the measurement.
        row: usize,
        /// Its id, if any.
        id: Option<String>,
        /// What went wrong there (part of the message, not the error's source).
        failure: Box<RowFailure>,
    },
    /// Too few rows left to go on with.
    #[error(
        "{stage}: only {usable} of {total} measurements are usable ({why}); at least {needed} are needed"
    )]
    TooFewRows {
        /// Where it happened.
        stage: Stage,
        /// Rows that could be used.
        usable: usize,
        /// Rows in the campaign.
        total: usize,
        /// Rows needed.
        needed: usize,
        /// Why the others could not be used, naming the first of them.
        why: String,
    },
    /// The rows that can be assembled keep too few of the campaign's pairs to identify the
    /// selection.
    #[error(
        "{stage}: the measurements that can be assembled keep {left} of the {pairs} pairs, fewer than the {parameters} parameters ({why})"
    )]
    TooFewPairsLeft {
        /// Where it happened.
        stage: Stage,
        /// Pairs whose two rows are both usable.
        left: usize,
        /// Pairs given.
        pairs: usize,
        /// Parameters selected.
        parameters: usize,
        /// Why rows could not be used, naming the first of them.
        why: String,
    },
    /// More shots fail the outlier test than the cap allows: so many bad shots mean that the
    /// data or the model is wrong, not that a few shots are (see [`crate::OutlierOptions`]).
    #[error(
        "more than {cap} of the {shots} shots ({percent}%) fail the outlier test (statistic above {threshold}): the data or the model is wrong, not a few shots; the worst: {}",
        describe_shots(worst),
        percent = 100.0 * max_fraction
    )]
    TooManyOutliers {
        /// Shots in the fit before any was left out.
        shots: usize,
        /// The most that may be left out: `max_fraction` of `shots`, rounded down.
        cap: usize,
        /// The cap as a fraction of the shots.
        max_fraction: f64,
        /// The threshold of the statistic.
        threshold: f64,
        /// The worst shots, worst first: those already left out and those still failing.
        worst: Vec<FlaggedShot>,
    },
    /// Model selection: neither candidate model could be fitted to the campaign.
    #[error(
        "no candidate model could be fitted: the paper's model ({paper_parameters} parameters): {paper}; the extended model ({extended_parameters} parameters): {extended}"
    )]
    NoCandidateFitted {
        /// Parameters of the paper's candidate.
        paper_parameters: usize,
        /// Why its fit failed.
        paper: Box<IdentifyError>,
        /// Parameters of the extended candidate.
        extended_parameters: usize,
        /// Why its fit failed.
        extended: Box<IdentifyError>,
    },
    /// A model that cannot be evaluated at all at a stage (not at one row: an invalid
    /// geometry, a registration that fails).
    #[error("{stage}: {what} cannot be evaluated")]
    NotEvaluable {
        /// Where it happened.
        stage: Stage,
        /// What could not be evaluated.
        what: &'static str,
    },
}

impl IdentifyError {
    /// Whether this is a failure of the computation on input that was accepted (no
    /// convergence, a rank-deficient selection that was refused, a model that cannot be
    /// evaluated at a row), as opposed to an error of the input itself.
    pub fn is_numerical(&self) -> bool {
        match self {
            Self::RankDeficient { .. }
            | Self::RowFailed { .. }
            | Self::TooFewRows { .. }
            | Self::TooFewPairsLeft { .. }
            | Self::TooManyOutliers { .. }
            | Self::NotEvaluable { .. }
            | Self::NoCandidateFitted { .. } => true,
            Self::Model { source, .. } | Self::Geometry(source) => source.is_numerical(),
            _ => false,
        }
    }
}

/// "row 12" or "row 12 (`P12`)": how a measurement is named in messages: its data row,
/// counted from 1 as the CLI's warnings and `summary.json` count it (the index plus one; pair
/// files, which hold indices, are the one place that counts from 0).
pub(crate) fn row_label(row: usize, id: &Option<String>) -> String {
    let number = row + 1;
    match id {
        Some(id) => format!("row {number} (`{id}`)"),
        None => format!("row {number}"),
    }
}

/// A shot that fails the outlier test, as an error lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct FlaggedShot {
    /// Row index of the measurement (0-based; messages name it `row index + 1`).
    pub row: usize,
    /// Its id, if any.
    pub id: Option<String>,
    /// Its outlier statistic (robust standard deviations).
    pub statistic: f64,
    /// How far its measured point is from the model's (mm).
    pub offset_mm: f64,
}

/// The first ten shots of a list, then a count of the others.
fn describe_shots(shots: &[FlaggedShot]) -> String {
    let mut words: Vec<String> = shots
        .iter()
        .take(10)
        .map(|s| {
            format!(
                "{} off by {:.3} mm (statistic {:.1})",
                row_label(s.row, &s.id),
                s.offset_mm,
                s.statistic
            )
        })
        .collect();
    if shots.len() > 10 {
        words.push(format!("and {} more", shots.len() - 10));
    }
    words.join(", ")
}

/// The stage of an identification, for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The state at the nominal geometry, before any solve.
    Nominal,
    /// The first (inverse, IKM-residual) stage of the two-stage distance identification.
    InverseStage,
    /// The distance solve (eq. 19).
    Distances,
    /// The position solve with the tracker frame (eq. 22-25).
    Positions,
    /// The inverse (IKM-residual) formulation on its own.
    Inverse,
    /// The evaluation at the identified geometry, after the solve.
    Solution,
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Nominal => "at the nominal geometry",
            Self::InverseStage => "in the inverse stage",
            Self::Distances => "in the distance solve",
            Self::Positions => "in the position solve",
            Self::Inverse => "in the inverse formulation",
            Self::Solution => "at the solution",
        })
    }
}

/// Why a model could not be evaluated at a row.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RowFailure {
    /// The kinematics failed (an FKM that does not converge, an unreachable pose, ...).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The FKM landed in another assembly mode than the row's.
    #[error("the forward kinematics lands in another assembly mode")]
    AssemblyModeChanged,
    /// The FKM of the row ended, in another assembly mode than the row's, at a parallel
    /// singularity of the geometry: where the row's two assembly modes meet.
    #[error(
        "the row is at a parallel singularity of this geometry (parallel condition number {parallel_condition:.3e}, above {limit:.0e}), where its assembly mode ends"
    )]
    AtParallelSingularity {
        /// The parallel condition number of df/dx at the pose Newton ended on.
        parallel_condition: f64,
        /// The condition number above which a mode change is reported as this.
        limit: f64,
    },
    /// The FKM landed far from the first-order prediction of the row's pose: another branch.
    #[error(
        "the forward kinematics lands {off_mm:.3} mm from the predicted pose (at most {allowed_mm:.3} mm allowed): another branch of solutions"
    )]
    BranchJump {
        /// Distance between the solution and the prediction (mm, theta as h * dtheta).
        off_mm: f64,
        /// The allowed distance.
        allowed_mm: f64,
    },
    /// A derivative of the model is not finite there (a singular configuration).
    #[error("the model's derivatives are not finite there (a singular configuration)")]
    Singular,
}

/// Why two point sets cannot be registered (`from` is the set moved onto `to`).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RegistrationFailure {
    /// Sets of different sizes.
    #[error("the point sets differ in size: {from} `from` points, {to} `to` points")]
    Sizes {
        /// Points in the `from` set.
        from: usize,
        /// Points in the `to` set.
        to: usize,
    },
    /// Fewer than three points.
    #[error("at least 3 non-collinear points are needed, {count} given")]
    TooFew {
        /// Points given.
        count: usize,
    },
    /// A point with a coordinate that is not finite.
    #[error("`{set}` point {index} has a non-finite coordinate {point:?}")]
    NonFinite {
        /// `from` or `to`.
        set: &'static str,
        /// Its index.
        index: usize,
        /// Its coordinates.
        point: [f64; 3],
    },
    /// Coordinates so large that they overflow when squared.
    #[error("the `{set}` coordinates overflow (too large to square)")]
    Overflow {
        /// `from` or `to`.
        set: &'static str,
    },
    /// All points on one line (or one point): the rotation about it is undetermined.
    #[error(
        "the `{set}` points are {} (extent {extent_mm:.3e} mm, largest distance off their line {off_line_mm:.3e} mm); at least 3 non-collinear points are needed",
        if *extent_mm == 0.0 { "all the same point" } else { "collinear" }
    )]
    Collinear {
        /// `from` or `to`.
        set: &'static str,
        /// Largest distance from their centroid (mm).
        extent_mm: f64,
        /// Largest distance off their best line (mm).
        off_line_mm: f64,
    },
    /// The SVD did not converge (never seen on finite input).
    #[error("the SVD did not converge")]
    Svd,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The messages of an error and of its sources, outermost first.
    fn chain(error: &dyn std::error::Error) -> Vec<String> {
        std::iter::successors(Some(error), |e| e.source())
            .map(ToString::to_string)
            .collect()
    }

    fn continuation_failure() -> ModelError {
        ModelError::ContinuationFailed {
            fraction: 0.5,
            cause: Box::new(ModelError::NotConverged {
                iterations: 8,
                residual: 2e-3,
            }),
        }
    }

    #[test]
    fn a_variant_with_a_source_does_not_repeat_it() {
        let cause = continuation_failure().to_string();
        let model = IdentifyError::Model {
            index: 7,
            id: Some("P8".into()),
            source: continuation_failure(),
        };
        assert_eq!(
            chain(&model),
            [
                "the kinematic model fails at row 8 (`P8`)".to_owned(),
                cause.clone()
            ]
        );
        let io = IdentifyError::Io {
            path: "points.csv".into(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        };
        assert_eq!(chain(&io), ["points.csv: cannot be read", "no such file"]);
        // Transparent: the model error's message, and its source (none) after it.
        let geometry = IdentifyError::Geometry(continuation_failure());
        assert_eq!(chain(&geometry), [cause]);
    }

    #[test]
    fn a_cause_that_is_not_a_source_is_in_the_message_once() {
        let cause = continuation_failure().to_string();
        let row = IdentifyError::RowFailed {
            stage: Stage::Solution,
            geometry: "the identified geometry",
            row: 3,
            id: None,
            failure: Box::new(RowFailure::Model(continuation_failure())),
        };
        assert_eq!(
            chain(&row),
            [format!(
                "at the solution: the identified geometry cannot be evaluated at row 4: {cause}"
            )]
        );
        let registration = IdentifyError::Registration(RegistrationFailure::TooFew { count: 2 });
        assert_eq!(
            chain(&registration),
            ["registration: at least 3 non-collinear points are needed, 2 given"]
        );
    }
}
