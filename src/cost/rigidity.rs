//! The biquadratic rigidity penalty `sum_k (q_k r_k(x))^2` (paper eqs. 8-14, spec §3).

use super::{CostTerm, Curvature, Horizon, Tangent};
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
        assert_eq!(edges.len(), weights.len(), "RigidityPenalty: one weight per edge");
        let offsets = edges
            .iter()
            .map(|&(i, j)| [layout.position(i), layout.position(j), layout.velocity(i), layout.velocity(j)])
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
        (0..self.dim).map(|a| (x[pi + a] - x[pj + a]) * (x[vi + a] - x[vj + a])).sum()
    }
}

impl RigidityPenalty {
    /// One grid point with the coordinate count fixed at compile time.
    #[inline(always)]
    fn point<const N: usize>(&self, x: &[f64], scale: f64, gx: Option<&mut [f64]>) -> f64 {
        let mut total = 0.0;
        let mut gx = gx;
        for (&[pi, pj, vi, vj], &q) in self.offsets.iter().zip(&self.weights) {
            // Fixed-size views: one bounds check per block instead of one per entry.
            let block = |o: usize| -> &[f64; N] { x[o..o + N].try_into().expect("N entries") };
            let (xi, xj, ui, uj) = (block(pi), block(pj), block(vi), block(vj));
            let dp: [f64; N] = core::array::from_fn(|a| xi[a] - xj[a]);
            let dv: [f64; N] = core::array::from_fn(|a| ui[a] - uj[a]);
            let r: f64 = (0..N).map(|a| dp[a] * dv[a]).sum();
            total += q * q * r * r;
            if let Some(g) = gx.as_deref_mut() {
                let c = scale * 2.0 * q * q * r;
                for (o, sign, d) in [(pi, c, &dv), (pj, -c, &dv), (vi, c, &dp), (vj, -c, &dp)] {
                    let gb: &mut [f64; N] = (&mut g[o..o + N]).try_into().expect("N entries");
                    for a in 0..N {
                        gb[a] += sign * d[a];
                    }
                }
            }
        }
        total
    }

    #[inline(always)]
    fn horizon<const N: usize>(&self, h: &Horizon<'_>, scale: f64, grad: Option<&mut [f64]>) -> f64 {
        match grad {
            None => h
                .states
                .chunks_exact(h.nx)
                .zip(h.weights)
                .map(|(x, w)| w * self.point::<N>(x, 0.0, None))
                .sum(),
            Some(g) => h
                .states
                .chunks_exact(h.nx)
                .zip(h.weights)
                .zip(g.chunks_exact_mut(h.nx))
                .map(|((x, w), gk)| w * self.point::<N>(x, scale * w, Some(gk)))
                .sum(),
        }
    }
}

impl RigidityPenalty {
    /// [`CostTerm::hessian_product`] at one grid point with the coordinate count fixed at
    /// compile time: the same operation on each entry (so the same bits), on fixed-size
    /// blocks.
    #[inline(always)]
    fn point_product<const N: usize>(&self, x: &[f64], dx: &[f64], exact: bool, scale: f64, hx: &mut [f64]) {
        for (&[pi, pj, vi, vj], &q) in self.offsets.iter().zip(&self.weights) {
            let block = |z: &[f64], o: usize| -> [f64; N] { z[o..o + N].try_into().expect("N entries") };
            let difference = |z: &[f64], o1: usize, o2: usize| -> [f64; N] {
                let (a, b) = (block(z, o1), block(z, o2));
                core::array::from_fn(|k| a[k] - b[k])
            };
            let (dp, dv) = (difference(x, pi, pj), difference(x, vi, vj));
            let (ddp, ddv) = (difference(dx, pi, pj), difference(dx, vi, vj));
            let mut r = 0.0;
            let mut dr = 0.0;
            for a in 0..N {
                r += dp[a] * dv[a];
                dr += ddp[a] * dv[a] + dp[a] * ddv[a];
            }
            let c1 = scale * 2.0 * q * q * dr;
            let c2 = if exact { scale * 2.0 * q * q * r } else { 0.0 };
            let on_p: [f64; N] = core::array::from_fn(|a| c1 * dv[a] + c2 * ddv[a]);
            let on_v: [f64; N] = core::array::from_fn(|a| c1 * dp[a] + c2 * ddp[a]);
            for (o, d) in [(pi, &on_p), (vi, &on_v)] {
                hx[o..o + N].iter_mut().zip(d).for_each(|(h, v)| *h += v);
            }
            for (o, d) in [(pj, &on_p), (vj, &on_v)] {
                hx[o..o + N].iter_mut().zip(d).for_each(|(h, v)| *h -= v);
            }
        }
    }
}

/// [`RigidityPenalty::point_product`] over a horizon inside pulp's dispatch (as
/// [`Pass`]).
struct ProductPass<'a, 'h, const N: usize> {
    term: &'a RigidityPenalty,
    h: &'a Horizon<'h>,
    dx: &'a [f64],
    exact: bool,
    scale: f64,
    hx: &'a mut [f64],
}

impl<const N: usize> pulp::WithSimd for ProductPass<'_, '_, N> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let nx = self.h.nx;
        let points = self
            .h
            .states
            .chunks_exact(nx)
            .zip(self.dx.chunks_exact(nx))
            .zip(self.h.weights)
            .zip(self.hx.chunks_exact_mut(nx));
        for (((x, dx), w), hx) in points {
            self.term.point_product::<N>(x, dx, self.exact, self.scale * w, hx);
        }
    }
}

/// Runs [`RigidityPenalty::horizon`] inside pulp's dispatch, so the loop is compiled for
/// the CPU's vector extensions (FMA, AVX-512) rather than the x86-64 baseline.
struct Pass<'a, 'h, const N: usize> {
    term: &'a RigidityPenalty,
    h: &'a Horizon<'h>,
    scale: f64,
    grad: Option<&'a mut [f64]>,
}

impl<const N: usize> pulp::WithSimd for Pass<'_, '_, N> {
    type Output = f64;
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> f64 {
        self.term.horizon::<N>(self.h, self.scale, self.grad)
    }
}

impl CostTerm for RigidityPenalty {
    /// One pass over the horizon with the coordinate count (1, 2 or 3) fixed at compile
    /// time; other counts take the per-step path.
    fn accumulate(&self, h: &Horizon<'_>, scale: f64, grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        match self.dim {
            1 => pulp::Arch::new().dispatch(Pass::<1> {
                term: self,
                h,
                scale,
                grad: grad.map(|(gx, _)| gx),
            }),
            2 => pulp::Arch::new().dispatch(Pass::<2> {
                term: self,
                h,
                scale,
                grad: grad.map(|(gx, _)| gx),
            }),
            3 => pulp::Arch::new().dispatch(Pass::<3> {
                term: self,
                h,
                scale,
                grad: grad.map(|(gx, _)| gx),
            }),
            _ => super::per_step(self, h, scale, grad),
        }
    }

    fn second_order(&self) -> bool {
        true
    }

    /// One pass over the horizon with the coordinate count (1, 2 or 3) fixed at compile
    /// time (`RigidityPenalty::point_product`, the same bits as the per-step loop);
    /// other counts take the per-step path. Measured on IV-C (newton-tr, `perf`): the
    /// per-step loop took 16% of a run's time.
    fn accumulate_hessian(&self, h: &Horizon<'_>, t: &Tangent<'_>, c: Curvature, scale: f64, hx: &mut [f64], hu: &mut [f64]) {
        let exact = c == Curvature::Exact;
        let dx = t.states;
        match self.dim {
            1 => pulp::Arch::new().dispatch(ProductPass::<1> {
                term: self,
                h,
                dx,
                exact,
                scale,
                hx,
            }),
            2 => pulp::Arch::new().dispatch(ProductPass::<2> {
                term: self,
                h,
                dx,
                exact,
                scale,
                hx,
            }),
            3 => pulp::Arch::new().dispatch(ProductPass::<3> {
                term: self,
                h,
                dx,
                exact,
                scale,
                hx,
            }),
            _ => super::per_step_hessian(self, h, t, c, scale, hx, hu),
        }
    }

    /// With `l = sum_k q_k^2 r_k^2` and `r_k = dp . dv` (dp = xi_i - xi_j, dv its
    /// velocity), the product is `2 q^2 (dr grad r + r Hr d)` per edge: `dr = ddp . dv +
    /// dp . ddv`, `grad r = (dv, -dv, dp, -dp)` on (p_i, p_j, v_i, v_j) and
    /// `Hr d = (ddv, -ddv, ddp, -ddp)`. Gauss-Newton keeps the first part only.
    fn hessian_product(&self, x: &[f64], _u: &[f64], dx: &[f64], _du: &[f64], c: Curvature, scale: f64, hx: &mut [f64], _hu: &mut [f64]) {
        let n = self.dim;
        for (&[pi, pj, vi, vj], &q) in self.offsets.iter().zip(&self.weights) {
            let diff = |z: &[f64], o1: usize, o2: usize, a: usize| z[o1 + a] - z[o2 + a];
            let mut r = 0.0;
            let mut dr = 0.0;
            for a in 0..n {
                let (dp, dv) = (diff(x, pi, pj, a), diff(x, vi, vj, a));
                let (ddp, ddv) = (diff(dx, pi, pj, a), diff(dx, vi, vj, a));
                r += dp * dv;
                dr += ddp * dv + dp * ddv;
            }
            let c1 = scale * 2.0 * q * q * dr;
            let c2 = if c == Curvature::Exact { scale * 2.0 * q * q * r } else { 0.0 };
            for a in 0..n {
                let (dp, dv) = (diff(x, pi, pj, a), diff(x, vi, vj, a));
                let (ddp, ddv) = (diff(dx, pi, pj, a), diff(dx, vi, vj, a));
                let on_p = c1 * dv + c2 * ddv;
                let on_v = c1 * dp + c2 * ddp;
                hx[pi + a] += on_p;
                hx[pj + a] -= on_p;
                hx[vi + a] += on_v;
                hx[vj + a] -= on_v;
            }
        }
    }

    /// Per edge `2 q^2 (grad r grad r' + r Hr)`: the outer product of the sparse
    /// `grad r` (4 n entries) and, for the exact Hessian, `Hr`'s `+-1` couplings of each
    /// position coordinate with the same velocity coordinate.
    fn add_hessian(&self, x: &[f64], u: &[f64], c: Curvature, scale: f64, h: &mut [f64]) {
        let (n, ld) = (self.dim, x.len() + u.len());
        let mut g: Vec<(usize, f64)> = Vec::with_capacity(4 * n);
        for (&[pi, pj, vi, vj], &q) in self.offsets.iter().zip(&self.weights) {
            g.clear();
            let mut r = 0.0;
            for a in 0..n {
                let (dp, dv) = (x[pi + a] - x[pj + a], x[vi + a] - x[vj + a]);
                r += dp * dv;
                g.extend([(pi + a, dv), (pj + a, -dv), (vi + a, dp), (vj + a, -dp)]);
            }
            let w = scale * 2.0 * q * q;
            for &(i, gi) in &g {
                for &(j, gj) in &g {
                    h[i + j * ld] += w * gi * gj;
                }
            }
            if c == Curvature::Exact {
                let wr = w * r;
                for a in 0..n {
                    for (p, v, sign) in [(pi, vi, 1.0), (pi, vj, -1.0), (pj, vi, -1.0), (pj, vj, 1.0)] {
                        h[(p + a) + (v + a) * ld] += sign * wr;
                        h[(v + a) + (p + a) * ld] += sign * wr;
                    }
                }
            }
        }
    }

    fn value(&self, x: &[f64], _u: &[f64]) -> f64 {
        (0..self.edges.len())
            .map(|k| {
                let qr = self.weights[k] * self.residual(x, k);
                qr * qr
            })
            .sum()
    }

    fn value_and_gradient(&self, x: &[f64], _u: &[f64], scale: f64, gx: &mut [f64], _gu: &mut [f64]) -> f64 {
        let n = self.dim;
        let mut total = 0.0;
        let mut dp = [0.0; 3];
        let mut dv = [0.0; 3];
        for (&[pi, pj, vi, vj], &q) in self.offsets.iter().zip(&self.weights) {
            if n > 3 {
                // Not reached for the model's n <= 3; kept general for hand-built layouts.
                let r: f64 = (0..n).map(|a| (x[pi + a] - x[pj + a]) * (x[vi + a] - x[vj + a])).sum();
                total += q * q * r * r;
                let c = scale * 2.0 * q * q * r;
                for a in 0..n {
                    let (p, v) = (x[pi + a] - x[pj + a], x[vi + a] - x[vj + a]);
                    gx[pi + a] += c * v;
                    gx[pj + a] -= c * v;
                    gx[vi + a] += c * p;
                    gx[vj + a] -= c * p;
                }
                continue;
            }
            let (dp, dv) = (&mut dp[..n], &mut dv[..n]);
            for (d, (a, b)) in dp.iter_mut().zip(x[pi..pi + n].iter().zip(&x[pj..pj + n])) {
                *d = a - b;
            }
            for (d, (a, b)) in dv.iter_mut().zip(x[vi..vi + n].iter().zip(&x[vj..vj + n])) {
                *d = a - b;
            }
            let r: f64 = dp.iter().zip(dv.iter()).map(|(a, b)| a * b).sum();
            total += q * q * r * r;
            let c = scale * 2.0 * q * q * r;
            for (g, d) in gx[pi..pi + n].iter_mut().zip(dv.iter()) {
                *g += c * d;
            }
            for (g, d) in gx[pj..pj + n].iter_mut().zip(dv.iter()) {
                *g -= c * d;
            }
            for (g, d) in gx[vi..vi + n].iter_mut().zip(dp.iter()) {
                *g += c * d;
            }
            for (g, d) in gx[vj..vj + n].iter_mut().zip(dp.iter()) {
                *g -= c * d;
            }
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cost::per_step_hessian;

    /// The horizon pass of the Hessian product is the per-step loop, bit for bit, for
    /// every coordinate count it specialises (and the general one).
    #[test]
    fn the_horizon_product_pass_is_the_per_step_loop() {
        for dim in 1..=4 {
            let layout = StateLayout { robots: 3, dim };
            let (nx, nu, m) = (layout.nx(), layout.nu(), 9);
            let term = RigidityPenalty::new(layout, vec![(0, 1), (0, 2), (1, 2)], vec![40.0, 3.0, 0.5]);
            let wave = |n: usize, a: f64| -> Vec<f64> { (0..n).map(|i| (a * i as f64).sin()).collect() };
            let (x, u, dx, du) = (wave(nx * m, 0.37), wave(nu * m, 0.11), wave(nx * m, 0.73), wave(nu * m, 0.29));
            let weights = wave(m, 1.3);
            let h = Horizon {
                nx,
                nu,
                first: 0,
                states: &x,
                inputs: &u,
                weights: &weights,
            };
            let t = Tangent { states: &dx, inputs: &du };
            for c in [Curvature::Exact, Curvature::GaussNewton] {
                let (mut hx, mut hu) = (wave(nx * m, 0.5), vec![0.0; nu * m]);
                let (mut hx0, mut hu0) = (hx.clone(), hu.clone());
                term.accumulate_hessian(&h, &t, c, 0.7, &mut hx, &mut hu);
                per_step_hessian(&term, &h, &t, c, 0.7, &mut hx0, &mut hu0);
                assert_eq!(hx, hx0, "dim {dim}, {c:?}");
                assert_eq!(hu, hu0, "dim {dim}, {c:?}");
            }
        }
    }
}
