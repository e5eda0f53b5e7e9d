//! What a static-gain design, a certificate or a binding reads of its objective besides
//! the [`Objective`]: the gain and its parameters, the structure check, the cost parts
//! and trajectories of a full gain, and its full-gain gradient and Hessian product; one
//! interface for the LTI feedback objective ([`FeedbackGain`]) and the one through a
//! nonlinear plant ([`NonlinearFeedback`]) alike, so that a caller picks the plant once
//! (`Problem::gain_objective`) instead of matching on it at every call.

use super::{Curvature, FeedbackGain, GainBreakdown, GainSolution, NonlinearFeedback, Objective};
use crate::error::Result;
use crate::linalg::ColMat;
use crate::rollout::Trajectory;

/// `J_h` of a static gain `K` (`nu x ny`, state or output feedback) over its design
/// starts, whatever the plant.
pub trait GainObjective: Objective<Solution = GainSolution> {
    /// The parameters (free entries) of a full gain.
    fn params(&self, gain: &ColMat) -> Vec<f64>;
    /// The full gain of parameters `p` (the fixed entries 0, tied ones equal).
    fn gain(&self, p: &[f64]) -> ColMat;
    /// `Ok` when `gain` has the objective's structure (mask, ties); else an error naming
    /// `source` and `field`.
    fn check_structure(&self, gain: &ColMat, source: &str, field: &str) -> Result<()>;
    /// The cost parts of a full gain on the design starts.
    fn breakdown(&self, gain: &ColMat) -> GainBreakdown;
    /// The cost parts of a full gain on other starts (e.g. the held-out ones).
    fn breakdown_on(&self, gain: &ColMat, starts: &[Vec<f64>]) -> Result<GainBreakdown>;
    /// The mean cost of a full gain, with its gradient in every entry of K (fixed ones
    /// included) written into `grad`.
    fn cost_and_full_gradient(&self, gain: &ColMat, grad: &mut ColMat) -> f64;
    /// The Hessian (or its Gauss-Newton model) in every entry of K times `direction`,
    /// into `out`; the cost.
    fn hessian_product_full(&self, gain: &ColMat, direction: &ColMat, curvature: Curvature, out: &mut ColMat) -> Result<f64>;
    /// The closed-loop trajectories of a full gain, one per design start.
    fn trajectories(&self, gain: &ColMat) -> Vec<Trajectory>;
    /// The names of the cost parts, in [`GainBreakdown::parts`] order.
    fn part_names(&self) -> Vec<String>;
    /// The design starts.
    fn starts(&self) -> &[Vec<f64>];

    /// How far the mean `J_h` of `gain` on the design starts moves when every entry of
    /// the gain and of the starts moves by one rounding unit: `rho` of
    /// [`super::rounding`], about 1e-16 for a loop that keeps rounding in check and large
    /// where a closed-loop mode that the starts barely excite grows over the horizon.
    fn rounding_sensitivity(&self, gain: &ColMat) -> Result<f64> {
        let nx = self.starts().first().map_or(0, Vec::len);
        let starts: Vec<f64> = self.starts().concat();
        let mut failure = None;
        let rho = super::rounding::rounding_sensitivity(&gain.data, &gain.data, &starts, |k, x| {
            let k = ColMat {
                rows: gain.rows,
                cols: gain.cols,
                data: k.to_vec(),
            };
            let x: Vec<Vec<f64>> = x.chunks(nx.max(1)).map(<[f64]>::to_vec).collect();
            match self.breakdown_on(&k, &x) {
                Ok(b) => b.total,
                Err(e) => {
                    failure.get_or_insert(e);
                    f64::INFINITY
                }
            }
        });
        match failure {
            Some(e) => Err(e),
            None => Ok(rho),
        }
    }
}

/// The inherent methods of both objectives, as the trait's.
macro_rules! gain_objective {
    ($t:ty, $check:ident, $on:expr) => {
        impl GainObjective for $t {
            fn params(&self, gain: &ColMat) -> Vec<f64> {
                <$t>::params(self, gain)
            }
            fn gain(&self, p: &[f64]) -> ColMat {
                <$t>::gain(self, p)
            }
            fn check_structure(&self, gain: &ColMat, source: &str, field: &str) -> Result<()> {
                <$t>::$check(self, gain, source, field)
            }
            fn breakdown(&self, gain: &ColMat) -> GainBreakdown {
                <$t>::breakdown(self, gain)
            }
            fn breakdown_on(&self, gain: &ColMat, starts: &[Vec<f64>]) -> Result<GainBreakdown> {
                $on(self, gain, starts)
            }
            fn cost_and_full_gradient(&self, gain: &ColMat, grad: &mut ColMat) -> f64 {
                <$t>::cost_and_full_gradient(self, gain, grad)
            }
            fn hessian_product_full(&self, gain: &ColMat, direction: &ColMat, curvature: Curvature, out: &mut ColMat) -> Result<f64> {
                <$t>::hessian_product_full(self, gain, direction, curvature, out)
            }
            fn trajectories(&self, gain: &ColMat) -> Vec<Trajectory> {
                <$t>::trajectories(self, gain)
            }
            fn part_names(&self) -> Vec<String> {
                self.rollout().costs.names()
            }
            fn starts(&self) -> &[Vec<f64>] {
                <$t>::starts(self)
            }
        }
    };
}

gain_objective!(
    FeedbackGain,
    check_structure,
    |f: &FeedbackGain, gain: &ColMat, starts: &[Vec<f64>]| Ok(f.breakdown_on(gain, starts))
);
gain_objective!(NonlinearFeedback, check_gain, NonlinearFeedback::breakdown_on);
