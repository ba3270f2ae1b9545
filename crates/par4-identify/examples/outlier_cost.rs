//! One `identify` of the outlier bench's campaigns, for instruction counts under
//! `valgrind --tool=callgrind` (repeatable on a loaded machine, unlike wall-clock time):
//! campaign_a (120 points, 60 consecutive pairs, the paper's 22 parameters), clean or with
//! the bench's 4 shots moved by 1.5 to 2.9 mm, with `outliers = "keep"` or `"exclude"`.
//!
//! ```sh
//! cargo build --release -p par4-identify --example outlier_cost
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/outlier_cost clean exclude
//! ```

use std::path::PathBuf;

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

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let spoiled = matches!(args.first().map(String::as_str), Some("four_bad"));
    let handling = match args.get(1).map(String::as_str) {
        Some("keep") => OutlierHandling::Keep,
        _ => OutlierHandling::Exclude,
    };
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let nominal = Geometry::load(fixtures.join("par4_nominal.toml")).expect("nominal geometry");
    let data = read_measurements(
        &fixtures.join("campaign_a/points.csv"),
        &CsvFormat::default(),
    )
    .expect("campaign_a");
    let clean = Campaign::from_measurements(&data).expect("campaign_a");
    let mut points = clean.points().to_vec();
    if spoiled {
        for (row, offset) in BAD {
            for k in 0..3 {
                points[row][k] += offset[k];
            }
        }
    }
    let campaign = Campaign::new(clean.joints().to_vec(), points).expect("campaign");
    let pairs = PairSelection::Consecutive.pairs(data.len()).expect("pairs");
    let options = IdentifyOptions {
        outliers: OutlierOptions {
            handling,
            ..OutlierOptions::default()
        },
        ..IdentifyOptions::default()
    };
    let found = identify(&nominal, &campaign, &pairs, &options).expect("identification");
    let id = &found.identification;
    let mut left_out: Vec<usize> = id
        .outliers
        .iter()
        .filter(|o| o.action == par4_identify::OutlierAction::Excluded)
        .map(|o| o.index)
        .collect();
    left_out.sort_unstable();
    println!(
        "{} {handling:?}: rows left out {left_out:?}, {}",
        if spoiled { "four_bad" } else { "clean" },
        id.report.termination.describe()
    );
}
