//! Hessian-vector products of the closed-loop cost `J_h(K)` by forward-over-adjoint
//! (and of the open-loop `J_h(u)`, [`Rollout::open_loop_hessian_product`], which needs
//! only the stage Hessians: its dynamics are linear in the inputs).
//!
//! Differentiate the rollout and its adjoint (see the module docs of [`super`]) along a
//! gain direction `dK`. With `v_k = -K e_k` and the adjoint outputs `lambda_k`,
//! `w_k = gu_k + Bd' lambda_{k+1}` (`w_N = gu_N`) of the base pass:
//!
//! ```text
//! de_0 = 0,  dv_k = -dK e_k - K de_k,  de_{k+1} = A_cl de_k - Bd dK e_k
//! (hx_k, hu_k) = c_k H_k (de_k, dv_k)             (stage Hessians, terminal at N)
//! dlambda_k = hx_k - K' hu_k - dK' w_k + A_cl' dlambda_{k+1}   (dlambda_{N+1} = 0)
//! dw_k = hu_k + Bd' dlambda_{k+1}
//! H dK = -sum_k (dw_k e_k' + w_k de_k')
//! ```
//!
//! The Gauss-Newton product drops the two terms that come from the bilinear `K e_k`
//! (`-dK' w_k` and `-w_k de_k'`) and uses the stage Gauss-Newton Hessians: it is
//! `Jr' Jr dK` for the residual map `K -> r(e_k(K), v_k(K))`, positive semidefinite.
//! Both passes reuse the rollout's kernels: the tangent recursion is the driven forward
//! recursion with `A_cl`, the tangent adjoint the adjoint recursion with `A_cl'`, and
//! every other step is a GEMM over the horizon.

use super::reduction::Reduction;
use super::{Rollout, Workspace};
use crate::cost::{Curvature, Horizon, Stage, Tangent};
use crate::linalg::{add_to_columns, columns, columns_mut, gemm, propagate_adjoint, propagate_driven, ColMat, PaddedMat};
use std::cell::RefCell;
use std::sync::atomic::{AtomicBool, Ordering};

/// The coordinates one product runs on: every state and input of the rollout, or those
/// of a [`Reduction`] (the base pass's matrices restricted to them).
struct Space<'a> {
    nx: usize,
    nu: usize,
    /// `E` and `W` on these coordinates.
    e: &'a [f64],
    gu: &'a [f64],
    bd: &'a ColMat,
    gain: &'a ColMat,
    direction: &'a ColMat,
    acl: &'a PaddedMat,
    aclt: &'a PaddedMat,
    reduction: Option<&'a Reduction>,
    /// Set when a stage product leaves the reduction's coordinates.
    escaped: AtomicBool,
}

impl<'a> Space<'a> {
    /// Every state and input of `r`, at the base pass in `ws`.
    fn full(r: &'a Rollout, ws: &'a Workspace, gain: &'a ColMat, direction: &'a ColMat) -> Self {
        Space {
            nx: r.nx(),
            nu: r.nu(),
            e: &ws.e,
            gu: &ws.gu,
            bd: &r.plant.bd,
            gain,
            direction,
            acl: &ws.acl_tiled,
            aclt: &ws.aclt_tiled,
            reduction: None,
            escaped: AtomicBool::new(false),
        }
    }

    /// The coordinates of `red`, `direction` restricted to them.
    fn reduced(red: &'a Reduction, direction: &'a ColMat) -> Self {
        Space {
            nx: red.states.len(),
            nu: red.inputs.len(),
            e: &red.e,
            gu: &red.w,
            bd: &red.bd,
            gain: &red.gain,
            direction,
            acl: &red.acl_tiled,
            aclt: &red.aclt_tiled,
            reduction: Some(red),
            escaped: AtomicBool::new(false),
        }
    }
}

thread_local! {
    /// Stage products of a reduced product run on all coordinates: the tangent states
    /// and inputs expanded into these (`de`, `dv`, `hx`, `hu` of one piece).
    static EXPANDED: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
}

/// Writes the columns of `src` (rows `keep`, in order) into `dst` (rows `keep` and
/// `rest` of each column), zeros in rows `rest`.
fn expand(src: &[f64], keep: &[usize], rest: &[usize], dst: &mut [f64]) {
    let (t, full) = (keep.len(), keep.len() + rest.len());
    for (d, s) in dst.chunks_exact_mut(full).zip(src.chunks_exact(t.max(1))) {
        for (&i, &v) in keep.iter().zip(s) {
            d[i] = v;
        }
        for &i in rest {
            d[i] = 0.0;
        }
    }
}

/// Gathers rows `keep` of the columns of `src` (rows `keep` and `rest`) into `dst`;
/// false when a row of `rest` holds a non-zero somewhere.
fn contract(src: &[f64], keep: &[usize], rest: &[usize], dst: &mut [f64]) -> bool {
    let (t, full) = (keep.len(), keep.len() + rest.len());
    let mut stray = false;
    for (s, d) in src.chunks_exact(full).zip(dst.chunks_exact_mut(t.max(1))) {
        for (o, &i) in d.iter_mut().zip(keep) {
            *o = s[i];
        }
        for &i in rest {
            stray |= s[i] != 0.0;
        }
    }
    !stray
}

/// Buffers of one Hessian-vector product (tangent states and inputs, the stage
/// Hessian products, the absolute states and inputs the stage Hessians are taken at).
#[derive(Clone, Debug)]
pub struct TangentWorkspace {
    pub(super) de: Vec<f64>,
    pub(super) dv: Vec<f64>,
    pub(super) hx: Vec<f64>,
    pub(super) hu: Vec<f64>,
    pub(super) x: Vec<f64>,
    pub(super) u: Vec<f64>,
}

/// Where a product cuts the horizon's grid points `0..m` (see
/// [`Rollout::hessian_product_split`]): `A` takes [`PIECE_A`] of them and `B1`
/// [`PIECE_B1`], when the horizon has at least [`SPLIT_FROM`] points, else one piece.
/// The cut depends on `m` only, so a product's bits do not depend on how many threads
/// run it.
fn split_columns(m: usize) -> (usize, usize) {
    if m >= SPLIT_FROM {
        let a = (PIECE_A * m as f64).round() as usize;
        (a, a + (PIECE_B1 * m as f64).round() as usize)
    } else {
        (m, m)
    }
}

/// Horizons shorter than this run a product in one piece (not tuned: at IV-C's 27
/// states such a product takes about 0.1 ms on one thread, where each of the six
/// hand-overs between the threads, some microseconds, would be a visible share).
const SPLIT_FROM: usize = 256;

/// The pieces' shares, chosen so that both threads finish each stage together. Measured
/// on IV-C (2001 points, one product on one thread, timers around each stage, ms):
/// sources 0.124, forward
/// recursion 0.130, adjoint sources 0.342, adjoint recursion 0.127, outputs 0.061.
/// Stage 1 is even when `A (sources + forward) = (1 - A) sources`, `A = 0.33`; stage 3
/// when `B2 (adjoint sources + adjoint) = B1 adjoint sources`, `B1 = 0.387`.
const PIECE_A: f64 = 0.33;
/// See [`PIECE_A`].
const PIECE_B1: f64 = 0.387;

/// `a` and `b`, on two threads (rayon's pool) when `parallel`, else one after the other.
fn both(parallel: bool, a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
    if parallel {
        rayon::join(a, b);
    } else {
        a();
        b();
    }
}

impl Rollout {
    /// Buffers sized for [`Rollout::hessian_product`].
    pub fn tangent_workspace(&self) -> TangentWorkspace {
        let (nx, nu, m) = (self.nx(), self.nu(), self.steps + 1);
        TangentWorkspace {
            de: vec![0.0; nx * m],
            dv: vec![0.0; nu * m],
            hx: vec![0.0; nx * m],
            hu: vec![0.0; nu * m],
            x: vec![0.0; nx * m],
            u: vec![0.0; nu * m],
        }
    }

    /// The name of a cost term without second derivatives, if any (such a cost has no
    /// Hessian-vector product).
    pub fn first_order_only(&self) -> Option<&str> {
        self.costs
            .entries()
            .iter()
            .find(|e| !e.term.second_order())
            .map(|e| e.name.as_str())
    }

    /// Adds `weight * H dK` to `out` (`nu x nx`), H the Hessian of `J_h` from one start
    /// with respect to the state gain (or its Gauss-Newton model), at the gain of the
    /// base pass that `ws` holds: [`Rollout::load_gain`] and then [`Rollout::run`] with
    /// a gradient, from the same start, must have run on `ws` (the dense path, not the
    /// structured one), and the run must not have diverged.
    #[allow(clippy::too_many_arguments)]
    pub fn hessian_product(
        &self,
        gain: &ColMat,
        direction: &ColMat,
        ws: &Workspace,
        tw: &mut TangentWorkspace,
        curvature: Curvature,
        out: &mut ColMat,
        weight: f64,
    ) {
        let (a, b) = split_columns(self.steps + 1);
        self.hessian_product_split(gain, direction, ws, tw, curvature, out, weight, (a, b));
    }

    /// [`Rollout::hessian_product`] with the horizon's grid points cut into the pieces
    /// `A = 0..a`, `B1 = a..b`, `B2 = b..m` (`1 <= a < b < m`; any other pair runs the
    /// product in one piece, on one thread), any cut giving the same product (a test).
    /// Two threads share the pieces so that each of the two sequential recursions runs
    /// beside work the other thread can do:
    ///
    /// ```text
    /// 1. sources(A), forward(A)           | sources(B1 B2)
    /// 2. forward(B1 B2)                   | adjoint sources(A)
    /// 3. adjoint sources(B2), adjoint(B2) | adjoint sources(B1)
    /// 4. adjoint(B1 A)                    | outputs(B2)
    /// 5. outputs(A)                       | outputs(B1)
    /// 6. H dK, first half of its columns  | second half
    /// ```
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn hessian_product_split(
        &self,
        gain: &ColMat,
        direction: &ColMat,
        ws: &Workspace,
        tw: &mut TangentWorkspace,
        curvature: Curvature,
        out: &mut ColMat,
        weight: f64,
        cut: (usize, usize),
    ) {
        self.product_in(&Space::full(self, ws, gain, direction), ws, tw, curvature, out, weight, cut);
    }

    /// [`Rollout::hessian_product`] on the coordinates of `reduction` when it holds (the
    /// direction is zero outside them, and so are the stage products: see
    /// [`Reduction`]), else on all of them; the same product either way, up to
    /// the order of summation. `reduction` must be [`Rollout::reduction`] of `gain` and
    /// `ws`. True when the product ran on the reduced coordinates.
    #[allow(clippy::too_many_arguments)]
    pub fn hessian_product_reduced(
        &self,
        gain: &ColMat,
        direction: &ColMat,
        ws: &Workspace,
        reduction: Option<&Reduction>,
        tw: &mut TangentWorkspace,
        curvature: Curvature,
        out: &mut ColMat,
        weight: f64,
    ) -> bool {
        if let Some(red) = reduction.filter(|r| r.holds(direction)) {
            let dk = red.restrict(direction);
            let mut part = ColMat::zeros(red.inputs.len(), red.states.len());
            let sp = Space::reduced(red, &dk);
            self.product_in(&sp, ws, tw, curvature, &mut part, weight, split_columns(self.steps + 1));
            if !sp.escaped.load(Ordering::Relaxed) {
                red.add_into(&part, out);
                return true;
            }
        }
        self.hessian_product(gain, direction, ws, tw, curvature, out, weight);
        false
    }

    /// The product of [`Rollout::hessian_product_split`] on the coordinates `sp`.
    #[allow(clippy::too_many_arguments)]
    fn product_in(
        &self,
        sp: &Space<'_>,
        ws: &Workspace,
        tw: &mut TangentWorkspace,
        curvature: Curvature,
        out: &mut ColMat,
        weight: f64,
        (a, b): (usize, usize),
    ) {
        assert!(!ws.structured_active, "hessian_product needs the dense base pass");
        let (nx, nu, n) = (sp.nx, sp.nu, self.steps);
        // The absolute states and inputs stay on every coordinate.
        let (fx, fu) = (self.nx(), self.nu());
        let m = n + 1;
        let split = 1 <= a && a < b && b < m;
        let (a, b) = if split { (a, b) } else { (m, m) };
        let exact = curvature == Curvature::Exact;
        let TangentWorkspace { de, dv, hx, hu, x, u } = tw;
        // 1. dv = -dK E and the recursion's sources Bd dv_k; the tangent recursion
        // de_{k+1} = A_cl de_k + Bd dv_k (de_0 = 0) through A.
        {
            let (dv_a, dv_b) = dv.split_at_mut(nu * a);
            let (de_a, de_b) = de.split_at_mut(nx * (a + 1).min(m));
            both(
                split,
                || {
                    self.tangent_sources(sp, 0, a, dv_a, de_a);
                    if a.min(n) > 0 {
                        let _ = propagate_driven(sp.acl, de_a, a.min(n), f64::INFINITY);
                    }
                },
                || self.tangent_sources(sp, a, m, dv_b, de_b),
            );
        }
        if !split {
            self.adjoint_sources(sp, ws, curvature, 0, m, de, dv, hx, hu, x, u);
            propagate_adjoint(sp.aclt, hx, n);
            self.adjoint_outputs(sp, &hx[nx.min(hx.len())..], 0, m, hu);
        } else {
            // 2. The tangent recursion through B1 and B2 | dv -= K dE, the stage Hessians
            // and the tangent adjoint's sources hx - K' hu (- dK' W) on A.
            {
                let (de_l, de_r) = de.split_at_mut(nx * a);
                let (dv_a, _) = dv.split_at_mut(nu * a);
                let (hx_a, _) = hx.split_at_mut(nx * a);
                let (hu_a, _) = hu.split_at_mut(nu * a);
                let (x_a, _) = x.split_at_mut(fx * a);
                let (u_a, _) = u.split_at_mut(fu * a);
                both(
                    true,
                    || {
                        let _ = propagate_driven(sp.acl, de_r, n - a, f64::INFINITY);
                    },
                    || self.adjoint_sources(sp, ws, curvature, 0, a, de_l, dv_a, hx_a, hu_a, x_a, u_a),
                );
            }
            // 3. The adjoint sources on B2, then the tangent adjoint dlambda_k = hx_k +
            // A_cl' dlambda_{k+1} through B2 | the adjoint sources on B1.
            {
                let de = &*de;
                let (dv_1, dv_2) = dv[nu * a..].split_at_mut(nu * (b - a));
                let (hx_1, hx_2) = hx[nx * a..].split_at_mut(nx * (b - a));
                let (hu_1, hu_2) = hu[nu * a..].split_at_mut(nu * (b - a));
                let (x_1, x_2) = x[fx * a..fx * m].split_at_mut(fx * (b - a));
                let (u_1, u_2) = u[fu * a..fu * m].split_at_mut(fu * (b - a));
                both(
                    true,
                    || {
                        self.adjoint_sources(sp, ws, curvature, b, m, &de[nx * b..], dv_2, hx_2, hu_2, x_2, u_2);
                        propagate_adjoint(sp.aclt, hx_2, n - b);
                    },
                    || self.adjoint_sources(sp, ws, curvature, a, b, &de[nx * a..nx * b], dv_1, hx_1, hu_1, x_1, u_1),
                );
            }
            // 4. The tangent adjoint through B1 and A | dw_k = hu_k + Bd' dlambda_{k+1} on B2.
            {
                let (hx_l, hx_r) = hx.split_at_mut(nx * (b + 1));
                let (_, hu_2) = hu.split_at_mut(nu * b);
                both(
                    true,
                    || propagate_adjoint(sp.aclt, hx_l, b),
                    || self.adjoint_outputs(sp, hx_r, b, m, hu_2),
                );
            }
            // 5. dw on A | on B1.
            {
                let hx = &*hx;
                let (hu_a, rest) = hu.split_at_mut(nu * a);
                let hu_1 = &mut rest[..nu * (b - a)];
                both(
                    true,
                    || self.adjoint_outputs(sp, &hx[nx..], 0, a, hu_a),
                    || self.adjoint_outputs(sp, &hx[nx * (a + 1)..], a, b, hu_1),
                );
            }
        }
        // 6. H dK = -(dW E' + W dE'), by halves of its columns (each entry sums over the
        // whole horizon in one product).
        let e = columns(sp.e, nx, 0, m);
        let (hu, de) = (columns(hu, nu, 0, m), columns(de, nx, 0, m));
        let gu = columns(sp.gu, nu, 0, m);
        let j = nx / 2;
        let (out_a, out_b) = out.data.split_at_mut(nu * j);
        let reduce = |out: &mut [f64], j0: usize, j1: usize| {
            gemm(
                columns_mut(out, nu, 0, j1 - j0),
                true,
                hu,
                e.transpose().subcols(j0, j1 - j0),
                -weight,
            );
            if exact {
                gemm(
                    columns_mut(out, nu, 0, j1 - j0),
                    true,
                    gu,
                    de.transpose().subcols(j0, j1 - j0),
                    -weight,
                );
            }
        };
        both(split && j > 0, || reduce(out_a, 0, j), || reduce(out_b, j, nx));
    }

    /// Columns `c0..c1` of `dv = -dK E` into `dv` (those columns) and of the tangent
    /// recursion's sources `Bd dv_k` into `de`'s columns `k + 1` (`de` holds columns
    /// `0..=c1` when `c0 = 0`, with column 0 set to 0, else `c0 + 1..`).
    fn tangent_sources(&self, sp: &Space<'_>, c0: usize, c1: usize, dv: &mut [f64], de: &mut [f64]) {
        let (nx, nu, n) = (sp.nx, sp.nu, self.steps);
        if c1 <= c0 {
            return;
        }
        let e = columns(sp.e, nx, c0, c1 - c0);
        gemm(columns_mut(dv, nu, 0, c1 - c0), false, sp.direction.view(), e, -1.0);
        let (target, first) = if c0 == 0 {
            de[..nx].fill(0.0);
            (&mut de[nx..], 0)
        } else {
            (de, 0)
        };
        let k = c1.min(n).saturating_sub(c0);
        if k > 0 {
            gemm(columns_mut(target, nx, first, k), false, sp.bd.view(), columns(dv, nu, 0, k), 1.0);
        }
    }

    /// Columns `c0..c1` (`de`, `dv`, `hx`, `hu`, `x`, `u` hold those columns):
    /// `dv -= K dE`, the stage Hessian products, then `hx -= K' hu` (and `dK' W` for the
    /// exact product).
    #[allow(clippy::too_many_arguments)]
    fn adjoint_sources(
        &self,
        sp: &Space<'_>,
        ws: &Workspace,
        curvature: Curvature,
        c0: usize,
        c1: usize,
        de: &[f64],
        dv: &mut [f64],
        hx: &mut [f64],
        hu: &mut [f64],
        x: &mut [f64],
        u: &mut [f64],
    ) {
        let (nx, nu) = (sp.nx, sp.nu);
        let cols = c1.saturating_sub(c0);
        if cols == 0 {
            return;
        }
        let de = &de[..cols * nx];
        gemm(columns_mut(dv, nu, 0, cols), true, sp.gain.view(), columns(de, nx, 0, cols), -1.0);
        let (x, u) = (&mut x[..cols * self.nx()], &mut u[..cols * self.nu()]);
        match sp.reduction {
            None => self.stage_products(
                ws,
                c0,
                c1,
                de,
                &dv[..cols * nu],
                &mut hx[..cols * nx],
                &mut hu[..cols * nu],
                x,
                u,
                curvature,
            ),
            Some(red) => {
                let (fx, fu) = (self.nx(), self.nu());
                let clean = EXPANDED.with(|buf| {
                    let mut buf = buf.borrow_mut();
                    buf.resize(2 * cols * (fx + fu), 0.0);
                    let (fde, rest) = buf.split_at_mut(cols * fx);
                    let (fdv, rest) = rest.split_at_mut(cols * fu);
                    let (fhx, fhu) = rest.split_at_mut(cols * fx);
                    expand(de, &red.states, &red.other_states, fde);
                    expand(&dv[..cols * nu], &red.inputs, &red.other_inputs, fdv);
                    self.stage_products(ws, c0, c1, fde, fdv, fhx, fhu, x, u, curvature);
                    contract(fhx, &red.states, &red.other_states, &mut hx[..cols * nx])
                        & contract(fhu, &red.inputs, &red.other_inputs, &mut hu[..cols * nu])
                });
                if !clean {
                    sp.escaped.store(true, Ordering::Relaxed);
                }
            }
        }
        gemm(
            columns_mut(hx, nx, 0, cols),
            true,
            sp.gain.view().transpose(),
            columns(hu, nu, 0, cols),
            -1.0,
        );
        if curvature == Curvature::Exact {
            gemm(
                columns_mut(hx, nx, 0, cols),
                true,
                sp.direction.view().transpose(),
                columns(sp.gu, nu, c0, cols),
                -1.0,
            );
        }
    }

    /// Columns `c0..c1` of `hu` (which holds those columns): `hu_k += Bd' dlambda_{k+1}`
    /// for `k < N` (`next` holds the tangent adjoint from column `c0 + 1` on).
    fn adjoint_outputs(&self, sp: &Space<'_>, next: &[f64], c0: usize, c1: usize, hu: &mut [f64]) {
        let (nx, nu, n) = (sp.nx, sp.nu, self.steps);
        let k = c1.min(n).saturating_sub(c0);
        if k > 0 {
            gemm(
                columns_mut(hu, nu, 0, k),
                true,
                sp.bd.view().transpose(),
                columns(next, nx, 0, k),
                1.0,
            );
        }
    }

    /// The tangent adjoint on the sources in `tw.hx`: `dlambda_k = hx_k + A' dlambda_{k+1}`
    /// in place (`A` the base pass's closed loop, `Ad` for the open loop), then
    /// `hu_k += Bd' dlambda_{k+1}` for k < N.
    fn tangent_adjoint(&self, ws: &Workspace, tw: &mut TangentWorkspace) {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        propagate_adjoint(&ws.aclt_tiled, &mut tw.hx, n);
        if n > 0 {
            gemm(
                columns_mut(&mut tw.hu, nu, 0, n),
                true,
                self.plant.bd.view().transpose(),
                columns(&tw.hx, nx, 1, n),
                1.0,
            );
        }
    }

    /// `(hx_k, hu_k) = c_k H_k (de_k, dv_k)` for the grid points `c0..c1` into `hx`, `hu`
    /// (overwritten; every buffer holds those columns only): every running term's stage
    /// Hessian (or its Gauss-Newton part) at the base pass's absolute states and inputs
    /// (written into `x`, `u`), the terminal terms' at N when the piece ends there.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn stage_products(
        &self,
        ws: &Workspace,
        c0: usize,
        c1: usize,
        de: &[f64],
        dv: &[f64],
        hx: &mut [f64],
        hu: &mut [f64],
        x: &mut [f64],
        u: &mut [f64],
        curvature: Curvature,
    ) {
        let (nx, nu, m) = (self.nx(), self.nu(), self.steps + 1);
        add_to_columns(x, &ws.e[c0 * nx..c1 * nx], &self.goal);
        u.copy_from_slice(&ws.u[c0 * nu..c1 * nu]);
        self.add_input_offset(u);
        hx.fill(0.0);
        hu.fill(0.0);
        let horizon = Horizon {
            nx,
            nu,
            first: c0,
            states: x,
            inputs: u,
            weights: &ws.quadrature[c0..c1],
        };
        let tangent = Tangent { states: de, inputs: dv };
        let end = (c1 - c0 - 1) * nx..(c1 - c0) * nx;
        for entry in self.costs.entries() {
            match entry.stage {
                Stage::Running => entry.term.accumulate_hessian(&horizon, &tangent, curvature, entry.weight, hx, hu),
                Stage::Terminal if c1 == m => entry.term.hessian_product(
                    &x[end.clone()],
                    &[],
                    &de[end.clone()],
                    &[],
                    curvature,
                    entry.weight,
                    &mut hx[end.clone()],
                    &mut [],
                ),
                Stage::Terminal => {}
            }
        }
    }

    /// Writes `H dv` into `out` (`nu x (steps+1)`), H the Hessian of the open-loop `J_h`
    /// with respect to the input sequence (or its Gauss-Newton model), at the inputs of
    /// the base pass that `ws` holds ([`Rollout::run_open_loop`] from the start, with or
    /// without a gradient; it must not have diverged). The dynamics are linear in the
    /// inputs, so only the stage Hessians carry curvature:
    ///
    /// ```text
    /// de_0 = 0,  de_{k+1} = Ad de_k + Bd dv_k
    /// (hx_k, hu_k) = c_k H_k (de_k, dv_k)             (stage Hessians, terminal at N)
    /// dlambda_k = hx_k + Ad' dlambda_{k+1}            (dlambda_{N+1} = 0)
    /// (H dv)_k = hu_k + Bd' dlambda_{k+1}             ((H dv)_N = hu_N)
    /// ```
    ///
    /// With the stage Gauss-Newton Hessians this is exactly `Jr' Jr dv` of the residual
    /// map `u -> r(x_k(u), u_k)`.
    pub fn open_loop_hessian_product(
        &self,
        direction: &[f64],
        ws: &Workspace,
        tw: &mut TangentWorkspace,
        curvature: Curvature,
        out: &mut [f64],
    ) {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        assert_eq!(direction.len(), nu * (n + 1), "input direction shape");
        assert_eq!(out.len(), nu * (n + 1), "product shape");
        tw.dv.copy_from_slice(direction);
        tw.de.fill(0.0);
        if n > 0 {
            gemm(
                columns_mut(&mut tw.de, nx, 1, n),
                false,
                self.plant.bd.view(),
                columns(&tw.dv, nu, 0, n),
                1.0,
            );
            // ws.acl_tiled holds Ad after an open-loop pass.
            let _ = propagate_driven(&ws.acl_tiled, &mut tw.de, n, f64::INFINITY);
        }
        let m = n + 1;
        self.stage_products(ws, 0, m, &tw.de, &tw.dv, &mut tw.hx, &mut tw.hu, &mut tw.x, &mut tw.u, curvature);
        self.tangent_adjoint(ws, tw);
        out.copy_from_slice(&tw.hu);
    }
}
