//! The LQ special case: `J_h` of a static gain when the cost is only `Q`, `R`, `N`, `S`
//! (a plant problem), for any number of starts, by doubling instead of a rollout.
//!
//! With `A = Ad - Bd K` and the stage matrix `Q_c = Q - N K - K'N' + K'R K`, every start
//! costs `e0' M e0` with
//!
//! ```text
//! M = h G(N) - (h/2) Q_c + U' ((h/2) Q_c + S) U,   U = A^N,   G(n) = sum_{k<n} (A^k)' Q_c A^k
//! ```
//!
//! (the trapezoid weights h/2, h, ..., h, h/2 and the terminal weight), so the mean over
//! the starts is `J = tr(M W)`, `W = (1/m) sum e0 e0'`. `G(N)` and `A^N` come from the
//! doubling chain `X_0 = A`, `Y_0 = Q_c`, `X_{i+1} = X_i^2`, `Y_{i+1} = Y_i + X_i' Y_i X_i`
//! (`X_i = A^(2^i)`, `Y_i = G(2^i)`) and the binary digits of N: appending a block of
//! `2^i` steps to a prefix of `p`, `G(p + 2^i) = G(p) + (A^p)' Y_i A^p`,
//! `A^(p + 2^i) = X_i A^p`. The gradient is the exact reverse-mode derivative of these
//! few dozen matrix products (adjoint `M_bar = W`, then back through the digits and the
//! chain), chained to K by `A_bar -> -Bd' A_bar`, `Q_c_bar -> 2 (R K - N') Q_c_bar`.
//!
//! Cost: about `9 (L + b)` products of `nx x nx` matrices for `L` binary digits of N, `b`
//! of them ones, whatever the number of starts, against `m N (2 nx^2 + 4 nx nu)`
//! multiply-adds for the rollout ([`LqHorizon::pays`] compares the two). It is the
//! rollout's `J_h` to round-off; only divergence is judged differently: a loop counts
//! as diverged when an entry of some `A^(2^i)` or `A^p` exceeds [`DIVERGENCE`] (the
//! rollout looks at the states every step).

use crate::linalg::{gemm, ColMat};

/// Entries of a power of `A` past which the loop counts as diverged (`J = +inf`).
pub const DIVERGENCE: f64 = 1e50;

/// The LQ data of a problem over its horizon.
#[derive(Clone, Debug)]
pub struct LqHorizon {
    q: ColMat,
    r: ColMat,
    n: Option<ColMat>,
    s: ColMat,
    /// `W = (1/m) sum e0 e0'`.
    w: ColMat,
    steps: usize,
    h: f64,
}

fn mul(a: &ColMat, ta: bool, b: &ColMat, tb: bool) -> ColMat {
    let rows = if ta { a.cols } else { a.rows };
    let cols = if tb { b.rows } else { b.cols };
    let mut out = ColMat::zeros(rows, cols);
    let (l, r) = (
        if ta { a.view().transpose() } else { a.view() },
        if tb { b.view().transpose() } else { b.view() },
    );
    gemm(out.view_mut(), false, l, r, 1.0);
    out
}

/// `dst += alpha * src`.
fn axpy(dst: &mut ColMat, alpha: f64, src: &ColMat) {
    for (d, s) in dst.data.iter_mut().zip(&src.data) {
        *d += alpha * s;
    }
}

fn trace_product(a: &ColMat, b: &ColMat) -> f64 {
    // tr(A B) for B symmetric = sum_ij A_ij B_ij.
    a.data.iter().zip(&b.data).map(|(x, y)| x * y).sum()
}

fn too_big(m: &ColMat) -> bool {
    !m.data.iter().all(|v| v.abs() <= DIVERGENCE)
}

impl LqHorizon {
    /// The data: weights `q`, `r`, `n`, `s`, the start deviations `e0` and the grid.
    pub fn new(q: ColMat, r: ColMat, n: Option<ColMat>, s: ColMat, deviations: &[Vec<f64>], steps: usize, h: f64) -> Self {
        let nx = q.rows;
        let m = deviations.len() as f64;
        let mut w = ColMat::zeros(nx, nx);
        for e in deviations {
            for j in 0..nx {
                for i in 0..nx {
                    w.data[i + j * nx] += e[i] * e[j] / m;
                }
            }
        }
        LqHorizon { q, r, n, s, w, steps, h }
    }

    /// True when doubling costs less than half the rollouts of `starts` starts.
    pub fn pays(nx: usize, nu: usize, starts: usize, steps: usize) -> bool {
        let bits = usize::BITS - steps.max(1).leading_zeros();
        let doubling = 18.0 * f64::from(bits) * (nx as f64).powi(3);
        let rollout = starts as f64 * steps as f64 * (2.0 * (nx * nx) as f64 + 4.0 * (nx * nu) as f64);
        doubling < 0.5 * rollout
    }

    /// `Q_c = Q - N K - K'N' + K'R K` for the state gain `k` (`nu x nx`).
    fn stage(&self, k: &ColMat) -> ColMat {
        let mut qc = self.q.clone();
        let rk = mul(&self.r, false, k, false);
        axpy(&mut qc, 1.0, &mul(k, true, &rk, false));
        if let Some(n) = &self.n {
            let nk = mul(n, false, k, false);
            axpy(&mut qc, -1.0, &nk);
            axpy(&mut qc, -1.0, &nk.transpose());
        }
        qc
    }

    /// `J_h` (mean over the starts) of the state gain `k` on `x+ = ad x + bd u`; with
    /// `grad`, overwrites it with `dJ/dK` (`nu x nx`). `+inf` and a zero gradient when the
    /// loop diverges.
    pub fn cost(&self, ad: &ColMat, bd: &ColMat, k: &ColMat, grad: Option<&mut ColMat>) -> f64 {
        let nx = ad.rows;
        let mut a = ad.clone();
        gemm(a.view_mut(), true, bd.view(), k.view(), -1.0);
        let qc = self.stage(k);
        let n = self.steps;
        let bits = (usize::BITS - n.leading_zeros()) as usize;
        // The chain X_i = A^(2^i), Y_i = G(2^i).
        let (mut xs, mut ys) = (vec![a], vec![qc.clone()]);
        for i in 0..bits.saturating_sub(1) {
            let (x, y) = (&xs[i], &ys[i]);
            if too_big(x) {
                return diverged(grad);
            }
            let xx = mul(x, false, x, false);
            let mut yy = y.clone();
            axpy(&mut yy, 1.0, &mul(x, true, &mul(y, false, x, false), false));
            xs.push(xx);
            ys.push(yy);
        }
        // The binary digits of N, lowest first: G(p) and P = A^p.
        let mut p = ColMat::from_fn(nx, nx, |i, j| if i == j { 1.0 } else { 0.0 });
        let mut g = ColMat::zeros(nx, nx);
        let mut before: Vec<(usize, ColMat)> = Vec::new();
        for i in 0..bits {
            if (n >> i) & 1 == 1 {
                let yp = mul(&ys[i], false, &p, false);
                axpy(&mut g, 1.0, &mul(&p, true, &yp, false));
                let next = mul(&xs[i], false, &p, false);
                before.push((i, std::mem::replace(&mut p, next)));
                if too_big(&p) {
                    return diverged(grad);
                }
            }
        }
        let u = p;
        let mut t = self.s.clone();
        axpy(&mut t, 0.5 * self.h, &qc);
        let tu = mul(&t, false, &u, false);
        let mut m = g.clone();
        for v in m.data.iter_mut() {
            *v *= self.h;
        }
        axpy(&mut m, -0.5 * self.h, &qc);
        axpy(&mut m, 1.0, &mul(&u, true, &tu, false));
        let j = trace_product(&m, &self.w);
        if !j.is_finite() {
            return diverged(grad);
        }
        let Some(grad) = grad else { return j };

        // Reverse mode. M_bar = W.
        let w = &self.w;
        let mut gbar = w.clone();
        for v in gbar.data.iter_mut() {
            *v *= self.h;
        }
        let mut qcbar = w.clone();
        for v in qcbar.data.iter_mut() {
            *v *= -0.5 * self.h;
        }
        // U' T U: T_bar = U W U', U_bar = 2 T U W; T = (h/2) Q_c + S.
        let tbar = mul(&u, false, &mul(w, false, &u, true), false);
        axpy(&mut qcbar, 0.5 * self.h, &tbar);
        let mut pbar = mul(&tu, false, w, false);
        for v in pbar.data.iter_mut() {
            *v *= 2.0;
        }
        let mut xbar: Vec<ColMat> = (0..xs.len()).map(|_| ColMat::zeros(nx, nx)).collect();
        let mut ybar: Vec<ColMat> = (0..ys.len()).map(|_| ColMat::zeros(nx, nx)).collect();
        for (i, pb) in before.iter().rev() {
            // G_new = G_old + P_b' Y_i P_b, P_new = X_i P_b.
            axpy(&mut ybar[*i], 1.0, &mul(pb, false, &mul(&gbar, false, pb, true), false));
            axpy(&mut xbar[*i], 1.0, &mul(&pbar, false, pb, true));
            let mut next = mul(&xs[*i], true, &pbar, false);
            axpy(&mut next, 2.0, &mul(&ys[*i], false, &mul(pb, false, &gbar, false), false));
            pbar = next;
        }
        for i in (0..xs.len().saturating_sub(1)).rev() {
            // X_{i+1} = X_i^2, Y_{i+1} = Y_i + X_i' Y_i X_i.
            let (x, y) = (&xs[i], &ys[i]);
            let (xb1, yb1) = (xbar[i + 1].clone(), ybar[i + 1].clone());
            axpy(&mut xbar[i], 1.0, &mul(&xb1, false, x, true));
            axpy(&mut xbar[i], 1.0, &mul(x, true, &xb1, false));
            axpy(&mut xbar[i], 2.0, &mul(y, false, &mul(x, false, &yb1, false), false));
            axpy(&mut ybar[i], 1.0, &yb1);
            axpy(&mut ybar[i], 1.0, &mul(x, false, &mul(&yb1, false, x, true), false));
        }
        axpy(&mut qcbar, 1.0, &ybar[0]);
        // dJ/dK = -Bd' A_bar + 2 (R K - N') Q_c_bar.
        let mut dk = mul(bd, true, &xbar[0], false);
        for v in dk.data.iter_mut() {
            *v = -*v;
        }
        let mut rk = mul(&self.r, false, k, false);
        if let Some(nm) = &self.n {
            axpy(&mut rk, -1.0, &nm.transpose());
        }
        axpy(&mut dk, 2.0, &mul(&rk, false, &qcbar, false));
        grad.data.copy_from_slice(&dk.data);
        j
    }
}

fn diverged(grad: Option<&mut ColMat>) -> f64 {
    if let Some(g) = grad {
        g.data.fill(0.0);
    }
    f64::INFINITY
}
