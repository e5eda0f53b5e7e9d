//! The static-output-feedback benchmark over a library of LTI problems (COMPleib):
//! per system, a finite-horizon design on `J_h`, an infinite-horizon design on `J_inf`
//! from it, and the full-state LQR value as the lower bound every static output
//! feedback value respects. Typed rows only; `report::benchmark` renders them.

use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::model::{care, Schur};
use crate::problem::{Plant, Problem};
use crate::solvers::{CostScale, Method, Settings, StopRule};
use crate::synthesis::certificate::Hessian;
use crate::synthesis::{certify_infinite_design, design, Starts};
use std::time::Instant;

/// How every system is designed: the method and each phase's settings, set through
/// the builders below (both phases share the stop token, the time limit and the scale).
#[derive(Clone, Debug)]
pub struct BenchmarkSettings {
    method: Method,
    finite: Settings,
    infinite: Settings,
}

/// The default time budget of one design phase (s): the whole benchmark of COMPleib's
/// 48 eligible systems stays within minutes on 2 cores even where a phase would crawl.
pub const PHASE_SECONDS: f64 = 30.0;

/// The stationary rule's tolerance of the J_inf phase: `|g| <= 1e-8 max(|g_0| min(J /
/// J_0, 1), |J| / max(1, |K|))`, two decades inside the certificate's bar (1e-6), so
/// that a phase that ends on it is certified as stationary.
pub const INFINITE_TOLERANCE: f64 = 1e-8;

impl BenchmarkSettings {
    /// BFGS on `ln J` ([`CostScale::Log`]), at most 2000 iterations and
    /// [`PHASE_SECONDS`] per phase. The finite phase (from K = 0) stops on
    /// `|dJ| / |J| < 1e-10` or `|g| <= 1e-9`; the J_inf phase on the stationary rule at
    /// [`INFINITE_TOLERANCE`] (or no progress over 50 iterations).
    ///
    /// Why `ln J`: the finite phase starts at K = 0, where 21 of the 48 systems are
    /// unstable and `J_h` reaches 2.3e47 (AC11). Measured against BFGS on J over the
    /// whole library (`trajbench benchmark problems/compleib --scale log`, then
    /// `--scale linear`, 2 cores, both phases on the rule of the finite one): `J_h`
    /// lower on 9 systems (AC11 27.42 to 3.009, DIS4 1.647 to 0.4678, NN1 7.8e13 to
    /// 1.9e12), higher on HE4 (1.3 %) and IH (round-off of zero either way); NN7
    /// stabilised (`J_inf` = 3551; none found on J).
    ///
    /// Why the stationary rule for J_inf: under the finite phase's relative rule, 35 of
    /// the 46 J_inf designs ended where one step changed J_inf by less than 1e-10 and
    /// were certified `not stationary`. Under the stationary rule (same command, 2
    /// cores) 38 are certified local minima; J_inf is lower on AC10 (2.0 %), AC18
    /// (29 %), JE1 (53 %) and TL (1.7 %, where 30 s end the phase either way), and
    /// higher on none by more than 0.1 %. Of the 8 left `not stationary`, AC16 and DIS4
    /// start at the LQR bound itself (a first gradient of round-off size; now `global
    /// minimum`, and local minima to the certificate's reference), NN18 and TL
    /// reach the time limit, CSE2 the iteration limit; the sum of the systems' wall
    /// times went from 289.7 to 300.5 s.
    ///
    /// Why a J_inf phase from every stabilising start, not from the one with the lowest
    /// J_inf: the phase ends at a local minimum, and which one depends on the start.
    /// Measured (`trajbench benchmark problems/compleib`, 2 cores), against the phase
    /// from the lowest start only: J_inf lower on AC11 (1.1 %, from the LQR fit), HE4
    /// (4.4 %, the LQR fit) and TL (45 %: from the finite design a local minimum, where
    /// the LQR fit's phase crawled to its time limit); no other row moved by more than
    /// round-off. The sum of the systems' wall times went from 157.6 to 272.2 s (104 to
    /// 145 s of wall time on 2 cores), most of it NN18's two extra phases (74 s).
    pub fn standard() -> Result<Self> {
        let finite = Settings::new(StopRule::Rel, 1e-10)?
            .with_gradient_tolerance(1e-9)?
            .with_max_iter(2000)?
            .with_time_limit(PHASE_SECONDS)?
            .with_scale(CostScale::Log);
        let infinite = Settings::new(StopRule::Stationary, INFINITE_TOLERANCE)?
            .with_max_iter(2000)?
            .with_time_limit(PHASE_SECONDS)?
            .with_scale(CostScale::Log);
        Ok(BenchmarkSettings {
            method: Method::Bfgs,
            finite,
            infinite,
        })
    }

    pub fn method(&self) -> Method {
        self.method
    }

    /// The finite-horizon phase's settings (from K = 0).
    pub fn finite(&self) -> &Settings {
        &self.finite
    }

    /// The infinite-horizon phase's settings (from a stabilising gain).
    pub fn infinite(&self) -> &Settings {
        &self.infinite
    }

    /// The stop request both phases watch.
    pub fn stop(&self) -> &crate::solvers::StopToken {
        self.finite.stop()
    }

    /// Both phases watch `token`.
    pub fn with_stop(mut self, token: crate::solvers::StopToken) -> Self {
        self.finite = self.finite.with_stop(token.clone());
        self.infinite = self.infinite.with_stop(token);
        self
    }

    /// A wall-time budget per phase in seconds, finite and > 0.
    pub fn with_time_limit(mut self, seconds: f64) -> Result<Self> {
        self.finite = self.finite.with_time_limit(seconds)?;
        self.infinite = self.infinite.with_time_limit(seconds)?;
        Ok(self)
    }

    /// What the minimiser sees of the cost in both phases.
    pub fn with_scale(mut self, scale: CostScale) -> Self {
        self.finite = self.finite.with_scale(scale);
        self.infinite = self.infinite.with_scale(scale);
        self
    }
}

/// One design phase's result.
#[derive(Clone, Debug, PartialEq)]
pub struct Phase {
    pub cost: f64,
    pub iterations: u64,
    pub seconds: f64,
    pub termination: String,
}

/// One system of the benchmark.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchmarkRow {
    pub name: String,
    pub nx: usize,
    pub nu: usize,
    pub ny: usize,
    pub starts: usize,
    /// Spectral abscissa of A (the open loop).
    pub open_loop_abscissa: f64,
    /// The finite-horizon design from K = 0 (its `J_h`).
    pub finite: Option<Phase>,
    /// The infinite-horizon design (its `J_inf`) of the lowest `J_inf` among those from
    /// every stabilising start: the finite design's gain, the LQR fit `K_lqr C^+` and
    /// K = 0 (when A is Hurwitz); `None` when no stabilising gain was found.
    pub infinite: Option<Phase>,
    /// Which start the kept infinite-horizon design took (`finite design`, `LQR fit`,
    /// `zero`, or `finite design from the LQR fit`).
    pub infinite_start: String,
    /// Every J_inf design's start and the `J_inf` it ended at (infinite where it left
    /// the stabilising set, NaN where the design failed), in the order they ran: the
    /// stabilising starts by their own `J_inf`, lowest first. `infinite` is the first of
    /// the lowest (see [`BETTER_START`]).
    pub infinite_tries: Vec<(String, f64)>,
    /// [`GLOBAL_MINIMUM`] when the infinite-horizon design's `J_inf` is at the LQR bound
    /// ([`BenchmarkRow::at_bound`]); else the certificate's verdict of the design on
    /// `J_inf` ([`crate::synthesis::certify_infinite_design`], the Hessian formed only
    /// when the gradient test passes), `not certified: why`, or empty without a `J_inf`
    /// design.
    pub verdict: String,
    /// Spectral abscissa of `A - B K C` at the last gain reached.
    pub reached_abscissa: f64,
    /// The J_inf design's closed loop is on the stability boundary: its abscissa is
    /// round-off of zero (at most [`MARGINAL`] `max |A_ij|` below it).
    pub marginal: bool,
    /// The finite-horizon design's gain (`nu x ny`, from K = 0), when that phase ran.
    pub finite_gain: Option<ColMat>,
    /// The infinite-horizon design's gain, when it stabilises (beside `infinite`).
    pub infinite_gain: Option<ColMat>,
    /// `trace(X0' P_lqr X0) / m`: the full-state LQR value, `None` when the Riccati
    /// equation has no stabilising solution (then `bound_note` says why).
    pub lqr_bound: Option<f64>,
    pub bound_note: String,
    /// The round-off scale of the system's costs, `NEGLIGIBLE_BOUND |Q| tr(W) / |A|`
    /// (see [`NEGLIGIBLE_BOUND`]).
    pub round_off: f64,
    /// Total wall time of the system (s).
    pub seconds: f64,
    /// Why the system failed, empty when it did not.
    pub error: String,
    /// The settings' stop token was requested while the system ran: a phase, a
    /// certificate or the fallback design may have been cut short, so the row is what
    /// was reached, not the benchmark's result (`benchmark --resume` runs it again).
    pub interrupted: bool,
}

/// A bound below `NEGLIGIBLE_BOUND |Q| tr(W) / |A|` (max-norms; `W = X0 X0' / m`: the
/// cost of the starts decaying at the plant's fastest rate) is round-off of zero, as
/// where `Q - N R^-1 N' = 0` and full-state feedback cancels the whole cost: the bound
/// is reported as 0 and no ratio is formed.
pub const NEGLIGIBLE_BOUND: f64 = 1e-9;

/// The verdict of a `J_inf` design at the LQR bound ([`BenchmarkRow::at_bound`]): no
/// static output feedback does better (the bound is the optimum over all stabilising
/// controllers), so the design is a global minimum of `J_inf` to the bound's tolerance,
/// which says more than the certificate's local verdict. Measured (`trajbench benchmark
/// problems/compleib`): AC16 and DIS4 (C invertible: the LQR fit `K_lqr C^-1` is the
/// full-state optimum) end at 1.1e-15 and 5.8e-16 of their bounds, and IH at J_inf
/// 2.0e-12 on a bound that is round-off of zero (1.05e-12 from the Riccati equation);
/// the next closest, CSE2 and CSE1, at 2.4e-9 and 6.0e-8.
pub const GLOBAL_MINIMUM: &str = "global minimum";

/// How much lower, relative, a later start's `J_inf` design must end than the kept one
/// to replace it (beyond the row's round-off scale [`BenchmarkRow::round_off`]):
/// designs that reach the same local minimum from two starts agree to round-off and
/// the stationary rule's tolerance, and the first start (the one with the lowest
/// `J_inf` of its own) is kept then, so that round-off does not decide which start a
/// row names. Measured (`trajbench benchmark problems/compleib`, 2 cores): of the 33
/// systems with two or three stabilising starts, those whose starts reach one minimum
/// agree to 2.3e-11 relative or better (BDT1, HF1; most to 1e-14), IH's to its
/// round-off scale (J_inf 1.6e-12 and 2.0e-12), TL's two at 1.409e16 to 4.8e-9; the
/// distinct minima found differ by 7.0e-4 (JE1) to 0.81 (TL).
pub const BETTER_START: f64 = 1e-9;

/// A closed-loop abscissa at most `MARGINAL max |A_ij|` below zero is round-off of zero
/// (about 4500 rounding units of A's largest entry): the closed loop is on the
/// stability boundary, where `J_inf` and its gradient come from a nearly singular
/// Lyapunov equation and no design can be certified. Measured (`trajbench benchmark
/// problems/compleib`): AC2's J_inf design ends at abscissa -2.2e-22 with |A| = 1.13
/// (1.9e-22 of it; K's entries on the output y1 = x1 are 1e-21, the state x1 feeds
/// nothing back and the cost does not weight it, so its eigenvalue 0 stays; the
/// certificate's gradient is 6.8e4 times its reference, the Hessian's largest
/// eigenvalue 3.2e24). The next closest to the boundary relative to |A| are AC10 at
/// 1.4e-9 (abscissa -0.022, |A| = 1.6e7) and BDT2 at 7.5e-8 (abscissa -1.3e-6).
pub const MARGINAL: f64 = 1e-12;

/// Relative distance to the LQR bound within which a `J_inf` is at it: the tolerance
/// [`BenchmarkRow::respects_bound`] allows below it.
pub const AT_BOUND: f64 = 1e-9;

impl BenchmarkRow {
    /// True when the design's `J_inf` is at the LQR bound: at most [`AT_BOUND`] above it
    /// relative, or at most the round-off scale [`BenchmarkRow::round_off`] above it
    /// (which matters only where the bound is round-off of zero).
    pub fn at_bound(&self) -> bool {
        match (&self.infinite, self.lqr_bound) {
            (Some(p), Some(b)) => p.cost <= b * (1.0 + AT_BOUND) + self.round_off,
            _ => false,
        }
    }

    /// `J_inf / bound`, when both exist and the bound is positive.
    pub fn ratio(&self) -> Option<f64> {
        match (&self.infinite, self.lqr_bound) {
            (Some(p), Some(b)) if b > 0.0 => Some(p.cost / b),
            _ => None,
        }
    }

    /// False when `J_inf` is below the LQR bound by more than [`AT_BOUND`] relative and more
    /// than the round-off scale [`BenchmarkRow::round_off`] (which would be an error: no
    /// static output feedback beats full-state LQR). The second slack matters only
    /// where the bound is round-off of zero: a `J_inf` of -1e-13 there is zero too.
    pub fn respects_bound(&self) -> bool {
        match (&self.infinite, self.lqr_bound) {
            (Some(p), Some(b)) => p.cost >= b * (1.0 - AT_BOUND) - self.round_off,
            _ => true,
        }
    }
}

fn phase(o: &crate::solvers::Outcome, cost: f64) -> Phase {
    Phase {
        cost,
        iterations: o.iterations,
        seconds: o.seconds,
        termination: o.termination.name().into(),
    }
}

/// The LQR bound of a continuous LQ problem, `trace(X0' X X0) / m` with X the
/// stabilising solution of the continuous Riccati equation.
pub fn lqr_bound(p: &Problem) -> Result<f64> {
    lqr(p).map(|(b, _)| b)
}

/// The LQR bound and the full-state LQR gain `K_lqr` (`nu x nx`).
fn lqr(p: &Problem) -> Result<(f64, ColMat)> {
    let Plant::Continuous(c) = &p.plant else {
        return Err(Error::invalid(&p.source, "plant", "the LQR bound is for continuous plants"));
    };
    let w = &p.weights;
    let (q, r) = (w.state.to_dense().to_nalgebra(), w.input.to_dense().to_nalgebra());
    let n = w.cross.as_ref().map(ColMat::to_nalgebra);
    let (x, k) = care(&c.a, &c.b, &q, &r, n.as_ref())?;
    let m = p.starts.len() as f64;
    let bound = p
        .starts
        .iter()
        .map(|x0| {
            let e = nalgebra::DVector::from_iterator(x0.len(), x0.iter().zip(&p.x_e).map(|(a, b)| a - b));
            e.dot(&(&x * &e)) / m
        })
        .sum();
    Ok((bound, ColMat::from_nalgebra(&k)))
}

/// The size below which a bound is round-off of zero (see [`NEGLIGIBLE_BOUND`]).
fn negligible(p: &Problem) -> f64 {
    let a = p.plant.continuous().map_or(1.0, |c| c.a.amax()).max(f64::MIN_POSITIVE);
    let q = p.weights.state.to_dense().max_abs();
    let m = p.starts.len() as f64;
    let trace_w: f64 = p
        .starts
        .iter()
        .map(|x0| x0.iter().zip(&p.x_e).map(|(x, e)| (x - e) * (x - e)).sum::<f64>())
        .sum::<f64>()
        / m;
    NEGLIGIBLE_BOUND * q * trace_w / a
}

/// The output-feedback fit `K_lqr C^+` of a full-state gain.
fn output_fit(p: &Problem, k: &ColMat) -> Result<ColMat> {
    match &p.output {
        None => Ok(k.clone()),
        Some(c) => {
            let pinv = c
                .to_nalgebra()
                .pseudo_inverse(1e-12)
                .map_err(|e| Error::Solver(format!("pseudo-inverse of C: {e}")))?;
            Ok(ColMat::from_nalgebra(&(k.to_nalgebra() * pinv)))
        }
    }
}

/// Runs the benchmark on every problem, two systems at a time on two cores (rayon's
/// pool); `on_row` sees each row as its system finishes (to append it to a file); the
/// rows come back sorted by name.
pub fn benchmark_all(problems: &[&Problem], b: &BenchmarkSettings, on_row: &(dyn Fn(&BenchmarkRow) + Sync)) -> Vec<BenchmarkRow> {
    use rayon::prelude::*;
    let mut rows: Vec<BenchmarkRow> = problems
        .par_iter()
        .filter_map(|p| {
            // Once the stop token is requested no other system begins.
            if b.stop().requested() {
                return None;
            }
            let row = benchmark_problem(p, b);
            on_row(&row);
            Some(row)
        })
        .collect();
    rows.sort_by(|x, y| x.name.cmp(&y.name));
    rows
}

/// Runs the benchmark on one system.
pub fn benchmark_problem(p: &Problem, b: &BenchmarkSettings) -> BenchmarkRow {
    let t0 = Instant::now();
    let mut row = BenchmarkRow {
        name: p.name.clone(),
        nx: p.nx(),
        nu: p.nu(),
        ny: p.ny(),
        starts: p.starts.len(),
        open_loop_abscissa: f64::NAN,
        finite: None,
        infinite: None,
        reached_abscissa: f64::NAN,
        marginal: false,
        finite_gain: None,
        infinite_gain: None,
        infinite_start: String::new(),
        infinite_tries: Vec::new(),
        verdict: String::new(),
        lqr_bound: None,
        bound_note: String::new(),
        round_off: negligible(p),
        seconds: 0.0,
        error: String::new(),
        interrupted: false,
    };
    if let Err(e) = run(p, b, &mut row) {
        row.error = e.to_string();
    }
    row.seconds = t0.elapsed().as_secs_f64();
    row.interrupted = b.stop().requested();
    row
}

fn run(p: &Problem, b: &BenchmarkSettings, row: &mut BenchmarkRow) -> Result<()> {
    let Plant::Continuous(c) = &p.plant else {
        return Err(Error::invalid(&p.source, "plant", "the benchmark needs a continuous plant (J_inf)"));
    };
    row.open_loop_abscissa = Schur::new(&c.a)?.abscissa();
    let fit = match lqr(p) {
        Ok((bound, k)) => {
            row.lqr_bound = Some(bound);
            if bound <= row.round_off {
                row.lqr_bound = Some(0.0);
                row.bound_note =
                    format!("the Riccati value {bound:.3e} is round-off of zero (full-state feedback cancels the cost): the bound is 0");
            }
            Some(output_fit(p, &k)?)
        }
        Err(e) => {
            row.bound_note = e.to_string();
            None
        }
    };
    let zero = ColMat::zeros(p.nu(), p.ny());
    let fin = design(p, b.method, Starts::All, Some(&zero), &b.finite, &mut |_| {})?;
    row.finite = Some(phase(&fin.outcome, fin.breakdown.total));
    row.finite_gain = Some(fin.gain.clone());
    let ih = p.infinite_horizon(None)?;
    let at_finite = ih.evaluate(&fin.gain, None)?;
    row.reached_abscissa = at_finite.abscissa;
    // Every stabilising start, the one with the lowest J_inf first.
    let mut candidates = vec![("finite design", fin.gain.clone())];
    if let Some(k) = &fit {
        candidates.push(("LQR fit", k.clone()));
    }
    candidates.push(("zero", zero));
    let mut starts: Vec<(&str, ColMat, f64)> = Vec::new();
    for (label, k) in candidates {
        let e = ih.evaluate(&k, None)?;
        if !e.unstable() {
            starts.push((label, k, e.total));
        }
    }
    // (A stable sort: equal values keep the order above.)
    starts.sort_by(|x, y| x.2.total_cmp(&y.2));
    if starts.is_empty() {
        // Last try: a finite-horizon design from the LQR fit.
        if let Some(k) = &fit {
            let again = design(p, b.method, Starts::All, Some(k), &b.finite, &mut |_| {})?;
            let e = ih.evaluate(&again.gain, None)?;
            if !e.unstable() {
                starts.push(("finite design from the LQR fit", again.gain, e.total));
            }
        }
    }
    let on_infinite = p.as_infinite()?;
    // The kept design: its start, the design, its J_inf and its closed loop's abscissa.
    let mut best: Option<(&str, crate::synthesis::Design, f64, f64)> = None;
    // A start whose design fails is a try of NaN; its error ends the row only when no
    // start gave a design (what one start reached is not lost to another's failure).
    let mut failure = None;
    for (label, k, _) in starts {
        if b.stop().requested() && best.is_some() {
            break;
        }
        let tried = design(&on_infinite, b.method, Starts::All, Some(&k), &b.infinite, &mut |_| {}).and_then(|d| {
            let e = d
                .infinite
                .as_ref()
                .ok_or_else(|| Error::Solver("the infinite-horizon design has no J_inf".into()))?;
            let (total, abscissa, unstable) = (e.total, e.abscissa, e.unstable());
            Ok((d, total, abscissa, unstable))
        });
        let (inf, total, abscissa, unstable) = match tried {
            Ok(t) => t,
            Err(e) => {
                row.infinite_tries.push((label.to_string(), f64::NAN));
                failure.get_or_insert(e);
                continue;
            }
        };
        row.infinite_tries.push((label.to_string(), total));
        if unstable {
            if best.is_none() {
                row.reached_abscissa = abscissa;
            }
            continue;
        }
        if best
            .as_ref()
            .is_none_or(|&(_, _, j, _)| total < j - BETTER_START * j.abs() - row.round_off)
        {
            best = Some((label, inf, total, abscissa));
        }
    }
    if let (None, Some(e)) = (&best, failure) {
        return Err(e);
    }
    if let Some((label, inf, total, abscissa)) = best {
        row.reached_abscissa = abscissa;
        row.marginal = -abscissa <= MARGINAL * c.a.amax();
        row.infinite = Some(phase(&inf.outcome, total));
        row.infinite_gain = Some(inf.gain.clone());
        row.infinite_start = label.into();
        row.verdict = if row.at_bound() {
            GLOBAL_MINIMUM.into()
        } else {
            match certify_infinite_design(&on_infinite, &inf, Hessian::IfStationary, b.stop()) {
                Ok(c) => c.verdict.to_string(),
                Err(e) => format!("not certified: {e}"),
            }
        };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(bound: f64, j_inf: f64, round_off: f64) -> BenchmarkRow {
        BenchmarkRow {
            name: "S".into(),
            nx: 2,
            nu: 1,
            ny: 1,
            starts: 1,
            open_loop_abscissa: -1.0,
            finite: None,
            infinite: Some(Phase {
                cost: j_inf,
                iterations: 1,
                seconds: 0.0,
                termination: "cost_change".into(),
            }),
            infinite_start: "zero".into(),
            infinite_tries: vec![("zero".into(), j_inf)],
            verdict: String::new(),
            reached_abscissa: -1.0,
            marginal: false,
            finite_gain: None,
            infinite_gain: None,
            lqr_bound: Some(bound),
            bound_note: String::new(),
            round_off,
            seconds: 0.0,
            error: String::new(),
            interrupted: false,
        }
    }

    /// A requested stop token begins no system; a system run under one is marked.
    #[test]
    fn a_stop_request_begins_no_system_and_marks_the_one_it_cuts() {
        let p = Problem::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("problems/compleib/AC15.toml")).unwrap();
        let b = BenchmarkSettings::standard().unwrap();
        assert!(!benchmark_problem(&p, &b).interrupted);
        let token = crate::solvers::StopToken::new();
        let b = b.with_stop(token.clone());
        token.request();
        assert!(benchmark_all(&[&p, &p], &b, &|_| panic!("a system began")).is_empty());
        let cut = benchmark_problem(&p, &b);
        assert!(cut.interrupted && cut.finite.unwrap().termination == "interrupted");
    }

    /// A J_inf of -1e-13 on a bound that is round-off of zero respects it (IH of
    /// COMPleib); anything below a bound by more than both slacks does not.
    #[test]
    fn the_bound_check_allows_round_off_only() {
        assert!(row(0.0, -1.06e-13, 1e-12).respects_bound());
        assert!(!row(0.0, -1e-9, 1e-12).respects_bound());
        assert!(row(10.0, 10.0 * (1.0 - 1e-10), 1e-12).respects_bound());
        assert!(!row(10.0, 10.0 * (1.0 - 1e-8), 1e-12).respects_bound());
        assert!(!row(10.0, f64::NAN, 1e-12).respects_bound());
    }

    /// At the bound: within 1e-9 above it relative, or within the round-off scale
    /// above a bound of zero; never without a bound or a J_inf design.
    #[test]
    fn at_the_bound_means_within_its_tolerance_above_it() {
        assert!(row(10.0, 10.0 * (1.0 + 5e-10), 1e-12).at_bound());
        assert!(!row(10.0, 10.0 * (1.0 + 2e-9), 1e-12).at_bound());
        assert!(row(0.0, 2e-12, 3e-12).at_bound() && !row(0.0, 4e-12, 3e-12).at_bound());
        assert!(!row(10.0, f64::NAN, 1e-12).at_bound());
        let mut none = row(10.0, 10.0, 1e-12);
        none.lqr_bound = None;
        assert!(!none.at_bound());
        none.lqr_bound = Some(10.0);
        none.infinite = None;
        assert!(!none.at_bound());
    }
}
