//! `trajbench compare`: feedback against open loop on one start (paper IV-C).

use crate::error::{Error, Result};
use crate::problem::{gain_file, Problem};
use crate::report::{compare, compare_csv, compare_markdown, Baselines};
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Problem file (TOML); start 0 is used.
    pub problem: PathBuf,
    /// Iteration limit of the feedback designs.
    #[arg(long, default_value_t = 5000)]
    pub max_iter: u64,
    /// Output folder for compare.csv and compare.md; default runs/PROBLEM-compare.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The paper's figures to set beside ours.
    #[arg(long, default_value = "baselines/paper.csv")]
    pub baselines: PathBuf,
}

pub fn run(a: &CompareArgs) -> Result<()> {
    let s = Problem::load(&a.problem)?;
    if a.max_iter == 0 {
        return Err(Error::invalid("command line", "--max-iter", "expected at least 1"));
    }
    let baselines = Baselines::load_or_paper(&a.baselines).unwrap_or_else(|e| {
        eprintln!("warning: {e} (the summary will not show the paper's figures)");
        Baselines::default()
    });
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-compare", s.name)));
    std::fs::create_dir_all(&out).map_err(|source| Error::Write { path: out.clone(), source })?;
    super::install_interrupt_handler();
    let rows = compare(&s, 0, a.max_iter)?;
    gain_file::write_atomic(&out.join("compare.csv"), &compare_csv(&rows)?)?;
    let command = format!("trajbench {}", std::env::args().skip(1).collect::<Vec<_>>().join(" "));
    let md = compare_markdown(&s, &rows, &baselines, &command, a.max_iter);
    gain_file::write_atomic(&out.join("compare.md"), md.as_bytes())?;
    print!("{md}");
    println!("\nwrote {}/{{compare.csv, compare.md}}", out.display());
    Ok(())
}
