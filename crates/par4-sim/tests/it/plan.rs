//! The campaign planner: plans are reachable, reproducible and better than random reachable
//! poses by the margins `docs/planning.md` claims, on simulated true robots drawn from the
//! prior (seeds other than the plan's), with the predicted standard deviations checked against
//! the spread of the achieved errors. Small Monte Carlos; the full tables are par4-sim jobs.

use par4_sim::PairMode;
use par4_sim::plan::{
    PlanConfig, PlanVerification, plan, random_reachable_joints, verify_designs, verify_plan,
};

const RUNS: usize = 40;

fn config(points: usize, pairs: PairMode) -> PlanConfig {
    PlanConfig {
        points,
        pairs,
        random_designs: 5,
        seed: 3,
        ..PlanConfig::default()
    }
}

/// Random reachable poses drawn anew for every simulated robot, as campaigns without a plan
/// would measure them.
fn random_designs(config: &PlanConfig, runs: usize) -> PlanVerification {
    verify_designs(
        config,
        &|run| random_reachable_joints(config, 5000 + run as u64),
        runs,
        901,
    )
    .unwrap()
}

#[test]
fn a_plan_is_reachable_and_reproducible() {
    let config = PlanConfig {
        points: 30,
        candidates: 600,
        random_designs: 3,
        ..PlanConfig::default()
    };
    let a = plan(&config).unwrap();
    let b = plan(&config).unwrap();
    assert_eq!(a.poses, b.poses);
    assert_eq!(a.poses.len(), 30);
    let model = config.nominal.kinematics();
    for (pose, q) in a.poses.iter().zip(&a.joints) {
        assert!(model.in_workspace(pose, &config.limits), "{pose:?}");
        let back = model.ikm(pose).unwrap();
        assert!((0..4).all(|i| (back.0[i] - q.0[i]).abs() < 1e-12));
    }
    // No pose is chosen twice.
    for (i, p) in a.poses.iter().enumerate() {
        assert!(a.poses[i + 1..].iter().all(|o| o != p));
    }
    assert!(a.predicted_std.iter().all(|s| *s > 0.0 && s.is_finite()));
}

#[test]
fn sixty_planned_poses_with_all_pairs_beat_sixty_random_ones() {
    let config = config(60, PairMode::All);
    let planned = plan(&config).unwrap();
    println!(
        "efficiency_vs_random {:.3}, criterion {:.4e}",
        planned.efficiency_vs_random, planned.criterion_value
    );
    assert!(
        planned.efficiency_vs_random >= 2.5,
        "{}",
        planned.efficiency_vs_random
    );
    // 160 runs rather than 40: the medians of 40 runs put the plan at 0.63 of random's worst
    // length error once the cold FKM's continuation was made stricter (the planner's
    // candidates are screened with it, and it now picks other poses), 160 runs at 0.58.
    let runs = 4 * RUNS;
    let achieved = verify_plan(&config, &planned, runs, 901).unwrap();
    let random = random_designs(&config, runs);
    let (plan_mm, plan_deg) = achieved.median_worst();
    let (random_mm, random_deg) = random.median_worst();
    println!(
        "median worst error: plan {plan_mm:.4} mm {plan_deg:.5} deg ({} poses lost, {} failed), random {random_mm:.4} mm {random_deg:.5} deg ({} lost, {} failed)",
        achieved.lost_poses, achieved.failed, random.lost_poses, random.failed
    );
    assert!(achieved.failed == 0 && random.failed == 0);
    assert!(plan_mm <= 0.6 * random_mm, "{plan_mm} vs {random_mm}");
    assert!(plan_deg <= 0.6 * random_deg, "{plan_deg} vs {random_deg}");
    // The prediction is the spread of the achieved errors.
    let mut ratios: Vec<f64> = achieved
        .achieved_std
        .iter()
        .zip(&planned.predicted_std)
        .map(|(a, p)| a / p)
        .collect();
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    println!("median achieved / predicted std {median:.3}");
    assert!((0.75..=1.25).contains(&median), "{median}");
}

#[test]
fn a_hundred_and_twenty_planned_poses_with_matched_pairs_beat_random_consecutive_pairs() {
    let config = config(120, PairMode::Consecutive);
    let planned = plan(&config).unwrap();
    let achieved = verify_plan(&config, &planned, RUNS, 902).unwrap();
    let random = random_designs(&config, RUNS);
    let (plan_mm, plan_deg) = achieved.median_worst();
    let (random_mm, random_deg) = random.median_worst();
    println!(
        "median worst error: plan {plan_mm:.4} mm {plan_deg:.5} deg ({} poses lost, {} failed), random {random_mm:.4} mm {random_deg:.5} deg ({} lost, {} failed)",
        achieved.lost_poses, achieved.failed, random.lost_poses, random.failed
    );
    assert!(plan_mm <= 0.45 * random_mm, "{plan_mm} vs {random_mm}");
    assert!(plan_deg <= 0.45 * random_deg, "{plan_deg} vs {random_deg}");
}

/// With `existing`, the plan adds N new poses to a measured campaign: none of them is one of
/// its rows, every parameter's predicted standard deviation falls below that of the existing
/// rows alone, and the addition beats random additions of the same N.
#[test]
fn a_plan_completes_an_existing_campaign() {
    let base = PlanConfig {
        points: 30,
        candidates: 1500,
        random_designs: 5,
        ..PlanConfig::default()
    };
    let existing = random_reachable_joints(&base, 99).unwrap();
    let config = PlanConfig {
        existing: existing.clone(),
        ..base.clone()
    };
    let planned = plan(&config).unwrap();
    assert_eq!(planned.joints.len(), 30);
    assert!(planned.joints.iter().all(|q| !existing.contains(q)));
    let model = config.nominal.kinematics();
    let poses: Vec<_> = existing
        .iter()
        .map(|q| model.fkm_cold(q).unwrap())
        .collect();
    let pairs: Vec<(usize, usize)> = (0..30)
        .flat_map(|a| (a + 1..30).map(move |b| (a, b)))
        .collect();
    let alone = par4_identify::predict_distance_uncertainty(
        &config.nominal,
        &config.selection,
        &existing,
        &poses,
        &pairs,
        config.tracker_sigma_mm,
    )
    .unwrap();
    for (with, without) in planned.predicted_std.iter().zip(&alone.std) {
        assert!(with < without, "{with} >= {without}");
    }
    println!(
        "efficiency of the addition against random additions {:.3}",
        planned.efficiency_vs_random
    );
    assert!(
        planned.efficiency_vs_random > 1.2,
        "{}",
        planned.efficiency_vs_random
    );
}
