//! Quadratic terms: state error `(x - x_ref)^T Q (x - x_ref)` (running with Q, terminal
//! with S) and input effort `u^T R u`.

use super::CostTerm;
use crate::linalg::SymWeight;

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

// Stack buffer for the error vector: no allocation per call up to this size.
const STACK: usize = 256;

impl StateError {
    #[inline]
    fn with_error<R>(&self, x: &[f64], f: impl FnOnce(&[f64]) -> R) -> R {
        let n = x.len();
        if n <= STACK {
            let mut buf = [0.0; STACK];
            for ((b, xi), ri) in buf.iter_mut().zip(x).zip(&self.reference) {
                *b = xi - ri;
            }
            f(&buf[..n])
        } else {
            let e: Vec<f64> = x.iter().zip(&self.reference).map(|(a, b)| a - b).collect();
            f(&e)
        }
    }
}

impl CostTerm for StateError {
    fn value(&self, x: &[f64], _u: &[f64]) -> f64 {
        self.with_error(x, |e| self.weight.quad(e))
    }

    fn value_and_gradient(&self, x: &[f64], _u: &[f64], scale: f64, gx: &mut [f64], _gu: &mut [f64]) -> f64 {
        self.with_error(x, |e| self.weight.quad_and_gradient(e, scale, gx))
    }
}

/// `u^T R u`.
#[derive(Clone, Debug)]
pub struct InputEffort {
    weight: SymWeight,
}

impl InputEffort {
    /// An input-effort term with weight R.
    pub fn new(weight: SymWeight) -> Self {
        InputEffort { weight }
    }

    /// The weight matrix.
    pub fn weight(&self) -> &SymWeight {
        &self.weight
    }
}

impl CostTerm for InputEffort {
    fn value(&self, _x: &[f64], u: &[f64]) -> f64 {
        self.weight.quad(u)
    }

    fn value_and_gradient(&self, _x: &[f64], u: &[f64], scale: f64, _gx: &mut [f64], gu: &mut [f64]) -> f64 {
        self.weight.quad_and_gradient(u, scale, gu)
    }
}
