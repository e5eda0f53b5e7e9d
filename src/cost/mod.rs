//! Cost terms and their named, weighted sum.
//!
//! A [`CostTerm`] is small: its value at a state and input, and its gradients with
//! respect to both. A [`CostSum`] holds named, weighted running terms (integrated by
//! the trapezoid rule over the horizon) and terminal terms (evaluated at the final
//! state), and every solver works with the same sum. Users add their own term by
//! implementing the trait; [`EdgeLengthPenalty`] is written only through the public
//! API to show the path.

mod edge_length;
mod quadratic;
mod rigidity;

pub use edge_length::EdgeLengthPenalty;
pub use quadratic::{CrossTerm, InputEffort, StateError};
pub use rigidity::RigidityPenalty;

use std::sync::Arc;

/// One term of the cost: `l(x, u)` with its gradient.
///
/// `x` is the full (not shifted) state and `u` the input of one time step. Terminal
/// terms are called with an empty `u` and `gu`.
pub trait CostTerm: Send + Sync {
    /// The value `l(x, u)`.
    fn value(&self, x: &[f64], u: &[f64]) -> f64;

    /// Returns `l(x, u)` and adds `scale * dl/dx` to `gx` and `scale * dl/du` to `gu`.
    fn value_and_gradient(&self, x: &[f64], u: &[f64], scale: f64, gx: &mut [f64], gu: &mut [f64]) -> f64;

    /// A running term over a horizon: returns `sum_k w_k l(x_k, u_k)` and, with
    /// `grad = Some((gx, gu))`, adds `scale * w_k * dl/dx_k` to column k of `gx` (and
    /// likewise `gu`). The rollout calls it on consecutive pieces of the grid (a few
    /// dozen points each, while they are in cache) and adds up the pieces; a term that
    /// depends on time finds the grid index of column k at [`Horizon::first`] + k. The default loops over the grid with the two methods above; as a
    /// default method it is compiled for each term, so the per-step calls are static
    /// and inlined. Override it only to batch across steps.
    fn accumulate(&self, horizon: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        per_step(self, horizon, scale, grad)
    }

    /// Which gradient buffers [`CostTerm::assign`] writes in full (every entry at every
    /// grid point). The default covers neither, which keeps `assign` = `accumulate`.
    fn covers(&self) -> Covers {
        Covers::default()
    }

    /// [`CostTerm::accumulate`] that writes, instead of adds, the gradient buffers that
    /// [`CostTerm::covers`] names (so the caller need not zero them first) and adds to
    /// the others as usual.
    fn assign(&self, horizon: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        self.accumulate(horizon, scale, grad)
    }

    /// True when the term supplies its second derivatives through
    /// [`CostTerm::hessian_product`]. Hessian-vector products of a cost (the Newton
    /// methods, Gauss-Newton, certificates) are refused, naming the term, when one of
    /// its terms does not; first-order methods never ask.
    fn second_order(&self) -> bool {
        false
    }

    /// Adds `scale * H (dx, du)` to `hx` and `hu`, where `H` is the second derivative of
    /// `l` with respect to `(x, u)` at `(x, u)`: the exact one, or with
    /// [`Curvature::GaussNewton`] the Gauss-Newton part `2 r_z' r_z` of the term's
    /// residual form `l = |r(x, u)|^2` (crocoddyl's residual + quadratic activation),
    /// which is positive semidefinite. Terminal terms see empty `u`, `du` and `hu`.
    /// Called only when [`CostTerm::second_order`] is true; the default adds nothing.
    #[allow(clippy::too_many_arguments)]
    fn hessian_product(
        &self,
        x: &[f64],
        u: &[f64],
        dx: &[f64],
        du: &[f64],
        curvature: Curvature,
        scale: f64,
        hx: &mut [f64],
        hu: &mut [f64],
    ) {
        let _ = (x, u, dx, du, curvature, scale, hx, hu);
    }

    /// Adds `scale * H` to `h`, the whole second derivative (or its Gauss-Newton part,
    /// as in [`CostTerm::hessian_product`]) of `l` with respect to `z = (x, u)`:
    /// column-major `nz x nz`, `nz = x.len() + u.len()` (a terminal term: `nx x nx`).
    /// The stage data of DDP. The default applies [`CostTerm::hessian_product`] to
    /// the `nz` unit directions; a term with a closed form overrides it (the quadratic
    /// terms add their weight blocks). Called only when [`CostTerm::second_order`] is true.
    fn add_hessian(&self, x: &[f64], u: &[f64], curvature: Curvature, scale: f64, h: &mut [f64]) {
        unit_directions(self, x, u, curvature, scale, h)
    }

    /// A running term over a horizon: adds `scale * w_k * H_k (dx_k, du_k)` to column k of
    /// `hx` and `hu` (`H_k` as in [`CostTerm::hessian_product`] at grid point k, the
    /// directions the columns of `tangent`). The default is the per-step loop. As with
    /// [`CostTerm::accumulate`], the horizon may be a piece of the grid (a product runs
    /// long horizons in two halves, on two threads): column k is grid point
    /// [`Horizon::first`] + k.
    fn accumulate_hessian(
        &self,
        horizon: &Horizon<'_>,
        tangent: &Tangent<'_>,
        curvature: Curvature,
        scale: f64,
        hx: &mut [f64],
        hu: &mut [f64],
    ) {
        per_step_hessian(self, horizon, tangent, curvature, scale, hx, hu)
    }
}

/// Which second derivative a Hessian-vector product applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Curvature {
    /// The exact second derivative.
    Exact,
    /// The Gauss-Newton part of a residual form `l = |r|^2`: `2 r_z' r_z`, which drops
    /// `2 r . r_zz` (zero for the quadratic terms, whose Hessian is already `2 r_z' r_z`).
    GaussNewton,
}

impl std::str::FromStr for Curvature {
    type Err = String;

    /// `exact` or `gauss-newton` (the command line's and Python's `hessian` options).
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "gauss-newton" => Ok(Curvature::GaussNewton),
            "exact" => Ok(Curvature::Exact),
            other => Err(format!("expected `gauss-newton` or `exact`, found `{other}`")),
        }
    }
}

/// Directions `(dx_k, du_k)` over a horizon, laid out like [`Horizon`]'s states and
/// inputs.
#[derive(Clone, Copy, Debug)]
pub struct Tangent<'a> {
    /// `nx x m`.
    pub states: &'a [f64],
    /// `nu x m`.
    pub inputs: &'a [f64],
}

/// [`CostTerm::accumulate_hessian`]'s default: the per-step loop with
/// [`CostTerm::hessian_product`].
pub fn per_step_hessian<T: CostTerm + ?Sized>(
    term: &T,
    horizon: &Horizon<'_>,
    tangent: &Tangent<'_>,
    curvature: Curvature,
    scale: f64,
    hx: &mut [f64],
    hu: &mut [f64],
) {
    let (nx, nu) = (horizon.nx, horizon.nu);
    let points = horizon
        .states
        .chunks_exact(nx)
        .zip(horizon.inputs.chunks_exact(nu))
        .zip(tangent.states.chunks_exact(nx).zip(tangent.inputs.chunks_exact(nu)))
        .zip(horizon.weights)
        .zip(hx.chunks_exact_mut(nx).zip(hu.chunks_exact_mut(nu)));
    for ((((x, u), (dx, du)), w), (hxk, huk)) in points {
        term.hessian_product(x, u, dx, du, curvature, scale * w, hxk, huk);
    }
}

/// [`CostTerm::add_hessian`]'s default: one Hessian-vector product per unit direction
/// of `z = (x, u)`, each giving one column of `H`.
pub fn unit_directions<T: CostTerm + ?Sized>(term: &T, x: &[f64], u: &[f64], curvature: Curvature, scale: f64, h: &mut [f64]) {
    let (nx, nu) = (x.len(), u.len());
    let nz = nx + nu;
    assert_eq!(h.len(), nz * nz, "add_hessian: expected an nz x nz buffer");
    let (mut dx, mut du) = (vec![0.0; nx], vec![0.0; nu]);
    for (j, col) in h.chunks_exact_mut(nz).enumerate() {
        if j < nx {
            dx[j] = 1.0;
        } else {
            du[j - nx] = 1.0;
        }
        let (hx, hu) = col.split_at_mut(nx);
        term.hessian_product(x, u, &dx, &du, curvature, scale, hx, hu);
        if j < nx {
            dx[j] = 0.0;
        } else {
            du[j - nx] = 0.0;
        }
    }
}

/// Adds `scale * w` to the `n x n` block of the column-major `h` (`ld` rows) whose first
/// entry is at (`at`, `at`): the Hessian block of a quadratic term.
pub(crate) fn add_weight_block(w: &crate::linalg::SymWeight, scale: f64, h: &mut [f64], ld: usize, at: usize) {
    use crate::linalg::SymWeight;
    // Called once per grid point (DDP's stage Hessians): no allocation here.
    let n = w.dim();
    let mut add = |i: usize, j: usize, v: f64| h[(at + i) + (at + j) * ld] += scale * v;
    match w {
        SymWeight::Diagonal(d) => d.iter().enumerate().for_each(|(i, di)| add(i, i, *di)),
        SymWeight::Dense(m) => (0..n).for_each(|j| (0..n).for_each(|i| add(i, j, m.data[i + j * n]))),
        // (F'F)_ij = F_:i . F_:j
        SymWeight::Factored(f) => {
            let col = |c: usize| &f.data[c * f.rows..(c + 1) * f.rows];
            for j in 0..n {
                for i in 0..n {
                    add(i, j, col(i).iter().zip(col(j)).map(|(a, b)| a * b).sum());
                }
            }
        }
    }
}

/// The gradient buffers a term's [`CostTerm::assign`] writes in full.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Covers {
    pub states: bool,
    pub inputs: bool,
}

/// [`CostTerm::accumulate`]'s default: the per-step loop over the grid with `value` and
/// `value_and_gradient` (an override that batches only some cases calls it for the rest).
#[inline]
pub fn per_step<T: CostTerm + ?Sized>(term: &T, horizon: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
    let (nx, nu) = (horizon.nx, horizon.nu);
    let points = horizon
        .states
        .chunks_exact(nx)
        .zip(horizon.inputs.chunks_exact(nu))
        .zip(horizon.weights);
    match grad {
        None => points.map(|((x, u), w)| w * term.value(x, u)).sum(),
        Some((gx, gu)) => points
            .zip(gx.chunks_exact_mut(nx).zip(gu.chunks_exact_mut(nu)))
            .map(|(((x, u), w), (gxk, guk))| w * term.value_and_gradient(x, u, scale * w, gxk, guk))
            .sum(),
    }
}

/// States and inputs over a horizon, column-major (one column per grid point), with the
/// quadrature weight of each point. It may be a piece of the whole grid: column k is
/// grid point `first + k`, at time `(first + k) h`, which is what a time-varying term
/// (a reference trajectory, say) needs.
#[derive(Clone, Copy, Debug)]
pub struct Horizon<'a> {
    pub nx: usize,
    pub nu: usize,
    /// The grid index of the first column (0 for a whole horizon).
    pub first: usize,
    /// `nx x m`.
    pub states: &'a [f64],
    /// `nu x m`.
    pub inputs: &'a [f64],
    /// `m` weights (trapezoid rule times the step).
    pub weights: &'a [f64],
}

/// Where a term is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// At every grid point, weighted by the trapezoid rule and the step.
    Running,
    /// At the final state only.
    Terminal,
}

/// A named, weighted term.
#[derive(Clone)]
pub struct Entry {
    pub name: String,
    pub weight: f64,
    pub stage: Stage,
    pub term: Arc<dyn CostTerm>,
}

impl std::fmt::Debug for Entry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Entry")
            .field("name", &self.name)
            .field("weight", &self.weight)
            .field("stage", &self.stage)
            .finish()
    }
}

/// The cost `J = sum_terminal w l(x_N) + h sum_k c_k sum_running w l(x_k, u_k)` with
/// trapezoid weights `c_0 = c_N = 1/2`, else 1 (spec §4).
#[derive(Clone, Debug, Default)]
pub struct CostSum {
    entries: Vec<Entry>,
}

impl CostSum {
    /// An empty sum.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a running term. A name already in the sum is refused.
    pub fn add_running(&mut self, name: impl Into<String>, weight: f64, term: impl CostTerm + 'static) -> Result<&mut Self, String> {
        self.push(name.into(), weight, Stage::Running, Arc::new(term))
    }

    /// Adds a terminal term. A name already in the sum is refused.
    pub fn add_terminal(&mut self, name: impl Into<String>, weight: f64, term: impl CostTerm + 'static) -> Result<&mut Self, String> {
        self.push(name.into(), weight, Stage::Terminal, Arc::new(term))
    }

    fn push(&mut self, name: String, weight: f64, stage: Stage, term: Arc<dyn CostTerm>) -> Result<&mut Self, String> {
        if self.entries.iter().any(|e| e.name == name) {
            return Err(format!("a cost term named `{name}` is already in the sum"));
        }
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(format!("cost term `{name}`: expected a finite weight >= 0, found {weight}"));
        }
        self.entries.push(Entry { name, weight, stage, term });
        Ok(self)
    }

    /// All entries, in the order they were added (this is the order of the parts).
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// The entry names, in part order.
    pub fn names(&self) -> Vec<String> {
        self.entries.iter().map(|e| e.name.clone()).collect()
    }
}

#[cfg(test)]
mod tests {
    //! One loop over every cost term: value gradients against central finite differences.
    use super::*;
    use crate::linalg::SymWeight;
    use crate::model::StateLayout;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    fn every_term(layout: StateLayout, seed: &mut u64) -> Vec<(&'static str, Arc<dyn CostTerm>, bool)> {
        let (nx, nu) = (layout.nx(), layout.nu());
        let xref: Vec<f64> = (0..nx).map(|_| lcg(seed)).collect();
        let dense = |n: usize, seed: &mut u64| {
            let a = crate::linalg::ColMat::from_fn(n, n, |_, _| lcg(seed));
            let mut w = crate::linalg::ColMat::zeros(n, n);
            crate::linalg::gemm(w.view_mut(), false, a.view(), a.view().transpose(), 1.0);
            SymWeight::from_matrix(w, false).unwrap()
        };
        let edges = vec![(0, 1), (0, layout.robots - 1)];
        let goal: Vec<Vec<f64>> = (0..layout.robots).map(|_| (0..layout.dim).map(|_| lcg(seed)).collect()).collect();
        let formation = crate::model::Formation {
            edges: edges.clone(),
            goal,
        };
        vec![
            (
                "state (diagonal)",
                Arc::new(StateError::new(
                    SymWeight::Diagonal((0..nx).map(|i| 0.5 + i as f64 * 0.1).collect()),
                    xref.clone(),
                )) as Arc<dyn CostTerm>,
                false,
            ),
            ("state (dense)", Arc::new(StateError::new(dense(nx, seed), xref)), false),
            (
                "input (diagonal)",
                Arc::new(InputEffort::new(SymWeight::scaled_identity(nu, 2.0))),
                true,
            ),
            ("input (dense)", Arc::new(InputEffort::new(dense(nu, seed))), true),
            (
                "state (factored)",
                Arc::new(StateError::new(
                    SymWeight::from_factor(crate::linalg::ColMat::from_fn(2, nx, |_, _| lcg(seed)), false).unwrap(),
                    (0..nx).map(|_| lcg(seed)).collect(),
                )),
                false,
            ),
            (
                "input (around u_e)",
                Arc::new(InputEffort::around(dense(nu, seed), (0..nu).map(|_| lcg(seed)).collect())),
                true,
            ),
            (
                "cross",
                Arc::new(CrossTerm::new(
                    crate::linalg::ColMat::from_fn(nx, nu, |_, _| lcg(seed)),
                    (0..nx).map(|_| lcg(seed)).collect(),
                    (0..nu).map(|_| lcg(seed)).collect(),
                )),
                true,
            ),
            (
                "rigidity",
                Arc::new(RigidityPenalty::new(layout, edges.clone(), vec![5.0, 0.7])),
                false,
            ),
            (
                "edge length",
                Arc::new(EdgeLengthPenalty::from_goal(layout, &formation, vec![3.0, 0.2])),
                false,
            ),
        ]
    }

    #[test]
    fn every_cost_term_gradient_matches_central_differences() {
        let mut seed = 7u64;
        for (robots, dim) in [(2, 1), (3, 2), (3, 3), (4, 3)] {
            let layout = StateLayout { robots, dim };
            let (nx, nu) = (layout.nx(), layout.nu());
            for (name, term, uses_u) in every_term(layout, &mut seed) {
                let x: Vec<f64> = (0..nx).map(|_| lcg(&mut seed)).collect();
                let u: Vec<f64> = (0..nu).map(|_| lcg(&mut seed)).collect();
                let (mut gx, mut gu) = (vec![0.0; nx], vec![0.0; nu]);
                let v = term.value_and_gradient(&x, &u, 0.5, &mut gx, &mut gu);
                assert!((v - term.value(&x, &u)).abs() <= 1e-14 * v.abs().max(1.0), "{name}: value mismatch");
                let eps = 1e-6;
                let check = |g: &[f64], len: usize, which: &str, perturb: &dyn Fn(usize, f64) -> f64| {
                    let scale = g.iter().fold(1e-300_f64, |m, v| m.max(v.abs()));
                    for i in 0..len {
                        let fd = 0.5 * (perturb(i, eps) - perturb(i, -eps)) / (2.0 * eps);
                        assert!(
                            (fd - g[i]).abs() <= 1e-7 * scale.max(1.0),
                            "{name} d/d{which}[{i}] ({robots} robots, n = {dim}): adjoint {} vs fd {fd}",
                            g[i]
                        );
                    }
                };
                check(&gx, nx, "x", &|i, d| {
                    let mut xp = x.clone();
                    xp[i] += d;
                    term.value(&xp, &u)
                });
                check(&gu, nu, "u", &|i, d| {
                    let mut up = u.clone();
                    up[i] += d;
                    term.value(&x, &up)
                });
                assert_eq!(gu.iter().any(|v| *v != 0.0), uses_u, "{name}: input dependence");
            }
        }
    }

    /// Over a whole horizon every term's `accumulate` equals the per-step default, and
    /// `assign` equals `accumulate` into buffers zeroed where `covers` says (and added
    /// to elsewhere): garbage in a covered buffer must not survive.
    #[test]
    fn every_cost_term_horizon_paths_agree() {
        let mut seed = 11u64;
        for (robots, dim) in [(2, 1), (3, 3)] {
            let layout = StateLayout { robots, dim };
            let (nx, nu, m) = (layout.nx(), layout.nu(), 7);
            for (name, term, _) in every_term(layout, &mut seed) {
                let states: Vec<f64> = (0..nx * m).map(|_| lcg(&mut seed)).collect();
                let inputs: Vec<f64> = (0..nu * m).map(|_| lcg(&mut seed)).collect();
                let weights: Vec<f64> = (0..m).map(|k| 0.1 + 0.01 * k as f64).collect();
                let h = Horizon {
                    nx,
                    nu,
                    first: 0,
                    states: &states,
                    inputs: &inputs,
                    weights: &weights,
                };
                let start_x: Vec<f64> = (0..nx * m).map(|_| lcg(&mut seed)).collect();
                let start_u: Vec<f64> = (0..nu * m).map(|_| lcg(&mut seed)).collect();
                let run = |f: &dyn Fn(&mut [f64], &mut [f64]) -> f64, zero_x: bool, zero_u: bool| {
                    let mut gx = if zero_x { vec![0.0; nx * m] } else { start_x.clone() };
                    let mut gu = if zero_u { vec![0.0; nu * m] } else { start_u.clone() };
                    let v = f(&mut gx, &mut gu);
                    (v, gx, gu)
                };
                let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| (p - q).abs() <= 1e-13 * p.abs().max(1.0));
                let per = run(&|gx, gu| per_step(&*term, &h, 0.7, Some((gx, gu))), false, false);
                let acc = run(&|gx, gu| term.accumulate(&h, 0.7, Some((gx, gu))), false, false);
                assert!(
                    (per.0 - acc.0).abs() <= 1e-13 * per.0.abs().max(1.0) && close(&per.1, &acc.1) && close(&per.2, &acc.2),
                    "{name}"
                );
                let c = term.covers();
                let want = run(&|gx, gu| term.accumulate(&h, 0.7, Some((gx, gu))), c.states, c.inputs);
                let got = run(&|gx, gu| term.assign(&h, 0.7, Some((gx, gu))), false, false);
                assert!((want.0 - got.0).abs() <= 1e-13 * want.0.abs().max(1.0), "{name}: assign value");
                assert!(close(&want.1, &got.1) && close(&want.2, &got.2), "{name}: assign gradients");
            }
        }
    }

    /// Every term's Hessian product against central differences of its gradient, its
    /// horizon pass against the per-step loop, and its Gauss-Newton product against the
    /// exact one (equal for the quadratic terms, positive semidefinite for all).
    #[test]
    fn every_cost_term_hessian_product_matches_central_differences() {
        let mut seed = 23u64;
        for (robots, dim) in [(2, 1), (3, 2), (3, 3), (4, 3)] {
            let layout = StateLayout { robots, dim };
            let (nx, nu) = (layout.nx(), layout.nu());
            for (name, term, _) in every_term(layout, &mut seed) {
                assert!(term.second_order(), "{name}: no second-order information");
                let mut r = |n: usize| -> Vec<f64> { (0..n).map(|_| lcg(&mut seed)).collect() };
                let (x, u, dx, du) = (r(nx), r(nu), r(nx), r(nu));
                let grad_at = |t: f64| {
                    let xp: Vec<f64> = x.iter().zip(&dx).map(|(a, b)| a + t * b).collect();
                    let up: Vec<f64> = u.iter().zip(&du).map(|(a, b)| a + t * b).collect();
                    let (mut gx, mut gu) = (vec![0.0; nx], vec![0.0; nu]);
                    term.value_and_gradient(&xp, &up, 1.0, &mut gx, &mut gu);
                    (gx, gu)
                };
                let eps = 1e-5;
                let ((gxp, gup), (gxm, gum)) = (grad_at(eps), grad_at(-eps));
                let product = |c: Curvature, dx: &[f64], du: &[f64]| {
                    let (mut hx, mut hu) = (vec![0.0; nx], vec![0.0; nu]);
                    term.hessian_product(&x, &u, dx, du, c, 1.0, &mut hx, &mut hu);
                    (hx, hu)
                };
                let (hx, hu) = product(Curvature::Exact, &dx, &du);
                let fd: Vec<f64> = gxp
                    .iter()
                    .zip(&gxm)
                    .chain(gup.iter().zip(&gum))
                    .map(|(a, b)| (a - b) / (2.0 * eps))
                    .collect();
                let h: Vec<f64> = hx.iter().chain(&hu).copied().collect();
                let size = fd.iter().fold(1.0_f64, |m, v| m.max(v.abs()));
                for (i, (a, b)) in h.iter().zip(&fd).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-7 * size,
                        "{name} ({robots} robots, n = {dim}) H v [{i}]: {a} vs fd {b}"
                    );
                }
                let (gx, gu) = product(Curvature::GaussNewton, &dx, &du);
                let quad: f64 = gx.iter().zip(&dx).chain(gu.iter().zip(&du)).map(|(a, b)| a * b).sum();
                if name != "cross" {
                    assert!(quad >= -1e-12 * size, "{name}: Gauss-Newton curvature {quad} < 0");
                }
                if !matches!(name, "rigidity" | "edge length") {
                    assert_eq!((gx, gu), (hx.clone(), hu.clone()), "{name}: Gauss-Newton differs from exact");
                }
                // The dense stage Hessian: H v for the random direction, both
                // curvatures, equal to the products (so to central differences), and
                // as a terminal term (no input block).
                for c in [Curvature::Exact, Curvature::GaussNewton] {
                    let nz = nx + nu;
                    let mut dense = vec![0.0; nz * nz];
                    term.add_hessian(&x, &u, c, 0.9, &mut dense);
                    let (px, pu) = product(c, &dx, &du);
                    let z: Vec<f64> = dx.iter().chain(&du).copied().collect();
                    for (i, want) in px.iter().chain(&pu).enumerate() {
                        let got: f64 = (0..nz).map(|j| dense[i + j * nz] * z[j]).sum();
                        assert!(
                            (got - 0.9 * want).abs() <= 1e-12 * size,
                            "{name} {c:?}: add_hessian row {i}: {got} vs {}",
                            0.9 * want
                        );
                    }
                    let mut terminal = vec![0.0; nx * nx];
                    term.add_hessian(&x, &[], c, 1.0, &mut terminal);
                    let (mut tx, mut tu) = (vec![0.0; nx], vec![0.0; 0]);
                    term.hessian_product(&x, &[], &dx, &[], c, 1.0, &mut tx, &mut tu);
                    for (i, want) in tx.iter().enumerate() {
                        let got: f64 = (0..nx).map(|j| terminal[i + j * nx] * dx[j]).sum();
                        assert!((got - want).abs() <= 1e-12 * size, "{name} {c:?}: terminal add_hessian row {i}");
                    }
                }
                // The horizon pass equals the per-step loop.
                let m = 5;
                let (states, inputs, ts, tu) = (r(nx * m), r(nu * m), r(nx * m), r(nu * m));
                let weights: Vec<f64> = (0..m).map(|k| 0.1 + 0.01 * k as f64).collect();
                let hz = Horizon {
                    nx,
                    nu,
                    first: 0,
                    states: &states,
                    inputs: &inputs,
                    weights: &weights,
                };
                let t = Tangent { states: &ts, inputs: &tu };
                for c in [Curvature::Exact, Curvature::GaussNewton] {
                    let (mut ax, mut au) = (vec![0.5; nx * m], vec![0.5; nu * m]);
                    let (mut bx, mut bu) = (ax.clone(), au.clone());
                    term.accumulate_hessian(&hz, &t, c, 0.7, &mut ax, &mut au);
                    per_step_hessian(&*term, &hz, &t, c, 0.7, &mut bx, &mut bu);
                    let close = |p: &[f64], q: &[f64]| p.iter().zip(q).all(|(a, b)| (a - b).abs() <= 1e-13 * a.abs().max(1.0));
                    assert!(close(&ax, &bx) && close(&au, &bu), "{name}: horizon Hessian pass");
                }
            }
        }
    }

    #[test]
    fn duplicate_names_and_bad_weights_are_refused() {
        let mut sum = CostSum::new();
        sum.add_running("input", 1.0, InputEffort::new(SymWeight::scaled_identity(2, 1.0)))
            .unwrap();
        assert!(sum
            .add_running("input", 1.0, InputEffort::new(SymWeight::scaled_identity(2, 1.0)))
            .is_err());
        assert!(sum
            .add_terminal("t", -1.0, InputEffort::new(SymWeight::scaled_identity(2, 1.0)))
            .is_err());
        assert_eq!(sum.names(), vec!["input".to_string()]);
    }
}
