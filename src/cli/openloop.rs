//! `trajbench openloop`: the optimised open-loop input of one start (paper IV-C).

use super::{num, Format};
use crate::baseline::{solve_open_loop, OpenLoopMethod, OpenLoopOptions, OpenLoopResult, OPTIONS};
use crate::error::{Error, Result};
use crate::problem::{gain_file, Problem};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct OpenLoopArgs {
    /// Problem file (TOML).
    pub problem: PathBuf,
    /// transcription | shooting | ddp (iLQR; also writes its time-varying gains, gains.csv).
    #[arg(long, default_value = "transcription")]
    pub method: String,
    /// Design start (0-based).
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// zero | relaxation (the Gauss-Newton QP at the start formation, solved by Clarabel) | lqr (linear plants: the finite-horizon LQR loop of the quadratic terms, w = 0 in Riccati coordinates).
    #[arg(long, default_value = "zero")]
    pub init: String,
    /// Tolerance: transcription's relative cost change [default: 1e-12]; shooting's
    /// stopping rule's (`--rule`) [default: 1e-8, of the stationary rule's gradient
    /// test]; for ddp the model's predicted decrease relative to J [default: 1e-10].
    #[arg(long)]
    pub tol: Option<f64>,
    /// Iteration limit.
    #[arg(long, default_value_t = crate::baseline::OPEN_LOOP_MAX_ITER)]
    pub max_iter: u64,
    /// L-BFGS memory (shooting).
    #[arg(long, default_value_t = 5)]
    pub memory: usize,
    /// Shooting solver: lbfgs-inplace (ours) | lbfgs (argmin's) | sd | bb | newton-tr | gauss-newton (the last two in Riccati coordinates on linear plants only).
    #[arg(long, default_value = "lbfgs-inplace")]
    pub solver: String,
    /// Shooting parameters: inputs (the input sequence itself, like the paper's fminunc) |
    /// riccati (the Riccati coordinates of Q, R, S, in which the quadratic part of J is
    /// |w|^2: same optimum, fewer iterations, each dearer).
    #[arg(long, default_value = "inputs")]
    pub coordinates: String,
    /// Shooting's stopping rule: stationary (|g| <= tol max(|g_0| min(J/J_0, 1), |J|/max(1,
    /// |u|)), or no progress over 50 iterations) | rel (|dJ|/|J| < tol, which one small step meets far from a
    /// minimum) | abs [default: stationary].
    #[arg(long)]
    pub rule: Option<String>,
    /// DDP's stage Hessians: gauss-newton (each term's 2 r_z' r_z) | exact.
    #[arg(long, default_value = "gauss-newton")]
    pub hessian: String,
    /// Output folder for inputs.csv, trajectory.csv and summary.json; default runs/PROBLEM-openloop-METHOD.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "table")]
    pub format: Format,
}

/// The command line's open-loop options; option errors name the flag.
pub fn solve(s: &Problem, method: OpenLoopMethod, a: &OpenLoopArgs) -> Result<OpenLoopResult> {
    let o = OpenLoopOptions {
        start: a.start,
        init: a.init.clone(),
        tol: a.tol,
        max_iter: a.max_iter,
        memory: a.memory,
        solver: a.solver.clone(),
        coordinates: a.coordinates.clone(),
        rule: a.rule.clone(),
        hessian: a.hessian.clone(),
        stop: crate::solvers::StopToken::process(),
    };
    if matches!(method, OpenLoopMethod::Shooting | OpenLoopMethod::Ddp) {
        super::install_interrupt_handler();
    }
    solve_open_loop(s, method, &o).map_err(|e| super::as_flag(e, OPTIONS))
}

pub fn run(a: &OpenLoopArgs) -> Result<()> {
    if a.format == Format::Csv {
        return Err(Error::invalid(
            "command line",
            "--format",
            "openloop prints a table or json, not csv (its rows are in DIR/inputs.csv and DIR/trajectory.csv)",
        ));
    }
    let s = Problem::load(&a.problem)?;
    let method: OpenLoopMethod = a.method.parse().map_err(|m| Error::invalid("command line", "--method", m))?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-openloop-{}", s.name, method.name())));
    // Checked before the run, written whole after it.
    let run = super::run_folder::RunFolder::create(&out, &["inputs.csv", "trajectory.csv", "gains.csv", "log.csv", "summary.json"])?;
    let r = solve(&s, method, a)?;
    write_outputs(&s, &r, run.path())?;
    let mut summary = crate::report::open_loop_json(&s, &r);
    if let serde_json::Value::Object(m) = &mut summary {
        m.insert("run_id".into(), run.id.clone().into());
    }
    gain_file::write_atomic(&run.path().join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    run.commit()?;
    match a.format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&summary)?),
        _ => {
            println!("problem      {} ({}), start {}", s.name, s.source, a.start);
            println!("method       {} from {}", method.name(), a.init);
            println!("J            {}", num(r.cost));
            for (n, v) in s.costs().names().iter().zip(&r.parts) {
                println!("  {n:<10} {}", num(*v));
            }
            println!(
                "iterations   {} ({} evaluations) in {:.3} s",
                r.iterations, r.evaluations, r.seconds
            );
            println!("termination  {}", r.termination);
            println!("dynamics     max violation {:.3e}", r.max_dynamics_violation);
            println!(
                "rounding     J moves by {:.1e} relative when the inputs and the start move by one rounding unit",
                r.rounding
            );
            if let Some(w) = crate::report::rounding_warning(r.rounding) {
                eprintln!("warning: {w}");
            }
            if r.policy.is_some() {
                println!(
                    "policy       J = {} on DDP's own last trajectory, which its gains (gains.csv) reproduce closed loop",
                    num(r.log.last().map_or(f64::NAN, |l| l.1))
                );
            }
            let gains = if r.policy.is_some() { ", gains.csv" } else { "" };
            println!("wrote        {}/{{inputs.csv, trajectory.csv{gains}, summary.json}}", out.display());
        }
    }
    if r.termination.starts_with("interrupted") {
        // The same non-zero status as an interrupted synthesize or sweep; all is written.
        return Err(Error::Solver(format!(
            "interrupted after iteration {}: the inputs so far are in {}/inputs.csv; run the command again to finish",
            r.iterations,
            out.display()
        )));
    }
    Ok(())
}

/// `inputs.csv` (t, u_0..) and `trajectory.csv` (t, x_0..), one row per grid point.
pub(crate) fn write_outputs(s: &Problem, r: &OpenLoopResult, out: &Path) -> Result<()> {
    let table = |m: &crate::linalg::ColMat, prefix: &str| -> String {
        let mut text = String::from("t");
        for i in 0..m.rows {
            text.push_str(&format!(",{prefix}{i}"));
        }
        text.push('\n');
        for k in 0..m.cols {
            text.push_str(&format!("{:?}", k as f64 * s.step));
            for i in 0..m.rows {
                text.push_str(&format!(",{:?}", m.get(i, k)));
            }
            text.push('\n');
        }
        text
    };
    gain_file::write_atomic(&out.join("inputs.csv"), table(&r.inputs, "u").as_bytes())?;
    gain_file::write_atomic(&out.join("trajectory.csv"), table(&r.states, "x").as_bytes())?;
    if let Some(p) = &r.policy {
        gain_file::write_atomic(&out.join("gains.csv"), gains_csv(p, s.step).as_bytes())?;
    }
    let mut log = String::from("iteration,cost,seconds\n");
    for (i, c, t) in &r.log {
        log.push_str(&format!("{i},{c:?},{t:?}\n"));
    }
    gain_file::write_atomic(&out.join("log.csv"), log.as_bytes())
}

/// `gains.csv` of a time-varying feedback: one row per grid point, `t` and then `K_k`
/// row by row (`k_{i,j}` is input i's gain on state j), for `u_k = ubar_k - K_k (x_k - xbar_k)`
/// around `inputs.csv` and `trajectory.csv`.
pub fn gains_csv(p: &crate::rollout::TimeVaryingFeedback, step: f64) -> String {
    let (nu, nx) = (p.inputs.rows, p.states.rows);
    let mut text = String::from("t");
    for i in 0..nu {
        for j in 0..nx {
            text.push_str(&format!(",k_{i}_{j}"));
        }
    }
    text.push('\n');
    for k in 0..p.points() {
        text.push_str(&format!("{:?}", k as f64 * step));
        let g = p.gain(k);
        for i in 0..nu {
            for j in 0..nx {
                text.push_str(&format!(",{:?}", g[i + j * nu]));
            }
        }
        text.push('\n');
    }
    text
}
