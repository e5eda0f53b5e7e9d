//! Memory guards: what a run will allocate, estimated from the problem's sizes before
//! anything large is allocated, and refused with one line when the machine cannot
//! hold it (instead of an allocation abort minutes later).
//!
//! The estimates count the large buffers only (within a factor of about 1.5):
//! - a closed-loop rollout workspace: `(2 nx + 2 nu)(steps + 1) + 3 nx^2` numbers
//!   (states, inputs and their adjoints over the grid; the closed-loop matrix and its
//!   two padded copies), one per start evaluated at once (at most one per core), and
//!   for a plant of 64 states and more the buffers of the blocked passes
//!   ([`crate::rollout::Blocked`]: about `4 nx^2 + 31 nx nu + nx steps / 32`);
//! - the sampled plant: the zero-order hold of `[A B; 0 0]`, about `12 (nx + nu)^2`;
//! - the solver: `bfgs` stores the `d x d` inverse Hessian (`d` free gain entries),
//!   `lbfgs` `2 m d`, the second-order methods about `12 d` plus their bounded cache of
//!   base passes, the others a few vectors.

use crate::error::{Error, Result};
use crate::solvers::Method;

/// Fraction of the available memory a run may plan to use.
pub const USABLE_FRACTION: f64 = 0.8;

/// Bytes of a transcription's QP over `steps` steps: P about `(nx+nu)^2` and the
/// dynamics about `nx (nx+nu)` numbers per grid point; Clarabel's KKT matrix, its factors
/// and our copies took 3.4 (IV-C, 178 MB) and 4.5 (team12-ring, 499 MB) times that, so 6
/// times.
pub fn transcription_bytes(nx: usize, nu: usize, steps: usize) -> f64 {
    let (nx, nu, m) = (nx as f64, nu as f64, steps as f64 + 1.0);
    6.0 * 8.0 * ((nx + nu) * (nx + nu) + nx * (nx + nu)) * m
}

/// Bytes the machine can give a new allocation: `MemAvailable` of `/proc/meminfo`
/// (free memory plus reclaimable caches), `None` where that is not known.
pub fn available_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

/// `bytes` for people: `17.2 GB`, `310 MB`.
pub fn human(bytes: f64) -> String {
    if bytes >= 1e12 {
        format!("{:.1} TB", bytes / 1e12)
    } else if bytes >= 1e9 {
        format!("{:.1} GB", bytes / 1e9)
    } else {
        format!("{:.0} MB", bytes / 1e6)
    }
}

/// What a run needs, by part.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Estimate {
    /// `(what, bytes)`, largest part first once [`Estimate::total`] is read.
    pub parts: Vec<(String, f64)>,
}

impl Estimate {
    pub fn add(mut self, what: impl Into<String>, bytes: f64) -> Self {
        self.parts.push((what.into(), bytes));
        self
    }

    pub fn total(&self) -> f64 {
        self.parts.iter().map(|p| p.1).sum()
    }

    /// Refuses the run when it needs more than [`USABLE_FRACTION`] of `available`
    /// bytes (`None`: unknown, never refused). `way_out` says what to change.
    pub fn check(&self, available: Option<f64>, way_out: &str) -> Result<()> {
        let Some(avail) = available else { return Ok(()) };
        let need = self.total();
        if need <= USABLE_FRACTION * avail {
            return Ok(());
        }
        let largest = self
            .parts
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(String::new(), |(w, b)| format!(", most of it {w} ({})", human(*b)));
        Err(Error::invalid(
            "problem",
            "memory",
            format!(
                "this run needs about {}{largest}, but the machine has {} available; {way_out}",
                human(need),
                human(avail)
            ),
        ))
    }
}

/// Bytes of one closed-loop rollout workspace.
pub fn workspace_bytes(nx: usize, nu: usize, steps: usize) -> f64 {
    let blocked = crate::rollout::blocked_buffer_len(nx, nu, steps) as f64;
    let (nx, nu, m) = (nx as f64, nu as f64, steps as f64 + 1.0);
    8.0 * ((2.0 * nx + 2.0 * nu) * m + 3.0 * nx * nx + blocked)
}

/// Bytes the solver `method` keeps for `d` parameters (L-BFGS memory `memory`).
pub fn solver_bytes(method: Method, d: usize, memory: usize) -> f64 {
    let d = d as f64;
    8.0 * match method {
        Method::Bfgs => d * d + 8.0 * d,
        Method::Lbfgs | Method::LbfgsInPlace => (2.0 * memory as f64 + 6.0) * d,
        // newton-tr also keeps a point's products for its retries (the product memo:
        // `2 d` numbers per product, at most `PRODUCT_MEMORY` bytes).
        Method::NewtonTr => 12.0 * d + (2.0 * d * crate::solvers::MAX_CG as f64).min(crate::solvers::PRODUCT_MEMORY as f64 / 8.0),
        Method::GaussNewton => 12.0 * d,
        Method::Bb | Method::Sd => 6.0 * d,
    }
}

/// The estimate of a run on a plant of `nx` states and `nu` inputs over `steps` steps,
/// evaluating `starts` starts (at most one workspace per core at once).
pub fn rollout_estimate(nx: usize, nu: usize, steps: usize, starts: usize) -> Estimate {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let at_once = starts.clamp(1, cores);
    let n = (nx + nu) as f64;
    Estimate::default()
        .add(
            format!("{at_once} rollout workspace(s) of {nx} states x {} grid points", steps + 1),
            at_once as f64 * workspace_bytes(nx, nu, steps),
        )
        .add("the sampled plant", 8.0 * 12.0 * n * n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_that_fits_passes_and_one_that_does_not_is_refused_with_the_estimate() {
        let e = Estimate::default().add("a", 1e9).add("the inverse Hessian", 3e10);
        assert!(e.check(Some(1e11), "x").is_ok());
        assert!(e.check(None, "x").is_ok());
        let msg = e.check(Some(2.4e10), "use --method lbfgs").unwrap_err().to_string();
        assert_eq!(
            msg,
            "problem: memory: this run needs about 31.0 GB, most of it the inverse Hessian (30.0 GB), but the machine has 24.0 GB available; use --method lbfgs"
        );
    }

    #[test]
    fn dense_bfgs_is_quadratic_in_the_parameters_and_lbfgs_linear() {
        assert_eq!(solver_bytes(Method::Bfgs, 1000, 10), 8.0 * (1e6 + 8e3));
        assert_eq!(solver_bytes(Method::Lbfgs, 1000, 10), 8.0 * 26e3);
        assert!(workspace_bytes(27, 18, 2000) > 8.0 * 90.0 * 2001.0);
        // newton-tr's product memo: 2 d numbers per product, capped by its budget.
        let memo = |d: usize| solver_bytes(Method::NewtonTr, d, 10) - solver_bytes(Method::GaussNewton, d, 10);
        assert_eq!(memo(100), 8.0 * 2.0 * 100.0 * crate::solvers::MAX_CG as f64);
        assert_eq!(memo(1_000_000), crate::solvers::PRODUCT_MEMORY as f64);
    }

    #[test]
    fn the_machine_reports_some_memory() {
        // Linux CI machines have /proc/meminfo; elsewhere the guard is off.
        if std::path::Path::new("/proc/meminfo").exists() {
            let b = available_bytes().expect("MemAvailable");
            assert!(b > 1e8, "{b}");
        }
    }
}
