//! Studies: experiments that compute typed results from problems and solvers. The
//! report layer renders them (Markdown, CSV, SVG) and computes nothing.
//!
//! - [`comparison`]: feedback against open loop against time-varying feedback on one
//!   start (`trajbench compare`, the paper's IV-C);
//! - [`paper`]: Table I sweeps, the Figure 1 design, convergence, discretisation;
//! - [`beyond`]: scaling, decentralised gains, robustness;
//! - [`variants`]: the paper's figures under both model variants and several rules;
//! - [`benchmark`]: the COMPleib static-output-feedback benchmark;
//! - [`certificate`]: what a design is (local minimum, saddle, scaling descent, not stationary);
//! - [`reproduction`]: `trajbench reproduce` as the list of these studies.

pub mod benchmark;
pub mod beyond;
pub mod comparison;
pub mod paper;
pub mod reproduction;
pub mod variants;

/// What a design is; computed in [`crate::synthesis`] (a sweep certifies each design).
pub use crate::synthesis::certificate;
pub use benchmark::{benchmark_all, benchmark_problem, lqr_bound, BenchmarkRow, BenchmarkSettings, Phase, BETTER_START, MARGINAL};
pub use comparison::{compare, CompareRow, CompareSettings, Comparison, Contender};
