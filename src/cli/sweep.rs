//! `trajbench sweep`: one design per start and method, in parallel (Table I), written
//! row by row so nothing finished is lost; `--shard I/N` and `--resume`; and
//! `trajbench merge` to combine shards.

use super::synthesize::{parse_method, settings, StopArgs};
use crate::error::{Error, Result};
use crate::problem::{gain_file, Problem};
use crate::report::{runs_csv, summary_markdown, Baselines};
use crate::solvers::{Method, Settings};
use crate::synthesis::{arrange, read_records, sweep, RunRecord, SweepPlan};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Problem file (TOML); one design per design start.
    pub problem: PathBuf,
    /// Comma-separated methods: bb, sd, lbfgs, bfgs, lbfgs-inplace, newton-tr, gauss-newton.
    #[arg(long, default_value = "bb,bfgs")]
    pub methods: String,
    /// Worker threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// Output folder for runs.csv, summary.md, sweep.json and gains/; default runs/PROBLEM-sweep.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub structure: super::Structure,
    #[command(flatten)]
    pub products: super::Products,
    #[command(flatten)]
    pub stop: StopArgs,
    /// Run only shard I of N (designs whose position in (start, method) order is I mod N).
    #[arg(long)]
    pub shard: Option<String>,
    /// Keep the finished designs already in OUT/runs.csv and run only the others.
    #[arg(long)]
    pub resume: bool,
    /// The paper's figures to set beside ours.
    #[arg(long, default_value = "baselines/paper.csv")]
    pub baselines: PathBuf,
    /// Certify every finished design (gradient, Hessian eigenvalues on the non-flat
    /// entries, verdict; see `trajbench certify`) into certificates.csv and the summary.
    #[arg(long)]
    pub certify: bool,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Sweep output folders (shards) to combine.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Output folder for the merged runs.csv and summary.md.
    #[arg(long)]
    pub out: PathBuf,
    /// The paper's figures to set beside ours.
    #[arg(long, default_value = "baselines/paper.csv")]
    pub baselines: PathBuf,
    /// Merge even when designs are missing (a shard not given or not finished); without
    /// it that is an error.
    #[arg(long)]
    pub allow_partial: bool,
}

/// What a sweep folder was made from (`sweep.json`, written before the first design):
/// its identity, which `--resume` checks and `merge` summarises.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
struct SweepMeta {
    problem: PathBuf,
    /// The problem's content fingerprint (hex): the identity of what is designed, wherever
    /// the file lives.
    #[serde(default)]
    fingerprint: String,
    methods: Vec<String>,
    stop: StopArgs,
    /// `--mask`, when given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mask: Option<String>,
    /// The settings the designs ran under, and their hash (the key's settings part).
    #[serde(default)]
    settings: Option<EffectiveSettings>,
    shard: Option<String>,
    /// `--all-state-products` (absent in the folders of sweeps before it: false).
    #[serde(default)]
    all_state_products: bool,
}

/// The stopping settings in effect (the problem file's with the command line's overrides).
#[derive(Debug, serde::Serialize, serde::Deserialize, PartialEq, Clone)]
struct EffectiveSettings {
    rule: String,
    tolerance: f64,
    gradient_tolerance: f64,
    max_iter: u64,
    /// Seconds per design (`--time-limit`), when given.
    #[serde(default)]
    time_limit: Option<f64>,
    hash: String,
}

impl EffectiveSettings {
    fn of(st: &Settings) -> Self {
        EffectiveSettings {
            rule: st.rule().name().into(),
            tolerance: st.tolerance(),
            gradient_tolerance: st.gradient_tolerance(),
            max_iter: st.max_iter(),
            time_limit: st.time_limit(),
            hash: crate::synthesis::settings_key(st),
        }
    }
}

/// What differs between the sweep a folder holds (`old`) and the one asked for, or
/// `None` when they are the same sweep.
fn identity_difference(old: &SweepMeta, new: &SweepMeta) -> Option<(&'static str, String)> {
    if old.fingerprint != new.fingerprint {
        return Some((
            "problem",
            format!(
                "the folder holds a sweep of {} (fingerprint {}), this is {} (fingerprint {})",
                old.problem.display(),
                if old.fingerprint.is_empty() { "unknown" } else { &old.fingerprint },
                new.problem.display(),
                new.fingerprint
            ),
        ));
    }
    if old.methods != new.methods {
        return Some((
            "methods",
            format!(
                "the folder's sweep ran {}, this one asks for {}",
                old.methods.join(","),
                new.methods.join(",")
            ),
        ));
    }
    if old.settings != new.settings {
        let show = |s: &Option<EffectiveSettings>| {
            s.as_ref().map_or("unknown settings".to_string(), |s| {
                format!(
                    "rule {} tolerance {:e}, {}, at most {} iterations{}",
                    s.rule,
                    s.tolerance,
                    if s.gradient_tolerance > 0.0 {
                        format!("gradient tolerance {:e}", s.gradient_tolerance)
                    } else {
                        "no gradient test".into()
                    },
                    s.max_iter,
                    s.time_limit.map_or(String::new(), |t| format!(" or {t} s"))
                )
            })
        };
        let (was, is) = (show(&old.settings), show(&new.settings));
        // The same stopping settings under another hash: the solvers' constants differ (a
        // flag or another version of trajbench).
        let (was, is) = match (&old.settings, &new.settings) {
            (Some(o), Some(n)) if was == is => (
                format!("{was} (solver constants hashed {})", o.hash),
                format!("{is} (solver constants hashed {})", n.hash),
            ),
            _ => (was, is),
        };
        return Some(("settings", format!("the folder's sweep used {was}, this one {is}")));
    }
    if old.all_state_products != new.all_state_products {
        let show = |all: bool| {
            if all {
                "every product on all states (--all-state-products)"
            } else {
                "the products on the states they reach"
            }
        };
        return Some((
            "all_state_products",
            format!(
                "the folder's sweep ran {}, this one asks for {}",
                show(old.all_state_products),
                show(new.all_state_products)
            ),
        ));
    }
    if old.shard != new.shard {
        let show = |s: &Option<String>| s.clone().unwrap_or_else(|| "no shard".into());
        return Some((
            "shard",
            format!("the folder holds {}, this one asks for {}", show(&old.shard), show(&new.shard)),
        ));
    }
    None
}

/// Removes the gain files (`start*.csv`) of `dir`.
fn clear_gains(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|source| Error::Io { path: dir.into(), source })?;
    for e in entries.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if name.starts_with("start") && name.ends_with(".csv") {
            std::fs::remove_file(e.path()).map_err(|source| Error::Write { path: e.path(), source })?;
        }
    }
    Ok(())
}

/// An exclusive lock on a sweep folder (`OUT/sweep.lock`, holding the writer's process
/// id), held for the whole run and released by the OS when the process ends, however.
struct FolderLock {
    _file: std::fs::File,
}

impl FolderLock {
    fn take(out: &Path) -> Result<Self> {
        let path = out.join("sweep.lock");
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|source| Error::Write {
                path: path.clone(),
                source,
            })?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(&path).unwrap_or_default();
                return Err(Error::invalid(
                    out.display().to_string(),
                    "--out",
                    format!(
                        "another sweep ({}) is writing to this folder; wait for it to end or choose another --out",
                        if holder.trim().is_empty() {
                            "process unknown".to_string()
                        } else {
                            holder.trim().to_string()
                        }
                    ),
                ));
            }
            Err(std::fs::TryLockError::Error(source)) => return Err(Error::Write { path, source }),
        }
        let me = format!("pid {}", std::process::id());
        file.set_len(0)
            .and_then(|_| file.write_all(me.as_bytes()))
            .and_then(|_| file.sync_data())
            .map_err(|source| Error::Write {
                path: path.clone(),
                source,
            })?;
        Ok(FolderLock { _file: file })
    }
}

pub(crate) fn parse_methods(text: &str) -> Result<Vec<Method>> {
    let mut methods: Vec<Method> = Vec::new();
    for m in text.split(',').map(str::trim) {
        let m = parse_method(m, "--methods")?;
        if methods.contains(&m) {
            return Err(Error::invalid("command line", "--methods", format!("`{m}` is listed twice")));
        }
        methods.push(m);
    }
    Ok(methods)
}

fn load_baselines(path: &Path) -> Baselines {
    Baselines::load_or_paper(path).unwrap_or_else(|e| {
        eprintln!("warning: {e} (the summary will not show the paper's figures)");
        Baselines::default()
    })
}

fn command_line() -> String {
    format!("trajbench {}", std::env::args().skip(1).collect::<Vec<_>>().join(" "))
}

/// Appends rows to runs.csv, one flushed line per finished design.
struct RowWriter {
    path: PathBuf,
    file: Mutex<std::fs::File>,
    nparts: usize,
    error: Mutex<Option<Error>>,
}

impl RowWriter {
    fn open(path: &Path, header: &[String], keep: &[RunRecord], nparts: usize) -> Result<Self> {
        // Rewrite the file with the kept rows first (drops corrupt ones), then append.
        let mut text = csv::Writer::from_writer(Vec::new());
        text.write_record(header)?;
        for r in keep {
            text.write_record(r.fields(nparts))?;
        }
        let bytes = text.into_inner().map_err(|e| Error::Solver(format!("csv buffer: {e}")))?;
        gain_file::write_atomic(path, &bytes)?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|source| Error::Write { path: path.into(), source })?;
        Ok(RowWriter {
            path: path.into(),
            file: Mutex::new(file),
            nparts,
            error: Mutex::new(None),
        })
    }

    fn append(&self, r: &RunRecord) {
        let mut w = csv::Writer::from_writer(Vec::new());
        let line = w.write_record(r.fields(self.nparts)).ok().and_then(|_| w.into_inner().ok());
        let result = match (line, self.file.lock()) {
            (Some(bytes), Ok(mut f)) => f.write_all(&bytes).and_then(|_| f.sync_data()),
            _ => Err(std::io::Error::other("cannot format or lock the row writer")),
        };
        if let Err(source) = result {
            if let Ok(mut e) = self.error.lock() {
                e.get_or_insert(Error::Write {
                    path: self.path.clone(),
                    source,
                });
            }
        }
    }
}

pub fn run(a: &SweepArgs) -> Result<()> {
    let s = a.products.apply(a.structure.load(&a.problem)?);
    let methods = parse_methods(&a.methods)?;
    let st = settings(&s, &a.stop, None, None)?;
    let shard = super::parse_shard(a.shard.as_deref())?;
    let jobs = crate::synthesis::worker_threads(a.jobs).map_err(|e| super::as_flag(e, crate::synthesis::OVERRIDES))?;
    let baselines = load_baselines(&a.baselines);
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-sweep", s.name)));
    let gains = out.join("gains");
    std::fs::create_dir_all(&gains).map_err(|source| Error::Write {
        path: gains.clone(),
        source,
    })?;
    let _lock = FolderLock::take(&out)?;
    if !a.resume {
        // Starting over: no gain file of an earlier sweep may stay beside the new rows.
        clear_gains(&gains)?;
    }
    let meta = SweepMeta {
        problem: std::fs::canonicalize(&a.problem).unwrap_or_else(|_| a.problem.clone()),
        fingerprint: format!("{:016x}", s.fingerprint()),
        methods: methods.iter().map(|m| m.to_string()).collect(),
        stop: a.stop.clone(),
        mask: a.structure.mask.clone(),
        settings: Some(EffectiveSettings::of(&st)),
        shard: a.shard.clone(),
        all_state_products: s.synthesis.all_state_products,
    };
    let meta_path = out.join("sweep.json");
    if a.resume && meta_path.exists() {
        let text = std::fs::read_to_string(&meta_path).map_err(|source| Error::Io {
            path: meta_path.clone(),
            source,
        })?;
        let old: SweepMeta = serde_json::from_str(&text).map_err(|e| Error::Parse {
            path: meta_path.clone(),
            message: e.to_string(),
        })?;
        if let Some((field, why)) = identity_difference(&old, &meta) {
            return Err(Error::invalid(
                meta_path.display().to_string(),
                field,
                format!("--resume continues the same sweep: {why}; choose another --out, or drop --resume to start over"),
            ));
        }
    }
    gain_file::write_atomic(&meta_path, serde_json::to_string_pretty(&meta)?.as_bytes())?;
    let parts = s.costs().names();
    let runs = out.join("runs.csv");
    let mut kept: Vec<RunRecord> = Vec::new();
    if a.resume && runs.exists() {
        let text = std::fs::read_to_string(&runs).map_err(|source| Error::Io {
            path: runs.clone(),
            source,
        })?;
        let (good, bad) = read_records(&text, &parts);
        for (line, why) in &bad {
            eprintln!("warning: {}: line {line}: {why}; that design will be run again", runs.display());
        }
        // Rows of another sweep (a folder without an identity, or edited by hand) are not
        // this sweep's designs: refuse rather than mix them in.
        let ours: std::collections::HashSet<String> = crate::synthesis::sweep_tasks(&s, &methods, &st).into_iter().map(|t| t.2).collect();
        if let Some(r) = good.iter().find(|r| !ours.contains(&r.key)) {
            return Err(Error::invalid(
                runs.display().to_string(),
                "key",
                format!(
                    "the row for start {} {} belongs to another problem or settings (key {}); choose another --out, or drop --resume to start over",
                    r.start, r.method, r.key
                ),
            ));
        }
        kept = good.into_iter().filter(RunRecord::finished).collect();
    }
    let writer = RowWriter::open(&runs, &crate::synthesis::RunRecord::header(&parts), &kept, parts.len())?;
    let plan = SweepPlan {
        shard,
        skip: kept.iter().map(|r| r.key.clone()).collect(),
    };
    let planned = crate::synthesis::sweep_tasks(&s, &methods, &st)
        .iter()
        .enumerate()
        .filter(|(i, t)| shard.is_none_or(|(k, n)| i % n == k) && !plan.skip.contains(&t.2))
        .count() as u64;
    let bar = ProgressBar::with_draw_target(
        Some(planned),
        if std::io::stderr().is_terminal() {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        },
    );
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} designs, {elapsed} elapsed, ~{eta} left")
            .unwrap_or(ProgressStyle::default_bar()),
    );
    super::install_interrupt_handler();
    let started = Instant::now();
    let gain_errors = Mutex::new(Vec::new());
    let new = sweep(&s, &methods, &st, jobs, &plan, &|r, d| {
        if let Some(d) = d {
            if let Err(e) = gain_file::write_matrix(&gains.join(format!("start{:02}-{}.csv", r.start, r.method)), &d.gain) {
                if let Ok(mut v) = gain_errors.lock() {
                    v.push(e);
                }
            }
        }
        writer.append(r);
        bar.inc(1);
    })?;
    let wall = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    if let Some(e) = writer.error.lock().ok().and_then(|mut e| e.take()) {
        return Err(e);
    }
    if let Some(e) = gain_errors.lock().ok().and_then(|mut v| v.pop()) {
        return Err(e);
    }
    let resumed = kept.len();
    let all = arrange(kept.into_iter().chain(new).collect(), &methods);
    finish(&s, &all, &methods, &st, wall, jobs, &baselines, &out)?;
    if a.certify && !crate::solvers::stop_requested() {
        let t0 = Instant::now();
        let line = certify_designs(&s, &all, &methods, &out, st.stop())?;
        let line = format!("{line} ({:.1} s)", t0.elapsed().as_secs_f64());
        let summary = out.join("summary.md");
        let text = std::fs::read_to_string(&summary).map_err(|source| Error::Io {
            path: summary.clone(),
            source,
        })?;
        gain_file::write_atomic(&summary, format!("{text}\n{line}\n").as_bytes())?;
        println!("\n{line}\nwrote {}/certificates.csv", out.display());
    }
    if resumed > 0 {
        println!("({resumed} designs kept from the previous run)");
    }
    let failed = all.iter().filter(|r| !r.error.is_empty()).count();
    if failed > 0 {
        return Err(Error::Solver(format!(
            "{failed} of {} designs failed (rows kept in runs.csv)",
            all.len()
        )));
    }
    if crate::solvers::stop_requested() {
        return Err(Error::Solver(
            "interrupted: rerun with --resume to finish the remaining designs".into(),
        ));
    }
    Ok(())
}

/// Certificates of every finished design of `all` (from its gain file in `out/gains`),
/// in parallel, into `out/certificates.csv`; the summary's sentence of verdict counts. A
/// request on `stop` (Ctrl-C) ends the certificates in flight and those not begun, each
/// with an error saying so (a rerun with `--resume --certify` certifies them all again).
fn certify_designs(s: &Problem, all: &[RunRecord], methods: &[Method], out: &Path, stop: &crate::solvers::StopToken) -> Result<String> {
    use crate::studies::certificate::{certify_gain, Verdict};
    use rayon::prelude::*;
    let (nu, ny) = s.gain_shape();
    let done: Vec<&RunRecord> = all.iter().filter(|r| r.finished()).collect();
    let certs: Vec<std::result::Result<crate::studies::certificate::Certificate, String>> = done
        .par_iter()
        .map(|r| {
            let gain = gain_file::read_matrix(&out.join("gains").join(format!("start{:02}-{}.csv", r.start, r.method)), nu, ny)
                .map_err(|e| e.to_string())?;
            // Against the reference of its runs.csv verdict (the larger of the first
            // gradient and |J| / max(1, |p|): the same at the same gain).
            let first = (r.gradient_norm / r.relative_gradient)
                .is_finite()
                .then(|| r.gradient_norm / r.relative_gradient);
            // On the design cost: J_inf for an infinite-horizon problem.
            certify_gain(s, &gain, Some(r.start), false, first, CERTIFY_TOLERANCE, stop).map_err(|e| e.to_string())
        })
        .collect();
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "start",
        "method",
        "verdict",
        "relative_gradient",
        "gradient_norm",
        "lambda_min",
        "lambda_max",
        "negative",
        "free",
        "flat",
        "products",
        "excited",
        "lambda_min_excited",
        "gradient_round_off",
        "hessian_asymmetry",
        "scaling_change",
        "error",
        "key",
    ])?;
    let num = |x: f64| format!("{x:?}");
    for (r, c) in done.iter().zip(&certs) {
        let mut row = vec![r.start.to_string(), r.method.to_string()];
        match c {
            Ok(c) => row.extend([
                c.verdict.to_string(),
                num(c.relative_gradient),
                num(c.gradient_norm),
                num(c.lambda_min),
                num(c.lambda_max),
                c.negative.map_or(String::new(), |n| n.to_string()),
                c.free.to_string(),
                c.flat.to_string(),
                c.products.to_string(),
                c.excited.to_string(),
                num(c.lambda_min_excited),
                num(c.gradient_round_off),
                num(c.hessian_asymmetry),
                // J(K_e) - J at the first scaling step, where the scaling applies.
                c.scaling.as_ref().map_or(String::new(), |s| num(s.change[0])),
                String::new(),
            ]),
            Err(e) => {
                // The fourteen certificate fields stay empty; the error says why.
                row.extend(std::iter::repeat_n(String::new(), 14));
                row.push(e.clone());
            }
        }
        row.push(r.key.clone());
        w.write_record(&row)?;
    }
    let bytes = w.into_inner().map_err(|e| Error::Solver(format!("csv buffer: {e}")))?;
    gain_file::write_atomic(&out.join("certificates.csv"), &bytes)?;
    let counts: Vec<String> = methods
        .iter()
        .map(|&m| {
            let of = |v: Verdict| {
                done.iter()
                    .zip(&certs)
                    .filter(|(r, c)| r.method == m && c.as_ref().is_ok_and(|c| c.verdict == v))
                    .count()
            };
            let failed = done.iter().zip(&certs).filter(|(r, c)| r.method == m && c.is_err()).count();
            format!(
                "{m}: {} local minima, {} saddles, {} scaling descents, {} not stationary{}",
                of(Verdict::LocalMinimum),
                of(Verdict::Saddle),
                of(Verdict::ScalingDescent),
                of(Verdict::NotStationary),
                if failed > 0 {
                    format!(", {failed} not certified")
                } else {
                    String::new()
                }
            )
        })
        .collect();
    Ok(format!(
        "Certificates ([`certificates.csv`](certificates.csv); stationary when |g| is at most {CERTIFY_TOLERANCE:e} of the \
         design's first): {}",
        counts.join("; ")
    ))
}

/// The certificates' bound on the relative gradient (as `trajbench certify`'s default).
use crate::studies::certificate::GRADIENT_TOLERANCE as CERTIFY_TOLERANCE;

#[allow(clippy::too_many_arguments)]
fn finish(
    s: &Problem,
    all: &[RunRecord],
    methods: &[Method],
    st: &Settings,
    wall: f64,
    jobs: usize,
    baselines: &Baselines,
    out: &Path,
) -> Result<()> {
    gain_file::write_atomic(&out.join("runs.csv"), &runs_csv(s, all)?)?;
    let md = summary_markdown(s, all, methods, st, wall, jobs, baselines, &command_line());
    gain_file::write_atomic(&out.join("summary.md"), md.as_bytes())?;
    print!("{md}");
    println!("\nwrote {}/{{runs.csv, summary.md, sweep.json, gains/}}", out.display());
    Ok(())
}

pub fn merge(a: &MergeArgs) -> Result<()> {
    let mut metas = Vec::new();
    for d in &a.dirs {
        let p = d.join("sweep.json");
        let text = std::fs::read_to_string(&p).map_err(|source| Error::Io { path: p.clone(), source })?;
        let m: SweepMeta = serde_json::from_str(&text).map_err(|e| Error::Parse {
            path: p.clone(),
            message: e.to_string(),
        })?;
        metas.push((d.clone(), m));
    }
    let (_, first) = &metas[0];
    for (d, m) in &metas[1..] {
        // Shards differ in their shard only.
        let as_first = SweepMeta {
            shard: first.shard.clone(),
            problem: m.problem.clone(),
            stop: m.stop.clone(),
            ..m.clone()
        };
        let same_file = (&m.problem, &m.stop) == (&first.problem, &first.stop);
        if let Some((field, why)) = identity_difference(first, &as_first) {
            return Err(Error::invalid(
                d.join("sweep.json").display().to_string(),
                field,
                format!("expected the same sweep as {}: {why}", a.dirs[0].display()),
            ));
        }
        if !same_file && first.fingerprint.is_empty() {
            return Err(Error::invalid(
                d.join("sweep.json").display().to_string(),
                "problem/methods/settings",
                format!("expected the same sweep as {}", a.dirs[0].display()),
            ));
        }
    }
    // Shards: one count for all, each shard once.
    let mut seen: Vec<(usize, usize, &PathBuf)> = Vec::new();
    for (d, m) in &metas {
        let shard = super::parse_shard(m.shard.as_deref())?;
        let (i, n) = shard.unwrap_or((0, 1));
        if let Some((_, n0, d0)) = seen.first() {
            if *n0 != n {
                return Err(Error::invalid(
                    d.join("sweep.json").display().to_string(),
                    "shard",
                    format!("expected a shard of {n0} (as {} is), found {i}/{n}", d0.display()),
                ));
            }
        }
        if let Some((_, _, d0)) = seen.iter().find(|(i0, _, _)| *i0 == i) {
            return Err(Error::invalid(
                d.join("sweep.json").display().to_string(),
                "shard",
                format!("shard {i}/{n} is given twice (also {})", d0.display()),
            ));
        }
        seen.push((i, n, d));
    }
    let s = super::load_problem(&first.problem, first.mask.as_deref())?;
    let methods = parse_methods(&first.methods.join(","))?;
    let st = settings(&s, &first.stop, None, None)?;
    let parts = s.costs().names();
    let mut all = Vec::new();
    for (d, _) in &metas {
        let p = d.join("runs.csv");
        let text = std::fs::read_to_string(&p).map_err(|source| Error::Io { path: p.clone(), source })?;
        let (good, bad) = read_records(&text, &parts);
        if let Some((line, why)) = bad.first() {
            return Err(Error::invalid(p.display().to_string(), format!("line {line}"), why.clone()));
        }
        all.extend(good);
    }
    let all = arrange(all, &methods);
    let expected = crate::synthesis::sweep_tasks(&s, &methods, &st).len();
    if all.len() != expected {
        let n = seen.first().map_or(1, |x| x.1);
        let missing: Vec<String> = (0..n)
            .filter(|i| !seen.iter().any(|x| x.0 == *i))
            .map(|i| format!("{i}/{n}"))
            .collect();
        let why = if missing.is_empty() {
            "unfinished runs (resume them with sweep --resume)".to_string()
        } else {
            format!("shard(s) {} not given", missing.join(", "))
        };
        let msg = format!("{} of {expected} designs present: {why}", all.len());
        if !a.allow_partial {
            return Err(Error::invalid(
                "command line",
                "merge",
                format!("{msg}; --allow-partial merges them anyway"),
            ));
        }
        eprintln!("warning: {msg}");
    }
    std::fs::create_dir_all(&a.out).map_err(|source| Error::Write {
        path: a.out.clone(),
        source,
    })?;
    let wall = all.iter().map(|r| r.seconds).sum::<f64>();
    finish(&s, &all, &methods, &st, wall, 0, &load_baselines(&a.baselines), &a.out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(hash: &str, max_iter: u64) -> SweepMeta {
        SweepMeta {
            problem: PathBuf::from("p.toml"),
            fingerprint: "f".into(),
            methods: vec!["bfgs".into()],
            stop: StopArgs::default(),
            mask: None,
            settings: Some(EffectiveSettings {
                rule: "abs".into(),
                tolerance: 1e-3,
                gradient_tolerance: 0.0,
                max_iter,
                time_limit: None,
                hash: hash.into(),
            }),
            shard: None,
            all_state_products: false,
        }
    }

    /// A sweep folder's products are part of its identity (`--resume` and `merge` refuse
    /// the other kind), and a folder written before the flag reads as the reduced kind.
    #[test]
    fn the_kind_of_products_is_part_of_a_sweep_s_identity() {
        let all = SweepMeta {
            all_state_products: true,
            ..meta("a", 10)
        };
        let (field, why) = identity_difference(&meta("a", 10), &all).unwrap();
        assert_eq!(field, "all_state_products");
        assert!(
            why.contains("on the states they reach") && why.contains("--all-state-products"),
            "{why}"
        );
        let mut old = serde_json::to_value(meta("a", 10)).unwrap();
        old.as_object_mut().unwrap().remove("all_state_products");
        let read: SweepMeta = serde_json::from_value(old).unwrap();
        assert_eq!(identity_difference(&read, &meta("a", 10)), None);
    }

    /// Two sweeps whose stopping settings read the same but whose solver constants differ
    /// are told apart by the hashes, not by two equal descriptions.
    #[test]
    fn a_settings_difference_is_shown_even_when_only_the_hash_differs() {
        assert_eq!(identity_difference(&meta("a", 10), &meta("a", 10)), None);
        let (field, why) = identity_difference(&meta("a", 10), &meta("b", 10)).unwrap();
        assert_eq!(field, "settings");
        assert!(
            why.contains("solver constants hashed a") && why.contains("solver constants hashed b"),
            "{why}"
        );
        let (_, why) = identity_difference(&meta("a", 10), &meta("b", 20)).unwrap();
        assert!(why.contains("at most 10 iterations") && !why.contains("hashed"), "{why}");
    }
}
