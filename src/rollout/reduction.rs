//! Hessian-vector products on the coordinates a base pass leaves alive.
//!
//! A planar formation in a three-dimensional team model (every paper problem: starts
//! and goal at `z = 0`) never excites its out-of-plane states, and a gain found from
//! `K = 0`, from the LQR gain or by any method whose directions come from gradients
//! keeps its out-of-plane blocks at zero (the cost is even in `z`, so its gradient
//! there is zero). A product along such a direction then computes, for a third of the
//! states and inputs, exact zeros: the tangent states and the tangent adjoint stay in
//! the plane. [`Reduction`] finds the states `T` and inputs `R` a product can reach
//! and runs it on them, `|T|^2` instead of `nx^2` per step of each recursion and
//! `|R| |T|` instead of `nu nx` per GEMM column.
//!
//! **When it is exact.** Write `E_s` for the states the base pass excites (`e_k != 0`
//! at some `k`) and `W_s` for the inputs whose adjoint outputs `w_k = gu_k + Bd'
//! lambda_{k+1}` are not all zero. `T` and `R` are the smallest sets with
//!
//! ```text
//! E_s in T,  W_s in R,
//! A_cl(i, j) != 0 or A_cl(j, i) != 0, j in T  =>  i in T     (the loop does not leave T)
//! Bd(i, r) != 0 or K(r, i) != 0, r in R        =>  i in T     (R drives and reads T only)
//! K(r, j) != 0 or Bd(j, r) != 0, j in T        =>  r in R     (T feeds back and adjoins R only)
//! ```
//!
//! (a search over the sparsity patterns, which link states and inputs both ways,
//! `O((nx + nu)^2)`). Then for a direction `dK` that is zero outside `R x T` every
//! recursion of the product (see
//! [`super::tangent`]) keeps `de_k`, `dlambda_k` in `T` and `dv_k`, `dw_k` in `R`,
//! provided the stage Hessians do too: `c_k H_k (de_k, dv_k)` zero outside `T x R`.
//! The stage Hessians are the cost terms' own (a dense `Q` couples everything), so
//! that last condition is checked on every product, on the computed stage products
//! themselves; a product that fails it (or a direction outside `R x T`) is computed
//! again on all coordinates. The reduced product is the full one with exact zeros
//! left out of its sums: equal to it up to the order of summation (a test, to 1e-13).

use super::{Rollout, Workspace};
use crate::linalg::{ColMat, PaddedMat};

/// The states and inputs a product at one base pass can reach, and the base pass's
/// matrices on them. Built by [`Rollout::reduction`]. When the reduced product is
/// exact (the search over the sparsity patterns, and the check on every stage
/// product) is derived in the docs of `src/rollout/reduction.rs`.
#[derive(Debug)]
pub struct Reduction {
    /// `T`, ascending.
    pub(super) states: Vec<usize>,
    /// `R`, ascending.
    pub(super) inputs: Vec<usize>,
    /// The states and inputs outside `T` and `R`, ascending.
    pub(super) other_states: Vec<usize>,
    pub(super) other_inputs: Vec<usize>,
    /// Membership of `T` (`nx`) and `R` (`nu`).
    pub(super) in_states: Vec<bool>,
    pub(super) in_inputs: Vec<bool>,
    /// `E` on `T` (`|T| x (steps+1)`).
    pub(super) e: Vec<f64>,
    /// `W` on `R` (`|R| x (steps+1)`).
    pub(super) w: Vec<f64>,
    /// `Bd(T, R)` and `K(R, T)`.
    pub(super) bd: ColMat,
    pub(super) gain: ColMat,
    /// `A_cl(T, T)` and its transpose, tiled for the recursions.
    pub(super) acl_tiled: PaddedMat,
    pub(super) aclt_tiled: PaddedMat,
}

impl Reduction {
    /// States `T` a product reaches.
    pub fn states(&self) -> &[usize] {
        &self.states
    }

    /// Inputs `R` a product reaches.
    pub fn inputs(&self) -> &[usize] {
        &self.inputs
    }

    /// True when `direction` (`nu x nx`) is zero outside `R x T`.
    pub(super) fn holds(&self, direction: &ColMat) -> bool {
        let nu = direction.rows;
        direction
            .data
            .iter()
            .enumerate()
            .all(|(idx, &v)| v == 0.0 || (self.in_inputs[idx % nu] && self.in_states[idx / nu]))
    }

    /// `m(R, T)` of an `nu x nx` matrix.
    pub(super) fn restrict(&self, m: &ColMat) -> ColMat {
        ColMat::from_fn(self.inputs.len(), self.states.len(), |i, j| m.get(self.inputs[i], self.states[j]))
    }

    /// `out(R, T) += part`.
    pub(super) fn add_into(&self, part: &ColMat, out: &mut ColMat) {
        for (j, &s) in self.states.iter().enumerate() {
            for (i, &r) in self.inputs.iter().enumerate() {
                let v = out.get(r, s) + part.get(i, j);
                out.set(r, s, v);
            }
        }
    }
}

/// `rows(i) = true` for every row `i` of the column-major `data` (`rows.len()` rows)
/// with a non-zero entry.
fn support(data: &[f64], rows: &mut [bool]) {
    let n = rows.len();
    if n == 0 {
        return;
    }
    for col in data.chunks_exact(n) {
        for (r, &v) in rows.iter_mut().zip(col) {
            *r |= v != 0.0;
        }
    }
}

/// Gathers rows `keep` of every column of the column-major `data` (`rows` high).
fn gather_rows(data: &[f64], rows: usize, keep: &[usize]) -> Vec<f64> {
    let mut out = Vec::with_capacity(keep.len() * data.len() / rows.max(1));
    for col in data.chunks_exact(rows) {
        out.extend(keep.iter().map(|&i| col[i]));
    }
    out
}

impl Rollout {
    /// The coordinates a Hessian-vector product at the base pass in `ws` reaches (see
    /// [`Reduction`]), or `None` when that is every state. `ws` must hold the
    /// dense base pass with its gradient at `gain` ([`Rollout::load_gain`], then
    /// [`Rollout::run`] with a gradient), as for [`Rollout::hessian_product`].
    pub fn reduction(&self, gain: &ColMat, ws: &Workspace) -> Option<Reduction> {
        let (nx, nu) = (self.nx(), self.nu());
        if ws.structured_active {
            return None;
        }
        // Nodes 0..nx are the states, nx..nx+nu the inputs; the rules of the module docs
        // link two nodes both ways, so T and R are what a search from E_s and W_s reaches.
        let (acl, bd) = (&ws.acl, &self.plant.bd);
        let state_input = |i: usize, r: usize| gain.get(r, i) != 0.0 || bd.get(i, r) != 0.0;
        let linked = |a: usize, b: usize| match (a < nx, b < nx) {
            (true, true) => acl.get(a, b) != 0.0 || acl.get(b, a) != 0.0,
            (true, false) => state_input(a, b - nx),
            (false, true) => state_input(b, a - nx),
            (false, false) => false,
        };
        let mut reached = vec![false; nx + nu];
        {
            let (in_states, in_inputs) = reached.split_at_mut(nx);
            support(&ws.e, in_states);
            support(&ws.gu, in_inputs);
        }
        let mut stack: Vec<usize> = (0..nx + nu).filter(|&a| reached[a]).collect();
        while let Some(a) = stack.pop() {
            for b in 0..nx + nu {
                if !reached[b] && linked(a, b) {
                    reached[b] = true;
                    stack.push(b);
                }
            }
        }
        let in_inputs = reached.split_off(nx);
        let in_states = reached;
        let states: Vec<usize> = (0..nx).filter(|&i| in_states[i]).collect();
        let inputs: Vec<usize> = (0..nu).filter(|&r| in_inputs[r]).collect();
        if states.len() == nx || states.is_empty() {
            return None;
        }
        let (t, r) = (states.len(), inputs.len());
        let sub = ColMat::from_fn(t, t, |i, j| acl.get(states[i], states[j]));
        let mut acl_tiled = PaddedMat::zeros(t);
        let mut aclt_tiled = PaddedMat::zeros(t);
        acl_tiled.load(&sub.data, false);
        aclt_tiled.load(&sub.data, true);
        Some(Reduction {
            e: gather_rows(&ws.e, nx, &states),
            w: gather_rows(&ws.gu, nu, &inputs),
            bd: ColMat::from_fn(t, r, |i, j| bd.get(states[i], inputs[j])),
            gain: ColMat::from_fn(r, t, |i, j| gain.get(inputs[i], states[j])),
            acl_tiled,
            aclt_tiled,
            other_states: (0..nx).filter(|&i| !in_states[i]).collect(),
            other_inputs: (0..nu).filter(|&r| !in_inputs[r]).collect(),
            states,
            inputs,
            in_states,
            in_inputs,
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::cost::Curvature;
    use crate::linalg::ColMat;
    use crate::problem::Problem;
    use crate::rollout::{Rollout, Workspace};
    use std::path::Path;

    /// The base pass (rollout and gradient) of `gain` from `x0`.
    fn base(r: &Rollout, gain: &ColMat, x0: &[f64]) -> Workspace {
        let mut ws = r.workspace();
        let mut g = ColMat::zeros(r.nu(), r.nx());
        r.load_gain(gain, &mut ws);
        let ev = r.run(gain, x0, &mut ws, Some((&mut g, 1.0)));
        assert!(ev.diverged_at.is_none());
        ws
    }

    fn worst(a: &ColMat, b: &ColMat) -> (f64, f64) {
        let scale = b.data.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let off = a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        (off, scale)
    }

    /// Figure 1's planar formation in the 3-D model: at a gain on the in-plane states and
    /// inputs, a product along an in-plane direction runs on 18 of the 27 states and 12 of
    /// the 18 inputs and is the full product up to round-off (exact and Gauss-Newton); a
    /// direction with an out-of-plane entry runs on all of them and is the full product
    /// to the bit.
    #[test]
    fn a_planar_product_runs_on_the_plane_and_is_the_full_product() {
        let p = Problem::load(format!("{}/problems/paper-fig1.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let fb = p.dense_feedback(None).unwrap();
        let r = fb.rollout();
        let (nu, nx) = (r.nu(), r.nx());
        let x0 = &fb.starts()[0];
        let zero = ColMat::zeros(nu, nx);
        let plane = r
            .reduction(&zero, &base(r, &zero, x0))
            .expect("a planar formation leaves states out");
        assert_eq!((nx, plane.states().len()), (27, 18));
        assert_eq!((nu, plane.inputs().len()), (18, 12));
        let on_plane = |seed: usize, scale: f64| {
            ColMat::from_fn(nu, nx, |i, j| {
                let inside = plane.inputs().contains(&i) && plane.states().contains(&j);
                if inside {
                    scale * (((seed + 3 * i + 5 * j) % 7) as f64 - 3.0) / 3.0
                } else {
                    0.0
                }
            })
        };
        let k = on_plane(1, 0.3);
        let ws = base(r, &k, x0);
        let red = r.reduction(&k, &ws).expect("the gain stays on the plane");
        assert_eq!((red.states(), red.inputs()), (plane.states(), plane.inputs()));
        let mut tw = r.tangent_workspace();
        for curvature in [Curvature::Exact, Curvature::GaussNewton] {
            let dk = on_plane(4, 1.0);
            let mut full = ColMat::zeros(nu, nx);
            r.hessian_product(&k, &dk, &ws, &mut tw, curvature, &mut full, 0.5);
            let mut reduced = ColMat::zeros(nu, nx);
            assert!(r.hessian_product_reduced(&k, &dk, &ws, Some(&red), &mut tw, curvature, &mut reduced, 0.5));
            let (off, scale) = worst(&reduced, &full);
            assert!(scale > 0.0 && off <= 1e-13 * scale, "{curvature:?}: off by {off:e} of {scale:e}");
            // Out of the plane: the full product.
            let mut out_of_plane = dk.clone();
            let (i, j) = ((0..nu).find(|i| !red.inputs().contains(i)).unwrap(), red.states()[0]);
            out_of_plane.set(i, j, 0.7);
            let mut full = ColMat::zeros(nu, nx);
            r.hessian_product(&k, &out_of_plane, &ws, &mut tw, curvature, &mut full, 0.5);
            let mut other = ColMat::zeros(nu, nx);
            assert!(!r.hessian_product_reduced(&k, &out_of_plane, &ws, Some(&red), &mut tw, curvature, &mut other, 0.5));
            assert_eq!(other.data, full.data);
        }
    }

    /// Two decoupled oscillators, the start on the first: the products reach its two
    /// states and its input only. With a state weight that couples the two through its
    /// curvature alone (no gradient on the second at the base pass) the check on the
    /// stage products sees it and the product runs on all states: the safety net.
    #[test]
    fn a_stage_product_off_the_reduced_states_falls_back_to_the_full_product() {
        let plant = |state: &str| {
            let text = format!(
                r#"
name = "two-oscillators"
[plant]
a = [[0.0, 1.0, 0.0, 0.0], [-1.0, -0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, -2.0, -0.3]]
b = [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]
[[starts]]
kind = "states"
states = [[1.0, 0.0, 0.0, 0.0]]
[cost]
state = {state}
input = 0.1
[time]
horizon = 5.0
step = 0.01
"#
            );
            Problem::from_toml(&text, "two-oscillators.toml", Path::new(".")).unwrap()
        };
        let decoupled = plant("1.0");
        let fb = decoupled.dense_feedback(None).unwrap();
        let r = fb.rollout();
        let x0 = fb.starts()[0].clone();
        let k = ColMat::from_fn(2, 4, |i, j| if i == 0 && j < 2 { 0.4 + 0.1 * j as f64 } else { 0.0 });
        let dk = ColMat::from_fn(2, 4, |i, j| if i == 0 && j < 2 { 1.0 - 0.3 * j as f64 } else { 0.0 });
        let ws = base(r, &k, &x0);
        let red = r.reduction(&k, &ws).expect("the second oscillator is never reached");
        assert_eq!((red.states(), red.inputs()), (&[0usize, 1][..], &[0usize][..]));
        let mut tw = r.tangent_workspace();
        let mut full = ColMat::zeros(2, 4);
        r.hessian_product(&k, &dk, &ws, &mut tw, Curvature::Exact, &mut full, 1.0);
        let mut reduced = ColMat::zeros(2, 4);
        assert!(r.hessian_product_reduced(&k, &dk, &ws, Some(&red), &mut tw, Curvature::Exact, &mut reduced, 1.0));
        let (off, scale) = worst(&reduced, &full);
        assert!(scale > 0.0 && off <= 1e-13 * scale, "off by {off:e} of {scale:e}");
        // The coupled weight: the first oscillator's tangent drives the second's stage
        // gradient. Handed the decoupled problem's reduction, the product must notice.
        let coupled = plant("[[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 0.0], [0.5, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]");
        let fc = coupled.dense_feedback(None).unwrap();
        let rc = fc.rollout();
        let wc = base(rc, &k, &x0);
        assert!(rc.reduction(&k, &wc).is_none(), "the coupled base pass reaches every state");
        let mut full = ColMat::zeros(2, 4);
        rc.hessian_product(&k, &dk, &wc, &mut tw, Curvature::Exact, &mut full, 1.0);
        let mut other = ColMat::zeros(2, 4);
        assert!(!rc.hessian_product_reduced(&k, &dk, &wc, Some(&red), &mut tw, Curvature::Exact, &mut other, 1.0));
        assert_eq!(other.data, full.data);
    }
}
