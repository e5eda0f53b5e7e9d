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
use crate::objective::{FeedbackGain, GainBreakdown, InfiniteEvaluation};
use crate::problem::Problem;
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
    /// What `outcome` minimised: `J_h` or `J_inf`.
    pub cost: DesignCost,
    /// The finite-horizon phase before a `J_inf` phase (a warm-up that found a
    /// stabilising gain, or the first half of `--then-infinite`).
    pub warmup: Option<Outcome>,
    /// `J_inf` of the gain (infinite-horizon designs; unstable when no stabilising gain
    /// was found).
    pub infinite: Option<InfiniteEvaluation>,
}

/// The cost a design phase minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DesignCost {
    /// The finite-horizon `J_h`.
    Finite,
    /// The infinite-horizon `J_inf`.
    Infinite,
}

impl DesignCost {
    pub fn name(self) -> &'static str {
        match self {
            DesignCost::Finite => "J_h",
            DesignCost::Infinite => "J_inf",
        }
    }
}

/// The problem file's stopping rule, tolerance and iteration limit as [`Settings`].
pub fn settings_of(s: &Problem) -> Result<Settings> {
    let syn = &s.synthesis;
    Settings::new(rule_of(syn.rule), syn.tolerance)?.with_max_iter(syn.max_iter)
}

/// The solver's stopping rule of a rule named in a problem file.
pub fn rule_of(rule: crate::problem::RuleName) -> crate::solvers::StopRule {
    match rule {
        crate::problem::RuleName::Abs => crate::solvers::StopRule::Abs,
        crate::problem::RuleName::Rel => crate::solvers::StopRule::Rel,
    }
}

/// Runs `method` on `scenario` from `initial` (the problem's initial gain when `None`).
/// An infinite-horizon problem is designed on `J_inf`, after a finite-horizon warm-up
/// over its `warmup` horizon when the initial gain does not stabilise the loop.
pub fn design(
    scenario: &Problem,
    method: Method,
    starts: Starts,
    initial: Option<&ColMat>,
    settings: &Settings,
    sink: &mut dyn FnMut(&Record),
) -> Result<Design> {
    let objective = scenario.feedback(starts.only())?;
    if scenario.infinite {
        return design_infinite(scenario, &objective, method, starts, initial, settings, sink, false);
    }
    design_on(scenario, &objective, method, starts, initial, settings, sink)
}

/// A finite-horizon design, continued on `J_inf` from its gain when that stabilises the
/// loop (continuous LQ plants; `synthesize --then-infinite`).
pub fn design_then_infinite(
    scenario: &Problem,
    method: Method,
    starts: Starts,
    initial: Option<&ColMat>,
    settings: &Settings,
    sink: &mut dyn FnMut(&Record),
) -> Result<Design> {
    let objective = scenario.feedback(starts.only())?;
    design_infinite(scenario, &objective, method, starts, initial, settings, sink, true)
}

/// The initial gain (the given one or the problem's), checked against the mask.
fn first_gain(scenario: &Problem, objective: &FeedbackGain, initial: Option<&ColMat>) -> Result<ColMat> {
    let k0 = match initial {
        Some(k) => k.clone(),
        None => scenario.initial_gain()?,
    };
    scenario.check_gain(&k0, "initial gain")?;
    if !objective.respects_mask(&k0) {
        return Err(crate::Error::invalid(
            "initial gain",
            "synthesis.mask",
            "the initial gain has nonzero entries where the mask fixes K to zero",
        ));
    }
    Ok(k0)
}

/// A record of the `J_inf` phase: the note says so (iterations count from 0 again).
fn tagged(r: &Record) -> Record {
    let mut r = r.clone();
    r.note = if r.note.is_empty() {
        "J_inf".into()
    } else {
        format!("J_inf; {}", r.note)
    };
    r
}

/// The `J_inf` design: a finite-horizon phase first when `always` or when the initial
/// gain is not stabilising, then `J_inf` from the gain reached (when it stabilises).
#[allow(clippy::too_many_arguments)]
fn design_infinite(
    scenario: &Problem,
    objective: &FeedbackGain,
    method: Method,
    starts: Starts,
    initial: Option<&ColMat>,
    settings: &Settings,
    sink: &mut dyn FnMut(&Record),
    always: bool,
) -> Result<Design> {
    let k0 = first_gain(scenario, objective, initial)?;
    let ih = scenario.infinite_horizon(starts.only())?;
    let (warmup, k1) = if always || ih.evaluate(&k0, None)?.unstable() {
        let fin = minimize(objective, method, objective.params(&k0), settings, sink)?;
        let k = objective.gain(&fin.params);
        (Some(fin), k)
    } else {
        (None, k0)
    };
    let e1 = ih.evaluate(&k1, None)?;
    if e1.unstable() {
        // No stabilising gain: the finite-horizon design is the result, J_inf says why.
        let outcome = warmup.ok_or_else(|| crate::Error::Solver("no finite-horizon phase ran".into()))?;
        let mut d = finish(scenario, objective, method, starts, outcome, k1)?;
        d.infinite = Some(e1);
        return Ok(d);
    }
    let outcome = minimize(&ih, method, ih.params(&k1), settings, &mut |r| sink(&tagged(r)))?;
    let gain = ih.gain(&outcome.params);
    let mut d = finish(scenario, objective, method, starts, outcome, gain)?;
    d.cost = DesignCost::Infinite;
    d.warmup = warmup;
    d.infinite = Some(ih.evaluate(&d.gain, None)?);
    Ok(d)
}

/// As [`design`], on an objective built already (sweeps reuse the discretised model).
pub fn design_on(
    scenario: &Problem,
    objective: &FeedbackGain,
    method: Method,
    starts: Starts,
    initial: Option<&ColMat>,
    settings: &Settings,
    sink: &mut dyn FnMut(&Record),
) -> Result<Design> {
    let k0 = first_gain(scenario, objective, initial)?;
    let outcome = minimize(objective, method, objective.params(&k0), settings, sink)?;
    let gain = objective.gain(&outcome.params);
    finish(scenario, objective, method, starts, outcome, gain)
}

/// The design of `outcome` with gain `gain`: its cost parts, held-out cost and
/// closed-loop facts.
fn finish(scenario: &Problem, objective: &FeedbackGain, method: Method, starts: Starts, outcome: Outcome, gain: ColMat) -> Result<Design> {
    let breakdown = objective.breakdown(&gain);
    let holdout = (!scenario.holdout.is_empty()).then(|| objective.breakdown_on(&gain, &scenario.holdout));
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
        cost: DesignCost::Finite,
        warmup: None,
        infinite: None,
    })
}
