//! A vector field written as expressions: `dx/dt = f(x, u)` with each `f_i` a formula in
//! named states, inputs and parameters (a problem file's `[dynamics]`), e.g.
//!
//! ```text
//! states = ["theta", "omega"], inputs = ["torque"], parameters g_l = 9.81, c = 0.5
//! f = ["omega", "g_l * sin(theta) - c * omega + torque"]
//! ```
//!
//! The formulas are parsed once by [exmex](https://docs.rs/exmex) (operators `+ - * / ^`,
//! `sin cos tan asin acos atan sinh cosh tanh asinh acosh atanh exp ln log log2 log10
//! sqrt`, constants `PI`, `E`, `TAU`). At construction their first partial derivatives
//! in `z = (x, u)` are formed symbolically, once: a derivative whose text is a number,
//! or has no state or input in it, is kept as a number (most of a Jacobian's entries,
//! `d f_i / d z_j` when `f_i` is affine in `z_j`), and the second derivative in `z_j`,
//! `z_k` is zero unless `d f_i / d z_j` has `z_k` in it or `d f_i / d z_k` has `z_j`.
//! The derivatives that vary are evaluated one of two ways, whichever is cheaper by
//! [`JET_COST`] and [`JET2_COST`]: as their symbolic formulas (and the second
//! derivatives' formed symbolically too), or by forward-mode automatic differentiation
//! ([`jet`]), `f_i` run on dual numbers seeded along the variables its derivatives vary
//! in, one evaluation giving its whole row of `f_z` (and, on hyper-dual numbers, of
//! `(d^2 f_i / dz^2) dz`). exmex does not simplify a derivative or share its common
//! parts, so the symbolic formulas grow with each differentiation: on the cart-pole
//! (`problems/cart-pole.toml`) they took 3.20 µs per `jacobians` call and 11.3 µs per
//! second-derivative product, the jets 1.9 and 2.0 µs (one run each; the README's
//! "Speed" has the benchmarks). Either way the Jacobians and second derivatives are
//! exact to rounding, not finite differences, and under [`super::Rk4`] it is a plant
//! with exact Jacobians and second derivatives like any hand-written [`VectorField`].
//!
//! exmex's operators without a derivative (`abs`, `signum`, `min`, `max`, `atan2`,
//! `cbrt`, `floor`, ...) are refused anywhere in a formula that has a state or an input
//! (exmex differentiates the whole expression, so `abs(k) * x` is refused too; write
//! the parameter's value instead), saying which.

mod jet;

use super::VectorField;
use crate::error::{Error, Result};
use exmex::prelude::*;
use exmex::{Differentiate, FloatOpsFactory, MakeOperators};
use jet::{Ad, AdOps, Jet, Jet2, Tangent, LANES};
use nalgebra::{Const, Vector1, U1};
use num_dual::Derivative;

/// Source name of [`Expressions::new`]'s errors (a problem file renames it).
const SOURCE: &str = "Expressions";

/// Stack of the thread [`Expressions::new`] reads the formulas on: 64 MiB, sixteen
/// times what a sum of 40 `sin` terms needs (address space reserved, not memory, until
/// used).
const BUILD_STACK: usize = 64 << 20;

/// One formula and where each of its variables (in exmex's alphabetical order) sits in
/// the point `(x, u, p)`.
#[derive(Clone, Debug)]
struct Formula {
    expr: FlatEx<f64>,
    slots: Vec<usize>,
}

impl Formula {
    /// The formula at the point `point = (x, u, p)`.
    fn at(&self, point: &[f64]) -> f64 {
        eval_at(&self.expr, self.slots.len(), |s| point[self.slots[s]], f64::NAN)
    }
}

/// `expr` at the variables `seed(0), seed(1), ...` (`n` of them; on the stack for up
/// to 16), on floats or forward-mode numbers. The slice always has the formula's
/// length, so exmex cannot refuse it; `nan` rather than a panic if it ever did.
fn eval_at<'a, T: Copy, E: Express<'a, T>>(expr: &E, n: usize, seed: impl Fn(usize) -> T, nan: T) -> T {
    const ON_STACK: usize = 16;
    let result = if n <= ON_STACK {
        let mut vars = [nan; ON_STACK];
        for (s, v) in vars[..n].iter_mut().enumerate() {
            *v = seed(s);
        }
        expr.eval(&vars[..n])
    } else {
        expr.eval(&(0..n).map(seed).collect::<Vec<_>>())
    };
    result.unwrap_or(nan)
}

/// A derivative: identically zero, a number, a (symbolic) formula, or one that
/// [`Varying::first`] evaluates on jets.
#[derive(Clone, Debug)]
enum Entry {
    Zero,
    Number(f64),
    Formula(Box<Formula>),
    Jet,
}

impl Entry {
    /// The entry at `point = (x, u, p)`, a jet's as 0 (filled in after).
    fn at(&self, point: &[f64]) -> f64 {
        match self {
            Entry::Zero | Entry::Jet => 0.0,
            Entry::Number(c) => *c,
            Entry::Formula(f) => f.at(point),
        }
    }
}

/// How many float evaluations of a formula one evaluation on [`Jet`]s costs (per
/// [`LANES`] directions), and on [`Jet2`]s: the cart-pole's `f_2`, `f_3` took 1.5 µs on
/// jets beside 0.4 µs for the whole field on floats (0.2 µs each), 2.0 µs on hyper-dual
/// jets. A formula's varying derivatives are evaluated as their symbolic formulas when
/// those are shorter, in all, than this many times the formula (lengths of exmex's
/// texts): the pendulum's `g_l * cos(theta)` is, the cart-pole's 844 characters of
/// `d f_3 / d(theta, omega, force)` against 133 of `f_3` are not.
const JET_COST: usize = 4;
const JET2_COST: usize = 5;

/// How the derivatives that vary are evaluated: the cheaper way by [`JET_COST`] and
/// [`JET2_COST`] (always, outside the tests), or all one way.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Evaluation {
    Cheaper,
    #[cfg_attr(not(test), allow(dead_code))]
    Symbolic,
    #[cfg_attr(not(test), allow(dead_code))]
    Jets,
}

/// The formula `f_i` on forward-mode numbers, for the derivatives of it that vary.
#[derive(Clone, Debug)]
struct Varying {
    /// Which formula.
    i: usize,
    /// Where each of its variables sits in the point `(x, u, p)` (as [`Formula::slots`]).
    slots: Vec<usize>,
    /// The variables its derivatives vary in: `(variable of the formula, z index)`.
    wrt: Vec<(usize, usize)>,
    /// `f_i` on [`Jet`]s, when its first derivatives are evaluated so: the row
    /// `d f_i / d z_j` for `j` in `wrt`.
    first: Option<FlatEx<Ad<Jet>, AdOps<Jet>>>,
    /// `f_i` on [`Jet2`]s, when a second derivative of it is not identically zero and
    /// they are evaluated so.
    second: Option<FlatEx<Ad<Jet2>, AdOps<Jet2>>>,
}

/// [`eval_at`] on the forward-mode numbers `D`.
fn evaluate<D: Tangent>(expr: &FlatEx<Ad<D>, AdOps<D>>, n: usize, seed: impl Fn(usize) -> D) -> D {
    eval_at(expr, n, |s| Ad(seed(s)), Ad(D::from(f64::NAN))).0
}

impl Varying {
    /// `d f_i / d z_j` at `point = (x, u, p)` for each `j` of `wrt`, into `row(j, value)`.
    fn first_at(&self, point: &[f64], mut row: impl FnMut(usize, f64)) {
        let Some(expr) = &self.first else { return };
        for chunk in self.wrt.chunks(LANES) {
            let r = evaluate(expr, self.slots.len(), |s| {
                let x = Jet::from_re(point[self.slots[s]]);
                match chunk.iter().position(|&(v, _)| v == s) {
                    Some(lane) => x.derivative(lane),
                    None => x,
                }
            });
            let d = r.eps.unwrap_generic(Const::<LANES>, U1);
            for (lane, &(_, j)) in chunk.iter().enumerate() {
                row(j, d[lane]);
            }
        }
    }

    /// `((d^2 f_i / dz^2) dz)_j` for each `j` of `wrt` (`dz(j)` the direction's
    /// entry `j`), into `row(j, value)`; nothing when the second derivatives are all
    /// zero.
    fn second_at(&self, point: &[f64], dz: impl Fn(usize) -> f64, mut row: impl FnMut(usize, f64)) {
        let Some(expr) = &self.second else { return };
        for chunk in self.wrt.chunks(LANES) {
            let r = evaluate(expr, self.slots.len(), |s| {
                let mut x = Jet2::from_re(point[self.slots[s]]);
                // The direction only in the variables the derivatives vary in: the
                // Hessian's rows and columns of the others are zero.
                if let Some(&(_, j)) = self.wrt.iter().find(|&&(v, _)| v == s) {
                    x.eps1 = Derivative::some(Vector1::new(dz(j)));
                }
                match chunk.iter().position(|&(v, _)| v == s) {
                    Some(lane) => x.derivative2(lane),
                    None => x,
                }
            });
            let h = r.eps1eps2.unwrap_generic(Const::<1>, Const::<LANES>);
            for (lane, &(_, j)) in chunk.iter().enumerate() {
                row(j, h[lane]);
            }
        }
    }
}

/// The vector field of the module docs.
#[derive(Clone, Debug)]
pub struct Expressions {
    nx: usize,
    nu: usize,
    /// The parameters' values, `p` of the point `(x, u, p)`.
    parameters: Vec<f64>,
    f: Vec<Formula>,
    /// `df_i/dz_j` at `i + nx j` (`j < nx + nu`); the [`Entry::Jet`] ones come from
    /// [`Expressions::varying`].
    first: Vec<Entry>,
    /// `d^2 f_i / dz_j dz_k` for `j <= k` as symbolic formulas, the entries not
    /// identically zero, of the formulas whose second derivatives are evaluated so.
    second: Vec<(usize, usize, usize, Entry)>,
    /// The formulas with derivatives that vary, on forward-mode numbers.
    varying: Vec<Varying>,
    /// Number of second derivatives not identically zero (`j <= k`).
    curvature: usize,
    /// The first derivatives folded to numbers at load because no state or input is in
    /// them (their index in `first`, their formula): [`Expressions::with_parameters`]
    /// folds them again at other parameter values.
    folded: Vec<(usize, Formula)>,
    /// A derivative with no state or input was not finite at the parameters' values (and
    /// so varies): at others it may fold, so [`Expressions::with_parameters`] reads the
    /// formulas anew.
    unfolded: bool,
    /// What it was made of (for [`Expressions::with_parameters`]).
    source: Source,
}

/// The arguments of [`Expressions::new`].
#[derive(Clone, Debug)]
struct Source {
    states: Vec<String>,
    inputs: Vec<String>,
    parameters: Vec<(String, f64)>,
    formulas: Vec<String>,
}

/// Whether `name` is one exmex reads as a variable: `[a-zA-Z_][a-zA-Z_0-9]*` and not
/// one of its operators or constants.
fn check_name(name: &str, field: &str, reserved: &[&str]) -> Result<()> {
    let mut chars = name.chars();
    let well_formed =
        chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_') && chars.all(|c| c.is_ascii_alphanumeric() || c == '_');
    if !well_formed {
        return Err(Error::invalid(
            SOURCE,
            field,
            format!("expected a name of letters, digits and underscores that starts with a letter or underscore, found `{name}`"),
        ));
    }
    if reserved.contains(&name) {
        return Err(Error::invalid(
            SOURCE,
            field,
            format!("`{name}` is an operator or constant of the formulas; expected another name"),
        ));
    }
    Ok(())
}

/// exmex's message without the operator dumps some of them carry (they print function
/// addresses, which would make the message differ from run to run).
fn message(e: &exmex::ExError) -> String {
    let text = e.to_string();
    let text = text.strip_prefix("ExError { msg: \"").unwrap_or(&text);
    let cut = [", Operator {", " Operator {", "\" }"]
        .iter()
        .filter_map(|m| text.find(m))
        .min()
        .unwrap_or(text.len());
    text[..cut].trim().to_string()
}

/// The point `(z, p)` the derivatives with no state or input in them are folded at:
/// any `z` would do, and this one keeps the test of `build` simple to reproduce.
fn fold_point(nz: usize, parameters: &[f64]) -> Vec<f64> {
    (0..nz).map(|z| 0.5 + 0.1 * z as f64).chain(parameters.iter().copied()).collect()
}

/// A derivative with no state or input in it, at the parameters' values: zero, a number,
/// or `None` where it is not finite (it is then evaluated as it varies).
fn fold(c: f64) -> Option<Entry> {
    match c {
        0.0 => Some(Entry::Zero),
        c if c.is_finite() => Some(Entry::Number(c)),
        _ => None,
    }
}

/// What a symbolic derivative is: [`Entry::Zero`] or [`Entry::Number`] when its text is
/// a number, else its formula.
fn symbolic(expr: FlatEx<f64>) -> std::result::Result<Entry, Box<FlatEx<f64>>> {
    match expr.unparse().trim().parse::<f64>() {
        Ok(0.0) => Ok(Entry::Zero),
        Ok(c) => Ok(Entry::Number(c)),
        Err(_) => Err(Box::new(expr)),
    }
}

impl Expressions {
    /// The field `dx_i/dt = formulas[i]` in the named `states` (one formula each),
    /// `inputs` (at least one) and `parameters` (name and value). Names are distinct,
    /// of letters, digits and underscores, and not an operator or constant of the
    /// formulas (`e`, `E`, `PI`, `sin`, ...); every variable of a formula is one of
    /// them; every parameter value is finite. Errors name the field (`states[i]`,
    /// `f[i]`, `parameters.NAME`) and what was expected.
    ///
    /// exmex parses and differentiates recursively, with a stack that grows with a
    /// formula's length (a sum of 20 `sin` terms overflows the 2 MiB of a spawned
    /// thread, of 40 fits in 4 MiB), so the work runs on a thread of its own with
    /// a 64 MiB stack, whichever thread calls.
    pub fn new(states: &[String], inputs: &[String], parameters: &[(String, f64)], formulas: &[String]) -> Result<Self> {
        Self::build_on_own_thread(states, inputs, parameters, formulas, Evaluation::Cheaper)
    }

    /// [`Expressions::build`] on a thread of its own with a [`BUILD_STACK`] stack.
    fn build_on_own_thread(
        states: &[String],
        inputs: &[String],
        parameters: &[(String, f64)],
        formulas: &[String],
        how: Evaluation,
    ) -> Result<Self> {
        std::thread::scope(|scope| {
            std::thread::Builder::new()
                .name("trajbench-formulas".into())
                .stack_size(BUILD_STACK)
                .spawn_scoped(scope, || Self::build(states, inputs, parameters, formulas, how))
                .map_err(|e| Error::invalid(SOURCE, "f", format!("cannot start the thread that reads the formulas: {e}")))?
                .join()
                .unwrap_or_else(|_| {
                    Err(Error::invalid(
                        SOURCE,
                        "f",
                        "reading the formulas failed unexpectedly; expected formulas exmex can read",
                    ))
                })
        })
    }

    /// [`Expressions::new`] on the calling thread, the varying derivatives evaluated as
    /// `how` says.
    fn build(states: &[String], inputs: &[String], parameters: &[(String, f64)], formulas: &[String], how: Evaluation) -> Result<Self> {
        let (nx, nu) = (states.len(), inputs.len());
        if nx == 0 {
            return Err(Error::invalid(SOURCE, "states", "expected at least one state name"));
        }
        if nu == 0 {
            return Err(Error::invalid(SOURCE, "inputs", "expected at least one input name"));
        }
        if formulas.len() != nx {
            return Err(Error::invalid(
                SOURCE,
                "f",
                format!(
                    "expected one formula per state ({nx}: d/dt of {}), found {}",
                    states.join(", "),
                    formulas.len()
                ),
            ));
        }
        let operators = FloatOpsFactory::<f64>::make();
        let reserved: Vec<&str> = operators.iter().map(|o| o.repr()).collect();
        let mut names: Vec<(&str, String)> = Vec::new();
        let fields = states
            .iter()
            .enumerate()
            .map(|(i, s)| (s.as_str(), format!("states[{i}]")))
            .chain(inputs.iter().enumerate().map(|(i, s)| (s.as_str(), format!("inputs[{i}]"))))
            .chain(parameters.iter().map(|(s, _)| (s.as_str(), format!("parameters.{s}"))));
        for (name, field) in fields {
            check_name(name, &field, &reserved)?;
            if let Some((_, first)) = names.iter().find(|(n, _)| *n == name) {
                return Err(Error::invalid(
                    SOURCE,
                    field,
                    format!("`{name}` is already the name of {first}; expected distinct names"),
                ));
            }
            names.push((name, field));
        }
        for (name, value) in parameters {
            if !value.is_finite() {
                return Err(Error::invalid(
                    SOURCE,
                    format!("parameters.{name}"),
                    format!("expected a finite number, found {value}"),
                ));
            }
        }
        let known = || {
            format!(
                "states {}; inputs {}{}",
                states.join(", "),
                inputs.join(", "),
                if parameters.is_empty() {
                    String::new()
                } else {
                    format!(
                        "; parameters {}",
                        parameters.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", ")
                    )
                }
            )
        };
        let nz = nx + nu;
        let parameter_values: Vec<f64> = parameters.iter().map(|(_, v)| *v).collect();
        let mut f = Vec::with_capacity(nx);
        let mut first = vec![Entry::Zero; nx * nz];
        let (mut folded, mut unfolded) = (Vec::new(), false);
        let (mut second, mut varying, mut curvature) = (Vec::new(), Vec::new(), 0);
        for (i, text) in formulas.iter().enumerate() {
            let field = format!("f[{i}]");
            let expr = FlatEx::<f64>::parse(text)
                .map_err(|e| Error::invalid(SOURCE, &field, format!("cannot read `{text}` as a formula: {}", message(&e))))?;
            let mut slots = Vec::with_capacity(expr.var_names().len());
            for v in expr.var_names() {
                match names.iter().position(|(n, _)| n == v) {
                    Some(s) => slots.push(s),
                    None => {
                        return Err(Error::invalid(
                            SOURCE,
                            &field,
                            format!(
                                "`{v}` in `{text}` is not a state, an input or a parameter (expected one of: {})",
                                known()
                            ),
                        ))
                    }
                }
            }
            // Derivatives in z only: a variable of the formula that is a state or input.
            let local = |z: usize| slots.iter().position(|&s| s == z);
            let wrt_name = |z: usize| if z < nx { states[z].as_str() } else { inputs[z - nx].as_str() };
            let partial = |e: &FlatEx<f64>, at: usize, z: usize| {
                e.clone().partial(at).map_err(|err| {
                    Error::invalid(
                        SOURCE,
                        &field,
                        format!(
                            "`{text}` has no derivative in `{}` ({}): expected operators with derivatives",
                            wrt_name(z),
                            message(&err)
                        ),
                    )
                })
            };
            // The symbolic first derivatives, to tell which are numbers: d f_i / d z_j
            // is one when its text is a number, or when no state or input is in it (it
            // is then taken once, here, at a point where it is finite: exmex does not
            // simplify `0.0-{c}`). The second derivative in z_j and z_k is zero when
            // neither d f_i / d z_j has z_k in it nor d f_i / d z_k has z_j.
            let point = fold_point(nz, &parameter_values);
            let mut wrt: Vec<(usize, usize, Box<FlatEx<f64>>)> = Vec::new();
            let mut reads: Vec<(usize, usize)> = Vec::new();
            for j in 0..nz {
                let Some(at) = local(j) else { continue };
                let dj = partial(&expr, at, j)?;
                let text_j = dj.unparse().to_string();
                reads.extend(
                    (0..nz)
                        .filter(|&k| local(k).is_some() && text_j.contains(&format!("{{{}}}", wrt_name(k))))
                        .map(|k| (j, k)),
                );
                first[i + nx * j] = match symbolic(dj) {
                    Ok(e) => e,
                    Err(d) if reads.iter().any(|&(r, _)| r == j) => {
                        wrt.push((at, j, d));
                        Entry::Jet
                    }
                    Err(d) => {
                        let constant = Formula {
                            expr: (*d).clone(),
                            slots: slots.clone(),
                        };
                        match fold(constant.at(&point)) {
                            Some(e) => {
                                folded.push((i + nx * j, constant));
                                e
                            }
                            None => {
                                unfolded = true;
                                wrt.push((at, j, d));
                                Entry::Jet
                            }
                        }
                    }
                };
            }
            let structural = {
                let zs: Vec<usize> = (0..nz).filter(|&j| local(j).is_some()).collect();
                let nonzero = |j: usize, k: usize| reads.contains(&(j, k)) || reads.contains(&(k, j));
                zs.iter()
                    .enumerate()
                    .map(|(a, &j)| zs[a..].iter().filter(|&&k| nonzero(j, k)).count())
                    .sum::<usize>()
            };
            let formula = Formula { expr, slots };
            if wrt.is_empty() {
                f.push(formula);
                continue;
            }
            // Symbolic or jets (JET_COST), the first derivatives and then the second.
            let size = formula.expr.unparse().len() * wrt.len().div_ceil(LANES);
            let symbolic_first = match how {
                Evaluation::Cheaper => wrt.iter().map(|(_, _, d)| d.unparse().len()).sum::<usize>() <= JET_COST * size,
                Evaluation::Symbolic => true,
                Evaluation::Jets => false,
            };
            let mut symbolic_second = None;
            if symbolic_first {
                let mut entries = Vec::new();
                let mut length = 0;
                'pairs: for (a, (_, j, dj)) in wrt.iter().enumerate() {
                    for (bt, k, _) in &wrt[a..] {
                        let Ok(djk) = dj.clone().partial(*bt) else {
                            // exmex lacks a second derivative it could have: jets.
                            entries.clear();
                            length = usize::MAX;
                            break 'pairs;
                        };
                        length += djk.unparse().len();
                        match symbolic(djk) {
                            Ok(Entry::Zero) => {}
                            Ok(e) => entries.push((i, (*j).min(*k), (*j).max(*k), e)),
                            Err(d) => entries.push((
                                i,
                                (*j).min(*k),
                                (*j).max(*k),
                                Entry::Formula(Box::new(Formula {
                                    expr: *d,
                                    slots: formula.slots.clone(),
                                })),
                            )),
                        }
                    }
                }
                if length <= JET2_COST * size || (how == Evaluation::Symbolic && length < usize::MAX) {
                    symbolic_second = Some(entries);
                }
                for (_, j, d) in &wrt {
                    first[i + nx * j] = Entry::Formula(Box::new(Formula {
                        expr: (**d).clone(),
                        slots: formula.slots.clone(),
                    }));
                }
            }
            let curved = !reads.is_empty();
            // The formula parsed on floats, and its operators all have derivatives, so
            // it parses on the forward-mode numbers too.
            let on_jets = |e: exmex::ExError| {
                Error::invalid(
                    SOURCE,
                    &field,
                    format!("cannot evaluate `{text}` for its derivatives: {}", message(&e)),
                )
            };
            let jets_second = match symbolic_second {
                Some(entries) => {
                    curvature += entries.len();
                    second.extend(entries);
                    None
                }
                None if curved => {
                    curvature += structural;
                    Some(FlatEx::parse(text).map_err(on_jets)?)
                }
                None => None,
            };
            let jets_first = if symbolic_first {
                None
            } else {
                Some(FlatEx::parse(text).map_err(on_jets)?)
            };
            if jets_first.is_some() || jets_second.is_some() {
                varying.push(Varying {
                    i,
                    slots: formula.slots.clone(),
                    wrt: wrt.iter().map(|(at, j, _)| (*at, *j)).collect(),
                    first: jets_first,
                    second: jets_second,
                });
            }
            f.push(formula);
        }
        let source = Source {
            states: states.to_vec(),
            inputs: inputs.to_vec(),
            parameters: parameters.to_vec(),
            formulas: formulas.to_vec(),
        };
        Ok(Expressions {
            nx,
            nu,
            parameters: parameter_values,
            f,
            first,
            second,
            varying,
            curvature,
            folded,
            unfolded,
            source,
        })
    }

    /// The parameters, by name, in the order they were given.
    pub fn parameters(&self) -> &[(String, f64)] {
        &self.source.parameters
    }

    /// The same formulas with other parameter values (one per parameter, in the order
    /// of [`Expressions::parameters`]). The formulas and their derivatives read the
    /// parameters at evaluation, so only the derivatives folded to numbers are taken
    /// again (what reading the formulas anew would give, to the bit, without parsing
    /// and differentiating them: 17.6 ms on the cart-pole, once per robustness trial);
    /// they are read anew when a folded one is not finite at the new values (it then
    /// varies), when one was not at these (it may fold at the new ones), or when a value
    /// is not finite (the error says so).
    pub fn with_parameters(&self, values: &[f64]) -> Result<Self> {
        let p = &self.source.parameters;
        if values.len() != p.len() {
            return Err(Error::invalid(
                SOURCE,
                "parameters",
                format!("expected {} values (one per parameter), found {}", p.len(), values.len()),
            ));
        }
        let parameters: Vec<(String, f64)> = p.iter().zip(values).map(|((n, _), v)| (n.clone(), *v)).collect();
        let anew = || Expressions::new(&self.source.states, &self.source.inputs, &parameters, &self.source.formulas);
        if self.unfolded || values.iter().any(|v| !v.is_finite()) {
            return anew();
        }
        let mut e = self.clone();
        e.parameters = values.to_vec();
        e.source.parameters = parameters.clone();
        let point = fold_point(self.nx + self.nu, values);
        for (at, constant) in &self.folded {
            match fold(constant.at(&point)) {
                Some(entry) => e.first[*at] = entry,
                None => return anew(),
            }
        }
        Ok(e)
    }

    /// The same formulas, their varying derivatives all evaluated one way, for the tests
    /// that check each way (on a thread of its own as in [`Expressions::new`]: the 2 MiB
    /// of a test thread overflowed in a release build of the operator test).
    #[cfg(test)]
    fn evaluated(&self, how: Evaluation) -> Self {
        let s = &self.source;
        Expressions::build_on_own_thread(&s.states, &s.inputs, &s.parameters, &s.formulas, how).unwrap()
    }

    /// `body` of the point `(x, u, p)` the formulas read (on the stack for up to 32
    /// numbers).
    fn at_point<R>(&self, x: &[f64], u: &[f64], body: impl FnOnce(&[f64]) -> R) -> R {
        const ON_STACK: usize = 32;
        let n = self.nx + self.nu + self.parameters.len();
        let fill = |z: &mut [f64]| {
            z[..self.nx].copy_from_slice(&x[..self.nx]);
            z[self.nx..self.nx + self.nu].copy_from_slice(&u[..self.nu]);
            z[self.nx + self.nu..].copy_from_slice(&self.parameters);
        };
        if n <= ON_STACK {
            let mut z = [0.0; ON_STACK];
            fill(&mut z[..n]);
            body(&z[..n])
        } else {
            let mut z = vec![0.0; n];
            fill(&mut z);
            body(&z)
        }
    }

    /// Number of second derivatives `d^2 f_i / dz_j dz_k` (`j <= k`) that are not
    /// identically zero.
    pub fn second_derivatives(&self) -> usize {
        self.curvature
    }
}

impl VectorField for Expressions {
    fn nx(&self) -> usize {
        self.nx
    }

    fn nu(&self) -> usize {
        self.nu
    }

    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        self.at_point(x, u, |z| {
            for (d, f) in dx.iter_mut().zip(&self.f) {
                *d = f.at(z);
            }
        })
    }

    fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
        self.at_point(x, u, |z| {
            // The value from the float formulas, to the bit what `derivative` gives (a
            // jet's value can differ in the last bit: num-dual divides by multiplying
            // with the reciprocal), so that a cost is the same with its gradient or
            // without.
            for (d, f) in dx.iter_mut().zip(&self.f) {
                *d = f.at(z);
            }
            let nx = self.nx;
            let nxx = nx * nx;
            for (v, e) in a.iter_mut().zip(&self.first[..nxx]).chain(b.iter_mut().zip(&self.first[nxx..])) {
                *v = e.at(z);
            }
            for formula in &self.varying {
                formula.first_at(z, |j, d| {
                    let at = formula.i + nx * j;
                    if at < nxx {
                        a[at] = d;
                    } else {
                        b[at - nxx] = d;
                    }
                });
            }
        })
    }

    fn second_order(&self) -> bool {
        true
    }

    /// `h_j += sum_i w_i sum_k (d^2 f_i / dz_j dz_k) dz_k`, each stored entry `j <= k`
    /// used for `(j, k)` and `(k, j)`.
    fn second_derivative_product(&self, x: &[f64], u: &[f64], w: &[f64], dx: &[f64], du: &[f64], hx: &mut [f64], hu: &mut [f64]) {
        self.at_point(x, u, |z| self.second_product(z, w, dx, du, hx, hu))
    }
}

impl Expressions {
    /// [`VectorField::second_derivative_product`] at the point `z = (x, u, p)`.
    fn second_product(&self, z: &[f64], w: &[f64], dx: &[f64], du: &[f64], hx: &mut [f64], hu: &mut [f64]) {
        let nx = self.nx;
        let dz = |j: usize| if j < nx { dx[j] } else { du[j - nx] };
        let mut add = |j: usize, v: f64| {
            if j < nx {
                hx[j] += v;
            } else {
                hu[j - nx] += v;
            }
        };
        for (i, j, k, e) in &self.second {
            if w[*i] == 0.0 {
                continue;
            }
            let h = w[*i] * e.at(z);
            add(*j, h * dz(*k));
            if j != k {
                add(*k, h * dz(*j));
            }
        }
        for formula in &self.varying {
            let wi = w[formula.i];
            if wi == 0.0 {
                continue;
            }
            formula.second_at(z, dz, |j, h| add(j, wi * h));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{jacobian_error, second_derivative_error, InvertedPendulum, Rk4};

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn pendulum() -> Expressions {
        Expressions::new(
            &names(&["theta", "omega"]),
            &names(&["torque"]),
            &[("g_l".into(), 9.81), ("c".into(), 0.5), ("inertia".into(), 2.0)],
            &names(&["omega", "g_l * sin(theta) - c * omega + torque / inertia"]),
        )
        .unwrap()
    }

    #[test]
    fn equals_the_hand_written_pendulum() {
        let (e, p) = (pendulum(), InvertedPendulum::new(9.81, 0.5, 2.0).unwrap());
        let (x, u) = ([0.7, -1.3], [0.4]);
        let (mut d1, mut a1, mut b1) = ([0.0; 2], [0.0; 4], [0.0; 2]);
        let (mut d2, mut a2, mut b2) = ([0.0; 2], [0.0; 4], [0.0; 2]);
        // Its derivative formulas are short: evaluated symbolically, and on jets when
        // asked.
        let jets = e.evaluated(Evaluation::Jets);
        assert!(e.varying.is_empty() && jets.second.is_empty() && !jets.varying.is_empty());
        for e in [&e, &jets] {
            e.jacobians(&x, &u, &mut d1, &mut a1, &mut b1);
            p.jacobians(&x, &u, &mut d2, &mut a2, &mut b2);
            for (l, r) in d1.iter().chain(&a1).chain(&b1).zip(d2.iter().chain(&a2).chain(&b2)) {
                assert!((l - r).abs() <= 1e-14 * (1.0 + r.abs()), "{l} against {r}");
            }
            let (mut h1, mut g1, mut h2, mut g2) = ([0.0; 2], [0.0; 1], [0.0; 2], [0.0; 1]);
            e.second_derivative_product(&x, &u, &[0.3, -1.1], &[0.2, 0.5], &[-0.7], &mut h1, &mut g1);
            p.second_derivative_product(&x, &u, &[0.3, -1.1], &[0.2, 0.5], &[-0.7], &mut h2, &mut g2);
            for (l, r) in h1.iter().chain(&g1).zip(h2.iter().chain(&g2)) {
                assert!((l - r).abs() <= 1e-14 * (1.0 + r.abs()), "{l} against {r}");
            }
            assert_eq!(e.second_derivatives(), 1);
        }
        // Only d^2 f_1 / dtheta^2 varies.
        assert_eq!(e.second_derivatives(), 1);
        // Other parameters are another pendulum (the folded d f_1 / d omega = -c too).
        let heavier = e.with_parameters(&[9.81, 0.7, 4.0]).unwrap();
        let q = InvertedPendulum::new(9.81, 0.7, 4.0).unwrap();
        heavier.jacobians(&x, &u, &mut d1, &mut a1, &mut b1);
        q.jacobians(&x, &u, &mut d2, &mut a2, &mut b2);
        for (l, r) in d1.iter().chain(&a1).chain(&b1).zip(d2.iter().chain(&a2).chain(&b2)) {
            assert!((l - r).abs() <= 1e-14 * (1.0 + r.abs()), "{l} against {r}");
        }
        assert!(e.with_parameters(&[1.0]).is_err());
    }

    /// Other parameter values by refolding are the formulas read anew with them, to the
    /// bit: a folded derivative that was zero and is not (`c x` at c = 0, then 2), one
    /// that stops being finite (`x / c` at c = 0: read anew, it varies), and the
    /// varying derivatives on both evaluations.
    #[test]
    fn with_parameters_is_reading_the_formulas_anew() {
        let formulas = ["c * x + sin(y) * k", "x / c + k * y^2 * u", "exp(k * x) * cos(c * y) + u^3"];
        let params = |c: f64, k: f64| vec![("c".to_string(), c), ("k".to_string(), k)];
        let read = |c: f64, k: f64| Expressions::new(&names(&["x", "y", "z"]), &names(&["u"]), &params(c, k), &names(&formulas));
        let base = read(0.0, 1.5).unwrap();
        assert!(matches!(base.first[0], Entry::Zero), "d f_0 / dx = c folds to zero at c = 0");
        // At c = 0 d f_1 / dx = 1 / c is not finite: it is evaluated as it varies.
        assert!(matches!(base.first[1], Entry::Jet | Entry::Formula(_)));
        let from = read(0.5, -0.3).unwrap();
        assert!(base.unfolded && !from.unfolded && from.folded.len() == 2);
        for (c, k) in [(2.0, 0.7), (0.0, 1.5), (-1.25, 0.0), (1e-3, 4.0)] {
            let anew = read(c, k).unwrap();
            for start in [&base, &from] {
                let e = start.with_parameters(&[c, k]).unwrap();
                assert_eq!(e.parameters(), anew.parameters());
                assert_eq!(e.second_derivatives(), anew.second_derivatives());
                for (x, u) in [([0.3, -0.8, 0.1], [0.6]), ([-1.1, 0.4, 2.0], [-0.2])] {
                    let run = |e: &Expressions| {
                        let (mut d, mut a, mut b) = (vec![0.0; 3], vec![0.0; 9], vec![0.0; 3]);
                        e.jacobians(&x, &u, &mut d, &mut a, &mut b);
                        let (mut hx, mut hu) = (vec![0.0; 3], vec![0.0; 1]);
                        e.second_derivative_product(&x, &u, &[0.4, -0.9, 1.3], &[0.2, 0.5, -0.1], &[0.7], &mut hx, &mut hu);
                        // Bits: at c = 0 f_1 itself is not finite.
                        [d, a, b, hx, hu].concat().iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                    };
                    assert_eq!(run(&e), run(&anew), "c = {c}, k = {k}");
                }
            }
        }
        // A value that is not finite is refused as reading anew refuses it.
        let e = base.with_parameters(&[f64::NAN, 1.0]).unwrap_err().to_string();
        assert!(e.contains("parameters.c"), "{e}");
        assert!(base.with_parameters(&[1.0]).is_err());
    }

    #[test]
    fn derivatives_against_central_differences() {
        // Every block coupled: x-x, x-u and u-u second derivatives, a parameter inside.
        let e = Expressions::new(
            &names(&["p", "v", "q"]),
            &names(&["a", "b"]),
            &[("k".into(), 1.7)],
            &names(&[
                "v * cos(q) + a * b",
                "-k * sin(p) * exp(-v^2) + a^2 * q",
                "atan(v / (1 + p^2)) + b * tanh(q) / (2 + a^2)",
            ]),
        )
        .unwrap();
        let plant = Rk4::new(e, 0.05, 2).unwrap();
        let (x, u) = ([0.3, -0.8, 1.1], [0.5, -1.2]);
        assert!(
            jacobian_error(&plant, &x, &u, 1e-6) < 1e-7,
            "{}",
            jacobian_error(&plant, &x, &u, 1e-6)
        );
        let err = second_derivative_error(&plant, &x, &u, &[0.4, -1.0, 0.7], 1e-5);
        assert!(err < 1e-6, "{err}");
        // A field whose product adds nothing would fail the same check.
        assert!(plant.field().second_derivatives() >= 8);
    }

    /// The field's own Jacobians and second-derivative product against central
    /// differences of its `derivative` and `jacobians` (no integrator between), at
    /// `(x, u)`, relative to `max(1, |entry|)`.
    fn field_errors(e: &Expressions, x: &[f64], u: &[f64]) -> (f64, f64) {
        let (nx, nu) = (e.nx(), e.nu());
        let nz = nx + nu;
        let z: Vec<f64> = x.iter().chain(u).copied().collect();
        let split = |z: &[f64]| (z[..nx].to_vec(), z[nx..].to_vec());
        let jac = |z: &[f64]| {
            let (x, u) = split(z);
            let (mut d, mut a, mut b) = (vec![0.0; nx], vec![0.0; nx * nx], vec![0.0; nx * nu]);
            e.jacobians(&x, &u, &mut d, &mut a, &mut b);
            (d, a.into_iter().chain(b).collect::<Vec<_>>())
        };
        let (d0, j0) = jac(&z);
        let mut value = vec![0.0; nx];
        e.derivative(x, u, &mut value);
        assert_eq!(value, d0, "jacobians' value is derivative's, to the bit");
        let (mut first, mut second) = (0.0f64, 0.0f64);
        let w: Vec<f64> = (0..nx).map(|i| 0.7 - 0.45 * i as f64).collect();
        let dir: Vec<f64> = (0..nz)
            .map(|k| 0.3 + 0.25 * k as f64 * if k % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let (mut hx, mut hu) = (vec![0.0; nx], vec![0.0; nu]);
        e.second_derivative_product(x, u, &w, &dir[..nx], &dir[nx..], &mut hx, &mut hu);
        let h = 1e-5;
        for k in 0..nz {
            let (mut zp, mut zm) = (z.clone(), z.clone());
            zp[k] += h;
            zm[k] -= h;
            let (dp, _) = jac(&zp);
            let (dm, _) = jac(&zm);
            for i in 0..nx {
                let fd = (dp[i] - dm[i]) / (2.0 * h);
                first = first.max((fd - j0[i + nx * k]).abs() / fd.abs().max(1.0));
            }
        }
        // The product's entry k is the derivative along `dir` of (f_z' w)_k.
        for k in 0..nz {
            let (mut zp, mut zm) = (z.clone(), z.clone());
            for j in 0..nz {
                zp[j] += h * dir[j];
                zm[j] -= h * dir[j];
            }
            let (_, jp) = jac(&zp);
            let (_, jm) = jac(&zm);
            let fd: f64 = (0..nx).map(|i| w[i] * (jp[i + nx * k] - jm[i + nx * k]) / (2.0 * h)).sum();
            let got = if k < nx { hx[k] } else { hu[k - nx] };
            second = second.max((fd - got).abs() / fd.abs().max(1.0));
        }
        (first, second)
    }

    #[test]
    fn every_operator_s_derivatives_against_central_differences() {
        // Every operator with a derivative, the constants, a parameter exponent, a
        // varying exponent, unary minus, and a formula whose derivatives vary in six
        // variables (two passes of four directions).
        let formulas = [
            "sin(a) * cos(b) + tan(0.3 * c) - asin(0.2 * a) + acos(0.1 * b)",
            "atan(a * b) + sinh(0.5 * c) * cosh(0.2 * a) - tanh(b) / (2 + a^2)",
            "asinh(a) + acosh(2 + b^2) + atanh(0.3 * c) + exp(-a * c)",
            "sqrt(1 + a^2) * ln(2 + b^2) + log(3 + c^2) - log2(2 + a^2) + log10(5 + b^2)",
            "-PI * a^k + E * b^3 - TAU * c^-2 + e * (1 + a^2)^(0.5 * b) + π * a^1 * τ",
            "a * b * c * u * v * w + (a + u)^2 * (b - v)^2 * sin(c * w)",
        ];
        let e = Expressions::new(
            &names(&["a", "b", "c", "d", "q", "r"]),
            &names(&["u", "v", "w"]),
            &[("k".into(), 2.5)],
            &names(&formulas),
        )
        .unwrap();
        // The last formula varies in a, b, c, u, v, w.
        assert!(e.varying.iter().any(|f| f.wrt.len() == 6));
        let (symbolic, jets) = (e.evaluated(Evaluation::Symbolic), e.evaluated(Evaluation::Jets));
        assert!(symbolic.varying.is_empty() && jets.second.is_empty() && jets.varying.len() == 6);
        for (x, u) in [
            ([0.4, -0.7, 1.3, 0.0, 0.0, 0.0], [0.2, -0.5, 0.9]),
            ([1.1, 0.3, -0.6, 0.0, 0.0, 0.0], [-0.8, 0.6, 0.1]),
        ] {
            for e in [&e, &symbolic, &jets] {
                let (first, second) = field_errors(e, &x, &u);
                assert!(first < 1e-8, "first derivatives off by {first}");
                assert!(second < 1e-7, "second derivatives off by {second}");
            }
            // The two ways agree to rounding.
            let (mut d1, mut a1, mut b1) = ([0.0; 6], [0.0; 36], [0.0; 18]);
            let (mut d2, mut a2, mut b2) = ([0.0; 6], [0.0; 36], [0.0; 18]);
            symbolic.jacobians(&x, &u, &mut d1, &mut a1, &mut b1);
            jets.jacobians(&x, &u, &mut d2, &mut a2, &mut b2);
            assert_eq!(d1, d2);
            for (l, r) in a1.iter().chain(&b1).zip(a2.iter().chain(&b2)) {
                assert!((l - r).abs() <= 1e-13 * (1.0 + r.abs()), "{l} against {r}");
            }
            let (w, dx, du) = ([0.3, -1.1, 0.7, 0.2, -0.4, 0.9], [0.2, 0.5, -0.3, 0.1, 0.0, 0.6], [-0.7, 0.4, 1.2]);
            let (mut h1, mut g1, mut h2, mut g2) = ([0.0; 6], [0.0; 3], [0.0; 6], [0.0; 3]);
            symbolic.second_derivative_product(&x, &u, &w, &dx, &du, &mut h1, &mut g1);
            jets.second_derivative_product(&x, &u, &w, &dx, &du, &mut h2, &mut g2);
            for (l, r) in h1.iter().chain(&g1).zip(h2.iter().chain(&g2)) {
                assert!((l - r).abs() <= 1e-12 * (1.0 + r.abs()), "{l} against {r}");
            }
        }
        // More variables than the stack holds (twenty states in one formula).
        let states: Vec<String> = (0..20).map(|i| format!("x{i}")).collect();
        let sum = (0..20)
            .map(|i| format!("sin({} * x{i})", 0.1 * (i + 1) as f64))
            .collect::<Vec<_>>()
            .join(" + ");
        let mut many = vec![format!("({sum}) * u")];
        many.extend((1..20).map(|i| format!("x{}", i - 1)));
        let e = Expressions::new(&states, &names(&["u"]), &[], &many).unwrap();
        let x: Vec<f64> = (0..20).map(|i| 0.05 * i as f64 - 0.4).collect();
        for e in [e.evaluated(Evaluation::Jets), e] {
            let (first, second) = field_errors(&e, &x, &[0.7]);
            assert!(first < 1e-8 && second < 1e-7, "{first} {second}");
        }
    }

    #[test]
    fn powers_at_zero_keep_their_derivatives() {
        // x^1, x^2 and x^3 at x = 0: the derivatives are 1, 0 and 0 (and the second
        // 0, 2 and 0), not the NaN of 0 * inf.
        let e = Expressions::new(
            &names(&["x", "y", "z"]),
            &names(&["u"]),
            &[],
            &names(&["x^1 * u", "y^2 + u", "z^3 + u^2"]),
        )
        .unwrap()
        .evaluated(Evaluation::Jets);
        let (mut d, mut a, mut b) = ([0.0; 3], [0.0; 9], [0.0; 3]);
        e.jacobians(&[0.0; 3], &[1.0], &mut d, &mut a, &mut b);
        assert_eq!(a, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(b, [0.0, 1.0, 2.0]);
        let (mut hx, mut hu) = ([0.0; 3], [0.0; 1]);
        e.second_derivative_product(&[0.0; 3], &[1.0], &[1.0, 1.0, 1.0], &[1.0, 1.0, 1.0], &[1.0], &mut hx, &mut hu);
        assert_eq!((hx, hu), ([1.0, 2.0, 0.0], [3.0]));
    }

    fn refusal(states: &[&str], inputs: &[&str], parameters: &[(&str, f64)], f: &[&str]) -> String {
        let p: Vec<(String, f64)> = parameters.iter().map(|(n, v)| (n.to_string(), *v)).collect();
        Expressions::new(&names(states), &names(inputs), &p, &names(f))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_formulas_are_refused_naming_the_field() {
        let r = refusal(&["x"], &["u"], &[], &["x + y"]);
        assert!(r.contains("f[0]") && r.contains("`y`") && r.contains("states x; inputs u"), "{r}");
        let r = refusal(&["x"], &["u"], &[], &["x +* u"]);
        assert!(r.starts_with("Expressions: f[0]: cannot read `x +* u`"), "{r}");
        assert!(!r.contains("0x"), "no addresses: {r}");
        let r = refusal(&["x"], &["u"], &[], &["abs(x) + u"]);
        assert!(r.contains("no derivative in `x`"), "{r}");
        let r = refusal(&["x", "v"], &["u"], &[], &["v"]);
        assert!(r.contains("f: expected one formula per state (2"), "{r}");
        let r = refusal(&["x", "x"], &["u"], &[], &["x", "u"]);
        assert!(r.contains("states[1]: `x` is already the name of states[0]"), "{r}");
        let r = refusal(&["e"], &["u"], &[], &["u"]);
        assert!(r.contains("states[0]: `e` is an operator or constant"), "{r}");
        let r = refusal(&["x"], &["u"], &[("k", f64::NAN)], &["k * u"]);
        assert!(r.contains("parameters.k: expected a finite number"), "{r}");
        let r = refusal(&["x1"], &["2u"], &[], &["x1"]);
        assert!(r.contains("inputs[0]: expected a name"), "{r}");
        let r = refusal(&["x"], &[], &[], &["x"]);
        assert!(r.contains("inputs: expected at least one"), "{r}");
    }
}
