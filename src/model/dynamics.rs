//! The plant interface a nonlinear plant implements: one step of the sampled dynamics
//! `x_{k+1} = F(x_k, u_k)` on the grid, with its Jacobians.
//!
//! Every rollout of trajbench is a sequence of such steps. An LTI plant's step is
//! `F(x, u) = Ad x + Bd u` ([`Discrete`] implements [`Dynamics`]), and its constant
//! Jacobians are what the fast kernels of [`crate::rollout`] batch over the horizon; a
//! nonlinear plant goes through the per-step passes of
//! [`Rollout::run_feedback_through`](crate::rollout::Rollout::run_feedback_through) and
//! [`Rollout::run_open_loop_through`](crate::rollout::Rollout::run_open_loop_through),
//! which take the Jacobians `F_x`, `F_u` of each step from [`Dynamics::linearise`].
//!
//! A continuous-time plant `dx/dt = f(x, u)` ([`VectorField`]) becomes a [`Dynamics`]
//! by the fixed-step integrator [`Rk4`]: classical Runge-Kutta with the input held over
//! the step (the zero-order hold of the LTI plants), `s` substeps per grid step. Its
//! Jacobians are those of the integrator's own map (the stages differentiated by the
//! chain rule), so gradients through it are exact for the discrete problem, as the
//! discrete adjoint of the LTI plants is. With `h` the grid step, `q = h / s` and the
//! input `u` held:
//!
//! ```text
//! k1 = f(x, u)                 D1 = f_z(x, u)                           (z = (x, u))
//! k2 = f(x + q/2 k1, u)        D2 = f_z(x + q/2 k1, u) ([I 0] + q/2 D1)
//! k3 = f(x + q/2 k2, u)        D3 = f_z(x + q/2 k2, u) ([I 0] + q/2 D2)
//! k4 = f(x + q k3, u)          D4 = f_z(x + q k3, u)   ([I 0] + q D3)
//! x+ = x + q/6 (k1 + 2 k2 + 2 k3 + k4),   dx+/dz = [I 0] + q/6 (D1 + 2 D2 + 2 D3 + D4)
//! ```
//!
//! (`f_z(.) [I 0]` is `f_x`, and the input column block adds `f_u`). Substeps chain:
//! `F_x = F_x^(s) ... F_x^(1)`, `F_u = F_x^(s) F_u^(s-1) + F_u^(s)` and so on.
//!
//! **Second derivatives.** The exact Hessian of a cost through the plant (`newton-tr`,
//! the certificates) needs, at each step, the derivative along a direction `dz = (dx,
//! du)` of the adjoint product `F_z' lambda`: `S(lambda) dz = sum_i lambda_i
//! (d^2 F_i / dz^2) dz` ([`Dynamics::second_derivative_product`]). For [`Rk4`] it is
//! forward-over-reverse through the stages, from the field's own
//! [`VectorField::second_derivative_product`]. One substep, with `y_1 = x`, `y_i = x +
//! c_i k_{i-1}`, `k_i = f(y_i, u)`, `A_i`, `B_i` the field's Jacobians at `(y_i, u)`,
//! weights `b = (1, 2, 2, 1)` and `c = (0, q/2, q/2, q)`:
//!
//! ```text
//! forward:  dy_1 = dx,  dk_i = A_i dy_i + B_i du,  dy_{i+1} = dx + c_{i+1} dk_i
//! reverse:  kbar_i = q/6 b_i lambda + c_{i+1} ybar_{i+1},  ybar_i = A_i' kbar_i
//!           xbar = lambda + sum_i ybar_i                         (= F_x' lambda)
//! tangent:  dkbar_i = q/6 b_i dlambda + c_{i+1} dybar_{i+1}
//!           (sx_i, su_i) = S_f(y_i, u; kbar_i) (dy_i, du)         (the field's product)
//!           dybar_i = A_i' dkbar_i + sx_i,  dxbar = dlambda + sum_i dybar_i
//!           dubar = sum_i (B_i' dkbar_i + su_i)
//! ```
//!
//! (no `c_5` terms for `i = 4`). With `dlambda = 0` this is `S(lambda) dz` of one substep.
//! Substeps chain backwards: from the last, `(lambda, dlambda) <- (xbar, dxbar)` of each
//! substep, its start point and tangent `dx` from a forward sweep, and the `dubar` of
//! every substep summed (the input is held over all of them).

use super::Discrete;
use crate::error::{Error, Result};
use crate::linalg::{matvec_add, matvec_t_add, ColMat};

/// One step of a sampled plant, `x_{k+1} = F(x_k, u_k)`, in absolute states and inputs,
/// with its Jacobians. Implement it for a nonlinear plant (or wrap a [`VectorField`] in
/// [`Rk4`]); the LTI plant [`Discrete`] implements it too.
pub trait Dynamics: Send + Sync {
    /// Number of states.
    fn nx(&self) -> usize;
    /// Number of inputs.
    fn nu(&self) -> usize;
    /// The grid step `h` the map advances by (the cost's quadrature uses the same `h`).
    fn step_length(&self) -> f64;
    /// `next = F(x, u)`.
    fn step(&self, x: &[f64], u: &[f64], next: &mut [f64]);
    /// `next = F(x, u)`, `fx = dF/dx` (`nx x nx`) and `fu = dF/du` (`nx x nu`), both
    /// column-major and overwritten.
    fn linearise(&self, x: &[f64], u: &[f64], next: &mut [f64], fx: &mut [f64], fu: &mut [f64]);

    /// True when the plant supplies its second derivatives through
    /// [`Dynamics::second_derivative_product`]. The exact Hessian-vector products of a
    /// cost through the plant (`newton-tr`, the certificates, DDP with exact curvature)
    /// are refused, saying so, when it does not; first-order methods and Gauss-Newton
    /// never ask.
    fn second_order(&self) -> bool {
        false
    }

    /// Adds to `hx` (`nx`) and `hu` (`nu`) the derivative along `(dx, du)` of the adjoint
    /// product `F_z(x, u)' lambda` (`z = (x, u)`): `sum_i lambda_i (d^2 F_i / dz^2) (dx,
    /// du)`, split into its state and input parts. Called only when
    /// [`Dynamics::second_order`] is true; the default adds nothing.
    #[allow(clippy::too_many_arguments)]
    fn second_derivative_product(&self, x: &[f64], u: &[f64], lambda: &[f64], dx: &[f64], du: &[f64], hx: &mut [f64], hu: &mut [f64]) {
        let _ = (x, u, lambda, dx, du, hx, hu);
    }

    /// The LTI plant `x+ = Ad x + Bd u` of the linearisation at `(x, u)` (an equilibrium
    /// for the usual use: the plant a [`crate::rollout::Rollout`] needs for its sizes and
    /// grid, and the LQR design of a warm start). For an affine `F` whose `F(x, u)` is
    /// not `Ad x + Bd u`, the constant is dropped: the result has the Jacobians only.
    fn linearised(&self, x: &[f64], u: &[f64]) -> Discrete {
        let (nx, nu) = (self.nx(), self.nu());
        let mut next = vec![0.0; nx];
        let mut ad = ColMat::zeros(nx, nx);
        let mut bd = ColMat::zeros(nx, nu);
        self.linearise(x, u, &mut next, &mut ad.data, &mut bd.data);
        Discrete {
            ad,
            bd,
            step: self.step_length(),
        }
    }
}

impl Dynamics for Discrete {
    fn nx(&self) -> usize {
        self.ad.rows
    }

    fn nu(&self) -> usize {
        self.bd.cols
    }

    fn step_length(&self) -> f64 {
        self.step
    }

    fn step(&self, x: &[f64], u: &[f64], next: &mut [f64]) {
        next.fill(0.0);
        matvec_add(next, &self.ad.data, x, 1.0);
        matvec_add(next, &self.bd.data, u, 1.0);
    }

    fn linearise(&self, x: &[f64], u: &[f64], next: &mut [f64], fx: &mut [f64], fu: &mut [f64]) {
        self.step(x, u, next);
        fx.copy_from_slice(&self.ad.data);
        fu.copy_from_slice(&self.bd.data);
    }

    /// A linear step has no second derivatives: the product adds nothing.
    fn second_order(&self) -> bool {
        true
    }
}

/// A continuous-time plant `dx/dt = f(x, u)` with its Jacobians, for [`Rk4`].
pub trait VectorField: Send + Sync {
    /// Number of states.
    fn nx(&self) -> usize;
    /// Number of inputs.
    fn nu(&self) -> usize;
    /// `dx = f(x, u)`.
    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]);
    /// `dx = f(x, u)`, `a = df/dx` (`nx x nx`), `b = df/du` (`nx x nu`), column-major,
    /// overwritten.
    fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]);

    /// True when the field supplies its second derivatives through
    /// [`VectorField::second_derivative_product`] (then [`Rk4`] of it supplies
    /// [`Dynamics::second_derivative_product`]).
    fn second_order(&self) -> bool {
        false
    }

    /// Adds to `hx` (`nx`) and `hu` (`nu`) `sum_i w_i (d^2 f_i / dz^2) (dx, du)` at `(x,
    /// u)`, `z = (x, u)`: the derivative along `(dx, du)` of `f_z(x, u)' w`. Called only
    /// when [`VectorField::second_order`] is true; the default adds nothing.
    #[allow(clippy::too_many_arguments)]
    fn second_derivative_product(&self, x: &[f64], u: &[f64], w: &[f64], dx: &[f64], du: &[f64], hx: &mut [f64], hu: &mut [f64]) {
        let _ = (x, u, w, dx, du, hx, hu);
    }
}

/// The classical fourth-order Runge-Kutta map of a [`VectorField`] over one grid step
/// `h`, in `substeps` equal substeps with the input held, and its exact Jacobians (see
/// the module docs).
#[derive(Clone, Debug)]
pub struct Rk4<F> {
    field: F,
    h: f64,
    substeps: usize,
}

/// Source name of [`Rk4::new`]'s errors.
const RK4: &str = "Rk4";

impl<F: VectorField> Rk4<F> {
    /// The integrator of `field` over grid steps of `h` (finite, > 0), each in
    /// `substeps` (>= 1) Runge-Kutta steps of `h / substeps`.
    pub fn new(field: F, h: f64, substeps: usize) -> Result<Self> {
        Error::positive(RK4, "h", h)?;
        if substeps == 0 {
            return Err(Error::invalid(RK4, "substeps", "expected at least 1 substep, found 0"));
        }
        if field.nx() == 0 {
            return Err(Error::invalid(RK4, "field", "expected at least one state, found 0"));
        }
        Ok(Rk4 { field, h, substeps })
    }

    /// The vector field.
    pub fn field(&self) -> &F {
        &self.field
    }

    /// Substeps per grid step.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// One Runge-Kutta step of length `q` from `x` (into `next`), and with `jac` its
    /// Jacobian `[dx+/dx | dx+/du]` (`nx x (nx + nu)`, column-major) into `jac`.
    fn substep(&self, x: &[f64], u: &[f64], q: f64, next: &mut [f64], jac: Option<&mut [f64]>, s: &mut Scratch<'_>) {
        let (nx, nu) = (self.field.nx(), self.field.nu());
        let nz = nx + nu;
        let Scratch {
            k,
            stage,
            a,
            b,
            d,
            dnew,
            sum,
            ..
        } = s;
        // Stage i's point is x + c_i k_{i-1}, c = (0, q/2, q/2, q); its weight in the sum
        // is 1, 2, 2, 1.
        let c = [0.0, 0.5 * q, 0.5 * q, q];
        let weights = [1.0, 2.0, 2.0, 1.0];
        let wants = jac.is_some();
        next.copy_from_slice(x);
        if wants {
            sum.fill(0.0);
        }
        for i in 0..4 {
            for j in 0..nx {
                stage[j] = x[j] + if i == 0 { 0.0 } else { c[i] * k[(i - 1) * nx + j] };
            }
            let ki = &mut k[i * nx..(i + 1) * nx];
            if wants {
                self.field.jacobians(stage, u, ki, a, b);
                // D_i = A_i ([I 0] + c_i D_{i-1}) + [0 B_i], D_{i-1} in `d`.
                for col in 0..nz {
                    let out = &mut dnew[col * nx..(col + 1) * nx];
                    if col < nx {
                        out.copy_from_slice(&a[col * nx..(col + 1) * nx]);
                    } else {
                        out.copy_from_slice(&b[(col - nx) * nx..(col - nx + 1) * nx]);
                    }
                    if i > 0 {
                        matvec_add(out, a, &d[col * nx..(col + 1) * nx], c[i]);
                    }
                }
                std::mem::swap(d, dnew);
                sum.iter_mut().zip(d.iter()).for_each(|(s, v)| *s += weights[i] * v);
            } else {
                self.field.derivative(stage, u, ki);
            }
            for j in 0..nx {
                next[j] += q / 6.0 * weights[i] * k[i * nx + j];
            }
        }
        if let Some(jac) = jac {
            for (col, out) in jac.chunks_exact_mut(nx).enumerate() {
                for (r, o) in out.iter_mut().enumerate() {
                    *o = q / 6.0 * sum[col * nx + r] + if col == r { 1.0 } else { 0.0 };
                }
            }
        }
    }
}

impl<F: VectorField> Rk4<F> {
    /// One substep of length `q` from `x` along `(dx, du)`: its end point into `next`,
    /// the tangent into `dnext`, and every stage's point, tangent and Jacobians into `s`
    /// (for [`Rk4::substep_reverse`]; the module docs' forward sweep).
    #[allow(clippy::too_many_arguments)]
    fn substep_forward(
        &self,
        x: &[f64],
        dx: &[f64],
        u: &[f64],
        du: &[f64],
        q: f64,
        s: &mut Stages<'_>,
        next: &mut [f64],
        dnext: &mut [f64],
    ) {
        let (nx, nu) = (self.field.nx(), self.field.nu());
        let c = [0.0, 0.5 * q, 0.5 * q, q];
        next.copy_from_slice(x);
        dnext.copy_from_slice(dx);
        for i in 0..4 {
            let (y, dy) = (&mut s.y[i * nx..(i + 1) * nx], &mut s.dy[i * nx..(i + 1) * nx]);
            for j in 0..nx {
                y[j] = x[j] + c[i] * s.k[j];
                dy[j] = dx[j] + c[i] * s.dk[j];
            }
            let (a, b) = (&mut s.a[i * nx * nx..(i + 1) * nx * nx], &mut s.b[i * nx * nu..(i + 1) * nx * nu]);
            self.field.jacobians(y, u, s.k, a, b);
            s.dk.fill(0.0);
            matvec_add(s.dk, a, dy, 1.0);
            matvec_add(s.dk, b, du, 1.0);
            let w = q / 6.0 * RK4_WEIGHTS[i];
            for j in 0..nx {
                next[j] += w * s.k[j];
                dnext[j] += w * s.dk[j];
            }
        }
        // The next substep's first stage has no `c_1 k_0` term.
        s.k.fill(0.0);
        s.dk.fill(0.0);
    }

    /// The reverse sweep and its tangent over the stages [`Rk4::substep_forward`] left in
    /// `s`: `xbar = Phi_x' lambda`, `dxbar` its derivative (with `dlambda` the tangent of
    /// `lambda`), and `dubar` added to `hu` (the module docs).
    #[allow(clippy::too_many_arguments)]
    fn substep_reverse(
        &self,
        u: &[f64],
        du: &[f64],
        q: f64,
        s: &mut Stages<'_>,
        lambda: &[f64],
        dlambda: &[f64],
        xbar: &mut [f64],
        dxbar: &mut [f64],
        hu: &mut [f64],
    ) {
        let (nx, nu) = (self.field.nx(), self.field.nu());
        let c = [0.0, 0.5 * q, 0.5 * q, q];
        xbar.copy_from_slice(lambda);
        dxbar.copy_from_slice(dlambda);
        // No stage after the last: its `ybar_{i+1}` terms are zero (and the buffers may
        // hold anything, a NaN of an earlier diverged step included).
        s.ybar.fill(0.0);
        s.dybar.fill(0.0);
        for i in (0..4).rev() {
            let w = q / 6.0 * RK4_WEIGHTS[i];
            // kbar_i = q/6 b_i lambda + c_{i+1} ybar_{i+1} (ybar_{i+1} still in `ybar`).
            let later = if i < 3 { c[i + 1] } else { 0.0 };
            for j in 0..nx {
                s.kbar[j] = w * lambda[j] + later * s.ybar[j];
                s.dkbar[j] = w * dlambda[j] + later * s.dybar[j];
            }
            let a = &s.a[i * nx * nx..(i + 1) * nx * nx];
            let b = &s.b[i * nx * nu..(i + 1) * nx * nu];
            s.ybar.fill(0.0);
            s.dybar.fill(0.0);
            matvec_t_add(s.ybar, a, s.kbar, 1.0);
            matvec_t_add(s.dybar, a, s.dkbar, 1.0);
            matvec_t_add(hu, b, s.dkbar, 1.0);
            let (y, dy) = (&s.y[i * nx..(i + 1) * nx], &s.dy[i * nx..(i + 1) * nx]);
            self.field.second_derivative_product(y, u, s.kbar, dy, du, s.dybar, hu);
            for j in 0..nx {
                xbar[j] += s.ybar[j];
                dxbar[j] += s.dybar[j];
            }
        }
    }
}

/// The Runge-Kutta stages' weights `b_i` (the sum's `1, 2, 2, 1`, times `q / 6`).
const RK4_WEIGHTS: [f64; 4] = [1.0, 2.0, 2.0, 1.0];

/// The stage data of one substep's forward-over-reverse ([`Rk4::substep_forward`] and
/// [`Rk4::substep_reverse`]): each stage's point and tangent (`4 nx`), Jacobians (`4 nx
/// nx`, `4 nx nu`), and the vectors of one stage at a time.
struct Stages<'a> {
    y: &'a mut [f64],
    dy: &'a mut [f64],
    a: &'a mut [f64],
    b: &'a mut [f64],
    k: &'a mut [f64],
    dk: &'a mut [f64],
    kbar: &'a mut [f64],
    dkbar: &'a mut [f64],
    ybar: &'a mut [f64],
    dybar: &'a mut [f64],
}

impl Stages<'_> {
    /// Numbers one [`Stages`] takes.
    fn len(nx: usize, nu: usize) -> usize {
        8 * nx + 4 * nx * (nx + nu) + 6 * nx
    }
}

/// Splits `buf` into consecutive slices of the lengths `lens` (the rest unused).
fn carve<const N: usize>(mut buf: &mut [f64], lens: [usize; N]) -> [&mut [f64]; N] {
    lens.map(|n| {
        let (head, rest) = std::mem::take(&mut buf).split_at_mut(n);
        buf = rest;
        head
    })
}

/// Buffers of one [`Rk4`] step (a few `nx (nx + nu)` blocks), slices of one
/// thread-local buffer (see [`with_scratch`]) so that stepping allocates nothing.
struct Scratch<'a> {
    k: &'a mut [f64],
    stage: &'a mut [f64],
    a: &'a mut [f64],
    b: &'a mut [f64],
    d: &'a mut [f64],
    dnew: &'a mut [f64],
    sum: &'a mut [f64],
    /// The substep's start, the substep's Jacobian and the previous `F_x`, `F_u`.
    at: &'a mut [f64],
    jac: &'a mut [f64],
    old_x: &'a mut [f64],
    old_u: &'a mut [f64],
}

impl<'a> Scratch<'a> {
    /// Numbers [`Scratch::carve`] takes for `nx` states and `nu` inputs.
    fn len(nx: usize, nu: usize) -> usize {
        let nz = nx + nu;
        4 * nx + nx + nx * nx + nx * nu + 4 * nx * nz + nx + nx * nx + nx * nu
    }

    fn carve(buf: &'a mut [f64], nx: usize, nu: usize) -> Self {
        let nz = nx + nu;
        let (k, rest) = buf.split_at_mut(4 * nx);
        let (stage, rest) = rest.split_at_mut(nx);
        let (a, rest) = rest.split_at_mut(nx * nx);
        let (b, rest) = rest.split_at_mut(nx * nu);
        let (d, rest) = rest.split_at_mut(nx * nz);
        let (dnew, rest) = rest.split_at_mut(nx * nz);
        let (sum, rest) = rest.split_at_mut(nx * nz);
        let (jac, rest) = rest.split_at_mut(nx * nz);
        let (at, rest) = rest.split_at_mut(nx);
        let (old_x, rest) = rest.split_at_mut(nx * nx);
        let (old_u, _) = rest.split_at_mut(nx * nu);
        Scratch {
            k,
            stage,
            a,
            b,
            d,
            dnew,
            sum,
            at,
            jac,
            old_x,
            old_u,
        }
    }
}

thread_local! {
    /// The buffer [`Scratch`] is carved from, grown to the largest plant seen.
    static SCRATCH: std::cell::RefCell<Vec<f64>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `f` on `len` numbers of this thread's scratch buffer, or (for a call made while
/// the buffer is in use, e.g. a vector field that itself steps an `Rk4`) on fresh ones.
fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f64]) -> R) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut v) => {
            if v.len() < len {
                v.resize(len, 0.0);
            }
            f(&mut v[..len])
        }
        Err(_) => f(&mut vec![0.0; len]),
    })
}

impl<F: VectorField> Dynamics for Rk4<F> {
    fn nx(&self) -> usize {
        self.field.nx()
    }

    fn nu(&self) -> usize {
        self.field.nu()
    }

    fn step_length(&self) -> f64 {
        self.h
    }

    fn step(&self, x: &[f64], u: &[f64], next: &mut [f64]) {
        let (nx, nu) = (self.nx(), self.nu());
        let q = self.h / self.substeps as f64;
        with_scratch(Scratch::len(nx, nu), |buf| {
            let mut s = Scratch::carve(buf, nx, nu);
            s.at.copy_from_slice(x);
            for _ in 0..self.substeps {
                let at = std::mem::take(&mut s.at);
                self.substep(at, u, q, next, None, &mut s);
                at.copy_from_slice(next);
                s.at = at;
            }
        })
    }

    fn linearise(&self, x: &[f64], u: &[f64], next: &mut [f64], fx: &mut [f64], fu: &mut [f64]) {
        let (nx, nu) = (self.nx(), self.nu());
        let q = self.h / self.substeps as f64;
        with_scratch(Scratch::len(nx, nu), |buf| {
            let mut s = Scratch::carve(buf, nx, nu);
            s.at.copy_from_slice(x);
            for i in 0..self.substeps {
                let (at, jac) = (std::mem::take(&mut s.at), std::mem::take(&mut s.jac));
                self.substep(at, u, q, next, Some(&mut *jac), &mut s);
                at.copy_from_slice(next);
                let (jx, ju) = jac.split_at(nx * nx);
                if i == 0 {
                    fx.copy_from_slice(jx);
                    fu.copy_from_slice(ju);
                } else {
                    // F_x <- J_x F_x, F_u <- J_x F_u + J_u.
                    s.old_x.copy_from_slice(fx);
                    s.old_u.copy_from_slice(fu);
                    fx.fill(0.0);
                    for col in 0..nx {
                        matvec_add(&mut fx[col * nx..(col + 1) * nx], jx, &s.old_x[col * nx..(col + 1) * nx], 1.0);
                    }
                    fu.copy_from_slice(ju);
                    for col in 0..nu {
                        matvec_add(&mut fu[col * nx..(col + 1) * nx], jx, &s.old_u[col * nx..(col + 1) * nx], 1.0);
                    }
                }
                (s.at, s.jac) = (at, jac);
            }
        })
    }

    fn second_order(&self) -> bool {
        self.field.second_order()
    }

    /// Forward-over-reverse through the stages and substeps (the module docs): a forward
    /// sweep for the substeps' start points and tangents, then each substep's stages
    /// again, last substep first, with their reverse sweep and its tangent.
    fn second_derivative_product(&self, x: &[f64], u: &[f64], lambda: &[f64], dx: &[f64], du: &[f64], hx: &mut [f64], hu: &mut [f64]) {
        let (nx, nu, m) = (self.nx(), self.nu(), self.substeps);
        let q = self.h / m as f64;
        let stage_len = Stages::len(nx, nu);
        with_scratch(2 * m * nx + 6 * nx + stage_len, |buf| {
            let [xs, dxs, lam, dlam, xbar, dxbar, next, dnext, stage] = carve(buf, [m * nx, m * nx, nx, nx, nx, nx, nx, nx, stage_len]);
            let [y, dy, a, b, k, dk, kbar, dkbar, ybar, dybar] =
                carve(stage, [4 * nx, 4 * nx, 4 * nx * nx, 4 * nx * nu, nx, nx, nx, nx, nx, nx]);
            let mut s = Stages {
                y,
                dy,
                a,
                b,
                k,
                dk,
                kbar,
                dkbar,
                ybar,
                dybar,
            };
            s.k.fill(0.0);
            s.dk.fill(0.0);
            xs[..nx].copy_from_slice(x);
            dxs[..nx].copy_from_slice(dx);
            for j in 0..m - 1 {
                let (now, later) = xs.split_at_mut((j + 1) * nx);
                let (dnow, dlater) = dxs.split_at_mut((j + 1) * nx);
                self.substep_forward(
                    &now[j * nx..],
                    &dnow[j * nx..],
                    u,
                    du,
                    q,
                    &mut s,
                    &mut later[..nx],
                    &mut dlater[..nx],
                );
            }
            lam.copy_from_slice(lambda);
            dlam.fill(0.0);
            for j in (0..m).rev() {
                let (xj, dxj) = (&xs[j * nx..(j + 1) * nx], &dxs[j * nx..(j + 1) * nx]);
                self.substep_forward(xj, dxj, u, du, q, &mut s, next, dnext);
                self.substep_reverse(u, du, q, &mut s, lam, dlam, xbar, dxbar, hu);
                lam.copy_from_slice(xbar);
                dlam.copy_from_slice(dxbar);
            }
            hx.iter_mut().zip(dlam.iter()).for_each(|(h, d)| *h += d);
        })
    }
}

/// `max(m, d)`, NaN when either is (`f64::max` drops a NaN, which would hide a NaN
/// derivative from the checks below).
fn worse(m: f64, d: f64) -> f64 {
    if m.is_nan() || d.is_nan() {
        f64::NAN
    } else {
        m.max(d)
    }
}

/// The largest difference between [`Dynamics::second_derivative_product`] at `(x, u)`
/// with the adjoint `lambda` along each unit direction of `z = (x, u)` and the central
/// differences (step `delta` relative to `max(1, |z_i|)`) of the Jacobians' adjoint
/// product `F_z' lambda`, relative to `max(1, max |entry|)`: what a user checks
/// hand-written second derivatives with (NaN when the plant supplies none, or when an
/// entry is NaN).
pub fn second_derivative_error(dynamics: &dyn Dynamics, x: &[f64], u: &[f64], lambda: &[f64], delta: f64) -> f64 {
    if !dynamics.second_order() {
        return f64::NAN;
    }
    let (nx, nu) = (dynamics.nx(), dynamics.nu());
    let nz = nx + nu;
    let mut next = vec![0.0; nx];
    let (mut fx, mut fu) = (vec![0.0; nx * nx], vec![0.0; nx * nu]);
    // F_z' lambda at z, as one vector (x part, then u part).
    let mut adjoint = |z: &[f64], out: &mut [f64]| {
        dynamics.linearise(&z[..nx], &z[nx..], &mut next, &mut fx, &mut fu);
        out.fill(0.0);
        matvec_t_add(&mut out[..nx], &fx, lambda, 1.0);
        matvec_t_add(&mut out[nx..], &fu, lambda, 1.0);
    };
    let mut z: Vec<f64> = x.iter().chain(u).copied().collect();
    let (mut plus, mut minus) = (vec![0.0; nz], vec![0.0; nz]);
    let mut exact = vec![vec![0.0; nz]; nz];
    let mut dz = vec![0.0; nz];
    for (j, col) in exact.iter_mut().enumerate() {
        dz[j] = 1.0;
        let (hx, hu) = col.split_at_mut(nx);
        dynamics.second_derivative_product(x, u, lambda, &dz[..nx], &dz[nx..], hx, hu);
        dz[j] = 0.0;
    }
    let scale = exact.iter().flatten().fold(1.0_f64, |m, v| worse(m, v.abs()));
    let mut worst = 0.0_f64;
    for (j, col) in exact.iter().enumerate() {
        let h = delta * z[j].abs().max(1.0);
        let z0 = z[j];
        z[j] = z0 + h;
        adjoint(&z, &mut plus);
        z[j] = z0 - h;
        adjoint(&z, &mut minus);
        z[j] = z0;
        for i in 0..nz {
            let fd = (plus[i] - minus[i]) / (2.0 * h);
            worst = worse(worst, (fd - col[i]).abs() / scale);
        }
    }
    worst
}

/// The largest difference between the Jacobians `dynamics` returns at `(x, u)` and their
/// central differences (step `delta` relative to `max(1, |z_i|)`), relative to
/// `max(1, max |entry|)`: what a user checks a hand-written Jacobian with (NaN when a
/// Jacobian entry or a step is NaN).
pub fn jacobian_error(dynamics: &dyn Dynamics, x: &[f64], u: &[f64], delta: f64) -> f64 {
    let (nx, nu) = (dynamics.nx(), dynamics.nu());
    let mut next = vec![0.0; nx];
    let mut fx = vec![0.0; nx * nx];
    let mut fu = vec![0.0; nx * nu];
    dynamics.linearise(x, u, &mut next, &mut fx, &mut fu);
    let scale = fx.iter().chain(&fu).fold(1.0_f64, |m, v| worse(m, v.abs()));
    let (mut plus, mut minus) = (vec![0.0; nx], vec![0.0; nx]);
    let mut worst = 0.0_f64;
    let mut z: Vec<f64> = x.iter().chain(u).copied().collect();
    for j in 0..nx + nu {
        let h = delta * z[j].abs().max(1.0);
        let z0 = z[j];
        z[j] = z0 + h;
        dynamics.step(&z[..nx], &z[nx..], &mut plus);
        z[j] = z0 - h;
        dynamics.step(&z[..nx], &z[nx..], &mut minus);
        z[j] = z0;
        let exact = if j < nx {
            &fx[j * nx..(j + 1) * nx]
        } else {
            &fu[(j - nx) * nx..(j - nx + 1) * nx]
        };
        for i in 0..nx {
            let fd = (plus[i] - minus[i]) / (2.0 * h);
            worst = worse(worst, (fd - exact[i]).abs() / scale);
        }
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pendulum() -> crate::model::InvertedPendulum {
        crate::model::InvertedPendulum::new(9.81, 0.1, 1.0).unwrap()
    }

    /// An LTI vector field through Rk4 is (to the method's order) the zero-order hold.
    struct Linear(super::super::Continuous);

    impl VectorField for Linear {
        fn nx(&self) -> usize {
            self.0.a.nrows()
        }
        fn nu(&self) -> usize {
            self.0.b.ncols()
        }
        fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
            let a = ColMat::from_nalgebra(&self.0.a);
            let b = ColMat::from_nalgebra(&self.0.b);
            dx.fill(0.0);
            matvec_add(dx, &a.data, x, 1.0);
            matvec_add(dx, &b.data, u, 1.0);
        }
        fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
            self.derivative(x, u, dx);
            a.copy_from_slice(&ColMat::from_nalgebra(&self.0.a).data);
            b.copy_from_slice(&ColMat::from_nalgebra(&self.0.b).data);
        }
    }

    #[test]
    fn rk4_jacobians_match_central_differences() {
        for substeps in [1, 3] {
            let rk = Rk4::new(pendulum(), 0.05, substeps).unwrap();
            for (x, u) in [([0.3, -1.2], [0.7]), ([2.9, 4.0], [-3.0]), ([0.0, 0.0], [0.0])] {
                let err = jacobian_error(&rk, &x, &u, 1e-6);
                assert!(err < 1e-8, "substeps {substeps} at {x:?}: {err:e}");
            }
        }
    }

    /// A field whose second derivatives couple states and inputs in every block:
    /// `f = (x_1 u_0 - x_0, sin(x_0) x_1 + u_0^2 u_1 - x_1)`.
    struct Coupled;

    impl VectorField for Coupled {
        fn nx(&self) -> usize {
            2
        }
        fn nu(&self) -> usize {
            2
        }
        fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
            dx[0] = x[1] * u[0] - x[0];
            dx[1] = x[0].sin() * x[1] + u[0] * u[0] * u[1] - x[1];
        }
        fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
            self.derivative(x, u, dx);
            a.copy_from_slice(&[-1.0, x[0].cos() * x[1], u[0], x[0].sin() - 1.0]);
            b.copy_from_slice(&[x[1], 2.0 * u[0] * u[1], 0.0, u[0] * u[0]]);
        }
        fn second_order(&self) -> bool {
            true
        }
        fn second_derivative_product(&self, x: &[f64], u: &[f64], w: &[f64], dx: &[f64], du: &[f64], hx: &mut [f64], hu: &mut [f64]) {
            // f_0: d2/dx1du0 = 1. f_1: d2/dx0^2 = -sin(x0) x1, d2/dx0dx1 = cos(x0),
            // d2/du0^2 = 2 u1, d2/du0du1 = 2 u0.
            hx[1] += w[0] * du[0];
            hu[0] += w[0] * dx[1];
            hx[0] += w[1] * (-x[0].sin() * x[1] * dx[0] + x[0].cos() * dx[1]);
            hx[1] += w[1] * x[0].cos() * dx[0];
            hu[0] += w[1] * (2.0 * u[1] * du[0] + 2.0 * u[0] * du[1]);
            hu[1] += w[1] * 2.0 * u[0] * du[0];
        }
    }

    #[test]
    fn rk4_second_derivatives_match_central_differences_of_its_jacobians() {
        for substeps in [1, 2, 5] {
            let rk = Rk4::new(pendulum(), 0.05, substeps).unwrap();
            // This thread's scratch buffer may hold anything (a NaN of a diverged step, of
            // a failed user callback): the products must not read it.
            with_scratch(4096, |b| b.fill(f64::NAN));
            for (x, u, lam) in [([0.3, -1.2], [0.7], [1.5, -0.4]), ([2.9, 4.0], [-3.0], [-0.2, 2.0])] {
                let err = second_derivative_error(&rk, &x, &u, &lam, 1e-5);
                assert!(err < 1e-8, "pendulum, substeps {substeps} at {x:?}: {err:e}");
            }
            let rk = Rk4::new(Coupled, 0.1, substeps).unwrap();
            assert!(jacobian_error(&rk, &[0.4, -0.9], &[0.6, 1.3], 1e-6) < 1e-8);
            for (x, u, lam) in [([0.4, -0.9], [0.6, 1.3], [0.8, -1.1]), ([-1.3, 0.2], [-0.5, 0.1], [-2.0, 0.3])] {
                let err = second_derivative_error(&rk, &x, &u, &lam, 1e-5);
                assert!(err < 1e-8, "coupled field, substeps {substeps} at {x:?}: {err:e}");
            }
        }
        // A wrong second derivative is seen: the pendulum's without its sine term.
        struct Wrong(crate::model::InvertedPendulum);
        impl VectorField for Wrong {
            fn nx(&self) -> usize {
                2
            }
            fn nu(&self) -> usize {
                1
            }
            fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
                self.0.derivative(x, u, dx)
            }
            fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
                self.0.jacobians(x, u, dx, a, b)
            }
            fn second_order(&self) -> bool {
                true
            }
        }
        let rk = Rk4::new(Wrong(pendulum()), 0.05, 2).unwrap();
        let err = second_derivative_error(&rk, &[0.9, 0.1], &[0.0], &[1.0, 1.0], 1e-5);
        assert!(err > 1e-4, "{err:e}");
        // A plant without second derivatives says so; the LTI plant's are zero.
        let plain = Rk4::new(
            Linear(
                crate::model::Team::identical(2, 1, 1.0, 0.8, 2.0, crate::model::Variant::Paper)
                    .continuous()
                    .unwrap(),
            ),
            0.1,
            1,
        )
        .unwrap();
        assert!(!plain.second_order());
        assert!(second_derivative_error(&plain, &[0.0; 12], &[0.0; 4], &[1.0; 12], 1e-5).is_nan());
        let zoh = crate::model::zoh(&plain.field().0, 0.1);
        assert_eq!(second_derivative_error(&zoh, &[0.1; 12], &[0.2; 4], &[1.0; 12], 1e-5), 0.0);
    }

    #[test]
    fn the_step_and_the_linearisation_agree() {
        let rk = Rk4::new(pendulum(), 0.05, 2).unwrap();
        let (x, u) = ([1.1, 0.4], [0.2]);
        let (mut a, mut b) = (vec![0.0; 2], vec![0.0; 2]);
        let (mut fx, mut fu) = (vec![0.0; 4], vec![0.0; 2]);
        rk.step(&x, &u, &mut a);
        rk.linearise(&x, &u, &mut b, &mut fx, &mut fu);
        assert_eq!(a, b);
    }

    #[test]
    fn rk4_of_an_lti_field_approaches_the_zero_order_hold_at_fourth_order() {
        let team = crate::model::Team::identical(2, 1, 1.0, 0.8, 2.0, crate::model::Variant::Paper);
        let c = team.continuous().unwrap();
        let zoh = crate::model::zoh(&c, 0.1);
        let (nx, nu) = (c.a.nrows(), c.b.ncols());
        let x: Vec<f64> = (0..nx).map(|i| 0.3 * i as f64 - 0.4).collect();
        let u: Vec<f64> = (0..nu).map(|i| 0.5 - 0.2 * i as f64).collect();
        let mut exact = vec![0.0; nx];
        zoh.step(&x, &u, &mut exact);
        let err = |s: usize| {
            let rk = Rk4::new(Linear(c.clone()), 0.1, s).unwrap();
            let mut next = vec![0.0; nx];
            rk.step(&x, &u, &mut next);
            next.iter().zip(&exact).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
        };
        let (e1, e2) = (err(1), err(2));
        assert!(e1 > 0.0 && e1 < 1e-5, "{e1:e}");
        // Halving the substep divides the error by about 2^4.
        assert!((10.0..25.0).contains(&(e1 / e2)), "{e1:e} / {e2:e}");
        // The discrete plant's own linearisation is itself.
        let lin = zoh.linearised(&x, &u);
        assert_eq!(lin.ad.data, zoh.ad.data);
        assert_eq!(lin.bd.data, zoh.bd.data);
        assert!(jacobian_error(&zoh, &x, &u, 1e-6) < 1e-9);
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let e = Rk4::new(pendulum(), 0.0, 1).unwrap_err().to_string();
        assert!(e.contains("Rk4") && e.contains("h"), "{e}");
        let e = Rk4::new(pendulum(), 0.1, 0).unwrap_err().to_string();
        assert!(e.contains("substeps"), "{e}");
    }
}
