//! Continuous Lyapunov equations `A X + X A' + W = 0` and `A' X + X A + W = 0` by the
//! Bartels-Stewart method on the real Schur form of `A`.
//!
//! With `A = Q T Q'` (Q orthogonal, T upper quasi-triangular: 1x1 and 2x2 diagonal
//! blocks) the first equation becomes `T Y + Y T' + Q' W Q = 0` with `X = Q Y Q'`. Its
//! column blocks `Y_J` (one or two columns, the block structure of T) are found from the
//! last to the first:
//!
//! ```text
//! T Y_J + Y_J T_JJ' = C_J,   C_J = -(Q'WQ)_J - sum_{L > J} Y_L T_JL',
//! ```
//!
//! each by back substitution over the row blocks I of T (a 1x1, 1x2, 2x1 or 2x2
//! Sylvester equation `T_II Y_IJ + Y_IJ T_JJ' = R_IJ` per block, solved as its
//! Kronecker system). The second equation is the first for the flipped matrix
//! `P T' P` (P the reversal permutation, which makes `T'` upper quasi-triangular
//! again). The Schur form is nalgebra's (Francis double-shift QR on the Hessenberg
//! form); both equations with the same `A` share it.
//!
//! `A` is balanced first (`A = D A_b D^-1`, D diagonal with powers of 2, Parlett-Reinsch:
//! exact in floating point), which the QR iteration needs on badly scaled plants; the
//! equations carry over as `A_b Y + Y A_b' + D^-1 W D^-1 = 0`, `X = D Y D`, and
//! `A_b' Z + Z A_b + D W D = 0`, `X = D^-1 Z D^-1`. nalgebra's QR has no exceptional
//! shifts, so on the rare matrix where it stalls the form is retried on `V A_b V` for a
//! fixed Householder reflection `V` (another Hessenberg form of the same matrix).
//!
//! From order [`FAER_ORDER`] on, the Schur form is faer's instead: its blocked Hessenberg
//! reduction and multishift QR with aggressive early deflation (Braman, Byers and
//! Mathias; LAPACK's `dlaqr0`), with the 2x2 blocks standardised (`dlanv2`: each holds a
//! complex pair). nalgebra's unblocked QR is faster below that order and keeps the small
//! problems' figures to the bit; where faer's QR reports no convergence, nalgebra's path
//! above is tried.
//!
//! Reference: R. H. Bartels, G. W. Stewart, Solution of the matrix equation AX + XB = C,
//! Comm. ACM 15 (1972) 820-826; G. H. Golub, C. F. Van Loan, Matrix Computations,
//! 4th ed., section 7.6.3.

use crate::error::{Error, Result};
use crate::linalg::congruence;
use nalgebra::DMatrix;

/// The real Schur form `D^-1 A D = Q T Q'` (D the balancing) with the sizes of T's
/// diagonal blocks.
#[derive(Clone, Debug)]
pub struct Schur {
    q: DMatrix<f64>,
    t: DMatrix<f64>,
    /// `(first index, size)` of each diagonal block, size 1 or 2.
    blocks: Vec<(usize, usize)>,
    /// The balancing's diagonal D.
    d: Vec<f64>,
}

/// Iterations of the Schur QR at most (nalgebra's limit per eigenvalue is this over n).
const MAX_QR_ITERATIONS: usize = 100_000;

/// Order from which the real Schur form is faer's multishift QR rather than nalgebra's
/// Francis QR. Measured by `cargo bench --bench evaluation -- schur` (random stable
/// dense matrices, balancing + Schur form with vectors, one thread, 2 cores; medians,
/// faer against nalgebra): 1.51 against 0.86 ms at order 64, 3.10 against 3.24 ms at 96,
/// 5.90 against 6.24 ms at 128, 29.0 against 82.6 ms at 256 (on another machine with
/// another generator, 2.2/1.3, 4.6/3.6, 8.2/9.8 and 53/102 ms): even at 96, ahead from
/// 128 on.
pub const FAER_ORDER: usize = 128;

/// Which QR iteration computes the real Schur form.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SchurAlgorithm {
    /// nalgebra's below [`FAER_ORDER`], faer's from it on (what [`Schur::new`] uses).
    Auto,
    /// nalgebra's Francis double-shift QR (unblocked), at every order.
    Francis,
    /// faer's multishift QR with aggressive early deflation, at every order from 2 on
    /// (nalgebra's where it reports no convergence).
    Multishift,
}

impl Schur {
    /// The real Schur form of a square matrix with finite entries.
    pub fn new(a: &DMatrix<f64>) -> Result<Self> {
        Self::with_algorithm(a, SchurAlgorithm::Auto)
    }

    /// The real Schur form by a chosen QR iteration (for comparisons and benchmarks; the
    /// Lyapunov solves are the same whatever the choice).
    pub fn with_algorithm(a: &DMatrix<f64>, algorithm: SchurAlgorithm) -> Result<Self> {
        let n = a.nrows();
        if a.ncols() != n {
            return Err(Error::shape("Schur form", "a square matrix", format!("{}x{}", n, a.ncols())));
        }
        if a.iter().any(|v| !v.is_finite()) {
            return Err(Error::Solver("Schur form: the matrix has entries that are not finite".into()));
        }
        let mut ab = a.clone();
        let d = nalgebra::linalg::balancing::balance_parlett_reinsch(&mut ab).as_slice().to_vec();
        let (q, t) = real_schur(&ab, algorithm)
            .ok_or_else(|| Error::Solver(format!("Schur form of a {n}x{n} matrix: the QR iteration did not converge")))?;
        let mut blocks = Vec::new();
        let mut i = 0;
        while i < n {
            let size = if i + 1 < n && t[(i + 1, i)] != 0.0 { 2 } else { 1 };
            if size == 2 && i + 2 < n && t[(i + 2, i + 1)] != 0.0 {
                return Err(Error::Solver(format!(
                    "Schur form: block at {i} is larger than 2x2 (no convergence)"
                )));
            }
            blocks.push((i, size));
            i += size;
        }
        Ok(Schur { q, t, blocks, d })
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.t.nrows()
    }

    /// The eigenvalues `(re, im)`, block by block.
    pub fn eigenvalues(&self) -> Vec<(f64, f64)> {
        let t = &self.t;
        let mut out = Vec::with_capacity(self.dim());
        for &(i, size) in &self.blocks {
            if size == 1 {
                out.push((t[(i, i)], 0.0));
            } else {
                let (a, b, c, d) = (t[(i, i)], t[(i, i + 1)], t[(i + 1, i)], t[(i + 1, i + 1)]);
                let mean = 0.5 * (a + d);
                let disc = 0.25 * (a - d) * (a - d) + b * c;
                if disc >= 0.0 {
                    out.push((mean + disc.sqrt(), 0.0));
                    out.push((mean - disc.sqrt(), 0.0));
                } else {
                    out.push((mean, (-disc).sqrt()));
                    out.push((mean, -(-disc).sqrt()));
                }
            }
        }
        out
    }

    /// The largest real part of an eigenvalue.
    pub fn abscissa(&self) -> f64 {
        self.eigenvalues().iter().map(|e| e.0).fold(f64::NEG_INFINITY, f64::max)
    }

    /// `diag(s) M diag(s)` for the scaling `s_i = d_i^power` (power +1 or -1).
    fn scaled(&self, m: &DMatrix<f64>, power: i32) -> DMatrix<f64> {
        let s: Vec<f64> = self.d.iter().map(|v| v.powi(power)).collect();
        DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| s[i] * m[(i, j)] * s[j])
    }

    /// X with `A X + X A' + W = 0` (W symmetric; X is then symmetric).
    pub fn solve(&self, w: &DMatrix<f64>) -> DMatrix<f64> {
        let wt = congruence(&self.q, &self.scaled(w, -1), true);
        let y = solve_triangular(&self.t, &self.blocks, &(-wt));
        symmetric(self.scaled(&congruence(&self.q, &y, false), 1))
    }

    /// X with `A' X + X A + W = 0` (W symmetric).
    pub fn solve_transposed(&self, w: &DMatrix<f64>) -> DMatrix<f64> {
        let n = self.dim();
        // P T' P is upper quasi-triangular with the blocks in reverse order.
        let flip = |m: &DMatrix<f64>| DMatrix::from_fn(n, n, |i, j| m[(n - 1 - i, n - 1 - j)]);
        let tf = DMatrix::from_fn(n, n, |i, j| self.t[(n - 1 - j, n - 1 - i)]);
        let blocks: Vec<(usize, usize)> = self.blocks.iter().rev().map(|&(i, s)| (n - i - s, s)).collect();
        let wt = congruence(&self.q, &self.scaled(w, 1), true);
        let y = flip(&solve_triangular(&tf, &blocks, &flip(&(-wt))));
        symmetric(self.scaled(&congruence(&self.q, &y, false), -1))
    }
}

/// The real Schur form `(Q, T)` of `a`: faer's from [`FAER_ORDER`] on (or at every
/// order if asked), else (or where faer's QR does not converge) nalgebra's.
fn real_schur(a: &DMatrix<f64>, algorithm: SchurAlgorithm) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let n = a.nrows();
    let faer = match algorithm {
        SchurAlgorithm::Auto => n >= FAER_ORDER,
        SchurAlgorithm::Francis => false,
        SchurAlgorithm::Multishift => true,
    };
    if faer {
        if let Some(qt) = faer_real_schur(a) {
            return Some(qt);
        }
    }
    nalgebra_real_schur(a)
}

/// The real Schur form by faer's blocked Hessenberg reduction `A = U H U'` and its
/// multishift QR on H (accumulating Z = U Q); None when the QR does not converge.
fn faer_real_schur(a: &DMatrix<f64>) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    use faer_schur::dyn_stack::{GlobalPodBuffer, PodStack};
    use faer_schur::linalg::evd::{self, hessenberg, hessenberg_real_evd, ComputeVectors};
    use faer_schur::linalg::householder::apply_block_householder_sequence_on_the_right_in_place_with_conj;
    use faer_schur::reborrow::ReborrowMut;
    use faer_schur::{Conj, Mat, Parallelism};
    let n = a.nrows();
    if n < 2 {
        return None;
    }
    let par = Parallelism::None;
    let params = evd::EvdParams::default();
    // The eigendecomposition's workspace covers both steps below.
    let req = evd::compute_evd_req::<f64>(n, ComputeVectors::Yes, par, params).ok()?;
    let mut buffer = GlobalPodBuffer::try_new(req).ok()?;
    let mut stack = PodStack::new(&mut buffer);
    let block = faer_schur::linalg::qr::no_pivoting::compute::recommended_blocksize::<f64>(n - 1, n - 1);
    let mut h = Mat::<f64>::from_fn(n, n, |i, j| a[(i, j)]);
    let mut z = Mat::<f64>::identity(n, n);
    let mut householder = Mat::<f64>::zeros(block, n - 1);
    hessenberg::make_hessenberg_in_place(h.as_mut(), householder.as_mut().transpose_mut(), par, stack.rb_mut());
    apply_block_householder_sequence_on_the_right_in_place_with_conj(
        h.as_ref().submatrix(1, 0, n - 1, n - 1),
        householder.as_ref(),
        Conj::No,
        z.as_mut().submatrix_mut(1, 1, n - 1, n - 1),
        par,
        stack.rb_mut(),
    );
    // The reduction leaves its reflectors below the subdiagonal, and the QR uses that
    // space as workspace: zeroed before and after.
    let clear = |h: &mut Mat<f64>| {
        for j in 0..n {
            for i in j + 2..n {
                h.write(i, j, 0.0);
            }
        }
    };
    clear(&mut h);
    let mut re = Mat::<f64>::zeros(n, 1);
    let mut im = Mat::<f64>::zeros(n, 1);
    let (info, _, _) = hessenberg_real_evd::multishift_qr(
        true,
        h.as_mut(),
        Some(z.as_mut()),
        re.as_mut().col_mut(0),
        im.as_mut().col_mut(0),
        0,
        n,
        f64::EPSILON,
        f64::MIN_POSITIVE,
        par,
        stack.rb_mut(),
        params,
    );
    if info != 0 {
        return None;
    }
    clear(&mut h);
    let q = DMatrix::from_fn(n, n, |i, j| z.read(i, j));
    let t = DMatrix::from_fn(n, n, |i, j| h.read(i, j));
    (q.iter().chain(t.iter()).all(|v| v.is_finite())).then_some((q, t))
}

/// nalgebra's real Schur form `(Q, T)` of `a`; where its QR iteration stalls, the form
/// of `V a V` for a fixed Householder reflection V, mapped back (`Q <- V Q`).
fn nalgebra_real_schur(a: &DMatrix<f64>) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let n = a.nrows();
    if let Some(s) = nalgebra::linalg::Schur::try_new(a.clone(), f64::EPSILON, MAX_QR_ITERATIONS) {
        return Some(s.unpack());
    }
    for attempt in 1..=3u32 {
        // v_i = cos(attempt (i + 1)): a fixed, dense, deterministic direction.
        let v = nalgebra::DVector::from_fn(n, |i, _| (f64::from(attempt) * (i as f64 + 1.0)).cos());
        let v = &v / v.norm();
        let refl = DMatrix::<f64>::identity(n, n) - &v * v.transpose() * 2.0;
        let rotated = congruence(&refl, a, false);
        if let Some(s) = nalgebra::linalg::Schur::try_new(rotated, f64::EPSILON, MAX_QR_ITERATIONS) {
            let (q, t) = s.unpack();
            return Some((crate::linalg::mul(&refl, false, &q, false), t));
        }
    }
    None
}

fn symmetric(x: DMatrix<f64>) -> DMatrix<f64> {
    (&x + x.transpose()) * 0.5
}

/// Y with `T Y + Y T' = C` for T upper quasi-triangular with diagonal blocks `blocks`.
fn solve_triangular(t: &DMatrix<f64>, blocks: &[(usize, usize)], c: &DMatrix<f64>) -> DMatrix<f64> {
    let n = t.nrows();
    let mut y = DMatrix::<f64>::zeros(n, n);
    // rhs holds C minus the contributions of the column blocks solved so far.
    let mut rhs = c.clone();
    for &(j0, sj) in blocks.iter().rev() {
        // Back substitution over the row blocks: T_II Y_IJ + Y_IJ T_JJ' = R_IJ.
        let tjj = [
            [t[(j0, j0)], if sj == 2 { t[(j0, j0 + 1)] } else { 0.0 }],
            [
                if sj == 2 { t[(j0 + 1, j0)] } else { 0.0 },
                if sj == 2 { t[(j0 + 1, j0 + 1)] } else { 0.0 },
            ],
        ];
        for &(i0, si) in blocks.iter().rev() {
            let r = |a: usize, b: usize| rhs[(i0 + a, j0 + b)];
            let sol = sylvester_small(t, i0, si, &tjj, sj, &r);
            for a in 0..si {
                for b in 0..sj {
                    y[(i0 + a, j0 + b)] = sol[a][b];
                }
            }
            // Rows above block I: R_KJ -= T_KI Y_IJ (column-oriented, K < i0).
            for b in 0..sj {
                for a in 0..si {
                    let v = sol[a][b];
                    if v != 0.0 {
                        let col = t.column(i0 + a);
                        let mut target = rhs.column_mut(j0 + b);
                        for k in 0..i0 {
                            target[k] -= col[k] * v;
                        }
                    }
                }
            }
        }
        // Column blocks to the left: C_L -= Y_J T_LJ' for L < J, i.e. column l of rhs
        // loses sum_b Y[:, j0+b] T[l, j0+b].
        for b in 0..sj {
            let yb = y.column(j0 + b).clone_owned();
            for l in 0..j0 {
                let tl = t[(l, j0 + b)];
                if tl != 0.0 {
                    let mut target = rhs.column_mut(l);
                    target.axpy(-tl, &yb, 1.0);
                }
            }
        }
    }
    y
}

/// Solves `T_II Z + Z B' = R` for the `si x sj` block Z (si, sj in {1, 2}), with
/// `T_II = t[i0.., i0..]` and `B = tjj` (the `sj x sj` block `T_JJ`), by the Kronecker
/// system `(I (x) T_II + B (x) I) vec(Z) = vec(R)` with partial pivoting.
fn sylvester_small(
    t: &DMatrix<f64>,
    i0: usize,
    si: usize,
    tjj: &[[f64; 2]; 2],
    sj: usize,
    r: &dyn Fn(usize, usize) -> f64,
) -> [[f64; 2]; 2] {
    let m = si * sj;
    let mut a = [[0.0f64; 5]; 4];
    // Unknown z(p, q) at index p + q * si; equation (p, q):
    // sum_k T_II[p][k] z(k, q) + sum_l z(p, l) B[q][l] = R[p][q].
    for q in 0..sj {
        for p in 0..si {
            let row = p + q * si;
            for k in 0..si {
                a[row][k + q * si] += t[(i0 + p, i0 + k)];
            }
            for l in 0..sj {
                a[row][p + l * si] += tjj[q][l];
            }
            a[row][4] = r(p, q);
        }
    }
    // Gaussian elimination with partial pivoting on the m x m system.
    for col in 0..m {
        let piv = (col..m).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs())).unwrap_or(col);
        a.swap(col, piv);
        let d = a[col][col];
        // A singular block means T_II and -T_JJ share an eigenvalue (lambda_i + lambda_j = 0):
        // the equation has no unique solution; the division below then gives inf/NaN,
        // which the caller sees in J (never the case for a Hurwitz A).
        for row in col + 1..m {
            let f = a[row][col] / d;
            for k in col..m {
                a[row][k] -= f * a[col][k];
            }
            a[row][4] -= f * a[col][4];
        }
    }
    let mut z = [0.0f64; 4];
    for row in (0..m).rev() {
        let mut s = a[row][4];
        for k in row + 1..m {
            s -= a[row][k] * z[k];
        }
        z[row] = s / a[row][row];
    }
    let mut out = [[0.0; 2]; 2];
    for q in 0..sj {
        for p in 0..si {
            out[p][q] = z[p + q * si];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    /// The Kronecker-product solve `(I (x) A + A (x) I) vec(X) = -vec(W)`, independent of
    /// the Schur form.
    fn kronecker(a: &DMatrix<f64>, w: &DMatrix<f64>) -> DMatrix<f64> {
        let n = a.nrows();
        let eye = DMatrix::<f64>::identity(n, n);
        let k = eye.kronecker(a) + a.kronecker(&eye);
        let rhs = -nalgebra::DVector::from_column_slice(w.as_slice());
        let x = k.lu().solve(&rhs).expect("nonsingular Kronecker system");
        DMatrix::from_column_slice(n, n, x.as_slice())
    }

    /// Both equations against the Kronecker solve on random stable matrices with real and
    /// complex eigenvalues (so 1x1 and 2x2 blocks meet in every combination).
    #[test]
    fn bartels_stewart_matches_the_kronecker_solve() {
        let mut seed = 3u64;
        for n in [1usize, 2, 3, 5, 8, 13] {
            let a0 = DMatrix::from_fn(n, n, |_, _| lcg(&mut seed));
            let shift = a0.complex_eigenvalues().iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max) + 0.5;
            let a = &a0 - DMatrix::<f64>::identity(n, n) * shift;
            let f = DMatrix::from_fn(n, n, |_, _| lcg(&mut seed));
            let w = &f * f.transpose();
            let s = Schur::new(&a).unwrap();
            assert!(s.abscissa() < 0.0);
            let x = s.solve(&w);
            let want = kronecker(&a, &w);
            assert!((&x - &want).amax() <= 1e-10 * want.amax(), "n = {n}: {}", (&x - &want).amax());
            let xt = s.solve_transposed(&w);
            let want_t = kronecker(&a.transpose(), &w);
            assert!((&xt - &want_t).amax() <= 1e-10 * want_t.amax(), "n = {n} (transposed)");
            let residual = &a * &x + &x * a.transpose() + &w;
            assert!(residual.amax() <= 1e-11 * w.amax() * (1.0 + a.amax()));
        }
    }

    /// faer's multishift QR and nalgebra's Francis QR: different Schur forms, the same
    /// eigenvalues and Lyapunov solutions, on random stable matrices either side of
    /// FAER_ORDER; each form orthogonal and reproducing the balanced matrix.
    #[test]
    fn both_schur_algorithms_give_the_same_solutions() {
        let mut seed = 11u64;
        for n in [40usize, FAER_ORDER + 22] {
            let a0 = DMatrix::from_fn(n, n, |_, _| lcg(&mut seed));
            let shift = a0.complex_eigenvalues().iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max) + 0.5;
            let a = &a0 - DMatrix::<f64>::identity(n, n) * shift;
            let f = DMatrix::from_fn(n, n, |_, _| lcg(&mut seed));
            let w = &f * f.transpose();
            let forms: Vec<Schur> = [SchurAlgorithm::Francis, SchurAlgorithm::Multishift]
                .into_iter()
                .map(|alg| Schur::with_algorithm(&a, alg).unwrap())
                .collect();
            let mut solutions = Vec::new();
            let mut spectra = Vec::new();
            for s in &forms {
                let eye = DMatrix::<f64>::identity(n, n);
                assert!((s.q.transpose() * &s.q - eye).amax() <= 1e-12, "n = {n}: Q not orthogonal");
                let balanced = DMatrix::from_fn(n, n, |i, j| a[(i, j)] * s.d[j] / s.d[i]);
                let back = &s.q * &s.t * s.q.transpose();
                assert!((back - &balanced).amax() <= 1e-12 * balanced.amax(), "n = {n}: Q T Q' is not A");
                for &(i, size) in &s.blocks {
                    assert!(
                        (i + size..n).all(|r| (i..i + size).all(|c| s.t[(r, c)] == 0.0)),
                        "n = {n}: T not quasi-triangular"
                    );
                }
                let x = s.solve(&w);
                let residual = &a * &x + &x * a.transpose() + &w;
                assert!(
                    residual.amax() <= 1e-11 * w.amax() * (1.0 + a.amax()),
                    "n = {n}: residual {}",
                    residual.amax()
                );
                let xt = s.solve_transposed(&w);
                let residual = a.transpose() * &xt + &xt * &a + &w;
                assert!(
                    residual.amax() <= 1e-11 * w.amax() * (1.0 + a.amax()),
                    "n = {n}: transposed residual {}",
                    residual.amax()
                );
                let mut ev = s.eigenvalues();
                ev.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.total_cmp(&q.1)));
                spectra.push(ev);
                solutions.push((x, xt));
            }
            let (x0, xt0) = &solutions[0];
            let (x1, xt1) = &solutions[1];
            assert!((x0 - x1).amax() <= 1e-10 * x0.amax(), "n = {n}: {}", (x0 - x1).amax());
            assert!((xt0 - xt1).amax() <= 1e-10 * xt0.amax(), "n = {n} (transposed)");
            for (p, q) in spectra[0].iter().zip(&spectra[1]) {
                assert!(
                    (p.0 - q.0).abs() <= 1e-9 && (p.1 - q.1).abs() <= 1e-9,
                    "n = {n}: eigenvalues {p:?} and {q:?}"
                );
            }
            // Schur::new takes the faer form from FAER_ORDER on, nalgebra's below it.
            let auto = Schur::new(&a).unwrap();
            let expected = if n >= FAER_ORDER { &forms[1] } else { &forms[0] };
            assert_eq!(auto.t, expected.t, "n = {n}");
        }
    }

    #[test]
    fn eigenvalues_of_blocks() {
        // Rotation-like block with eigenvalues -1 +- 2i, and a real eigenvalue -3.
        let a = DMatrix::from_row_slice(3, 3, &[-1.0, 2.0, 0.5, -2.0, -1.0, 0.0, 0.0, 0.0, -3.0]);
        let s = Schur::new(&a).unwrap();
        let mut ev = s.eigenvalues();
        ev.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.total_cmp(&q.1)));
        assert!((ev[0].0 + 3.0).abs() < 1e-12 && ev[0].1 == 0.0);
        assert!((ev[1].0 + 1.0).abs() < 1e-12 && (ev[1].1 + 2.0).abs() < 1e-12);
        assert!((s.abscissa() + 1.0).abs() < 1e-12);
        assert!(Schur::new(&DMatrix::from_element(2, 2, f64::NAN)).is_err());
    }
}
