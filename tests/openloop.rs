//! The open-loop baseline: its adjoint gradient against central differences, the pure
//! LQ QP against a Riccati recursion, and the two methods meeting at one optimum.

use nalgebra::DMatrix;
use trajbench::baseline::{shooting, transcription, Transcription, TranscriptionSettings, SHOOTING_METHOD};
use trajbench::linalg::SymWeight;
use trajbench::model::zoh;
use trajbench::objective::{gradient_check, Objective};
use trajbench::problem::Problem;
use trajbench::solvers::{Method, Settings, StopRule};

fn ivc(step: f64) -> Problem {
    let s = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-openloop.toml")).unwrap();
    s.with_step(step).unwrap()
}

#[test]
fn open_loop_gradient_matches_central_differences() {
    for step in [0.01, 0.05] {
        let s = ivc(step);
        let ol = s.open_loop(0).unwrap();
        let p: Vec<f64> = (0..ol.dim()).map(|i| 0.05 * (((i * 7919) % 23) as f64 - 11.0) / 11.0).collect();
        let idx: Vec<usize> = (0..ol.dim()).step_by(97).collect();
        // A larger step than for K: J is large here and the entries small, so round-off dominates at 1e-5.
        let c = gradient_check(&ol, &p, Some(&idx), 1e-3);
        assert!(c.normwise < 1e-6 && c.entrywise < 1e-6, "h = {step}: {c:?}");
    }
}

fn dense(w: &SymWeight, n: usize) -> DMatrix<f64> {
    w.to_dense().to_nalgebra().resize(n, n, 0.0)
}

#[test]
fn pure_lq_qp_matches_the_riccati_recursion() {
    let s = ivc(0.02);
    let (nx, nu, n, h) = (s.nx(), s.nu(), s.steps(), s.step);
    let plant = zoh(s.plant.continuous().unwrap(), h);
    let (ad, bd) = (plant.ad.to_nalgebra(), plant.bd.to_nalgebra());
    let (q, r, sm) = (
        dense(&s.weights.state, nx),
        dense(&s.weights.input, nu),
        dense(&s.weights.terminal, nx),
    );
    // J = e_N' S e_N + sum_k w_k (e'Qe + u'Ru), w_0 = w_N = h/2: backward Riccati (u_N = 0 is optimal).
    let mut p = &sm + &q * (0.5 * h);
    for k in (0..n).rev() {
        let w = if k == 0 { 0.5 * h } else { h };
        let g = &r * w + bd.transpose() * &p * &bd;
        let k_gain = g.lu().solve(&(bd.transpose() * &p * &ad)).unwrap();
        p = &q * w + ad.transpose() * &p * &ad - ad.transpose() * &p * &bd * k_gain;
        p = (&p + p.transpose()) * 0.5;
    }
    let x0 = s.starts[0].clone();
    let e0 = nalgebra::DVector::from_iterator(nx, x0.iter().zip(&s.goal_state()).map(|(a, b)| a - b));
    let riccati = (e0.transpose() * &p * &e0)[(0, 0)];
    let t = Transcription::new(&s, 0).unwrap();
    let (u, qp_value) = t.lq_relaxation().unwrap();
    // Clarabel's value omits no constant here (the LQ cost has none): it is J of the LQ problem.
    assert!(((qp_value - riccati) / riccati).abs() < 1e-8, "QP {qp_value} vs Riccati {riccati}");
    // The QP's inputs, simulated, give the same cost without the rigidity part.
    let ol = s.open_loop(0).unwrap();
    let ev = ol.evaluate(&u);
    let names = s.costs().names();
    let rig = names.iter().position(|n| n == "rigidity").unwrap();
    let lq = ev.total - ev.parts[rig];
    assert!(((lq - riccati) / riccati).abs() < 1e-8, "simulated {lq} vs Riccati {riccati}");
}

#[test]
fn transcription_and_shooting_reach_the_same_optimum() {
    let s = ivc(0.05);
    let ol = s.open_loop(0).unwrap();
    let t = Transcription::new(&s, 0).unwrap();
    let tr = transcription(&t, &ol, vec![0.0; ol.dim()], &TranscriptionSettings::default()).unwrap();
    let st = Settings::new(StopRule::Rel, 1e-13).unwrap().with_max_iter(50_000).unwrap();
    let sh = shooting(&ol, vec![0.0; ol.dim()], SHOOTING_METHOD, &st).unwrap();
    // argmin's L-BFGS on the same problem meets them too.
    let ar = shooting(&ol, vec![0.0; ol.dim()], Method::Lbfgs, &st).unwrap();
    assert!(((ar.cost - tr.cost) / tr.cost).abs() < 1e-6, "argmin {} vs {}", ar.cost, tr.cost);
    assert!(tr.max_dynamics_violation < 1e-9, "{}", tr.max_dynamics_violation);
    assert!(
        ((tr.cost - sh.cost) / tr.cost).abs() < 1e-6,
        "transcription {} vs shooting {}",
        tr.cost,
        sh.cost
    );
    assert!(tr.cost < 428.4 * 0.1, "far below the K = 0 cost");
    // From the Gauss-Newton relaxation the SQP ends at the same point.
    let warm = t.gauss_newton_relaxation().unwrap();
    let tr2 = transcription(&t, &ol, warm, &TranscriptionSettings::default()).unwrap();
    assert!(((tr2.cost - tr.cost) / tr.cost).abs() < 1e-6);
}

/// The second-order methods on the input sequence meet the transcription's optimum far
/// closer than L-BFGS does (IV-C on its own grid: newton-tr 9.508477934629553 against
/// the SQP's 9.508477934629632, `trajbench openloop problems/paper-openloop.toml
/// --method shooting --solver newton-tr`), in the inputs and in Riccati coordinates.
#[test]
fn second_order_shooting_meets_the_transcription_optimum() {
    use trajbench::baseline::{solve_open_loop, OpenLoopMethod, OpenLoopOptions};
    let s = ivc(0.05);
    let ol = s.open_loop(0).unwrap();
    let t = Transcription::new(&s, 0).unwrap();
    let tr = transcription(&t, &ol, vec![0.0; ol.dim()], &TranscriptionSettings::default()).unwrap();
    let st = Settings::new(StopRule::Rel, 1e-13).unwrap().with_max_iter(500).unwrap();
    for m in [Method::NewtonTr, Method::GaussNewton] {
        let sh = shooting(&ol, vec![0.0; ol.dim()], m, &st).unwrap();
        assert!(
            ((tr.cost - sh.cost) / tr.cost).abs() < 1e-10,
            "{m}: transcription {} vs {}",
            tr.cost,
            sh.cost
        );
        assert!(sh.iterations < 100, "{m}: {} iterations", sh.iterations);
    }
    for solver in ["newton-tr", "gauss-newton"] {
        let riccati = OpenLoopOptions {
            solver: solver.into(),
            coordinates: "riccati".into(),
            max_iter: 500,
            ..Default::default()
        };
        let r = solve_open_loop(&s, OpenLoopMethod::Shooting, &riccati).unwrap();
        assert!(
            ((tr.cost - r.cost) / tr.cost).abs() < 1e-10,
            "{solver} in Riccati coordinates: transcription {} vs {}",
            tr.cost,
            r.cost
        );
    }
}

/// The transcription builds its QPs from the cost terms' residual layer, so a term with
/// a residual form joins without code of its own: with the edge-length penalty added,
/// the SQP ends where newton-tr on the inputs does.
#[test]
fn transcription_models_the_edge_length_term_through_the_residual_layer() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-openloop.toml")).unwrap();
    let text = format!("{text}\n[cost.edge_length]\nweight = 1.0\n");
    let dir = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/problems"));
    let s = Problem::from_toml(&text, "edge.toml", dir).unwrap().with_step(0.05).unwrap();
    assert!(s.costs().names().iter().any(|n| n == "edge_length"));
    let ol = s.open_loop(0).unwrap();
    let t = Transcription::new(&s, 0).unwrap();
    let tr = transcription(&t, &ol, vec![0.0; ol.dim()], &TranscriptionSettings::default()).unwrap();
    let st = Settings::new(StopRule::Rel, 1e-13).unwrap().with_max_iter(500).unwrap();
    let nt = shooting(&ol, vec![0.0; ol.dim()], Method::NewtonTr, &st).unwrap();
    assert!(
        ((tr.cost - nt.cost) / nt.cost).abs() < 1e-10,
        "transcription {} vs newton-tr {}",
        tr.cost,
        nt.cost
    );
    // The penalty changes the optimum: the problem without it ends elsewhere.
    let plain = ivc(0.05);
    let ol0 = plain.open_loop(0).unwrap();
    let t0 = Transcription::new(&plain, 0).unwrap();
    let tr0 = transcription(&t0, &ol0, vec![0.0; ol0.dim()], &TranscriptionSettings::default()).unwrap();
    assert!(((tr0.cost - tr.cost) / tr.cost).abs() > 1e-8, "{} vs {}", tr0.cost, tr.cost);
}

#[test]
fn riccati_coordinates_give_the_same_inputs_and_a_checked_gradient() {
    for step in [0.01, 0.05] {
        let s = ivc(step);
        let plain = s.open_loop(0).unwrap();
        let ric = s.open_loop(0).unwrap().with_riccati_coordinates(s.riccati_coordinates().unwrap());
        let u: Vec<f64> = (0..ric.dim()).map(|i| 0.05 * (((i * 7919) % 23) as f64 - 11.0) / 11.0).collect();
        // The parameters of u produce u again and cost what u costs in the plain open loop.
        let w = ric.params_of(&u).unwrap();
        let back = ric.solution(&w);
        let worst = back.inputs.data.iter().zip(&u).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-12, "h = {step}: round trip off by {worst}");
        let (a, b) = (ric.cost(&w), plain.cost(&u));
        assert!(((a - b) / b).abs() < 1e-12, "h = {step}: {a} vs {b}");
        let idx: Vec<usize> = (0..ric.dim()).step_by(97).collect();
        let c = gradient_check(&ric, &w, Some(&idx), 1e-3);
        assert!(c.normwise < 1e-6 && c.entrywise < 1e-6, "h = {step}: {c:?}");
        // Without the rigidity terms J is e0'P0 e0 + |w|^2: its gradient at w is 2 w.
        let mut lq = ivc(step);
        lq.team.as_mut().unwrap().rigidity.iter_mut().for_each(|q| *q = 0.0);
        let ric = lq.open_loop(0).unwrap().with_riccati_coordinates(lq.riccati_coordinates().unwrap());
        let mut g = vec![0.0; w.len()];
        let j = ric.cost_and_gradient(&w, &mut g);
        let j0 = ric.cost(&vec![0.0; w.len()]);
        let ww: f64 = w.iter().map(|v| v * v).sum();
        assert!(
            ((j - j0 - ww) / ww).abs() < 1e-10,
            "h = {step}: J(w) - J(0) = {} vs |w|^2 = {ww}",
            j - j0
        );
        let off = g.iter().zip(&w).map(|(gi, wi)| (gi - 2.0 * wi).abs()).fold(0.0, f64::max);
        assert!(off < 1e-10, "h = {step}: gradient differs from 2 w by {off}");
    }
}

/// In Riccati coordinates the Hessian-vector product is `M' H_u M v` (the map to the
/// inputs is affine): against central differences of the gradient, `2 v` without the
/// rigidity terms, symmetric, and `M`, `M'` are the affine map's linear part and its
/// transpose.
#[test]
fn riccati_coordinates_hessian_products_match_central_differences() {
    use trajbench::cost::Curvature;
    use trajbench::objective::hessian_check;
    let s = ivc(0.05);
    let c = s.riccati_coordinates().unwrap();
    let ric = s.open_loop(0).unwrap().with_riccati_coordinates(c.clone());
    let n = ric.dim();
    let w: Vec<f64> = (0..n).map(|i| 0.05 * (((i * 7919) % 23) as f64 - 11.0) / 11.0).collect();
    let v: Vec<f64> = (0..n).map(|i| (((i * 104_729) % 31) as f64 - 15.0) / 15.0).collect();
    let y: Vec<f64> = (0..n).map(|i| (0.37 * i as f64).sin()).collect();
    // M v is the change of the inputs; <M v, y> = <v, M' y>.
    let rollout = ric.rollout();
    let (mut mv, mut mty) = (vec![0.0; n], vec![0.0; n]);
    c.tangent(rollout, &v, &mut mv);
    c.adjoint(rollout, &y, &mut mty);
    let wv: Vec<f64> = w.iter().zip(&v).map(|(a, b)| a + b).collect();
    let (u1, u0) = (ric.inputs_of(&wv), ric.inputs_of(&w));
    let off = mv
        .iter()
        .zip(u1.iter().zip(&u0))
        .map(|(m, (a, b))| (m - (a - b)).abs())
        .fold(0.0, f64::max);
    let scale = mv.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(off <= 1e-12 * scale, "M v against the affine map's difference: {off} of {scale}");
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let (l, r) = (dot(&mv, &y), dot(&v, &mty));
    assert!((l - r).abs() <= 1e-12 * l.abs().max(r.abs()), "<Mv, y> = {l}, <v, M'y> = {r}");
    // The exact product against central differences of the gradient.
    let e = hessian_check(&ric, &w, &v).unwrap();
    assert!(e < 1e-6, "H v in Riccati coordinates: {e}");
    // Both curvatures symmetric: <H v, y> = <v, H y>.
    for curvature in [Curvature::Exact, Curvature::GaussNewton] {
        let (mut hv, mut hy) = (vec![0.0; n], vec![0.0; n]);
        let j = ric.hessian_product(&w, &v, &mut hv, curvature).unwrap();
        assert_eq!(j, ric.cost(&w));
        ric.hessian_product(&w, &y, &mut hy, curvature).unwrap();
        let (l, r) = (dot(&hv, &y), dot(&v, &hy));
        assert!((l - r).abs() <= 1e-9 * l.abs().max(r.abs()), "{curvature:?}: {l} against {r}");
    }
    // Without the rigidity terms the cost is const + |w|^2: H v = 2 v.
    let mut lq = s.clone();
    lq.team.as_mut().unwrap().rigidity.iter_mut().for_each(|q| *q = 0.0);
    let ric = lq.open_loop(0).unwrap().with_riccati_coordinates(lq.riccati_coordinates().unwrap());
    let mut hv = vec![0.0; n];
    ric.hessian_product(&w, &v, &mut hv, Curvature::Exact).unwrap();
    let off = hv.iter().zip(&v).map(|(h, x)| (h - 2.0 * x).abs()).fold(0.0, f64::max);
    assert!(off < 1e-9, "H v differs from 2 v by {off}");
}

/// `init = "lqr"` starts from the finite-horizon LQR loop of the quadratic terms (`w =
/// 0` in Riccati coordinates): on a pure LQ problem that is the optimum, so every method
/// ends there, where from zero inputs the transcription stops 1.1 % above it on a
/// strongly unstable plant (COMPleib NN1, e^36 growth: 8.69024 against 8.59478).
#[test]
fn the_lqr_start_is_the_lq_optimum() {
    use trajbench::baseline::{solve_open_loop, OpenLoopMethod, OpenLoopOptions};
    let nn1 = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/compleib/NN1.toml")).unwrap();
    let run = |method, init: &str, solver: &str, coordinates: &str| {
        let o = OpenLoopOptions {
            init: init.into(),
            solver: solver.into(),
            coordinates: coordinates.into(),
            ..Default::default()
        };
        solve_open_loop(&nn1, method, &o).unwrap().cost
    };
    let optimum = run(OpenLoopMethod::Ddp, "zero", "lbfgs-inplace", "inputs");
    for (method, solver, coordinates) in [
        (OpenLoopMethod::Transcription, "lbfgs-inplace", "inputs"),
        (OpenLoopMethod::Ddp, "lbfgs-inplace", "inputs"),
        (OpenLoopMethod::Shooting, "newton-tr", "riccati"),
        (OpenLoopMethod::Shooting, "lbfgs-inplace", "riccati"),
    ] {
        let j = run(method, "lqr", solver, coordinates);
        assert!(
            ((j - optimum) / optimum).abs() < 1e-12,
            "{method:?} {solver} {coordinates}: {j} against {optimum}"
        );
    }
    let from_zero = run(OpenLoopMethod::Transcription, "zero", "lbfgs-inplace", "inputs");
    assert!(from_zero > optimum * 1.001, "the transcription from zero now reaches {from_zero}");
    // Through a nonlinear plant there are no such coordinates to start from.
    let pendulum = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/pendulum-nonlinear.toml")).unwrap();
    let o = OpenLoopOptions {
        init: "lqr".into(),
        ..Default::default()
    };
    let e = solve_open_loop(&pendulum, OpenLoopMethod::Shooting, &o).unwrap_err().to_string();
    assert!(e.contains("init") && e.contains("`lqr` is for linear plants"), "{e}");
}

/// `OpenLoopResult::rounding` says where an open-loop cost is noise: on a stable plant
/// (IV-C) and on the nonlinear pendulum about the unit roundoff; on COMPleib NN1 (e^36
/// growth) a few digits lost; on AC11 (e^54) every digit, with the warning in the
/// summary. The same run gives the same figure, bit for bit.
#[test]
fn the_rounding_figure_marks_open_loop_costs_the_plant_amplifies() {
    use trajbench::baseline::{solve_open_loop, OpenLoopMethod, OpenLoopOptions};
    let load = |name: &str| Problem::load(format!("{}/problems/{name}.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let ddp = |s: &Problem| solve_open_loop(s, OpenLoopMethod::Ddp, &OpenLoopOptions::default()).unwrap();
    let stable = ddp(&ivc(0.05));
    assert!(stable.rounding < 1e-13, "IV-C: {:e}", stable.rounding);
    let warning = |s: &Problem, r| trajbench::report::open_loop_json(s, r)["warning"].as_str().map(str::to_string);
    assert_eq!(warning(&ivc(0.05), &stable), None);
    let pendulum = load("pendulum-nonlinear");
    let through = solve_open_loop(&pendulum, OpenLoopMethod::Transcription, &OpenLoopOptions::default()).unwrap();
    assert!(through.rounding < 1e-13, "pendulum: {:e}", through.rounding);
    let nn1 = load("compleib/NN1");
    let r = ddp(&nn1);
    assert!(r.rounding > 1e-7 && r.rounding < 1e-4, "NN1: {:e}", r.rounding);
    assert!(warning(&nn1, &r).unwrap().contains("significant digits only"));
    let ac11 = load("compleib/AC11");
    let r = ddp(&ac11);
    assert!(r.rounding > 0.1, "AC11: {:e}", r.rounding);
    assert!(warning(&ac11, &r).unwrap().contains("not reproducible in any digit"));
    assert_eq!(r.rounding.to_bits(), ddp(&ac11).rounding.to_bits());
    // Shooting in Riccati coordinates measures its inputs, simulated open loop.
    let o = OpenLoopOptions {
        init: "lqr".into(),
        solver: "newton-tr".into(),
        coordinates: "riccati".into(),
        ..Default::default()
    };
    let riccati = solve_open_loop(&ac11, OpenLoopMethod::Shooting, &o).unwrap();
    assert!(riccati.rounding > 0.1, "AC11 in Riccati coordinates: {:e}", riccati.rounding);
}
