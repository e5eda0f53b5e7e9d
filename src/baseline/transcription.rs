//! # Direct transcription by Gauss-Newton SQP, with Clarabel
//!
//! **What it does.** Decision variables are every error state `e_k = x_k - x_e` and
//! every input `u_k`, k = 0..N, ordered `[e_0, u_0, e_1, u_1, ...]`; the zero-order-hold
//! dynamics `e_{k+1} = Ad e_k + Bd u_k` and `e_0 = x_0 - x_e` are linear equality
//! constraints. Each iteration builds one convex QP from the cost terms' residual
//! layer at the current iterate `z_bar` (simulated from the inputs, so it satisfies the
//! dynamics): per grid point, with `g_k` the weighted stage gradient and `G_k` the
//! weighted stage Gauss-Newton Hessian of every term ([`crate::cost::CostTerm::add_hessian`]
//! with [`Curvature::GaussNewton`]: `2 r_z' r_z` of the residual form `l = |r|^2`),
//!
//! ```text
//! J_h(z) ~ sum_k c_k l_k(z_bar_k) + g_k' (z_k - z_bar_k) + 1/2 (z_k - z_bar_k)' G_k (z_k - z_bar_k)
//! ```
//!
//! which is exact for the quadratic terms and the Gauss-Newton model of the others (the
//! rigidity residual `(xi_i - xi_j)' (dxi_i - dxi_j)`, the edge-length residual
//! `|xi_i - xi_j|^2 - d^2`, a user's term): exact value and gradient, Hessian without
//! the second-order residual term. The same layer gives DDP its stage data and the
//! Gauss-Newton method its products. Clarabel solves the QP; the step to its solution
//! is globalised by a backtracking line search on the true J_h (simulated from the
//! inputs, so iterates stay exactly feasible). Stops when the relative change of J_h is
//! below the tolerance.
//!
//! The QP is assembled directly in CSC (upper triangle of P, one fixed pattern for every
//! iteration); one Clarabel solver is built at the first iteration and later QPs only
//! replace P's values and q (`update_P`, `update_q`), so the symbolic structure of the
//! KKT system is reused. No dense KKT matrix is ever formed. The pattern of a stage
//! block is the union of the diagonal and of the terms' stage Hessians at a generic
//! point (all built-in terms are polynomials, so an entry that is nonzero anywhere is
//! nonzero there); should an iterate's Hessian still have an entry outside it (a
//! user's term that is zero at that point), the pattern grows and the solver is built
//! anew.
//!
//! For a plant's LQ cost (spec §8: Q, R, the cross weight N, S; no rigidity terms) the
//! QP is the problem itself and one iteration solves it; the variables are then the
//! deviations `e_k`, `u_k - u_e`.
//!
//! **Requirements.** Every cost term must have second-order information
//! ([`crate::cost::CostTerm::second_order`]); a term without it is refused by name.
//!
//! **Reference.** J. T. Betts, Practical Methods for Optimal Control Using Nonlinear
//! Programming, SIAM 2010 (direct transcription); J. Nocedal, S. J. Wright, Numerical
//! Optimization, ch. 10 and 18 (Gauss-Newton, SQP); crocoddyl's residual models
//! (`ResidualModelAbstract`, `CostModelResidual`) for the residual layer.

use super::{OpenLoopMethod, OpenLoopResult};
use crate::cost::{Curvature, Stage};
use crate::error::{Error, Result};
use crate::model::Discrete;
use crate::objective::{Objective, OpenLoop};
use crate::problem::Problem;
use crate::rollout::Rollout;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use std::time::Instant;

/// Settings of the SQP.
#[derive(Clone, Debug, PartialEq)]
pub struct TranscriptionSettings {
    /// Stop when `|J_k - J_{k-1}| <= tolerance |J_{k-1}|`.
    tolerance: f64,
    max_iter: u64,
    /// Keep the terms beyond the quadratic ones (rigidity, edge length); false = the
    /// pure LQ relaxation, one QP.
    rigidity: bool,
}

impl TranscriptionSettings {
    /// The relative cost-change tolerance, finite and > 0.
    pub fn with_tolerance(mut self, tolerance: f64) -> Result<Self> {
        self.tolerance = Error::positive("transcription", "tolerance", tolerance)?;
        Ok(self)
    }

    /// SQP iterations at most, >= 1.
    pub fn with_max_iter(mut self, max_iter: u64) -> Result<Self> {
        if max_iter == 0 {
            return Err(Error::invalid(
                "transcription",
                "max_iter",
                "expected at least 1 iteration, found 0",
            ));
        }
        self.max_iter = max_iter;
        Ok(self)
    }

    /// Keep the terms beyond the quadratic ones (true, the default) or transcribe the
    /// LQ relaxation alone (false).
    pub fn with_rigidity(mut self, rigidity: bool) -> Self {
        self.rigidity = rigidity;
        self
    }

    pub fn tolerance(&self) -> f64 {
        self.tolerance
    }

    pub fn max_iter(&self) -> u64 {
        self.max_iter
    }

    pub fn rigidity(&self) -> bool {
        self.rigidity
    }
}

impl Default for TranscriptionSettings {
    fn default() -> Self {
        TranscriptionSettings {
            tolerance: 1e-12,
            max_iter: 100,
            rigidity: true,
        }
    }
}

/// The transcribed problem of one start: sizes, pattern and data that do not change.
pub struct Transcription {
    nx: usize,
    nu: usize,
    steps: usize,
    plant: Discrete,
    x0: Vec<f64>,
    e0: Vec<f64>,
    /// The problem's cost, every term, and its quadratic part (the LQ relaxation).
    full: Rollout,
    quadratic: Rollout,
    /// P's pattern (upper triangle of every stage block).
    pattern: Pattern,
    a: CscMatrix<f64>,
    b: Vec<f64>,
}

/// The stored entries of P: one `nz x nz` upper-triangle mask shared by every grid
/// point, and the CSC arrays it gives over the horizon.
#[derive(Clone, Debug)]
struct Pattern {
    nz: usize,
    /// Column-major `nz x nz`; only `r <= c` is read.
    keep: Vec<bool>,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
}

impl Pattern {
    fn new(keep: Vec<bool>, nz: usize, steps: usize) -> Self {
        let mut colptr = vec![0];
        let mut rowval = Vec::new();
        for k in 0..=steps {
            let base = k * nz;
            for c in 0..nz {
                rowval.extend((0..=c).filter(|&r| keep[r + c * nz]).map(|r| base + r));
                colptr.push(rowval.len());
            }
        }
        Pattern { nz, keep, colptr, rowval }
    }
}

/// What [`Transcription::qp`] gives: P's values in pattern order, q and the constant
/// the QP omits (so that its value plus the constant is the model of J_h), or the
/// larger mask an entry outside the pattern asks for.
enum Qp {
    Model { pz: Vec<f64>, q: Vec<f64>, constant: f64 },
    Grow(Vec<bool>),
}

impl Transcription {
    /// The transcription of `scenario` from design start `start`.
    pub fn new(scenario: &Problem, start: usize) -> Result<Self> {
        if scenario.infinite {
            return Err(Error::invalid(
                &scenario.source,
                "time.horizon",
                "the transcription needs a finite horizon (horizon = T)",
            ));
        }
        let full = scenario.rollout()?;
        if let Some(name) = full.first_order_only() {
            return Err(Error::invalid(
                &scenario.source,
                format!("cost.{name}"),
                "the transcription needs a Gauss-Newton model of every cost term and this one has no second-order information; use --method shooting",
            ));
        }
        let quadratic = scenario.rollout_with(scenario.quadratic_costs())?;
        let x0 = scenario.start_at(start)?.clone();
        let (nx, nu, steps) = (scenario.nx(), scenario.nu(), scenario.steps());
        let plant = scenario.sampled().clone();
        let goal = scenario.goal_state();
        let e0: Vec<f64> = x0.iter().zip(&goal).map(|(a, b)| a - b).collect();

        // The stage pattern: the diagonal and every term's Hessian at a generic point
        // (fixed, so the pattern is the same from run to run).
        let nz = nx + nu;
        let xp: Vec<f64> = (0..nx).map(|i| goal[i] + (1.3 * i as f64 + 0.7).sin()).collect();
        let up: Vec<f64> = (0..nu).map(|j| (0.9 * j as f64 + 0.2).cos()).collect();
        let mut probe = vec![0.0; nz * nz];
        let mut terminal = vec![0.0; nx * nx];
        for entry in full.costs.entries() {
            match entry.stage {
                Stage::Running => entry.term.add_hessian(&xp, &up, Curvature::GaussNewton, 1.0, &mut probe),
                Stage::Terminal => entry.term.add_hessian(&xp, &[], Curvature::GaussNewton, 1.0, &mut terminal),
            }
        }
        let keep = (0..nz * nz)
            .map(|i| {
                let (r, c) = (i % nz, i / nz);
                r == c || probe[i] != 0.0 || (r < nx && c < nx && terminal[r + c * nx] != 0.0)
            })
            .collect();
        let pattern = Pattern::new(keep, nz, steps);

        // A: rows 0..nx: e_0 = e0; rows (k+1) nx..: e_{k+1} - Ad e_k - Bd u_k = 0.
        let m = nx * (steps + 1);
        let n = nz * (steps + 1);
        let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
        // The dynamics rows of step k+1 for column j of `block` (Ad or Bd), negated.
        let dynamics = |block: &crate::linalg::ColMat, j: usize, k: usize, rowval: &mut Vec<usize>, nzval: &mut Vec<f64>| {
            if k < steps {
                for i in 0..nx {
                    let v = block.get(i, j);
                    if v != 0.0 {
                        rowval.push((k + 1) * nx + i);
                        nzval.push(-v);
                    }
                }
            }
        };
        for k in 0..=steps {
            for j in 0..nx {
                rowval.push(k * nx + j);
                nzval.push(1.0);
                dynamics(&plant.ad, j, k, &mut rowval, &mut nzval);
                colptr.push(rowval.len());
            }
            for j in 0..nu {
                dynamics(&plant.bd, j, k, &mut rowval, &mut nzval);
                colptr.push(rowval.len());
            }
        }
        let a = CscMatrix::new(m, n, colptr, rowval, nzval);
        let mut b = vec![0.0; m];
        b[..nx].copy_from_slice(&e0);
        Ok(Transcription {
            nx,
            nu,
            steps,
            plant,
            x0,
            e0,
            full,
            quadratic,
            pattern,
            a,
            b,
        })
    }

    /// Number of decision variables.
    pub fn variables(&self) -> usize {
        (self.nx + self.nu) * (self.steps + 1)
    }

    /// Number of stored entries of P's upper triangle.
    pub fn p_entries(&self) -> usize {
        self.pattern.rowval.len()
    }

    /// The Gauss-Newton QP at the inputs `u` (`nu x (steps+1)`, the states simulated
    /// from the start): `P = blockdiag(G_k)`, `q_k = g_k - G_k z_bar_k` and the constant
    /// `J_h(z_bar) + sum_k (1/2 z_bar_k' G_k z_bar_k - g_k' z_bar_k)`; `full = false`
    /// keeps the quadratic terms only.
    fn qp(&self, u: &[f64], full: bool, pattern: &Pattern) -> Qp {
        let rollout = if full { &self.full } else { &self.quadratic };
        let (nx, nz) = (self.nx, self.nx + self.nu);
        let mut ws = rollout.workspace();
        let mut buffers = rollout.stage_buffers();
        let mut constant = rollout.open_loop_stages(u, &self.x0, &mut ws).total;
        let (e, (gx, gu)) = (ws.errors(), ws.stage_gradients());
        let mut pz = vec![0.0; pattern.rowval.len()];
        let mut q = vec![0.0; self.variables()];
        let mut h = vec![0.0; nz * nz];
        let (mut z, mut g, mut hz) = (vec![0.0; nz], vec![0.0; nz], vec![0.0; nz]);
        let mut grown: Option<Vec<bool>> = None;
        for k in 0..=self.steps {
            rollout.stage_hessian(k, &ws, Curvature::GaussNewton, &mut buffers, &mut h);
            z[..nx].copy_from_slice(&e[k * nx..(k + 1) * nx]);
            z[nx..].copy_from_slice(&u[k * self.nu..(k + 1) * self.nu]);
            g[..nx].copy_from_slice(&gx[k * nx..(k + 1) * nx]);
            g[nx..].copy_from_slice(&gu[k * self.nu..(k + 1) * self.nu]);
            hz.fill(0.0);
            for (c, col) in h.chunks_exact(nz).enumerate() {
                hz.iter_mut().zip(col).for_each(|(a, hv)| *a += hv * z[c]);
            }
            for i in 0..nz {
                q[k * nz + i] = g[i] - hz[i];
                constant += 0.5 * z[i] * hz[i] - g[i] * z[i];
            }
            let base = k * nz;
            for c in 0..nz {
                let col = base + c;
                for idx in pattern.colptr[col]..pattern.colptr[col + 1] {
                    pz[idx] = h[(pattern.rowval[idx] - base) + c * nz];
                }
                for r in 0..=c {
                    if h[r + c * nz] != 0.0 && !pattern.keep[r + c * nz] {
                        grown.get_or_insert_with(|| pattern.keep.clone())[r + c * nz] = true;
                    }
                }
            }
        }
        match grown {
            Some(keep) => Qp::Grow(keep),
            None => Qp::Model { pz, q, constant },
        }
    }

    /// [`Transcription::qp`] on `pattern`, grown (and `solver` dropped) until it holds
    /// every entry: P's values, q and the constant.
    fn model(&self, u: &[f64], full: bool, pattern: &mut Pattern, solver: &mut Option<DefaultSolver<f64>>) -> (Vec<f64>, Vec<f64>, f64) {
        loop {
            match self.qp(u, full, pattern) {
                Qp::Model { pz, q, constant } => return (pz, q, constant),
                Qp::Grow(keep) => {
                    *pattern = Pattern::new(keep, pattern.nz, self.steps);
                    *solver = None;
                }
            }
        }
    }

    fn settings() -> DefaultSettings<f64> {
        DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .tol_feas(1e-11)
            .tol_gap_abs(1e-11)
            .tol_gap_rel(1e-11)
            .max_iter(200)
            // P's entries are O(h * weights) (~1e-4 on IV-C); Clarabel's default static
            // regularisation 1e-8 is then large enough to cost many iterative-refinement
            // sweeps. Measured on IV-C (`trajbench openloop problems/paper-openloop.toml`):
            // 1e-8: 5.0 s, 1e-10: 2.0 s, 1e-11: 1.6 s, same J to 1e-14.
            .static_regularization_constant(1e-11)
            .build()
            .expect("constant Clarabel settings are valid")
    }

    fn solver(&self, pattern: &Pattern, pz: Vec<f64>, q: &[f64]) -> Result<DefaultSolver<f64>> {
        let p = CscMatrix::new(
            self.variables(),
            self.variables(),
            pattern.colptr.clone(),
            pattern.rowval.clone(),
            pz,
        );
        let cones = [SupportedConeT::ZeroConeT(self.b.len())];
        DefaultSolver::new(&p, q, &self.a, &self.b, &cones, Self::settings()).map_err(|e| Error::Solver(format!("Clarabel setup: {e}")))
    }

    /// Splits a Clarabel solution into inputs (`nu x (steps+1)`) and states; returns the
    /// largest dynamics residual of the QP's own states.
    fn split(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>, f64) {
        let (nx, nu, block) = (self.nx, self.nu, self.nx + self.nu);
        let mut u = vec![0.0; nu * (self.steps + 1)];
        let mut e = vec![0.0; nx * (self.steps + 1)];
        for k in 0..=self.steps {
            e[k * nx..(k + 1) * nx].copy_from_slice(&x[k * block..k * block + nx]);
            u[k * nu..(k + 1) * nu].copy_from_slice(&x[k * block + nx..(k + 1) * block]);
        }
        let mut worst = e.iter().zip(&self.e0).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        for k in 0..self.steps {
            for i in 0..nx {
                let mut v = e[(k + 1) * nx + i];
                for j in 0..nx {
                    v -= self.plant.ad.get(i, j) * e[k * nx + j];
                }
                for j in 0..nu {
                    v -= self.plant.bd.get(i, j) * u[k * nu + j];
                }
                worst = worst.max(v.abs());
            }
        }
        (u, e, worst)
    }

    /// Solves the pure LQ relaxation (the quadratic terms only): one QP. Returns the
    /// inputs and the QP's optimal value plus the constant it omits, which is J_h of
    /// the LQ problem.
    pub fn lq_relaxation(&self) -> Result<(Vec<f64>, f64)> {
        let zero = vec![0.0; self.nu * (self.steps + 1)];
        let (mut pattern, mut none) = (self.pattern.clone(), None);
        let (pz, q, constant) = self.model(&zero, false, &mut pattern, &mut none);
        let mut solver = self.solver(&pattern, pz, &q)?;
        solver.solve();
        check(solver.solution.status, 0)?;
        let (u, _, _) = self.split(&solver.solution.x);
        Ok((u, solver.solution.obj_val + constant))
    }

    /// The Gauss-Newton QP at zero inputs (the start formation at rest for a team),
    /// solved once: the convexification used as a warm start.
    pub fn gauss_newton_relaxation(&self) -> Result<Vec<f64>> {
        let zero = vec![0.0; self.nu * (self.steps + 1)];
        let (mut pattern, mut none) = (self.pattern.clone(), None);
        let (pz, q, _) = self.model(&zero, true, &mut pattern, &mut none);
        let mut solver = self.solver(&pattern, pz, &q)?;
        solver.solve();
        check(solver.solution.status, 0)?;
        Ok(self.split(&solver.solution.x).0)
    }
}

fn check(status: SolverStatus, iteration: u64) -> Result<()> {
    match status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(()),
        other => Err(Error::Solver(format!("Clarabel returned {other:?} at SQP iteration {iteration}"))),
    }
}

/// Runs the SQP from the inputs `initial` on `objective` (the same start as `t`).
pub fn transcription(
    t: &Transcription,
    objective: &OpenLoop,
    initial: Vec<f64>,
    settings: &TranscriptionSettings,
) -> Result<OpenLoopResult> {
    let started = Instant::now();
    let mut u = initial;
    let mut cost = objective.cost(&u);
    let mut evaluations = 1;
    let mut log = vec![(0, cost, started.elapsed().as_secs_f64())];
    let mut solver: Option<DefaultSolver<f64>> = None;
    let mut pattern = t.pattern.clone();
    let mut violation = 0.0;
    let mut termination = format!("max_iterations ({})", settings.max_iter);
    let mut iterations = 0;
    for it in 1..=settings.max_iter {
        let (pz, q, _) = t.model(&u, settings.rigidity, &mut pattern, &mut solver);
        let s = match solver.as_mut() {
            Some(s) => {
                s.update_P(&pz).map_err(|e| Error::Solver(format!("Clarabel update_P: {e:?}")))?;
                s.update_q(&q).map_err(|e| Error::Solver(format!("Clarabel update_q: {e:?}")))?;
                s
            }
            None => solver.insert(t.solver(&pattern, pz, &q)?),
        };
        s.solve();
        if let Err(e) = check(s.solution.status, it) {
            // Keep what was computed: the last accepted inputs stand.
            termination = format!("qp_failed ({e})");
            break;
        }
        let (u_qp, _, viol) = t.split(&s.solution.x);
        violation = viol;
        // Backtracking on the true cost along the step to the QP solution.
        let du: Vec<f64> = u_qp.iter().zip(&u).map(|(a, b)| a - b).collect();
        let mut alpha = 1.0;
        let mut accepted = None;
        for _ in 0..30 {
            let trial: Vec<f64> = u.iter().zip(&du).map(|(a, d)| a + alpha * d).collect();
            let c = objective.cost(&trial);
            evaluations += 1;
            if c < cost {
                accepted = Some((trial, c));
                break;
            }
            alpha *= 0.5;
        }
        iterations = it;
        let Some((trial, c)) = accepted else {
            termination = "no_decrease (the Gauss-Newton step does not lower J_h: converged to round-off)".into();
            break;
        };
        let previous = cost;
        u = trial;
        cost = c;
        log.push((it, cost, started.elapsed().as_secs_f64()));
        if (previous - cost).abs() <= settings.tolerance * previous.abs() {
            termination = "cost_change".into();
            break;
        }
    }
    let sol = objective.solution(&u);
    Ok(OpenLoopResult {
        method: OpenLoopMethod::Transcription,
        inputs: sol.inputs,
        states: sol.states,
        cost: sol.evaluation.total,
        parts: sol.evaluation.parts,
        iterations,
        evaluations,
        seconds: started.elapsed().as_secs_f64(),
        termination,
        max_dynamics_violation: violation,
        log,
        policy: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The settings' builders refuse what the SQP cannot run with, naming the field.
    #[test]
    fn settings_builders_refuse_bad_values() {
        let d = TranscriptionSettings::default();
        for bad in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
            let e = d.clone().with_tolerance(bad).unwrap_err().to_string();
            assert!(e.contains("tolerance") && e.contains("finite number > 0"), "{e}");
        }
        let e = d.clone().with_max_iter(0).unwrap_err().to_string();
        assert!(e.contains("max_iter"), "{e}");
        let st = d.with_tolerance(1e-9).unwrap().with_max_iter(7).unwrap().with_rigidity(false);
        assert_eq!((st.tolerance(), st.max_iter(), st.rigidity()), (1e-9, 7, false));
    }

    /// A pattern that misses entries grows to hold them (the solver is rebuilt) and the
    /// SQP ends where it does on the full pattern.
    #[test]
    fn a_pattern_missing_entries_grows_and_gives_the_same_optimum() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-openloop.toml");
        let s = Problem::load(path).unwrap().with_step(0.1).unwrap();
        let ol = s.open_loop(0).unwrap();
        let full = Transcription::new(&s, 0).unwrap();
        let mut diagonal = Transcription::new(&s, 0).unwrap();
        let nz = diagonal.nx + diagonal.nu;
        let keep = (0..nz * nz).map(|i| i % nz == i / nz).collect();
        diagonal.pattern = Pattern::new(keep, nz, diagonal.steps);
        assert!(diagonal.p_entries() < full.p_entries());
        let zero = vec![0.0; ol.dim()];
        assert!(matches!(diagonal.qp(&zero, true, &diagonal.pattern), Qp::Grow(_)));
        let st = TranscriptionSettings::default();
        let (a, b) = (
            transcription(&full, &ol, zero.clone(), &st).unwrap(),
            transcription(&diagonal, &ol, zero, &st).unwrap(),
        );
        assert_eq!(a.iterations, b.iterations);
        assert!(((a.cost - b.cost) / a.cost).abs() < 1e-13, "{} vs {}", a.cost, b.cost);
    }
}
