//! COMPleib's static-output-feedback examples as trajbench problems.
//!
//! COMPleib (F. Leibfritz, "COMPleib: COnstrained Matrix-optimization Problem library",
//! Universität Trier, 2004) describes each example as
//! `dx/dt = A x + B1 w + B u`, `z = C1 x + D11 w + D12 u`, `y = C x + D21 w`. Its H2
//! problem is the LQ problem of `docs/problem.md` with
//!
//! ```text
//! Q = C1' C1,   R = D12' D12,   N = C1' D12,   S = 0,   starts = the columns of B1,
//! ```
//!
//! and `J_inf = ||T_zw||_H2^2 / nw`. It is defined where `D11 = 0` (else the H2 norm is
//! infinite), `D21 = 0` (else the static law feeds the noise straight through) and
//! `D12' D12` is nonsingular (else the input is free of cost); the others are refused
//! with the reason. COMPleib writes the law as `u = +K y`; trajbench's is `u = -K y`.
//!
//! The JSON format is the library's own loader exported as
//! `{name, nx, nu, ny, nw, nz, A, B, C, B1, C1, D11, D12, D21}`, each matrix
//! `{rows, cols, data}` with `data` row-major.

use crate::error::{Error, Result};
use crate::linalg::{gemm, ColMat};
use std::fmt::Write as _;
use std::path::Path;

/// One COMPleib example as exported.
#[derive(Clone, Debug)]
pub struct Example {
    pub name: String,
    pub a: ColMat,
    pub b: ColMat,
    pub c: ColMat,
    pub b1: ColMat,
    pub c1: ColMat,
    pub d11: ColMat,
    pub d12: ColMat,
    pub d21: ColMat,
}

#[derive(serde::Deserialize)]
struct JsonMatrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

#[derive(serde::Deserialize)]
#[serde(rename_all = "UPPERCASE")]
struct JsonExample {
    #[serde(rename = "name")]
    name: String,
    a: JsonMatrix,
    b: JsonMatrix,
    c: JsonMatrix,
    b1: JsonMatrix,
    c1: JsonMatrix,
    d11: JsonMatrix,
    d12: JsonMatrix,
    d21: JsonMatrix,
}

/// Problems with more numbers than this keep their matrices in CSV files beside the
/// problem file (`NAME/A.csv`, ...); smaller ones are written inline.
pub const INLINE_NUMBERS: usize = 2_000;

/// Why an imported problem's minimisers see `ln J` (its `[solver]` table's comment).
pub const SOLVER_SCALE_COMMENT: &str = "# The minimisers see ln J (the same minimisers as J): 21 of the 48 plants are unstable at K = 0,\n# where J_h spans tens of decades along a line search (docs/problem.md, \"What the minimiser sees\").";

/// Default horizon and step of an imported problem (seconds).
pub const DEFAULT_HORIZON: f64 = 10.0;
pub const DEFAULT_STEP: f64 = 0.01;

impl Example {
    /// Parses an exported example; `source` names it in errors.
    pub fn from_json(text: &str, source: &str) -> Result<Self> {
        let j: JsonExample = serde_json::from_str(text).map_err(|e| Error::Parse {
            path: source.into(),
            message: e.to_string(),
        })?;
        let m = |x: JsonMatrix, key: &str| -> Result<ColMat> {
            if x.data.len() != x.rows * x.cols {
                return Err(Error::invalid(
                    source,
                    key,
                    format!("expected rows x cols = {} numbers, found {}", x.rows * x.cols, x.data.len()),
                ));
            }
            if x.data.iter().any(|v| !v.is_finite()) {
                return Err(Error::invalid(source, key, "expected finite numbers"));
            }
            Ok(ColMat::from_fn(x.rows, x.cols, |i, k| x.data[i * x.cols + k]))
        };
        let e = Example {
            name: j.name,
            a: m(j.a, "A")?,
            b: m(j.b, "B")?,
            c: m(j.c, "C")?,
            b1: m(j.b1, "B1")?,
            c1: m(j.c1, "C1")?,
            d11: m(j.d11, "D11")?,
            d12: m(j.d12, "D12")?,
            d21: m(j.d21, "D21")?,
        };
        let nx = e.a.rows;
        let (nu, ny, nw, nz) = (e.b.cols, e.c.rows, e.b1.cols, e.c1.rows);
        for (key, m, shape) in [
            ("A", &e.a, (nx, nx)),
            ("B", &e.b, (nx, nu)),
            ("C", &e.c, (ny, nx)),
            ("B1", &e.b1, (nx, nw)),
            ("C1", &e.c1, (nz, nx)),
            ("D11", &e.d11, (nz, nw)),
            ("D12", &e.d12, (nz, nu)),
            ("D21", &e.d21, (ny, nw)),
        ] {
            if (m.rows, m.cols) != shape {
                return Err(Error::invalid(
                    source,
                    key,
                    format!("expected {}x{}, found {}x{}", shape.0, shape.1, m.rows, m.cols),
                ));
            }
        }
        if nx == 0 || nu == 0 || ny == 0 || nw == 0 {
            return Err(Error::invalid(source, "A", "expected nx, nu, ny, nw >= 1"));
        }
        Ok(e)
    }

    /// Reads an exported example file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.into(), source })?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// `(nx, nu, ny, nw)`.
    pub fn sizes(&self) -> (usize, usize, usize, usize) {
        (self.a.rows, self.b.cols, self.c.rows, self.b1.cols)
    }

    /// `R = D12' D12`.
    pub fn r(&self) -> ColMat {
        product(&self.d12, true, &self.d12)
    }

    /// `N = C1' D12`.
    pub fn n(&self) -> ColMat {
        product(&self.c1, true, &self.d12)
    }

    /// Why the H2 problem is not defined, or `None` when it is.
    pub fn ineligible(&self) -> Option<String> {
        if self.d11.max_abs() != 0.0 {
            return Some("D11 != 0: the H2 norm of T_zw is infinite (a direct feedthrough from w to z)".into());
        }
        if self.d21.max_abs() != 0.0 {
            return Some("D21 != 0: the measured output carries the noise w, so J_inf is not the state-start cost".into());
        }
        let r = self.r().to_nalgebra();
        let smallest = nalgebra::SymmetricEigen::new(r.clone())
            .eigenvalues
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min);
        if !(smallest > 1e-12 * r.amax().max(f64::MIN_POSITIVE)) {
            return Some(format!(
                "D12'D12 is singular (smallest eigenvalue {smallest:e}): some input is free of cost"
            ));
        }
        None
    }

    /// The problem file of this example (TOML) and the CSV files it names, as
    /// `(file name, contents)` relative to the problem file's folder.
    pub fn problem_file(&self, horizon: f64, step: f64) -> Result<(String, Vec<(String, String)>)> {
        if let Some(why) = self.ineligible() {
            return Err(Error::invalid(&self.name, "compleib", why));
        }
        let (nx, nu, ny, nw) = self.sizes();
        let n = self.n();
        let numbers = self.a.data.len() + self.b.data.len() + self.c.data.len() + self.b1.data.len() + self.c1.data.len() + n.data.len();
        let inline = numbers <= INLINE_NUMBERS;
        let mut files = Vec::new();
        let mut value = |key: &str, m: &ColMat| -> String {
            if inline {
                rows(m)
            } else {
                let file = format!("{}/{key}.csv", self.name);
                files.push((file.clone(), csv(m)));
                format!("{{ file = \"{file}\" }}")
            }
        };
        let mut t = String::new();
        let _ = writeln!(
            t,
            "# COMPleib {} (Leibfritz 2004), written by `trajbench import compleib`.",
            self.name
        );
        let _ = writeln!(
            t,
            "# The H2 static-output-feedback problem: Q = C1'C1, R = D12'D12, N = C1'D12, S = 0, starts = the columns of B1."
        );
        let _ = writeln!(
            t,
            "# COMPleib's law is u = +K y; trajbench's is u = -K y (a COMPleib gain is the negative of ours)."
        );
        let _ = writeln!(t, "name = \"{}\"", self.name);
        let _ = writeln!(
            t,
            "description = \"COMPleib {}: nx = {nx}, nu = {nu}, ny = {ny}, nw = {nw}\"",
            self.name
        );
        let _ = writeln!(t, "\n[plant]");
        let _ = writeln!(t, "a = {}", value("A", &self.a));
        let _ = writeln!(t, "b = {}", value("B", &self.b));
        let _ = writeln!(t, "c = {}", value("C", &self.c));
        let _ = writeln!(t, "\n[[starts]]\nkind = \"columns\"\nmatrix = {}", value("B1", &self.b1));
        let _ = writeln!(t, "\n[cost]");
        let _ = writeln!(t, "state = {{ factor = {} }}", value("C1", &self.c1));
        let _ = writeln!(t, "input = {}", rows(&self.r()));
        if n.max_abs() != 0.0 {
            let _ = writeln!(t, "cross = {}", value("N", &n));
        }
        let _ = writeln!(t, "\n[time]\nhorizon = {horizon:?}\nstep = {step:?}");
        let _ = writeln!(t, "\n[synthesis]\nrule = \"rel\"\ntolerance = 1e-10\nmax_iter = 2000");
        let _ = writeln!(t, "\n[solver]\n{SOLVER_SCALE_COMMENT}\nscale = \"log\"");
        Ok((t, files))
    }
}

fn product(a: &ColMat, transpose_a: bool, b: &ColMat) -> ColMat {
    let rows = if transpose_a { a.cols } else { a.rows };
    let mut out = ColMat::zeros(rows, b.cols);
    let lhs = if transpose_a { a.view().transpose() } else { a.view() };
    gemm(out.view_mut(), false, lhs, b.view(), 1.0);
    out
}

/// TOML rows `[[a, b], [c, d]]` (shortest round-trip numbers).
fn rows(m: &ColMat) -> String {
    let rows: Vec<String> = (0..m.rows)
        .map(|i| {
            let r: Vec<String> = (0..m.cols).map(|j| format!("{:?}", m.get(i, j))).collect();
            format!("[{}]", r.join(", "))
        })
        .collect();
    format!("[{}]", rows.join(", "))
}

/// CSV rows (shortest round-trip numbers; zeros as `0`).
fn csv(m: &ColMat) -> String {
    let mut s = String::new();
    for i in 0..m.rows {
        let r: Vec<String> = (0..m.cols)
            .map(|j| {
                let v = m.get(i, j);
                if v == 0.0 {
                    "0".to_string()
                } else {
                    format!("{v:?}")
                }
            })
            .collect();
        s.push_str(&r.join(","));
        s.push('\n');
    }
    s
}
