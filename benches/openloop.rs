//! The open-loop baseline on IV-C: one cost-and-gradient evaluation of the input
//! sequence, one Hessian-vector product (cached base pass and fresh), a full
//! single-shooting run (L-BFGS and newton-tr), a full transcription run, one Clarabel QP, and
//! DDP (Gauss-Newton, default tolerance and 1e-12).
//!
//! `cargo bench --bench openloop`

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use trajbench::baseline::{ddp, shooting, transcription, DdpSettings, Transcription, TranscriptionSettings, SHOOTING_METHOD};
use trajbench::objective::Objective;
use trajbench::problem::Problem;
use trajbench::solvers::{Method, Settings, StopRule};

fn ivc() -> Problem {
    Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-openloop.toml")).expect("bundled problem")
}

fn openloop(c: &mut Criterion) {
    let s = ivc();
    let ol = s.open_loop(0).expect("start 0");
    let n = ol.dim();
    let u: Vec<f64> = (0..n).map(|i| 1e-3 * ((i % 13) as f64 - 6.0)).collect();
    let mut g = vec![0.0; n];
    let mut group = c.benchmark_group("ivc_openloop");
    group.bench_function("cost_and_gradient", |b| {
        b.iter(|| black_box(ol.cost_and_gradient(black_box(&u), &mut g)))
    });
    // One Hessian-vector product at a point whose base pass is cached (a CG solve's
    // products), and at a fresh point (base pass included).
    let v: Vec<f64> = (0..n).map(|i| ((i % 7) as f64 - 3.0) / 3.0).collect();
    let mut hv = vec![0.0; n];
    group.bench_function("hessian_product", |b| {
        b.iter(|| {
            black_box(
                ol.hessian_product(black_box(&u), &v, &mut hv, trajbench::objective::Curvature::Exact)
                    .expect("second order"),
            )
        })
    });
    let points = [u.clone(), u.iter().map(|x| 1.01 * x).collect::<Vec<f64>>()];
    let mut which = 0;
    group.bench_function("hessian_product_fresh", |b| {
        b.iter(|| {
            which = 1 - which;
            black_box(
                ol.hessian_product(&points[which], &v, &mut hv, trajbench::objective::Curvature::Exact)
                    .expect("second order"),
            )
        })
    });
    group.sample_size(10);
    // The README's shooting figures were measured under |dJ|/|J| < 1e-10 (the default
    // rule before the stationary one): one fixed path for ours against argmin's
    // bookkeeping, whatever the default.
    let st = Settings::new(StopRule::Rel, 1e-10)
        .and_then(|s| s.with_max_iter(20_000))
        .and_then(|s| s.with_memory(5))
        .expect("settings");
    group.bench_function("shooting_newton_tr", |b| {
        b.iter(|| black_box(shooting(&ol, vec![0.0; n], Method::NewtonTr, &st).expect("shooting").cost))
    });
    group.bench_function("shooting", |b| {
        b.iter(|| black_box(shooting(&ol, vec![0.0; n], SHOOTING_METHOD, &st).expect("shooting").cost))
    });
    // The same iteration with argmin's L-BFGS bookkeeping, and both to |dJ|/|J| < 1e-12.
    group.bench_function("shooting_argmin_lbfgs", |b| {
        b.iter(|| black_box(shooting(&ol, vec![0.0; n], Method::Lbfgs, &st).expect("shooting").cost))
    });
    let tight = st.clone().with_tolerance(1e-12).expect("a valid tolerance");
    group.bench_function("shooting_tol_1e-12", |b| {
        b.iter(|| black_box(shooting(&ol, vec![0.0; n], SHOOTING_METHOD, &tight).expect("shooting").cost))
    });
    let t = Transcription::new(&s, 0).expect("transcription");
    group.bench_function("transcription", |b| {
        b.iter(|| {
            black_box(
                transcription(&t, &ol, vec![0.0; n], &TranscriptionSettings::default())
                    .expect("transcription")
                    .cost,
            )
        })
    });
    let st_ddp = DdpSettings::default();
    group.bench_function("ddp", |b| b.iter(|| black_box(ddp(&ol, vec![0.0; n], &st_ddp).expect("ddp").cost)));
    let st_tight = DdpSettings::new(1e-12, 1000, trajbench::cost::Curvature::GaussNewton).expect("settings");
    group.bench_function("ddp_tol_1e-12", |b| {
        b.iter(|| black_box(ddp(&ol, vec![0.0; n], &st_tight).expect("ddp").cost))
    });
    group.bench_function("lq_relaxation_qp", |b| b.iter(|| black_box(t.lq_relaxation().expect("qp").1)));
    group.finish();
}

criterion_group!(benches, openloop);
criterion_main!(benches);
