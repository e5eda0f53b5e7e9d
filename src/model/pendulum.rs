//! An inverted pendulum driven by a torque, the smallest nonlinear plant: written only
//! through the public [`VectorField`] interface, to show the path a user's plant takes
//! (as [`crate::cost::EdgeLengthPenalty`] does for cost terms).
//!
//! With `theta` the angle from the upright position and `omega = dtheta/dt`:
//!
//! ```text
//! dtheta/dt = omega
//! domega/dt = (g / l) sin(theta) - c omega + u / I
//! ```
//!
//! Upright (`theta = 0`, `u = 0`) is an unstable equilibrium; its linearisation `A =
//! [0 1; g/l -c]`, `B = [0; 1/I]` is `problems/pendulum.toml`'s `[plant]`.

use super::VectorField;
use crate::error::{Error, Result};

/// The inverted pendulum of the module docs (`x = (theta, omega)`, `u` the torque).
#[derive(Clone, Debug, PartialEq)]
pub struct InvertedPendulum {
    gravity_over_length: f64,
    damping: f64,
    inertia: f64,
}

/// Source name of [`InvertedPendulum::new`]'s errors.
const SOURCE: &str = "InvertedPendulum";

impl InvertedPendulum {
    /// `g / l` (> 0, 1/s^2), the damping `c` (>= 0, 1/s) and the inertia `I = m l^2` (> 0).
    pub fn new(gravity_over_length: f64, damping: f64, inertia: f64) -> Result<Self> {
        Error::positive(SOURCE, "gravity_over_length", gravity_over_length)?;
        Error::positive(SOURCE, "inertia", inertia)?;
        if !(damping.is_finite() && damping >= 0.0) {
            return Err(Error::invalid(
                SOURCE,
                "damping",
                format!("expected a finite number >= 0, found {damping}"),
            ));
        }
        Ok(InvertedPendulum {
            gravity_over_length,
            damping,
            inertia,
        })
    }
}

impl VectorField for InvertedPendulum {
    fn nx(&self) -> usize {
        2
    }

    fn nu(&self) -> usize {
        1
    }

    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        dx[0] = x[1];
        dx[1] = self.gravity_over_length * x[0].sin() - self.damping * x[1] + u[0] / self.inertia;
    }

    fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
        self.derivative(x, u, dx);
        // Column-major [0 1; (g/l) cos(theta) -c] and [0; 1/I].
        a.copy_from_slice(&[0.0, self.gravity_over_length * x[0].cos(), 1.0, -self.damping]);
        b.copy_from_slice(&[0.0, 1.0 / self.inertia]);
    }

    fn second_order(&self) -> bool {
        true
    }

    /// The one nonzero second derivative is `d^2 f_2 / dtheta^2 = -(g/l) sin(theta)`.
    fn second_derivative_product(&self, x: &[f64], _u: &[f64], w: &[f64], dx: &[f64], _du: &[f64], hx: &mut [f64], _hu: &mut [f64]) {
        hx[0] -= w[1] * self.gravity_over_length * x[0].sin() * dx[0];
    }
}
