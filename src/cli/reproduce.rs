//! `trajbench reproduce`: the whole reproduction report.

use crate::error::Result;
use crate::report::{reproduce, ReproduceOptions};
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Output folder for README.md and the figures.
    #[arg(long, default_value = "reports")]
    pub out: PathBuf,
    /// The reduced run (8 Table I starts, shorter iteration caps, 40 robustness trials).
    #[arg(long)]
    pub quick: bool,
    /// Folder with the bundled problem files.
    #[arg(long, default_value = "problems")]
    pub problems: PathBuf,
    /// The paper's figures.
    #[arg(long, default_value = "baselines/paper.csv")]
    pub baselines: PathBuf,
    /// README whose headline block (between `<!-- headline:start -->` and
    /// `<!-- headline:end -->`) is replaced; default: ./README.md when --out is `reports`.
    #[arg(long)]
    pub readme: Option<PathBuf>,
}

pub fn run(a: &ReproduceArgs) -> Result<()> {
    let command = format!("trajbench reproduce{}", if a.quick { " --quick" } else { "" });
    let o = ReproduceOptions {
        problems: a.problems.clone(),
        baselines: a.baselines.clone(),
        out: a.out.clone(),
        quick: a.quick,
        command,
        readme: a.readme.clone().or_else(|| {
            (a.out == std::path::Path::new("reports"))
                .then(|| PathBuf::from("README.md"))
                .filter(|p| p.exists())
        }),
    };
    let t0 = std::time::Instant::now();
    reproduce(&o, &|what| eprintln!("[{:6.1} s] {what}", t0.elapsed().as_secs_f64()))?;
    println!("wrote {}/README.md in {:.1} s", a.out.display(), t0.elapsed().as_secs_f64());
    Ok(())
}
