//! The one place an [`Objective`] becomes an argmin problem.
//!
//! argmin asks for the cost and the gradient separately, often at the same point
//! (the line searches ask for both at every trial, the solvers again at the accepted
//! point). One evaluation of the feedback objective gives both for little more than
//! the price of one, so [`Counted`] always computes both and caches the last point.
//! It counts real evaluations, not argmin's calls.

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

/// Evaluation counters and the last point, shared by the problem and the monitor.
#[derive(Debug, Default)]
pub(crate) struct Evaluations {
    pub count: Cell<u64>,
    pub diverged: Cell<u64>,
    /// Hessian-vector products.
    pub products: Cell<u64>,
    last: RefCell<Option<(Vec<f64>, f64, Vec<f64>)>>,
}

impl Evaluations {
    /// Evaluates at `p` unless `p` is the last point evaluated (reusing the last
    /// point's buffers: no allocation once warmed up).
    fn ensure<O: Objective + ?Sized>(&self, obj: &O, p: &[f64]) {
        let mut last = self.last.borrow_mut();
        let (mut q, mut g) = match last.take() {
            Some((q, c, g)) if q.as_slice() == p => {
                *last = Some((q, c, g));
                return;
            }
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
    }

    /// Cost at `p` (`+inf` when diverged).
    pub fn cost<O: Objective + ?Sized>(&self, obj: &O, p: &[f64]) -> f64 {
        self.ensure(obj, p);
        self.last.borrow().as_ref().map_or(f64::NAN, |l| l.1)
    }

    /// Cost and gradient at `p`.
    pub fn at<O: Objective + ?Sized>(&self, obj: &O, p: &[f64]) -> (f64, Vec<f64>) {
        self.ensure(obj, p);
        self.last.borrow().as_ref().map_or((f64::NAN, Vec::new()), |l| (l.1, l.2.clone()))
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

    /// The true cost (`+inf` when diverged) and gradient at `p`.
    pub fn evaluate(&self, p: &[f64]) -> (f64, Vec<f64>) {
        self.evals.at(self.obj, p)
    }
}

impl<O: Objective + ?Sized, P: Params> CostFunction for Counted<'_, O, P> {
    type Param = P;
    type Output = f64;
    fn cost(&self, p: &P) -> Result<f64, Error> {
        let c = self.evals.cost(self.obj, p.values());
        Ok(if c.is_finite() { c } else { DIVERGED_COST })
    }
}

impl<O: Objective + ?Sized, P: Params> Gradient for Counted<'_, O, P> {
    type Param = P;
    type Gradient = P;
    fn gradient(&self, p: &P) -> Result<P, Error> {
        Ok(P::from_values(self.evaluate(p.values()).1))
    }
}

impl<O: Objective + ?Sized> super::newton::HessianProducts for Counted<'_, O, Vec<f64>> {
    fn product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: crate::cost::Curvature) -> Result<(), Error> {
        self.evals.products.set(self.evals.products.get() + 1);
        self.obj
            .hessian_product(p, v, hv, curvature)
            .map(|_| ())
            .map_err(|e| Error::msg(e.to_string()))
    }
}
