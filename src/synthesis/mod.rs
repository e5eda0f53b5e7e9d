//! Static-feedback designs: a problem file, a method and settings in; the gain, its
//! cost parts, its closed-loop facts and its cost on held-out starts out.
//!
//! [`design`] is one run (paper III-A/III-B, or III-C when averaged over several
//! starts); [`sweep`] runs one design per start and method, in parallel.

mod record;
mod sweep;

pub use record::{design_key, read_records, records_csv, RunRecord};
pub use sweep::{arrange, sweep, sweep_tasks, SweepPlan, SweepSummary};

use crate::error::Result;
use crate::linalg::ColMat;
use crate::model::ClosedLoop;
use crate::objective::{FeedbackGain, GainBreakdown};
use crate::scenario::Scenario;
use crate::solvers::{minimize, Method, Outcome, Record, Settings};

/// Which starts a design averages over.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Starts {
    /// The mean over every design start of the problem (paper III-C).
    All,
    /// One design start (0-based).
    One(usize),
}

impl Starts {
    fn only(self) -> Option<usize> {
        match self {
            Starts::All => None,
            Starts::One(i) => Some(i),
        }
    }
}

/// The result of one design.
#[derive(Clone, Debug)]
pub struct Design {
    pub method: Method,
    pub starts: Starts,
    pub outcome: Outcome,
    pub gain: ColMat,
    /// Cost of the gain on the starts it was designed on, part by part.
    pub breakdown: GainBreakdown,
    pub closed_loop: ClosedLoop,
    /// Cost on the problem's held-out starts (`None` when it has none).
    pub holdout: Option<GainBreakdown>,
    /// Cost-part names, in the order of `breakdown.parts`.
    pub part_names: Vec<String>,
}

/// The problem file's stopping rule, tolerance and iteration limit as [`Settings`].
pub fn settings_of(s: &Scenario) -> Result<Settings> {
    let syn = &s.synthesis;
    Settings::new(syn.rule, syn.tolerance)?.with_max_iter(syn.max_iter)
}

/// Runs `method` on `scenario` from `initial` (the problem's initial gain when `None`).
pub fn design(
    scenario: &Scenario,
    method: Method,
    starts: Starts,
    initial: Option<&ColMat>,
    settings: &Settings,
    sink: &mut dyn FnMut(&Record),
) -> Result<Design> {
    let objective = scenario.feedback(starts.only())?;
    design_on(scenario, &objective, method, starts, initial, settings, sink)
}

/// As [`design`], on an objective built already (sweeps reuse the discretised model).
pub fn design_on(
    scenario: &Scenario,
    objective: &FeedbackGain,
    method: Method,
    starts: Starts,
    initial: Option<&ColMat>,
    settings: &Settings,
    sink: &mut dyn FnMut(&Record),
) -> Result<Design> {
    let k0 = match initial {
        Some(k) => k.clone(),
        None => scenario.initial_gain()?,
    };
    if !objective.respects_mask(&k0) {
        return Err(crate::Error::invalid(
            "initial gain",
            "synthesis.mask",
            "the initial gain has nonzero entries where the mask fixes K to zero",
        ));
    }
    let outcome = minimize(objective, method, objective.params(&k0), settings, sink)?;
    let gain = objective.gain(&outcome.params);
    let breakdown = objective.breakdown(&gain);
    let holdout_states: Vec<Vec<f64>> = scenario.holdout.iter().map(|s| scenario.start_state(s)).collect();
    let holdout = (!holdout_states.is_empty()).then(|| objective.breakdown_on(&gain, &holdout_states));
    let closed_loop = scenario.closed_loop(&gain)?;
    Ok(Design {
        method,
        starts,
        outcome,
        gain,
        breakdown,
        closed_loop,
        holdout,
        part_names: objective.rollout().costs.names(),
    })
}
