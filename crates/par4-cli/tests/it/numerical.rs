//! `par4 run` on input it accepts but cannot compute with: every kind of numerical failure
//! exits with 2 and says where (the row, the parameter or the stage), and the input errors
//! found on the same path still exit with 1.
//!
//! The data is campaign_a (`fixtures/campaign_a/points.csv`) with ids `P1`..`P120`: the ids
//! are 1-based like the rows the messages name, so a message that names "row 8 (`P8`)" has
//! both right. A broken row gets the joint readings -80 deg on every
//! axis, which the nominal geometry cannot assemble (`fixtures/bad/unassemblable_joints.csv`).

use std::fs;
use std::path::Path;

use crate::common::{Run, fixtures, par4_in};

const ROWS: usize = 120;
const BROKEN_JOINTS: &str = "-80,-80,-80,-80";

/// A scratch folder holding the nominal geometry, `points.csv` (campaign_a with ids, the
/// rows for which `broken` holds given unassemblable joints) and the job `job.toml` (the
/// given lines after `kind`, `nominal` and `measurements`).
fn scratch(broken: impl Fn(usize) -> bool, job: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    fs::copy(
        fixtures("par4_nominal.toml"),
        dir.path().join("par4_nominal.toml"),
    )
    .unwrap();
    let text = fs::read_to_string(fixtures("campaign_a").join("points.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("q0,q1,q2,q3,x,y,z"));
    let mut csv = String::from("id,q0,q1,q2,q3,x,y,z\n");
    let mut rows = 0;
    for (k, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells.len(), 7, "{line}");
        let joints = if broken(k) {
            BROKEN_JOINTS.to_owned()
        } else {
            cells[..4].join(",")
        };
        csv.push_str(&format!("P{},{joints},{}\n", k + 1, cells[4..].join(",")));
        rows += 1;
    }
    assert_eq!(rows, ROWS);
    fs::write(dir.path().join("points.csv"), csv).unwrap();
    write_job(dir.path(), "points.csv", job);
    dir
}

fn write_job(dir: &Path, measurements: &str, lines: &str) {
    let job = format!(
        "kind = \"identify\"\nnominal = \"par4_nominal.toml\"\nmeasurements = \"{measurements}\"\n{lines}\n"
    );
    fs::write(dir.join("job.toml"), job).unwrap();
}

fn run(dir: &Path) -> Run {
    par4_in(dir, &["run", "job.toml"])
}

/// The `error:` line of a failed run (its only line but for a multi-line message).
fn error_line(run: &Run) -> &str {
    run.stderr
        .lines()
        .find(|l| l.starts_with("error: "))
        .unwrap_or_else(|| panic!("no error line in:\n{}", run.stderr))
}

/// Exit code `code`, no panic, nothing on stdout, and a message that starts with the job.
fn assert_failed(run: &Run, code: i32) {
    assert_eq!(run.code, Some(code), "{}", run.stderr);
    assert!(!run.stderr.contains("panicked"), "{}", run.stderr);
    assert!(run.stdout.is_empty(), "{}", run.stdout);
    assert!(
        error_line(run).starts_with("error: job.toml: "),
        "{}",
        run.stderr
    );
}

/// A failure before the results are complete leaves no output folder.
fn assert_no_output(dir: &Path) {
    let mut names: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["job.toml", "par4_nominal.toml", "points.csv"]);
}

#[test]
fn a_rank_deficient_selection_is_refused_with_exit_2_naming_the_combinations() {
    let all: Vec<String> = ["xp", "yp", "zp", "alpha", "q_offset", "arm", "forearm"]
        .iter()
        .flat_map(|p| (0..4).map(move |i| format!("\"{p}{i}\"")))
        .chain(["\"h\"".to_owned()])
        .collect();
    assert_eq!(all.len(), 29);
    let dir = scratch(|_| false, &format!("parameters = [{}]", all.join(", ")));
    let refused = run(dir.path());
    assert_failed(&refused, 2);
    assert_eq!(
        error_line(&refused),
        "error: job.toml: rank-deficient parameter selection: rank 25 of 29; unidentifiable combinations:"
    );
    let combinations: Vec<&str> = refused
        .stderr
        .lines()
        .filter(|l| l.starts_with("  "))
        .collect();
    assert_eq!(combinations.len(), 29 - 25, "{}", refused.stderr);
    for (combination, meaning) in [
        ("xp0 + xp1 + xp2 + xp3", "translation along x0"),
        ("yp0 + yp1 + yp2 + yp3", "translation along y0"),
        ("zp0 + zp1 + zp2 + zp3", "translation along z0"),
    ] {
        assert!(
            combinations
                .iter()
                .any(|l| l.trim_start().starts_with(combination) && l.contains(meaning)),
            "{combination}: {}",
            refused.stderr
        );
    }
    assert!(
        combinations
            .iter()
            .any(|l| l.contains("alpha0") && l.contains("rotation about z0")),
        "{}",
        refused.stderr
    );
    assert_no_output(dir.path());

    // True: fixing one parameter of each combination (xp0, yp0, zp0, alpha0) leaves 25 that
    // the same data identifies, at full rank.
    let kept: Vec<&String> = all
        .iter()
        .filter(|p| !["\"xp0\"", "\"yp0\"", "\"zp0\"", "\"alpha0\""].contains(&p.as_str()))
        .collect();
    let kept: Vec<&str> = kept.iter().map(|p| p.as_str()).collect();
    write_job(
        dir.path(),
        "points.csv",
        &format!("parameters = [{}]", kept.join(", ")),
    );
    let solved = run(dir.path());
    assert_eq!(solved.code, Some(0), "{}", solved.stderr);
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.path().join("job/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["parameters"], 25);
    assert_eq!(summary["identifiability_at_nominal"]["rank"], 25);
}

#[test]
fn a_solve_that_does_not_converge_exits_2_and_writes_params_not_converged() {
    for (mode, solve) in [
        ("distances", "the distance solve"),
        ("positions", "the position solve"),
        ("ikm", "the solve of the inverse formulation"),
    ] {
        let dir = scratch(
            |_| false,
            &format!("mode = \"{mode}\"\n[solver]\nmax_iterations = 1"),
        );
        let run = run(dir.path());
        assert_failed(&run, 2);
        let out = dir.path().join("job");
        assert_eq!(
            error_line(&run),
            format!(
                "error: job.toml: {solve} did not converge after 1 iterations (maximum number of iterations reached); results written with params.not-converged.toml (in {})",
                out.canonicalize().unwrap().display()
            ),
            "{mode}"
        );
        // The report is there, but nothing that looks like a usable result.
        assert!(out.join("params.not-converged.toml").is_file(), "{mode}");
        assert!(!out.join("params.toml").exists(), "{mode}");
        assert!(out.join("report.md").is_file(), "{mode}");
        let summary: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["converged"], false, "{mode}");
        assert_eq!(summary["iterations"], 1, "{mode}");
        let params = fs::read_to_string(out.join("params.not-converged.toml")).unwrap();
        assert!(
            params.contains("termination: maximum number of iterations reached"),
            "{mode}: {params}"
        );
    }
}

/// Row 7 (id `P8`, line 9 of points.csv) broken.
const BROKEN_ROW: usize = 7;

#[test]
fn a_row_the_nominal_cannot_assemble_stops_the_nested_solve_and_the_position_solve() {
    for (job, stage) in [
        ("start = \"nominal\"", "in the distance solve"),
        ("mode = \"positions\"", "in the position solve"),
    ] {
        let dir = scratch(|k| k == BROKEN_ROW, job);
        let run = run(dir.path());
        assert_failed(&run, 2);
        let line = error_line(&run);
        assert!(
            line.starts_with(&format!(
                "error: job.toml: {stage}: the nominal geometry cannot be evaluated at row 8 (`P8`): continuation from the home pose failed at fraction "
            )),
            "{job}: {line}"
        );
        // The cause once, not repeated by the error chain.
        assert_eq!(line.matches("continuation").count(), 1, "{line}");
        assert_no_output(dir.path());
    }

    // True: the nominal cannot assemble that row's joints, and it is the only row in the way
    // (the two-stage start leaves it out, and says so with its 1-based row and id).
    let dir = scratch(|k| k == BROKEN_ROW, "");
    fs::write(
        dir.path().join("row.csv"),
        format!("q0,q1,q2,q3\n{BROKEN_JOINTS}\n"),
    )
    .unwrap();
    let fkm = par4_in(
        dir.path(),
        &["fkm", "--params", "par4_nominal.toml", "row.csv"],
    );
    assert_eq!(fkm.code, Some(1), "{}", fkm.stderr);
    assert!(
        fkm.stderr
            .contains("row.csv:2: continuation from the home pose failed"),
        "{}",
        fkm.stderr
    );
    let two_stage = run(dir.path());
    assert_eq!(two_stage.code, Some(0), "{}", two_stage.stderr);
    assert!(
        two_stage
            .stderr
            .contains("row 8 (P8) left out of the identification with its pairs"),
        "{}",
        two_stage.stderr
    );
}

#[test]
fn too_few_rows_the_nominal_can_assemble_exit_2_naming_the_stage_and_the_first_row() {
    // Only rows 4 and 9 (P5, P10) are left; the inverse formulation needs 3 rows to register
    // the tracker frame.
    let kept = |k: usize| k == 4 || k == 9;
    for (job, stage) in [
        ("", "in the inverse stage"),
        ("mode = \"ikm\"", "in the inverse formulation"),
    ] {
        let dir = scratch(|k| !kept(k), job);
        let run = run(dir.path());
        assert_failed(&run, 2);
        let line = error_line(&run);
        assert!(
            line.starts_with(&format!(
                "error: job.toml: {stage}: only 2 of 120 measurements are usable (the nominal geometry cannot assemble the others: the first, row 1 (`P1`): the nominal FKM fails: continuation from the home pose failed"
            )),
            "{job}: {line}"
        );
        assert!(line.ends_with("; at least 3 are needed"), "{line}");
        assert_no_output(dir.path());
    }
}

#[test]
fn rows_that_leave_too_few_pairs_exit_2_naming_the_first_row() {
    // Every odd row broken: each consecutive pair (2k, 2k+1) loses a row, so no distance is
    // left although 60 were given.
    let dir = scratch(|k| k % 2 == 1, "");
    let run = run(dir.path());
    assert_failed(&run, 2);
    let line = error_line(&run);
    assert!(
        line.starts_with(
            "error: job.toml: in the distance solve: the measurements that can be assembled keep 0 of the 60 pairs, fewer than the 22 parameters (60 of 120 measurements cannot be assembled by the nominal geometry (the first, row 2 (`P2`): "
        ),
        "{line}"
    );
    assert_no_output(dir.path());
}

#[test]
fn input_errors_found_while_running_still_exit_1() {
    let dir = scratch(|_| false, "");
    let cases = [
        (
            "pairs.csv",
            "a,b\n0,1\n2,500\n",
            "pairs.csv:3: pair refers to `500`, which is not a measurement row or id",
        ),
        (
            "pairs.csv",
            "a,b\nP1,P2\nP3,P121\n",
            "pairs.csv:3: pair refers to `P121`, which is not a measurement row or id",
        ),
        (
            "pairs.csv",
            "a,b\n0,1\n3,3\n",
            "pairs.csv:3: pair (3, 3) pairs row 3 with itself",
        ),
    ];
    for (file, text, message) in cases {
        fs::write(dir.path().join(file), text).unwrap();
        write_job(
            dir.path(),
            "points.csv",
            &format!("pairs_file = \"{file}\""),
        );
        let run = run(dir.path());
        assert_failed(&run, 1);
        assert!(error_line(&run).ends_with(message), "{}", run.stderr);
        fs::remove_file(dir.path().join(file)).unwrap();
    }

    // A measurement that is not a finite number: a NaN cell, and a finite number of metres
    // that overflows in mm.
    let points = fs::read_to_string(dir.path().join("points.csv")).unwrap();
    let with_x = |row: usize, x: &str, scale: f64| -> String {
        let mut out = String::new();
        for (k, line) in points.lines().enumerate() {
            if k == 0 {
                out.push_str(line);
            } else {
                let mut cells: Vec<String> = line.split(',').map(str::to_owned).collect();
                for c in &mut cells[5..] {
                    *c = (c.parse::<f64>().unwrap() * scale).to_string();
                }
                if k - 1 == row {
                    cells[5] = x.to_owned();
                }
                out.push_str(&cells.join(","));
            }
            out.push('\n');
        }
        out
    };
    fs::write(dir.path().join("nan.csv"), with_x(4, "NaN", 1.0)).unwrap();
    write_job(dir.path(), "nan.csv", "");
    let run_nan = run(dir.path());
    assert_failed(&run_nan, 1);
    assert!(
        error_line(&run_nan).ends_with("nan.csv:6: column `x`: `NaN` is not a finite number"),
        "{}",
        run_nan.stderr
    );
    fs::write(dir.path().join("metres.csv"), with_x(4, "1e306", 1e-3)).unwrap();
    fs::write(
        dir.path().join("job.toml"),
        "kind = \"identify\"\nnominal = \"par4_nominal.toml\"\n[measurements]\nfile = \"metres.csv\"\nlength_unit = \"m\"\n",
    )
    .unwrap();
    let run_m = run(dir.path());
    assert_failed(&run_m, 1);
    assert!(
        error_line(&run_m).ends_with(
            "metres.csv:6: column `x`: `1e306` is out of range: not a finite number of mm"
        ),
        "{}",
        run_m.stderr
    );

    // An odd row count with consecutive pairs.
    let odd: String = points
        .lines()
        .take(ROWS)
        .map(|l| format!("{l}\n"))
        .collect();
    fs::write(dir.path().join("odd.csv"), odd).unwrap();
    write_job(dir.path(), "odd.csv", "");
    let run_odd = run(dir.path());
    assert_failed(&run_odd, 1);
    assert!(
        error_line(&run_odd).ends_with("119 given (row 118 would be unpaired)"),
        "{}",
        run_odd.stderr
    );
    assert!(!dir.path().join("job").exists());
}
