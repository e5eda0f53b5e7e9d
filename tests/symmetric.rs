//! The symmetric team gain (`--mask symmetric`, `synthesis.mask = "symmetric"`): its
//! parameters are orthonormal directions spanning exactly the symmetric gains, its
//! gradient and Hessian-vector products are the full ones mapped through them (checked
//! against central differences), it keeps a translated formation rigid, and on Figure
//! 1's problem newton-tr reaches a certified local minimum in fewer iterations than
//! bfgs.

use std::path::Path;
use trajbench::cost::Curvature;
use trajbench::linalg::ColMat;
use trajbench::objective::Objective;
use trajbench::problem::{Problem, Ties};
use trajbench::solvers::{minimize, Method, Settings, StopRule};
use trajbench::studies::certificate::{certify, Verdict};

/// Figure 1's problem on a 4 s horizon (400 steps), with the symmetric gain.
fn short_fig1() -> Problem {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-fig1.toml"))
        .unwrap()
        .replacen("horizon = 40.0", "horizon = 4.0", 1);
    Problem::from_toml(&text, "short-fig1", Path::new("."))
        .unwrap()
        .with_structure("symmetric")
        .unwrap()
}

/// A deterministic gain that treats the robots differently.
fn uneven_gain(rows: usize, cols: usize) -> ColMat {
    ColMat::from_fn(rows, cols, |a, b| 0.05 * (((5 * a + 3 * b + a * b) % 13) as f64 - 6.0) / 6.0)
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[test]
fn the_parameters_are_orthonormal_and_span_the_symmetric_gains() {
    for robots in [2, 3, 5] {
        let ties = Ties::symmetric(robots, 6, 4);
        let (nu, nx) = ties.shape();
        let cols = ties.columns();
        assert_eq!(cols.len(), ties.count());
        let dense: Vec<Vec<f64>> = cols
            .iter()
            .map(|c| {
                let mut v = vec![0.0; nu * nx];
                c.iter().for_each(|&(i, x)| v[i] += x);
                v
            })
            .collect();
        for (p, a) in dense.iter().enumerate() {
            for (q, b) in dense.iter().enumerate() {
                let d: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                let expected = if p == q { 1.0 } else { 0.0 };
                assert!((d - expected).abs() < 1e-14, "{robots} robots: column {p} . column {q} = {d}");
            }
        }
        // E E' k is the projection onto the symmetric gains (the blocks' means).
        let k = uneven_gain(nu, nx);
        assert!(!ties.holds(&k));
        let mut projected = k.clone();
        ties.project(&mut projected);
        assert!(ties.holds(&projected));
        let theta: Vec<f64> = dense.iter().map(|c| c.iter().zip(&k.data).map(|(a, b)| a * b).sum()).collect();
        for idx in 0..nu * nx {
            let back: f64 = dense.iter().zip(&theta).map(|(c, t)| c[idx] * t).sum();
            assert!((back - projected.data[idx]).abs() < 1e-14, "{robots} robots, entry {idx}");
        }
    }
}

#[test]
fn a_symmetric_gain_keeps_a_translated_formation_rigid_and_costs_what_the_full_gain_costs() {
    let s = short_fig1();
    let fb = s.feedback(None).unwrap();
    assert!(fb.is_tied());
    assert_eq!(fb.dim(), 2 * 6 * 9);
    let theta: Vec<f64> = (0..fb.dim()).map(|i| 0.3 * (((7 * i) % 11) as f64 - 5.0) / 5.0).collect();
    let gain = fb.gain(&theta);
    assert!(fb.respects_mask(&gain));
    assert!(fb.params(&gain).iter().zip(&theta).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) < 1e-14);
    // The same gain through the untied objective: the same cost, to the bit.
    let full = s.clone().with_structure("full").unwrap().feedback(None).unwrap();
    assert_eq!(fb.cost(&theta), full.cost(&full.params(&gain)));
    // Every robot moves alike: the rigidity term stays at round-off while the common
    // motion is of order one.
    let parts = fb.breakdown(&gain);
    let names = s.costs().names();
    let rigidity = parts.parts[names.iter().position(|n| n == "rigidity").unwrap()];
    assert!(parts.total > 1.0 && rigidity < 1e-20, "J {} rigidity {rigidity}", parts.total);
    // An uneven gain does deform the formation (the test is not of zeros).
    let uneven = full.breakdown(&uneven_gain(s.nu(), s.nx()));
    assert!(uneven.parts[names.iter().position(|n| n == "rigidity").unwrap()] > 1e-6);
}

/// Central differences of the cost (gradient) and of the gradient (Hessian-vector
/// product), relative to the exact ones.
fn check_derivatives(fb: &trajbench::objective::FeedbackGain, theta: &[f64]) {
    let n = fb.dim();
    let mut g = vec![0.0; n];
    fb.cost_and_gradient(theta, &mut g);
    let v: Vec<f64> = (0..n).map(|i| (((3 * i + 1) % 7) as f64 - 3.0) / 3.0).collect();
    let eps = 1e-6;
    let shifted = |t: f64| -> Vec<f64> { theta.iter().zip(&v).map(|(a, b)| a + t * b).collect() };
    let directional = (fb.cost(&shifted(eps)) - fb.cost(&shifted(-eps))) / (2.0 * eps);
    let exact: f64 = g.iter().zip(&v).map(|(a, b)| a * b).sum();
    assert!(
        (directional - exact).abs() <= 1e-6 * exact.abs().max(1.0),
        "gradient: {directional} vs {exact}"
    );
    let mut hv = vec![0.0; n];
    fb.hessian_product(theta, &v, &mut hv, Curvature::Exact).unwrap();
    let (mut gp, mut gm) = (vec![0.0; n], vec![0.0; n]);
    fb.cost_and_gradient(&shifted(1e-5), &mut gp);
    fb.cost_and_gradient(&shifted(-1e-5), &mut gm);
    let fd: Vec<f64> = gp.iter().zip(&gm).map(|(a, b)| (a - b) / 2e-5).collect();
    let gap: Vec<f64> = fd.iter().zip(&hv).map(|(a, b)| a - b).collect();
    assert!(
        norm(&gap) <= 1e-6 * norm(&hv),
        "H v: |fd - Hv| = {} against |Hv| = {}",
        norm(&gap),
        norm(&hv)
    );
}

#[test]
fn tied_gradients_and_hessian_products_match_central_differences() {
    let s = short_fig1();
    let fb = s.feedback(None).unwrap();
    let theta: Vec<f64> = (0..fb.dim()).map(|i| 0.2 * (((5 * i) % 9) as f64 - 4.0) / 4.0).collect();
    check_derivatives(&fb, &theta);
    // Four robots in the plane (N - 1 = 3 in the deformation's scale), starts that turn
    // the formation, so the deformation gains act too.
    let ring = trajbench::problem::team::ring_team(4, 2, 2.0, 0.01, false, &[[0.0, 0.0], [1.0, -1.0]])
        .unwrap()
        .with_structure("symmetric")
        .unwrap();
    let fb = ring.feedback(None).unwrap();
    assert_eq!(fb.dim(), 2 * 4 * 6);
    let theta: Vec<f64> = (0..fb.dim()).map(|i| 0.1 * (((3 * i) % 5) as f64 - 2.0)).collect();
    check_derivatives(&fb, &theta);
}

#[test]
fn newton_tr_reaches_a_certified_local_minimum_of_figure_1_in_fewer_iterations_than_bfgs() {
    let s = short_fig1();
    let fb = s.feedback(None).unwrap();
    let settings = Settings::new(StopRule::Stationary, 1e-10)
        .unwrap()
        .with_gradient_tolerance(1e-10)
        .unwrap()
        .with_max_iter(5000)
        .unwrap();
    let x0 = vec![0.0; fb.dim()];
    let newton = minimize(&fb, Method::NewtonTr, x0.clone(), &settings, &mut |_| {}).unwrap();
    let bfgs = minimize(&fb, Method::Bfgs, x0, &settings, &mut |_| {}).unwrap();
    assert!(
        newton.iterations < bfgs.iterations,
        "newton-tr {} vs bfgs {}",
        newton.iterations,
        bfgs.iterations
    );
    assert!(
        newton.cost <= bfgs.cost * (1.0 + 1e-12),
        "newton-tr {} vs bfgs {}",
        newton.cost,
        bfgs.cost
    );
    let gain = fb.gain(&newton.params);
    let c = certify(&s, &fb, &gain, Some(newton.log[0].gradient_norm), 1e-8).unwrap();
    assert_eq!(c.verdict, Verdict::LocalMinimum, "{c:?}");
    assert!(c.relative_gradient <= 1e-8, "{c:?}");
    // The trajectories move only in common directions: 36 of the 108 parameters are
    // excited, and the curvature there is positive.
    assert!(c.excited < c.free && c.lambda_min_excited > 0.0, "{c:?}");
    // The formation scaling does not apply: a symmetric gain keeps the split.
    assert!(c.scaling.is_none(), "{c:?}");
}

#[test]
fn the_structure_is_refused_where_it_has_no_meaning() {
    let plant = "name = \"p\"\n[plant]\na = [[0.0, 1.0], [-1.0, -0.5]]\nb = [[0.0], [1.0]]\n[[starts]]\nkind = \"states\"\n\
states = [[1.0, 0.0]]\n[cost]\nstate = 1.0\ninput = 1.0\n[time]\nhorizon = 2.0\nstep = 0.01\n";
    let s = Problem::from_toml(plant, "p.toml", Path::new(".")).unwrap();
    let e = s.clone().with_structure("symmetric").unwrap_err().to_string();
    assert!(e.contains("--mask") && e.contains("robots") && e.lines().count() == 1, "{e}");
    let e = s.clone().with_structure("diagonal").unwrap_err().to_string();
    assert!(e.contains("--mask") && e.contains("`full`, `graph` or `symmetric`"), "{e}");
    let text = plant.replace("[time]", "[synthesis]\nmask = \"symmetric\"\n[time]");
    let e = Problem::from_toml(&text, "p.toml", Path::new(".")).unwrap_err().to_string();
    assert!(e.contains("p.toml") && e.contains("synthesis.mask") && e.contains("robot"), "{e}");
    // A gain outside the class is refused by the certificate, with what was expected.
    let fig = short_fig1();
    let fb = fig.feedback(None).unwrap();
    let e = certify(&fig, &fb, &uneven_gain(fig.nu(), fig.nx()), None, 1e-8)
        .unwrap_err()
        .to_string();
    assert!(e.contains("symmetric"), "{e}");
}
