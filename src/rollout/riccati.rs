//! Riccati coordinates for the open-loop input sequence: a linear change of variables,
//! computed once per problem, under which the quadratic part of `J_h` is `|w|^2`.
//!
//! What it does: the finite-horizon Riccati recursion of the LQ part of `J_h` (stage
//! weights `c_k Q`, `c_k R` with the trapezoid `c_k`, terminal `S`),
//!
//! ```text
//! P_N = S + c_N Q,   H_k = c_k R + Bd' P_{k+1} Bd,   K_k = H_k^-1 Bd' P_{k+1} Ad,
//! P_k = c_k Q + Ad' P_{k+1} (Ad - Bd K_k)          (k = N-1 .. 0;  H_N = c_N R, K_N = 0),
//! ```
//!
//! gives `J_LQ(u) = e_0' P_0 e_0 + sum_k (u_k + K_k e_k)' H_k (u_k + K_k e_k)` (completing
//! the square). With `H_k = L_k L_k'` and the new parameters `w_k = L_k' (u_k + K_k e_k)`,
//!
//! ```text
//! u_k = C_k w_k - K_k e_k,  C_k = L_k^-T,   e_{k+1} = Ad e_k + Bd u_k,
//! ```
//!
//! the LQ part is `const + |w|^2`: its Hessian is `2 I`, and only the non-quadratic
//! terms (rigidity) are left for the quasi-Newton method to learn. The map `u <-> w` is
//! a bijection, so the minima are the same input sequences. The gradient is the
//! discrete adjoint of the time-varying closed loop:
//!
//! ```text
//! g_k = gu_k + Bd' lambda_{k+1},  lambda_k = gx_k + Ad' lambda_{k+1} - K_k' g_k,  dJ/dw_k = C_k' g_k.
//! ```
//!
//! With a cross weight `N` (stage cost `c_k (e'Qe + u'Ru + 2 e'N u)`) the same square is
//! completed with `K_k = H_k^-1 (Bd' P_{k+1} Ad + c_k N')`,
//! `P_k = c_k Q + Ad' P_{k+1} Ad - (Ad' P_{k+1} Bd + c_k N) K_k`, and the last stage has a
//! gain of its own, `K_N = R^-1 N'`, `P_N = S + c_N (Q - N R^-1 N')`.
//!
//! Requirements: `R` positive definite (so every `H_k` is); `Q`, `S` positive
//! semidefinite, `[Q N; N' R] >= 0`.
//!
//! Reference: the preconditioning is the one behind Riccati-based interior-point and
//! DDP methods for optimal control, e.g. C. V. Rao, S. J. Wright, J. B. Rawlings,
//! Application of interior-point methods to model predictive control, J. Optim. Theory
//! Appl. 99 (1998) 723-757 (the Riccati factorisation of the KKT system).

use super::{Evaluation, Rollout, Workspace};
use crate::error::{Error, Result};
use crate::linalg::{matvec_add, matvec_t_add, ColMat};
use nalgebra::DMatrix;

/// The time-varying gains `K_k` and scalings `C_k` of the Riccati coordinates.
#[derive(Clone, Debug)]
pub struct RiccatiCoordinates {
    nx: usize,
    nu: usize,
    steps: usize,
    /// `K_k` (`nu x nx`, column-major) for k = 0..steps-1.
    gains: Vec<f64>,
    /// `C_k` (`nu x nu`, column-major) for k = 0..=steps.
    scales: Vec<f64>,
    /// `K_N = R^-1 N'` of the last stage, with a cross weight (else `K_N = 0`).
    terminal_gain: Option<Vec<f64>>,
}

impl RiccatiCoordinates {
    /// The coordinates of `rollout`'s horizon for the weights `q`, `r`, `n`, `s` of its
    /// quadratic terms (`nx x nx`, `nu x nu`, `nx x nu` or none, `nx x nx`).
    pub fn new(rollout: &Rollout, q: &ColMat, r: &ColMat, n: Option<&ColMat>, s: &ColMat) -> Result<Self> {
        let (nx, nu, steps, h) = (rollout.nx(), rollout.nu(), rollout.steps, rollout.plant.step);
        for (name, m, n) in [("Q", q, nx), ("R", r, nu), ("S", s, nx)] {
            if (m.rows, m.cols) != (n, n) {
                return Err(Error::shape(
                    format!("Riccati coordinates: {name}"),
                    format!("{n} x {n}"),
                    format!("{} x {}", m.rows, m.cols),
                ));
            }
        }
        if let Some(n) = n {
            if (n.rows, n.cols) != (nx, nu) {
                return Err(Error::shape(
                    "Riccati coordinates: N",
                    format!("{nx} x {nu}"),
                    format!("{} x {}", n.rows, n.cols),
                ));
            }
        }
        let (ad, bd) = (rollout.plant.ad.to_nalgebra(), rollout.plant.bd.to_nalgebra());
        let (q, r) = (q.to_nalgebra(), r.to_nalgebra());
        let cross = n.map(ColMat::to_nalgebra);
        let c = super::trapezoid_weights(steps, h);
        let weight = |k: usize| c[k];
        let mut gains = vec![0.0; nu * nx * steps];
        let mut scales = vec![0.0; nu * nu * (steps + 1)];
        let mut scale_of = |k: usize, hk: DMatrix<f64>| -> Result<nalgebra::Cholesky<f64, nalgebra::Dyn>> {
            let chol = hk.cholesky().ok_or_else(|| {
                Error::Solver(format!(
                    "Riccati coordinates: R + Bd'P Bd is not positive definite at step {k} (is R?)"
                ))
            })?;
            // C_k = L^-T: solve L' C = I.
            let c = chol
                .l()
                .transpose()
                .solve_upper_triangular(&DMatrix::identity(nu, nu))
                .ok_or_else(|| Error::Solver(format!("Riccati coordinates: singular factor at step {k}")))?;
            scales[k * nu * nu..(k + 1) * nu * nu].copy_from_slice(c.as_slice());
            Ok(chol)
        };
        let last = scale_of(steps, &r * weight(steps))?;
        let mut p = s.to_nalgebra() + &q * weight(steps);
        let mut terminal_gain = None;
        if let Some(n) = &cross {
            // K_N = R^-1 N' (from the Cholesky factor of c_N R), P_N -= c_N N R^-1 N'.
            let kn = last.solve(&(n.transpose() * weight(steps)));
            p -= n * &kn * weight(steps);
            p = (&p + p.transpose()) * 0.5;
            terminal_gain = Some(kn.as_slice().to_vec());
        }
        for k in (0..steps).rev() {
            let pb = &p * &bd;
            let mut bpa = pb.transpose() * &ad;
            if let Some(n) = &cross {
                bpa += n.transpose() * weight(k);
            }
            let hk = &r * weight(k) + bd.transpose() * &pb;
            let chol = scale_of(k, (&hk + hk.transpose()) * 0.5)?;
            let kk = chol.solve(&bpa);
            gains[k * nu * nx..(k + 1) * nu * nx].copy_from_slice(kk.as_slice());
            let next = &q * weight(k) + ad.transpose() * &p * &ad - bpa.transpose() * &kk;
            p = (&next + next.transpose()) * 0.5;
        }
        Ok(RiccatiCoordinates {
            nx,
            nu,
            steps,
            gains,
            scales,
            terminal_gain,
        })
    }

    /// `K_k` (k < steps).
    pub(super) fn gain(&self, k: usize) -> &[f64] {
        &self.gains[k * self.nu * self.nx..(k + 1) * self.nu * self.nx]
    }

    /// The gain of grid point k, `K_k` before the last and `K_N` (if any) at it.
    pub(super) fn gain_at(&self, k: usize) -> Option<&[f64]> {
        if k < self.steps {
            Some(self.gain(k))
        } else {
            self.terminal_gain.as_deref()
        }
    }

    pub(super) fn scale(&self, k: usize) -> &[f64] {
        &self.scales[k * self.nu * self.nu..(k + 1) * self.nu * self.nu]
    }

    /// True when these are coordinates of `rollout`'s sizes and horizon.
    pub fn fits(&self, rollout: &Rollout) -> bool {
        (self.nx, self.nu, self.steps) == (rollout.nx(), rollout.nu(), rollout.steps)
    }

    fn check(&self, rollout: &Rollout) {
        assert!(self.fits(rollout), "Riccati coordinates of another problem");
    }

    /// `M dw`: the input deviations' change for a change `dw` of the parameters. The map
    /// `w -> u` is affine (`u = M w + u_0`, `u_0` the inputs of `w = 0` from the start),
    /// and its linear part is the same closed loop from `de_0 = 0`:
    ///
    /// ```text
    /// du_k = C_k dw_k - K_k de_k,   de_{k+1} = Ad de_k + Bd du_k,   du_N = C_N dw_N - K_N de_N.
    /// ```
    pub fn tangent(&self, rollout: &Rollout, dw: &[f64], du: &mut [f64]) {
        self.check(rollout);
        let mut de = vec![0.0; self.nx * (self.steps + 1)];
        self.forward(rollout, dw, &mut de, du);
    }

    /// `M' y`: the transpose of [`RiccatiCoordinates::tangent`], by the adjoint of its
    /// recursion (the gradient's of [`Rollout::run_riccati`] with `y` for `gu` and no
    /// state gradient):
    ///
    /// ```text
    /// g_N = y_N,  l_N = -K_N' g_N;  g_k = y_k + Bd' l_{k+1},  l_k = Ad' l_{k+1} - K_k' g_k;  (M' y)_k = C_k' g_k.
    /// ```
    pub fn adjoint(&self, rollout: &Rollout, y: &[f64], out: &mut [f64]) {
        self.check(rollout);
        let (mut lambda, mut g) = (vec![0.0; self.nx * (self.steps + 1)], y.to_vec());
        self.backward(rollout, &mut lambda, &mut g, out);
    }

    /// The loop `u_k = C_k w_k - K_k e_k`, `e_{k+1} = Ad e_k + Bd u_k` (`u_N = C_N w_N -
    /// K_N e_N`) from the `e_0` in `e` (column by column): [`Rollout::run_riccati`]'s
    /// pass, and from `e_0 = 0` the linear part `M` of the map.
    fn forward(&self, rollout: &Rollout, w: &[f64], e: &mut [f64], u: &mut [f64]) {
        let (nx, nu, n) = (self.nx, self.nu, self.steps);
        assert!(
            w.len() == nu * (n + 1) && u.len() == nu * (n + 1) && e.len() == nx * (n + 1),
            "parameter shape"
        );
        for k in 0..=n {
            let uk = &mut u[k * nu..(k + 1) * nu];
            uk.fill(0.0);
            matvec_add(uk, self.scale(k), &w[k * nu..(k + 1) * nu], 1.0);
            if k == n {
                if let Some(kn) = &self.terminal_gain {
                    matvec_add(uk, kn, &e[k * nx..(k + 1) * nx], -1.0);
                }
                break;
            }
            let (done, next) = e.split_at_mut((k + 1) * nx);
            let (ek, next) = (&done[k * nx..], &mut next[..nx]);
            matvec_add(uk, self.gain(k), ek, -1.0);
            next.fill(0.0);
            matvec_add(next, &rollout.plant.ad.data, ek, 1.0);
            matvec_add(next, &rollout.plant.bd.data, uk, 1.0);
        }
    }

    /// The adjoint of [`RiccatiCoordinates::forward`]: with the stage gradients `gx`
    /// (`nx x (steps+1)`, overwritten by `lambda`) and `gu` (overwritten by `g`),
    ///
    /// ```text
    /// lambda_N = gx_N - K_N' g_N,  g_k = gu_k + Bd' lambda_{k+1},  lambda_k = gx_k + Ad' lambda_{k+1} - K_k' g_k,
    /// out_k = C_k' g_k.
    /// ```
    fn backward(&self, rollout: &Rollout, gx: &mut [f64], gu: &mut [f64], out: &mut [f64]) {
        let (nx, nu, n) = (self.nx, self.nu, self.steps);
        for k in (0..=n).rev() {
            if k == n {
                if let Some(kn) = &self.terminal_gain {
                    let (lambda, gk) = (&mut gx[k * nx..(k + 1) * nx], &gu[k * nu..(k + 1) * nu]);
                    matvec_t_add(lambda, kn, gk, -1.0);
                }
            }
            if k < n {
                let (now, later) = gx.split_at_mut((k + 1) * nx);
                let (lambda, next) = (&mut now[k * nx..], &later[..nx]);
                let gk = &mut gu[k * nu..(k + 1) * nu];
                matvec_t_add(gk, &rollout.plant.bd.data, next, 1.0);
                matvec_t_add(lambda, &rollout.plant.ad.data, next, 1.0);
                matvec_t_add(lambda, self.gain(k), gk, -1.0);
            }
            let o = &mut out[k * nu..(k + 1) * nu];
            o.fill(0.0);
            matvec_t_add(o, self.scale(k), &gu[k * nu..(k + 1) * nu], 1.0);
        }
    }

    /// The parameters `w_k = C_k^-1 (v_k + K_k e_k)` of the input deviations `inputs`
    /// whose pass gave the errors `errors` (both column by column).
    pub(super) fn params_from(&self, inputs: &[f64], errors: &[f64]) -> Result<Vec<f64>> {
        let (nx, nu, n) = (self.nx, self.nu, self.steps);
        let mut w = vec![0.0; nu * (n + 1)];
        let mut v = vec![0.0; nu];
        for k in 0..=n {
            v.copy_from_slice(&inputs[k * nu..(k + 1) * nu]);
            if let Some(g) = self.gain_at(k) {
                matvec_add(&mut v, g, &errors[k * nx..(k + 1) * nx], 1.0);
            }
            // w_k = C_k^-1 v_k: C_k is upper triangular, back substitution.
            let ck = self.scale(k);
            let wk = &mut w[k * nu..(k + 1) * nu];
            for i in (0..nu).rev() {
                let tail: f64 = (i + 1..nu).map(|j| ck[i + j * nu] * wk[j]).sum();
                let d = ck[i + i * nu];
                if d == 0.0 {
                    return Err(Error::Solver(format!("Riccati coordinates: singular scaling at step {k}")));
                }
                wk[i] = (v[i] - tail) / d;
            }
        }
        Ok(w)
    }
}

impl Rollout {
    /// Cost of the parameters `w` (`nu x (steps+1)`) in the Riccati coordinates `c`
    /// from `x0`; with `grad`, overwrites it with dJ/dw. The inputs are left in `ws`.
    pub fn run_riccati(&self, c: &RiccatiCoordinates, w: &[f64], x0: &[f64], ws: &mut Workspace, grad: Option<&mut [f64]>) -> Evaluation {
        c.check(self);
        let (nu, n) = (self.nu(), self.steps);
        assert_eq!(w.len(), nu * (n + 1), "parameter shape");
        self.set_initial_error(x0, ws);
        c.forward(self, w, &mut ws.e, &mut ws.u);
        let parts = self.cost_parts(ws, grad.is_some());
        if let Some(g) = grad {
            // lambda in place of gx, g_k in place of gu.
            c.backward(self, &mut ws.gx, &mut ws.gu, g);
        }
        Evaluation::of_parts(parts, None, n)
    }

    /// The input sequence that the parameters `w` in the coordinates `c` produce from `x0`.
    pub fn riccati_inputs(&self, c: &RiccatiCoordinates, w: &[f64], x0: &[f64]) -> Vec<f64> {
        let mut ws = self.workspace();
        self.run_riccati(c, w, x0, &mut ws, None);
        ws.u
    }

    /// The parameters `w_k = L_k' (u_k + K_k e_k)` of the input sequence `inputs` from
    /// `x0` (the inverse of [`Rollout::riccati_inputs`]).
    pub fn riccati_params(&self, c: &RiccatiCoordinates, inputs: &[f64], x0: &[f64]) -> Result<Vec<f64>> {
        c.check(self);
        let mut ws = self.workspace();
        self.run_open_loop(inputs, x0, &mut ws, None);
        c.params_from(inputs, &ws.e)
    }
}
