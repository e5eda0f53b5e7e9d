//! Adds a user-written cost term through the public trait, evaluates a gain with it,
//! checks its gradient and runs a BFGS design with it.
//!
//! `cargo run --release --example custom_cost`

use trajbench::cost::CostTerm;
use trajbench::linalg::ColMat;
use trajbench::objective::{gradient_check, Objective};
use trajbench::problem::Problem;
use trajbench::solvers::{minimize, Method, Settings, StopRule};

/// Keeps one coordinate of the state non-negative: `w * min(x_i, 0)^2`.
struct Fence {
    index: usize,
    w: f64,
}

impl CostTerm for Fence {
    fn value(&self, x: &[f64], _u: &[f64]) -> f64 {
        self.w * x[self.index].min(0.0).powi(2)
    }

    fn value_and_gradient(&self, x: &[f64], _u: &[f64], scale: f64, gx: &mut [f64], _gu: &mut [f64]) -> f64 {
        let y = x[self.index].min(0.0);
        gx[self.index] += scale * 2.0 * self.w * y;
        self.w * y * y
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let scenario = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-table1.toml"))?;
    let layout = scenario.team_part("the fence example")?.team.layout();
    let mut costs = scenario.costs();
    // robot 0's y position (index 1 of its position block) stays above 0
    costs.add_running(
        "fence",
        10.0,
        Fence {
            index: layout.position(0) + 1,
            w: 1.0,
        },
    )?;
    let objective = scenario.feedback_with(scenario.rollout_with(costs)?, Some(0))?;
    let gain = ColMat::from_fn(scenario.nu(), scenario.nx(), |a, b| 0.001 * (((7 * a + 3 * b) % 11) as f64 - 5.0));
    let b = objective.breakdown(&gain);
    for (name, part) in objective.rollout().costs.names().iter().zip(&b.parts) {
        println!("{name:>10} {part:.6}");
    }
    println!("{:>10} {:.6}", "J", b.total);
    let p = objective.params(&gain);
    let check = gradient_check(&objective, &p, Some(&(0..objective.dim()).step_by(17).collect::<Vec<_>>()), 1e-5);
    println!(
        "gradient check over {} entries: worst relative error {:.2e}",
        check.checked, check.normwise
    );
    if check.normwise > 1e-6 {
        return Err(format!("gradient check failed: {:.2e}", check.normwise).into());
    }
    // A design with the new term: BFGS from K = 0 under the paper's stopping rule.
    let settings = Settings::new(StopRule::Abs, 1e-3)?;
    let out = minimize(&objective, Method::Bfgs, vec![0.0; objective.dim()], &settings, &mut |_| {})?;
    let designed = objective.breakdown(&objective.gain(&out.params));
    let fence = objective
        .rollout()
        .costs
        .names()
        .iter()
        .position(|n| n == "fence")
        .ok_or("no fence part")?;
    println!(
        "bfgs design with the fence: J = {:.6} (fence part {:.3e}) after {} iterations, {}",
        designed.total, designed.parts[fence], out.iterations, out.termination
    );
    Ok(())
}
