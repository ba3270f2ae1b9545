//! Repeated shots far from their siblings, as `par4 run` reports them: a warning on the
//! terminal, `summary.json` `repeat_outliers`, the report's table, and the geometry of the
//! good shots alone.

use std::fs;

use crate::common::{fixtures, par4_in};

/// The SpatialAnalyzer fixture with a third shot of P003, 1.5 mm off, appended: the job
/// identifies the geometry of the fixture itself (the blunder is left out of P003's
/// location, which is then the mean of its two good shots) and says which shot it left out.
#[test]
fn a_blunder_among_repeated_shots_is_warned_listed_and_left_out() {
    let dir = tempfile::tempdir().unwrap();
    let import = fixtures("import");
    let export = fs::read_to_string(import.join("sa_export.txt")).unwrap();
    let lines = export.lines().count();
    fs::write(
        dir.path().join("blunder.txt"),
        format!("{export}A::CAL  Points  P003  -379.55173  529.79256  -3245.65441\n"),
    )
    .unwrap();
    fs::copy(import.join("sa_joints.csv"), dir.path().join("joints.csv")).unwrap();
    fs::copy(
        fixtures("").join("par4_nominal.toml"),
        dir.path().join("par4_nominal.toml"),
    )
    .unwrap();
    let head = "kind = \"identify\"\nnominal = \"par4_nominal.toml\"\npairs = \"consecutive\"\n";
    fs::write(
        dir.path().join("blunder.toml"),
        format!(
            "{head}[measurements]\ntracker_export = \"blunder.txt\"\njoint_log = \"joints.csv\"\n"
        ),
    )
    .unwrap();
    fs::copy(import.join("sa_export.txt"), dir.path().join("clean.txt")).unwrap();
    fs::write(
        dir.path().join("clean.toml"),
        format!(
            "{head}[measurements]\ntracker_export = \"clean.txt\"\njoint_log = \"joints.csv\"\n"
        ),
    )
    .unwrap();

    let run = par4_in(dir.path(), &["run", "blunder.toml"]);
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let warning = run
        .stderr
        .lines()
        .find(|l| l.contains("row 4 (P003): the shot on line"))
        .unwrap_or_else(|| panic!("no warning for P003:\n{}", run.stderr));
    assert!(
        warning.contains(&format!("line {} of ", lines + 1))
            && warning.contains("blunder.txt is 1.500 mm from the mean of its sibling shots")
            && warning.contains("left out of the target's location"),
        "{warning}"
    );
    let out = dir.path().join("blunder");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let flagged = summary["repeat_outliers"].as_array().unwrap();
    assert_eq!(flagged.len(), 1, "{summary}");
    let shot = &flagged[0];
    assert_eq!(shot["row"], 4);
    assert_eq!(shot["id"], "P003");
    assert_eq!(shot["line"].as_u64(), Some(lines as u64 + 1));
    assert_eq!(shot["left_out"], true);
    let distance = shot["distance_mm"].as_f64().unwrap();
    assert!((distance - 1.5).abs() < 0.01, "{distance}");
    assert!(summary["repeat_scale_mm"].as_f64().unwrap() < 0.02);
    let report = fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains(&format!("| 4 | P003 | {} |", lines + 1)),
        "{report}"
    );

    let clean = par4_in(dir.path(), &["-q", "run", "clean.toml"]);
    assert_eq!(clean.code, Some(0), "{}", clean.stderr);
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.path().join("clean/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["repeat_outliers"], serde_json::json!([]));
    let geometry = |folder: &str| {
        par4_model::Geometry::load(dir.path().join(folder).join("params.toml"))
            .unwrap()
            .to_vector()
    };
    for (a, b) in geometry("blunder").iter().zip(&geometry("clean")) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
}
