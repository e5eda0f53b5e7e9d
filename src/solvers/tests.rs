//! Every method on small problems with known optima, the stopping rules, divergence
//! handling, the non-descent recovery, and the adapter's gradient under a mask.

use super::adapter::{Counted, Evaluations};
use super::*;
use crate::objective::{gradient_check, Objective};
use argmin::core::{CostFunction, Gradient, Problem, Solver, KV};

/// `f(x) = 1/2 (x - c)^T A (x - c)` with a fixed SPD `A`; minimiser `c`, minimum 0.
struct Quadratic {
    a: Vec<f64>,
    c: Vec<f64>,
    /// `f = inf` outside the ball of this radius (a stand-in for a diverging closed loop).
    radius: f64,
    /// Added to f (the relative rule needs a minimum away from 0).
    offset: f64,
}

impl Quadratic {
    fn new(n: usize, radius: f64) -> Self {
        // A = diag(1..n) plus a small symmetric coupling: condition number ~ n.
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i + j * n] = if i == j {
                    1.0 + i as f64
                } else {
                    0.1 / (1.0 + (i as f64 - j as f64).abs())
                };
            }
        }
        let c = (0..n).map(|i| 0.5 - 0.2 * i as f64).collect();
        Quadratic { a, c, radius, offset: 0.0 }
    }
}

impl Objective for Quadratic {
    type Solution = Vec<f64>;
    fn dim(&self) -> usize {
        self.c.len()
    }
    fn cost(&self, p: &[f64]) -> f64 {
        let mut g = vec![0.0; p.len()];
        self.cost_and_gradient(p, &mut g)
    }
    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        let n = p.len();
        if p.iter().map(|v| v * v).sum::<f64>().sqrt() > self.radius {
            grad.fill(0.0);
            return f64::INFINITY;
        }
        let e: Vec<f64> = p.iter().zip(&self.c).map(|(a, b)| a - b).collect();
        let mut f = 0.0;
        for i in 0..n {
            grad[i] = (0..n).map(|j| self.a[i + j * n] * e[j]).sum();
            f += 0.5 * e[i] * grad[i];
        }
        f + self.offset
    }
    fn solution(&self, p: &[f64]) -> Vec<f64> {
        p.to_vec()
    }
    /// `A v` (the function is its own Gauss-Newton model).
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], _c: crate::cost::Curvature) -> crate::error::Result<f64> {
        let n = v.len();
        for (i, h) in hv.iter_mut().enumerate() {
            *h = (0..n).map(|j| self.a[i + j * n] * v[j]).sum();
        }
        Ok(self.cost(p))
    }
}

/// The Rosenbrock function in 2-D, `(1 - x)^2 + a (y - x^2)^2`, minimiser (1, 1); the
/// classic one has `a = 100`, a larger `a` makes the valley's walls stiffer.
struct Rosenbrock {
    a: f64,
}

const ROSENBROCK: Rosenbrock = Rosenbrock { a: 100.0 };

impl Objective for Rosenbrock {
    type Solution = Vec<f64>;
    fn dim(&self) -> usize {
        2
    }
    fn cost(&self, p: &[f64]) -> f64 {
        (1.0 - p[0]).powi(2) + self.a * (p[1] - p[0] * p[0]).powi(2)
    }
    fn cost_and_gradient(&self, p: &[f64], g: &mut [f64]) -> f64 {
        g[0] = -2.0 * (1.0 - p[0]) - 4.0 * self.a * p[0] * (p[1] - p[0] * p[0]);
        g[1] = 2.0 * self.a * (p[1] - p[0] * p[0]);
        self.cost(p)
    }
    fn solution(&self, p: &[f64]) -> Vec<f64> {
        p.to_vec()
    }
    /// Exact: `[[2 - 4a (y - 3x^2), -4a x], [-4a x, 2a]]`; Gauss-Newton of the residuals
    /// `(1 - x, sqrt(a) (y - x^2))`: `2 Jr'Jr`, `Jr = [[-1, 0], [-2 sqrt(a) x, sqrt(a)]]`.
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], c: crate::cost::Curvature) -> crate::error::Result<f64> {
        let (x, y, a) = (p[0], p[1], self.a);
        let h11 = match c {
            crate::cost::Curvature::Exact => 2.0 - 4.0 * a * (y - 3.0 * x * x),
            crate::cost::Curvature::GaussNewton => 2.0 + 8.0 * a * x * x,
        };
        hv[0] = h11 * v[0] - 4.0 * a * x * v[1];
        hv[1] = -4.0 * a * x * v[0] + 2.0 * a * v[1];
        Ok(self.cost(p))
    }
}

fn tight() -> Settings {
    Settings::new(StopRule::Rel, 1e-300)
        .unwrap()
        .with_gradient_tolerance(1e-9)
        .unwrap()
        .with_max_iter(100_000)
        .unwrap()
}

fn run<O: Objective>(obj: &O, m: Method, x0: Vec<f64>, s: &Settings) -> Outcome {
    let mut rows = 0u64;
    let out = minimize(obj, m, x0, s, &mut |_| rows += 1).unwrap();
    assert_eq!(rows, out.iterations + 1, "{m}: one log row per iteration plus the start");
    assert_eq!(out.log.len() as u64, rows);
    out
}

#[test]
fn every_method_finds_the_minimiser_of_a_quadratic() {
    let q = Quadratic::new(8, f64::INFINITY);
    for m in Method::EVERY {
        for ls in [LineSearch::MoreThuente, LineSearch::HagerZhang] {
            let out = run(&q, m, vec![2.0; 8], &tight().with_line_search(ls));
            assert_eq!(out.termination, Termination::GradientNorm, "{m} {ls:?}: {out:?}");
            let err = out.params.iter().zip(&q.c).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(err < 1e-8, "{m} {ls:?}: |x - x*| = {err}");
            assert!(out.cost < 1e-16, "{m}: {}", out.cost);
            assert!(out.cost_evaluations >= out.iterations);
        }
    }
}

#[test]
fn quasi_newton_methods_need_few_iterations_on_a_quadratic() {
    let q = Quadratic::new(8, f64::INFINITY);
    let bfgs = run(&q, Method::Bfgs, vec![2.0; 8], &tight());
    let sd = run(&q, Method::Sd, vec![2.0; 8], &tight());
    // BFGS with exact-enough line searches terminates in about n steps on a quadratic.
    assert!(bfgs.iterations <= 20, "{}", bfgs.iterations);
    assert!(sd.iterations > bfgs.iterations);
}

#[test]
fn in_place_lbfgs_iterates_like_argmins() {
    // The same algorithm (N&W 7.5, More-Thuente): similar iteration counts on an
    // ill-conditioned quadratic, both far below steepest descent.
    let q = Quadratic::new(40, f64::INFINITY);
    let s = tight().with_memory(5).unwrap();
    let ours = run(&q, Method::LbfgsInPlace, vec![2.0; 40], &s);
    let theirs = run(&q, Method::Lbfgs, vec![2.0; 40], &s);
    let sd = run(&q, Method::Sd, vec![2.0; 40], &s);
    let (a, b) = (ours.iterations as f64, theirs.iterations as f64);
    assert!((a - b).abs() <= 0.25 * b + 3.0, "ours {a} vs argmin {b}");
    assert!(a < 0.5 * sd.iterations as f64, "ours {a} vs steepest descent {}", sd.iterations);
}

#[test]
fn every_method_solves_rosenbrock() {
    for m in Method::EVERY {
        let out = run(&ROSENBROCK, m, vec![-1.2, 1.0], &tight().with_gradient_tolerance(1e-7).unwrap());
        assert_eq!(out.termination, Termination::GradientNorm, "{m}: {out:?}");
        assert!(
            (out.params[0] - 1.0).abs() < 1e-6 && (out.params[1] - 1.0).abs() < 1e-6,
            "{m}: {:?}",
            out.params
        );
    }
}

#[test]
fn diverging_trials_are_rejected_and_counted() {
    // The minimiser sits inside the ball, the start near its edge: long first steps land outside.
    let q = Quadratic::new(4, 3.0);
    for m in Method::EVERY {
        let s = tight()
            .with_barzilai_borwein(BarzilaiBorwein::new().with_first_step(50.0).unwrap())
            .with_bfgs(Bfgs::new().with_first_step(50.0).unwrap());
        let out = run(&q, m, vec![1.4; 4], &s);
        assert_eq!(out.termination, Termination::GradientNorm, "{m}: {out:?}");
        assert!(out.cost.is_finite() && out.cost < 1e-16);
        if matches!(m, Method::Bb | Method::Bfgs) {
            assert!(out.diverged_trials > 0, "{m}: the 50-long first step must leave the ball");
        }
        assert!(
            out.log.iter().all(|r| r.cost.is_finite()),
            "{m}: only accepted (finite) points are logged"
        );
    }
}

#[test]
fn stopping_rules_do_what_they_say() {
    let q = Quadratic::new(6, f64::INFINITY);
    for m in Method::EVERY {
        let abs = run(&q, m, vec![2.0; 6], &Settings::new(StopRule::Abs, 1e-3).unwrap());
        assert_eq!(abs.termination, Termination::CostChange, "{m}");
        let last = &abs.log[abs.log.len() - 1];
        let before = &abs.log[abs.log.len() - 2];
        assert!((before.cost - last.cost).abs() < 1e-3);
        assert!(abs
            .log
            .windows(2)
            .take(abs.log.len() - 2)
            .all(|w| (w[0].cost - w[1].cost).abs() >= 1e-3));

        let shifted = Quadratic {
            offset: 10.0,
            ..Quadratic::new(6, f64::INFINITY)
        };
        let rel = run(&shifted, m, vec![2.0; 6], &Settings::new(StopRule::Rel, 1e-4).unwrap());
        assert_eq!(rel.termination, Termination::CostChange, "{m}: {:?}", rel.log);
        let n = rel.log.len();
        assert!((rel.log[n - 2].cost - rel.log[n - 1].cost).abs() < 1e-4 * rel.log[n - 2].cost.abs());

        let capped = run(&q, m, vec![2.0; 6], &tight().with_max_iter(2).unwrap());
        assert_eq!(capped.termination, Termination::MaxIterations);
        assert_eq!(capped.iterations, 2);
    }
    // Already optimal: no iteration at all.
    let at = run(&q, Method::Bfgs, q.c.clone(), &tight());
    assert_eq!((at.iterations, at.termination), (0, Termination::GradientNorm));
}

#[test]
fn settings_reject_bad_values() {
    assert!(Settings::new(StopRule::Abs, 0.0).is_err());
    assert!(Settings::new(StopRule::Abs, -1.0).is_err());
    assert!(Settings::new(StopRule::Abs, f64::NAN).is_err());
    let s = Settings::new(StopRule::Abs, 1e-3).unwrap();
    assert!(s.clone().with_max_iter(0).is_err());
    assert!(s.clone().with_memory(0).is_err());
    assert!(s.clone().with_gradient_tolerance(-1.0).is_err());
    assert!(s.clone().with_wolfe(0.5, 0.1).is_err());
    assert!("newton"
        .parse::<Method>()
        .unwrap_err()
        .contains("expected one of bb, sd, lbfgs, bfgs"));
    assert_eq!("lbfgs".parse::<Method>(), Ok(Method::Lbfgs));
    assert_eq!("lbfgs-inplace".parse::<Method>(), Ok(Method::LbfgsInPlace));
    let q = Quadratic::new(3, f64::INFINITY);
    assert!(minimize(&q, Method::Bb, vec![0.0; 2], &s, &mut |_| {}).is_err());
}

/// A solver that fails like argmin's line searches do on a non-descent direction the
/// first time it is built, and takes plain gradient steps afterwards.
struct Flaky {
    fail: bool,
}

type St = argmin::core::IterState<Vec<f64>, Vec<f64>, (), (), (), f64>;

impl<O> Solver<O, St> for Flaky
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>>,
{
    fn name(&self) -> &str {
        "flaky"
    }
    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: St) -> std::result::Result<(St, Option<KV>), argmin::core::Error> {
        if self.fail {
            // As argmin's L-BFGS does: the problem goes to the line search, which fails
            // and drops it.
            drop(problem.take_problem());
            return Err(argmin::core::Error::msg("Search direction must be a descent direction."));
        }
        let x = state.take_param().unwrap();
        let g = state.take_gradient().unwrap();
        let x1: Vec<f64> = x.iter().zip(&g).map(|(a, b)| a - 0.1 * b).collect();
        let (c, g1) = (problem.cost(&x1)?, problem.gradient(&x1)?);
        Ok((state.param(x1).cost(c).gradient(g1), None))
    }
}

/// Runs the monitor around `first` (rebuilt by `fresh` after a non-descent failure).
fn run_flaky<'a>(q: &'a Quadratic, first: Flaky, fresh: Option<Box<dyn Fn() -> Flaky + 'a>>, settings: &Settings) -> Outcome {
    let evals = Evaluations::default();
    let mut sink = |_: &Record| {};
    super::run(
        Counted::new(q, &evals),
        first,
        fresh,
        vec![1.0; 3],
        settings,
        &evals,
        &mut sink,
        Instant::now(),
    )
    .unwrap()
}

#[test]
fn a_non_descent_failure_resets_the_solver_and_is_logged() {
    let q = Quadratic::new(3, f64::INFINITY);
    let builds = std::cell::Cell::new(0);
    let make = || {
        builds.set(builds.get() + 1);
        Flaky { fail: builds.get() == 1 }
    };
    let settings = tight().with_max_iter(3).unwrap();
    let out = run_flaky(&q, make(), Some(Box::new(make)), &settings);
    assert_eq!(out.resets, 1);
    assert_eq!(out.iterations, 3);
    assert!(out.log[1].note.contains("not a descent direction"), "{:?}", out.log[1]);
    assert_eq!(builds.get(), 2);
    // Without a way to rebuild, the same failure ends the run and keeps the start point.
    let out = run_flaky(&q, Flaky { fail: true }, None, &settings);
    assert!(
        matches!(out.termination, Termination::LineSearchFailed(ref w) if w.contains("descent")),
        "{:?}",
        out.termination
    );
    assert_eq!(out.params, vec![1.0; 3]);
}

#[test]
fn the_argmin_adapter_gives_the_masked_core_gradient() {
    let path = format!("{}/problems/paper-table1.toml", env!("CARGO_MANIFEST_DIR"));
    let s = crate::problem::Problem::load(path).unwrap();
    let s = s.with_step(0.05).unwrap();
    let (nu, nx) = (s.nu(), s.nx());
    // Free every third entry of K only.
    let mask: Vec<bool> = (0..nu * nx).map(|i| i % 3 == 0).collect();
    let fb = crate::objective::FeedbackGain::new(s.rollout().unwrap(), vec![s.starts[5].clone()], Some(&mask), None).unwrap();
    let k = crate::linalg::ColMat::from_fn(nu, nx, |a, b| {
        if (a + b * nu) % 3 == 0 {
            0.002 * (((5 * a + b) % 7) as f64 - 3.0)
        } else {
            0.0
        }
    });
    let p = fb.params(&k);
    let evals = Evaluations::default();
    let adapter = Counted::new(&fb, &evals);
    let g = adapter.gradient(&p).unwrap();
    assert_eq!(evals.count.get(), 1);
    assert_eq!(adapter.cost(&p).unwrap(), fb.cost(&p), "cached cost");
    assert_eq!(evals.count.get(), 1, "cost after gradient at the same point is free");
    let mut full = crate::linalg::ColMat::zeros(nu, nx);
    fb.cost_and_full_gradient(&k, &mut full);
    let core: Vec<f64> = fb.free_entries().iter().map(|&i| full.data[i]).collect();
    assert_eq!(g, core);
    let c = gradient_check(&fb, &p, None, 1e-5);
    assert!(c.normwise < 1e-6 && c.entrywise < 1e-6, "{c:?}");
}

#[test]
fn a_runs_stop_token_stops_that_run_only() {
    // Set from the per-iteration sink after iteration 3: the run ends there, keeps its
    // log, and the process's token (what other runs watch) stays unset.
    let q = Quadratic::new(40, f64::INFINITY);
    for m in Method::EVERY {
        let token = StopToken::new();
        let s = tight().with_stop(token.clone());
        let out = minimize(&q, m, vec![2.0; 40], &s, &mut |r| {
            if r.iteration == 3 {
                token.request();
            }
        })
        .unwrap();
        assert_eq!(out.termination, Termination::Interrupted, "{m}");
        assert_eq!(out.iterations, 3, "{m}");
        assert_eq!(out.log.len(), 4, "{m}");
        assert!(!crate::solvers::stop_requested(), "{m}: the process token was set");
        // The same settings without the token run to convergence.
        let free = minimize(&q, m, vec![2.0; 40], &tight(), &mut |_| {}).unwrap();
        assert_eq!(free.termination, Termination::GradientNorm, "{m}");
    }
}

/// Plain gradient steps of a fixed length: too long ones climb.
struct FixedStep(f64);

impl<O> Solver<O, St> for FixedStep
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>>,
{
    fn name(&self) -> &str {
        "fixed step"
    }
    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: St) -> std::result::Result<(St, Option<KV>), argmin::core::Error> {
        let x = state.take_param().unwrap();
        let g = state.take_gradient().unwrap();
        let x1: Vec<f64> = x.iter().zip(&g).map(|(a, b)| a - self.0 * b).collect();
        let (c, g1) = (problem.cost(&x1)?, problem.gradient(&x1)?);
        Ok((state.param(x1).cost(c).gradient(g1), None))
    }
}

#[test]
fn a_run_hands_back_its_best_iterate_and_says_when_the_last_was_worse() {
    let q = Quadratic::new(3, f64::INFINITY);
    let settings = tight().with_max_iter(6).unwrap();
    let run_with = |t: f64| {
        let evals = Evaluations::default();
        let mut sink = |_: &Record| {};
        super::run(
            Counted::new(&q, &evals),
            FixedStep(t),
            None,
            vec![1.0; 3],
            &settings,
            &evals,
            &mut sink,
            Instant::now(),
        )
        .unwrap()
    };
    // Short steps descend: the last iterate is the best and is returned.
    let down = run_with(0.1);
    assert_eq!(down.returned_iteration, down.iterations);
    assert_eq!(down.cost, down.log.last().unwrap().cost);
    // Steps far too long climb from the first one on: the start is returned.
    let up = run_with(50.0);
    let costs: Vec<f64> = up.log.iter().map(|r| r.cost).collect();
    assert!(costs.windows(2).all(|w| w[1] > w[0]), "{costs:?}");
    assert_eq!((up.returned_iteration, up.iterations), (0, 6));
    assert_eq!(up.cost, costs[0]);
    assert_eq!(up.params, vec![1.0; 3]);
    assert_eq!(up.last, (6, costs[6]));
    assert!((up.gradient_norm - up.log[0].gradient_norm).abs() == 0.0);
}

/// argmin's Hager-Zhang brackets `[eps, 1e5]` along the unnormalised direction; on a
/// problem that "diverges" (infinite cost, zero gradient) beyond a radius its secant
/// turned 0/0 and the search never ended. Bracketed, it converges.
#[test]
fn hager_zhang_survives_a_diverging_far_end() {
    let q = Quadratic::new(8, 3.0);
    for m in [Method::Sd, Method::Lbfgs] {
        let st = tight().with_line_search(LineSearch::HagerZhang).with_max_iter(2000).unwrap();
        let out = run(&q, m, vec![0.9; 8], &st);
        assert!(out.cost < 1e-12, "{m}: {out:?}");
        assert!(
            out.cost_evaluations < 50 * (out.iterations + 1),
            "{m}: {} evaluations",
            out.cost_evaluations
        );
    }
}

/// A counting objective that asks its run to stop during evaluation `at`.
struct StopsAt<'a> {
    inner: Quadratic,
    at: u64,
    seen: std::sync::atomic::AtomicU64,
    token: &'a StopToken,
}

impl Objective for StopsAt<'_> {
    type Solution = Vec<f64>;
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    fn cost(&self, p: &[f64]) -> f64 {
        let mut g = vec![0.0; p.len()];
        self.cost_and_gradient(p, &mut g)
    }
    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        let n = self.seen.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
        if n == self.at {
            self.token.request();
        }
        self.inner.cost_and_gradient(p, grad)
    }
    fn solution(&self, p: &[f64]) -> Vec<f64> {
        p.to_vec()
    }
}

/// A stop request is honoured between the evaluations of a line search, not only
/// between iterations: the run ends at once with the last accepted point.
#[test]
fn a_stop_request_ends_a_line_search_between_evaluations() {
    for ls in [LineSearch::MoreThuente, LineSearch::HagerZhang] {
        for m in [Method::Sd, Method::Lbfgs, Method::Bfgs] {
            let token = StopToken::new();
            let obj = StopsAt {
                inner: Quadratic::new(8, f64::INFINITY),
                at: 2,
                seen: Default::default(),
                token: &token,
            };
            let st = tight().with_line_search(ls).with_stop(token.clone());
            let out = minimize(&obj, m, vec![2.0; 8], &st, &mut |_| {}).unwrap();
            assert_eq!(out.termination, Termination::Interrupted, "{m} {ls:?}");
            assert_eq!(out.cost_evaluations, 2, "{m} {ls:?}: no evaluation after the request");
            assert_eq!(out.params, vec![2.0; 8], "{m} {ls:?}: the start is the last accepted point");
        }
    }
}

/// The per-iteration evaluation cap is far above what a sound line search needs: the
/// largest count over the bundled paper problems and the line-search methods.
#[test]
fn one_iteration_needs_few_evaluations() {
    let root = env!("CARGO_MANIFEST_DIR");
    let mut largest = 0;
    for (file, start) in [
        ("paper-table1.toml", Some(0)),
        ("paper-fig1.toml", None),
        ("paper-openloop.toml", Some(0)),
    ] {
        let s = crate::problem::Problem::load(format!("{root}/problems/{file}")).unwrap();
        let fb = s.feedback(start).unwrap();
        for m in [Method::Sd, Method::Lbfgs, Method::Bfgs] {
            let st = Settings::new(StopRule::Rel, 1e-9).unwrap().with_max_iter(150).unwrap();
            let out = minimize(&fb, m, vec![0.0; fb.dim()], &st, &mut |_| {}).unwrap();
            let most = out.log.windows(2).map(|w| w[1].evaluations - w[0].evaluations).max().unwrap_or(0);
            largest = largest.max(most);
        }
    }
    eprintln!("largest evaluations in one iteration: {largest}");
    assert!(largest * 4 <= adapter::ITERATION_EVALUATIONS, "{largest}");
}

/// `stationary` stops at the first iterate with `|g| <= tol max(|g_0| min(J / J_0, 1),
/// |J| / max(1, |p|))` (never on one small cost change), for every method. Here the
/// minimiser is far from the origin, so the first term decides (the next test has the
/// second decide).
#[test]
fn the_stationary_rule_stops_on_the_relative_gradient() {
    let mut shifted = Quadratic {
        offset: 10.0,
        ..Quadratic::new(6, f64::INFINITY)
    };
    shifted.c.iter_mut().for_each(|c| *c += 1000.0);
    let c_norm = shifted.c.iter().map(|c| c * c).sum::<f64>().sqrt();
    for m in Method::EVERY {
        let st = Settings::new(StopRule::Stationary, 1e-6).unwrap();
        let out = run(&shifted, m, shifted.c.iter().map(|c| c + 1.5).collect(), &st);
        let (g0, j0) = (out.log[0].gradient_norm, out.log[0].cost);
        let bar = |r: &Record| 1e-6 * g0 * (r.cost / j0).min(1.0);
        // The second term is at most J / (|c| - |p - c|), with |p - c|^2 <= 4 (J - 10)
        // (the Hessian's eigenvalues are above 0.5 by Gershgorin): far below the first.
        for r in &out.log {
            let scale = r.cost / (c_norm - (4.0 * (r.cost - 10.0)).sqrt());
            assert!(1e-6 * scale < 0.01 * bar(r), "{m}: {scale} {}", bar(r));
        }
        let n = out.log.len();
        // An exactly zero gradient meets the (default, zero) absolute test first.
        let zero = out.log[n - 1].gradient_norm == 0.0;
        let want = if zero {
            Termination::GradientNorm
        } else {
            Termination::RelativeGradient
        };
        assert_eq!(out.termination, want, "{m}: {:?}", out.log);
        assert!(out.log[n - 1].gradient_norm <= bar(&out.log[n - 1]), "{m}");
        assert!(out.log[..n - 1].iter().all(|r| r.gradient_norm > bar(r)), "{m}: stopped late");
        // The bar is below the plain relative one: the cost fell to under half the first.
        assert!(bar(&out.log[n - 1]) < 0.5 * 1e-6 * g0, "{m}");
    }
    assert!("stationary".parse::<StopRule>().is_ok() && "station".parse::<StopRule>().is_err());
}

/// From a start that is already stationary (the first gradient 1e-9, of the size
/// round-off leaves) the stationary rule stops on the gradient relative to the cost's
/// own scale `|J| / max(1, |p|)` after the first iteration, for every method: against
/// the first gradient alone it would need `|g| <= 1e-15`, and a first-order method
/// ends on the no-progress window after 50 iterations instead.
#[test]
fn the_stationary_rule_stops_at_once_at_a_stationary_start() {
    let shifted = Quadratic {
        offset: 10.0,
        ..Quadratic::new(6, f64::INFINITY)
    };
    let x0: Vec<f64> = shifted.c.iter().enumerate().map(|(i, c)| c + 1e-9 * (1.0 + i as f64)).collect();
    for m in Method::EVERY {
        let st = Settings::new(StopRule::Stationary, 1e-6).unwrap();
        let out = run(&shifted, m, x0.clone(), &st);
        assert!(out.log[0].gradient_norm < 1e-7, "{m}: {}", out.log[0].gradient_norm);
        assert_eq!(
            (out.termination.clone(), out.iterations),
            (Termination::RelativeGradient, 1),
            "{m}: {:?}",
            out.log
        );
    }
}

/// Where the cost's round-off hides a Newton step's decrease (J = 1e8 + a stiff
/// quadratic 1e-9 above it: every difference of two computed costs is 0), the
/// second-order methods still take the step, judged by the gradient it removes, and
/// end on the gradient test instead of collapsing their trust region or damping.
#[test]
fn second_order_methods_take_steps_below_the_costs_round_off() {
    let mut q = Quadratic::new(8, f64::INFINITY);
    q.a.iter_mut().for_each(|v| *v *= 1e6);
    q.offset = 1e8;
    let x0: Vec<f64> = q.c.iter().enumerate().map(|(i, c)| c + 1e-8 * (1.0 + 0.1 * i as f64)).collect();
    let mut g = vec![0.0; 8];
    let j0 = q.cost_and_gradient(&x0, &mut g);
    assert_eq!(j0, 1e8, "the start's excess over the offset is below the cost's round-off");
    let g0 = g.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(g0 > 1e-2, "{g0}");
    // The rule's tolerance so small that only the gradient test ends the run: against
    // the cost's own scale |J| / max(1, |p|) = 1e8, 1e-12 already passes at |g| 1e-4.
    let s = Settings::new(StopRule::Stationary, 1e-30)
        .unwrap()
        .with_gradient_tolerance(1e-6 * g0)
        .unwrap();
    for m in [Method::NewtonTr, Method::GaussNewton] {
        let out = run(&q, m, x0.clone(), &s);
        assert_eq!(out.termination, Termination::GradientNorm, "{m}: {out:?}");
        assert!(
            out.log.iter().skip(1).all(|r| r.note.contains("round-off step")),
            "{m}: {:?}",
            out.log
        );
        assert!(out.iterations <= 10, "{m}: {} iterations", out.iterations);
    }
}

#[test]
fn the_second_order_correction_follows_a_stiff_curved_valley() {
    // Rosenbrock with walls 1e6 stiffer than its floor: steps along the floor leave the
    // valley, and without the correction every other iteration steps back.
    let valley = Rosenbrock { a: 1e6 };
    let s = tight().with_gradient_tolerance(1e-6).unwrap();
    for m in [Method::NewtonTr, Method::GaussNewton] {
        let mut iterations = Vec::new();
        for products in [0, super::newton::CORRECTION] {
            let s = match m {
                Method::NewtonTr => s.clone().with_newton_tr(NewtonTr::new().with_correction(products)),
                _ => s.clone().with_gauss_newton(GaussNewton::new().with_correction(products)),
            };
            let out = run(&valley, m, vec![-1.2, 1.0], &s);
            assert_eq!(out.termination, Termination::GradientNorm, "{m}, {products} products: {out:?}");
            assert!(
                (out.params[0] - 1.0).abs() < 1e-6 && (out.params[1] - 1.0).abs() < 1e-6,
                "{m}: {:?}",
                out.params
            );
            let corrected = out.log.iter().filter(|r| r.note.contains("corrected by")).count();
            assert_eq!(corrected > 0, products > 0, "{m}, {products} products: {corrected} corrected steps");
            iterations.push(out.iterations);
        }
        // Measured: newton-tr 492 iterations without, 22 with; gauss-newton 477 and 218.
        let factor = if m == Method::NewtonTr { 5 } else { 2 };
        assert!(
            factor * iterations[1] <= iterations[0],
            "{m}: iterations without / with the correction: {iterations:?}"
        );
    }
}

#[test]
fn the_gauss_newton_damping_stays_at_its_floor_instead_of_underflowing() {
    // One CG product per step on a quadratic (the Gauss-Newton model is exact): every
    // step decreases the cost as predicted, rho = 1, and Nielsen's rule divides mu by 3,
    // which from mu_0 ~ 1 reaches 0 (an underflow) within 700 steps, while the
    // condition number 1000 keeps one-product steps far from the minimiser.
    let q = Quadratic {
        a: vec![1.0, 0.0, 0.0, 1000.0],
        c: vec![0.0, 0.0],
        radius: f64::INFINITY,
        offset: 1.0,
    };
    let s = tight()
        .with_max_iter(1000)
        .unwrap()
        .with_gauss_newton(GaussNewton::new().with_max_cg(1).unwrap().with_correction(0));
    let out = run(&q, Method::GaussNewton, vec![1.0, 1.0], &s);
    assert_eq!(out.termination, Termination::MaxIterations, "{:?}", out.termination);
    let mu: Vec<f64> = out.log[1..]
        .iter()
        .map(|r| {
            let at = r.note.find("mu ").expect("the note gives mu") + 3;
            r.note[at..].split([',', ';']).next().unwrap().trim().parse::<f64>().unwrap()
        })
        .collect();
    // The model's curvature along the first gradient (1, 1000): (1 + 1e9) / (1 + 1e6).
    let floor = super::newton::MU_FLOOR * (1.0 + 1e9) / (1.0 + 1e6);
    let lowest = mu.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        lowest >= 0.999 * floor && lowest <= 1.001 * floor,
        "lowest mu {lowest}, floor {floor}"
    );
}

/// `1e8 + sum c p_i^4 / 4`, with `c` so small that no difference of two computed costs
/// resolves anything: every step newton-tr takes is a round-off step.
struct FlatQuartic {
    c: f64,
}

impl Objective for FlatQuartic {
    type Solution = Vec<f64>;
    fn dim(&self) -> usize {
        2
    }
    fn cost(&self, p: &[f64]) -> f64 {
        1e8 + p.iter().map(|x| 0.25 * self.c * x.powi(4)).sum::<f64>()
    }
    fn cost_and_gradient(&self, p: &[f64], g: &mut [f64]) -> f64 {
        g.iter_mut().zip(p).for_each(|(gi, x)| *gi = self.c * x.powi(3));
        self.cost(p)
    }
    fn solution(&self, p: &[f64]) -> Vec<f64> {
        p.to_vec()
    }
    /// `diag(3 c p_i^2)`, positive semidefinite (its own Gauss-Newton model).
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], _c: crate::cost::Curvature) -> crate::error::Result<f64> {
        hv.iter_mut()
            .zip(p.iter().zip(v))
            .for_each(|(h, (x, vi))| *h = 3.0 * self.c * x * x * vi);
        Ok(self.cost(p))
    }
}

/// A round-off step's `rho` is noise, so newton-tr judges it by the gradient: each
/// Newton step on the quartic (a third of the way to 0, the gradient falling to 0.3
/// where the model predicts about 0) removes 0.7 of what the model predicts, so the
/// radius neither shrinks nor grows, and every step, shorter than the first radius 0.1,
/// is taken. Shrinking the radius to a quarter of the step, as a poor `rho` would, made
/// the next Newton step longer than the radius; the boundary step then removed too
/// little of the gradient to count, and the trust region collapsed after 1 iteration.
#[test]
fn a_round_off_step_leaves_the_trust_region_alone() {
    let q = FlatQuartic { c: 1e-6 };
    let x0 = vec![0.2, 0.15];
    let mut g = vec![0.0; 2];
    assert_eq!(q.cost_and_gradient(&x0, &mut g), 1e8, "the quartic is below the cost's round-off");
    let g0 = g.iter().map(|v| v * v).sum::<f64>().sqrt();
    // Only the gradient test ends the run (as in the test above).
    let s = Settings::new(StopRule::Stationary, 1e-30)
        .unwrap()
        .with_gradient_tolerance(1e-6 * g0)
        .unwrap();
    let out = run(&q, Method::NewtonTr, x0, &s);
    assert_eq!(out.termination, Termination::GradientNorm, "{out:?}");
    assert!(out.log.iter().skip(1).all(|r| r.note.contains("round-off step")), "{:?}", out.log);
    assert!(out.iterations <= 15, "{} iterations", out.iterations);
}

#[test]
fn a_rejected_trial_reuses_its_points_products() {
    // The stiff Rosenbrock valley rejects trial steps; with the product memo a retry
    // costs no product, and the path is the same bits as recomputing them.
    let valley = Rosenbrock { a: 1e6 };
    let s = tight().with_gradient_tolerance(1e-6).unwrap();
    let with = |bytes: usize| {
        let s = s.clone().with_newton_tr(NewtonTr::new().with_product_memory(bytes));
        run(&valley, Method::NewtonTr, vec![-1.2, 1.0], &s)
    };
    let (memo, fresh) = (with(super::newton::PRODUCT_MEMORY), with(0));
    let rejected = fresh.log.iter().filter(|r| r.note.contains("rejected")).count();
    assert!(rejected > 0, "no rejected trial: the test sees nothing");
    assert_eq!(memo.params, fresh.params);
    assert_eq!(memo.iterations, fresh.iterations);
    let notes = |o: &Outcome| o.log.iter().map(|r| r.note.clone()).collect::<Vec<_>>();
    assert_eq!(notes(&memo), notes(&fresh));
    assert!(
        memo.hessian_products < fresh.hessian_products,
        "products with the memo {} vs without {}",
        memo.hessian_products,
        fresh.hessian_products
    );
}

/// A stiff quadratic 1e-12 above a cost of 100 whose computed value carries a
/// deterministic round-off of up to 1e-14 of it, as a rollout's sum of stage costs
/// does; the gradient and products are exact.
struct NoisyQuadratic(Quadratic);

impl NoisyQuadratic {
    /// A pseudo-random round-off in `[-1e-14, 1e-14] |f|`, a function of the point's bits.
    fn noise(p: &[f64], f: f64) -> f64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for v in p {
            h = (h ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3);
        }
        let unit = (h >> 11) as f64 / (1u64 << 53) as f64;
        (2.0 * unit - 1.0) * 1e-14 * f.abs()
    }
}

impl Objective for NoisyQuadratic {
    type Solution = Vec<f64>;
    fn dim(&self) -> usize {
        self.0.dim()
    }
    fn cost(&self, p: &[f64]) -> f64 {
        let mut g = vec![0.0; p.len()];
        self.cost_and_gradient(p, &mut g)
    }
    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        let f = self.0.cost_and_gradient(p, grad);
        f + Self::noise(p, f)
    }
    fn solution(&self, p: &[f64]) -> Vec<f64> {
        p.to_vec()
    }
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], c: crate::cost::Curvature) -> crate::error::Result<f64> {
        self.0.hessian_product(p, v, hv, c)?;
        Ok(self.cost(p))
    }
}

/// Below the cost's round-off newton-tr judges a step by the gradient it removes
/// against the model's prediction, so a radius far shorter than the Newton step grows
/// back to it. Judged by the cost (which rises by its noise half of the time) and by the
/// gradient halving (which a boundary step short of the Newton step does not do), the
/// same run collapsed its trust region; Figure 1's problem did so at J = 44.020486.
#[test]
fn below_the_round_off_the_trust_region_follows_the_gradient() {
    let mut q = Quadratic::new(8, f64::INFINITY);
    q.a.iter_mut().for_each(|v| *v *= 1e6);
    q.offset = 100.0;
    let q = NoisyQuadratic(q);
    let x0: Vec<f64> = q.0.c.iter().enumerate().map(|(i, c)| c + 3e-10 * (1.0 + 0.1 * i as f64)).collect();
    let mut g = vec![0.0; 8];
    q.cost_and_gradient(&x0, &mut g);
    let g0 = g.iter().map(|v| v * v).sum::<f64>().sqrt();
    let s = Settings::new(StopRule::Stationary, 1e-12)
        .unwrap()
        .with_gradient_tolerance(1e-6 * g0)
        .unwrap()
        .with_newton_tr(NewtonTr::new().with_first_radius(1e-13).unwrap());
    let out = run(&q, Method::NewtonTr, x0, &s);
    assert_eq!(out.termination, Termination::GradientNorm, "{out:?}");
    assert!(out.log.iter().skip(1).all(|r| r.note.contains("round-off step")), "{:?}", out.log);
    let rose = out.log.windows(2).any(|w| w[1].cost > w[0].cost);
    assert!(rose, "no accepted step raised the computed cost: the noise is not exercised");
    assert!(out.iterations <= 40, "{} iterations", out.iterations);
}

/// What a solver sees through the adapter on `scale`, as an [`Objective`], so that the
/// finite-difference checks apply to it (a fresh adapter per call: each has its own cache).
struct Seen<'a, O> {
    obj: &'a O,
    scale: CostScale,
}

impl<O: Objective> Objective for Seen<'_, O> {
    type Solution = ();
    fn dim(&self) -> usize {
        self.obj.dim()
    }
    fn cost(&self, p: &[f64]) -> f64 {
        let evals = Evaluations::watching(StopToken::new(), self.scale);
        Counted::<O, Vec<f64>>::new(self.obj, &evals).cost(&p.to_vec()).unwrap()
    }
    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        let evals = Evaluations::watching(StopToken::new(), self.scale);
        let counted = Counted::<O, Vec<f64>>::new(self.obj, &evals);
        grad.copy_from_slice(&counted.gradient(&p.to_vec()).unwrap());
        counted.cost(&p.to_vec()).unwrap()
    }
    fn solution(&self, _: &[f64]) {}
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], c: crate::cost::Curvature) -> crate::error::Result<f64> {
        use super::newton::HessianProducts;
        let evals = Evaluations::watching(StopToken::new(), self.scale);
        let counted = Counted::<O, Vec<f64>>::new(self.obj, &evals);
        counted.product(p, v, hv, c).map_err(|e| crate::Error::Solver(e.to_string()))?;
        Ok(counted.cost(&p.to_vec()).unwrap())
    }
}

/// On the log scale the solver sees `ln J`, `g / J` and `(H / J - g g' / J^2) v`
/// (`(H_GN / J) v` for Gauss-Newton): the first two against central differences of
/// `ln J`, the product against central differences of that gradient, on Rosenbrock and
/// on an unstable COMPleib system's `J_h` (NN1, e^36 over the horizon from K = 0).
#[test]
fn the_log_scale_hands_the_solver_ln_j_and_its_exact_derivatives() {
    use crate::cost::Curvature;
    let rosen = Rosenbrock { a: 10.0 };
    let seen = Seen {
        obj: &rosen,
        scale: CostScale::Log,
    };
    let p = [-0.7, 1.3];
    assert_eq!(seen.cost(&p), rosen.cost(&p).ln());
    let c = gradient_check(&seen, &p, None, 1e-6);
    assert!(c.normwise < 1e-8, "{c:?}");
    for v in [[1.0, 0.0], [0.3, -0.8]] {
        let err = crate::objective::hessian_check(&seen, &p, &v).unwrap();
        assert!(err < 1e-6, "{v:?}: {err:e}");
        let (mut gn, mut plain) = ([0.0; 2], [0.0; 2]);
        seen.hessian_product(&p, &v, &mut gn, Curvature::GaussNewton).unwrap();
        rosen.hessian_product(&p, &v, &mut plain, Curvature::GaussNewton).unwrap();
        let j = rosen.cost(&p);
        assert!(
            gn.iter().zip(&plain).all(|(a, b)| (a - b / j).abs() <= 1e-15 * (b / j).abs()),
            "{gn:?}"
        );
    }

    let path = format!("{}/problems/compleib/NN1.toml", env!("CARGO_MANIFEST_DIR"));
    let s = crate::problem::Problem::load(path).unwrap();
    let fb = s.feedback(None).unwrap();
    let seen = Seen {
        obj: &fb,
        scale: CostScale::Log,
    };
    for p in [[0.0, 0.0], [-3.0, -40.0]] {
        let j = fb.cost(&p);
        assert!(j > 1e2 && j.is_finite(), "{j}");
        assert_eq!(seen.cost(&p), j.ln());
        let c = gradient_check(&seen, &p, None, 1e-6);
        assert!(c.normwise < 1e-6, "{p:?}: {c:?}");
        for v in [[1.0, 0.0], [0.0, 1.0], [0.6, -0.8]] {
            let err = crate::objective::hessian_check(&seen, &p, &v).unwrap();
            assert!(err < 1e-6, "{p:?} {v:?}: {err:e}");
        }
    }

    // A product at a point other than the last one evaluated (newton-tr's products
    // after a rejected trial) takes that point's gradient: the same product.
    let evals = Evaluations::watching(StopToken::new(), CostScale::Log);
    let counted = Counted::<_, Vec<f64>>::new(&fb, &evals);
    let (p, v) = (vec![-3.0, -40.0], [0.6, -0.8]);
    let mut first = [0.0; 2];
    super::newton::HessianProducts::product(&counted, &p, &v, &mut first, Curvature::Exact).unwrap();
    counted.cost(&vec![-2.0, -30.0]).unwrap();
    let mut again = [0.0; 2];
    super::newton::HessianProducts::product(&counted, &p, &v, &mut again, Curvature::Exact).unwrap();
    assert_eq!(first, again);
}

/// On the log scale every method finds the same minimiser as on J, and the log, the
/// stopping rules and the result are in J (the first row is J(x0), not ln J(x0)).
#[test]
fn on_the_log_scale_every_method_finds_the_minimiser_in_j() {
    let q = Quadratic {
        offset: 1.0,
        ..Quadratic::new(8, f64::INFINITY)
    };
    let x0 = vec![2.0; 8];
    for m in Method::EVERY {
        let out = run(&q, m, x0.clone(), &tight().with_scale(CostScale::Log));
        // J settles at its floor 1 to the last bit, where `rel` stops on a zero change.
        assert!(
            matches!(out.termination, Termination::GradientNorm | Termination::CostChange),
            "{m}: {out:?}"
        );
        let err = out.params.iter().zip(&q.c).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err < 1e-7, "{m}: {err:e}");
        assert_eq!(out.log[0].cost, q.cost(&x0), "{m}");
        assert_eq!(out.cost, q.cost(&out.params), "{m}");
        assert!((out.cost - 1.0).abs() < 1e-15, "{m}: {}", out.cost);
    }
}

/// `ln J` of `J <= 0` does not exist: a start there is refused with a message naming
/// the setting, and a run that reaches `J <= 0` ends on the last point with `J > 0`.
#[test]
fn the_log_scale_refuses_a_cost_at_or_below_zero() {
    let q = Quadratic {
        offset: -0.5,
        ..Quadratic::new(4, f64::INFINITY)
    };
    let st = tight().with_scale(CostScale::Log);
    let e = minimize(&q, Method::Bfgs, q.c.clone(), &st, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("ln J needs J > 0") && e.contains("solver.scale"), "{e}");
    for m in Method::EVERY {
        let out = run(&q, m, vec![2.0; 4], &st);
        match &out.termination {
            Termination::LineSearchFailed(why) => assert!(why.contains("ln J needs J > 0"), "{m}: {why}"),
            t => panic!("{m}: {t:?}"),
        }
        assert!(out.cost > 0.0 && out.cost == q.cost(&out.params), "{m}: {}", out.cost);
    }
}
