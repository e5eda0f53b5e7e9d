//! The closed-loop passes of a large plant in blocks of time, as GEMMs.
//!
//! Both recursions of a rollout (`e_{k+1} = A e_k` forwards, `lambda_k = s_k + A'
//! lambda_{k+1}` backwards, `A = A_cl`) are chains of matrix-vector products. Once `A`
//! no longer fits in L1 (`nx >= 64`: 64 x 64 doubles are the 32 KiB of a core's L1d),
//! every step streams the whole matrix from L2 for `nx^2` multiply-adds, and the chain
//! runs at the L2 bandwidth: 8 to 9 GMAC/s at `nx = 100` here, against 20 to 22 GMAC/s
//! for faer's GEMM of the same matrix with 60 to 250 columns. Cutting the grid into
//! `n_b` blocks of [`BLOCK`] steps (`k = i b + j`, `0 <= j < b`) turns both chains into
//! `b` GEMMs with `n_b` columns, plus two short chains of `n_b` steps over the block
//! boundaries:
//!
//! ```text
//! forward:  e_{(i+1) b} = A^b e_{i b}                       (n_b steps, boundaries)
//!           e_{i b + j} = A e_{i b + j - 1},  j = 1..b-1     (one GEMM per j, all i)
//! backward: mu_{i b + j} = s_{i b + j} + A' mu_{i b + j + 1},  mu_{(i+1) b} = 0
//!                                                            (one GEMM per j, all i)
//!           lambda_{i b} = mu_{i b} + (A^b)' lambda_{(i+1) b}  (n_b steps, boundaries)
//!           lambda_{i b + j} = mu_{i b + j} + (A')^{b-j} lambda_{(i+1) b}
//! ```
//!
//! The last line is never formed: the gain gradient needs the adjoint only as
//! `Bd' lambda_{k+1}`, and `Bd' (A')^m = (A^m Bd)'`, so the correction of every interior
//! step of every block is one GEMM of the stacked `(A^m Bd)'`, `m = 1..b-1`, with the
//! boundary adjoints. The grid points past the last whole block take the ordinary
//! chains. After [`Blocked::adjoint`] the adjoint buffer holds `lambda` at the block
//! boundaries and the tail, and the block-local `mu` elsewhere; the input adjoints
//! `v_k = gu_k + Bd' lambda_{k+1}` are exact.
//!
//! The states agree with the sequential chain to round-off, not to the bit (the
//! products are summed in another order), which is why the path starts at
//! [`BLOCKED_MIN_STATES`], above every bundled paper problem. A gain whose `A^b` has an
//! entry past [`crate::rollout::lq::DIVERGENCE`] keeps the sequential chains, and a
//! blocked forward pass that leaves the divergence bound anywhere is redone
//! sequentially, so the diverged step is the sequential chain's.

use super::lq::DIVERGENCE;
use crate::linalg::{gemm, propagate_adjoint, propagate_forward, within, ColMat, PaddedMat};
use faer::{MatMut, MatRef};

/// Steps per block. On the 100-state, 10-input benchmark (T/h = 4000, identity
/// weights) cost and gradient took 7.4 ms with 16, 6.6 ms with 32 and 10.3 ms with 64
/// (medians of `cargo bench --bench evaluation -- lti_nx100`): shorter blocks pay more
/// boundary steps, longer ones more products `A^m Bd` and narrower GEMMs. A power of two,
/// so that `A^b` takes `log2 b` squarings.
pub const BLOCK: usize = 32;

/// Fewest states for the blocked passes: below, `A` fits in L1 and the chain of
/// matrix-vector products is as fast as the GEMMs.
pub const BLOCKED_MIN_STATES: usize = 64;

/// Fewest whole blocks for the blocked passes (fewer do not repay the powers).
const MIN_BLOCKS: usize = 4;

/// Fewest steps per state. The powers cost about `(log2 b) nx^3 + b nx^2 nu`
/// multiply-adds per gain, and the GEMMs save about half the time of the `2 N nx^2` of
/// the chains (8-9 against 20-22 GMAC/s), so they repay only when `N` is a few times
/// `nx`.
const MIN_STEPS_PER_STATE: usize = 4;

/// True when a plant of `nx` states over `steps` steps runs the blocked passes.
pub fn eligible(nx: usize, steps: usize) -> bool {
    nx >= BLOCKED_MIN_STATES && steps / BLOCK >= MIN_BLOCKS && steps >= MIN_STEPS_PER_STATE * nx
}

/// Numbers the blocked passes keep for such a plant (0 when it is not eligible).
pub fn buffer_len(nx: usize, nu: usize, steps: usize) -> usize {
    if eligible(nx, steps) {
        2 * nx.div_ceil(crate::linalg::TILE) * crate::linalg::TILE * nx + 2 * nx * nx + (BLOCK - 1) * nu * nx + nx * (steps / BLOCK + 1)
    } else {
        0
    }
}

/// The per-gain data and boundary buffers of the blocked passes.
#[derive(Clone, Debug)]
pub struct Blocked {
    /// Whole blocks `n_b = floor(N / b)`.
    blocks: usize,
    /// `A^b` and its transpose, tiled for the boundary chains.
    power: PaddedMat,
    power_t: PaddedMat,
    /// `[A^{b-1} Bd, A^{b-2} Bd, ..., A Bd]` (`nx x (b-1) nu`).
    driven: ColMat,
    /// Boundary states or adjoints (`nx x (n_b + 1)`).
    bound: Vec<f64>,
    /// Scratch for the powers of `A`.
    scratch: [ColMat; 2],
    /// False when the loaded gain keeps the sequential chains.
    pub active: bool,
}

impl Blocked {
    /// Buffers for a plant of `nx` states and `nu` inputs over `steps` steps, or `None`
    /// when the plant is too small or the horizon too short for blocks.
    pub fn for_size(nx: usize, nu: usize, steps: usize) -> Option<Self> {
        let blocks = steps / BLOCK;
        eligible(nx, steps).then(|| Blocked {
            blocks,
            power: PaddedMat::zeros(nx),
            power_t: PaddedMat::zeros(nx),
            driven: ColMat::zeros(nx, (BLOCK - 1) * nu),
            bound: vec![0.0; nx * (blocks + 1)],
            scratch: [ColMat::zeros(nx, nx), ColMat::zeros(nx, nx)],
            active: false,
        })
    }

    /// Loads the closed loop `acl` (`A`) of a new gain on the plant input matrix `bd`:
    /// `A^b` by squaring and the products `A^m Bd`. Leaves the path inactive when `A^b`
    /// is not finite or has an entry past the divergence bound.
    pub fn load(&mut self, acl: &ColMat, bd: &ColMat) {
        debug_assert!(BLOCK.is_power_of_two());
        let nu = bd.cols;
        let [p, q] = &mut self.scratch;
        p.data.copy_from_slice(&acl.data);
        for _ in 0..BLOCK.trailing_zeros() {
            gemm(q.view_mut(), false, p.view(), p.view(), 1.0);
            std::mem::swap(p, q);
        }
        self.active = p.data.iter().all(|v| v.abs() <= DIVERGENCE);
        if !self.active {
            return;
        }
        self.power.load(&p.data, false);
        self.power_t.load(&p.data, true);
        // Column block r holds A^{b-1-r} Bd: block b-2 is A Bd, each block to its left
        // is A times the block to its right.
        let (nx, last) = (acl.rows, BLOCK - 2);
        let mut d = self.driven.view_mut();
        gemm(d.as_mut().subcols_mut(last * nu, nu), false, acl.view(), bd.view(), 1.0);
        for r in (0..last).rev() {
            let (left, right) = d.as_mut().split_at_col_mut((r + 1) * nu);
            gemm(left.subcols_mut(r * nu, nu), false, acl.view(), right.as_ref().subcols(0, nu), 1.0);
        }
        debug_assert_eq!(self.driven.rows, nx);
    }

    /// Whole blocks of the grid.
    fn covered(&self) -> usize {
        self.blocks * BLOCK
    }

    /// The forward recursion `e_{k+1} = A e_k` for `k < steps` on the column-major `e`
    /// (`nx x (steps + 1)`, column 0 the initial value), with `a_tiled` the tiled `A` for
    /// the tail. Returns the first step whose state leaves `limit`, as the sequential
    /// [`propagate_forward`] does.
    pub fn forward(&mut self, acl: &ColMat, a_tiled: &PaddedMat, e: &mut [f64], steps: usize, limit: f64) -> Option<usize> {
        let nx = acl.rows;
        let (nb, covered) = (self.blocks, self.covered());
        self.bound[..nx].copy_from_slice(&e[..nx]);
        let stray = propagate_forward(&self.power, &mut self.bound, nb, limit).is_some();
        if !stray {
            for i in 1..=nb {
                e[i * BLOCK * nx..(i * BLOCK + 1) * nx].copy_from_slice(&self.bound[i * nx..(i + 1) * nx]);
            }
            let mut view = MatMut::from_column_major_slice_mut(&mut e[..covered * nx], BLOCK * nx, nb);
            for j in 1..BLOCK {
                let (before, from_j) = view.as_mut().split_at_row_mut(j * nx);
                gemm(
                    from_j.subrows_mut(0, nx),
                    false,
                    acl.view(),
                    before.as_ref().subrows((j - 1) * nx, nx),
                    1.0,
                );
            }
            let tail = propagate_forward(a_tiled, &mut e[covered * nx..], steps - covered, limit).is_some();
            if !tail && e[nx..(steps + 1) * nx].chunks_exact(nx).all(|c| within(c, limit)) {
                return None;
            }
        }
        propagate_forward(a_tiled, e, steps, limit)
    }

    /// The backward recursion on `l` (`nx x (steps + 1)`, the sources `s_k` on entry,
    /// `at_tiled` the tiled `A'` for the tail), and then `gu_k += Bd' lambda_{k+1}` for
    /// `k < steps` on `gu` (`nu x (steps + 1)`).
    pub fn adjoint(&mut self, acl: &ColMat, at_tiled: &PaddedMat, bd: &ColMat, l: &mut [f64], gu: &mut [f64], steps: usize) {
        let (nx, nu) = (acl.rows, bd.cols);
        let (nb, covered) = (self.blocks, self.covered());
        propagate_adjoint(at_tiled, &mut l[covered * nx..(steps + 1) * nx], steps - covered);
        {
            // mu, block by block from the zero terminal value.
            let mut view = MatMut::from_column_major_slice_mut(&mut l[..covered * nx], BLOCK * nx, nb);
            for j in (0..BLOCK - 1).rev() {
                let (to_j, after) = view.as_mut().split_at_row_mut((j + 1) * nx);
                gemm(
                    to_j.subrows_mut(j * nx, nx),
                    true,
                    acl.view().transpose(),
                    after.as_ref().subrows(0, nx),
                    1.0,
                );
            }
        }
        // The boundaries, and lambda back in their columns.
        for i in 0..=nb {
            self.bound[i * nx..(i + 1) * nx].copy_from_slice(&l[i * BLOCK * nx..(i * BLOCK + 1) * nx]);
        }
        propagate_adjoint(&self.power_t, &mut self.bound, nb);
        for i in 0..nb {
            l[i * BLOCK * nx..(i * BLOCK + 1) * nx].copy_from_slice(&self.bound[i * nx..(i + 1) * nx]);
        }
        // gu_k += Bd' l_{k+1} for every k < N, then the interior corrections
        // (A^{b-1-r} Bd)' lambda_{(i+1) b} into gu_{i b + r}, r = 0..b-2.
        gemm(
            MatMut::from_column_major_slice_mut(&mut gu[..steps * nu], nu, steps),
            true,
            bd.view().transpose(),
            MatRef::from_column_major_slice(&l[nx..(steps + 1) * nx], nx, steps),
            1.0,
        );
        let mut gview = MatMut::from_column_major_slice_mut(&mut gu[..covered * nu], BLOCK * nu, nb);
        gemm(
            gview.as_mut().subrows_mut(0, (BLOCK - 1) * nu),
            true,
            self.driven.view().transpose(),
            MatRef::from_column_major_slice(&self.bound[nx..], nx, nb),
            1.0,
        );
    }
}
