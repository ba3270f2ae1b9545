//! The per-shot outlier statistic on clean simulated campaigns against the chi with 3 degrees
//! of freedom it is documented to follow (`docs/robustness.md`, "The test"): its false-alarm
//! rate is that of the model only if its tail is no heavier.

use par4_identify::{OutlierHandling, OutlierOptions, chi_square_upper_tail};
use par4_sim::{PairMode, RandomErrors, SimulationConfig, TrueGeometry, simulate_run};
use rayon::prelude::*;

/// The statistic of every shot of `runs` clean campaigns of 120 points (random truths of
/// Table-I size, a random tracker frame, the paper's noise), as the first decision of the
/// exclusion loop sees it (`outliers = "report"`).
fn clean_statistics(pairs: PairMode, runs: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut config = SimulationConfig::table1();
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors::default());
    config.scenario.plan.pairs = pairs;
    config.identify.outliers = OutlierOptions {
        handling: OutlierHandling::Report,
        ..OutlierOptions::default()
    };
    config.seed = seed;
    (0..runs)
        .into_par_iter()
        .map(|run| {
            let detail = simulate_run(&config, run).unwrap();
            let test = detail
                .identification
                .shot_test
                .expect("the shots were tested");
            test.statistic
                .into_iter()
                .filter(|t| t.is_finite())
                .collect()
        })
        .collect()
}

/// With consecutive pairs the geometry is uncertain in directions that move some poses by
/// many times the noise; the statistic discounts that, and must not discount what the
/// registration takes out anyway (the rigid motions), or the noise estimate comes out low and
/// the tail heavy (99th percentile of the largest clean statistic 6.74 over 100 campaigns
/// before the discount left the rigid motions out). Checked: the share of shots above 3
/// against P(chi(3) > 3) = 0.029 (the statistic of a shot in the fit is chi(3) or a little
/// smaller), and no clean shot above the default threshold 6 (P = 7.5e-8 per shot).
#[test]
fn the_clean_statistic_has_the_tail_of_chi_3_with_consecutive_pairs() {
    let runs = clean_statistics(PairMode::Consecutive, 30, 41);
    let shots: usize = runs.iter().map(Vec::len).sum();
    let above = |t: f64| runs.iter().flatten().filter(|&&s| s > t).count() as f64;
    let p3 = chi_square_upper_tail(9.0, 3.0);
    let share = above(3.0) / shots as f64;
    eprintln!(
        "{shots} clean shots of {} campaigns: {} above 3 (share {share:.4}, P(chi(3) > 3) = {p3:.4}), {} above 4",
        runs.len(),
        above(3.0),
        above(4.0)
    );
    let sd = (p3 * (1.0 - p3) / shots as f64).sqrt();
    assert!(
        share < p3 + 4.0 * sd && share > 0.5 * p3,
        "{share} of {shots} clean shots above 3, P(chi(3) > 3) = {p3}"
    );
    let p4 = chi_square_upper_tail(16.0, 3.0);
    assert!(
        above(4.0) / (shots as f64) < p4 + 4.0 * (p4 / shots as f64).sqrt(),
        "{} of {shots} clean shots above 4, P(chi(3) > 4) = {p4}",
        above(4.0)
    );
    assert_eq!(above(6.0), 0.0, "a clean shot above the threshold");
}
