//! `synthesize` and `sweep` through the binary: written gains re-evaluate to the same J,
//! bad input gets one-line errors, Ctrl-C keeps the log, sweeps are deterministic.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_trajbench"))
}

fn problem(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("problems")
        .join(name)
        .display()
        .to_string()
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("trajbench-syn-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The Table I problem made small: 4 starts, h = 0.05.
fn small_problem(dir: &Path) -> String {
    let text = std::fs::read_to_string(problem("paper-table1.toml")).unwrap();
    let text = text
        .replacen("spacing = 0.5", "spacing = 5.0", 1)
        .replacen("step = 0.01", "step = 0.05", 1);
    let p = dir.join("small.toml");
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

fn run(args: &[&str]) -> (i32, String, String) {
    let out = bin().args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

#[test]
fn every_method_writes_a_gain_that_eval_reproduces() {
    let dir = scratch("eval");
    let p = small_problem(&dir);
    for m in ["bb", "sd", "lbfgs", "bfgs"] {
        let out = dir.join(m).display().to_string();
        let (code, stdout, err) = run(&[
            "synthesize",
            &p,
            "--method",
            m,
            "--start",
            "1",
            "--max-iter",
            "40",
            "--out",
            &out,
            "--format",
            "json",
        ]);
        assert_eq!(code, 0, "{m}: {err}");
        let s = json(&stdout);
        for key in [
            "method",
            "J",
            "iterations",
            "cost_evaluations",
            "gradient_evaluations",
            "seconds",
            "termination",
        ] {
            assert!(s.get(key).is_some(), "{m}: `{key}` missing in {s}");
        }
        assert_eq!(s["method"], m);
        // A stable closed loop: J is reproducible to the unit roundoff, with no warning.
        let rho = s["rounding_sensitivity"].as_f64().unwrap();
        assert!(rho < 1e-13 && s.get("warning").is_none(), "{m}: {rho:e}");
        let j = s["J"].as_f64().unwrap();
        assert!(j < 5701.0 * 0.9, "{m}: the design must improve on K = 0");
        let log = std::fs::read_to_string(dir.join(m).join("log.csv")).unwrap();
        assert_eq!(
            log.lines().count() as u64,
            s["iterations"].as_u64().unwrap() + 2,
            "{m}: header + start + one row per iteration"
        );
        let gain = dir.join(m).join("gain.csv").display().to_string();
        let (code, stdout, err) = run(&["eval", &p, "--gain", &gain, "--start", "1", "--format", "json"]);
        assert_eq!(code, 0, "{err}");
        let again = json(&stdout)["J"].as_f64().unwrap();
        assert!(((again - j) / j).abs() <= 1e-12, "{m}: synthesize J {j} vs eval J {again}");
        assert_eq!(
            json(&std::fs::read_to_string(dir.join(m).join("summary.json")).unwrap())["J"],
            s["J"]
        );
    }
}

fn expect_error(args: &[&str], needles: &[&str]) {
    let (code, _, err) = run(args);
    assert_eq!(code, 2, "args {args:?}: stderr {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line expected: {err}");
    for n in needles {
        assert!(err.contains(n), "`{n}` missing from: {err}");
    }
}

/// `--time-limit` ends the run on `time_limit` at the first check after the budget has
/// passed (the start point's or an iteration's), and the design is written as any other.
#[test]
fn a_time_limit_ends_the_run_after_the_iteration_that_passes_it() {
    let dir = scratch("time");
    let p = small_problem(&dir);
    let out = dir.join("o").display().to_string();
    let args = [
        "synthesize",
        &p,
        "--start",
        "1",
        "--max-iter",
        "40",
        "--out",
        &out,
        "--format",
        "json",
    ];
    let (code, stdout, err) = run(&[&args[..], &["--time-limit", "1e-9"]].concat());
    assert_eq!(code, 0, "{err}");
    let s = json(&stdout);
    assert_eq!(s["termination"], "time_limit", "{s}");
    assert!(s["iterations"].as_u64().unwrap() <= 1, "{s}");
    let (code, stdout, err) = run(&[&args[..], &["--time-limit", "1e9"]].concat());
    assert_eq!(code, 0, "{err}");
    assert_ne!(json(&stdout)["termination"], "time_limit");
}

#[test]
fn bad_synthesis_input_gets_one_line_errors() {
    let dir = scratch("bad");
    let p = small_problem(&dir);
    let out = dir.join("o").display().to_string();
    expect_error(
        &["synthesize", &p, "--method", "newton", "--out", &out],
        &["--method", "expected one of bb, sd, lbfgs, bfgs", "newton"],
    );
    expect_error(
        &["synthesize", &p, "--tol", "0", "--out", &out],
        &["--tol", "expected a finite number > 0"],
    );
    expect_error(&["synthesize", &p, "--tol=-1e-3", "--out", &out], &["--tol", "> 0"]);
    expect_error(
        &["synthesize", &p, "--rule", "sometimes", "--out", &out],
        &["--rule", "`abs`, `rel` or `stationary`"],
    );
    expect_error(&["synthesize", &p, "--max-iter", "0", "--out", &out], &["--max-iter"]);
    expect_error(
        &["synthesize", &p, "--time-limit", "0", "--out", &out],
        &["--time-limit", "expected a finite number of seconds > 0, found 0"],
    );
    expect_error(&["synthesize", &p, "--start", "9", "--out", &out], &["--start", "below 4"]);
    let bad_gain = dir.join("g.csv");
    std::fs::write(&bad_gain, "1,2,3\n4,5,6\n").unwrap();
    expect_error(
        &["synthesize", &p, "--init", &bad_gain.display().to_string(), "--out", &out],
        &["g.csv", "expected 27 columns, found 3 columns"],
    );
    expect_error(&["sweep", &p, "--methods", "bb,foo", "--out", &out], &["--methods", "foo"]);
    expect_error(&["sweep", &p, "--methods", "bb,bb", "--out", &out], &["--methods", "twice"]);
    // A mask that frees nothing.
    let zeros = dir.join("mask.csv");
    std::fs::write(&zeros, vec![vec!["0"; 27].join(","); 18].join("\n") + "\n").unwrap();
    let text =
        std::fs::read_to_string(&p)
            .unwrap()
            .replacen("rule = \"abs\"", &format!("rule = \"abs\"\nmask = \"{}\"", zeros.display()), 1);
    let masked = dir.join("masked.toml");
    std::fs::write(&masked, text).unwrap();
    expect_error(
        &["synthesize", &masked.display().to_string(), "--out", &out],
        &["synthesis.mask", "frees no entry"],
    );
}

/// The partial sibling folder `DIR/.o.partial-*` a run writes into until it is complete.
fn partial_run(dir: &Path) -> Option<PathBuf> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.file_name().unwrap().to_string_lossy().starts_with(".o.partial-"))
}

/// Waits (60 s at most) until the partial run in `dir` has `rows` lines of log.csv
/// (the header included); the lines seen.
fn wait_for_log_rows(dir: &Path, rows: usize) -> usize {
    let t0 = std::time::Instant::now();
    loop {
        let n = partial_run(dir)
            .and_then(|p| std::fs::read_to_string(p.join("log.csv")).ok())
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if n >= rows {
            return n;
        }
        assert!(t0.elapsed().as_secs() < 60, "no log rows after 60 s");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// Sends `child` SIGINT (what Ctrl-C sends) and waits: it must exit 2 within `seconds`;
/// its standard error.
fn interrupt_within(child: std::process::Child, seconds: f64) -> String {
    let sent = std::time::Instant::now();
    let status = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let output = child.wait_with_output().unwrap();
    assert!(
        sent.elapsed().as_secs_f64() < seconds,
        "it ran on for {:?} after SIGINT",
        sent.elapsed()
    );
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert_eq!(output.status.code(), Some(2), "stderr: {stderr}");
    stderr
}

#[test]
fn ctrl_c_keeps_the_log_and_writes_the_result() {
    let dir = scratch("int");
    let out = dir.join("o");
    // Steepest descent to a tight tolerance on IV-C runs for minutes unless stopped.
    let child = bin()
        .args([
            "synthesize",
            &problem("paper-openloop.toml"),
            "--method",
            "sd",
            "--rule",
            "rel",
            "--tol",
            "1e-15",
        ])
        .args(["--out", &out.display().to_string(), "--format", "json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let partial = || partial_run(&dir);
    let rows_seen = wait_for_log_rows(&dir, 6);
    let status = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let output = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    // Interrupted runs exit 2, as an interrupted sweep does, after writing everything.
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "stderr: {stderr}");
    assert!(
        stderr.contains("interrupted after iteration") && stderr.contains("gain.csv"),
        "{stderr}"
    );
    let s = json(&stdout);
    assert_eq!(s["termination"], "interrupted");
    let rows = std::fs::read_to_string(out.join("log.csv")).unwrap().lines().count();
    assert!(rows >= rows_seen);
    assert_eq!(rows as u64, s["iterations"].as_u64().unwrap() + 2);
    assert!(out.join("gain.csv").exists());
    assert!(partial().is_none(), "the interrupted run was committed whole");
    let summary = json(&std::fs::read_to_string(out.join("summary.json")).unwrap());
    assert_eq!(summary["run_id"], s["run_id"]);
}

/// Ctrl-C during `--certify`'s certificate ends it before its next Hessian-vector
/// product: the design is written whole, the summary says why it has no certificate, and
/// the message gives the command that certifies it.
#[test]
fn ctrl_c_during_the_certificate_keeps_the_design() {
    let dir = scratch("intcert");
    let out = dir.join("o");
    // Table I (its 40 starts) after one iteration: its certificate forms a 486-entry
    // Hessian from products over 40 starts (about 20 s).
    let t = problem("paper-table1.toml");
    let child = bin()
        .args(["synthesize", &t, "--method", "bfgs", "--max-iter", "1", "--certify"])
        .args(["--out", &out.display().to_string(), "--format", "json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The header and iterations 0 and 1: the design is done, the certificate runs.
    wait_for_log_rows(&dir, 3);
    std::thread::sleep(std::time::Duration::from_millis(300));
    let stderr = interrupt_within(child, 5.0);
    let last = stderr.trim().lines().last().unwrap();
    assert!(
        last.starts_with("error: solver: interrupted during the certificate, before its Hessian was formed: the design is in ")
            && last.contains(&format!("certify {t} --gain {}", out.join("gain.csv").display()))
            && last.contains(" --first-gradient "),
        "{stderr}"
    );
    let summary = json(&std::fs::read_to_string(out.join("summary.json")).unwrap());
    assert_eq!(summary["termination"], "max_iterations");
    assert!(summary["certificate"].is_null(), "{summary}");
    assert!(summary["certificate_error"].as_str().unwrap().contains("interrupted"));
    assert_eq!(summary["escapes"], serde_json::json!([]));
    assert!(out.join("gain.csv").exists() && partial_run(&dir).is_none());
}

/// Ctrl-C during `sweep --certify`'s certificates ends those in flight and those not
/// begun, each with the reason in certificates.csv; the designs and the summary stay.
#[test]
fn ctrl_c_during_a_sweeps_certificates_ends_them() {
    let dir = scratch("sweepcert");
    let out = dir.join("o");
    // 40 one-iteration designs in well under a second, then 40 certificates (about 13 s
    // on 2 cores).
    let child = bin()
        .args([
            "sweep",
            &problem("paper-table1.toml"),
            "--methods",
            "bfgs",
            "--max-iter",
            "1",
            "--certify",
        ])
        .args(["--out", &out.display().to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // summary.md is written when the designs are done, before the certificates begin.
    let t0 = std::time::Instant::now();
    while !out.join("summary.md").exists() {
        assert!(t0.elapsed().as_secs() < 60, "no summary after 60 s");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let stderr = interrupt_within(child, 5.0);
    assert!(stderr.contains("interrupted: rerun with --resume"), "{stderr}");
    let certificates = std::fs::read_to_string(out.join("certificates.csv")).unwrap();
    let rows: Vec<&str> = certificates.lines().skip(1).collect();
    assert_eq!(rows.len(), 40);
    // Each row a verdict (a certificate finished before the request) or the reason.
    let stopped = rows
        .iter()
        .filter(|r| r.contains("the certificate was stopped before its Hessian was formed"))
        .count();
    let verdicts = rows.iter().filter(|r| r.contains(",bfgs,not stationary,")).count();
    assert!(stopped > 0 && stopped + verdicts == 40, "{stopped} of 40 stopped:\n{certificates}");
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(summary.contains(&format!("{stopped} not certified")), "{summary}");
    assert_eq!(std::fs::read_to_string(out.join("runs.csv")).unwrap().lines().count(), 41);
}

/// An interrupted open-loop run writes its result and exits 2, as synthesize and sweep do.
#[test]
fn an_interrupted_openloop_writes_and_exits_2() {
    let dir = scratch("olint");
    let out = dir.join("o");
    // Steepest-descent shooting to a tight tolerance runs for minutes unless stopped.
    let child = bin()
        .args([
            "openloop",
            &problem("paper-openloop.toml"),
            "--method",
            "shooting",
            "--solver",
            "sd",
        ])
        .args(["--tol", "1e-15", "--max-iter", "10000000", "--out", &out.display().to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let status = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr
            .trim_end()
            .lines()
            .last()
            .is_some_and(|l| l.contains("interrupted after iteration")),
        "{stderr}"
    );
    let summary = json(&std::fs::read_to_string(out.join("summary.json")).unwrap());
    assert!(summary["termination"].as_str().unwrap().starts_with("interrupted"), "{summary}");
    assert!(out.join("inputs.csv").exists() && out.join("trajectory.csv").exists());
}

/// A run replaces its folder whole or not at all: a failed run leaves the previous one
/// as it was, and a folder holding files the command did not write is refused.
#[test]
fn run_folders_are_replaced_whole_or_not_at_all() {
    let dir = scratch("atomic");
    let out = dir.join("o");
    let out_s = out.display().to_string();
    let p = problem("two-masses.toml");
    let (code, _, err) = run(&["synthesize", &p, "--max-iter", "20", "--out", &out_s]);
    assert_eq!(code, 0, "{err}");
    let before = std::fs::read_to_string(out.join("summary.json")).unwrap();
    assert!(json(&before)["run_id"].is_string());
    let text = std::fs::read_to_string(problem("paper-table1.toml")).unwrap();
    let huge = dir.join("huge.toml");
    std::fs::write(&huge, text.replacen("state = 1.0", "state = 1e308", 1)).unwrap();
    let (code, _, err) = run(&["synthesize", &huge.display().to_string(), "--start", "0", "--out", &out_s]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("cost overflows") && err.lines().count() == 1, "{err}");
    assert_eq!(std::fs::read_to_string(out.join("summary.json")).unwrap(), before);
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".o."))
        .collect();
    assert!(leftovers.is_empty(), "a failed run with nothing of value leaves no partial folder");
    for (cmd, extra) in [
        ("synthesize", vec![]),
        ("openloop", vec![]),
        ("compare", vec!["--trials", "0", "--max-iter", "5"]),
    ] {
        let mine = dir.join(format!("mine-{cmd}"));
        std::fs::create_dir_all(&mine).unwrap();
        std::fs::write(mine.join("notes.txt"), "mine").unwrap();
        let mut args = vec![cmd, &p, "--out"];
        let m = mine.display().to_string();
        args.push(&m);
        args.extend(extra);
        expect_error(&args, &["--out", "holds `notes.txt`", "new or empty folder"]);
        assert_eq!(std::fs::read_to_string(mine.join("notes.txt")).unwrap(), "mine");
    }
}

#[test]
fn sweeps_are_deterministic_and_ordered() {
    let dir = scratch("sweep");
    let p = small_problem(&dir);
    let mut tables = Vec::new();
    for jobs in ["1", "2"] {
        let out = dir.join(format!("j{jobs}"));
        let (code, stdout, err) = run(&[
            "sweep",
            &p,
            "--methods",
            "bfgs,bb",
            "--jobs",
            jobs,
            "--max-iter",
            "30",
            "--out",
            &out.display().to_string(),
        ]);
        assert_eq!(code, 0, "{err}");
        assert!(stdout.contains("| median iterations |"), "{stdout}");
        assert!(out.join("summary.md").exists() && out.join("gains/start03-bb.csv").exists());
        tables.push(strip_seconds(&out.join("runs.csv")));
    }
    assert_eq!(tables[0], tables[1]);
    let order: Vec<(String, String)> = tables[0][1..]
        .iter()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_string(), f[3].to_string())
        })
        .collect();
    let expected: Vec<(String, String)> = (0..4)
        .flat_map(|s| ["bfgs", "bb"].map(|m| (s.to_string(), m.to_string())))
        .collect();
    assert_eq!(order, expected);
}

/// runs.csv without its wall-time column (and the row checksum, which covers it).
fn strip_seconds(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let t = head.iter().position(|h| *h == "seconds").unwrap();
    let c = head.iter().position(|h| *h == "checksum").unwrap();
    text.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != t && *i != c)
                .map(|(_, v)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// The Table I problem with 10 starts on a coarse grid.
fn ten_starts(dir: &Path) -> String {
    let text = std::fs::read_to_string(problem("paper-table1.toml")).unwrap();
    let text = text
        .replacen("spacing = 0.5", "spacing = 2.0", 1)
        .replacen("step = 0.01", "step = 0.05", 1);
    let p = dir.join("ten.toml");
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

#[test]
fn sharded_sweep_merges_into_the_single_run() {
    let dir = scratch("shards");
    let p = ten_starts(&dir);
    let common = ["--methods", "bfgs,bb", "--max-iter", "25", "--jobs", "1"];
    let single = dir.join("single").display().to_string();
    let (code, _, err) = run(&[&["sweep", &p, "--out", &single][..], &common[..]].concat());
    assert_eq!(code, 0, "{err}");
    let mut shards = Vec::new();
    for i in 0..4 {
        let out = dir.join(format!("shard{i}")).display().to_string();
        let shard = format!("{i}/4");
        let (code, _, err) = run(&[&["sweep", &p, "--out", &out, "--shard", &shard][..], &common[..]].concat());
        assert_eq!(code, 0, "{err}");
        shards.push(out);
    }
    let merged = dir.join("merged").display().to_string();
    let mut args = vec!["merge", "--out", &merged];
    args.extend(shards.iter().map(String::as_str));
    let (code, _, err) = run(&args);
    assert_eq!(code, 0, "{err}");
    let (a, b) = (
        strip_seconds(&dir.join("single/runs.csv")),
        strip_seconds(&dir.join("merged/runs.csv")),
    );
    assert_eq!(a.len(), 21, "header + 10 starts x 2 methods");
    assert_eq!(a, b);
    expect_error(&["sweep", &p, "--shard", "4/4", "--out", &merged], &["--shard", "I/N"]);
    // A missing shard is an error unless --allow-partial; a shard given twice or of
    // another count is refused.
    let partial = dir.join("partial").display().to_string();
    expect_error(
        &["merge", "--out", &partial, &shards[0], &shards[1], &shards[3]],
        &["command line: merge:", "designs present: shard(s) 2/4 not given", "--allow-partial"],
    );
    let (code, _, err) = run(&["merge", "--allow-partial", "--out", &partial, &shards[0], &shards[1], &shards[3]]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning:") && err.contains("2/4"), "{err}");
    expect_error(&["merge", "--out", &partial, &shards[0], &shards[0]], &["shard 0/4 is given twice"]);
    let other = dir.join("other").display().to_string();
    let (code, _, err) = run(&[&["sweep", &p, "--out", &other, "--shard", "0/2"][..], &common[..]].concat());
    assert_eq!(code, 0, "{err}");
    expect_error(
        &["merge", "--out", &partial, &shards[1], &other],
        &["shard", "expected a shard of 4", "0/2"],
    );
}

#[test]
fn a_killed_sweep_resumes_to_the_same_rows() {
    let dir = scratch("resume");
    let p = ten_starts(&dir);
    let common = ["--methods", "bfgs", "--max-iter", "60", "--jobs", "1"];
    let whole = dir.join("whole").display().to_string();
    let (code, _, err) = run(&[&["sweep", &p, "--out", &whole][..], &common[..]].concat());
    assert_eq!(code, 0, "{err}");
    let out = dir.join("killed");
    let out_s = out.display().to_string();
    let mut child = bin()
        .args([&["sweep", &p, "--out", &out_s][..], &common[..]].concat())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let runs = out.join("runs.csv");
    let t0 = std::time::Instant::now();
    loop {
        let rows = std::fs::read_to_string(&runs).map(|t| t.lines().count()).unwrap_or(0);
        if rows >= 4 {
            break;
        }
        assert!(t0.elapsed().as_secs() < 120, "no rows after 120 s");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL: no chance to clean up
    child.wait().unwrap();
    let partial = std::fs::read_to_string(&runs).unwrap().lines().count();
    // A torn last line, as a crash mid-write leaves it.
    let mut text = std::fs::read_to_string(&runs).unwrap();
    text.push_str("3,2.0,");
    std::fs::write(&runs, text).unwrap();
    let (code, stdout, err) = run(&[&["sweep", &p, "--out", &out_s, "--resume"][..], &common[..]].concat());
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("will be run again"), "the torn row is reported: {err}");
    assert!(stdout.contains("designs kept from the previous run"), "{stdout}");
    assert!(partial < 11, "the kill came before the end ({partial} lines)");
    assert_eq!(strip_seconds(&runs), strip_seconds(&dir.join("whole/runs.csv")));
}

#[test]
fn bad_openloop_options_get_one_line_errors_and_shooting_writes_its_log() {
    let dir = scratch("olbad");
    let out = dir.join("o").display().to_string();
    let p = problem("paper-openloop.toml");
    let shoot = |extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = ["openloop", &p, "--method", "shooting", "--out", &out]
            .iter()
            .map(|s| s.to_string())
            .collect();
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };
    let check = |extra: &[&str], needles: &[&str]| {
        let args = shoot(extra);
        let refs: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        expect_error(&refs, needles);
    };
    check(&["--solver", "bfgs"], &["--solver", "lbfgs-inplace"]);
    check(&["--solver", "newton"], &["--solver", "newton"]);
    check(&["--coordinates", "polar"], &["--coordinates", "riccati", "polar"]);
    check(&["--memory", "0"], &["--memory"]);
    check(&["--tol=-1"], &["--tol"]);
    // A short capped run writes the inputs, the trajectory and one log row per iteration plus the start.
    let (code, stdout, err) = run(&shoot(&["--max-iter", "5", "--format", "json"])
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>());
    assert_eq!(code, 0, "{err}");
    let s = json(&stdout);
    assert_eq!(s["termination"], "max_iterations");
    let log = std::fs::read_to_string(dir.join("o/log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 1 + 5, "{log}");
}

#[test]
fn a_design_the_machine_cannot_hold_is_refused_at_once_with_an_estimate() {
    // 200 robots in 3-D: K has 1200 x 1800 = 2.16e6 entries; dense bfgs would store a
    // 2.16e6 x 2.16e6 inverse Hessian (37 TB). Refused before the plant is sampled.
    let dir = scratch("huge");
    let text = std::fs::read_to_string(problem("team12-ring.toml"))
        .unwrap()
        .replacen("robots = 12", "robots = 200", 1)
        .replacen("dim = 2", "dim = 3", 1)
        .replacen("mask = \"graph\"", "mask = \"full\"", 1);
    let p = dir.join("huge.toml");
    std::fs::write(&p, text).unwrap();
    let p = p.display().to_string();
    let out = dir.join("o").display().to_string();
    let t = std::time::Instant::now();
    expect_error(
        &["synthesize", &p, "--out", &out],
        &[
            "problem: memory: this run needs about",
            "TB",
            "bfgs's memory for 2160000 gain entries",
            "--method lbfgs",
        ],
    );
    assert!(t.elapsed().as_secs_f64() < 5.0, "took {:?}", t.elapsed());
    assert!(!dir.join("o").exists(), "nothing is written for a refused run");
}

/// A problem that fits but whose every evaluation is long says so before the first one.
#[test]
fn a_long_evaluation_is_announced_before_it_starts() {
    let dir = scratch("long");
    let text = std::fs::read_to_string(problem("team12-ring.toml"))
        .unwrap()
        .replacen("robots = 12", "robots = 200", 1)
        .replacen("dim = 2", "dim = 3", 1);
    let p = dir.join("long.toml");
    std::fs::write(&p, text).unwrap();
    let out = dir.join("o").display().to_string();
    let mut child = bin()
        .args([
            "synthesize",
            &p.display().to_string(),
            "--method",
            "lbfgs",
            "--max-iter",
            "1",
            "--out",
            &out,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut first = String::new();
    std::io::BufRead::read_line(&mut stderr, &mut first).unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        first.starts_with("note: one cost-and-gradient evaluation of this problem (1800 states") && first.contains("is estimated at"),
        "{first}"
    );
}

#[test]
fn options_that_do_nothing_for_a_command_are_refused() {
    let dir = scratch("fmt");
    let out = dir.join("o").display().to_string();
    let p = problem("two-masses.toml");
    expect_error(
        &["synthesize", &p, "--format", "csv", "--out", &out],
        &["--format", "table or json", "log.csv"],
    );
    expect_error(
        &["openloop", &p, "--format", "csv", "--out", &out],
        &["--format", "table or json", "inputs.csv"],
    );
    expect_error(
        &["synthesize", &p, "--method", "bfgs", "--line-search", "hager-zhang", "--out", &out],
        &["--line-search", "sd and lbfgs", "its own More-Thuente"],
    );
    expect_error(
        &["synthesize", &p, "--method", "bb", "--memory", "5", "--out", &out],
        &["--memory", "L-BFGS memory", "bb has none"],
    );
    assert!(!dir.join("o").exists());
}

/// `synthesize ... --out DIR/TAG --format json`: the summary and the log's first J.
fn synthesize_json(dir: &Path, tag: &str, args: &[&str]) -> (serde_json::Value, f64) {
    let out = dir.join(tag).display().to_string();
    let (code, stdout, err) = run(&[&["synthesize"][..], args, &["--out", &out, "--format", "json"][..]].concat());
    assert_eq!(code, 0, "{tag}: {err}");
    let log = std::fs::read_to_string(dir.join(tag).join("log.csv")).unwrap();
    let j0 = log.lines().nth(1).unwrap().split(',').nth(1).unwrap().parse().unwrap();
    (json(&stdout), j0)
}

/// argmin's Hager-Zhang path (bracketed by ours) finishes Table I start 0 for sd and
/// lbfgs and improves on K = 0; `sd` on Figure 1 start 3 hands back no worse a J than
/// it started from.
#[test]
fn hager_zhang_finishes_and_sd_never_returns_worse_than_its_start() {
    let dir = scratch("hz");
    let t1 = problem("paper-table1.toml");
    for m in ["sd", "lbfgs"] {
        let (s, j0) = synthesize_json(&dir, m, &[&t1, "--method", m, "--line-search", "hager-zhang", "--start", "0"]);
        let j = s["J"].as_f64().unwrap();
        assert!(j < 0.05 * j0, "{m}: J {j} from {j0}");
        assert_ne!(s["termination"], "line_search_failed", "{m}: {s}");
    }
    let (s, j0) = synthesize_json(&dir, "sd3", &[&problem("paper-fig1.toml"), "--method", "sd", "--start", "3"]);
    assert!(s["J"].as_f64().unwrap() <= j0, "{s}");
}

/// A cost that overflows f64 is reported as such, never as a diverging closed loop.
#[test]
fn an_overflowing_cost_is_not_called_divergence() {
    let dir = scratch("overflow");
    let text = std::fs::read_to_string(problem("paper-table1.toml")).unwrap();
    let p = dir.join("huge.toml");
    std::fs::write(&p, text.replacen("state = 1.0", "state = 1e308", 1)).unwrap();
    let p = p.display().to_string();
    let (code, stdout, err) = run(&["eval", &p, "--start", "0", "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    let e = json(&stdout);
    assert_eq!((e["diverged"].as_bool(), e["overflow"].as_bool()), (Some(false), Some(true)), "{e}");
    let out = dir.join("o").display().to_string();
    expect_error(
        &["synthesize", &p, "--start", "0", "--out", &out],
        &["cost overflows", "does not diverge"],
    );
}

#[test]
fn a_sweep_asking_for_absurd_parallelism_is_refused() {
    let dir = scratch("jobs");
    let p = small_problem(&dir);
    let out = dir.join("o").display().to_string();
    expect_error(
        &["sweep", &p, "--jobs", "100000", "--out", &out],
        &["command line: --jobs: expected 0 (one per core) to", "per core", "found 100000"],
    );
    assert!(!dir.join("o").exists(), "nothing is written for a refused sweep");
}

#[test]
fn a_design_returns_its_best_iterate_when_the_last_step_climbs() {
    // The case: sd on Figure 1 start 3 climbs 2141 -> 230.5 -> 1.2e8 before its
    // line search fails; the design is the best iterate, and says so.
    let dir = scratch("best");
    let out = dir.join("o").display().to_string();
    let (code, stdout, err) = run(&[
        "synthesize",
        &problem("paper-fig1.toml"),
        "--method",
        "sd",
        "--start",
        "3",
        "--out",
        &out,
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let log = std::fs::read_to_string(dir.join("o/log.csv")).unwrap();
    let costs: Vec<f64> = log.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    let j = v["J"].as_f64().unwrap();
    let best = costs.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(j <= costs[0], "J = {j} above the start {}", costs[0]);
    assert!((j - best).abs() <= 1e-12 * best, "J = {j}, best logged {best}");
    if costs.last().unwrap() > &best {
        assert!(v["last"]["J"].as_f64().unwrap() > j, "{v}");
        assert!(v["returned_iteration"].as_u64().unwrap() < v["iterations"].as_u64().unwrap());
    }
    // The gain file is the returned design.
    let (code, stdout, _) = run(&[
        "eval",
        &problem("paper-fig1.toml"),
        "--gain",
        &format!("{out}/gain.csv"),
        "--start",
        "3",
        "--format",
        "json",
    ]);
    assert_eq!(code, 0);
    let e: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(e["J"].as_f64().unwrap(), j);
}

#[test]
fn the_papers_figures_are_found_from_any_folder() {
    // Run from a folder without baselines/: the built-in copy of baselines/paper.csv.
    let dir = scratch("elsewhere");
    let p = small_problem(&dir);
    let out = dir.join("o").display().to_string();
    let output = bin()
        .current_dir(&dir)
        .args(["sweep", &p, "--methods", "bb", "--max-iter", "3", "--jobs", "1", "--out", &out])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{err}");
    assert!(!err.contains("warning"), "{err}");
    let md = std::fs::read_to_string(dir.join("o/summary.md")).unwrap();
    assert!(md.contains("82.09"), "the paper's Table I bb mean cost beside ours: {md}");
}

/// The fault-injection sweep: 20 designs of about 0.15 s each.
const SLOW: [&str; 10] = [
    "--methods",
    "bfgs,bb",
    "--rule",
    "rel",
    "--tol",
    "1e-12",
    "--max-iter",
    "600",
    "--jobs",
    "1",
];

/// Every row of `dir/runs.csv` is reproduced by `eval` of its gain file.
fn gains_reproduce_rows(p: &str, dir: &Path) {
    let text = std::fs::read_to_string(dir.join("runs.csv")).unwrap();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (start, method, j) = (f[0], f[3], f[4].parse::<f64>().unwrap());
        let gain = dir
            .join("gains")
            .join(format!("start{:02}-{method}.csv", start.parse::<usize>().unwrap()));
        let (code, stdout, err) = run(&[
            "eval",
            p,
            "--gain",
            &gain.display().to_string(),
            "--start",
            start,
            "--format",
            "json",
        ]);
        assert_eq!(code, 0, "{err}");
        let again = json(&stdout)["J"].as_f64().unwrap();
        assert!(
            ((again - j) / j).abs() <= 1e-12,
            "start {start} {method}: row J {j}, gain file J {again}"
        );
    }
}

#[test]
fn seeded_kills_then_resume_give_the_clean_sweep() {
    let dir = scratch("kills");
    let p = ten_starts(&dir);
    let clean = dir.join("clean");
    let (code, _, err) = run(&[&["sweep", &p, "--out", &clean.display().to_string()][..], &SLOW[..]].concat());
    assert_eq!(code, 0, "{err}");
    let out = dir.join("killed");
    let out_s = out.display().to_string();
    // Kill moments from a fixed linear congruential stream: the same test every run,
    // moments spread over the sweep (rows finish every ~0.15 s).
    let mut state: u64 = 20261217;
    let mut kills = 0;
    for round in 0..5 {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let delay = 60 + (state >> 33) % 900;
        let mut args = vec!["sweep", &p, "--out", &out_s];
        if round > 0 {
            args.push("--resume");
        }
        let mut child = bin()
            .args([&args[..], &SLOW[..]].concat())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL: no chance to clean up
            kills += 1;
        }
        child.wait().unwrap();
    }
    assert!(kills >= 2, "rounds were killed mid-sweep ({kills})");
    let (code, _, err) = run(&[&["sweep", &p, "--out", &out_s, "--resume"][..], &SLOW[..]].concat());
    assert_eq!(code, 0, "{err}");
    assert_eq!(strip_seconds(&out.join("runs.csv")), strip_seconds(&clean.join("runs.csv")));
    gains_reproduce_rows(&p, &out);
}

#[test]
fn resume_of_another_sweep_is_refused_and_a_corrupted_row_is_rerun() {
    let dir = scratch("identity");
    let p = ten_starts(&dir);
    let out = dir.join("a");
    let out_s = out.display().to_string();
    let common = ["--methods", "bfgs", "--max-iter", "60", "--jobs", "1"];
    let (code, _, err) = run(&[&["sweep", &p, "--out", &out_s][..], &common[..]].concat());
    assert_eq!(code, 0, "{err}");
    let clean = strip_seconds(&out.join("runs.csv"));
    // Another problem, other settings, other methods, another shard: refused, nothing written.
    let fig1 = problem("paper-fig1.toml");
    let resume = |extra: &[&str]| -> Vec<String> {
        [&["sweep", &p, "--out", &out_s, "--resume"][..], extra]
            .concat()
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let as_str = |v: &[String]| -> Vec<String> { v.to_vec() };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            as_str(
                &[&["sweep", &fig1, "--out", &out_s, "--resume"][..], &common[..]]
                    .concat()
                    .iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>(),
            ),
            "sweep.json: problem: --resume continues the same sweep",
        ),
        (
            resume(&["--methods", "bfgs", "--max-iter", "60", "--jobs", "1", "--tol", "1e-2"]),
            "sweep.json: settings:",
        ),
        (
            resume(&["--methods", "bb", "--max-iter", "60", "--jobs", "1"]),
            "sweep.json: methods:",
        ),
        (
            resume(&["--methods", "bfgs", "--max-iter", "60", "--jobs", "1", "--shard", "0/2"]),
            "sweep.json: shard:",
        ),
    ];
    for (args, needle) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, _, err) = run(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle) && err.lines().count() == 1, "{args:?}: {err}");
        assert_eq!(strip_seconds(&out.join("runs.csv")), clean, "{args:?} changed the folder");
    }
    // A plausible hand edit of a kept row's J: detected by its checksum, named, rerun.
    let runs = out.join("runs.csv");
    let text = std::fs::read_to_string(&runs).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut f: Vec<String> = lines[3].split(',').map(String::from).collect();
    f[4] = "1.0".into();
    lines[3] = f.join(",");
    std::fs::write(&runs, lines.join("\n") + "\n").unwrap();
    let (code, _, err) = run(&[&["sweep", &p, "--out", &out_s, "--resume"][..], &common[..]].concat());
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("line 4: start 2, bfgs: the row does not match its checksum"), "{err}");
    assert_eq!(strip_seconds(&runs), clean);
    gains_reproduce_rows(&p, &out);
}

#[test]
fn a_second_writer_is_refused_at_once() {
    let dir = scratch("lock");
    let p = ten_starts(&dir);
    let out = dir.join("a");
    let out_s = out.display().to_string();
    let mut first = bin()
        .args([&["sweep", &p, "--out", &out_s][..], &SLOW[..]].concat())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let lock = out.join("sweep.lock");
    let t0 = std::time::Instant::now();
    while !std::fs::read_to_string(&lock).is_ok_and(|t| t.contains("pid")) {
        assert!(t0.elapsed().as_secs() < 60, "no lock after 60 s");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let (code, _, err) = run(&[&["sweep", &p, "--out", &out_s][..], &SLOW[..]].concat());
    let still_running = first.try_wait().unwrap().is_none();
    first.kill().unwrap();
    first.wait().unwrap();
    assert!(still_running, "the first sweep ended before the second was tried");
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("another sweep (pid ") && err.contains("is writing to this folder") && err.lines().count() == 1,
        "{err}"
    );
    // Once the holder is gone (killed: the OS drops its lock), the folder is free again.
    let (code, _, err) = run(&[&["sweep", &p, "--out", &out_s, "--resume"][..], &SLOW[..]].concat());
    assert_eq!(code, 0, "{err}");
}

/// `sweep --certify`: every finished design gets the verdict `certify` gives its gain
/// (against the design's first gradient), and runs.csv's verdict column (the Hessian
/// formed only for stationary designs) is the same verdict. At a loose rule (40
/// iterations) and a tight one (where designs are stationary, so the Hessian path runs).
#[test]
fn a_certified_sweep_gives_every_design_the_verdict_certify_gives() {
    let dir = scratch("certify");
    let p = small_problem(&dir);
    let mut verdicts = std::collections::BTreeSet::new();
    for (tag, stop) in [
        ("loose", &["--max-iter", "40"][..]),
        ("tight", &["--rule", "rel", "--tol", "1e-14", "--max-iter", "400"][..]),
    ] {
        let out = dir.join(tag);
        let out_s = out.display().to_string();
        let (code, stdout, err) = run(&[
            &["sweep", &p, "--methods", "bfgs", "--jobs", "1", "--out", &out_s, "--certify"][..],
            stop,
        ]
        .concat());
        assert_eq!(code, 0, "{err}");
        assert!(stdout.contains("Certificates ("), "{stdout}");
        let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(summary.contains("Verdicts (") && summary.contains("bfgs: "), "{summary}");
        let text = std::fs::read_to_string(out.join("certificates.csv")).unwrap();
        let rows: Vec<Vec<&str>> = text.lines().skip(1).map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), 4, "{text}");
        let runs = std::fs::read_to_string(out.join("runs.csv")).unwrap();
        let header: Vec<&str> = runs.lines().next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let runs: Vec<Vec<&str>> = runs.lines().skip(1).map(|l| l.split(',').collect()).collect();
        for (f, r) in rows.iter().zip(&runs) {
            assert_eq!((f[0], f[2]), (r[0], r[col("verdict")]), "{tag}: runs.csv and certificates.csv");
            verdicts.insert(f[2].to_string());
            let gain = out
                .join("gains")
                .join(format!("start{:02}-bfgs.csv", f[0].parse::<usize>().unwrap()));
            let first = r[col("gradient_norm")].parse::<f64>().unwrap() / r[col("relative_gradient")].parse::<f64>().unwrap();
            let (code, stdout, err) = run(&[
                "certify",
                &p,
                "--gain",
                &gain.display().to_string(),
                "--start",
                f[0],
                "--first-gradient",
                &format!("{first:?}"),
                "--format",
                "json",
            ]);
            assert_eq!(code, 0, "{err}");
            let c = json(&stdout);
            assert_eq!(c["verdict"], f[2], "{tag}: start {}", f[0]);
            assert_eq!(
                c["lambda_min"].as_f64().unwrap(),
                f[5].parse::<f64>().unwrap(),
                "{tag}: start {}",
                f[0]
            );
            // The certificate's measured errors and excited directions, as certify gives them.
            let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
            for name in ["excited", "lambda_min_excited", "gradient_round_off", "hessian_asymmetry"] {
                let at = head
                    .iter()
                    .position(|h| *h == name)
                    .unwrap_or_else(|| panic!("{name} missing: {head:?}"));
                assert_eq!(
                    c[name].as_f64(),
                    f[at].parse::<f64>().ok().filter(|x| x.is_finite()),
                    "{tag}: {name}"
                );
            }
        }
    }
    assert!(
        verdicts.contains("not stationary") && verdicts.len() >= 2,
        "both paths: {verdicts:?}"
    );
}

/// `synthesize --certify` leaves a saddle: on Table I start 0 BFGS at a tight rule ends
/// at a saddle (5 negative eigenvalues, lambda_min about -0.0057); the restart along its
/// negative curvature ends lower, is logged and recorded, and the final certificate is
/// the one `certify` gives the final gain. With `--escapes 0` the saddle is the design.
#[test]
fn a_saddle_is_left_along_its_negative_curvature() {
    let dir = scratch("escape");
    let p = format!("{}/problems/paper-table1.toml", env!("CARGO_MANIFEST_DIR"));
    let tight = ["--start", "0", "--rule", "rel", "--tol", "1e-14", "--max-iter", "300", "--certify"];
    let stay = dir.join("stay").display().to_string();
    let (code, _, err) = run(&[&["synthesize", &p, "--out", &stay, "--escapes", "0"][..], &tight[..]].concat());
    assert_eq!(code, 0, "{err}");
    let saddle = json(&std::fs::read_to_string(dir.join("stay/summary.json")).unwrap());
    assert_eq!(saddle["certificate"]["verdict"], "saddle", "{saddle}");
    assert!(saddle["certificate"]["lambda_min"].as_f64().unwrap() < 0.0);
    let out = dir.join("go").display().to_string();
    let (code, stdout, err) = run(&[&["synthesize", &p, "--out", &out][..], &tight[..]].concat());
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("escape       saddle J = "), "{stdout}");
    let s = json(&std::fs::read_to_string(dir.join("go/summary.json")).unwrap());
    let e = &s["escapes"][0];
    let j_saddle = saddle["J"].as_f64().unwrap();
    assert!((e["saddle_cost"].as_f64().unwrap() - j_saddle).abs() <= 1e-12 * j_saddle, "{e}");
    assert!(e["stepped_cost"].as_f64().unwrap() < j_saddle && e["cost"].as_f64().unwrap() <= e["stepped_cost"].as_f64().unwrap());
    assert!(s["J"].as_f64().unwrap() < j_saddle - 1e-3, "{s}");
    let log = std::fs::read_to_string(dir.join("go/log.csv")).unwrap();
    assert!(log.contains("escape 1"), "the restart's rows are tagged");
    let (code, stdout, err) = run(&[
        "certify",
        &p,
        "--gain",
        &format!("{out}/gain.csv"),
        "--start",
        "0",
        "--first-gradient",
        &format!(
            "{:?}",
            log.lines().nth(1).unwrap().split(',').nth(2).unwrap().parse::<f64>().unwrap()
        ),
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let c = json(&stdout);
    assert_eq!(c["verdict"], s["certificate"]["verdict"]);
    assert_eq!(c["lambda_min"], s["certificate"]["lambda_min"]);
    let (code, _, err) = run(&["synthesize", &p, "--start", "0", "--escapes", "2", "--out", &stay]);
    assert_eq!(code, 2);
    assert!(err.contains("--escapes") && err.contains("add --certify"), "{err}");
}

/// summary.json records the run's settings, its solver constants in the form of a
/// `[solver]` table: the file's table and flags applied, and pasted back into a problem
/// file (as TOML) the same constants rerun the same design.
#[test]
fn the_summary_records_the_settings_as_a_solver_table_that_reruns_the_design() {
    let dir = scratch("settings");
    let text = std::fs::read_to_string(problem("two-masses.toml"))
        .unwrap()
        .replace("\"two-masses/", &format!("\"{}/", problem("two-masses")));
    let first = dir.join("first.toml");
    std::fs::write(
        &first,
        format!("{text}\n[solver]\nmemory = 4\n[solver.newton_tr]\nmax_cg = 2\nfirst_radius = 0.02\n"),
    )
    .unwrap();
    let out = dir.join("a").display().to_string();
    let args = [
        "--method",
        "lbfgs-inplace",
        "--max-iter",
        "30",
        "--gradient-tol",
        "1e-7",
        "--format",
        "json",
    ];
    let (code, stdout, err) = run(&[
        &["synthesize", &first.display().to_string(), "--out", &out][..],
        &args,
        &["--memory", "6"],
    ]
    .concat());
    assert_eq!(code, 0, "{err}");
    let a = json(&stdout);
    let st = &a["settings"];
    assert_eq!(st["rule"], "rel");
    assert_eq!(st["max_iter"], 30);
    assert_eq!(st["gradient_tolerance"], 1e-7);
    assert_eq!(st["solver"]["memory"], 6, "the flag wins over the file");
    assert_eq!(st["solver"]["newton_tr"]["max_cg"], 2);
    assert_eq!(st["solver"]["newton_tr"]["first_radius"], 0.02);
    assert_eq!(st["solver"]["gauss_newton"]["max_cg"], 250, "absent keys are the defaults");
    // The recorded table, written back as TOML, is the same run.
    let table: toml::Table = serde_json::from_value(st["solver"].clone()).unwrap();
    let second = dir.join("second.toml");
    std::fs::write(
        &second,
        format!(
            "{text}\n{}",
            toml::to_string(&toml::Table::from_iter([("solver".to_string(), toml::Value::Table(table))])).unwrap()
        ),
    )
    .unwrap();
    let out_b = dir.join("b").display().to_string();
    let (code, stdout, err) = run(&[&["synthesize", &second.display().to_string(), "--out", &out_b][..], &args].concat());
    assert!(std::fs::read_to_string(&second).unwrap().contains("memory = 6"));
    assert_eq!(code, 0, "{err}");
    let b = json(&stdout);
    assert_eq!(b["settings"], a["settings"]);
    assert_eq!((&b["J"], &b["iterations"]), (&a["J"], &a["iterations"]));
    assert_eq!(
        std::fs::read_to_string(dir.join("a/gain.csv")).unwrap(),
        std::fs::read_to_string(dir.join("b/gain.csv")).unwrap()
    );
}

/// COMPleib problem files say `[solver] scale = "log"`: the minimiser runs on ln J. On
/// AC11 (open-loop abscissa 5.45, J_h = 2.3e47 at K = 0) bfgs from K = 0 ends at
/// J_h = 3.0089 on ln J and at 27.42 on J (`--scale linear`); the log and the summary
/// stay in J, summary.json says which scale ran, and a bad value is a one-line error
/// naming the flag or the file's field.
#[test]
fn the_log_scale_designs_from_k_zero_on_a_strongly_unstable_plant() {
    let dir = scratch("scale");
    let p = problem("compleib/AC11.toml");
    let design = |extra: &[&str], tag: &str| {
        let out = dir.join(tag).display().to_string();
        let (code, stdout, err) = run(&[&["synthesize", &p, "--out", &out, "--format", "json"][..], extra].concat());
        assert_eq!(code, 0, "{err}");
        let s = json(&stdout);
        let log = std::fs::read_to_string(dir.join(tag).join("log.csv")).unwrap();
        (s, log)
    };
    let (log, rows) = design(&[], "log");
    let (linear, _) = design(&["--scale", "linear"], "linear");
    let (flag, _) = design(&["--scale", "log"], "flag");
    assert_eq!(log["settings"]["solver"]["scale"], "log", "{log}");
    assert_eq!(linear["settings"]["solver"]["scale"], "linear", "{linear}");
    assert_eq!(flag["J"], log["J"]);
    let (jl, jg) = (linear["J"].as_f64().unwrap(), log["J"].as_f64().unwrap());
    assert!(jl > 27.0 && jg < 3.01 && jg > 2.29, "linear {jl}, log {jg}");
    // The log's first row is J at K = 0 itself, not its logarithm.
    let first: f64 = rows.lines().nth(1).unwrap().split(',').nth(1).unwrap().parse().unwrap();
    assert!(first > 1e40, "{first}");
    let out = dir.join("bad").display().to_string();
    expect_error(
        &["synthesize", &p, "--scale", "cubic", "--out", &out],
        &["--scale", "expected `linear` or `log`, found `cubic`"],
    );
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains("scale = \"log\""));
    let bad = dir.join("ac11-bad.toml");
    std::fs::write(&bad, text.replace("scale = \"log\"", "scale = \"cubic\"")).unwrap();
    expect_error(
        &["synthesize", &bad.display().to_string(), "--out", &out],
        &["ac11-bad.toml", "solver.scale", "expected `linear` or `log`"],
    );
}
