//! The two sequential loops of a rollout, compiled for AVX-512, AVX2+FMA and a portable
//! fallback, dispatched once per call at run time (`multiversion`).
//!
//! Both loops are a chain of matrix-vector products with one small dense matrix that
//! stays in L1; everything else in a rollout is batched into GEMMs by the caller.

use multiversion::multiversion;
use multiversion::target::target_cfg_f;

/// Forward recursion `e[k+1] = M e[k]`, k = 0..steps-1, on column-major `e` (`n` x
/// `steps + 1`), `m` column-major `n x n`. Column 0 must hold the initial value.
///
/// Returns the first step at which `|e[k+1]|_inf` exceeds `limit` (or is not finite):
/// the remaining columns are then left unspecified.
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma"))]
pub fn propagate_forward(m: &[f64], n: usize, e: &mut [f64], steps: usize, limit: f64) -> Option<usize> {
    debug_assert_eq!(m.len(), n * n);
    debug_assert!(e.len() >= n * (steps + 1));
    let fused = target_cfg_f!(target_feature = "fma");
    for k in 0..steps {
        let (done, rest) = e.split_at_mut((k + 1) * n);
        let x = &done[k * n..];
        let y = &mut rest[..n];
        y.fill(0.0);
        for (col, &xj) in m.chunks_exact(n).zip(x) {
            if fused {
                for (yi, &a) in y.iter_mut().zip(col) {
                    *yi = a.mul_add(xj, *yi);
                }
            } else {
                for (yi, &a) in y.iter_mut().zip(col) {
                    *yi += a * xj;
                }
            }
        }
        // `v.abs() <= limit` is false for NaN too.
        if !y.iter().all(|v| v.abs() <= limit) {
            return Some(k + 1);
        }
    }
    None
}

/// Backward recursion `l[k] += Mt l[k+1]`, k = steps-1 down to 0, on column-major `l`
/// (`n` x `steps + 1`) that holds the per-step sources on entry; `mt` is the
/// column-major transpose of the closed-loop matrix.
#[multiversion(targets("x86_64+avx512f+avx512vl+fma", "x86_64+avx2+fma"))]
pub fn propagate_adjoint(mt: &[f64], n: usize, l: &mut [f64], steps: usize) {
    debug_assert_eq!(mt.len(), n * n);
    debug_assert!(l.len() >= n * (steps + 1));
    let fused = target_cfg_f!(target_feature = "fma");
    for k in (0..steps).rev() {
        let (head, tail) = l.split_at_mut((k + 1) * n);
        let y = &mut head[k * n..];
        let x = &tail[..n];
        for (col, &xj) in mt.chunks_exact(n).zip(x) {
            if fused {
                for (yi, &a) in y.iter_mut().zip(col) {
                    *yi = a.mul_add(xj, *yi);
                }
            } else {
                for (yi, &a) in y.iter_mut().zip(col) {
                    *yi += a * xj;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forward_and_adjoint_match_naive_loops() {
        let n = 5;
        let m: Vec<f64> = (0..n * n).map(|i| ((i * 7 % 11) as f64 - 5.0) * 0.05).collect();
        let steps = 9;
        let mut e = vec![0.0; n * (steps + 1)];
        for i in 0..n {
            e[i] = i as f64 - 2.0;
        }
        assert_eq!(propagate_forward(&m, n, &mut e, steps, 1e10), None);
        let mut want = e[..n].to_vec();
        for k in 0..steps {
            let next: Vec<f64> = (0..n).map(|i| (0..n).map(|j| m[i + j * n] * want[j]).sum()).collect();
            for i in 0..n {
                assert!((e[(k + 1) * n + i] - next[i]).abs() < 1e-12);
            }
            want = next;
        }
        let mt: Vec<f64> = (0..n * n).map(|idx| m[(idx / n) + (idx % n) * n]).collect();
        let src: Vec<f64> = (0..n * (steps + 1)).map(|i| (i % 3) as f64).collect();
        let mut l = src.clone();
        propagate_adjoint(&mt, n, &mut l, steps);
        let mut next = src[steps * n..].to_vec();
        for k in (0..steps).rev() {
            let cur: Vec<f64> = (0..n).map(|i| src[k * n + i] + (0..n).map(|j| m[j + i * n] * next[j]).sum::<f64>()).collect();
            for i in 0..n {
                assert!((l[k * n + i] - cur[i]).abs() < 1e-12);
            }
            next = cur;
        }
    }

    #[test]
    fn forward_flags_divergence() {
        let m = vec![2.0];
        let mut e = vec![0.0; 200];
        e[0] = 1.0;
        assert_eq!(propagate_forward(&m, 1, &mut e, 199, 1e10), Some(34));
        e[0] = f64::NAN;
        assert_eq!(propagate_forward(&m, 1, &mut e, 199, 1e10), Some(1));
    }
}
