//! Quadratic terms: state error `(x - x_ref)^T Q (x - x_ref)` (running with Q, terminal
//! with S) and input effort `u^T R u`.

use super::{per_step, CostTerm, Covers, Horizon};
use crate::linalg::{weighted_squares_into, SymWeight};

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
        horizon_pass(self, &self.weight, &self.reference, Side::States, h, scale, grad, false)
    }

    fn covers(&self) -> Covers {
        Covers {
            states: matches!(self.weight, SymWeight::Diagonal(_)),
            inputs: false,
        }
    }

    fn assign(&self, h: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        horizon_pass(self, &self.weight, &self.reference, Side::States, h, scale, grad, true)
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
        horizon_pass(self, &self.weight, &self.zero, Side::Inputs, h, scale, grad, false)
    }

    fn covers(&self) -> Covers {
        Covers {
            states: false,
            inputs: matches!(self.weight, SymWeight::Diagonal(_)),
        }
    }

    fn assign(&self, h: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        horizon_pass(self, &self.weight, &self.zero, Side::Inputs, h, scale, grad, true)
    }
}

/// Which of (x, u) a quadratic term weighs.
#[derive(Clone, Copy)]
enum Side {
    States,
    Inputs,
}

/// The horizon pass of a quadratic term on one side: the SIMD kernel for a diagonal
/// weight (writing the gradient with `overwrite`, else adding), the per-step default for
/// a dense one (which always adds; such a term does not claim to cover its buffer).
#[allow(clippy::too_many_arguments)]
fn horizon_pass<T: CostTerm>(
    term: &T,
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
        SymWeight::Dense(_) => per_step(term, h, scale, grad),
    }
}
