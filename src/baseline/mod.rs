//! The open-loop baseline (paper IV-C): the input sequence optimised directly, by
//! single shooting (L-BFGS on [`OpenLoop`](crate::objective::OpenLoop) with the adjoint
//! gradient, the analogue of the paper's fminunc) or by direct transcription (a
//! Gauss-Newton SQP whose convex QPs Clarabel solves).

mod relaxation;
mod shooting;
mod transcription;

pub use relaxation::{fitted_gain, lqr_gain};
pub use shooting::{shooting, shooting_settings, SHOOTING_METHOD};
pub use transcription::{transcription, Transcription, TranscriptionSettings};

use crate::linalg::ColMat;

/// The open-loop methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OpenLoopMethod {
    Shooting,
    Transcription,
}

impl OpenLoopMethod {
    pub fn name(self) -> &'static str {
        match self {
            OpenLoopMethod::Shooting => "shooting",
            OpenLoopMethod::Transcription => "transcription",
        }
    }
}

impl std::str::FromStr for OpenLoopMethod {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "shooting" => Ok(OpenLoopMethod::Shooting),
            "transcription" => Ok(OpenLoopMethod::Transcription),
            other => Err(format!("expected `shooting` or `transcription`, found `{other}`")),
        }
    }
}

/// The result of an open-loop optimisation.
#[derive(Clone, Debug)]
pub struct OpenLoopResult {
    pub method: OpenLoopMethod,
    /// `nu x (steps+1)`.
    pub inputs: ColMat,
    /// `nx x (steps+1)`, simulated from the inputs (not the transcription's variables).
    pub states: ColMat,
    pub cost: f64,
    pub parts: Vec<f64>,
    pub iterations: u64,
    pub evaluations: u64,
    pub seconds: f64,
    pub termination: String,
    /// `max_k |x_{k+1} - Ad x_k - Bd u_k|_inf` of the solver's own states (0 for shooting,
    /// whose states are simulated).
    pub max_dynamics_violation: f64,
    /// One row per iteration: (iteration, cost, seconds).
    pub log: Vec<(u64, f64, f64)>,
}
