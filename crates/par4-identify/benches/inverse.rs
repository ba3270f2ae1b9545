//! The inverse (IKM-residual) formulation on simulated campaigns of 120, 1,000 and 10,000
//! points, with its two linear solvers (Schur complement on the thetas, faer's sparse
//! Cholesky), and the two-stage pipeline on campaign_a.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use par4_identify::{
    CsvFormat, IdentifyOptions, LinearSolver, PairSelection, identify_distances, identify_inverse,
    read_measurements,
};
use par4_model::Geometry;

fn inverse(c: &mut Criterion) {
    let nominal = Geometry::par4_nominal();
    let options = IdentifyOptions::default();
    let mut group = c.benchmark_group("inverse");
    group.sample_size(10);
    for points in [120, 1000, 10_000] {
        let mut rng = common::rng(1);
        let truth = common::random_truth(&mut rng, 4.0, 0.5);
        let campaign = common::campaign(&mut rng, truth, points, 0.01);
        for (name, solver) in [
            ("schur", LinearSolver::Schur),
            ("sparse_cholesky", LinearSolver::SparseCholesky),
        ] {
            group.bench_with_input(BenchmarkId::new(name, points), &campaign, |b, c| {
                b.iter(|| {
                    let r = identify_inverse(
                        &nominal,
                        black_box(&c.joints),
                        black_box(&c.points),
                        &[],
                        &options,
                        solver,
                    )
                    .expect("identification");
                    assert!(r.report.termination.converged());
                    r
                })
            });
        }
    }
    group.finish();

    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let data = read_measurements(
        &fixtures.join("campaign_a/points.csv"),
        &CsvFormat::default(),
    )
    .expect("campaign_a");
    let (joints, points) = (data.joints(), data.points());
    let pairs = PairSelection::Consecutive.pairs(data.len()).expect("pairs");
    let mut group = c.benchmark_group("identify");
    group.sample_size(20);
    group.bench_function("campaign_a_two_stage", |b| {
        b.iter(|| {
            identify_distances(
                &nominal,
                black_box(&joints),
                black_box(&points),
                &[],
                &pairs,
                &options,
            )
            .expect("identification")
        })
    });
    group.finish();
}

criterion_group!(benches, inverse);
criterion_main!(benches);
