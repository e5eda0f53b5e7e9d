//! Leaving saddles: a design certified as a saddle restarts along its direction of
//! negative curvature.
//!
//! At a stationary point `p` with `g(p) ~ 0` and a unit eigenvector `v` of the
//! Hessian's smallest eigenvalue `lambda < 0`, the model `J(p + a v) ~ J(p) + a g'v +
//! a^2 lambda / 2` falls on both sides. The step length starts where the model's
//! decrease is [`FIRST_DECREASE`] of `|J|` (`a_0 = sqrt(2 FIRST_DECREASE |J| / |lambda|)`,
//! above the round-off of `J`), is doubled while the cost keeps falling, on the side
//! where `g'v <= 0` first and on the other when that side gives nothing, and the method
//! restarts from the best point. When `a_0` already raises the cost on both sides (a
//! degenerate saddle, whose tiny `lambda` puts `a_0` past where the quartic and higher
//! terms take over), the step is halved from `a_0`, at most [`HALVINGS`] times, until
//! one side falls. At most `max_escapes` restarts; each new end point is certified
//! again. A saddle whose negative curvature yields no decrease at any step length
//! (round-off-sized curvature) stays the design, its verdict unchanged.

use super::certificate::{certify_infinite, certify_nonlinear, certify_with, Certificate, Hessian, Verdict, GRADIENT_TOLERANCE};
use super::{design, design_on, Design, DesignCost, Starts};
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::objective::Objective;
use crate::problem::Problem;
use crate::solvers::{Method, Record, Settings, StopToken};

/// Restarts from saddles by default (`synthesize --certify`).
pub const MAX_ESCAPES: usize = 3;

/// The first trial step's model decrease, relative to `|J|` (J's round-off is about
/// 1e-15 relative; 1e-10 is above it with room and still a short step).
pub const FIRST_DECREASE: f64 = 1e-10;

/// Doublings of the step length at most (from `a_0`, a factor of about 1e12).
const DOUBLINGS: usize = 40;

/// Halvings of `a_0` at most when it raises the cost on both sides (a factor of about
/// 1e6). Found on Table I start 0 over the symmetric gains (`synthesize
/// problems/paper-table1.toml --start 0 --mask symmetric --method newton-tr --rule
/// stationary --tol 1e-9 --gradient-tol 1e-9 --certify`): the saddle at J = 159.956537
/// has lambda_min -4.9e-8, so `a_0` = 0.81, and its certificate's witness finds J not
/// convex along the eigenvector at a step of 0.051; no doubling from 0.81 lowers J.
const HALVINGS: usize = 20;

/// One restart from a saddle.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Escape {
    /// The saddle's cost and smallest Hessian eigenvalue.
    pub saddle_cost: f64,
    pub lambda_min: f64,
    /// The step taken along the unit direction (signed).
    pub step: f64,
    /// The cost after the step, before the restart.
    pub stepped_cost: f64,
    /// The restarted design's cost and iterations.
    pub cost: f64,
    pub iterations: u64,
}

/// A design with its certificate and the saddles it left.
#[derive(Clone, Debug)]
pub struct Certified {
    pub design: Design,
    /// The last design's certificate, or why it has none (e.g. a request on the run's
    /// stop token before its Hessian was formed); the design is kept either way.
    pub certificate: std::result::Result<Certificate, String>,
    pub escapes: Vec<Escape>,
}

/// The signed step along `v` from `p` (cost `cost`, gradient `g`) that lowers the cost
/// most over the doubling schedule of the module docs, with the cost there; `None`
/// when no step lowers it.
fn step_along<O: Objective>(objective: &O, p: &[f64], cost: f64, g: &[f64], v: &[f64], lambda: f64) -> Option<(f64, f64)> {
    let slope: f64 = g.iter().zip(v).map(|(a, b)| a * b).sum();
    let first = (2.0 * FIRST_DECREASE * cost.abs().max(f64::MIN_POSITIVE) / lambda.abs()).sqrt();
    let downhill = if slope <= 0.0 { 1.0 } else { -1.0 };
    // The cost at the signed step `a` along v, buffer reused.
    let mut q = p.to_vec();
    let mut at = |a: f64| {
        q.iter_mut().zip(p.iter().zip(v)).for_each(|(qi, (x, d))| *qi = x + a * d);
        objective.cost(&q)
    };
    for sign in [downhill, -downhill] {
        let mut best: Option<(f64, f64)> = None;
        let mut a = first;
        for _ in 0..DOUBLINGS {
            let j = at(sign * a);
            if !(j < best.map_or(cost, |b| b.1)) {
                break;
            }
            best = Some((sign * a, j));
            a *= 2.0;
        }
        if best.is_some() {
            return best;
        }
    }
    let mut a = first;
    for _ in 0..HALVINGS {
        a *= 0.5;
        for sign in [downhill, -downhill] {
            let j = at(sign * a);
            if j < cost {
                return Some((sign * a, j));
            }
        }
    }
    None
}

/// The certificate of a design that ends on `J_inf` (`--then-infinite`, or an
/// infinite-horizon problem), relative to its `J_inf` phase's first gradient. There are
/// no restarts from a saddle here: [`certified_design`]'s escapes are finite-horizon
/// designs. An error when the design's gain does not stabilise, or when `stop` is
/// requested before the Hessian is formed.
pub fn certify_infinite_design(scenario: &Problem, d: &Design, hessian: Hessian, stop: &StopToken) -> Result<Certificate> {
    let ih = scenario.infinite_horizon(d.starts.only())?;
    let first = match d.cost {
        DesignCost::Infinite => d.outcome.log.first().map(|r| r.gradient_norm),
        DesignCost::Finite => None,
    };
    certify_infinite(scenario, &ih, &d.gain, first, GRADIENT_TOLERANCE, hessian, stop)
}

/// [`design`] of a finite-horizon problem, certified (against the run's first gradient,
/// [`GRADIENT_TOLERANCE`]), restarted from each saddle along its negative curvature at
/// most `max_escapes` times. `sink` sees every phase's records, a restart's with the
/// note `escape N`. The certificates watch the settings' stop token: a request (during
/// a design or a certificate) ends the loop with the design reached and, when its
/// certificate was not finished, the reason in [`Certified::certificate`]; so does any
/// other failure of a certificate (the design is never lost to it).
pub fn certified_design(
    scenario: &Problem,
    method: Method,
    starts: Starts,
    initial: Option<&ColMat>,
    settings: &Settings,
    max_escapes: usize,
    sink: &mut dyn FnMut(&Record),
) -> Result<Certified> {
    if scenario.infinite {
        return Err(Error::invalid(
            &scenario.source,
            "time.horizon",
            "certificates are of finite-horizon designs (the J_h Hessian); this problem is infinite-horizon",
        ));
    }
    let d = design(scenario, method, starts, initial, settings, sink)?;
    let first = d.outcome.log.first().map(|r| r.gradient_norm);
    let only = starts.only();
    if scenario.nonlinear.is_some() {
        let fb = scenario.dynamics_feedback(only)?;
        let certify = |d: &Design| certify_nonlinear(&fb, &d.gain, first, GRADIENT_TOLERANCE, Hessian::Always, settings.stop());
        let restart = |k: &ColMat, sink: &mut dyn FnMut(&Record)| design(scenario, method, starts, Some(k), settings, sink);
        let at = Along {
            objective: &fb,
            params: &|k| fb.params(k),
            gain: &|p| fb.gain(p),
        };
        return escape(d, &at, max_escapes, &certify, restart, sink);
    }
    let fb = scenario.dense_feedback(only)?;
    let certify = |d: &Design| certify_with(scenario, &fb, &d.gain, first, GRADIENT_TOLERANCE, Hessian::Always, settings.stop());
    // The restarts' objective (block-structured where the problem allows), built once.
    let mut restarts = None;
    let restart = |k: &ColMat, sink: &mut dyn FnMut(&Record)| {
        if restarts.is_none() {
            restarts = Some(scenario.feedback(only)?);
        }
        let objective = restarts.as_ref().expect("just built");
        design_on(scenario, objective, method, starts, Some(k), settings, sink)
    };
    let at = Along {
        objective: &fb,
        params: &|k| fb.params(k),
        gain: &|p| fb.gain(p),
    };
    escape(d, &at, max_escapes, &certify, restart, sink)
}

/// The objective a saddle is left on, with its gain-to-parameters maps.
struct Along<'a, O> {
    objective: &'a O,
    params: &'a dyn Fn(&ColMat) -> Vec<f64>,
    gain: &'a dyn Fn(&[f64]) -> ColMat,
}

/// The loop of [`certified_design`]: certify `d`; while it is a saddle (and the run was
/// not interrupted, and fewer than `max_escapes` restarts were made), step along its
/// negative curvature and `restart` the method from there.
fn escape<O: Objective>(
    mut d: Design,
    at: &Along<'_, O>,
    max_escapes: usize,
    certify: &dyn Fn(&Design) -> Result<Certificate>,
    mut restart: impl FnMut(&ColMat, &mut dyn FnMut(&Record)) -> Result<Design>,
    sink: &mut dyn FnMut(&Record),
) -> Result<Certified> {
    let mut escapes = Vec::new();
    loop {
        let c = match certify(&d) {
            Ok(c) => c,
            Err(e) => {
                return Ok(Certified {
                    design: d,
                    certificate: Err(e.to_string()),
                    escapes,
                })
            }
        };
        let stopped = d.outcome.termination == crate::solvers::Termination::Interrupted;
        let (Verdict::Saddle, Some(v), false) = (c.verdict, &c.descent, stopped) else {
            return Ok(Certified {
                design: d,
                certificate: Ok(c),
                escapes,
            });
        };
        if escapes.len() >= max_escapes {
            return Ok(Certified {
                design: d,
                certificate: Ok(c),
                escapes,
            });
        }
        let p = (at.params)(&d.gain);
        let mut g = vec![0.0; p.len()];
        let cost = at.objective.cost_and_gradient(&p, &mut g);
        let Some((step, stepped_cost)) = step_along(at.objective, &p, cost, &g, v, c.lambda_min) else {
            return Ok(Certified {
                design: d,
                certificate: Ok(c),
                escapes,
            });
        };
        let q: Vec<f64> = p.iter().zip(v).map(|(x, dv)| x + step * dv).collect();
        let k1 = (at.gain)(&q);
        let n = escapes.len() + 1;
        let mut tag = |r: &Record| {
            let mut r = r.clone();
            r.note = if r.note.is_empty() {
                format!("escape {n}")
            } else {
                format!("escape {n}; {}", r.note)
            };
            sink(&r)
        };
        let next = restart(&k1, &mut tag)?;
        debug_assert_eq!(next.cost, DesignCost::Finite);
        escapes.push(Escape {
            saddle_cost: c.cost,
            lambda_min: c.lambda_min,
            step,
            stepped_cost,
            cost: next.breakdown.total,
            iterations: next.outcome.iterations,
        });
        // The restart began below the saddle and its methods do not return worse than
        // their start.
        d = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A diagonal quadratic objective `1 + sum_i c_i p_i^2 / 2`.
    struct Quadratic(Vec<f64>);

    impl Objective for Quadratic {
        type Solution = ();
        fn solution(&self, _p: &[f64]) {}
        fn dim(&self) -> usize {
            self.0.len()
        }
        fn cost(&self, p: &[f64]) -> f64 {
            1.0 + p.iter().zip(&self.0).map(|(x, c)| 0.5 * c * x * x).sum::<f64>()
        }
        fn cost_and_gradient(&self, p: &[f64], g: &mut [f64]) -> f64 {
            g.iter_mut().zip(p.iter().zip(&self.0)).for_each(|(gi, (x, c))| *gi = c * x);
            self.cost(p)
        }
    }

    /// Along negative curvature the step grows while the cost falls; with only positive
    /// curvature along the direction no step is taken.
    #[test]
    fn steps_down_negative_curvature_only() {
        let q = Quadratic(vec![1.0, -0.01]);
        let p = [0.0, 0.0];
        let (step, j) = step_along(&q, &p, 1.0, &[0.0, 0.0], &[0.0, 1.0], -0.01).expect("a step");
        assert!(j < 1.0 && step.abs() >= 1.0, "{step} {j}");
        assert_eq!(j, q.cost(&[0.0, step]));
        assert!(step_along(&q, &p, 1.0, &[0.0, 0.0], &[1.0, 0.0], -0.01).is_none());
    }

    /// `1 + x^2 - eps y^2 + y^4` with `eps = 1e-6`: a degenerate saddle at 0, where the
    /// first step `a_0 = 0.01` is past the quartic's turn (`y^2 > eps`) and raises the
    /// cost on both sides; the halved step finds the fall (at `|y| < 1e-3`).
    struct Degenerate;

    impl Objective for Degenerate {
        type Solution = ();
        fn solution(&self, _p: &[f64]) {}
        fn dim(&self) -> usize {
            2
        }
        fn cost(&self, p: &[f64]) -> f64 {
            1.0 + p[0] * p[0] - 1e-6 * p[1] * p[1] + p[1].powi(4)
        }
        fn cost_and_gradient(&self, p: &[f64], g: &mut [f64]) -> f64 {
            g[0] = 2.0 * p[0];
            g[1] = -2e-6 * p[1] + 4.0 * p[1].powi(3);
            self.cost(p)
        }
    }

    #[test]
    fn a_degenerate_saddle_is_left_by_a_halved_step() {
        let d = Degenerate;
        let lambda = -2e-6;
        let first = (2.0 * FIRST_DECREASE / 2e-6f64).sqrt();
        assert!(d.cost(&[0.0, first]) > 1.0 && d.cost(&[0.0, -first]) > 1.0);
        let (step, j) = step_along(&d, &[0.0, 0.0], 1.0, &[0.0, 0.0], &[0.0, 1.0], lambda).expect("a halved step");
        assert!(
            j < 1.0 && step.abs() < 1e-3 && step.abs() >= first / 2f64.powi(HALVINGS as i32),
            "{step} {j}"
        );
        assert_eq!(j, d.cost(&[0.0, step]));
    }
}
