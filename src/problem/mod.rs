//! Problems: a plant-agnostic [`Problem`] (plant, output map, equilibrium, starts,
//! cost weights and terms, horizon, mask, synthesis settings) and the builders that make
//! one: a problem file (TOML, unknown keys refused, validated once), the robot team of
//! the paper ([`team`]), any linear plant ([`lti`]) and the COMPleib library
//! ([`compleib`]).
//!
//! Nothing after [`Problem::load`] reads a file except the gain files the user names.
//! The data layer knows nothing of solvers: the stopping rule is kept by name
//! ([`RuleName`]) and turned into solver settings by `synthesis`.
//!
//! See `problems/README.md` for the file format and `docs/problem.md` for the
//! mathematics.

pub mod baselines;
pub mod compleib;
mod dynamics;
pub mod gain_file;
mod generators;
pub mod lti;
mod schema;
pub mod team;
pub mod values;

pub use dynamics::{NonlinearPlant, MAX_SUBSTEPS};
pub use generators::{boundary_count, boundary_points, place_formation};
pub use schema::{BbSection, BfgsSection, GaussNewtonSection, NewtonTrSection, ProblemFile, RuleName, SolverSection};
pub use team::{Start, TeamPart};

use crate::cost::{CostSum, CrossTerm, InputEffort, StateError};
use crate::error::{Error, Result};
use crate::linalg::{gemm, ColMat, SymWeight};
use crate::model::{zoh, ClosedLoop, Continuous, Discrete, Dynamics, Variant};
use crate::objective::{FeedbackGain, GainObjective, InfiniteHorizon, NonlinearFeedback, NonlinearOpenLoop, OpenLoop};
use crate::rollout::{LqHorizon, Rollout};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use values::Ctx;

/// Where the first gain comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum InitialGain {
    Zero,
    File(PathBuf),
}

/// Solver settings from the problem file.
#[derive(Clone, Debug)]
pub struct Synthesis {
    pub initial_gain: InitialGain,
    pub rule: RuleName,
    pub tolerance: f64,
    pub max_iter: u64,
    /// `nu x ny` column-major, true = free; `None` = every entry free.
    pub mask: Option<Vec<bool>>,
    /// Free entries that share one parameter (`mask = "symmetric"`), `None` = each free
    /// entry is its own parameter.
    pub ties: Option<Ties>,
    /// The file's `[solver]` table, as written (checked when it becomes settings).
    pub solver: schema::SolverSection,
    /// Every Hessian-vector product on all states, never on the ones its base pass
    /// reaches ([`crate::rollout::Rollout::reduction`]); not a file field (the command
    /// line's `--all-state-products`): the products up to the order of summation, for
    /// reproducing a path measured before the reduction.
    pub all_state_products: bool,
}

/// The symmetric team gain: the one structure that treats identical robots alike.
/// Every robot's own block of K (its inputs on its own states, `su x sx`) is one matrix
/// `A`, every block coupling a robot to another robot's states one matrix `B`:
///
/// `K = I_N (x) A + (1 1' - I_N) (x) B`.
///
/// Such a gain commutes with every relabelling of the robots, so it maps the
/// formation's common motion (the mean over robots) to common inputs and its
/// deformation to deforming inputs: from starts that translate the goal formation the
/// trajectories never deform. Its parameters are the two gains of that split,
///
/// `K = (1 1' / N) (x) C + (I_N - 1 1' / N) (x) D / sqrt(N - 1)`,
///
/// `C = A + (N - 1) B` on the common motion and `D = sqrt(N - 1) (A - B)` on the
/// deformation (`2 su sx` parameters for any number of robots). The two terms'
/// entries are orthonormal directions of the gain space (the `sqrt(N - 1)` makes them
/// so), so a design moves in the class as it would in the full gain with the other
/// directions fixed, and at a rigid trajectory the deformation gains `D` are exactly
/// flat and decoupled from `C` (tying `A` and `B` directly moves `A - B` with every
/// step on `C`, which makes the deformation's own dynamics whatever the path left).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ties {
    robots: usize,
    sx: usize,
    su: usize,
}

impl Ties {
    /// The symmetric gain of `robots` (at least 2) robots with `sx` states and `su`
    /// inputs each (robot-major stacking). Parameter `a + su b` is `C[a, b]`,
    /// `su sx + a + su b` is `D[a, b]`.
    pub fn symmetric(robots: usize, sx: usize, su: usize) -> Ties {
        Ties { robots, sx, su }
    }

    /// Number of parameters.
    pub fn count(&self) -> usize {
        2 * self.su * self.sx
    }

    /// Rows and columns of K, `(nu, nx)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.robots * self.su, self.robots * self.sx)
    }

    /// `(same robot, local entry a + su b)` of column-major entry `idx` of K.
    fn place(&self, idx: usize) -> (bool, usize) {
        let nu = self.robots * self.su;
        let (i, j) = (idx % nu, idx / nu);
        (i / self.su == j / self.sx, i % self.su + self.su * (j % self.sx))
    }

    /// The block slot of entry `idx`: `a + su b` in an own block, `su sx + a + su b`
    /// in a block on another robot's states.
    fn slot(&self, idx: usize) -> usize {
        let (own, l) = self.place(idx);
        if own {
            l
        } else {
            self.su * self.sx + l
        }
    }

    /// Each parameter's column of the map from parameters to K: its column-major
    /// entries of K with their coefficients (orthonormal columns).
    pub fn columns(&self) -> Vec<Vec<(usize, f64)>> {
        let n = self.robots as f64;
        let d = (n - 1.0).max(1.0).sqrt();
        let local = self.su * self.sx;
        let mut cols = vec![Vec::new(); self.count()];
        let (nu, nx) = self.shape();
        for idx in 0..nu * nx {
            let (own, l) = self.place(idx);
            cols[l].push((idx, 1.0 / n));
            cols[local + l].push((idx, if own { (1.0 - 1.0 / n) / d } else { -1.0 / (n * d) }));
        }
        cols
    }

    /// The nearest symmetric gain to `k` (Frobenius norm): `A` the mean of the own
    /// blocks, `B` the mean of the others.
    pub fn project(&self, k: &mut ColMat) {
        let (mut sum, mut n) = (vec![0.0; self.count()], vec![0usize; self.count()]);
        for (idx, &v) in k.data.iter().enumerate() {
            sum[self.slot(idx)] += v;
            n[self.slot(idx)] += 1;
        }
        for (idx, v) in k.data.iter_mut().enumerate() {
            *v = sum[self.slot(idx)] / n[self.slot(idx)].max(1) as f64;
        }
    }

    /// True when `k` is symmetric: its own blocks equal, and its other blocks equal.
    pub fn holds(&self, k: &ColMat) -> bool {
        let mut first = vec![None; self.count()];
        k.data
            .iter()
            .enumerate()
            .all(|(idx, &v)| *first[self.slot(idx)].get_or_insert(v) == v)
    }

    /// What a symmetric gain is, for messages.
    pub const DESCRIPTION: &'static str =
        "every robot's own block of K the same matrix, and every block on another robot's states another one";
}

/// The quadratic cost weights, checked: `x~'Q x~ + u~'R u~ + 2 x~'N u~` per step and
/// `x~_N' S x~_N` at the end (spec §8).
#[derive(Clone, Debug)]
pub struct Weights {
    /// Q.
    pub state: SymWeight,
    /// R (positive definite).
    pub input: SymWeight,
    /// S.
    pub terminal: SymWeight,
    /// N (`nx x nu`), absent = 0.
    pub cross: Option<ColMat>,
}

/// The plant as given: continuous (sampled by the zero-order hold of the problem's
/// step) or discrete (the step then only scales the quadrature).
#[derive(Clone, Debug)]
pub enum Plant {
    Continuous(Continuous),
    Discrete { ad: ColMat, bd: ColMat },
}

impl Plant {
    /// Number of states.
    pub fn nx(&self) -> usize {
        match self {
            Plant::Continuous(c) => c.a.nrows(),
            Plant::Discrete { ad, .. } => ad.rows,
        }
    }

    /// Number of inputs.
    pub fn nu(&self) -> usize {
        match self {
            Plant::Continuous(c) => c.b.ncols(),
            Plant::Discrete { bd, .. } => bd.cols,
        }
    }

    /// The continuous model, if the plant is continuous.
    pub fn continuous(&self) -> Option<&Continuous> {
        match self {
            Plant::Continuous(c) => Some(c),
            Plant::Discrete { .. } => None,
        }
    }
}

/// A validated problem.
#[derive(Clone, Debug)]
pub struct Problem {
    pub name: String,
    pub description: String,
    /// The file it came from (for messages), or a label.
    pub source: String,
    pub plant: Plant,
    /// The output map C (`ny x nx`) of static output feedback `u = u_e - K C x~`;
    /// `None` is state feedback (C = I).
    pub output: Option<ColMat>,
    /// The equilibrium state `x_e` (the goal).
    pub x_e: Vec<f64>,
    /// The equilibrium input `u_e`.
    pub u_e: Vec<f64>,
    /// Initial states of the design starts.
    pub starts: Vec<Vec<f64>>,
    /// Initial states a designed gain is also evaluated on, never designed for.
    pub holdout: Vec<Vec<f64>>,
    pub weights: Weights,
    /// The horizon T of J_h (for an infinite-horizon problem: of its finite warm-up
    /// design and of simulated trajectories).
    pub horizon: f64,
    /// The design cost is J_inf (continuous plants), not J_h.
    pub infinite: bool,
    pub step: f64,
    pub synthesis: Synthesis,
    /// What the robot-team builder adds (formation, rigidity and edge-length terms,
    /// block structure); `None` for other plants.
    pub team: Option<TeamPart>,
    /// A `[dynamics]` problem's nonlinear plant (then `plant` is its linearisation at the
    /// equilibrium); `None` for linear plants and teams.
    pub nonlinear: Option<NonlinearPlant>,
    sampled: OnceLock<Discrete>,
    fingerprint: OnceLock<u64>,
}

/// Limits that keep a typo from asking for terabytes: grid steps, starts, states, and
/// the memory one evaluation's buffers take.
pub const MAX_STEPS: usize = 10_000_000;
pub const MAX_STARTS: usize = 1_000_000;
pub const MAX_STATES: usize = 5_000;
/// Bytes of the trajectory buffers of one evaluation (`e, gx: nx x (N+1)`,
/// `u, gu: nu x (N+1)`, 8 bytes each); a sweep holds one set per core.
pub const MAX_WORKSPACE_BYTES: f64 = 4.0 * (1u64 << 30) as f64;

impl Problem {
    /// Reads and validates a problem file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.into(), source })?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::from_toml(&text, &path.display().to_string(), &base)
    }

    /// Parses and validates problem-file text; `source` names it in errors and `base`
    /// is the folder relative paths in it are taken from.
    pub fn from_toml(text: &str, source: &str, base: &Path) -> Result<Self> {
        let file: ProblemFile = toml::from_str(text).map_err(|e| Error::Parse {
            path: source.into(),
            message: one_line(&e.to_string()),
        })?;
        Self::from_file(file, source, base)
    }

    /// A problem from a TOML value shaped like a problem file (what the Python package
    /// builds from keyword arguments); `source` names it in errors, `base` resolves the
    /// files it names.
    pub fn from_value(value: toml::Value, source: &str, base: &Path) -> Result<Self> {
        let file: ProblemFile = value.try_into().map_err(|e: toml::de::Error| Error::Parse {
            path: source.into(),
            message: one_line(&e.to_string()),
        })?;
        Self::from_file(file, source, base)
    }

    /// Validates a parsed file: a team (`[model]` + `[formation]`) or a plant (`[plant]`).
    pub fn from_file(f: ProblemFile, source: &str, base: &Path) -> Result<Self> {
        let ctx = Ctx { source, base };
        if f.dynamics.is_some() && (f.plant.is_some() || f.model.is_some()) {
            return Err(ctx.bad(
                "dynamics",
                "a [dynamics] plant comes alone: expected no [plant] (its linearisation is computed) and no [model]",
            ));
        }
        match (&f.model, &f.formation, &f.plant) {
            (Some(_), Some(_), None) => team::from_file(f, ctx),
            (None, None, Some(_)) => lti::from_file(f, ctx),
            (None, None, None) if f.dynamics.is_some() => lti::from_file(f, ctx),
            (Some(_), None, None) => Err(ctx.bad("formation", "a team problem ([model]) needs a [formation] section")),
            (None, Some(_), None) => Err(ctx.bad("model", "a [formation] needs the team's [model] section")),
            (_, _, Some(_)) => Err(ctx.bad(
                "plant",
                "expected either [plant] (any linear plant) or [model] + [formation] (a robot team), found both",
            )),
            (None, None, None) => Err(ctx.bad(
                "plant",
                "expected a [plant] section (any linear plant), [dynamics] (a nonlinear plant) or [model] + [formation] (a robot team), found none",
            )),
        }
    }

    /// A problem from its parts (the builders' common end). Checks the shapes that tie
    /// the parts together and the memory the horizon asks for.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        (name, description, source): (String, String, String),
        plant: Plant,
        output: Option<ColMat>,
        (x_e, u_e): (Vec<f64>, Vec<f64>),
        (starts, holdout): (Vec<Vec<f64>>, Vec<Vec<f64>>),
        weights: Weights,
        (horizon, infinite, step): (f64, bool, f64),
        synthesis: Synthesis,
        team: Option<TeamPart>,
    ) -> Result<Self> {
        let p = Problem {
            name,
            description,
            source,
            plant,
            output,
            x_e,
            u_e,
            starts,
            holdout,
            weights,
            horizon,
            infinite,
            step,
            synthesis,
            team,
            nonlinear: None,
            sampled: OnceLock::new(),
            fingerprint: OnceLock::new(),
        };
        let (nx, nu, ny) = (p.nx(), p.nu(), p.ny());
        debug_assert_eq!(p.x_e.len(), nx);
        debug_assert_eq!(p.u_e.len(), nu);
        debug_assert!(p.synthesis.mask.as_ref().is_none_or(|m| m.len() == nu * ny));
        check_step(p.horizon, p.step, &p.source)?;
        check_memory(nx, nu, p.steps(), &p.source)?;
        Ok(p)
    }

    /// The same problem with another time step (checked against the horizon).
    pub fn with_step(mut self, h: f64) -> Result<Self> {
        check_step(self.horizon, h, "--step")?;
        check_memory(self.nx(), self.nu(), (self.horizon / h).round() as usize, "--step")?;
        self.step = h;
        self.sampled = OnceLock::new();
        self.fingerprint = OnceLock::new();
        Ok(self)
    }

    /// The same problem on another plant of the same size (e.g. a perturbed one); the
    /// sampled plant is recomputed.
    pub fn with_plant(mut self, plant: Plant) -> Self {
        assert_eq!((plant.nx(), plant.nu()), (self.nx(), self.nu()), "with_plant: another size");
        self.plant = plant;
        self.sampled = OnceLock::new();
        self.fingerprint = OnceLock::new();
        self
    }

    /// The same problem with the gain structure `name`, replacing the file's
    /// `synthesis.mask`: `full`, or for a robot team `graph` (the decentralised mask) or
    /// `symmetric` (the tied blocks of [`Ties`]). What `--mask` gives on the command line.
    pub fn with_structure(mut self, name: &str) -> Result<Self> {
        let structures = || {
            let t = self.team.as_ref().ok_or_else(|| {
                Error::invalid(
                    "command line",
                    "--mask",
                    format!("`{name}` is a robot team's structure; this problem has no robots (expected `full`)"),
                )
            })?;
            Ok::<_, Error>(team::structures(&t.team, &t.formation))
        };
        let (mask, ties) = match name {
            "full" => (None, None),
            "graph" => (Some(structures()?.0), None),
            "symmetric" => (None, Some(structures()?.1)),
            other => {
                return Err(Error::invalid(
                    "command line",
                    "--mask",
                    format!("expected `full`, `graph` or `symmetric`, found `{other}` (a mask file goes in synthesis.mask)"),
                ))
            }
        };
        self.synthesis.mask = mask;
        self.synthesis.ties = ties;
        self.fingerprint = OnceLock::new();
        // Designs of another structure are other designs: their default folders and
        // report rows say which.
        self.name = format!("{}-{name}", self.name);
        Ok(self)
    }

    /// The same continuous problem with the infinite-horizon cost `J_inf` as its design
    /// cost (its finite horizon becomes the warm-up horizon).
    pub fn as_infinite(&self) -> Result<Self> {
        if self.team.is_some() || self.plant.continuous().is_none() {
            return Err(Error::invalid(
                &self.source,
                "time.horizon",
                "J_inf is for continuous LQ plants ([plant] a, b)",
            ));
        }
        let mut p = self.clone();
        p.infinite = true;
        p.fingerprint = OnceLock::new();
        Ok(p)
    }

    /// The same team problem with another model variant.
    pub fn with_variant(self, v: Variant) -> Result<Self> {
        let Some(t) = &self.team else {
            return Err(Error::invalid(
                "command line",
                "--variant",
                format!("{}: model variants exist only for robot teams ([model])", self.source),
            ));
        };
        let mut team = t.team.clone();
        team.variant = v;
        self.with_team(team)
    }

    /// The same team problem with other robots (e.g. perturbed ones): the plant is
    /// rebuilt from them (a team problem's plant is always its team's model).
    pub fn with_team(mut self, team: crate::model::Team) -> Result<Self> {
        let Some(t) = self.team.as_mut() else {
            return Err(Error::invalid(&self.source, "model", "only a robot team problem has a team"));
        };
        let plant = Plant::Continuous(team.continuous()?);
        t.team = team;
        Ok(self.with_plant(plant))
    }

    /// A stable 64-bit fingerprint of everything that defines the problem's designs
    /// (plant, output map, equilibrium, starts, weights, team, horizon, step, initial gain
    /// and mask; FNV-1a of their debug text, so it is the same in every process).
    pub fn fingerprint(&self) -> u64 {
        *self.fingerprint.get_or_init(|| {
            let text = format!(
                "{:?}{:?}{:?}{:?}{:?}{:?}{:?}{:?}{}{}{}{:?}{:?}{}",
                self.plant,
                self.output,
                self.x_e,
                self.u_e,
                self.starts,
                self.holdout,
                self.weights,
                self.team,
                self.horizon,
                self.infinite,
                self.step,
                self.synthesis.initial_gain,
                self.synthesis.mask,
                // Appended only when present, so untied problems keep their fingerprints.
                if self.synthesis.ties.is_some() { "symmetric" } else { "" }
            );
            // Likewise: linear plants keep theirs.
            let text = match &self.nonlinear {
                Some(n) => format!("{text}{}", n.text),
                None => text,
            };
            fnv1a(text.as_bytes())
        })
    }

    /// The robot-team part of a team problem, or an error naming `what` needs one.
    pub fn team_part(&self, what: &str) -> Result<&TeamPart> {
        self.team.as_ref().ok_or_else(|| {
            Error::invalid(
                &self.source,
                "model",
                format!("{what} needs a robot team problem ([model] + [formation])"),
            )
        })
    }

    /// Number of states.
    pub fn nx(&self) -> usize {
        self.plant.nx()
    }

    /// Number of inputs.
    pub fn nu(&self) -> usize {
        self.plant.nu()
    }

    /// Number of measured outputs (= nx for state feedback).
    pub fn ny(&self) -> usize {
        self.output.as_ref().map_or(self.nx(), |c| c.rows)
    }

    /// The shape of a gain, `(nu, ny)`.
    pub fn gain_shape(&self) -> (usize, usize) {
        (self.nu(), self.ny())
    }

    /// Number of time steps `T / h`.
    pub fn steps(&self) -> usize {
        (self.horizon / self.step).round() as usize
    }

    /// The goal state `x_e`.
    pub fn goal_state(&self) -> Vec<f64> {
        self.x_e.clone()
    }

    /// A short description of the plant for reports: continuous/discrete, sizes.
    pub fn describe(&self) -> String {
        let kind = match (&self.team, &self.plant) {
            _ if self.nonlinear.is_some() => format!(
                "nonlinear plant ([dynamics], RK4 with {} substep(s) per grid step)",
                self.nonlinear.as_ref().map_or(1, |n| n.substeps)
            ),
            (Some(t), _) => format!(
                "robot team (N = {}, n = {}, variant {:?})",
                t.team.robots.len(),
                t.team.dim,
                t.team.variant
            ),
            (None, Plant::Continuous(_)) => "continuous LTI plant".into(),
            (None, Plant::Discrete { .. }) => "discrete LTI plant".into(),
        };
        let fb = if self.output.is_some() { "output" } else { "state" };
        format!("{kind}, nx = {}, nu = {}, ny = {} ({fb} feedback)", self.nx(), self.nu(), self.ny())
    }

    /// The sampled plant `x+ = Ad x + Bd u` (computed once: the zero-order hold of a
    /// continuous plant, the given matrices of a discrete one).
    pub fn sampled(&self) -> &Discrete {
        self.sampled.get_or_init(|| match &self.plant {
            Plant::Continuous(c) => zoh(c, self.step),
            Plant::Discrete { ad, bd } => Discrete {
                ad: ad.clone(),
                bd: bd.clone(),
                step: self.step,
            },
        })
    }

    /// The state gain `K C` (`nu x nx`) of a gain `K` (`nu x ny`); `K` itself for state
    /// feedback.
    pub fn state_gain(&self, gain: &ColMat) -> ColMat {
        state_gain(self.output.as_ref(), gain)
    }

    /// The cost terms, named as the builder orders them: teams `terminal`, `rigidity`,
    /// `input`, `state` (and `edge_length`); plants `terminal`, `input`, `state` (and
    /// `cross` when N is given).
    pub fn costs(&self) -> CostSum {
        self.cost_sum(true)
    }

    /// The quadratic part of [`Problem::costs`]: `terminal`, `input`, `state` (and
    /// `cross`), without a team's rigidity and edge-length terms (the LQ relaxation).
    pub fn quadratic_costs(&self) -> CostSum {
        self.cost_sum(false)
    }

    fn cost_sum(&self, team_terms: bool) -> CostSum {
        let w = &self.weights;
        let goal = self.goal_state();
        let mut sum = CostSum::new();
        let fresh = "cost names are distinct and weights are 1";
        sum.add_terminal("terminal", 1.0, StateError::new(w.terminal.clone(), goal.clone()))
            .expect(fresh);
        let team = self.team.as_ref().filter(|_| team_terms);
        if let Some(t) = team {
            t.add_rigidity(&mut sum);
        }
        let input = if self.u_e.iter().all(|v| *v == 0.0) {
            InputEffort::new(w.input.clone())
        } else {
            InputEffort::around(w.input.clone(), self.u_e.clone())
        };
        sum.add_running("input", 1.0, input).expect(fresh);
        sum.add_running("state", 1.0, StateError::new(w.state.clone(), goal.clone()))
            .expect(fresh);
        if let Some(n) = &w.cross {
            sum.add_running("cross", 1.0, CrossTerm::new(n.clone(), goal, self.u_e.clone()))
                .expect(fresh);
        }
        if let Some(t) = team {
            t.add_edge_length(&mut sum);
        }
        sum
    }

    /// True when the problem's cost is the LQ cost alone (no rigidity or other terms):
    /// `Q`, `R`, `N`, `S`.
    pub fn is_lq(&self) -> bool {
        self.team.is_none()
    }

    /// The sampled closed-loop problem with this problem's cost.
    pub fn rollout(&self) -> Result<Rollout> {
        self.rollout_with(self.costs())
    }

    /// The sampled problem with another cost (e.g. one with a user's own term added).
    pub fn rollout_with(&self, costs: CostSum) -> Result<Rollout> {
        Ok(Rollout::new(self.sampled().clone(), self.goal_state(), costs, self.steps()).with_input_offset(&self.u_e))
    }

    /// The feedback objective over the design starts (or only `only`), with the mask.
    /// A plant's LQ cost over many starts is evaluated by doubling when that pays (see
    /// [`LqHorizon`]).
    pub fn feedback(&self, only: Option<usize>) -> Result<FeedbackGain> {
        self.linear_only("the LTI feedback objective")?;
        let fb = self.feedback_with(self.rollout()?, only)?;
        if !LqHorizon::pays(self.nx(), self.nu(), fb.starts().len(), self.steps()) {
            return Ok(fb);
        }
        Ok(match self.lq_horizon(only)? {
            Some(lq) => fb.with_lq(lq),
            None => fb,
        })
    }

    /// The LQ cost of a plant problem (Q, R, N, S and the design starts, or only `only`)
    /// for evaluation by doubling; `None` for a team (its cost has rigidity terms).
    pub fn lq_horizon(&self, only: Option<usize>) -> Result<Option<LqHorizon>> {
        if !self.is_lq() {
            return Ok(None);
        }
        let w = &self.weights;
        let deviations: Vec<Vec<f64>> = self
            .design_states(only)?
            .iter()
            .map(|x0| x0.iter().zip(&self.x_e).map(|(a, b)| a - b).collect())
            .collect();
        Ok(Some(LqHorizon::new(
            w.state.to_dense(),
            w.input.to_dense(),
            w.cross.clone(),
            w.terminal.to_dense(),
            &deviations,
            self.steps(),
            self.step,
        )))
    }

    /// As [`Problem::feedback`], on a given rollout. A team's decentralised mask is
    /// evaluated block by block when that pays (see `TeamPart::structured`).
    pub fn feedback_with(&self, rollout: Rollout, only: Option<usize>) -> Result<FeedbackGain> {
        self.linear_only("the LTI feedback objective")?;
        let starts = self.design_states(only)?;
        let rollout = match (&self.team, &self.synthesis.mask) {
            (Some(t), Some(mask)) => t.structured(rollout, mask)?,
            _ => rollout,
        };
        self.tied(FeedbackGain::new(
            rollout,
            starts,
            self.synthesis.mask.as_deref(),
            self.output.clone(),
        )?)
    }

    /// The objective with the problem's ties, if it has any.
    fn tied(&self, fb: FeedbackGain) -> Result<FeedbackGain> {
        let fb = if self.synthesis.all_state_products {
            fb.without_reduction()
        } else {
            fb
        };
        match &self.synthesis.ties {
            Some(t) => fb.with_ties(t),
            None => Ok(fb),
        }
    }

    /// The same objective always evaluated dense (for comparisons with the block path).
    pub fn dense_feedback(&self, only: Option<usize>) -> Result<FeedbackGain> {
        self.linear_only("the LTI feedback objective")?;
        self.tied(FeedbackGain::new(
            self.rollout()?,
            self.design_states(only)?,
            self.synthesis.mask.as_deref(),
            self.output.clone(),
        )?)
    }

    /// The infinite-horizon objective `J_inf` over the design starts (or only `only`),
    /// with the mask (continuous plants).
    pub fn infinite_horizon(&self, only: Option<usize>) -> Result<InfiniteHorizon> {
        self.linear_only("J_inf")?;
        if self.synthesis.ties.is_some() {
            return Err(Error::invalid(
                &self.source,
                "synthesis.mask",
                "J_inf takes a full gain or a 0/1 mask; `symmetric` is for robot teams, whose cost is finite-horizon",
            ));
        }
        let Plant::Continuous(c) = &self.plant else {
            return Err(Error::invalid(
                &self.source,
                "time.horizon",
                "J_inf is defined for continuous plants ([plant] a, b); this plant is discrete",
            ));
        };
        let deviations: Vec<Vec<f64>> = self
            .design_states(only)?
            .iter()
            .map(|x0| x0.iter().zip(&self.x_e).map(|(a, b)| a - b).collect())
            .collect();
        let w = &self.weights;
        InfiniteHorizon::new(
            c,
            self.output.as_ref(),
            &w.state.to_dense(),
            &w.input.to_dense(),
            w.cross.as_ref(),
            &deviations,
            self.synthesis.mask.as_deref(),
        )
    }

    /// The states of the design starts, or of start `only`.
    pub fn design_states(&self, only: Option<usize>) -> Result<Vec<Vec<f64>>> {
        Ok(match only {
            Some(i) => vec![self.start_at(i)?.clone()],
            None => self.starts.clone(),
        })
    }

    /// Design start `i` (0-based), or an error naming `--start`.
    pub fn start_at(&self, i: usize) -> Result<&Vec<f64>> {
        self.starts.get(i).ok_or_else(|| {
            Error::invalid(
                "command line",
                "--start",
                format!("expected a start index below {}, found {i}", self.starts.len()),
            )
        })
    }

    /// The open-loop objective from design start `index` (0-based).
    pub fn open_loop(&self, index: usize) -> Result<OpenLoop> {
        self.linear_only("the LTI open-loop objective")?;
        if self.infinite {
            return Err(Error::invalid(
                &self.source,
                "time.horizon",
                "the open-loop problem needs a finite horizon (horizon = T), this problem's is infinite",
            ));
        }
        OpenLoop::new(self.rollout()?, self.start_at(index)?.clone())
    }

    /// The feedback objective of this problem's cost, grid, output map and design
    /// starts (or only `only`) on the plant `dynamics` in place of the problem's own (a
    /// nonlinear plant; the problem's `[plant]` then gives the sizes and the grid step,
    /// and is typically its linearisation at the equilibrium), over the free entries of
    /// the problem's mask. Tied (symmetric) gains are refused.
    pub fn nonlinear_feedback(&self, dynamics: Arc<dyn Dynamics>, only: Option<usize>) -> Result<NonlinearFeedback> {
        self.finite_for("the nonlinear feedback objective")?;
        if self.synthesis.ties.is_some() {
            return Err(Error::invalid(
                &self.source,
                "synthesis.mask",
                "the nonlinear feedback objective takes free or masked entries of K, not tied ones: expected a mask other than `symmetric`",
            ));
        }
        let fb = NonlinearFeedback::new(dynamics, self.rollout()?, self.output.clone(), self.design_states(only)?)?;
        match &self.synthesis.mask {
            None => Ok(fb),
            Some(mask) => fb.with_mask(mask),
        }
    }

    /// The open-loop objective from design start `index` (0-based) on the plant
    /// `dynamics` (as [`Problem::nonlinear_feedback`]).
    pub fn nonlinear_open_loop(&self, dynamics: Arc<dyn Dynamics>, index: usize) -> Result<NonlinearOpenLoop> {
        self.finite_for("the nonlinear open-loop objective")?;
        NonlinearOpenLoop::new(dynamics, self.rollout()?, self.start_at(index)?.clone())
    }

    /// The feedback objective on this problem's own nonlinear plant (`[dynamics]`, under
    /// RK4 on the grid), over the design starts or only `only`, with the mask.
    pub fn dynamics_feedback(&self, only: Option<usize>) -> Result<NonlinearFeedback> {
        self.nonlinear_feedback(self.nonlinear_plant("the nonlinear feedback objective")?, only)
    }

    /// `J_h` of a static gain through this problem's own plant, whichever it is: the LTI
    /// kernels ([`Problem::feedback`]) or a `[dynamics]` file's formulas under RK4
    /// ([`Problem::dynamics_feedback`]), over the design starts or only `only`.
    pub fn gain_objective(&self, only: Option<usize>) -> Result<Box<dyn GainObjective>> {
        Ok(match self.nonlinear {
            None => Box::new(self.feedback(only)?),
            Some(_) => Box::new(self.dynamics_feedback(only)?),
        })
    }

    /// The open-loop objective from design start `index` on this problem's own nonlinear
    /// plant (as [`Problem::dynamics_feedback`]).
    pub fn dynamics_open_loop(&self, index: usize) -> Result<NonlinearOpenLoop> {
        self.nonlinear_open_loop(self.nonlinear_plant("the nonlinear open-loop objective")?, index)
    }

    /// The `[dynamics]` plant sampled on the grid, or the error saying `what` needs one.
    pub fn nonlinear_plant(&self, what: &str) -> Result<Arc<dyn Dynamics>> {
        match &self.nonlinear {
            Some(n) => n.sampled(self.step),
            None => Err(Error::invalid(
                &self.source,
                "dynamics",
                format!("{what} needs a nonlinear plant ([dynamics]); this problem's plant is linear"),
            )),
        }
    }

    /// The same problem on its linearisation at the equilibrium (the `[plant]` a
    /// `[dynamics]` problem computes): every objective then runs on the LTI plant. A
    /// linear problem is returned as it is.
    pub fn linearised(&self) -> Problem {
        let mut p = self.clone();
        if p.nonlinear.take().is_some() {
            p.name = format!("{}-linearised", p.name);
            p.fingerprint = OnceLock::new();
        }
        p
    }

    /// `Ok` unless the plant is nonlinear: then the error saying `what` runs on linear
    /// plants and what does run on this one.
    pub fn linear_only(&self, what: &str) -> Result<()> {
        match self.nonlinear {
            None => Ok(()),
            Some(_) => Err(Error::invalid(
                &self.source,
                "dynamics",
                format!(
                    "{what} is for linear plants; this problem's plant is nonlinear ([dynamics]): \
                     expected eval, synthesize, certify, sweep, openloop or compare (Python: Problem.nonlinear()), or its linearisation (Problem::linearised)"
                ),
            )),
        }
    }

    /// `Ok` for a finite horizon, else the error naming `time.horizon` and `what`.
    fn finite_for(&self, what: &str) -> Result<()> {
        if self.infinite {
            return Err(Error::invalid(
                &self.source,
                "time.horizon",
                format!("{what} needs a finite horizon (horizon = T), this problem's is infinite"),
            ));
        }
        Ok(())
    }

    /// The Riccati coordinates of the quadratic terms (`Q`, `R`, `N`, `S`) over this
    /// problem's horizon (single shooting's `--coordinates riccati`).
    pub fn riccati_coordinates(&self) -> Result<crate::rollout::RiccatiCoordinates> {
        let w = &self.weights;
        crate::rollout::RiccatiCoordinates::new(
            &self.rollout()?,
            &w.state.to_dense(),
            &w.input.to_dense(),
            w.cross.as_ref(),
            &w.terminal.to_dense(),
        )
    }

    /// The initial gain named by the file (`nu x ny`).
    pub fn initial_gain(&self) -> Result<ColMat> {
        let (nu, ny) = self.gain_shape();
        match &self.synthesis.initial_gain {
            InitialGain::Zero => Ok(ColMat::zeros(nu, ny)),
            InitialGain::File(p) => gain_file::read_matrix(p, nu, ny),
        }
    }

    /// Checks that a gain has the problem's shape `nu x ny` and finite entries.
    pub fn check_gain(&self, gain: &ColMat, what: &str) -> Result<()> {
        let (nu, ny) = self.gain_shape();
        if (gain.rows, gain.cols) != (nu, ny) {
            return Err(Error::shape(
                what,
                format!("{nu}x{ny} (inputs x outputs)"),
                format!("{}x{}", gain.rows, gain.cols),
            ));
        }
        if let Some(at) = gain.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                what,
                format!("entry ({}, {})", at % nu, at / nu),
                format!("expected a finite number, found {}", gain.data[at]),
            ));
        }
        Ok(())
    }

    /// The closed-loop matrix `A - B K C` (continuous plants) or `Ad - Bd K C` (discrete).
    fn loop_matrix(&self, state_gain: &ColMat) -> ColMat {
        let (a, b) = match &self.plant {
            Plant::Continuous(c) => (ColMat::from_nalgebra(&c.a), ColMat::from_nalgebra(&c.b)),
            Plant::Discrete { ad, bd } => (ad.clone(), bd.clone()),
        };
        let mut acl = a;
        gemm(acl.view_mut(), true, b.view(), state_gain.view(), -1.0);
        acl
    }

    /// The states the design starts excite under gain `K` (`nu x ny`): the smallest set
    /// of coordinates that holds every start's deviation `x0 - x_e` and is invariant under
    /// the closed loop (coordinate j reaches i when `(A - B K C)_ij != 0`). The other
    /// coordinates stay at the equilibrium whatever the starts, so their modes are
    /// invisible to the cost (e.g. the z coordinates of a planar team task).
    pub fn excited_states(&self, gain: &ColMat) -> Vec<usize> {
        let acl = self.loop_matrix(&self.state_gain(gain));
        let nx = self.nx();
        let mut excited = vec![false; nx];
        let mut queue: Vec<usize> = Vec::new();
        for x0 in &self.starts {
            for (i, (x, g)) in x0.iter().zip(&self.x_e).enumerate() {
                if x != g && !excited[i] {
                    excited[i] = true;
                    queue.push(i);
                }
            }
        }
        while let Some(j) = queue.pop() {
            for i in 0..nx {
                if !excited[i] && acl.get(i, j) != 0.0 {
                    excited[i] = true;
                    queue.push(i);
                }
            }
        }
        (0..nx).filter(|&i| excited[i]).collect()
    }

    /// Closed-loop eigenvalue facts of a gain `K` (`nu x ny`) on this problem's plant.
    pub fn closed_loop(&self, gain: &ColMat) -> Result<ClosedLoop> {
        self.check_gain(gain, "gain")?;
        let ks = self.state_gain(gain);
        let excited = self.excited_states(gain);
        ClosedLoop::of(self.plant.continuous(), self.sampled(), &ks, &excited)
    }
}

/// FNV-1a, 64 bit: a stable fingerprint (std's hasher is randomly seeded per process).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes
        .iter()
        .fold(0xcbf29ce484222325u64, |h, b| (h ^ u64::from(*b)).wrapping_mul(0x100000001b3))
}

/// `K C` (or `K` when `output` is `None`).
pub fn state_gain(output: Option<&ColMat>, gain: &ColMat) -> ColMat {
    match output {
        None => gain.clone(),
        Some(c) => {
            let mut ks = ColMat::zeros(gain.rows, c.cols);
            gemm(ks.view_mut(), false, gain.view(), c.view(), 1.0);
            ks
        }
    }
}

pub(crate) fn check_step(horizon: f64, h: f64, source: &str) -> Result<()> {
    if !(h.is_finite() && h > 0.0) {
        return Err(Error::invalid(
            source,
            "time.step",
            format!("expected a finite number > 0, found {h}"),
        ));
    }
    let ratio = horizon / h;
    if ratio > MAX_STEPS as f64 {
        return Err(Error::invalid(
            source,
            "time.step",
            format!("horizon / step = {ratio:.3e} steps; expected at most {MAX_STEPS}"),
        ));
    }
    if (ratio - ratio.round()).abs() > 1e-9 * ratio.max(1.0) || ratio.round() < 1.0 {
        return Err(Error::invalid(
            source,
            "time.step",
            format!("expected horizon / step to be a whole number, found {horizon} / {h} = {ratio}"),
        ));
    }
    Ok(())
}

/// Refuses a horizon whose trajectory buffers would not fit (see [`MAX_WORKSPACE_BYTES`]),
/// before anything is allocated.
pub(crate) fn check_memory(nx: usize, nu: usize, steps: usize, source: &str) -> Result<()> {
    let bytes = 8.0 * 2.0 * (nx + nu) as f64 * (steps as f64 + 1.0);
    if bytes > MAX_WORKSPACE_BYTES {
        return Err(Error::invalid(
            source,
            "time.step",
            format!(
                "{nx} states and {nu} inputs over {steps} steps need {:.1} GiB of trajectory buffers; expected at most {:.0} GiB (a longer step or a shorter horizon)",
                bytes / (1u64 << 30) as f64,
                MAX_WORKSPACE_BYTES / (1u64 << 30) as f64
            ),
        ));
    }
    Ok(())
}

/// toml's messages span several lines (with a source excerpt); keep them on one.
pub(crate) fn one_line(msg: &str) -> String {
    // Drop the excerpt's gutter and caret lines (`|`, `^^^`), keep the rest.
    msg.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.chars().all(|c| c == '^' || c == ' ' || c == '|'))
        .collect::<Vec<_>>()
        .join(": ")
}

/// The `[time]` section: `(T, infinite, h)`. `horizon = "infinite"` takes T from
/// `warmup` (default [`DEFAULT_WARMUP`]).
pub(crate) fn time_of(t: &schema::TimeSection, ctx: Ctx<'_>) -> Result<(f64, bool, f64)> {
    let (horizon, infinite) = match &t.horizon {
        toml::Value::String(s) if s == "infinite" => {
            let w = t.warmup.unwrap_or(DEFAULT_WARMUP);
            if !(w.is_finite() && w > 0.0) {
                return Err(ctx.bad("time.warmup", format!("expected a finite number > 0, found {w}")));
            }
            (w, true)
        }
        v => match values::number(v) {
            Some(h) if h.is_finite() && h > 0.0 => {
                if t.warmup.is_some() {
                    return Err(ctx.bad(
                        "time.warmup",
                        "only an infinite horizon (horizon = \"infinite\") has a warm-up horizon",
                    ));
                }
                (h, false)
            }
            Some(h) => return Err(ctx.bad("time.horizon", format!("expected a finite number > 0 or \"infinite\", found {h}"))),
            None => return Err(ctx.bad("time.horizon", format!("expected a number > 0 or \"infinite\", found {v}"))),
        },
    };
    check_step(horizon, t.step, ctx.source)?;
    Ok((horizon, infinite, t.step))
}

/// The finite horizon of an infinite-horizon problem's warm-up design (seconds).
pub const DEFAULT_WARMUP: f64 = 20.0;

/// The `[synthesis]` section for gains of shape `nu x ny`; `team` is the team's
/// decentralised mask and its symmetric ties (given by the caller, `None` where they
/// do not exist).
pub(crate) fn synthesis_of(
    s: &schema::SynthesisSection,
    solver: &schema::SolverSection,
    ctx: Ctx<'_>,
    nu: usize,
    ny: usize,
    team: Option<(Vec<bool>, Ties)>,
) -> Result<Synthesis> {
    let (graph, symmetric) = team.unzip();
    let tolerance = s.tolerance.unwrap_or(s.rule.default_tolerance());
    if !(tolerance.is_finite() && tolerance > 0.0) {
        return Err(ctx.bad("synthesis.tolerance", format!("expected a finite number > 0, found {tolerance}")));
    }
    let initial_gain = match s.initial_gain.as_str() {
        "zero" => InitialGain::Zero,
        p => {
            let path = ctx.base.join(p);
            gain_file::read_matrix(&path, nu, ny).map_err(|e| ctx.bad("synthesis.initial_gain", e.to_string()))?;
            InitialGain::File(path)
        }
    };
    let mut ties = None;
    let mask = match &s.mask {
        toml::Value::String(name) if name == "full" => None,
        toml::Value::String(name) if name == "symmetric" => {
            ties = Some(symmetric.ok_or_else(|| {
                ctx.bad(
                    "synthesis.mask",
                    "`symmetric` ties a robot team's blocks of K (one own-robot block, one other-robot block); a plant has no robots",
                )
            })?);
            None
        }
        toml::Value::String(name) if name == "graph" => Some(graph.ok_or_else(|| {
            ctx.bad(
                "synthesis.mask",
                "`graph` is the robot team's decentralised mask; give a mask file for a plant",
            )
        })?),
        toml::Value::String(p) => {
            let m = gain_file::read_mask(&ctx.base.join(p), nu, ny).map_err(|e| ctx.bad("synthesis.mask", e.to_string()))?;
            if !m.iter().any(|v| *v) {
                return Err(ctx.bad("synthesis.mask", format!("the mask `{p}` frees no entry of K")));
            }
            Some(m)
        }
        rows => {
            let m = values::any_matrix(ctx, rows, "synthesis.mask")?;
            if (m.rows, m.cols) != (nu, ny) {
                return Err(ctx.bad(
                    "synthesis.mask",
                    format!("expected {nu}x{ny} rows of 0/1 (inputs x outputs), found {}x{}", m.rows, m.cols),
                ));
            }
            let mut free = Vec::with_capacity(m.data.len());
            for (idx, &v) in m.data.iter().enumerate() {
                match v {
                    0.0 => free.push(false),
                    1.0 => free.push(true),
                    other => {
                        return Err(ctx.bad(
                            "synthesis.mask",
                            format!("row {}, column {}: expected 0 or 1, found {other}", idx % nu + 1, idx / nu + 1),
                        ))
                    }
                }
            }
            if !free.iter().any(|v| *v) {
                return Err(ctx.bad("synthesis.mask", "the mask frees no entry of K"));
            }
            Some(free)
        }
    };
    Ok(Synthesis {
        initial_gain,
        rule: s.rule,
        tolerance,
        max_iter: s.max_iter,
        mask,
        ties,
        solver: solver.clone(),
        all_state_products: false,
    })
}
