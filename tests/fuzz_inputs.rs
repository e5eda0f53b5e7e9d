//! Property tests: random and mutated problem files and gain files give a value or an
//! error, never a panic (and never an unbounded allocation).

use proptest::prelude::*;
use std::path::Path;
use trajbench::problem::{gain_file, Problem};

/// The Table I file on a coarse grid (800 steps), so that loaded mutants are also evaluated.
fn base_text() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/paper-table1.toml"))
        .unwrap()
        .replacen("step = 0.01", "step = 0.05", 1)
}

/// Loads `text` and, when it loads and is small, builds the objective and evaluates K = 0.
fn exercise(text: &str) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems");
    if let Ok(s) = Problem::from_toml(text, "fuzz.toml", &dir) {
        // The [solver] table is checked when it becomes settings: a value or an error.
        let _ = trajbench::synthesis::settings_of(&s);
        if s.steps() <= 2_000 && s.nx() <= 60 && s.starts.len() <= 50 {
            if let Ok(fb) = s.feedback(Some(0)) {
                let _ = fb.breakdown(&trajbench::linalg::ColMat::zeros(s.nu(), s.nx()));
            } else if let Ok(fb) = s.dynamics_feedback(Some(0)) {
                // A [dynamics] plant: the cost through its formulas under RK4.
                let _ = fb.breakdown(&trajbench::linalg::ColMat::zeros(s.nu(), s.ny()));
            }
        }
    }
}

/// Values that break naive validation.
fn nasty() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("0".to_string()),
        Just("-1".to_string()),
        Just("1e308".to_string()),
        Just("-1e-308".to_string()),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("\"x\"".to_string()),
        Just("[]".to_string()),
        Just("[[]]".to_string()),
        Just("[[0, 9]]".to_string()),
        Just("[1e-300, 1.0]".to_string()),
        Just("true".to_string()),
        Just("1e-12".to_string()),
        Just("4294967297".to_string()),
        (-1e6f64..1e6).prop_map(|v| format!("{v}")),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Replace the value of one `key = value` line with a nasty one.
    #[test]
    fn mutated_values_never_panic(line in 0usize..60, value in nasty()) {
        let text = base_text();
        let lines: Vec<&str> = text.lines().collect();
        let candidates: Vec<usize> = (0..lines.len()).filter(|&i| lines[i].contains(" = ") && !lines[i].trim_start().starts_with('#')).collect();
        let i = candidates[line % candidates.len()];
        let key = lines[i].split(" = ").next().unwrap();
        let mut out: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
        out[i] = format!("{key} = {value}");
        exercise(&out.join("\n"));
    }

    /// Delete, duplicate or truncate a random span of the file.
    #[test]
    fn mangled_text_never_panics(a in 0usize..2000, len in 0usize..200, op in 0u8..3) {
        let text = base_text();
        let a = a.min(text.len());
        let b = (a + len).min(text.len());
        let (a, b) = (floor_char(&text, a), floor_char(&text, b));
        let mangled = match op {
            0 => format!("{}{}", &text[..a], &text[b..]),
            1 => format!("{}{}{}", &text[..b], &text[a..b], &text[b..]),
            _ => text[..a].to_string(),
        };
        exercise(&mangled);
    }

    /// Random gain-file text of the right and the wrong shape.
    #[test]
    fn gain_files_never_panic(rows in 0usize..5, cols in 0usize..5, cells in proptest::collection::vec("[-+0-9.eEinfa ]{0,8}", 0..30)) {
        let mut text = String::new();
        for r in 0..rows {
            let row: Vec<&str> = (0..cols).map(|c| cells.get(r * cols + c).map_or("1", |s| s.as_str())).collect();
            text.push_str(&row.join(","));
            text.push('\n');
        }
        let _ = gain_file::parse_matrix(&text, "g.csv", 2, 3);
    }
}

/// A `[dynamics]` file with `f[1] = formula`, on a short grid.
fn dynamics_text(formula: &str) -> String {
    format!(
        "name = \"fuzz\"\n[dynamics]\nstates = [\"x\", \"v\"]\ninputs = [\"u\"]\nf = [\"v\", {formula:?}]\nparameters = {{ k = 2.0 }}\n\
         [[starts]]\nkind = \"states\"\nstates = [[0.1, 0.0]]\n[cost]\nstate = 1.0\ninput = 1.0\n[time]\nhorizon = 0.5\nstep = 0.1\n"
    )
}

/// Well-formed formulas: names, numbers (tiny, huge, zero), functions of them and binary
/// operations, nested.
fn formula() -> impl Strategy<Value = String> {
    let leaf = prop_oneof![
        Just("x".to_string()),
        Just("v".to_string()),
        Just("u".to_string()),
        Just("k".to_string()),
        Just("0".to_string()),
        Just("1e-300".to_string()),
        Just("1e300".to_string()),
        (-10.0f64..10.0).prop_map(|c| format!("({c})")),
    ];
    leaf.prop_recursive(4, 24, 2, |inner| {
        prop_oneof![
            (
                prop_oneof![
                    Just("sin"),
                    Just("cos"),
                    Just("exp"),
                    Just("ln"),
                    Just("sqrt"),
                    Just("tanh"),
                    Just("asin"),
                    Just("atan")
                ],
                inner.clone()
            )
                .prop_map(|(f, a)| format!("{f}({a})")),
            (
                inner.clone(),
                prop_oneof![Just("+"), Just("-"), Just("*"), Just("/"), Just("^")],
                inner
            )
                .prop_map(|(a, o, b)| format!("({a} {o} {b})")),
        ]
    })
}

/// Loads the `[dynamics]` file of `formula` and, when it loads, evaluates its cost,
/// gradient and Hessian-vector product; an error is one line naming the file.
fn exercise_formula(formula: &str) -> Result<bool, TestCaseError> {
    match Problem::from_toml(&dynamics_text(formula), "fuzz.toml", Path::new(".")) {
        Ok(s) => {
            let fb = s.dynamics_feedback(None).unwrap();
            let k = [0.5, 0.25];
            let mut g = [0.0; 2];
            let _ = trajbench::objective::Objective::cost_and_gradient(&fb, &k, &mut g);
            let mut hv = [0.0; 2];
            let _ = trajbench::objective::Objective::hessian_product(&fb, &k, &[1.0, -1.0], &mut hv, trajbench::cost::Curvature::Exact);
            Ok(true)
        }
        Err(e) => {
            let m = e.to_string();
            prop_assert!(m.starts_with("fuzz.toml: ") && !m.contains('\n'), "{m}");
            Ok(false)
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    /// Well-formed formulas, the same times the input (so that the equilibrium holds),
    /// and with one character cut out: a plant or a one-line error; never a panic.
    #[test]
    fn random_well_formed_formulas_never_panic(f in formula(), cut in 0usize..40) {
        exercise_formula(&f)?;
        // Zero at the equilibrium (x, v, u) = 0 where it is finite there: most load.
        exercise_formula(&format!("u * {f}"))?;
        let mut chars: Vec<char> = f.chars().collect();
        if cut < chars.len() {
            chars.remove(cut);
            exercise_formula(&chars.into_iter().collect::<String>())?;
        }
    }

    /// Formulas of operators, functions, names and numbers in any order: the file loads
    /// (and its plant, gradient and Hessian-vector product are evaluated) or is refused
    /// with one line naming the file; never a panic.
    #[test]
    fn random_formulas_never_panic(pieces in proptest::collection::vec(prop_oneof![
        Just("x"), Just("v"), Just("u"), Just("k"), Just("q"), Just("e"), Just("PI"),
        Just("+"), Just("-"), Just("*"), Just("/"), Just("^"), Just("("), Just(")"), Just(","), Just("{"), Just("}"),
        Just("sin"), Just("cos"), Just("exp"), Just("ln"), Just("sqrt"), Just("abs"), Just("atan2"), Just("min"),
        Just("tanh"), Just("asin"), Just("0"), Just("2.5"), Just("1e308"), Just("-0"), Just(" "), Just("!"), Just("\u{3c0}"),
    ], 0..14)) {
        exercise_formula(&pieces.concat())?;
    }
}

fn floor_char(s: &str, mut i: usize) -> usize {
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

#[test]
fn huge_start_counts_are_refused_not_allocated() {
    let text = base_text().replacen("spacing = 0.5", "spacing = 1e-12", 1);
    assert!(text.contains("spacing = 1e-12"));
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems");
    let e = Problem::from_toml(&text, "p.toml", &dir).unwrap_err().to_string();
    assert!(e.contains("spacing"), "{e}");
    let text = base_text().replacen("horizon = 40.0", "horizon = 1e12", 1);
    let e = Problem::from_toml(&text, "p.toml", &dir).unwrap_err().to_string();
    assert!(e.contains("time"), "{e}");
}

/// Every input of the cargo-fuzz corpus (fuzz/corpus/problem_file: the bundled problems
/// and what the fuzzer kept) gives a scenario or an error, on stable, in every test run.
#[test]
fn fuzz_corpus_inputs_give_a_scenario_or_an_error() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/problem_file");
    let mut files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    assert!(files.len() >= 4, "the corpus holds at least the bundled problems");
    for f in files {
        let bytes = std::fs::read(&f).unwrap();
        if let Ok(text) = std::str::from_utf8(&bytes) {
            exercise(text);
        }
    }
}
