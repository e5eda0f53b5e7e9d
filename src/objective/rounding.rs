//! How far the cost of an open-loop input sequence can be trusted.
//!
//! An open-loop result is an input sequence, and its reported `J_h` is that of the
//! sequence simulated open loop from the start. On a strongly unstable plant that figure
//! means little: the simulation amplifies every rounding error by the plant's growth over
//! the horizon, so inputs that agree in every printed digit give costs that do not. The
//! figure here measures it directly, on any plant: with `u` the stored (absolute) inputs
//! and `x_0` the start,
//!
//! ```text
//! rho = max_p |J(u + s_p ulp(u), x_0 + t_p ulp(x_0)) - J(u, x_0)| / |J(u, x_0)|
//! ```
//!
//! over [`ROUNDING_PATTERNS`] seeded sign patterns `s_p`, `t_p` in `{-1, +1}` (one
//! ChaCha8 stream seeded with [`ROUNDING_SEED`]), entry by entry: every stored number
//! moves to its neighbour above or below (one unit in the last place, `next_up` or
//! `next_down`), the smallest change any other implementation's rounding could make;
//! entries that are exactly 0 stay 0. `rho` is about `1e-16` where the figure is
//! reproducible to every digit and near 1 or above where it is noise. A mode reached
//! only through exact zeros (a block-triangular plant whose unstable block the start
//! leaves at 0) is not counted: rounding cannot reach it in this arithmetic either.
//!
//! Measured on the open-loop rows of `trajbench compare PROBLEM --trials 0` (start 0):
//! IV-C (`paper-openloop`, stable) 1.9e-16 to 5.6e-16; COMPleib NN1 (open-loop
//! eigenvalue 3.6 over 10 s, e^36) 2.6e-6 to 4.1e-4; AC11 (abscissa 5.45, e^54) 2.4 to
//! 28. [`ROUNDING_WARNING`] sits at the six significant digits the reports print.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Sign patterns of the figure (`rho` of the module docs): four simulations per result,
/// the largest change kept.
pub const ROUNDING_PATTERNS: usize = 4;

/// Seed of the sign patterns ("round" in ASCII), so the figure is reproducible.
pub const ROUNDING_SEED: u64 = 0x72_6f75_6e64;

/// `rho` above which a report says the open-loop cost is not reproducible to the six
/// significant digits it prints.
pub const ROUNDING_WARNING: f64 = 1e-6;

/// `rho` of the module docs. `absolute` holds the stored inputs `u` (for the size of
/// their rounding), `deviations` the `v` that `cost(v, x_0)` simulates open loop from
/// `start`. A cost that is not finite at the base or at a pattern gives `+inf`; a zero
/// cost whose patterns are zero too gives 0.
pub(crate) fn rounding_sensitivity(
    absolute: &[f64],
    deviations: &[f64],
    start: &[f64],
    mut cost: impl FnMut(&[f64], &[f64]) -> f64,
) -> f64 {
    debug_assert_eq!(absolute.len(), deviations.len());
    let base = cost(deviations, start);
    if !base.is_finite() {
        return f64::INFINITY;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(ROUNDING_SEED);
    let (mut v, mut x) = (deviations.to_vec(), start.to_vec());
    let mut worst = 0.0_f64;
    for _ in 0..ROUNDING_PATTERNS {
        for ((vi, d), u) in v.iter_mut().zip(deviations).zip(absolute) {
            // The deviation moves as its absolute value does to a neighbour.
            *vi = d + (neighbour(*u, &mut rng) - u);
        }
        for (xi, s) in x.iter_mut().zip(start) {
            *xi = neighbour(*s, &mut rng);
        }
        let j = cost(&v, &x);
        if !j.is_finite() {
            return f64::INFINITY;
        }
        worst = worst.max((j - base).abs());
    }
    if worst == 0.0 {
        0.0
    } else {
        worst / base.abs()
    }
}

/// `x`'s neighbour above or below (one unit in the last place), at random; 0 stays 0.
fn neighbour(x: f64, rng: &mut ChaCha8Rng) -> f64 {
    let up = rng.random::<bool>();
    match (x == 0.0 || !x.is_finite(), up) {
        (true, _) => x,
        (false, true) => x.next_up(),
        (false, false) => x.next_down(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cost that doubles its input's error every step shows that growth; a linear one
    /// is at the unit roundoff; the figure repeats to the bit.
    #[test]
    fn the_figure_is_the_amplification_of_one_rounding_unit() {
        let flat = |v: &[f64], x: &[f64]| v.iter().chain(x).map(|a| a * a).sum::<f64>();
        let u = vec![1.0, -2.0, 3.0];
        let rho = rounding_sensitivity(&u, &u, &[0.5], flat);
        assert!(rho > 0.0 && rho <= 4.0 * f64::EPSILON, "{rho:e}");
        // x_{k+1} = 2^40 x_k + u_k: rounding units grow by 2^40 per step.
        let unstable = |v: &[f64], x: &[f64]| {
            let mut e = x[0];
            let mut j = 1.0;
            for vi in v {
                e = e * 2f64.powi(40) + vi;
                j += e * e;
            }
            j
        };
        let start = [1.0];
        let v = vec![-(2f64.powi(40)), 0.0, 0.0];
        let rho = rounding_sensitivity(&v, &v, &start, unstable);
        assert!(rho > 1e-3, "{rho:e}");
        assert_eq!(rho.to_bits(), rounding_sensitivity(&v, &v, &start, unstable).to_bits());
        assert_eq!(rounding_sensitivity(&v, &v, &start, |_, _| f64::INFINITY), f64::INFINITY);
        assert_eq!(rounding_sensitivity(&[0.0], &[0.0], &[0.0], flat), 0.0);
    }
}
