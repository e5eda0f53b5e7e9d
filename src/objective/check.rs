//! Central finite-difference checks of an [`Objective`]'s gradient and of its exact
//! Hessian-vector product.

use super::Objective;
use crate::cost::Curvature;
use crate::error::Result;

/// How far an exact gradient is from central differences.
#[derive(Clone, Debug, PartialEq)]
pub struct GradientCheck {
    /// `max_i |g_i - fd_i| / max_i |fd_i|` over the checked entries.
    pub normwise: f64,
    /// Largest `|g_i - fd_i| / |fd_i|` over the entries that matter
    /// (`|fd_i| >= 1e-3 max_j |fd_j|`), and where it is.
    pub entrywise: f64,
    pub worst_index: usize,
    /// Number of entries compared.
    pub checked: usize,
    /// Largest |fd_i|.
    pub scale: f64,
}

/// Compares `obj`'s gradient at `p` with central differences in the entries `indices`
/// (all when `None`). The difference quotient is Richardson-extrapolated from steps
/// `d = step * max(1, |p_i|)` and `d / 2`, `(4 D(d/2) - D(d)) / 3`, so its truncation
/// error is O(d^4) and a step near 1e-5 keeps both truncation and round-off far below
/// the 1e-6 the tests ask for.
pub fn gradient_check<O: Objective + ?Sized>(obj: &O, p: &[f64], indices: Option<&[usize]>, step: f64) -> GradientCheck {
    let mut g = vec![0.0; obj.dim()];
    obj.cost_and_gradient(p, &mut g);
    let all: Vec<usize> = (0..obj.dim()).collect();
    let idx = indices.unwrap_or(&all);
    let mut q = p.to_vec();
    let fd: Vec<f64> = idx
        .iter()
        .map(|&i| {
            let mut central = |d: f64| {
                q[i] = p[i] + d;
                let up = obj.cost(&q);
                q[i] = p[i] - d;
                let down = obj.cost(&q);
                q[i] = p[i];
                (up - down) / (2.0 * d)
            };
            let d = step * p[i].abs().max(1.0);
            let (coarse, fine) = (central(d), central(0.5 * d));
            (4.0 * fine - coarse) / 3.0
        })
        .collect();
    let scale = fd.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let denom = scale.max(f64::MIN_POSITIVE);
    let mut out = GradientCheck {
        normwise: 0.0,
        entrywise: 0.0,
        worst_index: idx.first().copied().unwrap_or(0),
        checked: idx.len(),
        scale,
    };
    for (&i, &f) in idx.iter().zip(&fd) {
        let diff = (g[i] - f).abs();
        // A NaN (of the gradient or the differences) makes the check fail: `max` alone
        // would drop it.
        out.normwise = if diff.is_nan() { f64::NAN } else { out.normwise.max(diff / denom) };
        if f.abs() >= 1e-3 * scale {
            let rel = diff / f.abs();
            if rel > out.entrywise {
                out.entrywise = rel;
                out.worst_index = i;
            }
        }
    }
    out
}

/// Steps of [`hessian_check`], relative to `max(1, |p|_inf) / |v|_inf`: the best of them
/// balances the truncation of the difference (a quartic term such as the rigidity
/// penalty) against the round-off of the gradient.
pub const HESSIAN_CHECK_STEPS: [f64; 4] = [1e-4, 1e-5, 1e-6, 1e-7];

/// How far `obj`'s exact Hessian-vector product at `p` along `v` is from central
/// differences of its exact gradient, `(g(p + t v) - g(p - t v)) / 2t`: the smallest
/// over the steps [`HESSIAN_CHECK_STEPS`] of `max_i |(H v)_i - fd_i| / max_i |(H v)_i|`
/// (NaN when an entry is).
/// The error is the product's (for instance a plant whose second derivatives are
/// refused).
pub fn hessian_check<O: Objective + ?Sized>(obj: &O, p: &[f64], v: &[f64]) -> Result<f64> {
    let n = p.len();
    let mut hv = vec![0.0; n];
    obj.hessian_product(p, v, &mut hv, Curvature::Exact)?;
    let gradient_at = |s: f64| {
        let q: Vec<f64> = p.iter().zip(v).map(|(a, b)| a + s * b).collect();
        let mut g = vec![0.0; n];
        obj.cost_and_gradient(&q, &mut g);
        g
    };
    // `max` and `min` that keep a NaN (of the product or the gradients): it fails the check.
    let max = |m: f64, y: f64| if m.is_nan() || y.is_nan() { f64::NAN } else { m.max(y) };
    let largest = |x: &[f64], floor: f64| x.iter().fold(floor, |m, y| max(m, y.abs()));
    let scale = largest(&hv, f64::MIN_POSITIVE);
    let size = largest(p, 1.0) / largest(v, f64::MIN_POSITIVE);
    Ok(HESSIAN_CHECK_STEPS
        .iter()
        .map(|f| {
            let t = f * size;
            let (gp, gm) = (gradient_at(t), gradient_at(-t));
            hv.iter()
                .zip(gp.iter().zip(&gm))
                .fold(0.0f64, |m, (a, (b, c))| max(m, (a - (b - c) / (2.0 * t)).abs()))
                / scale
        })
        .fold(f64::INFINITY, |m, e| if m.is_nan() || e.is_nan() { f64::NAN } else { m.min(e) }))
}
