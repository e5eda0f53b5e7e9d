//! Algebraic Riccati equations of the LQ problem, discrete and continuous, by the
//! structure-preserving doubling algorithm (SDA: quadratic convergence, no stabilising
//! initial gain needed), and the optimal state-feedback gains.
//!
//! Both equations are brought to the same doubling iteration on `(A_k, G_k, H_k)`:
//!
//! ```text
//! W = I + G_k H_k,  A_{k+1} = A_k W^-1 A_k,  G_{k+1} = G_k + A_k W^-1 G_k A_k',
//! H_{k+1} = H_k + A_k' H_k W^-1 A_k,        H_k -> X.
//! ```
//!
//! The discrete equation `X = A'XA - A'XB (R + B'XB)^-1 B'XA + Q` starts from
//! `(A, B R^-1 B', Q)`. The continuous one `A'X + XA - X G X + Q = 0` (`G = B R^-1 B'`)
//! starts from its Cayley transform with a shift `gamma > 0`:
//!
//! ```text
//! A_g = A - gamma I,   U = A_g + G A_g^-T Q,
//! A_0 = I + 2 gamma U^-1,   G_0 = 2 gamma A_g^-1 G U^-T,   H_0 = 2 gamma U^-T Q A_g^-1,
//! ```
//!
//! The continuous equation is first doubled as it stands; where `(Q, A)` is detectable
//! that is the stabilising solution, accepted when `A - G X` is stable (faer's
//! eigenvalues) and the residual is at round-off. Where it is not (with `Q = 0` on an
//! unstable plant the doubling stays at the non-stabilising `X = 0`), the doubling runs
//! on `Q + eps I` (`eps = 1e-10 max(1, |Q|)`, detectable), whose `X` gives a stabilising
//! gain, and Newton-Kleinman steps on the true `Q` (one Lyapunov solve each on the Schur
//! form of `A - G X`, stabilising and monotone from a stabilising start) converge
//! quadratically to the stabilising solution. Where the Hamiltonian has eigenvalues on
//! the imaginary axis there is no stabilising solution (the infimum of the LQ cost is
//! not attained): Newton converges only linearly towards a marginal loop, and that is
//! reported as an error.
//!
//! A cross weight `N` (stage cost `x'Qx + u'Ru + 2x'Nu`) is removed first by
//! `A <- A - B R^-1 N'`, `Q <- Q - N R^-1 N'`; the gain is `K = R^-1 (B'X + N')` in
//! continuous time and `(R + B'XB)^-1 (B'XA + N')` in discrete time. The dense products
//! and solves run on faer.
//!
//! References: E. K.-W. Chu, H.-Y. Fan, W.-W. Lin, A structure-preserving doubling
//! algorithm for continuous-time algebraic Riccati equations, Linear Algebra Appl. 396
//! (2005) 55-80; D. L. Kleinman, On an iterative technique for Riccati equation
//! computations, IEEE Trans. Autom. Control 13 (1968) 114-115.

use super::{spectral_abscissa, Schur};
use crate::error::{Error, Result};
use crate::linalg::{lu_solve, mul};
use nalgebra::DMatrix;

fn fail(what: &str) -> Error {
    Error::Solver(format!("Riccati equation: {what}"))
}

/// Largest order whose doubling steps run on nalgebra's products and LU; larger ones
/// (COMPleib's big systems) run on faer's blocked SIMD kernels. Up to here
/// nalgebra's round-off keeps the paper's LQR warm starts (IV-C, n = 27) bit-identical
/// to the reproduction's figures from before the faer path (at these sizes a doubling
/// step takes microseconds either way).
pub const SMALL_ORDER: usize = 64;

/// The doubling iteration from `(a, g, h)`; returns `H` at convergence.
fn doubling(mut ak: DMatrix<f64>, mut gk: DMatrix<f64>, mut hk: DMatrix<f64>) -> Result<DMatrix<f64>> {
    let n = ak.nrows();
    for _ in 0..100 {
        let (a_next, g_next, h_next) = if n <= SMALL_ORDER {
            let w = DMatrix::<f64>::identity(n, n) + &gk * &hk;
            let lu = w.lu();
            let wa = lu.solve(&ak).ok_or_else(|| fail("I + G H is singular"))?;
            let wg = lu.solve(&gk).ok_or_else(|| fail("I + G H is singular"))?;
            let h_next = &hk + ak.transpose() * &hk * &wa;
            let g_next = &gk + &ak * &wg * ak.transpose();
            (&ak * &wa, g_next, h_next)
        } else {
            let w = DMatrix::<f64>::identity(n, n) + mul(&gk, false, &hk, false);
            let both = lu_solve(
                &w,
                &DMatrix::from_fn(n, 2 * n, |i, j| if j < n { ak[(i, j)] } else { gk[(i, j - n)] }),
            )
            .ok_or_else(|| fail("I + G H is singular"))?;
            let (wa, wg) = (both.columns(0, n).into_owned(), both.columns(n, n).into_owned());
            let h_next = &hk + mul(&mul(&ak, true, &hk, false), false, &wa, false);
            let g_next = &gk + mul(&mul(&ak, false, &wg, false), false, &ak, true);
            (mul(&ak, false, &wa, false), g_next, h_next)
        };
        let change = (&h_next - &hk).abs().max();
        (ak, gk, hk) = (a_next, (&g_next + g_next.transpose()) * 0.5, (&h_next + h_next.transpose()) * 0.5);
        if !hk.iter().all(|v| v.is_finite()) {
            return Err(fail("the doubling iteration diverged (is (A, B) stabilisable?)"));
        }
        if change <= 1e-13 * hk.abs().max() {
            return Ok(hk);
        }
    }
    Err(fail("no convergence in 100 doubling steps (is (A, B) stabilisable?)"))
}

/// `A - B R^-1 N'` and `Q - N R^-1 N'` (the cross weight removed).
fn without_cross(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n: Option<&DMatrix<f64>>,
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    match n {
        None => Ok((a.clone(), q.clone())),
        Some(n) => {
            let rn = r
                .clone()
                .cholesky()
                .ok_or_else(|| fail("R is not positive definite"))?
                .solve(&n.transpose());
            let qb = q - n * &rn;
            Ok((a - b * &rn, (&qb + qb.transpose()) * 0.5))
        }
    }
}

/// The stabilising solution `X` of the discrete algebraic Riccati equation for
/// `x+ = A x + B u` and stage cost `x'Qx + u'Ru (+ 2 x'N u)`, and the gain
/// `K = (R + B'XB)^-1 (B'XA + N')` of `u = -K x`.
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n: Option<&DMatrix<f64>>,
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    let rinv = r.clone().try_inverse().ok_or_else(|| fail("R is singular"))?;
    let (ab, qb) = without_cross(a, b, q, r, n)?;
    let x = doubling(ab, b * rinv * b.transpose(), qb)?;
    let mut rhs = b.transpose() * &x * a;
    if let Some(n) = n {
        rhs += n.transpose();
    }
    let k = (r + b.transpose() * &x * b)
        .lu()
        .solve(&rhs)
        .ok_or_else(|| fail("R + B'XB is singular"))?;
    Ok((x, k))
}

/// Newton-Kleinman steps at most (quadratic convergence needs a handful; the critical
/// case, linear convergence, is stopped and reported).
pub const NEWTON_STEPS: usize = 40;

/// A loop `A - G X` whose spectral abscissa is above `-MARGIN max(1, |A|)` counts as
/// marginal: no stabilising solution.
pub const MARGIN: f64 = 1e-9;

/// The stabilising solution `X` of the continuous algebraic Riccati equation
/// `A'X + XA - (XB + N) R^-1 (B'X + N') + Q = 0`, and the gain `K = R^-1 (B'X + N')`
/// of `u = -K x`.
pub fn care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n: Option<&DMatrix<f64>>,
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    let chol = r.clone().cholesky().ok_or_else(|| fail("R is not positive definite"))?;
    let (ab, qb) = without_cross(a, b, q, r, n)?;
    let g = b * chol.solve(&b.transpose());
    let g = (&g + g.transpose()) * 0.5;
    let margin = MARGIN * ab.amax().max(1.0);
    let gain = |x: &DMatrix<f64>| {
        let mut rhs = b.transpose() * x;
        if let Some(n) = n {
            rhs += n.transpose();
        }
        chol.solve(&rhs)
    };
    // The doubling on the true Q first: where (Q, A) is detectable its X is the
    // stabilising solution (checked: a stabilising loop and a small residual).
    if let Ok(x) = cayley_doubling(&ab, &g, &qb) {
        let acl = &ab - mul(&g, false, &x, false);
        if spectral_abscissa(&acl)? < -margin && residual(&ab, &g, &qb, &x) <= 1e-10 {
            let k = gain(&x);
            return Ok((x, k));
        }
    }
    // Otherwise from Q + eps I (detectable), then Newton-Kleinman on the true Q.
    let eps = 1e-10 * qb.amax().max(1.0);
    let nx = a.nrows();
    let mut x = cayley_doubling(&ab, &g, &(&qb + DMatrix::<f64>::identity(nx, nx) * eps))?;
    let mut converged = false;
    let mut previous = f64::INFINITY;
    for _ in 0..NEWTON_STEPS {
        let acl = &ab - mul(&g, false, &x, false);
        let schur = Schur::new(&acl)?;
        if schur.abscissa() >= -margin {
            return Err(fail(&format!(
                "no stabilising solution (A - B K reaches spectral abscissa {:.3e}: the Hamiltonian has eigenvalues on the imaginary axis, or (A, B) is not stabilisable)",
                schur.abscissa()
            )));
        }
        let next = schur.solve_transposed(&(&qb + crate::linalg::congruence(&x, &g, false)));
        let change = (&next - &x).amax();
        x = next;
        // Quadratic convergence ends in round-off: the change is tiny, or stops falling
        // (a round-off plateau) while already small.
        let size = x.amax().max(f64::MIN_POSITIVE);
        if change <= 1e-14 * size || (change <= 1e-10 * size && change >= 0.5 * previous) {
            converged = true;
            break;
        }
        previous = change;
    }
    if !converged {
        return Err(fail(
            "Newton-Kleinman did not converge (a marginal loop: the infimum of the LQ cost is not attained)",
        ));
    }
    let k = gain(&x);
    Ok((x, k))
}

/// `|A'X + XA - XGX + Q| / (2 |A| |X| + |X|^2 |G| + |Q|)`, max-norms.
fn residual(a: &DMatrix<f64>, g: &DMatrix<f64>, q: &DMatrix<f64>, x: &DMatrix<f64>) -> f64 {
    let ax = mul(a, true, x, false);
    let res = &ax + ax.transpose() - crate::linalg::congruence(x, g, false) + q;
    let scale = 2.0 * a.amax() * x.amax() + x.amax() * x.amax() * g.amax() + q.amax();
    res.amax() / scale.max(f64::MIN_POSITIVE)
}

/// The doubling from the Cayley transform of `A'X + XA - XGX + Q = 0` (module text).
fn cayley_doubling(ab: &DMatrix<f64>, g: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let nx = ab.nrows();
    // The shift: the size of A (a Cayley transform with gamma near |A| keeps A_g and U
    // well conditioned; the plants in COMPleib need no other choice).
    let gamma = ab.abs().max().max(1e-8);
    let eye = DMatrix::<f64>::identity(nx, nx);
    let ag = ab - &eye * gamma;
    let agi = lu_solve(&ag, &eye).ok_or_else(|| fail("A - gamma I is singular"))?;
    let u = &ag + mul(&mul(g, false, &agi, true), false, q, false);
    let ui = lu_solve(&u, &eye).ok_or_else(|| fail("the Cayley transform is singular"))?;
    let a0 = &eye + &ui * (2.0 * gamma);
    let g0 = mul(&mul(&agi, false, g, false), false, &ui, true) * (2.0 * gamma);
    let h0 = mul(&mul(&ui, true, q, false), false, &agi, false) * (2.0 * gamma);
    doubling(a0, (&g0 + g0.transpose()) * 0.5, (&h0 + h0.transpose()) * 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    #[test]
    fn doubling_solves_the_discrete_riccati_equation() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.005, 0.1]);
        let (q, r) = (DMatrix::<f64>::identity(2, 2), DMatrix::<f64>::identity(1, 1) * 0.3);
        let (p, k) = dare(&a, &b, &q, &r, None).unwrap();
        let residual = &q + a.transpose() * &p * &a - a.transpose() * &p * &b * &k - &p;
        assert!(residual.abs().max() < 1e-10 * p.abs().max(), "{residual}");
        let closed = &a - &b * &k;
        let radius = closed.complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max);
        assert!(radius < 1.0);
    }

    /// Continuous and discrete solutions with a cross weight: residuals of the full
    /// equations (with N), stabilising gains, on random unstable plants.
    #[test]
    fn riccati_solutions_with_a_cross_weight() {
        let mut seed = 5u64;
        for (nx, nu) in [(2usize, 1usize), (5, 2), (9, 3)] {
            let a = DMatrix::from_fn(nx, nx, |_, _| lcg(&mut seed)) + DMatrix::<f64>::identity(nx, nx) * 0.3;
            let b = DMatrix::from_fn(nx, nu, |_, _| lcg(&mut seed));
            let f = DMatrix::from_fn(nx + nu, nx + nu, |_, _| lcg(&mut seed));
            let m = f.transpose() * &f + DMatrix::<f64>::identity(nx + nu, nx + nu) * 0.1;
            let (q, n, r) = (
                m.view((0, 0), (nx, nx)).into_owned(),
                m.view((0, nx), (nx, nu)).into_owned(),
                m.view((nx, nx), (nu, nu)).into_owned(),
            );
            let (x, k) = care(&a, &b, &q, &r, Some(&n)).unwrap();
            let xbn = &x * &b + &n;
            let res = a.transpose() * &x + &x * &a - &xbn * r.clone().try_inverse().unwrap() * xbn.transpose() + &q;
            assert!(res.amax() <= 1e-10 * x.amax(), "care residual {}", res.amax());
            let acl = &a - &b * &k;
            assert!(acl.complex_eigenvalues().iter().all(|z| z.re < 0.0));
            let ad = DMatrix::<f64>::identity(nx, nx) + &a * 0.05;
            let bd = &b * 0.05;
            let (xd, kd) = dare(&ad, &bd, &q, &r, Some(&n)).unwrap();
            let cross = ad.transpose() * &xd * &bd + &n;
            let resd = ad.transpose() * &xd * &ad - &cross * (&r + bd.transpose() * &xd * &bd).try_inverse().unwrap() * cross.transpose()
                + &q
                - &xd;
            assert!(resd.amax() <= 1e-9 * xd.amax(), "dare residual {}", resd.amax());
            let acld = &ad - &bd * &kd;
            assert!(acld.complex_eigenvalues().iter().all(|z| z.norm() < 1.0));
        }
    }
}
