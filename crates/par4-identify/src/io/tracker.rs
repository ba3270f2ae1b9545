//! A tracker point export and a joint log kept in two files, joined by target name: the
//! SpatialAnalyzer-style export ([`TrackerExportFormat`], [`read_tracker_export`],
//! [`parse_tracker_export`]), the joint log ([`JointLogFormat`], [`read_joint_log`],
//! [`parse_joint_log`]) and the join ([`join_by_name`], [`join_by_name_with`], [`Unmatched`],
//! [`Joined`]), which combines the repeated shots of a target into their robust location.

use std::collections::HashMap;
use std::path::Path;

use par4_model::Joints;

use super::measurements::{Measurement, Measurements};
use super::shots::{REPEAT_OUTLIER_THRESHOLD, RepeatOutlier, combine_shots};
use super::table::{self, AngleUnit, Column, Delimiter, Header, LengthUnit, Record, parse_error};
use crate::IdentifyError;

/// How a SpatialAnalyzer-style ASCII point export is written.
///
/// The file holds `//` comment lines and rows of six fields separated by spaces or tabs,
/// `Collection Group Target X Y Z`, for example
/// `A::CAL  Points  P017  -510.83207  563.87702  -2965.81460`. One uncommented header line
/// reading exactly `Collection Group Target X Y Z` (any case) is allowed before the rows.
/// Names cannot contain blanks. A target may be shot several times.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TrackerExportFormat {
    /// Unit of X, Y, Z.
    pub length_unit: LengthUnit,
    /// Numbers use `,` as the decimal separator.
    pub decimal_comma: bool,
}

/// One shot of a target in a tracker export.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerPoint {
    /// The SpatialAnalyzer collection, e.g. `A::CAL`.
    pub collection: String,
    /// The point group, e.g. `Points`.
    pub group: String,
    /// The target name, which the joint log refers to.
    pub target: String,
    /// The point (mm, tracker frame).
    pub point: [f64; 3],
    /// 1-based line in the export.
    pub line: usize,
}

const EXPORT_FIELDS: [&str; 6] = ["Collection", "Group", "Target", "X", "Y", "Z"];

/// Reads a tracker point export; see [`parse_tracker_export`].
pub fn read_tracker_export(
    path: &Path,
    format: &TrackerExportFormat,
) -> Result<Vec<TrackerPoint>, IdentifyError> {
    let text = table::read_text(path)?;
    parse_tracker_export(&text, &path.display().to_string(), format)
}

/// Parses a tracker point export (format in [`TrackerExportFormat`]), keeping every shot in
/// file order. Errors name `source`, the line and the field: a row without exactly six fields,
/// a coordinate that is not a finite number, a file without any point.
pub fn parse_tracker_export(
    text: &str,
    source: &str,
    format: &TrackerExportFormat,
) -> Result<Vec<TrackerPoint>, IdentifyError> {
    let records = table::records(text, source, Delimiter::Whitespace, Some("//"))?;
    let mut points = Vec::with_capacity(records.len());
    for (i, record) in records.iter().enumerate() {
        if i == 0 && is_export_header(record) {
            continue;
        }
        let [collection, group, target, x, y, z] = fields(record).ok_or_else(|| {
            parse_error(
                source,
                record.line,
                None,
                format!(
                    "expected 6 fields `Collection Group Target X Y Z` separated by blanks, \
                     found {}",
                    record.len()
                ),
            )
        })?;
        let mut point = [0.0; 3];
        for (k, text) in [x, y, z].into_iter().enumerate() {
            let field = Column {
                index: 3 + k,
                label: format!("field {}", EXPORT_FIELDS[3 + k]),
            };
            point[k] = table::length_mm(
                text,
                format.decimal_comma,
                format.length_unit,
                &field,
                source,
                record.line,
            )?;
        }
        points.push(TrackerPoint {
            collection: collection.to_string(),
            group: group.to_string(),
            target: target.to_string(),
            point,
            line: record.line,
        });
    }
    if points.is_empty() {
        return Err(parse_error(
            source,
            table::last_line(text),
            None,
            "no tracker point in the file".into(),
        ));
    }
    Ok(points)
}

/// The six fields of an export row, if it has six.
fn fields(record: &Record) -> Option<[&str; 6]> {
    let mut cells = record.iter();
    let fields = [(); 6].map(|()| cells.next());
    match (fields, cells.next()) {
        ([Some(a), Some(b), Some(c), Some(d), Some(e), Some(f)], None) => Some([a, b, c, d, e, f]),
        _ => None,
    }
}

fn is_export_header(record: &Record) -> bool {
    fields(record).is_some_and(|cells| {
        cells
            .iter()
            .zip(EXPORT_FIELDS)
            .all(|(cell, name)| cell.eq_ignore_ascii_case(name))
    })
}

/// How a joint log is written: a delimited table with a header, one row per target,
/// `name,q0,q1,q2,q3` by default. Extra columns are ignored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JointLogFormat {
    /// What separates the cells.
    pub delimiter: Delimiter,
    /// Whole-line comment prefix.
    pub comment: Option<String>,
    /// Numbers use `,` as the decimal separator (refused with [`Delimiter::Comma`]).
    pub decimal_comma: bool,
    /// Header name of the target name column.
    pub name: String,
    /// Header names of the four joint readings.
    pub q: [String; 4],
    /// Unit of the joint readings.
    pub angle_unit: AngleUnit,
}

impl Default for JointLogFormat {
    /// `name,q0,q1,q2,q3`, comma-separated, `#` comments, degrees.
    fn default() -> Self {
        Self {
            delimiter: Delimiter::Comma,
            comment: Some("#".into()),
            decimal_comma: false,
            name: "name".into(),
            q: ["q0", "q1", "q2", "q3"].map(String::from),
            angle_unit: AngleUnit::Degree,
        }
    }
}

/// Reads a joint log; see [`parse_joint_log`].
pub fn read_joint_log(
    path: &Path,
    format: &JointLogFormat,
) -> Result<Vec<(String, Joints, usize)>, IdentifyError> {
    let text = table::read_text(path)?;
    parse_joint_log(&text, &path.display().to_string(), format)
}

/// Parses a joint log into `(name, joints in rad, 1-based line)` in file order.
///
/// A name given twice is an error naming both lines: the log is the list of poses, and two
/// readings for one target cannot both belong to its shots.
pub fn parse_joint_log(
    text: &str,
    source: &str,
    format: &JointLogFormat,
) -> Result<Vec<(String, Joints, usize)>, IdentifyError> {
    table::check_dialect(
        format.delimiter,
        format.comment.as_deref(),
        format.decimal_comma,
        source,
    )?;
    let records = table::records(text, source, format.delimiter, format.comment.as_deref())?;
    let Some(first) = records.first() else {
        return Err(parse_error(
            source,
            table::last_line(text),
            None,
            "no data: the joint log is empty or holds only comments".into(),
        ));
    };
    let header = Header::new(first, source);
    let name = header.require(&format.name)?;
    let q = [
        header.require(&format.q[0])?,
        header.require(&format.q[1])?,
        header.require(&format.q[2])?,
        header.require(&format.q[3])?,
    ];
    table::check_distinct(
        &[
            ("name", &name),
            ("q0", &q[0]),
            ("q1", &q[1]),
            ("q2", &q[2]),
            ("q3", &q[3]),
        ],
        source,
        header.line(),
    )?;
    let data = &records[1..];
    if data.is_empty() {
        return Err(parse_error(
            source,
            first.line,
            None,
            "no data rows after the header".into(),
        ));
    }
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut out = Vec::with_capacity(data.len());
    for record in data {
        let target = table::cell(record, &name, source)?;
        if target.is_empty() {
            return Err(parse_error(
                source,
                record.line,
                Some(name.index),
                format!("{} is empty", name.label),
            ));
        }
        if let Some(previous) = seen.insert(target.to_string(), record.line) {
            return Err(parse_error(
                source,
                record.line,
                Some(name.index),
                format!("target `{target}` already has joint readings on line {previous}"),
            ));
        }
        let mut joints = [0.0; 4];
        for k in 0..4 {
            let text = table::cell(record, &q[k], source)?;
            joints[k] = format.angle_unit.to_rad(table::number(
                text,
                format.decimal_comma,
                &q[k],
                source,
                record.line,
            )?);
        }
        out.push((target.to_string(), Joints(joints), record.line));
    }
    Ok(out)
}

/// What [`join_by_name_with`] does with a tracker target that has no joint reading, or a joint
/// reading whose target was never shot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Unmatched {
    /// Refuse the data, naming the first unmatched target.
    #[default]
    Error,
    /// Leave it out and report it in [`Joined::skipped`] (for example reference nests measured
    /// in the same tracker job, or a pose whose shot was lost).
    Skip,
}

/// The result of [`join_by_name_with`].
#[derive(Debug, Clone, PartialEq)]
pub struct Joined {
    /// The joined measurements, in joint-log order.
    pub measurements: Measurements,
    /// One message per target left out by [`Unmatched::Skip`]; empty otherwise.
    pub skipped: Vec<String>,
}

/// Joins tracker shots and joint readings by target name, refusing any unmatched name; see
/// [`join_by_name_with`].
pub fn join_by_name(
    points: &[TrackerPoint],
    joints: &[(String, Joints, usize)],
    source: &str,
) -> Result<Measurements, IdentifyError> {
    join_by_name_with(points, joints, source, Unmatched::Error).map(|j| j.measurements)
}

/// Joins tracker shots ([`parse_tracker_export`]) and joint readings ([`parse_joint_log`]) by
/// target name.
///
/// The rows follow the joint log; each row's `line` is its joint-log line and `source` (used in
/// the messages and as [`Measurements::source`]) should name both files. The shots of a target
/// are combined into their robust location, the shots far from their siblings flagged in
/// [`Measurements::repeat_outliers`] (see [`RepeatOutlier`]), with the spread of the others
/// kept. Errors: shots of one target name in different
/// collections or groups (the name would not identify one point), unmatched names under
/// [`Unmatched::Error`], and no row left.
pub fn join_by_name_with(
    points: &[TrackerPoint],
    joints: &[(String, Joints, usize)],
    source: &str,
    unmatched: Unmatched,
) -> Result<Joined, IdentifyError> {
    let mut shots: HashMap<&str, Vec<&TrackerPoint>> = HashMap::new();
    let mut order: Vec<&str> = Vec::new();
    for p in points {
        let entry = shots.entry(p.target.as_str()).or_insert_with(|| {
            order.push(p.target.as_str());
            Vec::new()
        });
        let other_group = entry
            .first()
            .filter(|first| first.collection != p.collection || first.group != p.group);
        if let Some(first) = other_group {
            return Err(IdentifyError::TargetInTwoGroups {
                path: source.to_string(),
                target: p.target.clone(),
                groups: Box::new([
                    format!("{}::{}", first.collection, first.group),
                    format!("{}::{}", p.collection, p.group),
                ]),
                first_line: first.line,
                line: p.line,
            });
        }
        entry.push(p);
    }

    let mut skipped = Vec::new();
    let mut logged: HashMap<&str, usize> = HashMap::new();
    let mut rows = Vec::with_capacity(joints.len());
    let mut row_shots: Vec<&[&TrackerPoint]> = Vec::with_capacity(joints.len());
    for (name, q, line) in joints {
        if let Some(previous) = logged.insert(name.as_str(), *line) {
            return Err(IdentifyError::DuplicateJointReading {
                path: source.to_string(),
                target: name.clone(),
                first_line: previous,
                line: *line,
            });
        }
        let Some(target_shots) = shots.get(name.as_str()) else {
            match unmatched {
                Unmatched::Error => {
                    return Err(IdentifyError::NoTrackerPoint {
                        path: source.to_string(),
                        target: name.clone(),
                        line: *line,
                    });
                }
                Unmatched::Skip => {
                    skipped.push(format!(
                        "joint reading `{name}` (joint-log line {line}) has no tracker point"
                    ));
                    continue;
                }
            }
        };
        row_shots.push(target_shots);
        rows.push(Measurement {
            id: Some(name.clone()),
            joints: *q,
            point: target_shots[0].point,
            line: *line,
            shots: target_shots.len(),
            spread_mm: 0.0,
        });
    }
    let repeated: Vec<usize> = (0..rows.len()).filter(|&r| rows[r].shots > 1).collect();
    let coordinates: Vec<Vec<[f64; 3]>> = repeated
        .iter()
        .map(|&r| row_shots[r].iter().map(|p| p.point).collect())
        .collect();
    let targets: Vec<&[[f64; 3]]> = coordinates.iter().map(Vec::as_slice).collect();
    let combined = combine_shots(&targets, REPEAT_OUTLIER_THRESHOLD);
    let mut repeat_outliers = Vec::new();
    for (&r, location) in repeated.iter().zip(combined.locations) {
        let target_shots = row_shots[r];
        let row = &mut rows[r];
        let Some(location) = location else {
            return Err(IdentifyError::ShotsTooFarApart {
                path: source.to_string(),
                target: row.id.clone().unwrap_or_default(),
                lines: target_shots.iter().map(|p| p.line).collect(),
            });
        };
        row.point = location.point;
        row.spread_mm = location.spread_mm;
        repeat_outliers.extend(location.flagged.iter().map(
            |&(shot, distance_mm, statistic, left_out)| RepeatOutlier {
                row: r,
                id: row.id.clone().unwrap_or_default(),
                line: target_shots[shot].line,
                distance_mm,
                statistic,
                left_out,
            },
        ));
    }
    for target in order {
        if logged.contains_key(target) {
            continue;
        }
        let line = shots
            .get(target)
            .and_then(|s| s.first())
            .map_or(0, |p| p.line);
        match unmatched {
            Unmatched::Error => {
                return Err(IdentifyError::NoJointReading {
                    path: source.to_string(),
                    target: target.to_string(),
                    line,
                });
            }
            Unmatched::Skip => skipped.push(format!(
                "target `{target}` (tracker export line {line}) has no joint reading"
            )),
        }
    }
    if rows.is_empty() {
        return Err(IdentifyError::NothingJoined {
            path: source.to_string(),
        });
    }
    Ok(Joined {
        measurements: Measurements {
            source: source.to_string(),
            rows,
            repeat_outliers,
            repeat_scale_mm: combined.scale_mm,
        },
        skipped,
    })
}
