//! The cost of the non-perfect parallelogram model against the paper's: batch FKM (warm, each
//! guess about 5 mm and 0.5 deg off) and batch IKM on 2,000 reachable poses of the robot of
//! `fixtures/parallelogram/defects.toml`, and the closure sensitivity to the 24 defects at one
//! pose. The paper's batch kernels run on the same geometry without its `[parallelogram]`
//! section.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use par4_model::{Geometry, Joints, PlatePose, Pose, WorkspaceLimits};

const BATCH: usize = 2_000;
const DEFECTS: &str = include_str!("../../../fixtures/parallelogram/defects.toml");

#[path = "support/split_mix.rs"]
mod split_mix;
use split_mix::SplitMix;

fn parallelogram(c: &mut Criterion) {
    let defective = Geometry::from_toml_str(DEFECTS).expect("fixture");
    let perfect = defective.with_parallelogram(None).expect("valid");
    let (model, paper) = (defective.parallelogram_kinematics(), perfect.kinematics());
    let limits = WorkspaceLimits::default();
    let mut rng = SplitMix(7);
    let mut poses = Vec::with_capacity(BATCH);
    while poses.len() < BATCH {
        let pose = Pose::from_degrees(
            rng.uniform(-300.0, 300.0),
            rng.uniform(-330.0, 230.0),
            rng.uniform(-650.0, -200.0),
            rng.uniform(-45.0, 45.0),
        );
        if paper.in_workspace(&pose, &limits) && model.ikm(&pose).is_ok() {
            poses.push(pose);
        }
    }
    let mut joints = vec![Joints::default(); BATCH];
    let mut rotations = vec![[0.0; 3]; BATCH];
    model
        .ikm_batch(&poses, &mut joints, &mut rotations)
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
                p.theta + rng.uniform(-0.5, 0.5).to_radians(),
            )
        })
        .collect();

    let mut group = c.benchmark_group("parallelogram");
    group.throughput(Throughput::Elements(BATCH as u64));
    let mut found = vec![Pose::default(); BATCH];
    group.bench_function("paper_fkm_batch", |b| {
        b.iter(|| {
            paper
                .fkm_batch(
                    black_box(&joints),
                    black_box(&guesses),
                    black_box(&mut found),
                )
                .unwrap()
        })
    });
    let mut plates = vec![PlatePose::default(); BATCH];
    group.bench_function("parallelogram_fkm_batch", |b| {
        b.iter(|| {
            model
                .fkm_batch(
                    black_box(&joints),
                    black_box(&guesses),
                    black_box(&mut plates),
                )
                .unwrap()
        })
    });
    let mut out = vec![Joints::default(); BATCH];
    group.bench_function("paper_ikm_batch", |b| {
        b.iter(|| {
            paper
                .ikm_batch(black_box(&poses), black_box(&mut out))
                .unwrap()
        })
    });
    group.bench_function("parallelogram_ikm_batch", |b| {
        b.iter(|| {
            model
                .ikm_batch(
                    black_box(&poses),
                    black_box(&mut out),
                    black_box(&mut rotations),
                )
                .unwrap()
        })
    });
    group.throughput(Throughput::Elements(1));
    let plate = model.fkm(&joints[17], &poses[17]).unwrap();
    group.bench_function("state_sensitivity_defects_single", |b| {
        b.iter(|| {
            model
                .state_sensitivity_defects(black_box(&plate), black_box(&joints[17]))
                .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, parallelogram);
criterion_main!(benches);
