//! `trajbench benchmark`: the static-output-feedback benchmark over a folder of LTI
//! problems (COMPleib), one row per system appended to `benchmark.csv` as it finishes,
//! sharded like `sweep` and merged with `--merge`.

use crate::error::{Error, Result};
use crate::problem::{gain_file, Problem};
use crate::report::{
    benchmark_csv, benchmark_gain_files, benchmark_report, read_benchmark_csv, record_line, write_benchmark_gains, BenchmarkRecord,
    BENCHMARK_GAINS,
};
use crate::studies::{benchmark_all, BenchmarkSettings};
use clap::Args;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

#[derive(Debug, Args)]
pub struct BenchmarkArgs {
    /// Problem files or folders of them (every *.toml inside, in name order).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output folder for benchmark.csv, README.md, ratios.svg and gains/ (each system's
    /// J_h and J_inf gains, NAME-jh.csv and NAME-jinf.csv).
    #[arg(long, default_value = "reports/compleib")]
    pub out: PathBuf,
    /// Run only shard I of N (systems whose position in name order is I mod N).
    #[arg(long)]
    pub shard: Option<String>,
    /// Keep the systems already in OUT/benchmark.csv and run only the others.
    #[arg(long)]
    pub resume: bool,
    /// Wall-time budget of one design phase [s].
    #[arg(long, default_value_t = crate::studies::benchmark::PHASE_SECONDS)]
    pub seconds: f64,
    /// linear | log: what the minimiser sees of the cost in both phases (default log:
    /// ln J, the same minimisers; linear: J itself).
    #[arg(long)]
    pub scale: Option<String>,
    /// Treat the inputs as benchmark output folders (shards) and merge their
    /// benchmark.csv (and gains/) into OUT instead of running anything.
    #[arg(long)]
    pub merge: bool,
}

/// The problem files named by `inputs` (folders expanded to their *.toml, sorted).
fn problem_files(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for i in inputs {
        if i.is_dir() {
            let mut inside: Vec<PathBuf> = std::fs::read_dir(i)
                .map_err(|source| Error::Io { path: i.clone(), source })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "toml"))
                .collect();
            inside.sort();
            files.extend(inside);
        } else {
            files.push(i.clone());
        }
    }
    if files.is_empty() {
        return Err(Error::invalid(
            "command line",
            "INPUTS",
            "expected problem files or folders holding *.toml",
        ));
    }
    Ok(files)
}

fn read_csv(path: &Path) -> Result<Vec<BenchmarkRecord>> {
    match std::fs::read_to_string(path) {
        Ok(t) => Ok(read_benchmark_csv(&t)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(source) => Err(Error::Io { path: path.into(), source }),
    }
}

fn write_report(out: &Path, records: &[BenchmarkRecord], b: &BenchmarkSettings) -> Result<()> {
    gain_file::write_atomic(&out.join("benchmark.csv"), &benchmark_csv(records)?)?;
    let command = format!("trajbench {}", std::env::args().skip(1).collect::<Vec<_>>().join(" "));
    let md = benchmark_report(out, records, b, &command)?;
    gain_file::write_atomic(&out.join("README.md"), md.as_bytes())?;
    println!("wrote {}/{{benchmark.csv, README.md, ratios.svg, gains/}}", out.display());
    Ok(())
}

pub fn run(a: &BenchmarkArgs) -> Result<()> {
    let mut b = BenchmarkSettings::standard()?.with_time_limit(a.seconds).map_err(|_| {
        Error::invalid(
            "command line",
            "--seconds",
            format!("expected a finite number > 0, found {}", a.seconds),
        )
    })?;
    if let Some(scale) = a.scale.as_deref() {
        b = b.with_scale(scale.parse().map_err(|m| Error::invalid("command line", "--scale", m))?);
    }
    std::fs::create_dir_all(&a.out).map_err(|source| Error::Write {
        path: a.out.clone(),
        source,
    })?;
    if a.merge {
        let mut records = Vec::new();
        for dir in &a.inputs {
            records.extend(read_csv(&dir.join("benchmark.csv"))?.into_iter().map(|r| (r, dir)));
        }
        records.sort_by(|x, y| x.0.name.cmp(&y.0.name));
        records.dedup_by(|x, y| x.0.name == y.0.name);
        for (r, dir) in &records {
            copy_gains(dir, &a.out, &r.name)?;
        }
        let records: Vec<BenchmarkRecord> = records.into_iter().map(|(r, _)| r).collect();
        return write_report(&a.out, &records, &b);
    }
    let shard = super::parse_shard(a.shard.as_deref())?;
    let csv_path = a.out.join("benchmark.csv");
    // An interrupted system's row is what it reached: --resume runs it again.
    let kept: Vec<BenchmarkRecord> = if a.resume {
        read_csv(&csv_path)?.into_iter().filter(BenchmarkRecord::finished).collect()
    } else {
        Vec::new()
    };
    let files: Vec<PathBuf> = problem_files(&a.inputs)?
        .into_iter()
        .enumerate()
        .filter(|(i, _)| shard.is_none_or(|(k, n)| i % n == k))
        .map(|(_, f)| f)
        .collect();
    // Every file is loaded (and so checked) before anything runs.
    let problems: Vec<Problem> = files.iter().map(Problem::load).collect::<Result<_>>()?;
    let todo: Vec<&Problem> = problems.iter().filter(|p| !kept.iter().any(|r| r.name == p.name)).collect();
    // Rows are appended and flushed as systems finish (so an interrupted run loses
    // nothing finished), after the kept ones (the file rewritten with them first: that
    // drops the rows to be run again and a torn line, and gives the file this version's
    // columns); the file is rewritten sorted at the end.
    gain_file::write_atomic(&csv_path, &benchmark_csv(&kept)?)?;
    let file = std::fs::OpenOptions::new()
        .append(true)
        .open(&csv_path)
        .map_err(|source| Error::Write {
            path: csv_path.clone(),
            source,
        })?;
    let sink = Mutex::new((file, kept.is_empty()));
    // The first gain file that could not be written: reported after the rows and the
    // report are (they lose nothing to it).
    let gain_error: Mutex<Option<Error>> = Mutex::new(None);
    super::install_interrupt_handler();
    let rows = benchmark_all(&todo, &b, &|row| {
        let rec = BenchmarkRecord::from(row);
        println!(
            "{:<6} nx = {:<5} J_h = {:<13} J_inf = {:<13} ratio = {:<10} {:.1} s{}",
            rec.name,
            rec.nx,
            rec.j_h.map_or("—".into(), |v| format!("{v:.5e}")),
            rec.j_inf.map_or("—".into(), |v| format!("{v:.5e}")),
            rec.ratio.map_or("—".into(), |v| format!("{v:.5}")),
            rec.seconds,
            if rec.error.is_empty() {
                String::new()
            } else {
                format!("  error: {}", rec.error)
            }
        );
        if let Err(e) = write_benchmark_gains(&a.out, row) {
            if let Ok(mut first) = gain_error.lock() {
                first.get_or_insert(e);
            }
        }
        if let Ok(mut s) = sink.lock() {
            let header = s.1;
            if let Ok(line) = record_line(&rec, header) {
                let _ = s.0.write_all(&line).and_then(|_| s.0.flush());
                s.1 = false;
            }
        }
    });
    let done: Vec<BenchmarkRecord> = rows.iter().map(BenchmarkRecord::from).collect();
    let mut records = kept;
    records.extend(done);
    write_report(&a.out, &records, &b)?;
    if let Some(e) = gain_error.into_inner().ok().flatten() {
        return Err(Error::Solver(format!(
            "the rows and the report are written, but not every gain: {e}{}",
            if b.stop().requested() {
                " (and the run was interrupted: rerun with --resume)"
            } else {
                ""
            }
        )));
    }
    if b.stop().requested() {
        let cut = records.iter().filter(|r| !r.finished()).count();
        return Err(Error::Solver(format!(
            "interrupted: {cut} systems stopped before their end, {} not begun; rerun with --resume to finish them",
            todo.len() - rows.len()
        )));
    }
    Ok(())
}

/// Copies the gain files of system `name` from the shard folder `from` into `out`, and
/// removes from `out` the file of a design the shard's row does not have (nothing when
/// both are the same folder, or when the shard has no gains folder: one written before
/// the benchmark wrote gains).
fn copy_gains(from: &Path, out: &Path, name: &str) -> Result<()> {
    let (src, dst) = (from.join(BENCHMARK_GAINS), out.join(BENCHMARK_GAINS));
    if !src.is_dir() {
        return Ok(());
    }
    if let (Ok(a), Ok(b)) = (src.canonicalize(), dst.canonicalize()) {
        if a == b {
            return Ok(());
        }
    }
    std::fs::create_dir_all(&dst).map_err(|source| Error::Write { path: dst.clone(), source })?;
    for file in benchmark_gain_files(name) {
        let (s, d) = (src.join(&file), dst.join(&file));
        if s.is_file() {
            let bytes = std::fs::read(&s).map_err(|source| Error::Io { path: s.clone(), source })?;
            gain_file::write_atomic(&d, &bytes)?;
        } else {
            gain_file::remove_if_present(&d)?;
        }
    }
    Ok(())
}
