//! Static state feedback `u = -K (x - x_e)` as an [`Objective`].

use super::Objective;
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::rollout::{BlockPattern, Evaluation, Rollout, Trajectory, Workspace};
use std::sync::Mutex;

/// Mean of `J_h` over several starts as a function of the free entries of K.
///
/// Parameters are the entries of K whose mask entry is true, in column-major order
/// (all inputs of state 0, then state 1, ...). Fixed entries are zero.
#[derive(Debug)]
pub struct FeedbackGain {
    rollout: Rollout,
    starts: Vec<Vec<f64>>,
    /// Column-major indices into K of the free entries.
    free: Vec<usize>,
    /// The robot blocks of K the mask frees, when the rollout knows the plant's block
    /// structure.
    pattern: Option<BlockPattern>,
    pool: Mutex<Vec<(Workspace, ColMat, ColMat)>>,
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
}

impl FeedbackGain {
    /// `mask` (`nu x nx`, true = free) defaults to every entry free.
    pub fn new(rollout: Rollout, starts: Vec<Vec<f64>>, mask: Option<&[bool]>) -> Result<Self> {
        let (nx, nu) = (rollout.nx(), rollout.nu());
        if starts.is_empty() {
            return Err(Error::invalid("problem", "starts", "expected at least one start"));
        }
        if let Some(s) = starts.iter().find(|s| s.len() != nx) {
            return Err(Error::shape("start state", format!("{nx} entries"), format!("{}", s.len())));
        }
        let free: Vec<usize> = match mask {
            None => (0..nx * nu).collect(),
            Some(m) => {
                if m.len() != nx * nu {
                    return Err(Error::shape("gain mask", format!("{nu}x{nx} entries"), format!("{}", m.len())));
                }
                (0..nx * nu).filter(|&i| m[i]).collect()
            }
        };
        if free.is_empty() {
            return Err(Error::invalid("problem", "synthesis.mask", "the mask frees no entry of K"));
        }
        // A rollout that knows the plant's block structure is evaluated block by block
        // (Scenario::feedback attaches the structure only when that pays).
        let pattern = match &rollout.structure {
            Some(st) if st.robots * st.sx == nx && st.robots * st.su == nu => {
                let all = vec![true; nx * nu];
                Some(BlockPattern::from_mask(mask.unwrap_or(&all), st.robots, st.sx, st.su))
            }
            _ => None,
        };
        Ok(FeedbackGain {
            rollout,
            starts,
            free,
            pattern,
            pool: Mutex::new(Vec::new()),
        })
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

    /// Loads a gain into the workspace, structured when that pays.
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

    /// Column-major indices of the free entries of K.
    pub fn free_entries(&self) -> &[usize] {
        &self.free
    }

    /// Parameters to the full gain.
    pub fn gain(&self, p: &[f64]) -> ColMat {
        let mut k = ColMat::zeros(self.rollout.nu(), self.rollout.nx());
        self.load_params(p, &mut k);
        k
    }

    /// The full gain to parameters (entries outside the mask are dropped).
    pub fn params(&self, gain: &ColMat) -> Vec<f64> {
        self.free.iter().map(|&i| gain.data[i]).collect()
    }

    /// True when `gain` is zero outside the mask.
    pub fn respects_mask(&self, gain: &ColMat) -> bool {
        let mut free = vec![false; gain.data.len()];
        self.free.iter().for_each(|&i| free[i] = true);
        gain.data.iter().zip(&free).all(|(v, f)| *f || *v == 0.0)
    }

    fn with_workspace<R>(&self, f: impl FnOnce(&mut (Workspace, ColMat, ColMat)) -> R) -> R {
        let mut ws = self.pool.lock().ok().and_then(|mut p| p.pop()).unwrap_or_else(|| {
            let (nx, nu) = (self.rollout.nx(), self.rollout.nu());
            (self.rollout.workspace(), ColMat::zeros(nu, nx), ColMat::zeros(nu, nx))
        });
        let r = f(&mut ws);
        if let Ok(mut p) = self.pool.lock() {
            p.push(ws);
        }
        r
    }

    /// Closed-loop trajectories of a full gain from every design start.
    pub fn trajectories(&self, gain: &ColMat) -> Vec<Trajectory> {
        self.starts.iter().map(|x0| self.rollout.trajectory(gain, x0)).collect()
    }

    /// Cost of a full gain on every design start, with the parts.
    pub fn breakdown(&self, gain: &ColMat) -> GainBreakdown {
        self.breakdown_on(gain, &self.starts)
    }

    /// Cost of a full gain on other starts (e.g. held-out ones).
    pub fn breakdown_on(&self, gain: &ColMat, starts: &[Vec<f64>]) -> GainBreakdown {
        self.with_workspace(|(ws, _, _)| {
            self.load(gain, ws);
            let evals: Vec<Evaluation> = starts.iter().map(|x0| self.rollout.run(gain, x0, ws, None)).collect();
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

    /// Mean cost of a full gain and its gradient with respect to every entry of K.
    pub fn cost_and_full_gradient(&self, gain: &ColMat, grad: &mut ColMat) -> f64 {
        self.with_workspace(|(ws, _, _)| self.mean_cost(ws, gain, Some(grad)))
    }

    /// Mean of `J_h` over the design starts; with `grad`, overwrites it with dJ/dK.
    /// A divergent start makes the cost `+inf` and the gradient zero.
    fn mean_cost(&self, ws: &mut Workspace, gain: &ColMat, mut grad: Option<&mut ColMat>) -> f64 {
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

    fn load_params(&self, p: &[f64], k: &mut ColMat) {
        k.data.fill(0.0);
        for (&i, &v) in self.free.iter().zip(p) {
            k.data[i] = v;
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
        self.free.len()
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.with_workspace(|(ws, k, _)| {
            self.load_params(p, k);
            self.mean_cost(ws, k, None)
        })
    }

    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        self.with_workspace(|(ws, k, g)| {
            self.load_params(p, k);
            let j = self.mean_cost(ws, k, Some(g));
            for (gi, &i) in grad.iter_mut().zip(&self.free) {
                *gi = g.data[i];
            }
            j
        })
    }
}
