//! The open-loop baseline (paper IV-C): the input sequence optimised directly, by
//! single shooting (L-BFGS on [`OpenLoop`](crate::objective::OpenLoop) with the adjoint
//! gradient, the analogue of the paper's fminunc), by direct transcription (a
//! Gauss-Newton SQP whose convex QPs Clarabel solves), or by DDP (iLQR), which also
//! returns time-varying feedback gains around its trajectory.

mod ddp;
mod relaxation;
mod shooting;
mod transcription;

pub use ddp::{ddp, ddp_through, DdpSettings, DEFAULT_TOLERANCE as DDP_TOLERANCE};
pub use relaxation::{fitted_gain, gain_fitted_to, lqr_gain};
pub use shooting::{shooting, shooting_from, shooting_settings, shooting_through, SHOOTING_METHOD};
pub use transcription::{
    transcription, transcription_through, Transcription, TranscriptionSettings, DEFECT_TOLERANCE, TRANSCRIPTION_MAX_ITER,
};

use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::problem::Problem;
use crate::solvers::{Method, Settings, StopRule, StopToken};

/// The open-loop methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OpenLoopMethod {
    Shooting,
    Transcription,
    Ddp,
}

impl OpenLoopMethod {
    pub fn name(self) -> &'static str {
        match self {
            OpenLoopMethod::Shooting => "shooting",
            OpenLoopMethod::Transcription => "transcription",
            OpenLoopMethod::Ddp => "ddp",
        }
    }
}

impl std::str::FromStr for OpenLoopMethod {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "shooting" => Ok(OpenLoopMethod::Shooting),
            "transcription" => Ok(OpenLoopMethod::Transcription),
            "ddp" => Ok(OpenLoopMethod::Ddp),
            other => Err(format!("expected `shooting`, `transcription` or `ddp`, found `{other}`")),
        }
    }
}

/// The parameters single shooting runs over.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ShootingCoordinates {
    /// The input sequence itself, like the paper's fminunc.
    #[default]
    Inputs,
    /// The Riccati coordinates `w` of the problem's finite-horizon LQ part (on a
    /// nonlinear plant its linearisation's, closed around the plant itself): `v_k = C_k
    /// w_k - K_k e_k`, in which the quadratic part of `J_h` is `|w|^2`. The same optimum;
    /// fewer iterations, each dearer by the time-varying loop, and a Riccati sweep first.
    Riccati,
}

impl std::str::FromStr for ShootingCoordinates {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "inputs" => Ok(ShootingCoordinates::Inputs),
            "riccati" => Ok(ShootingCoordinates::Riccati),
            other => Err(format!("expected `riccati` or `inputs`, found `{other}`")),
        }
    }
}

/// The result of an open-loop optimisation.
#[derive(Clone, Debug)]
pub struct OpenLoopResult {
    pub method: OpenLoopMethod,
    /// `nu x (steps+1)`.
    pub inputs: ColMat,
    /// `nx x (steps+1)`, simulated from the inputs (not the transcription's variables);
    /// DDP's: its own last trajectory, the nominal of its policy (the same to within
    /// [`OpenLoopResult::rounding`]).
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
    /// The relative change of `cost` when the inputs and the start move by one rounding
    /// unit (`rho` of [`crate::objective::rounding`]): about 1e-16 where `cost` is
    /// reproducible, above [`crate::objective::rounding::ROUNDING_WARNING`] where the
    /// plant's growth over the horizon makes it noise in its printed digits.
    pub rounding: f64,
    /// One row per iteration: (iteration, cost, seconds).
    pub log: Vec<(u64, f64, f64)>,
    /// DDP's time-varying feedback around the result (`None` for the other methods).
    pub policy: Option<crate::rollout::TimeVaryingFeedback>,
}

/// The open-loop runs' iteration limit unless told otherwise (`openloop --max-iter`,
/// compare's shooting and DDP; the SQP stops at [`TRANSCRIPTION_MAX_ITER`]).
pub const OPEN_LOOP_MAX_ITER: u64 = 20_000;

/// Source name of the errors of [`OpenLoopOptions`] (fields: `tol`, `max_iter`,
/// `memory`, `solver`, `coordinates`, `hessian`, `init`).
pub const OPTIONS: &str = "open-loop options";

/// What one open-loop run does (the defaults are `trajbench openloop`'s).
#[derive(Clone, Debug)]
pub struct OpenLoopOptions {
    /// Design start (0-based).
    pub start: usize,
    /// `zero` or `relaxation` (the Gauss-Newton QP at the start, solved by Clarabel).
    pub init: String,
    /// Relative cost-change tolerance (default 1e-12 for transcription, the shooting
    /// default for shooting); for ddp the predicted-decrease tolerance (default
    /// [`DDP_TOLERANCE`]).
    pub tol: Option<f64>,
    pub max_iter: u64,
    /// L-BFGS memory (shooting).
    pub memory: usize,
    /// Shooting solver: `lbfgs-inplace`, `lbfgs`, `sd`, `bb`, `newton-tr` or
    /// `gauss-newton` (the last two on exact Hessian-vector products of the inputs).
    pub solver: String,
    /// Shooting parameters: `inputs` or `riccati`.
    pub coordinates: String,
    /// Shooting's stopping rule: `rel` (`|dJ| / |J| < tol`), `stationary` (`|g| <= tol
    /// max(|g_0| min(J / J_0, 1), |J| / max(1, |u|))`, or no progress over a window) or `abs`; `None`: the shooting
    /// default's ([`shooting_settings`]).
    pub rule: Option<String>,
    /// DDP's stage Hessians: `gauss-newton` or `exact`.
    pub hessian: String,
    /// The stop request the run watches (shooting, transcription and DDP alike: each
    /// ends after its current iteration with termination `interrupted`).
    pub stop: StopToken,
}

impl Default for OpenLoopOptions {
    fn default() -> Self {
        OpenLoopOptions {
            start: 0,
            init: "zero".into(),
            tol: None,
            max_iter: OPEN_LOOP_MAX_ITER,
            memory: 5,
            solver: "lbfgs-inplace".into(),
            coordinates: "inputs".into(),
            rule: None,
            hessian: "gauss-newton".into(),
            stop: StopToken::process(),
        }
    }
}

/// Runs one open-loop method from zero or the relaxation; every option is checked
/// before anything is computed.
pub fn solve_open_loop(s: &Problem, method: OpenLoopMethod, a: &OpenLoopOptions) -> Result<OpenLoopResult> {
    let default_tol = match method {
        OpenLoopMethod::Transcription => 1e-12,
        OpenLoopMethod::Ddp => ddp::DEFAULT_TOLERANCE,
        OpenLoopMethod::Shooting => shooting_settings()?.tolerance(),
    };
    let (start, init, tol, max_iter) = (a.start, a.init.as_str(), a.tol.unwrap_or(default_tol), a.max_iter);
    if !(tol.is_finite() && tol > 0.0) {
        return Err(Error::invalid(OPTIONS, "tol", format!("expected a finite number > 0, found {tol}")));
    }
    if max_iter == 0 {
        return Err(Error::invalid(OPTIONS, "max_iter", "expected at least 1"));
    }
    // Every option is checked before anything is computed.
    let solver = match a.solver.parse::<Method>() {
        Ok(m @ (Method::LbfgsInPlace | Method::Lbfgs | Method::Sd | Method::Bb | Method::NewtonTr | Method::GaussNewton)) => m,
        // Dense BFGS would store a 36 018 x 36 018 matrix.
        _ => {
            return Err(Error::invalid(
                OPTIONS,
                "solver",
                format!(
                    "expected `lbfgs-inplace`, `lbfgs`, `sd`, `bb`, `newton-tr` or `gauss-newton`, found `{}`",
                    a.solver
                ),
            ))
        }
    };
    let coordinates: ShootingCoordinates = a
        .coordinates
        .parse()
        .map_err(|m: String| Error::invalid(OPTIONS, "coordinates", m))?;
    let riccati = coordinates == ShootingCoordinates::Riccati;
    let curvature: crate::cost::Curvature = a.hessian.parse().map_err(|m: String| Error::invalid(OPTIONS, "hessian", m))?;
    if method == OpenLoopMethod::Shooting && riccati && solver.second_order() && s.nonlinear.is_some() {
        // Closed around the plant itself the map to the inputs is not affine.
        return Err(Error::invalid(
            OPTIONS,
            "coordinates",
            format!(
                "{solver} takes the inputs themselves (`inputs`) on a nonlinear plant: its Hessian-vector products there are in input coordinates"
            ),
        ));
    }
    if method == OpenLoopMethod::Ddp && riccati {
        return Err(Error::invalid(OPTIONS, "coordinates", "ddp takes the inputs themselves (`inputs`)"));
    }
    let ddp_st = DdpSettings::new(tol, max_iter, curvature)
        .map_err(|_| Error::invalid(OPTIONS, "tol", "expected a finite number > 0"))?
        .with_stop(a.stop.clone());
    // Memory, before anything of the horizon's size is allocated.
    let (nx, nu, m) = (s.nx() as f64, s.nu() as f64, s.steps() as f64 + 1.0);
    let mut need = crate::memory::rollout_estimate(s.nx(), s.nu(), s.steps(), 1);
    let mut way_out = "use fewer grid points (a larger [time] step or a shorter horizon)".to_string();
    if method == OpenLoopMethod::Ddp {
        // The gains of a backward pass and the policy's copy: nu nx numbers per grid point.
        need = need
            .add("DDP's time-varying gains (two copies)", 2.0 * 8.0 * nu * nx * m)
            .add("the trajectories", 4.0 * 8.0 * (nx + nu) * m);
        way_out.push_str(" or --method shooting");
    }
    if method == OpenLoopMethod::Transcription || init == "relaxation" {
        let qp = crate::memory::transcription_bytes(s.nx(), s.nu(), s.steps());
        need = need.add("the transcription's QP (KKT matrix and its factors)", qp);
        way_out.push_str(", --method ddp or --method shooting from zero");
    }
    need.check(crate::memory::available_bytes(), &way_out)?;
    let rule = match &a.rule {
        Some(r) => r.parse::<StopRule>().map_err(|m| Error::invalid(OPTIONS, "rule", m))?,
        None => shooting_settings()?.rule(),
    };
    let shooting_st = Settings::new(rule, tol)?
        .with_max_iter(max_iter)?
        .with_memory(a.memory)
        .map_err(|_| Error::invalid(OPTIONS, "memory", "expected at least 1"))?
        .with_stop(a.stop.clone());
    // The SQP runs at most its default limit, whatever `max_iter`.
    let transcription_st = TranscriptionSettings::default()
        .with_tolerance(tol)?
        .with_max_iter(max_iter.min(TRANSCRIPTION_MAX_ITER))?
        .with_stop(a.stop.clone());
    let points = s.steps() + 1;
    if s.nonlinear.is_some() {
        // One plant for the objective and the transcription (which checks it is the same).
        let plant = s.nonlinear_plant("the nonlinear open loop")?;
        let objective = s.nonlinear_open_loop(plant.clone(), start)?;
        let initial = match init {
            "zero" => vec![0.0; s.nu() * points],
            // The Gauss-Newton QP of the linearisation at the equilibrium.
            "relaxation" => Transcription::new(&s.linearised(), start)?.gauss_newton_relaxation()?,
            other => {
                return Err(Error::invalid(
                    OPTIONS,
                    "init",
                    format!("expected `zero` or `relaxation` (`lqr` is for linear plants), found `{other}`"),
                ))
            }
        };
        return match method {
            OpenLoopMethod::Shooting => {
                // The linearisation's Riccati coordinates, closed around the plant itself.
                let objective = if riccati {
                    objective.with_riccati_coordinates(s.riccati_coordinates()?)?
                } else {
                    objective
                };
                shooting_through(&objective, initial, solver, &shooting_st)
            }
            OpenLoopMethod::Transcription => {
                let t = Transcription::through(s, start, plant)?;
                transcription_through(&t, &objective, initial, &transcription_st)
            }
            OpenLoopMethod::Ddp => ddp_through(&objective, initial, &ddp_st),
        };
    }
    let objective = s.open_loop(start)?;
    let t = match (method, init) {
        (OpenLoopMethod::Transcription, _) | (_, "relaxation") => Some(Transcription::new(s, start)?),
        _ => None,
    };
    // `lqr`: the finite-horizon LQR loop of the quadratic terms, `w = 0` in Riccati
    // coordinates (the quadratic part's optimum).
    let lqr = (init == "lqr").then(|| s.riccati_coordinates()).transpose()?;
    let initial = match (init, &lqr) {
        ("zero", _) => vec![0.0; s.nu() * points],
        ("relaxation", _) => t.as_ref().map(|t| t.gauss_newton_relaxation()).transpose()?.unwrap_or_default(),
        ("lqr", Some(c)) => objective
            .rollout()
            .riccati_inputs(c, &vec![0.0; s.nu() * points], objective.start()),
        (other, _) => {
            return Err(Error::invalid(
                OPTIONS,
                "init",
                format!("expected `zero`, `relaxation` or `lqr`, found `{other}`"),
            ))
        }
    };
    match method {
        OpenLoopMethod::Shooting => {
            if riccati {
                let objective = objective.with_riccati_coordinates(match lqr {
                    Some(c) => c,
                    None => s.riccati_coordinates()?,
                });
                // From `w = 0` itself: its inputs, simulated open loop, would not give
                // it back on a strongly unstable plant.
                let params = match init {
                    "lqr" => vec![0.0; s.nu() * points],
                    _ => objective.params_of(&initial)?,
                };
                return shooting_from(&objective, params, solver, &shooting_st);
            }
            shooting(&objective, initial, solver, &shooting_st)
        }
        OpenLoopMethod::Transcription => transcription(t.as_ref().expect("built above"), &objective, initial, &transcription_st),
        OpenLoopMethod::Ddp => ddp(&objective, initial, &ddp_st),
    }
}
