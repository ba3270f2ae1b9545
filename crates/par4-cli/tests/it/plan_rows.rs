//! An identify job with `plan = ...`: a plan, a simulated measurement of it with rows dropped,
//! shuffled and one row the plan does not hold, identified with the plan's pairs. The missing
//! rows are named, the pairs are the plan's, and the geometry is as good as the one from the
//! whole campaign.

use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

use par4_identify::ParameterSelection;
use par4_model::{Geometry, Joints};
use par4_sim::{
    DesignPose, PairMode, PlannedDesign, PoseDesign, RandomErrors, Scenario, Stream, TrueGeometry,
    draw_true_geometry, simulate_design_campaign, stream_rng,
};

fn par4(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_par4"))
        .current_dir(dir)
        .args(args)
        .output()
        .unwrap()
}

fn read_joints(path: &Path) -> Vec<Joints> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let q: Vec<f64> = l.split(',').map(|v| v.trim().parse().unwrap()).collect();
            Joints([q[0], q[1], q[2], q[3]].map(f64::to_radians))
        })
        .collect()
}

/// A measurement CSV: q0..q3 (deg), x, y, z (mm), one row per (joints, point).
fn write_measured(path: &Path, rows: &[(Joints, [f64; 3])]) {
    let mut s = String::from("q0,q1,q2,q3,x,y,z\n");
    for (q, p) in rows {
        let d = q.0.map(f64::to_degrees);
        let _ = writeln!(
            s,
            "{:.12},{:.12},{:.12},{:.12},{:.9},{:.9},{:.9}",
            d[0], d[1], d[2], d[3], p[0], p[1], p[2]
        );
    }
    std::fs::write(path, s).unwrap();
}

/// The worst |identified - true| over the lengths (mm) and the angles (deg) of the paper's 22.
fn worst_errors(identified: &Geometry, truth: &Geometry) -> (f64, f64) {
    let selection = ParameterSelection::paper_default();
    let (a, b) = (identified.to_vector(), truth.to_vector());
    let (mut mm, mut deg) = (0.0_f64, 0.0_f64);
    for &i in selection.indices() {
        let e = (a[i] - b[i]).abs();
        match par4_model::parameter_kind(i) {
            par4_model::ParameterKind::Length => mm = mm.max(e),
            par4_model::ParameterKind::Angle => deg = deg.max(e.to_degrees()),
        }
    }
    (mm, deg)
}

fn identify(dir: &Path, name: &str, measured: &str, extra: &str) -> serde_json::Value {
    let job = format!(
        "kind = \"identify\"\nnominal = \"nominal.toml\"\nmeasurements = \"{measured}\"\n\
         pairs = \"consecutive\"\n{extra}"
    );
    std::fs::write(dir.join(format!("{name}.toml")), job).unwrap();
    let run = par4(dir, &["run", &format!("{name}.toml")]);
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "{name}: {stderr}");
    let mut summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(name).join("summary.json")).unwrap(),
    )
    .unwrap();
    summary["stderr"] = serde_json::Value::String(stderr);
    summary
}

#[test]
fn a_measured_campaign_is_matched_to_its_plan_and_a_missing_row_loses_only_its_pair() {
    let scratch = tempfile::tempdir().unwrap();
    let dir = scratch.path();
    std::fs::write(
        dir.join("nominal.toml"),
        Geometry::par4_nominal().to_toml_string("nominal"),
    )
    .unwrap();
    let points = 80;
    std::fs::write(
        dir.join("plan.toml"),
        format!(
            "kind = \"plan\"\npoints = {points}\npairs = \"consecutive\"\ncandidates = 2000\n\
             seed = 7\n"
        ),
    )
    .unwrap();
    let run = par4(dir, &["-q", "run", "plan.toml", "--output", "plan"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let plan = read_joints(&dir.join("plan/joints.csv"));
    assert_eq!(plan.len(), points);

    // A true robot other than the fixtures' measures the plan, in a random tracker frame.
    let nominal = Geometry::par4_nominal();
    let mut scenario = Scenario::default();
    scenario.plan.points = points;
    scenario.plan.pairs = PairMode::Consecutive;
    let truth = draw_true_geometry(
        &nominal,
        &TrueGeometry::Random(RandomErrors {
            h_mm: Some(1.5),
            ..RandomErrors::default()
        }),
        &mut stream_rng(91, Stream::TrueGeometry),
    )
    .unwrap();
    let model = nominal.kinematics();
    let planned = PlannedDesign {
        criterion: "D",
        candidates: 2000,
        criterion_value: f64::NAN,
        efficiency_vs_random: f64::NAN,
        rows: plan
            .iter()
            .map(|q| DesignPose {
                commanded: model.fkm_cold(q).unwrap(),
                joints: *q,
            })
            .collect(),
    };
    scenario.design = PoseDesign::Plan(Default::default());
    let campaign = simulate_design_campaign(&scenario, &truth, 91, Some(&planned)).unwrap();
    // Rows of the campaign in plan order; the plan rows the true robot could not reach are
    // not measured.
    let mut plan_row = Vec::new();
    for k in 0..points {
        if campaign.lost_rows.binary_search(&k).is_err() {
            plan_row.push(k);
        }
    }
    let full: Vec<(Joints, [f64; 3])> = campaign
        .joints
        .iter()
        .copied()
        .zip(campaign.measured.iter().copied())
        .collect();

    // Rows 6, 18 and 43 of the plan are not measured; the rest in a shuffled order, with one
    // pose the plan does not hold measured in the middle.
    let dropped = [5, 17, 42];
    let kept: Vec<usize> = (0..full.len())
        .filter(|&r| !dropped.contains(&plan_row[r]))
        .collect();
    let order: Vec<usize> = (0..kept.len())
        .map(|k| kept[(k * 37) % kept.len()])
        .collect();
    assert_eq!(
        {
            let mut o = order.clone();
            o.sort_unstable();
            o
        },
        kept,
        "37 is prime to {}",
        kept.len()
    );
    let extra_joints = model
        .ikm(&par4_model::Pose::from_degrees(20.0, -30.0, -450.0, 5.0))
        .unwrap();
    let extra_point = campaign.tracker_frame.apply(
        truth
            .kinematics()
            .fkm_cold(&extra_joints)
            .unwrap()
            .position(),
    );
    let mut shuffled: Vec<(Joints, [f64; 3])> = order.iter().map(|&r| full[r]).collect();
    let unplanned_at = shuffled.len() / 2;
    shuffled.insert(unplanned_at, (extra_joints, extra_point));
    write_measured(&dir.join("full.csv"), &full);
    write_measured(&dir.join("shuffled.csv"), &shuffled);

    let with_plan = identify(dir, "with_plan", "shuffled.csv", "plan = \"plan\"\n");
    // The whole campaign: every row the true robot reached, in the plan's order (a row it
    // lost would shift every later consecutive pair without the plan).
    let whole = identify(dir, "whole", "full.csv", "plan = \"plan\"\n");
    let whole_missing: Vec<usize> = whole["plan_rows_missing"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["plan_row"].as_u64().unwrap() as usize - 1)
        .collect();
    assert_eq!(whole_missing, campaign.lost_rows);

    // The missing rows are named, 1-based, with their joints: the dropped ones and those the
    // true robot could not reach.
    let mut expected_missing: Vec<usize> = dropped
        .iter()
        .copied()
        .chain(campaign.lost_rows.iter().copied())
        .collect();
    expected_missing.sort_unstable();
    let missing: Vec<usize> = with_plan["plan_rows_missing"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["plan_row"].as_u64().unwrap() as usize - 1)
        .collect();
    assert_eq!(missing, expected_missing);
    let q = &with_plan["plan_rows_missing"][0]["q_deg"];
    let first = plan[expected_missing[0]].0.map(f64::to_degrees);
    assert!((q[0].as_f64().unwrap() - first[0]).abs() < 1e-9, "{q}");
    let stderr = with_plan["stderr"].as_str().unwrap();
    for k in &expected_missing {
        assert!(
            stderr.contains(&format!("plan row {} of", k + 1)),
            "plan row {} is not named: {stderr}",
            k + 1
        );
    }
    let unplanned = &with_plan["plan"]["measured_rows_not_in_plan"];
    assert_eq!(unplanned.as_array().unwrap().len(), 1, "{unplanned}");
    assert_eq!(unplanned[0]["row"].as_u64(), Some(unplanned_at as u64 + 1));
    let report = std::fs::read_to_string(dir.join("with_plan/report.md")).unwrap();
    assert!(report.contains("## Plan"), "{report}");
    assert!(report.contains(&format!("| {} |", expected_missing[0] + 1)));

    // Every measured row is matched to the plan row it measures.
    let of_row = with_plan["plan"]["plan_row_of_measured_row"]
        .as_array()
        .unwrap();
    for (i, entry) in of_row.iter().enumerate() {
        let expected = match i.cmp(&unplanned_at) {
            std::cmp::Ordering::Less => Some(plan_row[order[i]] + 1),
            std::cmp::Ordering::Equal => None,
            std::cmp::Ordering::Greater => Some(plan_row[order[i - 1]] + 1),
        };
        assert_eq!(
            entry.as_u64().map(|v| v as usize),
            expected,
            "row {}",
            i + 1
        );
    }
    // A missing plan row loses exactly its pair: the plan's pairs of two measured rows.
    let lost_pairs: std::collections::BTreeSet<usize> =
        expected_missing.iter().map(|k| k / 2).collect();
    let distances = with_plan["distances"].as_u64().unwrap()
        + with_plan["distances_dropped"].as_u64().unwrap_or(0);
    assert_eq!(distances as usize, points / 2 - lost_pairs.len());

    // As good as the whole campaign within noise, and at the noise level of the distances.
    let load = |name: &str| Geometry::load(dir.join(name).join("params.toml")).unwrap();
    let (plan_mm, plan_deg) = worst_errors(&load("with_plan"), &truth);
    let (whole_mm, whole_deg) = worst_errors(&load("whole"), &truth);
    println!(
        "worst errors: plan-matched {plan_mm:.4} mm / {plan_deg:.5} deg, whole campaign \
         {whole_mm:.4} mm / {whole_deg:.5} deg"
    );
    // Within noise: each estimate lies within 4 of its reported standard deviations of the
    // truth, and the two estimates within 4 standard deviations of the smaller campaign of
    // each other (its estimate is the whole campaign's plus the noise of fewer distances).
    let std_of = |summary: &serde_json::Value| -> Vec<(usize, f64)> {
        summary["estimates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                let name = e["name"].as_str().unwrap();
                let i = par4_model::PARAMETER_NAMES
                    .iter()
                    .position(|n| *n == name)
                    .unwrap();
                let std = e["std"].as_f64().unwrap();
                (
                    i,
                    if e["unit"] == "deg" {
                        std.to_radians()
                    } else {
                        std
                    },
                )
            })
            .collect()
    };
    let (k_plan, k_whole, k_true) = (
        load("with_plan").to_vector(),
        load("whole").to_vector(),
        truth.to_vector(),
    );
    for (summary, k, label) in [
        (&with_plan, &k_plan, "plan-matched"),
        (&whole, &k_whole, "whole"),
    ] {
        for (i, std) in std_of(summary) {
            let name = par4_model::PARAMETER_NAMES[i];
            assert!(
                (k[i] - k_true[i]).abs() <= 4.0 * std,
                "{label}: {name} is {:.3e} from the truth, std {std:.3e}",
                k[i] - k_true[i]
            );
        }
    }
    for (i, std) in std_of(&with_plan) {
        let name = par4_model::PARAMETER_NAMES[i];
        assert!(
            (k_plan[i] - k_whole[i]).abs() <= 4.0 * std,
            "{name}: plan-matched and whole differ by {:.3e}, std {std:.3e}",
            k_plan[i] - k_whole[i]
        );
    }
    let rms = |s: &serde_json::Value| s["after"]["rms_mm"].as_f64().unwrap();
    assert!(rms(&with_plan) < 0.03, "{}", with_plan["after"]);
    assert!(rms(&whole) < 0.03, "{}", whole["after"]);
}

#[test]
fn the_plan_keys_are_checked_where_they_are_written() {
    let scratch = tempfile::tempdir().unwrap();
    let dir = scratch.path();
    std::fs::write(
        dir.join("nominal.toml"),
        Geometry::par4_nominal().to_toml_string("nominal"),
    )
    .unwrap();
    std::fs::write(dir.join("m.csv"), "q0,q1,q2,q3,x,y,z\n0,0,0,0,0,0,0\n").unwrap();
    std::fs::write(dir.join("pairs.csv"), "a,b\n1,2\n").unwrap();
    std::fs::create_dir(dir.join("empty")).unwrap();
    for (line, expected) in [
        ("plan = \"nowhere.csv\"", "is not a file"),
        ("plan = \"empty\"", "empty/joints.csv is not a file"),
        (
            "plan_tolerance_deg = 0.1",
            "`plan_tolerance_deg` needs `plan`",
        ),
        (
            "plan = \"m.csv\"\nplan_tolerance_deg = -1.0",
            "`plan_tolerance_deg` = -1 must be a finite number > 0",
        ),
        (
            "plan = \"m.csv\"\npairs_file = \"pairs.csv\"",
            "`plan` and `pairs_file` both give the pairs",
        ),
    ] {
        std::fs::write(
            dir.join("job.toml"),
            format!(
                "kind = \"identify\"\nnominal = \"nominal.toml\"\nmeasurements = \"m.csv\"\n{line}\n"
            ),
        )
        .unwrap();
        let run = par4(dir, &["check", "job.toml"]);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(1), "{line}: {stderr}");
        assert!(stderr.contains(expected), "{line}: {stderr}");
    }
}
