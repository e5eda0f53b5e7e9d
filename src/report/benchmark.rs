//! Rendering of the LTI benchmark (`studies::benchmark`): `benchmark.csv` (one row per
//! system, also the format shards are merged from), `README.md` and `ratios.svg`.

use super::plots::{chart, Series};
use crate::error::{Error, Result};
use crate::studies::{BenchmarkRow, BenchmarkSettings, Phase};
use std::fmt::Write as _;
use std::path::Path;

/// A row of `benchmark.csv`, flat (empty fields for what does not exist).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchmarkRecord {
    pub name: String,
    pub nx: usize,
    pub nu: usize,
    pub ny: usize,
    pub starts: usize,
    pub open_loop_abscissa: Option<f64>,
    pub j_h: Option<f64>,
    pub finite_iterations: Option<u64>,
    pub finite_seconds: Option<f64>,
    pub finite_termination: String,
    pub j_inf: Option<f64>,
    pub infinite_iterations: Option<u64>,
    pub infinite_seconds: Option<f64>,
    pub infinite_termination: String,
    pub infinite_start: String,
    /// Every J_inf design's start and where it ended, `start J_inf` joined by `; `, in
    /// the order they ran (empty in files written before it).
    #[serde(default)]
    pub infinite_tries: String,
    /// The J_inf design's certificate verdict (empty in files written before it).
    #[serde(default)]
    pub verdict: String,
    pub reached_abscissa: Option<f64>,
    /// The J_inf design's closed loop is on the stability boundary (false in files
    /// written before it).
    #[serde(default)]
    pub marginal: bool,
    pub lqr_bound: Option<f64>,
    pub bound_note: String,
    pub ratio: Option<f64>,
    pub respects_bound: bool,
    pub seconds: f64,
    pub error: String,
    /// Stopped while it ran (Ctrl-C): what was reached, run again by `--resume`
    /// (false in files written before it).
    #[serde(default)]
    pub interrupted: bool,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

impl From<&BenchmarkRow> for BenchmarkRecord {
    fn from(r: &BenchmarkRow) -> Self {
        let f = r.finite.as_ref();
        let i = r.infinite.as_ref();
        BenchmarkRecord {
            name: r.name.clone(),
            nx: r.nx,
            nu: r.nu,
            ny: r.ny,
            starts: r.starts,
            open_loop_abscissa: finite(r.open_loop_abscissa),
            j_h: f.and_then(|p| finite(p.cost)),
            finite_iterations: f.map(|p| p.iterations),
            finite_seconds: f.map(|p| p.seconds),
            finite_termination: f.map_or(String::new(), |p| p.termination.clone()),
            j_inf: i.and_then(|p| finite(p.cost)),
            infinite_iterations: i.map(|p| p.iterations),
            infinite_seconds: i.map(|p| p.seconds),
            infinite_termination: i.map_or(String::new(), |p| p.termination.clone()),
            infinite_start: r.infinite_start.clone(),
            infinite_tries: r
                .infinite_tries
                .iter()
                .map(|(start, j)| format!("{start} {j:e}"))
                .collect::<Vec<_>>()
                .join("; "),
            verdict: r.verdict.clone(),
            reached_abscissa: finite(r.reached_abscissa),
            marginal: r.marginal,
            lqr_bound: r.lqr_bound,
            bound_note: r.bound_note.clone(),
            ratio: r.ratio(),
            respects_bound: r.respects_bound(),
            seconds: r.seconds,
            error: r.error.clone(),
            interrupted: r.interrupted,
        }
    }
}

impl BenchmarkRecord {
    /// A system whose run ended on its own: a resumed benchmark keeps it.
    pub fn finished(&self) -> bool {
        !self.interrupted
    }

    /// The phase of the infinite-horizon design, when it ran.
    pub fn infinite(&self) -> Option<Phase> {
        Some(Phase {
            cost: self.j_inf?,
            iterations: self.infinite_iterations?,
            seconds: self.infinite_seconds?,
            termination: self.infinite_termination.clone(),
        })
    }
}

/// `benchmark.csv` bytes, rows sorted by name.
pub fn benchmark_csv(records: &[BenchmarkRecord]) -> Result<Vec<u8>> {
    let mut sorted = records.to_vec();
    sorted.sort_by(|a, b| a.name.cmp(&b.name));
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in &sorted {
        w.serialize(r)?;
    }
    w.into_inner().map_err(|e| Error::Solver(format!("csv buffer: {e}")))
}

/// The folder, beside `benchmark.csv`, of the designs' gains.
pub const BENCHMARK_GAINS: &str = "gains";

/// The gain files of system `name` in [`BENCHMARK_GAINS`]: its J_h design's and its J_inf
/// design's (`K`, `nu x ny`, one row per line: what `--gain` reads).
pub fn benchmark_gain_files(name: &str) -> [String; 2] {
    [format!("{name}-jh.csv"), format!("{name}-jinf.csv")]
}

/// Writes the gains of `row` into `dir/gains/` ([`benchmark_gain_files`]), and removes
/// the file of a design the row does not have (left by an earlier run of the system).
pub fn write_benchmark_gains(dir: &Path, row: &BenchmarkRow) -> Result<()> {
    let folder = dir.join(BENCHMARK_GAINS);
    std::fs::create_dir_all(&folder).map_err(|source| Error::Write {
        path: folder.clone(),
        source,
    })?;
    for (file, gain) in benchmark_gain_files(&row.name).iter().zip([&row.finite_gain, &row.infinite_gain]) {
        let path = folder.join(file);
        match gain {
            Some(k) => crate::problem::gain_file::write_matrix(&path, k)?,
            None => crate::problem::gain_file::remove_if_present(&path)?,
        }
    }
    Ok(())
}

/// One CSV line of a record without the header (for appending as systems finish).
pub fn record_line(r: &BenchmarkRecord, header: bool) -> Result<Vec<u8>> {
    let mut w = csv::WriterBuilder::new().has_headers(header).from_writer(Vec::new());
    w.serialize(r)?;
    w.into_inner().map_err(|e| Error::Solver(format!("csv buffer: {e}")))
}

/// Reads `benchmark.csv` (the rows that parse; a torn last line is dropped).
pub fn read_benchmark_csv(text: &str) -> Vec<BenchmarkRecord> {
    csv::Reader::from_reader(text.as_bytes())
        .deserialize::<BenchmarkRecord>()
        .filter_map(|r| r.ok())
        .collect()
}

/// The notes column: where the J_inf design started, and why a bound is missing.
fn notes(r: &BenchmarkRecord) -> String {
    let mut n = Vec::new();
    if r.interrupted {
        n.push("interrupted: what was reached (`--resume` runs it again)".to_string());
    }
    if !r.infinite_start.is_empty() {
        n.push(format!("J_inf from {}", r.infinite_start));
    }
    if r.marginal {
        n.push(format!(
            "closed loop on the stability boundary (abscissa {}, round-off of 0 beside |A|): J_inf's gradient and Hessian are not resolved",
            r.reached_abscissa.map_or("—".into(), |a| format!("{a:.1e}"))
        ));
    }
    if r.infinite_tries.contains(';') {
        n.push(format!("J_inf from each start: {}", r.infinite_tries.replace("; ", ", ")));
    }
    if !r.bound_note.is_empty() {
        n.push(format!("bound: {}", r.bound_note.replace('|', "/")));
    }
    n.join("; ")
}

fn g(x: Option<f64>) -> String {
    x.map_or("—".into(), |v| format!("{v:.6e}"))
}

/// The benchmark's findings, one sentence each (the report's bullet list).
pub fn benchmark_findings(records: &[BenchmarkRecord]) -> Vec<String> {
    let rows = records;
    let stabilised = rows.iter().filter(|r| r.j_inf.is_some()).count();
    let failed: Vec<&BenchmarkRecord> = rows.iter().filter(|r| !r.error.is_empty()).collect();
    let violations: Vec<&BenchmarkRecord> = rows.iter().filter(|r| !r.respects_bound).collect();
    let total: f64 = rows.iter().map(|r| r.seconds).sum();
    let mut out = Vec::new();
    out.push(format!(
        "{} systems; {stabilised} with a stabilising static output-feedback gain, {} without.",
        rows.len(),
        rows.len() - stabilised - failed.len()
    ));
    out.push(format!(
        "Every J_inf at or above its LQR bound (to 1e-9 relative, or to the round-off scale 1e-9 |Q| tr(W) / |A| where the bound is round-off of zero): {}.",
        if violations.is_empty() {
            "yes".to_string()
        } else {
            format!("no: {}", violations.iter().map(|r| r.name.as_str()).collect::<Vec<_>>().join(", "))
        }
    ));
    let ratios: Vec<f64> = rows.iter().filter_map(|r| r.ratio).collect();
    if !ratios.is_empty() {
        let mut s = ratios.clone();
        s.sort_by(f64::total_cmp);
        out.push(format!(
            "J_inf / bound: median {:.4}, largest {:.4} ({} systems within 1 % of the bound).",
            s[s.len() / 2],
            s[s.len() - 1],
            s.iter().filter(|r| **r <= 1.01).count()
        ));
    }
    let mut verdicts: std::collections::BTreeMap<&str, usize> = std::collections::BTreeMap::new();
    for r in rows.iter().filter(|r| r.j_inf.is_some() && !r.verdict.is_empty()) {
        let v = if r.verdict.starts_with("not certified") {
            "not certified"
        } else {
            r.verdict.as_str()
        };
        *verdicts.entry(v).or_default() += 1;
    }
    if !verdicts.is_empty() {
        out.push(format!(
            "J_inf designs' verdicts (`global minimum`: J_inf at the LQR bound, to 1e-9 relative or the round-off scale, so no static output feedback does better; else the certificate's: stationary when the gradient is at most 1e-6 of the larger of the J_inf phase's first and |J_inf| / max(1, |K|), then the Hessian's sign): {}.",
            verdicts.iter().map(|(v, n)| format!("{v} {n}")).collect::<Vec<_>>().join(", ")
        ));
    }
    out.push(format!("Wall time of all systems: {total:.1} s (sum over systems)."));
    if !failed.is_empty() {
        out.push(format!(
            "Errors: {}.",
            failed
                .iter()
                .map(|r| format!("{} ({})", r.name, r.error))
                .collect::<Vec<_>>()
                .join("; ")
        ));
    }
    let unstable: Vec<String> = rows
        .iter()
        .filter(|r| r.j_inf.is_none() && r.error.is_empty())
        .map(|r| {
            format!(
                "{} (abscissa reached {})",
                r.name,
                r.reached_abscissa.map_or("—".into(), |a| format!("{a:.3e}"))
            )
        })
        .collect();
    if !unstable.is_empty() {
        out.push(format!("No stabilising gain found: {}.", unstable.join(", ")));
    }
    let marginal: Vec<&str> = rows.iter().filter(|r| r.marginal).map(|r| r.name.as_str()).collect();
    if !marginal.is_empty() {
        out.push(format!(
            "J_inf designs whose closed loop is on the stability boundary (abscissa within {:e} max |A_ij| of 0; counted as stabilising, J_inf finite, but no certificate can resolve them): {}.",
            crate::studies::MARGINAL,
            marginal.join(", ")
        ));
    }
    out
}

/// `README.md` of the benchmark and `ratios.svg` beside it (in `dir`).
pub fn benchmark_report(dir: &Path, records: &[BenchmarkRecord], b: &BenchmarkSettings, command: &str) -> Result<String> {
    let mut rows = records.to_vec();
    rows.sort_by(|a, c| a.name.cmp(&c.name));
    let (fin, inf) = (b.finite(), b.infinite());
    let rule = |st: &crate::solvers::Settings| {
        if st.gradient_tolerance() > 0.0 {
            format!("{} or gradient norm <= {:e}", st.rule_text(), st.gradient_tolerance())
        } else {
            st.rule_text()
        }
    };
    let mut md = format!("# Static output feedback on COMPleib\n\nGenerated by `{command}`.\n\n");
    let _ = writeln!(
        md,
        "Every system: a finite-horizon design on J_h from K = 0, then an infinite-horizon design on J_inf from each \
         stabilising gain among the finite design's, the least-squares fit K_lqr C^+ of the full-state LQR gain and \
         K = 0 (when none stabilises, a second finite design from the LQR fit is tried), in the order of their own \
         J_inf; the lowest J_inf reached is kept (a later start only when lower by more than {:e} relative). \
         Method {}{}. The finite phase stops on {}, the J_inf phase on {}; at most {} iterations and {} s per phase \
         (a phase stops after the iteration that passes the limit). The lower bound is the full-state LQR value \
         trace(X0' X X0) / m (X the stabilising solution of the continuous Riccati equation): no static output \
         feedback can do better. The problem definitions are in `docs/problem.md`, the problems in \
         `problems/compleib/`. The designs' gains K (nu x ny, a row of K per line) are in `gains/`: `NAME-jh.csv` \
         (J_h) and `NAME-jinf.csv` (J_inf); `trajbench certify problems/compleib/NAME.toml --infinite --gain \
         gains/NAME-jinf.csv` certifies one, `trajbench eval` evaluates it.\n",
        crate::studies::BETTER_START,
        b.method(),
        match fin.scale() {
            crate::solvers::CostScale::Linear => String::new(),
            crate::solvers::CostScale::Log => " on ln J (the same minimisers as J; `docs/problem.md`, \"What the minimiser sees\")".into(),
        },
        rule(fin),
        rule(inf),
        fin.max_iter(),
        fin.time_limit().map_or("no limit".into(), |t| format!("{t:.0}")),
    );
    for line in benchmark_findings(&rows) {
        let _ = writeln!(md, "- {line}");
    }
    md.push_str(
        "\n| system | nx | nu | ny | starts | open-loop abscissa | J_h (finite design) | J_inf (infinite design) | LQR bound | J_inf / bound | iterations (J_h, J_inf) | seconds | stop (J_h, J_inf) | verdict (J_inf) | notes |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|\n",
    );
    for r in &rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {}, {} | {:.2} | {}, {} | {} | {} |",
            r.name,
            r.nx,
            r.nu,
            r.ny,
            r.starts,
            r.open_loop_abscissa.map_or("—".into(), |a| format!("{a:.3e}")),
            g(r.j_h),
            r.j_inf.map_or_else(
                || if r.error.is_empty() {
                    "no stabilising gain found".into()
                } else {
                    format!("error: {}", r.error)
                },
                |v| format!("{v:.6e}")
            ),
            g(r.lqr_bound),
            r.ratio.map_or("—".into(), |v| format!("{v:.6}")),
            r.finite_iterations.map_or("—".into(), |v| v.to_string()),
            r.infinite_iterations.map_or("—".into(), |v| v.to_string()),
            r.seconds,
            if r.finite_termination.is_empty() {
                "—"
            } else {
                &r.finite_termination
            },
            if r.infinite_termination.is_empty() {
                "—"
            } else {
                &r.infinite_termination
            },
            if r.verdict.is_empty() { "—" } else { &r.verdict },
            notes(r),
        );
    }
    let mut ordered: Vec<(String, f64)> = rows.iter().filter_map(|r| r.ratio.map(|v| (r.name.clone(), v))).collect();
    ordered.sort_by(|a, b| a.1.total_cmp(&b.1));
    let series = Series {
        name: "J_inf / LQR bound".into(),
        points: ordered.iter().enumerate().map(|(i, (_, v))| ((i + 1) as f64, *v)).collect(),
    };
    chart(
        &dir.join("ratios.svg"),
        "Static output feedback J_inf over the full-state LQR bound",
        "system (sorted by ratio)",
        "J_inf / bound",
        &[series],
        false,
        true,
    )?;
    md.push_str("\n![ratios](ratios.svg)\n\nThe systems in the order of the plot: ");
    md.push_str(&ordered.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", "));
    md.push_str(".\n");
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `benchmark.csv` written before the verdict column (a `--resume` or `--merge`
    /// of an older run) still reads, with an empty verdict; a new one reads back whole.
    #[test]
    fn rows_without_the_verdict_column_still_read() {
        let old = "name,nx,nu,ny,starts,open_loop_abscissa,j_h,finite_iterations,finite_seconds,finite_termination,j_inf,\
infinite_iterations,infinite_seconds,infinite_termination,infinite_start,reached_abscissa,lqr_bound,bound_note,ratio,respects_bound,seconds,error\n\
AC15,4,2,3,4,-0.0105,39.6,100,0.01,cost_change,39.77,22,0.01,cost_change,finite design,-0.5,37.8,,1.05,true,0.02,\n";
        let rows = read_benchmark_csv(old);
        assert_eq!(rows.len(), 1);
        assert_eq!(
            (rows[0].name.as_str(), rows[0].verdict.as_str(), rows[0].j_inf),
            ("AC15", "", Some(39.77))
        );
        let mut r = rows[0].clone();
        r.verdict = "local minimum".into();
        let text = String::from_utf8(benchmark_csv(&[r.clone()]).unwrap()).unwrap();
        assert_eq!(read_benchmark_csv(&text), vec![r]);
    }
}
