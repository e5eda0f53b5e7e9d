//! Synthesis on problems whose answer is known: a pure LQR problem, where the optimal
//! static gain must approach the Riccati gain, for every method.

use nalgebra::DMatrix;
use trajbench::cost::{CostSum, InputEffort, StateError};
use trajbench::linalg::{ColMat, SymWeight};
use trajbench::model::{zoh, Continuous};
use trajbench::objective::{FeedbackGain, Objective};
use trajbench::rollout::Rollout;
use trajbench::solvers::{minimize, Method, Settings, StopRule, Termination};

/// Stabilising solution of the discrete Riccati equation for the stage cost
/// `h (x^T Q x + u^T R u)`, by iterating the Riccati map to a fixed point.
fn dare(ad: &DMatrix<f64>, bd: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
    let mut p = q.clone();
    for _ in 0..200_000 {
        let s = r + bd.transpose() * &p * bd;
        let k = s.clone().lu().solve(&(bd.transpose() * &p * ad)).unwrap();
        let next = q + ad.transpose() * &p * ad - ad.transpose() * &p * bd * &k;
        let next = (&next + next.transpose()) * 0.5;
        let done = (&next - &p).abs().max() < 1e-14 * p.abs().max();
        p = next;
        if done {
            break;
        }
    }
    let k = (r + bd.transpose() * &p * bd).lu().solve(&(bd.transpose() * &p * ad)).unwrap();
    (p, k)
}

/// Relative distance of each method's optimal static gain from the Riccati gain.
fn lqr_gap(h: f64, method: Method) -> f64 {
    let a = DMatrix::from_row_slice(
        4,
        4,
        &[0.0, 1.0, 0.0, 0.0, -1.0, -0.5, 0.3, 0.0, 0.0, 0.0, 0.0, 1.0, 0.2, 0.0, -2.0, -0.3],
    );
    let b = DMatrix::from_row_slice(4, 2, &[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    let (q, r) = (DMatrix::<f64>::identity(4, 4), DMatrix::<f64>::identity(2, 2) * 0.5);
    let plant = zoh(&Continuous { a, b }, h);
    let (p, k_star) = dare(&plant.ad.to_nalgebra(), &plant.bd.to_nalgebra(), &(&q * h), &(&r * h));
    let mut costs = CostSum::new();
    let w = |m: &DMatrix<f64>| SymWeight::from_matrix(ColMat::from_nalgebra(m), false).unwrap();
    costs.add_terminal("terminal", 1.0, StateError::new(w(&p), vec![0.0; 4])).unwrap();
    costs.add_running("input", 1.0, InputEffort::new(w(&r))).unwrap();
    costs.add_running("state", 1.0, StateError::new(w(&q), vec![0.0; 4])).unwrap();
    let steps = (15.0 / h).round() as usize;
    let rollout = Rollout::new(plant, vec![0.0; 4], costs, steps);
    // Starts along the unit vectors: the mean cost is tr(P_K) / 4, minimised by K* alone.
    let starts: Vec<Vec<f64>> = (0..4).map(|i| (0..4).map(|j| (i == j) as u8 as f64).collect()).collect();
    let fb = FeedbackGain::new(rollout, starts, None, None).unwrap();
    let settings = Settings::new(StopRule::Rel, 1e-15)
        .unwrap()
        .with_gradient_tolerance(1e-11)
        .unwrap()
        .with_max_iter(50_000)
        .unwrap();
    let out = minimize(&fb, method, vec![0.0; fb.dim()], &settings, &mut |_| {}).unwrap();
    assert!(
        matches!(out.termination, Termination::GradientNorm | Termination::CostChange),
        "{method}: {:?} after {} iterations",
        out.termination,
        out.iterations
    );
    let k = fb.solution(&out.params).gain.to_nalgebra();
    (&k - &k_star).norm() / k_star.norm()
}

#[test]
fn optimal_static_gain_of_a_pure_lqr_problem_approaches_the_riccati_gain() {
    for method in [Method::Bfgs, Method::Lbfgs, Method::Bb, Method::Sd] {
        let coarse = lqr_gap(0.02, method);
        let fine = lqr_gap(0.005, method);
        // J_h differs from the Riccati cost only by the trapezoid's half weight on the first
        // stage, an O(h) change: the gap must be small and shrink like h.
        assert!(coarse < 0.05, "{method}: gap {coarse} at h = 0.02");
        assert!(fine < coarse / 3.0, "{method}: gap {fine} at h = 0.005 vs {coarse} at h = 0.02");
    }
}
