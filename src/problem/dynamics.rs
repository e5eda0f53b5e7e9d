//! `[dynamics]`: a nonlinear plant `dx/dt = f(x, u)` written as formulas
//! ([`Expressions`]), stepped on the problem's grid by [`Rk4`] with the input held.
//!
//! The problem's LTI plant is then the linearisation at the equilibrium, `A = f_x(x_e,
//! u_e)`, `B = f_u(x_e, u_e)`, in the deviations `x - x_e`, `u - u_e` every rollout
//! works in: it gives the warm starts (`lqr`), the closed-loop eigenvalues a design
//! reports (the local stability of the equilibrium under the gain) and
//! [`Problem::linearised`]; every cost is evaluated through the nonlinear plant.

use super::schema::DynamicsSection;
use super::values::{self, Ctx};
use super::{Plant, MAX_STATES};
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::model::{Continuous, Dynamics, Expressions, Rk4, VectorField};
use std::sync::Arc;

/// Most RK4 substeps per grid step a file may ask for.
pub const MAX_SUBSTEPS: usize = 1000;

/// A problem's nonlinear plant: its formulas and RK4 substeps per grid step.
#[derive(Clone, Debug)]
pub struct NonlinearPlant {
    pub field: Expressions,
    pub substeps: usize,
    /// The section as written, normalised (states, inputs, formulas, parameters,
    /// substeps): what identifies the plant in [`super::Problem::fingerprint`].
    pub text: String,
}

impl NonlinearPlant {
    /// The plant sampled on grid steps of `h`: [`Rk4`] of the field.
    pub fn sampled(&self, h: f64) -> Result<Arc<dyn Dynamics>> {
        Ok(Arc::new(Rk4::new(self.field.clone(), h, self.substeps)?))
    }
}

/// What a `[dynamics]` section gives: the nonlinear plant, its linearisation at the
/// equilibrium, the output map and the equilibrium `x_e`, `u_e`.
pub(crate) type PlantParts = (NonlinearPlant, Plant, Option<ColMat>, Vec<f64>, Vec<f64>);

/// The section's [`PlantParts`] (the equilibrium checked: `f(x_e, u_e) = 0`).
pub(crate) fn plant_of(d: &DynamicsSection, ctx: Ctx<'_>) -> Result<PlantParts> {
    let mut parameters = Vec::with_capacity(d.parameters.len());
    for (name, v) in &d.parameters {
        let field = format!("dynamics.parameters.{name}");
        match values::number(v) {
            Some(x) => parameters.push((name.clone(), x)),
            None => return Err(ctx.bad(&field, format!("expected a number, found {v}"))),
        }
    }
    let (nx, nu) = (d.states.len(), d.inputs.len());
    if nx > MAX_STATES {
        return Err(ctx.bad("dynamics.states", format!("expected at most {MAX_STATES} states, found {nx}")));
    }
    let field = Expressions::new(&d.states, &d.inputs, &parameters, &d.f).map_err(|e| match e {
        Error::Invalid { field, message, .. } => ctx.bad(&format!("dynamics.{field}"), message),
        other => other,
    })?;
    let substeps = match &d.substeps {
        None => 1,
        Some(toml::Value::Integer(s)) if (1..=MAX_SUBSTEPS as i64).contains(s) => *s as usize,
        Some(v) => {
            return Err(ctx.bad(
                "dynamics.substeps",
                format!("expected a whole number of RK4 substeps per grid step, 1 to {MAX_SUBSTEPS}, found {v}"),
            ))
        }
    };
    let output = super::lti::output_of(d.c.as_ref(), nx, "dynamics.c", ctx)?;
    let x_e = match &d.x_e {
        Some(v) => values::vector(ctx, v, "dynamics.x_e", nx)?,
        None => vec![0.0; nx],
    };
    let u_e = match &d.u_e {
        Some(v) => values::vector(ctx, v, "dynamics.u_e", nu)?,
        None => vec![0.0; nu],
    };
    let (mut f, mut a, mut b) = (vec![0.0; nx], vec![0.0; nx * nx], vec![0.0; nx * nu]);
    field.jacobians(&x_e, &u_e, &mut f, &mut a, &mut b);
    if let Some(i) = a.iter().chain(&b).position(|v| !v.is_finite()) {
        let (wrt, row) = if i < nx * nx {
            (d.states[i / nx].as_str(), i % nx)
        } else {
            (d.inputs[(i - nx * nx) / nx].as_str(), (i - nx * nx) % nx)
        };
        return Err(ctx.bad(
            &format!("dynamics.f[{row}]"),
            format!("its derivative in `{wrt}` at the equilibrium (x_e, u_e) is not finite; expected f to be differentiable there"),
        ));
    }
    // The LTI test's scale: |A| |x_e| + |B| |u_e|, at least 1.
    let mut scale = 1.0f64;
    for i in 0..nx {
        let s: f64 =
            (0..nx).map(|j| (a[i + nx * j] * x_e[j]).abs()).sum::<f64>() + (0..nu).map(|j| (b[i + nx * j] * u_e[j]).abs()).sum::<f64>();
        scale = scale.max(s);
    }
    let worst = f.iter().fold(0.0f64, |m, v| if v.is_nan() { f64::NAN } else { m.max(v.abs()) });
    if !(worst <= super::lti::EQUILIBRIUM_TOLERANCE * scale) {
        return Err(ctx.bad(
            "dynamics.x_e",
            format!(
                "(x_e, u_e) is not an equilibrium: expected f(x_e, u_e) = 0, found |f|_inf = {worst:e} (relative {:.3e})",
                worst / scale
            ),
        ));
    }
    let linearisation = Plant::Continuous(Continuous {
        a: nalgebra::DMatrix::from_column_slice(nx, nx, &a),
        b: nalgebra::DMatrix::from_column_slice(nx, nu, &b),
    });
    let text = format!(
        "states {:?} inputs {:?} f {:?} parameters {:?} substeps {substeps}",
        d.states,
        d.inputs,
        d.f.iter().map(|s| s.trim()).collect::<Vec<_>>(),
        parameters
    );
    Ok((NonlinearPlant { field, substeps, text }, linearisation, output, x_e, u_e))
}
