//! Reports: CSV and Markdown tables of cost, iterations and runtime, beside the
//! paper's figures from `baselines/`.

mod baselines;
mod benchmark;
mod compare;
pub mod plots;
mod reproduce;
mod summary;
mod sweep_table;

pub use baselines::{Baseline, Baselines};
pub use benchmark::{benchmark_csv, benchmark_report, read_benchmark_csv, record_line, BenchmarkRecord};
pub use compare::{compare, compare_csv, compare_markdown, compare_settings, CompareRow};
pub use reproduce::{headline_block, reproduce, ReproduceOptions};
pub use summary::{design_json, json_num, open_loop_json};
pub use sweep_table::{runs_csv, summary_markdown};
