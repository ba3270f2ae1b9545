//! `par4 ikm`, `fkm` and `compensate` through the binary.

use crate::common::{fixtures, par4_in, par4_ok, parse_csv};

const GEOMETRY: &str = "par4_nominal.toml";

/// The poses of `fixtures/cli/poses.csv` (mm, deg).
fn poses() -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(fixtures("cli").join("poses.csv")).unwrap();
    let (header, rows) = parse_csv(&text);
    assert_eq!(header, ["x", "y", "z", "theta"]);
    assert!(rows.len() >= 8);
    rows
}

fn position_error(a: &[f64], b: &[f64]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn ikm_then_fkm_gives_back_the_poses() {
    let joints = par4_ok(&["ikm", "--params", GEOMETRY, "poses.csv"]);
    let (header, q) = parse_csv(&joints);
    assert_eq!(header, ["q0", "q1", "q2", "q3"]);
    let poses = poses();
    assert_eq!(q.len(), poses.len());

    let scratch = tempfile::tempdir().unwrap();
    let joints_file = scratch.path().join("joints.csv");
    std::fs::write(&joints_file, &joints).unwrap();
    let geometry = fixtures("cli").join(GEOMETRY);
    let joints_arg = joints_file.to_str().unwrap();
    let geometry_arg = geometry.to_str().unwrap();

    let cold = par4_ok(&["fkm", "--params", geometry_arg, joints_arg]);
    let warm_guesses = fixtures("cli").join("poses.csv");
    let warm = par4_ok(&[
        "fkm",
        "--params",
        geometry_arg,
        "--guess",
        warm_guesses.to_str().unwrap(),
        joints_arg,
    ]);
    for text in [cold, warm] {
        let (header, back) = parse_csv(&text);
        assert_eq!(header, ["x", "y", "z", "theta"]);
        assert_eq!(back.len(), poses.len());
        for (p, b) in poses.iter().zip(&back) {
            assert!(position_error(p, b) < 1e-9, "{p:?} came back as {b:?}");
            assert!((p[3] - b[3]).abs() < 1e-9, "{p:?} came back as {b:?}");
        }
    }
}

#[test]
fn ikm_agrees_with_the_reference_cases() {
    // fixtures/reference/ikm_cases.csv: poses and joints of the nominal geometry to 10 decimals.
    let reference = std::fs::read_to_string(fixtures("reference").join("ikm_cases.csv")).unwrap();
    let mut lines = reference.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        header,
        ["geometry", "x", "y", "z", "theta", "q0", "q1", "q2", "q3"]
    );
    let rows: Vec<Vec<&str>> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|r| r[0] == "nominal")
        .collect();
    assert!(!rows.is_empty());
    let mut poses = String::from("geometry,x,y,z,theta\n");
    for r in &rows {
        poses.push_str(&r[..5].join(","));
        poses.push('\n');
    }
    let scratch = tempfile::tempdir().unwrap();
    let poses_file = scratch.path().join("reference_poses.csv");
    std::fs::write(&poses_file, poses).unwrap();
    let geometry = fixtures("cli").join(GEOMETRY);
    let out = par4_ok(&[
        "ikm",
        "--params",
        geometry.to_str().unwrap(),
        poses_file.to_str().unwrap(),
    ]);
    let (_, q) = parse_csv(&out);
    assert_eq!(q.len(), rows.len());
    for (r, q) in rows.iter().zip(&q) {
        for k in 0..4 {
            let expected: f64 = r[5 + k].parse().unwrap();
            // The poses are printed to 1e-6 mm and 1e-8 deg, which moves q by up to ~2e-7 deg;
            // the exactness of par4's own IKM is checked by the round trip above.
            assert!(
                (q[k] - expected).abs() < 1e-6,
                "q{k}: {} vs {expected}",
                q[k]
            );
        }
    }
}

#[test]
fn columns_are_found_by_name_and_extra_columns_ignored() {
    let ordered = par4_ok(&["ikm", "--params", GEOMETRY, "poses.csv"]);
    // The same poses with the columns shuffled and two columns par4 does not know.
    let poses = poses();
    let mut shuffled = String::from("theta,label,z,x,comment,y\n");
    for (i, p) in poses.iter().enumerate() {
        shuffled.push_str(&format!(
            "{},P{i},{},{},note {i},{}\n",
            p[3], p[2], p[0], p[1]
        ));
    }
    let scratch = tempfile::tempdir().unwrap();
    std::fs::write(scratch.path().join("shuffled.csv"), shuffled).unwrap();
    let geometry = fixtures("cli").join(GEOMETRY);
    let run = par4_in(
        scratch.path(),
        &[
            "ikm",
            "--params",
            geometry.to_str().unwrap(),
            "shuffled.csv",
        ],
    );
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    assert_eq!(run.stdout, ordered);
}

#[test]
fn numbers_are_written_to_full_precision() {
    let out = par4_ok(&["ikm", "--params", GEOMETRY, "poses.csv"]);
    // Shortest round-trip output: at least 12 significant digits for these non-round values.
    let first_value = out.lines().nth(2).unwrap().split(',').next().unwrap();
    let digits = first_value.chars().filter(char::is_ascii_digit).count();
    assert!(digits >= 12, "{first_value} has only {digits} digits");
}

#[test]
fn compensate_prints_the_commands_and_the_round_trip() {
    let run = par4_in(
        &fixtures("cli"),
        &["compensate", "--params", GEOMETRY, "poses.csv"],
    );
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let ikm = par4_ok(&["ikm", "--params", GEOMETRY, "poses.csv"]);
    assert_eq!(run.stdout, ikm);
    let summary = run
        .stderr
        .lines()
        .find(|l| l.starts_with("round trip: max position error "))
        .unwrap_or_else(|| panic!("no round-trip line in {:?}", run.stderr));
    assert!(
        summary.ends_with(&format!("deg over {} poses", poses().len())),
        "{summary}"
    );
    let error_mm: f64 = summary
        .trim_start_matches("round trip: max position error ")
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(error_mm <= 1e-9, "{summary}");

    let quiet = par4_in(
        &fixtures("cli"),
        &["-q", "compensate", "--params", GEOMETRY, "poses.csv"],
    );
    assert_eq!(quiet.code, Some(0));
    assert_eq!(quiet.stderr, "");
    assert_eq!(quiet.stdout, ikm);
}

#[test]
fn a_missing_geometry_file_is_named() {
    let run = par4_in(
        &fixtures("cli"),
        &["ikm", "--params", "no_such_geometry.toml", "poses.csv"],
    );
    assert_eq!(run.code, Some(1));
    assert!(
        run.stderr.contains("no_such_geometry.toml"),
        "{}",
        run.stderr
    );
    assert_eq!(run.stdout, "");
}

#[test]
fn a_failing_row_leaves_stdout_empty() {
    // Good rows before the bad one must not be printed as if the table were complete.
    let scratch = tempfile::tempdir().unwrap();
    let mut text = std::fs::read_to_string(fixtures("cli").join("poses.csv")).unwrap();
    text.push_str("0,-50,-2000,0\n");
    let line = text.lines().count();
    std::fs::write(scratch.path().join("p.csv"), text).unwrap();
    let geometry = fixtures("cli").join(GEOMETRY);
    let run = par4_in(
        scratch.path(),
        &["ikm", "--params", geometry.to_str().unwrap(), "p.csv"],
    );
    assert_eq!(run.code, Some(1));
    assert_eq!(run.stdout, "");
    assert!(
        run.stderr
            .contains(&format!("p.csv:{line}: pose unreachable")),
        "{}",
        run.stderr
    );
}

#[test]
fn usage_errors_exit_with_1_not_the_numerical_code() {
    let run = par4_in(&fixtures("cli"), &["ikm", "poses.csv"]);
    assert_eq!(run.code, Some(1), "{}", run.stderr);
    assert!(run.stderr.contains("--params"), "{}", run.stderr);
    let run = par4_in(&fixtures("cli"), &["-q", "-v", "check", "job_ok.toml"]);
    assert_eq!(run.code, Some(1), "{}", run.stderr);
    let help = par4_in(&fixtures("cli"), &["--help"]);
    assert_eq!(help.code, Some(0));
    assert!(help.stdout.contains("compensate"), "{}", help.stdout);
}

/// `fixtures/cold_fkm/`: the row whose cold FKM used to end on another closure solution, 24.6 mm
/// from the pose the identification followed, is printed at that pose.
#[test]
fn the_cold_fkm_row_that_jumped_is_printed_at_its_branchs_pose() {
    let text = std::fs::read_to_string(fixtures("cold_fkm").join("rows.csv")).unwrap();
    let cells: Vec<f64> = text
        .lines()
        .find(|l| l.starts_with("77,"))
        .unwrap()
        .split(',')
        .skip(1)
        .map(|c| c.parse().unwrap())
        .collect();
    let scratch = tempfile::tempdir().unwrap();
    let joints_file = scratch.path().join("joints.csv");
    let degrees: Vec<String> = cells[..4]
        .iter()
        .map(|q| format!("{:.17e}", q.to_degrees()))
        .collect();
    std::fs::write(
        &joints_file,
        format!("q0,q1,q2,q3\n{}\n", degrees.join(",")),
    )
    .unwrap();
    let geometry = fixtures("cold_fkm").join("paper_fit.toml");
    let out = par4_ok(&[
        "fkm",
        "--params",
        geometry.to_str().unwrap(),
        joints_file.to_str().unwrap(),
    ]);
    let (_, back) = parse_csv(&out);
    let followed = [cells[4], cells[5], cells[6], cells[7].to_degrees()];
    assert!(
        position_error(&back[0], &followed) < 1e-6,
        "{back:?} vs {followed:?}"
    );
    assert!(
        (back[0][3] - followed[3]).abs() < 1e-6,
        "{back:?} vs {followed:?}"
    );
}
