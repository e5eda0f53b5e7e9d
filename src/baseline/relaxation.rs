//! Warm starts from convex relaxations: the infinite-horizon discrete LQR gain, and a
//! static gain fitted to the trajectories of the Gauss-Newton QP at the start formation.

use super::Transcription;
use crate::error::{Error, Result};
use crate::linalg::{ColMat, SymWeight};
use crate::model::zoh;
use crate::scenario::Scenario;
use nalgebra::DMatrix;

fn dense(w: &SymWeight, n: usize) -> DMatrix<f64> {
    match w {
        SymWeight::Diagonal(d) => DMatrix::from_diagonal(&nalgebra::DVector::from_vec(d.clone())),
        SymWeight::Dense(m) => m.to_nalgebra(),
    }
    .resize(n, n, 0.0)
}

/// The stabilising solution `P` of the discrete algebraic Riccati equation for
/// `x+ = A x + B u` and stage cost `x'Qx + u'Ru`, by the structure-preserving doubling
/// algorithm (quadratic convergence), and the gain `K = (R + B'PB)^-1 B'PA`.
///
/// Reference: E. K.-W. Chu, H.-Y. Fan, W.-W. Lin, A structure-preserving doubling
/// algorithm for continuous-time algebraic Riccati equations, Linear Algebra Appl. 396
/// (2005) 55-80 (the discrete-time form, their section 2).
pub fn dare(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    let n = a.nrows();
    let fail = |what: &str| Error::Solver(format!("Riccati equation: {what}"));
    let rinv = r.clone().try_inverse().ok_or_else(|| fail("R is singular"))?;
    let (mut ak, mut gk, mut hk) = (a.clone(), b * rinv * b.transpose(), q.clone());
    for _ in 0..100 {
        let w = DMatrix::<f64>::identity(n, n) + &gk * &hk;
        let lu = w.lu();
        let wa = lu.solve(&ak).ok_or_else(|| fail("I + G H is singular"))?;
        let wg = lu.solve(&gk).ok_or_else(|| fail("I + G H is singular"))?;
        let h_next = &hk + ak.transpose() * &hk * &wa;
        let g_next = &gk + &ak * &wg * ak.transpose();
        let a_next = &ak * &wa;
        let change = (&h_next - &hk).abs().max();
        (ak, gk, hk) = (a_next, (&g_next + g_next.transpose()) * 0.5, (&h_next + h_next.transpose()) * 0.5);
        if change <= 1e-13 * hk.abs().max() {
            let k = (r + b.transpose() * &hk * b)
                .lu()
                .solve(&(b.transpose() * &hk * a))
                .ok_or_else(|| fail("R + B'PB is singular"))?;
            return Ok((hk, k));
        }
    }
    Err(fail("no convergence in 100 doubling steps (is (A, B) stabilisable?)"))
}

/// The infinite-horizon discrete LQR gain of the scenario's sampled model with the
/// stage cost `h (e'Qe + u'Ru)` (the rigidity terms dropped).
pub fn lqr_gain(s: &Scenario) -> Result<ColMat> {
    let plant = zoh(&s.team.continuous()?, s.step);
    let (nx, nu, h) = (s.nx(), s.nu(), s.step);
    let q = dense(&s.weights.state, nx) * h;
    let r = dense(&s.weights.input, nu) * h;
    let (_, k) = dare(&plant.ad.to_nalgebra(), &plant.bd.to_nalgebra(), &q, &r)?;
    Ok(ColMat::from_nalgebra(&k))
}

/// A static gain fitted to the Gauss-Newton relaxation's trajectories over the design
/// starts (or only `only`): the regularised least-squares `K` with `u_k ~ -K e_k`,
/// `K = -U E' (E E' + rho I)^-1`, `rho = 1e-4 tr(E E') / nx` (a weaker ridge
/// gave IV-C a gain whose closed loop diverges: the fit extrapolates wildly in the
/// directions one start hardly excites).
pub fn fitted_gain(s: &Scenario, only: Option<usize>) -> Result<ColMat> {
    let (nx, nu) = (s.nx(), s.nu());
    let starts: Vec<usize> = match only {
        Some(i) => vec![i],
        None => (0..s.starts.len()).collect(),
    };
    let mut eet = DMatrix::<f64>::zeros(nx, nx);
    let mut uet = DMatrix::<f64>::zeros(nu, nx);
    for i in starts {
        let t = Transcription::new(s, i)?;
        let ol = s.open_loop(i)?;
        let u = t.gauss_newton_relaxation(&ol)?;
        let x = ol.rollout().open_loop_states(&u, ol.start());
        let goal = s.goal_state();
        let e = DMatrix::from_fn(nx, x.cols, |r, c| x.get(r, c) - goal[r]);
        let um = DMatrix::from_column_slice(nu, x.cols, &u);
        eet += &e * e.transpose();
        uet += um * e.transpose();
    }
    let rho = 1e-4 * eet.trace() / nx as f64;
    let reg = eet + DMatrix::<f64>::identity(nx, nx) * rho;
    let k = reg
        .lu()
        .solve(&uet.transpose())
        .ok_or_else(|| Error::Solver("gain fit: E E' + rho I is singular".into()))?
        .transpose()
        * -1.0;
    Ok(ColMat::from_nalgebra(&k))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubling_solves_the_riccati_equation() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.005, 0.1]);
        let (q, r) = (DMatrix::<f64>::identity(2, 2), DMatrix::<f64>::identity(1, 1) * 0.3);
        let (p, k) = dare(&a, &b, &q, &r).unwrap();
        let residual = &q + a.transpose() * &p * &a - a.transpose() * &p * &b * &k - &p;
        assert!(residual.abs().max() < 1e-10 * p.abs().max(), "{residual}");
        let closed = &a - &b * &k;
        let radius = closed.complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max);
        assert!(radius < 1.0);
    }
}
