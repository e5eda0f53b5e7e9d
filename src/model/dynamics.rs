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

use super::Discrete;
use crate::error::{Error, Result};
use crate::linalg::{matvec_add, ColMat};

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
}

/// The largest difference between the Jacobians `dynamics` returns at `(x, u)` and their
/// central differences (step `delta` relative to `max(1, |z_i|)`), relative to
/// `max(1, max |entry|)`: what a user checks a hand-written Jacobian with.
pub fn jacobian_error(dynamics: &dyn Dynamics, x: &[f64], u: &[f64], delta: f64) -> f64 {
    let (nx, nu) = (dynamics.nx(), dynamics.nu());
    let mut next = vec![0.0; nx];
    let mut fx = vec![0.0; nx * nx];
    let mut fu = vec![0.0; nx * nu];
    dynamics.linearise(x, u, &mut next, &mut fx, &mut fu);
    let scale = fx.iter().chain(&fu).fold(1.0_f64, |m, v| m.max(v.abs()));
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
            worst = worst.max((fd - exact[i]).abs() / scale);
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
