//! The acceptance of the extended model on simulated robots: tilted robots (up to +-0.3 deg,
//! opposite chains alike, 120 points) are recognised and calibrated to the noise with their
//! tilts within their standard deviations; untilted robots keep the paper's model.
//!
//! Smaller Monte Carlo studies than the 200 runs of docs/extended-model.md, which come from
//! `cargo run --release -p par4-sim --example extended_model`.

use par4_identify::ModelSelectionOptions;
use par4_sim::{
    PAPER_TRACKER_SIGMA_MM, PairMode, RandomErrors, SimulationConfig, TrueGeometry,
    model_selection_run,
};

fn config(tilt_deg: f64, pairs: PairMode, seed: u64) -> SimulationConfig {
    let mut config = SimulationConfig::default();
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors {
        tilt_deg,
        ..RandomErrors::default()
    });
    config.scenario.plan.points = 120;
    config.scenario.plan.pairs = pairs;
    config.seed = seed;
    config
}

fn options() -> ModelSelectionOptions {
    ModelSelectionOptions {
        noise_mm: Some(PAPER_TRACKER_SIGMA_MM),
        ..ModelSelectionOptions::default()
    }
}

/// Tilts up to 0.3 deg: `auto` chooses the extended model, the distance errors after
/// calibration are at the noise, and the tilts land within their standard deviations, whose
/// size the normalised errors check (their rms is about 1 when the reported std is right).
fn tilted_robots_are_recognised(pairs: PairMode, runs: usize, std_bound_deg: f64) {
    let config = config(0.3, pairs, 7);
    let mut normalised = Vec::new();
    for run in 0..runs {
        let r = model_selection_run(&config, &options(), run).unwrap();
        assert!(r.failed.is_empty(), "run {run}: {:?}", r.failed);
        let (paper, extended) = (r.paper.as_ref().unwrap(), r.extended.as_ref().unwrap());
        println!(
            "run {run}: tilts {:+.3} {:+.3} deg, chosen {}, paper rms {:.4} mm, extended rms {:.4} max {:.4} mm, \
             tilt errors {:+.5} {:+.5} deg (std {:.5} {:.5}), p {:.2e}",
            r.true_tilts_deg[0],
            r.true_tilts_deg[1],
            r.chosen,
            paper.after_mm.rms,
            extended.after_mm.rms,
            extended.after_mm.max,
            r.tilt_errors_deg[0],
            r.tilt_errors_deg[1],
            r.tilt_std_deg[0],
            r.tilt_std_deg[1],
            r.p_value.unwrap_or(f64::NAN)
        );
        assert_eq!(r.chosen, "extended", "run {run}");
        assert!(
            extended.after_mm.rms < 0.02,
            "run {run}: {}",
            extended.after_mm.rms
        );
        for k in 0..2 {
            assert!(
                r.tilt_std_deg[k] < std_bound_deg,
                "run {run}: std {}",
                r.tilt_std_deg[k]
            );
            assert!(
                r.tilt_errors_deg[k].abs() < 3.5 * r.tilt_std_deg[k],
                "run {run}: tilt error {} deg, std {}",
                r.tilt_errors_deg[k],
                r.tilt_std_deg[k]
            );
            normalised.push(r.tilt_errors_deg[k] / r.tilt_std_deg[k]);
        }
        // The paper's parameters as well as on an untilted robot (Table I-sized errors are
        // recovered to a few hundredths of a mm and thousandths of a degree: docs/simulation.md).
        assert!(
            extended.max_linear_error_mm < 0.2,
            "run {run}: {}",
            extended.max_linear_error_mm
        );
    }
    let rms = (normalised.iter().map(|z| z * z).sum::<f64>() / normalised.len() as f64).sqrt();
    println!(
        "rms of the normalised tilt errors over {} tilts: {rms:.3}",
        normalised.len()
    );
    assert!(
        (0.5..1.6).contains(&rms),
        "normalised tilt errors rms {rms}"
    );
}

#[test]
fn tilted_robots_are_recognised_with_all_pairs() {
    tilted_robots_are_recognised(PairMode::All, 8, 0.008 / 3.0);
}

#[test]
fn tilted_robots_are_recognised_with_consecutive_pairs() {
    tilted_robots_are_recognised(PairMode::Consecutive, 12, 0.03 / 3.0);
}

/// Untilted robots: `auto` keeps the paper's model in at least 90 % of the campaigns.
fn untilted_robots_keep_the_paper_model(pairs: PairMode, runs: usize) {
    let config = config(0.0, pairs, 11);
    let mut kept = 0;
    let (mut wald_sum, mut wald_count) = (0.0, 0);
    for run in 0..runs {
        let r = model_selection_run(&config, &options(), run).unwrap();
        // On an untilted robot the Wald statistic of the two tilts is chi^2(2): mean 2.
        wald_sum += r.wald_statistic.unwrap();
        wald_count += 1;
        if r.chosen == "paper" {
            kept += 1;
        } else {
            println!("run {run}: extended chosen, p {:?}", r.p_value);
        }
    }
    let wald_mean = wald_sum / wald_count as f64;
    println!("{pairs:?}: paper kept in {kept} of {runs}, mean Wald statistic {wald_mean:.3}");
    // The mean of n chi^2(2) values has std 2 / sqrt(n): 0.28 for 50 runs; a covariance too
    // small by 20 % would put the mean at 2.5, too large by 20 % at 1.4.
    assert!(
        (1.3..=2.8).contains(&wald_mean),
        "mean Wald statistic {wald_mean} over {runs} untilted campaigns"
    );
    assert!(kept * 10 >= runs * 9, "paper kept in {kept} of {runs}");
}

#[test]
fn untilted_robots_keep_the_paper_model_with_consecutive_pairs() {
    untilted_robots_keep_the_paper_model(PairMode::Consecutive, 50);
}

#[test]
fn untilted_robots_keep_the_paper_model_with_all_pairs() {
    untilted_robots_keep_the_paper_model(PairMode::All, 50);
}

/// A robot tilted by up to 1 deg, consecutive pairs (run 25 of the study's seed 1, whose
/// true tilts are -0.854 and -0.403 deg): the paper's model, wrong for such a robot, cannot be
/// fitted (its fit ends with row 91 at a parallel singularity of the fitted geometry), while the
/// extended one fits to the noise.
/// `auto` then chooses the extended model and lists the paper's failure with its error.
#[test]
fn auto_chooses_the_extended_model_where_the_paper_fit_fails() {
    let config = config(1.0, PairMode::Consecutive, 1);
    let r = model_selection_run(&config, &options(), 25).unwrap();
    println!("{:?}", r.failed);
    assert_eq!(r.chosen, "extended");
    assert!(r.paper.is_none());
    let [(model, error)] = &r.failed[..] else {
        panic!("one failed candidate: {:?}", r.failed)
    };
    assert_eq!(*model, "paper");
    // Why: at the paper fit's solution row 91 sits at a parallel singularity of the fitted
    // geometry, where its assembly mode ends.
    assert!(
        error.contains("row 91") && error.contains("parallel singularity"),
        "{error}"
    );
    let extended = r.extended.as_ref().unwrap();
    assert!(extended.after_mm.rms < 0.02, "{}", extended.after_mm.rms);
    for k in 0..2 {
        assert!(
            r.tilt_errors_deg[k].abs() < 3.5 * r.tilt_std_deg[k],
            "tilt error {} deg, std {}",
            r.tilt_errors_deg[k],
            r.tilt_std_deg[k]
        );
    }
    // Without the paper's fit there is no comparison, hence no test statistic.
    assert!(r.wald_statistic.is_none() && r.p_value.is_none());
}

/// Held-out rows near the top of the workspace: on run 1 of the study's seed 1 (tilts up to
/// 0.1 deg, consecutive pairs), the cold FKM (from the home pose) of either fitted geometry
/// used to stop short of row 10 (z = -141.5 mm), which the identification follows. Predicting
/// with the identified geometry follows every row from its cold FKM under the nominal, as the
/// identification does: every row is predicted and lands on the pose the identification
/// tracked, and the cold FKM of the fitted geometry now gets that same pose on every row.
#[test]
fn held_out_rows_near_the_top_of_the_workspace_are_predicted() {
    use par4_identify::{
        Campaign, IdentifyOptions, OutlierHandling, OutlierOptions, ParameterSelection, identify,
        predict_distances, predict_distances_from,
    };
    use par4_model::follow_geometry_change;
    use par4_sim::{Stream, draw_true_geometry, run_seed, simulate_campaign, stream_rng};

    let config = config(0.1, PairMode::Consecutive, 1);
    let scenario = &config.scenario;
    let seed = run_seed(1, 1);
    let truth = draw_true_geometry(
        &scenario.nominal,
        &scenario.true_geometry,
        &mut stream_rng(seed, Stream::TrueGeometry),
    )
    .unwrap();
    let simulated = simulate_campaign(scenario, &truth, seed).unwrap();
    let campaign = Campaign::new(simulated.joints.clone(), simulated.measured.clone()).unwrap();
    let nominal_model = scenario.nominal.kinematics();
    for selection in [
        ParameterSelection::paper_default(),
        ParameterSelection::extended_default(),
    ] {
        let options = IdentifyOptions {
            selection,
            outliers: OutlierOptions {
                handling: OutlierHandling::Keep,
                ..OutlierOptions::default()
            },
            ..config.identify.clone()
        };
        let found = identify(&scenario.nominal, &campaign, &simulated.pairs, &options)
            .unwrap()
            .identification;
        let fitted = found.geometry.kinematics();
        let mut cold_misses = Vec::new();
        let mut same_as_cold = 0;
        for (r, q) in campaign.joints().iter().enumerate() {
            let tracked = found.poses[r];
            let start = nominal_model.fkm_cold(q).unwrap();
            let followed = follow_geometry_change(&scenario.nominal, &start, &found.geometry, q)
                .unwrap_or_else(|e| panic!("row {}: {e}", r + 1));
            let gap = |a: &par4_model::Pose, b: &par4_model::Pose| {
                ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2))
                    .sqrt()
                    .max((a.theta - b.theta).abs() * found.geometry.h)
            };
            assert!(
                gap(&followed, &tracked) < 1e-6,
                "row {}: followed {followed:?}, tracked {tracked:?}",
                r + 1
            );
            match fitted.fkm_cold(q) {
                Err(_) => cold_misses.push(r + 1),
                Ok(cold) if gap(&cold, &tracked) < 1e-6 => {
                    // The rows that assembled before: the same pose, to Newton's tolerance.
                    assert!(gap(&followed, &cold) < 1e-9, "row {}", r + 1);
                    same_as_cold += 1;
                }
                Ok(cold) => println!("row {}: the cold FKM reaches {cold:?}", r + 1),
            }
        }
        println!(
            "{} parameters: the cold FKM misses rows {cold_misses:?}; {same_as_cold} rows as before",
            found.selection.len()
        );
        // Row 10 is the case this test is about: the cold FKM's continuation used to stop
        // short of it (at 0.716 and 0.710 of the joint path); with its steps accepted only when
        // Newton corrects them little, it now reaches the tracked pose, as every other row.
        assert_eq!(cold_misses, Vec::<usize>::new());
        assert_eq!(same_as_cold, campaign.len());
        let cold = predict_distances(&found.geometry, &campaign);
        let followed = predict_distances_from(&scenario.nominal, &found.geometry, &campaign);
        assert_eq!(cold.rows_not_assembled, 0);
        assert_eq!(followed.rows_not_assembled, 0);
        assert_eq!(followed.distances, 120 * 119 / 2);
    }
    // The cross-validation predicts every held-out row too.
    let r = model_selection_run(&config, &options(), 1).unwrap();
    for candidate in [&r.paper, &r.extended] {
        assert_eq!(
            candidate
                .as_ref()
                .unwrap()
                .cross_validation_rows_not_assembled,
            0
        );
    }
}
