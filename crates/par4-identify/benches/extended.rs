//! What the extended model (the paper's 22 parameters and the tied tilts `tilt02`, `tilt13`)
//! costs against the paper's model: full identifications from the nominal with the default
//! two-stage pipeline, both ways, of the tilted reference campaign
//! (`fixtures/reference/tilt/campaign`, 120 points) and of campaign_a (120 points of an
//! untilted robot), and the model selection `model = "auto"` (both fits and their 2 x 5 fold
//! fits) on the tilted campaign, with consecutive pairs and with all pairs.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use par4_identify::{
    Campaign, CsvFormat, IdentifyOptions, ModelSelectionOptions, PairSelection, ParameterSelection,
    identify, read_measurements, select_model,
};
use par4_model::Geometry;

fn extended(c: &mut Criterion) {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let nominal = Geometry::load(fixtures.join("par4_nominal.toml")).expect("nominal geometry");
    let load = |points: &str| {
        let data = read_measurements(&fixtures.join(points), &CsvFormat::default()).expect(points);
        Campaign::from_measurements(&data).expect(points)
    };
    let campaign = load("reference/tilt/campaign/points.csv");
    let campaign_a = load("campaign_a/points.csv");
    let paper = IdentifyOptions::default();
    let extended = IdentifyOptions {
        selection: ParameterSelection::extended_default(),
        ..IdentifyOptions::default()
    };
    let auto = ModelSelectionOptions {
        noise_mm: Some(0.015 / 3f64.sqrt()),
        ..ModelSelectionOptions::default()
    };
    let mut group = c.benchmark_group("identify");
    group.sample_size(10);
    for (suffix, rule) in [
        ("consecutive", PairSelection::Consecutive),
        ("all_pairs", PairSelection::All),
    ] {
        let pairs = rule.pairs(campaign.len()).expect("pairs");
        for (name, data) in [("tilt_campaign", &campaign), ("campaign_a", &campaign_a)] {
            for (model, options) in [("paper", &paper), ("extended", &extended)] {
                group.bench_function(format!("{name}_{model}_{suffix}"), |b| {
                    b.iter(|| {
                        let found = identify(&nominal, black_box(data), &pairs, options)
                            .expect("identification");
                        assert!(found.identification.report.termination.converged());
                        found
                    })
                });
            }
        }
        group.bench_function(format!("tilt_campaign_auto_{suffix}"), |b| {
            b.iter(|| {
                select_model(&nominal, black_box(&campaign), &pairs, &paper, &auto, None)
                    .expect("model selection")
            })
        });
    }
    group.finish();
}

criterion_group!(benches, extended);
criterion_main!(benches);
