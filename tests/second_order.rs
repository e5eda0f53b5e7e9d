//! The second-order methods and the certificate on small plants: Newton-CG reaches a
//! point the certificate calls a local minimum, flat entries are found and really are
//! flat, the Gauss-Newton method decreases the cost, and `trajbench certify` reports.

use std::path::Path;
use trajbench::linalg::ColMat;
use trajbench::objective::Objective;
use trajbench::problem::Problem;
use trajbench::solvers::{minimize, Method, NewtonTr, Settings, StopRule};
use trajbench::studies::certificate::{certify, Verdict};

/// Two decoupled subsystems (states 0-1 and 2-3, inputs 0 and 1); the start excites
/// only the first, so under K = 0 the gain columns 2 and 3 act on states that stay 0.
const SPLIT: &str =
    "name = \"split\"\n[plant]\na = [[0.0, 1.0, 0.0, 0.0], [-2.0, -0.3, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, -1.0, -0.5]]\n\
b = [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]\n[[starts]]\nkind = \"states\"\nstates = [[1.0, -0.5, 0.0, 0.0]]\n\
[cost]\nstate = [1.0, 2.0, 0.5, 1.5]\ninput = [0.7, 1.3]\n[time]\nhorizon = 3.0\nstep = 0.01\n";

fn tight() -> Settings {
    Settings::new(StopRule::Rel, 1e-300)
        .unwrap()
        .with_gradient_tolerance(1e-11)
        .unwrap()
        .with_max_iter(500)
        .unwrap()
}

#[test]
fn newton_tr_reaches_a_certified_local_minimum_and_flat_entries_are_flat() {
    let s = Problem::from_toml(SPLIT, "split", Path::new(".")).unwrap();
    let fb = s.dense_feedback(None).unwrap();
    let x0 = vec![0.0; fb.dim()];
    let newton = minimize(&fb, Method::NewtonTr, x0.clone(), &tight(), &mut |_| {}).unwrap();
    assert!(newton.hessian_products > 0, "{newton:?}");
    let bfgs = minimize(&fb, Method::Bfgs, x0, &tight(), &mut |_| {}).unwrap();
    assert!(
        (newton.cost - bfgs.cost).abs() <= 1e-9 * bfgs.cost,
        "newton-tr {} vs bfgs {}",
        newton.cost,
        bfgs.cost
    );
    assert!(
        newton.iterations < bfgs.iterations,
        "newton {} vs bfgs {} iterations",
        newton.iterations,
        bfgs.iterations
    );
    let gain = fb.gain(&newton.params);
    let first = newton.log[0].gradient_norm;
    let c = certify(&s, &fb, &gain, Some(first), 1e-8).unwrap();
    assert_eq!(c.verdict, Verdict::LocalMinimum, "{c:?}");
    assert!(c.relative_gradient <= 1e-8 && c.lambda_min > 0.0, "{c:?}");
    // A positive lambda_min is resolved; a negative one within ten times the formed
    // Hessian's measured error is not (the comparison's table says so), beyond it it is.
    assert!(c.hessian_asymmetry.is_finite() && !c.sign_unresolved(), "{c:?}");
    let mut u = c.clone();
    u.lambda_min = -5.0 * c.hessian_asymmetry.max(1e-300);
    assert!(u.sign_unresolved());
    u.lambda_min = -20.0 * c.hessian_asymmetry.max(1e-300);
    assert!(!u.sign_unresolved());
    // Columns 2 and 3 of K (inputs x states 2, 3): 4 flat entries, and J ignores them.
    assert_eq!((c.free, c.flat), (8, 4), "{c:?}");
    // The trajectory moves in both states of the first subsystem: every non-flat
    // direction is excited, and the curvature on them is the certificate's.
    assert_eq!((c.excited, c.lambda_min_excited), (c.free - c.flat, c.lambda_min), "{c:?}");
    let mut moved = gain.clone();
    for j in 2..4 {
        for i in 0..2 {
            moved.set(i, j, moved.get(i, j) + 0.37 * (1 + i + j) as f64);
        }
    }
    assert_eq!(fb.cost(&fb.params(&moved)), fb.cost(&fb.params(&gain)), "a flat entry changed J");
    // Away from the minimum the verdict is "not stationary".
    let c = certify(&s, &fb, &ColMat::zeros(2, 4), None, 1e-8).unwrap();
    assert_eq!(c.verdict, Verdict::NotStationary, "{c:?}");
}

#[test]
fn gauss_newton_and_newton_tr_decrease_the_paper_cost() {
    let s = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-fig1.toml")).unwrap();
    let fb = s.feedback(None).unwrap();
    let x0 = fb.params(&s.initial_gain().unwrap());
    let settings = Settings::new(StopRule::Rel, 1e-12).unwrap().with_max_iter(4).unwrap();
    let j0 = fb.cost(&x0);
    for m in [Method::GaussNewton, Method::NewtonTr] {
        let out = minimize(&fb, m, x0.clone(), &settings, &mut |_| {}).unwrap();
        assert!(out.cost < j0, "{m}: {} from {j0}", out.cost);
        // Every accepted iterate lowers the cost.
        assert!(out.log.windows(2).all(|w| w[1].cost < w[0].cost), "{m}: the cost rose");
    }
}

#[test]
fn certify_command_reports_and_refuses_what_it_cannot_do() {
    let dir = std::env::temp_dir().join(format!("trajbench-certify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("p.toml"), SPLIT).unwrap();
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_trajbench"))
            .args(args)
            .output()
            .unwrap()
    };
    let p = dir.join("p.toml");
    let out = run(&["certify", p.to_str().unwrap(), "--format", "json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["verdict"], "not stationary");
    assert_eq!(v["flat"], 4);
    assert_eq!(v["eigen"], "dense");
    // The gradient's measured round-off: far below the gradient of this non-stationary
    // gain of a small, well-conditioned problem.
    let (round_off, gradient) = (v["gradient_round_off"].as_f64().unwrap(), v["gradient_norm"].as_f64().unwrap());
    assert!(round_off >= 0.0 && round_off < 1e-8 * gradient, "{v}");
    // The formed Hessian's asymmetry (its measured error): far below its spectrum here.
    let size = v["lambda_min"].as_f64().unwrap().abs().max(v["lambda_max"].as_f64().unwrap().abs());
    let asymmetry = v["hessian_asymmetry"].as_f64().unwrap();
    assert!(asymmetry >= 0.0 && asymmetry < 1e-10 * size, "{v}");
    // The table says what the count of negative eigenvalues counts (those below the
    // relative band), so a witness inside the band does not contradict a 0.
    let out = run(&["certify", p.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    let count = v["negative"].as_u64().unwrap();
    assert!(text.contains(&format!("{count} below -1e-9 max|lambda|")), "{text}");
    assert!(
        text.contains("round-off     ")
            && !text.contains("no smaller gradient is resolved")
            && text.contains("resolution    ")
            && !text.contains("barely resolved"),
        "{text}"
    );
    std::fs::write(
        dir.join("inf.toml"),
        SPLIT.replace("horizon = 3.0\nstep = 0.01", "horizon = \"infinite\""),
    )
    .unwrap();
    // An infinite-horizon problem's gains are certified on J_inf (K = 0 stabilises this
    // plant); its flat entries are the same columns as J_h's.
    let out = run(&["certify", dir.join("inf.toml").to_str().unwrap(), "--format", "json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let c: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((c["objective"].as_str(), c["flat"].as_u64()), (Some("J_inf"), Some(4)), "{c}");
    let ih = Problem::load(dir.join("inf.toml")).unwrap().infinite_horizon(None).unwrap();
    assert_eq!(c["cost"].as_f64().unwrap(), ih.cost(&vec![0.0; ih.dim()]), "{c}");
    // So does `certify --infinite` on the finite-horizon problem, and a design on J_inf
    // gets its certificate; restarts from saddles are for J_h designs.
    let out = run(&["certify", p.to_str().unwrap(), "--infinite"]);
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("J_inf "), "{out:?}");
    let then_inf = dir.join("then-inf");
    let args = [
        "synthesize",
        p.to_str().unwrap(),
        "--method",
        "gauss-newton",
        "--then-infinite",
        "--certify",
    ];
    let out = run(&[&args[..], &["--out", then_inf.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(then_inf.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["certificate"]["objective"], "J_inf", "{summary}");
    assert_eq!(summary["certificate"]["verdict"], "local minimum", "{summary}");
    let out = run(&[&args[..], &["--escapes", "1", "--out", dir.join("no").to_str().unwrap()]].concat());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code() == Some(2) && err.contains("--escapes") && err.contains("J_inf"),
        "{err}"
    );
    assert!(!dir.join("no").exists());
    let out = run(&[
        "synthesize",
        p.to_str().unwrap(),
        "--method",
        "newton-tr",
        "--certify",
        "--out",
        dir.join("run").to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("run/summary.json")).unwrap()).unwrap();
    assert!(summary["certificate"]["verdict"].is_string(), "{summary}");
    // The products the run used (the certificate's are its own).
    assert!(summary["hessian_products"].as_u64().unwrap() > 0, "{summary}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Negative curvature that the relative tolerance would hide: Newton-CG without the
/// second-order correction (with it, newton-tr walks on past this saddle) on Table I
/// start 0 under the stationary rule ends (relative gradient <= 1e-8) at the saddle
/// BFGS finds, but with a larger lambda_max, so lambda_min (about -0.0057) lies inside
/// `-CURVATURE_TOLERANCE max|lambda|`. The certificate's witness shows the cost's
/// second difference along the eigenvector negative beyond round-off, and calls it a
/// saddle. Which point the run reaches is round-off's choice: the products run on all
/// 27 states (`without_reduction`), the path this test was written on. With the planar
/// products (the same products up to the order of summation) the run takes another
/// path, which creeps along a valley at J = 160.5401 and is not stationary after 500
/// iterations.
#[test]
fn a_saddle_inside_the_curvature_tolerance_is_found_by_its_witness() {
    use trajbench::studies::certificate::CURVATURE_TOLERANCE;
    let s = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-table1.toml")).unwrap();
    let fb = s.dense_feedback(Some(0)).unwrap().without_reduction();
    let st = Settings::new(StopRule::Stationary, 1e-8)
        .unwrap()
        .with_max_iter(500)
        .unwrap()
        .with_newton_tr(NewtonTr::new().with_correction(0));
    let out = minimize(&fb, Method::NewtonTr, vec![0.0; fb.dim()], &st, &mut |_| {}).unwrap();
    assert_eq!(out.termination, trajbench::solvers::Termination::RelativeGradient, "{out:?}");
    let gain = fb.gain(&out.params);
    let c = certify(&s, &fb, &gain, Some(out.log[0].gradient_norm), 1e-6).unwrap();
    let size = c.lambda_min.abs().max(c.lambda_max.abs());
    assert!(c.lambda_min < 0.0 && c.lambda_min >= -CURVATURE_TOLERANCE * size, "{c:?}");
    assert_eq!(c.verdict, Verdict::Saddle, "{c:?}");
    // The trajectory moves in a few state directions only (4 of 27 above the
    // threshold here, so 72 of the 324 non-flat gain directions are excited); on them
    // the smallest eigenvalue is at least the whole one's (Cauchy interlacing).
    assert!(
        c.excited > 0 && c.excited.is_multiple_of(s.nu()) && c.excited < c.free - c.flat,
        "{c:?}"
    );
    assert!(
        c.lambda_min_excited >= c.lambda_min && c.lambda_min_excited <= c.lambda_max,
        "{c:?}"
    );
    let (a, v) = (c.witness.expect("a witness"), c.descent.as_ref().expect("its direction"));
    let j = fb.cost(&out.params);
    // J(p + s v) + J(p - s v) - 2 J(p).
    let second_difference = |s: f64| {
        let at = |t: f64| fb.cost(&out.params.iter().zip(v).map(|(x, d)| x + t * d).collect::<Vec<f64>>());
        at(s) + at(-s) - 2.0 * j
    };
    let second = second_difference(a);
    assert!(second < -2e-13 * j, "second difference {second:e} at step {a:e}");
    // At the step before (half as long) it was not yet resolved: the witness decides at
    // the first resolved step.
    let first = (2.0 * 1e-13 * j / c.lambda_min.abs()).sqrt();
    if a > 1.5 * first {
        assert!(second_difference(0.5 * a).abs() <= 2e-13 * j, "resolved before step {a:e}");
    }
}

/// Figure 1's problem on a 4 s horizon (400 steps): three identical robots, starts that
/// translate the goal formation.
fn short_fig1() -> Problem {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-fig1.toml"))
        .unwrap()
        .replacen("horizon = 40.0", "horizon = 4.0", 1);
    Problem::from_toml(&text, "short-fig1", Path::new(".")).unwrap()
}

/// A deterministic gain that treats the robots differently, so the formation deforms.
fn uneven_gain(s: &Problem) -> ColMat {
    ColMat::from_fn(s.nu(), s.nx(), |a, b| 0.05 * (((5 * a + 3 * b + a * b) % 13) as f64 - 6.0) / 6.0)
}

/// The mean over the robots of each per-robot coordinate, and the rest.
fn split_parts(v: &[f64], robots: usize) -> (Vec<f64>, Vec<f64>) {
    let per = v.len() / robots;
    let mean: Vec<f64> = (0..per)
        .map(|c| (0..robots).map(|r| v[r * per + c]).sum::<f64>() / robots as f64)
        .collect();
    let common: Vec<f64> = (0..v.len()).map(|i| mean[i % per]).collect();
    let internal = v.iter().zip(&common).map(|(x, c)| x - c).collect();
    (common, internal)
}

#[test]
fn the_formation_scaling_keeps_the_common_motion_and_scales_the_internal_one() {
    use trajbench::synthesis::scaling::{applies, formation_scaling, scaled_gain, SCALING_STEPS};
    let s = short_fig1();
    let fb = s.feedback(None).unwrap();
    assert_eq!(applies(&s, &fb), Some(3));
    let k = uneven_gain(&s);
    let e = 0.3;
    let ke = scaled_gain(&k, 3, e);
    let (nx, nu) = (s.nx(), s.nu());
    let (a, b) = (fb.trajectories(&k), fb.trajectories(&ke));
    let mut internal_max = 0.0f64;
    for (ta, tb) in a.iter().zip(&b) {
        for (data, n, goal) in [(&ta.states.data, nx, &s.x_e), (&ta.inputs.data, nu, &vec![0.0; nu])] {
            let other = if n == nx { &tb.states.data } else { &tb.inputs.data };
            let size = data.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1.0);
            for (ca, cb) in data.chunks_exact(n).zip(other.chunks_exact(n)) {
                let ea: Vec<f64> = ca.iter().zip(goal.iter()).map(|(x, g)| x - g).collect();
                let eb: Vec<f64> = cb.iter().zip(goal.iter()).map(|(x, g)| x - g).collect();
                let ((pa, sa), (pb, sb)) = (split_parts(&ea, 3), split_parts(&eb, 3));
                for i in 0..n {
                    assert!((pa[i] - pb[i]).abs() <= 1e-12 * size, "common part moved: {} vs {}", pa[i], pb[i]);
                    assert!(
                        (e * sa[i] - sb[i]).abs() <= 1e-12 * size,
                        "internal part: {} vs {}",
                        e * sa[i],
                        sb[i]
                    );
                    internal_max = internal_max.max(sa[i].abs());
                }
            }
        }
    }
    // The gain does deform the formation, so the test is not of zeros.
    assert!(internal_max > 1e-3, "internal motion {internal_max}");
    // J falls along the curve, and the certificate reports that fall.
    let j = fb.cost(&fb.params(&k));
    let scaling = formation_scaling(&s, &fb, &k, j).unwrap();
    let mut last = 0.0;
    for (step, change) in SCALING_STEPS.iter().zip(&scaling.change) {
        let direct = fb.cost(&fb.params(&scaled_gain(&k, 3, *step))) - j;
        assert_eq!(*change, direct);
        assert!(*change < last, "J(K_e) - J = {change} at e = {step}, not below {last}");
        last = *change;
    }
    // A gain that treats the robots alike (here K = 0) leaves the formation rigid: the
    // scaling changes nothing.
    let zero = ColMat::zeros(nu, nx);
    let j0 = fb.cost(&fb.params(&zero));
    let flat = formation_scaling(&s, &fb, &zero, j0).unwrap();
    assert!(flat.change.iter().all(|c| c.abs() <= 1e-13 * j0), "{flat:?}");
}

#[test]
fn a_gradient_small_enough_is_not_a_minimum_when_the_scaling_lowers_j() {
    let s = short_fig1();
    let fb = s.feedback(None).unwrap();
    let k = uneven_gain(&s);
    // A tolerance loose enough that the gradient test passes at this gain: the verdict
    // is then the scaling's.
    let c = certify(&s, &fb, &k, None, 1e6).unwrap();
    let scaling = c.scaling.as_ref().expect("the scaling applies");
    assert!(scaling.change[0] < -1e-9 * c.cost, "{c:?}");
    // Negative curvature decides first (a saddle is left along it); without it the
    // scaling's fall makes the verdict.
    let size = c.lambda_min.abs().max(c.lambda_max.abs());
    let curved = c.lambda_min < -trajbench::studies::certificate::CURVATURE_TOLERANCE * size || c.witness.is_some();
    let expected = if curved { Verdict::Saddle } else { Verdict::ScalingDescent };
    assert_eq!(c.verdict, expected, "{c:?}");
    // The scaling needs the symmetry: IV-C's start is the goal formation turned by 90
    // degrees (it has an internal part), and a plant file has no robots.
    let ivc = Problem::load(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-openloop.toml")).unwrap();
    let fb = ivc.feedback(None).unwrap();
    assert_eq!(trajbench::synthesis::scaling::applies(&ivc, &fb), None);
    let split = Problem::from_toml(SPLIT, "split", Path::new(".")).unwrap();
    let fb = split.feedback(None).unwrap();
    assert_eq!(trajbench::synthesis::scaling::applies(&split, &fb), None);
}

/// A sweep of an infinite-horizon problem designs on J_inf, as `synthesize` does: its `J`
/// column is J_inf of the written gain on its start (no parts), its verdict is J_inf's,
/// and each design is the J_inf optimum of its start (the LQR gain, for state feedback).
#[test]
fn a_sweep_of_an_infinite_horizon_problem_designs_and_certifies_j_inf() {
    let dir = std::env::temp_dir().join(format!("trajbench-inf-sweep-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = "name = \"kleinman\"\n[plant]\na = [[0.0, 1.0, 0.0], [-2.0, -0.3, 1.0], [0.5, 0.0, -1.0]]\n\
b = [[0.0, 1.0], [1.0, 0.0], [0.3, 0.2]]\n[[starts]]\nkind = \"states\"\nstates = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.5]]\n\
[cost]\nstate = [1.0, 2.0, 0.5]\ninput = [0.7, 1.3]\n[time]\nhorizon = \"infinite\"\nstep = 0.01\n";
    let file = dir.join("kl.toml");
    std::fs::write(&file, text).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_trajbench"))
        .args(["sweep", file.to_str().unwrap(), "--methods", "bfgs,gauss-newton", "--out"])
        .arg(dir.join("sweep"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = Problem::load(&file).unwrap();
    let mut rows = csv::Reader::from_path(dir.join("sweep/runs.csv")).unwrap();
    let header = rows.headers().unwrap().clone();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let mut seen = 0;
    for row in rows.records() {
        let row = row.unwrap();
        let start: usize = row[col("start")].parse().unwrap();
        let method = &row[col("method")];
        let gain =
            trajbench::problem::gain_file::read_matrix(&dir.join(format!("sweep/gains/start{start:02}-{method}.csv")), 2, 3).unwrap();
        let ih = s.infinite_horizon(Some(start)).unwrap();
        let j: f64 = row[col("J")].parse().unwrap();
        assert!((j - ih.cost(&ih.params(&gain))).abs() <= 1e-12 * j, "start {start} {method}: J {j}");
        assert!(row[col("state")].is_empty(), "J_inf has no parts: {row:?}");
        assert_eq!(&row[col("verdict")], "local minimum", "{row:?}");
        let mut g = vec![0.0; ih.dim()];
        let jj = ih.cost_and_gradient(&ih.params(&gain), &mut g);
        assert!(
            g.iter().map(|x| x * x).sum::<f64>().sqrt() <= 1e-5 * jj,
            "start {start} {method}: not a J_inf optimum"
        );
        seen += 1;
    }
    assert_eq!(seen, 4);
    let _ = std::fs::remove_dir_all(&dir);
}
