//! Spec §7: every reference row to 1e-9 relative.

use trajbench::linalg::ColMat;
use trajbench::model::Variant;
use trajbench::problem::Problem;

fn k_ref(rows: usize, cols: usize) -> ColMat {
    ColMat::from_fn(rows, cols, |a, b| 0.001 * (((7 * a + 3 * b) % 11) as f64 - 5.0))
}

fn check(name: &str, got: f64, want: f64) {
    let rel = (got - want).abs() / want.abs().max(f64::MIN_POSITIVE);
    assert!(rel < 1e-9, "{name}: got {got:.17e}, want {want:.17e}, rel {rel:e}");
}

fn parts(file: &str, start: Option<usize>, step: Option<f64>, variant: Variant, gain_ref: bool) -> (Vec<f64>, f64) {
    let mut s = Problem::load(format!("{}/problems/{file}", env!("CARGO_MANIFEST_DIR")))
        .unwrap()
        .with_variant(variant)
        .unwrap();
    if let Some(h) = step {
        s = s.with_step(h).unwrap();
    }
    let fb = s.feedback(start).unwrap();
    let k = if gain_ref {
        k_ref(s.nu(), s.nx())
    } else {
        ColMat::zeros(s.nu(), s.nx())
    };
    let b = fb.breakdown(&k);
    assert!(!b.diverged());
    (b.parts, b.total)
}

/// (file, start, step, variant, K_ref?, [terminal, rigidity, input, state], J)
type Row = (&'static str, Option<usize>, Option<f64>, Variant, bool, [f64; 4], f64);

const ROWS: &[Row] = &[
    (
        "paper-table1.toml",
        Some(0),
        None,
        Variant::Paper,
        false,
        [139.0717967697245, 0.0, 0.0, 5562.87187078897],
        5701.943667558695,
    ),
    (
        "paper-table1.toml",
        Some(0),
        None,
        Variant::Paper,
        true,
        [193.0190065302464, 5745.602710535642, 0.6105878080850153, 6019.21499031369],
        11958.447295187663,
    ),
    (
        "paper-table1.toml",
        Some(0),
        Some(0.02),
        Variant::Paper,
        true,
        [193.01828983258096, 5744.996833065111, 0.6105865751558949, 6019.246059742968],
        11957.871769215817,
    ),
    (
        "paper-table1.toml",
        Some(0),
        None,
        Variant::Derived,
        true,
        [137.6603692327235, 148.6483862793064, 0.4970560958372676, 5365.089652250282],
        5651.895463858149,
    ),
    (
        "paper-openloop.toml",
        None,
        None,
        Variant::Paper,
        false,
        [420.0, 0.0, 0.0, 8.4],
        428.4,
    ),
    (
        "paper-openloop.toml",
        None,
        None,
        Variant::Paper,
        true,
        [448.8366386096609, 538.9757859791065, 0.20096085950517736, 8.587398268385199],
        996.6007837166577,
    ),
    (
        "paper-fig1.toml",
        None,
        None,
        Variant::Paper,
        true,
        [1402.7172158698904, 1322997.5740268938, 1.8636385984875359, 418.7266558102862],
        1324820.8815371725,
    ),
];

#[test]
fn every_spec_reference_row_agrees_to_1e_9() {
    for &(file, start, step, variant, gain_ref, want_parts, want_j) in ROWS {
        let label = format!("{file} start {start:?} step {step:?} {variant:?} K_ref={gain_ref}");
        let (got, j) = parts(file, start, step, variant, gain_ref);
        for (i, name) in ["terminal", "rigidity", "input", "state"].iter().enumerate() {
            if want_parts[i] == 0.0 {
                assert!(got[i].abs() < 1e-20, "{label} {name}: {:e} should be 0", got[i]);
            } else {
                check(&format!("{label} {name}"), got[i], want_parts[i]);
            }
        }
        check(&format!("{label} J"), j, want_j);
    }
}
