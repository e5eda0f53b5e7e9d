//! Nonlinear plants written in a problem file (`[dynamics]`): the formulas' plant equals
//! the hand-written one, its derivatives match central differences, its linearisation
//! is the LTI plant, bad sections are refused naming the file and the field, and the
//! commands (eval, synthesize, certify, sweep, openloop) run on it.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use trajbench::baseline::{ddp_through, lqr_gain, transcription_through, DdpSettings, Transcription, TranscriptionSettings};
use trajbench::linalg::ColMat;
use trajbench::model::{Dynamics, InvertedPendulum, Rk4};
use trajbench::objective::{gradient_check, hessian_check, Objective};
use trajbench::problem::Problem;

fn problem(name: &str) -> Problem {
    Problem::load(format!("{}/problems/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_trajbench"))
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

#[test]
fn the_formulas_are_the_hand_written_pendulum() {
    let (file, lti) = (problem("pendulum-nonlinear.toml"), problem("pendulum.toml"));
    // The linearisation the file computes is pendulum.toml's [plant], exactly.
    let (a, b) = (file.plant.continuous().unwrap(), lti.plant.continuous().unwrap());
    assert_eq!(a.a, b.a);
    assert_eq!(a.b, b.b);
    let own = file.dynamics_feedback(None).unwrap();
    let plant: Arc<dyn Dynamics> = Arc::new(Rk4::new(InvertedPendulum::new(9.81, 0.5, 1.0).unwrap(), lti.step, 1).unwrap());
    let theirs = lti.nonlinear_feedback(plant, None).unwrap();
    let k = lqr_gain(&lti).unwrap();
    for gain in [k.clone(), ColMat::from_fn(1, 2, |_, j| [3.0, 0.4][j]), ColMat::zeros(1, 2)] {
        let (x, y) = (own.breakdown(&gain).total, theirs.breakdown(&gain).total);
        assert!(relative(x, y) < 1e-12, "{x} against {y}");
    }
    // And not the linearisation's cost: the plant is really nonlinear.
    let linear = file.linearised().feedback(None).unwrap().breakdown(&k).total;
    assert!(relative(own.breakdown(&k).total, linear) > 1e-3);
}

#[test]
fn derivatives_through_the_cart_pole_and_the_quadrotor_match_central_differences() {
    for name in ["cart-pole.toml", "planar-quadrotor.toml"] {
        derivatives_match(&problem(name));
    }
}

fn derivatives_match(p: &Problem) {
    let fb = p.dynamics_feedback(None).unwrap();
    let k = lqr_gain(p).unwrap();
    let params = fb.params(&k);
    let c = gradient_check(&fb, &params, None, 1e-5);
    assert!(c.normwise < 1e-6, "{}: {c:?}", p.name);
    let v: Vec<f64> = (0..params.len()).map(|i| 1.0 - 0.3 * i as f64).collect();
    let e = hessian_check(&fb, &params, &v).unwrap();
    assert!(e < 1e-6, "{}: H v against central differences of the gradient: {e}", p.name);
    let ol = p.dynamics_open_loop(1).unwrap();
    let u: Vec<f64> = (0..ol.dim()).map(|i| 2.0 * (i as f64 / 17.0).sin()).collect();
    let picks: Vec<usize> = (0..ol.dim()).step_by(23).collect();
    let c = gradient_check(&ol, &u, Some(&picks), 1e-5);
    assert!(c.normwise < 1e-6, "{}: open loop: {c:?}", p.name);
    let w: Vec<f64> = (0..ol.dim()).map(|i| ((i * 7 % 11) as f64 - 5.0) / 5.0).collect();
    let e = hessian_check(&ol, &u, &w).unwrap();
    assert!(e < 1e-6, "{}: open loop H v: {e}", p.name);
    // In the linearisation's Riccati coordinates closed around the plant: the gradient in
    // w, the inputs of the parameters of some inputs, and no Hessian-vector products.
    let ol = p
        .dynamics_open_loop(1)
        .unwrap()
        .with_riccati_coordinates(p.riccati_coordinates().unwrap())
        .unwrap();
    let small: Vec<f64> = u.iter().map(|x| 0.1 * x).collect();
    let c = gradient_check(&ol, &small, Some(&picks), 1e-5);
    assert!(c.normwise < 1e-6, "{}: Riccati coordinates: {c:?}", p.name);
    let params = ol.params_of(&small).unwrap();
    let back = ol.inputs_of(&params);
    let worst = back.iter().zip(&small).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    // Not to round-off: the inverse map runs the loop closed by the linearisation's LQR
    // gains along a trajectory far from the equilibrium (the cart-pole's pole tilted
    // 0.6 rad), where it amplifies rounding errors (6e-10 of the parameters measured).
    let scale = params.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    assert!(
        worst < 1e-8 * scale,
        "{}: inputs of their parameters off by {worst:e} (parameters up to {scale:e})",
        p.name
    );
    let mut hv = vec![0.0; ol.dim()];
    let e = ol
        .hessian_product(&params, &w, &mut hv, trajbench::cost::Curvature::Exact)
        .unwrap_err()
        .to_string();
    assert!(e.contains("coordinates"), "{e}");
    // DDP and the transcription take the inputs themselves: such an objective is refused.
    let plant = p.nonlinear_plant("the test").unwrap();
    let ol = p
        .nonlinear_open_loop(plant.clone(), 1)
        .unwrap()
        .with_riccati_coordinates(p.riccati_coordinates().unwrap())
        .unwrap();
    let e = ddp_through(&ol, vec![0.0; ol.dim()], &DdpSettings::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("coordinates"), "{e}");
    let t = Transcription::through(p, 1, plant).unwrap();
    let e = transcription_through(&t, &ol, vec![0.0; ol.dim()], &TranscriptionSettings::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("coordinates"), "{e}");
}

/// The error of loading `text` as `bad.toml`.
fn refusal(text: &str) -> String {
    Problem::from_toml(text, "bad.toml", Path::new(".")).unwrap_err().to_string()
}

const TAIL: &str = r#"
[[starts]]
kind = "states"
states = [[0.1, 0.0]]

[cost]
state = 1.0
input = 1.0

[time]
horizon = 1.0
step = 0.1
"#;

fn with(dynamics: &str) -> String {
    format!("name = \"bad\"\n\n[dynamics]\n{dynamics}\n{TAIL}")
}

#[test]
fn bad_sections_are_refused_naming_the_file_and_the_field() {
    let ok = "states = [\"x\", \"v\"]\ninputs = [\"u\"]\nf = [\"v\", \"-k * sin(x) + u\"]\nparameters = { k = 2 }";
    Problem::from_toml(&with(ok), "ok.toml", Path::new(".")).unwrap();
    let cases = [
        (
            with(&ok.replace("-k * sin(x)", "-q * sin(x)")),
            "bad.toml: dynamics.f[1]: `q` in `-q * sin(x) + u` is not a state",
        ),
        (
            with(&ok.replace("f = [\"v\", ", "f = [")),
            "bad.toml: dynamics.f: expected one formula per state (2",
        ),
        (
            with(&ok.replace("sin(x)", "abs(x)")),
            "bad.toml: dynamics.f[1]: `-k * abs(x) + u` has no derivative in `x`",
        ),
        (
            with(&ok.replace("k = 2", "k = \"two\"")),
            "bad.toml: dynamics.parameters.k: expected a number",
        ),
        (
            with(&format!("{ok}\nx_e = [1.0, 0.0]")),
            "bad.toml: dynamics.x_e: (x_e, u_e) is not an equilibrium: expected f(x_e, u_e) = 0",
        ),
        (
            with(&format!("{ok}\nsubsteps = 0")),
            "bad.toml: dynamics.substeps: expected a whole number of RK4 substeps",
        ),
        (
            with(&format!("{ok}\nc = [[1.0]]")),
            "bad.toml: dynamics.c: expected ny rows of 2 numbers",
        ),
        (with(&format!("{ok}\nstiffness = 1")), "unknown field `stiffness`"),
        (
            with(&ok.replace("\"u\"]\nf", "\"sin\"]\nf")),
            "bad.toml: dynamics.inputs[0]: `sin` is an operator or constant",
        ),
        (
            with(ok).replace("horizon = 1.0", "horizon = \"infinite\""),
            "bad.toml: time.horizon: J_inf is defined for linear plants",
        ),
        (
            with(ok).replace("[dynamics]", "[plant]\na = [[0.0]]\nb = [[1.0]]\n\n[dynamics]"),
            "bad.toml: dynamics: a [dynamics] plant comes alone",
        ),
    ];
    for (text, expected) in cases {
        let e = refusal(&text);
        assert!(e.contains(expected), "expected `{expected}` in: {e}");
        assert!(!e.contains('\n'), "one line: {e}");
    }
    // The equilibrium where f vanishes is accepted, and the linearisation is taken there.
    let shifted = with(&format!("{ok}\nx_e = [3.141592653589793, 0.0]"));
    let p = Problem::from_toml(&shifted, "ok.toml", Path::new(".")).unwrap();
    let a = &p.plant.continuous().unwrap().a;
    assert!((a[(1, 0)] - 2.0).abs() < 1e-12, "d(-2 sin x)/dx at pi is +2: {a}");
    // The LTI objectives are refused on a nonlinear plant, saying what runs on it.
    let e = p.feedback(None).unwrap_err().to_string();
    assert!(
        e.starts_with("ok.toml: dynamics: the LTI feedback objective is for linear plants"),
        "{e}"
    );
    assert!(p.open_loop(0).is_err() && p.infinite_horizon(None).is_err() && p.dense_feedback(None).is_err());
    // A formula is part of the problem's identity (sweep folders, caches).
    let other = Problem::from_toml(&with(&ok.replace("k = 2", "k = 2.5")), "ok.toml", Path::new(".")).unwrap();
    let same = Problem::from_toml(&with(ok), "ok.toml", Path::new(".")).unwrap();
    assert_ne!(other.fingerprint(), same.fingerprint());
    assert_ne!(same.fingerprint(), same.linearised().fingerprint());
}

fn run(args: &[&str]) -> (bool, String, String) {
    let o = bin().args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

#[test]
fn the_commands_run_on_a_nonlinear_plant() {
    let dir = std::env::temp_dir().join(format!("trajbench-dynamics-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = |name: &str| dir.join(name).display().to_string();
    let file = "problems/pendulum-nonlinear.toml";
    // newton-tr from the linearisation's LQR gain, certified: the minimum of the
    // hand-written pendulum's example (J = 27.152143, two positive eigenvalues).
    let (ok, stdout, stderr) = run(&[
        "synthesize",
        file,
        "--method",
        "newton-tr",
        "--init",
        "lqr",
        "--certify",
        "--tol",
        "1e-12",
        "--gradient-tol",
        "1e-9",
        "--out",
        &out("newton"),
        "--format",
        "json",
    ]);
    assert!(ok, "{stderr}");
    let s = json(&stdout);
    let j = s["J"].as_f64().unwrap();
    assert!(relative(j, 27.152142540604) < 1e-9, "{j}");
    assert_eq!(s["certificate"]["verdict"], "local minimum");
    // From the gain fitted to the linearisation's relaxation: the same minimum.
    let (ok, stdout, stderr) = run(&[
        "synthesize",
        file,
        "--method",
        "newton-tr",
        "--init",
        "relaxation",
        "--tol",
        "1e-12",
        "--gradient-tol",
        "1e-9",
        "--out",
        &out("relaxation"),
        "--format",
        "json",
    ]);
    assert!(ok, "{stderr}");
    assert!(relative(json(&stdout)["J"].as_f64().unwrap(), j) < 1e-9, "{stdout}");
    let gain = dir.join("newton/gain.csv").display().to_string();
    // eval of that gain: the same J through the plant, and its linearisation's beside it.
    let (ok, stdout, stderr) = run(&["eval", file, "--gain", &gain, "--format", "json"]);
    assert!(ok, "{stderr}");
    let e = json(&stdout);
    assert!(relative(e["J"].as_f64().unwrap(), j) < 1e-12);
    assert!(relative(e["J_linearised"].as_f64().unwrap(), j) > 1e-4);
    // The gradient away from the minimum (the file's zero gain: the pendulum falls).
    let (ok, stdout, stderr) = run(&["eval", file, "--format", "json", "--gradient-check"]);
    assert!(ok, "{stderr}");
    let c = json(&stdout)["gradient_check"]["normwise"].as_f64().unwrap();
    assert!(c < 1e-6, "{c}");
    let (ok, stdout, stderr) = run(&["certify", file, "--gain", &gain, "--format", "json"]);
    assert!(ok, "{stderr}");
    assert_eq!(json(&stdout)["verdict"], "local minimum");
    // Open loop from start 2: DDP proper, iLQR and the transcription reach one optimum.
    let mut costs = Vec::new();
    for (name, extra) in [
        ("ddp", &["--method", "ddp", "--hessian", "exact"][..]),
        ("ilqr", &["--method", "ddp"]),
        ("sqp", &["--method", "transcription"]),
    ] {
        let mut args = vec!["openloop", file, "--start", "2", "--format", "json", "--out"];
        let o = out(name);
        args.push(&o);
        args.extend_from_slice(extra);
        let (ok, stdout, stderr) = run(&args);
        assert!(ok, "{name}: {stderr}");
        costs.push(json(&stdout)["J"].as_f64().unwrap());
    }
    assert!(costs.iter().all(|c| relative(*c, costs[0]) < 1e-8), "{costs:?}");
    // A static gain cannot beat the optimised inputs of its own start.
    let (ok, stdout, _) = run(&["eval", file, "--gain", &gain, "--start", "2", "--format", "json"]);
    assert!(ok && json(&stdout)["J"].as_f64().unwrap() > costs[0]);
    // A sweep designs and certifies each start through the plant.
    let (ok, _, stderr) = run(&["sweep", file, "--methods", "newton-tr", "--out", &out("sweep")]);
    assert!(ok, "{stderr}");
    let runs = std::fs::read_to_string(dir.join("sweep/runs.csv")).unwrap();
    assert_eq!(runs.lines().count(), 5, "{runs}");
    assert!(runs.lines().skip(1).all(|l| l.contains("local minimum")), "{runs}");
    // The cart-pole of the README, from its linearisation's LQR gain.
    let (ok, stdout, stderr) = run(&[
        "synthesize",
        "problems/cart-pole.toml",
        "--method",
        "bfgs",
        "--init",
        "lqr",
        "--certify",
        "--rule",
        "stationary",
        "--tol",
        "1e-9",
        "--out",
        &out("cart"),
        "--format",
        "json",
    ]);
    assert!(ok, "{stderr}");
    let s = json(&stdout);
    assert!(relative(s["J"].as_f64().unwrap(), 4.2047602) < 1e-7, "{}", s["J"]);
    assert_eq!(s["certificate"]["verdict"], "local minimum");
    // The comparison through the plant: the open loop below every static gain, DDP's
    // time-varying feedback at the open loop's optimum; the warm starts (the LQR gain,
    // the relaxation's inputs and fitted gain) are the linearisation's.
    let (ok, _, stderr) = run(&[
        "compare",
        file,
        "--start",
        "2",
        "--methods",
        "bfgs",
        "--trials",
        "5",
        "--out",
        &out("compare"),
    ]);
    assert!(ok, "{stderr}");
    let md = std::fs::read_to_string(dir.join("compare/compare.md")).unwrap();
    let mut rows = csv::Reader::from_path(dir.join("compare/compare.csv")).unwrap();
    let head = rows.headers().unwrap().clone();
    let (k, c) = (
        head.iter().position(|h| h == "kind").unwrap(),
        head.iter().position(|h| h == "J").unwrap(),
    );
    let (m, i) = (
        head.iter().position(|h| h == "method").unwrap(),
        head.iter().position(|h| h == "init").unwrap(),
    );
    let rows: Vec<(String, String, f64)> = rows
        .records()
        .map(|r| r.unwrap())
        .map(|r| (r[k].to_string(), format!("{} from {}", &r[m], &r[i]), r[c].parse().unwrap()))
        .collect();
    let of = |kind: &str| -> Vec<f64> { rows.iter().filter(|r| r.0 == kind).map(|r| r.2).collect() };
    let named = |kind: &str, run: &str| rows.iter().find(|r| r.0 == kind && r.1 == run).map(|r| r.2);
    let (feedback, open, varying) = (of("feedback"), of("open loop"), of("time-varying feedback"));
    assert_eq!((feedback.len(), open.len(), varying.len()), (3, 6, 1), "{rows:?}");
    let best = open.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(relative(best, costs[0]) < 1e-8 && feedback.iter().all(|j| *j > best), "{rows:?}");
    assert!(relative(varying[0], costs[0]) < 1e-8, "{rows:?}");
    // From the relaxation: DDP to the open loop's optimum, bfgs to the LQR start's gain.
    assert!(
        relative(named("open loop", "ddp from relaxation").unwrap(), costs[0]) < 1e-8,
        "{rows:?}"
    );
    let (from_lqr, from_relaxation) = (
        named("feedback", "bfgs from lqr").unwrap(),
        named("feedback", "bfgs from relaxation").unwrap(),
    );
    assert!(relative(from_relaxation, from_lqr) < 1e-6, "{rows:?}");
    assert!(!md.contains("Not run"), "{md}");
    // The robustness lines run through the plant (its parameters perturbed, or an input
    // disturbance): disturbed, the open loop played blindly does far worse than feedback.
    let mut lines = csv::Reader::from_path(dir.join("compare/robustness.csv")).unwrap();
    let head = lines.headers().unwrap().clone();
    let at = |name: &str| head.iter().position(|h| h == name).unwrap();
    let (which, policy, mean) = (at("perturbation"), at("policy"), at("mean_J"));
    let lines: Vec<csv::StringRecord> = lines.records().map(|r| r.unwrap()).collect();
    assert_eq!(lines.len(), 9, "{lines:?}");
    assert!(
        lines.iter().any(|l| l[which].starts_with("parameters of the formulas")),
        "{lines:?}"
    );
    let disturbed = |p: &str| -> f64 {
        let l = lines
            .iter()
            .find(|l| l[which].starts_with("input disturbance") && &l[policy] == p)
            .unwrap();
        l[mean].parse().unwrap()
    };
    assert!(disturbed("open loop") > 2.0 * disturbed("feedback"), "{lines:?}");
    // What runs only on linear plants says so.
    let (_, stdout, stderr) = run(&["benchmark", file, "--out", &out("benchmark")]);
    assert!(
        format!("{stdout}{stderr}").contains("dynamics: J_inf is for linear plants"),
        "{stdout} {stderr}"
    );
    // The Riccati coordinates run on such a plant (closed around it), but the products of
    // newton-tr stay in the inputs, as for a linear plant.
    let (ok, _, stderr) = run(&[
        "openloop",
        file,
        "--method",
        "shooting",
        "--coordinates",
        "riccati",
        "--solver",
        "newton-tr",
        "--out",
        &out("r"),
    ]);
    assert!(!ok && stderr.contains("--coordinates") && stderr.contains("inputs"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The planar quadrotor of the README: bfgs and newton-tr from its linearisation's LQR
/// gain reach one certified local minimum; the comparison, its single shooting in the
/// linearisation's Riccati coordinates (in the inputs it crawls on this unstable plant),
/// where every open-loop run agrees and DDP's time-varying feedback costs their optimum.
#[test]
fn the_quadrotor_designs_and_compares_through_its_formulas() {
    let file = "problems/planar-quadrotor.toml";
    let dir = std::env::temp_dir().join(format!("trajbench-quadrotor-{}", std::process::id()));
    let out = |name: &str| dir.join(name).display().to_string();
    let mut costs = Vec::new();
    for method in ["bfgs", "newton-tr"] {
        let o = out(method);
        let args = [
            "synthesize",
            file,
            "--method",
            method,
            "--init",
            "lqr",
            "--certify",
            "--rule",
            "stationary",
            "--tol",
            "1e-9",
            "--out",
            &o,
            "--format",
            "json",
        ];
        let r = bin().args(args).output().unwrap();
        assert!(r.status.success(), "{method}: {}", String::from_utf8_lossy(&r.stderr));
        let s: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
        assert_eq!(s["certificate"]["verdict"], "local minimum", "{method}");
        costs.push(s["J"].as_f64().unwrap());
    }
    assert!(relative(costs[0], costs[1]) < 1e-9, "{costs:?}");
    // Single shooting in the linearisation's Riccati coordinates, closed around the plant,
    // reaches the transcription's optimum (in the inputs it crawls: the README's 69 s).
    let mut open = Vec::new();
    for (name, extra) in [
        ("riccati", &["--method", "shooting", "--coordinates", "riccati"][..]),
        ("sqp", &["--method", "transcription"]),
    ] {
        let o = out(name);
        let mut args = vec!["openloop", file, "--start", "2", "--format", "json", "--out", &o];
        args.extend_from_slice(extra);
        let r = bin().args(&args).output().unwrap();
        assert!(r.status.success(), "{name}: {}", String::from_utf8_lossy(&r.stderr));
        let s: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
        open.push(s["J"].as_f64().unwrap());
    }
    assert!(relative(open[0], open[1]) < 1e-8, "{open:?}");
    let o = out("compare");
    let args = [
        "compare",
        file,
        "--start",
        "2",
        "--methods",
        "bfgs",
        "--shooting-coordinates",
        "riccati",
        "--max-iter",
        "300",
        "--trials",
        "0",
        "--out",
        &o,
    ];
    let r = bin().args(args).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let mut rows = csv::Reader::from_path(dir.join("compare/compare.csv")).unwrap();
    let head = rows.headers().unwrap().clone();
    let at = |name: &str| head.iter().position(|h| h == name).unwrap();
    let (kind, method, cost) = (at("kind"), at("method"), at("J"));
    let rows: Vec<csv::StringRecord> = rows.records().map(|r| r.unwrap()).collect();
    let open: Vec<f64> = rows
        .iter()
        .filter(|r| &r[kind] == "open loop")
        .map(|r| r[cost].parse().unwrap())
        .collect();
    let shooting = rows.iter().filter(|r| &r[kind] == "open loop" && &r[method] == "shooting").count();
    assert!(open.len() == 6 && shooting == 2, "{rows:?}");
    assert!(open.iter().all(|j| relative(*j, open[0]) < 1e-8), "{open:?}");
    let varying: Vec<f64> = rows
        .iter()
        .filter(|r| &r[kind] == "time-varying feedback")
        .map(|r| r[cost].parse().unwrap())
        .collect();
    assert!(varying.len() == 1 && relative(varying[0], open[0]) < 1e-8, "{varying:?}");
    // The time-varying feedback is the DDP policy of lowest closed-loop cost, the first
    // (from zero) of those equal to 1e-9; here, where the open loop's rounding is small,
    // the DDP rows' costs stand for their policies'.
    let init = at("init");
    let ddp: Vec<&csv::StringRecord> = rows.iter().filter(|r| &r[kind] == "open loop" && &r[method] == "ddp").collect();
    let j = |r: &csv::StringRecord| r[cost].parse::<f64>().unwrap();
    let lowest = ddp.iter().map(|r| j(r)).fold(f64::INFINITY, f64::min);
    let first = ddp.iter().find(|r| j(r) <= lowest + 1e-9 * lowest).unwrap();
    let tv = rows.iter().find(|r| &r[kind] == "time-varying feedback").unwrap();
    assert_eq!(&tv[init], &first[init], "{rows:?}");
    assert!(relative(j(tv), lowest) < 1e-9, "{rows:?}");
    let md = std::fs::read_to_string(dir.join("compare/compare.md")).unwrap();
    assert!(
        md.contains("over 50 iterations, in the Riccati coordinates of the LQ part)"),
        "{md}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Single shooting stops on the stationary rule, not on one small step: on the
/// pendulum's start 0 the one-step rule (`--rule rel --tol 1e-10`, the default before)
/// stops 20 % above the optimum DDP reaches; the default reaches it. A bad rule is
/// refused naming the flag.
#[test]
fn shooting_stops_at_the_optimum_not_at_one_small_step() {
    let file = "problems/pendulum-nonlinear.toml";
    let dir = std::env::temp_dir().join(format!("trajbench-shooting-rule-{}", std::process::id()));
    let open = |name: &str, extra: &[&str]| {
        let o = dir.join(name).display().to_string();
        let mut args = vec!["openloop", file, "--start", "0", "--format", "json", "--out", &o];
        args.extend_from_slice(extra);
        let (ok, out, err) = run(&args);
        assert!(ok, "{name}: {err}");
        json(&out)
    };
    let ddp = open("ddp", &["--method", "ddp"])["J"].as_f64().unwrap();
    let stationary = open("stationary", &["--method", "shooting"]);
    assert!(
        relative(stationary["J"].as_f64().unwrap(), ddp) < 1e-8,
        "{stationary} against {ddp}"
    );
    let t = stationary["termination"].as_str().unwrap();
    assert!(t == "no_progress" || t == "relative_gradient", "{t}");
    let one_step = open("rel", &["--method", "shooting", "--rule", "rel", "--tol", "1e-10"]);
    assert_eq!(one_step["termination"], "cost_change");
    assert!(one_step["J"].as_f64().unwrap() > 1.1 * ddp, "{one_step} against {ddp}");
    let (ok, _, err) = run(&["openloop", file, "--method", "shooting", "--rule", "often"]);
    assert!(!ok && err.contains("--rule") && err.contains("`often`"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `Problem::gain_objective` is the problem's own plant: the formulas for a
/// `[dynamics]` file, the LTI kernels otherwise; its held-out cost is the cost of an
/// objective built on those starts.
#[test]
fn the_gain_objective_is_the_problems_own_plant() {
    let (file, lti) = (problem("pendulum-nonlinear.toml"), problem("pendulum.toml"));
    let k = lqr_gain(&lti).unwrap();
    let own = file.gain_objective(None).unwrap();
    assert_eq!(own.breakdown(&k).total, file.dynamics_feedback(None).unwrap().breakdown(&k).total);
    assert_eq!(
        lti.gain_objective(None).unwrap().breakdown(&k).total,
        lti.feedback(None).unwrap().breakdown(&k).total
    );
    assert_eq!(own.part_names(), file.dynamics_feedback(None).unwrap().rollout().costs.names());
    // The second start alone, as held-out starts of the objective over the first.
    let first = file.gain_objective(Some(0)).unwrap();
    let held = first.breakdown_on(&k, &file.starts[1..2]).unwrap();
    assert_eq!(held.total, file.gain_objective(Some(1)).unwrap().breakdown(&k).total);
    let e = first.breakdown_on(&k, &[vec![0.0; 3]]).unwrap_err().to_string();
    assert!(e.contains("start state") && e.contains("2 entries"), "{e}");
    // A design's rounding figure is its objective's, through the plant and through the
    // kernels alike, and small where the loop is stable.
    let st = trajbench::solvers::Settings::new(trajbench::solvers::StopRule::Rel, 1e-9)
        .unwrap()
        .with_max_iter(30)
        .unwrap();
    for s in [&file, &lti] {
        let d = trajbench::synthesis::design(
            s,
            trajbench::solvers::Method::Bfgs,
            trajbench::synthesis::Starts::All,
            Some(&k),
            &st,
            &mut |_| {},
        )
        .unwrap();
        let again = s.gain_objective(None).unwrap().rounding_sensitivity(&d.gain).unwrap();
        assert_eq!(d.rounding.to_bits(), again.to_bits(), "{}", s.name);
        assert!(d.rounding < 1e-13, "{}: {:e}", s.name, d.rounding);
    }
}
