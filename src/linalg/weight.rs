//! Symmetric weight matrices (Q, R, S) that keep a diagonal as a diagonal.

use super::ColMat;

/// A symmetric positive (semi-)definite weight. Diagonal weights cost O(n) per use.
#[derive(Clone, Debug, PartialEq)]
pub enum SymWeight {
    /// `diag(d)`.
    Diagonal(Vec<f64>),
    /// A full symmetric matrix (column-major).
    Dense(ColMat),
    /// `F' F` for a factor `F` (`r x n`, column-major): positive semidefinite by
    /// construction, and `e' W e = |F e|^2` costs `r n` instead of `n^2` when `r < n`
    /// (e.g. `Q = C1' C1` of a plant with few outputs).
    Factored(ColMat),
}

/// Why a matrix is not an admissible weight.
#[derive(Clone, Debug, PartialEq)]
pub enum WeightDefect {
    NotFinite,
    NotSquare { rows: usize, cols: usize },
    NotSymmetric { i: usize, j: usize, asymmetry: f64 },
    Indefinite { smallest_eigenvalue: f64, definite: bool },
}

impl std::fmt::Display for WeightDefect {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WeightDefect::NotFinite => write!(f, "expected finite numbers, found NaN or infinity"),
            WeightDefect::NotSquare { rows, cols } => write!(f, "expected a square matrix, found {rows}x{cols}"),
            WeightDefect::NotSymmetric { i, j, asymmetry } => {
                write!(
                    f,
                    "expected a symmetric matrix, entries ({i},{j}) and ({j},{i}) differ by {asymmetry:e}"
                )
            }
            WeightDefect::Indefinite {
                smallest_eigenvalue,
                definite,
            } => write!(
                f,
                "expected a positive {}definite matrix, smallest eigenvalue is {smallest_eigenvalue:e}",
                if *definite { "" } else { "semi-" }
            ),
        }
    }
}

impl SymWeight {
    /// `c * I_n`.
    pub fn scaled_identity(n: usize, c: f64) -> Self {
        SymWeight::Diagonal(vec![c; n])
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        match self {
            SymWeight::Diagonal(d) => d.len(),
            SymWeight::Dense(m) => m.rows,
            SymWeight::Factored(f) => f.cols,
        }
    }

    /// `W = F' F`; `definite` asks for `F` of full column rank (checked on `F' F`).
    pub fn from_factor(f: ColMat, definite: bool) -> Result<Self, WeightDefect> {
        if f.data.iter().any(|v| !v.is_finite()) {
            return Err(WeightDefect::NotFinite);
        }
        if definite {
            let w = Self::gram(&f);
            let smallest = nalgebra::SymmetricEigen::new(w.to_nalgebra())
                .eigenvalues
                .iter()
                .cloned()
                .fold(f64::INFINITY, f64::min);
            if smallest <= 1e-12 * w.max_abs().max(f64::MIN_POSITIVE) {
                return Err(WeightDefect::Indefinite {
                    smallest_eigenvalue: smallest,
                    definite,
                });
            }
        }
        Ok(SymWeight::Factored(f))
    }

    /// `F' F`.
    fn gram(f: &ColMat) -> ColMat {
        let mut w = ColMat::zeros(f.cols, f.cols);
        super::gemm(w.view_mut(), false, f.view().transpose(), f.view(), 1.0);
        w
    }

    /// True when every entry is zero (a term with this weight contributes nothing).
    pub fn is_zero(&self) -> bool {
        match self {
            SymWeight::Diagonal(d) => d.iter().all(|v| *v == 0.0),
            SymWeight::Dense(m) | SymWeight::Factored(m) => m.data.iter().all(|v| *v == 0.0),
        }
    }

    /// Checks a full matrix and stores it as diagonal when every off-diagonal entry is zero.
    /// `definite` asks for positive definiteness instead of semi-definiteness.
    pub fn from_matrix(m: ColMat, definite: bool) -> Result<Self, WeightDefect> {
        if m.rows != m.cols {
            return Err(WeightDefect::NotSquare {
                rows: m.rows,
                cols: m.cols,
            });
        }
        if m.data.iter().any(|v| !v.is_finite()) {
            return Err(WeightDefect::NotFinite);
        }
        let n = m.rows;
        let scale = m.max_abs().max(f64::MIN_POSITIVE);
        let mut diagonal = true;
        for j in 0..n {
            for i in 0..j {
                let d = (m.get(i, j) - m.get(j, i)).abs();
                if d > 1e-12 * scale {
                    return Err(WeightDefect::NotSymmetric { i, j, asymmetry: d });
                }
                diagonal &= m.get(i, j) == 0.0 && m.get(j, i) == 0.0;
            }
        }
        if diagonal {
            return Self::from_diagonal((0..n).map(|i| m.get(i, i)).collect(), definite);
        }
        let eig = nalgebra::SymmetricEigen::new(m.to_nalgebra());
        let smallest = eig.eigenvalues.iter().cloned().fold(f64::INFINITY, f64::min);
        let tol = 1e-12 * scale;
        if smallest < -tol || (definite && smallest <= tol) {
            return Err(WeightDefect::Indefinite {
                smallest_eigenvalue: smallest,
                definite,
            });
        }
        Ok(SymWeight::Dense(m))
    }

    /// Checks a diagonal.
    pub fn from_diagonal(d: Vec<f64>, definite: bool) -> Result<Self, WeightDefect> {
        if d.iter().any(|v| !v.is_finite()) {
            return Err(WeightDefect::NotFinite);
        }
        let smallest = d.iter().cloned().fold(f64::INFINITY, f64::min);
        if smallest < 0.0 || (definite && smallest <= 0.0) {
            return Err(WeightDefect::Indefinite {
                smallest_eigenvalue: smallest,
                definite,
            });
        }
        Ok(SymWeight::Diagonal(d))
    }

    /// `v^T W v` (a convenience: it allocates a zero reference; hot paths use
    /// [`SymWeight::quad_shifted`]).
    pub fn quad(&self, v: &[f64]) -> f64 {
        self.quad_shifted(v, &vec![0.0; v.len()])
    }

    /// `(x - r)^T W (x - r)`, without forming `x - r`.
    #[inline]
    pub fn quad_shifted(&self, x: &[f64], r: &[f64]) -> f64 {
        self.form(x, r, |_, _| {})
    }

    /// Returns `(x - r)^T W (x - r)` and adds `scale * 2 W (x - r)` to `g`.
    #[inline]
    pub fn quad_shifted_and_gradient(&self, x: &[f64], r: &[f64], scale: f64, g: &mut [f64]) -> f64 {
        self.form(x, r, |i, we| g[i] += 2.0 * scale * we)
    }

    /// The quadratic form behind both methods above: `e^T W e` with `e = x - r`,
    /// handing `(i, (W e)_i)` to `add` for the gradient. Generic and always inlined,
    /// so each caller gets its own loop.
    #[inline(always)]
    fn form(&self, x: &[f64], r: &[f64], mut add: impl FnMut(usize, f64)) -> f64 {
        // Sums run in LANES independent partial sums (then added once), so they vectorise
        // instead of waiting on one add chain per element.
        const LANES: usize = 8;
        let mut acc = [0.0f64; LANES];
        match self {
            SymWeight::Diagonal(d) => {
                let n = d.len().min(x.len()).min(r.len());
                let (d, x, r) = (&d[..n], &x[..n], &r[..n]);
                let full = n - n % LANES;
                for c in (0..full).step_by(LANES) {
                    let (dc, xc, rc) = (&d[c..c + LANES], &x[c..c + LANES], &r[c..c + LANES]);
                    for l in 0..LANES {
                        let e = xc[l] - rc[l];
                        let we = dc[l] * e;
                        acc[l] += we * e;
                        add(c + l, we);
                    }
                }
                for i in full..n {
                    let e = x[i] - r[i];
                    let we = d[i] * e;
                    acc[i - full] += we * e;
                    add(i, we);
                }
            }
            SymWeight::Factored(f) => {
                // e' F' F e = |F e|^2 in chunks of CHUNK rows of F (no allocation):
                // y = F_c e, then (F' F e)_i gets the chunk's F_c' y.
                const CHUNK: usize = 32;
                let (rows, n) = (f.rows, f.cols);
                for r0 in (0..rows).step_by(CHUNK) {
                    let r1 = (r0 + CHUNK).min(rows);
                    let mut y = [0.0f64; CHUNK];
                    for (j, (xj, rj)) in x.iter().zip(r).enumerate().take(n) {
                        let e = xj - rj;
                        let col = &f.data[j * rows + r0..j * rows + r1];
                        for (yi, a) in y.iter_mut().zip(col) {
                            *yi += a * e;
                        }
                    }
                    for (l, yi) in y[..r1 - r0].iter().enumerate() {
                        acc[l % LANES] += yi * yi;
                    }
                    for j in 0..n {
                        let col = &f.data[j * rows + r0..j * rows + r1];
                        let v: f64 = col.iter().zip(&y).map(|(a, yi)| a * yi).sum();
                        add(j, v);
                    }
                }
            }
            SymWeight::Dense(m) => {
                for (j, ((col, xj), rj)) in m.data.chunks_exact(m.rows).zip(x).zip(r).enumerate() {
                    // W symmetric: column j of W is row j.
                    let mut part = [0.0f64; LANES];
                    for (i, ((a, xi), ri)) in col.iter().zip(x).zip(r).enumerate() {
                        part[i % LANES] += a * (xi - ri);
                    }
                    let wv: f64 = part.iter().sum();
                    acc[j % LANES] += wv * (xj - rj);
                    add(j, wv);
                }
            }
        }
        acc.iter().sum()
    }

    /// The full matrix.
    pub fn to_dense(&self) -> ColMat {
        match self {
            SymWeight::Diagonal(d) => ColMat::from_fn(d.len(), d.len(), |i, j| if i == j { d[i] } else { 0.0 }),
            SymWeight::Dense(m) => m.clone(),
            SymWeight::Factored(f) => Self::gram(f),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_matrices_and_keeps_diagonals() {
        let asym = ColMat {
            rows: 2,
            cols: 2,
            data: vec![1.0, 0.5, 0.0, 1.0],
        };
        assert!(matches!(
            SymWeight::from_matrix(asym, false),
            Err(WeightDefect::NotSymmetric { .. })
        ));
        let indef = ColMat {
            rows: 2,
            cols: 2,
            data: vec![1.0, 2.0, 2.0, 1.0],
        };
        assert!(matches!(SymWeight::from_matrix(indef, false), Err(WeightDefect::Indefinite { .. })));
        let diag = ColMat {
            rows: 2,
            cols: 2,
            data: vec![1.0, 0.0, 0.0, 3.0],
        };
        assert_eq!(SymWeight::from_matrix(diag, true).unwrap(), SymWeight::Diagonal(vec![1.0, 3.0]));
        assert!(SymWeight::from_diagonal(vec![1.0, 0.0], true).is_err());
        assert!(SymWeight::from_diagonal(vec![1.0, 0.0], false).is_ok());
    }

    #[test]
    fn dense_and_diagonal_quadratic_forms_agree_with_their_matrix() {
        let m = ColMat {
            rows: 2,
            cols: 2,
            data: vec![2.0, 0.5, 0.5, 1.0],
        };
        let w = SymWeight::from_matrix(m, true).unwrap();
        let v = [0.3, -1.2];
        let want = 2.0 * 0.09 + 2.0 * 0.5 * 0.3 * -1.2 + 1.44;
        assert!((w.quad(&v) - want).abs() < 1e-14);
        let mut g = [0.0; 2];
        let val = w.quad_shifted_and_gradient(&v, &[0.0; 2], 0.5, &mut g);
        assert!((val - want).abs() < 1e-14);
        assert!((g[0] - (2.0 * 0.3 + 0.5 * -1.2)).abs() < 1e-14);
        assert!((g[1] - (0.5 * 0.3 + -1.2)).abs() < 1e-14);
    }

    /// A factored weight gives the value and gradient of its dense `F' F`, also with more
    /// rows than one chunk.
    #[test]
    fn factored_weight_equals_its_gram_matrix() {
        for rows in [1usize, 3, 40] {
            let f = ColMat::from_fn(rows, 5, |i, j| ((i * 7 + j * 3) % 5) as f64 - 2.0 + 0.1 * i as f64);
            let w = SymWeight::from_factor(f.clone(), false).unwrap();
            let d = SymWeight::from_matrix(w.to_dense(), false).unwrap();
            let (x, r) = ([0.3, -1.0, 2.0, 0.5, -0.2], [0.1, 0.0, -0.3, 0.2, 0.0]);
            let (mut g1, mut g2) = ([0.0; 5], [0.0; 5]);
            let v1 = w.quad_shifted_and_gradient(&x, &r, 0.7, &mut g1);
            let v2 = d.quad_shifted_and_gradient(&x, &r, 0.7, &mut g2);
            assert!((v1 - v2).abs() < 1e-12 * v2.abs(), "{v1} {v2}");
            for (a, b) in g1.iter().zip(&g2) {
                assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()));
            }
        }
        let rank_one = ColMat::from_fn(1, 2, |_, j| j as f64 + 1.0);
        assert!(SymWeight::from_factor(rank_one.clone(), true).is_err());
        assert!(SymWeight::from_factor(rank_one, false).is_ok());
    }
}
