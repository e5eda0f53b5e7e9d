//! Studies: experiments that compute typed results from problems and solvers. The
//! report layer renders them (Markdown, CSV, SVG) and computes nothing.

pub mod benchmark;
pub mod certificate;

pub use benchmark::{benchmark_all, benchmark_problem, lqr_bound, BenchmarkRow, BenchmarkSettings, Phase};
