//! argmin's Hager-Zhang line search behind a bracketing phase of ours.
//!
//! argmin 0.11's `HagerZhangLineSearch` starts from the fixed bracket `[eps, 1e5]` along
//! the unnormalised search direction and has no bracketing phase of its own (Hager and
//! Zhang's B1-B3). On a feedback objective the far end of that bracket is a gain whose
//! closed loop diverges: its cost is our large finite stand-in and its gradient zero,
//! so both of HZ's secant points carry the same zero slope, the secant step is `0/0 =
//! NaN`, and the search evaluates NaN gains for ever (its nested executor has no
//! iteration limit). [`BracketedHagerZhang`] finds a finite bracket first, as the
//! paper's procedure does, then hands `[0, b]` to argmin's search and caps its
//! iterations; the evaluation window of the monitor caps the whole iteration too.

use super::adapter::{Params, DIVERGED_COST};
use argmin::core::{CostFunction, Error, Gradient, IterState, LineSearch, Problem, Solver, TerminationReason, TerminationStatus, KV};
use argmin::solver::linesearch::HagerZhangLineSearch;

/// Iterations of argmin's search after the bracket is found. On the bundled problems the
/// search meets its Wolfe test within a few iterations once the bracket is finite; a
/// search still going after this many has stalled on a flat or noisy slope.
pub const HZ_ITERATIONS: u64 = 30;

/// Factor by which a trial step grows while the slope stays negative, and shrinks while
/// the cost is diverged (the usual backtracking and expansion constants).
const GROW: f64 = 5.0;
const SHRINK: f64 = 0.1;
/// Trials of each phase (growth, shrinking, bisection) before giving up on it.
const TRIALS: usize = 40;

#[derive(Clone)]
pub(crate) struct BracketedHagerZhang<P> {
    inner: HagerZhangLineSearch<P, P, f64>,
    direction: Option<P>,
    initial: f64,
    iterations: u64,
    /// argmin's search proposed a NaN step (its S2/S3 secant of a point with itself):
    /// the search ends at the best point it has.
    stalled: bool,
    /// The start, and the lowest trial of the bracketing phase below `phi(0)`: (x, d,
    /// alpha, phi(alpha)), the search's result when argmin's stalls above it.
    fallback: Option<(Vec<f64>, Vec<f64>, f64, f64)>,
}

impl<P> BracketedHagerZhang<P>
where
    P: Clone + argmin_math::ArgminScaledAdd<P, f64, P> + argmin_math::ArgminDot<P, f64>,
{
    pub fn new() -> Self {
        BracketedHagerZhang {
            inner: HagerZhangLineSearch::new(),
            direction: None,
            initial: 1.0,
            iterations: 0,
            stalled: false,
            fallback: None,
        }
    }
}

impl<P: Clone> LineSearch<P, f64> for BracketedHagerZhang<P>
where
    HagerZhangLineSearch<P, P, f64>: LineSearch<P, f64>,
{
    fn search_direction(&mut self, d: P) {
        self.direction = Some(d.clone());
        self.inner.search_direction(d);
    }

    fn initial_step_length(&mut self, alpha: f64) -> Result<(), Error> {
        if !(alpha.is_finite() && alpha > 0.0) {
            return Err(Error::msg(format!("Hager-Zhang: initial step {alpha} is not a positive number")));
        }
        self.initial = alpha;
        Ok(())
    }
}

/// `phi(alpha) = f(x + alpha d)` and `phi'(alpha) = d . grad f(x + alpha d)`.
fn phi<O, P>(problem: &mut Problem<O>, x: &[f64], d: &[f64], alpha: f64) -> Result<(f64, f64), Error>
where
    O: CostFunction<Param = P, Output = f64> + Gradient<Param = P, Gradient = P>,
    P: Params,
{
    let p = P::from_values(x.iter().zip(d).map(|(a, b)| a + alpha * b).collect());
    let f = problem.cost(&p)?;
    let g = problem.gradient(&p)?;
    Ok((f, g.values().iter().zip(d).map(|(a, b)| a * b).sum()))
}

type LsState<P> = IterState<P, P, (), (), (), f64>;

impl<O, P> Solver<O, LsState<P>> for BracketedHagerZhang<P>
where
    O: CostFunction<Param = P, Output = f64> + Gradient<Param = P, Gradient = P>,
    P: Params + argmin_math::ArgminScaledAdd<P, f64, P> + argmin_math::ArgminDot<P, f64>,
    HagerZhangLineSearch<P, P, f64>: Solver<O, LsState<P>>,
{
    fn name(&self) -> &str {
        "Hager-Zhang line search (argmin's, bracketed)"
    }

    fn init(&mut self, problem: &mut Problem<O>, state: LsState<P>) -> Result<(LsState<P>, Option<KV>), Error> {
        let x = state
            .param
            .as_ref()
            .ok_or_else(|| Error::msg("Hager-Zhang: no initial point"))?
            .values()
            .to_vec();
        let d = self
            .direction
            .as_ref()
            .ok_or_else(|| Error::msg("Hager-Zhang: no search direction"))?
            .values()
            .to_vec();
        let (f0, s0) = phi(problem, &x, &d, 0.0)?;
        if !(s0 < 0.0) {
            return Err(Error::msg("Hager-Zhang: the search direction is not a descent direction"));
        }
        let eps = 1e-6 * f0.abs();
        let mut best = (0.0, f0);
        let mut phi = |problem: &mut Problem<O>, alpha: f64| -> Result<(f64, f64), Error> {
            let r = phi(problem, &x, &d, alpha)?;
            if r.0 < best.1 {
                best = (alpha, r.0);
            }
            Ok(r)
        };
        let diverged = |f: f64| !(f < DIVERGED_COST);
        // Shrink a diverged first trial until it is finite.
        let mut alpha = self.initial;
        let mut at = phi(problem, alpha)?;
        let mut tries = 0;
        while diverged(at.0) {
            tries += 1;
            if tries > TRIALS {
                return Err(Error::msg("Hager-Zhang: every trial step along the direction diverges"));
            }
            alpha *= SHRINK;
            at = phi(problem, alpha)?;
        }
        // Grow while the cost still falls with a negative slope (B1-B3): the far end b
        // is the first finite trial with phi'(b) >= 0 or phi(b) > phi(0) + eps; a diverged
        // growth step is bisected back to such a finite point.
        let (mut lo, mut b) = (alpha, alpha);
        let rising = |(f, s): (f64, f64)| s >= 0.0 || f > f0 + eps;
        if rising(at) {
            // The first finite trial is already past the minimiser: it is the far end;
            // backtrack for an interior point with a lower cost than the start.
            let mut inner = alpha;
            for _ in 0..TRIALS {
                inner *= SHRINK;
                if phi(problem, inner)?.0 < f0 {
                    lo = inner;
                    break;
                }
            }
        }
        let mut grow = 0;
        while !rising(at) && grow < TRIALS {
            grow += 1;
            lo = b;
            let next = b * GROW;
            let tn = phi(problem, next)?;
            if !diverged(tn.0) {
                (b, at) = (next, tn);
                continue;
            }
            let mut hi = next;
            for _ in 0..TRIALS {
                let mid = 0.5 * (lo + hi);
                let tm = phi(problem, mid)?;
                if diverged(tm.0) {
                    hi = mid;
                } else if rising(tm) {
                    b = mid;
                    break;
                } else {
                    lo = mid;
                    b = mid;
                }
            }
            break;
        }
        let c = if lo > 0.0 && lo < b { lo } else { 0.5 * b };
        self.fallback = (best.0 > 0.0).then(|| (x.clone(), d.clone(), best.0, best.1));
        self.iterations = 0;
        self.stalled = false;
        self.inner = std::mem::take(&mut self.inner).with_bounds(0.0, b)?;
        LineSearch::<P, f64>::initial_step_length(&mut self.inner, c)?;
        self.inner.init(problem, state)
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, state: LsState<P>) -> Result<(LsState<P>, Option<KV>), Error> {
        self.iterations += 1;
        // argmin's S2/S3 take the secant of a point with itself when the first secant
        // lands on the bracket's end (U0 leaves the bracket as it was): 0/0. The
        // evaluation of that NaN step is refused (see `Evaluations::refusal`); end the
        // search at its best point instead of failing the iteration.
        match self.inner.next_iter(problem, state.clone()) {
            Err(e) if e.to_string().contains(super::adapter::NON_FINITE) => {
                self.stalled = true;
                match &self.fallback {
                    Some((x, d, alpha, f)) if *f < state.cost => {
                        let p = P::from_values(x.iter().zip(d).map(|(a, b)| a + alpha * b).collect());
                        Ok((state.param(p).cost(*f), None))
                    }
                    _ => Ok((state, None)),
                }
            }
            other => other,
        }
    }

    fn terminate(&mut self, state: &LsState<P>) -> TerminationStatus {
        if self.stalled || self.iterations >= HZ_ITERATIONS {
            return TerminationStatus::Terminated(TerminationReason::MaxItersReached);
        }
        self.inner.terminate(state)
    }
}
