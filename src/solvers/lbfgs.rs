//! # Limited-memory BFGS with an in-place two-loop recursion
//!
//! **What it does.** The same iteration as argmin's `LBFGS` (Nocedal & Wright algorithm
//! 7.5): `x_{k+1} = x_k + a_k d_k` with `d_k = -H_k g_k` from the two-loop recursion over
//! the last `m` pairs `s_i = x_{i+1} - x_i`, `y_i = g_{i+1} - g_i`, `H_k^0 = gamma I`,
//! `gamma = s'y / y'y` of the newest pair (eq. 7.20), and `a_k` from argmin's
//! More-Thuente line search. What differs is the bookkeeping, which dominates when
//! evaluations are cheap and vectors long (single shooting: 36 018 parameters): the
//! recursion runs on one buffer with each update fused with the next dot product (one
//! pass over `q` per stored pair per loop), and the oldest pair's buffers are reused for
//! the newest, so an iteration allocates only the direction the line search takes.
//! argmin's version allocates and copies a vector per vector operation.
//!
//! Choices, logged when they act:
//! - the first step is along `-g_0` with initial trial length `first_step` (default
//!   0.1 in parameter space), as in [`Bfgs`](super::Bfgs);
//! - a pair with `y's <= 1e-12 |s| |y|` is not stored;
//! - a direction with `g'd >= 0` (round-off) clears the memory and restarts along `-g`.
//!
//! **Requirements.** A `CostFunction + Gradient` over `Vec<f64>`.
//!
//! **Reference.** J. Nocedal, S. J. Wright, Numerical Optimization, 2nd ed., Springer
//! 2006, section 7.2, algorithms 7.4 and 7.5.

use super::dot;
use crate::error::{Error, Result};
use argmin::core::{CostFunction, Gradient, IterState, Problem, Solver, State as _, TerminationReason, KV};
use std::collections::VecDeque;

type State = IterState<Vec<f64>, Vec<f64>, (), (), (), f64>;

/// One stored pair with `rho = 1 / y's`.
#[derive(Clone, Debug)]
struct Pair {
    s: Vec<f64>,
    y: Vec<f64>,
    rho: f64,
    /// `y'y`, for the initial scaling `gamma`.
    yy: f64,
}

/// L-BFGS with an allocation-free two-loop recursion; see the module docs.
#[derive(Clone, Debug)]
pub struct InPlaceLbfgs {
    memory: usize,
    first_step: f64,
    wolfe: (f64, f64),
    /// Oldest first.
    pairs: VecDeque<Pair>,
    /// Buffers for the next pair (the dropped oldest, or a refused one).
    spare: Option<Pair>,
    /// Step length scale of the steepest-descent direction used while memory is empty.
    scale: f64,
}

impl PartialEq for InPlaceLbfgs {
    fn eq(&self, other: &Self) -> bool {
        (self.memory, self.first_step, self.wolfe) == (other.memory, other.first_step, other.wolfe)
    }
}

impl InPlaceLbfgs {
    /// Memory `m >= 1`, first trial step 0.1, Wolfe constants (1e-4, 0.9).
    pub fn new(memory: usize) -> Result<Self> {
        if memory == 0 {
            return Err(Error::invalid("lbfgs", "memory", "expected at least 1 stored pair, found 0"));
        }
        Ok(InPlaceLbfgs {
            memory,
            first_step: 0.1,
            wolfe: (1e-4, 0.9),
            pairs: VecDeque::with_capacity(memory),
            spare: None,
            scale: 1.0,
        })
    }

    /// Wolfe constants of the line search, `0 < c1 < c2 < 1`.
    pub fn with_wolfe(mut self, c1: f64, c2: f64) -> Result<Self> {
        if !(0.0 < c1 && c1 < c2 && c2 < 1.0) {
            return Err(Error::invalid(
                "lbfgs",
                "wolfe",
                format!("expected 0 < c1 < c2 < 1, found c1 = {c1}, c2 = {c2}"),
            ));
        }
        self.wolfe = (c1, c2);
        Ok(self)
    }

    /// Empty memory: the next step is along `-g` with trial length `first_step`.
    fn restart(&mut self, g: &[f64]) {
        self.pairs.clear();
        self.scale = self.first_step / dot(g, g).sqrt().max(f64::MIN_POSITIVE);
    }

    /// `d = -H g` by the two-loop recursion (algorithm 7.4).
    fn direction(&self, g: &[f64]) -> Vec<f64> {
        let Some(newest) = self.pairs.back() else {
            return g.iter().map(|v| -self.scale * v).collect();
        };
        let m = self.pairs.len();
        let mut q = g.to_vec();
        let mut alpha = vec![0.0; m];
        // Newest to oldest: alpha_i = rho_i s_i'q, q -= alpha_i y_i (fused with the next dot).
        let mut sq = dot(&newest.s, &q);
        for i in (0..m).rev() {
            let p = &self.pairs[i];
            alpha[i] = p.rho * sq;
            let next = if i > 0 { Some(&self.pairs[i - 1].s[..]) } else { None };
            sq = update_and_dot(&mut q, -alpha[i], &p.y, next);
        }
        let gamma = 1.0 / (newest.rho * newest.yy);
        // Oldest to newest: beta = rho_i y_i'r, r += (alpha_i - beta) s_i, on r = gamma q.
        let mut yr = gamma * dot(&self.pairs[0].y, &q);
        q.iter_mut().for_each(|v| *v *= -gamma);
        for i in 0..m {
            let p = &self.pairs[i];
            let beta = p.rho * yr;
            let next = self.pairs.get(i + 1).map(|n| &n.y[..]);
            // q holds -r, so the update and the next dot change sign.
            yr = -update_and_dot(&mut q, -(alpha[i] - beta), &p.s, next);
        }
        q
    }

    /// Stores the pair `(x1 - x, g1 - g)`; false when it fails the curvature test.
    fn remember(&mut self, x: &[f64], x1: &[f64], g: &[f64], g1: &[f64]) -> bool {
        let mut pair = self.spare.take().unwrap_or_else(|| Pair {
            s: vec![0.0; x.len()],
            y: vec![0.0; x.len()],
            rho: 0.0,
            yy: 0.0,
        });
        // s, y and their three products in one pass.
        let (mut ss, mut yy, mut sy) = (0.0, 0.0, 0.0);
        for ((si, yi), ((a, b), (c, d))) in pair.s.iter_mut().zip(pair.y.iter_mut()).zip(x1.iter().zip(x).zip(g1.iter().zip(g))) {
            *si = a - b;
            *yi = c - d;
            ss += *si * *si;
            yy += *yi * *yi;
            sy += *si * *yi;
        }
        if !(sy > 1e-12 * ss.sqrt() * yy.sqrt()) {
            self.spare = Some(pair);
            return false;
        }
        (pair.rho, pair.yy) = (1.0 / sy, yy);
        self.pairs.push_back(pair);
        if self.pairs.len() > self.memory {
            self.spare = self.pairs.pop_front();
        }
        true
    }
}

/// `q += c v`, then `w'q` (0 without `w`): one pass over `q`.
fn update_and_dot(q: &mut [f64], c: f64, v: &[f64], w: Option<&[f64]>) -> f64 {
    const LANES: usize = 8;
    match w {
        None => {
            q.iter_mut().zip(v).for_each(|(qi, vi)| *qi += c * vi);
            0.0
        }
        Some(w) => {
            let mut acc = [0.0; LANES];
            let (qc, vc, wc) = (q.chunks_exact_mut(LANES), v.chunks_exact(LANES), w.chunks_exact(LANES));
            let head = qc.len() * LANES;
            for ((qs, vs), ws) in qc.zip(vc).zip(wc) {
                for l in 0..LANES {
                    qs[l] += c * vs[l];
                    acc[l] += ws[l] * qs[l];
                }
            }
            let mut tail = 0.0;
            for i in head..q.len() {
                q[i] += c * v[i];
                tail += w[i] * q[i];
            }
            acc.iter().sum::<f64>() + tail
        }
    }
}

impl<O> Solver<O, State> for InPlaceLbfgs
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>>,
{
    fn name(&self) -> &str {
        "L-BFGS (in place)"
    }

    fn init(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, cost, grad) = super::start_point(problem, &mut state, "L-BFGS")?;
        self.restart(&grad);
        Ok((state.param(x).cost(cost).gradient(grad), None))
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, g) = super::current_point(&mut state, "L-BFGS")?;
        let cost = state.cost;
        let mut notes = Vec::new();
        let mut d = self.direction(&g);
        if dot(&d, &g) >= 0.0 {
            self.restart(&g);
            d = self.direction(&g);
            notes.push("not a descent direction: memory cleared".to_string());
        }
        let (x1, cost1, g1) = match super::wolfe_step(problem, (&x, cost, &g), d, self.wolfe, "L-BFGS")? {
            Ok(step) => step,
            Err(why) => return Ok((state.param(x).gradient(g).terminate_with(TerminationReason::SolverExit(why)), None)),
        };
        if !self.remember(&x, &x1, &g, &g1) {
            notes.push("pair not stored: y's <= 0".to_string());
        }
        let kv = argmin::kv!("note" => notes.join("; "););
        Ok((state.param(x1).cost(cost1).gradient(g1), Some(kv)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fused two-loop recursion equals the textbook one (algorithm 7.4) written
    /// out with separate dots and updates.
    #[test]
    fn two_loop_recursion_matches_the_textbook_form() {
        let n = 37;
        let mut l = InPlaceLbfgs::new(3).unwrap();
        let v = |seed: usize| -> Vec<f64> { (0..n).map(|i| (((i + 1) * (seed + 3) * 7919) % 101) as f64 / 50.0 - 1.0).collect() };
        for p in 0..5 {
            // Positive curvature: y = D s with D diagonal positive.
            let s = v(p);
            let y: Vec<f64> = s.iter().enumerate().map(|(i, si)| (1.0 + i as f64 / 10.0) * si).collect();
            let zero = vec![0.0; n];
            assert!(l.remember(&zero, &s, &zero, &y));
        }
        assert_eq!(l.pairs.len(), 3, "memory keeps the newest 3");
        let g = v(11);
        let got = l.direction(&g);
        let mut q = g.clone();
        let mut alpha = [0.0; 3];
        for i in (0..3).rev() {
            let p = &l.pairs[i];
            alpha[i] = p.rho * dot(&p.s, &q);
            q.iter_mut().zip(&p.y).for_each(|(a, b)| *a -= alpha[i] * b);
        }
        let last = &l.pairs[2];
        let gamma = dot(&last.s, &last.y) / dot(&last.y, &last.y);
        let mut r: Vec<f64> = q.iter().map(|a| gamma * a).collect();
        for i in 0..3 {
            let p = &l.pairs[i];
            let beta = p.rho * dot(&p.y, &r);
            r.iter_mut().zip(&p.s).for_each(|(a, b)| *a += (alpha[i] - beta) * b);
        }
        for (a, b) in got.iter().zip(&r) {
            assert!((a + b).abs() < 1e-12 * b.abs().max(1.0), "{a} vs {}", -b);
        }
        // A pair without positive curvature is refused.
        let s = v(1);
        let y: Vec<f64> = s.iter().map(|a| -a).collect();
        assert!(!l.remember(&vec![0.0; n], &s, &vec![0.0; n], &y));
    }

    #[test]
    fn builders_reject_bad_values() {
        assert!(InPlaceLbfgs::new(0).is_err());
        assert!(InPlaceLbfgs::new(5).unwrap().with_wolfe(0.5, 0.5).is_err());
    }
}
