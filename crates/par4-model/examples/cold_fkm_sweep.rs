//! The cold FKM against a densely stepped continuation, on random geometries: how many of its
//! answers are another pose than the convention's (none may be), how many rows it refuses, the
//! largest closure error of its answers, and its mean time per call (wall clock: label it as
//! such when the machine is loaded).
//!
//! `cargo run --release -p par4-model --example cold_fkm_sweep -- GEOMETRIES ROWS SEED [cost]`
//!
//! With `cost`, no dense continuation: each row's cold FKM, then a warm FKM from a guess 3 mm
//! and 0.6 deg off, so that `valgrind --tool=callgrind` counts the two on the same rows.
//!
//! Each geometry is the nominal Par4 with every length moved by up to 4 mm, every angle by up
//! to 1 deg and every motor axis tilted by up to 1 deg; each row is a pose drawn uniformly in
//! the simulations' pose box (x +-450, y -500..400, z -700..0 mm, theta +-45 deg) inside that
//! geometry's usable workspace, and its joints. The dense continuation takes 3,000 equal steps
//! of warm Newton along the straight joint path from the home pose.

use std::time::Instant;

use par4_model::{Geometry, Pose, WorkspaceLimits};

#[path = "../benches/support/split_mix.rs"]
mod split_mix;
use split_mix::SplitMix;

#[path = "../tests/support/dense_continuation.rs"]
mod dense;
use dense::dense_continuation;

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let cost_only = args.last().is_some_and(|a| a == "cost");
    if cost_only {
        args.pop();
    }
    let args: Vec<u64> = args
        .iter()
        .map(|a| a.parse().expect("GEOMETRIES ROWS SEED are integers"))
        .collect();
    let [geometries, rows, seed] = args[..] else {
        eprintln!("usage: cold_fkm_sweep GEOMETRIES ROWS SEED");
        std::process::exit(1);
    };
    let mut rng = SplitMix(seed);
    let (mut total, mut wrong, mut refused, mut dense_failed) = (0, 0, 0, 0);
    let mut cold_seconds = 0.0;
    let mut worst_closure_mm = 0.0_f64;
    for _ in 0..geometries {
        let mut k = Geometry::par4_nominal().to_vector();
        for (i, v) in k.iter_mut().enumerate() {
            *v += match par4_model::parameter_kind(i) {
                par4_model::ParameterKind::Length => rng.uniform(-4.0, 4.0),
                par4_model::ParameterKind::Angle => rng.uniform(-1.0, 1.0).to_radians(),
            };
        }
        let mut geometry = Geometry::from_vector(&k).expect("a valid geometry");
        for c in &mut geometry.chains {
            c.tilt = rng.uniform(-1.0, 1.0).to_radians();
        }
        let model = geometry.kinematics();
        let mut drawn = 0;
        while drawn < rows {
            let pose = Pose::from_degrees(
                rng.uniform(-450.0, 450.0),
                rng.uniform(-500.0, 400.0),
                rng.uniform(-700.0, 0.0),
                rng.uniform(-45.0, 45.0),
            );
            if !model.in_workspace(&pose, &WorkspaceLimits::default()) {
                continue;
            }
            let Ok(q) = model.ikm(&pose) else { continue };
            drawn += 1;
            total += 1;
            let started = Instant::now();
            let cold = model.fkm_cold(&q);
            cold_seconds += started.elapsed().as_secs_f64();
            if cost_only {
                let guess = Pose::new(pose.x + 2.0, pose.y - 2.0, pose.z + 1.0, pose.theta + 0.01);
                let _ = std::hint::black_box((cold, model.fkm(&q, &guess)));
                continue;
            }
            let Ok(cold) = cold else {
                refused += 1;
                continue;
            };
            worst_closure_mm = model
                .closure_errors_mm(&cold, &q)
                .iter()
                .fold(worst_closure_mm, |m, e| m.max(e.abs()));
            match dense_continuation(&model, &q, 3_000) {
                None => dense_failed += 1,
                Some(dense) => {
                    let gap = ((cold.x - dense.x).powi(2)
                        + (cold.y - dense.y).powi(2)
                        + (cold.z - dense.z).powi(2))
                    .sqrt()
                    .max(geometry.h * (cold.theta - dense.theta).abs());
                    if gap > 1e-6 {
                        wrong += 1;
                        println!("another pose: joints {q:?}, cold {cold:?}, dense {dense:?}");
                    }
                }
            }
        }
    }
    println!(
        "{total} rows on {geometries} geometries: {wrong} cold FKM answers off the dense continuation's pose, {refused} refused with an error, {dense_failed} answers the dense continuation could not check; largest closure error of an answer {worst_closure_mm:.2e} mm; cold FKM {:.2} us per call (wall clock)",
        1e6 * cold_seconds / total as f64
    );
}
