//! # Differential dynamic programming (DDP and iLQR) for the open loop
//!
//! **What it does.** Minimises the same `J_h` as shooting and transcription over the
//! input deviations `v_0..v_N` (the zero-order-hold grid, the trapezoid weights, the
//! terminal term), one start, on `e_{k+1} = Ad e_k + Bd v_k` ([`ddp`]) or on any plant
//! `x_{k+1} = F(x_k, u_k)` given as a [`Dynamics`](crate::model::Dynamics)
//! ([`ddp_through`]: iLQR with the Gauss-Newton stage Hessians and DDP proper with the
//! exact ones, `A`, `B` below then being step k's Jacobians `F_x`, `F_u` at the current
//! trajectory, and the forward pass simulating the plant itself; on the LTI plant the
//! two are the same iteration, a test). Grid point k's cost is
//! `l_k(e, v) = c_k l(x, u)` (plus the terminal terms at N); `v_N` only enters `l_N`,
//! so the last stage has no dynamics. Each iteration:
//!
//! 1. **Stage data** at the current trajectory: `l_x`, `l_u` (the rollout's cost
//!    gradients) and the stage Hessian `[l_xx l_xu; l_ux l_uu]`, Gauss-Newton by default
//!    (each term's `2 r_z' r_z`, positive semidefinite) or exact
//!    ([`crate::rollout::Rollout::stage_hessian`]).
//! 2. **Backward pass**, from `V_{N+1} = 0`:
//!    ```text
//!    Q_x = l_x + A' V_x     Q_u = l_u + B' V_x
//!    Q_xx = l_xx + A' V_xx A   Q_uu = l_uu + B' V_xx B   Q_ux = l_ux + B' V_xx A
//!    k = -(Q_uu + mu I)^-1 Q_u,   K = -(Q_uu + mu I)^-1 Q_ux
//!    V_x = Q_x + K' Q_uu k + K' Q_u + Q_ux' k
//!    V_xx = Q_xx + K' Q_uu K + K' Q_ux + Q_ux' K
//!    ```
//!    (no `A`, `B` terms at N). When `Q_uu + mu I` is not positive definite at some
//!    step, `mu` grows and the pass restarts. With exact stage Hessians on a plant given
//!    as a `Dynamics`, `Q_zz` (`z = (x, u)`) also takes the plant's curvature `sum_i
//!    (V_x)_i d^2 F_i / dz^2` of step k (`V_x` of step k+1; formed from `nz` products of
//!    [`crate::model::Dynamics::second_derivative_product`]): DDP proper, whose model
//!    of the cost is the second-order expansion along the trajectory, where iLQR's
//!    drops the plant's second derivatives. On the LTI plant they are zero, so both are
//!    the same iteration; on a plant without second derivatives exact DDP is refused.
//!    Far from the optimum that curvature can make `Q_uu` indefinite at every
//!    regularisation worth trying: on the pendulum from rest at 1.5 rad, a backward pass
//!    whose `V_x` has grown to 2.5e4 meets it, and regularising alone took exact DDP 28 to
//!    40 iterations where iLQR takes 6 to 16, on one start to a worse end. So an
//!    iteration whose exact pass fails, or whose exact step the line search rejects,
//!    takes the Gauss-Newton pass at the same `mu` instead; the next tries the exact one
//!    again. Near the optimum the exact passes succeed and converge quadratically.
//! 3. **Forward pass** with a line search on the true `J_h`: for `alpha = 1, 1/2, ...`,
//!    `v_k = vbar_k + alpha k_k + K_k (e_k - ebar_k)` simulated from `e_0` (on the LTI
//!    plant its states are the next trajectory as they are, not the inputs simulated
//!    again: on a strongly unstable plant those differ by the amplified rounding), accepted when
//!    `J - J_new >= c (alpha d_1 + alpha^2 d_2 / 2)`-decrease holds with `c = 1e-4`,
//!    where `d_1 = -sum k' Q_u`, `d_2 = -sum k' Q_uu k` are the model's predictions.
//! 4. **Stop** when the predicted decrease of the full step, `d_1 + d_2 / 2`, is at
//!    most `tolerance |J|` (or below the round-off `64 eps sum_i |J_i|` of the current
//!    cost parts `J_i`) with
//!    at most the smallest regularisation left (`mu <= MU_MIN`: a value function that
//!    is positive semidefinite only to round-off, as where `Q - N R^-1 N' = 0`, needs
//!    that much at some steps).
//!
//! The regularisation follows Tassa, Erez and Todorov's schedule (a factor that grows
//! by [`MU_FACTOR`] on each failure and shrinks on each success; `mu` below
//! [`MU_MIN`] is 0).
//!
//! **What it returns.** The inputs with their cost simulated open loop (the open-loop
//! input's, with its rounding sensitivity), DDP's own last trajectory as the states,
//! and the gains of the last backward pass (run at that trajectory) as the time-varying
//! feedback `u_k = ubar_k - K^fb_k (x_k - xbar_k)`, `K^fb_k = -K_k`, around it: the
//! policy reproduces DDP's own cost (the log's last) closed loop, also where the inputs
//! simulated open loop are rounding noise (COMPleib AC11: 7.2671739141 against 8.4e15).
//! Where the rounding sensitivity is small the states are those of the inputs
//! simulated open loop, to it.
//!
//! **Reference.** D. H. Jacobson, D. Q. Mayne, Differential Dynamic Programming,
//! Elsevier 1970; W. Li, E. Todorov, Iterative linear quadratic regulator design for
//! nonlinear biological movement systems, ICINCO 2004; Y. Tassa, T. Erez, E. Todorov,
//! Synthesis and stabilization of complex behaviors through online trajectory
//! optimization, IROS 2012 (regularisation and line search).

use super::{OpenLoopMethod, OpenLoopResult};
use crate::cost::Curvature;
use crate::error::{Error, Result};
use crate::linalg::{gemm, ColMat};
use crate::model::Dynamics;
use crate::objective::{NonlinearOpenLoop, OpenLoop};
use crate::rollout::{Linearisation, Rollout, StageBuffers, TimeVaryingFeedback, Workspace};
use crate::solvers::StopToken;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::linalg::matmul::triangular::BlockStructure;
use std::time::Instant;

/// Source name of the errors of [`DdpSettings`].
pub const SETTINGS: &str = "ddp settings";

/// Default predicted-decrease tolerance, relative to `J`. On IV-C from zero inputs the
/// Gauss-Newton DDP stops after 6 iterations at J = 9.5084779356 (1.0e-10 relative
/// above the transcription's 9.50847793462963); 1e-12 takes 8 iterations to
/// 9.50847793463107 (1.5e-13). `openloop --method ddp --tol 1e-12` runs the latter.
pub const DEFAULT_TOLERANCE: f64 = 1e-10;

/// Smallest nonzero regularisation (smaller is 0).
pub const MU_MIN: f64 = 1e-6;
/// Regularisation beyond which DDP gives up (no descent direction).
pub const MU_MAX: f64 = 1e10;
/// Base factor of the regularisation schedule.
pub const MU_FACTOR: f64 = 2.0;
/// Sufficient-decrease constant of the line search.
const ARMIJO: f64 = 1e-4;
/// Halvings of the step before the iteration counts as failed.
const LINE_SEARCH_STEPS: u32 = 12;

/// Settings of DDP; built by [`DdpSettings::new`], which checks them.
#[derive(Clone, Debug)]
pub struct DdpSettings {
    tolerance: f64,
    max_iter: u64,
    curvature: Curvature,
    stop: StopToken,
}

impl Default for DdpSettings {
    /// [`DEFAULT_TOLERANCE`], at most [`super::OPEN_LOOP_MAX_ITER`] iterations (as
    /// `openloop --method ddp`; 1000, the limit before, stopped compare's DDP on the
    /// cart-pole's start 0 from zero at J = 81.910, where it converges after 2172 to
    /// 81.9005), Gauss-Newton stage Hessians.
    fn default() -> Self {
        DdpSettings {
            tolerance: DEFAULT_TOLERANCE,
            max_iter: super::OPEN_LOOP_MAX_ITER,
            curvature: Curvature::GaussNewton,
            stop: StopToken::process(),
        }
    }
}

impl DdpSettings {
    /// Predicted-decrease tolerance (relative to `J`), iteration limit and the stage
    /// Hessians to use.
    pub fn new(tolerance: f64, max_iter: u64, curvature: Curvature) -> Result<Self> {
        Error::positive(SETTINGS, "tol", tolerance)?;
        if max_iter == 0 {
            return Err(Error::invalid(SETTINGS, "max_iter", "expected at least 1"));
        }
        Ok(DdpSettings {
            tolerance,
            max_iter,
            curvature,
            stop: StopToken::process(),
        })
    }

    /// The stage Hessians: Gauss-Newton (iLQR, the default) or exact (DDP proper).
    pub fn with_curvature(mut self, curvature: Curvature) -> Self {
        self.curvature = curvature;
        self
    }

    /// The stop request the run watches (between iterations).
    pub fn with_stop(mut self, stop: StopToken) -> Self {
        self.stop = stop;
        self
    }

    pub fn tolerance(&self) -> f64 {
        self.tolerance
    }

    pub fn curvature(&self) -> Curvature {
        self.curvature
    }
}

/// The gains of one backward pass and its predicted decrease.
struct Backward {
    /// `k_k`, `nu x (steps+1)`.
    feedforward: Vec<f64>,
    /// `K_k` of step k in columns `k nx .. (k+1) nx` (`nu x nx (steps+1)`).
    feedback: ColMat,
    nx: usize,
    /// `-sum k' Q_u` and `-sum k' Q_uu k`.
    d1: f64,
    d2: f64,
}

impl Backward {
    /// Predicted decrease of the step `alpha`.
    fn predicted(&self, alpha: f64) -> f64 {
        alpha * self.d1 + 0.5 * alpha * alpha * self.d2
    }

    /// Buffers for a plant of `nx` states and `nu` inputs over `steps` steps (reused by
    /// every pass: fresh ones cost page faults).
    fn new(nx: usize, nu: usize, steps: usize) -> Self {
        Backward {
            feedforward: vec![0.0; nu * (steps + 1)],
            feedback: ColMat::zeros(nu, nx * (steps + 1)),
            nx,
            d1: 0.0,
            d2: 0.0,
        }
    }

    /// `K_k` (`nu x nx`, column-major).
    fn gain(&self, k: usize) -> &[f64] {
        let size = self.feedback.rows * self.nx;
        &self.feedback.data[k * size..(k + 1) * size]
    }
}

/// `(m + m') / 2` in place, for the column-major `n x n` `m`.
fn symmetrize(m: &mut [f64], n: usize) {
    for j in 0..n {
        for i in 0..j {
            let v = 0.5 * (m[i + j * n] + m[j + i * n]);
            m[i + j * n] = v;
            m[j + i * n] = v;
        }
    }
}

/// Copies the lower triangle of the column-major `n x n` `m` onto its upper one.
fn mirror_lower(m: &mut [f64], n: usize) {
    for j in 0..n {
        for i in 0..j {
            m[i + j * n] = m[j + i * n];
        }
    }
}

/// The backward pass at the trajectory `ws` holds, into `out`; false when `Q_uu + mu I`
/// is not positive definite at some step. With `F = [A B]` and `z = (x, u)` each step is
/// `Q_zz = H_z + F' V_xx F` and `Q_z = l_z + F' V_x`: two products of `nz x nz` and a
/// Cholesky factorisation of `nu x nu`, all in buffers reused from step to step
/// (faer's products; nalgebra's, with a fresh matrix per product, took three quarters
/// of an IV-C iteration).
#[allow(clippy::too_many_arguments)]
fn backward(
    r: &Rollout,
    ws: &Workspace,
    lin: Option<(&Linearisation, &dyn Dynamics)>,
    curvature: Curvature,
    mu: f64,
    sb: &mut StageBuffers,
    out: &mut Backward,
) -> bool {
    let (nx, nu, n) = (r.nx(), r.nu(), r.steps);
    let nz = nx + nu;
    // F = [A B]: the LTI plant's, or step k's Jacobians of the last pass.
    let mut f = ColMat::from_fn(nx, nz, |i, j| if j < nx { r.plant.ad.get(i, j) } else { r.plant.bd.get(i, j - nx) });
    let (gx, gu) = ws.stage_gradients();
    let mut q = ColMat::zeros(nz, nz);
    let mut qz = ColMat::zeros(nz, 1);
    let mut vx = ColMat::zeros(nx, 1);
    let mut vxx = ColMat::zeros(nx, nx);
    let mut vf = ColMat::zeros(nx, nz);
    let mut reg = faer::Mat::<f64>::zeros(nu, nu);
    let mut scratch = MemBuffer::new(
        llt::factor::cholesky_in_place_scratch::<f64>(nu, faer::Par::Seq, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(nu, 1 + nx, faer::Par::Seq)),
    );
    // [k | K], then Q_uu [k | K].
    let mut sol = ColMat::zeros(nu, 1 + nx);
    let mut qsol = ColMat::zeros(nu, 1 + nx);
    let (mut d1, mut d2) = (0.0, 0.0);
    let mut unit = vec![0.0; nz];
    for k in (0..=n).rev() {
        r.stage_hessian(k, ws, curvature, sb, &mut q.data);
        qz.data[..nx].copy_from_slice(&gx[k * nx..(k + 1) * nx]);
        qz.data[nx..].copy_from_slice(&gu[k * nu..(k + 1) * nu]);
        if k < n {
            if let Some((lin, plant)) = lin {
                f.data[..nx * nx].copy_from_slice(lin.state_jacobian(k));
                f.data[nx * nx..].copy_from_slice(lin.input_jacobian(k));
                if curvature == Curvature::Exact {
                    // Q_zz += sum_i (V_x)_i d^2 F_i / dz^2, a column per unit direction.
                    let (x, u) = sb.point();
                    for (j, col) in q.data.chunks_exact_mut(nz).enumerate() {
                        unit[j] = 1.0;
                        let (hx, hu) = col.split_at_mut(nx);
                        plant.second_derivative_product(x, u, &vx.data, &unit[..nx], &unit[nx..], hx, hu);
                        unit[j] = 0.0;
                    }
                }
            }
            gemm(qz.view_mut(), true, f.view().transpose(), vx.view(), 1.0);
            gemm(vf.view_mut(), false, vxx.view(), f.view(), 1.0);
            // Only the lower triangle of the symmetric F' V F (then mirrored).
            faer::linalg::matmul::triangular::matmul(
                q.view_mut(),
                BlockStructure::TriangularLower,
                faer::Accum::Add,
                f.view().transpose(),
                BlockStructure::Rectangular,
                vf.view(),
                BlockStructure::Rectangular,
                1.0,
                faer::Par::Seq,
            );
        }
        mirror_lower(&mut q.data, nz);
        let (qv, qzv) = (q.view(), qz.view());
        let quu = qv.submatrix(nx, nx, nu, nu);
        let qux = qv.submatrix(nx, 0, nu, nx);
        for j in 0..nu {
            let col = &q.data[nx + (nx + j) * nz..nz + (nx + j) * nz];
            for (i, v) in col.iter().enumerate() {
                reg[(i, j)] = v + if i == j { mu } else { 0.0 };
            }
        }
        let stack = MemStack::new(&mut scratch);
        if llt::factor::cholesky_in_place(reg.as_mut(), Default::default(), faer::Par::Seq, stack, Default::default()).is_err() {
            return false;
        }
        for i in 0..nu {
            sol.data[i] = -qz.data[nx + i];
        }
        for (j, dst) in sol.data[nu..].chunks_exact_mut(nu).enumerate() {
            for (d, v) in dst.iter_mut().zip(&q.data[nx + j * nz..nz + j * nz]) {
                *d = -v;
            }
        }
        llt::solve::solve_in_place(reg.as_ref(), sol.view_mut(), faer::Par::Seq, MemStack::new(&mut scratch));
        if !sol.data.iter().all(|v| v.is_finite()) {
            return false;
        }
        let qu = qzv.subrows(nx, nu);
        let (kff, kfb) = (sol.view().subcols(0, 1), sol.view().subcols(1, nx));
        // V_x = Q_x + K' (Q_uu k + Q_u) + Q_ux' k, V_xx = Q_xx + K' (Q_uu K + Q_ux) + Q_ux' K;
        // without regularisation Q_uu [k | K] = -[Q_u | Q_ux] and the K' terms vanish.
        vx.data.copy_from_slice(&qz.data[..nx]);
        vxx.view_mut().copy_from(qv.submatrix(0, 0, nx, nx));
        if mu == 0.0 {
            gemm(qsol.view_mut().subcols_mut(0, 1), false, quu, kff, 1.0);
        } else {
            gemm(qsol.view_mut(), false, quu, sol.view(), 1.0);
        }
        d1 -= (0..nu).map(|i| sol.data[i] * qu[(i, 0)]).sum::<f64>();
        d2 -= (0..nu).map(|i| sol.data[i] * qsol.data[i]).sum::<f64>();
        if mu != 0.0 {
            for i in 0..nu {
                qsol.data[i] += qu[(i, 0)];
                for j in 0..nx {
                    qsol.data[i + (j + 1) * nu] += qux[(i, j)];
                }
            }
            gemm(vx.view_mut(), true, kfb.transpose(), qsol.view().subcols(0, 1), 1.0);
            gemm(vxx.view_mut(), true, kfb.transpose(), qsol.view().subcols(1, nx), 1.0);
        }
        gemm(vx.view_mut(), true, qux.transpose(), kff, 1.0);
        gemm(vxx.view_mut(), true, qux.transpose(), kfb, 1.0);
        symmetrize(&mut vxx.data, nx);
        out.feedforward[k * nu..(k + 1) * nu].copy_from_slice(&sol.data[..nu]);
        out.feedback.data[k * nu * nx..(k + 1) * nu * nx].copy_from_slice(&sol.data[nu..]);
    }
    out.d1 = d1;
    out.d2 = d2;
    true
}

/// The inputs of the step `alpha`: `v_k = vbar_k + alpha k_k + K_k (e_k - ebar_k)`
/// simulated from `e_0 = ebar_0`; the errors `e_k` of that closed-loop pass into
/// `states` (`nx x (steps+1)`).
fn forward(plant: &mut Plant<'_>, vbar: &[f64], ebar: &[f64], pass: &Backward, alpha: f64, states: &mut [f64]) -> Vec<f64> {
    let (nx, nu, n) = {
        let r = plant.rollout();
        (r.nx(), r.nu(), r.steps)
    };
    let mut v = vec![0.0; nu * (n + 1)];
    let mut e = ebar[..nx].to_vec();
    let mut next = vec![0.0; nx];
    let mut dev = vec![0.0; nx];
    for k in 0..=n {
        states[k * nx..(k + 1) * nx].copy_from_slice(&e);
        for ((d, ei), eb) in dev.iter_mut().zip(&e).zip(&ebar[k * nx..(k + 1) * nx]) {
            *d = ei - eb;
        }
        let vk = &mut v[k * nu..(k + 1) * nu];
        for ((vi, vb), kf) in vk
            .iter_mut()
            .zip(&vbar[k * nu..(k + 1) * nu])
            .zip(&pass.feedforward[k * nu..(k + 1) * nu])
        {
            *vi = vb + alpha * kf;
        }
        crate::linalg::matvec_add(vk, pass.gain(k), &dev, 1.0);
        if k < n {
            plant.step(&e, vk, &mut next);
            std::mem::swap(&mut e, &mut next);
        }
    }
    v
}

/// The plant DDP steps: the LTI rollout's own (its kernels, `e_{k+1} = Ad e_k + Bd v_k`)
/// or a [`Dynamics`](crate::model::Dynamics) with the Jacobians of the last stage pass.
enum Plant<'a> {
    Lti(&'a OpenLoop),
    Through(&'a NonlinearOpenLoop, Linearisation),
}

impl<'a> Plant<'a> {
    fn rollout(&self) -> &'a Rollout {
        match self {
            Plant::Lti(p) => p.rollout(),
            Plant::Through(p, _) => p.rollout(),
        }
    }

    /// The pass of `v` with DDP's stage data in `ws` (and the Jacobians).
    fn stages(&mut self, v: &[f64], ws: &mut Workspace) -> crate::rollout::Evaluation {
        match self {
            Plant::Lti(p) => p.rollout().open_loop_stages(v, p.start(), ws),
            Plant::Through(p, lin) => p.rollout().open_loop_stages_through(p.dynamics(), v, p.start(), ws, lin),
        }
    }

    /// The Jacobians of the last [`Plant::stages`] and the plant (`None`: the LTI
    /// plant's own).
    fn linearisation(&self) -> Option<(&Linearisation, &dyn Dynamics)> {
        match self {
            Plant::Lti(_) => None,
            Plant::Through(p, lin) => Some((lin, p.dynamics())),
        }
    }

    /// [`Plant::stages`] along the forward pass that simulated the errors `e` from the
    /// input deviations `v`: the LTI plant takes that pass's states as they are (its
    /// open-loop kernels would round otherwise, and a strongly unstable plant amplifies
    /// the difference over the horizon: COMPleib AC11, e^54); through a `Dynamics` the
    /// stage pass steps the plant again, for its Jacobians.
    fn stages_along(&mut self, e: &[f64], v: &[f64], ws: &mut Workspace) -> crate::rollout::Evaluation {
        match self {
            Plant::Lti(p) => p.rollout().open_loop_stages_along(e, v, ws, true),
            Plant::Through(..) => self.stages(v, ws),
        }
    }

    /// `J_h` of the forward pass that simulated `e` from `v` (see [`Plant::stages_along`];
    /// `ws` a scratch workspace).
    fn cost_along(&self, e: &[f64], v: &[f64], ws: &mut Workspace) -> f64 {
        match self {
            Plant::Lti(p) => p.rollout().open_loop_stages_along(e, v, ws, false).total,
            Plant::Through(p, _) => p.evaluate(v).total,
        }
    }

    /// `next` = the error after one step from the error `e` under the input deviation `v`.
    fn step(&mut self, e: &[f64], v: &[f64], next: &mut [f64]) {
        match self {
            Plant::Lti(p) => {
                let r = p.rollout();
                next.fill(0.0);
                crate::linalg::matvec_add(next, &r.plant.ad.data, e, 1.0);
                crate::linalg::matvec_add(next, &r.plant.bd.data, v, 1.0);
            }
            Plant::Through(p, lin) => p.rollout().step_through(p.dynamics(), e, v, next, lin),
        }
    }

    /// [`OpenLoopResult::rounding`] of the input deviations `v`.
    fn rounding_sensitivity(&self, v: &[f64]) -> f64 {
        match self {
            Plant::Lti(p) => p.rounding_sensitivity(v),
            Plant::Through(p, _) => p.rounding_sensitivity(v),
        }
    }

    /// The cost parts of `v` simulated open loop (the open-loop input's).
    fn open_loop_cost(&self, v: &[f64]) -> crate::rollout::Evaluation {
        match self {
            Plant::Lti(p) => p.evaluate(v),
            Plant::Through(p, _) => p.evaluate(v),
        }
    }
}

/// Minimises `J_h` of `problem` (plain inputs, not Riccati coordinates) from the input
/// deviations `initial` by DDP; the result holds the time-varying feedback of the last
/// backward pass ([`OpenLoopResult::policy`]).
pub fn ddp(problem: &OpenLoop, initial: Vec<f64>, st: &DdpSettings) -> Result<OpenLoopResult> {
    if problem.coordinates().is_some() {
        return Err(Error::invalid(
            SETTINGS,
            "coordinates",
            "DDP takes the inputs themselves (`inputs`)",
        ));
    }
    run(Plant::Lti(problem), initial, st)
}

/// [`ddp`] on a plant given as a [`Dynamics`] (a nonlinear plant): the same iteration
/// with each step's Jacobians `F_x`, `F_u` of the current trajectory in the backward
/// pass, the forward pass through the plant itself. With Gauss-Newton stage Hessians it
/// is iLQR; with exact ones, DDP proper, the plant's second derivatives included (see
/// the module docs; refused on a plant without them).
pub fn ddp_through(problem: &NonlinearOpenLoop, initial: Vec<f64>, st: &DdpSettings) -> Result<OpenLoopResult> {
    if problem.coordinates().is_some() {
        return Err(Error::invalid(
            SETTINGS,
            "coordinates",
            "DDP takes the inputs themselves (`inputs`)",
        ));
    }
    if st.curvature == Curvature::Exact && !problem.dynamics().second_order() {
        return Err(Error::invalid(
            SETTINGS,
            "curvature",
            "exact DDP needs the plant's second derivatives, and this plant supplies none (Dynamics::second_order is false); use the Gauss-Newton stage Hessians (iLQR)",
        ));
    }
    let lin = problem.rollout().linearisation();
    run(Plant::Through(problem, lin), initial, st)
}

fn run(mut plant: Plant<'_>, initial: Vec<f64>, st: &DdpSettings) -> Result<OpenLoopResult> {
    let r = plant.rollout();
    if let Some(term) = r.first_order_only() {
        return Err(Error::invalid(
            SETTINGS,
            "cost",
            format!("DDP needs second derivatives of every cost term; `{term}` has none"),
        ));
    }
    let (nx, nu, n) = (r.nx(), r.nu(), r.steps);
    if initial.len() != nu * (n + 1) {
        return Err(Error::shape(
            "initial inputs",
            format!("{} entries", nu * (n + 1)),
            initial.len().to_string(),
        ));
    }
    let t0 = Instant::now();
    let mut ws = r.workspace();
    // The line search's trial passes: their states and a workspace for their costs.
    let (mut trial_ws, mut trial_states) = (r.workspace(), vec![0.0; nx * (n + 1)]);
    let mut sb = r.stage_buffers();
    let mut v = initial;
    let mut eval = plant.stages(&v, &mut ws);
    let mut evaluations = 1u64;
    if !eval.total.is_finite() {
        return Err(Error::invalid(SETTINGS, "init", "the initial inputs give a non-finite J_h"));
    }
    let mut log = vec![(0u64, eval.total, 0.0)];
    // A predicted decrease below the round-off of J's sum of terms cannot be confirmed by
    // the line search: where the cost nearly cancels (COMPleib HE1: J = 4.9e-6 from
    // parts of 0.038, 0.038 and -0.077) the relative test alone never passes. The
    // round-off is that of the current parts, not of the first cost: from zero inputs on
    // a strongly unstable plant J_0 is huge (AC11: 2.3e47) and the first step's 7.3e24
    // still far from the optimum.
    let floor = |e: &crate::rollout::Evaluation| 64.0 * f64::EPSILON * e.parts.iter().map(|p| p.abs()).sum::<f64>();
    let (mut mu, mut factor) = (0.0_f64, 1.0_f64);
    let mut iterations = 0u64;
    let termination;
    let mut bw = Backward::new(nx, nu, n);
    // True when `bw` is a pass at the current trajectory.
    let mut fresh = false;
    // The regularisation and the stage Hessians of the pass in `bw`.
    let mut bw_mu = 0.0;
    let mut bw_curvature = st.curvature;
    // Exact DDP on a plant given as a Dynamics falls back to the Gauss-Newton pass, at
    // the same regularisation, for an iteration whose exact pass has no positive
    // definite Q_uu or whose step the line search rejects (see the module docs).
    let hybrid = st.curvature == Curvature::Exact && plant.linearisation().is_some();
    let mut gauss_newton_next = false;
    loop {
        if st.stop.requested() {
            termination = "interrupted";
            break;
        }
        let mut curvature = if gauss_newton_next { Curvature::GaussNewton } else { st.curvature };
        let mut ok = backward(r, &ws, plant.linearisation(), curvature, mu, &mut sb, &mut bw);
        if !ok && hybrid && curvature == Curvature::Exact {
            curvature = Curvature::GaussNewton;
            ok = backward(r, &ws, plant.linearisation(), curvature, mu, &mut sb, &mut bw);
        }
        if !ok {
            // Q_uu not positive definite: more regularisation.
            factor = factor.max(1.0) * MU_FACTOR;
            mu = (mu * factor).max(MU_MIN);
            if mu > MU_MAX {
                termination = "no_descent";
                break;
            }
            continue;
        }
        fresh = true;
        bw_mu = mu;
        bw_curvature = curvature;
        if mu <= MU_MIN && bw.predicted(1.0) <= (st.tolerance * eval.total.abs()).max(floor(&eval)) {
            termination = "expected_decrease";
            break;
        }
        if iterations >= st.max_iter {
            termination = "max_iterations";
            break;
        }
        iterations += 1;
        let ebar = ws.errors().to_vec();
        let mut accepted = None;
        let mut alpha = 1.0;
        for _ in 0..LINE_SEARCH_STEPS {
            let trial = forward(&mut plant, &v, &ebar, &bw, alpha, &mut trial_states);
            let cost = plant.cost_along(&trial_states, &trial, &mut trial_ws);
            evaluations += 1;
            let predicted = bw.predicted(alpha);
            if cost.is_finite() && predicted > 0.0 && eval.total - cost >= ARMIJO * predicted {
                accepted = Some(trial);
                break;
            }
            alpha *= 0.5;
        }
        match accepted {
            Some(trial) => {
                v = trial;
                eval = plant.stages_along(&trial_states, &v, &mut ws);
                evaluations += 1;
                fresh = false;
                log.push((iterations, eval.total, t0.elapsed().as_secs_f64()));
                // Success: shrink the regularisation.
                factor = (factor / MU_FACTOR).min(1.0 / MU_FACTOR);
                mu = if mu * factor < MU_MIN { 0.0 } else { mu * factor };
                gauss_newton_next = false;
            }
            // The exact model's step failed: the Gauss-Newton one, same regularisation.
            None if hybrid && curvature == Curvature::Exact => gauss_newton_next = true,
            None => {
                factor = factor.max(1.0) * MU_FACTOR;
                mu = (mu * factor).max(MU_MIN);
                if mu > MU_MAX {
                    termination = "no_descent";
                    break;
                }
            }
        }
    }
    // The gains at the returned trajectory (a regularised pass when plain fails).
    let mut m = mu;
    let mut used_mu = bw_mu;
    while !fresh {
        bw_curvature = st.curvature;
        fresh = backward(r, &ws, plant.linearisation(), bw_curvature, m, &mut sb, &mut bw);
        if !fresh && hybrid {
            bw_curvature = Curvature::GaussNewton;
            fresh = backward(r, &ws, plant.linearisation(), bw_curvature, m, &mut sb, &mut bw);
        }
        used_mu = m;
        m = (m * MU_FACTOR).max(MU_MIN);
        if !fresh && m > MU_MAX {
            return Err(Error::invalid(
                SETTINGS,
                "curvature",
                "no positive definite Q_uu at the final trajectory",
            ));
        }
    }
    let pass = bw;
    // The cost is the open-loop input's (its inputs simulated open loop, with its
    // rounding sensitivity); the states are DDP's own last trajectory, around which the
    // policy's gains were computed and which it reproduces closed loop.
    let evaluation = plant.open_loop_cost(&v);
    // `ws` holds the last trajectory: `v` and the states it came with.
    let own = r.trajectory_of(&ws);
    let mut gains = ColMat::zeros(nu, nx * (n + 1));
    for (dst, src) in gains.data.iter_mut().zip(&pass.feedback.data) {
        *dst = -src;
    }
    let hessians = match bw_curvature {
        Curvature::GaussNewton => "Gauss-Newton",
        Curvature::Exact => "exact",
    };
    let policy = TimeVaryingFeedback {
        states: own.states.clone(),
        inputs: own.inputs.clone(),
        gains,
        origin: format!(
            "the gains -K_k of DDP's last backward pass, run at the returned trajectory ({hessians} stage Hessians, regularisation mu = {used_mu:e})"
        ),
    };
    Ok(OpenLoopResult {
        method: OpenLoopMethod::Ddp,
        inputs: own.inputs,
        states: own.states,
        cost: evaluation.total,
        parts: evaluation.parts,
        iterations,
        evaluations,
        seconds: t0.elapsed().as_secs_f64(),
        termination: termination.into(),
        max_dynamics_violation: 0.0,
        rounding: plant.rounding_sensitivity(&v),
        log,
        policy: Some(policy),
    })
}
