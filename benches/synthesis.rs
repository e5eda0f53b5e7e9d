//! Designs and sweeps, and the cost of a dense quasi-Newton iteration at 486 parameters.
//!
//! `cargo bench --bench synthesis` — groups:
//! - `design`: one `bb` and one `bfgs` design of Table I start 0 (paper stopping rule);
//! - `sweep`: the whole Table I sweep (40 starts x {bb, bfgs}) on every core;
//! - `quasi_newton_486`: 5 iterations of argmin's `BFGS` and of ours on a cheap
//!   486-dimensional quadratic, so the update itself is what is timed.

use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::BFGS;
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use trajbench::objective::Objective;
use trajbench::problem::Problem;
use trajbench::solvers::{minimize, Method, Settings, StopRule};
use trajbench::synthesis::{design, settings_of, sweep, Starts, SweepPlan};

fn table1() -> Problem {
    Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-table1.toml")).expect("bundled problem")
}

fn designs(c: &mut Criterion) {
    let s = table1();
    let st = settings_of(&s).expect("settings");
    let mut group = c.benchmark_group("design");
    group.sample_size(10);
    for m in [Method::Bb, Method::Bfgs] {
        group.bench_function(format!("table1_start0_{m}"), |b| {
            b.iter(|| {
                black_box(
                    design(&s, m, Starts::One(0), None, &st, &mut |_| {})
                        .expect("design")
                        .breakdown
                        .total,
                )
            })
        });
    }
    group.finish();
}

fn sweeps(c: &mut Criterion) {
    let s = table1();
    let st = settings_of(&s).expect("settings");
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut group = c.benchmark_group("sweep");
    group.sample_size(10);
    group.bench_function("table1_bb_bfgs", |b| {
        b.iter(|| {
            black_box(
                sweep(&s, &[Method::Bb, Method::Bfgs], &st, jobs, &SweepPlan::default(), &|_, _| {})
                    .expect("sweep")
                    .len(),
            )
        })
    });
    group.finish();
}

/// `f(x) = 1/2 sum_i d_i x_i^2 - sum_i x_i` with `d_i` in [1, 10].
#[derive(Clone)]
struct Diagonal(Vec<f64>);

impl Diagonal {
    fn eval(&self, x: &[f64], g: &mut [f64]) -> f64 {
        let mut f = 0.0;
        for ((gi, xi), di) in g.iter_mut().zip(x).zip(&self.0) {
            *gi = di * xi - 1.0;
            f += 0.5 * di * xi * xi - xi;
        }
        f
    }
}

impl Objective for Diagonal {
    type Solution = ();
    fn dim(&self) -> usize {
        self.0.len()
    }
    fn cost(&self, p: &[f64]) -> f64 {
        self.eval(p, &mut vec![0.0; p.len()])
    }
    fn cost_and_gradient(&self, p: &[f64], g: &mut [f64]) -> f64 {
        self.eval(p, g)
    }
    fn solution(&self, _: &[f64]) {}
}

impl CostFunction for Diagonal {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        Ok(Objective::cost(self, p))
    }
}

impl Gradient for Diagonal {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, p: &Vec<f64>) -> Result<Vec<f64>, argmin::core::Error> {
        let mut g = vec![0.0; p.len()];
        self.eval(p, &mut g);
        Ok(g)
    }
}

fn quasi_newton(c: &mut Criterion) {
    let n = 486;
    let f = Diagonal((0..n).map(|i| 1.0 + 9.0 * i as f64 / n as f64).collect());
    let iters = 5;
    let mut group = c.benchmark_group("quasi_newton_486");
    group.sample_size(10);
    group.bench_function("argmin_bfgs_5_iterations", |b| {
        b.iter(|| {
            let identity: Vec<Vec<f64>> = (0..n).map(|i| (0..n).map(|j| (i == j) as u8 as f64).collect()).collect();
            let solver: BFGS<_, f64> = BFGS::new(MoreThuenteLineSearch::new());
            let r = Executor::new(f.clone(), solver)
                .configure(|s| s.param(vec![0.0; n]).inv_hessian(identity).max_iters(iters))
                .run()
                .expect("argmin BFGS");
            black_box(r.state.best_cost)
        })
    });
    let st = Settings::new(StopRule::Rel, 1e-300)
        .and_then(|s| s.with_max_iter(iters))
        .expect("settings");
    group.bench_function("trajbench_bfgs_5_iterations", |b| {
        b.iter(|| black_box(minimize(&f, Method::Bfgs, vec![0.0; n], &st, &mut |_| {}).expect("bfgs").cost))
    });
    group.finish();
}

criterion_group!(benches, quasi_newton, designs, sweeps);
criterion_main!(benches);
