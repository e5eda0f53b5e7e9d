//! `J_h` of a static gain and of an open-loop input sequence on a plant given as a
//! [`Dynamics`] (a nonlinear plant, e.g. a [`crate::model::VectorField`] under
//! [`crate::model::Rk4`]), as [`Objective`]s: every first-order solver of
//! [`crate::solvers`] takes them as it takes [`super::FeedbackGain`] and
//! [`super::OpenLoop`].
//!
//! The cost, the grid, the goal, the equilibrium input and the starts are those of a
//! [`crate::problem::Problem`] (its `[plant]` gives the sizes, the grid step and, for a
//! warm start, the linearisation); only the step `x_{k+1} = F(x_k, u_k)` is the given
//! plant's, through the per-step passes of
//! [`Rollout::run_feedback_through`]. The gradients are the exact discrete adjoints of
//! those passes (their module docs; a test checks them against central differences).
//! Both have the Gauss-Newton model's product (the residuals' Jacobian through the
//! steps' Jacobians), so `gauss-newton` runs on them on any plant; and, on a plant that
//! supplies its second derivatives ([`Dynamics::second_order`]: the LTI plant, a
//! [`crate::model::VectorField`] under [`crate::model::Rk4`] that supplies its own),
//! the exact Hessian's (forward-over-adjoint through the steps, the plant's curvature
//! included: [`Rollout::hessian_feedback_through`]), so `newton-tr` and the
//! certificates ([`crate::synthesis::certify_nonlinear`]) run on them too. On a plant
//! without second derivatives they are refused, saying so.

use super::{Curvature, GainBreakdown, GainSolution, Objective};
use crate::error::{Error, Result};
use crate::linalg::{columns_mut, gemm, ColMat};
use crate::model::Dynamics;
use crate::rollout::{Evaluation, Linearisation, RiccatiCoordinates, Rollout, TangentWorkspace, Trajectory, Workspace};
use std::sync::{Arc, Mutex};

/// The buffers of one evaluation.
struct Buffers {
    ws: Workspace,
    lin: Linearisation,
    /// The state gain `K C` (output feedback only, else empty).
    ks: ColMat,
    /// The gradient with respect to the state gain (`nu x nx`).
    gs: ColMat,
    /// The buffers of a Gauss-Newton product, made at the first.
    tangent: Option<TangentWorkspace>,
}

/// `Ok` for the Gauss-Newton model, or the exact Hessian on a plant with second
/// derivatives, and a cost whose terms have second derivatives; the error that says why
/// not, else.
fn check_curvature(rollout: &Rollout, dynamics: &dyn Dynamics, curvature: Curvature) -> Result<()> {
    if curvature == Curvature::Exact && !dynamics.second_order() {
        return Err(Error::invalid(
            crate::rollout::DYNAMICS,
            "second_order",
            "this plant supplies no second derivatives (Dynamics::second_order is false), so its cost has the Gauss-Newton product only (gauss-newton); newton-tr and the certificates need the exact one",
        ));
    }
    if let Some(name) = rollout.first_order_only() {
        return Err(Error::invalid(
            "cost",
            name,
            "this term has no second derivatives (CostTerm::second_order is false), so the cost has no Hessian-vector product",
        ));
    }
    Ok(())
}

/// Bytes of one [`Buffers`] (the workspace and the per-step Jacobians).
fn buffer_bytes(r: &Rollout) -> f64 {
    let (nx, nu, n) = (r.nx() as f64, r.nu() as f64, r.steps as f64);
    crate::memory::workspace_bytes(r.nx(), r.nu(), r.steps) + 8.0 * nx * (nx + nu) * n
}

/// Refuses a rollout whose buffers (one set per core) would not fit.
fn check_memory(r: &Rollout, sets: usize) -> Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let at_once = sets.clamp(1, cores);
    crate::memory::Estimate::default()
        .add(
            format!(
                "{at_once} rollout workspace(s) with per-step Jacobians of {} states x {} grid points",
                r.nx(),
                r.steps + 1
            ),
            at_once as f64 * buffer_bytes(r),
        )
        .check(crate::memory::available_bytes(), "shorten the horizon or lengthen the step")
}

/// The base passes (one per start) of the last point whose Gauss-Newton products were
/// asked for, and their mean cost: further products at that point (a CG solve) cost one
/// tangent pass each and call the plant no more (a plant written in Python is not
/// called at all).
struct ProductBase {
    /// The point: the state gain's entries, or the inputs.
    at: Vec<f64>,
    passes: Vec<Buffers>,
    total: f64,
}

/// True when the base passes of `starts` starts fit the cache's budget
/// ([`super::HESSIAN_CACHE_BYTES`], as [`super::FeedbackGain`]'s); else each product
/// redoes them start by start in one set of buffers.
fn cacheable(r: &Rollout, starts: usize) -> bool {
    starts as f64 * buffer_bytes(r) <= super::HESSIAN_CACHE_BYTES
}

/// A pool of [`Buffers`], one per thread that evaluates at once.
struct Pool {
    free: Mutex<Vec<Buffers>>,
}

impl Pool {
    fn new() -> Self {
        Pool {
            free: Mutex::new(Vec::new()),
        }
    }

    fn with<R>(&self, make: impl FnOnce() -> Buffers, f: impl FnOnce(&mut Buffers) -> R) -> R {
        let mut b = self.free.lock().ok().and_then(|mut p| p.pop()).unwrap_or_else(make);
        let r = f(&mut b);
        if let Ok(mut p) = self.free.lock() {
            p.push(b);
        }
        r
    }
}

/// Mean `J_h` over the starts of the static (state or output) feedback
/// `u = u_e - K C (x - x_e)` on the plant `dynamics`. Parameters are the free entries of
/// K (`nu x ny`, column-major order; every entry without a mask, see
/// [`NonlinearFeedback::with_mask`]), the fixed ones zero.
pub struct NonlinearFeedback {
    dynamics: Arc<dyn Dynamics>,
    rollout: Rollout,
    output: Option<ColMat>,
    starts: Vec<Vec<f64>>,
    /// The column-major indices of the free entries; `None` = all.
    free: Option<Vec<usize>>,
    pool: Pool,
    /// The base passes of the last state gain whose products were asked for.
    products: Mutex<Option<ProductBase>>,
}

impl std::fmt::Debug for NonlinearFeedback {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NonlinearFeedback")
            .field("nx", &self.rollout.nx())
            .field("nu", &self.rollout.nu())
            .field("steps", &self.rollout.steps)
            .field("starts", &self.starts.len())
            .finish()
    }
}

impl NonlinearFeedback {
    /// The objective of `rollout`'s cost and grid on `dynamics` (same sizes and grid
    /// step, [`Rollout::check_dynamics`]) from `starts`, with the output map `output`
    /// (`ny x nx`; `None` is state feedback).
    pub fn new(dynamics: Arc<dyn Dynamics>, rollout: Rollout, output: Option<ColMat>, starts: Vec<Vec<f64>>) -> Result<Self> {
        rollout.check_dynamics(dynamics.as_ref())?;
        if starts.is_empty() {
            return Err(Error::invalid("starts", "starts", "expected at least one start, found none"));
        }
        if let Some(s) = starts.iter().find(|s| s.len() != rollout.nx()) {
            return Err(Error::shape(
                "start state",
                format!("{} entries", rollout.nx()),
                s.len().to_string(),
            ));
        }
        if let Some(c) = &output {
            if c.cols != rollout.nx() || c.rows == 0 {
                return Err(Error::shape(
                    "output map C",
                    format!("ny x {} with ny >= 1", rollout.nx()),
                    format!("{} x {}", c.rows, c.cols),
                ));
            }
        }
        check_memory(&rollout, starts.len())?;
        Ok(NonlinearFeedback {
            dynamics,
            rollout,
            output,
            starts,
            free: None,
            pool: Pool::new(),
            products: Mutex::new(None),
        })
    }

    /// The same objective over the entries of K where `mask` (`nu x ny`, column-major)
    /// is true (a decentralised or otherwise structured gain); the others are fixed at 0.
    pub fn with_mask(mut self, mask: &[bool]) -> Result<Self> {
        let (nu, ny) = self.gain_shape();
        if mask.len() != nu * ny {
            return Err(Error::shape(
                "gain mask",
                format!("{} entries ({nu} x {ny})", nu * ny),
                mask.len().to_string(),
            ));
        }
        self.free = Some((0..mask.len()).filter(|&i| mask[i]).collect());
        Ok(self)
    }

    /// The parameters of a full gain (its free entries).
    pub fn params(&self, gain: &ColMat) -> Vec<f64> {
        match &self.free {
            None => gain.data.clone(),
            Some(f) => f.iter().map(|&i| gain.data[i]).collect(),
        }
    }

    /// The mean cost of a full gain and its gradient with respect to every entry of K
    /// (fixed ones included).
    pub fn cost_and_full_gradient(&self, gain: &ColMat, grad: &mut ColMat) -> f64 {
        Self::mean(&self.evaluate(gain, Some(&mut grad.data)), self.starts.len())
    }

    /// The rollout (cost terms, grid, goal).
    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }

    /// The design starts.
    pub fn starts(&self) -> &[Vec<f64>] {
        &self.starts
    }

    /// `Ok` when this objective has the Hessian-vector products of `curvature` (the exact
    /// ones need the plant's second derivatives; both, every cost term's); else the
    /// error that says why not (what a second-order method would end on).
    pub fn check_curvature(&self, curvature: Curvature) -> Result<()> {
        check_curvature(&self.rollout, self.dynamics.as_ref(), curvature)
    }

    /// The output map `C` (`ny x nx`; `None` for state feedback).
    pub fn output(&self) -> Option<&ColMat> {
        self.output.as_ref()
    }

    /// The column-major indices into K of the free entries (the parameters' order).
    pub fn free_entries(&self) -> Vec<usize> {
        let (nu, ny) = self.gain_shape();
        self.free.clone().unwrap_or_else(|| (0..nu * ny).collect())
    }

    /// `Ok` when `gain` has the gain's shape and zeros where the mask fixes K; else the
    /// error naming `source` and `field`.
    pub fn check_gain(&self, gain: &ColMat, source: &str, field: &str) -> Result<()> {
        let (nu, ny) = self.gain_shape();
        if (gain.rows, gain.cols) != (nu, ny) {
            return Err(Error::invalid(
                source,
                field,
                format!("expected a {nu} x {ny} gain, found {} x {}", gain.rows, gain.cols),
            ));
        }
        let mut free = vec![self.free.is_none(); gain.data.len()];
        self.free.iter().flatten().for_each(|&i| free[i] = true);
        if gain.data.iter().zip(&free).any(|(v, f)| !f && *v != 0.0) {
            return Err(Error::invalid(source, field, "expected zeros where the mask fixes K"));
        }
        Ok(())
    }

    /// The gain's shape `(nu, ny)`.
    pub fn gain_shape(&self) -> (usize, usize) {
        (self.rollout.nu(), self.output.as_ref().map_or(self.rollout.nx(), |c| c.rows))
    }

    /// The gain (`nu x ny`) of the parameters `p`.
    pub fn gain(&self, p: &[f64]) -> ColMat {
        let (nu, ny) = self.gain_shape();
        match &self.free {
            None => ColMat {
                rows: nu,
                cols: ny,
                data: p.to_vec(),
            },
            Some(f) => {
                let mut k = ColMat::zeros(nu, ny);
                f.iter().zip(p).for_each(|(&i, &v)| k.data[i] = v);
                k
            }
        }
    }

    /// `full`'s free entries into `out`.
    fn gather(&self, full: &[f64], out: &mut [f64]) {
        match &self.free {
            None => out.copy_from_slice(full),
            Some(f) => f.iter().zip(out).for_each(|(&i, o)| *o = full[i]),
        }
    }

    fn buffers(&self) -> Buffers {
        let (nu, nx) = (self.rollout.nu(), self.rollout.nx());
        let state = if self.output.is_some() { (nu, nx) } else { (0, 0) };
        Buffers {
            ws: self.rollout.workspace(),
            lin: self.rollout.linearisation(),
            ks: ColMat::zeros(state.0, state.1),
            gs: ColMat::zeros(nu, nx),
            tangent: None,
        }
    }

    /// Every start's evaluation under the gain `k` (`nu x ny`) up to the first that
    /// diverged, and with `grad` the mean's gradient (zero when a start diverged).
    fn evaluate(&self, k: &ColMat, grad: Option<&mut [f64]>) -> Vec<Evaluation> {
        self.pool.with(
            || self.buffers(),
            |b| {
                let ks = match &self.output {
                    None => k,
                    Some(c) => {
                        gemm(b.ks.view_mut(), false, k.view(), c.view(), 1.0);
                        &b.ks
                    }
                };
                let w = 1.0 / self.starts.len() as f64;
                b.gs.data.fill(0.0);
                let mut evals = Vec::with_capacity(self.starts.len());
                for x0 in &self.starts {
                    let g = grad.is_some().then_some((&mut b.gs, w));
                    let ev = self
                        .rollout
                        .run_feedback_through(self.dynamics.as_ref(), ks, x0, &mut b.ws, &mut b.lin, g);
                    let diverged = ev.diverged_at.is_some();
                    evals.push(ev);
                    if diverged {
                        break;
                    }
                }
                if let Some(g) = grad {
                    let (nu, ny) = self.gain_shape();
                    if evals.iter().any(|e| e.diverged_at.is_some()) {
                        g.fill(0.0);
                    } else if let Some(c) = &self.output {
                        // dJ/dK = dJ/d(KC) C'.
                        gemm(columns_mut(g, nu, 0, ny), false, b.gs.view(), c.view().transpose(), 1.0);
                    } else {
                        g.copy_from_slice(&b.gs.data);
                    }
                }
                evals
            },
        )
    }

    /// The mean cost of the gain and its parts, per start (a diverged start is `+inf`).
    pub fn breakdown(&self, gain: &ColMat) -> GainBreakdown {
        let evals = self.evaluate(gain, None);
        let m = self.starts.len() as f64;
        let nparts = self.rollout.costs.entries().len();
        let diverged = evals.len() < self.starts.len() || evals.iter().any(|e| e.diverged_at.is_some());
        let parts = (0..nparts)
            .map(|i| {
                if diverged {
                    f64::INFINITY
                } else {
                    evals.iter().map(|e| e.parts[i]).sum::<f64>() / m
                }
            })
            .collect();
        let total = if diverged {
            f64::INFINITY
        } else {
            evals.iter().map(|e| e.total).sum::<f64>() / m
        };
        GainBreakdown {
            parts,
            total,
            starts: evals,
        }
    }

    /// The cost of a full gain on other starts (e.g. held-out ones); an error when a
    /// start has the wrong size or there is none.
    pub fn breakdown_on(&self, gain: &ColMat, starts: &[Vec<f64>]) -> Result<GainBreakdown> {
        let on = NonlinearFeedback::new(self.dynamics.clone(), self.rollout.clone(), self.output.clone(), starts.to_vec())?;
        Ok(on.breakdown(gain))
    }

    /// The closed-loop trajectory (absolute states and inputs) from every start.
    pub fn trajectories(&self, gain: &ColMat) -> Vec<Trajectory> {
        let ks = match &self.output {
            None => gain.clone(),
            Some(c) => crate::problem::state_gain(Some(c), gain),
        };
        let mut b = self.buffers();
        self.starts
            .iter()
            .map(|x0| {
                let _ = self
                    .rollout
                    .run_feedback_through(self.dynamics.as_ref(), &ks, x0, &mut b.ws, &mut b.lin, None);
                self.rollout.trajectory_of(&b.ws)
            })
            .collect()
    }

    /// The base pass of start `x0` under the state gain `ks` into `b` (the Jacobians
    /// kept for Gauss-Newton products); its cost, or the error of a diverged loop.
    fn base_pass(&self, ks: &ColMat, x0: &[f64], b: &mut Buffers, w: f64) -> Result<f64> {
        b.gs.data.fill(0.0);
        let ev = self
            .rollout
            .run_feedback_through(self.dynamics.as_ref(), ks, x0, &mut b.ws, &mut b.lin, Some((&mut b.gs, w)));
        match ev.diverged_at {
            Some(step) => Err(diverged(step)),
            None => Ok(ev.total),
        }
    }

    fn mean(evals: &[Evaluation], starts: usize) -> f64 {
        if evals.len() < starts || evals.iter().any(|e| e.diverged_at.is_some()) {
            return f64::INFINITY;
        }
        evals.iter().map(|e| e.total).sum::<f64>() / starts as f64
    }
}

impl Objective for NonlinearFeedback {
    type Solution = GainSolution;

    fn dim(&self) -> usize {
        let (nu, ny) = self.gain_shape();
        self.free.as_ref().map_or(nu * ny, Vec::len)
    }

    fn cost(&self, p: &[f64]) -> f64 {
        Self::mean(&self.evaluate(&self.gain(p), None), self.starts.len())
    }

    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        if self.free.is_none() {
            return Self::mean(&self.evaluate(&self.gain(p), Some(grad)), self.starts.len());
        }
        let (nu, ny) = self.gain_shape();
        let mut full = vec![0.0; nu * ny];
        let j = Self::mean(&self.evaluate(&self.gain(p), Some(&mut full)), self.starts.len());
        self.gather(&full, grad);
        j
    }

    fn solution(&self, p: &[f64]) -> GainSolution {
        let gain = self.gain(p);
        let breakdown = self.breakdown(&gain);
        GainSolution { gain, breakdown }
    }

    /// The exact Hessian's product or the Gauss-Newton model's
    /// ([`Rollout::hessian_feedback_through`], mean over the starts; output feedback `H
    /// dK = H_s[dK C] C'`). The base passes of the last gain are kept (`ProductBase`), so
    /// the products of a CG solve cost one tangent pass each and call the plant only for
    /// its second derivatives (the Gauss-Newton product not at all).
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: Curvature) -> Result<f64> {
        let (nu, ny) = self.gain_shape();
        let mut full = ColMat::zeros(nu, ny);
        let total = self.hessian_product_full(&self.gain(p), &self.gain(v), curvature, &mut full)?;
        self.gather(&full.data, hv);
        Ok(total)
    }
}

impl NonlinearFeedback {
    /// The mean cost at the gain `gain` (`nu x ny`) and into `out` (same shape) the
    /// Hessian-vector product along `direction` over every entry of K, fixed ones
    /// included (as [`NonlinearFeedback::cost_and_full_gradient`]; the
    /// [`Objective::hessian_product`] is its free entries).
    pub fn hessian_product_full(&self, gain: &ColMat, direction: &ColMat, curvature: Curvature, out: &mut ColMat) -> Result<f64> {
        let (nu, ny) = self.gain_shape();
        for (m, what) in [(gain, "gain"), (direction, "direction"), (&*out, "product")] {
            if (m.rows, m.cols) != (nu, ny) {
                return Err(Error::shape(what, format!("{nu} x {ny}"), format!("{} x {}", m.rows, m.cols)));
            }
        }
        check_curvature(&self.rollout, self.dynamics.as_ref(), curvature)?;
        let state = |k: &ColMat| crate::problem::state_gain(self.output.as_ref(), k);
        let (ks, dks) = (state(gain), state(direction));
        let (nu, nx) = (self.rollout.nu(), self.rollout.nx());
        let w = 1.0 / self.starts.len() as f64;
        let mut hs = ColMat::zeros(nu, nx);
        let mut product = |b: &mut Buffers| {
            let tw = b.tangent.get_or_insert_with(|| self.rollout.tangent_workspace());
            let plant = self.dynamics.as_ref();
            self.rollout
                .hessian_feedback_through(plant, &ks, &dks, &b.ws, &b.lin, tw, &mut hs, w, curvature);
        };
        let total = if cacheable(&self.rollout, self.starts.len()) {
            let mut guard = self.products.lock().map_err(|_| Error::Solver("product cache poisoned".into()))?;
            if !matches!(&*guard, Some(c) if c.at == ks.data) {
                let mut passes = guard.take().map(|c| c.passes).unwrap_or_default();
                passes.resize_with(self.starts.len(), || self.buffers());
                let mut total = 0.0;
                for (x0, b) in self.starts.iter().zip(&mut passes) {
                    total += w * self.base_pass(&ks, x0, b, w)?;
                }
                *guard = Some(ProductBase {
                    at: ks.data.clone(),
                    passes,
                    total,
                });
            }
            let c = guard.as_mut().expect("just filled");
            c.passes.iter_mut().for_each(&mut product);
            c.total
        } else {
            self.pool.with(
                || self.buffers(),
                |b| {
                    let mut total = 0.0;
                    for x0 in &self.starts {
                        total += w * self.base_pass(&ks, x0, b, w)?;
                        product(b);
                    }
                    Ok::<f64, Error>(total)
                },
            )?
        };
        let (_, ny) = self.gain_shape();
        match &self.output {
            None => out.data.copy_from_slice(&hs.data),
            Some(c) => gemm(columns_mut(&mut out.data, nu, 0, ny), false, hs.view(), c.view().transpose(), 1.0),
        }
        Ok(total)
    }
}

/// The error of a product at a point whose closed loop diverges.
fn diverged(step: usize) -> Error {
    Error::Solver(format!("the closed loop diverges at step {step}: no Hessian-vector product there"))
}

/// `J_h` of a free input sequence from one start on the plant `dynamics`. Parameters
/// are the input deviations `v_k = u_k - u_e`, column-major `nu x (steps+1)`.
pub struct NonlinearOpenLoop {
    dynamics: Arc<dyn Dynamics>,
    rollout: Rollout,
    start: Vec<f64>,
    /// With [`NonlinearOpenLoop::with_riccati_coordinates`], the parameters are their `w`.
    coordinates: Option<RiccatiCoordinates>,
    pool: Pool,
    /// The base pass of the last inputs whose products were asked for.
    products: Mutex<Option<ProductBase>>,
}

impl std::fmt::Debug for NonlinearOpenLoop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NonlinearOpenLoop")
            .field("nx", &self.rollout.nx())
            .field("nu", &self.rollout.nu())
            .field("steps", &self.rollout.steps)
            .finish()
    }
}

/// An input sequence on a [`Dynamics`] with its states and cost.
#[derive(Clone, Debug)]
pub struct NonlinearOpenLoopSolution {
    /// Absolute states and inputs.
    pub trajectory: Trajectory,
    pub evaluation: Evaluation,
}

impl NonlinearOpenLoop {
    /// The objective of `rollout`'s cost and grid on `dynamics` from `start`.
    pub fn new(dynamics: Arc<dyn Dynamics>, rollout: Rollout, start: Vec<f64>) -> Result<Self> {
        rollout.check_dynamics(dynamics.as_ref())?;
        if start.len() != rollout.nx() {
            return Err(Error::shape(
                "start state",
                format!("{} entries", rollout.nx()),
                start.len().to_string(),
            ));
        }
        check_memory(&rollout, 1)?;
        Ok(NonlinearOpenLoop {
            dynamics,
            rollout,
            start,
            coordinates: None,
            pool: Pool::new(),
            products: Mutex::new(None),
        })
    }

    /// Parametrises the inputs by Riccati coordinates `c` of the linearisation's
    /// quadratic terms ([`crate::problem::Problem::riccati_coordinates`]) closed around
    /// the plant itself, `v_k = C_k w_k - K_k e_k` ([`Rollout::run_riccati_through`]): the
    /// same minima, and on a plant whose equilibrium is unstable the LQR gains keep the
    /// simulated trajectories bounded, so single shooting does not crawl. Hessian-vector
    /// products stay in the inputs themselves (they refuse such an objective). `c` must
    /// be of this rollout's sizes and horizon.
    pub fn with_riccati_coordinates(mut self, c: RiccatiCoordinates) -> Result<Self> {
        if !c.fits(&self.rollout) {
            return Err(Error::invalid(
                "open loop",
                "coordinates",
                "expected the Riccati coordinates of this problem's sizes and horizon",
            ));
        }
        self.coordinates = Some(c);
        Ok(self)
    }

    /// The Riccati coordinates, if the parameters are in them.
    pub fn coordinates(&self) -> Option<&RiccatiCoordinates> {
        self.coordinates.as_ref()
    }

    /// The parameters that produce the input deviations `inputs` (the deviations
    /// themselves without coordinates).
    pub fn params_of(&self, inputs: &[f64]) -> Result<Vec<f64>> {
        match &self.coordinates {
            None => Ok(inputs.to_vec()),
            Some(c) => self.rollout.riccati_params_through(self.dynamics.as_ref(), c, inputs, &self.start),
        }
    }

    /// The input deviations the parameters `p` produce (the inverse of
    /// [`NonlinearOpenLoop::params_of`]).
    pub fn inputs_of(&self, p: &[f64]) -> Vec<f64> {
        match &self.coordinates {
            None => p.to_vec(),
            Some(c) => self.pool.with(
                || self.buffers(),
                |b| {
                    self.rollout
                        .run_riccati_through(self.dynamics.as_ref(), c, p, &self.start, &mut b.ws, &mut b.lin, None);
                    b.ws.input_deviations().to_vec()
                },
            ),
        }
    }

    /// The rollout (cost terms, grid, goal).
    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }

    /// The start.
    pub fn start(&self) -> &[f64] {
        &self.start
    }

    /// The plant.
    pub fn dynamics(&self) -> &dyn Dynamics {
        self.dynamics.as_ref()
    }

    /// The cost parts of the input deviations `v`.
    pub fn evaluate(&self, v: &[f64]) -> Evaluation {
        self.run(v, None, false).0
    }

    /// How far the cost of the input deviations `deviations`, simulated open loop
    /// through the plant (whatever the coordinates), moves when every input and the
    /// start move by one rounding unit: `rho` of [`super::rounding`].
    pub fn rounding_sensitivity(&self, deviations: &[f64]) -> f64 {
        let mut absolute = deviations.to_vec();
        self.rollout.add_input_offset(&mut absolute);
        self.pool.with(
            || self.buffers(),
            |b| {
                super::rounding::rounding_sensitivity(&absolute, deviations, &self.start, |v, x| {
                    self.rollout
                        .run_open_loop_through(self.dynamics.as_ref(), v, x, &mut b.ws, &mut b.lin, None)
                        .total
                })
            },
        )
    }

    fn buffers(&self) -> Buffers {
        Buffers {
            ws: self.rollout.workspace(),
            lin: self.rollout.linearisation(),
            ks: ColMat::zeros(0, 0),
            gs: ColMat::zeros(0, 0),
            tangent: None,
        }
    }

    /// The evaluation of `v` (with `grad`, its gradient), and with `trajectory` the
    /// trajectory it simulated.
    fn run(&self, v: &[f64], grad: Option<&mut [f64]>, trajectory: bool) -> (Evaluation, Option<Trajectory>) {
        self.pool.with(
            || self.buffers(),
            |b| {
                let ev = match &self.coordinates {
                    None => self
                        .rollout
                        .run_open_loop_through(self.dynamics.as_ref(), v, &self.start, &mut b.ws, &mut b.lin, grad),
                    Some(c) => self
                        .rollout
                        .run_riccati_through(self.dynamics.as_ref(), c, v, &self.start, &mut b.ws, &mut b.lin, grad),
                };
                (ev, trajectory.then(|| self.rollout.trajectory_of(&b.ws)))
            },
        )
    }
}

impl Objective for NonlinearOpenLoop {
    type Solution = NonlinearOpenLoopSolution;

    fn dim(&self) -> usize {
        self.rollout.nu() * (self.rollout.steps + 1)
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.run(p, None, false).0.total
    }

    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        let ev = self.run(p, Some(&mut *grad), false).0;
        if ev.diverged_at.is_some() {
            grad.fill(0.0);
        }
        ev.total
    }

    fn solution(&self, p: &[f64]) -> NonlinearOpenLoopSolution {
        let (evaluation, trajectory) = self.run(p, None, true);
        NonlinearOpenLoopSolution {
            trajectory: trajectory.expect("asked for"),
            evaluation,
        }
    }

    /// The exact Hessian's product or the Gauss-Newton model's
    /// ([`Rollout::hessian_open_loop_through`]), the base pass of the last inputs (with
    /// its adjoint) kept as for the feedback.
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: Curvature) -> Result<f64> {
        check_curvature(&self.rollout, self.dynamics.as_ref(), curvature)?;
        if self.coordinates.is_some() {
            return Err(Error::invalid(
                "open loop",
                "coordinates",
                "Hessian-vector products through a nonlinear plant are in the inputs themselves, not in Riccati coordinates (closed around the plant, the map to the inputs is not affine)",
            ));
        }
        let mut guard = self.products.lock().map_err(|_| Error::Solver("product cache poisoned".into()))?;
        if !matches!(&*guard, Some(c) if c.at == p) {
            let mut b = guard
                .take()
                .and_then(|c| c.passes.into_iter().next())
                .unwrap_or_else(|| self.buffers());
            let mut gradient = vec![0.0; p.len()];
            let ev = self
                .rollout
                .run_open_loop_through(self.dynamics.as_ref(), p, &self.start, &mut b.ws, &mut b.lin, Some(&mut gradient));
            if let Some(step) = ev.diverged_at {
                return Err(diverged(step));
            }
            *guard = Some(ProductBase {
                at: p.to_vec(),
                passes: vec![b],
                total: ev.total,
            });
        }
        let c = guard.as_mut().expect("just filled");
        let b = &mut c.passes[0];
        let tw = b.tangent.get_or_insert_with(|| self.rollout.tangent_workspace());
        self.rollout
            .hessian_open_loop_through(self.dynamics.as_ref(), v, &b.ws, &b.lin, tw, hv, curvature);
        Ok(c.total)
    }
}
