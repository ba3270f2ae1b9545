use thiserror::Error;

use par4_model::ModelError;

/// Everything that can go wrong in par4-identify. Variants carry what is needed to diagnose:
/// the file and line, the parameter name, the counts.
///
/// Append variants as the crate grows; keep messages precise and free of panics.
#[derive(Debug, Error)]
pub enum IdentifyError {
    /// An I/O failure on a named file.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's message.
        message: String,
    },
    /// A malformed cell, row or header in a data file.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file (or a name for in-memory text).
        path: String,
        /// 1-based line number in the file.
        line: usize,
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
    /// The kinematic model failed for a measurement (for example the FKM of its joints).
    #[error("measurement {index}{}: {source}", id.as_deref().map(|s| format!(" (`{s}`)")).unwrap_or_default())]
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
    /// Invalid input that is not tied to a file line.
    #[error("{0}")]
    Invalid(String),
}
