//! The shipped design studies (`fixtures/jobs/study_design_*.toml`) through `par4 run`: a
//! plan of 60 poses with all pairs against 60 random reachable poses of the nominal, on the
//! same 200 simulated robots, with the poses each design lost on them counted.

use std::path::{Path, PathBuf};
use std::process::Command;

fn run_job(name: &str, out: &Path) -> serde_json::Value {
    let job = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/jobs")
        .join(name);
    let output = Command::new(env!("CARGO_BIN_EXE_par4"))
        .args(["-q", "run"])
        .arg(&job)
        .arg("--output")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

fn median_worst(s: &serde_json::Value) -> (f64, f64) {
    let e = &s["parameter_error"];
    (
        e["max_linear_mm"]["median"].as_f64().unwrap(),
        e["max_angular_deg"]["median"].as_f64().unwrap(),
    )
}

#[test]
fn a_planned_study_beats_random_poses_on_the_same_robots_and_counts_its_losses() {
    let scratch = tempfile::tempdir().unwrap();
    let plan = run_job(
        "study_design_n060_all_plan.toml",
        &scratch.path().join("plan"),
    );
    let random = run_job(
        "study_design_n060_all_random.toml",
        &scratch.path().join("random"),
    );
    assert_eq!(plan["design"], "plan");
    assert_eq!(random["design"], "random");
    assert!(random["plan"].is_null());
    let efficiency = plan["plan"]["efficiency_vs_random"].as_f64().unwrap();
    assert!(efficiency >= 2.5, "{efficiency}");
    for s in [&plan, &random] {
        let per_run = s["per_run"].as_array().unwrap();
        let lost: u64 = per_run
            .iter()
            .map(|r| r["lost_poses"].as_u64().unwrap())
            .sum();
        assert_eq!(s["lost_poses"].as_u64(), Some(lost));
        assert_eq!(
            per_run.len() + s["failed_runs"].as_array().unwrap().len(),
            200
        );
        // Poses are lost on the true robots, which the nominal's design cannot foresee.
        assert!(lost > 0, "{}", s["design"]);
    }
    let (plan_mm, plan_deg) = median_worst(&plan);
    let (random_mm, random_deg) = median_worst(&random);
    println!(
        "60 poses, all pairs, 200 robots: plan {plan_mm:.4} mm / {plan_deg:.5} deg, random \
         {random_mm:.4} mm / {random_deg:.5} deg (efficiency {efficiency:.2})"
    );
    assert!(plan_mm <= 0.6 * random_mm, "{plan_mm} vs {random_mm}");
    assert!(plan_deg <= 0.6 * random_deg, "{plan_deg} vs {random_deg}");
}
