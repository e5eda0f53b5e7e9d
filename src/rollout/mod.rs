//! Closed-loop simulation of `u = u_e - K (x - x_e)` and the exact discrete adjoint of
//! the trapezoid cost `J_h` (spec §4, §8).
//!
//! With `e_k = x_k - x_e` and `v_k = u_k - u_e` ((x_e, u_e) an equilibrium, so
//! `Ad x_e + Bd u_e = x_e`) the plant is `e_{k+1} = Ad e_k + Bd v_k` and the loop is
//! `e_{k+1} = A_cl e_k`, `A_cl = Ad - Bd K`. The rollout works in these deviations; the
//! cost terms see the absolute `x_k = e_k + x_e`, `u_k = v_k + u_e`. (Output feedback
//! `u = u_e - K C x~` is the state gain `K C` here, see [`crate::objective::FeedbackGain`].) For per-step cost gradients
//! `gx_k = c_k dl/dx`, `gu_k = c_k dl/du` (c_k the trapezoid weight times h; the
//! terminal gradient added to `gx_N`), the adjoint is
//!
//! ```text
//! lambda_N = gx_N - K^T gu_N,   lambda_k = gx_k - K^T gu_k + A_cl^T lambda_{k+1},
//! dJ/dK    = -sum_k v_k e_k^T,  v_k = gu_k + Bd^T lambda_{k+1}  (lambda_{N+1} = 0).
//! ```
//!
//! Only the two recursions are sequential (L1-resident matrix-vector products, see
//! [`crate::linalg::propagate_forward`]); `U = -K E`, `K^T GU`, `Bd^T Lambda` and
//! `V E^T` are GEMMs over pieces of [`PASS_CHUNK`] steps, each run while its piece's
//! columns are in cache. A [`Workspace`] holds every buffer, so an evaluation allocates
//! nothing per time step (only the small vector of cost parts per run).

mod blocked;
mod lq;
mod nonlinear;
mod open_loop;
mod policy;
mod reduction;
mod riccati;
mod structured;
mod tangent;

pub use blocked::{buffer_len as blocked_buffer_len, eligible as blocked_eligible, Blocked, BLOCK, BLOCKED_MIN_STATES};
pub use lq::LqHorizon;
pub use nonlinear::{Linearisation, DYNAMICS};
pub use open_loop::StageBuffers;
pub use policy::TimeVaryingFeedback;
pub use reduction::Reduction;
pub use riccati::RiccatiCoordinates;
pub use structured::BlockPattern;
pub use tangent::TangentWorkspace;

use crate::cost::Entry;
use crate::cost::{CostSum, Horizon, Stage};
use crate::linalg::{add_to_columns, columns, columns_mut, gemm, matvec_add, propagate_adjoint, propagate_forward, ColMat, PaddedMat};
use crate::model::{Discrete, PlantStructure};

/// Everything a rollout needs: the sampled plant, the goal, the cost and the horizon.
#[derive(Clone, Debug)]
pub struct Rollout {
    pub plant: Discrete,
    /// The goal state `x_e` (an equilibrium of the open-loop plant).
    pub goal: Vec<f64>,
    /// The equilibrium input `u_e`, when it is not zero.
    pub input_offset: Option<Vec<f64>>,
    pub costs: CostSum,
    /// Number of steps `N_h = T / h`; the grid has `steps + 1` points.
    pub steps: usize,
    /// The plant as block-diagonal plus low rank, when known (for structured gains).
    pub structure: Option<PlantStructure>,
}

/// Cost of one rollout, split by term.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// `J_h`; `+inf` when the closed loop diverged.
    pub total: f64,
    /// One part per cost entry, in [`CostSum::entries`] order.
    pub parts: Vec<f64>,
    /// The first step at which the state left every reasonable bound, if it did.
    pub diverged_at: Option<usize>,
}

impl Evaluation {
    /// The evaluation of a run whose state left the bound at step `step`: every part
    /// and the total `+inf`.
    fn diverged(terms: usize, step: usize) -> Self {
        Evaluation {
            total: f64::INFINITY,
            parts: vec![f64::INFINITY; terms],
            diverged_at: Some(step),
        }
    }

    /// The evaluation with these parts: a non-finite total becomes `+inf`, flagged at
    /// `diverged_at` or else at the last step `steps`.
    fn of_parts(parts: Vec<f64>, diverged_at: Option<usize>, steps: usize) -> Self {
        let total: f64 = parts.iter().sum();
        let finite = total.is_finite();
        Evaluation {
            total: if finite { total } else { f64::INFINITY },
            parts,
            diverged_at: diverged_at.or((!finite).then_some(steps)),
        }
    }
}

/// The trapezoid weights times the step, `h/2, h, ..., h, h/2`, of a grid of `steps`
/// steps of length `h` (spec §4).
pub fn trapezoid_weights(steps: usize, h: f64) -> Vec<f64> {
    (0..=steps).map(|k| if k == 0 || k == steps { 0.5 * h } else { h }).collect()
}

/// Reusable buffers for one rollout of a given size.
#[derive(Clone, Debug)]
pub struct Workspace {
    e: Vec<f64>,
    u: Vec<f64>,
    gx: Vec<f64>,
    gu: Vec<f64>,
    /// States `x_k = e_k + x_e` of one piece of the grid, for the cost terms.
    x: Vec<f64>,
    /// Inputs `u_k = v_k + u_e` of one piece, when `u_e != 0` (else empty).
    ubuf: Vec<f64>,
    /// Trapezoid weights times h.
    quadrature: Vec<f64>,
    acl: ColMat,
    acl_tiled: PaddedMat,
    aclt_tiled: PaddedMat,
    structured: Option<structured::StructuredLoop>,
    /// The passes in blocks of time, for a large plant (see [`Blocked`]).
    blocked: Option<Blocked>,
    /// True when the loaded gain is the structured one.
    structured_active: bool,
}

impl Workspace {
    /// The same buffers without the blocked passes: the sequential chains at every size
    /// (the reference the blocked passes are tested and benchmarked against).
    pub fn without_blocks(mut self) -> Self {
        self.blocked = None;
        self
    }

    /// True when the gain loaded last runs the blocked passes (see [`Blocked`]).
    pub fn blocked(&self) -> bool {
        self.blocked.as_ref().is_some_and(|b| b.active)
    }
}

/// States (`nx x (steps+1)`) and inputs (`nu x (steps+1)`) of one rollout, column-major.
#[derive(Clone, Debug)]
pub struct Trajectory {
    pub states: ColMat,
    pub inputs: ColMat,
}

/// Grid points per piece of the cost pass. 64 points of the Table I problem (the
/// piece's states, errors, inputs and gradients: about 60 KB) stay in cache while every
/// term runs over them; 32 to 128 measured the same, the whole horizon at once 60 µs
/// (7 %) slower.
pub const COST_CHUNK: usize = 64;

/// Grid points per piece of the closed-loop passes (see [`Rollout::run`]). On Table I a
/// piece's errors, inputs and gradients take about 370 KB, well inside L2; of 128, 256,
/// 512 and 1024 points, 512 and 1024 measured fastest (smaller pieces pay faer's
/// per-call cost four times per piece).
pub const PASS_CHUNK: usize = 512;

/// Bound on `|e_k|_inf`, relative to `max(1, |e_0|_inf)`, past which a rollout is divergent.
pub const DIVERGENCE_FACTOR: f64 = 1e50;

impl Rollout {
    /// A rollout of `steps` steps of `plant` towards `goal` under `costs`.
    pub fn new(plant: Discrete, goal: Vec<f64>, costs: CostSum, steps: usize) -> Self {
        Rollout {
            plant,
            goal,
            input_offset: None,
            costs,
            steps,
            structure: None,
        }
    }

    /// The same rollout around the equilibrium input `u_e` (kept only when nonzero).
    pub fn with_input_offset(mut self, u_e: &[f64]) -> Self {
        assert_eq!(u_e.len(), self.nu(), "input offset length");
        self.input_offset = u_e.iter().any(|v| *v != 0.0).then(|| u_e.to_vec());
        self
    }

    /// Adds `u_e` to every column of the inputs `v` (column-major `nu x m`), in place.
    pub fn add_input_offset(&self, v: &mut [f64]) {
        if let Some(ue) = &self.input_offset {
            for col in v.chunks_exact_mut(ue.len()) {
                for (a, b) in col.iter_mut().zip(ue) {
                    *a += b;
                }
            }
        }
    }

    /// The same rollout, knowing the plant's block structure (see [`BlockPattern`]).
    pub fn with_structure(mut self, structure: PlantStructure) -> Self {
        self.structure = Some(structure);
        self
    }

    /// Number of states.
    pub fn nx(&self) -> usize {
        self.plant.ad.rows
    }

    /// Number of inputs.
    pub fn nu(&self) -> usize {
        self.plant.bd.cols
    }

    /// Buffers sized for this rollout.
    pub fn workspace(&self) -> Workspace {
        let (nx, nu, m) = (self.nx(), self.nu(), self.steps + 1);
        Workspace {
            e: vec![0.0; nx * m],
            u: vec![0.0; nu * m],
            gx: vec![0.0; nx * m],
            gu: vec![0.0; nu * m],
            x: vec![0.0; nx * m.min(COST_CHUNK)],
            ubuf: if self.input_offset.is_some() {
                vec![0.0; nu * m.min(COST_CHUNK)]
            } else {
                Vec::new()
            },
            quadrature: trapezoid_weights(self.steps, self.plant.step),
            acl: ColMat::zeros(nx, nx),
            acl_tiled: PaddedMat::zeros(nx),
            aclt_tiled: PaddedMat::zeros(nx),
            structured: None,
            blocked: Blocked::for_size(nx, nu, self.steps),
            structured_active: false,
        }
    }

    /// Loads gain K (`nu x nx`) into the workspace: `A_cl = Ad - Bd K` and its transpose.
    /// Call once per gain, then [`Rollout::run`] for each start.
    pub fn load_gain(&self, gain: &ColMat, ws: &mut Workspace) {
        assert_eq!((gain.rows, gain.cols), (self.nu(), self.nx()), "gain shape");
        ws.structured_active = false;
        ws.acl.data.copy_from_slice(&self.plant.ad.data);
        gemm(ws.acl.view_mut(), true, self.plant.bd.view(), gain.view(), -1.0);
        ws.acl_tiled.load(&ws.acl.data, false);
        ws.aclt_tiled.load(&ws.acl.data, true);
        if let Some(b) = &mut ws.blocked {
            b.load(&ws.acl, &self.plant.bd);
        }
    }

    /// Writes `e_0 = x0 - x_e` into the first column and returns `max(1, |e_0|_inf)`.
    fn set_initial_error(&self, x0: &[f64], ws: &mut Workspace) -> f64 {
        let nx = self.nx();
        for (e, (x, g)) in ws.e[..nx].iter_mut().zip(x0.iter().zip(&self.goal)) {
            *e = x - g;
        }
        ws.e[..nx].iter().fold(1.0_f64, |m, v| m.max(v.abs()))
    }

    /// Simulates from `x0` with the gain loaded by [`Rollout::load_gain`] and returns
    /// the cost. With `grad = Some((g, w))`, adds `w * dJ/dK` to `g` (`nu x nx`).
    ///
    /// The horizon is taken in pieces of [`PASS_CHUNK`] grid points, forwards (recursion,
    /// `U = -K E`, cost terms, `K^T GU`) and then backwards (adjoint recursion,
    /// `Bd^T Lambda`, `V E^T`), so that each piece's columns are still in cache for every
    /// product that reads them.
    pub fn run(&self, gain: &ColMat, x0: &[f64], ws: &mut Workspace, mut grad: Option<(&mut ColMat, f64)>) -> Evaluation {
        if ws.structured_active {
            return self.run_structured(gain, x0, ws, grad);
        }
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        let m = n + 1;
        let entries = self.costs.entries();
        let limit = DIVERGENCE_FACTOR * self.set_initial_error(x0, ws);
        let writers = self.cost_writers(grad.is_some());
        let mut parts = vec![0.0; entries.len()];
        let blocked = match &mut ws.blocked {
            Some(b) if b.active => {
                if let Some(k) = b.forward(&ws.acl, &ws.acl_tiled, &mut ws.e, n, limit) {
                    return Evaluation::diverged(entries.len(), k);
                }
                true
            }
            _ => false,
        };
        for c0 in (0..m).step_by(PASS_CHUNK) {
            let c1 = (c0 + PASS_CHUNK).min(m);
            // e_{c0+1} ..= e_{c1}: the next piece's first column too (e_N at the end).
            let steps = c1.min(n) - c0;
            if !blocked {
                if let Some(k) = propagate_forward(&ws.acl_tiled, &mut ws.e[c0 * nx..], steps, limit) {
                    return Evaluation::diverged(entries.len(), c0 + k);
                }
            }
            // U = -K E
            gemm(
                columns_mut(&mut ws.u, nu, c0, c1 - c0),
                false,
                gain.view(),
                columns(&ws.e, nx, c0, c1 - c0),
                -1.0,
            );
            self.cost_pieces(ws, c0, c1, writers, &mut parts);
            if grad.is_some() {
                // sources: gx_k - K^T gu_k (lambda later takes their place).
                gemm(
                    columns_mut(&mut ws.gx, nx, c0, c1 - c0),
                    true,
                    gain.view().transpose(),
                    columns(&ws.gu, nu, c0, c1 - c0),
                    -1.0,
                );
            }
        }
        let total = parts.iter().sum();

        if let (Some((g, w)), true) = (&mut grad, blocked) {
            if let Some(b) = &mut ws.blocked {
                b.adjoint(&ws.acl, &ws.aclt_tiled, &self.plant.bd, &mut ws.gx, &mut ws.gu, n);
            }
            gemm(
                g.view_mut(),
                true,
                columns(&ws.gu, nu, 0, m),
                columns(&ws.e, nx, 0, m).transpose(),
                -*w,
            );
        } else if let Some((g, w)) = grad {
            for c0 in (0..m).step_by(PASS_CHUNK).rev() {
                let c1 = (c0 + PASS_CHUNK).min(m);
                // lambda_k for k in [c0, c1), from lambda_{c1} of the later piece
                // (lambda_N = its source).
                let steps = c1.min(n) - c0;
                propagate_adjoint(&ws.aclt_tiled, &mut ws.gx[c0 * nx..(c0 + steps + 1) * nx], steps);
                // v_k = gu_k + Bd^T lambda_{k+1}, k < N (in place of gu)
                self.add_input_adjoint(ws, c0, c1.min(n));
                gemm(
                    g.view_mut(),
                    true,
                    columns(&ws.gu, nu, c0, c1 - c0),
                    columns(&ws.e, nx, c0, c1 - c0).transpose(),
                    -w,
                );
            }
        }
        Evaluation {
            total,
            parts,
            diverged_at: None,
        }
    }

    /// `gu_k += Bd^T lambda_{k+1}` for `from <= k < to` (`to <= N`), with lambda in
    /// `ws.gx`: dJ/du_k for the open loop, the `v_k` of the gain gradient for the closed
    /// loop.
    fn add_input_adjoint(&self, ws: &mut Workspace, from: usize, to: usize) {
        let (nx, nu) = (self.nx(), self.nu());
        if to > from {
            gemm(
                columns_mut(&mut ws.gu, nu, from, to - from),
                true,
                self.plant.bd.view().transpose(),
                columns(&ws.gx, nx, from + 1, to - from),
                1.0,
            );
        }
    }

    /// Cost parts of the errors `ws.e` and inputs `ws.u`; with `gradient`, also the
    /// cost gradients in `ws.gx`, `ws.gu` (overwritten). Shared by the open loop and
    /// the structured closed loop.
    fn cost_parts(&self, ws: &mut Workspace, gradient: bool) -> Vec<f64> {
        let writers = self.cost_writers(gradient);
        let mut parts = vec![0.0; self.costs.entries().len()];
        self.cost_pieces(ws, 0, self.steps + 1, writers, &mut parts);
        parts
    }

    /// With a gradient wanted, the entries that overwrite gx and gu (see
    /// [`first_writers`]); `None` for a cost-only pass.
    fn cost_writers(&self, gradient: bool) -> Option<Writers> {
        gradient.then(|| first_writers(self.costs.entries()))
    }

    /// Adds the cost parts of grid points `c0..c1` to `parts`; with `writers` (a
    /// gradient pass), also writes the cost gradients of those columns in `ws.gx`,
    /// `ws.gu`. The points are taken in pieces of [`COST_CHUNK`]: the states
    /// `x = e + x_e` of a piece are formed in a small buffer and every term runs over the
    /// piece while it is in cache (the running terms are sums over the grid, so the
    /// pieces add up).
    fn cost_pieces(&self, ws: &mut Workspace, c0: usize, c1: usize, writers: Option<Writers>, parts: &mut [f64]) {
        let (nx, nu, m) = (self.nx(), self.nu(), self.steps + 1);
        let entries = self.costs.entries();
        for p0 in (c0..c1).step_by(COST_CHUNK) {
            let p1 = (p0 + COST_CHUNK).min(c1);
            let x = &mut ws.x[..(p1 - p0) * nx];
            add_to_columns(x, &ws.e[p0 * nx..p1 * nx], &self.goal);
            let inputs = match &self.input_offset {
                None => &ws.u[p0 * nu..p1 * nu],
                Some(ue) => {
                    let u = &mut ws.ubuf[..(p1 - p0) * nu];
                    add_to_columns(u, &ws.u[p0 * nu..p1 * nu], ue);
                    &*u
                }
            };
            let piece = Horizon {
                nx,
                nu,
                first: p0,
                states: x,
                inputs,
                weights: &ws.quadrature[p0..p1],
            };
            let (gx, gu) = (&mut ws.gx[p0 * nx..p1 * nx], &mut ws.gu[p0 * nu..p1 * nu]);
            // Without a term that writes all of gx (gu), the piece's columns are zeroed.
            if let Some((sx, su)) = writers {
                if sx.is_none() {
                    gx.fill(0.0);
                }
                if su.is_none() {
                    gu.fill(0.0);
                }
            }
            let grad = writers.map(|_| (gx, gu));
            accumulate(entries, &piece, grad, writers.unwrap_or((None, None)), p1 == m, parts);
        }
    }

    /// The states and inputs (absolute) of the rollout from `x0` under the state gain `gain`.
    pub fn trajectory(&self, gain: &ColMat, x0: &[f64]) -> Trajectory {
        let mut ws = self.workspace();
        self.load_gain(gain, &mut ws);
        let (nx, nu, m) = (self.nx(), self.nu(), self.steps + 1);
        self.set_initial_error(x0, &mut ws);
        // No bound: a diverging trajectory is returned as it is (its cost says inf).
        let _ = propagate_forward(&ws.acl_tiled, &mut ws.e, self.steps, f64::INFINITY);
        gemm(columns_mut(&mut ws.u, nu, 0, m), false, gain.view(), columns(&ws.e, nx, 0, m), -1.0);
        let mut states = ColMat {
            rows: nx,
            cols: m,
            data: ws.e,
        };
        for col in states.data.chunks_exact_mut(nx) {
            for (xi, gi) in col.iter_mut().zip(&self.goal) {
                *xi += gi;
            }
        }
        let mut inputs = ws.u;
        self.add_input_offset(&mut inputs);
        Trajectory {
            states,
            inputs: ColMat {
                rows: nu,
                cols: m,
                data: inputs,
            },
        }
    }
}

impl Rollout {
    /// Cost parts of a given trajectory (absolute states and applied inputs, `steps+1`
    /// columns each), e.g. one simulated on a perturbed plant.
    pub fn cost_of(&self, trajectory: &Trajectory) -> Evaluation {
        let (nx, nu) = (self.nx(), self.nu());
        assert_eq!(
            (trajectory.states.rows, trajectory.states.cols),
            (nx, self.steps + 1),
            "trajectory shape"
        );
        let weights = trapezoid_weights(self.steps, self.plant.step);
        let horizon = Horizon {
            nx,
            nu,
            first: 0,
            states: &trajectory.states.data,
            inputs: &trajectory.inputs.data,
            weights: &weights,
        };
        let mut parts = vec![0.0; self.costs.entries().len()];
        accumulate(self.costs.entries(), &horizon, None, (None, None), true, &mut parts);
        Evaluation::of_parts(parts, None, self.steps)
    }

    /// Simulates `x_{k+1} = Ad x_k + Bd (u_k + d_k)` from `x0`, with `u_k = u_e + v_k`,
    /// `v_k = input(k, e_k)` (`e_k = x_k - x_e`) and `d_k` column k of `disturbance`
    /// (`nu x steps`) when given. The trajectory holds the absolute states and inputs
    /// `u_k` (without `d_k`).
    pub fn simulate(&self, x0: &[f64], input: impl FnMut(usize, &[f64], &mut [f64]), disturbance: Option<&[f64]>) -> Trajectory {
        // The deviation v_k drives e (the equilibrium input cancels with x_e).
        self.simulate_with(x0, input, disturbance, |e, v, next| {
            next.fill(0.0);
            matvec_add(next, &self.plant.ad.data, e, 1.0);
            matvec_add(next, &self.plant.bd.data, v, 1.0);
        })
    }

    /// [`Rollout::simulate`] on the plant `dynamics` (see [`crate::model::Dynamics`]) in
    /// place of the rollout's own; the error of [`Rollout::check_dynamics`] for a plant of
    /// other sizes or another step, and of a start or disturbance of the wrong length.
    pub fn simulate_through(
        &self,
        dynamics: &dyn crate::model::Dynamics,
        x0: &[f64],
        input: impl FnMut(usize, &[f64], &mut [f64]),
        disturbance: Option<&[f64]>,
    ) -> crate::error::Result<Trajectory> {
        self.check_dynamics(dynamics)?;
        if x0.len() != self.nx() {
            return Err(crate::error::Error::shape(
                "start state",
                format!("{} entries", self.nx()),
                x0.len().to_string(),
            ));
        }
        if let Some(d) = disturbance.filter(|d| d.len() != self.nu() * self.steps) {
            return Err(crate::error::Error::shape(
                "input disturbance",
                format!("{} entries (nu x steps)", self.nu() * self.steps),
                d.len().to_string(),
            ));
        }
        let mut lin = self.step_buffers();
        Ok(self.simulate_with(x0, input, disturbance, |e, v, next| {
            self.step_through(dynamics, e, v, next, &mut lin)
        }))
    }

    /// The simulation of [`Rollout::simulate`] with the step in deviations
    /// `step(e_k, v_k + d_k, e_{k+1})`.
    fn simulate_with(
        &self,
        x0: &[f64],
        mut input: impl FnMut(usize, &[f64], &mut [f64]),
        disturbance: Option<&[f64]>,
        mut step: impl FnMut(&[f64], &[f64], &mut [f64]),
    ) -> Trajectory {
        let (nx, nu, n) = (self.nx(), self.nu(), self.steps);
        let mut states = ColMat::zeros(nx, n + 1);
        let mut inputs = ColMat::zeros(nu, n + 1);
        let mut e: Vec<f64> = x0.iter().zip(&self.goal).map(|(a, b)| a - b).collect();
        let mut next = vec![0.0; nx];
        let mut applied = vec![0.0; nu];
        for k in 0..=n {
            let u = &mut inputs.data[k * nu..(k + 1) * nu];
            input(k, &e, u);
            for ((x, ei), g) in states.data[k * nx..(k + 1) * nx].iter_mut().zip(&e).zip(&self.goal) {
                *x = ei + g;
            }
            if k == n {
                break;
            }
            applied.copy_from_slice(u);
            if let Some(d) = disturbance {
                for (a, di) in applied.iter_mut().zip(&d[k * nu..(k + 1) * nu]) {
                    *a += di;
                }
            }
            step(&e, &applied, &mut next);
            std::mem::swap(&mut e, &mut next);
        }
        self.add_input_offset(&mut inputs.data);
        Trajectory { states, inputs }
    }
}

/// The entries (if any) whose `assign` writes all of gx and all of gu.
type Writers = (Option<usize>, Option<usize>);

/// The first running entries whose terms write all of gx and all of gu.
fn first_writers(entries: &[Entry]) -> Writers {
    let running = |i: &usize| entries[*i].stage == Stage::Running;
    let sx = (0..entries.len()).filter(running).find(|&i| entries[i].term.covers().states);
    let su = (0..entries.len()).filter(running).find(|&i| entries[i].term.covers().inputs);
    (sx, su)
}

/// Adds every running entry's part over `horizon` (a piece of the grid) to `parts`, and
/// with `last` (the piece ends at the final grid point) every terminal entry's part at
/// its last column. With `grad`, adds the gradients into the piece's columns; the
/// entries in `writers` (see [`first_writers`]) run first and overwrite the buffers they
/// cover.
fn accumulate(
    entries: &[Entry],
    horizon: &Horizon<'_>,
    mut grad: Option<(&mut [f64], &mut [f64])>,
    writers: Writers,
    last: bool,
    parts: &mut [f64],
) {
    let nx = horizon.nx;
    let m = horizon.weights.len();
    let end = (m - 1) * nx..m * nx;
    let writes = |i: usize| writers.0 == Some(i) || writers.1 == Some(i);
    let first = [writers.0, writers.1.filter(|&s| writers.0 != Some(s))];
    let order = first.into_iter().flatten().chain((0..entries.len()).filter(|&i| !writes(i)));
    for i in order {
        let entry = &entries[i];
        let w = entry.weight;
        let g = grad.as_mut().map(|(gx, gu)| (&mut gx[..], &mut gu[..]));
        parts[i] += w * match (entry.stage, g) {
            (Stage::Running, g) if writes(i) => entry.term.assign(horizon, w, g),
            (Stage::Running, g) => entry.term.accumulate(horizon, w, g),
            (Stage::Terminal, _) if !last => continue,
            (Stage::Terminal, None) => entry.term.value(&horizon.states[end.clone()], &[]),
            (Stage::Terminal, Some((gx, _))) => {
                entry
                    .term
                    .value_and_gradient(&horizon.states[end.clone()], &[], w, &mut gx[end.clone()], &mut [])
            }
        };
    }
}
