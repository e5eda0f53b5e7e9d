//! `--all-state-products`: the products on all states, for rerunning a path measured
//! before they ran on the states a product reaches. Both kinds of product reach the
//! same certified design on a small planar team (the problems differ only by round-off
//! there), and the summary says which ran; a sweep records it in its identity.

use std::path::PathBuf;
use std::process::Command;

#[test]
fn all_state_products_reach_the_same_design_and_are_recorded() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("trajbench-products-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // Figure 1 over the symmetric gains: newton-tr converges quadratically in 13
    // iterations, far from any valley that would amplify round-off.
    let problem = root.join("problems/paper-fig1.toml");
    let mut summaries = Vec::new();
    for (tag, extra) in [("planar", None), ("all", Some("--all-state-products"))] {
        let out_dir = dir.join(tag);
        let mut args = vec![
            "synthesize".to_string(),
            problem.display().to_string(),
            "--mask".into(),
            "symmetric".into(),
            "--method".into(),
            "newton-tr".into(),
            "--rule".into(),
            "stationary".into(),
            "--tol".into(),
            "1e-9".into(),
            "--gradient-tol".into(),
            "1e-9".into(),
            "--certify".into(),
            "--out".into(),
            out_dir.display().to_string(),
        ];
        args.extend(extra.map(String::from));
        let out = Command::new(env!("CARGO_BIN_EXE_trajbench")).args(&args).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = std::fs::read_to_string(out_dir.join("summary.json")).unwrap();
        summaries.push(serde_json::from_str::<serde_json::Value>(&text).unwrap());
    }
    let (planar, all) = (&summaries[0], &summaries[1]);
    assert_eq!(planar["all_state_products"], false);
    assert_eq!(all["all_state_products"], true);
    for s in [planar, all] {
        assert_eq!(s["certificate"]["verdict"], "local minimum", "{s}");
    }
    let (a, b) = (planar["J"].as_f64().unwrap(), all["J"].as_f64().unwrap());
    assert!((a - b).abs() <= 1e-12 * a.abs(), "{a} {b}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_sweep_records_its_kind_of_products_and_resumes_only_the_same_kind() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("trajbench-products-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let sweep = |extra: &[&str]| {
        let mut args = vec![
            "sweep".to_string(),
            root.join("problems/two-masses.toml").display().to_string(),
            "--methods".into(),
            "newton-tr".into(),
            "--max-iter".into(),
            "20".into(),
            "--out".into(),
            dir.display().to_string(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        Command::new(env!("CARGO_BIN_EXE_trajbench")).args(&args).output().unwrap()
    };
    let out = sweep(&["--all-state-products"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(meta["all_state_products"], true);
    // Resuming it with the other kind is refused, naming the field; the same kind resumes.
    let out = sweep(&["--resume"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("all_state_products") && err.contains("--resume"),
        "{err}"
    );
    let out = sweep(&["--resume", "--all-state-products"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}
