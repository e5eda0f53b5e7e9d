//! The open-loop input sequence `u_0..u_N` as an [`Objective`] (the paper's fminunc
//! baseline, section IV-C): the same `J_h` as the feedback design, from one start.

use super::Objective;
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::rollout::{Evaluation, Rollout, Workspace};
use std::sync::Mutex;

/// `J_h` of a free input sequence from one start. Parameters are the inputs,
/// column-major `nu x (steps+1)` (all of `u_0`, then `u_1`, ...).
#[derive(Debug)]
pub struct OpenLoop {
    rollout: Rollout,
    start: Vec<f64>,
    pool: Mutex<Vec<Workspace>>,
}

/// An input sequence with its states and cost parts.
#[derive(Clone, Debug)]
pub struct OpenLoopSolution {
    /// `nu x (steps+1)`.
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
            pool: Mutex::new(Vec::new()),
        })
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

    /// Cost parts of an input sequence.
    pub fn evaluate(&self, p: &[f64]) -> Evaluation {
        self.with_workspace(|ws| self.rollout.run_open_loop(p, &self.start, ws, None))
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
        self.with_workspace(|ws| self.rollout.run_open_loop(p, &self.start, ws, Some(grad)).total)
    }

    fn solution(&self, p: &[f64]) -> OpenLoopSolution {
        OpenLoopSolution {
            inputs: ColMat {
                rows: self.rollout.nu(),
                cols: self.points(),
                data: p.to_vec(),
            },
            states: self.rollout.open_loop_states(p, &self.start),
            evaluation: self.evaluate(p),
        }
    }
}
