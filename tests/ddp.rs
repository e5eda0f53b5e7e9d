//! DDP (iLQR) for the open loop: the transcription's optimum on IV-C and on a COMPleib
//! plant, the time-varying feedback reproducing its cost, optimal from every start on a
//! pure LQ problem, and its refusals.

use trajbench::baseline::{
    ddp, solve_open_loop, transcription, DdpSettings, OpenLoopMethod, OpenLoopOptions, Transcription, TranscriptionSettings,
};
use trajbench::cost::{CostSum, CostTerm, Curvature, InputEffort, StateError};
use trajbench::linalg::{ColMat, SymWeight};
use trajbench::objective::{Objective, OpenLoop};
use trajbench::problem::Problem;
use trajbench::rollout::Rollout;

fn problem(file: &str) -> Problem {
    Problem::load(format!("{}/problems/{file}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

#[test]
fn ddp_meets_the_transcription_optimum_on_ivc() {
    let s = problem("paper-openloop.toml");
    let ol = s.open_loop(0).unwrap();
    let t = Transcription::new(&s, 0).unwrap();
    let tr = transcription(&t, &ol, vec![0.0; ol.dim()], &TranscriptionSettings::default()).unwrap();
    let r = ddp(&ol, vec![0.0; ol.dim()], &DdpSettings::default()).unwrap();
    assert_eq!(r.termination, "expected_decrease");
    assert!(rel(r.cost, tr.cost) < 1e-8, "ddp {} vs transcription {}", r.cost, tr.cost);
    // The time-varying feedback at the nominal plant and start is the DDP trajectory.
    let policy = r.policy.as_ref().expect("ddp returns its gains");
    let (traj, ev) = ol.rollout().run_time_varying(policy, ol.start(), None).unwrap();
    assert!(rel(ev.total, r.cost) < 1e-10, "policy {} vs ddp {}", ev.total, r.cost);
    let gap = traj
        .inputs
        .data
        .iter()
        .zip(&r.inputs.data)
        .fold(0.0_f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(gap < 1e-9, "inputs differ by {gap}");
    // The gains act: from a displaced start the feedback does better than replaying the
    // nominal inputs.
    let moved: Vec<f64> = ol
        .start()
        .iter()
        .enumerate()
        .map(|(i, x)| x + if i % 6 == 0 { 0.2 } else { 0.0 })
        .collect();
    let (_, with_gains) = ol.rollout().run_time_varying(policy, &moved, None).unwrap();
    let replay = OpenLoop::new(ol.rollout().clone(), moved.clone()).unwrap();
    let nominal = replay.cost(&r.inputs.data);
    assert!(with_gains.total < nominal, "feedback {} vs replay {}", with_gains.total, nominal);
    // Exact stage Hessians reach the same optimum.
    let exact = DdpSettings::new(1e-12, 200, Curvature::Exact).unwrap();
    let e = ddp(&ol, vec![0.0; ol.dim()], &exact).unwrap();
    assert!(rel(e.cost, tr.cost) < 1e-8, "exact ddp {} vs transcription {}", e.cost, tr.cost);
}

#[test]
fn ddp_meets_the_transcription_on_a_compleib_plant_and_is_optimal_from_every_start() {
    let s = problem("compleib/HE2.toml");
    assert!(s.starts.len() >= 2);
    let o = OpenLoopOptions::default();
    let tr = solve_open_loop(&s, OpenLoopMethod::Transcription, &o).unwrap();
    let r = solve_open_loop(
        &s,
        OpenLoopMethod::Ddp,
        &OpenLoopOptions {
            tol: Some(1e-13),
            ..o.clone()
        },
    )
    .unwrap();
    assert!(rel(r.cost, tr.cost) < 1e-8, "ddp {} vs transcription {}", r.cost, tr.cost);
    // A pure LQ problem: one Newton step is exact.
    assert!(r.iterations <= 2, "{} iterations", r.iterations);
    // ... and the gains are the time-varying LQR: from another start the policy costs what
    // DDP's own optimum from there does.
    let other = s.open_loop(1).unwrap();
    let policy = r.policy.as_ref().unwrap();
    let (_, ev) = other.rollout().run_time_varying(policy, other.start(), None).unwrap();
    let direct = solve_open_loop(
        &s,
        OpenLoopMethod::Ddp,
        &OpenLoopOptions {
            start: 1,
            tol: Some(1e-13),
            ..o
        },
    )
    .unwrap();
    assert!(
        rel(ev.total, direct.cost) < 1e-9,
        "policy from start 1: {} vs optimum {}",
        ev.total,
        direct.cost
    );

    // HE1's cost nearly cancels (Q - N R^-1 N' = 0: J = 5e-6 from 16): the stop below
    // round-off still comes, after a step or two, not after a ladder of regularisations.
    let he1 = problem("compleib/HE1.toml");
    let r = solve_open_loop(
        &he1,
        OpenLoopMethod::Ddp,
        &OpenLoopOptions {
            tol: Some(1e-13),
            ..OpenLoopOptions::default()
        },
    )
    .unwrap();
    assert_eq!(r.termination, "expected_decrease");
    assert!(
        r.iterations <= 3 && r.evaluations <= 8,
        "{} iterations, {} evaluations",
        r.iterations,
        r.evaluations
    );
}

/// A term without second derivatives.
struct FirstOrderOnly;
impl CostTerm for FirstOrderOnly {
    fn value(&self, x: &[f64], _u: &[f64]) -> f64 {
        x.iter().map(|v| v.powi(4)).sum()
    }
    fn value_and_gradient(&self, x: &[f64], _u: &[f64], scale: f64, gx: &mut [f64], _gu: &mut [f64]) -> f64 {
        for (g, v) in gx.iter_mut().zip(x) {
            *g += scale * 4.0 * v.powi(3);
        }
        self.value(x, &[])
    }
}

#[test]
fn ddp_refuses_what_it_cannot_do() {
    assert!(DdpSettings::new(0.0, 10, Curvature::GaussNewton)
        .unwrap_err()
        .to_string()
        .contains("tol"));
    assert!(DdpSettings::new(1e-9, 0, Curvature::GaussNewton)
        .unwrap_err()
        .to_string()
        .contains("max_iter"));
    let s = problem("paper-openloop.toml");
    let o = OpenLoopOptions {
        coordinates: "riccati".into(),
        ..OpenLoopOptions::default()
    };
    let e = solve_open_loop(&s, OpenLoopMethod::Ddp, &o).unwrap_err().to_string();
    assert!(e.contains("coordinates"), "{e}");
    let o = OpenLoopOptions {
        hessian: "newton".into(),
        ..OpenLoopOptions::default()
    };
    let e = solve_open_loop(&s, OpenLoopMethod::Ddp, &o).unwrap_err().to_string();
    assert!(e.contains("hessian") && e.contains("gauss-newton"), "{e}");
    // A cost term without second derivatives is named.
    let plant = trajbench::model::Discrete {
        ad: ColMat::from_fn(2, 2, |i, j| [[1.0, 0.01], [0.0, 0.99]][i][j]),
        bd: ColMat::from_fn(2, 1, |i, _| [0.0, 0.01][i]),
        step: 0.01,
    };
    let mut costs = CostSum::new();
    costs
        .add_running("state", 1.0, StateError::new(SymWeight::Diagonal(vec![1.0, 1.0]), vec![0.0; 2]))
        .unwrap();
    costs
        .add_running("input", 1.0, InputEffort::new(SymWeight::Diagonal(vec![1.0])))
        .unwrap();
    costs.add_running("quartic", 1.0, FirstOrderOnly).unwrap();
    let ol = OpenLoop::new(Rollout::new(plant, vec![0.0; 2], costs, 20), vec![1.0, 0.0]).unwrap();
    let e = ddp(&ol, vec![0.0; 21], &DdpSettings::default()).unwrap_err().to_string();
    assert!(e.contains("quartic"), "{e}");
}

#[test]
fn openloop_ddp_writes_its_gains() {
    let dir = std::env::temp_dir().join(format!("trajbench-ddp-{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_trajbench"))
        .args([
            "openloop",
            concat!(env!("CARGO_MANIFEST_DIR"), "/problems/compleib/HE1.toml"),
            "--method",
            "ddp",
            "--format",
            "json",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["method"], "ddp");
    assert!(summary["time_varying_feedback"]["computed"]
        .as_str()
        .unwrap()
        .contains("backward pass"));
    let s = problem("compleib/HE1.toml");
    let gains = std::fs::read_to_string(dir.join("gains.csv")).unwrap();
    let mut lines = gains.lines();
    let header = lines.next().unwrap();
    assert_eq!(header.split(',').count(), 1 + s.nu() * s.nx());
    assert_eq!(lines.count(), s.steps() + 1);
    std::fs::remove_dir_all(&dir).ok();
}

/// DDP keeps `nu nx` gains per grid point, the transcription a QP of about `(nx+nu)^2`
/// numbers per grid point: a run that would not fit is refused before anything of that
/// size is allocated, with the estimate and the way out.
#[test]
fn ddp_refuses_a_run_that_does_not_fit() {
    let (nx, nu) = (200, 100);
    let rows = |r: usize, c: usize, f: &dyn Fn(usize, usize) -> f64| -> String {
        let body: Vec<String> = (0..r)
            .map(|i| format!("[{}]", (0..c).map(|j| format!("{:?}", f(i, j))).collect::<Vec<_>>().join(",")))
            .collect();
        format!("[{}]", body.join(","))
    };
    let text = format!(
        "name = \"wide\"\n[plant]\nad = {}\nbd = {}\n[[starts]]\nkind = \"states\"\nstates = {}\n[cost]\nstate = 1.0\ninput = 1.0\n[time]\nhorizon = 5000.0\nstep = 0.01\n",
        rows(nx, nx, &|i, j| if i == j { 0.5 } else { 0.0 }),
        rows(nx, nu, &|i, j| if i == j { 1.0 } else { 0.0 }),
        rows(1, nx, &|_, _| 1.0)
    );
    let value: toml::Value = toml::from_str(&text).unwrap();
    let s = Problem::from_value(value, "wide.toml", std::path::Path::new(".")).unwrap();
    let e = solve_open_loop(&s, OpenLoopMethod::Ddp, &OpenLoopOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("memory") && e.contains("time-varying gains") && e.contains("fewer grid points"),
        "{e}"
    );
    // The transcription's QP is refused the same way (and so is its relaxation start).
    let e = solve_open_loop(&s, OpenLoopMethod::Transcription, &OpenLoopOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("memory") && e.contains("transcription's QP"), "{e}");
    let relax = OpenLoopOptions {
        init: "relaxation".into(),
        ..OpenLoopOptions::default()
    };
    let e = solve_open_loop(&s, OpenLoopMethod::Shooting, &relax).unwrap_err().to_string();
    assert!(e.contains("transcription's QP"), "{e}");
}

/// The robustness study runs DDP's time-varying feedback on the same seeded
/// perturbations as the other two policies: with a zero disturbance it costs exactly
/// the DDP optimum (as the replayed open-loop input does), and under the IV-C force
/// disturbance its gains do better than the replay.
#[test]
fn robustness_study_runs_the_time_varying_feedback_on_the_same_trials() {
    use trajbench::robustness::{study, Perturbation};
    let s = problem("paper-openloop.toml").with_step(0.05).unwrap();
    let ol = s.open_loop(0).unwrap();
    let r = ddp(&ol, vec![0.0; ol.dim()], &DdpSettings::default()).unwrap();
    let tv = vec![r.policy.clone().unwrap()];
    let inputs = vec![r.inputs.data.clone()];
    let zero = ColMat::zeros(s.nu(), s.ny());
    let calm = study(
        &s,
        &zero,
        &inputs,
        &tv,
        &[0],
        Perturbation::Disturbance { amplitude: 0.0, hold: 1.0 },
        2,
        7,
    )
    .unwrap();
    assert_eq!((calm.feedback.len(), calm.open_loop.len(), calm.time_varying.len()), (2, 2, 2));
    for (o, t) in calm.open_loop.iter().zip(&calm.time_varying) {
        assert!(
            rel(t.cost, r.cost) < 1e-10 && rel(o.cost, r.cost) < 1e-10,
            "{} {} vs {}",
            t.cost,
            o.cost,
            r.cost
        );
    }
    let windy = study(
        &s,
        &zero,
        &inputs,
        &tv,
        &[0],
        Perturbation::Disturbance { amplitude: 0.1, hold: 1.0 },
        8,
        7,
    )
    .unwrap();
    let mean = |v: &[trajbench::robustness::Metrics]| v.iter().map(|m| m.cost).sum::<f64>() / v.len() as f64;
    assert!(
        mean(&windy.time_varying) < mean(&windy.open_loop),
        "{} vs {}",
        mean(&windy.time_varying),
        mean(&windy.open_loop)
    );
    // Without a time-varying policy the study runs the other two only.
    let two = study(
        &s,
        &zero,
        &inputs,
        &[],
        &[0],
        Perturbation::Disturbance { amplitude: 0.1, hold: 1.0 },
        8,
        7,
    )
    .unwrap();
    assert!(two.time_varying.is_empty());
    assert_eq!(
        two.open_loop.iter().map(|m| m.cost).collect::<Vec<_>>(),
        windy.open_loop.iter().map(|m| m.cost).collect::<Vec<_>>()
    );
}

/// On a strongly unstable plant (COMPleib AC11, open-loop growth e^54) DDP keeps its
/// forward pass's own trajectory instead of simulating its inputs again: from zero
/// inputs (J_0 = 2.3e47) it ends at the finite-horizon LQ optimum, the cost of the LQR
/// loop (`w = 0` in Riccati coordinates, simulated closed loop), and its policy
/// reproduces that cost closed loop, while the same inputs simulated open loop are
/// rounding noise (the row's `cost`, flagged by its rounding sensitivity).
#[test]
fn ddp_reaches_the_lq_optimum_where_its_inputs_alone_are_noise() {
    let s = problem("compleib/AC11.toml");
    let r = solve_open_loop(&s, OpenLoopMethod::Ddp, &OpenLoopOptions::default()).unwrap();
    let own = r.log.last().unwrap().1;
    let lqr = s.open_loop(0).unwrap().with_riccati_coordinates(s.riccati_coordinates().unwrap());
    let optimum = lqr.cost(&vec![0.0; lqr.dim()]);
    assert!(rel(own, optimum) < 1e-9, "DDP's own {own} against the LQ optimum {optimum}");
    let policy = r.policy.as_ref().unwrap();
    let (_, closed) = s.rollout().unwrap().run_time_varying(policy, &s.starts[0], None).unwrap();
    assert!(rel(closed.total, optimum) < 1e-9, "the policy's {} against {optimum}", closed.total);
    assert!(
        r.cost > 1e3 * optimum && r.rounding > 1.0,
        "open loop {} (rounding {:e})",
        r.cost,
        r.rounding
    );
}
