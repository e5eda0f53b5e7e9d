//! The block structure of the sampled team: every robot couples to every other only
//! through the object, a rank-n term, so the dense `Ad`, `Bd` are block-diagonal plus
//! low rank.
//!
//! The off-diagonal blocks of A are `A_ij = U_i V_j'` (eq. 5: `U_i` the velocity rows
//! `Mi^-1 Ro Gi_pinv`, `V_j' = Gj Rw Kj [I, -I, 0]`), so `A = D + U V'` with `D`
//! block-diagonal (`D_ii = A_ii - U_i V_i'`). Then
//!
//! ```text
//! Ad - exp(D h)                  = int_0^h exp(A (h - s)) U V' exp(D s) ds,
//! Bd - int_0^h exp(D s) ds B     = (the same kind of integral) B,
//! ```
//!
//! whose columns lie in the Krylov space of `(D, U)` (equal to that of `(A, U)`). That
//! space never reaches the desired-position states (their rows of D are zero), and for N
//! identical robots it is `1 (x)` the per-robot space: `Ad` and `Bd` are block-diagonal
//! plus rank `2n`, whatever N (a multiple of that with distinct robots, whose extra
//! directions are tiny). [`PlantStructure`] holds the blocks and a common basis `W` of
//! the low-rank parts, from an SVD of `[Ad - Ad0, Bd - Bd0]` truncated at singular
//! values below `1e-13 max(|Ad|, |Bd|)`; on the paper's models the kept ones are >= 2e-7
//! and the dropped ones are the round-off of the dense `expm` (~1e-15).

use super::{zoh, Continuous, Discrete, Team};
use crate::error::Result;
use crate::linalg::ColMat;
use nalgebra::DMatrix;

/// Truncation of the low-rank part, relative to the largest entry of the sampled plant.
pub const RANK_TOLERANCE: f64 = 1e-13;

/// `Ad = blockdiag(Ad0_i) + W Za'`, `Bd = blockdiag(Bd0_i) + W Zb'`.
#[derive(Clone, Debug)]
pub struct PlantStructure {
    pub robots: usize,
    /// States per robot, 3n.
    pub sx: usize,
    /// Inputs per robot, 2n.
    pub su: usize,
    /// `Ad0_i` (`sx x sx`, column-major), robot after robot.
    pub ad_blocks: Vec<f64>,
    /// `Bd0_i` (`sx x su`, column-major), robot after robot.
    pub bd_blocks: Vec<f64>,
    /// Orthonormal basis of the low-rank parts (`nx x r`).
    pub w: ColMat,
    /// `W' (Ad - Ad0)` transposed (`nx x r`).
    pub za: ColMat,
    /// `W' (Bd - Bd0)` transposed (`nu x r`).
    pub zb: ColMat,
    /// Largest discarded singular value over `max(|Ad|, |Bd|)`.
    pub truncation: f64,
}

impl PlantStructure {
    /// The structure of `team` sampled with step `h`; `plant` is `zoh(team, h)`.
    pub fn of(team: &Team, plant: &Discrete) -> Result<Self> {
        let c = team.continuous()?;
        let n = team.dim;
        let robots = team.robots.len();
        let (sx, su) = (3 * n, 2 * n);
        let (nx, nu) = (sx * robots, su * robots);
        let (u, v) = team.coupling()?;
        let d = &c.a - &u * v.transpose();
        let mut ad0 = DMatrix::<f64>::zeros(nx, nx);
        let mut bd0 = DMatrix::<f64>::zeros(nx, nu);
        let mut ad_blocks = Vec::with_capacity(robots * sx * sx);
        let mut bd_blocks = Vec::with_capacity(robots * sx * su);
        for i in 0..robots {
            let block = Continuous {
                a: d.view((i * sx, i * sx), (sx, sx)).into_owned(),
                b: c.b.view((i * sx, i * su), (sx, su)).into_owned(),
            };
            let p = zoh(&block, plant.step);
            ad0.view_mut((i * sx, i * sx), (sx, sx)).copy_from(&p.ad.to_nalgebra());
            bd0.view_mut((i * sx, i * su), (sx, su)).copy_from(&p.bd.to_nalgebra());
            ad_blocks.extend_from_slice(&p.ad.data);
            bd_blocks.extend_from_slice(&p.bd.data);
        }
        let mut e = DMatrix::<f64>::zeros(nx, nx + nu);
        e.view_mut((0, 0), (nx, nx)).copy_from(&(plant.ad.to_nalgebra() - &ad0));
        e.view_mut((0, nx), (nx, nu)).copy_from(&(plant.bd.to_nalgebra() - &bd0));
        let scale = plant.ad.max_abs().max(plant.bd.max_abs());
        let svd = e.clone().svd(true, false);
        let u_full = svd.u.as_ref().expect("SVD computed with U");
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        let keep: Vec<usize> = order
            .iter()
            .copied()
            .filter(|&k| svd.singular_values[k] > RANK_TOLERANCE * scale)
            .collect();
        let truncation = order
            .iter()
            .map(|&k| svd.singular_values[k])
            .find(|&s| s <= RANK_TOLERANCE * scale)
            .unwrap_or(0.0)
            / scale;
        let w = DMatrix::from_fn(nx, keep.len(), |i, j| u_full[(i, keep[j])]);
        let z = e.transpose() * &w; // (nx + nu) x r
        Ok(PlantStructure {
            robots,
            sx,
            su,
            ad_blocks,
            bd_blocks,
            w: ColMat::from_nalgebra(&w),
            za: ColMat::from_nalgebra(&z.rows(0, nx).into_owned()),
            zb: ColMat::from_nalgebra(&z.rows(nx, nu).into_owned()),
            truncation,
        })
    }

    /// Rank of the low-rank part.
    pub fn rank(&self) -> usize {
        self.w.cols
    }

    /// `Ad0_i`.
    pub fn ad_block(&self, i: usize) -> &[f64] {
        &self.ad_blocks[i * self.sx * self.sx..(i + 1) * self.sx * self.sx]
    }

    /// `Bd0_i`.
    pub fn bd_block(&self, i: usize) -> &[f64] {
        &self.bd_blocks[i * self.sx * self.su..(i + 1) * self.sx * self.su]
    }

    /// The dense `Ad` and `Bd` this structure represents (for tests and checks).
    pub fn dense(&self) -> (ColMat, ColMat) {
        let (sx, su, nx, nu) = (self.sx, self.su, self.sx * self.robots, self.su * self.robots);
        let w = self.w.to_nalgebra();
        let mut ad = w.clone() * self.za.to_nalgebra().transpose();
        let mut bd = w * self.zb.to_nalgebra().transpose();
        for i in 0..self.robots {
            for c in 0..sx {
                for r in 0..sx {
                    ad[(i * sx + r, i * sx + c)] += self.ad_block(i)[r + c * sx];
                }
            }
            for c in 0..su {
                for r in 0..sx {
                    bd[(i * sx + r, i * su + c)] += self.bd_block(i)[r + c * sx];
                }
            }
        }
        debug_assert_eq!((ad.nrows(), bd.ncols()), (nx, nu));
        (ColMat::from_nalgebra(&ad), ColMat::from_nalgebra(&bd))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Variant;

    fn reproduction_error(s: &PlantStructure, plant: &Discrete) -> f64 {
        let (ad, bd) = s.dense();
        let pairs = ad.data.iter().zip(&plant.ad.data).chain(bd.data.iter().zip(&plant.bd.data));
        pairs.map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn sampled_plant_is_block_diagonal_plus_low_rank() {
        for (robots, dim, variant) in [
            (3, 3, Variant::Paper),
            (8, 2, Variant::Derived),
            (24, 3, Variant::Paper),
            (5, 1, Variant::Paper),
        ] {
            let team = Team::identical(robots, dim, 1.0, 2.0 * 3f64.sqrt(), 3.0, variant);
            let plant = zoh(&team.continuous().unwrap(), 0.01);
            let s = PlantStructure::of(&team, &plant).unwrap();
            assert_eq!(s.rank(), 2 * dim, "N = {robots}, n = {dim}");
            let err = reproduction_error(&s, &plant);
            assert!(err < 1e-13, "N = {robots}, n = {dim}: off by {err}");
            assert!(s.truncation < RANK_TOLERANCE);
        }
    }

    #[test]
    fn distinct_robots_are_reproduced_too() {
        let mut team = Team::identical(6, 2, 1.0, 2.0 * 3f64.sqrt(), 3.0, Variant::Paper);
        team.robots[2].mass *= 1.7;
        team.robots[4].stiffness *= 0.5;
        team.robots[5].damping *= 2.0;
        let plant = zoh(&team.continuous().unwrap(), 0.01);
        let s = PlantStructure::of(&team, &plant).unwrap();
        assert!(s.rank() >= 4 && s.rank() <= 4 * 4, "rank {}", s.rank());
        let err = reproduction_error(&s, &plant);
        assert!(err < 1e-13, "off by {err}");
    }
}
