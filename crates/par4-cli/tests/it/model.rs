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

/// `model = "auto"` where neither candidate can be fitted: all 29 parameters (and the tilts
/// on top for the extended model) are rank-deficient from distances, which the identification
/// refuses. A numerical failure: exit code 2, and the message names each candidate's failure.
#[test]
fn auto_fails_with_exit_2_naming_every_candidate_when_none_can_be_fitted() {
    let dir = tempfile::tempdir().unwrap();
    fs::copy(
        fixtures("reference/tilt/campaign").join("points.csv"),
        dir.path().join("points.csv"),
    )
    .unwrap();
    fs::copy(
        fixtures("").join("par4_nominal.toml"),
        dir.path().join("nominal.toml"),
    )
    .unwrap();
    let names: Vec<String> = par4_model::PARAMETER_NAMES
        .iter()
        .map(|n| format!("\"{n}\""))
        .collect();
    fs::write(
        dir.path().join("auto.toml"),
        format!(
            "kind = \"identify\"\nnominal = \"nominal.toml\"\nmeasurements = \"points.csv\"\n\
             pairs = \"consecutive\"\nmodel = \"auto\"\nparameters = [{}]\n",
            names.join(", ")
        ),
    )
    .unwrap();
    let run = par4_in(dir.path(), &["-q", "run", "auto.toml"]);
    println!("{}", run.stderr);
    assert_eq!(run.code, Some(2), "{}", run.stderr);
    assert!(
        run.stderr.contains("no candidate model could be fitted")
            && run
                .stderr
                .contains("the paper's model (29 parameters): rank-deficient")
            && run
                .stderr
                .contains("the extended model (31 parameters): rank-deficient"),
        "{}",
        run.stderr
    );
}

/// `model = "auto"` on a campaign where the paper's model cannot be fitted: a simulated robot
/// with motor axes tilted by up to 1 deg (run 25 of par4-sim's model-selection study, seed 1;
/// consecutive pairs). The extended model is chosen, and summary.json's table and report.md
/// list the paper's candidate as failed, with its error, and say why.
#[test]
fn auto_lists_a_failed_candidate_and_chooses_the_other() {
    use par4_sim::{
        PairMode, RandomErrors, SimulationConfig, Stream, TrueGeometry, draw_true_geometry,
        run_seed, simulate_campaign, stream_rng,
    };
    let mut config = SimulationConfig::default();
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors {
        tilt_deg: 1.0,
        ..RandomErrors::default()
    });
    config.scenario.plan.points = 120;
    config.scenario.plan.pairs = PairMode::Consecutive;
    let seed = run_seed(1, 25);
    let scenario = &config.scenario;
    let truth = draw_true_geometry(
        &scenario.nominal,
        &scenario.true_geometry,
        &mut stream_rng(seed, Stream::TrueGeometry),
    )
    .unwrap();
    let campaign = simulate_campaign(scenario, &truth, seed).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut csv = String::from("q0,q1,q2,q3,x,y,z\n");
    for (q, p) in campaign.joints.iter().zip(&campaign.measured) {
        let q = q.0.map(f64::to_degrees);
        csv.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            q[0], q[1], q[2], q[3], p[0], p[1], p[2]
        ));
    }
    fs::write(dir.path().join("points.csv"), csv).unwrap();
    fs::write(
        dir.path().join("nominal.toml"),
        scenario.nominal.to_toml_string("nominal"),
    )
    .unwrap();
    fs::write(
        dir.path().join("auto.toml"),
        "kind = \"identify\"\nnominal = \"nominal.toml\"\nmeasurements = \"points.csv\"\n\
         pairs = \"consecutive\"\nmodel = \"auto\"\nnoise_mm = 0.00866\n",
    )
    .unwrap();
    let run = par4_in(dir.path(), &["-q", "run", "auto.toml"]);
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    let out = dir.path().join("auto");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["model"], "extended", "{summary}");
    let table = &summary["model_selection"];
    println!("{}", table["reason"]);
    let candidates = table["candidates"].as_array().unwrap();
    assert_eq!(candidates.len(), 2, "{table}");
    let fitted = &candidates[0];
    assert_eq!(
        (&fitted["model"], &fitted["chosen"], &fitted["failed"]),
        (&"extended".into(), &true.into(), &false.into())
    );
    let failed = &candidates[1];
    assert_eq!(
        (&failed["model"], &failed["chosen"], &failed["failed"]),
        (&"paper".into(), &false.into(), &true.into())
    );
    let error = failed["error"].as_str().unwrap();
    assert!(!error.is_empty());
    let reason = table["reason"].as_str().unwrap();
    assert!(
        reason.contains("the paper model could not be fitted") && reason.contains(error),
        "{reason}"
    );
    let report = fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("| paper | 22 | fit failed: ") && report.contains(reason),
        "{report}"
    );
}
