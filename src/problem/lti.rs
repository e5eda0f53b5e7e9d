//! The builder of problems on any linear plant (spec §8): `[plant]` with `a`, `b`
//! (continuous) or `ad`, `bd` (discrete), an optional output map `c` and equilibrium
//! `x_e`, `u_e`; starts as explicit states or as the columns of a matrix; the LQ cost
//! with an optional cross weight and terminal weight; a finite or infinite horizon.

use super::schema::{PlantSection, ProblemFile, StartGroup};
use super::values::{self, Ctx};
use super::{synthesis_of, time_of, Plant, Problem, Weights, MAX_STARTS, MAX_STATES};
use crate::error::Result;
use crate::linalg::{ColMat, SymWeight};
use crate::model::Continuous;

/// Relative size of the equilibrium residual `|A x_e + B u_e|` (or
/// `|Ad x_e + Bd u_e - x_e|`) that is still an equilibrium, against
/// `max(1, |A| |x_e| + |B| |u_e|)`: round-off of the data, not a modelling error.
pub const EQUILIBRIUM_TOLERANCE: f64 = 1e-9;

/// Validates a plant problem file (`[plant]`, or `[dynamics]`: a nonlinear plant whose
/// linearisation at the equilibrium is then the problem's LTI plant).
pub(crate) fn from_file(f: ProblemFile, ctx: Ctx<'_>) -> Result<Problem> {
    let (plant, output, x_e, u_e, nonlinear) = match (&f.plant, &f.dynamics) {
        (Some(p), None) => {
            let plant = plant_of(p, ctx)?;
            let output = output_of(p.c.as_ref(), plant.nx(), "plant.c", ctx)?;
            let x_e = match &p.x_e {
                Some(v) => values::vector(ctx, v, "plant.x_e", plant.nx())?,
                None => vec![0.0; plant.nx()],
            };
            let u_e = match &p.u_e {
                Some(v) => values::vector(ctx, v, "plant.u_e", plant.nu())?,
                None => vec![0.0; plant.nu()],
            };
            check_equilibrium(&plant, &x_e, &u_e, ctx)?;
            (plant, output, x_e, u_e, None)
        }
        (None, Some(d)) => {
            let (nonlinear, plant, output, x_e, u_e) = super::dynamics::plant_of(d, ctx)?;
            (plant, output, x_e, u_e, Some(nonlinear))
        }
        _ => unreachable!("Problem::from_file dispatches files with exactly one of [plant] and [dynamics] here"),
    };
    let (nx, nu) = (plant.nx(), plant.nu());
    let ny = output.as_ref().map_or(nx, |c| c.rows);

    let starts = start_groups(&f.starts, &x_e, ctx, "starts")?;
    if starts.is_empty() {
        return Err(ctx.bad("starts", "expected at least one design start"));
    }
    let holdout = start_groups(&f.holdout, &x_e, ctx, "holdout")?;

    let c = &f.cost;
    for (present, key) in [
        (c.rigidity.is_some(), "cost.rigidity"),
        (c.edge_length.is_some(), "cost.edge_length"),
    ] {
        if present {
            return Err(ctx.bad(
                key,
                "rigidity and edge-length penalties are robot-team terms ([model] + [formation]); a plant's cost is Q, R, N, S",
            ));
        }
    }
    let weights = Weights {
        state: values::weight(ctx, &c.state, "cost.state", nx, false)?,
        input: values::weight(ctx, &c.input, "cost.input", nu, true)?,
        terminal: match &c.terminal {
            Some(v) => values::weight(ctx, v, "cost.terminal", nx, false)?,
            None => SymWeight::scaled_identity(nx, 0.0),
        },
        cross: match &c.cross {
            Some(v) => Some(values::matrix_shaped(ctx, v, "cost.cross", nx, nu)?),
            None => None,
        },
    };
    if let Some(n) = &weights.cross {
        check_joint_weight(&weights.state, &weights.input, n, ctx)?;
    }

    let time = time_of(&f.time, ctx)?;
    if time.1 && nonlinear.is_some() {
        return Err(ctx.bad(
            "time.horizon",
            "J_inf is defined for linear plants; a [dynamics] plant needs a finite horizon (horizon = T)",
        ));
    }
    if time.1 && matches!(plant, Plant::Discrete { .. }) {
        return Err(ctx.bad(
            "time.horizon",
            "J_inf is defined for continuous plants (a, b); for a discrete plant give a finite horizon",
        ));
    }
    let synthesis = synthesis_of(&f.synthesis, &f.solver, ctx, nu, ny, None)?;
    let mut problem = Problem::assemble(
        (f.name, f.description, ctx.source.into()),
        plant,
        output,
        (x_e, u_e),
        (starts, holdout),
        weights,
        time,
        synthesis,
        None,
    )?;
    problem.nonlinear = nonlinear;
    Ok(problem)
}

/// The output map `C` (`ny x nx`, `ny >= 1`) at `key`, when given.
pub(crate) fn output_of(v: Option<&toml::Value>, nx: usize, key: &str, ctx: Ctx<'_>) -> Result<Option<ColMat>> {
    let Some(v) = v else { return Ok(None) };
    let c = values::any_matrix(ctx, v, key)?;
    if c.cols != nx || c.rows == 0 {
        return Err(ctx.bad(
            key,
            format!("expected ny rows of {nx} numbers (C is ny x nx), found {}x{}", c.rows, c.cols),
        ));
    }
    Ok(Some(c))
}

/// `a`, `b` or `ad`, `bd`, with their shapes checked.
fn plant_of(p: &PlantSection, ctx: Ctx<'_>) -> Result<Plant> {
    let (first, second, discrete) = match (&p.a, &p.b, &p.ad, &p.bd) {
        (Some(a), Some(b), None, None) => (a, b, false),
        (None, None, Some(ad), Some(bd)) => (ad, bd, true),
        (Some(_), _, Some(_), _) | (_, Some(_), _, Some(_)) => {
            return Err(ctx.bad("plant", "expected either a, b (continuous) or ad, bd (discrete), found both kinds"))
        }
        (Some(_), None, ..) => return Err(ctx.bad("plant.b", "a continuous plant needs b (nx x nu) beside a")),
        (None, Some(_), ..) => return Err(ctx.bad("plant.a", "a continuous plant needs a (nx x nx) beside b")),
        (None, None, Some(_), None) => return Err(ctx.bad("plant.bd", "a discrete plant needs bd (nx x nu) beside ad")),
        (None, None, None, Some(_)) => return Err(ctx.bad("plant.ad", "a discrete plant needs ad (nx x nx) beside bd")),
        (None, None, None, None) => return Err(ctx.bad("plant", "expected a, b (continuous: dx/dt = A x + B u) or ad, bd (discrete)")),
    };
    let (ka, kb) = if discrete {
        ("plant.ad", "plant.bd")
    } else {
        ("plant.a", "plant.b")
    };
    let a = values::any_matrix(ctx, first, ka)?;
    if a.rows != a.cols || a.rows == 0 {
        return Err(ctx.bad(ka, format!("expected a square matrix (nx x nx), found {}x{}", a.rows, a.cols)));
    }
    let nx = a.rows;
    if nx > MAX_STATES {
        return Err(ctx.bad(ka, format!("expected at most {MAX_STATES} states, found {nx}")));
    }
    let b = values::any_matrix(ctx, second, kb)?;
    if b.rows != nx || b.cols == 0 {
        return Err(ctx.bad(
            kb,
            format!("expected {nx} rows (one per state) of nu >= 1 numbers, found {}x{}", b.rows, b.cols),
        ));
    }
    Ok(if discrete {
        Plant::Discrete { ad: a, bd: b }
    } else {
        Plant::Continuous(Continuous {
            a: a.to_nalgebra(),
            b: b.to_nalgebra(),
        })
    })
}

/// `A x_e + B u_e = 0` (continuous) or `Ad x_e + Bd u_e = x_e` (discrete), to
/// [`EQUILIBRIUM_TOLERANCE`].
fn check_equilibrium(plant: &Plant, x_e: &[f64], u_e: &[f64], ctx: Ctx<'_>) -> Result<()> {
    let (a, b, discrete) = match plant {
        Plant::Continuous(c) => (ColMat::from_nalgebra(&c.a), ColMat::from_nalgebra(&c.b), false),
        Plant::Discrete { ad, bd } => (ad.clone(), bd.clone(), true),
    };
    let nx = a.rows;
    let mut worst = 0.0f64;
    let mut scale = 1.0f64;
    for i in 0..nx {
        let (mut r, mut s) = (if discrete { -x_e[i] } else { 0.0 }, if discrete { x_e[i].abs() } else { 0.0 });
        for (j, x) in x_e.iter().enumerate() {
            r += a.get(i, j) * x;
            s += (a.get(i, j) * x).abs();
        }
        for (j, u) in u_e.iter().enumerate() {
            r += b.get(i, j) * u;
            s += (b.get(i, j) * u).abs();
        }
        worst = worst.max(r.abs());
        scale = scale.max(s);
    }
    if worst > EQUILIBRIUM_TOLERANCE * scale {
        let eq = if discrete { "Ad x_e + Bd u_e = x_e" } else { "A x_e + B u_e = 0" };
        return Err(ctx.bad(
            "plant.x_e",
            format!(
                "(x_e, u_e) is not an equilibrium: expected {eq}, the residual is {worst:e} (relative {:.3e})",
                worst / scale
            ),
        ));
    }
    Ok(())
}

/// `[Q N; N' R] >= 0`, checked as `Q - N R^-1 N' >= 0` (R is positive definite).
fn check_joint_weight(q: &SymWeight, r: &SymWeight, n: &ColMat, ctx: Ctx<'_>) -> Result<()> {
    let (q, r, n) = (q.to_dense().to_nalgebra(), r.to_dense().to_nalgebra(), n.to_nalgebra());
    let Some(rn) = r.clone().cholesky().map(|c| c.solve(&n.transpose())) else {
        return Err(ctx.bad("cost.input", "expected a positive definite R"));
    };
    let nrn = &n * rn;
    let scale = q.amax().max(nrn.amax()).max(f64::MIN_POSITIVE);
    let schur = &q - nrn;
    let schur = (&schur + schur.transpose()) * 0.5;
    let smallest = nalgebra::SymmetricEigen::new(schur)
        .eigenvalues
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    if smallest < -1e-10 * scale {
        return Err(ctx.bad(
            "cost.cross",
            format!("expected [Q N; N' R] positive semidefinite, but Q - N R^-1 N' has eigenvalue {smallest:e}"),
        ));
    }
    Ok(())
}

/// `[[starts]]` of a plant: `kind = "states"` (rows, one per start) or `kind = "columns"`
/// (each column one deviation `x0 - x_e`).
fn start_groups(groups: &[StartGroup], x_e: &[f64], ctx: Ctx<'_>, key: &str) -> Result<Vec<Vec<f64>>> {
    let nx = x_e.len();
    let mut out: Vec<Vec<f64>> = Vec::new();
    for (g, group) in groups.iter().enumerate() {
        match group {
            StartGroup::States { states } => {
                let field = format!("{key}[{g}].states");
                let m = values::any_matrix(ctx, states, &field)?;
                if m.cols != nx {
                    return Err(ctx.bad(
                        &field,
                        format!("expected rows of {nx} numbers (one state per start), found {}x{}", m.rows, m.cols),
                    ));
                }
                out.extend((0..m.rows).map(|i| (0..nx).map(|j| m.get(i, j)).collect()));
            }
            StartGroup::Columns { matrix } => {
                let field = format!("{key}[{g}].matrix");
                let m = values::any_matrix(ctx, matrix, &field)?;
                if m.rows != nx {
                    return Err(ctx.bad(
                        &field,
                        format!("expected {nx} rows (each column one x0 - x_e), found {}x{}", m.rows, m.cols),
                    ));
                }
                out.extend(m.data.chunks_exact(nx).map(|col| col.iter().zip(x_e).map(|(d, e)| d + e).collect()));
            }
            _ => {
                return Err(ctx.bad(
                    &format!("{key}[{g}].kind"),
                    "a plant's starts are `states` (one row per start) or `columns` (of X0); formations are for robot teams",
                ))
            }
        }
        if out.len() > MAX_STARTS {
            return Err(ctx.bad(key, format!("expected at most {MAX_STARTS} starts")));
        }
    }
    Ok(out)
}

/// What [`random_plant`] makes.
#[derive(Clone, Debug, PartialEq)]
pub struct RandomPlant {
    pub nx: usize,
    pub nu: usize,
    /// Outputs of static output feedback; `None` = state feedback.
    pub ny: Option<usize>,
    pub starts: usize,
    pub horizon: f64,
    pub step: f64,
    /// Dense random Q and R (else identities); S = I either way.
    pub dense_weights: bool,
    pub seed: u64,
}

/// A random continuous plant for benchmarks and scaling studies: entries of A, B, C and
/// the starts standard normal (ChaCha8 from `seed`), A divided by `sqrt(nx)` and shifted
/// so that its spectral abscissa is -0.5; Q, R identities or `F'F / n + 0.1 I` for a
/// random square F.
pub fn random_plant(spec: &RandomPlant) -> Result<Problem> {
    use rand::SeedableRng;
    use rand_distr_normal::sample;
    let source = format!("random plant (seed {})", spec.seed);
    let (nx, nu) = (spec.nx, spec.nu);
    if nx == 0 || nu == 0 || nx > MAX_STATES || spec.starts == 0 || spec.ny == Some(0) {
        return Err(crate::error::Error::invalid(
            &source,
            "size",
            "expected 1 <= nx <= MAX_STATES, nu, ny, starts >= 1",
        ));
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(spec.seed);
    let mut normal = |rows: usize, cols: usize| ColMat::from_fn(rows, cols, |_, _| sample(&mut rng));
    let mut a = normal(nx, nx);
    let scale = 1.0 / (nx as f64).sqrt();
    a.data.iter_mut().for_each(|v| *v *= scale);
    let shift = crate::model::spectral_abscissa(&a.to_nalgebra())? + 0.5;
    for i in 0..nx {
        a.data[i + i * nx] -= shift;
    }
    let b = normal(nx, nu);
    let c = spec.ny.map(|ny| normal(ny, nx));
    let starts: Vec<Vec<f64>> = (0..spec.starts).map(|_| normal(nx, 1).data).collect();
    let mut weight = |n: usize| -> Result<SymWeight> {
        if !spec.dense_weights {
            return Ok(SymWeight::scaled_identity(n, 1.0));
        }
        let f = normal(n, n);
        let mut w = ColMat::zeros(n, n);
        crate::linalg::gemm(w.view_mut(), false, f.view().transpose(), f.view(), 1.0 / n as f64);
        for i in 0..n {
            w.data[i + i * n] += 0.1;
        }
        SymWeight::from_matrix(w, true).map_err(|d| crate::error::Error::invalid(&source, "cost", d.to_string()))
    };
    let weights = Weights {
        state: weight(nx)?,
        input: weight(nu)?,
        terminal: SymWeight::scaled_identity(nx, 1.0),
        cross: None,
    };
    let ny = spec.ny.unwrap_or(nx);
    let synthesis = super::Synthesis {
        initial_gain: super::InitialGain::Zero,
        rule: super::RuleName::Rel,
        tolerance: 1e-9,
        max_iter: 10_000,
        mask: None,
        ties: None,
        solver: Default::default(),
        all_state_products: false,
    };
    debug_assert_eq!(c.as_ref().map_or(nx, |c| c.rows), ny);
    Problem::assemble(
        (format!("random-nx{nx}-nu{nu}-seed{}", spec.seed), String::new(), source),
        Plant::Continuous(Continuous {
            a: a.to_nalgebra(),
            b: b.to_nalgebra(),
        }),
        c,
        (vec![0.0; nx], vec![0.0; nu]),
        (starts, Vec::new()),
        weights,
        (spec.horizon, false, spec.step),
        synthesis,
        None,
    )
}

/// Standard normal draws by the Box-Muller transform (two uniforms per draw; enough for
/// test matrices, and free of another dependency).
mod rand_distr_normal {
    use rand::Rng;

    pub fn sample(rng: &mut impl Rng) -> f64 {
        let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}
