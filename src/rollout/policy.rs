//! Time-varying feedback around a nominal trajectory: the policy DDP returns,
//!
//! ```text
//! u_k = ubar_k - K_k (x_k - xbar_k),   k = 0..N,
//! ```
//!
//! evaluated by simulation on any rollout (the nominal plant, a perturbed one, with an
//! input disturbance) under the same trapezoid `J_h` as every other policy.

use super::{Evaluation, Rollout, Trajectory};
use crate::error::{Error, Result};
use crate::linalg::{matvec_add, ColMat};

/// A nominal trajectory and one gain per grid point.
#[derive(Clone, Debug, PartialEq)]
pub struct TimeVaryingFeedback {
    /// `xbar`, absolute, `nx x (steps+1)`.
    pub states: ColMat,
    /// `ubar`, absolute, `nu x (steps+1)`.
    pub inputs: ColMat,
    /// `K_k` of grid point k in columns `k nx .. (k+1) nx` (`nu x nx (steps+1)`).
    pub gains: ColMat,
    /// How the gains were computed (for summaries and reports).
    pub origin: String,
}

impl TimeVaryingFeedback {
    /// Number of grid points.
    pub fn points(&self) -> usize {
        self.states.cols
    }

    /// `K_k` (`nu x nx`, column-major).
    pub fn gain(&self, k: usize) -> &[f64] {
        let (nu, nx) = (self.inputs.rows, self.states.rows);
        &self.gains.data[k * nu * nx..(k + 1) * nu * nx]
    }

    /// Checks that the policy fits `rollout` (sizes and grid).
    pub fn check(&self, rollout: &Rollout) -> Result<()> {
        let (nx, nu, m) = (rollout.nx(), rollout.nu(), rollout.steps + 1);
        let fits = (self.states.rows, self.states.cols) == (nx, m)
            && (self.inputs.rows, self.inputs.cols) == (nu, m)
            && (self.gains.rows, self.gains.cols) == (nu, nx * m);
        if fits {
            Ok(())
        } else {
            Err(Error::shape(
                "time-varying feedback",
                format!("{nx} states, {nu} inputs, {m} grid points"),
                format!(
                    "{} states, {} inputs, {} grid points",
                    self.states.rows, self.inputs.rows, self.states.cols
                ),
            ))
        }
    }
}

impl Rollout {
    /// Simulates the policy from `x0` (with the input disturbance `d_k`, column k of
    /// `disturbance` (`nu x steps`), added to the applied input when given) and returns
    /// the trajectory and its cost parts.
    pub fn run_time_varying(
        &self,
        policy: &TimeVaryingFeedback,
        x0: &[f64],
        disturbance: Option<&[f64]>,
    ) -> Result<(Trajectory, Evaluation)> {
        policy.check(self)?;
        let trajectory = self.simulate_policy(policy, x0, disturbance);
        let evaluation = self.cost_of(&trajectory);
        Ok((trajectory, evaluation))
    }

    /// [`Rollout::run_time_varying`] on the plant `dynamics` in place of the rollout's
    /// own (a nonlinear plant: DDP's policy from [`crate::baseline::ddp_through`]).
    pub fn run_time_varying_through(
        &self,
        dynamics: &dyn crate::model::Dynamics,
        policy: &TimeVaryingFeedback,
        x0: &[f64],
        disturbance: Option<&[f64]>,
    ) -> Result<(Trajectory, Evaluation)> {
        policy.check(self)?;
        let trajectory = self.simulate_through(dynamics, x0, self.policy_input(policy), disturbance)?;
        let evaluation = self.cost_of(&trajectory);
        Ok((trajectory, evaluation))
    }

    /// The trajectory of [`Rollout::run_time_varying`] for a policy known to fit
    /// (internal callers that built the policy on this problem; a misfit panics).
    pub fn time_varying_trajectory(&self, policy: &TimeVaryingFeedback, x0: &[f64], disturbance: Option<&[f64]>) -> Trajectory {
        assert!(policy.check(self).is_ok(), "time-varying feedback of another problem");
        self.simulate_policy(policy, x0, disturbance)
    }

    /// The simulation itself (the policy fits).
    fn simulate_policy(&self, policy: &TimeVaryingFeedback, x0: &[f64], disturbance: Option<&[f64]>) -> Trajectory {
        self.simulate(x0, self.policy_input(policy), disturbance)
    }

    /// The policy's input deviation `v_k = ubar_k - u_e - K_k (e_k + x_e - xbar_k)`, as
    /// [`Rollout::simulate`] asks for it.
    fn policy_input<'a>(&'a self, policy: &'a TimeVaryingFeedback) -> impl FnMut(usize, &[f64], &mut [f64]) + 'a {
        let (nx, nu) = (self.nx(), self.nu());
        let ue = self.input_offset.clone().unwrap_or_else(|| vec![0.0; nu]);
        let mut dev = vec![0.0; nx];
        move |k, e, v| {
            for (((d, ei), g), xb) in dev.iter_mut().zip(e).zip(&self.goal).zip(&policy.states.data[k * nx..(k + 1) * nx]) {
                *d = ei + g - xb;
            }
            for ((vi, ub), u0) in v.iter_mut().zip(&policy.inputs.data[k * nu..(k + 1) * nu]).zip(&ue) {
                *vi = ub - u0;
            }
            matvec_add(v, policy.gain(k), &dev, -1.0);
        }
    }
}
