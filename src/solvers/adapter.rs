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

/// Evaluation counters and the last point, shared by the problem and the monitor.
#[derive(Debug, Default)]
pub(crate) struct Evaluations {
    pub count: Cell<u64>,
    pub diverged: Cell<u64>,
    last: RefCell<Option<(Vec<f64>, f64, Vec<f64>)>>,
}

impl Evaluations {
    /// Cost (inf when diverged) and gradient at `p`, from the cache when `p` is the
    /// last point evaluated.
    pub fn at<O: Objective + ?Sized>(&self, obj: &O, p: &[f64]) -> (f64, Vec<f64>) {
        if let Some((q, c, g)) = self.last.borrow().as_ref() {
            if q.as_slice() == p {
                return (*c, g.clone());
            }
        }
        let mut g = vec![0.0; p.len()];
        let c = obj.cost_and_gradient(p, &mut g);
        self.count.set(self.count.get() + 1);
        if !c.is_finite() {
            self.diverged.set(self.diverged.get() + 1);
        }
        *self.last.borrow_mut() = Some((p.to_vec(), c, g.clone()));
        (c, g)
    }
}

/// An [`Objective`] as an argmin `CostFunction + Gradient` over `Vec<f64>`.
pub(crate) struct Counted<'a, O: ?Sized> {
    obj: &'a O,
    evals: &'a Evaluations,
}

impl<'a, O: Objective + ?Sized> Counted<'a, O> {
    pub fn new(obj: &'a O, evals: &'a Evaluations) -> Self {
        Counted { obj, evals }
    }

    /// The true cost (`+inf` when diverged) and gradient at `p`.
    pub fn evaluate(&self, p: &[f64]) -> (f64, Vec<f64>) {
        self.evals.at(self.obj, p)
    }
}

impl<O: Objective + ?Sized> CostFunction for Counted<'_, O> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, Error> {
        let c = self.evaluate(p).0;
        Ok(if c.is_finite() { c } else { DIVERGED_COST })
    }
}

impl<O: Objective + ?Sized> Gradient for Counted<'_, O> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, p: &Vec<f64>) -> Result<Vec<f64>, Error> {
        Ok(self.evaluate(p).1)
    }
}
