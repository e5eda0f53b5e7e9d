//! The formation scaling: a curve of gains along which a robot team's cost can fall
//! all the way to infinite gain.
//!
//! Split the team's error state into its *common* part (the mean over the robots of
//! each per-robot coordinate: the formation moving as a whole) and its *internal* part
//! (the rest: the formation deforming), with the orthogonal projectors `P_c` and
//! `P_s = I - P_c` on the states and `Q_c`, `Q_s` on the inputs. When the robots are
//! identical and coupled symmetrically (the sampled plant commutes with the split:
//! `S_x(e) Ad = Ad S_x(e)` and `S_x(e) Bd = Bd S_u(e)` with `S_x(e) = P_c + e P_s`,
//! `S_u(e) = Q_c + e Q_s`) and every design start has no internal part (a start that
//! translates the goal formation), the gain
//!
//! ```text
//! K_e = S_u(e) K S_x(e)^-1 = (Q_c + e Q_s) K (P_c + P_s / e),   0 < e <= 1,
//! ```
//!
//! produces, from each start, exactly the trajectory of `K` with its internal parts
//! (of the states and of the inputs) multiplied by `e` and its common parts unchanged:
//! if `u_k = -K x_k` then `S_u u_k = -K_e S_x x_k`, and `S_x x_{k+1} = Ad S_x x_k + Bd
//! S_u u_k`. So every cost on the internal parts shrinks with `e` (a quadratic one by
//! `e^2`; the rigidity residual of an edge `(i, j)`, `(p_i - p_j + d_ij)'(v_ij)` with
//! the internal position and velocity differences `d_ij`, `v_ij`, becomes `e (p_i -
//! p_j)'v_ij + e^2 d_ij'v_ij`, which shrinks too while the deformation `d_ij` is small
//! against the edge), while `|K_e|` grows like `|K P_s| / e`. Wherever the trajectories
//! deform the formation at all, `J(K_e) < J(K)` for `e < 1`: such a gain is no local
//! minimum, and the descent it sits on has no end at a finite gain. As `e -> 0`, `J(K_e)`
//! tends to the cost of the common parts alone.
//!
//! This is where the descent past the saddles of the paper's Table I and Figure 1 goes
//! (their starts translate the goal formation): the internal modes serve the common
//! motion as the states of a dynamic compensator, and scaling them down keeps that
//! service while their own cost vanishes (see `README.md`, "Where the descent ends").
//! [`formation_scaling`] measures `J(K_e) - J(K)` at [`SCALING_STEPS`]; a stationary
//! design without negative curvature whose decrease at the first step is resolved
//! (beyond `2 WITNESS_DECREASE |J|`, the witness's threshold) gets the verdict `scaling
//! descent`.

use serde::Serialize;

use crate::linalg::ColMat;
use crate::objective::{FeedbackGain, Objective};
use crate::problem::Problem;

/// The values of `e` at which [`formation_scaling`] evaluates `J(K_e)`: one next to 1
/// (the verdict's: a decrease there is a descent from `K` itself), then two far along
/// the curve (how much the scaling gains, and at what gain norm).
pub const SCALING_STEPS: [f64; 3] = [0.999, 0.5, 0.01];

/// Relative residual up to which the plant counts as commuting with the split, and a
/// start's internal part as zero: both are exact in the model (identical robots,
/// symmetric coupling; starts that translate the goal formation) and measure at about
/// 1e-16 on the paper's problems (`|S_x Ad - Ad S_x|` 2.8e-17, a start's internal part
/// 4.4e-16 against states of size 1 to 5).
pub const SYMMETRY_TOLERANCE: f64 = 1e-12;

/// `J(K_e)` along the formation scaling of a gain.
#[derive(Clone, Debug, Serialize)]
pub struct Scaling {
    /// The values of `e` ([`SCALING_STEPS`]).
    pub steps: Vec<f64>,
    /// `J(K_e) - J(K)` at each (infinite where the scaled loop diverges).
    pub change: Vec<f64>,
    /// `|K_e|` (Frobenius) at each.
    pub gain_norm: Vec<f64>,
}

/// `S(e) M = e M + (1 - e) P_c M` for `M` whose rows come in `robots` stacked blocks of
/// `per` (`P_c M`: each row replaced by the mean over the robots of its coordinate's
/// rows), entry `(i, j)` of the result, with `m(i, j)` the entries of `M`; `robots`
/// terms per entry, so `applies` and `scaled_gain` cost `O(robots n^2)`, not `O(n^3)`.
fn left(per: usize, robots: usize, e: f64, m: &dyn Fn(usize, usize) -> f64, i: usize, j: usize) -> f64 {
    let mean = (0..robots).map(|r| m(r * per + i % per, j)).sum::<f64>() / robots as f64;
    e * m(i, j) + (1.0 - e) * mean
}

/// `M S(e) = e M + (1 - e) M P_c` (columns in blocks of `per`), entry `(i, j)`.
fn right(per: usize, robots: usize, e: f64, m: &dyn Fn(usize, usize) -> f64, i: usize, j: usize) -> f64 {
    let mean = (0..robots).map(|r| m(i, r * per + j % per)).sum::<f64>() / robots as f64;
    e * m(i, j) + (1.0 - e) * mean
}

/// `K_e = S_u(e) K S_x(e)^-1` (with `S_x(e)^-1 = S_x(1/e)`).
pub fn scaled_gain(gain: &ColMat, robots: usize, e: f64) -> ColMat {
    let (nu, nx) = (gain.rows, gain.cols);
    let (pu, px) = (nu / robots, nx / robots);
    let k = |i: usize, j: usize| gain.get(i, j);
    let ks = ColMat::from_fn(nu, nx, |a, b| right(px, robots, 1.0 / e, &k, a, b));
    let ks = |i: usize, j: usize| ks.get(i, j);
    ColMat::from_fn(nu, nx, |a, b| left(pu, robots, e, &ks, a, b))
}

/// The number of robots when the formation scaling applies to `fb` on `problem` (a
/// robot team with state feedback on every entry, untied (a symmetric gain maps the
/// common motion to common inputs and the deformation to deforming ones, so the scaling
/// leaves it unchanged), a plant that commutes with the
/// common/internal split and starts without internal part, each to
/// [`SYMMETRY_TOLERANCE`]), else `None`.
pub fn applies(problem: &Problem, fb: &FeedbackGain) -> Option<usize> {
    let team = problem.team_part("the formation scaling").ok()?;
    let robots = team.team.layout().robots;
    let (nx, nu) = (problem.nx(), problem.nu());
    if robots < 2 || nx % robots != 0 || nu % robots != 0 || fb.output().is_some() || fb.is_tied() || fb.free_entries().len() != nx * nu {
        return None;
    }
    let (px, pu) = (nx / robots, nu / robots);
    let d = problem.sampled();
    let e = 0.5;
    let size = d.ad.max_abs().max(d.bd.max_abs()).max(f64::MIN_POSITIVE);
    let (ad, bd) = (|i: usize, j: usize| d.ad.get(i, j), |i: usize, j: usize| d.bd.get(i, j));
    for i in 0..nx {
        for j in 0..nx {
            let gap = left(px, robots, e, &ad, i, j) - right(px, robots, e, &ad, i, j);
            if gap.abs() > SYMMETRY_TOLERANCE * size {
                return None;
            }
        }
        for j in 0..nu {
            let gap = left(px, robots, e, &bd, i, j) - right(pu, robots, e, &bd, i, j);
            if gap.abs() > SYMMETRY_TOLERANCE * size {
                return None;
            }
        }
    }
    let goal = &problem.x_e;
    for x0 in fb.starts() {
        let err: Vec<f64> = x0.iter().zip(goal).map(|(x, g)| x - g).collect();
        let scale = err.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(f64::MIN_POSITIVE);
        let v = |i: usize, _: usize| err[i];
        for i in 0..nx {
            // The internal part x - P_c x (S(0) x = P_c x).
            let internal = err[i] - left(px, robots, 0.0, &v, i, 0);
            if internal.abs() > SYMMETRY_TOLERANCE * scale {
                return None;
            }
        }
    }
    Some(robots)
}

/// `J(K_e) - J(K)` along the formation scaling at [`SCALING_STEPS`], when it applies
/// (see [`applies`]); `cost` is `J(K)`. Cost-only evaluations, one per step.
pub fn formation_scaling(problem: &Problem, fb: &FeedbackGain, gain: &ColMat, cost: f64) -> Option<Scaling> {
    let robots = applies(problem, fb)?;
    let mut s = Scaling {
        steps: SCALING_STEPS.to_vec(),
        change: Vec::new(),
        gain_norm: Vec::new(),
    };
    for e in SCALING_STEPS {
        let k = scaled_gain(gain, robots, e);
        let j = fb.cost(&fb.params(&k));
        s.change.push(if j.is_finite() { j - cost } else { f64::INFINITY });
        s.gain_norm.push(k.data.iter().map(|v| v * v).sum::<f64>().sqrt());
    }
    Some(s)
}
