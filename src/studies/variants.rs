//! The model-variant study: the paper's figures (Table I, Figure 1, IV-C) under both
//! readings of its model (`paper`, as printed; `derived`, from its equations (1)+(2))
//! and under several stopping rules, beside the paper's numbers, with the candidate
//! nearest each.

use super::comparison::{compare_settings, Comparison, Contender};
use super::paper::{figure1, table1, Figure1, SweepStudy, TABLE1_METHODS};
use crate::baseline::{transcription, Transcription, TranscriptionSettings};
use crate::error::Result;
use crate::model::Variant;
use crate::objective::Objective;
use crate::problem::baselines::Baselines;
use crate::problem::Problem;
use crate::solvers::{Method, Settings, StopRule};
use crate::synthesis::{design, settings_of, Starts, SweepSummary};

/// One BFGS design of IV-C from K = 0 under one stopping rule.
#[derive(Clone, Debug)]
pub struct RuleRun {
    pub rule: String,
    pub cost: f64,
    pub iterations: u64,
}

/// The paper's figures recomputed under one model variant.
#[derive(Clone, Debug)]
pub struct VariantFigures {
    pub variant: Variant,
    /// Table I at the paper's rule.
    pub table1_rule: String,
    pub table1: Vec<SweepSummary>,
    /// Figure 1: J of the design, and the largest edge error inside and outside.
    pub figure1_cost: f64,
    pub figure1_edge_inside: f64,
    pub figure1_edge_outside: f64,
    /// IV-C: the open-loop optimum (transcription from zero) and BFGS feedback designs.
    pub ivc_open_loop: f64,
    pub ivc_feedback: Vec<RuleRun>,
}

/// One candidate value of a figure.
#[derive(Clone, Debug)]
pub struct Candidate {
    pub variant: Variant,
    pub rule: String,
    pub value: f64,
}

/// One of the paper's figures beside every candidate.
#[derive(Clone, Debug)]
pub struct VariantRow {
    pub figure: String,
    pub paper: Option<f64>,
    pub candidates: Vec<Candidate>,
    /// A count (iterations), not a cost.
    pub integer: bool,
}

impl VariantRow {
    /// The candidate nearest the paper's value (relative distance), if it has one.
    pub fn nearest(&self) -> Option<&Candidate> {
        let p = self.paper?;
        self.candidates
            .iter()
            .filter(|c| c.value.is_finite())
            .min_by(|a, b| (a.value - p).abs().total_cmp(&(b.value - p).abs()))
    }

    /// `|nearest - paper| / |paper|`.
    pub fn nearest_distance(&self) -> Option<f64> {
        Some((self.nearest()?.value - self.paper?).abs() / self.paper?.abs())
    }
}

/// The study's typed result.
#[derive(Clone, Debug)]
pub struct Variants {
    pub figures: Vec<VariantFigures>,
    pub rows: Vec<VariantRow>,
    /// Figure 1's claim (the outside start stretches the formation most) per variant.
    pub figure1_claim: Vec<(Variant, bool)>,
}

/// The IV-C feedback rules: the problem's own (the paper's |ΔJ| < 1e-3), the relative
/// 1e-3 rule, and the comparison's converged rule.
fn ivc_rules(ivc: &Problem, max_iter: u64) -> Result<Vec<Settings>> {
    Ok(vec![
        settings_of(ivc)?,
        Settings::new(StopRule::Rel, 1e-3)?.with_max_iter(max_iter)?,
        compare_settings(max_iter)?,
    ])
}

fn figure1_parts(f: &Figure1) -> (f64, f64, f64) {
    let (inside, outside) = f.largest_edge_errors();
    (f.design.breakdown.total, inside, outside)
}

/// The figures under the `paper` variant from the reproduction's own studies (Table I at
/// the paper rule, the Figure 1 design, the IV-C comparison), plus the IV-C rules the
/// comparison did not run.
pub fn from_studies(t1: &SweepStudy, fig: &Figure1, ivc: &Problem, comparison: &Comparison, max_iter: u64) -> Result<VariantFigures> {
    let (figure1_cost, inside, outside) = figure1_parts(fig);
    let rules = ivc_rules(ivc, max_iter)?;
    let last = rules.len() - 1;
    let converged = comparison.row(Contender::Feedback, "bfgs", "zero");
    let ivc_feedback = rules
        .iter()
        .enumerate()
        .map(|(i, st)| match converged {
            Some(r) if i == last => Ok(RuleRun {
                rule: rule_name(st),
                cost: r.cost,
                iterations: r.iterations,
            }),
            _ => rule_run(ivc, st),
        })
        .collect::<Result<_>>()?;
    Ok(VariantFigures {
        variant: ivc.team.as_ref().map_or(Variant::Paper, |t| t.team.variant),
        table1_rule: t1.settings.rule_text(),
        table1: t1.summaries(),
        figure1_cost,
        figure1_edge_inside: inside,
        figure1_edge_outside: outside,
        ivc_open_loop: comparison
            .row(Contender::OpenLoop, "transcription", "zero")
            .map_or(f64::NAN, |r| r.cost),
        ivc_feedback,
    })
}

/// The rule of an IV-C candidate with its iteration cap.
fn rule_name(st: &Settings) -> String {
    format!("{}, at most {} iterations", st.rule_text(), st.max_iter())
}

fn rule_run(ivc: &Problem, st: &Settings) -> Result<RuleRun> {
    let d = design(ivc, Method::Bfgs, Starts::One(0), None, st, &mut |_| {})?;
    Ok(RuleRun {
        rule: rule_name(st),
        cost: d.breakdown.total,
        iterations: d.outcome.iterations,
    })
}

/// Every figure of the study recomputed under `variant`: the problems are rebuilt with
/// it; Table I at each problem's own rule on `jobs` threads.
pub fn figures(t1: &Problem, fig1: &Problem, ivc: &Problem, variant: Variant, jobs: usize, max_iter: u64) -> Result<VariantFigures> {
    let (t1, fig1, ivc) = (
        t1.clone().with_variant(variant)?,
        fig1.clone().with_variant(variant)?,
        ivc.clone().with_variant(variant)?,
    );
    let sweep = table1(&t1, &TABLE1_METHODS, &settings_of(&t1)?, jobs)?;
    let fig = figure1(&fig1)?;
    let (figure1_cost, inside, outside) = figure1_parts(&fig);
    let ol = ivc.open_loop(0)?;
    let t = Transcription::new(&ivc, 0)?;
    let open = transcription(&t, &ol, vec![0.0; ol.dim()], &TranscriptionSettings::default())?;
    let ivc_feedback = {
        use rayon::prelude::*;
        ivc_rules(&ivc, max_iter)?
            .par_iter()
            .map(|st| rule_run(&ivc, st))
            .collect::<Result<_>>()?
    };
    Ok(VariantFigures {
        variant,
        table1_rule: sweep.settings.rule_text(),
        table1: sweep.summaries(),
        figure1_cost,
        figure1_edge_inside: inside,
        figure1_edge_outside: outside,
        ivc_open_loop: open.cost,
        ivc_feedback,
    })
}

/// The study's rows: each paper figure beside every variant's (and rule's) value.
pub fn study(figures: Vec<VariantFigures>, baselines: &Baselines) -> Variants {
    let mut rows = Vec::new();
    for (m, key) in [(Method::Bb, "bb"), (Method::Bfgs, "bfgs")] {
        for (quantity, label, pick, integer) in [
            (
                "mean_cost",
                "mean cost",
                (|s: &SweepSummary| s.mean_cost) as fn(&SweepSummary) -> f64,
                false,
            ),
            (
                "median_iterations",
                "median iterations",
                |s: &SweepSummary| s.median_iterations,
                true,
            ),
        ] {
            rows.push(VariantRow {
                figure: format!("Table I, {m}: {label}"),
                integer,
                paper: baselines.get("IV-A", quantity, key),
                candidates: figures
                    .iter()
                    .filter_map(|f| {
                        let s = f.table1.iter().find(|s| s.method == m)?;
                        Some(Candidate {
                            variant: f.variant,
                            rule: f.table1_rule.clone(),
                            value: pick(s),
                        })
                    })
                    .collect(),
            });
        }
    }
    rows.push(VariantRow {
        figure: "Figure 1: J of the design".into(),
        integer: false,
        paper: None,
        candidates: figures
            .iter()
            .map(|f| Candidate {
                variant: f.variant,
                rule: "problem's rule".into(),
                value: f.figure1_cost,
            })
            .collect(),
    });
    rows.push(VariantRow {
        figure: "IV-C: open-loop J".into(),
        integer: false,
        paper: baselines.get("IV-C", "cost", "openloop_fminunc"),
        candidates: figures
            .iter()
            .map(|f| Candidate {
                variant: f.variant,
                rule: "optimum (transcription)".into(),
                value: f.ivc_open_loop,
            })
            .collect(),
    });
    for (quantity, label) in [("cost", "J"), ("iterations", "iterations")] {
        rows.push(VariantRow {
            figure: format!("IV-C: BFGS feedback {label}"),
            integer: quantity == "iterations",
            paper: baselines.get("IV-C", quantity, "feedback_bfgs"),
            candidates: figures
                .iter()
                .flat_map(|f| {
                    f.ivc_feedback.iter().map(move |r| Candidate {
                        variant: f.variant,
                        rule: r.rule.clone(),
                        value: if quantity == "cost" { r.cost } else { r.iterations as f64 },
                    })
                })
                .collect(),
        });
    }
    let figure1_claim = figures
        .iter()
        .map(|f| (f.variant, f.figure1_edge_outside > f.figure1_edge_inside))
        .collect();
    Variants {
        figures,
        rows,
        figure1_claim,
    }
}
