//! General LTI problems (docs/problem.md §8) against an independent implementation:
//! `tests/reference/lti_reference.py` (NumPy/SciPy: its own zero-order hold, a plain
//! loop over the grid, SciPy's Lyapunov solver) wrote the problems, gains and expected
//! costs in `tests/data/lti/`. Continuous and discrete plants, state and output
//! feedback, cross weights, equilibria, masks, factored weights, CSV and NPY matrices,
//! J_h and J_inf, each to 1e-9 relative; through the library and through `eval --format json`.

use std::path::{Path, PathBuf};
use trajbench::problem::{gain_file, Problem};

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/lti")
}

fn expected() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(data().join("expected.json")).unwrap()).unwrap()
}

/// `want` is a JSON number, or null for +inf.
fn close(what: &str, got: f64, want: &serde_json::Value) {
    match want.as_f64() {
        None => assert_eq!(got, f64::INFINITY, "{what}: expected +inf, got {got}"),
        Some(w) => {
            let rel = (got - w).abs() / w.abs().max(1e-300);
            assert!(rel < 1e-9, "{what}: got {got:.17e}, want {w:.17e} (relative {rel:.2e})");
        }
    }
}

#[test]
fn costs_equal_the_independent_implementation() {
    let exp = expected();
    let mut checked = 0;
    for (name, gains) in exp.as_object().unwrap() {
        let p = Problem::load(data().join(format!("{name}.toml"))).unwrap();
        let (nu, ny) = p.gain_shape();
        for (label, e) in gains.as_object().unwrap() {
            let what = format!("{name} ({label} gain)");
            let k = gain_file::read_matrix(&data().join(e["gain"].as_str().unwrap()), nu, ny).unwrap();
            if let Some(j) = e.get("J") {
                let fb = p.feedback(None).unwrap();
                let b = fb.breakdown(&k);
                close(&format!("{what}: J_h"), b.total, j);
                let names = fb.rollout().costs.names();
                for (part, want) in e["parts"].as_object().unwrap() {
                    match names.iter().position(|n| n == part) {
                        Some(i) => close(&format!("{what}: {part}"), b.parts[i], want),
                        // A part the problem does not have (no cross weight) must be zero.
                        None => assert_eq!(want.as_f64(), Some(0.0), "{what}: missing part {part}"),
                    }
                }
                for (i, want) in e["starts"].as_array().unwrap().iter().enumerate() {
                    close(&format!("{what}: start {i}"), b.starts[i].total, want);
                }
                checked += 1;
            }
            if let Some(j) = e.get("J_inf") {
                let ev = p.infinite_horizon(None).unwrap().evaluate(&k, None).unwrap();
                close(&format!("{what}: J_inf"), ev.total, j);
                for (i, want) in e["starts_inf"].as_array().unwrap().iter().enumerate() {
                    close(&format!("{what}: J_inf start {i}"), ev.starts[i], want);
                }
                assert_eq!(ev.unstable(), j.is_null(), "{what}: stability flag");
                checked += 1;
            }
        }
    }
    assert!(checked >= 15, "only {checked} values checked");
}

/// The command line prints the same numbers (`eval --format json`, with `--infinite`
/// on a finite-horizon continuous problem).
#[test]
fn eval_json_prints_the_reference_values() {
    let exp = expected();
    for (name, label) in [
        ("lti-output", "small"),
        ("lti-discrete", "small"),
        ("lti-infinite", "small"),
        ("lti-state", "destabilising"),
    ] {
        let e = &exp[name][label];
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_trajbench"));
        cmd.arg("eval")
            .arg(data().join(format!("{name}.toml")))
            .arg("--gain")
            .arg(data().join(e["gain"].as_str().unwrap()))
            .args(["--format", "json"]);
        if name != "lti-discrete" && name != "lti-infinite" {
            cmd.arg("--infinite");
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stderr));
        let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        if let Some(j) = e.get("J") {
            close(&format!("{name}: J"), got["J"].as_f64().unwrap(), j);
        }
        if let Some(j) = e.get("J_inf") {
            let printed = got["J_inf"].as_f64().unwrap_or(f64::INFINITY);
            close(&format!("{name}: J_inf"), printed, j);
            if j.is_null() {
                assert_eq!(got["unstable"], true);
                assert!(got["reason"].as_str().unwrap().contains("not Hurwitz"), "{got}");
            }
        }
    }
}
