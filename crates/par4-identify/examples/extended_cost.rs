//! One unit of work of the extended model's cost, run once, for instruction counts
//! (`valgrind --tool=callgrind`, repeatable on a loaded machine, unlike wall time):
//!
//! `cargo run --release -p par4-identify --example extended_cost -- WORK [PAIRS] [CAMPAIGN]`
//!
//! - `paper`, `extended`, `auto` with PAIRS `consecutive` (default) or `all`: the identification
//!   from the nominal with the default pipeline, with the paper's 22 parameters, with the
//!   extended model (+ `tilt02`, `tilt13`), or the model selection `model = "auto"` (both fits
//!   and their 2 x 5 fold fits), of CAMPAIGN `tilt` (default: the tilted reference campaign,
//!   `fixtures/reference/tilt/campaign`, 120 points) or `a` (`fixtures/campaign_a`, 120 points
//!   of an untilted robot);
//! - `load`: reads the nominal and the campaign only, the start-up to subtract from the above;
//! - `batch_untilted`, `batch_tilted`: `ikm_batch` then `fkm_batch` (warm, from the exact
//!   poses moved by 5 mm) of 10,000 reachable poses, under the reference data's tilted geometry
//!   (`fixtures/reference/tilt/tilted.toml`, tilts 0.25, -0.18, 0.12, -0.3 deg) or the same
//!   geometry with the tilts set to zero: whether the lane kernels take the tilted geometry at
//!   the paper's cost or hand it to the scalar path; `scalar_untilted`, `scalar_tilted`: the
//!   same work by the scalar `ikm` and `fkm` pose by pose, what a fallback would cost;
//!   `poses_untilted`, `poses_tilted`: the drawing of the poses and guesses alone, to subtract.
//!
//! Prints what it computed, so that the work cannot be optimised away.

use std::path::PathBuf;

use par4_identify::{
    Campaign, CsvFormat, IdentifyOptions, ModelSelectionOptions, PairSelection, ParameterSelection,
    identify, read_measurements, select_model,
};
use par4_model::{Geometry, Joints, Pose, WorkspaceLimits};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let work = args.first().map_or("paper", String::as_str);
    let rule = match args.get(1).map(String::as_str) {
        Some("all") => PairSelection::All,
        _ => PairSelection::Consecutive,
    };
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    match work {
        "batch_untilted" | "batch_tilted" | "scalar_untilted" | "scalar_tilted"
        | "poses_untilted" | "poses_tilted" => {
            let mut geometry =
                Geometry::load(fixtures.join("reference/tilt/tilted.toml")).expect("geometry");
            if work.ends_with("_untilted") {
                for chain in &mut geometry.chains {
                    chain.tilt = 0.0;
                }
            }
            let kernels = match work.split('_').next() {
                Some("batch") => Kernels::Batch,
                Some("scalar") => Kernels::Scalar,
                _ => Kernels::None,
            };
            batch(&geometry, kernels);
        }
        _ => {
            let points = match args.get(2).map(String::as_str) {
                Some("a") => "campaign_a/points.csv",
                _ => "reference/tilt/campaign/points.csv",
            };
            identification(work, rule, &fixtures, points);
        }
    }
}

fn identification(work: &str, rule: PairSelection, fixtures: &std::path::Path, points: &str) {
    let nominal = Geometry::load(fixtures.join("par4_nominal.toml")).expect("nominal geometry");
    let data = read_measurements(&fixtures.join(points), &CsvFormat::default()).expect(points);
    let campaign = Campaign::from_measurements(&data).expect(points);
    let pairs = rule.pairs(campaign.len()).expect("pairs");
    let paper = IdentifyOptions::default();
    match work {
        "load" => println!("loaded {} rows, {} pairs", campaign.len(), pairs.len()),
        "paper" | "extended" => {
            let options = if work == "paper" {
                paper
            } else {
                IdentifyOptions {
                    selection: ParameterSelection::extended_default(),
                    ..IdentifyOptions::default()
                }
            };
            let found = identify(&nominal, &campaign, &pairs, &options)
                .expect("identification")
                .identification;
            println!(
                "{work}, {points}, {} pairs: rms after {:.4} mm, {} iterations, {}",
                pairs.len(),
                found.after.rms_mm,
                found.report.iterations,
                found.report.termination
            );
        }
        "auto" => {
            let options = ModelSelectionOptions {
                noise_mm: Some(0.015 / 3f64.sqrt()),
                ..ModelSelectionOptions::default()
            };
            let selection = select_model(&nominal, &campaign, &pairs, &paper, &options, None)
                .expect("model selection");
            println!(
                "auto, {points}, {} pairs: {}",
                pairs.len(),
                selection.reason
            );
        }
        other => {
            eprintln!("unknown work `{other}`: see the documentation of the example");
            std::process::exit(1);
        }
    }
}

/// A fixed pseudo-random sequence (SplitMix64), so that both geometries get the same poses.
struct SplitMix(u64);

impl SplitMix {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        let unit = ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * unit
    }
}

/// Which kinematics the poses go through.
#[derive(Clone, Copy, PartialEq)]
enum Kernels {
    Batch,
    Scalar,
    None,
}

fn batch(geometry: &Geometry, kernels: Kernels) {
    const COUNT: usize = 10_000;
    let model = geometry.kinematics();
    let limits = WorkspaceLimits::default();
    let mut rng = SplitMix(7);
    let mut poses = Vec::with_capacity(COUNT);
    while poses.len() < COUNT {
        let pose = Pose::from_degrees(
            rng.uniform(-300.0, 300.0),
            rng.uniform(-330.0, 230.0),
            rng.uniform(-650.0, -200.0),
            rng.uniform(-45.0, 45.0),
        );
        if model.in_workspace(&pose, &limits) {
            poses.push(pose);
        }
    }
    let mut joints = vec![Joints::default(); COUNT];
    model
        .ikm_batch(&poses, &mut joints)
        .expect("reachable poses");
    let guesses: Vec<Pose> = poses
        .iter()
        .map(|p| {
            let d = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            ];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
            Pose::new(
                p.x + 5.0 * d[0] / n,
                p.y + 5.0 * d[1] / n,
                p.z + 5.0 * d[2] / n,
                p.theta,
            )
        })
        .collect();
    let mut joints = vec![Joints::default(); COUNT];
    let mut found = vec![Pose::default(); COUNT];
    match kernels {
        Kernels::Batch => {
            model
                .ikm_batch(&poses, &mut joints)
                .expect("reachable poses");
            model
                .fkm_batch(&joints, &guesses, &mut found)
                .expect("the FKM of reachable poses");
        }
        Kernels::Scalar => {
            for ((pose, q), (guess, out)) in poses
                .iter()
                .zip(joints.iter_mut())
                .zip(guesses.iter().zip(found.iter_mut()))
            {
                *q = model.ikm(pose).expect("a reachable pose");
                *out = model.fkm(q, guess).expect("the FKM of a reachable pose");
            }
        }
        Kernels::None => {
            println!("{COUNT} poses and guesses drawn");
            return;
        }
    }
    let worst = poses
        .iter()
        .zip(&found)
        .map(|(a, b)| {
            let (p, q) = (a.position(), b.position());
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        })
        .fold(0.0_f64, f64::max);
    println!("{COUNT} poses: IKM then FKM, largest round trip {worst:.3e} mm");
}
