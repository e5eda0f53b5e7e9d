//! # Dense BFGS (the paper's Algorithm 2)
//!
//! **What it does.** Quasi-Newton descent `x_{k+1} = x_k + a_k d_k`, `d_k = -D_k g_k`,
//! with `a_k` from argmin's More-Thuente line search (strong Wolfe conditions, paper
//! eq. 19) and the inverse-Hessian approximation updated by the BFGS formula
//! (Nocedal & Wright eq. 6.17, paper III-B step 5):
//!
//! `D+ = (I - r s y^T) D (I - r y s^T) + r s s^T`, `r = 1 / y^T s`,
//!
//! applied as the equivalent rank-two update
//! `D+ = D - r (D y s^T + s y^T D) + (r^2 y^T D y + r) s s^T`: one matrix-vector product
//! and two rank-one sweeps, O(n^2) per iteration (argmin's `BFGS` forms the products
//! of n x n matrices, O(n^3)).
//!
//! Choices the paper leaves open, all logged when they act:
//! - `D_0`: the first step is along `-g_0` with initial trial length `first_step`
//!   (default 0.1 in parameter space); after it, `D_0 = (s^T y / y^T y) I` (Nocedal &
//!   Wright eq. 6.20) so the first update starts at the right scale;
//! - an update with `y^T s <= 1e-12 |s| |y|` is skipped (it would lose positive
//!   definiteness);
//! - a direction with `g^T d >= 0` (round-off) resets `D` to the scaled identity.
//!
//! **Requirements.** A `CostFunction + Gradient` over `Vec<f64>`.
//!
//! **Reference.** J. Nocedal, S. J. Wright, Numerical Optimization, 2nd ed., Springer
//! 2006, section 6.1 and algorithm 6.1.

use super::dot;
use crate::error::{Error, Result};
use argmin::core::{CostFunction, Gradient, IterState, Problem, Solver, State as _, TerminationReason, KV};

type State = IterState<Vec<f64>, Vec<f64>, (), (), (), f64>;

/// Dense inverse-Hessian BFGS with a More-Thuente line search; see the module docs.
#[derive(Clone, Debug)]
pub struct Bfgs {
    first_step: f64,
    wolfe: (f64, f64),
    /// Inverse-Hessian approximation, column-major `n x n`; `None` = not yet scaled.
    inverse_hessian: Option<Vec<f64>>,
    /// Scale of the identity used when `inverse_hessian` is `None`.
    scale: f64,
}

impl PartialEq for Bfgs {
    fn eq(&self, other: &Self) -> bool {
        self.first_step == other.first_step && self.wolfe == other.wolfe
    }
}

impl Default for Bfgs {
    fn default() -> Self {
        Self::new()
    }
}

impl Bfgs {
    /// First trial step length 0.1, Wolfe constants (1e-4, 0.9).
    pub fn new() -> Self {
        Bfgs {
            first_step: 0.1,
            wolfe: (1e-4, 0.9),
            inverse_hessian: None,
            scale: 1.0,
        }
    }

    /// Length of the first trial step along `-g_0`.
    pub fn first_step(&self) -> f64 {
        self.first_step
    }

    /// Length of the first trial step along `-g_0`, finite and > 0.
    pub fn with_first_step(mut self, length: f64) -> Result<Self> {
        self.first_step = Error::positive("bfgs", "first_step", length)?;
        Ok(self)
    }

    /// Wolfe constants of the line search, `0 < c1 < c2 < 1`.
    pub fn with_wolfe(mut self, c1: f64, c2: f64) -> Result<Self> {
        if !(0.0 < c1 && c1 < c2 && c2 < 1.0) {
            return Err(Error::invalid(
                "bfgs",
                "wolfe",
                format!("expected 0 < c1 < c2 < 1, found c1 = {c1}, c2 = {c2}"),
            ));
        }
        self.wolfe = (c1, c2);
        Ok(self)
    }

    /// `d = -D g`.
    fn direction(&self, g: &[f64]) -> Vec<f64> {
        match &self.inverse_hessian {
            None => g.iter().map(|v| -self.scale * v).collect(),
            Some(h) => {
                let n = g.len();
                let mut d = vec![0.0; n];
                for (j, col) in h.chunks_exact(n).enumerate() {
                    let gj = -g[j];
                    for (di, hij) in d.iter_mut().zip(col) {
                        *di += hij * gj;
                    }
                }
                d
            }
        }
    }

    /// The BFGS update with the pair (s, y); returns false when it was skipped.
    fn update(&mut self, s: &[f64], y: &[f64]) -> bool {
        let n = s.len();
        let sy = dot(s, y);
        if !(sy > 1e-12 * dot(s, s).sqrt() * dot(y, y).sqrt()) {
            return false;
        }
        let h = self.inverse_hessian.get_or_insert_with(|| {
            let gamma = sy / dot(y, y);
            let mut h = vec![0.0; n * n];
            (0..n).for_each(|i| h[i * n + i] = gamma);
            h
        });
        let r = 1.0 / sy;
        // hy = D y (D symmetric, so column sweeps give it).
        let mut hy = vec![0.0; n];
        for (j, col) in h.chunks_exact(n).enumerate() {
            for (v, hij) in hy.iter_mut().zip(col) {
                *v += hij * y[j];
            }
        }
        let c = r * r * dot(y, &hy) + r;
        for (j, col) in h.chunks_exact_mut(n).enumerate() {
            let (a, b) = (-r * s[j], c * s[j] - r * hy[j]);
            for ((hij, hyi), si) in col.iter_mut().zip(&hy).zip(s) {
                *hij += a * hyi + b * si;
            }
        }
        true
    }
}

impl<O> Solver<O, State> for Bfgs
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + Gradient<Param = Vec<f64>, Gradient = Vec<f64>>,
{
    fn name(&self) -> &str {
        "BFGS"
    }

    fn init(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, cost, grad) = super::start_point(problem, &mut state, "BFGS")?;
        self.inverse_hessian = None;
        self.scale = self.first_step / dot(&grad, &grad).sqrt().max(f64::MIN_POSITIVE);
        Ok((state.param(x).cost(cost).gradient(grad), None))
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, mut state: State) -> std::result::Result<(State, Option<KV>), argmin::core::Error> {
        let (x, g) = super::current_point(&mut state, "BFGS")?;
        let cost = state.cost;
        let mut notes = Vec::new();
        let mut d = self.direction(&g);
        if dot(&d, &g) >= 0.0 {
            self.inverse_hessian = None;
            d = self.direction(&g);
            notes.push("not a descent direction: D reset to the scaled identity".to_string());
        }
        let (x1, cost1, g1) = match super::wolfe_step(problem, (&x, cost, &g), d, self.wolfe, "BFGS")? {
            Ok(step) => step,
            Err(why) => return Ok((state.param(x).gradient(g).terminate_with(TerminationReason::SolverExit(why)), None)),
        };
        let s: Vec<f64> = x1.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = g1.iter().zip(&g).map(|(a, b)| a - b).collect();
        if !self.update(&s, &y) {
            notes.push("update skipped: y's <= 0".to_string());
        }
        let kv = argmin::kv!("note" => notes.join("; "););
        Ok((state.param(x1).cost(cost1).gradient(g1), Some(kv)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The O(n^2) update equals the product form of Nocedal & Wright (6.17).
    #[test]
    fn rank_two_update_is_the_product_form() {
        let n = 5;
        let mut b = Bfgs::new();
        let h0: Vec<f64> = (0..n * n)
            .map(|k| {
                let (i, j) = (k % n, k / n);
                if i == j {
                    2.0 + i as f64
                } else {
                    0.1 / (1.0 + (i + j) as f64)
                }
            })
            .collect();
        b.inverse_hessian = Some(h0.clone());
        let s: Vec<f64> = (0..n).map(|i| 0.3 * i as f64 - 0.5).collect();
        let y: Vec<f64> = (0..n).map(|i| 1.0 + 0.2 * (i as f64).powi(2)).collect();
        assert!(b.update(&s, &y));
        let r = 1.0 / dot(&s, &y);
        let at = |m: &[f64], i: usize, j: usize| m[j * n + i];
        // V = I - r y s^T; D+ = V^T D V + r s s^T.
        let v = |i: usize, j: usize| (i == j) as u8 as f64 - r * y[i] * s[j];
        for i in 0..n {
            for j in 0..n {
                let mut e = r * s[i] * s[j];
                for k in 0..n {
                    for l in 0..n {
                        e += v(k, i) * at(&h0, k, l) * v(l, j);
                    }
                }
                let got = at(b.inverse_hessian.as_ref().unwrap(), i, j);
                assert!((got - e).abs() < 1e-12 * e.abs().max(1.0), "({i},{j}): {got} vs {e}");
            }
        }
        // Secant condition D+ y = s.
        let hy = b.direction(&y.iter().map(|v| -v).collect::<Vec<_>>());
        for (a, e) in hy.iter().zip(&s) {
            assert!((a - e).abs() < 1e-12);
        }
    }

    #[test]
    fn builders_reject_bad_values() {
        assert!(Bfgs::new().with_first_step(-1.0).is_err());
        assert!(Bfgs::new().with_wolfe(0.9, 0.1).is_err());
        assert!(Bfgs::new().with_wolfe(1e-4, 0.9).is_ok());
    }
}
