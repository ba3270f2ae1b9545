//! Identifications of campaign_a (the paper's 22 parameters from the nominal), repeated, for
//! instruction counts and timings of exactly what the `identify` benchmarks run:
//!
//!     cargo build --release -p par4-identify --example campaign_a
//!     target/release/examples/campaign_a [two-stage|nominal] [consecutive|all] [REPETITIONS] [TOLERANCE]
//!
//! TOLERANCE, when given, is the solver's ftol and xtol (default 1e-12): how far below the
//! defaults the optimum still moves.
//!
//! Under `valgrind --tool=callgrind --toggle-collect='*identify_distances*'` with
//! `RAYON_NUM_THREADS=1`, the count divided by the repetitions is the instructions of one
//! identification. Prints the worst difference from the reference optimum, the termination and
//! the median time per identification.

use std::path::PathBuf;
use std::time::Instant;

use par4_identify::{
    Campaign, CsvFormat, IdentifyOptions, PairSelection, Start, identify_distances,
    read_measurements,
};
use par4_model::{Geometry, ParameterKind, parameter_kind};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let start = match args.first().map(String::as_str).unwrap_or("two-stage") {
        "two-stage" => Start::Inverse,
        "nominal" => Start::Nominal,
        other => return Err(format!("unknown start {other:?} (two-stage or nominal)").into()),
    };
    let (selection, optimum_file) = match args.get(1).map(String::as_str).unwrap_or("consecutive") {
        "consecutive" => (PairSelection::Consecutive, "optimum_consecutive.toml"),
        "all" => (PairSelection::All, "optimum_all_pairs.toml"),
        other => return Err(format!("unknown pairs {other:?} (consecutive or all)").into()),
    };
    let repetitions: usize = args.get(2).map_or(Ok(1), |s| s.parse())?;
    let tolerance: Option<f64> = args.get(3).map(|s| s.parse()).transpose()?;

    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let nominal = Geometry::load(fixtures.join("par4_nominal.toml"))?;
    let optimum = Geometry::load(fixtures.join("campaign_a").join(optimum_file))?;
    let data = read_measurements(
        &fixtures.join("campaign_a/points.csv"),
        &CsvFormat::default(),
    )?;
    let campaign = Campaign::from_measurements(&data)?;
    let pairs = selection.pairs(data.len())?;
    let mut options = IdentifyOptions {
        start,
        ..IdentifyOptions::default()
    };
    if let Some(tolerance) = tolerance {
        options.solver.ftol = tolerance;
        options.solver.xtol = tolerance;
    }

    let mut seconds = Vec::with_capacity(repetitions);
    let mut last = None;
    for _ in 0..repetitions.max(1) {
        let started = Instant::now();
        let result = identify_distances(&nominal, &campaign, &pairs, &options)?;
        seconds.push(started.elapsed().as_secs_f64());
        last = Some(result);
    }
    let result = last.expect("at least one repetition");
    let (got, want) = (result.geometry.to_vector(), optimum.to_vector());
    let (mut worst_mm, mut worst_deg) = (0.0_f64, 0.0_f64);
    for i in 0..got.len() {
        let error = (got[i] - want[i]).abs();
        match parameter_kind(i) {
            ParameterKind::Length => worst_mm = worst_mm.max(error),
            ParameterKind::Angle => worst_deg = worst_deg.max(error.to_degrees()),
        }
    }
    seconds.sort_by(f64::total_cmp);
    if let Some(stage) = &result.inverse_stage {
        println!(
            "inverse stage: {:?} after {} iterations",
            stage.termination, stage.iterations
        );
    }
    println!(
        "{:?} from {start:?}, {} pairs: {:?} after {} iterations ({} residual evaluations), worst difference from {optimum_file} {worst_mm:.2e} mm / {worst_deg:.2e} deg",
        selection,
        pairs.len(),
        result.report.termination,
        result.report.iterations,
        result.report.residual_evaluations
    );
    // The sum of squares at the result and at the reference optimum, both evaluated the same
    // way: the FKM of every row under each geometry, from the result's poses.
    let distance = |a: [f64; 3], b: [f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let sum_of_squares = |geometry: &Geometry| -> Option<f64> {
        let model = geometry.kinematics();
        let poses: Option<Vec<_>> = campaign
            .joints()
            .iter()
            .zip(&result.poses)
            .map(|(q, pose)| model.fkm(q, pose).ok())
            .collect();
        let poses = poses?;
        Some(
            pairs
                .iter()
                .map(|&(a, b)| {
                    let model = distance(poses[a].position(), poses[b].position());
                    let measured = distance(campaign.points()[a], campaign.points()[b]);
                    (model - measured).powi(2)
                })
                .sum(),
        )
    };
    if let (Some(at_result), Some(at_reference)) =
        (sum_of_squares(&result.geometry), sum_of_squares(&optimum))
    {
        println!(
            "sum of squares: {at_result:.15e} at the result, {at_reference:.15e} at {optimum_file} (relative difference {:.1e})",
            (at_result - at_reference) / at_reference
        );
    }
    println!(
        "time per identification over {} repetitions: median {:.4} ms (min {:.4} ms)",
        seconds.len(),
        1e3 * seconds[seconds.len() / 2],
        1e3 * seconds[0]
    );
    Ok(())
}
