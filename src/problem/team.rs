//! The robot-team builder (paper section II, spec §1-3): robots and their impedance,
//! the formation and its goal, starts as formations placed at points, and the team's
//! own cost terms (the rigidity penalty, the optional edge-length penalty) and block
//! structure. It ends in a [`Problem`] like every other builder.

use super::schema::{EdgeSpec, FormationSection, GoalShape, GoalSpec, ModelSection, ProblemFile, StartGroup};
use super::values::{self, Ctx};
use super::{generators, synthesis_of, time_of, Plant, Problem, Ties, Weights, MAX_STARTS};
use crate::cost::{CostSum, EdgeLengthPenalty, RigidityPenalty};
use crate::error::{Error, Result};
use crate::model::{centroid, Formation, PlantStructure, Robot, Team};
use crate::rollout::{BlockPattern, Rollout};
use nalgebra::DMatrix;

/// Robots per team at most.
pub const MAX_ROBOTS: usize = 1_000;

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

/// What a team problem has beyond its plant and quadratic weights.
#[derive(Clone, Debug)]
pub struct TeamPart {
    pub team: Team,
    pub formation: Formation,
    /// The design starts as robot positions (their states are `Problem::starts`).
    pub starts: Vec<Start>,
    pub holdout: Vec<Start>,
    /// q_k, one per edge.
    pub rigidity: Vec<f64>,
    /// Edge-length penalty: (w_k, d_k) per edge.
    pub edge_length: Option<(Vec<f64>, Vec<f64>)>,
}

/// A team's two gain structures: the decentralised (`graph`) mask and the symmetric
/// gain's ties.
pub(crate) fn structures(team: &Team, formation: &Formation) -> (Vec<bool>, Ties) {
    let (robots, n) = (team.robots.len(), team.dim);
    (
        generators::graph_mask(robots, n, &formation.edges),
        Ties::symmetric(robots, 3 * n, 2 * n),
    )
}

impl TeamPart {
    /// Adds the `rigidity` term (spec §3).
    pub(crate) fn add_rigidity(&self, sum: &mut CostSum) {
        let term = RigidityPenalty::new(self.team.layout(), self.formation.edges.clone(), self.rigidity.clone());
        sum.add_running("rigidity", 1.0, term)
            .expect("cost names are distinct and weights are 1");
    }

    /// Adds the `edge_length` term when the file asks for it.
    pub(crate) fn add_edge_length(&self, sum: &mut CostSum) {
        if let Some((weights, lengths)) = &self.edge_length {
            let term = EdgeLengthPenalty::new(self.team.layout(), self.formation.edges.clone(), lengths.clone(), weights.clone());
            sum.add_running("edge_length", 1.0, term)
                .expect("cost names are distinct and weights are 1");
        }
    }

    /// The rollout, knowing the plant's block structure when the mask leaves most robot
    /// blocks of K zero and that pays (see [`BlockPattern`]).
    pub(crate) fn structured(&self, rollout: Rollout, mask: &[bool]) -> Result<Rollout> {
        if rollout.structure.is_some() {
            return Ok(rollout);
        }
        let (sx, su) = (3 * self.team.dim, 2 * self.team.dim);
        let pattern = BlockPattern::from_mask(mask, self.team.robots.len(), sx, su);
        // The SVD of the plant only when the pattern could pay at all (rank 0).
        let structure = pattern
            .worth_it_at(sx, su, 0)
            .then(|| PlantStructure::of(&self.team, &rollout.plant))
            .transpose()?;
        Ok(match structure {
            Some(st) if pattern.worth_it(&st) => rollout.with_structure(st),
            _ => rollout,
        })
    }
}

/// Validates a team problem file (`[model]` + `[formation]`).
pub(crate) fn from_file(f: ProblemFile, ctx: Ctx<'_>) -> Result<Problem> {
    let (Some(model), Some(formation)) = (&f.model, &f.formation) else {
        unreachable!("Problem::from_file dispatches team files only")
    };
    let team = team_of(model, ctx)?;
    let (n, count) = (team.dim, team.robots.len());
    let formation = formation_of(formation, count, n, ctx)?;
    let starts = start_groups(&f.starts, &formation, n, ctx, "starts")?;
    if starts.is_empty() {
        return Err(ctx.bad("starts", "expected at least one design start"));
    }
    let holdout = start_groups(&f.holdout, &formation, n, ctx, "holdout")?;
    let layout = team.layout();
    let (nx, nu) = (layout.nx(), layout.nu());

    // cost
    let c = &f.cost;
    if c.cross.is_some() {
        return Err(ctx.bad("cost.cross", "a cross weight N is for plants ([plant]); a team's cost has none"));
    }
    let ne = formation.edges.len();
    let rigidity = match &c.rigidity {
        Some(v) => per_edge(v, ne, ctx, "cost.rigidity")?,
        None => {
            return Err(ctx.bad(
                "cost.rigidity",
                "a team problem needs the rigidity weights q_k (a number or one per edge)",
            ))
        }
    };
    let edge_length = match &c.edge_length {
        None => None,
        Some(el) => {
            let w = per_edge(&el.weight, ne, ctx, "cost.edge_length.weight")?;
            let d = match &el.lengths {
                Some(l) => {
                    if l.len() != ne || l.iter().any(|v| !v.is_finite() || *v < 0.0) {
                        return Err(ctx.bad(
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
    let weight = |v: &toml::Value, dim: usize, field: &str, definite: bool| values::weight(ctx, v, field, dim, definite);
    let weights = Weights {
        state: weight(&c.state, nx, "cost.state", false)?,
        input: weight(&c.input, nu, "cost.input", true)?,
        terminal: match &c.terminal {
            Some(v) => weight(v, nx, "cost.terminal", false)?,
            None => crate::linalg::SymWeight::scaled_identity(nx, 0.0),
        },
        cross: None,
    };

    let time = time_of(&f.time, ctx)?;
    if time.1 {
        return Err(ctx.bad(
            "time.horizon",
            "the infinite-horizon cost J_inf is for LQ plants ([plant]); a team's cost has rigidity terms",
        ));
    }
    let synthesis = synthesis_of(&f.synthesis, &f.solver, ctx, nu, nx, Some(structures(&team, &formation)))?;
    let plant = Plant::Continuous(team.continuous()?);
    let x_e = layout.rest_state(&formation.goal);
    let states = |s: &[Start]| s.iter().map(|s| layout.rest_state(&s.positions)).collect::<Vec<_>>();
    let (start_states, holdout_states) = (states(&starts), states(&holdout));
    Problem::assemble(
        (f.name, f.description, ctx.source.into()),
        plant,
        None,
        (x_e, vec![0.0; nu]),
        (start_states, holdout_states),
        weights,
        time,
        synthesis,
        Some(TeamPart {
            team,
            formation,
            starts,
            holdout,
            rigidity,
            edge_length,
        }),
    )
}

/// `[model]`: the robots and the rotations, validated.
fn team_of(m: &ModelSection, ctx: Ctx<'_>) -> Result<Team> {
    let n = m.dim;
    if !(1..=3).contains(&n) {
        return Err(ctx.bad("model.dim", format!("expected 1, 2 or 3, found {n}")));
    }
    let count = m.robots;
    if !(2..=MAX_ROBOTS).contains(&count) {
        return Err(ctx.bad("model.robots", format!("expected 2 to {MAX_ROBOTS} robots, found {count}")));
    }
    let mat = |v: &toml::Value, field: &str| values::square(ctx, v, field, n).map(|m| m.to_nalgebra());
    let grasp = match &m.grasp {
        Some(v) => mat(v, "model.grasp")?,
        None => DMatrix::identity(n, n),
    };
    let base = Robot {
        mass: mat(&m.mass, "model.mass")?,
        damping: mat(&m.damping, "model.damping")?,
        stiffness: mat(&m.stiffness, "model.stiffness")?,
        grasp,
    };
    let mut robots = vec![base; count];
    let mut overridden: Vec<Option<usize>> = vec![None; count];
    for (k, o) in m.robot.iter().enumerate() {
        if let Some(Some(first)) = overridden.get(o.index) {
            return Err(ctx.bad(
                &format!("model.robot[{k}].index"),
                format!(
                    "robot {} is already overridden by model.robot[{first}]: give each robot one [[model.robot]] table",
                    o.index
                ),
            ));
        }
        if let Some(slot) = overridden.get_mut(o.index) {
            *slot = Some(k);
        }
        let r = robots.get_mut(o.index).ok_or_else(|| {
            ctx.bad(
                &format!("model.robot[{k}].index"),
                format!("expected a robot index below {count}, found {}", o.index),
            )
        })?;
        let field = |name: &str| format!("model.robot[{k}].{name}");
        for (v, slot, name) in [
            (&o.mass, &mut r.mass, "mass"),
            (&o.damping, &mut r.damping, "damping"),
            (&o.stiffness, &mut r.stiffness, "stiffness"),
            (&o.grasp, &mut r.grasp, "grasp"),
        ] {
            if let Some(v) = v {
                *slot = mat(v, &field(name))?;
            }
        }
    }
    let rotation = |v: &Option<toml::Value>, field: &str| match v {
        Some(v) => mat(v, field),
        None => Ok(DMatrix::identity(n, n)),
    };
    let team = Team {
        dim: n,
        robots,
        rotation_object: rotation(&m.rotation_object, "model.rotation_object")?,
        rotation_world: rotation(&m.rotation_world, "model.rotation_world")?,
        variant: m.variant,
    };
    team.validate(ctx.source)?;
    Ok(team)
}

/// The forms `formation.edges` takes, for messages.
const EDGE_FORMS: &str = "a list of [i, j] pairs of robot indices (integers from 0), \"all\", \"ring\" or { nearest = k }";

/// `formation.edges` as written: one of [`EDGE_FORMS`].
fn edge_spec(v: &toml::Value, ctx: Ctx<'_>) -> Result<EdgeSpec> {
    let field = "formation.edges";
    match v {
        toml::Value::String(name) => Ok(EdgeSpec::Named(name.clone())),
        toml::Value::Table(t) => match (t.get("nearest"), t.len()) {
            (Some(toml::Value::Integer(k)), 1) if *k >= 0 => Ok(EdgeSpec::Nearest { nearest: *k as usize }),
            (Some(other), 1) => Err(ctx.bad(
                "formation.edges.nearest",
                format!("expected a number of neighbours (an integer >= 1), found {other}"),
            )),
            _ => Err(ctx.bad(
                field,
                format!("expected {EDGE_FORMS}, found a table with keys {:?}", t.keys().collect::<Vec<_>>()),
            )),
        },
        toml::Value::Array(pairs) => pairs
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let pair = p.as_array().filter(|a| a.len() == 2).and_then(|a| {
                    let i = a[0].as_integer().filter(|i| *i >= 0)?;
                    let j = a[1].as_integer().filter(|j| *j >= 0)?;
                    Some([i as usize, j as usize])
                });
                pair.ok_or_else(|| {
                    ctx.bad(
                        &format!("formation.edges[{k}]"),
                        format!("expected a pair [i, j] of robot indices (integers from 0), found {p}"),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()
            .map(EdgeSpec::List),
        other => Err(ctx.bad(field, format!("expected {EDGE_FORMS}, found {other}"))),
    }
}

/// `formation.goal` as written: a list of positions or a generated shape table.
fn goal_spec(v: &toml::Value, ctx: Ctx<'_>) -> Result<GoalSpec> {
    match v {
        toml::Value::Array(points) => points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let coords = p
                    .as_array()
                    .map(|a| a.iter().map(super::values::number).collect::<Option<Vec<f64>>>());
                coords.flatten().ok_or_else(|| {
                    ctx.bad(
                        &format!("formation.goal[{i}]"),
                        format!("expected a position (a list of numbers), found {p}"),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()
            .map(GoalSpec::Points),
        toml::Value::Table(_) => v.clone().try_into::<GoalShape>().map(GoalSpec::Shape).map_err(|e| {
            ctx.bad(
                "formation.goal",
                format!(
                    "expected {{ shape = \"polygon\" or \"grid\", center = [x, y], radius, spacing, columns }}: {}",
                    super::one_line(e.message())
                ),
            )
        }),
        other => Err(ctx.bad(
            "formation.goal",
            format!("expected a list of positions (one per robot) or a shape table, found {other}"),
        )),
    }
}

/// `[formation]`: the goal and the edges, validated.
fn formation_of(f: &FormationSection, count: usize, n: usize, ctx: Ctx<'_>) -> Result<Formation> {
    let goal: Vec<Vec<f64>> = match &goal_spec(&f.goal, ctx)? {
        GoalSpec::Points(points) => {
            if points.len() != count {
                return Err(ctx.bad(
                    "formation.goal",
                    format!("expected {count} positions (one per robot), found {}", points.len()),
                ));
            }
            points
                .iter()
                .enumerate()
                .map(|(i, p)| point(p, n, ctx, &format!("formation.goal[{i}]"), false))
                .collect::<Result<_>>()?
        }
        GoalSpec::Shape(g) => goal_shape(g, count, n, ctx)?,
    };
    for i in 0..goal.len() {
        if let Some(j) = (0..i).find(|&j| goal[j] == goal[i]) {
            return Err(ctx.bad(
                &format!("formation.goal[{i}]"),
                format!(
                    "robots {j} and {i} have the same goal point {:?}: every robot needs a position of its own",
                    goal[i]
                ),
            ));
        }
    }
    let listed: Vec<[usize; 2]> = match &edge_spec(&f.edges, ctx)? {
        EdgeSpec::List(l) => l.clone(),
        EdgeSpec::Named(name) => match name.as_str() {
            "all" => generators::edges_all(count).into_iter().map(|(a, b)| [a, b]).collect(),
            "ring" => generators::edges_ring(count).into_iter().map(|(a, b)| [a, b]).collect(),
            other => {
                return Err(ctx.bad(
                    "formation.edges",
                    format!("expected a list of pairs, \"all\", \"ring\" or {{ nearest = k }}, found `{other}`"),
                ))
            }
        },
        EdgeSpec::Nearest { nearest } => {
            if *nearest == 0 || *nearest >= count {
                return Err(ctx.bad(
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
            return Err(ctx.bad(
                &field,
                format!("edge ({a}, {b}) names a robot that does not exist (robots are 0..{})", count - 1),
            ));
        }
        if a == b {
            return Err(ctx.bad(&field, format!("edge ({a}, {b}) joins a robot to itself")));
        }
        let e = (a.min(b), a.max(b));
        if edges.contains(&e) {
            return Err(ctx.bad(&field, format!("edge ({a}, {b}) is listed twice")));
        }
        edges.push(e);
    }
    if edges.is_empty() {
        return Err(ctx.bad("formation.edges", "expected at least one edge"));
    }
    Ok(Formation { edges, goal })
}

fn goal_shape(g: &GoalShape, count: usize, n: usize, ctx: Ctx<'_>) -> Result<Vec<Vec<f64>>> {
    let bad = |field: &str, msg: String| ctx.bad(&format!("formation.goal.{field}"), msg);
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

/// One number for every edge, or one per edge; all finite and >= 0.
fn per_edge(v: &toml::Value, edges: usize, ctx: Ctx<'_>, field: &str) -> Result<Vec<f64>> {
    let bad = |msg: String| ctx.bad(field, msg);
    let vals = match (values::number(v), v) {
        (Some(x), _) => vec![x; edges],
        (None, toml::Value::Array(items)) if items.len() == edges => items
            .iter()
            .map(|x| values::number(x).ok_or_else(|| bad(format!("expected numbers, found a {}", x.type_str()))))
            .collect::<Result<_>>()?,
        _ => return Err(bad(format!("expected a number or a list of {edges} numbers (one per edge)"))),
    };
    if let Some(x) = vals.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
        return Err(bad(format!("expected finite weights >= 0, found {x}")));
    }
    Ok(vals)
}

/// A point of dimension n; for n = 3, `planar` also accepts 2 coordinates (z = 0).
fn point(p: &[f64], n: usize, ctx: Ctx<'_>, field: &str, planar: bool) -> Result<Vec<f64>> {
    if let Some(x) = p.iter().find(|x| !x.is_finite()) {
        return Err(ctx.bad(field, format!("expected finite coordinates, found {x}")));
    }
    if p.len() == n {
        return Ok(p.to_vec());
    }
    if planar && n == 3 && p.len() == 2 {
        return Ok(vec![p[0], p[1], 0.0]);
    }
    let also = if planar && n == 3 { " (or 2: z = 0)" } else { "" };
    Err(ctx.bad(field, format!("expected {n} coordinates{also}, found {}", p.len())))
}

fn start_groups(groups: &[StartGroup], formation: &Formation, n: usize, ctx: Ctx<'_>, key: &str) -> Result<Vec<Start>> {
    let mut out = Vec::new();
    for (g, group) in groups.iter().enumerate() {
        let field = |name: &str| format!("{key}[{g}].{name}");
        let check_rotation = |r: f64| -> Result<()> {
            if !r.is_finite() || (n == 1 && r != 0.0) {
                return Err(ctx.bad(&field("rotation"), format!("expected a finite angle (0 when dim = 1), found {r}")));
            }
            Ok(())
        };
        let centred = |pts: &[Vec<f64>], rotation: f64, name: &str| -> Result<Vec<Start>> {
            pts.iter()
                .enumerate()
                .map(|(i, c)| {
                    let c = point(c, n, ctx, &format!("{}[{i}]", field(name)), true)?;
                    Ok(Start {
                        positions: generators::place_formation(&formation.goal, rotation, &c),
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
                    return Err(ctx.bad(&field("corners"), format!("expected at least 2 corners, found {}", corners.len())));
                }
                if !(spacing.is_finite() && *spacing > 0.0) {
                    return Err(ctx.bad(&field("spacing"), format!("expected a finite number > 0, found {spacing}")));
                }
                let cs: Vec<Vec<f64>> = corners
                    .iter()
                    .enumerate()
                    .map(|(i, c)| point(c, n, ctx, &format!("{}[{i}]", field("corners")), true))
                    .collect::<Result<_>>()?;
                let count = generators::boundary_count(&cs, *spacing);
                if count > MAX_STARTS as f64 {
                    return Err(ctx.bad(
                        &field("spacing"),
                        format!("spacing {spacing} gives {count:.0} starts; expected at most {MAX_STARTS}"),
                    ));
                }
                let pts = generators::boundary_points(&cs, *spacing);
                out.extend(centred(&pts, *rotation, "corners")?);
            }
            StartGroup::Positions { positions } => {
                for (i, s) in positions.iter().enumerate() {
                    let f = format!("{}[{i}]", field("positions"));
                    if s.len() != formation.goal.len() {
                        return Err(ctx.bad(
                            &f,
                            format!("expected {} positions (one per robot), found {}", formation.goal.len(), s.len()),
                        ));
                    }
                    let ps = s
                        .iter()
                        .enumerate()
                        .map(|(r, p)| point(p, n, ctx, &format!("{f}[{r}]"), false))
                        .collect::<Result<_>>()?;
                    out.push(Start { positions: ps });
                }
            }
            StartGroup::States { .. } | StartGroup::Columns { .. } => {
                return Err(ctx.bad(
                    &field("kind"),
                    "a team's starts are formations (kind = \"centroids\", \"boundary\" or \"positions\"); `states` and `columns` are for plants",
                ))
            }
        }
    }
    Ok(out)
}

/// A generated team for scale studies: `robots` identical robots in R^`dim` (the
/// paper's impedance), goal a regular polygon of radius `robots / 6` with ring edges,
/// one start per centroid (the goal rotated by 0.3 rad), Q = R = S = I, q = 5, and the
/// decentralised (`graph`) mask or the full gain.
pub fn ring_team(robots: usize, dim: usize, horizon: f64, step: f64, decentralised: bool, centroids: &[[f64; 2]]) -> Result<Problem> {
    let source = "generated ring team";
    if !(2..=MAX_ROBOTS).contains(&robots) || !(2..=3).contains(&dim) {
        return Err(Error::invalid(
            source,
            "robots",
            format!("expected 2 to {MAX_ROBOTS} robots in 2 or 3 dimensions, found {robots} in {dim}"),
        ));
    }
    let team = Team::identical(robots, dim, 1.0, 2.0 * 3f64.sqrt(), 3.0, crate::model::Variant::Paper);
    let goal = generators::polygon(robots, robots as f64 / 6.0, &[0.0, 0.0], dim);
    let formation = Formation {
        edges: generators::edges_ring(robots),
        goal,
    };
    let place = |c: &[f64; 2]| {
        let mut target = vec![c[0], c[1]];
        target.resize(dim, 0.0);
        Start {
            positions: generators::place_formation(&formation.goal, 0.3, &target),
        }
    };
    let starts: Vec<Start> = centroids.iter().map(place).collect();
    let layout = team.layout();
    let (nx, nu) = (layout.nx(), layout.nu());
    let identity = |n: usize| crate::linalg::SymWeight::scaled_identity(n, 1.0);
    let weights = Weights {
        state: identity(nx),
        input: identity(nu),
        terminal: identity(nx),
        cross: None,
    };
    let mask = decentralised.then(|| generators::graph_mask(robots, dim, &formation.edges));
    let synthesis = super::Synthesis {
        initial_gain: super::InitialGain::Zero,
        rule: super::RuleName::Abs,
        tolerance: 1e-3,
        max_iter: 10_000,
        mask,
        ties: None,
        solver: Default::default(),
        all_state_products: false,
    };
    let start_states = starts.iter().map(|s| layout.rest_state(&s.positions)).collect();
    let x_e = layout.rest_state(&formation.goal);
    Problem::assemble(
        (
            format!("ring{robots}-n{dim}-{}", if decentralised { "graph" } else { "full" }),
            String::new(),
            source.into(),
        ),
        Plant::Continuous(team.continuous()?),
        None,
        (x_e, vec![0.0; nu]),
        (start_states, Vec::new()),
        weights,
        (horizon, false, step),
        synthesis,
        Some(TeamPart {
            team,
            rigidity: vec![5.0; formation.edges.len()],
            formation,
            starts,
            holdout: Vec::new(),
            edge_length: None,
        }),
    )
}
