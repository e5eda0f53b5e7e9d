//! Stability facts of a static gain: where the closed-loop eigenvalues are.
//!
//! A finite-horizon optimum need not stabilise (paper remark 1), so every designed gain
//! is reported with the spectral abscissa of `A - B K` (continuous time, stable when
//! < 0) and the spectral radius of `Ad - Bd K` (sampled, stable when < 1). When the
//! starts and the goal all lie in a subspace of coordinates (e.g. the plane z = 0 of a
//! three-dimensional model), the other coordinates are never excited, their gain
//! entries receive zero gradient and their modes keep the open-loop eigenvalue 0 of the
//! desired-position integrators; so the same numbers are also given for the excited
//! subsystem, with the size of its coupling to the rest (zero when it is invariant).

use super::{Continuous, Discrete};
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use faer::Mat;

/// Eigenvalue facts of one closed loop.
#[derive(Clone, Debug, PartialEq)]
pub struct ClosedLoop {
    /// `max Re(eig(A - B K))`.
    pub abscissa: f64,
    /// `max |eig(Ad - Bd K)|`.
    pub radius: f64,
    /// The same over the excited states only.
    pub abscissa_excited: f64,
    pub radius_excited: f64,
    /// Largest |entry| of `A - B K` between excited and other states (either direction).
    pub coupling: f64,
    /// The excited state indices.
    pub excited: Vec<usize>,
}

/// Real parts within this of 0 count as marginal: such a mode changes by less than
/// 1e-6 T relative over a horizon T (4e-5 over the paper's 40 s), far below anything the
/// cost can see, and eigenvalue round-off of these 27 x 27 matrices is ~1e-13.
pub const MARGINAL: f64 = 1e-6;

/// Stability class of the excited closed loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stability {
    Stable,
    Marginal,
    Unstable,
}

impl Stability {
    /// The class of a spectral abscissa (see [`MARGINAL`]).
    pub fn of(abscissa: f64) -> Stability {
        if abscissa > MARGINAL {
            Stability::Unstable
        } else if abscissa >= -MARGINAL {
            Stability::Marginal
        } else {
            Stability::Stable
        }
    }
}

impl ClosedLoop {
    /// Class of `abscissa_excited` (see [`MARGINAL`]).
    pub fn stability(&self) -> Stability {
        Stability::of(self.abscissa_excited)
    }

    /// Computes the facts of the state gain `u = -K x` on the continuous model (when
    /// there is one) and the sampled one. A plant given in discrete time has no
    /// continuous loop: its abscissa is the equivalent `ln(radius) / h` (what the
    /// continuous abscissa would be for `Ad = exp(A h)`), and the coupling is read off
    /// `Ad - Bd K`.
    pub fn of(model: Option<&Continuous>, plant: &Discrete, gain: &ColMat, excited: &[usize]) -> Result<Self> {
        let (nx, nu) = (plant.ad.rows, plant.bd.cols);
        if gain.rows != nu || gain.cols != nx {
            return Err(Error::shape("gain", format!("{nu}x{nx}"), format!("{}x{}", gain.rows, gain.cols)));
        }
        let k = gain.to_nalgebra();
        let disc = plant.ad.to_nalgebra() - plant.bd.to_nalgebra() * &k;
        let cont = match model {
            Some(m) => &m.a - &m.b * &k,
            None => disc.clone(),
        };
        let inside: Vec<bool> = (0..nx).map(|i| excited.contains(&i)).collect();
        let mut coupling = 0.0f64;
        for i in 0..nx {
            for j in 0..nx {
                if inside[i] != inside[j] {
                    coupling = coupling.max(cont[(i, j)].abs());
                }
            }
        }
        let sub = |m: &nalgebra::DMatrix<f64>| Mat::from_fn(excited.len(), excited.len(), |i, j| m[(excited[i], excited[j])]);
        let full = |m: &nalgebra::DMatrix<f64>| Mat::from_fn(nx, nx, |i, j| m[(i, j)]);
        let (radius_full, radius_sub) = (radius(&full(&disc))?, radius(&sub(&disc))?);
        let equivalent = |r: f64| if r > 0.0 { r.ln() / plant.step } else { f64::NEG_INFINITY };
        let (abscissa_full, abscissa_sub) = match model {
            Some(_) => (abscissa(&full(&cont))?, abscissa(&sub(&cont))?),
            None => (
                equivalent(radius_full),
                if excited.is_empty() {
                    f64::NEG_INFINITY
                } else {
                    equivalent(radius_sub)
                },
            ),
        };
        Ok(ClosedLoop {
            abscissa: abscissa_full,
            radius: radius_full,
            abscissa_excited: abscissa_sub,
            radius_excited: radius_sub,
            coupling,
            excited: excited.to_vec(),
        })
    }
}

fn eigenvalues(m: &Mat<f64>) -> Result<Vec<faer::c64>> {
    if m.nrows() == 0 {
        return Ok(Vec::new());
    }
    m.eigenvalues()
        .map_err(|e| Error::Solver(format!("closed-loop eigenvalues did not converge: {e:?}")))
}

/// The spectral abscissa `max Re eig(m)` (faer's eigenvalues: no Schur vectors, so
/// cheaper than [`crate::model::Schur`] where only stability is asked).
pub fn spectral_abscissa(m: &nalgebra::DMatrix<f64>) -> Result<f64> {
    if m.iter().any(|v| !v.is_finite()) {
        return Ok(f64::INFINITY);
    }
    abscissa(&Mat::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)]))
}

fn abscissa(m: &Mat<f64>) -> Result<f64> {
    Ok(eigenvalues(m)?.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max))
}

fn radius(m: &Mat<f64>) -> Result<f64> {
    Ok(eigenvalues(m)?.iter().map(|z| z.norm()).fold(0.0, f64::max))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::zoh;
    use nalgebra::DMatrix;

    #[test]
    fn eigenvalues_of_a_known_loop() {
        // Double integrator x'' = u with u = -(k1 x + k2 x'): poles at -1, -2 for k = (2, 3).
        let model = Continuous {
            a: DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]),
            b: DMatrix::from_row_slice(2, 1, &[0.0, 1.0]),
        };
        let plant = zoh(&model, 0.1);
        let k = ColMat::from_fn(1, 2, |_, j| [2.0, 3.0][j]);
        let cl = ClosedLoop::of(Some(&model), &plant, &k, &[0, 1]).unwrap();
        assert!((cl.abscissa + 1.0).abs() < 1e-12, "{}", cl.abscissa);
        // The sampled loop is not exp of the continuous one (the input is held), but it is stable.
        assert!(cl.radius < 1.0);
        assert_eq!(cl.coupling, 0.0);
        // Only the position state: the 1x1 block -B K restricted is 0 (A[0,0] = 0, B[0] = 0).
        let part = ClosedLoop::of(Some(&model), &plant, &k, &[0]).unwrap();
        assert_eq!(part.abscissa_excited, 0.0);
        assert_eq!(part.coupling, 2.0);
        let open = ClosedLoop::of(Some(&model), &plant, &ColMat::zeros(1, 2), &[0, 1]).unwrap();
        assert_eq!(open.abscissa, 0.0);
        assert!((open.radius - 1.0).abs() < 1e-12);
    }
}
