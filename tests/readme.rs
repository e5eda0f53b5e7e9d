//! The README's example outputs are what the commands print: every `$ cargo run
//! --release -- ARGS` line in a README code block is run (as `trajbench ARGS`, from the
//! repository root) and its output compared with the lines shown under it (numbers to
//! 1e-12 of the row's largest, as another CPU's rounding differs in the last digits).

use std::path::PathBuf;
use std::process::Command;

/// Equal text, numbers equal to 1e-12 of the row's largest (a part that is round-off of
/// zero, like the rigidity term at the goal, differs in every digit between CPUs).
fn same(shown: &str, printed: &str) -> bool {
    let (a, b): (Vec<&str>, Vec<&str>) = (shown.split(',').collect(), printed.split(',').collect());
    let scale = a
        .iter()
        .chain(&b)
        .filter_map(|x| x.trim().parse::<f64>().ok())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    a.len() == b.len()
        && a.iter()
            .zip(&b)
            .all(|(x, y)| match (x.trim().parse::<f64>(), y.trim().parse::<f64>()) {
                (Ok(u), Ok(v)) => (u - v).abs() <= 1e-12 * scale,
                _ => x.trim() == y.trim(),
            })
}

#[test]
fn readme_example_outputs_are_what_the_commands_print() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let lines: Vec<&str> = readme.lines().collect();
    let mut checked = 0;
    for (i, line) in lines.iter().enumerate() {
        let Some(args) = line.trim_start().strip_prefix("$ cargo run --release -- ") else {
            continue;
        };
        let shown: Vec<&str> = lines[i + 1..]
            .iter()
            .take_while(|l| !l.trim_start().starts_with("```") && !l.trim_start().starts_with("$ "))
            .map(|l| l.trim())
            .collect();
        let out = Command::new(env!("CARGO_BIN_EXE_trajbench"))
            .args(args.split_whitespace())
            .current_dir(&root)
            .output()
            .unwrap();
        assert!(out.status.success(), "`{args}`: {}", String::from_utf8_lossy(&out.stderr));
        let printed = String::from_utf8_lossy(&out.stdout);
        let printed: Vec<&str> = printed.lines().map(str::trim).collect();
        assert_eq!(shown.len(), printed.len(), "`{args}` prints {printed:?}, README shows {shown:?}");
        for (s, p) in shown.iter().zip(&printed) {
            assert!(same(s, p), "`{args}`: README shows `{s}`, the command prints `{p}`");
        }
        checked += 1;
    }
    assert!(checked >= 1, "no example output found in README.md");
}
