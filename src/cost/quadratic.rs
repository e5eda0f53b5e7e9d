//! Quadratic terms: state error `(x - x_ref)^T Q (x - x_ref)` (running with Q, terminal
//! with S), input effort `(u - u_ref)^T R (u - u_ref)` and the cross term
//! `2 (x - x_ref)^T N (u - u_ref)` (spec §8; the references are the equilibrium).

use super::{CostTerm, Covers, Curvature, Horizon, Tangent};
use crate::linalg::{weighted_squares_into, ColMat, SymWeight};

/// `(x - x_ref)^T W (x - x_ref)`; the reference is the goal `x_e` in the paper problem.
#[derive(Clone, Debug)]
pub struct StateError {
    weight: SymWeight,
    reference: Vec<f64>,
    /// Zeros: the Hessian product `2 W dx` is the gradient at `dx` around 0.
    origin: Vec<f64>,
}

impl StateError {
    /// A state-error term; `weight` and `reference` must have the state dimension.
    pub fn new(weight: SymWeight, reference: Vec<f64>) -> Self {
        assert_eq!(weight.dim(), reference.len(), "StateError: weight and reference dimensions differ");
        let origin = vec![0.0; reference.len()];
        StateError { weight, reference, origin }
    }

    /// The weight matrix.
    pub fn weight(&self) -> &SymWeight {
        &self.weight
    }

    /// The reference state.
    pub fn reference(&self) -> &[f64] {
        &self.reference
    }
}

impl CostTerm for StateError {
    fn value(&self, x: &[f64], _u: &[f64]) -> f64 {
        self.weight.quad_shifted(x, &self.reference)
    }

    fn value_and_gradient(&self, x: &[f64], _u: &[f64], scale: f64, gx: &mut [f64], _gu: &mut [f64]) -> f64 {
        self.weight.quad_shifted_and_gradient(x, &self.reference, scale, gx)
    }

    fn accumulate(&self, h: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        horizon_pass(&self.weight, &self.reference, Side::States, h, scale, grad, false)
    }

    fn covers(&self) -> Covers {
        Covers {
            states: matches!(self.weight, SymWeight::Diagonal(_)),
            inputs: false,
        }
    }

    fn assign(&self, h: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        horizon_pass(&self.weight, &self.reference, Side::States, h, scale, grad, true)
    }

    fn second_order(&self) -> bool {
        true
    }

    /// `2 W dx` (the same in both curvatures: `W = F'F`, residual `F (x - x_ref)`).
    fn hessian_product(&self, _x: &[f64], _u: &[f64], dx: &[f64], _du: &[f64], _c: Curvature, scale: f64, hx: &mut [f64], _hu: &mut [f64]) {
        self.weight.quad_shifted_and_gradient(dx, &self.origin, scale, hx);
    }

    /// `2 Q` in the state block.
    fn add_hessian(&self, x: &[f64], u: &[f64], _c: Curvature, scale: f64, h: &mut [f64]) {
        super::add_weight_block(&self.weight, 2.0 * scale, h, x.len() + u.len(), 0);
    }

    /// The gradient pass at the directions around zero (the SIMD or GEMM kernel).
    fn accumulate_hessian(&self, h: &Horizon<'_>, t: &Tangent<'_>, _c: Curvature, scale: f64, hx: &mut [f64], hu: &mut [f64]) {
        let at = Horizon {
            states: t.states,
            inputs: t.inputs,
            ..*h
        };
        horizon_pass(&self.weight, &self.origin, Side::States, &at, scale, Some((hx, hu)), false);
    }
}

/// `(u - u_ref)^T R (u - u_ref)`; the reference is zero in the paper problem and the
/// equilibrium input `u_e` of a general plant.
#[derive(Clone, Debug)]
pub struct InputEffort {
    weight: SymWeight,
    /// The reference input (zero by default).
    reference: Vec<f64>,
    /// Zeros (the Hessian product `2 R du` is the gradient at `du` around 0).
    origin: Vec<f64>,
}

impl InputEffort {
    /// An input-effort term with weight R around zero.
    pub fn new(weight: SymWeight) -> Self {
        let origin = vec![0.0; weight.dim()];
        InputEffort {
            weight,
            reference: origin.clone(),
            origin,
        }
    }

    /// An input-effort term with weight R around the input `reference`.
    pub fn around(weight: SymWeight, reference: Vec<f64>) -> Self {
        assert_eq!(weight.dim(), reference.len(), "InputEffort: weight and reference dimensions differ");
        let origin = vec![0.0; reference.len()];
        InputEffort { weight, reference, origin }
    }

    /// The weight matrix.
    pub fn weight(&self) -> &SymWeight {
        &self.weight
    }
}

impl CostTerm for InputEffort {
    fn value(&self, _x: &[f64], u: &[f64]) -> f64 {
        self.weight.quad_shifted(u, &self.reference)
    }

    fn value_and_gradient(&self, _x: &[f64], u: &[f64], scale: f64, _gx: &mut [f64], gu: &mut [f64]) -> f64 {
        self.weight.quad_shifted_and_gradient(u, &self.reference, scale, gu)
    }

    fn accumulate(&self, h: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        horizon_pass(&self.weight, &self.reference, Side::Inputs, h, scale, grad, false)
    }

    fn covers(&self) -> Covers {
        Covers {
            states: false,
            inputs: matches!(self.weight, SymWeight::Diagonal(_)),
        }
    }

    fn assign(&self, h: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        horizon_pass(&self.weight, &self.reference, Side::Inputs, h, scale, grad, true)
    }

    fn second_order(&self) -> bool {
        true
    }

    /// `2 R du` (both curvatures).
    fn hessian_product(&self, _x: &[f64], _u: &[f64], _dx: &[f64], du: &[f64], _c: Curvature, scale: f64, _hx: &mut [f64], hu: &mut [f64]) {
        self.weight.quad_shifted_and_gradient(du, &self.origin, scale, hu);
    }

    /// `2 R` in the input block (none for a terminal call, which has no inputs).
    fn add_hessian(&self, x: &[f64], u: &[f64], _c: Curvature, scale: f64, h: &mut [f64]) {
        if u.is_empty() {
            return;
        }
        super::add_weight_block(&self.weight, 2.0 * scale, h, x.len() + u.len(), x.len());
    }

    fn accumulate_hessian(&self, h: &Horizon<'_>, t: &Tangent<'_>, _c: Curvature, scale: f64, hx: &mut [f64], hu: &mut [f64]) {
        let at = Horizon {
            states: t.states,
            inputs: t.inputs,
            ..*h
        };
        horizon_pass(&self.weight, &self.origin, Side::Inputs, &at, scale, Some((hx, hu)), false);
    }
}

/// Which of (x, u) a quadratic term weighs.
#[derive(Clone, Copy)]
enum Side {
    States,
    Inputs,
}

/// The horizon pass of a quadratic term on one side: the SIMD kernel for a diagonal
/// weight (writing the gradient with `overwrite`, else adding), matrix products over the
/// piece for a dense or factored one ([`dense_pass`], which always adds; such a term
/// does not claim to cover its buffer).
#[allow(clippy::too_many_arguments)]
fn horizon_pass(
    weight: &SymWeight,
    reference: &[f64],
    side: Side,
    h: &Horizon<'_>,
    scale: f64,
    grad: Option<(&mut [f64], &mut [f64])>,
    overwrite: bool,
) -> f64 {
    match weight {
        SymWeight::Diagonal(d) => {
            let (values, g) = match side {
                Side::States => (h.states, grad.map(|(gx, _)| gx)),
                Side::Inputs => (h.inputs, grad.map(|(_, gu)| gu)),
            };
            weighted_squares_into(d, reference, values, h.weights, scale, g, overwrite)
        }
        SymWeight::Dense(_) | SymWeight::Factored(_) => {
            let (values, g) = match side {
                Side::States => (h.states, grad.map(|(gx, _)| gx)),
                Side::Inputs => (h.inputs, grad.map(|(_, gu)| gu)),
            };
            dense_pass(weight, reference, values, h.weights, scale, g)
        }
    }
}

thread_local! {
    /// The deviations and products of one piece for [`dense_pass`] (grown once per
    /// thread, then reused: no allocation per piece).
    static SCRATCH: std::cell::RefCell<Vec<f64>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// `sum_k w_k e_k' W e_k` over a piece (`e_k = v_k - r`, columns of `values`), and with
/// `grad` `+= 2 scale w_k W e_k`, by matrix products over the whole piece: `Y = W E`
/// for a dense W (value `sum_k w_k e_k' y_k`), `Y = F E` for `W = F'F` (value
/// `sum_k w_k |y_k|^2`, gradient `F' Y diag(2 scale w)`).
fn dense_pass(weight: &SymWeight, reference: &[f64], values: &[f64], weights: &[f64], scale: f64, grad: Option<&mut [f64]>) -> f64 {
    use crate::linalg::{columns, columns_mut, gemm};
    let n = reference.len();
    let m = weights.len();
    let rows = match weight {
        SymWeight::Factored(f) => f.rows,
        _ => n,
    };
    SCRATCH.with(|cell| {
        let mut buf = cell.borrow_mut();
        if buf.len() < (n + rows) * m {
            buf.resize((n + rows) * m, 0.0);
        }
        let (e, rest) = buf.split_at_mut(n * m);
        let y = &mut rest[..rows * m];
        for (ek, vk) in e.chunks_exact_mut(n).zip(values.chunks_exact(n)) {
            for ((d, v), r) in ek.iter_mut().zip(vk).zip(reference) {
                *d = v - r;
            }
        }
        let w = match weight {
            SymWeight::Dense(w) | SymWeight::Factored(w) => w,
            SymWeight::Diagonal(_) => unreachable!("diagonal weights take the SIMD kernel"),
        };
        gemm(columns_mut(y, rows, 0, m), false, w.view(), columns(e, n, 0, m), 1.0);
        let mut value = 0.0;
        match weight {
            SymWeight::Factored(f) => {
                for (yk, wk) in y.chunks_exact_mut(rows).zip(weights) {
                    value += wk * yk.iter().map(|v| v * v).sum::<f64>();
                    yk.iter_mut().for_each(|v| *v *= 2.0 * scale * wk);
                }
                if let Some(g) = grad {
                    gemm(columns_mut(g, n, 0, m), true, f.view().transpose(), columns(y, rows, 0, m), 1.0);
                }
            }
            _ => {
                for ((yk, ek), wk) in y.chunks_exact(n).zip(e.chunks_exact(n)).zip(weights) {
                    value += wk * yk.iter().zip(ek).map(|(a, b)| a * b).sum::<f64>();
                }
                if let Some(g) = grad {
                    for ((gk, yk), wk) in g.chunks_exact_mut(n).zip(y.chunks_exact(n)).zip(weights) {
                        let c = 2.0 * scale * wk;
                        gk.iter_mut().zip(yk).for_each(|(a, b)| *a += c * b);
                    }
                }
            }
        }
        value
    })
}

/// `2 (x - x_ref)^T N (u - u_ref)` with `N` (`nx x nu`): the cross weight of an LQ cost.
/// Alone it is indefinite; with the state and input terms `[Q N; N' R] >= 0` keeps the
/// sum convex (checked where a problem is validated).
#[derive(Clone, Debug)]
pub struct CrossTerm {
    n: ColMat,
    x_ref: Vec<f64>,
    u_ref: Vec<f64>,
}

impl CrossTerm {
    /// The cross term with weight `n` (`nx x nu`) around `(x_ref, u_ref)`.
    pub fn new(n: ColMat, x_ref: Vec<f64>, u_ref: Vec<f64>) -> Self {
        assert_eq!((n.rows, n.cols), (x_ref.len(), u_ref.len()), "CrossTerm: shapes differ");
        CrossTerm { n, x_ref, u_ref }
    }

    /// The weight N.
    pub fn weight(&self) -> &ColMat {
        &self.n
    }
}

impl CostTerm for CrossTerm {
    fn value(&self, x: &[f64], u: &[f64]) -> f64 {
        // 2 x~' N u~ = 2 sum_j u~_j (N' x~)_j, column by column of N.
        let mut v = 0.0;
        for (col, (uj, rj)) in self.n.data.chunks_exact(self.n.rows).zip(u.iter().zip(&self.u_ref)) {
            let d: f64 = col.iter().zip(x.iter().zip(&self.x_ref)).map(|(a, (xi, ri))| a * (xi - ri)).sum();
            v += d * (uj - rj);
        }
        2.0 * v
    }

    fn value_and_gradient(&self, x: &[f64], u: &[f64], scale: f64, gx: &mut [f64], gu: &mut [f64]) -> f64 {
        let (nx, nu) = (self.n.rows, self.n.cols);
        // gu_j += 2 scale (N' x~)_j and gx += 2 scale N_j u~_j, one column N_j at a time.
        let mut v = 0.0;
        for j in 0..nu {
            let col = &self.n.data[j * nx..(j + 1) * nx];
            let d: f64 = col.iter().zip(x.iter().zip(&self.x_ref)).map(|(a, (xi, ri))| a * (xi - ri)).sum();
            let uj = u[j] - self.u_ref[j];
            v += d * uj;
            gu[j] += 2.0 * scale * d;
            for (g, a) in gx.iter_mut().zip(col) {
                *g += 2.0 * scale * a * uj;
            }
        }
        2.0 * v
    }

    fn second_order(&self) -> bool {
        true
    }

    /// `hx += 2 N du`, `hu += 2 N' dx`. Alone the term is indefinite, so it has no
    /// residual form of its own; the Gauss-Newton product keeps it exact, because the
    /// LQ stage `[Q N; N' R]`, checked positive semidefinite, is its own Gauss-Newton
    /// model.
    /// `2 N` in the state-input block and `2 N'` in its mirror.
    fn add_hessian(&self, x: &[f64], u: &[f64], _c: Curvature, scale: f64, h: &mut [f64]) {
        let (nx, nz) = (x.len(), x.len() + u.len());
        for j in 0..u.len() {
            for i in 0..nx {
                let v = 2.0 * scale * self.n.data[i + j * nx];
                h[i + (nx + j) * nz] += v;
                h[(nx + j) + i * nz] += v;
            }
        }
    }

    fn hessian_product(&self, _x: &[f64], _u: &[f64], dx: &[f64], du: &[f64], _c: Curvature, scale: f64, hx: &mut [f64], hu: &mut [f64]) {
        let nx = self.n.rows;
        if du.is_empty() {
            // A terminal call: no inputs, nothing couples.
            return;
        }
        for (j, col) in self.n.data.chunks_exact(nx).enumerate() {
            let d: f64 = col.iter().zip(dx).map(|(a, b)| a * b).sum();
            hu[j] += 2.0 * scale * d;
            for (h, a) in hx.iter_mut().zip(col) {
                *h += 2.0 * scale * a * du[j];
            }
        }
    }
}
