//! A plant given as `trajbench::model::Dynamics`: the per-step passes' gradients and
//! exact Hessian-vector products against central differences, the LTI plant through
//! them against the fast kernels, and static gains designed and certified on the
//! nonlinear pendulum.

use std::sync::Arc;
use trajbench::baseline::{
    ddp, ddp_through, lqr_gain, transcription, transcription_through, DdpSettings, Transcription, TranscriptionSettings,
};
use trajbench::cost::Curvature;
use trajbench::linalg::ColMat;
use trajbench::model::{Dynamics, InvertedPendulum, Rk4, VectorField};
use trajbench::objective::{gradient_check, hessian_check, NonlinearFeedback, Objective};
use trajbench::problem::Problem;
use trajbench::rollout::Trajectory;
use trajbench::solvers::{minimize, Method, Settings, StopRule, StopToken, Termination};
use trajbench::synthesis::certificate::{Hessian, Verdict};
use trajbench::synthesis::certify_nonlinear;

fn problem(name: &str) -> Problem {
    Problem::load(format!("{}/problems/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

/// `problems/pendulum.toml`'s plant itself, not its linearisation.
fn pendulum(p: &Problem, substeps: usize) -> Arc<dyn Dynamics> {
    Arc::new(Rk4::new(InvertedPendulum::new(9.81, 0.5, 1.0).unwrap(), p.step, substeps).unwrap())
}

#[test]
fn the_pendulum_file_is_the_linearisation_of_the_nonlinear_plant() {
    let p = problem("pendulum.toml");
    let c = p.plant.continuous().unwrap();
    let f = InvertedPendulum::new(9.81, 0.5, 1.0).unwrap();
    let (mut dx, mut a, mut b) = (vec![0.0; 2], vec![0.0; 4], vec![0.0; 2]);
    trajbench::model::VectorField::jacobians(&f, &[0.0, 0.0], &[0.0], &mut dx, &mut a, &mut b);
    assert_eq!(ColMat::from_nalgebra(&c.a).data, a);
    assert_eq!(ColMat::from_nalgebra(&c.b).data, b);
    assert_eq!(dx, vec![0.0, 0.0]);
}

#[test]
fn gradients_through_a_nonlinear_plant_match_central_differences() {
    let p = problem("pendulum.toml");
    let fb = p.nonlinear_feedback(pendulum(&p, 2), None).unwrap();
    let k = lqr_gain(&p).unwrap();
    for gain in [k.data.clone(), k.data.iter().map(|v| 0.7 * v).collect()] {
        let c = gradient_check(&fb, &gain, None, 1e-5);
        assert!(c.normwise < 1e-6, "feedback: {c:?}");
    }
    let ol = p.nonlinear_open_loop(pendulum(&p, 1), 1).unwrap();
    let m = p.steps() + 1;
    let v: Vec<f64> = (0..m)
        .map(|k| -8.0 * (-(k as f64) / 60.0).exp() + 0.3 * ((k % 7) as f64 - 3.0))
        .collect();
    let picks: Vec<usize> = (0..m).step_by(37).chain([m - 2, m - 1]).collect();
    let c = gradient_check(&ol, &v, Some(&picks), 1e-5);
    assert!(c.normwise < 1e-6, "open loop: {c:?}");
    assert!(c.scale > 0.0);
}

/// Asserts that `a` and `b` have the same cost (1e-11) and gradient (1e-10 of its
/// largest entry) at `p`; returns `b`'s cost.
fn same_cost_and_gradient(a: &dyn ObjectiveCost, b: &dyn ObjectiveCost, p: &[f64]) -> f64 {
    let (mut g1, mut g2) = (vec![0.0; p.len()], vec![0.0; p.len()]);
    let (j1, j2) = (a.both(p, &mut g1), b.both(p, &mut g2));
    assert!((j1 - j2).abs() <= 1e-11 * j2.abs(), "{j1} vs {j2}");
    let scale = g2.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    let worst = g1.iter().zip(&g2).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(worst <= 1e-10 * scale, "{worst:e} of {scale:e}");
    j2
}

/// An [`Objective`]'s cost and gradient and Hessian-vector products, whatever its
/// solution type.
trait ObjectiveCost {
    fn both(&self, p: &[f64], g: &mut [f64]) -> f64;
    fn product(&self, p: &[f64], v: &[f64], out: &mut [f64], curvature: Curvature);
}

impl<O: Objective> ObjectiveCost for O {
    fn both(&self, p: &[f64], g: &mut [f64]) -> f64 {
        self.cost_and_gradient(p, g)
    }

    fn product(&self, p: &[f64], v: &[f64], out: &mut [f64], curvature: Curvature) {
        self.hessian_product(p, v, out, curvature).unwrap();
    }
}

#[test]
fn the_lti_plant_through_the_nonlinear_objectives_is_the_lti_objectives() {
    // Output feedback over four starts, and the open loop.
    let p = problem("two-masses.toml");
    let plant: Arc<dyn Dynamics> = Arc::new(p.sampled().clone());
    let general = p.nonlinear_feedback(plant.clone(), None).unwrap();
    let fast = p.dense_feedback(None).unwrap();
    assert_eq!(general.dim(), fast.dim());
    let k: Vec<f64> = (0..general.dim()).map(|i| 0.4 + 0.3 * ((i * 5 % 3) as f64 - 1.0)).collect();
    let j2 = same_cost_and_gradient(&general, &fast, &k);
    let parts = general.solution(&k).breakdown;
    assert_eq!(parts.starts.len(), 4);
    assert!((parts.total - j2).abs() <= 1e-11 * j2.abs());

    let general = p.nonlinear_open_loop(plant, 2).unwrap();
    let fast = p.open_loop(2).unwrap();
    let v: Vec<f64> = (0..general.dim()).map(|i| ((i * 7 % 13) as f64 - 6.0) / 6.0).collect();
    let j2 = same_cost_and_gradient(&general, &fast, &v);
    let sol = general.solution(&v);
    assert!((sol.evaluation.total - j2).abs() <= 1e-11 * j2.abs());
    assert_eq!(sol.trajectory.states.cols, p.steps() + 1);
}

#[test]
fn a_gain_designed_on_the_nonlinear_pendulum_beats_the_gains_designed_on_its_linearisation() {
    let p = problem("pendulum.toml");
    let fb = p.nonlinear_feedback(pendulum(&p, 1), None).unwrap();
    let lqr = lqr_gain(&p).unwrap();
    let j_lqr = fb.cost(&lqr.data);
    assert!(j_lqr.is_finite());
    // The linear design: the gain designed on the linearisation (the problem itself).
    let settings = Settings::new(StopRule::Rel, 1e-12).unwrap().with_gradient_tolerance(1e-9).unwrap();
    let linear = p.dense_feedback(None).unwrap();
    let on_linear = minimize(&linear, Method::Bfgs, lqr.data.clone(), &settings, &mut |_| {}).unwrap();
    let j_linear_design = fb.cost(&on_linear.params);
    // The nonlinear design, from the LQR gain.
    let out = minimize(&fb, Method::Bfgs, lqr.data.clone(), &settings, &mut |_| {}).unwrap();
    assert!(
        matches!(out.termination, Termination::CostChange | Termination::GradientNorm),
        "{:?}",
        out.termination
    );
    // Both gains designed on the linearisation do worse on the pendulum itself (27.89 for
    // the J_h design, 27.66 for the LQR gain, against 27.15 when this test was written).
    assert!(
        out.cost < 0.99 * j_linear_design.min(j_lqr),
        "{} {} {}",
        out.cost,
        j_linear_design,
        j_lqr
    );
    // It is stationary: the gradient is small against the first.
    let mut g = vec![0.0; 2];
    fb.cost_and_gradient(&lqr.data, &mut g);
    let first = g.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(out.gradient_norm < 1e-6 * first, "{} of {first}", out.gradient_norm);
    // Every start ends near the top: the loop stabilises the nonlinear plant.
    for t in fb.trajectories(&fb.gain(&out.params)) {
        let last = t.states.cols - 1;
        assert!(t.states.get(0, last).abs() < 1e-3, "theta_T = {}", t.states.get(0, last));
    }
}

#[test]
fn a_plant_of_the_wrong_size_tied_gains_and_an_infinite_horizon_are_refused() {
    let p = problem("two-masses.toml");
    let e = p.nonlinear_feedback(pendulum(&p, 1), None).unwrap_err().to_string();
    assert!(e.starts_with("dynamics: size: expected 4 states and 1 inputs"), "{e}");
    let pend = problem("pendulum.toml");
    let long = Arc::new(Rk4::new(InvertedPendulum::new(9.81, 0.5, 1.0).unwrap(), 0.02, 1).unwrap());
    let e = pend.nonlinear_open_loop(long, 0).unwrap_err().to_string();
    assert!(e.contains("step_length") && e.contains("0.01"), "{e}");
    let infinite = pend.as_infinite().unwrap();
    let e = infinite.nonlinear_feedback(pendulum(&pend, 1), None).unwrap_err().to_string();
    assert!(e.contains("time.horizon") && e.contains("finite horizon"), "{e}");
    let team = problem("paper-fig1.toml").with_structure("symmetric").unwrap();
    let e = team
        .nonlinear_feedback(Arc::new(team.sampled().clone()), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("synthesis.mask") && e.contains("symmetric"), "{e}");
}

#[test]
fn a_masked_gain_through_the_lti_plant_is_the_masked_lti_objective() {
    // The decentralised mask of a 12-robot ring, on its first start.
    let p = problem("team12-ring.toml");
    assert!(p.synthesis.mask.is_some());
    let general = p.nonlinear_feedback(Arc::new(p.sampled().clone()), Some(0)).unwrap();
    let fast = p.dense_feedback(Some(0)).unwrap();
    assert_eq!(general.dim(), fast.dim());
    assert!(general.dim() < p.nu() * p.ny());
    let k: Vec<f64> = (0..general.dim()).map(|i| 0.01 * ((i * 7 % 11) as f64 - 5.0)).collect();
    same_cost_and_gradient(&general, &fast, &k);
    let v: Vec<f64> = (0..general.dim()).map(|i| ((i * 3 % 5) as f64 - 2.0) / 2.0).collect();
    same_product(&general, &fast, &k, &v, Curvature::GaussNewton, "masked feedback");
    assert_eq!(general.params(&general.gain(&k)), k);
    // The full gradient holds the fixed entries too.
    let mut full = ColMat::zeros(p.nu(), p.ny());
    general.cost_and_full_gradient(&general.gain(&k), &mut full);
    let mut g = vec![0.0; k.len()];
    general.cost_and_gradient(&k, &mut g);
    assert_eq!(general.params(&full), g);
    assert!(full.data.iter().filter(|v| **v != 0.0).count() > g.len());
}

#[test]
fn ddp_through_the_lti_plant_is_ddp_on_its_kernels() {
    let p = problem("two-masses.toml");
    let plant: Arc<dyn Dynamics> = Arc::new(p.sampled().clone());
    let general = p.nonlinear_open_loop(plant, 1).unwrap();
    let fast = p.open_loop(1).unwrap();
    let st = DdpSettings::default();
    let a = ddp_through(&general, vec![0.0; general.dim()], &st).unwrap();
    let b = ddp(&fast, vec![0.0; fast.dim()], &st).unwrap();
    assert_eq!((a.iterations, a.termination.as_str()), (b.iterations, b.termination.as_str()));
    assert!((a.cost - b.cost).abs() <= 1e-10 * b.cost, "{} vs {}", a.cost, b.cost);
    let (ga, gb) = (&a.policy.as_ref().unwrap().gains, &b.policy.as_ref().unwrap().gains);
    let worst = ga.data.iter().zip(&gb.data).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    assert!(worst <= 1e-8 * gb.max_abs(), "time-varying gains differ by {worst:e}");
}

#[test]
fn ddp_on_the_pendulum_reaches_the_open_loop_optimum_below_the_static_gain() {
    let p = problem("pendulum.toml");
    let start = 2; // released at rest from 1.5 rad
    let ol = p.nonlinear_open_loop(pendulum(&p, 1), start).unwrap();
    let st = DdpSettings::new(1e-13, 1000, trajbench::cost::Curvature::GaussNewton).unwrap();
    let d = ddp_through(&ol, vec![0.0; ol.dim()], &st).unwrap();
    assert_eq!(d.termination, "expected_decrease");
    // Single shooting by L-BFGS on the exact adjoint gradient, from zero, ends at most a
    // few 1e-6 above (it stops on the cost-change rule on the ill-conditioned floor), and
    // DDP's end is stationary.
    let settings = Settings::new(StopRule::Rel, 1e-14).unwrap().with_max_iter(20_000).unwrap();
    let shot = minimize(&ol, Method::LbfgsInPlace, vec![0.0; ol.dim()], &settings, &mut |_| {}).unwrap();
    // Measured: lbfgs 58.5877059 after 724 iterations, DDP 58.5875956 after 16.
    assert!(
        d.cost <= shot.cost * (1.0 + 1e-12) && shot.cost - d.cost <= 1e-5 * d.cost,
        "lbfgs {} vs ddp {}",
        shot.cost,
        d.cost
    );
    let mut g = vec![0.0; ol.dim()];
    let v: Vec<f64> = d.inputs.data.clone(); // u_e = 0: the deviations are the inputs
    ol.cost_and_gradient(&v, &mut g);
    let mut g0 = vec![0.0; ol.dim()];
    ol.cost_and_gradient(&vec![0.0; ol.dim()], &mut g0);
    let norm = |g: &[f64]| g.iter().map(|x| x * x).sum::<f64>().sqrt();
    // Measured: 5.0e-7 of 2.43.
    assert!(norm(&g) <= 1e-6 * norm(&g0), "|g| = {:e} of {:e}", norm(&g), norm(&g0));
    // A static gain from that start alone does no better than the free inputs.
    let fb = p.nonlinear_feedback(pendulum(&p, 1), Some(start)).unwrap();
    let lqr = lqr_gain(&p).unwrap();
    let fbs = Settings::new(StopRule::Rel, 1e-12).unwrap();
    let stat = minimize(&fb, Method::Bfgs, lqr.data.clone(), &fbs, &mut |_| {}).unwrap();
    assert!(d.cost <= stat.cost * (1.0 + 1e-9), "ddp {} vs static {}", d.cost, stat.cost);
    assert!(d.cost < fb.cost(&lqr.data));

    // DDP's time-varying feedback on the pendulum: from its own start it retraces the
    // optimal trajectory; 0.2 rad off, it does better than the optimal inputs played
    // blindly.
    let r = ol.rollout();
    let policy = d.policy.as_ref().unwrap();
    let plant = pendulum(&p, 1);
    let (_, own) = r.run_time_varying_through(plant.as_ref(), policy, ol.start(), None).unwrap();
    assert!((own.total - d.cost).abs() <= 1e-10 * d.cost, "{} vs {}", own.total, d.cost);
    let off = [ol.start()[0] + 0.2, ol.start()[1]];
    let (_, fed_back) = r.run_time_varying_through(plant.as_ref(), policy, &off, None).unwrap();
    let blind = r.cost_of(
        &r.simulate_through(plant.as_ref(), &off, |k, _, v| v.copy_from_slice(&d.inputs.data[k..k + 1]), None)
            .unwrap(),
    );
    let e = r
        .simulate_through(plant.as_ref(), &[0.0; 3], |_, _, v| v.fill(0.0), None)
        .unwrap_err();
    assert!(e.to_string().contains("start state"), "{e}");
    assert!(fed_back.total < blind.total, "feedback {} vs blind {}", fed_back.total, blind.total);
    let other = problem("two-masses.toml");
    let e = other
        .rollout()
        .unwrap()
        .run_time_varying_through(plant.as_ref(), policy, &[0.0; 4], None)
        .unwrap_err();
    assert!(e.to_string().contains("time-varying feedback"), "{e}");
}

#[test]
fn exact_ddp_on_the_pendulum_reaches_ilqr_s_optimum_with_the_optimal_feedback_and_needs_second_derivatives() {
    let p = problem("pendulum.toml");
    let start = 2;
    let ol = p.nonlinear_open_loop(pendulum(&p, 1), start).unwrap();
    let settings = |c| DdpSettings::new(1e-13, 1000, c).unwrap();
    let ilqr = ddp_through(&ol, vec![0.0; ol.dim()], &settings(Curvature::GaussNewton)).unwrap();
    let exact = ddp_through(&ol, vec![0.0; ol.dim()], &settings(Curvature::Exact)).unwrap();
    assert_eq!(exact.termination, "expected_decrease");
    assert!(
        (exact.cost - ilqr.cost).abs() <= 1e-10 * ilqr.cost,
        "exact DDP {} vs iLQR {}",
        exact.cost,
        ilqr.cost
    );
    // Its end is stationary.
    let mut g = vec![0.0; ol.dim()];
    ol.cost_and_gradient(&exact.inputs.data, &mut g);
    let mut g0 = vec![0.0; ol.dim()];
    ol.cost_and_gradient(&vec![0.0; ol.dim()], &mut g0);
    let norm = |g: &[f64]| g.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(norm(&g) <= 1e-6 * norm(&g0), "|g| = {:e} of {:e}", norm(&g), norm(&g0));
    // Exact DDP's feedback at the optimum is the optimum's sensitivity to the start: the
    // first optimal input of a start moved by +-eps, re-solved, moves by -K_0 (central
    // differences; measured 4e-5 relative), where iLQR's gain, which drops the plant's
    // curvature, is off by a factor up to 2 (17.5 against 8.70 on the angle).
    let (k_exact, k_ilqr) = (&exact.policy.as_ref().unwrap().gains, &ilqr.policy.as_ref().unwrap().gains);
    let eps = 1e-5;
    for j in 0..2 {
        let first_input = |shift: f64| {
            let mut q = p.clone();
            q.starts[start][j] += shift;
            let ol = q.nonlinear_open_loop(pendulum(&q, 1), start).unwrap();
            ddp_through(&ol, vec![0.0; ol.dim()], &settings(Curvature::Exact))
                .unwrap()
                .inputs
                .data[0]
        };
        let sensitivity = (first_input(eps) - first_input(-eps)) / (2.0 * eps);
        let (ex, gn) = (-k_exact.data[j], -k_ilqr.data[j]);
        assert!(
            (ex - sensitivity).abs() <= 1e-3 * sensitivity.abs(),
            "state {j}: exact DDP's gain {ex} vs {sensitivity}"
        );
        assert!(
            (gn - sensitivity).abs() >= 0.1 * sensitivity.abs(),
            "state {j}: iLQR's gain {gn} vs {sensitivity}"
        );
    }
    assert!(exact.policy.as_ref().unwrap().origin.contains("exact stage Hessians"));
    // On a plant without second derivatives exact DDP is refused; iLQR runs.
    let plain: Arc<dyn Dynamics> = Arc::new(Rk4::new(first_order_only(pendulum_field()), p.step, 1).unwrap());
    let ol = p.nonlinear_open_loop(plain, start).unwrap();
    let e = ddp_through(&ol, vec![0.0; ol.dim()], &settings(Curvature::Exact))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("ddp settings: curvature:") && e.contains("second derivatives"), "{e}");
    assert!(ddp_through(&ol, vec![0.0; ol.dim()], &settings(Curvature::GaussNewton)).is_ok());
}

#[test]
fn transcription_through_the_lti_plant_is_the_lti_transcription() {
    // An LQ plant (one QP) and IV-C's rigidity (a few SQP iterations), coarse grid.
    for (name, step) in [("two-masses.toml", None), ("paper-openloop.toml", Some(0.1))] {
        let mut p = problem(name);
        if let Some(h) = step {
            p = p.with_step(h).unwrap();
        }
        let plant: Arc<dyn Dynamics> = Arc::new(p.sampled().clone());
        let st = TranscriptionSettings::default();
        let lti = p.open_loop(0).unwrap();
        let fast = transcription(&Transcription::new(&p, 0).unwrap(), &lti, vec![0.0; lti.dim()], &st).unwrap();
        let ol = p.nonlinear_open_loop(plant.clone(), 0).unwrap();
        let t = Transcription::through(&p, 0, plant).unwrap();
        let general = transcription_through(&t, &ol, vec![0.0; ol.dim()], &st).unwrap();
        assert!(
            (general.cost - fast.cost).abs() <= 1e-10 * fast.cost,
            "{name}: {} vs {}",
            general.cost,
            fast.cost
        );
        assert!(
            general.iterations <= fast.iterations + 1,
            "{name}: {} vs {} iterations",
            general.iterations,
            fast.iterations
        );
        assert!(
            general.max_dynamics_violation <= 1e-9,
            "{name}: {:e}",
            general.max_dynamics_violation
        );
    }
}

#[test]
fn transcription_on_the_unstable_pendulum_reaches_ddp_s_optimum() {
    let p = problem("pendulum.toml");
    let start = 2;
    let plant = pendulum(&p, 1);
    let ol = p.nonlinear_open_loop(plant.clone(), start).unwrap();
    let t = Transcription::through(&p, start, plant).unwrap();
    let st = TranscriptionSettings::default();
    let sqp = transcription_through(&t, &ol, vec![0.0; ol.dim()], &st).unwrap();
    let d = ddp_through(
        &ol,
        vec![0.0; ol.dim()],
        &DdpSettings::new(1e-13, 1000, Curvature::GaussNewton).unwrap(),
    )
    .unwrap();
    assert!(
        (sqp.cost - d.cost).abs() <= 1e-9 * d.cost,
        "transcription {} ({}, {} iterations) vs ddp {}",
        sqp.cost,
        sqp.termination,
        sqp.iterations,
        d.cost
    );
    assert!(sqp.max_dynamics_violation <= 1e-9, "{:e}", sqp.max_dynamics_violation);
    // The states are the plant's own, simulated from the inputs.
    assert_eq!(sqp.states.data, ol.solution(&sqp.inputs.data).trajectory.states.data);
    // Another start's objective, or the LTI runner, is refused.
    let other = p.nonlinear_open_loop(pendulum(&p, 1), 0).unwrap();
    let e = transcription_through(&t, &other, vec![0.0; ol.dim()], &st).unwrap_err().to_string();
    assert!(e.starts_with("transcription: plant:"), "{e}");
    let e = Transcription::through(&problem("two-masses.toml"), 0, pendulum(&p, 1))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("dynamics: size"), "{e}");
    // A horizon whose QP would not fit is refused before it is allocated.
    let ring = problem("team12-ring.toml");
    let h = ring.horizon / 1e6;
    let fine = ring.with_step(h).unwrap();
    let plant: Arc<dyn Dynamics> = Arc::new(fine.sampled().clone());
    let e = Transcription::through(&fine, 0, plant).err().unwrap().to_string();
    assert!(e.contains("transcription's QP") && e.contains("fewer grid points"), "{e}");
}

/// `(Jv)' H (Jv)`: twice the quadratic cost of the trajectory direction `Jv`, formed by
/// central differences of the simulated trajectories (the pendulum's cost is quadratic
/// around x_e = 0, u_e = 0, so its stage Hessians are exactly twice its weights).
fn quadratic_form_of_differences(r: &trajbench::rollout::Rollout, plus: &[Trajectory], minus: &[Trajectory], eps: f64) -> f64 {
    let m = plus.len() as f64;
    plus.iter()
        .zip(minus)
        .map(|(a, b)| {
            let diff = |x: &ColMat, y: &ColMat| ColMat {
                rows: x.rows,
                cols: x.cols,
                data: x.data.iter().zip(&y.data).map(|(p, q)| (p - q) / (2.0 * eps)).collect(),
            };
            let d = Trajectory {
                states: diff(&a.states, &b.states),
                inputs: diff(&a.inputs, &b.inputs),
            };
            2.0 * r.cost_of(&d).total / m
        })
        .sum()
}

#[test]
fn gauss_newton_products_through_a_nonlinear_plant_are_jr_transpose_jr() {
    let p = problem("pendulum.toml");
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    // Static feedback over the four starts.
    let fb = p.nonlinear_feedback(pendulum(&p, 2), None).unwrap();
    let k = lqr_gain(&p).unwrap().data;
    let (v, w) = (vec![1.5, -0.4], vec![-0.3, 0.9]);
    let (mut gv, mut gw) = (vec![0.0; 2], vec![0.0; 2]);
    let j = fb.hessian_product(&k, &v, &mut gv, Curvature::GaussNewton).unwrap();
    assert!((j - fb.cost(&k)).abs() <= 1e-12 * j);
    fb.hessian_product(&k, &w, &mut gw, Curvature::GaussNewton).unwrap();
    assert!((dot(&w, &gv) - dot(&v, &gw)).abs() <= 1e-10 * dot(&v, &gv).abs(), "not symmetric");
    let eps = 1e-5;
    let at = |s: f64| fb.trajectories(&fb.gain(&k.iter().zip(&v).map(|(a, b)| a + s * b).collect::<Vec<_>>()));
    let fd = quadratic_form_of_differences(fb.rollout(), &at(eps), &at(-eps), eps);
    let exact = dot(&v, &gv);
    assert!((exact - fd).abs() <= 1e-7 * fd, "v'Gv {exact} vs differences {fd}");
    // The open loop from start 1.
    let ol = p.nonlinear_open_loop(pendulum(&p, 1), 1).unwrap();
    let n = ol.dim();
    let u: Vec<f64> = (0..n).map(|i| -6.0 * (-(i as f64) / 80.0).exp()).collect();
    let dv: Vec<f64> = (0..n).map(|i| ((i * 7 % 11) as f64 - 5.0) / 5.0).collect();
    let mut g = vec![0.0; n];
    ol.hessian_product(&u, &dv, &mut g, Curvature::GaussNewton).unwrap();
    let at = |s: f64| {
        vec![
            ol.solution(&u.iter().zip(&dv).map(|(a, b)| a + s * b).collect::<Vec<_>>())
                .trajectory,
        ]
    };
    let fd = quadratic_form_of_differences(ol.rollout(), &at(eps), &at(-eps), eps);
    let exact = dot(&dv, &g);
    assert!((exact - fd).abs() <= 1e-7 * fd, "v'Gv {exact} vs differences {fd}");
    // No exact Hessian on a plant without second derivatives.
    let plain: Arc<dyn Dynamics> = Arc::new(Rk4::new(first_order_only(pendulum_field()), p.step, 1).unwrap());
    let ol = p.nonlinear_open_loop(plain.clone(), 1).unwrap();
    let e = ol.hessian_product(&u, &dv, &mut g, Curvature::Exact).unwrap_err().to_string();
    assert!(e.starts_with("dynamics: second_order:") && e.contains("Gauss-Newton"), "{e}");
    let fb = p.nonlinear_feedback(plain, None).unwrap();
    let mut hk = vec![0.0; 2];
    let e = fb.hessian_product(&k, &v, &mut hk, Curvature::Exact).unwrap_err().to_string();
    assert!(e.starts_with("dynamics: second_order:"), "{e}");
    let e = certify_nonlinear(&fb, &fb.gain(&k), None, 1e-6, Hessian::Always, &StopToken::new())
        .unwrap_err()
        .to_string();
    assert!(e.contains("second_order") && e.contains("newton-tr and the certificates"), "{e}");
}

/// `problems/pendulum.toml`'s pendulum as a vector field.
fn pendulum_field() -> InvertedPendulum {
    InvertedPendulum::new(9.81, 0.5, 1.0).unwrap()
}

/// A vector field's value and Jacobians without its second derivatives: with `claims`
/// false it says so (the default of [`VectorField::second_order`], as a user's plant may),
/// with `claims` true it claims them and supplies none, so the products miss the
/// plant's curvature, which the central differences must see.
struct Without<F> {
    field: F,
    claims: bool,
}

fn first_order_only<F>(field: F) -> Without<F> {
    Without { field, claims: false }
}

fn claims_second_order<F>(field: F) -> Without<F> {
    Without { field, claims: true }
}

impl<F: VectorField> VectorField for Without<F> {
    fn nx(&self) -> usize {
        self.field.nx()
    }
    fn nu(&self) -> usize {
        self.field.nu()
    }
    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        self.field.derivative(x, u, dx)
    }
    fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
        self.field.jacobians(x, u, dx, a, b)
    }
    fn second_order(&self) -> bool {
        self.claims
    }
}

#[test]
fn exact_products_through_a_nonlinear_plant_match_central_differences_of_the_gradient() {
    let p = problem("pendulum.toml");
    let k = lqr_gain(&p).unwrap().data;
    let soft: Vec<f64> = k.iter().map(|x| 0.7 * x).collect();
    let check = |obj: &dyn HessianCheck, at: &[f64], v: &[f64], what: &str| {
        let err = obj.check(at, v);
        assert!(err < 1e-6, "{what}: H v vs central differences of the gradient, {err:e}");
    };
    for substeps in [1, 3] {
        // State feedback over the four starts, at two gains.
        let fb = p.nonlinear_feedback(pendulum(&p, substeps), None).unwrap();
        check(&fb, &k, &[1.5, -0.4], "state feedback");
        check(&fb, &soft, &[-0.3, 0.9], "state feedback, softer gain");
        // A mask: the angle's entry alone.
        let masked = p
            .nonlinear_feedback(pendulum(&p, substeps), None)
            .unwrap()
            .with_mask(&[true, false])
            .unwrap();
        check(&masked, &k[..1], &[0.8], "masked feedback");
        // Output feedback on the angle (y = theta).
        let c = ColMat::from_fn(1, 2, |_, j| if j == 0 { 1.0 } else { 0.0 });
        let of = NonlinearFeedback::new(pendulum(&p, substeps), p.rollout().unwrap(), Some(c), p.starts.clone()).unwrap();
        check(&of, &[k[0] * 1.2], &[1.0], "output feedback");
        // The open loop from start 1.
        let ol = p.nonlinear_open_loop(pendulum(&p, substeps), 1).unwrap();
        let n = ol.dim();
        let u: Vec<f64> = (0..n).map(|i| -6.0 * (-(i as f64) / 80.0).exp()).collect();
        let dv: Vec<f64> = (0..n).map(|i| ((i * 7 % 11) as f64 - 5.0) / 5.0).collect();
        check(&ol, &u, &dv, "open loop");
    }
    // Without the plant's curvature the products are visibly wrong: the check can fail.
    let blind: Arc<dyn Dynamics> = Arc::new(Rk4::new(claims_second_order(pendulum_field()), p.step, 1).unwrap());
    let fb = p.nonlinear_feedback(blind.clone(), None).unwrap();
    assert!(fb.check(&k, &[1.5, -0.4]) > 1e-3);
    let ol = p.nonlinear_open_loop(blind, 1).unwrap();
    let u: Vec<f64> = (0..ol.dim()).map(|i| -6.0 * (-(i as f64) / 80.0).exp()).collect();
    assert!(ol.check(&u, &vec![1.0; ol.dim()]) > 1e-3);
}

/// A team's own plant made nonlinear in every state, `dx/dt = A x + B u + eps sin(x)`
/// (the sine elementwise), with its exact second derivatives.
struct Bent {
    a: ColMat,
    b: ColMat,
    eps: f64,
}

impl VectorField for Bent {
    fn nx(&self) -> usize {
        self.a.rows
    }
    fn nu(&self) -> usize {
        self.b.cols
    }
    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        dx.iter_mut().zip(x).for_each(|(d, xi)| *d = self.eps * xi.sin());
        trajbench::linalg::matvec_add(dx, &self.a.data, x, 1.0);
        trajbench::linalg::matvec_add(dx, &self.b.data, u, 1.0);
    }
    fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
        self.derivative(x, u, dx);
        a.copy_from_slice(&self.a.data);
        let n = self.a.rows;
        x.iter().enumerate().for_each(|(i, xi)| a[i + i * n] += self.eps * xi.cos());
        b.copy_from_slice(&self.b.data);
    }
    fn second_order(&self) -> bool {
        true
    }
    fn second_derivative_product(&self, x: &[f64], _u: &[f64], w: &[f64], dx: &[f64], _du: &[f64], hx: &mut [f64], _hu: &mut [f64]) {
        for i in 0..x.len() {
            hx[i] -= self.eps * x[i].sin() * w[i] * dx[i];
        }
    }
}

#[test]
fn exact_products_through_a_nonlinear_team_plant_with_the_rigidity_term_match_central_differences() {
    // Figure 1's team (the biquadratic rigidity term, four starts) on 4 s at h = 0.05,
    // its plant bent by eps sin(x).
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-fig1.toml"))
        .unwrap()
        .replacen("horizon = 40.0", "horizon = 4.0", 1);
    let p = Problem::from_toml(&text, "short-fig1", std::path::Path::new("."))
        .unwrap()
        .with_step(0.05)
        .unwrap();
    let c = p.plant.continuous().unwrap();
    let field = Bent {
        a: ColMat::from_nalgebra(&c.a),
        b: ColMat::from_nalgebra(&c.b),
        eps: 0.05,
    };
    let plant: Arc<dyn Dynamics> = Arc::new(Rk4::new(field, p.step, 1).unwrap());
    let x: Vec<f64> = (0..p.nx()).map(|i| 0.3 * ((i * 7 % 5) as f64 - 2.0)).collect();
    let u: Vec<f64> = (0..p.nu()).map(|i| 0.2 * ((i * 3 % 4) as f64 - 1.5)).collect();
    let w: Vec<f64> = (0..p.nx()).map(|i| 1.0 - 0.1 * i as f64).collect();
    assert!(trajbench::model::second_derivative_error(plant.as_ref(), &x, &u, &w, 1e-5) < 1e-8);
    let fb = p.nonlinear_feedback(plant.clone(), None).unwrap();
    let k: Vec<f64> = (0..fb.dim())
        .map(|i| 0.001 * (((7 * (i % p.nu()) + 3 * (i / p.nu())) % 11) as f64 - 5.0))
        .collect();
    let v: Vec<f64> = (0..fb.dim()).map(|i| ((i * 5 % 7) as f64 - 3.0) / 3.0).collect();
    assert!(fb.cost(&k).is_finite());
    let err = fb.check(&k, &v);
    assert!(err < 1e-6, "feedback: H v vs central differences of the gradient, {err:e}");
    let ol = p.nonlinear_open_loop(plant, 0).unwrap();
    let inputs: Vec<f64> = (0..ol.dim()).map(|i| 0.05 * ((i * 7 % 13) as f64 - 6.0)).collect();
    let dv: Vec<f64> = (0..ol.dim()).map(|i| ((i * 5 % 9) as f64 - 4.0) / 4.0).collect();
    let err = ol.check(&inputs, &dv);
    assert!(err < 1e-6, "open loop: H v vs central differences of the gradient, {err:e}");
}

/// [`hessian_check`] of an [`Objective`], whatever its solution type.
trait HessianCheck {
    fn check(&self, p: &[f64], v: &[f64]) -> f64;
}

impl<O: Objective> HessianCheck for O {
    fn check(&self, p: &[f64], v: &[f64]) -> f64 {
        hessian_check(self, p, v).unwrap()
    }
}

#[test]
fn exact_products_through_the_lti_plant_are_the_lti_exact_products() {
    // Output feedback over four starts, a decentralised mask, and the open loop.
    let p = problem("two-masses.toml");
    let plant: Arc<dyn Dynamics> = Arc::new(p.sampled().clone());
    let general = p.nonlinear_feedback(plant.clone(), None).unwrap();
    let k: Vec<f64> = (0..general.dim()).map(|i| 0.4 + 0.3 * ((i * 5 % 3) as f64 - 1.0)).collect();
    let v: Vec<f64> = (0..general.dim()).map(|i| ((i * 3 % 5) as f64 - 2.0) / 2.0).collect();
    let fast = p.dense_feedback(None).unwrap();
    same_product(&general, &fast, &k, &v, Curvature::Exact, "output feedback");
    let ol = p.nonlinear_open_loop(plant, 0).unwrap();
    let u: Vec<f64> = (0..ol.dim()).map(|i| ((i * 7 % 13) as f64 - 6.0) / 6.0).collect();
    let dv: Vec<f64> = (0..ol.dim()).map(|i| ((i * 5 % 9) as f64 - 4.0) / 4.0).collect();
    same_product(&ol, &p.open_loop(0).unwrap(), &u, &dv, Curvature::Exact, "open loop");
    let ring = problem("team12-ring.toml");
    let general = ring.nonlinear_feedback(Arc::new(ring.sampled().clone()), Some(0)).unwrap();
    let k: Vec<f64> = (0..general.dim()).map(|i| 0.01 * ((i * 7 % 11) as f64 - 5.0)).collect();
    let v: Vec<f64> = (0..general.dim()).map(|i| ((i * 3 % 5) as f64 - 2.0) / 2.0).collect();
    same_product(
        &general,
        &ring.dense_feedback(Some(0)).unwrap(),
        &k,
        &v,
        Curvature::Exact,
        "masked feedback",
    );
}

#[test]
fn newton_tr_on_the_pendulum_reaches_a_certified_local_minimum_in_fewer_iterations_than_bfgs() {
    let p = problem("pendulum.toml");
    let settings = Settings::new(StopRule::Rel, 1e-300)
        .unwrap()
        .with_gradient_tolerance(1e-10)
        .unwrap()
        .with_max_iter(2000)
        .unwrap();
    let fb = p.nonlinear_feedback(pendulum(&p, 2), None).unwrap();
    let lqr = lqr_gain(&p).unwrap().data;
    let newton = minimize(&fb, Method::NewtonTr, lqr.clone(), &settings, &mut |_| {}).unwrap();
    let bfgs = minimize(&fb, Method::Bfgs, lqr, &settings, &mut |_| {}).unwrap();
    assert!(newton.hessian_products > 0, "{newton:?}");
    assert!(
        (newton.cost - bfgs.cost).abs() <= 1e-9 * bfgs.cost,
        "newton-tr {} vs bfgs {}",
        newton.cost,
        bfgs.cost
    );
    assert!(
        newton.iterations < bfgs.iterations,
        "newton-tr {} vs bfgs {} iterations",
        newton.iterations,
        bfgs.iterations
    );
    let first = newton.log[0].gradient_norm;
    let c = certify_nonlinear(&fb, &fb.gain(&newton.params), Some(first), 1e-8, Hessian::Always, &StopToken::new()).unwrap();
    assert_eq!(c.verdict, Verdict::LocalMinimum, "{c:?}");
    assert!(c.relative_gradient <= 1e-8 && c.lambda_min > 0.0, "{c:?}");
    assert_eq!((c.free, c.flat, c.excited), (2, 0, 2), "{c:?}");
    assert!((c.cost - newton.cost).abs() <= 1e-12 * c.cost);
    // At the LQR gain of the linearisation the gradient is not small.
    let c = certify_nonlinear(
        &fb,
        &fb.gain(&lqr_gain(&p).unwrap().data),
        Some(first),
        1e-8,
        Hessian::IfStationary,
        &StopToken::new(),
    )
    .unwrap();
    assert_eq!(c.verdict, Verdict::NotStationary, "{c:?}");
    // A gain of the wrong shape is refused by name.
    let e = certify_nonlinear(&fb, &ColMat::zeros(2, 2), None, 1e-8, Hessian::Always, &StopToken::new())
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("certify: gain: expected a 1 x 2 gain"), "{e}");
    // A stop request ends a certificate before its Hessian is formed (Python's Ctrl-C).
    let stop = StopToken::new();
    stop.request();
    let e = certify_nonlinear(&fb, &fb.gain(&newton.params), Some(first), 1e-8, Hessian::Always, &stop)
        .unwrap_err()
        .to_string();
    assert!(e.contains("interrupted: the certificate was stopped"), "{e}");
}

/// Two uncoupled pendulums (states 0-1 and 2-3, inputs 0 and 1), `problems/pendulum.toml`'s
/// each; the start moves only the first.
struct TwoPendulums(InvertedPendulum);

impl VectorField for TwoPendulums {
    fn nx(&self) -> usize {
        4
    }
    fn nu(&self) -> usize {
        2
    }
    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        self.0.derivative(&x[..2], &u[..1], &mut dx[..2]);
        self.0.derivative(&x[2..], &u[1..], &mut dx[2..]);
    }
    fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
        let (mut a1, mut a2, mut b1, mut b2) = ([0.0; 4], [0.0; 4], [0.0; 2], [0.0; 2]);
        self.0.jacobians(&x[..2], &u[..1], &mut dx[..2], &mut a1, &mut b1);
        self.0.jacobians(&x[2..], &u[1..], &mut dx[2..], &mut a2, &mut b2);
        a.fill(0.0);
        b.fill(0.0);
        for j in 0..2 {
            for i in 0..2 {
                a[i + 4 * j] = a1[i + 2 * j];
                a[2 + i + 4 * (2 + j)] = a2[i + 2 * j];
            }
        }
        b[..2].copy_from_slice(&b1);
        b[6..].copy_from_slice(&b2);
    }
    fn second_order(&self) -> bool {
        true
    }
    fn second_derivative_product(&self, x: &[f64], u: &[f64], w: &[f64], dx: &[f64], du: &[f64], hx: &mut [f64], hu: &mut [f64]) {
        let (hx1, hx2) = hx.split_at_mut(2);
        let (hu1, hu2) = hu.split_at_mut(1);
        self.0
            .second_derivative_product(&x[..2], &u[..1], &w[..2], &dx[..2], &du[..1], hx1, hu1);
        self.0
            .second_derivative_product(&x[2..], &u[1..], &w[2..], &dx[2..], &du[1..], hx2, hu2);
    }
}

#[test]
fn entries_acting_on_states_the_nonlinear_loop_never_moves_are_flat() {
    const TWO: &str = "name = \"two pendulums\"\n[plant]\n\
a = [[0.0, 1.0, 0.0, 0.0], [9.81, -0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 9.81, -0.5]]\n\
b = [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]\n[[starts]]\nkind = \"states\"\nstates = [[0.8, 0.0, 0.0, 0.0]]\n\
[cost]\nstate = [1.0, 0.1, 1.0, 0.1]\ninput = [0.01, 0.01]\n[time]\nhorizon = 4.0\nstep = 0.01\n";
    let p = Problem::from_toml(TWO, "two pendulums", std::path::Path::new(".")).unwrap();
    let plant: Arc<dyn Dynamics> = Arc::new(Rk4::new(TwoPendulums(pendulum_field()), p.step, 1).unwrap());
    assert!(
        trajbench::model::second_derivative_error(plant.as_ref(), &[0.4, -1.0, 0.2, 0.3], &[0.5, -0.7], &[1.0, 2.0, -0.5, 0.4], 1e-5)
            < 1e-8
    );
    let fb = p.nonlinear_feedback(plant, None).unwrap();
    let settings = Settings::new(StopRule::Rel, 1e-300)
        .unwrap()
        .with_gradient_tolerance(1e-10)
        .unwrap();
    let k0 = lqr_gain(&p).unwrap();
    let out = minimize(&fb, Method::NewtonTr, fb.params(&k0), &settings, &mut |_| {}).unwrap();
    let gain = fb.gain(&out.params);
    let c = certify_nonlinear(&fb, &gain, Some(out.log[0].gradient_norm), 1e-8, Hessian::Always, &StopToken::new()).unwrap();
    assert_eq!(c.verdict, Verdict::LocalMinimum, "{c:?}");
    // Columns 2 and 3 of K read the second pendulum, which stays at rest: 4 of 8 flat.
    assert_eq!((c.free, c.flat, c.excited), (8, 4, 4), "{c:?}");
    let mut moved = gain.clone();
    for j in 2..4 {
        for i in 0..2 {
            moved.set(i, j, moved.get(i, j) + 0.37 * (1 + i + j) as f64);
        }
    }
    assert_eq!(fb.cost(&fb.params(&moved)), fb.cost(&out.params), "a flat entry changed J");
}

/// Asserts that `a` and `b` have the same Hessian-vector product (of `curvature`) at `p`
/// along `v` (1e-10 of its largest entry).
fn same_product(a: &dyn ObjectiveCost, b: &dyn ObjectiveCost, p: &[f64], v: &[f64], curvature: Curvature, what: &str) {
    let (mut x, mut y) = (vec![0.0; p.len()], vec![0.0; p.len()]);
    a.product(p, v, &mut x, curvature);
    b.product(p, v, &mut y, curvature);
    let scale = y.iter().fold(0.0f64, |m, q| m.max(q.abs()));
    let worst = x.iter().zip(&y).map(|(q, r)| (q - r).abs()).fold(0.0, f64::max);
    assert!(scale > 0.0 && worst <= 1e-10 * scale, "{what}: {worst:e} of {scale:e}");
}

#[test]
fn gauss_newton_through_the_lti_plant_is_the_lti_gauss_newton_product() {
    let p = problem("two-masses.toml");
    let plant: Arc<dyn Dynamics> = Arc::new(p.sampled().clone());
    let general = p.nonlinear_feedback(plant.clone(), None).unwrap();
    let k: Vec<f64> = (0..general.dim()).map(|i| 0.4 + 0.3 * ((i * 5 % 3) as f64 - 1.0)).collect();
    let v: Vec<f64> = (0..general.dim()).map(|i| ((i * 3 % 5) as f64 - 2.0) / 2.0).collect();
    same_product(
        &general,
        &p.dense_feedback(None).unwrap(),
        &k,
        &v,
        Curvature::GaussNewton,
        "feedback",
    );
    let general = p.nonlinear_open_loop(plant, 0).unwrap();
    let u: Vec<f64> = (0..general.dim()).map(|i| ((i * 7 % 13) as f64 - 6.0) / 6.0).collect();
    let dv: Vec<f64> = (0..general.dim()).map(|i| ((i * 5 % 9) as f64 - 4.0) / 4.0).collect();
    same_product(&general, &p.open_loop(0).unwrap(), &u, &dv, Curvature::GaussNewton, "open loop");
}

#[test]
fn gauss_newton_on_the_pendulum_reaches_the_bfgs_design() {
    // (The open loop is left to DDP: in the raw inputs, without the Riccati coordinates
    // of the LTI shooting, Levenberg-Marquardt crawls: 7366 iterations and 40 559
    // products to DDP's cost on start 2, against DDP's 16 iterations.)
    let p = problem("pendulum.toml");
    let settings = Settings::new(StopRule::Rel, 1e-13).unwrap();
    let fb = p.nonlinear_feedback(pendulum(&p, 1), None).unwrap();
    let lqr = lqr_gain(&p).unwrap().data;
    let gn = minimize(&fb, Method::GaussNewton, lqr.clone(), &settings, &mut |_| {}).unwrap();
    let bfgs = minimize(&fb, Method::Bfgs, lqr, &settings, &mut |_| {}).unwrap();
    assert!(
        (gn.cost - bfgs.cost).abs() <= 1e-9 * bfgs.cost,
        "gauss-newton {} vs bfgs {}",
        gn.cost,
        bfgs.cost
    );
    assert!(gn.hessian_products > 0 && gn.iterations <= 20, "{} iterations", gn.iterations);
}

/// A plant that counts its calls.
struct Counting {
    inner: Arc<dyn Dynamics>,
    calls: std::sync::atomic::AtomicUsize,
}

impl Dynamics for Counting {
    fn nx(&self) -> usize {
        self.inner.nx()
    }
    fn nu(&self) -> usize {
        self.inner.nu()
    }
    fn step_length(&self) -> f64 {
        self.inner.step_length()
    }
    fn step(&self, x: &[f64], u: &[f64], next: &mut [f64]) {
        self.calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.inner.step(x, u, next)
    }
    fn linearise(&self, x: &[f64], u: &[f64], next: &mut [f64], fx: &mut [f64], fu: &mut [f64]) {
        self.calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.inner.linearise(x, u, next, fx, fu)
    }
}

#[test]
fn products_at_one_point_reuse_its_base_passes_and_call_the_plant_once() {
    let p = problem("pendulum.toml");
    let counting = Arc::new(Counting {
        inner: pendulum(&p, 1),
        calls: Default::default(),
    });
    let calls = || counting.calls.load(std::sync::atomic::Ordering::Relaxed);
    let fb = p.nonlinear_feedback(counting.clone(), None).unwrap();
    let (k, k2) = (lqr_gain(&p).unwrap().data, vec![15.0, 4.0]);
    let (v, w) = (vec![1.0, -0.5], vec![0.2, 0.7]);
    let product = |at: &[f64], d: &[f64]| {
        let mut out = vec![0.0; 2];
        fb.hessian_product(at, d, &mut out, Curvature::GaussNewton).unwrap();
        out
    };
    let first = product(&k, &v);
    let after_first = calls();
    assert_eq!(after_first, p.starts.len() * p.steps(), "one base pass per start");
    let _ = product(&k, &w);
    assert_eq!(calls(), after_first, "a second product at the same gain called the plant");
    let _ = product(&k2, &v);
    assert_eq!(product(&k, &v), first, "the cache changes no bit");
    // The open loop likewise.
    let ol = p.nonlinear_open_loop(counting.clone(), 0).unwrap();
    let u = vec![0.5; ol.dim()];
    let dv: Vec<f64> = (0..ol.dim()).map(|i| ((i % 5) as f64 - 2.0) / 2.0).collect();
    let mut h = vec![0.0; ol.dim()];
    ol.hessian_product(&u, &dv, &mut h, Curvature::GaussNewton).unwrap();
    let before = calls();
    let mut h2 = vec![0.0; ol.dim()];
    ol.hessian_product(&u, &dv, &mut h2, Curvature::GaussNewton).unwrap();
    assert_eq!((calls(), h2), (before, h));
}
