//! Bad shots in simulated campaigns: random true geometries of Table-I size, a random tracker
//! frame, the paper's noise and poses, and gross errors of 1.5 to 3 mm on some shots. The
//! default identification must find them and identify the geometry about as well as without
//! them; on clean campaigns it must leave every shot in.

use par4_identify::{
    Identification, IdentifyOptions, OutlierAction, OutlierHandling, OutlierOptions, identify,
};
use par4_sim::{
    PairMode, RandomErrors, RunDetail, SimulationConfig, TrueGeometry, max_parameter_errors,
    parameter_errors, simulate, simulate_run,
};

/// The study of the acceptance scenarios: random truth, `points` points paired by `pairs`,
/// `bad` of them with a gross error.
fn config(points: usize, pairs: PairMode, bad: usize, seed: u64) -> SimulationConfig {
    let mut config = SimulationConfig::table1();
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors::default());
    config.scenario.plan.points = points;
    config.scenario.plan.pairs = pairs;
    config.scenario.noise.outlier_fraction = bad as f64 / points as f64;
    config.scenario.noise.outlier_mm = [1.5, 3.0];
    config.seed = seed;
    config
}

/// The identification of the run's campaign without its bad shots (and their pairs), every
/// shot kept.
fn without_bad_shots(config: &SimulationConfig, detail: &RunDetail) -> Identification {
    let c = &detail.campaign;
    let rows: Vec<usize> = (0..c.measured.len())
        .filter(|k| c.bad_shots.binary_search(k).is_err())
        .collect();
    let mut renumber = vec![usize::MAX; c.measured.len()];
    for (j, &k) in rows.iter().enumerate() {
        renumber[k] = j;
    }
    let pairs: Vec<(usize, usize)> = c
        .pairs
        .iter()
        .filter(|(a, b)| renumber[*a] != usize::MAX && renumber[*b] != usize::MAX)
        .map(|&(a, b)| (renumber[a], renumber[b]))
        .collect();
    let campaign = par4_identify::Campaign::new(
        rows.iter().map(|&k| c.joints[k]).collect(),
        rows.iter().map(|&k| c.measured[k]).collect(),
    )
    .unwrap();
    let options = IdentifyOptions {
        outliers: OutlierOptions {
            handling: OutlierHandling::Keep,
            ..OutlierOptions::default()
        },
        ..config.identify.clone()
    };
    identify(&config.scenario.nominal, &campaign, &pairs, &options)
        .unwrap()
        .identification
}

/// Runs `runs` of the study and checks each: every bad shot left out with at most one good
/// one, and the worst parameter errors within `factor` times (or `slack` = (mm, deg) more
/// than) those without the bad shots.
fn check_runs(config: &SimulationConfig, runs: usize, factor: f64, slack: (f64, f64)) {
    check_listed_runs(config, &(0..runs).collect::<Vec<_>>(), factor, slack);
}

/// [`check_runs`] on the listed runs.
fn check_listed_runs(config: &SimulationConfig, runs: &[usize], factor: f64, slack: (f64, f64)) {
    for &run in runs {
        let detail = simulate_run(config, run).unwrap();
        let bad = &detail.campaign.bad_shots;
        let result = &detail.identification;
        let found: Vec<usize> = result
            .outliers
            .iter()
            .filter(|o| o.action == OutlierAction::Excluded)
            .map(|o| o.index)
            .collect();
        let missed: Vec<&usize> = bad.iter().filter(|k| !found.contains(k)).collect();
        let good: Vec<&usize> = found.iter().filter(|k| !bad.contains(k)).collect();
        assert!(
            missed.is_empty(),
            "run {run}: bad {missed:?} missed, found {found:?}"
        );
        assert!(good.len() <= 1, "run {run}: good shots {good:?} left out");
        assert!(result.report.termination.converged(), "run {run}");
        let truth = &detail.campaign.true_geometry;
        let (mm, deg) = (
            detail.record.max_linear_error_mm,
            detail.record.max_angular_error_deg,
        );
        let reference = without_bad_shots(config, &detail);
        let (mm0, deg0) = max_parameter_errors(&parameter_errors(&reference, truth));
        assert!(
            mm <= (factor * mm0).max(mm0 + slack.0) && deg <= (factor * deg0).max(deg0 + slack.1),
            "run {run}: {mm:.4} mm {deg:.5} deg against {mm0:.4} mm {deg0:.5} deg without the bad shots"
        );
    }
}

#[test]
fn four_bad_shots_of_120_consecutive_pairs() {
    check_runs(
        &config(120, PairMode::Consecutive, 4, 31),
        6,
        1.5,
        (0.01, 0.001),
    );
}

/// The runs of the robustness study (`docs/robustness.md`, seed 1, consecutive pairs) in which
/// the statistic without the deletion of a shot's distances kept a bad shot that its distance
/// had bent the geometry to (3 %: runs 99 and 183), or left several good shots out beside it
/// (5 %: runs 107 and 129, six and three good shots).
#[test]
fn a_bad_shot_that_bends_the_geometry_to_its_distance_is_named_with_consecutive_pairs() {
    for (percent, runs) in [(3.0, [99, 183]), (5.0, [107, 129])] {
        let mut config = config(120, PairMode::Consecutive, 0, 1);
        config.scenario.noise.outlier_fraction = percent / 100.0;
        if percent == 3.0 {
            // The campaign of the case of docs/robustness.md: row 69 is the shot 2.94 mm off.
            let detail = simulate_run(&config, 99).unwrap();
            assert_eq!(detail.campaign.bad_shots, [69, 75, 86, 106]);
        }
        check_listed_runs(&config, &runs, 1.5, (0.01, 0.001));
    }
}

#[test]
fn four_bad_shots_of_120_all_pairs() {
    check_runs(&config(120, PairMode::All, 4, 32), 3, 1.5, (0.01, 0.001));
}

#[test]
fn twelve_bad_shots_of_200_all_pairs() {
    check_runs(&config(200, PairMode::All, 12, 33), 1, 1.5, (0.01, 0.001));
}

#[test]
fn ten_percent_bad_shots_all_pairs_within_twice_the_clean_error() {
    check_runs(&config(120, PairMode::All, 12, 34), 2, 2.0, (0.0, 0.0));
}

/// 50 clean campaigns (the acceptance asks for 95 % of 200; `docs/robustness.md` has the
/// 200): at least 95 % keep every shot, and the counts of the summary add up.
#[test]
fn clean_campaigns_keep_every_shot() {
    let mut config = config(120, PairMode::Consecutive, 0, 35);
    config.runs = 50;
    let summary = simulate(&config, None).unwrap();
    assert_eq!(summary.completed_runs, 50, "{:?}", summary.failed_runs);
    assert_eq!(summary.bad_shots, 0);
    assert_eq!(summary.bad_shots_excluded, 0);
    let with_exclusion = summary.runs_with_good_shots_excluded;
    assert!(
        with_exclusion <= 2,
        "{with_exclusion} of 50 clean campaigns lost a shot ({} shots)",
        summary.good_shots_excluded
    );
}

/// The gross errors go where the study says: that many shots, each moved by a size in the
/// range, the others untouched.
#[test]
fn gross_errors_move_the_asked_shots_by_the_asked_sizes() {
    let spoiled = config(120, PairMode::Consecutive, 4, 36);
    let clean = config(120, PairMode::Consecutive, 0, 36);
    let truth = par4_sim::table1_true_geometry();
    let a = par4_sim::simulate_campaign(&spoiled.scenario, &truth, 99).unwrap();
    let b = par4_sim::simulate_campaign(&clean.scenario, &truth, 99).unwrap();
    assert_eq!(a.bad_shots.len(), 4);
    assert!(b.bad_shots.is_empty());
    for k in 0..120 {
        let d = par4_sim::distance(a.measured[k], b.measured[k]);
        if a.bad_shots.contains(&k) {
            assert!((1.5..=3.0).contains(&d), "row {k} moved {d} mm");
        } else {
            assert_eq!(d, 0.0, "row {k} moved");
        }
    }
}
