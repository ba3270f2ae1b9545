//! Planned campaigns against random and boundary ones, on simulated true robots drawn from the
//! plan's prior (the figures of `docs/planning.md`).
//!
//! `cargo run --release -p par4-sim --example planning -- criteria [RUNS]` compares the
//! criteria for 60 poses with all pairs; `... -- table [RUNS] [DESIGN]` prints the median and
//! 95th percentile of the worst parameter errors for N = 30, 60, 120, consecutive and all
//! pairs, random, boundary and planned poses (RUNS simulated robots each, default 200; DESIGN
//! `random`, `boundary` or `plan` prints that design's rows only). Random and boundary poses
//! are drawn anew for every robot from the nominal, the plan is made once. Poses a true robot
//! cannot reach inside the margins are lost, with their pairs, for every design.

use std::time::Instant;

use par4_model::Joints;
use par4_sim::plan::{
    Criterion, PlanConfig, plan, random_reachable_joints, verify_design, verify_designs,
};
use par4_sim::{PairMode, PoseSampling, PoseSelection, nominal_design_joints};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Seed of the simulated robots, other than the plans' seed.
const VERIFY_SEED: u64 = 4242;

/// The paper's design: poses of the nominal with a joint in the outer 20 % of its range
/// (the study's `design = "boundary"` draws them with the same function).
fn boundary_joints(config: &PlanConfig, seed: u64) -> Result<Vec<Joints>, par4_sim::SimError> {
    let sampling = PoseSampling {
        limits: config.limits,
        bounds: config.bounds,
        ..PoseSampling::default()
    };
    nominal_design_joints(
        &config.nominal,
        &sampling,
        &PoseSelection::Boundary {
            outer_fraction: 0.2,
        },
        config.points,
        &mut ChaCha8Rng::seed_from_u64(seed),
    )
}

/// Boundary poses drawn anew for every simulated robot.
fn boundary_row(config: &PlanConfig, label: &str, runs: usize) {
    let v = verify_designs(
        config,
        &|run| boundary_joints(config, 5000 + run as u64),
        runs,
        VERIFY_SEED,
    )
    .expect("verification");
    print_row(label, &v);
}

/// Random reachable poses drawn anew for every simulated robot.
fn random_row(config: &PlanConfig, label: &str, runs: usize) {
    let v = verify_designs(
        config,
        &|run| random_reachable_joints(config, 5000 + run as u64),
        runs,
        VERIFY_SEED,
    )
    .expect("verification");
    print_row(label, &v);
}

fn row(label: &str, config: &PlanConfig, joints: &[Joints], runs: usize) {
    let v = verify_design(config, joints, runs, VERIFY_SEED).expect("verification");
    print_row(label, &v);
}

fn print_row(label: &str, v: &par4_sim::plan::PlanVerification) {
    let (mm, deg) = v.median_worst();
    let (mm95, deg95) = v.p95_worst();
    println!(
        "| {label} | {mm:.4} mm / {deg:.5} deg | {mm95:.4} mm / {deg95:.5} deg | {} | {} |",
        v.lost_poses, v.failed
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let what = args.first().map_or("criteria", String::as_str);
    let runs: usize = args.get(1).and_then(|r| r.parse().ok()).unwrap_or(200);
    // `table RUNS DESIGN` prints the rows of one design only (random, boundary or plan).
    let only = args.get(2).cloned();
    let wanted = |design: &str| only.as_deref().is_none_or(|o| o == design);
    let start = Instant::now();
    match what {
        "criteria" => {
            println!(
                "| design (N = 60, all pairs) | median worst error | p95 worst error | poses lost | failed runs |"
            );
            println!("| --- | --- | --- | ---: | ---: |");
            let base = PlanConfig {
                points: 60,
                pairs: PairMode::All,
                ..PlanConfig::default()
            };
            random_row(&base, "random (drawn anew for every robot)", runs);
            for criterion in [
                Criterion::D,
                Criterion::A,
                Criterion::O1,
                Criterion::O2,
                Criterion::O3,
                Criterion::O4,
            ] {
                let config = PlanConfig {
                    criterion,
                    ..base.clone()
                };
                let planned = plan(&config).expect("plan");
                row(
                    &format!(
                        "plan {} (efficiency {:.2})",
                        criterion.name(),
                        planned.efficiency_vs_random
                    ),
                    &config,
                    &planned.joints,
                    runs,
                );
            }
        }
        "table" => {
            println!(
                "| N, pairs, design | median worst error | p95 worst error | poses lost | failed runs |"
            );
            println!("| --- | --- | --- | ---: | ---: |");
            for points in [30, 60, 120] {
                for (pairs, name) in [
                    (PairMode::Consecutive, "consecutive"),
                    (PairMode::All, "all"),
                ] {
                    let config = PlanConfig {
                        points,
                        pairs,
                        ..PlanConfig::default()
                    };
                    if pairs.pair_count(points) < config.selection.len() {
                        println!(
                            "| {points}, {name} | {} distances for {} parameters: not identifiable | | | |",
                            pairs.pair_count(points),
                            config.selection.len()
                        );
                        continue;
                    }
                    if wanted("random") {
                        random_row(&config, &format!("{points}, {name}, random"), runs);
                    }
                    if wanted("boundary") {
                        boundary_row(&config, &format!("{points}, {name}, boundary"), runs);
                    }
                    if !wanted("plan") {
                        continue;
                    }
                    let planned = plan(&config).expect("plan");
                    row(
                        &format!(
                            "{points}, {name}, plan (efficiency {:.2})",
                            planned.efficiency_vs_random
                        ),
                        &config,
                        &planned.joints,
                        runs,
                    );
                }
            }
        }
        other => {
            eprintln!("unknown study `{other}`: expected `criteria` or `table`");
            std::process::exit(1);
        }
    }
    eprintln!("{:.1} s", start.elapsed().as_secs_f64());
}
