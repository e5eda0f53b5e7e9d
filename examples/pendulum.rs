//! A nonlinear plant through the plant interface: the inverted pendulum of
//! `problems/pendulum.toml` (whose `[plant]` is its linearisation at the top), stepped
//! by RK4 with exact Jacobians and second derivatives. Static gains designed on the
//! linearisation and on the pendulum itself (bfgs, and newton-tr on the exact Hessian,
//! with the certificate of what the design is), against the optimised inputs of DDP
//! (iLQR and DDP proper, with their time-varying feedback) and of direct transcription
//! from each start, all evaluated on the pendulum.
//!
//! `cargo run --release --example pendulum`

use std::sync::Arc;
use trajbench::baseline::{ddp_through, lqr_gain, transcription_through, DdpSettings, Transcription, TranscriptionSettings};
use trajbench::cost::Curvature;
use trajbench::model::{jacobian_error, second_derivative_error, Dynamics, InvertedPendulum, Rk4};
use trajbench::objective::Objective;
use trajbench::problem::Problem;
use trajbench::solvers::{minimize, Method, Settings, StopRule, StopToken};
use trajbench::synthesis::certificate::Hessian;
use trajbench::synthesis::certify_nonlinear;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let p = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/pendulum.toml"))?;
    // g/l = 9.81, damping 0.5, inertia 1: the file's A = [0 1; 9.81 -0.5], B = [0; 1].
    let field = InvertedPendulum::new(9.81, 0.5, 1.0)?;
    let plant: Arc<dyn Dynamics> = Arc::new(Rk4::new(field, p.step, 1)?);
    println!(
        "plant: RK4 over h = {} with the torque held; its Jacobians against central differences at (1.0, -0.5; 2.0): {:.1e}",
        p.step,
        jacobian_error(plant.as_ref(), &[1.0, -0.5], &[2.0], 1e-6)
    );
    println!(
        "its second derivatives against central differences of its Jacobians there: {:.1e}",
        second_derivative_error(plant.as_ref(), &[1.0, -0.5], &[2.0], &[1.0, 1.0], 1e-5)
    );

    let nonlinear = p.nonlinear_feedback(plant.clone(), None)?;
    let linear = p.dense_feedback(None)?;
    let settings = Settings::new(StopRule::Rel, 1e-12)?.with_gradient_tolerance(1e-9)?;
    let lqr = lqr_gain(&p)?.data;
    let on_linear = minimize(&linear, Method::Bfgs, lqr.clone(), &settings, &mut |_| {})?;
    let on_plant = minimize(&nonlinear, Method::Bfgs, lqr.clone(), &settings, &mut |_| {})?;
    let newton = minimize(&nonlinear, Method::NewtonTr, lqr.clone(), &settings, &mut |_| {})?;
    println!("\nStatic gains u = -K x, mean J_h over the {} starts:\n", p.starts.len());
    println!("| gain | K | J_h on the linearisation | J_h on the pendulum |");
    println!("|---|---|---:|---:|");
    for (name, k) in [
        ("discrete LQR of the linearisation", &lqr),
        ("bfgs on the linearisation", &on_linear.params),
        ("bfgs on the pendulum", &on_plant.params),
        ("newton-tr on the pendulum", &newton.params),
    ] {
        println!(
            "| {name} | [{:.4}, {:.4}] | {:.6} | {:.6} |",
            k[0],
            k[1],
            linear.cost(k),
            nonlinear.cost(k)
        );
    }

    println!(
        "\nbfgs: {} iterations; newton-tr: {} iterations, {} Hessian-vector products.",
        on_plant.iterations, newton.iterations, newton.hessian_products
    );
    let first = newton.log[0].gradient_norm;
    let c = certify_nonlinear(
        &nonlinear,
        &nonlinear.gain(&newton.params),
        Some(first),
        1e-8,
        Hessian::Always,
        &StopToken::new(),
    )?;
    println!(
        "Certificate of the newton-tr gain: {} (relative gradient {:.1e}, Hessian eigenvalues {:.4} to {:.4}).",
        c.verdict, c.relative_gradient, c.lambda_min, c.lambda_max
    );

    println!("\nFrom each start on the pendulum: the static gain designed on it, and the optimised inputs of iLQR, DDP proper (with the plant's second derivatives) and direct transcription (SQP on states and inputs):\n");
    println!("| start (theta, omega) | static gain J_h | iLQR J_h | iLQR iterations | DDP J_h | DDP iterations | transcription J_h | transcription iterations |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    let gain = nonlinear.gain(&on_plant.params);
    let breakdown = nonlinear.breakdown(&gain);
    let mut designs = Vec::new();
    for (i, x0) in p.starts.iter().enumerate() {
        let ol = p.nonlinear_open_loop(plant.clone(), i)?;
        let d = ddp_through(&ol, vec![0.0; ol.dim()], &DdpSettings::default())?;
        let exact = DdpSettings::new(trajbench::baseline::DDP_TOLERANCE, 1000, Curvature::Exact)?;
        let e = ddp_through(&ol, vec![0.0; ol.dim()], &exact)?;
        let t = Transcription::through(&p, i, plant.clone())?;
        let sqp = transcription_through(&t, &ol, vec![0.0; ol.dim()], &TranscriptionSettings::default())?;
        println!(
            "| ({}, {}) | {:.6} | {:.6} | {} | {:.6} | {} | {:.6} | {} |",
            x0[0], x0[1], breakdown.starts[i].total, d.cost, d.iterations, e.cost, e.iterations, sqp.cost, sqp.iterations
        );
        designs.push((d, e));
    }

    // The same three policies when the world is not the model: the start 0.2 rad further
    // out, and a torque pulse of -2 for 0.2 s from t = 1 s.
    let r = nonlinear.rollout();
    let mut pulse = vec![0.0; r.steps];
    pulse[100..120].fill(-2.0);
    println!("\nStarted 0.2 rad further out, with a torque pulse of -2 over t = 1..1.2 s, on the pendulum:\n");
    println!("| nominal start | iLQR's inputs played blindly | static gain | iLQR's time-varying feedback | DDP's time-varying feedback |");
    println!("|---|---:|---:|---:|---:|");
    for (x0, (d, e)) in p.starts.iter().zip(&designs) {
        let off = [x0[0] + 0.2_f64.copysign(x0[0]), x0[1]];
        let blind = r.simulate_through(plant.as_ref(), &off, |k, _, v| v[0] = d.inputs.data[k], Some(&pulse))?;
        let stat = r.simulate_through(
            plant.as_ref(),
            &off,
            |_, e, v| v[0] = -gain.data[0] * e[0] - gain.data[1] * e[1],
            Some(&pulse),
        )?;
        let (_, fed) = r.run_time_varying_through(plant.as_ref(), d.policy.as_ref().expect("iLQR's policy"), &off, Some(&pulse))?;
        let (_, proper) = r.run_time_varying_through(plant.as_ref(), e.policy.as_ref().expect("DDP's policy"), &off, Some(&pulse))?;
        println!(
            "| ({}, {}) | {:.6} | {:.6} | {:.6} | {:.6} |",
            x0[0],
            x0[1],
            r.cost_of(&blind).total,
            r.cost_of(&stat).total,
            fed.total,
            proper.total
        );
    }
    Ok(())
}
