//! One cost-and-gradient evaluation of the Table I problem (27 states, 18 inputs, 4000
//! steps), and one cost-only evaluation, at the spec's reference gain K_ref.
//!
//! `cargo bench --bench evaluation`

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use trajbench::linalg::ColMat;
use trajbench::objective::Objective;
use trajbench::scenario::Scenario;

fn evaluation(c: &mut Criterion) {
    let s = Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-table1.toml")).expect("bundled problem");
    let fb = s.feedback(Some(0)).expect("start 0");
    let k = ColMat::from_fn(s.nu(), s.nx(), |a, b| 0.001 * (((7 * a + 3 * b) % 11) as f64 - 5.0));
    let p = fb.params(&k);
    let mut g = vec![0.0; fb.dim()];
    let mut group = c.benchmark_group("table1_start0");
    group.bench_function("cost_and_gradient", |b| {
        b.iter(|| black_box(fb.cost_and_gradient(black_box(&p), &mut g)))
    });
    group.bench_function("cost", |b| b.iter(|| black_box(fb.cost(black_box(&p)))));
    group.finish();
}

criterion_group!(benches, evaluation);
criterion_main!(benches);
