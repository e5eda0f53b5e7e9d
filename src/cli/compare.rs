//! `trajbench compare`: feedback against open loop against time-varying feedback on one
//! start (paper IV-C, or any problem file).

use crate::baseline::{OpenLoopMethod, ShootingCoordinates};
use crate::error::{Error, Result};
use crate::problem::gain_file;
use crate::report::{compare_csv, compare_markdown, compare_robustness_csv, Baselines};
use crate::studies::comparison::{compare, CompareSettings, COMPARE, MAX_TRIALS};
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Problem file (TOML).
    pub problem: PathBuf,
    /// Design start (0-based).
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    #[command(flatten)]
    pub structure: super::Structure,
    /// Iteration limit of the feedback designs.
    #[arg(long, default_value_t = 5000)]
    pub max_iter: u64,
    /// Comma-separated static-feedback methods, each from zero, LQR and the relaxation:
    /// bb, sd, lbfgs, bfgs, lbfgs-inplace, newton-tr, gauss-newton.
    #[arg(long, default_value = "bfgs,lbfgs")]
    pub methods: String,
    /// Comma-separated open-loop methods, each from zero and the relaxation:
    /// transcription, shooting, ddp (ddp also gives the time-varying feedback). Single
    /// shooting is slow on unstable plants; leave it out for a quick comparison there.
    #[arg(long, default_value = "transcription,shooting,ddp")]
    pub open_loop: String,
    /// The single-shooting runs' parameters: inputs | riccati (the Riccati coordinates of
    /// the LQ part, on a nonlinear plant its linearisation's closed around the plant: the
    /// same optimum, and convergence where the open-loop plant is unstable).
    #[arg(long, default_value = "inputs")]
    pub shooting_coordinates: String,
    /// DDP's stage Hessians: gauss-newton (iLQR) | exact (DDP proper, the plant's and the
    /// terms' second derivatives; as openloop --hessian).
    #[arg(long, default_value = "gauss-newton")]
    pub ddp_hessian: String,
    /// Seeded perturbed runs per perturbation for the robustness lines (0: none).
    #[arg(long, default_value_t = 100)]
    pub trials: usize,
    /// Output folder for compare.csv, robustness.csv and compare.md; default
    /// runs/PROBLEM-compare.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The paper's figures to set beside ours.
    #[arg(long, default_value = "baselines/paper.csv")]
    pub baselines: PathBuf,
}

pub fn run(a: &CompareArgs) -> Result<()> {
    let s = a.structure.load(&a.problem)?;
    if a.max_iter == 0 {
        return Err(Error::invalid("command line", "--max-iter", "expected at least 1"));
    }
    if a.trials > MAX_TRIALS {
        return Err(Error::invalid(
            "command line",
            "--trials",
            format!("expected at most {MAX_TRIALS}, found {}", a.trials),
        ));
    }
    let open_loop = a
        .open_loop
        .split(',')
        .map(|m| {
            m.trim()
                .parse::<OpenLoopMethod>()
                .map_err(|e| Error::invalid("command line", "--open-loop", e))
        })
        .collect::<Result<Vec<_>>>()?;
    let methods = super::sweep::parse_methods(&a.methods)?;
    let coordinates: ShootingCoordinates = a
        .shooting_coordinates
        .parse()
        .map_err(|e| Error::invalid("command line", "--shooting-coordinates", e))?;
    let ddp_hessian: crate::cost::Curvature = a
        .ddp_hessian
        .parse()
        .map_err(|e| Error::invalid("command line", "--ddp-hessian", e))?;
    let settings = CompareSettings::new(a.max_iter, a.trials)
        .and_then(|st| st.with_methods(&methods))
        .and_then(|st| st.with_open_loop(&open_loop))
        .map_err(|e| super::as_flag(e, COMPARE))?
        .with_shooting_coordinates(coordinates)
        .with_ddp_hessian(ddp_hessian);
    s.start_at(a.start)?;
    let baselines = Baselines::load_or_paper(&a.baselines).unwrap_or_else(|e| {
        eprintln!("warning: {e} (the summary will not show the paper's figures)");
        Baselines::default()
    });
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-compare", s.name)));
    let run = super::run_folder::RunFolder::create(&out, &["compare.csv", "robustness.csv", "compare.md"])?;
    super::install_interrupt_handler();
    let c = compare(&s, a.start, &settings)?;
    let dir = run.path();
    gain_file::write_atomic(&dir.join("compare.csv"), &compare_csv(&c)?)?;
    if !c.robustness.is_empty() {
        gain_file::write_atomic(&dir.join("robustness.csv"), &compare_robustness_csv(&c)?)?;
    }
    let command = format!("trajbench {}", std::env::args().skip(1).collect::<Vec<_>>().join(" "));
    let md = format!("{}\nRun id {}.\n", compare_markdown(&s, &c, &baselines, &command), run.id);
    gain_file::write_atomic(&dir.join("compare.md"), md.as_bytes())?;
    run.commit()?;
    print!("{md}");
    let interrupted = c.rows.iter().filter(|r| r.termination.starts_with("interrupted")).count();
    if interrupted > 0 {
        return Err(Error::Solver(format!(
            "interrupted: {interrupted} of {} runs stopped early; the comparison so far is in {}; run the command again to finish",
            c.rows.len(),
            out.display()
        )));
    }
    println!(
        "\nwrote {}/{{compare.csv, {}compare.md}}",
        out.display(),
        if c.robustness.is_empty() { "" } else { "robustness.csv, " }
    );
    Ok(())
}
