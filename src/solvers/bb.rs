//! # Barzilai-Borwein gradient descent
//!
//! **What it does.** Steps along the negative gradient, `x_{k+1} = x_k - a_k g_k`, with
//! the step of Barzilai and Borwein (paper eq. 20), `a_k = s^T s / s^T y` where
//! `s = x_k - x_{k-1}` and `y = g_k - g_{k-1}`.
//!
//! The step as printed is unsafe (spec §6); the safeguards, each documented on its
//! builder:
//! - **first step**: there is no previous iterate, so `a_0 = first_step / |g_0|` (a
//!   step of length `first_step`, default 0.1);
//! - **curvature**: when `s^T y <= 0` the quotient is negative or undefined; the step is
//!   then `|s| / |y|` (the magnitude of the geometric mean of the two BB steps);
//! - **bounds**: every step is clamped to `[step_min, step_max]`;
//! - **non-monotone acceptance** (Grippo, Lampariello, Lucidi 1986): a trial is accepted
//!   when `J(trial) <= max(J over the last memory accepted iterates) - c a |g|^2`;
//!   otherwise the step is multiplied by `shrink` and the trial re-evaluated;
//! - **divergence**: a trial whose closed loop diverges has cost `+inf` (seen here as
//!   [`DIVERGED_COST`]) and is rejected like any other.
//!
//! Every trial, accepted or not, is one evaluation and is counted by the monitor.
//!
//! **Requirements.** A `CostFunction + Gradient` over `Vec<f64>`; the cost may be
//! infinite but not NaN.
//!
//! **References.** J. Barzilai, J. M. Borwein, Two-point step size gradient methods, IMA
//! J. Numer. Anal. 8 (1988) 141-148. L. Grippo, F. Lampariello, S. Lucidi, A nonmonotone
//! line search technique for Newton's method, SIAM J. Numer. Anal. 23 (1986) 707-716.
//! M. Raydan, The Barzilai and Borwein gradient method for the large scale unconstrained
//! minimization problem, SIAM J. Optim. 7 (1997) 26-33.

use super::adapter::DIVERGED_COST;
use super::dot;
use crate::error::{Error, Result};
use argmin::core::{CostFunction, Gradient, IterState, Problem, Solver, State as _, TerminationReason, KV};
use std::collections::VecDeque;

type State = IterState<Vec<f64>, Vec<f64>, (), (), (), f64>;

/// Gradient descent with the safeguarded Barzilai-Borwein step; see the module docs.
#[derive(Clone, Debug, PartialEq)]
pub struct BarzilaiBorwein {
    first_step: f64,
    memory: usize,
    sufficient_decrease: f64,
    shrink: f64,
    max_backtracks: usize,
    step_min: f64,
    step_max: f64,
    /// Step for the next iteration (None before the first).
    step: Option<f64>,
    /// Costs of the last `memory` accepted iterates.
    history: VecDeque<f64>,
}

impl Default for BarzilaiBorwein {
    fn default() -> Self {
        Self::new()
    }
}

impl BarzilaiBorwein {
    /// Defaults: first step length 0.1, GLL memory 10, sufficient decrease 1e-4, shrink
    /// 0.5, at most 60 backtracks, steps clamped to [1e-30, 1e30].
    pub fn new() -> Self {
        BarzilaiBorwein {
            first_step: 0.1,
            memory: 10,
            sufficient_decrease: 1e-4,
            shrink: 0.5,
            max_backtracks: 60,
            step_min: 1e-30,
            step_max: 1e30,
            step: None,
            history: VecDeque::new(),
        }
    }

    /// Length of the first trial step.
    pub fn first_step(&self) -> f64 {
        self.first_step
    }

    /// Costs in the non-monotone test.
    pub fn memory(&self) -> usize {
        self.memory
    }

    /// `(sufficient_decrease, shrink)`.
    pub fn acceptance(&self) -> (f64, f64) {
        (self.sufficient_decrease, self.shrink)
    }

    /// `(step_min, step_max)`.
    pub fn bounds(&self) -> (f64, f64) {
        (self.step_min, self.step_max)
    }

    /// Length `|x_1 - x_0|` of the first trial step, finite and > 0.
    pub fn with_first_step(mut self, length: f64) -> Result<Self> {
        self.first_step = Error::positive("bb", "first_step", length)?;
        Ok(self)
    }

    /// Number of past costs in the non-monotone test (1 = monotone Armijo), >= 1.
    pub fn with_memory(mut self, memory: usize) -> Result<Self> {
        if memory == 0 {
            return Err(Error::invalid("bb", "memory", "expected at least 1, found 0"));
        }
        self.memory = memory;
        Ok(self)
    }

    /// Sufficient-decrease constant `c` in (0, 1) and backtracking factor in (0, 1).
    pub fn with_acceptance(mut self, sufficient_decrease: f64, shrink: f64) -> Result<Self> {
        if !(0.0 < sufficient_decrease && sufficient_decrease < 1.0 && 0.0 < shrink && shrink < 1.0) {
            return Err(Error::invalid(
                "bb",
                "acceptance",
                format!("expected c and shrink in (0, 1), found c = {sufficient_decrease}, shrink = {shrink}"),
            ));
        }
        self.sufficient_decrease = sufficient_decrease;
        self.shrink = shrink;
        Ok(self)
    }

    /// Bounds on the step, `0 < step_min < step_max`.
    pub fn with_bounds(mut self, step_min: f64, step_max: f64) -> Result<Self> {
        if !(0.0 < step_min && step_min < step_max && step_max.is_finite()) {
            return Err(Error::invalid(
                "bb",
                "bounds",
                format!("expected 0 < min < max < inf, found [{step_min}, {step_max}]"),
            ));
        }
        self.step_min = step_min;
        self.step_max = step_max;
        Ok(self)
    }

    fn clamp(&self, a: f64) -> f64 {
        a.clamp(self.step_min, self.step_max)
    }
}

impl<O> Solver<O, State> for BarzilaiBorwein
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>>,
{
    fn name(&self) -> &str {
        "Barzilai-Borwein"
    }

    fn init(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, cost, grad) = super::start_point(problem, &mut state, "Barzilai-Borwein")?;
        self.step = None;
        self.history.clear();
        self.history.push_back(cost);
        Ok((state.param(x).cost(cost).gradient(grad), None))
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, g) = super::current_point(&mut state, "Barzilai-Borwein")?;
        let gg = dot(&g, &g);
        let mut step = match self.step {
            Some(a) => a,
            None => self.clamp(self.first_step / gg.sqrt()),
        };
        let reference = self.history.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut trial = vec![0.0; x.len()];
        let mut backtracks = 0;
        let mut diverged = 0;
        let cost = loop {
            for ((t, xi), gi) in trial.iter_mut().zip(&x).zip(&g) {
                *t = xi - step * gi;
            }
            let c = problem.cost(&trial)?;
            if c >= DIVERGED_COST {
                diverged += 1;
            } else if c <= reference - self.sufficient_decrease * step * gg {
                break c;
            }
            if backtracks == self.max_backtracks || step * self.shrink < self.step_min {
                let why = format!("no acceptable step after {backtracks} backtracks (last step {step:e})");
                return Ok((state.param(x).gradient(g).terminate_with(TerminationReason::SolverExit(why)), None));
            }
            step *= self.shrink;
            backtracks += 1;
        };
        let grad = problem.gradient(&trial)?;
        let s: Vec<f64> = trial.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = grad.iter().zip(&g).map(|(a, b)| a - b).collect();
        let (ss, sy, yy) = (dot(&s, &s), dot(&s, &y), dot(&y, &y));
        let mut notes = Vec::new();
        if backtracks > 0 {
            notes.push(format!("{backtracks} backtracks ({diverged} diverged trials)"));
        }
        let next = if sy > 0.0 {
            ss / sy
        } else {
            notes.push("s'y <= 0: step |s|/|y|".to_string());
            if yy > 0.0 {
                (ss / yy).sqrt()
            } else {
                step
            }
        };
        self.step = Some(self.clamp(next));
        self.history.push_back(cost);
        while self.history.len() > self.memory {
            self.history.pop_front();
        }
        let kv = argmin::kv!("step" => step; "note" => notes.join("; "););
        Ok((state.param(trial).cost(cost).gradient(grad), Some(kv)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builders_reject_bad_values() {
        assert!(BarzilaiBorwein::new().with_first_step(0.0).is_err());
        assert!(BarzilaiBorwein::new().with_first_step(f64::NAN).is_err());
        assert!(BarzilaiBorwein::new().with_memory(0).is_err());
        assert!(BarzilaiBorwein::new().with_acceptance(0.0, 0.5).is_err());
        assert!(BarzilaiBorwein::new().with_acceptance(1e-4, 1.0).is_err());
        assert!(BarzilaiBorwein::new().with_bounds(1.0, 0.5).is_err());
        assert!(BarzilaiBorwein::new().with_bounds(1e-8, 1e8).is_ok());
    }
}
