//! The robustness table of `docs/robustness.md`: median and 95th-percentile worst parameter
//! errors over Monte Carlo runs for a share of bad shots, with the outlier test leaving them
//! out (`exclude`, the default) and without it (`keep`), and the share of bad shots left out
//! and of good shots left out with them.
//!
//! ```sh
//! cargo run --release -p par4-sim --example robustness -- consecutive 200
//! cargo run --release -p par4-sim --example robustness -- all 200
//! ```
//!
//! Arguments: the pairs (`consecutive` or `all`), the runs per cell (default 200),
//! optionally the bad-shot percentages (default `0,1,3,5,10`), and optionally the settings
//! compared (default `keep,exclude`): each `keep` or `exclude`, with a robust loss at its
//! default scale as `huber`, `soft_l1` or `cauchy` (with `outliers = "keep"`) or
//! `huber+exclude`, `soft_l1+exclude`, `cauchy+exclude`, e.g.
//! `-- all 200 0,1,3,5,10 huber,cauchy,huber+exclude,cauchy+exclude`. Random true geometries of
//! Table-I size, a random tracker frame, 120 points near the boundary, noise 0.015/sqrt(3) mm,
//! gross errors of 1.5 to 3 mm in random directions; seed 1.

use par4_identify::{DEFAULT_LOSS_SCALE_MM, Loss, OutlierHandling, OutlierOptions};
use par4_sim::{PairMode, RandomErrors, SimulationConfig, TrueGeometry, simulate};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let pairs = match args.first().map(String::as_str) {
        Some("all") => PairMode::All,
        Some("consecutive") | None => PairMode::Consecutive,
        Some(other) => {
            eprintln!("pairs must be `consecutive` or `all`, not `{other}`");
            std::process::exit(1);
        }
    };
    let runs: usize = args
        .get(1)
        .map_or(200, |r| r.parse().expect("a number of runs"));
    let percents: Vec<f64> = args.get(2).map_or_else(
        || vec![0.0, 1.0, 3.0, 5.0, 10.0],
        |list| {
            list.split(',')
                .map(|p| p.parse().expect("a percentage"))
                .collect()
        },
    );
    let settings: Vec<(OutlierHandling, Loss)> = args.get(3).map_or_else(
        || {
            vec![
                (OutlierHandling::Keep, Loss::Squared),
                (OutlierHandling::Exclude, Loss::Squared),
            ]
        },
        |list| list.split(',').map(setting).collect(),
    );
    println!(
        "| bad shots | outliers | runs | worst length error median / p95 (mm) | worst angle error median / p95 (deg) | bad shots left out | good shots left out (runs with any; with more than one) |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    for &percent in &percents {
        for &(handling, loss) in &settings {
            let mut config = SimulationConfig::table1();
            config.scenario.true_geometry = TrueGeometry::Random(RandomErrors::default());
            config.scenario.plan.pairs = pairs;
            config.scenario.noise.outlier_fraction = percent / 100.0;
            config.scenario.noise.outlier_mm = [1.5, 3.0];
            config.identify.outliers = OutlierOptions {
                handling,
                ..OutlierOptions::default()
            };
            config.identify.solver.loss = loss;
            config.runs = runs;
            config.seed = 1;
            let s = match simulate(&config, None) {
                Ok(s) => s,
                Err(e) => {
                    println!(
                        "| {percent} % | {} | {runs} | failed: {e} | | | |",
                        label(handling, loss)
                    );
                    continue;
                }
            };
            let p = &s.parameter_error;
            let found = if s.bad_shots == 0 {
                "-".to_owned()
            } else {
                format!(
                    "{} of {} ({:.1} %)",
                    s.bad_shots_excluded,
                    s.bad_shots,
                    100.0 * s.bad_shots_excluded as f64 / s.bad_shots as f64
                )
            };
            let good_total: usize = s
                .per_run
                .iter()
                .map(|r| 120 - r.bad_shots)
                .sum::<usize>()
                .max(1);
            println!(
                "| {percent} % | {} | {} of {runs} | {:.4} / {:.4} | {:.5} / {:.5} | {found} | {} of {good_total} ({}; {}) |",
                label(handling, loss),
                s.completed_runs,
                p.max_linear_mm.median,
                p.max_linear_mm.p95,
                p.max_angular_deg.median,
                p.max_angular_deg.p95,
                s.good_shots_excluded,
                s.runs_with_good_shots_excluded,
                s.per_run
                    .iter()
                    .filter(|r| r.good_shots_excluded > 1)
                    .count(),
            );
            for failure in s.failed_runs.iter().take(3) {
                eprintln!("  run {} failed: {}", failure.run, failure.message);
            }
        }
    }
}

/// One setting of the fourth argument.
fn setting(name: &str) -> (OutlierHandling, Loss) {
    let (loss, handling) = match name.split_once('+') {
        Some((loss, "exclude")) => (loss, OutlierHandling::Exclude),
        None if name == "exclude" => ("squared", OutlierHandling::Exclude),
        None => (name, OutlierHandling::Keep),
        Some(_) => {
            eprintln!("a setting is `LOSS` or `LOSS+exclude`, not `{name}`");
            std::process::exit(1);
        }
    };
    let scale = DEFAULT_LOSS_SCALE_MM;
    let loss = match loss {
        "keep" | "squared" => Loss::Squared,
        "huber" => Loss::Huber { scale },
        "soft_l1" => Loss::SoftL1 { scale },
        "cauchy" => Loss::Cauchy { scale },
        other => {
            eprintln!("unknown setting `{other}`");
            std::process::exit(1);
        }
    };
    (handling, loss)
}

/// The table's name of a setting: `keep`, `exclude`, `huber, keep`, `cauchy, exclude`.
fn label(handling: OutlierHandling, loss: Loss) -> String {
    let handling = format!("{handling:?}").to_lowercase();
    if loss.is_squared() {
        handling
    } else {
        format!("{}, {handling}", loss.name())
    }
}
