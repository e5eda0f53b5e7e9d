//! `trajbench eval`.

use super::{json_num, num, Format};
use crate::error::{Error, Result};
use crate::model::Variant;
use crate::objective::gradient_check;
use crate::rollout::Evaluation;
use crate::scenario::{gain_file, Scenario};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Problem file (TOML).
    pub problem: PathBuf,
    /// Gain file: 2nN rows of 3nN comma-separated numbers (default: the problem's initial gain).
    #[arg(long)]
    pub gain: Option<PathBuf>,
    /// Use only design start I (0-based); default: the mean over all design starts.
    #[arg(long, value_name = "I")]
    pub start: Option<usize>,
    /// Time step h (must divide the horizon).
    #[arg(long, value_name = "H")]
    pub step: Option<f64>,
    /// Model variant.
    #[arg(long, value_parser = ["paper", "derived"])]
    pub variant: Option<String>,
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Also compare the adjoint gradient with central finite differences.
    #[arg(long)]
    pub gradient_check: bool,
}

pub fn run(a: &EvalArgs) -> Result<()> {
    let mut s = Scenario::load(&a.problem)?;
    if let Some(h) = a.step {
        s = s.with_step(h)?;
    }
    if let Some(v) = &a.variant {
        let v: Variant = v.parse().map_err(|m| Error::invalid("command line", "--variant", m))?;
        s = s.with_variant(v);
    }
    let fb = s.feedback(a.start)?;
    let gain = match &a.gain {
        Some(p) => gain_file::read_matrix(p, s.nu(), s.nx())?,
        None => s.initial_gain()?,
    };
    let b = fb.breakdown(&gain);
    let names = fb.rollout().costs.names();
    let indices: Vec<usize> = match a.start {
        Some(i) => vec![i],
        None => (0..s.starts.len()).collect(),
    };
    let check = if a.gradient_check {
        if b.diverged() {
            return Err(Error::invalid(
                "command line",
                "--gradient-check",
                "the closed loop diverges with this gain: no gradient to check",
            ));
        }
        Some(gradient_check(&fb, &fb.params(&gain), None, 1e-5))
    } else {
        None
    };
    let gain_label = a
        .gain
        .as_ref()
        .map_or_else(|| "initial gain of the problem".to_string(), |p| p.display().to_string());
    match a.format {
        Format::Json => {
            let mut obj = serde_json::Map::new();
            obj.insert("problem".into(), s.name.clone().into());
            obj.insert("gain".into(), gain_label.into());
            obj.insert("step".into(), s.step.into());
            obj.insert("variant".into(), format!("{:?}", s.team.variant).to_lowercase().into());
            obj.insert("J".into(), json_num(b.total));
            for (n, v) in names.iter().zip(&b.parts) {
                obj.insert(n.clone(), json_num(*v));
            }
            obj.insert("diverged".into(), b.diverged().into());
            let starts: Vec<serde_json::Value> = indices.iter().zip(&b.starts).map(|(i, ev)| start_json(*i, ev, &names)).collect();
            obj.insert("starts".into(), starts.into());
            if let Some(c) = &check {
                obj.insert(
                    "gradient_check".into(),
                    serde_json::json!({"normwise": c.normwise, "entrywise": c.entrywise, "worst_index": c.worst_index, "checked": c.checked}),
                );
            }
            println!("{}", serde_json::to_string_pretty(&serde_json::Value::Object(obj))?);
        }
        Format::Csv => {
            let mut w = csv::Writer::from_writer(std::io::stdout());
            let mut header = vec!["start".to_string(), "J".to_string()];
            header.extend(names.iter().cloned());
            header.push("diverged_at_step".into());
            w.write_record(&header)?;
            for (i, ev) in indices.iter().zip(&b.starts) {
                let mut row = vec![i.to_string(), num(ev.total)];
                row.extend(ev.parts.iter().map(|v| num(*v)));
                row.push(ev.diverged_at.map_or(String::new(), |k| k.to_string()));
                w.write_record(&row)?;
            }
            let mut row = vec!["mean".to_string(), num(b.total)];
            row.extend(b.parts.iter().map(|v| num(*v)));
            row.push(String::new());
            w.write_record(&row)?;
            w.flush().map_err(|source| Error::Write {
                path: "stdout".into(),
                source,
            })?;
        }
        Format::Table => {
            println!("problem  {} ({})", s.name, s.source);
            println!("gain     {gain_label}");
            println!(
                "grid     h = {} over T = {} ({} steps), variant {:?}",
                s.step,
                s.horizon,
                s.steps(),
                s.team.variant
            );
            let width = 24;
            let mut head = format!("{:<10}{:>w$}", "start", "J", w = width);
            for n in &names {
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
                let note = ev
                    .diverged_at
                    .map_or(String::new(), |k| format!("  closed loop diverged at step {k}"));
                line(i.to_string(), ev.total, &ev.parts, note);
            }
            if let Some(c) = &check {
                println!(
                    "gradient check: worst relative error {:.3e} (normwise over {} entries), {:.3e} entrywise (entry {}), largest |dJ/dK| {:.3e}",
                    c.normwise, c.checked, c.entrywise, c.worst_index, c.scale
                );
            }
        }
    }
    Ok(())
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
