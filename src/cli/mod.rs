//! The command line: parses arguments, calls the library, prints. No numerics here.

mod benchmark;
mod certify;
mod compare;
mod eval;
mod import;
mod openloop;
mod reproduce;
mod run_folder;
mod sweep;
mod synthesize;

use clap::{Parser, Subcommand, ValueEnum};
use std::process::ExitCode;

/// trajbench: optimal static feedback and open-loop trajectories under nonquadratic costs.
#[derive(Debug, Parser)]
#[command(name = "trajbench", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Output formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Table,
    Json,
    Csv,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Cost of a gain on a problem: J and its parts, per start and mean.
    Eval(eval::EvalArgs),
    /// What a gain is: gradient, Hessian eigenvalues on the non-flat entries, and a verdict
    /// (local minimum, saddle, scaling descent, not stationary).
    Certify(certify::CertifyArgs),
    /// Design a static gain by iterative optimisation; writes gain.csv, log.csv, summary.json.
    Synthesize(synthesize::SynthesizeArgs),
    /// One design per start and method, in parallel; writes runs.csv and summary.md (Table I).
    Sweep(sweep::SweepArgs),
    /// Combine sweep shards (folders written by `sweep --shard`) into one runs.csv and summary.md.
    Merge(sweep::MergeArgs),
    /// Optimise the open-loop input of one start (transcription with Clarabel, or shooting).
    Openloop(openloop::OpenLoopArgs),
    /// Static feedback (--methods, default bfgs and lbfgs) against open loop (transcription, shooting, DDP) and time-varying feedback, each from zero and warm starts.
    Compare(compare::CompareArgs),
    /// Rerun the paper's numerical section and more; writes reports/README.md with figures.
    Reproduce(reproduce::ReproduceArgs),
    /// Write problem files from a benchmark library's examples (COMPleib JSON exports).
    Import(import::ImportArgs),
    /// Static output feedback over a folder of LTI problems (COMPleib): J_h and J_inf designs
    /// against the full-state LQR bound; writes benchmark.csv, README.md, ratios.svg and gains/.
    Benchmark(benchmark::BenchmarkArgs),
}

/// `--mask STRUCTURE`, shared by the commands that design or judge a gain.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct Structure {
    /// Gain structure, replacing the problem file's synthesis.mask: `full`, `graph` (a
    /// team's decentralised mask) or `symmetric` (a team's tied blocks: every robot's own
    /// block one matrix, every block on another robot's states another).
    #[arg(long, value_name = "STRUCTURE")]
    pub mask: Option<String>,
}

/// `--all-state-products`, for the commands whose Hessian-vector products a user may
/// want as they were before they ran on the states a product reaches.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct Products {
    /// Run every Hessian-vector product on all states, not only on those its base pass
    /// reaches (a planar formation leaves a third out): the products up to the order of
    /// summation, slower, and on a stiff problem another path (to rerun a figure
    /// measured before the reduction)
    #[arg(long)]
    pub all_state_products: bool,
}

impl Products {
    /// `s` with the choice applied.
    fn apply(&self, mut s: crate::problem::Problem) -> crate::problem::Problem {
        s.synthesis.all_state_products |= self.all_state_products;
        s
    }
}

impl Structure {
    /// Loads a problem file, with the gain structure when given.
    fn load(&self, path: &std::path::Path) -> crate::error::Result<crate::problem::Problem> {
        load_problem(path, self.mask.as_deref())
    }
}

/// Loads a problem file, with `--mask`'s gain structure when given.
fn load_problem(path: &std::path::Path, mask: Option<&str>) -> crate::error::Result<crate::problem::Problem> {
    let s = crate::problem::Problem::load(path)?;
    match mask {
        Some(m) => s.with_structure(m),
        None => Ok(s),
    }
}

/// Runs the program; errors are printed as one line on stderr with exit code 2.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    // The command runs on a thread of rayon's pool (this thread waits): a Hessian-vector
    // product splits its horizon in two halves joined by `rayon::join`, which is cheap
    // between the pool's threads and costs a hand-over to the pool and back from outside
    // it. Measured on IV-C (`trajbench synthesize problems/paper-openloop.toml --method
    // newton-tr --rule stationary --tol 1e-9 --gradient-tol 0.0275`, 42 835 products before the
    // planar products of `Rollout::reduction`, 2 cores): 42.7 s on one thread; 40.9 s with a hand-over per join, 34.4 s with one per
    // product (what a library caller outside the pool gets), 30.4 s inside the pool. The
    // path is the same bits in every case.
    let result = rayon::scope(|_| match cli.command {
        Command::Eval(a) => eval::run(&a),
        Command::Certify(a) => certify::run(&a),
        Command::Synthesize(a) => synthesize::run(&a),
        Command::Sweep(a) => sweep::run(&a),
        Command::Merge(a) => sweep::merge(&a),
        Command::Openloop(a) => openloop::run(&a),
        Command::Compare(a) => compare::run(&a),
        Command::Reproduce(a) => reproduce::run(&a),
        Command::Import(a) => import::run(&a),
        Command::Benchmark(a) => benchmark::run(&a),
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// An error of the library's named options (`source`: settings, open-loop options) as
/// the command line's: the option's name becomes its flag (`max_iter` -> `--max-iter`).
pub(crate) fn as_flag(e: crate::error::Error, source: &str) -> crate::error::Error {
    match e {
        crate::error::Error::Invalid {
            source_name,
            field,
            message,
        } if source_name == source => crate::error::Error::invalid("command line", format!("--{}", field.replace('_', "-")), message),
        other => other,
    }
}

/// `--shard I/N` (0-based I), when given.
pub(crate) fn parse_shard(arg: Option<&str>) -> crate::error::Result<Option<(usize, usize)>> {
    arg.map(crate::synthesis::SweepPlan::parse_shard)
        .transpose()
        .map_err(|m| crate::error::Error::invalid("command line", "--shard", m))
}

/// A number for humans: shortest round-trip form, exponent for extremes.
pub(crate) fn num(x: f64) -> String {
    if x.is_infinite() {
        return if x > 0.0 { "inf".into() } else { "-inf".into() };
    }
    format!("{x:?}")
}

pub(crate) use crate::report::json_num;

/// First Ctrl-C: ask the running solvers to stop after their iteration (results and
/// logs are written as usual). Second Ctrl-C: exit at once.
pub(crate) fn install_interrupt_handler() {
    let _ = ctrlc::set_handler(|| {
        if crate::solvers::stop_requested() {
            std::process::exit(130);
        }
        eprintln!("interrupted: stopping after the current iteration (Ctrl-C again to quit now)");
        crate::solvers::request_stop();
    });
}
