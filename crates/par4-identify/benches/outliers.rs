//! The cost of the outlier test in the default pipeline (`identify`): campaign_a (120 points,
//! 60 consecutive pairs, the paper's 22 parameters) clean and with 4 shots moved by 1.5 to
//! 2.9 mm, each with the test (`outliers = "exclude"`, the default) and without it
//! (`outliers = "keep"`, the pipeline as it was before the test).

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use par4_identify::{
    Campaign, CsvFormat, IdentifyOptions, OutlierHandling, OutlierOptions, PairSelection, identify,
    read_measurements,
};
use par4_model::Geometry;

/// The gross errors of the spoiled campaign: rows and moves (mm).
const BAD: [(usize, [f64; 3]); 4] = [
    (7, [1.2, -0.9, 0.8]),
    (30, [-2.0, 0.5, 1.5]),
    (61, [0.3, 2.2, -0.4]),
    (98, [-1.1, -1.3, -1.9]),
];

fn outliers(c: &mut Criterion) {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let nominal = Geometry::load(fixtures.join("par4_nominal.toml")).expect("nominal geometry");
    let data = read_measurements(
        &fixtures.join("campaign_a/points.csv"),
        &CsvFormat::default(),
    )
    .expect("campaign_a");
    let clean = Campaign::from_measurements(&data).expect("campaign_a");
    let mut points = clean.points().to_vec();
    for (row, offset) in BAD {
        for k in 0..3 {
            points[row][k] += offset[k];
        }
    }
    let spoiled = Campaign::new(clean.joints().to_vec(), points).expect("spoiled campaign_a");
    let pairs = PairSelection::Consecutive.pairs(data.len()).expect("pairs");
    let with = |handling| IdentifyOptions {
        outliers: OutlierOptions {
            handling,
            ..OutlierOptions::default()
        },
        ..IdentifyOptions::default()
    };
    let mut group = c.benchmark_group("outliers");
    group.sample_size(20);
    for (name, campaign, handling, excluded) in [
        ("clean_keep", &clean, OutlierHandling::Keep, 0),
        ("clean_exclude", &clean, OutlierHandling::Exclude, 0),
        ("four_bad_keep", &spoiled, OutlierHandling::Keep, 0),
        ("four_bad_exclude", &spoiled, OutlierHandling::Exclude, 4),
    ] {
        let options = with(handling);
        group.bench_function(name, |b| {
            b.iter(|| {
                let found = identify(&nominal, black_box(campaign), &pairs, &options)
                    .expect("identification")
                    .identification;
                assert!(found.report.termination.converged());
                assert_eq!(found.outliers.len(), excluded, "{name}");
                found
            })
        });
    }
    group.finish();
}

criterion_group!(benches, outliers);
criterion_main!(benches);
