//! Whether the standard deviations the extended model reports are honest: on simulated robots
//! with tilted motor axes (up to +-0.3 deg, opposite chains alike, Table I-sized errors on the
//! paper's 22, 120 points, tracker noise 0.015/sqrt(3) mm), the errors against the truth,
//! divided by the reported std, must spread as a unit normal, for the tilts and for the
//! paper's parameters alike, with all pairs (the distances share their points' noise) and with
//! consecutive pairs (independent distances).
//!
//! 50 campaigns per pair set; the 200-run study of docs/extended-model.md is the example
//! `extended_model`.

use par4_identify::{IdentifyOptions, ParameterSelection};
use par4_model::parameter_kind;
use par4_sim::{
    PairMode, RandomErrors, SimulationConfig, Stream, TrueGeometry, draw_true_geometry,
    parameter_errors, run_seed, simulate_campaign, stream_rng,
};

const RUNS: usize = 50;

/// 1.4826 times the median absolute deviation from the median: the std of a normal sample,
/// robust to the odd large value.
fn robust_spread(values: &[f64]) -> f64 {
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let mut sorted = values.to_vec();
    let centre = median(&mut sorted);
    let mut deviations: Vec<f64> = values.iter().map(|v| (v - centre).abs()).collect();
    1.4826 * median(&mut deviations)
}

#[test]
fn robust_spread_of_a_known_sample() {
    // Symmetric around 0 with absolute deviations 0, 1, 1, 2, 2: the median deviation is 1.
    let spread = robust_spread(&[-2.0, -1.0, 0.0, 1.0, 2.0]);
    assert!((spread - 1.4826).abs() < 1e-12, "{spread}");
}

/// Over `RUNS` tilted campaigns identified with the extended model: the spread of the errors
/// of the tilts and of the paper's parameters divided by their reported std is about 1, and
/// the tilts are within about 3 std and within `tilt_tolerance_deg` of the truth.
fn normalised_errors(pairs: PairMode, tilt_tolerance_deg: f64) {
    let mut config = SimulationConfig::default();
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors {
        tilt_deg: 0.3,
        ..RandomErrors::default()
    });
    config.scenario.plan.points = 120;
    config.scenario.plan.pairs = pairs;
    config.seed = 23;
    let scenario = &config.scenario;
    let options = IdentifyOptions {
        selection: ParameterSelection::extended_default(),
        ..IdentifyOptions::default()
    };
    let (mut tilts, mut paper) = (Vec::new(), Vec::new());
    let mut beyond_three = 0;
    let (mut worst_error, mut worst_std) = (0.0_f64, 0.0_f64);
    for run in 0..RUNS {
        let seed = run_seed(config.seed, run);
        let truth = draw_true_geometry(
            &scenario.nominal,
            &scenario.true_geometry,
            &mut stream_rng(seed, Stream::TrueGeometry),
        )
        .unwrap();
        let campaign = simulate_campaign(scenario, &truth, seed).unwrap();
        let measured =
            par4_identify::Campaign::new(campaign.joints.clone(), campaign.measured.clone())
                .unwrap();
        let found =
            par4_identify::identify(&scenario.nominal, &measured, &campaign.pairs, &options)
                .unwrap()
                .identification;
        assert!(found.report.termination.converged(), "run {run}");
        let errors = parameter_errors(&found, &truth);
        for ((error, &index), std) in errors
            .iter()
            .zip(found.selection.indices())
            .zip(&found.uncertainty.std)
        {
            let std = parameter_kind(index).to_file_units(*std);
            assert!(
                std.is_finite() && std > 0.0,
                "run {run} {}: std {std}",
                error.name
            );
            let z = error.error / std;
            if error.name.starts_with("tilt") {
                tilts.push(z);
                worst_error = worst_error.max(error.error.abs());
                worst_std = worst_std.max(std);
                if z.abs() > 3.0 {
                    beyond_three += 1;
                }
            } else {
                paper.push(z);
            }
        }
    }
    let (tilt_spread, paper_spread) = (robust_spread(&tilts), robust_spread(&paper));
    println!(
        "{pairs:?}, {RUNS} tilted campaigns: spread (1.4826 MAD) of error / reported std: \
         tilts {tilt_spread:.3} over {}, paper's parameters {paper_spread:.3} over {}; \
         tilts beyond 3 std: {beyond_three}; largest tilt error {worst_error:.5} deg, \
         largest tilt std {worst_std:.5} deg",
        tilts.len(),
        paper.len()
    );
    assert_eq!(tilts.len(), 2 * RUNS);
    assert_eq!(paper.len(), 22 * RUNS);
    for (what, spread) in [("tilts", tilt_spread), ("paper's parameters", paper_spread)] {
        assert!(
            (0.8..=1.25).contains(&spread),
            "{pairs:?}: {what}: spread of error / std {spread}"
        );
    }
    // A unit normal leaves 3 std with probability 0.0027: about 0.3 of 100 tilts.
    assert!(beyond_three <= 2, "{beyond_three} tilts beyond 3 std");
    assert!(
        worst_std < tilt_tolerance_deg / 3.0,
        "largest tilt std {worst_std} deg"
    );
    assert!(
        worst_error < tilt_tolerance_deg,
        "largest tilt error {worst_error} deg"
    );
}

#[test]
fn the_extended_model_reports_honest_std_with_all_pairs() {
    normalised_errors(PairMode::All, 0.008);
}

#[test]
fn the_extended_model_reports_honest_std_with_consecutive_pairs() {
    normalised_errors(PairMode::Consecutive, 0.03);
}
