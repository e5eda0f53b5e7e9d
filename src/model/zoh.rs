//! Zero-order-hold discretisation: `[Ad Bd; 0 I] = exp([A B; 0 0] h)` (spec §4).

use super::Continuous;
use crate::linalg::ColMat;
use nalgebra::DMatrix;

/// The sampled-data model `x_{k+1} = Ad x_k + Bd u_k`.
#[derive(Clone, Debug)]
pub struct Discrete {
    pub ad: ColMat,
    pub bd: ColMat,
    pub step: f64,
}

/// Discretises with a zero-order hold of length `h`, by one matrix exponential of the
/// augmented matrix (nalgebra's Padé scaling-and-squaring `exp`).
pub fn zoh(model: &Continuous, h: f64) -> Discrete {
    let (nx, nu) = (model.a.nrows(), model.b.ncols());
    let mut m = DMatrix::<f64>::zeros(nx + nu, nx + nu);
    m.view_mut((0, 0), (nx, nx)).copy_from(&(&model.a * h));
    m.view_mut((0, nx), (nx, nu)).copy_from(&(&model.b * h));
    let e = m.exp();
    Discrete {
        ad: ColMat::from_nalgebra(&e.view((0, 0), (nx, nx)).into_owned()),
        bd: ColMat::from_nalgebra(&e.view((0, nx), (nx, nu)).into_owned()),
        step: h,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Team, Variant};

    /// One ZOH step against a fine classical RK4 integration of the ODE with the input held.
    #[test]
    fn zoh_step_matches_fine_integration() {
        let team = Team::identical(3, 3, 1.0, 2.0 * 3f64.sqrt(), 3.0, Variant::Paper);
        let c = team.continuous().unwrap();
        let h = 0.05;
        let d = zoh(&c, h);
        let x0 = nalgebra::DVector::from_fn(27, |i, _| ((i * 5 % 7) as f64 - 3.0) * 0.3);
        let u = nalgebra::DVector::from_fn(18, |i, _| ((i * 3 % 5) as f64 - 2.0) * 0.2);
        let f = |x: &nalgebra::DVector<f64>| &c.a * x + &c.b * &u;
        let sub = 2000;
        let dt = h / sub as f64;
        let mut x = x0.clone();
        for _ in 0..sub {
            let k1 = f(&x);
            let k2 = f(&(&x + &k1 * (dt / 2.0)));
            let k3 = f(&(&x + &k2 * (dt / 2.0)));
            let k4 = f(&(&x + &k3 * dt));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
        }
        let xd = d.ad.to_nalgebra() * &x0 + d.bd.to_nalgebra() * &u;
        assert!((xd - x).amax() < 1e-12);
    }
}
