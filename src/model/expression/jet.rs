//! The formulas on forward-mode numbers: exmex evaluates a parsed formula on any number
//! type with its operators, and [num-dual](https://docs.rs/num-dual)'s dual numbers carry
//! derivatives through each operation (`sin(a + b eps) = sin(a) + cos(a) b eps`, and so
//! on), so one evaluation of `f_i` on [`Jet`]s gives its value and [`LANES`] partial
//! derivatives, and one on [`Jet2`]s [`LANES`] entries of `(d^2 f_i / dz^2) dz` besides.
//! The derivatives are those of the formula as written, exact to rounding, without the
//! symbolic derivative formulas whose size grows with each differentiation (the
//! cart-pole's `d f_3 / d theta` is 490 characters to `f_3`'s 133, and its second
//! derivatives in `theta` 7364).
//!
//! The operators are exmex's [`exmex::FloatOpsFactory`] ones that have derivatives, with
//! its names, priorities and constants; a formula with another one in it never gets
//! here (the parent module refuses it).

use exmex::{BinOp, MakeOperators, Operator};
use num_dual::{Derivative, DualNum, DualSVec64, HyperDualSVec64};
use std::marker::PhantomData;
use std::str::FromStr;

/// Derivative directions per evaluation: a formula whose derivatives vary in more of
/// its variables is evaluated once per [`LANES`] of them. Four covers every formula of
/// the bundled plants in one pass (the cart-pole's and the quadrotor's vary in at most
/// three variables).
pub(super) const LANES: usize = 4;

/// A value and its derivatives along [`LANES`] directions.
pub(super) type Jet = DualSVec64<LANES>;

/// A value, its derivative along one direction `dz` (`eps1`) and along [`LANES`] others
/// (`eps2`), and the mixed second derivatives `dz' (d^2 f / dz^2) e_l` (`eps1eps2`).
pub(super) type Jet2 = HyperDualSVec64<1, LANES>;

/// The forward-mode numbers the formulas are evaluated on.
pub(super) trait Tangent: DualNum<f64> + Copy + std::fmt::Debug {
    /// Whether the number has no derivative parts (a literal, a parameter, or arithmetic
    /// of those): an exponent that is one makes `^` a power with a fixed exponent.
    fn constant(&self) -> bool;

    /// Whether the number carries second derivatives (then `^` adds its second-order
    /// term).
    const SECOND_ORDER: bool;
}

impl Tangent for Jet {
    fn constant(&self) -> bool {
        self.eps == Derivative::none()
    }

    const SECOND_ORDER: bool = false;
}

impl Tangent for Jet2 {
    fn constant(&self) -> bool {
        self.eps1 == Derivative::none() && self.eps2 == Derivative::none() && self.eps1eps2 == Derivative::none()
    }

    const SECOND_ORDER: bool = true;
}

/// A forward-mode number as exmex reads it (its literals are numbers without
/// derivatives).
#[derive(Clone, Copy, Debug)]
pub(super) struct Ad<D>(pub D);

impl<D: Tangent> Default for Ad<D> {
    fn default() -> Self {
        Ad(D::from(0.0))
    }
}

impl<D: Tangent> FromStr for Ad<D> {
    type Err = std::num::ParseFloatError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        s.parse::<f64>().map(|v| Ad(D::from(v)))
    }
}

/// `a^b`. With `b` fixed (`n`), the Taylor polynomial at `r = Re a` in `d = a - r`, whose
/// cube vanishes for these numbers: `r^n + n r^(n-1) d + n (n-1) r^(n-2) d^2 / 2`, the
/// terms whose coefficient is zero left out (so `x^1` and `x^2` stay finite at `x = 0`),
/// and the powers by `powi` when `n` is a small integer (`omega^2`: `pow` was 9 % of the
/// cart-pole's Jacobians). Otherwise `exp(b ln a)`, as the derivative in a varying
/// exponent needs `a > 0` anyway. The value itself is the float formula's (the parent
/// module), so the rounding of `r^n` here moves a derivative by an ulp at most.
fn power<D: Tangent>(a: D, b: D) -> D {
    if !b.constant() {
        return a.powd(b);
    }
    let (n, r) = (b.re(), a.re());
    if n == 0.0 {
        return D::from(1.0);
    }
    let pow = |m: f64| {
        if n.fract() == 0.0 && n.abs() <= 64.0 {
            r.powi(m as i32)
        } else {
            r.powf(m)
        }
    };
    let d = a - D::from(r);
    let mut value = D::from(pow(n)) + d * (n * pow(n - 1.0));
    if D::SECOND_ORDER && n != 1.0 {
        value += d * d * (0.5 * n * (n - 1.0) * pow(n - 2.0));
    }
    value
}

/// exmex's differentiable float operators on [`Ad`] numbers.
#[derive(Clone, Debug)]
pub(super) struct AdOps<D>(PhantomData<D>);

impl<D: Tangent> MakeOperators<Ad<D>> for AdOps<D> {
    fn make<'a>() -> Vec<Operator<'a, Ad<D>>> {
        let c = |v: f64| Ad(D::from(v));
        vec![
            Operator::make_bin(
                "^",
                BinOp {
                    apply: |a, b| Ad(power(a.0, b.0)),
                    prio: 4,
                    is_commutative: false,
                },
            ),
            Operator::make_bin(
                "*",
                BinOp {
                    apply: |a, b| Ad(a.0 * b.0),
                    prio: 2,
                    is_commutative: true,
                },
            ),
            Operator::make_bin(
                "/",
                BinOp {
                    apply: |a, b| Ad(a.0 / b.0),
                    prio: 3,
                    is_commutative: false,
                },
            ),
            Operator::make_bin_unary(
                "+",
                BinOp {
                    apply: |a, b| Ad(a.0 + b.0),
                    prio: 0,
                    is_commutative: true,
                },
                |a| a,
            ),
            Operator::make_bin_unary(
                "-",
                BinOp {
                    apply: |a, b| Ad(a.0 - b.0),
                    prio: 1,
                    is_commutative: false,
                },
                |a| Ad(-a.0),
            ),
            Operator::make_unary("sin", |a| Ad(a.0.sin())),
            Operator::make_unary("cos", |a| Ad(a.0.cos())),
            Operator::make_unary("tan", |a| Ad(a.0.tan())),
            Operator::make_unary("asin", |a| Ad(a.0.asin())),
            Operator::make_unary("acos", |a| Ad(a.0.acos())),
            Operator::make_unary("atan", |a| Ad(a.0.atan())),
            Operator::make_unary("sinh", |a| Ad(a.0.sinh())),
            Operator::make_unary("cosh", |a| Ad(a.0.cosh())),
            Operator::make_unary("tanh", |a| Ad(a.0.tanh())),
            Operator::make_unary("asinh", |a| Ad(a.0.asinh())),
            Operator::make_unary("acosh", |a| Ad(a.0.acosh())),
            Operator::make_unary("atanh", |a| Ad(a.0.atanh())),
            Operator::make_unary("exp", |a| Ad(a.0.exp())),
            Operator::make_unary("sqrt", |a| Ad(a.0.sqrt())),
            Operator::make_unary("ln", |a| Ad(a.0.ln())),
            Operator::make_unary("log", |a| Ad(a.0.ln())),
            Operator::make_unary("log2", |a| Ad(a.0.log2())),
            Operator::make_unary("log10", |a| Ad(a.0.log10())),
            Operator::make_constant("PI", c(std::f64::consts::PI)),
            Operator::make_constant("π", c(std::f64::consts::PI)),
            Operator::make_constant("E", c(std::f64::consts::E)),
            Operator::make_constant("e", c(std::f64::consts::E)),
            Operator::make_constant("TAU", c(std::f64::consts::TAU)),
            Operator::make_constant("τ", c(std::f64::consts::TAU)),
        ]
    }
}
