//! IKM and FKM throughput on 10,000 reachable poses of the nominal Par4, single-call costs, and
//! the cost of building a `Kinematics`; group `kinematics_tilted`: the same with the motor axes
//! tilted (the extension of the model).
//!
//! `fkm_batch` is the warm start used inside identification: each guess is within about 5 mm
//! (and 0.5 deg) of the answer.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use par4_model::{Geometry, Joints, Kinematics, Pose, WorkspaceLimits};

const BATCH: usize = 10_000;

#[path = "support/split_mix.rs"]
mod split_mix;
use split_mix::SplitMix;

fn reachable_poses(count: usize) -> Vec<Pose> {
    let model = Geometry::par4_nominal().kinematics();
    let limits = WorkspaceLimits::default();
    let mut rng = SplitMix(7);
    let mut poses = Vec::with_capacity(count);
    while poses.len() < count {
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
    poses
}

fn kinematics(c: &mut Criterion) {
    let model = Geometry::par4_nominal().kinematics();
    let poses = reachable_poses(BATCH);
    let mut joints = vec![Joints::default(); BATCH];
    model
        .ikm_batch(&poses, &mut joints)
        .expect("reachable poses");
    let mut rng = SplitMix(11);
    let guesses: Vec<Pose> = poses
        .iter()
        .map(|p| {
            let mut d = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            ];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
            d = d.map(|v| 5.0 * v / n);
            Pose::new(
                p.x + d[0],
                p.y + d[1],
                p.z + d[2],
                p.theta + rng.uniform(-0.5, 0.5).to_radians(),
            )
        })
        .collect();

    let mut group = c.benchmark_group("kinematics");
    group.throughput(Throughput::Elements(BATCH as u64));
    let mut out = vec![Joints::default(); BATCH];
    group.bench_function("ikm_batch", |b| {
        b.iter(|| {
            model
                .ikm_batch(black_box(&poses), black_box(&mut out))
                .unwrap()
        })
    });
    // The scalar IKM and the fused IKM derivatives pose by pose, as the inverse
    // identification calls them.
    group.bench_function("ikm_loop", |b| {
        b.iter(|| {
            for (pose, q) in black_box(&poses).iter().zip(out.iter_mut()) {
                *q = model.ikm(pose).unwrap();
            }
        })
    });
    let mut derivatives = vec![model.ikm_derivatives(&poses[0]).unwrap(); BATCH];
    group.bench_function("ikm_derivatives_loop", |b| {
        b.iter(|| {
            for (pose, d) in black_box(&poses).iter().zip(derivatives.iter_mut()) {
                *d = model.ikm_derivatives(pose).unwrap();
            }
        })
    });
    let mut found = vec![Pose::default(); BATCH];
    group.bench_function("fkm_batch", |b| {
        b.iter(|| {
            model
                .fkm_batch(
                    black_box(&joints),
                    black_box(&guesses),
                    black_box(&mut found),
                )
                .unwrap()
        })
    });
    group.throughput(Throughput::Elements(1));
    group.bench_function("ikm_single", |b| {
        b.iter(|| model.ikm(black_box(&poses[17])).unwrap())
    });
    group.bench_function("ikm_derivatives_single", |b| {
        b.iter(|| model.ikm_derivatives(black_box(&poses[17])).unwrap())
    });
    // The per-point derivatives of the distance identification, at one pose.
    group.bench_function("closure_jacobian_geometry_single", |b| {
        b.iter(|| model.closure_jacobian_geometry(black_box(&poses[17]), black_box(&joints[17])))
    });
    let mut sensitivity = [[0.0; par4_model::PARAMETER_COUNT]; 4];
    group.bench_function("pose_sensitivity_into_single", |b| {
        b.iter(|| {
            model
                .pose_sensitivity_into(
                    black_box(&poses[17]),
                    black_box(&joints[17]),
                    &mut sensitivity,
                )
                .unwrap();
            black_box(&sensitivity);
        })
    });
    group.bench_function("fkm_single", |b| {
        b.iter(|| {
            model
                .fkm(black_box(&joints[17]), black_box(&guesses[17]))
                .unwrap()
        })
    });
    group.bench_function("fkm_cold_single", |b| {
        b.iter(|| model.fkm_cold(black_box(&joints[17])).unwrap())
    });
    let geometry = Geometry::par4_nominal();
    group.bench_function("kinematics_new", |b| {
        b.iter(|| Kinematics::new(black_box(&geometry)))
    });
    group.finish();

    // The same poses on the nominal robot with its motor axes tilted as in the reference data's
    // tilted geometry (0.25, -0.18, 0.12, -0.3 deg): the extension's formulas.
    let mut tilted = Geometry::par4_nominal();
    for (c, t) in tilted.chains.iter_mut().zip([0.25, -0.18, 0.12, -0.3_f64]) {
        c.tilt = t.to_radians();
    }
    let tilted = tilted.kinematics();
    let mut tilted_joints = vec![Joints::default(); BATCH];
    tilted
        .ikm_batch(&poses, &mut tilted_joints)
        .expect("reachable poses");
    let mut group = c.benchmark_group("kinematics_tilted");
    group.throughput(Throughput::Elements(BATCH as u64));
    group.bench_function("ikm_batch", |b| {
        b.iter(|| {
            tilted
                .ikm_batch(black_box(&poses), black_box(&mut out))
                .unwrap()
        })
    });
    group.bench_function("fkm_batch", |b| {
        b.iter(|| {
            tilted
                .fkm_batch(
                    black_box(&tilted_joints),
                    black_box(&guesses),
                    black_box(&mut found),
                )
                .unwrap()
        })
    });
    group.throughput(Throughput::Elements(1));
    group.bench_function("ikm_single", |b| {
        b.iter(|| tilted.ikm(black_box(&poses[17])).unwrap())
    });
    group.bench_function("ikm_derivatives_single", |b| {
        b.iter(|| tilted.ikm_derivatives(black_box(&poses[17])).unwrap())
    });
    group.bench_function("pose_sensitivity_extended_into_single", |b| {
        let mut out = [[0.0; par4_model::EXTENDED_PARAMETER_COUNT]; 4];
        b.iter(|| {
            tilted
                .pose_sensitivity_extended_into(
                    black_box(&poses[17]),
                    black_box(&tilted_joints[17]),
                    &mut out,
                )
                .unwrap();
            black_box(&out);
        })
    });
    group.bench_function("fkm_single", |b| {
        b.iter(|| {
            tilted
                .fkm(black_box(&tilted_joints[17]), black_box(&guesses[17]))
                .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, kinematics);
criterion_main!(benches);
