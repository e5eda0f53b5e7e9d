//! Problem files: parse (TOML, unknown keys refused), validate once, and hand out
//! checked numbers. Nothing after [`Scenario::load`] reads a file except the gain and
//! mask files it names.
//!
//! See `problems/README.md` for the format.

mod file;
pub mod gain_file;
mod generators;

pub use file::ProblemFile;
pub use generators::{boundary_count, boundary_points, place_formation};

use crate::cost::{CostSum, EdgeLengthPenalty, InputEffort, RigidityPenalty, StateError};
use crate::error::{Error, Result};
use crate::linalg::{ColMat, SymWeight};
use crate::model::{centroid, zoh, Formation, PlantStructure, Robot, Team, Variant};
use crate::objective::FeedbackGain;
use crate::rollout::{BlockPattern, Rollout};
use file::{EdgeSpec, GoalSpec, StartGroup};
use nalgebra::DMatrix;
use std::path::{Path, PathBuf};

pub use crate::solvers::StopRule;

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
    pub rule: StopRule,
    pub tolerance: f64,
    pub max_iter: u64,
    /// `nu x nx` column-major, true = free; `None` = every entry free.
    pub mask: Option<Vec<bool>>,
}

/// The cost weights, checked.
#[derive(Clone, Debug)]
pub struct Weights {
    /// Q.
    pub state: SymWeight,
    /// R (positive definite).
    pub input: SymWeight,
    /// S.
    pub terminal: SymWeight,
    /// q_k, one per edge.
    pub rigidity: Vec<f64>,
    /// Edge-length penalty: (w_k, d_k) per edge.
    pub edge_length: Option<(Vec<f64>, Vec<f64>)>,
}

/// One start: every robot's position (at rest, desired = actual).
#[derive(Clone, Debug, PartialEq)]
pub struct Start {
    pub positions: Vec<Vec<f64>>,
}

impl Start {
    /// Centroid of the start formation.
    pub fn centroid(&self) -> Vec<f64> {
        centroid(&self.positions)
    }
}

/// A validated problem.
#[derive(Clone, Debug)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// The file it came from (for messages), or a label.
    pub source: String,
    pub team: Team,
    pub formation: Formation,
    pub starts: Vec<Start>,
    pub holdout: Vec<Start>,
    pub weights: Weights,
    pub horizon: f64,
    pub step: f64,
    pub synthesis: Synthesis,
}

impl Scenario {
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

    /// Validates a parsed file.
    pub fn from_file(f: ProblemFile, source: &str, base: &Path) -> Result<Self> {
        let bad = |field: &str, msg: String| Error::invalid(source, field, msg);
        let n = f.model.dim;
        if !(1..=3).contains(&n) {
            return Err(bad("model.dim", format!("expected 1, 2 or 3, found {n}")));
        }
        let count = f.model.robots;
        if !(2..=MAX_ROBOTS).contains(&count) {
            return Err(bad("model.robots", format!("expected 2 to {MAX_ROBOTS} robots, found {count}")));
        }
        let mat = |v: &toml::Value, field: &str| matrix(v, n, source, field);
        let mass = mat(&f.model.mass, "model.mass")?;
        let damping = mat(&f.model.damping, "model.damping")?;
        let stiffness = mat(&f.model.stiffness, "model.stiffness")?;
        let grasp = match &f.model.grasp {
            Some(v) => mat(v, "model.grasp")?,
            None => ColMat::from_fn(n, n, |i, j| if i == j { 1.0 } else { 0.0 }),
        };
        let na = |m: &ColMat| m.to_nalgebra();
        let mut robots = vec![
            Robot {
                mass: na(&mass),
                damping: na(&damping),
                stiffness: na(&stiffness),
                grasp: na(&grasp)
            };
            count
        ];
        for (k, o) in f.model.robot.iter().enumerate() {
            let r = robots.get_mut(o.index).ok_or_else(|| {
                bad(
                    &format!("model.robot[{k}].index"),
                    format!("expected a robot index below {count}, found {}", o.index),
                )
            })?;
            let field = |name: &str| format!("model.robot[{k}].{name}");
            if let Some(v) = &o.mass {
                r.mass = na(&mat(v, &field("mass"))?);
            }
            if let Some(v) = &o.damping {
                r.damping = na(&mat(v, &field("damping"))?);
            }
            if let Some(v) = &o.stiffness {
                r.stiffness = na(&mat(v, &field("stiffness"))?);
            }
            if let Some(v) = &o.grasp {
                r.grasp = na(&mat(v, &field("grasp"))?);
            }
        }
        let identity = DMatrix::identity(n, n);
        let team = Team {
            dim: n,
            robots,
            rotation_object: match &f.model.rotation_object {
                Some(v) => na(&mat(v, "model.rotation_object")?),
                None => identity.clone(),
            },
            rotation_world: match &f.model.rotation_world {
                Some(v) => na(&mat(v, "model.rotation_world")?),
                None => identity,
            },
            variant: f.model.variant,
        };
        team.validate(source)?;

        // formation
        let goal: Vec<Vec<f64>> = match &f.formation.goal {
            GoalSpec::Points(points) => {
                if points.len() != count {
                    return Err(bad(
                        "formation.goal",
                        format!("expected {count} positions (one per robot), found {}", points.len()),
                    ));
                }
                points
                    .iter()
                    .enumerate()
                    .map(|(i, p)| point(p, n, source, &format!("formation.goal[{i}]"), false))
                    .collect::<Result<_>>()?
            }
            GoalSpec::Shape(g) => goal_shape(g, count, n, source)?,
        };
        let listed: Vec<[usize; 2]> = match &f.formation.edges {
            EdgeSpec::List(l) => l.clone(),
            EdgeSpec::Named(name) => match name.as_str() {
                "all" => generators::edges_all(count).into_iter().map(|(a, b)| [a, b]).collect(),
                "ring" => generators::edges_ring(count).into_iter().map(|(a, b)| [a, b]).collect(),
                other => {
                    return Err(bad(
                        "formation.edges",
                        format!("expected a list of pairs, \"all\", \"ring\" or {{ nearest = k }}, found `{other}`"),
                    ))
                }
            },
            EdgeSpec::Nearest { nearest } => {
                if *nearest == 0 || *nearest >= count {
                    return Err(bad(
                        "formation.edges.nearest",
                        format!("expected 1 to {} neighbours, found {nearest}", count - 1),
                    ));
                }
                generators::edges_nearest(&goal, *nearest)
                    .into_iter()
                    .map(|(a, b)| [a, b])
                    .collect()
            }
        };
        let mut edges = Vec::new();
        for (k, &[a, b]) in listed.iter().enumerate() {
            let field = format!("formation.edges[{k}]");
            if a >= count || b >= count {
                return Err(bad(
                    &field,
                    format!("edge ({a}, {b}) names a robot that does not exist (robots are 0..{})", count - 1),
                ));
            }
            if a == b {
                return Err(bad(&field, format!("edge ({a}, {b}) joins a robot to itself")));
            }
            let e = (a.min(b), a.max(b));
            if edges.contains(&e) {
                return Err(bad(&field, format!("edge ({a}, {b}) is listed twice")));
            }
            edges.push(e);
        }
        if edges.is_empty() {
            return Err(bad("formation.edges", "expected at least one edge".into()));
        }
        let formation = Formation { edges, goal };

        // starts
        let starts = start_groups(&f.starts, &formation, n, source, "starts")?;
        if starts.is_empty() {
            return Err(bad("starts", "expected at least one design start".into()));
        }
        let holdout = start_groups(&f.holdout, &formation, n, source, "holdout")?;

        // cost
        let nx = 3 * n * count;
        let nu = 2 * n * count;
        let weight = |v: &toml::Value, dim: usize, field: &str, definite: bool| -> Result<SymWeight> {
            let m = matrix(v, dim, source, field)?;
            SymWeight::from_matrix(m, definite).map_err(|d| bad(field, d.to_string()))
        };
        let ne = formation.edges.len();
        let edge_length = match &f.cost.edge_length {
            None => None,
            Some(el) => {
                let w = per_edge(&el.weight, ne, source, "cost.edge_length.weight")?;
                let d = match &el.lengths {
                    Some(l) => {
                        if l.len() != ne || l.iter().any(|v| !v.is_finite() || *v < 0.0) {
                            return Err(bad(
                                "cost.edge_length.lengths",
                                format!("expected {ne} finite lengths >= 0 (one per edge)"),
                            ));
                        }
                        l.clone()
                    }
                    None => formation.goal_lengths_squared().iter().map(|d| d.sqrt()).collect(),
                };
                Some((w, d))
            }
        };
        let weights = Weights {
            state: weight(&f.cost.state, nx, "cost.state", false)?,
            input: weight(&f.cost.input, nu, "cost.input", true)?,
            terminal: weight(&f.cost.terminal, nx, "cost.terminal", false)?,
            rigidity: per_edge(&f.cost.rigidity, ne, source, "cost.rigidity")?,
            edge_length,
        };

        // time
        let horizon = f.time.horizon;
        if !(horizon.is_finite() && horizon > 0.0) {
            return Err(bad("time.horizon", format!("expected a finite number > 0, found {horizon}")));
        }
        check_step(horizon, f.time.step, source)?;

        // synthesis
        let s = &f.synthesis;
        if !(s.tolerance.is_finite() && s.tolerance > 0.0) {
            return Err(bad(
                "synthesis.tolerance",
                format!("expected a finite number > 0, found {}", s.tolerance),
            ));
        }
        let initial_gain = match s.initial_gain.as_str() {
            "zero" => InitialGain::Zero,
            p => {
                let path = base.join(p);
                gain_file::read_matrix(&path, nu, nx)?;
                InitialGain::File(path)
            }
        };
        let mask = match s.mask.as_str() {
            "full" => None,
            "graph" => Some(generators::graph_mask(count, n, &formation.edges)),
            p => {
                let m = gain_file::read_mask(&base.join(p), nu, nx)?;
                if !m.iter().any(|v| *v) {
                    return Err(bad("synthesis.mask", format!("the mask `{p}` frees no entry of K")));
                }
                Some(m)
            }
        };
        Ok(Scenario {
            name: f.name,
            description: f.description,
            source: source.into(),
            team,
            formation,
            starts,
            holdout,
            weights,
            horizon,
            step: f.time.step,
            synthesis: Synthesis {
                initial_gain,
                rule: s.rule,
                tolerance: s.tolerance,
                max_iter: s.max_iter,
                mask,
            },
        })
    }

    /// The same problem with another time step (checked against the horizon).
    pub fn with_step(mut self, h: f64) -> Result<Self> {
        check_step(self.horizon, h, "--step")?;
        self.step = h;
        Ok(self)
    }

    /// The same problem with another model variant.
    pub fn with_variant(mut self, v: Variant) -> Self {
        self.team.variant = v;
        self
    }

    /// Number of states.
    pub fn nx(&self) -> usize {
        self.team.layout().nx()
    }

    /// Number of inputs.
    pub fn nu(&self) -> usize {
        self.team.layout().nu()
    }

    /// Number of time steps `T / h`.
    pub fn steps(&self) -> usize {
        (self.horizon / self.step).round() as usize
    }

    /// The goal state `x_e`.
    pub fn goal_state(&self) -> Vec<f64> {
        self.team.layout().rest_state(&self.formation.goal)
    }

    /// The state of a start.
    pub fn start_state(&self, s: &Start) -> Vec<f64> {
        self.team.layout().rest_state(&s.positions)
    }

    /// States whose coordinate (x, y or z) is excited: some design start differs from
    /// the goal in it. The others stay at the goal under any gain the design can reach.
    pub fn excited_states(&self) -> Vec<usize> {
        let layout = self.team.layout();
        let n = self.team.dim;
        let goal = &self.formation.goal;
        let moved: Vec<bool> = (0..n)
            .map(|c| self.starts.iter().any(|s| s.positions.iter().zip(goal).any(|(p, g)| p[c] != g[c])))
            .collect();
        (0..layout.nx()).filter(|&i| moved[i % n]).collect()
    }

    /// Closed-loop eigenvalue facts of a gain on this problem's model.
    pub fn closed_loop(&self, gain: &ColMat) -> Result<crate::model::ClosedLoop> {
        let model = self.team.continuous()?;
        let plant = zoh(&model, self.step);
        crate::model::ClosedLoop::of(&model, &plant, gain, &self.excited_states())
    }

    /// The cost terms, named `terminal`, `rigidity`, `input`, `state` (and
    /// `edge_length` when the file asks for it).
    pub fn costs(&self) -> CostSum {
        let layout = self.team.layout();
        let goal = self.goal_state();
        let w = &self.weights;
        let mut sum = CostSum::new();
        let fresh = "cost names are distinct and weights are 1";
        sum.add_terminal("terminal", 1.0, StateError::new(w.terminal.clone(), goal.clone()))
            .expect(fresh);
        sum.add_running(
            "rigidity",
            1.0,
            RigidityPenalty::new(layout, self.formation.edges.clone(), w.rigidity.clone()),
        )
        .expect(fresh);
        sum.add_running("input", 1.0, InputEffort::new(w.input.clone())).expect(fresh);
        sum.add_running("state", 1.0, StateError::new(w.state.clone(), goal)).expect(fresh);
        if let Some((weights, lengths)) = &w.edge_length {
            sum.add_running(
                "edge_length",
                1.0,
                EdgeLengthPenalty::new(layout, self.formation.edges.clone(), lengths.clone(), weights.clone()),
            )
            .expect(fresh);
        }
        sum
    }

    /// The sampled closed-loop problem with this scenario's cost.
    pub fn rollout(&self) -> Result<Rollout> {
        self.rollout_with(self.costs())
    }

    /// The sampled problem with another cost (e.g. one with a user's own term added).
    pub fn rollout_with(&self, costs: CostSum) -> Result<Rollout> {
        let plant = zoh(&self.team.continuous()?, self.step);
        Ok(Rollout::new(plant, self.goal_state(), costs, self.steps()))
    }

    /// The feedback objective over the design starts (or only `only`), with the mask.
    pub fn feedback(&self, only: Option<usize>) -> Result<FeedbackGain> {
        self.feedback_with(self.rollout()?, only)
    }

    /// As [`Scenario::feedback`], on a given rollout.
    pub fn feedback_with(&self, rollout: Rollout, only: Option<usize>) -> Result<FeedbackGain> {
        let starts = self.design_states(only)?;
        // A mask that leaves most robot blocks of K zero: evaluate block by block.
        let rollout = match (&self.synthesis.mask, &rollout.structure) {
            (Some(mask), None) => {
                let (sx, su) = (3 * self.team.dim, 2 * self.team.dim);
                let pattern = BlockPattern::from_mask(mask, self.team.robots.len(), sx, su);
                // The SVD of the plant only when the pattern could pay at all (rank 0).
                let structure = pattern
                    .worth_it_at(sx, su, 0)
                    .then(|| PlantStructure::of(&self.team, &rollout.plant))
                    .transpose()?;
                match structure {
                    Some(st) if pattern.worth_it(&st) => rollout.with_structure(st),
                    _ => rollout,
                }
            }
            _ => rollout,
        };
        FeedbackGain::new(rollout, starts, self.synthesis.mask.as_deref())
    }

    /// The same objective always evaluated dense (for comparisons with the block path).
    pub fn dense_feedback(&self, only: Option<usize>) -> Result<FeedbackGain> {
        FeedbackGain::new(self.rollout()?, self.design_states(only)?, self.synthesis.mask.as_deref())
    }

    /// The states of the design starts, or of start `only`.
    fn design_states(&self, only: Option<usize>) -> Result<Vec<Vec<f64>>> {
        Ok(match only {
            Some(i) => vec![self.start_state(self.start_at(i)?)],
            None => self.starts.iter().map(|s| self.start_state(s)).collect(),
        })
    }

    /// Design start `i` (0-based), or an error naming `--start`.
    fn start_at(&self, i: usize) -> Result<&Start> {
        self.starts.get(i).ok_or_else(|| {
            Error::invalid(
                "command line",
                "--start",
                format!("expected a start index below {}, found {i}", self.starts.len()),
            )
        })
    }

    /// A generated team for scale studies: `robots` identical robots in R^`dim` (the
    /// paper's impedance), goal a regular polygon of radius `robots / 6` with ring edges,
    /// one start per centroid (the goal rotated by 0.3 rad), Q = R = S = I, q = 5, and the
    /// decentralised (`graph`) mask or the full gain.
    pub fn ring_team(robots: usize, dim: usize, horizon: f64, step: f64, decentralised: bool, centroids: &[[f64; 2]]) -> Result<Scenario> {
        let list: Vec<String> = centroids.iter().map(|c| format!("[{:?}, {:?}]", c[0], c[1])).collect();
        let text = format!(
            "name = \"ring{robots}-n{dim}-{mask}\"\n[model]\nrobots = {robots}\ndim = {dim}\nmass = 1.0\ndamping = 3.4641016151377544\nstiffness = 3.0\n\
             [formation]\nedges = \"ring\"\ngoal = {{ shape = \"polygon\", radius = {r:?}, center = [0.0, 0.0] }}\n\
             [[starts]]\nkind = \"centroids\"\ncentroids = [{list}]\nrotation = 0.3\n\
             [cost]\nstate = 1.0\ninput = 1.0\nterminal = 1.0\nrigidity = 5.0\n[time]\nhorizon = {horizon:?}\nstep = {step:?}\n[synthesis]\nmask = \"{mask}\"\n",
            r = robots as f64 / 6.0,
            mask = if decentralised { "graph" } else { "full" },
            list = list.join(", "),
        );
        Scenario::from_toml(&text, "generated ring team", Path::new("."))
    }

    /// The open-loop objective from design start `index` (0-based).
    pub fn open_loop(&self, index: usize) -> Result<crate::objective::OpenLoop> {
        crate::objective::OpenLoop::new(self.rollout()?, self.start_state(self.start_at(index)?))
    }

    /// The Riccati coordinates of the quadratic terms (`Q`, `R`, `S`) over this
    /// problem's horizon (single shooting's `--coordinates riccati`).
    pub fn riccati_coordinates(&self) -> Result<crate::rollout::RiccatiCoordinates> {
        let w = &self.weights;
        crate::rollout::RiccatiCoordinates::new(&self.rollout()?, &w.state.to_dense(), &w.input.to_dense(), &w.terminal.to_dense())
    }

    /// The initial gain named by the file.
    pub fn initial_gain(&self) -> Result<ColMat> {
        match &self.synthesis.initial_gain {
            InitialGain::Zero => Ok(ColMat::zeros(self.nu(), self.nx())),
            InitialGain::File(p) => gain_file::read_matrix(p, self.nu(), self.nx()),
        }
    }
}

fn goal_shape(g: &file::GoalShape, count: usize, n: usize, source: &str) -> Result<Vec<Vec<f64>>> {
    let bad = |field: &str, msg: String| Error::invalid(source, format!("formation.goal.{field}"), msg);
    if n < 2 {
        return Err(bad("shape", "generated formations need dim >= 2".into()));
    }
    if g.center.len() != 2 || !g.center.iter().all(|v| v.is_finite()) {
        return Err(bad("center", format!("expected 2 finite coordinates, found {:?}", g.center)));
    }
    let positive = |v: Option<f64>, field: &str| -> Result<f64> {
        match v {
            Some(x) if x.is_finite() && x > 0.0 => Ok(x),
            Some(x) => Err(bad(field, format!("expected a finite number > 0, found {x}"))),
            None => Err(bad(field, format!("required for shape `{}`", g.shape))),
        }
    };
    match g.shape.as_str() {
        "polygon" => Ok(generators::polygon(count, positive(g.radius, "radius")?, &g.center, n)),
        "grid" => {
            let columns = g.columns.ok_or_else(|| bad("columns", "required for shape `grid`".into()))?;
            if columns == 0 {
                return Err(bad("columns", "expected at least 1".into()));
            }
            Ok(generators::grid(count, columns, positive(g.spacing, "spacing")?, &g.center, n))
        }
        other => Err(bad("shape", format!("expected `polygon` or `grid`, found `{other}`"))),
    }
}

/// Limits that keep a typo from asking for terabytes: robots per team, grid steps, starts.
pub const MAX_ROBOTS: usize = 1_000;
pub const MAX_STEPS: usize = 10_000_000;
pub const MAX_STARTS: usize = 1_000_000;

fn check_step(horizon: f64, h: f64, source: &str) -> Result<()> {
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

/// toml's messages span several lines (with a source excerpt); keep them on one.
fn one_line(msg: &str) -> String {
    // Drop the excerpt's gutter and caret lines (`|`, `^^^`), keep the rest.
    msg.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.chars().all(|c| c == '^' || c == ' ' || c == '|'))
        .collect::<Vec<_>>()
        .join(": ")
}

fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(x) => Some(*x),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// A scalar (times I), a diagonal list, or a full list of rows.
fn matrix(v: &toml::Value, n: usize, source: &str, field: &str) -> Result<ColMat> {
    let expected = format!("expected a number, a list of {n} numbers (diagonal) or {n} rows of {n} numbers");
    let bad = |msg: String| Error::invalid(source, field, msg);
    let finite = |x: f64| {
        if x.is_finite() {
            Ok(x)
        } else {
            Err(bad(format!("expected finite numbers, found {x}")))
        }
    };
    if let Some(c) = number(v) {
        let c = finite(c)?;
        return Ok(ColMat::from_fn(n, n, |i, j| if i == j { c } else { 0.0 }));
    }
    let toml::Value::Array(items) = v else {
        return Err(bad(format!("{expected}, found {}", v.type_str())));
    };
    if items.iter().all(|x| number(x).is_some()) {
        if items.len() != n {
            return Err(bad(format!("{expected}, found a list of {} numbers", items.len())));
        }
        let d: Vec<f64> = items.iter().map(|x| finite(number(x).unwrap_or(f64::NAN))).collect::<Result<_>>()?;
        return Ok(ColMat::from_fn(n, n, |i, j| if i == j { d[i] } else { 0.0 }));
    }
    if items.len() != n {
        return Err(bad(format!("{expected}, found {} rows", items.len())));
    }
    let mut m = ColMat::zeros(n, n);
    for (i, row) in items.iter().enumerate() {
        let toml::Value::Array(row) = row else {
            return Err(bad(format!("{expected}, found a {} in row {}", row.type_str(), i + 1)));
        };
        if row.len() != n {
            return Err(bad(format!("{expected}, found {} numbers in row {}", row.len(), i + 1)));
        }
        for (j, x) in row.iter().enumerate() {
            let x = number(x).ok_or_else(|| bad(format!("{expected}, found a {} in row {}", x.type_str(), i + 1)))?;
            m.set(i, j, finite(x)?);
        }
    }
    Ok(m)
}

/// One number for every edge, or one per edge; all finite and >= 0.
fn per_edge(v: &toml::Value, edges: usize, source: &str, field: &str) -> Result<Vec<f64>> {
    let bad = |msg: String| Error::invalid(source, field, msg);
    let vals = match (number(v), v) {
        (Some(x), _) => vec![x; edges],
        (None, toml::Value::Array(items)) if items.len() == edges => items
            .iter()
            .map(|x| number(x).ok_or_else(|| bad(format!("expected numbers, found a {}", x.type_str()))))
            .collect::<Result<_>>()?,
        _ => return Err(bad(format!("expected a number or a list of {edges} numbers (one per edge)"))),
    };
    if let Some(x) = vals.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
        return Err(bad(format!("expected finite weights >= 0, found {x}")));
    }
    Ok(vals)
}

/// A point of dimension n; for n = 3, `planar` also accepts 2 coordinates (z = 0).
fn point(p: &[f64], n: usize, source: &str, field: &str, planar: bool) -> Result<Vec<f64>> {
    if let Some(x) = p.iter().find(|x| !x.is_finite()) {
        return Err(Error::invalid(source, field, format!("expected finite coordinates, found {x}")));
    }
    if p.len() == n {
        return Ok(p.to_vec());
    }
    if planar && n == 3 && p.len() == 2 {
        return Ok(vec![p[0], p[1], 0.0]);
    }
    let also = if planar && n == 3 { " (or 2: z = 0)" } else { "" };
    Err(Error::invalid(
        source,
        field,
        format!("expected {n} coordinates{also}, found {}", p.len()),
    ))
}

fn start_groups(groups: &[StartGroup], formation: &Formation, n: usize, source: &str, key: &str) -> Result<Vec<Start>> {
    let mut out = Vec::new();
    for (g, group) in groups.iter().enumerate() {
        let field = |name: &str| format!("{key}[{g}].{name}");
        let check_rotation = |r: f64| -> Result<()> {
            if !r.is_finite() || (n == 1 && r != 0.0) {
                return Err(Error::invalid(
                    source,
                    field("rotation"),
                    format!("expected a finite angle (0 when dim = 1), found {r}"),
                ));
            }
            Ok(())
        };
        let centred = |pts: &[Vec<f64>], rotation: f64, name: &str| -> Result<Vec<Start>> {
            pts.iter()
                .enumerate()
                .map(|(i, c)| {
                    let c = point(c, n, source, &format!("{}[{i}]", field(name)), true)?;
                    Ok(Start {
                        positions: place_formation(&formation.goal, rotation, &c),
                    })
                })
                .collect()
        };
        match group {
            StartGroup::Centroids { centroids, rotation } => {
                check_rotation(*rotation)?;
                out.extend(centred(centroids, *rotation, "centroids")?);
            }
            StartGroup::Boundary {
                corners,
                spacing,
                rotation,
            } => {
                check_rotation(*rotation)?;
                if corners.len() < 2 {
                    return Err(Error::invalid(
                        source,
                        field("corners"),
                        format!("expected at least 2 corners, found {}", corners.len()),
                    ));
                }
                if !(spacing.is_finite() && *spacing > 0.0) {
                    return Err(Error::invalid(
                        source,
                        field("spacing"),
                        format!("expected a finite number > 0, found {spacing}"),
                    ));
                }
                let cs: Vec<Vec<f64>> = corners
                    .iter()
                    .enumerate()
                    .map(|(i, c)| point(c, n, source, &format!("{}[{i}]", field("corners")), true))
                    .collect::<Result<_>>()?;
                let count = boundary_count(&cs, *spacing);
                if count > MAX_STARTS as f64 {
                    return Err(Error::invalid(
                        source,
                        field("spacing"),
                        format!("spacing {spacing} gives {count:.0} starts; expected at most {MAX_STARTS}"),
                    ));
                }
                let pts = boundary_points(&cs, *spacing);
                out.extend(centred(&pts, *rotation, "corners")?);
            }
            StartGroup::Positions { positions } => {
                for (i, s) in positions.iter().enumerate() {
                    let f = format!("{}[{i}]", field("positions"));
                    if s.len() != formation.goal.len() {
                        return Err(Error::invalid(
                            source,
                            &f,
                            format!("expected {} positions (one per robot), found {}", formation.goal.len(), s.len()),
                        ));
                    }
                    let ps = s
                        .iter()
                        .enumerate()
                        .map(|(r, p)| point(p, n, source, &format!("{f}[{r}]"), false))
                        .collect::<Result<_>>()?;
                    out.push(Start { positions: ps });
                }
            }
        }
    }
    Ok(out)
}
