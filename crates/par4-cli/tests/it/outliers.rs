//! Bad shots through `par4 run`: the default job leaves them out and says so on the terminal,
//! in summary.json, residuals.csv and the reports; `report` and `keep`; too many bad shots
//! exit with 2 naming the worst.

use std::fs;
use std::path::Path;

use crate::common::{fixtures, par4_in};

/// Rows (0-based) of campaign_a moved by a gross error, and the move (mm).
const BAD: [(usize, [f64; 3]); 4] = [
    (7, [1.2, -0.9, 0.8]),
    (30, [-2.0, 0.5, 1.5]),
    (61, [0.3, 2.2, -0.4]),
    (98, [-1.1, -1.3, -1.9]),
];

/// campaign_a with the points of `bad` moved, written into `dir/points.csv`, with the nominal
/// and a job of `pairs` and `extra` lines.
fn spoiled_job(dir: &Path, bad: &[(usize, [f64; 3])], pairs: &str, extra: &str) {
    let text = fs::read_to_string(fixtures("campaign_a").join("points.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    for &(row, offset) in bad {
        let line = &mut lines[row + 1];
        let mut cells: Vec<f64> = line.split(',').map(|c| c.parse().unwrap()).collect();
        for c in 0..3 {
            cells[4 + c] += offset[c];
        }
        *line = cells
            .iter()
            .map(|v| format!("{v}"))
            .collect::<Vec<_>>()
            .join(",");
    }
    fs::write(dir.join("points.csv"), lines.join("\n") + "\n").unwrap();
    fs::copy(
        fixtures("").join("par4_nominal.toml"),
        dir.join("nominal.toml"),
    )
    .unwrap();
    fs::write(
        dir.join("job.toml"),
        format!(
            "kind = \"identify\"\nnominal = \"nominal.toml\"\nmeasurements = \"points.csv\"\npairs = \"{pairs}\"\n{extra}"
        ),
    )
    .unwrap();
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(dir.join("job/summary.json")).unwrap()).unwrap()
}

#[test]
fn the_default_job_leaves_the_bad_shots_out_and_says_so() {
    for pairs in ["consecutive", "all"] {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        spoiled_job(dir, &BAD, pairs, "");
        let run = par4_in(dir, &["run", "job.toml"]);
        assert_eq!(run.code, Some(0), "{pairs}: {}", run.stderr);
        let s = summary(dir);
        let outliers = s["outliers"].as_array().unwrap();
        let rows: Vec<u64> = outliers
            .iter()
            .map(|o| o["row"].as_u64().unwrap())
            .collect();
        for (row, offset) in BAD {
            let one_based = row as u64 + 1;
            assert!(
                rows.contains(&one_based),
                "{pairs}: row {one_based} not in {rows:?}"
            );
            let o = outliers.iter().find(|o| o["row"] == one_based).unwrap();
            assert_eq!(o["action"], "excluded");
            assert!(o["id"].is_null());
            // The offset is the gross error, to within what the fit absorbs.
            let size =
                (offset[0] * offset[0] + offset[1] * offset[1] + offset[2] * offset[2]).sqrt();
            let found = o["offset_mm"].as_f64().unwrap();
            assert!(
                (found - size).abs() < 0.1 * size,
                "{pairs}: row {one_based}: {found} vs {size}"
            );
            assert!(
                o["statistic"].as_f64().unwrap() > s["outlier_test"]["threshold"].as_f64().unwrap()
            );
            // One warning line per shot, with its row and how far it is off.
            let line = format!("row {one_based}: bad shot, its measured point is {found:.3} mm");
            assert!(
                run.stderr.contains(&line),
                "{pairs}: no `{line}` in\n{}",
                run.stderr
            );
        }
        assert!(rows.len() <= BAD.len() + 1, "{pairs}: {rows:?}");
        assert_eq!(s["outlier_test"]["handling"], "exclude");
        let csv = fs::read_to_string(dir.join("job/residuals.csv")).unwrap();
        assert!(csv.lines().next().unwrap().ends_with(",status"));
        for (row, _) in BAD {
            let mark = format!("left out: row {} excluded as a bad shot", row + 1);
            assert!(csv.contains(&mark), "{pairs}: no `{mark}` in residuals.csv");
        }
        let report = fs::read_to_string(dir.join("job/report.md")).unwrap();
        assert!(
            report.contains("| row | id | statistic | offset (mm) | action |"),
            "{report}"
        );
        assert!(report.contains("shot_statistics.svg"));
        let svg = fs::read_to_string(dir.join("job/shot_statistics.svg")).unwrap();
        assert!(
            svg.contains("threshold 6"),
            "the figure draws the threshold"
        );
        let html = fs::read_to_string(dir.join("job/report.html")).unwrap();
        assert!(html.contains("Outlier statistic of every shot"));
    }
}

#[test]
fn report_lists_and_keep_does_not_test() {
    let scratch = tempfile::tempdir().unwrap();
    let dir = scratch.path();
    spoiled_job(dir, &BAD, "consecutive", "outliers = \"report\"\n");
    let run = par4_in(dir, &["run", "job.toml"]);
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let s = summary(dir);
    let outliers = s["outliers"].as_array().unwrap();
    assert!(outliers.len() >= BAD.len(), "{outliers:?}");
    assert!(outliers.iter().all(|o| o["action"] == "reported"));
    assert_eq!(s["distances"], 60);
    assert!(
        run.stderr
            .contains("kept in the fit (outliers = \"report\")"),
        "{}",
        run.stderr
    );

    let scratch = tempfile::tempdir().unwrap();
    let dir = scratch.path();
    spoiled_job(dir, &BAD, "consecutive", "outliers = \"keep\"\n");
    let run = par4_in(dir, &["run", "job.toml"]);
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let s = summary(dir);
    assert_eq!(s["outliers"], serde_json::json!([]));
    assert!(s["outlier_test"]["scale_mm"].is_null());
    assert!(!dir.join("job/shot_statistics.svg").exists());
}

#[test]
fn too_many_bad_shots_exit_with_2_naming_the_worst() {
    let scratch = tempfile::tempdir().unwrap();
    let dir = scratch.path();
    let bad: Vec<(usize, [f64; 3])> = (0..120)
        .filter(|k| k % 5 == 0 || k % 5 == 2)
        .map(|k| {
            let t = k as f64;
            (k, [2.0 * t.sin(), 2.0 * t.cos(), 1.0])
        })
        .collect();
    assert_eq!(bad.len(), 48);
    spoiled_job(dir, &bad, "all", "");
    let run = par4_in(dir, &["run", "job.toml"]);
    assert_eq!(run.code, Some(2), "{}", run.stderr);
    assert!(
        run.stderr
            .contains("more than 24 of the 120 shots (20%) fail the outlier test"),
        "{}",
        run.stderr
    );
    assert!(
        run.stderr.contains("the data or the model is wrong"),
        "{}",
        run.stderr
    );
    assert!(
        run.stderr.contains("and ") && run.stderr.contains(" more"),
        "{}",
        run.stderr
    );
    assert!(
        !dir.join("job").exists(),
        "a failed run left an output folder"
    );
}
