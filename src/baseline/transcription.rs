//! # Direct transcription by Gauss-Newton SQP, with Clarabel
//!
//! **What it does.** Decision variables are every error state `e_k = x_k - x_e` and
//! every input `u_k`, k = 0..N, ordered `[e_0, u_0, e_1, u_1, ...]`; the zero-order-hold
//! dynamics `e_{k+1} = Ad e_k + Bd u_k` and `e_0 = x_0 - x_e` are linear equality
//! constraints. Each iteration builds one convex QP: the quadratic terms of J_h
//! exactly, and each rigidity residual `r(x) = (xi_i - xi_j)^T (dxi_i - dxi_j)`
//! linearised at the current iterate, `(q r)^2 ~ q^2 (r + J (e - e_bar))^2` (the
//! Gauss-Newton model: exact value and gradient, Hessian without the second-order
//! residual term). Clarabel solves it; the step to its solution is globalised by a
//! backtracking line search on the true J_h (simulated from the inputs, so iterates
//! stay exactly feasible). Stops when the relative change of J_h is below the tolerance.
//!
//! The QP is assembled directly in CSC (upper triangle of P, one fixed pattern for every
//! iteration); one Clarabel solver is built at the first iteration and later QPs only
//! replace P's values and q (`update_P`, `update_q`), so the symbolic structure of the
//! KKT system is reused. No dense KKT matrix is ever formed.
//!
//! For a plant's LQ cost (spec §8: Q, R, the cross weight N, S; no rigidity terms) the
//! QP is the problem itself and one iteration solves it; the variables are then the
//! deviations `e_k`, `u_k - u_e`.
//!
//! **Requirements.** The problem's cost must be the spec's: quadratic state, input,
//! cross and terminal weights and (teams) the rigidity penalty. Other terms (edge
//! length, user terms) have no Gauss-Newton model here and are refused with an error.
//!
//! **Reference.** J. T. Betts, Practical Methods for Optimal Control Using Nonlinear
//! Programming, SIAM 2010 (direct transcription); J. Nocedal, S. J. Wright, Numerical
//! Optimization, ch. 10 and 18 (Gauss-Newton, SQP).

use super::{OpenLoopMethod, OpenLoopResult};
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::model::{Discrete, StateLayout};
use crate::objective::{Objective, OpenLoop};
use crate::problem::Problem;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use std::time::Instant;

/// Settings of the SQP.
#[derive(Clone, Debug, PartialEq)]
pub struct TranscriptionSettings {
    /// Stop when `|J_k - J_{k-1}| <= tolerance |J_{k-1}|`.
    pub tolerance: f64,
    pub max_iter: u64,
    /// Keep the rigidity terms (false = the pure LQ relaxation, one QP).
    pub rigidity: bool,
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
    /// The team's state layout, edges and squared rigidity weights (none for a plant).
    rigidity: Option<(StateLayout, Vec<(usize, usize)>, Vec<f64>)>,
    goal: Vec<f64>,
    e0: Vec<f64>,
    state: ColMat,
    input: ColMat,
    /// N (`nx x nu`), zero when the problem has none.
    cross: ColMat,
    terminal: ColMat,
    /// Quadrature weights `h w_k`.
    weights: Vec<f64>,
    /// CSC pattern of P's upper triangle and of A.
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    a: CscMatrix<f64>,
    b: Vec<f64>,
}

impl Transcription {
    /// The transcription of `scenario` from design start `start`.
    pub fn new(scenario: &Problem, start: usize) -> Result<Self> {
        if scenario.team.as_ref().is_some_and(|t| t.edge_length.is_some()) {
            return Err(Error::invalid(
                &scenario.source,
                "cost.edge_length",
                "the transcription has a Gauss-Newton model only for the quadratic and rigidity terms; use --method shooting",
            ));
        }
        if scenario.infinite {
            return Err(Error::invalid(
                &scenario.source,
                "time.horizon",
                "the transcription needs a finite horizon (horizon = T)",
            ));
        }
        let x0 = scenario.start_at(start)?;
        let (nx, nu, steps) = (scenario.nx(), scenario.nu(), scenario.steps());
        let plant = scenario.sampled().clone();
        let goal = scenario.goal_state();
        let e0: Vec<f64> = x0.iter().zip(&goal).map(|(a, b)| a - b).collect();
        let w = &scenario.weights;
        let (state, input, terminal) = (w.state.to_dense(), w.input.to_dense(), w.terminal.to_dense());
        let cross = w.cross.clone().unwrap_or_else(|| ColMat::zeros(nx, nu));
        let h = scenario.step;
        let weights = crate::rollout::trapezoid_weights(steps, h);
        let rigidity = scenario.team.as_ref().map(|t| {
            (
                t.team.layout(),
                t.formation.edges.clone(),
                t.rigidity.iter().map(|q| q * q).collect::<Vec<f64>>(),
            )
        });

        // Pattern of one state block: Q, S, every edge's (positions, velocities) block, the diagonal.
        let mut mask = vec![false; nx * nx];
        for i in 0..nx {
            for j in 0..nx {
                mask[i + j * nx] = i == j || state.get(i, j) != 0.0 || terminal.get(i, j) != 0.0;
            }
        }
        if let Some((layout, edges, _)) = &rigidity {
            for &(i, j) in edges {
                let idx: Vec<usize> = [layout.position(i), layout.position(j), layout.velocity(i), layout.velocity(j)]
                    .iter()
                    .flat_map(|&o| o..o + layout.dim)
                    .collect();
                for &a in &idx {
                    for &b in &idx {
                        mask[a + b * nx] = true;
                    }
                }
            }
        }
        let block = nx + nu;
        let n = block * (steps + 1);
        let mut p_colptr = vec![0];
        let mut p_rowval = Vec::new();
        for k in 0..=steps {
            let base = k * block;
            for c in 0..block {
                for r in 0..=c {
                    let keep = if c < nx {
                        mask[r + c * nx]
                    } else if r < nx {
                        cross.get(r, c - nx) != 0.0
                    } else {
                        r == c || input.get(r - nx, c - nx) != 0.0
                    };
                    if keep {
                        p_rowval.push(base + r);
                    }
                }
                p_colptr.push(p_rowval.len());
            }
        }
        // A: rows 0..nx: e_0 = e0; rows (k+1) nx..: e_{k+1} - Ad e_k - Bd u_k = 0.
        let m = nx * (steps + 1);
        let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
        // The dynamics rows of step k+1 for column j of `block` (Ad or Bd), negated.
        let dynamics = |block: &ColMat, j: usize, k: usize, rowval: &mut Vec<usize>, nzval: &mut Vec<f64>| {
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
            rigidity,
            goal,
            e0,
            state,
            input,
            cross,
            terminal,
            weights,
            p_colptr,
            p_rowval,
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
        self.p_rowval.len()
    }

    /// P (values in pattern order) and q of the Gauss-Newton QP at the states `e`
    /// (`nx x (steps+1)`); `rigidity = false` drops the biquadratic terms.
    fn qp(&self, e: &[f64], rigidity: bool) -> (Vec<f64>, Vec<f64>) {
        let (nx, block) = (self.nx, self.nx + self.nu);
        let mut pz = vec![0.0; self.p_rowval.len()];
        let mut q = vec![0.0; self.variables()];
        let mut hk = vec![0.0; nx * nx];
        let mut jac = vec![0.0; nx];
        for k in 0..=self.steps {
            let w = self.weights[k];
            let ek = &e[k * nx..(k + 1) * nx];
            for (h, s) in hk.iter_mut().zip(&self.state.data) {
                *h = 2.0 * w * s;
            }
            if k == self.steps {
                for (h, s) in hk.iter_mut().zip(&self.terminal.data) {
                    *h += 2.0 * s;
                }
            }
            if let (true, Some((layout, edges, q2s))) = (rigidity, &self.rigidity) {
                let dim = layout.dim;
                for (&(i, j), &q2) in edges.iter().zip(q2s) {
                    let (pi, pj, vi, vj) = (layout.position(i), layout.position(j), layout.velocity(i), layout.velocity(j));
                    jac.fill(0.0);
                    let mut r = 0.0;
                    for c in 0..dim {
                        let dp = (ek[pi + c] + self.goal[pi + c]) - (ek[pj + c] + self.goal[pj + c]);
                        let dv = (ek[vi + c] + self.goal[vi + c]) - (ek[vj + c] + self.goal[vj + c]);
                        r += dp * dv;
                        jac[pi + c] += dv;
                        jac[pj + c] -= dv;
                        jac[vi + c] += dp;
                        jac[vj + c] -= dp;
                    }
                    // Model q2 (J e + c)^2 with c = r - J e_bar: Hessian 2 w q2 J^T J, linear 2 w q2 c J.
                    let jdot: f64 = jac.iter().zip(ek).map(|(a, b)| a * b).sum();
                    let c0 = r - jdot;
                    let nzs: Vec<usize> = (0..nx).filter(|&t| jac[t] != 0.0).collect();
                    for &a in &nzs {
                        q[k * block + a] += 2.0 * w * q2 * c0 * jac[a];
                        for &b in &nzs {
                            hk[a + b * nx] += 2.0 * w * q2 * jac[a] * jac[b];
                        }
                    }
                }
            }
            // Scatter the block into P's pattern (columns of this step).
            let base = k * block;
            for c in 0..block {
                let col = base + c;
                for idx in self.p_colptr[col]..self.p_colptr[col + 1] {
                    let r = self.p_rowval[idx] - base;
                    pz[idx] = if c < nx {
                        hk[r + c * nx]
                    } else if r < nx {
                        2.0 * w * self.cross.get(r, c - nx)
                    } else {
                        2.0 * w * self.input.get(r - nx, c - nx)
                    };
                }
            }
        }
        (pz, q)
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

    fn solver(&self, pz: Vec<f64>, q: &[f64]) -> Result<DefaultSolver<f64>> {
        let p = CscMatrix::new(self.variables(), self.variables(), self.p_colptr.clone(), self.p_rowval.clone(), pz);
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

    /// Solves the pure LQ relaxation (no rigidity terms): one QP. Returns the inputs,
    /// the QP's optimal value plus the constant it omits (so it equals J_h of the LQ
    /// problem) and Clarabel's status.
    pub fn lq_relaxation(&self) -> Result<(Vec<f64>, f64)> {
        let e_bar = vec![0.0; self.nx * (self.steps + 1)];
        let (pz, q) = self.qp(&e_bar, false);
        let mut solver = self.solver(pz, &q)?;
        solver.solve();
        check(solver.solution.status, 0)?;
        let (u, _, _) = self.split(&solver.solution.x);
        Ok((u, solver.solution.obj_val))
    }

    /// The Gauss-Newton QP at the start formation at rest (inputs zero), solved once:
    /// the convexification used as a warm start.
    pub fn gauss_newton_relaxation(&self, objective: &OpenLoop) -> Result<Vec<f64>> {
        let zero = vec![0.0; self.nu * (self.steps + 1)];
        let e_bar = self.states_of(objective, &zero);
        let (pz, q) = self.qp(&e_bar, true);
        let mut solver = self.solver(pz, &q)?;
        solver.solve();
        check(solver.solution.status, 0)?;
        Ok(self.split(&solver.solution.x).0)
    }

    fn states_of(&self, objective: &OpenLoop, u: &[f64]) -> Vec<f64> {
        let x = objective.rollout().open_loop_states(u, objective.start());
        let mut e = x.data;
        for col in e.chunks_exact_mut(self.nx) {
            for (v, g) in col.iter_mut().zip(&self.goal) {
                *v -= g;
            }
        }
        e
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
    let mut violation = 0.0;
    let mut termination = format!("max_iterations ({})", settings.max_iter);
    let mut iterations = 0;
    for it in 1..=settings.max_iter {
        let e_bar = t.states_of(objective, &u);
        let (pz, q) = t.qp(&e_bar, settings.rigidity);
        let s = match solver.as_mut() {
            Some(s) => {
                s.update_P(&pz).map_err(|e| Error::Solver(format!("Clarabel update_P: {e:?}")))?;
                s.update_q(&q).map_err(|e| Error::Solver(format!("Clarabel update_q: {e:?}")))?;
                s
            }
            None => solver.insert(t.solver(pz, &q)?),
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
