//! Feedback against open loop against time-varying feedback on one start (paper IV-C,
//! and any problem file): every static-feedback method from zero and from its warm
//! starts, every open-loop method (transcription, shooting, DDP) from zero and from the
//! relaxation, DDP's time-varying feedback evaluated as a policy, the best static design
//! certified, and the three policies run on the same seeded perturbations. On a
//! nonlinear plant (`[dynamics]`) every run and every perturbed simulation goes through
//! the plant; its warm starts are its linearisation's (the LQR gain, the relaxation's
//! inputs and the gain fitted to them).

use super::certificate::{certify_finite, Certificate, Hessian};
use crate::baseline::{
    ddp, ddp_through, gain_fitted_to, shooting, shooting_settings, shooting_through, transcription, transcription_through, DdpSettings,
    OpenLoopMethod, OpenLoopResult, ShootingCoordinates, Transcription, TranscriptionSettings, SHOOTING_METHOD,
};
use crate::cost::Curvature;
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::problem::Problem;
use crate::robustness::{mean_p95, study, Metrics, Perturbation};
use crate::rollout::TimeVaryingFeedback;
use crate::solvers::{Method, Settings, StopRule, StopToken};
use crate::synthesis::{design, masked, named_gain, with_solver_section, Starts};

/// Which of the three policies a row is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Contender {
    /// A static gain, `u = u_e - K (y - y_e)`.
    Feedback,
    /// An input sequence replayed as designed.
    OpenLoop,
    /// DDP's `u_k = ubar_k - K_k (x_k - xbar_k)`.
    TimeVarying,
}

impl Contender {
    pub fn name(self) -> &'static str {
        match self {
            Contender::Feedback => "feedback",
            Contender::OpenLoop => "open loop",
            Contender::TimeVarying => "time-varying feedback",
        }
    }
}

impl std::fmt::Display for Contender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One line of the comparison.
#[derive(Clone, Debug)]
pub struct CompareRow {
    pub kind: Contender,
    pub method: String,
    pub init: &'static str,
    /// `J_h` of the design (the time-varying row: of the policy simulated from the start).
    pub cost: f64,
    pub iterations: u64,
    pub evaluations: u64,
    /// Wall time of the run, warm-start computation included.
    pub seconds: f64,
    pub termination: String,
    pub note: String,
    /// The designed gain (feedback rows) or input sequence (open-loop and time-varying
    /// rows: the nominal inputs).
    pub result: Vec<f64>,
    /// The second-order certificate of a feedback row's gain.
    pub certificate: Option<Certificate>,
    /// How far `cost` moves when the row's result (a feedback row's gain, an open-loop
    /// row's inputs) and the start move by one rounding unit ([`crate::synthesis::Design::rounding`],
    /// [`OpenLoopResult::rounding`]); `None` on the time-varying row.
    pub rounding: Option<f64>,
}

/// One perturbation's mean and 95th-percentile `J` for the three policies.
#[derive(Clone, Debug)]
pub struct RobustnessLine {
    /// `None`: the nominal plant.
    pub perturbation: Option<Perturbation>,
    pub label: String,
    /// (mean, 95th percentile) of J per policy, in [`Comparison::policies`] order.
    pub cost: Vec<(f64, f64)>,
}

/// The comparison's typed result.
#[derive(Clone, Debug)]
pub struct Comparison {
    pub problem: String,
    pub start: usize,
    pub settings: CompareSettings,
    pub rows: Vec<CompareRow>,
    /// The rows (indices into `rows`) whose policies the robustness lines run: the
    /// lowest-cost feedback design, the lowest-cost open-loop input and the time-varying
    /// feedback (when DDP applies).
    pub policies: Vec<usize>,
    /// Nominal first, then one line per perturbation (empty with `trials = 0`).
    pub robustness: Vec<RobustnessLine>,
    /// The time-varying feedback of the lowest-cost DDP run (when DDP applies).
    pub time_varying: Option<TimeVaryingFeedback>,
    /// The runs the problem's cost terms do not allow, and why.
    pub skipped: Vec<String>,
}

impl Comparison {
    /// The lowest-cost row of a kind.
    pub fn best(&self, kind: Contender) -> Option<&CompareRow> {
        self.rows.iter().filter(|r| r.kind == kind).min_by(|a, b| a.cost.total_cmp(&b.cost))
    }

    /// The largest rounding sensitivity of the open-loop rows (0 without any): above
    /// [`crate::objective::rounding::ROUNDING_WARNING`] their costs are noise in the
    /// printed digits and not to be ranked against the static designs.
    pub fn open_loop_rounding(&self) -> f64 {
        self.rows
            .iter()
            .filter(|r| r.kind == Contender::OpenLoop)
            .filter_map(|r| r.rounding)
            .fold(0.0, f64::max)
    }

    /// The row of a method and initialisation.
    pub fn row(&self, kind: Contender, method: &str, init: &str) -> Option<&CompareRow> {
        self.rows.iter().find(|r| r.kind == kind && r.method == method && r.init == init)
    }
}

/// Source name of the errors of [`CompareSettings`].
pub const COMPARE: &str = "compare settings";

/// What the comparison runs; build with [`CompareSettings::new`].
#[derive(Clone, Debug, PartialEq)]
pub struct CompareSettings {
    max_iter: u64,
    trials: usize,
    seed: u64,
    methods: Vec<Method>,
    open_loop: Vec<OpenLoopMethod>,
    shooting_coordinates: ShootingCoordinates,
    ddp_hessian: Curvature,
    stop: StopToken,
}

/// The static-feedback methods of a comparison unless told otherwise.
pub const COMPARE_METHODS: [Method; 2] = [Method::Bfgs, Method::Lbfgs];

/// The open-loop methods of a comparison unless told otherwise: all three.
pub const COMPARE_OPEN_LOOP: [OpenLoopMethod; 3] = [OpenLoopMethod::Transcription, OpenLoopMethod::Shooting, OpenLoopMethod::Ddp];

/// The robustness lines' seed (trial `i` draws from ChaCha8 seeded with `seed + i`).
pub const COMPARE_SEED: u64 = 20240611;

impl CompareSettings {
    /// `max_iter` bounds each feedback design (at least 1); `trials` perturbed runs per
    /// perturbation (0: no robustness lines), at most [`MAX_TRIALS`].
    pub fn new(max_iter: u64, trials: usize) -> Result<Self> {
        if max_iter == 0 {
            return Err(Error::invalid(COMPARE, "max_iter", "expected at least 1"));
        }
        if trials > MAX_TRIALS {
            return Err(Error::invalid(
                COMPARE,
                "trials",
                format!("expected at most {MAX_TRIALS}, found {trials}"),
            ));
        }
        Ok(Self {
            max_iter,
            trials,
            seed: COMPARE_SEED,
            methods: COMPARE_METHODS.to_vec(),
            open_loop: COMPARE_OPEN_LOOP.to_vec(),
            shooting_coordinates: ShootingCoordinates::Inputs,
            ddp_hessian: Curvature::GaussNewton,
            stop: StopToken::process(),
        })
    }

    /// The static-feedback methods (each from zero, LQR and the relaxation): at least
    /// one, none twice. Default [`COMPARE_METHODS`].
    pub fn with_methods(mut self, methods: &[Method]) -> Result<Self> {
        once_each(methods, "methods", "method", |m| m.to_string())?;
        self.methods = methods.to_vec();
        Ok(self)
    }

    pub fn methods(&self) -> &[Method] {
        &self.methods
    }

    /// The open-loop methods (each from zero and from the relaxation; DDP's run also
    /// gives the time-varying feedback): at least one, none twice. Default
    /// [`COMPARE_OPEN_LOOP`]. Single shooting is the slow one on unstable plants (its
    /// gradient passes through the open-loop plant's growing modes), so leaving it out
    /// is the way to a quick comparison there.
    pub fn with_open_loop(mut self, methods: &[OpenLoopMethod]) -> Result<Self> {
        once_each(methods, "open_loop", "open-loop method", |m| m.name().to_string())?;
        self.open_loop = methods.to_vec();
        Ok(self)
    }

    pub fn open_loop(&self) -> &[OpenLoopMethod] {
        &self.open_loop
    }

    /// The parameters of the single-shooting runs. Default
    /// [`ShootingCoordinates::Inputs`]; [`ShootingCoordinates::Riccati`] is the one that
    /// converges where the open-loop plant is unstable and its linearisation's gains hold
    /// the plant (the planar quadrotor's hover), and may stall where they do not (the
    /// cart-pole far from upright).
    pub fn with_shooting_coordinates(mut self, c: ShootingCoordinates) -> Self {
        self.shooting_coordinates = c;
        self
    }

    pub fn shooting_coordinates(&self) -> ShootingCoordinates {
        self.shooting_coordinates
    }

    /// DDP's stage Hessians. Default [`Curvature::GaussNewton`] (iLQR);
    /// [`Curvature::Exact`] is DDP proper (the plant's and the terms' second
    /// derivatives), whose gains at the optimum are the optimal inputs' sensitivity to the
    /// state: on the cart-pole's start 0 from zero it reaches the Gauss-Newton run's
    /// optimum in 55 iterations against 2172.
    pub fn with_ddp_hessian(mut self, c: Curvature) -> Self {
        self.ddp_hessian = c;
        self
    }

    pub fn ddp_hessian(&self) -> Curvature {
        self.ddp_hessian
    }

    /// The stop request every run of the comparison watches: once it is set, each run
    /// ends after its current iteration (termination `interrupted`), the runs not begun
    /// end at their start, and the robustness lines are left out. Default: the process's
    /// token ([`StopToken::process`], the command line's Ctrl-C).
    pub fn with_stop(mut self, stop: StopToken) -> Self {
        self.stop = stop;
        self
    }

    pub fn stop(&self) -> &StopToken {
        &self.stop
    }

    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    pub fn max_iter(&self) -> u64 {
        self.max_iter
    }

    pub fn trials(&self) -> usize {
        self.trials
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The feedback runs' settings: relative 1e-12, at most `max_iter`, watching the
    /// comparison's stop token.
    pub fn feedback(&self) -> Result<Settings> {
        Ok(compare_settings(self.max_iter)?.with_stop(self.stop.clone()))
    }
}

/// `Ok` when `list` (the setting `field`) names at least one `what` and none twice.
fn once_each<T: PartialEq>(list: &[T], field: &str, what: &str, name: impl Fn(&T) -> String) -> Result<()> {
    if list.is_empty() {
        return Err(Error::invalid(COMPARE, field, format!("expected at least one {what}")));
    }
    match list.iter().enumerate().find(|(i, m)| list[..*i].contains(m)) {
        Some((_, m)) => Err(Error::invalid(COMPARE, field, format!("`{}` is listed twice", name(m)))),
        None => Ok(()),
    }
}

/// Robustness trials per perturbation a comparison may ask for.
pub const MAX_TRIALS: usize = 100_000;

/// The perturbations of the robustness lines: the paper problem's force disturbance of
/// ±0.1 held 1 s and ±20 % parameter errors (see [`Perturbation`] for other plants).
pub const PERTURBATIONS: [Perturbation; 2] = [
    Perturbation::Disturbance { amplitude: 0.1, hold: 1.0 },
    Perturbation::Parameters { spread: 0.2 },
];

/// Settings of the comparison's feedback runs: relative 1e-12, at most `max_iter`.
pub fn compare_settings(max_iter: u64) -> Result<Settings> {
    Settings::new(StopRule::Rel, 1e-12)?.with_max_iter(max_iter)
}

/// The certificate's bound on the relative gradient of a stationary point.
pub use super::certificate::GRADIENT_TOLERANCE as CERTIFICATE_TOLERANCE;

#[derive(Clone, Copy)]
enum Task {
    Feedback(Method, &'static str),
    Transcription(&'static str),
    Shooting(&'static str),
    Ddp(&'static str),
}

/// Runs every method of the comparison on design start `start` of `s`, in parallel
/// (on rayon's pool), rows in a fixed order; then the robustness lines.
pub fn compare(s: &Problem, start: usize, settings: &CompareSettings) -> Result<Comparison> {
    use rayon::prelude::*;
    s.start_at(start)?;
    // The comparison's own stopping rule, with the problem file's solver constants.
    let st = with_solver_section(settings.feedback()?, &s.synthesis.solver, &s.source)?;
    // What the problem's terms allow: the transcription (and the relaxation warm starts,
    // which solve its QP) needs Gauss-Newton models of every term, DDP second derivatives.
    let mut skipped = Vec::new();
    let nonlinear = s.nonlinear.is_some();
    let linear = if nonlinear {
        std::borrow::Cow::Owned(s.linearised())
    } else {
        std::borrow::Cow::Borrowed(s)
    };
    // The relaxation warm starts solve the linear plant's QP (a nonlinear plant's: its
    // linearisation's, as its LQR gain), once, before the runs; each row that starts
    // from it is charged the time of building and solving it.
    let t0 = std::time::Instant::now();
    let (transcribable, relaxation) = match Transcription::new(&linear, start) {
        Ok(qp) => match qp.gauss_newton_relaxation() {
            Ok(inputs) => (
                true,
                Some(Relaxation {
                    inputs,
                    seconds: t0.elapsed().as_secs_f64(),
                }),
            ),
            Err(e) => {
                skipped.push(format!("the relaxation warm starts: {e}"));
                (true, None)
            }
        },
        Err(e) => {
            skipped.push(format!("transcription and the relaxation warm starts: {e}"));
            (false, None)
        }
    };
    let warm_starts = Warm {
        linear: &linear,
        relaxation: relaxation.as_ref(),
    };
    let first_order = s.rollout()?.first_order_only().map(str::to_string);
    if let Some(term) = &first_order {
        skipped.push(format!(
            "ddp and the time-varying feedback: the cost term `{term}` has no second derivatives"
        ));
    }
    let inits: &[&'static str] = if relaxation.is_some() { &["zero", "relaxation"] } else { &["zero"] };
    let mut tasks = Vec::new();
    for &method in &settings.methods {
        for init in ["zero", "lqr", "relaxation"] {
            if init != "relaxation" || relaxation.is_some() {
                tasks.push(Task::Feedback(method, init));
            }
        }
    }
    let chosen = |m| settings.open_loop.contains(&m);
    for &init in inits {
        if transcribable && chosen(OpenLoopMethod::Transcription) {
            tasks.push(Task::Transcription(init));
        }
        if chosen(OpenLoopMethod::Shooting) {
            tasks.push(Task::Shooting(init));
        }
        if first_order.is_none() && chosen(OpenLoopMethod::Ddp) {
            tasks.push(Task::Ddp(init));
        }
    }
    // A feedback run its warm start cannot begin (the masked LQR gain can destabilise
    // the closed loop) is one skipped row, not the end of the comparison.
    let results: Vec<Result<(CompareRow, Option<TimeVaryingFeedback>)>> = tasks
        .par_iter()
        .map(|&t| run_task(s, start, &st, settings, &warm_starts, t))
        .collect();
    let mut runs = Vec::new();
    for (task, result) in tasks.iter().zip(results) {
        match (task, result) {
            (_, Ok(run)) => runs.push(run),
            (Task::Feedback(method, init), Err(e)) => skipped.push(format!("{method} from {init}: {e}")),
            (_, Err(e)) => return Err(e),
        }
    }
    // The time-varying feedback is the policy of the lowest-cost DDP run (the first of
    // equal ones, from zero): from zero DDP can end in a worse local optimum than from
    // the relaxation (the cart-pole's start 0: 81.90 against 1.46), and the contender is
    // time-varying feedback at its best, as the other two are. Lowest by the policy's
    // own cost, simulated closed loop (the contender is the policy), not by its open-loop
    // row's, which on a strongly unstable plant is the rounding noise of its inputs.
    let rollout = s.rollout()?;
    let plant = match &s.nonlinear {
        Some(_) => Some(s.nonlinear_plant("the time-varying feedback")?),
        None => None,
    };
    let mut rows = Vec::new();
    let mut best_policy: Option<(usize, TimeVaryingFeedback, f64)> = None;
    for (row, policy) in runs {
        rows.push(row);
        if let Some(p) = policy {
            let (_, evaluation) = match &plant {
                Some(plant) => rollout.run_time_varying_through(plant.as_ref(), &p, &s.starts[start], None)?,
                None => rollout.run_time_varying(&p, &s.starts[start], None)?,
            };
            // Equal to 1e-9 relative (one optimum, its last bits) keeps the first.
            if best_policy.as_ref().is_none_or(|(_, _, j)| evaluation.total < *j - 1e-9 * j.abs()) {
                best_policy = Some((rows.len() - 1, p, evaluation.total));
            }
        }
    }
    let mut time_varying = None;
    if let Some((i, p, cost)) = best_policy {
        let r = &rows[i];
        let tv = CompareRow {
            kind: Contender::TimeVarying,
            method: r.method.clone(),
            init: r.init,
            cost,
            iterations: r.iterations,
            evaluations: r.evaluations,
            seconds: r.seconds,
            termination: r.termination.clone(),
            note: "the gains of DDP's last backward pass around its optimum, simulated as a policy from the start".into(),
            result: r.result.clone(),
            certificate: None,
            rounding: None,
        };
        time_varying = Some((tv, p));
    }
    let time_varying = time_varying.map(|(row, p)| {
        rows.push(row);
        (rows.len() - 1, p)
    });
    let mut out = Comparison {
        problem: s.name.clone(),
        start,
        settings: settings.clone(),
        rows,
        policies: Vec::new(),
        robustness: Vec::new(),
        time_varying: None,
        skipped,
    };
    let best = |kind| {
        out.rows
            .iter()
            .enumerate()
            .filter(|(_, r)| r.kind == kind)
            .min_by(|a, b| a.1.cost.total_cmp(&b.1.cost))
            .map(|(i, _)| i)
    };
    let (Some(fb), Some(ol)) = (best(Contender::Feedback), best(Contender::OpenLoop)) else {
        return Err(Error::Solver(format!(
            "the comparison has no feedback or no open-loop row (not run: {})",
            if out.skipped.is_empty() {
                "none".into()
            } else {
                out.skipped.join("; ")
            }
        )));
    };
    out.policies = [Some(fb), Some(ol), time_varying.as_ref().map(|t| t.0)]
        .into_iter()
        .flatten()
        .collect();
    if settings.trials > 0 && settings.stop.requested() {
        out.skipped.push("the robustness lines: the comparison was interrupted".into());
    } else if settings.trials > 0 {
        // A problem with the one start, so policy index 0 is that start's.
        let mut one = s.clone();
        one.starts = vec![s.starts[start].clone()];
        let gain = ColMat {
            rows: s.nu(),
            cols: s.ny(),
            data: out.rows[fb].result.clone(),
        };
        let inputs = vec![out.rows[ol].result.clone()];
        let tv: Vec<TimeVaryingFeedback> = time_varying.iter().map(|t| t.1.clone()).collect();
        let costs = |ms: &[Metrics]| mean_p95(&ms.iter().map(|m| m.cost).collect::<Vec<_>>());
        let nominal: Vec<(f64, f64)> = out.policies.iter().map(|&i| (out.rows[i].cost, out.rows[i].cost)).collect();
        out.robustness.push(RobustnessLine {
            perturbation: None,
            label: "none (nominal)".into(),
            cost: nominal,
        });
        for p in PERTURBATIONS {
            let t = study(&one, &gain, &inputs, &tv, &[0], p, settings.trials, settings.seed)?;
            let mut cost = vec![costs(&t.feedback), costs(&t.open_loop)];
            if !tv.is_empty() {
                cost.push(costs(&t.time_varying));
            }
            out.robustness.push(RobustnessLine {
                perturbation: Some(p),
                label: p.label_on(s),
                cost,
            });
        }
    }
    out.time_varying = time_varying.map(|t| t.1);
    Ok(out)
}

/// The relaxation's inputs and the time building and solving its QP took.
struct Relaxation {
    inputs: Vec<f64>,
    seconds: f64,
}

/// What the runs share: the linear plant the warm starts are computed on (a nonlinear
/// plant's linearisation) and the relaxation, when its QP could be solved.
struct Warm<'a> {
    linear: &'a Problem,
    relaxation: Option<&'a Relaxation>,
}

impl Warm<'_> {
    /// The relaxation's inputs, for a run from `init = "relaxation"`.
    fn inputs(&self) -> Result<Vec<f64>> {
        self.relaxation
            .map(|r| r.inputs.clone())
            .ok_or_else(|| Error::Solver("compare: the relaxation warm start was not computed".into()))
    }

    /// The seconds a run from `init` is charged for its shared warm start.
    fn seconds(&self, init: &str) -> f64 {
        match (init, self.relaxation) {
            ("relaxation", Some(r)) => r.seconds,
            _ => 0.0,
        }
    }
}

fn run_task(
    s: &Problem,
    start: usize,
    st: &Settings,
    settings: &CompareSettings,
    warm_starts: &Warm,
    task: Task,
) -> Result<(CompareRow, Option<TimeVaryingFeedback>)> {
    let t0 = std::time::Instant::now();
    let stop = &settings.stop;
    let riccati = settings.shooting_coordinates == ShootingCoordinates::Riccati;
    let ddp_settings = DdpSettings::default().with_curvature(settings.ddp_hessian).with_stop(stop.clone());
    let transcription_settings = TranscriptionSettings::default().with_stop(stop.clone());
    let shooting_st = || Ok::<_, Error>(shooting_settings()?.with_stop(stop.clone()));
    match task {
        Task::Feedback(method, init) => {
            // Named gains come masked (and projected onto tied classes), as for synthesize;
            // the relaxation's, fitted to the inputs solved once for every run.
            let k0: ColMat = match init {
                "relaxation" => masked(s, gain_fitted_to(warm_starts.linear, start, &warm_starts.inputs()?)?),
                _ => named_gain(s, init, Some(start))?.ok_or_else(|| Error::Solver(format!("compare: no warm start named `{init}`")))?,
            };
            let warm = warm_starts.seconds(init) + t0.elapsed().as_secs_f64();
            let d = design(s, method, Starts::One(start), Some(&k0), st, &mut |_| {})?;
            let first = d.outcome.log.first().map(|r| r.gradient_norm);
            // An interrupted comparison is not kept waiting for the eigenvalues: none
            // begun after the request, and one under way ends at its next product.
            let certificate = (!stop.requested())
                .then(|| certify_finite(s, &d.gain, Some(start), first, CERTIFICATE_TOLERANCE, Hessian::Always, stop).ok())
                .flatten();
            Ok((
                CompareRow {
                    kind: Contender::Feedback,
                    method: method.to_string(),
                    init,
                    cost: d.breakdown.total,
                    iterations: d.outcome.iterations,
                    evaluations: d.outcome.cost_evaluations,
                    seconds: warm + d.outcome.seconds,
                    termination: d.outcome.termination.to_string(),
                    note: format!(
                        "J(K0) = {:.4}; |g| = {:.2e}; max Re eig(A-BK) = {:.3e} (excited states)",
                        d.outcome.log.first().map_or(f64::NAN, |r| r.cost),
                        d.outcome.gradient_norm,
                        d.closed_loop.abscissa_excited
                    ),
                    result: d.gain.data.clone(),
                    certificate,
                    rounding: Some(d.rounding),
                },
                None,
            ))
        }
        Task::Transcription(init) | Task::Shooting(init) | Task::Ddp(init) if s.nonlinear.is_some() => {
            // Through the plant, from zero inputs or from the relaxation's: the
            // linearisation's QP at the equilibrium, as `openloop --init relaxation`.
            let plant = s.nonlinear_plant("the open loop")?;
            let ol = s.nonlinear_open_loop(plant.clone(), start)?;
            // The linearisation's Riccati coordinates, closed around the plant itself.
            let ol = match task {
                Task::Shooting(_) if riccati => ol.with_riccati_coordinates(s.riccati_coordinates()?)?,
                _ => ol,
            };
            let u0 = match init {
                "relaxation" => warm_starts.inputs()?,
                _ => vec![0.0; crate::objective::Objective::dim(&ol)],
            };
            let r = match task {
                Task::Transcription(_) => {
                    transcription_through(&Transcription::through(s, start, plant)?, &ol, u0, &transcription_settings)?
                }
                Task::Ddp(_) => ddp_through(&ol, u0, &ddp_settings)?,
                _ => shooting_through(&ol, u0, SHOOTING_METHOD, &shooting_st()?)?,
            };
            Ok(open_loop_row(
                task,
                init,
                warm_starts.seconds(init) + t0.elapsed().as_secs_f64() - r.seconds,
                r,
            ))
        }
        Task::Transcription(init) | Task::Shooting(init) | Task::Ddp(init) => {
            let ol = s.open_loop(start)?;
            // The coordinates' Riccati sweep counts as warm start.
            let ol = match task {
                Task::Shooting(_) if riccati => ol.with_riccati_coordinates(s.riccati_coordinates()?),
                _ => ol,
            };
            let qp = match task {
                Task::Transcription(_) => Some(Transcription::new(s, start)?),
                _ => None,
            };
            let u0 = match init {
                "relaxation" => warm_starts.inputs()?,
                _ => vec![0.0; crate::objective::Objective::dim(&ol)],
            };
            let warm = warm_starts.seconds(init) + t0.elapsed().as_secs_f64();
            let r = match (task, &qp) {
                (Task::Transcription(_), Some(t)) => transcription(t, &ol, u0, &transcription_settings)?,
                (Task::Ddp(_), _) => ddp(&ol, u0, &ddp_settings)?,
                _ => shooting(&ol, u0, SHOOTING_METHOD, &shooting_st()?)?,
            };
            Ok(open_loop_row(task, init, warm, r))
        }
    }
}

/// The row of an open-loop run `r` of `task` from `init` (`warm` seconds of warm start
/// before it), with DDP's policy.
fn open_loop_row(task: Task, init: &'static str, warm: f64, r: OpenLoopResult) -> (CompareRow, Option<TimeVaryingFeedback>) {
    (
        CompareRow {
            kind: Contender::OpenLoop,
            method: r.method.name().into(),
            init,
            cost: r.cost,
            iterations: r.iterations,
            evaluations: r.evaluations,
            seconds: warm + r.seconds,
            termination: r.termination.clone(),
            note: match task {
                Task::Transcription(_) => format!("max dynamics violation {:.1e}", r.max_dynamics_violation),
                Task::Ddp(_) => format!(
                    "its own last trajectory costs {:.10}; also returns time-varying feedback gains around it (openloop \
                     --method ddp writes them)",
                    r.log.last().map_or(f64::NAN, |l| l.1)
                ),
                _ => String::new(),
            },
            result: r.inputs.data.clone(),
            certificate: None,
            rounding: Some(r.rounding),
        },
        r.policy,
    )
}
