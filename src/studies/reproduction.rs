//! `trajbench reproduce` as a list of studies: each computes a typed result, in order,
//! timed; [`crate::report`] renders the whole into Markdown, CSV and SVG.

use super::benchmark::{benchmark_all, BenchmarkRow, BenchmarkSettings};
use super::beyond::{decentralised, robustness, scaling, Decentralised, Robustness, Scaling};
use super::comparison::{compare, CompareSettings, Comparison};
use super::paper::{convergence, discretisation, figure1, table1, Convergence, Discretisation, Figure1, SweepStudy, TABLE1_METHODS};
use super::variants::{self, Variants};
use crate::error::Result;
use crate::model::Variant;
use crate::problem::baselines::Baselines;
use crate::problem::Problem;
use crate::solvers::{Settings, StopRule};
use crate::synthesis::{settings_of, Starts};
use std::time::Instant;

/// The sizes of a run: the full report's, or the quick one's (tests, a first look).
#[derive(Clone, Debug)]
pub struct Sizes {
    pub quick: bool,
    pub table1_starts: usize,
    pub tight_max_iter: u64,
    pub compare_max_iter: u64,
    pub convergence_max_iter: u64,
    /// The convergence runs' time limits (s) on Table I start 0, Figure 1 and IV-C,
    /// then Table I start 0 and Figure 1 over the symmetric gains.
    pub convergence_seconds: [f64; 5],
    pub trials: usize,
    pub scaling_sizes: Vec<usize>,
    pub scaling_repetitions: usize,
    pub scaling_design_iter: u64,
    pub decentralised_sizes: Vec<usize>,
    pub decentralised_max_iter: u64,
}

impl Sizes {
    pub fn new(quick: bool) -> Self {
        if quick {
            Sizes {
                quick,
                table1_starts: 8,
                tight_max_iter: 300,
                compare_max_iter: 300,
                convergence_max_iter: 150,
                convergence_seconds: [1.0; 5],
                trials: 40,
                scaling_sizes: vec![3, 6, 12],
                scaling_repetitions: 3,
                scaling_design_iter: 30,
                decentralised_sizes: vec![4, 6],
                decentralised_max_iter: 300,
            }
        } else {
            Sizes {
                quick,
                table1_starts: 40,
                tight_max_iter: 1000,
                compare_max_iter: 5000,
                convergence_max_iter: 1_000_000,
                // IV-C to the last checkpoint; Figure 1 so that newton-tr gets to its
                // saddle (64 s alone at 44.020964), Table I start 0 well past every method's end
                // (newton-tr: 2.8 s). Over the symmetric gains: Table I start 0 so that
                // newton-tr gets to its end (578 iterations, 37 s alone), Figure 1 past
                // bfgs's (9.7 s).
                convergence_seconds: [30.0, 90.0, 120.0, 90.0, 30.0],
                trials: 200,
                scaling_sizes: vec![3, 6, 12, 24],
                scaling_repetitions: 7,
                scaling_design_iter: 300,
                decentralised_sizes: vec![4, 6, 8, 12],
                decentralised_max_iter: 2000,
            }
        }
    }
}

/// The problems the reproduction runs on (loaded by the caller).
#[derive(Clone, Debug)]
pub struct Inputs {
    /// Table I (IV-A), Figure 1 (IV-B) and IV-C, as bundled.
    pub table1: Problem,
    pub figure1: Problem,
    pub ivc: Problem,
    /// The COMPleib systems of the benchmark section.
    pub compleib: Vec<Problem>,
    pub baselines: Baselines,
}

/// One timed study.
#[derive(Clone, Debug)]
pub struct Timing {
    pub what: String,
    pub seconds: f64,
}

/// Every study's typed result.
#[derive(Clone, Debug)]
pub struct Reproduction {
    pub sizes: Sizes,
    pub jobs: usize,
    /// The Table I problem as run (its starts cut to `sizes.table1_starts`) and how many
    /// starts it has in all.
    pub table1_problem: Problem,
    pub table1_all_starts: usize,
    /// Table I at the paper's rule, and at the stationary rule (tolerance 1e-7) with
    /// every design's verdict.
    pub table1: SweepStudy,
    pub table1_tight: SweepStudy,
    pub figure1: Figure1,
    /// The IV-C problem and its comparison.
    pub ivc_problem: Problem,
    pub ivc: Comparison,
    pub convergence: Vec<Convergence>,
    pub discretisation: Discretisation,
    pub scaling: Scaling,
    pub decentralised: Decentralised,
    pub robustness: Robustness,
    pub variants: Variants,
    pub compleib_settings: BenchmarkSettings,
    pub compleib: Vec<BenchmarkRow>,
    pub timings: Vec<Timing>,
    pub seconds: f64,
}

/// Runs every study in order, `log` naming each as it starts.
pub fn run(inputs: &Inputs, sizes: Sizes, log: &dyn Fn(&str)) -> Result<Reproduction> {
    let started = Instant::now();
    let mut timings = Vec::new();
    let mut add = |what: String, seconds: f64| timings.push(Timing { what, seconds });
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut t1 = inputs.table1.clone();
    let all = t1.starts.len();
    t1.starts.truncate(sizes.table1_starts);
    let (fig1, ivc) = (&inputs.figure1, &inputs.ivc);

    log("Table I sweeps");
    let paper_rule = table1(&t1, &TABLE1_METHODS, &settings_of(&t1)?, jobs)?;
    add(
        format!(
            "Table I sweep, paper stopping rule {} ({} designs)",
            paper_rule.settings.rule_text(),
            paper_rule.rows.len()
        ),
        paper_rule.seconds,
    );
    // At stationary points (the stationary rule at 1e-7; start 0: |g| <= 2.8e-9 |g_0|), so
    // that the verdicts say what the designs are; bb rarely gets there within the
    // iteration limit (start 0: |g| 1.0 after 1000 iterations), bfgs in about 160
    // iterations (start 0: 161). At 1e-8 bfgs runs into round-off on start 0 (279
    // iterations, 11 evaluations each, then no progress: 5 s).
    let tight_settings = Settings::new(StopRule::Stationary, 1e-7)?.with_max_iter(sizes.tight_max_iter)?;
    let tight = table1(&t1, &TABLE1_METHODS, &tight_settings, jobs)?;
    add(
        format!(
            "Table I sweep, tight tolerance {} ({} designs)",
            tight.settings.rule_text(),
            tight.rows.len()
        ),
        tight.seconds,
    );

    log("Figure 1");
    let fig = figure1(fig1)?;
    add(
        format!(
            "Figure 1 design ({} starts, bfgs) and {} simulations",
            fig.design_starts,
            fig.runs.len()
        ),
        fig.seconds,
    );

    log("IV-C comparison");
    let t0 = Instant::now();
    let cmp = compare(ivc, 0, &CompareSettings::new(sizes.compare_max_iter, sizes.trials)?)?;
    add(
        format!(
            "IV-C comparison ({} runs in parallel, certificates, robustness lines)",
            cmp.rows.len()
        ),
        t0.elapsed().as_secs_f64(),
    );

    log("convergence runs");
    let t0 = Instant::now();
    let conv_settings = |seconds: f64| {
        Settings::new(StopRule::Stationary, 1e-8)?
            .with_max_iter(sizes.convergence_max_iter)?
            .with_time_limit(seconds)
    };
    let [t1_seconds, fig1_seconds, ivc_seconds, t1_symmetric_seconds, fig1_symmetric_seconds] = sizes.convergence_seconds;
    let conv = vec![
        convergence(&t1, Starts::One(0), &conv_settings(t1_seconds)?, jobs)?,
        convergence(fig1, Starts::All, &conv_settings(fig1_seconds)?, jobs)?,
        convergence(ivc, Starts::One(0), &conv_settings(ivc_seconds)?, jobs)?,
        convergence(
            &t1.clone().with_structure("symmetric")?,
            Starts::One(0),
            &conv_settings(t1_symmetric_seconds)?,
            jobs,
        )?,
        convergence(
            &fig1.clone().with_structure("symmetric")?,
            Starts::All,
            &conv_settings(fig1_symmetric_seconds)?,
            jobs,
        )?,
    ];
    add(
        format!(
            "convergence runs ({} methods x {} problems, {jobs} at a time, certificates)",
            conv[0].runs.len(),
            conv.len()
        ),
        t0.elapsed().as_secs_f64(),
    );

    log("discretisation study");
    let t0 = Instant::now();
    let disc = discretisation(fig1, &fig.design.gain)?;
    add("discretisation study".into(), t0.elapsed().as_secs_f64());

    log("scaling");
    let t0 = Instant::now();
    let scal = scaling(&sizes.scaling_sizes, sizes.scaling_repetitions, sizes.scaling_design_iter)?;
    add("scaling (cost-and-gradient timings)".into(), t0.elapsed().as_secs_f64());

    log("decentralised gains");
    let t0 = Instant::now();
    let dec = decentralised(&sizes.decentralised_sizes, sizes.decentralised_max_iter)?;
    add("decentralised against full gains".into(), t0.elapsed().as_secs_f64());

    log("robustness study");
    let t0 = Instant::now();
    let rob = robustness(ivc, &cmp, fig1, &fig.design.gain, sizes.trials)?;
    add(
        format!("robustness study ({} trials per case)", sizes.trials),
        t0.elapsed().as_secs_f64(),
    );

    log("model-variant study");
    let t0 = Instant::now();
    let paper = variants::from_studies(&paper_rule, &fig, ivc, &cmp, sizes.compare_max_iter)?;
    let other = match paper.variant {
        Variant::Paper => Variant::Derived,
        Variant::Derived => Variant::Paper,
    };
    let derived = variants::figures(&t1, fig1, ivc, other, jobs, sizes.compare_max_iter)?;
    let figures = match other {
        Variant::Derived => vec![paper, derived],
        Variant::Paper => vec![derived, paper],
    };
    let var = variants::study(figures, &inputs.baselines);
    add(
        "model-variant study (Table I, Figure 1, IV-C under the other variant)".into(),
        t0.elapsed().as_secs_f64(),
    );

    log("COMPleib benchmark");
    let t0 = Instant::now();
    let b = BenchmarkSettings::standard()?;
    let refs: Vec<&Problem> = inputs.compleib.iter().collect();
    let bench = benchmark_all(&refs, &b, &|_| {});
    add("COMPleib benchmark (systems in parallel)".into(), t0.elapsed().as_secs_f64());

    Ok(Reproduction {
        sizes,
        jobs,
        table1_problem: t1,
        table1_all_starts: all,
        table1: paper_rule,
        table1_tight: tight,
        figure1: fig,
        ivc_problem: ivc.clone(),
        ivc: cmp,
        convergence: conv,
        discretisation: disc,
        scaling: scal,
        decentralised: dec,
        robustness: rob,
        variants: var,
        compleib_settings: b,
        compleib: bench,
        timings,
        seconds: started.elapsed().as_secs_f64(),
    })
}
