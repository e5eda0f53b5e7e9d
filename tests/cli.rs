//! The binary on good and bad input: bad input gets one line on stderr naming the file,
//! the field and what was expected, exit code 2, and never a panic.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_trajbench"))
}

fn problem(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("problems").join(name)
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("trajbench-cli-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `eval` and returns (exit code, stdout, stderr).
fn eval(args: &[&str]) -> (i32, String, String) {
    let out = bin().arg("eval").args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn expect_error(args: &[&str], needles: &[&str]) {
    let (code, _, err) = eval(args);
    assert_eq!(code, 2, "args {args:?}: stderr {err}");
    assert!(!err.contains("panicked") && !err.contains("backtrace"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line expected: {err}");
    assert!(err.starts_with("error: "), "{err}");
    for n in needles {
        assert!(err.contains(n), "`{n}` missing from: {err}");
    }
}

/// The Table I file with one textual substitution, written to a scratch folder.
fn mutated(tag: &str, from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(problem("paper-table1.toml")).unwrap();
    assert!(text.contains(from), "{from}");
    let p = scratch(tag).join("p.toml");
    std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
    p.display().to_string()
}

#[test]
fn json_output_has_the_spec_fields() {
    let (code, out, err) = eval(&[problem("paper-openloop.toml").to_str().unwrap(), "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for k in ["J", "terminal", "rigidity", "input", "state"] {
        assert!(v[k].is_number(), "{k}");
    }
    assert!((v["J"].as_f64().unwrap() - 428.4).abs() < 1e-9);
    assert_eq!(v["starts"].as_array().unwrap().len(), 1);
}

#[test]
fn gain_file_is_read_and_checked() {
    let d = scratch("gain");
    let row: Vec<String> = (0..27).map(|b| format!("{}", 0.001 * (((3 * b) % 11) as f64 - 5.0))).collect();
    let good: String = (0..18).map(|_| row.join(",") + "\n").collect();
    std::fs::write(d.join("k.csv"), &good).unwrap();
    let k = d.join("k.csv").display().to_string();
    let (code, out, err) = eval(&[
        problem("paper-table1.toml").to_str().unwrap(),
        "--gain",
        &k,
        "--start",
        "0",
        "--format",
        "csv",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.starts_with("start,J,terminal,rigidity,input,state"));
    let table1 = problem("paper-table1.toml");
    let bad: [(&str, String, &[&str]); 3] = [
        (
            "short.csv",
            good.lines().take(17).collect::<Vec<_>>().join("\n"),
            &["short.csv", "expected 18 rows of 27 columns, found 17 rows"],
        ),
        (
            "wide.csv",
            good.replacen('\n', ",0\n", 1),
            &["row 1", "expected 27 columns, found 28"],
        ),
        ("nan.csv", good.replacen("-0.005", "NaN", 1), &["nan.csv", "finite"]),
    ];
    for (name, text, needles) in bad {
        std::fs::write(d.join(name), text).unwrap();
        expect_error(&[table1.to_str().unwrap(), "--gain", d.join(name).to_str().unwrap()], needles);
    }
}

/// The n x n identity as TOML rows, with `value` where `at(i, j)`.
fn identity_with(n: usize, at: impl Fn(usize, usize) -> bool, value: &str) -> String {
    let rows: Vec<String> = (0..n)
        .map(|i| {
            let row: Vec<&str> = (0..n)
                .map(|j| {
                    if i == j {
                        "1.0"
                    } else if at(i, j) {
                        value
                    } else {
                        "0.0"
                    }
                })
                .collect();
            format!("[{}]", row.join(","))
        })
        .collect();
    format!("[{}]", rows.join(","))
}

#[test]
fn bad_problem_files_get_one_line_errors() {
    let cases: &[(&str, &str, &str, &[&str])] = &[
        ("unknown", "[time]", "[time]\nhorizn = 3", &["unknown field `horizn`", "line"]),
        ("syntax", "robots = 3", "robots = = 3", &["p.toml", "line"]),
        ("toplevel", "name = ", "colour = \"red\"\nname = ", &["unknown field `colour`"]),
        ("step", "step = 0.01", "step = 0.03", &["time.step", "whole number"]),
        ("negative", "state = 1.0", "state = -1.0", &["cost.state", "positive semi-definite"]),
        (
            "asym",
            "input = 1.0",
            &format!("input = {}", identity_with(18, |i, j| (i, j) == (0, 1), "0.5")),
            &["cost.input", "symmetric"],
        ),
        (
            "indef",
            "terminal = 1.0",
            &format!(
                "terminal = {}",
                identity_with(27, |i, j| (i, j) == (0, 1) || (i, j) == (1, 0), "2.0")
            ),
            &["cost.terminal", "smallest eigenvalue"],
        ),
        ("edge", "[1, 2]]", "[1, 3]]", &["formation.edges[2]", "does not exist"]),
        ("inf", "rigidity = 5.0", "rigidity = inf", &["cost.rigidity", "finite"]),
        ("qneg", "rigidity = 5.0", "rigidity = -5.0", &["cost.rigidity", ">= 0"]),
        ("mass", "mass = 1.0", "mass = 0.0", &["model.robot[0].mass", "positive definite"]),
        (
            "goal",
            "[0.8660254037844386, 2.5, 0.0]]",
            "[0.8660254037844386, 2.5]]",
            &["formation.goal[2]", "expected 3 coordinates"],
        ),
        ("spacing", "spacing = 0.5", "spacing = 0.0", &["starts[0].spacing", "> 0"]),
        ("tol", "tolerance = 1e-3", "tolerance = 0.0", &["synthesis.tolerance", "> 0"]),
        ("kind", "kind = \"boundary\"", "kind = \"spiral\"", &["unknown variant `spiral`"]),
        (
            "negedge",
            "[[0, 1], [0, 2]",
            "[[0, -1], [0, 2]",
            &["formation.edges[0]", "pair [i, j] of robot indices", "[0, -1]"],
        ),
        (
            "edgeform",
            "edges = [[0, 1], [0, 2], [1, 2]]",
            "edges = 3",
            &["formation.edges", "\"ring\" or { nearest = k }"],
        ),
        (
            "goalform",
            "goal = [[0.0, 2.0, 0.0],",
            "goal = [[\"a\", 2.0, 0.0],",
            &["formation.goal[0]", "a list of numbers"],
        ),
        (
            "samegoal",
            "[0.0, 3.0, 0.0], [0.8660254037844386, 2.5, 0.0]]",
            "[0.0, 3.0, 0.0], [0.0, 2.0, 0.0]]",
            &["formation.goal[2]", "robots 0 and 2 have the same goal point"],
        ),
        (
            "nogain",
            "initial_gain = \"zero\"",
            "initial_gain = \"none.csv\"",
            &["synthesis.initial_gain", "none.csv", "cannot read"],
        ),
        (
            "twice",
            "[formation]",
            "[[model.robot]]\nindex = 1\nmass = 2.0\n[[model.robot]]\nindex = 1\nmass = 3.0\n[formation]",
            &["model.robot[1].index", "already overridden by model.robot[0]"],
        ),
    ];
    for (tag, from, to, needles) in cases {
        let p = mutated(tag, from, to);
        let mut all = vec!["p.toml"];
        all.extend(needles.iter());
        expect_error(&[&p], &all);
    }
    expect_error(&["does/not/exist.toml"], &["does/not/exist.toml", "cannot read"]);
    expect_error(
        &[problem("paper-table1.toml").to_str().unwrap(), "--step", "0.03"],
        &["whole number"],
    );
    expect_error(
        &[problem("paper-table1.toml").to_str().unwrap(), "--start", "99"],
        &["--start", "below 40"],
    );
}

#[test]
fn diverging_gain_is_flagged_not_nan() {
    let d = scratch("div");
    let rows: String = (0..18)
        .map(|i| {
            (0..27)
                .map(|j| if i % 6 == j % 9 { "-1000" } else { "0" })
                .collect::<Vec<_>>()
                .join(",")
                + "\n"
        })
        .collect();
    std::fs::write(d.join("k.csv"), rows).unwrap();
    let (code, out, _) = eval(&[
        problem("paper-openloop.toml").to_str().unwrap(),
        "--gain",
        d.join("k.csv").to_str().unwrap(),
    ]);
    assert_eq!(code, 0);
    assert!(
        out.contains("diverged at step") && out.contains("inf") && !out.contains("NaN"),
        "{out}"
    );
    let (_, out, _) = eval(&[
        problem("paper-openloop.toml").to_str().unwrap(),
        "--gain",
        d.join("k.csv").to_str().unwrap(),
        "--format",
        "json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["diverged"], true);
    assert!(v["J"].is_null());
}

#[test]
fn gradient_check_flag_reports_a_small_error() {
    let (code, out, err) = eval(&[
        problem("paper-openloop.toml").to_str().unwrap(),
        "--gradient-check",
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["gradient_check"]["normwise"].as_f64().unwrap() < 1e-6, "{out}");
}

#[test]
fn generated_formations_and_graph_masks_load() {
    let (code, out, err) = eval(&[&problem("team12-ring.toml").display().to_string(), "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["J"].as_f64().unwrap() > 0.0);
    let p = mutated("badshape", "[formation]", "[formation]\n");
    let text = std::fs::read_to_string(&p).unwrap();
    let text = text.replacen("edges = [[0, 1], [0, 2], [1, 2]]", "edges = { nearest = 5 }", 1);
    std::fs::write(&p, text).unwrap();
    expect_error(&[&p], &["formation.edges.nearest", "expected 1 to 2 neighbours"]);
    let p = mutated("badname", "edges = [[0, 1], [0, 2], [1, 2]]", "edges = \"star\"");
    expect_error(&[&p], &["formation.edges", "`star`"]);
    let p = mutated(
        "badgoal",
        "goal = [[0.0, 2.0, 0.0], [0.0, 3.0, 0.0], [0.8660254037844386, 2.5, 0.0]]",
        "goal = { shape = \"hexagon\", center = [0.0, 0.0] }",
    );
    expect_error(&[&p], &["formation.goal.shape", "`hexagon`"]);
}
