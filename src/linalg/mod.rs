//! Small dense linear algebra: a column-major matrix that views as faer and nalgebra,
//! symmetric weights that remember when they are diagonal, and the multiversioned
//! time-stepping kernels of the rollout.

mod kernels;
mod weight;

pub use kernels::{
    add_to_columns, propagate_adjoint, propagate_driven, propagate_forward, weighted_squares, weighted_squares_into, within, PaddedMat,
    Tile, TILE,
};
pub use weight::SymWeight;

use faer::{Accum, MatMut, MatRef, Par};

/// A dense column-major matrix (`data[i + j * rows]` is entry (i, j)).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ColMat {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

impl ColMat {
    /// The zero matrix.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        ColMat {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    /// Builds a matrix from an entry function.
    pub fn from_fn(rows: usize, cols: usize, mut f: impl FnMut(usize, usize) -> f64) -> Self {
        let mut m = Self::zeros(rows, cols);
        for j in 0..cols {
            for i in 0..rows {
                m.data[i + j * rows] = f(i, j);
            }
        }
        m
    }

    /// Converts from a nalgebra matrix.
    pub fn from_nalgebra(m: &nalgebra::DMatrix<f64>) -> Self {
        ColMat {
            rows: m.nrows(),
            cols: m.ncols(),
            data: m.as_slice().to_vec(),
        }
    }

    /// Converts to a nalgebra matrix.
    pub fn to_nalgebra(&self) -> nalgebra::DMatrix<f64> {
        nalgebra::DMatrix::from_column_slice(self.rows, self.cols, &self.data)
    }

    /// Entry (i, j).
    #[inline]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.data[i + j * self.rows]
    }

    /// Sets entry (i, j).
    #[inline]
    pub fn set(&mut self, i: usize, j: usize, v: f64) {
        self.data[i + j * self.rows] = v;
    }

    /// The transpose, as a new matrix.
    pub fn transpose(&self) -> Self {
        Self::from_fn(self.cols, self.rows, |i, j| self.get(j, i))
    }

    /// A faer view.
    pub fn view(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.data, self.rows, self.cols)
    }

    /// A mutable faer view.
    pub fn view_mut(&mut self) -> MatMut<'_, f64> {
        MatMut::from_column_major_slice_mut(&mut self.data, self.rows, self.cols)
    }

    /// Largest absolute entry (0 for an empty matrix).
    pub fn max_abs(&self) -> f64 {
        self.data.iter().fold(0.0_f64, |m, v| m.max(v.abs()))
    }
}

/// `dst (+)= alpha * lhs * rhs`, sequential (callers parallelise at a coarser level).
#[inline]
pub fn gemm(dst: MatMut<'_, f64>, accumulate: bool, lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>, alpha: f64) {
    let accum = if accumulate { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(dst, accum, lhs, rhs, alpha, Par::Seq);
}

/// `op(a) op(b)` for nalgebra matrices (`op` = transpose when the flag is set), by
/// faer's blocked SIMD product: the dense `n x n` products of the Lyapunov and Riccati
/// solvers (nalgebra's own product is several times slower at n in the hundreds).
pub fn mul(a: &nalgebra::DMatrix<f64>, ta: bool, b: &nalgebra::DMatrix<f64>, tb: bool) -> nalgebra::DMatrix<f64> {
    fn view(m: &nalgebra::DMatrix<f64>, t: bool) -> MatRef<'_, f64> {
        let v = MatRef::from_column_major_slice(m.as_slice(), m.nrows(), m.ncols());
        if t {
            v.transpose()
        } else {
            v
        }
    }
    let (l, r) = (view(a, ta), view(b, tb));
    let mut out = nalgebra::DMatrix::<f64>::zeros(l.nrows(), r.ncols());
    let (rows, cols) = (out.nrows(), out.ncols());
    gemm(
        MatMut::from_column_major_slice_mut(out.as_mut_slice(), rows, cols),
        false,
        l,
        r,
        1.0,
    );
    out
}

/// `a^-1 b` by faer's LU with partial pivoting; `None` when the result is not finite
/// (a singular `a`).
pub fn lu_solve(a: &nalgebra::DMatrix<f64>, b: &nalgebra::DMatrix<f64>) -> Option<nalgebra::DMatrix<f64>> {
    use faer::linalg::solvers::Solve;
    let n = a.nrows();
    let fa = faer::Mat::<f64>::from_fn(n, n, |i, j| a[(i, j)]);
    let fb = faer::Mat::<f64>::from_fn(b.nrows(), b.ncols(), |i, j| b[(i, j)]);
    let x = fa.partial_piv_lu().solve(&fb);
    let out = nalgebra::DMatrix::from_fn(x.nrows(), x.ncols(), |i, j| x[(i, j)]);
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// The eigendecomposition of the symmetric `a` (its lower triangle is read) by faer's
/// self-adjoint solver: eigenvalues in nondecreasing order and the matching unit
/// eigenvectors as columns; `None` when the iteration fails to converge.
///
/// Not nalgebra's `symmetric_eigen`: it can pair an eigenvalue with another's
/// eigenvector (nalgebra issue 1109, open). On Figure 1's Hessian at J = 44.020387 it
/// gave the eigenvalue -4.6e-4 the eigenvector of +5.6e-4 (the curvature along it,
/// differenced from the gradient and from J, is +5.6e-4), which sent the certificate's
/// witness and a saddle's escape along the wrong direction.
pub fn symmetric_eigen(a: &nalgebra::DMatrix<f64>) -> Option<(Vec<f64>, nalgebra::DMatrix<f64>)> {
    let n = a.nrows();
    let fa = faer::Mat::<f64>::from_fn(n, n, |i, j| a[(i.max(j), i.min(j))]);
    let evd = fa.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let values: Vec<f64> = (0..n).map(|i| evd.S()[i]).collect();
    let u = evd.U();
    let vectors = nalgebra::DMatrix::from_fn(n, n, |i, j| u[(i, j)]);
    (values.iter().all(|v| v.is_finite()) && vectors.iter().all(|v| v.is_finite())).then_some((values, vectors))
}

/// `op(a) b op(a)'`-style triple products: `a' m a` (`transpose`) or `a m a'`.
pub fn congruence(a: &nalgebra::DMatrix<f64>, m: &nalgebra::DMatrix<f64>, transpose: bool) -> nalgebra::DMatrix<f64> {
    if transpose {
        mul(&mul(a, true, m, false), false, a, false)
    } else {
        mul(&mul(a, false, m, false), false, a, true)
    }
}

/// `y += alpha * A x` for the column-major `A` (`y.len() x x.len()`): one axpy per
/// column, for the small per-step products that do not batch over time.
#[inline]
pub fn matvec_add(y: &mut [f64], a: &[f64], x: &[f64], alpha: f64) {
    debug_assert_eq!(a.len(), y.len() * x.len());
    for (col, &xj) in a.chunks_exact(y.len()).zip(x) {
        let s = alpha * xj;
        for (yi, aij) in y.iter_mut().zip(col) {
            *yi += s * aij;
        }
    }
}

/// `y += alpha * A' x` for the column-major `A` (`x.len() x y.len()`): one dot per column.
#[inline]
pub fn matvec_t_add(y: &mut [f64], a: &[f64], x: &[f64], alpha: f64) {
    debug_assert_eq!(a.len(), y.len() * x.len());
    for (yj, col) in y.iter_mut().zip(a.chunks_exact(x.len())) {
        *yj += alpha * col.iter().zip(x).map(|(p, q)| p * q).sum::<f64>();
    }
}

/// A column-major view of `cols` columns of height `rows` starting at column `first`.
#[inline]
pub fn columns(data: &[f64], rows: usize, first: usize, cols: usize) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(&data[first * rows..(first + cols) * rows], rows, cols)
}

/// Mutable version of [`columns`].
#[inline]
pub fn columns_mut(data: &mut [f64], rows: usize, first: usize, cols: usize) -> MatMut<'_, f64> {
    MatMut::from_column_major_slice_mut(&mut data[first * rows..(first + cols) * rows], rows, cols)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// nalgebra issue 1109's matrix (nalgebra pairs two of its eigenvalues with each
    /// other's eigenvectors) and a graded one of Hessian-like spread: every pair
    /// satisfies `A v = lambda v` to round-off of `|A|`, the values ascend and the
    /// vectors are orthonormal.
    #[test]
    fn symmetric_eigen_pairs_each_value_with_its_vector() {
        let issue = nalgebra::DMatrix::from_row_slice(
            4,
            4,
            &[
                -19884.07, -10.07188, 11.277279, -188560.63, -10.07188, 12.518197, 1.3770627, -102.97504, 11.277279, 1.3770627, 14.587362,
                113.26099, -188560.63, -102.97504, 113.26099, -1788112.3,
            ],
        );
        let n = 40;
        let q = nalgebra::DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 13) % 17) as f64 - 8.0 + if i == j { 30.0 } else { 0.0 })
            .qr()
            .q();
        let d = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_fn(n, |i, _| {
            (-1.0f64).powi(i as i32) * 10f64.powf(9.0 - 0.3 * i as f64)
        }));
        let graded = &q * d * q.transpose();
        let graded = (&graded + graded.transpose()) * 0.5;
        for a in [issue, graded] {
            let (values, vectors) = symmetric_eigen(&a).expect("converges");
            let size = a.iter().fold(0.0f64, |m, v| m.max(v.abs())) * a.nrows() as f64;
            for (j, &lambda) in values.iter().enumerate() {
                let v = vectors.column(j);
                let r = (&a * v - v * lambda).norm();
                assert!(r <= 1e-13 * size, "pair {j}: |A v - lambda v| = {r:e} against |A| {size:e}");
            }
            assert!(values.windows(2).all(|w| w[0] <= w[1]), "{values:?}");
            let gram = vectors.transpose() * &vectors;
            assert!((gram - nalgebra::DMatrix::<f64>::identity(a.nrows(), a.nrows())).norm() < 1e-12);
        }
    }

    #[test]
    fn gemm_matches_naive_product() {
        let a = ColMat::from_fn(3, 4, |i, j| (i * 4 + j) as f64 - 5.0);
        let b = ColMat::from_fn(4, 2, |i, j| (i as f64) * 0.5 - j as f64);
        let mut c = ColMat::zeros(3, 2);
        gemm(c.view_mut(), false, a.view(), b.view(), 2.0);
        for i in 0..3 {
            for j in 0..2 {
                let want: f64 = (0..4).map(|k| a.get(i, k) * b.get(k, j)).sum::<f64>() * 2.0;
                assert!((c.get(i, j) - want).abs() < 1e-12);
            }
        }
        assert_eq!(a.transpose().get(3, 2), a.get(2, 3));
    }
}
