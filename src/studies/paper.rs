//! The paper's numerical section as typed studies: the Table I sweep (IV-A), the
//! Figure 1 design and its simulations (IV-B), the convergence of the first- and
//! second-order methods, and the discretisation order of J_h. The report renders them.

use crate::error::Result;
use crate::linalg::ColMat;
use crate::model::ClosedLoop;
use crate::problem::{Problem, TeamPart};
use crate::robustness::{metrics, run_policy, Metrics, Policy};
use crate::solvers::{Method, Outcome, Record, Settings};
use crate::synthesis::certificate::{certify, Certificate, GRADIENT_TOLERANCE};
use crate::synthesis::{design, settings_of, sweep, Design, RunRecord, Starts, SweepPlan, SweepSummary};
use std::time::Instant;

/// One Table I sweep: one design per start and method from K = 0.
#[derive(Clone, Debug)]
pub struct SweepStudy {
    pub settings: Settings,
    pub methods: Vec<Method>,
    pub rows: Vec<RunRecord>,
    /// Wall time of the sweep.
    pub seconds: f64,
    pub jobs: usize,
}

impl SweepStudy {
    /// The per-method figures, BFGS against BB when both ran.
    pub fn summaries(&self) -> Vec<SweepSummary> {
        let reference = self.methods.contains(&Method::Bb).then_some(Method::Bb);
        SweepSummary::of(&self.rows, &self.methods, reference)
    }

    /// One method's figures.
    pub fn summary(&self, m: Method) -> Option<SweepSummary> {
        self.summaries().into_iter().find(|s| s.method == m)
    }
}

/// The Table I methods.
pub const TABLE1_METHODS: [Method; 2] = [Method::Bb, Method::Bfgs];

/// Designs every start of `t1` by `methods` under `settings` on `jobs` threads.
pub fn table1(t1: &Problem, methods: &[Method], settings: &Settings, jobs: usize) -> Result<SweepStudy> {
    let t0 = Instant::now();
    let rows = sweep(t1, methods, settings, jobs, &SweepPlan::default(), &|_, _| {})?;
    Ok(SweepStudy {
        settings: settings.clone(),
        methods: methods.to_vec(),
        rows,
        seconds: t0.elapsed().as_secs_f64(),
        jobs,
    })
}

/// One simulation of the Figure 1 gain.
#[derive(Clone, Debug)]
pub struct FigureRun {
    /// The start's triangle centroid.
    pub centroid: Vec<f64>,
    /// One of the first three simulation starts (the paper's "inside the design area").
    pub inside: bool,
    pub metrics: Metrics,
    /// Per robot, its planar path `(x, y)` per step.
    pub paths: Vec<Vec<(f64, f64)>>,
    /// Largest edge-length error per step.
    pub edge_error: Vec<f64>,
}

/// IV-B: one gain designed over the four design starts, simulated from the simulation
/// starts.
#[derive(Clone, Debug)]
pub struct Figure1 {
    pub design: Design,
    /// The design starts the gain was designed over.
    pub design_starts: usize,
    pub runs: Vec<FigureRun>,
    /// The goal triangle's planar vertices and the formation's edges.
    pub goal: Vec<(f64, f64)>,
    pub edges: Vec<(usize, usize)>,
    pub step: f64,
    pub seconds: f64,
}

impl Figure1 {
    /// The largest edge-length error over the starts inside the design area, and over
    /// those outside (the paper's claim: the outside start stretches the formation most).
    pub fn largest_edge_errors(&self) -> (f64, f64) {
        let edge = |inside: bool| {
            self.runs
                .iter()
                .filter(|r| r.inside == inside)
                .map(|r| r.metrics.edge_error)
                .fold(0.0, f64::max)
        };
        (edge(true), edge(false))
    }
}

/// The paper's three starts inside the design area come first among the simulation starts.
pub const INSIDE_STARTS: usize = 3;

/// Designs the Figure 1 gain by BFGS over all design starts under the problem's rule and
/// simulates it from every held-out start.
pub fn figure1(fig1: &Problem) -> Result<Figure1> {
    let t0 = Instant::now();
    let d = design(fig1, Method::Bfgs, Starts::All, None, &settings_of(fig1)?, &mut |_| {})?;
    let rollout = fig1.rollout()?;
    let team = fig1.team_part("Figure 1")?;
    let layout = team.team.layout();
    let runs = team
        .holdout
        .iter()
        .zip(&fig1.holdout)
        .enumerate()
        .map(|(i, (st, x0))| {
            let t = run_policy(&rollout, x0, Policy::Feedback(&d.gain), 0, None);
            let paths = (0..layout.robots)
                .map(|r| {
                    (0..t.states.cols)
                        .map(|k| (t.states.get(layout.position(r), k), t.states.get(layout.position(r) + 1, k)))
                        .collect()
                })
                .collect();
            FigureRun {
                centroid: st.centroid(),
                inside: i < INSIDE_STARTS,
                metrics: metrics(fig1, &rollout, &t),
                paths,
                edge_error: edge_error_over_time(team, &t.states),
            }
        })
        .collect();
    Ok(Figure1 {
        design: d,
        design_starts: fig1.starts.len(),
        runs,
        goal: team.formation.goal.iter().map(|p| (p[0], p[1])).collect(),
        edges: team.formation.edges.clone(),
        step: fig1.step,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// `max over edges of | |xi_i - xi_j| - d_ij |` at every step.
pub fn edge_error_over_time(s: &TeamPart, states: &ColMat) -> Vec<f64> {
    let layout = s.team.layout();
    let n = s.team.dim;
    let lengths: Vec<f64> = s.formation.goal_lengths_squared().iter().map(|v| v.sqrt()).collect();
    (0..states.cols)
        .map(|k| {
            s.formation
                .edges
                .iter()
                .zip(&lengths)
                .map(|(&(i, j), d)| {
                    let dist = (0..n)
                        .map(|c| (states.get(layout.position(i) + c, k) - states.get(layout.position(j) + c, k)).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    (dist - d).abs()
                })
                .fold(0.0, f64::max)
        })
        .collect()
}

/// The methods of the convergence study: the paper's first-order ones and the two
/// second-order ones.
pub const CONVERGENCE_METHODS: [Method; 5] = [Method::Bb, Method::Lbfgs, Method::Bfgs, Method::NewtonTr, Method::GaussNewton];

/// The wall times (s) at which the report reads where every run is.
pub const CHECKPOINTS: [f64; 3] = [5.0, 30.0, 120.0];

/// One method's run of a [`Convergence`] study and the certificate of where it ended.
#[derive(Clone, Debug)]
pub struct ConvergenceRun {
    pub method: Method,
    pub outcome: Outcome,
    /// `Err` carries why no certificate could be formed (a diverged end point).
    pub certificate: std::result::Result<Certificate, String>,
    /// The closed loop of the returned gain (`Err`: why its eigenvalues could not be
    /// found). On the single-start paper problems the lower ends have loops that are
    /// more unstable (a barely excited mode grows over the horizon) and Hessians that
    /// are stiffer; the report shows both beside the certificate.
    pub closed_loop: std::result::Result<ClosedLoop, String>,
}

impl ConvergenceRun {
    /// Where the run was at `seconds` of wall time: the lowest cost of the iterates
    /// accepted by then and the iteration and gradient norm of that iterate (`None`
    /// before its first iterate). A run that ended earlier stays at its end.
    pub fn at(&self, seconds: f64) -> Option<&Record> {
        self.outcome
            .log
            .iter()
            .filter(|r| r.seconds <= seconds)
            .min_by(|a, b| a.cost.total_cmp(&b.cost))
    }

    /// `|g_0|`, the run's first gradient norm (NaN without a log).
    pub fn first_gradient(&self) -> f64 {
        self.outcome.log.first().map_or(f64::NAN, |r| r.gradient_norm)
    }

    /// `|g| / |g_0|` of the returned gain.
    pub fn relative_gradient(&self) -> f64 {
        self.outcome.gradient_norm / self.first_gradient()
    }
}

/// [`CONVERGENCE_METHODS`] from K = 0 on one problem, each to the stationary rule or
/// its time limit, and a certificate of each end point.
#[derive(Clone, Debug)]
pub struct Convergence {
    pub problem: String,
    /// The design start (`None`: the mean over every design start).
    pub start: Option<usize>,
    pub settings: Settings,
    /// Runs at a time (each run is single-threaded; on 2 cores, two share the machine).
    pub jobs: usize,
    /// In [`CONVERGENCE_METHODS`] order.
    pub runs: Vec<ConvergenceRun>,
}

impl Convergence {
    /// The lowest cost any method reached at any iteration.
    pub fn best(&self) -> f64 {
        self.runs
            .iter()
            .flat_map(|r| r.outcome.log.iter().map(|l| l.cost))
            .fold(f64::INFINITY, f64::min)
    }

    /// The checkpoints of [`CHECKPOINTS`] that the time limit reaches.
    pub fn checkpoints(&self) -> Vec<f64> {
        let limit = self.settings.time_limit().unwrap_or(f64::INFINITY);
        CHECKPOINTS.iter().copied().filter(|&t| t <= limit).collect()
    }
}

/// Runs [`CONVERGENCE_METHODS`] from K = 0 on `starts` of `s` under `settings`, `jobs`
/// runs at a time, and certifies each end point against its first gradient.
pub fn convergence(s: &Problem, starts: Starts, settings: &Settings, jobs: usize) -> Result<Convergence> {
    use rayon::prelude::*;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()
        .map_err(|e| crate::Error::Solver(format!("convergence study: no thread pool ({e})")))?;
    let runs = pool.install(|| {
        CONVERGENCE_METHODS
            .par_iter()
            .map(|&m| {
                let d = design(s, m, starts, None, settings, &mut |_| {})?;
                // One dense objective per run: its cache of base passes serves one gain.
                let dense = s.dense_feedback(starts.only())?;
                let first = d.outcome.log.first().map(|r| r.gradient_norm);
                let certificate = certify(s, &dense, &d.gain, first, GRADIENT_TOLERANCE).map_err(|e| e.to_string());
                let closed_loop = s.closed_loop(&d.gain).map_err(|e| e.to_string());
                Ok(ConvergenceRun {
                    method: m,
                    outcome: d.outcome,
                    certificate,
                    closed_loop,
                })
            })
            .collect::<Result<Vec<_>>>()
    })?;
    Ok(Convergence {
        problem: s.name.clone(),
        start: starts.only(),
        settings: settings.clone(),
        jobs: jobs.max(1),
        runs,
    })
}

/// J_h of one fixed gain as h shrinks.
#[derive(Clone, Debug)]
pub struct Discretisation {
    /// `(h, J_h)`, h halving.
    pub points: Vec<(f64, f64)>,
}

impl Discretisation {
    /// `J_h(i) - J_h(i+1)`.
    pub fn difference(&self, i: usize) -> Option<f64> {
        self.points.get(i + 1).map(|n| self.points[i].1 - n.1)
    }

    /// The observed order `log2 |d_i / d_{i+1}|` of successive differences.
    pub fn order(&self, i: usize) -> Option<f64> {
        match (self.difference(i), self.difference(i + 1)) {
            (Some(a), Some(b)) if b != 0.0 => Some((a / b).abs().log2()),
            _ => None,
        }
    }
}

/// The grid steps of the discretisation study.
pub const DISCRETISATION_STEPS: [f64; 4] = [0.04, 0.02, 0.01, 0.005];

/// J_h of `gain` on `s` (all design starts) for each of [`DISCRETISATION_STEPS`].
pub fn discretisation(s: &Problem, gain: &ColMat) -> Result<Discretisation> {
    let points = DISCRETISATION_STEPS
        .iter()
        .map(|&h| Ok((h, s.clone().with_step(h)?.feedback(None)?.breakdown(gain).total)))
        .collect::<Result<_>>()?;
    Ok(Discretisation { points })
}
