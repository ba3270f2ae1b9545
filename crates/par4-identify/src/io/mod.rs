//! Files in and out: every table par4 reads and every CSV it writes.
//!
//! - [`read_measurements`] / [`parse_measurements`]: one delimited table holding both the
//!   joints and the point of each pose, in any column order, delimiter, decimal separator and
//!   unit ([`CsvFormat`]), into [`Measurements`];
//! - [`read_tracker_export`] + [`read_joint_log`] + [`join_by_name`]: a tracker point export
//!   (SpatialAnalyzer-style `Collection Group Target X Y Z`) and a separate joint log, joined
//!   by target name;
//! - [`PairSelection`], [`read_pairs`] / [`parse_pairs`]: which pairs of measurements the
//!   distances compare;
//! - [`read_numeric_columns`] / [`parse_numeric_columns`]: named numeric columns of a table
//!   (the poses and joint readings of `par4 ikm`, `fkm` and `compensate`);
//! - [`CsvTable`]: the CSV par4 writes, numbers to full precision.
//!
//! Inside a [`Measurements`] lengths are mm and angles radians whatever the file used. Repeated
//! shots of one target are combined into a robust location: a shot far from its siblings is
//! left out of it and listed ([`RepeatOutlier`]), and the spread of the others kept, so that a
//! suspicious target (the robot moved between shots, a bad shot) can be spotted before the
//! identification.
//!
//! Every reader cuts its file into records with the one table reader of `table.rs`. No input
//! can make these readers panic: every problem is an [`IdentifyError`](crate::IdentifyError)
//! naming the file, the 1-based line and the column or cause.

mod columns;
mod measurements;
mod pairs;
mod shots;
mod table;
mod tracker;
mod write;

pub use columns::{NumericColumns, parse_numeric_columns, read_numeric_columns};
pub use measurements::{
    ColumnMap, CsvFormat, Measurement, Measurements, parse_measurements, read_measurements,
};
pub use pairs::{PairSelection, parse_pairs, read_pairs};
pub use shots::{
    CLOSEST_SIBLING_MEDIAN, REPEAT_JOINT_TOLERANCE_RAD, REPEAT_OUTLIER_THRESHOLD,
    REPEAT_SCALE_FLOOR_MM, RepeatOutlier,
};
pub use table::{AngleUnit, Delimiter, LengthUnit};
pub use tracker::{
    Joined, JointLogFormat, TrackerExportFormat, TrackerPoint, Unmatched, join_by_name,
    join_by_name_with, parse_joint_log, parse_tracker_export, read_joint_log, read_tracker_export,
};
pub use write::{CsvTable, CsvValue};
