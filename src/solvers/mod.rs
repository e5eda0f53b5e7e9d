//! Iterative minimisers of an [`Objective`]: the paper's gradient descent with the
//! Barzilai-Borwein step (Alg. 1, eq. 20), steepest descent with a Wolfe line search
//! (eq. 19), L-BFGS, and dense BFGS (Alg. 2).
//!
//! Every method runs as an argmin [`Solver`] inside one
//! `Monitor` (its module `monitor`) that applies the stopping rules of spec §6, writes one
//! [`Record`] per iteration, counts evaluations and turns argmin's line-search failures
//! into a logged recovery (quasi-Newton memory reset) or a [`Termination`] value.
//! Two methods are argmin's own (`SteepestDescent`, `LBFGS`); three are ours, written as
//! argmin solvers: [`BarzilaiBorwein`] (argmin has none), [`Bfgs`] (argmin's dense
//! BFGS multiplies n x n matrices each iteration, O(n^3); ours updates in O(n^2)) and
//! [`InPlaceLbfgs`] (argmin's L-BFGS copies a vector per vector operation, which at
//! 36 018 parameters costs more than the evaluation).

mod adapter;
mod bb;
mod bfgs;
mod lbfgs;
mod linesearch;
mod monitor;
mod newton;
mod settings;

pub use adapter::DIVERGED_COST;
pub use bb::BarzilaiBorwein;
pub use bfgs::Bfgs;
pub use lbfgs::InPlaceLbfgs;
pub use newton::{GaussNewton, NewtonTr, MAX_CG, PRODUCT_MEMORY};
pub use settings::{CostScale, LineSearch, Method, Settings, StopRule, NO_PROGRESS, WINDOW};

use crate::error::Result;
use crate::objective::Objective;
use adapter::{Counted, Evaluations, Params};
use argmin::core::{Executor, IterState, Solver};
use argmin::solver::gradientdescent::SteepestDescent;
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use linesearch::BracketedHagerZhang;
use monitor::Monitor;
use nalgebra::DVector;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

/// Why a run stopped.
#[derive(Clone, Debug, PartialEq)]
pub enum Termination {
    /// The change in cost met the stopping rule.
    CostChange,
    /// The gradient norm fell below the gradient tolerance.
    GradientNorm,
    /// [`StopRule::Stationary`]: the gradient fell to its tolerance relative to the first.
    RelativeGradient,
    /// [`StopRule::Stationary`]: the best cost stopped falling over the window.
    NoProgress,
    /// The iteration limit was reached.
    MaxIterations,
    /// The wall-time budget ran out (see [`Settings::time_limit`]).
    TimeLimit,
    /// The process was interrupted (Ctrl-C); the result is the last accepted iterate.
    Interrupted,
    /// The line search (or the step-size search) could not make progress.
    LineSearchFailed(String),
}

impl Termination {
    /// Short machine-readable name (`cost_change`, `gradient_norm`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            Termination::CostChange => "cost_change",
            Termination::GradientNorm => "gradient_norm",
            Termination::RelativeGradient => "relative_gradient",
            Termination::NoProgress => "no_progress",
            Termination::MaxIterations => "max_iterations",
            Termination::TimeLimit => "time_limit",
            Termination::Interrupted => "interrupted",
            Termination::LineSearchFailed(_) => "line_search_failed",
        }
    }
}

impl std::fmt::Display for Termination {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Termination::LineSearchFailed(why) => write!(f, "line_search_failed ({why})"),
            other => f.write_str(other.name()),
        }
    }
}

/// One row of the iteration log (iteration 0 is the initial point).
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    pub iteration: u64,
    /// Cost at the accepted iterate.
    pub cost: f64,
    /// Euclidean norm of the gradient there.
    pub gradient_norm: f64,
    /// Euclidean norm of the accepted step.
    pub step_norm: f64,
    /// Evaluations so far (each evaluation is one forward simulation and one adjoint pass).
    pub evaluations: u64,
    /// Trial points whose closed loop diverged, so far.
    pub diverged_trials: u64,
    /// Wall time since the start of the run.
    pub seconds: f64,
    /// What the solver did beyond a plain step (resets, fallbacks), empty otherwise.
    pub note: String,
}

/// The result of a run.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub method: Method,
    /// The best accepted iterate (the last one, unless the cost rose after the best:
    /// nonmonotone steps; then `returned_iteration < iterations`).
    pub params: Vec<f64>,
    /// Its cost and gradient norm.
    pub cost: f64,
    pub gradient_norm: f64,
    /// The iteration of `params`.
    pub returned_iteration: u64,
    /// The last accepted iterate's iteration and cost.
    pub last: (u64, f64),
    pub iterations: u64,
    /// Points at which the cost was evaluated (forward simulations).
    pub cost_evaluations: u64,
    /// Points at which the gradient was evaluated (adjoint passes). Every evaluation
    /// computes both, so this equals `cost_evaluations`.
    pub gradient_evaluations: u64,
    pub diverged_trials: u64,
    /// Quasi-Newton memory resets after a non-descent direction.
    pub resets: u64,
    /// Hessian-vector products (the second-order methods; each costs about two
    /// evaluations).
    pub hessian_products: u64,
    pub seconds: f64,
    pub termination: Termination,
    pub log: Vec<Record>,
}

/// A run's stop request: set it (from another thread, a Ctrl-C handler or a
/// per-iteration callback) and the runs that watch it end after their current
/// iteration with [`Termination::Interrupted`], keeping their log. Clones share one
/// flag. [`Settings`] carry the token their runs watch; by default that is the
/// process's token ([`StopToken::process`]), which [`request_stop`] sets.
#[derive(Clone, Debug, Default)]
pub struct StopToken(Arc<AtomicBool>);

/// Two tokens are equal when they are clones of one (they share the flag), so that
/// settings which carry one compare equal only when they stop together.
impl PartialEq for StopToken {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl StopToken {
    /// A fresh token of its own (not set).
    pub fn new() -> Self {
        StopToken::default()
    }

    /// The process's token: what the command line's Ctrl-C handler sets.
    pub fn process() -> Self {
        static PROCESS: OnceLock<StopToken> = OnceLock::new();
        PROCESS.get_or_init(StopToken::new).clone()
    }

    /// Asks the runs watching this token to stop.
    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// True once [`StopToken::request`] was called on this token or a clone.
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Asks every run that watches the process's token (the default) to stop after its
/// current iteration (what the Ctrl-C handler calls).
pub fn request_stop() {
    StopToken::process().request();
}

/// True once [`request_stop`] was called.
pub fn stop_requested() -> bool {
    StopToken::process().requested()
}

type State<P = Vec<f64>> = IterState<P, P, (), (), (), f64>;

/// Minimises `obj` from `x0` with `method`; `sink` sees every log row as it is made
/// (so a caller can stream it to a file that survives an interruption).
pub fn minimize<O: Objective + ?Sized>(
    obj: &O,
    method: Method,
    x0: Vec<f64>,
    settings: &Settings,
    sink: &mut dyn FnMut(&Record),
) -> Result<Outcome> {
    if x0.len() != obj.dim() {
        return Err(crate::Error::shape(
            "initial parameters",
            format!("{} entries", obj.dim()),
            x0.len().to_string(),
        ));
    }
    let evals = Evaluations::watching(settings.stop().clone(), settings.scale());
    let started = Instant::now();
    let s = settings;
    // Our solvers work on Vec<f64>; argmin's on nalgebra vectors (faster long dot products).
    let problem = Counted::<O, Vec<f64>>::new(obj, &evals);
    let vector = || Counted::<O, DVector<f64>>::new(obj, &evals);
    let mut outcome = match (method, s.line_search()) {
        (Method::Bb, _) => run(problem, s.barzilai_borwein().clone(), None, x0, s, &evals, sink, started),
        (Method::Bfgs, _) => {
            let bfgs = s.bfgs().clone().with_wolfe(s.wolfe().0, s.wolfe().1)?;
            run(problem, bfgs, None, x0, s, &evals, sink, started)
        }
        (Method::Sd, LineSearch::MoreThuente) => run(vector(), SteepestDescent::new(more_thuente(s)?), None, x0, s, &evals, sink, started),
        (Method::Sd, LineSearch::HagerZhang) => run(
            problem,
            SteepestDescent::new(BracketedHagerZhang::new()),
            None,
            x0,
            s,
            &evals,
            sink,
            started,
        ),
        (Method::LbfgsInPlace, _) => {
            let l = InPlaceLbfgs::new(s.memory())?.with_wolfe(s.wolfe().0, s.wolfe().1)?;
            run(problem, l, None, x0, s, &evals, sink, started)
        }
        (Method::Lbfgs, LineSearch::MoreThuente) => {
            let ls = more_thuente(s)?;
            let fresh = move || lbfgs(ls.clone(), s.memory());
            run(vector(), fresh(), Some(Box::new(fresh)), x0, s, &evals, sink, started)
        }
        (Method::NewtonTr, _) => run(problem, s.newton_tr().clone(), None, x0, s, &evals, sink, started),
        (Method::GaussNewton, _) => run(problem, s.gauss_newton().clone(), None, x0, s, &evals, sink, started),
        (Method::Lbfgs, LineSearch::HagerZhang) => {
            let fresh = move || lbfgs(BracketedHagerZhang::new(), s.memory());
            run(vector(), fresh(), Some(Box::new(fresh)), x0, s, &evals, sink, started)
        }
    }?;
    outcome.method = method;
    Ok(outcome)
}

fn more_thuente<P>(s: &Settings) -> Result<MoreThuenteLineSearch<P, P, f64>> {
    Ok(MoreThuenteLineSearch::new().with_c(s.wolfe().0, s.wolfe().1)?)
}

fn lbfgs<L, P>(ls: L, memory: usize) -> LBFGS<L, P, P, f64> {
    // Our monitor owns every stopping test: switch off L-BFGS's own ones (0 never passes `<`).
    LBFGS::new(ls, memory)
        .with_tolerance_grad(0.0)
        .and_then(|l| l.with_tolerance_cost(0.0))
        .expect("zero tolerances are valid for argmin's L-BFGS")
}

#[allow(clippy::too_many_arguments)]
fn run<'a, O, S, P>(
    problem: Counted<'a, O, P>,
    solver: S,
    fresh: Option<Box<dyn Fn() -> S + 'a>>,
    x0: Vec<f64>,
    settings: &Settings,
    evals: &'a Evaluations,
    sink: &'a mut dyn FnMut(&Record),
    started: Instant,
) -> Result<Outcome>
where
    O: Objective + ?Sized,
    P: Params,
    S: Solver<Counted<'a, O, P>, State<P>>,
{
    let monitor = Monitor::new(solver, fresh, settings.clone(), evals, sink, started);
    let result = Executor::new(problem, monitor)
        .configure(|c| c.param(P::from_values(x0)).max_iters(settings.max_iter()))
        .ctrlc(false)
        .run()?;
    let monitor = result.solver;
    Ok(monitor.finish(&result.state))
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The cost's own gradient scale at the point `p`, `|J| / max(1, |p|)`: the gradient
/// norm of a cost that halves over a unit relative change of `p`. One of the two
/// references of [`StopRule::Stationary`] and of a certificate's relative gradient
/// (`synthesis::certificate::gradient_reference`), one function so that the two agree.
pub fn gradient_scale(cost: f64, p: &[f64]) -> f64 {
    cost.abs() / dot(p, p).sqrt().max(1.0)
}

/// The start of our own solvers' `init`: the point, its cost (evaluated unless the state
/// has it) and its gradient (likewise).
fn start_point<O>(
    problem: &mut argmin::core::Problem<O>,
    state: &mut State,
    solver: &str,
) -> std::result::Result<(Vec<f64>, f64, Vec<f64>), argmin::core::Error>
where
    O: argmin::core::CostFunction<Param = Vec<f64>, Output = f64> + argmin::core::Gradient<Param = Vec<f64>, Gradient = Vec<f64>>,
{
    let x = state
        .take_param()
        .ok_or_else(|| argmin::core::Error::msg(format!("{solver} needs an initial point")))?;
    let cost = if state.cost.is_finite() { state.cost } else { problem.cost(&x)? };
    let grad = match state.take_gradient() {
        Some(g) => g,
        None => problem.gradient(&x)?,
    };
    Ok((x, cost, grad))
}

/// The start of our own solvers' `next_iter`: the current point and its gradient, taken
/// out of the state (the cost stays in `state.cost`).
fn current_point(state: &mut State, solver: &str) -> std::result::Result<(Vec<f64>, Vec<f64>), argmin::core::Error> {
    let x = state
        .take_param()
        .ok_or_else(|| argmin::core::Error::msg(format!("{solver}: no current point")))?;
    let g = state
        .take_gradient()
        .ok_or_else(|| argmin::core::Error::msg(format!("{solver}: no current gradient")))?;
    Ok((x, g))
}

/// The accepted point of a line search, or why there is none.
type Step = std::result::Result<(Vec<f64>, f64, Vec<f64>), String>;

/// One More-Thuente line search of our quasi-Newton solvers from `x` (cost `cost`,
/// gradient `g`) along `d`, trial step 1: the new point, its cost and gradient, or
/// (`Err`) why the search failed, in which case the problem went down with argmin's
/// executor and the caller must stop.
fn wolfe_step<O>(
    problem: &mut argmin::core::Problem<O>,
    (x, cost, g): (&[f64], f64, &[f64]),
    d: Vec<f64>,
    wolfe: (f64, f64),
    solver: &str,
) -> std::result::Result<Step, argmin::core::Error>
where
    O: argmin::core::CostFunction<Param = Vec<f64>, Output = f64> + argmin::core::Gradient<Param = Vec<f64>, Gradient = Vec<f64>>,
{
    use argmin::core::LineSearch;
    let mut ls = MoreThuenteLineSearch::new().with_c(wolfe.0, wolfe.1)?;
    ls.search_direction(d);
    ls.initial_step_length(1.0)?;
    let inner = problem
        .take_problem()
        .ok_or_else(|| argmin::core::Error::msg(format!("{solver}: problem taken")))?;
    let result = Executor::new(inner, ls)
        .configure(|c| c.param(x.to_vec()).gradient(g.to_vec()).cost(cost))
        .ctrlc(false)
        .run();
    let mut ls_state = match result {
        Ok(r) => {
            problem.consume_problem(r.problem);
            r.state
        }
        Err(e) => return Ok(Err(format!("line search: {e}"))),
    };
    let x1 = ls_state
        .take_param()
        .ok_or_else(|| argmin::core::Error::msg(format!("{solver}: line search returned no point")))?;
    let g1 = match ls_state.take_gradient() {
        Some(g1) => g1,
        None => problem.gradient(&x1)?,
    };
    Ok(Ok((x1, ls_state.cost, g1)))
}

#[cfg(test)]
mod tests;
