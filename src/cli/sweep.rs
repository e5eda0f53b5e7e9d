//! `trajbench sweep`: one design per start and method, in parallel (Table I).

use super::synthesize::{parse_method, settings, Overrides};
use crate::error::{Error, Result};
use crate::report::{runs_csv, summary_markdown, Baselines};
use crate::scenario::{gain_file, Scenario};
use crate::solvers::Method;
use crate::synthesis::sweep;
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Problem file (TOML); one design per design start.
    pub problem: PathBuf,
    /// Comma-separated methods (bb, sd, lbfgs, bfgs).
    #[arg(long, default_value = "bb,bfgs")]
    pub methods: String,
    /// Worker threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// Output folder for runs.csv, summary.md and gains/; default runs/PROBLEM-sweep.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Tolerance of the cost-change rule (> 0); default: the problem's.
    #[arg(long)]
    pub tol: Option<f64>,
    /// abs | rel; default: the problem's.
    #[arg(long)]
    pub rule: Option<String>,
    /// Also stop when the gradient norm is at or below this.
    #[arg(long)]
    pub gradient_tol: Option<f64>,
    /// Iteration limit; default: the problem's.
    #[arg(long)]
    pub max_iter: Option<u64>,
    /// The paper's figures to set beside ours.
    #[arg(long, default_value = "baselines/paper.csv")]
    pub baselines: PathBuf,
}

pub fn run(a: &SweepArgs) -> Result<()> {
    let s = Scenario::load(&a.problem)?;
    let mut methods: Vec<Method> = Vec::new();
    for m in a.methods.split(',').map(str::trim) {
        let m = parse_method(m, "--methods")?;
        if methods.contains(&m) {
            return Err(Error::invalid("command line", "--methods", format!("`{m}` is listed twice")));
        }
        methods.push(m);
    }
    let st = settings(
        &s,
        &Overrides {
            tol: a.tol,
            rule: a.rule.as_deref(),
            gradient_tol: a.gradient_tol,
            max_iter: a.max_iter,
            memory: None,
            line_search: None,
        },
    )?;
    let baselines = match Baselines::load(&a.baselines) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("warning: {e} (the summary will not show the paper's figures)");
            Baselines::default()
        }
    };
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-sweep", s.name)));
    let gains = out.join("gains");
    std::fs::create_dir_all(&gains).map_err(|source| Error::Write {
        path: gains.clone(),
        source,
    })?;
    let total = (s.starts.len() * methods.len()) as u64;
    let bar = ProgressBar::with_draw_target(
        Some(total),
        if std::io::stderr().is_terminal() {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        },
    );
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} designs, {elapsed} elapsed, ~{eta} left")
            .unwrap_or(ProgressStyle::default_bar()),
    );
    super::install_interrupt_handler();
    let jobs = if a.jobs == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        a.jobs
    };
    let started = Instant::now();
    let rows = sweep(&s, &methods, &st, jobs, &|| bar.inc(1))?;
    let wall = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    for r in &rows {
        if let Ok(d) = &r.design {
            gain_file::write_matrix(&gains.join(format!("start{:02}-{}.csv", r.start, r.method)), &d.gain)?;
        }
    }
    gain_file::write_atomic(&out.join("runs.csv"), &runs_csv(&s, &rows)?)?;
    let command = format!("trajbench {}", std::env::args().skip(1).collect::<Vec<_>>().join(" "));
    let md = summary_markdown(&s, &rows, &methods, &st, wall, jobs, &baselines, &command);
    gain_file::write_atomic(&out.join("summary.md"), md.as_bytes())?;
    print!("{md}");
    println!("\nwrote {}/{{runs.csv, summary.md, gains/}}", out.display());
    let failed = rows.iter().filter(|r| r.design.is_err()).count();
    if failed > 0 {
        return Err(Error::Solver(format!(
            "{failed} of {} designs failed (rows kept in runs.csv)",
            rows.len()
        )));
    }
    Ok(())
}
