//! One design per start and method, in parallel, in a fixed output order; optionally
//! one shard of them, skipping designs already finished.

use super::certificate::{certify_finite, Certificate, Hessian, GRADIENT_TOLERANCE};
use super::record::{design_key, RunRecord};
use super::{design, design_on, Design, Starts};
use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::solvers::{Method, Settings, StopToken};
use rayon::prelude::*;
use std::collections::HashSet;

/// Which designs of a sweep to run.
#[derive(Clone, Debug, Default)]
pub struct SweepPlan {
    /// `(i, n)`: only the designs whose position in the (start, method) order is `i` mod `n`.
    pub shard: Option<(usize, usize)>,
    /// Keys of designs already finished (resume): not run again.
    pub skip: HashSet<String>,
}

impl SweepPlan {
    /// Parses `I/N` (0 <= I < N).
    pub fn parse_shard(text: &str) -> std::result::Result<(usize, usize), String> {
        let bad = || format!("expected I/N with 0 <= I < N, found `{text}`");
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (i, n) = (
            i.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        if n == 0 || i >= n {
            return Err(bad());
        }
        Ok((i, n))
    }
}

/// Table I's figures for one method over a sweep's successful designs.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepSummary {
    pub method: Method,
    pub designs: usize,
    pub median_iterations: f64,
    pub mean_cost: f64,
    pub median_cost: f64,
    pub median_seconds: f64,
    pub median_evaluations: f64,
    /// Mean and median over starts of `100 (J_ref - J) / J_ref`, against the
    /// reference method (Table I: BFGS against BB), when both designs exist.
    pub mean_decrease_percent: Option<f64>,
    pub median_decrease_percent: Option<f64>,
}

/// The (start, method) designs of `scenario` in output order, with their keys.
pub fn sweep_tasks(scenario: &Problem, methods: &[Method], settings: &Settings) -> Vec<(usize, Method, String)> {
    (0..scenario.starts.len())
        .flat_map(|s| methods.iter().map(move |&m| (s, m)))
        .map(|(s, m)| (s, m, design_key(scenario, s, m, settings)))
        .collect()
}

/// Parallel designs per core a sweep may ask for (more only thrash: each design is
/// single-threaded and memory-bound).
pub const MAX_JOBS_PER_CORE: usize = 4;

/// The worker threads of a sweep: `0` is one per core; more than
/// [`MAX_JOBS_PER_CORE`] per core is refused (an [`super::OVERRIDES`] error on `jobs`).
pub fn worker_threads(jobs: usize) -> Result<usize> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    match jobs {
        0 => Ok(cores),
        j if j <= MAX_JOBS_PER_CORE * cores => Ok(j),
        j => Err(Error::invalid(
            super::OVERRIDES,
            "jobs",
            format!(
                "expected 0 (one per core) to {} ({MAX_JOBS_PER_CORE} per core of this machine's {cores}), found {j}",
                MAX_JOBS_PER_CORE * cores
            ),
        )),
    }
}

/// Runs the planned (start, method) designs of `scenario` on `jobs` threads. Each
/// finished design is handed to `done` at once (so a caller can write it before the
/// sweep ends); the records come back in (start, method) order whatever the schedule.
/// Once the settings' stop token is set ([`crate::solvers::request_stop`] for the
/// default one) no new design starts.
pub fn sweep(
    scenario: &Problem,
    methods: &[Method],
    settings: &Settings,
    jobs: usize,
    plan: &SweepPlan,
    done: &(dyn Fn(&RunRecord, Option<&Design>) + Sync),
) -> Result<Vec<RunRecord>> {
    let tasks: Vec<(usize, Method, String)> = sweep_tasks(scenario, methods, settings)
        .into_iter()
        .enumerate()
        .filter(|(i, _)| plan.shard.is_none_or(|(k, n)| i % n == k))
        .map(|(_, t)| t)
        .filter(|(_, _, key)| !plan.skip.contains(key))
        .collect();
    let jobs = worker_threads(jobs)?;
    let at_once = jobs.clamp(1, tasks.len().max(1));
    for m in methods {
        super::check_memory(scenario, *m, Starts::One(0), settings, at_once)?;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| Error::invalid("command line", "--jobs", format!("cannot start {jobs} threads: {e}")))?;
    let records = pool.install(|| {
        tasks
            .par_iter()
            .filter_map(|(start, method, key)| {
                if settings.stop().requested() {
                    return None;
                }
                let design = if scenario.infinite || scenario.nonlinear.is_some() {
                    // The design cost is J_inf (after a warm-up on J_h when the initial
                    // gain does not stabilise), as synthesize's; or J_h through a
                    // nonlinear plant.
                    design(scenario, *method, Starts::One(*start), None, settings, &mut |_| {})
                } else {
                    scenario
                        .feedback(Some(*start))
                        .and_then(|obj| design_on(scenario, &obj, *method, Starts::One(*start), None, settings, &mut |_| {}))
                }
                .map_err(|e| e.to_string());
                let certificate = match &design {
                    Ok(d) => Some(verdict_of(scenario, *start, d, settings.stop())),
                    Err(_) => None,
                };
                let mut record = RunRecord::new(key.clone(), scenario, *start, *method, &design);
                if let Some(c) = &certificate {
                    record = record.certified(c);
                }
                done(&record, design.as_ref().ok());
                Some(record)
            })
            .collect()
    });
    Ok(records)
}

/// The certificate of a sweep's design on its start, against the design's first
/// gradient, the Hessian formed only when the gradient test passes
/// ([`Hessian::IfStationary`]): at a loose rule the verdict costs one evaluation. A
/// request on `stop` (the sweep's) ends it before its next Hessian-vector product.
fn verdict_of(scenario: &Problem, start: usize, d: &Design, stop: &StopToken) -> Result<Certificate> {
    if scenario.infinite {
        return super::certify_infinite_design(scenario, d, Hessian::IfStationary, stop);
    }
    let first = d.outcome.log.first().map(|r| r.gradient_norm);
    certify_finite(
        scenario,
        &d.gain,
        Some(start),
        first,
        GRADIENT_TOLERANCE,
        Hessian::IfStationary,
        stop,
    )
}

/// Sorts records into (start, method in `methods` order) and keeps the last record of
/// each key.
pub fn arrange(mut records: Vec<RunRecord>, methods: &[Method]) -> Vec<RunRecord> {
    let rank = |m: Method| methods.iter().position(|x| *x == m).unwrap_or(usize::MAX);
    let mut seen = HashSet::new();
    records.reverse();
    records.retain(|r| seen.insert(r.key.clone()));
    records.sort_by_key(|r| (r.start, rank(r.method)));
    records
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

impl SweepSummary {
    /// Summaries per method, in the order of `methods`, over the records with a cost;
    /// decreases are against `reference` (skipped for the reference itself).
    pub fn of(records: &[RunRecord], methods: &[Method], reference: Option<Method>) -> Vec<SweepSummary> {
        let ok = |m: Method| records.iter().filter(move |r| r.method == m && r.cost.is_some());
        methods
            .iter()
            .map(|&m| {
                let rs: Vec<&RunRecord> = ok(m).collect();
                let costs: Vec<f64> = rs.iter().filter_map(|r| r.cost).collect();
                let decreases: Vec<f64> = match reference {
                    Some(r) if r != m => rs
                        .iter()
                        .filter_map(|d| {
                            let e = ok(r).find(|e| e.start == d.start)?;
                            let (je, jd) = (e.cost?, d.cost?);
                            Some(100.0 * (je - jd) / je)
                        })
                        .collect(),
                    _ => Vec::new(),
                };
                let n = rs.len();
                SweepSummary {
                    method: m,
                    designs: n,
                    median_iterations: median(rs.iter().map(|r| r.iterations as f64).collect()),
                    mean_cost: costs.iter().sum::<f64>() / n as f64,
                    median_cost: median(costs.clone()),
                    median_seconds: median(rs.iter().map(|r| r.seconds).collect()),
                    median_evaluations: median(rs.iter().map(|r| r.evaluations as f64).collect()),
                    mean_decrease_percent: (!decreases.is_empty()).then(|| decreases.iter().sum::<f64>() / decreases.len() as f64),
                    median_decrease_percent: (!decreases.is_empty()).then(|| median(decreases.clone())),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(vec![]).is_nan());
    }

    #[test]
    fn shards_parse() {
        assert_eq!(SweepPlan::parse_shard("2/4"), Ok((2, 4)));
        assert!(SweepPlan::parse_shard("4/4").is_err());
        assert!(SweepPlan::parse_shard("1/0").is_err());
        assert!(SweepPlan::parse_shard("x").is_err());
    }
}
