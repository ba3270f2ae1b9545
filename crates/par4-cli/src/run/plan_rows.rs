//! An identify job with `plan = ...`: the measured rows matched to the rows of a plan's
//! `joints.csv`, so that the pairs are the plan's and the rows the plan asked for but nobody
//! measured (or measured but the plan never asked for) are named.
//!
//! A measured row matches the plan row whose joints are nearest to its joint readings, when
//! no joint differs by more than the tolerance (`plan_tolerance_deg`); two measured rows
//! matching one plan row is an input error. The measurements keep their file order and row
//! numbers; the pairs join the measured rows of the plan's pairs: with `pairs =
//! "consecutive"` plan rows 2k and 2k+1, so a missing plan row loses exactly its pair and
//! shifts no other; with `pairs = "all"` every two measured rows of the plan. A measured row
//! that matches no plan row is in no pair.

use std::path::Path;

use anyhow::{Context as _, anyhow, bail};
use par4_identify::Measurements as Data;
use par4_model::Joints;
use serde_json::{Value, json};

use crate::job::Pairs;

/// The matching of a measured campaign to a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanMatch {
    /// The plan file.
    pub plan_label: String,
    /// Rows of the plan.
    pub plan_rows: usize,
    /// The tolerance on every joint (deg).
    pub tolerance_deg: f64,
    /// Per measured row (0-based, file order): its plan row (0-based), if it matches one.
    pub plan_row_of: Vec<Option<usize>>,
    /// Plan rows (0-based) no measured row matches, with their joints (rad).
    pub missing: Vec<(usize, Joints)>,
    /// Measured rows (0-based) that match no plan row, with their id if the file has one.
    pub unplanned: Vec<(usize, Option<String>, Joints)>,
    /// The pairs of measured rows, from the plan's pairs.
    pub pairs: Vec<(usize, usize)>,
}

/// Reads a plan's `joints.csv`: a header line, then q0..q3 (deg) per row. Lines that are
/// empty or start with `#` are skipped.
pub fn read_plan_joints(path: &Path) -> anyhow::Result<Vec<Joints>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_plan_joints(&text, &path.display().to_string())
}

/// [`read_plan_joints`] of a text, `label` naming it in messages.
pub fn parse_plan_joints(text: &str, label: &str) -> anyhow::Result<Vec<Joints>> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(k, l)| (k + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let Some((header_line, header)) = lines.next() else {
        bail!("{label}: the plan holds no line (expected a header q0,q1,q2,q3 and rows)");
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let columns: Vec<usize> = ["q0", "q1", "q2", "q3"]
        .iter()
        .map(|q| {
            names.iter().position(|n| n == q).ok_or_else(|| {
                anyhow!(
                    "{label}:{header_line}: the plan's header has no column `{q}` (found {})",
                    names.join(",")
                )
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let mut rows = Vec::new();
    for (line, text) in lines {
        let cells: Vec<&str> = text.split(',').map(str::trim).collect();
        let mut q = [0.0; 4];
        for (slot, &c) in q.iter_mut().zip(&columns) {
            let cell = cells.get(c).copied().unwrap_or("");
            let value: f64 = cell.parse().map_err(|_| {
                anyhow!(
                    "{label}:{line}: `{cell}` in column {} is not a number of degrees",
                    c + 1
                )
            })?;
            if !value.is_finite() {
                bail!("{label}:{line}: `{cell}` is not a finite angle");
            }
            *slot = value.to_radians();
        }
        rows.push(Joints(q));
    }
    if rows.is_empty() {
        bail!("{label}: the plan has a header but no row");
    }
    Ok(rows)
}

/// The largest joint difference (rad).
fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    a.0.iter()
        .zip(&b.0)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Matches the rows of `data` to `plan` (see the module documentation) and pairs them by
/// `pairs` (`Pairs::File` is refused when the job is read).
pub fn match_plan(
    plan: &[Joints],
    plan_label: &str,
    data: &Data,
    pairs: &Pairs,
    tolerance_deg: f64,
) -> anyhow::Result<PlanMatch> {
    let tolerance = tolerance_deg.to_radians();
    // Plan rows sorted by q0: a measured row's candidates lie in a window of q0.
    let mut by_q0: Vec<usize> = (0..plan.len()).collect();
    by_q0.sort_by(|&a, &b| plan[a].0[0].total_cmp(&plan[b].0[0]));
    let mut measured_of: Vec<Option<usize>> = vec![None; plan.len()];
    let mut plan_row_of = Vec::with_capacity(data.len());
    let mut unplanned = Vec::new();
    for (i, row) in data.rows.iter().enumerate() {
        let q0 = row.joints.0[0];
        let start = by_q0.partition_point(|&k| plan[k].0[0] < q0 - tolerance);
        let nearest = by_q0[start..]
            .iter()
            .take_while(|&&k| plan[k].0[0] <= q0 + tolerance)
            .map(|&k| (k, joint_distance(&plan[k], &row.joints)))
            .filter(|&(_, d)| d <= tolerance)
            .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        match nearest {
            Some((k, _)) => {
                if let Some(other) = measured_of[k] {
                    bail!(
                        "{}: measured rows {} and {} both match plan row {} of {plan_label} \
                         (joints within {tolerance_deg} deg): measure each planned row once, or \
                         average repeated shots (`average_repeated_shots = true`)",
                        data.source,
                        other + 1,
                        i + 1,
                        k + 1
                    );
                }
                measured_of[k] = Some(i);
                plan_row_of.push(Some(k));
            }
            None => {
                plan_row_of.push(None);
                unplanned.push((i, row.id.clone(), row.joints));
            }
        }
    }
    let missing = measured_of
        .iter()
        .enumerate()
        .filter(|(_, m)| m.is_none())
        .map(|(k, _)| (k, plan[k]))
        .collect();
    let pairs = match pairs {
        Pairs::Consecutive => {
            if plan.len() % 2 == 1 {
                bail!(
                    "{plan_label}: {} plan rows cannot pair consecutively (rows 2k and 2k+1): \
                     the plan was not made with `pairs = \"consecutive\"`",
                    plan.len()
                );
            }
            (0..plan.len() / 2)
                .filter_map(|k| Some((measured_of[2 * k]?, measured_of[2 * k + 1]?)))
                .collect()
        }
        Pairs::All => {
            let mut rows: Vec<usize> = measured_of.iter().flatten().copied().collect();
            rows.sort_unstable();
            rows.iter()
                .enumerate()
                .flat_map(|(n, &a)| rows[n + 1..].iter().map(move |&b| (a, b)))
                .collect()
        }
        Pairs::File(path) => bail!(
            "`plan` and `pairs_file` ({}) both give the pairs",
            path.display()
        ),
    };
    Ok(PlanMatch {
        plan_label: plan_label.to_owned(),
        plan_rows: plan.len(),
        tolerance_deg,
        plan_row_of,
        missing,
        unplanned,
        pairs,
    })
}

fn degrees(q: &Joints) -> [f64; 4] {
    q.0.map(f64::to_degrees)
}

fn joints_text(q: &Joints) -> String {
    let d = degrees(q);
    format!("({:.4}, {:.4}, {:.4}, {:.4}) deg", d[0], d[1], d[2], d[3])
}

impl PlanMatch {
    /// One warning per plan row not measured and per measured row not in the plan.
    pub fn warn(&self) {
        for (k, q) in &self.missing {
            tracing::warn!(
                "plan row {} of {} (joints {}) has no measurement: its pairs are left out",
                k + 1,
                self.plan_label,
                joints_text(q)
            );
        }
        for (i, id, q) in &self.unplanned {
            tracing::warn!(
                "measured row {}{} (joints {}) matches no row of {} within {} deg: it is in no pair",
                i + 1,
                id.as_ref().map_or(String::new(), |id| format!(" ({id})")),
                joints_text(q),
                self.plan_label,
                self.tolerance_deg
            );
        }
    }

    /// The `plan` entries of summary.json (rows counted from 1).
    pub fn summary_json(&self) -> Value {
        json!({
            "file": self.plan_label,
            "rows": self.plan_rows,
            "tolerance_deg": self.tolerance_deg,
            "rows_matched": self.plan_row_of.iter().flatten().count(),
            "plan_rows_missing": self.missing.iter().map(|(k, q)| json!({
                "plan_row": k + 1,
                "q_deg": degrees(q),
            })).collect::<Vec<_>>(),
            "measured_rows_not_in_plan": self.unplanned.iter().map(|(i, id, q)| json!({
                "row": i + 1,
                "id": id,
                "q_deg": degrees(q),
            })).collect::<Vec<_>>(),
            "plan_row_of_measured_row": self.plan_row_of.iter().map(|k| k.map(|k| k + 1)).collect::<Vec<_>>(),
        })
    }

    /// The report's section on the plan.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "The measured rows were matched to the {} rows of `{}` by their joints (every joint \
             within {} deg); the pairs are the plan's. {} plan rows were measured.\n",
            self.plan_rows,
            self.plan_label,
            self.tolerance_deg,
            self.plan_row_of.iter().flatten().count()
        );
        if self.missing.is_empty() {
            s.push_str("\nEvery plan row has a measurement.\n");
        } else {
            s.push_str(&format!(
                "\n{} plan rows have no measurement (their pairs are left out):\n\n\
                 | plan row | q0..q3 (deg) |\n| ---: | --- |\n",
                self.missing.len()
            ));
            for (k, q) in &self.missing {
                let d = degrees(q);
                s.push_str(&format!(
                    "| {} | {:.4}, {:.4}, {:.4}, {:.4} |\n",
                    k + 1,
                    d[0],
                    d[1],
                    d[2],
                    d[3]
                ));
            }
        }
        if self.unplanned.is_empty() {
            s.push_str("\nEvery measured row is in the plan.\n");
        } else {
            s.push_str(&format!(
                "\n{} measured rows match no plan row (they are in no pair):\n\n\
                 | measured row | id | q0..q3 (deg) |\n| ---: | --- | --- |\n",
                self.unplanned.len()
            ));
            for (i, id, q) in &self.unplanned {
                let d = degrees(q);
                s.push_str(&format!(
                    "| {} | {} | {:.4}, {:.4}, {:.4}, {:.4} |\n",
                    i + 1,
                    id.as_deref().unwrap_or(""),
                    d[0],
                    d[1],
                    d[2],
                    d[3]
                ));
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use par4_identify::Measurement;

    fn data(joints: &[[f64; 4]]) -> Data {
        Data {
            source: "measured.csv".to_owned(),
            rows: joints
                .iter()
                .enumerate()
                .map(|(k, q)| Measurement {
                    id: None,
                    joints: Joints(q.map(f64::to_radians)),
                    point: [0.0; 3],
                    line: k + 2,
                    shots: 1,
                    spread_mm: 0.0,
                })
                .collect(),
            repeat_outliers: Vec::new(),
            repeat_scale_mm: None,
        }
    }

    fn plan_of(rows: &[[f64; 4]]) -> Vec<Joints> {
        rows.iter()
            .map(|q| Joints(q.map(f64::to_radians)))
            .collect()
    }

    #[test]
    fn a_missing_plan_row_loses_its_pair_and_shifts_no_other() {
        let plan = plan_of(&[
            [0.0, 1.0, 2.0, 3.0],
            [10.0, 1.0, 2.0, 3.0],
            [20.0, 1.0, 2.0, 3.0],
            [30.0, 1.0, 2.0, 3.0],
            [40.0, 1.0, 2.0, 3.0],
            [-40.0, 1.0, 2.0, 3.0],
        ]);
        // Plan rows 6, 4, 1, 2, 5 measured in this order (row 3 missing), and one row the plan
        // does not hold; the readings differ from the commands by less than the tolerance.
        let measured = data(&[
            [-40.0, 1.0, 2.0, 3.0005],
            [30.0, 1.0, 2.0, 3.0],
            [0.0005, 1.0, 2.0, 3.0],
            [10.0, 1.0, 2.0, 3.0],
            [5.0, 5.0, 5.0, 5.0],
            [40.0, 1.0, 2.0, 3.0],
        ]);
        let m = match_plan(&plan, "plan.csv", &measured, &Pairs::Consecutive, 0.01).unwrap();
        assert_eq!(
            m.plan_row_of,
            [Some(5), Some(3), Some(0), Some(1), None, Some(4)]
        );
        assert_eq!(m.missing, [(2, plan[2])]);
        assert_eq!(m.unplanned.len(), 1);
        assert_eq!(m.unplanned[0].0, 4);
        // Plan pairs (1, 2) -> measured (3, 4) and (5, 6) -> (6, 1); (3, 4) is lost.
        assert_eq!(m.pairs, [(2, 3), (5, 0)]);
        let all = match_plan(&plan, "plan.csv", &measured, &Pairs::All, 0.01).unwrap();
        assert_eq!(all.pairs.len(), 10);
        assert!(all.pairs.iter().all(|&(a, b)| a != 4 && b != 4 && a < b));
        let md = m.markdown();
        assert!(
            md.contains("| 3 | 20.0000, 1.0000, 2.0000, 3.0000 |"),
            "{md}"
        );
        let json = m.summary_json();
        assert_eq!(json["plan_rows_missing"][0]["plan_row"], 3);
        assert_eq!(json["measured_rows_not_in_plan"][0]["row"], 5);
    }

    #[test]
    fn outside_the_tolerance_a_row_is_not_in_the_plan_and_a_duplicate_is_refused() {
        let plan = plan_of(&[[0.0, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.0]]);
        let m = match_plan(
            &plan,
            "plan.csv",
            &data(&[[0.02, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.0]]),
            &Pairs::Consecutive,
            0.01,
        )
        .unwrap();
        assert_eq!(m.plan_row_of, [None, Some(1)]);
        assert!(m.pairs.is_empty());
        let e = match_plan(
            &plan,
            "plan.csv",
            &data(&[[10.0, 0.0, 0.0, 0.0], [10.001, 0.0, 0.0, 0.0]]),
            &Pairs::Consecutive,
            0.01,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("measured rows 1 and 2 both match plan row 2"),
            "{e}"
        );
    }

    #[test]
    fn a_bad_plan_file_is_an_error_naming_its_line() {
        for (text, expected) in [
            ("", "holds no line"),
            ("q0,q1,q2\n1,2,3\n", "no column `q3`"),
            ("q0,q1,q2,q3\n", "no row"),
            ("q0,q1,q2,q3\n1,2,x,4\n", "plan.csv:2: `x` in column 3"),
            ("q0,q1,q2,q3\n1,2,3\n", "plan.csv:2: `` in column 4"),
            (
                "q0,q1,q2,q3\n1,2,3,inf\n",
                "plan.csv:2: `inf` is not a finite angle",
            ),
        ] {
            let e = parse_plan_joints(text, "plan.csv").unwrap_err().to_string();
            assert!(e.contains(expected), "{text:?}: {e}");
        }
        let rows = parse_plan_joints("# plan\nq0,q1,q2,q3\n1,2,3,4\n\n5,6,7,8\n", "p").unwrap();
        assert_eq!(rows.len(), 2);
        assert!((rows[1].0[3] - 8.0_f64.to_radians()).abs() < 1e-15);
    }
}
