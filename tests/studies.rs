//! One test per typed study: each checks the study's result (not its Markdown) against
//! numbers recomputed here, by another path where one exists.

use trajbench::baseline::{ddp, DdpSettings, OpenLoopMethod, ShootingCoordinates, Transcription};
use trajbench::linalg::ColMat;
use trajbench::model::Variant;
use trajbench::objective::Objective;
use trajbench::problem::baselines::Baselines;
use trajbench::problem::Problem;
use trajbench::report::compare_markdown;
use trajbench::robustness::{study, Perturbation};
use trajbench::solvers::{Method, Settings, StopRule, StopToken};
use trajbench::studies::beyond::{decentralised, log_slope, mean_cost, ring_design_problem, robustness, scaling, scaling_problem, SEED};
use trajbench::studies::comparison::{compare, CompareSettings, Contender, PERTURBATIONS};
use trajbench::studies::paper::{
    convergence, discretisation, figure1, table1, CONVERGENCE_METHODS, DISCRETISATION_STEPS, INSIDE_STARTS, TABLE1_METHODS,
};
use trajbench::studies::variants;
use trajbench::synthesis::certificate::{certify, GRADIENT_TOLERANCE};
use trajbench::synthesis::{design, named_gain, settings_of, Starts};

fn load(name: &str) -> Problem {
    Problem::load(format!("{}/problems/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

fn gain(s: &Problem, data: &[f64]) -> ColMat {
    ColMat {
        rows: s.nu(),
        cols: s.ny(),
        data: data.to_vec(),
    }
}

/// The comparison on an output-feedback LTI problem: every row's J recomputed from its
/// gain or inputs, the time-varying policy's J equal to DDP's, the certificates of the
/// rows' gains, and the robustness lines equal to a direct robustness study.
#[test]
fn comparison_rows_and_robustness_lines_recompute() {
    let s = load("two-masses.toml");
    let start = 1;
    let c = compare(&s, start, &CompareSettings::new(200, 12).unwrap()).unwrap();
    let count = |k| c.rows.iter().filter(|r| r.kind == k).count();
    assert_eq!(
        (
            count(Contender::Feedback),
            count(Contender::OpenLoop),
            count(Contender::TimeVarying)
        ),
        (6, 6, 1)
    );
    let fb = s.feedback(Some(start)).unwrap();
    let ol = s.open_loop(start).unwrap();
    for r in &c.rows {
        match r.kind {
            Contender::Feedback => {
                let j = fb.breakdown(&gain(&s, &r.result)).total;
                assert!(rel(r.cost, j) < 1e-12, "{} {}: {} vs {j}", r.method, r.init, r.cost);
                let cert = r.certificate.as_ref().expect("feedback rows are certified");
                assert!(rel(cert.cost, j) < 1e-12);
            }
            _ => {
                // The nominal inputs, absolute, `nu x (steps+1)`; the objective is in
                // deviations from u_e (zero here).
                let j = ol.cost(&r.result);
                assert!(rel(r.cost, j) < 1e-10, "{} {} {}: {} vs {j}", r.kind, r.method, r.init, r.cost);
            }
        }
    }
    let tv = c.best(Contender::TimeVarying).unwrap();
    let own = c.row(Contender::OpenLoop, "ddp", "zero").unwrap();
    assert!(rel(tv.cost, own.cost) < 1e-10, "{} vs {}", tv.cost, own.cost);
    let (best_fb, best_ol) = (c.best(Contender::Feedback).unwrap(), c.best(Contender::OpenLoop).unwrap());
    assert!(best_ol.cost <= best_fb.cost * (1.0 + 1e-9));
    assert_eq!(c.policies.len(), 3);
    assert!(std::ptr::eq(&c.rows[c.policies[0]], best_fb) && std::ptr::eq(&c.rows[c.policies[1]], best_ol));
    // Robustness: nominal line, then one per perturbation; the feedback and open-loop
    // means equal a robustness study on a one-start copy with the same seed.
    assert_eq!(c.robustness.len(), 1 + PERTURBATIONS.len());
    let mut one = s.clone();
    one.starts = vec![s.starts[start].clone()];
    for (line, p) in c.robustness[1..].iter().zip(PERTURBATIONS) {
        let t = study(
            &one,
            &gain(&s, &best_fb.result),
            std::slice::from_ref(&best_ol.result),
            &[],
            &[0],
            p,
            12,
            c.settings.seed(),
        )
        .unwrap();
        assert_eq!(line.cost[0].0, mean_cost(&t.feedback));
        assert_eq!(line.cost[1].0, mean_cost(&t.open_loop));
        assert!(line.cost.iter().all(|(m, p95)| m.is_finite() && p95.is_finite()));
    }
    assert_eq!(c.robustness[0].cost[2].0, tv.cost);
}

/// Table I's study (two starts): each row is the design of its start and method.
#[test]
fn table1_rows_are_their_designs() {
    let mut t1 = load("paper-table1.toml");
    t1.starts.truncate(2);
    let st = settings_of(&t1).unwrap();
    let sweep = table1(&t1, &TABLE1_METHODS, &st, 2).unwrap();
    assert_eq!(sweep.rows.len(), 4);
    for r in &sweep.rows {
        let d = design(&t1, r.method, Starts::One(r.start), None, &st, &mut |_| {}).unwrap();
        assert_eq!(r.cost, Some(d.breakdown.total), "start {} {}", r.start, r.method);
        assert_eq!(r.iterations, d.outcome.iterations);
    }
    let bfgs = sweep.summary(Method::Bfgs).unwrap();
    let costs: Vec<f64> = sweep
        .rows
        .iter()
        .filter(|r| r.method == Method::Bfgs)
        .map(|r| r.cost.unwrap())
        .collect();
    assert!(rel(bfgs.mean_cost, costs.iter().sum::<f64>() / 2.0) < 1e-15);
}

/// Figure 1: the design's J on all design starts, the runs' edge errors and the
/// discretisation study's J_h recomputed on each grid.
#[test]
fn figure1_and_discretisation_recompute() {
    let fig1 = load("paper-fig1.toml");
    let f = figure1(&fig1).unwrap();
    let j = fig1.feedback(None).unwrap().breakdown(&f.design.gain).total;
    assert!(rel(f.design.breakdown.total, j) < 1e-12);
    assert_eq!(f.runs.len(), fig1.holdout.len());
    assert_eq!(f.runs.iter().filter(|r| r.inside).count(), INSIDE_STARTS);
    for r in &f.runs {
        assert_eq!(r.edge_error.len(), fig1.steps() + 1);
        let max = r.edge_error.iter().copied().fold(0.0, f64::max);
        assert!(rel(max, r.metrics.edge_error) < 1e-12, "{max} vs {}", r.metrics.edge_error);
    }
    let (inside, outside) = f.largest_edge_errors();
    assert!(outside > inside, "the paper's claim: {outside} outside, {inside} inside");
    let d = discretisation(&fig1, &f.design.gain).unwrap();
    for (&h, (h2, jh)) in DISCRETISATION_STEPS.iter().zip(&d.points) {
        assert_eq!(h, *h2);
        let again = fig1
            .clone()
            .with_step(h)
            .unwrap()
            .feedback(None)
            .unwrap()
            .breakdown(&f.design.gain)
            .total;
        assert_eq!(*jh, again);
    }
    let d0 = d.points[0].1 - d.points[1].1;
    let d1 = d.points[1].1 - d.points[2].1;
    assert!((d.order(0).unwrap() - (d0 / d1).abs().log2()).abs() < 1e-12);
    // Zero-order hold: first order.
    assert!((d.order(0).unwrap() - 1.0).abs() < 0.2, "{:?}", d.order(0));
}

/// Convergence: every run's final J is the objective at its returned gain, its
/// certificate is the one `certify` gives there, and a checkpoint reads the best of the
/// iterates accepted by then.
#[test]
fn convergence_runs_recompute() {
    let t1 = load("paper-table1.toml");
    let st = Settings::new(StopRule::Stationary, 1e-8)
        .unwrap()
        .with_max_iter(25)
        .unwrap()
        .with_time_limit(60.0)
        .unwrap();
    let c = convergence(&t1, Starts::One(0), &st, 2).unwrap();
    let methods: Vec<Method> = c.runs.iter().map(|r| r.method).collect();
    assert_eq!(methods, CONVERGENCE_METHODS);
    assert_eq!(c.checkpoints(), vec![5.0, 30.0]);
    let obj = t1.feedback(Some(0)).unwrap();
    let dense = t1.dense_feedback(Some(0)).unwrap();
    for r in &c.runs {
        let m = r.method;
        assert!(rel(obj.cost(&r.outcome.params), r.outcome.cost) < 1e-12, "{m}");
        assert!(c.best() <= r.outcome.cost);
        let first = r.outcome.log.first().unwrap().gradient_norm;
        assert!(rel(r.relative_gradient(), r.outcome.gradient_norm / first) < 1e-15, "{m}");
        let again = certify(&t1, &dense, &obj.gain(&r.outcome.params), Some(first), GRADIENT_TOLERANCE).unwrap();
        let cert = r.certificate.as_ref().unwrap();
        assert_eq!((cert.verdict, cert.lambda_min), (again.verdict, again.lambda_min), "{m}");
        let lowest = r.outcome.log.iter().map(|l| l.cost).fold(f64::INFINITY, f64::min);
        assert_eq!(r.at(f64::INFINITY).unwrap().cost, lowest, "{m}");
        assert!(r.at(-1.0).is_none());
        let first_second = r.outcome.log.iter().filter(|l| l.seconds <= 1e-3).map(|l| l.cost);
        assert_eq!(r.at(1e-3).map(|l| l.cost), first_second.reduce(f64::min), "{m}");
    }
}

/// Scaling and decentralised studies: sizes, free entries and design costs recomputed.
#[test]
fn scaling_and_decentralised_recompute() {
    let s = scaling(&[3, 4], 1, 5).unwrap();
    assert_eq!(s.rows.len(), 4);
    for r in &s.rows {
        let p = scaling_problem(r.robots, r.dim).unwrap();
        let fb = p.feedback(Some(0)).unwrap();
        assert_eq!((r.states, r.inputs, r.free), (p.nx(), p.nu(), fb.dim()));
        assert!(rel(fb.cost(&r.design.params), r.design_cost) < 1e-12);
        assert!(r.evaluation_ms > 0.0 && r.dense_ms > 0.0);
    }
    let rows: Vec<_> = s.rows.iter().filter(|r| r.dim == 2).collect();
    let pts: Vec<(f64, f64)> = rows.iter().map(|r| (r.states as f64, r.evaluation_ms)).collect();
    assert_eq!(s.exponents(2).0, log_slope(&pts));
    let d = decentralised(&[4], 20).unwrap();
    assert_eq!(d.rows.len(), 2);
    for r in &d.rows {
        let p = ring_design_problem(r.robots, r.graph).unwrap();
        let j = p.feedback(None).unwrap().breakdown(&r.design.gain).total;
        assert!(rel(j, r.design.breakdown.total) < 1e-12);
    }
    let free = |graph: bool| d.rows.iter().find(|r| r.graph == graph).unwrap().design.outcome.params.len();
    assert!(free(true) < free(false));
}

/// Robustness: the time-varying policy on the nominal plant reproduces DDP's cost to
/// 1e-10 on every start, and the per-design means equal direct studies.
#[test]
fn robustness_study_recomputes() {
    let s = load("two-masses.toml");
    let c = compare(&s, 0, &CompareSettings::new(100, 0).unwrap()).unwrap();
    let fig_gain = gain(&s, &c.best(Contender::Feedback).unwrap().result);
    let r = robustness(&s, &c, &s, &fig_gain, 10).unwrap();
    assert_eq!(r.cases.len(), 2);
    for case in &r.cases {
        assert_eq!(case.nominal.time_varying.len(), s.starts.len());
        for (i, m) in case.nominal.time_varying.iter().enumerate() {
            let ol = s.open_loop(i).unwrap();
            let own = ddp(&ol, vec![0.0; ol.dim()], &DdpSettings::default()).unwrap().cost;
            assert!(rel(m.cost, own) < 1e-10, "start {i}: {} vs {own}", m.cost);
        }
        for (p, t) in &case.perturbed {
            assert_eq!((t.feedback.len(), t.open_loop.len(), t.time_varying.len()), (10, 10, 10), "{p:?}");
        }
    }
    let bfgs = c.row(Contender::Feedback, "bfgs", "zero").unwrap();
    let k = gain(&s, &bfgs.result);
    let first = &r.designs[0];
    assert_eq!(first.label, "bfgs from zero");
    let inputs = trajbench::studies::beyond::open_loop_optima(&s).unwrap();
    for (mean, p) in first.means.iter().zip(PERTURBATIONS) {
        let t = study(&s, &k, &inputs, &[], &[0], p, 10, SEED).unwrap();
        assert_eq!(*mean, mean_cost(&t.feedback), "{p:?}");
    }
    assert!(matches!(PERTURBATIONS[0], Perturbation::Disturbance { .. }));
}

/// The variant study: the derived IV-C open-loop optimum recomputed by DDP, the paper
/// variant's figures equal to the main studies', and the nearest candidate recomputed.
#[test]
fn variant_study_recomputes() {
    let mut t1 = load("paper-table1.toml");
    t1.starts.truncate(2);
    let (fig1, ivc) = (load("paper-fig1.toml"), load("paper-openloop.toml"));
    let derived = variants::figures(&t1, &fig1, &ivc, Variant::Derived, 2, 40).unwrap();
    let dv = ivc.clone().with_variant(Variant::Derived).unwrap();
    let ol = dv.open_loop(0).unwrap();
    let by_ddp = ddp(&ol, vec![0.0; ol.dim()], &DdpSettings::default()).unwrap().cost;
    assert!(rel(derived.ivc_open_loop, by_ddp) < 1e-8, "{} vs {by_ddp}", derived.ivc_open_loop);
    assert!((derived.ivc_open_loop - 7.9326).abs() < 5e-4, "{}", derived.ivc_open_loop);
    let sweep = table1(&t1, &TABLE1_METHODS, &settings_of(&t1).unwrap(), 2).unwrap();
    let fig = figure1(&fig1).unwrap();
    let c = compare(&ivc, 0, &CompareSettings::new(40, 0).unwrap()).unwrap();
    let paper = variants::from_studies(&sweep, &fig, &ivc, &c, 40).unwrap();
    assert_eq!(paper.variant, Variant::Paper);
    assert_eq!(paper.table1[1].mean_cost, sweep.summary(Method::Bfgs).unwrap().mean_cost);
    assert_eq!(paper.figure1_cost, fig.design.breakdown.total);
    assert_eq!(
        paper.ivc_open_loop,
        c.row(Contender::OpenLoop, "transcription", "zero").unwrap().cost
    );
    assert_eq!(
        paper.ivc_feedback.last().unwrap().cost,
        c.row(Contender::Feedback, "bfgs", "zero").unwrap().cost
    );
    let v = variants::study(vec![paper, derived], &Baselines::paper().unwrap());
    for row in &v.rows {
        assert_eq!(
            row.candidates.len(),
            if row.figure.starts_with("IV-C: BFGS") { 6 } else { 2 },
            "{}",
            row.figure
        );
        if let Some(p) = row.paper {
            let best = row.candidates.iter().map(|c| (c.value - p).abs()).fold(f64::INFINITY, f64::min);
            assert_eq!((row.nearest().unwrap().value - p).abs(), best, "{}", row.figure);
        }
    }
    let open = v.rows.iter().find(|r| r.figure == "IV-C: open-loop J").unwrap();
    assert_eq!(open.nearest().unwrap().variant, Variant::Derived);
}

/// `CompareSettings::with_methods`: the static-feedback rows are the methods asked
/// for, each from every warm start, each certified; empty and repeated lists are
/// refused by name.
#[test]
fn comparison_runs_the_static_methods_it_is_given() {
    let s = load("two-masses.toml");
    let st = CompareSettings::new(50, 0).unwrap().with_methods(&[Method::GaussNewton]).unwrap();
    let c = compare(&s, 0, &st).unwrap();
    let feedback: Vec<_> = c.rows.iter().filter(|r| r.kind == Contender::Feedback).collect();
    assert!(
        !feedback.is_empty() && feedback.iter().all(|r| r.method == "gauss-newton"),
        "{feedback:?}"
    );
    assert!(feedback.iter().all(|r| r.certificate.is_some()));
    for init in ["zero", "lqr"] {
        assert!(c.row(Contender::Feedback, "gauss-newton", init).is_some(), "{init}");
    }
    for bad in [vec![], vec![Method::Bfgs, Method::Bb, Method::Bfgs]] {
        let e = CompareSettings::new(50, 0).unwrap().with_methods(&bad).unwrap_err().to_string();
        assert!(e.contains("methods"), "{e}");
    }
}

/// `CompareSettings::with_open_loop`: the open-loop rows are the methods asked for, each
/// from zero and the relaxation; without DDP there is no time-varying feedback, and the
/// robustness lines run the two policies left. Empty and repeated lists are refused.
#[test]
fn comparison_runs_the_open_loop_methods_it_is_given() {
    let s = load("two-masses.toml");
    let st = CompareSettings::new(50, 2).unwrap().with_open_loop(&[OpenLoopMethod::Ddp]).unwrap();
    let c = compare(&s, 0, &st).unwrap();
    let open: Vec<_> = c
        .rows
        .iter()
        .filter(|r| r.kind == Contender::OpenLoop)
        .map(|r| (r.method.as_str(), r.init))
        .collect();
    assert_eq!(open, [("ddp", "zero"), ("ddp", "relaxation")]);
    assert!(c.time_varying.is_some() && c.robustness.iter().all(|l| l.cost.len() == 3));
    let st = CompareSettings::new(50, 2)
        .unwrap()
        .with_open_loop(&[OpenLoopMethod::Transcription])
        .unwrap();
    let c = compare(&s, 0, &st).unwrap();
    assert!(
        c.rows
            .iter()
            .filter(|r| r.kind != Contender::Feedback)
            .all(|r| r.method == "transcription"),
        "{:?}",
        c.rows
    );
    assert!(c.time_varying.is_none() && c.policies.len() == 2);
    assert!(!c.robustness.is_empty() && c.robustness.iter().all(|l| l.cost.len() == 2));
    for bad in [vec![], vec![OpenLoopMethod::Ddp, OpenLoopMethod::Shooting, OpenLoopMethod::Ddp]] {
        let e = CompareSettings::new(50, 0).unwrap().with_open_loop(&bad).unwrap_err().to_string();
        assert!(e.contains("open_loop"), "{e}");
    }
    // Shooting in the Riccati coordinates reaches DDP's optimum from both starts; from
    // zero, in fewer iterations than in the inputs (the LQ cost is |w|^2 in them).
    let runs = |c: ShootingCoordinates| {
        let st = CompareSettings::new(50, 0)
            .unwrap()
            .with_open_loop(&[OpenLoopMethod::Shooting, OpenLoopMethod::Ddp])
            .unwrap()
            .with_shooting_coordinates(c);
        assert_eq!(st.shooting_coordinates(), c);
        compare(&s, 0, &st).unwrap()
    };
    let (riccati, inputs) = (runs(ShootingCoordinates::Riccati), runs(ShootingCoordinates::Inputs));
    let optimum = riccati.row(Contender::OpenLoop, "ddp", "zero").unwrap().cost;
    for init in ["zero", "relaxation"] {
        let r = riccati.row(Contender::OpenLoop, "shooting", init).unwrap();
        assert!(rel(r.cost, optimum) < 1e-8, "{init}: {} against {optimum}", r.cost);
        let i = inputs.row(Contender::OpenLoop, "shooting", init).unwrap();
        assert!(rel(i.cost, optimum) < 1e-8, "{init}: {} against {optimum}", i.cost);
        if init == "zero" {
            assert!(r.iterations < i.iterations, "{} against {}", r.iterations, i.iterations);
        }
    }
}

/// `CompareSettings::with_ddp_hessian(Exact)`: DDP proper on the pendulum (its
/// formulas' second derivatives) reaches iLQR's optima from both starts, the time-varying
/// row is its policy, and the report says which DDP ran.
#[test]
fn comparison_runs_ddp_with_the_stage_hessians_it_is_given() {
    use trajbench::cost::Curvature;
    let s = load("pendulum-nonlinear.toml");
    let run = |c: Curvature| {
        let st = CompareSettings::new(20, 0)
            .unwrap()
            .with_methods(&[Method::Bfgs])
            .unwrap()
            .with_open_loop(&[OpenLoopMethod::Ddp])
            .unwrap()
            .with_ddp_hessian(c);
        assert_eq!(st.ddp_hessian(), c);
        compare(&s, 1, &st).unwrap()
    };
    let (gn, exact) = (run(Curvature::GaussNewton), run(Curvature::Exact));
    for init in ["zero", "relaxation"] {
        let (a, b) = (
            exact.row(Contender::OpenLoop, "ddp", init).unwrap(),
            gn.row(Contender::OpenLoop, "ddp", init).unwrap(),
        );
        assert!(rel(a.cost, b.cost) < 1e-8, "{init}: {} against {}", a.cost, b.cost);
    }
    let tv = exact.best(Contender::TimeVarying).unwrap();
    assert!(rel(tv.cost, exact.best(Contender::OpenLoop).unwrap().cost) < 1e-8);
    let md = |c: &trajbench::studies::Comparison| compare_markdown(&s, c, &Baselines::default(), "test");
    assert!(md(&exact).contains("DDP (exact stage Hessians: DDP proper)"));
    assert!(md(&gn).contains("DDP (Gauss-Newton backward pass)"));
}

/// `CompareSettings::with_stop`: every run watches the comparison's token. Set before
/// the comparison starts, each run ends at its start (`interrupted`, its warm start as
/// its result), nothing is certified, and the robustness lines are left out, saying so.
#[test]
fn an_interrupted_comparison_stops_every_run() {
    let s = load("two-masses.toml");
    let token = StopToken::new();
    token.request();
    let st = CompareSettings::new(50, 3).unwrap().with_stop(token);
    let c = compare(&s, 0, &st).unwrap();
    assert!(c.rows.len() >= 10, "{:?}", c.rows);
    for r in &c.rows {
        assert_eq!(r.iterations, 0, "{r:?}");
        assert!(r.termination.starts_with("interrupted"), "{r:?}");
        assert!(r.certificate.is_none(), "{r:?}");
    }
    let zero = s.feedback(Some(0)).unwrap().cost(&vec![0.0; s.nu() * s.ny()]);
    assert!(rel(c.row(Contender::Feedback, "bfgs", "zero").unwrap().cost, zero) < 1e-12);
    // The relaxation, solved once for every run, is the warm start synthesize and
    // openloop compute for themselves: the fitted gain and the QP's inputs.
    let fitted = named_gain(&s, "relaxation", Some(0)).unwrap().unwrap();
    let inputs = Transcription::new(&s, 0).unwrap().gauss_newton_relaxation().unwrap();
    let same = |a: &[f64], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-12 * (1.0 + y.abs()));
    for m in ["bfgs", "lbfgs"] {
        assert!(
            same(&c.row(Contender::Feedback, m, "relaxation").unwrap().result, &fitted.data),
            "{m}"
        );
    }
    for m in ["transcription", "shooting", "ddp"] {
        assert!(same(&c.row(Contender::OpenLoop, m, "relaxation").unwrap().result, &inputs), "{m}");
    }
    assert!(c.robustness.is_empty());
    assert!(c.skipped.iter().any(|n| n.contains("interrupted")), "{:?}", c.skipped);
    // Not set, the same settings run (the token is the comparison's own, not the process's).
    let c = compare(&s, 0, &CompareSettings::new(50, 0).unwrap().with_stop(StopToken::new())).unwrap();
    assert!(c.rows.iter().all(|r| !r.termination.starts_with("interrupted")), "{:?}", c.rows);
}

/// The edge-length penalty has a residual form, so its problem gets every contender:
/// the transcription and the relaxation warm starts included, nothing skipped.
#[test]
fn comparison_of_an_edge_length_problem_runs_every_contender() {
    let text = std::fs::read_to_string(format!("{}/problems/paper-openloop.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let text = format!("{text}\n[cost.edge_length]\nweight = 1.0\n");
    let s = Problem::from_toml(&text, "edge.toml", std::path::Path::new(".")).unwrap();
    let c = compare(&s, 0, &CompareSettings::new(5, 0).unwrap()).unwrap();
    assert!(c.skipped.is_empty(), "{:?}", c.skipped);
    assert!(c.row(Contender::OpenLoop, "transcription", "zero").is_some());
    assert!(c.row(Contender::OpenLoop, "transcription", "relaxation").is_some());
    assert!(c.row(Contender::OpenLoop, "shooting", "zero").is_some());
    assert!(c.row(Contender::Feedback, "bfgs", "relaxation").is_some());
}

/// The comparison on a structured gain (`compare --mask`): every warm start comes
/// masked (or projected onto the symmetric class), so every feedback design keeps the
/// structure; a warm start whose closed loop diverges is one skipped run, named, not
/// the end of the comparison. (Before, the LQR warm start was not masked and the
/// comparison of any masked problem failed.)
#[test]
fn comparison_keeps_the_gain_structure_and_skips_a_warm_start_it_cannot_run() {
    let text = std::fs::read_to_string(format!("{}/problems/paper-openloop.toml", env!("CARGO_MANIFEST_DIR")))
        .unwrap()
        .replacen("horizon = 20.0", "horizon = 4.0", 1);
    for structure in ["graph", "symmetric"] {
        let s = Problem::from_toml(&text, "short-ivc.toml", std::path::Path::new("."))
            .unwrap()
            .with_structure(structure)
            .unwrap();
        let c = compare(&s, 0, &CompareSettings::new(5, 0).unwrap()).unwrap();
        let feedback: Vec<_> = c.rows.iter().filter(|r| r.kind == Contender::Feedback).collect();
        assert!(c.row(Contender::Feedback, "bfgs", "zero").is_some(), "{structure}: {:?}", c.skipped);
        for init in ["lqr", "relaxation"] {
            let ran = c.row(Contender::Feedback, "bfgs", init).is_some();
            let skipped = c.skipped.iter().any(|w| w.starts_with(&format!("bfgs from {init}: ")));
            assert!(ran != skipped, "{structure}, {init}: ran {ran}, skipped {:?}", c.skipped);
        }
        for r in &feedback {
            let k = gain(&s, &r.result);
            if let Some(mask) = &s.synthesis.mask {
                let outside = k.data.iter().zip(mask).filter(|(v, free)| !**free && **v != 0.0).count();
                assert_eq!(outside, 0, "{structure}: {} from {} sets entries the mask fixes", r.method, r.init);
            }
            if let Some(t) = &s.synthesis.ties {
                assert!(t.holds(&k), "{structure}: {} from {} is not symmetric", r.method, r.init);
            }
        }
        assert!(feedback.len() >= 4, "{structure}: {} feedback rows", feedback.len());
    }
}

/// A warm start whose closed loop diverges is one skipped run, named, and the rest of
/// the comparison stands. team12-ring (graph mask) at h = 0.05: the masked relaxation
/// gain's J overflows (it is finite, about 1e86, on a 10 s horizon).
#[test]
fn comparison_skips_a_warm_start_whose_closed_loop_diverges() {
    let text = std::fs::read_to_string(format!("{}/problems/team12-ring.toml", env!("CARGO_MANIFEST_DIR")))
        .unwrap()
        .replacen("step = 0.02", "step = 0.05", 1);
    let s = Problem::from_toml(&text, "ring.toml", std::path::Path::new(".")).unwrap();
    let st = CompareSettings::new(5, 0).unwrap().with_methods(&[Method::Bfgs]).unwrap();
    let c = compare(&s, 0, &st).unwrap();
    let skipped: Vec<_> = c.skipped.iter().filter(|w| w.starts_with("bfgs from relaxation: ")).collect();
    assert_eq!(skipped.len(), 1, "{:?}", c.skipped);
    assert!(skipped[0].contains("diverges"), "{}", skipped[0]);
    assert!(c.row(Contender::Feedback, "bfgs", "relaxation").is_none());
    for init in ["zero", "lqr"] {
        let r = c
            .row(Contender::Feedback, "bfgs", init)
            .unwrap_or_else(|| panic!("bfgs from {init} ran"));
        assert!(r.cost.is_finite());
    }
    assert!(c.row(Contender::OpenLoop, "transcription", "relaxation").is_some());
}

/// The comparison's rounding column: each row's figure recomputed from its gain or its
/// inputs; on COMPleib AC11 (open-loop growth e^54) the open-loop rows are noise and the
/// summary says the costs are not comparable instead of stating how much lower the open
/// loop is; on a stable plant every figure is at the unit roundoff and the summary
/// compares.
#[test]
fn the_comparison_says_when_open_loop_costs_are_noise() {
    let md = |s: &Problem, c: &trajbench::studies::Comparison| compare_markdown(s, c, &Baselines::default(), "test");
    let ac11 = load("compleib/AC11.toml");
    let c = compare(&ac11, 0, &CompareSettings::new(5000, 0).unwrap()).unwrap();
    let feedback = ac11.gain_objective(Some(0)).unwrap();
    let ol = ac11.open_loop(0).unwrap();
    for r in &c.rows {
        let again = match r.kind {
            Contender::Feedback => Some(feedback.rounding_sensitivity(&gain(&ac11, &r.result)).unwrap()),
            Contender::OpenLoop => Some(ol.rounding_sensitivity(&r.result)),
            Contender::TimeVarying => None,
        };
        assert_eq!(
            r.rounding.map(f64::to_bits),
            again.map(f64::to_bits),
            "{} {} {}",
            r.kind,
            r.method,
            r.init
        );
    }
    assert!(c.open_loop_rounding() > 1.0, "{:e}", c.open_loop_rounding());
    // The time-varying feedback is DDP's policy at the LQ optimum, below every static gain.
    let (tv, fb) = (c.best(Contender::TimeVarying).unwrap(), c.best(Contender::Feedback).unwrap());
    assert!(
        tv.cost < fb.cost && tv.cost > 0.9 * fb.cost,
        "time-varying {} against static {}",
        tv.cost,
        fb.cost
    );
    let text = md(&ac11, &c);
    assert!(
        text.contains("the open-loop costs are not comparable with it") && !text.contains("the open loop is"),
        "{text}"
    );
    let s = load("two-masses.toml");
    let c = compare(&s, 0, &CompareSettings::new(100, 0).unwrap()).unwrap();
    for r in c.rows.iter().filter(|r| r.kind != Contender::TimeVarying) {
        assert!(r.rounding.unwrap() < 1e-13, "{} {} {}: {:?}", r.kind, r.method, r.init, r.rounding);
    }
    assert!(md(&s, &c).contains("the open loop is"));
}
