//! The rollout and its adjoint through any [`Dynamics`]: a nonlinear plant, stepped
//! one grid point at a time, with the Jacobians of each step kept for the adjoint.
//!
//! The grid, the cost terms, the goal `x_e` and the equilibrium input `u_e` are the
//! rollout's own (so `J_h` is the same sum, [`Rollout::cost_of`]'s); only the step
//! `x_{k+1} = F(x_k, u_k)` differs from the LTI passes, which batch the constant
//! Jacobians over the horizon and stay the fast path for LTI plants. With `e_k = x_k -
//! x_e`, `v_k = u_k - u_e`, the stage gradients `gx_k = c_k dl/dx`, `gu_k = c_k dl/du`
//! (terminal terms at N) and `F_x`, `F_u` at step k:
//!
//! ```text
//! static feedback v_k = -K e_k:
//!   w_N = gu_N,  lambda_N = gx_N - K' w_N
//!   w_k = gu_k + F_u' lambda_{k+1},  lambda_k = gx_k - K' w_k + F_x' lambda_{k+1}
//!   dJ/dK = -sum_k w_k e_k'
//! open loop (inputs v_k free):
//!   lambda_N = gx_N,  lambda_k = gx_k + F_x' lambda_{k+1}
//!   dJ/dv_k = gu_k + F_u' lambda_{k+1}   (gu_N at N)
//! open loop in Riccati coordinates (v_k = C_k w_k - K_k e_k, w_k free):
//!   g_k = gu_k + F_u' lambda_{k+1},  lambda_k = gx_k - K_k' g_k + F_x' lambda_{k+1}
//!   dJ/dw_k = C_k' g_k
//! ```
//!
//! For `F(x, u) = Ad x + Bd u` these are the LTI passes' equations (a test checks the
//! two paths against each other).

use super::{Evaluation, RiccatiCoordinates, Rollout, TangentWorkspace, Workspace, DIVERGENCE_FACTOR};
use crate::cost::Curvature;
use crate::error::{Error, Result};
use crate::linalg::{matvec_add, matvec_t_add, ColMat};
use crate::model::Dynamics;

/// The Jacobians `F_x`, `F_u` of every step of the last pass through a [`Dynamics`]
/// (`nx x nx` and `nx x nu` per step), and the per-step buffers.
#[derive(Clone, Debug)]
pub struct Linearisation {
    fx: Vec<f64>,
    fu: Vec<f64>,
    x: Vec<f64>,
    u: Vec<f64>,
    next: Vec<f64>,
}

impl Linearisation {
    /// `F_x` of step k (column-major `nx x nx`), of the last pass with Jacobians.
    pub fn state_jacobian(&self, k: usize) -> &[f64] {
        let nx = self.x.len();
        &self.fx[k * nx * nx..(k + 1) * nx * nx]
    }

    /// `F_u` of step k (column-major `nx x nu`).
    pub fn input_jacobian(&self, k: usize) -> &[f64] {
        let (nx, nu) = (self.x.len(), self.u.len());
        &self.fu[k * nx * nu..(k + 1) * nx * nu]
    }

    /// The backward sweep of every adjoint of the module docs, in place: `lam` holds the
    /// state sources `s_k` (`nx x (steps+1)`), `w` the input sources `r_k` (`nu x
    /// (steps+1)`); afterwards `w_k = r_k + F_u' lam_{k+1}` (`w_N = r_N`) and `lam_k =
    /// s_k - K' w_k + F_x' lam_{k+1}` (without the `K` term for the open loop, `gain =
    /// None`).
    fn sweep_back(&self, gain: Option<&ColMat>, lam: &mut [f64], w: &mut [f64]) {
        self.sweep_back_with(|_| gain.map(|g| g.data.as_slice()), lam, w)
    }

    /// [`Linearisation::sweep_back`] with the gain of each grid point, `K_k` (`nu x nx`)
    /// or none: the adjoint of a time-varying feedback law.
    fn sweep_back_with<'g>(&self, gain: impl Fn(usize) -> Option<&'g [f64]>, lam: &mut [f64], w: &mut [f64]) {
        let (nx, nu) = (self.x.len(), self.u.len());
        let n = lam.len() / nx - 1;
        for k in (0..=n).rev() {
            let (now, later) = lam[k * nx..].split_at_mut(nx);
            let wk = &mut w[k * nu..(k + 1) * nu];
            if k < n {
                let next = &later[..nx];
                matvec_t_add(wk, self.input_jacobian(k), next, 1.0);
                matvec_t_add(now, self.state_jacobian(k), next, 1.0);
            }
            if let Some(g) = gain(k) {
                matvec_t_add(now, g, wk, -1.0);
            }
        }
    }

    /// `(x, u) = (x_e + e, u_e + v)` of one step into the per-step buffers.
    fn load_point(&mut self, r: &Rollout, e: &[f64], v: &[f64]) {
        for ((x, e), g) in self.x.iter_mut().zip(e).zip(&r.goal) {
            *x = e + g;
        }
        self.u.copy_from_slice(v);
        if let Some(ue) = &r.input_offset {
            self.u.iter_mut().zip(ue).for_each(|(a, b)| *a += b);
        }
    }
}

/// `out -= weight sum_k w_k e_k'` (`out` `nu x nx`, `w` and `e` the columns of every
/// grid point), last point first: the gain gradient of a feedback adjoint.
fn subtract_outer(out: &mut ColMat, w: &[f64], e: &[f64], weight: f64) {
    let (nu, nx) = (out.rows, out.cols);
    for k in (0..e.len() / nx).rev() {
        let wk = &w[k * nu..(k + 1) * nu];
        for (j, ej) in e[k * nx..(k + 1) * nx].iter().enumerate() {
            let col = &mut out.data[j * nu..(j + 1) * nu];
            col.iter_mut().zip(wk).for_each(|(o, wi)| *o -= weight * wi * ej);
        }
    }
}

/// Source name of the errors of [`Rollout::check_dynamics`].
pub const DYNAMICS: &str = "dynamics";

impl Rollout {
    /// `Ok` when `dynamics` has this rollout's states, inputs and grid step.
    pub fn check_dynamics(&self, dynamics: &dyn Dynamics) -> Result<()> {
        if (dynamics.nx(), dynamics.nu()) != (self.nx(), self.nu()) {
            return Err(Error::invalid(
                DYNAMICS,
                "size",
                format!(
                    "expected {} states and {} inputs (the problem's), found {} and {}",
                    self.nx(),
                    self.nu(),
                    dynamics.nx(),
                    dynamics.nu()
                ),
            ));
        }
        let h = dynamics.step_length();
        if !(h.is_finite() && (h - self.plant.step).abs() <= 1e-12 * self.plant.step) {
            return Err(Error::invalid(
                DYNAMICS,
                "step_length",
                format!("expected the problem's grid step {}, found {h}", self.plant.step),
            ));
        }
        Ok(())
    }

    /// Buffers of the per-step Jacobians, sized for this rollout (`nx (nx + nu)` numbers
    /// per step).
    pub fn linearisation(&self) -> Linearisation {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        Linearisation {
            fx: vec![0.0; nx * nx * n],
            fu: vec![0.0; nx * nu * n],
            ..self.step_buffers()
        }
    }

    /// The per-step buffers alone (no Jacobians: for [`Rollout::step_through`]).
    pub(super) fn step_buffers(&self) -> Linearisation {
        let (nx, nu) = (self.nx(), self.nu());
        Linearisation {
            fx: Vec::new(),
            fu: Vec::new(),
            x: vec![0.0; nx],
            u: vec![0.0; nu],
            next: vec![0.0; nx],
        }
    }

    /// Simulates from `x0` through `dynamics`, the input deviation of step k written by
    /// `input(k, e_k, v_k)`, into `ws`'s errors and inputs (and with `jacobians` the
    /// steps' Jacobians into `lin`); the step at which the state left the bound (or
    /// became non-finite), if it did.
    fn pass_through(
        &self,
        dynamics: &dyn Dynamics,
        x0: &[f64],
        ws: &mut Workspace,
        lin: &mut Linearisation,
        jacobians: bool,
        mut input: impl FnMut(usize, &[f64], &mut [f64]),
    ) -> Option<usize> {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        let limit = DIVERGENCE_FACTOR * self.set_initial_error(x0, ws);
        for k in 0..=n {
            let (e_now, e_rest) = ws.e[k * nx..].split_at_mut(nx);
            let v = &mut ws.u[k * nu..(k + 1) * nu];
            input(k, e_now, v);
            if k == n {
                break;
            }
            lin.load_point(self, e_now, v);
            if jacobians {
                let fx = &mut lin.fx[k * nx * nx..(k + 1) * nx * nx];
                let fu = &mut lin.fu[k * nx * nu..(k + 1) * nx * nu];
                dynamics.linearise(&lin.x, &lin.u, &mut lin.next, fx, fu);
            } else {
                dynamics.step(&lin.x, &lin.u, &mut lin.next);
            }
            let e_next = &mut e_rest[..nx];
            let mut bad = false;
            for ((e, x), g) in e_next.iter_mut().zip(&lin.next).zip(&self.goal) {
                *e = x - g;
                bad |= !(e.abs() <= limit);
            }
            if bad {
                // The columns past the divergence are not the trajectory's: NaN.
                ws.e[(k + 2) * nx..].fill(f64::NAN);
                ws.u[(k + 1) * nu..].fill(f64::NAN);
                return Some(k + 1);
            }
        }
        None
    }

    /// `J_h` from `x0` under the state gain `gain` (`nu x nx`, `u_k = u_e - K e_k`) on
    /// the plant `dynamics` (checked by [`Rollout::check_dynamics`] beforehand). With
    /// `grad = Some((g, w))`, adds `w dJ/dK` to `g` (the adjoint of the module docs).
    pub fn run_feedback_through(
        &self,
        dynamics: &dyn Dynamics,
        gain: &ColMat,
        x0: &[f64],
        ws: &mut Workspace,
        lin: &mut Linearisation,
        grad: Option<(&mut ColMat, f64)>,
    ) -> Evaluation {
        assert_eq!((gain.rows, gain.cols), (self.nu(), self.nx()), "gain shape");
        let n = self.steps;
        let entries = self.costs.entries().len();
        let diverged = self.pass_through(dynamics, x0, ws, lin, grad.is_some(), |_, e, v| {
            v.fill(0.0);
            matvec_add(v, &gain.data, e, -1.0);
        });
        if let Some(k) = diverged {
            return Evaluation::diverged(entries, k);
        }
        let parts = self.cost_parts(ws, grad.is_some());
        if let Some((g, w)) = grad {
            lin.sweep_back(Some(gain), &mut ws.gx, &mut ws.gu);
            subtract_outer(g, &ws.gu, &ws.e, w);
        }
        Evaluation::of_parts(parts, None, n)
    }

    /// `J_h` of the input deviations `inputs` (`nu x (steps+1)`) from `x0` on the plant
    /// `dynamics`; with `grad` (same shape), overwrites it with dJ/dv.
    pub fn run_open_loop_through(
        &self,
        dynamics: &dyn Dynamics,
        inputs: &[f64],
        x0: &[f64],
        ws: &mut Workspace,
        lin: &mut Linearisation,
        grad: Option<&mut [f64]>,
    ) -> Evaluation {
        let parts = match self.open_loop_parts(dynamics, inputs, x0, ws, lin, grad.is_some()) {
            Ok(parts) => parts,
            Err(diverged) => return diverged,
        };
        if let Some(g) = grad {
            lin.sweep_back(None, &mut ws.gx, &mut ws.gu);
            g.copy_from_slice(&ws.gu);
        }
        Evaluation::of_parts(parts, None, self.steps)
    }

    /// `J_h` of the parameters `w` (`nu x (steps+1)`) in the Riccati coordinates `c` (of
    /// the linearisation, [`crate::problem::Problem::riccati_coordinates`]) from `x0` on the
    /// plant `dynamics`: the input deviations are `v_k = C_k w_k - K_k e_k`, `e_k` the
    /// plant's own errors, so the LQR gains of the linearisation hold the simulated
    /// trajectory near the equilibrium while `w` moves the inputs. With `grad`, overwrites
    /// it with dJ/dw, the adjoint of that time-varying loop:
    ///
    /// ```text
    /// g_k = gu_k + F_u' lambda_{k+1},  lambda_k = gx_k - K_k' g_k + F_x' lambda_{k+1},  dJ/dw_k = C_k' g_k
    /// ```
    ///
    /// For the LTI plant as a `Dynamics` it is [`Rollout::run_riccati`] (a test). The
    /// input deviations are left in `ws`.
    #[allow(clippy::too_many_arguments)]
    pub fn run_riccati_through(
        &self,
        dynamics: &dyn Dynamics,
        c: &RiccatiCoordinates,
        w: &[f64],
        x0: &[f64],
        ws: &mut Workspace,
        lin: &mut Linearisation,
        grad: Option<&mut [f64]>,
    ) -> Evaluation {
        assert!(c.fits(self), "Riccati coordinates of another problem");
        let nu = self.nu();
        assert_eq!(w.len(), nu * (self.steps + 1), "parameter shape");
        let diverged = self.pass_through(dynamics, x0, ws, lin, grad.is_some(), |k, e, v| {
            v.fill(0.0);
            matvec_add(v, c.scale(k), &w[k * nu..(k + 1) * nu], 1.0);
            if let Some(g) = c.gain_at(k) {
                matvec_add(v, g, e, -1.0);
            }
        });
        if let Some(k) = diverged {
            return Evaluation::diverged(self.costs.entries().len(), k);
        }
        let parts = self.cost_parts(ws, grad.is_some());
        if let Some(g) = grad {
            lin.sweep_back_with(|k| c.gain_at(k), &mut ws.gx, &mut ws.gu);
            for (k, out) in g.chunks_exact_mut(nu).enumerate() {
                out.fill(0.0);
                matvec_t_add(out, c.scale(k), &ws.gu[k * nu..(k + 1) * nu], 1.0);
            }
        }
        Evaluation::of_parts(parts, None, self.steps)
    }

    /// The parameters in the Riccati coordinates `c` of the input deviations `inputs`
    /// from `x0` on the plant `dynamics` (the inverse of [`Rollout::run_riccati_through`]:
    /// `w_k = C_k^-1 (v_k + K_k e_k)` along the plant's trajectory).
    pub fn riccati_params_through(&self, dynamics: &dyn Dynamics, c: &RiccatiCoordinates, inputs: &[f64], x0: &[f64]) -> Result<Vec<f64>> {
        if !c.fits(self) {
            return Err(Error::invalid(
                DYNAMICS,
                "coordinates",
                "expected the Riccati coordinates of this rollout's sizes and horizon",
            ));
        }
        let (mut ws, mut lin) = (self.workspace(), self.step_buffers());
        if let Err(diverged) = self.open_loop_parts(dynamics, inputs, x0, &mut ws, &mut lin, false) {
            return Err(Error::invalid(
                DYNAMICS,
                "inputs",
                format!(
                    "the initial inputs drive the plant out of bounds at step {}: no Riccati coordinates of them",
                    diverged.diverged_at.unwrap_or(0)
                ),
            ));
        }
        c.params_from(inputs, &ws.e)
    }

    /// The open-loop pass of `inputs` from `x0` through `dynamics` with the stage data of
    /// DDP kept: the errors and inputs in `ws` ([`Workspace::errors`]), the stage
    /// gradients ([`Workspace::stage_gradients`]) and every step's Jacobians in `lin`
    /// (as [`Rollout::open_loop_stages`] for the LTI plant).
    pub fn open_loop_stages_through(
        &self,
        dynamics: &dyn Dynamics,
        inputs: &[f64],
        x0: &[f64],
        ws: &mut Workspace,
        lin: &mut Linearisation,
    ) -> Evaluation {
        match self.open_loop_parts(dynamics, inputs, x0, ws, lin, true) {
            Ok(parts) => Evaluation::of_parts(parts, None, self.steps),
            Err(diverged) => diverged,
        }
    }

    /// The open-loop pass of `inputs` through `dynamics` and its cost parts; with
    /// `first_order`, the steps' Jacobians (in `lin`) and the stage gradients (in `ws`).
    /// `Err` holds the evaluation of a pass that diverged.
    #[allow(clippy::too_many_arguments)]
    fn open_loop_parts(
        &self,
        dynamics: &dyn Dynamics,
        inputs: &[f64],
        x0: &[f64],
        ws: &mut Workspace,
        lin: &mut Linearisation,
        first_order: bool,
    ) -> std::result::Result<Vec<f64>, Evaluation> {
        let nu = self.nu();
        assert_eq!(inputs.len(), nu * (self.steps + 1), "input sequence shape");
        let diverged = self.pass_through(dynamics, x0, ws, lin, first_order, |k, _, v| {
            v.copy_from_slice(&inputs[k * nu..(k + 1) * nu])
        });
        match diverged {
            Some(k) => Err(Evaluation::diverged(self.costs.entries().len(), k)),
            None => Ok(self.cost_parts(ws, first_order)),
        }
    }

    /// One step in deviations through `dynamics`: `next = F(x_e + e, u_e + v) - x_e`
    /// (`lin` lends its per-step buffers).
    pub fn step_through(&self, dynamics: &dyn Dynamics, e: &[f64], v: &[f64], next: &mut [f64], lin: &mut Linearisation) {
        lin.load_point(self, e, v);
        dynamics.step(&lin.x, &lin.u, next);
        next.iter_mut().zip(&self.goal).for_each(|(n, g)| *n -= g);
    }

    /// Adds `weight H dK` to `out` (`nu x nx`): `H` the Hessian of `J_h` from one start
    /// in the state gain on the plant `dynamics`, at the base pass that `ws` and `lin`
    /// hold ([`Rollout::run_feedback_through`] with a gradient, at `gain`, not
    /// diverged: `ws` then holds the states, the inputs and the adjoints `lambda_k`,
    /// `w_k`). With [`Curvature::Exact`] (the plant's second derivatives,
    /// [`Dynamics::second_order`], checked by the caller) it is the exact Hessian; with
    /// [`Curvature::GaussNewton`] the model `Jr' Jr`, the residuals' Jacobian `Jr` taken
    /// through the steps' Jacobians, which drops the plant's second derivatives and the
    /// bilinear `K e_k` terms (the starred ones), as [`Rollout::hessian_product`] does:
    ///
    /// ```text
    /// de_0 = 0,  dv_k = -dK e_k - K de_k,  de_{k+1} = F_x de_k + F_u dv_k
    /// (hx_k, hu_k) = c_k H_k (de_k, dv_k)           (stage Hessians, or Gauss-Newton's)
    ///   * + S_k(lambda_{k+1}) (de_k, dv_k)           (the plant's, k < N)
    ///   * hx_k -= dK' w_k
    /// dw_k = hu_k + F_u' dlambda_{k+1},  dlambda_k = hx_k - K' dw_k + F_x' dlambda_{k+1}
    /// H dK = -sum_k (dw_k e_k' + * w_k de_k')
    /// ```
    ///
    /// (`S_k(lambda) dz` is [`Dynamics::second_derivative_product`] at step k's point.)
    #[allow(clippy::too_many_arguments)]
    pub fn hessian_feedback_through(
        &self,
        dynamics: &dyn Dynamics,
        gain: &ColMat,
        direction: &ColMat,
        ws: &Workspace,
        lin: &Linearisation,
        tw: &mut TangentWorkspace,
        out: &mut ColMat,
        weight: f64,
        curvature: Curvature,
    ) {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        let TangentWorkspace { de, dv, hx, hu, x, u } = tw;
        de[..nx].fill(0.0);
        for k in 0..=n {
            let e = &ws.e[k * nx..(k + 1) * nx];
            let (de_now, de_rest) = de[k * nx..].split_at_mut(nx);
            let dvk = &mut dv[k * nu..(k + 1) * nu];
            dvk.fill(0.0);
            matvec_add(dvk, &direction.data, e, -1.0);
            matvec_add(dvk, &gain.data, de_now, -1.0);
            if k < n {
                let next = &mut de_rest[..nx];
                next.fill(0.0);
                matvec_add(next, lin.state_jacobian(k), de_now, 1.0);
                matvec_add(next, lin.input_jacobian(k), dvk, 1.0);
            }
        }
        self.stage_products(ws, 0, n + 1, de, dv, hx, hu, x, u, curvature);
        if curvature == Curvature::Exact {
            // The stage products left the absolute states and inputs in `x` and `u`.
            self.add_plant_curvature(dynamics, ws, de, dv, hx, hu, x, u);
            for k in 0..=n {
                let wk = &ws.gu[k * nu..(k + 1) * nu];
                matvec_t_add(&mut hx[k * nx..(k + 1) * nx], &direction.data, wk, -1.0);
            }
        }
        lin.sweep_back(Some(gain), hx, hu);
        subtract_outer(out, hu, &ws.e, weight);
        if curvature == Curvature::Exact {
            subtract_outer(out, &ws.gu, de, weight);
        }
    }

    /// Adds the plant's curvature `S_k(lambda_{k+1}) (de_k, dv_k)` of every step to
    /// `(hx_k, hu_k)`: `lambda` from the base pass's adjoint in `ws`, the absolute
    /// states and inputs in `x` and `u`.
    #[allow(clippy::too_many_arguments)]
    fn add_plant_curvature(
        &self,
        dynamics: &dyn Dynamics,
        ws: &Workspace,
        de: &[f64],
        dv: &[f64],
        hx: &mut [f64],
        hu: &mut [f64],
        x: &[f64],
        u: &[f64],
    ) {
        let (nx, nu) = (self.nx(), self.nu());
        for k in 0..self.steps {
            let (sx, su) = (k * nx..(k + 1) * nx, k * nu..(k + 1) * nu);
            dynamics.second_derivative_product(
                &x[sx.clone()],
                &u[su.clone()],
                &ws.gx[(k + 1) * nx..(k + 2) * nx],
                &de[sx.clone()],
                &dv[su.clone()],
                &mut hx[sx],
                &mut hu[su],
            );
        }
    }

    /// Writes `H dv` into `out` (`nu x (steps+1)`): `H` the Hessian of the open-loop
    /// `J_h` in the input deviations on the plant `dynamics`, at the base pass that `ws`
    /// and `lin` hold ([`Rollout::run_open_loop_through`] with a gradient: `ws` then
    /// holds the adjoints `lambda_k`). [`Curvature::Exact`] is the exact Hessian (the
    /// plant's second derivatives, checked by the caller), [`Curvature::GaussNewton`]
    /// the model `Jr' Jr` without the starred term:
    ///
    /// ```text
    /// de_0 = 0,  de_{k+1} = F_x de_k + F_u dv_k
    /// (hx_k, hu_k) = c_k H_k (de_k, dv_k)  * + S_k(lambda_{k+1}) (de_k, dv_k)
    /// dlambda_k = hx_k + F_x' dlambda_{k+1},  (H dv)_k = hu_k + F_u' dlambda_{k+1}
    /// ```
    #[allow(clippy::too_many_arguments)]
    pub fn hessian_open_loop_through(
        &self,
        dynamics: &dyn Dynamics,
        direction: &[f64],
        ws: &Workspace,
        lin: &Linearisation,
        tw: &mut TangentWorkspace,
        out: &mut [f64],
        curvature: Curvature,
    ) {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        assert_eq!(direction.len(), nu * (n + 1), "input direction shape");
        let TangentWorkspace { de, dv, hx, hu, x, u } = tw;
        dv.copy_from_slice(direction);
        de[..nx].fill(0.0);
        for k in 0..n {
            let (de_now, de_rest) = de[k * nx..].split_at_mut(nx);
            let next = &mut de_rest[..nx];
            next.fill(0.0);
            matvec_add(next, lin.state_jacobian(k), de_now, 1.0);
            matvec_add(next, lin.input_jacobian(k), &dv[k * nu..(k + 1) * nu], 1.0);
        }
        self.stage_products(ws, 0, n + 1, de, dv, hx, hu, x, u, curvature);
        if curvature == Curvature::Exact {
            self.add_plant_curvature(dynamics, ws, de, dv, hx, hu, x, u);
        }
        lin.sweep_back(None, hx, hu);
        out.copy_from_slice(hu);
    }

    /// The cost parts and stage gradients ([`Workspace::stage_gradients`]) of the
    /// trajectory given by its errors `e` (`nx x (steps+1)`) and input deviations `v`
    /// (`nu x (steps+1)`), not simulated: a transcription's iterate, whose states need
    /// not follow the plant. `ws` then holds the trajectory ([`Workspace::errors`]).
    pub fn stages_at(&self, e: &[f64], v: &[f64], ws: &mut Workspace) -> Evaluation {
        assert_eq!((e.len(), v.len()), (ws.e.len(), ws.u.len()), "trajectory shape");
        ws.e.copy_from_slice(e);
        ws.u.copy_from_slice(v);
        let parts = self.cost_parts(ws, true);
        Evaluation::of_parts(parts, None, self.steps)
    }

    /// The one-step predictions `F(x_k, u_k) - x_e` at the points of the given
    /// trajectory (`e`, `v` as in [`Rollout::stages_at`]) into column k of `next` (`nx x
    /// steps`), and with `jacobians` step k's Jacobians there into `lin` (which lends
    /// its per-step buffers either way).
    pub fn predict_at(&self, dynamics: &dyn Dynamics, e: &[f64], v: &[f64], lin: &mut Linearisation, next: &mut [f64], jacobians: bool) {
        let (nx, nu) = (self.nx(), self.nu());
        for k in 0..self.steps {
            lin.load_point(self, &e[k * nx..(k + 1) * nx], &v[k * nu..(k + 1) * nu]);
            let out = &mut next[k * nx..(k + 1) * nx];
            if jacobians {
                let fx = &mut lin.fx[k * nx * nx..(k + 1) * nx * nx];
                let fu = &mut lin.fu[k * nx * nu..(k + 1) * nx * nu];
                dynamics.linearise(&lin.x, &lin.u, out, fx, fu);
            } else {
                dynamics.step(&lin.x, &lin.u, out);
            }
            out.iter_mut().zip(&self.goal).for_each(|(o, g)| *o -= g);
        }
    }

    /// The states and inputs (absolute) of the last pass through a [`Dynamics`] in `ws`
    /// (NaN past the step a diverging pass stopped at).
    pub fn trajectory_of(&self, ws: &Workspace) -> super::Trajectory {
        let (nx, nu, m) = (self.nx(), self.nu(), self.steps + 1);
        let mut states = ColMat::zeros(nx, m);
        crate::linalg::add_to_columns(&mut states.data, &ws.e, &self.goal);
        let mut inputs = ColMat::zeros(nu, m);
        inputs.data.copy_from_slice(&ws.u);
        self.add_input_offset(&mut inputs.data);
        super::Trajectory { states, inputs }
    }
}

#[cfg(test)]
mod tests {
    use crate::linalg::ColMat;
    use crate::problem::Problem;

    /// The LTI plant through the per-step passes gives the LTI kernels' cost and
    /// gradients: the general path is the fast path's equations.
    #[test]
    fn an_lti_plant_through_the_dynamics_passes_is_the_fast_path() {
        let p = Problem::load(format!("{}/problems/paper-fig1.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let r = p.rollout().unwrap();
        let (nu, nx, m) = (r.nu(), r.nx(), r.steps + 1);
        r.check_dynamics(&r.plant).unwrap();
        let k = ColMat::from_fn(nu, nx, |i, j| 0.2 * (((3 * i + 5 * j) % 7) as f64 - 3.0) / 3.0);
        let x0 = &p.starts[0];
        let mut ws = r.workspace();
        let mut lin = r.linearisation();
        let (mut g_fast, mut g_slow) = (ColMat::zeros(nu, nx), ColMat::zeros(nu, nx));
        r.load_gain(&k, &mut ws);
        let fast = r.run(&k, x0, &mut ws, Some((&mut g_fast, 0.5)));
        let slow = r.run_feedback_through(&r.plant, &k, x0, &mut ws, &mut lin, Some((&mut g_slow, 0.5)));
        assert!(fast.diverged_at.is_none());
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
        assert!(rel(slow.total, fast.total) < 1e-11, "{} vs {}", slow.total, fast.total);
        let scale = g_fast.max_abs();
        let worst = g_slow.data.iter().zip(&g_fast.data).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-10 * scale, "gain gradient off by {worst:e} of {scale:e}");

        let v: Vec<f64> = (0..nu * m).map(|i| 0.1 * ((i * 7 % 11) as f64 - 5.0) / 5.0).collect();
        let (mut u_fast, mut u_slow) = (vec![0.0; nu * m], vec![0.0; nu * m]);
        let fast = r.run_open_loop(&v, x0, &mut ws, Some(&mut u_fast));
        let slow = r.run_open_loop_through(&r.plant, &v, x0, &mut ws, &mut lin, Some(&mut u_slow));
        assert!(rel(slow.total, fast.total) < 1e-11, "{} vs {}", slow.total, fast.total);
        let scale = u_fast.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        let worst = u_slow.iter().zip(&u_fast).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-10 * scale, "input gradient off by {worst:e} of {scale:e}");

        // The Riccati coordinates closed around the plant: the LTI kernels' run_riccati,
        // and the parameters of its inputs are the parameters again.
        let c = p.riccati_coordinates().unwrap();
        let (mut w_fast, mut w_slow) = (vec![0.0; nu * m], vec![0.0; nu * m]);
        let fast = r.run_riccati(&c, &v, x0, &mut ws, Some(&mut w_fast));
        let inputs = ws.input_deviations().to_vec();
        let slow = r.run_riccati_through(&r.plant, &c, &v, x0, &mut ws, &mut lin, Some(&mut w_slow));
        assert!(rel(slow.total, fast.total) < 1e-11, "{} vs {}", slow.total, fast.total);
        let scale = w_fast.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        let worst = w_slow.iter().zip(&w_fast).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-10 * scale, "Riccati gradient off by {worst:e} of {scale:e}");
        let back = r.riccati_params_through(&r.plant, &c, &inputs, x0).unwrap();
        let worst = back.iter().zip(&v).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-9, "parameters of the inputs off by {worst:e}");
    }

    #[test]
    fn a_plant_of_another_size_or_step_is_refused_by_name() {
        let p = Problem::load(format!("{}/problems/two-masses.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let r = p.rollout().unwrap();
        let mut other = r.plant.clone();
        other.step *= 2.0;
        let e = r.check_dynamics(&other).unwrap_err().to_string();
        assert!(e.contains("step_length") && e.contains("grid step"), "{e}");
        let small = crate::model::Discrete {
            ad: ColMat::zeros(1, 1),
            bd: ColMat::zeros(1, 1),
            step: r.plant.step,
        };
        let e = r.check_dynamics(&small).unwrap_err().to_string();
        assert!(e.contains("size") && e.contains("states"), "{e}");
    }
}
