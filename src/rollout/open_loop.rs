//! The same simulation and cost with the input sequence free: `x_{k+1} = Ad x_k + Bd u_k`
//! for a given `u_0..u_N` (spec §4 with `u_k` in place of `-K x~_k`), and the adjoint
//! gradient with respect to every `u_k`.

use super::{Evaluation, Rollout, Workspace};
use crate::cost::{Curvature, Stage};
use crate::linalg::{columns, columns_mut, gemm, propagate_adjoint, propagate_driven};

impl Rollout {
    /// Cost of the open-loop input sequence `inputs` (`nu x (steps+1)`, column-major)
    /// from `x0`. With `grad` (same shape), overwrites it with dJ/du.
    pub fn run_open_loop(&self, inputs: &[f64], x0: &[f64], ws: &mut Workspace, grad: Option<&mut [f64]>) -> Evaluation {
        let n = self.steps;
        let (parts, diverged) = self.open_loop_pass(inputs, x0, ws, grad.is_some());
        if let Some(g) = grad {
            // lambda_N = gx_N; lambda_k = gx_k + Ad^T lambda_{k+1} (in place of gx).
            propagate_adjoint(&ws.aclt_tiled, &mut ws.gx, n);
            // dJ/du_k = gu_k + Bd^T lambda_{k+1} (k < N), gu_N at the last step.
            self.add_input_adjoint(ws, 0, n);
            g.copy_from_slice(&ws.gu);
        }
        Evaluation::of_parts(parts, diverged, n)
    }

    /// The simulation of `inputs` from `x0` and the cost parts (with the stage
    /// gradients in `ws.gx`, `ws.gu` when `gradient`), and the first step past the bound.
    fn open_loop_pass(&self, inputs: &[f64], x0: &[f64], ws: &mut Workspace, gradient: bool) -> (Vec<f64>, Option<usize>) {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        assert_eq!(inputs.len(), nu * (n + 1), "input sequence shape");
        self.set_initial_error(x0, ws);
        // e_{k+1} = Ad e_k + Bd u_k: the Bd u_k part for every k at once, then the recursion.
        gemm(
            columns_mut(&mut ws.e, nx, 1, n),
            false,
            self.plant.bd.view(),
            columns(inputs, nu, 0, n),
            1.0,
        );
        // A_cl = Ad: the tiles of the zero gain.
        ws.acl.data.copy_from_slice(&self.plant.ad.data);
        ws.acl_tiled.load(&ws.acl.data, false);
        ws.aclt_tiled.load(&ws.acl.data, true);
        let diverged = propagate_driven(&ws.acl_tiled, &mut ws.e, n, f64::INFINITY);
        ws.u.copy_from_slice(inputs);
        (self.cost_parts(ws, gradient), diverged)
    }

    /// States of the open-loop rollout (`nx x (steps+1)`, absolute, not errors).
    pub fn open_loop_states(&self, inputs: &[f64], x0: &[f64]) -> crate::linalg::ColMat {
        self.open_loop_trajectory(inputs, x0).0
    }

    /// States of the open-loop rollout and its cost parts, from one simulation.
    pub fn open_loop_trajectory(&self, inputs: &[f64], x0: &[f64]) -> (crate::linalg::ColMat, Evaluation) {
        let mut ws = self.workspace();
        let evaluation = self.run_open_loop(inputs, x0, &mut ws, None);
        let mut states = crate::linalg::ColMat::zeros(self.nx(), self.steps + 1);
        crate::linalg::add_to_columns(&mut states.data, &ws.e, &self.goal);
        (states, evaluation)
    }
}

/// Buffers of [`Rollout::stage_hessian`]: one grid point's absolute state and input,
/// and a terminal term's Hessian.
#[derive(Clone, Debug)]
pub struct StageBuffers {
    x: Vec<f64>,
    u: Vec<f64>,
    /// A terminal term's `nx x nx` Hessian.
    terminal: Vec<f64>,
}

impl StageBuffers {
    /// The absolute state and input of the grid point of the last
    /// [`Rollout::stage_hessian`].
    pub fn point(&self) -> (&[f64], &[f64]) {
        (&self.x, &self.u)
    }
}

impl Rollout {
    /// Buffers sized for [`Rollout::stage_hessian`].
    pub fn stage_buffers(&self) -> StageBuffers {
        let (nx, nu) = (self.nx(), self.nu());
        StageBuffers {
            x: vec![0.0; nx],
            u: vec![0.0; nu],
            terminal: vec![0.0; nx * nx],
        }
    }

    /// The open-loop rollout of the input deviations `inputs` (`nu x (steps+1)`) from
    /// `x0` with the stage gradients kept: afterwards [`Workspace::errors`] holds
    /// `e_k = x_k - x_e` and [`Workspace::stage_gradients`] `c_k dl/dx` and `c_k dl/du` of
    /// every grid point (`c_k` the trapezoid weight times h, the terminal gradient added
    /// at N): the first-order stage data of DDP.
    pub fn open_loop_stages(&self, inputs: &[f64], x0: &[f64], ws: &mut Workspace) -> Evaluation {
        let (parts, diverged) = self.open_loop_pass(inputs, x0, ws, true);
        Evaluation::of_parts(parts, diverged, self.steps)
    }

    /// [`Rollout::open_loop_stages`] (with `gradient`; else the cost parts alone) along a
    /// trajectory simulated elsewhere: the errors `errors` (`nx x (steps+1)`) and the
    /// input deviations `inputs` that produced them (DDP's forward pass), not simulated
    /// again. On a strongly unstable plant the two differ: simulating the inputs open
    /// loop amplifies the rounding of the pass that made them.
    pub fn open_loop_stages_along(&self, errors: &[f64], inputs: &[f64], ws: &mut Workspace, gradient: bool) -> Evaluation {
        let (nx, nu, m) = (self.nx(), self.nu(), self.steps + 1);
        assert_eq!((errors.len(), inputs.len()), (nx * m, nu * m), "trajectory shape");
        ws.e.copy_from_slice(errors);
        ws.u.copy_from_slice(inputs);
        let parts = self.cost_parts(ws, gradient);
        Evaluation::of_parts(parts, None, self.steps)
    }

    /// Writes into `h` (column-major, `nz x nz`, `z = (x, u)`, `nz = nx + nu`) the
    /// Hessian of grid point k's weighted cost `c_k l(x_k, u_k)` (plus the terminal terms
    /// at k = N) at the rollout that `ws` holds (see [`Rollout::open_loop_stages`]):
    /// the exact one or its Gauss-Newton part, from each term's
    /// [`crate::cost::CostTerm::add_hessian`].
    pub fn stage_hessian(&self, k: usize, ws: &Workspace, curvature: Curvature, b: &mut StageBuffers, h: &mut [f64]) {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        let nz = nx + nu;
        assert_eq!(h.len(), nz * nz, "stage Hessian shape");
        for ((x, e), g) in b.x.iter_mut().zip(&ws.e[k * nx..(k + 1) * nx]).zip(&self.goal) {
            *x = e + g;
        }
        b.u.copy_from_slice(&ws.u[k * nu..(k + 1) * nu]);
        self.add_input_offset(&mut b.u);
        h.fill(0.0);
        let w = ws.quadrature[k];
        for entry in self.costs.entries() {
            match entry.stage {
                Stage::Running => entry.term.add_hessian(&b.x, &b.u, curvature, entry.weight * w, h),
                Stage::Terminal if k == n => {
                    b.terminal.fill(0.0);
                    entry.term.add_hessian(&b.x, &[], curvature, entry.weight, &mut b.terminal);
                    for j in 0..nx {
                        for i in 0..nx {
                            h[i + j * nz] += b.terminal[i + j * nx];
                        }
                    }
                }
                Stage::Terminal => {}
            }
        }
    }
}

impl Workspace {
    /// The errors `e_k = x_k - x_e` of the last rollout (`nx x (steps+1)`).
    pub fn errors(&self) -> &[f64] {
        &self.e
    }

    /// The input deviations `v_k = u_k - u_e` of the last rollout (`nu x (steps+1)`).
    pub fn input_deviations(&self) -> &[f64] {
        &self.u
    }

    /// The stage gradients `c_k dl/dx_k` (`nx x (steps+1)`) and `c_k dl/du_k`
    /// (`nu x (steps+1)`) of the last [`Rollout::open_loop_stages`].
    pub fn stage_gradients(&self) -> (&[f64], &[f64]) {
        (&self.gx, &self.gu)
    }
}
