//! The open-loop input sequence `u_0..u_N` as an [`Objective`] (the paper's fminunc
//! baseline, section IV-C): the same `J_h` as the feedback design, from one start.

use super::Objective;
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::rollout::{Evaluation, RiccatiCoordinates, Rollout, Workspace};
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
