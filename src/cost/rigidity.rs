//! The biquadratic rigidity penalty `sum_k (q_k r_k(x))^2` (paper eqs. 8-14, spec §3).

use super::CostTerm;
use crate::model::StateLayout;

/// `sum_k (q_k r_k(x))^2` with `r_k = (xi_i - xi_j)^T (dxi_i - dxi_j)` for edge k = (i, j):
/// the relaxed form of the rigidity condition (8). Note the weight inside the square.
#[derive(Clone, Debug)]
pub struct RigidityPenalty {
    dim: usize,
    edges: Vec<(usize, usize)>,
    weights: Vec<f64>,
    /// Per edge: first index of (position i, position j, velocity i, velocity j).
    offsets: Vec<[usize; 4]>,
}

impl RigidityPenalty {
    /// One weight `q_k` per edge.
    pub fn new(layout: StateLayout, edges: Vec<(usize, usize)>, weights: Vec<f64>) -> Self {
        assert_eq!(
            edges.len(),
            weights.len(),
            "RigidityPenalty: one weight per edge"
        );
        let offsets = edges
            .iter()
            .map(|&(i, j)| {
                [
                    layout.position(i),
                    layout.position(j),
                    layout.velocity(i),
                    layout.velocity(j),
                ]
            })
            .collect();
        RigidityPenalty {
            dim: layout.dim,
            edges,
            weights,
            offsets,
        }
    }

    /// The edges.
    pub fn edges(&self) -> &[(usize, usize)] {
        &self.edges
    }

    /// The per-edge weights q_k.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// The residual `r_k(x)` of edge k.
    #[inline(always)]
    pub fn residual(&self, x: &[f64], k: usize) -> f64 {
        let [pi, pj, vi, vj] = self.offsets[k];
        (0..self.dim)
            .map(|a| (x[pi + a] - x[pj + a]) * (x[vi + a] - x[vj + a]))
            .sum()
    }
}

impl CostTerm for RigidityPenalty {
    fn value(&self, x: &[f64], _u: &[f64]) -> f64 {
        (0..self.edges.len())
            .map(|k| {
                let qr = self.weights[k] * self.residual(x, k);
                qr * qr
            })
            .sum()
    }

    fn value_and_gradient(
        &self,
        x: &[f64],
        _u: &[f64],
        scale: f64,
        gx: &mut [f64],
        _gu: &mut [f64],
    ) -> f64 {
        let mut total = 0.0;
        for (k, (&[pi, pj, vi, vj], &q)) in self.offsets.iter().zip(&self.weights).enumerate() {
            let r = self.residual(x, k);
            total += q * q * r * r;
            let c = scale * 2.0 * q * q * r;
            for a in 0..self.dim {
                let dp = x[pi + a] - x[pj + a];
                let dv = x[vi + a] - x[vj + a];
                gx[pi + a] += c * dv;
                gx[pj + a] -= c * dv;
                gx[vi + a] += c * dp;
                gx[vj + a] -= c * dp;
            }
        }
        total
    }
}
