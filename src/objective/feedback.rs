//! Static feedback `u = u_e - K C (x - x_e)` as an [`Objective`]: state feedback
//! (C = I) or output feedback (K is `nu x ny`).
//!
//! Output feedback is the state gain `K_s = K C` for the rollout, and by the chain rule
//! `dJ/dK = (dJ/dK_s) C'` (spec §8): the state-feedback adjoint gradient times `C'`.

use super::Objective;
use crate::cost::Curvature;
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::rollout::{BlockPattern, Evaluation, LqHorizon, Reduction, Rollout, TangentWorkspace, Trajectory, Workspace};
use std::sync::Mutex;

/// Mean of `J_h` over several starts as a function of the free entries of K.
///
/// Parameters are the entries of K (`nu x ny`) whose mask entry is true, in
/// column-major order (all inputs of output 0, then output 1, ...). Fixed entries are
/// zero.
#[derive(Debug)]
pub struct FeedbackGain {
    rollout: Rollout,
    starts: Vec<Vec<f64>>,
    /// C (`ny x nx`) of output feedback; `None` is state feedback.
    output: Option<ColMat>,
    /// Column-major indices into K of the free entries.
    free: Vec<usize>,
    /// Tied parameters ([`FeedbackGain::with_ties`]): the class they span (membership
    /// and projection of gains) and the columns of the linear map to K.
    tied: Option<(crate::problem::Ties, Groups)>,
    /// The robot blocks of K the mask frees, when the rollout knows the plant's block
    /// structure.
    pattern: Option<BlockPattern>,
    /// The LQ cost by doubling, when the cost is only Q, R, N, S and that pays (the
    /// cost and gradient then skip the rollout; breakdowns still simulate).
    lq: Option<LqHorizon>,
    /// Workspace, gain and gradient buffers (`nu x ny`), and for output feedback the
    /// state gain and its gradient (`nu x nx`).
    pool: Mutex<Vec<Buffers>>,
    /// The base passes of the last gain whose Hessian products were asked for.
    hessian_cache: Mutex<Option<HessianCache>>,
    /// Bytes the cache may take (default [`HESSIAN_CACHE_BYTES`]).
    hessian_cache_limit: f64,
    /// Products run on the coordinates the base pass reaches ([`Rollout::reduction`]).
    reduce: bool,
}

/// Largest memory the cached base passes of Hessian products may take; past it each
/// product redoes them start by start (one workspace).
pub const HESSIAN_CACHE_BYTES: f64 = (1u64 << 30) as f64;

/// A linear map from parameters to K by columns (compressed): parameter `p` sets
/// `K[entries[i]] += coefficients[i] theta_p` for `i` in `offsets[p]..offsets[p + 1]`.
/// The columns are orthonormal, so the transpose maps a gain to its parameters (the
/// projection onto the columns' span) and a full gradient to the parameters' one.
#[derive(Clone, Debug)]
struct Groups {
    entries: Vec<usize>,
    coefficients: Vec<f64>,
    offsets: Vec<usize>,
}

impl Groups {
    fn of(&self, p: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let r = self.offsets[p]..self.offsets[p + 1];
        self.entries[r.clone()].iter().copied().zip(self.coefficients[r].iter().copied())
    }

    fn count(&self) -> usize {
        self.offsets.len() - 1
    }

    /// `theta = E' k`.
    fn transpose_times(&self, k: &[f64], out: &mut [f64]) {
        for (p, o) in out.iter_mut().enumerate() {
            *o = self.of(p).map(|(i, c)| c * k[i]).sum();
        }
    }
}

fn diverged(step: usize) -> Error {
    Error::Solver(format!(
        "the closed loop diverges at this gain (step {step}): J is infinite and has no Hessian"
    ))
}

/// Rollout and adjoint of every start at one state gain (see
/// [`FeedbackGain::hessian_product_full`]): `starts x (2 nx + 2 nu) x (steps + 1)`
/// numbers, and each start's [`Reduction`] (its `E` and `W`: at most `nx + nu` more
/// numbers a grid point), made on the first product.
#[derive(Debug)]
struct HessianCache {
    gain: ColMat,
    bases: Vec<Workspace>,
    /// The coordinates each base pass's products reach (see [`Rollout::reduction`]).
    reductions: Vec<Option<Reduction>>,
    tangent: TangentWorkspace,
    total: f64,
}

#[derive(Debug)]
struct Buffers {
    ws: Workspace,
    k: ColMat,
    g: ColMat,
    ks: ColMat,
    gs: ColMat,
}

/// Cost of a gain, start by start.
#[derive(Clone, Debug)]
pub struct GainBreakdown {
    /// Mean over the starts of each part, in cost-entry order.
    pub parts: Vec<f64>,
    /// Mean total.
    pub total: f64,
    /// One evaluation per start.
    pub starts: Vec<Evaluation>,
}

impl GainBreakdown {
    /// True when any start diverged.
    pub fn diverged(&self) -> bool {
        self.starts.iter().any(|s| s.diverged_at.is_some())
    }

    /// True when the cost is infinite although no start diverged: the sum overflowed
    /// (a weight, goal, start or equilibrium too large for double precision).
    pub fn overflows(&self) -> bool {
        !self.total.is_finite() && !self.diverged()
    }
}

/// What a cost that overflows is called in messages (distinct from a diverging loop).
pub const OVERFLOW: &str = "cost overflows: J is infinite although the closed loop does not diverge (a weight, goal, start or equilibrium too large for double precision)";

impl FeedbackGain {
    /// `mask` (`nu x ny`, true = free) defaults to every entry free; `output` is C
    /// (`ny x nx`) of output feedback, `None` for state feedback.
    pub fn new(rollout: Rollout, starts: Vec<Vec<f64>>, mask: Option<&[bool]>, output: Option<ColMat>) -> Result<Self> {
        let (nx, nu) = (rollout.nx(), rollout.nu());
        if let Some(c) = &output {
            if c.cols != nx || c.rows == 0 {
                return Err(Error::shape("output map C", format!("ny x {nx}"), format!("{}x{}", c.rows, c.cols)));
            }
        }
        let ny = output.as_ref().map_or(nx, |c| c.rows);
        if starts.is_empty() {
            return Err(Error::invalid("problem", "starts", "expected at least one start"));
        }
        if let Some(s) = starts.iter().find(|s| s.len() != nx) {
            return Err(Error::shape("start state", format!("{nx} entries"), format!("{}", s.len())));
        }
        let free: Vec<usize> = match mask {
            None => (0..ny * nu).collect(),
            Some(m) => {
                if m.len() != ny * nu {
                    return Err(Error::shape("gain mask", format!("{nu}x{ny} entries"), format!("{}", m.len())));
                }
                (0..ny * nu).filter(|&i| m[i]).collect()
            }
        };
        if free.is_empty() {
            return Err(Error::invalid("problem", "synthesis.mask", "the mask frees no entry of K"));
        }
        // A rollout that knows the plant's block structure is evaluated block by block
        // (Problem::feedback attaches the structure only when that pays).
        let pattern = match &rollout.structure {
            Some(st) if output.is_none() && st.robots * st.sx == nx && st.robots * st.su == nu => {
                let all = vec![true; nx * nu];
                Some(BlockPattern::from_mask(mask.unwrap_or(&all), st.robots, st.sx, st.su))
            }
            _ => None,
        };
        Ok(FeedbackGain {
            rollout,
            starts,
            output,
            free,
            tied: None,
            pattern,
            lq: None,
            pool: Mutex::new(Vec::new()),
            hessian_cache: Mutex::new(None),
            hessian_cache_limit: HESSIAN_CACHE_BYTES,
            reduce: true,
        })
    }

    /// The same objective over tied parameters (a symmetric team gain, see
    /// [`crate::problem::Ties`]): K is a linear function of the parameters with
    /// orthonormal columns, the gradient with respect to the parameters that map's
    /// transpose applied to K's gradient, and likewise the Hessian-vector product. Every
    /// entry must be free under the mask.
    pub fn with_ties(mut self, ties: &crate::problem::Ties) -> Result<Self> {
        let (nu, ny) = (self.rollout.nu(), self.ny());
        if ties.shape() != (nu, ny) {
            let (r, c) = ties.shape();
            return Err(Error::shape("tied gain", format!("{nu}x{ny}"), format!("{r}x{c}")));
        }
        if self.free.len() != nu * ny {
            return Err(Error::invalid(
                "problem",
                "synthesis.mask",
                "tied parameters need every entry of K free",
            ));
        }
        let mut groups = Groups {
            entries: Vec::new(),
            coefficients: Vec::new(),
            offsets: vec![0],
        };
        for col in ties.columns() {
            for (i, c) in col {
                groups.entries.push(i);
                groups.coefficients.push(c);
            }
            groups.offsets.push(groups.entries.len());
        }
        self.tied = Some((ties.clone(), groups));
        Ok(self)
    }

    fn groups(&self) -> Option<&Groups> {
        self.tied.as_ref().map(|(_, g)| g)
    }

    /// True when parameters are tied (see [`FeedbackGain::with_ties`]).
    pub fn is_tied(&self) -> bool {
        self.tied.is_some()
    }

    /// Parameter `p`'s column of the map to K: the column-major entries it sets, with
    /// their coefficients (one entry with coefficient 1, untied).
    pub fn column_of(&self, p: usize) -> Vec<(usize, f64)> {
        match self.groups() {
            Some(g) => g.of(p).collect(),
            None => vec![(self.free[p], 1.0)],
        }
    }

    /// The parameters' components of a full gradient (or product) `full` (`nu x ny`).
    fn gather(&self, full: &ColMat, out: &mut [f64]) {
        match self.groups() {
            None => {
                for (o, &i) in out.iter_mut().zip(&self.free) {
                    *o = full.data[i];
                }
            }
            Some(g) => g.transpose_times(&full.data, out),
        }
    }

    /// The same objective with its cost and gradient by doubling (see [`LqHorizon`]);
    /// only for a rollout whose cost is exactly the LQ cost of `lq`.
    pub fn with_lq(mut self, lq: LqHorizon) -> Self {
        self.lq = Some(lq);
        self
    }

    /// The same objective with at most `bytes` of cached base passes for Hessian
    /// products (0: never cache, every product redoes its base passes).
    pub fn with_hessian_cache_limit(mut self, bytes: f64) -> Self {
        self.hessian_cache_limit = bytes;
        self
    }

    /// The same objective with every Hessian-vector product on all coordinates, never
    /// on the ones its base pass reaches ([`Rollout::reduction`]): the reference the
    /// reduced products are tested and benchmarked against (the same products up to
    /// round-off).
    pub fn without_reduction(mut self) -> Self {
        self.reduce = false;
        self
    }

    /// True when cost and gradient are computed by doubling (see [`LqHorizon`]).
    pub fn doubling(&self) -> bool {
        self.lq.is_some()
    }

    /// True when evaluations run block by block (structured gain, see [`BlockPattern`]).
    pub fn structured(&self) -> bool {
        self.pattern.is_some()
    }

    /// Multiply-adds per time step of one cost-and-gradient evaluation on the path used.
    pub fn multiply_adds_per_step(&self) -> f64 {
        match (&self.pattern, &self.rollout.structure) {
            (Some(p), Some(st)) => p.multiply_adds(st),
            _ => BlockPattern::dense_multiply_adds(self.rollout.nx(), self.rollout.nu()),
        }
    }

    /// Loads a state gain into the workspace, structured when that pays.
    fn load(&self, gain: &ColMat, ws: &mut Workspace) {
        match &self.pattern {
            Some(p) => self.rollout.load_structured_gain(gain, p, ws),
            None => self.rollout.load_gain(gain, ws),
        }
    }

    /// The rollout (plant, goal, cost, horizon).
    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }

    /// The design starts.
    pub fn starts(&self) -> &[Vec<f64>] {
        &self.starts
    }

    /// Column-major indices of the free entries of K (with ties, every entry: see
    /// [`FeedbackGain::column_of`] for a parameter's).
    pub fn free_entries(&self) -> &[usize] {
        &self.free
    }

    /// The output map C, `None` for state feedback.
    pub fn output(&self) -> Option<&ColMat> {
        self.output.as_ref()
    }

    /// Number of outputs the gain acts on (`nx` for state feedback).
    pub fn ny(&self) -> usize {
        self.output.as_ref().map_or(self.rollout.nx(), |c| c.rows)
    }

    /// Parameters to the full gain (`nu x ny`).
    pub fn gain(&self, p: &[f64]) -> ColMat {
        let mut k = ColMat::zeros(self.rollout.nu(), self.ny());
        self.load_params(p, &mut k);
        k
    }

    /// The state gain `K C` of a gain `K` (`K` itself for state feedback).
    pub fn state_gain(&self, gain: &ColMat) -> ColMat {
        crate::problem::state_gain(self.output.as_ref(), gain)
    }

    /// The full gain to parameters (entries outside the mask are dropped; tied, the
    /// parameters of the gain's projection onto the class).
    pub fn params(&self, gain: &ColMat) -> Vec<f64> {
        match self.groups() {
            None => self.free.iter().map(|&i| gain.data[i]).collect(),
            Some(g) => {
                let mut out = vec![0.0; g.count()];
                g.transpose_times(&gain.data, &mut out);
                out
            }
        }
    }

    /// True when `gain` is zero outside the mask (and, tied, in the class: a symmetric
    /// gain's own blocks equal and its other blocks equal).
    pub fn respects_mask(&self, gain: &ColMat) -> bool {
        if let Some((t, _)) = &self.tied {
            return t.holds(gain);
        }
        let mut free = vec![false; gain.data.len()];
        self.free.iter().for_each(|&i| free[i] = true);
        gain.data.iter().zip(&free).all(|(v, f)| *f || *v == 0.0)
    }

    fn with_workspace<R>(&self, f: impl FnOnce(&mut Buffers) -> R) -> R {
        let mut ws = self.pool.lock().ok().and_then(|mut p| p.pop()).unwrap_or_else(|| {
            let (nx, nu, ny) = (self.rollout.nx(), self.rollout.nu(), self.ny());
            let state = if self.output.is_some() { (nu, nx) } else { (0, 0) };
            Buffers {
                ws: self.rollout.workspace(),
                k: ColMat::zeros(nu, ny),
                g: ColMat::zeros(nu, ny),
                ks: ColMat::zeros(state.0, state.1),
                gs: ColMat::zeros(state.0, state.1),
            }
        });
        let r = f(&mut ws);
        if let Ok(mut p) = self.pool.lock() {
            p.push(ws);
        }
        r
    }

    /// Closed-loop trajectories of a full gain (`nu x ny`) from every design start.
    pub fn trajectories(&self, gain: &ColMat) -> Vec<Trajectory> {
        let ks = self.state_gain(gain);
        self.starts.iter().map(|x0| self.rollout.trajectory(&ks, x0)).collect()
    }

    /// Cost of a full gain on every design start, with the parts.
    pub fn breakdown(&self, gain: &ColMat) -> GainBreakdown {
        self.breakdown_on(gain, &self.starts)
    }

    /// Cost of a full gain (`nu x ny`) on other starts (e.g. held-out ones).
    pub fn breakdown_on(&self, gain: &ColMat, starts: &[Vec<f64>]) -> GainBreakdown {
        let ks = self.state_gain(gain);
        self.with_workspace(|b| {
            let ws = &mut b.ws;
            self.load(&ks, ws);
            let evals: Vec<Evaluation> = starts.iter().map(|x0| self.rollout.run(&ks, x0, ws, None)).collect();
            let m = evals.len() as f64;
            let nparts = self.rollout.costs.entries().len();
            let parts: Vec<f64> = (0..nparts).map(|i| evals.iter().map(|e| e.parts[i]).sum::<f64>() / m).collect();
            let total = evals.iter().map(|e| e.total).sum::<f64>() / m;
            GainBreakdown {
                parts,
                total,
                starts: evals,
            }
        })
    }

    /// Mean cost of a full gain (`nu x ny`) and its gradient with respect to every entry
    /// of K.
    pub fn cost_and_full_gradient(&self, gain: &ColMat, grad: &mut ColMat) -> f64 {
        self.with_workspace(|b| {
            b.k.data.copy_from_slice(&gain.data);
            let j = self.output_cost(b, true);
            grad.data.copy_from_slice(&b.g.data);
            j
        })
    }

    /// The mean cost of the gain in `b.k`; with `gradient`, dJ/dK in `b.g`. Output
    /// feedback goes through the state gain `K C` and back through `C'`.
    fn output_cost(&self, b: &mut Buffers, gradient: bool) -> f64 {
        let Some(c) = &self.output else {
            return self.mean_cost(&mut b.ws, &b.k, gradient.then_some(&mut b.g));
        };
        crate::linalg::gemm(b.ks.view_mut(), false, b.k.view(), c.view(), 1.0);
        let j = self.mean_cost(&mut b.ws, &b.ks, gradient.then_some(&mut b.gs));
        if gradient {
            crate::linalg::gemm(b.g.view_mut(), false, b.gs.view(), c.view().transpose(), 1.0);
        }
        j
    }

    /// Mean of `J_h` over the design starts under the state gain `gain`; with `grad`,
    /// overwrites it with dJ/dK. A divergent start makes the cost `+inf` and the
    /// gradient zero.
    fn mean_cost(&self, ws: &mut Workspace, gain: &ColMat, mut grad: Option<&mut ColMat>) -> f64 {
        if let Some(lq) = &self.lq {
            return lq.cost(&self.rollout.plant.ad, &self.rollout.plant.bd, gain, grad);
        }
        if let Some(g) = grad.as_deref_mut() {
            g.data.fill(0.0);
        }
        self.load(gain, ws);
        let w = 1.0 / self.starts.len() as f64;
        let mut total = 0.0;
        for x0 in &self.starts {
            let ev = self.rollout.run(gain, x0, ws, grad.as_deref_mut().map(|g| (g, w)));
            if ev.diverged_at.is_some() {
                if let Some(g) = grad.as_deref_mut() {
                    g.data.fill(0.0);
                }
                return f64::INFINITY;
            }
            total += w * ev.total;
        }
        total
    }

    /// `J_h` at the full gain `gain` (`nu x ny`) and `H dK` (or its Gauss-Newton model)
    /// for the full direction `direction`, added into `out` (`nu x ny`), mean over the
    /// starts. Output feedback: `H dK = H_s[dK C] C'` with `H_s` the state-gain Hessian.
    /// The structured (block) path has no tangent pass: the products run on the dense
    /// closed loop, which costs `nx^2` instead of the blocks' work per step.
    pub fn hessian_product_full(&self, gain: &ColMat, direction: &ColMat, curvature: Curvature, out: &mut ColMat) -> Result<f64> {
        in_pool(|| self.product_on_this_thread(gain, direction, curvature, out))
    }

    /// [`FeedbackGain::hessian_product_full`] on the calling thread (a thread of rayon's
    /// pool, see [`in_pool`]).
    fn product_on_this_thread(&self, gain: &ColMat, direction: &ColMat, curvature: Curvature, out: &mut ColMat) -> Result<f64> {
        if let Some(name) = self.rollout.first_order_only() {
            return Err(Error::invalid(
                "cost",
                name,
                "this term has no second derivatives (CostTerm::second_order is false), so the cost has no Hessian-vector product",
            ));
        }
        let ks = self.state_gain(gain);
        let dks = self.state_gain(direction);
        let (nu, nx) = (self.rollout.nu(), self.rollout.nx());
        let mut hs = ColMat::zeros(nu, nx);
        let w = 1.0 / self.starts.len() as f64;
        let m = (self.rollout.steps + 1) as f64;
        // The base passes, the tangent buffers and the reductions' E and W.
        let cache_bytes = 8.0 * self.starts.len() as f64 * m * (4 * nx + 4 * nu) as f64;
        if cache_bytes > self.hessian_cache_limit {
            // Too many starts to keep every base pass: redo each start's per product.
            let mut ws = self.rollout.workspace();
            let mut tangent = self.rollout.tangent_workspace();
            let mut gs = ColMat::zeros(nu, nx);
            let mut total = 0.0;
            self.rollout.load_gain(&ks, &mut ws);
            for x0 in &self.starts {
                let ev = self.rollout.run(&ks, x0, &mut ws, Some((&mut gs, w)));
                if let Some(step) = ev.diverged_at {
                    return Err(diverged(step));
                }
                total += w * ev.total;
                self.rollout.hessian_product(&ks, &dks, &ws, &mut tangent, curvature, &mut hs, w);
            }
            self.add_output_product(&hs, out);
            return Ok(total);
        }
        let mut guard = self
            .hessian_cache
            .lock()
            .map_err(|_| Error::Solver("Hessian cache poisoned".into()))?;
        let fresh = !matches!(&*guard, Some(c) if c.gain.data == ks.data);
        if fresh {
            *guard = Some(self.base_passes(&ks, guard.take())?);
        }
        let cache = guard.as_mut().expect("just filled");
        let (bases, tangent) = (&cache.bases, &mut cache.tangent);
        for (ws, red) in bases.iter().zip(&cache.reductions) {
            self.rollout
                .hessian_product_reduced(&ks, &dks, ws, red.as_ref(), tangent, curvature, &mut hs, w);
        }
        let total = cache.total;
        drop(guard);
        self.add_output_product(&hs, out);
        Ok(total)
    }

    /// `out += H_s C'` (or `H_s` for state feedback).
    fn add_output_product(&self, hs: &ColMat, out: &mut ColMat) {
        match &self.output {
            None => out.data.iter_mut().zip(&hs.data).for_each(|(o, h)| *o += h),
            Some(c) => crate::linalg::gemm(out.view_mut(), true, hs.view(), c.view().transpose(), 1.0),
        }
    }

    /// The base passes (rollout and adjoint, dense path) of every start at the state
    /// gain `ks`, reusing the buffers of `old`. Products at one gain (a CG solve, a
    /// certificate) then cost one tangent pass each instead of two passes.
    fn base_passes(&self, ks: &ColMat, old: Option<HessianCache>) -> Result<HessianCache> {
        let (mut bases, tangent) = match old {
            Some(c) => (c.bases, c.tangent),
            None => (Vec::new(), self.rollout.tangent_workspace()),
        };
        bases.resize_with(self.starts.len(), || self.rollout.workspace());
        let (nu, nx) = (self.rollout.nu(), self.rollout.nx());
        let mut gs = ColMat::zeros(nu, nx);
        let w = 1.0 / self.starts.len() as f64;
        let mut total = 0.0;
        for (x0, ws) in self.starts.iter().zip(&mut bases) {
            self.rollout.load_gain(ks, ws);
            let ev = self.rollout.run(ks, x0, ws, Some((&mut gs, w)));
            if let Some(step) = ev.diverged_at {
                return Err(diverged(step));
            }
            total += w * ev.total;
        }
        let reductions = bases
            .iter()
            .map(|ws| if self.reduce { self.rollout.reduction(ks, ws) } else { None })
            .collect();
        Ok(HessianCache {
            gain: ks.clone(),
            bases,
            reductions,
            tangent,
            total,
        })
    }

    /// `Ok` when `gain` is in the objective's structure ([`FeedbackGain::respects_mask`]),
    /// else the error naming `source` and `field` with what was expected.
    pub fn check_structure(&self, gain: &ColMat, source: &str, field: &str) -> Result<()> {
        if self.respects_mask(gain) {
            return Ok(());
        }
        let expected = match &self.tied {
            Some(_) => format!("expected a symmetric gain: {}", crate::problem::Ties::DESCRIPTION),
            None => "expected zeros where the mask fixes K".to_string(),
        };
        Err(Error::invalid(source, field, expected))
    }

    fn load_params(&self, p: &[f64], k: &mut ColMat) {
        k.data.fill(0.0);
        match self.groups() {
            None => {
                for (&i, &v) in self.free.iter().zip(p) {
                    k.data[i] = v;
                }
            }
            Some(g) => {
                for (q, &v) in p.iter().enumerate() {
                    g.of(q).for_each(|(i, c)| k.data[i] += c * v);
                }
            }
        }
    }
}

/// A gain with its cost on the design starts.
#[derive(Clone, Debug)]
pub struct GainSolution {
    pub gain: ColMat,
    pub breakdown: GainBreakdown,
}

impl Objective for FeedbackGain {
    type Solution = GainSolution;

    fn solution(&self, p: &[f64]) -> GainSolution {
        let gain = self.gain(p);
        let breakdown = self.breakdown(&gain);
        GainSolution { gain, breakdown }
    }

    fn dim(&self) -> usize {
        self.groups().map_or(self.free.len(), Groups::count)
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.with_workspace(|b| {
            self.load_params(p, &mut b.k);
            self.output_cost(b, false)
        })
    }

    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        self.with_workspace(|b| {
            self.load_params(p, &mut b.k);
            let j = self.output_cost(b, true);
            self.gather(&b.g, grad);
            j
        })
    }

    /// Forward-over-adjoint on every start (see [`Rollout::hessian_product`]), restricted
    /// to the free entries.
    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: Curvature) -> Result<f64> {
        let gain = self.gain(p);
        let direction = self.gain(v);
        let mut out = ColMat::zeros(gain.rows, gain.cols);
        let j = self.hessian_product_full(&gain, &direction, curvature, &mut out)?;
        self.gather(&out, hv);
        Ok(j)
    }
}

/// Runs `f` on a thread of rayon's pool: a product splits its horizon into two halves
/// joined by `rayon::join` (the rollout's tangent pass), which is cheap between the
/// pool's threads and costs a hand-over to the pool and back from outside it, so a
/// caller outside the pool (the Python package, whose runs stay on the calling thread
/// for its signal checks) pays one hand-over per product instead of one per join.
/// Measured on IV-C (`newton-tr`, 42 835 products, before the planar products, 2
/// cores): 40.9 s with a hand-over per join, 34.4 s with one per product, 30.4 s with
/// the whole run inside the pool (the command line).
fn in_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        f()
    } else {
        rayon::scope(|_| f())
    }
}

#[cfg(test)]
mod tests {
    use crate::cost::Curvature;
    use crate::linalg::ColMat;
    use crate::problem::Problem;

    /// A product cut into three pieces of the horizon (any cut) is the product in one
    /// piece: the pieces are the one pass cut up.
    #[test]
    fn a_product_in_pieces_is_the_product_in_one() {
        let p = Problem::load(format!("{}/problems/paper-fig1.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let fb = p.feedback(None).unwrap();
        let r = &fb.rollout;
        let (nu, nx, m) = (r.nu(), r.nx(), r.steps + 1);
        let k = ColMat::from_fn(nu, nx, |i, j| 0.3 * (((3 * i + 5 * j) % 7) as f64 - 3.0) / 3.0);
        let dk = ColMat::from_fn(nu, nx, |i, j| (((2 * i + 7 * j) % 5) as f64 - 2.0) / 2.0);
        let mut ws = r.workspace();
        let mut g = ColMat::zeros(nu, nx);
        r.load_gain(&k, &mut ws);
        let ev = r.run(&k, &fb.starts[0], &mut ws, Some((&mut g, 1.0)));
        assert!(ev.diverged_at.is_none());
        let mut tw = r.tangent_workspace();
        for curvature in [Curvature::Exact, Curvature::GaussNewton] {
            let product = |cut: (usize, usize), tw: &mut crate::rollout::TangentWorkspace| {
                let mut out = ColMat::zeros(nu, nx);
                r.hessian_product_split(&k, &dk, &ws, tw, curvature, &mut out, 1.0, cut);
                out
            };
            let whole = product((m, m), &mut tw);
            let scale = whole.data.iter().fold(0.0f64, |a, b| a.max(b.abs()));
            assert!(scale > 0.0);
            for cut in [(1, 2), (1, m - 1), (2, 17), (17, m / 2), (m / 3, 2 * m / 3), (m - 2, m - 1)] {
                let split = product(cut, &mut tw);
                let worst = split.data.iter().zip(&whole.data).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                assert!(
                    worst <= 1e-13 * scale,
                    "{curvature:?}, cut at {cut:?} of {m}: off by {worst:e} of {scale:e}"
                );
            }
        }
    }
}
