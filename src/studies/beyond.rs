//! Studies beyond the paper: scaling with the team size, decentralised against full
//! gains, and the robustness of the three policies on seeded perturbed plants.

use super::comparison::{Comparison, Contender};
use crate::baseline::{ddp, transcription, DdpSettings, Transcription, TranscriptionSettings};
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::model::ClosedLoop;
use crate::objective::Objective;
use crate::problem::Problem;
use crate::robustness::{mean_p95, metrics, run_policy, study, Metrics, Perturbation, Policy, Trials};
use crate::rollout::TimeVaryingFeedback;
use crate::solvers::{Method, Outcome, Settings, StopRule};
use crate::synthesis::{design, Design, Starts};
use std::time::Instant;

/// The scaling study's team: ring edges, graph mask, T = 40, h = 0.01, one start.
pub fn scaling_problem(robots: usize, dim: usize) -> Result<Problem> {
    crate::problem::team::ring_team(robots, dim, 40.0, 0.01, true, &[[2.0, -1.0]])
}

/// One team size of the scaling study.
#[derive(Clone, Debug)]
pub struct ScalingRow {
    pub robots: usize,
    pub dim: usize,
    pub states: usize,
    pub inputs: usize,
    pub free: usize,
    /// The evaluation ran block by block (else dense).
    pub blocks: bool,
    pub multiply_adds_per_step: f64,
    /// Median milliseconds of one cost and gradient on the path the problem picks.
    pub evaluation_ms: f64,
    /// The same on the dense path.
    pub dense_ms: f64,
    pub design: Outcome,
    pub design_cost: f64,
}

/// The scaling study: rows per (dim, team size) and the timing repetitions.
#[derive(Clone, Debug)]
pub struct Scaling {
    /// The problems' grid step, horizon and steps (the same for every size).
    pub step: f64,
    pub horizon: f64,
    pub steps: usize,
    pub repetitions: usize,
    pub design_settings: Settings,
    pub rows: Vec<ScalingRow>,
}

impl Scaling {
    /// Least-squares slopes of log time against log states (picked path, dense) and
    /// against log multiply-adds, for robots of dimension `dim`.
    pub fn exponents(&self, dim: usize) -> (f64, f64, f64) {
        let rows: Vec<&ScalingRow> = self.rows.iter().filter(|r| r.dim == dim).collect();
        let fit = |f: &dyn Fn(&ScalingRow) -> (f64, f64)| log_slope(&rows.iter().map(|r| f(r)).collect::<Vec<_>>());
        (
            fit(&|r| (r.states as f64, r.evaluation_ms)),
            fit(&|r| (r.states as f64, r.dense_ms)),
            fit(&|r| (r.multiply_adds_per_step, r.evaluation_ms)),
        )
    }
}

/// Least-squares slope of `log y` against `log x`.
pub fn log_slope(pts: &[(f64, f64)]) -> f64 {
    let n = pts.len() as f64;
    let (sx, sy) = pts.iter().fold((0.0, 0.0), |(a, b), (x, y)| (a + x.ln(), b + y.ln()));
    let (mx, my) = (sx / n, sy / n);
    let (num, den) = pts.iter().fold((0.0, 0.0), |(a, b), (x, y)| {
        (a + (x.ln() - mx) * (y.ln() - my), b + (x.ln() - mx).powi(2))
    });
    num / den
}

/// Median milliseconds of `f` over `reps` runs after one warm-up.
fn median_ms(reps: usize, f: &dyn Fn()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

/// Times one cost and gradient (picked path and dense) and one L-BFGS design to
/// |ΔJ|/|J| < 1e-6 or `design_iter` iterations for each team size and n = 2, 3.
pub fn scaling(sizes: &[usize], reps: usize, design_iter: u64) -> Result<Scaling> {
    let st = Settings::new(StopRule::Rel, 1e-6)?.with_max_iter(design_iter)?;
    let grid = scaling_problem(3, 2)?;
    let mut rows = Vec::new();
    for dim in [2, 3] {
        for &robots in sizes {
            let s = scaling_problem(robots, dim)?;
            let fb = s.feedback(Some(0))?;
            let p = fb.params(&ColMat::zeros(s.nu(), s.ny()));
            let g = std::cell::RefCell::new(vec![0.0; fb.dim()]);
            let evaluation_ms = median_ms(reps, &|| {
                std::hint::black_box(fb.cost_and_gradient(&p, &mut g.borrow_mut()));
            });
            let dense_ms = if fb.structured() {
                let dense = s.dense_feedback(Some(0))?;
                median_ms(reps, &|| {
                    std::hint::black_box(dense.cost_and_gradient(&p, &mut g.borrow_mut()));
                })
            } else {
                evaluation_ms
            };
            let d = design(&s, Method::Lbfgs, Starts::One(0), None, &st, &mut |_| {})?;
            rows.push(ScalingRow {
                robots,
                dim,
                states: s.nx(),
                inputs: s.nu(),
                free: fb.dim(),
                blocks: fb.structured(),
                multiply_adds_per_step: fb.multiply_adds_per_step(),
                evaluation_ms,
                dense_ms,
                design_cost: d.breakdown.total,
                design: d.outcome,
            });
        }
    }
    Ok(Scaling {
        step: grid.step,
        horizon: grid.horizon,
        steps: grid.steps(),
        repetitions: reps,
        design_settings: st,
        rows,
    })
}

/// A team of `robots` (n = 2) with ring edges, T = 20, h = 0.02, two starts; the
/// decentralised (`graph`) mask or the full gain.
pub fn ring_design_problem(robots: usize, graph: bool) -> Result<Problem> {
    crate::problem::team::ring_team(robots, 2, 20.0, 0.02, graph, &[[1.5, 0.0], [0.0, 1.5]])
}

/// One design of the decentralised study.
#[derive(Clone, Debug)]
pub struct MaskRow {
    pub robots: usize,
    /// The graph mask (else full).
    pub graph: bool,
    pub design: Design,
}

/// The decentralised (graph-mask) gain against the full gain on ring teams.
#[derive(Clone, Debug)]
pub struct Decentralised {
    /// The teams' grid step, horizon and number of design starts.
    pub step: f64,
    pub horizon: f64,
    pub starts: usize,
    pub settings: Settings,
    pub rows: Vec<MaskRow>,
}

/// L-BFGS from K = 0 to |ΔJ|/|J| < 1e-8 or `max_iter` on ring teams of `sizes`, full
/// and graph masks, in parallel.
pub fn decentralised(sizes: &[usize], max_iter: u64) -> Result<Decentralised> {
    use rayon::prelude::*;
    let st = Settings::new(StopRule::Rel, 1e-8)?.with_max_iter(max_iter)?;
    let jobs: Vec<(usize, bool)> = sizes.iter().flat_map(|&n| [false, true].map(|m| (n, m))).collect();
    let rows = jobs
        .par_iter()
        .map(|&(robots, graph)| {
            let s = ring_design_problem(robots, graph)?;
            let design = design(&s, Method::Lbfgs, Starts::All, None, &st, &mut |_| {})?;
            Ok(MaskRow { robots, graph, design })
        })
        .collect::<Result<_>>()?;
    let grid = ring_design_problem(3, true)?;
    Ok(Decentralised {
        step: grid.step,
        horizon: grid.horizon,
        starts: grid.starts.len(),
        settings: st,
        rows,
    })
}

/// The robustness study's seed: trial `i` uses ChaCha8 seeded with `SEED + i`.
pub const SEED: u64 = 20240611;

/// The perturbations of the robustness study.
pub const PERTURBATIONS: [Perturbation; 2] = super::comparison::PERTURBATIONS;

/// One problem of the robustness study.
#[derive(Clone, Debug)]
pub struct RobustCase {
    pub name: String,
    /// Short name for files (`ivc`, `fig1`).
    pub tag: String,
    pub closed_loop: ClosedLoop,
    /// The three policies from the design starts on the nominal plant.
    pub nominal: Trials,
    /// Per perturbation, every trial's metrics.
    pub perturbed: Vec<(Perturbation, Trials)>,
}

/// One IV-C feedback design of the comparison under the same perturbations.
#[derive(Clone, Debug)]
pub struct DesignRobustness {
    pub label: String,
    pub nominal: f64,
    pub abscissa_excited: f64,
    /// Mean J per perturbation.
    pub means: Vec<f64>,
}

/// The robustness study's typed result.
#[derive(Clone, Debug)]
pub struct Robustness {
    pub trials: usize,
    pub seed: u64,
    pub cases: Vec<RobustCase>,
    /// Every IV-C feedback design of the comparison, then the open loop.
    pub designs: Vec<DesignRobustness>,
}

/// Mean J of a policy's trials.
pub fn mean_cost(ms: &[Metrics]) -> f64 {
    mean_p95(&ms.iter().map(|m| m.cost).collect::<Vec<_>>()).0
}

/// The transcription optimum from zero on every design start of `s`, in parallel.
pub fn open_loop_optima(s: &Problem) -> Result<Vec<Vec<f64>>> {
    use rayon::prelude::*;
    (0..s.starts.len())
        .into_par_iter()
        .map(|i| {
            let t = Transcription::new(s, i)?;
            let ol = s.open_loop(i)?;
            Ok(transcription(&t, &ol, vec![0.0; ol.dim()], &TranscriptionSettings::default())?
                .inputs
                .data)
        })
        .collect()
}

/// DDP's time-varying feedback around its own optimum from zero, one per design start.
pub fn time_varying_policies(s: &Problem) -> Result<Vec<TimeVaryingFeedback>> {
    use rayon::prelude::*;
    (0..s.starts.len())
        .into_par_iter()
        .map(|i| {
            let ol = s.open_loop(i)?;
            ddp(&ol, vec![0.0; ol.dim()], &DdpSettings::default())?
                .policy
                .ok_or_else(|| Error::Solver("DDP returned no gains".into()))
        })
        .collect()
}

fn case(
    name: &str,
    tag: &str,
    s: &Problem,
    gain: &ColMat,
    ol: &[Vec<f64>],
    tv: &[TimeVaryingFeedback],
    trials: usize,
) -> Result<RobustCase> {
    let starts: Vec<usize> = (0..s.starts.len()).collect();
    let r = s.rollout()?;
    let nominal = |p: Policy| -> Vec<Metrics> {
        starts
            .iter()
            .map(|&i| metrics(s, &r, &run_policy(&r, &s.starts[i], p, i, None)))
            .collect()
    };
    let state_gain = s.state_gain(gain);
    let nominal = Trials {
        feedback: nominal(Policy::Feedback(&state_gain)),
        open_loop: nominal(Policy::OpenLoop(ol)),
        time_varying: nominal(Policy::TimeVarying(tv)),
    };
    let perturbed = PERTURBATIONS
        .iter()
        .map(|&p| Ok((p, study(s, gain, ol, tv, &starts, p, trials, SEED)?)))
        .collect::<Result<_>>()?;
    Ok(RobustCase {
        name: name.into(),
        tag: tag.into(),
        closed_loop: s.closed_loop(gain)?,
        nominal,
        perturbed,
    })
}

/// The IV-C comparison's bfgs-from-zero gain, the transcription optimum and DDP's
/// time-varying feedback on IV-C; the Figure 1 gain with the same on the Figure 1
/// problem; then every IV-C feedback design of the comparison on the same trials.
pub fn robustness(ivc: &Problem, comparison: &Comparison, fig1: &Problem, fig_gain: &ColMat, trials: usize) -> Result<Robustness> {
    let gain_of = |data: &[f64]| ColMat {
        rows: ivc.nu(),
        cols: ivc.ny(),
        data: data.to_vec(),
    };
    let ivc_gain = comparison
        .row(Contender::Feedback, "bfgs", "zero")
        .map(|r| gain_of(&r.result))
        .ok_or_else(|| Error::Solver("the IV-C comparison has no bfgs design from zero".into()))?;
    let ivc_ol: Vec<Vec<f64>> = match comparison.row(Contender::OpenLoop, "transcription", "zero") {
        Some(r) if ivc.starts.len() == 1 && comparison.start == 0 => vec![r.result.clone()],
        _ => open_loop_optima(ivc)?,
    };
    let ivc_tv = match &comparison.time_varying {
        Some(p) if ivc.starts.len() == 1 && comparison.start == 0 => vec![p.clone()],
        _ => time_varying_policies(ivc)?,
    };
    let cases = vec![
        case("IV-C", "ivc", ivc, &ivc_gain, &ivc_ol, &ivc_tv, trials)?,
        case(
            "Figure 1",
            "fig1",
            fig1,
            fig_gain,
            &open_loop_optima(fig1)?,
            &time_varying_policies(fig1)?,
            trials,
        )?,
    ];
    let mut designs = Vec::new();
    for r in comparison.rows.iter().filter(|r| r.kind == Contender::Feedback) {
        let k = gain_of(&r.result);
        let means = PERTURBATIONS
            .iter()
            .map(|&p| Ok(mean_cost(&study(ivc, &k, &ivc_ol, &[], &[0], p, trials, SEED)?.feedback)))
            .collect::<Result<_>>()?;
        designs.push(DesignRobustness {
            label: format!("{} from {}", r.method, r.init),
            nominal: r.cost,
            abscissa_excited: ivc.closed_loop(&k)?.abscissa_excited,
            means,
        });
    }
    let means = PERTURBATIONS
        .iter()
        .map(|&p| Ok(mean_cost(&study(ivc, &ivc_gain, &ivc_ol, &[], &[0], p, trials, SEED)?.open_loop)))
        .collect::<Result<_>>()?;
    designs.push(DesignRobustness {
        label: "open loop (transcription)".into(),
        nominal: comparison
            .row(Contender::OpenLoop, "transcription", "zero")
            .map_or(f64::NAN, |r| r.cost),
        abscissa_excited: f64::NAN,
        means,
    });
    Ok(Robustness {
        trials,
        seed: SEED,
        cases,
        designs,
    })
}
