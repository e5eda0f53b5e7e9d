//! # trajbench
//!
//! Optimal static-feedback synthesis and open-loop trajectory optimisation under
//! nonquadratic costs, built around the relaxed-rigidity multi-robot problem of Sieber,
//! Deroo and Hirche, and generalises it to any linear plant (see `README.md` and
//! `docs/problem.md`).
//!
//! Data flows one way: a problem file (a robot team or any linear plant) becomes a
//! validated [`problem::Problem`]; it yields a plant ([`model`]: A, B, then the sampled
//! Ad, Bd), a [`cost::CostSum`] of named terms, and starts; a [`rollout::Rollout`]
//! simulates the closed loop and runs the discrete adjoint; an [`objective::Objective`]
//! exposes cost and exact gradient over a flat parameter vector to every solver.

// `!(x > 0.0)` is how this crate says "not a positive number, NaN included": the
// negated comparison is deliberate wherever clippy would rewrite it.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Index loops over several arrays at once are the clearer form in the numerical kernels.
#![allow(clippy::needless_range_loop)]

pub mod baseline;
pub mod cli;
pub mod cost;
pub mod error;
pub mod linalg;
pub mod memory;
pub mod model;
pub mod objective;
pub mod problem;
pub mod report;
pub mod robustness;
pub mod rollout;
pub mod solvers;
pub mod studies;
pub mod synthesis;

pub use error::{Error, Result};
