//! The two sequential loops of a rollout, vectorised explicitly with `pulp` (AVX-512,
//! AVX2+FMA, or scalar, chosen once per call at run time).
//!
//! Both loops are a chain of matrix-vector products with one small dense matrix that
//! stays in L1; everything else in a rollout is batched into GEMMs by the caller. The
//! matrix is stored column-major with its rows padded to a multiple of [`TILE`] (see
//! [`PaddedMat`]), so that each tile of `TILE` rows is accumulated in registers over
//! all columns, in two interleaved sets (even and odd columns) to hide FMA latency.

use pulp::{Arch, Simd, WithSimd};

/// Rows per block: four 8-lane AVX-512 registers. Narrower SIMD splits a block into
/// sub-tiles of four of its own registers.
pub const TILE: usize = 32;

/// An `n x n` matrix cut into blocks of [`TILE`] rows: `blocks[t * n + j]` holds rows
/// `t*TILE .. (t+1)*TILE` of column j, zero-padded past row n. Fixed-size blocks let
/// the kernel run without bounds checks.
#[derive(Clone, Debug, PartialEq)]
pub struct PaddedMat {
    pub n: usize,
    pub blocks: Vec<Tile>,
}

/// [`TILE`] rows of one column, on a cache-line boundary, so that no vector load of the
/// matrix straddles two lines. (A `Vec<[f64; 32]>` is only 16-byte aligned; where the
/// allocator placed it 48 bytes off a line, the Table I forward recursion took 217
/// instead of 153 µs.)
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct Tile(pub [f64; TILE]);

impl PaddedMat {
    /// The zero matrix.
    pub fn zeros(n: usize) -> Self {
        PaddedMat {
            n,
            blocks: vec![Tile([0.0; TILE]); n.div_ceil(TILE) * n],
        }
    }

    /// Copies a column-major `n x n` matrix in (`transpose` stores its transpose).
    pub fn load(&mut self, m: &[f64], transpose: bool) {
        let n = self.n;
        assert_eq!(m.len(), n * n, "PaddedMat::load: expected an n x n matrix");
        for j in 0..n {
            for i in 0..n {
                let v = if transpose { m[j + i * n] } else { m[i + j * n] };
                self.blocks[(i / TILE) * n + j].0[i % TILE] = v;
            }
        }
    }
}

/// Registers per accumulator set: a sub-tile is `ACC * lanes` rows.
const ACC: usize = 4;

/// `y = M x`, or `y += M x` when `accumulate`, for `n` rows. Each tile of rows is
/// written only after all of it is computed, and reads only its own rows of `y`.
///
/// The last sub-tile of the matrix takes only the registers its rows fill: at `n = 18`
/// on AVX2 (4 lanes, 16-row sub-tiles) the rows 16 and 17 take one register where a
/// whole sub-tile would take four for 14 rows of padding, 90 instead of 144 FMAs a
/// step; at `n = 27` 189 instead of 216.
#[inline(always)]
fn tile_matvec<S: Simd>(simd: S, m: &PaddedMat, x: &[f64], accumulate: bool, y: &mut [f64]) {
    let n = m.n;
    let x = &x[..n];
    let sub = ACC * S::F64_LANES;
    for (t, cols) in m.blocks.chunks_exact(n).enumerate() {
        for s0 in (0..TILE).step_by(sub) {
            let r0 = t * TILE + s0;
            if r0 >= n {
                break;
            }
            let rows = sub.min(n - r0);
            match rows.div_ceil(S::F64_LANES) {
                1 => sub_tile::<S, 1>(simd, cols, x, s0, accumulate, &mut y[r0..r0 + rows]),
                2 => sub_tile::<S, 2>(simd, cols, x, s0, accumulate, &mut y[r0..r0 + rows]),
                3 => sub_tile::<S, 3>(simd, cols, x, s0, accumulate, &mut y[r0..r0 + rows]),
                _ => sub_tile::<S, ACC>(simd, cols, x, s0, accumulate, &mut y[r0..r0 + rows]),
            }
        }
    }
}

/// Rows `s0 .. s0 + y.len()` of one tile of `M x` (`cols`: the tile's columns) into `y`
/// (`+=` when `accumulate`), in `V` registers (`y.len() <= V * lanes`).
#[inline(always)]
fn sub_tile<S: Simd, const V: usize>(simd: S, cols: &[Tile], x: &[f64], s0: usize, accumulate: bool, y: &mut [f64]) {
    let zero = simd.splat_f64s(0.0);
    let width = V * S::F64_LANES;
    // Four interleaved accumulator sets (columns j mod 4) keep four independent
    // FMA chains per register.
    let mut acc = [[zero; V]; 4];
    let part = |blk: &Tile| -> [S::f64s; V] {
        let (v, _) = S::as_simd_f64s(&blk.0[s0..s0 + width]);
        core::array::from_fn(|i| v[i])
    };
    let mut quads = cols.chunks_exact(4);
    let mut xs = x.chunks_exact(4);
    for (qc, qx) in (&mut quads).zip(&mut xs) {
        for q in 0..4 {
            let (c, xq) = (part(&qc[q]), simd.splat_f64s(qx[q]));
            for v in 0..V {
                acc[q][v] = simd.mul_add_f64s(c[v], xq, acc[q][v]);
            }
        }
    }
    for (q, (c, &xj)) in quads.remainder().iter().zip(xs.remainder()).enumerate() {
        let (c, xj) = (part(c), simd.splat_f64s(xj));
        for v in 0..V {
            acc[q][v] = simd.mul_add_f64s(c[v], xj, acc[q][v]);
        }
    }
    let res: [S::f64s; V] =
        core::array::from_fn(|v| simd.add_f64s(simd.add_f64s(acc[0][v], acc[1][v]), simd.add_f64s(acc[2][v], acc[3][v])));
    // Whole vectors go straight into y, the last partial one by a masked load and
    // store (a copy loop there compiled to a memcpy call per step).
    let rows = y.len();
    let lanes = S::F64_LANES;
    let full = rows / lanes;
    {
        let (yv, _) = S::as_mut_simd_f64s(&mut y[..full * lanes]);
        for (yi, ri) in yv.iter_mut().zip(&res) {
            *yi = if accumulate { simd.add_f64s(*yi, *ri) } else { *ri };
        }
    }
    if full * lanes < rows {
        let tail = &mut y[full * lanes..rows];
        let v = if accumulate {
            simd.add_f64s(simd.partial_load_f64s(tail), res[full])
        } else {
            res[full]
        };
        simd.partial_store_f64s(tail, v);
    }
}

/// Steps between divergence checks. A state inside the bound grows by at most
/// `|M|^CHECK_EVERY` before the next check, far from overflow for any gain a solver
/// tries, and NaN or infinity, once there, stay until the check sees them.
const CHECK_EVERY: usize = 32;

/// True when every entry is finite and at most `limit` in magnitude.
#[inline(always)]
pub fn within(col: &[f64], limit: f64) -> bool {
    // `v.abs() <= limit` is false for NaN too.
    col.iter().all(|v| v.abs() <= limit)
}

/// `DRIVEN`: `e_{k+1} += M e_k` (driven system) instead of `e_{k+1} = M e_k`.
struct Forward<'a, const DRIVEN: bool> {
    m: &'a PaddedMat,
    e: &'a mut [f64],
    steps: usize,
    limit: f64,
}

impl<const DRIVEN: bool> WithSimd for Forward<'_, DRIVEN> {
    type Output = Option<usize>;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Option<usize> {
        let n = self.m.n;
        let mut checked = 0;
        for k in 0..self.steps {
            let (done, rest) = self.e.split_at_mut((k + 1) * n);
            tile_matvec(simd, self.m, &done[k * n..], DRIVEN, &mut rest[..n]);
            if (k + 1) % CHECK_EVERY == 0 || k + 1 == self.steps {
                // Check the newest column; if it is out of bounds, find the first one
                // since the last check that is.
                if !within(&self.e[(k + 1) * n..(k + 2) * n], self.limit) {
                    let block = &self.e[(checked + 1) * n..(k + 2) * n];
                    let first = block.chunks_exact(n).position(|c| !within(c, self.limit)).unwrap_or(k - checked);
                    return Some(checked + 1 + first);
                }
                checked = k + 1;
            }
        }
        None
    }
}

struct Adjoint<'a> {
    mt: &'a PaddedMat,
    l: &'a mut [f64],
    steps: usize,
}

impl WithSimd for Adjoint<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let n = self.mt.n;
        for k in (0..self.steps).rev() {
            let (head, tail) = self.l.split_at_mut((k + 1) * n);
            tile_matvec(simd, self.mt, &tail[..n], true, &mut head[k * n..]);
        }
    }
}

/// Forward recursion `e[k+1] = M e[k]`, k = 0..steps-1, on column-major `e` (`n` x
/// `steps + 1`). Column 0 must hold the initial value.
///
/// Returns the first step at which some `|e[k+1]_i|` exceeds `limit` (or is not
/// finite); the remaining columns are then left unspecified.
pub fn propagate_forward(m: &PaddedMat, e: &mut [f64], steps: usize, limit: f64) -> Option<usize> {
    assert!(e.len() >= m.n * (steps + 1), "propagate_forward: buffer too short");
    Arch::new().dispatch(Forward::<false> { m, e, steps, limit })
}

/// `e_{k+1} += M e_k` for k = 0..steps: the driven recursion `e_{k+1} = M e_k + b_k`
/// when column k+1 of `e` holds `b_k` on entry. Same divergence test as
/// [`propagate_forward`].
pub fn propagate_driven(m: &PaddedMat, e: &mut [f64], steps: usize, limit: f64) -> Option<usize> {
    assert!(e.len() >= m.n * (steps + 1), "propagate_driven: buffer too short");
    Arch::new().dispatch(Forward::<true> { m, e, steps, limit })
}

/// Backward recursion `l[k] = l[k] + Mt l[k+1]`, k = steps-1 down to 0, on column-major
/// `l` (`n` x `steps + 1`) that holds the per-step sources on entry; `mt` is the
/// transpose of the closed-loop matrix.
pub fn propagate_adjoint(mt: &PaddedMat, l: &mut [f64], steps: usize) {
    assert!(l.len() >= mt.n * (steps + 1), "propagate_adjoint: buffer too short");
    Arch::new().dispatch(Adjoint { mt, l, steps })
}

/// `x[:, k] = e[:, k] + offset` for every column of the column-major `x`, `e`.
pub fn add_to_columns(x: &mut [f64], e: &[f64], offset: &[f64]) {
    assert_eq!(x.len(), e.len(), "add_to_columns: shapes differ");
    Arch::new().dispatch(AddColumns { x, e, offset })
}

struct AddColumns<'a> {
    x: &'a mut [f64],
    e: &'a [f64],
    offset: &'a [f64],
}

impl WithSimd for AddColumns<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, _simd: S) {
        // Plain loops, compiled here with the CPU's vector extensions.
        let n = self.offset.len();
        for (x, e) in self.x.chunks_exact_mut(n).zip(self.e.chunks_exact(n)) {
            for ((xi, ei), oi) in x.iter_mut().zip(e).zip(self.offset) {
                *xi = ei + oi;
            }
        }
    }
}

struct WeightedSquares<'a> {
    overwrite: bool,
    d: &'a [f64],
    r: &'a [f64],
    values: &'a [f64],
    weights: &'a [f64],
    scale: f64,
    grad: Option<&'a mut [f64]>,
}

impl WithSimd for WeightedSquares<'_> {
    type Output = f64;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> f64 {
        let n = self.d.len();
        let (d, d_rest) = S::as_simd_f64s(self.d);
        let (r, r_rest) = S::as_simd_f64s(self.r);
        // The last partial vector by masked loads and stores; its lanes past n are zero in
        // d, so they add nothing.
        let (dt, rt) = (simd.partial_load_f64s(d_rest), simd.partial_load_f64s(r_rest));
        let tail = !d_rest.is_empty();
        let mut grad = self.grad;
        // One vector of partial sums over all columns, reduced once at the end.
        let mut total = simd.splat_f64s(0.0);
        for (k, (v, &w)) in self.values.chunks_exact(n).zip(self.weights).enumerate() {
            let (vs, v_rest) = S::as_simd_f64s(v);
            let mut acc = simd.splat_f64s(0.0);
            match grad.as_deref_mut() {
                None => {
                    for ((vi, ri), di) in vs.iter().zip(r).zip(d) {
                        let e = simd.sub_f64s(*vi, *ri);
                        acc = simd.mul_add_f64s(simd.mul_f64s(*di, e), e, acc);
                    }
                    if tail {
                        let e = simd.sub_f64s(simd.partial_load_f64s(v_rest), rt);
                        acc = simd.mul_add_f64s(simd.mul_f64s(dt, e), e, acc);
                    }
                }
                Some(g) => {
                    let cv = simd.splat_f64s(2.0 * self.scale * w);
                    let (gs, g_rest) = S::as_mut_simd_f64s(&mut g[k * n..(k + 1) * n]);
                    let update = |gi: S::f64s, we: S::f64s| {
                        if self.overwrite {
                            simd.mul_f64s(cv, we)
                        } else {
                            simd.mul_add_f64s(cv, we, gi)
                        }
                    };
                    for (((vi, ri), di), gi) in vs.iter().zip(r).zip(d).zip(gs.iter_mut()) {
                        let e = simd.sub_f64s(*vi, *ri);
                        let we = simd.mul_f64s(*di, e);
                        acc = simd.mul_add_f64s(we, e, acc);
                        *gi = update(*gi, we);
                    }
                    if tail {
                        let e = simd.sub_f64s(simd.partial_load_f64s(v_rest), rt);
                        let we = simd.mul_f64s(dt, e);
                        acc = simd.mul_add_f64s(we, e, acc);
                        let old = if self.overwrite { we } else { simd.partial_load_f64s(g_rest) };
                        simd.partial_store_f64s(g_rest, update(old, we));
                    }
                }
            }
            total = simd.mul_add_f64s(simd.splat_f64s(w), acc, total);
        }
        simd.reduce_sum_f64s(total)
    }
}

/// `sum_k w_k (v_k - r)^T diag(d) (v_k - r)` over the columns `v_k` of `values`
/// (`n x m`, n = `d.len()`), and with `grad` (same shape) adds `scale w_k 2 diag(d)
/// (v_k - r)` to its column k: the diagonal quadratic cost terms over a whole horizon,
/// SIMD across the state (AVX-512 or AVX2 where the CPU has them).
pub fn weighted_squares(d: &[f64], r: &[f64], values: &[f64], weights: &[f64], scale: f64, grad: Option<&mut [f64]>) -> f64 {
    weighted_squares_into(d, r, values, weights, scale, grad, false)
}

/// [`weighted_squares`] that, with `overwrite`, writes the gradient instead of adding it
/// (every entry of `grad` is written).
pub fn weighted_squares_into(
    d: &[f64],
    r: &[f64],
    values: &[f64],
    weights: &[f64],
    scale: f64,
    grad: Option<&mut [f64]>,
    overwrite: bool,
) -> f64 {
    assert_eq!(d.len(), r.len(), "weighted_squares: weight and reference lengths");
    assert_eq!(values.len(), d.len() * weights.len(), "weighted_squares: values shape");
    if let Some(g) = grad.as_deref() {
        assert_eq!(g.len(), values.len(), "weighted_squares: gradient shape");
    }
    Arch::new().dispatch(WeightedSquares {
        overwrite,
        d,
        r,
        values,
        weights,
        scale,
        grad,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_squares_match_naive_loops() {
        for n in [1, 3, 8, 18, 27, 33] {
            let m = 5;
            let d: Vec<f64> = (0..n).map(|i| 0.5 + i as f64 * 0.1).collect();
            let r: Vec<f64> = (0..n).map(|i| (i % 3) as f64 - 1.0).collect();
            let v: Vec<f64> = (0..n * m).map(|i| ((i * 7) % 11) as f64 * 0.3 - 1.2).collect();
            let w: Vec<f64> = (0..m).map(|k| 0.5 + k as f64).collect();
            let mut g = vec![1.0; n * m];
            let got = weighted_squares(&d, &r, &v, &w, 0.7, Some(&mut g));
            let mut want = 0.0;
            for k in 0..m {
                for i in 0..n {
                    let e = v[k * n + i] - r[i];
                    want += w[k] * d[i] * e * e;
                    let gi = 1.0 + 0.7 * w[k] * 2.0 * d[i] * e;
                    assert!(
                        (g[k * n + i] - gi).abs() < 1e-12,
                        "n = {n}, k = {k}, i = {i}: {} vs {gi}",
                        g[k * n + i]
                    );
                }
            }
            assert!((got - want).abs() < 1e-12 * want.abs().max(1.0), "n = {n}: {got} vs {want}");
            assert!((weighted_squares(&d, &r, &v, &w, 0.7, None) - want).abs() < 1e-12 * want.abs().max(1.0));
        }
    }

    fn check(n: usize, steps: usize) {
        let m: Vec<f64> = (0..n * n).map(|i| ((i * 7 % 11) as f64 - 5.0) * 0.3 / n as f64).collect();
        let mut pm = PaddedMat::zeros(n);
        pm.load(&m, false);
        let mut e = vec![0.0; n * (steps + 1)];
        for i in 0..n {
            e[i] = i as f64 - 2.0;
        }
        assert_eq!(propagate_forward(&pm, &mut e, steps, 1e10), None);
        let mut want = e[..n].to_vec();
        for k in 0..steps {
            let next: Vec<f64> = (0..n).map(|i| (0..n).map(|j| m[i + j * n] * want[j]).sum()).collect();
            for i in 0..n {
                assert!((e[(k + 1) * n + i] - next[i]).abs() < 1e-12 * (1.0 + next[i].abs()), "n = {n}");
            }
            want = next;
        }
        let mut pt = PaddedMat::zeros(n);
        pt.load(&m, true);
        let src: Vec<f64> = (0..n * (steps + 1)).map(|i| (i % 3) as f64).collect();
        let mut l = src.clone();
        propagate_adjoint(&pt, &mut l, steps);
        let mut next = src[steps * n..].to_vec();
        for k in (0..steps).rev() {
            let cur: Vec<f64> = (0..n)
                .map(|i| src[k * n + i] + (0..n).map(|j| m[j + i * n] * next[j]).sum::<f64>())
                .collect();
            for i in 0..n {
                assert!((l[k * n + i] - cur[i]).abs() < 1e-12 * (1.0 + cur[i].abs()), "n = {n}");
            }
            next = cur;
        }
    }

    #[test]
    fn forward_and_adjoint_match_naive_loops() {
        for n in [1, 2, 5, 9, 13, 18, 27, 32, 33, 45, 70] {
            check(n, 9);
        }
    }

    #[test]
    fn driven_recursion_matches_naive_loops() {
        for n in [3, 27, 33] {
            let m: Vec<f64> = (0..n * n).map(|i| ((i * 5 % 7) as f64 - 3.0) * 0.2 / n as f64).collect();
            let mut pm = PaddedMat::zeros(n);
            pm.load(&m, false);
            let steps = 6;
            let b: Vec<f64> = (0..n * (steps + 1)).map(|i| ((i % 4) as f64) - 1.5).collect();
            let mut e = b.clone();
            assert_eq!(propagate_driven(&pm, &mut e, steps, f64::INFINITY), None);
            let mut want = b[..n].to_vec();
            for k in 0..steps {
                want = (0..n)
                    .map(|i| b[(k + 1) * n + i] + (0..n).map(|j| m[i + j * n] * want[j]).sum::<f64>())
                    .collect();
                for i in 0..n {
                    assert!((e[(k + 1) * n + i] - want[i]).abs() < 1e-12 * (1.0 + want[i].abs()));
                }
            }
        }
    }

    #[test]
    fn forward_flags_divergence() {
        let mut m = PaddedMat::zeros(1);
        m.load(&[2.0], false);
        let mut e = vec![0.0; 200];
        e[0] = 1.0;
        assert_eq!(propagate_forward(&m, &mut e, 199, 1e10), Some(34));
        e[0] = f64::NAN;
        assert_eq!(propagate_forward(&m, &mut e, 199, 1e10), Some(1));
    }
}
