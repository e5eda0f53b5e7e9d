//! One cost-and-gradient evaluation of the Table I problem (27 states, 18 inputs, 4000
//! steps), one cost-only evaluation and one Hessian-vector product (exact and
//! Gauss-Newton), at the spec's reference gain K_ref.
//!
//! Also ring teams of N = 3..24 robots (n = 3, graph mask, T = 40, h = 0.01): block by
//! block where the scenario chooses it, and dense for comparison.
//!
//! And the per-step passes through a `Dynamics` (a nonlinear plant's path) against the
//! LTI kernels on the same plant.
//!
//! And the real Schur form behind the Lyapunov equations of J_inf, by both QR iterations.
//!
//! `cargo bench --bench evaluation`

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use trajbench::linalg::ColMat;
use trajbench::objective::Objective;
use trajbench::problem::Problem;

fn evaluation(c: &mut Criterion) {
    let s = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-table1.toml")).expect("bundled problem");
    let fb = s.feedback(Some(0)).expect("start 0");
    let k = ColMat::from_fn(s.nu(), s.nx(), |a, b| 0.001 * (((7 * a + 3 * b) % 11) as f64 - 5.0));
    let p = fb.params(&k);
    let mut g = vec![0.0; fb.dim()];
    let mut group = c.benchmark_group("table1_start0");
    group.bench_function("cost_and_gradient", |b| {
        b.iter(|| black_box(fb.cost_and_gradient(black_box(&p), &mut g)))
    });
    group.bench_function("cost", |b| b.iter(|| black_box(fb.cost(black_box(&p)))));
    // One Hessian-vector product at a fixed gain (the base pass cached, as in a CG
    // solve: one tangent pass per product), exact and Gauss-Newton.
    let v: Vec<f64> = (0..fb.dim()).map(|i| ((i * 7 % 13) as f64 - 6.0) / 6.0).collect();
    let mut hv = vec![0.0; fb.dim()];
    for (name, c) in [
        ("hessian_product", trajbench::objective::Curvature::Exact),
        ("gauss_newton_product", trajbench::objective::Curvature::GaussNewton),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| black_box(fb.hessian_product(black_box(&p), black_box(&v), &mut hv, c).expect("second order")))
        });
    }
    // The same product at alternating gains, so every call also redoes the base pass
    // (rollout and adjoint) that CG iterations at one gain share.
    let p2: Vec<f64> = p.iter().map(|x| 1.01 * x).collect();
    let mut flip = false;
    group.bench_function("hessian_product_fresh", |b| {
        b.iter(|| {
            flip = !flip;
            let at = if flip { &p } else { &p2 };
            black_box(
                fb.hessian_product(at, &v, &mut hv, trajbench::objective::Curvature::Exact)
                    .expect("second order"),
            )
        })
    });
    group.finish();
}

/// One Hessian-vector product of IV-C (`problems/paper-openloop.toml`, 27 states, 2000
/// steps) at its LQR gain along its gradient: a planar formation, so the product runs
/// on the 18 in-plane states and 6 inputs it reaches (`Rollout::reduction`), against
/// the same product on all 27 (`without_reduction`).
fn planar(c: &mut Criterion) {
    let s = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-openloop.toml")).expect("bundled problem");
    let k = trajbench::baseline::lqr_gain(&s).expect("lqr");
    let mut group = c.benchmark_group("ivc_planar");
    for (name, fb) in [
        ("hessian_product_reduced", s.feedback(None).expect("objective")),
        (
            "hessian_product_all_states",
            s.feedback(None).expect("objective").without_reduction(),
        ),
    ] {
        let p = fb.params(&k);
        let mut v = vec![0.0; fb.dim()];
        black_box(fb.cost_and_gradient(&p, &mut v));
        let mut hv = vec![0.0; fb.dim()];
        group.bench_function(name, |b| {
            b.iter(|| {
                black_box(
                    fb.hessian_product(black_box(&p), black_box(&v), &mut hv, trajbench::objective::Curvature::Exact)
                        .expect("second order"),
                )
            })
        });
    }
    group.finish();
}

fn teams(c: &mut Criterion) {
    let mut group = c.benchmark_group("ring_team_n3");
    group.sample_size(20);
    for robots in [3, 6, 12, 24] {
        let s = trajbench::problem::team::ring_team(robots, 3, 40.0, 0.01, true, &[[2.0, -1.0]]).expect("generated team");
        let fb = s.feedback(None).expect("objective");
        let k = ColMat::from_fn(s.nu(), s.nx(), |a, b| 0.001 * (((7 * a + 3 * b) % 11) as f64 - 5.0));
        let p = fb.params(&k);
        let mut g = vec![0.0; fb.dim()];
        let path = if fb.structured() { "blocks" } else { "dense" };
        group.bench_function(format!("N{robots}_{path}"), |b| {
            b.iter(|| black_box(fb.cost_and_gradient(black_box(&p), &mut g)))
        });
        if fb.structured() {
            let dense = s.dense_feedback(None).expect("objective");
            group.bench_function(format!("N{robots}_dense"), |b| {
                b.iter(|| black_box(dense.cost_and_gradient(black_box(&p), &mut g)))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, evaluation, planar, teams);

/// A random 100-state, 10-input continuous plant over 4000 steps (T = 40, h = 0.01), one
/// start: cost and gradient with identity weights and with dense Q, R.
fn lti(c: &mut Criterion) {
    use trajbench::problem::lti::{random_plant, RandomPlant};
    let mut group = c.benchmark_group("lti_nx100_nu10");
    group.sample_size(30);
    for dense in [false, true] {
        let spec = RandomPlant {
            nx: 100,
            nu: 10,
            ny: None,
            starts: 1,
            horizon: 40.0,
            step: 0.01,
            dense_weights: dense,
            seed: 1,
        };
        let s = random_plant(&spec).expect("random plant");
        let fb = s.feedback(None).expect("objective");
        let k = ColMat::from_fn(s.nu(), s.ny(), |a, b| 0.01 * (((7 * a + 3 * b) % 11) as f64 - 5.0));
        let p = fb.params(&k);
        let mut g = vec![0.0; fb.dim()];
        let name = if dense { "dense_weights" } else { "identity_weights" };
        group.bench_function(name, |b| b.iter(|| black_box(fb.cost_and_gradient(black_box(&p), &mut g))));
    }
    group.finish();
}

/// The per-step passes through a `Dynamics` against the LTI kernels: the Table I plant
/// (27 states, 4000 steps) given as a `Dynamics` (`Discrete` itself) beside its own fast
/// path, and the nonlinear pendulum of `problems/pendulum.toml` under RK4 (4 starts,
/// 500 steps): its cost and gradient, its Hessian-vector products, and the open loop of
/// one start by iLQR, DDP proper and direct transcription; and the same pendulum
/// written as formulas (`problems/pendulum-nonlinear.toml`).
fn through_dynamics(c: &mut Criterion) {
    use std::sync::Arc;
    use trajbench::model::{Dynamics, InvertedPendulum, Rk4};
    let mut group = c.benchmark_group("dynamics");
    group.sample_size(20);
    let s = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-table1.toml")).expect("bundled problem");
    let k = ColMat::from_fn(s.nu(), s.nx(), |a, b| 0.001 * (((7 * a + 3 * b) % 11) as f64 - 5.0));
    let fast = s.dense_feedback(Some(0)).expect("start 0");
    let general = s.nonlinear_feedback(Arc::new(s.sampled().clone()), Some(0)).expect("start 0");
    let mut g = vec![0.0; k.data.len()];
    group.bench_function("table1_start0_kernels", |b| {
        b.iter(|| black_box(fast.cost_and_gradient(black_box(&k.data), &mut g)))
    });
    group.bench_function("table1_start0_through_dynamics", |b| {
        b.iter(|| black_box(general.cost_and_gradient(black_box(&k.data), &mut g)))
    });
    let p = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/pendulum.toml")).expect("bundled problem");
    let plant: Arc<dyn Dynamics> = Arc::new(Rk4::new(InvertedPendulum::new(9.81, 0.5, 1.0).expect("pendulum"), p.step, 1).expect("rk4"));
    let fb = p.nonlinear_feedback(plant, None).expect("objective");
    let k = [20.0, 6.0];
    let mut g = vec![0.0; 2];
    group.bench_function("pendulum_rk4_cost_and_gradient", |b| {
        b.iter(|| black_box(fb.cost_and_gradient(black_box(&k), &mut g)))
    });
    // The same pendulum written as formulas (problems/pendulum-nonlinear.toml's
    // [dynamics], exmex's parsed expressions and their symbolic derivatives).
    let file = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/pendulum-nonlinear.toml")).expect("bundled problem");
    let formulas = file.dynamics_feedback(None).expect("objective");
    group.bench_function("pendulum_formulas_cost_and_gradient", |b| {
        b.iter(|| black_box(formulas.cost_and_gradient(black_box(&k), &mut g)))
    });
    {
        let (v, mut hv) = ([1.0, -0.5], vec![0.0; 2]);
        formulas
            .hessian_product(&k, &v, &mut hv, trajbench::cost::Curvature::Exact)
            .expect("a product");
        group.bench_function("pendulum_formulas_exact_product", |b| {
            b.iter(|| black_box(formulas.hessian_product(black_box(&k), &v, &mut hv, trajbench::cost::Curvature::Exact)))
        });
        // problems/cart-pole.toml (4 states, 200 steps of 2 RK4 substeps, 4 starts) at
        // its linearisation's LQR gain.
        let cart = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/cart-pole.toml")).expect("bundled problem");
        let fb = cart.dynamics_feedback(None).expect("objective");
        let kc = trajbench::baseline::lqr_gain(&cart).expect("lqr").data;
        let (mut gc, vc, mut hc) = (vec![0.0; 4], [1.0, -0.5, 0.25, 2.0], vec![0.0; 4]);
        group.bench_function("cart_pole_formulas_cost_and_gradient", |b| {
            b.iter(|| black_box(fb.cost_and_gradient(black_box(&kc), &mut gc)))
        });
        fb.hessian_product(&kc, &vc, &mut hc, trajbench::cost::Curvature::Exact)
            .expect("a product");
        group.bench_function("cart_pole_formulas_exact_product", |b| {
            b.iter(|| black_box(fb.hessian_product(black_box(&kc), &vc, &mut hc, trajbench::cost::Curvature::Exact)))
        });
        // The plant of one robustness trial (`compare --trials`): its formulas at other
        // parameter values (5 % heavier pole and cart).
        let field = &cart.nonlinear.as_ref().expect("a [dynamics] plant").field;
        let values: Vec<f64> = field.parameters().iter().map(|(_, v)| 1.05 * v).collect();
        group.bench_function("cart_pole_formulas_with_parameters", |b| {
            b.iter(|| black_box(field.with_parameters(black_box(&values)).expect("finite values")))
        });
    }
    // One Hessian-vector product at a point whose base passes are cached (a CG step of
    // newton-tr or gauss-newton): the exact one calls the plant's second derivatives
    // (RK4's forward-over-reverse, two Jacobian sweeps of its stages per step), the
    // Gauss-Newton one does not call the plant.
    let (v, mut hv) = ([1.0, -0.5], vec![0.0; 2]);
    for (name, curvature) in [
        ("pendulum_rk4_exact_product", trajbench::cost::Curvature::Exact),
        ("pendulum_rk4_gauss_newton_product", trajbench::cost::Curvature::GaussNewton),
    ] {
        fb.hessian_product(&k, &v, &mut hv, curvature).expect("a product");
        group.bench_function(name, |b| {
            b.iter(|| black_box(fb.hessian_product(black_box(&k), &v, &mut hv, curvature)))
        });
    }
    // The open loop of start 2 (released at rest from 1.5 rad) from zero inputs: iLQR,
    // DDP proper and direct transcription, each to its own stopping test.
    use trajbench::baseline::{ddp_through, transcription_through, DdpSettings, Transcription, TranscriptionSettings};
    let plant: Arc<dyn Dynamics> = Arc::new(Rk4::new(InvertedPendulum::new(9.81, 0.5, 1.0).expect("pendulum"), p.step, 1).expect("rk4"));
    let ol = p.nonlinear_open_loop(plant.clone(), 2).expect("start 2");
    let zero = vec![0.0; ol.dim()];
    for (name, curvature) in [
        ("pendulum_ilqr", trajbench::cost::Curvature::GaussNewton),
        ("pendulum_ddp_exact", trajbench::cost::Curvature::Exact),
    ] {
        let st = DdpSettings::new(trajbench::baseline::DDP_TOLERANCE, 1000, curvature).expect("settings");
        group.bench_function(name, |b| b.iter(|| black_box(ddp_through(&ol, zero.clone(), &st).expect("ddp"))));
    }
    let t = Transcription::through(&p, 2, plant).expect("transcription");
    let st = TranscriptionSettings::default();
    group.bench_function("pendulum_transcription", |b| {
        b.iter(|| black_box(transcription_through(&t, &ol, zero.clone(), &st).expect("transcription")))
    });
    group.finish();
}

/// The real Schur form (balancing, Hessenberg reduction, QR, Schur vectors) of a random
/// stable dense matrix by nalgebra's Francis QR and by faer's multishift QR, either side
/// of `trajbench::model::FAER_ORDER`; and one Lyapunov solve on the form.
fn schur(c: &mut Criterion) {
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use trajbench::model::{Schur, SchurAlgorithm};
    let mut group = c.benchmark_group("schur");
    group.sample_size(10);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for n in [64usize, 96, 128, 256] {
        // Entries uniform on [-1, 1); Gershgorin: shifting by the largest absolute row
        // sum makes the matrix stable.
        let a0 = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0f64..1.0));
        let radius = a0.row_iter().map(|r| r.iter().map(|v| v.abs()).sum::<f64>()).fold(0.0, f64::max);
        let a = &a0 - DMatrix::<f64>::identity(n, n) * (radius + 0.5);
        for (name, alg) in [("francis", SchurAlgorithm::Francis), ("multishift", SchurAlgorithm::Multishift)] {
            group.bench_function(format!("{name}_{n}"), |b| {
                b.iter(|| black_box(Schur::with_algorithm(black_box(&a), alg).expect("Schur form")))
            });
        }
        let w = DMatrix::<f64>::identity(n, n);
        let s = Schur::new(&a).expect("Schur form");
        group.bench_function(format!("lyapunov_solve_{n}"), |b| b.iter(|| black_box(s.solve(black_box(&w)))));
    }
    group.finish();
}

criterion_group!(lti_benches, lti, through_dynamics, schur);
criterion_main!(benches, lti_benches);
