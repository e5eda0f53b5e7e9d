//! The wrapper every method runs in: stopping rules, the iteration log, evaluation
//! counts and recovery from argmin's non-descent failures.

use super::adapter::{Counted, Evaluations, Params, DIVERGED_COST};
use super::{Method, Outcome, Record, Settings, Termination};
use crate::objective::Objective;
use argmin::core::IterState;
use argmin::core::{Error, Problem, Solver, State as _, TerminationReason, TerminationStatus, KV};
use std::time::Instant;

/// Runs `inner` one iteration at a time and decides when to stop.
///
/// After each iteration it evaluates (from the cache, normally) the cost and gradient
/// at the accepted point, appends a [`Record`] and applies, in order: the
/// interruption flag, the gradient-norm test, the cost-change rule. When `inner` fails
/// because its direction is not a descent direction and `fresh` can rebuild it (the
/// quasi-Newton memory is then empty and the next direction is `-g`), the failure is
/// logged and the iteration is retried once with the fresh solver.
pub(crate) struct Monitor<'a, S> {
    // (P, the parameter type, is fixed by the solver impl below.)
    inner: S,
    fresh: Option<Box<dyn Fn() -> S + 'a>>,
    settings: Settings,
    evals: &'a Evaluations,
    sink: &'a mut dyn FnMut(&Record),
    started: Instant,
    /// Last accepted point, its cost and gradient.
    point: Vec<f64>,
    cost: f64,
    grad: Vec<f64>,
    iteration: u64,
    resets: u64,
    log: Vec<Record>,
    stop: Option<Termination>,
    /// The best accepted point when a later one is worse: point, cost, gradient,
    /// iteration (kept only when the cost rises, so a monotone run copies nothing).
    best: Option<(Vec<f64>, f64, Vec<f64>, u64)>,
    /// The first gradient norm and the best cost after each iteration (the stationary
    /// rule's reference and window).
    first_gradient: f64,
    best_costs: Vec<f64>,
}

impl<'a, S> Monitor<'a, S> {
    pub fn new(
        inner: S,
        fresh: Option<Box<dyn Fn() -> S + 'a>>,
        settings: Settings,
        evals: &'a Evaluations,
        sink: &'a mut dyn FnMut(&Record),
        started: Instant,
    ) -> Self {
        Monitor {
            inner,
            fresh,
            settings,
            evals,
            sink,
            started,
            point: Vec::new(),
            cost: f64::INFINITY,
            grad: Vec::new(),
            iteration: 0,
            resets: 0,
            log: Vec::new(),
            stop: None,
            best: None,
            first_gradient: f64::NAN,
            best_costs: Vec::new(),
        }
    }

    fn record(&mut self, step_norm: f64, note: String) {
        let r = Record {
            iteration: self.iteration,
            cost: self.cost,
            gradient_norm: norm(&self.grad),
            step_norm,
            evaluations: self.evals.count.get(),
            diverged_trials: self.evals.diverged.get(),
            seconds: self.started.elapsed().as_secs_f64(),
            note,
        };
        (self.sink)(&r);
        self.log.push(r);
    }

    /// Why an iteration that failed ended the run: the stop request, when one came in
    /// during it (the failure is then the refused evaluation), else the failure itself.
    fn failed(&self, why: String) -> Termination {
        if self.settings.stop().requested() {
            Termination::Interrupted
        } else {
            Termination::LineSearchFailed(why)
        }
    }

    /// Sets `self.stop` from the tests that do not need the previous cost.
    fn check_gradient(&mut self) {
        if self.settings.stop().requested() {
            self.stop = Some(Termination::Interrupted);
        } else if norm(&self.grad) <= self.settings.gradient_tolerance() {
            self.stop = Some(Termination::GradientNorm);
        } else if self
            .settings
            .time_limit()
            .is_some_and(|t| self.started.elapsed().as_secs_f64() >= t)
        {
            self.stop = Some(Termination::TimeLimit);
        }
    }

    /// [`super::StopRule::Stationary`]: the gradient test, then the window.
    ///
    /// `|g| <= tol max(|g_0| min(J / J_0, 1), |J| / max(1, |p|))`: the gradient relative
    /// to the larger of two references, those of the certificate's relative gradient
    /// (`synthesis::certificate::gradient_reference`), the first gradient's lowered as
    /// the cost falls below the first cost. So a run that ends on this test has a
    /// certificate relative gradient of at most `tol`.
    ///
    /// - The first gradient, lowered by `J / J_0`: from a start whose closed loop grows
    ///   fast, `J_0` and `|g_0|` are huge together (an unstable 2-state plant from
    ///   K = 0: J_0 = 6.5e16, |g_0| = 1.2e18), and `|g| <= tol |g_0|` alone held at
    ///   J = 6.8e10, far from any stationary point.
    /// - The cost's own gradient scale `|J| / max(1, |p|)`: from a start that is
    ///   already stationary the first gradient is round-off, every later one is too,
    ///   and the first reference alone never passes (the run then ended on the window
    ///   after 50 iterations that changed nothing).
    fn check_stationary(&mut self) {
        let first_cost = self.best_costs[0].abs();
        let fallen = if first_cost > 0.0 {
            (self.cost.abs() / first_cost).min(1.0)
        } else {
            1.0
        };
        let scale = super::gradient_scale(self.cost, &self.point);
        let reference = (self.first_gradient * fallen).max(scale);
        if norm(&self.grad) <= self.settings.tolerance() * reference {
            self.stop = Some(Termination::RelativeGradient);
            return;
        }
        let w = super::WINDOW as usize;
        let n = self.best_costs.len();
        if n > w {
            let (then, now) = (self.best_costs[n - 1 - w], self.best_costs[n - 1]);
            if then - now <= super::NO_PROGRESS * now.abs() {
                self.stop = Some(Termination::NoProgress);
            }
        }
    }

    /// The outcome, from the best accepted point (the last one unless the cost rose
    /// after the best) and argmin's final state.
    pub fn finish<P>(self, state: &State<P>) -> Outcome {
        let termination = match (&self.stop, &state.termination_status) {
            (Some(t), _) => t.clone(),
            (None, TerminationStatus::Terminated(TerminationReason::MaxItersReached)) => Termination::MaxIterations,
            (None, TerminationStatus::Terminated(TerminationReason::SolverExit(why))) => Termination::LineSearchFailed(why.clone()),
            (None, TerminationStatus::Terminated(TerminationReason::Interrupt)) => Termination::Interrupted,
            (None, other) => Termination::LineSearchFailed(format!("argmin stopped: {other:?}")),
        };
        let evaluations = self.evals.count.get();
        let last = (self.iteration, self.cost);
        // A last cost above the best by no more than the cost's round-off is the same
        // cost: the last point is handed back (newton-tr's steps below the round-off,
        // judged by the gradient, may raise the computed cost by that much).
        let (params, cost, grad, returned_iteration) = match self.best {
            Some((p, c, g, i)) if c < self.cost - super::newton::ROUND_OFF * c.abs() => (p, c, g, i),
            _ => (self.point, self.cost, self.grad, self.iteration),
        };
        Outcome {
            method: Method::Bb,
            gradient_norm: norm(&grad),
            params,
            cost,
            returned_iteration,
            last,
            iterations: self.iteration,
            cost_evaluations: evaluations,
            gradient_evaluations: evaluations,
            diverged_trials: self.evals.diverged.get(),
            resets: self.resets,
            hessian_products: self.evals.products.get(),
            seconds: self.started.elapsed().as_secs_f64(),
            termination,
            log: self.log,
        }
    }
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn is_descent_failure(msg: &str) -> bool {
    msg.contains("descent direction")
}

type State<P> = IterState<P, P, (), (), (), f64>;

impl<'a, O, S, P> Solver<Counted<'a, O, P>, State<P>> for Monitor<'a, S>
where
    O: Objective + ?Sized,
    P: Params,
    S: Solver<Counted<'a, O, P>, State<P>>,
{
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn init(&mut self, problem: &mut Problem<Counted<'a, O, P>>, state: State<P>) -> Result<(State<P>, Option<KV>), Error> {
        let p = state
            .param
            .as_ref()
            .ok_or_else(|| Error::msg("no initial parameters"))?
            .values()
            .to_vec();
        let (c, g) = evaluate(problem, &p)?;
        if !c.is_finite() {
            return Err(Error::msg("the closed loop diverges at the initial gain: its cost is infinite"));
        }
        (self.point, self.cost, self.grad) = (p, c, g.clone());
        self.first_gradient = norm(&self.grad);
        self.best_costs.push(c);
        self.record(0.0, String::new());
        self.check_gradient();
        let (seen, g) = self.evals.seen(c, &g)?;
        let state = state.cost(seen).gradient(P::from_values(g));
        self.inner.init(problem, state)
    }

    fn next_iter(&mut self, problem: &mut Problem<Counted<'a, O, P>>, state: State<P>) -> Result<(State<P>, Option<KV>), Error> {
        let mut note = String::new();
        let (iter, max_iters) = (state.iter, state.max_iters);
        // The iteration's window: its evaluations are capped, a stop request ends it.
        self.evals.open_iteration();
        // argmin's quasi-Newton solvers take the problem for their line search and do
        // not hand it back when the search fails: keep a handle to put back.
        let spare = problem.problem.as_ref().map(Counted::again);
        let mut outcome = self.inner.next_iter(problem, state);
        if problem.problem.is_none() {
            problem.problem = spare;
        }
        let failure = match &outcome {
            Err(e) => Some(e.to_string()),
            Ok((s, _)) => match &s.termination_status {
                TerminationStatus::Terminated(TerminationReason::SolverExit(why)) => Some(why.clone()),
                _ => None,
            },
        };
        if let Some(why) = failure {
            match &self.fresh {
                Some(fresh) if is_descent_failure(&why) => {
                    self.resets += 1;
                    note = "not a descent direction: quasi-Newton memory reset, step along -g".into();
                    self.inner = fresh();
                    // A clean state at the last accepted point (the failed one may have lost it).
                    let (seen, g) = self.evals.seen(self.cost, &self.grad)?;
                    let mut restored = State::new()
                        .param(P::from_values(self.point.clone()))
                        .cost(seen)
                        .gradient(P::from_values(g))
                        .max_iters(max_iters);
                    restored.iter = iter;
                    outcome = self.inner.next_iter(problem, restored);
                }
                _ => {}
            }
        }
        self.evals.close_iteration();
        let (mut state, kv) = match outcome {
            Ok(r) => r,
            Err(e) => {
                // Keep the last accepted point: the failure ends the run, not the result.
                self.stop = Some(self.failed(e.to_string()));
                let mut kept = State::new()
                    .param(P::from_values(self.point.clone()))
                    .cost(self.cost)
                    .max_iters(max_iters);
                kept.iter = iter;
                return Ok((kept, None));
            }
        };
        if let TerminationStatus::Terminated(TerminationReason::SolverExit(why)) = &state.termination_status {
            // The solver gave up in this iteration: the last accepted point stands.
            self.stop = Some(self.failed(why.clone()));
            return Ok((state.param(P::from_values(self.point.clone())), kv));
        }
        let p = match state.param.as_ref() {
            Some(p) if p.values().iter().all(|v| v.is_finite()) => p.values().to_vec(),
            Some(_) => {
                self.stop = Some(Termination::LineSearchFailed(
                    "the solver proposed a gain with non-finite entries".into(),
                ));
                return Ok((state.param(P::from_values(self.point.clone())), kv));
            }
            None => {
                self.stop
                    .get_or_insert(Termination::LineSearchFailed("the solver returned no point".into()));
                return Ok((state.param(P::from_values(self.point.clone())), kv));
            }
        };
        let (c, g) = evaluate(problem, &p)?;
        if !c.is_finite() || c >= DIVERGED_COST {
            // A line search that ended on a diverged trial: keep the last accepted point.
            self.stop = Some(Termination::LineSearchFailed(
                "the step ended at a gain whose closed loop diverges".into(),
            ));
            return Ok((state.param(P::from_values(self.point.clone())), kv));
        }
        let seen = match self.evals.seen_cost(c) {
            Ok(seen) => seen,
            Err(e) => {
                // ln J of J <= 0: the point cannot be handed to the solver; keep the last one.
                self.stop = Some(Termination::LineSearchFailed(e.to_string()));
                return Ok((state.param(P::from_values(self.point.clone())), kv));
            }
        };
        if let Some(extra) = kv.as_ref().and_then(|kv| kv.get("note")).and_then(|v| v.get_string()) {
            if !extra.is_empty() {
                note = if note.is_empty() { extra } else { format!("{note}; {extra}") };
            }
        }
        let step: f64 = p.iter().zip(&self.point).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
        let previous = self.cost;
        if c > previous && self.best.as_ref().is_none_or(|b| previous < b.1) {
            // The cost rises (a nonmonotone step): keep the point it rises from.
            self.best = Some((self.point.clone(), previous, self.grad.clone(), self.iteration));
        }
        (self.point, self.cost, self.grad) = (p, c, g);
        self.iteration += 1;
        self.record(step, note);
        if self.stop.is_none() {
            self.check_gradient();
        }
        let best = self.best_costs.last().map_or(c, |b| b.min(c));
        self.best_costs.push(best);
        if self.stop.is_none() && self.settings.rule().met(previous, c, self.settings.tolerance()) {
            self.stop = Some(Termination::CostChange);
        }
        if self.stop.is_none() && self.settings.rule() == super::StopRule::Stationary {
            self.check_stationary();
        }
        state.cost = seen;
        Ok((state, kv))
    }

    fn terminate(&mut self, state: &State<P>) -> TerminationStatus {
        if self.stop.is_some() {
            return TerminationStatus::Terminated(TerminationReason::SolverConverged);
        }
        self.inner.terminate(state)
    }
}

fn evaluate<O: Objective + ?Sized, P>(problem: &Problem<Counted<'_, O, P>>, p: &[f64]) -> Result<(f64, Vec<f64>), Error> {
    let counted = problem.problem.as_ref().ok_or_else(|| Error::msg("argmin lost the problem"))?;
    counted.evaluate(p)
}
