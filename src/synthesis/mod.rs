//! Static-feedback designs: a problem file, a method and settings in; the gain, its
//! cost parts, its closed-loop facts and its cost on held-out starts out.
//!
//! [`design`] is one run (paper III-A/III-B, or III-C when averaged over several
//! starts); [`sweep`] runs one design per start and method, in parallel.

pub mod certificate;
mod escape;
mod record;
pub mod scaling;
mod sweep;

pub use certificate::certify_nonlinear;
pub use escape::{certified_design, certify_infinite_design, Certified, Escape, FIRST_DECREASE, MAX_ESCAPES};
pub use record::{design_key, read_records, records_csv, settings_key, RunRecord};
pub use sweep::{arrange, sweep, sweep_tasks, worker_threads, SweepPlan, SweepSummary, MAX_JOBS_PER_CORE};

use crate::error::Result;
use crate::linalg::ColMat;
use crate::model::ClosedLoop;
use crate::objective::{FeedbackGain, GainBreakdown, GainObjective, InfiniteEvaluation};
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
    /// The one start, or `None` for all.
    pub fn only(self) -> Option<usize> {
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
    /// The relative change of `breakdown.total` when the gain and the design starts
    /// move by one rounding unit ([`GainObjective::rounding_sensitivity`]).
    pub rounding: f64,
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

/// A named initial gain: `zero`, `lqr` (the infinite-horizon discrete LQR gain; for
/// output feedback its least-squares fit `K C ~ K_lqr`), `relaxation` (fitted to the
/// Gauss-Newton QP's trajectories of design start `start`, or of every start), with the
/// entries the problem's mask fixes set to zero. `None` for any other name (a gain file,
/// which the caller reads). On a nonlinear plant (`[dynamics]`) both warm starts are
/// its linearisation's at the equilibrium: the LQR gain of the linear plant the file
/// computes, and the gain fitted to that plant's relaxation.
pub fn named_gain(s: &Problem, name: &str, start: Option<usize>) -> Result<Option<ColMat>> {
    let k = match name {
        "zero" => ColMat::zeros(s.nu(), s.ny()),
        "lqr" => crate::baseline::lqr_gain(s)?,
        "relaxation" if s.nonlinear.is_some() => crate::baseline::fitted_gain(&s.linearised(), start)?,
        "relaxation" => crate::baseline::fitted_gain(s, start)?,
        _ => return Ok(None),
    };
    Ok(Some(masked(s, k)))
}

/// Zeroes the entries the problem's mask fixes; with symmetric ties, the nearest
/// symmetric gain (the mean of the own blocks, the mean of the others).
pub fn masked(s: &Problem, mut k: ColMat) -> ColMat {
    if let Some(m) = &s.synthesis.mask {
        k.data.iter_mut().zip(m).filter(|(_, free)| !**free).for_each(|(v, _)| *v = 0.0);
    }
    if let Some(t) = &s.synthesis.ties {
        t.project(&mut k);
    }
    k
}

/// The problem file's stopping rule, tolerance and iteration limit, and its `[solver]`
/// constants, as [`Settings`]. Every constant goes through its solver's validating
/// builder; a bad one is refused as `FILE: solver.FIELD: what was expected`.
pub fn settings_of(s: &Problem) -> Result<Settings> {
    let syn = &s.synthesis;
    let st = Settings::new(rule_of(syn.rule), syn.tolerance)?.with_max_iter(syn.max_iter)?;
    with_solver_section(st, &syn.solver, &s.source)
}

/// `st` with the constants of a `[solver]` table (from `source`, for messages); the keys
/// the table leaves out keep `st`'s values.
pub fn with_solver_section(mut st: Settings, t: &crate::problem::SolverSection, source: &str) -> Result<Settings> {
    use crate::Error;
    let named = |field: &'static str| move |e: Error| e.named_as(source, format!("solver.{field}"));
    if let Some(m) = t.memory {
        st = st.with_memory(m).map_err(named("memory"))?;
    }
    if let Some(l) = t.line_search.as_deref() {
        st = st.with_line_search(l.parse().map_err(|m: String| Error::invalid(source, "solver.line_search", m))?);
    }
    if let Some(l) = t.scale.as_deref() {
        st = st.with_scale(l.parse().map_err(|m: String| Error::invalid(source, "solver.scale", m))?);
    }
    if let Some([c1, c2]) = t.wolfe {
        st = st.with_wolfe(c1, c2).map_err(named("wolfe"))?;
    }
    let b = &t.bb;
    let mut bb = st.barzilai_borwein().clone();
    if let Some(x) = b.first_step {
        bb = bb.with_first_step(x).map_err(named("bb.first_step"))?;
    }
    if let Some(m) = b.memory {
        bb = bb.with_memory(m).map_err(named("bb.memory"))?;
    }
    if let Some([c, shrink]) = b.acceptance {
        bb = bb.with_acceptance(c, shrink).map_err(named("bb.acceptance"))?;
    }
    if let Some([lo, hi]) = b.bounds {
        bb = bb.with_bounds(lo, hi).map_err(named("bb.bounds"))?;
    }
    let mut bfgs = st.bfgs().clone();
    if let Some(x) = t.bfgs.first_step {
        bfgs = bfgs.with_first_step(x).map_err(named("bfgs.first_step"))?;
    }
    let n = &t.newton_tr;
    let mut tr = st.newton_tr().clone();
    if let Some(r) = n.first_radius {
        tr = tr.with_first_radius(r).map_err(named("newton_tr.first_radius"))?;
    }
    if let Some(m) = n.max_cg {
        tr = tr.with_max_cg(m).map_err(named("newton_tr.max_cg"))?;
    }
    if let Some(c) = n.correction {
        tr = tr.with_correction(c);
    }
    if let Some(bytes) = n.product_memory {
        tr = tr.with_product_memory(bytes);
    }
    let g = &t.gauss_newton;
    let mut gn = st.gauss_newton().clone();
    if let Some(m) = g.max_cg {
        gn = gn.with_max_cg(m).map_err(named("gauss_newton.max_cg"))?;
    }
    if let Some(c) = g.correction {
        gn = gn.with_correction(c);
    }
    Ok(st
        .with_barzilai_borwein(bb)
        .with_bfgs(bfgs)
        .with_newton_tr(tr)
        .with_gauss_newton(gn))
}

/// Source name of the errors of [`settings_with`]; the field is the override's name.
pub const OVERRIDES: &str = "settings";

/// Overrides of a problem file's stopping rule and solver options (each `None` keeps
/// the file's value or the default); the CLI's flags and the Python keywords.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// Tolerance of the cost-change rule (> 0).
    pub tol: Option<f64>,
    /// `abs` or `rel`.
    pub rule: Option<String>,
    /// Also stop when the gradient norm is at or below this.
    pub gradient_tol: Option<f64>,
    pub max_iter: Option<u64>,
    /// L-BFGS memory.
    pub memory: Option<usize>,
    /// `more-thuente` or `hager-zhang` (sd and lbfgs).
    pub line_search: Option<String>,
    /// `linear` or `log`: what the minimisers see of the cost (see
    /// [`crate::solvers::CostScale`]).
    pub scale: Option<String>,
    /// Wall-time budget of a run in seconds (finite, > 0): the run ends after the
    /// iteration that passes it, on `time_limit`, with its best point. What it reaches
    /// then depends on the machine's speed.
    pub time_limit: Option<f64>,
}

/// The problem file's settings with `o` applied; a bad value is an
/// [`Error::Invalid`](crate::Error::Invalid) from [`OVERRIDES`] naming the override.
pub fn settings_with(s: &Problem, o: &Overrides) -> Result<Settings> {
    use crate::Error;
    let named = |field: &str, e: Error| e.named_as(OVERRIDES, field);
    let mut st = settings_of(s)?;
    if let Some(r) = o.rule.as_deref() {
        let rule: crate::solvers::StopRule = r.parse().map_err(|m| Error::invalid(OVERRIDES, "rule", m))?;
        // A tolerance of the cost-change rules means nothing to the stationary rule (and
        // back): switching between them without `tol` takes the new rule's default.
        let stationary = |r| r == crate::solvers::StopRule::Stationary;
        if stationary(rule) != stationary(st.rule()) && o.tol.is_none() {
            let name = if stationary(rule) {
                crate::problem::RuleName::Stationary
            } else {
                crate::problem::RuleName::Abs
            };
            st = st.with_tolerance(name.default_tolerance())?;
        }
        st = st.with_rule(rule);
    }
    if let Some(t) = o.tol {
        st = st.with_tolerance(t).map_err(|e| named("tol", e))?;
    }
    if let Some(t) = o.gradient_tol {
        st = st.with_gradient_tolerance(t).map_err(|e| named("gradient_tol", e))?;
    }
    if let Some(m) = o.max_iter {
        st = st.with_max_iter(m).map_err(|e| named("max_iter", e))?;
    }
    if let Some(m) = o.memory {
        st = st.with_memory(m).map_err(|e| named("memory", e))?;
    }
    if let Some(l) = o.line_search.as_deref() {
        st = st.with_line_search(l.parse().map_err(|m| Error::invalid(OVERRIDES, "line_search", m))?);
    }
    if let Some(l) = o.scale.as_deref() {
        st = st.with_scale(l.parse().map_err(|m| Error::invalid(OVERRIDES, "scale", m))?);
    }
    if let Some(t) = o.time_limit {
        st = st.with_time_limit(t).map_err(|e| named("time_limit", e))?;
    }
    Ok(st)
}

/// The solver's stopping rule of a rule named in a problem file.
pub fn rule_of(rule: crate::problem::RuleName) -> crate::solvers::StopRule {
    match rule {
        crate::problem::RuleName::Abs => crate::solvers::StopRule::Abs,
        crate::problem::RuleName::Rel => crate::solvers::StopRule::Rel,
        crate::problem::RuleName::Stationary => crate::solvers::StopRule::Stationary,
    }
}

/// Refuses a design (or `concurrent` designs at once) that the machine cannot hold,
/// from the problem's sizes alone, before the plant is sampled or a buffer allocated
/// (see [`crate::memory`]).
/// Multiply-adds per second of one cost-and-gradient evaluation, a conservative rate
/// for time estimates: the dense rows of the reproduction's scaling table run at 5-12
/// GMAC/s on the 2-core AMD EPYC here (`multiply-adds per step x steps / evaluation
/// time`), so estimates from this rate err long.
pub const EVALUATION_RATE: f64 = 4e9;

/// Seconds one cost-and-gradient evaluation of `s` on `starts` is estimated to take
/// (before any buffer is allocated: the dense closed loop's `nx (nx + nu)` forward and
/// adjoint multiply-adds per step, times steps and starts), at [`EVALUATION_RATE`].
pub fn evaluation_estimate(s: &Problem, starts: Starts) -> f64 {
    let count = match starts {
        Starts::All => s.starts.len(),
        Starts::One(_) => 1,
    } as f64;
    let (nx, nu) = (s.nx() as f64, s.nu() as f64);
    2.0 * nx * (nx + nu) * s.steps() as f64 * count / EVALUATION_RATE
}

pub fn check_memory(s: &Problem, method: Method, starts: Starts, settings: &Settings, concurrent: usize) -> Result<()> {
    use crate::memory;
    let (nu, ny) = s.gain_shape();
    let d = match (&s.synthesis.ties, &s.synthesis.mask) {
        (Some(t), _) => t.count(),
        (None, Some(m)) => m.iter().filter(|v| **v).count(),
        (None, None) => nu * ny,
    };
    let count = match starts {
        Starts::All => s.starts.len(),
        Starts::One(_) => 1,
    };
    let one = memory::rollout_estimate(s.nx(), s.nu(), s.steps(), count);
    let mut e = memory::Estimate::default();
    let c = concurrent.max(1) as f64;
    for (what, bytes) in one.parts {
        e = e.add(what, c * bytes);
    }
    e = e.add(
        format!("{method}'s memory for {d} gain entries"),
        c * memory::solver_bytes(method, d, settings.memory()),
    );
    if method.second_order() {
        let cache = count as f64 * memory::workspace_bytes(s.nx(), s.nu(), s.steps());
        e = e.add(
            "the cached base passes of Hessian products",
            c * cache.min(crate::objective::HESSIAN_CACHE_BYTES),
        );
    }
    e.check(
        memory::available_bytes(),
        "use `--method lbfgs` (memory linear in the gain entries), fewer steps (a larger step or a shorter horizon), fewer parallel jobs or a mask that frees fewer entries",
    )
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
    check_memory(scenario, method, starts, settings, 1)?;
    if scenario.nonlinear.is_some() {
        return design_nonlinear(scenario, method, starts, initial, settings, sink);
    }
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
    check_memory(scenario, method, starts, settings, 1)?;
    let objective = scenario.feedback(starts.only())?;
    design_infinite(scenario, &objective, method, starts, initial, settings, sink, true)
}

/// The initial gain (the given one or the problem's), checked against the mask.
fn first_gain<O: GainObjective>(scenario: &Problem, objective: &O, initial: Option<&ColMat>) -> Result<ColMat> {
    let k0 = match initial {
        Some(k) => k.clone(),
        None => scenario.initial_gain()?,
    };
    scenario.check_gain(&k0, "initial gain")?;
    objective.check_structure(&k0, "initial gain", "synthesis.mask")?;
    // An overflowing cost is not a diverging loop: say which it is before a solver
    // reports "infinite cost".
    if !scenario.infinite && objective.breakdown(&k0).overflows() {
        return Err(crate::Error::Solver(format!(
            "at the initial gain the {}",
            crate::objective::OVERFLOW
        )));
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
    run_design(scenario, objective, method, starts, initial, settings, sink)
}

/// [`design_on`] on either kind of feedback objective.
fn run_design<O: GainObjective>(
    scenario: &Problem,
    objective: &O,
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

/// The design on a `[dynamics]` problem's nonlinear plant: the cost, its parts and the
/// held-out cost through the plant; the closed-loop facts of its linearisation at the
/// equilibrium (the local stability of the equilibrium under the gain).
fn design_nonlinear(
    scenario: &Problem,
    method: Method,
    starts: Starts,
    initial: Option<&ColMat>,
    settings: &Settings,
    sink: &mut dyn FnMut(&Record),
) -> Result<Design> {
    let objective = scenario.dynamics_feedback(starts.only())?;
    run_design(scenario, &objective, method, starts, initial, settings, sink)
}

/// The design of `outcome` with gain `gain`: its cost parts, held-out cost and
/// closed-loop facts.
fn finish<O: GainObjective>(
    scenario: &Problem,
    objective: &O,
    method: Method,
    starts: Starts,
    outcome: Outcome,
    gain: ColMat,
) -> Result<Design> {
    let breakdown = objective.breakdown(&gain);
    let holdout = match scenario.holdout.is_empty() {
        true => None,
        false => Some(objective.breakdown_on(&gain, &scenario.holdout)?),
    };
    let closed_loop = scenario.closed_loop(&gain)?;
    let rounding = objective.rounding_sensitivity(&gain)?;
    Ok(Design {
        method,
        starts,
        outcome,
        gain,
        breakdown,
        closed_loop,
        holdout,
        part_names: objective.part_names(),
        cost: DesignCost::Finite,
        warmup: None,
        infinite: None,
        rounding,
    })
}
