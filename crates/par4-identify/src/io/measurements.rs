//! Measurements and the measurement table: [`Measurement`] and [`Measurements`] (what every
//! measurement reader returns), and one delimited table holding the joints and the measured
//! point of every pose, in any column order, delimiter, decimal separator and unit
//! ([`CsvFormat`], [`ColumnMap`], [`read_measurements`], [`parse_measurements`]), with repeated
//! shots of an id averaged on request.

use std::collections::HashMap;
use std::path::Path;

use par4_model::Joints;

use super::shots::{
    Location, REPEAT_OUTLIER_THRESHOLD, RepeatOutlier, Shot, combine_shots, mean_joints,
};
use super::table::{self, AngleUnit, Column, Delimiter, Header, LengthUnit, Record};
use crate::IdentifyError;

/// One pose of the robot: what the controller read and what the tracker measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// The name of the pose or tracker target, if the file has one.
    pub id: Option<String>,
    /// Joint readings (rad).
    pub joints: Joints,
    /// B'0 in the tracker frame (mm); for repeated shots their robust location, the mean of
    /// the shots not far from their siblings (see [`RepeatOutlier`]).
    pub point: [f64; 3],
    /// 1-based source line of the (first) row of this measurement.
    pub line: usize,
    /// 1, or how many repeated shots were read (those left out of the location included).
    pub shots: usize,
    /// Largest distance (mm) of a shot in the location to `point`; 0 for a single shot.
    pub spread_mm: f64,
}

/// The measurements of a campaign, in file order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Measurements {
    /// Name of the file (or text) they came from, for messages.
    pub source: String,
    /// The measurements.
    pub rows: Vec<Measurement>,
    /// Repeated shots far from their siblings, in row order (empty when no target was shot
    /// more than once, or none is off).
    pub repeat_outliers: Vec<RepeatOutlier>,
    /// The noise estimate (mm per coordinate) repeated shots were judged by; None when no
    /// target was shot more than once.
    pub repeat_scale_mm: Option<f64>,
}

impl Measurements {
    /// Number of measurements.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there is no measurement.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The measured points (mm, tracker frame), in row order.
    pub fn points(&self) -> Vec<[f64; 3]> {
        self.rows.iter().map(|m| m.point).collect()
    }

    /// The joint readings (rad), in row order.
    pub fn joints(&self) -> Vec<Joints> {
        self.rows.iter().map(|m| m.joints).collect()
    }

    /// Row index of the first measurement with this id.
    pub fn index_of_id(&self, id: &str) -> Option<usize> {
        self.rows.iter().position(|m| m.id.as_deref() == Some(id))
    }

    /// The largest shot spread (mm) over all rows; 0 when nothing was averaged.
    pub fn max_spread_mm(&self) -> f64 {
        self.rows.iter().map(|m| m.spread_mm).fold(0.0, f64::max)
    }

    /// How many rows were averaged from more than one shot.
    pub fn repeated_targets(&self) -> usize {
        self.rows.iter().filter(|m| m.shots > 1).count()
    }
}

/// Which columns hold what.
///
/// With a header (`CsvFormat::header == true`) every entry is a column name, matched after
/// trimming and ignoring ASCII case; columns may come in any order and columns not named here
/// are ignored. The `id` column is optional: when the header has no such column the rows have
/// no id.
///
/// Without a header every entry must be a 0-based cell position written in decimal (`"3"`), as
/// built by [`ColumnMap::positions`]; a configured `id` position is then required in every row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColumnMap {
    /// The four joint readings q0..q3.
    pub q: [String; 4],
    /// X of B'0.
    pub x: String,
    /// Y of B'0.
    pub y: String,
    /// Z of B'0.
    pub z: String,
    /// The pose or target name.
    pub id: Option<String>,
}

impl Default for ColumnMap {
    /// `q0`, `q1`, `q2`, `q3`, `x`, `y`, `z` and the optional `id`.
    fn default() -> Self {
        Self {
            q: ["q0", "q1", "q2", "q3"].map(String::from),
            x: "x".into(),
            y: "y".into(),
            z: "z".into(),
            id: Some("id".into()),
        }
    }
}

impl ColumnMap {
    /// A map by 0-based cell positions, for files without a header.
    pub fn positions(q: [usize; 4], x: usize, y: usize, z: usize, id: Option<usize>) -> Self {
        Self {
            q: q.map(|i| i.to_string()),
            x: x.to_string(),
            y: y.to_string(),
            z: z.to_string(),
            id: id.map(|i| i.to_string()),
        }
    }
}

/// How a measurement table is written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CsvFormat {
    /// What separates the cells.
    pub delimiter: Delimiter,
    /// Lines whose first non-blank characters are this prefix (e.g. `#` or `//`) are skipped,
    /// anywhere in the file. Only whole lines: there are no end-of-line comments.
    pub comment: Option<String>,
    /// Numbers use `,` as the decimal separator (then a `.` in a number is an error). Refused
    /// with [`Delimiter::Comma`].
    pub decimal_comma: bool,
    /// The first non-blank, non-comment line names the columns.
    pub header: bool,
    /// Which columns hold what (names, or positions when there is no header).
    pub columns: ColumnMap,
    /// Unit of x, y, z.
    pub length_unit: LengthUnit,
    /// Unit of q0..q3.
    pub angle_unit: AngleUnit,
    /// Rows with the same id are combined into one measurement (at the place of the first):
    /// their robust location, with the shots far from their siblings flagged in
    /// [`Measurements::repeat_outliers`] and the spread of the others kept. Their joint readings must agree within
    /// [`super::REPEAT_JOINT_TOLERANCE_RAD`], otherwise it is an error naming both lines. Rows
    /// without an id are never merged. When false, every row is a measurement of its own.
    pub average_repeated_shots: bool,
}

impl Default for CsvFormat {
    /// Comma-separated, `#` comments, decimal point, a header with the default [`ColumnMap`],
    /// mm and degrees, no averaging: the format of `fixtures/campaign_a/points.csv`.
    fn default() -> Self {
        Self {
            delimiter: Delimiter::Comma,
            comment: Some("#".into()),
            decimal_comma: false,
            header: true,
            columns: ColumnMap::default(),
            length_unit: LengthUnit::Millimetre,
            angle_unit: AngleUnit::Degree,
            average_repeated_shots: false,
        }
    }
}

/// Reads a measurement table from a file; see [`parse_measurements`].
pub fn read_measurements(path: &Path, format: &CsvFormat) -> Result<Measurements, IdentifyError> {
    let text = table::read_text(path)?;
    parse_measurements(&text, &path.display().to_string(), format)
}

/// Parses a measurement table; `source` names it in messages and in [`Measurements::source`].
///
/// Errors (all naming `source`, and the 1-based line and the column where there is one): a bad
/// format setting, an empty file or a file without data rows, a missing column (listing the
/// columns found), a short row, a cell that is not a finite number (naming the column and the
/// cell text), a row longer than the header with non-empty extra cells, a quoted cell not
/// closed on its line, and, when averaging, repeated shots whose joints differ.
pub fn parse_measurements(
    text: &str,
    source: &str,
    format: &CsvFormat,
) -> Result<Measurements, IdentifyError> {
    table::check_dialect(
        format.delimiter,
        format.comment.as_deref(),
        format.decimal_comma,
        source,
    )?;
    let records = table::records(text, source, format.delimiter, format.comment.as_deref())?;
    let Some(first) = records.first() else {
        return Err(table::parse_error(
            source,
            table::last_line(text),
            None,
            "no data: the file is empty or holds only comments".into(),
        ));
    };
    let (layout, data) = if format.header {
        (
            Layout::from_header(first, source, &format.columns)?,
            &records[1..],
        )
    } else {
        (
            Layout::from_positions(source, &format.columns)?,
            &records[..],
        )
    };
    if data.is_empty() {
        return Err(table::parse_error(
            source,
            first.line,
            None,
            "no data rows after the header".into(),
        ));
    }

    let mut rows = Vec::with_capacity(data.len());
    for record in data {
        if format.header {
            Header::new(first, source).check_row(record)?;
        }
        rows.push(layout.measurement(record, source, format)?);
    }
    let mut repeat_outliers = Vec::new();
    let mut repeat_scale_mm = None;
    if format.average_repeated_shots {
        let repeats = average_repeats(rows, layout.q.each_ref().map(|c| c.index), source)?;
        rows = repeats.rows;
        repeat_outliers = repeats.outliers;
        repeat_scale_mm = repeats.scale_mm;
    }
    Ok(Measurements {
        source: source.to_string(),
        rows,
        repeat_outliers,
        repeat_scale_mm,
    })
}

/// Where the values of a row are.
struct Layout {
    q: [Column; 4],
    xyz: [Column; 3],
    id: Option<Column>,
}

impl Layout {
    fn from_header(record: &Record, source: &str, map: &ColumnMap) -> Result<Self, IdentifyError> {
        let header = Header::new(record, source);
        let q = [
            header.require(&map.q[0])?,
            header.require(&map.q[1])?,
            header.require(&map.q[2])?,
            header.require(&map.q[3])?,
        ];
        let xyz = [
            header.require(&map.x)?,
            header.require(&map.y)?,
            header.require(&map.z)?,
        ];
        let id = match &map.id {
            Some(name) => header.find(name)?,
            None => None,
        };
        let layout = Self { q, xyz, id };
        layout.check_distinct(source, header.line())?;
        Ok(layout)
    }

    fn from_positions(source: &str, map: &ColumnMap) -> Result<Self, IdentifyError> {
        let position = |role: &str, text: &str| -> Result<Column, IdentifyError> {
            let index: usize = text
                .trim()
                .parse()
                .map_err(|_| IdentifyError::NotAPosition {
                    path: source.to_string(),
                    role: role.to_string(),
                    text: text.to_string(),
                })?;
            Ok(Column {
                index,
                label: format!("column {index} ({role})"),
            })
        };
        let layout = Self {
            q: [
                position("q0", &map.q[0])?,
                position("q1", &map.q[1])?,
                position("q2", &map.q[2])?,
                position("q3", &map.q[3])?,
            ],
            xyz: [
                position("x", &map.x)?,
                position("y", &map.y)?,
                position("z", &map.z)?,
            ],
            id: map.id.as_deref().map(|p| position("id", p)).transpose()?,
        };
        layout.check_distinct(source, 1)?;
        Ok(layout)
    }

    fn check_distinct(&self, source: &str, line: usize) -> Result<(), IdentifyError> {
        let mut roles: Vec<(&str, &Column)> = vec![
            ("q0", &self.q[0]),
            ("q1", &self.q[1]),
            ("q2", &self.q[2]),
            ("q3", &self.q[3]),
            ("x", &self.xyz[0]),
            ("y", &self.xyz[1]),
            ("z", &self.xyz[2]),
        ];
        if let Some(id) = &self.id {
            roles.push(("id", id));
        }
        table::check_distinct(&roles, source, line)
    }

    fn measurement(
        &self,
        record: &Record,
        source: &str,
        format: &CsvFormat,
    ) -> Result<Measurement, IdentifyError> {
        let mut q = [0.0; 4];
        for k in 0..4 {
            let column = &self.q[k];
            let text = table::cell(record, column, source)?;
            let value = table::number(text, format.decimal_comma, column, source, record.line)?;
            q[k] = format.angle_unit.to_rad(value);
        }
        let mut point = [0.0; 3];
        for k in 0..3 {
            let column = &self.xyz[k];
            point[k] = table::length_mm(
                table::cell(record, column, source)?,
                format.decimal_comma,
                format.length_unit,
                column,
                source,
                record.line,
            )?;
        }
        let id = match &self.id {
            Some(column) => {
                let text = table::cell(record, column, source)?;
                (!text.is_empty()).then(|| text.to_string())
            }
            None => None,
        };
        Ok(Measurement {
            id,
            joints: Joints(q),
            point,
            line: record.line,
            shots: 1,
            spread_mm: 0.0,
        })
    }
}

/// Merges the rows sharing an id, at the place of the first one, with the robust location of
/// their shots and the shots far from their siblings (see `shots.rs`); `q_cells` are the
/// cells of the joint readings, for the errors.
fn average_repeats(
    rows: Vec<Measurement>,
    q_cells: [usize; 4],
    source: &str,
) -> Result<Repeats, IdentifyError> {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut group_of: HashMap<&str, usize> = HashMap::new();
    for (i, row) in rows.iter().enumerate() {
        match row.id.as_deref() {
            Some(id) => match group_of.get(id) {
                Some(&g) => groups[g].push(i),
                None => {
                    group_of.insert(id, groups.len());
                    groups.push(vec![i]);
                }
            },
            None => groups.push(vec![i]),
        }
    }
    let shot = |i: usize| Shot {
        line: rows[i].line,
        joints: &rows[i].joints,
    };
    let mut joints = Vec::with_capacity(groups.len());
    for group in &groups {
        let head = group[0];
        let others: Vec<Shot<'_>> = group[1..].iter().map(|&i| shot(i)).collect();
        joints.push(if others.is_empty() {
            rows[head].joints
        } else {
            mean_joints(
                rows[head].id.as_deref().unwrap_or_default(),
                &shot(head),
                &others,
                q_cells,
                source,
            )?
        });
    }
    let repeated: Vec<usize> = (0..groups.len()).filter(|&g| groups[g].len() > 1).collect();
    let points: Vec<Vec<[f64; 3]>> = repeated
        .iter()
        .map(|&g| groups[g].iter().map(|&i| rows[i].point).collect())
        .collect();
    let targets: Vec<&[[f64; 3]]> = points.iter().map(Vec::as_slice).collect();
    let combined = combine_shots(&targets, REPEAT_OUTLIER_THRESHOLD);
    let mut location_of: HashMap<usize, Location> = HashMap::new();
    for (&g, location) in repeated.iter().zip(combined.locations) {
        let group = &groups[g];
        let Some(location) = location else {
            return Err(table::parse_error(
                source,
                rows[group[0]].line,
                None,
                format!(
                    "the shots of id `{}` (lines {}) are too far apart to be averaged: their \
                     mean or spread is not a finite number of mm",
                    rows[group[0]].id.as_deref().unwrap_or_default(),
                    group
                        .iter()
                        .map(|&i| rows[i].line.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        };
        location_of.insert(g, location);
    }
    let mut out = Vec::with_capacity(groups.len());
    let mut outliers = Vec::new();
    for (g, group) in groups.iter().enumerate() {
        let first = &rows[group[0]];
        let Some(location) = location_of.remove(&g) else {
            out.push(first.clone());
            continue;
        };
        let id = first.id.clone().unwrap_or_default();
        outliers.extend(location.flagged.iter().map(
            |&(shot, distance_mm, statistic, left_out)| RepeatOutlier {
                row: out.len(),
                id: id.clone(),
                line: rows[group[shot]].line,
                distance_mm,
                statistic,
                left_out,
            },
        ));
        out.push(Measurement {
            id: first.id.clone(),
            joints: joints[g],
            point: location.point,
            line: first.line,
            shots: group.len(),
            spread_mm: location.spread_mm,
        });
    }
    Ok(Repeats {
        rows: out,
        outliers,
        scale_mm: combined.scale_mm,
    })
}

/// The rows of a table after its repeated shots are combined.
struct Repeats {
    rows: Vec<Measurement>,
    outliers: Vec<RepeatOutlier>,
    scale_mm: Option<f64>,
}
