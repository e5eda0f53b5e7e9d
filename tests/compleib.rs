//! The COMPleib importer and benchmark: importing the library's JSON exports, refusing
//! the examples whose H2 problem is not defined, the bundled problem files being what
//! the importer writes, the LQR bound against SciPy's Riccati solver, and one system
//! designed end to end.

use std::path::{Path, PathBuf};
use trajbench::linalg::ColMat;
use trajbench::objective::Objective;
use trajbench::problem::compleib::{Example, DEFAULT_HORIZON, DEFAULT_STEP};
use trajbench::problem::{Plant, Problem};
use trajbench::studies::{benchmark_problem, lqr_bound, BenchmarkSettings};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fixture(name: &str) -> Example {
    Example::load(&root().join(format!("tests/data/compleib/{name}.json"))).unwrap()
}

fn close(a: &ColMat, b: &ColMat) -> bool {
    (a.rows, a.cols) == (b.rows, b.cols) && a.data.iter().zip(&b.data).all(|(x, y)| (x - y).abs() <= 1e-14 * (1.0 + y.abs()))
}

fn product(a: &ColMat, b: &ColMat) -> ColMat {
    let mut out = ColMat::zeros(a.cols, b.cols);
    trajbench::linalg::gemm(out.view_mut(), false, a.view().transpose(), b.view(), 1.0);
    out
}

#[test]
fn an_imported_example_is_the_h2_problem() {
    let e = fixture("AC15");
    let (text, files) = e.problem_file(DEFAULT_HORIZON, DEFAULT_STEP).unwrap();
    assert!(files.is_empty(), "a small system is written inline");
    let p = Problem::from_toml(&text, "AC15.toml", Path::new(".")).unwrap();
    assert_eq!(p.gain_shape(), (2, 3));
    let c = p.plant.continuous().unwrap();
    assert!(close(&ColMat::from_nalgebra(&c.a), &e.a) && close(&ColMat::from_nalgebra(&c.b), &e.b));
    assert!(close(p.output.as_ref().unwrap(), &e.c));
    assert!(close(&p.weights.state.to_dense(), &product(&e.c1, &e.c1)), "Q = C1'C1");
    assert!(close(&p.weights.input.to_dense(), &product(&e.d12, &e.d12)), "R = D12'D12");
    let n = product(&e.c1, &e.d12);
    match &p.weights.cross {
        Some(pn) => assert!(close(pn, &n), "N = C1'D12"),
        None => assert_eq!(n.max_abs(), 0.0),
    }
    assert!(p.weights.terminal.is_zero(), "S = 0");
    // starts: the columns of B1 (x_e = 0)
    assert_eq!(p.starts.len(), e.b1.cols);
    for (j, x0) in p.starts.iter().enumerate() {
        assert!(x0.iter().enumerate().all(|(i, v)| *v == e.b1.get(i, j)));
    }
}

#[test]
fn examples_without_an_h2_problem_are_refused_with_the_reason() {
    assert!(fixture("NN10").ineligible().unwrap().contains("D12'D12 is singular"));
    assert!(fixture("HE6").ineligible().unwrap().contains("D11 != 0"));
    assert!(fixture("AC15").ineligible().is_none());
    let dir = std::env::temp_dir().join(format!("trajbench-import-{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_trajbench"))
        .args(["import", "compleib"])
        .arg(root().join("tests/data/compleib/NN10.json"))
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("NN10") && err.contains("singular"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The bundled files are what the importer writes today (so the folder can be
/// regenerated and a change to the importer shows up here).
#[test]
fn bundled_problem_files_are_the_importers_output() {
    for name in ["AC15", "AC5", "HE6", "NN10"] {
        let e = fixture(name);
        let bundled = std::fs::read_to_string(root().join(format!("problems/compleib/{name}.toml")));
        match e.ineligible() {
            None => assert_eq!(bundled.unwrap(), e.problem_file(DEFAULT_HORIZON, DEFAULT_STEP).unwrap().0, "{name}"),
            Some(_) => assert!(bundled.is_err(), "{name} must not be bundled"),
        }
    }
    let index = std::fs::read_to_string(root().join("problems/compleib/index.csv")).unwrap();
    assert_eq!(index.lines().count(), 82, "81 examples and the header");
    assert_eq!(index.lines().filter(|l| l.contains(",true,")).count(), 48);
}

/// The LQR bound of bundled problems against `tests/reference/lti_reference.py`
/// (SciPy's `solve_continuous_are`), to 1e-9.
#[test]
fn lqr_bounds_equal_scipys() {
    let want: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("tests/data/compleib/bounds.json")).unwrap()).unwrap();
    for (name, v) in want.as_object().unwrap() {
        let p = Problem::load(root().join(format!("problems/compleib/{name}.toml"))).unwrap();
        let got = lqr_bound(&p).unwrap();
        let w = v.as_f64().unwrap();
        assert!(((got - w) / w).abs() < 1e-9, "{name}: {got:e} vs SciPy {w:e}");
    }
}

#[test]
fn one_system_designed_end_to_end_respects_its_bound() {
    let p = Problem::load(root().join("problems/compleib/AC15.toml")).unwrap();
    let row = benchmark_problem(&p, &BenchmarkSettings::standard().unwrap());
    assert!(row.error.is_empty(), "{}", row.error);
    let (fin, inf) = (row.finite.as_ref().unwrap(), row.infinite.as_ref().unwrap());
    assert!(fin.cost.is_finite() && inf.cost.is_finite());
    let bound = row.lqr_bound.unwrap();
    assert!(row.respects_bound() && inf.cost >= bound, "J_inf {} vs bound {bound}", inf.cost);
    // AC15's static output feedback comes within a few per cent of full-state LQR.
    assert!(row.ratio().unwrap() < 1.1, "{:?}", row.ratio());
    // The J_inf phase ends on the stationary rule, and its certificate finds the
    // design stationary: a local minimum (under the relative rule 1e-10 it stopped after
    // 22 iterations, `not stationary`).
    assert_eq!(row.verdict, "local minimum");
    assert!(
        ["relative_gradient", "no_progress"].contains(&inf.termination.as_str()),
        "{}",
        inf.termination
    );
}

/// The J_inf phase's stationary rule goes on where the relative rule stopped: on AC18
/// (10 states) J_inf falls from 182.49 (relative rule, `not stationary`) to 129.08, a
/// certified local minimum; on J itself (`--scale linear`) the finite phase from K = 0
/// ends where it did before the scale existed.
#[test]
fn the_infinite_phase_ends_at_a_stationary_point() {
    let p = Problem::load(root().join("problems/compleib/AC18.toml")).unwrap();
    let row = benchmark_problem(&p, &BenchmarkSettings::standard().unwrap());
    let inf = row.infinite.as_ref().unwrap();
    assert!(inf.cost < 129.1 && inf.cost >= row.lqr_bound.unwrap(), "{}", inf.cost);
    assert_eq!(row.verdict, "local minimum");
    let linear = BenchmarkSettings::standard()
        .unwrap()
        .with_scale(trajbench::solvers::CostScale::Linear);
    let ac11 = Problem::load(root().join("problems/compleib/AC11.toml")).unwrap();
    let (on_log, on_j) = (
        benchmark_problem(&ac11, &BenchmarkSettings::standard().unwrap()),
        benchmark_problem(&ac11, &linear),
    );
    let (jl, jj) = (on_log.finite.unwrap().cost, on_j.finite.unwrap().cost);
    assert!(jl < 3.01 && jj > 27.0, "J_h on ln J {jl}, on J {jj}");
}

/// The J_inf phase runs from every stabilising start and keeps the lowest end: on
/// AC11 the finite design's gain starts lowest (and runs first) but ends at a local
/// minimum 1.1 % above the one the LQR fit reaches; on AC15 all three starts reach one
/// minimum and the first is kept.
#[test]
fn the_infinite_phase_keeps_the_lowest_of_every_stabilising_start() {
    let b = BenchmarkSettings::standard().unwrap();
    let ac11 = benchmark_problem(&Problem::load(root().join("problems/compleib/AC11.toml")).unwrap(), &b);
    let tries: Vec<&str> = ac11.infinite_tries.iter().map(|(s, _)| s.as_str()).collect();
    assert_eq!(tries, ["finite design", "LQR fit"], "{:?}", ac11.infinite_tries);
    let (first, fit) = (ac11.infinite_tries[0].1, ac11.infinite_tries[1].1);
    assert!(fit < first * (1.0 - 0.01), "{first} {fit}");
    assert_eq!(ac11.infinite_start, "LQR fit");
    assert_eq!(ac11.infinite.as_ref().unwrap().cost, fit);
    let ac15 = benchmark_problem(&Problem::load(root().join("problems/compleib/AC15.toml")).unwrap(), &b);
    assert_eq!(ac15.infinite_tries.len(), 3, "{:?}", ac15.infinite_tries);
    let lowest = ac15.infinite_tries.iter().map(|t| t.1).fold(f64::INFINITY, f64::min);
    let kept = ac15.infinite.as_ref().unwrap().cost;
    assert!(
        kept <= lowest * (1.0 + trajbench::studies::BETTER_START),
        "{:?}",
        ac15.infinite_tries
    );
    assert_eq!(ac15.infinite_start, ac15.infinite_tries[0].0);
}

/// AC2's J_inf design ends with the eigenvalue 0 of a state that neither feeds back nor
/// costs left in place (abscissa -2.2e-22): the row says its closed loop is on the
/// stability boundary, and its verdict is no local minimum; AC15's is not marginal.
#[test]
fn a_closed_loop_on_the_stability_boundary_is_marked() {
    let b = BenchmarkSettings::standard().unwrap();
    let ac2 = benchmark_problem(&Problem::load(root().join("problems/compleib/AC2.toml")).unwrap(), &b);
    assert!(ac2.infinite.is_some() && ac2.marginal, "{ac2:?}");
    assert!(
        ac2.reached_abscissa < 0.0 && ac2.reached_abscissa > -1e-15,
        "{}",
        ac2.reached_abscissa
    );
    assert_ne!(ac2.verdict, "local minimum");
    let ac15 = benchmark_problem(&Problem::load(root().join("problems/compleib/AC15.toml")).unwrap(), &b);
    assert!(ac15.infinite.is_some() && !ac15.marginal, "{ac15:?}");
}

/// A design at the LQR bound is a global minimum, whatever its gradient's size relative
/// to a first gradient of round-off: AC16's C is invertible, so the LQR fit `K_lqr C^-1`
/// is the full-state optimum. The benchmark starts its J_inf phase there, ends at the
/// bound and says `global minimum`; certified against its own gradient (a run that
/// starts at the optimum: relative gradient 1 against the first), the fit is a local
/// minimum, as the relative gradient is taken against `|J| / max(1, |K|)` too.
#[test]
fn a_design_at_the_lqr_bound_is_a_global_minimum() {
    use trajbench::studies::certificate::{certify_infinite, Hessian, Verdict, GRADIENT_TOLERANCE};
    let p = Problem::load(root().join("problems/compleib/AC16.toml")).unwrap();
    let row = benchmark_problem(&p, &BenchmarkSettings::standard().unwrap());
    assert_eq!((row.infinite_start.as_str(), row.verdict.as_str()), ("LQR fit", "global minimum"));
    assert!(row.at_bound() && row.respects_bound(), "{row:?}");
    let Plant::Continuous(c) = &p.plant else {
        panic!("AC16 is continuous")
    };
    let w = &p.weights;
    let (q, r) = (w.state.to_dense().to_nalgebra(), w.input.to_dense().to_nalgebra());
    let n = w.cross.as_ref().map(ColMat::to_nalgebra);
    let (_, k) = trajbench::model::care(&c.a, &c.b, &q, &r, n.as_ref()).unwrap();
    let cinv = p.output.as_ref().unwrap().to_nalgebra().try_inverse().unwrap();
    let fit = ColMat::from_nalgebra(&(k * cinv));
    let ih = p.infinite_horizon(None).unwrap();
    let x = ih.params(&fit);
    let mut g = vec![0.0; x.len()];
    let j = ih.cost_and_gradient(&x, &mut g);
    let g0 = g.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(g0 < 1e-10 * j, "the fit's gradient {g0:e} at J_inf {j}");
    let stop = trajbench::solvers::StopToken::new();
    let cert = certify_infinite(&p, &ih, &fit, Some(g0), GRADIENT_TOLERANCE, Hessian::Always, &stop).unwrap();
    assert_eq!(cert.verdict, Verdict::LocalMinimum, "{cert:?}");
    assert!(cert.relative_gradient < 1e-10 && cert.lambda_min > 0.0, "{cert:?}");
    // A gain away from the bound is not a global minimum (the row's test).
    let mut away = row.clone();
    away.infinite.as_mut().unwrap().cost *= 1.0 + 1e-8;
    assert!(!away.at_bound());
}

/// The benchmark writes each design's gain where `--gain` reads it: `eval` of the J_h
/// and J_inf gains gives the row's J_h and J_inf to the last digit; `--merge` of two
/// shards carries their gains over, and a system whose new row has no J_inf design loses
/// the stale file of the earlier run, in its folder and in a merge.
#[test]
fn the_benchmark_writes_the_gains_it_designed_and_merge_keeps_them() {
    use std::process::Command;
    let dir = std::env::temp_dir().join(format!("trajbench-bench-gains-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bin = env!("CARGO_BIN_EXE_trajbench");
    let run = |args: &[&str]| {
        let o = Command::new(bin).args(args).current_dir(root()).output().unwrap();
        assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let out = |name: &str| dir.join(name).display().to_string();
    let systems = ["problems/compleib/AC15.toml", "problems/compleib/HE1.toml"];
    for shard in ["0/2", "1/2"] {
        let folder = out(&format!("shard{}", &shard[..1]));
        run(&["benchmark", systems[0], systems[1], "--shard", shard, "--out", &folder]);
    }
    run(&["benchmark", "--merge", &out("shard0"), &out("shard1"), "--out", &out("merged")]);
    let rows = trajbench::report::read_benchmark_csv(&std::fs::read_to_string(dir.join("merged/benchmark.csv")).unwrap());
    assert_eq!(rows.len(), 2);
    for (r, shard) in rows.iter().zip(["shard0", "shard1"]) {
        for (file, expected, key) in [("jh", r.j_h, "J"), ("jinf", r.j_inf, "J_inf")] {
            let merged = dir.join(format!("merged/gains/{}-{file}.csv", r.name));
            let from = dir.join(format!("{shard}/gains/{}-{file}.csv", r.name));
            assert_eq!(
                std::fs::read(&merged).unwrap(),
                std::fs::read(&from).unwrap(),
                "{}",
                merged.display()
            );
            let mut args = vec!["eval", systems[if r.name == "AC15" { 0 } else { 1 }], "--format", "json"];
            let gain = merged.display().to_string();
            args.extend(["--gain", &gain]);
            if file == "jinf" {
                args.push("--infinite");
            }
            let v: serde_json::Value = serde_json::from_str(&run(&args)).unwrap();
            let got = v[key].as_f64().unwrap();
            assert_eq!(Some(got), expected, "{}: {file}", r.name);
        }
    }
    // A stale J_inf gain goes when the system's new row has no J_inf design, in a run
    // and in a merge from a shard that has none.
    let p = Problem::load(root().join(systems[0])).unwrap();
    let mut row = benchmark_problem(&p, &BenchmarkSettings::standard().unwrap());
    row.infinite_gain = None;
    trajbench::report::write_benchmark_gains(&dir.join("shard0"), &row).unwrap();
    assert!(!dir.join("shard0/gains/AC15-jinf.csv").exists() && dir.join("shard0/gains/AC15-jh.csv").exists());
    assert!(dir.join("merged/gains/AC15-jinf.csv").exists());
    run(&["benchmark", "--merge", &out("shard0"), &out("shard1"), "--out", &out("merged")]);
    assert!(!dir.join("merged/gains/AC15-jinf.csv").exists() && dir.join("merged/gains/AC15-jh.csv").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Ctrl-C ends a benchmark run: the system in flight is written as interrupted, the
/// exit status is 2, and `--resume` keeps only the systems that ran to their end.
#[test]
fn an_interrupted_benchmark_is_resumed_without_its_cut_rows() {
    use std::process::{Command, Stdio};
    let out = std::env::temp_dir().join(format!("trajbench-bench-int-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let system = |n: &str| root().join(format!("problems/compleib/{n}.toml")).display().to_string();
    let small = ["AC15", "HE1", "DIS1"].map(system);
    // IH's designs take about 17 s on 2 cores, the three others milliseconds.
    let child = Command::new(env!("CARGO_BIN_EXE_trajbench"))
        .arg("benchmark")
        .args(&small)
        .arg(system("IH"))
        .args(["--out", &out.display().to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let csv = out.join("benchmark.csv");
    let rows = || std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count());
    let t0 = std::time::Instant::now();
    while rows() < 4 {
        assert!(t0.elapsed().as_secs() < 60, "the small systems took over 60 s");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    let sent = std::time::Instant::now();
    assert!(Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap()
        .success());
    let output = child.wait_with_output().unwrap();
    assert!(sent.elapsed().as_secs_f64() < 10.0, "ran on for {:?} after SIGINT", sent.elapsed());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("interrupted: 1 systems stopped before their end, 0 not begun; rerun with --resume"),
        "{stderr}"
    );
    let read = || trajbench::report::read_benchmark_csv(&std::fs::read_to_string(&csv).unwrap());
    let first = read();
    assert_eq!(first.len(), 4);
    for r in &first {
        assert_eq!(r.interrupted, r.name == "IH", "{r:?}");
    }
    let report = std::fs::read_to_string(out.join("README.md")).unwrap();
    assert!(report.contains("interrupted: what was reached"), "{report}");
    // Resumed on the three small systems: nothing is left to run, and the cut row goes.
    let resumed = Command::new(env!("CARGO_BIN_EXE_trajbench"))
        .arg("benchmark")
        .args(&small)
        .args(["--resume", "--out", &out.display().to_string()])
        .output()
        .unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let kept = read();
    assert_eq!(kept.len(), 3);
    for r in &kept {
        let before = first.iter().find(|b| b.name == r.name).unwrap();
        assert!(!r.interrupted && r.j_inf == before.j_inf && r.j_h == before.j_h, "{r:?}");
    }
    let _ = std::fs::remove_dir_all(&out);
}
