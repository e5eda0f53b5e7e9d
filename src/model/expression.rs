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
//! sqrt`, constants `PI`, `E`, `TAU`), and their first and second
//! partial derivatives in `z = (x, u)` are formed symbolically from the parsed
//! expressions, once, at construction: the Jacobians `f_z` and the second derivatives
//! `d^2 f_i / dz^2` are exact, not finite differences. Each derivative that simplifies
//! to a number is kept as that number (most of a Hessian's entries are `0`), so an
//! evaluation runs only the formulas that vary. Under [`super::Rk4`] it is a plant
//! with exact Jacobians and second derivatives like any hand-written
//! [`VectorField`].
//!
//! exmex's operators without a derivative (`abs`, `signum`, `min`, `max`, `atan2`,
//! `cbrt`, `floor`, ...) are refused anywhere in a formula that has a state or an input
//! (exmex differentiates the whole expression, so `abs(k) * x` is refused too; write
//! the parameter's value instead), saying which.

use super::VectorField;
use crate::error::{Error, Result};
use exmex::prelude::*;
use exmex::{Differentiate, FloatOpsFactory, MakeOperators};

/// Source name of [`Expressions::new`]'s errors (a problem file renames it).
const SOURCE: &str = "Expressions";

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
        const ON_STACK: usize = 16;
        let n = self.slots.len();
        let result = if n <= ON_STACK {
            let mut vars = [0.0; ON_STACK];
            for (v, &s) in vars.iter_mut().zip(&self.slots) {
                *v = point[s];
            }
            self.expr.eval(&vars[..n])
        } else {
            self.expr.eval(&self.slots.iter().map(|&s| point[s]).collect::<Vec<_>>())
        };
        // The slice always has the formula's length, so exmex cannot refuse it; NaN
        // rather than a panic if it ever did.
        result.unwrap_or(f64::NAN)
    }
}

/// A derivative: identically zero, a number, or a formula.
#[derive(Clone, Debug)]
enum Entry {
    Zero,
    Number(f64),
    Formula(Box<Formula>),
}

impl Entry {
    fn at(&self, point: &[f64]) -> f64 {
        match self {
            Entry::Zero => 0.0,
            Entry::Number(c) => *c,
            Entry::Formula(f) => f.at(point),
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
    /// `df_i/dz_j` at `i + nx j` (`j < nx + nu`).
    first: Vec<Entry>,
    /// `d^2 f_i / dz_j dz_k` for `j <= k`, the entries not identically zero.
    second: Vec<(usize, usize, usize, Entry)>,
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

/// A derivative as an [`Entry`]: a number when its text is one.
fn entry(expr: FlatEx<f64>, slots: &[usize]) -> Entry {
    match expr.unparse().trim().parse::<f64>() {
        Ok(0.0) => Entry::Zero,
        Ok(c) => Entry::Number(c),
        Err(_) => Entry::Formula(Box::new(Formula {
            expr,
            slots: slots.to_vec(),
        })),
    }
}

impl Expressions {
    /// The field `dx_i/dt = formulas[i]` in the named `states` (one formula each),
    /// `inputs` (at least one) and `parameters` (name and value). Names are distinct,
    /// of letters, digits and underscores, and not an operator or constant of the
    /// formulas (`e`, `E`, `PI`, `sin`, ...); every variable of a formula is one of
    /// them; every parameter value is finite. Errors name the field (`states[i]`,
    /// `f[i]`, `parameters.NAME`) and what was expected.
    pub fn new(states: &[String], inputs: &[String], parameters: &[(String, f64)], formulas: &[String]) -> Result<Self> {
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
        let mut f = Vec::with_capacity(nx);
        let mut first = vec![Entry::Zero; nx * nz];
        let mut second = Vec::new();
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
            let wrt = |z: usize| if z < nx { states[z].as_str() } else { inputs[z - nx].as_str() };
            let partial = |e: &FlatEx<f64>, at: usize, z: usize| {
                e.clone().partial(at).map_err(|err| {
                    Error::invalid(
                        SOURCE,
                        &field,
                        format!(
                            "`{text}` has no derivative in `{}` ({}): expected operators with derivatives",
                            wrt(z),
                            message(&err)
                        ),
                    )
                })
            };
            for j in 0..nz {
                let Some(at) = local(j) else { continue };
                let dj = partial(&expr, at, j)?;
                for k in j..nz {
                    let Some(bt) = local(k) else { continue };
                    let djk = entry(partial(&dj, bt, k)?, &slots);
                    if !matches!(djk, Entry::Zero) {
                        second.push((i, j, k, djk));
                    }
                }
                first[i + nx * j] = entry(dj, &slots);
            }
            f.push(Formula { expr, slots });
        }
        let source = Source {
            states: states.to_vec(),
            inputs: inputs.to_vec(),
            parameters: parameters.to_vec(),
            formulas: formulas.to_vec(),
        };
        let parameters: Vec<f64> = parameters.iter().map(|(_, v)| *v).collect();
        // A first derivative whose own derivatives in z all vanish is a number: taken
        // once, here, at a point where it is finite (exmex does not simplify `0.0-{c}`).
        let varies: std::collections::HashSet<(usize, usize)> = second.iter().flat_map(|(i, j, k, _)| [(*i, *j), (*i, *k)]).collect();
        for (at, e) in first.iter_mut().enumerate() {
            let (i, j) = (at % nx, at / nx);
            if let (Entry::Formula(f), false) = (&*e, varies.contains(&(i, j))) {
                let point: Vec<f64> = (0..nz).map(|z| 0.5 + 0.1 * z as f64).chain(parameters.iter().copied()).collect();
                let c = f.at(&point);
                if c.is_finite() {
                    *e = if c == 0.0 { Entry::Zero } else { Entry::Number(c) };
                }
            }
        }
        Ok(Expressions {
            nx,
            nu,
            parameters,
            f,
            first,
            second,
            source,
        })
    }

    /// The parameters, by name, in the order they were given.
    pub fn parameters(&self) -> &[(String, f64)] {
        &self.source.parameters
    }

    /// The same formulas with other parameter values (one per parameter, in the order
    /// of [`Expressions::parameters`]); the derivatives are formed again, as the
    /// numbers they fold depend on the values.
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
        Expressions::new(&self.source.states, &self.source.inputs, &parameters, &self.source.formulas)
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
        self.second.len()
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
            for (d, f) in dx.iter_mut().zip(&self.f) {
                *d = f.at(z);
            }
            let nxx = self.nx * self.nx;
            for (v, e) in a.iter_mut().zip(&self.first[..nxx]) {
                *v = e.at(z);
            }
            for (v, e) in b.iter_mut().zip(&self.first[nxx..]) {
                *v = e.at(z);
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
