//! Studies whose poses come from a design made on the nominal (random, near the boundary, or
//! planned) and driven on the true robot as it is: a pose the true robot cannot reach is lost
//! with its pairs, and no other pair moves; a planned study measures the same joints in every
//! run; the counts of the summary add up.

use par4_model::{Geometry, Joints};
use par4_sim::{
    DesignPose, PairMode, PlannedDesign, PlannerSettings, PoseDesign, PoseSelection, RandomErrors,
    Scenario, SimulationConfig, TrueGeometry, nominal_design, simulate, simulate_design_campaign,
    simulate_planned_run, stream_rng,
};

fn study(design: PoseDesign, points: usize, pairs: PairMode, runs: usize) -> SimulationConfig {
    let mut config = SimulationConfig {
        runs,
        seed: 17,
        ..SimulationConfig::default()
    };
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors {
        h_mm: Some(1.5),
        ..RandomErrors::default()
    });
    config.scenario.plan.points = points;
    config.scenario.plan.pairs = pairs;
    config.scenario.design = design;
    config.accuracy.points = 20;
    config
}

#[test]
fn a_pose_the_true_robot_cannot_reach_loses_its_pair_and_shifts_no_other() {
    let nominal = Geometry::par4_nominal();
    let model = nominal.kinematics();
    let mut scenario = Scenario {
        design: PoseDesign::Plan(PlannerSettings::default()),
        ..Scenario::default()
    };
    scenario.plan.points = 12;
    let mut rows = nominal_design(
        &model,
        &scenario.plan.sampling,
        &PoseSelection::Uniform,
        12,
        &mut stream_rng(3, par4_sim::Stream::CalibrationPoses),
    )
    .unwrap();
    // Row 7 commands a joint beyond the 45 deg limit: no robot may be driven there.
    let mut beyond = rows[7].joints;
    beyond.0[0] = 50.0_f64.to_radians();
    rows[7] = DesignPose {
        commanded: rows[7].commanded,
        joints: beyond,
    };
    let planned = PlannedDesign {
        criterion: "D",
        candidates: 12,
        criterion_value: f64::NAN,
        efficiency_vs_random: f64::NAN,
        rows: rows.clone(),
    };
    // The nominal itself as the true robot: it reaches every pose drawn on it, so only row 7
    // can be lost.
    let truth = nominal;
    let campaign = simulate_design_campaign(&scenario, &truth, 5, Some(&planned)).unwrap();
    assert_eq!(campaign.lost_rows, [7]);
    assert_eq!(campaign.lost_pairs, 1);
    assert_eq!(campaign.joints.len(), 11);
    // The rows keep the design's order; pair (6, 7) is lost and (8, 9) becomes (7, 8).
    let kept: Vec<Joints> = rows
        .iter()
        .enumerate()
        .filter(|(k, _)| *k != 7)
        .map(|(_, r)| r.joints)
        .collect();
    assert_eq!(campaign.joints, kept);
    assert_eq!(campaign.pairs, [(0, 1), (2, 3), (4, 5), (7, 8), (9, 10)]);
    // The tracker sees the true robot where its cold FKM puts it.
    let back = campaign.tracker_frame.inverse();
    for (p, m) in campaign.poses.iter().zip(&campaign.measured) {
        let seen = back.apply(*m);
        let d = par4_sim::distance(seen, p.real.position());
        assert!(d < 0.1, "{d} mm");
    }
    // A plan design without its plan is refused, not planned silently per run.
    let e = simulate_design_campaign(&scenario, &truth, 5, None).unwrap_err();
    assert!(e.to_string().contains("design"), "{e}");
}

#[test]
fn a_planned_study_measures_the_same_joints_in_every_run_and_counts_what_it_lost() {
    let settings = PlannerSettings {
        candidates: 1500,
        seed: 2,
        ..PlannerSettings::default()
    };
    let config = study(PoseDesign::Plan(settings), 40, PairMode::All, 12);
    let summary = simulate(&config, None).unwrap();
    assert_eq!(summary.design, "plan");
    let plan = summary.plan.as_ref().expect("the plan is reported");
    assert_eq!(plan.rows.len(), 40);
    assert!(
        plan.efficiency_vs_random > 1.0,
        "{}",
        plan.efficiency_vs_random
    );
    assert_eq!(summary.completed_runs + summary.failed_runs.len(), 12);
    assert_eq!(
        summary.lost_poses,
        summary.per_run.iter().map(|r| r.lost_poses).sum::<usize>()
    );
    assert_eq!(
        summary.runs_with_lost_poses,
        summary.per_run.iter().filter(|r| r.lost_poses > 0).count()
    );
    for run in [0, 5] {
        let detail = simulate_planned_run(&config, run, Some(plan)).unwrap();
        let c = &detail.campaign;
        // The measured joints are the plan's, less the lost rows, in the plan's order.
        let expected: Vec<Joints> = plan
            .rows
            .iter()
            .enumerate()
            .filter(|(k, _)| c.lost_rows.binary_search(k).is_err())
            .map(|(_, r)| r.joints)
            .collect();
        assert_eq!(c.joints, expected, "run {run}");
        let n = c.joints.len();
        assert_eq!(c.pairs.len(), n * (n - 1) / 2);
        assert_eq!(c.lost_pairs, 40 * 39 / 2 - c.pairs.len());
        assert_eq!(detail.record.lost_poses, c.lost_rows.len());
    }
    println!(
        "plan of 40, all pairs, 12 runs: median worst error {:.4} mm / {:.5} deg, {} poses lost",
        summary.parameter_error.max_linear_mm.median,
        summary.parameter_error.max_angular_deg.median,
        summary.lost_poses
    );
    // 40 planned poses with all pairs identify the 22 parameters to a few hundredths of a mm.
    assert!(summary.parameter_error.max_linear_mm.median < 0.05);
}

#[test]
fn random_and_boundary_designs_are_drawn_anew_on_the_nominal_in_every_run() {
    for (design, name) in [
        (PoseDesign::Random, "random"),
        (
            PoseDesign::Boundary {
                outer_fraction: 0.2,
            },
            "boundary",
        ),
    ] {
        let config = study(design.clone(), 30, PairMode::All, 2);
        let a = simulate_planned_run(&config, 0, None).unwrap().campaign;
        let b = simulate_planned_run(&config, 1, None).unwrap().campaign;
        assert_ne!(a.joints, b.joints, "{name}");
        assert_eq!(a.joints.len() + a.lost_rows.len(), 30, "{name}");
        let limits = config.scenario.plan.sampling.limits;
        for q in &a.joints {
            let extent = par4_sim::normalised_joint_extent(q, &limits);
            assert!(extent <= 1.0, "{name}: {extent}");
            if name == "boundary" {
                assert!(extent >= 0.8, "{name}: {extent}");
            }
        }
        let summary = simulate(&config, None).unwrap();
        assert_eq!(summary.design, name);
        assert!(summary.plan.is_none());
    }
    // The sampler of the paper's study keeps only poses the true robot reaches: none is lost.
    let summary = simulate(&study(PoseDesign::Sampled, 30, PairMode::All, 3), None).unwrap();
    assert_eq!((summary.design, summary.lost_poses), ("sampled", 0));
}

#[test]
fn a_planned_study_measures_the_robots_of_the_planners_check() {
    // The study's true robots (uniform errors with h's own half-width), tracker frames and
    // noise come from the same streams as the planner's check (`verify_design`, which the
    // `planning` example prints): run for run, the same worst errors.
    let settings = PlannerSettings {
        candidates: 1500,
        seed: 4,
        ..PlannerSettings::default()
    };
    let config = study(PoseDesign::Plan(settings.clone()), 40, PairMode::All, 10);
    let summary = simulate(&config, None).unwrap();
    let plan = summary.plan.as_ref().unwrap();
    let plan_config = settings.plan_config(&config.scenario, &config.identify.selection);
    let joints: Vec<Joints> = plan.rows.iter().map(|r| r.joints).collect();
    let check = par4_sim::plan::verify_design(&plan_config, &joints, 10, config.seed).unwrap();
    assert_eq!(check.failed, 0);
    assert_eq!(summary.completed_runs, 10);
    assert_eq!(check.lost_poses, summary.lost_poses);
    for (record, (mm, deg)) in summary.per_run.iter().zip(&check.worst_errors) {
        assert!(
            (record.max_linear_error_mm - mm).abs() < 1e-9
                && (record.max_angular_error_deg - deg).abs() < 1e-9,
            "run {}: study {} mm / {} deg, check {mm} mm / {deg} deg",
            record.run,
            record.max_linear_error_mm,
            record.max_angular_error_deg
        );
    }
}

#[test]
fn the_poses_lost_by_failed_runs_are_counted_apart() {
    // 46 points in 23 consecutive pairs for 22 parameters: a run that loses two pairs has too
    // few distances and fails; its losses are counted beside those of the completed runs.
    let config = study(PoseDesign::Random, 46, PairMode::Consecutive, 16);
    let summary = simulate(&config, None).unwrap();
    println!(
        "{} completed runs lost {} poses, {} failed runs lost {}",
        summary.completed_runs,
        summary.lost_poses,
        summary.failed_runs.len(),
        summary.lost_poses_in_failed_runs
    );
    assert!(!summary.failed_runs.is_empty());
    let too_few = summary
        .failed_runs
        .iter()
        .filter(|f| f.message.contains("distances") || f.message.contains("pairs"))
        .count();
    // Each failure for want of distances lost at least two poses (two pairs).
    assert!(
        summary.lost_poses_in_failed_runs >= 2 * too_few,
        "{} for {too_few} runs: {:?}",
        summary.lost_poses_in_failed_runs,
        summary.failed_runs
    );
}
