//! Central finite-difference check of an [`Objective`]'s gradient.

use super::Objective;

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
        out.normwise = out.normwise.max(diff / denom);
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
