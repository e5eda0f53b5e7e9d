//! Feedback against open loop on one start (paper IV-C): every method from zero and
//! from its warm start (open loop: transcription, shooting and DDP), as `compare.csv`
//! and `compare.md`.

use super::Baselines;
use crate::baseline::{
    ddp, fitted_gain, lqr_gain, shooting, shooting_settings, transcription, DdpSettings, Transcription, TranscriptionSettings,
    SHOOTING_METHOD,
};
use crate::error::Result;
use crate::linalg::ColMat;
use crate::problem::Problem;
use crate::solvers::{Method, Settings, StopRule};
use crate::synthesis::{design, Starts};

/// One line of the comparison.
#[derive(Clone, Debug)]
pub struct CompareRow {
    /// `feedback` or `open loop`.
    pub kind: &'static str,
    pub method: String,
    pub init: &'static str,
    pub cost: f64,
    pub iterations: u64,
    pub evaluations: u64,
    /// Wall time of the run, warm-start computation included.
    pub seconds: f64,
    pub termination: String,
    pub note: String,
    /// The designed gain (feedback rows) or input sequence (open-loop rows).
    pub result: Vec<f64>,
}

/// Settings of the comparison's feedback runs: relative 1e-12, at most `max_iter`.
pub fn compare_settings(max_iter: u64) -> Result<Settings> {
    Settings::new(StopRule::Rel, 1e-12)?.with_max_iter(max_iter)
}

#[derive(Clone, Copy)]
enum Task {
    Feedback(Method, &'static str),
    Transcription(&'static str),
    Shooting(&'static str),
    Ddp(&'static str),
}

/// Runs every method of the comparison on design start `start` of `s`, in parallel
/// (on rayon's pool), rows in a fixed order.
pub fn compare(s: &Problem, start: usize, max_iter: u64) -> Result<Vec<CompareRow>> {
    use rayon::prelude::*;
    let st = compare_settings(max_iter)?;
    let mut tasks = Vec::new();
    for method in [Method::Bfgs, Method::Lbfgs] {
        for init in ["zero", "lqr", "relaxation"] {
            tasks.push(Task::Feedback(method, init));
        }
    }
    // DDP needs second derivatives of every cost term.
    let ddp_fits = s.open_loop(start)?.rollout().first_order_only().is_none();
    for init in ["zero", "relaxation"] {
        tasks.push(Task::Transcription(init));
        tasks.push(Task::Shooting(init));
        if ddp_fits {
            tasks.push(Task::Ddp(init));
        }
    }
    tasks.par_iter().map(|&t| run_task(s, start, &st, t)).collect()
}

fn run_task(s: &Problem, start: usize, st: &Settings, task: Task) -> Result<CompareRow> {
    let t0 = std::time::Instant::now();
    match task {
        Task::Feedback(method, init) => {
            let k0: ColMat = match init {
                "zero" => ColMat::zeros(s.nu(), s.ny()),
                "lqr" => lqr_gain(s)?,
                _ => fitted_gain(s, Some(start))?,
            };
            let warm = t0.elapsed().as_secs_f64();
            let d = design(s, method, Starts::One(start), Some(&k0), st, &mut |_| {})?;
            Ok(CompareRow {
                kind: "feedback",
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
            })
        }
        Task::Transcription(init) | Task::Shooting(init) | Task::Ddp(init) => {
            let ol = s.open_loop(start)?;
            let t = Transcription::new(s, start)?;
            let u0 = if init == "zero" {
                vec![0.0; crate::objective::Objective::dim(&ol)]
            } else {
                t.gauss_newton_relaxation(&ol)?
            };
            let warm = t0.elapsed().as_secs_f64();
            let r = match task {
                Task::Transcription(_) => transcription(&t, &ol, u0, &TranscriptionSettings::default())?,
                Task::Ddp(_) => ddp(&ol, u0, &DdpSettings::default())?,
                _ => shooting(&ol, u0, SHOOTING_METHOD, &shooting_settings()?)?,
            };
            Ok(CompareRow {
                kind: "open loop",
                method: r.method.name().into(),
                init,
                cost: r.cost,
                iterations: r.iterations,
                evaluations: r.evaluations,
                seconds: warm + r.seconds,
                termination: r.termination.clone(),
                note: match task {
                    Task::Transcription(_) => format!("max dynamics violation {:.1e}", r.max_dynamics_violation),
                    Task::Ddp(_) => "also returns time-varying feedback gains (openloop --method ddp writes them)".into(),
                    _ => String::new(),
                },
                result: r.inputs.data.clone(),
            })
        }
    }
}

/// `compare.csv`.
pub fn compare_csv(rows: &[CompareRow]) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "kind",
        "method",
        "init",
        "J",
        "iterations",
        "evaluations",
        "seconds",
        "termination",
        "note",
    ])?;
    for r in rows {
        w.write_record([
            r.kind.to_string(),
            r.method.clone(),
            r.init.to_string(),
            format!("{:?}", r.cost),
            r.iterations.to_string(),
            r.evaluations.to_string(),
            format!("{:.4}", r.seconds),
            r.termination.clone(),
            r.note.clone(),
        ])?;
    }
    w.into_inner().map_err(|e| crate::Error::Solver(format!("csv buffer: {e}")))
}

/// `compare.md`: our rows, then the paper's IV-C figures, then what the numbers say.
pub fn compare_markdown(s: &Problem, rows: &[CompareRow], baselines: &Baselines, command: &str, max_iter: u64) -> String {
    let shooting = shooting_settings().expect("the default shooting settings are valid");
    let mut md = format!("# Feedback against open loop: {}\n\nGenerated by `{command}`.\n\n", s.name);
    md.push_str(&format!(
        "Start 0, h = {}, T = {}. Feedback: static gain, relative cost change < 1e-12 or {max_iter} iterations. \
         Open loop: transcription (Gauss-Newton SQP on Clarabel, relative change < 1e-12) and single shooting \
         ({}, memory {}, relative change < {:e}). Warm starts: `lqr` = infinite-horizon discrete LQR gain, \
         `relaxation` = the Gauss-Newton QP at the start formation (its inputs for the open loop, a gain fitted \
         to its trajectory for the feedback). Times include computing the warm start.\n\n",
        s.step, s.horizon, SHOOTING_METHOD, shooting.memory, shooting.tolerance
    ));
    md.push_str(
        "| kind | method | init | J | iterations | evaluations | time [s] | termination |\n|---|---|---|---:|---:|---:|---:|---|\n",
    );
    for r in rows {
        md.push_str(&format!(
            "| {} | {} | {} | {:.6} | {} | {} | {:.3} | {} |\n",
            r.kind, r.method, r.init, r.cost, r.iterations, r.evaluations, r.seconds, r.termination
        ));
    }
    let get = |q: &str, m: &str| baselines.get("IV-C", q, m).map_or("—".to_string(), |v| format!("{v}"));
    md.push_str(&format!(
        "\nThe paper (IV-C): feedback by BFGS J = {} after {} iterations and {} s; open loop by fminunc J = {} after {} s.\n\n",
        get("cost", "feedback_bfgs"),
        get("iterations", "feedback_bfgs"),
        get("seconds", "feedback_bfgs"),
        get("cost", "openloop_fminunc"),
        get("seconds", "openloop_fminunc"),
    ));
    let best = |kind: &str| rows.iter().filter(|r| r.kind == kind).map(|r| r.cost).fold(f64::INFINITY, f64::min);
    let (fb, ol) = (best("feedback"), best("open loop"));
    let ol_rows: Vec<f64> = rows.iter().filter(|r| r.kind == "open loop").map(|r| r.cost).collect();
    let spread = ol_rows.iter().fold(0.0f64, |m, c| m.max(((c - ol) / ol).abs()));
    md.push_str(&format!(
        "Best feedback J = {fb:.6}, best open-loop J = {ol:.6}: the open loop is {:.2} % lower, as it must be \
         (any static gain's input sequence is one feasible open-loop input). The four open-loop runs agree to \
         {spread:.1e} relative. The paper's open-loop figure (7.92) is below this optimum of the spec's J_h, and its \
         feedback figure (11.13) above ours: its discretisation and quadrature are not stated (spec §4 fixes ours), \
         and its optimisers stopped at a loose tolerance.\n\n",
        100.0 * (fb - ol) / fb
    ));
    md.push_str("Notes per run:\n\n");
    for r in rows.iter().filter(|r| !r.note.is_empty()) {
        md.push_str(&format!("- {} {} from {}: {}\n", r.kind, r.method, r.init, r.note));
    }
    md
}
