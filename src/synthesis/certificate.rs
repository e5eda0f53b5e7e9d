//! What a design is: a certificate of stationarity and curvature for a gain.
//!
//! For the free entries `p` of a gain it reports the gradient norm (absolute, and
//! relative to a reference such as the first iterate's), the *flat* entries (those
//! acting on outputs that no start excites: `J` does not depend on them at all, so
//! their rows and columns of the Hessian are exactly zero), and the extreme eigenvalues
//! of the Hessian on the other entries, from Hessian-vector products:
//!
//! - exact, when the non-flat dimension is at most [`DENSE_LIMIT`]: the Hessian is
//!   formed column by column (`H e_i`), symmetrised and decomposed (faer's
//!   symmetric eigensolver);
//! - otherwise by Lanczos with full reorthogonalisation over [`LANCZOS_STEPS`] steps
//!   from a fixed start vector: the extreme Ritz values, which bracket the spectrum from
//!   inside (so `lambda_min` may be an overestimate: a `local minimum` verdict there is
//!   "no negative curvature found").
//!
//! The verdict:
//! - `not stationary`: relative gradient above `gradient_tolerance` (default 1e-6);
//! - `saddle`: stationary, but `lambda_min < -CURVATURE_TOLERANCE max|lambda|`, or a
//!   smaller negative `lambda_min` whose eigenvector is a *witness*: the cost's second
//!   difference along it is negative beyond round-off (the design can be improved along
//!   the eigenvector; the relative
//!   tolerance alone would let a large unrelated `lambda_max` hide real negative
//!   curvature: Table I start 0's saddle at J = 160.5421 has `lambda_min` -0.0057 against
//!   `lambda_max` 3.3e5 at bfgs's end point and 1.8e7 at newton-tr's);
//! - `scaling descent`: stationary and no negative curvature found, but on a robot team
//!   whose plant and starts have the symmetry of [`super::scaling`], `J` falls beyond
//!   round-off along the formation scaling (at `e` = 0.999: beyond `2 WITNESS_DECREASE
//!   |J|`); the design is no local minimum and the descent leads to infinite gain.
//!   Negative curvature decides first, so that a saddle is left along it (`synthesize
//!   --certify`); the scaling's figures stand beside either verdict. Table I start 0 at
//!   J = 159.978345 (below) has `lambda_min` -0.0096 inside its resolution, so the
//!   curvature alone calls it a local minimum; the scaling lowers J by 4.2e-5 at `e` =
//!   0.999;
//! - `local minimum`: stationary and `lambda_min >= -CURVATURE_TOLERANCE max|lambda|`
//!   on the non-flat subspace.
//!
//! Beside the verdict, the curvature on the *excited* directions: with `Sigma = sum over
//! starts and grid points of y_k y_k'` (the outputs' Gram matrix along the trajectories),
//! a gain change `dK` moves the inputs by `dK y_k`, so row `i` of `dK` acts through
//! `Sigma` restricted to that row's free columns. Its eigenvectors with eigenvalues above
//! [`EXCITED_TOLERANCE`] `lambda_max(Sigma)` span the directions the trajectories excite
//! (outputs moving at more than 1e-7 of the strongest amplitude); `lambda_min_excited` is
//! the smallest eigenvalue of the Hessian on them (exact up to [`DENSE_LIMIT`], else
//! Lanczos; Cauchy interlacing puts it at or above `lambda_min`). It does not change
//! the verdict; it says where the negative curvature of a saddle lives. Table I start
//! 0's saddle at J = 160.5421 as gauss-newton ends there: the trajectory moves in 3 of
//! the 27 state directions above the threshold, the Hessian on the 54 gain directions
//! acting on them is positive (8.2 to 3.3e5), and `lambda_min` -5.7e-3 lies on gains
//! acting on states moved at about 1e-8 of the strongest amplitude. As newton-tr ends
//! there, a 4th direction is just above the threshold and `lambda_min_excited` is
//! -4.4e-3: the split is a measurement at a threshold, not a second verdict.
//!
//! And the gradient's own round-off, measured rather than assumed
//! ([`gradient_round_off`]): along a fixed unit direction `v`, the central difference of
//! the computed gradient against the exact product `H v`,
//! `min over eps of |g(p + eps v) - g(p - eps v) - 2 eps H v| / sqrt(2)`, `eps` in
//! [`ROUND_OFF_STEPS`] times `max(1, |p|)`. Two independent errors of size `sigma`
//! differ by about `sqrt(2) sigma`. The steps are small enough that on IV-C the
//! difference formula's own error (`eps^2` times the third derivative) is below the
//! round-off; where it is not (Table I start 0 at J = 160.3029, see
//! [`ROUND_OFF_STEPS`]) the estimate is an overestimate. Where the Hessian is very stiff (a mode the start barely excites,
//! made unstable: IV-C's newton-tr end has `lambda_max` 1e14) the round-off is of the
//! size of a 1e-6 relative gradient, so no smaller gradient can be resolved there; the
//! certificate says so beside the verdict instead of leaving "not stationary" to read
//! as "not converged yet". It does not change the verdict.
//!
//! A design on `J_inf` ([`certify_infinite`]) has the same certificate with two
//! changes: the excited directions come from the outputs' Gramian over the infinite
//! horizon, `C L C'` with `A_cl L + L A_cl' + W = 0` (the trajectories' Gram matrix as
//! the horizon grows), and there is no formation scaling (`J_inf` is for LTI plants with
//! quadratic costs). Its flat entries are found as `J_h`'s, from the excited states.
//!
//! And the Hessian's own error, on the dense path: `hessian_asymmetry = |(H - H')/2|_2`
//! of the formed matrix (see `asymmetry`), the resolution of its eigenvalues up to a
//! factor of order one. On the stiff points past the paper problems' saddles it is far
//! below the verdict's band `CURVATURE_TOLERANCE max|lambda|` and of the size of
//! `lambda_min`: Table I start 0 at J = 159.978345 (gauss-newton from K = 0, 400
//! iterations, then 5 from a fresh damping) has `lambda_min` -0.0096, resolution 0.0073,
//! band 2.1e3; IV-C at J = 9.520414 (newton-tr from K = 0, iteration 913) `lambda_min`
//! -0.11, resolution 0.32, band 7.7e4 (nalgebra's eigensolver, used before faer's, gave
//! -0.022 there: two solvers' eigenvalues of a matrix of norm 7.7e13 differ by about
//! its round-off, inside the resolution). There a `local minimum` verdict means "no
//! negative curvature resolved" (IV-C's start turns the goal formation, so the
//! formation scaling does not apply to it). It does not change the verdict either.

use crate::cost::Curvature;
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::objective::{FeedbackGain, InfiniteHorizon, NonlinearFeedback, Objective};
use crate::problem::Problem;
use crate::solvers::StopToken;

use super::scaling::{formation_scaling, Scaling};

/// Non-flat dimension up to which the Hessian is formed and decomposed exactly
/// (Table I: 486 entries, about 1000 evaluations' worth of products).
pub const DENSE_LIMIT: usize = 600;

/// The default bound on the relative gradient of a stationary design (`trajbench
/// certify`, `synthesize --certify`, a sweep's verdicts, `compare`).
pub const GRADIENT_TOLERANCE: f64 = 1e-6;

/// Eigenvalues of the outputs' Gram matrix above `EXCITED_TOLERANCE` times its largest
/// count as excited (amplitudes above 1e-7 of the strongest); see the module docs.
pub const EXCITED_TOLERANCE: f64 = 1e-14;

/// Central-difference steps of [`gradient_round_off`], relative to `max(1, |p|)`.
/// Measured (`|g(p + eps v) - g(p - eps v) - 2 eps H v|` along one random direction, at
/// eps = 1e-6 / 1e-8 / 1e-10 / 1e-12): on IV-C at newton-tr's end (J = 9.521128,
/// lambda_max 1e14) 1.8e3 / 0.028 / 0.021 / 0.030, so truncation has gone by 1e-8; on
/// Table I start 0 at J = 160.3029 (lambda_max 1.4e15) 1.1e7 / 12 / 1.2 / 0.45, still
/// falling at 1e-12: there the estimate is partly truncation, an overestimate. Steps
/// below 1e-12 |p| approach the entries' ulps.
pub const ROUND_OFF_STEPS: [f64; 3] = [1e-10, 1e-11, 1e-12];

/// The seed of [`gradient_round_off`]'s direction (any fixed seed: the estimate is a
/// measurement, and the same gain gives the same figure).
const ROUND_OFF_SEED: u64 = 20261217;

/// A measured estimate of the absolute round-off of the computed gradient at `p`; see
/// the module docs. Costs 2 [`ROUND_OFF_STEPS`]`.len()` evaluations and one product.
pub fn gradient_round_off<O: Objective + ?Sized>(obj: &O, p: &[f64]) -> Result<f64> {
    use rand::{Rng, SeedableRng};
    let n = p.len();
    if n == 0 {
        return Ok(0.0);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(ROUND_OFF_SEED);
    let mut v: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..=1.0)).collect();
    let vn = dot(&v, &v).sqrt().max(f64::MIN_POSITIVE);
    v.iter_mut().for_each(|x| *x /= vn);
    let mut hv = vec![0.0; n];
    obj.hessian_product(p, &v, &mut hv, Curvature::Exact)?;
    let scale = dot(p, p).sqrt().max(1.0);
    let (mut gp, mut gm) = (vec![0.0; n], vec![0.0; n]);
    let mut best = f64::INFINITY;
    for step in ROUND_OFF_STEPS {
        let eps = step * scale;
        let plus: Vec<f64> = p.iter().zip(&v).map(|(a, b)| a + eps * b).collect();
        let minus: Vec<f64> = p.iter().zip(&v).map(|(a, b)| a - eps * b).collect();
        let (cp, cm) = (obj.cost_and_gradient(&plus, &mut gp), obj.cost_and_gradient(&minus, &mut gm));
        if !(cp.is_finite() && cm.is_finite()) {
            continue;
        }
        let e: f64 = gp
            .iter()
            .zip(&gm)
            .zip(&hv)
            .map(|((a, b), h)| (a - b - 2.0 * eps * h).powi(2))
            .sum::<f64>()
            .sqrt();
        best = best.min(e / std::f64::consts::SQRT_2);
    }
    Ok(if best.is_finite() { best } else { f64::NAN })
}

/// Lanczos steps above [`DENSE_LIMIT`].
pub const LANCZOS_STEPS: usize = 60;

/// Eigenvalues above `-CURVATURE_TOLERANCE max|lambda|` count as non-negative (the
/// round-off of Hessian-vector products is about 1e-12 relative).
pub const CURVATURE_TOLERANCE: f64 = 1e-9;

/// How the eigenvalues were found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Eigen {
    Dense,
    Lanczos,
    /// Not computed: the gradient test already says `not stationary`
    /// ([`Hessian::IfStationary`]); `lambda_min` and `lambda_max` are NaN.
    Skipped,
}

/// When [`certify_with`] forms the Hessian's eigenvalues.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hessian {
    /// Always (`trajbench certify`: the curvature of a non-stationary gain is a
    /// diagnostic too).
    Always,
    /// Only when the gradient test passes: the verdict of a non-stationary design needs
    /// one evaluation, not hundreds of products (a sweep's `runs.csv`).
    IfStationary,
}

/// A gradient norm within this factor of its measured round-off, or a negative
/// `lambda_min` within it of the Hessian's measured error, is at the resolution of double
/// precision there (`trajbench certify` and the comparison say so).
pub const ROUND_OFF_MARGIN: f64 = 10.0;

/// A design's certificate.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Certificate {
    /// The cost certified: `J_h` (finite horizon) or `J_inf`.
    pub objective: &'static str,
    pub cost: f64,
    pub gradient_norm: f64,
    /// `|g| / reference`, the reference being the larger of the first iterate's
    /// gradient norm (when known) and `|J| / max(1, |p|)`, the gradient of a cost that
    /// halves over a unit relative change of the gain ([`gradient_reference`]).
    pub relative_gradient: f64,
    /// Free entries of the gain.
    pub free: usize,
    /// Free entries on which J does not depend at all.
    pub flat: usize,
    pub lambda_min: f64,
    pub lambda_max: f64,
    /// The dimension of the excited directions of the free entries (see the module docs).
    pub excited: usize,
    /// The smallest eigenvalue of the Hessian on the excited directions (NaN when the
    /// Hessian is not formed).
    pub lambda_min_excited: f64,
    /// Negative eigenvalues below the tolerance (exact path only).
    pub negative: Option<usize>,
    /// The measured absolute round-off of the computed gradient ([`gradient_round_off`];
    /// NaN when the Hessian is not formed).
    pub gradient_round_off: f64,
    /// `|(H - H')/2|_2` of the formed Hessian on the non-flat entries: the measured
    /// error of its eigenvalues, up to a factor of order one (dense path only, else NaN;
    /// see the module docs).
    pub hessian_asymmetry: f64,
    pub eigen: Eigen,
    /// Hessian-vector products used.
    pub products: usize,
    pub verdict: Verdict,
    /// A unit direction of most negative curvature on the free entries (zero on the flat
    /// ones), when one below the tolerance was found: the way out of a saddle.
    #[serde(skip)]
    pub descent: Option<Vec<f64>>,
    /// When `lambda_min` is negative but inside the tolerance: the step length along its
    /// eigenvector at which the cost's second difference is resolved and negative (see
    /// [`WITNESS_DECREASE`]),
    /// which makes the verdict `saddle`.
    pub witness: Option<f64>,
    /// `J` along the formation scaling, where it applies (a robot team whose plant and
    /// starts have the symmetry of [`super::scaling`]; `None` elsewhere, and when the
    /// Hessian is skipped).
    pub scaling: Option<Scaling>,
}

impl Certificate {
    /// True when `lambda_min` is negative but within [`ROUND_OFF_MARGIN`] of the formed
    /// Hessian's measured error: its sign is not resolved in double precision (a verdict
    /// of `local minimum` then has a negative `lambda_min` that is round-off).
    pub fn sign_unresolved(&self) -> bool {
        self.lambda_min < 0.0 && -self.lambda_min <= ROUND_OFF_MARGIN * self.hessian_asymmetry
    }
}

/// See the module docs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Verdict {
    #[serde(rename = "local minimum")]
    LocalMinimum,
    #[serde(rename = "saddle")]
    Saddle,
    /// Stationary to the gradient test and without negative curvature found, but `J`
    /// falls along the formation scaling ([`super::scaling`]): no local minimum, and the
    /// descent leads to infinite gain.
    #[serde(rename = "scaling descent")]
    ScalingDescent,
    #[serde(rename = "not stationary")]
    NotStationary,
}

impl Verdict {
    pub fn name(self) -> &'static str {
        match self {
            Verdict::LocalMinimum => "local minimum",
            Verdict::Saddle => "saddle",
            Verdict::ScalingDescent => "scaling descent",
            Verdict::NotStationary => "not stationary",
        }
    }
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The free entries (indices into the parameter vector) of `fb` that act on an output
/// no start excites under `gain`: column j of K multiplies `y_j = C_j e`, which stays
/// zero when `C_j` vanishes on every excited state; changing such an entry couples
/// only unexcited states, so the excited set, and J, do not change.
pub fn flat_entries(problem: &Problem, fb: &FeedbackGain, gain: &ColMat) -> Vec<bool> {
    let acts = acting_outputs(problem, fb.output(), gain);
    let nu = problem.nu();
    (0..fb.dim())
        .map(|p| !fb.column_of(p).iter().any(|&(idx, _)| acts[idx / nu]))
        .collect()
}

/// [`flat_entries`] of the J_inf objective `ih` (no tied entries: each parameter is one
/// entry of K).
pub fn infinite_flat_entries(problem: &Problem, ih: &InfiniteHorizon, gain: &ColMat) -> Vec<bool> {
    let acts = acting_outputs(problem, Some(&ih.output()), gain);
    let nu = problem.nu();
    ih.free_entries().iter().map(|&idx| !acts[idx / nu]).collect()
}

/// For each output `j` (each column of K): whether it reads a state the starts excite
/// under `gain` (`C_j` nonzero on an excited state; state feedback: state `j` excited).
fn acting_outputs(problem: &Problem, output: Option<&ColMat>, gain: &ColMat) -> Vec<bool> {
    let excited = problem.excited_states(gain);
    (0..gain.cols)
        .map(|j| match output {
            None => excited.contains(&j),
            Some(c) => excited.iter().any(|&l| c.get(j, l) != 0.0),
        })
        .collect()
}

/// [`excited_basis`] over tied parameters: a direction `t` moves the inputs by
/// `dK(t) y_k`, whose squared size summed along the trajectories is `t' M t` with
/// `M_pq = sum over rows i and the entries (i, j) of p, (i, l) of q of
/// c_ij c_il Gram[j, l]` (`c` the columns' coefficients);
/// the eigenvectors of `M` above [`EXCITED_TOLERANCE`] times the largest eigenvalue of
/// the Gram matrix. (Untied, `M` is block diagonal by rows with the Gram matrix's
/// restrictions as blocks: the per-row construction.)
fn tied_excited_basis(fb: &FeedbackGain, gram: &nalgebra::DMatrix<f64>, top: f64) -> Vec<Vec<f64>> {
    let nu = fb.rollout().nu();
    let n = fb.dim();
    // The (parameter, column, coefficient) of each entry in row i.
    let mut rows: Vec<Vec<(usize, usize, f64)>> = vec![Vec::new(); nu];
    for p in 0..n {
        for (idx, c) in fb.column_of(p) {
            rows[idx % nu].push((p, idx / nu, c));
        }
    }
    let mut m = nalgebra::DMatrix::<f64>::zeros(n, n);
    for row in &rows {
        for &(p, j, a) in row {
            for &(q, l, b) in row {
                m[(p, q)] += a * b * gram[(j, l)];
            }
        }
    }
    let Some((values, vectors)) = crate::linalg::symmetric_eigen(&m) else {
        return Vec::new();
    };
    values
        .iter()
        .enumerate()
        .filter(|(_, &lambda)| lambda > EXCITED_TOLERANCE * top)
        .map(|(k, _)| vectors.column(k).iter().copied().collect())
        .collect()
}

/// An orthonormal basis (vectors over the free entries of `fb`) of the directions the
/// trajectories of `gain` excite: for each row `i` of K, the eigenvectors of the
/// outputs' Gram matrix restricted to the row's free columns with eigenvalues above
/// [`EXCITED_TOLERANCE`] times the largest eigenvalue of the whole Gram matrix.
pub fn excited_basis(problem: &Problem, fb: &FeedbackGain, gain: &ColMat) -> Vec<Vec<f64>> {
    let gram = output_gram(&fb.trajectories(gain), &problem.x_e, fb.output(), fb.ny());
    let top = top_eigenvalue(&gram);
    if !(top > 0.0 && top.is_finite()) {
        return Vec::new();
    }
    if fb.is_tied() {
        return tied_excited_basis(fb, &gram, top);
    }
    row_basis(&gram, top, fb.free_entries(), problem.nu())
}

/// The outputs' Gram matrix `sum over trajectories and grid points of y_k y_k'`, `y_k =
/// C (x_k - x_e)` (`C = I` for `output = None`), `ny x ny`.
fn output_gram(trajectories: &[crate::rollout::Trajectory], x_e: &[f64], output: Option<&ColMat>, ny: usize) -> nalgebra::DMatrix<f64> {
    let nx = x_e.len();
    let mut gram = nalgebra::DMatrix::<f64>::zeros(ny, ny);
    let mut e = nalgebra::DVector::<f64>::zeros(nx);
    let mut y = nalgebra::DVector::<f64>::zeros(ny);
    for t in trajectories {
        for col in t.states.data.chunks_exact(nx) {
            e.iter_mut().zip(col.iter().zip(x_e)).for_each(|(ei, (x, g))| *ei = x - g);
            match output {
                None => y.copy_from(&e),
                Some(c) => y
                    .iter_mut()
                    .enumerate()
                    .for_each(|(j, yj)| *yj = (0..nx).map(|l| c.get(j, l) * e[l]).sum()),
            }
            gram.ger(1.0, &y, &y, 1.0);
        }
    }
    gram
}

/// The free entries of the nonlinear objective `fb` that act on an output that stays
/// exactly zero along every start's closed-loop trajectory under `gain`. Such a column
/// of K multiplies zero at every step, so changing it leaves every trajectory, and J,
/// unchanged (the same trajectories solve the changed loop's recursion): J does not
/// depend on it at all. This is [`flat_entries`]' test read off the trajectories, as a
/// nonlinear plant has no structure to read it from.
pub fn nonlinear_flat_entries(fb: &NonlinearFeedback, gain: &ColMat) -> Vec<bool> {
    flat_of_gram(&nonlinear_gram(fb, gain), &fb.free_entries(), fb.rollout().nu())
}

/// [`excited_basis`] of the nonlinear objective `fb`: the outputs' Gram matrix along its
/// closed-loop trajectories through the plant.
pub fn nonlinear_excited_basis(fb: &NonlinearFeedback, gain: &ColMat) -> Vec<Vec<f64>> {
    basis_of_gram(&nonlinear_gram(fb, gain), &fb.free_entries(), fb.rollout().nu())
}

/// The outputs' Gram matrix of `fb`'s closed-loop trajectories under `gain` (one
/// simulation of every start through the plant).
fn nonlinear_gram(fb: &NonlinearFeedback, gain: &ColMat) -> nalgebra::DMatrix<f64> {
    output_gram(&fb.trajectories(gain), &fb.rollout().goal, fb.output(), gain.cols)
}

/// The free entries (indices into K, `nu` rows) whose output's diagonal entry of the Gram
/// matrix is exactly zero: outputs that stay zero along every trajectory.
fn flat_of_gram(gram: &nalgebra::DMatrix<f64>, free: &[usize], nu: usize) -> Vec<bool> {
    free.iter().map(|&idx| gram[(idx / nu, idx / nu)] == 0.0).collect()
}

/// [`row_basis`] of an outputs' Gram matrix over the untied free entries `free` (`nu`
/// rows); empty when the matrix has no positive finite eigenvalue.
fn basis_of_gram(gram: &nalgebra::DMatrix<f64>, free: &[usize], nu: usize) -> Vec<Vec<f64>> {
    let top = top_eigenvalue(gram);
    if !(top > 0.0 && top.is_finite()) {
        return Vec::new();
    }
    row_basis(gram, top, free, nu)
}

/// [`excited_basis`] of the J_inf objective `ih`: the outputs' Gram matrix is `C L C'`,
/// `L = integral of e e' dt` over the infinite horizon (mean over the starts; the
/// Gramian of [`InfiniteHorizon::output_gramian`]); empty when the loop is not Hurwitz.
pub fn infinite_excited_basis(ih: &InfiniteHorizon, gain: &ColMat) -> Vec<Vec<f64>> {
    let Ok(gram) = ih.output_gramian(gain) else {
        return Vec::new();
    };
    basis_of_gram(&gram, ih.free_entries(), gain.rows)
}

/// The largest eigenvalue of a symmetric Gram matrix.
fn top_eigenvalue(gram: &nalgebra::DMatrix<f64>) -> f64 {
    gram.clone().symmetric_eigenvalues().iter().copied().fold(0.0, f64::max)
}

/// The per-row construction of [`excited_basis`] over untied free entries `free`
/// (indices into K, `nu` rows).
fn row_basis(gram: &nalgebra::DMatrix<f64>, top: f64, free: &[usize], nu: usize) -> Vec<Vec<f64>> {
    let mut basis = Vec::new();
    for i in 0..nu {
        // Positions in the parameter vector of row i's free entries, and their columns.
        let (at, cols): (Vec<usize>, Vec<usize>) = free
            .iter()
            .enumerate()
            .filter(|(_, &idx)| idx % nu == i)
            .map(|(q, &idx)| (q, idx / nu))
            .unzip();
        if at.is_empty() {
            continue;
        }
        let sub = nalgebra::DMatrix::from_fn(cols.len(), cols.len(), |r, c| gram[(cols[r], cols[c])]);
        let Some((values, vectors)) = crate::linalg::symmetric_eigen(&sub) else {
            // No decomposition, no basis: the excited split is then not reported.
            return Vec::new();
        };
        for (k, &lambda) in values.iter().enumerate() {
            if lambda > EXCITED_TOLERANCE * top {
                let mut z = vec![0.0; free.len()];
                for (&q, &v) in at.iter().zip(vectors.column(k).iter()) {
                    z[q] = v;
                }
                basis.push(z);
            }
        }
    }
    basis
}

/// A symmetric operator `(v, out) -> out = A v` (Hessian-vector products).
type Operator<'a> = dyn FnMut(&[f64], &mut [f64]) -> Result<()> + 'a;

/// The `m x m` matrix of the operator `apply`, column by column (`apply(e_j)`), as
/// formed (not symmetrised: see [`symmetric_part`] and [`asymmetry`]).
fn dense_operator(apply: &mut Operator<'_>, m: usize) -> Result<nalgebra::DMatrix<f64>> {
    let mut h = nalgebra::DMatrix::<f64>::zeros(m, m);
    let mut e = vec![0.0; m];
    let mut col = vec![0.0; m];
    for j in 0..m {
        e[j] = 1.0;
        apply(&e, &mut col)?;
        e[j] = 0.0;
        h.column_mut(j).copy_from_slice(&col);
    }
    Ok(h)
}

/// `(H + H')/2`.
fn symmetric_part(h: &nalgebra::DMatrix<f64>) -> nalgebra::DMatrix<f64> {
    (h + h.transpose()) * 0.5
}

/// The spectral norm of the part [`symmetric_part`] drops, `|(H - H')/2|_2`.
///
/// The exact Hessian is symmetric, and entries `(i, j)` and `(j, i)` come from two
/// different products, so the antisymmetric part is the products' own error, measured.
/// The symmetric part of that error, which symmetrising keeps, is of the same size
/// when the errors of different products are independent; by Weyl's inequality it
/// moves every eigenvalue by at most its norm. So the asymmetry is the resolution of
/// the eigenvalues, up to a factor of order one.
fn asymmetry(h: &nalgebra::DMatrix<f64>) -> f64 {
    let skew = (h - h.transpose()) * 0.5;
    // |A|_2 = sqrt(lambda_max(A'A)) of the antisymmetric A.
    (skew.transpose() * &skew)
        .symmetric_eigenvalues()
        .iter()
        .copied()
        .fold(0.0, f64::max)
        .sqrt()
}

/// [`crate::linalg::symmetric_eigen`], its failure an error.
fn decompose(a: &nalgebra::DMatrix<f64>) -> Result<(Vec<f64>, nalgebra::DMatrix<f64>)> {
    crate::linalg::symmetric_eigen(a)
        .ok_or_else(|| Error::Solver("the symmetric eigensolver did not converge on the formed Hessian".into()))
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The certificate of the gain `gain` (`nu x ny`) for the objective `fb` of `problem`;
/// `first_gradient` is the reference gradient norm (e.g. the run's first), and
/// `gradient_tolerance` the bound on the relative gradient of a stationary point.
pub fn certify(
    problem: &Problem,
    fb: &FeedbackGain,
    gain: &ColMat,
    first_gradient: Option<f64>,
    gradient_tolerance: f64,
) -> Result<Certificate> {
    certify_with(
        problem,
        fb,
        gain,
        first_gradient,
        gradient_tolerance,
        Hessian::Always,
        &StopToken::new(),
    )
}

/// [`certify`], forming the Hessian's eigenvalues as `hessian` says; a request on `stop`
/// ends it before its next Hessian-vector product with an error saying so (a
/// certificate has no partial result).
pub fn certify_with(
    problem: &Problem,
    fb: &FeedbackGain,
    gain: &ColMat,
    first_gradient: Option<f64>,
    gradient_tolerance: f64,
    hessian: Hessian,
    stop: &StopToken,
) -> Result<Certificate> {
    fb.check_structure(gain, "certify", "gain")?;
    let subject = Subject {
        flat: &|| flat_entries(problem, fb, gain),
        basis: &|| excited_basis(problem, fb, gain),
        scaling: &|cost| formation_scaling(problem, fb, gain, cost),
        unbounded: "the closed loop diverges at this gain: J is infinite, nothing to certify",
        objective: "J_h",
        stop,
    };
    certify_objective(fb, fb.params(gain), first_gradient, gradient_tolerance, hessian, &subject)
}

/// The certificate of `gain` as a design on `J_inf` (the objective `ih` of `problem`),
/// with the same tests as [`certify_with`]: the flat entries act on outputs no start
/// excites ([`infinite_flat_entries`]), the excited directions come from the
/// infinite-horizon Gramian ([`infinite_excited_basis`]), and the formation scaling does
/// not apply (J_inf is defined for LTI plants with quadratic costs).
pub fn certify_infinite(
    problem: &Problem,
    ih: &InfiniteHorizon,
    gain: &ColMat,
    first_gradient: Option<f64>,
    gradient_tolerance: f64,
    hessian: Hessian,
    stop: &StopToken,
) -> Result<Certificate> {
    ih.check_structure(gain, "certify", "gain")?;
    let subject = Subject {
        flat: &|| infinite_flat_entries(problem, ih, gain),
        basis: &|| infinite_excited_basis(ih, gain),
        scaling: &|_| None,
        unbounded: "the closed loop is not Hurwitz at this gain: J_inf is infinite, nothing to certify",
        objective: "J_inf",
        stop,
    };
    certify_objective(ih, ih.params(gain), first_gradient, gradient_tolerance, hessian, &subject)
}

/// The certificate of `gain` (`nu x ny`) as a design of the static feedback `fb` on a
/// plant given as [`crate::model::Dynamics`], with the tests of [`certify_with`]: the
/// flat entries and the excited directions are read off the closed-loop trajectories
/// through the plant ([`nonlinear_flat_entries`], [`nonlinear_excited_basis`]), and the
/// formation scaling does not apply. It needs the exact Hessian, so a plant with second
/// derivatives ([`crate::model::Dynamics::second_order`]); on another it is refused,
/// saying so.
pub fn certify_nonlinear(
    fb: &NonlinearFeedback,
    gain: &ColMat,
    first_gradient: Option<f64>,
    gradient_tolerance: f64,
    hessian: Hessian,
    stop: &StopToken,
) -> Result<Certificate> {
    fb.check_gain(gain, "certify", "gain")?;
    // The flat entries and the excited directions read one Gram matrix: the starts are
    // simulated through the plant once (a plant written in Python costs a call per stage).
    let gram = std::cell::OnceCell::new();
    let gram = || gram.get_or_init(|| nonlinear_gram(fb, gain));
    let (free, nu) = (fb.free_entries(), fb.rollout().nu());
    let subject = Subject {
        flat: &|| flat_of_gram(gram(), &free, nu),
        basis: &|| basis_of_gram(gram(), &free, nu),
        scaling: &|_| None,
        unbounded: "the closed loop diverges at this gain: J is infinite, nothing to certify",
        objective: "J_h",
        stop,
    };
    certify_objective(fb, fb.params(gain), first_gradient, gradient_tolerance, hessian, &subject)
}

/// The certificate of `gain` on the problem's design cost from design start `start` (or
/// the mean over all): `J_inf` for an infinite-horizon problem or when `infinite`, else
/// `J_h`, the Hessian always formed (`trajbench certify`, `sweep --certify`, Python).
pub fn certify_gain(
    problem: &Problem,
    gain: &ColMat,
    start: Option<usize>,
    infinite: bool,
    first_gradient: Option<f64>,
    gradient_tolerance: f64,
    stop: &StopToken,
) -> Result<Certificate> {
    if problem.infinite || infinite {
        let ih = problem.infinite_horizon(start)?;
        certify_infinite(problem, &ih, gain, first_gradient, gradient_tolerance, Hessian::Always, stop)
    } else {
        certify_finite(problem, gain, start, first_gradient, gradient_tolerance, Hessian::Always, stop)
    }
}

/// The certificate of `gain` on the problem's `J_h` from design start `start` (or the
/// mean over all) through the problem's own plant: the LTI objective (dense), or a
/// `[dynamics]` problem's nonlinear one; the Hessian's eigenvalues formed as `hessian`
/// says.
pub fn certify_finite(
    problem: &Problem,
    gain: &ColMat,
    start: Option<usize>,
    first_gradient: Option<f64>,
    gradient_tolerance: f64,
    hessian: Hessian,
    stop: &StopToken,
) -> Result<Certificate> {
    match &problem.nonlinear {
        Some(_) => {
            problem.check_gain(gain, "gain")?;
            certify_nonlinear(
                &problem.dynamics_feedback(start)?,
                gain,
                first_gradient,
                gradient_tolerance,
                hessian,
                stop,
            )
        }
        None => certify_with(
            problem,
            &problem.dense_feedback(start)?,
            gain,
            first_gradient,
            gradient_tolerance,
            hessian,
            stop,
        ),
    }
}

/// What a certificate reads of a design besides its objective's cost, gradient and
/// Hessian-vector products.
struct Subject<'a> {
    /// The flat parameters.
    flat: &'a dyn Fn() -> Vec<bool>,
    /// The excited directions (orthonormal, over the parameters).
    basis: &'a dyn Fn() -> Vec<Vec<f64>>,
    /// `J` along the formation scaling, where it applies.
    scaling: &'a dyn Fn(f64) -> Option<Scaling>,
    /// The error when the cost at the gain is infinite.
    unbounded: &'static str,
    /// [`Certificate::objective`].
    objective: &'static str,
    /// Ends the certificate before its next Hessian-vector product.
    stop: &'a StopToken,
}

/// The message of a certificate ended by its stop token.
pub const INTERRUPTED: &str = "interrupted: the certificate was stopped before its Hessian was formed";

/// The error of a certificate ended by its stop token.
fn interrupted() -> Error {
    Error::Solver(INTERRUPTED.into())
}

/// The certificate of the parameters `p` of `obj` (see the module docs).
fn certify_objective<O: Objective>(
    obj: &O,
    p: Vec<f64>,
    first_gradient: Option<f64>,
    gradient_tolerance: f64,
    hessian: Hessian,
    subject: &Subject<'_>,
) -> Result<Certificate> {
    Error::positive("certify", "gradient_tolerance", gradient_tolerance)?;
    let n = p.len();
    let mut g = vec![0.0; n];
    let cost = obj.cost_and_gradient(&p, &mut g);
    if !cost.is_finite() {
        return Err(Error::Solver(subject.unbounded.into()));
    }
    let gradient_norm = dot(&g, &g).sqrt();
    let reference = gradient_reference(first_gradient, cost, &p);
    let relative_gradient = gradient_norm / reference;
    if hessian == Hessian::IfStationary && relative_gradient > gradient_tolerance {
        let flat = (subject.flat)().iter().filter(|&&f| f).count();
        return Ok(Certificate {
            objective: subject.objective,
            cost,
            gradient_norm,
            relative_gradient,
            free: n,
            flat,
            lambda_min: f64::NAN,
            lambda_max: f64::NAN,
            excited: (subject.basis)().len(),
            lambda_min_excited: f64::NAN,
            negative: None,
            gradient_round_off: f64::NAN,
            hessian_asymmetry: f64::NAN,
            eigen: Eigen::Skipped,
            products: 0,
            verdict: Verdict::NotStationary,
            descent: None,
            witness: None,
            scaling: None,
        });
    }
    let flat = (subject.flat)();
    let live: Vec<usize> = (0..n).filter(|&i| !flat[i]).collect();
    let m = live.len();
    let mut products = 0;
    let mut hv_full = vec![0.0; n];
    let mut apply = |v: &[f64], out: &mut [f64]| -> Result<()> {
        if subject.stop.requested() {
            return Err(interrupted());
        }
        let mut full = vec![0.0; n];
        for (&i, &vi) in live.iter().zip(v) {
            full[i] = vi;
        }
        obj.hessian_product(&p, &full, &mut hv_full, Curvature::Exact)?;
        products += 1;
        for (o, &i) in out.iter_mut().zip(&live) {
            *o = hv_full[i];
        }
        Ok(())
    };
    // The eigenvector of lambda_min on the non-flat entries, lifted to all free ones.
    let lift = |v: &[f64]| {
        let mut full = vec![0.0; n];
        for (&i, &vi) in live.iter().zip(v) {
            full[i] = vi;
        }
        let s = dot(&full, &full).sqrt();
        full.iter_mut().for_each(|x| *x /= s.max(f64::MIN_POSITIVE));
        full
    };
    let mut hessian_asymmetry = f64::NAN;
    let (lambda_min, lambda_max, negative, eigen, low) = if m == 0 {
        (0.0, 0.0, Some(0), Eigen::Dense, Vec::new())
    } else if m <= DENSE_LIMIT {
        let h = dense_operator(&mut apply, m)?;
        hessian_asymmetry = asymmetry(&h);
        let (ev, vectors) = decompose(&symmetric_part(&h))?;
        // Nondecreasing: the first is lambda_min.
        let (lo, hi) = (ev[0], ev[m - 1]);
        let size = lo.abs().max(hi.abs());
        let neg = ev.iter().filter(|&&v| v < -CURVATURE_TOLERANCE * size).count();
        (lo, hi, Some(neg), Eigen::Dense, vectors.column(0).iter().copied().collect())
    } else {
        let (lo, hi, low) = lanczos(&mut apply, m, LANCZOS_STEPS.min(m))?;
        (lo, hi, None, Eigen::Lanczos, low)
    };
    let basis = (subject.basis)();
    // The excited directions lie in the non-flat subspace (an unexcited output's row and
    // column of the Gram matrix vanish); of the same dimension, they are that subspace.
    let lambda_min_excited = if basis.is_empty() {
        0.0
    } else if basis.len() == m {
        lambda_min
    } else {
        let k = basis.len();
        let mut full = vec![0.0; n];
        let mut hz = vec![0.0; n];
        let mut on_basis = |v: &[f64], out: &mut [f64]| -> Result<()> {
            if subject.stop.requested() {
                return Err(interrupted());
            }
            full.fill(0.0);
            for (z, &c) in basis.iter().zip(v) {
                axpy(&mut full, c, z);
            }
            obj.hessian_product(&p, &full, &mut hz, Curvature::Exact)?;
            products += 1;
            for (o, z) in out.iter_mut().zip(&basis) {
                *o = dot(z, &hz);
            }
            Ok(())
        };
        if k <= DENSE_LIMIT {
            let h = symmetric_part(&dense_operator(&mut on_basis, k)?);
            decompose(&h)?.0[0]
        } else {
            lanczos(&mut on_basis, k, LANCZOS_STEPS.min(k))?.0
        }
    };
    let gradient_round_off = gradient_round_off(obj, &p)?;
    products += 1;
    let size = lambda_min.abs().max(lambda_max.abs());
    let stationary = relative_gradient <= gradient_tolerance;
    // A negative eigenvalue inside the round-off band may still be real curvature: the
    // cost's second difference along its eigenvector is then negative (see `witness`).
    let witness = if stationary && lambda_min < 0.0 && lambda_min >= -CURVATURE_TOLERANCE * size && !low.is_empty() {
        witness(obj, &p, cost, &lift(&low), lambda_min)
    } else {
        None
    };
    let curved = lambda_min < -CURVATURE_TOLERANCE * size || witness.is_some();
    let descent = curved.then(|| lift(&low));
    let scaling = (subject.scaling)(cost);
    let scales_down = scaling.as_ref().is_some_and(|s| s.change[0] < -resolved(cost));
    let verdict = verdict_of(stationary, curved, scales_down);
    Ok(Certificate {
        objective: subject.objective,
        cost,
        gradient_norm,
        relative_gradient,
        free: n,
        flat: n - m,
        lambda_min,
        lambda_max,
        excited: basis.len(),
        lambda_min_excited,
        negative,
        gradient_round_off,
        hessian_asymmetry,
        eigen,
        products,
        verdict,
        descent,
        witness,
        scaling,
    })
}

/// The gradient norm a certificate's relative gradient is taken against: the larger of
/// the first iterate's gradient norm (when known and positive) and the cost's own
/// gradient scale `|J| / max(1, |p|)`, the gradient of a cost that halves over a unit
/// relative change of the gain. Against the second, a relative gradient of 1e-6 says
/// that a relative change `delta` of the gain moves `J` by at most `1e-6 |J| delta`
/// to first order, whatever the gain's or the cost's units (a norm form of the relative
/// gradient of Dennis and Schnabel, *Numerical Methods for Unconstrained Optimization
/// and Nonlinear Equations*, 1983, §7.2).
///
/// The first gradient alone fails where the run starts at a stationary point: its
/// gradient is round-off and so is every later one, and their ratio is of order one.
/// Measured on the COMPleib benchmark's J_inf designs (`trajbench benchmark
/// problems/compleib`): AC16 and DIS4 (C invertible, so the LQR fit `K_lqr C^-1` is the
/// full-state optimum) start at the LQR bound with first gradients 3.1e-14 and 1.1e-15
/// and end at 5.6e-13 and 1.7e-15, relative gradients 18 and 1.5 against the first,
/// 1.3e-13 and 1.1e-14 against `|J| / |p|` (J_inf 37.81 and 0.4774, |p| 8.5 and 3.3);
/// their Hessians are positive (lambda_min 0.19 and 0.028). A `J_inf` phase that
/// continues a finite design starts near its optimum too: on the same systems
/// (`bash scripts/compleib-second-order.sh 20`, when the stationary rule knew only the
/// first gradient), 7 gauss-newton designs ended at 1.3e-6 to 1.2e-5 of first gradients
/// that were already 6 to 410 times below `|J| / |p|`, and at 7e-9 to 4e-7 of
/// `|J| / |p|`, with positive Hessians. The stationary rule now takes both references
/// too (`solvers::StopRule::Stationary`).
pub fn gradient_reference(first_gradient: Option<f64>, cost: f64, p: &[f64]) -> f64 {
    let scale = crate::solvers::gradient_scale(cost, p);
    match first_gradient {
        Some(r) if r > 0.0 => r.max(scale),
        _ => scale,
    }
}

/// The verdict from its three tests, in their order (see the module docs): the
/// gradient's, then negative curvature (a saddle is left along it), then the scaling's.
fn verdict_of(stationary: bool, curved: bool, scales_down: bool) -> Verdict {
    if !stationary {
        Verdict::NotStationary
    } else if curved {
        Verdict::Saddle
    } else if scales_down {
        Verdict::ScalingDescent
    } else {
        Verdict::LocalMinimum
    }
}

/// The second difference of `J` along a line, relative to `|J|`, that counts as
/// resolved: above the round-off of `J` (about 1e-16 relative, so about 4e-16 for the
/// three costs of a second difference) by a factor of about 250.
pub const WITNESS_DECREASE: f64 = 1e-13;

/// A change of `J` (a second difference, or the formation scaling's fall) resolved
/// beyond round-off: `2 WITNESS_DECREASE |J|`.
fn resolved(cost: f64) -> f64 {
    2.0 * WITNESS_DECREASE * cost.abs()
}

/// A step length `a` along the unit eigenvector `v` of `lambda < 0` at which the line's
/// second difference `J(p + a v) + J(p - a v) - 2 J(p)` is resolved (beyond
/// `2 WITNESS_DECREASE |J|`) and negative: along that line `J` is not convex at `p`
/// beyond round-off (a convex line function has `J(p + a v) + J(p - a v) >= 2 J(p)`),
/// so `p` is no local minimum however the relative tolerance on `lambda` reads. `a`
/// starts at `a_0 = sqrt(2 WITNESS_DECREASE |J| / |lambda|)` (where the model's second
/// difference `lambda a^2` is the threshold) and is doubled, at most 40 times, until the
/// second difference is resolved; the first resolved one decides (a later, longer step
/// would measure higher derivatives). Cost-only evaluations, two per length.
///
/// The second difference, not "J falls on both sides": the gradient's term `a g'v`
/// cancels in it, so it decides at the shortest step, where the quadratic model holds;
/// "both sides" has to wait until `|lambda| a / 2` exceeds `|g'v|`. On Figure 1's
/// problem at J = 44.020387 (newton-tr, relative gradient 9.1e-9, `lambda_min`
/// -4.6e-4) the first step, `a_0` = 1.4e-4, gives J -5.7e-11 on one side and +4.8e-11
/// on the other: a second difference of -9.2e-12, resolved.
fn witness<O: Objective>(obj: &O, p: &[f64], cost: f64, v: &[f64], lambda: f64) -> Option<f64> {
    let threshold = resolved(cost);
    let mut a = (resolved(cost.abs().max(f64::MIN_POSITIVE)) / lambda.abs()).sqrt();
    for _ in 0..40 {
        let side = |sign: f64| {
            let q: Vec<f64> = p.iter().zip(v).map(|(x, d)| x + sign * a * d).collect();
            obj.cost(&q)
        };
        let (up, down) = (side(1.0), side(-1.0));
        if !(up.is_finite() && down.is_finite()) {
            return None;
        }
        let second = up + down - 2.0 * cost;
        if second.abs() > threshold {
            return (second < 0.0).then_some(a);
        }
        a *= 2.0;
    }
    None
}

/// Extreme Ritz values of `k` Lanczos steps with full reorthogonalisation, from the
/// start vector `(1, -1/2, 1/3, ...)` normalised (fixed, so the result is deterministic),
/// and the Ritz vector of the smallest.
fn lanczos(apply: &mut Operator<'_>, m: usize, k: usize) -> Result<(f64, f64, Vec<f64>)> {
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(k);
    let mut v: Vec<f64> = (0..m)
        .map(|i| if i % 2 == 0 { 1.0 } else { -0.5 } / (1.0 + i as f64).sqrt())
        .collect();
    let s = dot(&v, &v).sqrt();
    v.iter_mut().for_each(|x| *x /= s);
    let (mut alpha, mut beta) = (Vec::new(), Vec::new());
    let mut w = vec![0.0; m];
    for _ in 0..k {
        apply(&v, &mut w)?;
        let a = dot(&v, &w);
        alpha.push(a);
        q.push(v.clone());
        // Full reorthogonalisation against every basis vector (twice is enough).
        for _ in 0..2 {
            for qi in &q {
                let c = dot(qi, &w);
                w.iter_mut().zip(qi).for_each(|(x, y)| *x -= c * y);
            }
        }
        let b = dot(&w, &w).sqrt();
        if b <= 1e-14 * a.abs().max(f64::MIN_POSITIVE) {
            break;
        }
        beta.push(b);
        v = w.iter().map(|x| x / b).collect();
    }
    let j = alpha.len();
    let t = nalgebra::DMatrix::from_fn(j, j, |r, c| {
        if r == c {
            alpha[r]
        } else if r + 1 == c || c + 1 == r {
            beta[r.min(c)]
        } else {
            0.0
        }
    });
    let (values, vectors) = decompose(&t)?;
    let (lo, hi) = (values[0], values[j - 1]);
    let mut ritz = vec![0.0; m];
    for (qi, &c) in q.iter().zip(vectors.column(0).iter()) {
        axpy(&mut ritz, c, qi);
    }
    Ok((lo, hi, ritz))
}

fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    y.iter_mut().zip(x).for_each(|(yi, xi)| *yi += a * xi);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference is the first gradient unless the cost's own scale `|J| / max(1,
    /// |p|)` is larger (a run that starts at a stationary point), and that scale alone
    /// without a positive first gradient.
    #[test]
    fn the_gradient_reference_is_the_larger_of_the_first_and_the_cost_scale() {
        let p = [3.0, 4.0];
        assert_eq!(gradient_reference(Some(100.0), 10.0, &p), 100.0);
        assert_eq!(gradient_reference(Some(1e-14), 10.0, &p), 2.0);
        assert_eq!(gradient_reference(Some(1e-14), -10.0, &p), 2.0);
        assert_eq!(gradient_reference(None, 10.0, &p), 2.0);
        assert_eq!(gradient_reference(Some(0.0), 10.0, &p), 2.0);
        assert_eq!(gradient_reference(Some(1e-14), 10.0, &[0.1, 0.0]), 10.0);
    }

    /// Each test decides in its turn: a non-stationary point is that whatever its
    /// curvature, a saddle is a saddle whatever the scaling says, and only a point that
    /// passes both of those is a local minimum.
    #[test]
    fn the_verdict_takes_the_gradient_then_the_curvature_then_the_scaling() {
        use Verdict::*;
        for (curved, scales) in [(false, false), (false, true), (true, false), (true, true)] {
            assert_eq!(verdict_of(false, curved, scales), NotStationary);
        }
        assert_eq!(verdict_of(true, true, false), Saddle);
        assert_eq!(verdict_of(true, true, true), Saddle);
        assert_eq!(verdict_of(true, false, true), ScalingDescent);
        assert_eq!(verdict_of(true, false, false), LocalMinimum);
    }

    /// Lanczos finds the extreme eigenvalues of a diagonal operator.
    #[test]
    fn lanczos_brackets_the_spectrum() {
        let d: Vec<f64> = (0..200).map(|i| -3.0 + 0.05 * i as f64).collect();
        let mut apply = |v: &[f64], out: &mut [f64]| {
            out.iter_mut().zip(v.iter().zip(&d)).for_each(|(o, (a, b))| *o = a * b);
            Ok(())
        };
        let (lo, hi, v) = lanczos(&mut apply, 200, 60).unwrap();
        // The Ritz vector of the smallest is (nearly) e_0.
        assert!(v[0].abs() > 1.0 - 1e-6, "{}", v[0]);
        assert!((lo + 3.0).abs() < 1e-6 && (hi - 6.95).abs() < 1e-6, "{lo} {hi}");
    }

    /// The dropped antisymmetric part is measured: an operator `D + e S`, `D` diagonal and
    /// `S` antisymmetric with `|S|_2 = 1`, gives back `D` and `e`.
    #[test]
    fn the_asymmetry_of_a_formed_operator_is_measured() {
        let m = 40;
        let e = 1e-7;
        // S = rotation generators on the pairs (0, 1), (2, 3), ...: blocks [[0, 1], [-1, 0]].
        let mut apply = |v: &[f64], out: &mut [f64]| {
            for i in 0..m {
                let s = if i % 2 == 0 { v[i + 1] } else { -v[i - 1] };
                out[i] = (1.0 + i as f64) * v[i] + e * s;
            }
            Ok(())
        };
        let formed = dense_operator(&mut apply, m).unwrap();
        let (h, asymmetry) = (symmetric_part(&formed), asymmetry(&formed));
        assert!((asymmetry - e).abs() <= 1e-12 * e + 1e-15, "{asymmetry}");
        for i in 0..m {
            for j in 0..m {
                let want = if i == j { 1.0 + i as f64 } else { 0.0 };
                assert!((h[(i, j)] - want).abs() < 1e-15, "({i}, {j}): {}", h[(i, j)]);
            }
        }
    }

    /// `x' A x / 2` with a diagonal `A`, and optionally a gradient error of norm `noise`
    /// in a direction drawn from the bits of `x` (independent between nearby points).
    struct Noisy {
        a: Vec<f64>,
        noise: f64,
    }

    impl Objective for Noisy {
        type Solution = ();
        fn dim(&self) -> usize {
            self.a.len()
        }
        fn cost(&self, p: &[f64]) -> f64 {
            p.iter().zip(&self.a).map(|(x, a)| 0.5 * a * x * x).sum()
        }
        fn cost_and_gradient(&self, p: &[f64], g: &mut [f64]) -> f64 {
            use rand::{Rng, SeedableRng};
            let seed = p.iter().fold(0u64, |h, x| h.rotate_left(7) ^ x.to_bits());
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let e: Vec<f64> = (0..p.len()).map(|_| rng.random_range(-1.0..=1.0)).collect();
            let en = dot(&e, &e).sqrt();
            for (i, gi) in g.iter_mut().enumerate() {
                *gi = self.a[i] * p[i] + self.noise * e[i] / en;
            }
            self.cost(p)
        }
        fn solution(&self, _p: &[f64]) {}
        fn hessian_product(&self, p: &[f64], v: &[f64], hv: &mut [f64], _c: Curvature) -> Result<f64> {
            hv.iter_mut().zip(v.iter().zip(&self.a)).for_each(|(h, (x, a))| *h = a * x);
            Ok(self.cost(p))
        }
    }

    /// The estimate finds a gradient error of known size, and next to nothing without one.
    #[test]
    fn gradient_round_off_measures_the_gradients_error() {
        let a: Vec<f64> = (0..50).map(|i| 1.0 + 10.0 * i as f64).collect();
        let p: Vec<f64> = (0..50).map(|i| 0.3 + 0.01 * i as f64).collect();
        let exact = gradient_round_off(&Noisy { a: a.clone(), noise: 0.0 }, &p).unwrap();
        let g: f64 = p.iter().zip(&a).map(|(x, a)| (a * x).powi(2)).sum::<f64>().sqrt();
        assert!(exact <= 1e-13 * g, "{exact} against |g| = {g}");
        for noise in [1e-6, 1e-3] {
            let est = gradient_round_off(&Noisy { a: a.clone(), noise }, &p).unwrap();
            assert!(est > 0.3 * noise && est < 3.0 * noise, "noise {noise}: estimate {est}");
        }
    }
}
