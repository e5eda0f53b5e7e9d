//! Reports: the studies' typed results rendered as CSV, Markdown and SVG, beside the
//! paper's figures from `baselines/`. Nothing here runs a solver.

mod benchmark;
mod compare;
pub mod plots;
mod reproduce;
mod summary;
mod sweep_table;

pub use crate::problem::baselines::{Baseline, Baselines};
pub use benchmark::{
    benchmark_csv, benchmark_findings, benchmark_gain_files, benchmark_report, read_benchmark_csv, record_line, write_benchmark_gains,
    BenchmarkRecord, BENCHMARK_GAINS,
};
pub use compare::{compare_body, compare_csv, compare_markdown, compare_robustness_csv, robustness_table};
pub use reproduce::{headline_block, render, splice_headline, Rendering};
pub use summary::{design_json, design_rounding_warning, json_num, open_loop_json, rounding_warning, settings_json};
pub use sweep_table::{figures_table, runs_csv, summary_body, summary_document, summary_markdown};
