//! Numeric CSV tables whose columns are found by header name.
//!
//! Every error names the file and the 1-based line of the offending row, because these files
//! come from spreadsheets and tracker software and the user has to find the row to fix it.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context as _, anyhow, bail};

/// The finite values of `N` named columns, one entry per data row, with each row's line.
#[derive(Debug, Clone, PartialEq)]
pub struct Columns<const N: usize> {
    /// The file as the user named it, for messages.
    pub label: String,
    /// The 1-based line number of each row in the file.
    pub lines: Vec<u64>,
    /// The values of each row, in the order of the requested columns.
    pub rows: Vec<[f64; N]>,
}

impl<const N: usize> Columns<N> {
    /// `file:line` of row `index`, the prefix of every message about that row.
    pub fn at(&self, index: usize) -> String {
        match self.lines.get(index) {
            Some(line) => format!("{}:{line}", self.label),
            None => format!("{} (row {})", self.label, index + 1),
        }
    }
}

/// Reads the columns `names` (matched exactly against the trimmed header cells, in any order,
/// other columns ignored) from the CSV file `path`.
pub fn read_columns<const N: usize>(path: &Path, names: [&str; N]) -> anyhow::Result<Columns<N>> {
    let label = path.display().to_string();
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {label}"))?;
    parse_columns(&label, &bytes, names)
}

/// [`read_columns`] on text already in memory; `label` names it in messages.
pub fn parse_columns<const N: usize>(
    label: &str,
    bytes: &[u8],
    names: [&str; N],
) -> anyhow::Result<Columns<N>> {
    let lines = LineIndex::new(bytes);
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        // Short and long rows are reported by this module with the column involved, which
        // says more than the csv crate's generic length error.
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let header = reader
        .headers()
        .map_err(|e| csv_error(label, &lines, &e))?
        .clone();
    let header_line = lines.of(header.position());
    if header.iter().all(str::is_empty) {
        bail!(
            "{label}: no header line; expected a header naming the columns {}",
            list(&names)
        );
    }
    let mut fields = [0usize; N];
    for (slot, name) in fields.iter_mut().zip(names) {
        let mut found = header.iter().enumerate().filter(|(_, h)| *h == name);
        let Some((index, _)) = found.next() else {
            bail!(
                "{label}:{header_line}: missing column `{name}` (found: {})",
                header.iter().collect::<Vec<_>>().join(", ")
            );
        };
        if let Some((again, _)) = found.next() {
            bail!(
                "{label}:{header_line}: column `{name}` appears twice (fields {} and {})",
                index + 1,
                again + 1
            );
        }
        *slot = index;
    }

    let mut columns = Columns {
        label: label.to_owned(),
        lines: Vec::new(),
        rows: Vec::new(),
    };
    for record in reader.records() {
        let record = record.map_err(|e| csv_error(label, &lines, &e))?;
        let line = lines.of(record.position());
        if record.iter().all(str::is_empty) {
            continue;
        }
        if record.len() > header.len() {
            bail!(
                "{label}:{line}: row has {} fields but the header has {}",
                record.len(),
                header.len()
            );
        }
        let mut row = [0.0; N];
        for ((value, &field), name) in row.iter_mut().zip(&fields).zip(names) {
            let Some(cell) = record.get(field) else {
                bail!(
                    "{label}:{line}: short row: {} fields, but column `{name}` is field {} of the header",
                    record.len(),
                    field + 1
                );
            };
            *value = parse_cell(cell)
                .map_err(|why| anyhow!("{label}:{line}: column `{name}`: {why}"))?;
        }
        columns.lines.push(line);
        columns.rows.push(row);
    }
    Ok(columns)
}

/// A finite number, or why the cell is not one.
fn parse_cell(cell: &str) -> Result<f64, String> {
    if cell.is_empty() {
        return Err("empty cell".to_owned());
    }
    match cell.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("{cell:?} is not a finite number")),
        Err(_) => Err(format!("{cell:?} is not a number")),
    }
}

/// Line numbers from byte offsets.
///
/// The csv crate's own line count skips blank lines, so it drifts from what an editor shows;
/// its byte offsets do not, but point before the blank lines that precede a record.
struct LineIndex<'a> {
    bytes: &'a [u8],
    /// Byte offset at which each line after the first starts.
    starts: Vec<usize>,
}

impl<'a> LineIndex<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        let mut starts = Vec::new();
        for (i, &b) in bytes.iter().enumerate() {
            // `\n`, `\r\n` and a lone `\r` each end a line, as for the csv reader.
            let ends_line = b == b'\n' || (b == b'\r' && bytes.get(i + 1) != Some(&b'\n'));
            if ends_line {
                starts.push(i + 1);
            }
        }
        Self { bytes, starts }
    }

    /// The 1-based line holding the start of a record (line 1 if the position is unknown).
    fn of(&self, position: Option<&csv::Position>) -> u64 {
        let mut byte = position.map_or(0, |p| usize::try_from(p.byte()).unwrap_or(usize::MAX));
        while matches!(self.bytes.get(byte), Some(b'\r' | b'\n')) {
            byte += 1;
        }
        let before = self.starts.partition_point(|&start| start <= byte);
        u64::try_from(before).map_or(u64::MAX, |n| n + 1)
    }
}

fn csv_error(label: &str, lines: &LineIndex<'_>, error: &csv::Error) -> anyhow::Error {
    let line = match error.kind() {
        csv::ErrorKind::Utf8 { pos: Some(pos), .. }
        | csv::ErrorKind::UnequalLengths { pos: Some(pos), .. } => Some(lines.of(Some(pos))),
        _ => error.position().map(|p| lines.of(Some(p))),
    };
    let message = match error.kind() {
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8 text".to_owned(),
        _ => error.to_string(),
    };
    match line {
        Some(line) => anyhow!("{label}:{line}: {message}"),
        None => anyhow!("{label}: {message}"),
    }
}

fn list(names: &[&str]) -> String {
    let mut out = String::new();
    for (i, name) in names.iter().enumerate() {
        let sep = if i == 0 { "" } else { ", " };
        let _ = write!(out, "{sep}`{name}`");
    }
    out
}

/// Appends one CSV row of numbers written with the shortest text that reads back to the same
/// double, so that no digit of the computation is lost in the file. (`Debug` rather than
/// `Display` so that tiny and huge values use an exponent instead of hundreds of zeros.)
pub fn push_row(out: &mut String, values: &[f64]) {
    for (i, v) in values.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let _ = write!(out, "{v:?}");
    }
    out.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    const XYZT: [&str; 4] = ["x", "y", "z", "theta"];

    fn parse(text: &str) -> anyhow::Result<Columns<4>> {
        parse_columns("poses.csv", text.as_bytes(), XYZT)
    }

    fn message(text: &str) -> String {
        format!("{:#}", parse(text).unwrap_err())
    }

    #[test]
    fn columns_are_found_by_name_in_any_order() {
        let c =
            parse("id, theta ,z,x,note,y\np1,15,-400,100,hello,-20\n\np2,0,-400,0,,-50\n").unwrap();
        assert_eq!(
            c.rows,
            vec![[100.0, -20.0, -400.0, 15.0], [0.0, -50.0, -400.0, 0.0]]
        );
        assert_eq!(c.lines, vec![2, 4]);
    }

    #[test]
    fn line_numbers_are_those_an_editor_shows() {
        // Blank lines, CRLF endings and a quoted cell spanning two lines.
        let text = "\r\nx,y,z,theta,note\r\n\r\n1,2,3,4,\"two\nlines\"\r\n\n\n5,6,oops,8,\r\n";
        let m = message(text);
        assert_eq!(m, "poses.csv:8: column `z`: \"oops\" is not a number");
        let c = parse("x,y,z,theta\n\n\n1,2,3,4\n").unwrap();
        assert_eq!(c.lines, vec![4]);
        assert_eq!(c.at(0), "poses.csv:4");
    }

    #[test]
    fn bad_cells_name_file_line_and_column() {
        let m = message("x,y,z,theta\n0,-50,-400,0\n1,2,abc,4\n");
        assert_eq!(m, "poses.csv:3: column `z`: \"abc\" is not a number");
        let m = message("x,y,z,theta\n1,NaN,3,4\n");
        assert_eq!(m, "poses.csv:2: column `y`: \"NaN\" is not a finite number");
        let m = message("x,y,z,theta\n1,2,3,-inf\n");
        assert!(m.starts_with("poses.csv:2: column `theta`"), "{m}");
        let m = message("x,y,z,theta\n1,2,,4\n");
        assert_eq!(m, "poses.csv:2: column `z`: empty cell");
    }

    #[test]
    fn missing_columns_short_and_long_rows_are_refused() {
        let m = message("x,y,theta\n1,2,3\n");
        assert_eq!(m, "poses.csv:1: missing column `z` (found: x, y, theta)");
        let m = message("x,y,z,theta\n1,2,3,4\n1,2,3\n");
        assert!(m.starts_with("poses.csv:3: short row: 3 fields"), "{m}");
        assert!(m.contains("`theta`"), "{m}");
        let m = message("x,y,z,theta\n1,2,3,4,5\n");
        assert_eq!(m, "poses.csv:2: row has 5 fields but the header has 4");
        let m = message("x,y,z,theta,x\n1,2,3,4,5\n");
        assert!(m.contains("column `x` appears twice"), "{m}");
        let m = message("");
        assert!(m.starts_with("poses.csv: no header line"), "{m}");
    }

    #[test]
    fn invalid_utf8_is_reported_with_its_line() {
        let bytes = b"x,y,z,theta\n1,2,3,4\n1,\xff,3,4\n";
        let m = format!("{:#}", parse_columns("p.csv", bytes, XYZT).unwrap_err());
        assert!(m.starts_with("p.csv:3:"), "{m}");
    }

    #[test]
    fn written_numbers_read_back_exactly() {
        let values = [0.1 + 0.2, -1e-300, 12345.678901234567, f64::MIN_POSITIVE];
        let mut out = String::new();
        push_row(&mut out, &values);
        let back: Vec<f64> = out.trim().split(',').map(|s| s.parse().unwrap()).collect();
        assert_eq!(back, values);
    }
}
