//! The outlier statistic on simulated campaigns, as `outliers = "report"` sees it at the fit
//! of every shot: per run, the largest statistic of a good shot and the smallest of a bad one,
//! then their quantiles over the runs. `docs/robustness.md` chooses the default threshold
//! from these.
//!
//! ```sh
//! cargo run --release -p par4-sim --example outlier_statistics -- consecutive 200 0
//! cargo run --release -p par4-sim --example outlier_statistics -- all 200 4
//! ```
//!
//! Arguments: the pairs (`consecutive` or `all`), the runs, the bad shots of the 120.

use par4_identify::{OutlierHandling, OutlierOptions};
use par4_sim::{PairMode, RandomErrors, SimulationConfig, TrueGeometry, percentile, simulate_run};
use rayon::prelude::*;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let pairs = match args.first().map(String::as_str) {
        Some("all") => PairMode::All,
        _ => PairMode::Consecutive,
    };
    let runs: usize = args.get(1).map_or(200, |r| r.parse().expect("runs"));
    let bad: usize = args.get(2).map_or(0, |b| b.parse().expect("bad shots"));
    let mut config = SimulationConfig::table1();
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors::default());
    config.scenario.plan.pairs = pairs;
    config.scenario.noise.outlier_fraction = bad as f64 / 120.0;
    config.identify.outliers = OutlierOptions {
        handling: OutlierHandling::Report,
        ..OutlierOptions::default()
    };
    config.seed = 1;
    let found: Vec<(f64, f64, f64)> = (0..runs)
        .into_par_iter()
        .filter_map(|run| {
            let detail = simulate_run(&config, run).ok()?;
            let test = detail.identification.shot_test.as_ref()?;
            let is_bad = |k: usize| detail.campaign.bad_shots.contains(&k);
            let good = (0..test.statistic.len())
                .filter(|&k| !is_bad(k))
                .map(|k| test.statistic[k])
                .fold(0.0_f64, f64::max);
            let weakest_bad = (0..test.statistic.len())
                .filter(|&k| is_bad(k))
                .map(|k| test.statistic[k])
                .fold(f64::INFINITY, f64::min);
            Some((good, weakest_bad, test.scale_mm))
        })
        .collect();
    let mut good: Vec<f64> = found.iter().map(|f| f.0).collect();
    let mut weakest: Vec<f64> = found.iter().map(|f| f.1).collect();
    let mut scale: Vec<f64> = found.iter().map(|f| f.2).collect();
    for v in [&mut good, &mut weakest, &mut scale] {
        v.sort_by(f64::total_cmp);
    }
    println!(
        "{} runs tested, {bad} bad shots of 120, {pairs:?} pairs",
        found.len()
    );
    for (name, v) in [
        ("largest statistic of a good shot", &good),
        ("smallest statistic of a bad shot", &weakest),
        ("scale (mm)", &scale),
    ] {
        println!(
            "{name}: min {:.3} median {:.3} p95 {:.3} p99 {:.3} max {:.3}",
            v.first().copied().unwrap_or(f64::NAN),
            percentile(v, 0.5),
            percentile(v, 0.95),
            percentile(v, 0.99),
            v.last().copied().unwrap_or(f64::NAN)
        );
    }
    for threshold in [5.0, 6.0, 7.0, 8.0, 10.0, 12.0] {
        let over = good.iter().filter(|&&g| g > threshold).count();
        println!(
            "threshold {threshold}: {over} of {} runs with a good shot above it",
            good.len()
        );
    }
}
