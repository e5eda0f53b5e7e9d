//! `trajbench openloop`: the optimised open-loop input of one start (paper IV-C).

use super::{json_num, num, Format};
use crate::baseline::{shooting, shooting_settings, transcription, OpenLoopMethod, OpenLoopResult, Transcription, TranscriptionSettings};
use crate::error::{Error, Result};
use crate::problem::{gain_file, Problem};
use crate::solvers::StopRule;
use crate::solvers::{Method, Settings};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct OpenLoopArgs {
    /// Problem file (TOML).
    pub problem: PathBuf,
    /// transcription | shooting.
    #[arg(long, default_value = "transcription")]
    pub method: String,
    /// Design start (0-based).
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// zero | relaxation (the Gauss-Newton QP at the start formation, solved by Clarabel).
    #[arg(long, default_value = "zero")]
    pub init: String,
    /// Relative cost-change tolerance [default: 1e-12 for transcription, 1e-10 for shooting].
    #[arg(long)]
    pub tol: Option<f64>,
    /// Iteration limit.
    #[arg(long, default_value_t = 20_000)]
    pub max_iter: u64,
    /// L-BFGS memory (shooting).
    #[arg(long, default_value_t = 5)]
    pub memory: usize,
    /// Shooting solver: lbfgs-inplace (ours) | lbfgs (argmin's) | sd | bb.
    #[arg(long, default_value = "lbfgs-inplace")]
    pub solver: String,
    /// Shooting parameters: inputs (the input sequence itself, like the paper's fminunc) |
    /// riccati (the Riccati coordinates of Q, R, S, in which the quadratic part of J is
    /// |w|^2: same optimum, fewer iterations, each dearer).
    #[arg(long, default_value = "inputs")]
    pub coordinates: String,
    /// Output folder for inputs.csv, trajectory.csv and summary.json; default runs/PROBLEM-openloop-METHOD.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "table")]
    pub format: Format,
}

/// Runs one open-loop method from zero or the relaxation.
pub fn solve(s: &Problem, method: OpenLoopMethod, a: &OpenLoopArgs) -> Result<OpenLoopResult> {
    let default_tol = match method {
        OpenLoopMethod::Transcription => 1e-12,
        OpenLoopMethod::Shooting => shooting_settings()?.tolerance,
    };
    let (start, init, tol, max_iter) = (a.start, a.init.as_str(), a.tol.unwrap_or(default_tol), a.max_iter);
    if !(tol.is_finite() && tol > 0.0) {
        return Err(Error::invalid(
            "command line",
            "--tol",
            format!("expected a finite number > 0, found {tol}"),
        ));
    }
    if max_iter == 0 {
        return Err(Error::invalid("command line", "--max-iter", "expected at least 1"));
    }
    // Every option is checked before anything is computed.
    let solver = match a.solver.parse::<Method>() {
        Ok(m @ (Method::LbfgsInPlace | Method::Lbfgs | Method::Sd | Method::Bb)) => m,
        // Dense BFGS would store a 36 018 x 36 018 matrix.
        _ => {
            return Err(Error::invalid(
                "command line",
                "--solver",
                format!("expected `lbfgs-inplace`, `lbfgs`, `sd` or `bb`, found `{}`", a.solver),
            ))
        }
    };
    let riccati = match a.coordinates.as_str() {
        "riccati" => true,
        "inputs" => false,
        other => {
            return Err(Error::invalid(
                "command line",
                "--coordinates",
                format!("expected `riccati` or `inputs`, found `{other}`"),
            ))
        }
    };
    let shooting_st = Settings::new(StopRule::Rel, tol)?
        .with_max_iter(max_iter)?
        .with_memory(a.memory)
        .map_err(|_| Error::invalid("command line", "--memory", "expected at least 1"))?;
    let objective = s.open_loop(start)?;
    let points = s.steps() + 1;
    let t = match (method, init) {
        (OpenLoopMethod::Transcription, _) | (_, "relaxation") => Some(Transcription::new(s, start)?),
        _ => None,
    };
    let initial = match init {
        "zero" => vec![0.0; s.nu() * points],
        "relaxation" => t
            .as_ref()
            .map(|t| t.gauss_newton_relaxation(&objective))
            .transpose()?
            .unwrap_or_default(),
        other => {
            return Err(Error::invalid(
                "command line",
                "--init",
                format!("expected `zero` or `relaxation`, found `{other}`"),
            ))
        }
    };
    match method {
        OpenLoopMethod::Shooting => {
            let objective = if riccati {
                objective.with_riccati_coordinates(s.riccati_coordinates()?)
            } else {
                objective
            };
            super::install_interrupt_handler();
            shooting(&objective, initial, solver, &shooting_st)
        }
        OpenLoopMethod::Transcription => {
            let st = TranscriptionSettings {
                tolerance: tol,
                max_iter: max_iter.min(1000),
                rigidity: true,
            };
            transcription(t.as_ref().expect("built above"), &objective, initial, &st)
        }
    }
}

pub fn run(a: &OpenLoopArgs) -> Result<()> {
    let s = Problem::load(&a.problem)?;
    let method: OpenLoopMethod = a.method.parse().map_err(|m| Error::invalid("command line", "--method", m))?;
    let r = solve(&s, method, a)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-openloop-{}", s.name, method.name())));
    std::fs::create_dir_all(&out).map_err(|source| Error::Write { path: out.clone(), source })?;
    write_outputs(&s, &r, &out)?;
    let summary = summary_json(&s, &r);
    gain_file::write_atomic(&out.join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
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
            println!("wrote        {}/{{inputs.csv, trajectory.csv, summary.json}}", out.display());
        }
    }
    Ok(())
}

pub(crate) fn summary_json(s: &Problem, r: &OpenLoopResult) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    m.insert("problem".into(), s.name.clone().into());
    m.insert("method".into(), r.method.name().into());
    m.insert("J".into(), json_num(r.cost));
    for (n, v) in s.costs().names().iter().zip(&r.parts) {
        m.insert(n.clone(), json_num(*v));
    }
    m.insert("iterations".into(), r.iterations.into());
    m.insert("evaluations".into(), r.evaluations.into());
    m.insert("seconds".into(), json_num(r.seconds));
    m.insert("termination".into(), r.termination.clone().into());
    m.insert("max_dynamics_violation".into(), json_num(r.max_dynamics_violation));
    serde_json::Value::Object(m)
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
    let mut log = String::from("iteration,cost,seconds\n");
    for (i, c, t) in &r.log {
        log.push_str(&format!("{i},{c:?},{t:?}\n"));
    }
    gain_file::write_atomic(&out.join("log.csv"), log.as_bytes())
}
