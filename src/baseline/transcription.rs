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
//! **A plant given as a [`Dynamics`]** ([`Transcription::through`],
//! [`transcription_through`]: a nonlinear plant). Iterating on the inputs alone, with
//! the states simulated from them, fails there when the plant is unstable: the QP's
//! states follow the plant's linearisation, the simulated ones drift away from them
//! exponentially, and the line search takes ever smaller steps (the upright pendulum:
//! J = 227 after 100 iterations against the optimum 58.59). So the iterates are the
//! states and inputs `z = (e, v)` together, which need not satisfy the dynamics, as in
//! SQP proper (Nocedal and Wright, ch. 18). At the iterate `z_bar`, with step k's
//! Jacobians `F_x`, `F_u` and prediction `f_k = F(x_bar_k, u_bar_k) - x_e`, the QP's
//! constraints are the linearised dynamics
//!
//! ```text
//! e_0 = e0,   e_{k+1} - F_x e_k - F_u v_k = f_k - F_x e_bar_k - F_u v_bar_k
//! ```
//!
//! (A stores every entry of the Jacobian blocks, zeros included, one fixed pattern;
//! each iteration replaces its values and b, `update_A`, `update_b`), its objective the
//! same Gauss-Newton model at `z_bar` (the stage data of the given trajectory,
//! [`crate::rollout::Rollout::stages_at`]). The step `p` to its solution is globalised
//! on the exact penalty `phi(z) = J_h(z) + mu c(z)`, `c(z) = |e_0 - e0|_1 + sum_k
//! |e_{k+1} - F(x_k, u_k) + x_e|_1`, with `mu >= 2 |y|_inf` (`y` the QP's multipliers,
//! `mu` never decreased): backtracking until `phi(z_bar + alpha p) <= phi(z_bar) + 1e-4
//! alpha D`, `D = g'p - mu c(z_bar)` (the penalty's directional derivative along a step
//! that satisfies the linearised constraints). It stops when the relative change of
//! `phi` is below the tolerance with the dynamics met to [`DEFECT_TOLERANCE`]. The
//! result's states are simulated from its inputs through the plant, as everywhere, and
//! `max_dynamics_violation` is the defect of the iterate's own states. Started from
//! states simulated from the initial inputs (feasible), on an LTI plant every QP step
//! is feasible and the iteration is the one above.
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
use crate::model::Dynamics;
use crate::objective::{NonlinearOpenLoop, Objective, OpenLoop};
use crate::problem::Problem;
use crate::rollout::{Linearisation, Rollout};
use crate::solvers::StopToken;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use std::sync::Arc;
use std::time::Instant;

/// The SQP's iteration limit unless told otherwise (`openloop`'s, compare's). A linear
/// plant's SQP ends in about ten (IV-C: 9); a nonlinear plant's can need hundreds (the
/// cart-pole's start 0 from the relaxation: 234, where 100, the limit before, stopped
/// it at J = 73.24 with its dynamics violated by 2.5e-3, against the optimum 1.4599).
pub const TRANSCRIPTION_MAX_ITER: u64 = 1000;

/// Settings of the SQP.
#[derive(Clone, Debug, PartialEq)]
pub struct TranscriptionSettings {
    /// Stop when `|J_k - J_{k-1}| <= tolerance |J_{k-1}|`.
    tolerance: f64,
    max_iter: u64,
    /// Keep the terms beyond the quadratic ones (rigidity, edge length); false = the
    /// pure LQ relaxation, one QP.
    rigidity: bool,
    /// The stop request the run watches (before each SQP iteration).
    stop: StopToken,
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

    /// The stop request the run watches: once it is set, the SQP ends before its next
    /// iteration with termination `interrupted`, keeping the inputs it has. Default: the
    /// process's token ([`StopToken::process`]).
    pub fn with_stop(mut self, stop: StopToken) -> Self {
        self.stop = stop;
        self
    }

    pub fn stop(&self) -> &StopToken {
        &self.stop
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
    /// Relative 1e-12, at most [`TRANSCRIPTION_MAX_ITER`] iterations, every term.
    fn default() -> Self {
        TranscriptionSettings {
            tolerance: 1e-12,
            max_iter: TRANSCRIPTION_MAX_ITER,
            rigidity: true,
            stop: StopToken::process(),
        }
    }
}

/// The largest defect `|e_{k+1} - F(x_k, u_k) + x_e|_inf` (relative to `max(1,
/// |e|_inf)`) at which [`transcription_through`] may stop: a few hundred ulps of the
/// states.
pub const DEFECT_TOLERANCE: f64 = 1e-10;

/// The transcribed problem of one start: sizes, pattern and data that do not change.
pub struct Transcription {
    nx: usize,
    nu: usize,
    steps: usize,
    plant: Discrete,
    /// A plant given as a [`Dynamics`] ([`Transcription::through`]).
    through: Option<Arc<dyn Dynamics>>,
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
        Self::build(scenario, start, None)
    }

    /// The transcription of `scenario`'s cost, grid and design start `start` on the
    /// plant `dynamics` (a nonlinear plant, the module docs), in place of the problem's
    /// `[plant]`, which gives the sizes and the grid step
    /// ([`Rollout::check_dynamics`]). Run it with [`transcription_through`].
    pub fn through(scenario: &Problem, start: usize, dynamics: Arc<dyn Dynamics>) -> Result<Self> {
        scenario.rollout()?.check_dynamics(dynamics.as_ref())?;
        // Memory, before anything of the horizon's size is allocated: the QP, and the
        // iterate's Jacobians and trajectories beside the rollout's workspace.
        let (nx, nu, steps) = (scenario.nx(), scenario.nu(), scenario.steps());
        crate::memory::rollout_estimate(nx, nu, steps, 1)
            .add(
                "the transcription's QP (KKT matrix and its factors)",
                crate::memory::transcription_bytes(nx, nu, steps),
            )
            .add(
                "the steps' Jacobians and the iterates",
                8.0 * (nx * (nx + nu) + 6 * (nx + nu)) as f64 * (steps + 1) as f64,
            )
            .check(
                crate::memory::available_bytes(),
                "use fewer grid points (a larger [time] step or a shorter horizon), or ddp_through",
            )?;
        Self::build(scenario, start, Some(dynamics))
    }

    fn build(scenario: &Problem, start: usize, through: Option<Arc<dyn Dynamics>>) -> Result<Self> {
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

        // A: rows 0..nx: e_0 = e0; rows (k+1) nx..: e_{k+1} - Ad e_k - Bd u_k = 0 (for
        // a plant given as a Dynamics every entry of the blocks is stored: their values
        // are each iterate's Jacobians).
        let m = nx * (steps + 1);
        let n = nz * (steps + 1);
        let dense = through.is_some();
        let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
        // The dynamics rows of step k+1 for column j of `block` (Ad or Bd), negated.
        let dynamics = |block: &crate::linalg::ColMat, j: usize, k: usize, rowval: &mut Vec<usize>, nzval: &mut Vec<f64>| {
            if k < steps {
                for i in 0..nx {
                    let v = block.get(i, j);
                    if v != 0.0 || dense {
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
            through,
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
        let mut ws = rollout.workspace();
        let constant = rollout.open_loop_stages(u, &self.x0, &mut ws).total;
        self.stage_qp(rollout, &ws, u, constant, pattern)
    }

    /// The Gauss-Newton QP's objective at the trajectory `ws` holds (errors, the input
    /// deviations `u` and their stage gradients, cost `cost`): see [`Transcription::qp`].
    fn stage_qp(&self, rollout: &Rollout, ws: &crate::rollout::Workspace, u: &[f64], mut constant: f64, pattern: &Pattern) -> Qp {
        let (nx, nz) = (self.nx, self.nx + self.nu);
        let mut buffers = rollout.stage_buffers();
        let (e, (gx, gu)) = (ws.errors(), ws.stage_gradients());
        let mut pz = vec![0.0; pattern.rowval.len()];
        let mut q = vec![0.0; self.variables()];
        let mut h = vec![0.0; nz * nz];
        let (mut z, mut g, mut hz) = (vec![0.0; nz], vec![0.0; nz], vec![0.0; nz]);
        let mut grown: Option<Vec<bool>> = None;
        for k in 0..=self.steps {
            rollout.stage_hessian(k, ws, Curvature::GaussNewton, &mut buffers, &mut h);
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
        self.solver_with(pattern, pz, q, &self.a, &self.b)
    }

    /// [`Transcription::solver`] with the constraints `a x = b` (A's pattern).
    fn solver_with(&self, pattern: &Pattern, pz: Vec<f64>, q: &[f64], a: &CscMatrix<f64>, b: &[f64]) -> Result<DefaultSolver<f64>> {
        let p = CscMatrix::new(
            self.variables(),
            self.variables(),
            pattern.colptr.clone(),
            pattern.rowval.clone(),
            pz,
        );
        let cones = [SupportedConeT::ZeroConeT(b.len())];
        DefaultSolver::new(&p, q, a, b, &cones, Self::settings()).map_err(|e| Error::Solver(format!("Clarabel setup: {e}")))
    }

    /// A's values (its CSC order) and b of the linearised dynamics at the iterate `e`,
    /// `v`, step k's Jacobians in `lin` and prediction in column k of `next` (the module
    /// docs): state column j of step k holds `1` at row `k nx + j`, then `-F_x[:, j]`
    /// at rows `(k+1) nx..` (`k < steps`); its input columns `-F_u[:, j]`.
    fn linearised(&self, lin: &Linearisation, e: &[f64], v: &[f64], next: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (nx, nu) = (self.nx, self.nu);
        let mut a = Vec::with_capacity(self.a.nzval.len());
        let mut b = vec![0.0; self.b.len()];
        b[..nx].copy_from_slice(&self.e0);
        for k in 0..=self.steps {
            let last = k == self.steps;
            for j in 0..nx {
                a.push(1.0);
                if !last {
                    a.extend(lin.state_jacobian(k)[j * nx..(j + 1) * nx].iter().map(|x| -x));
                }
            }
            if !last {
                for j in 0..nu {
                    a.extend(lin.input_jacobian(k)[j * nx..(j + 1) * nx].iter().map(|x| -x));
                }
                let row = &mut b[(k + 1) * nx..(k + 2) * nx];
                row.copy_from_slice(&next[k * nx..(k + 1) * nx]);
                crate::linalg::matvec_add(row, lin.state_jacobian(k), &e[k * nx..(k + 1) * nx], -1.0);
                crate::linalg::matvec_add(row, lin.input_jacobian(k), &v[k * nu..(k + 1) * nu], -1.0);
            }
        }
        assert_eq!(a.len(), self.a.nzval.len(), "A's dense pattern");
        (a, b)
    }

    /// The dynamics' defects of the iterate `e` with the predictions `next`: `|e_0 -
    /// e0|_1 + sum_k |e_{k+1} - next_k|_1`, and the largest one.
    fn defects(&self, e: &[f64], next: &[f64]) -> (f64, f64) {
        let nx = self.nx;
        let first = e[..nx].iter().zip(&self.e0).map(|(a, b)| a - b);
        let rest = e[nx..].iter().zip(next).map(|(a, b)| a - b);
        first
            .chain(rest)
            .fold((0.0, 0.0), |(sum, max): (f64, f64), d| (sum + d.abs(), max.max(d.abs())))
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

/// The refusal of an objective in Riccati coordinates: the SQP's variables are the
/// inputs and states themselves.
const IN_INPUTS: (&str, &str) = (
    "transcription",
    "the transcription takes the inputs themselves (`inputs`), not Riccati coordinates",
);

/// Runs the SQP from the inputs `initial` on `objective` (the same start as `t`).
pub fn transcription(
    t: &Transcription,
    objective: &OpenLoop,
    initial: Vec<f64>,
    settings: &TranscriptionSettings,
) -> Result<OpenLoopResult> {
    if objective.coordinates().is_some() {
        return Err(Error::invalid(IN_INPUTS.0, "coordinates", IN_INPUTS.1));
    }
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
        if settings.stop.requested() {
            termination = "interrupted".into();
            break;
        }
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
        rounding: objective.rounding_sensitivity(&u),
        log,
        policy: None,
    })
}

/// Runs the SQP of a plant given as a [`Dynamics`] (the module docs) from the inputs
/// `initial` on `t` ([`Transcription::through`]); `objective` is that plant's open loop
/// from the same start (the result's states are simulated through it).
pub fn transcription_through(
    t: &Transcription,
    objective: &NonlinearOpenLoop,
    initial: Vec<f64>,
    settings: &TranscriptionSettings,
) -> Result<OpenLoopResult> {
    if objective.coordinates().is_some() {
        return Err(Error::invalid(IN_INPUTS.0, "coordinates", IN_INPUTS.1));
    }
    let plant = match &t.through {
        Some(p)
            if std::ptr::addr_eq(Arc::as_ptr(p), objective.dynamics() as *const dyn Dynamics) && objective.start() == t.x0.as_slice() =>
        {
            p.clone()
        }
        _ => {
            return Err(Error::invalid(
                "transcription",
                "plant",
                "expected a transcription made by Transcription::through and the open loop of its own plant (the same Arc) and start",
            ))
        }
    };
    let (nx, nu, n) = (t.nx, t.nu, t.steps);
    let nz = nx + nu;
    if initial.len() != nu * (n + 1) {
        return Err(Error::shape(
            "initial inputs",
            format!("{} entries", nu * (n + 1)),
            initial.len().to_string(),
        ));
    }
    let rollout = if settings.rigidity { &t.full } else { &t.quadratic };
    let started = Instant::now();
    let mut ws = rollout.workspace();
    let mut lin = rollout.linearisation();
    let mut next = vec![0.0; nx * n];
    // A feasible start: the states simulated from the initial inputs.
    let mut v = initial;
    if !rollout
        .run_open_loop_through(plant.as_ref(), &v, &t.x0, &mut ws, &mut lin, None)
        .total
        .is_finite()
    {
        return Err(Error::invalid(
            "transcription",
            "init",
            "the initial inputs give a non-finite J_h on the plant",
        ));
    }
    let mut e = ws.errors().to_vec();
    // The iterate's stage data stay in `ws` (see the loop).
    let (mut cost, mut evaluations) = (rollout.stages_at(&e, &v, &mut ws).total, 1u64);
    rollout.predict_at(plant.as_ref(), &e, &v, &mut lin, &mut next, false);
    let (mut defect, mut worst) = t.defects(&e, &next);
    let mut log = vec![(0, cost, started.elapsed().as_secs_f64())];
    let (mut solver, mut pattern) = (None::<DefaultSolver<f64>>, t.pattern.clone());
    let mut a = t.a.clone();
    let mut mu = 0.0_f64;
    let mut termination = format!("max_iterations ({})", settings.max_iter);
    let mut iterations = 0;
    // One trial point's penalty, J_h and defects (its stage data left in `ws`).
    let trial_at = |e: &[f64], v: &[f64], ws: &mut crate::rollout::Workspace, lin: &mut Linearisation, next: &mut [f64], mu: f64| {
        let j = rollout.stages_at(e, v, ws).total;
        rollout.predict_at(plant.as_ref(), e, v, lin, next, false);
        let (sum, max) = t.defects(e, next);
        (j + mu * sum, j, sum, max)
    };
    for it in 1..=settings.max_iter {
        if settings.stop.requested() {
            termination = "interrupted".into();
            break;
        }
        // The QP at the iterate: its stage data are in `ws` (from the start, or from the
        // accepted trial, the line search's last evaluation); its Jacobians.
        rollout.predict_at(plant.as_ref(), &e, &v, &mut lin, &mut next, true);
        let (values, b) = t.linearised(&lin, &e, &v, &next);
        let model = loop {
            match t.stage_qp(rollout, &ws, &v, cost, &pattern) {
                Qp::Model { pz, q, .. } => break (pz, q),
                Qp::Grow(keep) => {
                    pattern = Pattern::new(keep, nz, n);
                    solver = None;
                }
            }
        };
        a.nzval.copy_from_slice(&values);
        let s = match solver.as_mut() {
            Some(s) => {
                let fail = |what: &str, e: clarabel::solver::DataUpdateError| Error::Solver(format!("Clarabel {what}: {e:?}"));
                s.update_P(&model.0).map_err(|e| fail("update_P", e))?;
                s.update_q(&model.1).map_err(|e| fail("update_q", e))?;
                s.update_A(&values).map_err(|e| fail("update_A", e))?;
                s.update_b(&b).map_err(|e| fail("update_b", e))?;
                s
            }
            None => solver.insert(t.solver_with(&pattern, model.0, &model.1, &a, &b)?),
        };
        s.solve();
        if let Err(err) = check(s.solution.status, it) {
            termination = format!("qp_failed ({err})");
            break;
        }
        // The step in z = [e_0, v_0, e_1, ...] and the penalty's directional derivative.
        let (gx, gu) = ws.stage_gradients();
        let mut slope = 0.0;
        let mut step = vec![0.0; s.solution.x.len()];
        for k in 0..=n {
            for i in 0..nz {
                let (now, g) = if i < nx {
                    (e[k * nx + i], gx[k * nx + i])
                } else {
                    (v[k * nu + i - nx], gu[k * nu + i - nx])
                };
                let p = s.solution.x[k * nz + i] - now;
                step[k * nz + i] = p;
                slope += g * p;
            }
        }
        mu = mu.max(2.0 * s.solution.z.iter().fold(0.0_f64, |m, y| m.max(y.abs())));
        let merit = cost + mu * defect;
        let derivative = slope - mu * defect;
        let mut alpha = 1.0;
        let mut accepted = None;
        let (mut te, mut tv) = (e.clone(), v.clone());
        for _ in 0..30 {
            for k in 0..=n {
                for i in 0..nx {
                    te[k * nx + i] = e[k * nx + i] + alpha * step[k * nz + i];
                }
                for i in 0..nu {
                    tv[k * nu + i] = v[k * nu + i] + alpha * step[k * nz + nx + i];
                }
            }
            let (phi, j, sum, max) = trial_at(&te, &tv, &mut ws, &mut lin, &mut next, mu);
            evaluations += 1;
            // Armijo on the penalty (a step the model calls no descent must still lower it).
            if phi < merit && phi <= merit + 1e-4 * alpha * derivative.min(0.0) {
                accepted = Some((j, sum, max, phi));
                break;
            }
            alpha *= 0.5;
        }
        iterations = it;
        let Some((j, sum, max, phi)) = accepted else {
            termination = "no_decrease (the SQP step does not lower the penalty: converged to round-off)".into();
            break;
        };
        std::mem::swap(&mut e, &mut te);
        std::mem::swap(&mut v, &mut tv);
        (cost, defect, worst) = (j, sum, max);
        log.push((it, cost, started.elapsed().as_secs_f64()));
        let scale = e.iter().fold(1.0_f64, |m, x| m.max(x.abs()));
        if worst <= DEFECT_TOLERANCE * scale && (merit - phi).abs() <= settings.tolerance * merit.abs() {
            termination = "cost_change".into();
            break;
        }
    }
    let sol = objective.solution(&v);
    Ok(OpenLoopResult {
        method: OpenLoopMethod::Transcription,
        inputs: sol.trajectory.inputs,
        states: sol.trajectory.states,
        cost: sol.evaluation.total,
        parts: sol.evaluation.parts,
        iterations,
        evaluations,
        seconds: started.elapsed().as_secs_f64(),
        termination,
        max_dynamics_violation: worst,
        rounding: objective.rounding_sensitivity(&v),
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
