//! The quick reproduction report is regenerated and its structure checked; the committed
//! README's headline block is the one `reproduce` wrote into reports/headline.md.

use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn quick_report_has_every_section_and_valid_figures() {
    let out = std::env::temp_dir().join(format!("trajbench-reproduce-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new(env!("CARGO_BIN_EXE_trajbench"))
        .current_dir(root())
        .args(["reproduce", "--quick", "--out", &out.display().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let md = std::fs::read_to_string(out.join("README.md")).unwrap();
    for section in [
        "## IV-A: Table I",
        "### paper stopping rule",
        "### tight tolerance",
        "## IV-B: Figure 1",
        "## IV-C: feedback against open loop",
        "## Model variants and stopping rules",
        "## Convergence",
        "## Discretisation",
        "## Beyond the paper: robustness",
        "## Beyond the paper: static output feedback on COMPleib",
        "## Timings",
    ] {
        assert!(md.contains(section), "missing `{section}`");
    }
    assert!(
        md.contains("\npaper-table1-symmetric start 0, time limit")
            && md.contains("\npaper-fig1-symmetric (every design start), time limit"),
        "the convergence tables over the symmetric gains"
    );
    assert!(
        md.contains("| median iterations | ") && md.contains("| 184 |"),
        "Table I beside the paper's figures"
    );
    assert!(md.contains("11.13") && md.contains("7.92"), "IV-C paper figures");
    assert!(
        md.contains("| time-varying feedback | ddp | zero |"),
        "the third policy in the IV-C table"
    );
    assert!(md.contains("| IV-C: open-loop J | 7.92 |"), "the variant study beside the paper");
    for svg in [
        "fig1/fig1.svg",
        "fig1/edge-error.svg",
        "convergence-table1-iterations.svg",
        "convergence-ivc-time.svg",
        "convergence-fig1-time.svg",
        "convergence-table1-symmetric-iterations.svg",
        "convergence-fig1-symmetric-time.svg",
        "robustness/ivc-disturbance.svg",
        "robustness/fig1-parameters.svg",
        "compleib/ratios.svg",
    ] {
        let text = std::fs::read_to_string(out.join(svg)).unwrap_or_else(|e| panic!("{svg}: {e}"));
        assert!(
            text.trim_start().starts_with("<svg") && text.trim_end().ends_with("</svg>"),
            "{svg}"
        );
        assert!(text.contains("<text"), "{svg}: no labels");
        assert!(out.join(svg).with_extension("csv").exists(), "{svg}: data CSV beside it");
        assert!(md.contains(svg), "{svg} not shown in the report");
    }
    for csv in [
        "table1/runs.csv",
        "table1-tight/runs.csv",
        "ivc/compare.csv",
        "ivc/robustness.csv",
        "robustness/trials.csv",
        "compleib/benchmark.csv",
    ] {
        assert!(out.join(csv).exists(), "{csv}");
    }
    let bench = std::fs::read_to_string(out.join("compleib/README.md")).unwrap();
    assert!(
        bench.contains("Every J_inf at or above its LQR bound (to 1e-9 relative, or to the round-off scale") && bench.contains("): yes."),
        "{bench}"
    );
}

#[test]
fn readme_headline_is_the_generated_one() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let block = trajbench::report::headline_block(&readme).expect("README has headline markers");
    let generated = std::fs::read_to_string(root().join("reports/headline.md")).expect("reports/headline.md (run `trajbench reproduce`)");
    assert_eq!(
        block, generated,
        "README's headline differs from reports/headline.md: rerun `cargo run --release -- reproduce`"
    );
}
