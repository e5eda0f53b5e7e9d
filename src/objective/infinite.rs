//! The infinite-horizon cost of static output feedback on a continuous plant (spec §8):
//!
//! ```text
//! J_inf(K) = tr(P W),   A_cl' P + P A_cl + Q_cl = 0,   W = (1/m) sum_i x~0i x~0i',
//! A_cl = A - B K C,     Q_cl = Q - N K C - C'K'N' + C'K'R K C,
//! dJ/dK   = 2 (R K C - B'P - N') L C',   A_cl L + L A_cl' + W = 0,
//! ```
//!
//! `+inf` (and a zero gradient) when `A_cl` is not Hurwitz. Both Lyapunov equations are
//! solved on one real Schur form of `A_cl` ([`crate::model::Schur`], Bartels-Stewart).
//!
//! **Hessian-vector products.** Write the gradient as `dJ/dK = 2 E L C'` with
//! `E = R K C - B'P - N'` (`nu x nx`). Along a gain direction `V` (`dA_cl = -B V C`,
//! `dQ_cl = C'V'(R K C - N') + (C'K'R - N) V C`) the derivative of the first Lyapunov
//! equation collects into `A_cl' dP + dP A_cl + C'V'E + E'V C = 0`, that of the second
//! into `A_cl dL + dL A_cl' - B V C L - L C'V'B' = 0`, and
//!
//! ```text
//! H V = 2 (R V C - B' dP) L C' + 2 E dL C'
//! ```
//!
//! two more Lyapunov solves on the same Schur form. The Gauss-Newton model keeps the
//! first term only, `G V = 2 R V C L C'`: positive semidefinite (`<V, G V> = 2 tr(V'R V
//! C L C') >= 0`, `L` a Gramian), and the exact Hessian wherever `E = 0` (the LQR gain
//! of state feedback: there `dP = 0` too). Its full step `V = -G^-1 dJ/dK` from a state
//! feedback gain is `K + V = R^-1 (B'P + N')`, Kleinman's policy iteration (Newton's
//! method on the Riccati equation), so `gauss-newton` on `J_inf` converges
//! quadratically to the LQR gain of state feedback. Reference: D. L. Kleinman, On an
//! iterative technique for Riccati equation computations, IEEE TAC 13 (1968) 114-115;
//! M. Fazel, R. Ge, S. Kakade, M. Mesbahi, Global convergence of policy gradient methods
//! for the linear quadratic regulator, ICML 2018 (the Gauss-Newton step of the
//! discrete-time problem).

use super::{Curvature, Objective};
use crate::error::{Error, Result};
use crate::linalg::mul;
use crate::linalg::ColMat;
use crate::model::{Continuous, Schur};
use nalgebra::DMatrix;
use std::sync::Mutex;

/// `J_inf` over the free entries of K (`nu x ny`, column-major under the mask).
#[derive(Debug)]
pub struct InfiniteHorizon {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    /// C (`ny x nx`); the identity for state feedback.
    c: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    /// N (`nx x nu`), zero when absent.
    n: DMatrix<f64>,
    /// `W = X0 X0' / m`.
    w: DMatrix<f64>,
    /// The start deviations `x~0i`.
    starts: Vec<nalgebra::DVector<f64>>,
    free: Vec<usize>,
    /// The last gain whose Hessian products were asked for, with what they share.
    product_cache: Mutex<Option<ProductCache>>,
}

/// What every Hessian-vector product at one gain shares: the Schur form of `A_cl`, P, L,
/// `L C'`, `E = R K C - B'P - N'` and `J_inf`. A CG solve asks for many products at one
/// gain; with these kept, each costs two Lyapunov solves on the kept Schur form instead
/// of a new Schur form and four solves (the same numbers either way).
#[derive(Debug)]
struct ProductCache {
    kc: DMatrix<f64>,
    schur: Schur,
    l: DMatrix<f64>,
    lc: DMatrix<f64>,
    e: DMatrix<f64>,
    total: f64,
}

/// `J_inf` of one gain, with what a user needs to read it.
#[derive(Clone, Debug, PartialEq)]
pub struct InfiniteEvaluation {
    /// `J_inf` (the mean over the starts), `+inf` when the loop is not Hurwitz.
    pub total: f64,
    /// The spectral abscissa of `A - B K C`.
    pub abscissa: f64,
    /// `x~0i' P x~0i` of each start (all `+inf` when the loop is not Hurwitz).
    pub starts: Vec<f64>,
}

impl InfiniteEvaluation {
    /// True when the closed loop is not Hurwitz (`J_inf` infinite).
    pub fn unstable(&self) -> bool {
        !self.total.is_finite()
    }
}

impl InfiniteHorizon {
    /// The objective of plant `plant` with output map `output` (`None` = state feedback),
    /// weights `q`, `r`, `n` and start deviations `x~0` (at least one); `mask` over
    /// `nu x ny`.
    pub fn new(
        plant: &Continuous,
        output: Option<&ColMat>,
        q: &ColMat,
        r: &ColMat,
        n: Option<&ColMat>,
        deviations: &[Vec<f64>],
        mask: Option<&[bool]>,
    ) -> Result<Self> {
        let (nx, nu) = (plant.a.nrows(), plant.b.ncols());
        let c = match output {
            Some(c) => c.to_nalgebra(),
            None => DMatrix::identity(nx, nx),
        };
        let ny = c.nrows();
        if deviations.is_empty() || deviations.iter().any(|d| d.len() != nx) {
            return Err(Error::invalid(
                "problem",
                "starts",
                format!("expected at least one start of {nx} states"),
            ));
        }
        let m = deviations.len() as f64;
        let starts: Vec<nalgebra::DVector<f64>> = deviations.iter().map(|d| nalgebra::DVector::from_column_slice(d)).collect();
        let mut w = DMatrix::<f64>::zeros(nx, nx);
        for v in &starts {
            w += v * v.transpose() / m;
        }
        let free: Vec<usize> = match mask {
            None => (0..nu * ny).collect(),
            Some(mk) if mk.len() == nu * ny => (0..nu * ny).filter(|&i| mk[i]).collect(),
            Some(mk) => return Err(Error::shape("gain mask", format!("{nu}x{ny} entries"), mk.len().to_string())),
        };
        if free.is_empty() {
            return Err(Error::invalid("problem", "synthesis.mask", "the mask frees no entry of K"));
        }
        Ok(InfiniteHorizon {
            a: plant.a.clone(),
            b: plant.b.clone(),
            c,
            q: q.to_nalgebra(),
            r: r.to_nalgebra(),
            n: n.map_or_else(|| DMatrix::zeros(nx, nu), ColMat::to_nalgebra),
            w,
            starts,
            free,
            product_cache: Mutex::new(None),
        })
    }

    /// The gain (`nu x ny`) of parameters `p`.
    pub fn gain(&self, p: &[f64]) -> ColMat {
        let mut k = ColMat::zeros(self.b.ncols(), self.c.nrows());
        for (&i, &v) in self.free.iter().zip(p) {
            k.data[i] = v;
        }
        k
    }

    /// The parameters of a full gain (entries outside the mask are dropped).
    pub fn params(&self, gain: &ColMat) -> Vec<f64> {
        self.free.iter().map(|&i| gain.data[i]).collect()
    }

    /// The entries of K (column-major indices) the parameters are.
    pub fn free_entries(&self) -> &[usize] {
        &self.free
    }

    /// C (`ny x nx`; the identity for state feedback).
    pub fn output(&self) -> ColMat {
        ColMat::from_nalgebra(&self.c)
    }

    /// `Ok` when `gain` (`nu x ny`) is zero where the mask fixes K; the error names
    /// `source` and `field`.
    pub fn check_structure(&self, gain: &ColMat, source: &str, field: &str) -> Result<()> {
        let (nu, ny) = (self.b.ncols(), self.c.nrows());
        if (gain.rows, gain.cols) != (nu, ny) {
            return Err(Error::invalid(
                source,
                field,
                format!("expected a {nu}x{ny} gain, found {}x{}", gain.rows, gain.cols),
            ));
        }
        let mut free = vec![false; nu * ny];
        self.free.iter().for_each(|&i| free[i] = true);
        if gain.data.iter().zip(&free).any(|(&v, &f)| !f && v != 0.0) {
            return Err(Error::invalid(source, field, "expected zeros where the mask fixes K"));
        }
        Ok(())
    }

    /// The outputs' Gramian `C L C'` (`ny x ny`) of a gain, `A_cl L + L A_cl' + W = 0`:
    /// `L` is the integral of `e(t) e(t)'` over the infinite horizon, the mean over the
    /// starts. An error when the loop is not Hurwitz.
    pub fn output_gramian(&self, gain: &ColMat) -> Result<DMatrix<f64>> {
        let schur = self.hurwitz(&(&gain.to_nalgebra() * &self.c), "")?;
        let l = schur.solve(&self.w);
        Ok(mul(&mul(&self.c, false, &l, false), false, &self.c, true))
    }

    /// The real Schur form of `A_cl = A - B K C` (`kc = K C`).
    fn closed_loop(&self, kc: &DMatrix<f64>) -> Result<Schur> {
        Schur::new(&(&self.a - &self.b * kc))
    }

    /// [`InfiniteHorizon::closed_loop`], an error naming the abscissa (and `why`) when
    /// the loop is not Hurwitz.
    fn hurwitz(&self, kc: &DMatrix<f64>, why: &str) -> Result<Schur> {
        let schur = self.closed_loop(kc)?;
        let abscissa = schur.abscissa();
        if abscissa >= 0.0 {
            return Err(Error::Solver(format!(
                "the closed loop is not Hurwitz at this gain (spectral abscissa {abscissa:.3e}){why}"
            )));
        }
        Ok(schur)
    }

    /// P of `A_cl' P + P A_cl + Q_cl = 0` and `J_inf = tr(P W)` (symmetric P, W: the sum
    /// of entrywise products).
    fn value_matrix(&self, kc: &DMatrix<f64>, schur: &Schur) -> (DMatrix<f64>, f64) {
        let nkc = &self.n * kc;
        let qcl = &self.q - &nkc - nkc.transpose() + kc.transpose() * &self.r * kc;
        let p = schur.solve_transposed(&qcl);
        let total = p.iter().zip(self.w.iter()).map(|(a, b)| a * b).sum::<f64>();
        (p, total)
    }

    /// `E = R K C - B'P - N'`.
    fn lead(&self, kc: &DMatrix<f64>, p: &DMatrix<f64>) -> DMatrix<f64> {
        &self.r * kc - mul(&self.b, true, p, false) - self.n.transpose()
    }

    /// `J_inf` and the abscissa of a full gain; with `grad`, `dJ/dK` (`nu x ny`).
    pub fn evaluate(&self, gain: &ColMat, grad: Option<&mut DMatrix<f64>>) -> Result<InfiniteEvaluation> {
        let kc = &gain.to_nalgebra() * &self.c;
        let schur = self.closed_loop(&kc)?;
        let abscissa = schur.abscissa();
        if abscissa >= 0.0 {
            if let Some(g) = grad {
                g.fill(0.0);
            }
            return Ok(InfiniteEvaluation {
                total: f64::INFINITY,
                abscissa,
                starts: vec![f64::INFINITY; self.starts.len()],
            });
        }
        let (p, total) = self.value_matrix(&kc, &schur);
        if let Some(g) = grad {
            let l = schur.solve(&self.w);
            *g = mul(&mul(&self.lead(&kc, &p), false, &l, false), false, &self.c, true) * 2.0;
        }
        let finite = |v: f64| if v.is_finite() { v } else { f64::INFINITY };
        let starts = self.starts.iter().map(|x| finite(x.dot(&(&p * x)))).collect();
        Ok(InfiniteEvaluation {
            total: finite(total),
            abscissa,
            starts,
        })
    }

    /// `J_inf` at the full gain `gain` and `H V` (or its Gauss-Newton model, see the
    /// module docs) for the full direction `direction` (`nu x ny` each).
    pub fn hessian_product_full(&self, gain: &ColMat, direction: &ColMat, curvature: Curvature) -> Result<(f64, DMatrix<f64>)> {
        let kc = &gain.to_nalgebra() * &self.c;
        let vc = &direction.to_nalgebra() * &self.c;
        let mut guard = self
            .product_cache
            .lock()
            .map_err(|_| Error::Solver("J_inf product cache poisoned".into()))?;
        if !matches!(&*guard, Some(c) if c.kc == kc) {
            let schur = self.hurwitz(&kc, ": J_inf is infinite and has no Hessian")?;
            let (p, total) = self.value_matrix(&kc, &schur);
            let l = schur.solve(&self.w);
            let lc = mul(&l, false, &self.c, true);
            let e = self.lead(&kc, &p);
            *guard = Some(ProductCache {
                kc,
                schur,
                l,
                lc,
                e,
                total,
            });
        }
        let c = guard.as_ref().expect("just filled");
        let mut lead = &self.r * &vc;
        if curvature == Curvature::Exact {
            let ev = mul(&vc, true, &c.e, false);
            let dp = c.schur.solve_transposed(&(&ev + ev.transpose()));
            let bvl = &self.b * mul(&vc, false, &c.l, false);
            let dl = c.schur.solve(&(-(&bvl + bvl.transpose())));
            lead -= mul(&self.b, true, &dp, false);
            lead = mul(&lead, false, &c.lc, false) + mul(&c.e, false, &mul(&dl, false, &self.c, true), false);
        } else {
            lead = mul(&lead, false, &c.lc, false);
        }
        Ok((c.total, lead * 2.0))
    }

    fn value(&self, p: &[f64], grad: Option<&mut [f64]>) -> f64 {
        let k = self.gain(p);
        let mut g = DMatrix::zeros(k.rows, k.cols);
        let want = grad.is_some();
        // A Schur form that does not converge has no value to offer: +inf, as for an
        // unstable loop (the solvers back off).
        let j = match self.evaluate(&k, want.then_some(&mut g)) {
            Ok(e) => e.total,
            Err(_) => f64::INFINITY,
        };
        if let Some(out) = grad {
            let finite = j.is_finite();
            for (o, &i) in out.iter_mut().zip(&self.free) {
                *o = if finite { g.as_slice()[i] } else { 0.0 };
            }
        }
        j
    }
}

impl Objective for InfiniteHorizon {
    type Solution = (ColMat, f64);

    fn dim(&self) -> usize {
        self.free.len()
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.value(p, None)
    }

    fn cost_and_gradient(&self, p: &[f64], grad: &mut [f64]) -> f64 {
        self.value(p, Some(grad))
    }

    fn solution(&self, p: &[f64]) -> (ColMat, f64) {
        (self.gain(p), self.value(p, None))
    }

    fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], curvature: Curvature) -> Result<f64> {
        let (total, h) = self.hessian_product_full(&self.gain(p), &self.gain(v), curvature)?;
        for (o, &i) in hv.iter_mut().zip(&self.free) {
            *o = h.as_slice()[i];
        }
        Ok(total)
    }
}
