//! `trajbench eval`.

use super::{json_num, num, Format};
use crate::error::{Error, Result};
use crate::model::Variant;
use crate::objective::OVERFLOW;
use crate::objective::{gradient_check, GainBreakdown, GradientCheck, InfiniteEvaluation, Objective};
use crate::problem::gain_file;
use crate::rollout::Evaluation;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Problem file (TOML).
    pub problem: PathBuf,
    /// Gain file: nu rows of ny comma-separated numbers (default: the problem's initial gain).
    #[arg(long)]
    pub gain: Option<PathBuf>,
    #[command(flatten)]
    pub structure: super::Structure,
    /// Use only design start I (0-based); default: the mean over all design starts.
    #[arg(long, value_name = "I")]
    pub start: Option<usize>,
    /// Time step h (must divide the horizon).
    #[arg(long, value_name = "H")]
    pub step: Option<f64>,
    /// Model variant (robot teams).
    #[arg(long, value_parser = ["paper", "derived"])]
    pub variant: Option<String>,
    /// Also evaluate the infinite-horizon cost J_inf (continuous LQ plants; always for a
    /// problem with horizon = "infinite").
    #[arg(long)]
    pub infinite: bool,
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Also compare the exact gradient with central finite differences.
    #[arg(long)]
    pub gradient_check: bool,
}

/// Why a J_inf is infinite, for people.
fn unstable_reason(e: &InfiniteEvaluation) -> String {
    format!(
        "J_inf is infinite: A - B K C is not Hurwitz (an eigenvalue has real part {:.6e} >= 0)",
        e.abscissa
    )
}

pub fn run(a: &EvalArgs) -> Result<()> {
    let mut s = a.structure.load(&a.problem)?;
    if let Some(h) = a.step {
        s = s.with_step(h)?;
    }
    if let Some(v) = &a.variant {
        let v: Variant = v.parse().map_err(|m| Error::invalid("command line", "--variant", m))?;
        s = s.with_variant(v)?;
    }
    let (nu, ny) = s.gain_shape();
    let gain = match &a.gain {
        Some(p) => gain_file::read_matrix(p, nu, ny)?,
        None => s.initial_gain()?,
    };
    let indices: Vec<usize> = match a.start {
        Some(i) => vec![i],
        None => (0..s.starts.len()).collect(),
    };
    let gain_label = a
        .gain
        .as_ref()
        .map_or_else(|| "initial gain of the problem".to_string(), |p| p.display().to_string());
    let want_infinite = s.infinite || a.infinite;
    let infinite = if want_infinite {
        let ih = s.infinite_horizon(a.start)?;
        let e = ih.evaluate(&gain, None)?;
        let check = if a.gradient_check && s.infinite {
            if e.unstable() {
                return Err(Error::invalid("command line", "--gradient-check", unstable_reason(&e)));
            }
            Some(gradient_check(&ih, &ih.params(&gain), None, 1e-5))
        } else {
            None
        };
        Some((e, check))
    } else {
        None
    };
    // The finite-horizon cost, unless the problem is infinite-horizon only.
    let finite = if s.infinite {
        None
    } else {
        let fb = s.gain_objective(a.start)?;
        let b = fb.breakdown(&gain);
        let check = checked(a.gradient_check, fb.as_ref(), &b, || fb.params(&gain))?;
        Some((fb.part_names(), b, check))
    };
    // A nonlinear plant's cost beside its linearisation's, same gain and starts.
    let linearised = match (&s.nonlinear, s.infinite) {
        (Some(_), false) => Some(s.linearised().feedback(a.start)?.breakdown(&gain).total),
        _ => None,
    };
    match a.format {
        Format::Json => {
            let mut obj = serde_json::Map::new();
            obj.insert("problem".into(), s.name.clone().into());
            obj.insert("gain".into(), gain_label.into());
            obj.insert("step".into(), s.step.into());
            if let Some(t) = &s.team {
                obj.insert("variant".into(), format!("{:?}", t.team.variant).to_lowercase().into());
            }
            if let Some((names, b, check)) = &finite {
                obj.insert("J".into(), json_num(b.total));
                for (n, v) in names.iter().zip(&b.parts) {
                    obj.insert(n.clone(), json_num(*v));
                }
                obj.insert("diverged".into(), b.diverged().into());
                obj.insert("overflow".into(), b.overflows().into());
                if let Some(l) = linearised {
                    obj.insert("J_linearised".into(), json_num(l));
                }
                let starts: Vec<serde_json::Value> = indices.iter().zip(&b.starts).map(|(i, ev)| start_json(*i, ev, names)).collect();
                obj.insert("starts".into(), starts.into());
                if let Some(c) = check {
                    obj.insert("gradient_check".into(), check_json(c));
                }
            }
            if let Some((e, check)) = &infinite {
                if finite.is_none() {
                    obj.insert("J".into(), json_num(e.total));
                    obj.insert("horizon".into(), "infinite".into());
                }
                obj.insert("J_inf".into(), json_num(e.total));
                obj.insert("abscissa".into(), json_num(e.abscissa));
                obj.insert("unstable".into(), e.unstable().into());
                if e.unstable() {
                    obj.insert("reason".into(), unstable_reason(e).into());
                }
                let starts: Vec<serde_json::Value> = indices
                    .iter()
                    .zip(&e.starts)
                    .map(|(i, v)| serde_json::json!({"index": i, "J_inf": json_num(*v)}))
                    .collect();
                obj.insert("starts_inf".into(), starts.into());
                if let Some(c) = check {
                    obj.insert("gradient_check".into(), check_json(c));
                }
            }
            println!("{}", serde_json::to_string_pretty(&serde_json::Value::Object(obj))?);
        }
        Format::Csv => {
            let mut w = csv::Writer::from_writer(std::io::stdout());
            let names = finite.as_ref().map(|f| f.0.clone()).unwrap_or_default();
            let mut header = vec!["start".to_string(), "J".to_string()];
            header.extend(names.iter().cloned());
            header.push("diverged_at_step".into());
            if infinite.is_some() {
                header.push("J_inf".into());
            }
            w.write_record(&header)?;
            let inf_of = |row: usize| {
                infinite
                    .as_ref()
                    .map(|(e, _)| num(if row == usize::MAX { e.total } else { e.starts[row] }))
            };
            for (row, i) in indices.iter().enumerate() {
                let mut line = vec![i.to_string()];
                match &finite {
                    Some((_, b, _)) => {
                        let ev = &b.starts[row];
                        line.push(num(ev.total));
                        line.extend(ev.parts.iter().map(|v| num(*v)));
                        line.push(ev.diverged_at.map_or(String::new(), |k| k.to_string()));
                    }
                    None => {
                        line.push(inf_of(row).unwrap_or_default());
                        line.push(String::new());
                    }
                }
                line.extend(inf_of(row));
                w.write_record(&line)?;
            }
            let mut line = vec!["mean".to_string()];
            match &finite {
                Some((_, b, _)) => {
                    line.push(num(b.total));
                    line.extend(b.parts.iter().map(|v| num(*v)));
                }
                None => line.push(inf_of(usize::MAX).unwrap_or_default()),
            }
            line.push(String::new());
            line.extend(inf_of(usize::MAX));
            w.write_record(&line)?;
            w.flush().map_err(|source| Error::Write {
                path: "stdout".into(),
                source,
            })?;
        }
        Format::Table => {
            println!("problem  {} ({})", s.name, s.source);
            println!("plant    {}", s.describe());
            println!("gain     {gain_label}");
            if let Some((names, b, check)) = &finite {
                let variant = s.team.as_ref().map_or(String::new(), |t| format!(", variant {:?}", t.team.variant));
                println!("grid     h = {} over T = {} ({} steps){variant}", s.step, s.horizon, s.steps());
                let width = 24;
                let mut head = format!("{:<10}{:>w$}", "start", "J", w = width);
                for n in names {
                    head.push_str(&format!(" {:>w$}", n, w = width));
                }
                println!("{head}");
                let line = |label: String, total: f64, parts: &[f64], note: String| {
                    let mut l = format!("{label:<10}{:>w$}", num(total), w = width);
                    for v in parts {
                        l.push_str(&format!(" {:>w$}", num(*v), w = width));
                    }
                    println!("{l}{note}");
                };
                if indices.len() > 1 {
                    line("mean".into(), b.total, &b.parts, String::new());
                }
                for (i, ev) in indices.iter().zip(&b.starts) {
                    let note = match ev.diverged_at {
                        Some(k) => format!("  closed loop diverged at step {k}"),
                        None if !ev.total.is_finite() => format!("  {OVERFLOW}"),
                        None => String::new(),
                    };
                    line(i.to_string(), ev.total, &ev.parts, note);
                }
                if let Some(l) = linearised {
                    println!(
                        "{:<10}{:>24}  (J of the linearisation at the equilibrium, same gain and starts)",
                        "linearised",
                        num(l)
                    );
                }
                if let Some(c) = check {
                    print_check(c);
                }
            }
            if let Some((e, check)) = &infinite {
                println!(
                    "J_inf    {} (mean over {} start(s)), spectral abscissa of A - B K C {:.6e}",
                    num(e.total),
                    indices.len(),
                    e.abscissa
                );
                if e.unstable() {
                    println!("         {}", unstable_reason(e));
                }
                if let Some(c) = check {
                    print_check(c);
                }
            }
        }
    }
    Ok(())
}

/// The gradient check of `objective` at `params()` when asked for (`--gradient-check`),
/// refused when the closed loop diverges there.
fn checked<O: Objective + ?Sized>(
    wanted: bool,
    objective: &O,
    b: &GainBreakdown,
    params: impl FnOnce() -> Vec<f64>,
) -> Result<Option<GradientCheck>> {
    if !wanted {
        return Ok(None);
    }
    if b.diverged() {
        return Err(Error::invalid(
            "command line",
            "--gradient-check",
            "the closed loop diverges with this gain: no gradient to check",
        ));
    }
    Ok(Some(gradient_check(objective, &params(), None, 1e-5)))
}

fn check_json(c: &GradientCheck) -> serde_json::Value {
    serde_json::json!({"normwise": c.normwise, "entrywise": c.entrywise, "worst_index": c.worst_index, "checked": c.checked})
}

fn print_check(c: &GradientCheck) {
    println!(
        "gradient check: worst relative error {:.3e} (normwise over {} entries), {:.3e} entrywise (entry {}), largest |dJ/dK| {:.3e}",
        c.normwise, c.checked, c.entrywise, c.worst_index, c.scale
    );
}

fn start_json(index: usize, ev: &Evaluation, names: &[String]) -> serde_json::Value {
    let mut o = serde_json::Map::new();
    o.insert("index".into(), index.into());
    o.insert("J".into(), json_num(ev.total));
    for (n, v) in names.iter().zip(&ev.parts) {
        o.insert(n.clone(), json_num(*v));
    }
    o.insert(
        "diverged_at_step".into(),
        ev.diverged_at.map_or(serde_json::Value::Null, |k| k.into()),
    );
    serde_json::Value::Object(o)
}
