//! Single shooting: argmin's L-BFGS over the input sequence with the adjoint gradient.

use super::{OpenLoopMethod, OpenLoopResult};
use crate::error::Result;
use crate::objective::{Objective, OpenLoop};
use crate::solvers::{minimize, Method, Settings};

/// Minimises `J_h` over the inputs from `initial` (`nu (steps+1)` entries) with L-BFGS.
pub fn shooting(problem: &OpenLoop, initial: Vec<f64>, settings: &Settings) -> Result<OpenLoopResult> {
    let out = minimize(problem, Method::Lbfgs, initial, settings, &mut |_| {})?;
    let sol = problem.solution(&out.params);
    Ok(OpenLoopResult {
        method: OpenLoopMethod::Shooting,
        inputs: sol.inputs,
        states: sol.states,
        cost: sol.evaluation.total,
        parts: sol.evaluation.parts,
        iterations: out.iterations,
        evaluations: out.cost_evaluations,
        seconds: out.seconds,
        termination: out.termination.to_string(),
        max_dynamics_violation: 0.0,
        log: out.log.iter().map(|r| (r.iteration, r.cost, r.seconds)).collect(),
    })
}
