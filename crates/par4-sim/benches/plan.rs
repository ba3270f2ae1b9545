//! The planner's selection: 120 poses out of 5000 candidates by the D criterion (greedy, then
//! exchange passes), with the candidates generated once outside the timing.

use criterion::{Criterion, criterion_group, criterion_main};
use par4_sim::plan::{PlanConfig, generate_candidates, select_poses};

fn select_5000_120(c: &mut Criterion) {
    let config = PlanConfig {
        points: 120,
        candidates: 5000,
        ..PlanConfig::default()
    };
    let candidates = generate_candidates(&config).expect("candidates").candidates;
    let mut group = c.benchmark_group("plan");
    group.sample_size(10);
    group.bench_function("select_5000_120", |b| {
        b.iter(|| select_poses(&config, std::hint::black_box(&candidates)))
    });
    group.finish();
}

criterion_group!(benches, select_5000_120);
criterion_main!(benches);
