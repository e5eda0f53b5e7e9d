//! One design per start and method, in parallel, in a fixed output order.

use super::{design_on, Design, Starts};
use crate::error::{Error, Result};
use crate::scenario::Scenario;
use crate::solvers::{Method, Settings};
use rayon::prelude::*;

/// One design of a sweep (or why it failed).
#[derive(Clone, Debug)]
pub struct SweepRow {
    pub start: usize,
    pub method: Method,
    pub design: std::result::Result<Design, String>,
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

/// Runs every (start, method) design of `scenario` on `jobs` threads (0 = all cores).
/// Rows come back ordered by start, then by the order of `methods`, whatever the
/// schedule; `progress` is called once per finished design.
pub fn sweep(
    scenario: &Scenario,
    methods: &[Method],
    settings: &Settings,
    jobs: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<SweepRow>> {
    let tasks: Vec<(usize, Method)> = (0..scenario.starts.len())
        .flat_map(|s| methods.iter().map(move |&m| (s, m)))
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| Error::invalid("command line", "--jobs", format!("cannot start {jobs} threads: {e}")))?;
    let rows = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(start, method)| {
                let design = scenario
                    .feedback(Some(start))
                    .and_then(|obj| design_on(scenario, &obj, method, Starts::One(start), None, settings, &mut |_| {}))
                    .map_err(|e| e.to_string());
                progress();
                SweepRow { start, method, design }
            })
            .collect()
    });
    Ok(rows)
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
    /// Summaries per method, in the order of `methods`; decreases are against
    /// `reference` (skipped for the reference itself).
    pub fn of(rows: &[SweepRow], methods: &[Method], reference: Option<Method>) -> Vec<SweepSummary> {
        let ok = |m: Method| {
            rows.iter()
                .filter(move |r| r.method == m)
                .filter_map(|r| r.design.as_ref().ok().map(|d| (r.start, d)))
        };
        methods
            .iter()
            .map(|&m| {
                let designs: Vec<(usize, &Design)> = ok(m).collect();
                let costs: Vec<f64> = designs.iter().map(|(_, d)| d.breakdown.total).collect();
                let decreases: Vec<f64> = match reference {
                    Some(r) if r != m => designs
                        .iter()
                        .filter_map(|(s, d)| {
                            ok(r)
                                .find(|(t, _)| t == s)
                                .map(|(_, e)| 100.0 * (e.breakdown.total - d.breakdown.total) / e.breakdown.total)
                        })
                        .collect(),
                    _ => Vec::new(),
                };
                let n = designs.len();
                SweepSummary {
                    method: m,
                    designs: n,
                    median_iterations: median(designs.iter().map(|(_, d)| d.outcome.iterations as f64).collect()),
                    mean_cost: costs.iter().sum::<f64>() / n as f64,
                    median_cost: median(costs.clone()),
                    median_seconds: median(designs.iter().map(|(_, d)| d.outcome.seconds).collect()),
                    median_evaluations: median(designs.iter().map(|(_, d)| d.outcome.cost_evaluations as f64).collect()),
                    mean_decrease_percent: (!decreases.is_empty()).then(|| decreases.iter().sum::<f64>() / decreases.len() as f64),
                    median_decrease_percent: (!decreases.is_empty()).then(|| median(decreases.clone())),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::median;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(vec![]).is_nan());
    }
}
