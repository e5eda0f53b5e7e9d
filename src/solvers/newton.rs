//! # Second-order methods: trust-region Newton-CG and Levenberg-Marquardt
//!
//! Both are matrix-free: they see the Hessian only through
//! [`Objective::hessian_product`](crate::objective::Objective::hessian_product) (the
//! exact forward-over-adjoint product, or its Gauss-Newton model), and solve the step
//! equation by conjugate gradients.
//!
//! **`newton-tr`** (Nocedal & Wright, algorithms 4.1 and 7.2): the step minimises the
//! quadratic model `m(z) = g'z + z'Hz/2` inside `|z| <= Delta` by Steihaug-Toint CG: CG
//! from `z = 0` stops at the boundary when it would leave it, follows a direction of
//! negative curvature (`d'Hd <= 0`) to the boundary, or stops inside when the residual
//! is below `eta_k |g|`, `eta_k = min(FORCING_CAP, sqrt(|g| / |g_0|))` (superlinear
//! forcing, N&W eq. 7.3, relative to the first gradient; `FORCING_CAP = 0.1`). The ratio `rho = (J(x) - J(x + z)) / (m(0) - m(z))` accepts the step
//! when `rho > 1e-4`, shrinks `Delta` to `|z| / 4` when `rho < 1/4` and doubles it
//! (at most `1e10 Delta_0`) when `rho > 3/4` on the boundary. Rejected steps are
//! retried with the smaller radius inside the same iteration, so an iteration always
//! moves (the cost-change stopping rule never sees a zero step). A retry costs no
//! Hessian-vector product: Steihaug-CG's iterates do not depend on the radius until the
//! one that leaves it, so the retry repeats the first solve's directions and takes their
//! products from a memo ([`ProductMemo`]). `Delta_0 = first_radius max(1, |x_0|)`,
//! default 0.1 (the first BFGS step's length).
//!
//! **Second-order correction.** In a curved valley whose walls are much stiffer than
//! its floor, a step along the floor (a boundary step, often along negative curvature)
//! leaves the valley: the new gradient is dominated by the stiff directions, `rho` is
//! poor, the radius shrinks, and the next iteration is a tiny Newton step back to the
//! floor. When a boundary step's `rho` is at most 3/4, newton-tr therefore tries the
//! corrected point `x + z + c`, `c` from [`CORRECTION`] Steihaug-CG products on the
//! model at `x + z` (the stiff part of the new gradient is what the first products
//! solve), and keeps it when its `rho` (against the same prediction `m(0) - m(z)`) is
//! higher; the radius then follows the corrected `rho`. This is the second-order
//! correction of constrained optimisation (N&W section 15.6) with the stiff directions
//! in the constraints' role. Log rows say `corrected by N products`. gauss-newton does
//! the same on every step with `rho <= 3/4` (Levenberg-Marquardt has no boundary), the
//! correction on the damped model `G + mu I` of `x + z`. On Rosenbrock's function with
//! walls `1e6` times stiffer than its floor, from (-1.2, 1), newton-tr needs 492
//! iterations without it and 22 with it, gauss-newton 477 and 218 (a test).
//!
//! **`gauss-newton`** (Levenberg-Marquardt): the step solves `(G + mu I) z = -g` by CG,
//! `G` the Gauss-Newton model `Jr'Jr` of the residual form (positive semidefinite), and
//! `mu` adapts by Nielsen's rule: after an accepted step (`rho > 0`, `rho` against the
//! undamped model) `mu *= max(1/3, 1 - (2 rho - 1)^3)`, after a rejected one `mu *= nu`,
//! `nu *= 2`. `mu_0 = 1e-3 g'Gg / g'g`, the model's curvature along the gradient, and
//! `mu` stays at or above [`MU_FLOOR`] `g'Gg / g'g` (so it cannot underflow to 0).
//!
//! **Steps below the cost's round-off.** On an ill-conditioned Hessian the last of the
//! gradient sits on the stiffest directions, whose Newton step lowers `J` by less than
//! a difference of two computed costs resolves (`ROUND_OFF |J|`); the ratio `rho` is
//! then noise. Such a step is judged by the gradient instead, whose change is not noise,
//! rather than shrinking the radius or raising the damping until the run ends on a step
//! no test could judge. newton-tr replaces `rho` by the gradient norm the step removes
//! over what the model `g + Hz` predicts it removes (`gradient_ratio`), accepts the
//! step when that is at least 1/4 and the cost has not risen by more than its
//! round-off, and moves the radius by it as by `rho`. gauss-newton takes such a step
//! when the cost does not rise and the gradient norm falls to half (`round_off_step`).
//!
//! **Why our own solvers.** argmin's `TrustRegion` + `Steihaug` asks the problem for a
//! materialised Hessian (`Hessian::hessian` returning a value that `ArgminDot`s
//! infallibly) and keeps it in an `IterState` with a Hessian slot. Our monitor's state
//! has none, the Hessian of a gain problem is never formed (486 to 36 000 parameters),
//! and our product can fail (a diverging closed loop, a cost term without second
//! derivatives), which `ArgminDot` cannot report.
//!
//! **Reference.** J. Nocedal, S. J. Wright, Numerical Optimization, 2nd ed., Springer
//! 2006, sections 4.1, 7.1, 10.3; H. B. Nielsen, Damping parameter in Marquardt's
//! method, IMM-REP-1999-05, DTU.

use super::dot;
use crate::cost::Curvature;
use crate::error::{Error, Result};
use argmin::core::{CostFunction, Gradient, IterState, Problem, Solver, State as _, TerminationReason, KV};

type State = IterState<Vec<f64>, Vec<f64>, (), (), (), f64>;

/// What the second-order solvers need of a problem beyond cost and gradient.
pub(crate) trait HessianProducts {
    /// `hv = H(p) v` (or the Gauss-Newton model's product).
    fn product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: Curvature) -> std::result::Result<(), argmin::core::Error>;

    /// The size of a cost for the round-off tests (`ROUND_OFF` times it): `|J|`, or 1
    /// for a cost on the log scale (see [`super::CostScale`]).
    fn cost_size(&self, cost: f64) -> f64 {
        cost.abs()
    }
}

/// A Hessian-vector product `(v, hv) -> hv = H v` at a fixed point.
type ProductFn<'a> = dyn FnMut(&[f64], &mut [f64]) -> std::result::Result<(), argmin::core::Error> + 'a;

/// A CG step for the model `g'z + z'(H + mu I)z/2`.
#[derive(Debug)]
struct CgStep {
    z: Vec<f64>,
    /// `(H + mu I) z`.
    hz: Vec<f64>,
    iterations: usize,
    /// CG met `d'(H + mu I)d <= 0` and went to the boundary along it.
    negative_curvature: bool,
    /// The step ends on the trust-region boundary.
    boundary: bool,
}

impl CgStep {
    /// `m(0) - m(z)` of the model with curvature `H + (mu - undamp) I`.
    fn decrease(&self, g: &[f64], undamp: f64) -> f64 {
        -(dot(g, &self.z) + 0.5 * (dot(&self.z, &self.hz) - undamp * dot(&self.z, &self.z)))
    }
}

/// `tau >= 0` with `|z + tau d| = radius` (`|z| <= radius`).
fn to_boundary(z: &[f64], d: &[f64], radius: f64) -> f64 {
    let (zd, dd, zz) = (dot(z, d), dot(d, d), dot(z, z));
    let disc = (zd * zd + dd * (radius * radius - zz)).max(0.0);
    (-zd + disc.sqrt()) / dd.max(f64::MIN_POSITIVE)
}

fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    y.iter_mut().zip(x).for_each(|(yi, xi)| *yi += a * xi);
}

/// Steihaug-Toint CG on `(H + mu I) z = -g` inside `|z| <= radius` (`radius = inf`: plain
/// CG that stops at negative curvature), residual tolerance `tol`, at most `max_iter`
/// products.
fn steihaug(
    hvp: &mut ProductFn<'_>,
    g: &[f64],
    mu: f64,
    radius: f64,
    tol: f64,
    max_iter: usize,
) -> std::result::Result<CgStep, argmin::core::Error> {
    let n = g.len();
    let mut step = CgStep {
        z: vec![0.0; n],
        hz: vec![0.0; n],
        iterations: 0,
        negative_curvature: false,
        boundary: false,
    };
    let mut r = g.to_vec();
    let mut d: Vec<f64> = g.iter().map(|v| -v).collect();
    let mut rr = dot(&r, &r);
    let mut hd = vec![0.0; n];
    while step.iterations < max_iter && rr.sqrt() > tol {
        hvp(&d, &mut hd)?;
        axpy(&mut hd, mu, &d);
        step.iterations += 1;
        let dhd = dot(&d, &hd);
        let boundary = |step: &mut CgStep, d: &[f64], hd: &[f64]| {
            let tau = to_boundary(&step.z, d, radius);
            axpy(&mut step.z, tau, d);
            axpy(&mut step.hz, tau, hd);
            step.boundary = true;
        };
        if !(dhd > 0.0) {
            step.negative_curvature = true;
            if radius.is_finite() {
                boundary(&mut step, &d, &hd);
            } else if step.iterations == 1 {
                // No radius to go to: a gradient step scaled by the damping.
                let s = 1.0 / mu.max(f64::MIN_POSITIVE);
                axpy(&mut step.z, s, &d);
                axpy(&mut step.hz, s, &hd);
            }
            return Ok(step);
        }
        let alpha = rr / dhd;
        let mut z1 = step.z.clone();
        axpy(&mut z1, alpha, &d);
        if dot(&z1, &z1).sqrt() >= radius {
            boundary(&mut step, &d, &hd);
            return Ok(step);
        }
        step.z = z1;
        axpy(&mut step.hz, alpha, &hd);
        axpy(&mut r, alpha, &hd);
        let rr1 = dot(&r, &r);
        let beta = rr1 / rr;
        rr = rr1;
        d.iter_mut().zip(&r).for_each(|(di, ri)| *di = -ri + beta * *di);
    }
    Ok(step)
}

/// The Hessian-vector products of one point's CG solves, in call order, so that a retry
/// with a smaller radius costs no product. Steihaug-CG's iterates do not depend on the
/// radius until the one that leaves it: a retry at the same point repeats the first
/// solve's directions `d_0, d_1, ...` bit for bit and stops earlier, so the `j`-th
/// product of a retry is the `j`-th of the first solve. Each call checks that its
/// direction is the stored one (and computes afresh when it is not), so the memo can
/// never hand back a product of another direction.
///
/// Measured on IV-C from K = 0 (`trajbench synthesize problems/paper-openloop.toml
/// --method newton-tr --rule stationary --tol 1e-9 --gradient-tol 0.0275`, 913
/// iterations, 142 rejected trials, before the planar products of `Rollout::reduction`
/// changed the path): 54 956 products without the memo, 42 835 with it,
/// the same path.
struct ProductMemo {
    n: usize,
    /// Products kept at most (the memory budget over `2 n` numbers each).
    capacity: usize,
    /// `d_0, hd_0, d_1, hd_1, ...`, each `n` long.
    stored: Vec<f64>,
    /// The call of the current solve.
    next: usize,
}

/// Bytes a point's product memo may hold (64 MiB: every product of a 250-product solve
/// up to 16 000 parameters; larger problems keep the first products only).
pub const PRODUCT_MEMORY: usize = 64 << 20;

impl ProductMemo {
    fn new(n: usize, bytes: usize) -> Self {
        let capacity = bytes / (16 * n.max(1));
        ProductMemo {
            n,
            capacity,
            stored: Vec::new(),
            next: 0,
        }
    }

    fn kept(&self) -> usize {
        self.stored.len() / (2 * self.n.max(1))
    }

    /// `hd = H d` for the solve's next call: the stored product when this call's
    /// direction is the stored one, else `compute`'s (kept while the budget allows).
    fn product(&mut self, d: &[f64], hd: &mut [f64], compute: &mut ProductFn<'_>) -> std::result::Result<(), argmin::core::Error> {
        let (j, n) = (self.next, self.n);
        self.next += 1;
        if j < self.kept() {
            let at = 2 * n * j;
            if self.stored[at..at + n] == *d {
                hd.copy_from_slice(&self.stored[at + n..at + 2 * n]);
                return Ok(());
            }
            self.stored.truncate(at);
        }
        compute(d, hd)?;
        if j == self.kept() && j < self.capacity {
            self.stored.extend_from_slice(d);
            self.stored.extend_from_slice(hd);
        }
        Ok(())
    }

    /// The next solve starts again from the first product.
    fn rewind(&mut self) {
        self.next = 0;
    }
}

/// Trust-region Newton-CG (`newton-tr`); see the module docs.
#[derive(Clone, Debug, PartialEq)]
pub struct NewtonTr {
    first_radius: f64,
    max_cg: usize,
    correction: usize,
    radius: f64,
    max_radius: f64,
    first_gradient: f64,
    /// Bytes of a point's [`ProductMemo`] (0: none).
    product_memory: usize,
}

impl Default for NewtonTr {
    fn default() -> Self {
        Self::new()
    }
}

/// The largest CG forcing term `eta_k` (N&W suggest 0.5). Measured on IV-C from K = 0
/// (`newton-tr`, J at 30 s / 60 s): 0.5 gives 9.5483 after 300 iterations (29.5 s),
/// 0.1 gives 9.5451 / 9.5375 and 0.01 gives 9.5462 / 9.5393: the loose default takes
/// many one-product steps along the stiffest direction.
pub const FORCING_CAP: f64 = 0.1;

/// Rejected trial steps in one iteration before the solver gives up.
pub const MAX_TRIALS: usize = 60;

/// CG products of the second-order correction (0: none; see the module docs). Measured
/// on IV-C from K = 0 (`trajbench synthesize problems/paper-openloop.toml --method
/// newton-tr --rule stationary --tol 1e-9 --max-iter 1500`, J at 30 s / 60 s, two runs
/// sharing the 2 cores): 0 products 9.5346 / 9.5291, 1: 9.5304 / 9.5265, 2:
/// 9.5242 / 9.5211, 3: 9.5256 (the trust region collapsed at 25 s), 4: 9.5266 / 9.5220.
pub const CORRECTION: usize = 2;

/// The same for gauss-newton, where it applies to every step with `rho <= 3/4` (there is
/// no boundary). Measured (`trajbench synthesize PROBLEM --method gauss-newton --rule
/// stationary --tol 1e-9 --max-iter 400`, J at 30 s / 60 s / the end, two runs sharing
/// the 2 cores): IV-C from K = 0, without 9.5542 / 9.5392 / 9.536155, with 2 products
/// 9.5400 / 9.5220 / 9.518919; Table I start 0, without 160.4997 / 160.4991 / 160.4991
/// (the damping grew to inf at iteration 364), with 160.0382 / 159.9818 / 159.9776.
/// (Measured before [`MU_FLOOR`]; with it the damping reaches its floor on Table I start
/// 0 and the corrected run ends at 159.978345 after 400 iterations. These are paths of
/// the products on all states, `--all-state-products` since the planar products.)
pub const GN_CORRECTION: usize = 2;

/// CG products per step at most, by default. IV-C (486 gains, Hessian eigenvalues
/// about -800 to 5e10) is where the cap binds; see the issue note for the measurement.
pub const MAX_CG: usize = 250;

impl NewtonTr {
    /// `Delta_0 = 0.1 max(1, |x_0|)`, at most [`MAX_CG`] products per step.
    pub fn new() -> Self {
        NewtonTr {
            first_radius: 0.1,
            max_cg: MAX_CG,
            correction: CORRECTION,
            radius: 0.0,
            max_radius: 0.0,
            first_gradient: 1.0,
            product_memory: PRODUCT_MEMORY,
        }
    }

    /// `Delta_0 / max(1, |x_0|)`.
    pub fn first_radius(&self) -> f64 {
        self.first_radius
    }

    /// Products per CG solve at most.
    pub fn max_cg(&self) -> usize {
        self.max_cg
    }

    /// Products of the second-order correction.
    pub fn correction(&self) -> usize {
        self.correction
    }

    /// Bytes of a point's product memo.
    pub fn product_memory(&self) -> usize {
        self.product_memory
    }

    /// Bytes a point's products may take to be reused by its retries (0: recompute them;
    /// the path is the same either way, only the product count differs).
    pub fn with_product_memory(mut self, bytes: usize) -> Self {
        self.product_memory = bytes;
        self
    }

    /// `Delta_0 = length max(1, |x_0|)`, finite and > 0.
    pub fn with_first_radius(mut self, length: f64) -> Result<Self> {
        self.first_radius = Error::positive("newton-tr", "first_radius", length)?;
        Ok(self)
    }

    /// Products per CG solve at most, >= 1.
    pub fn with_max_cg(mut self, products: usize) -> Result<Self> {
        if products == 0 {
            return Err(Error::invalid("newton-tr", "max_cg", "expected at least 1 product, found 0"));
        }
        self.max_cg = products;
        Ok(self)
    }

    /// Products of the second-order correction (0 turns it off; see the module docs).
    pub fn with_correction(mut self, products: usize) -> Self {
        self.correction = products;
        self
    }
}

/// A trial point: `x + z`, its cost and gradient, and `rho`.
type Trial = (Vec<f64>, f64, Vec<f64>, f64);

/// The trial point `x + z` with its cost and gradient (one evaluation, cached) and
/// `rho = (J(x) - J(x + z)) / predicted` (`-inf` when the model predicts no decrease).
fn try_step<O>(problem: &mut Problem<O>, x: &[f64], cost: f64, z: &[f64], predicted: f64) -> std::result::Result<Trial, argmin::core::Error>
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>>,
{
    let x1: Vec<f64> = x.iter().zip(z).map(|(a, b)| a + b).collect();
    let c1 = problem.cost(&x1)?;
    let g1 = problem.gradient(&x1)?;
    let rho = if predicted > 0.0 {
        (cost - c1) / predicted
    } else {
        f64::NEG_INFINITY
    };
    Ok((x1, c1, g1, rho))
}

/// The second-order correction of a trial (see the module docs): `products` Steihaug
/// products on the model at the trial point (`curvature`, damping `mu`, inside
/// `radius`), and the corrected point when its `rho` against the same `predicted`
/// decrease is higher (with the products used), else the trial unchanged.
#[allow(clippy::too_many_arguments)]
fn correct<O>(
    problem: &mut Problem<O>,
    cost: f64,
    trial: Trial,
    predicted: f64,
    curvature: Curvature,
    mu: f64,
    radius: f64,
    products_at_most: usize,
) -> std::result::Result<(Trial, Option<usize>), argmin::core::Error>
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>> + HessianProducts,
{
    let c = {
        let mut hvp = products(problem, &trial.0, curvature);
        steihaug(&mut hvp, &trial.2, mu, radius, 0.0, products_at_most)?
    };
    let second = try_step(problem, &trial.0, cost, &c.z, predicted)?;
    Ok(if second.3 > trial.3 {
        (second, Some(c.iterations))
    } else {
        (trial, None)
    })
}

fn products<'a, O: HessianProducts>(
    problem: &'a Problem<O>,
    x: &'a [f64],
    curvature: Curvature,
) -> impl FnMut(&[f64], &mut [f64]) -> std::result::Result<(), argmin::core::Error> + 'a {
    move |v, hv| match problem.problem.as_ref() {
        Some(p) => p.product(x, v, hv, curvature),
        None => Err(argmin::core::Error::msg("newton: problem taken")),
    }
}

fn norm(v: &[f64]) -> f64 {
    dot(v, v).sqrt()
}

/// Model decreases at or below `ROUND_OFF |J|` are below what a difference of two
/// computed costs resolves (J sums thousands of stage costs, each exact to about 1e-16
/// relative; measured on Table I start 0 at J = 160.37: the gradient's round-off is
/// 3e-4 to 8e-4 absolute against 0.25, where the Hessian's largest eigenvalue is 1.4e12,
/// so removing that gradient lowers J by about |g|^2 / (2 lambda) = 2e-14, 1e-16 |J|).
pub const ROUND_OFF: f64 = 1e-13;

/// The fraction of the gradient norm a round-off step must remove.
const ROUND_OFF_DROP: f64 = 0.5;

/// A step whose predicted decrease is below the cost's round-off (`ROUND_OFF |J|`)
/// cannot be judged by the ratio of actual to predicted decrease: both are noise. It is
/// taken when the cost does not rise and the gradient norm falls to at most
/// `ROUND_OFF_DROP` of `gnorm`: the stiff directions of an ill-conditioned Hessian,
/// where the last of the gradient lives, are then solved by their Newton step (whose
/// quadratic convergence the gradient shows) instead of ending the run.
fn round_off_step(cost: f64, size: f64, c1: f64, predicted: f64, gnorm: f64, g1: &[f64]) -> bool {
    below_round_off(predicted, size) && c1 <= cost && norm(g1) <= ROUND_OFF_DROP * gnorm
}

/// A predicted decrease at or below `ROUND_OFF size` (`size` the cost's
/// [`HessianProducts::cost_size`], `|J|`): its `rho` is noise.
fn below_round_off(predicted: f64, size: f64) -> bool {
    predicted.abs() <= ROUND_OFF * size
}

/// The size of `cost` for the round-off tests, as the problem measures it.
fn size_of<O: HessianProducts>(problem: &Problem<O>, cost: f64) -> f64 {
    problem.problem.as_ref().map_or(cost.abs(), |p| p.cost_size(cost))
}

/// newton-tr's ratio of a step below the cost's round-off: the gradient norm it removes
/// over the norm the model `g + H z` predicts it removes,
/// `(|g| - |g(x + z)|) / (|g| - |g + H z|)` (`-inf` when the model predicts none). Its
/// cost decrease is noise, but the gradient it changes is not: on Figure 1's problem
/// at J = 44.020486 (`|g|` = 6.8e-3, the gradient along the stiffest direction, curvature
/// 9.2e8) the computed cost rose by 3.6e-13 under the full Newton step along the
/// gradient, which took the gradient to 1.1e-3, as the model says. Judged by the cost
/// (it must not rise) and by the gradient falling to half, such steps were rejected at
/// random, and each rejection shrank the radius below the Newton step until the trust
/// region collapsed; a boundary step that removes what the model predicts now doubles
/// the radius, as a good `rho` does.
fn gradient_ratio(g: &[f64], gnorm: f64, hz: &[f64], g1: &[f64]) -> f64 {
    let model: f64 = g.iter().zip(hz).map(|(a, b)| (a + b) * (a + b)).sum::<f64>().sqrt();
    let predicted = gnorm - model;
    if predicted > 0.0 {
        (gnorm - norm(g1)) / predicted
    } else {
        f64::NEG_INFINITY
    }
}

/// The CG tolerance `min(cap, sqrt(|g| / |g_0|)) |g|`.
fn forcing(g: f64, g0: f64, cap: f64) -> f64 {
    (g / g0.max(f64::MIN_POSITIVE)).sqrt().min(cap) * g
}

impl<O> Solver<O, State> for NewtonTr
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>> + HessianProducts,
{
    fn name(&self) -> &str {
        "Newton-CG trust region"
    }

    fn init(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, cost, grad) = super::start_point(problem, &mut state, "newton-tr")?;
        self.radius = self.first_radius * norm(&x).max(1.0);
        self.max_radius = 1e10 * self.radius;
        self.first_gradient = norm(&grad);
        Ok((state.param(x).cost(cost).gradient(grad), None))
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, g) = super::current_point(&mut state, "newton-tr")?;
        let cost = state.cost;
        let gnorm = norm(&g);
        let mut notes = Vec::new();
        let mut memo = ProductMemo::new(x.len(), self.product_memory);
        for trial in 0..MAX_TRIALS {
            let step = {
                let mut exact = products(problem, &x, Curvature::Exact);
                memo.rewind();
                let mut hvp = |d: &[f64], hd: &mut [f64]| memo.product(d, hd, &mut exact);
                steihaug(
                    &mut hvp,
                    &g,
                    0.0,
                    self.radius,
                    forcing(gnorm, self.first_gradient, FORCING_CAP),
                    self.max_cg,
                )?
            };
            let predicted = step.decrease(&g, 0.0);
            // Below the cost's round-off the ratio of two cost differences is noise; the
            // step is judged by the gradient it removes against the model's prediction
            // (`gradient_ratio`), and the correction, chosen by that noise, is skipped.
            let size = size_of(problem, cost);
            let noise = below_round_off(predicted, size);
            let mut tried = try_step(problem, &x, cost, &step.z, predicted)?;
            let mut corrected = None;
            if self.correction > 0 && step.boundary && !noise && !(tried.3 > 0.75) {
                (tried, corrected) = correct(problem, cost, tried, predicted, Curvature::Exact, 0.0, self.radius, self.correction)?;
            }
            let (x1, c1, g1, rho) = tried;
            let zn = norm(&step.z);
            let (ratio, accepted) = if noise {
                let ratio = gradient_ratio(&g, gnorm, &step.hz, &g1);
                (ratio, ratio >= 0.25 && c1 <= cost + ROUND_OFF * size)
            } else {
                (rho, rho > 1e-4 && c1 < cost)
            };
            if !(ratio >= 0.25) {
                self.radius = 0.25 * zn;
            } else if ratio > 0.75 && step.boundary {
                self.radius = (2.0 * self.radius).min(self.max_radius);
            }
            if accepted {
                if noise {
                    notes.push("round-off step".into());
                }
                if let Some(k) = corrected {
                    notes.push(format!("corrected by {k} products"));
                }
                notes.push(format!(
                    "cg {}{}{}",
                    step.iterations,
                    if step.negative_curvature { ", negative curvature" } else { "" },
                    if trial > 0 { format!(", {trial} rejected") } else { String::new() }
                ));
                let kv = argmin::kv!("note" => notes.join("; "););
                return Ok((state.param(x1).cost(c1).gradient(g1), Some(kv)));
            }
            if self.radius <= 1e-15 * norm(&x).max(1.0) {
                break;
            }
        }
        let why = format!("trust region collapsed to {:.3e} without an acceptable step", self.radius);
        Ok((state.param(x).gradient(g).terminate_with(TerminationReason::SolverExit(why)), None))
    }
}

/// Levenberg-Marquardt on the Gauss-Newton model (`gauss-newton`); see the module docs.
#[derive(Clone, Debug, PartialEq)]
pub struct GaussNewton {
    max_cg: usize,
    correction: usize,
    mu: f64,
    /// `MU_FLOOR` times the model's curvature along the first gradient.
    mu_floor: f64,
    nu: f64,
    first_gradient: f64,
}

/// The damping's floor relative to the Gauss-Newton model's curvature along the first
/// gradient (`mu_0 = 1e-3` of it). Nielsen's rule shrinks `mu` by up to 3 per accepted
/// step without a bound: on Figure 1 past its saddle it fell to 1e-119 within 700
/// iterations and then to 0 (an underflow), from which a rejected step's `mu *= nu`
/// could never raise it. Below `f64::EPSILON` times the model's scale the damping is
/// round-off against every curvature the model resolves; the floor changes steps only
/// along the near-null directions of `G` (gains acting on barely excited states), where
/// it caps the step at `g_i / mu`. It does change paths that reach it: Table I start 0
/// from K = 0 (`--rule stationary --tol 1e-9 --max-iter 400`, products on all states:
/// `--all-state-products`) ends at J = 159.978345, |g| 0.32, where it ended at
/// 159.977571, |g| 0.049, without it.
pub const MU_FLOOR: f64 = f64::EPSILON;

impl Default for GaussNewton {
    fn default() -> Self {
        Self::new()
    }
}

impl GaussNewton {
    /// At most [`MAX_CG`] products per step.
    pub fn new() -> Self {
        GaussNewton {
            max_cg: MAX_CG,
            correction: GN_CORRECTION,
            mu: 0.0,
            mu_floor: 0.0,
            nu: 2.0,
            first_gradient: 1.0,
        }
    }

    /// Products per CG solve at most.
    pub fn max_cg(&self) -> usize {
        self.max_cg
    }

    /// Products of the second-order correction.
    pub fn correction(&self) -> usize {
        self.correction
    }

    /// Products per CG solve at most, >= 1.
    pub fn with_max_cg(mut self, products: usize) -> Result<Self> {
        if products == 0 {
            return Err(Error::invalid("gauss-newton", "max_cg", "expected at least 1 product, found 0"));
        }
        self.max_cg = products;
        Ok(self)
    }

    /// Products of the second-order correction (0 turns it off; see the module docs).
    pub fn with_correction(mut self, products: usize) -> Self {
        self.correction = products;
        self
    }
}

impl<O> Solver<O, State> for GaussNewton
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>> + HessianProducts,
{
    fn name(&self) -> &str {
        "Levenberg-Marquardt (Gauss-Newton)"
    }

    fn init(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, cost, grad) = super::start_point(problem, &mut state, "gauss-newton")?;
        let mut gg = vec![0.0; grad.len()];
        products(problem, &x, Curvature::GaussNewton)(&grad, &mut gg)?;
        let curvature = dot(&grad, &gg) / dot(&grad, &grad).max(f64::MIN_POSITIVE);
        self.mu = 1e-3 * curvature.max(f64::MIN_POSITIVE);
        self.mu_floor = MU_FLOOR * curvature.max(f64::MIN_POSITIVE);
        self.nu = 2.0;
        self.first_gradient = norm(&grad);
        Ok((state.param(x).cost(cost).gradient(grad), None))
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, g) = super::current_point(&mut state, "gauss-newton")?;
        let cost = state.cost;
        let gnorm = norm(&g);
        for trial in 0..MAX_TRIALS {
            let step = {
                let mut hvp = products(problem, &x, Curvature::GaussNewton);
                steihaug(
                    &mut hvp,
                    &g,
                    self.mu,
                    f64::INFINITY,
                    forcing(gnorm, self.first_gradient, FORCING_CAP),
                    self.max_cg,
                )?
            };
            let predicted = step.decrease(&g, self.mu);
            let mut tried = try_step(problem, &x, cost, &step.z, predicted)?;
            let mut corrected = None;
            if self.correction > 0 && !(tried.3 > 0.75) {
                (tried, corrected) = correct(
                    problem,
                    cost,
                    tried,
                    predicted,
                    Curvature::GaussNewton,
                    self.mu,
                    f64::INFINITY,
                    self.correction,
                )?;
            }
            let (x1, c1, g1, rho) = tried;
            let settled = round_off_step(cost, size_of(problem, cost), c1, predicted, gnorm, &g1);
            if (rho > 0.0 && c1 < cost) || settled {
                if !settled {
                    self.mu = (self.mu * (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0)).max(self.mu_floor);
                }
                self.nu = 2.0;
                let note = format!(
                    "{}{}cg {}, mu {:.3e}{}",
                    if settled { "round-off step; " } else { "" },
                    corrected.map_or(String::new(), |k| format!("corrected by {k} products; ")),
                    step.iterations,
                    self.mu,
                    if trial > 0 { format!(", {trial} rejected") } else { String::new() }
                );
                let kv = argmin::kv!("note" => note;);
                return Ok((state.param(x1).cost(c1).gradient(g1), Some(kv)));
            }
            self.mu *= self.nu;
            self.nu *= 2.0;
            if !self.mu.is_finite() {
                break;
            }
        }
        let why = format!("damping grew to {:.3e} without an acceptable step", self.mu);
        Ok((state.param(x).gradient(g).terminate_with(TerminationReason::SolverExit(why)), None))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a convex quadratic with a large radius, Steihaug CG is plain CG: it solves
    /// `H z = -g` in at most n products; on an indefinite one it goes to the boundary.
    #[test]
    fn steihaug_solves_convex_models_and_leaves_along_negative_curvature() {
        let n = 6;
        let h = |d: &[f64], hd: &mut [f64], shift: f64| {
            for i in 0..n {
                hd[i] = (1.0 + i as f64 - shift) * d[i] + 0.1 * d[(i + 1) % n] + 0.1 * d[(i + n - 1) % n];
            }
        };
        let g: Vec<f64> = (0..n).map(|i| 1.0 - 0.3 * i as f64).collect();
        let mut hv = |d: &[f64], hd: &mut [f64]| {
            h(d, hd, 0.0);
            Ok(())
        };
        let s = steihaug(&mut hv, &g, 0.0, 1e6, 1e-12, 50).unwrap();
        let mut hz = vec![0.0; n];
        h(&s.z, &mut hz, 0.0);
        assert!(hz.iter().zip(&g).all(|(a, b)| (a + b).abs() < 1e-10), "{hz:?}");
        assert!(s.iterations <= n && !s.boundary && !s.negative_curvature);
        assert!(hz.iter().zip(&s.hz).all(|(a, b)| (a - b).abs() < 1e-10));
        let mut indefinite = |d: &[f64], hd: &mut [f64]| {
            h(d, hd, 3.5);
            Ok(())
        };
        let s = steihaug(&mut indefinite, &g, 0.0, 0.7, 1e-12, 50).unwrap();
        assert!(s.boundary && (norm(&s.z) - 0.7).abs() < 1e-12, "{s:?}");
        assert!(s.decrease(&g, 0.0) > 0.0);
    }

    #[test]
    fn builders_reject_bad_values() {
        assert!(NewtonTr::new().with_first_radius(0.0).is_err());
        assert!(NewtonTr::new().with_max_cg(0).is_err());
        assert!(GaussNewton::new().with_max_cg(0).is_err());
    }
}
