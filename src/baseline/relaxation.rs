//! Warm starts from convex relaxations: the infinite-horizon discrete LQR gain, and a
//! static gain fitted to the trajectories of the Gauss-Newton QP at the start formation.
//!
//! For output feedback (`u = u_e - K C x~`) both are least-squares fits in the outputs:
//! the LQR gain becomes the `K` that minimises `|K C - K_lqr|_F` (`K = K_lqr C^+`), and
//! the trajectory fit regresses the inputs on `y = C e`.

use super::Transcription;
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::model::dare;
use crate::problem::Problem;
use nalgebra::DMatrix;

/// The infinite-horizon discrete LQR gain of the problem's sampled plant with the stage
/// cost `h (e'Qe + u'Ru + 2 e'N u)` (the rigidity terms dropped); for output feedback
/// its least-squares fit `K_lqr C^+` (`nu x ny`).
pub fn lqr_gain(s: &Problem) -> Result<ColMat> {
    let plant = s.sampled();
    let h = s.step;
    let w = &s.weights;
    let q = w.state.to_dense().to_nalgebra() * h;
    let r = w.input.to_dense().to_nalgebra() * h;
    let n = w.cross.as_ref().map(|n| n.to_nalgebra() * h);
    let (_, k) = dare(&plant.ad.to_nalgebra(), &plant.bd.to_nalgebra(), &q, &r, n.as_ref())?;
    match &s.output {
        None => Ok(ColMat::from_nalgebra(&k)),
        Some(c) => {
            let pinv = c
                .to_nalgebra()
                .pseudo_inverse(1e-12)
                .map_err(|e| Error::Solver(format!("LQR fit: pseudo-inverse of C: {e}")))?;
            Ok(ColMat::from_nalgebra(&(k * pinv)))
        }
    }
}

/// A static gain fitted to the Gauss-Newton relaxation's trajectories over the design
/// starts (or only `only`): the regularised least-squares `K` with `v_k ~ -K y_k`
/// (`v_k = u_k - u_e`, `y_k = C e_k`), `K = -V Y' (Y Y' + rho I)^-1`,
/// `rho = 1e-4 tr(Y Y') / ny` (a weaker ridge gave IV-C a gain whose closed loop diverges:
/// the fit extrapolates wildly in the directions one start hardly excites).
pub fn fitted_gain(s: &Problem, only: Option<usize>) -> Result<ColMat> {
    let starts: Vec<usize> = match only {
        Some(i) => vec![i],
        None => (0..s.starts.len()).collect(),
    };
    let mut fit = Fit::new(s);
    for i in starts {
        let v = Transcription::new(s, i)?.gauss_newton_relaxation()?;
        fit.add(s, i, &v)?;
    }
    fit.gain()
}

/// [`fitted_gain`] of one start `start` from its relaxation's inputs `inputs` (what
/// `Transcription::gauss_newton_relaxation` returned), for a caller that has them
/// already.
pub fn gain_fitted_to(s: &Problem, start: usize, inputs: &[f64]) -> Result<ColMat> {
    let mut fit = Fit::new(s);
    fit.add(s, start, inputs)?;
    fit.gain()
}

/// The sums `Y Y'` and `V Y'` of the fit, one start's trajectory at a time.
struct Fit {
    yyt: DMatrix<f64>,
    vyt: DMatrix<f64>,
}

impl Fit {
    fn new(s: &Problem) -> Self {
        Fit {
            yyt: DMatrix::zeros(s.ny(), s.ny()),
            vyt: DMatrix::zeros(s.nu(), s.ny()),
        }
    }

    /// Adds the trajectory of start `i` under the input deviations `v`.
    fn add(&mut self, s: &Problem, i: usize, v: &[f64]) -> Result<()> {
        let (nx, nu) = (s.nx(), s.nu());
        let ol = s.open_loop(i)?;
        if v.len() != nu * (s.steps() + 1) {
            return Err(Error::invalid(
                "gain fit",
                "inputs",
                format!(
                    "expected {} input deviations (nu x grid points), found {}",
                    nu * (s.steps() + 1),
                    v.len()
                ),
            ));
        }
        let x = ol.rollout().open_loop_states(v, ol.start());
        let goal = s.goal_state();
        let e = DMatrix::from_fn(nx, x.cols, |r, col| x.get(r, col) - goal[r]);
        let y = match &s.output {
            Some(c) => c.to_nalgebra() * e,
            None => e,
        };
        let vm = DMatrix::from_column_slice(nu, x.cols, v);
        self.yyt += &y * y.transpose();
        self.vyt += vm * y.transpose();
        Ok(())
    }

    fn gain(self) -> Result<ColMat> {
        let ny = self.yyt.nrows();
        let rho = 1e-4 * self.yyt.trace() / ny as f64;
        let reg = self.yyt + DMatrix::<f64>::identity(ny, ny) * rho;
        let k = reg
            .lu()
            .solve(&self.vyt.transpose())
            .ok_or_else(|| Error::Solver("gain fit: Y Y' + rho I is singular".into()))?
            .transpose()
            * -1.0;
        Ok(ColMat::from_nalgebra(&k))
    }
}
