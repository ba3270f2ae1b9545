//! `kind = "plan"` through `par4 run`: the shipped plan job writes the poses and joints to
//! measure, a summary whose predicted standard deviations agree with its own Monte Carlo
//! check, and the report with its figures; bad keys are input errors.

use std::path::PathBuf;
use std::process::Command;

fn par4(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_par4"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn the_shipped_plan_job_writes_a_checked_plan() {
    let job = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/jobs/plan.toml");
    let scratch = tempfile::tempdir().unwrap();
    let out = scratch.path().join("plan");
    let run = par4(&[
        "-q",
        "run",
        job.to_str().unwrap(),
        "--output",
        out.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for file in [
        "poses.csv",
        "joints.csv",
        "summary.json",
        "report.md",
        "report.html",
        "poses_top.svg",
        "poses_side.svg",
        "predicted_std_lengths.svg",
        "predicted_std_angles.svg",
        "accuracy_map.svg",
        "plan.toml",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let efficiency = summary["efficiency_vs_random"].as_f64().unwrap();
    println!("efficiency_vs_random {efficiency:.3}");
    assert!(efficiency >= 2.5, "{efficiency}");
    assert_eq!(summary["points"].as_u64(), Some(60));
    // Predicted against achieved over the 50 simulated robots of the job.
    let mut ratios: Vec<f64> = summary["predicted_std"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["achieved_std"].as_f64().unwrap() / p["std"].as_f64().unwrap())
        .collect();
    assert_eq!(ratios.len(), 22);
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    println!("median achieved / predicted std {median:.3}");
    assert!((0.75..=1.25).contains(&median), "{median}");
    // The joints are the nominal IKM of the poses, row for row.
    let read = |name: &str| -> Vec<Vec<f64>> {
        std::fs::read_to_string(out.join(name))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.trim().parse().unwrap()).collect())
            .collect()
    };
    let (poses, joints) = (read("poses.csv"), read("joints.csv"));
    assert_eq!(poses.len(), 60);
    let model = par4_model::Geometry::par4_nominal().kinematics();
    for (p, q) in poses.iter().zip(&joints) {
        let ikm = model
            .ikm(&par4_model::Pose::from_degrees(p[0], p[1], p[2], p[3]))
            .unwrap();
        for i in 0..4 {
            assert!((ikm.0[i].to_degrees() - q[i]).abs() < 1e-9, "{p:?} {q:?}");
        }
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("Monte Carlo check"), "{report}");
    assert!(report.contains("accuracy_map.svg"), "{report}");
}

#[test]
fn a_plan_job_with_an_unknown_key_or_odd_consecutive_points_is_an_input_error() {
    let scratch = tempfile::tempdir().unwrap();
    for (text, expect) in [
        (
            "kind = \"plan\"\npoints = 60\nfrobnicate = 1\n",
            "unknown key `frobnicate`",
        ),
        (
            "kind = \"plan\"\npoints = 61\npairs = \"consecutive\"\n",
            "even with consecutive pairs",
        ),
        (
            "kind = \"plan\"\npoints = 6\n",
            "fewer than the 22 parameters",
        ),
    ] {
        let job = scratch.path().join("plan.toml");
        std::fs::write(&job, text).unwrap();
        let run = par4(&["check", job.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(1), "{text}: {stderr}");
        assert!(stderr.contains(expect), "{text}: {stderr}");
    }
}
