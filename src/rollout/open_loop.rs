//! The same simulation and cost with the input sequence free: `x_{k+1} = Ad x_k + Bd u_k`
//! for a given `u_0..u_N` (spec §4 with `u_k` in place of `-K x~_k`), and the adjoint
//! gradient with respect to every `u_k`.

use super::{Evaluation, Rollout, Workspace};
use crate::linalg::{columns, columns_mut, gemm, propagate_adjoint, propagate_driven};

impl Rollout {
    /// Cost of the open-loop input sequence `inputs` (`nu x (steps+1)`, column-major)
    /// from `x0`. With `grad` (same shape), overwrites it with dJ/du.
    pub fn run_open_loop(&self, inputs: &[f64], x0: &[f64], ws: &mut Workspace, grad: Option<&mut [f64]>) -> Evaluation {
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
        let parts = self.cost_parts(ws, grad.is_some());
        if let Some(g) = grad {
            // lambda_N = gx_N; lambda_k = gx_k + Ad^T lambda_{k+1} (in place of gx).
            propagate_adjoint(&ws.aclt_tiled, &mut ws.gx, n);
            // dJ/du_k = gu_k + Bd^T lambda_{k+1} (k < N), gu_N at the last step.
            self.add_input_adjoint(ws, 0, n);
            g.copy_from_slice(&ws.gu);
        }
        Evaluation::of_parts(parts, diverged, n)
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
