//! Quadratic terms: state error `(x - x_ref)^T Q (x - x_ref)` (running with Q, terminal
//! with S) and input effort `u^T R u`.

use super::{per_step, CostTerm, Horizon};
use crate::linalg::SymWeight;

/// `sum_k w_k (v_k - r)^T D (v_k - r)` over the columns `v_k` of `values` (`n x m`) for a
/// diagonal `D`, adding `scale w_k 2 D (v_k - r)` to column k of `grad`: one pass over
/// the horizon, eight partial sums in fixed-size chunks (so the loop vectorises), no
/// per-step call.
#[inline]
fn diagonal_horizon(d: &[f64], r: &[f64], values: &[f64], weights: &[f64], scale: f64, mut grad: Option<&mut [f64]>) -> f64 {
    const L: usize = 8;
    let n = d.len();
    let full = n - n % L;
    let mut total = 0.0;
    for (k, (v, w)) in values.chunks_exact(n).zip(weights).enumerate() {
        let mut acc = [0.0f64; L];
        let c = 2.0 * scale * w;
        let mut g = grad.as_deref_mut().map(|g| &mut g[k * n..(k + 1) * n]);
        for b in (0..full).step_by(L) {
            let (vb, rb, db): (&[f64; L], &[f64; L], &[f64; L]) = (
                v[b..b + L].try_into().expect("chunk of L"),
                r[b..b + L].try_into().expect("chunk of L"),
                d[b..b + L].try_into().expect("chunk of L"),
            );
            let mut we = [0.0f64; L];
            for l in 0..L {
                let e = vb[l] - rb[l];
                we[l] = db[l] * e;
                acc[l] += we[l] * e;
            }
            if let Some(g) = g.as_deref_mut() {
                let gb: &mut [f64; L] = (&mut g[b..b + L]).try_into().expect("chunk of L");
                for l in 0..L {
                    gb[l] += c * we[l];
                }
            }
        }
        for i in full..n {
            let e = v[i] - r[i];
            let we = d[i] * e;
            acc[i - full] += we * e;
            if let Some(g) = g.as_deref_mut() {
                g[i] += c * we;
            }
        }
        total += w * acc.iter().sum::<f64>();
    }
    total
}

/// `(x - x_ref)^T W (x - x_ref)`; the reference is the goal `x_e` in the paper problem.
#[derive(Clone, Debug)]
pub struct StateError {
    weight: SymWeight,
    reference: Vec<f64>,
}

impl StateError {
    /// A state-error term; `weight` and `reference` must have the state dimension.
    pub fn new(weight: SymWeight, reference: Vec<f64>) -> Self {
        assert_eq!(weight.dim(), reference.len(), "StateError: weight and reference dimensions differ");
        StateError { weight, reference }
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
        match &self.weight {
            SymWeight::Diagonal(d) => diagonal_horizon(d, &self.reference, h.states, h.weights, scale, grad.map(|(gx, _)| gx)),
            SymWeight::Dense(_) => per_step(self, h, scale, grad),
        }
    }
}

/// `u^T R u`.
#[derive(Clone, Debug)]
pub struct InputEffort {
    weight: SymWeight,
    /// The zero reference of the shared quadratic form.
    zero: Vec<f64>,
}

impl InputEffort {
    /// An input-effort term with weight R.
    pub fn new(weight: SymWeight) -> Self {
        let zero = vec![0.0; weight.dim()];
        InputEffort { weight, zero }
    }

    /// The weight matrix.
    pub fn weight(&self) -> &SymWeight {
        &self.weight
    }
}

impl CostTerm for InputEffort {
    fn value(&self, _x: &[f64], u: &[f64]) -> f64 {
        self.weight.quad_shifted(u, &self.zero)
    }

    fn value_and_gradient(&self, _x: &[f64], u: &[f64], scale: f64, _gx: &mut [f64], gu: &mut [f64]) -> f64 {
        self.weight.quad_shifted_and_gradient(u, &self.zero, scale, gu)
    }

    fn accumulate(&self, h: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        match &self.weight {
            SymWeight::Diagonal(d) => diagonal_horizon(d, &self.zero, h.inputs, h.weights, scale, grad.map(|(_, gu)| gu)),
            SymWeight::Dense(_) => per_step(self, h, scale, grad),
        }
    }
}
