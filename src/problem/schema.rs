//! The problem-file schema (TOML), exactly as a user writes it. Unknown keys are errors.
//! Validation into checked numbers is in `super` (shared keys), `team` (`[model]` and
//! `[formation]`) and `lti` (`[plant]`).
//!
//! Matrices are `toml::Value`s here because a matrix key takes several forms (a number,
//! a diagonal, rows, `{ file = "A.csv" }`, `{ factor = ... }`): see `values`.

use serde::Deserialize;

/// A whole problem file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// A robot team (with `[formation]`); exactly one of `model` and `plant`.
    pub model: Option<ModelSection>,
    pub formation: Option<FormationSection>,
    /// Any linear plant.
    pub plant: Option<PlantSection>,
    /// A nonlinear plant `dx/dt = f(x, u)` written as formulas (in place of `[plant]`).
    pub dynamics: Option<DynamicsSection>,
    /// Design starts, concatenated in order.
    pub starts: Vec<StartGroup>,
    /// Starts a designed gain is also evaluated on, never designed for.
    #[serde(default)]
    pub holdout: Vec<StartGroup>,
    pub cost: CostSection,
    pub time: TimeSection,
    #[serde(default)]
    pub synthesis: SynthesisSection,
    #[serde(default)]
    pub solver: SolverSection,
}

/// `[model]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    pub robots: usize,
    pub dim: usize,
    #[serde(default)]
    pub variant: crate::model::Variant,
    pub mass: toml::Value,
    pub damping: toml::Value,
    pub stiffness: toml::Value,
    /// Grasp block G_i for every robot (default identity).
    pub grasp: Option<toml::Value>,
    pub rotation_object: Option<toml::Value>,
    pub rotation_world: Option<toml::Value>,
    /// Per-robot overrides.
    #[serde(default)]
    pub robot: Vec<RobotOverride>,
}

/// `[[model.robot]]`: parameters of one robot that differ from the defaults.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotOverride {
    pub index: usize,
    pub mass: Option<toml::Value>,
    pub damping: Option<toml::Value>,
    pub stiffness: Option<toml::Value>,
    pub grasp: Option<toml::Value>,
}

/// `[plant]`: `dx/dt = A x + B u` (`a`, `b`) or `x+ = Ad x + Bd u` (`ad`, `bd`), the
/// output map `y = C x` and the equilibrium.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    pub a: Option<toml::Value>,
    pub b: Option<toml::Value>,
    pub ad: Option<toml::Value>,
    pub bd: Option<toml::Value>,
    pub c: Option<toml::Value>,
    pub x_e: Option<toml::Value>,
    pub u_e: Option<toml::Value>,
}

/// `[dynamics]`: `dx/dt = f(x, u)`, one formula per state in the named states, inputs
/// and parameters, stepped on the grid by RK4 with the input held; the output map and
/// the equilibrium as in `[plant]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsSection {
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    /// `f[i]` is `d(states[i])/dt`.
    pub f: Vec<String>,
    /// Named constants of the formulas (numbers).
    #[serde(default)]
    pub parameters: toml::Table,
    /// RK4 substeps per grid step (default 1).
    pub substeps: Option<toml::Value>,
    pub c: Option<toml::Value>,
    pub x_e: Option<toml::Value>,
    pub u_e: Option<toml::Value>,
}

/// `[formation]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationSection {
    /// Pairs of robot indices (from 0), or `"all"`, `"ring"`, or `{ nearest = k }`
    /// (an [`EdgeSpec`]).
    pub edges: toml::Value,
    /// Goal position of each robot, or a generated shape (a [`GoalSpec`]).
    pub goal: toml::Value,
}

/// `formation.edges`, read from the file's value by `team` (so that a bad entry gets a
/// message naming it, not serde's "did not match any variant").
#[derive(Debug)]
pub enum EdgeSpec {
    List(Vec<[usize; 2]>),
    /// `"all"` (every pair) or `"ring"` (i to i+1, last to first).
    Named(String),
    /// Each robot to its k nearest goal neighbours.
    Nearest {
        nearest: usize,
    },
}

/// `formation.goal`, read from the file's value by `team`.
#[derive(Debug)]
pub enum GoalSpec {
    Points(Vec<Vec<f64>>),
    Shape(GoalShape),
}

/// A generated goal formation in the plane (z = 0 for n = 3).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalShape {
    /// `"polygon"` (regular, robots on a circle) or `"grid"` (rows of `columns`).
    pub shape: String,
    /// Centre of the formation (2 coordinates).
    pub center: Vec<f64>,
    /// Circumradius of the polygon.
    pub radius: Option<f64>,
    /// Grid spacing.
    pub spacing: Option<f64>,
    /// Robots per grid row.
    pub columns: Option<usize>,
}

/// One `[[starts]]` or `[[holdout]]` group.
#[derive(Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum StartGroup {
    /// The goal formation, rotated in the plane about its centroid by `rotation`
    /// radians, moved so that its centroid is at each point.
    Centroids {
        centroids: Vec<Vec<f64>>,
        #[serde(default)]
        rotation: f64,
    },
    /// As `centroids`, at the points at arc length 0, spacing, 2 spacing, ... along the
    /// closed polygon through `corners`, starting at the first corner.
    Boundary {
        corners: Vec<Vec<f64>>,
        spacing: f64,
        #[serde(default)]
        rotation: f64,
    },
    /// Every robot's position given explicitly, one list per start (teams).
    Positions { positions: Vec<Vec<Vec<f64>>> },
    /// Explicit initial states, one list of nx numbers per start (or a file of rows).
    States { states: toml::Value },
    /// The columns of a matrix X0 (nx rows, or a file): each column is one `x0 - x_e`.
    Columns { matrix: toml::Value },
}

/// `[cost]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostSection {
    /// Q: scalar (times I), diagonal list, or full matrix.
    pub state: toml::Value,
    /// R.
    pub input: toml::Value,
    /// S (default 0).
    pub terminal: Option<toml::Value>,
    /// N, the cross weight `2 x~' N u~` (plants only; default 0).
    pub cross: Option<toml::Value>,
    /// q_k: one number for every edge, or one per edge (teams only, required there).
    pub rigidity: Option<toml::Value>,
    pub edge_length: Option<EdgeLengthSection>,
}

/// `[cost.edge_length]`: the optional edge-length penalty.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdgeLengthSection {
    /// w_k: one number, or one per edge.
    pub weight: toml::Value,
    /// Target lengths d_k (default: the goal formation's).
    pub lengths: Option<Vec<f64>>,
}

/// `[time]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSection {
    /// T in seconds, or `"infinite"` (J_inf, continuous plants).
    pub horizon: toml::Value,
    #[serde(default = "default_step")]
    pub step: f64,
    /// With `horizon = "infinite"`: the finite horizon of a warm-up design that looks
    /// for a stabilising gain when the initial one is not (default 20 s).
    pub warmup: Option<f64>,
}

fn default_step() -> f64 {
    0.01
}

/// `[synthesis]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthesisSection {
    /// `"zero"` or the path of a gain file (relative to the problem file).
    #[serde(default = "default_init")]
    pub initial_gain: String,
    #[serde(default)]
    pub rule: RuleName,
    /// Default: [`RuleName::default_tolerance`] of the rule.
    #[serde(default)]
    pub tolerance: Option<f64>,
    #[serde(default = "default_max_iter")]
    pub max_iter: u64,
    /// `"full"`, `"graph"` (teams), the path of a 0/1 mask file shaped like a gain, or
    /// the 0/1 rows themselves.
    #[serde(default = "default_mask")]
    pub mask: toml::Value,
}

/// `[solver]`: constants of the minimisers, each optional (absent: the method's
/// default). Plain data, like [`RuleName`]: `synthesis::settings_of` passes every value
/// through the solvers' validating builders, so a bad one is refused there with its
/// dotted field (`solver.newton_tr.max_cg`), and the data layer does not depend on the
/// solvers.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SolverSection {
    /// L-BFGS memory (`lbfgs`, `lbfgs-inplace`).
    pub memory: Option<usize>,
    /// `more-thuente` or `hager-zhang` (`sd`, `lbfgs`).
    pub line_search: Option<String>,
    /// `linear` (minimise J) or `log` (minimise ln J: the same minimisers, and line
    /// searches that survive costs spanning tens of decades; every method).
    pub scale: Option<String>,
    /// Wolfe constants `[c1, c2]` of the More-Thuente line search (`sd`, `lbfgs`, `bfgs`).
    pub wolfe: Option<[f64; 2]>,
    #[serde(default)]
    pub bb: BbSection,
    #[serde(default)]
    pub bfgs: BfgsSection,
    #[serde(default)]
    pub newton_tr: NewtonTrSection,
    #[serde(default)]
    pub gauss_newton: GaussNewtonSection,
}

/// `[solver.bb]`.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BbSection {
    pub first_step: Option<f64>,
    pub memory: Option<usize>,
    /// `[sufficient_decrease, shrink]`.
    pub acceptance: Option<[f64; 2]>,
    /// `[step_min, step_max]`.
    pub bounds: Option<[f64; 2]>,
}

/// `[solver.bfgs]`.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BfgsSection {
    pub first_step: Option<f64>,
}

/// `[solver.newton_tr]`.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NewtonTrSection {
    pub first_radius: Option<f64>,
    pub max_cg: Option<usize>,
    pub correction: Option<usize>,
    pub product_memory: Option<usize>,
}

/// `[solver.gauss_newton]`.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GaussNewtonSection {
    pub max_cg: Option<usize>,
    pub correction: Option<usize>,
}

/// The stopping rule as written: `abs` (`|dJ| < tol`, the paper's), `rel`
/// (`|dJ| / |J| < tol`) or `stationary`, the default (`|g| <= tol max(|g_0| min(J / J_0,
/// 1), |J| / max(1, |K|))`, or no progress over a window of iterations; see `solvers::StopRule::Stationary`). Kept
/// here, not in `solvers`, so that the data layer does not depend on the solvers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RuleName {
    Abs,
    Rel,
    #[default]
    Stationary,
}

impl RuleName {
    /// The tolerance when the file gives none: the paper's 1e-3 for the cost-change
    /// rules, and for `stationary` the certificates' bound on the relative gradient.
    pub fn default_tolerance(self) -> f64 {
        match self {
            RuleName::Abs | RuleName::Rel => 1e-3,
            RuleName::Stationary => 1e-6,
        }
    }
}

fn default_init() -> String {
    "zero".into()
}
fn default_max_iter() -> u64 {
    10_000
}
fn default_mask() -> toml::Value {
    toml::Value::String("full".into())
}

impl Default for SynthesisSection {
    fn default() -> Self {
        SynthesisSection {
            initial_gain: default_init(),
            rule: Default::default(),
            tolerance: None,
            max_iter: default_max_iter(),
            mask: default_mask(),
        }
    }
}
