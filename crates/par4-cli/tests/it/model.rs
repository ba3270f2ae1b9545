//! `model = "auto"` with a held-out `validation` file, end to end: the tilted reference
//! campaign (fixtures/reference/tilt/campaign) split into 80 calibration shots and 40
//! validation shots, the model chosen and said why in summary.json and report.md, the tilts in
//! params.toml, and `par4 compensate` using them.

use std::fs;

use crate::common::{fixtures, par4_in, parse_csv};
use par4_model::{Geometry, Pose};

#[test]
fn auto_chooses_the_extended_model_and_validates_on_held_out_shots() {
    let dir = tempfile::tempdir().unwrap();
    let points =
        fs::read_to_string(fixtures("reference/tilt/campaign").join("points.csv")).unwrap();
    let mut lines = points.lines();
    let header = lines.next().unwrap();
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 120);
    let write = |name: &str, rows: &[&str]| {
        fs::write(
            dir.path().join(name),
            format!("{header}\n{}\n", rows.join("\n")),
        )
        .unwrap();
    };
    write("calibration.csv", &rows[..80]);
    write("validation.csv", &rows[80..]);
    fs::copy(
        fixtures("").join("par4_nominal.toml"),
        dir.path().join("nominal.toml"),
    )
    .unwrap();
    fs::write(
        dir.path().join("auto.toml"),
        "kind = \"identify\"\nnominal = \"nominal.toml\"\nmeasurements = \"calibration.csv\"\n\
         pairs = \"all\"\nmodel = \"auto\"\nnoise_mm = 0.00866\nvalidation = \"validation.csv\"\n",
    )
    .unwrap();
    let check = par4_in(dir.path(), &["check", "auto.toml"]);
    assert_eq!(check.code, Some(0), "{}", check.stderr);
    assert!(check.stdout.contains("model auto"), "{}", check.stdout);
    let run = par4_in(dir.path(), &["-q", "run", "auto.toml"]);
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let out = dir.path().join("auto");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["model"], "extended", "{summary}");
    let candidates = summary["model_selection"]["candidates"].as_array().unwrap();
    assert_eq!(candidates.len(), 2);
    assert_eq!(candidates[0]["model"], "paper");
    assert_eq!(candidates[0]["chosen"], false);
    assert_eq!(candidates[1]["chosen"], true);
    assert_eq!(candidates[1]["parameters"], 24);
    let cv = |c: &serde_json::Value| c["cross_validated"]["rms_mm"].as_f64().unwrap();
    assert!(cv(&candidates[1]) < 0.5 * cv(&candidates[0]), "{summary}");
    assert!(candidates[1]["p_value"].as_f64().unwrap() < 1e-6);
    // Table IV analogue: the 40 validation shots' 780 distances, before and after.
    let validation = &summary["validation"];
    assert_eq!(validation["points"], 40);
    assert_eq!(validation["after"]["distances"], 780);
    let after = validation["after"]["rms_mm"].as_f64().unwrap();
    let before = validation["before"]["rms_mm"].as_f64().unwrap();
    println!("validation distances rms {before:.4} -> {after:.4} mm");
    assert!(after < 0.02 && before > 1.0, "{validation}");
    let report = fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("Model chosen: **extended**"), "{report}");
    assert!(report.contains("Validation on held-out data"), "{report}");
    assert!(report.contains("| paper | 22 |") && report.contains("| extended | 24 |"));
    let params = fs::read_to_string(out.join("params.toml")).unwrap();
    assert_eq!(params.matches("tilt = ").count(), 4, "{params}");

    // The identified tilts reach the joint commands: `compensate` on the identified geometry
    // agrees with the true tilted robot's IKM far better than the paper's model does.
    let truth = Geometry::load(fixtures("reference/tilt/campaign").join("true.toml")).unwrap();
    let identified = Geometry::load(out.join("params.toml")).unwrap();
    assert!(identified.is_tilted());
    let poses = [
        (0.0, -50.0, -400.0, 0.0),
        (100.0, -20.0, -450.0, 15.0),
        (-150.0, 60.0, -500.0, -20.0),
    ];
    let mut csv = String::from("x,y,z,theta\n");
    for p in poses {
        csv.push_str(&format!("{},{},{},{}\n", p.0, p.1, p.2, p.3));
    }
    fs::write(dir.path().join("poses.csv"), csv).unwrap();
    let compensate = par4_in(
        dir.path(),
        &[
            "-q",
            "compensate",
            "--params",
            "auto/params.toml",
            "poses.csv",
        ],
    );
    assert_eq!(compensate.code, Some(0), "{}", compensate.stderr);
    let (columns, rows) = parse_csv(&compensate.stdout);
    let q0 = columns.iter().position(|c| c == "q0").unwrap();
    let true_model = truth.kinematics();
    for (row, p) in rows.iter().zip(poses) {
        let q = true_model
            .ikm(&Pose::from_degrees(p.0, p.1, p.2, p.3))
            .unwrap();
        for i in 0..4 {
            let diff = row[q0 + i] - q.0[i].to_degrees();
            // The identified geometry differs from the truth by its estimation error only.
            assert!(diff.abs() < 0.01, "pose {p:?}, joint {i}: {diff} deg");
        }
    }
}
