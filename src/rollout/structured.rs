//! The closed loop of a structured (decentralised) gain without dense matrices.
//!
//! With the plant `Ad = Ad0 + W Za'`, `Bd = Bd0 + W Zb'` ([`PlantStructure`]: `Ad0`,
//! `Bd0` block-diagonal, `W` of rank `r = 2n`) and a gain K whose non-zero robot blocks
//! form a [`BlockPattern`], the closed-loop matrix is
//!
//! ```text
//! A_cl = Ad - Bd K = S + W Y',   S = Ad0 - Bd0 K (block-sparse, the pattern plus the diagonal),
//!                                Y = Za - K' Zb   (nx x r),
//! ```
//!
//! and a step costs `O(nnz(K) + nx r)` instead of `nx^2`. The recursions apply the
//! factors one after the other, never forming `S`:
//!
//! ```text
//! u_k = -K e_k,   e_{k+1} = Ad0 e_k + Bd0 u_k + W (Za' e_k + Zb' u_k),
//! v_k = gu_k + Bd0' l_{k+1} + Zb (W' l_{k+1}),   l_k = gx_k + Ad0' l_{k+1} + Za (W' l_{k+1}) - K' v_k,
//! ```
//!
//! (`v_N = gu_N`, `l_N = gx_N - K' v_N`), the same adjoint as [`Rollout::run`] with
//! `A_cl' l = Ad' l - K' Bd' l` expanded; then `dJ/dK = -sum_k v_k e_k'` on the active
//! blocks only. The work grows with the number of non-zeros, not with `(3nN)^2`.

use super::{Evaluation, Rollout, Workspace, DIVERGENCE_FACTOR};
use crate::linalg::{columns, gemm, within, ColMat};
use crate::model::PlantStructure;
use pulp::{Arch, Simd, WithSimd};

/// Which robot blocks of K (input block i, state block j) may be non-zero.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockPattern {
    robots: usize,
    /// Active blocks, row-major over (i, j).
    active: Vec<bool>,
}

impl BlockPattern {
    /// The blocks that hold at least one free entry of `mask` (`nu x nx`, column-major,
    /// true = free), for robots with `su` inputs and `sx` states each.
    pub fn from_mask(mask: &[bool], robots: usize, sx: usize, su: usize) -> Self {
        let nu = robots * su;
        let mut active = vec![false; robots * robots];
        for (idx, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
            let (row, col) = (idx % nu, idx / nu);
            active[(row / su) * robots + col / sx] = true;
        }
        BlockPattern { robots, active }
    }

    /// True when block (i, j) may be non-zero.
    pub fn active(&self, i: usize, j: usize) -> bool {
        self.active[i * self.robots + j]
    }

    /// Active blocks as (input robot, state robot), row by row.
    pub fn blocks(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (0..self.robots * self.robots)
            .filter(|&k| self.active[k])
            .map(|k| (k / self.robots, k % self.robots))
    }

    /// Fraction of active blocks.
    pub fn density(&self) -> f64 {
        self.active.iter().filter(|&&a| a).count() as f64 / self.active.len() as f64
    }

    /// Multiply-adds per time step of the structured evaluation (forward, adjoint and
    /// gradient): `3 nnz(K) + 2 N (sx^2 + sx su) + r (4 nx + 2 nu)`.
    pub fn multiply_adds(&self, s: &PlantStructure) -> f64 {
        self.multiply_adds_at(s.sx, s.su, s.rank())
    }

    /// [`BlockPattern::multiply_adds`] for `sx` states and `su` inputs per robot and a
    /// low-rank part of rank `r`.
    pub fn multiply_adds_at(&self, sx: usize, su: usize, r: usize) -> f64 {
        let (sx, su, nb, r) = (sx as f64, su as f64, self.robots as f64, r as f64);
        let (nx, nu) = (sx * nb, su * nb);
        let nnz_k = self.active.iter().filter(|&&a| a).count() as f64 * sx * su;
        3.0 * nnz_k + 2.0 * nb * (sx * sx + sx * su) + r * (4.0 * nx + 2.0 * nu)
    }

    /// Multiply-adds per time step of the dense evaluation: `2 nx^2 + 4 nx nu`.
    pub fn dense_multiply_adds(nx: usize, nu: usize) -> f64 {
        let (nx, nu) = (nx as f64, nu as f64);
        2.0 * nx * nx + 4.0 * nx * nu
    }

    /// True when the structured evaluation needs under 30 % of the dense one's
    /// multiply-adds per step: its small blocks run at about a third of the dense tiles'
    /// rate (measured: ring teams with n = 2, 3 are faster block by block from N = 12 on,
    /// slower at N = 6, where the work ratio is 0.46).
    pub fn worth_it(&self, s: &PlantStructure) -> bool {
        self.robots == s.robots && self.worth_it_at(s.sx, s.su, s.rank())
    }

    /// [`BlockPattern::worth_it`] at rank `r` (with `r = 0` a test that needs no SVD:
    /// a pattern that does not pay then never pays).
    pub fn worth_it_at(&self, sx: usize, su: usize, r: usize) -> bool {
        let (nx, nu) = (sx * self.robots, su * self.robots);
        self.multiply_adds_at(sx, su, r) < 0.3 * Self::dense_multiply_adds(nx, nu)
    }
}

/// Block rows of a block-sparse matrix (blocks of a fixed size, column-major).
#[derive(Clone, Debug, Default)]
struct BlockRows {
    /// Column-block indices of row i: `cols[first[i]..first[i + 1]]`.
    cols: Vec<usize>,
    first: Vec<usize>,
    /// The blocks in the same order.
    data: Vec<f64>,
}

impl BlockRows {
    /// Fills from `block(i, j)` (`None` = zero block) for `rows x cols` blocks.
    fn fill(&mut self, rows: usize, cols: usize, mut block: impl FnMut(usize, usize) -> Option<Vec<f64>>) {
        self.cols.clear();
        self.first.clear();
        self.data.clear();
        for i in 0..rows {
            self.first.push(self.cols.len());
            for j in 0..cols {
                if let Some(b) = block(i, j) {
                    self.cols.push(j);
                    self.data.extend(b);
                }
            }
        }
        self.first.push(self.cols.len());
    }
}

/// The loaded closed loop of one gain (held by a [`Workspace`]).
#[derive(Clone, Debug, Default)]
pub(super) struct StructuredLoop {
    /// Active blocks of K merged into runs along a block row: (i, first j, count).
    runs: Vec<(usize, usize, usize)>,
    /// `-K` (`su x sx` blocks) and `-K'` (`sx x su`).
    k: BlockRows,
    kt: BlockRows,
    /// `Ad0`, `Ad0'` (`sx x sx`), `Bd0` (`sx x su`), `Bd0'` (`su x sx`): block-diagonal.
    ad: BlockRows,
    adt: BlockRows,
    bd: BlockRows,
    bdt: BlockRows,
    /// Scratch of length r.
    t: Vec<f64>,
}

impl Rollout {
    /// Loads gain K (`nu x nx`, zero outside `pattern`) as the structured closed loop;
    /// [`Rollout::run`] then uses it. Needs [`Rollout::structure`].
    pub fn load_structured_gain(&self, gain: &ColMat, pattern: &BlockPattern, ws: &mut Workspace) {
        let st = self.structure.as_ref().expect("load_structured_gain needs the plant structure");
        let (sx, su, nb) = (st.sx, st.su, st.robots);
        debug_assert_eq!((gain.rows, gain.cols), (self.nu(), self.nx()));
        ws.structured_active = true;
        let sl = ws.structured.get_or_insert_with(StructuredLoop::default);
        sl.runs.clear();
        for (i, j) in pattern.blocks() {
            match sl.runs.last_mut() {
                Some((ri, rj, len)) if *ri == i && *rj + *len == j => *len += 1,
                _ => sl.runs.push((i, j, 1)),
            }
        }
        let transpose =
            |b: &[f64], rows: usize, cols: usize| -> Vec<f64> { (0..rows * cols).map(|k| b[(k / cols) + (k % cols) * rows]).collect() };
        let neg_k = |i: usize, j: usize| -> Vec<f64> { (0..su * sx).map(|k| -gain.get(i * su + k % su, j * sx + k / su)).collect() };
        sl.k.fill(nb, nb, |i, j| pattern.active(i, j).then(|| neg_k(i, j)));
        sl.kt
            .fill(nb, nb, |j, i| pattern.active(i, j).then(|| transpose(&neg_k(i, j), su, sx)));
        sl.ad.fill(nb, nb, |i, j| (i == j).then(|| st.ad_block(i).to_vec()));
        sl.adt.fill(nb, nb, |i, j| (i == j).then(|| transpose(st.ad_block(i), sx, sx)));
        sl.bd.fill(nb, nb, |i, j| (i == j).then(|| st.bd_block(i).to_vec()));
        sl.bdt.fill(nb, nb, |i, j| (i == j).then(|| transpose(st.bd_block(i), sx, su)));
        sl.t.resize(st.rank(), 0.0);
    }

    /// [`Rollout::run`] on the structured closed loop loaded in `ws`.
    pub(super) fn run_structured(&self, _gain: &ColMat, x0: &[f64], ws: &mut Workspace, grad: Option<(&mut ColMat, f64)>) -> Evaluation {
        let st = self.structure.as_ref().expect("structured run needs the plant structure");
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        let (sx, su) = (st.sx, st.su);
        let entries = self.costs.entries();
        let e0 = self.set_initial_error(x0, ws);
        let mut sl = ws.structured.take().expect("a structured gain is loaded");
        let limit = DIVERGENCE_FACTOR * e0;
        let mut t = std::mem::take(&mut sl.t);
        let diverged = Arch::new().dispatch(Forward {
            st,
            sl: &sl,
            e: &mut ws.e,
            u: &mut ws.u,
            t: &mut t,
            steps: n,
            limit,
        });
        if let Some(k) = diverged {
            ws.structured = Some(StructuredLoop { t, ..sl });
            return Evaluation::diverged(entries.len(), k);
        }
        let parts = self.cost_parts(ws, grad.is_some());
        let total = parts.iter().sum();
        if let Some((g, w)) = grad {
            Arch::new().dispatch(Backward {
                st,
                sl: &sl,
                l: &mut ws.gx,
                v: &mut ws.gu,
                t: &mut t,
                steps: n,
            });
            // dJ/dK = -sum_k v_k e_k' on the active blocks, a run of them per product.
            for &(i, j, len) in &sl.runs {
                // As (E_run V_i')' : the long side of the output first suits the kernels.
                gemm(
                    g.view_mut().submatrix_mut(i * su, j * sx, su, len * sx).transpose_mut(),
                    true,
                    columns(&ws.e, nx, 0, n + 1).subrows(j * sx, len * sx),
                    columns(&ws.gu, nu, 0, n + 1).subrows(i * su, su).transpose(),
                    -w,
                );
            }
        }
        ws.structured = Some(StructuredLoop { t, ..sl });
        Evaluation {
            total,
            parts,
            diverged_at: None,
        }
    }
}

/// The forward recursion `u_k = -K e_k`, `e_{k+1} = Ad0 e_k + Bd0 u_k + W (Za' e_k + Zb' u_k)`,
/// compiled for the machine's SIMD width; returns the first step past `limit`.
struct Forward<'a> {
    st: &'a PlantStructure,
    sl: &'a StructuredLoop,
    e: &'a mut [f64],
    u: &'a mut [f64],
    t: &'a mut [f64],
    steps: usize,
    limit: f64,
}

impl WithSimd for Forward<'_> {
    type Output = Option<usize>;
    #[inline(always)]
    fn with_simd<S: Simd>(self, _simd: S) -> Option<usize> {
        let Forward {
            st,
            sl,
            e,
            u,
            t,
            steps,
            limit,
        } = self;
        let (sx, su) = (st.sx, st.su);
        let (nx, nu) = (sx * st.robots, su * st.robots);
        for k in 0..=steps {
            let (done, rest) = e.split_at_mut((k + 1) * nx);
            let ek = &done[k * nx..];
            let uk = &mut u[k * nu..(k + 1) * nu];
            block_apply(su, sx, &sl.k, ek, uk, false);
            if k == steps {
                break;
            }
            let next = &mut rest[..nx];
            for ((tj, za), zb) in t.iter_mut().zip(st.za.data.chunks_exact(nx)).zip(st.zb.data.chunks_exact(nu)) {
                *tj = dot(za, ek) + dot(zb, uk);
            }
            block_apply(sx, sx, &sl.ad, ek, next, false);
            block_apply(sx, su, &sl.bd, uk, next, true);
            for (col, &tj) in st.w.data.chunks_exact(nx).zip(t.iter()) {
                axpy(next, col, tj);
            }
            // Checked every few steps, as the dense recursion does (a blow-up reaches inf
            // or NaN and stays there).
            if ((k + 1) % 8 == 0 || k + 1 == steps) && !within(next, limit) {
                return Some(k + 1);
            }
        }
        None
    }
}

/// The adjoint recursion of the module docs, in place: `l` holds `gx` on entry and the
/// multipliers on exit, `v` holds `gu` and then `v_k`.
struct Backward<'a> {
    st: &'a PlantStructure,
    sl: &'a StructuredLoop,
    l: &'a mut [f64],
    v: &'a mut [f64],
    t: &'a mut [f64],
    steps: usize,
}

impl WithSimd for Backward<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, _simd: S) {
        let Backward { st, sl, l, v, t, steps } = self;
        let (sx, su) = (st.sx, st.su);
        let (nx, nu) = (sx * st.robots, su * st.robots);
        // v_N = gu_N, l_N = gx_N - K' v_N.
        block_apply(sx, su, &sl.kt, &v[steps * nu..], &mut l[steps * nx..], true);
        for k in (0..steps).rev() {
            let (now, later) = l.split_at_mut((k + 1) * nx);
            let (lk, next) = (&mut now[k * nx..], &later[..nx]);
            let vk = &mut v[k * nu..(k + 1) * nu];
            for (tj, col) in t.iter_mut().zip(st.w.data.chunks_exact(nx)) {
                *tj = dot(col, next);
            }
            block_apply(su, sx, &sl.bdt, next, vk, true);
            for (col, &tj) in st.zb.data.chunks_exact(nu).zip(t.iter()) {
                axpy(vk, col, tj);
            }
            block_apply(sx, sx, &sl.adt, next, lk, true);
            for (col, &tj) in st.za.data.chunks_exact(nx).zip(t.iter()) {
                axpy(lk, col, tj);
            }
            block_apply(sx, su, &sl.kt, vk, lk, true);
        }
    }
}

#[inline(always)]
fn axpy(y: &mut [f64], x: &[f64], a: f64) {
    y.iter_mut().zip(x).for_each(|(yi, xi)| *yi = xi.mul_add(a, *yi));
}

#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Two 8-lane accumulators: one AVX-512 register each, two independent chains.
    const W: usize = 16;
    let mut acc = [0.0; W];
    let (ca, cb) = (a.chunks_exact(W), b.chunks_exact(W));
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..W {
            acc[l] = x[l].mul_add(y[l], acc[l]);
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `y (+)= M x` for block rows `m` with `r x c` blocks (fixed sizes for n = 1, 2, 3).
#[inline(always)]
fn block_apply(r: usize, c: usize, m: &BlockRows, x: &[f64], y: &mut [f64], add: bool) {
    match (r, c) {
        (3, 3) => block_apply_rc::<3, 3>(m, x, y, add),
        (2, 3) => block_apply_rc::<2, 3>(m, x, y, add),
        (3, 2) => block_apply_rc::<3, 2>(m, x, y, add),
        (6, 6) => block_apply_rc::<6, 6>(m, x, y, add),
        (4, 6) => block_apply_rc::<4, 6>(m, x, y, add),
        (6, 4) => block_apply_rc::<6, 4>(m, x, y, add),
        (9, 9) => block_apply_rc::<9, 9>(m, x, y, add),
        (6, 9) => block_apply_rc::<6, 9>(m, x, y, add),
        (9, 6) => block_apply_rc::<9, 6>(m, x, y, add),
        _ => unreachable!("robots have 3n states and 2n inputs with n in 1..=3"),
    }
}

#[inline(always)]
fn block_apply_rc<const R: usize, const C: usize>(m: &BlockRows, x: &[f64], y: &mut [f64], add: bool) {
    let rows = m.first.len() - 1;
    for i in 0..rows {
        let mut acc = [0.0; R];
        if add {
            acc.copy_from_slice(&y[i * R..(i + 1) * R]);
        }
        for b in m.first[i]..m.first[i + 1] {
            let j = m.cols[b];
            let blk = &m.data[b * R * C..(b + 1) * R * C];
            let xj = &x[j * C..(j + 1) * C];
            for c in 0..C {
                let xc = xj[c];
                let col = &blk[c * R..(c + 1) * R];
                for r in 0..R {
                    acc[r] = col[r].mul_add(xc, acc[r]);
                }
            }
        }
        y[i * R..(i + 1) * R].copy_from_slice(&acc);
    }
}
