//! What to run and when to stop: the method, the stopping rules of spec §6 and the
//! solver constants, validated when they are set.

use super::{BarzilaiBorwein, Bfgs, GaussNewton, NewtonTr};
use crate::error::{Error, Result};

/// Stopping rule on the change in cost between iterations (spec §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopRule {
    /// `|J_k - J_{k-1}| < tol` (paper section IV).
    #[default]
    Abs,
    /// `|J_k - J_{k-1}| / |J_{k-1}| < tol` (paper algorithms 1 and 2).
    Rel,
    /// Stop at a stationary point: `|g| <= tol max(|g_0| min(J / J_0, 1), |J| / max(1,
    /// |p|))` (the gradient relative to the first, lowered as the cost falls, or to the
    /// cost's own gradient scale at the gain `p`, whichever is larger: the references of
    /// a certificate's relative gradient), or when the best cost has fallen by at most
    /// [`NO_PROGRESS`] `|J|` over the last [`WINDOW`] iterations (no progress). One small `|dJ|` never stops it, nor does a gradient that is small
    /// only beside a huge first one (an unstable start).
    Stationary,
}

/// Iterations over which [`StopRule::Stationary`] looks for progress.
pub const WINDOW: u64 = 50;

/// The relative decrease of the best cost over [`WINDOW`] iterations at or below which
/// [`StopRule::Stationary`] ends a run: about 100 round-offs of `J` (1e-16 relative
/// each), so a run stops only where it no longer moves the cost at all. The slowest
/// progress measured on the paper's problems while still moving is far above it: IV-C
/// newton-tr from K = 0 falls about 3e-7 |J| per iteration after 1000 iterations.
pub const NO_PROGRESS: f64 = 1e-14;

impl StopRule {
    /// The name `FromStr` reads (`abs`, `rel`, `stationary`).
    pub fn name(self) -> &'static str {
        match self {
            StopRule::Abs => "abs",
            StopRule::Rel => "rel",
            StopRule::Stationary => "stationary",
        }
    }

    /// True when the step from `previous` to `current` meets the cost-change rule
    /// (`abs`, `rel`); never for `stationary`, which the monitor applies to the
    /// gradient and the best cost.
    pub fn met(self, previous: f64, current: f64, tolerance: f64) -> bool {
        let change = (previous - current).abs();
        match self {
            StopRule::Abs => change < tolerance,
            StopRule::Rel => change < tolerance * previous.abs(),
            StopRule::Stationary => false,
        }
    }
}

impl std::str::FromStr for StopRule {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "abs" => Ok(StopRule::Abs),
            "rel" => Ok(StopRule::Rel),
            "stationary" => Ok(StopRule::Stationary),
            other => Err(format!("expected `abs`, `rel` or `stationary`, found `{other}`")),
        }
    }
}

/// The minimisers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// Gradient descent with the Barzilai-Borwein step (paper Alg. 1 with eq. 20).
    Bb,
    /// Steepest descent with a Wolfe line search (paper Alg. 1 with eq. 19).
    Sd,
    /// argmin's L-BFGS.
    Lbfgs,
    /// Dense BFGS, the paper's Alg. 2.
    Bfgs,
    /// Our L-BFGS: the same iteration with an allocation-free two-loop recursion
    /// (for long parameter vectors, e.g. single shooting).
    LbfgsInPlace,
    /// Trust-region Newton-CG (Steihaug-Toint) on exact Hessian-vector products.
    NewtonTr,
    /// Levenberg-Marquardt on the Gauss-Newton model of the residual form.
    GaussNewton,
}

impl Method {
    /// The paper's and argmin's methods (the ones the reports compare).
    pub const ALL: [Method; 4] = [Method::Bb, Method::Sd, Method::Lbfgs, Method::Bfgs];
    /// Every method.
    pub const EVERY: [Method; 7] = [
        Method::Bb,
        Method::Sd,
        Method::Lbfgs,
        Method::Bfgs,
        Method::LbfgsInPlace,
        Method::NewtonTr,
        Method::GaussNewton,
    ];

    /// True for the methods that need Hessian-vector products.
    pub fn second_order(self) -> bool {
        matches!(self, Method::NewtonTr | Method::GaussNewton)
    }

    pub fn name(self) -> &'static str {
        match self {
            Method::Bb => "bb",
            Method::Sd => "sd",
            Method::Lbfgs => "lbfgs",
            Method::Bfgs => "bfgs",
            Method::LbfgsInPlace => "lbfgs-inplace",
            Method::NewtonTr => "newton-tr",
            Method::GaussNewton => "gauss-newton",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Method::EVERY
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("expected one of bb, sd, lbfgs, bfgs, lbfgs-inplace, newton-tr, gauss-newton, found `{s}`"))
    }
}

/// The Wolfe line search used by `sd` and `lbfgs`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LineSearch {
    #[default]
    MoreThuente,
    HagerZhang,
}

impl LineSearch {
    /// The name `FromStr` reads.
    pub fn name(self) -> &'static str {
        match self {
            LineSearch::MoreThuente => "more-thuente",
            LineSearch::HagerZhang => "hager-zhang",
        }
    }
}

impl std::str::FromStr for LineSearch {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "more-thuente" => Ok(LineSearch::MoreThuente),
            "hager-zhang" => Ok(LineSearch::HagerZhang),
            other => Err(format!("expected `more-thuente` or `hager-zhang`, found `{other}`")),
        }
    }
}

/// What the minimisers see of the cost `J`. The run's log, its stopping rules, its
/// result and every certificate stay in `J` itself; only the line searches, the
/// quasi-Newton updates and the trust-region models see the scaled cost.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CostScale {
    /// `J` itself.
    #[default]
    Linear,
    /// `ln J` (defined where `J > 0`): gradient `g / J`, Hessian
    /// `H / J - g g' / J^2` (the Gauss-Newton model `H_GN / J`, positive semidefinite),
    /// and the same minimisers and stationary points as `J`. Where the closed loop grows
    /// like `e^(a t)`, `J` grows like `e^(2 a T)` in the gain while `ln J` grows like
    /// `2 a T`: a line search along `-g` from `K = 0` on an unstable plant meets costs
    /// spanning tens of decades on `J`, and a few units on `ln J`. bfgs from K = 0 on
    /// COMPleib AC11 (`J_h` = 2.3e47 there) ends at 27.42 on J and at 3.0089 on `ln J`
    /// (the test `the_log_scale_designs_from_k_zero_on_a_strongly_unstable_plant`); over
    /// the library, see [`crate::studies::BenchmarkSettings::standard`]. The round-off
    /// tests of the second-order methods read the size of `ln J` as 1 (the round-off of
    /// `ln J` is the relative round-off of `J`).
    Log,
}

impl CostScale {
    /// The name `FromStr` reads (`linear`, `log`).
    pub fn name(self) -> &'static str {
        match self {
            CostScale::Linear => "linear",
            CostScale::Log => "log",
        }
    }
}

impl std::str::FromStr for CostScale {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "linear" => Ok(CostScale::Linear),
            "log" => Ok(CostScale::Log),
            other => Err(format!("expected `linear` or `log`, found `{other}`")),
        }
    }
}

/// Stopping rules and solver constants.
#[derive(Clone, Debug)]
pub struct Settings {
    rule: StopRule,
    tolerance: f64,
    /// Stop when the gradient norm is at or below this (0 = off).
    gradient_tolerance: f64,
    max_iter: u64,
    /// Stop after the iteration that passes this many seconds of wall time (a
    /// benchmark's budget per run; `None` = no limit).
    time_limit: Option<f64>,
    /// L-BFGS memory.
    memory: usize,
    line_search: LineSearch,
    /// What the minimisers see of the cost.
    scale: CostScale,
    /// Wolfe constants `(c1, c2)` of the More-Thuente line search (`sd`, `lbfgs`, `bfgs`).
    wolfe: (f64, f64),
    barzilai_borwein: BarzilaiBorwein,
    bfgs: Bfgs,
    newton_tr: NewtonTr,
    gauss_newton: GaussNewton,
    /// The stop request the runs watch (default: the process's, set by Ctrl-C).
    stop: super::StopToken,
}

impl Settings {
    // Read access: every field is set through a validating `with_*` builder.

    pub fn rule(&self) -> StopRule {
        self.rule
    }

    pub fn tolerance(&self) -> f64 {
        self.tolerance
    }

    pub fn gradient_tolerance(&self) -> f64 {
        self.gradient_tolerance
    }

    pub fn max_iter(&self) -> u64 {
        self.max_iter
    }

    pub fn time_limit(&self) -> Option<f64> {
        self.time_limit
    }

    pub fn memory(&self) -> usize {
        self.memory
    }

    pub fn line_search(&self) -> LineSearch {
        self.line_search
    }

    pub fn wolfe(&self) -> (f64, f64) {
        self.wolfe
    }

    pub fn scale(&self) -> CostScale {
        self.scale
    }

    pub fn barzilai_borwein(&self) -> &BarzilaiBorwein {
        &self.barzilai_borwein
    }

    pub fn bfgs(&self) -> &Bfgs {
        &self.bfgs
    }

    pub fn newton_tr(&self) -> &NewtonTr {
        &self.newton_tr
    }

    pub fn gauss_newton(&self) -> &GaussNewton {
        &self.gauss_newton
    }

    pub fn stop(&self) -> &super::StopToken {
        &self.stop
    }

    /// The cost-change rule for people: `|ΔJ| < 1e-3` or `|ΔJ|/|J| < 1e-8`.
    pub fn rule_text(&self) -> String {
        match self.rule {
            StopRule::Abs => format!("|ΔJ| < {:e}", self.tolerance),
            StopRule::Rel => format!("|ΔJ|/|J| < {:e}", self.tolerance),
            StopRule::Stationary => format!(
                "|g| <= {:e} max(|g_0| min(J/J_0, 1), |J|/max(1, |p|)) or the best J down by at most {NO_PROGRESS:e} |J| over {WINDOW} iterations",
                self.tolerance
            ),
        }
    }

    /// The cost-change rule with `tolerance > 0`; everything else at its default
    /// (no gradient test, 10 000 iterations, memory 10, More-Thuente with c = (1e-4, 0.9)).
    pub fn new(rule: StopRule, tolerance: f64) -> Result<Self> {
        Settings {
            rule,
            tolerance: 1.0,
            gradient_tolerance: 0.0,
            max_iter: 10_000,
            time_limit: None,
            memory: 10,
            line_search: LineSearch::default(),
            scale: CostScale::default(),
            wolfe: (1e-4, 0.9),
            barzilai_borwein: BarzilaiBorwein::new(),
            bfgs: Bfgs::new(),
            newton_tr: NewtonTr::new(),
            gauss_newton: GaussNewton::new(),
            stop: super::StopToken::process(),
        }
        .with_tolerance(tolerance)
    }

    /// Tolerance of the cost-change rule, finite and > 0.
    pub fn with_tolerance(mut self, tolerance: f64) -> Result<Self> {
        self.tolerance = Error::positive("settings", "tolerance", tolerance)?;
        Ok(self)
    }

    /// Gradient-norm tolerance, finite and >= 0 (0 switches the test off).
    pub fn with_gradient_tolerance(mut self, tolerance: f64) -> Result<Self> {
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(Error::invalid(
                "settings",
                "gradient_tolerance",
                format!("expected a finite number >= 0, found {tolerance}"),
            ));
        }
        self.gradient_tolerance = tolerance;
        Ok(self)
    }

    /// Iteration limit, >= 1.
    pub fn with_max_iter(mut self, max_iter: u64) -> Result<Self> {
        if max_iter == 0 {
            return Err(Error::invalid("settings", "max_iter", "expected at least 1 iteration, found 0"));
        }
        self.max_iter = max_iter;
        Ok(self)
    }

    /// Wall-time budget in seconds, finite and > 0.
    pub fn with_time_limit(mut self, seconds: f64) -> Result<Self> {
        if !(seconds.is_finite() && seconds > 0.0) {
            return Err(Error::invalid(
                "settings",
                "time_limit",
                format!("expected a finite number of seconds > 0, found {seconds}"),
            ));
        }
        self.time_limit = Some(seconds);
        Ok(self)
    }

    /// Runs with these settings watch `token` instead of the process's stop request.
    pub fn with_stop(mut self, token: super::StopToken) -> Self {
        self.stop = token;
        self
    }

    /// L-BFGS memory, >= 1.
    pub fn with_memory(mut self, memory: usize) -> Result<Self> {
        if memory == 0 {
            return Err(Error::invalid("settings", "memory", "expected at least 1 stored pair, found 0"));
        }
        self.memory = memory;
        Ok(self)
    }

    /// Wolfe constants, `0 < c1 < c2 < 1`.
    pub fn with_wolfe(mut self, c1: f64, c2: f64) -> Result<Self> {
        if !(0.0 < c1 && c1 < c2 && c2 < 1.0) {
            return Err(Error::invalid(
                "settings",
                "wolfe",
                format!("expected 0 < c1 < c2 < 1, found c1 = {c1}, c2 = {c2}"),
            ));
        }
        self.wolfe = (c1, c2);
        Ok(self)
    }

    /// The stopping rule (its tolerance stays; see [`Settings::with_tolerance`]).
    pub fn with_rule(mut self, rule: StopRule) -> Self {
        self.rule = rule;
        self
    }

    /// Barzilai-Borwein constants (`bb`), validated by their own builder.
    pub fn with_barzilai_borwein(mut self, bb: BarzilaiBorwein) -> Self {
        self.barzilai_borwein = bb;
        self
    }

    /// BFGS constants (`bfgs`), validated by their own builder.
    pub fn with_bfgs(mut self, bfgs: Bfgs) -> Self {
        self.bfgs = bfgs;
        self
    }

    /// Trust-region Newton constants (`newton-tr`), validated by their own builder.
    pub fn with_newton_tr(mut self, newton_tr: NewtonTr) -> Self {
        self.newton_tr = newton_tr;
        self
    }

    /// Levenberg-Marquardt constants (`gauss-newton`), validated by their own builder.
    pub fn with_gauss_newton(mut self, gauss_newton: GaussNewton) -> Self {
        self.gauss_newton = gauss_newton;
        self
    }

    pub fn with_line_search(mut self, line_search: LineSearch) -> Self {
        self.line_search = line_search;
        self
    }

    /// What the minimisers see of the cost (see [`CostScale`]).
    pub fn with_scale(mut self, scale: CostScale) -> Self {
        self.scale = scale;
        self
    }
}
