//! `trajbench certify`.

use super::{num, Format};
use crate::error::{Error, Result};
use crate::problem::gain_file;
use crate::studies::certificate::{certify_gain, Certificate};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct CertifyArgs {
    /// Problem file (TOML).
    pub problem: PathBuf,
    /// Gain file: nu rows of ny comma-separated numbers (default: the problem's initial gain).
    #[arg(long)]
    pub gain: Option<PathBuf>,
    /// Use only design start I (0-based); default: the mean over all design starts.
    #[arg(long, value_name = "I")]
    pub start: Option<usize>,
    /// Relative gradient at or below which the gain counts as stationary.
    #[arg(long, default_value_t = crate::studies::certificate::GRADIENT_TOLERANCE, value_name = "TOL")]
    pub gradient_tol: f64,
    /// A run's first gradient norm (log.csv's first row; a sweep's `gradient_norm /
    /// relative_gradient`): the relative gradient is taken against the larger of it and
    /// |J| / max(1, |K|) (without it, against |J| / max(1, |K|) alone).
    #[arg(long, value_name = "NORM")]
    pub first_gradient: Option<f64>,
    /// Certify the gain as a design on the infinite-horizon cost J_inf (continuous LQ
    /// plants; always for a problem with horizon = "infinite").
    #[arg(long)]
    pub infinite: bool,
    #[command(flatten)]
    pub structure: super::Structure,
    #[command(flatten)]
    pub products: super::Products,
    /// `table` or `json` (csv has no meaning here).
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

pub fn run(a: &CertifyArgs) -> Result<()> {
    let s = a.products.apply(a.structure.load(&a.problem)?);
    let (nu, ny) = s.gain_shape();
    let gain = match &a.gain {
        Some(p) => gain_file::read_matrix(p, nu, ny)?,
        None => s.initial_gain()?,
    };
    if let Some(g) = a.first_gradient {
        if !(g.is_finite() && g > 0.0) {
            return Err(Error::invalid(
                "command line",
                "--first-gradient",
                format!("expected a finite norm > 0, found {g}"),
            ));
        }
    }
    // No Ctrl-C handler here: the default one ends the command at once, and a
    // certificate has nothing to write before it is finished.
    let c = certify_gain(
        &s,
        &gain,
        a.start,
        a.infinite,
        a.first_gradient,
        a.gradient_tol,
        &crate::solvers::StopToken::new(),
    )?;
    match a.format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&c)?),
        Format::Table => print!("{}", table(&c)),
        Format::Csv => {
            return Err(Error::invalid(
                "command line",
                "--format",
                "certify prints a table or json, not csv",
            ));
        }
    }
    Ok(())
}

use crate::synthesis::certificate::ROUND_OFF_MARGIN;

/// The certificate for people.
pub(crate) fn table(c: &Certificate) -> String {
    use crate::studies::certificate::Eigen;
    let hessian = match c.eigen {
        Eigen::Skipped => "not formed (the gradient test decides)".to_string(),
        eigen => format!(
            "lambda_min {}, lambda_max {}; {}; {} products",
            num(c.lambda_min),
            num(c.lambda_max),
            match (eigen, c.negative) {
                // Counted below the relative band, so a witness (inside the band) can stand beside 0.
                (Eigen::Dense, Some(n)) => format!(
                    "exact (dense Hessian), {n} below -{:e} max|lambda|",
                    crate::studies::certificate::CURVATURE_TOLERANCE
                ),
                _ => "Lanczos (extreme Ritz values)".to_string(),
            },
            c.products
        ),
    };
    let hessian = match c.witness {
        Some(a) => format!(
            "{hessian}; J is not convex along lambda_min's eigenvector (second difference negative at step {})",
            num(a)
        ),
        None => hessian,
    };
    let excited = format!(
        "{} directions the trajectories excite (outputs above 1e-7 of the strongest amplitude); lambda_min on them {}",
        c.excited,
        num(c.lambda_min_excited)
    );
    let round_off = measured(
        c.gradient_round_off,
        "the Hessian is not formed",
        "absolute (central differences of the gradient against H v)",
        ("the gradient", c.gradient_norm),
        "no smaller gradient is resolved here",
    );
    let resolution = measured(
        c.hessian_asymmetry,
        "the Hessian is not formed densely",
        "(|H - H'|/2 of the formed Hessian: its eigenvalues' error, measured)",
        ("lambda_min", if c.lambda_min < 0.0 { -c.lambda_min } else { f64::INFINITY }),
        "its sign is barely resolved",
    );
    let scaling = match &c.scaling {
        None => String::new(),
        Some(s) => format!(
            "scaling       J(K_e) - J along the formation scaling (internal modes times e, their gains over e): {}\n",
            s.steps
                .iter()
                .zip(s.change.iter().zip(&s.gain_norm))
                .map(|(e, (d, k))| format!("e = {e}: {} at |K_e| {}", num(*d), num(*k)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    format!(
        "{:<14}{}\ngradient      {} (relative {})\nround-off     {}\nfree entries  {} ({} flat: act on outputs no start excites)\nHessian       {}\nresolution    {}\nexcited       {}\n{scaling}verdict       {}\n",
        // "J" for J_h, as everywhere else in the command line's tables.
        if c.objective == "J_inf" { "J_inf" } else { "J" },
        num(c.cost),
        num(c.gradient_norm),
        num(c.relative_gradient),
        round_off,
        c.free,
        c.flat,
        hessian,
        resolution,
        excited,
        c.verdict
    )
}

/// A measured error for the table: `value` and what it is, `not measured (why)` when
/// NaN, and "`subject` is within [`ROUND_OFF_MARGIN`]x of it: `consequence`" when the
/// subject's size is.
fn measured(value: f64, why: &str, what: &str, (subject, size): (&str, f64), consequence: &str) -> String {
    if value.is_nan() {
        return format!("not measured ({why})");
    }
    let near = if size <= ROUND_OFF_MARGIN * value {
        format!("; {subject} is within {ROUND_OFF_MARGIN}x of it: {consequence}")
    } else {
        String::new()
    };
    format!("{} {what}{near}", num(value))
}
