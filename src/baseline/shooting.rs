//! Single shooting: L-BFGS over the input sequence with the adjoint gradient (the
//! analogue of the paper's fminunc), by default our in-place L-BFGS; argmin's `LBFGS`
//! takes the same problem (`method = Method::Lbfgs`).

use super::{OpenLoopMethod, OpenLoopResult};
use crate::error::Result;
use crate::objective::{Objective, OpenLoop};
use crate::solvers::{minimize, Method, Settings, StopRule};

/// The default method of single shooting: at 36 018 parameters (IV-C) argmin's L-BFGS
/// spends more time copying vectors than evaluating `J_h` (see [`crate::solvers::InPlaceLbfgs`]).
pub const SHOOTING_METHOD: Method = Method::LbfgsInPlace;

/// The default stopping rule of single shooting: stationary, `|g| / J <= 1e-8 |g_0| /
/// J_0` or no progress over the window, at most [`super::OPEN_LOOP_MAX_ITER`] iterations,
/// memory 5.
///
/// Not one small `|dJ|`: `|dJ| / |J| < 1e-10` (the rule before this one) ended the
/// pendulum's shooting from zero (`problems/pendulum-nonlinear.toml`, start 0) at J =
/// 10.4227 after 734 iterations, 20 % above the optimum 8.6904 that transcription and
/// DDP reach and that this rule reaches (2342 iterations), and the cart-pole's start 0
/// at 126.46, where this rule goes on to 81.97 at its iteration limit. On IV-C it ends
/// at 9.5084779346 (1171 iterations, against 645 and 9.5084780190 under the old rule),
/// within 1e-10 of DDP's optimum. Memory 5 reached IV-C's optimum in as many
/// iterations as 10 with half the two-loop work.
pub fn shooting_settings() -> Result<Settings> {
    Settings::new(StopRule::Stationary, 1e-8)?
        .with_max_iter(super::OPEN_LOOP_MAX_ITER)?
        .with_memory(5)
}

/// Minimises `J_h` from the input sequence `initial` (`nu (steps+1)` entries) with
/// `method` over the problem's parameters (the inputs, or the Riccati coordinates when
/// the problem has [`OpenLoop::with_riccati_coordinates`]); the result holds the inputs.
pub fn shooting(problem: &OpenLoop, initial: Vec<f64>, method: Method, settings: &Settings) -> Result<OpenLoopResult> {
    shooting_from(problem, problem.params_of(&initial)?, method, settings)
}

/// [`shooting`] from the parameters `params` themselves (in Riccati coordinates `w = 0`
/// is the finite-horizon LQR loop, which no input sequence reaches through
/// [`OpenLoop::params_of`] on a strongly unstable plant: that map simulates the inputs
/// open loop).
pub fn shooting_from(problem: &OpenLoop, params: Vec<f64>, method: Method, settings: &Settings) -> Result<OpenLoopResult> {
    let out = minimize(problem, method, params, settings, &mut |_| {})?;
    let sol = problem.solution(&out.params);
    let rounding = problem.rounding_sensitivity(&problem.inputs_of(&out.params));
    Ok(result(&out, sol.inputs, sol.states, sol.evaluation, rounding))
}

/// [`shooting`] on a plant given as a [`crate::model::Dynamics`] from the input
/// deviations `initial`, over the problem's parameters (the inputs, or the Riccati
/// coordinates of [`crate::objective::NonlinearOpenLoop::with_riccati_coordinates`]).
pub fn shooting_through(
    problem: &crate::objective::NonlinearOpenLoop,
    initial: Vec<f64>,
    method: Method,
    settings: &Settings,
) -> Result<OpenLoopResult> {
    if initial.len() != problem.dim() {
        return Err(crate::Error::invalid(
            "shooting",
            "initial",
            format!(
                "expected {} input deviations (nu x grid points), found {}",
                problem.dim(),
                initial.len()
            ),
        ));
    }
    let out = minimize(problem, method, problem.params_of(&initial)?, settings, &mut |_| {})?;
    let sol = problem.solution(&out.params);
    let rounding = problem.rounding_sensitivity(&problem.inputs_of(&out.params));
    Ok(result(&out, sol.trajectory.inputs, sol.trajectory.states, sol.evaluation, rounding))
}

/// The result of a shooting run `out` whose inputs simulate `states` at cost `evaluation`
/// (`rounding`: its [`OpenLoopResult::rounding`]).
fn result(
    out: &crate::solvers::Outcome,
    inputs: crate::linalg::ColMat,
    states: crate::linalg::ColMat,
    evaluation: crate::rollout::Evaluation,
    rounding: f64,
) -> OpenLoopResult {
    OpenLoopResult {
        method: OpenLoopMethod::Shooting,
        inputs,
        states,
        cost: evaluation.total,
        parts: evaluation.parts,
        iterations: out.iterations,
        evaluations: out.cost_evaluations,
        seconds: out.seconds,
        termination: out.termination.to_string(),
        max_dynamics_violation: 0.0,
        rounding,
        log: out.log.iter().map(|r| (r.iteration, r.cost, r.seconds)).collect(),
        policy: None,
    }
}
