//! `trajbench synthesize`: one static-feedback design, written to a folder.

use super::{num, Format};
use crate::error::{Error, Result};
use crate::linalg::ColMat;
use crate::problem::{gain_file, Problem};
use crate::solvers::{Method, Record, Settings};
use crate::synthesis::{design, design_then_infinite, named_gain, settings_with, Design, DesignCost, Overrides, Starts, OVERRIDES};
use clap::Args;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct SynthesizeArgs {
    /// Problem file (TOML).
    pub problem: PathBuf,
    /// bb | sd | lbfgs | bfgs | lbfgs-inplace | newton-tr | gauss-newton.
    #[arg(long, default_value = "bfgs")]
    pub method: String,
    /// Certify the design (gradient, Hessian eigenvalues on the non-flat entries, verdict:
    /// see `trajbench certify`); goes into summary.json.
    #[arg(long)]
    pub certify: bool,
    /// With --certify: restart a design certified as a saddle along its direction of
    /// negative curvature, at most this many times (0: never; default 3).
    #[arg(long, value_name = "N")]
    pub escapes: Option<usize>,
    /// Design on this start only (0-based); default: the mean over every design start.
    #[arg(long)]
    pub start: Option<usize>,
    /// After the finite-horizon design, continue on the infinite-horizon cost J_inf from
    /// its gain when that stabilises the loop (continuous LQ plants).
    #[arg(long)]
    pub then_infinite: bool,
    /// Initial gain: `zero`, `lqr` (infinite-horizon discrete LQR), `relaxation` (fitted to
    /// the Gauss-Newton QP's trajectories) or a gain file; default: the problem's.
    #[arg(long)]
    pub init: Option<String>,
    #[command(flatten)]
    pub structure: super::Structure,
    #[command(flatten)]
    pub products: super::Products,
    #[command(flatten)]
    pub stop: StopArgs,
    /// L-BFGS memory; default: the problem file's solver.memory, else 10.
    #[arg(long)]
    pub memory: Option<usize>,
    /// more-thuente | hager-zhang (sd and lbfgs); default: the problem file's solver.line_search, else more-thuente.
    #[arg(long)]
    pub line_search: Option<String>,
    /// Output folder for gain.csv, log.csv and summary.json; default runs/PROBLEM-METHOD.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "table")]
    pub format: Format,
}

/// The stopping rule's command-line overrides (each defaults to the problem file's).
#[derive(Clone, Debug, Default, PartialEq, Args, serde::Serialize, serde::Deserialize)]
pub struct StopArgs {
    /// Tolerance of the cost-change rule (> 0); default: the problem's.
    #[arg(long)]
    pub tol: Option<f64>,
    /// abs | rel | stationary (|g| <= tol max(|g_0| min(J/J_0, 1), |J|/max(1, |K|)), or no
    /// progress over 50 iterations);
    /// default: the problem's.
    #[arg(long)]
    pub rule: Option<String>,
    /// Also stop when the gradient norm is at or below this.
    #[arg(long)]
    pub gradient_tol: Option<f64>,
    /// Iteration limit; default: the problem's.
    #[arg(long)]
    pub max_iter: Option<u64>,
    /// Wall-time budget per design in seconds: the run ends after the iteration that
    /// passes it (termination `time_limit`, best point kept); what it reaches then
    /// depends on the machine's speed.
    #[arg(long, value_name = "SECONDS")]
    pub time_limit: Option<f64>,
    /// linear | log: what the minimisers see of J (log: ln J, the same minimisers, for
    /// plants whose cost spans tens of decades from the initial gain, an unstable plant
    /// from K = 0); default: the problem file's solver.scale, else linear.
    #[arg(long)]
    pub scale: Option<String>,
}

/// Settings from the problem file with the command line's overrides; a bad value
/// names its flag.
pub(crate) fn settings(s: &Problem, o: &StopArgs, memory: Option<usize>, line_search: Option<&str>) -> Result<Settings> {
    let overrides = Overrides {
        tol: o.tol,
        rule: o.rule.clone(),
        gradient_tol: o.gradient_tol,
        max_iter: o.max_iter,
        memory,
        line_search: line_search.map(str::to_string),
        time_limit: o.time_limit,
        scale: o.scale.clone(),
    };
    settings_with(s, &overrides).map_err(|e| super::as_flag(e, OVERRIDES))
}

/// Estimated seconds per evaluation from which `synthesize` says so before it starts.
const LONG_EVALUATION: f64 = 5.0;

pub(crate) fn parse_method(m: &str, field: &str) -> Result<Method> {
    m.parse().map_err(|msg| Error::invalid("command line", field, msg))
}

/// The log file: one CSV row per iteration, flushed as it is written, so an
/// interrupted run keeps every row it made.
struct LogFile {
    path: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
    error: Option<Error>,
}

impl LogFile {
    fn create(path: &Path) -> Result<Self> {
        let file = std::fs::File::create(path).map_err(|source| Error::Write { path: path.into(), source })?;
        let mut log = LogFile {
            path: path.into(),
            file: std::io::BufWriter::new(file),
            error: None,
        };
        log.line("iteration,J,gradient_norm,step_norm,evaluations,diverged_trials,seconds,note");
        Ok(log)
    }

    fn line(&mut self, text: &str) {
        if self.error.is_some() {
            return;
        }
        if let Err(source) = writeln!(self.file, "{text}").and_then(|_| self.file.flush()) {
            self.error = Some(Error::Write {
                path: self.path.clone(),
                source,
            });
        }
    }

    fn row(&mut self, r: &Record) {
        let note = if r.note.contains([',', '"']) {
            format!("\"{}\"", r.note.replace('"', "\"\""))
        } else {
            r.note.clone()
        };
        self.line(&format!(
            "{},{},{},{},{},{},{:.6},{}",
            r.iteration,
            num(r.cost),
            num(r.gradient_norm),
            num(r.step_norm),
            r.evaluations,
            r.diverged_trials,
            r.seconds,
            note
        ));
    }
}

pub fn run(a: &SynthesizeArgs) -> Result<()> {
    if a.format == Format::Csv {
        return Err(Error::invalid(
            "command line",
            "--format",
            "synthesize prints a table or json, not csv (its rows are in DIR/log.csv)",
        ));
    }
    let s = a.products.apply(a.structure.load(&a.problem)?);
    let method = parse_method(&a.method, "--method")?;
    // Options a method would ignore are refused rather than silently dropped.
    if a.line_search.is_some() && !matches!(method, Method::Sd | Method::Lbfgs) {
        return Err(Error::invalid(
            "command line",
            "--line-search",
            format!(
                "chooses argmin's line search of sd and lbfgs; {method} runs {}",
                match method {
                    Method::Bfgs | Method::LbfgsInPlace => "its own More-Thuente search",
                    Method::Bb => "a nonmonotone step-size rule, no line search",
                    _ => "a trust region or a damped step, no line search",
                }
            ),
        ));
    }
    if a.escapes.is_some() && !a.certify {
        return Err(Error::invalid(
            "command line",
            "--escapes",
            "restarts designs that --certify finds to be saddles; add --certify",
        ));
    }
    let on_infinite = s.infinite || a.then_infinite;
    if a.escapes.is_some() && on_infinite {
        return Err(Error::invalid(
            "command line",
            "--escapes",
            "restarts finite-horizon designs from their saddles; this design ends on J_inf (--certify certifies it without restarts)",
        ));
    }
    if a.memory.is_some() && !matches!(method, Method::Lbfgs | Method::LbfgsInPlace) {
        return Err(Error::invalid(
            "command line",
            "--memory",
            format!("is the L-BFGS memory (lbfgs, lbfgs-inplace); {method} has none"),
        ));
    }
    let st = settings(&s, &a.stop, a.memory, a.line_search.as_deref())?;
    let starts = match a.start {
        Some(i) => Starts::One(s.start_at(i).map(|_| i)?),
        None => Starts::All,
    };
    // Before a warm start is computed or the plant sampled (which a huge problem would
    // not survive either).
    crate::synthesis::check_memory(&s, method, starts, &st, 1)?;
    // A huge problem is not silent: say what one evaluation will take before the first.
    let per = crate::synthesis::evaluation_estimate(&s, starts);
    if per >= LONG_EVALUATION {
        eprintln!(
            "note: one cost-and-gradient evaluation of this problem ({} states, {} steps) is estimated at {per:.0} s; \
             log.csv gets a row per iteration (several evaluations each)",
            s.nx(),
            s.steps()
        );
    }
    let initial: Option<ColMat> = match a.init.as_deref() {
        None => None,
        Some(name) => match named_gain(&s, name, a.start)? {
            Some(k) => Some(k),
            None => Some(gain_file::read_matrix(Path::new(name), s.nu(), s.ny())?),
        },
    };
    if a.then_infinite {
        // Checked before any file is created.
        s.infinite_horizon(a.start)?;
    }
    // Check the start index (and that the objective can be built) before creating any file.
    s.gain_objective(a.start)?;
    let out = a.out.clone().unwrap_or_else(|| {
        let mut name = format!("{}-{}", s.name, method);
        if let Some(i) = a.start {
            name.push_str(&format!("-start{i}"));
        }
        PathBuf::from("runs").join(name)
    });
    let run = super::run_folder::RunFolder::create(&out, &["gain.csv", "log.csv", "summary.json"])?;
    let dir = run.path().to_path_buf();
    let mut log = LogFile::create(&dir.join("log.csv"))?;
    super::install_interrupt_handler();
    let certify = a.certify;
    let escapes = a.escapes.unwrap_or(crate::synthesis::MAX_ESCAPES);
    // The certificate (or why there is none: a gain that does not stabilise, a Ctrl-C
    // before its Hessian was formed) and the saddles left; the design is written either
    // way.
    type Certified = (
        std::result::Result<crate::studies::certificate::Certificate, String>,
        Vec<crate::synthesis::Escape>,
    );
    let (d, certified): (Design, Option<Certified>) = if on_infinite {
        let d = if a.then_infinite {
            design_then_infinite(&s, method, starts, initial.as_ref(), &st, &mut |r| log.row(r))?
        } else {
            design(&s, method, starts, initial.as_ref(), &st, &mut |r| log.row(r))?
        };
        // The J_inf design's certificate (no restarts).
        let certified = certify.then(|| {
            let c = crate::synthesis::certify_infinite_design(&s, &d, crate::studies::certificate::Hessian::Always, st.stop());
            (c.map_err(|e| e.to_string()), Vec::new())
        });
        (d, certified)
    } else if certify {
        let c = crate::synthesis::certified_design(&s, method, starts, initial.as_ref(), &st, escapes, &mut |r| log.row(r))?;
        (c.design, Some((c.certificate, c.escapes)))
    } else {
        (design(&s, method, starts, initial.as_ref(), &st, &mut |r| log.row(r))?, None)
    };
    if let Some(e) = log.error.take() {
        eprintln!("warning: {e}");
    }
    gain_file::write_matrix(&dir.join("gain.csv"), &d.gain)?;
    let mut summary = summary_json(&s, &d, &out);
    if let serde_json::Value::Object(m) = &mut summary {
        m.insert("settings".into(), crate::report::settings_json(&st));
        m.insert("all_state_products".into(), s.synthesis.all_state_products.into());
        m.insert("run_id".into(), run.id.clone().into());
    }
    let mut uncertified = false;
    if let (Some((c, escapes)), serde_json::Value::Object(m)) = (&certified, &mut summary) {
        match c {
            Ok(c) => {
                m.insert("certificate".into(), serde_json::to_value(c)?);
            }
            Err(e) => {
                eprintln!("warning: no certificate: {e}");
                uncertified = true;
                m.insert("certificate".into(), serde_json::Value::Null);
                m.insert("certificate_error".into(), e.clone().into());
            }
        }
        m.insert("escapes".into(), serde_json::to_value(escapes)?);
    }
    gain_file::write_atomic(&dir.join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    drop(log);
    run.commit()?;
    match a.format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&summary)?),
        Format::Csv | Format::Table => {
            print_table(&s, &d, &out);
            if let Some((c, escapes)) = &certified {
                for e in escapes {
                    println!(
                        "escape       saddle J = {} (lambda_min {}): step {} along it gives {}, restarted to J = {} in {} iterations",
                        num(e.saddle_cost),
                        num(e.lambda_min),
                        num(e.step),
                        num(e.stepped_cost),
                        num(e.cost),
                        e.iterations
                    );
                }
                if let Ok(c) = c {
                    for line in super::certify::table(c).lines() {
                        println!("certificate  {line}");
                    }
                }
            }
        }
    }
    if d.outcome.termination == crate::solvers::Termination::Interrupted {
        // The same non-zero status as an interrupted sweep; everything is written.
        return Err(Error::Solver(format!(
            "interrupted after iteration {}: the design so far is in {}/{{gain.csv, log.csv, summary.json}}; continue it with --init {}",
            d.outcome.iterations,
            out.display(),
            out.join("gain.csv").display()
        )));
    }
    if uncertified && st.stop().requested() {
        // A Ctrl-C during the certificate: the design is whole and written; the command
        // that gives the certificate it would have had (restarts from a saddle aside).
        let mut command = format!(
            "trajbench certify {} --gain {}",
            a.problem.display(),
            out.join("gain.csv").display()
        );
        if let Some(i) = a.start {
            command.push_str(&format!(" --start {i}"));
        }
        if let Some(m) = &a.structure.mask {
            command.push_str(&format!(" --mask {m}"));
        }
        if on_infinite && !s.infinite {
            command.push_str(" --infinite");
        }
        if a.products.all_state_products {
            command.push_str(" --all-state-products");
        }
        if let Some(first) = d.outcome.log.first() {
            command.push_str(&format!(" --first-gradient {:?}", first.gradient_norm));
        }
        return Err(Error::Solver(format!(
            "interrupted during the certificate, before its Hessian was formed: the design is in {}/{{gain.csv, log.csv, summary.json}}; certify it with `{command}`",
            out.display()
        )));
    }
    Ok(())
}

pub(crate) fn summary_json(s: &Problem, d: &Design, out: &Path) -> serde_json::Value {
    let mut v = crate::report::design_json(s, d);
    if let serde_json::Value::Object(m) = &mut v {
        m.insert("gain_file".into(), out.join("gain.csv").display().to_string().into());
        m.insert("log_file".into(), out.join("log.csv").display().to_string().into());
    }
    v
}

fn print_table(s: &Problem, d: &Design, out: &Path) {
    let o = &d.outcome;
    println!("problem      {} ({})", s.name, s.source);
    println!("method       {}", o.method);
    println!(
        "starts       {}",
        match d.starts {
            Starts::All => format!("mean over {} design starts", s.starts.len()),
            Starts::One(i) => format!("start {i}"),
        }
    );
    println!("J            {}", num(d.breakdown.total));
    for (n, v) in d.part_names.iter().zip(&d.breakdown.parts) {
        println!("  {n:<10} {}", num(*v));
    }
    println!(
        "rounding     J moves by {:.1e} relative when the gain and the starts move by one rounding unit",
        d.rounding
    );
    if let Some(w) = crate::report::design_rounding_warning(d.rounding) {
        eprintln!("warning: {w}");
    }
    if let Some(w) = &d.warmup {
        println!(
            "warm-up      J_h = {} after {} iterations ({}), then J_inf",
            num(w.cost),
            w.iterations,
            w.termination
        );
    }
    if let Some(e) = &d.infinite {
        match (d.cost, e.unstable()) {
            (DesignCost::Infinite, _) => println!("J_inf        {} (designed on J_inf)", num(e.total)),
            (_, true) => println!(
                "J_inf        inf: no stabilising gain found (spectral abscissa of A - B K C reached {:.4e})",
                e.abscissa
            ),
            (_, false) => println!("J_inf        {}", num(e.total)),
        }
    }
    println!(
        "iterations   {} ({} evaluations, {}{} diverged trials, {} resets) in {:.3} s",
        o.iterations,
        o.cost_evaluations,
        if o.hessian_products > 0 {
            format!("{} Hessian-vector products, ", o.hessian_products)
        } else {
            String::new()
        },
        o.diverged_trials,
        o.resets,
        o.seconds
    );
    println!("termination  {} (gradient norm {:.3e})", o.termination, o.gradient_norm);
    if o.returned_iteration != o.iterations {
        println!(
            "returned     the best iterate, iteration {} (the last, iteration {}, had J = {})",
            o.returned_iteration,
            o.last.0,
            num(o.last.1)
        );
    }
    let cl = &d.closed_loop;
    if s.nonlinear.is_some() {
        println!("linearised   the closed loop below is the linearisation's at the equilibrium (its local stability)");
    }
    println!(
        "closed loop  max Re eig(A-BK) = {:.4e}, max |eig(Ad-BdK)| = {:.10}; excited subsystem ({} states): {:.4e}, {:.10}",
        cl.abscissa,
        cl.radius,
        cl.excited.len(),
        cl.abscissa_excited,
        cl.radius_excited
    );
    if let Some(h) = &d.holdout {
        let each: Vec<String> = h.starts.iter().map(|e| num(e.total)).collect();
        println!("held out     J = {} (per start: {})", num(h.total), each.join(", "));
    }
    println!("wrote        {}/{{gain.csv, log.csv, summary.json}}", out.display());
}
