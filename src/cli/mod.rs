//! The command line: parses arguments, calls the library, prints. No numerics here.

mod eval;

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
}

/// Runs the program; errors are printed as one line on stderr with exit code 2.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => eval::run(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// A number for humans: shortest round-trip form, exponent for extremes.
pub(crate) fn num(x: f64) -> String {
    if x.is_infinite() {
        return if x > 0.0 { "inf".into() } else { "-inf".into() };
    }
    format!("{x:?}")
}
