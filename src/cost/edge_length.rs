//! Edge-length penalty `sum_k w_k (|xi_i - xi_j|^2 - d_k^2)^2`: the rigidity constraint
//! itself rather than its time derivative.
//!
//! Written only against the public API (`trajbench::cost::CostTerm`,
//! `trajbench::model::{StateLayout, Formation}`), as a user's own term would be.

use crate::cost::{CostTerm, Curvature};
use crate::model::{Formation, StateLayout};

/// `sum_k w_k (|xi_i - xi_j|^2 - d_k^2)^2` over the formation edges.
#[derive(Clone, Debug)]
pub struct EdgeLengthPenalty {
    layout: StateLayout,
    edges: Vec<(usize, usize)>,
    lengths_squared: Vec<f64>,
    weights: Vec<f64>,
}

impl EdgeLengthPenalty {
    /// Target lengths `d_k` given explicitly (one per edge), weights `w_k` per edge.
    pub fn new(layout: StateLayout, edges: Vec<(usize, usize)>, lengths: Vec<f64>, weights: Vec<f64>) -> Self {
        assert!(
            edges.len() == lengths.len() && edges.len() == weights.len(),
            "EdgeLengthPenalty: one length and weight per edge"
        );
        EdgeLengthPenalty {
            layout,
            edges,
            lengths_squared: lengths.iter().map(|d| d * d).collect(),
            weights,
        }
    }

    /// Target lengths taken from the goal formation.
    pub fn from_goal(layout: StateLayout, formation: &Formation, weights: Vec<f64>) -> Self {
        let lengths = formation.goal_lengths_squared().iter().map(|d2| d2.sqrt()).collect();
        Self::new(layout, formation.edges.clone(), lengths, weights)
    }

    fn stretch(&self, x: &[f64], k: usize) -> f64 {
        let (i, j) = self.edges[k];
        let (pi, pj) = (self.layout.position_of(x, i), self.layout.position_of(x, j));
        pi.iter().zip(pj).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() - self.lengths_squared[k]
    }
}

impl CostTerm for EdgeLengthPenalty {
    fn second_order(&self) -> bool {
        true
    }

    /// Per edge, with `s = |d|^2 - L^2` (d = xi_i - xi_j): `w (8 (d . dd) d + 4 s dd)` on
    /// xi_i and its negative on xi_j; Gauss-Newton (residual `s`) keeps the first part.
    fn hessian_product(&self, x: &[f64], _u: &[f64], dx: &[f64], _du: &[f64], c: Curvature, scale: f64, hx: &mut [f64], _hu: &mut [f64]) {
        for (k, &(i, j)) in self.edges.iter().enumerate() {
            let (pi, pj) = (self.layout.position(i), self.layout.position(j));
            let s = self.stretch(x, k);
            let dd: f64 = (0..self.layout.dim)
                .map(|a| (x[pi + a] - x[pj + a]) * (dx[pi + a] - dx[pj + a]))
                .sum();
            let w = scale * self.weights[k];
            let c2 = if c == Curvature::Exact { 4.0 * w * s } else { 0.0 };
            for a in 0..self.layout.dim {
                let v = 8.0 * w * dd * (x[pi + a] - x[pj + a]) + c2 * (dx[pi + a] - dx[pj + a]);
                hx[pi + a] += v;
                hx[pj + a] -= v;
            }
        }
    }

    fn value(&self, x: &[f64], _u: &[f64]) -> f64 {
        (0..self.edges.len()).map(|k| self.weights[k] * self.stretch(x, k).powi(2)).sum()
    }

    fn value_and_gradient(&self, x: &[f64], _u: &[f64], scale: f64, gx: &mut [f64], _gu: &mut [f64]) -> f64 {
        let mut total = 0.0;
        for (k, &(i, j)) in self.edges.iter().enumerate() {
            let s = self.stretch(x, k);
            total += self.weights[k] * s * s;
            let c = scale * 4.0 * self.weights[k] * s;
            let (pi, pj) = (self.layout.position(i), self.layout.position(j));
            for a in 0..self.layout.dim {
                let d = x[pi + a] - x[pj + a];
                gx[pi + a] += c * d;
                gx[pj + a] -= c * d;
            }
        }
        total
    }
}
