//! The open-loop input sequence `u_0..u_N` as an [`Objective`] (the paper's fminunc
//! baseline, section IV-C): the same `J_h` as the feedback design, from one start.

use super::{Curvature, Objective};
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::rollout::{Evaluation, RiccatiCoordinates, Rollout, TangentWorkspace, Workspace};
use std::sync::Mutex;

/// `J_h` of a free input sequence from one start. Parameters are the inputs as
/// deviations `v_k = u_k - u_e` from the equilibrium input (the inputs themselves when
/// `u_e = 0`), column-major `nu x (steps+1)` (all of `v_0`, then `v_1`, ...), or, with
/// [`OpenLoop::with_riccati_coordinates`], the `w` of [`RiccatiCoordinates`].
#[derive(Debug)]
pub struct OpenLoop {
    rollout: Rollout,
    start: Vec<f64>,
    coordinates: Option<RiccatiCoordinates>,
    pool: Mutex<Vec<Workspace>>,
    /// The base pass of the last Hessian-vector product (its inputs, cost and buffers),
    /// so that further products at the same inputs (a CG solve) cost one tangent pass.
    hessian_cache: Mutex<Option<HessianBase>>,
}

#[derive(Debug)]
struct HessianBase {
    /// The parameters of the base pass (the inputs, or their Riccati coordinates).
    params: Vec<f64>,
    cost: f64,
    ws: Workspace,
    tangent: TangentWorkspace,
}

/// An input sequence with its states and cost parts.
#[derive(Clone, Debug)]
pub struct OpenLoopSolution {
    /// `nu x (steps+1)`, absolute (`u_e` added).
    pub inputs: ColMat,
    /// `nx x (steps+1)`.
    pub states: ColMat,
    pub evaluation: Evaluation,
}

impl OpenLoop {
    pub fn new(rollout: Rollout, start: Vec<f64>) -> Result<Self> {
        if start.len() != rollout.nx() {
            return Err(Error::shape(
                "start state",
                format!("{} entries", rollout.nx()),
                start.len().to_string(),
            ));
        }
        Ok(OpenLoop {
            rollout,
            start,
            coordinates: None,
            pool: Mutex::new(Vec::new()),
            hessian_cache: Mutex::new(None),
        })
    }

    /// Parametrises the inputs by the Riccati coordinates of the problem's quadratic
    /// terms (`c` built for this rollout): the same minima, and single shooting needs
    /// far fewer iterations because the quadratic part of `J_h` becomes `|w|^2`.
    pub fn with_riccati_coordinates(mut self, c: RiccatiCoordinates) -> Self {
        self.coordinates = Some(c);
        self
    }

    /// The Riccati coordinates, if the parameters are in them.
    pub fn coordinates(&self) -> Option<&RiccatiCoordinates> {
        self.coordinates.as_ref()
    }

    /// The parameters that produce the input deviations `inputs` (the deviations
    /// themselves without coordinates).
    pub fn params_of(&self, inputs: &[f64]) -> Result<Vec<f64>> {
        match &self.coordinates {
            None => Ok(inputs.to_vec()),
            Some(c) => self.rollout.riccati_params(c, inputs, &self.start),
        }
    }

    /// The input deviations the parameters `p` produce (inverse of [`OpenLoop::params_of`]).
    pub fn inputs_of(&self, p: &[f64]) -> Vec<f64> {
        match &self.coordinates {
            None => p.to_vec(),
            Some(c) => self.rollout.riccati_inputs(c, p, &self.start),
        }
    }

    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }

    pub fn start(&self) -> &[f64] {
        &self.start
    }

    /// Number of grid points, `steps + 1`.
    pub fn points(&self) -> usize {
        self.rollout.steps + 1
    }

    fn with_workspace<R>(&self, f: impl FnOnce(&mut Workspace) -> R) -> R {
        let mut ws = self
            .pool
            .lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_else(|| self.rollout.workspace());
        let r = f(&mut ws);
        if let Ok(mut p) = self.pool.lock() {
            p.push(ws);
        }
        r
    }

    fn run(&self, p: &[f64], ws: &mut Workspace, grad: Option<&mut [f64]>) -> Evaluation {
        match &self.coordinates {
            None => self.rollout.run_open_loop(p, &self.start, ws, grad),
            Some(c) => self.rollout.run_riccati(c, p, &self.start, ws, grad),
        }
    }

    /// Cost parts of the parameters `p`.
    pub fn evaluate(&self, p: &[f64]) -> Evaluation {
        self.with_workspace(|ws| self.run(p, ws, None))
    }

    /// How far the cost of the input deviations `deviations`, simulated open loop (in
    /// the inputs, whatever the coordinates), moves when every input and the start move
    /// by one rounding unit: `rho` of [`super::rounding`].
    pub fn rounding_sensitivity(&self, deviations: &[f64]) -> f64 {
        let mut absolute = deviations.to_vec();
        self.rollout.add_input_offset(&mut absolute);
        self.with_workspace(|ws| {
            super::rounding::rounding_sensitivity(&absolute, deviations, &self.start, |v, x| {
                self.rollout.run_open_loop(v, x, ws, None).total
            })
        })
    }
}

impl Objective for OpenLoop {
    type Solution = OpenLoopSolution;

    fn dim(&self) -> usize {
        self.rollout.nu() * self.points()
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.evaluate(p).total
    }

    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        self.with_workspace(|ws| self.run(p, ws, Some(grad)).total)
    }

    /// `H v` of `J_h` with respect to the parameters: the input deviations (see
    /// [`Rollout::open_loop_hessian_product`]), or in Riccati coordinates, whose map to
    /// the inputs is affine (`u = M w + u_0`), `M' H_u M v`
    /// ([`RiccatiCoordinates::tangent`], the product in the inputs,
    /// [`RiccatiCoordinates::adjoint`]; the Gauss-Newton model the same way, so it stays
    /// positive semidefinite). Refused for a cost with a first-order-only term.
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: Curvature) -> Result<f64> {
        if let Some(name) = self.rollout.first_order_only() {
            return Err(Error::invalid(
                "cost",
                name,
                "this term has no second derivatives (CostTerm::second_order is false), so the cost has no Hessian-vector product",
            ));
        }
        let n = self.dim();
        if p.len() != n || v.len() != n || hv.len() != n {
            return Err(Error::shape(
                "open-loop Hessian product",
                format!("vectors of {n} entries"),
                format!("{}, {}, {}", p.len(), v.len(), hv.len()),
            ));
        }
        let mut guard = self
            .hessian_cache
            .lock()
            .map_err(|_| Error::Solver("Hessian cache poisoned".into()))?;
        if !matches!(&*guard, Some(b) if b.params == p) {
            let (mut ws, tangent) = match guard.take() {
                Some(b) => (b.ws, b.tangent),
                None => (self.rollout.workspace(), self.rollout.tangent_workspace()),
            };
            // In Riccati coordinates, their pass gives the inputs and the cost as `cost`
            // gives it, to the bit (the pass over the inputs rounds otherwise); the pass
            // over the inputs then leaves what the products read in `ws`.
            let riccati = self.coordinates.as_ref().map(|c| {
                let j = self.rollout.run_riccati(c, p, &self.start, &mut ws, None).total;
                (ws.input_deviations().to_vec(), j)
            });
            let inputs = riccati.as_ref().map_or(p, |(u, _)| u.as_slice());
            let ev = self.rollout.run_open_loop(inputs, &self.start, &mut ws, None);
            if let Some(step) = ev.diverged_at {
                return Err(Error::Solver(format!(
                    "the open-loop states leave the bound at step {step}: no Hessian-vector product there"
                )));
            }
            let cost = riccati.map_or(ev.total, |(_, j)| j);
            *guard = Some(HessianBase {
                params: p.to_vec(),
                cost,
                ws,
                tangent,
            });
        }
        let base = guard.as_mut().expect("just filled");
        match &self.coordinates {
            None => self
                .rollout
                .open_loop_hessian_product(v, &base.ws, &mut base.tangent, curvature, hv),
            Some(c) => {
                let (mut du, mut hu) = (vec![0.0; n], vec![0.0; n]);
                c.tangent(&self.rollout, v, &mut du);
                self.rollout
                    .open_loop_hessian_product(&du, &base.ws, &mut base.tangent, curvature, &mut hu);
                c.adjoint(&self.rollout, &hu, hv);
            }
        }
        Ok(base.cost)
    }

    /// The input sequence (absolute; not the Riccati parameters), its states and cost parts.
    fn solution(&self, p: &[f64]) -> OpenLoopSolution {
        let mut inputs = self.inputs_of(p);
        let (states, evaluation) = self.rollout.open_loop_trajectory(&inputs, &self.start);
        self.rollout.add_input_offset(&mut inputs);
        OpenLoopSolution {
            states,
            evaluation,
            inputs: ColMat {
                rows: self.rollout.nu(),
                cols: self.points(),
                data: inputs,
            },
        }
    }
}
