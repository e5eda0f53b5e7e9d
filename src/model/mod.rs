//! Plants: the robot team's LTI model (paper eqs. 1-7, spec §1), the zero-order-hold
//! discretisation of any continuous plant, closed-loop eigenvalue facts and Lyapunov
//! equations; the plant interface [`Dynamics`] (one sampled step and its Jacobians)
//! that a nonlinear plant implements, with the fixed-step integrator [`Rk4`].
//!
//! State of robot i: `x_i = [xi_d_i; xi_i; dxi_i]` (3n), input `u_i = [dxi_d_i; f_d_i]`
//! (2n), stacked robot by robot.

mod closed_loop;
mod dynamics;
mod expression;
mod formation;
mod lyapunov;
mod pendulum;
mod riccati;
mod structure;
mod zoh;

pub use closed_loop::{spectral_abscissa, ClosedLoop, Stability, MARGINAL};
pub use dynamics::{jacobian_error, second_derivative_error, Dynamics, Rk4, VectorField};
pub use expression::Expressions;
pub use formation::{centroid, Formation, StateLayout};
pub use lyapunov::{Schur, SchurAlgorithm, FAER_ORDER};
pub use pendulum::InvertedPendulum;
pub use riccati::{care, dare};
pub use structure::{PlantStructure, RANK_TOLERANCE};
pub use zoh::{zoh, Discrete};

use crate::error::{Error, Result};
use nalgebra::DMatrix;

/// Which reading of eqs. (4)-(6) to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// The model as printed: `-(1/N) Mi^-1 Di` in A_ii, `-Mi^-1` on the force in B_ii.
    #[default]
    Paper,
    /// Derived from (1)+(2): `-Mi^-1 Di` in A_ii, `+Mi^-1` on the force, and the
    /// stiffness block of A_ii as `Mi^-1 Ro Gi_pinv Gi Rw Ki` (equal to the printed one
    /// for the default grasp).
    Derived,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Variant::Paper => "paper",
            Variant::Derived => "derived",
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "paper" => Ok(Variant::Paper),
            "derived" => Ok(Variant::Derived),
            other => Err(format!("expected `paper` or `derived`, found `{other}`")),
        }
    }
}

/// One robot's impedance parameters and grasp block (all n x n).
#[derive(Clone, Debug, PartialEq)]
pub struct Robot {
    pub mass: DMatrix<f64>,
    pub damping: DMatrix<f64>,
    pub stiffness: DMatrix<f64>,
    pub grasp: DMatrix<f64>,
}

impl Robot {
    /// `M = m I`, `D = d I`, `K = k I`, `G_i = I`.
    pub fn isotropic(n: usize, m: f64, d: f64, k: f64) -> Self {
        Robot {
            mass: DMatrix::identity(n, n) * m,
            damping: DMatrix::identity(n, n) * d,
            stiffness: DMatrix::identity(n, n) * k,
            grasp: DMatrix::identity(n, n),
        }
    }
}

/// A team of N robots in R^n holding one object.
#[derive(Clone, Debug, PartialEq)]
pub struct Team {
    pub dim: usize,
    pub robots: Vec<Robot>,
    /// `Ro` of eqs. (2)/(5).
    pub rotation_object: DMatrix<f64>,
    /// `Rw` of eqs. (2)/(5).
    pub rotation_world: DMatrix<f64>,
    pub variant: Variant,
}

/// Continuous-time model `dx/dt = A x + B u`.
#[derive(Clone, Debug)]
pub struct Continuous {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
}

impl Team {
    /// N identical isotropic robots with the default grasp and rotations.
    pub fn identical(count: usize, dim: usize, m: f64, d: f64, k: f64, variant: Variant) -> Self {
        Team {
            dim,
            robots: vec![Robot::isotropic(dim, m, d, k); count],
            rotation_object: DMatrix::identity(dim, dim),
            rotation_world: DMatrix::identity(dim, dim),
            variant,
        }
    }

    /// State and input layout.
    pub fn layout(&self) -> StateLayout {
        StateLayout {
            robots: self.robots.len(),
            dim: self.dim,
        }
    }

    /// Checks shapes and definiteness; `source` names the file for messages.
    pub fn validate(&self, source: &str) -> Result<()> {
        let n = self.dim;
        if !(1..=3).contains(&n) {
            return Err(Error::invalid(source, "model.dim", format!("expected 1, 2 or 3, found {n}")));
        }
        if self.robots.len() < 2 {
            return Err(Error::invalid(
                source,
                "model.robots",
                format!("expected at least 2 robots, found {}", self.robots.len()),
            ));
        }
        for (i, r) in self.robots.iter().enumerate() {
            for (name, m, definite) in [
                ("mass", &r.mass, true),
                ("damping", &r.damping, false),
                ("stiffness", &r.stiffness, false),
            ] {
                let field = format!("model.robot[{i}].{name}");
                check_square(source, &field, m, n)?;
                let sym = (m - m.transpose()).abs().max();
                if sym > 1e-12 * m.abs().max().max(1.0) {
                    return Err(Error::invalid(source, &field, "expected a symmetric matrix"));
                }
                let smallest = nalgebra::SymmetricEigen::new(m.clone()).eigenvalues.min();
                if smallest < 0.0 || (definite && smallest <= 0.0) {
                    return Err(Error::invalid(
                        source,
                        &field,
                        format!(
                            "expected a positive {}definite matrix, smallest eigenvalue is {smallest:e}",
                            if definite { "" } else { "semi-" }
                        ),
                    ));
                }
            }
            check_square(source, &format!("model.robot[{i}].grasp"), &r.grasp, n)?;
        }
        for (name, r) in [
            ("model.rotation_object", &self.rotation_object),
            ("model.rotation_world", &self.rotation_world),
        ] {
            check_square(source, name, r, n)?;
            let dev = (r.transpose() * r - DMatrix::<f64>::identity(n, n)).abs().max();
            if dev > 1e-9 {
                return Err(Error::invalid(
                    source,
                    name,
                    format!("expected an orthonormal matrix, |R^T R - I| = {dev:e}"),
                ));
            }
        }
        let g = self.grasp_matrix();
        if (&g * g.transpose()).try_inverse().is_none() {
            return Err(Error::invalid(
                source,
                "model.grasp",
                "expected a grasp matrix G with G G^T invertible",
            ));
        }
        Ok(())
    }

    /// `G = [G_1 ... G_N]` (n x nN).
    pub fn grasp_matrix(&self) -> DMatrix<f64> {
        let n = self.dim;
        let mut g = DMatrix::zeros(n, n * self.robots.len());
        for (i, r) in self.robots.iter().enumerate() {
            g.view_mut((0, i * n), (n, n)).copy_from(&r.grasp);
        }
        g
    }

    /// Builds A and B (spec §1). Call [`Team::validate`] first: singular mass matrices
    /// or grasps are reported there, here they would be an error.
    pub fn continuous(&self) -> Result<Continuous> {
        let n = self.dim;
        let layout = self.layout();
        let (nx, nu) = (layout.nx(), layout.nu());
        let nn = self.robots.len() as f64;
        let (minv, g_pinv) = self.inverses()?;
        let (u, v) = self.coupling_from(&minv, &g_pinv);
        let eye = DMatrix::<f64>::identity(n, n);
        // A_ij = U_i V_j' for j != i; the diagonal blocks are overwritten below.
        let mut a = &u * v.transpose();
        let mut b = DMatrix::zeros(nx, nu);
        for (i, r) in self.robots.iter().enumerate() {
            let (row, ucol) = (i * 3 * n, i * 2 * n);
            let mi = &minv[i];
            // A_ii
            a.view_mut((row, row), (3 * n, 3 * n)).fill(0.0);
            a.view_mut((row + n, row + 2 * n), (n, n)).copy_from(&eye);
            let gi_pinv = g_pinv.view((i * n, 0), (n, n)).into_owned();
            let (stiff, damp) = match self.variant {
                Variant::Paper => (mi * &r.stiffness / nn, -(mi * &r.damping) / nn),
                Variant::Derived => (
                    mi * &self.rotation_object * &gi_pinv * &r.grasp * &self.rotation_world * &r.stiffness,
                    -(mi * &r.damping),
                ),
            };
            a.view_mut((row + 2 * n, row), (n, n)).copy_from(&stiff);
            a.view_mut((row + 2 * n, row + n), (n, n)).copy_from(&(-&stiff));
            a.view_mut((row + 2 * n, row + 2 * n), (n, n)).copy_from(&damp);
            // B_ii
            b.view_mut((row, ucol), (n, n)).copy_from(&eye);
            b.view_mut((row + 2 * n, ucol), (n, n)).copy_from(&(mi * &r.damping));
            let force = match self.variant {
                Variant::Paper => -mi,
                Variant::Derived => mi.clone(),
            };
            b.view_mut((row + 2 * n, ucol + n), (n, n)).copy_from(&force);
        }
        Ok(Continuous { a, b })
    }

    /// `Mi^-1` per robot and `G_pinv = G' (G G')^-1` (`nN x n`).
    fn inverses(&self) -> Result<(Vec<DMatrix<f64>>, DMatrix<f64>)> {
        let g = self.grasp_matrix();
        let ggt_inv = (&g * g.transpose())
            .try_inverse()
            .ok_or_else(|| Error::invalid("model", "model.grasp", "G G^T is singular"))?;
        let minv = self
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| {
                r.mass
                    .clone()
                    .try_inverse()
                    .ok_or_else(|| Error::invalid("model", format!("model.robot[{i}].mass"), "matrix is singular"))
            })
            .collect::<Result<_>>()?;
        Ok((minv, g.transpose() * ggt_inv))
    }

    /// The rank-n coupling through the object: `U`, `V` (`nx x n`) with `A_ij = U_i V_j'`
    /// for every `j != i` (eq. 5): `U_i` is `Mi^-1 Ro Gi_pinv` in robot i's velocity rows,
    /// `V_j' = Gj Rw Kj [I, -I, 0]`.
    pub fn coupling(&self) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
        let (minv, g_pinv) = self.inverses()?;
        Ok(self.coupling_from(&minv, &g_pinv))
    }

    /// [`Team::coupling`] from the mass inverses and `G_pinv` of [`Team::inverses`].
    fn coupling_from(&self, minv: &[DMatrix<f64>], g_pinv: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.dim;
        let nx = self.layout().nx();
        let mut u = DMatrix::zeros(nx, n);
        let mut v = DMatrix::zeros(nx, n);
        for (i, r) in self.robots.iter().enumerate() {
            let row = i * 3 * n;
            let gi_pinv = g_pinv.view((i * n, 0), (n, n));
            u.view_mut((row + 2 * n, 0), (n, n))
                .copy_from(&(&minv[i] * &self.rotation_object * gi_pinv));
            let vt = (&r.grasp * &self.rotation_world * &r.stiffness).transpose();
            v.view_mut((row, 0), (n, n)).copy_from(&vt);
            v.view_mut((row + n, 0), (n, n)).copy_from(&(-vt));
        }
        (u, v)
    }
}

fn check_square(source: &str, field: &str, m: &DMatrix<f64>, n: usize) -> Result<()> {
    if m.nrows() != n || m.ncols() != n {
        return Err(Error::invalid(
            source,
            field,
            format!("expected a {n}x{n} matrix, found {}x{}", m.nrows(), m.ncols()),
        ));
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(Error::invalid(source, field, "expected finite numbers, found NaN or infinity"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_team(variant: Variant) -> Team {
        Team::identical(3, 3, 1.0, 2.0 * 3f64.sqrt(), 3.0, variant)
    }

    #[test]
    fn paper_blocks_are_as_printed() {
        let m = paper_team(Variant::Paper).continuous().unwrap();
        assert_eq!(m.a.shape(), (27, 27));
        assert_eq!(m.b.shape(), (27, 18));
        // robot 0, third block row: (1/3) K, -(1/3) K, -(1/3) D
        assert!((m.a[(6, 0)] - 1.0).abs() < 1e-15);
        assert!((m.a[(6, 3)] + 1.0).abs() < 1e-15);
        assert!((m.a[(6, 6)] + 2.0 * 3f64.sqrt() / 3.0).abs() < 1e-15);
        assert_eq!(m.a[(3, 6)], 1.0);
        // A_01 = M^-1 (I/3) [K, -K, 0] in the third block row
        assert!((m.a[(6, 9)] - 1.0).abs() < 1e-15);
        assert!((m.a[(6, 12)] + 1.0).abs() < 1e-15);
        assert_eq!(m.a[(6, 15)], 0.0);
        assert_eq!(m.a[(6, 1)], 0.0);
        // B_00
        assert_eq!(m.b[(0, 0)], 1.0);
        assert!((m.b[(6, 0)] - 2.0 * 3f64.sqrt()).abs() < 1e-15);
        assert_eq!(m.b[(6, 3)], -1.0);
        assert_eq!(m.b[(6, 6)], 0.0);
    }

    #[test]
    fn derived_variant_differs_only_where_the_spec_says() {
        let p = paper_team(Variant::Paper).continuous().unwrap();
        let d = paper_team(Variant::Derived).continuous().unwrap();
        let diff_a: Vec<(usize, usize)> = (0..27)
            .flat_map(|i| (0..27).map(move |j| (i, j)))
            .filter(|&(i, j)| (p.a[(i, j)] - d.a[(i, j)]).abs() > 1e-14)
            .collect();
        assert!(diff_a.iter().all(|&(i, j)| i / 9 == j / 9 && i % 9 >= 6 && j % 9 >= 6 && i == j));
        assert_eq!(diff_a.len(), 9);
        assert!((d.a[(6, 6)] + 2.0 * 3f64.sqrt()).abs() < 1e-14);
        assert_eq!(d.b[(6, 3)], 1.0);
    }

    #[test]
    fn goal_states_are_equilibria() {
        let team = paper_team(Variant::Paper);
        let m = team.continuous().unwrap();
        let layout = team.layout();
        let xe = layout.rest_state(&[vec![0.0, 2.0, 0.0], vec![0.0, 3.0, 0.0], vec![0.8, 2.5, 0.1]]);
        let ax = &m.a * nalgebra::DVector::from_vec(xe);
        assert!(ax.amax() < 1e-14);
    }

    #[test]
    fn validation_names_the_field() {
        let mut team = paper_team(Variant::Paper);
        team.robots[1].mass[(0, 0)] = -1.0;
        let err = team.validate("x.toml").unwrap_err().to_string();
        assert!(err.contains("x.toml") && err.contains("model.robot[1].mass"), "{err}");
        let mut team = paper_team(Variant::Paper);
        team.rotation_world[(0, 1)] = 0.5;
        assert!(team.validate("x.toml").unwrap_err().to_string().contains("rotation_world"));
    }
}
