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

use super::{Rollout, Workspace};
use crate::cost::{Curvature, Horizon, Stage, Tangent};
use crate::linalg::{add_to_columns, columns, columns_mut, gemm, propagate_adjoint, propagate_driven, ColMat};

/// Buffers of one Hessian-vector product (tangent states and inputs, the stage
/// Hessian products, the absolute states and inputs the stage Hessians are taken at).
#[derive(Clone, Debug)]
pub struct TangentWorkspace {
    de: Vec<f64>,
    dv: Vec<f64>,
    hx: Vec<f64>,
    hu: Vec<f64>,
    x: Vec<f64>,
    u: Vec<f64>,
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
        assert!(!ws.structured_active, "hessian_product needs the dense base pass");
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        let m = n + 1;
        let e = columns(&ws.e, nx, 0, m);
        // dv = -dK E, then de_{k+1} = A_cl de_k + Bd dv_k (de_0 = 0), then dv -= K dE.
        gemm(columns_mut(&mut tw.dv, nu, 0, m), false, direction.view(), e, -1.0);
        tw.de[..nx].fill(0.0);
        if n > 0 {
            gemm(
                columns_mut(&mut tw.de, nx, 1, n),
                false,
                self.plant.bd.view(),
                columns(&tw.dv, nu, 0, n),
                1.0,
            );
            let _ = propagate_driven(&ws.acl_tiled, &mut tw.de, n, f64::INFINITY);
        }
        gemm(
            columns_mut(&mut tw.dv, nu, 0, m),
            true,
            gain.view(),
            columns(&tw.de, nx, 0, m),
            -1.0,
        );

        self.stage_products(ws, tw, curvature);

        // Tangent adjoint: sources hx - K' hu (- dK' W), then the recursion with A_cl'.
        gemm(
            columns_mut(&mut tw.hx, nx, 0, m),
            true,
            gain.view().transpose(),
            columns(&tw.hu, nu, 0, m),
            -1.0,
        );
        let exact = curvature == Curvature::Exact;
        if exact {
            gemm(
                columns_mut(&mut tw.hx, nx, 0, m),
                true,
                direction.view().transpose(),
                columns(&ws.gu, nu, 0, m),
                -1.0,
            );
        }
        self.tangent_adjoint(ws, tw);
        // H dK = -(dW E' + W dE').
        gemm(out.view_mut(), true, columns(&tw.hu, nu, 0, m), e.transpose(), -weight);
        if exact {
            gemm(
                out.view_mut(),
                true,
                columns(&ws.gu, nu, 0, m),
                columns(&tw.de, nx, 0, m).transpose(),
                -weight,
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

    /// `(hx_k, hu_k) = c_k H_k (de_k, dv_k)` into `tw.hx`, `tw.hu` (overwritten), for
    /// the tangent `tw.de`, `tw.dv`: every running term's stage Hessian (or its
    /// Gauss-Newton part) at the base pass's absolute states and inputs, the terminal
    /// terms' at N.
    fn stage_products(&self, ws: &Workspace, tw: &mut TangentWorkspace, curvature: Curvature) {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        let m = n + 1;
        add_to_columns(&mut tw.x, &ws.e, &self.goal);
        tw.u.copy_from_slice(&ws.u);
        self.add_input_offset(&mut tw.u);
        tw.hx.fill(0.0);
        tw.hu.fill(0.0);
        let horizon = Horizon {
            nx,
            nu,
            first: 0,
            states: &tw.x,
            inputs: &tw.u,
            weights: &ws.quadrature,
        };
        let tangent = Tangent {
            states: &tw.de,
            inputs: &tw.dv,
        };
        let end = n * nx..m * nx;
        for entry in self.costs.entries() {
            match entry.stage {
                Stage::Running => entry
                    .term
                    .accumulate_hessian(&horizon, &tangent, curvature, entry.weight, &mut tw.hx, &mut tw.hu),
                Stage::Terminal => entry.term.hessian_product(
                    &tw.x[end.clone()],
                    &[],
                    &tw.de[end.clone()],
                    &[],
                    curvature,
                    entry.weight,
                    &mut tw.hx[end.clone()],
                    &mut [],
                ),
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
        self.stage_products(ws, tw, curvature);
        self.tangent_adjoint(ws, tw);
        out.copy_from_slice(&tw.hu);
    }
}
