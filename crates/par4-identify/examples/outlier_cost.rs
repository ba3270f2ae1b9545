//! The outlier bench's campaigns (campaign_a: 120 points, 60 consecutive pairs, the paper's
//! 22 parameters), clean or with the bench's 4 shots moved by 1.5 to 2.9 mm, identified with
//! `outliers = "keep"` or `"exclude"`.
//!
//! One `identify`, for instruction counts under `valgrind --tool=callgrind` (repeatable on a
//! loaded machine, unlike wall-clock time):
//!
//! ```sh
//! cargo build --release -p par4-identify --example outlier_cost
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/outlier_cost clean exclude
//! ```
//!
//! `outlier_cost CAMPAIGN ratio ROUNDS REPETITIONS` times the two handlings in alternation
//! instead: each round runs REPETITIONS identifications with `keep`, then as many with
//! `exclude`, and prints the ratio of their medians; the median of the rounds' ratios follows.
//! On a machine whose speed drifts (a shared virtual machine), two benchmarks run one after
//! the other can fall in different phases, while the two halves of a round rarely do.

use std::path::PathBuf;
use std::time::Instant;

use par4_identify::{
    Campaign, CsvFormat, IdentifyOptions, OutlierHandling, OutlierOptions, PairSelection, identify,
    read_measurements,
};
use par4_model::Geometry;

/// The gross errors of the spoiled campaign, as in `benches/outliers.rs`: rows and moves (mm).
const BAD: [(usize, [f64; 3]); 4] = [
    (7, [1.2, -0.9, 0.8]),
    (30, [-2.0, 0.5, 1.5]),
    (61, [0.3, 2.2, -0.4]),
    (98, [-1.1, -1.3, -1.9]),
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let spoiled = match args.first().map(String::as_str) {
        Some("four_bad") => true,
        None | Some("clean") => false,
        Some(other) => return Err(format!("unknown campaign {other:?} (clean or four_bad)").into()),
    };
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let nominal = Geometry::load(fixtures.join("par4_nominal.toml"))?;
    let data = read_measurements(
        &fixtures.join("campaign_a/points.csv"),
        &CsvFormat::default(),
    )?;
    let clean = Campaign::from_measurements(&data)?;
    let mut points = clean.points().to_vec();
    if spoiled {
        for (row, offset) in BAD {
            for k in 0..3 {
                points[row][k] += offset[k];
            }
        }
    }
    let campaign = Campaign::new(clean.joints().to_vec(), points)?;
    let pairs = PairSelection::Consecutive.pairs(data.len())?;
    let options = |handling| IdentifyOptions {
        outliers: OutlierOptions {
            handling,
            ..OutlierOptions::default()
        },
        ..IdentifyOptions::default()
    };
    let name = if spoiled { "four_bad" } else { "clean" };

    if args.get(1).map(String::as_str) == Some("ratio") {
        let rounds: usize = args.get(2).map_or(Ok(10), |s| s.parse())?;
        let repetitions: usize = args.get(3).map_or(Ok(200), |s| s.parse())?;
        let median_ms = |handling| -> Result<f64, Box<dyn std::error::Error>> {
            let options = options(handling);
            let mut seconds = Vec::with_capacity(repetitions.max(1));
            for _ in 0..repetitions.max(1) {
                let started = Instant::now();
                identify(&nominal, &campaign, &pairs, &options)?;
                seconds.push(started.elapsed().as_secs_f64());
            }
            seconds.sort_by(f64::total_cmp);
            Ok(seconds[seconds.len() / 2] * 1e3)
        };
        let mut ratios = Vec::with_capacity(rounds);
        for round in 1..=rounds.max(1) {
            let keep = median_ms(OutlierHandling::Keep)?;
            let exclude = median_ms(OutlierHandling::Exclude)?;
            ratios.push(exclude / keep);
            println!(
                "{name} round {round}: keep {keep:.4} ms, exclude {exclude:.4} ms, ratio {:.3}",
                exclude / keep
            );
        }
        ratios.sort_by(f64::total_cmp);
        println!(
            "{name}: median ratio {:.3} over {} rounds (lowest {:.3}, highest {:.3})",
            ratios[ratios.len() / 2],
            ratios.len(),
            ratios[0],
            ratios[ratios.len() - 1]
        );
        return Ok(());
    }

    let handling = match args.get(1).map(String::as_str) {
        Some("keep") => OutlierHandling::Keep,
        None | Some("exclude") => OutlierHandling::Exclude,
        Some(other) => {
            return Err(format!("unknown handling {other:?} (keep, exclude or ratio)").into());
        }
    };
    let found = identify(&nominal, &campaign, &pairs, &options(handling))?;
    let id = &found.identification;
    let mut left_out: Vec<usize> = id
        .outliers
        .iter()
        .filter(|o| o.action == par4_identify::OutlierAction::Excluded)
        .map(|o| o.index)
        .collect();
    left_out.sort_unstable();
    println!(
        "{name} {handling:?}: rows left out {left_out:?}, {}",
        id.report.termination.describe()
    );
    Ok(())
}
