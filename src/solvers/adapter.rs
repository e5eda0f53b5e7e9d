//! The one place an [`Objective`] becomes an argmin problem.
//!
//! argmin asks for the cost and the gradient separately, often at the same point
//! (the line searches ask for both at every trial, the solvers again at the accepted
//! point). One evaluation of the feedback objective gives both for little more than
//! the price of one, so [`Counted`] always computes both and caches the last point.
//! It counts real evaluations, not argmin's calls.

use super::CostScale;
use crate::objective::Objective;
use argmin::core::{CostFunction, Error, Gradient};
use std::cell::{Cell, RefCell};

/// The cost argmin sees at a point whose closed loop diverged (true cost `+inf`).
///
/// argmin's line searches interpolate between trial costs and turn `inf` into NaN; a
/// large finite value makes them backtrack instead. It is far above any cost that is
/// not flagged as diverged (those stay below ~1e100, the divergence test being a state
/// growth of 1e50), and small enough that interpolation formulas do not overflow.
pub const DIVERGED_COST: f64 = 1e150;

/// A parameter vector argmin can work with: `Vec<f64>` for our own solvers,
/// nalgebra's `DVector<f64>` for argmin's (its dot products run with several
/// accumulators, so long vectors are not latency-bound).
pub(crate) trait Params: Clone {
    fn values(&self) -> &[f64];
    fn from_values(v: Vec<f64>) -> Self;
}

impl Params for Vec<f64> {
    fn values(&self) -> &[f64] {
        self
    }
    fn from_values(v: Vec<f64>) -> Self {
        v
    }
}

impl Params for nalgebra::DVector<f64> {
    fn values(&self) -> &[f64] {
        self.as_slice()
    }
    fn from_values(v: Vec<f64>) -> Self {
        nalgebra::DVector::from_vec(v)
    }
}

/// Evaluations one iteration may spend, its line search's trials included. An
/// iteration that needs more ends the run as a failed line search at the last accepted
/// point. The line searches need at most 7 on the bundled paper problems (sd, lbfgs and
/// bfgs from K = 0 on Table I start 0, Figure 1 and IV-C: the test
/// `one_iteration_needs_few_evaluations`), so this only stops searches that have lost
/// their way (argmin's Hager-Zhang on a NaN step, for one).
pub const ITERATION_EVALUATIONS: u64 = 200;

/// A point with its cost and gradient.
type Evaluated = (Vec<f64>, f64, Vec<f64>);

/// Evaluation counters and the last point, shared by the problem and the monitor.
#[derive(Debug, Default)]
pub(crate) struct Evaluations {
    pub count: Cell<u64>,
    pub diverged: Cell<u64>,
    /// Hessian-vector products.
    pub products: Cell<u64>,
    last: RefCell<Option<Evaluated>>,
    /// While an iteration runs: the count at which a new evaluation is refused
    /// (`None` outside iterations: the monitor's own evaluations are never refused).
    budget: Cell<Option<u64>>,
    /// The run's stop request, honoured between evaluations inside an iteration.
    stop: Option<super::StopToken>,
    /// What the solver sees of the cost (the monitor always sees `J`).
    scale: CostScale,
    /// With [`CostScale::Log`]: the point and gradient of the last Hessian-vector
    /// product, whose scaled form needs `g` (newton-tr's products at a point whose
    /// rejected trial step was evaluated after it).
    anchor: RefCell<Option<(Vec<f64>, Vec<f64>)>>,
}

/// What a refused evaluation's error says when the point has a NaN or infinite entry.
pub(crate) const NON_FINITE: &str = "the solver proposed a step with non-finite entries";

/// What a refused evaluation's error says when the run was interrupted.
pub(crate) const REFUSED_STOP: &str = "interrupted during the line search";

impl Evaluations {
    /// Counters for a run that watches `stop` and shows its solver the cost on `scale`.
    pub fn watching(stop: super::StopToken, scale: CostScale) -> Self {
        Evaluations {
            stop: Some(stop),
            scale,
            ..Default::default()
        }
    }

    /// The cost and gradient the solver sees at a point of cost `c` and gradient `g`:
    /// `J` and `g`, or `ln J` and `g / J`. A diverged point (`c` infinite) is
    /// [`DIVERGED_COST`] on either scale; `ln J` of `J <= 0` is an error.
    pub fn seen(&self, c: f64, g: &[f64]) -> Result<(f64, Vec<f64>), Error> {
        let seen = self.seen_cost(c)?;
        let g = match self.scale {
            CostScale::Log if c.is_finite() => g.iter().map(|v| v / c).collect(),
            _ => g.to_vec(),
        };
        Ok((seen, g))
    }

    /// The cost the solver sees (see [`Evaluations::seen`]).
    pub fn seen_cost(&self, c: f64) -> Result<f64, Error> {
        if !c.is_finite() {
            return Ok(DIVERGED_COST);
        }
        match self.scale {
            CostScale::Linear => Ok(c),
            CostScale::Log if c > 0.0 => Ok(c.ln()),
            CostScale::Log => Err(Error::msg(format!(
                "the cost reached J = {c:e}, and ln J needs J > 0 (solver.scale = \"log\"; \"linear\" minimises J itself)"
            ))),
        }
    }

    /// The size of a cost the solver sees, for round-off tests `|dJ| <= eps size`:
    /// `|J|` on the linear scale, 1 on the log scale (the round-off of `ln J` is the
    /// relative round-off of `J`).
    pub fn cost_size(&self, seen: f64) -> f64 {
        match self.scale {
            CostScale::Linear => seen.abs(),
            CostScale::Log => 1.0,
        }
    }

    /// The gradient at `p`, for the scaled Hessian-vector product: from the last point
    /// evaluated or the last product's point, else one more evaluation.
    fn gradient_for_product<O: Objective + ?Sized>(&self, obj: &O, p: &[f64]) -> Result<Vec<f64>, String> {
        if let Some((q, g)) = self.anchor.borrow().as_ref() {
            if q.as_slice() == p {
                return Ok(g.clone());
            }
        }
        let (_, g) = self.at(obj, p)?;
        *self.anchor.borrow_mut() = Some((p.to_vec(), g.clone()));
        Ok(g)
    }

    /// Opens an iteration's window: at most [`ITERATION_EVALUATIONS`] new evaluations.
    pub fn open_iteration(&self) {
        self.budget.set(Some(self.count.get() + ITERATION_EVALUATIONS));
    }

    /// Closes the window.
    pub fn close_iteration(&self) {
        self.budget.set(None);
    }

    /// Why a new evaluation at `p` may not run, if it may not.
    fn refusal(&self, p: &[f64]) -> Option<String> {
        if !p.iter().all(|v| v.is_finite()) {
            return Some(NON_FINITE.into());
        }
        let budget = self.budget.get()?;
        if self.stop.as_ref().is_some_and(|s| s.requested()) {
            return Some(REFUSED_STOP.into());
        }
        (self.count.get() >= budget).then(|| format!("more than {ITERATION_EVALUATIONS} evaluations in one iteration"))
    }

    /// Evaluates at `p` unless `p` is the last point evaluated (reusing the last
    /// point's buffers: no allocation once warmed up); `Err` when the evaluation is
    /// refused (see [`Evaluations::open_iteration`]).
    fn ensure<O: Objective + ?Sized>(&self, obj: &O, p: &[f64]) -> Result<(), String> {
        let mut last = self.last.borrow_mut();
        if let Some((q, _, _)) = last.as_ref() {
            if q.as_slice() == p {
                return Ok(());
            }
        }
        if let Some(why) = self.refusal(p) {
            return Err(why);
        }
        let (mut q, mut g) = match last.take() {
            Some((q, _, g)) if q.len() == p.len() => (q, g),
            _ => (vec![0.0; p.len()], vec![0.0; p.len()]),
        };
        q.copy_from_slice(p);
        let c = obj.cost_and_gradient(p, &mut g);
        self.count.set(self.count.get() + 1);
        if !c.is_finite() {
            self.diverged.set(self.diverged.get() + 1);
        }
        *last = Some((q, c, g));
        Ok(())
    }

    /// Cost at `p` (`+inf` when diverged).
    pub fn cost<O: Objective + ?Sized>(&self, obj: &O, p: &[f64]) -> Result<f64, String> {
        self.ensure(obj, p)?;
        Ok(self.last.borrow().as_ref().map_or(f64::NAN, |l| l.1))
    }

    /// Cost and gradient at `p`.
    pub fn at<O: Objective + ?Sized>(&self, obj: &O, p: &[f64]) -> Result<(f64, Vec<f64>), String> {
        self.ensure(obj, p)?;
        Ok(self.last.borrow().as_ref().map_or((f64::NAN, Vec::new()), |l| (l.1, l.2.clone())))
    }
}

/// An [`Objective`] as an argmin `CostFunction + Gradient` over parameters `P`.
pub(crate) struct Counted<'a, O: ?Sized, P = Vec<f64>> {
    obj: &'a O,
    evals: &'a Evaluations,
    _params: std::marker::PhantomData<P>,
}

impl<'a, O: Objective + ?Sized, P> Counted<'a, O, P> {
    pub fn new(obj: &'a O, evals: &'a Evaluations) -> Self {
        Counted {
            obj,
            evals,
            _params: std::marker::PhantomData,
        }
    }

    /// Another handle to the same objective and counters (a `Counted` is two
    /// references): what the monitor puts back when a failed argmin iteration dropped
    /// the problem it had taken for its line search.
    pub fn again(&self) -> Self {
        Counted::new(self.obj, self.evals)
    }

    /// The true cost (`+inf` when diverged) and gradient at `p`; `Err` when the
    /// evaluation is refused (see [`Evaluations::open_iteration`]).
    pub fn evaluate(&self, p: &[f64]) -> Result<(f64, Vec<f64>), Error> {
        self.evals.at(self.obj, p).map_err(Error::msg)
    }
}

impl<O: Objective + ?Sized, P: Params> CostFunction for Counted<'_, O, P> {
    type Param = P;
    type Output = f64;
    fn cost(&self, p: &P) -> Result<f64, Error> {
        let c = self.evals.cost(self.obj, p.values()).map_err(Error::msg)?;
        self.evals.seen_cost(c)
    }
}

impl<O: Objective + ?Sized, P: Params> Gradient for Counted<'_, O, P> {
    type Param = P;
    type Gradient = P;
    fn gradient(&self, p: &P) -> Result<P, Error> {
        let (c, g) = self.evaluate(p.values())?;
        Ok(P::from_values(match self.evals.scale {
            CostScale::Linear => g,
            CostScale::Log => self.evals.seen(c, &g)?.1,
        }))
    }
}

impl<O: Objective + ?Sized> super::newton::HessianProducts for Counted<'_, O, Vec<f64>> {
    /// On the log scale: `(H / J) v - g (g'v) / J^2` (exact), `(H_GN / J) v`
    /// (Gauss-Newton: the rank-one term is negative semidefinite, and leaving it out
    /// keeps the model positive semidefinite).
    fn product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: crate::cost::Curvature) -> Result<(), Error> {
        self.evals.products.set(self.evals.products.get() + 1);
        let c = self
            .obj
            .hessian_product(p, v, hv, curvature)
            .map_err(|e| Error::msg(e.to_string()))?;
        if self.evals.scale == CostScale::Log {
            if !(c.is_finite() && c > 0.0) {
                return Err(Error::msg(format!(
                    "a Hessian-vector product at J = {c:e}, and ln J needs J > 0 (solver.scale = \"log\")"
                )));
            }
            hv.iter_mut().for_each(|h| *h /= c);
            if curvature == crate::cost::Curvature::Exact {
                let g = self.evals.gradient_for_product(self.obj, p).map_err(Error::msg)?;
                let gv = super::dot(&g, v) / (c * c);
                hv.iter_mut().zip(&g).for_each(|(h, gi)| *h -= gi * gv);
            }
        }
        Ok(())
    }

    fn cost_size(&self, seen: f64) -> f64 {
        self.evals.cost_size(seen)
    }
}
