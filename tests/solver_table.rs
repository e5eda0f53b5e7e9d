//! The problem file's `[solver]` table: it deserialises into the settings its solvers'
//! builders make (the same checks, the same run), the command line's overrides win
//! over it, it is part of a sweep's settings key, and every bad value is refused in
//! one line naming the file and the dotted field.

use std::path::Path;
use trajbench::problem::Problem;
use trajbench::solvers::{BarzilaiBorwein, Bfgs, GaussNewton, LineSearch, Method, NewtonTr};
use trajbench::synthesis::{design, settings_key, settings_of, settings_with, Overrides, Starts};

const FILE: &str = "table.toml";

fn problem(table: &str) -> trajbench::Result<Problem> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/problems");
    let text = std::fs::read_to_string(Path::new(dir).join("two-masses.toml")).unwrap();
    Problem::from_toml(&format!("{text}\n{table}\n"), FILE, Path::new(dir))
}

const EVERY_KEY: &str = r#"
[solver]
memory = 7
line_search = "hager-zhang"
wolfe = [1e-3, 0.8]

[solver.bb]
first_step = 0.2
memory = 4
acceptance = [1e-3, 0.25]
bounds = [1e-20, 1e20]

[solver.bfgs]
first_step = 0.05

[solver.newton_tr]
first_radius = 0.5
max_cg = 3
correction = 0
product_memory = 0

[solver.gauss_newton]
max_cg = 4
correction = 1
"#;

#[test]
fn the_table_is_the_settings_its_builders_make() {
    let st = settings_of(&problem(EVERY_KEY).unwrap()).unwrap();
    assert_eq!(st.memory(), 7);
    assert_eq!(st.line_search(), LineSearch::HagerZhang);
    assert_eq!(st.wolfe(), (1e-3, 0.8));
    let bb = BarzilaiBorwein::new()
        .with_first_step(0.2)
        .unwrap()
        .with_memory(4)
        .unwrap()
        .with_acceptance(1e-3, 0.25)
        .unwrap()
        .with_bounds(1e-20, 1e20)
        .unwrap();
    assert_eq!(st.barzilai_borwein(), &bb);
    assert_eq!(st.bfgs(), &Bfgs::new().with_first_step(0.05).unwrap());
    let tr = NewtonTr::new()
        .with_first_radius(0.5)
        .unwrap()
        .with_max_cg(3)
        .unwrap()
        .with_correction(0)
        .with_product_memory(0);
    assert_eq!(st.newton_tr(), &tr);
    assert_eq!(st.gauss_newton(), &GaussNewton::new().with_max_cg(4).unwrap().with_correction(1));
    // Absent keys keep the defaults, and the table is part of a sweep's identity.
    let plain = settings_of(&problem("").unwrap()).unwrap();
    assert_eq!(plain.newton_tr(), &NewtonTr::new());
    assert_eq!(plain.memory(), 10);
    assert_ne!(settings_key(&st), settings_key(&plain));
    // The command line's flags (and Python's keywords) win over the file.
    let o = Overrides {
        memory: Some(3),
        line_search: Some("more-thuente".into()),
        ..Overrides::default()
    };
    let over = settings_with(&problem(EVERY_KEY).unwrap(), &o).unwrap();
    assert_eq!((over.memory(), over.line_search()), (3, LineSearch::MoreThuente));
    assert_eq!(over.newton_tr(), &tr);
}

#[test]
fn the_table_changes_a_run_as_its_settings_do() {
    let table = "[solver.newton_tr]\nmax_cg = 1\nfirst_radius = 0.01\n";
    let s = problem(table).unwrap();
    let from_file = design(&s, Method::NewtonTr, Starts::All, None, &settings_of(&s).unwrap(), &mut |_| {}).unwrap();
    let plain = problem("").unwrap();
    let built = settings_of(&plain)
        .unwrap()
        .with_newton_tr(NewtonTr::new().with_max_cg(1).unwrap().with_first_radius(0.01).unwrap());
    let by_hand = design(&plain, Method::NewtonTr, Starts::All, None, &built, &mut |_| {}).unwrap();
    let default = design(
        &plain,
        Method::NewtonTr,
        Starts::All,
        None,
        &settings_of(&plain).unwrap(),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(from_file.outcome.iterations, by_hand.outcome.iterations);
    assert_eq!(from_file.breakdown.total.to_bits(), by_hand.breakdown.total.to_bits());
    assert_eq!(from_file.gain.data, by_hand.gain.data);
    assert_ne!(
        from_file.outcome.iterations, default.outcome.iterations,
        "one CG product per step from a small radius should take a different path"
    );
}

#[test]
fn every_bad_value_names_the_file_and_its_field() {
    let bad_values = [
        ("[solver]\nmemory = 0", "solver.memory"),
        ("[solver]\nline_search = \"wolfe\"", "solver.line_search"),
        ("[solver]\nwolfe = [0.9, 0.1]", "solver.wolfe"),
        ("[solver.bb]\nfirst_step = -1.0", "solver.bb.first_step"),
        ("[solver.bb]\nmemory = 0", "solver.bb.memory"),
        ("[solver.bb]\nacceptance = [2.0, 0.5]", "solver.bb.acceptance"),
        ("[solver.bb]\nbounds = [1.0, 0.5]", "solver.bb.bounds"),
        ("[solver.bfgs]\nfirst_step = 0.0", "solver.bfgs.first_step"),
        ("[solver.newton_tr]\nfirst_radius = inf", "solver.newton_tr.first_radius"),
        ("[solver.newton_tr]\nmax_cg = 0", "solver.newton_tr.max_cg"),
        ("[solver.gauss_newton]\nmax_cg = 0", "solver.gauss_newton.max_cg"),
    ];
    for (table, field) in bad_values {
        let e = settings_of(&problem(table).unwrap()).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{FILE}: {field}: expected")), "{table}: {e}");
        assert!(!e.contains('\n'), "{table}: {e}");
    }
    // What does not deserialise is refused when the file loads.
    let bad_keys = [
        ("[solver.newton_tr]\nmax_cgg = 3", "unknown field `max_cgg`"),
        ("[solver]\nmemory = -1", "expected usize"),
        ("[solver]\nwolfe = [0.1]", "expected an array of length 2"),
        ("[solver.lbfgs]\nmemory = 3", "unknown field `lbfgs`"),
    ];
    for (table, what) in bad_keys {
        let e = problem(table).unwrap_err().to_string();
        assert!(e.starts_with(FILE) && e.contains(what), "{table}: {e}");
        assert!(!e.contains('\n'), "{table}: {e}");
    }
}

/// The `[solver]` table that problems/README.md shows is every key at its default.
#[test]
fn the_documented_table_is_the_defaults() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/problems/README.md")).unwrap();
    let block = doc
        .split("```toml\n")
        .skip(1)
        .map(|b| b.split("```").next().unwrap())
        .find(|b| b.starts_with("[solver]"))
        .expect("problems/README.md shows a [solver] table");
    for key in [
        "[solver.bb]",
        "[solver.bfgs]",
        "[solver.newton_tr]",
        "[solver.gauss_newton]",
        "product_memory",
    ] {
        assert!(block.contains(key), "the documented table lacks {key}");
    }
    let documented = settings_of(&problem(block).unwrap()).unwrap();
    let plain = settings_of(&problem("").unwrap()).unwrap();
    assert_eq!(settings_key(&documented), settings_key(&plain));
}

/// A table sets only the keys it has: the others keep the settings' own values (the
/// comparison's settings, say), not the defaults.
#[test]
fn the_keys_a_table_leaves_out_keep_the_settings_values() {
    use trajbench::solvers::{Settings, StopRule};
    use trajbench::synthesis::with_solver_section;
    let st = Settings::new(StopRule::Rel, 1e-12)
        .unwrap()
        .with_memory(3)
        .unwrap()
        .with_newton_tr(NewtonTr::new().with_max_cg(7).unwrap());
    let table = problem("[solver.newton_tr]\nfirst_radius = 0.3\n").unwrap().synthesis.solver;
    let out = with_solver_section(st, &table, FILE).unwrap();
    assert_eq!(
        out.newton_tr(),
        &NewtonTr::new().with_max_cg(7).unwrap().with_first_radius(0.3).unwrap()
    );
    assert_eq!(out.memory(), 3);
}
