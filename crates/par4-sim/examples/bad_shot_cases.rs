//! The runs of the robustness study in which the default outlier test missed a bad shot or
//! left out more than one good shot, one line per run and one per shot involved: its true
//! gross error (mm), its pair, its statistic at the final geometry and whether it was left
//! out. Used to find out why the test fails where it does (`docs/robustness.md`).
//!
//! ```sh
//! cargo run --release -p par4-sim --example bad_shot_cases -- consecutive 200 3
//! ```
//!
//! Arguments: the pairs (`consecutive` or `all`), the runs, the percentage of bad shots,
//! optionally the loss (`squared`, `huber`, `soft_l1`, `cauchy`) and the points (default 120).

use par4_identify::{DEFAULT_LOSS_SCALE_MM, Loss, OutlierAction};
use par4_sim::{PairMode, RandomErrors, SimulationConfig, TrueGeometry, simulate_run};
use rayon::prelude::*;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let pairs = match args.first().map(String::as_str) {
        Some("all") => PairMode::All,
        _ => PairMode::Consecutive,
    };
    let runs: usize = args.get(1).map_or(200, |r| r.parse().expect("runs"));
    let percent: f64 = args
        .get(2)
        .map_or(3.0, |p| p.parse().expect("a percentage"));
    let scale = DEFAULT_LOSS_SCALE_MM;
    let loss = match args.get(3).map_or("squared", String::as_str) {
        "huber" => Loss::Huber { scale },
        "soft_l1" => Loss::SoftL1 { scale },
        "cauchy" => Loss::Cauchy { scale },
        _ => Loss::Squared,
    };
    let mut config = SimulationConfig::table1();
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors::default());
    config.scenario.plan.pairs = pairs;
    if let Some(points) = args.get(4) {
        config.scenario.plan.points = points.parse().expect("points");
    }
    config.scenario.noise.outlier_fraction = percent / 100.0;
    config.scenario.noise.outlier_mm = [1.5, 3.0];
    config.identify.solver.loss = loss;
    config.seed = 1;
    let lines: Vec<(usize, String)> = (0..runs)
        .into_par_iter()
        .filter_map(|run| {
            let detail = match simulate_run(&config, run) {
                Ok(d) => d,
                Err(e) => return Some((run, format!("run {run}: failed: {e}\n"))),
            };
            let c = &detail.campaign;
            let id = &detail.identification;
            let excluded: Vec<usize> = id
                .outliers
                .iter()
                .filter(|o| o.action == OutlierAction::Excluded)
                .map(|o| o.index)
                .collect();
            let missed: Vec<usize> = c
                .bad_shots
                .iter()
                .copied()
                .filter(|k| !excluded.contains(k))
                .collect();
            let good: Vec<usize> = excluded
                .iter()
                .copied()
                .filter(|k| !c.bad_shots.contains(k))
                .collect();
            if missed.is_empty() && good.len() <= 1 {
                return None;
            }
            let test = id.shot_test.as_ref();
            let mut out = format!(
                "run {run}: {} bad, missed {missed:?}, good left out {good:?}, worst length error {:.4} mm, scale {:.4} mm, {} after {} iterations\n",
                c.bad_shots.len(),
                detail.record.max_linear_error_mm,
                test.map_or(f64::NAN, |t| t.scale_mm),
                detail.record.termination,
                detail.record.iterations,
            );
            let mut shown: Vec<usize> = c.bad_shots.iter().chain(&good).copied().collect();
            shown.sort_unstable();
            for k in shown {
                let truth = c.tracker_frame.apply(c.poses[k].real.position());
                let gross: f64 = (0..3)
                    .map(|a| (c.measured[k][a] - truth[a]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let partners: Vec<usize> = c
                    .pairs
                    .iter()
                    .filter_map(|&(a, b)| (a == k).then_some(b).or((b == k).then_some(a)))
                    .take(3)
                    .collect();
                out += &format!(
                    "  row {k:3} {} gross {gross:.3} mm, pair with {partners:?}, statistic {:.2}, offset {:.4} mm, {}\n",
                    if c.bad_shots.contains(&k) { "bad " } else { "good" },
                    test.map_or(f64::NAN, |t| t.statistic[k]),
                    test.map_or(f64::NAN, |t| t.offset_mm[k]),
                    if excluded.contains(&k) { "left out" } else { "kept" },
                );
            }
            Some((run, out))
        })
        .collect();
    let mut lines = lines;
    lines.sort_by_key(|l| l.0);
    println!(
        "{} of {runs} runs ({pairs:?} pairs, {percent} % bad shots) with a bad shot missed or more than one good shot left out",
        lines.len()
    );
    for (_, line) in lines {
        print!("{line}");
    }
}
