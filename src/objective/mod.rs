//! The one problem trait every solver of trajbench takes, and its static-feedback
//! implementation.
//!
//! An [`Objective`] is a smooth function of a flat parameter vector with an exact
//! gradient. [`FeedbackGain`] maps the free entries of K (under the structure mask) to
//! the mean of `J_h` over the design starts, with the discrete-adjoint gradient;
//! [`InfiniteHorizon`] maps them to `J_inf` (two Lyapunov solves; two more per Hessian-vector
//! product); [`OpenLoop`] maps an
//! input sequence to `J_h` from one start. [`NonlinearFeedback`] and
//! [`NonlinearOpenLoop`] are the same costs on a plant given as a
//! [`crate::model::Dynamics`] (a nonlinear plant), with the per-step adjoint.

mod check;
mod feedback;
mod gain;
mod infinite;
mod nonlinear;
mod open_loop;
pub mod rounding;

pub use crate::cost::Curvature;
use crate::error::{Error, Result};
pub use check::{gradient_check, hessian_check, GradientCheck, HESSIAN_CHECK_STEPS};

pub use feedback::{FeedbackGain, GainBreakdown, GainSolution, HESSIAN_CACHE_BYTES, OVERFLOW};
pub use gain::GainObjective;
pub use infinite::{InfiniteEvaluation, InfiniteHorizon};
pub use nonlinear::{NonlinearFeedback, NonlinearOpenLoop, NonlinearOpenLoopSolution};
pub use open_loop::{OpenLoop, OpenLoopSolution};

/// A cost over a flat parameter vector, with its exact gradient.
///
/// `cost` may return `+inf` (e.g. a gain whose closed loop diverges); it never returns
/// NaN. Implementations are `Sync` so that sweeps can share them across threads.
pub trait Objective: Send + Sync {
    /// What a parameter vector means to a user (e.g. a gain with its cost parts).
    type Solution;
    /// Number of parameters.
    fn dim(&self) -> usize;
    /// The cost at `p`.
    fn cost(&self, p: &[f64]) -> f64;
    /// The cost at `p`; writes the gradient into `grad` (length [`Objective::dim`]).
    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64;
    /// Turns parameters back into a result.
    fn solution(&self, p: &[f64]) -> Self::Solution;

    /// Writes `H(p) v` into `hv`: the exact Hessian of the cost at `p` times `v`, or
    /// with [`Curvature::GaussNewton`] its Gauss-Newton model (positive semidefinite).
    /// Returns the cost at `p`. The default says the objective has none; the
    /// second-order methods and certificates then refuse it with this message.
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: Curvature) -> Result<f64> {
        let _ = (p, v, hv, curvature);
        Err(Error::Solver("this objective has no Hessian-vector product".into()))
    }
}
