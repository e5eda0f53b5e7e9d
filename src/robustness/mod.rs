//! Beyond the paper: how a designed feedback gain and an optimised open-loop input
//! degrade under force disturbances and model-parameter errors (seeded Monte Carlo).
//!
//! The paper claims feedback "clearly has advantages when disturbances or uncertainties
//! are considered" without measuring it. Here the policies (the static gain, the
//! open-loop input and, when given, DDP's time-varying feedback) run as designed, with no
//! re-planning, on the same perturbed plants: trial `i` draws its perturbation from a
//! ChaCha8 stream seeded with `seed + i`, so results do not depend on scheduling.
//!
//! For a robot team the disturbance acts on the force channels and the parameter error
//! scales each robot's M, D and K; for any other plant the disturbance acts on every
//! input channel and the parameter error scales every entry of A (or Ad) on its own, or
//! for a nonlinear plant (`[dynamics]`) every parameter of its formulas; its runs go
//! through the plant.

use crate::error::Result;
use crate::linalg::ColMat;
use crate::model::{Continuous, Dynamics, Rk4};
use crate::problem::{Plant, Problem};
use crate::rollout::{Rollout, TimeVaryingFeedback, Trajectory};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::sync::Arc;

/// What is perturbed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Perturbation {
    /// Additive input on every force channel of a team (every input channel of another
    /// plant), uniform in `[-amplitude, amplitude]`, redrawn every `hold` seconds
    /// (piecewise constant).
    Disturbance { amplitude: f64, hold: f64 },
    /// Every robot's M, D and K (every entry of another plant's A) each scaled by an
    /// independent factor uniform in `[1 - spread, 1 + spread]`.
    Parameters { spread: f64 },
}

impl Perturbation {
    /// The label for a team's report.
    pub fn label(&self) -> String {
        match self {
            Perturbation::Disturbance { amplitude, hold } => format!("force disturbance ±{amplitude} N, held {hold} s"),
            Perturbation::Parameters { spread } => format!("M, D, K off by up to ±{:.0} %", spread * 100.0),
        }
    }

    /// The label on problem `s` (a team's, or the general one).
    pub fn label_on(&self, s: &Problem) -> String {
        match (self, s.team.is_some()) {
            (_, true) => self.label(),
            (Perturbation::Parameters { spread }, false) if s.nonlinear.is_some() => {
                format!("parameters of the formulas off by up to ±{:.0} %", spread * 100.0)
            }
            (Perturbation::Disturbance { amplitude, hold }, false) => format!("input disturbance ±{amplitude}, held {hold} s"),
            (Perturbation::Parameters { spread }, false) => format!("entries of A off by up to ±{:.0} %", spread * 100.0),
        }
    }
}

/// What one simulated run achieved.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Metrics {
    /// `J_h` of the run (the nominal cost weights, the applied inputs).
    pub cost: f64,
    /// Largest distance of a robot from its goal position at T (a team); the largest
    /// `|x_N - x_e|` entry (another plant).
    pub goal_error: f64,
    /// Largest `| |xi_i - xi_j| - d_ij |` over edges and time (a team; NaN otherwise).
    pub edge_error: f64,
}

/// A policy as designed.
#[derive(Clone, Copy, Debug)]
pub enum Policy<'a> {
    /// A state gain (`K C` for output feedback), `u = u_e - K (x - x_e)`.
    Feedback(&'a ColMat),
    /// One absolute input sequence (`nu x (steps+1)`) per start.
    OpenLoop(&'a [Vec<f64>]),
    /// One time-varying feedback `u_k = ubar_k - K_k (x_k - xbar_k)` per start.
    TimeVarying(&'a [TimeVaryingFeedback]),
}

/// The metrics of every trial, by policy (`time_varying` empty when no such policy was
/// given).
#[derive(Clone, Debug, Default)]
pub struct Trials {
    pub feedback: Vec<Metrics>,
    pub open_loop: Vec<Metrics>,
    pub time_varying: Vec<Metrics>,
}

/// The metrics of a trajectory on problem `s`.
pub fn metrics(s: &Problem, rollout: &Rollout, t: &Trajectory) -> Metrics {
    let cost = rollout.cost_of(t).total;
    let last = t.states.cols - 1;
    let Some(team) = &s.team else {
        let goal_error = (0..s.nx()).map(|i| (t.states.get(i, last) - s.x_e[i]).abs()).fold(0.0, f64::max);
        return Metrics {
            cost,
            goal_error,
            edge_error: f64::NAN,
        };
    };
    let layout = team.team.layout();
    let n = team.team.dim;
    let goal = &team.formation.goal;
    let lengths: Vec<f64> = team.formation.goal_lengths_squared().iter().map(|v| v.sqrt()).collect();
    let pos = |k: usize, i: usize| -> Vec<f64> { (0..n).map(|c| t.states.get(layout.position(i) + c, k)).collect() };
    let dist = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    let goal_error = (0..layout.robots).map(|i| dist(&pos(last, i), &goal[i])).fold(0.0, f64::max);
    let mut edge_error = 0.0f64;
    for k in 0..=last {
        for (&(i, j), d) in team.formation.edges.iter().zip(&lengths) {
            edge_error = edge_error.max((dist(&pos(k, i), &pos(k, j)) - d).abs());
        }
    }
    Metrics {
        cost,
        goal_error,
        edge_error,
    }
}

/// Runs `policy` from design start `start` on `rollout` (possibly perturbed).
pub fn run_policy(rollout: &Rollout, x0: &[f64], policy: Policy<'_>, start: usize, disturbance: Option<&[f64]>) -> Trajectory {
    match policy {
        Policy::TimeVarying(policies) => rollout.time_varying_trajectory(&policies[start], x0, disturbance),
        _ => rollout.simulate(x0, input_of(rollout, policy, start), disturbance),
    }
}

/// [`run_policy`] through the plant `plant` in place of the rollout's own (a nonlinear
/// plant, possibly perturbed); the rollout's own when `None`.
pub fn run_policy_on(
    rollout: &Rollout,
    plant: Option<&dyn Dynamics>,
    x0: &[f64],
    policy: Policy<'_>,
    start: usize,
    disturbance: Option<&[f64]>,
) -> Result<Trajectory> {
    let Some(plant) = plant else {
        return Ok(run_policy(rollout, x0, policy, start, disturbance));
    };
    match policy {
        Policy::TimeVarying(policies) => Ok(rollout.run_time_varying_through(plant, &policies[start], x0, disturbance)?.0),
        _ => rollout.simulate_through(plant, x0, input_of(rollout, policy, start), disturbance),
    }
}

/// A policy's input law as [`Rollout::simulate`] takes it: step k, the state error,
/// the input deviation to write.
type InputLaw<'a> = Box<dyn FnMut(usize, &[f64], &mut [f64]) + 'a>;

/// The input deviation a static gain or an open-loop sequence asks for at step k
/// (`TimeVarying` is the rollout's own).
fn input_of<'a>(rollout: &'a Rollout, policy: Policy<'a>, start: usize) -> InputLaw<'a> {
    let nu = rollout.nu();
    match policy {
        Policy::Feedback(k) => Box::new(move |_, e, u| {
            for (r, ur) in u.iter_mut().enumerate() {
                *ur = -(0..k.cols).map(|c| k.get(r, c) * e[c]).sum::<f64>();
            }
        }),
        Policy::OpenLoop(seqs) => {
            let seq = &seqs[start];
            let ue = rollout.input_offset.clone().unwrap_or_else(|| vec![0.0; nu]);
            Box::new(move |k, _, v| {
                for ((vi, u), e) in v.iter_mut().zip(&seq[k * nu..(k + 1) * nu]).zip(&ue) {
                    *vi = u - e;
                }
            })
        }
        Policy::TimeVarying(_) => unreachable!("time-varying feedback runs through its own simulation"),
    }
}

/// Metrics of the policies over `trials` perturbed runs, trial `i` from design start
/// `starts[i % starts.len()]`, one entry per trial and policy; every policy sees the
/// same perturbation in a trial. `gain` is the designed gain (`nu x ny`), `open_loop`
/// and `time_varying` (empty: none) hold one policy per design start.
#[allow(clippy::too_many_arguments)]
pub fn study(
    s: &Problem,
    gain: &ColMat,
    open_loop: &[Vec<f64>],
    time_varying: &[TimeVaryingFeedback],
    starts: &[usize],
    perturbation: Perturbation,
    trials: usize,
    seed: u64,
) -> Result<Trials> {
    let nominal = s.rollout()?;
    // A nonlinear plant's runs go through it (or through it with other parameters).
    let plant = match &s.nonlinear {
        Some(_) => Some(s.nonlinear_plant("the robustness study")?),
        None => None,
    };
    let state_gain = s.state_gain(gain);
    let (nu, n) = (s.nu(), s.steps());
    // The disturbed channels: a team's force inputs (u_i = [dxi_d; f_d], the second
    // half of each robot's inputs), every input of another plant.
    let channels: Vec<usize> = match &s.team {
        Some(t) => {
            let layout = t.team.layout();
            (0..layout.robots)
                .flat_map(|robot| (0..layout.dim).map(move |c| 2 * layout.dim * robot + layout.dim + c))
                .collect()
        }
        None => (0..nu).collect(),
    };
    let results: Result<Vec<(Metrics, Metrics, Option<Metrics>)>> = (0..trials)
        .into_par_iter()
        .map(|i| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(i as u64));
            let start = starts[i % starts.len()];
            let x0 = s.starts[start].clone();
            let (rollout, plant, disturbance) = match (perturbation, &s.nonlinear) {
                (Perturbation::Parameters { spread }, Some(n)) => {
                    let values: Vec<f64> = n
                        .field
                        .parameters()
                        .iter()
                        .map(|(_, v)| v * (1.0 + spread * rng.random_range(-1.0..=1.0)))
                        .collect();
                    let field = n.field.with_parameters(&values)?;
                    let other: Arc<dyn Dynamics> = Arc::new(Rk4::new(field, s.step, n.substeps)?);
                    (nominal.clone(), Some(other), None)
                }
                (Perturbation::Parameters { spread }, None) => (perturbed(s, spread, &mut rng)?.rollout()?, None, None),
                (Perturbation::Disturbance { amplitude, hold }, _) => {
                    let every = ((hold / s.step).round() as usize).max(1);
                    let mut d = vec![0.0; nu * n];
                    let mut current = vec![0.0; nu];
                    for k in 0..n {
                        if k % every == 0 {
                            for &c in &channels {
                                current[c] = amplitude * rng.random_range(-1.0..=1.0);
                            }
                        }
                        d[k * nu..(k + 1) * nu].copy_from_slice(&current);
                    }
                    (nominal.clone(), plant.clone(), Some(d))
                }
            };
            let run = |policy| run_policy_on(&rollout, plant.as_deref(), &x0, policy, start, disturbance.as_deref());
            let fb = run(Policy::Feedback(&state_gain))?;
            let ol = run(Policy::OpenLoop(open_loop))?;
            let tv = match time_varying.is_empty() {
                true => None,
                false => Some(run(Policy::TimeVarying(time_varying))?),
            };
            Ok((
                metrics(s, &rollout, &fb),
                metrics(s, &rollout, &ol),
                tv.map(|t| metrics(s, &rollout, &t)),
            ))
        })
        .collect();
    let mut out = Trials::default();
    for (fb, ol, tv) in results? {
        out.feedback.push(fb);
        out.open_loop.push(ol);
        out.time_varying.extend(tv);
    }
    Ok(out)
}

/// Problem `s` with its plant parameters perturbed by independent factors in
/// `[1 - spread, 1 + spread]` (see [`Perturbation::Parameters`]).
fn perturbed(s: &Problem, spread: f64, rng: &mut ChaCha8Rng) -> Result<Problem> {
    let p = s.clone();
    let mut factor = || 1.0 + spread * rng.random_range(-1.0..=1.0);
    match &p.team {
        Some(t) => {
            let mut team = t.team.clone();
            for r in team.robots.iter_mut() {
                r.mass *= factor();
                r.damping *= factor();
                r.stiffness *= factor();
            }
            p.with_team(team)
        }
        None => {
            let plant = match &p.plant {
                Plant::Continuous(c) => Plant::Continuous(Continuous {
                    a: c.a.map(|v| v * factor()),
                    b: c.b.clone(),
                }),
                Plant::Discrete { ad, bd } => Plant::Discrete {
                    ad: ColMat {
                        rows: ad.rows,
                        cols: ad.cols,
                        data: ad.data.iter().map(|v| v * factor()).collect(),
                    },
                    bd: bd.clone(),
                },
            };
            Ok(p.with_plant(plant))
        }
    }
}

/// Mean and 95th percentile (nearest rank).
pub fn mean_p95(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let rank = ((0.95 * s.len() as f64).ceil() as usize).clamp(1, s.len());
    (v.iter().sum::<f64>() / v.len() as f64, s[rank - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_by_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(mean_p95(&v), (50.5, 95.0));
        assert_eq!(mean_p95(&[3.0]), (3.0, 3.0));
    }

    #[test]
    fn unperturbed_simulation_reproduces_the_rollout_cost() {
        let s = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-openloop.toml")).unwrap();
        let s = s.with_step(0.05).unwrap();
        let r = s.rollout().unwrap();
        let k = ColMat::from_fn(s.nu(), s.nx(), |a, b| 0.001 * (((7 * a + 3 * b) % 11) as f64 - 5.0));
        let x0 = s.starts[0].clone();
        let t = run_policy(&r, &x0, Policy::Feedback(&k), 0, None);
        let fb = s.feedback(Some(0)).unwrap();
        let want = fb.breakdown(&k).total;
        assert!(((r.cost_of(&t).total - want) / want).abs() < 1e-12);
        let u = vec![0.01; s.nu() * (s.steps() + 1)];
        let t = run_policy(&r, &x0, Policy::OpenLoop(std::slice::from_ref(&u)), 0, None);
        let ol = s.open_loop(0).unwrap().evaluate(&u).total;
        assert!(((r.cost_of(&t).total - ol) / ol).abs() < 1e-12);
        let m = metrics(&s, &r, &t);
        assert!(m.goal_error > 0.0 && m.edge_error >= 0.0);
        // Through the plant as a `Dynamics` (a nonlinear plant's path), the same runs.
        let plant = s.sampled().clone();
        let mut d = vec![0.0; s.nu() * s.steps()];
        d.iter_mut().enumerate().for_each(|(i, v)| *v = 0.01 * ((i % 13) as f64 - 6.0));
        for policy in [Policy::Feedback(&k), Policy::OpenLoop(std::slice::from_ref(&u))] {
            let lti = r.cost_of(&run_policy(&r, &x0, policy, 0, Some(&d))).total;
            let through = r.cost_of(&run_policy_on(&r, Some(&plant), &x0, policy, 0, Some(&d)).unwrap()).total;
            assert!(((through - lti) / lti).abs() < 1e-12, "{through} against {lti}");
        }
    }
}
