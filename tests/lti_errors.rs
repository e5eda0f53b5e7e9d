//! Bad plant problem files get one-line errors that name the file, the key and what was
//! expected, and nothing is allocated for a problem that would not fit.

use std::path::Path;
use trajbench::problem::Problem;

const GOOD: &str = "name = \"p\"\n[plant]\na = [[0.0, 1.0], [-2.0, -0.3]]\nb = [[0.0], [1.0]]\n\
[[starts]]\nkind = \"states\"\nstates = [[1.0, 0.0]]\n[cost]\nstate = 1.0\ninput = 1.0\n[time]\nhorizon = 1.0\nstep = 0.01\n";

fn error(text: &str) -> String {
    let e = Problem::from_toml(text, "p.toml", Path::new("/nonexistent"))
        .unwrap_err()
        .to_string();
    assert_eq!(e.lines().count(), 1, "not one line: {e}");
    assert!(
        e.starts_with("p.toml") || e.contains("/nonexistent/"),
        "does not name the file: {e}"
    );
    e
}

fn with(old: &str, new: &str) -> String {
    assert!(GOOD.contains(old), "{old}");
    GOOD.replace(old, new)
}

#[test]
fn the_good_file_loads() {
    let p = Problem::from_toml(GOOD, "p.toml", Path::new(".")).unwrap();
    assert_eq!((p.nx(), p.nu(), p.ny()), (2, 1, 2));
}

#[test]
fn every_mistake_names_its_key() {
    let cases: Vec<(String, &[&str])> = vec![
        (
            GOOD.replace(
                "[plant]",
                "[model]\nrobots = 2\ndim = 1\nmass = 1.0\ndamping = 1.0\nstiffness = 1.0\n[plant]",
            ),
            &["plant", "found both"],
        ),
        (
            GOOD.replace("[plant]\na = [[0.0, 1.0], [-2.0, -0.3]]\nb = [[0.0], [1.0]]\n", ""),
            &["found none"],
        ),
        (with("a = [[0.0, 1.0], [-2.0, -0.3]]", "a = [[0.0, 1.0]]"), &["plant.a", "square"]),
        (with("b = [[0.0], [1.0]]", "b = [[0.0]]"), &["plant.b", "2 rows"]),
        (
            with("b = [[0.0], [1.0]]", "b = [[0.0], [1.0]]\nc = [[1.0, 0.0, 0.0]]"),
            &["plant.c", "2"],
        ),
        (
            with("b = [[0.0], [1.0]]", "b = [[0.0], [1.0]]\nad = [[1.0]]"),
            &["plant", "both kinds"],
        ),
        (
            with("b = [[0.0], [1.0]]", "b = [[0.0], [1.0]]\nx_e = [1.0, 0.0]"),
            &["plant.x_e", "not an equilibrium", "residual"],
        ),
        (
            with("b = [[0.0], [1.0]]", "b = [[0.0], [1.0]]\nx_e = [1.0]"),
            &["plant.x_e", "2 numbers"],
        ),
        (with("input = 1.0", "input = 0.0"), &["cost.input", "definite"]),
        (
            with("state = 1.0", "state = [[1.0, 2.0], [2.0, 1.0]]"),
            &["cost.state", "semi-definite"],
        ),
        (
            with("state = 1.0", "state = [[1.0, 0.5], [0.0, 1.0]]"),
            &["cost.state", "symmetric"],
        ),
        (
            with("input = 1.0", "input = 1.0\ncross = [[3.0], [0.0]]"),
            &["cost.cross", "positive semidefinite"],
        ),
        (with("input = 1.0", "input = 1.0\ncross = [[3.0, 1.0]]"), &["cost.cross", "2x1"]),
        (with("input = 1.0", "input = 1.0\nrigidity = 5.0"), &["cost.rigidity", "team"]),
        (
            with("states = [[1.0, 0.0]]", "states = [[1.0, 0.0, 2.0]]"),
            &["starts[0].states", "2 numbers"],
        ),
        (
            with(
                "kind = \"states\"\nstates = [[1.0, 0.0]]",
                "kind = \"columns\"\nmatrix = [[1.0, 0.0]]",
            ),
            &["starts[0].matrix", "2 rows"],
        ),
        (
            with(
                "kind = \"states\"\nstates = [[1.0, 0.0]]",
                "kind = \"centroids\"\ncentroids = [[0.0, 0.0]]",
            ),
            &["starts[0].kind", "formations"],
        ),
        (
            with("a = [[0.0, 1.0], [-2.0, -0.3]]", "a = { file = \"A.csv\" }"),
            &["A.csv", "cannot read"],
        ),
        (
            with("a = [[0.0, 1.0], [-2.0, -0.3]]", "a = { file = \"A.mat\" }"),
            &["plant.a", ".csv or .npy"],
        ),
        (
            with("a = [[0.0, 1.0], [-2.0, -0.3]]", "a = [[0.0, nan], [-2.0, -0.3]]"),
            &["plant.a", "finite"],
        ),
        (with("horizon = 1.0", "horizon = \"forever\""), &["time.horizon", "infinite"]),
        (with("horizon = 1.0", "horizon = -1.0"), &["time.horizon", "> 0"]),
        (with("step = 0.01", "step = 0.03"), &["time.step", "whole number"]),
        (with("step = 0.01", "step = 0.01\nwarmup = 5.0"), &["time.warmup", "infinite"]),
        (
            with("[time]", "[synthesis]\nmask = \"graph\"\n[time]"),
            &["synthesis.mask", "graph"],
        ),
        (
            with("[time]", "[synthesis]\ninitial_gain = \"K.csv\"\n[time]"),
            &["K.csv", "cannot read"],
        ),
        (with("[plant]", "[plant]\nd = 1.0"), &["unknown field", "d"]),
    ];
    for (text, wants) in cases {
        let e = error(&text);
        for w in wants {
            assert!(e.contains(w), "expected `{w}` in: {e}");
        }
    }
}

#[test]
fn a_discrete_plant_has_no_infinite_horizon() {
    let text = GOOD
        .replace(
            "a = [[0.0, 1.0], [-2.0, -0.3]]\nb = [[0.0], [1.0]]",
            "ad = [[1.0, 0.01], [-0.02, 0.997]]\nbd = [[0.0], [0.01]]",
        )
        .replace("horizon = 1.0", "horizon = \"infinite\"");
    let e = error(&text);
    assert!(e.contains("time.horizon") && e.contains("continuous"), "{e}");
}

/// A problem whose trajectory buffers would not fit is refused before anything is
/// allocated (200 states over 10^7 steps would take 30 GiB).
#[test]
fn problems_that_would_not_fit_are_refused_first() {
    let n = 200;
    let row = format!("[{}]", vec!["0.0"; n].join(", "));
    let a = format!("[{}]", vec![row.as_str(); n].join(", "));
    let b = format!("[{}]", vec!["[1.0]"; n].join(", "));
    let x0 = format!("[[{}]]", vec!["1.0"; n].join(", "));
    let text = format!(
        "name = \"big\"\n[plant]\na = {a}\nb = {b}\n[[starts]]\nkind = \"states\"\nstates = {x0}\n[cost]\nstate = 1.0\ninput = 1.0\n[time]\nhorizon = 100000.0\nstep = 0.01\n"
    );
    let e = error(&text);
    assert!(e.contains("time.step") && e.contains("GiB"), "{e}");
}

#[test]
fn eval_refuses_a_gain_of_the_wrong_shape_in_one_line() {
    let dir = std::env::temp_dir().join(format!("trajbench-lti-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("p.toml"),
        GOOD.replace("b = [[0.0], [1.0]]", "b = [[0.0], [1.0]]\nc = [[1.0, 0.0]]"),
    )
    .unwrap();
    std::fs::write(dir.join("k.csv"), "1.0,2.0\n").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_trajbench"))
        .arg("eval")
        .arg(dir.join("p.toml"))
        .arg("--gain")
        .arg(dir.join("k.csv"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("k.csv") && err.contains("1 rows of 1 columns"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
